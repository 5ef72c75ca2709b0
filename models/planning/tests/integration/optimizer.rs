use ntm_common::grid_sdf::GridSdf;
use ntm_common::kinematics::{Limits, profile};
use ntm_common::{ExactSdf, Fleet, Point, Scene, Trajectory, Vector};
use ntm_planning::optimizer::{KinematicTerm, Optimizer, OptimizerConfig, OptimizerError};

struct Fixture {
    scene: Scene,
    exact: ExactSdf,
    grid: GridSdf,
}

fn world() -> Fixture {
    let scene = Scene::builtin("building_forest").expect("scene");
    let exact = ExactSdf::new(&scene.mesh).expect("sdf");
    let grid = GridSdf::for_scene(&exact, &scene.bounds, 1.0 / 40.0).expect("grid");
    Fixture { scene, exact, grid }
}

fn line(a: [f32; 3], b: [f32; 3]) -> Trajectory {
    Trajectory::line(Point::from(a), Point::from(b), 32, 32.0).expect("line")
}

/// Checks `opt`'s gradient at `p` (on `times_s`, entering at `entry`) against central
/// differences at interior waypoints; returns how many coordinates were compared.
fn check_gradient(opt: &Optimizer<'_>, p: &[Vec<Vector>], times_s: &[f32], entry: &[Vector]) -> usize {
    let lg = opt.loss_and_gradient(p, times_s, entry);
    assert!(lg.active > 0 && lg.loss > 0.0, "the fixture violates constraints");
    let eps = 1e-3f32;
    let mut checked = 0;
    let last = p[0].len() - 1;
    for i in 0..p.len() {
        for j in (1..last).step_by(3) {
            for axis in 0..3 {
                let fd = |eps: f32| {
                    let mut hi = p.to_vec();
                    let mut lo = p.to_vec();
                    hi[i][j][axis] += eps;
                    lo[i][j][axis] -= eps;
                    (opt.loss_and_gradient(&hi, times_s, entry).loss - opt.loss_and_gradient(&lo, times_s, entry).loss)
                        / (2.0 * eps)
                };
                let (coarse, fine) = (fd(eps), fd(eps / 2.0));
                // The grid SDF's gradient jumps across cell faces (and a hinge at its
                // knee): skip where the two differences disagree.
                if (coarse - fine).abs() > 0.02 * fine.abs().max(1.0) {
                    continue;
                }
                let g = lg.gradient[i][j][axis];
                assert!(
                    (fine - g).abs() <= 0.02 * g.abs().max(1.0),
                    "agent {i} waypoint {j} axis {axis}: fd {fine} vs {g}"
                );
                checked += 1;
            }
        }
    }
    checked
}

fn positions(trajectories: &[Trajectory]) -> Vec<Vec<Vector>> {
    trajectories.iter().map(|t| t.waypoints().iter().map(|w| w.position.coords).collect()).collect()
}

fn times(t: &Trajectory) -> Vec<f32> {
    t.waypoints().iter().map(|w| w.t_s).collect()
}

#[test]
fn the_gradient_is_the_derivative_of_the_loss() {
    let w = world();
    let opt = Optimizer::new(&w.grid, &w.exact, w.scene.bounds, OptimizerConfig::default());
    // Two agents that cross, low enough to graze buildings.
    let agents = [
        line([-0.6037, 0.0213, 0.1517], [0.5971, 0.0037, 0.2029]),
        line([0.0071, -0.5983, 0.2011], [0.0119, 0.6047, 0.1483]),
    ];
    let checked = check_gradient(&opt, &positions(&agents), &times(&agents[0]), &[Vector::zeros(); 2]);
    assert!(checked > 60);
}

/// Limits that a 32-segment line over 3.2 s (0.1 s segments) of about 1 nu breaks at
/// its ends and on a zig-zag.
fn tight_limits() -> Limits {
    Limits { max_speed_nu_per_s: 1.0, max_acceleration_nu_per_s2: 2.0, max_corner_cut_nu: 0.002 }
}

/// A fast line above the roofs (0.1 s segments) with a zig-zag in its middle.
fn zig_zag() -> Trajectory {
    let fast = Trajectory::line(Point::new(-0.5, 0.2, 0.9), Point::new(0.5, -0.1, 0.9), 32, 3.2).expect("line");
    let rows: Vec<[f32; 4]> = fast
        .to_arrays()
        .into_iter()
        .enumerate()
        .map(|(j, mut r)| {
            if (10..20).contains(&j) {
                r[3] += if j % 2 == 0 { 0.01 } else { -0.01 };
            }
            r
        })
        .collect();
    Trajectory::from_arrays(&rows).expect("rows")
}

