//! The swarm: N drones, each on its own Zenoh session, flown on one simulation clock and
//! watched by one world model, until every drone has arrived (or left) or time runs out.
//!
//! # Per drone on the wire
//! A liveliness token `alive/agent/<id>`; intents (on start, on every change, when a
//! coordinator appears, and every `intent_period`); states at `state_rate_hz`; a
//! subscriber on its plan key. Session 0 also watches the coordinator's liveliness token
//! and its status (for the report's round latencies).

use std::collections::BTreeMap;
use std::ops::ControlFlow;
use std::time::{Duration, Instant};

use ntm_common::cli::error_chain;
use ntm_common::metrics::Thresholds;
use ntm_common::stats::Spread;
use ntm_common::{ExactSdf, Point, Scene};
use ntm_net::{self as net, Urgency};
use ntm_wire::{
    self as wire, AgentMode, AgentState, CoordinatorStatus, FleetKeys, GoalCommand, Id, Limits, Plan, PlanAction,
    WireError,
};
use serde::Serialize;
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;
use zenoh::sample::SampleKind;

use crate::SimError;
use crate::drone::{Airframe, Drone, Reaction};
use crate::scenario::Mission;
use crate::world::{Collision, CollisionMonitor};

/// Wall period of the simulation loop.
const TICK: Duration = Duration::from_millis(5);
/// Mission time between two recorded points of the flown trajectories (s).
const RECORD_EVERY_S: f64 = 0.25;

/// The simulation clock: mission seconds since the swarm started, `speedup` times wall time.
#[derive(Clone, Copy, Debug)]
pub struct SimClock {
    epoch: Instant,
    speedup: f64,
}

impl SimClock {
    /// A clock starting now.
    pub fn start(speedup: f64) -> Self {
        Self { epoch: Instant::now(), speedup }
    }

    /// Mission time at `wall` (s).
    pub fn at(&self, wall: Instant) -> f64 {
        wall.saturating_duration_since(self.epoch).as_secs_f64() * self.speedup
    }
}

/// A validated swarm configuration.
#[derive(Clone, Debug)]
pub struct SwarmConfig {
    /// The fleet whose keys the drones use.
    pub fleet: Id,
    /// One mission per drone.
    pub missions: Vec<Mission>,
    /// Mission seconds per wall second.
    pub speedup: f64,
    /// States per wall second per drone.
    pub state_rate_hz: f64,
    /// Wall time between two unprompted intents of a drone.
    pub intent_period: Duration,
    /// What the drones can fly: their speed and acceleration limits.
    pub airframe: Airframe,
    /// Longest simulation step (mission s): the world model checks each step.
    pub max_step_s: f64,
    /// The collision thresholds the world model uses.
    pub thresholds: Thresholds,
    /// Wall time after which the swarm gives up.
    pub timeout: Duration,
    /// Drones that join late: `(index, mission time s)`; the others start at once.
    pub joins: Vec<(usize, f64)>,
    /// Drones that leave mid-mission: `(index, mission time s)`.
    pub departures: Vec<(usize, f64)>,
    /// Drones sent back to their start in flight, as an operator's goal command would:
    /// `(index, mission s after it first flies a plan)`; one that has arrived by then is
    /// not. What the report's replan latency measures.
    pub retargets: Vec<(usize, f64)>,
}

