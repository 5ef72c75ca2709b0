//! The wire contract from the outside: golden CBOR bytes, round trips, and every bound
//! a decoder enforces (each rejection with its reason).

use ntm_common::site::{SiteFrame, Wgs84};
use ntm_common::{Bounds, Point, Trajectory};
use ntm_wire::{
    AgentIntent, AgentMode, AgentMotion, AgentState, ApprovalReply, ApprovalRequest, CoordinatorStatus, DEFAULT_FLEET,
    FleetKeys, Handover, HandoverReply, Id, Limits, Plan, PlanAction, PlanReply, PlanRequest, PlannerKind,
    RejectReason, Rejection, Uncleared, WIRE_VERSION, WireError, WireMessage, decode, encode, from_rows, to_rows,
};
use proptest::prelude::*;

/// A site 200 m across (100 m per nu) whose file origin lies 0.25 nu east of the scene's
/// centre, anchored near Zurich (PX4's default home).
fn frame() -> SiteFrame {
    let geo = Wgs84::new(47.397742, 8.545594, 488.0, "test").expect("origin");
    SiteFrame { metres_per_unit: 100.0, origin_nu: [0.25, 0.0, 0.0], geo_origin: Some(geo) }
}

fn limits() -> Limits {
    Limits { bounds: Bounds::new(Point::new(-1.0, -1.0, 0.0), Point::new(1.0, 1.0, 1.0)), frame: frame() }
}

fn id(s: &str) -> Id {
    Id::try_from(s).expect("id")
}

fn intent() -> AgentIntent {
    AgentIntent {
        v: WIRE_VERSION,
        agent: id("drone-7"),
        seq: 3,
        time_base_s: 12.5,
        start: [-0.5, 0.25, 0.5],
        goal: [0.75, -0.5, 0.25],
        trajectory: vec![[0.0, -0.5, 0.25, 0.5], [2.0, 0.75, -0.5, 0.25]],
        grounded: false,
        plan_seq: None,
        late_by_s: None,
    }
}

