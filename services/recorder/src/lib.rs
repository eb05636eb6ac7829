//! # dynav-recorder: every sample on the bus to MCAP, and back
//!
//! DESIGN §9. The recorder subscribes to key expressions (default `dynav/**`) and writes every
//! sample to an [MCAP](https://mcap.dev) file with the `ros2` profile, so that Foxglove, the
//! `mcap` tools, rosbag2 and `rosbags` open it:
//!
//! * one channel per key; the channel's topic is the Zenoh key itself (so that a replay
//!   republishes on the same key);
//! * schema encoding `ros2msg` with the full `.msg` text of the payload type and its
//!   dependencies (rosbag2's concatenated form), message encoding `cdr`;
//! * log time = the instant the sample was received (Unix ns, made non-decreasing), publish
//!   time = the message's `std_msgs/Header` stamp where it starts with one, else the log time;
//! * `offered_qos_profiles` channel metadata (best effort for sensor streams, reliable for the
//!   rest, as the services publish them);
//! * a metadata record `dynav.session` at the start of each file (dynav version, hostname,
//!   start time, the recorder's configuration) and `dynav.session.end` at a clean finish
//!   (policies and versions seen, unknown keys, counts);
//! * keys whose type cannot be told are recorded too, as schema-less channels holding the raw
//!   bytes, and reported — never dropped silently;
//! * act queries are recorded through the policy server's `dynav/policy/{name}/exchange` key
//!   (`dynav_msgs/ActExchange`: each answered request with its reply), like any other key.
//!
//! Crash safety: a chunk is closed and handed to the OS at least every
//! [`WriterOptions::flush_interval`] (default 1 s), so a recorder killed with SIGKILL leaves a
//! file whose every completed chunk is readable, followed by at most one incomplete chunk;
//! [`recover::recover`] rewrites it into a valid indexed MCAP. A stop request ([`Stop`])
//! finishes the file (summary, indexes, footer, fsync).
//!
//! Replaying against another policy ([`against::run`]) sends every recorded observation (the
//! requests of the recorded exchanges) to a policy server by name or to an ONNX file, through
//! `dynav-policy`'s client and server, and reports how the actions differ.
//!
//! Metrics and health of a recording ([`metrics`]) are exposed by `dynav record --metrics ADDR`.
//!
//! Entry points (each blocking; call from a plain thread, not from inside an async task):
//! [`record::run`], [`replay::run`], [`against::run`], [`inspect::inspect`],
//! [`recover::recover`], [`bench::run`].

pub mod against;
pub mod bagmeta;
pub mod bench;
pub mod bus;
pub mod inspect;
pub mod metrics;
pub mod reader;
pub mod record;
pub mod recover;
pub mod replay;
pub mod summary;
pub mod types;
pub mod writer;

use std::path::PathBuf;
use std::time::Duration;

pub use writer::{Compression, Split, WriterOptions};

/// Version of dynav that wrote a file (recorded in the session metadata).
pub const DYNAV_VERSION: &str = env!("CARGO_PKG_VERSION");

