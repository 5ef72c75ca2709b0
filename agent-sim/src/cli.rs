//! The binary's flags: `agent-sim [swarm flags]` flies a swarm, `agent-sim monitor`
//! watches a fleet, `agent-sim ros-bridge` shows it to ROS 2; each validates into the
//! library's configuration.

use std::path::PathBuf;
use std::time::Duration;

use ntm_common::cli::{InvalidArg, positive};
use ntm_common::metrics::Thresholds;
use ntm_net::ZenohArgs;
use ntm_wire::{DEFAULT_FLEET, Id};

use crate::drone::Airframe;
use crate::monitor::MonitorConfig;
use crate::ros_bridge::BridgeConfig;
use crate::swarm::SwarmConfig;
use crate::view::{DEFAULT_VIEWER_URL, RerunTargets};

/// `agent-sim --env NAME --agents N ...`: flies N simulated drones over Zenoh.
#[derive(Clone, Debug, clap::Parser)]
#[command(name = "agent-sim", version, about, args_conflicts_with_subcommands = true)]
pub struct Args {
    /// The swarm (when no subcommand is given).
    #[command(flatten)]
    pub swarm: SwarmArgs,
    /// `monitor`: watch a fleet instead of flying one.
    #[command(subcommand)]
    pub command: Option<Command>,
}

/// Subcommands.
#[derive(Clone, Debug, clap::Subcommand)]
pub enum Command {
    /// Watch a fleet's plans, states and status; print a live table; draw what was flown.
    Monitor(MonitorArgs),
    /// Show a fleet to ROS 2 (rmw_zenoh): plans as nav_msgs/Path, the fleet as
    /// visualization_msgs/MarkerArray; take goals as geometry_msgs/PoseStamped.
    RosBridge(RosBridgeArgs),
}

