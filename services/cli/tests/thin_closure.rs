//! The drone binary's dependency closure: `dynav-cli` (the crate of `dynav-bridge`) pulls in no
//! burn, rapier, ONNX Runtime, simulator or learner.
//!
//! Cargo.lock cannot show this: it unifies features across the workspace, so its `dynav-policy`
//! entry lists `ort` because the full `dynav` CLI enables the `runtime` feature. `cargo tree -p`
//! resolves the features of the named package alone, which is what `cargo build -p dynav-cli`
//! links.

use std::process::Command;

/// `cargo tree -p {package}` over normal dependencies, one `name vX.Y.Z` per line. Offline:
/// everything is in the lock file and the local registry cache already.
fn tree(package: &str) -> Vec<String> {
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/../..");
    let out = Command::new(env!("CARGO"))
        .args(["tree", "-p", package, "-e", "normal", "--prefix", "none", "--offline"])
        .current_dir(root)
        .output()
        .expect("run cargo tree");
    assert!(out.status.success(), "cargo tree -p {package}: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).lines().map(str::to_string).collect()
}

fn has(lines: &[String], name: &str) -> bool {
    lines.iter().any(|l| l.starts_with(&format!("{name} ")))
}

#[test]
fn the_drone_binary_links_no_burn_rapier_onnx_runtime_sim_or_learner() {
    let thin = tree("dynav-cli");
    let bad: Vec<&String> = thin
        .iter()
        .filter(|l| {
            l.starts_with("burn")
                || l.starts_with("rapier")
                || l.starts_with("ort ")
                || l.starts_with("ort-sys")
                || l.starts_with("dynav-sim ")
                || l.starts_with("dynav-learner ")
        })
        .collect();
    assert!(bad.is_empty(), "dynav-cli pulls in {bad:?}");
    // The check sees the closure: the bridge, the bus and the policy client are there ...
    for name in ["dynav-cli", "dynav-bridge", "dynav-policy", "dynav-proto", "zenoh", "mavlink", "clap", "tokio"] {
        assert!(has(&thin, name), "{name} not in the tree of dynav-cli: {thin:?}");
    }
    // ... and the same command does list them for the full CLI, so the filter can match.
    let full = tree("dynav");
    for name in ["burn", "rapier3d", "ort", "dynav-sim", "dynav-learner"] {
        assert!(has(&full, name), "{name} not in the tree of dynav: the check would pass vacuously");
    }
}
