//! One coordinator and swarms of drones, each drone its own Zenoh session, on a loopback
//! router in this process. Every drone must arrive with zero collisions by the
//! simulator's own continuous check, and no plan may be lost.

use std::collections::BTreeSet;
use std::time::Duration;

use ntm_agent_sim::SimError;
use ntm_agent_sim::monitor::{self, MonitorConfig};
use ntm_agent_sim::swarm::{self, SwarmReport};
use ntm_agent_sim::view::{EventKind, Recorded, RerunTargets, View, ViewRecord};
use ntm_common::metrics::Thresholds;
use ntm_common::{ExactSdf, Point};
use ntm_tests::{Fabric, RunningCoordinator, Z, close_all, within};
use ntm_wire::{AgentMode, Id};
use tokio_util::sync::CancellationToken;

use crate::support::{SERIAL, coordinator_config, missions, planner, scene, swarm_config, wait_for_mode};

/// Prints the swarm's report and asserts what every fabric test asks of it.
pub(crate) fn assert_clean(r: &SwarmReport) {
    eprintln!("{}", ntm_agent_sim::output::report_text(r));
    assert!(!r.timed_out, "the swarm timed out: {r:#?}");
    assert_eq!(r.arrived + r.departed, r.agents, "every drone arrives (or leaves as told): {r:#?}");
    assert_eq!(r.env_collisions, 0, "environment collisions: {:?}", r.collisions);
    assert_eq!(r.inter_collisions, 0, "inter-agent collisions: {:?}", r.collisions);
    assert_eq!(r.plan_gaps, 0, "plans lost");
    assert_eq!(r.bad_plans, 0, "undecodable plans");
}

/// Flies `config` on `sessions` (at most 300 s) and asserts a clean report.
pub(crate) async fn fly(sessions: &[zenoh::Session], config: &swarm::SwarmConfig) -> anyhow::Result<SwarmReport> {
    let (scene, sdf) = scene();
    let report = within(
        Duration::from_secs(300),
        "the swarm",
        swarm::run(sessions, scene, sdf, config, CancellationToken::new()),
    )
    .await??;
    assert_clean(&report);
    Ok(report)
}

/// The monitor's 3D view showed the mission it watched: the scene once, every drone it
/// saw, a plan update for each plan but `keep_last`, an arrival event per arrival, what
/// each flew, and no collision (the swarm had none).
fn assert_view_shows(records: &[ViewRecord], seen: &monitor::MonitorReport, flown: &SwarmReport) {
    let scenes = records.iter().filter(|r| matches!(r, ViewRecord::Scene { .. })).count();
    assert_eq!(scenes, 1);
    assert!(matches!(records.first(), Some(ViewRecord::Scene { .. })), "the scene comes first");
    // The distinct drones of the records `pick` picks.
    let distinct = |pick: fn(&ViewRecord) -> Option<&Id>| records.iter().filter_map(pick).collect::<BTreeSet<&Id>>();
    let drones = distinct(|r| if let ViewRecord::Drone { agent, .. } = r { Some(agent) } else { None });
    assert_eq!(drones, seen.modes.keys().collect(), "the view shows the drones the monitor saw");
    let plans = records.iter().filter(|r| matches!(r, ViewRecord::Plan { .. })).count() as u64;
    assert!(plans > 0 && plans <= seen.plans, "{plans} plan updates of {} plans", seen.plans);
    let event =
        |k: EventKind| records.iter().filter(|r| matches!(r, ViewRecord::Event { kind, .. } if *kind == k)).count();
    assert_eq!(event(EventKind::Arrival), 20);
    let faults: Vec<&ViewRecord> =
        records.iter().filter(|r| matches!(r, ViewRecord::Event { kind, .. } if kind.is_fault())).collect();
    assert!(faults.is_empty(), "the swarm had no collision and nothing was rejected: {faults:?}");
    let flew = distinct(|r| if let ViewRecord::Flown { agent, .. } = r { Some(agent) } else { None });
    assert!(flew.len() >= 20, "what {} drones flew", flew.len());
    // Times are the mission clock's: never past the end of the mission.
    let last_t_s = records.iter().filter_map(|r| if let ViewRecord::Drone { t_s, .. } = r { Some(*t_s) } else { None });
    assert!(last_t_s.fold(0.0, f64::max) <= flown.mission_s + 1.0);
}

/// A swarm flying in the background: its report, and its sessions back, when it ends.
pub(crate) type Flight = tokio::task::JoinHandle<(Result<SwarmReport, SimError>, Vec<zenoh::Session>)>;

