//! dynav-cli: the command-line pieces that both dynav binaries share — the full `dynav` CLI
//! (services/dynav) and the thin drone binary `dynav-bridge` (this crate's `src/bin`).
//!
//! * [`ZenohArgs`]: the `--listen`, `--connect` and `--mode` flags of every service command, with
//!   TLS (`--tls-ca`, `--tls-cert`, `--tls-key`, `--tls-no-verify-name`) and access control
//!   (`--acl`).
//! * [`MetricsArgs`] ([`metrics`]): the `--metrics ADDR` flag of every long-running service, which
//!   serves its Prometheus metrics and health check over HTTP; [`acl_log`] adds to each the
//!   messages zenoh's access control refused.
//! * [`FoxgloveArgs`] ([`foxglove`]): the `--foxglove ADDR` flag, a Foxglove WebSocket server
//!   streaming the command's bus traffic live (`dynav_viz`).
//! * [`signals`]: SIGINT and SIGTERM turned into a [`dynav_proto::stop::Stop`].
//! * [`out!`] and [`outln!`] (with [`write_stdout`]): stdout that a closed pipe ends quietly.
//! * [`init_tracing`] and [`runtime`]: logging to stderr and the commands' tokio runtime.
//! * [`bridge_cmd`]: the bridge command (`dynav bridge` and `dynav-bridge`, one implementation).
//! * [`router_cmd`]: the Zenoh router (`dynav router` and `dynav-router`, one implementation).
//!
//! This crate must stay light: it depends on the proto crate, the bridge (with the policy
//! *client* only) and the CLI plumbing, never on the simulator, the learner, burn, rapier or ONNX
//! Runtime (`tests/thin_closure.rs` holds that).

use anyhow::{Context, Result};
use clap::Args;
use std::path::PathBuf;

pub mod acl_log;
pub mod bridge_cmd;
pub mod foxglove;
pub mod metrics;
pub mod router_cmd;
pub mod signals;

pub use foxglove::FoxgloveArgs;
pub use metrics::MetricsArgs;

/// `print!` for the CLI's output: a closed pipe (`dynav inspect FILE | head`) ends the process
/// quietly with status 0 instead of panicking as `print!` does.
#[macro_export]
macro_rules! out {
    ($($t:tt)*) => { $crate::write_stdout(format_args!($($t)*)) };
}

/// `println!` for the CLI's output; see [`out!`].
#[macro_export]
macro_rules! outln {
    () => { $crate::write_stdout(format_args!("\n")) };
    ($($t:tt)*) => { $crate::write_stdout(format_args!("{}\n", format_args!($($t)*))) };
}

/// Writes to stdout; on a closed pipe exits 0 (the reader has what it wanted), on any other
/// write error exits 1 with a message. Use it through [`out!`] and [`outln!`].
pub fn write_stdout(args: std::fmt::Arguments<'_>) {
    use std::io::Write;
    let mut o = std::io::stdout().lock();
    if let Err(e) = o.write_fmt(args).and_then(|()| o.flush()) {
        if e.kind() == std::io::ErrorKind::BrokenPipe {
            std::process::exit(0);
        }
        eprintln!("{}: cannot write to stdout: {e}", program_name());
        std::process::exit(1);
    }
}

/// The name this process was started as (`dynav`, `dynav-bridge`), for messages.
fn program_name() -> String {
    std::env::args_os()
        .next()
        .and_then(|a| std::path::Path::new(&a).file_name().map(|n| n.to_string_lossy().into_owned()))
        .unwrap_or_else(|| "dynav".into())
}