/// What happened, for the report and the tests.
#[derive(Clone, Debug, Serialize)]
pub struct SwarmReport {
    /// Drones flown.
    pub agents: usize,
    /// Drones at their goal.
    pub arrived: usize,
    /// Drones that left mid-mission as configured.
    pub departed: usize,
    /// Drones that hit the scene or left the flyable volume (continuous check).
    pub env_collisions: usize,
    /// Pairs of drones closer than the inter-agent distance (continuous check).
    pub inter_collisions: usize,
    /// The collisions, as first seen.
    pub collisions: Vec<Collision>,
    /// Plans taken in.
    pub plans_received: u64,
    /// Plans missing from the sequence (lost).
    pub plan_gaps: u64,
    /// `hold` plans taken in.
    pub holds: u64,
    /// Plans refused because they arrived after their `time_base_s` (never flown).
    pub late_refused: u64,
    /// Plans refused because they did not start where the drone would be (never flown).
    pub stale_refused: u64,
    /// Plans that failed to decode (never expected).
    pub bad_plans: u64,
    /// Plans that took effect asking more than the airframe can (over its speed or
    /// acceleration limit): flown as well as it could, each a planning failure.
    pub over_limit_plans: u64,
    /// Drone-seconds spent at the acceleration limit (mission s).
    pub saturated_s: f64,
    /// The largest distance of any drone from the polyline of what it was committed to
    /// fly (nu): the corner cuts, which the coordinator's tracking margin must cover, and
    /// whatever the limits cost beyond them.
    pub max_tracking_error_nu: f32,
    /// From publishing a request intent (hovering, asking for a plan) to receiving the
    /// plan that answers it (wall ms); a drone that re-announced its intent while it
    /// waited counts from the first announcement.
    pub intent_to_plan_ms: Option<Spread>,
    /// From a drone's first intent since the coordinator came up to its first `follow`
    /// plan, one sample per drone (wall ms): admission, the first round's wait for the
    /// mission clock included.
    pub first_plan_ms: Option<Spread>,
    /// Goals changed in flight (goal commands taken, and `retargets`).
    pub goal_changes: u64,
    /// Landings at a plan's end short of a goal that moved in flight: the answer to the
    /// goal change came after the plan ended (the drone then waited on the ground there).
    pub landings_short: u64,
    /// From the intent announcing a goal changed in flight to the first `follow` or `hold`
    /// plan answering it (wall ms): a replan, apart from first plans.
    pub replan_ms: Option<Spread>,
    /// How far ahead of the drone's present each `follow` or `hold` plan that arrives in
    /// time (before its `time_base_s`) starts (mission s): the plan's lead, which rounds
    /// that push each other's plans later make grow.
    pub plan_lead_s: Option<Spread>,
    /// From a plan's arrival at its drone's session to the simulation taking it (wall
    /// ms): the simulator's own delay, which real drones, each with its own processor, do
    /// not have. A plan judged late after waiting here was late because of the simulator.
    pub plan_queue_ms: Option<Spread>,
    /// The wall time each simulation tick's work took (ms; the events queued before it
    /// included), one tick every 5 ms: ticks that take longer leave the simulation behind
    /// the clock and plans waiting in its queue.
    pub tick_ms: Option<Spread>,
    /// The coordinator's planning rounds (status `latency_ms`), as seen by the swarm.
    pub round_latency_ms: Option<Spread>,
    /// Planning rounds seen in the coordinator's status.
    pub rounds_seen: u64,
    /// Mission time at the end (s).
    pub mission_s: f64,
    /// Wall time (s).
    pub wall_s: f64,
    /// Whether the timeout ended the run.
    pub timed_out: bool,
    /// Per drone, its flown trajectory `[t_s, x, y, z]` (mission s, nu).
    #[serde(skip)]
    pub flown: Vec<(Id, Vec<[f32; 4]>)>,
}

/// Flies the swarm of `config` over `sessions` (one per drone, in mission order) in
/// `scene` until every drone has arrived or left, the timeout, or `shutdown`.
///
/// Setting up (subscribers, publishers, the first liveliness tokens) and a late joiner's
/// token are fatal when Zenoh refuses them; a message that cannot be used is logged and
/// dropped.
pub async fn run(
    sessions: &[zenoh::Session],
    scene: &Scene,
    sdf: &ExactSdf,
    config: &SwarmConfig,
    shutdown: CancellationToken,
) -> Result<SwarmReport, SimError> {
    validate(sessions.len(), config)?;
    let keys = FleetKeys::new(&config.fleet);
    let (tx, mut rx) = mpsc::unbounded_channel::<Event>();
    let drones = connect(sessions, &keys, config, &tx).await?;
    let _coordinator = watch_coordinator(&sessions[0], &keys, tx).await?;
    let mut swarm = Swarm::new(drones, keys, scene, sdf, config);
    swarm.join_at_start().await?;
    let mut ticker = tokio::time::interval(TICK);
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let ending = loop {
        let flow = tokio::select! {
            _ = shutdown.cancelled() => ControlFlow::Break(Ending::Shutdown),
            ev = rx.recv() => swarm.on_event(ev).await,
            _ = ticker.tick() => swarm.on_tick(&mut rx).await?,
        };
        if let ControlFlow::Break(ending) = flow {
            break ending;
        }
    };
    Ok(swarm.finish(ending))
}

/// What the subscribers' callbacks hand to the loop.
enum Event {
    /// A plan on drone `.0`'s key, received at `.1` (wall).
    Plan(usize, Instant, Vec<u8>),
    /// An active coordinator's liveliness token (its key: one per region of a split sky)
    /// appeared (`true`) or vanished.
    Coordinator(String, bool),
    /// A coordinator status.
    Status(Vec<u8>),
    /// A goal command on drone `.0`'s key.
    Goal(usize, Vec<u8>),
}

/// Why the loop ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Ending {
    /// Every drone arrived or left.
    Done,
    /// The configured wall-time limit passed first.
    TimedOut,
    /// The caller's shutdown token was cancelled.
    Shutdown,
    /// The event channel closed (it cannot while the subscribers live).
    Closed,
}

