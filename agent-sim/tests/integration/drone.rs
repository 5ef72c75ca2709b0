//! One drone without the network: plans take effect at their time base, and a plan that
//! arrives after it is refused (never flown), on the pad and in flight.

use ntm_agent_sim::drone::{Airframe, Drone, Reaction};
use ntm_common::kinematics::{brake_along, profile, ramped_progress};
use ntm_common::{Point, Trajectory, Vector};
use ntm_wire::{AgentMode, Id, LANDING_S, Plan, PlanAction, WIRE_VERSION, from_rows, to_rows};

const AIRFRAME: Airframe = Airframe { max_speed_nu_per_s: 0.25, max_acceleration_nu_per_s2: 0.2 };

fn drone() -> Drone {
    Drone::new(Id::try_from("d").expect("id"), Point::new(-0.5, 0.0, 0.5), Point::new(0.5, 0.0, 0.5), AIRFRAME)
}

/// A `follow` plan with `seq` from `from` to the drone's goal over 10 s, starting at
/// `time_base_s`: from rest to rest, speeding up and slowing down evenly (within the
/// airframe's limits, as the coordinator plans).
fn follow(seq: u64, time_base_s: f64, from: Point) -> Plan {
    let path = [from, Point::new(0.5, 0.0, 0.5)];
    let line = Trajectory::along_path_timed(&path, 32, 0.0, 10.0, ramped_progress(0.0, 0.5)).expect("line");
    Plan {
        v: WIRE_VERSION,
        agent: Id::try_from("d").expect("id"),
        round: seq,
        seq,
        intent_seq: 1,
        action: PlanAction::Follow,
        valid: true,
        keep_seq: None,
        time_base_s,
        trajectory: to_rows(&line),
        term: None,
        coordinator: None,
        region: None,
    }
}

/// Steps `d` from `t0_s` to `t1_s` in 0.05 s steps; returns whether it was ever in the airspace.
fn fly(d: &mut Drone, t0_s: f64, t1_s: f64) -> bool {
    let mut airborne = false;
    let mut t = t0_s;
    while t < t1_s {
        let next = (t + 0.05).min(t1_s);
        airborne |= d.step(t, next).is_some();
        t = next;
    }
    airborne
}

#[test]
fn a_plan_in_time_takes_effect_at_its_time_base_and_is_echoed() {
    let mut d = drone();
    let plan = follow(1, 2.0, d.start);
    assert_eq!(d.on_plan(&plan, 1.5), Reaction::IntentChanged);
    let intent = d.intent(1.5);
    // The intent repeats the plan exactly and names it: the coordinator's confirmation.
    assert_eq!((intent.time_base_s, &intent.trajectory, intent.plan_seq), (2.0, &plan.trajectory, Some(1)));
    assert!(!intent.grounded);
    assert!(!fly(&mut d, 1.5, 1.95), "it stays on its pad until the plan's time base");
    assert!(fly(&mut d, 1.95, 4.0));
    assert_eq!(d.mode, AgentMode::Flying);
    let planned = from_rows(&plan.trajectory).expect("rows").position_at(2.0);
    assert!((d.position - planned).norm() < 1e-3, "on the plan: {:?} vs {planned:?}", d.position);
    assert_eq!(d.late_refused, 0);
}

#[test]
fn a_late_first_plan_is_refused_and_the_drone_stays_on_its_pad() {
    let mut d = drone();
    // It should have taken effect at 2.0 s; it arrives at 2.3 s.
    assert_eq!(d.on_plan(&follow(1, 2.0, d.start), 2.3), Reaction::IntentChanged);
    assert_eq!(d.late_refused, 1);
    assert!(!fly(&mut d, 2.3, 6.0), "a refused first plan never takes the drone up");
    assert_eq!((d.mode, d.position), (AgentMode::Waiting, d.start));
    // It asks again from the pad, naming the plan it refused.
    let intent = d.intent(6.0);
    assert!(intent.grounded);
    assert_eq!(intent.plan_seq, Some(1));
    assert_eq!(from_rows(&intent.trajectory).expect("rows").first().position, d.start);
    // A later plan in time is flown.
    assert_eq!(d.on_plan(&follow(2, 6.5, d.start), 6.1), Reaction::IntentChanged);
    assert!(fly(&mut d, 6.1, 7.0));
    assert_eq!(d.mode, AgentMode::Flying);
}

