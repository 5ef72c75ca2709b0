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
//!    for an agent that an earlier round could not plan, the searches in parallel and none
//!    after the deadline), paced to be flyable (from the agent's entry velocity, speeding
//!    up evenly, slowing evenly to rest at the end: [`ramped_progress`]), the fixed
//!    agents' truths sampled on the grid.
//! 4. Per cluster ([`Grouping`]: replanned agents whose proposals come within reach of
//!    each other, with the fixed agents near them), the clusters in parallel: NTM
//!    de-conflict (Alg. 1, the proposals in place of lines), then the optimizer (Alg. 2,
//!    with the drones' kinematic limits as a term) moving only the cluster's replanned
//!    agents (`refine_steps`, or `fallback_steps` when an A* proposal is in the cluster).
//!    A quiet part of the fleet costs nothing here.
//! 5. The safety gate ([`Planner::safety_gate`]): continuous environment check, the
//!    kinematic limits ([`PlannerSettings::limits`]: speed, acceleration and corner cut
//!    of the curve a drone flies, from the velocity it has at `t0`), and continuous
//!    inter-agent checks against every other agent's committed motion (fixed agents'
//!    true waypoints, not their grid samples, and the prior motion of every agent that has
//!    not yet answered its latest plan). Agents taking off from their pads are dropped
//!    before airborne ones. An agent that fails keeps what it flies when it can
//!    (keep_last for our last plan; a hold when it stands still; a path of its own that
//!    the check before the round found clear, priors included): the others were gated
//!    against that motion, or checked against it before the round. Only an agent flying
//!    a path of its own that conflicts holds instead: it brakes along its path to rest
//!    ([`brake_along`]) and hovers there. Before the gate a fallback that would meet a
//!    fixed motion, a prior or an obstacle takes the agent's other fallback (a braking for
//!    its plan or path, or the path for a braking) where that is safer, and a take-off
//!    still on its pad whose place a braking needs is held there; after it, a fallback
//!    that is flown (its candidate failed) and meets a committed motion takes the other
//!    where that is clear of everything committed (`Planner::settle_fallbacks`,
//!    `Planner::settle_flown_fallbacks`). The agents that pass are checked again against
//!    the failed ones' motions until nothing changes.
//! 6. A decision per replanned agent (follow what passed, else keep_last, its own path
//!    or hold) and per take-off held on its pad (hold), and the collisions left among the
//!    committed motion.
//!
//! [`Planner::round`] runs these steps in order, one private method or function each.
//!
//! Nothing that failed a check is ever returned as [`Decision::Follow`].

use std::time::Instant;

use ntm_common::broad_phase::PairSearch;
use ntm_common::grid_sdf::GridSdf;
use ntm_common::kinematics::{
    Limits, Profile, brake_along, profile, ramp_share, ramped_progress, segment_velocities_nu_per_s,
};
use ntm_common::metrics::{
    CheckMode, FleetCheck, Thresholds, check_fleet_of, closest_approach_nu, env_collides, pair_collides,
};
use ntm_common::trajectory::TrajectoryError;
use ntm_common::{ExactSdf, Fleet, Point, Scene, TimedTrajectory, Trajectory, Vector, Waypoint};
use ntm_network::Ntm;
use ntm_planning::grid::OccupancyGrid;
use ntm_planning::optimizer::{KinematicTerm, Optimizer, OptimizerConfig};
use ntm_planning::search::astar::{PathQuery, plan_path};
use ntm_planning::{MapSpec, SceneMaps};
use ntm_wire::{Id, PlannerKind};
use rayon::prelude::*;

/// Distance under which an agent's trajectory is taken to end at its goal (nu).
const AT_GOAL_NU: f32 = 1e-3;
/// The fallback search's proposals keep this much beyond the safety distance (nu).
const SEARCH_SLACK_NU: f32 = 0.03;
/// The fallback search's expansion budget per agent.
const SEARCH_EXPANSIONS: usize = 400_000;
/// Share of the acceleration limit a proposal's ramps ask for (the optimizer's term aims
/// under 80 % of it).
const PROPOSAL_ACCELERATION_SHARE: f64 = 0.7;
/// The most time between two rows of a hold's braking (s).
const BRAKE_STEP_S: f32 = 0.25;
/// Time beyond a braking's end under which no hover row is added to it (s).
const HOVER_EPS_S: f32 = 1e-3;
/// The most passes [`Planner::settle_fallbacks`] makes over the fallbacks.
const SETTLE_PASSES: usize = 8;
/// Mission time the gate keeps a candidate's agent at its last row after the end, beyond
/// its last segment's duration (s): a flier comes to rest half a segment after the last
/// row (its last corner, [`ntm_common::kinematics`]), settles there and lands. A plan's
/// end is no place to pass the moment it ends.
pub use ntm_wire::LANDING_S;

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
    /// A fault injected by a test (the fail point `coordinator::round`).
    #[error("a fault injected by a test")]
    Injected,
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
    /// Acceleration no corner of a plan may ask for (nu/s²): the drones' limit.
    pub max_acceleration_nu_per_s2: f32,
    /// Shortest planning horizon (s).
    pub min_horizon_s: f32,
    /// Optimizer steps when a round replans an agent that failed before (its proposal is
    /// then an A* path instead of a line).
    pub fallback_steps: usize,
    /// Segments per planned trajectory (the model's waypoints − 1 when a model is loaded).
    pub segments: usize,
    /// Distance the planner keeps beyond the safety distances (nu; beyond the distance to
    /// obstacles once, beyond the distance between agents twice): how far a drone may
    /// stray from its plan while tracking it: the largest corner cut a plan may ask for
    /// ([`PlannerSettings::limits`]; a drone that blends its corners strays that far from
    /// the waypoints). agent-sim's drones, which fly the blends, stay within it (the main
    /// job: 0.0020 nu at most).
    pub tracking_margin_nu: f32,
    /// How the optimizer and the gate find the pairs of agents to check (the broad phase;
    /// all pairs as the benchmarks' baseline).
    pub pairs: PairSearch,
    /// How a round groups the agents it replans for the network and the optimizer.
    pub grouping: Grouping,
}

/// How a round groups the agents it replans for the network and the optimizer (step 4).
/// The gate always checks the whole fleet: grouping changes what is planned together,
/// never what is allowed.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub enum Grouping {
    /// Independent clusters, planned in parallel: replanned agents whose proposals come
    /// within the gate's inter-agent distance plus `slack_nu` of each other are one
    /// cluster (and so, transitively, are their clusters), with every fixed agent that
    /// comes within that reach of one of them as a constraint. `slack_nu` is how far the
    /// network and the optimizer may move a proposal: agents of two clusters whose plans
    /// still meet are caught by the gate, and planned together by the next round.
    Clusters {
        /// Added to the inter-agent distance (nu).
        slack_nu: f32,
    },
    /// The whole fleet at once (the benchmarks' baseline).
    WholeFleet,
}

impl Default for Grouping {
    /// Clusters with 0.2 nu of slack: what the network and ten refinement steps move a
    /// proposal by, as measured (the round bench's joining drones: with 0.1 nu, 5 of 17
    /// were cleared where the whole fleet at once cleared 11; with 0.2, 0.3 and 0.5 nu as
    /// many as the whole fleet).
    fn default() -> Self {
        Self::Clusters { slack_nu: 0.2 }
    }
}

impl Default for PlannerSettings {
    /// The coordinator's defaults (its flags' defaults): 10 refinement steps, 150 fallback
    /// steps, cruise 0.1 nu/s, limits 0.25 nu/s and 0.05 nu/s² (5 m/s² in Building Forest,
    /// 100 m per nu), horizon at least 4 s, 32 segments, a tracking margin of 0.0025 nu,
    /// the broad phase and clusters.
    fn default() -> Self {
        Self {
            thresholds: Thresholds::default(),
            refine_steps: 10,
            fallback_steps: 150,
            cruise_speed_nu_per_s: 0.1,
            max_speed_nu_per_s: 0.25,
            max_acceleration_nu_per_s2: ntm_common::kinematics::DEFAULT_MAX_ACCELERATION_NU_PER_S2,
            min_horizon_s: 4.0,
            segments: 32,
            tracking_margin_nu: 0.0025,
            pairs: PairSearch::default(),
            grouping: Grouping::default(),
        }
    }
}

