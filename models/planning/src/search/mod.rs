//! Search on the occupancy grid: single-agent A* (with shortcutting into a trajectory)
//! and the multi-agent baselines of the paper on unit time steps — prioritized
//! space-time A* and ECBS (Barer et al. 2014). All share [`SearchError`] and honest
//! budgets: running out is a failure, never a partial answer.

pub mod astar;
pub mod ecbs;
pub mod prioritized;
mod spacetime;

pub use spacetime::{SpaceTimePath, path_cost};

use crate::grid::Cell;

/// Why a search returned no path.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum SearchError {
    /// The start lies within the safety distance of an obstacle or outside the volume.
    #[error("agent {agent}: the start is inside an obstacle or its safety distance, or outside the flyable volume")]
    StartBlocked {
        /// The agent (0 for single-agent queries).
        agent: usize,
    },
    /// The goal lies within the safety distance of an obstacle or outside the volume.
    #[error("agent {agent}: the goal is inside an obstacle or its safety distance, or outside the flyable volume")]
    GoalBlocked {
        /// The agent (0 for single-agent queries).
        agent: usize,
    },
    /// The search space was exhausted: the goal is unreachable.
    #[error("agent {agent}: no path (the goal is unreachable; {expansions} expansions)")]
    NoPath {
        /// The agent.
        agent: usize,
        /// Nodes expanded.
        expansions: usize,
    },
    /// Two agents share a start cell or a goal cell.
    #[error("agents {a} and {b} share a start or goal cell")]
    SharedCell {
        /// One agent.
        a: usize,
        /// The other.
        b: usize,
    },
    /// The node or time budget ran out first.
    #[error("search budget exhausted after {expansions} expansions")]
    BudgetExhausted {
        /// Nodes expanded (low-level, summed).
        expansions: usize,
    },
}

/// Chebyshev distance in cells: the admissible, consistent heuristic of unit-time
/// 26-connected moves.
pub(crate) fn chebyshev(a: [i32; 3], b: [i32; 3]) -> u32 {
    (0..3).map(|i| (a[i] - b[i]).unsigned_abs()).max().unwrap_or(0)
}

/// Refuses agents that start or end in one cell: no schedule separates them.
pub(crate) fn check_distinct(starts: &[Cell], goals: &[Cell]) -> Result<(), SearchError> {
    for set in [starts, goals] {
        for a in 0..set.len() {
            if let Some(b) = (a + 1..set.len()).find(|&b| set[b] == set[a]) {
                return Err(SearchError::SharedCell { a, b });
            }
        }
    }
    Ok(())
}

/// A cell pair used as a hash key for edges.
pub(crate) type Edge = (Cell, Cell);
