//! `ntm`: the offline tools of ntm. `main` parses the arguments and dispatches; each
//! command family lives in its own module. Exit codes: 0 success, 1 failure (the error
//! is printed with its causes), 2 bad usage (clap's).

mod bench;
mod generate;
mod model;
mod scene;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// The offline tools of ntm: scenes and ground-truth datasets; training and evaluation to come.
#[derive(Debug, Parser)]
#[command(name = "ntm", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Scenes: list the built-ins, describe, export, query the signed distance, render.
    #[command(subcommand)]
    Scene(scene::SceneCommand),
    /// Ground-truth datasets (Alg. 3): search proposals refined by the optimizer.
    Generate(generate::GenerateArgs),
    /// Train a Neural Trajectory Model on a dataset.
    Train(model::TrainArgs),
    /// Plan random queries with a model (Alg. 1), optionally refined; dataset format out.
    Plan(model::PlanArgs),
    /// Evaluate a model on a dataset's test split: ECR, ICR, TD, CT, raw and refined.
    Eval(model::EvalArgs),
    /// The paper's experiment tables (3 to 7) with plots, regenerated on this machine.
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
