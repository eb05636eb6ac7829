//! The router command (`dynav router` and the thin `dynav-router`, one implementation): a Zenoh
//! router built from this workspace's zenoh, so with its TLS fix (`vendor/zenoh-link-tls`), in
//! place of a zenohd installed separately (which carries the unpatched link, and takes about 19
//! minutes to build).
//!
//! It reads a zenohd-style JSON5 config (`deploy/zenoh/router.json5`, `router-tls.json5`: mode,
//! listen endpoints, TLS, `access_control`), opens a Zenoh session in router mode with it, and
//! routes until SIGINT or SIGTERM. `--listen` replaces the config's listen endpoints (as
//! zenohd's `--listen` does). With `--metrics` it serves `dynav_zenoh_session_open` and the
//! messages its access control refused (`dynav_zenoh_acl_denied_total`), healthy while the
//! session is open. No plugins, no REST API and no storage: dynav needs none of them.

use crate::metrics::MetricsArgs;
use crate::signals::{stop_on_signals, Repeat};
use anyhow::{bail, Context, Result};
use clap::Args;
use dynav_metrics::{Registry, ServiceMetrics, SessionGauge};
use dynav_proto::bus::ZenohContext;
use std::path::PathBuf;

/// The router's flags.
#[derive(Args, Debug, Clone)]
pub struct RouterArgs {
    /// The router's Zenoh config (JSON5, as zenohd takes it; `mode` must be "router"), e.g.
    /// deploy/zenoh/router-tls.json5
    #[arg(long, value_name = "FILE")]
    pub config: PathBuf,
    /// Listen on these endpoints instead of the config's listen/endpoints (repeat for several)
    #[arg(long = "listen", value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    #[command(flatten)]
    pub metrics: MetricsArgs,
}

/// The router's metrics: its session, and (added by every endpoint) its ACL refusals.
#[derive(Debug, Clone, Default)]
pub struct RouterMetrics {
    /// `dynav_zenoh_session_open`.
    pub session: SessionGauge,
}

impl ServiceMetrics for RouterMetrics {
    fn register(&self, r: &mut Registry) {
        self.session.register(r);
    }

    fn health(&self) -> Result<(), String> {
        if self.session.is_open() {
            Ok(())
        } else {
            Err("the router's Zenoh session is not open".into())
        }
    }
}

impl RouterArgs {
    /// The Zenoh config the router opens: the file, checked to be a router's, with `--listen`
    /// put in place of its endpoints.
    ///
    /// # Errors
    /// If the file cannot be read or parsed, is not a router's config, or an endpoint is refused.
    pub fn zenoh_config(&self) -> Result<zenoh::Config> {
        let file = self.config.display();
        let mut config =
            zenoh::Config::from_file(&self.config).zenoh(|| format!("reading the router config {file}"))?;
        let mode = config.get_json("mode").unwrap_or_default();
        if mode.trim_matches('"') != "router" {
            bail!("{file} is not a router's config: its mode is {mode}, and a router needs mode: \"router\"");
        }
        if !self.listen.is_empty() {
            let endpoints = serde_json::to_string(&self.listen).context("the --listen endpoints")?;
            config
                .insert_json5("listen/endpoints", &endpoints)
                .zenoh(|| format!("--listen {}", self.listen.join(" ")))?;
        }
        Ok(config)
    }
}

/// Runs the router until SIGINT or SIGTERM.
///
/// # Errors
/// If the config is refused (see [`RouterArgs::zenoh_config`]), the session cannot be opened
/// (e.g. a listen endpoint in use, a missing certificate file), or the metrics endpoint cannot
/// listen.
pub fn run_router(args: RouterArgs, rt: tokio::runtime::Runtime) -> Result<()> {
    let config = args.zenoh_config()?;
    let listen = config.get_json("listen/endpoints").unwrap_or_default();
    let stop = stop_on_signals("stopping", Repeat::Ignore);
    let metrics = RouterMetrics::default();
    let _endpoint = args.metrics.serve_service(&metrics, &stop)?;
    rt.block_on(async {
        let session = zenoh::open(config).await.zenoh(|| format!("opening the router ({})", args.config.display()))?;
        metrics.session.set_open(true);
        tracing::info!(zid = %session.zid(), "dynav router listening on {listen}");
        stop.wait_async().await;
        metrics.session.set_open(false);
        session.close().await.zenoh(|| "closing the router's session".into())?;
        tracing::info!("dynav router stopped");
        Ok(())
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn args(config: PathBuf, listen: &[&str]) -> RouterArgs {
        RouterArgs { config, listen: listen.iter().map(|s| s.to_string()).collect(), metrics: MetricsArgs::default() }
    }

    fn root() -> PathBuf {
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
    }

    #[test]
    fn the_deployed_router_configs_are_taken_and_listen_replaces_their_endpoints() {
        for file in ["deploy/zenoh/router.json5", "deploy/zenoh/router-tls.json5"] {
            let c = args(root().join(file), &[]).zenoh_config().unwrap();
            assert_eq!(c.get_json("mode").unwrap(), "\"router\"", "{file}");
            let c = args(root().join(file), &["tcp/127.0.0.1:7999", "tls/127.0.0.1:7998"]).zenoh_config().unwrap();
            assert_eq!(c.get_json("listen/endpoints").unwrap(), "[\"tcp/127.0.0.1:7999\",\"tls/127.0.0.1:7998\"]");
        }
    }

    #[test]
    fn a_config_that_is_not_a_routers_or_not_there_is_refused_by_name() {
        let dir = std::env::temp_dir().join(format!("dynav-router-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let peer = dir.join("peer.json5");
        std::fs::write(&peer, "{ mode: \"peer\" }").unwrap();
        let e = format!("{:#}", args(peer, &[]).zenoh_config().unwrap_err());
        assert!(e.contains("peer.json5 is not a router's config") && e.contains("\"peer\""), "{e}");
        let e = format!("{:#}", args(dir.join("missing.json5"), &[]).zenoh_config().unwrap_err());
        assert!(e.contains("reading the router config") && e.contains("missing.json5"), "{e}");
        let bad = dir.join("router.json5");
        std::fs::write(&bad, "{ mode: \"router\" }").unwrap();
        let e = format!("{:#}", args(bad, &["nonsense"]).zenoh_config().unwrap_err());
        assert!(e.contains("--listen nonsense"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