fn plan() -> Plan {
    Plan {
        v: WIRE_VERSION,
        agent: id("drone-7"),
        round: 42,
        seq: 9,
        intent_seq: 3,
        action: PlanAction::Follow,
        valid: true,
        keep_seq: None,
        time_base_s: 12.5,
        trajectory: vec![[0.0, -0.5, 0.25, 0.5], [1.0, 0.0, 0.0, 0.5], [2.0, 0.75, -0.5, 0.25]],
        term: None,
        coordinator: None,
        region: None,
    }
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn unhex(s: &str) -> Vec<u8> {
    (0..s.len()).step_by(2).map(|i| u8::from_str_radix(&s[i..i + 2], 16).expect("hex")).collect()
}

/// The golden encodings. WIRE.md quotes the first two; a change here is a wire change.
const GOLDEN_INTENT: &str = "a7617601656167656e746764726f6e652d3763736571036b74696d655f626173655f73f94a4065737461727483f9b800f93400f9380064676f616c83f93a00f9b800f934006a7472616a6563746f72798284f90000f9b800f93400f9380084f94000f93a00f9b800f93400";
const GOLDEN_PLAN: &str = "aa617601656167656e746764726f6e652d3765726f756e64182a63736571096a696e74656e745f7365710366616374696f6e66666f6c6c6f776576616c6964f5686b6565705f736571f66b74696d655f626173655f73f94a406a7472616a6563746f72798384f90000f9b800f93400f9380084f93c00f90000f90000f9380084f94000f93a00f9b800f93400";

/// The same intent as Python's `cbor2.dumps` writes it (float64 everywhere).
const PYTHON_CBOR2_INTENT: &str = "a7617601656167656e746764726f6e652d3763736571036b74696d655f626173655f73fb402900000000000065737461727483fbbfe0000000000000fb3fd0000000000000fb3fe000000000000064676f616c83fb3fe8000000000000fbbfe0000000000000fb3fd00000000000006a7472616a6563746f72798284fb0000000000000000fbbfe0000000000000fb3fd0000000000000fb3fe000000000000084fb4000000000000000fb3fe8000000000000fbbfe0000000000000fb3fd0000000000000";

#[test]
fn golden_bytes_both_ways() {
    assert_eq!(decode::<AgentIntent>(&unhex(PYTHON_CBOR2_INTENT), &limits()), Ok(intent()));
    for (msg_hex, bytes) in [(GOLDEN_INTENT, encode(&intent())), (GOLDEN_PLAN, encode(&plan()))] {
        assert_eq!(hex(&bytes.expect("encode")), msg_hex);
    }
    assert_eq!(decode::<AgentIntent>(&unhex(GOLDEN_INTENT), &limits()), Ok(intent()));
    assert_eq!(decode::<Plan>(&unhex(GOLDEN_PLAN), &limits()), Ok(plan()));
}

/// What a generic encoder (Python's cbor2, say) writes: float64 everywhere, integers for
/// whole coordinates, keys in another order, and an extra key this version does not know.
#[test]
fn payloads_of_generic_encoders_decode() {
    use ciborium::Value as V;
    let f = |x: f64| V::Float(x);
    let row = |r: [V; 4]| V::Array(r.into());
    let map = V::Map(vec![
        (
            V::Text("trajectory".into()),
            V::Array(vec![
                row([V::Integer(0.into()), f(-0.5), f(0.25), f(0.5)]),
                row([V::Integer(2.into()), f(0.75), f(-0.5), f(0.25)]),
            ]),
        ),
        (V::Text("goal".into()), V::Array(vec![f(0.75), f(-0.5), f(0.25)])),
        (V::Text("start".into()), V::Array(vec![f(-0.5), f(0.25), f(0.5)])),
        (V::Text("time_base_s".into()), f(12.5)),
        (V::Text("seq".into()), V::Integer(3.into())),
        (V::Text("agent".into()), V::Text("drone-7".into())),
        (V::Text("future_key".into()), V::Bool(true)),
        (V::Text("v".into()), V::Integer(1.into())),
    ]);
    let mut bytes = Vec::new();
    ciborium::ser::into_writer(&map, &mut bytes).expect("encode");
    assert_eq!(decode::<AgentIntent>(&bytes, &limits()), Ok(intent()));
}

fn reencode(mutate: impl FnOnce(&mut ciborium::Value)) -> Vec<u8> {
    let mut v: ciborium::Value =
        ciborium::de::from_reader(encode(&intent()).expect("encode").as_slice()).expect("value");
    mutate(&mut v);
    let mut bytes = Vec::new();
    ciborium::ser::into_writer(&v, &mut bytes).expect("encode");
    bytes
}

fn set(key: &'static str, value: ciborium::Value) -> impl FnOnce(&mut ciborium::Value) {
    move |v| {
        if let ciborium::Value::Map(entries) = v {
            entries.retain(|(k, _)| k.as_text() != Some(key));
            entries.push((ciborium::Value::Text(key.into()), value));
        }
    }
}

#[test]
fn invalid_content_is_rejected_with_a_typed_error_and_reason() {
    let ok = intent();
    let with = |f: &dyn Fn(&mut AgentIntent)| {
        let mut m = ok.clone();
        f(&mut m);
        decode::<AgentIntent>(&encode(&m).expect("encode"), &limits())
    };
    let reason = |r: Result<AgentIntent, WireError>| r.expect_err("rejected").reason();
    assert_eq!(reason(with(&|m| m.start[1] = f64::NAN)), RejectReason::NonFinite);
    assert_eq!(reason(with(&|m| m.time_base_s = f64::INFINITY)), RejectReason::NonFinite);
    assert_eq!(reason(with(&|m| m.goal[2] = -0.1)), RejectReason::OutOfBounds);
    assert_eq!(reason(with(&|m| m.trajectory[1][1] = 3.0)), RejectReason::OutOfBounds);
    assert_eq!(reason(with(&|m| m.trajectory.truncate(1))), RejectReason::WrongLength);
    assert_eq!(reason(with(&|m| m.trajectory = vec![[0.0, 0.0, 0.0, 0.5]; 2000])), RejectReason::WrongLength);
    assert_eq!(reason(with(&|m| m.trajectory[1][0] = 0.0)), RejectReason::NonIncreasingTime);
    assert_eq!(reason(with(&|m| m.v = 2)), RejectReason::UnsupportedVersion);
    assert_eq!(reason(with(&|m| m.late_by_s = Some(f64::NAN))), RejectReason::NonFinite);
    assert_eq!(reason(with(&|m| m.late_by_s = Some(0.0))), RejectReason::OutOfBounds);
    assert_eq!(reason(with(&|m| m.late_by_s = Some(-1.0))), RejectReason::OutOfBounds);
    assert_eq!(reason(with(&|m| m.late_by_s = Some(1e6))), RejectReason::OutOfBounds);
    assert!(with(&|m| m.late_by_s = Some(0.25)).is_ok_and(|m| m.late_by_s == Some(0.25)));

    let raw = |bytes: Vec<u8>| decode::<AgentIntent>(&bytes, &limits()).expect_err("rejected");
    assert_eq!(
        raw(reencode(|v| if let ciborium::Value::Map(e) = v {
            e.retain(|(k, _)| k.as_text() != Some("v"))
        })),
        WireError::UnsupportedVersion { got: "no `v` key".into() }
    );
    // A float 1.0 is not the integer 1; the detail says so.
    let float = raw(reencode(set("v", ciborium::Value::Float(1.0))));
    assert_eq!(float.reason(), RejectReason::UnsupportedVersion);
    assert!(float.to_string().contains("Float(1.0), not an integer"), "{float}");
    assert_eq!(raw(reencode(set("v", ciborium::Value::Text("1".into())))).reason(), RejectReason::UnsupportedVersion);
    assert_eq!(raw(reencode(set("agent", ciborium::Value::Text("a/b".into())))).reason(), RejectReason::Malformed);
    assert_eq!(raw(reencode(set("agent", ciborium::Value::Text(String::new())))).reason(), RejectReason::Malformed);
    assert_eq!(raw(reencode(set("start", ciborium::Value::Array(vec![])))).reason(), RejectReason::Malformed);
    assert_eq!(raw(reencode(set("seq", ciborium::Value::Integer((-1).into())))).reason(), RejectReason::Malformed);
    assert_eq!(raw(b"\xff\x00garbage".to_vec()).reason(), RejectReason::Malformed);
    assert_eq!(raw(vec![0x82, 0x01, 0x02]).reason(), RejectReason::Malformed, "an array, not a map");
    assert_eq!(raw(vec![0; ntm_wire::MAX_PAYLOAD_BYTES + 1]).reason(), RejectReason::TooLarge);
    let err = raw(reencode(set(
        "goal",
        ciborium::Value::Array(vec![
            ciborium::Value::Float(0.0),
            ciborium::Value::Float(0.0),
            ciborium::Value::Float(-1.0),
        ]),
    )));
    assert!(err.to_string().contains("goal") && err.to_string().contains("outside"), "{err}");
}

#[test]
fn a_declared_clock_rate_must_be_in_bounds() {
    let state = |clock_rate| AgentState {
        v: 1,
        agent: id("a1"),
        seq: 1,
        t_s: 0.0,
        position: [0.0, 0.5, 0.5],
        velocity_nu_per_s: [0.0; 3],
        mode: AgentMode::Waiting,
        plan_seq: None,
        clock_rate,
    };
    let reason = |m: AgentState| decode::<AgentState>(&encode(&m).expect("encode"), &limits()).map_err(|e| e.reason());
    for ok in [None, Some(1.0), Some(10.0), Some(1e-2), Some(1e3)] {
        assert!(reason(state(ok)).is_ok(), "{ok:?}");
    }
    assert_eq!(reason(state(Some(f64::NAN))).err(), Some(RejectReason::NonFinite));
    for bad in [0.0, -1.0, 1e-3, 1e4] {
        assert_eq!(reason(state(Some(bad))).err(), Some(RejectReason::OutOfBounds), "{bad}");
    }
}

#[test]
fn plans_must_be_consistent() {
    let check = |f: &dyn Fn(&mut Plan)| {
        let mut p = plan();
        f(&mut p);
        decode::<Plan>(&encode(&p).expect("encode"), &limits()).map(|_| ()).map_err(|e| e.reason())
    };
    assert_eq!(check(&|_| {}), Ok(()));
    assert_eq!(check(&|p| p.valid = false), Err(RejectReason::Inconsistent));
    let hold = |p: &mut Plan| {
        p.action = PlanAction::Hold;
        p.valid = false;
        p.trajectory.clear();
    };
    assert_eq!(check(&hold), Ok(()));
    assert_eq!(
        check(&|p| {
            hold(p);
            p.valid = true
        }),
        Err(RejectReason::Inconsistent)
    );
    assert_eq!(
        check(&|p| {
            hold(p);
            p.trajectory = vec![[0.0, 0.0, 0.0, 0.5]]
        }),
        Err(RejectReason::WrongLength)
    );
    // A hold with rows: a braking to rest, checked as a follow's rows are.
    assert_eq!(check(&|p| (p.action, p.valid) = (PlanAction::Hold, false)), Ok(()));
    assert_eq!(
        check(&|p| {
            (p.action, p.valid) = (PlanAction::Hold, false);
            p.trajectory[1][1] = 9.0
        }),
        Err(RejectReason::OutOfBounds)
    );
    assert_eq!(
        check(&|p| {
            (p.action, p.valid, p.keep_seq) = (PlanAction::KeepLast, false, Some(8));
        }),
        Err(RejectReason::WrongLength),
        "keep_last has no rows"
    );
    assert_eq!(
        check(&|p| {
            hold(p);
            p.action = PlanAction::KeepLast
        }),
        Err(RejectReason::Inconsistent),
        "keep_last needs keep_seq"
    );
    assert_eq!(
        check(&|p| {
            hold(p);
            p.action = PlanAction::KeepLast;
            p.keep_seq = Some(8)
        }),
        Ok(())
    );
}

/// Every reason goes out as its code in WIRE.md's table: a change here is a wire change.
#[test]
fn every_reject_reason_is_sent_as_its_code() {
    // Exhaustive: a new reason does not compile until it has its code here.
    let code = |r: RejectReason| match r {
        RejectReason::Malformed => "malformed",
        RejectReason::UnsupportedVersion => "unsupported_version",
        RejectReason::TooLarge => "too_large",
        RejectReason::NonFinite => "non_finite",
        RejectReason::OutOfBounds => "out_of_bounds",
        RejectReason::WrongLength => "wrong_length",
        RejectReason::NonIncreasingTime => "non_increasing_time",
        RejectReason::Inconsistent => "inconsistent",
        RejectReason::InsideObstacle => "inside_obstacle",
        RejectReason::DuplicateAgent => "duplicate_agent",
        RejectReason::Internal => "internal",
        RejectReason::NoToken => "no_token",
        RejectReason::SeqJump => "seq_jump",
        RejectReason::ImplausibleTime => "implausible_time",
        RejectReason::NoGeoOrigin => "no_geo_origin",
    };
    let all = [
        RejectReason::Malformed,
        RejectReason::UnsupportedVersion,
        RejectReason::TooLarge,
        RejectReason::NonFinite,
        RejectReason::OutOfBounds,
        RejectReason::WrongLength,
        RejectReason::NonIncreasingTime,
        RejectReason::Inconsistent,
        RejectReason::InsideObstacle,
        RejectReason::DuplicateAgent,
        RejectReason::Internal,
        RejectReason::NoToken,
        RejectReason::SeqJump,
        RejectReason::ImplausibleTime,
        RejectReason::NoGeoOrigin,
    ];
    for reason in all {
        let rejection = Rejection { v: WIRE_VERSION, agent: None, key: "k".into(), reason, detail: String::new() };
        let bytes = encode(&rejection).expect("encode");
        let value: ciborium::Value = ciborium::from_reader(bytes.as_slice()).expect("cbor");
        let sent = value
            .as_map()
            .and_then(|m| m.iter().find(|(k, _)| k.as_text() == Some("reason")))
            .and_then(|(_, v)| v.as_text());
        assert_eq!(sent, Some(code(reason)), "{reason:?}");
        assert_eq!(decode::<Rejection>(&bytes, &limits()).map(|r| r.reason), Ok(reason));
    }
}

#[test]
fn every_message_round_trips() {
    fn round<M: WireMessage + PartialEq + std::fmt::Debug>(m: M) {
        let bytes = encode(&m).expect("encode");
        assert_eq!(decode::<M>(&bytes, &limits()), Ok(m));
    }
    round(intent());
    round(plan());
    round(ntm_wire::GoalCommand {
        v: WIRE_VERSION,
        agent: id("drone-7"),
        seq: 4,
        goal: [0.5, 0.5, 0.25],
        operator: Some(id("ros-bridge")),
    });
    round(AgentState {
        v: 1,
        agent: id("a1"),
        seq: 5,
        t_s: 3.25,
        position: [0.0, 0.5, 0.5],
        velocity_nu_per_s: [0.1, 0.0, -0.05],
        mode: AgentMode::Flying,
        plan_seq: Some(2),
        clock_rate: Some(10.0),
    });
    round(CoordinatorStatus {
        v: 1,
        coordinator: id("coord"),
        round: 7,
        planner: PlannerKind::OptimizerOnly,
        agents: 64,
        planned: 12,
        latency_ms: 3.5,
        conflicts_before: 4,
        conflicts_after: 0,
        ecr_after: 0.0,
        icr_after: 0.0,
        held: vec![id("a3")],
        kept_last: vec![],
        rejected_total: 2,
        term: Some(1_700_000_000_123),
        region: Some(1),
    });
    let motion =
        AgentMotion { agent: id("a3"), time_base_s: 4.5, trajectory: vec![[0.0, 0.1, 0.2, 0.5], [1.0, 0.2, 0.2, 0.5]] };
    round(ApprovalRequest { v: 1, region: 2, motions: vec![motion] });
    round(ApprovalReply { v: 1, approved: vec![true, false] });
    round(Handover { v: 1, region: 0, agent: id("a3"), seq: 7, term: 1_700_000_000_123 });
    round(HandoverReply { v: 1, accepted: false, detail: "not heard yet".into() });
    round(Rejection {
        v: 1,
        agent: Some(id("a3")),
        key: "ntm/v1/default/agent/a3/intent".into(),
        reason: RejectReason::InsideObstacle,
        detail: "start".into(),
    });
    round(PlanRequest { v: 1, starts: vec![[0.0, 0.0, 0.5]], goals: vec![[0.5, 0.5, 0.5]] });
    round(PlanReply {
        v: 1,
        planner: PlannerKind::Ntm,
        trajectories: vec![intent().trajectory, intent().trajectory],
        valid: vec![true, false],
        latency_ms: 1.5,
        reasons: vec![None, Some(Uncleared::Conflicts)],
    });
    // Reasons are optional (a reply without them decodes, with none), but when present
    // there is one per agent.
    let reply = PlanReply {
        v: 1,
        planner: PlannerKind::Ntm,
        trajectories: vec![intent().trajectory],
        valid: vec![true],
        latency_ms: 1.5,
        reasons: Vec::new(),
    };
    let mut value: ciborium::Value =
        ciborium::de::from_reader(encode(&reply).expect("encode").as_slice()).expect("value");
    if let ciborium::Value::Map(entries) = &mut value {
        entries.retain(|(k, _)| k.as_text() != Some("reasons"));
    }
    let mut without = Vec::new();
    ciborium::ser::into_writer(&value, &mut without).expect("encode");
    assert_eq!(decode::<PlanReply>(&without, &limits()).expect("a reply without reasons"), reply);
    let short = PlanReply {
        v: 1,
        planner: PlannerKind::Ntm,
        trajectories: vec![intent().trajectory; 2],
        valid: vec![true, false],
        latency_ms: 1.5,
        reasons: vec![None],
    };
    assert_eq!(
        decode::<PlanReply>(&encode(&short).expect("encode"), &limits()).map_err(|e| e.reason()),
        Err(RejectReason::WrongLength)
    );
    let bad = PlanRequest { v: 1, starts: vec![[0.0, 0.0, 0.5]; 2], goals: vec![[0.5, 0.5, 0.5]] };
    assert_eq!(
        decode::<PlanRequest>(&encode(&bad).expect("encode"), &limits()).map_err(|e| e.reason()),
        Err(RejectReason::WrongLength)
    );
    // At most 1,024 agents: their reply must fit the payload limit.
    let n = ntm_wire::MAX_REQUEST_AGENTS;
    let most = PlanRequest { v: 1, starts: vec![[0.0, 0.0, 0.5]; n], goals: vec![[0.5, 0.5, 0.5]; n] };
    assert!(decode::<PlanRequest>(&encode(&most).expect("encode"), &limits()).is_ok());
    let too_many = PlanRequest { v: 1, starts: vec![[0.0, 0.0, 0.5]; n + 1], goals: vec![[0.5, 0.5, 0.5]; n + 1] };
    assert_eq!(
        decode::<PlanRequest>(&encode(&too_many).expect("encode"), &limits()).map_err(|e| e.reason()),
        Err(RejectReason::WrongLength)
    );
    // The coordinator's trajectories: at most 34 rows (a wait, then 33) of float32 values
    // (5 bytes each in CBOR), a reason for each.
    let row = |k: usize, j: usize| {
        let f = |x: f32| f64::from(x);
        [f(j as f32 * 0.303_030_3), f(0.123_456_7 * k as f32), f(-0.765_432_1), f(0.456_789_1 + j as f32 * 1e-3)]
    };
    let reply = PlanReply {
        v: 1,
        planner: PlannerKind::Ntm,
        trajectories: (0..n).map(|k| (0..34).map(|j| row(k, j)).collect()).collect(),
        valid: vec![false; n],
        latency_ms: 1.5,
        reasons: vec![Some(Uncleared::Conflicts); n],
    };
    let bytes = encode(&reply).expect("encode");
    assert!(bytes.len() < ntm_wire::MAX_PAYLOAD_BYTES, "the largest reply fits: {} bytes", bytes.len());
}

#[test]
fn rows_convert_to_domain_trajectories() {
    let t = from_rows(&intent().trajectory).expect("trajectory");
    assert_eq!(t.waypoints().len(), 2);
    assert_eq!(to_rows(&t), intent().trajectory);
    let line = Trajectory::line(Point::new(0.0, 0.0, 0.5), Point::new(0.5, 0.0, 0.5), 4, 4.0).expect("line");
    assert_eq!(from_rows(&to_rows(&line)), Ok(line));
}

#[test]
fn key_expressions() {
    let keys = FleetKeys::new(&id(DEFAULT_FLEET));
    let a = id("drone-7");
    assert_eq!(keys.intent(&a), "ntm/v1/default/agent/drone-7/intent");
    assert_eq!(keys.plan(&a), "ntm/v1/default/agent/drone-7/plan");
    assert_eq!(keys.state(&a), "ntm/v1/default/agent/drone-7/state");
    assert_eq!(keys.intents(), "ntm/v1/default/agent/*/intent");
    assert_eq!(keys.status(), "ntm/v1/default/coordinator/status");
    assert_eq!(keys.rejections(), "ntm/v1/default/coordinator/rejection");
    assert_eq!(keys.plan_service(), "ntm/v1/default/coordinator/plan_service");
    assert_eq!(keys.agent_alive(&a), "ntm/v1/default/alive/agent/drone-7");
    assert_eq!(keys.coordinator_alive(), "ntm/v1/default/alive/coordinator");
    assert_eq!(keys.everything(), "ntm/v1/default/**");
    assert_eq!(keys.region_approval(3), "ntm/v1/default/region/3/approval");
    assert_eq!(keys.region_handover(3), "ntm/v1/default/region/3/handover");
    assert_eq!(keys.coordinators_alive(), "ntm/v1/default/alive/coordinator/**");
    // A region's election has keys of its own, and neither election reads the other's.
    let c = id("c-1");
    let region = keys.clone().in_region(2);
    assert_eq!(region.coordinator_alive(), "ntm/v1/default/alive/coordinator/region/2");
    assert_eq!(region.candidate(5, &c), "ntm/v1/default/alive/candidate/region/2/0000000005/c-1");
    assert_eq!(region.candidates(), "ntm/v1/default/alive/candidate/region/2/*/*");
    assert_eq!(region.candidate_of(&region.candidate(5, &c)), Some((5, c.clone())));
    assert_eq!(keys.candidate_of(&keys.candidate(5, &c)), Some((5, c.clone())));
    assert_eq!(keys.candidate_of(&region.candidate(5, &c)), None);
    assert_eq!(region.candidate_of(&keys.candidate(5, &c)), None);
    assert_eq!(keys.clone().in_region(1).candidate_of(&region.candidate(5, &c)), None);
    for key in [keys.intent(&a), keys.state(&a), keys.plan(&a), keys.agent_alive(&a)] {
        assert_eq!(keys.agent_of(&key), Some(a.clone()), "{key}");
    }
    assert_eq!(keys.agent_of("ntm/v1/default/agent/$bad/intent"), None);
    assert_eq!(keys.agent_of("ntm/v1/other/agent/drone-7/intent"), None);
    assert_eq!(keys.agent_of(&keys.status()), None);
    for bad in ["", "a/b", "a*", "x".repeat(65).as_str(), "sp ace", "ü"] {
        assert!(Id::try_from(bad).is_err(), "{bad:?}");
    }
}

fn decode_all(bytes: &[u8]) {
    let l = limits();
    let _ = decode::<AgentIntent>(bytes, &l);
    let _ = decode::<Plan>(bytes, &l);
    let _ = decode::<AgentState>(bytes, &l);
    let _ = decode::<CoordinatorStatus>(bytes, &l);
    let _ = decode::<Rejection>(bytes, &l);
    let _ = decode::<PlanRequest>(bytes, &l);
    let _ = decode::<PlanReply>(bytes, &l);
    let _ = decode::<ApprovalRequest>(bytes, &l);
    let _ = decode::<ApprovalReply>(bytes, &l);
    let _ = decode::<Handover>(bytes, &l);
    let _ = decode::<HandoverReply>(bytes, &l);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

    #[test]
    fn decoding_arbitrary_bytes_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
        decode_all(&bytes);
    }

    #[test]
    fn decoding_mutated_valid_payloads_never_panics(flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..8), cut in any::<usize>()) {
        for base in [encode(&intent()).expect("encode"), encode(&plan()).expect("encode")] {
            let mut bytes = base.clone();
            for (at, x) in &flips {
                let i = at % bytes.len();
                bytes[i] ^= x;
            }
            decode_all(&bytes);
            decode_all(&bytes[..cut % bytes.len()]);
        }
    }

    #[test]
    fn valid_intents_round_trip(
        seq in any::<u64>(),
        t0 in -1e6f64..1e6,
        pts in proptest::collection::vec((-1.0f64..=1.0, -1.0f64..=1.0, 0.0f64..=1.0, 0.001f64..10.0), 2..40),
    ) {
        let mut t = 0.0;
        let rows: Vec<[f64; 4]> = pts.iter().map(|&(x, y, z, dt)| { t += dt; [t, x, y, z] }).collect();
        let m = AgentIntent { seq, time_base_s: t0, start: [rows[0][1], rows[0][2], rows[0][3]], trajectory: rows, ..intent() };
        let back = decode::<AgentIntent>(&encode(&m).expect("encode"), &limits());
        prop_assert_eq!(back, Ok(m));
    }
}

