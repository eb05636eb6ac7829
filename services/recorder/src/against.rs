//! `dynav replay FILE --against POLICY`: feeds every recorded observation to another policy and
//! reports how its actions differ from the recorded ones ([`run`]).
//!
//! The observations are the requests of the recorded `dynav_msgs/ActExchange` messages (the
//! policy server's copies of its act queries, on `dynav/policy/{name}/exchange`), the recorded
//! actions their replies. Each request is sent again, unchanged (same mode, same seed; or forced
//! deterministic), through [`dynav_policy::PolicyClient`] to
//! * a running policy server, by name, on the bus; or
//! * an ONNX file, served by an embedded [`dynav_policy::server`] on a private Zenoh session that
//!   reaches nothing else — the very code path a deployed server runs, so the comparison holds
//!   for what the file would do in service.
//!
//! Per observation, `|da| = |a_new - a_recorded|` (m/s^2, horizontal); the report gives its
//! statistics, the steps where it is largest, and an SVG plot over time of the mean and maximum
//! per step.

use crate::reader::{scan, Problem, Visitor};
use crate::{RecorderError, Stop};
use dynav_policy::model::{ModelOptions, PolicyModel};
use dynav_policy::server::{self, ModelSource, ServerConfig};
use dynav_policy::{ClientError, PolicyClient};
use dynav_proto::bus::BusConfig;
use dynav_proto::msg::dynav_msgs::{ActExchange, ActRequest};
use dynav_proto::svg::xml_escape;
use dynav_proto::RosMessage;
use mcap::records::{Channel, MessageHeader};
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::fmt::Write as _;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use zenoh::key_expr::KeyExpr;
use zenoh::Wait;

/// The policy to compare with.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Against {
    /// A policy served on the bus under this name.
    Server(String),
    /// An ONNX file (served in-process).
    Onnx(PathBuf),
}

impl Against {
    /// `NAME` or a path to an `.onnx` file (a value ending in `.onnx`, or naming an existing
    /// file, is a file).
    pub fn parse(s: &str) -> Self {
        if s.ends_with(".onnx") || Path::new(s).is_file() {
            Against::Onnx(PathBuf::from(s))
        } else {
            Against::Server(s.to_owned())
        }
    }

    fn describe(&self) -> String {
        match self {
            Against::Server(n) => format!("policy server {n:?}"),
            Against::Onnx(p) => format!("ONNX file {}", p.display()),
        }
    }
}

/// Everything `dynav replay --against` needs.
#[derive(Debug, Clone)]
pub struct AgainstConfig {
    /// The recording.
    pub file: PathBuf,
    /// The policy to compare with.
    pub against: Against,
    /// How to reach a policy server (unused for an ONNX file).
    pub bus: BusConfig,
    /// Deadline of one request.
    pub timeout: Duration,
    /// Ask for the mean action whatever mode was recorded.
    pub deterministic: bool,
    /// Exchange topics to use (key expressions; empty: every `ActExchange` channel).
    pub keys: Vec<String>,
    /// Skip the first part of the recording (offset from its first message).
    pub start: Option<Duration>,
    /// Stop at this offset from its first message.
    pub end: Option<Duration>,
    /// Where to write the SVG plot (`None`: no plot).
    pub plot: Option<PathBuf>,
    /// How many of the most divergent observations to list.
    pub top: usize,
    /// `|da|` above which an observation counts as diverging, m/s^2.
    pub threshold: f32,
}

impl AgainstConfig {
    /// Defaults: 2 s deadline, recorded modes, every exchange, top 10, threshold 0.5 m/s^2.
    pub fn new(file: impl Into<PathBuf>, against: Against) -> Self {
        Self {
            file: file.into(),
            against,
            bus: BusConfig::default(),
            timeout: Duration::from_secs(2),
            deterministic: false,
            keys: Vec::new(),
            start: None,
            end: None,
            plot: None,
            top: 10,
            threshold: 0.5,
        }
    }
}

/// One compared observation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Compared {
    /// Seconds since the first compared exchange (log time).
    pub t_s: f64,
    /// Index of the exchange (step) in the recording.
    pub step: u64,
    /// Agent of the observation.
    pub agent_id: u32,
    /// Recorded action, m/s^2.
    pub recorded: [f32; 2],
    /// The other policy's action, m/s^2.
    pub new: [f32; 2],
    /// `|new - recorded|`, m/s^2.
    pub da: f32,
}

