//! The monitor: watches a fleet's states, plans, status and rejections and prints a live
//! table; it keeps what the states say was flown, for a file and a picture.

use std::collections::BTreeMap;
use std::ops::ControlFlow;
use std::time::{Duration, Instant};

use ntm_common::Scene;
use ntm_net as net;
use ntm_wire::{
    self as wire, AgentMode, AgentState, CoordinatorStatus, FleetKeys, Id, Limits, Plan, Rejection, WireMessage,
};
use tokio_util::sync::CancellationToken;
use zenoh::sample::Sample;

use crate::SimError;
use crate::view::{RerunTargets, View};

/// A validated monitor configuration.
#[derive(Clone, Debug)]
pub struct MonitorConfig {
    /// The fleet to watch.
    pub fleet: Id,
    /// Wall time between two printed tables.
    pub every: Duration,
    /// Stop once this many drones have reported arrival.
    pub until_arrived: Option<usize>,
    /// Stop after this wall time.
    pub timeout: Option<Duration>,
    /// Where the 3D view goes (none: no view); the caller builds the [`View`] from it.
    pub rerun: RerunTargets,
}

/// What the monitor saw.
#[derive(Clone, Debug, Default)]
pub struct MonitorReport {
    /// Drones seen, with their latest mode.
    pub modes: BTreeMap<Id, AgentMode>,
    /// Planning rounds seen (status with `planned > 0`).
    pub planning_rounds: u64,
    /// The latest status.
    pub last_status: Option<CoordinatorStatus>,
    /// Plans seen.
    pub plans: u64,
    /// Rejections seen.
    pub rejections: u64,
    /// Payloads on the fleet's keys that did not decode.
    pub undecodable: u64,
    /// Per drone, its reported positions `[t_s, x, y, z]`.
    pub flown: Vec<(Id, Vec<[f32; 4]>)>,
}

impl MonitorReport {
    fn arrived(&self) -> usize {
        self.modes.values().filter(|m| **m == AgentMode::Arrived).count()
    }

    /// The live table.
    pub fn table(&self) -> String {
        let count = |m: AgentMode| self.modes.values().filter(|x| **x == m).count();
        let mut s = format!(
            "agents {:>4} | waiting {:>4} flying {:>4} holding {:>4} arrived {:>4} | plans {:>6} | rejected {:>4}",
            self.modes.len(),
            count(AgentMode::Waiting),
            count(AgentMode::Flying),
            count(AgentMode::Holding),
            count(AgentMode::Arrived),
            self.plans,
            self.rejections
        );
        if let Some(st) = &self.last_status {
            s.push_str(&format!(
                " | round {} ({:?}): {} agents, {} planned, {:.1} ms, conflicts {} → {}, held {}",
                st.round,
                st.planner,
                st.agents,
                st.planned,
                st.latency_ms,
                st.conflicts_before,
                st.conflicts_after,
                st.held.len()
            ));
        }
        s
    }
}

/// Watches the fleet of `config` on `session` until `shutdown`, the arrival count or
/// the timeout; prints the table to stderr every `config.every` and shows everything it
/// sees in `view`, if given. A payload that does not decode is counted and dropped; a
/// subscriber that closes ends the watch.
pub async fn run(
    session: &zenoh::Session,
    scene: &Scene,
    config: &MonitorConfig,
    view: Option<View>,
    shutdown: CancellationToken,
) -> Result<MonitorReport, SimError> {
    let keys = FleetKeys::new(&config.fleet);
    let states = session.declare_subscriber(keys.states()).with(net::queue()).await?;
    let plans = session.declare_subscriber(keys.plans()).with(net::queue()).await?;
    let status = session.declare_subscriber(keys.status()).with(net::queue()).await?;
    let rejections = session.declare_subscriber(keys.rejections()).with(net::queue()).await?;
    let mut watch = Watch::new(scene, view);
    let started = Instant::now();
    let mut ticker = tokio::time::interval(config.every);
    loop {
        let flow = tokio::select! {
            _ = shutdown.cancelled() => ControlFlow::Break(()),
            s = states.recv_async() => watch.on_sample(s, Watch::on_state),
            s = plans.recv_async() => watch.on_sample(s, Watch::on_plan),
            s = status.recv_async() => watch.on_sample(s, Watch::on_status),
            s = rejections.recv_async() => watch.on_sample(s, Watch::on_rejection),
            _ = ticker.tick() => watch.on_tick(config, started),
        };
        if flow.is_break() {
            break;
        }
    }
    Ok(watch.finish())
}

/// The monitor's state: what it saw so far.
struct Watch {
    /// What a decoded message must respect (the scene's flyable volume).
    limits: Limits,
    /// The counts and latest modes and status.
    report: MonitorReport,
    /// Per drone, its reported positions so far (sorted by id for the report).
    flown: BTreeMap<Id, Vec<[f32; 4]>>,
    /// The 3D view, when one was asked for.
    view: Option<View>,
}

impl Watch {
    fn new(scene: &Scene, view: Option<View>) -> Self {
        Self { limits: Limits::of(scene), report: MonitorReport::default(), flown: BTreeMap::new(), view }
    }

    /// Decodes a received sample and hands it to `handle`; counts what does not decode.
    /// A closed subscriber (`Err`) ends the watch.
    fn on_sample<M: WireMessage, E>(&mut self, sample: Result<Sample, E>, handle: fn(&mut Self, M)) -> ControlFlow<()> {
        let Ok(sample) = sample else { return ControlFlow::Break(()) };
        match wire::decode::<M>(&sample.payload().to_bytes(), &self.limits) {
            Ok(m) => handle(self, m),
            Err(_) => self.report.undecodable += 1,
        }
        ControlFlow::Continue(())
    }

    /// A drone's state: its mode, and a point of what it flew (in time order only).
    fn on_state(&mut self, st: AgentState) {
        if let Some(v) = &mut self.view {
            v.on_state(&st);
        }
        self.report.modes.insert(st.agent.clone(), st.mode);
        let rows = self.flown.entry(st.agent).or_default();
        let t = st.t_s as f32;
        if rows.last().is_none_or(|r| r[0] < t) {
            rows.push([t, st.position[0] as f32, st.position[1] as f32, st.position[2] as f32]);
        }
    }

    fn on_plan(&mut self, plan: Plan) {
        if let Some(v) = &mut self.view {
            v.on_plan(&plan);
        }
        self.report.plans += 1;
    }

    fn on_status(&mut self, st: CoordinatorStatus) {
        if let Some(v) = &mut self.view {
            v.on_status(&st);
        }
        self.report.planning_rounds += u64::from(st.planned > 0);
        self.report.last_status = Some(st);
    }

    fn on_rejection(&mut self, r: Rejection) {
        if let Some(v) = &mut self.view {
            v.on_rejection(&r);
        }
        self.report.rejections += 1;
        eprintln!("rejected {} ({:?}): {}", r.key, r.reason, r.detail);
    }

    /// Prints the table; ends the watch once enough drones arrived or time is up.
    fn on_tick(&mut self, config: &MonitorConfig, started: Instant) -> ControlFlow<()> {
        if let Some(v) = &mut self.view {
            v.on_tick();
        }
        eprintln!("{}", self.report.table());
        if config.until_arrived.is_some_and(|n| self.report.arrived() >= n)
            || config.timeout.is_some_and(|t| started.elapsed() >= t)
        {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    }

    fn finish(mut self) -> MonitorReport {
        if let Some(v) = self.view.take() {
            v.finish();
        }
        self.report.flown = self.flown.into_iter().collect();
        self.report
    }
}
