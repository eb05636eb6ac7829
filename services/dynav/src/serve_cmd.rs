//! `dynav serve` and `dynav bench policy`: wiring of the dynav-policy library.

use anyhow::{bail, Context, Result};
use clap::Args;
use dynav_policy::model::{Device, ModelOptions};
use dynav_policy::server::{self, ModelSource, ServerConfig};
use std::path::PathBuf;
use std::time::Duration;

// How the policy server forms its batches: the flags `dynav serve` and `dynav bench policy`
// share. (A `//` comment: clap would take a doc comment here as the parent command's about.)
#[derive(Args, Debug, Clone, Copy)]
pub struct BatchingArgs {
    /// Longest wait for more requests after the first of a batch, microseconds (0 = greedy).
    #[arg(long, default_value_t = 0)]
    pub max_wait_us: u64,
    /// How long an idle inference thread polls for the next request before it sleeps,
    /// microseconds (0 = sleep at once): a request within it skips a thread wake-up, at the
    /// cost of that much CPU after each batch.
    #[arg(long, default_value_t = 0)]
    pub idle_spin_us: u64,
}

impl BatchingArgs {
    /// `--max-wait-us` as the server's `max_wait`.
    pub fn max_wait(&self) -> Duration {
        Duration::from_micros(self.max_wait_us)
    }

    /// `--idle-spin-us` as the server's `idle_spin`.
    pub fn idle_spin(&self) -> Duration {
        Duration::from_micros(self.idle_spin_us)
    }
}

/// Serve ONNX policies on the bus.
#[derive(Args, Debug)]
pub struct ServeArgs {
    /// ONNX model file; repeat with --name for several policies in one server.
    #[arg(long = "model", value_name = "FILE", required = true)]
    pub models: Vec<PathBuf>,
    /// Name to serve each --model under (dynav/policy/{name}/act), in the same order.
    #[arg(long = "name", value_name = "NAME", required = true)]
    pub names: Vec<String>,
    /// Most observations in one inference batch.
    #[arg(long, default_value_t = 256)]
    pub max_batch: usize,
    #[command(flatten)]
    pub batching: BatchingArgs,
    /// Largest batch a single request may carry.
    #[arg(long, default_value_t = 4096)]
    pub max_request_batch: u32,
    /// ONNX Runtime intra-op threads.
    #[arg(long, default_value_t = 1)]
    pub intra_threads: usize,
    /// Let idle ONNX Runtime threads spin (lower latency, burns the cores).
    #[arg(long)]
    pub spinning: bool,
    /// Execution provider: cpu, or cuda[:ID] (GPU build of ONNX Runtime via --ort-lib).
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// ONNX Runtime library to load (default: ORT_DYLIB_PATH, beside the binary, or the cache).
    #[arg(long, value_name = "PATH")]
    pub ort_lib: Option<PathBuf>,
    /// Do not reload a model file when it changes.
    #[arg(long)]
    pub no_watch: bool,
    /// Refuse an update whose version is more than this past the served one (a learner counts one
    /// version per update).
    #[arg(long, default_value_t = 1_000_000)]
    pub max_version_step: u64,
    #[command(flatten)]
    pub zenoh: dynav_cli::ZenohArgs,
    #[command(flatten)]
    pub metrics: dynav_cli::MetricsArgs,
}

fn device(s: &str) -> Result<Device> {
    match s {
        "cpu" => Ok(Device::Cpu),
        "cuda" => Ok(Device::Cuda(0)),
        other => match other.strip_prefix("cuda:").map(str::parse::<i32>) {
            Some(Ok(id)) if id >= 0 => Ok(Device::Cuda(id)),
            _ => bail!("unknown --device {other:?}: expected cpu, cuda or cuda:ID"),
        },
    }
}

fn options(intra_threads: usize, spinning: bool, dev: &str, ort_lib: &Option<PathBuf>) -> Result<ModelOptions> {
    dynav_policy::runtime::environment(ort_lib.as_deref()).context("loading ONNX Runtime")?;
    Ok(ModelOptions { intra_threads, spinning, device: device(dev)? })
}

/// `dynav serve`.
pub fn run(args: ServeArgs, rt: tokio::runtime::Runtime) -> Result<()> {
    if args.models.len() != args.names.len() {
        bail!("give one --name per --model ({} models, {} names)", args.models.len(), args.names.len());
    }
    let opts = options(args.intra_threads, args.spinning, &args.device, &args.ort_lib)?;
    let models =
        args.models.iter().zip(&args.names).map(|(p, n)| ModelSource { name: n.clone(), path: p.clone() }).collect();
    let mut cfg = ServerConfig::new(models);
    cfg.bus = args.zenoh.to_bus();
    cfg.max_batch = args.max_batch;
    cfg.max_wait = args.batching.max_wait();
    cfg.idle_spin = args.batching.idle_spin();
    cfg.max_request_batch = args.max_request_batch;
    cfg.options = opts;
    cfg.watch = (!args.no_watch).then(|| Duration::from_millis(500));
    cfg.max_version_step = args.max_version_step;
    let stop = dynav_cli::signals::stop_on_signals("stopping", dynav_cli::signals::Repeat::Ignore);
    let _endpoint = args.metrics.serve_service(&cfg.metrics, &stop)?;
    rt.block_on(server::run(cfg, stop))?;
    Ok(())
}

