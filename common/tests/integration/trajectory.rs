use ntm_common::trajectory::TrajectoryError;
use ntm_common::{Bounds, Fleet, Point, Trajectory, Waypoint};

fn close(a: &Point, b: &Point) -> bool {
    (a - b).norm() < 1e-6
}

#[test]
fn line_proposal_is_the_papers_eq_2() {
    let (s, g) = (Point::new(-0.5, 0.2, 0.1), Point::new(0.7, -0.4, 0.5));
    let t = Trajectory::line(s, g, 4, 4.0).expect("line");
    assert_eq!(t.waypoints().len(), 5);
    for (j, w) in t.waypoints().iter().enumerate() {
        assert!(close(&w.position, &(s + (g - s) / 4.0 * j as f32)));
        assert_eq!(w.t_s, j as f32);
    }
    assert!((t.length_nu() - (g - s).norm()).abs() < 1e-6);
    assert_eq!((t.first().position, t.last().position), (s, g), "the ends are exact");
    let fleet = Fleet::lines(&[s, g], &[g, s], 8, 1.0).expect("fleet");
    assert_eq!(fleet.len(), 2);
    assert!(close(&fleet.trajectories[1].last().position, &s));
}

#[test]
fn invalid_waypoints_are_refused() {
    let ok = Waypoint::new(0.0, 0.0, 0.0, 0.0);
    assert_eq!(Trajectory::new(vec![ok]), Err(TrajectoryError::TooShort { len: 1 }));
    assert_eq!(
        Trajectory::new(vec![ok, Waypoint::new(1.0, f32::NAN, 0.0, 0.0)]),
        Err(TrajectoryError::NonFinite { index: 1 })
    );
    assert!(matches!(Trajectory::new(vec![ok, ok]), Err(TrajectoryError::NonIncreasingTime { index: 1, .. })));
    assert!(matches!(
        Trajectory::line(Point::origin(), Point::origin(), 2, 0.0),
        Err(TrajectoryError::NonIncreasingTime { .. })
    ));
    assert!(Trajectory::line(Point::origin(), Point::origin(), 0, 1.0).is_err());
}

#[test]
fn length_interpolation_and_resampling() {
    let t = Trajectory::from_arrays(&[[0.0, 0.0, 0.0, 0.0], [1.0, 0.3, 0.0, 0.0], [3.0, 0.3, 0.4, 0.0]]).expect("t");
    assert!((t.length_nu() - 0.7).abs() < 1e-6);
    assert!(close(&t.position_at(0.5), &Point::new(0.15, 0.0, 0.0)));
    assert!(close(&t.position_at(2.0), &Point::new(0.3, 0.2, 0.0)));
    assert!(close(&t.position_at(-1.0), &Point::origin()), "clamped before the start");
    assert!(close(&t.position_at(9.0), &Point::new(0.3, 0.4, 0.0)), "clamped after the end");
    let r = t.resampled(6).expect("resampled");
    assert_eq!(r.waypoints().len(), 7);
    assert_eq!((r.first().t_s, r.last().t_s), (0.0, 3.0));
    for w in r.waypoints() {
        assert!(close(&w.position, &t.position_at(w.t_s)));
    }
}

#[test]
fn along_path_spaces_waypoints_equally_in_arc_length() {
    let path = [Point::new(0.0, 0.0, 0.0), Point::new(0.3, 0.0, 0.0), Point::new(0.3, 0.3, 0.0)];
    let t = Trajectory::along_path(&path, 6, 2.0, 6.0).expect("t");
    let w = t.waypoints();
    for j in 0..w.len() - 1 {
        assert!(((w[j + 1].position - w[j].position).norm() - 0.1).abs() < 1e-6, "segment {j}");
        assert_eq!(w[j].t_s, 2.0 + j as f32);
    }
    assert!(close(&w[3].position, &path[1]));
    assert!(close(&t.last().position, &path[2]));
}

#[test]
fn bounds_check_names_the_first_waypoint_outside() {
    let bounds = Bounds::new(Point::new(-1.0, -1.0, 0.0), Point::new(1.0, 1.0, 1.0));
    let t = Trajectory::from_arrays(&[[0.0, 0.0, 0.0, 0.5], [1.0, 0.5, 0.0, -0.1], [2.0, 2.0, 0.0, 0.5]]).expect("t");
    assert!(matches!(t.check_in(&bounds), Err(TrajectoryError::OutOfBounds { index: 1, .. })));
}

/// A cursor gives `position_at`'s positions to the bit at times that never decrease:
/// before the start, on waypoints, between them, repeated, and past the end.
#[test]
fn a_cursor_walks_to_the_same_positions_as_position_at() {
    let tr = Trajectory::from_arrays(&[
        [0.0, 0.0, 0.0, 0.5],
        [0.3, 0.1, 0.2, 0.5],
        [0.7, 0.4, 0.1, 0.6],
        [1.9, 0.2, 0.3, 0.4],
    ])
    .expect("trajectory");
    let times = [-1.0, 0.0, 0.0, 0.1, 0.3, 0.3, 0.31, 0.69, 0.7, 1.2, 1.9, 2.5, 7.0];
    let mut cursor = tr.cursor();
    for t_s in times {
        let (walked, searched) = (cursor.at(t_s), tr.position_at(t_s));
        assert_eq!(walked.coords.map(f32::to_bits), searched.coords.map(f32::to_bits), "at {t_s} s");
    }
}

/// A plan taken in ahead of its time base: the motion before it until it starts, then the
/// plan; the plan itself once it has started (or when it starts before the motion does).
#[test]
fn a_motion_followed_by_a_later_plan_is_the_motion_until_the_plan_starts() {
    use ntm_common::TimedTrajectory;
    let (a, b) = (Point::new(0.0, 0.0, 0.5), Point::new(1.0, 0.0, 0.5));
    // Flies a to b over 10 s from mission time 2; the plan starts at 6 where it is then,
    // and goes up to z = 0.9 over 4 s.
    let before = TimedTrajectory { time_base_s: 2.0, trajectory: Trajectory::line(a, b, 10, 10.0).expect("line") };
    let at_6 = before.position_at(6.0);
    let plan = TimedTrajectory {
        time_base_s: 6.0,
        trajectory: Trajectory::line(at_6, at_6 + ntm_common::Vector::new(0.0, 0.0, 0.4), 4, 4.0).expect("line"),
    };
    let joined = before.followed_by(&plan, 3.5);
    assert_eq!(joined.start_s(), 3.5);
    assert_eq!(joined.end_s(), plan.end_s());
    for k in 0..=100 {
        let t_s = 3.5 + 0.07 * f64::from(k);
        let want = if t_s < 6.0 { before.position_at(t_s) } else { plan.position_at(t_s) };
        let got = joined.position_at(t_s);
        assert!((got - want).norm() < 1e-5, "at {t_s}: {got:?} for {want:?}");
    }
    // The rows of the motion before that come after the plan's start are gone: it turns
    // up at 6 s, it does not fly on to b.
    assert!(joined.trajectory.waypoints().iter().all(|w| w.position.x <= at_6.x + 1e-6));
    // Asked from before the motion starts: from its start.
    assert_eq!(before.followed_by(&plan, -f64::INFINITY).start_s(), 2.0);
    // Asked from the plan's start or later: the plan.
    assert_eq!(before.followed_by(&plan, 6.0), plan);
    assert_eq!(before.followed_by(&plan, 7.0), plan);
}
