//! `dynav report`: regenerates `docs/results/` (Table III with every baseline, the obstacle-speed
//! sweep of Table IV, the ball dodge, the density chart and trajectory plots) from this build. Wiring only: the
//! harness is `dynav_eval::harness`, the tables `dynav_eval::report`, the pictures
//! `dynav_eval::plot`.

use crate::load_config;
use anyhow::{Context, Result};
use clap::Args;
use dynav_eval::plot::{density_svg, trajectory_svg, Series, PAPER_SUCCESS};
use dynav_eval::report::{below_paper, dodge_table, table_iii, table_iv, Method};
use dynav_eval::{evaluate_model_file, evaluate_pilot, EvalSet, Evaluation};
use dynav_proto::stop::Stop;
use dynav_sim::config::BenchmarkConfig;
use dynav_sim::planner::Pilot;
use dynav_sim::scenario::{Dodge, Scenario};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Regenerate docs/results: Table III (the model and every baseline), Table IV's speed sweep, the
/// ball dodge, the density chart and trajectory plots, with the command and commit that made them.
#[derive(Args, Debug)]
pub struct ReportArgs {
    /// ONNX model to report (default: models/dynav-default/policy.onnx).
    #[arg(long, value_name = "FILE", default_value = "models/dynav-default/policy.onnx")]
    pub model: PathBuf,
    /// Output directory.
    #[arg(long, value_name = "DIR", default_value = "docs/results")]
    pub out: PathBuf,
    /// Episodes per scenario and method.
    #[arg(long, default_value_t = 100)]
    pub episodes: usize,
    /// Base of the fixed seed set.
    #[arg(long, default_value_t = 1000)]
    pub seed: u64,
    /// Envs per scenario.
    #[arg(long, default_value_t = 20)]
    pub envs: usize,
    /// Baselines, comma-separated.
    #[arg(long, default_value = "hover,straight,sensor,fapp,privileged", value_delimiter = ',')]
    pub planners: Vec<String>,
    /// Learned baselines of Table III, `NAME=FILE` (ONNX models trained by the project's own
    /// commands, models/baselines/); a file that does not exist yet is listed as not trained.
    #[arg(
        long,
        value_name = "NAME=FILE",
        value_delimiter = ',',
        default_value = "DRL-VO-style PPO=models/baselines/drl-vo/policy.onnx,Double-DQN=models/baselines/dqn/policy.onnx"
    )]
    pub learned: Vec<String>,
    /// The Table IV reward ablation, `R_D_MODEL,STATIC_FORM_MODEL`: the same recipe trained with
    /// the paper's r_d and with `dynamic_penalty = "static_form"`, both swept like the model.
    #[arg(
        long,
        value_name = "FILE,FILE",
        value_delimiter = ',',
        default_value = "models/experiments/base-5m/policy.onnx,models/baselines/ablation-static-form/policy.onnx"
    )]
    pub ablation: Vec<PathBuf>,
    /// Mean dynamic-obstacle speeds of the Table IV sweep (scenario 3), m/s.
    #[arg(long, default_value = "1,2,3", value_delimiter = ',')]
    pub speeds: Vec<f64>,
    /// Ball speeds of the ball-dodge trials (paper Sec. IV-C), m/s; empty to skip them.
    #[arg(long, default_value = "2,3,4,5,6,7,8", value_delimiter = ',')]
    pub dodge_speeds: Vec<u8>,
    /// Episodes drawn per scenario for the model.
    #[arg(long, default_value_t = 2)]
    pub traces: usize,
    /// Simulator config (TOML); default: the embedded one.
    #[arg(long, value_name = "FILE")]
    pub sim_config: Option<PathBuf>,
}

