use ntm_common::frame::{Bounds, Vector};
use ntm_common::grid_sdf::{GridError, GridSdf};
use ntm_common::{ExactSdf, Point, Scene};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::fixtures::cube;

fn random_in(b: &Bounds, rng: &mut ChaCha8Rng) -> Point {
    Point::new(rng.gen_range(b.min.x..b.max.x), rng.gen_range(b.min.y..b.max.y), rng.gen_range(b.min.z..b.max.z))
}

#[test]
fn error_against_the_exact_sdf_stays_within_the_proven_bound() {
    let s = Scene::builtin("building_forest").expect("scene");
    let exact = ExactSdf::new(&s.mesh).expect("sdf");
    let region = Bounds::new(Point::new(-0.5, -0.5, 0.0), Point::new(0.2, 0.2, 0.6));
    let grid = GridSdf::build(&exact, &region, 1.0 / 40.0).expect("grid");
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut worst = 0.0f32;
    for _ in 0..4000 {
        let p = random_in(&region, &mut rng);
        worst = worst.max((grid.distance(&p) - exact.distance(&p)).abs());
    }
    assert!(worst <= grid.error_bound_nu() + 1e-5, "worst {worst} > bound {}", grid.error_bound_nu());
    // The bound is not vacuous here: edges and corners make the error of order h.
    assert!(worst > 0.05 * grid.spacing_nu(), "worst {worst}: the sample misses the hard places");
}

#[test]
fn interpolation_reproduces_samples_and_is_exact_where_the_sdf_is_linear() {
    // Near the middle of a big cube's top face the SDF is z - 1: trilinear is exact there.
    let exact = ExactSdf::new(&cube(0.0, 0.0, 0.0, 1.0, 1)).expect("cube");
    let region = Bounds::new(Point::new(-0.3, -0.3, 0.5), Point::new(0.3, 0.3, 1.5));
    let grid = GridSdf::build(&exact, &region, 0.1).expect("grid");
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    for _ in 0..200 {
        let p = random_in(&region, &mut rng);
        let (d, g) = grid.distance_and_gradient(&p);
        if p.z > 1.0 {
            assert!((d - (p.z - 1.0)).abs() < 1e-5, "{p:?}: {d}");
            assert!((g - Vector::z()).norm() < 1e-4, "{p:?}: {g:?}");
        }
    }
    // A sample point returns its sample.
    let p = Point::new(-0.3, -0.3, 0.5);
    assert_eq!(grid.distance(&p), exact.distance(&p));
}

#[test]
fn gradient_is_the_derivative_of_the_interpolant() {
    let s = Scene::builtin("stonehenge").expect("scene");
    let exact = ExactSdf::new(&s.mesh).expect("sdf");
    let region = Bounds::new(Point::new(0.2, -0.4, 0.0), Point::new(0.8, 0.4, 0.4));
    let grid = GridSdf::build(&exact, &region, 0.05).expect("grid");
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let eps = 1e-3f32;
    for _ in 0..300 {
        let p = random_in(&region.shrunk(0.01), &mut rng);
        // Central differences are exact for a trilinear function unless they cross a cell face.
        let cell = |x: f32, o: f32| ((x - o) / grid.spacing_nu()).floor();
        let crosses = (0..3).any(|a| cell(p[a] - eps, region.min[a]) != cell(p[a] + eps, region.min[a]));
        if crosses {
            continue;
        }
        let (_, g) = grid.distance_and_gradient(&p);
        for a in 0..3 {
            let mut hi = p;
            let mut lo = p;
            hi[a] += eps;
            lo[a] -= eps;
            let fd = (grid.distance(&hi) - grid.distance(&lo)) / (2.0 * eps);
            assert!((fd - g[a]).abs() < 2e-2, "{p:?} axis {a}: fd {fd} vs {}", g[a]);
        }
    }
}

#[test]
fn outside_the_region_it_extends_by_the_distance_to_it() {
    let exact = ExactSdf::new(&cube(0.0, 0.0, 0.0, 0.5, 1)).expect("cube");
    let region = Bounds::new(Point::new(-1.0, -1.0, -1.0), Point::new(1.0, 1.0, 1.0));
    let grid = GridSdf::build(&exact, &region, 0.25).expect("grid");
    let (inside, _) = grid.distance_and_gradient(&Point::new(0.0, 0.0, 1.0));
    let (outside, g) = grid.distance_and_gradient(&Point::new(0.0, 0.0, 3.0));
    assert!((outside - (inside + 2.0)).abs() < 1e-6);
    assert!((g.z - 1.0).abs() < 1e-6);
}

#[test]
fn refuses_bad_grids() {
    let exact = ExactSdf::new(&cube(0.0, 0.0, 0.0, 0.5, 1)).expect("cube");
    let region = Bounds::new(Point::new(-1.0, -1.0, -1.0), Point::new(1.0, 1.0, 1.0));
    for spacing in [0.0, -0.1, f32::NAN, f32::INFINITY] {
        assert!(matches!(GridSdf::build(&exact, &region, spacing), Err(GridError::Invalid { .. })), "{spacing}");
    }
    assert!(matches!(GridSdf::build(&exact, &region, 1e-4), Err(GridError::TooLarge { .. })));
    let empty = Bounds::new(Point::new(0.0, 0.0, 0.0), Point::new(0.0, 1.0, 1.0));
    assert!(matches!(GridSdf::build(&exact, &empty, 0.1), Err(GridError::Invalid { .. })));
}

/// The interpolant is the trilinear one of the samples (`x` fastest, then `y`, then `z`),
/// to the bit: each `x` face bilinear in `y` then `z`, then along `x`.
#[test]
fn the_interpolant_is_the_trilinear_one_of_its_samples() {
    let s = Scene::builtin("ice_forest").expect("scene");
    let exact = ExactSdf::new(&s.mesh).expect("sdf");
    let region = Bounds::new(Point::new(-0.6, -0.2, 0.0), Point::new(0.1, 0.5, 0.5));
    let grid = GridSdf::build(&exact, &region, 0.03).expect("grid");
    let ([nx, ny, nz], h, o, v) = (grid.dims(), grid.spacing_nu(), grid.region().min, grid.samples());
    let at = |i: usize, j: usize, k: usize| v[i + nx * (j + ny * k)];
    let lerp = |a: f32, b: f32, t: f32| a + (b - a) * t;
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let mut points: Vec<Point> = (0..2000).map(|_| random_in(&grid.region(), &mut rng)).collect();
    points.extend([grid.region().min, grid.region().max]);
    for p in points {
        let cell = |a: usize, n: usize| {
            let s = (p[a] - o[a]) / h;
            let c = (s.floor().max(0.0) as usize).min(n - 2);
            (c, (s - c as f32).clamp(0.0, 1.0))
        };
        let ((i, ux), (j, uy), (k, uz)) = (cell(0, nx), cell(1, ny), cell(2, nz));
        let face =
            |i: usize| lerp(lerp(at(i, j, k), at(i, j + 1, k), uy), lerp(at(i, j, k + 1), at(i, j + 1, k + 1), uy), uz);
        let want = lerp(face(i), face(i + 1), ux);
        assert_eq!(grid.distance(&p), want, "{p:?}");
        assert_eq!(grid.distance_and_gradient(&p).0, want, "{p:?}");
    }
}
