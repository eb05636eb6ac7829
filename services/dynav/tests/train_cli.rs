//! `dynav train` as separate processes, with faults: a rollout worker killed (SIGKILL) mid-run
//! and another joining do not stop the learner; SIGINT checkpoints, and `--resume` goes on from
//! the checkpoint with the same counters.

use dynav_tests::prometheus::http_get;
use dynav_tests::TempDir;
use serde_json::Value;
use std::net::SocketAddr;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const DYNAV: &str = env!("CARGO_BIN_EXE_dynav");

/// A tiny run: 512-step buffers of 16-step chunks, no evaluation.
const CONFIG: &str = r#"
[run]
name = "test"
seed = 3
total_env_steps = 4096
[net]
preset = "tiny"
[ppo]
buffer = 512
minibatch = 128
epochs = 1
time_horizon = 16
[workers]
count = 1
envs = 8
[eval]
every_updates = 0
[checkpoint]
every_updates = 2
"#;

fn updates(log: &Path) -> Vec<Value> {
    std::fs::read_to_string(log)
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str::<Value>(l).ok())
        .filter(|v| v["kind"] == "update")
        .collect()
}

fn wait_for(what: &str, timeout: Duration, mut f: impl FnMut() -> bool) {
    let t = Instant::now();
    while !f() {
        assert!(t.elapsed() < timeout, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn worker(name: &str, endpoint: &str, seed: u64, metrics: Option<SocketAddr>) -> Child {
    Command::new(DYNAV)
        .args(["train", "worker", "--name", name, "--envs", "8", "--time-horizon", "16", "--connect", endpoint])
        .args(["--seed", &seed.to_string(), "--chunks-per-version", "4"])
        .args(metrics.map(|m| vec!["--metrics".to_string(), m.to_string()]).unwrap_or_default())
        .env("RUST_LOG", "warn")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start a worker")
}

struct Guard(Vec<Child>);

impl Drop for Guard {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

#[test]
fn a_worker_that_dies_or_joins_mid_run_does_not_stop_training() {
    let tmp = TempDir::new("dynav-train-workers");
    let cfg = tmp.path().join("train.toml");
    std::fs::write(&cfg, CONFIG).expect("config");
    let run = tmp.path().join("run");
    let port = dynav_proto::bus::free_loopback_port().expect("port");
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let free = || SocketAddr::from(([127, 0, 0, 1], dynav_proto::bus::free_loopback_port().expect("port")));
    let (learner_metrics, worker_metrics) = (free(), free());
    let learner = Command::new(DYNAV)
        .args(["train", "learner", "--quiet", "--config"])
        .arg(&cfg)
        .arg("--run-dir")
        .arg(&run)
        .args(["--listen", &endpoint, "--metrics", &learner_metrics.to_string()])
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("start the learner");
    let mut guard = Guard(vec![learner]);
    let log = run.join("log.jsonl");
    // The learner writes its first model before it serves it.
    wait_for("the learner's policy.onnx", Duration::from_secs(60), || run.join("policy.onnx").exists());
    guard.0.push(worker("doomed", &endpoint, 1, Some(worker_metrics)));
    wait_for("two updates from the first worker", Duration::from_secs(120), || updates(&log).len() >= 2);
    // Both expose their progress: the learner its updates and version, the worker its chunks.
    let metric = |addr: SocketAddr, name: &str| -> f64 {
        let (status, body) = http_get(addr, "/metrics").unwrap_or_else(|e| panic!("scrape {addr}: {e}"));
        assert_eq!(status, 200, "{body}");
        body.lines()
            .find(|l| l.split(' ').next() == Some(name))
            .and_then(|l| l.rsplit(' ').next()?.parse().ok())
            .unwrap_or_else(|| panic!("no {name} on {addr}:\n{body}"))
    };
    assert!(metric(learner_metrics, "dynav_learner_updates_total") >= 2.0);
    assert!(metric(learner_metrics, "dynav_learner_policy_version") >= 3.0);
    assert_eq!(metric(learner_metrics, "dynav_zenoh_session_open"), 1.0);
    assert!(metric(worker_metrics, "dynav_worker_chunks_total") >= 1.0);
    assert!(metric(worker_metrics, "dynav_worker_env_steps_total") >= 8.0 * 16.0);
    for addr in [learner_metrics, worker_metrics] {
        assert_eq!(http_get(addr, "/healthz").expect("healthz").0, 200, "{addr} is healthy while training");
    }
    // Kill it without warning, mid-chunk.
    let mut doomed = guard.0.remove(1);
    doomed.kill().expect("SIGKILL the worker");
    let _ = doomed.wait();
    let at_death = updates(&log).len();
    guard.0.push(worker("late", &endpoint, 2, None));
    let mut learner = guard.0.remove(0);
    let t = Instant::now();
    let status = loop {
        if let Some(s) = learner.try_wait().expect("wait") {
            break s;
        }
        assert!(t.elapsed() < Duration::from_secs(180), "the learner did not finish its budget after the worker swap");
        std::thread::sleep(Duration::from_millis(100));
    };
    let mut out = String::new();
    use std::io::Read;
    learner.stdout.take().expect("stdout").read_to_string(&mut out).expect("read");
    assert!(status.success(), "learner failed: {out}");
    assert!(out.contains("finished after 4096 env steps"), "{out}");
    let ups = updates(&log);
    assert_eq!(ups.len(), 8, "4096 / 512 updates");
    assert!(ups.len() > at_death, "updates went on after the first worker died");
    let versions: Vec<u64> = ups.iter().filter_map(|u| u["policy_version"].as_u64()).collect();
    assert_eq!(versions, (2..=9).collect::<Vec<_>>(), "one new version per update");
    assert!(ups.iter().all(|u| u["value_loss"].as_f64().is_some_and(f64::is_finite)));
    assert!(run.join("checkpoint.bin").exists() && run.join("curve.svg").exists());
}

#[test]
fn sigint_checkpoints_and_resume_goes_on_from_it() {
    let tmp = TempDir::new("dynav-train-resume");
    let cfg = tmp.path().join("train.toml");
    std::fs::write(&cfg, CONFIG.replace("total_env_steps = 4096", "total_env_steps = 1000000")).expect("config");
    let run = tmp.path().join("run");
    let train = |extra: &[&str]| {
        Command::new(DYNAV)
            .args(["train", "--quiet", "--config"])
            .arg(&cfg)
            .arg("--run-dir")
            .arg(&run)
            .args(extra)
            .env("RUST_LOG", "warn")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start dynav train")
    };
    let mut guard = Guard(vec![train(&[])]);
    let log = run.join("log.jsonl");
    wait_for("three updates", Duration::from_secs(120), || updates(&log).len() >= 3);
    let pid = guard.0[0].id().to_string();
    assert!(Command::new("kill").args(["-INT", &pid]).status().expect("kill").success());
    let first = guard.0.remove(0).wait_with_output().expect("wait");
    let out = String::from_utf8_lossy(&first.stdout);
    assert!(first.status.success(), "{out}\n{}", String::from_utf8_lossy(&first.stderr));
    assert!(out.contains("stopped after"), "{out}");
    let before = updates(&log);
    let last = before.last().expect("an update").clone();
    // Without --resume the run directory is refused rather than overwritten.
    let refused = train(&[]).wait_with_output().expect("wait");
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("--resume"));
    // Resume with a budget of two more updates.
    let steps = last["env_steps"].as_u64().expect("env_steps") + 1024;
    let resumed = train(&["--resume", "--steps", &steps.to_string()]).wait_with_output().expect("wait");
    let out = String::from_utf8_lossy(&resumed.stdout);
    assert!(resumed.status.success(), "{out}\n{}", String::from_utf8_lossy(&resumed.stderr));
    assert!(out.contains(&format!("finished after {steps} env steps")), "{out}");
    let after = updates(&log);
    assert_eq!(after.len(), before.len() + 2, "two more updates after the resume");
    let v0 = last["policy_version"].as_u64().expect("version");
    assert_eq!(after[before.len()]["policy_version"].as_u64(), Some(v0 + 1), "versions go on from the checkpoint");
    assert_eq!(after[before.len()]["updates"].as_u64(), Some(last["updates"].as_u64().expect("updates") + 1));
}

/// A run that adds a privileged critic to a plain checkpoint (`init_from`): the workers' chunks
/// carry the privileged observations, the learner computes the values itself, trains and exports
/// a model of the deployed contract.
#[test]
fn a_privileged_critic_fine_tunes_a_plain_checkpoint() {
    let tmp = TempDir::new("dynav-train-privileged");
    let cfg = tmp.path().join("plain.toml");
    std::fs::write(&cfg, CONFIG.replace("total_env_steps = 4096", "total_env_steps = 1024")).expect("config");
    let run = |cfg: &Path, dir: &str| {
        Command::new(DYNAV)
            .args(["train", "--quiet", "--config"])
            .arg(cfg)
            .arg("--run-dir")
            .arg(tmp.path().join(dir))
            .env("RUST_LOG", "warn")
            .output()
            .expect("run dynav train")
    };
    let out = run(&cfg, "plain");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let ckpt = tmp.path().join("plain").join("checkpoint.bin");
    let critic = tmp.path().join("critic.toml");
    let text = CONFIG
        .replace(
            "total_env_steps = 4096",
            &format!("total_env_steps = 1024\ninit_from = {:?}", ckpt.display().to_string()),
        )
        .replace("preset = \"tiny\"", "preset = \"tiny\"\nprivileged_critic = [32]");
    std::fs::write(&critic, text).expect("config");
    let out = run(&critic, "critic");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(!err.contains("dropping a chunk"), "every chunk is read: {err}");
    let ups = updates(&tmp.path().join("critic").join("log.jsonl"));
    assert_eq!(ups.len(), 2, "two 512-step updates");
    for u in &ups {
        let (ev, vl) = (u["explained_variance"].as_f64().expect("EV"), u["value_loss"].as_f64().expect("value loss"));
        assert!(ev.is_finite() && vl.is_finite() && vl > 0.0, "{u}");
        // Every part of the reward, as its mean per step (issue 10 item 2's diagnostics).
        let part = |name: &str| u[format!("reward_{name}")].as_f64().unwrap_or_else(|| panic!("reward_{name}: {u}"));
        for name in dynav_sim::reward::REWARD_PARTS {
            assert!(part(name).is_finite(), "{name}: {u}");
        }
        assert!((0.0..=0.05 + 1e-6).contains(&part("base")), "r_b = 0.05 on every step without a collision: {u}");
        assert!(part("goal_distance") < 0.0 && part("accel") <= 0.0 && part("obstacles") <= 0.0, "{u}");
    }
    let onnx = std::fs::metadata(tmp.path().join("critic").join("policy.onnx")).expect("the model is exported");
    let plain_onnx = std::fs::metadata(tmp.path().join("plain").join("policy.onnx")).expect("plain model");
    assert_eq!(onnx.len(), plain_onnx.len(), "the exported model has no privileged branch");

    // `dynav policy export` writes the run's own model from its checkpoint, or the same model
    // under another name and version.
    let export = |checkpoint: &Path, extra: &[&str], out: &Path| {
        Command::new(DYNAV)
            .args(["policy", "export", "--checkpoint"])
            .arg(checkpoint)
            .arg("-o")
            .arg(out)
            .args(extra)
            .env("RUST_LOG", "warn")
            .output()
            .expect("run dynav policy export")
    };
    let ckpt = tmp.path().join("critic").join("checkpoint.bin");
    let again = tmp.path().join("again.onnx");
    let out = export(&ckpt, &[], &again);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let written = std::fs::read(tmp.path().join("critic").join("policy.onnx")).expect("read");
    assert_eq!(std::fs::read(&again).expect("read"), written, "the checkpoint exports to the run's own file");
    let renamed = tmp.path().join("renamed.onnx");
    let out = export(&ckpt, &["--name", "promoted", "--version", "77"], &renamed);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success() && stdout.contains("policy \"promoted\" version 77"), "{stdout}");
    assert_ne!(std::fs::read(&renamed).expect("read"), written);
    let out = export(&ckpt, &["--name", "a/b"], &tmp.path().join("bad.onnx"));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("a/b"), "a name that is no key chunk is refused: {err}");
    assert!(!tmp.path().join("bad.onnx").exists(), "nothing is written");
    // Away from its run directory the simulator config must be given: the checkpoint holds
    // neither a_max nor the encoder.
    let alone = tmp.path().join("alone.bin");
    std::fs::copy(&ckpt, &alone).expect("copy");
    let out = export(&alone, &[], &renamed);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("--sim-config"), "{err}");
    let sim = tmp.path().join("critic").join("sim.toml");
    let out = export(&alone, &["--sim-config", sim.to_str().expect("utf-8 path")], &renamed);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(std::fs::read(&renamed).expect("read"), written);
    let out = export(
        &tmp.path().join("nowhere").join("checkpoint.bin"),
        &["--sim-config", sim.to_str().expect("utf-8")],
        &renamed,
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("nowhere"), "a missing checkpoint is named: {err}");
}

