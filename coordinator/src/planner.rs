//! One planning round, free of the network: the fleet's committed trajectories in, a
//! decision per replanned agent out.
//!
//! # A round
//! 1. Every agent's *truth* from the round's start `t0` on: what it will fly if nothing
//!    changes (the plan we gave it, or what it declared, or hovering).
//! 2. Agents that fly one of our plans toward their goal without any conflict keep it and
//!    are constraints; every other agent is replanned.
//! 3. Proposals on one time grid over a common horizon (`segments + 1` waypoints from
//!    `t0`): the replanned agents' declared paths (or lines to their goals; an A* path
//!    for an agent that an earlier round could not plan), the fixed agents' truths
//!    sampled on the grid.
//! 4. NTM de-conflict (Alg. 1, the proposals in place of lines) on the whole fleet, then
//!    the optimizer (Alg. 2) moving only the replanned agents (`refine_steps`, or
//!    `fallback_steps` when an A* proposal is in the round).
//! 5. The safety gate: continuous environment check, speed limit, and continuous
//!    inter-agent checks against every other agent's committed motion (fixed agents'
//!    true waypoints, not their grid samples, and the prior motion of every agent that has
//!    not yet answered its latest plan). Agents taking off from their pads are dropped
//!    before airborne ones. An agent that fails keeps what it flies when it can
//!    (keep_last for our last plan; a hold when it stands still): the others were gated
//!    against that motion when it was committed. Only an agent flying a path of its own
//!    holds where it is at `t0` instead. The agents that pass are checked again against
//!    the failed ones' motions until nothing changes.
//!
//! Nothing that failed a check is ever returned as [`Decision::Follow`].

use std::time::Instant;

use ntm_common::grid_sdf::GridSdf;
use ntm_common::metrics::{CheckMode, Thresholds, check_fleet, env_collides, pair_collides};
use ntm_common::{ExactSdf, Fleet, Point, Scene, TimedTrajectory, Trajectory, Waypoint};
use ntm_network::Ntm;
use ntm_planning::grid::OccupancyGrid;
use ntm_planning::optimizer::{Optimizer, OptimizerConfig};
use ntm_planning::search::astar::{PathQuery, plan_path};
use ntm_planning::{MapSpec, SceneMaps};
use ntm_wire::{Id, PlannerKind};

/// Distance under which an agent's trajectory is taken to end at its goal (nu).
const AT_GOAL_NU: f32 = 1e-3;
/// The fallback search's proposals keep this much beyond the safety distance (nu).
const SEARCH_SLACK_NU: f32 = 0.03;
/// The fallback search's expansion budget per agent.
const SEARCH_EXPANSIONS: usize = 400_000;

