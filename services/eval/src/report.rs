//! `dynav report`: the paper's Table III (and the obstacle-speed sweep of Table IV) measured by
//! this project's harness, written as markdown with the paper's numbers beside ours.

use crate::harness::ScenarioResult;
use dynav_sim::scenario::BENCHMARK_COUNTS;
use std::fmt::Write;

/// One row of the paper's Table III.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PaperRow {
    /// Method as the paper names it.
    pub method: &'static str,
    /// Success, %.
    pub eta: f64,
    /// Processing time per step, ms.
    pub t_p: f64,
    /// Average speed, m/s (`None`: the paper prints "/").
    pub v_a: Option<f64>,
    /// Path ratio R_l (`None`: "/").
    pub r_l: Option<f64>,
}

const fn row(method: &'static str, eta: f64, t_p: f64, v_a: Option<f64>, r_l: Option<f64>) -> PaperRow {
    PaperRow { method, eta, t_p, v_a, r_l }
}

/// The paper's Table III, scenarios 1..5 (10 goals each, i5-13600KF + RTX 4060 Ti).
pub const PAPER_TABLE_III: [[PaperRow; 4]; 5] = [
    [
        row("Ours", 100.0, 3.4, Some(4.1), Some(10.6)),
        row("FAPP", 70.0, 11.8, Some(1.9), Some(8.5)),
        row("DRL-VO", 40.0, 5.4, Some(1.4), Some(11.8)),
        row("UAV DQN", 50.0, 5.2, Some(2.0), Some(25.4)),
    ],
    [
        row("Ours", 70.0, 3.8, Some(4.5), Some(9.4)),
        row("FAPP", 50.0, 20.7, Some(1.8), Some(10.3)),
        row("DRL-VO", 40.0, 5.8, Some(1.5), Some(10.3)),
        row("UAV DQN", 10.0, 5.9, Some(2.0), Some(12.5)),
    ],
    [
        row("Ours", 50.0, 5.2, Some(3.8), Some(13.0)),
        row("FAPP", 30.0, 35.0, Some(1.5), Some(9.4)),
        row("DRL-VO", 20.0, 6.9, Some(1.1), Some(8.8)),
        row("UAV DQN", 0.0, 7.1, None, None),
    ],
    [
        row("Ours", 100.0, 2.9, Some(4.8), Some(8.6)),
        row("FAPP", 100.0, 10.7, Some(1.7), Some(8.9)),
        row("DRL-VO", 90.0, 5.0, Some(1.4), Some(13.7)),
        row("UAV DQN", 90.0, 4.7, Some(2.0), Some(16.7)),
    ],
    [
        row("Ours", 80.0, 3.5, Some(3.8), Some(9.5)),
        row("FAPP", 40.0, 25.6, Some(1.8), Some(9.3)),
        row("DRL-VO", 60.0, 5.5, Some(1.7), Some(10.7)),
        row("UAV DQN", 20.0, 5.4, Some(2.0), Some(9.7)),
    ],
];

/// The paper's Table IV: success on scenario 3 at mean dynamic-obstacle speeds 1, 2, 3 m/s,
/// with its reward and without the dynamic-obstacle term, %.
pub const PAPER_TABLE_IV: [(f64, f64, f64); 3] = [(1.0, 60.0, 50.0), (2.0, 50.0, 30.0), (3.0, 40.0, 20.0)];

/// One method's results, for the tables.
#[derive(Debug, Clone)]
pub struct Method {
    /// Name in the table.
    pub name: String,
    /// Its result per scenario (any subset of s1..s5).
    pub results: Vec<ScenarioResult>,
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("/".into(), |v| format!("{v:.digits$}"))
}

/// Table III as markdown: per scenario our methods (success with its 95 % Wilson interval,
/// collisions by what was hit, t_p, v_a of the successful flights, R_l) and then the paper's rows.
pub fn table_iii(methods: &[Method]) -> String {
    let mut s = String::from(
        "| scenario | method | success η [95 % interval] | collisions static / dynamic / wall | timeouts | t_p (ms) | v_a (m/s) | R_l |\n|---|---|---|---|---|---|---|---|\n",
    );
    for k in 1..=5u8 {
        let (dy, st) = BENCHMARK_COUNTS[(k - 1) as usize];
        let label = format!("s{k} ({dy} dynamic + {st} static)");
        for m in methods {
            let Some(r) = m.results.iter().find(|r| r.scenario == format!("s{k}")) else { continue };
            let (lo, hi) = r.success_interval();
            let a = &r.summary;
            let _ = writeln!(
                s,
                "| {label} | {} | {:.0} % [{:.0}, {:.0}] | {:.0} / {:.0} / {:.0} % | {:.0} % | {:.2} | {} | {} |",
                m.name,
                a.success_rate * 100.0,
                lo * 100.0,
                hi * 100.0,
                a.static_collision_rate * 100.0,
                a.dynamic_collision_rate * 100.0,
                a.wall_collision_rate * 100.0,
                a.timeout_rate * 100.0,
                r.processing.t_p_ms,
                if a.success_rate > 0.0 { format!("{:.2}", a.average_speed) } else { "/".into() },
                if a.success_rate > 0.0 { format!("{:.2}", a.path_ratio) } else { "/".into() },
            );
        }
        for p in &PAPER_TABLE_III[(k - 1) as usize] {
            let _ = writeln!(
                s,
                "| {label} | paper: {} | {:.0} % (10 goals) | – | – | {:.1} | {} | {} |",
                p.method,
                p.eta,
                p.t_p,
                opt(p.v_a, 1),
                opt(p.r_l, 1)
            );
        }
    }
    s
}

