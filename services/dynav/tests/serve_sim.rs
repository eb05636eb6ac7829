//! `dynav serve` and `dynav sim --policy` as two processes, as a user runs them: the simulator's
//! agents fly on the served policy's actions over Zenoh, and Ctrl-C (SIGINT) stops the server
//! cleanly.

use std::io::Read;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

#[test]
fn sim_flies_on_a_served_policy_over_the_bus() {
    let dir = dynav_tests::TempDir::new("serve-sim");
    let obs = dynav_tests::default_obs_spec();
    dynav_tests::make_policy_models(
        dir.path(),
        &serde_json::json!([{"file": "small.onnx", "preset": "small", "name": "small", "version": 4, "obs_spec": obs, "seed": 3}]),
    );
    let port = dynav_proto::bus::free_loopback_port().expect("port");
    let ep = format!("tcp/127.0.0.1:{port}");
    let mut serve = Command::new(env!("CARGO_BIN_EXE_dynav"))
        .args(["serve", "--name", "small", "--listen", &ep, "--model"])
        .arg(dir.path().join("small.onnx"))
        .env("RUST_LOG", "info")
        .stderr(Stdio::piped())
        .spawn()
        .expect("start dynav serve");
    // Wait for "ready" on its log.
    let mut err = serve.stderr.take().expect("stderr");
    let mut log = String::new();
    let t0 = Instant::now();
    let mut buf = [0u8; 4096];
    while !log.contains("dynav serve ready") {
        assert!(t0.elapsed() < Duration::from_secs(30), "serve did not start: {log}");
        let n = err.read(&mut buf).expect("read log");
        assert!(n > 0, "serve exited: {log}");
        log.push_str(&String::from_utf8_lossy(&buf[..n]));
    }
    let sim = Command::new(env!("CARGO_BIN_EXE_dynav"))
        .args(["sim", "--agents", "3", "--episodes", "3", "--rate", "0", "--policy", "small", "--connect", &ep])
        .env("RUST_LOG", "warn")
        .output()
        .expect("run dynav sim");
    let stdout = String::from_utf8_lossy(&sim.stdout);
    // SIGINT, as Ctrl-C: the server finishes and exits 0.
    let ok = Command::new("kill").args(["-INT", &serve.id().to_string()]).status().expect("kill");
    assert!(ok.success());
    let status = serve.wait().expect("wait serve");
    assert!(sim.status.success(), "sim failed: {}\n{stdout}", String::from_utf8_lossy(&sim.stderr));
    assert!(stdout.contains("episodes 3 "), "{stdout}");
    assert!(stdout.contains(" 0 policy failures"), "every decision came from the policy: {stdout}");
    assert!(status.success(), "serve exit: {status:?}");
}
