//! The broad phase of the pair checks: which pairs of moving agents can come within a
//! distance of each other, found without looking at every pair.
//!
//! Motions are cut into time windows; in each window an agent's motion lies in a box (its
//! positions at the window's ends and its waypoints inside). Two agents can come within
//! `reach` of each other at some time only if, in the window holding that time, their
//! boxes grown by `reach / 2` overlap: a conservative test, so a check that looks only at
//! the pairs it returns finds every pair an all-pairs check finds. Overlaps are found by
//! sorting the boxes along `x` and sweeping (sweep and prune), `O(n log n)` per window plus
//! the pairs that overlap along `x`.
//!
//! # Performance
//! For `n` agents in `w` windows: `O(w · n log n)` plus the overlaps, against `n² / 2`
//! pair checks; a quiet fleet spread over the scene costs little more than the sort.

use crate::trajectory::Trajectory;
use crate::{Bounds, Point};

/// How pair checks find their pairs: the broad phase, or every pair (the baseline the
/// benchmarks compare against; both give the same checks, only the time differs).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub enum PairSearch {
    /// [`agent_pairs`] and [`overlapping_pairs`].
    #[default]
    BroadPhase,
    /// Every pair.
    AllPairs,
}

impl PairSearch {
    /// [`agent_pairs`], or every pair of agents.
    pub fn agent_pairs<'a, M: AsRef<[&'a Trajectory]>>(
        self,
        agents: &[M],
        reach_nu: f32,
        slack_s: f32,
    ) -> Vec<(usize, usize)> {
        match self {
            Self::BroadPhase => agent_pairs(agents, reach_nu, slack_s),
            Self::AllPairs => all_pairs(&(0..agents.len()).collect::<Vec<_>>()),
        }
    }

    /// [`agent_pairs_of`], or every pair of agents with a `wanted` one.
    pub fn agent_pairs_of<'a, M: AsRef<[&'a Trajectory]>>(
        self,
        agents: &[M],
        wanted: &[bool],
        reach_nu: f32,
        slack_s: f32,
    ) -> Vec<(usize, usize)> {
        match self {
            Self::BroadPhase => agent_pairs_of(agents, wanted, reach_nu, slack_s),
            Self::AllPairs => {
                let mut pairs = all_pairs(&(0..agents.len()).collect::<Vec<_>>());
                pairs.retain(|&(i, k)| is_wanted(wanted, i) || is_wanted(wanted, k));
                pairs
            }
        }
    }
}

/// Whether agent `i`'s flag in `flags` (one per agent, as the `_of` searches take them) is
/// set; a missing flag is not.
pub fn is_wanted(flags: &[bool], i: usize) -> bool {
    flags.get(i).copied().unwrap_or(false)
}

/// Every pair `(i, k)`, `i < k`, of `ids` (ascending).
fn all_pairs(ids: &[usize]) -> Vec<(usize, usize)> {
    ids.iter().enumerate().flat_map(|(n, &i)| ids[n + 1..].iter().map(move |&k| (i, k))).collect()
}

/// The pairs `(i, k)`, `i < k`, whose boxes overlap (closed boxes: touching counts), in
/// ascending order. `None` is a box that overlaps nothing (an agent absent from a window).
pub fn overlapping_pairs(boxes: &[Option<Bounds>]) -> Vec<(usize, usize)> {
    let sorted = SortedBoxes::new(boxes.iter().enumerate().filter_map(|(i, b)| Some((i, (*b)?))));
    let mut pairs: Vec<(usize, usize)> = sorted.pairs_of(&SortedBoxes::default()).collect();
    pairs.sort_unstable();
    pairs
}

/// Boxes with ids, sorted along `x` for sweep and prune: built once for boxes that stay
/// (agents that do not move), then swept against others as often as those change.
#[derive(Clone, Debug, Default)]
pub struct SortedBoxes {
    /// `(id, box)`, ascending by the box's `min.x`.
    order: Vec<(usize, Bounds)>,
}

