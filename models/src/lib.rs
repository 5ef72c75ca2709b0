//! The offline tools of ntm and the home of the `ntm` command line: ground-truth
//! generation, training, evaluation and the paper's benchmark tables. Nothing here runs in
//! the coordinator or the simulator: planning is `ntm-planning`, the network and its
//! checkpoints `ntm-network`, pictures `ntm-render`.
//!
//! # Layout
//! - [`dataset`]: ground-truth generation (Alg. 3), its on-disk format and reader.
//! - [`train`]: the training loop (losses, AdamW, validation, resumable checkpoints).
//! - [`eval`]: a model on a test split: metrics of the raw and refined outputs, the gate
//!   recounted independently.
//! - [`bench`](mod@bench): `ntm bench`, the paper's experiment tables regenerated (Tables 3 to 7, plots).
//! - `src/bin/ntm/`: the `ntm` binary: `main.rs` parses arguments and dispatches;
//!   `scene.rs`, `generate.rs`, `model.rs` and `bench.rs` hold the subcommands.

pub mod bench;
pub mod dataset;
pub mod eval;
pub mod train;