#[test]
fn a_late_replan_in_flight_is_refused_and_the_drone_keeps_its_plan() {
    let mut d = drone();
    let first = follow(1, 1.0, d.start);
    d.on_plan(&first, 0.5);
    fly(&mut d, 0.5, 3.0);
    let flown = from_rows(&first.trajectory).expect("rows");
    // A replan toward a point off the line, due at 3.0 s, arrives at 3.4 s.
    let mut detour = follow(2, 3.0, d.position);
    detour.trajectory[1] = [detour.trajectory[1][0], detour.trajectory[1][1], 0.4, 0.5];
    assert_eq!(d.on_plan(&detour, 3.4), Reaction::IntentChanged);
    assert!(fly(&mut d, 3.0, 5.0));
    let on_first = flown.position_at(4.0);
    assert!((d.position - on_first).norm() < 1e-3, "still on plan 1: {:?} vs {on_first:?}", d.position);
    assert_eq!((d.plan_seq(), d.late_refused), (Some(1), 1));
    let intent = d.intent(5.0);
    assert_eq!((intent.time_base_s, &intent.trajectory, intent.plan_seq), (1.0, &first.trajectory, Some(2)));
}

#[test]
fn a_late_hold_is_refused_and_keep_last_is_never_late() {
    let mut d = drone();
    let first = follow(1, 1.0, d.start);
    d.on_plan(&first, 0.5);
    fly(&mut d, 0.5, 2.0);
    let hold = Plan { action: PlanAction::Hold, valid: false, trajectory: Vec::new(), ..follow(2, 1.5, d.start) };
    assert_eq!(d.on_plan(&hold, 2.0), Reaction::IntentChanged);
    assert_eq!((d.holds, d.late_refused), (0, 1));
    fly(&mut d, 2.0, 3.0);
    assert_eq!((d.mode, d.plan_seq()), (AgentMode::Flying, Some(1)));
    let keep = Plan {
        action: PlanAction::KeepLast,
        valid: false,
        keep_seq: Some(1),
        trajectory: Vec::new(),
        ..follow(3, 2.5, d.start)
    };
    assert_eq!(d.on_plan(&keep, 3.0), Reaction::None);
    assert_eq!((d.late_refused, d.plan_seq()), (1, Some(1)));
}

#[test]
fn a_plan_that_does_not_start_where_the_drone_will_be_is_refused() {
    let mut d = drone();
    let first = follow(1, 1.0, d.start);
    d.on_plan(&first, 0.5);
    fly(&mut d, 0.5, 3.0);
    // A hold arrives in time: the drone will hover where its plan puts it at 3.5.
    let flown = from_rows(&first.trajectory).expect("rows");
    let hold = Plan { action: PlanAction::Hold, valid: false, trajectory: Vec::new(), ..follow(2, 3.5, d.start) };
    assert_eq!(d.on_plan(&hold, 3.1), Reaction::IntentChanged);
    fly(&mut d, 3.1, 4.0);
    // (It cannot stop on the spot: it overshoots and comes back, within its limits.)
    let stopped = flown.position_at(2.5);
    // A plan made from the old motion (as if the hold had never been sent) starts
    // further along that motion, not where the drone is: stale, refused.
    let stale = follow(3, 5.0, flown.position_at(5.0));
    assert_eq!(d.on_plan(&stale, 4.1), Reaction::IntentChanged);
    assert_eq!((d.stale_refused, d.late_refused), (1, 0));
    fly(&mut d, 4.1, 7.0);
    assert!((d.position - stopped).norm() < 2e-3, "it never chases the stale plan: {:?}", d.position);
    // A plan from where it hovers is taken.
    assert_eq!(d.on_plan(&follow(4, 7.5, stopped), 7.1), Reaction::IntentChanged);
    assert_eq!(d.stale_refused, 1);
}

fn first_position(plan: &Plan) -> Point {
    from_rows(&plan.trajectory).expect("rows").first().position
}