/// One line per scenario where `ours` is below the paper's own method, and by how much.
pub fn below_paper(ours: &Method) -> Vec<String> {
    ours.results
        .iter()
        .filter_map(|r| {
            let k: usize = r.scenario.trim_start_matches('s').parse().ok()?;
            let paper = PAPER_TABLE_III.get(k.checked_sub(1)?)?[0].eta;
            let got = r.summary.success_rate * 100.0;
            (got < paper).then(|| {
                format!("{}: {got:.0} % against the paper's {paper:.0} % ({:+.0} points)", r.scenario, got - paper)
            })
        })
        .collect()
}

/// The obstacle-speed sweep: success on scenario 3 per mean speed, one column per named sweep
/// (the speeds are the first column's; a sweep without a speed gets a dash), beside the paper's
/// two reward variants.
pub fn table_iv(columns: &[(String, Vec<(f64, ScenarioResult)>)]) -> String {
    let mut s = String::from("| mean dynamic-obstacle speed |");
    for (name, _) in columns {
        let _ = write!(s, " {name} [95 % interval] |");
    }
    s.push_str(" paper: original reward | paper: without r_d |\n|---|");
    s.push_str(&"---|".repeat(columns.len() + 2));
    s.push('\n');
    let speeds: Vec<f64> = columns.first().map(|(_, rows)| rows.iter().map(|r| r.0).collect()).unwrap_or_default();
    for speed in speeds {
        let _ = write!(s, "| {speed:.0} m/s |");
        for (_, rows) in columns {
            match rows.iter().find(|(v, _)| (v - speed).abs() < 1e-9) {
                Some((_, r)) => {
                    let (lo, hi) = r.success_interval();
                    let _ =
                        write!(s, " {:.0} % [{:.0}, {:.0}] |", r.summary.success_rate * 100.0, lo * 100.0, hi * 100.0);
                }
                None => s.push_str(" – |"),
            }
        }
        let paper = PAPER_TABLE_IV.iter().find(|p| (p.0 - speed).abs() < 1e-9);
        let _ = writeln!(
            s,
            " {} | {} |",
            paper.map_or("–".into(), |p| format!("{:.0} %", p.1)),
            paper.map_or("–".into(), |p| format!("{:.0} %", p.2)),
        );
    }
    s
}

/// One line per speed of the reward ablation: the static form's success minus r_d's, in points,
/// whether their 95 % intervals overlap, and the paper's difference at that speed.
pub fn ablation_verdict(r_d: &[(f64, ScenarioResult)], static_form: &[(f64, ScenarioResult)]) -> String {
    let mut s = String::new();
    for (speed, a) in r_d {
        let Some((_, b)) = static_form.iter().find(|(v, _)| (v - speed).abs() < 1e-9) else { continue };
        let ((alo, ahi), (blo, bhi)) = (a.success_interval(), b.success_interval());
        let diff = (b.summary.success_rate - a.summary.success_rate) * 100.0;
        let apart = blo > ahi || alo > bhi;
        let paper = PAPER_TABLE_IV
            .iter()
            .find(|p| (p.0 - speed).abs() < 1e-9)
            .map_or(String::new(), |p| format!("; the paper: {:+.0}", p.2 - p.1));
        let _ = writeln!(
            s,
            "- {speed:.0} m/s: the static form {diff:+.0} points against r_d ({}){paper}",
            if apart { "the intervals apart" } else { "the intervals overlap: level" }
        );
    }
    s
}

