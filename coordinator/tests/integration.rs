//! The coordinator's planning rounds, its safety gate and its fleet state, without the
//! network: known answers on Building Forest, above the roofs (z = 0.9 nu) where only the
//! agents can be in the way. At the end, the coordinator run on an in-process Zenoh
//! fabric: what its plan service counts.

use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};

use ntm_common::kinematics::{profile, ramped_progress};
use ntm_common::metrics::{CheckMode, closest_approach_nu, env_collides};
use ntm_common::{Point, TimedTrajectory, Trajectory, Vector};
use ntm_coordinator::fleet::{FleetState, LOST_GRACE_S, LOST_MAX};
use ntm_coordinator::planner::{
    AgentDecision, Decision, GateAgent, GateVerdict, Grouping, LANDING_S, Planner, PlannerSettings, RoundAgent,
    RoundOutcome, landing_held,
};
use ntm_coordinator::{CoordinatorConfig, ModelChoice};
use ntm_net::{self as net, ZenohArgs};
use ntm_wire::{self as wire, AgentIntent, FleetKeys, Id, Limits, RejectReason, Rejection, WIRE_VERSION};
use tokio_util::sync::CancellationToken;
use zenoh::sample::SampleKind;

/// The tests' configuration on fleet `fleet`: the bundled model, a 150 ms round budget.
fn config(fleet: &str) -> CoordinatorConfig {
    CoordinatorConfig {
        env: "building_forest".into(),
        geo_origin: None,
        fleet: Id::try_from(fleet).expect("id"),
        id: Id::try_from("c").expect("id"),
        model: ModelChoice::Bundled,
        settings: PlannerSettings::default(),
        lead_s: 0.2,
        round_budget: Duration::from_millis(150),
        period: Duration::from_millis(500),
        rank: 0,
        regions: None,
    }
}

/// The planner, loaded once per test binary (seconds); shared, for a running coordinator.
fn shared_planner() -> &'static Arc<Planner> {
    static P: OnceLock<Arc<Planner>> = OnceLock::new();
    P.get_or_init(|| Arc::new(ntm_coordinator::load_planner(&config("t")).expect("planner")))
}

fn planner() -> &'static Planner {
    shared_planner()
}

fn agent(id: &str, start: Point, goal: Point, grounded: bool) -> RoundAgent {
    RoundAgent {
        id: Id::try_from(id).expect("id"),
        goal,
        committed: TimedTrajectory::hover(start, 0.0, 1.0),
        following: None,
        failures: 0,
        grounded,
        unconfirmed: false,
        prior: None,
        take_off_s: None,
    }
}

/// An agent hovering in the air at `at` on a plan of ours: no plan can end there.
fn sitter(at: Point) -> RoundAgent {
    RoundAgent { following: Some(1), ..agent("sitter", at, at, false) }
}

/// A drone flying a path of its own, `own` (from mission time 0), from `from` toward `goal`.
fn flying_own(from: Point, goal: Point, own: Trajectory) -> RoundAgent {
    RoundAgent { committed: TimedTrajectory { time_base_s: 0.0, trajectory: own }, ..agent("mover", from, goal, false) }
}

/// An agent far away whose latest plan is unanswered, and whose prior (the motion it may
/// still fly) crosses `meet` along `across` at t = 6 s (from 0.4 nu before it at t = 2 s
/// to 0.4 nu after it at 10 s).
fn unanswered_crossing(meet: Point, across: Vector) -> RoundAgent {
    let prior = TimedTrajectory {
        time_base_s: 2.0,
        trajectory: Trajectory::line(meet - across * 0.4, meet + across * 0.4, 16, 8.0).expect("line"),
    };
    let far = Point::new(0.5, -0.5, 0.9);
    RoundAgent { following: Some(2), unconfirmed: true, prior: Some(prior), ..agent("unanswered", far, far, false) }
}

/// A drone on its pad 0.4 nu before `through` along `across`, sent up (plan 1, its take-off
/// at t = 4 s) on a line through that point at t = 8 s to 0.4 nu after it;
/// `take_off_s` as the fleet state knows it.
fn take_off_through(through: Point, across: Vector, take_off_s: Option<f64>) -> RoundAgent {
    let (pad, end) = (through - across * 0.4, through + across * 0.4);
    let line = TimedTrajectory { time_base_s: 4.0, trajectory: Trajectory::line(pad, end, 16, 8.0).expect("line") };
    RoundAgent {
        committed: TimedTrajectory::hover(pad, 0.0, 4.0).followed_by(&line, 0.0),
        following: Some(1),
        take_off_s,
        ..agent("take-off", pad, end, false)
    }
}

/// Where a drone flying `speed_nu_per_s` from `from` along `direction` since t = 0 comes
/// to rest when it brakes from t0 = 1 s at 70 % of the acceleration limit: v² / 2a past
/// where it is then.
fn braked_stop(p: &Planner, from: Point, direction: Vector, speed_nu_per_s: f32) -> Point {
    let stop_nu = speed_nu_per_s.powi(2) / (2.0 * 0.7 * p.settings().max_acceleration_nu_per_s2);
    from + direction * (speed_nu_per_s + stop_nu)
}

/// What agent `i` is told in `out`, if anything.
fn decision_of(out: &RoundOutcome, i: usize) -> Option<Decision> {
    out.decisions.iter().find(|d| d.index == i).map(|d| d.decision.clone())
}

/// Every `follow` decision passes the continuous checks against every other agent's
/// motion (a held agent's: its hold's), recomputed here, and keeps the kinematic limits
/// from the velocity its agent's committed motion has at `t0`.
fn assert_follows_are_safe(p: &Planner, agents: &[RoundAgent], t0: f64, decisions: &[AgentDecision]) {
    let th = p.settings().thresholds;
    let plans: Vec<(usize, &TimedTrajectory)> = decisions
        .iter()
        .filter_map(|d| if let Decision::Follow(t) = &d.decision { Some((d.index, t)) } else { None })
        .collect();
    for (i, plan) in &plans {
        let c = &agents[*i].committed;
        let entry = c.trajectory.velocity_at((t0 - c.time_base_s) as f32);
        let flown = profile(&plan.trajectory, entry);
        assert!(p.settings().limits().admits(&flown), "{i} from {entry:?}: {flown:?}");
        assert!(!env_collides(
            &plan.trajectory,
            p.sdf(),
            &p.scene().bounds,
            th.safety_distance_nu,
            CheckMode::Continuous
        ));
        for (k, other) in &plans {
            if k > i {
                let d = closest_approach_nu(&plan.trajectory, &other.trajectory).expect("overlap");
                assert!(d >= th.inter_distance_nu, "{i} and {k} come {d} nu close");
            }
        }
        for (k, a) in agents.iter().enumerate() {
            if !plans.iter().any(|(j, _)| *j == k) && !a.grounded {
                // What it flies: its hold's motion if it was told to hold, else its own.
                let held = decisions.iter().find_map(|d| match &d.decision {
                    Decision::Hold(m) if d.index == k => Some(m),
                    _ => None,
                });
                let motion = held.unwrap_or(&a.committed).remainder(t0, t0 + 100.0);
                let d = closest_approach_nu(&plan.trajectory, &motion).expect("overlap");
                assert!(d >= th.inter_distance_nu, "{i} comes {d} nu close to fixed {k}");
            }
        }
    }
}

#[test]
fn head_on_agents_are_separated() {
    let p = planner();
    let (a, b) = (Point::new(-0.6, 0.0, 0.9), Point::new(0.6, 0.0, 0.9));
    let agents = vec![agent("a", a, b, true), agent("b", b, a, true)];
    let out = p.round(&agents, 1.0, None).expect("round");
    assert_eq!(out.decisions.len(), 2);
    assert!(out.decisions.iter().all(|d| matches!(d.decision, Decision::Follow(_))), "{:?}", out.decisions);
    assert_eq!(out.conflicts_after, 0);
    assert_follows_are_safe(p, &agents, 1.0, &out.decisions);
    // The straight lines would have met in the middle: the plans do not.
    for AgentDecision { index: i, decision, .. } in &out.decisions {
        let Decision::Follow(t) = decision else { unreachable!() };
        assert_eq!(t.time_base_s, 1.0);
        assert!((t.trajectory.first().position - agents[*i].committed.trajectory.first().position).norm() < 1e-6);
        assert!((t.trajectory.last().position - agents[*i].goal).norm() < 1e-6);
    }
}

/// Two drones flying their own straight paths at 0.1 nu/s towards each other: replanned in
/// flight, their plans start from the velocity they have (no turn on the spot), keep the
/// limits and miss each other.
#[test]
fn drones_replanned_in_flight_get_plans_they_can_fly_from_their_velocity() {
    let p = planner();
    let (a, b) = (Point::new(-0.6, 0.05, 0.9), Point::new(0.6, 0.05, 0.9));
    let flying = |id: &str, from: Point, to: Point| RoundAgent {
        committed: TimedTrajectory {
            time_base_s: 0.0,
            trajectory: Trajectory::line(from, to, 12, 12.0).expect("line"),
        },
        ..agent(id, from, to, false)
    };
    let agents = vec![flying("a", a, b), flying("b", b, a)];
    let out = p.round(&agents, 1.0, None).expect("round");
    assert!(out.decisions.iter().all(|d| matches!(d.decision, Decision::Follow(_))), "{:?}", out.decisions);
    assert_follows_are_safe(p, &agents, 1.0, &out.decisions);
    for d in &out.decisions {
        let Decision::Follow(t) = &d.decision else { unreachable!() };
        let first = t.trajectory.velocity_at(0.0);
        assert!(first.x.abs() > 0.05, "it flies on at first, it does not stop: {first:?}");
    }
}

#[test]
fn an_airborne_agent_on_the_goal_makes_the_other_hold() {
    let p = planner();
    let goal = Point::new(0.5, 0.5, 0.9);
    // "sitter" hovers in the air exactly at the other's goal: no plan can end there.
    let sitter = sitter(goal);
    let mover = agent("mover", Point::new(-0.5, -0.5, 0.9), goal, true);
    let agents = vec![sitter, mover];
    let out = p.round(&agents, 1.0, None).expect("round");
    assert!(matches!(decision_of(&out, 1), Some(Decision::Hold(_))), "{:?}", out.decisions);
    assert_follows_are_safe(p, &agents, 1.0, &out.decisions);
}

/// A drone flying a path of its own (not one of our plans) that cannot be planned is told
/// to hold. It cannot stop on the spot (stopping from 0.1 nu/s at the acceleration limit
/// takes 0.1 nu, twice the inter-agent distance), so the hold brakes along its path to
/// rest within the limits, and the others' plans keep clear of that motion.
#[test]
fn a_drone_flying_its_own_path_that_must_hold_brakes_along_it() {
    let p = planner();
    let goal = Point::new(0.5, 0.5, 0.9);
    let sitter = sitter(goal);
    let from = Point::new(-0.5, -0.5, 0.9);
    // Its own straight line to its goal (the sitter's place) at 0.1 nu/s.
    let mover = flying_own(from, goal, Trajectory::line(from, goal, 20, 2f32.sqrt() * 10.0).expect("line"));
    let agents = vec![sitter, mover.clone()];
    let out = p.round(&agents, 1.0, None).expect("round");
    let Some(Decision::Hold(hold)) = out.decisions.iter().find(|d| d.index == 1).map(|d| &d.decision) else {
        panic!("the mover holds: {:?}", out.decisions);
    };
    assert_eq!(hold.time_base_s, 1.0);
    let (here, direction) = (mover.committed.position_at(1.0), (goal - from).normalize());
    assert!((hold.trajectory.first().position - here).norm() < 1e-6);
    // Braking at 70 % of the limit: v² / 2a further along its line, at rest there.
    let stop_nu = 0.1f32.powi(2) / (2.0 * 0.7 * p.settings().max_acceleration_nu_per_s2);
    assert!(
        (hold.trajectory.last().position - (here + direction * stop_nu)).norm() < 1e-4,
        "{:?}",
        hold.trajectory.last()
    );
    let flown = profile(&hold.trajectory, direction * 0.1);
    assert!(p.settings().limits().admits(&flown), "{flown:?}");
    assert_follows_are_safe(p, &agents, 1.0, &out.decisions);
    // Hovering instead, the hold is that hover: no braking to do.
    let hovering = agent("mover", mover.committed.position_at(1.0), goal, false);
    let out = p.round(&[agents[0].clone(), hovering], 1.0, None).expect("round");
    assert!(
        matches!(&out.decisions[0].decision, Decision::Hold(m) if m.trajectory.is_stationary()),
        "{:?}",
        out.decisions
    );
}