#[test]
fn a_drone_that_loses_its_coordinator_keeps_flying_its_plan() {
    let (mut d, mut twin) = (drone(), drone());
    let first = follow(1, 1.0, d.start);
    for x in [&mut d, &mut twin] {
        x.on_plan(&first, 0.5);
        fly(x, 0.5, 3.0);
    }
    // The coordinator's token vanishes (it died, or this drone's link broke): the plan
    // everyone else was gated against goes on; only the plan count starts over.
    assert_eq!(d.on_coordinator_lost(), Reaction::None);
    assert_eq!(d.plan_seq(), Some(1), "still its plan");
    fly(&mut d, 3.0, 6.0);
    fly(&mut twin, 3.0, 6.0);
    assert!(d.position != first_position(&first), "it moved on");
    assert!(
        (d.position - twin.position).norm() < 1e-6,
        "at {:?}, as if nothing happened: {:?}",
        d.position,
        twin.position
    );
    assert_eq!(d.mode, AgentMode::Flying);
}

/// A plan whose time base lies after that of a plan not yet in effect starts where that
/// plan puts the drone: both are flown, in turn (the first is not dropped, which would
/// leave the drone on its pad until the second and then fly it straight to where the
/// second starts, a motion nobody gated).
#[test]
fn a_plan_behind_one_not_yet_in_effect_is_flown_after_it() {
    let mut d = drone();
    let first = follow(1, 2.0, d.start);
    assert_eq!(d.on_plan(&first, 1.0), Reaction::IntentChanged);
    let first_path = from_rows(&first.trajectory).expect("rows");
    let at_4 = first_path.position_at(2.0);
    let second = follow(2, 4.0, at_4);
    assert_eq!(d.on_plan(&second, 1.5), Reaction::IntentChanged, "it starts where the first plan puts the drone");
    assert_eq!(d.stale_refused, 0);
    assert_eq!(d.intent(1.5).plan_seq, Some(2));
    fly(&mut d, 1.5, 3.0);
    let on_first = first_path.position_at(1.0);
    assert_eq!(d.mode, AgentMode::Flying);
    assert!((d.position - on_first).norm() < 1e-3, "on the first plan at 3 s: {:?} vs {on_first:?}", d.position);
    fly(&mut d, 3.0, 5.0);
    // (The second plan starts from rest where the first is under way: the drone brakes
    // into it within its limits, a few millimetres of scene behind; the first plan is
    // centimetres away by then.)
    let on_second = from_rows(&second.trajectory).expect("rows").position_at(1.0);
    assert!((d.position - on_second).norm() < 5e-3, "on the second plan at 5 s: {:?} vs {on_second:?}", d.position);
    assert!((d.position - first_path.position_at(3.0)).norm() > 0.03, "not on the first plan any more");
}

/// A plan with an earlier time base replaces one not yet in effect.
#[test]
fn a_plan_before_one_not_yet_in_effect_replaces_it() {
    let mut d = drone();
    assert_eq!(d.on_plan(&follow(1, 4.0, d.start), 1.0), Reaction::IntentChanged);
    let sooner = follow(2, 2.0, d.start);
    assert_eq!(d.on_plan(&sooner, 1.5), Reaction::IntentChanged);
    fly(&mut d, 1.5, 6.0);
    let on_sooner = from_rows(&sooner.trajectory).expect("rows").position_at(4.0);
    assert!((d.position - on_sooner).norm() < 1e-3, "on the sooner plan: {:?} vs {on_sooner:?}", d.position);
    assert_eq!(d.plan_seq(), Some(2));
}

/// A plan within the airframe's limits is flown to within its corner cuts and counts as
/// nothing; the same path at constant speed from rest (no vehicle starts so) is over the
/// acceleration limit: counted, flown at the limit, and further from its rows.
#[test]
fn a_plan_within_the_limits_is_tracked_to_its_corner_cuts_and_one_over_them_is_counted() {
    let mut d = drone();
    let plan = follow(1, 1.0, d.start);
    let rows = from_rows(&plan.trajectory).expect("rows");
    let cut = profile(&rows, Vector::zeros()).max_corner_cut_nu;
    d.on_plan(&plan, 0.5);
    fly(&mut d, 0.5, 13.0);
    assert_eq!((d.mode, d.over_limit_plans), (AgentMode::Arrived, 0));
    assert!(d.max_tracking_error_nu <= cut + 2e-4, "{} vs its cut {cut}", d.max_tracking_error_nu);
    assert!(d.saturated_s < 0.5, "{} s at the limit", d.saturated_s);

    let mut abrupt = drone();
    let line = Trajectory::line(abrupt.start, abrupt.goal, 32, 10.0).expect("line");
    let plan = Plan { trajectory: to_rows(&line), ..follow(1, 1.0, abrupt.start) };
    abrupt.on_plan(&plan, 0.5);
    fly(&mut abrupt, 0.5, 20.0);
    assert_eq!(abrupt.over_limit_plans, 1);
    assert!(abrupt.saturated_s > 1.0, "{} s at the limit", abrupt.saturated_s);
    assert!(abrupt.max_tracking_error_nu > 10.0 * d.max_tracking_error_nu, "{}", abrupt.max_tracking_error_nu);
    assert_eq!(abrupt.mode, AgentMode::Arrived, "it still gets there, and stops");
}

