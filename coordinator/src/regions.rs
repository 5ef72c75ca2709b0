//! Several coordinators for one sky (WIRE.md, *Regions*): the scene's flyable volume is cut
//! into slabs along x, one region per coordinator (each with its own election), and each
//! region's coordinator plans only the agents it owns.
//!
//! # Why cross-border motions stay clear
//! Two agents of different regions can come within the inter-agent distance `d` of each
//! other only if one of them comes within `d / 2` of the other's region (the segment
//! between them crosses the border; the nearer one is within half of it), so a motion that
//! comes within [`Regions::reach_nu`] (= `d`, twice what is needed) of another region is
//! flown only once that region's coordinator approved it: the approver checks it against
//! everything it answers for (its own agents' committed and prior motions, what it
//! approved for others, and — when it has priority, the lower region — its own motions
//! waiting for approval), keeps it as a constraint of its rounds from then on, and drops
//! any plan of its own round in flight that would conflict with it ([`Grants`]). Every
//! close pair across a border is thus checked by one coordinator that knows both motions.
//!
//! # Handover
//! An agent whose committed position lies [`Regions::reach_nu`] inside another region is
//! handed to that region's coordinator, which has mirrored its plans all along (every
//! coordinator records every plan it hears, [`crate::fleet::FleetState::on_heard_plan`])
//! and numbers its plans on from the last `seq`, with at least that plan's term, so that the
//! agent follows them. Until the new owner's plans are heard, the old owner keeps the
//! agent's motion as a constraint (its mirror).

use std::time::Instant;

use ntm_common::metrics::{CheckMode, pair_collides};
use ntm_common::{Bounds, Point, TimedTrajectory, Trajectory};
use ntm_wire::{Id, MAX_REGIONS};

use crate::planner::Planner;

/// Which region of how many a coordinator owns (`--regions`, `--region`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RegionSplit {
    /// Regions the sky is cut into: 2 to [`MAX_REGIONS`].
    pub count: u32,
    /// This coordinator's: below `count`.
    pub index: u32,
}

impl RegionSplit {
    /// `index` of `count`, if that is a split: `count` in 2..=[`MAX_REGIONS`], `index` below it.
    pub fn new(count: u32, index: u32) -> Option<Self> {
        ((2..=MAX_REGIONS).contains(&count) && index < count).then_some(Self { count, index })
    }
}

/// The regions' geometry: equal slabs along x of the scene's flyable volume, region 0 at
/// the lowest x.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Regions {
    /// The split.
    pub split: RegionSplit,
    /// Lowest x of the flyable volume (nu).
    x_min_nu: f32,
    /// Width of one slab along x (nu).
    width_nu: f32,
    /// How near another region a motion may come without asking it (nu): the gate's
    /// inter-agent distance.
    pub reach_nu: f32,
}

impl Regions {
    /// The slabs of `split` over `bounds`; `inter_distance_nu` is the gate's.
    pub fn new(split: RegionSplit, bounds: &Bounds, inter_distance_nu: f32) -> Self {
        let width_nu = (bounds.max.x - bounds.min.x) / split.count as f32;
        Self { split, x_min_nu: bounds.min.x, width_nu, reach_nu: inter_distance_nu }
    }

    /// This coordinator's region.
    pub fn mine(&self) -> u32 {
        self.split.index
    }

    /// The region `x_nu` lies in (beyond the volume: the outermost).
    fn at_x(&self, x_nu: f32) -> u32 {
        let k = ((x_nu - self.x_min_nu) / self.width_nu).floor();
        k.clamp(0.0, (self.split.count - 1) as f32) as u32
    }

    /// The region `p` lies in.
    pub fn of(&self, p: &Point) -> u32 {
        self.at_x(p.x)
    }

    /// How far `p` lies inside region `k` (nu; negative outside it).
    pub fn depth_in(&self, p: &Point, k: u32) -> f32 {
        let lo = self.x_min_nu + k as f32 * self.width_nu;
        // The outermost slabs reach to infinity: nothing lies beyond them.
        let below = if k == 0 { f32::INFINITY } else { p.x - lo };
        let above = if k + 1 == self.split.count { f32::INFINITY } else { lo + self.width_nu - p.x };
        below.min(above)
    }

    /// The other regions `motion` comes within [`Regions::reach_nu`] of, sorted (its
    /// segments are straight: the x range of each, widened by the reach, is exact).
    pub fn asked_by(&self, motion: &Trajectory) -> Vec<u32> {
        let mut near = vec![false; self.split.count as usize];
        for w in motion.waypoints().windows(2) {
            let (a, b) = (w[0].position.x, w[1].position.x);
            for k in self.at_x(a.min(b) - self.reach_nu)..=self.at_x(a.max(b) + self.reach_nu) {
                near[k as usize] = true;
            }
        }
        near[self.mine() as usize] = false;
        (0..self.split.count).filter(|&k| near[k as usize]).collect()
    }
}

/// Most motions a coordinator keeps approved for other regions: beyond, it approves
/// nothing more until some have been superseded (a flood of requests cannot grow it).
pub const MAX_GRANTS: usize = 4096;

