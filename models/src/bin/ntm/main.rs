//! `ntm`: the offline tools of ntm. `main` parses the arguments and dispatches; each
//! command family lives in its own module. Exit codes: 0 success, 1 failure (the error
//! is printed with its causes), 2 bad usage (clap's).

mod bench;
mod generate;
mod model;
mod prepare;
mod scene;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// The offline tools of ntm: scenes, ground-truth datasets, training, planning, evaluation
/// and the paper's benchmark tables.
#[derive(Debug, Parser)]
#[command(name = "ntm", version, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Scenes: list the built-ins, describe, export, query the signed distance, render,
    /// write a manifest, prepare a model for a mesh.
    #[command(subcommand)]
    Scene(scene::SceneCommand),
    /// Generate a ground-truth dataset (Alg. 3): search proposals refined by the optimizer;
    /// resumable, the same seed gives the same bytes.
    Generate(generate::GenerateArgs),
    /// Train a Neural Trajectory Model on a dataset; resumable from its checkpoints.
    Train(model::TrainArgs),
    /// Plan one random start/goal query with a model (Alg. 1), optionally refined, through
    /// the safety gate; dataset format out.
    Plan(model::PlanArgs),
    /// De-conflict given fleets (a file in the dataset format) with a model in coordination
    /// mode (Alg. 1 on the given trajectories), optionally refined, through the safety gate.
    Coordinate(model::CoordinateArgs),
    /// Evaluate a model on a dataset's test split: ECR, ICR, TD, CT, raw and refined, the
    /// gate recounted by sampling.
    Eval(model::EvalArgs),
    /// Regenerate the paper's experiment tables (3 to 7) and their plots on this machine.
    Bench(bench::BenchArgs),
}

/// See the workspace's `mimalloc` note: large tensor buffers without page-fault churn.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Scene(cmd) => scene::run(cmd),
        Command::Generate(args) => generate::run(args),
        Command::Train(args) => model::train_cmd(args),
        Command::Plan(args) => model::plan_cmd(args),
        Command::Coordinate(args) => model::coordinate_cmd(args),
        Command::Eval(args) => model::eval_cmd(args),
        Command::Bench(args) => bench::run_cmd(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("ntm: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
