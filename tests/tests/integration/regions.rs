//! Several coordinators for one sky: each owns a region (a slab of the scene along x),
//! asks its neighbours before its plans come near them, and hands drones over when they
//! have crossed a border.

use std::time::Duration;

use anyhow::Context;
use ntm_agent_sim::scenario::Mission;
use ntm_common::metrics::Thresholds;
use ntm_coordinator::regions::{RegionSplit, Regions};
use ntm_coordinator::{CoordinatorConfig, RunSummary};
use ntm_tests::{Expect, Fabric, RunningCoordinator, Z, close_all, within};
use ntm_wire::{
    self as wire, AgentMode, AgentMotion, ApprovalReply, ApprovalRequest, FleetKeys, Id, Limits, Plan, PlanAction,
};

use crate::fabric::{assert_clean, fly, spawn_flight};
use crate::support::{SERIAL, coordinator_config, missions, planner, scene, swarm_config, wait_for_mode};

/// Region `index` of `count` for `fleet`.
fn regional(fleet: &str, count: u32, index: u32) -> CoordinatorConfig {
    CoordinatorConfig {
        id: Id::try_from(format!("region-{index}")).expect("id"),
        regions: Some(RegionSplit::new(count, index).expect("split")),
        ..coordinator_config(fleet)
    }
}

/// `n` drawn missions (seed `seed`) whose start and goal lie in different regions of
/// `count`, some crossing two borders when there are three regions or more.
fn crossing(count: u32, n: usize, seed: u64) -> Vec<Mission> {
    let (scene, _) = scene();
    let split = RegionSplit::new(count, 0).expect("split");
    let regions = Regions::new(split, &scene.bounds, Thresholds::default().inter_distance_nu);
    let picked: Vec<Mission> = missions(40 * n, seed, "x")
        .into_iter()
        .filter(|m| regions.of(&m.start) != regions.of(&m.goal))
        .take(n)
        .collect();
    assert_eq!(picked.len(), n, "enough missions cross a border");
    picked
}

/// Flies `n` border-crossing drones under `count` coordinators, one per region; returns
/// their summaries after asserting what every fabric test asks (every drone arrives, no
/// collision by the simulator's own check, no plan lost).
async fn fly_regions(fleet: &str, count: u32, n: usize, seed: u64) -> anyhow::Result<Vec<RunSummary>> {
    let fabric = Fabric::start().await?;
    let mut coordinators = Vec::new();
    for k in 0..count {
        coordinators.push(RunningCoordinator::start(&fabric, regional(fleet, count, k), planner()).await?);
    }
    let sessions = fabric.sessions(n).await?;
    let report = fly(&sessions, &swarm_config(fleet, crossing(count, n, seed))).await?;
    assert_eq!(report.arrived, n);
    let mut summaries = Vec::new();
    for c in coordinators {
        summaries.push(c.stop().await?);
    }
    close_all(sessions).await?;
    fabric.close().await?;
    eprintln!("{summaries:#?}");
    Ok(summaries)
}

/// Three regions, 24 drones whose missions cross one or two borders: every drone arrives,
/// none collides, drones change hands (every handover one side counts, the other took), and
/// every coordinator planned.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn three_regions_hand_drones_over_without_collisions() -> anyhow::Result<()> {
    let _serial = SERIAL.lock().await;
    let summaries = fly_regions("fsky3", 3, 24, 11).await?;
    let out: u64 = summaries.iter().map(|s| s.handovers_out).sum();
    let taken: u64 = summaries.iter().map(|s| s.handovers_in).sum();
    assert!(out > 0, "drones changed hands: {summaries:?}");
    assert!(taken >= out, "every handover counted as done was taken: {taken} < {out}");
    assert!(summaries.iter().all(|s| s.planning_rounds > 0), "every region planned: {summaries:?}");
    Ok(())
}

/// Two regions, a denser crossing: 32 drones, half of them each way across one border.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_regions_keep_a_dense_crossing_clear() -> anyhow::Result<()> {
    let _serial = SERIAL.lock().await;
    let summaries = fly_regions("fsky2", 2, 32, 12).await?;
    assert!(summaries.iter().map(|s| s.handovers_out).sum::<u64>() > 0, "{summaries:?}");
    Ok(())
}

