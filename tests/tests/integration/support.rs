//! The scene, the planner and the configurations the fabric tests share.

use std::sync::{Arc, OnceLock};
use std::time::Duration;

use ntm_agent_sim::drone::Airframe;
use ntm_agent_sim::scenario::{Mission, sample_missions};
use ntm_agent_sim::swarm::SwarmConfig;
use ntm_common::metrics::Thresholds;
use ntm_common::{ExactSdf, Scene};
use ntm_coordinator::planner::{Planner, PlannerSettings};
use ntm_coordinator::{CoordinatorConfig, ModelChoice};
use ntm_tests::{Z, within};
use ntm_wire::{self as wire, AgentMode, AgentState, FleetKeys, Id, Limits};

/// The scene of every fabric test.
pub const ENV: &str = "building_forest";

/// Fabric tests run one at a time: each loads 2 cores with up to 66 sessions.
pub static SERIAL: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

/// The coordinator configuration of the tests: bundled model, fleet `fleet`.
pub fn coordinator_config(fleet: &str) -> CoordinatorConfig {
    CoordinatorConfig {
        env: ENV.into(),
        geo_origin: None,
        fleet: Id::try_from(fleet).expect("fleet id"),
        id: Id::try_from("test-coordinator").expect("id"),
        model: ModelChoice::Bundled,
        settings: PlannerSettings::default(),
        lead_s: 0.2,
        round_budget: Duration::from_millis(150),
        period: Duration::from_millis(200),
        rank: 0,
        regions: None,
    }
}

/// The planner (scene, distance fields, bundled model), loaded once per test binary.
pub fn planner() -> Arc<Planner> {
    static PLANNER: OnceLock<Arc<Planner>> = OnceLock::new();
    PLANNER
        .get_or_init(|| Arc::new(ntm_coordinator::load_planner(&coordinator_config("default")).expect("planner")))
        .clone()
}

/// The scene and its exact SDF, for the simulator's world model.
pub fn scene() -> &'static (Scene, ExactSdf) {
    static SCENE: OnceLock<(Scene, ExactSdf)> = OnceLock::new();
    SCENE.get_or_init(|| {
        let scene = Scene::load(ENV).expect("scene");
        let sdf = ExactSdf::new(&scene.mesh).expect("sdf");
        (scene, sdf)
    })
}

/// `n` drawn missions with ids `{prefix}000…`.
pub fn missions(n: usize, seed: u64, prefix: &str) -> Vec<Mission> {
    let (scene, sdf) = scene();
    sample_missions(scene, sdf, n, seed, prefix).expect("missions")
}

/// A swarm configuration for `missions` on `fleet`, ten times faster than real time.
pub fn swarm_config(fleet: &str, missions: Vec<Mission>) -> SwarmConfig {
    SwarmConfig {
        fleet: Id::try_from(fleet).expect("fleet id"),
        missions,
        speedup: 10.0,
        state_rate_hz: 10.0,
        intent_period: Duration::from_millis(500),
        airframe: Airframe {
            max_speed_nu_per_s: 0.25,
            max_acceleration_nu_per_s2: ntm_common::kinematics::DEFAULT_MAX_ACCELERATION_NU_PER_S2,
        },
        max_step_s: 0.02,
        thresholds: Thresholds::default(),
        timeout: Duration::from_secs(240),
        joins: Vec::new(),
        departures: Vec::new(),
        retargets: Vec::new(),
    }
}

/// Waits until some drone of `fleet` reports `mode`.
pub async fn wait_for_mode(session: &zenoh::Session, fleet: &str, mode: AgentMode) -> anyhow::Result<()> {
    let keys = FleetKeys::new(&Id::try_from(fleet)?);
    let limits = Limits::of(&scene().0);
    let states = session.declare_subscriber(keys.states()).await.z()?;
    within(Duration::from_secs(120), &format!("a drone {mode:?}"), async {
        while let Ok(s) = states.recv_async().await {
            if wire::decode::<AgentState>(&s.payload().to_bytes(), &limits).is_ok_and(|st| st.mode == mode) {
                return;
            }
        }
    })
    .await
}