/// Why the planner could not be built or could not run.
#[derive(Debug, thiserror::Error)]
pub enum PlannerError {
    /// The scene's maps could not be built.
    #[error("the scene's maps")]
    Scene(#[from] ntm_planning::MapsError),
    /// The model failed.
    #[error("the model")]
    Model(#[from] ntm_network::NtmError),
    /// The optimizer failed.
    #[error("the optimizer")]
    Optimizer(#[from] ntm_planning::optimizer::OptimizerError),
    /// Trajectories could not be formed (a non-finite input).
    #[error("a trajectory")]
    Trajectory(#[from] ntm_common::trajectory::TrajectoryError),
}

/// The planner's settings.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct PlannerSettings {
    /// The safety distances of the airspace (plans keep them plus `tracking_margin_nu`).
    pub thresholds: Thresholds,
    /// Optimizer steps after the network (or from the proposals, without a model).
    pub refine_steps: usize,
    /// Speed the horizon is sized for (nu/s): the longest replanned path at this speed.
    pub cruise_speed_nu_per_s: f32,
    /// Speed no plan segment may exceed (nu/s): the drones' limit.
    pub max_speed_nu_per_s: f32,
    /// Shortest planning horizon (s).
    pub min_horizon_s: f32,
    /// Optimizer steps when a round replans an agent that failed before (its proposal is
    /// then an A* path instead of a line).
    pub fallback_steps: usize,
    /// Segments per planned trajectory (the model's waypoints − 1 when a model is loaded).
    pub segments: usize,
    /// Distance the planner keeps beyond the safety distances (nu; beyond the distance to
    /// obstacles once, beyond the distance between agents twice): how far a drone may
    /// stray from its plan while tracking it. agent-sim's drones cut a corner by at most
    /// their speed × step / 2 (0.25 nu/s × 0.02 s / 2 = 0.0025 nu).
    pub tracking_margin_nu: f32,
}

impl Default for PlannerSettings {
    /// The coordinator's defaults (its flags' defaults): 10 refinement steps, 150 fallback
    /// steps, cruise 0.1 nu/s, limit 0.25 nu/s, horizon at least 4 s, 32 segments, a
    /// tracking margin of 0.0025 nu.
    fn default() -> Self {
        Self {
            thresholds: Thresholds::default(),
            refine_steps: 10,
            fallback_steps: 150,
            cruise_speed_nu_per_s: 0.1,
            max_speed_nu_per_s: 0.25,
            min_horizon_s: 4.0,
            segments: 32,
            tracking_margin_nu: 0.0025,
        }
    }
}

/// One agent of a round.
#[derive(Clone, Debug)]
pub struct RoundAgent {
    /// The agent.
    pub id: Id,
    /// Where it is going (nu).
    pub goal: Point,
    /// What it will fly if nothing changes (mission clock).
    pub committed: TimedTrajectory,
    /// The `seq` of our plan it flies toward `goal`, if it flies one.
    pub following: Option<u64>,
    /// Rounds in a row that could not give it a valid plan.
    pub failures: u32,
    /// It waits on the ground at its start: no obstacle to others until it takes off.
    pub grounded: bool,
    /// Our latest plan to it is not answered yet (it may not have reached it in time): it
    /// is not replanned until it answers, and [`RoundAgent::prior`] stays committed too.
    pub unconfirmed: bool,
    /// While [`RoundAgent::unconfirmed`]: the airborne motion it flew before that plan,
    /// which it keeps flying if the plan reaches it late (`None`: it was on the ground).
    /// Every plan for another agent is gated against it as well.
    pub prior: Option<TimedTrajectory>,
}

/// What a replanned agent is told.
#[derive(Clone, Debug, PartialEq)]
pub enum Decision {
    /// Fly this plan (passed the gate).
    Follow(TimedTrajectory),
    /// Hover at this position from the round's start on.
    Hold(Point),
    /// Keep flying the plan with this `seq`.
    KeepLast(u64),
}

/// The outcome of a round.
#[derive(Clone, Debug)]
pub struct RoundOutcome {
    /// The round's start on the mission clock (s): plans begin here.
    pub t0_s: f64,
    /// Per replanned agent (index into the round's agents): its decision and the
    /// candidate trajectory the planner made for it (even when it failed the gate).
    pub decisions: Vec<(usize, Decision, TimedTrajectory)>,
    /// Colliding pairs among the agents' truths before the round.
    pub conflicts_before: u32,
    /// Colliding pairs among the committed motion after the round.
    pub conflicts_after: u32,
    /// Environment collision rate after the round.
    pub ecr_after: f64,
    /// Inter-agent collision rate after the round.
    pub icr_after: f64,
    /// Whether the network ran (false without a model or above its agent limit).
    pub used_network: bool,
    /// Optimizer steps taken.
    pub steps: usize,
    /// Time in the network (s).
    pub network_s: f64,
}

impl RoundOutcome {
    /// Whether the round changed nothing (every agent keeps its plan).
    pub fn is_noop(&self) -> bool {
        self.decisions.is_empty()
    }
}

/// The scene, its distance fields, the model (if any) and the settings.
#[derive(Debug)]
pub struct Planner {
    scene: Scene,
    exact: ExactSdf,
    grid: GridSdf,
    occupancy: OccupancyGrid,
    ntm: Option<Ntm>,
    settings: PlannerSettings,
    /// The distances every plan keeps: the settings' thresholds plus the tracking margin.
    gate: Thresholds,
}

impl Planner {
    /// A planner for `scene`, with `ntm` when a model is loaded (else the optimizer alone).
    pub fn new(scene: Scene, ntm: Option<Ntm>, mut settings: PlannerSettings) -> Result<Self, PlannerError> {
        if let Some(m) = &ntm {
            settings.segments = m.meta().model.waypoints - 1;
        }
        let gate = Thresholds {
            safety_distance_nu: settings.thresholds.safety_distance_nu + settings.tracking_margin_nu,
            inter_distance_nu: settings.thresholds.inter_distance_nu + 2.0 * settings.tracking_margin_nu,
            ..settings.thresholds
        };
        let spec = MapSpec::with_safety(gate.safety_distance_nu);
        // A loaded model brings the grid SDF it reads its context from: shared, not rebuilt.
        let SceneMaps { exact, grid_sdf: grid, occupancy } = match &ntm {
            Some(m) => SceneMaps::build_reusing(&scene, &spec, m.grid_sdf().clone())?,
            None => SceneMaps::build(&scene, &spec)?,
        };
        // The gate's continuous checks skip exact queries far from obstacles.
        let exact = exact.with_bound_grid(std::sync::Arc::new(grid.clone()));
        Ok(Self { scene, exact, grid, occupancy, ntm, settings, gate })
    }

    /// The scene.
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// The scene's exact signed distance.
    pub fn sdf(&self) -> &ExactSdf {
        &self.exact
    }

    /// The settings in force.
    pub fn settings(&self) -> &PlannerSettings {
        &self.settings
    }

    /// The distances every plan keeps (the settings' thresholds plus the tracking margin).
    pub fn gate_thresholds(&self) -> &Thresholds {
        &self.gate
    }

    /// Which planner runs.
    pub fn kind(&self) -> PlannerKind {
        if self.ntm.is_some() { PlannerKind::Ntm } else { PlannerKind::OptimizerOnly }
    }

    /// Whether `p` keeps the safety distance plus the tracking margin from obstacles.
    pub fn is_free(&self, p: &Point) -> bool {
        self.exact.distance(p) >= self.gate.safety_distance_nu
    }

    fn optimizer(&self) -> Optimizer<'_> {
        let th = self.gate;
        let cfg = match self.ntm {
            Some(_) => OptimizerConfig::refinement(th),
            None => OptimizerConfig { thresholds: th, check_every: 5, ..OptimizerConfig::default() },
        };
        Optimizer::new(&self.grid, &self.exact, self.scene.bounds, cfg)
    }

    /// One round starting at mission time `t0_s` (see the module doc).
    /// The optimizer stops stepping at `deadline` (the gate still runs).
    pub fn round(
        &self,
        agents: &[RoundAgent],
        t0_s: f64,
        deadline: Option<Instant>,
    ) -> Result<RoundOutcome, PlannerError> {
        let th = self.gate;
        let n = agents.len();
        // Truths must cover every plan this round can make: an agent whose declared motion
        // ends (hovering) stays where it ended, and is checked there, for as long as the
        // longest horizon any agent could get.
        let longest_horizon_s = agents
            .iter()
            .map(|a| {
                let path = proposal_path(&a.committed.remainder(t0_s, t0_s), a.goal);
                path_length(&path) / self.settings.cruise_speed_nu_per_s
            })
            .fold(self.settings.min_horizon_s, f32::max);
        let until_s = agents
            .iter()
            .flat_map(|a| std::iter::once(&a.committed).chain(&a.prior))
            .map(TimedTrajectory::end_s)
            .fold(t0_s + f64::from(longest_horizon_s), f64::max);
        let mut truths: Vec<Trajectory> = agents.iter().map(|a| a.committed.remainder(t0_s, until_s)).collect();
        let grounded: Vec<bool> = agents.iter().map(|a| a.grounded).collect();
        let before = self.check(&truths, &grounded);
        let conflicts_before = before.pairs.len() as u32;
        let at_goal = |a: &RoundAgent, t: &Trajectory| (t.last().position - a.goal).norm() <= AT_GOAL_NU;
        let replan: Vec<bool> = (0..n)
            .map(|i| {
                !agents[i].unconfirmed
                    && (agents[i].following.is_none() || !before.valid(i) || !at_goal(&agents[i], &truths[i]))
            })
            .collect();
        let mut outcome = RoundOutcome {
            t0_s,
            decisions: Vec::new(),
            conflicts_before,
            conflicts_after: conflicts_before,
            ecr_after: rate(before.env.iter().filter(|&&e| e).count(), n),
            icr_after: rate(before.inter.iter().filter(|&&e| e).count(), n),
            used_network: false,
            steps: 0,
            network_s: 0.0,
        };
        if !replan.contains(&true) {
            return Ok(outcome);
        }

        // Proposals on one grid over a common horizon.
        let segments = self.settings.segments;
        // Agents that failed before search for a path around obstacles instead of a line.
        let escalated: Vec<bool> = (0..n).map(|i| replan[i] && agents[i].failures > 0).collect();
        let paths: Vec<Vec<Point>> = (0..n)
            .map(|i| {
                match escalated[i] {
                    true => self.search(truths[i].first().position, agents[i].goal),
                    false => None,
                }
                .unwrap_or_else(|| proposal_path(&truths[i], agents[i].goal))
            })
            .collect();
        let horizon_s = (0..n)
            .filter(|&i| replan[i])
            .map(|i| path_length(&paths[i]) / self.settings.cruise_speed_nu_per_s)
            .fold(self.settings.min_horizon_s, f32::max);
        // A* detours can be longer than any line: then the truths must reach further.
        let until_s = until_s.max(t0_s + f64::from(horizon_s));
        if until_s > truths.iter().map(|t| t0_s + f64::from(t.last().t_s)).fold(t0_s, f64::max) {
            truths = agents.iter().map(|a| a.committed.remainder(t0_s, until_s)).collect();
        }
        let priors: Vec<(usize, Trajectory)> = agents
            .iter()
            .enumerate()
            .filter_map(|(j, a)| Some((j, a.prior.as_ref()?.remainder(t0_s, until_s))))
            .collect();
        let proposals = Fleet {
            trajectories: (0..n)
                .map(|i| match replan[i] {
                    true => Trajectory::along_path(&paths[i], segments, 0.0, horizon_s),
                    false => sampled(&truths[i], segments, horizon_s),
                })
                .collect::<Result<_, _>>()?,
        };
        let mut input = proposals.clone();
        if let Some(ntm) = self.ntm.as_ref().filter(|m| n <= m.meta().n_max) {
            let t = Instant::now();
            let raw = ntm.coordinate(&proposals)?;
            outcome.network_s = t.elapsed().as_secs_f64();
            outcome.used_network = true;
            for (i, traj) in raw.trajectories.into_iter().enumerate() {
                if replan[i] && !escalated[i] {
                    input.trajectories[i] = traj;
                }
            }
        }
        let steps = if escalated.contains(&true) { self.settings.fallback_steps } else { self.settings.refine_steps };
        let refined = self.optimizer().refine_until(&input, &replan, steps, deadline)?;
        outcome.steps = refined.steps;
        let candidates = refined.fleet.trajectories;

        // The gate.
        let hover =
            |i: usize| TimedTrajectory::hover(truths[i].first().position, 0.0, (until_s - t0_s) as f32).trajectory;
        // What an agent that fails flies instead: its truth, when that can be kept (our
        // plan: keep_last; standing still: a hold is the same motion). Every other
        // committed motion was gated against it, so keeping it changes nothing for them,
        // even when a re-check of its remainder now flags it. Only an agent flying a path
        // of its own hovers where it is at t0 instead, and the candidates are checked
        // against that hover.
        let keeps_truth: Vec<bool> =
            (0..n).map(|i| agents[i].following.is_some() || is_stationary(&truths[i])).collect();
        let fallback = |i: usize| if keeps_truth[i] { truths[i].clone() } else { hover(i) };
        let mut committed: Vec<Trajectory> = truths.clone();
        let mut valid = vec![false; n];
        for i in (0..n).filter(|&i| replan[i]) {
            valid[i] = !env_collides(
                &candidates[i],
                &self.exact,
                &self.scene.bounds,
                th.safety_distance_nu,
                CheckMode::Continuous,
            ) && max_speed_nu_per_s(&candidates[i]) <= self.settings.max_speed_nu_per_s;
            committed[i] = if valid[i] { candidates[i].clone() } else { fallback(i) };
        }
        // Agents still on the ground after this round (not sent up) are no obstacles.
        let stays_down = |j: usize, valid: &[bool]| grounded[j] && !valid[j];
        let collides_with_others = |i: usize, committed: &[Trajectory], valid: &[bool]| {
            (0..n).any(|j| {
                j != i
                    && !stays_down(j, valid)
                    && pair_collides(&committed[i], &committed[j], &th, CheckMode::Continuous)
            }) || priors
                .iter()
                .any(|(j, prior)| *j != i && pair_collides(&committed[i], prior, &th, CheckMode::Continuous))
        };
        for i in (0..n).filter(|&i| replan[i] && !valid[i]) {
            tracing::debug!(agent = %agents[i].id, speed = max_speed_nu_per_s(&candidates[i]), "fails the environment or speed check");
        }
        // Agents on their pads give way first: they wait safely where they are, while an
        // airborne agent dropped for a take-off that then fails itself would hover in the
        // way of that take-off, and the two would hold each other forever.
        let conflicting = |on_pad: bool, committed: &[Trajectory], valid: &[bool]| {
            (0..n)
                .find(|&i| replan[i] && valid[i] && grounded[i] == on_pad && collides_with_others(i, committed, valid))
        };
        while let Some(i) = conflicting(true, &committed, &valid).or_else(|| conflicting(false, &committed, &valid)) {
            tracing::debug!(agent = %agents[i].id, "conflicts with a committed motion");
            valid[i] = false;
            committed[i] = fallback(i);
        }
        for i in (0..n).filter(|&i| replan[i]) {
            let decision = if valid[i] {
                Decision::Follow(TimedTrajectory { time_base_s: t0_s, trajectory: candidates[i].clone() })
            } else {
                match agents[i].following.filter(|_| keeps_truth[i]) {
                    Some(seq) => Decision::KeepLast(seq),
                    None => Decision::Hold(truths[i].first().position),
                }
            };
            outcome.decisions.push((
                i,
                decision,
                TimedTrajectory { time_base_s: t0_s, trajectory: candidates[i].clone() },
            ));
        }
        let down: Vec<bool> = (0..n).map(|j| stays_down(j, &valid)).collect();
        let after = self.check(&committed, &down);
        outcome.conflicts_after = after.pairs.len() as u32;
        outcome.ecr_after = rate(after.env.iter().filter(|&&e| e).count(), n);
        outcome.icr_after = rate(after.inter.iter().filter(|&&e| e).count(), n);
        Ok(outcome)
    }

    /// A* (shortcut) from `from` to `goal` keeping the safety distance, if one is found.
    fn search(&self, from: Point, goal: Point) -> Option<Vec<Point>> {
        let q = PathQuery {
            safety_nu: self.gate.safety_distance_nu,
            shortcut_slack_nu: SEARCH_SLACK_NU,
            max_expansions: SEARCH_EXPANSIONS,
        };
        plan_path(&self.occupancy, &self.exact, &from, &goal, &q).ok()
    }

    /// The continuous checks of `trajectories`, leaving out pairs with an agent on the
    /// ground (`grounded[i]`): it is not in the airspace.
    fn check(&self, trajectories: &[Trajectory], grounded: &[bool]) -> ntm_common::metrics::FleetCheck {
        let fleet = Fleet { trajectories: trajectories.to_vec() };
        let mut c = check_fleet(&fleet, &self.exact, &self.scene.bounds, &self.gate, CheckMode::Continuous);
        c.pairs.retain(|&(i, k)| !grounded[i] && !grounded[k]);
        c.inter = vec![false; trajectories.len()];
        for &(i, k) in &c.pairs {
            c.inter[i] = true;
            c.inter[k] = true;
        }
        c
    }
}

/// Whether `t` stays at one point (a hover, or waiting on a pad).
fn is_stationary(t: &Trajectory) -> bool {
    let first = t.first().position;
    t.waypoints().iter().all(|w| (w.position - first).norm() <= 1e-6)
}

fn rate(count: usize, of: usize) -> f64 {
    if of == 0 { 0.0 } else { count as f64 / of as f64 }
}

/// The path an agent would like to fly: its truth's positions (consecutive repeats
/// dropped), then its goal if the truth does not end there.
fn proposal_path(truth: &Trajectory, goal: Point) -> Vec<Point> {
    let mut path: Vec<Point> = Vec::with_capacity(truth.waypoints().len() + 1);
    for w in truth.waypoints() {
        if path.last().is_none_or(|p| (p - w.position).norm() > 1e-6) {
            path.push(w.position);
        }
    }
    if path.last().is_none_or(|p| (p - goal).norm() > AT_GOAL_NU) {
        path.push(goal);
    }
    if path.len() < 2 {
        path.push(goal);
    }
    path
}

fn path_length(path: &[Point]) -> f32 {
    path.windows(2).map(|w| (w[1] - w[0]).norm()).sum()
}

/// `truth` sampled at the grid's times `j·horizon/segments` (held at its ends).
fn sampled(
    truth: &Trajectory,
    segments: usize,
    horizon_s: f32,
) -> Result<Trajectory, ntm_common::trajectory::TrajectoryError> {
    let rows: Vec<Waypoint> = (0..=segments)
        .map(|j| {
            let t_s = horizon_s * j as f32 / segments as f32;
            Waypoint { t_s, position: truth.position_at(t_s) }
        })
        .collect();
    Trajectory::new(rows)
}

/// The fastest segment of `t` (nu/s).
pub fn max_speed_nu_per_s(t: &Trajectory) -> f32 {
    t.waypoints().windows(2).map(|w| (w[1].position - w[0].position).norm() / (w[1].t_s - w[0].t_s)).fold(0.0, f32::max)
}