/// A client written from WIRE.md asks region 1's coordinator about motions while one of its
/// drones takes off: the drone's own plan under another agent's id is refused (it would
/// meet the drone), the same plan moved 1 nu along x (into region 0, far from every drone)
/// is approved, and the plan asked for the drone itself (region 1's own agent) is refused.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_region_approves_only_motions_clear_of_its_drones() -> anyhow::Result<()> {
    let _serial = SERIAL.lock().await;
    let (scene, _) = scene();
    let fabric = Fabric::start().await?;
    let coordinator = RunningCoordinator::start(&fabric, regional("fask", 2, 1), planner()).await?;
    let regions = Regions::new(RegionSplit::new(2, 1).context("split")?, &scene.bounds, 0.045);
    let inside = |m: &Mission| regions.of(&m.start) == 1 && regions.of(&m.goal) == 1;
    let mission = missions(200, 13, "y").into_iter().find(inside).context("a mission inside region 1")?;
    let drone = mission.id.clone();
    let keys = FleetKeys::new(&Id::try_from("fask")?);
    let limits = Limits::of(scene);
    let client = fabric.session().await?;
    let plans = client.declare_subscriber(keys.plan(&drone)).await.z()?;
    let sessions = fabric.sessions(1).await?;
    let config = swarm_config("fask", vec![mission]);
    let flight = spawn_flight(sessions, config);
    let plan: Plan = within(Duration::from_secs(60), "the drone's first plan", async {
        loop {
            let sample = plans.recv_async().await.z()?;
            if let Ok(p) = wire::decode::<Plan>(&sample.payload().to_bytes(), &limits)
                && p.action == PlanAction::Follow
            {
                return anyhow::Ok(p);
            }
        }
    })
    .await??;
    let ask = |agent: &str, dx: f64| -> anyhow::Result<ApprovalRequest> {
        let trajectory = plan.trajectory.iter().map(|r| [r[0], r[1] + dx, r[2], r[3]]).collect();
        let motion = AgentMotion { agent: Id::try_from(agent)?, time_base_s: plan.time_base_s, trajectory };
        Ok(ApprovalRequest { v: wire::WIRE_VERSION, region: 0, motions: vec![motion] })
    };
    let mut answers = Vec::new();
    for request in [ask("intruder", 0.0)?, ask("far-away", -1.0)?, ask(drone.as_str(), -1.0)?] {
        let key = keys.region_approval(1);
        let reply: Option<ApprovalReply> = ntm_net::ask(&client, key, &request, &limits, Duration::from_secs(5)).await;
        answers.push(reply.context("region 1 answers")?.approved);
    }
    assert_eq!(answers, vec![vec![false], vec![true], vec![false]]);
    let (report, sessions) = within(Duration::from_secs(300), "the swarm", flight).await??;
    assert_clean(&report?);
    coordinator.stop().await?;
    close_all(sessions).await?;
    client.close().await.z()?;
    fabric.close().await
}

/// Two regions, region 1 with a standby of its own: region 1's active coordinator is killed
/// mid-mission. Its standby takes over region 1 (each region's election is its own: region
/// 0's coordinator goes on serving region 0, and the standby does not take region 0's
/// token as its own), and every drone arrives without a collision.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_region_s_standby_takes_over_that_region_alone() -> anyhow::Result<()> {
    let _serial = SERIAL.lock().await;
    let fabric = Fabric::start().await?;
    let first = RunningCoordinator::start(&fabric, regional("fsby", 2, 0), planner()).await?;
    let second = RunningCoordinator::start(&fabric, regional("fsby", 2, 1), planner()).await?;
    let standby_config = CoordinatorConfig { id: Id::try_from("region-1-standby")?, rank: 1, ..regional("fsby", 2, 1) };
    let session = fabric.session().await?;
    let standby = RunningCoordinator::start_on(&fabric, session, standby_config, planner(), Expect::Standby).await?;
    let sessions = fabric.sessions(16).await?;
    let config = swarm_config("fsby", crossing(2, 16, 14));
    let flight = spawn_flight(sessions, config);
    let watcher = fabric.session().await?;
    wait_for_mode(&watcher, "fsby", AgentMode::Flying).await?;
    second.kill().await?;
    let (report, sessions) = within(Duration::from_secs(300), "the swarm", flight).await??;
    let report = report?;
    assert_clean(&report);
    assert_eq!(report.arrived, 16);
    // One active coordinator per region: region 0's still, region 1's the standby now.
    let keys = FleetKeys::new(&Id::try_from("fsby")?);
    for k in 0..2 {
        let token = keys.clone().in_region(k).coordinator_alive();
        let replies = watcher.liveliness().get(&token).timeout(Duration::from_secs(2)).await.z()?;
        let mut up = 0;
        while let Ok(reply) = replies.recv_async().await {
            up += usize::from(reply.result().is_ok());
        }
        assert_eq!(up, 1, "one active coordinator for region {k} ({token})");
    }
    let (kept, took_over) = (first.stop().await?, standby.stop().await?);
    assert!(kept.planning_rounds > 0, "region 0 planned: {kept:?}");
    // Only an active coordinator runs rounds and hands drones over.
    assert!(took_over.rounds > 0 && took_over.handovers_in > 0, "the standby took region 1 over: {took_over:?}");
    close_all(sessions).await?;
    watcher.close().await.z()?;
    fabric.close().await
}
