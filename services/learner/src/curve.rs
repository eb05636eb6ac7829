//! The learning curve: an SVG drawn from a run's `log.jsonl` — mean episode return (top) and
//! success rate (bottom: training episodes, and each benchmark scenario's evaluation) against
//! env steps. Plain SVG, no plotting dependency.

use crate::train::TrainError;
use dynav_proto::svg::xml_escape;
use std::fmt::Write;
use std::path::Path;

/// Series read from a log.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct Curves {
    /// (env steps, mean return) per update.
    pub returns: Vec<(f64, f64)>,
    /// (env steps, training success rate) per update.
    pub success: Vec<(f64, f64)>,
    /// Per evaluated scenario: name and (env steps, success rate).
    pub eval: Vec<(String, Vec<(f64, f64)>)>,
}

/// Reads the series from JSONL text (unknown or malformed lines are skipped).
pub fn parse_log(text: &str) -> Curves {
    let mut c = Curves::default();
    for line in text.lines() {
        let Ok(v) = serde_json::from_str::<serde_json::Value>(line) else { continue };
        let steps = v["env_steps"].as_f64().unwrap_or(0.0);
        match v["kind"].as_str() {
            Some("update") if v["episodes"].as_u64().unwrap_or(0) > 0 => {
                c.returns.push((steps, v["mean_return"].as_f64().unwrap_or(0.0)));
                c.success.push((steps, v["success_rate"].as_f64().unwrap_or(0.0)));
            }
            Some("eval") => {
                for r in v["results"].as_array().into_iter().flatten() {
                    let name = r["scenario"].as_str().unwrap_or("?").to_string();
                    let rate = r["success_rate"].as_f64().unwrap_or(0.0);
                    match c.eval.iter_mut().find(|(n, _)| *n == name) {
                        Some((_, s)) => s.push((steps, rate)),
                        None => c.eval.push((name, vec![(steps, rate)])),
                    }
                }
            }
            _ => {}
        }
    }
    c
}

/// A moving average over `w` points (the training series are noisy).
fn smooth(points: &[(f64, f64)], w: usize) -> Vec<(f64, f64)> {
    (0..points.len())
        .map(|i| {
            let lo = i.saturating_sub(w.saturating_sub(1));
            let s = &points[lo..=i];
            (points[i].0, s.iter().map(|p| p.1).sum::<f64>() / s.len() as f64)
        })
        .collect()
}

const COLORS: [&str; 6] = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b"];

struct Panel {
    x0: f64,
    y0: f64,
    w: f64,
    h: f64,
    xmax: f64,
    ymin: f64,
    ymax: f64,
}

impl Panel {
    fn map(&self, x: f64, y: f64) -> (f64, f64) {
        let px = self.x0 + x / self.xmax.max(1.0) * self.w;
        let py = self.y0 + self.h - (y - self.ymin) / (self.ymax - self.ymin).max(1e-9) * self.h;
        (px, py)
    }

    fn axes(&self, out: &mut String, ylabel: &str, yfmt: impl Fn(f64) -> String) {
        let _ = write!(
            out,
            r##"<rect x="{:.1}" y="{:.1}" width="{:.1}" height="{:.1}" fill="none" stroke="#444"/>"##,
            self.x0, self.y0, self.w, self.h
        );
        for k in 0..=4 {
            let y = self.ymin + (self.ymax - self.ymin) * k as f64 / 4.0;
            let (_, py) = self.map(0.0, y);
            let _ = write!(
                out,
                r##"<line x1="{:.1}" y1="{py:.1}" x2="{:.1}" y2="{py:.1}" stroke="#ddd"/><text x="{:.1}" y="{:.1}" font-size="11" text-anchor="end">{}</text>"##,
                self.x0,
                self.x0 + self.w,
                self.x0 - 4.0,
                py + 4.0,
                yfmt(y)
            );
            let x = self.xmax * k as f64 / 4.0;
            let (px, _) = self.map(x, self.ymin);
            let _ = write!(
                out,
                r##"<text x="{px:.1}" y="{:.1}" font-size="11" text-anchor="middle">{}</text>"##,
                self.y0 + self.h + 14.0,
                human(x)
            );
        }
        let _ = write!(
            out,
            r##"<text x="{:.1}" y="{:.1}" font-size="12" transform="rotate(-90 {:.1} {:.1})" text-anchor="middle">{ylabel}</text>"##,
            self.x0 - 44.0,
            self.y0 + self.h / 2.0,
            self.x0 - 44.0,
            self.y0 + self.h / 2.0
        );
    }