/// Why one event was dropped: logged, counted where the report counts it, and never the
/// end of the run.
#[derive(Debug, thiserror::Error)]
enum Dropped {
    /// A payload on a drone's plan key did not decode.
    #[error("a plan for {drone} does not decode")]
    BadPlan {
        /// The drone whose key it came on.
        drone: Id,
        /// Why.
        #[source]
        source: WireError,
    },
    /// A goal command on a drone's key did not decode.
    #[error("a goal command for {drone} does not decode")]
    BadGoal {
        /// The drone whose key it came on.
        drone: Id,
        /// Why.
        #[source]
        source: WireError,
    },
    /// A goal command the drone does not take.
    #[error("{drone} refused a goal command: {why}")]
    GoalRefused {
        /// The drone.
        drone: Id,
        /// Why.
        why: String,
    },
    /// A plan or goal command on a drone's key named another drone.
    #[error("a message on {drone}'s key names {named}")]
    WrongAgent {
        /// The drone whose key it came on.
        drone: Id,
        /// The drone the plan names.
        named: Id,
    },
    /// A coordinator status did not decode.
    #[error("a coordinator status does not decode")]
    BadStatus(#[source] WireError),
}

/// One drone's own Zenoh endpoints.
struct Link<'a> {
    /// Its own session: every drone is a separate participant, as a real one would be.
    session: &'a zenoh::Session,
    /// Its liveliness token while it is in the fleet; dropping it tells the coordinator
    /// it is gone. `Some` after arrival only until the arrival is announced, once.
    token: Option<zenoh::liveliness::LivelinessToken>,
    /// Where its intents go.
    intent: zenoh::pubsub::Publisher<'static>,
    /// Where its states go.
    state: zenoh::pubsub::Publisher<'static>,
    /// Held only to stay subscribed: its callback feeds the loop's channel.
    _plans: zenoh::pubsub::Subscriber<()>,
    /// Its goal commands, the same way.
    _goals: zenoh::pubsub::Subscriber<()>,
}

/// One simulated drone: the drone itself, its link, and what the swarm tracks about it.
struct SimDrone<'a> {
    /// The drone, free of the network: what it flies and how it reacts to messages.
    drone: Drone,
    /// Its Zenoh endpoints.
    link: Link<'a>,
    /// When it joins (mission s) if it joins late; `None`: it starts with the swarm.
    join_at_s: Option<f64>,
    /// When it leaves mid-mission (mission s), if it does.
    leave_at_s: Option<f64>,
    /// How long after it first flies a plan it is sent back to its start (mission s), if
    /// it is and has not been yet.
    retarget_after_s: Option<f64>,
    /// While a retarget waits: the first tick it was seen flying a plan (mission s).
    flying_since_s: Option<f64>,
    /// The intent that announced its latest goal change (`seq`, when published, wall),
    /// until a plan answers it: the replan latency runs from it.
    replan_asked: Option<(u64, Instant)>,
    /// Whether it has joined: before that it has no token, publishes nothing, ignores
    /// plans and is not in the airspace.
    joined: bool,
    /// Whether it left mid-mission as configured: it flies no more and counts as done.
    gone: bool,
    /// Request intents awaiting a plan: `seq` → when it was published (wall), for the
    /// intent→plan latencies (a plan answering `seq` answers every earlier one too: the
    /// latency runs from the first).
    requests: BTreeMap<u64, Instant>,
    /// When it published its first intent since a coordinator came up (wall), until its
    /// first `follow` plan comes: then `None` for good (`first_planned`).
    first_intent_at: Option<Instant>,
    /// Whether its first `follow` plan has come.
    first_planned: bool,
    /// Its flown trajectory `[t_s, x, y, z]` (mission s, nu), every `RECORD_EVERY_S`.
    flown: Vec<[f32; 4]>,
    /// The `seq` of the last goal command it took (0: none).
    goal_seq: u64,
}

