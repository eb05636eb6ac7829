//! Pictures of an evaluation: top-down trajectory plots of single episodes (static obstacles,
//! dynamic obstacle tracks, the drone's path, start, goal and where it hit), and the
//! success-vs-obstacle-density chart of Table III with the paper's points beside ours.
//! Plain SVG, no plotting dependency.

use dynav_proto::svg::xml_escape;
use dynav_sim::env::{Env, Outcome};
use dynav_sim::scenario::BENCHMARK_COUNTS;
use dynav_sim::world::{StaticObstacle, StaticShape, Surface};
use std::fmt::Write;

/// One episode as it was flown, for [`trajectory_svg`].
#[derive(Debug, Clone)]
pub struct Trace {
    /// Scenario name (`s1`..`s5`).
    pub scenario: String,
    /// Episode seed.
    pub seed: u64,
    /// Half the arena side, metres.
    pub half: f32,
    /// The static obstacles.
    pub statics: Vec<StaticObstacle>,
    /// Start and goal.
    pub start: [f32; 2],
    /// Goal.
    pub goal: [f32; 2],
    /// Drone positions, one per decision.
    pub drone: Vec<[f32; 2]>,
    /// Each dynamic obstacle's positions, one per decision, and its radius.
    pub dynamics: Vec<(f32, Vec<[f32; 2]>)>,
    /// How it ended (`None` while it runs).
    pub outcome: Option<Outcome>,
    /// What was hit, for a collision.
    pub hit: Option<Surface>,
}

impl Trace {
    /// Starts the trace of `env`'s current episode (call before its first step).
    pub fn begin(env: &Env) -> Self {
        let w = env.world();
        let pos = env.drone().pos;
        Self {
            scenario: env.scenario().to_string(),
            seed: env.seed(),
            half: w.half,
            statics: w.statics.clone(),
            start: env.start(),
            goal: env.goal(),
            drone: vec![[pos[0], pos[1]]],
            dynamics: w.dynamics.iter().map(|d| (d.radius, vec![d.pos])).collect(),
            outcome: None,
            hit: None,
        }
    }

    /// Adds `env`'s state after a step of the same episode.
    pub fn record(&mut self, env: &Env) {
        let pos = env.drone().pos;
        self.drone.push([pos[0], pos[1]]);
        for ((_, track), d) in self.dynamics.iter_mut().zip(&env.world().dynamics) {
            track.push(d.pos);
        }
    }
}

