//! Integration tests of `ntm-planning`, one module per area.

/// The scene maps: one builder, one margin.
mod maps;
/// The trajectory optimizer: gradients and refinement.
mod optimizer;
/// A*, prioritized planning, ECBS: known answers and a brute-force optimum.
mod search;
