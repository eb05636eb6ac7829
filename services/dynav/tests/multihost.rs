//! Distributed training across hosts, made of network namespaces: a router host, a learner host
//! and two rollout-worker hosts, each joined to the router's by its own veth pair with a tbf rate
//! limit on both ends (50 Mbit/s), every link TLS with mutual authentication and the router
//! enforcing `deploy/zenoh/acl.toml` (`dynav router` with `deploy/zenoh/router-tls.json5`, its
//! certificate naming the router's addresses). A short PPO run (16 updates of 512 steps) goes
//! through; after two updates one worker's link is cut (its veth down for 12 s, longer than
//! Zenoh's 10 s lease, then up again). Training must go on meanwhile with the other worker, the
//! learner must finish its budget with every update and one new policy version per update, the
//! cut worker must have felt the cut (its act queries retried) and both must have sent chunks.
//! Then the trained model is served by `dynav serve` on the learner's host, and a drone host
//! (a fourth namespace) flies two episodes of scenario 1 with `dynav sitl`: virtual drone and
//! bridge on the drone host, every policy query through the router over TLS as the simulator
//! `sim-0` of the ACL. The drone host's only link is to the test's own (root) namespace, where
//! the user-space impairment proxy (`dynav_tests::netem`: 15 ms delay, 10 ms jitter, 2 % of
//! chunks retransmitted after 200 ms) forwards it to the router over a second veth pair: the
//! Wi-Fi hop (`tc netem` does not exist on this kernel). The flight must complete with its
//! episodes and the bridge's counts.
//!
//! Needs root (`ip netns`, `ip link`, `tc`); without it the test says so and passes. Each
//! namespace is deleted at the end, also when the test fails.

use dynav_tests::pki::TestCa;
use dynav_tests::prometheus::Daemon;
use serde_json::Value;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

const DYNAV: &str = env!("CARGO_BIN_EXE_dynav");

const CONFIG: &str = r#"
[run]
name = "multihost"
seed = 5
total_env_steps = 8192
[net]
preset = "tiny"
[ppo]
buffer = 512
minibatch = 128
epochs = 1
time_horizon = 16
[eval]
every_updates = 0
[checkpoint]
every_updates = 4
"#;

fn ip(args: &[&str]) -> Result<(), String> {
    let out = Command::new("ip").args(args).output().map_err(|e| format!("ip: {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!("ip {}: {}", args.join(" "), String::from_utf8_lossy(&out.stderr).trim()))
    }
}

fn run(ns: &str, args: &[&str]) {
    let out = Command::new("ip").args(["netns", "exec", ns]).args(args).output().expect("ip netns exec");
    assert!(out.status.success(), "in {ns}: {}: {}", args.join(" "), String::from_utf8_lossy(&out.stderr));
}

/// A network namespace, deleted on drop (with the veth ends inside it).
struct Netns(String);

impl Netns {
    fn new(name: String) -> Result<Self, String> {
        ip(&["netns", "add", &name])?;
        let ns = Self(name);
        run(&ns.0, &["ip", "link", "set", "lo", "up"]);
        Ok(ns)
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        let _ = ip(&["netns", "del", &self.0]);
    }
}

/// Joins `host` to `router` by a veth pair `router_end`/`host_end` on 10.213.`net`.0/24 (the
/// router .1, the host .2), each end limited to 50 Mbit/s by a tbf qdisc.
fn link(router: &Netns, host: &Netns, router_end: &str, host_end: &str, net: u8) {
    ip(&["link", "add", router_end, "netns", &router.0, "type", "veth", "peer", "name", host_end, "netns", &host.0])
        .expect("veth pair");
    for (ns, dev, addr) in
        [(&router.0, router_end, format!("10.213.{net}.1/24")), (&host.0, host_end, format!("10.213.{net}.2/24"))]
    {
        run(ns, &["ip", "addr", "add", &addr, "dev", dev]);
        run(ns, &["ip", "link", "set", dev, "up"]);
        run(
            ns,
            &["tc", "qdisc", "add", "dev", dev, "root", "tbf", "rate", "50mbit", "burst", "256kb", "latency", "100ms"],
        );
    }
}

/// Joins `host` to the test's own (root) namespace by a veth pair `root_end`/`host_end` on
/// `net`.0/24 (the root .1, the host .2), each end limited like [`link`]'s. The pair goes when
/// `host` is deleted. The root namespace is shared with whatever else runs on the machine, so
/// `net` must be this test run's own.
fn link_root(host: &Netns, root_end: &str, host_end: &str, net: &str) {
    ip(&["link", "add", root_end, "type", "veth", "peer", "name", host_end, "netns", &host.0]).expect("veth pair");
    let tbf = ["root", "tbf", "rate", "50mbit", "burst", "256kb", "latency", "100ms"];
    let root = format!("{net}.1/24");
    ip(&["addr", "add", &root, "dev", root_end]).expect("root address");
    ip(&["link", "set", root_end, "up"]).expect("root end up");
    let out = Command::new("tc").args(["qdisc", "add", "dev", root_end]).args(tbf).output().expect("tc");
    assert!(out.status.success(), "tc on {root_end}: {}", String::from_utf8_lossy(&out.stderr));
    let host_addr = format!("{net}.2/24");
    run(&host.0, &["ip", "addr", "add", &host_addr, "dev", host_end]);
    run(&host.0, &["ip", "link", "set", host_end, "up"]);
    let mut tc = vec!["tc", "qdisc", "add", "dev", host_end];
    tc.extend(tbf);
    run(&host.0, &tc);
}

fn updates(log: &Path) -> Vec<Value> {
    std::fs::read_to_string(log)
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str::<Value>(l).ok())
        .filter(|v| v["kind"] == "update")
        .collect()
}

