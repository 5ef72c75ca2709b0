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
        .map_err(|source| SimError::Sampling { n, source })?;
    starts
        .into_iter()
        .zip(goals)
        .enumerate()
        .map(|(i, (start, goal))| {
            let id = Id::numbered(prefix, i).map_err(SimError::MissionId)?;
            Ok(Mission { id, start, goal })
        })
        .collect()
}

/// How long after its take-off (mission s) a drawn retarget sends a drone back: while most
/// are on their way (a mission is at least 0.5 nu, 2 s at the default speed limit, and
/// most take longer; one that has arrived by then is not sent back).
pub const RETARGET_WINDOW_S: (f64, f64) = (1.0, 4.0);

/// `k` of `n` drones, distinct, drawn from `seed`, each with a delay after its take-off
/// drawn in [`RETARGET_WINDOW_S`]: `(index, delay s)` for
/// [`crate::swarm::SwarmConfig::retargets`].
/// The draws are their own stream: the missions drawn from the same seed stay as they are.
pub fn draw_retargets(n: usize, k: usize, seed: u64) -> Result<Vec<(usize, f64)>, SimError> {
    use rand::Rng;
    if k > n {
        return Err(SimError::Config(format!("{k} retargets for {n} drones")));
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(RETARGET_STREAM);
    let (from_s, to_s) = RETARGET_WINDOW_S;
    let mut drones = rand::seq::index::sample(&mut rng, n, k).into_vec();
    drones.sort_unstable();
    Ok(drones.into_iter().map(|i| (i, rng.gen_range(from_s..to_s))).collect())
}

/// The ChaCha stream of [`draw_retargets`] (the missions use stream 0).
const RETARGET_STREAM: u64 = 1;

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

/// What is wrong with a scenario file (the error around it names the file).
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// It cannot be read.
    #[error("cannot be read")]
    Read(#[source] std::io::Error),
    /// It is not JSON of the scenario's shape.
    #[error("is not a scenario")]
    Parse(#[source] serde_json::Error),
    /// It names no drone.
    #[error("no agents")]
    Empty,
    /// A drone's id is not a valid id.
    #[error("agents[{index}]")]
    Id {
        /// The drone's place in the file.
        index: usize,
        /// Why the id is invalid.
        #[source]
        source: ntm_wire::InvalidId,
    },
    /// Two drones share an id.
    #[error("agents[{index}]: duplicate id {id}")]
    DuplicateId {
        /// The second drone's place in the file.
        index: usize,
        /// The id.
        id: Id,
    },
    /// A start or goal is not finite or not in the flyable volume.
    #[error("agents[{index}].{field} {point:?} is not in the flyable volume")]
    OutOfBounds {
        /// The drone's place in the file.
        index: usize,
        /// `start` or `goal`: the JSON field.
        field: &'static str,
        /// The point (nu).
        point: [f32; 3],
    },
    /// A start or goal is closer to an obstacle than the safety distance.
    #[error("agents[{index}].{field} {point:?} is within {safety_distance_nu} nu of an obstacle")]
    NearObstacle {
        /// The drone's place in the file.
        index: usize,
        /// `start` or `goal`: the JSON field.
        field: &'static str,
        /// The point (nu).
        point: [f32; 3],
        /// The safety distance (nu).
        safety_distance_nu: f32,
    },
}

/// Reads and checks a scenario file (see the module doc).
pub fn read_missions(
    path: &Path,
    scene: &Scene,
    sdf: &ExactSdf,
    safety_distance_nu: f32,
) -> Result<Vec<Mission>, SimError> {
    parse_missions(path, scene, sdf, safety_distance_nu)
        .map_err(|source| SimError::Scenario { path: path.to_owned(), source })
}

fn parse_missions(
    path: &Path,
    scene: &Scene,
    sdf: &ExactSdf,
    safety_distance_nu: f32,
) -> Result<Vec<Mission>, ScenarioError> {
    let text = std::fs::read_to_string(path).map_err(ScenarioError::Read)?;
    let file: File = serde_json::from_str(&text).map_err(ScenarioError::Parse)?;
    if file.agents.is_empty() {
        return Err(ScenarioError::Empty);
    }
    let mut missions: Vec<Mission> = Vec::with_capacity(file.agents.len());
    for (index, e) in file.agents.into_iter().enumerate() {
        let id = Id::try_from(e.id).map_err(|source| ScenarioError::Id { index, source })?;
        if missions.iter().any(|m| m.id == id) {
            return Err(ScenarioError::DuplicateId { index, id });
        }
        let mut points = [Point::origin(); 2];
        for (k, (field, point)) in [("start", e.start), ("goal", e.goal)].into_iter().enumerate() {
            let p = Point::from(point);
            if !point.iter().all(|v| v.is_finite()) || !scene.bounds.contains(&p) {
                return Err(ScenarioError::OutOfBounds { index, field, point });
            }
            if sdf.distance(&p) < safety_distance_nu {
                return Err(ScenarioError::NearObstacle { index, field, point, safety_distance_nu });
            }
            points[k] = p;
        }
        missions.push(Mission { id, start: points[0], goal: points[1] });
    }
    Ok(missions)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn retargets_are_distinct_drones_in_the_window_and_the_same_for_a_seed() {
        let drawn = draw_retargets(64, 8, 3).expect("8 of 64");
        assert_eq!(drawn.len(), 8);
        assert!(drawn.windows(2).all(|w| w[0].0 < w[1].0), "distinct, ascending: {drawn:?}");
        let (from_s, to_s) = RETARGET_WINDOW_S;
        assert!(drawn.iter().all(|&(i, t)| i < 64 && (from_s..to_s).contains(&t)), "{drawn:?}");
        assert_eq!(draw_retargets(64, 8, 3).expect("again"), drawn, "same seed, same draw");
        assert_ne!(draw_retargets(64, 8, 4).expect("another seed"), drawn);
        assert_eq!(draw_retargets(4, 4, 0).expect("all").len(), 4);
        assert!(draw_retargets(64, 0, 3).expect("none").is_empty());
        assert!(matches!(draw_retargets(4, 5, 0), Err(SimError::Config(_))), "more than the drones");
    }
}
