//! `coordinator`: see `ntm_coordinator` for what it does; this is flags, logging, the
//! session and Ctrl-C.

use std::process::ExitCode;
use std::sync::Arc;

use anyhow::Context;
use clap::Parser;
use ntm_coordinator::CoordinatorConfig;
use ntm_coordinator::cli::{Args, Command, CredentialsArgs, RunArgs};
use ntm_net::credentials::{self, CredentialsSpec, FleetFiles};
use tokio_util::sync::CancellationToken;

/// See the workspace's `mimalloc` note: large tensor buffers without page-fault churn.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

#[tokio::main]
async fn main() -> ExitCode {
    ntm_common::cli::init_logging();
    let args = Args::parse();
    let result = match &args.command {
        Some(Command::Credentials(c)) => write_credentials(c),
        None => run(&args.run).await,
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("coordinator: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn write_credentials(args: &CredentialsArgs) -> anyhow::Result<()> {
    let spec = CredentialsSpec::try_from(args)?;
    let files = FleetFiles::new(&args.out);
    let written = credentials::write_fleet(&files, &spec).with_context(|| format!("writing {}", args.out.display()))?;
    let ca = if written.new_authority { "a new CA" } else { "the CA already there" };
    eprintln!(
        "coordinator: {} identities signed by {ca} in {} (router: {}; drones: {}; keep {} off the fleet)",
        written.identities,
        args.out.display(),
        files.router().display(),
        files.agents_dir().display(),
        files.ca_key().display(),
    );
    Ok(())
}

async fn run(args: &RunArgs) -> anyhow::Result<()> {
    let config = CoordinatorConfig::try_from(args)?;
    // The session first: as a router, others can connect while the model loads.
    let session = ntm_net::open(&args.zenoh).await.context("opening the Zenoh session")?;
    let planner = {
        let config = config.clone();
        tokio::task::spawn_blocking(move || ntm_coordinator::load_planner(&config)).await??
    };
    let shutdown = CancellationToken::new();
    let on_signal = shutdown.clone();
    tokio::spawn(async move {
        ntm_net::shutdown_signal().await;
        on_signal.cancel();
    });
    let summary = ntm_coordinator::run(session.clone(), config, Arc::new(planner), shutdown).await?;
    eprintln!(
        "coordinator: {} rounds ({} planning), {} plans, {} payloads rejected",
        summary.rounds, summary.planning_rounds, summary.plans, summary.rejected_total
    );
    session.close().await.map_err(|e| anyhow::anyhow!("closing the session: {e}"))?;
    Ok(())
}
