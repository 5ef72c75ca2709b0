//! The trajectory optimizer (paper Alg. 2): gradient descent on a fleet's waypoints
//! minimizing `J = λ_env l_env + λ_inter l_inter + λ_len l_len + λ_bounds l_bounds`,
//! with analytic gradients, then the continuous safety checks.
//!
//! One API serves dataset generation, inference refinement and the coordinator:
//! [`Optimizer::refine`] (one fleet) and [`Optimizer::refine_batch`] (many, in parallel).
//!
//! # The terms
//! - `l_env` (eq. 4): `Σ max(0, S + m_env - sdf(p))²` over points sampled along every
//!   segment (not only at waypoints, so that the continuous check passes), with the grid
//!   SDF and its gradient.
//! - `l_inter` (eq. 5): `Σ max(0, D + m_inter - d)²` over every pair of agents and every
//!   common time interval, `d` the exact closest approach of their simultaneous linear
//!   motion (the envelope theorem makes its gradient the gradient at the closest point).
//! - `l_len` (eq. 6, adapted): `Σ |p_{j+1} - p_j|²`. Without a ground truth to compare
//!   with, the performance term shortens the path; its squared form also spaces the
//!   waypoints evenly (constant speed), the smoothness term the paper leaves open.
//! - `l_bounds`: `Σ max(0, distance outside the flyable volume shrunk by S)²`.
//! - `l_kin` (only with [`OptimizerConfig::kinematics`]; not the paper's): `Σ max(0,
//!   |Δv_k| - b_k)²` over every corner `k` of every agent ([`ntm_common::kinematics`]: the
//!   first from the agent's entry velocity, the last to rest), `Δv_k` the corner's velocity
//!   change and `b_k` the largest change that keeps both the acceleration limit
//!   (`|Δv| / 2τ`) and the corner-cut limit (`|Δv| τ / 4`), shrunk by the term's slack.
//!   Both figures are proportional to `|Δv_k|`, so one hinge keeps both. With the term,
//!   refinement stops early only when every movable agent also keeps the limits.
//!
//! # The kinematic projection
//! Adam's normalized steps move every coordinate by up to the step size, a jitter far
//! above what a corner's velocity change allows on a fine time grid. So with the kinematic
//! term every step (and the input, before the first check) is followed by a projection of
//! the movable agents onto the limits: `Δv_k` is linear in the waypoints, and for each
//! corner over its bound the waypoints move by the least (in norm) that brings it back
//! to the bound (a Kaczmarz step, over-relaxed: [`PROJECTION_RELAXATION`]), corner after
//! corner, sweep after sweep, until every corner keeps its bound (within 1 % of it) or
//! [`PROJECTION_SWEEPS`] have run. The ends stay fixed; the moves
//! are of the order of the excess velocity change times a segment's duration (millimetres
//! of a scene), and the checks that follow judge the result.
//!
//! Squared hinges keep `J` continuously differentiable. The margins `m_env`, `m_inter`
//! leave room for the grid SDF's error and for motion between samples.
//!
//! # What is optimized
//! The positions of the interior waypoints: the first (the agent's current state) and the
//! last (its goal) stay fixed, and so do the times, which all agents share — so they stay
//! strictly increasing and inter-agent terms compare simultaneous positions. With the
//! kinematic term the second waypoint stays fixed too: the first segment continues the
//! velocity the agent has (a blend of the first corner would have to begin before the
//! trajectory takes over), so the input must already have it so (the coordinator's do). Steps are
//! Adam-normalized gradient steps (Kingma & Ba 2015) of `learning_rate_nu`.

use ntm_common::broad_phase::{PairSearch, SortedBoxes, is_wanted};
use ntm_common::grid_sdf::GridSdf;
use ntm_common::kinematics::{Limits, corner_half_widths_s, corners, profile};
use ntm_common::metrics::{CheckMode, FleetCheck, Thresholds, check_fleet, check_fleet_among, check_fleet_of};
use ntm_common::{Bounds, ExactSdf, Fleet, Point, Trajectory, Vector, Waypoint};
use rayon::prelude::*;

