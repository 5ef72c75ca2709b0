//! The simulator's own world model: it watches every drone's actual motion, step by
//! step, and records collisions with the scene and between drones, continuously (the
//! motion within a step is linear, as in the paper's continuous metrics).

use std::collections::BTreeSet;

use ntm_common::metrics::{Thresholds, linear_gap_min_nu, segment_collides};
use ntm_common::{Bounds, ExactSdf, Point};
use serde::Serialize;

/// What a drone hit.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum CollisionKind {
    /// The scene (closer than the safety distance), or it left the flyable volume.
    Environment,
    /// Another drone (closer than the inter-agent distance).
    InterAgent,
}

/// One collision, as first seen.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Collision {
    /// Mission time of the step it happened in (s).
    pub t_s: f64,
    /// The drones involved (one for the environment, two for a pair), as indices.
    pub agents: Vec<usize>,
    /// What was hit (`environment` or `inter_agent` in the report).
    pub kind: CollisionKind,
}

/// Whether a straight move `a → b` (nu) leaves the flyable volume `bounds` or comes
/// closer than `safety_distance_nu` to the scene `sdf`: an environment collision.
pub fn hits_scene(a: &Point, b: &Point, sdf: &ExactSdf, bounds: &Bounds, safety_distance_nu: f32) -> bool {
    !bounds.contains(a) || !bounds.contains(b) || segment_collides(a, b, sdf, safety_distance_nu)
}

/// The collision monitor.
#[derive(Debug)]
pub struct CollisionMonitor<'a> {
    sdf: &'a ExactSdf,
    bounds: Bounds,
    thresholds: Thresholds,
    env_hit: BTreeSet<usize>,
    pair_hit: BTreeSet<(usize, usize)>,
    /// Every collision, in order (each drone and each pair at most once).
    pub collisions: Vec<Collision>,
}

impl<'a> CollisionMonitor<'a> {
    /// The scene's signed distance the checks use.
    pub fn sdf(&self) -> &ExactSdf {
        self.sdf
    }

    /// A monitor of the scene `sdf` within `bounds`, with the metrics' thresholds.
    pub fn new(sdf: &'a ExactSdf, bounds: Bounds, thresholds: Thresholds) -> Self {
        Self { sdf, bounds, thresholds, env_hit: BTreeSet::new(), pair_hit: BTreeSet::new(), collisions: Vec::new() }
    }

    /// Drones that hit the scene (or left the flyable volume).
    pub fn env_collisions(&self) -> usize {
        self.env_hit.len()
    }

    /// Pairs of drones that came closer than the inter-agent distance.
    pub fn inter_collisions(&self) -> usize {
        self.pair_hit.len()
    }

    /// Checks one step (ending at mission time `t1_s`) of the airborne drones: `moves[i]` is drone `i`'s
    /// `(from, to)` (nu), `None` when it is not in the air.
    pub fn check_step(&mut self, t1_s: f64, moves: &[Option<(Point, Point)>]) {
        let s = self.thresholds.safety_distance_nu;
        for (i, m) in moves.iter().enumerate() {
            let Some((a, b)) = m else { continue };
            if hits_scene(a, b, self.sdf, &self.bounds, s) && self.env_hit.insert(i) {
                self.collisions.push(Collision { t_s: t1_s, agents: vec![i], kind: CollisionKind::Environment });
            }
        }
        let d = self.thresholds.inter_distance_nu;
        let airborne: Vec<(usize, Point, Point)> =
            moves.iter().enumerate().filter_map(|(i, m)| m.map(|(a, b)| (i, a, b))).collect();
        for (x, &(i, a0, a1)) in airborne.iter().enumerate() {
            for &(k, b0, b1) in &airborne[x + 1..] {
                // Cheap reject: both moves lie in balls around their starts.
                let reach = (a1 - a0).norm() + (b1 - b0).norm();
                if (a0 - b0).norm() - reach >= d || self.pair_hit.contains(&(i, k)) {
                    continue;
                }
                if linear_gap_min_nu(&(a0 - b0), &(a1 - b1)) < d {
                    self.pair_hit.insert((i, k));
                    self.collisions.push(Collision { t_s: t1_s, agents: vec![i, k], kind: CollisionKind::InterAgent });
                }
            }
        }
    }
}
