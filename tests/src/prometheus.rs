//! A real Prometheus server (Debian's `prometheus` package) for the tests that hold the services'
//! `/metrics` endpoints to what Prometheus scrapes, and the small pieces around it: a plain
//! HTTP/1.0 GET, a child process that is killed when the test ends, and PromQL queries against
//! Prometheus's HTTP API.
//!
//! Where `/usr/bin/prometheus` is missing, [`binary`] installs the package with the project's
//! own `tests/setup/debian-packages.sh` (root or password-less sudo, apt-get), as the Python
//! peers are installed into the test venv, so `cargo test --workspace --release` needs nothing
//! installed by hand; where it cannot, the test fails saying why.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// The Prometheus server binary: `$DYNAV_PROMETHEUS` if set, else `/usr/bin/prometheus`,
/// installed first by `tests/setup/debian-packages.sh` if it is missing.
///
/// # Panics
/// If it does not exist and cannot be installed, with what to do about it: the test needs the
/// real server and must not pass without it.
pub fn binary() -> PathBuf {
    static INSTALL: std::sync::Mutex<()> = std::sync::Mutex::new(());
    if let Some(p) = std::env::var_os("DYNAV_PROMETHEUS") {
        let path = PathBuf::from(p);
        assert!(path.is_file(), "DYNAV_PROMETHEUS points at {}, which does not exist", path.display());
        return path;
    }
    let path = PathBuf::from("/usr/bin/prometheus");
    let _one_at_a_time = INSTALL.lock().unwrap_or_else(|e| e.into_inner());
    if !path.is_file() {
        let script = crate::workspace_root().join("tests/setup/debian-packages.sh");
        let out = Command::new("bash").arg(&script).arg("prometheus").output();
        let said = match &out {
            Ok(o) => format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr)),
            Err(e) => format!("cannot run it: {e}"),
        };
        assert!(
            path.is_file(),
            "this test runs the real Prometheus server, and {} does not exist; {} could not install \
             Debian's `prometheus` package (it needs root, or password-less sudo, and apt-get), or point \
             DYNAV_PROMETHEUS at a prometheus binary. It said:\n{said}",
            path.display(),
            script.display()
        );
    }
    path
}

/// A plain `GET path` over HTTP/1.0 (so that the answer is never chunked) to `addr`, with a
/// 10 s deadline for the whole exchange. Returns the status and the body.
///
/// # Errors
/// If the connection fails, times out, or the answer is not HTTP.
pub fn http_get(addr: SocketAddr, path: &str) -> std::io::Result<(u16, String)> {
    let bad = |what: &str| std::io::Error::new(std::io::ErrorKind::InvalidData, what.to_string());
    let mut s = TcpStream::connect_timeout(&addr, Duration::from_secs(5))?;
    s.set_read_timeout(Some(Duration::from_secs(10)))?;
    s.set_write_timeout(Some(Duration::from_secs(10)))?;
    write!(s, "GET {path} HTTP/1.0\r\nHost: {addr}\r\nAccept: */*\r\n\r\n")?;
    let mut raw = Vec::new();
    s.read_to_end(&mut raw)?;
    let text = String::from_utf8_lossy(&raw);
    let (head, body) = text.split_once("\r\n\r\n").ok_or_else(|| bad("no end of the response head"))?;
    let status = head
        .split(' ')
        .nth(1)
        .and_then(|c| c.parse().ok())
        .filter(|_| head.starts_with("HTTP/1."))
        .ok_or_else(|| bad("no HTTP status line"))?;
    Ok((status, body.to_string()))
}

/// `GET /metrics` of a service's endpoint: the page (Prometheus text format).
///
/// # Panics
/// If the endpoint does not answer 200.
pub fn scrape(addr: SocketAddr) -> String {
    match http_get(addr, "/metrics") {
        Ok((200, body)) => body,
        other => panic!("GET /metrics on {addr}: {other:?}"),
    }
}

