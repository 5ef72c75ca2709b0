//! Integration tests of `ntm-common`, one module per area.

/// Shared fixtures: small meshes with known answers.
mod fixtures;
/// An independent brute-force signed distance to check parry3d's against.
mod reference;

/// The grid SDF: error bound and gradient.
mod grid_sdf;
/// ECR / ICR / TD, waypoint and continuous.
mod metrics;
/// Free-space sampling.
mod sampling;
/// Built-in scenes, import, export and fingerprints.
mod scene;
/// The exact signed distance.
mod sdf;
/// Trajectories: eq. (2), resampling, validation.
mod trajectory;