impl PlannerSettings {
    /// The kinematic limits every plan keeps: the speed and acceleration limits, and a
    /// corner cut of at most the tracking margin.
    pub fn limits(&self) -> Limits {
        Limits {
            max_speed_nu_per_s: self.max_speed_nu_per_s,
            max_acceleration_nu_per_s2: self.max_acceleration_nu_per_s2,
            max_corner_cut_nu: self.tracking_margin_nu,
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
    /// It still waits on its pad for a take-off of ours that begins at this mission time
    /// (s), and can be told: a hold with a time base at or before it keeps the agent there
    /// (a fallback that needs its place then gets it: `Planner::settle_fallbacks`).
    /// `None` when not known for sure.
    pub take_off_s: Option<f64>,
}

/// What a replanned agent is told.
#[derive(Clone, Debug, PartialEq)]
pub enum Decision {
    /// Fly this plan (passed the gate).
    Follow(TimedTrajectory),
    /// Hover from the round's start on (time base: the round's start): where it is, two
    /// rows at one point; or, flying a path of its own, once braked to rest along it
    /// ([`brake_along`]: no drone stops on the spot).
    Hold(TimedTrajectory),
    /// Keep flying the plan with this `seq`.
    KeepLast(u64),
    /// Keep flying the path of its own it flies (it follows none of our plans, and that
    /// path is clear of every committed motion): nothing is sent, and it is planned again
    /// next round.
    KeepOwnPath,
}

impl Decision {
    /// A hold where the agent is, `here`, from `t0_s` (mission s): two rows at one point.
    fn hover(here: Point, t0_s: f64) -> Self {
        Decision::Hold(TimedTrajectory::hover(here, t0_s, 1.0))
    }
}

/// What a round decided for one replanned agent.
#[derive(Clone, Debug, PartialEq)]
pub struct AgentDecision {
    /// The agent: its index into the round's agents.
    pub index: usize,
    /// What it is told.
    pub decision: Decision,
    /// The trajectory the planner made for it (time base: the round's start), kept even
    /// when it failed the gate: the plan service returns it with `valid: false`.
    pub candidate: TimedTrajectory,
    /// What the gate found of `candidate` ([`GateVerdict::Passed`] for a follow).
    pub verdict: GateVerdict,
}

/// The outcome of a round.
#[derive(Clone, Debug)]
pub struct RoundOutcome {
    /// The round's start on the mission clock (s): plans begin here.
    pub t0_s: f64,
    /// Per replanned agent, in the order of the round's agents.
    pub decisions: Vec<AgentDecision>,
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

    /// A round at `t0_s` that has replanned nobody (yet): the fleet as `before` found it.
    fn unchanged(t0_s: f64, before: &FleetCheck) -> Self {
        let mut outcome = Self {
            t0_s,
            decisions: Vec::new(),
            conflicts_before: before.pairs.len() as u32,
            conflicts_after: 0,
            ecr_after: 0.0,
            icr_after: 0.0,
            used_network: false,
            steps: 0,
            network_s: 0.0,
        };
        outcome.record_after(before);
        outcome
    }

    /// Records the collisions among the committed motion after the round.
    fn record_after(&mut self, after: &FleetCheck) {
        let n = after.env.len();
        self.conflicts_after = after.pairs.len() as u32;
        self.ecr_after = rate(after.env.iter().filter(|&&e| e).count(), n);
        self.icr_after = rate(after.inter.iter().filter(|&&e| e).count(), n);
    }
}

/// One agent as the safety gate ([`Planner::safety_gate`]) sees it. Every trajectory is
/// in the scene frame (nu), its times relative to the round's start `t0` (s).
#[derive(Clone, Copy, Debug)]
pub struct GateAgent<'a> {
    /// The trajectory the round planned for it: up for the gate. `None` for a fixed agent
    /// (not replanned), which keeps `fallback`.
    pub candidate: Option<&'a Trajectory>,
    /// What it flies unless its candidate passes: a fixed agent's committed motion; for a
    /// replanned agent, the motion it keeps or holds when refused.
    pub fallback: &'a Trajectory,
    /// It waits on its pad: no obstacle to the others unless its candidate passes (which
    /// sends it up).
    pub grounded: bool,
    /// Motion it may still fly instead of `fallback` (it has not answered its latest plan):
    /// every other candidate keeps clear of it too.
    pub prior: Option<&'a Trajectory>,
    /// Its velocity when the candidate would take over at `t0` (nu/s): what its committed
    /// motion flies then (zero on a pad or in a hover). The candidate's first corner
    /// starts from it.
    pub entry_nu_per_s: Vector,
}

/// The safety gate's verdict on one agent.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GateVerdict {
    /// Not replanned: its fallback stays committed (the others were gated against it).
    Fixed,
    /// Its candidate passed every check: it may follow it.
    Passed,
    /// Its candidate fails on its own: the environment check or the kinematic limits.
    Unsafe,
    /// Its candidate comes too close to another agent's committed motion or prior.
    Conflicts,
}

/// What the safety gate decided, per agent in the order of its input.
#[derive(Clone, Debug)]
pub struct Gated {
    /// Its verdict.
    pub verdicts: Vec<GateVerdict>,
    /// What it is committed to fly after the round: its candidate where that passed, its
    /// fallback elsewhere (times relative to `t0`, nu).
    pub committed: Vec<Trajectory>,
    /// It stays on its pad after the round (grounded and not sent up): no obstacle.
    pub stays_down: Vec<bool>,
}

