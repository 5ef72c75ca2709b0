use ntm_common::metrics::{
    CheckMode, Thresholds, check_fleet, check_fleet_of, closest_approach_nu, evaluate, pair_collides, segment_collides,
};
use ntm_common::{Bounds, ExactSdf, Fleet, Point, Trajectory};

use crate::fixtures::wall;

fn volume() -> Bounds {
    Bounds::new(Point::new(-1.0, -1.0, 0.0), Point::new(1.0, 1.0, 1.0))
}

fn t(rows: &[[f32; 4]]) -> Trajectory {
    Trajectory::from_arrays(rows).expect("trajectory")
}

#[test]
fn agents_crossing_between_waypoints_are_caught_only_by_the_continuous_check() {
    // Both pass the origin at t = 0.5; at the waypoints (t = 0, 1) they are √2 nu apart.
    let a = t(&[[0.0, -0.5, 0.0, 0.5], [1.0, 0.5, 0.0, 0.5]]);
    let b = t(&[[0.0, 0.0, -0.5, 0.5], [1.0, 0.0, 0.5, 0.5]]);
    let th = Thresholds::default();
    assert!(!pair_collides(&a, &b, &th, CheckMode::Waypoints));
    assert!(pair_collides(&a, &b, &th, CheckMode::Continuous));
    assert!(closest_approach_nu(&a, &b).expect("overlap") < 1e-6);
}

#[test]
fn closest_approach_known_answers() {
    // Parallel at 0.1 nu: the gap never changes.
    let a = t(&[[0.0, 0.0, 0.0, 0.5], [2.0, 1.0, 0.0, 0.5]]);
    let b = t(&[[0.0, 0.0, 0.1, 0.5], [1.0, 0.5, 0.1, 0.5], [2.0, 1.0, 0.1, 0.5]]);
    assert!((closest_approach_nu(&a, &b).expect("overlap") - 0.1).abs() < 1e-6);
    // Head-on along x with a 0.03 offset in y, meeting at t = 1 between unequal breakpoints.
    let c = t(&[[0.0, -0.5, 0.0, 0.5], [0.7, -0.15, 0.0, 0.5], [2.0, 0.5, 0.0, 0.5]]);
    let d = t(&[[0.0, 0.5, 0.03, 0.5], [2.0, -0.5, 0.03, 0.5]]);
    assert!((closest_approach_nu(&c, &d).expect("overlap") - 0.03).abs() < 1e-6);
    // Disjoint time spans never meet.
    let e = t(&[[5.0, 0.0, 0.0, 0.5], [6.0, 1.0, 0.0, 0.5]]);
    assert_eq!(closest_approach_nu(&a, &e), None);
}

/// The closest approach on two time grids is the gap's smallest norm over every waypoint
/// time of either inside the overlap — computed here as it is defined, with a search per
/// time — to the bit, for seeded trajectories with unequal grids, offsets and spans
/// (some not overlapping), and the collision check (which may stop early) agrees with it.
#[test]
fn closest_approach_on_two_grids_is_the_defined_minimum_to_the_bit() {
    use ntm_common::metrics::linear_gap_min_nu;
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    // Starts and steps often on a shared half-second grid: equal times (and equal grids)
    // come up, as between a fleet's plans.
    let random = |rng: &mut rand_chacha::ChaCha8Rng| {
        let n = rng.gen_range(2..12);
        let mut t_s = [-1.0, 0.0, 0.5, 2.0][rng.gen_range(0..4)];
        let rows: Vec<[f32; 4]> = (0..n)
            .map(|_| {
                t_s += if rng.gen_bool(0.6) { 0.5 } else { rng.gen_range(0.01..1.0) };
                [t_s, rng.gen_range(-0.3..0.3), rng.gen_range(-0.3..0.3), 0.5]
            })
            .collect();
        t(&rows)
    };
    let defined = |a: &Trajectory, b: &Trajectory| -> Option<f32> {
        let (lo, hi) = (a.first().t_s.max(b.first().t_s), a.last().t_s.min(b.last().t_s));
        if lo > hi {
            return None;
        }
        let mut times: Vec<f32> =
            a.waypoints().iter().chain(b.waypoints()).map(|w| w.t_s).filter(|&t| t > lo && t < hi).collect();
        times.extend([lo, hi]);
        times.sort_by(f32::total_cmp);
        times.dedup();
        let gap = |t: f32| a.position_at(t) - b.position_at(t);
        Some(times.windows(2).map(|w| linear_gap_min_nu(&gap(w[0]), &gap(w[1]))).fold(gap(lo).norm(), f32::min))
    };
    let th = Thresholds { inter_distance_nu: 0.1, ..Thresholds::default() };
    let (mut overlapping, mut colliding) = (0, 0);
    for _ in 0..2_000 {
        let (a, b) = (random(&mut rng), random(&mut rng));
        let want = defined(&a, &b);
        assert_eq!(closest_approach_nu(&a, &b).map(f32::to_bits), want.map(f32::to_bits), "{a:?} {b:?}");
        assert_eq!(pair_collides(&a, &b, &th, CheckMode::Continuous), want.is_some_and(|d| d < 0.1));
        overlapping += usize::from(want.is_some());
        colliding += usize::from(want.is_some_and(|d| d < 0.1));
    }
    assert!(overlapping > 500 && colliding > 50 && overlapping - colliding > 50, "{overlapping} {colliding}");
}

