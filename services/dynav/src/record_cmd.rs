//! `dynav record`, `dynav replay`, `dynav inspect` and `dynav bench record`: the command line
//! of the recorder (crate `dynav-recorder`); this module only parses arguments and wires them
//! to the library.

use anyhow::{bail, Context, Result};
use clap::Args;
use dynav_cli::signals::{stop_on_signals, Repeat};
use dynav_recorder::record::RecordConfig;
use dynav_recorder::replay::ReplayConfig;
use dynav_recorder::{Compression, Split, Stop, WriterOptions};
use std::path::PathBuf;

/// `dynav record`.
#[derive(Args, Debug)]
pub struct RecordArgs {
    /// Key expressions to record (repeatable).
    #[arg(long = "keys", value_name = "KEYEXPR", default_value = "dynav/**")]
    keys: Vec<String>,
    /// Output file (default: session-<UTC time>.mcap in the current directory).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Chunk compression.
    #[arg(long, default_value = "zstd", value_parser = ["zstd", "lz4", "none"])]
    compression: String,
    /// Compression level (0 = the library default; zstd 1 is fast and nearly as small as 3).
    #[arg(long, default_value_t = 1)]
    compression_level: u32,
    /// Target uncompressed chunk size (e.g. 4M).
    #[arg(long, default_value = "4M")]
    chunk_size: String,
    /// Close and write a chunk at least this often; bounds what a crash can lose (e.g. 1s, 500ms).
    #[arg(long, default_value = "1s")]
    flush_interval: String,
    /// Start a new file when the current one reaches this size (e.g. 1G); files are <out stem>_<n>.mcap.
    #[arg(long)]
    split_size: Option<String>,
    /// Start a new file when the current one spans this long (e.g. 10m).
    #[arg(long)]
    split_duration: Option<String>,
    /// Also write a rosbag2 metadata.yaml beside the file, so that `ros2 bag` and rosbags open the folder as a bag.
    #[arg(long)]
    bag_metadata: bool,
    /// Type of keys outside dynav's key space, e.g. 'lidar/**=sensor_msgs/msg/PointCloud2' (repeatable).
    #[arg(long = "type", value_name = "KEYEXPR=TYPE")]
    types: Vec<String>,
    /// Stop by itself after this long (e.g. 30s); default: until Ctrl-C or SIGTERM.
    #[arg(long)]
    duration: Option<String>,
    /// Replace an existing output file.
    #[arg(long)]
    overwrite: bool,
    /// Most payload bytes queued between Zenoh and the writer before Zenoh is made to wait.
    #[arg(long, default_value = "512M")]
    queue: String,
    /// Do not record: rewrite this damaged recording into a valid indexed file (same as `dynav inspect --recover FILE`).
    #[arg(long, value_name = "FILE")]
    recover: Option<PathBuf>,
    #[command(flatten)]
    zenoh: dynav_cli::ZenohArgs,
    #[command(flatten)]
    metrics: dynav_cli::MetricsArgs,
}

/// `dynav replay`.
#[derive(Args, Debug)]
pub struct ReplayArgs {
    /// The recording.
    file: PathBuf,
    /// Speed factor: 1 = as recorded, 2 = twice as fast, 0 = as fast as possible.
    #[arg(long, default_value_t = 1.0)]
    rate: f64,
    /// Start over at the end, until Ctrl-C.
    #[arg(long = "loop")]
    looped: bool,
    /// Replay only topics matching these key expressions (repeatable; default: all).
    #[arg(long = "keys", value_name = "KEYEXPR")]
    keys: Vec<String>,
    /// Skip this much of the recording's start (e.g. 10s).
    #[arg(long)]
    start: Option<String>,
    /// Stop at this offset from the recording's start (e.g. 1m).
    #[arg(long)]
    end: Option<String>,
    /// Wait up to this long for a subscriber before the first message.
    #[arg(long, default_value = "2s")]
    settle: String,
    /// Do not republish: send every recorded observation (the requests of the recorded
    /// dynav/policy/*/exchange messages) to this policy instead — a server's NAME on the bus, or
    /// an ONNX FILE — and report how its actions differ from the recorded ones.
    #[arg(long, value_name = "NAME|FILE.onnx")]
    against: Option<String>,
    /// With --against: ask for mean actions, whatever mode was recorded.
    #[arg(long)]
    deterministic: bool,
    /// With --against: the SVG plot of |da| over time (default: <recording>-vs-<policy>.svg here).
    #[arg(long)]
    plot: Option<PathBuf>,
    /// With --against: write no plot.
    #[arg(long)]
    no_plot: bool,
    /// With --against: how many of the most divergent observations to list.
    #[arg(long, default_value_t = 10)]
    top: usize,
    /// With --against: |da| above which an observation counts as diverging, m/s^2.
    #[arg(long, default_value_t = 0.5)]
    threshold: f32,
    /// With --against: deadline of one request, milliseconds.
    #[arg(long, default_value_t = 2000)]
    timeout_ms: u64,
    #[command(flatten)]
    zenoh: dynav_cli::ZenohArgs,
    #[command(flatten)]
    foxglove: dynav_cli::FoxgloveArgs,
}

