//! The ntm coordinator: tracks a fleet over Zenoh, collects the agents' current 4D
//! trajectories, de-conflicts and refines them (NTM, Alg. 1, then the optimizer, Alg. 2)
//! behind a safety gate, and publishes a plan per agent and a status per round.
//!
//! # Layout
//! - [`planner`]: one planning round without the network (truths, proposals, NTM,
//!   optimizer, gate, hold / keep-last decisions) and the one-shot plan service.
//! - [`fleet`]: membership by liveliness, intent validation (rejections with reasons),
//!   what each agent is committed to fly, plan sequence numbers, the mission clock.
//! - [`run`]: the network loop: declares the subscribers, the queryable and the
//!   liveliness token, triggers rounds (on change and by period, never overlapping) and
//!   publishes their plans and status. The loop's state is a private `Coordinator` with
//!   one handler per event; an event whose handling fails is logged, never the end of the
//!   loop.
//! - [`regions`]: a sky split among several coordinators: the regions' slabs, the motions
//!   approved for other regions; the loop's side (asking, answering, handing agents
//!   over) is a private `borders` module of handlers like the others.
//! - [`rejections`]: rejections in the log, one summary line per interval.
//! - [`cli`]: the binary's flags and their validation into a [`CoordinatorConfig`].
//!
//! The binary (`src/main.rs`) opens the session and calls [`run`].

pub mod cli;
pub mod fleet;
pub mod planner;
pub mod regions;
pub mod rejections;

mod borders;

use std::collections::{BTreeMap, BTreeSet, VecDeque, btree_map};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use ntm_common::Scene;
use ntm_common::TimedTrajectory;
use ntm_common::cli::error_chain;
use ntm_net as net;
use ntm_wire::{
    self as wire, CoordinatorStatus, FleetKeys, Id, Limits, PlanReply, PlanRequest, PositionFrame, RejectReason,
    Rejection, WIRE_VERSION, Written,
};
use tokio::sync::Semaphore;
use tokio::task::{JoinError, JoinHandle};
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Publisher;
use zenoh::query::Query;
use zenoh::sample::{Sample, SampleKind};

use crate::borders::Border;
use crate::fleet::FleetState;
use crate::planner::{Decision, GateVerdict, Planner, PlannerError, PlannerSettings, RoundAgent, RoundOutcome};
use crate::regions::{RegionSplit, Regions};
use crate::rejections::RejectionLog;