/// Flies `config` on `sessions` in a task of its own, so that the test can act meanwhile
/// (kill a coordinator, cut a link, ask a question).
pub(crate) fn spawn_flight(sessions: Vec<zenoh::Session>, config: swarm::SwarmConfig) -> Flight {
    tokio::spawn(async move {
        let (scene, sdf) = scene();
        let report = swarm::run(&sessions, scene, sdf, &config, CancellationToken::new()).await;
        (report, sessions)
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sixty_four_drones_arrive_without_collisions() -> anyhow::Result<()> {
    let _serial = SERIAL.lock().await;
    let planner = planner();
    let fabric = Fabric::start().await?;
    let coordinator = RunningCoordinator::start(&fabric, coordinator_config("f64"), planner).await?;
    let sessions = fabric.sessions(64).await?;
    let config = swarm_config("f64", missions(64, 1, "d"));
    let report = fly(&sessions, &config).await?;
    assert_eq!(report.arrived, 64);
    assert!(report.plans_received >= 64, "every drone got a plan");
    let summary = coordinator.stop().await?;
    assert!(summary.planning_rounds > 0 && summary.rejected_total == 0, "{summary:?}");
    close_all(sessions).await?;
    fabric.close().await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn drones_join_and_leave_mid_mission() -> anyhow::Result<()> {
    let _serial = SERIAL.lock().await;
    let fabric = Fabric::start().await?;
    let coordinator = RunningCoordinator::start(&fabric, coordinator_config("fjl"), planner()).await?;
    let mut config = swarm_config("fjl", missions(24, 2, "j"));
    // Eight join while the first sixteen fly; four of the first leave in flight, four
    // others are sent back to their starts once they fly.
    config.joins = (16..24).map(|i| (i, 3.0 + 0.5 * (i - 16) as f64)).collect();
    config.departures = vec![(0, 1.5), (1, 2.0), (2, 2.5), (3, 3.0)];
    config.retargets = vec![(4, 0.5), (5, 0.75), (6, 1.0), (7, 0.25)];
    let sessions = fabric.sessions(24).await?;
    let (scene, _) = scene();
    // A monitor watches the same fleet until twenty drones have arrived, with its 3D view
    // kept as a list.
    let monitor_session = fabric.session().await?;
    let watch = MonitorConfig {
        fleet: Id::try_from("fjl")?,
        every: Duration::from_millis(100),
        until_arrived: Some(20),
        timeout: Some(Duration::from_secs(300)),
        rerun: RerunTargets::default(),
    };
    let recorded = Recorded::default();
    let view = View::new(scene, ExactSdf::new(&scene.mesh)?, Thresholds::default(), Box::new(recorded.clone()));
    let monitor = {
        let session = monitor_session.clone();
        tokio::spawn(async move { monitor::run(&session, scene, &watch, Some(view), CancellationToken::new()).await })
    };
    let report = fly(&sessions, &config).await?;
    assert_eq!((report.arrived, report.departed), (20, 4));
    // Each sent back once, each answered, each landed where it took off.
    assert_eq!(report.goal_changes, 4);
    assert_eq!(report.replan_ms.map(|s| s.n), Some(4), "every goal change answered");
    // The plans that arrived before their time base are counted in the leads.
    let leads = report.plan_lead_s.expect("plan leads");
    assert!(leads.n > 0 && leads.n <= report.plans_received as usize, "{leads:?}");
    // Every plan that reached a drone's session went through the simulator's queue.
    let queued = report.plan_queue_ms.expect("plan queue waits");
    assert!(queued.n as u64 >= report.plans_received, "{queued:?}");
    for (i, m) in config.missions.iter().enumerate().take(8).skip(4) {
        let (id, flown) = &report.flown[i];
        let last = flown.last().map(|r| Point::new(r[1], r[2], r[3])).expect("flown");
        assert!(id == &m.id && (last - m.start).norm() < 0.05, "{id} ended at {last:?}, not its start");
    }
    let seen = within(Duration::from_secs(30), "the monitor", monitor).await???;
    let arrived = seen.modes.values().filter(|m| **m == AgentMode::Arrived).count();
    assert_eq!(arrived, 20, "the monitor saw every arrival: {}", seen.table());
    assert!(seen.planning_rounds > 0 && seen.plans >= report.plans_received, "{}", seen.table());
    assert!(seen.flown.len() >= 20 && seen.flown.iter().all(|(_, rows)| !rows.is_empty()));
    assert_view_shows(&recorded.records(), &seen, &report);
    monitor_session.close().await.z()?;
    coordinator.stop().await?;
    close_all(sessions).await?;
    fabric.close().await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn coordinator_restart_mid_mission() -> anyhow::Result<()> {
    let _serial = SERIAL.lock().await;
    let fabric = Fabric::start().await?;
    let first = RunningCoordinator::start(&fabric, coordinator_config("frs"), planner()).await?;
    let sessions = fabric.sessions(16).await?;
    let config = swarm_config("frs", missions(16, 3, "r"));
    let swarm = spawn_flight(sessions, config);
    let watcher = fabric.session().await?;
    wait_for_mode(&watcher, "frs", AgentMode::Flying).await?;
    first.stop().await?;
    // Without a coordinator the drones in the air fly on along their gated plans.
    wait_for_mode(&watcher, "frs", AgentMode::Flying).await?;
    let second = RunningCoordinator::start(&fabric, coordinator_config("frs"), planner()).await?;
    let (report, sessions) = within(Duration::from_secs(300), "the swarm", swarm).await??;
    let report = report?;
    assert_clean(&report);
    assert_eq!(report.arrived, 16);
    let summary = second.stop().await?;
    assert!(summary.planning_rounds > 0, "the second coordinator planned: {summary:?}");
    close_all(sessions).await?;
    watcher.close().await.z()?;
    fabric.close().await
}

/// A round that fails (here: the fail point `coordinator::round`, the first two rounds)
/// is logged and contained: the coordinator publishes nothing for it, stays up, and the
/// next rounds plan every drone home.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_round_that_fails_does_not_end_the_coordinator() -> anyhow::Result<()> {
    let _serial = SERIAL.lock().await;
    let fabric = Fabric::start().await?;
    let coordinator = RunningCoordinator::start(&fabric, coordinator_config("ffail"), planner()).await?;
    fail::cfg("coordinator::round", "2*return").map_err(anyhow::Error::msg)?;
    let sessions = fabric.sessions(4).await?;
    let report = fly(&sessions, &swarm_config("ffail", missions(4, 5, "x"))).await;
    fail::remove("coordinator::round");
    assert_eq!(report?.arrived, 4);
    let summary = coordinator.stop().await?;
    assert_eq!(summary.failed_rounds, 2, "both injected failures were rounds: {summary:?}");
    assert!(summary.planning_rounds > 0, "the rounds after them planned: {summary:?}");
    close_all(sessions).await?;
    fabric.close().await
}