/// Statistics of `|da|` over all compared observations, m/s^2.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct DaStats {
    /// Mean.
    pub mean: f64,
    /// Median.
    pub p50: f64,
    /// 90th percentile.
    pub p90: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Largest.
    pub max: f64,
    /// Fraction of observations above the threshold.
    pub above: f64,
}

/// What a comparison found.
#[derive(Debug, Clone, Default)]
pub struct AgainstReport {
    /// The policy compared with.
    pub against: String,
    /// Its name and version as it reported them (`PolicyInfo`).
    pub against_policy: String,
    /// See `against_policy`.
    pub against_version: u64,
    /// Policies and versions that produced the recorded actions.
    pub recorded_policies: BTreeMap<String, BTreeSet<u64>>,
    /// Exchanges (steps) read.
    pub exchanges: u64,
    /// Observations compared.
    pub compared: u64,
    /// Exchanges whose recorded reply was an error, malformed, or did not match its request.
    pub skipped: u64,
    /// Exchanges the other policy did not answer (errors, timeouts).
    pub failed: u64,
    /// The first of those failures.
    pub first_failure: Option<String>,
    /// `|da|` statistics.
    pub stats: DaStats,
    /// The threshold used for `stats.above`.
    pub threshold: f32,
    /// The most divergent observations, largest first.
    pub top: Vec<Compared>,
    /// Mean `|da|` per agent.
    pub per_agent: BTreeMap<u32, (u64, f64)>,
    /// The plot written, if any.
    pub plot: Option<PathBuf>,
    /// Damage found in the file.
    pub problems: Vec<String>,
    /// Wall time, seconds.
    pub wall_s: f64,
}

impl AgainstReport {
    /// A summary for the terminal.
    pub fn format(&self) -> String {
        let mut s = String::new();
        let rec: Vec<String> = self
            .recorded_policies
            .iter()
            .map(|(n, v)| format!("{n} v{}", v.iter().map(u64::to_string).collect::<Vec<_>>().join(",")))
            .collect();
        let _ = writeln!(
            s,
            "recorded actions of {} vs {} ({} v{}): {} exchanges, {} observations compared, {} skipped (bad recorded reply), {} failed",
            if rec.is_empty() { "(unknown)".to_owned() } else { rec.join(", ") },
            self.against,
            self.against_policy,
            self.against_version,
            self.exchanges,
            self.compared,
            self.skipped,
            self.failed
        );
        if let Some(f) = &self.first_failure {
            let _ = writeln!(s, "first failure: {f}");
        }
        let d = &self.stats;
        let _ = writeln!(
            s,
            "|da| m/s^2: mean {:.4}, p50 {:.4}, p90 {:.4}, p99 {:.4}, max {:.4}; {:.1}% of observations above {} m/s^2",
            d.mean,
            d.p50,
            d.p90,
            d.p99,
            d.max,
            d.above * 100.0,
            self.threshold
        );
        if !self.top.is_empty() {
            let _ = writeln!(
                s,
                "largest differences:\n    t_s    step  agent   recorded (ax, ay)      new (ax, ay)        |da|"
            );
            for c in &self.top {
                let _ = writeln!(
                    s,
                    "  {:>7.3} {:>6} {:>6}   ({:>7.3}, {:>7.3})   ({:>7.3}, {:>7.3})   {:>7.4}",
                    c.t_s, c.step, c.agent_id, c.recorded[0], c.recorded[1], c.new[0], c.new[1], c.da
                );
            }
        }
        if self.per_agent.len() > 1 {
            let worst =
                self.per_agent.iter().max_by(|a, b| (a.1 .1 / a.1 .0 as f64).total_cmp(&(b.1 .1 / b.1 .0 as f64)));
            if let Some((id, (n, sum))) = worst {
                let _ = writeln!(s, "agent with the largest mean |da|: {id} ({:.4} m/s^2 over {n})", sum / *n as f64);
            }
        }
        if let Some(p) = &self.plot {
            let _ = writeln!(s, "plot: {}", p.display());
        }
        for p in &self.problems {
            let _ = writeln!(s, "file problem: {p}");
        }
        s
    }
}

