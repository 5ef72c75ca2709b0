//! Integration tests of `ntm-models`, one module per area.

/// The `ntm` binary, run as a user would.
mod cli;
/// Dataset generation: determinism, validity, resumption.
mod dataset;
/// Errors: they name what failed and keep their causes (the chain `{:#}` prints).
mod errors;
/// The evaluation's independent recount of the gate.
mod eval;

/// The Neural Trajectory Model: gradients, checkpoints, inference invariants, training.
mod ntm;