#[test]
fn a_curriculum_runs_on_the_mix_and_refuses_a_sim_config_with_nothing_to_ramp() {
    let tmp = TempDir::new("dynav-train-curriculum");
    let cfg = tmp.path().join("curriculum.toml");
    let text = CONFIG
        .replace("total_env_steps = 4096", "total_env_steps = 1024\nscenario = \"mix\"\ncurriculum_env_steps = 1024");
    std::fs::write(&cfg, text).expect("config");
    let run = |sim: &str, dir: &str| {
        let sim_path = tmp.path().join(format!("{dir}.sim.toml"));
        std::fs::write(&sim_path, sim).expect("sim config");
        Command::new(DYNAV)
            .args(["train", "--quiet", "--config"])
            .arg(&cfg)
            .arg("--sim-config")
            .arg(&sim_path)
            .arg("--run-dir")
            .arg(tmp.path().join(dir))
            .env("RUST_LOG", "warn")
            .output()
            .expect("run dynav train")
    };
    let out = run("[mix]\ncurriculum_dynamic_count = 2\ncurriculum_dynamic_speed = 0.5\n", "ramped");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(updates(&tmp.path().join("ramped").join("log.jsonl")).len(), 2, "two 512-step updates");
    let out = run("", "flat");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(err.contains("curriculum_env_steps") && err.contains("nothing would change"), "{err}");
}