impl SortedBoxes {
    /// `boxes` (`(id, box)`) sorted.
    pub fn new(boxes: impl IntoIterator<Item = (usize, Bounds)>) -> Self {
        let mut order: Vec<(usize, Bounds)> = boxes.into_iter().collect();
        order.sort_by(|(_, a), (_, b)| a.min.x.total_cmp(&b.min.x));
        Self { order }
    }

    /// The pairs of ids of two of these boxes that overlap, each once, in no set order.
    pub fn pairs_within(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        self.order.iter().enumerate().flat_map(move |(n, (i, bi))| {
            let later = self.order[n + 1..].iter().take_while(|(_, bk)| bk.min.x <= bi.max.x);
            later.filter(|(_, bk)| overlap_yz(bi, bk)).map(move |(k, _)| (*i, *k))
        })
    }

    /// The pairs `(id here, id there)` of a box here and a box of `other` that overlap,
    /// each once, in no set order: the two sorted lists swept together, so pairs within
    /// one list are never looked at.
    pub fn pairs_with<'a>(&'a self, other: &'a SortedBoxes) -> impl Iterator<Item = (usize, usize)> + 'a {
        // Each pair is found from the box with the smaller `min.x` (ties: from this list's).
        let from_here = self.order.iter().flat_map(move |(i, bi)| {
            let start = other.order.partition_point(|(_, b)| b.min.x < bi.min.x);
            let near = other.order[start..].iter().take_while(|(_, b)| b.min.x <= bi.max.x);
            near.filter(|(_, b)| overlap_yz(bi, b)).map(move |(k, _)| (*i, *k))
        });
        let from_there = other.order.iter().flat_map(move |(k, bk)| {
            let start = self.order.partition_point(|(_, b)| b.min.x <= bk.min.x);
            let near = self.order[start..].iter().take_while(|(_, b)| b.min.x <= bk.max.x);
            near.filter(|(_, b)| overlap_yz(bk, b)).map(move |(i, _)| (*i, *k))
        });
        from_here.chain(from_there)
    }

    /// The pairs `(i, k)`, `i < k`, of overlapping boxes with at least one box here: the
    /// pairs within these boxes and those with a box of `others`, each once, in no set order.
    pub fn pairs_of<'a>(&'a self, others: &'a SortedBoxes) -> impl Iterator<Item = (usize, usize)> + 'a {
        self.pairs_within().chain(self.pairs_with(others)).map(|(i, k)| (i.min(k), i.max(k)))
    }
}

/// Whether two boxes overlap along `y` and `z` (closed: touching counts).
fn overlap_yz(a: &Bounds, b: &Bounds) -> bool {
    (1..3).all(|axis| a.min[axis] <= b.max[axis] && b.min[axis] <= a.max[axis])
}

/// The box of `points`, grown by `margin_nu` (`None` for no points).
pub fn box_of(points: impl IntoIterator<Item = Point>, margin_nu: f32) -> Option<Bounds> {
    let mut it = points.into_iter();
    let first = it.next()?;
    let b = it.fold(Bounds::new(first, first), |b, p| Bounds::new(b.min.inf(&p), b.max.sup(&p)));
    Some(b.grown(margin_nu))
}

/// How many windows the span of a set of motions is cut into.
pub const WINDOWS: usize = 32;

/// The pairs `(i, k)`, `i < k`, ascending, of agents that may come within `reach_nu` of
/// each other: agent `i` moves along every trajectory of `agents[i]` (several when its
/// motion is not yet decided, e.g. a candidate and its fallback), and times may be
/// compared up to `slack_s` apart (a check with a time tolerance). Every pair of
/// trajectories of two agents closer than `reach_nu` at times at most `slack_s` apart is
/// in the result.
pub fn agent_pairs<'a, M: AsRef<[&'a Trajectory]>>(agents: &[M], reach_nu: f32, slack_s: f32) -> Vec<(usize, usize)> {
    agent_pairs_of(agents, &vec![true; agents.len()], reach_nu, slack_s)
}