/// Why a fleet cannot be optimized.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum OptimizerError {
    /// The fleet has no agents.
    #[error("the fleet is empty")]
    Empty,
    /// A position became NaN or infinite (a non-finite input or SDF value).
    #[error("the optimization produced a non-finite position")]
    Diverged,
    /// The entry velocities do not match the fleet.
    #[error("{given} entry velocities for {agents} agents")]
    Entries {
        /// Velocities given.
        given: usize,
        /// Agents in the fleet.
        agents: usize,
    },
    /// Agents do not share one time grid (same number of waypoints, same times).
    #[error("agent {agent} does not share agent 0's waypoint times: resample the fleet to a common time grid first")]
    TimeGridsDiffer {
        /// The first agent that differs.
        agent: usize,
    },
    /// The movable flags do not match the fleet.
    #[error("{flags} movable flags for {agents} agents")]
    Mask {
        /// Flags given.
        flags: usize,
        /// Agents in the fleet.
        agents: usize,
    },
}

/// Weights of the terms of `J`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Weights {
    /// λ_env.
    pub env: f32,
    /// λ_inter.
    pub inter: f32,
    /// λ_len.
    pub length: f32,
    /// λ_bounds.
    pub bounds: f32,
}

/// Optimizer settings.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct OptimizerConfig {
    /// The safety distances the result must keep.
    pub thresholds: Thresholds,
    /// Extra clearance `m_env` asked of obstacles (nu).
    pub env_margin_nu: f32,
    /// Extra separation `m_inter` asked between agents (nu).
    pub inter_margin_nu: f32,
    /// Term weights.
    pub weights: Weights,
    /// Points sampled per segment for `l_env`.
    pub samples_per_segment: usize,
    /// Adam step size (nu).
    pub learning_rate_nu: f32,
    /// Adam's ε, in gradient units: large values keep coordinates with tiny gradients (the
    /// length term far from any constraint) from taking full steps, which matters when
    /// only a few steps are allowed. (Absent in older files: Adam's usual 1e-8.)
    #[serde(default = "default_adam_eps")]
    pub adam_eps: f32,
    /// Steps always taken before stopping on success (polish for ground truth).
    pub min_steps: usize,
    /// Run the exact continuous checks every this many steps (0: only when no
    /// margin-inflated constraint is violated on the grid SDF, and at the end).
    pub check_every: usize,
    /// How the inter-agent term finds its pairs (not recorded: both ways give the same
    /// result, only the time differs).
    #[serde(skip)]
    pub pairs: PairSearch,
    /// The flier's limits, as a term of `J` and a condition of stopping early (absent in
    /// older files, and by default: the paper's optimizer, which knows no acceleration).
    #[serde(default)]
    pub kinematics: Option<KinematicTerm>,
}

/// The kinematic term `l_kin` (see the module doc).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct KinematicTerm {
    /// The limits to keep.
    pub limits: Limits,
    /// Its weight λ_kin.
    pub weight: f32,
    /// Share of each limit the term aims under (0.2: at 80 % of it), so that the checks
    /// pass once the hinges are met and a flier has room to correct its errors.
    pub slack: f32,
}

impl KinematicTerm {
    /// The term for `limits` with the weight and slack the coordinator uses: λ_kin = 10
    /// (an excess of 0.05 nu/s at a 0.3 s corner weighs like 0.01 nu inside an obstacle
    /// margin), 20 % slack: a drone that tracks a plan needs acceleration beyond the
    /// plan's to close its errors (measured: a take-off at 90 % of the limit left a
    /// simulated drone 0.027 nu behind, at 80 % within the tracking margin).
    pub fn for_limits(limits: Limits) -> Self {
        Self { limits, weight: 10.0, slack: 0.2 }
    }

    /// The largest velocity change (nu/s) a corner of half-width `half_width_s` may have.
    fn bound_nu_per_s(&self, half_width_s: f32) -> f32 {
        let by_acceleration = self.limits.max_acceleration_nu_per_s2 * 2.0 * half_width_s;
        let by_cut = self.limits.max_corner_cut_nu * 4.0 / half_width_s;
        by_acceleration.min(by_cut) * (1.0 - self.slack)
    }
}

fn default_adam_eps() -> f32 {
    1e-8
}

impl Default for OptimizerConfig {
    fn default() -> Self {
        Self {
            thresholds: Thresholds::default(),
            env_margin_nu: 0.01,
            inter_margin_nu: 0.01,
            weights: Weights { env: 100.0, inter: 100.0, length: 1.0, bounds: 100.0 },
            samples_per_segment: 6,
            learning_rate_nu: 0.003,
            adam_eps: default_adam_eps(),
            min_steps: 0,
            check_every: 10,
            pairs: PairSearch::default(),
            kinematics: None,
        }
    }
}

