//! `dynav policy init` writes a randomly initialised model that the policy server serves: the
//! same seed gives the same file, and the server's deterministic actions and values over Zenoh
//! are the learner's burn forward pass on the same observations.

use dynav_learner::{NetConfig, PolicyNet, Preset};
use dynav_policy::model::{ModelOptions, PolicyModel};
use dynav_policy::server::{self, ModelSource, ServerConfig};
use dynav_policy::PolicyClient;
use dynav_proto::bus::{free_loopback_port, BusConfig};
use dynav_proto::msg::dynav_msgs::ActRequest;
use dynav_proto::msg::std_msgs::Header;
use std::process::Command;
use std::time::Duration;

fn dynav() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_dynav"));
    c.env("RUST_LOG", "warn");
    c
}

fn init(args: &[&str]) -> std::process::Output {
    dynav().args(["policy", "init"]).args(args).output().expect("run dynav policy init")
}

#[test]
fn policy_init_writes_a_seeded_model_that_the_server_serves() {
    let dir = dynav_tests::TempDir::new("policy-init");
    let a = dir.path().join("a.onnx");
    let out = init(&[
        "--preset",
        "tiny",
        "--seed",
        "5",
        "-o",
        a.to_str().expect("path"),
        "--name",
        "initp",
        "--version",
        "2",
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("policy \"initp\" version 2, preset tiny"), "{stdout}");

    // Same seed, same bytes; another seed, another model; the name defaults to the file stem.
    let b = dir.path().join("b.onnx");
    assert!(init(&[
        "--preset",
        "tiny",
        "--seed",
        "5",
        "-o",
        b.to_str().expect("path"),
        "--name",
        "initp",
        "--version",
        "2"
    ])
    .status
    .success());
    assert_eq!(std::fs::read(&a).expect("a"), std::fs::read(&b).expect("b"));
    let c = dir.path().join("stem.onnx");
    let out = init(&["--preset", "tiny", "--seed", "6", "-o", c.to_str().expect("path")]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stdout).contains("policy \"stem\" version 1"));
    assert_ne!(std::fs::read(&a).expect("a"), std::fs::read(&c).expect("c"));

    // A network config file and a simulator config (its a_max and encoder go into the model).
    let net_toml = dir.path().join("net.toml");
    std::fs::write(&net_toml, "preset = \"tiny\"\nblocks = 0\nmlp = [32]\n").expect("net.toml");
    let sim_toml = dir.path().join("sim.toml");
    std::fs::write(&sim_toml, "[drone]\na_max = 4.0\n\n[encoder]\nd_max = 8.0\n").expect("sim.toml");
    let custom = dir.path().join("custom.onnx");
    let out = init(&[
        "--net-config",
        net_toml.to_str().expect("path"),
        "--config",
        sim_toml.to_str().expect("path"),
        "-o",
        custom.to_str().expect("path"),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let m = PolicyModel::from_file(&custom, &ModelOptions::default()).expect("the custom model meets the contract");
    assert_eq!((m.meta().preset.as_str(), m.meta().a_max, m.meta().name.as_str()), ("custom", 4.0, "custom"));
    let sim = dynav_sim::config::SimConfig::from_file(&sim_toml).expect("sim config");
    assert_eq!(m.meta().obs_spec_hash, dynav_proto::obs::obs_spec_hash(&sim.encoder, 1.0 / sim.timing.control_hz));
    assert_ne!(
        m.meta().obs_spec_hash,
        dynav_proto::obs::obs_spec_hash(&Default::default(), dynav_proto::obs::DEFAULT_COLUMN_S)
    );

    // Clear errors.
    let out = init(&["--preset", "huge", "-o", dir.path().join("x.onnx").to_str().expect("path")]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown network preset \"huge\""));
    let out = init(&["--net-config", "/nonexistent/net.toml", "-o", dir.path().join("y.onnx").to_str().expect("path")]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("reading /nonexistent/net.toml"));
    std::fs::write(&net_toml, "preset = \"tiny\"\nwidth = 3\n").expect("net.toml");
    let out = init(&[
        "--net-config",
        net_toml.to_str().expect("path"),
        "-o",
        dir.path().join("y.onnx").to_str().expect("path"),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("width"), "{}", String::from_utf8_lossy(&out.stderr));
    let out = init(&["--preset", "tiny", "-o", "/nonexistent/dir/m.onnx"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("cannot write /nonexistent/dir/m.onnx"));

    // The server serves it, and its answers are the burn network's.
    let mut req = ActRequest::new(Header::default(), "initp", ActRequest::MODE_DETERMINISTIC, 0);
    let map: Vec<f32> = (0..1296).map(|i| ((i * 37) % 100) as f32 / 100.0).collect();
    for k in 0..3u32 {
        req.push(k, &map, [1.5 * k as f32, -2.0, 3.0, -1.0], [8.0, -5.0 + 2.0 * k as f32]).expect("push");
    }
    let dev = dynav_learner::cpu_device();
    let net = PolicyNet::new(&NetConfig::preset(Preset::Tiny), 6.0, 5, &dev).expect("net");
    let want = net.forward_host(3, &req.obstacle_map, &req.state, &req.command, &dev).expect("forward");

    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().expect("runtime");
    rt.block_on(async {
        let ep = format!("tcp/127.0.0.1:{}", free_loopback_port().expect("port"));
        let srv_session = dynav_proto::bus::open(&BusConfig::peer(vec![ep.clone()], vec![])).await.expect("open");
        let cfg = ServerConfig::new(vec![ModelSource { name: "initp".into(), path: a.clone() }]);
        let srv = server::start(&srv_session, cfg).await.expect("the server accepts the file");
        let cli = dynav_proto::bus::open(&BusConfig::peer(vec![], vec![ep])).await.expect("open");
        let client = PolicyClient::new(&cli, "initp", Duration::from_secs(2)).expect("client");
        let mut rep = None;
        for _ in 0..100 {
            if let Ok(r) = client.act(&req).await {
                rep = Some(r);
                break;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        let rep = rep.expect("the server answers");
        assert_eq!((rep.status, rep.policy_version, rep.batch), (0, 2, 3), "{}", rep.error);
        for (got, w) in rep.accel.iter().zip(&want.accel_mean) {
            assert!((got - w * 6.0).abs() < 1e-4, "accel {got} vs burn {}", w * 6.0);
        }
        for (got, w) in rep.value.iter().zip(&want.value) {
            assert!((got - w).abs() < 1e-5, "value {got} vs burn {w}");
        }
        let info = client.info().await.expect("info");
        assert_eq!(info.preset, "tiny");
        srv.shutdown().await;
    });
}
