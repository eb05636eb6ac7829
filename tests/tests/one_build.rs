//! The README's two commands share one build (issue 13 item 4): `cargo run --release -p dynav`
//! and `cargo test --workspace --release` must resolve every package the `dynav` binary links
//! with the same features, or cargo builds that package, and every package above it, twice.
//!
//! Measured on a fresh clone when `dynav-policy` declared `default = []`: the test command
//! turned that empty `default` feature on (it selects the crate itself), and the demo's build
//! after it recompiled dynav-policy, -sim, -eval, -bridge, -learner, -recorder, -cli and dynav
//! (3.5 min here).

use std::collections::BTreeSet;
use std::path::Path;
use std::process::Command;

/// `cargo tree`'s resolved packages with their features, one `name version (source)|features`
/// line each (build-time and target units are both listed; duplicates merged).
fn resolved(args: &[&str]) -> BTreeSet<String> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(cargo)
        .current_dir(&root)
        .args(["tree", "--offline", "--locked", "--prefix", "none", "--format", "{p}|{f}"])
        .args(args)
        .output()
        .expect("cargo tree runs");
    assert!(out.status.success(), "cargo tree {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout)
        .lines()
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