/// Errors of the recorder.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RecorderError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        #[source]
        source: std::io::Error,
    },
    /// The MCAP library refused a record or a file.
    #[error("{path}: MCAP: {source}")]
    Mcap {
        /// The file.
        path: PathBuf,
        /// What the mcap crate said.
        #[source]
        source: mcap::McapError,
    },
    /// The file is not an MCAP file (or not one the reader can make sense of).
    #[error("{path}: {reason}")]
    NotMcap {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// A setting is invalid.
    #[error("invalid setting: {0}")]
    Config(String),
    /// A type name is not one of the embedded message types.
    #[error("unknown message type {0:?}")]
    UnknownType(String),
    /// The Zenoh session could not be opened.
    #[error(transparent)]
    Open(#[from] dynav_proto::bus::OpenError),
    /// A Zenoh call failed (declaring, subscribing, publishing).
    #[error(transparent)]
    Bus(#[from] dynav_proto::bus::ZenohError),
    /// A key expression of the settings is not valid.
    #[error("invalid setting: {setting} {key:?} is not a valid key expression")]
    KeyExpr {
        /// Which setting (`keys`, `types`, ...).
        setting: &'static str,
        /// The key expression.
        key: String,
        /// What Zenoh said.
        #[source]
        source: zenoh::Error,
    },
    /// A Zenoh key could not be built.
    #[error("cannot build a zenoh key")]
    Key(#[from] dynav_proto::KeyError),
    /// A message could not be CDR-encoded.
    #[error("cannot encode a message as CDR")]
    Encode(#[from] dynav_proto::CdrError),
    /// A socket, a thread or a runtime could not be set up.
    #[error("{what}")]
    System {
        /// What was being done.
        what: String,
        /// What the OS said.
        #[source]
        source: std::io::Error,
    },
    /// A thread of the recorder panicked.
    #[error("the {0} thread panicked")]
    Panicked(&'static str),
    /// The recorder benchmark could not set itself up.
    #[error("bench: {0}")]
    Bench(String),
    /// Too many channels for one MCAP file (ids are 16 bit).
    #[error("{path}: more than 65535 channels in one file")]
    TooManyChannels {
        /// The file.
        path: PathBuf,
    },
    /// The policy comparison failed.
    #[error("comparison: {0}")]
    Compare(String),
    /// The ONNX file to compare against cannot be loaded.
    #[error("comparison: cannot load {path}")]
    CompareModel {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: dynav_policy::model::ModelError,
    },
    /// The ONNX file to compare against cannot be served.
    #[error("comparison: cannot serve {path}")]
    CompareServer {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: Box<dynav_policy::server::ServerError>,
    },
    /// The policy to compare against cannot be asked.
    #[error("comparison: cannot ask the {against}")]
    ComparePolicy {
        /// The policy (`policy server "NAME"`, `ONNX file PATH`).
        against: String,
        /// Why.
        #[source]
        source: dynav_policy::ClientError,
    },
}

impl RecorderError {
    pub(crate) fn io(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> RecorderError {
        let path = path.into();
        move |source| RecorderError::Io { path, source }
    }

    pub(crate) fn mcap(path: impl Into<PathBuf>) -> impl FnOnce(mcap::McapError) -> RecorderError {
        let path = path.into();
        move |source| RecorderError::Mcap { path, source }
    }

    /// A [`RecorderError::KeyExpr`] for `key` of `setting`.
    pub(crate) fn key_expr(setting: &'static str, key: &str) -> impl FnOnce(zenoh::Error) -> RecorderError {
        let key = key.to_owned();
        move |source| RecorderError::KeyExpr { setting, key, source }
    }
}

/// The cooperative stop request every recorder entry point takes (dynav's one stop type, from
/// `dynav-proto`): [`Stop::stop`] makes the recorder finish its file; waiting on it wakes as soon
/// as a stop is asked for.
pub use dynav_proto::stop::Stop;

/// The machine's host name (`/proc/sys/kernel/hostname`, `/etc/hostname`, `$HOSTNAME`), or
/// `"unknown"`.
pub fn hostname() -> String {
    ["/proc/sys/kernel/hostname", "/etc/hostname"]
        .iter()
        .find_map(|p| std::fs::read_to_string(p).ok().map(|s| s.trim().to_owned()).filter(|s| !s.is_empty()))
        .or_else(|| std::env::var("HOSTNAME").ok().filter(|s| !s.is_empty()))
        .unwrap_or_else(|| "unknown".to_owned())
}

/// Formats Unix nanoseconds as an RFC 3339 UTC time with millisecond precision.
pub fn format_utc(ns: u64) -> String {
    let secs = ns / 1_000_000_000;
    let ms = (ns / 1_000_000) % 1000;
    let days = (secs / 86_400) as i64;
    let rem = secs % 86_400;
    // Civil from days (Howard Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!("{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}.{ms:03}Z", rem / 3600, (rem % 3600) / 60, rem % 60)
}

/// Formats a byte count with a binary unit (`12.3 MiB`).
pub fn format_bytes(bytes: u64) -> String {
    const UNITS: [&str; 5] = ["B", "KiB", "MiB", "GiB", "TiB"];
    let mut v = bytes as f64;
    let mut u = 0;
    while v >= 1024.0 && u + 1 < UNITS.len() {
        v /= 1024.0;
        u += 1;
    }
    if u == 0 {
        format!("{bytes} B")
    } else {
        format!("{v:.1} {}", UNITS[u])
    }
}

/// Parses a size with an optional unit: `512`, `64K`, `100M`, `2G` (binary multiples; a
/// trailing `B`/`iB` is accepted).
///
/// # Errors
/// [`RecorderError::Config`] for anything else.
pub fn parse_size(s: &str) -> Result<u64, RecorderError> {
    let t = s.trim();
    let t = t.strip_suffix("iB").or_else(|| t.strip_suffix('B')).unwrap_or(t);
    let (num, mult) = match t.char_indices().last() {
        Some((i, c)) if c.is_ascii_alphabetic() => {
            let m: u64 = match c.to_ascii_uppercase() {
                'K' => 1 << 10,
                'M' => 1 << 20,
                'G' => 1 << 30,
                'T' => 1 << 40,
                _ => return Err(RecorderError::Config(format!("size {s:?}: unknown unit {c:?} (use K, M, G or T)"))),
            };
            (&t[..i], m)
        }
        _ => (t, 1),
    };
    let v: f64 = num.trim().parse().map_err(|_| RecorderError::Config(format!("size {s:?} is not a number")))?;
    if !v.is_finite() || v <= 0.0 {
        return Err(RecorderError::Config(format!("size {s:?} must be positive")));
    }
    Ok((v * mult as f64) as u64)
}

/// Parses a duration: seconds (`90`, `1.5`) or with a unit (`500ms`, `30s`, `10m`, `2h`).
///
/// # Errors
/// [`RecorderError::Config`] for anything else.
pub fn parse_duration(s: &str) -> Result<Duration, RecorderError> {
    let t = s.trim();
    let (num, scale) = if let Some(n) = t.strip_suffix("ms") {
        (n, 1e-3)
    } else if let Some(n) = t.strip_suffix('s') {
        (n, 1.0)
    } else if let Some(n) = t.strip_suffix('m') {
        (n, 60.0)
    } else if let Some(n) = t.strip_suffix('h') {
        (n, 3600.0)
    } else {
        (t, 1.0)
    };
    let v: f64 = num.trim().parse().map_err(|_| RecorderError::Config(format!("duration {s:?} is not a number")))?;
    if !v.is_finite() || v < 0.0 {
        return Err(RecorderError::Config(format!("duration {s:?} must be a non-negative number")));
    }
    Duration::try_from_secs_f64(v * scale).map_err(|e| RecorderError::Config(format!("duration {s:?}: {e}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_formatting() {
        assert_eq!(format_utc(0), "1970-01-01T00:00:00.000Z");
        assert_eq!(format_utc(1_700_000_000_123_000_000), "2023-11-14T22:13:20.123Z");
        assert_eq!(format_utc(951_782_400_000_000_000), "2000-02-29T00:00:00.000Z");
    }

    #[test]
    fn sizes_and_durations() {
        assert_eq!(parse_size("512").expect("n"), 512);
        assert_eq!(parse_size("64K").expect("k"), 65_536);
        assert_eq!(parse_size("1.5MiB").expect("m"), 1_572_864);
        assert_eq!(parse_size("2G").expect("g"), 2 << 30);
        assert!(parse_size("-1").is_err() && parse_size("3X").is_err() && parse_size("").is_err());
        assert_eq!(parse_duration("90").expect("s"), Duration::from_secs(90));
        assert_eq!(parse_duration("500ms").expect("ms"), Duration::from_millis(500));
        assert_eq!(parse_duration("10m").expect("m"), Duration::from_secs(600));
        assert_eq!(parse_duration("1.5h").expect("h"), Duration::from_secs(5400));
        assert!(parse_duration("x").is_err() && parse_duration("-2s").is_err());
        assert_eq!(format_bytes(1023), "1023 B");
        assert_eq!(format_bytes(1536), "1.5 KiB");
    }

    #[test]
    fn stop_wakes_waiters() {
        let stop = Stop::new();
        assert!(!stop.wait_timeout(Duration::from_millis(1)));
        let s2 = stop.clone();
        let t = std::thread::spawn(move || s2.wait_timeout(Duration::from_secs(30)));
        std::thread::sleep(Duration::from_millis(20));
        stop.stop();
        assert!(t.join().expect("join"));
        assert!(stop.is_stopped());
    }
}
