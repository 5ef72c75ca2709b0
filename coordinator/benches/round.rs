//! Planning rounds of the coordinator on Building Forest, for fleets of 64 drones (and the
//! sizes in `NTM_BENCH_FLEETS`, e.g. `256,1024`):
//! - `start`: every drone on its pad, none planned (the mission's first round: a take-off
//!   burst);
//! - `steady`: the drones that round sent up, flying its plans, every tenth of them with a
//!   new goal (another replanned drone's: 10 % of the fleet replans);
//! - `quiet`: the same fleet with nothing to replan (the periodic look that finds nothing
//!   to do);
//! - `join` (64 only): 8 new drones on their pads while 56 fly.
//!
//! Each with the bundled model and, as baselines in the same process, the optimizer alone
//! and the model as rounds were planned before clusters and the broad phase: the whole
//! fleet at once, every pair checked. Medians (and p10–p90) over repeated runs after a
//! warm-up; thread count as the environment sets it (`RAYON_NUM_THREADS`). `valid`: the
//! agents a round without a deadline clears; `in budget`: those one round clears within
//! the coordinator's round budget (its default, scaled for take-off bursts as the
//! coordinator scales it), the same for every planner.
//! `NTM_BENCH_ONLY=steady` runs only the cases whose names start with it.
//!
//!     cargo bench -p ntm-coordinator --bench round

use std::time::{Duration, Instant};

use ntm_common::broad_phase::PairSearch;
use ntm_common::stats::Spread;
use ntm_common::{ExactSdf, Scene, TimedTrajectory};
use ntm_coordinator::cli::DEFAULT_ROUND_BUDGET_MS;
use ntm_coordinator::planner::{Decision, Grouping, Planner, PlannerSettings, RoundAgent};

const ENV: &str = "building_forest";
const REPEATS: usize = 15;

fn settings(refine_steps: usize) -> PlannerSettings {
    PlannerSettings { refine_steps, ..PlannerSettings::default() }
}

/// Drawn missions as grounded round agents (the simulator's sampling).
fn grounded(scene: &Scene, sdf: &ExactSdf, n: usize, seed: u64) -> Vec<RoundAgent> {
    use rand::SeedableRng;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let spec = ntm_common::sampling::FreeSpaceSpec::default();
    let (starts, goals) =
        ntm_common::sampling::sample_start_goal_sets(sdf, &scene.bounds, n, &spec, &mut rng).expect("missions");
    starts
        .into_iter()
        .zip(goals)
        .enumerate()
        .map(|(i, (s, g))| RoundAgent {
            id: format!("d{i:03}").try_into().expect("id"),
            goal: g,
            committed: TimedTrajectory::hover(s, 0.0, 1.0),
            following: None,
            failures: 0,
            grounded: true,
            unconfirmed: false,
            prior: None,
            take_off_s: None,
        })
        .collect()
}

/// A planner's rounds on `agents`: wall time and network time (ms), agents planned, agents
/// cleared (the last run's), and agents cleared within the coordinator's round budget (the
/// deadline its rounds have, `--round-budget-ms` at its default, for this many agents).
fn time_round(planner: &Planner, agents: &[RoundAgent]) -> (Spread, Spread, usize, usize, usize) {
    let _ = planner.round(agents, 1.0, None).expect("warm-up");
    let (mut total, mut network, mut planned, mut valid) = (Vec::new(), Vec::new(), 0, 0);
    let cleared = |o: &ntm_coordinator::planner::RoundOutcome| {
        o.decisions.iter().filter(|d| matches!(d.decision, Decision::Follow(_))).count()
    };
    // Large fleets: fewer runs (a 1,024-drone round with every pair checked takes seconds).
    let repeats = if agents.len() > 64 { 3 } else { REPEATS };
    for _ in 0..repeats {
        let t = Instant::now();
        let o = planner.round(agents, 1.0, None).expect("round");
        total.push(t.elapsed().as_secs_f64() * 1e3);
        network.push(o.network_s * 1e3);
        planned = o.decisions.len();
        valid = cleared(&o);
    }
    let budget = ntm_coordinator::budget_for(Duration::from_millis(DEFAULT_ROUND_BUDGET_MS), agents);
    let in_budget = cleared(&planner.round(agents, 1.0, Some(Instant::now() + budget)).expect("round"));
    (Spread::of(&total).expect("samples"), Spread::of(&network).expect("samples"), planned, valid, in_budget)
}

/// The agents of `start` after it: flying what it gave them (held ones stay on their pads).
fn after_start(planner: &Planner, agents: &[RoundAgent]) -> Vec<RoundAgent> {
    let o = planner.round(agents, 1.0, None).expect("round");
    let mut next = agents.to_vec();
    for (seq, d) in o.decisions.iter().enumerate() {
        if let Decision::Follow(plan) = &d.decision {
            next[d.index].committed = plan.clone();
            next[d.index].following = Some(seq as u64 + 1);
            next[d.index].grounded = false;
        }
    }
    next
}

/// `flying` with every tenth drone given the goal of the next such drone (a cycle among
/// them: the goals stay a separated set), and so replanned.
fn replanning(flying: &[RoundAgent]) -> Vec<RoundAgent> {
    let mut next = flying.to_vec();
    let chosen: Vec<usize> = (0..flying.len()).step_by(10).collect();
    for (k, &i) in chosen.iter().enumerate() {
        next[i].goal = flying[chosen[(k + 1) % chosen.len()]].goal;
        next[i].following = None;
    }
    next
}