fn git(args: &[&str]) -> Option<String> {
    let out = std::process::Command::new("git").args(args).output().ok()?;
    out.status.success().then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

/// `dynav report`.
pub fn report(args: ReportArgs, rt: tokio::runtime::Runtime) -> Result<()> {
    let sim = load_config(&args.sim_config)?;
    let stop = Stop::new();
    let scenarios: Vec<Scenario> = (1..=5).map(Scenario::Benchmark).collect();
    let sets = |sim: &Arc<dynav_sim::config::SimConfig>, traces: usize, which: &[Scenario]| -> Vec<EvalSet> {
        which
            .iter()
            .map(|&sc| EvalSet {
                traces,
                progress: crate::train_cmd::progress_bar(format!("report {sc}")),
                ..EvalSet::new(sim.clone(), sc, args.episodes, args.envs, args.seed)
            })
            .collect()
    };
    let base = Arc::new(sim.clone());
    let progress = |who: &str, e: &Evaluation| {
        eprintln!("report: {who} {}: success {:.1}%", e.result.scenario, e.result.summary.success_rate * 100.0)
    };
    eprintln!("report: model {} on s1..s5, {} episodes each ...", args.model.display(), args.episodes);
    let (policy, evals) =
        evaluate_model_file(&args.model, &sets(&base, args.traces, &scenarios), &stop, &rt, |e| progress("model", e))
            .with_context(|| format!("evaluating {}", args.model.display()))?;
    let ours_name = format!("PPO `{policy}`");
    let mut traces = Vec::new();
    let mut methods = vec![Method {
        name: ours_name.clone(),
        results: evals
            .into_iter()
            .map(|e| {
                traces.extend(e.traces);
                e.result
            })
            .collect(),
    }];
    let mut untrained = Vec::new();
    for entry in args.learned.iter().filter(|e| !e.trim().is_empty()) {
        let (name, file) = entry.split_once('=').with_context(|| format!("--learned {entry:?}: expected NAME=FILE"))?;
        let file = PathBuf::from(file);
        if !file.exists() {
            untrained.push(format!("{name} (`{}` not trained yet)", file.display()));
            continue;
        }
        let (policy, evals) =
            evaluate_model_file(&file, &sets(&base, 0, &scenarios), &stop, &rt, |e| progress(name, e))
                .with_context(|| format!("evaluating {}", file.display()))?;
        methods.push(Method {
            name: format!("{name} `{policy}`"),
            results: evals.into_iter().map(|e| e.result).collect(),
        });
    }
    for name in &args.planners {
        let pilot: Pilot = name.parse()?;
        let mut results = Vec::new();
        for set in sets(&base, 0, &scenarios) {
            if let Some(e) = evaluate_pilot(&pilot, &set, &stop)? {
                progress(name, &e);
                results.push(e.result);
            }
        }
        methods.push(Method { name: format!("`{name}` planner"), results });
    }
    // Table IV: the model, then the reward-ablation pair when both are trained.
    let sweep_of = |model: &Path, who: &str| -> Result<Vec<(f64, dynav_eval::ScenarioResult)>> {
        let mut sweep = Vec::new();
        for &speed in &args.speeds {
            let mut s = sim.clone();
            s.benchmark = BenchmarkConfig::with_mean_speed(speed as f32);
            let (_, e) =
                evaluate_model_file(model, &sets(&Arc::new(s), 0, &[Scenario::Benchmark(3)]), &stop, &rt, |e| {
                    progress(&format!("{who} at {speed} m/s"), e)
                })
                .with_context(|| format!("evaluating {}", model.display()))?;
            sweep.extend(e.into_iter().map(|e| (speed, e.result)));
        }
        Ok(sweep)
    };
    let mut sweeps = vec![(ours_name.clone(), sweep_of(&args.model, "model")?)];
    anyhow::ensure!(args.ablation.len() == 2, "--ablation takes two models, R_D_MODEL,STATIC_FORM_MODEL");
    let ablation_trained = args.ablation.iter().all(|p| p.exists());
    if ablation_trained {
        for (label, file) in ["with r_d", "static form (no r_d)"].iter().zip(&args.ablation) {
            sweeps.push((format!("ablation: {label} (`{}`)", file.display()), sweep_of(file, label)?));
        }
    }
    // Ball dodge: the model (one policy server for every speed), then the baseline that does not
    // dodge (hovering: `hover`; flying: `straight`) and the sensor-only `fapp` planner, on the same
    // trials.
    let mut dodge = Vec::new();
    for flying in [false, true] {
        let baseline = if flying { "straight" } else { "hover" };
        let methods = vec![ours_name.clone(), format!("`{baseline}` planner"), "`fapp` planner".to_string()];
        let pilots: Vec<Pilot> = [baseline, "fapp"].iter().map(|n| n.parse()).collect::<Result<_, _>>()?;
        let trials: Vec<Scenario> =
            args.dodge_speeds.iter().map(|&speed| Scenario::Dodge(Dodge { speed, flying })).collect();
        let trial_sets = sets(&base, 0, &trials);
        let (_, model) = evaluate_model_file(&args.model, &trial_sets, &stop, &rt, |e| progress("model", e))?;
        let mut rows = Vec::new();
        for ((&speed, set), e) in args.dodge_speeds.iter().zip(&trial_sets).zip(model) {
            let mut results = vec![e.result];
            for (pilot, name) in pilots.iter().zip(&methods[1..]) {
                if let Some(e) = evaluate_pilot(pilot, set, &stop)? {
                    progress(name, &e);
                    results.push(e.result);
                }
            }
            rows.push((speed, results));
        }
        dodge.push(DodgeTable { flying, methods, rows });
    }
    let tables = Tables { methods: &methods, untrained: &untrained, sweeps: &sweeps, ablation_trained, dodge: &dodge };
    write(&args, &tables, &traces, &ours_name)?;
    outln!("report written to {}", args.out.display());
    Ok(())
}

fn write_file(path: &Path, text: &str) -> Result<()> {
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

/// The ball-dodge results of the hovering or the flying drone: the methods, and rows of (ball
/// speed, one result per method).
#[derive(Debug)]
struct DodgeTable {
    flying: bool,
    methods: Vec<String>,
    rows: Vec<(u8, Vec<dynav_eval::ScenarioResult>)>,
}

/// Everything measured, for the writer.
struct Tables<'a> {
    /// Table III: the model, the learned baselines, the planners.
    methods: &'a [Method],
    /// Learned baselines whose model does not exist yet.
    untrained: &'a [String],
    /// Table IV: the model's sweep, then the ablation pair's if trained.
    sweeps: &'a [(String, Vec<(f64, dynav_eval::ScenarioResult)>)],
    /// The ablation pair is in `sweeps`.
    ablation_trained: bool,
    /// The ball dodge.
    dodge: &'a [DodgeTable],
}

fn write(args: &ReportArgs, tables: &Tables<'_>, traces: &[dynav_eval::plot::Trace], ours: &str) -> Result<()> {
    let (methods, dodge) = (tables.methods, tables.dodge);
    let out = &args.out;
    let pics = out.join("trajectories");
    std::fs::create_dir_all(&pics).with_context(|| format!("creating {}", pics.display()))?;
    let mut series: Vec<Series> = methods
        .iter()
        .filter(|m| !m.name.starts_with("`hover`"))
        .map(|m| Series {
            name: m.name.replace('`', ""),
            points: m
                .results
                .iter()
                .filter_map(|r| Some((r.scenario.trim_start_matches('s').parse().ok()?, r.summary.success_rate)))
                .collect(),
            dashed: false,
        })
        .collect();
    series.push(Series { name: "paper: Ours".into(), points: (1..=5).zip(PAPER_SUCCESS).collect(), dashed: true });
    let fapp: Vec<(u8, f64)> =
        dynav_eval::report::PAPER_TABLE_III.iter().zip(1u8..).map(|(rows, k)| (k, rows[1].eta / 100.0)).collect();
    series.push(Series { name: "paper: FAPP".into(), points: fapp, dashed: true });
    write_file(&out.join("density.svg"), &density_svg(&series, "Table III: success against obstacle density"))?;
    let mut pictures = Vec::new();
    for t in traces {
        let name = format!("{}-{}.svg", t.scenario, t.seed);
        write_file(&pics.join(&name), &trajectory_svg(t))?;
        pictures.push(name);
    }
    let commit = git(&["rev-parse", "--short", "HEAD"]).unwrap_or_else(|| "unknown".into());
    // Changes to the sources, not to the report's own output (written just before this).
    let exclude = format!(":(exclude){}", out.display());
    let dirty =
        git(&["status", "--porcelain", "--untracked-files=no", "--", ".", &exclude]).is_some_and(|s| !s.is_empty());
    let mut md = String::new();
    let _ = writeln!(md, "# Results: the paper's Table III and Table IV, measured here\n");
    let _ = writeln!(
        md,
        "Regenerated by `dynav report --model {} --episodes {} --seed {}` at commit `{commit}`{}. \
         Every method flies the same {} episodes per scenario (seeds from {}, deterministic actions); \
         t_p is measured on this machine (2 CPU cores, no GPU) per decision. The paper's rows are its own \
         numbers (10 goals per scenario, i5-13600KF + RTX 4060 Ti).\n",
        args.model.display(),
        args.episodes,
        args.seed,
        if dirty { " with uncommitted changes" } else { "" },
        args.episodes,
        args.seed
    );
    let _ = writeln!(md, "## Table III\n\n{}", table_iii(methods));
    let short = methods.first().map(below_paper).unwrap_or_default();
    if short.is_empty() {
        let _ = writeln!(md, "{ours} is at or above the paper's success on every scenario.\n");
    } else {
        let _ = writeln!(md, "**Where {ours} is below the paper:**\n");
        for l in short {
            let _ = writeln!(md, "- {l}");
        }
        md.push('\n');
    }
    if !tables.untrained.is_empty() {
        let _ = writeln!(
            md,
            "Not yet in the table: {}. The paper's {} shown.\n",
            tables.untrained.join(", "),
            if tables.untrained.len() == 1 { "row for it is" } else { "rows for them are" }
        );
    }
    let _ = writeln!(
        md,
        "The learned baselines are trained by this repository's own commands with the configs in \
         `models/baselines/` (their README gives each reward as weights of ours).\n\n\
         ![success against obstacle density](density.svg)\n"
    );
    let _ = writeln!(
        md,
        "## Table IV: scenario 3 at other obstacle speeds\n\nThe speeds of the dynamic obstacles are \
         drawn from [0, 2 × mean] (`dynav eval --obstacle-speed MEAN`). The first column is the model above. {}\n\n{}",
        if tables.ablation_trained {
            "The ablation pair is the paper-faithful PPO recipe trained twice at the same seed and budget, \
             with the paper's r_d and with `dynamic_penalty = \"static_form\"` (r_o's form for the dynamic \
             obstacles)."
        } else {
            "The reward ablation (the same recipe trained with `dynamic_penalty = \"static_form\"`, \
             `models/baselines/ablation-static-form/`) has not been trained yet, so only the paper has that column."
        },
        table_iv(tables.sweeps)
    );
    if tables.ablation_trained {
        if let [_, (_, r_d), (_, static_form)] = tables.sweeps {
            let _ = writeln!(
                md,
                "The ablation pair, static form against r_d (the paper's difference beside it):\n\n{}",
                dynav_eval::report::ablation_verdict(r_d, static_form)
            );
        }
    }
    let _ = writeln!(md, "## Trajectories\n\nThe first episodes of each scenario flown by {ours} (grey: static obstacles, orange: dynamic obstacle tracks, blue: the drone, red cross: a collision).\n");
    for p in &pictures {
        let _ = writeln!(md, "![{p}](trajectories/{p})");
    }
    let _ = writeln!(
        md,
        "\n## Ball dodge (paper Sec. IV-C)\n\nBalls of 0.1-0.3 m are thrown at the drone from 3-10 m, one or \
         two at a time (equally often), aimed where the drone will be after the ball's flight time (not \
         past its goal) with an aim error under 0.1 m, so a drone that keeps its course is hit. A trial \
         succeeds when every ball has passed without a hit (`dynav eval --scenarios dodge-hover-V` / \
         `dodge-fly-V`). {} trials per speed and method, seeds from {}. The paper reports dodging balls \
         of up to 6 m/s in the real world, one or two at a time, hovering and while flying at about \
         2 m/s; it gives no rates.\n",
        args.episodes, args.seed
    );
    for t in dodge.iter().filter(|t| !t.rows.is_empty()) {
        let intro = if t.flying {
            "**Flying to a goal 20 m away** (the balls come after 2 s, aimed ahead; at most 3 s of ball \
             flight). The policy flies at its own speed (about 4 m/s), faster than the paper's 2 m/s:"
        } else {
            "**Hovering at its goal** (start = goal; the balls come after 1 s):"
        };
        let _ = writeln!(md, "{intro}\n\n{}", dodge_table(&t.methods, &t.rows));
    }
    write_file(&out.join("README.md"), &md)?;
    let ball_dodge: Vec<serde_json::Value> = dodge
        .iter()
        .map(|t| {
            serde_json::json!({
                "mode": if t.flying { "flying" } else { "hovering" },
                "methods": t.methods,
                "rows": t.rows.iter().map(|(v, r)| serde_json::json!({ "ball_speed": v, "results": r })).collect::<Vec<_>>(),
            })
        })
        .collect();
    let json = serde_json::json!({
        "command": format!("dynav report --model {} --episodes {} --seed {}", args.model.display(), args.episodes, args.seed),
        "commit": commit,
        "dirty": dirty,
        "methods": methods.iter().map(|m| serde_json::json!({ "name": m.name, "results": m.results })).collect::<Vec<_>>(),
        "table_iv": tables.sweeps.first().map(|(_, rows)| rows.iter().map(|(s, r)| serde_json::json!({ "mean_speed": s, "result": r })).collect::<Vec<_>>()),
        "table_iv_ablation": tables.sweeps.iter().skip(1).map(|(name, rows)| serde_json::json!({
            "name": name,
            "rows": rows.iter().map(|(s, r)| serde_json::json!({ "mean_speed": s, "result": r })).collect::<Vec<_>>(),
        })).collect::<Vec<_>>(),
        "ball_dodge": ball_dodge,
    });
    write_file(&out.join("results.json"), &serde_json::to_string_pretty(&json)?)
}
