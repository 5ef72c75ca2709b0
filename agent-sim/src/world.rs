//! The simulator's own world model: it watches every drone's actual motion, step by
//! step, and records collisions with the scene and between drones, continuously (the
//! motion within a step is linear, as in the paper's continuous metrics).

use std::collections::BTreeSet;

use ntm_common::broad_phase::{box_of, overlapping_pairs};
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
            if !self.env_hit.contains(&i) && hits_scene(a, b, self.sdf, &self.bounds, s) {
                self.env_hit.insert(i);
                self.collisions.push(Collision { t_s: t1_s, agents: vec![i], kind: CollisionKind::Environment });
            }
        }
        // The pairs whose moves' boxes, grown by half the distance, overlap (a broad phase:
        // two drones closer than `d` somewhere in the step are among them), then the exact gap.
        let d = self.thresholds.inter_distance_nu;
        let boxes: Vec<_> = moves.iter().map(|m| m.and_then(|(a, b)| box_of([a, b], d / 2.0))).collect();
        for (i, k) in overlapping_pairs(&boxes) {
            let (Some((a0, a1)), Some((b0, b1))) = (moves[i], moves[k]) else { continue };
            if !self.pair_hit.contains(&(i, k)) && linear_gap_min_nu(&(a0 - b0), &(a1 - b1)) < d {
                self.pair_hit.insert((i, k));
                self.collisions.push(Collision { t_s: t1_s, agents: vec![i, k], kind: CollisionKind::InterAgent });
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ntm_common::Scene;
    use rand::{Rng, SeedableRng};

    /// The monitor finds exactly the pairs an all-pairs check of the exact gap finds, each
    /// once, in the same order (random crowded steps, some drones on the ground).
    #[test]
    fn the_broad_phase_finds_every_close_pair_and_no_other() {
        let scene = Scene::builtin("stonehenge").expect("built-in");
        let sdf = ExactSdf::new(&scene.mesh).expect("sdf");
        let th = Thresholds::default();
        let mut world = CollisionMonitor::new(&sdf, scene.bounds, th);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let mut expected = Vec::new();
        let mut seen = BTreeSet::new();
        for step in 0..40 {
            let t1_s = 0.02 * (step + 1) as f64;
            let moves: Vec<Option<(Point, Point)>> = (0..60)
                .map(|_| {
                    let p = |rng: &mut rand_chacha::ChaCha8Rng| {
                        Point::new(rng.gen_range(0.0..0.6), rng.gen_range(0.0..0.6), rng.gen_range(0.0..0.3))
                    };
                    let a = p(&mut rng);
                    let b = a + (p(&mut rng) - a) * 0.1;
                    rng.gen_bool(0.8).then_some((a, b))
                })
                .collect();
            for i in 0..moves.len() {
                for k in i + 1..moves.len() {
                    let (Some((a0, a1)), Some((b0, b1))) = (moves[i], moves[k]) else { continue };
                    if linear_gap_min_nu(&(a0 - b0), &(a1 - b1)) < th.inter_distance_nu && seen.insert((i, k)) {
                        expected.push((t1_s, vec![i, k]));
                    }
                }
            }
            world.check_step(t1_s, &moves);
        }
        let found: Vec<(f64, Vec<usize>)> = world
            .collisions
            .iter()
            .filter(|c| c.kind == CollisionKind::InterAgent)
            .map(|c| (c.t_s, c.agents.clone()))
            .collect();
        assert!(expected.len() > 10, "the steps are crowded enough to test ({} pairs)", expected.len());
        assert_eq!(found, expected);
        assert_eq!(world.inter_collisions(), expected.len());
    }
}