// ---------------------------------------------------------------------------------------
// The site frame: positions in metres (east-north-up) and WGS84 (WIRE.md, *Frames and units*).

fn cbor(map: Vec<(&str, ciborium::Value)>) -> Vec<u8> {
    let map = ciborium::Value::Map(map.into_iter().map(|(k, v)| (ciborium::Value::Text(k.into()), v)).collect());
    let mut bytes = Vec::new();
    ciborium::ser::into_writer(&map, &mut bytes).expect("encode");
    bytes
}

fn floats(xs: &[f64]) -> ciborium::Value {
    ciborium::Value::Array(xs.iter().map(|&x| ciborium::Value::Float(x)).collect())
}

fn rows(rs: &[[f64; 4]]) -> ciborium::Value {
    ciborium::Value::Array(rs.iter().map(|r| floats(r)).collect())
}

/// [`intent`] as a client that speaks metres writes it (`x_m = (x_nu - 0.25) * 100`), with
/// the keys of `extra` added or put in the place of its own.
fn intent_in_metres(extra: Vec<(&str, ciborium::Value)>) -> Vec<u8> {
    use ciborium::Value as V;
    let mut map = vec![
        ("v", V::Integer(1.into())),
        ("agent", V::Text("drone-7".into())),
        ("seq", V::Integer(3.into())),
        ("time_base_s", V::Float(12.5)),
        ("start_m", floats(&[-75.0, 25.0, 50.0])),
        ("goal_m", floats(&[50.0, -50.0, 25.0])),
        ("trajectory_m", rows(&[[0.0, -75.0, 25.0, 50.0], [2.0, 50.0, -50.0, 25.0]])),
    ];
    for (key, value) in extra {
        map.retain(|(k, _)| *k != key);
        map.push((key, value));
    }
    cbor(map)
}