#[test]
fn waypoint_mode_uses_the_time_threshold() {
    let th = Thresholds { inter_time_s: 0.1, ..Thresholds::default() };
    let a = t(&[[0.0, 0.0, 0.0, 0.5], [1.0, 0.5, 0.0, 0.5]]);
    let same_place_later = t(&[[1.0, 0.0, 0.0, 0.5], [2.0, -0.5, 0.0, 0.5]]);
    let same_place_soon = t(&[[0.05, 0.0, 0.01, 0.5], [2.0, -0.5, 0.0, 0.5]]);
    assert!(!pair_collides(&a, &same_place_later, &th, CheckMode::Waypoints));
    assert!(pair_collides(&a, &same_place_soon, &th, CheckMode::Waypoints));
}

#[test]
fn a_segment_through_a_thin_wall_is_caught_only_by_the_continuous_check() {
    let sdf = ExactSdf::new(&wall()).expect("wall");
    let through = t(&[[0.0, -0.3, 0.0, 0.2], [1.0, 0.3, 0.0, 0.2]]);
    let beside = t(&[[0.0, -0.3, 0.7, 0.2], [1.0, 0.3, 0.7, 0.2]]);
    let th = Thresholds::default();
    let fleet = Fleet { trajectories: vec![through, beside] };
    let waypoints = check_fleet(&fleet, &sdf, &volume(), &th, CheckMode::Waypoints);
    let continuous = check_fleet(&fleet, &sdf, &volume(), &th, CheckMode::Continuous);
    assert_eq!(waypoints.env, vec![false, false]);
    assert_eq!(continuous.env, vec![true, false]);
    assert!(!continuous.valid(0) && continuous.valid(1) && !continuous.all_valid());
}

#[test]
fn a_fleet_checked_for_some_agents_checks_only_what_involves_them() {
    let sdf = ExactSdf::new(&wall()).expect("wall");
    // Agent 0 crosses the wall; agents 1 and 2 cross each other; agent 3 flies clear.
    let fleet = Fleet {
        trajectories: vec![
            t(&[[0.0, -0.3, 0.0, 0.2], [1.0, 0.3, 0.0, 0.2]]),
            t(&[[0.0, -0.5, 0.7, 0.8], [1.0, 0.5, 0.7, 0.8]]),
            t(&[[0.0, 0.0, 0.45, 0.8], [1.0, 0.0, 0.95, 0.8]]),
            t(&[[0.0, 0.5, -0.8, 0.8], [1.0, 0.6, -0.8, 0.8]]),
        ],
    };
    let (th, mode) = (Thresholds::default(), CheckMode::Continuous);
    let all = check_fleet(&fleet, &sdf, &volume(), &th, mode);
    assert_eq!((all.env.clone(), all.pairs.clone()), (vec![true, false, false, false], vec![(1, 2)]));
    assert_eq!(check_fleet_of(&fleet, &[true; 4], &sdf, &volume(), &th, mode), all);
    // Agent 3 alone: the wall and the crossing are not its business.
    let clear = check_fleet_of(&fleet, &[false, false, false, true], &sdf, &volume(), &th, mode);
    assert!(clear.all_valid(), "{clear:?}");
    // Agent 2: its pair with agent 1 counts (for both), agent 0's wall does not.
    let crossing = check_fleet_of(&fleet, &[false, false, true, false], &sdf, &volume(), &th, mode);
    assert_eq!(
        (crossing.env, crossing.inter, crossing.pairs),
        (vec![false; 4], vec![false, true, true, false], vec![(1, 2)])
    );
}