/// A drone flying a path of its own that is clear of every committed motion, and that no
/// plan can be cleared for, keeps flying it: nothing is sent. Braking instead would leave
/// it hovering where a fixed plan, cleared against the path it flies, crosses later. Its
/// own path crossing the motion another agent may still fly (a prior: its latest plan is
/// unanswered) is not clear: then it holds.
#[test]
fn a_drone_on_a_clear_path_of_its_own_keeps_it_rather_than_stop_in_a_committed_plan() {
    let p = planner();
    let goal = Point::new(0.5, 0.5, 0.9);
    let sitter = sitter(goal);
    let from = Point::new(-0.5, -0.5, 0.9);
    let direction = (goal - from).normalize();
    let perpendicular = Vector::new(1.0, -1.0, 0.0).normalize();
    // Its own line, at 0.1 nu/s, ending 0.42 nu short of its goal (the sitter's place).
    let end = from + direction * 0.99;
    let mover = flying_own(from, goal, Trajectory::line(from, end, 20, 9.9).expect("line"));
    let stop = braked_stop(p, from, direction, 0.1);
    // A fixed plan across its line through that point at t = 8 s, when the mover is 0.56
    // nu further on.
    let (c0, c1) = (stop - perpendicular * 0.4, stop + perpendicular * 0.4);
    let crosser = RoundAgent {
        committed: TimedTrajectory { time_base_s: 4.0, trajectory: Trajectory::line(c0, c1, 16, 8.0).expect("line") },
        following: Some(1),
        ..agent("crosser", c0, c1, false)
    };
    let agents = vec![sitter.clone(), mover.clone(), crosser.clone()];
    let out = p.round(&agents, 1.0, None).expect("round");
    assert_eq!(decision_of(&out, 1), Some(Decision::KeepOwnPath), "{:?}", out.decisions);
    assert_eq!(decision_of(&out, 2), None, "the crosser keeps its plan: {:?}", out.decisions);
    assert_eq!(out.conflicts_after, 0, "what everyone flies after the round is clear");
    assert_follows_are_safe(p, &agents, 1.0, &out.decisions);
    // An agent whose latest plan is unanswered may still fly its prior, which crosses the
    // mover's line at t = 6 s where the mover is then: the mover's path is not clear.
    let unanswered = unanswered_crossing(from + direction * 0.6, perpendicular);
    let agents = vec![sitter.clone(), mover.clone(), unanswered.clone()];
    let out = p.round(&agents, 1.0, None).expect("round");
    assert!(
        matches!(decision_of(&out, 1), Some(Decision::Hold(h)) if !h.trajectory.is_stationary()),
        "{:?}",
        out.decisions
    );
    // The same with the crosser's fixed plan through the point the braking would stop at:
    // that braking would be in the crosser's way for sure, the prior may not be flown, so
    // the mover keeps its own path (its only conflict is with the prior).
    let agents = vec![sitter, mover, unanswered, crosser];
    let out = p.round(&agents, 1.0, None).expect("round");
    assert_eq!(decision_of(&out, 1), Some(Decision::KeepOwnPath), "{:?}", out.decisions);
    assert_eq!(decision_of(&out, 3), None, "the crosser keeps its plan: {:?}", out.decisions);
}

/// Two drones on plans of ours found in conflict (seen at 1,024 drones: drone A's goal
/// moved before it arrived, so it hovers at the end of its plan, where B's plan, cleared
/// while A was to land there, passes), and no plan can be cleared for either (their goals
/// are taken): keeping both plans (keep_last) meets; one of them brakes along its plan
/// instead, and what both fly after the round is clear. The agents' order does not decide
/// whether that happens. When a plan can be cleared for one, the other keeps its own.
#[test]
fn two_plans_found_in_conflict_are_not_both_kept_when_neither_can_be_replanned() {
    let p = planner();
    let on_plan = |id: &str, from: Point, to: Point, duration_s: f32, goal: Point| RoundAgent {
        committed: TimedTrajectory {
            time_base_s: 0.0,
            trajectory: Trajectory::line(from, to, 16, duration_s).expect("line"),
        },
        following: Some(1),
        ..agent(id, from, goal, false)
    };
    let (goal_a, goal_b) = (Point::new(0.6, 0.6, 0.9), Point::new(-0.6, 0.6, 0.9));
    // A's plan ends at (0, 0) at t = 6 s, at 0.1 nu/s; B's crosses there at t = 9 s.
    let a = on_plan("a", Point::new(-0.6, 0.0, 0.9), Point::new(0.0, 0.0, 0.9), 6.0, goal_a);
    let b = on_plan("b", Point::new(0.0, -0.9, 0.9), Point::new(0.0, 0.6, 0.9), 15.0, goal_b);
    for agents in [
        vec![sitter(goal_a), sitter(goal_b), a.clone(), b.clone()],
        vec![sitter(goal_a), sitter(goal_b), b.clone(), a.clone()],
    ] {
        let out = p.round(&agents, 1.0, None).expect("round");
        assert_eq!(out.conflicts_before, 1);
        let told: Vec<Decision> = [2, 3].map(|i| decision_of(&out, i).expect("replanned")).to_vec();
        let brakes = |d: &Decision| matches!(d, Decision::Hold(h) if !h.trajectory.is_stationary());
        assert_eq!(told.iter().filter(|d| brakes(d)).count(), 1, "one brakes: {told:?}");
        assert_eq!(told.iter().filter(|d| matches!(d, Decision::KeepLast(1))).count(), 1, "{told:?}");
        assert_eq!(out.conflicts_after, 0, "what everyone flies after the round is clear: {told:?}");
        assert_follows_are_safe(p, &agents, 1.0, &out.decisions);
    }
    // A's new goal free, on along its line: its plan passes the gate, clear of B's plan,
    // and B keeps its plan (braking it would only stop it).
    let a_on = RoundAgent { goal: Point::new(0.6, 0.0, 0.9), ..a };
    let agents = vec![sitter(goal_b), b, a_on];
    let out = p.round(&agents, 1.0, None).expect("round");
    assert!(matches!(decision_of(&out, 2), Some(Decision::Follow(_))), "{:?}", out.decisions);
    assert_eq!(decision_of(&out, 1), Some(Decision::KeepLast(1)), "{:?}", out.decisions);
    assert_eq!(out.conflicts_after, 0);
    assert_follows_are_safe(p, &agents, 1.0, &out.decisions);
}

/// A drone flying a path of its own that must hold (its path ends at another's place),
/// whose braking stops where a take-off not yet begun will pass: the take-off is held on
/// its pad (a hover from the round's start, which replaces it), and nothing committed
/// meets. A take-off whose start is not known to come after the round's start, or has
/// come, cannot be held: then the drone flies on along its path past the take-off's line
/// and brakes there. A take-off is held only for a braking that is flown: not when the
/// drone's own plan passes the gate.
#[test]
fn a_take_off_not_yet_begun_is_held_on_its_pad_for_a_braking_that_needs_its_place() {
    let p = planner();
    let goal = Point::new(0.5, 0.5, 0.9);
    let from = Point::new(-0.5, -0.5, 0.9);
    let direction = (goal - from).normalize();
    let perpendicular = Vector::new(1.0, -1.0, 0.0).normalize();
    let mover = flying_own(from, goal, Trajectory::line(from, goal, 20, 2f32.sqrt() * 10.0).expect("line"));
    let stop = braked_stop(p, from, direction, 0.1);
    // A take-off from 0.4 nu beside that point, at t = 4 s, through it at t = 8 s.
    let take_off = |take_off_s: Option<f64>| take_off_through(stop, perpendicular, take_off_s);
    let pad = take_off(None).committed.trajectory.first().position;
    let agents = vec![sitter(goal), mover.clone(), take_off(Some(4.0))];
    let out = p.round(&agents, 1.0, None).expect("round");
    assert!(
        matches!(decision_of(&out, 1), Some(Decision::Hold(h)) if !h.trajectory.is_stationary()),
        "{:?}",
        out.decisions
    );
    let held = out.decisions.iter().find(|d| d.index == 2).expect("the take-off is told");
    let Decision::Hold(hover) = &held.decision else { panic!("{held:?}") };
    assert_eq!((hover.time_base_s, held.verdict), (1.0, GateVerdict::Fixed));
    assert!(hover.trajectory.is_stationary() && (hover.trajectory.first().position - pad).norm() < 1e-6);
    assert_eq!(out.conflicts_after, 0);
    assert_follows_are_safe(p, &agents, 1.0, &out.decisions);
    // Then neither the braking (into the take-off) nor the path (into the sitter) fits:
    // the mover flies on past the take-off's line and brakes there.
    for unknown_or_begun in [None, Some(0.5)] {
        let agents = vec![sitter(goal), mover.clone(), take_off(unknown_or_begun)];
        let out = p.round(&agents, 1.0, None).expect("round");
        assert_eq!(decision_of(&out, 2), None, "{:?}", out.decisions);
        let Some(Decision::Hold(later)) = decision_of(&out, 1) else { panic!("{:?}", out.decisions) };
        let past_nu = (later.trajectory.last().position - stop).dot(&direction);
        assert!(past_nu > p.gate_thresholds().inter_distance_nu, "stops {past_nu} nu past the braking's stop");
        assert_eq!(out.conflicts_after, 0);
    }
    // A mover at 0.05 nu/s whose path crosses a prior (so it would brake), with its goal
    // free: its plan passes the gate, so nobody flies that braking and the take-off is
    // not held.
    let slow = flying_own(from, goal, Trajectory::line(from, goal, 20, 2f32.sqrt() * 20.0).expect("line"));
    let stop = braked_stop(p, from, direction, 0.05);
    let take_off = take_off_through(stop, perpendicular, Some(4.0));
    // The prior crosses its path at t = 6 s, 0.3 nu along, where the slow mover is then.
    let unanswered = unanswered_crossing(from + direction * 0.3, perpendicular);
    // With its goal taken, it brakes and the take-off is held; with it free, neither.
    let agents = vec![unanswered.clone(), slow.clone(), take_off.clone(), sitter(goal)];
    let out = p.round(&agents, 1.0, None).expect("round");
    assert!(
        matches!(decision_of(&out, 1), Some(Decision::Hold(h)) if !h.trajectory.is_stationary()),
        "{:?}",
        out.decisions
    );
    assert!(matches!(decision_of(&out, 2), Some(Decision::Hold(_))), "{:?}", out.decisions);
    let agents = vec![unanswered, slow, take_off];
    let out = p.round(&agents, 1.0, None).expect("round");
    assert!(matches!(decision_of(&out, 1), Some(Decision::Follow(_))), "{:?}", out.decisions);
    assert_eq!(decision_of(&out, 2), None, "{:?}", out.decisions);
    assert_follows_are_safe(p, &agents, 1.0, &out.decisions);
}