/// The TLS flags: this process's certificate for `tls/` endpoints (in [`ZenohArgs`], and in
/// commands that reach one endpoint, such as `dynav sitl --policy-endpoint`).
#[derive(Args, Debug, Clone, Default)]
pub struct TlsArgs {
    /// CA certificate (PEM) that signs every peer's certificate: turns on TLS with mutual
    /// authentication for `tls/HOST:PORT` endpoints (with --tls-cert and --tls-key).
    #[arg(long, value_name = "FILE", requires_all = ["tls_cert", "tls_key"])]
    pub tls_ca: Option<PathBuf>,
    /// This process's certificate (PEM); its common name (CN) is its identity for access control.
    #[arg(long, value_name = "FILE", requires_all = ["tls_ca", "tls_key"])]
    pub tls_cert: Option<PathBuf>,
    /// The private key (PEM) of --tls-cert.
    #[arg(long, value_name = "FILE", requires_all = ["tls_ca", "tls_cert"])]
    pub tls_key: Option<PathBuf>,
    /// Do not check that a listener's certificate names the host of the connect endpoint.
    #[arg(long, requires = "tls_ca")]
    pub tls_no_verify_name: bool,
}

impl TlsArgs {
    /// The TLS settings of these flags (`None` without them; clap makes the three go together).
    #[must_use]
    pub fn to_tls(&self) -> Option<dynav_proto::bus::TlsConfig> {
        match (&self.tls_ca, &self.tls_cert, &self.tls_key) {
            (Some(ca), Some(cert), Some(key)) => Some(dynav_proto::bus::TlsConfig {
                verify_name_on_connect: !self.tls_no_verify_name,
                ..dynav_proto::bus::TlsConfig::new(ca, cert, key)
            }),
            _ => None,
        }
    }
}

/// The Zenoh session flags of every command that joins the bus.
#[derive(Args, Debug, Clone)]
pub struct ZenohArgs {
    /// Zenoh endpoints to listen on: tcp/HOST:PORT, tls/HOST:PORT or unixsock-stream//PATH (a
    /// Unix-domain socket, for processes of one machine); default: a free loopback port.
    #[arg(long = "listen", value_name = "ENDPOINT")]
    listen: Vec<String>,
    /// Zenoh endpoints to connect to (peers or a zenohd router), in the forms --listen takes.
    #[arg(long = "connect", value_name = "ENDPOINT")]
    connect: Vec<String>,
    /// Zenoh session mode.
    #[arg(long, default_value = "peer", value_parser = ["peer", "client"])]
    mode: String,
    #[command(flatten)]
    tls: TlsArgs,
    /// Access control for the links this process accepts: a dynav ACL file (TOML: roles ->
    /// certificate common names, see deploy/zenoh/acl.toml). Needs TLS and --listen.
    #[arg(long, value_name = "FILE", requires = "tls_ca")]
    acl: Option<PathBuf>,
    /// A Zenoh config file (JSON5) whose sections are set over these flags' settings: per-key
    /// QoS, transport queues, ... (e.g. deploy/zenoh/drone-client.json5 on a drone over Wi-Fi).
    #[arg(long, value_name = "FILE")]
    zenoh_config: Option<PathBuf>,
}

impl ZenohArgs {
    /// The bus settings of these flags: a peer with no `--listen` listens on a free loopback port.
    #[must_use]
    pub fn to_bus(&self) -> dynav_proto::bus::BusConfig {
        dynav_proto::bus::BusConfig {
            mode: self.mode.clone(),
            listen: if self.listen.is_empty() && self.mode == "peer" {
                vec!["tcp/127.0.0.1:0".into()]
            } else {
                self.listen.clone()
            },
            connect: self.connect.clone(),
            tls: self.tls.to_tls(),
            acl: self.acl.clone(),
            zenoh_config: self.zenoh_config.clone(),
        }
    }
}

/// The log filter without `RUST_LOG`: Zenoh's warnings (a refused TLS handshake among them),
/// and its access control's info lines (a link whose certificate matches no ACL subject). Each
/// ACL decision is logged at trace level:
/// `RUST_LOG=info,zenoh=warn,zenoh::net::routing::interceptor::access_control=trace`.
pub const DEFAULT_LOG_FILTER: &str = "info,zenoh=warn,zenoh::net::routing::interceptor::access_control=info";

