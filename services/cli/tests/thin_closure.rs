//! The binaries' dependency closures, as `cargo tree` resolves them.
//!
//! The drone binary: `dynav-cli` (the crate of `dynav-bridge`) pulls in no burn, rapier, ONNX
//! Runtime, simulator or learner. Cargo.lock cannot show this: it unifies features across the
//! workspace, so its `dynav-policy` entry lists `ort` because the full `dynav` CLI enables the
//! `runtime` feature. `cargo tree -p` resolves the features of the named package alone, which is
//! what `cargo build -p dynav-cli` links.
//!
//! The README's two commands share one build (issue 13 item 4): `cargo run --release -p dynav`
//! and `cargo test --workspace --release` must resolve every package the `dynav` binary links
//! with the same features, or cargo builds that package, and every package above it, twice.
//! Measured on a fresh clone when `dynav-policy` declared `default = []`: the test command
//! turned that empty `default` feature on (it selects the crate itself), and the demo's build
//! after it recompiled dynav-policy, -sim, -eval, -bridge, -learner, -recorder, -cli and dynav
//! (3.5 min here).

use std::collections::BTreeSet;
use std::process::Command;

/// `cargo tree --prefix none {args}`, one line per package. Offline: everything is in the lock
/// file and the local registry cache already.
fn tree(args: &[&str]) -> Vec<String> {
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/../..");
    let out = Command::new(env!("CARGO"))
        .args(["tree", "--prefix", "none", "--offline"])
        .args(args)
        .current_dir(root)
        .output()
        .expect("run cargo tree");
    assert!(out.status.success(), "cargo tree {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).lines().map(str::to_string).collect()
}

/// The normal dependencies of `package`, one `name vX.Y.Z` per line.
fn normal_tree(package: &str) -> Vec<String> {
    tree(&["-p", package, "-e", "normal"])
}

fn has(lines: &[String], name: &str) -> bool {
    lines.iter().any(|l| l.starts_with(&format!("{name} ")))
}

#[test]
fn the_drone_binary_links_no_burn_rapier_onnx_runtime_sim_or_learner() {
    let thin = normal_tree("dynav-cli");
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
    let full = normal_tree("dynav");
    for name in ["burn", "rapier3d", "ort", "dynav-sim", "dynav-learner"] {
        assert!(has(&full, name), "{name} not in the tree of dynav: the check would pass vacuously");
    }
}

/// Resolved packages with their features, one `name version (source)|features` line each
/// (build-time and target units are both listed; duplicates merged).
fn resolved(args: &[&str]) -> BTreeSet<String> {
    tree(&[&["--locked", "--format", "{p}|{f}"], args].concat())
        .into_iter()
        // cargo tree marks a package it has printed before with " (*)"; the features are the same.
        .map(|l| l.trim_end_matches(" (*)").to_owned())
        .filter(|l| !l.is_empty())
        .collect()
}

#[test]
fn the_demo_and_the_test_suite_resolve_the_dynav_binary_s_packages_alike() {
    // What `cargo run --release -p dynav` builds: the binary's normal and build dependencies.
    let demo = resolved(&["-p", "dynav", "-e", "normal,build"]);
    // What `cargo test --workspace --release` builds: every member, dev-dependencies included.
    let suite = resolved(&["--workspace", "-e", "normal,build,dev"]);
    assert!(demo.iter().any(|l| l.starts_with("dynav-policy ")), "the tree lists dynav-policy: {demo:?}");
    let differ: Vec<&String> = demo.difference(&suite).collect();
    assert!(
        differ.is_empty(),
        "these packages of `-p dynav` resolve with other features under `--workspace` (each is built twice): {differ:#?}"
    );
}