/// A take-off not yet begun whose plan fails and whose fallbacks both meet a committed
/// motion (a drone hovering beside its pad) is held on its pad: on the ground a hold keeps
/// a drone there whatever its rows (WIRE.md), so no braking later along the take-off is
/// sent (the drone would stay down while the coordinator took it to fly it).
#[test]
fn a_take_off_not_yet_begun_that_nothing_fits_is_held_on_its_pad() {
    let p = planner();
    let take_off = take_off_through(Point::new(0.0, -0.3, 0.9), Vector::new(1.0, 0.0, 0.0), Some(4.0));
    let pad = take_off.committed.trajectory.first().position;
    let moved = RoundAgent { goal: Point::new(-0.4, 0.4, 0.9), ..take_off };
    // Hovering 0.03 nu beside the pad; its latest plan is unanswered, so it is not replanned.
    let at = pad + Vector::new(0.0, 0.03, 0.0);
    let beside = RoundAgent { following: Some(2), unconfirmed: true, ..agent("beside", at, at, false) };
    let out = p.round(&[moved, beside], 1.0, None).expect("round");
    let Some(Decision::Hold(hold)) = decision_of(&out, 0) else { panic!("{:?}", out.decisions) };
    assert_eq!(hold.time_base_s, 1.0);
    assert!(hold.trajectory.is_stationary() && (hold.trajectory.first().position - pad).norm() < 1e-6, "{hold:?}");
    assert_eq!(decision_of(&out, 1), None, "{:?}", out.decisions);
}

/// A take-off from a pad that another drone's plan passes over at the round's start,
/// moving away, waits: it would start in collision, whatever the other does next.
#[test]
fn a_take_off_waits_while_a_drone_passes_over_its_pad() {
    let p = planner();
    let pad = Point::new(0.0, -0.5, 0.9);
    let passing = RoundAgent {
        committed: TimedTrajectory {
            time_base_s: 0.0,
            trajectory: Trajectory::line(pad - Vector::x() * 0.1, pad + Vector::x() * 0.5, 16, 6.0).expect("line"),
        },
        following: Some(1),
        ..agent("passing", pad, pad + Vector::x() * 0.5, false)
    };
    let agents = vec![passing, agent("waiting", pad, pad + Vector::y() * 0.5, true)];
    let out = p.round(&agents, 1.0, None).expect("round");
    assert!(matches!(decision_of(&out, 1), Some(Decision::Hold(_))), "{:?}", out.decisions);
}

#[test]
fn agents_flying_safe_plans_are_kept_and_a_quiet_fleet_is_a_noop() {
    let p = planner();
    let agents = vec![
        agent("a", Point::new(-0.6, -0.6, 0.9), Point::new(0.6, -0.6, 0.9), true),
        agent("b", Point::new(-0.6, 0.6, 0.9), Point::new(0.6, 0.6, 0.9), true),
    ];
    let out = p.round(&agents, 1.0, None).expect("round");
    let mut flying = agents.clone();
    for (seq, d) in out.decisions.iter().enumerate() {
        let Decision::Follow(t) = &d.decision else { panic!("{d:?}") };
        flying[d.index].committed = t.clone();
        flying[d.index].following = Some(seq as u64 + 1);
        flying[d.index].grounded = false;
    }
    let again = p.round(&flying, 2.0, None).expect("round");
    assert!(again.is_noop(), "{:?}", again.decisions);
    // A newcomer is planned around them; they are not replanned.
    flying.push(agent("c", Point::new(0.0, -0.8, 0.9), Point::new(0.0, 0.8, 0.9), true));
    let join = p.round(&flying, 3.0, None).expect("round");
    assert_eq!(join.decisions.iter().map(|d| d.index).collect::<Vec<_>>(), vec![2]);
    assert_follows_are_safe(p, &flying, 3.0, &join.decisions);
}

fn intent(agent: &str, seq: u64, start: Point, goal: Point) -> Vec<u8> {
    let p = |q: Point| [q.x, q.y, q.z].map(f64::from);
    let msg = AgentIntent {
        v: WIRE_VERSION,
        agent: Id::try_from(agent).expect("id"),
        seq,
        time_base_s: seq as f64,
        start: p(start),
        goal: p(goal),
        trajectory: vec![[0.0, p(start)[0], p(start)[1], p(start)[2]], [1.0, p(start)[0], p(start)[1], p(start)[2]]],
        grounded: true,
        plan_seq: None,
        late_by_s: None,
    };
    wire::encode(&msg).expect("encode")
}

#[test]
fn fleet_state_rejects_duplicates_and_ignores_stale_intents() {
    let p = planner();
    let keys = FleetKeys::new(&Id::try_from("t").expect("id"));
    let mut fleet = FleetState::new(keys.clone(), Limits::of(p.scene()), None);
    let a = Id::try_from("a").expect("id");
    let (s, g) = (Point::new(-0.5, 0.0, 0.9), Point::new(0.5, 0.0, 0.9));
    let now = Instant::now();
    fleet.on_liveliness(&keys.agent_alive(&a), true, Instant::now());
    fleet.on_intent(&keys.intent(&a), &intent("a", 2, s, g), p, now).expect("accepted");
    assert_eq!(fleet.round_agents().len(), 1);
    // An older intent changes nothing; another drone with the id is refused.
    fleet.dirty = false;
    fleet.on_intent(&keys.intent(&a), &intent("a", 1, s, Point::new(0.0, 0.5, 0.9)), p, now).expect("ignored");
    assert!(!fleet.dirty);
    assert!((fleet.round_agents()[0].goal - g).norm() < 1e-6);
    let dup = fleet.on_intent(&keys.intent(&a), &intent("a", 3, Point::new(0.0, -0.5, 0.9), g), p, now);
    assert_eq!(dup.expect_err("duplicate").reason, RejectReason::DuplicateAgent);
    // The key must name the payload's agent.
    let other = fleet.on_intent(&keys.intent(&Id::try_from("b").expect("id")), &intent("a", 4, s, g), p, now);
    assert_eq!(other.expect_err("mismatch").reason, RejectReason::Inconsistent);
    assert_eq!(fleet.rejected_total, 2);
    // Gone from its pad, the id is free again: a new drone may use it from elsewhere.
    fleet.on_liveliness(&keys.agent_alive(&a), false, Instant::now());
    assert!(fleet.round_agents().is_empty());
    fleet.on_liveliness(&keys.agent_alive(&a), true, Instant::now());
    fleet.on_intent(&keys.intent(&a), &intent("a", 1, Point::new(0.0, -0.5, 0.9), g), p, now).expect("a new drone");
}

#[test]
fn an_unanswered_plan_keeps_the_prior_motion_committed() {
    let p = planner();
    let goal = Point::new(0.5, 0.5, 0.9);
    // "sitter" was sent a plan away from the other's goal, but has not answered it: it may
    // still be hovering at that goal, so the other cannot be sent there, and it is not
    // replanned itself.
    let sitter = RoundAgent {
        following: Some(2),
        unconfirmed: true,
        prior: Some(TimedTrajectory::hover(goal, 0.0, 1.0)),
        ..agent("sitter", Point::new(-0.5, 0.5, 0.9), Point::new(-0.5, 0.5, 0.9), false)
    };
    let mover = agent("mover", Point::new(-0.5, -0.5, 0.9), goal, true);
    let agents = vec![sitter.clone(), mover.clone()];
    let out = p.round(&agents, 1.0, None).expect("round");
    assert_eq!(out.decisions.iter().map(|d| d.index).collect::<Vec<_>>(), vec![1], "{:?}", out.decisions);
    assert!(matches!(out.decisions[0].decision, Decision::Hold(_)), "{:?}", out.decisions);
    // Answered (no prior), the same goal is free.
    let answered = RoundAgent { unconfirmed: false, prior: None, ..sitter };
    let out = p.round(&[answered, mover], 1.0, None).expect("round");
    assert!(
        matches!(out.decisions.last(), Some(AgentDecision { index: 1, decision: Decision::Follow(_), .. })),
        "{:?}",
        out.decisions
    );
}

/// An intent of agent `a` flying `motion`, naming the plans it has seen.
fn intent_flying(seq: u64, motion: &TimedTrajectory, goal: Point, plan_seq: Option<u64>) -> Vec<u8> {
    intent_flying_from(motion.trajectory.first().position, seq, motion, goal, plan_seq)
}

/// [`intent_flying`] of an agent whose mission started at `start`.
fn intent_flying_from(start: Point, seq: u64, motion: &TimedTrajectory, goal: Point, plan_seq: Option<u64>) -> Vec<u8> {
    let msg = AgentIntent {
        v: WIRE_VERSION,
        agent: Id::try_from("a").expect("id"),
        seq,
        time_base_s: motion.time_base_s,
        start: wire::from_point(&start),
        goal: wire::from_point(&goal),
        trajectory: wire::to_rows(&motion.trajectory),
        grounded: false,
        plan_seq,
        late_by_s: None,
    };
    wire::encode(&msg).expect("encode")
}

#[test]
fn a_plan_stays_unconfirmed_until_the_agent_answers_it() {
    let p = planner();
    let keys = FleetKeys::new(&Id::try_from("t").expect("id"));
    let a = Id::try_from("a").expect("id");
    let (s, g) = (Point::new(-0.5, 0.0, 0.9), Point::new(0.5, 0.0, 0.9));
    let hovering = TimedTrajectory::hover(s, 1.0, 1.0);
    let plan =
        TimedTrajectory { time_base_s: 2.0, trajectory: ntm_common::Trajectory::line(s, g, 8, 10.0).expect("line") };
    let now = Instant::now();
    // Sends the plan to an airborne agent; returns the fleet and the round's view of it.
    let sent = || {
        let mut fleet = fleet_of_a_flying(&keys, &hovering, g);
        let agents = fleet.round_agents();
        let outcome = one_decision(2.0, Decision::Follow(plan.clone()), &plan, GateVerdict::Passed);
        let plans = fleet.apply(1, &agents, &outcome);
        assert_eq!(plans.len(), 1);
        fleet.dirty = false;
        fleet
    };
    let view = |fleet: &FleetState| fleet.round_agents().pop().expect("agent");

    let mut fleet = sent();
    let awaiting = view(&fleet);
    assert!(awaiting.unconfirmed);
    assert_eq!(awaiting.prior.as_ref(), Some(&hovering), "the hover it flew stays committed");
    // Until the plan takes effect it hovers (the clock is not known here: from the hover's start).
    let hover_then_plan = hovering.followed_by(&plan, f64::NEG_INFINITY);
    assert_eq!(awaiting.committed, hover_then_plan);
    // An intent sent before the plan reached the agent says nothing of it.
    fleet.on_intent(&keys.intent(&a), &intent_flying(2, &hovering, g, Some(0)), p, now).expect("accepted");
    assert!(view(&fleet).unconfirmed && !fleet.dirty);
    // The echo of the plan confirms it: it is followed, nothing to replan.
    fleet.on_intent(&keys.intent(&a), &intent_flying(3, &plan, g, Some(1)), p, now).expect("accepted");
    let confirmed = view(&fleet);
    assert!(!confirmed.unconfirmed && confirmed.prior.is_none() && !fleet.dirty);
    assert_eq!((confirmed.following, &confirmed.committed), (Some(1), &hover_then_plan));

    // Refused as late: what the agent still flies becomes the commitment, and it is replanned.
    let mut fleet = sent();
    fleet.on_intent(&keys.intent(&a), &intent_flying(2, &hovering, g, Some(1)), p, now).expect("accepted");
    let refused = view(&fleet);
    assert!(!refused.unconfirmed && refused.prior.is_none() && fleet.dirty);
    assert_eq!((refused.following, &refused.committed), (None, &hovering));

    // Following plan 1, it refuses plan 2: it still follows plan 1 (which a failed round
    // keeps, never swapping it for an ungated hover).
    let mut fleet = sent();
    fleet.on_intent(&keys.intent(&a), &intent_flying(2, &plan, g, Some(1)), p, now).expect("accepted");
    let second = TimedTrajectory { time_base_s: 4.0, trajectory: plan.remainder(4.0, 12.0) };
    let agents = fleet.round_agents();
    let outcome = one_decision(4.0, Decision::Follow(second.clone()), &second, GateVerdict::Passed);
    assert_eq!(fleet.apply(2, &agents, &outcome).len(), 1);
    fleet.on_intent(&keys.intent(&a), &intent_flying(3, &plan, g, Some(2)), p, now).expect("accepted");
    let kept = view(&fleet);
    assert!(!kept.unconfirmed && fleet.dirty);
    assert_eq!((kept.following, &kept.committed), (Some(1), &plan));
}

