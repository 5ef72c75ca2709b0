//! The paper's metrics — ECR, ICR, TD, CT — and the collision checks behind them.
//!
//! Definitions (paper §IV, "Evaluation Metrics"), over a set of fleets:
//! - **ECR**: trajectories with an environment collision / all trajectories. A collision
//!   is a point closer to an obstacle than `S_thresh` (`sdf < S_thresh`); leaving the
//!   flyable volume (below the ground, above the ceiling) also counts.
//! - **ICR**: trajectories in at least one inter-agent collision / all trajectories. Two
//!   agents collide when their distance is below `dist_thresh` at times within `t_thresh`.
//!   (The paper's "number of inter-trajectory collisions over the number of
//!   trajectories" is read per trajectory so that ICR, like ECR, lies in [0, 1]; the
//!   colliding pairs are reported too.)
//! - **TD**: mean travel distance (nu). **CT**: mean calculation time (s), measured by
//!   the caller and passed through.
//! - **Flyability** (not the paper's): what flying the trajectories from rest asks of a
//!   flier with an acceleration limit ([`crate::kinematics`]): the largest corner
//!   acceleration of each trajectory (median and worst over the set), the largest corner
//!   cut, and the mean smoothness figure (RMS jerk). Times are the trajectories' own (a
//!   dataset's clock is one second per segment).
//!
//! [`CheckMode::Waypoints`] checks only at waypoints, as the paper does; it misses
//! collisions between sparse waypoints. [`CheckMode::Continuous`] assumes linear motion
//! between waypoints: the environment is checked along every segment with steps of at
//! most `S_thresh / 2` (longer steps only where the SDF proves them safe), and two agents
//! by their exact closest approach over every interval where both move linearly
//! (within the overlap of their time spans; `t_thresh` plays no part).

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::frame::{Bounds, Point, Vector};
use crate::kinematics::{Profile, profile};
use crate::sdf::ExactSdf;
use crate::stats::Spread;
use crate::trajectory::{Fleet, Trajectory, Waypoint};

/// The thresholds of the metrics.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Thresholds {
    /// `S_thresh`: the safety distance to obstacles (nu).
    pub safety_distance_nu: f32,
    /// `t_thresh`: waypoints closer in time than this are compared (s); waypoint mode only.
    pub inter_time_s: f32,
    /// `dist_thresh`: the safety distance between agents (nu).
    pub inter_distance_nu: f32,
}

impl Default for Thresholds {
    fn default() -> Self {
        Self { safety_distance_nu: 0.02, inter_time_s: 0.1, inter_distance_nu: 0.04 }
    }
}

/// Where collisions are looked for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CheckMode {
    /// At waypoints only, as in the paper.
    Waypoints,
    /// Along the linear motion between waypoints.
    Continuous,
}

/// The smallest step of the continuous environment check (nu), so that a zero safety
/// distance still terminates.
const MIN_STEP_NU: f32 = 1e-4;

/// Whether `trajectory` comes closer than `safety_distance_nu` to an obstacle or leaves `bounds`.
pub fn env_collides(
    trajectory: &Trajectory,
    sdf: &ExactSdf,
    bounds: &Bounds,
    safety_distance_nu: f32,
    mode: CheckMode,
) -> bool {
    let w = trajectory.waypoints();
    // The volume is a box: if the waypoints are in it, so are the segments between them.
    if trajectory.check_in(bounds).is_err() {
        return true;
    }
    match mode {
        CheckMode::Waypoints => w.iter().any(|p| sdf.distance(&p.position) < safety_distance_nu),
        CheckMode::Continuous => {
            w.windows(2).any(|s| segment_collides(&s[0].position, &s[1].position, sdf, safety_distance_nu))
        }
    }
}

