use std::path::Path;

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use ntm_common::grid_sdf::GridSdf;
use ntm_common::metrics::{CheckMode, check_fleet};
use ntm_common::{ExactSdf, Fleet, Point, Scene};
use ntm_models::dataset::{GenerationConfig, GenerationWorld, SplitCounts, generate, read_split};
use ntm_models::train::{TrainWorld, seeded_init, train};
use ntm_network::model::{ModelConfig, Network, context, neighbor_context};
use ntm_network::sdf_tensor::SdfTensor;
use ntm_network::{CHECKPOINT_FORMAT, CONTEXT_GRID_NU, CheckpointMeta, Ntm, NtmError, TrainConfig, plan_and_refine};
use ntm_planning::optimizer::{Optimizer, OptimizerConfig};

#[test]
fn every_parameter_of_both_variants_receives_a_gradient() {
    for cfg in [
        ModelConfig::agent_token(9, 8.0),
        ModelConfig { d_model: 32, heads: 4, layers: 2, ..ModelConfig::full_attention(9, 8.0) },
    ] {
        let dev = Device::Cpu;
        let varmap = VarMap::new();
        let net = Network::new(&cfg, VarBuilder::from_varmap(&varmap, DType::F32, &dev)).expect("net");
        seeded_init(&varmap, 0, &dev).expect("init");
        let x = Tensor::rand(-1f32, 1f32, (2, 3, 9, 3), &dev).expect("x");
        let context = Tensor::rand(-1f32, 1f32, (2, 3, 9, cfg.context_width()), &dev).expect("c");
        let valid = Tensor::from_vec(vec![1f32, 1.0, 0.0, 1.0, 1.0, 1.0], (2, 3), &dev).expect("valid");
        let y = net.forward(&x, (cfg.context_width() > 0).then_some(&context), &valid).expect("forward");
        // Endpoints are the inputs', exactly.
        let ends = |t: &Tensor, j| {
            t.narrow(2, j, 1).expect("narrow").flatten_all().expect("flat").to_vec1::<f32>().expect("vec")
        };
        assert_eq!(ends(&y, 0), ends(&x, 0));
        assert_eq!(ends(&y, 8), ends(&x, 8));
        let loss = (y - (x + 0.05).expect("target")).expect("diff").sqr().expect("sqr").mean_all().expect("mean");
        let grads = loss.backward().expect("backward");
        let data = varmap.data().lock().expect("lock");
        assert!(data.len() > 10);
        for (name, var) in data.iter() {
            let g = grads.get(var).unwrap_or_else(|| panic!("{:?}: {name} gets no gradient", cfg.variant));
            let norm = g.sqr().and_then(|s| s.sum_all()).and_then(|s| s.to_scalar::<f32>()).expect("norm");
            assert!(norm > 0.0, "{:?}: {name} has a zero gradient", cfg.variant);
        }
    }
}

