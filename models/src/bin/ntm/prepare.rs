//! `ntm scene prepare`: a site's mesh in, a trained and measured model out, in the layout
//! of `models/weights/` (`<name>-agents<N>.safetensors`, its `.json`, its `.eval.json`)
//! beside a scene manifest (`scene.json`) that every `--env` reads the same way.
//!
//! Stages: import (and check that starts and goals can be placed), ground truth (Alg. 3),
//! training (within `--minutes`), evaluation on the held-out test split; a progress bar per
//! stage and a summary table. Every stage resumes: running the same command again after an
//! interruption picks up where it stopped.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use ntm_common::Scene;
use ntm_common::sampling::{FreeSpaceSpec, sample_start_goal_sets};
use ntm_common::scene::SceneSource;
use ntm_models::dataset::{GenerationConfig, SplitCounts};
use ntm_network::EpochLog;
use ntm_planning::maps::exact_sdf;
use rand::SeedableRng;

use crate::generate::generate_with_progress;
use crate::model::{EvalArgs, TrainArgs, eval_run, train_run};
use crate::scene::EnvArgs;

/// Refinement steps of the evaluation's refined rows (as for the bundled models).
const EVAL_REFINE_STEPS: usize = 10;

#[derive(Debug, Args)]
pub struct PrepareArgs {
    #[command(flatten)]
    env: EnvArgs,
    /// Agents per fleet (the model's training fleet size).
    #[arg(long, default_value_t = 8)]
    agents: usize,
    /// Fleets of ground truth, split 90 / 5 / 5 % into train, validation and test.
    #[arg(long, default_value_t = 3000)]
    fleets: usize,
    /// Training budget (minutes): training stops after the first epoch that ends past it.
    #[arg(long, default_value_t = 15.0)]
    minutes: f64,
    /// Most training epochs.
    #[arg(long, default_value_t = 16)]
    epochs: usize,
    /// The seed of the ground truth and the training.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
}

pub fn run(args: PrepareArgs) -> anyhow::Result<()> {
    if args.agents == 0 || args.agents > 64 {
        bail!("--agents must be between 1 and 64, got {}", args.agents);
    }
    if args.fleets < 20 {
        bail!("--fleets must be at least 20 (the test split needs some), got {}", args.fleets);
    }
    if !(args.minutes.is_finite() && args.minutes > 0.0) {
        bail!("--minutes must be a positive number, got {}", args.minutes);
    }
    std::fs::create_dir_all(&args.out).with_context(|| format!("cannot create {}", args.out.display()))?;
    let out = std::path::absolute(&args.out).with_context(|| format!("cannot resolve {}", args.out.display()))?;

    let started = Instant::now();
    let (env, scene) = import(&args.env, &out)?;
    check_room(&scene, args.agents, args.seed)?;
    let import_s = started.elapsed().as_secs_f64();

    let started = Instant::now();
    let val = (args.fleets / 20).max(1);
    let counts = SplitCounts { train: args.fleets - 2 * val, val, test: val };
    let data = out.join("data");
    let dm =
        generate_with_progress(&scene, &GenerationConfig::new(&env, &scene, args.agents, counts, args.seed), &data)?;
    let generate_s = started.elapsed().as_secs_f64();

    let started = Instant::now();
    let train_dir = out.join("train");
    let train_args = TrainArgs::new(&data, &train_dir, args.epochs, args.seed, Some(args.minutes))?;
    let bar = ProgressBar::new(args.epochs as u64);
    bar.set_style(
        ProgressStyle::with_template("training [{bar:40}] epoch {pos}/{len}, {elapsed} of the budget, {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let trained = train_run(&train_args, &mut |e: &EpochLog| {
        bar.set_position(e.epoch as u64);
        bar.set_message(format!("loss {:.4}", e.loss));
    })?;
    bar.finish();
    let train_s = started.elapsed().as_secs_f64();

    let started = Instant::now();
    let stem = format!("{}-agents{}", scene.name, args.agents);
    let weights = out.join(format!("{stem}.safetensors"));
    for (from, to) in [("model.safetensors", weights.clone()), ("model.json", out.join(format!("{stem}.json")))] {
        std::fs::copy(train_dir.join(from), &to).with_context(|| format!("cannot write {}", to.display()))?;
    }
    let spinner = ProgressBar::new_spinner();
    spinner.set_message(format!("evaluating on {} held-out fleets", counts.test));
    spinner.enable_steady_tick(std::time::Duration::from_millis(200));
    let report_path = out.join(format!("{stem}.eval.json"));
    let eval = eval_run(&EvalArgs::new(&env, &weights, &data, EVAL_REFINE_STEPS, &report_path))?;
    spinner.finish_and_clear();
    let eval_s = started.elapsed().as_secs_f64();

    let r = &eval.report;
    let gt_td = r.ground_truth.continuous.td_nu;
    let valid = eval.valid.iter().filter(|&&v| v).count();
    println!();
    println!("{stem}: {} ({} triangles, {} m per nu)", scene.name, scene.mesh.triangles.len(), scene.metres_per_unit);
    println!("| stage | time | result |");
    println!("|---|---|---|");
    println!("| import | {import_s:.1} s | {} obstacles, {env} |", scene.obstacle_count());
    println!(
        "| ground truth | {generate_s:.1} s | {} fleets of {} ({} / {} / {}), {} attempts |",
        counts.total(),
        args.agents,
        counts.train,
        counts.val,
        counts.test,
        dm.attempts
    );
    println!("| training | {train_s:.1} s | {} epochs, {} steps |", trained.epochs_done, trained.steps);
    println!("| evaluation | {eval_s:.1} s | {} held-out fleets |", r.fleets);
    println!();
    println!("| held-out test split | ECR waypoints / continuous | ICR waypoints / continuous | TD / GT |");
    println!("|---|---|---|---|");
    let m = &r.raw.metrics;
    println!(
        "| raw network | {:.3} / {:.3} | {:.3} / {:.3} | {:.3} |",
        m.waypoints.ecr, m.continuous.ecr, m.waypoints.icr, m.continuous.icr, r.raw.td_over_gt
    );
    let m = &r.refined.metrics;
    println!(
        "| + {EVAL_REFINE_STEPS} steps + gate | {:.3} / {:.3} | {:.3} / {:.3} | {:.3} |",
        m.waypoints.ecr, m.continuous.ecr, m.waypoints.icr, m.continuous.icr, r.refined.td_over_gt
    );
    println!(
        "valid after refinement: {valid} / {} agents ({:.2} %), collisions among valid: {}; ground truth TD {gt_td:.3} nu",
        eval.valid.len(),
        100.0 * r.refined.valid_fraction,
        r.refined.collisions_among_valid
    );
    println!();
    println!("use it:  coordinator --env {env} --model {}", weights.display());
    Ok(())
}