impl SimDrone<'_> {
    /// Joined and not gone: it takes plans and tells the fleet.
    fn in_fleet(&self) -> bool {
        self.joined && !self.gone
    }

    /// In the air now: joined, not gone, not arrived.
    fn active(&self) -> bool {
        self.in_fleet() && self.drone.on_mission()
    }

    /// Nothing left to fly: joined, and gone or arrived.
    fn done(&self) -> bool {
        self.joined && (self.gone || !self.drone.on_mission())
    }

    /// Enters the fleet at mission time `now_s`: its token, then its intent.
    async fn join(&mut self, keys: &FleetKeys, now_s: f64) -> Result<(), SimError> {
        self.joined = true;
        let key = keys.agent_alive(&self.drone.id);
        self.link.token = Some(self.link.session.liveliness().declare_token(key).await?);
        self.publish_intent(now_s).await;
        Ok(())
    }

    /// Leaves the fleet if its departure is due by mission time `t_s` (in flight only).
    fn leave_if_due(&mut self, t_s: f64) {
        if self.leave_at_s.is_some_and(|at| at <= t_s) && !self.gone && self.drone.on_mission() {
            self.gone = true;
            self.link.token = None;
        }
    }

    /// Takes `goal` at mission time `now_s` and announces it at once: a replan, timed
    /// until the plan that answers it.
    async fn change_goal(&mut self, goal: Point, now_s: f64) {
        self.drone.goal = goal;
        let asked = Instant::now();
        let seq = self.publish_intent(now_s).await;
        self.replan_asked = Some((seq, asked));
    }

    /// Sends it back to its start if that is due by mission time `now_s` and it flies a
    /// plan. Whether it changed its goal.
    async fn retarget_if_due(&mut self, now_s: f64) -> bool {
        let Some(after_s) = self.retarget_after_s else { return false };
        if !self.active() || self.drone.mode != AgentMode::Flying {
            return false;
        }
        let since_s = *self.flying_since_s.get_or_insert(now_s);
        if now_s < since_s + after_s {
            return false;
        }
        self.retarget_after_s = None;
        self.change_goal(self.drone.start, now_s).await;
        true
    }

    /// Publishes its intent at mission time `now_s`; returns its `seq`.
    async fn publish_intent(&mut self, now_s: f64) -> u64 {
        let request =
            matches!(self.drone.mode, AgentMode::Waiting | AgentMode::Holding) && self.drone.plan_seq().is_none();
        let intent = self.drone.intent(now_s);
        if request {
            self.requests.insert(intent.seq, Instant::now());
        }
        if !self.first_planned {
            self.first_intent_at.get_or_insert_with(Instant::now);
        }
        net::put(&self.link.intent, &intent).await;
        intent.seq
    }

    /// Publishes its state at mission time `now_s`, with its clock's rate (`speedup`).
    async fn publish_state(&mut self, now_s: f64, speedup: f64) {
        let state = AgentState { clock_rate: Some(speedup), ..self.drone.state(now_s) };
        net::put(&self.link.state, &state).await;
    }
}

/// Validates what the swarm is asked to fly before anything is declared.
fn validate(sessions: usize, config: &SwarmConfig) -> Result<(), SimError> {
    let n = config.missions.len();
    if sessions != n || n == 0 {
        return Err(SimError::Config(format!("{sessions} sessions for {n} drones")));
    }
    let mut scheduled = config.joins.iter().chain(&config.departures).chain(&config.retargets);
    if let Some(&(i, _)) = scheduled.find(|(i, t)| *i >= n || !t.is_finite()) {
        return Err(SimError::Config(format!(
            "a join, departure or retarget names drone {i} of {n}, or a non-finite time"
        )));
    }
    Ok(())
}

/// The earliest time `schedule` names for drone `i` (mission s): a drone named twice
/// joins (or leaves) at the first of its times.
fn earliest(schedule: &[(usize, f64)], i: usize) -> Option<f64> {
    schedule.iter().filter(|&&(k, _)| k == i).map(|&(_, t)| t).reduce(f64::min)
}

/// The drones of `config`, each with its publishers and its plan subscriber on its own
/// session (tokens come when they join).
async fn connect<'a>(
    sessions: &'a [zenoh::Session],
    keys: &FleetKeys,
    config: &SwarmConfig,
    tx: &mpsc::UnboundedSender<Event>,
) -> Result<Vec<SimDrone<'a>>, SimError> {
    let mut drones = Vec::with_capacity(sessions.len());
    for (i, (session, m)) in sessions.iter().zip(&config.missions).enumerate() {
        let drone = Drone::new(m.id.clone(), m.start, m.goal, config.airframe);
        let to_loop = tx.clone();
        let plans = session
            .declare_subscriber(keys.plan(&drone.id))
            .callback(move |sample| {
                let _ = to_loop.send(Event::Plan(i, Instant::now(), sample.payload().to_bytes().into_owned()));
            })
            .await?;
        let to_loop = tx.clone();
        let goals = session
            .declare_subscriber(keys.goal(&drone.id))
            .callback(move |sample| {
                let _ = to_loop.send(Event::Goal(i, sample.payload().to_bytes().into_owned()));
            })
            .await?;
        let link = Link {
            session,
            token: None,
            intent: net::publisher(session, keys.intent(&drone.id), Urgency::Data).await?,
            state: net::publisher(session, keys.state(&drone.id), Urgency::Data).await?,
            _plans: plans,
            _goals: goals,
        };
        drones.push(SimDrone {
            flown: vec![[0.0, drone.start.x, drone.start.y, drone.start.z]],
            drone,
            link,
            join_at_s: earliest(&config.joins, i),
            leave_at_s: earliest(&config.departures, i),
            retarget_after_s: earliest(&config.retargets, i),
            flying_since_s: None,
            replan_asked: None,
            joined: false,
            gone: false,
            requests: BTreeMap::new(),
            first_intent_at: None,
            first_planned: false,
            goal_seq: 0,
        });
    }
    Ok(drones)
}

