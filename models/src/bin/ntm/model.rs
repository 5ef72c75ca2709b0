//! `ntm train`, `ntm plan`, `ntm eval`: the Neural Trajectory Model from the command line.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use clap::Args;
use ntm_common::grid_sdf::GridSdf;
use ntm_common::metrics::{CheckMode, Metrics, evaluate};
use ntm_common::sampling::{FreeSpaceSpec, sample_start_goal_sets};
use ntm_common::{ExactSdf, Fleet, Point, Scene, Trajectory};
use ntm_models::dataset::{DatasetMeta, Instance, fleets_to_safetensors, read_split, write_atomic};
use ntm_models::ntm::model::ModelConfig;
use ntm_models::ntm::sdf_tensor::SdfTensor;
use ntm_models::ntm::train::{TrainConfig, TrainWorld, train};
use ntm_models::ntm::{CHECKPOINT_FORMAT, CheckpointMeta, Ntm, bundled_weights, plan_and_refine};
use ntm_models::optimizer::{Optimizer, OptimizerConfig};
use rand::SeedableRng;
use sha2::Digest;

/// Spacing of the SDF grid the losses and the optimizer use (nu).
const SDF_GRID_NU: f32 = ntm_models::ntm::CONTEXT_GRID_NU;

#[derive(Debug, Args)]
pub struct TrainArgs {
    /// A dataset folder written by `ntm generate`.
    #[arg(long)]
    data: PathBuf,
    /// Output folder for `model.safetensors`, `model.json` and the resumable state.
    #[arg(long)]
    out: PathBuf,
    /// `agent_token` (ours) or `full_attention` (the paper's).
    #[arg(long, default_value = "agent_token", value_parser = ["agent_token", "full_attention"])]
    variant: String,
    /// Passes over the training split.
    #[arg(long, default_value_t = TrainConfig::default().epochs)]
    epochs: usize,
    /// Seed of initialization, shuffling and augmentation.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Most agents a query may have.
    #[arg(long, default_value_t = 64)]
    n_max: usize,
    /// Stop (with a checkpoint) after the first epoch that ends past this many minutes;
    /// the same command resumes.
    #[arg(long)]
    max_minutes: Option<f64>,
    /// The loss weights λ1..λ4: ground truth, environment, inter-agent, distance.
    #[arg(long, value_delimiter = ',', default_values_t = TrainConfig::default().lambdas)]
    lambdas: Vec<f64>,
    /// Extra clearance the hinge losses ask beyond the thresholds (nu).
    #[arg(long, default_value_t = TrainConfig::default().margin_nu)]
    margin_nu: f32,
    /// Evenly spaced points inside each segment where the environment hinge also applies.
    #[arg(long, default_value_t = TrainConfig::default().env_samples_per_segment as u64,
          value_parser = clap::value_parser!(u64).range(1..=32))]
    env_samples: u64,
}

fn load_meta(data: &Path) -> anyhow::Result<DatasetMeta> {
    let path = data.join("meta.json");
    let bytes = std::fs::read(&path).with_context(|| format!("cannot read {}", path.display()))?;
    serde_json::from_slice(&bytes).with_context(|| format!("{} is not a dataset meta.json", path.display()))
}

fn scene_for(env: &str, fingerprint: &str) -> anyhow::Result<Scene> {
    let scene = Scene::load(env).with_context(|| format!("cannot load scene '{env}'"))?;
    if scene.fingerprint() != fingerprint {
        bail!("the dataset was made for another version of scene '{env}' (fingerprint differs)");
    }
    Ok(scene)
}

