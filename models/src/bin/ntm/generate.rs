//! `ntm generate`: ground-truth datasets (Alg. 3), by explicit size or `--preset paper`.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use ntm_common::Scene;
use ntm_common::sampling::{FAMILIES, Family};
use ntm_models::dataset::{GenerationConfig, GenerationWorld, SplitCounts, generate};

#[derive(Debug, Args)]
pub struct GenerateArgs {
    /// A built-in scene name or a mesh file.
    #[arg(long)]
    env: String,
    /// Agents per fleet (with --count; with --preset, only that preset entry).
    #[arg(long)]
    agents: Option<usize>,
    /// Fleets in all, split by --split.
    #[arg(long, conflicts_with = "preset")]
    count: Option<usize>,
    /// Train, val and test fractions of --count.
    #[arg(long, default_value = "0.8,0.1,0.1", value_delimiter = ',')]
    split: Vec<f64>,
    /// `paper`: the sizes of the paper's Table 2 for this scene (one folder per agent count).
    #[arg(long, value_parser = ["paper"])]
    preset: Option<String>,
    /// The seed: the same seed gives the same bytes.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// The shape of the start/goal sets: random (the paper's), or one built to conflict:
    /// swap (pairs head on), crossing (two streams at right angles), ring (opposite points
    /// of a ring), centre (mirrored through one point), takeoff (a burst from neighbouring
    /// pads); or mixed (each fleet one of those six, drawn from its own stream). FORMATS.md
    /// describes each.
    #[arg(long, default_value = "random", value_parser = parse_family)]
    family: Family,
    /// Also store each fleet's independent A* paths (every agent planned alone, the
    /// generator's first proposal: what a coordinator feeds the network for a drone it
    /// could not plan) as the tensor `proposals`, for `ntm train --coordination-share`.
    #[arg(long)]
    proposals: bool,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
}

fn parse_family(name: &str) -> Result<Family, String> {
    Family::from_name(name).ok_or_else(|| {
        let names: Vec<&str> = FAMILIES.iter().chain(&[Family::Mixed]).map(|f| f.name()).collect();
        format!("no family '{name}'; one of {}", names.join(", "))
    })
}

/// The paper's Table 2: (agents, train, val, test) per scene.
fn paper_preset(env: &str) -> Option<Vec<(usize, SplitCounts)>> {
    let c = |train, val, test| SplitCounts { train, val, test };
    match env {
        "stonehenge" => Some(vec![(1, c(512, 110, 128)), (8, c(324, 51, 72))]),
        "ice_forest" => Some(vec![(8, c(1003, 197, 203))]),
        "building_forest" => Some(vec![(8, c(1710, 317, 330))]),
        _ => None,
    }
}

fn split_counts(count: usize, fractions: &[f64]) -> anyhow::Result<SplitCounts> {
    let sum: f64 = fractions.iter().sum();
    if fractions.len() != 3 || fractions.iter().any(|f| !f.is_finite() || *f < 0.0) || (sum - 1.0).abs() > 1e-3 {
        bail!("--split needs three non-negative fractions that sum to 1, got {fractions:?}");
    }
    let val = (count as f64 * fractions[1]).round() as usize;
    let test = (count as f64 * fractions[2]).round() as usize;
    Ok(SplitCounts { train: count.saturating_sub(val + test), val, test })
}

pub fn run(args: GenerateArgs) -> anyhow::Result<()> {
    let scene = Scene::load(&args.env).with_context(|| format!("cannot load scene '{}'", args.env))?;
    let jobs: Vec<(usize, SplitCounts, PathBuf)> = match (&args.preset, args.count) {
        (Some(_), _) => {
            let preset = paper_preset(&args.env)
                .with_context(|| format!("--preset paper knows only the built-in scenes, not '{}'", args.env))?;
            preset
                .into_iter()
                .filter(|(n, _)| args.agents.is_none_or(|a| a == *n))
                .map(|(n, counts)| (n, counts, args.out.join(format!("agents-{n}"))))
                .collect()
        }
        (None, Some(count)) => {
            let agents = args.agents.context("--count needs --agents")?;
            vec![(agents, split_counts(count, &args.split)?, args.out.clone())]
        }
        (None, None) => bail!("give --count (with --agents) or --preset paper"),
    };
    if jobs.is_empty() {
        bail!("the paper preset of '{}' has no {}-agent dataset", args.env, args.agents.unwrap_or(0));
    }
    for (agents, counts, out) in jobs {
        if agents == 0 || agents > 1024 {
            bail!("--agents must be between 1 and 1024, got {agents}");
        }
        let started = Instant::now();
        let cfg = GenerationConfig {
            family: args.family,
            proposals: args.proposals,
            ..GenerationConfig::new(&args.env, &scene, agents, counts, args.seed)
        };
        let meta = generate_with_progress(&scene, &cfg, &out)?;
        let secs = started.elapsed().as_secs_f64();
        println!(
            "{} ({}): {} fleets of {agents} agents ({}/{}/{}) in {secs:.1} s ({:.1} fleets/s), {} attempts, rejections {:?} -> {}",
            args.env,
            args.family.name(),
            counts.total(),
            counts.train,
            counts.val,
            counts.test,
            counts.total() as f64 / secs,
            meta.attempts,
            meta.rejections,
            out.display()
        );
    }
    Ok(())
}

/// Generates (or resumes) the dataset `cfg` of `scene` in `out`, with a progress bar on
/// stderr.
pub fn generate_with_progress(
    scene: &Scene,
    cfg: &GenerationConfig,
    out: &std::path::Path,
) -> anyhow::Result<ntm_models::dataset::DatasetMeta> {
    let started = Instant::now();
    let world = GenerationWorld::new(scene.clone(), cfg)?;
    eprintln!("{}: maps ready in {:.1} s", cfg.env, started.elapsed().as_secs_f64());
    let agents = cfg.agents;
    let bar = ProgressBar::new(cfg.counts.total() as u64);
    bar.set_style(
        ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} fleets, {per_sec}, ETA {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.set_message(format!("{agents}-agent {}", scene.name));
    let meta = generate(&world, cfg, out, &|n| bar.set_position(n as u64))?;
    bar.finish();
    Ok(meta)
}