#[test]
fn the_neighbor_context_describes_the_other_agents_at_the_same_waypoint() {
    // One fleet of three agents, two waypoints: agents 0 and 1 are 0.05 nu apart along x
    // at waypoint 0 and 1 nu apart at waypoint 1; agent 2 is padding, placed on agent 0.
    let positions = [
        [0.0f32, 0.0, 0.5],
        [0.0, 0.0, 0.5], // agent 0
        [0.05, 0.0, 0.5],
        [0.0, 1.0, 0.5], // agent 1
        [0.0, 0.0, 0.5],
        [0.0, 0.0, 0.5], // agent 2 (padding)
    ];
    let flat: Vec<f32> = positions.iter().flatten().copied().collect();
    let c = neighbor_context(&flat, 3, 2, &[1.0, 1.0, 0.0]);
    let width = c.len() / 6;
    let cell = |a: usize, j: usize| &c[(a * 2 + j) * width..(a * 2 + j + 1) * width];
    let g = |d: f32, sigma: f32| (-d * d / (2.0 * sigma * sigma)).exp();
    let close = |x: f32, y: f32| (x - y).abs() < 1e-5;
    // Agent 0, waypoint 0: the near scale sees agent 1 at +x, the nearest is 0.05 / 0.2 away
    // (not the padded agent sitting on it, at distance 0).
    let a0 = cell(0, 0);
    assert!(close(a0[0], g(0.05, 0.06).tanh()), "{a0:?}");
    assert!(close(a0[1], (g(0.05, 0.06) * 0.05 / 0.06).tanh()) && a0[1] > 0.0);
    assert!(close(a0[2], 0.0) && close(a0[3], 0.0));
    assert!(close(a0[4], g(0.05, 0.2).tanh()));
    assert!(close(a0[8], 0.25) && close(a0[9], 0.0) && close(a0[11], 0.25));
    // Agent 1 sees the mirror image.
    let a1 = cell(1, 0);
    assert!(close(a1[1], -a0[1]) && close(a1[8], -0.25) && close(a1[0], a0[0]));
    // Waypoint 1: 1 nu apart is beyond every scale; the nearest is clamped.
    let far = cell(0, 1);
    assert!(far[..8].iter().all(|&v| v.abs() < 1e-6), "{far:?}");
    assert!(close(far[9], 1.0) && close(far[11], 1.0));
    // The whole context of a model concatenates SDF, midpoint and neighbor parts per waypoint.
    let cfg = ModelConfig::agent_token(2, 1.0);
    let scene = Scene::builtin("stonehenge").expect("scene");
    let exact = ExactSdf::new(&scene.mesh).expect("sdf");
    let grid = GridSdf::for_scene(&exact, &scene.bounds, 1.0 / 16.0).expect("grid");
    let all = context(&cfg, &grid, &flat, 3, &[1.0, 1.0, 0.0]).expect("context");
    assert_eq!(all.len(), 6 * cfg.context_width());
    assert_eq!(&all[cfg.context_width() - width..cfg.context_width()], a0);
}

#[test]
fn the_differentiable_sdf_matches_the_grid_sdf_and_its_gradient() {
    let scene = Scene::builtin("stonehenge").expect("scene");
    let exact = ExactSdf::new(&scene.mesh).expect("sdf");
    let grid = GridSdf::for_scene(&exact, &scene.bounds, 1.0 / 32.0).expect("grid");
    let sdf = SdfTensor::new(&grid, &Device::Cpu).expect("tensor");
    let points: Vec<[f32; 3]> =
        (0..50).map(|k| [-0.8 + 0.033 * k as f32, 0.61 - 0.011 * k as f32, 0.013 + 0.0091 * k as f32]).collect();
    let var = candle_core::Var::from_vec(points.iter().flatten().copied().collect::<Vec<f32>>(), (50, 3), &Device::Cpu)
        .expect("var");
    let d = sdf.distance(var.as_tensor()).expect("distance");
    let grads = d.sum_all().expect("sum").backward().expect("backward");
    let g: Vec<f32> = grads.get(&var).expect("grad").flatten_all().expect("flat").to_vec1().expect("vec");
    let values: Vec<f32> = d.to_vec1().expect("values");
    for (k, p) in points.iter().enumerate() {
        let (want, want_g) = grid.distance_and_gradient(&Point::from(*p));
        assert!((values[k] - want).abs() < 1e-5, "{p:?}: {} vs {want}", values[k]);
        for a in 0..3 {
            assert!((g[3 * k + a] - want_g[a]).abs() < 1e-3, "{p:?} axis {a}: {} vs {}", g[3 * k + a], want_g[a]);
        }
    }
}

struct Fixture {
    scene: Scene,
    _dir: tempfile::TempDir,
    data: std::path::PathBuf,
}

fn tiny_dataset() -> Fixture {
    let scene = Scene::builtin("stonehenge").expect("scene");
    let cfg = GenerationConfig::new("stonehenge", &scene, 3, SplitCounts { train: 48, val: 8, test: 8 }, 1);
    let world = GenerationWorld::new(scene.clone(), &cfg).expect("world");
    let dir = tempfile::tempdir().expect("tmp");
    let data = dir.path().join("data");
    generate(&world, &cfg, &data, &|_| {}).expect("generate");
    Fixture { scene, _dir: dir, data }
}