/// Subscribes `session` to the coordinator's liveliness token (with history, so that a
/// coordinator already up is seen) and to its status; returns the subscribers to hold.
async fn watch_coordinator(
    session: &zenoh::Session,
    keys: &FleetKeys,
    tx: mpsc::UnboundedSender<Event>,
) -> Result<[zenoh::pubsub::Subscriber<()>; 2], SimError> {
    let alive_tx = tx.clone();
    let alive = session
        .liveliness()
        .declare_subscriber(keys.coordinators_alive())
        .history(true)
        .callback(move |s| {
            let _ = alive_tx.send(Event::Coordinator(s.key_expr().to_string(), s.kind() == SampleKind::Put));
        })
        .await?;
    let status = session
        .declare_subscriber(keys.status())
        .callback(move |s| {
            let _ = tx.send(Event::Status(s.payload().to_bytes().into_owned()));
        })
        .await?;
    Ok([alive, status])
}

/// The loop's state: the drones, the clock, the world model and what the report counts.
struct Swarm<'a> {
    /// What to fly.
    config: &'a SwarmConfig,
    /// The fleet's key expressions.
    keys: FleetKeys,
    /// What a decoded message must respect (the scene's flyable volume).
    limits: Limits,
    /// Mission time: wall time since the start times the speedup.
    clock: SimClock,
    /// When the swarm started (wall), for the timeout and the report.
    started: Instant,
    /// The drones, in mission order (their index is the world model's).
    drones: Vec<SimDrone<'a>>,
    /// The continuous collision checks of the actual motion.
    world: CollisionMonitor<'a>,
    /// Mission time simulated so far (s): the simulation catches up with the clock in
    /// steps of at most `max_step_s`.
    sim_t_s: f64,
    /// When the flown trajectories next get a point (mission s).
    next_record_s: f64,
    /// Wall time between two states of a drone.
    state_period: Duration,
    /// When the drones next publish their states (wall).
    next_state: Instant,
    /// When the drones next publish an unprompted intent (wall).
    next_intent: Instant,
    /// Plans that failed to decode or named another drone.
    bad_plans: u64,
    /// The active coordinators' tokens up (one per region of a split sky), by key.
    coordinators: std::collections::BTreeSet<String>,
    /// Intent→plan latencies (wall ms).
    latencies_ms: Vec<f64>,
    /// First intent → first `follow` plan, per drone (wall ms).
    first_plan_ms: Vec<f64>,
    /// Goals changed in flight.
    goal_changes: u64,
    /// Goal change → the plan answering it (wall ms).
    replan_ms: Vec<f64>,
    /// Plans' time bases after the drones' present when they came in time (mission s).
    plan_lead_s: Vec<f64>,
    /// From a plan's arrival to the loop taking it (wall ms).
    plan_queue_ms: Vec<f64>,
    /// The wall time each tick's work took (ms).
    tick_ms: Vec<f64>,
    /// The coordinator's planning-round latencies from its status (ms).
    round_ms: Vec<f64>,
}

impl<'a> Swarm<'a> {
    /// The swarm at mission time 0 (the clock starts now).
    fn new(
        drones: Vec<SimDrone<'a>>,
        keys: FleetKeys,
        scene: &Scene,
        sdf: &'a ExactSdf,
        config: &'a SwarmConfig,
    ) -> Self {
        let started = Instant::now();
        Self {
            config,
            keys,
            limits: Limits::of(scene),
            clock: SimClock::start(config.speedup),
            started,
            drones,
            world: CollisionMonitor::new(sdf, scene.bounds, config.thresholds),
            sim_t_s: 0.0,
            next_record_s: RECORD_EVERY_S,
            state_period: Duration::from_secs_f64(1.0 / config.state_rate_hz),
            next_state: started,
            next_intent: started + config.intent_period,
            bad_plans: 0,
            coordinators: std::collections::BTreeSet::new(),
            latencies_ms: Vec::new(),
            first_plan_ms: Vec::new(),
            goal_changes: 0,
            replan_ms: Vec::new(),
            plan_lead_s: Vec::new(),
            plan_queue_ms: Vec::new(),
            tick_ms: Vec::new(),
            round_ms: Vec::new(),
        }
    }

    /// Joins every drone that does not join late, at mission time 0.
    async fn join_at_start(&mut self) -> Result<(), SimError> {
        for d in self.drones.iter_mut().filter(|d| d.join_at_s.is_none()) {
            d.join(&self.keys, 0.0).await?;
        }
        Ok(())
    }