struct Comparer<'a> {
    cfg: &'a AgainstConfig,
    rt: &'a tokio::runtime::Runtime,
    client: &'a PolicyClient,
    stop: &'a Stop,
    filters: Vec<KeyExpr<'static>>,
    schemas: HashMap<u16, String>,
    exchange_channels: HashMap<u16, bool>,
    first_log: Option<u64>,
    first_compared: Option<u64>,
    results: Vec<Compared>,
    report: AgainstReport,
    fatal: Option<RecorderError>,
}

impl Comparer<'_> {
    fn compare(&mut self, log_time: u64, ex: ActExchange) {
        let step = self.report.exchanges;
        self.report.exchanges += 1;
        let rec = ex.reply;
        if !rec.is_ok()
            || rec.validate().is_err()
            || rec.batch != ex.request.batch
            || rec.agent_ids != ex.request.agent_ids
        {
            self.report.skipped += 1;
            return;
        }
        self.report.recorded_policies.entry(rec.policy.clone()).or_default().insert(rec.policy_version);
        let mut req: ActRequest = ex.request;
        if self.cfg.deterministic {
            req.mode = ActRequest::MODE_DETERMINISTIC;
        }
        let new = match self.rt.block_on(self.client.act(&req)) {
            Ok(r) => r,
            Err(e) => {
                self.report.failed += 1;
                self.report.first_failure.get_or_insert_with(|| format!("step {step}: {e}"));
                if matches!(e, ClientError::NoServer { .. }) && self.report.compared == 0 {
                    self.fatal = Some(RecorderError::ComparePolicy { against: self.cfg.against.describe(), source: e });
                }
                return;
            }
        };
        let t0 = *self.first_compared.get_or_insert(log_time);
        let t_s = log_time.saturating_sub(t0) as f64 * 1e-9;
        for i in 0..req.batch as usize {
            let (Some(a), Some(b)) = (rec.accel_of(i), new.accel_of(i)) else { continue };
            let da = (b[0] - a[0]).hypot(b[1] - a[1]);
            let agent_id = req.agent_ids.get(i).copied().unwrap_or(i as u32);
            self.results.push(Compared { t_s, step, agent_id, recorded: a, new: b, da });
            let e = self.report.per_agent.entry(agent_id).or_default();
            e.0 += 1;
            e.1 += f64::from(da);
        }
    }
}

impl Visitor for Comparer<'_> {
    fn schema(&mut self, id: u16, name: &str, _encoding: &str, _data: &[u8]) {
        self.schemas.insert(id, name.to_owned());
    }

    fn channel(&mut self, c: &Channel) {
        let typed = self.schemas.get(&c.schema_id).is_some_and(|n| n == ActExchange::TYPE_NAME);
        let wanted = self.filters.is_empty()
            || KeyExpr::try_from(c.topic.as_str()).is_ok_and(|k| self.filters.iter().any(|f| f.includes(&k)));
        self.exchange_channels.insert(c.id, typed && wanted);
    }

    fn message(&mut self, h: &MessageHeader, data: &[u8]) -> ControlFlow<()> {
        if self.stop.is_stopped() || self.fatal.is_some() {
            return ControlFlow::Break(());
        }
        let first = *self.first_log.get_or_insert(h.log_time);
        let offset =
            |d: Option<Duration>| d.map(|d| first.saturating_add(u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)));
        if offset(self.cfg.start).is_some_and(|s| h.log_time < s) {
            return ControlFlow::Continue(());
        }
        if offset(self.cfg.end).is_some_and(|e| h.log_time > e) {
            return ControlFlow::Break(());
        }
        if !self.exchange_channels.get(&h.channel_id).copied().unwrap_or(false) {
            return ControlFlow::Continue(());
        }
        match ActExchange::from_cdr(data) {
            Ok(ex) => self.compare(h.log_time, ex),
            Err(_) => {
                self.report.exchanges += 1;
                self.report.skipped += 1;
            }
        }
        ControlFlow::Continue(())
    }
}

fn quantile(sorted: &[f32], p: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    f64::from(sorted[((sorted.len() - 1) as f64 * p).round() as usize])
}

fn stats(results: &[Compared], threshold: f32) -> DaStats {
    let mut d: Vec<f32> = results.iter().map(|c| c.da).collect();
    if d.is_empty() {
        return DaStats::default();
    }
    d.sort_by(f32::total_cmp);
    DaStats {
        mean: d.iter().map(|&x| f64::from(x)).sum::<f64>() / d.len() as f64,
        p50: quantile(&d, 0.5),
        p90: quantile(&d, 0.9),
        p99: quantile(&d, 0.99),
        max: quantile(&d, 1.0),
        above: d.iter().filter(|&&x| x > threshold).count() as f64 / d.len() as f64,
    }
}