impl OptimizerConfig {
    /// The settings for refining a model's output in a few steps (inference, the
    /// coordinator): larger steps, and a large Adam ε so that coordinates far from any
    /// constraint barely move. Measured on the Building Forest test split: 10 steps bring
    /// 99.5 % of a model's raw trajectories through the gate at 1.5 % extra length.
    pub fn refinement(thresholds: Thresholds) -> Self {
        Self { thresholds, learning_rate_nu: 0.012, adam_eps: 0.5, check_every: 1, ..Self::default() }
    }
}

/// The result of a refinement.
#[derive(Clone, Debug, PartialEq)]
pub struct Refined {
    /// The refined fleet (the input's times, endpoints fixed).
    pub fleet: Fleet,
    /// The continuous checks of the result: per agent, the safety gate. Of a refinement
    /// that moves only some agents, the checks those can change: each movable agent's
    /// environment and every pair with a movable agent (see
    /// [`ntm_common::metrics::check_fleet_of`]); a fixed agent counts only as an obstacle.
    pub check: FleetCheck,
    /// Gradient steps taken.
    pub steps: usize,
}

/// The optimizer over one scene.
#[derive(Debug)]
pub struct Optimizer<'a> {
    grid: &'a GridSdf,
    exact: &'a ExactSdf,
    bounds: Bounds,
    cfg: OptimizerConfig,
}

/// Positions of a fleet: `[agent][waypoint]`, and the shared times.
type Positions = Vec<Vec<Vector>>;

/// `J`, the number of active (violated) hinge terms, and `∂J/∂p`.
#[derive(Debug)]
pub struct LossAndGradient {
    /// The value of `J`.
    pub loss: f32,
    /// Hinge terms with a positive value (0: every margin-inflated constraint holds on the grid SDF).
    pub active: usize,
    /// `[agent][waypoint]` gradient (endpoints included; they are not moved).
    pub gradient: Positions,
}

impl<'a> Optimizer<'a> {
    /// An optimizer for a scene: `grid` for the gradients, `exact` for the final checks.
    pub fn new(grid: &'a GridSdf, exact: &'a ExactSdf, bounds: Bounds, cfg: OptimizerConfig) -> Self {
        Self { grid, exact, bounds, cfg }
    }

    /// The settings.
    pub fn config(&self) -> &OptimizerConfig {
        &self.cfg
    }

    /// The continuous checks alone (the safety gate of a fleet).
    pub fn check(&self, fleet: &Fleet) -> FleetCheck {
        check_fleet(fleet, self.exact, &self.bounds, &self.cfg.thresholds, CheckMode::Continuous)
    }

    /// Refines `fleet` for at most `max_steps` steps, stopping early (after
    /// `min_steps`) once every agent passes the continuous checks, which run whenever
    /// no margin-inflated constraint is violated and every `check_every` steps.
    pub fn refine(&self, fleet: &Fleet, max_steps: usize) -> Result<Refined, OptimizerError> {
        self.refine_some(fleet, &vec![true; fleet.len()], max_steps)
    }

    /// [`Self::refine`] moving only the agents whose `movable` flag is set; the others are
    /// constraints (the coordinator keeps agents that already fly safe plans fixed).
    /// `movable` has one flag per agent.
    ///
    /// # Performance
    /// The work follows the movable agents: the fixed agents' own terms and the pairs of
    /// two fixed agents are constant and never computed, and the checks look only at what
    /// the movable agents can change ([`Refined::check`]); so stopping early does not wait
    /// on a fixed agent the steps cannot move.
    pub fn refine_some(&self, fleet: &Fleet, movable: &[bool], max_steps: usize) -> Result<Refined, OptimizerError> {
        self.refine_until(fleet, movable, max_steps, None)
    }

    /// [`Self::refine_from`] with every agent entering from rest.
    pub fn refine_until(
        &self,
        fleet: &Fleet,
        movable: &[bool],
        max_steps: usize,
        deadline: Option<std::time::Instant>,
    ) -> Result<Refined, OptimizerError> {
        self.refine_from(fleet, movable, &vec![Vector::zeros(); fleet.len()], max_steps, deadline)
    }

