use ntm_common::scene::{BUILTIN_SCENES, TriangleMesh};
use ntm_common::sdf::{SignSource, TopologyError};
use ntm_common::winding::WindingNumber;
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
fn refuses_only_meshes_without_triangles_or_with_bad_indices() {
    let empty = ntm_common::scene::TriangleMesh::default();
    assert_eq!(ExactSdf::new(&empty).err(), Some(TopologyError::Empty));
    let mut bad_index = cube(0.0, 0.0, 0.0, 0.5, 1);
    bad_index.triangles[0][1] = 99;
    assert!(matches!(ExactSdf::new(&bad_index), Err(TopologyError::IndexOutOfRange { index: 99, .. })));
    let mut open = cube(0.0, 0.0, 0.0, 0.5, 1);
    open.triangles.pop();
    assert_eq!(ExactSdf::new(&open).expect("an open mesh has a sign").sign_source(), SignSource::WindingNumber);
    let closed = ExactSdf::new(&cube(0.0, 0.0, 0.0, 0.5, 1)).expect("cube");
    assert_eq!(closed.sign_source(), SignSource::PseudoNormal);
}

/// The hierarchical winding number against the brute-force sum of solid angles, on meshes
/// open, overlapping and wound both ways, at points near and far.
#[test]
fn the_hierarchical_winding_number_matches_the_brute_force_sum() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut worst = 0.0f64;
    for (name, mesh) in robustness_meshes() {
        let fast = WindingNumber::new(&mesh.vertices, &mesh.triangles);
        for _ in 0..400 {
            let p = [0, 1, 2].map(|_| rng.gen_range(-1.5f32..1.5));
            let want = reference::winding_number(p.map(f64::from), &mesh.vertices, &mesh.triangles);
            let got = fast.at(p);
            worst = worst.max((got - want).abs());
            assert!((got - want).abs() < 0.01, "{name} at {p:?}: {got} vs brute force {want}");
        }
    }
    eprintln!("largest |hierarchical - brute force|: {worst:.2e}");
}

/// Inside and outside without watertightness: every mesh's sign agrees with the brute-force
/// winding number (`|w| > 1/2`) and its magnitude with the nearest triangle's distance.
#[test]
fn open_overlapping_and_misoriented_meshes_get_signs_and_distances() {
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    for (name, mesh) in robustness_meshes() {
        let sdf = ExactSdf::new(&mesh).unwrap_or_else(|e| panic!("{name}: {e}"));
        let mut inside = 0;
        for _ in 0..300 {
            let p = Point::new(rng.gen_range(-1.2..1.2), rng.gen_range(-1.2..1.2), rng.gen_range(-1.2..1.2));
            let w = reference::winding_number([p.x, p.y, p.z].map(f64::from), &mesh.vertices, &mesh.triangles);
            let d = reference::unsigned_distance([p.x, p.y, p.z].map(f64::from), &mesh.vertices, &mesh.triangles);
            let got = sdf.distance(&p);
            assert!((f64::from(got.abs()) - d).abs() < 1e-5, "{name} at {p:?}: |{got}| vs {d}");
            // Near |w| = 1/2 (beside a hole) the two sums may round either way.
            if (w.abs() - 0.5).abs() > 0.05 {
                assert_eq!(got < 0.0, w.abs() > 0.5, "{name} at {p:?}: sdf {got}, winding {w}");
            }
            inside += usize::from(got < 0.0);
        }
        let expect_inside = name != "single-sided wall";
        assert_eq!(inside > 0, expect_inside, "{name}: {inside} of 300 inside");
    }
    // Known answers: the centre of a box without its top is inside (w = 5/6), the overlap of
    // two boxes is inside (w = 2), a point in box A beside box B's face inside A is inside.
    let meshes: std::collections::BTreeMap<_, _> = robustness_meshes().into_iter().collect();
    let at = |name: &str, p: [f32; 3]| ExactSdf::new(&meshes[name]).expect("sdf").distance(&Point::from(p));
    assert!((at("box without its top", [0.0, 0.0, 0.0]) + 0.5).abs() < 1e-6);
    assert!(at("box without its top", [0.0, 0.0, 0.8]) > 0.0);
    assert!((at("two overlapping boxes", [0.0, 0.0, 0.0]) + 0.25).abs() < 1e-6);
    assert!((at("two overlapping boxes", [-0.3, 0.0, 0.0]) + 0.05).abs() < 1e-6, "inside A, beside B's face");
    assert!((at("single-sided wall", [0.3, 0.1, 0.2]) - 0.3).abs() < 1e-6);
    assert!((at("single-sided wall", [-0.3, 0.1, 0.2]) - 0.3).abs() < 1e-6);
    assert!(at("one box wound inside-out", [0.6, 0.0, 0.0]) < 0.0);
    assert!(at("one box wound inside-out", [-0.6, 0.0, 0.0]) < 0.0);
}

/// The meshes of the robustness tests, by name (nu, within [-1, 1]³).
fn robustness_meshes() -> Vec<(&'static str, TriangleMesh)> {
    let merged = |parts: &[TriangleMesh]| {
        let mut m = TriangleMesh::default();
        for p in parts {
            let base = m.vertices.len() as u32;
            m.vertices.extend(&p.vertices);
            m.triangles.extend(p.triangles.iter().map(|t| t.map(|i| i + base)));
        }
        m
    };
    // The box [-0.5, 0.5]³ without the triangles of its top face (normal +z).
    let mut no_top = cube(0.0, 0.0, 0.0, 0.5, 2);
    let v = no_top.vertices.clone();
    no_top.triangles.retain(|t| !t.iter().all(|&i| v[i as usize][2] > 0.49));
    let wall = TriangleMesh {
        vertices: vec![[0.0, -0.5, -0.5], [0.0, 0.5, -0.5], [0.0, 0.5, 0.5], [0.0, -0.5, 0.5]],
        triangles: vec![[0, 1, 2], [0, 2, 3]],
        obstacles: Vec::new(),
    };
    let mut inverted = cube(0.6, 0.0, 0.0, 0.3, 1);
    for t in &mut inverted.triangles {
        t.swap(1, 2);
    }
    vec![
        ("box without its top", no_top),
        ("two overlapping boxes", merged(&[cube(-0.25, 0.0, 0.0, 0.5, 2), cube(0.25, 0.0, 0.0, 0.5, 2)])),
        ("single-sided wall", wall),
        ("one box wound inside-out", merged(&[cube(-0.6, 0.0, 0.0, 0.3, 1), inverted])),
    ]
}
