//! The services' `--metrics` endpoints against the real Prometheus server (Debian's
//! `prometheus` package, installed by `tests/setup/debian-packages.sh`).
//!
//! Six `dynav` processes, as a user starts them: `dynav serve` with a policy made by `dynav
//! policy init`, `dynav sim` flying two agents on it, `dynav record` recording the bus, `dynav
//! bridge` (no autopilot: in failsafe), and a tiny training run (`dynav train learner` and one
//! `dynav train worker`), each with `--metrics 127.0.0.1:<free port>`. A Prometheus server, with a generated config scraping
//! the three every second and its storage in a temporary directory, must see every target up
//! and, through its HTTP query API, each service's own metrics moving: the policy's requests and
//! inference latency, the simulator's env steps, the recorder's messages, every Zenoh session
//! open. Every query of the Grafana dashboard (`dashboards/grafana/dynav.json`) must be valid
//! PromQL to that server, and every metric it names must be one that a running service exposes.
//! Then SIGINT stops each service, which must exit 0, and everything is killed at the end
//! (also when the test fails).
//!
//! Without a Prometheus binary the test fails and says how to install it.

use dynav_tests::prometheus::{self, http_get, Daemon, Job, Prometheus};
use std::net::SocketAddr;
use std::process::Command;
use std::time::{Duration, Instant};

const DYNAV: &str = env!("CARGO_BIN_EXE_dynav");

fn free_addr() -> SocketAddr {
    SocketAddr::from(([127, 0, 0, 1], dynav_proto::bus::free_loopback_port().expect("a free port")))
}

/// Polls `check` every 250 ms until it returns `Ok`, for at most `limit`; panics with the last
/// error and `context()` otherwise.
fn wait_for<T>(
    what: &str,
    limit: Duration,
    mut check: impl FnMut() -> Result<T, String>,
    context: impl Fn() -> String,
) -> T {
    let t0 = Instant::now();
    loop {
        match check() {
            Ok(v) => return v,
            Err(e) if t0.elapsed() > limit => panic!("{what}: not within {limit:?}: {e}\n{}", context()),
            Err(_) => std::thread::sleep(Duration::from_millis(250)),
        }
    }
}

