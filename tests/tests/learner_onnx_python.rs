//! Models exported by dynav-learner against Python's own ONNX tooling: `onnx.checker`
//! (full_check, with shape inference) accepts every preset's file, its signature and metadata
//! are the contract's, and Python onnxruntime reproduces the learner's burn forward pass within
//! 1e-5 on random raw-SI inputs at batch 1 and 7.

use dynav_learner::{write_onnx, ExportMeta, NetConfig, PolicyNet, Preset};
use serde_json::{json, Value};
use std::process::Command;

/// A deterministic pseudo-random sequence in [lo, hi) (no RNG crate needed here).
fn values(n: usize, seed: u64, lo: f32, hi: f32) -> Vec<f32> {
    let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    (0..n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            lo + (hi - lo) * ((s >> 40) as f32 / (1u64 << 24) as f32)
        })
        .collect()
}

#[test]
fn onnx_checker_and_python_onnxruntime_accept_and_reproduce_the_export() {
    let dir = dynav_tests::TempDir::new("learner-onnx-python");
    let dev = dynav_learner::cpu_device();
    let a_max = 6.0;
    let mut models = Vec::new();
    for (k, preset) in Preset::ALL.into_iter().enumerate() {
        let mut cfg = NetConfig::preset(preset);
        cfg.actor_gain = 1.0;
        cfg.init_log_std = -0.4;
        let net = PolicyNet::new(&cfg, a_max, 21 + k as u64, &dev).expect("net");
        let file = dir.path().join(format!("{preset}.onnx"));
        let meta = ExportMeta::new(format!("py-{preset}"), 7 + k as u64);
        write_onnx(&net, &meta, &file).expect("export");
        let mut runs = Vec::new();
        for n in [1usize, 7] {
            let seed = 1000 * k as u64 + n as u64;
            let maps = values(n * 1296, seed, 0.0, 1.0);
            let states = values(n * 4, seed + 1, -8.0, 8.0);
            let cmds = values(n * 2, seed + 2, -20.0, 20.0);
            let out = net.forward_host(n, &maps, &states, &cmds, &dev).expect("forward");
            runs.push(json!({
                "n": n, "obstacle_map": maps, "state": states, "command": cmds,
                "accel_mean": out.accel_mean, "log_std": out.log_std, "value": out.value,
            }));
        }
        models.push(json!({
            "file": file, "preset": preset.name(), "name": meta.name, "version": meta.version,
            "a_max": a_max, "runs": runs,
        }));
    }
    let cases = dir.path().join("cases.json");
    std::fs::write(&cases, json!({ "models": models }).to_string()).expect("cases");
    let out = Command::new(dynav_tests::python())
        .arg(dynav_tests::workspace_root().join("tests/python/check_learner_onnx.py"))
        .arg(&cases)
        .output()
        .expect("run check_learner_onnx.py");
    assert!(out.status.success(), "python failed: {}", String::from_utf8_lossy(&out.stderr));
    let report: Value = serde_json::from_slice(&out.stdout).expect("report JSON");
    assert_eq!(report["errors"], json!([]), "{report}");
    let models = report["models"].as_array().expect("models");
    assert_eq!(models.len(), 3);
    let mut worst = 0.0f64;
    for m in models {
        assert_eq!(m["checker"], "ok", "{m}");
        let diffs = m["diffs"].as_array().expect("diffs");
        assert_eq!(diffs.len(), 2, "{m}");
        for d in diffs {
            for k in ["accel_mean", "log_std", "value"] {
                let x = d[k].as_f64().expect("diff");
                assert!(x <= 1e-5, "{k} differs by {x} in {m}");
                worst = worst.max(x);
            }
        }
    }
    eprintln!("python onnxruntime vs burn: worst max |diff| {worst:.2e}");
}
