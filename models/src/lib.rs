//! The offline tools of ntm and the home of the `ntm` command line.
//!
//! # Layout
//! - [`render`]: pictures of scenes (top and perspective views), optionally with
//!   trajectories drawn over them.
//! - `src/bin/ntm/`: the `ntm` binary: `main.rs` parses arguments and dispatches;
//!   `scene.rs` holds the `ntm scene ...` commands.
//!
//! Search (A*, ECBS), the trajectory optimizer, dataset generation and the Neural
//! Trajectory Model join this crate in their own issues.

pub mod render;