#[test]
fn prometheus_scrapes_every_service_and_the_dashboard_queries_them() {
    let t_start = Instant::now();
    // Fails here, with the instruction, where Prometheus is not installed.
    prometheus::binary();
    let dir = dynav_tests::TempDir::new("dynav-metrics-prometheus");
    let model = dir.path().join("pilot.onnx");
    let init = Command::new(DYNAV)
        .args(["policy", "init", "--preset", "tiny", "--seed", "7", "--name", "pilot", "-o"])
        .arg(&model)
        .output()
        .expect("run dynav policy init");
    assert!(init.status.success(), "dynav policy init: {}", String::from_utf8_lossy(&init.stderr));

    let bus = format!("tcp/127.0.0.1:{}", dynav_proto::bus::free_loopback_port().expect("port"));
    let (serve_addr, sim_addr, record_addr) = (free_addr(), free_addr(), free_addr());
    let metrics = |a: SocketAddr| a.to_string();
    let mut serve = Daemon::start(
        "serve",
        Command::new(DYNAV)
            .args(["serve", "--name", "pilot", "--listen", &bus, "--metrics", &metrics(serve_addr), "--model"])
            .arg(&model)
            .env("RUST_LOG", "info"),
        dir.path(),
    );
    let healthy = |name: &str, addr: SocketAddr| match http_get(addr, "/healthz") {
        Ok((200, body)) if body == "ok\n" => Ok(()),
        Ok((status, body)) => Err(format!("{name} /healthz: {status} {body:?}")),
        Err(e) => Err(format!("{name} /healthz: {e}")),
    };
    // Health = the model is loaded: then the sim can fly on it.
    wait_for("dynav serve healthy", Duration::from_secs(60), || healthy("serve", serve_addr), || serve.log());
    let mut sim = Daemon::start(
        "sim",
        Command::new(DYNAV)
            .args(["sim", "--agents", "2", "--rate", "1", "--policy", "pilot", "--connect", &bus])
            .args(["--metrics", &metrics(sim_addr)])
            .env("RUST_LOG", "warn"),
        dir.path(),
    );
    let mut record = Daemon::start(
        "record",
        Command::new(DYNAV)
            .args(["record", "--keys", "dynav/agent/**", "--connect", &bus, "--metrics", &metrics(record_addr)])
            .arg("--out")
            .arg(dir.path().join("session.mcap"))
            .env("RUST_LOG", "warn"),
        dir.path(),
    );
    // A tiny training run on its own bus (the learner serves its policy to its worker).
    let train_cfg = dir.path().join("train.toml");
    std::fs::write(
        &train_cfg,
        "[run]\nname = \"metrics\"\ntotal_env_steps = 100000000\npolicy = \"trained\"\n[net]\npreset = \"tiny\"\n\
         [ppo]\nbuffer = 256\nminibatch = 128\nepochs = 1\ntime_horizon = 16\n[eval]\nevery_updates = 0\n",
    )
    .expect("write the training config");
    let train_bus = format!("tcp/127.0.0.1:{}", dynav_proto::bus::free_loopback_port().expect("port"));
    let (learner_addr, worker_addr, bridge_addr) = (free_addr(), free_addr(), free_addr());
    let mut learner = Daemon::start(
        "learner",
        Command::new(DYNAV)
            .args(["train", "learner", "--quiet", "--config"])
            .arg(&train_cfg)
            .arg("--run-dir")
            .arg(dir.path().join("run"))
            .args(["--listen", &train_bus, "--metrics", &metrics(learner_addr)])
            .env("RUST_LOG", "warn"),
        dir.path(),
    );
    let mut worker = Daemon::start(
        "worker",
        Command::new(DYNAV)
            .args(["train", "worker", "--name", "w0", "--policy", "trained", "--envs", "4", "--time-horizon", "16"])
            .args(["--connect", &train_bus, "--metrics", &metrics(worker_addr)])
            .env("RUST_LOG", "warn"),
        dir.path(),
    );
    // A bridge with no autopilot behind it, on free UDP ports.
    let bridge_cfg = dir.path().join("bridge.toml");
    let udp = || dynav_proto::bus::free_loopback_port().expect("port");
    std::fs::write(
        &bridge_cfg,
        format!("agent_id = 7\n[mavlink]\nlisten = \"127.0.0.1:{}\"\npeer = \"127.0.0.1:{}\"\n", udp(), udp()),
    )
    .expect("write the bridge config");
    let mut bridge = Daemon::start(
        "bridge",
        Command::new(DYNAV)
            .args(["bridge", "--connect", &bus, "--metrics", &metrics(bridge_addr), "--config"])
            .arg(&bridge_cfg)
            .env("RUST_LOG", "warn"),
        dir.path(),
    );
    wait_for("dynav sim healthy", Duration::from_secs(60), || healthy("sim", sim_addr), || sim.log());
    wait_for("dynav record healthy", Duration::from_secs(60), || healthy("record", record_addr), || record.log());

    wait_for(
        "dynav train learner healthy",
        Duration::from_secs(60),
        || healthy("learner", learner_addr),
        || learner.log(),
    );
    wait_for("dynav train worker healthy", Duration::from_secs(60), || healthy("worker", worker_addr), || worker.log());
    // The bridge's health is "not in failsafe": without an autopilot it answers 503, with why.
    wait_for(
        "dynav bridge /healthz answering",
        Duration::from_secs(60),
        || match http_get(bridge_addr, "/healthz") {
            Ok((503, reason)) if !reason.trim().is_empty() => Ok(()),
            Ok((status, body)) => Err(format!("bridge /healthz: {status} {body:?}")),
            Err(e) => Err(format!("bridge /healthz: {e}")),
        },
        || bridge.log(),
    );

    let jobs = [
        Job { name: "serve".into(), target: serve_addr },
        Job { name: "sim".into(), target: sim_addr },
        Job { name: "record".into(), target: record_addr },
        Job { name: "learner".into(), target: learner_addr },
        Job { name: "worker".into(), target: worker_addr },
        Job { name: "bridge".into(), target: bridge_addr },
    ];
    let prom = Prometheus::start(&jobs, Duration::from_secs(1), dir.path());
    let logs = || {
        format!(
            "--- prometheus ---\n{}\n--- serve ---\n{}\n--- sim ---\n{}\n--- record ---\n{}\n--- learner ---\n{}\n\
             --- worker ---\n{}\n--- bridge ---\n{}",
            prom.log(),
            serve.log(),
            sim.log(),
            record.log(),
            learner.log(),
            worker.log(),
            bridge.log()
        )
    };
    let t_prom = Instant::now();

    // Every target up, as Prometheus's own `up` says (with the targets' scrape errors if not).
    wait_for(
        "up == 1 for every service",
        Duration::from_secs(60),
        || {
            let up = prom.query("up")?;
            let mut jobs_up: Vec<String> = up
                .iter()
                .filter(|(_, v)| *v == 1.0)
                .filter_map(|(m, _)| m["job"].as_str().map(str::to_string))
                .collect();
            jobs_up.sort();
            if jobs_up == ["bridge", "learner", "record", "serve", "sim", "worker"] {
                Ok(())
            } else {
                let targets = prom.api("targets").unwrap_or_default();
                Err(format!("up: {up:?}; targets: {targets}"))
            }
        },
        logs,
    );

    // Each service's own metrics, as Prometheus stored them.
    let positive = |promql: &'static str, jobs: &'static [&'static str]| {
        let prom = &prom;
        move || -> Result<(), String> {
            let rows = prom.query(promql)?;
            for job in jobs {
                let v = rows.iter().find(|(m, _)| m["job"] == *job).map(|(_, v)| *v);
                match v {
                    Some(v) if v > 0.0 => {}
                    other => return Err(format!("{promql} of job {job}: {other:?} (all: {rows:?})")),
                }
            }
            Ok(())
        }
    };
    let limit = Duration::from_secs(60);
    wait_for("policy requests", limit, positive("dynav_policy_requests_total{policy=\"pilot\"}", &["serve"]), logs);
    wait_for(
        "policy inference latency",
        limit,
        positive("dynav_policy_inference_seconds_count{policy=\"pilot\"}", &["serve"]),
        logs,
    );
    wait_for("policy version", limit, positive("dynav_policy_version{policy=\"pilot\"}", &["serve"]), logs);
    wait_for("sim env steps", limit, positive("dynav_sim_env_steps_total", &["sim"]), logs);
    wait_for("sim agents", limit, positive("dynav_sim_agents", &["sim"]), logs);
    wait_for("recorder messages", limit, positive("dynav_recorder_messages_written_total", &["record"]), logs);
    wait_for("recorder bytes", limit, positive("dynav_recorder_written_bytes_total", &["record"]), logs);
    wait_for("zenoh sessions open", limit, positive("dynav_zenoh_session_open", &["serve", "sim", "record"]), logs);
    // A rate over Prometheus's own samples: the simulator steps 2 agents at 20 Hz of real time at
    // most (40 env steps/s; fewer on a loaded machine, where it falls behind).
    let steps_per_s = wait_for(
        "a rate of env steps",
        limit,
        || {
            let rows = prom.query("rate(dynav_sim_env_steps_total[5s])")?;
            rows.first().map(|(_, v)| *v).filter(|v| *v > 0.0).ok_or_else(|| format!("rate: {rows:?}"))
        },
        logs,
    );
    assert!(steps_per_s <= 60.0, "2 agents at 20 Hz real time are 40 env steps/s, not {steps_per_s}");
    // The latency histogram as a Grafana panel would read it (once two scrapes of it are in the
    // window): a finite p99 below the top bucket.
    let p99 = wait_for(
        "p99 of the inference latency",
        limit,
        || {
            let q = "histogram_quantile(0.99, sum by (le) (rate(dynav_policy_inference_seconds_bucket[10s])))";
            let rows = prom.query(q)?;
            match rows.as_slice() {
                [(_, v)] if v.is_finite() && *v > 0.0 => Ok(*v),
                _ => Err(format!("{q}: {rows:?}")),
            }
        },
        logs,
    );
    assert!(p99 < 3.3, "p99 inference {p99} s: beyond the histogram's buckets");
    wait_for("learner updates", limit, positive("dynav_learner_updates_total", &["learner"]), logs);
    wait_for("worker chunks", limit, positive("dynav_worker_chunks_total", &["worker"]), logs);
    wait_for(
        "zenoh sessions open",
        limit,
        positive("dynav_zenoh_session_open", &["serve", "sim", "record", "learner", "worker", "bridge"]),
        logs,
    );

    // The Grafana dashboard: every query is PromQL this server accepts, and every metric it
    // names is exposed by a running service (Prometheus has a series of that name).
    let dashboard = dynav_tests::workspace_root().join("dashboards/grafana/dynav.json");
    let text = std::fs::read_to_string(&dashboard).expect("read the dashboard");
    let json: serde_json::Value = serde_json::from_str(&text).expect("the dashboard is JSON");
    let mut exprs = Vec::new();
    for panel in json["panels"].as_array().expect("panels") {
        for t in panel["targets"].as_array().map(Vec::as_slice).unwrap_or_default() {
            exprs.push(t["expr"].as_str().expect("a target's expr").to_string());
        }
    }
    assert!(exprs.len() >= 20, "the dashboard has {} queries", exprs.len());
    let mut names = std::collections::BTreeSet::new();
    for e in &exprs {
        prom.query(e).unwrap_or_else(|err| panic!("the dashboard's query {e:?} is refused: {err}"));
        let mut rest = e.as_str();
        while let Some(i) = rest.find("dynav_") {
            let tail = &rest[i..];
            let end = tail.find(|c: char| !(c.is_ascii_alphanumeric() || c == '_')).unwrap_or(tail.len());
            names.insert(tail[..end].to_string());
            rest = &tail[end..];
        }
    }
    for name in &names {
        wait_for(
            &format!("a series of {name}, which the dashboard reads"),
            limit,
            || {
                let rows = prom.query(&format!("count({{__name__=\"{name}\"}})"))?;
                if rows.first().is_some_and(|(_, v)| *v > 0.0) {
                    Ok(())
                } else {
                    Err(format!("no series of {name}"))
                }
            },
            logs,
        );
    }
    let prom_s = t_prom.elapsed().as_secs_f64();

    // SIGINT: each service stops cleanly (its metrics endpoint with it).
    for (name, d, addr) in [
        ("sim", &mut sim, sim_addr),
        ("record", &mut record, record_addr),
        ("bridge", &mut bridge, bridge_addr),
        ("worker", &mut worker, worker_addr),
        ("learner", &mut learner, learner_addr),
        ("serve", &mut serve, serve_addr),
    ] {
        let status = d.stop("INT", Duration::from_secs(30)).unwrap_or_else(|| panic!("{name} did not stop in 30 s"));
        assert!(status.success(), "{name} exited with {status}:\n{}", d.log());
        assert!(http_get(addr, "/healthz").is_err(), "{name}'s endpoint still answers after it exited");
    }
    eprintln!(
        "metrics_prometheus: Prometheus saw every target and metric ({} dashboard queries, {} metrics) {prom_s:.1} s \
         after it started; {:.1} s in all; {steps_per_s:.1} env steps/s; p99 inference {:.2} ms",
        exprs.len(),
        names.len(),
        t_start.elapsed().as_secs_f64(),
        p99 * 1e3
    );
}
