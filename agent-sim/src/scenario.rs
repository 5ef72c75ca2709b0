//! Where the drones start and where they go: drawn in free space from a seed, or read
//! from a scenario file.
//!
//! # Scenario file (JSON)
//! `{"agents": [{"id": "drone-000", "start": [x, y, z], "goal": [x, y, z]}, ...]}` in the
//! scene frame (nu). Every id is valid and distinct, every point finite, in the flyable
//! volume and at least the safety distance from obstacles.

use std::path::Path;

use ntm_common::sampling::{FreeSpaceSpec, sample_start_goal_sets};
use ntm_common::{ExactSdf, Point, Scene};
use ntm_wire::Id;
use rand::SeedableRng;
use serde::Deserialize;

use crate::SimError;

/// One drone's mission.
#[derive(Clone, Debug, PartialEq)]
pub struct Mission {
    /// Its id.
    pub id: Id,
    /// Where it starts (nu).
    pub start: Point,
    /// Where it goes (nu).
    pub goal: Point,
}

/// `n` missions drawn from `seed` (the datasets' sampling: clearance 0.05 nu, starts and
/// goals 0.1 nu apart, goals 0.5 nu from their starts), ids `{prefix}000`, `{prefix}001`, …
pub fn sample_missions(
    scene: &Scene,
    sdf: &ExactSdf,
    n: usize,
    seed: u64,
    prefix: &str,
) -> Result<Vec<Mission>, SimError> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let (starts, goals) = sample_start_goal_sets(sdf, &scene.bounds, n, &FreeSpaceSpec::default(), &mut rng)
        .map_err(|e| SimError::Scenario(format!("sampling {n} missions: {e}")))?;
    starts
        .into_iter()
        .zip(goals)
        .enumerate()
        .map(|(i, (start, goal))| {
            let id = Id::try_from(format!("{prefix}{i:03}")).map_err(|e| SimError::Scenario(e.to_string()))?;
            Ok(Mission { id, start, goal })
        })
        .collect()
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct File {
    agents: Vec<Entry>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Entry {
    id: String,
    start: [f32; 3],
    goal: [f32; 3],
}

/// Reads and checks a scenario file (see the module doc).
pub fn read_missions(
    path: &Path,
    scene: &Scene,
    sdf: &ExactSdf,
    safety_distance_nu: f32,
) -> Result<Vec<Mission>, SimError> {
    let bad = |detail: String| SimError::Scenario(format!("{}: {detail}", path.display()));
    let text = std::fs::read_to_string(path).map_err(|e| bad(e.to_string()))?;
    let file: File = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
    if file.agents.is_empty() {
        return Err(bad("no agents".into()));
    }
    let mut missions: Vec<Mission> = Vec::with_capacity(file.agents.len());
    for (i, e) in file.agents.into_iter().enumerate() {
        let id = Id::try_from(e.id).map_err(|x| bad(format!("agents[{i}]: {x}")))?;
        if missions.iter().any(|m| m.id == id) {
            return Err(bad(format!("agents[{i}]: duplicate id {id}")));
        }
        let mut points = [Point::origin(); 2];
        for (k, (what, c)) in [("start", e.start), ("goal", e.goal)].into_iter().enumerate() {
            let p = Point::from(c);
            if !c.iter().all(|v| v.is_finite()) || !scene.bounds.contains(&p) {
                return Err(bad(format!("agents[{i}].{what} {c:?} is not in the flyable volume")));
            }
            if sdf.distance(&p) < safety_distance_nu {
                return Err(bad(format!("agents[{i}].{what} {c:?} is within {safety_distance_nu} nu of an obstacle")));
            }
            points[k] = p;
        }
        missions.push(Mission { id, start: points[0], goal: points[1] });
    }
    Ok(missions)
}