/// The trace as a top-down SVG picture (north up, east right, 1 m grid).
pub fn trajectory_svg(t: &Trace) -> String {
    let px_per_m = 560.0 / (2.0 * t.half.max(1.0) as f64);
    let (w, h) = (600.0, 640.0);
    let x = |p: f32| 20.0 + (p as f64 + t.half as f64) * px_per_m;
    let y = |p: f32| 60.0 + (t.half as f64 - p as f64) * px_per_m;
    let mut out = String::new();
    let outcome = match (t.outcome, t.hit) {
        (Some(Outcome::Collision), Some(s)) => format!("collision ({})", s.as_str()),
        (Some(o), _) => o.as_str().to_string(),
        (None, _) => "unfinished".into(),
    };
    let _ = write!(
        out,
        r##"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif"><rect width="100%" height="100%" fill="white"/><text x="{:.1}" y="24" font-size="15" text-anchor="middle">{} seed {}: {}</text><text x="{:.1}" y="44" font-size="10" text-anchor="middle" fill="#555">grey: static; orange: dynamic obstacle tracks (circle: last position); blue: drone ({} decisions)</text>"##,
        w / 2.0,
        xml_escape(&t.scenario),
        t.seed,
        xml_escape(&outcome),
        w / 2.0,
        t.drone.len().saturating_sub(1)
    );
    let side = 2.0 * t.half as f64 * px_per_m;
    let _ = write!(out, r##"<rect x="20" y="60" width="{side:.1}" height="{side:.1}" fill="none" stroke="#222"/>"##);
    let cells = (2.0 * t.half).floor() as i32;
    for k in 1..cells {
        let v = -t.half + k as f32;
        let _ = write!(
            out,
            r##"<line x1="{:.1}" y1="60" x2="{:.1}" y2="{:.1}" stroke="#eee"/><line x1="20" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="#eee"/>"##,
            x(v),
            x(v),
            60.0 + side,
            y(v),
            20.0 + side,
            y(v)
        );
    }
    for s in &t.statics {
        let (cx, cy) = (x(s.center[0]), y(s.center[1]));
        match s.shape {
            StaticShape::Box { hx, hy } => {
                let (bw, bh) = (2.0 * hx as f64 * px_per_m, 2.0 * hy as f64 * px_per_m);
                // SVG's y axis points down, so a counter-clockwise yaw is a negative rotation.
                let _ = write!(
                    out,
                    r##"<rect x="{:.1}" y="{:.1}" width="{bw:.1}" height="{bh:.1}" fill="#999" transform="rotate({:.1} {cx:.1} {cy:.1})"/>"##,
                    cx - bw / 2.0,
                    cy - bh / 2.0,
                    -(s.yaw as f64).to_degrees()
                );
            }
            StaticShape::Cylinder { r } => {
                let _ =
                    write!(out, r##"<circle cx="{cx:.1}" cy="{cy:.1}" r="{:.1}" fill="#999"/>"##, r as f64 * px_per_m);
            }
        }
    }
    let polyline = |pts: &[[f32; 2]]| pts.iter().map(|p| format!("{:.1},{:.1}", x(p[0]), y(p[1]))).collect::<Vec<_>>();
    for (r, track) in &t.dynamics {
        let _ = write!(
            out,
            r##"<polyline points="{}" fill="none" stroke="#f0a050" stroke-width="1" opacity="0.7"/>"##,
            polyline(track).join(" ")
        );
        if let Some(p) = track.last() {
            let _ = write!(
                out,
                r##"<circle cx="{:.1}" cy="{:.1}" r="{:.1}" fill="#f0a050" fill-opacity="0.5" stroke="#c06010"/>"##,
                x(p[0]),
                y(p[1]),
                (*r as f64 * px_per_m).max(1.5)
            );
        }
    }
    let _ = write!(
        out,
        r##"<polyline points="{}" fill="none" stroke="#1f77b4" stroke-width="2.5"/>"##,
        polyline(&t.drone).join(" ")
    );
    let _ = write!(
        out,
        r##"<circle cx="{:.1}" cy="{:.1}" r="5" fill="#1f77b4"/><text x="{:.1}" y="{:.1}" font-size="11">start</text>"##,
        x(t.start[0]),
        y(t.start[1]),
        x(t.start[0]) + 7.0,
        y(t.start[1]) - 7.0
    );
    let _ = write!(
        out,
        r##"<circle cx="{:.1}" cy="{:.1}" r="7" fill="none" stroke="#2ca02c" stroke-width="2.5"/><text x="{:.1}" y="{:.1}" font-size="11">goal</text>"##,
        x(t.goal[0]),
        y(t.goal[1]),
        x(t.goal[0]) + 9.0,
        y(t.goal[1]) - 9.0
    );
    if t.outcome == Some(Outcome::Collision) {
        if let Some(p) = t.drone.last() {
            let (cx, cy) = (x(p[0]), y(p[1]));
            let _ = write!(
                out,
                r##"<path d="M{:.1},{:.1} L{:.1},{:.1} M{:.1},{:.1} L{:.1},{:.1}" stroke="#d62728" stroke-width="3"/>"##,
                cx - 7.0,
                cy - 7.0,
                cx + 7.0,
                cy + 7.0,
                cx - 7.0,
                cy + 7.0,
                cx + 7.0,
                cy - 7.0
            );
        }
    }
    out.push_str("</svg>\n");
    out
}

/// The paper's Table III success rates (Ours) for scenarios 1..5.
pub const PAPER_SUCCESS: [f64; 5] = [1.0, 0.7, 0.5, 1.0, 0.8];

/// Obstacles per 100 m² of benchmark scenario `k` (1..=5): (dynamic + static) / 4 in the
/// 20 m x 20 m arena.
pub fn density(k: u8) -> f64 {
    let (d, s) = BENCHMARK_COUNTS[(k.clamp(1, 5) - 1) as usize];
    (d + s) as f64 / 4.0
}

/// One method's success per scenario, for [`density_svg`].
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Legend name.
    pub name: String,
    /// (scenario 1..=5, success rate) for the scenarios measured.
    pub points: Vec<(u8, f64)>,
    /// Drawn dashed (e.g. the paper's numbers, measured elsewhere).
    pub dashed: bool,
}

/// Success rate against obstacle density (obstacles per 100 m²), one line per method, with
/// each point labelled by its scenario. Scenarios of equal density (s2 and s5: 40 obstacles)
/// are offset slightly so both stay visible.
pub fn density_svg(series: &[Series], title: &str) -> String {
    const COLORS: [&str; 8] = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#17becf", "#7f7f7f"];
    let (w, h) = (900.0, 480.0);
    let (x0, y0, pw, ph) = (70.0, 50.0, 460.0, 360.0);
    let xmax = 20.0;
    let map = |d: f64, s: f64| (x0 + d / xmax * pw, y0 + ph - s * ph);
    let mut out = String::new();
    let _ = write!(
        out,
        r##"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif"><rect width="100%" height="100%" fill="white"/><text x="{:.1}" y="26" font-size="15" text-anchor="middle">{}</text><rect x="{x0}" y="{y0}" width="{pw}" height="{ph}" fill="none" stroke="#444"/>"##,
        w / 2.0,
        xml_escape(title)
    );
    for k in 0..=5 {
        let s = k as f64 / 5.0;
        let (_, py) = map(0.0, s);
        let _ = write!(
            out,
            r##"<line x1="{x0}" y1="{py:.1}" x2="{:.1}" y2="{py:.1}" stroke="#ddd"/><text x="{:.1}" y="{:.1}" font-size="11" text-anchor="end">{:.0}%</text>"##,
            x0 + pw,
            x0 - 5.0,
            py + 4.0,
            s * 100.0
        );
    }
    for d in [0.0, 5.0, 10.0, 15.0, 20.0] {
        let (px, _) = map(d, 0.0);
        let _ = write!(
            out,
            r##"<text x="{px:.1}" y="{:.1}" font-size="11" text-anchor="middle">{d:.0}</text>"##,
            y0 + ph + 15.0
        );
    }
    let _ = write!(
        out,
        r##"<text x="{:.1}" y="{:.1}" font-size="12" text-anchor="middle">obstacles per 100 m² (dynamic + static)</text><text x="{:.1}" y="{:.1}" font-size="12" text-anchor="middle" transform="rotate(-90 {:.1} {:.1})">success rate</text>"##,
        x0 + pw / 2.0,
        y0 + ph + 34.0,
        x0 - 46.0,
        y0 + ph / 2.0,
        x0 - 46.0,
        y0 + ph / 2.0
    );
    for k in 1..=5u8 {
        let (px, _) = map(density(k), 0.0);
        let _ = write!(
            out,
            r##"<text x="{px:.1}" y="{:.1}" font-size="10" fill="#777" text-anchor="middle">s{k}</text>"##,
            y0 + ph - 4.0 - if k == 5 { 11.0 } else { 0.0 }
        );
    }
    for (i, s) in series.iter().enumerate() {
        let color = COLORS[i % COLORS.len()];
        let mut pts: Vec<(f64, f64)> =
            s.points.iter().map(|&(k, r)| (density(k) + if k == 5 { 0.25 } else { 0.0 }, r)).collect();
        pts.sort_by(|a, b| a.0.total_cmp(&b.0));
        let path: Vec<String> = pts
            .iter()
            .map(|&(d, r)| {
                let (px, py) = map(d, r.clamp(0.0, 1.0));
                format!("{px:.1},{py:.1}")
            })
            .collect();
        let dash = if s.dashed { r#" stroke-dasharray="6 4""# } else { "" };
        let _ = write!(
            out,
            r##"<polyline points="{}" fill="none" stroke="{color}" stroke-width="2"{dash}/>"##,
            path.join(" ")
        );
        for p in &path {
            let (cx, cy) = p.split_once(',').unwrap_or(("0", "0"));
            let _ = write!(out, r##"<circle cx="{cx}" cy="{cy}" r="3.5" fill="{color}"/>"##);
        }
        let ly = y0 + 10.0 + 18.0 * i as f64;
        let _ = write!(
            out,
            r##"<line x1="{:.1}" y1="{ly:.1}" x2="{:.1}" y2="{ly:.1}" stroke="{color}" stroke-width="2"{dash}/><text x="{:.1}" y="{:.1}" font-size="12">{}</text>"##,
            x0 + pw + 16.0,
            x0 + pw + 40.0,
            x0 + pw + 46.0,
            ly + 4.0,
            xml_escape(&s.name)
        );
    }
    out.push_str("</svg>\n");
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use dynav_sim::config::SimConfig;
    use dynav_sim::scenario::Scenario;
    use std::sync::Arc;

    #[test]
    fn densities_follow_table_iii() {
        // (10 + 10) / 4, (20 + 20) / 4, (40 + 30) / 4, 10 / 4, 40 / 4.
        assert_eq!([1, 2, 3, 4, 5].map(density), [5.0, 10.0, 17.5, 2.5, 10.0]);
    }

    #[test]
    fn a_trace_follows_the_episode_and_draws_what_it_holds() {
        let mut env = Env::new(Arc::new(SimConfig::default()), Scenario::Benchmark(1), 7).unwrap();
        let mut t = Trace::begin(&env);
        assert_eq!((t.statics.len(), t.dynamics.len()), (10, 10));
        let mut info = None;
        for _ in 0..40 {
            let i = env.step([0.5, 0.0]);
            t.record(&env);
            if i.done() {
                info = Some(i);
                break;
            }
        }
        assert!(t.drone.len() >= 2 && t.dynamics.iter().all(|(_, tr)| tr.len() == t.drone.len()));
        let moved = (t.drone.last().unwrap()[0] - t.drone[0][0]).abs();
        assert!(moved > 0.1, "the drone's path is recorded: {moved}");
        t.outcome = Some(Outcome::Collision);
        t.hit = Some(Surface::Static);
        let svg = trajectory_svg(&t);
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        assert!(svg.contains("s1 seed 7: collision (static)"), "{info:?}");
        // One polyline per dynamic track plus the drone's; one red cross for the collision.
        assert_eq!(svg.matches("<polyline").count(), 11);
        assert_eq!(svg.matches("stroke=\"#d62728\"").count(), 1);
        let shapes = svg.matches("fill=\"#999\"").count();
        assert_eq!(shapes, 10, "every static obstacle is drawn");
    }

    #[test]
    fn the_density_chart_has_a_line_and_a_legend_per_series() {
        let ours = Series { name: "ours <PPO>".into(), points: vec![(1, 0.66), (2, 0.4), (4, 0.84)], dashed: false };
        let paper = Series { name: "paper".into(), points: (1..=5).zip(PAPER_SUCCESS).collect(), dashed: true };
        let svg = density_svg(&[ours, paper], "Table III");
        assert_eq!(svg.matches("<polyline").count(), 2);
        assert_eq!(svg.matches("<circle").count(), 8);
        assert!(svg.contains("ours &lt;PPO&gt;"), "legend text is escaped");
        assert_eq!(svg.matches("stroke-dasharray").count(), 2, "the paper's line and its legend entry");
    }
}
