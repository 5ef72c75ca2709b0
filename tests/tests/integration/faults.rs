//! The system on a bad network: every drone reaches the router through the fault proxy
//! (the coordinator keeps a clean link). Sized for CI (fewer drones, a faster clock than
//! the README's 64-drone figures); the same scenarios at full size are `#[ignore]`d and
//! run by hand (`cargo test --release -p ntm-tests -- --ignored faults`).

use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use ntm_agent_sim::swarm::{self, SwarmReport};
use ntm_tests::proxy::{Delay, LinkFaults, ProxyHandle, ProxyStats, Window};
use ntm_tests::{Expect, Fabric, RunningCoordinator, close_all, within};
use ntm_wire::{self as wire, AgentMode, FleetKeys, Id, Limits};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tokio_util::sync::CancellationToken;

use crate::fabric::spawn_flight;
use crate::support::{SERIAL, coordinator_config, missions, planner, scene, swarm_config, wait_for_mode};

/// The faults of drone `i`'s link.
type FaultPlan = Box<dyn Fn(usize) -> LinkFaults>;

/// What a run through the proxies did.
struct Run {
    /// The swarm's report.
    report: SwarmReport,
    /// Connections the proxies accepted, reconnections included.
    connections: usize,
    /// Cuts they made.
    cuts: usize,
    /// Stalls they made.
    stalls: usize,
}

/// Flies `n` drones, each through a proxy of its own with `plan(i)` (and `joins` as in
/// [`swarm::SwarmConfig::joins`]), and returns the report (asserting only that the run
/// ended).
async fn fly_through(
    fleet: &str,
    n: usize,
    seed: u64,
    speedup: f64,
    plan: FaultPlan,
    joins: Vec<(usize, f64)>,
) -> anyhow::Result<Run> {
    let _serial = SERIAL.lock().await;
    let fabric = Fabric::start().await?;
    let coordinator = RunningCoordinator::start(&fabric, coordinator_config(fleet), planner()).await?;
    let (mut proxies, mut sessions) = (Vec::with_capacity(n), Vec::with_capacity(n));
    for i in 0..n {
        let proxy = ProxyHandle::start(fabric.address(), seed + i as u64, plan(i)).await?;
        let session = fabric.session_via(&proxy.endpoint);
        sessions.push(within(Duration::from_secs(30), "a session through the proxy", session).await??);
        proxies.push(proxy);
    }
    let mut config = swarm_config(fleet, missions(n, seed, "d"));
    config.speedup = speedup;
    config.joins = joins;
    let (scene, sdf) = scene();
    let report = within(
        Duration::from_secs(400),
        "the swarm",
        swarm::run(&sessions, scene, sdf, &config, CancellationToken::new()),
    )
    .await??;
    eprintln!("{}", ntm_agent_sim::output::report_text(&report));
    let count = |f: fn(&ProxyStats) -> usize| proxies.iter().map(|p| f(&p.stats)).sum::<usize>();
    let (connections, cuts) = (count(|s| s.links.load(Ordering::Relaxed)), count(|s| s.cuts.load(Ordering::Relaxed)));
    let stalls = count(|s| s.stalls.load(Ordering::Relaxed));
    eprintln!(
        "proxies: {connections} connections, {cuts} cuts, {stalls} stalls, {} refused",
        count(|s| s.refused.load(Ordering::Relaxed))
    );
    let summary = coordinator.stop().await?;
    eprintln!("coordinator: rounds {} plans {} late rounds {}", summary.rounds, summary.plans, summary.late_rounds);
    for p in &proxies {
        p.stop().await;
    }
    close_all(sessions).await?;
    fabric.close().await?;
    Ok(Run { report, connections, cuts, stalls })
}

fn assert_safe_arrivals(r: &SwarmReport) {
    assert!(!r.timed_out, "the swarm timed out");
    assert_eq!(r.arrived, r.agents, "every drone arrives");
    assert_eq!(r.env_collisions, 0, "environment collisions: {:?}", r.collisions);
    assert_eq!(r.inter_collisions, 0, "inter-agent collisions: {:?}", r.collisions);
}

/// Every one of `drones` links was cut once, and sessions came back by themselves.
fn assert_cut_and_reconnected(run: &Run, drones: usize) {
    assert_eq!(run.cuts, drones, "every link was cut once");
    assert!(run.connections > drones, "sessions reconnected by themselves: {} connections", run.connections);
}

/// Every link `one_way` ± `jitter` in both directions.
fn slow(one_way: Duration, jitter: Duration) -> FaultPlan {
    let d = Delay { one_way, jitter };
    Box::new(move |_| LinkFaults { up: d, down: d, ..Default::default() })
}