/// Loads the scene and, for a mesh file, writes `out/scene.json` (the manifest that names
/// it with its up axis and units); returns the `--env` every later stage uses.
fn import(env: &EnvArgs, out: &Path) -> anyhow::Result<(String, Scene)> {
    let scene = env.load()?;
    let SceneSource::Imported { path, options, .. } = &scene.source else {
        return Ok((env.env.clone(), scene));
    };
    let mesh = std::path::absolute(path).with_context(|| format!("cannot resolve {path}"))?;
    let manifest = out.join("scene.json");
    Scene::write_manifest(&manifest, &mesh, options, scene.geo_origin)?;
    let manifest_env = manifest.display().to_string();
    let again = Scene::load(&manifest_env).with_context(|| format!("cannot read back {manifest_env}"))?;
    if again.fingerprint() != scene.fingerprint() {
        bail!("{manifest_env} does not read back as the same scene");
    }
    Ok((manifest_env, scene))
}

/// Fails with what to try when one fleet's starts and goals cannot be placed with the
/// ground truth's clearances: a scene too small or too cluttered.
fn check_room(scene: &Scene, agents: usize, seed: u64) -> anyhow::Result<()> {
    let exact = exact_sdf(scene)?;
    let counts = SplitCounts { train: 1, val: 0, test: 0 };
    let s = GenerationConfig::new("", scene, agents, counts, seed).sampling;
    let spec = FreeSpaceSpec {
        clearance_nu: s.clearance_nu,
        min_separation_nu: s.min_separation_nu,
        min_start_goal_nu: s.min_start_goal_nu,
        attempts_per_point: 10_000,
    };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    if let Err(e) = sample_start_goal_sets(&exact, &scene.bounds, agents, &spec, &mut rng) {
        let free = free_fraction(&exact, scene, s.clearance_nu);
        bail!(
            "scene '{}' has no room for {agents} agents: {e}. {:.1} % of the flyable volume is {} nu or more from \
             every obstacle; starts need {} nu between them and {} nu to their goal. Try fewer --agents, or a mesh \
             with more open space (or check --up-axis and --units: a mesh on its side fills the volume)",
            scene.name,
            100.0 * free,
            s.clearance_nu,
            s.min_separation_nu,
            s.min_start_goal_nu
        );
    }
    Ok(())
}

/// The share of a regular 16³ lattice over the flyable volume that keeps `clearance_nu`.
fn free_fraction(exact: &ntm_common::ExactSdf, scene: &Scene, clearance_nu: f32) -> f64 {
    let (lo, size) = (scene.bounds.min, scene.bounds.size());
    let n = 16usize;
    let at = |i: usize, len: f32| (i as f32 + 0.5) / n as f32 * len;
    let points: Vec<ntm_common::Point> = (0..n * n * n)
        .map(|k| lo + ntm_common::Vector::new(at(k % n, size.x), at(k / n % n, size.y), at(k / (n * n), size.z)))
        .collect();
    let free = exact.distance_batch(&points).iter().filter(|&&d| d >= clearance_nu).count();
    free as f64 / points.len() as f64
}
