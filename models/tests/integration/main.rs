//! Integration tests of `ntm-models`, one module per area.

/// The `ntm` binary, run as a user would.
mod cli;
/// Dataset generation: determinism, validity, resumption.
mod dataset;
/// The trajectory optimizer: gradients and refinement.
mod optimizer;
/// A*, prioritized planning, ECBS: known answers and a brute-force optimum.
mod search;

/// The Neural Trajectory Model: gradients, checkpoints, inference invariants, training.
mod ntm;
