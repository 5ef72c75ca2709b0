//! `ntm bench`: the paper's Tables 3 to 7 regenerated here (see `ntm_models::bench`),
//! written to `--out` as `report.md`, `report.json` and PNG plots; the Markdown is also
//! printed.

use std::path::PathBuf;

use anyhow::Context;
use ntm_models::bench::{BenchConfig, markdown, plots, run};

/// Flags of `ntm bench`.
#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    /// Output folder: `report.md`, `report.json` and the plots (`trajectories-<scene>.png`,
    /// `metrics-<scene>.png`, `ct_vs_agents.png`).
    #[arg(long)]
    pub out: PathBuf,
    /// The smoke run: a few fleets per scene, up to 64 agents (minutes).
    #[arg(long)]
    pub quick: bool,
    /// Seed of the queries.
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
}

/// Runs the bench and writes its report.
pub fn run_cmd(args: BenchArgs) -> anyhow::Result<()> {
    let config = BenchConfig::new(args.quick, args.seed);
    let report = run(&config, &|what| eprintln!("ntm bench: {what}"))?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("cannot create {}", args.out.display()))?;
    let machine = format!(
        "{} ({} logical CPUs)",
        std::env::consts::ARCH,
        std::thread::available_parallelism().map_or(0, |n| n.get())
    );
    let md = markdown(&report, &machine);
    let md_path = args.out.join("report.md");
    std::fs::write(&md_path, &md).with_context(|| format!("cannot write {}", md_path.display()))?;
    let json_path = args.out.join("report.json");
    std::fs::write(&json_path, serde_json::to_vec_pretty(&report)?)
        .with_context(|| format!("cannot write {}", json_path.display()))?;
    for p in plots(&report, &args.out)? {
        eprintln!("ntm bench: wrote {}", p.display());
    }
    print!("{md}");
    Ok(())
}