/// A "nice" tick step (1, 2 or 5 times a power of ten) for about `n` ticks over `range`.
fn tick_step(range: f64, n: f64) -> f64 {
    let raw = (range / n).max(1e-12);
    let mag = 10f64.powf(raw.log10().floor());
    let f = raw / mag;
    mag * if f <= 1.0 {
        1.0
    } else if f <= 2.0 {
        2.0
    } else if f <= 5.0 {
        5.0
    } else {
        10.0
    }
}

/// The plot: mean and max `|da|` per step over time, and the threshold, as a standalone SVG.
pub fn svg_plot(results: &[Compared], threshold: f32, title: &str) -> String {
    // Per step: (t, mean, max).
    let mut steps: Vec<(f64, f64, f64)> = Vec::new();
    let mut i = 0;
    while i < results.len() {
        let step = results[i].step;
        let (mut n, mut sum, mut max) = (0usize, 0.0f64, 0.0f64);
        let t = results[i].t_s;
        while i < results.len() && results[i].step == step {
            n += 1;
            sum += f64::from(results[i].da);
            max = max.max(f64::from(results[i].da));
            i += 1;
        }
        steps.push((t, sum / n as f64, max));
    }
    // At most ~1500 points per line: bucket by time, keeping the bucket's mean and max.
    let buckets = 1500usize;
    if steps.len() > buckets {
        let t_end = steps.last().map_or(0.0, |s| s.0).max(1e-9);
        let mut out: Vec<(f64, f64, f64, usize)> = Vec::new();
        for (t, mean, max) in steps {
            let b = ((t / t_end) * (buckets - 1) as f64) as usize;
            match out.last_mut() {
                Some(last) if ((last.0 / t_end) * (buckets - 1) as f64) as usize == b => {
                    last.1 += mean;
                    last.2 = last.2.max(max);
                    last.3 += 1;
                }
                _ => out.push((t, mean, max, 1)),
            }
        }
        steps = out.into_iter().map(|(t, s, m, n)| (t, s / n as f64, m)).collect();
    }
    let (w, h) = (960.0f64, 400.0f64);
    let (l, r, t, b) = (70.0, 20.0, 40.0, 50.0);
    let (pw, ph) = (w - l - r, h - t - b);
    let t_max = steps.last().map_or(1.0, |s| s.0).max(1e-3);
    let y_top = steps.iter().map(|s| s.2).fold(f64::from(threshold) * 1.2, f64::max).max(1e-3) * 1.05;
    let x = |v: f64| l + v / t_max * pw;
    let y = |v: f64| t + ph - v / y_top * ph;
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(s, r#"<rect width="{w}" height="{h}" fill="white"/>"#);
    let _ =
        writeln!(s, r#"<text x="{}" y="22" font-size="15" text-anchor="middle">{}</text>"#, w / 2.0, xml_escape(title));
    let xs = tick_step(t_max, 8.0);
    let mut v = 0.0;
    while v <= t_max * 1.0001 {
        let px = x(v);
        let _ = writeln!(s, r##"<line x1="{px:.1}" y1="{t}" x2="{px:.1}" y2="{:.1}" stroke="#eee"/>"##, t + ph);
        let _ = writeln!(s, r#"<text x="{px:.1}" y="{:.1}" text-anchor="middle">{}</text>"#, t + ph + 16.0, trim(v));
        v += xs;
    }
    let ys = tick_step(y_top, 6.0);
    let mut v = 0.0;
    while v <= y_top * 1.0001 {
        let py = y(v);
        let _ = writeln!(s, r##"<line x1="{l}" y1="{py:.1}" x2="{:.1}" y2="{py:.1}" stroke="#eee"/>"##, l + pw);
        let _ = writeln!(s, r#"<text x="{:.1}" y="{:.1}" text-anchor="end">{}</text>"#, l - 6.0, py + 4.0, trim(v));
        v += ys;
    }
    let _ = writeln!(s, r#"<rect x="{l}" y="{t}" width="{pw}" height="{ph}" fill="none" stroke="black"/>"#);
    let _ = writeln!(
        s,
        r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">time since the first compared step (s)</text>"#,
        l + pw / 2.0,
        h - 12.0
    );
    let _ = writeln!(
        s,
        r#"<text x="18" y="{:.1}" text-anchor="middle" transform="rotate(-90 18 {:.1})">|Δa| (m/s²)</text>"#,
        t + ph / 2.0,
        t + ph / 2.0
    );
    let ty = y(f64::from(threshold));
    let _ = writeln!(
        s,
        r##"<line x1="{l}" y1="{ty:.1}" x2="{:.1}" y2="{ty:.1}" stroke="#888" stroke-dasharray="6 4"/>"##,
        l + pw
    );
    for (name, color, pick) in [("max over agents", "#d62728", 2usize), ("mean over agents", "#1f77b4", 1)] {
        let pts: Vec<String> = steps
            .iter()
            .map(|st| {
                let v = if pick == 2 { st.2 } else { st.1 };
                format!("{:.2},{:.2}", x(st.0), y(v))
            })
            .collect();
        let _ = writeln!(
            s,
            r#"<polyline class="{}" fill="none" stroke="{color}" stroke-width="1.2" points="{}"/>"#,
            name.replace(' ', "-"),
            pts.join(" ")
        );
    }
    let lx = l + pw - 190.0;
    for (k, (name, color)) in
        [("max |Δa| per step", "#d62728"), ("mean |Δa| per step", "#1f77b4"), ("threshold", "#888")].iter().enumerate()
    {
        let ly = t + 16.0 + 16.0 * k as f64;
        let _ = writeln!(
            s,
            r#"<line x1="{lx}" y1="{ly}" x2="{}" y2="{ly}" stroke="{color}" stroke-width="2"/><text x="{}" y="{}">{name}</text>"#,
            lx + 24.0,
            lx + 30.0,
            ly + 4.0
        );
    }
    s.push_str("</svg>\n");
    s
}

fn trim(v: f64) -> String {
    let s = format!("{v:.3}");
    s.trim_end_matches('0').trim_end_matches('.').to_owned()
}

/// Compares the recording's actions with another policy's.
///
/// # Errors
/// [`RecorderError::Compare`] when the policy cannot be reached or loaded, or the recording holds
/// no exchange; I/O, MCAP and Zenoh errors.
pub fn run(cfg: AgainstConfig, stop: Stop) -> Result<AgainstReport, RecorderError> {
    if !cfg.file.exists() {
        return Err(RecorderError::Io {
            path: cfg.file.clone(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such file"),
        });
    }
    let filters = cfg
        .keys
        .iter()
        .map(|k| KeyExpr::try_from(k.clone()).map_err(RecorderError::key_expr("keys", k)))
        .collect::<Result<Vec<_>, _>>()?;
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().map_err(|source| {
        RecorderError::System { what: "cannot start the comparison's tokio runtime".into(), source }
    })?;
    let started = Instant::now();
    // An ONNX file is served on a session that listens and connects nowhere: only this client
    // reaches it, and it reaches no other server.
    let (session, served, name) = match &cfg.against {
        Against::Server(name) => (crate::bus::open_session(&cfg.bus)?, None, name.clone()),
        Against::Onnx(path) => {
            let private = BusConfig::peer(vec![], vec![]);
            let session = crate::bus::open_session(&private)?;
            // Served under the name the model was made for (its metadata), so that the report
            // names it; no other server can answer on this private session anyway.
            let model = PolicyModel::from_file(path, &ModelOptions::default())
                .map_err(|source| RecorderError::CompareModel { path: path.clone(), source })?;
            let name = Some(model.meta().name.clone())
                .filter(|n| dynav_proto::keys::validate_chunk("policy name", n).is_ok())
                .unwrap_or_else(|| "replay-against".to_owned());
            drop(model);
            let mut sc = ServerConfig::new(vec![ModelSource { name: name.clone(), path: path.clone() }]);
            sc.watch = None;
            let srv = rt
                .block_on(server::start(&session, sc))
                .map_err(|e| RecorderError::CompareServer { path: path.clone(), source: Box::new(e) })?;
            (session, Some(srv), name)
        }
    };
    let ask = |source| RecorderError::ComparePolicy { against: cfg.against.describe(), source };
    let client = PolicyClient::new(&session, &name, cfg.timeout).map_err(ask)?;
    let info = rt.block_on(client.info()).map_err(ask)?;
    let mut cmp = Comparer {
        cfg: &cfg,
        rt: &rt,
        client: &client,
        stop: &stop,
        filters,
        schemas: HashMap::new(),
        exchange_channels: HashMap::new(),
        first_log: None,
        first_compared: None,
        results: Vec::new(),
        report: AgainstReport {
            against: cfg.against.describe(),
            against_policy: info.policy.clone(),
            against_version: info.version,
            threshold: cfg.threshold,
            ..Default::default()
        },
        fatal: None,
    };
    let outcome = scan(&cfg.file, &mut cmp);
    if let Some(srv) = served {
        rt.block_on(srv.shutdown());
    }
    let _ = session.close().wait();
    let outcome = outcome?;
    if let Some(e) = cmp.fatal.take() {
        return Err(e);
    }
    let mut report = std::mem::take(&mut cmp.report);
    let results = std::mem::take(&mut cmp.results);
    drop(cmp);
    if report.exchanges == 0 {
        return Err(RecorderError::Compare(format!(
            "{} holds no dynav_msgs/msg/ActExchange messages (record dynav/policy/*/exchange while a policy server answers)",
            cfg.file.display()
        )));
    }
    report.problems = outcome.problems.iter().map(Problem::to_string).collect();
    report.compared = results.len() as u64;
    report.stats = stats(&results, cfg.threshold);
    let mut top: Vec<Compared> = results.clone();
    top.sort_by(|a, b| b.da.total_cmp(&a.da));
    top.truncate(cfg.top);
    report.top = top;
    if let Some(path) = &cfg.plot {
        let title = format!(
            "{}: recorded actions vs {} ({} v{})",
            cfg.file.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(),
            report.against,
            report.against_policy,
            report.against_version
        );
        std::fs::write(path, svg_plot(&results, cfg.threshold, &title)).map_err(RecorderError::io(path))?;
        report.plot = Some(path.clone());
    }
    report.wall_s = started.elapsed().as_secs_f64();
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn c(step: u64, t_s: f64, da: f32) -> Compared {
        Compared { t_s, step, agent_id: step as u32 % 3, recorded: [0.0; 2], new: [da, 0.0], da }
    }

    #[test]
    fn statistics_and_ticks() {
        let r: Vec<Compared> = (0..100).map(|i| c(i, i as f64 * 0.05, i as f32 / 100.0)).collect();
        let s = stats(&r, 0.5);
        assert!((s.mean - 0.495).abs() < 1e-6, "{s:?}");
        assert_eq!((s.p50, s.max), (f64::from(0.5f32), f64::from(0.99f32)));
        assert!((s.above - 0.49).abs() < 1e-9);
        assert_eq!(tick_step(10.0, 5.0), 2.0);
        assert_eq!(tick_step(0.7, 6.0), 0.2);
        assert_eq!(trim(2.5), "2.5");
        assert_eq!(trim(3.0), "3");
        assert!(matches!(Against::parse("model.onnx"), Against::Onnx(_)));
        assert_eq!(Against::parse("paper"), Against::Server("paper".into()));
    }

    #[test]
    fn the_plot_is_an_svg_with_both_lines() {
        let r: Vec<Compared> =
            (0..5000).flat_map(|i| [c(i, i as f64 * 0.05, 0.1), c(i, i as f64 * 0.05, 0.3)]).collect();
        let svg = svg_plot(&r, 0.5, "a <title>");
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        assert!(svg.contains("a &lt;title&gt;"));
        for class in ["max-over-agents", "mean-over-agents"] {
            let line = svg.lines().find(|l| l.contains(class)).expect("line");
            let n = line.matches(',').count();
            assert!(n > 100 && n <= 1500, "{class}: {n} points");
        }
        let max_line = svg.lines().find(|l| l.contains("max-over-agents")).expect("max");
        let mean_line = svg.lines().find(|l| l.contains("mean-over-agents")).expect("mean");
        // y grows downwards: the max line (0.3) is above the mean line (0.2).
        let y_of = |l: &str| {
            l.split("points=\"").nth(1).and_then(|p| p.split([',', ' ']).nth(1)).and_then(|v| v.parse::<f64>().ok())
        };
        assert!(y_of(max_line) < y_of(mean_line));
    }
}
