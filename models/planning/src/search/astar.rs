//! Single-agent A* on the 26-connected occupancy grid with Euclidean move costs, then
//! shortcutting against the exact SDF and resampling into a trajectory.
//!
//! The heuristic is the 3D octile distance — the exact cost in an empty 26-connected
//! grid — so it is admissible and consistent, and A* returns an optimal grid path.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use ntm_common::metrics::segment_collides;
use ntm_common::trajectory::TrajectoryError;
use ntm_common::{ExactSdf, Point, Trajectory};

use super::SearchError;
use crate::grid::{Cell, OccupancyGrid};

/// 3D octile distance between integer cell coordinates (cells).
pub fn octile(a: [i32; 3], b: [i32; 3]) -> f32 {
    let mut d = [(a[0] - b[0]).abs(), (a[1] - b[1]).abs(), (a[2] - b[2]).abs()];
    d.sort_unstable();
    let [lo, mid, hi] = d.map(|x| x as f32);
    3.0f32.sqrt() * lo + 2.0f32.sqrt() * (mid - lo) + (hi - mid)
}

#[derive(PartialEq)]
struct Open {
    f: f32,
    g: f32,
    cell: Cell,
}

impl Eq for Open {}
impl Ord for Open {
    fn cmp(&self, other: &Self) -> Ordering {
        // Min-heap on f; among equal f prefer deeper nodes (larger g), then smaller cells.
        other.f.total_cmp(&self.f).then(self.g.total_cmp(&other.g)).then(other.cell.cmp(&self.cell))
    }
}
impl PartialOrd for Open {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

/// An optimal grid path from `start` to `goal` (both included) and its cost in cells, or
/// why there is none within `max_expansions`.
pub fn astar(
    grid: &OccupancyGrid,
    start: Cell,
    goal: Cell,
    max_expansions: usize,
) -> Result<(Vec<Cell>, f32), SearchError> {
    if !grid.is_free(start) {
        return Err(SearchError::StartBlocked { agent: 0 });
    }
    if !grid.is_free(goal) {
        return Err(SearchError::GoalBlocked { agent: 0 });
    }
    let goal_c = grid.coords(goal);
    let mut g = vec![f32::INFINITY; grid.len()];
    let mut parent = vec![Cell::MAX; grid.len()];
    let mut closed = vec![false; grid.len()];
    let mut open = BinaryHeap::new();
    g[start as usize] = 0.0;
    open.push(Open { f: octile(grid.coords(start), goal_c), g: 0.0, cell: start });
    let mut expansions = 0;
    while let Some(Open { g: g_cur, cell, .. }) = open.pop() {
        if closed[cell as usize] {
            continue;
        }
        if cell == goal {
            let mut path = vec![goal];
            while let Some(&last) = path.last() {
                let p = parent[last as usize];
                if p == Cell::MAX {
                    break;
                }
                path.push(p);
            }
            path.reverse();
            return Ok((path, g_cur));
        }
        closed[cell as usize] = true;
        expansions += 1;
        if expansions > max_expansions {
            return Err(SearchError::BudgetExhausted { expansions });
        }
        for (n, len) in grid.free_neighbours(cell) {
            let tentative = g_cur + len;
            if tentative < g[n as usize] {
                g[n as usize] = tentative;
                parent[n as usize] = cell;
                open.push(Open { f: tentative + octile(grid.coords(n), goal_c), g: tentative, cell: n });
            }
        }
    }
    Err(SearchError::NoPath { agent: 0, expansions })
}

/// Greedy string pulling: from each kept point, jump to the farthest later point whose
/// straight segment keeps `clearance_nu` from obstacles (exact SDF).
pub fn shortcut(path: &[Point], sdf: &ExactSdf, clearance_nu: f32) -> Vec<Point> {
    let Some(&first) = path.first() else { return Vec::new() };
    let mut out = vec![first];
    let mut i = 0;
    while i + 1 < path.len() {
        let j = (i + 2..path.len())
            .rev()
            .find(|&j| !segment_collides(&path[i], &path[j], sdf, clearance_nu))
            .unwrap_or(i + 1);
        out.push(path[j]);
        i = j;
    }
    out
}

/// What [`plan_path`] needs besides the map.
#[derive(Clone, Copy, Debug)]
pub struct PathQuery {
    /// Distance every point must keep from obstacles (nu).
    pub safety_nu: f32,
    /// Extra clearance shortcuts keep, so that the optimizer has room (nu).
    pub shortcut_slack_nu: f32,
    /// A* expansion budget.
    pub max_expansions: usize,
}

/// A* from `start` to `goal` (continuous points), shortcut: the polyline
/// `start, …, goal` with segments that keep the safety distance.
pub fn plan_path(
    grid: &OccupancyGrid,
    sdf: &ExactSdf,
    start: &Point,
    goal: &Point,
    q: &PathQuery,
) -> Result<Vec<Point>, SearchError> {
    let s = grid.entry_cell(start, sdf, q.safety_nu).ok_or(SearchError::StartBlocked { agent: 0 })?;
    let g = grid.entry_cell(goal, sdf, q.safety_nu).ok_or(SearchError::GoalBlocked { agent: 0 })?;
    let (cells, _) = astar(grid, s, g, q.max_expansions)?;
    let mut points = Vec::with_capacity(cells.len() + 2);
    points.push(*start);
    points.extend(cells.iter().map(|&c| grid.centre(c)));
    points.push(*goal);
    Ok(shortcut(&points, sdf, q.safety_nu + q.shortcut_slack_nu))
}

/// A path as a trajectory of `segments + 1` waypoints equally spaced in arc length over
/// `duration_s` (constant speed).
pub fn to_trajectory(path: &[Point], segments: usize, duration_s: f32) -> Result<Trajectory, TrajectoryError> {
    Trajectory::along_path(path, segments, 0.0, duration_s)
}
