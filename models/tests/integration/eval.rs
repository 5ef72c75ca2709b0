use ntm_common::metrics::Thresholds;
use ntm_common::{Bounds, ExactSdf, Fleet, Point, Scene, Trajectory};
use ntm_models::eval::sampled_collisions;

fn line(a: [f32; 3], b: [f32; 3]) -> Trajectory {
    Trajectory::line(Point::from(a), Point::from(b), 8, 8.0).expect("line")
}

fn scene() -> (Scene, ExactSdf) {
    let scene = Scene::builtin("building_forest").expect("scene");
    let exact = ExactSdf::new(&scene.mesh).expect("sdf");
    (scene, exact)
}

/// A height where the scene is free everywhere (above its tallest obstacle).
fn open_sky(exact: &ExactSdf, bounds: &Bounds, th: &Thresholds) -> f32 {
    let z = bounds.max.z - 2.0 * th.safety_distance_nu;
    for x in 0..=20 {
        for y in 0..=20 {
            let p = Point::new(
                bounds.min.x + (bounds.max.x - bounds.min.x) * x as f32 / 20.0,
                bounds.min.y + (bounds.max.y - bounds.min.y) * y as f32 / 20.0,
                z,
            );
            assert!(exact.distance(&p) > th.safety_distance_nu, "the sky is free at {p:?}");
        }
    }
    z
}

#[test]
fn the_recount_finds_crossings_and_obstacles_and_nothing_else() {
    let (scene, exact) = scene();
    let (b, th) = (scene.bounds, Thresholds::default());
    let z = open_sky(&exact, &b, &th);
    let (x0, x1, y0, y1) = (b.min.x + 0.2, b.max.x - 0.2, b.min.y + 0.2, b.max.y - 0.2);
    let (xm, ym) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    // Two agents crossing at the centre at the same instant, and a third far away.
    let crossing = Fleet {
        trajectories: vec![
            line([x0, ym, z], [x1, ym, z]),
            line([xm, y0, z], [xm, y1, z]),
            line([x0, y0, z], [x0, y0 + 0.3, z]),
        ],
    };
    assert_eq!(sampled_collisions(&crossing, &[0, 1, 2], &exact, &b, &th, 64), 2);
    // Not listed, not counted: the gate's failures are not recounted.
    assert_eq!(sampled_collisions(&crossing, &[0, 2], &exact, &b, &th, 64), 0);
    // The same paths a half-duration apart in time do not meet.
    let late = Trajectory::from_arrays(
        &line([xm, y0, z], [xm, y1, z]).to_arrays().iter().map(|r| [r[0] + 4.0, r[1], r[2], r[3]]).collect::<Vec<_>>(),
    )
    .expect("late");
    let apart = Fleet { trajectories: vec![line([x0, ym, z], [x1, ym, z]), late] };
    assert_eq!(sampled_collisions(&apart, &[0, 1], &exact, &b, &th, 64), 0);
    // Down through an obstacle: an environment collision.
    let inside = (0..=40 * 40)
        .map(|k| {
            Point::new(
                b.min.x + (x1 - b.min.x) * (k % 41) as f32 / 40.0,
                b.min.y + (y1 - b.min.y) * (k / 41) as f32 / 40.0,
                b.min.z + 0.05,
            )
        })
        .find(|p| exact.distance(p) < 0.0)
        .expect("an obstacle near the ground");
    let diving = Fleet { trajectories: vec![line([inside.x, inside.y, z], [inside.x, inside.y, inside.z])] };
    assert_eq!(sampled_collisions(&diving, &[0], &exact, &b, &th, 64), 1);
    let max = b.max;
    // Out of the flyable volume.
    let leaving = Fleet { trajectories: vec![line([x0, ym, z], [x0, ym, max.z + 0.2])] };
    assert_eq!(sampled_collisions(&leaving, &[0], &exact, &b, &th, 64), 1);
}