#[test]
fn the_kinematic_terms_gradient_is_its_derivative() {
    let w = world();
    let cfg =
        OptimizerConfig { kinematics: Some(KinematicTerm::for_limits(tight_limits())), ..OptimizerConfig::default() };
    let opt = Optimizer::new(&w.grid, &w.exact, w.scene.bounds, cfg);
    let agents =
        [zig_zag(), Trajectory::line(Point::new(-0.5, -0.5, 0.9), Point::new(0.5, -0.4, 0.9), 32, 3.2).expect("line")];
    let entry = [Vector::new(0.3, 0.0, 0.0), Vector::zeros()];
    let checked = check_gradient(&opt, &positions(&agents), &times(&agents[0]), &entry);
    assert!(checked > 40, "{checked}");
}

#[test]
fn refinement_with_the_kinematic_term_keeps_the_limits_and_the_ends() {
    let w = world();
    let term = KinematicTerm::for_limits(tight_limits());
    let cfg = OptimizerConfig { kinematics: Some(term), ..OptimizerConfig::refinement(Default::default()) };
    let opt = Optimizer::new(&w.grid, &w.exact, w.scene.bounds, cfg);
    let fleet = Fleet { trajectories: vec![zig_zag()] };
    // Already flying its first segment's velocity (the kinematic term keeps that segment).
    let entry = [ntm_common::kinematics::segment_velocities_nu_per_s(&fleet.trajectories[0])[0]];
    assert!(!term.limits.admits(&profile(&fleet.trajectories[0], entry[0])), "the fixture breaks the limits");
    let out = opt.refine_from(&fleet, &[true], &entry, 500, None).expect("refine");
    let got = profile(&out.fleet.trajectories[0], entry[0]);
    assert!(term.limits.admits(&got), "after {} steps: {got:?}", out.steps);
    assert!(out.steps < 500 && out.check.all_valid(), "stops once the limits and the checks hold");
    let (a, b) = (&fleet.trajectories[0], &out.fleet.trajectories[0]);
    assert_eq!((a.first(), a.last()), (b.first(), b.last()), "the ends are fixed");
    // Without the term the same refinement stops at once: nothing collides.
    let plain = Optimizer::new(&w.grid, &w.exact, w.scene.bounds, OptimizerConfig::refinement(Default::default()));
    assert_eq!(plain.refine_from(&fleet, &[true], &entry, 500, None).expect("refine").steps, 0);
    assert_eq!(
        opt.refine_from(&fleet, &[true], &[], 10, None).err(),
        Some(OptimizerError::Entries { given: 0, agents: 1 })
    );
}

#[test]
fn refinement_separates_crossing_agents_and_clears_obstacles() {
    let w = world();
    let opt = Optimizer::new(&w.grid, &w.exact, w.scene.bounds, OptimizerConfig::default());
    // Above the roofs two agents meet head-on in the middle; low down a third flies through buildings.
    let fleet = Fleet {
        trajectories: vec![
            line([-0.5, 0.0, 0.9], [0.5, 0.0, 0.9]),
            line([0.0, -0.5, 0.9], [0.0, 0.5, 0.9]),
            line([-0.95, -0.594, 0.06], [0.95, -0.594, 0.06]),
        ],
    };
    let before = opt.check(&fleet);
    assert!(!before.all_valid() && before.inter[0] && before.inter[1] && before.env[2], "{before:?}");
    let out = opt.refine(&fleet, 1500).expect("refine");
    assert!(out.check.all_valid(), "after {} steps: {:?}", out.steps, out.check);
    for (a, b) in fleet.trajectories.iter().zip(&out.fleet.trajectories) {
        assert_eq!(a.first(), b.first(), "the first waypoint is fixed");
        assert_eq!(a.last(), b.last(), "the goal is fixed");
        assert!(a.waypoints().iter().zip(b.waypoints()).all(|(x, y)| x.t_s == y.t_s), "times are kept");
    }
    // The batch API gives the same results as one by one.
    let batch = opt.refine_batch(&[fleet.clone(), fleet.clone()], 1500);
    assert_eq!(batch[0].as_ref().expect("ok"), &out);
    assert_eq!(batch[1].as_ref().expect("ok"), &out);
}

#[test]
fn zero_steps_is_the_safety_gate_alone_and_bad_fleets_are_refused() {
    let w = world();
    let opt = Optimizer::new(&w.grid, &w.exact, w.scene.bounds, OptimizerConfig::default());
    let fleet =
        Fleet { trajectories: vec![line([-0.5, 0.0, 0.9], [0.5, 0.0, 0.9]), line([0.0, -0.5, 0.9], [0.0, 0.5, 0.9])] };
    let out = opt.refine(&fleet, 0).expect("gate");
    assert_eq!((out.steps, &out.fleet), (0, &fleet));
    assert_eq!(out.check.inter, vec![true, true]);
    assert_eq!(opt.refine(&Fleet::default(), 10).err(), Some(OptimizerError::Empty));
    let uneven = Fleet {
        trajectories: vec![fleet.trajectories[0].clone(), fleet.trajectories[1].resampled(16).expect("resample")],
    };
    assert_eq!(opt.refine(&uneven, 10).err(), Some(OptimizerError::TimeGridsDiffer { agent: 1 }));
}
