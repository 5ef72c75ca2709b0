//! The swarm: N drones, each on its own Zenoh session, flown on one simulation clock and
//! watched by one world model, until every drone has arrived (or left) or time runs out.
//!
//! # Per drone on the wire
//! A liveliness token `alive/agent/<id>`; intents (on start, on every change, when a
//! coordinator appears, and every `intent_period`); states at `state_rate_hz`; a
//! subscriber on its plan key. Session 0 also watches the coordinator's liveliness token
//! and its status (for the report's round latencies).

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use ntm_common::metrics::Thresholds;
use ntm_common::stats::Spread;
use ntm_common::{ExactSdf, Scene};
use ntm_net::{self as net, Urgency};
use ntm_wire::{self as wire, AgentMode, CoordinatorStatus, FleetKeys, Id, Limits, Plan};
use serde::Serialize;
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;
use zenoh::sample::SampleKind;

use crate::SimError;
use crate::drone::{Drone, Reaction};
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
    /// The drones' speed limit (nu/s).
    pub max_speed_nu_per_s: f32,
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
    /// From publishing a request intent (hovering, asking for a plan) to receiving the
    /// plan that answers it (wall ms).
    pub intent_to_plan_ms: Option<Spread>,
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

enum Event {
    Plan(usize, Instant, Vec<u8>),
    Coordinator(bool),
    Status(Vec<u8>),
}

struct Link {
    token: Option<zenoh::liveliness::LivelinessToken>,
    intent: zenoh::pubsub::Publisher<'static>,
    state: zenoh::pubsub::Publisher<'static>,
    _plans: zenoh::pubsub::Subscriber<()>,
    /// Request intents awaiting a plan: `seq` → when it was published.
    requests: BTreeMap<u64, Instant>,
}