/// The value of the sample `series` (its name and labels as exposed, e.g.
/// `dynav_zenoh_acl_denied_total{action="put",flow="ingress"}`) in a Prometheus text page.
pub fn sample(page: &str, series: &str) -> Option<f64> {
    page.lines().find_map(|l| l.strip_prefix(series)?.strip_prefix(' ')?.trim().parse().ok())
}

/// `text` percent-encoded for a URL query value.
pub fn url_encode(text: &str) -> String {
    text.bytes()
        .map(|b| {
            if b.is_ascii_alphanumeric() || b"-_.~".contains(&b) {
                (b as char).to_string()
            } else {
                format!("%{b:02X}")
            }
        })
        .collect()
}

/// A child process that is killed (SIGKILL) and reaped when dropped, so that a failing test
/// leaves nothing running. Its stdout and stderr go to `<dir>/<name>.log`.
#[derive(Debug)]
pub struct Daemon {
    name: String,
    child: Option<Child>,
    log: PathBuf,
}

impl Daemon {
    /// Starts `cmd` as `name`, its output into `<log_dir>/<name>.log`.
    ///
    /// # Panics
    /// If the log file cannot be created or the program cannot be started.
    pub fn start(name: &str, cmd: &mut Command, log_dir: &Path) -> Daemon {
        let log = log_dir.join(format!("{name}.log"));
        let file = std::fs::File::create(&log).unwrap_or_else(|e| panic!("create {}: {e}", log.display()));
        let err = file.try_clone().unwrap_or_else(|e| panic!("dup {}: {e}", log.display()));
        let child = cmd
            .stdin(Stdio::null())
            .stdout(Stdio::from(file))
            .stderr(Stdio::from(err))
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {name} ({cmd:?}): {e}"));
        Daemon { name: name.into(), child: Some(child), log }
    }

    /// Its process id.
    pub fn id(&self) -> u32 {
        self.child.as_ref().map_or(0, Child::id)
    }

    /// What it wrote so far (stdout and stderr).
    pub fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// Panics, with its log, if it has exited.
    pub fn assert_running(&mut self) {
        if let Some(c) = self.child.as_mut() {
            if let Ok(Some(status)) = c.try_wait() {
                panic!("{} exited ({status}) early; its log:\n{}", self.name, self.log());
            }
        }
    }

    /// Its exit status once it has exited (it is then reaped), else `None`.
    pub fn exited(&mut self) -> Option<ExitStatus> {
        let status = self.child.as_mut()?.try_wait().ok()??;
        self.child = None;
        Some(status)
    }