pub fn train_cmd(args: TrainArgs) -> anyhow::Result<()> {
    let dm = load_meta(&args.data)?;
    let scene = scene_for(&dm.config.env, &dm.config.fingerprint)?;
    let exact = ExactSdf::new(&scene.mesh)?;
    let grid = GridSdf::build(&exact, &scene.bounds.grown(0.05), SDF_GRID_NU)?;
    let sdf = SdfTensor::new(&grid, &candle_core::Device::Cpu)?;
    let train_split = read_split(&args.data, "train")?;
    let val_split = read_split(&args.data, "val")?;
    let train_bytes = std::fs::read(args.data.join("train.safetensors"))?;
    let w = dm.config.segments + 1;
    let model = match args.variant.as_str() {
        "full_attention" => ModelConfig::full_attention(w, dm.config.duration_s),
        _ => ModelConfig::agent_token(w, dm.config.duration_s),
    };
    let lambdas: [f64; 4] = match args.lambdas.as_slice() {
        &[a, b, c, d] if args.lambdas.iter().all(|l| l.is_finite() && *l >= 0.0) => [a, b, c, d],
        other => bail!("--lambdas takes four finite weights >= 0, got {other:?}"),
    };
    if !(args.margin_nu.is_finite() && (0.0..=0.5).contains(&args.margin_nu)) {
        bail!("--margin-nu must lie in [0, 0.5] nu, got {}", args.margin_nu);
    }
    let cfg = TrainConfig {
        epochs: args.epochs,
        seed: args.seed,
        lambdas,
        margin_nu: args.margin_nu,
        env_samples_per_segment: args.env_samples as usize,
        ..TrainConfig::default()
    };
    let meta = CheckpointMeta {
        format: CHECKPOINT_FORMAT,
        env: dm.config.env.clone(),
        fingerprint: dm.config.fingerprint.clone(),
        agents: dm.config.agents,
        n_max: args.n_max.max(dm.config.agents),
        thresholds: dm.config.thresholds,
        model: model.clone(),
        train: cfg.clone(),
        dataset_sha256: hex::encode(sha2::Sha256::digest(&train_bytes)),
        dataset: args.data.display().to_string(),
        command: std::env::args().collect::<Vec<_>>().join(" "),
        epochs_done: 0,
        steps: 0,
        val: None,
        log: Vec::new(),
    };
    let world =
        TrainWorld { exact: &exact, grid: &grid, sdf: &sdf, bounds: scene.bounds, thresholds: dm.config.thresholds };
    let mut log = |e: &ntm_models::ntm::train::EpochLog| {
        let val = e
            .val
            .as_ref()
            .map_or(String::new(), |q| format!("  val ECR {:.4} ICR {:.4} TD {:.3}x", q.ecr, q.icr, q.td_ratio));
        eprintln!("epoch {:>4}  loss {:.5}  {:>7.1} s{val}", e.epoch, e.loss, e.elapsed_s);
        args.max_minutes.is_none_or(|m| e.elapsed_s < 60.0 * m)
    };
    let done = train(&model, &cfg, meta, &world, &train_split, &val_split, &args.out, &mut log)?;
    println!(
        "trained {} epochs ({} steps) -> {}",
        done.epochs_done,
        done.steps,
        args.out.join("model.safetensors").display()
    );
    Ok(())
}

/// The model of `--model`, else the bundled one for the scene.
fn load_model(model: Option<&Path>, env: &str, scene: &Scene, agents: usize) -> anyhow::Result<Ntm> {
    let path = match model {
        Some(p) => p.to_owned(),
        None => {
            bundled_weights(env, agents).with_context(|| format!("no bundled weights for '{env}'; pass --model"))?
        }
    };
    Ntm::load(&path, scene).with_context(|| format!("cannot load model {}", path.display()))
}

fn instance_of(starts: &[Point], goals: &[Point], fleet: &Fleet) -> Instance {
    let p = |v: &Point| [v.x, v.y, v.z];
    Instance {
        starts: starts.iter().map(p).collect(),
        goals: goals.iter().map(p).collect(),
        trajectories: fleet.trajectories.iter().map(Trajectory::to_arrays).collect(),
    }
}

#[derive(Debug, Args)]
pub struct PlanArgs {
    /// A built-in scene name or a mesh file.
    #[arg(long)]
    env: String,
    /// Model weights (`.safetensors` with its `.json`); default: the bundled model.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Agents to plan for.
    #[arg(long)]
    agents: usize,
    /// Seed of the random start/goal queries.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Optimizer refinement steps after the network (0: none).
    #[arg(long, default_value_t = 0)]
    refine: usize,
    /// Output file (dataset format, one fleet; an extra `valid` tensor [1, N]).
    #[arg(long)]
    out: PathBuf,
}