/// Every drone's link cut (or stalled) once for `for_`, at a seeded time in `[from, to)`
/// after it connected.
fn once(fault: Fault, seed: u64, from: Duration, to: Duration, for_: Duration) -> FaultPlan {
    Box::new(move |drone| {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(drone as u64);
        let at = Duration::from_secs_f64(rng.gen_range(from.as_secs_f64()..to.as_secs_f64()));
        fault.at(Window { at, for_ })
    })
}

/// Which fault a [`FaultPlan`] makes.
#[derive(Clone, Copy, Debug)]
enum Fault {
    /// The link breaks and reconnections are refused.
    Cut,
    /// Nothing passes, the link stays open.
    Stall,
}

impl Fault {
    /// A link with this fault in `window` and nothing else.
    fn at(self, window: Window) -> LinkFaults {
        match self {
            Fault::Cut => LinkFaults { cuts: vec![window], ..Default::default() },
            Fault::Stall => LinkFaults { stalls: vec![window], ..Default::default() },
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn slow_links_sixteen_drones() -> anyhow::Result<()> {
    let run =
        fly_through("fslow", 16, 3, 2.0, slow(Duration::from_millis(300), Duration::from_millis(100)), Vec::new())
            .await?;
    assert_safe_arrivals(&run.report);
    Ok(())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cut_links_sixteen_drones() -> anyhow::Result<()> {
    // Cuts fall while the drones fly (they take off within about a second; the mission
    // takes about ten at this clock).
    let plan = once(Fault::Cut, 5, Duration::from_secs(2), Duration::from_secs(6), Duration::from_secs(2));
    let run = fly_through("fcut", 16, 4, 2.0, plan, Vec::new()).await?;
    assert_safe_arrivals(&run.report);
    assert_cut_and_reconnected(&run, 16);
    Ok(())
}

/// Every drone's link goes silent once for 2 s (shorter than the lease: the link stays,
/// its messages come late).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stalled_links_sixteen_drones() -> anyhow::Result<()> {
    let plan = once(Fault::Stall, 8, Duration::from_secs(2), Duration::from_secs(6), Duration::from_secs(2));
    let run = fly_through("fstall", 16, 5, 2.0, plan, Vec::new()).await?;
    assert_safe_arrivals(&run.report);
    assert_eq!(run.stalls, 16, "every link stalled once");
    Ok(())
}

/// A partition: every drone's link silent at once for 14 s, longer than Zenoh's 10 s
/// lease, so that both ends give the link up and the sessions reconnect when it heals
/// (what `docker network disconnect` does to the swarm's container). Four drones are
/// due to take off during it: they need the coordinator after the partition.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_partition_longer_than_the_lease_sixteen_drones() -> anyhow::Result<()> {
    let window = Window { at: Duration::from_secs(2), for_: Duration::from_secs(14) };
    let joins = (12..16).map(|i| (i, 4.0 + 2.0 * (i - 12) as f64)).collect();
    let run = fly_through("fpart", 16, 6, 1.0, Box::new(move |_| Fault::Stall.at(window)), joins).await?;
    assert_safe_arrivals(&run.report);
    assert!(run.connections > 16, "sessions reconnected after the lease: {} connections", run.connections);
    Ok(())
}

/// Scenario 1 at full size: 64 drones, 300 ms ± 100 ms one way on every link, real time.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "full size (minutes); its figures are in the README"]
async fn slow_links_sixty_four_drones() -> anyhow::Result<()> {
    let run =
        fly_through("fslow64", 64, 1, 1.0, slow(Duration::from_millis(300), Duration::from_millis(100)), Vec::new())
            .await?;
    assert_safe_arrivals(&run.report);
    Ok(())
}

/// Scenario 2 at full size: 64 drones, every link cut once for 2 s while they fly, real time.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "full size (minutes); its figures are in the README"]
async fn cut_links_sixty_four_drones() -> anyhow::Result<()> {
    let plan = once(Fault::Cut, 7, Duration::from_secs(3), Duration::from_secs(15), Duration::from_secs(2));
    let run = fly_through("fcut64", 64, 1, 1.0, plan, Vec::new()).await?;
    assert_safe_arrivals(&run.report);
    assert_cut_and_reconnected(&run, 64);
    Ok(())
}

/// One drone's plans reach it 1.5 s (wall) after they are sent, far past the lead the
/// coordinator gives them: it refuses them as late (never flies them), says by how much,
/// and the coordinator's next plans start far enough ahead.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_drone_whose_plans_come_late_refuses_them_until_one_comes_in_time() -> anyhow::Result<()> {
    let late = Delay { one_way: Duration::from_millis(1500), jitter: Duration::ZERO };
    let plan: FaultPlan =
        Box::new(
            move |drone| {
                if drone == 0 { LinkFaults { down: late, ..Default::default() } } else { LinkFaults::default() }
            },
        );
    let run = fly_through("flate", 8, 6, 2.0, plan, Vec::new()).await?;
    assert_safe_arrivals(&run.report);
    assert!(run.report.late_refused >= 1, "the slow drone refused late plans: {}", run.report.late_refused);
    Ok(())
}

/// A plan heard on the fleet: when, from which coordinator, of which term.
#[derive(Clone, Debug)]
struct Heard {
    at: std::time::Instant,
    coordinator: Option<ntm_wire::Id>,
    term: u64,
}

/// Records every plan of `fleet` published on the fabric, until the session closes.
async fn listen_to_plans(session: &zenoh::Session, fleet: &str) -> anyhow::Result<Arc<Mutex<Vec<Heard>>>> {
    let keys = FleetKeys::new(&Id::try_from(fleet)?);
    let heard = Arc::new(Mutex::new(Vec::new()));
    let sub = session.declare_subscriber(keys.plans()).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    let limits = Limits::of(&scene().0);
    let log = Arc::clone(&heard);
    tokio::spawn(async move {
        while let Ok(s) = sub.recv_async().await {
            if let Ok(p) = wire::decode::<wire::Plan>(&s.payload().to_bytes(), &limits) {
                let h = Heard { at: std::time::Instant::now(), coordinator: p.coordinator, term: p.term.unwrap_or(0) };
                log.lock().expect("log").push(h);
            }
        }
    });
    Ok(heard)
}

fn coordinator(fleet: &str, rank: u32) -> ntm_coordinator::CoordinatorConfig {
    ntm_coordinator::CoordinatorConfig {
        id: Id::try_from(format!("c{rank}")).expect("id"),
        rank,
        ..coordinator_config(fleet)
    }
}

/// Scenario 3, in process: the active coordinator is killed mid-mission with a standby
/// up; the standby takes over with a higher term, treating the plans it heard as
/// commitments. Every drone arrives, no collision, no plan lost, and no plan of the old
/// coordinator follows the first of the new one.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_standby_takes_over_when_the_active_coordinator_is_killed() -> anyhow::Result<()> {
    let _serial = SERIAL.lock().await;
    let fabric = Fabric::start().await?;
    let watcher = fabric.session().await?;
    let heard = listen_to_plans(&watcher, "ffo").await?;
    let first = RunningCoordinator::start(&fabric, coordinator("ffo", 0), planner()).await?;
    let second = RunningCoordinator::start_on(
        &fabric,
        fabric.session().await?,
        coordinator("ffo", 1),
        planner(),
        Expect::Standby,
    )
    .await?;
    let sessions = fabric.sessions(16).await?;
    let mut config = swarm_config("ffo", missions(16, 3, "r"));
    // Four join late (mission s), after the kill: only the standby can plan them.
    config.joins = (12..16).map(|i| (i, 10.0 + (i - 12) as f64)).collect();
    let swarm = spawn_flight(sessions, config);
    wait_for_mode(&watcher, "ffo", AgentMode::Flying).await?;
    let killed_at = std::time::Instant::now();
    first.kill().await?;
    let (report, sessions) = within(Duration::from_secs(300), "the swarm", swarm).await??;
    let report = report?;
    eprintln!("{}", ntm_agent_sim::output::report_text(&report));
    assert_safe_arrivals(&report);
    assert_eq!(report.plan_gaps, 0, "plans lost");
    let summary = second.stop().await?;
    assert!(summary.planning_rounds > 0, "the standby planned after the takeover: {summary:?}");
    let heard = heard.lock().expect("log").clone();
    fn from<'a>(heard: &'a [Heard], id: &'a str) -> impl Iterator<Item = &'a Heard> + 'a {
        heard.iter().filter(move |h| h.coordinator.as_ref().map(|c| c.as_str()) == Some(id))
    }
    let takeover = from(&heard, "c1").next().expect("a plan of the new coordinator");
    assert!(
        from(&heard, "c0").all(|h| h.at < takeover.at),
        "the old coordinator published after the new one's first plan"
    );
    assert!(from(&heard, "c0").all(|h| h.term < takeover.term), "the new term is higher");
    eprintln!(
        "takeover: first plan of the standby {:.3} s (wall) after the kill",
        (takeover.at - killed_at).as_secs_f64()
    );
    close_all(sessions).await?;
    watcher.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
    fabric.close().await
}

