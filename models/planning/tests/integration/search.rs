use std::cmp::Reverse;
use std::collections::{BinaryHeap, HashMap};

use ntm_common::metrics::segment_collides;
use ntm_common::{ExactSdf, Point, Scene};
use ntm_planning::grid::{Cell, OccupancyGrid};
use ntm_planning::search::astar::{PathQuery, astar, octile, plan_path, to_trajectory};
use ntm_planning::search::ecbs::{EcbsConfig, ecbs};
use ntm_planning::search::prioritized::prioritized;
use ntm_planning::search::{SearchError, SpaceTimePath, path_cost};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A grid of unit cells from a predicate on integer coordinates.
fn grid(dims: [u32; 3], mut free: impl FnMut([i32; 3]) -> bool) -> OccupancyGrid {
    let mut flags = Vec::new();
    for z in 0..dims[2] as i32 {
        for y in 0..dims[1] as i32 {
            for x in 0..dims[0] as i32 {
                flags.push(free([x, y, z]));
            }
        }
    }
    OccupancyGrid::from_cells(Point::origin(), 1.0, dims, flags)
}

fn at(g: &OccupancyGrid, c: [i32; 3]) -> Cell {
    g.cell_at(c).expect("inside")
}

#[test]
fn astar_costs_the_octile_distance_in_open_space() {
    let g = grid([10, 10, 10], |_| true);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for _ in 0..50 {
        let mut pick = || [rng.gen_range(0..10), rng.gen_range(0..10), rng.gen_range(0..10)];
        let (a, b) = (pick(), pick());
        let (path, cost) = astar(&g, at(&g, a), at(&g, b), 10_000).expect("path");
        assert!((cost - octile(a, b)).abs() < 1e-4, "{a:?} → {b:?}: {cost} vs {}", octile(a, b));
        assert_eq!((path[0], path[path.len() - 1]), (at(&g, a), at(&g, b)));
    }
}

#[test]
fn astar_threads_the_only_hole_in_a_wall() {
    // A wall at x = 4 with one hole at (4, 8, 1): the optimum goes through it.
    let g = grid([9, 9, 3], |[x, y, z]| x != 4 || (y == 8 && z == 1));
    let (s, hole, e) = ([0, 0, 1], [4, 8, 1], [8, 0, 1]);
    let (path, cost) = astar(&g, at(&g, s), at(&g, e), 100_000).expect("path");
    assert!((cost - (octile(s, hole) + octile(hole, e))).abs() < 1e-4, "{cost}");
    assert!(path.contains(&at(&g, hole)));
    for w in path.windows(2) {
        let (a, b) = (g.coords(w[0]), g.coords(w[1]));
        assert!((0..3).all(|i| (a[i] - b[i]).abs() <= 1), "moves are to 26-neighbours");
        assert!(g.is_free(w[1]));
    }
}

#[test]
fn astar_fails_honestly() {
    // The goal is sealed in a closed box of blocked cells.
    let sealed = grid([7, 7, 7], |[x, y, z]| {
        let shell = (2..=4).contains(&x) && (2..=4).contains(&y) && (2..=4).contains(&z) && [x, y, z] != [3, 3, 3];
        !shell
    });
    let err = astar(&sealed, at(&sealed, [0, 0, 0]), at(&sealed, [3, 3, 3]), 1_000_000).expect_err("sealed");
    assert!(matches!(err, SearchError::NoPath { expansions, .. } if expansions <= 7 * 7 * 7), "{err:?}");
    let open = grid([20, 20, 20], |_| true);
    let err = astar(&open, at(&open, [0, 0, 0]), at(&open, [19, 19, 19]), 5).expect_err("budget");
    assert!(matches!(err, SearchError::BudgetExhausted { .. }), "{err:?}");
    let walled = grid([3, 3, 1], |[x, _, _]| x != 0);
    assert_eq!(
        astar(&walled, at(&walled, [0, 0, 0]), at(&walled, [2, 2, 0]), 100).err(),
        Some(SearchError::StartBlocked { agent: 0 })
    );
    assert_eq!(
        astar(&walled, at(&walled, [2, 2, 0]), at(&walled, [0, 1, 0]), 100).err(),
        Some(SearchError::GoalBlocked { agent: 0 })
    );
}

