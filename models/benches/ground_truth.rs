//! Ground-truth benchmarks (issue "Ground truth"): A* per query, prioritized planning and
//! ECBS per eight-agent instance, the optimizer per fleet, and dataset generation
//! throughput at the paper's Building Forest size. Measurements, not tests:
//! `cargo bench -p ntm-models --bench ground_truth` prints medians, spreads and ratios.

use std::time::Instant;

use ntm_common::sampling::{FreeSpaceSpec, sample_start_goal_sets};
use ntm_common::{Fleet, Scene};
use ntm_models::dataset::{GenerationConfig, GenerationWorld, SplitCounts, generate};
use ntm_planning::optimizer::Optimizer;
use ntm_planning::search::astar::{PathQuery, astar, plan_path, to_trajectory};
use ntm_planning::search::ecbs::{EcbsConfig, ecbs};
use ntm_planning::search::prioritized::prioritized;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Prints the median and 10th/90th percentiles of `samples` (seconds) as ms; returns the median.
fn summary(name: &str, samples: Vec<f64>) -> f64 {
    let s = ntm_common::stats::Spread::of(&samples).expect("samples");
    println!(
        "{name:<40} median {:>9.3} ms  p10 {:>9.3}  p90 {:>9.3}  (n = {})",
        1e3 * s.p50,
        1e3 * s.p10,
        1e3 * s.p90,
        s.n
    );
    s.p50
}

fn main() {
    let threads = rayon::current_num_threads();
    println!("machine: {} threads available; searches and the optimizer run on one thread each", threads);
    let scene = Scene::builtin("building_forest").expect("scene");
    let cfg = GenerationConfig::new("building_forest", &scene, 8, SplitCounts { train: 1710, val: 317, test: 330 }, 0);
    let t = Instant::now();
    let world = GenerationWorld::new(scene.clone(), &cfg).expect("world");
    println!("maps (exact SDF, 1/64 nu SDF grid, 1/32 nu search grid): {:.2} s", t.elapsed().as_secs_f64());
    let spec = FreeSpaceSpec {
        clearance_nu: 0.05,
        min_separation_nu: 0.1,
        min_start_goal_nu: 0.5,
        attempts_per_point: 10_000,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let instances: Vec<_> = (0..40)
        .map(|_| sample_start_goal_sets(&world.exact, &scene.bounds, 8, &spec, &mut rng).expect("sample"))
        .collect();
    let safety = cfg.thresholds.safety_distance_nu;
    let cells = |pts: &[ntm_common::Point]| -> Option<Vec<u32>> {
        pts.iter().map(|p| world.occupancy.entry_cell(p, &world.exact, safety)).collect()
    };

    // A* per query (grid search alone), then with entry cells and shortcutting.
    let mut astar_s = Vec::new();
    let mut plan_s = Vec::new();
    let q = PathQuery { safety_nu: safety, shortcut_slack_nu: 0.01, max_expansions: cfg.max_expansions };
    for (starts, goals) in &instances {
        let (Some(sc), Some(gc)) = (cells(starts), cells(goals)) else { continue };
        for a in 0..8 {
            let t = Instant::now();
            let _ = astar(&world.occupancy, sc[a], gc[a], cfg.max_expansions);
            astar_s.push(t.elapsed().as_secs_f64());
            let t = Instant::now();
            let _ = plan_path(&world.occupancy, &world.exact, &starts[a], &goals[a], &q);
            plan_s.push(t.elapsed().as_secs_f64());
        }
    }
    let astar_med = summary("A* per query", astar_s);
    summary("A* + entry + shortcut per query", plan_s);

    // Eight-agent instances: prioritized and ECBS (failures counted, as the paper does).
    let mut pri_s = Vec::new();
    let mut ecbs_s = Vec::new();
    let (mut pri_fail, mut ecbs_fail) = (0, 0);
    let ecbs_cfg = EcbsConfig { w: 1.5, max_high_level_nodes: 1_000, max_low_level_expansions: 200_000 };
    for (starts, goals) in &instances {
        let (Some(sc), Some(gc)) = (cells(starts), cells(goals)) else { continue };
        let t = Instant::now();
        pri_fail += usize::from(prioritized(&world.occupancy, &sc, &gc, cfg.max_expansions).is_err());
        pri_s.push(t.elapsed().as_secs_f64());
        let t = Instant::now();
        ecbs_fail += usize::from(ecbs(&world.occupancy, &sc, &gc, &ecbs_cfg).is_err());
        ecbs_s.push(t.elapsed().as_secs_f64());
    }
    let n = pri_s.len();
    let pri_med = summary("prioritized space-time A*, 8 agents", pri_s);
    let ecbs_med = summary("ECBS (w = 1.5), 8 agents", ecbs_s);
    println!("  failures within budget: prioritized {pri_fail}/{n}, ECBS {ecbs_fail}/{n}");

    // The optimizer per fleet, on independent A* proposals.
    let optimizer = Optimizer::new(&world.grid_sdf, &world.exact, scene.bounds, cfg.optimizer);
    let mut opt_s = Vec::new();
    let mut steps = Vec::new();
    let mut valid = 0;
    for (starts, goals) in &instances {
        let Some(trajectories) = starts
            .iter()
            .zip(goals)
            .map(|(s, g)| to_trajectory(&plan_path(&world.occupancy, &world.exact, s, g, &q).ok()?, 32, 32.0).ok())
            .collect::<Option<Vec<_>>>()
        else {
            continue;
        };
        let fleet = Fleet { trajectories };
        let t = Instant::now();
        let r = optimizer.refine(&fleet, cfg.optimizer_steps).expect("refine");
        opt_s.push(t.elapsed().as_secs_f64());
        steps.push(r.steps);
        valid += usize::from(r.check.all_valid());
    }
    let m = opt_s.len();
    let opt_med = summary("optimizer per 8-agent fleet", opt_s);
    steps.sort_unstable();
    println!("  steps median {}, valid after refinement {valid}/{m}", steps[steps.len() / 2]);
    println!(
        "ratios to A* per query: prioritized {:.1}x, ECBS {:.1}x, optimizer {:.1}x",
        pri_med / astar_med,
        ecbs_med / astar_med,
        opt_med / astar_med
    );

    // Throughput: the paper-size Building Forest set.
    let dir = tempfile::tempdir().expect("tempdir");
    let t = Instant::now();
    let meta = generate(&world, &cfg, dir.path(), &|_| {}).expect("generate");
    let secs = t.elapsed().as_secs_f64();
    println!(
        "generation: {} eight-agent fleets in {secs:.2} s on {threads} threads ({:.0} fleets/s; {} attempts, rejections {:?}); goal 60 s",
        meta.counts.total(),
        meta.counts.total() as f64 / secs,
        meta.attempts,
        meta.rejections
    );
}
