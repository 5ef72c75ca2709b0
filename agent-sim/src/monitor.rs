//! The monitor: watches a fleet's states, plans, status and rejections and prints a live
//! table; it keeps what the states say was flown, for a file and a picture.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use ntm_common::Scene;
use ntm_net as net;
use ntm_wire::{self as wire, AgentMode, AgentState, CoordinatorStatus, FleetKeys, Id, Limits, Plan, Rejection};
use tokio_util::sync::CancellationToken;

use crate::SimError;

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
/// the timeout; prints the table to stderr every `config.every`.
pub async fn run(
    session: &zenoh::Session,
    scene: &Scene,
    config: &MonitorConfig,
    shutdown: CancellationToken,
) -> Result<MonitorReport, SimError> {
    let keys = FleetKeys::new(&config.fleet);
    let limits = Limits { bounds: scene.bounds };
    let states = session.declare_subscriber(keys.states()).with(net::queue()).await?;
    let plans = session.declare_subscriber(keys.plans()).with(net::queue()).await?;
    let status = session.declare_subscriber(keys.status()).with(net::queue()).await?;
    let rejections = session.declare_subscriber(keys.rejections()).with(net::queue()).await?;
    let mut report = MonitorReport::default();
    let mut flown: BTreeMap<Id, Vec<[f32; 4]>> = BTreeMap::new();
    let started = Instant::now();
    let mut ticker = tokio::time::interval(config.every);
    loop {
        tokio::select! {
            _ = shutdown.cancelled() => break,
            s = states.recv_async() => {
                let Ok(s) = s else { break };
                match wire::decode::<AgentState>(&s.payload().to_bytes(), &limits) {
                    Ok(st) => {
                        report.modes.insert(st.agent.clone(), st.mode);
                        let rows = flown.entry(st.agent).or_default();
                        let t = st.t_s as f32;
                        if rows.last().is_none_or(|r| r[0] < t) {
                            rows.push([t, st.position[0] as f32, st.position[1] as f32, st.position[2] as f32]);
                        }
                    }
                    Err(_) => report.undecodable += 1,
                }
            }
            s = plans.recv_async() => {
                let Ok(s) = s else { break };
                match wire::decode::<Plan>(&s.payload().to_bytes(), &limits) {
                    Ok(_) => report.plans += 1,
                    Err(_) => report.undecodable += 1,
                }
            }
            s = status.recv_async() => {
                let Ok(s) = s else { break };
                match wire::decode::<CoordinatorStatus>(&s.payload().to_bytes(), &limits) {
                    Ok(st) => {
                        report.planning_rounds += u64::from(st.planned > 0);
                        report.last_status = Some(st);
                    }
                    Err(_) => report.undecodable += 1,
                }
            }
            s = rejections.recv_async() => {
                let Ok(s) = s else { break };
                match wire::decode::<Rejection>(&s.payload().to_bytes(), &limits) {
                    Ok(r) => {
                        report.rejections += 1;
                        eprintln!("rejected {} ({:?}): {}", r.key, r.reason, r.detail);
                    }
                    Err(_) => report.undecodable += 1,
                }
            }
            _ = ticker.tick() => {
                eprintln!("{}", report.table());
                if config.until_arrived.is_some_and(|n| report.arrived() >= n)
                    || config.timeout.is_some_and(|t| started.elapsed() >= t)
                {
                    break;
                }
            }
        }
    }
    report.flown = flown.into_iter().collect();
    Ok(report)
}
