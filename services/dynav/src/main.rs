//! `dynav`: the one command line of the dynav services. It only wires the libraries together.

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};
use dynav_cli::bridge_cmd;
use dynav_cli::signals;
use dynav_cli::{runtime, ZenohArgs};
use dynav_sim::config::SimConfig;
use std::path::PathBuf;

// `out!` and `outln!` (stdout that a closed pipe ends quietly), shared with `dynav-bridge`.
#[macro_use]
extern crate dynav_cli;

mod demo_cmd;
mod learner_cmd;
mod record_cmd;
mod report_cmd;
mod serve_cmd;
mod sitl_cmd;
mod train_cmd;

/// mimalloc, not glibc's malloc: the learner's conv buffers are freed and reallocated on every
/// op, and glibc returns them to the kernel each time (README, "The policy server", below the burn
/// forward-pass table). Without the `mimalloc` feature (on by default) the binary runs on the
/// system allocator.
#[cfg(feature = "mimalloc")]
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// Turns off mimalloc's purging of freed pages (its `purge_delay` option, 1000 ms by default in
/// the v3 sources built here, set to -1), unless `MIMALLOC_PURGE_DELAY` is set in the environment, which then wins. The learner
/// frees and reallocates its conv buffers on every op, so a purged page is faulted in (and
/// zeroed by the kernel) again within the same update. Without purging the update bench runs
/// 5-25 % faster at no higher peak RSS (README, "The policy server"; A/B by that env var on
/// `examples/update_bench_mimalloc`). A long-lived service then keeps its peak heap resident,
/// which is what its next burst would fault in again.
#[cfg(feature = "mimalloc")]
#[allow(unsafe_code)]
fn tune_allocator() {
    if std::env::var_os("MIMALLOC_PURGE_DELAY").is_none() {
        // SAFETY: mi_option_set only stores an option value in mimalloc's option table; it is
        // safe to call from any thread at any time, and the option is read anew at each purge.
        unsafe { libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, -1) };
    }
}

/// `mi_option_purge_delay` in mimalloc.h's `mi_option_e` (the 16th, 15 from 0, in both the v2
/// and the v3 sources of libmimalloc-sys 0.1.49, which has no constant for it). A test holds it
/// to the option's default in v3's options.c, 1000 ms.
#[cfg(feature = "mimalloc")]
const MI_OPTION_PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

#[cfg(not(feature = "mimalloc"))]
fn tune_allocator() {}

#[derive(Parser, Debug)]
#[command(name = "dynav", version, about = "Learned quadrotor flight among fast-moving obstacles, as Zenoh services")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// The main job: fly a few agents through benchmark scenario 1 over the bus and print the metrics.
    Demo(demo_cmd::DemoArgs),
    /// Run K simulated agents as a Zenoh service.
    Sim(SimArgs),
    /// Serve ONNX policies on dynav/policy/{name}/act with dynamic batching and hot reload.
    Serve(serve_cmd::ServeArgs),
    /// Policy models: the contract an ONNX file must meet, a randomly initialised model.
    Policy {
        #[command(subcommand)]
        what: PolicyWhat,
    },
    /// Train a policy with PPO: learner, policy server and rollout workers (in one process, or
    /// `dynav train learner|worker` as separate ones).
    Train(train_cmd::TrainArgs),
    /// Evaluate an ONNX policy on the benchmark scenarios (Table III).
    Eval(train_cmd::EvalArgs),
    /// Regenerate docs/results: Table III with every baseline, Table IV's speed sweep, pictures.
    Report(report_cmd::ReportArgs),
    /// The drone bridge: ROS 2 lidar and odometry in, policy queries, PX4 setpoints out (MAVLink).
    Bridge(bridge_cmd::BridgeArgs),
    /// A Zenoh router (zenohd's config file; this build's TLS fix) until Ctrl-C or SIGTERM.
    Router(dynav_cli::router_cmd::RouterArgs),
    /// Virtual drones + bridges + a policy server: a benchmark scenario through the flight stack.
    Sitl(sitl_cmd::SitlArgs),
    /// Record every sample on the bus to MCAP (ros2 profile) until Ctrl-C or SIGTERM.
    Record(record_cmd::RecordArgs),
    /// Republish a recording on the bus with its original timing (or scaled).
    Replay(record_cmd::ReplayArgs),
    /// Watch the bus live in Foxglove: a participant of its own (e.g. a client of the ground
    /// router) serving every typed topic it sees on a local Foxglove WebSocket.
    View(dynav_cli::foxglove::ViewArgs),
    /// Summarise a recording: duration, channels, metadata, problems; --recover repairs it.
    Inspect(record_cmd::InspectArgs),
    /// Benchmarks that print a table.
    Bench {
        #[command(subcommand)]
        what: BenchWhat,
    },
}