#[test]
fn plan_path_in_a_scene_keeps_the_safety_distance() {
    let scene = Scene::builtin("building_forest").expect("scene");
    let sdf = ExactSdf::new(&scene.mesh).expect("sdf");
    let safety = 0.02;
    let cell = 1.0 / 32.0;
    let g = OccupancyGrid::from_sdf(&sdf, &scene.bounds, cell, OccupancyGrid::margin_for(safety, cell)).expect("grid");
    let q = PathQuery { safety_nu: safety, shortcut_slack_nu: 0.005, max_expansions: 200_000 };
    let spec = ntm_common::sampling::FreeSpaceSpec { clearance_nu: 0.05, min_start_goal_nu: 1.0, ..Default::default() };
    let (starts, goals) =
        ntm_common::sampling::sample_start_goal_sets(&sdf, &scene.bounds, 6, &spec, &mut ChaCha8Rng::seed_from_u64(2))
            .expect("sample");
    for (s, e) in starts.iter().zip(&goals) {
        let path = plan_path(&g, &sdf, s, e, &q).expect("path");
        assert_eq!((path[0], path[path.len() - 1]), (*s, *e));
        for w in path.windows(2) {
            assert!(!segment_collides(&w[0], &w[1], &sdf, safety), "{w:?}");
        }
        let straight = (e - s).norm();
        let length: f32 = path.windows(2).map(|w| (w[1] - w[0]).norm()).sum();
        assert!(length >= straight && length < 1.5 * straight, "shortcut path {length} vs straight {straight}");
        let t = to_trajectory(&path, 32, 32.0).expect("trajectory");
        assert_eq!(t.waypoints().len(), 33);
    }
    let e = goals[0];
    // Inside a building: a clear error.
    let inside = Point::new(scene.mesh.vertices[0][0] + 0.01, scene.mesh.vertices[0][1] + 0.01, 0.05);
    assert!(sdf.distance(&inside) < 0.0, "fixture point is inside");
    assert_eq!(plan_path(&g, &sdf, &inside, &e, &q).err(), Some(SearchError::StartBlocked { agent: 0 }));
}

/// Valid moves (to free 26-neighbours or waits), and no vertex or swap conflicts.
fn assert_conflict_free(g: &OccupancyGrid, paths: &[SpaceTimePath], starts: &[Cell], goals: &[Cell]) {
    let horizon = paths.iter().map(|p| p.cells.len() as u32).max().unwrap_or(0) + 1;
    for (i, p) in paths.iter().enumerate() {
        assert_eq!((p.cells[0], p.cells[p.cells.len() - 1]), (starts[i], goals[i]));
        for w in p.cells.windows(2) {
            let (a, b) = (g.coords(w[0]), g.coords(w[1]));
            assert!(g.is_free(w[1]) && (0..3).all(|k| (a[k] - b[k]).abs() <= 1));
        }
    }
    for t in 0..horizon {
        for a in 0..paths.len() {
            for b in a + 1..paths.len() {
                let (pa, pb) = (&paths[a], &paths[b]);
                assert_ne!(pa.at(t), pb.at(t), "vertex conflict {a}/{b} at t={t}");
                assert!(!(pa.at(t) == pb.at(t + 1) && pa.at(t + 1) == pb.at(t)), "swap {a}/{b} at t={t}");
            }
        }
    }
}

/// The optimal sum of costs of two agents by Dijkstra over joint states
/// `(cell_a, cell_b, finished_a, finished_b)`: each step costs the number of unfinished
/// agents; an agent at its goal may finish (and then stays forever).
fn joint_optimum(g: &OccupancyGrid, s: [Cell; 2], e: [Cell; 2]) -> Option<u32> {
    type State = (Cell, Cell, bool, bool);
    let moves = |c: Cell| std::iter::once(c).chain(g.free_neighbours(c).map(|(n, _)| n)).collect::<Vec<_>>();
    let finish = |st: State| -> Vec<State> {
        let mut out = vec![st];
        for k in 0..2 {
            let extra: Vec<State> = out
                .iter()
                .filter(|x| if k == 0 { !x.2 && x.0 == e[0] } else { !x.3 && x.1 == e[1] })
                .map(|x| if k == 0 { (x.0, x.1, true, x.3) } else { (x.0, x.1, x.2, true) })
                .collect();
            out.extend(extra);
        }
        out
    };
    let mut dist: HashMap<State, u32> = HashMap::new();
    let mut heap = BinaryHeap::new();
    for st in finish((s[0], s[1], false, false)) {
        dist.insert(st, 0);
        heap.push(Reverse((0u32, st)));
    }
    while let Some(Reverse((d, st))) = heap.pop() {
        if dist.get(&st).is_some_and(|&k| k < d) {
            continue;
        }
        if st.2 && st.3 {
            return Some(d);
        }
        let cost = u32::from(!st.2) + u32::from(!st.3);
        let ma = if st.2 { vec![st.0] } else { moves(st.0) };
        let mb = if st.3 { vec![st.1] } else { moves(st.1) };
        for &a in &ma {
            for &b in &mb {
                if a == b || (a == st.1 && b == st.0) {
                    continue;
                }
                for next in finish((a, b, st.2, st.3)) {
                    let nd = d + cost;
                    if dist.get(&next).is_none_or(|&k| nd < k) {
                        dist.insert(next, nd);
                        heap.push(Reverse((nd, next)));
                    }
                }
            }
        }
        if d > 64 {
            return None;
        }
    }
    None
}

