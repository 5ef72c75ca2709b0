//! The ground every other ntm crate stands on: scenes in one normalized frame, their
//! signed distance, 4D trajectories and the paper's metrics. No network here: the wire
//! contract is `ntm-wire`, Zenoh sessions are `ntm-net`.
//!
//! # Layout
//! - [`frame`]: the scene frame (axes, units, flyable volume) and the point types.
//! - [`scene`]: the three built-in procedural scenes, mesh import with normalization,
//!   OBJ export and the scene fingerprint.
//! - [`site`]: the site frame (metres, east-north-up) and its WGS84 anchor: what clients
//!   that speak metres or latitude and longitude are converted through.
//! - [`sdf`]: the exact signed distance of a scene mesh (parry3d) and batch queries.
//! - [`winding`]: the hierarchical generalized winding number, the sign of meshes that
//!   are not watertight.
//! - [`grid_sdf`]: a precomputed grid SDF with trilinear interpolation and its gradient;
//!   [`grid_sdf::GridSdf::for_scene`], the one grid every tool builds of a scene.
//! - [`sampling`]: seeded free-space sampling of start/goal sets with clearance.
//! - [`trajectory`]: 4D waypoints, trajectories, fleets, line proposals (eq. 2), resampling.
//! - [`kinematics`]: what a flier with speed and acceleration limits makes of a
//!   trajectory: its corners, their blends, the profile the gate checks and the tables report.
//! - [`metrics`]: ECR, ICR, TD, CT at waypoints (the paper) and in continuous time.
//! - [`broad_phase`]: which pairs of moving agents can come close (time-windowed boxes,
//!   sweep and prune): the pair checks look at those alone.
//! - [`cli`]: flag validation errors and logging, shared by every binary (the offline
//!   `ntm` too, so it lives here rather than in `ntm-net`).
//! - [`file`](mod@file): atomic file writes (temporary file, fsync, rename) for every artifact.
//! - [`stats`]: percentiles of measured samples (latencies, timings).
//!
//! Everything is deterministic: random draws take an explicit seed, the procedural
//! scenes use `libm` so that they are the same bytes on every machine.

pub mod broad_phase;
pub mod cli;
pub mod file;
pub mod frame;
pub mod grid_sdf;
pub mod kinematics;
pub mod metrics;
pub mod sampling;
pub mod scene;
pub mod sdf;
pub mod site;
pub mod stats;
pub mod trajectory;
pub mod winding;

pub use frame::{Bounds, Point, Vector};
pub use scene::Scene;
pub use sdf::ExactSdf;
pub use trajectory::{Fleet, TimedTrajectory, Trajectory, Waypoint};