    /// [`Self::refine_some`] that also stops stepping at `deadline` (the coordinator's
    /// rounds must finish before their plans take effect; the checks still run after it),
    /// each agent entering its trajectory at `entry_nu_per_s[i]` (nu/s, one per agent:
    /// what it flies when the trajectory takes over; only the kinematic term reads it).
    pub fn refine_from(
        &self,
        fleet: &Fleet,
        movable: &[bool],
        entry_nu_per_s: &[Vector],
        max_steps: usize,
        deadline: Option<std::time::Instant>,
    ) -> Result<Refined, OptimizerError> {
        if movable.len() != fleet.len() {
            return Err(OptimizerError::Mask { flags: movable.len(), agents: fleet.len() });
        }
        if entry_nu_per_s.len() != fleet.len() {
            return Err(OptimizerError::Entries { given: entry_nu_per_s.len(), agents: fleet.len() });
        }
        let times = common_times(fleet)?;
        let mut p: Positions =
            fleet.trajectories.iter().map(|t| t.waypoints().iter().map(|w| w.position.coords).collect()).collect();
        let mut m = zeros_like(&p);
        let mut v = zeros_like(&p);
        let (b1, b2, eps) = (0.9f32, 0.999f32, self.cfg.adam_eps);
        let mut steps = 0;
        let mut check = None;
        self.project(&mut p, movable, &times, entry_nu_per_s);
        // The fixed agents never move: their boxes serve every step.
        let fixed = self.fixed_boxes(&p, movable);
        while steps < max_steps && deadline.is_none_or(|d| std::time::Instant::now() < d) {
            let close = self.close_segments(&p, movable, fixed.as_deref());
            let lg = self.terms(&p, &times, entry_nu_per_s, movable, close.as_deref());
            let due = lg.active == 0 || (self.cfg.check_every > 0 && steps % self.cfg.check_every == 0);
            if due && steps >= self.cfg.min_steps {
                let candidate = to_fleet(&p, &times)?;
                let c = self.check_movable(&candidate, movable, close.as_deref());
                if c.all_valid() && self.flyable(&candidate, movable, entry_nu_per_s) {
                    check = Some(c);
                    break;
                }
            }
            steps += 1;
            let (c1, c2) = (1.0 - b1.powi(steps as i32), 1.0 - b2.powi(steps as i32));
            for (i, agent) in p.iter_mut().enumerate().filter(|(i, _)| movable[*i]) {
                let last = agent.len() - 1;
                for j in self.first_moved()..last {
                    let g = lg.gradient[i][j];
                    m[i][j] = m[i][j] * b1 + g * (1.0 - b1);
                    v[i][j] = v[i][j] * b2 + g.component_mul(&g) * (1.0 - b2);
                    let step = (m[i][j] / c1).component_div(&(v[i][j] / c2).map(|x| x.sqrt() + eps));
                    agent[j] -= step * self.cfg.learning_rate_nu;
                }
            }
            self.project(&mut p, movable, &times, entry_nu_per_s);
        }
        let fleet = to_fleet(&p, &times)?;
        let check = check.unwrap_or_else(|| {
            self.check_movable(&fleet, movable, self.close_segments(&p, movable, fixed.as_deref()).as_deref())
        });
        Ok(Refined { fleet, check, steps })
    }

    /// [`Self::refine`] on many fleets, in parallel; results in input order.
    pub fn refine_batch(&self, fleets: &[Fleet], max_steps: usize) -> Vec<Result<Refined, OptimizerError>> {
        fleets.par_iter().map(|f| self.refine(f, max_steps)).collect()
    }

    /// The checks a refinement moving the `movable` agents of `fleet` can change (see
    /// [`Refined::check`]), its pairs from `close` ([`Self::close_segments`] at the same
    /// positions) when there is one, else from the checks' own broad phase.
    fn check_movable(&self, fleet: &Fleet, movable: &[bool], close: Option<&[(usize, usize, usize)]>) -> FleetCheck {
        let (sdf, bounds, th, mode) = (self.exact, &self.bounds, &self.cfg.thresholds, CheckMode::Continuous);
        match close {
            Some(close) => {
                let mut pairs: Vec<(usize, usize)> = close.iter().map(|&(i, k, _)| (i, k)).collect();
                pairs.dedup();
                check_fleet_among(fleet, movable, &pairs, sdf, bounds, th, mode)
            }
            None => check_fleet_of(fleet, movable, sdf, bounds, th, mode),
        }
    }