/// Whether the segment `a → b` comes closer than `safety_distance_nu` to an obstacle.
///
/// Walks the segment: at a point of signed distance `d`, every point within
/// `d - S` is at least `S` from obstacles (the SDF is 1-Lipschitz), so the walk may skip
/// that far; elsewhere it steps `S / 32`. Any lower bound of `d` keeps this sound, so the
/// walk uses [`ExactSdf::lower_bound`] and queries the exact distance only where the
/// bound is below `S`.
///
/// Guarantee: a segment that comes closer than `S − S / 64` anywhere is found (between two
/// samples `h` apart the distance dips at most `h / 2` below the samples'); one that
/// only grazes `S` within that band may pass.
pub fn segment_collides(a: &Point, b: &Point, sdf: &ExactSdf, safety_distance_nu: f32) -> bool {
    let ab = b - a;
    let len = ab.norm();
    let min_step = (safety_distance_nu / 32.0).max(MIN_STEP_NU);
    let mut s = 0.0f32;
    loop {
        let p = if len > 0.0 { a + ab * (s / len) } else { *a };
        // A certified lower bound suffices to skip ahead; the exact value decides near surfaces.
        let bound = sdf.lower_bound(&p);
        let d = if bound < safety_distance_nu { sdf.distance(&p) } else { bound };
        if d < safety_distance_nu {
            return true;
        }
        if s >= len {
            return false;
        }
        s = (s + (d - safety_distance_nu).max(min_step)).min(len);
    }
}

/// Whether two trajectories collide (see the module doc for each mode).
pub fn pair_collides(a: &Trajectory, b: &Trajectory, th: &Thresholds, mode: CheckMode) -> bool {
    let dist = th.inter_distance_nu;
    match mode {
        CheckMode::Waypoints => {
            let wb = b.waypoints();
            a.waypoints().iter().any(|p| {
                let lo = wb.partition_point(|q| q.t_s < p.t_s - th.inter_time_s);
                wb[lo..]
                    .iter()
                    .take_while(|q| q.t_s <= p.t_s + th.inter_time_s)
                    .any(|q| (p.position - q.position).norm() < dist)
            })
        }
        CheckMode::Continuous => closest_approach_until_nu(a, b, dist).is_some_and(|d| d < dist),
    }
}

/// The smallest norm of a gap that moves linearly from `r0` to `r1` (two agents that both
/// move linearly over the same interval have such a gap: `r(u) = r0 + (r1 - r0) u`).
pub fn linear_gap_min_nu(r0: &crate::Vector, r1: &crate::Vector) -> f32 {
    let dr = r1 - r0;
    let dd = dr.norm_squared();
    let u = if dd > 0.0 { (-r0.dot(&dr) / dd).clamp(0.0, 1.0) } else { 0.0 };
    (r0 + dr * u).norm()
}

/// The smallest distance between two agents at the same time, over the overlap of their
/// time spans, assuming linear motion between waypoints; `None` if the spans do not overlap.
///
/// # Performance
/// One walk along both time grids (merged), no allocation: `O(n + m)` for `n` and `m`
/// waypoints.
pub fn closest_approach_nu(a: &Trajectory, b: &Trajectory) -> Option<f32> {
    closest_approach_until_nu(a, b, f32::NEG_INFINITY)
}

/// [`closest_approach_nu`], stopping at the first distance below `stop_nu` (then a
/// distance below `stop_nu`, not necessarily the smallest): what a collision check needs.
fn closest_approach_until_nu(a: &Trajectory, b: &Trajectory, stop_nu: f32) -> Option<f32> {
    let (lo, hi) = (a.first().t_s.max(b.first().t_s), a.last().t_s.min(b.last().t_s));
    if lo > hi {
        return None;
    }
    let (wa, wb) = (a.waypoints(), b.waypoints());
    if wa.len() == wb.len() && wa.iter().zip(wb).all(|(p, q)| p.t_s == q.t_s) {
        // One time grid (a planned fleet): the gap moves linearly between shared waypoints.
        let gap = |k: usize| wa[k].position - wb[k].position;
        let mut best = gap(0).norm();
        for k in 1..wa.len() {
            if best < stop_nu {
                break;
            }
            best = best.min(linear_gap_min_nu(&gap(k - 1), &gap(k)));
        }
        return Some(best);
    }
    // Every waypoint time of either strictly inside the overlap, and its ends, in order:
    // the gap moves linearly between two of them.
    let (mut ca, mut cb) = (a.cursor(), b.cursor());
    let mut gap_at = |t: f32| ca.at(t) - cb.at(t);
    let (mut i, mut j) = (wa.partition_point(|w| w.t_s <= lo), wb.partition_point(|w| w.t_s <= lo));
    let (mut t_prev, mut gap_prev) = (lo, gap_at(lo));
    let mut best = gap_prev.norm();
    while t_prev < hi && best >= stop_nu {
        let next_of = |w: &[Waypoint], k: usize| w.get(k).map_or(hi, |p| p.t_s.min(hi));
        let t = next_of(wa, i).min(next_of(wb, j));
        if t > t_prev {
            let gap = gap_at(t);
            best = best.min(linear_gap_min_nu(&gap_prev, &gap));
            (t_prev, gap_prev) = (t, gap);
        }
        while wa.get(i).is_some_and(|p| p.t_s <= t) {
            i += 1;
        }
        while wb.get(j).is_some_and(|p| p.t_s <= t) {
            j += 1;
        }
    }
    Some(best)
}