pub fn plan_cmd(args: PlanArgs) -> anyhow::Result<()> {
    let scene = Scene::load(&args.env).with_context(|| format!("cannot load scene '{}'", args.env))?;
    let ntm = load_model(args.model.as_deref(), &args.env, &scene, args.agents)?;
    if args.agents == 0 || args.agents > ntm.meta().n_max {
        bail!("--agents must be between 1 and {} for this model", ntm.meta().n_max);
    }
    let exact = ExactSdf::new(&scene.mesh)?;
    let optimizer =
        Optimizer::new(ntm.grid_sdf(), &exact, scene.bounds, OptimizerConfig::refinement(ntm.meta().thresholds));
    let spec = FreeSpaceSpec {
        clearance_nu: 0.05,
        min_separation_nu: 0.1,
        min_start_goal_nu: 0.5,
        attempts_per_point: 10_000,
    };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(args.seed);
    let (starts, goals) = sample_start_goal_sets(&exact, &scene.bounds, args.agents, &spec, &mut rng)?;
    let w = ntm.meta().model.waypoints;
    let lines = Fleet::lines(&starts, &goals, w - 1, ntm.meta().model.duration_s)?;
    let planned = plan_and_refine(&ntm, &optimizer, &lines, args.refine)?;
    let valid: Vec<f32> = (0..args.agents).map(|i| f32::from(u8::from(planned.check.valid(i)))).collect();
    let info = serde_json::json!({ "scene": args.env, "fingerprint": scene.fingerprint(), "split": "plan", "agents": args.agents, "segments": w - 1, "seed": args.seed, "refine_steps": planned.steps });
    let bytes = fleets_to_safetensors(
        &[instance_of(&starts, &goals, &planned.refined)],
        w,
        &[("valid", vec![1, args.agents], valid)],
        &info,
    )?;
    write_atomic(&args.out, &bytes)?;
    let ok = (0..args.agents).filter(|&i| planned.check.valid(i)).count();
    println!(
        "{} agents: network {:.2} ms, refinement {:.2} ms ({} steps); {ok}/{} passed the safety gate -> {}",
        args.agents,
        1e3 * planned.network_s,
        1e3 * planned.refine_s,
        planned.steps,
        args.agents,
        args.out.display()
    );
    Ok(())
}

#[derive(Debug, Args)]
pub struct EvalArgs {
    /// A built-in scene name or a mesh file.
    #[arg(long)]
    env: String,
    /// Model weights; default: the bundled model.
    #[arg(long)]
    model: Option<PathBuf>,
    /// A dataset folder; its test split is evaluated.
    #[arg(long)]
    data: PathBuf,
    /// Refinement steps for the refined rows.
    #[arg(long, default_value_t = 10)]
    refine: usize,
    /// The JSON report.
    #[arg(long)]
    out: PathBuf,
    /// A folder for `raw.safetensors` and `refined.safetensors` (dataset format; refined
    /// has a `valid` tensor [M, N] from the safety gate).
    #[arg(long)]
    write_trajectories: Option<PathBuf>,
}

