//! The offline tools of ntm and the home of the `ntm` command line.
//!
//! # Layout
//! - [`bench`]: `ntm bench`, the paper's experiment tables regenerated (Tables 3 to 7, plots).
//! - [`dataset`]: ground-truth generation (Alg. 3), its on-disk format and reader.
//! - [`grid`]: the occupancy grid every search runs on (SDF with a safety margin).
//! - [`search`]: A* with shortcutting, prioritized space-time A*, ECBS.
//! - [`optimizer`]: the trajectory optimizer (Alg. 2), shared by data generation,
//!   inference and the coordinator.
//! - [`render`]: pictures of scenes (top and perspective views), optionally with
//!   trajectories drawn over them.
//! - `src/bin/ntm/`: the `ntm` binary: `main.rs` parses arguments and dispatches;
//!   `scene.rs` holds the `ntm scene ...` commands.
//!
//! - [`ntm`]: the Neural Trajectory Model: networks, training, inference, checkpoints.

pub mod bench;
pub mod dataset;
pub mod grid;
pub mod ntm;
pub mod optimizer;
pub mod render;
pub mod search;
