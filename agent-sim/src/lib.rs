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
//! - [`output`]: the flown trajectories as a file and as a PNG; the report's text.
//! - [`cli`]: the binary's flags and their validation.

pub mod cli;
pub mod drone;
pub mod monitor;
pub mod output;
pub mod scenario;
pub mod swarm;
pub mod world;

/// Why the simulator stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The configuration cannot be used.
    #[error("config: {0}")]
    Config(String),
    /// The missions cannot be drawn or read.
    #[error("scenario: {0}")]
    Scenario(String),
    /// The scene could not be loaded.
    #[error("scene: {0}")]
    Scene(String),
    /// Zenoh failed.
    #[error(transparent)]
    Net(#[from] ntm_net::NetError),
    /// Writing an output failed.
    #[error("{0}: {1}")]
    Output(std::path::PathBuf, String),
}

impl From<zenoh::Error> for SimError {
    fn from(e: zenoh::Error) -> Self {
        Self::Net(e.into())
    }
}
