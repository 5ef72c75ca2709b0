use ntm_common::grid_sdf::GridSdf;
use ntm_common::kinematics::{Limits, profile};
use ntm_common::metrics::{CheckMode, check_fleet_of};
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
    assert_eq!(out.check, opt.check(&out.fleet), "the refinement's own checks are the gate's");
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

/// Above the roofs agent 0 (movable) meets agent 1 (fixed) head-on; low down agents 2 and
/// 3 (fixed) fly through buildings and into each other: constraints no step of agent 0's
/// can change.
fn one_movable_among_broken_fixed_agents() -> (Fleet, [bool; 4]) {
    let fleet = Fleet {
        trajectories: vec![
            line([-0.5, 0.0, 0.9], [0.5, 0.0, 0.9]),
            line([0.5, 0.0, 0.9], [-0.5, 0.0, 0.9]),
            line([-0.95, -0.594, 0.06], [0.95, -0.594, 0.06]),
            line([0.95, -0.594, 0.06], [-0.95, -0.594, 0.06]),
        ],
    };
    (fleet, [true, false, false, false])
}

#[test]
fn the_movable_agents_terms_give_the_whole_losss_rows_and_nothing_else() {
    let w = world();
    let opt = Optimizer::new(&w.grid, &w.exact, w.scene.bounds, OptimizerConfig::default());
    let (fleet, movable) = one_movable_among_broken_fixed_agents();
    let (p, t) = (positions(&fleet.trajectories), times(&fleet.trajectories[0]));
    let entry = [Vector::zeros(); 4];
    let whole = opt.loss_and_gradient(&p, &t, &entry);
    let some = opt.loss_and_gradient_of(&p, &t, &entry, &movable);
    assert_eq!(some.gradient[0], whole.gradient[0], "the movable row, to the bit");
    assert!(whole.gradient[1..].iter().all(|row| row.iter().any(|g| g.norm() > 0.0)), "the fixture's fixed rows");
    assert!(some.gradient[1..].iter().flatten().all(|g| *g == Vector::zeros()), "fixed rows are zero");
    assert!(0 < some.active && some.active < whole.active, "{} of {}", some.active, whole.active);
    // What is left out does not depend on the movable agent: moving it changes both losses alike.
    let mut moved = p.clone();
    for q in &mut moved[0][1..31] {
        q.y += 0.03;
    }
    let (whole_moved, some_moved) =
        (opt.loss_and_gradient(&moved, &t, &entry), opt.loss_and_gradient_of(&moved, &t, &entry, &movable));
    let left_out = |w: f32, s: f32| w - s;
    let (before, after) = (left_out(whole.loss, some.loss), left_out(whole_moved.loss, some_moved.loss));
    assert!(before > 0.0 && (before - after).abs() <= 1e-4 * before, "{before} vs {after}");
    assert!(some_moved.loss != some.loss, "the fixture's move changes the movable terms");
}

#[test]
fn fixed_agents_the_steps_cannot_move_do_not_keep_a_refinement_going() {
    let w = world();
    let opt = Optimizer::new(&w.grid, &w.exact, w.scene.bounds, OptimizerConfig::refinement(Default::default()));
    let (fleet, movable) = one_movable_among_broken_fixed_agents();
    let out = opt.refine_some(&fleet, &movable, 1500).expect("refine");
    assert!(out.steps < 1500 && out.check.all_valid(), "after {} steps: {:?}", out.steps, out.check);
    assert_eq!(out.fleet.trajectories[1..], fleet.trajectories[1..], "fixed agents stay");
    let th = OptimizerConfig::refinement(Default::default()).thresholds;
    let own = check_fleet_of(&out.fleet, &movable, &w.exact, &w.scene.bounds, &th, CheckMode::Continuous);
    assert_eq!(out.check, own, "the refinement's checks are those of its movable agents");
    // Stopped at 0 steps, the same checks find agent 0's meeting with agent 1 (and only it).
    let gate = opt.refine_some(&fleet, &movable, 0).expect("gate");
    let own = check_fleet_of(&fleet, &movable, &w.exact, &w.scene.bounds, &th, CheckMode::Continuous);
    assert_eq!((gate.check.pairs.clone(), gate.check), (vec![(0, 1)], own));
    // The whole fleet's check still finds what the fixed agents do, and only that.
    let whole = opt.check(&out.fleet);
    assert!(whole.valid(0) && whole.valid(1) && whole.env[2] && whole.env[3], "{whole:?}");
    assert_eq!(whole.pairs, vec![(2, 3)]);
}