#[test]
fn an_intent_in_metres_is_the_intent_in_nu() {
    let (got, frame) = ntm_wire::decode_in_frame::<AgentIntent>(&intent_in_metres(vec![]), &limits()).expect("decodes");
    assert_eq!(got, intent());
    assert_eq!(frame, ntm_wire::PositionFrame::SiteMetres);
    let (_, frame) = ntm_wire::decode_in_frame::<AgentIntent>(&unhex(GOLDEN_INTENT), &limits()).expect("decodes");
    assert_eq!(frame, ntm_wire::PositionFrame::SceneNu);
}

#[test]
fn positions_in_wgs84_are_placed_through_the_geo_origin() {
    let f = frame();
    let start = f.wgs84_from_site_m([-75.0, 25.0, 50.0]).expect("anchored").to_array();
    let bytes = intent_in_metres(vec![("start_wgs84", floats(&start))]);
    // Given twice (metres and WGS84), agreeing: accepted.
    assert_eq!(decode::<AgentIntent>(&bytes, &limits()), Ok(intent()));
    // WGS84 alone.
    let only_geo = reencode(|v| {
        if let ciborium::Value::Map(entries) = v {
            entries.retain(|(k, _)| k.as_text() != Some("start"));
            entries.push((ciborium::Value::Text("start_wgs84".into()), floats(&start)));
        }
    });
    let got = decode::<AgentIntent>(&only_geo, &limits()).expect("decodes");
    for (g, w) in got.start.iter().zip(intent().start) {
        assert!((g - w).abs() < 1e-9, "{:?}", got.start);
    }
    // Without a geo origin there is no WGS84.
    let unanchored = Limits { frame: SiteFrame { geo_origin: None, ..frame() }, ..limits() };
    let e = decode::<AgentIntent>(&only_geo, &unanchored).expect_err("no geo origin");
    assert_eq!(e.reason(), RejectReason::NoGeoOrigin, "{e}");
    // A latitude out of range.
    let bad = intent_in_metres(vec![("goal_wgs84", floats(&[95.0, 8.5, 500.0]))]);
    let e = decode::<AgentIntent>(&bad, &limits()).expect_err("latitude 95");
    assert!(matches!(&e, WireError::OutOfBounds { field, .. } if field == "goal_wgs84"), "{e}");
}