    /// With the broad phase ([`PairSearch::BroadPhase`]): the `(agent, other agent,
    /// segment)` triples, ascending, of the pairs with a `movable` agent whose segments on
    /// the common time grid come within reach of the inter-agent term (and of the
    /// inter-agent check: the larger of the two distances). They hold every pair the term
    /// adds to and every pair closer than the check's distance, so the checks of the same
    /// positions can look at these pairs alone. `fixed` is [`Self::fixed_boxes`] of the
    /// same fixed positions, `None` with [`PairSearch::AllPairs`] (then so is the result).
    fn close_segments(
        &self,
        p: &[Vec<Vector>],
        movable: &[bool],
        fixed: Option<&[SortedBoxes]>,
    ) -> Option<Vec<(usize, usize, usize)>> {
        let fixed = fixed?;
        let mut close = Vec::new();
        for (j, fixed) in fixed.iter().enumerate() {
            let moving = SortedBoxes::new(segment_boxes(p, j, self.pair_reach_nu(), |i| is_wanted(movable, i)));
            close.extend(moving.pairs_of(fixed).map(|(i, k)| (i, k, j)));
        }
        close.sort_unstable();
        Some(close)
    }

    /// With the broad phase: per segment of the common time grid, the boxes of the agents
    /// that are not `movable` (grown by half of [`Self::pair_reach_nu`]), for
    /// [`Self::close_segments`]; `None` for [`PairSearch::AllPairs`].
    fn fixed_boxes(&self, p: &[Vec<Vector>], movable: &[bool]) -> Option<Vec<SortedBoxes>> {
        if self.cfg.pairs == PairSearch::AllPairs {
            return None;
        }
        let segments = p.first().map_or(0, |a| a.len().saturating_sub(1));
        let reach_nu = self.pair_reach_nu();
        Some(
            (0..segments)
                .map(|j| SortedBoxes::new(segment_boxes(p, j, reach_nu, |i| !is_wanted(movable, i))))
                .collect(),
        )
    }

    /// The reach of the pair search: that of the inter-agent term, or the check's distance
    /// if larger.
    fn pair_reach_nu(&self) -> f32 {
        let th = &self.cfg.thresholds;
        (th.inter_distance_nu + self.cfg.inter_margin_nu).max(th.inter_distance_nu)
    }

    /// The first waypoint a step moves: 1, or 2 with the kinematic term (the first segment
    /// continues the agent's entry velocity: see the module doc).
    fn first_moved(&self) -> usize {
        if self.cfg.kinematics.is_some() { 2 } else { 1 }
    }

    /// The kinematic projection of the movable agents of `p` (see the module doc); nothing
    /// without the kinematic term.
    fn project(&self, p: &mut [Vec<Vector>], movable: &[bool], times_s: &[f32], entry_nu_per_s: &[Vector]) {
        let Some(kin) = &self.cfg.kinematics else { return };
        for (i, agent) in p.iter_mut().enumerate().filter(|(i, _)| movable[*i]) {
            project_agent(kin, agent, times_s, entry_nu_per_s[i], self.first_moved());
        }
    }

    /// Whether every movable agent of `fleet` keeps the kinematic term's limits from its
    /// entry velocity (always, without the term).
    fn flyable(&self, fleet: &Fleet, movable: &[bool], entry_nu_per_s: &[Vector]) -> bool {
        let Some(kin) = &self.cfg.kinematics else { return true };
        (0..fleet.len()).all(|i| !movable[i] || kin.limits.admits(&profile(&fleet.trajectories[i], entry_nu_per_s[i])))
    }

    /// `J` and its gradient at positions `p` (`[agent][waypoint]`, nu) on the waypoint
    /// times `times_s` (s, shared by every agent), agent `i` entering at
    /// `entry_nu_per_s[i]` (nu/s; only the kinematic term reads the times and velocities).
    pub fn loss_and_gradient(&self, p: &[Vec<Vector>], times_s: &[f32], entry_nu_per_s: &[Vector]) -> LossAndGradient {
        self.loss_and_gradient_of(p, times_s, entry_nu_per_s, &vec![true; p.len()])
    }

    /// [`Self::loss_and_gradient`] of the terms that depend on the agents whose `movable`
    /// flag is set (one flag per agent): a movable agent's own terms and every pair with
    /// a movable agent. The rest of `J` is constant while only those agents move, so it
    /// is left out of the loss and of `active`, and the fixed agents' gradient rows are
    /// zero; the movable agents' rows are those of the whole `J`, to the bit.
    pub fn loss_and_gradient_of(
        &self,
        p: &[Vec<Vector>],
        times_s: &[f32],
        entry_nu_per_s: &[Vector],
        movable: &[bool],
    ) -> LossAndGradient {
        let fixed = self.fixed_boxes(p, movable);
        self.terms(p, times_s, entry_nu_per_s, movable, self.close_segments(p, movable, fixed.as_deref()).as_deref())
    }

