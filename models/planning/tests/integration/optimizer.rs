use ntm_common::grid_sdf::GridSdf;
use ntm_common::{ExactSdf, Fleet, Point, Scene, Trajectory, Vector};
use ntm_planning::optimizer::{Optimizer, OptimizerConfig, OptimizerError};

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

#[test]
fn the_gradient_is_the_derivative_of_the_loss() {
    let w = world();
    let opt = Optimizer::new(&w.grid, &w.exact, w.scene.bounds, OptimizerConfig::default());
    // Two agents that cross, low enough to graze buildings.
    let p: Vec<Vec<Vector>> = [
        line([-0.6037, 0.0213, 0.1517], [0.5971, 0.0037, 0.2029]),
        line([0.0071, -0.5983, 0.2011], [0.0119, 0.6047, 0.1483]),
    ]
    .iter()
    .map(|t| t.waypoints().iter().map(|w| w.position.coords).collect())
    .collect();
    let lg = opt.loss_and_gradient(&p);
    assert!(lg.active > 0 && lg.loss > 0.0, "the fixture violates constraints");
    let eps = 1e-3f32;
    let mut checked = 0;
    for i in 0..2 {
        for j in (1..32).step_by(3) {
            for axis in 0..3 {
                let fd = |eps: f32| {
                    let mut hi = p.clone();
                    let mut lo = p.clone();
                    hi[i][j][axis] += eps;
                    lo[i][j][axis] -= eps;
                    (opt.loss_and_gradient(&hi).loss - opt.loss_and_gradient(&lo).loss) / (2.0 * eps)
                };
                let (coarse, fine) = (fd(eps), fd(eps / 2.0));
                // The grid SDF's gradient jumps across cell faces: skip where the two differences disagree.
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
    assert!(checked > 60);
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