#[test]
fn forms_of_one_position_must_agree() {
    // 1 cm apart: refused; within a millimetre: accepted.
    let apart = intent_in_metres(vec![("start", floats(&[-0.5001, 0.25, 0.5]))]);
    let e = decode::<AgentIntent>(&apart, &limits()).expect_err("1 cm apart");
    assert!(matches!(&e, WireError::Inconsistent { detail, .. } if detail.contains("start")), "{e}");
    let close = intent_in_metres(vec![("start", floats(&[-0.500_005, 0.25, 0.5]))]);
    assert!(decode::<AgentIntent>(&close, &limits()).is_ok());
    // A twin of the wrong shape, a non-finite one, one outside the volume (named in metres).
    let cases = [
        (intent_in_metres(vec![("goal_m", floats(&[1.0, 2.0]))]), RejectReason::Malformed),
        (intent_in_metres(vec![("goal_m", floats(&[f64::NAN, 0.0, 10.0]))]), RejectReason::NonFinite),
        (intent_in_metres(vec![("goal_m", floats(&[0.0, 0.0, 150.0]))]), RejectReason::OutOfBounds),
    ];
    for (bytes, reason) in cases {
        let e = decode::<AgentIntent>(&bytes, &limits()).expect_err("refused");
        assert_eq!(e.reason(), reason, "{e}");
        assert!(e.to_string().contains("goal_m"), "{e}");
    }
}

