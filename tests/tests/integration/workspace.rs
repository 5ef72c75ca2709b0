//! The workspace's shape: crate dependencies point one way (geometry ← wire ← net; ros2
//! alone;
//! geometry ← planning ← network; geometry ← render; the offline tools, the coordinator
//! and the simulator on top, each with only the concerns it uses; `tests` above all), no
//! binary crate depends on another, and each crate's normal dependencies, followed to the
//! end, hold only what its concern needs; the README names the viewer version the pinned
//! Rerun crate speaks.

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
        ("ntm-wire", &["ntm-common"][..]),
        ("ntm-net", &["ntm-common", "ntm-wire"][..]),
        // ROS 2's contract knows nothing of ntm's.
        ("ntm-ros2", &[][..]),
        ("ntm-planning", &["ntm-common"][..]),
        ("ntm-network", &["ntm-common", "ntm-planning"][..]),
        ("ntm-render", &["ntm-common"][..]),
        ("ntm-models", &["ntm-common", "ntm-planning", "ntm-network", "ntm-render"][..]),
        ("ntm-coordinator", &["ntm-common", "ntm-wire", "ntm-net", "ntm-planning", "ntm-network"][..]),
        ("ntm-agent-sim", &["ntm-common", "ntm-wire", "ntm-net", "ntm-render", "ntm-ros2"][..]),
        ("ntm-tests", &["ntm-common", "ntm-wire", "ntm-net", "ntm-ros2", "ntm-coordinator", "ntm-agent-sim"][..]),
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

/// This machine's target triple, as `rustc -vV` reports it (only its crates are vendored
/// in the build cache, so the graph is filtered to it).
fn host_triple() -> String {
    let rustc = std::env::var("RUSTC").unwrap_or_else(|_| "rustc".into());
    let out = std::process::Command::new(rustc).arg("-vV").output().expect("rustc -vV");
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    text.lines().find_map(|l| l.strip_prefix("host: ")).expect("a host line").trim().to_owned()
}

/// Every package `root` pulls in through normal (not dev or build) dependencies, on this
/// platform, by `cargo metadata`'s resolve graph.
fn normal_closure(meta: &serde_json::Value, root: &str) -> BTreeSet<String> {
    let nodes = meta["resolve"]["nodes"].as_array().expect("resolve nodes");
    let name_of = |id: &str| id_name(meta, id);
    let by_id: BTreeMap<&str, &serde_json::Value> =
        nodes.iter().map(|n| (n["id"].as_str().expect("node id"), n)).collect();
    let start = by_id.keys().find(|id| name_of(id) == root).expect("root in the graph").to_string();
    let (mut seen, mut todo) = (BTreeSet::new(), vec![start]);
    while let Some(id) = todo.pop() {
        for dep in by_id[id.as_str()]["deps"].as_array().expect("deps") {
            let normal = dep["dep_kinds"].as_array().expect("dep kinds").iter().any(|k| k["kind"].is_null());
            let dep_id = dep["pkg"].as_str().expect("dep id").to_owned();
            if normal && seen.insert(dep_id.clone()) {
                todo.push(dep_id);
            }
        }
    }
    seen.iter().map(|id| name_of(id)).collect()
}

fn id_name(meta: &serde_json::Value, id: &str) -> String {
    let packages = meta["packages"].as_array().expect("packages");
    packages.iter().find(|p| p["id"] == id).and_then(|p| p["name"].as_str()).expect("package of id").to_owned()
}

#[test]
fn each_crate_pulls_in_only_what_its_concern_needs() {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = std::process::Command::new(cargo)
        .args(["metadata", "--format-version", "1", "--offline", "--filter-platform", &host_triple()])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("cargo metadata");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let meta: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    let forbidden: &[(&str, &[&str])] = &[
        // Geometry and the wire contract: no network stack, no runtime, no CLI.
        ("ntm-common", &["zenoh", "tokio", "clap"]),
        ("ntm-wire", &["zenoh", "tokio", "clap", "candle-core"]),
        // ROS 2's messages and keys: Zenoh's types, no planning, no CLI.
        ("ntm-ros2", &["clap", "candle-core", "ntm-common", "ntm-planning"]),
        // Planning and pictures: geometry and arithmetic only.
        ("ntm-planning", &["zenoh", "tokio", "clap", "candle-core", "plotters"]),
        ("ntm-render", &["zenoh", "tokio", "clap", "candle-core"]),
        // The network runs models; it neither trains nor draws nor talks.
        ("ntm-network", &["zenoh", "tokio", "clap", "plotters", "indicatif", "ntm-models"]),
        // The offline tools never talk to the network.
        ("ntm-models", &["zenoh", "tokio"]),
        // The coordinator plans and runs models: no plotting, progress bars, training or viewer.
        ("ntm-coordinator", &["plotters", "indicatif", "ntm-models", "ntm-render", "rerun"]),
        // The simulator flies and draws: no neural network, no planning; its 3D view (Rerun)
        // only with the `rerun` feature, off by default.
        ("ntm-agent-sim", &["candle-core", "candle-nn", "ntm-network", "ntm-planning", "ntm-models", "rerun"]),
    ];
    for (krate, banned) in forbidden {
        let closure = normal_closure(&meta, krate);
        for b in *banned {
            assert!(!closure.contains(*b), "{krate} pulls in {b}");
        }
    }
    // The check sees what it should: the coordinator does reach Zenoh and candle, the
    // tools plotters and candle, the simulator plotters.
    let coordinator = normal_closure(&meta, "ntm-coordinator");
    assert!(coordinator.contains("zenoh") && coordinator.contains("candle-core"));
    let tools = normal_closure(&meta, "ntm-models");
    assert!(tools.contains("plotters") && tools.contains("candle-core") && tools.contains("indicatif"));
    assert!(normal_closure(&meta, "ntm-agent-sim").contains("plotters"));
}

/// The Rerun viewer the README tells users to install is the version the crate is pinned
/// to: a viewer of another version may not read the monitor's recordings.
#[test]
fn the_readme_names_the_rerun_viewer_the_crate_speaks() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let lock = std::fs::read_to_string(root.join("Cargo.lock")).expect("Cargo.lock");
    let version = lock
        .split("[[package]]")
        .find_map(|p| p.trim().strip_prefix("name = \"rerun\"\nversion = \"")?.split('"').next())
        .expect("rerun in Cargo.lock");
    let manifest = std::fs::read_to_string(root.join("Cargo.toml")).expect("Cargo.toml");
    assert!(manifest.contains(&format!("rerun = {{ version = \"={version}\"")), "Cargo.toml pins rerun {version}");
    let readme = std::fs::read_to_string(root.join("README.md")).expect("README.md");
    assert!(readme.contains(&format!("rerun-sdk=={version}")), "README.md names rerun-sdk=={version}");
}