/// Trains 2 epochs, stopping after `stop_after` of them (then a second call resumes).
fn run_training(fx: &Fixture, out: &Path, stop_after: usize) -> CheckpointMeta {
    let exact = ExactSdf::new(&fx.scene.mesh).expect("sdf");
    let grid = GridSdf::for_scene(&exact, &fx.scene.bounds, CONTEXT_GRID_NU).expect("grid");
    let sdf = SdfTensor::new(&grid, &Device::Cpu).expect("tensor");
    let (train_split, val_split) =
        (read_split(&fx.data, "train").expect("train"), read_split(&fx.data, "val").expect("val"));
    let model = ModelConfig { d_model: 32, layers: 1, heads: 2, ..ModelConfig::agent_token(33, 32.0) };
    let cfg = TrainConfig { epochs: 2, batch_size: 16, val_every: 1, warmup_steps: 2, ..TrainConfig::default() };
    let meta = CheckpointMeta {
        format: CHECKPOINT_FORMAT,
        env: "stonehenge".into(),
        fingerprint: fx.scene.fingerprint(),
        agents: 3,
        // More than it was measured at: read back as 3 (its training fleets).
        n_max: 6,
        measured: vec![],
        thresholds: Default::default(),
        model: model.clone(),
        train: cfg.clone(),
        dataset_sha256: "test".into(),
        dataset: fx.data.display().to_string(),
        command: "test".into(),
        epochs_done: 0,
        steps: 0,
        val: None,
        log: vec![],
    };
    let world =
        TrainWorld { exact: &exact, grid: &grid, sdf: &sdf, bounds: fx.scene.bounds, thresholds: Default::default() };
    train(&model, &cfg, meta, &world, &train_split, &val_split, out, &mut |e| e.epoch < stop_after).expect("train")
}

fn weights(path: &Path) -> Vec<(String, Vec<f32>)> {
    let mut t: Vec<(String, Vec<f32>)> = candle_core::safetensors::load(path, &Device::Cpu)
        .expect("load")
        .into_iter()
        .map(|(k, v)| (k, v.flatten_all().expect("flat").to_vec1().expect("vec")))
        .collect();
    t.sort_by(|a, b| a.0.cmp(&b.0));
    t
}

