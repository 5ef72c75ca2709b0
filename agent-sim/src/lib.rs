//! Simulated drones for ntm: each is its own Zenoh session that publishes its intent and
//! state, flies the plans it receives, and is watched by the simulator's own world model
//! for collisions. A monitor prints the fleet live and draws what was flown.
//!
//! # Layout
//! - [`drone`]: one drone without the network: kinematics with a speed limit, plan
//!   switching at the plan's time base, hold on loss of the coordinator, arrival.
//! - [`world`]: the continuous collision checks of the actual motion (scene and pairs).
//! - [`scenario`]: missions drawn in free space from a seed, or read from a file.
//! - [`swarm`]: N drones on N sessions on one simulation clock ([`swarm::run`]).
//! - [`monitor`]: subscribes to a fleet's plans, states and status and prints a table.
//! - [`view`]: what the 3D view shows of a mission (scene, drones, plans, what was
//!   flown, events, round figures), in site metres; shown in Rerun with the `rerun`
//!   feature (`view::rerun_sink`).
//! - [`ros_bridge`]: the fleet for ROS 2 tools (plans as paths, the fleet as markers) and
//!   goals from them, as ROS 2's Zenoh middleware speaks ([`ntm_ros2`]).
//! - [`output`]: the flown trajectories as a file and as a PNG; the report as a file and
//!   as text (every file written atomically).
//! - [`cli`]: the binary's flags and their validation.

pub mod cli;
pub mod drone;
pub mod monitor;
pub mod output;
pub mod ros_bridge;
pub mod scenario;
pub mod swarm;
pub mod view;
pub mod world;

use std::path::PathBuf;

/// Why the simulator stopped with an error. Each variant keeps its cause as a source;
/// the messages say what was being done (the binary prints the chain).
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The configuration cannot be used.
    #[error("config: {0}")]
    Config(String),
    /// The missions cannot be drawn.
    #[error("sampling {n} missions")]
    Sampling {
        /// How many were asked for.
        n: usize,
        /// Why sampling gave up.
        #[source]
        source: ntm_common::sampling::SamplingError,
    },
    /// A drawn mission's id is not a valid id (the prefix is at fault).
    #[error("naming the drawn missions")]
    MissionId(#[source] ntm_wire::InvalidId),
    /// The scenario file cannot be read or used.
    #[error("scenario {}", .path.display())]
    Scenario {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        #[source]
        source: scenario::ScenarioError,
    },
    /// Zenoh failed.
    #[error(transparent)]
    Net(#[from] ntm_net::NetError),
    /// An output could not be encoded as JSON.
    #[error("encoding {} as JSON", .path.display())]
    Encode {
        /// The file it was meant for.
        path: PathBuf,
        /// Why.
        #[source]
        source: serde_json::Error,
    },
    /// An output file could not be written (or its picture read back).
    #[error("writing {}", .path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The picture of the flown trajectories could not be drawn (the cause names the file).
    #[error("drawing the flown trajectories")]
    Render(#[source] ntm_render::RenderError),
}

impl From<zenoh::Error> for SimError {
    fn from(e: zenoh::Error) -> Self {
        Self::Net(e.into())
    }
}