    /// Handles one event from the channel; `None` (closed) ends the loop.
    async fn on_event(&mut self, event: Option<Event>) -> ControlFlow<Ending> {
        let handled = match event {
            None => return ControlFlow::Break(Ending::Closed),
            Some(Event::Plan(i, at, bytes)) => self.on_plan(i, at, &bytes).await,
            Some(Event::Coordinator(key, up)) => {
                // Each new coordinator hears every intent again; the drones are without one
                // only when the last token is gone.
                let changed = if up { self.coordinators.insert(key) } else { self.coordinators.remove(&key) };
                if changed && (up || self.coordinators.is_empty()) {
                    self.on_coordinator(up).await;
                }
                Ok(())
            }
            Some(Event::Status(bytes)) => self.on_status(&bytes),
            Some(Event::Goal(i, bytes)) => self.on_goal(i, &bytes).await,
        };
        if let Err(e) = handled {
            // Debug level: a flood of bad payloads must not flood the log.
            tracing::debug!("dropped: {}", error_chain(&e));
        }
        ControlFlow::Continue(())
    }

    /// A plan arrived on drone `i`'s key at `at` (wall).
    async fn on_plan(&mut self, i: usize, at: Instant, bytes: &[u8]) -> Result<(), Dropped> {
        self.plan_queue_ms.push(at.elapsed().as_secs_f64() * 1e3);
        let d = &mut self.drones[i];
        let plan = match wire::decode::<Plan>(bytes, &self.limits) {
            Ok(p) if p.agent == d.drone.id => p,
            Ok(p) => {
                self.bad_plans += 1;
                return Err(Dropped::WrongAgent { drone: d.drone.id.clone(), named: p.agent });
            }
            Err(source) => {
                self.bad_plans += 1;
                return Err(Dropped::BadPlan { drone: d.drone.id.clone(), source });
            }
        };
        if let Some(sent) = answered(&mut d.requests, plan.intent_seq) {
            self.latencies_ms.push(at.duration_since(sent).as_secs_f64() * 1e3);
        }
        if plan.action != PlanAction::KeepLast
            && let Some((seq, asked)) = d.replan_asked
            && plan.intent_seq >= seq
        {
            d.replan_asked = None;
            self.replan_ms.push(at.duration_since(asked).as_secs_f64() * 1e3);
        }
        if plan.action == PlanAction::Follow && !d.first_planned {
            d.first_planned = true;
            if let Some(first) = d.first_intent_at.take() {
                self.first_plan_ms.push(at.duration_since(first).as_secs_f64() * 1e3);
            }
        }
        // The drone's present is where the simulation has flown it, not only when the plan
        // arrived: a plan that came in time but waited in the queue while the simulation
        // stepped past its time base is late for this drone (taken in, it would jump to the
        // plan along an ungated straight line).
        let now_s = self.clock.at(at).max(self.sim_t_s);
        if !d.in_fleet() {
            return Ok(());
        }
        if plan.action != PlanAction::KeepLast && plan.time_base_s >= now_s {
            self.plan_lead_s.push(plan.time_base_s - now_s);
        }
        let (late, stale) = (d.drone.late_refused, d.drone.stale_refused);
        let reaction = d.drone.on_plan(&plan, now_s);
        tracing::debug!(
            drone = %d.drone.id,
            seq = plan.seq,
            action = ?plan.action,
            time_base_s = plan.time_base_s,
            now_s,
            sim_t_s = self.sim_t_s,
            late = d.drone.late_refused > late,
            stale = d.drone.stale_refused > stale,
            flying = %d.drone.flying(),
            "plan"
        );
        if reaction == Reaction::IntentChanged {
            d.publish_intent(self.clock.at(Instant::now())).await;
        }
        Ok(())
    }

    /// A goal command for drone `i`: a drone still on its mission takes a newer one whose
    /// goal is clear of the obstacles (twice the safety distance: the coordinator refuses
    /// a goal within its safety distance and tracking margin) and announces it at once.
    async fn on_goal(&mut self, i: usize, bytes: &[u8]) -> Result<(), Dropped> {
        let d = &mut self.drones[i];
        let command = match wire::decode::<GoalCommand>(bytes, &self.limits) {
            Ok(c) if c.agent == d.drone.id => c,
            Ok(c) => return Err(Dropped::WrongAgent { drone: d.drone.id.clone(), named: c.agent }),
            Err(source) => return Err(Dropped::BadGoal { drone: d.drone.id.clone(), source }),
        };
        let goal = wire::to_point(&command.goal);
        let clearance_nu = self.world.sdf().distance(&goal);
        let refused = if command.seq <= d.goal_seq {
            Some("not newer than the last one taken".to_owned())
        } else if !d.in_fleet() || !d.drone.on_mission() {
            Some("the drone is not on a mission".to_owned())
        } else if clearance_nu < 2.0 * self.config.thresholds.safety_distance_nu {
            Some(format!("the goal is {clearance_nu:.4} nu from an obstacle"))
        } else {
            None
        };
        if let Some(why) = refused {
            return Err(Dropped::GoalRefused { drone: d.drone.id.clone(), why });
        }
        tracing::info!(drone = %d.drone.id, operator = ?command.operator.map(String::from), goal = ?command.goal, "new goal");
        d.goal_seq = command.seq;
        d.change_goal(goal, self.clock.at(Instant::now())).await;
        self.goal_changes += 1;
        Ok(())
    }

