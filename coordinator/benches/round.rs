//! Planning rounds of the coordinator on Building Forest, without the network:
//! - `start`: 64 drones on their pads, none planned (the mission's first round);
//! - `steady`: the same 64 flying the plans that round gave them, the held ones replanned;
//! - `clear`: only the drones that took off (the periodic look that finds nothing to do);
//! - `join`: 8 new drones on their pads while 56 fly.
//!
//! Each with the bundled model and, as baselines in the same process, the optimizer
//! alone and the model with every pair checked (no broad phase). `NTM_BENCH_FLEETS=256,1024`
//! adds take-off rounds of those sizes. Medians (and p10–p90) over repeated runs after a warm-up; thread count as the
//! environment sets it (`RAYON_NUM_THREADS`).
//!
//!     cargo bench -p ntm-coordinator --bench round

use std::time::Instant;

use ntm_common::broad_phase::PairSearch;
use ntm_common::stats::Spread;
use ntm_common::{ExactSdf, Scene, TimedTrajectory};
use ntm_coordinator::planner::{Decision, Planner, PlannerSettings, RoundAgent};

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
        })
        .collect()
}

fn time_round(planner: &Planner, agents: &[RoundAgent]) -> (Spread, Spread, usize, usize) {
    let _ = planner.round(agents, 1.0, None).expect("warm-up");
    let (mut total, mut network, mut planned, mut valid) = (Vec::new(), Vec::new(), 0, 0);
    // Large fleets: fewer runs (a 1,024-drone round with every pair checked takes seconds).
    let repeats = if agents.len() > 64 { 3 } else { REPEATS };
    for _ in 0..repeats {
        let t = Instant::now();
        let o = planner.round(agents, 1.0, None).expect("round");
        total.push(t.elapsed().as_secs_f64() * 1e3);
        network.push(o.network_s * 1e3);
        planned = o.decisions.len();
        valid = o.decisions.iter().filter(|d| matches!(d.decision, Decision::Follow(_))).count();
    }
    (Spread::of(&total).expect("samples"), Spread::of(&network).expect("samples"), planned, valid)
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

/// See the workspace's `mimalloc` note: large tensor buffers without page-fault churn.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() {
    let scene = Scene::load(ENV).expect("scene");
    let sdf = ExactSdf::new(&scene.mesh).expect("sdf");
    let weights = ntm_network::bundled_weights(ENV, 8).expect("bundled weights");
    let ntm = ntm_network::Ntm::load(&weights, &scene).expect("model");
    let all_pairs = PlannerSettings { pairs: PairSearch::AllPairs, ..settings(10) };
    let with_model_all_pairs =
        Planner::new(scene.clone(), Some(ntm_network::Ntm::load(&weights, &scene).expect("model")), all_pairs)
            .expect("planner");
    let with_model = Planner::new(scene.clone(), Some(ntm), settings(10)).expect("planner");
    let baseline = Planner::new(scene.clone(), None, settings(200)).expect("planner");
    let threads = std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "all".into());
    println!("coordinator rounds on {ENV}, {REPEATS} runs after a warm-up, rayon threads: {threads}");
    println!(
        "{:<8} {:<15} {:>10} {:>16} {:>10} {:>8} {:>8}",
        "round", "planner", "p50 ms", "p10–p90 ms", "net ms", "planned", "valid"
    );
    let start = grounded(&scene, &sdf, 64, 1);
    let mut join = after_start(&with_model, &grounded(&scene, &sdf, 56, 1));
    join.extend(grounded(&scene, &sdf, 64, 2).into_iter().skip(56).map(|mut a| {
        a.id = format!("late{}", a.id).try_into().expect("id");
        a
    }));
    let steady = after_start(&with_model, &start);
    // Only the drones that took off: a periodic round that finds nothing to do.
    let clear: Vec<RoundAgent> = steady.iter().filter(|a| a.following.is_some()).cloned().collect();
    let mut cases = vec![("start", start.clone()), ("steady", steady), ("clear", clear), ("join", join)];
    let big: Vec<usize> = std::env::var("NTM_BENCH_FLEETS")
        .unwrap_or_default()
        .split(',')
        .filter_map(|n| n.trim().parse().ok())
        .collect();
    let names: Vec<String> = big.iter().map(|n| format!("start-{n}")).collect();
    for (n, name) in big.iter().zip(&names) {
        cases.push((name.as_str(), grounded(&scene, &sdf, *n, 1)));
    }
    for (name, agents) in &cases {
        let mut p50 = [0.0; 3];
        let planners = [("ntm", &with_model), ("optimizer-only", &baseline), ("ntm all-pairs", &with_model_all_pairs)];
        for (k, (label, planner)) in planners.into_iter().enumerate() {
            let (t, net, planned, valid) = time_round(planner, agents);
            p50[k] = t.p50;
            println!(
                "{name:<8} {label:<15} {:>10.2} {:>16} {:>10.2} {planned:>8} {valid:>8}",
                t.p50,
                format!("{:.2}–{:.2}", t.p10, t.p90),
                net.p50
            );
        }
        println!(
            "{name:<8} ntm / optimizer-only = {:.2}; broad phase / all pairs = {:.2}",
            p50[0] / p50[1],
            p50[0] / p50[2]
        );
    }
}