    /// [`Self::loss_and_gradient_of`] with the pairs' segments `close` from
    /// [`Self::close_segments`] at `p` (every pair and segment when `None`).
    fn terms(
        &self,
        p: &[Vec<Vector>],
        times_s: &[f32],
        entry_nu_per_s: &[Vector],
        movable: &[bool],
        close: Option<&[(usize, usize, usize)]>,
    ) -> LossAndGradient {
        let is_movable = |i: usize| is_wanted(movable, i);
        let cfg = &self.cfg;
        let w = cfg.weights;
        let env_target = cfg.thresholds.safety_distance_nu + cfg.env_margin_nu;
        let inter_target = cfg.thresholds.inter_distance_nu + cfg.inter_margin_nu;
        let inner = self.bounds.shrunk(cfg.thresholds.safety_distance_nu);
        let k = cfg.samples_per_segment.max(1);
        // The terms of one agent alone: (loss, active constraints, its gradient row);
        // nothing for a fixed agent.
        let alone = |(i, (agent, entry)): (usize, (&Vec<Vector>, &Vector))| -> (f32, usize, Vec<Vector>) {
            let (mut loss, mut active) = (0.0f32, 0usize);
            let mut grad = vec![Vector::zeros(); agent.len()];
            if !is_movable(i) {
                return (loss, active, grad);
            }
            if let Some(kin) = &cfg.kinematics {
                let (l, a) = kinematic_term(kin, agent, times_s, *entry, &mut grad);
                loss += l;
                active += a;
            }
            for j in 0..agent.len() - 1 {
                let (a, b) = (agent[j], agent[j + 1]);
                // Environment, sampled along the segment (u = 0 … (k-1)/k; the end is the next segment's start).
                let samples = if j + 2 == agent.len() { k + 1 } else { k };
                for s in 0..samples {
                    let u = s as f32 / k as f32;
                    let q = a * (1.0 - u) + b * u;
                    let (d, n) = self.grid.distance_and_gradient(&Point::from(q));
                    let phi = env_target - d;
                    if phi > 0.0 {
                        active += 1;
                        loss += w.env * phi * phi;
                        let g = n * (-2.0 * w.env * phi);
                        grad[j] += g * (1.0 - u);
                        grad[j + 1] += g * u;
                    }
                }
                // Length.
                let ab = b - a;
                loss += w.length * ab.norm_squared();
                grad[j] -= ab * (2.0 * w.length);
                grad[j + 1] += ab * (2.0 * w.length);
            }
            // Bounds.
            for (j, q) in agent.iter().enumerate() {
                for axis in 0..3 {
                    let out = (inner.min[axis] - q[axis]).max(0.0) - (q[axis] - inner.max[axis]).max(0.0);
                    if out != 0.0 {
                        active += 1;
                        loss += w.bounds * out * out;
                        grad[j][axis] -= 2.0 * w.bounds * out;
                    }
                }
            }
            (loss, active, grad)
        };
        // Each agent's row depends on that agent alone, so computing rows in parallel gives
        // the same gradient to the bit (only the summed loss may round differently).
        let rows: Vec<(f32, usize, Vec<Vector>)> = if p.len() >= PARALLEL_AGENTS {
            p.par_iter().zip(entry_nu_per_s).enumerate().map(alone).collect()
        } else {
            p.iter().zip(entry_nu_per_s).enumerate().map(alone).collect()
        };
        let (mut loss, mut active) = (0.0f32, 0usize);
        let mut grad: Positions = Vec::with_capacity(p.len());
        for (l, a, g) in rows {
            loss += l;
            active += a;
            grad.push(g);
        }
        // Inter-agent: closest approach on every common interval of a pair with a movable
        // agent. The broad phase gives the pairs whose segments come within reach of each
        // other there (the others add nothing), in the order of the all-pairs loop, so
        // both sum alike.
        let mut pair_term = |i: usize, kk: usize, j: usize| {
            if !is_movable(i) && !is_movable(kk) {
                return;
            }
            let r0 = p[i][j] - p[kk][j];
            let r1 = p[i][j + 1] - p[kk][j + 1];
            let dr = r1 - r0;
            let dd = dr.norm_squared();
            let u = if dd > 0.0 { (-r0.dot(&dr) / dd).clamp(0.0, 1.0) } else { 0.0 };
            let r = r0 + dr * u;
            let d = r.norm();
            let psi = inter_target - d;
            if psi <= 0.0 {
                return;
            }
            active += 1;
            loss += w.inter * psi * psi;
            // At an exact meeting r/d is undefined: push apart across the relative
            // motion, the direction that opens a miss distance.
            let dir = if d > 1e-7 { r / d } else { miss_direction(&dr) };
            let g = dir * (-2.0 * w.inter * psi);
            if is_movable(i) {
                grad[i][j] += g * (1.0 - u);
                grad[i][j + 1] += g * u;
            }
            if is_movable(kk) {
                grad[kk][j] -= g * (1.0 - u);
                grad[kk][j + 1] -= g * u;
            }
        };
        match close {
            Some(close) => {
                for &(i, kk, j) in close {
                    pair_term(i, kk, j);
                }
            }
            None => {
                for i in 0..p.len() {
                    for kk in i + 1..p.len() {
                        for j in 0..p[i].len() - 1 {
                            pair_term(i, kk, j);
                        }
                    }
                }
            }
        }
        LossAndGradient { loss, active, gradient: grad }
    }
}

