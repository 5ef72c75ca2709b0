//! Speed of the Neural Trajectory Model's forward pass (issue "The Neural Trajectory
//! Model"): ours and the paper-faithful variant, 1 / 8 / 64 agents, against ECBS on
//! eight-agent instances of the same scene, in one process. Random weights: speed does
//! not depend on their values. For one core: `RAYON_NUM_THREADS=1 cargo bench -p
//! ntm-models --bench ntm` (candle reads that variable; the bench prints what it got).

use std::time::Instant;

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use ntm_common::grid_sdf::GridSdf;
use ntm_common::sampling::{FreeSpaceSpec, sample_start_goal_sets};
use ntm_common::{ExactSdf, Fleet, Scene};
use ntm_models::train::seeded_init;
use ntm_network::model::{ModelConfig, Network, context};
use ntm_planning::grid::OccupancyGrid;
use ntm_planning::search::ecbs::{EcbsConfig, ecbs};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() {
    // One thread for everything rayon runs (the SDF context, candle's parallel kernels).
    let _ = rayon::ThreadPoolBuilder::new().num_threads(1).build_global();
    let scene = Scene::builtin("building_forest").expect("scene");
    let exact = ExactSdf::new(&scene.mesh).expect("sdf");
    let grid = GridSdf::for_scene(&exact, &scene.bounds, 1.0 / 64.0).expect("grid");
    let spec = FreeSpaceSpec {
        clearance_nu: 0.05,
        min_separation_nu: 0.05,
        min_start_goal_nu: 0.5,
        attempts_per_point: 10_000,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let dev = Device::Cpu;
    println!("threads: rayon global pool 1, candle {}", candle_core::utils::get_num_threads());
    let mut ntm8 = 0.0;
    for cfg in [ModelConfig::agent_token(33, 32.0), ModelConfig::full_attention(33, 32.0)] {
        let varmap = VarMap::new();
        let net = Network::new(&cfg, VarBuilder::from_varmap(&varmap, DType::F32, &dev)).expect("net");
        seeded_init(&varmap, 0, &dev).expect("init");
        for n in [1usize, 8, 64] {
            let (starts, goals) = sample_start_goal_sets(&exact, &scene.bounds, n, &spec, &mut rng).expect("sample");
            let lines = Fleet::lines(&starts, &goals, 32, 32.0).expect("lines");
            let flat: Vec<f32> = lines
                .trajectories
                .iter()
                .flat_map(|t| t.waypoints().iter().flat_map(|w| [w.position.x, w.position.y, w.position.z]))
                .collect();
            let mut samples = Vec::new();
            // The paper variant at 64 agents takes seconds a pass: fewer repetitions there.
            let reps = if n * 33 > 1000 && cfg.variant == ntm_network::model::Variant::FullAttention { 7 } else { 60 };
            for rep in 0..reps {
                let t = Instant::now();
                let context = context(&cfg, &grid, &flat, n, &vec![1.0; n])
                    .map(|c| Tensor::from_vec(c, (1, n, 33, cfg.context_width()), &dev).expect("context"));
                let x = Tensor::from_vec(flat.clone(), (1, n, 33, 3), &dev).expect("x");
                let valid = Tensor::ones((1, n), DType::F32, &dev).expect("valid");
                let y: Vec<f32> = net
                    .forward(&x, context.as_ref(), &valid)
                    .expect("forward")
                    .flatten_all()
                    .expect("flat")
                    .to_vec1()
                    .expect("vec");
                std::hint::black_box(y);
                if rep >= reps / 6 {
                    samples.push(t.elapsed().as_secs_f64());
                }
            }
            let spread = ntm_common::stats::Spread::of(&samples).expect("samples");
            let (m, lo, hi) = (spread.p50, spread.p10, spread.p90);
            println!(
                "{:<16?} {n:>3} agents: forward {:>8.3} ms median (p10 {:.3}, p90 {:.3})",
                cfg.variant,
                1e3 * m,
                1e3 * lo,
                1e3 * hi
            );
            if n == 8 && ntm8 == 0.0 {
                ntm8 = m;
            }
        }
    }
    // ECBS on eight-agent instances of the same scene, same thread.
    let cell = 1.0 / 32.0;
    let occ =
        OccupancyGrid::from_sdf(&exact, &scene.bounds, cell, OccupancyGrid::margin_for(0.02, cell)).expect("grid");
    let mut samples = Vec::new();
    for _ in 0..20 {
        let (starts, goals) = sample_start_goal_sets(&exact, &scene.bounds, 8, &spec, &mut rng).expect("sample");
        let cells = |p: &[ntm_common::Point]| -> Option<Vec<u32>> {
            p.iter().map(|q| occ.entry_cell(q, &exact, 0.02)).collect()
        };
        let (Some(s), Some(g)) = (cells(&starts), cells(&goals)) else { continue };
        let t = Instant::now();
        let _ = ecbs(&occ, &s, &g, &EcbsConfig::default());
        samples.push(t.elapsed().as_secs_f64());
    }
    let m = ntm_common::stats::Spread::of(&samples).expect("samples").p50;
    println!("ECBS (w = 1.5), 8 agents: {:.3} ms median; ours / ECBS = {:.3}", 1e3 * m, ntm8 / m);
}
