//! The policy server against third parties: models written by Python `onnx.helper` (the
//! paper-size IMPALA ResNet and a small one), queried by a Python `eclipse-zenoh` client whose
//! rosbags-serialised requests must come back with what Python `onnxruntime` computes on the same
//! files (within 1e-5); malformed requests get error replies that say what is wrong, and the
//! server keeps serving.

use dynav_policy::server::{self, ModelSource, ServerConfig};
use dynav_proto::bus::{free_loopback_port, BusConfig};
use dynav_proto::msg::dynav_msgs::ActReply;
use serde_json::{json, Value};
use std::process::Command;

#[test]
fn python_client_gets_onnxruntime_answers_and_clear_errors() {
    let dir = dynav_tests::TempDir::new("policy-python");
    let obs = dynav_tests::default_obs_spec();
    dynav_tests::make_policy_models(
        dir.path(),
        &json!([
            {"file": "paper.onnx", "preset": "paper", "name": "paper", "version": 3, "obs_spec": obs, "seed": 1},
            {"file": "small.onnx", "preset": "small", "name": "small", "version": 1, "obs_spec": obs, "seed": 2},
        ]),
    );
    let port = free_loopback_port().expect("port");
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut cfg = ServerConfig::new(vec![
        ModelSource { name: "paper".into(), path: dir.path().join("paper.onnx") },
        ModelSource { name: "small".into(), path: dir.path().join("small.onnx") },
    ]);
    cfg.bus = BusConfig::peer(vec![endpoint.clone()], vec![]);
    cfg.max_request_batch = 8;
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().expect("runtime");
    let stop = dynav_proto::stop::Stop::new();
    let srv = rt.spawn(server::run(cfg, stop.clone()));

    let cases = dir.path().join("cases.json");
    let models = json!({
        "paper": dir.path().join("paper.onnx"),
        "small": dir.path().join("small.onnx"),
    });
    std::fs::write(&cases, json!({"models": models, "a_max": 6.0, "limit": 8}).to_string()).expect("cases");
    let root = dynav_tests::workspace_root();
    let out = Command::new(dynav_tests::python())
        .arg(root.join("tests/python/policy_client.py"))
        .arg(&endpoint)
        .arg(root.join("proto/msg"))
        .arg(&cases)
        .output()
        .expect("run the python client");
    stop.stop();
    rt.block_on(srv).expect("join").expect("server ran and stopped cleanly");
    assert!(out.status.success(), "python client failed: {}", String::from_utf8_lossy(&out.stderr));
    let report: Value = serde_json::from_slice(&out.stdout).expect("report JSON");
    assert_eq!(report["errors"], json!([]), "{report}");

    let cases = report["cases"].as_array().expect("cases");
    assert_eq!(cases.len(), 6, "{report}");
    for c in cases {
        assert_eq!(c["status"], 0, "{c}");
        for k in ["accel_diff", "value_diff", "log_prob_diff"] {
            let d = c[k].as_f64().expect("diff");
            assert!(d <= 1e-5, "{k} = {d} in {c}");
        }
        let want_version = if c["policy"] == "paper" { 3 } else { 1 };
        assert_eq!(c["version"], want_version);
        if c["mode"] == 1 {
            assert_eq!(c["accel_in_range"], true);
        }
    }
    let status = &report["status"];
    let expect = |probe: &str, code: u8, needle: &str| {
        let s = &status[probe];
        assert_eq!(s[0], code, "{probe}: {s}");
        let msg = s[1].as_str().expect("message");
        assert!(msg.contains(needle), "{probe}: {msg:?} should mention {needle:?}");
    };
    expect("garbage", ActReply::STATUS_BAD_REQUEST, "malformed ActRequest");
    expect("truncated", ActReply::STATUS_BAD_REQUEST, "malformed ActRequest");
    expect("nan", ActReply::STATUS_BAD_REQUEST, "NaN");
    expect("oversized", ActReply::STATUS_BAD_REQUEST, "exceeds this server's limit of 8");
    expect("wrong_policy_field", ActReply::STATUS_BAD_REQUEST, "someone-else");
    expect("unknown_policy", ActReply::STATUS_UNKNOWN_POLICY, "ghost");
    assert_eq!(status["after"][0], 0, "the server keeps serving: {status}");
}