/// `l_kin` of one agent at positions `agent` (nu) on `times_s` (s), entering at `entry`
/// (nu/s): its value and active hinges; its gradient is added to `grad`.
fn kinematic_term(
    kin: &KinematicTerm,
    agent: &[Vector],
    times_s: &[f32],
    entry: Vector,
    grad: &mut [Vector],
) -> (f32, usize) {
    let Ok(t) = Trajectory::new(
        agent.iter().zip(times_s).map(|(q, &t_s)| Waypoint { t_s, position: Point::from(*q) }).collect(),
    ) else {
        return (0.0, 0); // non-finite: the step that made it reports the divergence
    };
    let h: Vec<f32> = times_s.windows(2).map(|w| w[1] - w[0]).collect();
    let (mut loss, mut active) = (0.0f32, 0usize);
    for (k, c) in corners(&t, entry).iter().enumerate() {
        let dv = c.velocity_out_nu_per_s - c.velocity_in_nu_per_s;
        let excess = dv.norm() - kin.bound_nu_per_s(c.half_width_s);
        if excess <= 0.0 {
            continue;
        }
        active += 1;
        loss += kin.weight * excess * excess;
        let g = dv * (2.0 * kin.weight * excess / dv.norm());
        for (j, c) in dv_coefficients(k, &h) {
            grad[j] += g * c;
        }
    }
    (loss, active)
}

/// `∂Δv_k/∂p_j` (1/s, a multiple of the identity) for the waypoints `j` that corner `k`'s
/// velocity change depends on, of a trajectory with segment durations `h_s`: `Δv_k =
/// v_out - v_in`, `v_out = (p_{k+1} - p_k) / h_k` (zero after the last waypoint), `v_in =
/// (p_k - p_{k-1}) / h_{k-1}` (the entry velocity, a constant, before the first).
fn dv_coefficients(k: usize, h_s: &[f32]) -> impl Iterator<Item = (usize, f32)> {
    let out = (k < h_s.len()).then(|| 1.0 / h_s[k]);
    let inn = (k > 0).then(|| 1.0 / h_s[k - 1]);
    let own = -(out.unwrap_or(0.0) + inn.unwrap_or(0.0));
    [out.map(|c| (k + 1, c)), Some((k, own)), inn.map(|c| (k - 1, c))].into_iter().flatten()
}

/// Most sweeps of the kinematic projection over an agent's corners.
pub const PROJECTION_SWEEPS: usize = 200;

/// Share of a corner's bound by which the projection lets it exceed the bound: the bound
/// aims under the limit by the term's slack (20 %), so a corner at 1 % over its bound is
/// still far within the limit the checks judge, and the last 1 % is where the sweeps'
/// linear convergence spends most of them.
pub const PROJECTION_TOLERANCE: f32 = 0.01;

/// Over-relaxation of the projection's steps: each moves a corner over its bound by 1.8
/// times the distance to it (into the bound), which takes a chain of coupled corners to
/// its bounds in far fewer sweeps than a plain projection (measured on the coordinator's
/// 64-drone take-off rounds: 5.7 sweeps a call, none at the cap, where plain steps to
/// within 1e-7 nu/s took 86, 31 % of the calls at the cap of 200); in `(0, 2)`, where
/// cyclic projections converge.
pub const PROJECTION_RELAXATION: f32 = 1.8;