#[test]
fn leaving_the_flyable_volume_is_an_environment_collision() {
    let sdf = ExactSdf::new(&wall()).expect("wall");
    let under = Fleet { trajectories: vec![t(&[[0.0, 0.5, 0.0, 0.2], [1.0, 0.6, 0.0, -0.01]])] };
    for mode in [CheckMode::Waypoints, CheckMode::Continuous] {
        assert_eq!(check_fleet(&under, &sdf, &volume(), &Thresholds::default(), mode).env, vec![true]);
    }
}

#[test]
fn rates_and_travel_distance_over_fleets() {
    let sdf = ExactSdf::new(&wall()).expect("wall");
    let th = Thresholds::default();
    // Fleet 1: agent 0 crosses the wall, agents 1 and 2 cross each other (continuous only).
    let f1 = Fleet {
        trajectories: vec![
            t(&[[0.0, -0.3, 0.0, 0.2], [1.0, 0.3, 0.0, 0.2]]),
            t(&[[0.0, 0.2, 0.6, 0.5], [1.0, 0.8, 0.6, 0.5]]),
            t(&[[0.0, 0.5, 0.3, 0.5], [1.0, 0.5, 0.9, 0.5]]),
        ],
    };
    // Fleet 2: one clean agent.
    let f2 = Fleet { trajectories: vec![t(&[[0.0, 0.5, -0.5, 0.5], [1.0, 0.9, -0.5, 0.5]])] };
    let fleets = [f1, f2];
    let c = evaluate(&fleets, &sdf, &volume(), &th, CheckMode::Continuous, Some(0.25));
    assert_eq!(c.trajectories, 4);
    assert_eq!((c.ecr, c.icr, c.colliding_pairs), (0.25, 0.5, 1));
    assert!((c.td_nu - (0.6 + 0.6 + 0.6 + 0.4) / 4.0).abs() < 1e-6);
    assert_eq!(c.ct_s, Some(0.25));
    let w = evaluate(&fleets, &sdf, &volume(), &th, CheckMode::Waypoints, None);
    assert_eq!((w.ecr, w.icr, w.colliding_pairs), (0.0, 0.0, 0));
}

#[test]
fn a_segment_grazing_a_corner_inside_the_safety_distance_is_caught_wherever_its_samples_fall() {
    let sdf = ExactSdf::new(&wall()).expect("sdf");
    let s = Thresholds::default().safety_distance_nu;
    // Lines past the wall's corner (0.005, 0.5, 0.5), closest at clearance `c` (at u = 0).
    let corner = Point::new(0.005, 0.5, 0.5);
    let line = |c: f32, u: f32| {
        corner
            + ntm_common::Vector::new(1.0, 1.0, 1.0) * (c / 3f32.sqrt())
            + ntm_common::Vector::new(1.0, -1.0, 0.0) * (u / 2f32.sqrt())
    };
    for k in 0..100 {
        // The walk's samples fall elsewhere for every start offset.
        let offset = 0.0001 * k as f32;
        let (a, b) = (|c| line(c, -0.2 - offset), |c| line(c, 0.2));
        let inside = s - 0.0004;
        assert!(segment_collides(&a(inside), &b(inside), &sdf, s), "missed at clearance {inside}, offset {offset}");
        let clear = s + 0.0004;
        assert!(!segment_collides(&a(clear), &b(clear), &sdf, s), "flagged at clearance {clear}, offset {offset}");
    }
}
