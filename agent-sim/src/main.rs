//! `agent-sim`: see `ntm_agent_sim` for what it does; this is flags, logging, the
//! sessions, Ctrl-C, the report and the exit code (0: every drone arrived without a
//! collision; 2: not so; 1: an error).

use std::process::ExitCode;

use anyhow::Context;
use clap::Parser;
use ntm_agent_sim::cli::{Args, Command, MonitorArgs, OutputArgs, RosBridgeArgs, SwarmArgs, client_by_default};
use ntm_agent_sim::view::{RerunTargets, View};
use ntm_agent_sim::{monitor, output, ros_bridge, scenario, swarm};
use ntm_common::{ExactSdf, Scene};
use ntm_net as net;
use tokio_util::sync::CancellationToken;

/// See the workspace's `mimalloc` note: large tensor buffers without page-fault churn.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

#[tokio::main]
async fn main() -> ExitCode {
    ntm_common::cli::init_logging();
    let args = Args::parse();
    let result = match &args.command {
        Some(Command::Monitor(m)) => run_monitor(m).await.map(|()| true),
        Some(Command::RosBridge(b)) => run_ros_bridge(b).await.map(|()| true),
        None => run_swarm(&args.swarm).await,
    };
    match result {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(2),
        Err(e) => {
            eprintln!("agent-sim: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn shutdown_on_signal() -> CancellationToken {
    let token = CancellationToken::new();
    let on_signal = token.clone();
    tokio::spawn(async move {
        net::shutdown_signal().await;
        on_signal.cancel();
    });
    token
}

fn load_scene(env: &str) -> anyhow::Result<(Scene, ExactSdf)> {
    let scene = Scene::load(env).with_context(|| format!("loading scene {env}"))?;
    let sdf = ExactSdf::new(&scene.mesh).with_context(|| format!("scene {env}"))?;
    Ok((scene, sdf))
}

/// How long the drones' sessions may take to close at the end (see [`net::close_all`]).
const SESSION_CLOSE_DEADLINE: std::time::Duration = std::time::Duration::from_secs(2);

async fn run_swarm(a: &SwarmArgs) -> anyhow::Result<bool> {
    let env = a.env.as_deref().context("--env is required")?;
    let mut config = a.to_config()?;
    let (scene, sdf) = load_scene(env)?;
    config.missions = match (&a.scenario, a.agents) {
        (Some(path), _) => scenario::read_missions(path, &scene, &sdf, config.thresholds.safety_distance_nu)?,
        (None, Some(n)) if n > 0 => scenario::sample_missions(&scene, &sdf, n, a.seed, &a.id_prefix)?,
        _ => anyhow::bail!("give --agents N (N > 0) or --scenario FILE"),
    };
    config.retargets = scenario::draw_retargets(config.missions.len(), a.retargets, a.seed)?;
    let mut sessions = Vec::with_capacity(config.missions.len());
    for m in &config.missions {
        let session = net::open(&a.zenoh_for(&m.id)).await;
        sessions.push(session.with_context(|| format!("opening the Zenoh session of drone {}", m.id))?);
    }
    eprintln!("agent-sim: {} drones on {env}, speedup {}×; waiting for a coordinator", sessions.len(), config.speedup);
    let report = swarm::run(&sessions, &scene, &sdf, &config, shutdown_on_signal()).await;
    // The report before the sessions close: closing one whose link is dead takes Zenoh's
    // close timeout, and what the mission showed must not wait for it (or be lost to it).
    let report = report.map_err(anyhow::Error::from).and_then(|report| {
        print!("{}", output::report_text(&report));
        if let Some(p) = &a.report {
            output::write_report(p, &report)?;
        }
        write_outputs(&a.output, &scene, &report.flown)?;
        Ok(report)
    });
    net::close_all(sessions, SESSION_CLOSE_DEADLINE).await;
    let report = report?;
    Ok(report.arrived + report.departed == report.agents && report.env_collisions == 0 && report.inter_collisions == 0)
}

fn write_outputs(out: &OutputArgs, scene: &Scene, flown: &[(ntm_wire::Id, Vec<[f32; 4]>)]) -> anyhow::Result<()> {
    if let Some(p) = &out.flown {
        output::write_flown(p, flown)?;
    }
    if let Some(p) = &out.png {
        output::write_png(p, scene, flown)?;
        eprintln!("agent-sim: wrote {}", p.display());
    }
    Ok(())
}

async fn run_monitor(a: &MonitorArgs) -> anyhow::Result<()> {
    let config = monitor::MonitorConfig::try_from(a)?;
    let (scene, sdf) = load_scene(&a.env)?;
    let view = view(&config.rerun, &scene, sdf)?;
    let session = net::open(&client_by_default(&a.zenoh)).await.context("opening the Zenoh session")?;
    let report = monitor::run(&session, &scene, &config, view, shutdown_on_signal()).await?;
    session.close().await.map_err(|e| anyhow::anyhow!("closing the session: {e}"))?;
    eprintln!("{}", report.table());
    write_outputs(&a.output, &scene, &report.flown)?;
    Ok(())
}

/// The monitor's 3D view in Rerun, when targets were given.
#[cfg(feature = "rerun")]
fn view(targets: &RerunTargets, scene: &Scene, sdf: ExactSdf) -> anyhow::Result<Option<View>> {
    if !targets.any() {
        return Ok(None);
    }
    // Rerun's gRPC client brings rustls with aws-lc-rs beside Zenoh's ring: with two
    // providers rustls cannot pick one by itself, so pick aws-lc-rs, rustls' own default.
    // An error means one is installed already, which is as good.
    let _ = rustls::crypto::aws_lc_rs::default_provider().install_default();
    let sink = ntm_agent_sim::view::rerun_sink::RerunSink::new(targets).context("starting the 3D view")?;
    let thresholds = ntm_common::metrics::Thresholds::default();
    Ok(Some(View::new(scene, sdf, thresholds, Box::new(sink))))
}

/// Without the `rerun` feature there is no view (the flags were refused already).
#[cfg(not(feature = "rerun"))]
fn view(_: &RerunTargets, _: &Scene, _: ExactSdf) -> anyhow::Result<Option<View>> {
    Ok(None)
}

async fn run_ros_bridge(a: &RosBridgeArgs) -> anyhow::Result<()> {
    let config = ros_bridge::BridgeConfig::try_from(a)?;
    let (scene, _) = load_scene(&a.env)?;
    let session = net::open(&client_by_default(&a.zenoh)).await.context("opening the Zenoh session")?;
    eprintln!(
        "agent-sim: bridging fleet {} to ROS 2 domain {} under /{} (frame {})",
        config.fleet, config.domain, config.namespace, config.frame_id
    );
    let report = ros_bridge::run(&session, &scene, &config, shutdown_on_signal()).await?;
    session.close().await.map_err(|e| anyhow::anyhow!("closing the session: {e}"))?;
    eprintln!(
        "agent-sim: ROS bridge: {} paths, {} marker arrays, {} goals sent ({} refused), {} undecodable ntm payloads",
        report.paths, report.marker_arrays, report.goals, report.goals_refused, report.undecodable
    );
    Ok(())
}