/// Flags of the ROS 2 bridge.
#[derive(Clone, Debug, clap::Args)]
pub struct RosBridgeArgs {
    /// The scene (for its site frame: metres east-north-up).
    #[arg(long)]
    pub env: String,
    /// The fleet id.
    #[arg(long, default_value = DEFAULT_FLEET)]
    pub fleet: String,
    /// The ROS domain id (ROS_DOMAIN_ID of the ROS 2 side).
    #[arg(long, default_value_t = 0)]
    pub domain: u32,
    /// The topics' namespace: /NS/DRONE/plan, /NS/DRONE/goal_pose, /NS/fleet.
    #[arg(long, default_value = "ntm")]
    pub namespace: String,
    /// The frame_id of every message (the site frame in the ROS side's TF tree).
    #[arg(long, default_value = "map")]
    pub frame_id: String,
    /// Wall ms between two marker arrays of the fleet.
    #[arg(long, default_value_t = 200)]
    pub markers_every_ms: u64,
    /// The id the goal commands name as their sender.
    #[arg(long, default_value = "ros-bridge")]
    pub operator: String,
    /// Stop after this many wall seconds.
    #[arg(long)]
    pub timeout_s: Option<f64>,
    /// Zenoh session flags (default mode: client).
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

/// Whether `s` is one ROS 2 name chunk: `[A-Za-z0-9_]`, not starting with a digit.
fn ros_chunk(flag: &'static str, s: &str) -> Result<String, InvalidArg> {
    let ok = s.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
        && s.starts_with(|c: char| c.is_ascii_alphabetic() || c == '_');
    if ok {
        Ok(s.to_owned())
    } else {
        Err(InvalidArg {
            flag,
            detail: format!("{s:?} is no ROS name: letters, digits and _, not starting with a digit"),
        })
    }
}

impl TryFrom<&RosBridgeArgs> for BridgeConfig {
    type Error = InvalidArg;
    fn try_from(a: &RosBridgeArgs) -> Result<Self, InvalidArg> {
        if a.domain > 232 {
            return Err(InvalidArg {
                flag: "domain",
                detail: format!("{} is above ROS 2's largest domain id, 232", a.domain),
            });
        }
        Ok(BridgeConfig {
            fleet: fleet_id(&a.fleet)?,
            domain: a.domain,
            namespace: ros_chunk("namespace", &a.namespace)?,
            frame_id: ros_chunk("frame-id", &a.frame_id)?,
            markers_every: Duration::from_millis(positive("markers-every-ms", a.markers_every_ms as f64)? as u64),
            operator: Id::try_from(a.operator.as_str())
                .map_err(|e| InvalidArg { flag: "operator", detail: e.to_string() })?,
            timeout: optional_timeout(a.timeout_s)?,
        })
    }
}

/// Flags of a swarm.
#[derive(Clone, Debug, clap::Args)]
pub struct SwarmArgs {
    /// The scene: a built-in name or a mesh file.
    #[arg(long)]
    pub env: Option<String>,
    /// Drones to fly (drawn in free space from --seed); or use --scenario.
    #[arg(long, conflicts_with = "scenario")]
    pub agents: Option<usize>,
    /// Seed of the drawn missions.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// A scenario file (JSON: ids, starts, goals) instead of drawn missions.
    #[arg(long, value_name = "FILE.json")]
    pub scenario: Option<PathBuf>,
    /// Prefix of the drawn drones' ids (distinct per swarm when several share a fleet).
    #[arg(long, default_value = "drone-")]
    pub id_prefix: String,
    /// States per wall second per drone.
    #[arg(long, default_value_t = 10.0)]
    pub rate: f64,
    /// Mission seconds per wall second.
    #[arg(long, default_value_t = 1.0)]
    pub speedup: f64,
    /// The drones' speed limit (nu/s).
    #[arg(long, default_value_t = 0.25)]
    pub max_speed: f32,
    /// The drones' acceleration limit (nu/s²): the coordinator's `--max-acceleration`.
    #[arg(long, default_value_t = ntm_common::kinematics::DEFAULT_MAX_ACCELERATION_NU_PER_S2)]
    pub max_acceleration: f32,
    /// Wall ms between two unprompted intents of a drone.
    #[arg(long, default_value_t = 1000)]
    pub intent_period_ms: u64,
    /// Send this many drones (drawn from --seed) back to their start in flight, each a
    /// drawn 1–4 mission s after its take-off, as an operator's goal command would: the
    /// report's replan latency.
    #[arg(long, default_value_t = 0)]
    pub retargets: usize,
    /// Give up after this many wall seconds.
    #[arg(long, default_value_t = 600.0)]
    pub timeout_s: f64,
    /// The fleet id.
    #[arg(long, default_value = DEFAULT_FLEET)]
    pub fleet: String,
    /// Write the report as JSON here.
    #[arg(long, value_name = "FILE.json")]
    pub report: Option<PathBuf>,
    /// Where to write what was flown.
    #[command(flatten)]
    pub output: OutputArgs,
    /// A folder of per-drone Zenoh configs, `<id>.json5` (the `agents/` folder that
    /// `coordinator credentials` writes): each drone's session opens with its own (its
    /// own certificate); the other Zenoh flags still override them.
    #[arg(long, value_name = "DIR", conflicts_with = "config_file")]
    pub agent_configs: Option<PathBuf>,
    /// Zenoh session flags (every drone opens its own session; default mode: client).
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

impl SwarmArgs {
    /// The session flags of drone `id`: its own config file under `--agent-configs`, or
    /// the swarm's flags (client mode unless chosen).
    pub fn zenoh_for(&self, id: &Id) -> ZenohArgs {
        match &self.agent_configs {
            Some(dir) => {
                ZenohArgs { config_file: Some(ntm_net::credentials::config_in(dir, id)), ..self.zenoh.clone() }
            }
            None => client_by_default(&self.zenoh),
        }
    }
}

/// Where the flown trajectories go (swarm and monitor alike).
#[derive(Clone, Debug, Default, clap::Args)]
pub struct OutputArgs {
    /// Write the flown trajectories (JSON) here.
    #[arg(long, value_name = "FILE.json")]
    pub flown: Option<PathBuf>,
    /// Draw the flown trajectories here.
    #[arg(long, value_name = "FILE.png")]
    pub png: Option<PathBuf>,
}

/// Flags of the monitor.
#[derive(Clone, Debug, clap::Args)]
pub struct MonitorArgs {
    /// The scene (for the flyable volume and the picture).
    #[arg(long)]
    pub env: String,
    /// The fleet id.
    #[arg(long, default_value = DEFAULT_FLEET)]
    pub fleet: String,
    /// Wall ms between two printed tables.
    #[arg(long, default_value_t = 1000)]
    pub every_ms: u64,
    /// Stop once this many drones have arrived.
    #[arg(long)]
    pub until_arrived: Option<usize>,
    /// Stop after this many wall seconds.
    #[arg(long)]
    pub timeout_s: Option<f64>,
    /// Where to write what was flown.
    #[command(flatten)]
    pub output: OutputArgs,
    /// Stream the 3D view to a Rerun viewer at this gRPC URL; without a value, the viewer
    /// on this machine (rerun+http://127.0.0.1:9876/proxy). Needs the `rerun` feature.
    #[arg(long, value_name = "URL", num_args = 0..=1, default_missing_value = DEFAULT_VIEWER_URL)]
    pub rerun_connect: Option<String>,
    /// Write the 3D view as a Rerun recording (.rrd), to open later with `rerun FILE`.
    /// Needs the `rerun` feature.
    #[arg(long, value_name = "FILE")]
    pub rerun_save: Option<PathBuf>,
    /// Zenoh session flags (default mode: client).
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

/// `--timeout-s`, when given: a positive number of wall seconds.
fn optional_timeout(timeout_s: Option<f64>) -> Result<Option<Duration>, InvalidArg> {
    timeout_s.map(|t| positive("timeout-s", t).map(Duration::from_secs_f64)).transpose()
}

fn fleet_id(s: &str) -> Result<Id, InvalidArg> {
    Id::try_from(s).map_err(|e| InvalidArg { flag: "fleet", detail: e.to_string() })
}

/// Client mode unless the user chose (drones are many; a mesh of peers is not wanted).
pub fn client_by_default(z: &ZenohArgs) -> ZenohArgs {
    let mut z = z.clone();
    if z.mode.is_none() && z.config_file.is_none() {
        z.mode = Some("client".into());
    }
    z
}

impl SwarmArgs {
    /// The swarm configuration, its missions left empty (the caller draws or reads them).
    pub fn to_config(&self) -> Result<SwarmConfig, InvalidArg> {
        Ok(SwarmConfig {
            fleet: fleet_id(&self.fleet)?,
            missions: Vec::new(),
            speedup: positive("speedup", self.speedup)?,
            state_rate_hz: positive("rate", self.rate)?,
            intent_period: Duration::from_millis(positive("intent-period-ms", self.intent_period_ms as f64)? as u64),
            airframe: Airframe {
                max_speed_nu_per_s: positive("max-speed", self.max_speed.into())? as f32,
                max_acceleration_nu_per_s2: positive("max-acceleration", self.max_acceleration.into())? as f32,
            },
            max_step_s: 0.02,
            thresholds: Thresholds::default(),
            timeout: Duration::from_secs_f64(positive("timeout-s", self.timeout_s)?),
            joins: Vec::new(),
            departures: Vec::new(),
            retargets: Vec::new(),
        })
    }
}

impl TryFrom<&MonitorArgs> for MonitorConfig {
    type Error = InvalidArg;
    fn try_from(a: &MonitorArgs) -> Result<Self, InvalidArg> {
        Ok(MonitorConfig {
            fleet: fleet_id(&a.fleet)?,
            every: Duration::from_millis(positive("every-ms", a.every_ms as f64)? as u64),
            until_arrived: a.until_arrived,
            timeout: optional_timeout(a.timeout_s)?,
            rerun: rerun_targets(a)?,
        })
    }
}

/// The monitor's Rerun targets; refused in a build without the `rerun` feature.
fn rerun_targets(a: &MonitorArgs) -> Result<RerunTargets, InvalidArg> {
    let targets = RerunTargets { connect: a.rerun_connect.clone(), save: a.rerun_save.clone() };
    if targets.any() && !cfg!(feature = "rerun") {
        let flag = if a.rerun_connect.is_some() { "rerun-connect" } else { "rerun-save" };
        let detail = "this agent-sim was built without the 3D view: build it with \
                      `cargo build --release -p ntm-agent-sim --features rerun`"
            .to_string();
        return Err(InvalidArg { flag, detail });
    }
    Ok(targets)
}