/// The plan as ntm sends it: both frames, the metres as float32.
const GOLDEN_PLAN_IN_BOTH: &str = "ab617601656167656e746764726f6e652d3765726f756e64182a63736571096a696e74656e745f7365710366616374696f6e66666f6c6c6f776576616c6964f5686b6565705f736571f66b74696d655f626173655f73f94a406a7472616a6563746f72798384f90000f9b800f93400f9380084f93c00f90000f90000f9380084f94000f93a00f9b800f934006c7472616a6563746f72795f6d8384f90000f9d4b0f94e40f9524084f93c00f9ce40f90000f9524084f94000f95240f9d240f94e40";

#[test]
fn plans_carry_metres_beside_nu() {
    let bytes = ntm_wire::encode_in(&plan(), &frame(), ntm_wire::Written::NuAndMetres).expect("encode");
    assert_eq!(hex(&bytes), GOLDEN_PLAN_IN_BOTH);
    let value: ciborium::Value = ciborium::from_reader(bytes.as_slice()).expect("cbor");
    let twin = value.as_map().and_then(|m| m.iter().find(|(k, _)| k.as_text() == Some("trajectory_m")));
    let twin: Vec<[f64; 4]> = twin.expect("trajectory_m").1.deserialized().expect("rows");
    assert_eq!(twin, vec![[0.0, -75.0, 25.0, 50.0], [1.0, -25.0, 0.0, 50.0], [2.0, 50.0, -50.0, 25.0]]);
    assert_eq!(decode::<Plan>(&bytes, &limits()), Ok(plan()));
    // The plan of the first wire (no twin) still decodes.
    assert_eq!(decode::<Plan>(&unhex(GOLDEN_PLAN), &limits()), Ok(plan()));
}