    fn line(&self, out: &mut String, pts: &[(f64, f64)], color: &str, width: f64, dots: bool) {
        if pts.is_empty() {
            return;
        }
        let path: Vec<String> = pts
            .iter()
            .map(|&(x, y)| {
                let (px, py) = self.map(x, y.clamp(self.ymin, self.ymax));
                format!("{px:.1},{py:.1}")
            })
            .collect();
        let _ = write!(
            out,
            r##"<polyline points="{}" fill="none" stroke="{color}" stroke-width="{width}"/>"##,
            path.join(" ")
        );
        if dots {
            for p in &path {
                let mut it = p.split(',');
                let (x, y) = (it.next().unwrap_or("0"), it.next().unwrap_or("0"));
                let _ = write!(out, r##"<circle cx="{x}" cy="{y}" r="2.5" fill="{color}"/>"##);
            }
        }
    }
}

fn human(x: f64) -> String {
    if x >= 1e6 {
        format!("{:.1}M", x / 1e6)
    } else if x >= 1e3 {
        format!("{:.0}k", x / 1e3)
    } else {
        format!("{x:.0}")
    }
}

/// Renders the curves as an SVG document.
pub fn render_svg(c: &Curves, title: &str) -> String {
    let (w, h) = (860.0, 620.0);
    let xmax = c.returns.iter().chain(c.eval.iter().flat_map(|(_, s)| s.iter())).map(|p| p.0).fold(1.0f64, f64::max);
    let (rmin, rmax) = c.returns.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(p.1), b.max(p.1)));
    let (rmin, rmax) = if rmin.is_finite() { (rmin.floor(), rmax.ceil().max(rmin.floor() + 1.0)) } else { (0.0, 1.0) };
    let top = Panel { x0: 70.0, y0: 40.0, w: 620.0, h: 220.0, xmax, ymin: rmin, ymax: rmax };
    let bottom = Panel { x0: 70.0, y0: 330.0, w: 620.0, h: 220.0, xmax, ymin: 0.0, ymax: 1.0 };
    let mut out = String::new();
    let _ = write!(
        out,
        r##"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif"><rect width="100%" height="100%" fill="white"/><text x="{:.1}" y="22" font-size="15" text-anchor="middle">dynav training run {}: learning curve</text>"##,
        w / 2.0,
        xml_escape(title)
    );
    top.axes(&mut out, "mean episode return", |y| format!("{y:.1}"));
    bottom.axes(&mut out, "success rate", |y| format!("{:.0}%", y * 100.0));
    top.line(&mut out, &c.returns, "#bbb", 1.0, false);
    top.line(&mut out, &smooth(&c.returns, 10), COLORS[0], 2.0, false);
    bottom.line(&mut out, &c.success, "#bbb", 1.0, false);
    bottom.line(&mut out, &smooth(&c.success, 10), COLORS[0], 2.0, false);
    let mut legend = vec![("training episodes (10-update mean)".to_string(), COLORS[0])];
    for (i, (name, s)) in c.eval.iter().enumerate() {
        let color = COLORS[(i + 1) % COLORS.len()];
        bottom.line(&mut out, s, color, 1.5, true);
        legend.push((format!("eval {name}"), color));
    }
    for (i, (label, color)) in legend.iter().enumerate() {
        let y = 340.0 + 18.0 * i as f64;
        let _ = write!(
            out,
            r##"<line x1="705" y1="{y:.1}" x2="725" y2="{y:.1}" stroke="{color}" stroke-width="2"/><text x="730" y="{:.1}" font-size="11">{}</text>"##,
            y + 4.0,
            xml_escape(label)
        );
    }
    let _ = write!(out, r##"<text x="380" y="600" font-size="12" text-anchor="middle">env steps</text></svg>"##);
    out.push('\n');
    out
}

/// Reads `log` and writes the SVG to `svg`.
///
/// # Errors
/// [`TrainError::Io`].
pub fn write_svg(log: &Path, svg: &Path, title: &str) -> Result<(), TrainError> {
    let text = std::fs::read_to_string(log).map_err(|e| TrainError::io(log, e))?;
    std::fs::write(svg, render_svg(&parse_log(&text), title)).map_err(|e| TrainError::io(svg, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_updates_and_evals_and_draws_every_series() {
        let log = r#"{"kind":"update","env_steps":10240,"episodes":4,"mean_return":-3.5,"success_rate":0.25}
{"kind":"update","env_steps":20480,"episodes":0,"mean_return":0.0,"success_rate":0.0}
not json
{"kind":"eval","env_steps":20480,"results":[{"scenario":"s1","success_rate":0.5},{"scenario":"s2","success_rate":0.1}]}
{"kind":"update","env_steps":30720,"episodes":5,"mean_return":1.5,"success_rate":0.6}
"#;
        let c = parse_log(log);
        assert_eq!(c.returns, vec![(10240.0, -3.5), (30720.0, 1.5)], "updates without episodes are skipped");
        assert_eq!(c.success.len(), 2);
        assert_eq!(c.eval.len(), 2);
        assert_eq!(c.eval[0], ("s1".to_string(), vec![(20480.0, 0.5)]));
        let svg = render_svg(&c, "t<1>");
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        assert_eq!(svg.matches("<polyline").count(), 4 + 2, "return raw + mean, success raw + mean, two evals");
        assert!(svg.contains("eval s2") && svg.contains("t&lt;1&gt;"));
        assert_eq!(smooth(&[(0.0, 1.0), (1.0, 3.0), (2.0, 5.0)], 2), vec![(0.0, 1.0), (1.0, 2.0), (2.0, 4.0)]);
    }
}