/// A drone whose goal moved in flight and whose plan ended before an answer came lands at
/// the plan's end (WIRE.md, *Plan*): until it says so it is airborne there, an obstacle;
/// once its intent says it is on the ground there, it is no obstacle and its take-off to
/// the new goal starts where it landed (its mission start unchanged).
#[test]
fn a_drone_landed_short_of_a_moved_goal_is_sent_up_from_where_it_landed() {
    let p = planner();
    let keys = FleetKeys::new(&Id::try_from("t").expect("id"));
    let a = Id::try_from("a").expect("id");
    let (s, g) = (Point::new(-0.5, 0.0, 0.9), Point::new(0.5, 0.0, 0.9));
    let plan =
        TimedTrajectory { time_base_s: 2.0, trajectory: ntm_common::Trajectory::line(s, g, 8, 10.0).expect("line") };
    let mut fleet = fleet_of_a_flying(&keys, &TimedTrajectory::hover(s, 1.0, 1.0), g);
    let agents = fleet.round_agents();
    fleet.apply(1, &agents, &one_decision(2.0, Decision::Follow(plan.clone()), &plan, GateVerdict::Passed));
    let now = Instant::now();
    fleet.on_intent(&keys.intent(&a), &intent_flying(2, &plan, g, Some(1)), p, now).expect("echo");
    // Sent back to its start: it flies on along plan 1, airborne.
    fleet.on_intent(&keys.intent(&a), &intent_flying_from(s, 3, &plan, s, Some(1)), p, now).expect("new goal");
    let moved = fleet.round_agents().pop().expect("agent");
    assert!(!moved.grounded && moved.following.is_none());
    // It landed at plan 1's end, short of its new goal.
    let landed = AgentIntent {
        v: WIRE_VERSION,
        agent: a.clone(),
        seq: 4,
        time_base_s: 13.0,
        start: wire::from_point(&s),
        goal: wire::from_point(&s),
        trajectory: wire::to_rows(&TimedTrajectory::hover(g, 0.0, 1.0).trajectory),
        grounded: true,
        plan_seq: Some(1),
        late_by_s: None,
    };
    fleet.on_intent(&keys.intent(&a), &wire::encode(&landed).expect("encode"), p, now).expect("accepted");
    let down = fleet.round_agents();
    assert!(down[0].grounded, "on the ground: no obstacle");
    assert!((down[0].committed.trajectory.first().position - g).norm() < 1e-6);
    let out = p.round(&down, 13.5, None).expect("round");
    let [AgentDecision { decision: Decision::Follow(up), .. }] = out.decisions.as_slice() else {
        panic!("{:?}", out.decisions)
    };
    assert!((up.trajectory.first().position - g).norm() < 1e-6, "from where it landed");
    assert!((up.trajectory.last().position - s).norm() < 1e-3, "to its new goal");
}

/// A braking hold goes out with its rows (a hover's without), is what the fleet state
/// commits the agent to, and is what a standby that hears the plan commits too. An agent
/// kept on its own path is told nothing; a hold is told again only when it changes what
/// the agent flies.
#[test]
fn a_braking_hold_is_sent_with_its_rows_and_committed_as_sent() {
    let keys = FleetKeys::new(&Id::try_from("t").expect("id"));
    let (s, g) = (Point::new(-0.5, 0.0, 0.9), Point::new(0.5, 0.0, 0.9));
    let own = TimedTrajectory { time_base_s: 1.0, trajectory: Trajectory::line(s, g, 10, 10.0).expect("line") };
    let braking = TimedTrajectory {
        time_base_s: 2.0,
        trajectory: ntm_common::kinematics::brake_along(&own.remainder(2.0, 2.0), 0.035, 0.25).expect("moving"),
    };
    assert!(!braking.trajectory.is_stationary());
    let fleet_flying = || fleet_of_a_flying(&keys, &own, g);
    let hold = |decision: Decision| one_decision(2.0, decision, &braking, GateVerdict::Conflicts);
    let mut fleet = fleet_flying();
    let agents = fleet.round_agents();
    let plans = fleet.apply(1, &agents, &hold(Decision::Hold(braking.clone())));
    assert_eq!(plans.len(), 1);
    assert_eq!((plans[0].action, plans[0].valid), (wire::PlanAction::Hold, false));
    assert_eq!(plans[0].trajectory, wire::to_rows(&braking.trajectory));
    // Its own line until the braking takes over (the clock is not known here: from the line's start).
    let own_then = |m: &TimedTrajectory| own.followed_by(m, f64::NEG_INFINITY);
    assert_eq!(fleet.round_agents()[0].committed, own_then(&braking));
    // A standby hears the plan: the same motion, from its rows.
    let mut standby = fleet_flying();
    standby.on_heard_plan(&plans[0], Instant::now());
    assert_eq!(standby.round_agents()[0].committed, own_then(&braking));
    // A hover goes out without rows.
    let hover = TimedTrajectory::hover(s, 2.0, 1.0);
    let mut fleet = fleet_flying();
    let plans = fleet.apply(1, &agents, &hold(Decision::Hold(hover.clone())));
    assert!(plans[0].trajectory.is_empty());
    assert_eq!(fleet.round_agents()[0].committed, own_then(&hover));
    // Its own path kept: nothing is sent, nothing committed changes, the failure counts.
    let mut fleet = fleet_flying();
    assert!(fleet.apply(1, &agents, &hold(Decision::KeepOwnPath)).is_empty());
    assert_eq!((fleet.round_agents()[0].failures, &fleet.round_agents()[0].committed), (1, &own));
    // A braking after that changes what it flies: it is told, and committed.
    let plans = fleet.apply(2, &agents, &hold(Decision::Hold(braking.clone())));
    assert_eq!((plans.len(), plans[0].seq), (1, 1));
    assert_eq!(fleet.round_agents()[0].committed, own_then(&braking));
    // The same braking again changes nothing it flies: not told twice.
    assert!(fleet.apply(3, &agents, &hold(Decision::Hold(braking.clone()))).is_empty());
    assert_eq!(fleet.round_agents()[0].failures, 3);
}

/// A drone on its pad sent up: rounds know when its take-off begins (the earliest time
/// base of the plans sent while it waits: the first takes it up), until a hold keeps it
/// down; a drone in the air has none.
#[test]
fn the_fleet_state_knows_when_a_take_off_begins_until_a_hold_keeps_the_drone_down() {
    let p = planner();
    let keys = FleetKeys::new(&Id::try_from("t").expect("id"));
    let a = Id::try_from("a").expect("id");
    let (s, g) = (Point::new(-0.5, 0.0, 0.9), Point::new(0.5, 0.0, 0.9));
    let mut fleet = FleetState::new(keys.clone(), Limits::of(p.scene()), None);
    fleet.on_liveliness(&keys.agent_alive(&a), true, Instant::now());
    fleet.on_intent(&keys.intent(&a), &intent("a", 1, s, g), p, Instant::now()).expect("accepted");
    let take_off_s = |fleet: &FleetState| fleet.round_agents()[0].take_off_s;
    assert_eq!(take_off_s(&fleet), None);
    let plan_at =
        |t_s: f64| TimedTrajectory { time_base_s: t_s, trajectory: Trajectory::line(s, g, 8, 10.0).expect("line") };
    let follow = |t_s: f64| one_decision(t_s, Decision::Follow(plan_at(t_s)), &plan_at(t_s), GateVerdict::Passed);
    let agents = fleet.round_agents();
    assert_eq!(fleet.apply(1, &agents, &follow(3.0)).len(), 1);
    assert_eq!(take_off_s(&fleet), Some(3.0));
    let agents = fleet.round_agents();
    assert_eq!(fleet.apply(2, &agents, &follow(4.0)).len(), 1);
    assert_eq!(take_off_s(&fleet), Some(3.0), "the first plan takes it up");
    let hover = TimedTrajectory::hover(s, 2.5, 1.0);
    let agents = fleet.round_agents();
    assert_eq!(
        fleet.apply(3, &agents, &one_decision(2.5, Decision::Hold(hover.clone()), &hover, GateVerdict::Fixed)).len(),
        1
    );
    assert_eq!(take_off_s(&fleet), None);
    // In the air: none.
    let mut fleet = fleet_of_a_flying(&keys, &plan_at(1.0), g);
    let agents = fleet.round_agents();
    assert_eq!(fleet.apply(1, &agents, &follow(3.0)).len(), 1);
    assert_eq!(take_off_s(&fleet), None);
}

/// A plan sent ahead of its time base: until it takes effect the agent flies what it flew,
/// and rounds see that (the lead-in) joined to the plan, through the plan's echo; once the
/// agent declares a motion of its own, that is what it flies.
#[test]
fn before_a_plan_takes_effect_the_round_sees_the_motion_before_it() {
    let p = planner();
    let keys = FleetKeys::new(&Id::try_from("t").expect("id"));
    let a = Id::try_from("a").expect("id");
    let (s, g) = (Point::new(-0.5, 0.0, 0.9), Point::new(0.5, 0.0, 0.9));
    // Its own line from mission time 1 s; our plan takes over at 4 s where the line is
    // then and turns towards y = 0.3.
    let own = TimedTrajectory { time_base_s: 1.0, trajectory: Trajectory::line(s, g, 10, 10.0).expect("line") };
    let at_4 = own.position_at(4.0);
    let plan = TimedTrajectory {
        time_base_s: 4.0,
        trajectory: Trajectory::line(at_4, Point::new(at_4.x, 0.3, 0.9), 6, 3.0).expect("line"),
    };
    let plan_end = plan.trajectory.last().position;
    let mut fleet = fleet_of_a_flying(&keys, &own, g);
    let agents = fleet.round_agents();
    let follow = one_decision(4.0, Decision::Follow(plan.clone()), &plan, GateVerdict::Passed);
    assert_eq!(fleet.apply(1, &agents, &follow).len(), 1);
    let seen = |fleet: &FleetState| fleet.round_agents().pop().expect("agent");
    let flies_line_then_plan = |m: &TimedTrajectory| {
        (0..=40).map(|k| 1.0 + 0.25 * f64::from(k)).all(|t| {
            let want = if t < 4.0 { own.position_at(t) } else { plan.position_at(t) };
            (m.position_at(t) - want).norm() < 1e-5
        })
    };
    let view = seen(&fleet);
    assert!(flies_line_then_plan(&view.committed), "{:?}", view.committed);
    assert_eq!(view.committed.start_s(), 1.0, "its motion starts where its line does, not at the plan");
    // Should the plan reach it late, it flies on along its line.
    assert_eq!(view.prior.as_ref(), Some(&own));
    // Its echo of the plan, ahead of the time base: the same.
    fleet
        .on_intent(&keys.intent(&a), &intent_flying_from(s, 2, &plan, plan_end, Some(1)), p, Instant::now())
        .expect("echo");
    let view = seen(&fleet);
    assert!(!view.unconfirmed);
    assert!(flies_line_then_plan(&view.committed), "{:?}", view.committed);
    // A motion of its own (it refused, or turned): that alone.
    let turned = TimedTrajectory {
        time_base_s: 2.0,
        trajectory: Trajectory::line(own.position_at(2.0), s, 4, 4.0).expect("line"),
    };
    fleet.on_intent(&keys.intent(&a), &intent_flying_from(s, 3, &turned, s, Some(1)), p, Instant::now()).expect("own");
    assert_eq!(seen(&fleet).committed, turned);
}

