//! DESIGN §2: the drone-side path (proto, the policy crate with its client) never pulls in burn,
//! the learner or rapier. Checked on the workspace's Cargo.lock: the transitive dependencies of
//! `dynav-proto` and `dynav-policy` (with every feature the workspace enables) contain none of them.

use std::collections::{BTreeSet, HashMap};

#[test]
fn drone_side_crates_do_not_depend_on_the_learner_or_burn() {
    let lock_path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../Cargo.lock");
    let text = std::fs::read_to_string(lock_path).expect("read Cargo.lock");
    let lock: toml::Value = toml::from_str(&text).expect("parse Cargo.lock");
    let packages = lock["package"].as_array().expect("packages");
    // "name version" -> dependencies; "name" -> the versions of that name.
    let mut deps: HashMap<String, Vec<String>> = HashMap::new();
    let mut versions: HashMap<String, Vec<String>> = HashMap::new();
    for p in packages {
        let (name, version) = (p["name"].as_str().expect("name"), p["version"].as_str().expect("version"));
        let list = p.get("dependencies").and_then(|d| d.as_array()).cloned().unwrap_or_default();
        deps.insert(format!("{name} {version}"), list.iter().filter_map(|d| d.as_str().map(str::to_string)).collect());
        versions.entry(name.to_string()).or_default().push(version.to_string());
    }
    let resolve = |dep: &str| -> String {
        let mut parts = dep.split(' ');
        let name = parts.next().unwrap_or_default();
        match parts.next() {
            Some(v) => format!("{name} {v}"),
            None => format!("{name} {}", versions[name][0]),
        }
    };
    assert!(versions.contains_key("dynav-learner") && versions.contains_key("burn"), "the lock has the learner");
    let closure = |root: &str| {
        let mut seen = BTreeSet::new();
        let mut todo = vec![resolve(root)];
        while let Some(p) = todo.pop() {
            if seen.insert(p.clone()) {
                todo.extend(deps.get(&p).into_iter().flatten().map(|d| resolve(d)));
            }
        }
        seen
    };
    // The check can see a dependency: the CLI does pull the learner and burn in.
    assert!(closure("dynav").iter().any(|p| p.starts_with("burn-flex ")));
    for root in ["dynav-proto", "dynav-policy"] {
        let seen = closure(root);
        let bad: Vec<&String> = seen
            .iter()
            .filter(|p| p.starts_with("burn") || p.starts_with("dynav-learner ") || p.starts_with("rapier"))
            .collect();
        assert!(bad.is_empty(), "{root} pulls in {bad:?}");
        assert!(seen.len() > 10, "{root}: {seen:?}");
    }
}