/// A hold with rows is flown as a braking to rest along them, within the airframe's
/// limits, and declared in the drone's intent; without rows, a drone in full flight told to
/// hover where it is cannot stop there: it overshoots (what the rows are for).
#[test]
fn a_hold_with_rows_brakes_along_them_and_a_hold_in_place_overshoots() {
    let held = |rows: bool| {
        let mut d = drone();
        let first = follow(1, 1.0, d.start);
        d.on_plan(&first, 0.5);
        fly(&mut d, 0.5, 4.5);
        // At 5 s it flies at 0.16 nu/s (the plan's speed there).
        let own =
            ntm_common::TimedTrajectory { time_base_s: 1.0, trajectory: from_rows(&first.trajectory).expect("rows") };
        let braking = brake_along(&own.remainder(5.0, 5.0), 0.1, 0.25).expect("moving");
        let hold = Plan {
            action: PlanAction::Hold,
            valid: false,
            trajectory: if rows { to_rows(&braking) } else { Vec::new() },
            ..follow(2, 5.0, d.start)
        };
        assert_eq!(d.on_plan(&hold, 4.5), Reaction::IntentChanged);
        fly(&mut d, 4.5, 15.0);
        assert_eq!((d.mode, d.holds, d.plan_seq()), (AgentMode::Holding, 1, None));
        (d, braking)
    };
    let (mut braked, braking) = held(true);
    assert_eq!(braked.over_limit_plans, 0);
    let cut = profile(&braking, Vector::new(0.16, 0.0, 0.0)).max_corner_cut_nu;
    assert!(braked.max_tracking_error_nu <= cut + 2e-3, "{} nu off", braked.max_tracking_error_nu);
    assert!((braked.position - braking.last().position).norm() < 1e-3 && braked.velocity.norm() < 1e-3);
    let intent = braked.intent(15.0);
    assert_eq!((intent.time_base_s, intent.trajectory), (5.0, to_rows(&braking)), "it declares the braking");
    let (in_place, _) = held(false);
    assert!(in_place.max_tracking_error_nu > 0.03, "{} nu past its hover", in_place.max_tracking_error_nu);
}