#[test]
fn training_checkpoints_inference_and_the_gate() {
    let fx = tiny_dataset();
    let (a, b) = (tempfile::tempdir().expect("tmp"), tempfile::tempdir().expect("tmp"));
    let full = run_training(&fx, a.path(), 2);
    assert_eq!((full.epochs_done, full.log.len()), (2, 2));
    assert!(full.val.is_some());
    // Interrupted after one epoch, resumed: the same weights as the uninterrupted run.
    let mut resumed_meta = run_training(&fx, b.path(), 1);
    assert_eq!(resumed_meta.epochs_done, 1);
    // A second call continues from the checkpoint.
    resumed_meta = run_training(&fx, b.path(), 2);
    assert_eq!(resumed_meta.epochs_done, 2);
    assert!(
        weights(&a.path().join("model.safetensors")) == weights(&b.path().join("model.safetensors")),
        "resume changed the result"
    );

    // Inference: endpoints, times, 1 to n_max agents; n_max is the largest fleet size the
    // model was measured at (3, its training fleets, though the record said 6).
    let model_path = a.path().join("model.safetensors");
    let ntm = Ntm::load(&model_path, &fx.scene).expect("load");
    assert_eq!(ntm.meta().n_max, 3, "an unmeasured n_max is not trusted");
    let starts = [
        Point::new(-0.8, -0.8, 0.1),
        Point::new(0.8, -0.8, 0.3),
        Point::new(0.0, 0.8, 0.2),
        Point::new(-0.5, 0.5, 0.4),
    ];
    let goals =
        [Point::new(0.8, 0.8, 0.3), Point::new(-0.8, 0.8, 0.1), Point::new(0.0, -0.8, 0.2), Point::new(0.5, -0.5, 0.1)];
    let plans = |ntm: &Ntm, n: usize| {
        let fleet = ntm.plan(&starts[..n], &goals[..n]).expect("plan");
        assert_eq!(fleet.len(), n);
        for (i, t) in fleet.trajectories.iter().enumerate() {
            assert_eq!(t.waypoints().len(), 33);
            assert_eq!((t.first().position, t.last().position), (starts[i], goals[i]));
            assert_eq!((t.first().t_s, t.last().t_s), (0.0, 32.0));
        }
    };
    for n in [1, 3] {
        plans(&ntm, n);
    }
    assert!(matches!(ntm.plan(&starts, &goals), Err(NtmError::BadQuery(_))), "4 agents: more than n_max");
    // A recorded measurement at 6 agents raises it to 6 (and only to 6).
    let meta_path = model_path.with_extension("json");
    let mut meta = ntm_network::read_meta(&meta_path).expect("meta");
    let measured = |agents, sha: &str| ntm_network::SizeMeasurement {
        agents,
        fleets: 10,
        inputs: ntm_network::EvalInputs::Lines,
        dataset: "test".into(),
        dataset_sha256: sha.into(),
        raw: ntm_network::Quality { ecr: 0.0, icr: 0.1, td_ratio: 1.05 },
        valid_fraction: 1.0,
    };
    meta.record(measured(5, "a"));
    meta.record(measured(6, "b"));
    meta.record(measured(4, "b"));
    assert_eq!((meta.n_max, meta.measured.len()), (5, 2), "the same split measured again replaces its record");
    meta.record(measured(6, "c"));
    ntm_network::write_meta(&meta_path, &meta).expect("write");
    let ntm = Ntm::load(&model_path, &fx.scene).expect("load");
    assert_eq!(ntm.meta().n_max, 6);
    plans(&ntm, 4);
    let many: Vec<Point> = (0..7).map(|i| Point::new(-0.9 + 0.2 * i as f32, 0.0, 0.3)).collect();
    assert!(matches!(ntm.plan(&many, &many), Err(NtmError::BadQuery(_))), "more than n_max agents");
    // Measuring may go beyond it.
    let ntm = ntm.for_measurement_at(7);
    assert_eq!(ntm.plan(&many, &many).map(|f| f.len()).ok(), Some(7));
    // The gate reports exactly the continuous checks of the refined fleet.
    let exact = ExactSdf::new(&fx.scene.mesh).expect("sdf");
    let grid = GridSdf::for_scene(&exact, &fx.scene.bounds, CONTEXT_GRID_NU).expect("grid");
    let optimizer = Optimizer::new(&grid, &exact, fx.scene.bounds, OptimizerConfig::default());
    let lines = Fleet::lines(&starts, &goals, 32, 32.0).expect("lines");
    for k in [0, 5] {
        let p = plan_and_refine(&ntm, &optimizer, &lines, k).expect("plan");
        assert!(p.steps <= k);
        let recheck = check_fleet(&p.refined, &exact, &fx.scene.bounds, &Default::default(), CheckMode::Continuous);
        assert_eq!(p.check, recheck);
    }

    // Bad checkpoints are clear errors.
    let other = Scene::builtin("ice_forest").expect("scene");
    assert!(matches!(Ntm::load(&model_path, &other), Err(NtmError::SceneMismatch { .. })));
    let bytes = std::fs::read(&model_path).expect("read");
    let broken = a.path().join("broken.safetensors");
    std::fs::write(&broken, &bytes[..bytes.len() / 2]).expect("write");
    std::fs::copy(a.path().join("model.json"), a.path().join("broken.json")).expect("copy");
    assert!(matches!(Ntm::load(&broken, &fx.scene), Err(NtmError::Checkpoint(_))), "truncated");
    let lonely = a.path().join("lonely.safetensors");
    std::fs::write(&lonely, &bytes).expect("write");
    assert!(matches!(Ntm::load(&lonely, &fx.scene), Err(NtmError::Io(..))), "no JSON beside it");
    let mut meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(a.path().join("model.json")).expect("json")).expect("parse");
    meta["model"]["d_model"] = 48.into();
    std::fs::write(a.path().join("mismatch.json"), meta.to_string()).expect("write");
    std::fs::write(a.path().join("mismatch.safetensors"), &bytes).expect("write");
    assert!(
        matches!(Ntm::load(&a.path().join("mismatch.safetensors"), &fx.scene), Err(NtmError::Checkpoint(_))),
        "config mismatch"
    );
}

#[test]
fn a_coordinator_gets_the_model_trained_for_coordination_where_one_is_bundled() {
    let name = |env: &str| {
        ntm_network::bundled_coordination_weights(env)
            .and_then(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()))
    };
    assert_eq!(name("building_forest").as_deref(), Some("building_forest-agents8-coordination.safetensors"));
    assert_eq!(name("ice_forest").as_deref(), Some("ice_forest-agents8.safetensors"), "no coordination model there");
    assert_eq!(name("no_such_scene"), None);
    // Planning keeps the default model.
    let planning = ntm_network::bundled_weights("building_forest", 8).expect("bundled");
    assert!(planning.ends_with("building_forest-agents8.safetensors"), "{}", planning.display());
}