#[test]
fn a_request_in_metres_is_answered_in_metres() {
    let request = cbor(vec![
        ("v", ciborium::Value::Integer(1.into())),
        ("starts_m", ciborium::Value::Array(vec![floats(&[-75.0, 25.0, 50.0])])),
        ("goals_m", ciborium::Value::Array(vec![floats(&[50.0, -50.0, 25.0])])),
    ]);
    let (req, frame_in) = ntm_wire::decode_in_frame::<PlanRequest>(&request, &limits()).expect("decodes");
    assert_eq!((req.starts, req.goals), (vec![[-0.5, 0.25, 0.5]], vec![[0.75, -0.5, 0.25]]));
    assert_eq!(frame_in, ntm_wire::PositionFrame::SiteMetres);
    let reply = PlanReply {
        v: WIRE_VERSION,
        planner: PlannerKind::Ntm,
        trajectories: vec![plan().trajectory],
        valid: vec![true],
        latency_ms: 3.0,
        reasons: vec![None],
    };
    let bytes = ntm_wire::encode_in(&reply, &frame(), ntm_wire::Written::Metres).expect("encode");
    let value: ciborium::Value = ciborium::from_reader(bytes.as_slice()).expect("cbor");
    let keys: Vec<&str> = value.as_map().expect("map").iter().filter_map(|(k, _)| k.as_text()).collect();
    assert!(keys.contains(&"trajectories_m") && !keys.contains(&"trajectories"), "{keys:?}");
    assert_eq!(decode::<PlanReply>(&bytes, &limits()), Ok(reply));
}

