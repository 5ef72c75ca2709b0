//! Planning without the network: the maps a scene's searches and optimizer share, the
//! searches (A*, prioritized space-time A*, ECBS) and the trajectory optimizer (Alg. 2).
//! The coordinator plans with this crate alone when no model is loaded; the dataset
//! generator (Alg. 3) and the network's refinement step use the same code.
//!
//! # Layout
//! - [`maps`]: [`SceneMaps`] (exact SDF, grid SDF, occupancy grid) built with one set of
//!   margins.
//! - [`grid`]: the occupancy grid every search runs on (SDF with a safety margin).
//! - [`search`]: A* with shortcutting, prioritized space-time A*, ECBS.
//! - [`optimizer`]: the trajectory optimizer (Alg. 2): `refine` / `refine_batch`.

pub mod grid;
pub mod maps;
pub mod optimizer;
pub mod search;

pub use maps::{MapSpec, MapsError, SceneMaps};
