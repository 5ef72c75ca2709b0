//! Enhanced Conflict-Based Search (Barer, Sharon, Stern & Felner 2014): bounded-suboptimal
//! multi-agent pathfinding with suboptimality `w`. The high level searches a constraint
//! tree with a focal list (nodes whose cost is within `w` of the lowest lower bound,
//! fewest conflicts first); the low level is a focal space-time A* per agent that
//! returns its own lower bound. At `w = 1` it is CBS: optimal sum of costs.
//!
//! Conflicts are vertex (two agents in one cell at one time, including an agent parked
//! at its goal) and swap (two agents exchanging cells in one step).

use std::collections::HashSet;

use super::spacetime::{Rules, SpaceTimePath, focal_search};
use super::{Edge, SearchError, path_cost};
use crate::grid::{Cell, OccupancyGrid};

/// ECBS parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EcbsConfig {
    /// Suboptimality bound `w >= 1`: the returned sum of costs is at most `w` times the optimum.
    pub w: f32,
    /// Constraint-tree nodes the high level may expand.
    pub max_high_level_nodes: usize,
    /// Low-level expansions per replanning.
    pub max_low_level_expansions: usize,
}

impl Default for EcbsConfig {
    fn default() -> Self {
        Self { w: 1.5, max_high_level_nodes: 2_000, max_low_level_expansions: 200_000 }
    }
}

/// What ECBS did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EcbsStats {
    /// Constraint-tree nodes expanded.
    pub high_level_nodes: usize,
    /// The lower bound on the optimal sum of costs of the returned node.
    pub lower_bound: u32,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
enum Constraint {
    /// Not in `cell` at time `t`.
    Vertex(Cell, u32),
    /// Not moving `edge.0 → edge.1` between `t` and `t + 1`.
    Move(Edge, u32),
}

struct AgentRules<'a> {
    own: &'a HashSet<Constraint>,
    others: Vec<&'a SpaceTimePath>,
}

impl Rules for AgentRules<'_> {
    fn blocked(&self, from: Cell, to: Cell, t: u32) -> bool {
        self.own.contains(&Constraint::Vertex(to, t + 1)) || self.own.contains(&Constraint::Move((from, to), t))
    }

    fn last_block_at(&self, cell: Cell) -> Option<u32> {
        self.own
            .iter()
            .filter_map(|c| match *c {
                Constraint::Vertex(x, t) if x == cell => Some(t),
                _ => None,
            })
            .max()
    }

    fn conflicts(&self, from: Cell, to: Cell, t: u32) -> u32 {
        self.others.iter().filter(|p| p.at(t + 1) == to || (p.at(t) == to && p.at(t + 1) == from)).count() as u32
    }
}

#[derive(Clone)]
struct CtNode {
    constraints: Vec<HashSet<Constraint>>,
    paths: Vec<SpaceTimePath>,
    lower_bounds: Vec<u32>,
    cost: u32,
    lower_bound: u32,
    conflicts: usize,
}

/// The first conflict between two agents: `(a, b, constraint for a, constraint for b)`,
/// and how many conflicting pairs-steps there are in all.
fn conflicts(paths: &[SpaceTimePath]) -> (Option<(usize, usize, Constraint, Constraint)>, usize) {
    let horizon = paths.iter().map(|p| p.cells.len() as u32).max().unwrap_or(0);
    let mut first = None;
    let mut count = 0;
    for t in 0..horizon {
        for a in 0..paths.len() {
            for b in a + 1..paths.len() {
                let (pa, pb) = (&paths[a], &paths[b]);
                let found = if pa.at(t) == pb.at(t) {
                    Some((Constraint::Vertex(pa.at(t), t), Constraint::Vertex(pb.at(t), t)))
                } else if t + 1 < horizon && pa.at(t) == pb.at(t + 1) && pa.at(t + 1) == pb.at(t) {
                    Some((Constraint::Move((pa.at(t), pa.at(t + 1)), t), Constraint::Move((pb.at(t), pb.at(t + 1)), t)))
                } else {
                    None
                };
                if let Some((ca, cb)) = found {
                    count += 1;
                    first.get_or_insert((a, b, ca, cb));
                }
            }
        }
    }
    (first, count)
}

fn replan(
    grid: &OccupancyGrid,
    node: &mut CtNode,
    agent: usize,
    start: Cell,
    goal: Cell,
    cfg: &EcbsConfig,
) -> Result<(), SearchError> {
    let others = node.paths.iter().enumerate().filter(|(i, _)| *i != agent).map(|(_, p)| p).collect();
    let rules = AgentRules { own: &node.constraints[agent], others };
    let (path, lb) = focal_search(grid, start, goal, &rules, cfg.w, cfg.max_low_level_expansions, agent)?;
    node.paths[agent] = path;
    node.lower_bounds[agent] = lb;
    node.cost = path_cost(&node.paths);
    node.lower_bound = node.lower_bounds.iter().sum();
    node.conflicts = conflicts(&node.paths).1;
    Ok(())
}

/// Conflict-free space-time paths for every agent with sum of costs at most `w` times
/// the optimum, or why not within the budget.
pub fn ecbs(
    grid: &OccupancyGrid,
    starts: &[Cell],
    goals: &[Cell],
    cfg: &EcbsConfig,
) -> Result<(Vec<SpaceTimePath>, EcbsStats), SearchError> {
    let n = starts.len();
    for (agent, (&s, &g)) in starts.iter().zip(goals).enumerate() {
        if !grid.is_free(s) {
            return Err(SearchError::StartBlocked { agent });
        }
        if !grid.is_free(g) {
            return Err(SearchError::GoalBlocked { agent });
        }
    }
    super::check_distinct(starts, goals)?;
    let mut root = CtNode {
        constraints: vec![HashSet::new(); n],
        paths: starts.iter().map(|&s| SpaceTimePath { cells: vec![s] }).collect(),
        lower_bounds: vec![0; n],
        cost: 0,
        lower_bound: 0,
        conflicts: 0,
    };
    for agent in 0..n {
        replan(grid, &mut root, agent, starts[agent], goals[agent], cfg)?;
    }
    let mut open = vec![root];
    let mut expanded = 0;
    while !open.is_empty() {
        let lb_min = open.iter().map(|n| n.lower_bound).min().unwrap_or(0);
        let bound = cfg.w * lb_min as f32;
        let pick = (0..open.len())
            .filter(|&i| open[i].cost as f32 <= bound + 1e-4)
            .min_by_key(|&i| (open[i].conflicts, open[i].cost, i))
            .or_else(|| (0..open.len()).min_by_key(|&i| (open[i].lower_bound, open[i].conflicts, i)));
        let Some(pick) = pick else { break };
        let node = open.swap_remove(pick);
        let (first, _) = conflicts(&node.paths);
        let Some((a, b, ca, cb)) = first else {
            return Ok((node.paths, EcbsStats { high_level_nodes: expanded, lower_bound: node.lower_bound }));
        };
        expanded += 1;
        if expanded > cfg.max_high_level_nodes {
            return Err(SearchError::BudgetExhausted { expansions: expanded });
        }
        for (agent, constraint) in [(a, ca), (b, cb)] {
            let mut child = node.clone();
            if !child.constraints[agent].insert(constraint) {
                continue;
            }
            if replan(grid, &mut child, agent, starts[agent], goals[agent], cfg).is_ok() {
                open.push(child);
            }
        }
    }
    Err(SearchError::NoPath { agent: 0, expansions: expanded })
}