/// Flies the swarm of `config` over `sessions` (one per drone, in mission order) in
/// `scene` until every drone has arrived or left, the timeout, or `shutdown`.
pub async fn run(
    sessions: &[zenoh::Session],
    scene: &Scene,
    sdf: &ExactSdf,
    config: &SwarmConfig,
    shutdown: CancellationToken,
) -> Result<SwarmReport, SimError> {
    let n = config.missions.len();
    if sessions.len() != n || n == 0 {
        return Err(SimError::Config(format!("{} sessions for {n} drones", sessions.len())));
    }
    if let Some(&(i, _)) = config.joins.iter().chain(&config.departures).find(|(i, t)| *i >= n || !t.is_finite()) {
        return Err(SimError::Config(format!("a join or departure names drone {i} of {n}, or a non-finite time")));
    }
    let keys = FleetKeys::new(&config.fleet);
    let limits = Limits { bounds: scene.bounds };
    let (tx, mut rx) = mpsc::unbounded_channel::<Event>();
    let mut drones: Vec<Drone> =
        config.missions.iter().map(|m| Drone::new(m.id.clone(), m.start, m.goal, config.max_speed_nu_per_s)).collect();
    let mut links = Vec::with_capacity(n);
    for (i, (s, d)) in sessions.iter().zip(&drones).enumerate() {
        let tx = tx.clone();
        let plans = s
            .declare_subscriber(keys.plan(&d.id))
            .callback(move |sample| {
                let _ = tx.send(Event::Plan(i, Instant::now(), sample.payload().to_bytes().into_owned()));
            })
            .await?;
        links.push(Link {
            token: None,
            intent: net::publisher(s, keys.intent(&d.id), Urgency::Data).await?,
            state: net::publisher(s, keys.state(&d.id), Urgency::Data).await?,
            _plans: plans,
            requests: BTreeMap::new(),
        });
    }
    let coordinator_tx = tx.clone();
    let _coordinator = sessions[0]
        .liveliness()
        .declare_subscriber(keys.coordinator_alive())
        .history(true)
        .callback(move |s| {
            let _ = coordinator_tx.send(Event::Coordinator(s.kind() == SampleKind::Put));
        })
        .await?;
    let _status = sessions[0]
        .declare_subscriber(keys.status())
        .callback(move |s| {
            let _ = tx.send(Event::Status(s.payload().to_bytes().into_owned()));
        })
        .await?;

    let clock = SimClock::start(config.speedup);
    let started = Instant::now();
    let mut joined: Vec<bool> = (0..n).map(|i| !config.joins.iter().any(|&(k, _)| k == i)).collect();
    for i in (0..n).filter(|&i| joined[i]) {
        links[i].token = Some(sessions[i].liveliness().declare_token(keys.agent_alive(&drones[i].id)).await?);
        publish_intent(&mut drones[i], &mut links[i], 0.0).await;
    }
    let mut world = CollisionMonitor::new(sdf, scene.bounds, config.thresholds);
    let mut flown: Vec<Vec<[f32; 4]>> = drones.iter().map(|d| vec![[0.0, d.start.x, d.start.y, d.start.z]]).collect();
    let mut gone = vec![false; n];
    let mut latencies_ms = Vec::new();
    let mut round_ms = Vec::new();
    let mut bad_plans = 0u64;
    let (mut sim_t, mut next_record) = (0.0f64, RECORD_EVERY_S);
    let state_period = Duration::from_secs_f64(1.0 / config.state_rate_hz);
    let (mut next_state, mut next_intent) = (started, started + config.intent_period);
    let mut ticker = tokio::time::interval(TICK);
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut timed_out = false;
    loop {
        tokio::select! {
            _ = shutdown.cancelled() => break,
            ev = rx.recv() => match ev {
                None => break,
                Some(Event::Plan(i, at, bytes)) => {
                    let plan = match wire::decode::<Plan>(&bytes, &limits) {
                        Ok(p) if p.agent == drones[i].id => p,
                        _ => { bad_plans += 1; continue; }
                    };
                    if let Some(sent) = links[i].requests.remove(&plan.intent_seq) {
                        latencies_ms.push(at.duration_since(sent).as_secs_f64() * 1e3);
                    }
                    if joined[i] && !gone[i] && drones[i].on_plan(&plan, clock.at(at)) == Reaction::IntentChanged {
                        publish_intent(&mut drones[i], &mut links[i], clock.at(Instant::now())).await;
                    }
                }
                Some(Event::Coordinator(up)) => {
                    let now = clock.at(Instant::now());
                    for i in active(&joined, &gone, &drones) {
                        if up { drones[i].on_coordinator_found() } else { drones[i].on_coordinator_lost(); }
                        links[i].requests.clear();
                        publish_intent(&mut drones[i], &mut links[i], now).await;
                    }
                }
                Some(Event::Status(bytes)) => {
                    if let Ok(s) = wire::decode::<CoordinatorStatus>(&bytes, &limits)
                        && s.planned > 0
                    {
                        round_ms.push(s.latency_ms);
                    }
                }
            },
            _ = ticker.tick() => {
                let wall = Instant::now();
                let now = clock.at(wall);
                for &(i, at) in &config.joins {
                    if at <= now && !joined[i] {
                        joined[i] = true;
                        links[i].token = Some(sessions[i].liveliness().declare_token(keys.agent_alive(&drones[i].id)).await?);
                        publish_intent(&mut drones[i], &mut links[i], now).await;
                    }
                }
                while sim_t < now {
                    let t1 = (sim_t + config.max_step_s).min(now);
                    for &(i, at) in &config.departures {
                        if at <= t1 && !gone[i] && drones[i].on_mission() {
                            gone[i] = true;
                            links[i].token = None;
                        }
                    }
                    let moves: Vec<_> = (0..n).map(|i| if gone[i] || !joined[i] { None } else { drones[i].step(sim_t, t1) }).collect();
                    world.check_step(t1, &moves);
                    sim_t = t1;
                    if sim_t >= next_record {
                        next_record += RECORD_EVERY_S;
                        for (i, m) in moves.iter().enumerate() {
                            if let Some((_, p)) = m {
                                flown[i].push([sim_t as f32, p.x, p.y, p.z]);
                            }
                        }
                    }
                }
                for i in 0..n {
                    if joined[i] && !gone[i] && !drones[i].on_mission() && links[i].token.is_some() {
                        // Arrived: tell the fleet once, land, leave.
                        let state = drones[i].state(now);
                        net::put(&links[i].state, &state).await;
                        links[i].token = None;
                    }
                }
                if wall >= next_state {
                    next_state = wall + state_period;
                    for i in active(&joined, &gone, &drones) {
                        let state = drones[i].state(now);
                        net::put(&links[i].state, &state).await;
                    }
                }
                if wall >= next_intent {
                    next_intent = wall + config.intent_period;
                    for i in active(&joined, &gone, &drones) {
                        publish_intent(&mut drones[i], &mut links[i], now).await;
                    }
                }
                if (0..n).all(|i| joined[i] && (gone[i] || !drones[i].on_mission())) {
                    break;
                }
                if wall.duration_since(started) >= config.timeout {
                    timed_out = true;
                    break;
                }
            }
        }
    }
    for l in &mut links {
        l.token = None;
    }
    Ok(SwarmReport {
        agents: n,
        arrived: drones.iter().filter(|d| d.mode == AgentMode::Arrived).count(),
        departed: gone.iter().filter(|&&g| g).count(),
        env_collisions: world.env_collisions(),
        inter_collisions: world.inter_collisions(),
        collisions: world.collisions.clone(),
        plans_received: drones.iter().map(|d| d.plans_received).sum(),
        plan_gaps: drones.iter().map(|d| d.plan_gaps).sum(),
        holds: drones.iter().map(|d| d.holds).sum(),
        late_refused: drones.iter().map(|d| d.late_refused).sum(),
        stale_refused: drones.iter().map(|d| d.stale_refused).sum(),
        bad_plans,
        intent_to_plan_ms: Spread::of(&latencies_ms),
        round_latency_ms: Spread::of(&round_ms),
        rounds_seen: round_ms.len() as u64,
        mission_s: sim_t,
        wall_s: started.elapsed().as_secs_f64(),
        timed_out,
        flown: drones.iter().map(|d| d.id.clone()).zip(flown).collect(),
    })
}

async fn publish_intent(drone: &mut Drone, link: &mut Link, now_s: f64) {
    let request = matches!(drone.mode, AgentMode::Waiting | AgentMode::Holding) && drone.plan_seq().is_none();
    let intent = drone.intent(now_s);
    if request {
        link.requests.insert(intent.seq, Instant::now());
    }
    net::put(&link.intent, &intent).await;
}

/// Drones in the air now: joined, not gone, not arrived.
fn active(joined: &[bool], gone: &[bool], drones: &[Drone]) -> Vec<usize> {
    (0..drones.len()).filter(|&i| joined[i] && !gone[i] && drones[i].on_mission()).collect()
}