/// Logs to stderr: `RUST_LOG` if set, else [`DEFAULT_LOG_FILTER`]. Call it once, at start.
///
/// Beside the log, [`acl_log::layer`] counts the messages zenoh's access control refuses, for
/// the `--metrics` endpoints, whatever the log's level.
pub fn init_tracing() {
    use tracing_subscriber::layer::SubscriberExt;
    use tracing_subscriber::util::SubscriberInitExt;
    use tracing_subscriber::Layer;
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(DEFAULT_LOG_FILTER));
    tracing_subscriber::registry()
        .with(tracing_subscriber::fmt::layer().with_writer(std::io::stderr).with_filter(filter))
        .with(acl_log::layer())
        .init();
}

/// The tokio runtime the commands run on (two worker threads).
///
/// # Errors
/// If the runtime cannot be started.
pub fn runtime() -> Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the tokio runtime")
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser, Debug)]
    struct Cli {
        #[command(flatten)]
        zenoh: ZenohArgs,
    }

    #[test]
    fn a_peer_without_listen_gets_a_free_loopback_port() {
        let bus = Cli::try_parse_from(["x"]).unwrap().zenoh.to_bus();
        assert_eq!((bus.mode.as_str(), bus.listen, bus.connect), ("peer", vec!["tcp/127.0.0.1:0".to_string()], vec![]));
        let bus =
            Cli::try_parse_from(["x", "--mode", "client", "--connect", "tcp/10.0.0.1:7447"]).unwrap().zenoh.to_bus();
        assert_eq!(
            (bus.mode.as_str(), bus.listen, bus.connect),
            ("client", vec![], vec!["tcp/10.0.0.1:7447".to_string()])
        );
        assert!(Cli::try_parse_from(["x", "--mode", "router"]).is_err());
    }

    #[test]
    fn tls_flags_come_as_a_set_and_fill_the_bus_settings() {
        let tls = ["--tls-ca", "ca.pem", "--tls-cert", "me.pem", "--tls-key", "me.key"];
        let args = |extra: &[&str]| {
            let mut v = vec!["x", "--mode", "client", "--connect", "tls/10.0.0.1:7447"];
            v.extend_from_slice(extra);
            Cli::try_parse_from(v)
        };
        let bus = args(&tls).unwrap().zenoh.to_bus();
        let t = bus.tls.clone().expect("tls");
        assert_eq!((t.ca, t.cert, t.key), ("ca.pem".into(), "me.pem".into(), "me.key".into()));
        assert!(t.verify_name_on_connect);
        assert_eq!(bus.acl, None);
        assert_eq!(bus.validate(), Ok(()));
        let mut lax = tls.to_vec();
        lax.push("--tls-no-verify-name");
        assert!(!args(&lax).unwrap().zenoh.to_bus().tls.expect("tls").verify_name_on_connect);
        // One file alone is refused by the parser.
        for i in [0, 2, 4] {
            let e = args(&tls[i..i + 2]).expect_err("a lone TLS file").to_string();
            assert!(e.contains("required"), "{e}");
        }
        // --acl needs TLS; with it, the file is passed on.
        assert!(args(&["--acl", "acl.toml"]).is_err());
        let mut with_acl = vec!["x", "--listen", "tls/10.0.0.1:7447", "--acl", "acl.toml"];
        with_acl.extend_from_slice(&tls);
        let bus = Cli::try_parse_from(with_acl).unwrap().zenoh.to_bus();
        assert_eq!(bus.acl, Some("acl.toml".into()));
        assert_eq!(bus.validate(), Ok(()));
        // A TLS endpoint without certificates is caught before Zenoh is asked.
        let bus = Cli::try_parse_from(["x", "--listen", "tls/10.0.0.1:7447"]).unwrap().zenoh.to_bus();
        assert!(bus.validate().expect_err("no certificates").to_string().contains("--tls-cert"));
    }
}
