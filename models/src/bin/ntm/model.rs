//! `ntm train`, `ntm plan`, `ntm eval`: the Neural Trajectory Model from the command line.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::Args;
use ntm_common::file::write_atomic;
use ntm_common::grid_sdf::GridSdf;
use ntm_common::metrics::{CheckMode, evaluate};
use ntm_common::sampling::{FreeSpaceSpec, sample_start_goal_sets};
use ntm_common::{Fleet, Point, Scene, Trajectory};
use ntm_models::dataset::{DatasetMeta, Instance, Split, fleets_to_safetensors, read_split};
use ntm_models::eval::{EvalInputs, EvalReport, Evaluation, evaluate_model};
use ntm_models::train::{TrainWorld, train};
use ntm_network::model::ModelConfig;
use ntm_network::sdf_tensor::SdfTensor;
use ntm_network::{
    CHECKPOINT_FORMAT, CheckpointMeta, EpochLog, Ntm, Quality, SizeMeasurement, TrainConfig,
    bundled_coordination_weights, bundled_weights, plan_and_refine, read_meta, write_meta,
};
use ntm_planning::maps::{GRID_SDF_NU, exact_sdf};
use ntm_planning::optimizer::{Optimizer, OptimizerConfig};
use rand::SeedableRng;
use sha2::Digest;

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
    /// Share of batches whose inputs are a coordinator's proposals instead of lines, drawn
    /// per agent: straight lines, independent A* paths (needs a dataset generated with
    /// `--proposals`), the ground truth departing late, the ground truth as it is. At most
    /// 1 - 0.3 (the share of perturbed ground truth).
    #[arg(long, default_value_t = TrainConfig::default().coordination_share)]
    coordination_share: f64,
    /// Weight of the smoothness hinge on the output's interior corners (0: none).
    #[arg(long, default_value_t = TrainConfig::default().lambda_kin)]
    lambda_kin: f64,
    /// The smoothness hinge's bound on a corner's second difference (nu).
    #[arg(long, default_value_t = TrainConfig::default().smooth_bound_nu)]
    smooth_bound_nu: f32,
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
    let done = train_run(&args, &mut |e: &EpochLog| {
        let val = e
            .val
            .as_ref()
            .map_or(String::new(), |q| format!("  val ECR {:.4} ICR {:.4} TD {:.3}x", q.ecr, q.icr, q.td_ratio));
        eprintln!("epoch {:>4}  loss {:.5}  {:>7.1} s{val}", e.epoch, e.loss, e.elapsed_s);
    })?;
    println!(
        "trained {} epochs ({} steps) -> {}",
        done.epochs_done,
        done.steps,
        args.out.join("model.safetensors").display()
    );
    Ok(())
}

impl TrainArgs {
    /// The arguments of `ntm train --data DATA --out OUT --epochs E --seed S [--max-minutes M]`,
    /// every other one at its default.
    pub fn new(data: &Path, out: &Path, epochs: usize, seed: u64, max_minutes: Option<f64>) -> anyhow::Result<Self> {
        #[derive(clap::Parser)]
        struct Only {
            #[command(flatten)]
            args: TrainArgs,
        }
        let mut argv = vec!["train".into(), "--data".into(), data.as_os_str().to_owned(), "--out".into()];
        argv.extend([out.as_os_str().to_owned(), "--epochs".into(), epochs.to_string().into()]);
        argv.extend(["--seed".into(), seed.to_string().into()]);
        if let Some(m) = max_minutes {
            argv.extend(["--max-minutes".into(), m.to_string().into()]);
        }
        Ok(<Only as clap::Parser>::try_parse_from(argv)?.args)
    }
}

