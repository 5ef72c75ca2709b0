use ntm_common::Scene;
use ntm_common::grid_sdf::{GridSdf, SCENE_GRID_MARGIN_NU};
use ntm_planning::grid::OccupancyGrid;
use ntm_planning::maps::{MapSpec, MapsError, SceneMaps, exact_sdf};

#[test]
fn the_maps_cover_the_flyable_volume_with_the_documented_margins() {
    let scene = Scene::builtin("building_forest").expect("scene");
    let spec = MapSpec { grid_sdf_nu: 1.0 / 16.0, search_cell_nu: 1.0 / 8.0, safety_distance_nu: 0.02 };
    let maps = SceneMaps::build(&scene, &spec).expect("maps");
    // The grid SDF reaches SCENE_GRID_MARGIN_NU beyond the flyable volume on every side.
    let grid = maps.grid_sdf.region();
    for axis in 0..3 {
        assert!(grid.min[axis] <= scene.bounds.min[axis] - SCENE_GRID_MARGIN_NU + 1e-6, "axis {axis}");
        assert!(grid.max[axis] >= scene.bounds.max[axis] + SCENE_GRID_MARGIN_NU - 1e-6, "axis {axis}");
    }
    assert_eq!(maps.grid_sdf.spacing_nu(), spec.grid_sdf_nu);
    // The occupancy grid is the one built by hand with the documented margin.
    let by_hand = OccupancyGrid::from_sdf(
        &maps.exact,
        &scene.bounds,
        spec.search_cell_nu,
        OccupancyGrid::margin_for(spec.safety_distance_nu, spec.search_cell_nu),
    )
    .expect("occupancy");
    let free = |g: &OccupancyGrid| (0..g.len() as u32).filter(|&c| g.is_free(c)).collect::<Vec<_>>();
    assert_eq!(free(&maps.occupancy), free(&by_hand));
    assert!(!free(&maps.occupancy).is_empty());
}

#[test]
fn a_grid_of_another_spacing_is_refused() {
    let scene = Scene::builtin("building_forest").expect("scene");
    let spec = MapSpec { grid_sdf_nu: 1.0 / 16.0, search_cell_nu: 1.0 / 8.0, safety_distance_nu: 0.02 };
    let exact = exact_sdf(&scene).expect("sdf");
    let coarse = GridSdf::for_scene(&exact, &scene.bounds, 1.0 / 8.0).expect("grid");
    let err = SceneMaps::build_reusing(&scene, &spec, coarse).expect_err("another spacing");
    assert!(matches!(err, MapsError::GridSpacing { .. }), "{err:?}");
    let fitting = GridSdf::for_scene(&exact, &scene.bounds, spec.grid_sdf_nu).expect("grid");
    let maps = SceneMaps::build_reusing(&scene, &spec, fitting.clone()).expect("maps");
    assert_eq!(maps.grid_sdf, fitting);
}