#[test]
fn ecbs_is_optimal_at_w_1_and_within_w_otherwise() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let mut checked = 0;
    while checked < 40 {
        let g = {
            let mut r = ChaCha8Rng::seed_from_u64(rng.r#gen());
            grid([4, 4, 1], move |_| r.gen_bool(0.75))
        };
        let free: Vec<Cell> = (0..g.len() as u32).filter(|&c| g.is_free(c)).collect();
        if free.len() < 6 {
            continue;
        }
        let mut pick = || free[rng.gen_range(0..free.len())];
        let (s, e) = ([pick(), pick()], [pick(), pick()]);
        if s[0] == s[1] || e[0] == e[1] {
            continue;
        }
        let Some(opt) = joint_optimum(&g, s, e) else { continue };
        checked += 1;
        let exact = EcbsConfig { w: 1.0, max_high_level_nodes: 5_000, max_low_level_expansions: 100_000 };
        let (paths, stats) = ecbs(&g, &s, &e, &exact).expect("solvable instance");
        assert_conflict_free(&g, &paths, &s, &e);
        assert_eq!(path_cost(&paths), opt, "w = 1 must be optimal ({s:?} → {e:?})");
        assert!(stats.lower_bound <= opt);
        let bounded = EcbsConfig { w: 1.5, ..exact };
        let (paths, _) = ecbs(&g, &s, &e, &bounded).expect("solvable instance");
        assert_conflict_free(&g, &paths, &s, &e);
        let cost = path_cost(&paths);
        assert!(cost >= opt && cost as f32 <= 1.5 * opt as f32, "w = 1.5: {cost} vs optimum {opt}");
        if let Ok(paths) = prioritized(&g, &s, &e, 100_000) {
            assert_conflict_free(&g, &paths, &s, &e);
            assert!(path_cost(&paths) >= opt);
        }
    }
}

#[test]
fn ecbs_and_prioritized_on_eight_agents_in_open_space() {
    let g = grid([12, 12, 4], |_| true);
    let starts: Vec<Cell> = (0..8).map(|i| at(&g, [0, i, 1])).collect();
    let goals: Vec<Cell> = (0..8).map(|i| at(&g, [11, 7 - i, 2])).collect();
    let (paths, _) = ecbs(&g, &starts, &goals, &EcbsConfig::default()).expect("ecbs");
    assert_conflict_free(&g, &paths, &starts, &goals);
    let lower: u32 = starts
        .iter()
        .zip(&goals)
        .map(|(&s, &e)| (0..3).map(|k| (g.coords(s)[k] - g.coords(e)[k]).unsigned_abs()).max().unwrap_or(0))
        .sum();
    assert!(path_cost(&paths) as f32 <= 1.5 * lower as f32);
    let paths = prioritized(&g, &starts, &goals, 100_000).expect("prioritized");
    assert_conflict_free(&g, &paths, &starts, &goals);
}

#[test]
fn a_corridor_nobody_can_pass_fails_within_the_budget() {
    // One-cell-wide corridor: agent 1 parks at cell 2, agent 0 must get past it to cell 4.
    let g = grid([5, 1, 1], |_| true);
    let (starts, goals) = ([at(&g, [0, 0, 0]), at(&g, [1, 0, 0])], [at(&g, [4, 0, 0]), at(&g, [2, 0, 0])]);
    assert_eq!(joint_optimum(&g, starts, goals), None);
    let cfg = EcbsConfig { w: 1.0, max_high_level_nodes: 200, max_low_level_expansions: 10_000 };
    assert!(ecbs(&g, &starts, &goals, &cfg).is_err());
    assert!(prioritized(&g, &starts, &goals, 10_000).is_err());
    let shared = [at(&g, [0, 0, 0]), at(&g, [0, 0, 0])];
    assert_eq!(ecbs(&g, &shared, &goals, &cfg).err(), Some(SearchError::SharedCell { a: 0, b: 1 }));
}