/// The collision checks of one fleet.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FleetCheck {
    /// Per agent: an environment collision.
    pub env: Vec<bool>,
    /// Per agent: at least one inter-agent collision.
    pub inter: Vec<bool>,
    /// The colliding pairs `(i, k)`, `i < k`, in order.
    pub pairs: Vec<(usize, usize)>,
}

impl FleetCheck {
    /// Whether agent `i` passed both checks.
    pub fn valid(&self, i: usize) -> bool {
        !self.env[i] && !self.inter[i]
    }

    /// Whether every agent passed both checks.
    pub fn all_valid(&self) -> bool {
        (0..self.env.len()).all(|i| self.valid(i))
    }
}

/// Runs the environment and inter-agent checks on every agent of `fleet`.
pub fn check_fleet(fleet: &Fleet, sdf: &ExactSdf, bounds: &Bounds, th: &Thresholds, mode: CheckMode) -> FleetCheck {
    check_fleet_of(fleet, &vec![true; fleet.len()], sdf, bounds, th, mode)
}

/// [`check_fleet`] for the agents whose `checked` flag is set (one flag per agent): their
/// environment checks, and every pair with at least one of them. The others are only
/// obstacles: their own environment is not checked (reported as no collision) and pairs
/// of two of them are not looked at — what a refinement that moves only the checked
/// agents can change. Flags beyond the fleet are ignored, missing ones read as unset.
pub fn check_fleet_of(
    fleet: &Fleet,
    checked: &[bool],
    sdf: &ExactSdf,
    bounds: &Bounds,
    th: &Thresholds,
    mode: CheckMode,
) -> FleetCheck {
    let slack_s = match mode {
        CheckMode::Waypoints => th.inter_time_s,
        CheckMode::Continuous => 0.0,
    };
    let agents: Vec<[&Trajectory; 1]> = fleet.trajectories.iter().map(|tr| [tr]).collect();
    let candidates = crate::broad_phase::agent_pairs_of(&agents, checked, th.inter_distance_nu, slack_s);
    check_fleet_among(fleet, checked, &candidates, sdf, bounds, th, mode)
}

/// [`check_fleet_of`] with the pairs to look at given: `candidates` (`(i, k)`, `i < k`,
/// ascending) must hold every pair of the fleet that comes closer than the inter-agent
/// distance (a broad phase the caller has already run, e.g. on a common time grid); the
/// result is then [`check_fleet_of`]'s. Pairs outside the fleet are ignored.
pub fn check_fleet_among(
    fleet: &Fleet,
    checked: &[bool],
    candidates: &[(usize, usize)],
    sdf: &ExactSdf,
    bounds: &Bounds,
    th: &Thresholds,
    mode: CheckMode,
) -> FleetCheck {
    let t = &fleet.trajectories;
    let is_checked = |i: usize| crate::broad_phase::is_wanted(checked, i);
    let env = t
        .iter()
        .enumerate()
        .map(|(i, tr)| is_checked(i) && env_collides(tr, sdf, bounds, th.safety_distance_nu, mode))
        .collect();
    let mut inter = vec![false; t.len()];
    let mut pairs = Vec::new();
    let wanted = |&&(i, k): &&(usize, usize)| i < k && k < t.len() && (is_checked(i) || is_checked(k));
    for &(i, k) in candidates.iter().filter(wanted) {
        if pair_collides(&t[i], &t[k], th, mode) {
            inter[i] = true;
            inter[k] = true;
            pairs.push((i, k));
        }
    }
    FleetCheck { env, inter, pairs }
}