/// [`agent_pairs`] of the pairs with at least one agent whose `wanted` flag is set (one flag
/// per agent; a missing one reads as unset): pairs of two others are never looked at.
pub fn agent_pairs_of<'a, M: AsRef<[&'a Trajectory]>>(
    agents: &[M],
    wanted: &[bool],
    reach_nu: f32,
    slack_s: f32,
) -> Vec<(usize, usize)> {
    let spans = agents.iter().flat_map(|m| m.as_ref()).map(|t| (t.first().t_s, t.last().t_s));
    let Some((lo, hi)) = spans.reduce(|(a, b), (c, d)| (a.min(c), b.max(d))) else {
        return Vec::new();
    };
    let window_s = ((hi - lo) / WINDOWS as f32).max(f32::EPSILON);
    let mut pairs = Vec::new();
    for w in 0..WINDOWS {
        let (w0, w1) = (lo + window_s * w as f32 - slack_s, lo + window_s * (w + 1) as f32 + slack_s);
        let boxes = agents.iter().enumerate().filter_map(|(i, motions)| {
            Some((i, box_of(motions.as_ref().iter().flat_map(|t| positions_in(t, w0, w1)), reach_nu / 2.0)?))
        });
        let (mine, others): (Vec<_>, Vec<_>) = boxes.partition(|(i, _)| is_wanted(wanted, *i));
        pairs.extend(SortedBoxes::new(mine).pairs_of(&SortedBoxes::new(others)));
    }
    pairs.sort_unstable();
    pairs.dedup();
    pairs
}