    /// The coordinator appeared (`up`) or vanished: the drones in the air hold or count
    /// plans afresh, forget their open requests and re-announce their intents.
    async fn on_coordinator(&mut self, up: bool) {
        let now = self.clock.at(Instant::now());
        for d in self.drones.iter_mut().filter(|d| d.active()) {
            if up {
                d.drone.on_coordinator_found();
                // Its first plan is timed from the first intent a coordinator could hear.
                d.first_intent_at = None;
            } else {
                d.drone.on_coordinator_lost();
            }
            d.requests.clear();
            d.publish_intent(now).await;
        }
    }

    /// A coordinator status arrived: a planning round's latency for the report.
    fn on_status(&mut self, bytes: &[u8]) -> Result<(), Dropped> {
        let status = wire::decode::<CoordinatorStatus>(bytes, &self.limits).map_err(Dropped::BadStatus)?;
        if status.planned > 0 {
            self.round_ms.push(status.latency_ms);
        }
        Ok(())
    }

    /// The simulation tick: first the events queued before it, then joins due, the
    /// simulation up to now, arrivals, the periodic states and intents; ends the loop when
    /// every drone is done or time is up. A late joiner whose token Zenoh refuses is fatal:
    /// the coordinator would never see it.
    ///
    /// The queue first: a plan is judged at the simulation's present when the loop takes it,
    /// and a loop that took one event per tick left a burst of plans waiting behind ticks
    /// while the simulation stepped past their time bases (in a 1,024-drone swarm plans
    /// waited there up to 7 s of wall time, p99 1.1–2.1 s; taken first, p99 under 0.35 s).
    /// At most the events queued now are taken, so a flood of them cannot stall the
    /// simulation.
    async fn on_tick(&mut self, rx: &mut mpsc::UnboundedReceiver<Event>) -> Result<ControlFlow<Ending>, SimError> {
        let began = Instant::now();
        let flow = self.tick(rx).await;
        self.tick_ms.push(began.elapsed().as_secs_f64() * 1e3);
        flow
    }

    /// [`Self::on_tick`]'s work.
    async fn tick(&mut self, rx: &mut mpsc::UnboundedReceiver<Event>) -> Result<ControlFlow<Ending>, SimError> {
        for _ in 0..rx.len() {
            let Ok(event) = rx.try_recv() else { break };
            if let ControlFlow::Break(ending) = self.on_event(Some(event)).await {
                return Ok(ControlFlow::Break(ending));
            }
        }
        let wall = Instant::now();
        let now = self.clock.at(wall);
        self.join_due(now).await?;
        for d in &mut self.drones {
            if d.retarget_if_due(now).await {
                self.goal_changes += 1;
            }
        }
        self.simulate_until(now);
        self.announce_arrivals(now).await;
        if wall >= self.next_state {
            self.next_state = wall + self.state_period;
            for d in self.drones.iter_mut().filter(|d| d.active()) {
                d.publish_state(now, self.config.speedup).await;
            }
        }
        if wall >= self.next_intent {
            self.next_intent = wall + self.config.intent_period;
            for d in self.drones.iter_mut().filter(|d| d.active()) {
                d.publish_intent(now).await;
            }
        }
        Ok(if self.drones.iter().all(SimDrone::done) {
            ControlFlow::Break(Ending::Done)
        } else if wall.duration_since(self.started) >= self.config.timeout {
            ControlFlow::Break(Ending::TimedOut)
        } else {
            ControlFlow::Continue(())
        })
    }

    /// Joins the late drones whose time has come by mission time `now_s`.
    async fn join_due(&mut self, now_s: f64) -> Result<(), SimError> {
        for d in &mut self.drones {
            if d.join_at_s.is_some_and(|at| at <= now_s) && !d.joined {
                d.join(&self.keys, now_s).await?;
            }
        }
        Ok(())
    }

