//! Seeded sampling of free-space points and start/goal sets.
//!
//! A point is free when it lies in the flyable volume shrunk by the clearance (so it is
//! also that far from the ground, the ceiling and the walls) and its exact signed
//! distance exceeds the clearance. Sets also keep a minimum separation between starts
//! and between goals, so that no two agents begin or end in each other's way.

use rand::Rng;

use crate::frame::{Bounds, Point};
use crate::sdf::ExactSdf;

/// Why sampling gave up.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SamplingError {
    /// The flyable volume shrunk by the clearance is empty.
    #[error("no room: the flyable volume shrunk by the clearance {clearance_nu} nu is empty")]
    NoRoom {
        /// The clearance asked for.
        clearance_nu: f32,
    },
    /// The attempt budget ran out before enough points were found.
    #[error(
        "found {found} of {wanted} free points in {attempts} attempts: the clearance or separation is too large for this scene"
    )]
    Exhausted {
        /// Points found.
        found: usize,
        /// Points wanted.
        wanted: usize,
        /// Attempts made.
        attempts: usize,
    },
}

/// What a sample must satisfy.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FreeSpaceSpec {
    /// Minimum signed distance to obstacles and distance to the flyable volume's faces (nu).
    pub clearance_nu: f32,
    /// Minimum distance between any two starts, and between any two goals (nu).
    pub min_separation_nu: f32,
    /// Minimum distance between an agent's start and its goal (nu).
    pub min_start_goal_nu: f32,
    /// Candidate draws allowed per requested point before giving up.
    pub attempts_per_point: usize,
}

impl Default for FreeSpaceSpec {
    fn default() -> Self {
        Self { clearance_nu: 0.05, min_separation_nu: 0.1, min_start_goal_nu: 0.5, attempts_per_point: 10_000 }
    }
}

/// Draws one free point (see the module doc), or `None` after `attempts` misses.
pub fn sample_free_point(
    sdf: &ExactSdf,
    bounds: &Bounds,
    clearance_nu: f32,
    attempts: usize,
    rng: &mut impl Rng,
) -> Option<Point> {
    let region = bounds.shrunk(clearance_nu);
    if !region.is_non_empty() {
        return None;
    }
    (0..attempts).find_map(|_| {
        let p = Point::new(
            rng.gen_range(region.min.x..=region.max.x),
            rng.gen_range(region.min.y..=region.max.y),
            rng.gen_range(region.min.z..=region.max.z),
        );
        (sdf.distance(&p) > clearance_nu).then_some(p)
    })
}

/// Draws `n` start/goal pairs: every point free, starts pairwise at least
/// `min_separation_nu` apart, goals likewise, each goal at least `min_start_goal_nu`
/// from its start. Deterministic given the generator's state.
pub fn sample_start_goal_sets(
    sdf: &ExactSdf,
    bounds: &Bounds,
    n: usize,
    spec: &FreeSpaceSpec,
    rng: &mut impl Rng,
) -> Result<(Vec<Point>, Vec<Point>), SamplingError> {
    if !bounds.shrunk(spec.clearance_nu).is_non_empty() {
        return Err(SamplingError::NoRoom { clearance_nu: spec.clearance_nu });
    }
    let budget = spec.attempts_per_point.saturating_mul(n.max(1));
    let mut attempts = 0usize;
    let mut next = |accept: &dyn Fn(&Point) -> bool| -> Option<Point> {
        while attempts < budget {
            attempts += 1;
            if let Some(p) = sample_free_point(sdf, bounds, spec.clearance_nu, 1, rng)
                && accept(&p)
            {
                return Some(p);
            }
        }
        None
    };
    let apart = |taken: &[Point], p: &Point| taken.iter().all(|q| (p - q).norm() >= spec.min_separation_nu);
    let mut starts: Vec<Point> = Vec::with_capacity(n);
    let mut goals: Vec<Point> = Vec::with_capacity(n);
    for _ in 0..n {
        let Some(s) = next(&|p| apart(&starts, p)) else {
            break;
        };
        let Some(g) = next(&|p| apart(&goals, p) && (p - s).norm() >= spec.min_start_goal_nu) else {
            break;
        };
        starts.push(s);
        goals.push(g);
    }
    if starts.len() < n {
        return Err(SamplingError::Exhausted { found: starts.len(), wanted: n, attempts });
    }
    Ok((starts, goals))
}