/// The kinematic projection of one agent's waypoints `agent` (nu) on `times_s` (s),
/// entering at `entry` (nu/s): Kaczmarz steps on the corners over their bounds, moving
/// waypoints `first_moved` to the last but one (see the module doc).
fn project_agent(kin: &KinematicTerm, agent: &mut [Vector], times_s: &[f32], entry: Vector, first_moved: usize) {
    let last = agent.len() - 1;
    let movable = |j: usize| (first_moved..last).contains(&j);
    let h: Vec<f32> = times_s.windows(2).map(|w| w[1] - w[0]).collect();
    let bounds: Vec<f32> = corner_half_widths_s(times_s).into_iter().map(|w| kin.bound_nu_per_s(w)).collect();
    for _ in 0..PROJECTION_SWEEPS {
        let mut moved = false;
        for k in 0..=last {
            // Δv_k = Σ c_j p_j (+ the constant entry velocity at the first corner); only the
            // movable waypoints' coefficients take part in the step.
            let v_out = if k < last { (agent[k + 1] - agent[k]) / h[k] } else { Vector::zeros() };
            let v_in = if k > 0 { (agent[k] - agent[k - 1]) / h[k - 1] } else { entry };
            let dv = v_out - v_in;
            let excess = dv.norm() - bounds[k];
            if excess <= 1e-7f32.max(PROJECTION_TOLERANCE * bounds[k]) {
                continue;
            }
            let norm_sq: f32 = dv_coefficients(k, &h).filter(|&(j, _)| movable(j)).map(|(_, c)| c * c).sum();
            if norm_sq == 0.0 {
                continue;
            }
            let e = dv * (PROJECTION_RELAXATION * excess / dv.norm() / norm_sq);
            for (j, c) in dv_coefficients(k, &h).filter(|&(j, _)| movable(j)) {
                agent[j] -= e * c;
            }
            moved = true;
        }
        if !moved {
            return;
        }
    }
}

/// The boxes `(agent, box)` of segment `j` (waypoints `j` to `j + 1` of a common time
/// grid) of the agents that are `wanted`, each grown by half of `reach_nu`: two segments
/// within `reach_nu` of each other at the same time have overlapping boxes.
fn segment_boxes(p: &[Vec<Vector>], j: usize, reach_nu: f32, wanted: impl Fn(usize) -> bool) -> Vec<(usize, Bounds)> {
    let boxes = p.iter().enumerate().filter(|(i, _)| wanted(*i)).filter_map(|(i, a)| {
        let b = ntm_common::broad_phase::box_of([Point::from(a[j]), Point::from(a[j + 1])], reach_nu / 2.0)?;
        Some((i, b))
    });
    boxes.collect()
}

/// Fleets at least this large compute their agents' own terms in parallel (smaller ones:
/// the threads would cost more than they save, and dataset generation already runs
/// fleets in parallel).
const PARALLEL_AGENTS: usize = 32;

/// A unit vector perpendicular to the relative motion `dr` (any, if `dr` is zero).
fn miss_direction(dr: &Vector) -> Vector {
    dr.cross(&Vector::z())
        .try_normalize(1e-12)
        .or_else(|| dr.cross(&Vector::x()).try_normalize(1e-12))
        .unwrap_or_else(Vector::x)
}

fn zeros_like(p: &[Vec<Vector>]) -> Positions {
    p.iter().map(|a| vec![Vector::zeros(); a.len()]).collect()
}

/// The shared waypoint times of a fleet, or which agent breaks the rule.
fn common_times(fleet: &Fleet) -> Result<Vec<f32>, OptimizerError> {
    let first = fleet.trajectories.first().ok_or(OptimizerError::Empty)?;
    let times: Vec<f32> = first.waypoints().iter().map(|w| w.t_s).collect();
    for (agent, t) in fleet.trajectories.iter().enumerate() {
        if t.waypoints().len() != times.len() || t.waypoints().iter().zip(&times).any(|(w, &s)| w.t_s != s) {
            return Err(OptimizerError::TimeGridsDiffer { agent });
        }
    }
    Ok(times)
}

fn to_fleet(p: &[Vec<Vector>], times: &[f32]) -> Result<Fleet, OptimizerError> {
    let trajectories = p
        .iter()
        .map(|agent| {
            let waypoints =
                agent.iter().zip(times).map(|(q, &t_s)| Waypoint { t_s, position: Point::from(*q) }).collect();
            Trajectory::new(waypoints).map_err(|_| OptimizerError::Diverged)
        })
        .collect::<Result<_, _>>()?;
    Ok(Fleet { trajectories })
}