/// On its pad, a drone told to hold before the take-off it was sent stays there, the rows
/// of the hold or not (a hold on the ground keeps it there, WIRE.md), and so does what it
/// declares: a later plan that starts along those rows does not start where it is, and is
/// refused; one from its pad is flown. (It took the rows as its motion and stayed down,
/// then took such a plan and flew from its pad to catch it up: 22 and 116 collisions in two
/// runs of 1,024 drones.)
#[test]
fn a_hold_before_a_take_off_keeps_the_drone_on_its_pad_whatever_its_rows() {
    let mut d = drone();
    let take_off = follow(1, 4.0, d.start);
    d.on_plan(&take_off, 0.5);
    let rows =
        ntm_common::TimedTrajectory { time_base_s: 2.0, trajectory: from_rows(&take_off.trajectory).expect("rows") };
    let hold = Plan {
        action: PlanAction::Hold,
        valid: false,
        trajectory: take_off.trajectory.clone(),
        ..follow(2, 2.0, d.start)
    };
    assert_eq!(d.on_plan(&hold, 1.0), Reaction::IntentChanged);
    assert!(!fly(&mut d, 1.0, 8.0), "it never leaves its pad");
    assert_eq!((d.mode, d.position, d.holds), (AgentMode::Waiting, d.start, 1));
    let intent = d.intent(8.0);
    assert!(intent.grounded);
    assert_eq!(from_rows(&intent.trajectory).expect("rows").first().position, d.start);
    let along = follow(3, 9.0, rows.position_at(9.0));
    assert_eq!(d.on_plan(&along, 8.0), Reaction::IntentChanged);
    assert_eq!(d.stale_refused, 1);
    assert_eq!(d.on_plan(&follow(4, 9.0, d.start), 8.0), Reaction::IntentChanged);
    assert!(fly(&mut d, 8.0, 10.0));
    assert_eq!((d.mode, d.stale_refused), (AgentMode::Flying, 1));

    // A hold that comes after the take-off has begun brakes along its rows.
    let mut flying = drone();
    flying.on_plan(&take_off, 0.5);
    let own =
        ntm_common::TimedTrajectory { time_base_s: 4.0, trajectory: from_rows(&take_off.trajectory).expect("rows") };
    let braking = brake_along(&own.remainder(8.0, 8.0), 0.1, 0.25).expect("moving");
    let late_hold =
        Plan { action: PlanAction::Hold, valid: false, trajectory: to_rows(&braking), ..follow(2, 8.0, d.start) };
    assert_eq!(flying.on_plan(&late_hold, 1.0), Reaction::IntentChanged);
    assert!(fly(&mut flying, 1.0, 20.0));
    assert_eq!(flying.mode, AgentMode::Holding);
    assert!((flying.position - braking.last().position).norm() < 1e-3);
}

/// A plan is gated with the drone landing at its end. A drone whose goal moved in flight
/// and whose new plan has not come by then lands at its plan's end all the same (hovering
/// there would stand where others were cleared to pass once it was gone), tells the
/// fleet from the ground, and takes off from there when a plan to its new goal comes.
#[test]
fn a_drone_whose_goal_moved_lands_at_its_plans_end_until_a_plan_to_the_new_goal_comes() {
    let mut d = drone();
    let first = follow(1, 1.0, d.start);
    d.on_plan(&first, 0.5);
    fly(&mut d, 0.5, 3.0);
    // Sent back to its start; no plan answers before plan 1 ends (at 11 s).
    d.goal = d.start;
    assert!(fly(&mut d, 3.0, 11.5));
    let end = from_rows(&first.trajectory).expect("rows").last().position;
    assert!(!fly(&mut d, 11.5, 20.0), "out of the airspace once it has landed");
    assert_eq!((d.mode, d.position, d.landings), (AgentMode::Waiting, end, 1));
    assert!(d.on_mission(), "landed short of its goal, not arrived");
    assert!(d.take_landing(), "to be told at once");
    assert!(!d.take_landing(), "once");
    let intent = d.intent(20.0);
    assert!(intent.grounded);
    assert_eq!(from_rows(&intent.trajectory).expect("rows").first().position, end);
    assert_eq!((intent.start, intent.goal), (ntm_wire::from_point(&d.start), ntm_wire::from_point(&d.start)));

    // A plan from there to the new goal takes it up, and it arrives (no second landing).
    let back = Trajectory::along_path_timed(&[end, d.start], 32, 0.0, 10.0, ramped_progress(0.0, 0.5)).expect("line");
    let plan = Plan { trajectory: to_rows(&back), ..follow(2, 21.0, end) };
    assert_eq!(d.on_plan(&plan, 20.5), Reaction::IntentChanged);
    assert!(fly(&mut d, 20.5, 33.0));
    assert_eq!((d.mode, d.landings), (AgentMode::Arrived, 1));
    assert!((d.position - d.start).norm() < 2e-3);
}

/// A drone whose plan ends where its goal is arrives there (and never counts a landing),
/// out of the airspace within the time the coordinator keeps the plan's end clear (its last
/// segment and `LANDING_S`, WIRE.md).
#[test]
fn a_drone_at_its_plans_end_at_its_goal_arrives() {
    let mut d = drone();
    d.on_plan(&follow(1, 1.0, d.start), 0.5);
    fly(&mut d, 0.5, 1.0 + 10.0 + 10.0 / 32.0 + f64::from(LANDING_S));
    assert_eq!((d.mode, d.landings), (AgentMode::Arrived, 0));
    assert!(!d.take_landing());
}