pub fn eval_cmd(args: EvalArgs) -> anyhow::Result<()> {
    let dm = load_meta(&args.data)?;
    let scene = Scene::load(&args.env).with_context(|| format!("cannot load scene '{}'", args.env))?;
    if scene.fingerprint() != dm.config.fingerprint {
        bail!("the dataset {} was made for another scene than '{}'", args.data.display(), args.env);
    }
    let ntm = load_model(args.model.as_deref(), &args.env, &scene, dm.config.agents)?;
    let th = ntm.meta().thresholds;
    let exact = ExactSdf::new(&scene.mesh)?;
    let optimizer = Optimizer::new(ntm.grid_sdf(), &exact, scene.bounds, OptimizerConfig::refinement(th));
    let test = read_split(&args.data, "test")?;
    let w = ntm.meta().model.waypoints;
    let (mut raw, mut refined, mut valid) = (Vec::new(), Vec::new(), Vec::new());
    let (mut network_s, mut refine_s) = (Vec::new(), Vec::new());
    let started = Instant::now();
    for inst in &test.instances {
        let starts: Vec<Point> = inst.starts.iter().map(|p| Point::from(*p)).collect();
        let goals: Vec<Point> = inst.goals.iter().map(|p| Point::from(*p)).collect();
        let lines = Fleet::lines(&starts, &goals, w - 1, ntm.meta().model.duration_s)?;
        let p = plan_and_refine(&ntm, &optimizer, &lines, args.refine)?;
        valid.extend((0..starts.len()).map(|i| p.check.valid(i)));
        network_s.push(p.network_s);
        refine_s.push(p.refine_s);
        raw.push(p.raw);
        refined.push(p.refined);
    }
    let truth: Vec<Fleet> = test
        .instances
        .iter()
        .map(|i| Fleet {
            trajectories: i.trajectories.iter().filter_map(|r| Trajectory::from_arrays(r).ok()).collect(),
        })
        .collect();
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied()
    };
    let (ct_net, ct_ref) = (median(&mut network_s), median(&mut refine_s));
    let both = |fleets: &[Fleet], ct: Option<f64>| -> [Metrics; 2] {
        [CheckMode::Waypoints, CheckMode::Continuous].map(|m| evaluate(fleets, &exact, &scene.bounds, &th, m, ct))
    };
    let [gt_w, gt_c] = both(&truth, None);
    let [raw_w, raw_c] = both(&raw, ct_net);
    let [ref_w, ref_c] = both(&refined, ct_net.zip(ct_ref).map(|(a, b)| a + b));
    let total = valid.len();
    let ok = valid.iter().filter(|&&v| v).count();
    // Collisions among trajectories the gate called valid (must be 0 by construction; recounted here).
    let mut valid_bad = 0;
    let mut k = 0;
    for f in &refined {
        let c = ntm_common::metrics::check_fleet(f, &exact, &scene.bounds, &th, CheckMode::Continuous);
        for i in 0..f.len() {
            if valid[k + i] && !c.valid(i) {
                valid_bad += 1;
            }
        }
        k += f.len();
    }
    let report = serde_json::json!({
        "env": args.env, "fingerprint": scene.fingerprint(), "model": ntm.meta().env, "variant": ntm.meta().model.variant,
        "dataset": args.data.display().to_string(), "fleets": test.instances.len(), "agents": dm.config.agents,
        "thresholds": th, "refine_steps": args.refine,
        "ground_truth": { "waypoints": gt_w, "continuous": gt_c },
        "raw": { "waypoints": raw_w, "continuous": raw_c, "td_over_gt": raw_c.td_nu / gt_c.td_nu },
        "refined": { "waypoints": ref_w, "continuous": ref_c, "td_over_gt": ref_c.td_nu / gt_c.td_nu,
                     "valid_fraction": ok as f64 / total.max(1) as f64, "collisions_among_valid": valid_bad },
        "ct_s_median": { "network": ct_net, "refine_and_gate": ct_ref },
        "wall_s": started.elapsed().as_secs_f64(),
    });
    let text = serde_json::to_string_pretty(&report)?;
    write_atomic(&args.out, text.as_bytes())?;
    if let Some(dir) = &args.write_trajectories {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let to_instances = |fleets: &[Fleet]| -> Vec<Instance> {
            fleets
                .iter()
                .zip(&test.instances)
                .map(|(f, i)| Instance {
                    starts: i.starts.clone(),
                    goals: i.goals.clone(),
                    trajectories: f.trajectories.iter().map(Trajectory::to_arrays).collect(),
                })
                .collect()
        };
        let (m, n) = (test.instances.len(), dm.config.agents);
        let info = |kind: &str| serde_json::json!({ "scene": args.env, "fingerprint": scene.fingerprint(), "split": format!("test-{kind}"), "agents": n, "segments": w - 1 });
        write_atomic(&dir.join("raw.safetensors"), &fleets_to_safetensors(&to_instances(&raw), w, &[], &info("raw"))?)?;
        let v: Vec<f32> = valid.iter().map(|&b| f32::from(u8::from(b))).collect();
        write_atomic(
            &dir.join("refined.safetensors"),
            &fleets_to_safetensors(&to_instances(&refined), w, &[("valid", vec![m, n], v)], &info("refined"))?,
        )?;
    }
    println!(
        "{}: raw ECR {:.4} ICR {:.4} TD {:.3}x GT | refined({}) ECR {:.4} ICR {:.4} TD {:.3}x, valid {ok}/{total}, collisions among valid {valid_bad} | network {:.2} ms median -> {}",
        args.env,
        raw_c.ecr,
        raw_c.icr,
        raw_c.td_nu / gt_c.td_nu,
        args.refine,
        ref_c.ecr,
        ref_c.icr,
        ref_c.td_nu / gt_c.td_nu,
        1e3 * ct_net.unwrap_or(0.0),
        args.out.display()
    );
    Ok(())
}
