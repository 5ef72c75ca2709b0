//! The workspace's shape: crate dependencies point one way
//! (`common` ← `models` ← `coordinator`, `agent-sim` ← `tests`), and no binary crate
//! depends on another.

use std::collections::{BTreeMap, BTreeSet};

#[test]
fn crate_dependencies_point_one_way() {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = std::process::Command::new(cargo)
        .args(["metadata", "--format-version", "1", "--no-deps", "--offline"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("cargo metadata");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let meta: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    let packages = meta["packages"].as_array().expect("packages");
    let ours: BTreeSet<String> = packages.iter().map(|p| p["name"].as_str().expect("name").to_owned()).collect();
    let allowed: BTreeMap<&str, &[&str]> = BTreeMap::from([
        ("ntm-common", &[][..]),
        ("ntm-models", &["ntm-common"][..]),
        ("ntm-coordinator", &["ntm-common", "ntm-models"][..]),
        ("ntm-agent-sim", &["ntm-common", "ntm-models"][..]),
        ("ntm-tests", &["ntm-common", "ntm-models", "ntm-coordinator", "ntm-agent-sim"][..]),
    ]);
    assert_eq!(ours, allowed.keys().map(|k| k.to_string()).collect::<BTreeSet<_>>(), "the workspace's crates");
    for p in packages {
        let name = p["name"].as_str().expect("name");
        for dep in p["dependencies"].as_array().expect("dependencies") {
            let dep = dep["name"].as_str().expect("dependency name");
            if ours.contains(dep) {
                assert!(allowed[name].contains(&dep), "{name} must not depend on {dep}");
            }
        }
    }
}