/// The paper's metrics over a set of fleets.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// How the checks were made.
    pub mode: CheckMode,
    /// Trajectories counted.
    pub trajectories: usize,
    /// Environment collision rate.
    pub ecr: f64,
    /// Inter-agent collision rate (per trajectory).
    pub icr: f64,
    /// Colliding pairs over all fleets.
    pub colliding_pairs: usize,
    /// Mean travel distance (nu).
    pub td_nu: f64,
    /// Mean calculation time (s), if the caller measured one.
    pub ct_s: Option<f64>,
    /// How hard the trajectories are to fly (absent in older reports: zeros).
    #[serde(default)]
    pub flyability: Flyability,
}

/// What flying a set of trajectories from rest asks of a flier (see the module doc).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Flyability {
    /// Median over the trajectories of each one's largest corner acceleration (nu/s²).
    pub max_acceleration_p50_nu_per_s2: f64,
    /// The largest corner acceleration of any trajectory (nu/s²).
    pub max_acceleration_worst_nu_per_s2: f64,
    /// The largest corner cut of any trajectory (nu).
    pub max_corner_cut_worst_nu: f64,
    /// Mean over the trajectories of their RMS jerk (nu/s³): the smoothness figure.
    pub rms_jerk_mean_nu_per_s3: f64,
}

impl Flyability {
    /// The figures of `trajectories`, each flown from rest.
    pub fn of<'a>(trajectories: impl IntoIterator<Item = &'a Trajectory>) -> Self {
        let profiles: Vec<Profile> = trajectories.into_iter().map(|t| profile(t, Vector::zeros())).collect();
        let accelerations: Vec<f64> = profiles.iter().map(|p| f64::from(p.max_acceleration_nu_per_s2)).collect();
        let worst = |f: fn(&Profile) -> f32| profiles.iter().map(|p| f64::from(f(p))).fold(0.0, f64::max);
        let jerk: f64 = profiles.iter().map(|p| f64::from(p.rms_jerk_nu_per_s3)).sum();
        Self {
            max_acceleration_p50_nu_per_s2: Spread::of(&accelerations).map_or(0.0, |s| s.p50),
            max_acceleration_worst_nu_per_s2: worst(|p| p.max_acceleration_nu_per_s2),
            max_corner_cut_worst_nu: worst(|p| p.max_corner_cut_nu),
            rms_jerk_mean_nu_per_s3: if profiles.is_empty() { 0.0 } else { jerk / profiles.len() as f64 },
        }
    }
}

/// Computes [`Metrics`] over `fleets` (in parallel); `ct_s` is passed through.
pub fn evaluate(
    fleets: &[Fleet],
    sdf: &ExactSdf,
    bounds: &Bounds,
    th: &Thresholds,
    mode: CheckMode,
    ct_s: Option<f64>,
) -> Metrics {
    let checks: Vec<FleetCheck> = fleets.par_iter().map(|f| check_fleet(f, sdf, bounds, th, mode)).collect();
    let trajectories: usize = fleets.iter().map(Fleet::len).sum();
    let count = |pick: &dyn Fn(&FleetCheck) -> usize| checks.iter().map(pick).sum::<usize>();
    let env = count(&|c| c.env.iter().filter(|&&x| x).count());
    let inter = count(&|c| c.inter.iter().filter(|&&x| x).count());
    let length: f64 = fleets.iter().flat_map(|f| &f.trajectories).map(|t| f64::from(t.length_nu())).sum();
    let rate = |n: usize| {
        if trajectories == 0 { 0.0 } else { n as f64 / trajectories as f64 }
    };
    Metrics {
        mode,
        trajectories,
        ecr: rate(env),
        icr: rate(inter),
        colliding_pairs: count(&|c| c.pairs.len()),
        td_nu: if trajectories == 0 { 0.0 } else { length / trajectories as f64 },
        ct_s,
        flyability: Flyability::of(fleets.iter().flat_map(|f| &f.trajectories)),
    }
}