/// Trains as `args` say; `on_epoch` hears every epoch's log. Returns the final record.
pub fn train_run(args: &TrainArgs, on_epoch: &mut dyn FnMut(&EpochLog)) -> anyhow::Result<CheckpointMeta> {
    let dm = load_meta(&args.data)?;
    let scene = scene_for(&dm.config.env, &dm.config.fingerprint)?;
    let exact = exact_sdf(&scene)?;
    let grid = GridSdf::for_scene(&exact, &scene.bounds, GRID_SDF_NU)?;
    let sdf = SdfTensor::new(&grid, &candle_core::Device::Cpu)?;
    let train_split = read_split(&args.data, "train")?;
    let val_split = read_split(&args.data, "val")?;
    let train_path = args.data.join("train.safetensors");
    let train_bytes = std::fs::read(&train_path).with_context(|| format!("cannot read {}", train_path.display()))?;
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
    let defaults = TrainConfig::default();
    let most = 1.0 - defaults.perturbed_share;
    if !(args.coordination_share.is_finite() && (0.0..=most).contains(&args.coordination_share)) {
        bail!("--coordination-share must lie in [0, {most}], got {}", args.coordination_share);
    }
    if args.coordination_share > 0.0 && !dm.config.proposals {
        bail!(
            "--coordination-share needs the dataset's independent A* paths: {} was generated without --proposals",
            args.data.display()
        );
    }
    if !(args.lambda_kin.is_finite() && args.lambda_kin >= 0.0) {
        bail!("--lambda-kin must be a finite weight >= 0, got {}", args.lambda_kin);
    }
    if !(args.smooth_bound_nu.is_finite() && args.smooth_bound_nu > 0.0) {
        bail!("--smooth-bound-nu must be a positive distance, got {}", args.smooth_bound_nu);
    }
    let cfg = TrainConfig {
        epochs: args.epochs,
        seed: args.seed,
        lambdas,
        margin_nu: args.margin_nu,
        env_samples_per_segment: args.env_samples as usize,
        coordination_share: args.coordination_share,
        lambda_kin: args.lambda_kin,
        smooth_bound_nu: args.smooth_bound_nu,
        ..defaults
    };
    let meta = CheckpointMeta {
        format: CHECKPOINT_FORMAT,
        env: dm.config.env.clone(),
        fingerprint: dm.config.fingerprint.clone(),
        agents: dm.config.agents,
        // Measured at its training fleets' size (validation); `ntm eval --record` on larger
        // fleets raises it.
        n_max: dm.config.agents,
        measured: Vec::new(),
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
    let mut log = |e: &EpochLog| {
        on_epoch(e);
        args.max_minutes.is_none_or(|m| e.elapsed_s < 60.0 * m)
    };
    Ok(train(&model, &cfg, meta, &world, &train_split, &val_split, &args.out, &mut log)?)
}

/// The weights of `--model`, else the bundled ones for the scene.
fn model_path(model: Option<&Path>, env: &str, agents: usize) -> anyhow::Result<PathBuf> {
    match model {
        Some(p) => Ok(p.to_owned()),
        None => bundled_weights(env, agents).with_context(|| format!("no bundled weights for '{env}'; pass --model")),
    }
}

/// The model of `--model`, else the bundled one for the scene.
fn load_model(model: Option<&Path>, env: &str, scene: &Scene, agents: usize) -> anyhow::Result<Ntm> {
    load_weights(&model_path(model, env, agents)?, scene)
}

fn load_weights(path: &Path, scene: &Scene) -> anyhow::Result<Ntm> {
    Ntm::load(path, scene).with_context(|| format!("cannot load model {}", path.display()))
}

fn instance_of(starts: &[Point], goals: &[Point], fleet: &Fleet) -> Instance {
    let p = |v: &Point| [v.x, v.y, v.z];
    Instance {
        starts: starts.iter().map(p).collect(),
        goals: goals.iter().map(p).collect(),
        trajectories: fleet.trajectories.iter().map(Trajectory::to_arrays).collect(),
        proposals: None,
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
    let exact = exact_sdf(&scene)?;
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
    write_atomic(&args.out, &bytes).with_context(|| format!("cannot write {}", args.out.display()))?;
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
pub struct CoordinateArgs {
    /// A built-in scene name, a mesh file or a scene manifest.
    #[arg(long)]
    env: String,
    /// Model weights (`.safetensors` with its `.json`); default: the bundled model, the one
    /// trained for coordination where there is one.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Fleets to de-conflict: a file in the dataset format (`starts`, `goals`,
    /// `trajectories`; any number of waypoints, nothing else required).
    #[arg(long)]
    input: PathBuf,
    /// Optimizer refinement steps after the network (0: none).
    #[arg(long, default_value_t = 0)]
    refine: usize,
    /// Output file (dataset format, the model's waypoints; an extra `valid` tensor [M, N]
    /// from the safety gate).
    #[arg(long)]
    out: PathBuf,
}

/// `ntm coordinate`: each fleet of the input through the network in coordination mode
/// (Alg. 1 with the given trajectories in place of the lines), optionally refined, gated.
pub fn coordinate_cmd(args: CoordinateArgs) -> anyhow::Result<()> {
    let scene = Scene::load(&args.env).with_context(|| format!("cannot load scene '{}'", args.env))?;
    let input = ntm_models::dataset::read_fleets(&args.input).context("reading the --input fleets")?;
    let (m, n) = (input.instances.len(), input.instances.first().map_or(0, |i| i.starts.len()));
    if m == 0 || n == 0 {
        bail!("{} holds no fleet ({m} fleets of {n} agents)", args.input.display());
    }
    let fleets: Vec<Fleet> = input
        .instances
        .iter()
        .enumerate()
        .map(|(k, i)| i.ground_truth().with_context(|| format!("fleet {k} of {}", args.input.display())))
        .collect::<anyhow::Result<_>>()?;
    let weights = match &args.model {
        Some(p) => p.clone(),
        None => bundled_coordination_weights(&args.env)
            .with_context(|| format!("no bundled weights for '{}'; pass --model", args.env))?,
    };
    let ntm = load_weights(&weights, &scene)?;
    if n > ntm.meta().n_max {
        bail!("fleets of {n} agents: this model plans at most {} (its n_max)", ntm.meta().n_max);
    }
    let exact = exact_sdf(&scene)?;
    let th = ntm.meta().thresholds;
    let optimizer = Optimizer::new(ntm.grid_sdf(), &exact, scene.bounds, OptimizerConfig::refinement(th));
    let planned: Vec<_> = fleets
        .iter()
        .enumerate()
        .map(|(k, f)| plan_and_refine(&ntm, &optimizer, f, args.refine).with_context(|| format!("fleet {k}")))
        .collect::<anyhow::Result<_>>()?;
    let w = ntm.meta().model.waypoints;
    let instances: Vec<Instance> = input
        .instances
        .iter()
        .zip(&planned)
        .map(|(i, p)| Instance {
            starts: i.starts.clone(),
            goals: i.goals.clone(),
            trajectories: p.refined.trajectories.iter().map(Trajectory::to_arrays).collect(),
            proposals: None,
        })
        .collect();
    let valid: Vec<f32> = planned.iter().flat_map(|p| (0..n).map(|a| f32::from(u8::from(p.check.valid(a))))).collect();
    let info = serde_json::json!({ "scene": args.env, "fingerprint": scene.fingerprint(), "split": "coordinate", "agents": n, "segments": w - 1, "input": args.input.display().to_string(), "refine_steps": args.refine });
    let bytes = fleets_to_safetensors(&instances, w, &[("valid", vec![m, n], valid)], &info)?;
    write_atomic(&args.out, &bytes).with_context(|| format!("cannot write {}", args.out.display()))?;
    let continuous = |fs: &[Fleet]| evaluate(fs, &exact, &scene.bounds, &th, CheckMode::Continuous, None);
    let raw: Vec<Fleet> = planned.iter().map(|p| p.raw.clone()).collect();
    let refined: Vec<Fleet> = planned.iter().map(|p| p.refined.clone()).collect();
    let (before, after_raw, after) = (continuous(&fleets), continuous(&raw), continuous(&refined));
    let ok: usize = planned.iter().map(|p| (0..n).filter(|&a| p.check.valid(a)).count()).sum();
    let ms = |pick: fn(&ntm_network::Planned) -> f64| 1e3 * planned.iter().map(pick).sum::<f64>() / m as f64;
    println!(
        "{m} fleets of {n} agents (continuous checks): ICR input {:.4}, raw {:.4}, refined({}) {:.4}; ECR input {:.4}, raw {:.4}, refined {:.4}; {ok}/{} passed the safety gate; network {:.2} ms, refinement {:.2} ms per fleet -> {}",
        before.icr,
        after_raw.icr,
        args.refine,
        after.icr,
        before.ecr,
        after_raw.ecr,
        after.ecr,
        m * n,
        ms(|p| p.network_s),
        ms(|p| p.refine_s),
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
    /// What the network is given: `lines` (straight lines to the goals, planning) or
    /// `proposals` (the split's independent A* paths, coordination mode; a dataset
    /// generated with `--proposals`).
    #[arg(long, default_value = "lines", value_parser = ["lines", "proposals"])]
    inputs: String,
    /// The JSON report.
    #[arg(long)]
    out: PathBuf,
    /// A folder for `raw.safetensors` and `refined.safetensors` (dataset format; refined
    /// has a `valid` tensor [M, N] from the safety gate).
    #[arg(long)]
    write_trajectories: Option<PathBuf>,
    /// Record the measurement in the model's `.json` (its `measured` list): a model is used
    /// for fleets up to the largest size it was measured at (its `n_max`).
    #[arg(long)]
    record: bool,
}

pub fn eval_cmd(args: EvalArgs) -> anyhow::Result<()> {
    let eval = eval_run(&args)?;
    let r = &eval.report;
    let (gt_td, ok, total) =
        (r.ground_truth.continuous.td_nu, eval.valid.iter().filter(|&&v| v).count(), eval.valid.len());
    println!(
        "{} ({} in: ECR {:.4} ICR {:.4}): raw ECR {:.4} ICR {:.4} TD {:.3}x GT | refined({}) ECR {:.4} ICR {:.4} TD {:.3}x, valid {ok}/{total}, collisions among valid (sampled recount) {} | max acceleration p50 raw {:.3} refined {:.3} GT {:.3} nu/s² | network {:.2} ms median -> {}",
        args.env,
        args.inputs,
        r.input.continuous.ecr,
        r.input.continuous.icr,
        r.raw.metrics.continuous.ecr,
        r.raw.metrics.continuous.icr,
        r.raw.metrics.continuous.td_nu / gt_td,
        args.refine,
        r.refined.metrics.continuous.ecr,
        r.refined.metrics.continuous.icr,
        r.refined.metrics.continuous.td_nu / gt_td,
        r.refined.collisions_among_valid,
        r.raw.metrics.continuous.flyability.max_acceleration_p50_nu_per_s2,
        r.refined.metrics.continuous.flyability.max_acceleration_p50_nu_per_s2,
        r.ground_truth.continuous.flyability.max_acceleration_p50_nu_per_s2,
        1e3 * r.ct_s_median.network.unwrap_or(0.0),
        args.out.display()
    );
    Ok(())
}

impl EvalArgs {
    /// The arguments of `ntm eval` for `model` on `data`'s test split, report to `out`.
    pub fn new(env: &str, model: &Path, data: &Path, refine: usize, out: &Path) -> Self {
        Self {
            env: env.to_owned(),
            model: Some(model.to_owned()),
            data: data.to_owned(),
            refine,
            inputs: "lines".to_owned(),
            out: out.to_owned(),
            write_trajectories: None,
            record: false,
        }
    }
}

/// Evaluates as `args` say and writes the JSON report.
pub fn eval_run(args: &EvalArgs) -> anyhow::Result<Evaluation> {
    let dm = load_meta(&args.data)?;
    let scene = Scene::load(&args.env).with_context(|| format!("cannot load scene '{}'", args.env))?;
    if scene.fingerprint() != dm.config.fingerprint {
        bail!("the dataset {} was made for another scene than '{}'", args.data.display(), args.env);
    }
    let weights = model_path(args.model.as_deref(), &args.env, dm.config.agents)?;
    // Measuring is what may take a model beyond its n_max.
    let ntm = load_weights(&weights, &scene)?.for_measurement_at(dm.config.agents);
    let exact = exact_sdf(&scene)?;
    let test = read_split(&args.data, "test")?;
    let inputs = match args.inputs.as_str() {
        "proposals" if !dm.config.proposals => {
            bail!("--inputs proposals: {} was generated without --proposals", args.data.display())
        }
        "proposals" => EvalInputs::Proposals,
        _ => EvalInputs::Lines,
    };
    let eval = evaluate_model(&ntm, &exact, &scene.bounds, &test, inputs, args.refine)?;
    let r = &eval.report;
    let mut report = serde_json::json!({
        "env": args.env, "fingerprint": scene.fingerprint(), "model": ntm.meta().env, "variant": ntm.meta().model.variant,
        "dataset": args.data.display().to_string(), "agents": dm.config.agents,
    });
    if let (Some(out), serde_json::Value::Object(fields)) = (report.as_object_mut(), serde_json::to_value(r)?) {
        out.extend(fields);
    }
    let text = serde_json::to_string_pretty(&report)?;
    write_atomic(&args.out, text.as_bytes()).with_context(|| format!("cannot write {}", args.out.display()))?;
    if let Some(dir) = &args.write_trajectories {
        write_trajectories(dir, &args.env, &scene, &test, &eval, ntm.meta().model.waypoints)?;
    }
    if args.record {
        record_measurement(&weights, args, dm.config.agents, r)?;
    }
    Ok(eval)
}

/// `--record`: the evaluation in the model's `.json`, which raises its `n_max` to the
/// fleets' size.
fn record_measurement(weights: &Path, args: &EvalArgs, agents: usize, r: &EvalReport) -> anyhow::Result<()> {
    let test_path = args.data.join("test.safetensors");
    let test_bytes = std::fs::read(&test_path).with_context(|| format!("cannot read {}", test_path.display()))?;
    let meta_path = weights.with_extension("json");
    let mut meta = read_meta(&meta_path)?;
    meta.record(SizeMeasurement {
        agents,
        fleets: r.fleets,
        inputs: r.inputs,
        dataset: args.data.display().to_string(),
        dataset_sha256: hex::encode(sha2::Sha256::digest(&test_bytes)),
        raw: Quality {
            ecr: r.raw.metrics.continuous.ecr,
            icr: r.raw.metrics.continuous.icr,
            td_ratio: r.raw.td_over_gt,
        },
        valid_fraction: r.refined.valid_fraction,
    });
    write_meta(&meta_path, &meta)?;
    eprintln!("recorded in {}: measured at {agents} agents, n_max {}", meta_path.display(), meta.n_max);
    Ok(())
}

/// `--write-trajectories`: the raw and refined fleets in the dataset format (refined with
/// the gate's `valid` tensor [M, N]).
fn write_trajectories(
    dir: &Path,
    env: &str,
    scene: &Scene,
    test: &Split,
    eval: &Evaluation,
    waypoints: usize,
) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let to_instances = |fleets: &[Fleet]| -> Vec<Instance> {
        fleets
            .iter()
            .zip(&test.instances)
            .map(|(f, i)| Instance {
                starts: i.starts.clone(),
                goals: i.goals.clone(),
                trajectories: f.trajectories.iter().map(Trajectory::to_arrays).collect(),
                proposals: None,
            })
            .collect()
    };
    let m = test.instances.len();
    let n = test.instances.first().map_or(0, |i| i.starts.len());
    let info = |kind: &str| serde_json::json!({ "scene": env, "fingerprint": scene.fingerprint(), "split": format!("test-{kind}"), "agents": n, "segments": waypoints - 1 });
    let raw_path = dir.join("raw.safetensors");
    write_atomic(&raw_path, &fleets_to_safetensors(&to_instances(&eval.raw), waypoints, &[], &info("raw"))?)
        .with_context(|| format!("cannot write {}", raw_path.display()))?;
    let v: Vec<f32> = eval.valid.iter().map(|&b| f32::from(u8::from(b))).collect();
    let refined_path = dir.join("refined.safetensors");
    write_atomic(
        &refined_path,
        &fleets_to_safetensors(&to_instances(&eval.refined), waypoints, &[("valid", vec![m, n], v)], &info("refined"))?,
    )
    .with_context(|| format!("cannot write {}", refined_path.display()))?;
    Ok(())
}