/// `dynav inspect`.
#[derive(Args, Debug)]
pub struct InspectArgs {
    /// The recording.
    file: PathBuf,
    /// Rewrite a damaged file (killed recorder, cut copy) into a valid indexed MCAP.
    #[arg(long)]
    recover: bool,
    /// With --recover: write here instead of replacing FILE.
    #[arg(long)]
    out: Option<PathBuf>,
    /// With --recover: compression of the rewritten chunks.
    #[arg(long, default_value = "zstd", value_parser = ["zstd", "lz4", "none"])]
    compression: String,
    /// With --recover: rewrite even a file without damage.
    #[arg(long)]
    force: bool,
}

/// `dynav bench record`.
#[derive(Args, Debug)]
pub struct BenchRecordArgs {
    /// Payload megabytes per writer measurement.
    #[arg(long, default_value_t = 400)]
    writer_mb: u64,
    /// Seconds of the 200 clouds/s + 5k small msg/s stream over Zenoh.
    #[arg(long, default_value_t = 8.0)]
    stream_s: f64,
    /// Seconds of the flat-out stream over Zenoh.
    #[arg(long, default_value_t = 6.0)]
    max_s: f64,
    /// Compression of the Zenoh rows.
    #[arg(long, default_value = "zstd", value_parser = ["zstd", "lz4", "none"])]
    compression: String,
    /// Compression level.
    #[arg(long, default_value_t = 1)]
    compression_level: u32,
}

fn compression(s: &str) -> Result<Compression> {
    s.parse::<Compression>().map_err(anyhow::Error::from)
}

fn default_out() -> PathBuf {
    let t = dynav_recorder::format_utc(dynav_proto::msg::std_msgs::now_ns());
    let t: String = t.chars().take(19).map(|c| if c == ':' { '-' } else { c }).collect();
    PathBuf::from(format!("session-{t}.mcap"))
}

/// `dynav record`.
pub fn record(args: RecordArgs) -> Result<()> {
    if let Some(file) = &args.recover {
        return recover(file, None, compression(&args.compression)?, false);
    }
    let writer = WriterOptions {
        compression: compression(&args.compression)?,
        compression_level: args.compression_level,
        compression_threads: None,
        chunk_size: dynav_recorder::parse_size(&args.chunk_size).context("--chunk-size")?,
        flush_interval: dynav_recorder::parse_duration(&args.flush_interval).context("--flush-interval")?,
        split: Split {
            max_bytes: args
                .split_size
                .as_deref()
                .map(dynav_recorder::parse_size)
                .transpose()
                .context("--split-size")?,
            max_duration: args
                .split_duration
                .as_deref()
                .map(dynav_recorder::parse_duration)
                .transpose()
                .context("--split-duration")?,
        },
        bag_metadata: args.bag_metadata,
        overwrite: args.overwrite,
        sync: true,
    };
    let mut cfg = RecordConfig::new(args.out.clone().unwrap_or_else(default_out));
    cfg.keys = args.keys;
    cfg.writer = writer;
    cfg.types = args.types.iter().map(|t| t.parse()).collect::<Result<_, _>>()?;
    cfg.bus = args.zenoh.to_bus();
    cfg.queue_bytes =
        usize::try_from(dynav_recorder::parse_size(&args.queue).context("--queue")?).unwrap_or(usize::MAX);
    cfg.duration = args.duration.as_deref().map(dynav_recorder::parse_duration).transpose().context("--duration")?;
    cfg.extra_metadata.insert("command".into(), std::env::args().collect::<Vec<_>>().join(" "));
    let stop = stop_on_signals("finishing", Repeat::Ignore);
    let endpoint = args.metrics.serve_service(&cfg.metrics, &stop)?;
    eprintln!("dynav record: {} -> {} (Ctrl-C or SIGTERM finishes the file)", cfg.keys.join(" "), cfg.out.display());
    // A progress line every 10 s while recording.
    let (progress, done) = (cfg.progress.clone(), Stop::new());
    let d2 = done.clone();
    let ticker = std::thread::spawn(move || {
        let started = std::time::Instant::now();
        while !d2.wait_timeout(std::time::Duration::from_secs(10)) {
            let (n, b) = (progress.messages(), progress.bytes());
            let mb_s = b as f64 / 1e6 / started.elapsed().as_secs_f64();
            tracing::info!("recording: {n} messages, {} ({mb_s:.2} MB/s)", dynav_recorder::format_bytes(b));
        }
    });
    let result = dynav_recorder::record::run(cfg, stop);
    done.stop();
    let _ = ticker.join();
    // Ends the endpoint also when the recording ended by itself (--duration, an error).
    drop(endpoint);
    let report = result?;
    out!("{}", report.format());
    Ok(())
}