/// Waits until the liveliness token `key` goes and comes back (a link cut and repaired).
/// The token is first seen present (the subscriber's history): only then does the router
/// surely hold the subscription, so that a cut right after this returns is heard going.
async fn gone_and_back(
    watcher: &zenoh::Session,
    key: String,
) -> anyhow::Result<impl std::future::Future<Output = anyhow::Result<()>>> {
    use zenoh::sample::SampleKind;
    let sub = watcher.liveliness().declare_subscriber(&key).history(true).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    within(Duration::from_secs(30), "the token to be seen present", async {
        while let Ok(s) = sub.recv_async().await {
            if s.kind() == SampleKind::Put {
                return;
            }
        }
    })
    .await?;
    Ok(async move {
        within(Duration::from_secs(60), "a token to go and come back", async {
            let mut gone = false;
            while let Ok(s) = sub.recv_async().await {
                match s.kind() {
                    SampleKind::Delete => gone = true,
                    SampleKind::Put if gone => return,
                    SampleKind::Put => {}
                }
            }
        })
        .await
    })
}

/// Split brain: each coordinator reaches the router through a proxy of its own. First the
/// standby's link is cut for 3 s: cut off, it sees the active one vanish, but must not take
/// over (it reaches nobody) and comes back as a standby. Then the active one's link is cut
/// for 3 s: the standby takes over, the old one (isolated) stands by at once and comes back
/// as a standby of the new term. The two never serve the fleet at once: no plan of the
/// standby before the active one's cut, no plan of the old one after the new one's first;
/// every drone arrives without collision.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn coordinators_cut_off_from_each_other_never_serve_the_fleet_at_once() -> anyhow::Result<()> {
    let _serial = SERIAL.lock().await;
    let fleet = "fsplit";
    let fabric = Fabric::start().await?;
    let watcher = fabric.session().await?;
    let heard = listen_to_plans(&watcher, fleet).await?;
    let keys = FleetKeys::new(&Id::try_from(fleet)?);
    let (link_a, link_b) = (
        ProxyHandle::start(fabric.address(), 1, LinkFaults::default()).await?,
        ProxyHandle::start(fabric.address(), 2, LinkFaults::default()).await?,
    );
    let session_a = within(Duration::from_secs(30), "a session", fabric.session_via(&link_a.endpoint)).await??;
    let first =
        RunningCoordinator::start_on(&fabric, session_a, coordinator(fleet, 0), planner(), Expect::Active).await?;
    let session_b = within(Duration::from_secs(30), "a session", fabric.session_via(&link_b.endpoint)).await??;
    let second =
        RunningCoordinator::start_on(&fabric, session_b, coordinator(fleet, 1), planner(), Expect::Standby).await?;
    let sessions = fabric.sessions(16).await?;
    let mut config = swarm_config(fleet, missions(16, 5, "s"));
    // At 2× (the cuts and reconnections take seconds of wall time), six joining from
    // 7 s to 13 s (wall) on, so that each coordinator has drones to take off.
    config.speedup = 2.0;
    config.joins = (10..16).map(|i| (i, 14.0 + 2.4 * (i - 10) as f64)).collect();
    let swarm = spawn_flight(sessions, config);
    wait_for_mode(&watcher, fleet, AgentMode::Flying).await?;
    let b_back = gone_and_back(&watcher, keys.candidate(1, &Id::try_from("c1")?)).await?;
    link_b.cut_all_for(Duration::from_secs(3)).await;
    b_back.await?;
    let a_cut_at = std::time::Instant::now();
    let a_back = gone_and_back(&watcher, keys.candidate(0, &Id::try_from("c0")?)).await?;
    link_a.cut_all_for(Duration::from_secs(3)).await;
    a_back.await?;
    let (report, sessions) = within(Duration::from_secs(300), "the swarm", swarm).await??;
    let report = report?;
    eprintln!("{}", ntm_agent_sim::output::report_text(&report));
    assert_safe_arrivals(&report);
    let (old, new) = (first.stop().await?, second.stop().await?);
    eprintln!("c0: {} planning rounds; c1: {} planning rounds", old.planning_rounds, new.planning_rounds);
    let heard = heard.lock().expect("log").clone();
    let from = |id: &'static str| heard.iter().filter(move |h| h.coordinator.as_ref().map(|c| c.as_str()) == Some(id));
    assert!(from("c1").all(|h| h.at > a_cut_at), "the standby published while the active coordinator was up");
    let takeover = from("c1").next().expect("the standby took over when the active one was cut off");
    assert!(from("c0").all(|h| h.at < takeover.at), "the old coordinator published after the new one's first plan");
    assert!(from("c0").all(|h| h.term < takeover.term), "the new term is higher");
    eprintln!(
        "takeover: first plan of c1 {:.3} s (wall) after c0's link was cut",
        (takeover.at - a_cut_at).as_secs_f64()
    );
    for p in [&link_a, &link_b] {
        p.stop().await;
    }
    close_all(sessions).await?;
    watcher.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
    fabric.close().await
}

