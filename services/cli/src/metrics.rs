//! `--metrics ADDR`: the Prometheus metrics and health endpoint of every long-running service
//! command (`dynav serve`, `sim`, `bridge`, `record`, and `dynav-bridge`), off by default.
//!
//! The command fills a [`Registry`] with its service's metrics and hands it, with the service's
//! health check, to [`MetricsArgs::serve`]; with `--metrics` given, that binds the address and
//! serves `GET /metrics` and `GET /healthz` (see [`dynav_metrics::http`]) on a thread of its own
//! (its own small tokio runtime, so that a busy or blocking service never delays a scrape) until
//! the command's stop request or until the returned [`MetricsServer`] is dropped.

use anyhow::{Context, Result};
use clap::Args;
use dynav_metrics::http::Endpoint;
use dynav_metrics::{Registry, ServiceMetrics};
use dynav_proto::stop::Stop;
use std::net::SocketAddr;

/// The `--metrics` flag.
#[derive(Args, Debug, Clone, Default, PartialEq, Eq)]
pub struct MetricsArgs {
    /// Serve Prometheus metrics (GET /metrics) and a health check (GET /healthz: 200 "ok", or 503
    /// and the reason) over HTTP on this address, e.g. 127.0.0.1:9464 (default: off).
    #[arg(long = "metrics", value_name = "ADDR")]
    pub metrics: Option<SocketAddr>,
}

/// A running metrics endpoint; dropping it stops it.
#[derive(Debug)]
pub struct MetricsServer {
    addr: SocketAddr,
    done: Stop,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl MetricsServer {
    /// The address it listens on (the port the OS chose for port 0).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }
}

impl Drop for MetricsServer {
    fn drop(&mut self) {
        self.done.stop();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl MetricsArgs {
    /// [`Self::serve`] for a service's metrics: a registry holding them, and their health.
    ///
    /// # Errors
    /// As [`Self::serve`].
    pub fn serve_service(&self, metrics: &impl ServiceMetrics, stop: &Stop) -> Result<Option<MetricsServer>> {
        let mut registry = Registry::new();
        metrics.register(&mut registry);
        let m = metrics.clone();
        self.serve(registry, move || m.health(), stop)
    }

    /// With `--metrics ADDR`: serves `registry` and `health` on ADDR until `stop` is asked for
    /// (or the returned server is dropped); without it, nothing (`None`). It returns once the
    /// address is bound, so a scraper can connect as soon as this returns.
    ///
    /// # Errors
    /// If the address cannot be listened on, or the endpoint's thread cannot be started.
    pub fn serve(
        &self,
        mut registry: Registry,
        health: impl Fn() -> Result<(), String> + Send + Sync + 'static,
        stop: &Stop,
    ) -> Result<Option<MetricsServer>> {
        let Some(addr) = self.metrics else { return Ok(None) };
        crate::acl_log::register(&mut registry);
        let done = Stop::new();
        let (stop, done2) = (stop.clone(), done.clone());
        let (bound_tx, bound_rx) = std::sync::mpsc::channel::<Result<SocketAddr>>();
        let thread = std::thread::Builder::new()
            .name("dynav-metrics".into())
            .spawn(move || {
                let rt = match tokio::runtime::Builder::new_current_thread().enable_all().build() {
                    Ok(rt) => rt,
                    Err(e) => {
                        let _ = bound_tx.send(Err(anyhow::Error::from(e).context("starting the metrics runtime")));
                        return;
                    }
                };
                rt.block_on(async move {
                    let endpoint = match Endpoint::bind(addr, registry, health).await {
                        Ok(ep) => ep,
                        Err(e) => {
                            let _ = bound_tx.send(Err(anyhow::Error::from(e).context("--metrics")));
                            return;
                        }
                    };
                    let _ = bound_tx.send(Ok(endpoint.local_addr()));
                    endpoint
                        .serve(async move {
                            tokio::select! {
                                () = stop.wait_async() => {}
                                () = done2.wait_async() => {}
                            }
                        })
                        .await;
                });
            })
            .context("starting the metrics thread")?;
        let addr = match bound_rx.recv() {
            Ok(r) => r?,
            Err(_) => anyhow::bail!("the metrics thread ended before it listened on {addr}"),
        };
        tracing::info!("metrics on http://{addr}/metrics, health on http://{addr}/healthz");
        Ok(Some(MetricsServer { addr, done, thread: Some(thread) }))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use clap::Parser;
    use std::io::{Read, Write};

    #[derive(Parser, Debug)]
    struct Cli {
        #[command(flatten)]
        metrics: MetricsArgs,
    }

    fn get(addr: SocketAddr, path: &str) -> String {
        let mut s = std::net::TcpStream::connect(addr).unwrap();
        s.set_read_timeout(Some(std::time::Duration::from_secs(10))).unwrap();
        write!(s, "GET {path} HTTP/1.1\r\nHost: x\r\n\r\n").unwrap();
        let mut out = String::new();
        s.read_to_string(&mut out).unwrap();
        out
    }

    #[test]
    fn the_flag_is_off_by_default_and_takes_an_address() {
        assert_eq!(Cli::try_parse_from(["x"]).unwrap().metrics.metrics, None);
        let a = Cli::try_parse_from(["x", "--metrics", "127.0.0.1:9464"]).unwrap().metrics.metrics;
        assert_eq!(a, Some("127.0.0.1:9464".parse().unwrap()));
        assert!(Cli::try_parse_from(["x", "--metrics", "[::1]:9464"]).is_ok());
        for bad in ["9464", "localhost", "127.0.0.1", "127.0.0.1:99999"] {
            assert!(Cli::try_parse_from(["x", "--metrics", bad]).is_err(), "{bad}");
        }
        let off = MetricsArgs::default().serve(Registry::new(), || Ok(()), &Stop::new()).unwrap();
        assert!(off.is_none(), "nothing is served without --metrics");
    }

    #[test]
    fn it_serves_until_the_stop_and_refuses_a_taken_address() {
        let mut r = Registry::new();
        r.counter("cli_test", "A counter", None).inc();
        let args = MetricsArgs { metrics: Some("127.0.0.1:0".parse().unwrap()) };
        let stop = Stop::new();
        let server = args.serve(r, || Err("not yet".into()), &stop).unwrap().unwrap();
        let addr = server.addr();
        assert_ne!(addr.port(), 0);
        let m = get(addr, "/metrics");
        assert!(m.starts_with("HTTP/1.1 200 OK") && m.contains("\ndynav_cli_test_total 1\n"), "{m}");
        let h = get(addr, "/healthz");
        assert!(h.starts_with("HTTP/1.1 503") && h.ends_with("\r\n\r\nnot yet\n"), "{h}");
        // The same address again: bound already.
        let again = MetricsArgs { metrics: Some(addr) }.serve(Registry::new(), || Ok(()), &stop);
        let e = format!("{:#}", again.unwrap_err());
        assert!(e.contains("--metrics") && e.contains(&addr.to_string()), "{e}");
        stop.stop();
        drop(server); // joins the thread, which the stop already ended
        assert!(std::net::TcpStream::connect(addr).is_err(), "stopped");
    }
}