#[derive(Subcommand, Debug)]
enum PolicyWhat {
    /// Print the inputs, outputs and metadata (with the observation spec and its hash) a model needs.
    Contract {
        /// Simulator config (TOML) whose encoder defines the observation; default: the embedded one.
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Write a randomly initialised model: `--preset P --seed S -o FILE [--name N --version V]`.
    Init(learner_cmd::InitArgs),
    /// Write a training checkpoint as an ONNX model, under its run's policy name or `--name`:
    /// `--checkpoint RUN_DIR/checkpoint.bin -o FILE [--name N]`.
    Export(learner_cmd::ExportArgs),
}

#[derive(Subcommand, Debug)]
enum BenchWhat {
    /// Learner: update throughput per network preset, and the whole training loop's env steps/s.
    Train {
        /// Presets whose whole loop (sim + server + learner) is run, comma-separated.
        #[arg(long, default_value = "tiny,small", value_delimiter = ',')]
        loop_presets: Vec<String>,
        /// Updates per whole-loop run.
        #[arg(long, default_value_t = 3)]
        loop_updates: u64,
        /// Minibatch of the updates.
        #[arg(long, default_value_t = 256)]
        minibatch: usize,
        /// Simulator config (TOML); default: the embedded one.
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Recorder: write path vs the mcap crate, sustained record rate over Zenoh, replay timing.
    Record(record_cmd::BenchRecordArgs),
    /// Policy server: act round trip over Zenoh vs bare ONNX Runtime, batched throughput.
    Policy(serve_cmd::BenchPolicyArgs),
    /// Supervised probes of the map reading (no RL): nearest obstacle, blocked path, time to
    /// contact and the nearest obstacle's velocity, per network variant, on observations
    /// recorded from the simulator.
    Probe {
        /// Network presets, comma-separated.
        #[arg(long, default_value = "tiny", value_delimiter = ',')]
        presets: Vec<String>,
        /// Training samples (the held-out set is a quarter of it, from other seeds).
        #[arg(long, default_value_t = 12_000)]
        samples: usize,
        /// Passes over the training samples.
        #[arg(long, default_value_t = 3)]
        epochs: usize,
        /// Benchmark scenario the observations come from.
        #[arg(long, default_value_t = 2)]
        scenario: u8,
        /// Only the variants that read this frame (`world` or `goal`); default: all.
        #[arg(long, value_parser = ["world", "goal"])]
        frame: Option<String>,
        /// The probes to train, comma-separated (`nearest`, `blocked`, `contact`, `velocity`);
        /// default: all four. The others print "-".
        #[arg(long, value_delimiter = ',', value_parser = ["nearest", "blocked", "contact", "velocity"])]
        probes: Vec<String>,
        /// Only these variants, by their 1-based place in the full table (see
        /// `probe_variants`), comma-separated; default: all (after `--frame`).
        #[arg(long, value_delimiter = ',')]
        variants: Vec<usize>,
        /// Only record the observations and score the hand-written readers (no network is
        /// trained).
        #[arg(long)]
        hand_only: bool,
        /// Simulator config (TOML); default: the embedded one.
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Simulator throughput, per-part breakdown, encoder time, thread scaling, lidar fidelity.
    Sim {
        /// Decisions for the single-thread throughput figure.
        #[arg(long, default_value_t = 20_000)]
        steps: u64,
        /// Frames for the training-lidar fidelity comparison.
        #[arg(long, default_value_t = 10_000)]
        fidelity_frames: u64,
        /// Simulator config (TOML); default: the embedded one.
        #[arg(long)]
        config: Option<PathBuf>,
    },
}

#[derive(Args, Debug)]
struct SimArgs {
    /// Number of simulated agents.
    #[arg(long, default_value_t = 4)]
    agents: u32,
    /// Scenario: train, mix, or 1..5 (Table III).
    #[arg(long, default_value = "1")]
    scenario: String,
    /// Ask this policy (dynav/policy/{name}/act) for actions; default: the built-in straight-to-goal controller.
    #[arg(long)]
    policy: Option<String>,
    /// Base seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Stop after this many episodes in total (default: run until Ctrl-C).
    #[arg(long)]
    episodes: Option<u64>,
    /// Real-time factor: 1 = wall-clock pace, 0 = as fast as possible.
    #[arg(long, default_value_t = 1.0)]
    rate: f64,
    /// Simulator config (TOML); default: the embedded one.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Deadline of one policy query, milliseconds (the agents brake when it passes).
    #[arg(long, default_value_t = 500)]
    policy_timeout_ms: u64,
    /// Lidar pattern published on points: mid360 or training (overrides the config).
    #[arg(long)]
    lidar: Option<String>,
    /// Stand in for the real aircraft: one drone publishing the ROS 2 lidar and odometry topics
    /// (zenoh-bridge-ros2dds keys) and speaking MAVLink as PX4 does, flown by `dynav bridge`.
    #[arg(long)]
    virtual_drone: bool,
    /// Virtual drone: local MAVLink UDP address (PX4 SITL's).
    #[arg(long, default_value = "127.0.0.1:14580", requires = "virtual_drone")]
    mavlink_listen: String,
    /// Virtual drone: the offboard computer's MAVLink address.
    #[arg(long, default_value = "127.0.0.1:14540", requires = "virtual_drone")]
    mavlink_peer: String,
    #[command(flatten)]
    zenoh: ZenohArgs,
    #[command(flatten)]
    metrics: dynav_cli::MetricsArgs,
    #[command(flatten)]
    foxglove: dynav_cli::FoxgloveArgs,
}

pub(crate) fn load_config(path: &Option<PathBuf>) -> Result<SimConfig> {
    match path {
        Some(p) => SimConfig::from_file(p).with_context(|| format!("loading {}", p.display())),
        None => Ok(SimConfig::default()),
    }
}

fn main() -> Result<()> {
    tune_allocator();
    let cli = Cli::parse();
    dynav_cli::init_tracing();
    match cli.command {
        Command::Bench { what: BenchWhat::Sim { steps, fidelity_frames, config } } => {
            let cfg = load_config(&config)?;
            let opts = dynav_sim::bench::Options { steps, fidelity_frames, ..Default::default() };
            let rows = dynav_sim::bench::run(&cfg, &opts, |stage| eprintln!("bench: {stage} ..."))?;
            out!("{}", dynav_sim::bench::format_table(&rows));
            Ok(())
        }
        Command::Sim(args) => run_sim(args),
        Command::Serve(args) => serve_cmd::run(args, runtime()?),
        Command::Policy { what: PolicyWhat::Contract { config } } => {
            serve_cmd::print_contract(&load_config(&config)?);
            Ok(())
        }
        Command::Policy { what: PolicyWhat::Export(args) } => learner_cmd::export(args),
        Command::Policy { what: PolicyWhat::Init(args) } => {
            let sim = load_config(&args.config)?;
            learner_cmd::init(args, &sim)
        }
        Command::Bench { what: BenchWhat::Train { loop_presets, loop_updates, minibatch, config } } => {
            let sim = load_config(&config)?;
            let presets = loop_presets.iter().map(|p| p.parse()).collect::<Result<Vec<_>, _>>()?;
            let opts =
                dynav_learner::bench::Options { loop_presets: presets, loop_updates, minibatch, ..Default::default() };
            let rt = runtime()?;
            let rows = dynav_learner::bench::run(&sim, &opts, &rt, |stage| eprintln!("bench: {stage} ..."))?;
            out!("{}", dynav_learner::bench::format_table(&rows));
            Ok(())
        }
        Command::Bench { what: BenchWhat::Policy(args) } => serve_cmd::bench(args, runtime()?),
        Command::Bench {
            what:
                BenchWhat::Probe { presets, samples, epochs, scenario, frame, probes, variants: picked, hand_only, config },
        } => {
            use dynav_learner::probe::Probe;
            let all = [Probe::Nearest, Probe::Blocked, Probe::Contact, Probe::Velocity];
            let probes: Vec<Probe> = if probes.is_empty() {
                all.to_vec()
            } else {
                all.into_iter().filter(|p| probes.iter().any(|q| q.eq_ignore_ascii_case(&format!("{p:?}")))).collect()
            };
            let sim = load_config(&config)?;
            let presets = presets.iter().map(|p| p.parse()).collect::<Result<Vec<_>, _>>()?;
            let every = learner_cmd::probe_variants();
            if let Some(bad) = picked.iter().find(|&&i| i == 0 || i > every.len()) {
                anyhow::bail!("--variants {bad}: the table has variants 1..={}", every.len());
            }
            let variants: Vec<_> = every
                .into_iter()
                .enumerate()
                .filter(|(i, _)| picked.is_empty() || picked.contains(&(i + 1)))
                .map(|(_, v)| v)
                .filter(|v| frame.as_deref().is_none_or(|f| format!("{:?}", v.frame).eq_ignore_ascii_case(f)))
                .collect();
            learner_cmd::probe(
                &sim,
                &learner_cmd::ProbeRun {
                    presets: &presets,
                    variants: &variants,
                    samples,
                    epochs,
                    scenario,
                    probes: &probes,
                    hand_only,
                },
            )
        }
        Command::Demo(args) => demo_cmd::run(args, runtime()?),
        Command::Train(args) => train_cmd::run(args, runtime()?),
        Command::Eval(args) => train_cmd::eval(args, runtime()?),
        Command::Report(args) => report_cmd::report(args, runtime()?),
        Command::Bridge(args) => bridge_cmd::run_bridge(args, runtime()?),
        Command::Router(args) => dynav_cli::router_cmd::run_router(args, runtime()?),
        Command::Sitl(args) => sitl_cmd::run_sitl(args, runtime()?),
        Command::Record(args) => record_cmd::record(args),
        Command::Replay(args) => record_cmd::replay(args),
        Command::View(args) => dynav_cli::foxglove::run_view(args, runtime()?),
        Command::Inspect(args) => record_cmd::inspect(args),
        Command::Bench { what: BenchWhat::Record(args) } => record_cmd::bench(args),
    }
}

fn run_sim(args: SimArgs) -> Result<()> {
    let mut cfg = load_config(&args.config)?;
    if let Some(l) = &args.lidar {
        cfg.lidar.pattern = match l.as_str() {
            "mid360" => dynav_sim::config::LidarPattern::Mid360,
            "training" => dynav_sim::config::LidarPattern::Training,
            other => anyhow::bail!("unknown --lidar {other:?}: expected mid360 or training"),
        };
    }
    let scenario = args.scenario.parse().context("--scenario")?;
    if args.virtual_drone && args.metrics.metrics.is_some() {
        anyhow::bail!(
            "--metrics serves the simulator's metrics; the virtual drone has none (drop --virtual-drone or --metrics)"
        );
    }
    if args.virtual_drone {
        let vc = sitl_cmd::virtual_drone_config(
            cfg,
            scenario,
            args.seed,
            args.episodes,
            args.mavlink_listen,
            &args.mavlink_peer,
        )?;
        return sitl_cmd::run_virtual_drone(vc, args.zenoh.to_bus(), &args.foxglove, runtime()?);
    }
    let rt = runtime()?;
    let stop = signals::stop_on_signals("finishing", signals::Repeat::Ignore);
    // The simulator opens its own session: the forwarder's session is one it connects to.
    let mut bus = args.zenoh.to_bus();
    let _foxglove = args.foxglove.serve_beside(&mut bus, "dynav sim", &stop)?;
    let service = dynav_sim::service::ServiceConfig {
        sim: cfg,
        scenario,
        agents: args.agents,
        seed: args.seed,
        policy: args.policy,
        episodes: args.episodes,
        rate: args.rate,
        bus,
        policy_timeout: std::time::Duration::from_millis(args.policy_timeout_ms),
        metrics: dynav_sim::service::SimMetrics::default(),
    };
    let _endpoint = args.metrics.serve_service(&service.metrics, &stop)?;
    rt.block_on(async move {
        let summary = dynav_sim::service::run(service, stop).await?;
        out!("{}", summary.format_table());
        anyhow::Ok(())
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// Option 15 is the purge delay: it reads its default in the v3 sources (1000 ms; its
    /// neighbours default to 1 and 0) until `tune_allocator` turns purging off (-1).
    #[cfg(feature = "mimalloc")]
    #[test]
    #[allow(unsafe_code)]
    fn the_binary_turns_off_mimalloc_s_purging_of_freed_pages() {
        if std::env::var_os("MIMALLOC_PURGE_DELAY").is_some() {
            return; // the environment's value wins, and the default cannot be read
        }
        // SAFETY: mi_option_get only reads mimalloc's option table.
        let get = || unsafe { libmimalloc_sys::mi_option_get(MI_OPTION_PURGE_DELAY) };
        assert_eq!(get(), 1000, "option 15 is not mimalloc's purge_delay (default 1000 ms)");
        tune_allocator();
        assert_eq!(get(), -1);
    }

    /// `dynav bridge` takes the shared bridge flags (their parsing is tested in dynav-cli).
    #[test]
    fn train_distill_takes_its_config_run_dir_and_start() {
        let cli = Cli::try_parse_from([
            "dynav",
            "train",
            "distill",
            "--config",
            "d.toml",
            "--run-dir",
            "runs/d",
            "--init-from",
            "c.bin",
        ])
        .unwrap();
        match cli.command {
            Command::Train(train_cmd::TrainArgs { part: Some(train_cmd::TrainPart::Distill(d)), .. }) => {
                assert_eq!(d.config, PathBuf::from("d.toml"));
                assert_eq!(d.run_dir, PathBuf::from("runs/d"));
                assert_eq!(d.init_from, Some(PathBuf::from("c.bin")));
            }
            other => panic!("parsed as {other:?}"),
        }
        let e = Cli::try_parse_from(["dynav", "train", "distill"]).expect_err("--config is required");
        assert_eq!(e.kind(), clap::error::ErrorKind::MissingRequiredArgument, "{e}");
    }

    #[test]
    fn train_dqn_takes_a_config_or_resumes() {
        let cli = Cli::try_parse_from(["dynav", "train", "dqn", "--config", "q.toml", "--steps", "1000"]).unwrap();
        match cli.command {
            Command::Train(train_cmd::TrainArgs { part: Some(train_cmd::TrainPart::Dqn(d)), .. }) => {
                assert_eq!(
                    (d.config, d.run_dir, d.resume, d.steps),
                    (Some("q.toml".into()), "runs/dqn".into(), false, Some(1000))
                );
            }
            other => panic!("parsed as {other:?}"),
        }
        assert!(Cli::try_parse_from(["dynav", "train", "dqn", "--resume", "--run-dir", "r"]).is_ok());
        let e = Cli::try_parse_from(["dynav", "train", "dqn"]).expect_err("--config or --resume");
        assert_eq!(e.kind(), clap::error::ErrorKind::MissingRequiredArgument, "{e}");
        assert!(Cli::try_parse_from(["dynav", "train", "dqn", "--resume", "--config", "q.toml"]).is_err());
    }

    #[test]
    fn the_command_line_is_consistent_and_the_batching_flags_reach_both_commands() {
        // clap's own checks of every command (duplicate ids, conflicting flags, bad defaults).
        <Cli as clap::CommandFactory>::command().debug_assert();
        let flags = ["--max-wait-us", "250", "--idle-spin-us", "40"];
        let serve = Cli::try_parse_from(["dynav", "serve", "--model", "m.onnx", "--name", "p"].iter().chain(&flags));
        match serve.unwrap().command {
            Command::Serve(a) => assert_eq!((a.batching.max_wait_us, a.batching.idle_spin_us), (250, 40)),
            other => panic!("parsed as {other:?}"),
        }
        let bench = Cli::try_parse_from(["dynav", "bench", "policy", "--model", "m.onnx"].iter().chain(&flags));
        assert!(bench.is_ok(), "{bench:?}");
    }

    #[test]
    fn bridge_is_the_shared_bridge_command() {
        match Cli::try_parse_from(["dynav", "bridge", "--goal", "-3.5,12", "--auto-engage", "--mode", "client"])
            .unwrap()
            .command
        {
            Command::Bridge(b) => {
                assert_eq!(b.goal, Some([-3.5, 12.0]));
                assert!(b.auto_engage);
                assert_eq!(b.zenoh.to_bus().mode, "client");
            }
            other => panic!("parsed as {other:?}"),
        }
        assert!(Cli::try_parse_from(["dynav", "bridge", "--goal", "8"]).is_err());
    }

    use dynav_tests::deploy;
    use train_cmd::TrainPart;

    /// Every `dynav` command line of deploy/ (the Kubernetes manifests and the systemd units),
    /// as the binary receives it: Kubernetes' `$(VAR)` expanded with sample downward-API values,
    /// shell scripts followed to their `exec dynav ...` (with and without `--resume`).
    fn deployed() -> Vec<deploy::CommandLine> {
        let lines = deploy::command_lines(&dynav_tests::workspace_root()).unwrap_or_else(|e| panic!("{e}"));
        lines.into_iter().filter(|l| l.program() == "dynav").collect()
    }

    fn parse(line: &deploy::CommandLine) -> Cli {
        Cli::try_parse_from(&line.argv)
            .unwrap_or_else(|e| panic!("{}: dynav refuses {:?}:\n{e}", line.source, line.argv))
    }

    /// What the command checks once it runs, beyond clap: the bus settings (`bus::open`
    /// validates them), names that become key chunks, scenarios.
    fn check_service(cli: &Cli) -> Result<(), String> {
        let bus = |z: &ZenohArgs| z.to_bus().validate().map_err(|e| format!("bus: {e}"));
        let chunk = |what, v: &str| dynav_proto::keys::validate_chunk(what, v).map_err(|e| e.to_string());
        let scenario =
            |s: &str| s.parse::<dynav_sim::scenario::Scenario>().map(drop).map_err(|e| format!("scenario: {e}"));
        match &cli.command {
            Command::Serve(a) => {
                if a.models.len() != a.names.len() {
                    return Err(format!("{} models, {} names", a.models.len(), a.names.len()));
                }
                a.names.iter().try_for_each(|n| chunk("policy name", n))?;
                bus(&a.zenoh)
            }
            Command::Sim(a) => {
                scenario(&a.scenario)?;
                bus(&a.zenoh)
            }
            Command::Train(t) => match &t.part {
                Some(TrainPart::Learner(a)) => bus(&a.zenoh),
                Some(TrainPart::Worker(w)) => {
                    chunk("worker name", &w.name)?;
                    chunk("policy name", &w.policy)?;
                    scenario(&w.scenario)?;
                    bus(&w.zenoh)
                }
                other => Err(format!("`dynav train {other:?}` is not a service")),
            },
            Command::Bridge(b) => bus(&b.zenoh),
            other => Err(format!("{other:?} is not a long-running service")),
        }
    }

    #[test]
    fn every_deployed_command_line_is_accepted() {
        let lines = deployed();
        for file in [
            "deploy/k8s/policy-server.yaml",
            "deploy/k8s/learner.yaml",
            "deploy/k8s/rollout-workers.yaml",
            "deploy/systemd/dynav-sim.service",
        ] {
            assert!(lines.iter().any(|l| l.source.starts_with(file)), "no dynav command line from {file}: {lines:?}");
        }
        for line in &lines {
            check_service(&parse(line)).unwrap_or_else(|e| panic!("{}: {e}", line.source));
        }
    }

    #[test]
    fn a_deployed_command_line_with_a_made_up_flag_or_an_unexpanded_variable_is_refused() {
        let lines = deployed();
        let worker = lines.iter().find(|l| l.source.starts_with("deploy/k8s/rollout-workers.yaml")).expect("worker");
        let mut argv = worker.argv.clone();
        argv.push("--made-up-flag".into());
        let e = Cli::try_parse_from(&argv).expect_err("a made-up flag");
        assert_eq!(e.kind(), clap::error::ErrorKind::UnknownArgument, "{e}");
        // A pod whose WORKER_INDEX were not defined would get the text itself as its seed.
        let mut argv = worker.argv.clone();
        let seed = argv.iter().position(|a| a == "--seed").expect("--seed") + 1;
        argv[seed] = "$(WORKER_INDEX)".into();
        let e = Cli::try_parse_from(&argv).expect_err("a seed that is no number");
        assert_eq!(e.kind(), clap::error::ErrorKind::ValueValidation, "{e}");
        // And a name with a key-expression character is refused once it runs.
        let mut argv = worker.argv.clone();
        let name = argv.iter().position(|a| a == "--name").expect("--name") + 1;
        argv[name] = "$(POD_NAME)".into();
        assert!(check_service(&Cli::try_parse_from(&argv).expect("parses")).is_err());
    }

    /// The training run's parts agree: the learner reads the ConfigMap's train.toml where it is
    /// mounted, the workers ask for the policy it serves with its time horizon, and pace
    /// themselves to fill one buffer per version, and the flight server serves another name.
    #[test]
    fn the_deployed_training_run_fits_together() {
        let root = dynav_tests::workspace_root();
        let all = deploy::manifests(&root).unwrap_or_else(|e| panic!("{e}"));
        let find = |kind: &str, name: &str| {
            all.iter().find(|m| m.kind() == kind && m.name() == name).unwrap_or_else(|| panic!("no {kind}/{name}"))
        };
        let cm = find("ConfigMap", "dynav-learner-config");
        let toml = cm.doc["data"]["train.toml"].as_str().expect("train.toml");
        let cfg = dynav_learner::train::TrainConfig::from_toml(toml).unwrap_or_else(|e| panic!("{}: {e}", cm.label()));

        let lines = deployed();
        let of = |file: &str| lines.iter().filter(|l| l.source.starts_with(file)).map(parse).collect::<Vec<_>>();
        let learners = of("deploy/k8s/learner.yaml");
        assert_eq!(learners.len(), 2, "with and without --resume");
        let learner = find("Deployment", "dynav-learner");
        let pod = deploy::pod_spec(&learner.doc).expect("pod");
        let mount = pod["containers"][0]["volumeMounts"]
            .as_sequence()
            .and_then(|ms| ms.iter().find(|m| m["name"] == "config"))
            .expect("the config volume's mount");
        let volume = pod["volumes"]
            .as_sequence()
            .and_then(|vs| vs.iter().find(|v| v["name"] == "config"))
            .expect("volume config");
        assert_eq!(volume["configMap"]["name"], "dynav-learner-config");
        let mounted = format!("{}/train.toml", mount["mountPath"].as_str().expect("mountPath"));
        for cli in &learners {
            let Command::Train(train_cmd::TrainArgs { part: Some(TrainPart::Learner(a)), .. }) = &cli.command else {
                panic!("not `dynav train learner`: {cli:?}")
            };
            assert_eq!(a.run.config.as_deref(), Some(std::path::Path::new(&mounted)), "--config");
            assert!(!a.no_serve, "the learner serves its policy itself (deploy/k8s/policy-server.yaml says why)");
        }

        let workers = of("deploy/k8s/rollout-workers.yaml");
        let Command::Train(train_cmd::TrainArgs { part: Some(TrainPart::Worker(w)), .. }) = &workers[0].command else {
            panic!("not `dynav train worker`: {workers:?}")
        };
        assert_eq!(w.policy, cfg.run.policy, "the workers ask for the learner's policy");
        assert_eq!(w.time_horizon, cfg.ppo.time_horizon, "chunk length = the learner's time horizon");
        assert_eq!(w.scenario, cfg.run.scenario);
        assert_eq!(w.envs, cfg.workers.envs);
        let replicas = find("StatefulSet", "dynav-worker").doc["spec"]["replicas"].as_u64().expect("replicas") as usize;
        let per_version = cfg.ppo.buffer.div_ceil(w.envs * w.time_horizon * replicas) as u64;
        assert_eq!(w.chunks_per_version, Some(per_version), "as dynav train paces its in-process workers");

        let servers = of("deploy/k8s/policy-server.yaml");
        let Command::Serve(s) = &servers[0].command else { panic!("not `dynav serve`: {servers:?}") };
        assert!(!s.names.contains(&cfg.run.policy), "the flight server must not serve the training run's policy");
        assert_eq!(s.names, ["dynav-default"]);
    }
}
