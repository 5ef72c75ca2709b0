//! `coordinator`: see `ntm_coordinator` for what it does; this is flags, logging, the
//! session and Ctrl-C.

use std::process::ExitCode;
use std::sync::Arc;

use anyhow::Context;
use clap::Parser;
use ntm_coordinator::{CoordinatorConfig, cli::Args};
use tokio_util::sync::CancellationToken;

/// See the workspace's `mimalloc` note: large tensor buffers without page-fault churn.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

#[tokio::main]
async fn main() -> ExitCode {
    ntm_common::cli::init_logging();
    match run(Args::parse()).await {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("coordinator: {e:#}");
            ExitCode::FAILURE
        }
    }
}

async fn run(args: Args) -> anyhow::Result<()> {
    let config = CoordinatorConfig::try_from(&args)?;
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