/// The cases for a fleet of `n` drones (see the module doc).
fn cases(scene: &Scene, sdf: &ExactSdf, planner: &Planner, n: usize) -> Vec<(String, Vec<RoundAgent>)> {
    let start = grounded(scene, sdf, n, 1);
    let flying: Vec<RoundAgent> = after_start(planner, &start).into_iter().filter(|a| a.following.is_some()).collect();
    let mut cases = vec![
        (format!("start-{n}"), start),
        (format!("steady-{n}"), replanning(&flying)),
        (format!("quiet-{n}"), flying),
    ];
    if n == 64 {
        let mut join = after_start(planner, &grounded(scene, sdf, 56, 1));
        join.extend(grounded(scene, sdf, 64, 2).into_iter().skip(56).map(|mut a| {
            a.id = format!("late{}", a.id).try_into().expect("id");
            a
        }));
        cases.push(("join-64".into(), join));
    }
    cases
}

/// The plan service on the `start` missions of `n` drones (one request, hovering starts):
/// its latency, how many agents it cleared, and the latest departure among them.
fn plan_service(planner: &Planner, agents: &[RoundAgent]) {
    let point = |p: ntm_common::Point| [p.x, p.y, p.z].map(f64::from);
    let request = ntm_wire::PlanRequest {
        v: ntm_wire::WIRE_VERSION,
        starts: agents.iter().map(|a| point(a.committed.trajectory.first().position)).collect(),
        goals: agents.iter().map(|a| point(a.goal)).collect(),
    };
    let bytes = ntm_wire::encode(&request).expect("encode");
    let limits = ntm_wire::Limits::of(planner.scene());
    let (reply, _) = ntm_coordinator::plan_request(planner, &bytes, &limits).expect("a reply");
    let cleared = reply.valid.iter().filter(|&&v| v).count();
    let departure_s = |rows: &Vec<[f64; 4]>| if rows[1][1..] == rows[0][1..] { rows[1][0] } else { 0.0 };
    let latest = reply.trajectories.iter().zip(&reply.valid).filter(|(_, v)| **v).map(|(r, _)| departure_s(r));
    println!(
        "plan service, {} agents: {:.0} ms, {cleared} valid ({:.1} %), latest departure {:.0} s, {:?}",
        agents.len(),
        reply.latency_ms,
        100.0 * cleared as f64 / agents.len() as f64,
        latest.fold(0.0, f64::max),
        reply.planner
    );
}

/// See the workspace's `mimalloc` note: large tensor buffers without page-fault churn.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() {
    let scene = Scene::load(ENV).expect("scene");
    let sdf = ExactSdf::new(&scene.mesh).expect("sdf");
    let weights = ntm_network::bundled_coordination_weights(ENV).expect("bundled weights");
    let model = || ntm_network::Ntm::load(&weights, &scene).expect("model");
    let before = PlannerSettings { pairs: PairSearch::AllPairs, grouping: Grouping::WholeFleet, ..settings(10) };
    let whole_fleet = Planner::new(scene.clone(), Some(model()), before).expect("planner");
    let with_model = Planner::new(scene.clone(), Some(model()), settings(10)).expect("planner");
    let baseline = Planner::new(scene.clone(), None, settings(200)).expect("planner");
    let threads = std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "all".into());
    println!(
        "coordinator rounds on {ENV}, {REPEATS} runs after a warm-up (3 above 64 drones), rayon threads: {threads}"
    );
    println!(
        "{:<11} {:<18} {:>10} {:>16} {:>10} {:>8} {:>8} {:>10}",
        "round", "planner", "p50 ms", "p10–p90 ms", "net ms", "planned", "valid", "in budget"
    );
    let more = std::env::var("NTM_BENCH_FLEETS").unwrap_or_default();
    let only = std::env::var("NTM_BENCH_ONLY").unwrap_or_default();
    let sizes = std::iter::once(64).chain(more.split(',').filter_map(|n| n.trim().parse().ok()));
    for n in sizes {
        let cases = cases(&scene, &sdf, &with_model, n);
        plan_service(&with_model, &cases[0].1);
        for (name, agents) in cases.into_iter().filter(|(name, _)| name.starts_with(&only)) {
            let mut p50 = [0.0; 3];
            let planners = [("ntm", &with_model), ("optimizer-only", &baseline), ("ntm whole all-pairs", &whole_fleet)];
            for (k, (label, planner)) in planners.into_iter().enumerate() {
                let (t, net, planned, valid, in_budget) = time_round(planner, &agents);
                p50[k] = t.p50;
                println!(
                    "{name:<11} {label:<18} {:>10.2} {:>16} {:>10.2} {planned:>8} {valid:>8} {in_budget:>10}",
                    t.p50,
                    format!("{:.2}–{:.2}", t.p10, t.p90),
                    net.p50
                );
            }
            println!(
                "{name:<11} ntm / optimizer-only = {:.2}; ntm / whole fleet, all pairs = {:.2}",
                p50[0] / p50[1],
                p50[0] / p50[2]
            );
        }
    }
}
