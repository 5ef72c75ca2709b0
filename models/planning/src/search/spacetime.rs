//! The low level shared by prioritized planning and ECBS: a focal space-time A* over
//! `(cell, t)` with unit-time moves to any free 26-neighbour or a wait, all costing 1.
//!
//! With `w = 1` and no soft conflicts it is plain A* (optimal arrival time); with `w > 1`
//! it expands, among nodes with `f <= w · f_min`, the one with the fewest soft conflicts
//! (Barer et al. 2014, §4), and returns `f_min` as a lower bound on the optimum.

use std::cmp::Reverse;
use std::collections::{BTreeSet, HashMap, HashSet};

use super::{SearchError, chebyshev};
use crate::grid::{Cell, OccupancyGrid};

/// A space-time path: `cells[t]` is the cell at time step `t`; after the last step the
/// agent stays there forever.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SpaceTimePath {
    /// Cell per time step, from the start (t = 0) to the arrival.
    pub cells: Vec<Cell>,
}

impl SpaceTimePath {
    /// The cell at time `t` (the last one after arrival).
    pub fn at(&self, t: u32) -> Cell {
        self.cells[(t as usize).min(self.cells.len() - 1)]
    }

    /// Arrival time: the agent's cost in the sum of costs.
    pub fn cost(&self) -> u32 {
        (self.cells.len() - 1) as u32
    }
}

/// Sum of costs of a set of paths.
pub fn path_cost(paths: &[SpaceTimePath]) -> u32 {
    paths.iter().map(SpaceTimePath::cost).sum()
}

/// What one agent's search must respect (hard) and should avoid (soft).
pub(crate) trait Rules {
    /// Whether moving (or waiting) `from → to` between `t` and `t + 1` is forbidden.
    fn blocked(&self, from: Cell, to: Cell, t: u32) -> bool;
    /// The latest time anything forbids staying at `cell` (`None`: never): the agent may
    /// end its path at `cell` only after it.
    fn last_block_at(&self, cell: Cell) -> Option<u32>;
    /// Soft conflicts of the move with other agents' paths.
    fn conflicts(&self, _from: Cell, _to: Cell, _t: u32) -> u32 {
        0
    }
}

struct Node {
    cell: Cell,
    t: u32,
    conflicts: u32,
    parent: u32,
}

/// Focal space-time A* from `start` to `goal` under `rules`; returns the path and the
/// lower bound `f_min` at termination. `max_expansions` bounds the work.
pub(crate) fn focal_search(
    grid: &OccupancyGrid,
    start: Cell,
    goal: Cell,
    rules: &dyn Rules,
    w: f32,
    max_expansions: usize,
    agent: usize,
) -> Result<(SpaceTimePath, u32), SearchError> {
    let goal_c = grid.coords(goal);
    let h = |c: Cell| chebyshev(grid.coords(c), goal_c);
    let finish_after = rules.last_block_at(goal);
    // No path needs more steps than this: the Chebyshev distance plus waiting out every constraint.
    let horizon = finish_after.unwrap_or(0) + 4 * h(start) + 4 * grid.dims().iter().max().copied().unwrap_or(1);
    let mut nodes: Vec<Node> = vec![Node { cell: start, t: 0, conflicts: 0, parent: u32::MAX }];
    let mut open: BTreeSet<(u32, Reverse<u32>, u32)> = BTreeSet::from([(h(start), Reverse(0), 0)]);
    let mut focal: BTreeSet<(u32, u32, Reverse<u32>, u32)> = BTreeSet::from([(0, h(start), Reverse(0), 0)]);
    let mut best: HashMap<(Cell, u32), u32> = HashMap::from([((start, 0), 0)]);
    let mut closed: HashSet<(Cell, u32)> = HashSet::new();
    let mut bound = (w * h(start) as f32).floor() as u32;
    let mut expansions = 0usize;
    while let Some(&(f_min, _, _)) = open.first() {
        let new_bound = ((w * f_min as f32).floor() as u32).max(f_min);
        if new_bound > bound {
            for &(f, g, id) in open.range((bound + 1, Reverse(u32::MAX), 0)..) {
                if f > new_bound {
                    break;
                }
                focal.insert((nodes[id as usize].conflicts, f, g, id));
            }
            bound = new_bound;
        }
        let Some((_, f, g, id)) = focal.pop_first() else {
            // Every focal node was expanded through `open` alone: refill on the next turn.
            bound = f_min.saturating_sub(1);
            continue;
        };
        open.remove(&(f, g, id));
        let (cell, t, conflicts) = (nodes[id as usize].cell, nodes[id as usize].t, nodes[id as usize].conflicts);
        if !closed.insert((cell, t)) {
            continue;
        }
        if cell == goal && finish_after.is_none_or(|last| t > last) {
            let mut cells = Vec::with_capacity(t as usize + 1);
            let mut k = id;
            while k != u32::MAX {
                cells.push(nodes[k as usize].cell);
                k = nodes[k as usize].parent;
            }
            cells.reverse();
            return Ok((SpaceTimePath { cells }, f_min));
        }
        expansions += 1;
        if expansions > max_expansions {
            return Err(SearchError::BudgetExhausted { expansions });
        }
        if t >= horizon {
            continue;
        }
        let moves = std::iter::once(cell).chain(grid.free_neighbours(cell).map(|(n, _)| n));
        for next in moves {
            if rules.blocked(cell, next, t) || closed.contains(&(next, t + 1)) {
                continue;
            }
            let c = conflicts + rules.conflicts(cell, next, t);
            if best.get(&(next, t + 1)).is_some_and(|&known| known <= c) {
                continue;
            }
            best.insert((next, t + 1), c);
            let nf = t + 1 + h(next);
            let nid = nodes.len() as u32;
            nodes.push(Node { cell: next, t: t + 1, conflicts: c, parent: id });
            open.insert((nf, Reverse(t + 1), nid));
            if nf <= bound {
                focal.insert((c, nf, Reverse(t + 1), nid));
            }
        }
    }
    Err(SearchError::NoPath { agent, expansions })
}
