//! `dynav-bridge` as systemd runs it: it starts with a config, reports that it runs, and a
//! SIGTERM (systemd's stop signal) ends it cleanly with status 0 and its summary line. The same
//! for `dynav-router`, which routes between two clients before it is stopped.

use std::io::{BufRead, BufReader, Read};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// A temporary directory removed on drop (also when the test fails).
struct TempDir(PathBuf);

impl TempDir {
    fn new(tag: &str) -> Self {
        let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos());
        let p = std::env::temp_dir().join(format!("{tag}-{}-{nanos}", std::process::id()));
        std::fs::create_dir_all(&p).expect("create temp dir");
        Self(p)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// The embedded default bridge config with its MAVLink link moved to free loopback UDP ports:
/// its own `listen`, and `peer` (a socket of the test's, standing in for the autopilot).
fn bridge_toml(peer: u16) -> String {
    let listen = dynav_proto::bus::free_loopback_udp_port().expect("free udp port");
    let text = dynav_bridge::config::DEFAULT_TOML
        .replace("listen = \"127.0.0.1:14540\"", &format!("listen = \"127.0.0.1:{listen}\""))
        .replace("peer = \"127.0.0.1:14580\"", &format!("peer = \"127.0.0.1:{peer}\""));
    assert!(text.contains(&format!(":{listen}\"")) && text.contains(&format!(":{peer}\"")), "ports not set: {text}");
    text
}

#[test]
fn dynav_bridge_stops_cleanly_on_sigterm() {
    let tmp = TempDir::new("dynav-bridge-sigterm");
    let config = tmp.0.join("bridge.toml");
    // The autopilot's end of the link: it takes the setpoints (and answers nothing).
    let autopilot = std::net::UdpSocket::bind("127.0.0.1:0").expect("bind the autopilot's socket");
    let peer = autopilot.local_addr().expect("local addr").port();
    std::fs::write(&config, bridge_toml(peer)).expect("write bridge.toml");
    let zenoh_port = dynav_proto::bus::free_loopback_port().expect("free tcp port");
    let mut child = Command::new(env!("CARGO_BIN_EXE_dynav-bridge"))
        .arg("--config")
        .arg(&config)
        .args(["--goal", "8,0", "--listen", &format!("tcp/127.0.0.1:{zenoh_port}")])
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start dynav-bridge");
    // Read both pipes while it runs (a child blocked on a full pipe would never exit); stderr
    // line by line, to see when the bridge is up.
    let mut out_pipe = child.stdout.take().expect("stdout");
    let stdout = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = out_pipe.read_to_string(&mut s);
        s
    });
    let err_pipe = child.stderr.take().expect("stderr");
    let (running_tx, running_rx) = mpsc::channel::<()>();
    let stderr = std::thread::spawn(move || {
        let mut all = String::new();
        for line in BufReader::new(err_pipe).lines() {
            let Ok(line) = line else { break };
            if line.contains("bridge running") {
                let _ = running_tx.send(());
            }
            all.push_str(&line);
            all.push('\n');
        }
        all
    });
    let kill_and_report = |child: &mut std::process::Child, why: &str| -> ! {
        let _ = child.kill();
        let _ = child.wait();
        panic!("{why}");
    };
    // The bridge waits up to 3 s for the (absent) policy's info before it runs.
    if running_rx.recv_timeout(Duration::from_secs(30)).is_err() {
        kill_and_report(&mut child, "dynav-bridge did not report running within 30 s");
    }
    std::thread::sleep(Duration::from_millis(500));
    if child.try_wait().expect("try_wait").is_some() {
        let status = child.wait().expect("wait");
        panic!("dynav-bridge ended before the signal: {status}\n{}", stderr.join().expect("stderr reader"));
    }
    let ok = Command::new("kill").args(["-TERM", &child.id().to_string()]).status().expect("kill").success();
    assert!(ok, "kill -TERM");
    let deadline = Instant::now() + Duration::from_secs(5);
    while child.try_wait().expect("try_wait").is_none() {
        if Instant::now() > deadline {
            kill_and_report(&mut child, "dynav-bridge did not exit within 5 s of SIGTERM");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let status = child.wait().expect("wait");
    let (stdout, stderr) = (stdout.join().expect("stdout reader"), stderr.join().expect("stderr reader"));
    assert_eq!(status.code(), Some(0), "{stderr}\n{stdout}");
    let summary =
        stdout.lines().find(|l| l.starts_with("setpoints ")).unwrap_or_else(|| panic!("no summary: {stdout}"));
    for part in ["policy answers", "failsafe engagements", "scans"] {
        assert!(summary.contains(part), "{summary}");
    }
    // With no policy and no odometry it still streamed (safe) setpoints to its peer.
    assert!(!summary.starts_with("setpoints 0,"), "{summary}");
    autopilot.set_nonblocking(true).expect("nonblocking");
    assert!(autopilot.recv(&mut [0u8; 512]).is_ok(), "no setpoint reached the peer");
}

#[test]
fn dynav_router_routes_and_stops_cleanly_on_sigterm() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let port = dynav_proto::bus::free_loopback_port().expect("free tcp port");
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut child = Command::new(env!("CARGO_BIN_EXE_dynav-router"))
        .arg("--config")
        .arg(root.join("deploy/zenoh/router.json5"))
        .args(["--listen", &endpoint])
        .env("RUST_LOG", "info")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start dynav-router");
    let err_pipe = child.stderr.take().expect("stderr");
    let (up_tx, up_rx) = mpsc::channel::<()>();
    let stderr = std::thread::spawn(move || {
        let mut all = String::new();
        for line in BufReader::new(err_pipe).lines() {
            let Ok(line) = line else { break };
            if line.contains("dynav router listening on") {
                let _ = up_tx.send(());
            }
            all.push_str(&line);
            all.push('\n');
        }
        all
    });
    if up_rx.recv_timeout(Duration::from_secs(30)).is_err() {
        let _ = child.kill();
        let _ = child.wait();
        panic!("dynav-router did not report listening within 30 s:\n{}", stderr.join().expect("stderr reader"));
    }
    // Two clients of the router: what one puts, the other receives.
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().expect("runtime");
    let routed = rt.block_on(async {
        let client = || {
            let mut c = zenoh::Config::default();
            for (k, v) in [
                ("mode", "\"client\"".to_string()),
                ("connect/endpoints", format!("[{endpoint:?}]")),
                ("scouting/multicast/enabled", "false".into()),
            ] {
                c.insert_json5(k, &v).expect("config");
            }
            zenoh::open(c)
        };
        let (a, b) = (client().await.expect("client a"), client().await.expect("client b"));
        let sub = b.declare_subscriber("dynav/test/routed").await.expect("subscriber");
        let deadline = Instant::now() + Duration::from_secs(10);
        let mut routed = false;
        while !routed && Instant::now() < deadline {
            a.put("dynav/test/routed", "through the router").await.expect("put");
            routed = tokio::time::timeout(Duration::from_millis(200), sub.recv_async()).await.is_ok();
        }
        let _ = (a.close().await, b.close().await);
        routed
    });
    let ok = Command::new("kill").args(["-TERM", &child.id().to_string()]).status().expect("kill").success();
    assert!(ok, "kill -TERM");
    let deadline = Instant::now() + Duration::from_secs(5);
    while child.try_wait().expect("try_wait").is_none() {
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!("dynav-router did not exit within 5 s of SIGTERM");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let status = child.wait().expect("wait");
    let log = stderr.join().expect("stderr reader");
    assert!(routed, "nothing went from one client to the other through the router:\n{log}");
    assert_eq!(status.code(), Some(0), "{log}");
    assert!(log.contains("dynav router stopped"), "{log}");
}