/// The scene, its distance fields, the model (if any) and the settings.
#[derive(Debug)]
pub struct Planner {
    /// The scene: its bounds are the flyable volume.
    scene: Scene,
    /// The exact signed distance: the gate's and the optimizer's collision checks.
    exact: ExactSdf,
    /// The grid signed distance: the optimizer's gradients (and the model's context).
    grid: GridSdf,
    /// The occupancy grid the fallback search plans on.
    occupancy: OccupancyGrid,
    /// The model, if one is loaded (else the optimizer alone).
    ntm: Option<Ntm>,
    /// The settings in force (`segments` from the model when one is loaded).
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
        let kinematics = Some(KinematicTerm::for_limits(self.settings.limits()));
        let cfg = OptimizerConfig { pairs: self.settings.pairs, kinematics, ..cfg };
        Optimizer::new(&self.grid, &self.exact, self.scene.bounds, cfg)
    }

    /// One round starting at mission time `t0_s` (see the module doc for its steps).
    /// The optimizer stops stepping at `deadline` (the gate still runs).
    pub fn round(
        &self,
        agents: &[RoundAgent],
        t0_s: f64,
        deadline: Option<Instant>,
    ) -> Result<RoundOutcome, PlannerError> {
        let grounded: Vec<bool> = agents.iter().map(|a| a.grounded).collect();
        let mut truths = self.truths(agents, t0_s);
        let before = self.check(&truths.trajectories, &grounded);
        let replan = who_is_replanned(agents, &truths.trajectories, &before);
        let mut outcome = RoundOutcome::unchanged(t0_s, &before);
        if !replan.contains(&true) {
            return Ok(outcome);
        }
        let entries: Vec<Vector> = truths.trajectories.iter().map(entry_velocity_nu_per_s).collect();
        let proposals = self.proposals(agents, &replan, &entries, &mut truths, deadline)?;
        let candidates = self.refine(&proposals, &replan, &entries, deadline, &mut outcome)?;
        // Step 5: the gate, against the fixed agents' truths, the fallbacks and the priors.
        let span_s = (truths.until_s - t0_s) as f32;
        let priors: Vec<Option<Trajectory>> =
            agents.iter().map(|a| Some(a.prior.as_ref()?.remainder(t0_s, truths.until_s))).collect();
        let fallbacks: Vec<Option<Fallback>> = (0..agents.len())
            .map(|i| {
                let truth = &truths.trajectories[i];
                let own_path_clear = || before.valid(i) && self.clear_of_priors(truth, i, &priors);
                replan[i].then(|| self.fallback(&agents[i], truth, own_path_clear, t0_s, span_s))
            })
            .collect();
        let mut set =
            self.settle_fallbacks(agents, &truths.trajectories, &replan, &before, &priors, t0_s, span_s, fallbacks);
        let gate_agents: Vec<GateAgent<'_>> = (0..agents.len())
            .map(|i| GateAgent {
                candidate: replan[i].then_some(&candidates[i]),
                fallback: set.chosen[i].as_ref().map_or(&truths.trajectories[i], |f| &f.motion),
                grounded: grounded[i],
                prior: priors[i].as_ref(),
                entry_nu_per_s: entries[i],
            })
            .collect();
        let mut gated = self.safety_gate(&gate_agents);
        log_refusals(agents, &candidates, &entries, &gate_agents, &gated);
        // A take-off waits on its pad only for fallbacks that are flown (every candidate
        // was gated against the take-off all the same); then it stays down.
        let held: Vec<bool> =
            set.needed_by.iter().map(|by| by.iter().any(|&i| gated.verdicts[i] != GateVerdict::Passed)).collect();
        let stays_down: Vec<bool> = gated.stays_down.iter().zip(&held).map(|(&down, &held)| down || held).collect();
        self.settle_flown_fallbacks(agents, &truths, &replan, &priors, &stays_down, &mut set, &mut gated);
        outcome.decisions = decisions(candidates, set.chosen, &gated.verdicts, &held, &truths.trajectories, t0_s);
        let after = match truths.extended {
            false => self.check_after(&before, &gated.committed, &stays_down, &replan),
            true => self.check(&gated.committed, &stays_down),
        };
        outcome.record_after(&after);
        Ok(outcome)
    }

    /// Step 1: every agent's truth from `t0_s` on.
    fn truths(&self, agents: &[RoundAgent], t0_s: f64) -> Truths {
        // Truths must cover every plan this round can make: an agent whose declared motion
        // ends (hovering) stays where it ended, and is checked there, for as long as the
        // longest horizon any agent could get.
        let longest_horizon_s = agents
            .iter()
            .map(|a| self.flight_time_s(&proposal_path(&a.committed.remainder(t0_s, t0_s), a.goal)))
            .fold(self.settings.min_horizon_s, f32::max);
        let until_s = agents
            .iter()
            .flat_map(|a| std::iter::once(&a.committed).chain(&a.prior))
            .map(TimedTrajectory::end_s)
            .fold(t0_s + f64::from(longest_horizon_s), f64::max);
        let trajectories = agents.iter().map(|a| a.committed.remainder(t0_s, until_s)).collect();
        Truths { t0_s, until_s, trajectories, extended: false }
    }

    /// Step 3: proposals on one grid over a common horizon (the truths are extended to
    /// cover it); an agent that failed before searches for its path, unless `deadline`
    /// has passed. A replanned agent's path is paced from its entry velocity `entries[i]`
    /// (nu/s) to rest at the end.
    fn proposals(
        &self,
        agents: &[RoundAgent],
        replan: &[bool],
        entries: &[Vector],
        truths: &mut Truths,
        deadline: Option<Instant>,
    ) -> Result<Proposals, PlannerError> {
        let segments = self.settings.segments;
        // Agents that failed before search for a path around obstacles instead of a line.
        let escalated: Vec<bool> = agents.iter().zip(replan).map(|(a, &r)| r && a.failures > 0).collect();
        // The searches run in parallel, and none starts after the deadline (that agent's
        // proposal is then its line, as in its first round).
        let in_time = || deadline.is_none_or(|d| Instant::now() < d);
        let paths: Vec<Option<Vec<Point>>> = (0..agents.len())
            .into_par_iter()
            .map(|i| {
                replan[i].then(|| {
                    match escalated[i] && in_time() {
                        true => self.search(truths.trajectories[i].first().position, agents[i].goal),
                        false => None,
                    }
                    .unwrap_or_else(|| proposal_path(&truths.trajectories[i], agents[i].goal))
                })
            })
            .collect();
        let horizon_s =
            paths.iter().flatten().map(|p| self.flight_time_s(p)).fold(self.settings.min_horizon_s, f32::max);
        // A* detours can be longer than any line: then the truths must reach further.
        truths.reach(agents, truths.t0_s + f64::from(horizon_s));
        let trajectories = paths
            .iter()
            .zip(&truths.trajectories)
            .zip(entries)
            .map(|((path, truth), entry)| match path {
                Some(path) => self.paced(path, *entry, horizon_s),
                None => sampled(truth, segments, horizon_s),
            })
            .collect::<Result<_, _>>()?;
        Ok(Proposals { fleet: Fleet { trajectories }, escalated })
    }

    /// Step 4, per group of agents (clusters, see [`Grouping`]), the groups in parallel:
    /// NTM de-conflict on the group, then the optimizer moving only its replanned agents.
    /// Records in `outcome` the network's time (summed over the groups), whether it ran for
    /// any, and the most steps a group took; returns every agent's candidate (times
    /// relative to `t0`).
    fn refine(
        &self,
        proposals: &Proposals,
        replan: &[bool],
        entries: &[Vector],
        deadline: Option<Instant>,
        outcome: &mut RoundOutcome,
    ) -> Result<Vec<Trajectory>, PlannerError> {
        let groups = match self.settings.grouping {
            Grouping::Clusters { slack_nu } => {
                clusters(&proposals.fleet, replan, self.gate.inter_distance_nu + slack_nu, self.settings.pairs)
            }
            Grouping::WholeFleet => vec![(0..replan.len()).collect()],
        };
        let refined: Vec<Result<GroupRefined, PlannerError>> =
            groups.par_iter().map(|members| self.refine_group(proposals, replan, entries, members, deadline)).collect();
        let mut candidates = proposals.fleet.trajectories.clone();
        for (members, group) in groups.iter().zip(refined) {
            let group = group?;
            outcome.network_s += group.network_s;
            outcome.used_network |= group.used_network;
            outcome.steps = outcome.steps.max(group.steps);
            for (&i, trajectory) in members.iter().zip(group.trajectories) {
                if replan[i] {
                    candidates[i] = trajectory;
                }
            }
        }
        Ok(candidates)
    }

    /// Step 4 for the agents `members` (indices into the round, ascending): the network on
    /// them (when a model is loaded and they are within its agent limit), its output in
    /// place of the replanned agents' line proposals, then the optimizer moving only the
    /// replanned ones (`refine_steps`, or `fallback_steps` when one has an A* proposal),
    /// each from its entry velocity (`entries`, per agent of the round).
    fn refine_group(
        &self,
        proposals: &Proposals,
        replan: &[bool],
        entries: &[Vector],
        members: &[usize],
        deadline: Option<Instant>,
    ) -> Result<GroupRefined, PlannerError> {
        let fleet = Fleet { trajectories: members.iter().map(|&i| proposals.fleet.trajectories[i].clone()).collect() };
        let movable: Vec<bool> = members.iter().map(|&i| replan[i]).collect();
        let escalated: Vec<bool> = members.iter().map(|&i| proposals.escalated[i]).collect();
        let mut input = fleet.clone();
        let (mut network_s, mut used_network) = (0.0, false);
        if let Some(ntm) = self.ntm.as_ref().filter(|m| members.len() <= m.meta().n_max) {
            let t = Instant::now();
            let raw = ntm.coordinate(&fleet)?;
            network_s = t.elapsed().as_secs_f64();
            used_network = true;
            for (k, trajectory) in raw.trajectories.into_iter().enumerate() {
                if movable[k] && !escalated[k] {
                    // The first segment stays the proposal's: it continues the agent's
                    // velocity, which the network does not know.
                    input.trajectories[k] = with_second_row_of(trajectory, &fleet.trajectories[k])?;
                }
            }
        }
        let steps = match escalated.contains(&true) {
            true => self.settings.fallback_steps,
            false => self.settings.refine_steps,
        };
        let entries: Vec<Vector> = members.iter().map(|&i| entries[i]).collect();
        let refined = self.optimizer().refine_from(&input, &movable, &entries, steps, deadline)?;
        Ok(GroupRefined { trajectories: refined.fleet.trajectories, network_s, used_network, steps: refined.steps })
    }

    /// Step 5, the safety gate: which candidates may be followed.
    ///
    /// # Behaviour
    /// A candidate passes when it keeps the safety distance plus the tracking margin from
    /// obstacles and stays in bounds (continuous check), keeps the kinematic limits from
    /// its agent's entry velocity ([`PlannerSettings::limits`]), and
    /// keeps the inter-agent distance (continuous check) from every other agent's
    /// committed motion and from every other agent's prior. An agent that stays on its pad
    /// (grounded, and not sent up) is no obstacle. A candidate that fails is replaced by
    /// its agent's fallback, and the candidates that passed are checked again against it
    /// until nothing changes; candidates that take off from a pad are dropped before
    /// airborne ones. Last, an airborne agent dropped whose candidate is clear of every
    /// motion then committed (a fallback where it was dropped for it) is taken back, in
    /// input order. In every check a candidate's agent stays at its last row for its last
    /// segment's duration and [`LANDING_S`] after its end ([`landing_held`]).
    ///
    /// # Arguments
    /// `agents`: every agent of the round, replanned or fixed (see [`GateAgent`]).
    ///
    /// # Returns
    /// Per agent, in input order: its verdict, what it is committed to fly (a candidate
    /// that passed, held at its end as checked), whether it stays down. Nothing that failed
    /// a check is [`GateVerdict::Passed`].
    pub fn safety_gate(&self, agents: &[GateAgent<'_>]) -> Gated {
        let th = self.gate;
        let held: Vec<Option<Trajectory>> = agents.iter().map(|a| a.candidate.map(landing_held)).collect();
        let agents: Vec<GateAgent<'_>> =
            agents.iter().zip(&held).map(|(a, h)| GateAgent { candidate: h.as_ref(), ..*a }).collect();
        let agents = &agents[..];
        let mut verdicts: Vec<GateVerdict> = agents
            .iter()
            .map(|a| match a.candidate {
                None => GateVerdict::Fixed,
                Some(c) if self.passes_alone(c, a.entry_nu_per_s) => GateVerdict::Passed,
                Some(_) => GateVerdict::Unsafe,
            })
            .collect();
        let mut committed: Vec<Trajectory> = agents
            .iter()
            .zip(&verdicts)
            .map(|(a, v)| match (v, a.candidate) {
                (GateVerdict::Passed, Some(c)) => c.clone(),
                _ => a.fallback.clone(),
            })
            .collect();
        // Agents still on the ground after this round (not sent up) are no obstacles.
        let down = |j: usize, verdicts: &[GateVerdict]| agents[j].grounded && verdicts[j] != GateVerdict::Passed;
        let near = gate_neighbours(agents, th.inter_distance_nu, self.settings.pairs);
        // Per agent and neighbour: whether their motions collide (the neighbour's committed
        // motion, or its prior), whoever is down. Only a refusal changes a motion, and
        // then only the refused agent's pairs are checked again.
        let meets = |t: &Trajectory, n: Near, committed: &[Trajectory]| match n {
            Near::Agent(j) => pair_collides(t, &committed[j], &th, CheckMode::Continuous),
            Near::Prior(j) => agents[j].prior.is_some_and(|p| pair_collides(t, p, &th, CheckMode::Continuous)),
        };
        let hit = |i: usize, n: Near, committed: &[Trajectory]| meets(&committed[i], n, committed);
        let mut hits: Vec<Vec<bool>> = (0..agents.len())
            .map(|i| match verdicts[i] {
                GateVerdict::Passed => near[i].iter().map(|&n| hit(i, n, &committed)).collect(),
                _ => Vec::new(), // never looked at: only agents that passed can be refused
            })
            .collect();
        let collides = |i: usize, hits: &[Vec<bool>], verdicts: &[GateVerdict]| {
            verdicts[i] == GateVerdict::Passed
                && near[i].iter().zip(&hits[i]).any(|(&n, &h)| h && !matches!(n, Near::Agent(j) if down(j, verdicts)))
        };
        let mut colliding: Vec<bool> = (0..agents.len()).map(|i| collides(i, &hits, &verdicts)).collect();
        // Agents on their pads give way first: they wait safely where they are, while an
        // airborne agent dropped for a take-off that then fails itself would hover in the
        // way of that take-off, and the two would hold each other forever. (As if every
        // agent were checked again after every refusal.)
        let first = |on_pad: bool, colliding: &[bool]| {
            (0..agents.len()).find(|&i| colliding[i] && agents[i].grounded == on_pad)
        };
        while let Some(i) = first(true, &colliding).or_else(|| first(false, &colliding)) {
            verdicts[i] = GateVerdict::Conflicts;
            committed[i] = agents[i].fallback.clone();
            colliding[i] = false;
            for &n in &near[i] {
                let Near::Agent(j) = n else { continue };
                if verdicts[j] == GateVerdict::Passed {
                    if let Some(k) = near[j].iter().position(|&m| matches!(m, Near::Agent(a) if a == i)) {
                        hits[j][k] = hit(j, Near::Agent(i), &committed);
                    }
                    colliding[j] = collides(j, &hits, &verdicts);
                }
            }
        }
        // Refusals go by index, so of two airborne agents whose candidates meet the first is
        // refused, and the second may then meet the first's fallback and be refused too,
        // where refusing the second alone would have cleared the first: the same round
        // after round, both held for good. So an airborne agent refused is taken back when
        // its candidate is clear of every motion now committed: its own pairs are checked,
        // and the others, whose motions do not change, stay as clear as they were.
        for i in 0..agents.len() {
            let Some(c) = agents[i].candidate else { continue };
            if verdicts[i] != GateVerdict::Conflicts || agents[i].grounded {
                continue;
            }
            if near[i].iter().all(|&n| matches!(n, Near::Agent(j) if down(j, &verdicts)) || !meets(c, n, &committed)) {
                verdicts[i] = GateVerdict::Passed;
                committed[i] = c.clone();
            }
        }
        let stays_down = (0..agents.len()).map(|j| down(j, &verdicts)).collect();
        Gated { verdicts, committed, stays_down }
    }

    /// Whether `t`, entered at `entry_nu_per_s`, passes the checks that need no other
    /// agent: the continuous environment check and the kinematic limits.
    fn passes_alone(&self, t: &Trajectory, entry_nu_per_s: Vector) -> bool {
        !self.env_collides(t) && self.settings.limits().admits(&profile(t, entry_nu_per_s))
    }

    /// What `agent` flies if its candidate fails (its truth `truth` from `t0_s` on): its
    /// truth, when that can be kept (our plan: keep_last; standing still: a hold is the
    /// same motion; a path of its own that `own_path_clear` finds clear of every committed
    /// motion and prior: nothing is sent). Every other committed motion was gated against
    /// our plans when they were committed, and the check before the round found the own
    /// path clear of all of them, so keeping it changes nothing for them. Only an agent
    /// flying a path of its own that comes too close to an obstacle or another motion is
    /// told to hold: it brakes along that path to rest and hovers there (for `span_s` from
    /// `t0_s`). Either may then give way to the other ([`Self::settle_fallbacks`]).
    fn fallback(
        &self,
        agent: &RoundAgent,
        truth: &Trajectory,
        own_path_clear: impl FnOnce() -> bool,
        t0_s: f64,
        span_s: f32,
    ) -> Fallback {
        if agent.following.is_some() || truth.is_stationary() || own_path_clear() {
            return Fallback::kept(agent, truth, t0_s);
        }
        self.braking(truth, t0_s, span_s)
    }

    /// A hold for an agent flying `truth` (from `t0_s` on), a new motion: it brakes along
    /// its path to rest ([`brake_along`]) and hovers there until `span_s`; at rest now (it
    /// would move later), it hovers where it is.
    fn braking(&self, truth: &Trajectory, t0_s: f64, span_s: f32) -> Fallback {
        self.braking_after(truth, 0, t0_s, span_s)
            .unwrap_or_else(|| Fallback::hover(truth.first().position, t0_s, span_s))
    }

    /// A hold for an agent flying `truth` (from `t0_s` on) that flies on along it to its
    /// waypoint `k` and brakes from there to rest along the rest of it ([`brake_along`]),
    /// then hovers until `span_s`: with `k = 0`, [`Self::braking`]. `None` where the agent
    /// stands still at waypoint `k` (or `truth` has no such waypoint).
    fn braking_after(&self, truth: &Trajectory, k: usize, t0_s: f64, span_s: f32) -> Option<Fallback> {
        let w = truth.waypoints();
        let rest = Trajectory::new(w.get(k..)?.to_vec()).ok()?;
        let deceleration = PROPOSAL_ACCELERATION_SHARE as f32 * self.settings.max_acceleration_nu_per_s2;
        let braking = brake_along(&rest, deceleration, BRAKE_STEP_S)?;
        let rows: Vec<Waypoint> = w[..k].iter().chain(braking.waypoints()).copied().collect();
        let hold = Trajectory::new(rows).ok()?;
        let stop_s = hold.last().t_s;
        let motion = if span_s > stop_s + HOVER_EPS_S { hold.held_for(span_s - stop_s) } else { hold.clone() };
        Some(Fallback {
            decision: Decision::Hold(TimedTrajectory { time_base_s: t0_s, trajectory: hold }),
            motion,
            new: true,
        })
    }

    /// Whether agent `i`'s `truth` keeps the inter-agent distance from every other agent's
    /// prior (`priors[j]`, times relative to `t0`): the motions the check before the round
    /// does not see, which an agent may still fly until it answers its latest plan.
    fn clear_of_priors(&self, truth: &Trajectory, i: usize, priors: &[Option<Trajectory>]) -> bool {
        priors
            .iter()
            .enumerate()
            .filter(|&(j, _)| j != i)
            .filter_map(|(_, p)| p.as_ref())
            .all(|p| !pair_collides(truth, p, &self.gate, CheckMode::Continuous))
    }

    /// Step 5, before the gate: fits each fallback to what is flown for sure. The gate
    /// checks the candidates against the fallbacks, but nothing checks a fallback against
    /// the motions fixed before the round: a braking was gated against no other motion (it
    /// can stop an agent where a fixed plan, cleared against the path it flies, crosses
    /// later). (Fallbacks that meet each other are made to fit after the gate, when it is
    /// known which are flown: [`Self::settle_flown_fallbacks`].)
    ///
    /// # Behaviour
    /// Each airborne replanned agent's fallback is checked (broad phase, then continuous
    /// checks) against the fixed agents' truths (agents on their pads are no obstacles),
    /// the priors and (a braking) the obstacles. One that comes too close gives way to its
    /// other fallback (its truth kept for a braking, a braking for its truth) where that
    /// one is safer, the other replanned agents' fallbacks now counted too: clear; else
    /// clear once fixed agents still waiting on their pads for a take-off that begins at
    /// or after `t0_s` are held there (a hold with the round's time base replaces that
    /// take-off; sent only if the agent's candidate then fails the gate, which takes the
    /// take-off as an obstacle all the same); else meeting only priors and other fallbacks,
    /// which may not be flown, while a fixed agent flies its motion and an obstacle stays.
    /// Repeated until nothing changes (at most [`SETTLE_PASSES`] times); a fallback that
    /// still meets a fixed motion or an obstacle is sent all the same and logged.
    #[allow(clippy::too_many_arguments)] // one round's state, each piece a step's output
    fn settle_fallbacks(
        &self,
        agents: &[RoundAgent],
        truths: &[Trajectory],
        replan: &[bool],
        before: &FleetCheck,
        priors: &[Option<Trajectory>],
        t0_s: f64,
        span_s: f32,
        mut chosen: Vec<Option<Fallback>>,
    ) -> FallbackSet {
        let n = agents.len();
        let wanted: Vec<bool> = (0..n).map(|i| replan[i] && !agents[i].grounded).collect();
        let mut other: Vec<Option<Fallback>> = (0..n)
            .map(|i| {
                let f = chosen[i].as_ref().filter(|_| wanted[i])?;
                match f.new {
                    true => Some(Fallback::kept(&agents[i], &truths[i], t0_s)),
                    false => (!truths[i].is_stationary()).then(|| self.braking(&truths[i], t0_s, span_s)),
                }
            })
            .collect();
        let mut needed_by = vec![Vec::new(); n];
        if !wanted.contains(&true) {
            return FallbackSet { chosen, other, needed_by };
        }
        let holdable: Vec<bool> =
            (0..n).map(|j| !replan[j] && agents[j].take_off_s.is_some_and(|s| s >= t0_s)).collect();
        let th = self.gate;
        let priors: Vec<Option<&Trajectory>> = priors.iter().map(Option::as_ref).collect();
        // Both fallbacks of each agent: the neighbours stay the same from pass to pass.
        let motions: Vec<Vec<&Trajectory>> = (0..n)
            .map(|j| match (&chosen[j], &other[j]) {
                _ if agents[j].grounded => Vec::new(),
                (Some(f), o) => std::iter::once(&f.motion).chain(o.as_ref().map(|o| &o.motion)).collect(),
                (None, _) => vec![&truths[j]],
            })
            .collect();
        let near = neighbours(motions, &priors, &wanted, th.inter_distance_nu, self.settings.pairs);
        let mut held = vec![false; n];
        // How surely agent `i`'s fallback `f` meets another motion (the other replanned
        // agents' `chosen` fallbacks counted only if given).
        let risk = |i: usize, f: &Fallback, held: &[bool], chosen: Option<&[Option<Fallback>]>| {
            let collides = |other: &Trajectory| pair_collides(&f.motion, other, &th, CheckMode::Continuous);
            let in_obstacle = match f.new {
                true => self.env_collides(&f.motion),
                false => before.env[i],
            };
            let mut risk = if in_obstacle { Risk::Sure } else { Risk::Clear };
            for &m in &near[i] {
                let hit = match m {
                    Near::Agent(j) if agents[j].grounded || held[j] => None,
                    Near::Agent(j) if replan[j] => match chosen.and_then(|c| c[j].as_ref()) {
                        Some(g) => collides(&g.motion).then_some(Risk::Unsure),
                        None => None,
                    },
                    Near::Agent(j) if holdable[j] => collides(&truths[j]).then_some(Risk::Pads),
                    Near::Agent(j) => collides(&truths[j]).then_some(Risk::Sure),
                    Near::Prior(j) => priors[j].is_some_and(collides).then_some(Risk::Unsure),
                };
                risk = risk.max(hit.unwrap_or(Risk::Clear));
            }
            risk
        };
        // The take-offs on their pads in the way of `f`.
        let pads_hit = |i: usize, f: &Fallback, held: &[bool]| -> Vec<usize> {
            near[i]
                .iter()
                .filter_map(|&m| match m {
                    Near::Agent(j) if holdable[j] && !held[j] => Some(j),
                    _ => None,
                })
                .filter(|&j| pair_collides(&f.motion, &truths[j], &th, CheckMode::Continuous))
                .collect()
        };
        for _ in 0..SETTLE_PASSES {
            let mut changed = false;
            for i in (0..n).filter(|&i| wanted[i]) {
                let Some(current) = chosen[i].as_ref() else { continue };
                // Meeting only other fallbacks waits for the gate.
                if risk(i, current, &held, None) == Risk::Clear {
                    continue;
                }
                let now = risk(i, current, &held, Some(&chosen));
                if other[i].as_ref().is_some_and(|o| risk(i, o, &held, Some(&chosen)) < now) {
                    std::mem::swap(&mut chosen[i], &mut other[i]);
                    changed = true;
                    tracing::debug!(agent = %agents[i].id, ?now, "a fallback would meet a fixed motion, a prior or an obstacle: it takes its other one");
                }
                // The take-offs in its way wait on their pads (else they were sure to meet it).
                let Some(f) = chosen[i].as_ref() else { continue };
                for j in pads_hit(i, f, &held) {
                    held[j] = true;
                    changed = true;
                    tracing::debug!(agent = %agents[j].id, for_agent = %agents[i].id, "held on its pad: a fallback needs its place");
                }
            }
            if !changed {
                break;
            }
        }
        for i in (0..n).filter(|&i| wanted[i]) {
            let Some(f) = chosen[i].as_ref() else { continue };
            for &m in &near[i] {
                if let Near::Agent(j) = m
                    && held[j]
                    && pair_collides(&f.motion, &truths[j], &th, CheckMode::Continuous)
                {
                    needed_by[j].push(i);
                }
            }
            let left = risk(i, f, &held, None);
            if left == Risk::Sure {
                tracing::warn!(agent = %agents[i].id, ?left, "a fallback meets a fixed motion or an obstacle, and so does the other");
            }
        }
        FallbackSet { chosen, other, needed_by }
    }

    /// Step 5, after the gate: the fallbacks that are flown (their candidates failed) made
    /// to fit what is committed. Two agents keeping plans found in conflict (a plan cleared
    /// while another agent was to land at the end of its own, before that agent's goal
    /// moved and left it hovering there), neither of which can be replanned, would fly into
    /// each other round after round.
    ///
    /// # Behaviour
    /// A flown fallback (`gated.committed`) that comes too close to another agent's
    /// committed motion (where it is not down: `down`) is replaced by the agent's other
    /// fallback (`set.other`) where that one is clear of every committed motion, every other
    /// agent's prior and (a braking) the obstacles, in agent order, repeated until nothing
    /// changes (at most [`SETTLE_PASSES`] times); where neither is, by a hold that flies on
    /// along its truth (`truths`) to the first of its waypoints after which braking to rest
    /// is clear of all of them ([`Self::braking_after`]; it hovers there as long as the
    /// truths reach), if there is one (else it is logged); an agent still on its pad for
    /// a take-off not yet begun is held there instead. Only flown motions change,
    /// each to one checked against everything committed, so nothing the gate passed is
    /// undone.
    #[allow(clippy::too_many_arguments)] // one round's state, each piece a step's output
    fn settle_flown_fallbacks(
        &self,
        agents: &[RoundAgent],
        truths: &Truths,
        replan: &[bool],
        priors: &[Option<Trajectory>],
        down: &[bool],
        set: &mut FallbackSet,
        gated: &mut Gated,
    ) {
        let n = agents.len();
        let span_s = (truths.until_s - truths.t0_s) as f32;
        let flown: Vec<bool> =
            (0..n).map(|i| replan[i] && !down[i] && gated.verdicts[i] != GateVerdict::Passed).collect();
        if !flown.contains(&true) {
            return;
        }
        let th = self.gate;
        let priors: Vec<Option<&Trajectory>> = priors.iter().map(Option::as_ref).collect();
        let motions: Vec<Vec<&Trajectory>> = (0..n)
            .map(|j| match down[j] {
                true => Vec::new(),
                false => std::iter::once(&gated.committed[j])
                    .chain(set.other[j].as_ref().filter(|_| flown[j]).map(|o| &o.motion))
                    .collect(),
            })
            .collect();
        let near = neighbours(motions, &priors, &flown, th.inter_distance_nu, self.settings.pairs);
        // Whether `motion` (agent `i`'s, its neighbours in `near`; `new`: a braking) meets a
        // committed motion, with the priors and the obstacles too when `strict`.
        let meets =
            |near: &[Vec<Near>], i: usize, motion: &Trajectory, new: bool, strict: bool, committed: &[Trajectory]| {
                let collides = |other: &Trajectory| pair_collides(motion, other, &th, CheckMode::Continuous);
                (strict && new && self.env_collides(motion))
                    || near[i].iter().any(|&m| match m {
                        Near::Agent(j) => !down[j] && collides(&committed[j]),
                        Near::Prior(j) => strict && priors[j].is_some_and(collides),
                    })
            };
        for _ in 0..SETTLE_PASSES {
            let mut changed = false;
            for i in (0..n).filter(|&i| flown[i]) {
                let Some(current) = set.chosen[i].as_ref() else { continue };
                if !meets(&near, i, &current.motion, current.new, false, &gated.committed) {
                    continue;
                }
                if set.other[i].as_ref().is_some_and(|o| !meets(&near, i, &o.motion, o.new, true, &gated.committed)) {
                    std::mem::swap(&mut set.chosen[i], &mut set.other[i]);
                    if let Some(f) = &set.chosen[i] {
                        gated.committed[i] = f.motion.clone();
                    }
                    changed = true;
                    tracing::debug!(agent = %agents[i].id, "a flown fallback would meet a committed motion: it takes its other one");
                }
            }
            if !changed {
                break;
            }
        }
        // Neither fits: fly on along the path and brake later, from the first of its
        // waypoints after which that is clear (the others were cleared against the agent
        // moving along it, so a later stop may be past them).
        let mut stuck: Vec<bool> = (0..n)
            .map(|i| {
                flown[i]
                    && set.chosen[i]
                        .as_ref()
                        .is_some_and(|f| meets(&near, i, &f.motion, f.new, false, &gated.committed))
            })
            .collect();
        // An agent still on its pad for a take-off not yet begun stays there: on the ground
        // a hold keeps it there whatever its rows (WIRE.md), so it would fly no braking
        // along its path, and down it is in nobody's way. (A braking later along a path
        // that starts with a take-off asked for one: the drone stayed down, its next plan
        // started along the braking, and a drone that took that plan flew from its pad to
        // catch it up.)
        let on_pad: Vec<usize> =
            (0..n).filter(|&i| stuck[i] && agents[i].take_off_s.is_some_and(|s| s >= truths.t0_s)).collect();
        for i in on_pad {
            let f = Fallback::hover(truths.trajectories[i].first().position, truths.t0_s, span_s);
            tracing::debug!(agent = %agents[i].id, "a flown fallback of a take-off not yet begun would meet a committed motion: it is held on its pad");
            gated.committed[i] = f.motion.clone();
            set.chosen[i] = Some(f);
            stuck[i] = false;
        }
        if !stuck.contains(&true) {
            return;
        }
        let later: Vec<Vec<Fallback>> = (0..n)
            .map(|i| match stuck[i] {
                true => (1..truths.trajectories[i].waypoints().len())
                    .filter_map(|k| self.braking_after(&truths.trajectories[i], k, truths.t0_s, span_s))
                    .collect(),
                false => Vec::new(),
            })
            .collect();
        let motions: Vec<Vec<&Trajectory>> = (0..n)
            .map(|j| match (down[j], stuck[j]) {
                (true, _) => Vec::new(),
                (false, true) => later[j].iter().map(|f| &f.motion).collect(),
                (false, false) => vec![&gated.committed[j]],
            })
            .collect();
        let near_later = neighbours(motions, &priors, &stuck, th.inter_distance_nu, self.settings.pairs);
        for i in (0..n).filter(|&i| stuck[i]) {
            let clear = later[i].iter().find(|f| !meets(&near_later, i, &f.motion, f.new, true, &gated.committed));
            match clear.cloned() {
                Some(f) => {
                    tracing::debug!(agent = %agents[i].id, "a flown fallback would meet a committed motion, and so would its other one: it brakes later along its path");
                    gated.committed[i] = f.motion.clone();
                    set.chosen[i] = Some(f);
                }
                None => {
                    tracing::warn!(agent = %agents[i].id, "a flown fallback meets a committed motion, and so does every other")
                }
            }
        }
    }

    /// Whether `t` comes closer to an obstacle than the safety distance plus the tracking
    /// margin, or leaves the bounds (continuous check).
    fn env_collides(&self, t: &Trajectory) -> bool {
        env_collides(t, &self.exact, &self.scene.bounds, self.gate.safety_distance_nu, CheckMode::Continuous)
    }

    /// A replanned agent's proposal along `path` over `horizon_s` on the grid of
    /// `segments`, entered at `entry` (nu/s): the first segment continues the entry
    /// velocity (a corner blend there would have to begin before the plan takes over);
    /// from its end the path is paced to be flyable (speeding up or slowing down evenly to
    /// a cruise, slowing evenly to rest at the end).
    fn paced(&self, path: &[Point], entry: Vector, horizon_s: f32) -> Result<Trajectory, TrajectoryError> {
        let segments = self.settings.segments;
        if segments < 2 {
            return Trajectory::along_path(path, segments, 0.0, horizon_s); // no first segment to keep
        }
        let h = horizon_s / segments as f32;
        let first = Waypoint { t_s: 0.0, position: path[0] };
        let on = path[0] + entry * h;
        let rest_path: Vec<Point> = std::iter::once(on).chain(path[1..].iter().copied()).collect();
        let rest_s = horizon_s - h;
        let share = entry_share(&rest_path, entry, rest_s);
        let acceleration = PROPOSAL_ACCELERATION_SHARE * f64::from(self.settings.max_acceleration_nu_per_s2);
        let ramps = ramp_share(f64::from(path_length(&rest_path)), f64::from(rest_s), share, acceleration);
        let rest = Trajectory::along_path_timed(&rest_path, segments - 1, h, rest_s, ramped_progress(share, ramps))?;
        // On the round's grid to the bit (every agent's rows share these times).
        let rows = std::iter::once(first).chain(
            rest.waypoints()
                .iter()
                .enumerate()
                .map(|(j, w)| Waypoint { t_s: horizon_s * (j + 1) as f32 / segments as f32, position: w.position }),
        );
        Trajectory::new(rows.collect())
    }

    /// The time (s) a path takes at the cruise speed the horizon is sized for, from rest
    /// to rest: at the cruise speed, plus the time to reach it at the acceleration the
    /// proposals' ramps ask for (speeding up and slowing down together cost that once).
    fn flight_time_s(&self, path: &[Point]) -> f32 {
        let cruise = self.settings.cruise_speed_nu_per_s;
        let ramps_s = cruise / (PROPOSAL_ACCELERATION_SHARE as f32 * self.settings.max_acceleration_nu_per_s2);
        path_length(path) / cruise + ramps_s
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
    fn check(&self, trajectories: &[Trajectory], grounded: &[bool]) -> FleetCheck {
        self.check_of(trajectories, grounded, &vec![true; trajectories.len()])
    }

    /// [`Self::check`] of the agents whose `checked` flag is set: their own checks and
    /// their pairs (see [`check_fleet_of`]).
    fn check_of(&self, trajectories: &[Trajectory], grounded: &[bool], checked: &[bool]) -> FleetCheck {
        let fleet = Fleet { trajectories: trajectories.to_vec() };
        let c = check_fleet_of(&fleet, checked, &self.exact, &self.scene.bounds, &self.gate, CheckMode::Continuous);
        with_pairs(c.env, c.pairs.into_iter().filter(|&(i, k)| !grounded[i] && !grounded[k]).collect())
    }

    /// [`Self::check`] of the committed motions after the gate (`committed`, `stays_down`),
    /// knowing `before`, the check of the truths: only the replanned agents (`replan`) can
    /// have changed, so they are checked afresh with their pairs, and the fixed agents'
    /// own checks and pairs among themselves are `before`'s (their motions are the truths',
    /// and so is whether they are down, but for a take-off held on its pad: its pairs are
    /// dropped). The same as [`Self::check`] when the truths are those `before` checked.
    fn check_after(
        &self,
        before: &FleetCheck,
        committed: &[Trajectory],
        stays_down: &[bool],
        replan: &[bool],
    ) -> FleetCheck {
        let fresh = self.check_of(committed, stays_down, replan);
        let env = (0..committed.len()).map(|i| if replan[i] { fresh.env[i] } else { before.env[i] }).collect();
        let kept = before.pairs.iter().copied().filter(|&(i, k)| !replan[i] && !replan[k]);
        let kept = kept.filter(|&(i, k)| !stays_down[i] && !stays_down[k]);
        let mut pairs: Vec<(usize, usize)> = kept.chain(fresh.pairs).collect();
        pairs.sort_unstable();
        with_pairs(env, pairs)
    }
}

/// A fleet check of `env` (per agent) and the colliding `pairs` (`(i, k)`, `i < k`,
/// ascending), each agent's `inter` flag from the pairs.
fn with_pairs(env: Vec<bool>, pairs: Vec<(usize, usize)>) -> FleetCheck {
    let mut inter = vec![false; env.len()];
    for &(i, k) in &pairs {
        inter[i] = true;
        inter[k] = true;
    }
    FleetCheck { env, inter, pairs }
}

/// Every agent's truth from the round's start on: what it flies if nothing changes.
#[derive(Debug)]
struct Truths {
    /// The round's start on the mission clock (s).
    t0_s: f64,
    /// The mission time (s) the truths reach: the end of every committed and prior
    /// motion, and at least the longest horizon a plan of the round can get.
    until_s: f64,
    /// Per agent: times relative to `t0_s` (s), positions in the scene frame (nu).
    trajectories: Vec<Trajectory>,
    /// Whether [`Truths::reach`] has made them anew since [`Planner::truths`] (then they
    /// are not the motions the round's first check looked at).
    extended: bool,
}

impl Truths {
    /// Makes the truths reach mission time `until_s` (recomputed only if they end before).
    fn reach(&mut self, agents: &[RoundAgent], until_s: f64) {
        self.until_s = self.until_s.max(until_s);
        let ends_s = self.trajectories.iter().map(|t| self.t0_s + f64::from(t.last().t_s)).fold(self.t0_s, f64::max);
        if self.until_s > ends_s {
            self.trajectories = agents.iter().map(|a| a.committed.remainder(self.t0_s, self.until_s)).collect();
            self.extended = true;
        }
    }
}

/// A round's proposals: what the network and the optimizer start from.
#[derive(Debug)]
struct Proposals {
    /// Per agent, on one grid of `segments + 1` waypoints from 0 to the horizon (s): a
    /// replanned agent's path, a fixed agent's truth sampled.
    fleet: Fleet,
    /// Per agent: replanned with an A* proposal (it failed before), which the network's
    /// output does not replace and which calls for the fallback steps.
    escalated: Vec<bool>,
}

/// What step 4 made of one group of agents.
#[derive(Debug)]
struct GroupRefined {
    /// Per member, in the group's order: its candidate (a fixed member's is unused).
    trajectories: Vec<Trajectory>,
    /// Time in the network (s).
    network_s: f64,
    /// Whether the network ran on the group.
    used_network: bool,
    /// Optimizer steps taken.
    steps: usize,
}

/// The clusters of a round ([`Grouping::Clusters`]), each its members ascending, in the
/// order of their lowest replanned agent: the replanned agents linked by their proposals
/// (`fleet`, one per agent) coming within `reach_nu` of each other, directly or through
/// other replanned agents, and every fixed agent within `reach_nu` of one of them (a fixed
/// agent links nobody: it does not move). Every replanned agent is in exactly one cluster.
/// The links are `pairs`' candidate pairs, a superset of the close ones (every pair, for
/// [`PairSearch::AllPairs`]: one cluster): a link too many only plans more together.
pub fn clusters(fleet: &Fleet, replan: &[bool], reach_nu: f32, pairs: PairSearch) -> Vec<Vec<usize>> {
    let n = replan.len();
    let motions: Vec<[&Trajectory; 1]> = fleet.trajectories.iter().map(|t| [t]).collect();
    let (mut linked, mut fixed_near) = (vec![Vec::new(); n], vec![Vec::new(); n]);
    for (i, k) in pairs.agent_pairs_of(&motions, replan, reach_nu, 0.0) {
        match (replan[i], replan[k]) {
            (true, true) => {
                linked[i].push(k);
                linked[k].push(i);
            }
            (true, false) => fixed_near[i].push(k),
            (false, true) => fixed_near[k].push(i),
            (false, false) => {} // not searched: a fixed agent links nobody
        }
    }
    let mut seen = vec![false; n];
    let mut clusters = Vec::new();
    for seed in 0..n {
        if !replan[seed] || seen[seed] {
            continue;
        }
        seen[seed] = true;
        let mut replanned = vec![seed];
        let mut next = 0;
        while let Some(&i) = replanned.get(next) {
            next += 1;
            for &k in &linked[i] {
                if !std::mem::replace(&mut seen[k], true) {
                    replanned.push(k);
                }
            }
        }
        let mut members: Vec<usize> =
            replanned.iter().flat_map(|&i| [i].into_iter().chain(fixed_near[i].iter().copied())).collect();
        members.sort_unstable();
        members.dedup();
        clusters.push(members);
    }
    clusters
}

/// What a replanned agent is told, and flies, when the gate refuses its candidate.
#[derive(Clone, Debug)]
struct Fallback {
    /// Keep-last for our plan it flies, its own path when that is clear, else a hold (see
    /// [`Planner::fallback`]).
    decision: Decision,
    /// The motion that decision commits it to (times relative to `t0`).
    motion: Trajectory,
    /// Whether that motion is a new one (a braking, or a hover in place of a motion to
    /// come): no other agent's motion was gated against it ([`Planner::settle_fallbacks`]).
    new: bool,
}

impl Fallback {
    /// A hold where the agent is, `here`, from `t0_s` (on its pad, it stays there), and its
    /// motion: hovering there until `span_s`.
    fn hover(here: Point, t0_s: f64, span_s: f32) -> Self {
        let motion = TimedTrajectory::hover(here, 0.0, span_s).trajectory;
        Self { decision: Decision::hover(here, t0_s), motion, new: true }
    }

    /// Its truth `truth` (from `t0_s` on), kept: keep_last for our plan it follows, a hold
    /// where it stands still (the same motion), else its own path (nothing is sent).
    fn kept(agent: &RoundAgent, truth: &Trajectory, t0_s: f64) -> Self {
        let decision = match agent.following {
            Some(seq) => Decision::KeepLast(seq),
            None if truth.is_stationary() => Decision::hover(truth.first().position, t0_s),
            None => Decision::KeepOwnPath,
        };
        Self { decision, motion: truth.clone(), new: false }
    }
}

/// The fallbacks of a round ([`Planner::settle_fallbacks`]).
#[derive(Debug)]
struct FallbackSet {
    /// Per replanned agent: the fallback it is given.
    chosen: Vec<Option<Fallback>>,
    /// Per airborne replanned agent: the other one it could be given (a braking for its
    /// truth kept, its truth for a braking), if it moves.
    other: Vec<Option<Fallback>>,
    /// Per fixed agent to hold on its pad: the agents whose chosen fallbacks need its
    /// place (it is held only if one of them flies its fallback); else empty.
    needed_by: Vec<Vec<usize>>,
}

/// How sure a fallback is to meet another motion ([`Planner::settle_fallbacks`]), the
/// least first.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
enum Risk {
    /// It keeps clear of the fixed motions, the priors and the obstacles.
    Clear,
    /// It meets only take-offs of fixed agents still on their pads, which can be held.
    Pads,
    /// It meets a prior (flown only if a plan came late), or another replanned agent's
    /// fallback (flown only if that agent's candidate fails too).
    Unsure,
    /// It meets a fixed agent's motion, or an obstacle.
    Sure,
}

/// What the gate checks an agent against: another agent's motion, or another agent's prior.
#[derive(Clone, Copy, Debug)]
enum Near {
    Agent(usize),
    Prior(usize),
}

/// Per agent with a candidate, the other agents and priors whose motions may come within
/// `reach_nu` of any motion the gate may commit it to (its candidate or its fallback): the
/// broad phase, so that the gate's pair checks look at these alone. A fixed agent's list
/// holds only the agents with a candidate near it: the gate checks a pair only from an
/// agent with a candidate (only such an agent can pass or be refused), so pairs of two fixed
/// agents, or of a fixed agent and a prior, are never searched.
fn gate_neighbours(agents: &[GateAgent<'_>], reach_nu: f32, pairs: PairSearch) -> Vec<Vec<Near>> {
    let gated: Vec<bool> = agents.iter().map(|a| a.candidate.is_some()).collect();
    let motions: Vec<Vec<&Trajectory>> =
        agents.iter().map(|a| a.candidate.into_iter().chain([a.fallback]).collect()).collect();
    let priors: Vec<Option<&Trajectory>> = agents.iter().map(|a| a.prior).collect();
    neighbours(motions, &priors, &gated, reach_nu, pairs)
}

/// `candidate` held at its last row for its last segment's duration and [`LANDING_S`]
/// more: where its agent is until it has landed (or is told what next). The held end
/// keeps the last corner as it was (its half-width is half the last segment) and adds no
/// motion.
pub fn landing_held(candidate: &Trajectory) -> Trajectory {
    let last_segment_s = candidate.waypoints().windows(2).last().map_or(0.0, |w| w[1].t_s - w[0].t_s);
    candidate.held_for(last_segment_s + LANDING_S)
}

/// Per agent, the other agents and priors (`priors[j]`: agent `j`'s) whose motions may come
/// within `reach_nu` of one of its `motions` (an agent with none is nobody's neighbour), for
/// the pairs with a `wanted` agent (broad phase). An agent's own prior is not its neighbour.
fn neighbours<'a>(
    mut motions: Vec<Vec<&'a Trajectory>>,
    priors: &[Option<&'a Trajectory>],
    wanted: &[bool],
    reach_nu: f32,
    pairs: PairSearch,
) -> Vec<Vec<Near>> {
    let n = motions.len();
    let with_prior: Vec<usize> = (0..n).filter(|&j| priors.get(j).is_some_and(Option::is_some)).collect();
    // Priors come after the agents: their flags read as unset.
    motions.extend(with_prior.iter().filter_map(|&j| priors[j]).map(|p| vec![p]));
    let mut near = vec![Vec::new(); n];
    for (a, b) in pairs.agent_pairs_of(&motions, wanted, reach_nu, 0.0) {
        match (a < n, b < n) {
            (true, true) => {
                near[a].push(Near::Agent(b));
                near[b].push(Near::Agent(a));
            }
            (true, false) if with_prior[b - n] != a => near[a].push(Near::Prior(with_prior[b - n])),
            _ => {} // an agent and its own prior: never checked
        }
    }
    near
}

/// Step 2: who is replanned. Agents that fly one of our plans toward their goal without
/// any conflict keep it and are constraints, and so are agents whose latest plan is not
/// answered yet; every other agent is replanned.
fn who_is_replanned(agents: &[RoundAgent], truths: &[Trajectory], before: &FleetCheck) -> Vec<bool> {
    let at_goal = |a: &RoundAgent, t: &Trajectory| (t.last().position - a.goal).norm() <= AT_GOAL_NU;
    (0..agents.len())
        .map(|i| {
            !agents[i].unconfirmed
                && (agents[i].following.is_none() || !before.valid(i) || !at_goal(&agents[i], &truths[i]))
        })
        .collect()
}

/// The gate's refusals, for debugging a fleet that does not move.
fn log_refusals(
    agents: &[RoundAgent],
    candidates: &[Trajectory],
    entries: &[Vector],
    gate: &[GateAgent<'_>],
    gated: &Gated,
) {
    if !tracing::enabled!(tracing::Level::DEBUG) {
        return;
    }
    for (i, verdict) in gated.verdicts.iter().enumerate() {
        match verdict {
            GateVerdict::Unsafe => {
                let Profile { max_speed_nu_per_s, max_acceleration_nu_per_s2, max_corner_cut_nu, .. } =
                    profile(&candidates[i], entries[i]);
                tracing::debug!(
                    agent = %agents[i].id,
                    failures = agents[i].failures,
                    max_speed_nu_per_s,
                    max_acceleration_nu_per_s2,
                    max_corner_cut_nu,
                    "fails the environment check or the kinematic limits"
                );
            }
            GateVerdict::Conflicts if agents[i].failures < DIAGNOSED_FAILURES => {
                tracing::debug!(agent = %agents[i].id, failures = agents[i].failures, "conflicts with a committed motion");
            }
            GateVerdict::Conflicts => {
                let (with, closest_nu) = conflict_partner(i, &landing_held(&candidates[i]), gate, gated);
                tracing::debug!(
                    agent = %agents[i].id,
                    failures = agents[i].failures,
                    with = %with.map_or_else(|| "?".to_owned(), |(j, prior)| format!("{}{}", agents[j].id, if prior { " (prior)" } else { "" })),
                    closest_nu,
                    "conflicts with a committed motion"
                );
            }
            GateVerdict::Fixed | GateVerdict::Passed => {}
        }
    }
}

/// Rounds in a row an agent's candidates were refused after which the log names the
/// motion its candidate came closest to: a drone held that long may be in a standoff.
const DIAGNOSED_FAILURES: u32 = 8;

/// Whose motion agent `i`'s refused `candidate` comes closest to among those the gate
/// held it against (every other agent's committed motion where that agent is not down, and
/// the priors): the agent's index, whether it was that agent's prior, and the closest
/// approach (nu); `None` when no motion overlaps it in time. A diagnosis for the log: it
/// looks at every agent, so it runs only for agents held long ([`DIAGNOSED_FAILURES`])
/// while debug logging is on.
fn conflict_partner(
    i: usize,
    candidate: &Trajectory,
    gate: &[GateAgent<'_>],
    gated: &Gated,
) -> (Option<(usize, bool)>, f32) {
    let mut best = (None, f32::INFINITY);
    for j in (0..gate.len()).filter(|&j| j != i) {
        let motions = [(!gated.stays_down[j]).then_some(&gated.committed[j]), gate[j].prior];
        for (k, motion) in motions.iter().enumerate() {
            if let Some(d) = motion.and_then(|m| closest_approach_nu(candidate, m))
                && d < best.1
            {
                best = (Some((j, k == 1)), d);
            }
        }
    }
    best
}

/// Step 6: per replanned agent (those with a fallback), in order: follow its candidate
/// where it passed the gate, else its fallback; and per fixed agent `held` on its pad
/// ([`Planner::settle_fallbacks`]), a hover there from `t0_s` (its truth in `truths`).
fn decisions(
    candidates: Vec<Trajectory>,
    fallbacks: Vec<Option<Fallback>>,
    verdicts: &[GateVerdict],
    held: &[bool],
    truths: &[Trajectory],
    t0_s: f64,
) -> Vec<AgentDecision> {
    candidates
        .into_iter()
        .zip(fallbacks)
        .enumerate()
        .filter_map(|(index, (trajectory, fallback))| {
            let candidate = TimedTrajectory { time_base_s: t0_s, trajectory };
            let decision = match (fallback, verdicts[index]) {
                (Some(_), GateVerdict::Passed) => Decision::Follow(candidate.clone()),
                (Some(f), _) => f.decision,
                (None, _) if held[index] => Decision::hover(truths[index].first().position, t0_s),
                (None, _) => return None,
            };
            Some(AgentDecision { index, decision, candidate, verdict: verdicts[index] })
        })
        .collect()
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

/// `t` with its second row's position taken from `from` (same time grid).
fn with_second_row_of(t: Trajectory, from: &Trajectory) -> Result<Trajectory, TrajectoryError> {
    let mut rows = t.waypoints().to_vec();
    if let (Some(row), Some(keep)) = (rows.get_mut(1), from.waypoints().get(1)) {
        row.position = keep.position;
    }
    Trajectory::new(rows)
}

/// The velocity an agent flies at the start of `truth` (its motion from `t0` on; nu/s):
/// its first segment's.
fn entry_velocity_nu_per_s(truth: &Trajectory) -> Vector {
    segment_velocities_nu_per_s(truth)[0]
}

/// How fast an agent entering at `entry` (nu/s) already goes along `path` (its first leg's
/// direction), as the share of the path's mean speed over `horizon_s`: the pace's
/// [`ramped_progress`] entry.
fn entry_share(path: &[Point], entry: Vector, horizon_s: f32) -> f64 {
    let length = path_length(path);
    let along = (path[1] - path[0]).try_normalize(1e-9).map_or(0.0, |d| entry.dot(&d));
    if length > 0.0 { f64::from(along * horizon_s / length) } else { 0.0 }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// The check after a round, which takes the fixed agents' checks from the check
    /// before it, is the whole check of the committed motions: seeded lines, some through
    /// the buildings (below the roofs) and some crossing, a third replanned (their motions
    /// changed), some down.
    #[test]
    fn the_check_after_the_gate_is_the_whole_check() {
        let scene = Scene::load("building_forest").expect("scene");
        let p = Planner::new(scene, None, PlannerSettings::default()).expect("planner");
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let mut line = || {
            let mut at = || {
                let z = if rng.gen_bool(0.2) { 0.3 } else { 0.9 };
                Point::new(rng.gen_range(-0.7..0.7), rng.gen_range(-0.7..0.7), z)
            };
            let (a, b) = (at(), at());
            Trajectory::line(a, b, 16, 10.0).expect("line")
        };
        let n = 60;
        let truths: Vec<Trajectory> = (0..n).map(|_| line()).collect();
        let replan: Vec<bool> = (0..n).map(|i| i % 3 == 0).collect();
        let committed: Vec<Trajectory> =
            truths.iter().enumerate().map(|(i, t)| if replan[i] { line() } else { t.clone() }).collect();
        let grounded: Vec<bool> = (0..n).map(|i| i % 7 == 1).collect();
        // A replanned agent sent up is no longer down; one refused stays down.
        let stays_down: Vec<bool> = (0..n).map(|i| grounded[i] && !(replan[i] && i % 2 == 0)).collect();
        let before = p.check(&truths, &grounded);
        let after = p.check_after(&before, &committed, &stays_down, &replan);
        let whole = p.check(&committed, &stays_down);
        assert_eq!(after, whole);
        let fixed_pairs = whole.pairs.iter().filter(|&&(i, k)| !replan[i] && !replan[k]).count();
        let fixed_env = (0..n).filter(|&i| !replan[i] && whole.env[i]).count();
        let moved_env = (0..n).filter(|&i| replan[i] && whole.env[i]).count();
        assert!(fixed_pairs > 0 && whole.pairs.len() > fixed_pairs, "pairs of both kinds: {:?}", whole.pairs);
        assert!(fixed_env > 0 && moved_env > 0, "environment collisions of both kinds: {:?}", whole.env);
    }
}