/// A motion approved for another region's agent.
#[derive(Clone, Debug)]
pub struct Grant {
    /// The agent.
    pub agent: Id,
    /// The motion (mission clock).
    pub motion: TimedTrajectory,
    /// When it was approved (wall): a plan of the agent heard after it, and answered,
    /// supersedes it.
    pub at: Instant,
}

/// The motions this coordinator approved for other regions' agents: constraints of its
/// rounds and of its later approvals until the agent's owner is heard planning it anew.
#[derive(Debug, Default)]
pub struct Grants {
    /// Oldest first.
    pub list: Vec<Grant>,
}

impl Grants {
    /// Keeps only the grants that `superseded` (agent, approval time) does not say are.
    pub fn expire(&mut self, superseded: impl Fn(&Id, Instant) -> bool) {
        self.list.retain(|g| !superseded(&g.agent, g.at));
    }

    /// Motions granted to agents other than `agent`.
    pub fn others<'a>(&'a self, agent: &'a Id) -> impl Iterator<Item = &'a TimedTrajectory> + 'a {
        self.list.iter().filter(move |g| &g.agent != agent).map(|g| &g.motion)
    }
}

/// Whether `motion` keeps the gate's inter-agent distance from each of `others` from its
/// start on (a motion that starts later is taken to wait at its first position; every
/// motion stays at its last position after it ends).
pub fn clear_of<'a>(
    planner: &Planner,
    motion: &TimedTrajectory,
    others: impl IntoIterator<Item = &'a TimedTrajectory>,
) -> bool {
    let th = planner.gate_thresholds();
    let t0_s = motion.start_s();
    others.into_iter().all(|other| {
        let until_s = motion.end_s().max(other.end_s()).max(t0_s) + 1.0;
        let (a, b) = (motion.remainder(t0_s, until_s), other.remainder(t0_s, until_s));
        // The broad phase first: most pairs are far apart.
        !boxes_touch(&a, &b, th.inter_distance_nu) || !pair_collides(&a, &b, th, CheckMode::Continuous)
    })
}

/// Whether the boxes around `a` and `b` come within `d` of each other.
fn boxes_touch(a: &Trajectory, b: &Trajectory, d: f32) -> bool {
    let bounds = |t: &Trajectory| {
        let mut lo = t.first().position;
        let mut hi = lo;
        for w in t.waypoints() {
            lo = lo.inf(&w.position);
            hi = hi.sup(&w.position);
        }
        (lo, hi)
    };
    let ((alo, ahi), (blo, bhi)) = (bounds(a), bounds(b));
    (0..3).all(|k| alo[k] - d <= bhi[k] && blo[k] - d <= ahi[k])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn regions(count: u32, index: u32) -> Regions {
        let bounds = Bounds { min: Point::new(-1.0, -1.0, 0.0), max: Point::new(1.0, 1.0, 1.0) };
        Regions::new(RegionSplit::new(count, index).expect("split"), &bounds, 0.1)
    }

    fn line(x0: f32, x1: f32) -> Trajectory {
        Trajectory::line(Point::new(x0, 0.0, 0.5), Point::new(x1, 0.0, 0.5), 2, 4.0).expect("line")
    }

    #[test]
    fn splits_are_two_to_the_limit_with_an_index_below_the_count() {
        assert!(RegionSplit::new(1, 0).is_none());
        assert!(RegionSplit::new(2, 2).is_none());
        assert!(RegionSplit::new(MAX_REGIONS + 1, 0).is_none());
        assert!(RegionSplit::new(MAX_REGIONS, MAX_REGIONS - 1).is_some());
    }

    #[test]
    fn slabs_along_x_with_known_borders() {
        let r = regions(4, 1); // borders at x = -0.5, 0, 0.5
        assert_eq!(r.of(&Point::new(-0.9, 0.0, 0.5)), 0);
        assert_eq!(r.of(&Point::new(-0.5, 0.0, 0.5)), 1);
        assert_eq!(r.of(&Point::new(0.99, 0.0, 0.5)), 3);
        assert_eq!(r.of(&Point::new(7.0, 0.0, 0.5)), 3);
        assert!((r.depth_in(&Point::new(-0.2, 0.0, 0.5), 1) - 0.2).abs() < 1e-6);
        assert!((r.depth_in(&Point::new(-0.45, 0.0, 0.5), 1) - 0.05).abs() < 1e-6);
        assert!(r.depth_in(&Point::new(0.2, 0.0, 0.5), 1) < 0.0);
        assert!((r.depth_in(&Point::new(-5.0, 0.0, 0.5), 0) - 4.5).abs() < 1e-6, "the first slab has no lower border");
    }

    #[test]
    fn a_motion_asks_every_region_it_comes_within_reach_of() {
        let r = regions(4, 1);
        assert_eq!(r.asked_by(&line(-0.4, -0.11)), Vec::<u32>::new(), "inside, farther than the reach");
        assert_eq!(r.asked_by(&line(-0.4, -0.05)), vec![2], "within 0.1 of x = 0");
        assert_eq!(r.asked_by(&line(-0.45, -0.15)), vec![0]);
        assert_eq!(r.asked_by(&line(-0.9, 0.7)), vec![0, 2, 3], "across three borders");
        assert_eq!(regions(4, 3).asked_by(&line(0.9, 0.95)), Vec::<u32>::new());
    }
}
