//! Tuning aid for the `sensor` planner (`dynav_sim::planner::SensorPlanner`): flies its default
//! with some fields overridden on s1..s5 of the seed set and prints each scenario's success,
//! collisions, timeouts and speed, and the sum of the successes. Tune on seed sets other than
//! the benchmark's (1000) and the choice set's (7000), e.g. 5000 and 6000:
//!
//!     cargo run --release -p dynav-eval --example sensor_sweep -- 5000 100 horizon_s=2.0 rate_lag=3
use dynav_eval::harness::{evaluate_pilot, EvalSet};
use dynav_proto::stop::Stop;
use dynav_sim::config::SimConfig;
use dynav_sim::planner::{Pilot, SensorPlanner};
use dynav_sim::scenario::Scenario;
use std::sync::Arc;

const USAGE: &str =
    "usage: sensor_sweep SEED EPISODES [key=value ...]; keys: rate_lag headings speeds (comma-separated) \
horizon_s collision_m clearance_m lag_s gain braking w_collision w_clearance w_turn w_overspeed";

fn number<T: std::str::FromStr>(what: &str, v: &str) -> Result<T, String> {
    v.parse().map_err(|_| format!("{what}: cannot read {v:?} as a number"))
}

fn planner(overrides: &[String]) -> Result<SensorPlanner, String> {
    let mut p = SensorPlanner::default();
    for kv in overrides {
        let (k, v) = kv.split_once('=').ok_or_else(|| format!("{kv:?} is not key=value"))?;
        match k {
            "rate_lag" => p.rate_lag = number(k, v)?,
            "headings" => p.headings = number(k, v)?,
            "speeds" => p.speeds = v.split(',').map(|s| number(k, s)).collect::<Result<_, _>>()?,
            "horizon_s" => p.horizon_s = number(k, v)?,
            "collision_m" => p.collision_m = number(k, v)?,
            "clearance_m" => p.clearance_m = number(k, v)?,
            "lag_s" => p.lag_s = number(k, v)?,
            "gain" => p.gain = number(k, v)?,
            "braking" => p.braking = number(k, v)?,
            "w_collision" => p.w_collision = number(k, v)?,
            "w_clearance" => p.w_clearance = number(k, v)?,
            "w_turn" => p.w_turn = number(k, v)?,
            "w_overspeed" => p.w_overspeed = number(k, v)?,
            _ => return Err(format!("unknown key {k:?}")),
        }
    }
    Ok(p)
}

fn run(args: &[String]) -> Result<String, String> {
    let [seed, episodes, overrides @ ..] = args else { return Err("missing SEED or EPISODES".into()) };
    let (seed, episodes): (u64, usize) = (number("SEED", seed)?, number("EPISODES", episodes)?);
    let pilot = Pilot::Sensor(planner(overrides)?);
    let sim = Arc::new(SimConfig::default());
    let stop = Stop::new();
    let (mut sum, mut line) = (0.0, String::new());
    for n in 1..=5u8 {
        let set = EvalSet::new(sim.clone(), Scenario::Benchmark(n), episodes, 20, seed);
        let e = evaluate_pilot(&pilot, &set, &stop).map_err(|e| e.to_string())?.ok_or("stopped")?;
        let a = &e.result.summary;
        sum += 100.0 * a.success_rate;
        line += &format!(
            " s{n} {:.1} (static {:.1} dynamic {:.1} timeout {:.1} v {:.2})",
            100.0 * a.success_rate,
            100.0 * a.static_collision_rate,
            100.0 * a.dynamic_collision_rate,
            100.0 * a.timeout_rate,
            a.average_speed
        );
    }
    Ok(format!("sum {sum:.1} |{line} | {}", overrides.join(" ")))
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match run(&args) {
        Ok(line) => println!("{line}"),
        Err(e) => {
            eprintln!("sensor_sweep: {e}\n{USAGE}");
            std::process::exit(2);
        }
    }
}