fn against(args: ReplayArgs, policy: &str) -> Result<()> {
    use dynav_recorder::against::{self, Against, AgainstConfig};
    let target = Against::parse(policy);
    let mut cfg = AgainstConfig::new(&args.file, target.clone());
    cfg.bus = args.zenoh.to_bus();
    cfg.deterministic = args.deterministic;
    cfg.keys = args.keys;
    cfg.start = args.start.as_deref().map(dynav_recorder::parse_duration).transpose().context("--start")?;
    cfg.end = args.end.as_deref().map(dynav_recorder::parse_duration).transpose().context("--end")?;
    cfg.top = args.top;
    cfg.threshold = args.threshold;
    cfg.timeout = std::time::Duration::from_millis(args.timeout_ms);
    cfg.plot = if args.no_plot {
        None
    } else {
        Some(args.plot.unwrap_or_else(|| {
            let stem =
                |p: &std::path::Path| p.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
            let other = match &target {
                Against::Server(name) => name.clone(),
                Against::Onnx(path) => stem(path),
            };
            PathBuf::from(format!("{}-vs-{other}.svg", stem(&args.file)))
        }))
    };
    let report = against::run(cfg, stop_on_signals("finishing", Repeat::Ignore))?;
    out!("{}", report.format());
    Ok(())
}

/// `dynav replay`.
pub fn replay(args: ReplayArgs) -> Result<()> {
    if let Some(policy) = args.against.clone() {
        if args.foxglove.foxglove.is_some() {
            bail!("--foxglove shows what replay publishes; with --against it publishes nothing");
        }
        return against(args, &policy);
    }
    if args.deterministic || args.plot.is_some() || args.no_plot {
        bail!("--deterministic, --plot and --no-plot only apply with --against");
    }
    let mut cfg = ReplayConfig::new(&args.file);
    cfg.rate = args.rate;
    cfg.looped = args.looped;
    cfg.keys = args.keys;
    cfg.start = args.start.as_deref().map(dynav_recorder::parse_duration).transpose().context("--start")?;
    cfg.end = args.end.as_deref().map(dynav_recorder::parse_duration).transpose().context("--end")?;
    cfg.settle = dynav_recorder::parse_duration(&args.settle).context("--settle")?;
    let stop = stop_on_signals("finishing", Repeat::Ignore);
    // The replay opens its own session: the forwarder's session is one it reaches.
    let mut bus = args.zenoh.to_bus();
    let foxglove = args.foxglove.serve_beside(&mut bus, "dynav replay", &stop)?;
    cfg.bus = bus;
    let report = dynav_recorder::replay::run(cfg, stop);
    drop(foxglove);
    out!("{}", report?.format());
    Ok(())
}

fn recover(file: &std::path::Path, out: Option<PathBuf>, compression: Compression, force: bool) -> Result<()> {
    let out = out.unwrap_or_else(|| file.to_owned());
    let report = dynav_recorder::recover::recover(file, &out, compression, force)?;
    out!("{}", report.format());
    Ok(())
}

/// `dynav inspect`.
pub fn inspect(args: InspectArgs) -> Result<()> {
    if args.recover {
        return recover(&args.file, args.out, compression(&args.compression)?, args.force);
    }
    if args.out.is_some() || args.force {
        bail!("--out and --force only apply with --recover");
    }
    let report = dynav_recorder::inspect::inspect(&args.file)?;
    out!("{report}");
    if report.needs_recovery() {
        std::process::exit(2);
    }
    Ok(())
}

/// `dynav bench record`.
pub fn bench(args: BenchRecordArgs) -> Result<()> {
    let opts = dynav_recorder::bench::Options {
        writer_mb: args.writer_mb,
        stream_s: args.stream_s,
        max_s: args.max_s,
        writer: WriterOptions {
            compression: compression(&args.compression)?,
            compression_level: args.compression_level,
            ..WriterOptions::default()
        },
        ..Default::default()
    };
    let rows = dynav_recorder::bench::run(&opts, |stage| eprintln!("bench: {stage} ..."))?;
    out!("{}", dynav_recorder::bench::format_table(&rows));
    Ok(())
}