/// The positions `t` takes in `[w0, w1]` that bound its motion there: at the window's ends
/// (clamped to its span) and at its waypoints inside. None when `t` is not in the window.
/// (No allocation: the fleet checks run this for every agent and window at every step.)
fn positions_in(t: &Trajectory, w0: f32, w1: f32) -> impl Iterator<Item = Point> + '_ {
    let (a, b) = (w0.max(t.first().t_s), w1.min(t.last().t_s));
    let inside = (a <= b).then(|| {
        let w = t.waypoints();
        let between = w[w.partition_point(|p| p.t_s <= a)..].iter().take_while(move |p| p.t_s < b);
        [t.position_at(a), t.position_at(b)].into_iter().chain(between.map(|p| p.position))
    });
    inside.into_iter().flatten()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trajectory::Waypoint;
    use rand::{Rng, SeedableRng};

    fn line(t0: f32, t1: f32, a: [f32; 3], b: [f32; 3]) -> Trajectory {
        let w = |t_s: f32, p: [f32; 3]| Waypoint { t_s, position: Point::from(p) };
        Trajectory::new(vec![w(t0, a), w(t1, b)]).expect("line")
    }

    #[test]
    fn boxes_that_touch_overlap_and_apart_ones_do_not() {
        let unit = |x: f32| Some(Bounds::new(Point::new(x, 0.0, 0.0), Point::new(x + 1.0, 1.0, 1.0)));
        assert_eq!(overlapping_pairs(&[unit(0.0), unit(1.0), unit(2.5), None]), vec![(0, 1)]);
        let high = Some(Bounds::new(Point::new(0.5, 0.0, 5.0), Point::new(0.7, 1.0, 6.0)));
        assert!(overlapping_pairs(&[unit(0.0), high]).is_empty(), "overlap along x only is no overlap");
    }

    /// Two sorted lists swept together find exactly the overlapping pairs across them, each
    /// once (against every pair of random boxes, some with equal `min.x`).
    #[test]
    fn pairs_across_two_lists_are_the_overlapping_ones_each_once() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        for _ in 0..50 {
            let n = rng.gen_range(0..60);
            let boxes: Vec<Bounds> = (0..n)
                .map(|_| {
                    let min = Point::new(
                        (rng.gen_range(0..20) as f32) / 10.0,
                        rng.gen_range(0.0..2.0),
                        rng.gen_range(0.0..1.0),
                    );
                    let size = [rng.gen_range(0.0..0.4), rng.gen_range(0.0..0.4), rng.gen_range(0.0..0.4)];
                    Bounds::new(min, min + crate::Vector::from(size))
                })
                .collect();
            let here: Vec<bool> = (0..n).map(|_| rng.gen_bool(0.3)).collect();
            let list = |side: bool| SortedBoxes::new((0..n).filter(|&i| here[i] == side).map(|i| (i, boxes[i])));
            let (a, b) = (list(true), list(false));
            let mut across: Vec<(usize, usize)> = a.pairs_with(&b).collect();
            across.sort_unstable();
            let overlap = |i: usize, k: usize| {
                let (bi, bk) = (&boxes[i], &boxes[k]);
                bi.min.x <= bk.max.x && bk.min.x <= bi.max.x && overlap_yz(bi, bk)
            };
            let expected: Vec<(usize, usize)> = (0..n)
                .filter(|&i| here[i])
                .flat_map(|i| (0..n).filter(|&k| !here[k]).map(move |k| (i, k)))
                .filter(|&(i, k)| overlap(i, k))
                .collect();
            assert_eq!(across, expected);
            // With the pairs within each list: the pairs of all boxes, as `overlapping_pairs` gives them.
            let mut all: Vec<(usize, usize)> = across
                .into_iter()
                .chain(a.pairs_within())
                .chain(b.pairs_within())
                .map(|(i, k)| (i.min(k), i.max(k)))
                .collect();
            all.sort_unstable();
            let every: Vec<(usize, usize)> =
                (0..n).flat_map(|i| (i + 1..n).map(move |k| (i, k))).filter(|&(i, k)| overlap(i, k)).collect();
            assert_eq!(all, every);
            assert_eq!(overlapping_pairs(&boxes.iter().copied().map(Some).collect::<Vec<_>>()), every);
        }
    }

    #[test]
    fn two_agents_that_cross_at_different_times_are_no_pair() {
        // Both pass the origin, 10 s apart: their whole-motion boxes overlap, their
        // windowed boxes do not.
        let a = line(0.0, 20.0, [-1.0, 0.0, 0.5], [1.0, 0.0, 0.5]);
        let b = line(0.0, 20.0, [0.0, -1.0, 0.5], [0.0, 1.0, 0.5]);
        let b_late = line(10.0, 30.0, [0.0, -1.0, 0.5], [0.0, 1.0, 0.5]);
        assert_eq!(agent_pairs(&[vec![&a], vec![&b]], 0.05, 0.0), vec![(0, 1)]);
        assert!(agent_pairs(&[vec![&a], vec![&b_late]], 0.05, 0.0).is_empty());
        assert_eq!(agent_pairs(&[vec![&a], vec![&b_late]], 0.05, 10.0), vec![(0, 1)], "within the time slack");
    }

    /// Against every pair: every pair of random motions that comes within reach is found.
    #[test]
    fn no_close_pair_is_missed() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for _ in 0..20 {
            let n = rng.gen_range(2..40);
            let p = |rng: &mut rand_chacha::ChaCha8Rng| {
                [rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0), rng.gen_range(0.0..1.0)]
            };
            let trajectories: Vec<Trajectory> = (0..n)
                .map(|_| {
                    let pts = [p(&mut rng), p(&mut rng), p(&mut rng)];
                    let t0 = rng.gen_range(0.0..5.0);
                    let times = [t0, t0 + rng.gen_range(0.1..5.0), t0 + rng.gen_range(5.1..10.0)];
                    let w = times.iter().zip(pts).map(|(&t_s, q)| Waypoint { t_s, position: Point::from(q) }).collect();
                    Trajectory::new(w).expect("trajectory")
                })
                .collect();
            let reach = 0.3;
            let agents: Vec<Vec<&Trajectory>> = trajectories.iter().map(|t| vec![t]).collect();
            let found = agent_pairs(&agents, reach, 0.0);
            // Of some agents: the pairs with one of them, and only those.
            let wanted: Vec<bool> = (0..n).map(|_| rng.gen_bool(0.3)).collect();
            let mut of_some = found.clone();
            of_some.retain(|&(i, k)| wanted[i] || wanted[k]);
            assert_eq!(agent_pairs_of(&agents, &wanted, reach, 0.0), of_some);
            for i in 0..n {
                for k in i + 1..n {
                    let close = crate::metrics::closest_approach_nu(&trajectories[i], &trajectories[k])
                        .is_some_and(|d| d < reach);
                    assert!(!close || found.binary_search(&(i, k)).is_ok(), "missed ({i}, {k})");
                }
            }
        }
    }
}