/// Inference latency and throughput of the policy server against bare ONNX Runtime.
#[derive(Args, Debug)]
pub struct BenchPolicyArgs {
    /// ONNX model files to measure (e.g. written by `tests/python/make_policy_models.py`).
    #[arg(long = "model", value_name = "FILE", required = true)]
    pub models: Vec<PathBuf>,
    /// Round trips per latency figure.
    #[arg(long, default_value_t = 2000)]
    pub requests: usize,
    /// Concurrent agents of the throughput figure.
    #[arg(long, default_value_t = 64)]
    pub agents: usize,
    /// Seconds per throughput figure.
    #[arg(long, default_value_t = 3.0)]
    pub seconds: f64,
    // The measured server's batching, for every figure over a link.
    #[command(flatten)]
    pub batching: BatchingArgs,
    /// ONNX Runtime library to load.
    #[arg(long, value_name = "PATH")]
    pub ort_lib: Option<PathBuf>,
    /// A Zenoh config overlay (JSON5) for the bench's two sessions, e.g. a deployment's
    /// transport settings (`deploy/zenoh/`); the sections dynav's flags own are refused.
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// Links to measure the server over, in turn (comma-separated): `tcp` (127.0.0.1, a free
    /// port) and `unix` (a Unix-domain socket: processes of one machine).
    #[arg(long = "link", value_enum, value_delimiter = ',', default_value = "tcp")]
    pub links: Vec<BenchLink>,
}

/// A link of `dynav bench policy --link`.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum BenchLink {
    /// TCP on 127.0.0.1.
    Tcp,
    /// A Unix-domain socket in the temp directory.
    Unix,
}

/// `dynav bench policy`.
pub fn bench(args: BenchPolicyArgs, rt: tokio::runtime::Runtime) -> Result<()> {
    dynav_policy::runtime::environment(args.ort_lib.as_deref()).context("loading ONNX Runtime")?;
    let opts = dynav_policy::bench::Options {
        requests: args.requests,
        agents: args.agents,
        duration: Duration::from_secs_f64(args.seconds),
        max_wait: args.batching.max_wait(),
        idle_spin: args.batching.idle_spin(),
        zenoh_config: args.zenoh_config.clone(),
        links: args
            .links
            .iter()
            .map(|l| match l {
                BenchLink::Tcp => dynav_policy::bench::Link::Tcp,
                BenchLink::Unix => dynav_policy::bench::Link::Unix,
            })
            .collect(),
    };
    let rows = rt.block_on(dynav_policy::bench::run(&args.models, &opts, |s| eprintln!("bench: {s} ...")))?;
    out!("{}", dynav_policy::bench::format_table(&rows));
    Ok(())
}

/// Prints the policy contract for the simulator config in use: what an exporter must write.
pub fn print_contract(sim: &dynav_sim::config::SimConfig) {
    use dynav_policy::spec;
    let obs = dynav_proto::obs::obs_spec(&sim.encoder, 1.0 / sim.timing.control_hz);
    outln!("inputs (f32, N = dynamic batch):");
    for (name, shape) in spec::INPUTS {
        outln!("  {name:<14} [N, {}]", shape.iter().map(|d| d.to_string()).collect::<Vec<_>>().join(", "));
    }
    outln!("outputs (f32):");
    outln!("  {:<14} [N, 2]  tanh-squashed mean action in [-1, 1] (x a_max = m/s^2)", spec::OUTPUT_MEAN);
    outln!("  {:<14} [2]     log std of the Gaussian before the tanh", spec::OUTPUT_LOG_STD);
    outln!("  {:<14} [N, 1]  critic value", spec::OUTPUT_VALUE);
    outln!("metadata_props:");
    outln!("  {:<20} policy name", spec::META_NAME);
    outln!("  {:<20} model version (u64, increasing)", spec::META_VERSION);
    outln!("  {:<20} network preset", spec::META_PRESET);
    outln!("  {:<20} {}", spec::META_A_MAX, sim.drone.a_max);
    outln!("  {:<20} {obs}", spec::META_OBS_SPEC);
    outln!("  {:<20} {}", spec::META_OBS_SPEC_HASH, dynav_proto::obs::fnv1a_hex(&obs));
}
