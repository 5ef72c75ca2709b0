//! Outputs are written whole (no temporary left behind, an old file replaced), failures
//! keep their causes, and scenario files are refused with the reason.

use std::error::Error as _;
use std::path::{Path, PathBuf};

use ntm_agent_sim::scenario::{ScenarioError, read_missions};
use ntm_agent_sim::swarm::SwarmReport;
use ntm_agent_sim::{SimError, output};
use ntm_common::{ExactSdf, Scene};
use ntm_wire::Id;

/// A fresh folder for one test (removed first if a previous run left it).
fn folder(test: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("ntm-agent-sim-{}-{test}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temporary folder");
    dir
}

/// The names of the files in `dir`, sorted.
fn names(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .expect("read folder")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

fn flown() -> Vec<(Id, Vec<[f32; 4]>)> {
    vec![(Id::try_from("d0").expect("id"), vec![[0.0, 0.1, 0.2, 0.3], [0.25, 0.2, 0.2, 0.3]])]
}

fn report() -> SwarmReport {
    SwarmReport {
        agents: 1,
        arrived: 1,
        departed: 0,
        env_collisions: 0,
        inter_collisions: 0,
        collisions: Vec::new(),
        plans_received: 2,
        plan_gaps: 0,
        holds: 0,
        late_refused: 0,
        stale_refused: 0,
        bad_plans: 0,
        over_limit_plans: 0,
        saturated_s: 0.0,
        max_tracking_error_nu: 0.0,
        intent_to_plan_ms: None,
        first_plan_ms: None,
        goal_changes: 0,
        landings_short: 0,
        replan_ms: None,
        plan_lead_s: None,
        plan_queue_ms: None,
        tick_ms: None,
        round_latency_ms: None,
        rounds_seen: 3,
        mission_s: 4.5,
        wall_s: 5.0,
        timed_out: false,
        flown: flown(),
    }
}

#[test]
fn flown_trajectories_replace_an_old_file_and_leave_no_temporary() {
    let dir = folder("flown");
    let path = dir.join("flown.json");
    std::fs::write(&path, "old").expect("old file");
    output::write_flown(&path, &flown()).expect("write");
    let text = std::fs::read_to_string(&path).expect("read back");
    let back: serde_json::Value = serde_json::from_str(&text).expect("json");
    assert_eq!(back, serde_json::json!({"d0": [[0.0, 0.1f32, 0.2f32, 0.3f32], [0.25, 0.2f32, 0.2f32, 0.3f32]]}));
    assert_eq!(names(&dir), ["flown.json"]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_report_file_has_the_report_fields_and_no_trajectories() {
    let dir = folder("report");
    let path = dir.join("report.json");
    output::write_report(&path, &report()).expect("write");
    let back: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).expect("read")).expect("json");
    assert_eq!((back["agents"].as_u64(), back["rounds_seen"].as_u64()), (Some(1), Some(3)));
    assert_eq!(back["timed_out"], serde_json::Value::Bool(false));
    assert!(back["intent_to_plan_ms"].is_null());
    assert!(back.get("flown").is_none(), "the trajectories go to their own file");
    assert_eq!(names(&dir), ["report.json"]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_failed_write_names_the_file_and_keeps_the_io_error_as_its_cause() {
    let dir = folder("missing");
    let path = dir.join("no-such-folder").join("flown.json");
    let e = output::write_flown(&path, &flown()).expect_err("the folder does not exist");
    let SimError::Write { path: named, source } = &e else { panic!("not a write error: {e:?}") };
    assert_eq!((named, source.kind()), (&path, std::io::ErrorKind::NotFound));
    // The message says what was done; the cause is in the chain, not repeated.
    assert_eq!(e.to_string(), format!("writing {}", path.display()));
    assert!(e.source().is_some());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_picture_is_drawn_under_its_name_and_nothing_else_is_left() {
    let dir = folder("png");
    let path = dir.join("flown.png");
    let scene = Scene::builtin("stonehenge").expect("scene");
    output::write_png(&path, &scene, &flown()).expect("draw");
    let bytes = std::fs::read(&path).expect("read back");
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    assert_eq!(names(&dir), ["flown.png"]);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Reads `text` as a scenario file in stonehenge; the error, if any.
fn scenario_error(test: &str, text: Option<&str>) -> (PathBuf, SimError) {
    let dir = folder(test);
    let path = dir.join("scenario.json");
    if let Some(text) = text {
        std::fs::write(&path, text).expect("scenario file");
    }
    let scene = Scene::builtin("stonehenge").expect("scene");
    let sdf = ExactSdf::new(&scene.mesh).expect("sdf");
    let e = read_missions(&path, &scene, &sdf, 0.05).expect_err("refused");
    let _ = std::fs::remove_dir_all(&dir);
    (path, e)
}

#[test]
fn scenario_files_are_refused_with_the_file_and_the_reason() {
    let (path, e) = scenario_error("no-file", None);
    assert!(matches!(&e, SimError::Scenario { source: ScenarioError::Read(_), .. }), "{e:?}");
    assert_eq!(e.to_string(), format!("scenario {}", path.display()));

    let (_, e) = scenario_error("not-json", Some("{"));
    assert!(matches!(&e, SimError::Scenario { source: ScenarioError::Parse(_), .. }), "{e:?}");

    let (_, e) = scenario_error("empty", Some(r#"{"agents": []}"#));
    assert!(matches!(&e, SimError::Scenario { source: ScenarioError::Empty, .. }), "{e:?}");

    let twice = r#"{"agents": [
        {"id": "a", "start": [0.0, 0.0, 0.5], "goal": [0.1, 0.0, 0.5]},
        {"id": "a", "start": [0.0, 0.1, 0.5], "goal": [0.1, 0.1, 0.5]}]}"#;
    let (_, e) = scenario_error("twice", Some(twice));
    assert!(matches!(&e, SimError::Scenario { source: ScenarioError::DuplicateId { index: 1, .. }, .. }), "{e:?}");

    let bad_id = r#"{"agents": [{"id": "a b", "start": [0.0, 0.0, 0.5], "goal": [0.1, 0.0, 0.5]}]}"#;
    let (_, e) = scenario_error("bad-id", Some(bad_id));
    assert!(matches!(&e, SimError::Scenario { source: ScenarioError::Id { index: 0, .. }, .. }), "{e:?}");
    // The chain goes down to the id's own error.
    assert!(e.source().and_then(|s| s.source()).is_some(), "{e:?}");

    let outside = r#"{"agents": [{"id": "a", "start": [0.0, 0.0, 50.0], "goal": [0.1, 0.0, 0.5]}]}"#;
    let (_, e) = scenario_error("outside", Some(outside));
    assert!(
        matches!(&e, SimError::Scenario { source: ScenarioError::OutOfBounds { index: 0, field: "start", .. }, .. }),
        "{e:?}"
    );
}
