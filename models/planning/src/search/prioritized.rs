//! Prioritized planning: agents in index order, each by space-time A* around the
//! reservations of those before it (their cells at every step, their goals forever
//! after arrival, and the swaps that would cross them). Fast and incomplete: an agent
//! that finds no path fails the whole query.

use std::collections::{HashMap, HashSet};

use super::spacetime::{Rules, SpaceTimePath, focal_search};
use super::{Edge, SearchError};
use crate::grid::{Cell, OccupancyGrid};

#[derive(Default)]
struct Reservations {
    /// `(cell, t)` occupied at time `t`.
    vertex: HashSet<(Cell, u32)>,
    /// `(from, to, t)`: someone moves `from → to` between `t` and `t + 1`.
    moves: HashSet<(Edge, u32)>,
    /// Cells occupied forever from the given time (earlier agents' goals).
    parked: HashMap<Cell, u32>,
    /// Latest reserved time per cell.
    last: HashMap<Cell, u32>,
}

impl Reservations {
    fn add(&mut self, path: &SpaceTimePath) {
        for (t, &c) in path.cells.iter().enumerate() {
            let t = t as u32;
            self.vertex.insert((c, t));
            let last = self.last.entry(c).or_insert(t);
            *last = (*last).max(t);
            if let Some(&next) = path.cells.get(t as usize + 1) {
                self.moves.insert(((c, next), t));
            }
        }
        self.parked.insert(path.cells[path.cells.len() - 1], path.cost());
    }
}

impl Rules for Reservations {
    fn blocked(&self, from: Cell, to: Cell, t: u32) -> bool {
        self.vertex.contains(&(to, t + 1))
            || self.parked.get(&to).is_some_and(|&since| t + 1 >= since)
            || self.moves.contains(&((to, from), t))
    }

    fn last_block_at(&self, cell: Cell) -> Option<u32> {
        if self.parked.contains_key(&cell) {
            return Some(u32::MAX - 1);
        }
        self.last.get(&cell).copied()
    }
}

/// Plans every agent in turn; `max_expansions` bounds each agent's search.
pub fn prioritized(
    grid: &OccupancyGrid,
    starts: &[Cell],
    goals: &[Cell],
    max_expansions: usize,
) -> Result<Vec<SpaceTimePath>, SearchError> {
    super::check_distinct(starts, goals)?;
    let mut reserved = Reservations::default();
    let mut paths = Vec::with_capacity(starts.len());
    for (agent, (&s, &g)) in starts.iter().zip(goals).enumerate() {
        if !grid.is_free(s) {
            return Err(SearchError::StartBlocked { agent });
        }
        if !grid.is_free(g) {
            return Err(SearchError::GoalBlocked { agent });
        }
        let (path, _) = focal_search(grid, s, g, &reserved, 1.0, max_expansions, agent)?;
        reserved.add(&path);
        paths.push(path);
    }
    Ok(paths)
}
