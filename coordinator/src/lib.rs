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
//!   publishes their plans and status.
//! - [`cli`]: the binary's flags and their validation into a [`CoordinatorConfig`].
//!
//! The binary (`src/main.rs`) opens the session and calls [`run`].

pub mod cli;
pub mod fleet;
pub mod planner;

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use ntm_common::Scene;
use ntm_common::TimedTrajectory;
use ntm_net as net;
use ntm_wire::{
    self as wire, CoordinatorStatus, FleetKeys, Id, Limits, PlanReply, PlanRequest, RejectReason, Rejection,
    WIRE_VERSION,
};
use tokio_util::sync::CancellationToken;
use zenoh::sample::SampleKind;

use crate::fleet::FleetState;
use crate::planner::{Decision, Planner, PlannerError, PlannerSettings, RoundAgent, RoundOutcome};

/// Why the coordinator stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum CoordinatorError {
    /// The scene could not be loaded.
    #[error("scene: {0}")]
    Scene(Box<ntm_common::scene::SceneError>),
    /// The model could not be loaded.
    #[error("model {0}: {1}")]
    Model(PathBuf, Box<ntm_network::NtmError>),
    /// The planner could not be built.
    #[error(transparent)]
    Planner(#[from] PlannerError),
    /// Zenoh failed.
    #[error(transparent)]
    Net(#[from] net::NetError),
    /// A blocking task panicked or was cancelled.
    #[error("planning task: {0}")]
    Task(String),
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
    /// Payloads rejected.
    pub rejected_total: u64,
    /// Rounds dropped because they finished after their plans would have taken effect.
    pub late_rounds: u64,
    /// Latency of each planning round (ms), in order.
    pub latencies_ms: Vec<f64>,
}

/// Loads the scene and the model of `config` (blocking; seconds for a large scene).
pub fn load_planner(config: &CoordinatorConfig) -> Result<Planner, CoordinatorError> {
    let scene = Scene::load(&config.env).map_err(|e| CoordinatorError::Scene(Box::new(e)))?;
    let path = match &config.model {
        ModelChoice::Bundled => ntm_network::bundled_weights(&config.env, 8),
        ModelChoice::Path(p) => Some(p.clone()),
        ModelChoice::None => None,
    };
    let ntm = match path {
        Some(p) => Some(ntm_network::Ntm::load(&p, &scene).map_err(|e| CoordinatorError::Model(p, Box::new(e)))?),
        None => None,
    };
    Ok(Planner::new(scene, ntm, config.settings)?)
}

/// Wall time allowed for the gate after the optimizer's deadline and for delivering plans.
const DELIVERY_MARGIN: Duration = Duration::from_millis(50);

/// Rounds whose wall time the plans' lead is sized for (the slowest of them).
const LEAD_WINDOW: usize = 16;

/// Wall time the optimizer may spend on one plan-service request (both attempts).
const SERVICE_BUDGET: Duration = Duration::from_secs(2);

/// A finished round, handed back from the blocking pool.
type RoundResult = Result<(Vec<RoundAgent>, RoundOutcome, Instant), PlannerError>;

/// Runs the coordinator on `session` until `shutdown` is cancelled (see the crate doc).
/// `planner` is loaded by the caller ([`load_planner`]) so that a restart need not reload it.
pub async fn run(
    session: zenoh::Session,
    config: CoordinatorConfig,
    planner: Arc<Planner>,
    shutdown: CancellationToken,
) -> Result<RunSummary, CoordinatorError> {
    let keys = FleetKeys::new(&config.fleet);
    let limits = Limits { bounds: planner.scene().bounds };
    let mut fleet = FleetState::new(keys.clone(), limits);
    let mut summary = RunSummary::default();

    // Listen first, then announce: agents republish their intents when the token appears.
    let alive_sub =
        session.liveliness().declare_subscriber(keys.agents_alive()).history(true).with(net::queue()).await?;
    let intent_sub = session.declare_subscriber(keys.intents()).with(net::queue()).await?;
    let state_sub = session.declare_subscriber(keys.states()).with(net::queue()).await?;
    let queryable = session.declare_queryable(keys.plan_service()).with(net::queue()).await?;
    let status_pub = net::publisher(&session, keys.status(), net::Urgency::Data).await?;
    let rejection_pub = Arc::new(net::publisher(&session, keys.rejections(), net::Urgency::Interactive).await?);
    let mut plan_pubs: BTreeMap<Id, zenoh::pubsub::Publisher<'static>> = BTreeMap::new();
    let token = session.liveliness().declare_token(keys.coordinator_alive()).await?;
    tracing::info!(env = %config.env, fleet = %config.fleet, planner = ?planner.kind(), "coordinator up");

    let mut tick = tokio::time::interval(config.period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut running: Option<tokio::task::JoinHandle<RoundResult>> = None;
    let mut round_id: u64 = 0;
    // Wall time of the last planning rounds: a plan that arrives after its time base is
    // refused by its agent, so plans start as far ahead as rounds really take.
    let mut recent_rounds: std::collections::VecDeque<Duration> = std::collections::VecDeque::new();
    let tasks = tokio_util::task::TaskTracker::new();
    // One-shot requests plan one at a time beside the rounds: a flood of queries waits
    // instead of taking every core from the fleet.
    let service_slots = Arc::new(tokio::sync::Semaphore::new(1));
    loop {
        tokio::select! {
            _ = shutdown.cancelled() => break,
            s = alive_sub.recv_async() => {
                let Ok(s) = s else { break };
                let put = s.kind() == SampleKind::Put;
                if let Some(id) = fleet.on_liveliness(s.key_expr().as_str(), put) {
                    if put {
                        if let std::collections::btree_map::Entry::Vacant(slot) = plan_pubs.entry(id) {
                            let key = keys.plan(slot.key());
                            slot.insert(net::publisher(&session, key, net::Urgency::Interactive).await?);
                        }
                    } else {
                        plan_pubs.remove(&id);
                    }
                }
            }
            s = intent_sub.recv_async() => {
                let Ok(s) = s else { break };
                let bytes = s.payload().to_bytes();
                if let Err(rejection) = fleet.on_intent(s.key_expr().as_str(), &bytes, &planner, Instant::now()) {
                    tracing::warn!(key = %rejection.key, reason = ?rejection.reason, "{}", rejection.detail);
                    net::put(&rejection_pub, &rejection).await;
                }
            }
            s = state_sub.recv_async() => {
                let Ok(s) = s else { break };
                if let Err(e) = fleet.on_state(&s.payload().to_bytes(), Instant::now()) {
                    fleet.count_rejection();
                    let rejection = Rejection { v: WIRE_VERSION, agent: keys.agent_of(s.key_expr().as_str()), key: s.key_expr().to_string(), reason: e.reason(), detail: e.to_string() };
                    net::put(&rejection_pub, &rejection).await;
                }
            }
            q = queryable.recv_async() => {
                let Ok(query) = q else { break };
                let planner = planner.clone();
                let rejection_pub = rejection_pub.clone();
                let slots = service_slots.clone();
                tasks.spawn(async move {
                    let Ok(_slot) = slots.acquire_owned().await else { return };
                    serve_query(query, planner, limits, rejection_pub).await
                });
            }
            _ = tick.tick() => fleet.dirty = true,
            done = async {
                match running.as_mut() {
                    Some(handle) => handle.await,
                    None => std::future::pending().await,
                }
            } => {
                running = None;
                let (agents, outcome, started) = done.map_err(|e| CoordinatorError::Task(e.to_string()))??;
                let took = started.elapsed();
                if recent_rounds.len() == LEAD_WINDOW {
                    recent_rounds.pop_front();
                }
                recent_rounds.push_back(took);
                let wall = Instant::now();
                let margin_s = fleet.clock.rate(wall).unwrap_or(1.0) * DELIVERY_MARGIN.as_secs_f64();
                if !outcome.is_noop() && fleet.clock.now_s(wall).is_some_and(|now_s| now_s + margin_s > outcome.t0_s) {
                    // Its plans would reach their agents after they take effect, and be
                    // refused: plan again at once, with a lead sized for this round.
                    tracing::info!(took_ms = took.as_secs_f64() * 1e3, "round finished after its plans' start; replanning");
                    summary.late_rounds += 1;
                    fleet.dirty = true;
                } else {
                    round_id += 1;
                    let plans = fleet.apply(round_id, &agents, &outcome);
                    for plan in &plans {
                        if let Some(p) = plan_pubs.get(&plan.agent) {
                            net::put(p, plan).await;
                        }
                    }
                    let latency_ms = started.elapsed().as_secs_f64() * 1e3;
                    let status = status_of(&config, &planner, round_id, &agents, &outcome, latency_ms, fleet.rejected_total);
                    net::put(&status_pub, &status).await;
                    summary.rounds += 1;
                    if !plans.is_empty() {
                        summary.planning_rounds += 1;
                        summary.plans += plans.len() as u64;
                        summary.latencies_ms.push(latency_ms);
                    }
                }
                // Held agents are tried again by the periodic rounds, not at once: what
                // blocks them (another agent passing) needs time to move on.
            }
        }
        let wall = Instant::now();
        // The first round waits for the mission clock's rate: plans must not start late.
        if let (None, true, Some(now_s), Some(rate)) =
            (&running, fleet.dirty, fleet.clock.now_s(wall), fleet.clock.rate(wall))
        {
            fleet.dirty = false;
            let agents = fleet.round_agents();
            if !agents.is_empty() {
                // The round finishes within its budget; its plans take effect after that
                // and their delivery, on the mission clock.
                let slowest = recent_rounds.iter().copied().fold(config.round_budget, Duration::max);
                let lead_s = config.lead_s.max(rate * (slowest + DELIVERY_MARGIN).as_secs_f64());
                let latest = agents.iter().map(|a| a.committed.start_s()).fold(now_s, f64::max);
                let t0_s = latest + lead_s;
                let deadline = wall + config.round_budget;
                let planner = planner.clone();
                running = Some(tokio::task::spawn_blocking(move || {
                    let outcome = planner.round(&agents, t0_s, Some(deadline))?;
                    Ok((agents, outcome, wall))
                }));
            }
        }
    }
    if let Some(r) = running.take() {
        r.abort();
    }
    tasks.close();
    tasks.wait().await;
    drop(token);
    summary.rejected_total = fleet.rejected_total;
    tracing::info!(
        rounds = summary.rounds,
        plans = summary.plans,
        rejected = summary.rejected_total,
        "coordinator down"
    );
    Ok(summary)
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
            .filter(|(_, d, _)| pick(d))
            .filter_map(|(i, _, _)| agents.get(*i))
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
        rejected_total,
    }
}

/// Answers one plan-service query: a [`PlanReply`], or an error reply carrying a
/// [`Rejection`] (also published on the rejection key).
async fn serve_query(
    query: zenoh::query::Query,
    planner: Arc<Planner>,
    limits: Limits,
    rejection_pub: Arc<zenoh::pubsub::Publisher<'static>>,
) {
    let key = query.key_expr().to_string();
    let bytes = query.payload().map(|p| p.to_bytes().into_owned()).unwrap_or_default();
    let answer = tokio::task::spawn_blocking(move || plan_request(&planner, &bytes, &limits)).await;
    let result = match answer {
        Ok(r) => r,
        Err(e) => Err((RejectReason::Malformed, format!("planning task failed: {e}"))),
    };
    let sent = match result {
        Ok(reply) => match wire::encode(&reply) {
            Ok(b) => query.reply(key.clone(), b).await,
            Err(e) => query.reply_err(e.to_string()).await,
        },
        Err((reason, detail)) => {
            let rejection = Rejection { v: WIRE_VERSION, agent: None, key: key.clone(), reason, detail };
            net::put(&rejection_pub, &rejection).await;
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

/// The plan service's work: decode, check, plan every agent from hovering at its start.
pub fn plan_request(planner: &Planner, bytes: &[u8], limits: &Limits) -> Result<PlanReply, (RejectReason, String)> {
    let started = Instant::now();
    let req: PlanRequest = wire::decode(bytes, limits).map_err(|e| (e.reason(), e.to_string()))?;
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
        let id = Id::try_from(format!("q{i}")).map_err(|e| (RejectReason::Malformed, e.to_string()))?;
        agents.push(RoundAgent {
            id,
            goal,
            committed: TimedTrajectory::hover(start, 0.0, 1.0),
            following: None,
            failures: 0,
            grounded: true,
            unconfirmed: false,
            prior: None,
        });
    }
    let plan = |agents: &[RoundAgent]| {
        planner.round(agents, 0.0, Some(started + SERVICE_BUDGET)).map_err(|e| (RejectReason::Malformed, e.to_string()))
    };
    let valid_count =
        |o: &RoundOutcome| o.decisions.iter().filter(|(_, d, _)| matches!(d, Decision::Follow(_))).count();
    let mut outcome = plan(&agents)?;
    if valid_count(&outcome) < agents.len() {
        // The fallback a live fleet gets on its next round: A* proposals, more steps.
        agents.iter_mut().for_each(|a| a.failures = 1);
        let second = plan(&agents)?;
        if valid_count(&second) > valid_count(&outcome) {
            outcome = second;
        }
    }
    let mut trajectories = vec![Vec::new(); agents.len()];
    let mut valid = vec![false; agents.len()];
    for (i, decision, candidate) in &outcome.decisions {
        trajectories[*i] = wire::to_rows(&candidate.trajectory);
        valid[*i] = matches!(decision, Decision::Follow(_));
    }
    Ok(PlanReply {
        v: WIRE_VERSION,
        planner: if outcome.used_network { planner.kind() } else { wire::PlannerKind::OptimizerOnly },
        trajectories,
        valid,
        latency_ms: started.elapsed().as_secs_f64() * 1e3,
    })
}
