//! Simulated drone agents for ntm: each publishes its intent over Zenoh, flies the plan it
//! receives and checks collisions in its own world model.
//!
//! # Layout
//! Nothing here yet: the simulator is built by its own issue ("The distributed system").
//! The crate exists now so that the workspace has its final shape and the dependency
//! direction (`common` ← `agent-sim` ← `tests`) is checked from the start.
