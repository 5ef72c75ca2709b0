//! The coordinator's plans flown by the simulator's drones, with no network between them:
//! a plan that passed the gate is within the airframe's limits, and the drone stays within
//! the tracking margin of it.

use ntm_agent_sim::drone::{Airframe, Drone};
use ntm_common::TimedTrajectory;
use ntm_coordinator::planner::{Decision, RoundAgent};
use ntm_wire::{Plan, PlanAction, WIRE_VERSION, to_rows};

use crate::support::{missions, planner};

#[test]
fn drones_fly_a_take_off_rounds_plans_within_the_tracking_margin() {
    let p = planner();
    let settings = *p.settings();
    let airframe = Airframe {
        max_speed_nu_per_s: settings.max_speed_nu_per_s,
        max_acceleration_nu_per_s2: settings.max_acceleration_nu_per_s2,
    };
    let missions = missions(16, 7, "f");
    let agents: Vec<RoundAgent> = missions
        .iter()
        .map(|m| RoundAgent {
            id: m.id.clone(),
            goal: m.goal,
            committed: TimedTrajectory::hover(m.start, 0.0, 1.0),
            following: None,
            failures: 0,
            grounded: true,
            unconfirmed: false,
            prior: None,
            take_off_s: None,
        })
        .collect();
    let t0 = 1.0;
    let out = p.round(&agents, t0, None).expect("round");
    let mut flown = 0;
    for d in &out.decisions {
        let Decision::Follow(t) = &d.decision else { continue };
        let m = &missions[d.index];
        let mut drone = Drone::new(m.id.clone(), m.start, m.goal, airframe);
        let plan = Plan {
            v: WIRE_VERSION,
            agent: m.id.clone(),
            round: 1,
            seq: 1,
            intent_seq: 1,
            action: PlanAction::Follow,
            valid: true,
            keep_seq: None,
            time_base_s: t.time_base_s,
            trajectory: to_rows(&t.trajectory),
            term: None,
            coordinator: None,
            region: None,
        };
        drone.on_plan(&plan, 0.5);
        let mut now = 0.5;
        while now < t.end_s() + 10.0 {
            drone.step(now, now + 0.02);
            now += 0.02;
        }
        assert_eq!(drone.over_limit_plans, 0, "{}", m.id);
        assert!(
            drone.max_tracking_error_nu <= settings.tracking_margin_nu,
            "{}: {} nu from its plan, {} s at the acceleration limit",
            m.id,
            drone.max_tracking_error_nu,
            drone.saturated_s
        );
        assert_eq!(drone.mode, ntm_wire::AgentMode::Arrived, "{} at its goal", m.id);
        flown += 1;
    }
    assert!(flown >= 8, "{flown} of 16 cleared");
}
