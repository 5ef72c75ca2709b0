//! Which agents the network sees at once when a group of a round is larger than the model
//! plans ([`network_batches`]).
//!
//! A round's group ([`crate::planner::Grouping`]) can outgrow the model's `n_max`: a
//! take-off burst of 256 drones links most of them into one cluster, and a cluster's fixed
//! neighbours count too. Rather than leaving such a group to the optimizer alone, the
//! network runs on batches of at most `n_max` agents: the agents it is to move (the
//! *targets*), split in space into parts, each part with the agents nearest to it as
//! context. The network's output is taken for a part's targets only; the context's is
//! thrown away. The optimizer and the gate still see the whole group and the whole fleet.

use ntm_common::{Fleet, Point, Trajectory, Vector};

/// One call of the network: the agents it is given and those whose output is taken.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NetworkBatch {
    /// Indices into the group's fleet, ascending: the network's input, in this order.
    pub members: Vec<usize>,
    /// Per member: its output is taken (a target of this batch); else it is context.
    pub takes: Vec<bool>,
}

/// The network's batches for a group (`fleet`, one trajectory per member, all on one time
/// grid) whose members `targets[i]` are to be moved by the network, when it plans at most
/// `batch` agents at once.
///
/// # Behaviour
/// - No target: no batch (the network has nothing to do).
/// - The group fits (`fleet` has at most `batch` agents): one batch of every member, in
///   order, the network's input as if there were no batching.
/// - Else the targets are split in space (halved at the median of their mean positions,
///   along the axis they spread most on, until a part has at most `batch / 2`), and each
///   part is a batch with the `batch − part` other members nearest to it as context (the
///   closest approach at equal times of any of its targets; ties by index). Every target
///   is taken from exactly one batch. The same inputs give the same batches.
///
/// # Performance
/// Nearness costs `targets × members × waypoints` distance evaluations.
pub fn network_batches(fleet: &Fleet, targets: &[bool], batch: usize) -> Vec<NetworkBatch> {
    let n = fleet.trajectories.len();
    let wanted: Vec<usize> = (0..n).filter(|&i| targets[i]).collect();
    if wanted.is_empty() {
        return Vec::new();
    }
    if n <= batch {
        return vec![NetworkBatch { members: (0..n).collect(), takes: targets.to_vec() }];
    }
    let centres: Vec<Point> = fleet.trajectories.iter().map(mean_position).collect();
    let mut parts = Vec::new();
    split(wanted, &centres, (batch / 2).max(1), &mut parts);
    parts
        .into_iter()
        .map(|part| {
            let context = nearest_others(fleet, &part, batch.saturating_sub(part.len()));
            let mut members: Vec<(usize, bool)> =
                part.iter().map(|&i| (i, true)).chain(context.into_iter().map(|i| (i, false))).collect();
            members.sort_unstable();
            NetworkBatch {
                members: members.iter().map(|m| m.0).collect(),
                takes: members.iter().map(|m| m.1).collect(),
            }
        })
        .collect()
}

/// Halves `part` (indices, each with its mean position in `centres`) at the median along
/// the axis of the widest spread until each piece has at most `most`, into `out`.
fn split(mut part: Vec<usize>, centres: &[Point], most: usize, out: &mut Vec<Vec<usize>>) {
    if part.len() <= most {
        part.sort_unstable();
        out.push(part);
        return;
    }
    let spread = |axis: usize| {
        let (lo, hi) = part.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &i| {
            (lo.min(centres[i][axis]), hi.max(centres[i][axis]))
        });
        hi - lo
    };
    let axis = (0..3).max_by(|&a, &b| spread(a).total_cmp(&spread(b))).unwrap_or(0);
    part.sort_unstable_by(|&a, &b| centres[a][axis].total_cmp(&centres[b][axis]).then(a.cmp(&b)));
    let upper = part.split_off(part.len() / 2);
    split(part, centres, most, out);
    split(upper, centres, most, out);
}

/// The `count` members of `fleet` outside `part` whose closest approach to one of
/// `part`'s agents at equal waypoints is smallest (ties by index), ascending by index.
fn nearest_others(fleet: &Fleet, part: &[usize], count: usize) -> Vec<usize> {
    let mut in_part = vec![false; fleet.trajectories.len()];
    for &i in part {
        in_part[i] = true;
    }
    let mut others: Vec<(f32, usize)> = (0..fleet.trajectories.len())
        .filter(|&j| !in_part[j])
        .map(|j| {
            let d2 = part
                .iter()
                .map(|&i| closest_squared_nu2(&fleet.trajectories[i], &fleet.trajectories[j]))
                .fold(f32::INFINITY, f32::min);
            (d2, j)
        })
        .collect();
    let count = count.min(others.len());
    if count < others.len() {
        others.select_nth_unstable_by(count, |a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        others.truncate(count);
    }
    let mut chosen: Vec<usize> = others.into_iter().map(|o| o.1).collect();
    chosen.sort_unstable();
    chosen
}

/// The smallest squared distance (nu²) between `a` and `b` at the same waypoint index.
fn closest_squared_nu2(a: &Trajectory, b: &Trajectory) -> f32 {
    a.waypoints()
        .iter()
        .zip(b.waypoints())
        .map(|(p, q)| (p.position - q.position).norm_squared())
        .fold(f32::INFINITY, f32::min)
}

/// The mean of a trajectory's waypoint positions (nu).
fn mean_position(t: &Trajectory) -> Point {
    let sum = t.waypoints().iter().fold(Vector::zeros(), |s, w| s + w.position.coords);
    Point::from(sum / t.waypoints().len() as f32)
}