/// A fleet state whose one agent, `a`, flies `motion` towards `goal`, its token up.
fn fleet_of_a_flying(keys: &FleetKeys, motion: &TimedTrajectory, goal: Point) -> FleetState {
    let p = planner();
    let a = Id::try_from("a").expect("id");
    let mut fleet = FleetState::new(keys.clone(), Limits::of(p.scene()), None);
    fleet.on_liveliness(&keys.agent_alive(&a), true, Instant::now());
    fleet.on_intent(&keys.intent(&a), &intent_flying(1, motion, goal, None), p, Instant::now()).expect("accepted");
    fleet
}

/// A round at `t0_s` that decided `decision` for agent 0 (its candidate `candidate`).
fn one_decision(
    t0_s: f64,
    decision: Decision,
    candidate: &TimedTrajectory,
    verdict: GateVerdict,
) -> ntm_coordinator::planner::RoundOutcome {
    let decisions = vec![AgentDecision { index: 0, decision, candidate: candidate.clone(), verdict }];
    ntm_coordinator::planner::RoundOutcome { decisions, ..round_outcome(t0_s) }
}

fn round_outcome(t0_s: f64) -> ntm_coordinator::planner::RoundOutcome {
    ntm_coordinator::planner::RoundOutcome {
        t0_s,
        decisions: Vec::new(),
        conflicts_before: 0,
        conflicts_after: 0,
        ecr_after: 0.0,
        icr_after: 0.0,
        used_network: false,
        steps: 0,
        network_s: 0.0,
    }
}

#[test]
fn an_agent_on_its_pad_gives_way_to_an_airborne_agent_hovering_next_to_it() {
    let p = planner();
    // Measured in a 256-drone run: a drone held in the air 0.02 nu from another's pad,
    // each dropped by the gate for the other's candidate, both held round after round.
    let pad = Point::new(-0.297, 0.121, 0.9);
    let hovering = agent("hovering", Point::new(-0.290, 0.103, 0.9), Point::new(-0.36, 0.6, 0.9), false);
    let waiting = agent("waiting", pad, Point::new(0.5, -0.5, 0.9), true);
    let agents = vec![hovering, waiting];
    let out = p.round(&agents, 1.0, None).expect("round");
    assert!(
        matches!(decision_of(&out, 0), Some(Decision::Follow(_))),
        "the airborne one moves on: {:?}",
        out.decisions
    );
    assert!(matches!(decision_of(&out, 1), Some(Decision::Hold(_))), "the grounded one waits: {:?}", out.decisions);
    assert_follows_are_safe(p, &agents, 1.0, &out.decisions);
}

// The safety gate alone.

/// A trajectory at the roofs' height from `a` to `b` (x, y in nu) over 10 s, from rest to
/// rest (32 segments, speeding up over the first half and slowing down over the second:
/// within the default limits).
fn line(a: [f32; 2], b: [f32; 2]) -> Trajectory {
    let path = [Point::new(a[0], a[1], 0.9), Point::new(b[0], b[1], 0.9)];
    Trajectory::along_path_timed(&path, 32, 0.0, 10.0, ramped_progress(0.0, 0.5)).expect("line")
}

/// Hovering at `a` (x, y in nu) at the roofs' height for 10 s.
fn hover(a: [f32; 2]) -> Trajectory {
    TimedTrajectory::hover(Point::new(a[0], a[1], 0.9), 0.0, 10.0).trajectory
}

fn gate_agent<'a>(candidate: Option<&'a Trajectory>, fallback: &'a Trajectory, grounded: bool) -> GateAgent<'a> {
    GateAgent { candidate, fallback, grounded, prior: None, entry_nu_per_s: Vector::zeros() }
}

#[test]
fn the_gate_refuses_a_candidate_through_a_fixed_agent_and_accepts_one_that_keeps_clear() {
    let p = planner();
    // The fixed agent flies along y = 0 and is at the origin at t = 5 s, when the crossing
    // candidate is there too; the other candidate keeps 0.6 nu away from both.
    let fixed = line([-0.6, 0.0], [0.6, 0.0]);
    let (crossing, crossing_stays) = (line([0.0, -0.6], [0.0, 0.6]), hover([0.0, -0.6]));
    let (clear, clear_stays) = (line([-0.6, 0.6], [0.6, 0.6]), hover([-0.6, 0.6]));
    let gated = p.safety_gate(&[
        gate_agent(None, &fixed, false),
        gate_agent(Some(&crossing), &crossing_stays, false),
        gate_agent(Some(&clear), &clear_stays, false),
    ]);
    assert_eq!(gated.verdicts, [GateVerdict::Fixed, GateVerdict::Conflicts, GateVerdict::Passed]);
    assert_eq!(gated.committed, [fixed.clone(), crossing_stays.clone(), landing_held(&clear)], "the refused one stays");
    assert_eq!(gated.stays_down, [false; 3]);

    // A fixed agent on its pad in the clear candidate's way is no obstacle; hovering there,
    // it is; an agent whose prior motion (an unanswered plan's) is there is one too.
    let on_path = hover([0.0, 0.6]);
    let pad = p.safety_gate(&[gate_agent(None, &on_path, true), gate_agent(Some(&clear), &clear_stays, false)]);
    assert_eq!(pad.verdicts, [GateVerdict::Fixed, GateVerdict::Passed]);
    assert_eq!(pad.stays_down, [true, false]);
    let air = p.safety_gate(&[gate_agent(None, &on_path, false), gate_agent(Some(&clear), &clear_stays, false)]);
    assert_eq!(air.verdicts, [GateVerdict::Fixed, GateVerdict::Conflicts]);
    let elsewhere = hover([0.6, -0.6]);
    let with_prior = GateAgent { prior: Some(&on_path), ..gate_agent(None, &elsewhere, false) };
    let prior = p.safety_gate(&[with_prior, gate_agent(Some(&clear), &clear_stays, false)]);
    assert_eq!(prior.verdicts, [GateVerdict::Fixed, GateVerdict::Conflicts]);
    let without = p.safety_gate(&[gate_agent(None, &elsewhere, false), gate_agent(Some(&clear), &clear_stays, false)]);
    assert_eq!(without.verdicts, [GateVerdict::Fixed, GateVerdict::Passed]);

    // Alone, flyable from rest but not from 0.1 nu/s sideways (it would have to turn on the
    // spot): unsafe.
    let sideways =
        GateAgent { entry_nu_per_s: Vector::new(0.0, 0.1, 0.0), ..gate_agent(Some(&clear), &clear_stays, false) };
    assert_eq!(p.safety_gate(&[sideways]).verdicts, [GateVerdict::Unsafe]);
    assert_eq!(p.safety_gate(&[gate_agent(Some(&clear), &clear_stays, false)]).verdicts, [GateVerdict::Passed]);
    // Alone, too fast (1.2 nu in 1 s, the limit is 0.25 nu/s): unsafe whoever is around.
    let fast = Trajectory::line(Point::new(-0.6, 0.6, 0.9), Point::new(0.6, 0.6, 0.9), 16, 1.0).expect("line");
    assert_eq!(p.safety_gate(&[gate_agent(Some(&fast), &clear_stays, false)]).verdicts, [GateVerdict::Unsafe]);

    // Two candidates that meet: the one taking off from its pad gives way, and then stays
    // down, out of the other's way.
    let take_off = p.safety_gate(&[
        gate_agent(Some(&fixed), &hover([-0.6, 0.0]), true),
        gate_agent(Some(&crossing), &crossing_stays, false),
    ]);
    assert_eq!(take_off.verdicts, [GateVerdict::Conflicts, GateVerdict::Passed]);
    assert_eq!(take_off.stays_down, [true, false]);
}

#[test]
fn of_two_airborne_candidates_that_meet_the_gate_refuses_the_one_whose_refusal_clears_the_other() {
    let p = planner();
    // `turning` hovers at (0.3, 0) and would fly back along y = 0, head-on into `passing`,
    // which flies (-0.6, 0) → (0.6, 0) over `turning`'s hover. Refusing `turning` leaves it
    // in `passing`'s way; refusing `passing` leaves it at its start, 0.3 nu clear of
    // `turning`'s candidate: only `passing` need be refused, in either order.
    let (turning, turning_stays) = (line([0.3, 0.0], [-0.3, 0.0]), hover([0.3, 0.0]));
    let (passing, passing_stays) = (line([-0.6, 0.0], [0.6, 0.0]), hover([-0.6, 0.0]));
    let first = gate_agent(Some(&turning), &turning_stays, false);
    let second = gate_agent(Some(&passing), &passing_stays, false);
    let gated = p.safety_gate(&[first, second]);
    assert_eq!(gated.verdicts, [GateVerdict::Passed, GateVerdict::Conflicts]);
    assert_eq!(gated.committed, [landing_held(&turning), passing_stays.clone()]);
    let swapped = p.safety_gate(&[second, first]);
    assert_eq!(swapped.verdicts, [GateVerdict::Conflicts, GateVerdict::Passed]);

    // Where the second one's fallback is in the first one's way too, both stay refused.
    let blocking = hover([-0.3, 0.0]);
    let both = p.safety_gate(&[first, gate_agent(Some(&passing), &blocking, false)]);
    assert_eq!(both.verdicts, [GateVerdict::Conflicts, GateVerdict::Conflicts]);
    assert_eq!(both.committed, [turning_stays.clone(), blocking.clone()]);
}

#[test]
fn the_gate_keeps_a_candidate_at_its_end_until_its_agent_has_landed() {
    let p = planner();
    // `arriving` comes to its goal (0, 0.3) at t = 10 s; a fixed agent flies along x = 0
    // at 0.2 nu/s through that goal at `t_s`, 0.06 nu from it at t = 10 s when it passes
    // after: clear of the candidate's rows, but not of its agent, which comes to rest half
    // a segment after its last row and lands from there.
    let arriving = line([-0.6, 0.3], [0.0, 0.3]);
    let passing_at = |t_s: f32| {
        let path = [Point::new(0.0, -0.5, 0.9), Point::new(0.0, 0.7, 0.9)];
        Trajectory::along_path(&path, 8, t_s - 4.0, 6.0).expect("path")
    };
    let stays = hover([-0.6, 0.3]);
    let gate = |passing: &Trajectory| {
        p.safety_gate(&[gate_agent(Some(&arriving), &stays, false), gate_agent(None, passing, false)]).verdicts[0]
    };
    let last_segment_s = 10.0 / 32.0;
    assert_eq!(gate(&passing_at(10.3)), GateVerdict::Conflicts, "passing 0.3 s after the end");
    assert_eq!(gate(&passing_at(10.0 + last_segment_s + LANDING_S - 0.05)), GateVerdict::Conflicts);
    assert_eq!(gate(&passing_at(10.0 + last_segment_s + LANDING_S + 0.4)), GateVerdict::Passed, "passing once down");
    assert_eq!(gate(&passing_at(6.0)), GateVerdict::Passed, "passing well ahead of it");
}

