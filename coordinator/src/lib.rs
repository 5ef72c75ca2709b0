//! The ntm coordinator: collects a fleet's 4D trajectories over Zenoh, de-conflicts and
//! refines them, and publishes corrected plans.
//!
//! # Layout
//! Nothing here yet: the coordinator is built by its own issue ("The distributed system").
//! The crate exists now so that the workspace has its final shape and the dependency
//! direction (`common` ← `models` ← `coordinator`) is checked from the start.
