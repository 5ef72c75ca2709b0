use ntm_common::scene::BUILTIN_SCENES;
use ntm_common::sdf::TopologyError;
use ntm_common::{ExactSdf, Point, Scene};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::fixtures::cube;
use crate::reference;

#[test]
fn cube_known_answers() {
    let sdf = ExactSdf::new(&cube(0.0, 0.0, 0.0, 0.5, 3)).expect("cube");
    let cases = [
        ([0.0, 0.0, 0.0], -0.5),
        ([0.4, 0.0, 0.0], -0.1),
        ([0.0, 0.0, 2.0], 1.5),
        ([1.5, 1.5, 0.0], 2.0f32.sqrt()),
        ([1.5, 1.5, 1.5], 3.0f32.sqrt()),
        ([0.5, 0.2, -0.1], 0.0),
        ([-0.7, 0.1, 0.2], 0.2),
    ];
    for (p, want) in cases {
        let got = sdf.distance(&Point::from(p));
        assert!((got - want).abs() < 1e-6, "{p:?}: {got} vs {want}");
    }
}

#[test]
fn agrees_with_an_independent_brute_force_sdf_on_every_builtin_scene() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for name in BUILTIN_SCENES {
        let s = Scene::builtin(name).expect("scene");
        let sdf = ExactSdf::new(&s.mesh).expect("sdf");
        let (lo, hi) = (s.bounds.min, s.bounds.max);
        let mut points: Vec<Point> = (0..150)
            .map(|_| Point::new(rng.gen_range(lo.x..hi.x), rng.gen_range(lo.y..hi.y), rng.gen_range(lo.z..hi.z)))
            .collect();
        // Random points rarely fall inside: add points near and inside obstacles.
        points.extend(s.mesh.triangles.iter().step_by(s.mesh.triangles.len() / 150).map(|t| {
            let c =
                t.iter().fold(Point::origin(), |acc, &i| acc + Point::from(s.mesh.vertices[i as usize]).coords / 3.0);
            c + nalgebra::Vector3::new(
                rng.gen_range(-0.03..0.03),
                rng.gen_range(-0.03..0.03),
                rng.gen_range(-0.03..0.03),
            )
        }));
        let batch = sdf.distance_batch(&points);
        let mut inside = 0;
        for (p, got) in points.iter().zip(batch) {
            assert_eq!(got, sdf.distance(p), "batch and single queries agree");
            let want = reference::signed_distance([p.x, p.y, p.z].map(f64::from), &s.mesh.vertices, &s.mesh.triangles);
            assert!((f64::from(got) - want).abs() < 1e-5, "{name} at {p:?}: parry {got} vs reference {want}");
            inside += usize::from(want < 0.0);
        }
        assert!(inside > 10, "{name}: the sample must test the inside too ({inside} inside)");
    }
}

#[test]
fn refuses_meshes_without_a_closed_surface() {
    let mut open = cube(0.0, 0.0, 0.0, 0.5, 1);
    open.triangles.pop();
    assert!(matches!(ExactSdf::new(&open), Err(TopologyError::NotClosed { boundary_edges: 3 })));
    let empty = ntm_common::scene::TriangleMesh::default();
    assert_eq!(ExactSdf::new(&empty).err(), Some(TopologyError::Empty));
    let mut bad_index = cube(0.0, 0.0, 0.0, 0.5, 1);
    bad_index.triangles[0][1] = 99;
    assert!(matches!(ExactSdf::new(&bad_index), Err(TopologyError::IndexOutOfRange { index: 99, .. })));
    let mut doubled = cube(0.0, 0.0, 0.0, 0.5, 1);
    let again = doubled.triangles.clone();
    doubled.triangles.extend(again);
    assert!(matches!(ExactSdf::new(&doubled), Err(TopologyError::NotManifold(_))));
}