    /// Sends `signal` (a `kill` name: `INT`, `TERM`) and waits up to `within` for it to exit.
    /// Returns its exit status, or `None` if it did not exit in time (it is killed on drop).
    pub fn stop(&mut self, signal: &str, within: Duration) -> Option<ExitStatus> {
        let child = self.child.as_mut()?;
        let _ = Command::new("kill").arg(format!("-{signal}")).arg(child.id().to_string()).status();
        let t0 = Instant::now();
        while t0.elapsed() < within {
            if let Ok(Some(status)) = child.try_wait() {
                self.child = None;
                return Some(status);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        None
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// One scrape job: a name and the `host:port` it scrapes `/metrics` from.
#[derive(Debug, Clone)]
pub struct Job {
    /// `job` label.
    pub name: String,
    /// Target address.
    pub target: SocketAddr,
}

/// The Prometheus config of `jobs`, each scraped every `every`.
pub fn config(jobs: &[Job], every: Duration) -> String {
    let ms = every.as_millis().max(1);
    let mut s =
        format!("global:\n  scrape_interval: {ms}ms\n  scrape_timeout: {ms}ms\n  evaluation_interval: {ms}ms\n");
    s.push_str("scrape_configs:\n");
    for j in jobs {
        s.push_str(&format!(
            "  - job_name: {:?}\n    metrics_path: /metrics\n    static_configs:\n      - targets: [{:?}]\n",
            j.name,
            j.target.to_string()
        ));
    }
    s
}

/// A running Prometheus server scraping some jobs, its storage in a directory of the test's.
#[derive(Debug)]
pub struct Prometheus {
    daemon: Daemon,
    addr: SocketAddr,
}

impl Prometheus {
    /// Starts [`binary`] with the config of `jobs` (scraped every `every`), its TSDB and log in
    /// `dir`, its web API on a free loopback port, and waits (up to 30 s) until it is ready.
    ///
    /// # Panics
    /// If there is no Prometheus binary, no free port, or it does not get ready (with its log).
    pub fn start(jobs: &[Job], every: Duration, dir: &Path) -> Prometheus {
        let bin = binary();
        let port = dynav_proto::bus::free_loopback_port().expect("a free port for Prometheus");
        let addr = SocketAddr::from(([127, 0, 0, 1], port));
        let config_file = dir.join("prometheus.yml");
        std::fs::write(&config_file, config(jobs, every)).expect("write prometheus.yml");
        let tsdb = dir.join("tsdb");
        let mut cmd = Command::new(bin);
        cmd.arg(format!("--config.file={}", config_file.display()))
            .arg(format!("--storage.tsdb.path={}", tsdb.display()))
            .arg(format!("--web.listen-address={addr}"))
            .arg("--log.level=warn");
        let mut daemon = Daemon::start("prometheus", &mut cmd, dir);
        let t0 = Instant::now();
        loop {
            if matches!(http_get(addr, "/-/ready"), Ok((200, _))) {
                break;
            }
            daemon.assert_running();
            assert!(t0.elapsed() < Duration::from_secs(30), "Prometheus not ready in 30 s; its log:\n{}", daemon.log());
            std::thread::sleep(Duration::from_millis(100));
        }
        Prometheus { daemon, addr }
    }

    /// Its web address.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Its log so far.
    pub fn log(&self) -> String {
        self.daemon.log()
    }

    /// `GET /api/v1/{what}` as JSON; `data` of a `success` answer.
    ///
    /// # Errors
    /// A message if the request fails or Prometheus says it did not succeed.
    pub fn api(&self, what: &str) -> Result<serde_json::Value, String> {
        let (status, body) = http_get(self.addr, &format!("/api/v1/{what}")).map_err(|e| format!("GET {what}: {e}"))?;
        let v: serde_json::Value =
            serde_json::from_str(&body).map_err(|e| format!("GET {what}: {status}, not JSON ({e}): {body}"))?;
        if v["status"] != "success" {
            return Err(format!("GET {what}: {status}: {body}"));
        }
        Ok(v["data"].clone())
    }

    /// The instant vector of a PromQL query: `(labels, value)` per series.
    ///
    /// # Errors
    /// As [`Prometheus::api`], or an answer that is not a vector.
    pub fn query(&self, promql: &str) -> Result<Vec<(serde_json::Value, f64)>, String> {
        let data = self.api(&format!("query?query={}", url_encode(promql)))?;
        if data["resultType"] != "vector" {
            return Err(format!("{promql}: not a vector: {data}"));
        }
        let rows = data["result"].as_array().cloned().unwrap_or_default();
        rows.into_iter()
            .map(|r| {
                let v = r["value"][1].as_str().and_then(|s| s.parse::<f64>().ok());
                v.map(|v| (r["metric"].clone(), v)).ok_or_else(|| format!("{promql}: a sample without a value: {r}"))
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn configs_and_queries_are_written_as_prometheus_reads_them() {
        let jobs = [Job { name: "serve".into(), target: "127.0.0.1:9464".parse().expect("addr") }];
        let c = config(&jobs, Duration::from_secs(1));
        assert!(c.starts_with("global:\n  scrape_interval: 1000ms\n  scrape_timeout: 1000ms\n"), "{c}");
        assert!(
            c.contains("  - job_name: \"serve\"\n") && c.contains("      - targets: [\"127.0.0.1:9464\"]\n"),
            "{c}"
        );
        assert_eq!(url_encode("up{job=\"a b\"}"), "up%7Bjob%3D%22a%20b%22%7D");
    }
}