    /// Steps the simulation to mission time `now_s`, at most `max_step_s` at a time: the
    /// departures due, every drone's motion, the world model's check, the flown points.
    fn simulate_until(&mut self, now_s: f64) {
        while self.sim_t_s < now_s {
            let t1 = (self.sim_t_s + self.config.max_step_s).min(now_s);
            for d in &mut self.drones {
                d.leave_if_due(t1);
            }
            let moves: Vec<_> = self
                .drones
                .iter_mut()
                .map(|d| if d.in_fleet() { d.drone.step(self.sim_t_s, t1) } else { None })
                .collect();
            let seen = self.world.collisions.len();
            self.world.check_step(t1, &moves);
            for c in &self.world.collisions[seen..] {
                let drones: Vec<String> = c
                    .agents
                    .iter()
                    .filter_map(|&i| self.drones.get(i))
                    .map(|d| format!("{} {:?} flying {}", d.drone.id, d.drone.mode, d.drone.flying()))
                    .collect();
                tracing::warn!(t_s = t1, kind = ?c.kind, ?drones, "collision");
            }
            self.sim_t_s = t1;
            if self.sim_t_s >= self.next_record_s {
                self.next_record_s += RECORD_EVERY_S;
                for (d, m) in self.drones.iter_mut().zip(&moves) {
                    if let Some((_, p)) = m {
                        d.flown.push([self.sim_t_s as f32, p.x, p.y, p.z]);
                    }
                }
            }
        }
    }

    /// Drones that arrived since the last tick: tell the fleet once, land, leave. Drones
    /// that landed short of a moved goal: their intent from the ground at once.
    async fn announce_arrivals(&mut self, now_s: f64) {
        for d in &mut self.drones {
            if d.in_fleet() && !d.drone.on_mission() && d.link.token.is_some() {
                d.publish_state(now_s, self.config.speedup).await;
                d.link.token = None;
            }
            if d.drone.take_landing() && d.active() {
                d.publish_intent(now_s).await;
            }
        }
    }

    /// The report, once the loop ended with `ending`; every drone leaves the fleet.
    fn finish(mut self, ending: Ending) -> SwarmReport {
        for d in &mut self.drones {
            d.link.token = None;
        }
        let drones = &self.drones;
        let sum = |count: fn(&Drone) -> u64| -> u64 { drones.iter().map(|d| count(&d.drone)).sum() };
        SwarmReport {
            agents: drones.len(),
            arrived: drones.iter().filter(|d| d.drone.mode == AgentMode::Arrived).count(),
            departed: drones.iter().filter(|d| d.gone).count(),
            env_collisions: self.world.env_collisions(),
            inter_collisions: self.world.inter_collisions(),
            collisions: self.world.collisions.clone(),
            plans_received: sum(|d| d.plans_received),
            plan_gaps: sum(|d| d.plan_gaps),
            holds: sum(|d| d.holds),
            late_refused: sum(|d| d.late_refused),
            stale_refused: sum(|d| d.stale_refused),
            bad_plans: self.bad_plans,
            over_limit_plans: sum(|d| d.over_limit_plans),
            saturated_s: drones.iter().map(|d| d.drone.saturated_s).sum(),
            max_tracking_error_nu: drones.iter().map(|d| d.drone.max_tracking_error_nu).fold(0.0, f32::max),
            intent_to_plan_ms: Spread::of(&self.latencies_ms),
            first_plan_ms: Spread::of(&self.first_plan_ms),
            goal_changes: self.goal_changes,
            landings_short: sum(|d| d.landings),
            replan_ms: Spread::of(&self.replan_ms),
            plan_lead_s: Spread::of(&self.plan_lead_s),
            plan_queue_ms: Spread::of(&self.plan_queue_ms),
            tick_ms: Spread::of(&self.tick_ms),
            round_latency_ms: Spread::of(&self.round_ms),
            rounds_seen: self.round_ms.len() as u64,
            mission_s: self.sim_t_s,
            wall_s: self.started.elapsed().as_secs_f64(),
            timed_out: ending == Ending::TimedOut,
            flown: self.drones.into_iter().map(|d| (d.drone.id, d.flown)).collect(),
        }
    }
}

/// A plan answering request `seq` arrived: removes the requests it answers (`seq` and the
/// earlier ones: a waiting drone re-announces its intent, a new `seq` each time, and the
/// plan answers the latest the coordinator heard) and returns when the first of them was
/// published, where the wait began.
fn answered(requests: &mut BTreeMap<u64, Instant>, seq: u64) -> Option<Instant> {
    let first = requests.range(..=seq).next().map(|(_, &sent)| sent);
    *requests = requests.split_off(&seq.saturating_add(1));
    first
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_plan_answers_every_request_up_to_its_seq_and_the_wait_runs_from_the_first() {
        let t0 = Instant::now();
        let at = |ms: u64| t0 + Duration::from_millis(ms);
        let mut requests = BTreeMap::from([(3, at(0)), (4, at(1000)), (5, at(2000)), (7, at(3000))]);
        assert_eq!(answered(&mut requests, 5), Some(at(0)), "re-announced twice: from the first");
        assert_eq!(requests.keys().copied().collect::<Vec<_>>(), [7], "the later request still waits");
        assert_eq!(answered(&mut requests, 6), None, "nothing of ours up to 6 is left");
        assert_eq!(answered(&mut requests, 7), Some(at(3000)));
        assert!(requests.is_empty());
    }
}