/// What went wrong: in starting the coordinator (then [`run`] returns it), or in handling
/// one event (then it is logged and the loop goes on).
#[derive(Debug, thiserror::Error)]
pub enum CoordinatorError {
    /// The scene could not be loaded.
    #[error("loading the scene")]
    Scene(#[source] Box<ntm_common::scene::SceneError>),
    /// The model at this path could not be loaded.
    #[error("loading the model {}", .0.display())]
    Model(PathBuf, #[source] Box<ntm_network::NtmError>),
    /// The planner could not be built, or a round failed.
    #[error(transparent)]
    Planner(#[from] PlannerError),
    /// Zenoh failed.
    #[error(transparent)]
    Net(#[from] net::NetError),
    /// A planning round failed: nothing of it is published (its agents keep what they
    /// fly) and they are tried again at the next period.
    #[error("a planning round failed; its agents keep what they fly until the next period")]
    Round(#[source] PlannerError),
    /// A blocking planning task panicked or was cancelled.
    #[error("a planning task")]
    Task(#[from] JoinError),
}

impl From<zenoh::Error> for CoordinatorError {
    fn from(e: zenoh::Error) -> Self {
        Self::Net(e.into())
    }
}

/// Which model the coordinator plans with.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ModelChoice {
    /// The bundled weights of the scene (the optimizer alone if there are none).
    Bundled,
    /// This checkpoint.
    Path(PathBuf),
    /// No model: the optimizer alone (labelled `optimizer_only` in every status).
    None,
}

/// A validated coordinator configuration.
#[derive(Clone, Debug)]
pub struct CoordinatorConfig {
    /// The scene (`--env`).
    pub env: String,
    /// Where the scene's site frame lies on Earth (`--geo-origin`; overrides the scene
    /// manifest's): positions in WGS84 are accepted only with one.
    pub geo_origin: Option<ntm_common::site::GeoOrigin>,
    /// The fleet whose keys it serves.
    pub fleet: Id,
    /// Its own id, in status messages.
    pub id: Id,
    /// The model.
    pub model: ModelChoice,
    /// Planner settings.
    pub settings: PlannerSettings,
    /// The least time a plan starts ahead of the latest mission time (mission s).
    pub lead_s: f64,
    /// Wall time a round may take: the optimizer stops at it, and plans start this (or
    /// the slowest of the last rounds, if longer; plus a delivery margin) ahead on the
    /// mission clock, so that they reach their agents before they take effect.
    pub round_budget: Duration,
    /// Period of the rounds that look at the fleet without being triggered (wall).
    pub period: Duration,
    /// Its place in the election among the fleet's coordinators: when none is active, the
    /// live one with the lowest `(rank, id)` takes over (WIRE.md, *Failover*).
    pub rank: u32,
    /// The region of a split sky this coordinator serves (its election is the region's);
    /// `None`: the whole scene (WIRE.md, *Regions*).
    pub regions: Option<RegionSplit>,
}

/// What the coordinator did, returned when it shuts down.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RunSummary {
    /// Rounds run (no-op rounds included).
    pub rounds: u64,
    /// Rounds that published plans.
    pub planning_rounds: u64,
    /// Plans published.
    pub plans: u64,
    /// Payloads rejected: intents, states and plan-service requests.
    pub rejected_total: u64,
    /// Rounds dropped because they finished after their plans would have taken effect.
    pub late_rounds: u64,
    /// Rounds that failed (a planner error or a panic): logged, nothing published (the
    /// agents keep what they fly), the agents tried again at the next period.
    pub failed_rounds: u64,
    /// Latency of each planning round (ms), in order.
    pub latencies_ms: Vec<f64>,
    /// Agents handed to another region's coordinator.
    pub handovers_out: u64,
    /// Agents taken over from another region's coordinator.
    pub handovers_in: u64,
    /// Plans not sent because a region they came near refused them (or did not answer),
    /// or because they came near a motion approved for another region during their round.
    pub refused_at_borders: u64,
}

/// Loads the scene and the model of `config` (blocking; seconds for a large scene).
pub fn load_planner(config: &CoordinatorConfig) -> Result<Planner, CoordinatorError> {
    let scene = Scene::load(&config.env).map_err(|e| CoordinatorError::Scene(Box::new(e)))?;
    let scene = Scene { geo_origin: config.geo_origin.or(scene.geo_origin), ..scene };
    let path = match &config.model {
        ModelChoice::Bundled => ntm_network::bundled_coordination_weights(&config.env),
        ModelChoice::Path(p) => Some(p.clone()),
        ModelChoice::None => None,
    };
    let ntm = match path {
        Some(p) => Some(ntm_network::Ntm::load(&p, &scene).map_err(|e| CoordinatorError::Model(p, Box::new(e)))?),
        None => None,
    };
    Ok(Planner::new(scene, ntm, config.settings)?)
}

/// Agents a round budget is for: a round with more agents to plan from scratch gets the
/// budget once per this many ([`budget_for`]).
pub const AGENTS_PER_BUDGET: usize = 64;

/// The wall time a round of `agents` may take: `budget` once per [`AGENTS_PER_BUDGET`]
/// agents it must plan from scratch (not flying a plan of ours, or failed before), at least
/// once. A take-off burst of 1,024 drones cut at a 64-drone budget gets almost no optimizer
/// steps and most of its plans are refused, round after round; given the time its size
/// needs, most of it is cleared at once (its plans start that much later, as the lead
/// follows the budget). A fleet in steady flight plans few from scratch and keeps the
/// short budget.
pub fn budget_for(budget: Duration, agents: &[RoundAgent]) -> Duration {
    let fresh = agents.iter().filter(|a| !a.unconfirmed && (a.following.is_none() || a.failures > 0)).count();
    let times = fresh.div_ceil(AGENTS_PER_BUDGET).max(1);
    budget.saturating_mul(u32::try_from(times).unwrap_or(u32::MAX))
}

/// Wall time allowed for the gate after the optimizer's deadline (a round's optimizer
/// stops at its budget; the gate still runs, tens of milliseconds for a take-off burst of
/// 64: without this allowance a round that used its whole budget finished after its plans'
/// start and was planned again, the main job's first plans coming a round later).
const GATE_ALLOWANCE: Duration = Duration::from_millis(50);

/// Wall time allowed for delivering plans after a round.
const DELIVERY_MARGIN: Duration = Duration::from_millis(50);

/// How far ahead of the latest mission time (mission s) a round's plans start: at least
/// `min_lead_s`, and long enough, on a mission clock running at `rate`, for a round that
/// takes its `budget` and the gate's allowance (or as long as the slowest of the `recent`
/// rounds, wall) and then the delivery of its plans.
fn plan_lead_s(min_lead_s: f64, rate: f64, budget: Duration, recent: &VecDeque<Duration>) -> f64 {
    let slowest = recent.iter().copied().fold(budget + GATE_ALLOWANCE, Duration::max);
    min_lead_s.max(rate * (slowest + DELIVERY_MARGIN).as_secs_f64())
}

/// The lead grows by this multiple of the reported delivery lag ([`fleet::DeliveryLag`]).
const LAG_MARGIN_FACTOR: f64 = 1.5;

/// Rounds whose wall time the plans' lead is sized for (the slowest of them).
const LEAD_WINDOW: usize = 16;

/// Wall time the optimizer may spend on one plan-service request (all its departures; no
/// departure starts after it).
const SERVICE_BUDGET: Duration = Duration::from_secs(4);

/// Most departures the plan service tries for one request.
const SERVICE_DEPARTURES: usize = 16;

/// Time between the plan service's later departures (s): what an agent that the earlier
/// ones could not clear waits on its start for each.
const SERVICE_DEPARTURE_S: f64 = 1.0;

/// Wall time a whole plan-service request may take (its wait for the service's one slot,
/// search, optimizer, gate): a request not answered by then is answered `internal` (work
/// already started still holds the slot until it ends, so a flood of slow requests waits
/// instead of taking every core).
pub const SERVICE_DEADLINE: Duration = Duration::from_secs(10);

/// A finished round, handed back from the blocking pool.
#[derive(Debug)]
struct FinishedRound {
    /// The agents it planned, as they were when it started: the decisions index into them.
    agents: Vec<RoundAgent>,
    /// What it decided.
    outcome: RoundOutcome,
    /// When it started (wall): its latency and the next rounds' lead are measured from here.
    started: Instant,
}

/// What the blocking pool hands back for a round.
type RoundResult = Result<FinishedRound, PlannerError>;

/// Runs the coordinator on `session` until `shutdown` is cancelled (see the crate doc).
/// `planner` is loaded by the caller ([`load_planner`]) so that a restart need not reload it.
pub async fn run(
    session: zenoh::Session,
    config: CoordinatorConfig,
    planner: Arc<Planner>,
    shutdown: CancellationToken,
) -> Result<RunSummary, CoordinatorError> {
    let keys = match config.regions {
        Some(split) => FleetKeys::new(&config.fleet).in_region(split.index),
        None => FleetKeys::new(&config.fleet),
    };
    // Listen first, then announce: agents republish their intents when the token appears.
    let alive_sub =
        session.liveliness().declare_subscriber(keys.agents_alive()).history(true).with(net::queue()).await?;
    let intent_sub = session.declare_subscriber(keys.intents()).with(net::queue()).await?;
    let state_sub = session.declare_subscriber(keys.states()).with(net::queue()).await?;
    let queryable = session.declare_queryable(keys.plan_service()).with(net::queue()).await?;
    // Another coordinator's plans and statuses: a standby mirrors the plans as commitments,
    // and every coordinator learns the highest term in use. Its own are not delivered back
    // (remote origin only): the active one would decode every plan it sends, for nothing.
    let remote = zenoh::sample::Locality::Remote;
    let plans_sub = session.declare_subscriber(keys.plans()).allowed_origin(remote).with(net::queue()).await?;
    let status_sub = session.declare_subscriber(keys.status()).allowed_origin(remote).with(net::queue()).await?;
    let candidates_sub =
        session.liveliness().declare_subscriber(keys.candidates()).history(true).with(net::queue()).await?;
    // The active coordinator's token (whoever holds it) and this session's own links: a
    // standby elects again when the token goes, an active one stands by when isolated.
    let active_sub = session.liveliness().declare_subscriber(keys.coordinator_alive()).with(net::queue()).await?;
    let links = session.info().transport_events_listener().with(net::queue()).await?;
    // A split sky: the questions of the other regions' coordinators.
    let (approval_q, handover_q) = match config.regions {
        Some(split) => (
            Some(session.declare_queryable(keys.region_approval(split.index)).with(net::queue()).await?),
            Some(session.declare_queryable(keys.region_handover(split.index)).with(net::queue()).await?),
        ),
        None => (None, None),
    };
    let mut tick = tokio::time::interval(config.period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let me = (config.rank, config.id.clone());
    let candidate = session.liveliness().declare_token(keys.candidate(me.0, &me.1)).await?;
    // The answers of the other regions, from the tasks that ask them.
    let (border_tx, mut border_rx) = tokio::sync::mpsc::unbounded_channel();
    let mut coordinator = Coordinator::new(session.clone(), keys.clone(), config, planner, border_tx).await?;
    coordinator.announce();
    // The candidates already up, before the first election: a standby that started last
    // must not take over for the moment its history takes to arrive.
    coordinator.election.live = live_candidates(&session, &keys).await;
    coordinator.election.live.insert(me);
    // The caller's session is open: its declarations were exchanged when it opened, so the
    // first election need not wait (only a link that comes back later does).
    if !net::is_isolated(&session).await {
        coordinator.election.may_take_over_from = Some(Instant::now());
    }
    coordinator.elect().await;
    loop {
        let handled = tokio::select! {
            _ = shutdown.cancelled() => break,
            s = alive_sub.recv_async() => { let Ok(s) = s else { break }; coordinator.on_liveliness(&s).await }
            s = intent_sub.recv_async() => { let Ok(s) = s else { break }; coordinator.on_intent(&s).await; Ok(()) }
            s = state_sub.recv_async() => { let Ok(s) = s else { break }; coordinator.on_state(&s).await; Ok(()) }
            q = queryable.recv_async() => { let Ok(q) = q else { break }; coordinator.on_query(q); Ok(()) }
            s = candidates_sub.recv_async() => { let Ok(s) = s else { break }; coordinator.on_candidate(&s).await; Ok(()) }
            s = plans_sub.recv_async() => { let Ok(s) = s else { break }; coordinator.on_heard_plan(&s).await; Ok(()) }
            s = status_sub.recv_async() => { let Ok(s) = s else { break }; coordinator.on_heard_status(&s).await; Ok(()) }
            s = active_sub.recv_async() => { let Ok(s) = s else { break }; coordinator.on_active_token(&s).await; Ok(()) }
            e = links.recv_async() => { let Ok(_) = e else { break }; coordinator.on_link_change().await; Ok(()) }
            q = next_query(approval_q.as_ref()) => { let Ok(q) = q else { break }; coordinator.on_approval_query(q); Ok(()) }
            q = next_query(handover_q.as_ref()) => { let Ok(q) = q else { break }; coordinator.on_handover_query(q); Ok(()) }
            Some(e) = border_rx.recv() => { coordinator.on_border_event(e).await; Ok(()) }
            _ = tick.tick() => { coordinator.on_tick().await; Ok(()) }
            done = coordinator.round_finished() => coordinator.on_round_finished(done).await,
        };
        if let Err(e) = handled {
            tracing::warn!("an event could not be handled; the coordinator goes on: {}", error_chain(&e));
        }
        coordinator.start_round_if_due();
    }
    let summary = coordinator.shutdown().await;
    drop(candidate);
    Ok(summary)
}

/// The next query of `queryable`; never resolves without one.
async fn next_query(
    queryable: Option<&zenoh::query::Queryable<zenoh::handlers::FifoChannelHandler<Query>>>,
) -> Result<Query, zenoh::Error> {
    match queryable {
        Some(q) => q.recv_async().await,
        None => std::future::pending().await,
    }
}

/// The `(rank, id)` of the candidate tokens up now (a liveliness query, at most 1 s).
async fn live_candidates(session: &zenoh::Session, keys: &FleetKeys) -> BTreeSet<(u32, Id)> {
    let mut live = BTreeSet::new();
    let Ok(replies) = session.liveliness().get(keys.candidates()).timeout(CANDIDATES_TIMEOUT).await else {
        return live;
    };
    while let Ok(reply) = replies.recv_async().await {
        if let Some(c) = reply.result().ok().and_then(|s| keys.candidate_of(s.key_expr().as_str())) {
            live.insert(c);
        }
    }
    live
}

/// How long the first election waits for the candidates already up.
const CANDIDATES_TIMEOUT: Duration = Duration::from_secs(1);

/// How long a standby must have been linked to the fleet before it may take over: a link
/// that just came back brings the tokens of the coordinator that took over meanwhile a
/// moment later (measured: a liveliness query sent as the link opened found none).
const LINKED_BEFORE_TAKEOVER: Duration = Duration::from_secs(1);

/// Who is active among the fleet's coordinators, as this one sees it.
#[derive(Debug, Default)]
struct Election {
    /// The live candidates' `(rank, id)`, this one's included: the lowest takes over when
    /// no coordinator is active.
    live: BTreeSet<(u32, Id)>,
    /// The highest term seen in another coordinator's plans or statuses.
    max_term_seen: u64,
    /// While active: its term and the coordinator token agents follow.
    active: Option<(u64, LivelinessToken)>,
    /// From when a standby may take over (wall): [`LINKED_BEFORE_TAKEOVER`] after its link
    /// came back, so that the tokens of a coordinator that took over while it was cut off
    /// reach it first; `None` while isolated.
    may_take_over_from: Option<Instant>,
}

/// The network loop's state: what [`run`] keeps between events, one method per event.
#[derive(Debug)]
struct Coordinator {
    /// The session, to declare a plan publisher for each agent that appears.
    session: zenoh::Session,
    /// The fleet's key expressions: plan keys per agent, agents named by a key.
    keys: FleetKeys,
    /// The round budget, the least lead and the id the statuses carry.
    config: CoordinatorConfig,
    /// What the rounds plan with (shared with the blocking pool and the plan service).
    planner: Arc<Planner>,
    /// Members, intents, commitments and the mission clock: what a round plans from.
    fleet: FleetState,
    /// Where every round's status goes.
    status_pub: Publisher<'static>,
    /// Where rejected intents and states are reported (the plan service shares it).
    rejection_pub: Arc<Publisher<'static>>,
    /// Rejected intents and states in the log, rate-limited.
    rejection_log: RejectionLog,
    /// A plan publisher per live agent, declared when its token appears, so that a round's
    /// plans go out without declaring anything.
    plan_pubs: BTreeMap<Id, Publisher<'static>>,
    /// What the run did so far, returned at shutdown.
    summary: RunSummary,
    /// The round in the blocking pool, if one runs: rounds never overlap.
    running: Option<JoinHandle<RoundResult>>,
    /// The last published round's id (+1 per round that publishes).
    round_id: u64,
    /// Wall time of the last planning rounds: a plan that arrives after its time base is
    /// refused by its agent, so plans start as far ahead as rounds really take.
    recent_rounds: VecDeque<Duration>,
    /// The plan service's requests in flight, waited for at shutdown.
    tasks: TaskTracker,
    /// What the plan service's tasks share with the loop.
    service: Arc<PlanService>,
    /// Whether this coordinator is the active one, and its term.
    election: Election,
    /// The split sky's state, when this coordinator serves one region of it.
    border: Option<Border>,
}

impl Coordinator {
    /// Declares the publishers of status and rejections; an empty fleet.
    async fn new(
        session: zenoh::Session,
        keys: FleetKeys,
        config: CoordinatorConfig,
        planner: Arc<Planner>,
        border_tx: tokio::sync::mpsc::UnboundedSender<borders::BorderEvent>,
    ) -> Result<Self, CoordinatorError> {
        let limits = Limits::of(planner.scene());
        let regions = config
            .regions
            .map(|split| Regions::new(split, &planner.scene().bounds, planner.gate_thresholds().inter_distance_nu));
        let status_pub = net::publisher(&session, keys.status(), net::Urgency::Data).await?;
        let rejection_pub = Arc::new(net::publisher(&session, keys.rejections(), net::Urgency::Interactive).await?);
        let service = Arc::new(PlanService {
            planner: Arc::clone(&planner),
            limits,
            rejection_pub: Arc::clone(&rejection_pub),
            slots: Arc::new(Semaphore::new(1)),
            rejected_total: AtomicU64::new(0),
        });
        Ok(Self {
            session,
            fleet: FleetState::new(keys.clone(), limits, regions),
            keys,
            config,
            planner,
            status_pub,
            rejection_pub,
            rejection_log: RejectionLog::new(Instant::now()),
            plan_pubs: BTreeMap::new(),
            summary: RunSummary::default(),
            running: None,
            round_id: 0,
            recent_rounds: VecDeque::new(),
            tasks: TaskTracker::new(),
            service,
            election: Election::default(),
            border: regions.map(|r| Border::new(r, border_tx)),
        })
    }

    /// Logs that the coordinator is up.
    fn announce(&self) {
        let config = &self.config;
        tracing::info!(env = %config.env, fleet = %config.fleet, planner = ?self.planner.kind(), "coordinator up");
    }

    /// An agent's liveliness token appeared or vanished: it joins (with a plan publisher)
    /// or leaves the fleet.
    async fn on_liveliness(&mut self, sample: &Sample) -> Result<(), CoordinatorError> {
        let put = sample.kind() == SampleKind::Put;
        let Some(id) = self.fleet.on_liveliness(sample.key_expr().as_str(), put, Instant::now()) else { return Ok(()) };
        if !put {
            self.plan_pubs.remove(&id);
        } else if let btree_map::Entry::Vacant(slot) = self.plan_pubs.entry(id) {
            let key = self.keys.plan(slot.key());
            slot.insert(net::publisher(&self.session, key, net::Urgency::Interactive).await?);
        }
        Ok(())
    }

    /// An intent: taken in, or rejected (logged and published).
    async fn on_intent(&mut self, sample: &Sample) {
        let bytes = sample.payload().to_bytes();
        tracing::trace!(key = %sample.key_expr(), "intent");
        if let Err(rejection) = self.fleet.on_intent(sample.key_expr().as_str(), &bytes, &self.planner, Instant::now())
        {
            self.reject(&rejection).await;
        }
    }

    /// Logs a rejection (rate-limited) and publishes it, while active (a standby counts it
    /// but leaves the telling to the active coordinator, so that a sender hears of it
    /// once).
    async fn reject(&mut self, rejection: &Rejection) {
        self.rejection_log.record(rejection, Instant::now());
        if self.election.active.is_some() {
            net::put(&self.rejection_pub, rejection).await;
        }
    }

    /// A state: feeds the mission clock, or is rejected (counted and published).
    async fn on_state(&mut self, sample: &Sample) {
        let bytes = sample.payload().to_bytes();
        if let Err(rejection) = self.fleet.on_state(sample.key_expr().as_str(), &bytes, Instant::now()) {
            self.reject(&rejection).await;
        }
    }

    /// A plan-service query: answered by a task of its own, beside the loop.
    fn on_query(&self, query: Query) {
        if self.election.active.is_none() {
            // Standing by: the active coordinator answers.
            return;
        }
        let service = Arc::clone(&self.service);
        self.tasks.spawn(async move { serve_query(query, &service).await });
    }

    /// A coordinator's candidate token appeared or vanished: elect again.
    async fn on_candidate(&mut self, sample: &Sample) {
        let Some(candidate) = self.keys.candidate_of(sample.key_expr().as_str()) else { return };
        if sample.kind() == SampleKind::Put {
            self.election.live.insert(candidate);
        } else if candidate != self.me() {
            self.election.live.remove(&candidate);
        }
        self.elect().await;
    }

    /// This coordinator's `(rank, id)`.
    fn me(&self) -> (u32, Id) {
        (self.config.rank, self.config.id.clone())
    }

    /// A standby takes over when no coordinator is active, it is the lowest live candidate
    /// and it reaches the rest of the fleet. An active one is never displaced by a
    /// candidate of lower rank coming up (it stands by only on a higher term, or when
    /// isolated): a coordinator that comes back from a cut link finds the fleet served by
    /// the one that took over, and joins it as a standby.
    async fn elect(&mut self) {
        if self.election.active.is_some() || self.election.live.first() != Some(&self.me()) {
            return;
        }
        let settled = self.election.may_take_over_from.is_some_and(|t| Instant::now() >= t);
        if !settled || net::is_isolated(&self.session).await || self.another_is_active().await {
            return;
        }
        self.take_over().await;
    }

    /// Whether another coordinator's token is up (a liveliness query, at most 1 s; a
    /// failed query counts as yes, so that the next tick asks again).
    async fn another_is_active(&self) -> bool {
        let key = self.keys.coordinator_alive();
        let Ok(replies) = self.session.liveliness().get(key).timeout(CANDIDATES_TIMEOUT).await else {
            return true;
        };
        let mut any = false;
        while let Ok(reply) = replies.recv_async().await {
            any |= reply.result().is_ok();
        }
        any
    }

    /// The active coordinator's token came or went: when it went, a standby may take over.
    async fn on_active_token(&mut self, sample: &Sample) {
        if sample.kind() == SampleKind::Delete {
            self.elect().await;
        }
    }

    /// A link of this session opened or closed: an active coordinator left with no link
    /// stands by (it reaches nobody; the others elect a successor); a standby whose link
    /// is back may take over.
    async fn on_link_change(&mut self) {
        if net::is_isolated(&self.session).await {
            self.election.may_take_over_from = None;
            if self.election.active.is_some() {
                self.stand_by("isolated: no link to any other Zenoh node");
            }
        } else {
            self.election.may_take_over_from.get_or_insert_with(|| Instant::now() + LINKED_BEFORE_TAKEOVER);
        }
    }

    /// Becomes active with a term above every term seen: declares the coordinator token
    /// (agents re-announce their intents) and plans from the commitments it mirrored.
    async fn take_over(&mut self) {
        let unix_ms = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| u64::try_from(d.as_millis()).unwrap_or(u64::MAX));
        let term = (self.election.max_term_seen + 1).max(unix_ms);
        match self.session.liveliness().declare_token(self.keys.coordinator_alive()).await {
            Ok(token) => {
                self.election.active = Some((term, token));
                self.fleet.on_takeover();
                tracing::info!(term, rank = self.config.rank, "active");
            }
            Err(e) => tracing::warn!("cannot declare the coordinator token; standing by: {e}"),
        }
    }

    /// Stops being active: its token goes, its running round is dropped.
    fn stand_by(&mut self, why: &str) {
        if self.election.active.take().is_some() {
            if let Some(r) = self.running.take() {
                r.abort();
            }
            tracing::info!(rank = self.config.rank, "standing by: {why}");
        }
    }

    /// This coordinator's term while active.
    fn term(&self) -> Option<u64> {
        self.election.active.as_ref().map(|(term, _)| *term)
    }

    /// A term heard from another coordinator: a higher one than this one's means that one
    /// took over (this one was cut off, or started late): stand by.
    fn on_term(&mut self, term: u64) {
        self.election.max_term_seen = self.election.max_term_seen.max(term);
        if self.term().is_some_and(|mine| term > mine) {
            self.stand_by("another coordinator holds a higher term");
        }
    }

    /// A plan published on the fleet: another coordinator's of this region is mirrored
    /// while standing by; another region's always (its agent is a constraint here).
    async fn on_heard_plan(&mut self, sample: &Sample) {
        let Ok(plan) = wire::decode::<wire::Plan>(&sample.payload().to_bytes(), &self.service.limits) else { return };
        if plan.coordinator.as_ref() == Some(&self.config.id) {
            return;
        }
        if plan.region != self.region() {
            self.fleet.on_heard_plan(&plan, Instant::now());
            return;
        }
        self.on_term(plan.term.unwrap_or(0));
        if self.election.active.is_none() {
            self.fleet.on_heard_plan(&plan, Instant::now());
        }
    }

    /// The region this coordinator serves, if the sky is split.
    fn region(&self) -> Option<u32> {
        self.config.regions.map(|s| s.index)
    }

    /// A status published on the fleet: another coordinator's term.
    async fn on_heard_status(&mut self, sample: &Sample) {
        let Ok(status) = wire::decode::<CoordinatorStatus>(&sample.payload().to_bytes(), &self.service.limits) else {
            return;
        };
        if status.coordinator != self.config.id && status.region == self.region() {
            self.on_term(status.term.unwrap_or(0));
        }
    }

    /// The period passed: the next round looks at the fleet even if nothing changed, and a
    /// standby looks again at whether it should take over (a link that came back, a
    /// token's end that it missed).
    async fn on_tick(&mut self) {
        self.fleet.dirty = true;
        let now = Instant::now();
        for rejection in self.fleet.expire_without_token(now) {
            self.reject(&rejection).await;
        }
        self.rejection_log.flush_if_due(now);
        self.elect().await;
        self.on_border_tick();
    }

    /// Resolves when the running round finishes; never while none runs.
    async fn round_finished(&mut self) -> Result<RoundResult, JoinError> {
        match self.running.as_mut() {
            Some(handle) => handle.await,
            None => std::future::pending().await,
        }
    }

    /// The running round finished: its plans and status are published, unless they would
    /// arrive too late (then the fleet is planned again at once).
    async fn on_round_finished(&mut self, done: Result<RoundResult, JoinError>) -> Result<(), CoordinatorError> {
        self.running = None;
        let result = match done {
            Ok(Ok(round)) => Ok(round),
            Ok(Err(e)) => Err(CoordinatorError::Round(e)),
            Err(e) => Err(CoordinatorError::from(e)),
        };
        // The error is logged by the event loop, which goes on.
        let round = result.inspect_err(|_| self.summary.failed_rounds += 1)?;
        if self.election.active.is_none() {
            // It stood by while the round ran: another coordinator plans now.
            return Ok(());
        }
        let took = round.started.elapsed();
        if self.recent_rounds.len() == LEAD_WINDOW {
            self.recent_rounds.pop_front();
        }
        self.recent_rounds.push_back(took);
        if self.arrives_late(&round.outcome) {
            // Its plans would reach their agents after they take effect, and be
            // refused: plan again at once, with a lead sized for this round.
            tracing::info!(took_ms = took.as_secs_f64() * 1e3, "round finished after its plans' start; replanning");
            self.summary.late_rounds += 1;
            self.fleet.dirty = true;
        } else {
            self.finish_round(round).await;
        }
        // Held agents are tried again by the periodic rounds, not at once: what
        // blocks them (another agent passing) needs time to move on.
        Ok(())
    }

    /// Whether the plans of `outcome` would reach their agents after they take effect.
    fn arrives_late(&self, outcome: &RoundOutcome) -> bool {
        let wall = Instant::now();
        let margin_s = self.fleet.clock.rate(wall).unwrap_or(1.0) * DELIVERY_MARGIN.as_secs_f64();
        !outcome.is_noop() && self.fleet.clock.now_s(wall).is_some_and(|now_s| now_s + margin_s > outcome.t0_s)
    }

    /// Records a round's decisions in the fleet and publishes its plans and its status.
    async fn publish(&mut self, round: &FinishedRound) {
        self.round_id += 1;
        let mut plans = self.fleet.apply(self.round_id, &round.agents, &round.outcome);
        for plan in &mut plans {
            // At least the term of any plan it was sent (by the region it came from).
            plan.term = self.term().map(|t| t.max(self.fleet.term_floor(&plan.agent)));
            plan.coordinator = Some(self.config.id.clone());
            plan.region = self.region();
            self.fleet.raise_term_floor(&plan.agent, plan.term.unwrap_or(0));
        }
        // In both frames: a client speaking metres reads `trajectory_m`.
        let frame = self.service.limits.frame;
        let putting = Instant::now();
        for plan in &plans {
            if let Some(p) = self.plan_pubs.get(&plan.agent) {
                net::put_in(p, plan, &frame, Written::NuAndMetres).await;
            }
        }
        let latency_ms = round.started.elapsed().as_secs_f64() * 1e3;
        tracing::debug!(
            plans = plans.len(),
            put_ms = putting.elapsed().as_secs_f64() * 1e3,
            latency_ms,
            "plans published"
        );
        let rejected_total = self.rejected_total();
        let status = status_of(
            &self.config,
            &self.planner,
            self.round_id,
            &round.agents,
            &round.outcome,
            latency_ms,
            rejected_total,
        );
        let status = CoordinatorStatus { term: self.term(), region: self.region(), ..status };
        net::put(&self.status_pub, &status).await;
        self.summary.rounds += 1;
        if !plans.is_empty() {
            self.summary.planning_rounds += 1;
            self.summary.plans += plans.len() as u64;
            self.summary.latencies_ms.push(latency_ms);
        }
    }

    /// Starts a round in the blocking pool when something changed, none runs, and the
    /// mission clock is known.
    fn start_round_if_due(&mut self) {
        let wall = Instant::now();
        // The first round waits for the mission clock's rate: plans must not start late.
        let (None, true, Some(now_s), Some(rate)) =
            (&self.running, self.fleet.dirty, self.fleet.clock.now_s(wall), self.fleet.clock.rate(wall))
        else {
            return;
        };
        if self.election.active.is_none() || self.border.as_ref().is_some_and(|b| !b.idle()) {
            return;
        }
        self.fleet.dirty = false;
        self.fleet.expire_lost(now_s, wall);
        let mut agents = self.fleet.round_agents();
        if let Some(border) = &self.border {
            // Agents changing hands are not planned; what other regions' agents were
            // approved to fly is a constraint, like ours.
            for a in agents.iter_mut().filter(|a| border.handing.contains(&a.id)) {
                a.unconfirmed = true;
            }
            agents.extend(border.fixed_agents().filter(|a| !self.fleet.owns(&a.id)));
        }
        if agents.is_empty() {
            return;
        }
        // The round finishes within its budget (longer for a burst of agents to plan: see
        // `budget_for`); its plans take effect after that and their delivery, on the mission
        // clock.
        let budget = budget_for(self.config.round_budget, &agents);
        // Agents that refused plans as late said by how much: start that much further ahead
        // (with half again as margin) until the reports fade.
        let lead_s = plan_lead_s(self.config.lead_s, rate, budget, &self.recent_rounds)
            + LAG_MARGIN_FACTOR * self.fleet.lag.at(wall);
        // Plans start after every agent's motion does; a plan sent ahead of its time base
        // is seen with its lead-in (`fleet::Member::lead_in`), which starts at the present.
        let latest = agents.iter().map(|a| a.committed.start_s()).fold(now_s, f64::max);
        let t0_s = latest + lead_s;
        let deadline = wall + budget;
        tracing::debug!(agents = agents.len(), now_s, t0_s, rate, "round starts");
        let planner = Arc::clone(&self.planner);
        self.running = Some(tokio::task::spawn_blocking(move || {
            // Tests drive a round into an error here (inert unless a test configures it).
            fail::fail_point!("coordinator::round", |_| Err(PlannerError::Injected));
            let outcome = planner.round(&agents, t0_s, Some(deadline))?;
            Ok(FinishedRound { agents, outcome, started: wall })
        }));
    }

    /// Payloads rejected since start: the fleet's intents and states, and plan requests.
    fn rejected_total(&self) -> u64 {
        self.fleet.rejected_total + self.service.rejected_total.load(Ordering::Relaxed)
    }

    /// Stops: drops the running round, waits for the plan service's requests in flight,
    /// and returns what the run did.
    async fn shutdown(mut self) -> RunSummary {
        if let Some(r) = self.running.take() {
            r.abort();
        }
        self.tasks.close();
        self.tasks.wait().await;
        self.summary.rejected_total = self.rejected_total();
        tracing::info!(
            rounds = self.summary.rounds,
            plans = self.summary.plans,
            rejected = self.summary.rejected_total,
            "coordinator down"
        );
        self.summary
    }
}

fn status_of(
    config: &CoordinatorConfig,
    planner: &Planner,
    round: u64,
    agents: &[RoundAgent],
    outcome: &RoundOutcome,
    latency_ms: f64,
    rejected_total: u64,
) -> CoordinatorStatus {
    let ids = |pick: fn(&Decision) -> bool| {
        let mut v: Vec<Id> = outcome
            .decisions
            .iter()
            .filter(|d| pick(&d.decision))
            .filter_map(|d| agents.get(d.index))
            .map(|a| a.id.clone())
            .collect();
        v.sort();
        v
    };
    CoordinatorStatus {
        v: WIRE_VERSION,
        coordinator: config.id.clone(),
        round,
        planner: if outcome.used_network || outcome.is_noop() {
            planner.kind()
        } else {
            wire::PlannerKind::OptimizerOnly
        },
        agents: agents.len() as u32,
        planned: outcome.decisions.len() as u32,
        latency_ms,
        conflicts_before: outcome.conflicts_before,
        conflicts_after: outcome.conflicts_after,
        ecr_after: outcome.ecr_after,
        icr_after: outcome.icr_after,
        held: ids(|d| matches!(d, Decision::Hold(_))),
        kept_last: ids(|d| matches!(d, Decision::KeepLast(_))),
        term: None,
        rejected_total,
        region: None,
    }
}

/// What the plan service's tasks share with the loop.
#[derive(Debug)]
struct PlanService {
    /// What requests are planned with.
    planner: Arc<Planner>,
    /// The bounds every request is checked against.
    limits: Limits,
    /// Where refused requests are reported, beside their error replies.
    rejection_pub: Arc<Publisher<'static>>,
    /// One-shot requests plan one at a time beside the rounds: a flood of queries waits
    /// instead of taking every core from the fleet.
    slots: Arc<Semaphore>,
    /// Requests refused since start: counted by the tasks, added to the fleet's count in
    /// every status and in the summary.
    rejected_total: AtomicU64,
}

/// Answers one plan-service query: a [`PlanReply`], or an error reply carrying a
/// [`Rejection`] (also published on the rejection key, and counted).
async fn serve_query(query: Query, service: &PlanService) {
    let key = query.key_expr().to_string();
    let bytes = query.payload().map(|p| p.to_bytes().into_owned()).unwrap_or_default();
    let (planner, limits, slots) = (Arc::clone(&service.planner), service.limits, Arc::clone(&service.slots));
    // The deadline covers the wait for the slot too: under a flood of requests, each one
    // waiting is answered when its time is up, and takes no memory after that.
    let work = async move {
        let slot = slots.acquire_owned().await.map_err(|_| "the plan service is shutting down".to_owned())?;
        tokio::task::spawn_blocking(move || {
            let _slot = slot;
            plan_request(&planner, &bytes, &limits).map(|(reply, frame)| {
                // Answered in the frame asked in: in metres, the reply of a large request
                // would not fit the payload limit twice.
                let written = if frame == PositionFrame::SiteMetres { Written::Metres } else { Written::Nu };
                wire::encode_in(&reply, &limits.frame, written)
            })
        })
        .await
        .map_err(|e| error_chain(&CoordinatorError::Task(e)))
    };
    let result = match tokio::time::timeout(SERVICE_DEADLINE, work).await {
        Ok(Ok(answer)) => answer,
        Ok(Err(detail)) => Err((RejectReason::Internal, detail)),
        Err(_) => Err((RejectReason::Internal, format!("the request took longer than {SERVICE_DEADLINE:?}"))),
    };
    let sent = match result {
        Ok(encoded) => match encoded {
            Ok(b) => query.reply(key.clone(), b).await,
            Err(e) => query.reply_err(e.to_string()).await,
        },
        Err((reason, detail)) => {
            if reason == RejectReason::Internal {
                tracing::error!(%key, "the plan service failed: {detail}");
            }
            // Counted before the reply: once a client has it, every later status and the summary
            // include it.
            service.rejected_total.fetch_add(1, Ordering::Relaxed);
            let rejection = Rejection { v: WIRE_VERSION, agent: None, key: key.clone(), reason, detail };
            net::put(&service.rejection_pub, &rejection).await;
            match wire::encode(&rejection) {
                Ok(b) => query.reply_err(b).await,
                Err(e) => query.reply_err(e.to_string()).await,
            }
        }
    };
    if let Err(e) = sent {
        tracing::warn!(%key, "reply failed: {e}");
    }
}

/// The plan service's work: decode, check, then plan every agent from its start in
/// departures (1 s apart): the first plans the whole request, the next
/// (A* proposals, more optimizer steps: what a live fleet's held drones get) the agents it
/// could not clear around the cleared ones, at the same time, and each later one what is
/// left, departing one interval later; until every agent is cleared, the budget is spent
/// or two departures in a row cleared nobody. An agent that departs later waits on its
/// start until then (its trajectory's first row stays there). A refusal carries its
/// reason: the request's fault, or [`RejectReason::Internal`] when the planner failed.
/// Returns the reply and the frame the request gave its positions in.
pub fn plan_request(
    planner: &Planner,
    bytes: &[u8],
    limits: &Limits,
) -> Result<(PlanReply, PositionFrame), (RejectReason, String)> {
    let started = Instant::now();
    let deadline = started + SERVICE_BUDGET;
    let (req, frame): (PlanRequest, _) =
        wire::decode_in_frame(bytes, limits).map_err(|e| (e.reason(), e.to_string()))?;
    let mut agents = request_agents(planner, &req)?;
    // Per agent: its plan once cleared, else its latest candidate and why it failed.
    let mut cleared: Vec<Option<TimedTrajectory>> = vec![None; agents.len()];
    let mut refused: Vec<Option<(TimedTrajectory, GateVerdict)>> = vec![None; agents.len()];
    let (mut used_network, mut fruitless) = (false, 0);
    for departure in 0..SERVICE_DEPARTURES {
        if departure > 0 && (fruitless == 2 || Instant::now() >= deadline || !cleared.contains(&None)) {
            break;
        }
        let t0_s = SERVICE_DEPARTURE_S * departure.saturating_sub(1) as f64;
        let outcome = planner
            .round(&agents, t0_s, Some(deadline))
            .map_err(|e| (RejectReason::Internal, format!("planning: {}", error_chain(&e))))?;
        used_network |= outcome.used_network;
        fruitless += 1;
        for d in outcome.decisions {
            match d.decision {
                Decision::Follow(plan) => {
                    fruitless = 0;
                    // Cleared: a constraint from now on, never replanned (as a live
                    // fleet's agent whose plan is not answered yet).
                    let a = &mut agents[d.index];
                    (a.committed, a.grounded, a.unconfirmed, a.following) = (plan.clone(), false, true, Some(1));
                    cleared[d.index] = Some(plan);
                }
                Decision::Hold(_) | Decision::KeepLast(_) | Decision::KeepOwnPath => {
                    agents[d.index].failures += 1;
                    refused[d.index] = Some((d.candidate, d.verdict));
                }
            }
        }
    }
    let mut reply = PlanReply {
        v: WIRE_VERSION,
        planner: if used_network { planner.kind() } else { wire::PlannerKind::OptimizerOnly },
        trajectories: Vec::with_capacity(agents.len()),
        valid: Vec::with_capacity(agents.len()),
        latency_ms: 0.0,
        reasons: Vec::with_capacity(agents.len()),
    };
    for (plan, refusal) in cleared.into_iter().zip(refused) {
        let (motion, reason) = match (plan, refusal) {
            (Some(plan), _) => (plan, None),
            (None, Some((candidate, GateVerdict::Unsafe))) => (candidate, Some(wire::Uncleared::Unsafe)),
            (None, Some((candidate, _))) => (candidate, Some(wire::Uncleared::Conflicts)),
            (None, None) => return Err((RejectReason::Internal, "an agent was never planned".into())),
        };
        // From the request's time 0: waiting at the start until the departure.
        reply.trajectories.push(wire::to_rows(&motion.remainder(0.0, motion.end_s())));
        reply.valid.push(reason.is_none());
        reply.reasons.push(reason);
    }
    reply.latency_ms = started.elapsed().as_secs_f64() * 1e3;
    Ok((reply, frame))
}

/// A request's agents, each hovering at its start (in the air: an obstacle to the others
/// for as long as it waits there): refused if a start or a goal is too close to an
/// obstacle.
fn request_agents(planner: &Planner, req: &PlanRequest) -> Result<Vec<RoundAgent>, (RejectReason, String)> {
    let mut agents = Vec::with_capacity(req.starts.len());
    for (i, (s, g)) in req.starts.iter().zip(&req.goals).enumerate() {
        let (start, goal) = (wire::to_point(s), wire::to_point(g));
        for (what, p) in [("starts", start), ("goals", goal)] {
            if !planner.is_free(&p) {
                return Err((
                    RejectReason::InsideObstacle,
                    format!("{what}[{i}] is within the safety distance of an obstacle"),
                ));
            }
        }
        // Ours, not the request's: `q{i}` is a valid id for every index a request can have.
        let id = Id::try_from(format!("q{i}")).map_err(|e| (RejectReason::Internal, e.to_string()))?;
        agents.push(RoundAgent {
            id,
            goal,
            committed: TimedTrajectory::hover(start, 0.0, 1.0),
            following: None,
            failures: 0,
            grounded: false,
            unconfirmed: false,
            prior: None,
            take_off_s: None,
        });
    }
    Ok(agents)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ntm_common::Point;

    fn agent(i: usize, following: Option<u64>, failures: u32) -> RoundAgent {
        RoundAgent {
            id: Id::numbered("a", i).expect("id"),
            goal: Point::new(0.5, 0.5, 0.5),
            committed: TimedTrajectory::hover(Point::new(0.0, 0.0, 0.0), 0.0, 1.0),
            following,
            failures,
            grounded: following.is_none(),
            unconfirmed: false,
            prior: None,
            take_off_s: None,
        }
    }

    #[test]
    fn a_round_that_spends_its_budget_and_then_gates_delivers_before_its_plans_start() {
        let (budget, rate) = (Duration::from_millis(150), 10.0);
        // On time when its end plus the delivery margin comes before the plans' start (the
        // coordinator's `arrives_late`, in wall time since the round started).
        let on_time = |lead_s: f64, took: Duration| rate * (took + DELIVERY_MARGIN).as_secs_f64() <= lead_s + 1e-9;
        let first = plan_lead_s(0.2, rate, budget, &VecDeque::new());
        assert!(on_time(first, budget + GATE_ALLOWANCE), "the optimizer's budget, then the gate: {first}");
        assert!(!on_time(first, budget + GATE_ALLOWANCE + Duration::from_millis(5)));
        // After a slower round, the lead covers one as slow.
        let slow = Duration::from_millis(420);
        let later = plan_lead_s(0.2, rate, budget, &VecDeque::from([Duration::from_millis(90), slow]));
        assert!(on_time(later, slow) && later > first);
        // A slow clock: at least the least lead.
        assert_eq!(plan_lead_s(0.2, 0.01, budget, &VecDeque::new()), 0.2);
    }

    #[test]
    fn a_burst_of_fresh_agents_gets_the_budget_once_per_64() {
        let b = Duration::from_millis(150);
        let fleet = |fresh: usize, flying: usize| -> Vec<RoundAgent> {
            (0..fresh).map(|i| agent(i, None, 0)).chain((0..flying).map(|i| agent(fresh + i, Some(1), 0))).collect()
        };
        assert_eq!(budget_for(b, &[]), b);
        assert_eq!(budget_for(b, &fleet(64, 900)), b, "flying agents do not count");
        assert_eq!(budget_for(b, &fleet(65, 0)), 2 * b);
        assert_eq!(budget_for(b, &fleet(1024, 0)), 16 * b);
        let mut failed = fleet(0, 65);
        for a in &mut failed {
            a.failures = 1;
        }
        assert_eq!(budget_for(b, &failed), 2 * b, "agents that failed before are planned afresh");
        for a in &mut failed {
            a.unconfirmed = true;
        }
        assert_eq!(budget_for(b, &failed), b, "agents not replanned do not count");
    }
}