// The coordinator on an in-process fabric: a Zenoh router on loopback.

/// Awaits `fut` for at most 30 s.
async fn within<T>(what: &str, fut: impl std::future::IntoFuture<Output = T>) -> T {
    tokio::time::timeout(Duration::from_secs(30), fut).await.unwrap_or_else(|_| panic!("timed out waiting for {what}"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_bad_plan_request_is_rejected_published_and_counted() {
    let router = within("the router", net::open(&ZenohArgs::loopback("router", None, Some("tcp/127.0.0.1:0"))))
        .await
        .expect("router");
    let endpoint = within("the router's locators", router.info().locators())
        .await
        .iter()
        .map(ToString::to_string)
        .find(|l| l.starts_with("tcp/127.0.0.1:"))
        .expect("a loopback locator");
    let joined = ZenohArgs::loopback("client", Some(&endpoint), None);
    let open = || net::open(&joined);
    let client = within("a client session", open()).await.expect("client");
    let config = config("svc");
    let keys = FleetKeys::new(&config.fleet);
    let limits = Limits::of(planner().scene());
    let alive = within("a subscriber", client.liveliness().declare_subscriber(keys.coordinator_alive()).history(true))
        .await
        .expect("subscriber");
    let rejections = within("a subscriber", client.declare_subscriber(keys.rejections()).with(net::queue()))
        .await
        .expect("subscriber");

    let planner =
        within("the planner", tokio::task::spawn_blocking(|| Arc::clone(shared_planner()))).await.expect("planner");
    let session = within("the coordinator's session", open()).await.expect("session");
    let shutdown = CancellationToken::new();
    let running = tokio::spawn(ntm_coordinator::run(session.clone(), config, planner, shutdown.clone()));
    within("the coordinator's token", async {
        while let Ok(s) = alive.recv_async().await {
            if s.kind() == SampleKind::Put {
                return;
            }
        }
        panic!("the liveliness subscriber closed");
    })
    .await;

    let query = client.get(keys.plan_service()).payload(b"\x00garbage".to_vec()).timeout(Duration::from_secs(30));
    let replies = within("the query", query).await.expect("query");
    let reply = within("the error reply", replies.recv_async()).await.expect("a reply");
    let err = reply.result().err().map(|e| e.payload().to_bytes().into_owned()).expect("an error reply");
    let rejection: Rejection = wire::decode(&err, &limits).expect("a rejection");
    assert_eq!(rejection.reason, RejectReason::Malformed);
    let published = within("the published rejection", rejections.recv_async()).await.expect("a sample");
    assert_eq!(wire::decode::<Rejection>(&published.payload().to_bytes(), &limits), Ok(rejection));

    shutdown.cancel();
    let summary = within("the coordinator to stop", running).await.expect("joined").expect("a clean stop");
    assert_eq!(summary.rejected_total, 1, "{summary:?}");
    for s in [session, client, router] {
        within("closing a session", s.close()).await.expect("closed");
    }
}

#[test]
fn a_lost_airborne_agent_stays_committed_until_its_motion_has_ended() {
    let p = planner();
    let keys = FleetKeys::new(&Id::try_from("t").expect("id"));
    let mut fleet = FleetState::new(keys.clone(), Limits::of(p.scene()), None);
    let a = Id::try_from("a").expect("id");
    let (s, g) = (Point::new(-0.5, 0.0, 0.9), Point::new(0.5, 0.0, 0.9));
    let flying = TimedTrajectory { time_base_s: 1.0, trajectory: Trajectory::line(s, g, 8, 10.0).expect("line") };
    let now = Instant::now();
    fleet.on_liveliness(&keys.agent_alive(&a), true, now);
    fleet.on_intent(&keys.intent(&a), &intent_flying(1, &flying, g, Some(0)), p, now).expect("accepted");
    // Its token vanishes mid-flight: its link broke, or it died; either way it may fly on.
    fleet.on_liveliness(&keys.agent_alive(&a), false, now);
    let lost = fleet.round_agents();
    assert_eq!(lost.len(), 1, "still an obstacle");
    assert!(lost[0].unconfirmed, "and never replanned");
    assert_eq!(lost[0].committed, flying);
    // Nothing expires while its motion goes on.
    assert_eq!(fleet.expire_lost(5.0, now), 0);
    // Back: its next intent is what it flies, whatever plan count it names.
    fleet.on_liveliness(&keys.agent_alive(&a), true, now);
    let on = flying.remainder(4.0, 11.0);
    let on = TimedTrajectory { time_base_s: 4.0, trajectory: on };
    let rejoin = AgentIntent {
        v: WIRE_VERSION,
        agent: a.clone(),
        seq: 2,
        time_base_s: on.time_base_s,
        start: wire::from_point(&s),
        goal: wire::from_point(&g),
        trajectory: wire::to_rows(&on.trajectory),
        grounded: false,
        plan_seq: Some(0),
        late_by_s: None,
    };
    fleet.on_intent(&keys.intent(&a), &wire::encode(&rejoin).expect("encode"), p, now).expect("accepted");
    let back = fleet.round_agents();
    assert!(!back[0].unconfirmed, "planned again");
    assert!((back[0].committed.start_s() - 4.0).abs() < 1e-9);
    // Lost again: dropped once its motion has ended at its goal and it has landed...
    fleet.on_liveliness(&keys.agent_alive(&a), false, now);
    assert_eq!(fleet.expire_lost(11.0 + LOST_GRACE_S - 0.5, now), 0);
    assert_eq!(fleet.expire_lost(11.0 + LOST_GRACE_S + 0.5, now), 1);
    assert!(fleet.round_agents().is_empty());
    // ...or after LOST_MAX of wall time, wherever it was.
    fleet.on_liveliness(&keys.agent_alive(&a), true, now);
    fleet.on_intent(&keys.intent(&a), &intent_flying(3, &flying, g, Some(0)), p, now).expect("accepted");
    fleet.on_liveliness(&keys.agent_alive(&a), false, now);
    assert_eq!(fleet.expire_lost(2.0, now + LOST_MAX - Duration::from_secs(1)), 0);
    assert_eq!(fleet.expire_lost(2.0, now + LOST_MAX), 1);
}

#[test]
fn reported_lateness_widens_the_lead_at_once_and_fades_by_half_lives() {
    use ntm_coordinator::fleet::{DeliveryLag, LAG_HALF_LIFE};
    let now = Instant::now();
    let mut lag = DeliveryLag::default();
    assert_eq!(lag.at(now), 0.0);
    lag.observe(now, 2.0);
    assert!((lag.at(now) - 2.0).abs() < 1e-12);
    assert!((lag.at(now + LAG_HALF_LIFE) - 1.0).abs() < 1e-9);
    // A smaller report does not lower it; a larger one takes over at once.
    lag.observe(now + LAG_HALF_LIFE, 0.5);
    assert!((lag.at(now + LAG_HALF_LIFE) - 1.0).abs() < 1e-9);
    lag.observe(now + LAG_HALF_LIFE, 3.0);
    assert!((lag.at(now + LAG_HALF_LIFE) - 3.0).abs() < 1e-12);
    assert!(lag.at(now + 10 * LAG_HALF_LIFE) < 0.01);
}

/// The mission clock runs at the rate the agents' states show: intents that echo plans
/// starting a lead ahead do not speed it up once states are heard (they did, and the
/// faster clock widened the next plans' lead, and so on: a 16-drone mission at 10× ran
/// with plans starting 35 mission s ahead).
#[test]
fn the_mission_clock_follows_states_and_is_not_sped_up_by_echoed_plans() {
    use ntm_coordinator::fleet::{ClockSource, MissionClock};
    let w0 = Instant::now();
    let mut clock = MissionClock::default();
    // A client that sends an intent alone: its time base starts the clock.
    clock.observe(w0, 1.0, ClockSource::Intent).expect("a first time");
    assert_eq!(clock.rate(w0), None, "one observation gives no rate");
    // States at ten times real time replace what intents said.
    for k in 0..=10 {
        let wall = w0 + Duration::from_millis(100 * k);
        clock
            .observe(wall, 3.0 + k as f64, ClockSource::State { agent: Id::try_from("a").expect("id"), rate: None })
            .expect("a state");
        // Every drone echoes its plan, which starts 5 mission s ahead.
        clock.observe(wall, 3.0 + k as f64 + 5.0, ClockSource::Intent).expect("not observed");
    }
    let wall = w0 + Duration::from_secs(1);
    let rate = clock.rate(wall).expect("a rate after 1 s of states");
    assert!((rate - 10.0).abs() < 1e-6, "rate {rate}");
    let now_s = clock.now_s(wall).expect("a time");
    assert!((now_s - 13.0).abs() < 1e-6, "now {now_s}");
}

/// States that declare their clock's rate give the clock its rate at the first state (no
/// wait to measure it), at the median of the agents' latest claims: one agent claiming a
/// far-off rate, however often, moves nothing; once measured, the measurement holds.
#[test]
fn declared_clock_rates_count_at_once_and_one_liar_among_them_moves_nothing() {
    use ntm_coordinator::fleet::{CLOCK_SPAN, ClockSource, MissionClock};
    let w0 = Instant::now();
    let state =
        |agent: &str, rate: f64| ClockSource::State { agent: Id::try_from(agent).expect("id"), rate: Some(rate) };
    let mut clock = MissionClock::default();
    clock.observe(w0, 2.0, state("a0", 10.0)).expect("a first state");
    assert_eq!(clock.rate(w0), Some(10.0), "the rate from the first state");
    for _ in 0..50 {
        clock.observe(w0, 2.0, state("liar", 1000.0)).expect("a state");
    }
    assert_eq!(clock.rate(w0), Some(10.0), "one honest agent against one liar: the slower rate");
    for k in 1..5 {
        clock.observe(w0, 2.0, state(&format!("a{k}"), 10.0)).expect("a state");
    }
    assert_eq!(clock.rate(w0), Some(10.0), "five honest agents against one liar");
    // Measured over the span, the states' times run at 4× whatever they claim.
    let later = w0 + CLOCK_SPAN + Duration::from_millis(100);
    clock.observe(later, 2.0 + 4.0 * (later - w0).as_secs_f64(), state("a0", 10.0)).expect("a state");
    let rate = clock.rate(later).expect("a rate");
    assert!((rate - 4.0).abs() < 1e-6, "the measured rate wins: {rate}");
}

/// A clock started by a liar who reported first is taken over by the fleet: once more
/// than half of the agents heard are refused and agree with each other (two honest agents
/// of three), the clock follows them and the liar is refused from then on. One honest
/// agent against the liar is a tie, and a tie changes nothing.
#[test]
fn most_agents_disagreeing_with_the_clock_take_it_over_from_a_liar_who_came_first() {
    use ntm_coordinator::fleet::{CLOCK_QUORUM_EVERY, ClockSource, MissionClock};
    let at = |w0: Instant, k: u32| w0 + CLOCK_QUORUM_EVERY * k;
    // Honest agents' time is 10 s at w0, the liar's 1,000 s, both at real time.
    let honest = |k: u32| 10.0 + (CLOCK_QUORUM_EVERY * k).as_secs_f64();
    let lie = |k: u32| 1000.0 + (CLOCK_QUORUM_EVERY * k).as_secs_f64();
    let w0 = Instant::now();
    // With declared rates (their median gives the rate after the takeover) and without
    // (the rate the clock ran at carries over).
    for declared in [Some(1.0), None] {
        let state = |agent: &str| ClockSource::State { agent: Id::try_from(agent).expect("id"), rate: declared };
        let mut tie = MissionClock::default();
        tie.observe(w0, lie(0), state("liar")).expect("the first state starts the clock");
        for k in 1..20 {
            tie.observe(at(w0, k), lie(k), state("liar")).expect("the liar's clock");
            // From the step at which the clock has a rate (without declared rates, once
            // measured over its span) on.
            if k >= 3 {
                let refused = tie.observe(at(w0, k), honest(k), state("h1"));
                assert!(refused.is_err(), "one against one changes nothing (step {k})");
            }
        }
        let now_s = tie.now_s(at(w0, 19)).expect("a time");
        assert!((now_s - lie(19)).abs() < 1e-6, "still the liar's: {now_s}");

        let mut clock = MissionClock::default();
        clock.observe(w0, lie(0), state("liar")).expect("the first state starts the clock");
        for k in 1..=3 {
            clock.observe(at(w0, k), lie(k), state("liar")).expect("the liar's clock");
        }
        let refused = clock.observe(at(w0, 3), honest(3), state("h1")).expect_err("one of two refused");
        assert!((refused.estimate_s - lie(3)).abs() < 1e-6);
        clock.observe(at(w0, 4), honest(4), state("h2")).expect("two of three: the clock follows them");
        let now_s = clock.now_s(at(w0, 4)).expect("a time");
        assert!((now_s - honest(4)).abs() < 1e-6, "the fleet's time: {now_s}");
        clock.observe(at(w0, 5), honest(5), state("h1")).expect("h1 agrees now");
        clock.observe(at(w0, 5), lie(5), state("liar")).expect_err("the liar is refused from then on");
        let rate = clock.rate(at(w0, 5)).expect("a rate");
        assert!((rate - 1.0).abs() < 1e-6, "{declared:?}: rate {rate}");
        for k in 6..40 {
            clock.observe(at(w0, k), lie(k), state("liar")).expect_err("refused");
            clock.observe(at(w0, k), honest(k), state("h1")).expect("taken");
            clock.observe(at(w0, k), honest(k), state("h2")).expect("taken");
        }
        let now_s = clock.now_s(at(w0, 39)).expect("a time");
        assert!((now_s - honest(39)).abs() < 1e-6, "the liar never takes it back: {now_s}");
    }
}

/// A fleet state on fleet `t`, its keys and the scene's free start and goal.
fn empty_fleet() -> (FleetState, FleetKeys, Point, Point) {
    let keys = FleetKeys::new(&Id::try_from("t").expect("id"));
    let fleet = FleetState::new(keys.clone(), Limits::of(planner().scene()), None);
    (fleet, keys, Point::new(-0.5, 0.0, 0.9), Point::new(0.5, 0.0, 0.9))
}

fn state(agent: &str, seq: u64, t_s: f64) -> Vec<u8> {
    let msg = wire::AgentState {
        v: WIRE_VERSION,
        agent: Id::try_from(agent).expect("id"),
        seq,
        t_s,
        position: [0.0, 0.0, 0.9],
        velocity_nu_per_s: [0.0; 3],
        mode: wire::AgentMode::Flying,
        plan_seq: None,
        clock_rate: None,
    };
    wire::encode(&msg).expect("encode")
}

/// An intent may come before its token, so it is kept for the token a while; an id whose
/// token never comes is forgotten then and told why.
#[test]
fn an_intent_whose_token_never_comes_is_dropped_and_told_after_the_grace() {
    use ntm_coordinator::fleet::NO_TOKEN_GRACE;
    let (mut fleet, keys, s, g) = empty_fleet();
    let now = Instant::now();
    let ghost = Id::try_from("ghost").expect("id");
    fleet.on_intent(&keys.intent(&ghost), &intent("ghost", 1, s, g), planner(), now).expect("kept for its token");
    assert_eq!(fleet.len(), 1);
    assert!(fleet.round_agents().is_empty(), "no token, no planning");
    assert!(fleet.expire_without_token(now + NO_TOKEN_GRACE - Duration::from_millis(1)).is_empty());
    let told = fleet.expire_without_token(now + NO_TOKEN_GRACE);
    assert_eq!(told.len(), 1);
    assert_eq!((told[0].reason, told[0].key.as_str()), (RejectReason::NoToken, keys.intent(&ghost).as_str()));
    assert_eq!((fleet.len(), fleet.rejected_total), (0, 1));
    // The token coming in time makes it a member like any other.
    let late = Id::try_from("late").expect("id");
    fleet.on_intent(&keys.intent(&late), &intent("late", 1, s, g), planner(), now).expect("kept");
    fleet.on_liveliness(&keys.agent_alive(&late), true, now + Duration::from_secs(1));
    assert!(fleet.expire_without_token(now + 2 * NO_TOKEN_GRACE).is_empty());
    assert_eq!(fleet.round_agents().len(), 1);
}

/// 100,000 made-up ids take no more than MAX_WITHOUT_TOKEN entries, and none once they
/// expire; every one refused is counted.
#[test]
fn a_flood_of_made_up_ids_takes_bounded_memory() {
    use ntm_coordinator::fleet::{MAX_WITHOUT_TOKEN, NO_TOKEN_GRACE};
    let (mut fleet, keys, s, g) = empty_fleet();
    let now = Instant::now();
    let mut refused = 0u64;
    for k in 0..100_000 {
        let id = format!("x{k}");
        let key = keys.intent(&Id::try_from(id.as_str()).expect("id"));
        if let Err(r) = fleet.on_intent(&key, &intent(&id, 1, s, g), planner(), now) {
            assert_eq!(r.reason, RejectReason::NoToken);
            refused += 1;
        }
        assert!(fleet.len() <= MAX_WITHOUT_TOKEN);
    }
    assert_eq!(refused, 100_000 - MAX_WITHOUT_TOKEN as u64);
    assert_eq!(fleet.expire_without_token(now + NO_TOKEN_GRACE).len(), MAX_WITHOUT_TOKEN);
    assert_eq!((fleet.len(), fleet.rejected_total), (0, 100_000));
}

/// A `seq` far past the last accepted one would lock the agent out of every later intent:
/// it is refused, and the drone's own next intent still goes through.
#[test]
fn a_seq_jump_is_refused_and_does_not_lock_the_agent_out() {
    use ntm_coordinator::fleet::MAX_SEQ_STEP;
    let (mut fleet, keys, s, g) = empty_fleet();
    let (now, a) = (Instant::now(), Id::try_from("a").expect("id"));
    fleet.on_liveliness(&keys.agent_alive(&a), true, now);
    fleet.on_intent(&keys.intent(&a), &intent("a", 1, s, g), planner(), now).expect("accepted");
    let jump = fleet.on_intent(&keys.intent(&a), &intent("a", u64::MAX, s, g), planner(), now);
    assert_eq!(jump.expect_err("a jump").reason, RejectReason::SeqJump);
    fleet.on_intent(&keys.intent(&a), &intent("a", 1 + MAX_SEQ_STEP, s, g), planner(), now).expect("within the step");
    fleet.dirty = false;
    fleet
        .on_intent(&keys.intent(&a), &intent("a", 2 + MAX_SEQ_STEP, s, Point::new(0.0, 0.5, 0.9)), planner(), now)
        .expect("the next");
    assert!(fleet.dirty, "the agent's next intent is taken in");
}

/// Only live agents move the mission clock, a time far from its estimate is refused, and a
/// state must name the agent of its key.
#[test]
fn one_participant_cannot_move_the_mission_clock() {
    let (mut fleet, keys, _, _) = empty_fleet();
    let w0 = Instant::now();
    let (a, liar) = (Id::try_from("a").expect("id"), Id::try_from("liar").expect("id"));
    fleet.on_liveliness(&keys.agent_alive(&a), true, w0);
    fleet.on_liveliness(&keys.agent_alive(&liar), true, w0);
    for k in 0..=10u32 {
        let wall = w0 + Duration::from_millis(100) * k;
        fleet.on_state(&keys.state(&a), &state("a", u64::from(k) + 1, f64::from(k) * 0.1), wall).expect("a state");
    }
    let wall = w0 + Duration::from_secs(1);
    // An unknown id's state is dropped; a live one far from the clock is refused.
    fleet
        .on_state(&keys.state(&Id::try_from("nobody").expect("id")), &state("nobody", 1, 1e12), wall)
        .expect("dropped");
    let lie = fleet.on_state(&keys.state(&liar), &state("liar", 1, 1e12), wall);
    assert_eq!(lie.expect_err("a lie").reason, RejectReason::ImplausibleTime);
    let now_s = fleet.clock.now_s(wall).expect("a time");
    assert!((now_s - 1.0).abs() < 1e-6, "the clock stays at {now_s}");
    let wrong_key = fleet.on_state(&keys.state(&a), &state("liar", 2, 1.0), wall);
    assert_eq!(wrong_key.expect_err("a mismatch").reason, RejectReason::Inconsistent);
    assert_eq!(fleet.rejected_total, 2);
}

/// An intent that starts far after the clock's now (and after every plan sent) is refused:
/// each round starts after every committed motion's start, so it would hold back every
/// later round. One that starts now, or within the clock's tolerance of it, is taken in.
#[test]
fn an_intent_that_starts_far_ahead_of_the_clock_is_refused() {
    use ntm_coordinator::fleet::{CLOCK_SLACK_S, CLOCK_TOLERANCE};
    let (mut fleet, keys, s, g) = empty_fleet();
    let w0 = Instant::now();
    let a = Id::try_from("a").expect("id");
    fleet.on_liveliness(&keys.agent_alive(&a), true, w0);
    for k in 0..=10u32 {
        let wall = w0 + Duration::from_millis(100) * k;
        fleet.on_state(&keys.state(&a), &state("a", u64::from(k) + 1, f64::from(k) * 0.1), wall).expect("a state");
    }
    // The clock reads 1 s at real time; `intent(.., seq, ..)` starts at `seq` s.
    let wall = w0 + Duration::from_secs(1);
    let tolerance_s = CLOCK_TOLERANCE.as_secs_f64() + CLOCK_SLACK_S;
    let far = 1 + tolerance_s.ceil() as u64 + 1;
    let refused = fleet.on_intent(&keys.intent(&a), &intent("a", far, s, g), planner(), wall);
    assert_eq!(refused.expect_err("far ahead").reason, RejectReason::ImplausibleTime);
    assert!(fleet.round_agents().is_empty(), "nothing of it was taken in");
    let near = tolerance_s.floor() as u64;
    fleet.on_intent(&keys.intent(&a), &intent("a", near, s, g), planner(), wall).expect("within the tolerance");
    assert_eq!(fleet.round_agents().len(), 1);
}

/// A flood of rejections writes one full line per reason and interval, then one line of
/// counts: 100,000 bad payloads make a few lines, not one each.
#[test]
fn rejections_are_logged_once_per_reason_and_interval_then_summed() {
    use ntm_coordinator::rejections::{LOG_INTERVAL, RejectionLog};
    let t0 = Instant::now();
    let mut log = RejectionLog::new(t0);
    let rejection = |reason| Rejection { v: WIRE_VERSION, agent: None, key: "k".into(), reason, detail: "d".into() };
    let mut full_lines = 0;
    for k in 0..100_000u32 {
        let reason = if k % 10 == 0 { RejectReason::NonFinite } else { RejectReason::Malformed };
        full_lines += usize::from(log.record(&rejection(reason), t0 + Duration::from_micros(u64::from(k))));
    }
    assert_eq!(full_lines, 2, "the first of each reason");
    assert_eq!(log.flush_if_due(t0 + LOG_INTERVAL / 2), None, "not before the interval ends");
    let counts = log.flush_if_due(t0 + LOG_INTERVAL).expect("a summary");
    assert_eq!(counts.get(&RejectReason::Malformed), Some(&90_000));
    assert_eq!(counts.get(&RejectReason::NonFinite), Some(&10_000));
    assert_eq!(log.flush_if_due(t0 + 2 * LOG_INTERVAL), None, "a quiet interval says nothing");
    assert!(log.record(&rejection(RejectReason::Malformed), t0 + 2 * LOG_INTERVAL), "a new interval starts afresh");
}

/// The broad phase changes which pairs are looked at, never what a round decides: a
/// 64-drone take-off (drawn as the simulator draws missions), planned with the pairs of the
/// broad phase and with every pair, gives the same decisions, trajectories included, and
/// the gate refused some candidates (its pair checks mattered).
#[test]
fn the_broad_phase_decides_as_every_pair_does() {
    use ntm_common::broad_phase::PairSearch;
    use rand::SeedableRng;
    // One group: every pair as the one cluster, or the broad phase's clusters, would plan
    // different groups (see the clusters' own test).
    let whole = |pairs| {
        let mut c = config("t");
        c.settings.pairs = pairs;
        c.settings.grouping = Grouping::WholeFleet;
        ntm_coordinator::load_planner(&c).expect("planner")
    };
    let (p, every_pair) = (&whole(PairSearch::BroadPhase), whole(PairSearch::AllPairs));
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let spec = ntm_common::sampling::FreeSpaceSpec::default();
    let (starts, goals) = ntm_common::sampling::sample_start_goal_sets(p.sdf(), &p.scene().bounds, 64, &spec, &mut rng)
        .expect("missions");
    let agents: Vec<RoundAgent> =
        starts.iter().zip(&goals).enumerate().map(|(i, (s, g))| agent(&format!("d{i:03}"), *s, *g, true)).collect();
    let broad = p.round(&agents, 1.0, None).expect("round");
    let every = every_pair.round(&agents, 1.0, None).expect("round");
    assert_eq!(broad.decisions, every.decisions);
    assert_eq!((broad.conflicts_before, broad.conflicts_after), (every.conflicts_before, every.conflicts_after));
    let follows = broad.decisions.iter().filter(|d| matches!(d.decision, Decision::Follow(_))).count();
    assert!(follows > 0 && follows < agents.len(), "{follows} of {} follow: the gate refused some", agents.len());
}

/// The gate's broad phase (which searches only the pairs with an agent that has a
/// candidate) changes which pairs are looked at, never a verdict: a crowd of seeded
/// crossing lines — fixed agents, candidates with and without priors, some on their pads —
/// gated with the broad phase and with every pair, gives the same verdicts and commitments,
/// and the pair checks mattered (some candidates conflict, some pass). And what it lets
/// through is safe: every candidate that passed keeps the gate's distance from every other
/// agent's committed motion (but those that stay on their pads) and from every prior.
#[test]
fn the_gate_decides_with_its_broad_phase_as_with_every_pair() {
    use ntm_common::broad_phase::PairSearch;
    use rand::{Rng, SeedableRng};
    let broad = planner();
    let every_pair = {
        let mut c = config("t");
        c.settings.pairs = PairSearch::AllPairs;
        ntm_coordinator::load_planner(&c).expect("planner")
    };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut xy = || [rng.gen_range(-0.7..0.7f32), rng.gen_range(-0.7..0.7f32)];
    let n = 48;
    let lines: Vec<Trajectory> = (0..n).map(|_| line(xy(), xy())).collect();
    let stays: Vec<Trajectory> =
        lines.iter().map(|l| TimedTrajectory::hover(l.first().position, 0.0, 10.0).trajectory).collect();
    let priors: Vec<Trajectory> = (0..n).map(|_| line(xy(), xy())).collect();
    let agents: Vec<GateAgent<'_>> = (0..n)
        .map(|i| match i % 4 {
            0 => gate_agent(None, &lines[i], false),
            1 => gate_agent(Some(&lines[i]), &stays[i], i % 8 == 1),
            2 => GateAgent { prior: Some(&priors[i]), ..gate_agent(Some(&lines[i]), &stays[i], false) },
            _ => GateAgent { prior: Some(&priors[i]), ..gate_agent(None, &stays[i], false) },
        })
        .collect();
    let (a, b) = (broad.safety_gate(&agents), every_pair.safety_gate(&agents));
    assert_eq!(a.verdicts, b.verdicts);
    assert_eq!(a.committed, b.committed);
    assert_eq!(a.stays_down, b.stays_down);
    let count = |v: GateVerdict| a.verdicts.iter().filter(|&&x| x == v).count();
    assert!(count(GateVerdict::Conflicts) > 0 && count(GateVerdict::Passed) > 0, "{:?}", a.verdicts);
    let th = broad.gate_thresholds();
    let meets = |x: &Trajectory, y: &Trajectory| ntm_common::metrics::pair_collides(x, y, th, CheckMode::Continuous);
    for i in (0..n).filter(|&i| a.verdicts[i] == GateVerdict::Passed) {
        for j in (0..n).filter(|&j| j != i) {
            assert!(a.stays_down[j] || !meets(&a.committed[i], &a.committed[j]), "{i} passed into {j}");
            assert!(agents[j].prior.is_none_or(|p| !meets(&a.committed[i], p)), "{i} passed into {j}'s prior");
        }
    }
}

/// Clusters link replanned agents whose proposals come within reach, directly or through
/// each other, never through a fixed agent, and carry the fixed agents near them.
#[test]
fn clusters_link_replanned_agents_and_carry_the_fixed_ones_near_them() {
    use ntm_common::Fleet;
    use ntm_common::broad_phase::PairSearch;
    use ntm_coordinator::planner::clusters;
    // Agents hovering on a line 0.1 nu apart (reach 0.15 links neighbours only), and one
    // far away; agent 3 is fixed.
    let at = |x: f32| TimedTrajectory::hover(Point::new(x, 0.0, 0.9), 0.0, 4.0).trajectory;
    let fleet = Fleet { trajectories: vec![at(-0.5), at(-0.4), at(-0.3), at(-0.2), at(-0.1), at(0.8)] };
    let replan = [true, true, true, false, true, true];
    let got = clusters(&fleet, &replan, 0.15, PairSearch::BroadPhase);
    // 0-1-2 linked, 3 is fixed (near 2 and 4, linking neither), 4 alone with 3, 5 alone.
    assert_eq!(got, vec![vec![0, 1, 2, 3], vec![3, 4], vec![5]]);
    // Every pair as candidates: the same clusters (the broad phase misses nothing).
    assert_eq!(clusters(&fleet, &replan, 0.15, PairSearch::AllPairs).len(), 1, "every pair links everything");
}

/// A cluster is planned as if the rest of the fleet were not there: two head-on pairs far
/// apart give each pair the same plans, to the bit, as that pair alone.
#[test]
fn a_cluster_is_planned_as_if_it_were_alone() {
    let p = planner();
    let pair = |x: f32, tag: &str| {
        let (a, b) = (Point::new(x, -0.6, 0.9), Point::new(x, 0.6, 0.9));
        vec![agent(&format!("{tag}a"), a, b, true), agent(&format!("{tag}b"), b, a, true)]
    };
    let (west, east) = (pair(-0.7, "w"), pair(0.7, "e"));
    let both: Vec<RoundAgent> = west.iter().chain(&east).cloned().collect();
    let together = p.round(&both, 1.0, None).expect("round");
    let alone = p.round(&west, 1.0, None).expect("round");
    assert_eq!(together.decisions.len(), 4);
    assert!(together.decisions.iter().all(|d| matches!(d.decision, Decision::Follow(_))), "{:?}", together.decisions);
    assert_eq!(together.decisions[..2], alone.decisions[..], "the west pair's plans depend on the west pair alone");
    assert_follows_are_safe(p, &both, 1.0, &together.decisions);
}

/// The plan service clears a request that cannot all fly at once in departures: 24 agents
/// on a ring above the roofs, each bound for the point opposite (every straight line meets
/// in the centre). Every agent comes back valid or with a reason; some depart later, and
/// their trajectories wait at their starts first; and, recounted here over the whole
/// reply (waits included, the agents left behind hovering at their starts), no two valid
/// trajectories, nor a valid one and a waiting or left agent, come within the
/// inter-agent distance.
#[test]
fn the_plan_service_clears_a_crowded_request_in_departures() {
    use ntm_wire::{PlanRequest, Uncleared, from_rows};
    let p = planner();
    let n = 24;
    let ring = |k: usize, r: f64| {
        let a = std::f64::consts::TAU * k as f64 / n as f64;
        [r * a.cos(), r * a.sin(), 0.9]
    };
    let request = PlanRequest {
        v: WIRE_VERSION,
        starts: (0..n).map(|k| ring(k, 0.7)).collect(),
        goals: (0..n).map(|k| ring(k, -0.7)).collect(),
    };
    let limits = Limits::of(p.scene());
    let (reply, _) =
        ntm_coordinator::plan_request(p, &wire::encode(&request).expect("encode"), &limits).expect("a reply");
    assert_eq!((reply.trajectories.len(), reply.valid.len(), reply.reasons.len()), (n, n, n));
    for (valid, reason) in reply.valid.iter().zip(&reply.reasons) {
        assert_eq!(*valid, reason.is_none(), "a reason exactly where invalid: {:?}", reply.reasons);
        assert_ne!(*reason, Some(Uncleared::Unsafe), "free space above the roofs");
    }
    let motions: Vec<Trajectory> = reply.trajectories.iter().map(|rows| from_rows(rows).expect("rows")).collect();
    let waits = |t: &Trajectory| t.waypoints()[1].t_s > 0.0 && t.waypoints()[1].position == t.first().position;
    let cleared = reply.valid.iter().filter(|&&v| v).count();
    let later = motions.iter().zip(&reply.valid).filter(|(t, v)| **v && waits(t)).count();
    assert!(cleared >= n - 1, "{cleared} of {n} cleared");
    assert!(later > 0, "every line meets in the centre: not all can depart at once");
    let th = p.gate_thresholds();
    // Until the last arrival: agents left behind hover at their starts, the others at
    // their goals once there.
    let end_s = motions.iter().map(|t| t.last().t_s).fold(0.0, f32::max);
    let flown: Vec<Trajectory> = motions
        .iter()
        .zip(&reply.valid)
        .map(|(t, v)| match v {
            true => TimedTrajectory { time_base_s: 0.0, trajectory: t.clone() }.remainder(0.0, f64::from(end_s)),
            false => TimedTrajectory::hover(t.first().position, 0.0, end_s).trajectory,
        })
        .collect();
    for i in 0..n {
        for k in i + 1..n {
            let d = ntm_common::metrics::closest_approach_nu(&flown[i], &flown[k]).expect("overlap");
            assert!(d >= th.inter_distance_nu, "{i} and {k} come {d} nu close");
        }
    }
}