/// The ball-dodge table (paper Sec. IV-C): per ball speed, each method's dodge rate (trials in
/// which every ball passed without a hit) with its 95 % Wilson interval. `rows` are (ball speed
/// in m/s, one result per name of `methods`, in that order).
pub fn dodge_table(methods: &[String], rows: &[(u8, Vec<ScenarioResult>)]) -> String {
    let mut s = String::from("| ball speed |");
    for m in methods {
        let _ = write!(s, " {m} |");
    }
    s.push_str("\n|---|");
    s.push_str(&"---|".repeat(methods.len()));
    s.push('\n');
    for (speed, results) in rows {
        let _ = write!(s, "| {speed} m/s |");
        for r in results {
            let (lo, hi) = r.success_interval();
            let _ = write!(s, " {:.0} % [{:.0}, {:.0}] |", r.summary.success_rate * 100.0, lo * 100.0, hi * 100.0);
        }
        s.push('\n');
    }
    s
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::harness::Processing;
    use dynav_sim::service::aggregate;

    #[test]
    fn the_dodge_table_has_a_row_per_speed_and_a_column_per_method() {
        let names = vec!["PPO".to_string(), "`hover` planner".to_string()];
        let rows = vec![
            (2, vec![result("dodge-hover-2", 98, 100), result("dodge-hover-2", 0, 100)]),
            (8, vec![result("dodge-hover-8", 50, 100), result("dodge-hover-8", 0, 100)]),
        ];
        let t = dodge_table(&names, &rows);
        let lines: Vec<&str> = t.lines().collect();
        assert_eq!(lines[0], "| ball speed | PPO | `hover` planner |");
        assert_eq!(lines[1], "|---|---|---|");
        // Wilson intervals by hand: 98/100 -> [93.0, 99.4] %, 0/100 -> [0, 3.7] %, 50/100 -> [40.4, 59.6] %.
        assert_eq!(lines[2], "| 2 m/s | 98 % [93, 99] | 0 % [0, 4] |");
        assert_eq!(lines[3], "| 8 m/s | 50 % [40, 60] | 0 % [0, 4] |");
        assert_eq!(lines.len(), 4);
    }

    fn result(scenario: &str, successes: usize, n: usize) -> ScenarioResult {
        let mut r = ScenarioResult {
            scenario: scenario.into(),
            summary: aggregate(std::iter::empty()),
            versions: [0, 0],
            processing: Processing::default(),
        };
        r.summary.episodes = n;
        r.summary.success_rate = successes as f64 / n as f64;
        r.summary.collision_rate = 1.0 - r.summary.success_rate;
        r.summary.dynamic_collision_rate = r.summary.collision_rate;
        r.processing.t_p_ms = 0.25;
        r
    }

    #[test]
    fn table_iii_puts_our_rows_before_the_papers_with_intervals() {
        let m = Method { name: "PPO".into(), results: vec![result("s1", 58, 100), result("s3", 0, 100)] };
        let t = table_iii(&[m]);
        // 58 of 100: Wilson [48.2, 67.2] (hand-computed in eval's test).
        assert!(t.contains("| s1 (10 dynamic + 10 static) | PPO | 58 % [48, 67] | 0 / 42 / 0 % | 0 % | 0.25 |"), "{t}");
        // A method that never succeeds has no speed or path ratio, like the paper's "/".
        assert!(t.contains("| s3 (40 dynamic + 30 static) | PPO | 0 % [0, 4] |") && t.contains("| / | / |"), "{t}");
        assert!(t.contains("| s3 (40 dynamic + 30 static) | paper: UAV DQN | 0 % (10 goals) | – | – | 7.1 | / | / |"));
        assert_eq!(t.matches("paper: Ours").count(), 5);
        let s1 = t.find("| s1 (10 dynamic + 10 static) | PPO").unwrap();
        assert!(s1 < t.find("paper: Ours").unwrap(), "ours first");
    }

    #[test]
    fn below_paper_names_each_shortfall() {
        let m = Method { name: "PPO".into(), results: vec![result("s1", 100, 100), result("s2", 40, 100)] };
        assert_eq!(below_paper(&m), vec!["s2: 40 % against the paper's 70 % (-30 points)".to_string()]);
    }

    #[test]
    fn the_ablation_verdict_gives_the_difference_and_whether_the_intervals_overlap() {
        let r_d = vec![(1.0, result("s3", 31, 100)), (2.0, result("s3", 22, 100)), (2.5, result("s3", 5, 100))];
        let sf = vec![(1.0, result("s3", 60, 100)), (2.0, result("s3", 28, 100))];
        let v = ablation_verdict(&r_d, &sf);
        // 31/100 is [23, 41] %, 60/100 [50, 69] %: apart. 22 and 28 overlap. The paper: 50 - 60
        // and 30 - 50.
        assert!(
            v.contains("- 1 m/s: the static form +29 points against r_d (the intervals apart); the paper: -10"),
            "{v}"
        );
        assert!(
            v.contains("- 2 m/s: the static form +6 points against r_d (the intervals overlap: level); the paper: -20"),
            "{v}"
        );
        assert_eq!(v.lines().count(), 2, "a speed only one side measured is left out: {v}");
    }

    #[test]
    fn table_iv_lines_up_with_the_papers_speeds() {
        let ours = ("PPO".to_string(), vec![(1.0, result("s3", 30, 100)), (2.5, result("s3", 20, 100))]);
        let t = table_iv(std::slice::from_ref(&ours));
        assert!(t.contains("| 1 m/s | 30 % ["), "{t}");
        assert!(t.contains("| 60 % | 50 % |"), "{t}");
        assert!(t.contains("| – | – |"), "a speed the paper did not measure: {t}");
        // A second column, missing one speed.
        let ablation = ("static form".to_string(), vec![(1.0, result("s3", 10, 100))]);
        let t = table_iv(&[ours, ablation]);
        assert!(t.starts_with("| mean dynamic-obstacle speed | PPO [95 % interval] | static form [95 % interval] |"));
        assert!(t.contains("|---|---|---|---|---|\n"), "{t}");
        assert!(t.contains("| 1 m/s | 30 % [") && t.contains("| 10 % ["), "{t}");
        assert_eq!(t.matches(" – |").count(), 3, "the missing speed and the paper's two: {t}");
    }
}
