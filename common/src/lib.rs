//! The ground every other ntm crate stands on: scenes in one normalized frame, their
//! signed distance, 4D trajectories, the paper's metrics, and the wire contract.
//!
//! # Layout
//! - [`frame`]: the scene frame (axes, units, flyable volume) and the point types.
//! - [`scene`]: the three built-in procedural scenes, mesh import with normalization,
//!   OBJ export and the scene fingerprint.
//! - [`sdf`]: the exact signed distance of a scene mesh (parry3d) and batch queries.
//! - [`grid_sdf`]: a precomputed grid SDF with trilinear interpolation and its gradient.
//! - [`sampling`]: seeded free-space sampling of start/goal sets with clearance.
//! - [`trajectory`]: 4D waypoints, trajectories, fleets, line proposals (eq. 2), resampling.
//! - [`metrics`]: ECR, ICR, TD, CT at waypoints (the paper) and in continuous time.
//! - [`wire`]: versioned CBOR messages and the Zenoh key expressions: the whole contract.
//! - [`cli`]: flag validation errors and logging, shared by the binaries.
//! - [`stats`]: percentiles of measured samples (latencies, timings).
//! - [`net`]: how ntm opens Zenoh sessions (shared CLI flags, json5 config files) and
//!   declares its publishers and subscribers (reliability and congestion chosen once).
//!
//! Everything is deterministic: random draws take an explicit seed, the procedural
//! scenes use `libm` so that they are the same bytes on every machine.

pub mod cli;
pub mod frame;
pub mod grid_sdf;
pub mod metrics;
pub mod net;
pub mod sampling;
pub mod scene;
pub mod sdf;
pub mod stats;
pub mod trajectory;
pub mod wire;

pub use frame::{Bounds, Point, Vector};
pub use scene::Scene;
pub use sdf::ExactSdf;
pub use trajectory::{Fleet, TimedTrajectory, Trajectory, Waypoint};