#[test]
fn training_across_namespaces_over_tls_survives_a_cut_worker_link() {
    let tag = format!("dnv{}", std::process::id() % 100_000);
    let Ok(router) = Netns::new(format!("{tag}-r")) else {
        eprintln!("skipped: creating a network namespace needs root (ip netns add), which this machine does not give");
        return;
    };
    let learner_ns = Netns::new(format!("{tag}-l")).expect("netns");
    let workers_ns = [Netns::new(format!("{tag}-w0")).expect("netns"), Netns::new(format!("{tag}-w1")).expect("netns")];
    let drone_ns = Netns::new(format!("{tag}-d")).expect("netns");
    let cut = format!("{tag}r2");
    link(&router, &learner_ns, &format!("{tag}r1"), &format!("{tag}l1"), 1);
    link(&router, &workers_ns[0], &cut, &format!("{tag}w2"), 2);
    link(&router, &workers_ns[1], &format!("{tag}r3"), &format!("{tag}w3"), 3);
    // The Wi-Fi hop: drone host -> (veth) -> the proxy in this namespace -> (veth) -> router, on
    // subnets of this run's own (the root namespace is shared with concurrent runs) and a free port.
    let run_net = std::process::id() % 250;
    let (wifi_net, uplink_net) = (format!("10.214.{run_net}"), format!("10.215.{run_net}"));
    link_root(&drone_ns, &format!("{tag}x5"), &format!("{tag}d5"), &wifi_net);
    link_root(&router, &format!("{tag}x6"), &format!("{tag}r6"), &uplink_net);
    let rt = tokio::runtime::Runtime::new().expect("runtime");
    let wifi = dynav_tests::netem::Impairment {
        delay: Duration::from_millis(15),
        jitter: Duration::from_millis(10),
        loss: 0.02,
        rto: Duration::from_millis(200),
        cut_until: None,
    };
    let wifi_link = rt.block_on(dynav_tests::netem::ImpairedLink::start_on(
        format!("{wifi_net}.1:0").parse().expect("address"),
        format!("{uplink_net}.2:7447").parse().expect("address"),
        wifi,
    ));
    let proxy = format!("{wifi_net}.1");

    let ca = TestCa::new("multihost");
    let dir = ca.dir();
    // Every address a client dials: the drone dials the proxy, whose bytes are the router's.
    let proxy_name = format!("IP:{proxy}");
    let router_tls =
        ca.leaf_with_names("router", &["IP:10.213.1.1", "IP:10.213.2.1", "IP:10.213.3.1", proxy_name.as_str()]);
    let example = std::fs::read_to_string(dynav_tests::workspace_root().join("deploy/zenoh/router-tls.json5"))
        .expect("router-tls.json5");
    let config = example
        .replace("/etc/dynav/tls/ca.pem", &router_tls.ca.display().to_string())
        .replace("/etc/dynav/tls/router.pem", &router_tls.cert.display().to_string())
        .replace("/etc/dynav/tls/router.key", &router_tls.key.display().to_string());
    std::fs::write(dir.join("router.json5"), config).expect("router.json5");
    std::fs::write(dir.join("train.toml"), CONFIG).expect("train.toml");
    let in_ns = |ns: &Netns| {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &ns.0, DYNAV]).env("RUST_LOG", "warn");
        c
    };
    let tls = |cn: &str| {
        let t = ca.leaf(cn);
        vec![
            "--tls-ca".to_string(),
            t.ca.display().to_string(),
            "--tls-cert".into(),
            t.cert.display().to_string(),
            "--tls-key".into(),
            t.key.display().to_string(),
        ]
    };

    let mut procs = Vec::new();
    let mut cmd = in_ns(&router);
    cmd.args(["router", "--config"]).arg(dir.join("router.json5")).args(["--listen", "tls/0.0.0.0:7447"]);
    procs.push(Daemon::start("router", &mut cmd, dir));
    let run_dir = dir.join("run");
    let mut cmd = in_ns(&learner_ns);
    cmd.args(["train", "learner", "--quiet", "--config"])
        .arg(dir.join("train.toml"))
        .arg("--run-dir")
        .arg(&run_dir)
        .args(["--mode", "client", "--connect", "tls/10.213.1.1:7447"])
        .args(tls("learner"));
    procs.push(Daemon::start("learner", &mut cmd, dir));
    let log = run_dir.join("log.jsonl");
    let t0 = Instant::now();
    while !run_dir.join("policy.onnx").exists() {
        procs.iter_mut().for_each(Daemon::assert_running);
        assert!(t0.elapsed() < Duration::from_secs(60), "the learner wrote no first model");
        std::thread::sleep(Duration::from_millis(100));
    }
    for (i, ns) in workers_ns.iter().enumerate() {
        let name = format!("dynav-worker-{i}");
        let mut cmd = in_ns(ns);
        cmd.args(["train", "worker", "--name", &name, "--seed", &(i + 1).to_string()])
            .args(["--envs", "8", "--time-horizon", "16", "--chunks-per-version", "2"])
            .args(["--mode", "client", "--connect", &format!("tls/10.213.{}.1:7447", i + 2)])
            .args(tls(&name));
        procs.push(Daemon::start(&name, &mut cmd, dir));
    }
    let logs = |procs: &[Daemon]| procs.iter().map(|p| p.log()).collect::<Vec<_>>().join("\n----\n");

    // Two updates through the router, then worker 0's link goes down for 4 s.
    let t0 = Instant::now();
    while updates(&log).len() < 2 {
        assert!(t0.elapsed() < Duration::from_secs(180), "no two updates across the namespaces:\n{}", logs(&procs));
        std::thread::sleep(Duration::from_millis(100));
    }
    run(&router.0, &["ip", "link", "set", &cut, "down"]);
    let at_cut = updates(&log).len();
    std::thread::sleep(Duration::from_secs(12));
    let during_cut = updates(&log).len();
    run(&router.0, &["ip", "link", "set", &cut, "up"]);
    assert!(during_cut > at_cut, "no update while worker 0 was cut off ({at_cut} before, {during_cut} after 12 s)");

    // The learner finishes its budget (it exits 0 when it is spent).
    let t0 = Instant::now();
    while updates(&log).len() < 16 {
        assert!(
            t0.elapsed() < Duration::from_secs(240),
            "{} of 16 updates, {at_cut} at the cut:\n{}",
            updates(&log).len(),
            logs(&procs)
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let ups = updates(&log);
    let versions: Vec<u64> = ups.iter().filter_map(|u| u["policy_version"].as_u64()).collect();
    assert_eq!(versions, (2..=17).collect::<Vec<_>>(), "one new version per update, none lost");
    let steps: Vec<u64> = ups.iter().filter_map(|u| u["env_steps"].as_u64()).collect();
    assert_eq!(steps.last(), Some(&8192), "the whole budget: {steps:?}");
    assert!(ups.iter().all(|u| u["value_loss"].as_f64().is_some_and(f64::is_finite)));
    let learner_status = procs[1].stop("INT", Duration::from_secs(60));
    assert_eq!(learner_status.map(|s| s.code()), Some(Some(0)), "the learner:\n{}", procs[1].log());
    // Both workers took part, the cut one too: each says how many chunks it sent when stopped.
    for (i, p) in procs.iter_mut().skip(2).enumerate() {
        assert!(p.stop("TERM", Duration::from_secs(20)).is_some(), "a worker did not stop on SIGTERM:\n{}", p.log());
        let log = p.log();
        // "worker NAME: C chunks, S env steps, R act retries"
        let summary = log.lines().find(|l| l.starts_with("worker ")).unwrap_or_else(|| panic!("no summary:\n{log}"));
        let numbers: Vec<u64> = summary.split([' ', ',']).filter_map(|w| w.parse().ok()).collect();
        let [chunks, _steps, retries] = numbers[..] else { panic!("summary {summary:?}") };
        assert!(chunks >= 1, "{summary}");
        if i == 0 {
            assert!(retries >= 1, "the cut worker never retried an act query: {summary}");
        }
        eprintln!("{summary}");
    }

    // The trained model, served on the learner's host, flown from the drone's host.
    let mut cmd = in_ns(&learner_ns);
    cmd.args(["serve", "--name", "trained", "--no-watch", "--model"])
        .arg(run_dir.join("policy.onnx"))
        .args(["--mode", "client", "--connect", "tls/10.213.1.1:7447"])
        .args(tls("policy-server"));
    procs.push(Daemon::start("serve", &mut cmd, dir));
    let mut cmd = in_ns(&drone_ns);
    cmd.args(["sitl", "--scenario", "1", "--episodes", "2", "--drones", "1", "--seed", "1000"])
        .args(["--policy-endpoint", &format!("tls/{proxy}:{}", wifi_link.port), "--policy", "trained"])
        .args(tls("sim-0"));
    let mut sitl = Daemon::start("sitl", &mut cmd, dir);
    let t0 = Instant::now();
    let status = loop {
        if let Some(status) = sitl.exited() {
            break status;
        }
        assert!(t0.elapsed() < Duration::from_secs(180), "the flight did not end:\n{}\n{}", sitl.log(), logs(&procs));
        std::thread::sleep(Duration::from_millis(200));
    };
    let flight = sitl.log();
    assert!(status.success(), "dynav sitl across the router: {status}\n{flight}\n{}", logs(&procs));
    // The episode table: its header, then one line per episode, then the bridge's counts.
    let episodes = flight
        .lines()
        .skip_while(|l| !l.starts_with("agent  scenario"))
        .skip(1)
        .take_while(|l| !l.starts_with("bridge failsafe engagements"))
        .filter(|l| l.starts_with(|c: char| c.is_ascii_digit()))
        .count();
    assert_eq!(episodes, 2, "two episodes of scenario 1 flown:\n{flight}");
    assert!(flight.contains("bridge failsafe engagements") && flight.contains("policy replies missed"), "{flight}");
    eprintln!("{flight}");
    assert_eq!(procs[4].stop("INT", Duration::from_secs(20)).map(|s| s.code()), Some(Some(0)), "{}", procs[4].log());
    assert_eq!(procs[0].stop("TERM", Duration::from_secs(20)).map(|s| s.code()), Some(Some(0)), "{}", procs[0].log());
}