#[test]
fn a_state_in_metres_has_its_velocity_in_metres_per_second() {
    use ciborium::Value as V;
    let bytes = cbor(vec![
        ("v", V::Integer(1.into())),
        ("agent", V::Text("drone-7".into())),
        ("seq", V::Integer(1.into())),
        ("t_s", V::Float(3.0)),
        ("position_m", floats(&[0.0, 0.0, 30.0])),
        ("velocity_m_per_s", floats(&[5.0, -2.5, 0.0])),
        ("mode", V::Text("flying".into())),
    ]);
    let s = decode::<AgentState>(&bytes, &limits()).expect("decodes");
    assert_eq!(s.position, [0.25, 0.0, 0.3]);
    assert_eq!(s.velocity_nu_per_s, [0.05, -0.025, 0.0]);
}

#[test]
fn a_goal_command_in_metres() {
    use ciborium::Value as V;
    let bytes = cbor(vec![
        ("v", V::Integer(1.into())),
        ("agent", V::Text("drone-7".into())),
        ("seq", V::Integer(2.into())),
        ("goal_m", floats(&[25.0, 50.0, 40.0])),
    ]);
    let g = decode::<ntm_wire::GoalCommand>(&bytes, &limits()).expect("decodes");
    assert_eq!(g.goal, [0.5, 0.5, 0.4]);
    let high = cbor(vec![
        ("v", V::Integer(1.into())),
        ("agent", V::Text("drone-7".into())),
        ("seq", V::Integer(3.into())),
        ("goal_m", floats(&[25.0, 50.0, 400.0])),
    ]);
    assert_eq!(
        decode::<ntm_wire::GoalCommand>(&high, &limits()).map_err(|e| e.reason()),
        Err(RejectReason::OutOfBounds)
    );
}