/// The release `coordinator` binary beside this test binary (`target/release/deps/..`).
fn coordinator_binary() -> anyhow::Result<std::path::PathBuf> {
    let exe = std::env::current_exe()?;
    let dir = exe.parent().and_then(|d| d.parent()).ok_or_else(|| anyhow::anyhow!("no target folder above {exe:?}"))?;
    let bin = dir.join("coordinator");
    anyhow::ensure!(
        bin.exists(),
        "{} is missing: build it first (cargo build --release -p ntm-coordinator)",
        bin.display()
    );
    Ok(bin)
}

/// Scenario 3 with real processes: four coordinator processes (ranks 0 to 3) on the
/// fabric's router, 64 drones; the active one is killed with SIGKILL three times during
/// the mission (a standby each time). Prints the takeover times.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "full size with real processes (minutes); needs the release coordinator binary; figures in the README"]
async fn the_active_coordinator_process_is_killed_three_times() -> anyhow::Result<()> {
    let _serial = SERIAL.lock().await;
    let bin = coordinator_binary()?;
    let fabric = Fabric::start().await?;
    let watcher = fabric.session().await?;
    let heard = listen_to_plans(&watcher, "fkill").await?;
    let keys = FleetKeys::new(&Id::try_from("fkill")?);
    let candidates = watcher
        .liveliness()
        .declare_subscriber(keys.candidates())
        .history(true)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut children = Vec::new();
    for rank in 0..4u32 {
        let child = tokio::process::Command::new(&bin)
            .args([
                "--env",
                crate::support::ENV,
                "--fleet",
                "fkill",
                "--id",
                &format!("c{rank}"),
                "--rank",
                &rank.to_string(),
            ])
            .args(["--mode", "client", "--connect", &fabric.endpoint, "--no-multicast-scouting"])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .kill_on_drop(true)
            .spawn()?;
        children.push(child);
    }
    within(Duration::from_secs(60), "four candidate tokens", async {
        let mut up = std::collections::BTreeSet::new();
        while let Ok(s) = candidates.recv_async().await {
            up.insert(s.key_expr().to_string());
            if up.len() == 4 {
                return;
            }
        }
    })
    .await?;
    let sessions = fabric.sessions(64).await?;
    let mut config = swarm_config("fkill", missions(64, 1, "k"));
    config.speedup = 2.0;
    // A quarter join during the mission, so that every new active coordinator has drones
    // to take off.
    config.joins = (48..64).map(|i| (i, 4.0 + 2.0 * (i - 48) as f64)).collect();
    let swarm = spawn_flight(sessions, config);
    wait_for_mode(&watcher, "fkill", AgentMode::Flying).await?;
    let mut kills = Vec::new();
    for (k, child) in children.iter_mut().take(3).enumerate() {
        tokio::time::sleep(Duration::from_secs(if k == 0 { 2 } else { 5 })).await;
        child.start_kill()?; // SIGKILL
        kills.push(std::time::Instant::now());
        let _ = child.wait().await;
    }
    let (report, sessions) = within(Duration::from_secs(400), "the swarm", swarm).await??;
    let report = report?;
    eprintln!("{}", ntm_agent_sim::output::report_text(&report));
    assert_safe_arrivals(&report);
    let heard = heard.lock().expect("log").clone();
    for (k, killed_at) in kills.iter().enumerate() {
        let next = format!("c{}", k + 1);
        let first = heard.iter().find(|h| h.coordinator.as_ref().map(|c| c.as_str()) == Some(next.as_str()));
        match first {
            Some(h) => eprintln!(
                "kill {}: first plan of {next} {:.3} s (wall) after it",
                k + 1,
                (h.at - *killed_at).as_secs_f64()
            ),
            None => eprintln!("kill {}: {next} published no plan", k + 1),
        }
        let old = format!("c{k}");
        if let Some(h) = first {
            assert!(
                heard
                    .iter()
                    .filter(|x| x.coordinator.as_ref().map(|c| c.as_str()) == Some(old.as_str()))
                    .all(|x| x.at < h.at),
                "{old} published after {next} took over"
            );
        }
    }
    for mut c in children {
        let _ = c.start_kill();
        let _ = c.wait().await;
    }
    close_all(sessions).await?;
    watcher.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
    fabric.close().await
}
