//! The maps of a scene that planning shares: its exact signed distance (the checks), its
//! grid SDF (the optimizer's gradients, the network's context) and its occupancy grid
//! (every search), built in one place so that every tool uses the same margins.

use ntm_common::grid_sdf::{GridError, GridSdf};
use ntm_common::sdf::TopologyError;
use ntm_common::{ExactSdf, Scene};

use crate::grid::{GridBuildError, OccupancyGrid};

/// Spacing of the grid SDF every tool builds (nu); the bundled networks read their context
/// at this spacing too.
pub const GRID_SDF_NU: f32 = 1.0 / 64.0;

/// Edge of an occupancy (search) cell (nu).
pub const SEARCH_CELL_NU: f32 = 1.0 / 32.0;

/// Why a scene's maps cannot be built.
#[derive(Debug, thiserror::Error)]
pub enum MapsError {
    /// The mesh has no triangles, or a triangle names a vertex it lacks.
    #[error("the scene has no signed distance")]
    Topology(#[source] TopologyError),
    /// The grid SDF's spacing or extent is invalid.
    #[error("the scene's grid SDF cannot be built")]
    GridSdf(#[source] GridError),
    /// The occupancy grid's cell size or extent is invalid.
    #[error("the scene's occupancy grid cannot be built")]
    Occupancy(#[source] GridBuildError),
    /// A grid SDF handed in was sampled at another spacing than the one asked for.
    #[error("a grid SDF of spacing {given_nu} nu was given where {wanted_nu} nu is needed")]
    GridSpacing {
        /// The given grid's spacing (nu).
        given_nu: f32,
        /// The spacing [`MapSpec::grid_sdf_nu`] asks for (nu).
        wanted_nu: f32,
    },
}

/// How fine the maps are and what clearance the search keeps.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MapSpec {
    /// Spacing of the grid SDF (nu).
    pub grid_sdf_nu: f32,
    /// Edge of an occupancy cell (nu).
    pub search_cell_nu: f32,
    /// The distance to obstacles that straight moves between free neighbouring cells keep
    /// (nu): the occupancy margin is [`OccupancyGrid::margin_for`] of it.
    pub safety_distance_nu: f32,
}

impl MapSpec {
    /// The default spacings ([`GRID_SDF_NU`], [`SEARCH_CELL_NU`]) for a safety distance.
    pub fn with_safety(safety_distance_nu: f32) -> Self {
        Self { grid_sdf_nu: GRID_SDF_NU, search_cell_nu: SEARCH_CELL_NU, safety_distance_nu }
    }
}

/// A scene's exact SDF, grid SDF and occupancy grid.
#[derive(Debug)]
pub struct SceneMaps {
    /// The exact signed distance: every safety check.
    pub exact: ExactSdf,
    /// The grid SDF over the flyable volume grown by
    /// [`ntm_common::grid_sdf::SCENE_GRID_MARGIN_NU`]: gradients and context.
    pub grid_sdf: GridSdf,
    /// Free cells over the flyable volume: every search.
    pub occupancy: OccupancyGrid,
}

impl SceneMaps {
    /// Builds the three maps of `scene` (the grid and the occupancy in parallel passes).
    pub fn build(scene: &Scene, spec: &MapSpec) -> Result<Self, MapsError> {
        let exact = exact_sdf(scene)?;
        let grid_sdf = grid_sdf(scene, spec, &exact)?;
        Self::assemble(scene, spec, exact, grid_sdf)
    }

    /// [`Self::build`] with a grid SDF already built for `scene` (a loaded model's), which
    /// must have the spacing `spec` asks for.
    pub fn build_reusing(scene: &Scene, spec: &MapSpec, grid_sdf: GridSdf) -> Result<Self, MapsError> {
        if grid_sdf.spacing_nu() != spec.grid_sdf_nu {
            return Err(MapsError::GridSpacing { given_nu: grid_sdf.spacing_nu(), wanted_nu: spec.grid_sdf_nu });
        }
        Self::assemble(scene, spec, exact_sdf(scene)?, grid_sdf)
    }

    fn assemble(scene: &Scene, spec: &MapSpec, exact: ExactSdf, grid_sdf: GridSdf) -> Result<Self, MapsError> {
        let occupancy = occupancy_grid(scene, spec, &exact)?;
        Ok(Self { exact, grid_sdf, occupancy })
    }
}

/// The grid SDF of `scene` at `spec`'s spacing, from its exact SDF.
pub fn grid_sdf(scene: &Scene, spec: &MapSpec, exact: &ExactSdf) -> Result<GridSdf, MapsError> {
    GridSdf::for_scene(exact, &scene.bounds, spec.grid_sdf_nu).map_err(MapsError::GridSdf)
}

/// The occupancy grid of `scene` at `spec`'s cell size and margin, from its exact SDF.
pub fn occupancy_grid(scene: &Scene, spec: &MapSpec, exact: &ExactSdf) -> Result<OccupancyGrid, MapsError> {
    let margin_nu = OccupancyGrid::margin_for(spec.safety_distance_nu, spec.search_cell_nu);
    OccupancyGrid::from_sdf(exact, &scene.bounds, spec.search_cell_nu, margin_nu).map_err(MapsError::Occupancy)
}

/// The exact SDF of `scene`'s mesh.
pub fn exact_sdf(scene: &Scene) -> Result<ExactSdf, MapsError> {
    ExactSdf::new(&scene.mesh).map_err(MapsError::Topology)
}
