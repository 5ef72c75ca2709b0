//! Garbage on the wire, sent over Zenoh to a running coordinator: every kind is rejected
//! with its reason on the rejection key and counted in the status, and the coordinator
//! keeps planning for a well-behaved drone afterwards. The plan service answers garbage
//! with an error reply carrying the rejection, and a good request with valid plans.

use std::time::Duration;

use ntm_common::Point;
use ntm_net as net;
use ntm_tests::{Fabric, RunningCoordinator, Z, within};
use ntm_wire::{
    self as wire, AgentIntent, CoordinatorStatus, FleetKeys, Id, Limits, Plan, PlanAction, PlanReply, PlanRequest,
    RejectReason, Rejection, WIRE_VERSION,
};

use crate::support::{SERIAL, coordinator_config, missions, planner, scene};

fn intent(agent: &str, start: Point, goal: Point) -> AgentIntent {
    let p = |q: Point| [q.x, q.y, q.z].map(f64::from);
    AgentIntent {
        v: WIRE_VERSION,
        agent: Id::try_from(agent).expect("id"),
        seq: 1,
        time_base_s: 0.0,
        start: p(start),
        goal: p(goal),
        trajectory: vec![[0.0, p(start)[0], p(start)[1], p(start)[2]], [1.0, p(start)[0], p(start)[1], p(start)[2]]],
        grounded: true,
        plan_seq: None,
        late_by_s: None,
    }
}

fn bytes(msg: &AgentIntent) -> Vec<u8> {
    wire::encode(msg).expect("encode")
}

/// A point inside an obstacle of the test scene.
fn inside_obstacle() -> Point {
    let (scene, sdf) = scene();
    let b = scene.bounds;
    (0..40)
        .flat_map(|i| (0..40).map(move |j| (i, j)))
        .map(|(i, j)| {
            Point::new(
                b.min.x + (b.max.x - b.min.x) * i as f32 / 40.0,
                b.min.y + (b.max.y - b.min.y) * j as f32 / 40.0,
                0.05,
            )
        })
        .find(|p| sdf.distance(p) < -0.01)
        .expect("the scene has obstacles near the ground")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn garbage_is_rejected_with_reasons_and_the_coordinator_stays_up() -> anyhow::Result<()> {
    let _serial = SERIAL.lock().await;
    let fabric = Fabric::start().await?;
    let coordinator = RunningCoordinator::start(&fabric, coordinator_config("fw"), planner()).await?;
    let keys = FleetKeys::new(&Id::try_from("fw")?);
    let limits = Limits { bounds: scene().0.bounds };
    let client = fabric.session().await?;
    let rejections = client.declare_subscriber(keys.rejections()).with(net::queue()).await.z()?;
    let status = client.declare_subscriber(keys.status()).with(net::queue()).await.z()?;

    let m = missions(2, 9, "w");
    let (start, goal) = (m[0].start, m[0].goal);
    let good = intent("good", start, goal);
    let mut nan = intent("nan", start, goal);
    nan.trajectory[1][2] = f64::NAN;
    let mut old = intent("old", start, goal);
    old.v = 99;
    let mut short = intent("short", start, goal);
    short.trajectory.truncate(1);
    let outside = intent("outside", start, Point::new(5.0, 5.0, 5.0));
    let buried = intent("buried", inside_obstacle(), goal);
    let cases: Vec<(&str, Vec<u8>, RejectReason)> = vec![
        ("junk", b"\xff\x00 not cbor".to_vec(), RejectReason::Malformed),
        ("old", bytes(&old), RejectReason::UnsupportedVersion),
        ("nan", bytes(&nan), RejectReason::NonFinite),
        ("buried", bytes(&buried), RejectReason::InsideObstacle),
        ("outside", bytes(&outside), RejectReason::OutOfBounds),
        ("short", bytes(&short), RejectReason::WrongLength),
        ("other", bytes(&good), RejectReason::Inconsistent),
    ];
    let publisher = |key: String| {
        let client = client.clone();
        async move { net::publisher(&client, key, net::Urgency::Data).await }
    };
    for (agent, payload, _) in &cases {
        publisher(keys.intent(&Id::try_from(*agent)?)).await?.put(payload.clone()).await.z()?;
    }
    // A duplicate: "dup" is alive and flying from one start; another drone claims the id.
    let dup_id = Id::try_from("dup")?;
    let _dup_token = client.liveliness().declare_token(keys.agent_alive(&dup_id)).await.z()?;
    let dup_pub = publisher(keys.intent(&dup_id)).await?;
    let dup = intent("dup", m[1].start, m[1].goal);
    dup_pub.put(bytes(&dup)).await.z()?;
    let mut impostor = intent("dup", start, goal);
    impostor.seq = 2;

    let mut expected: Vec<(String, RejectReason)> =
        cases.iter().map(|(a, _, r)| (keys.intent(&Id::try_from(*a).expect("id")), *r)).collect();
    expected.push((keys.intent(&dup_id), RejectReason::DuplicateAgent));
    let mut sent_impostor = false;
    within(Duration::from_secs(60), "every rejection", async {
        while !expected.is_empty() {
            // The impostor goes out once the first "dup" intent has certainly been taken in.
            if !sent_impostor && expected.len() == 1 {
                dup_pub.put(bytes(&impostor)).await.z()?;
                sent_impostor = true;
            }
            let s = rejections.recv_async().await.z()?;
            let r: Rejection = wire::decode(&s.payload().to_bytes(), &limits)?;
            let before = expected.len();
            expected.retain(|(k, reason)| !(r.key == *k && r.reason == *reason));
            anyhow::ensure!(expected.len() < before, "unexpected rejection {r:?}");
        }
        anyhow::Ok(())
    })
    .await??;

    // Still up: a well-behaved drone gets a valid plan.
    let good_id = Id::try_from("good")?;
    let plans = client.declare_subscriber(keys.plan(&good_id)).with(net::queue()).await.z()?;
    let _token = client.liveliness().declare_token(keys.agent_alive(&good_id)).await.z()?;
    publisher(keys.intent(&good_id)).await?.put(bytes(&good)).await.z()?;
    let plan: Plan = within(Duration::from_secs(60), "a plan for the good drone", async {
        loop {
            let s = plans.recv_async().await.z()?;
            let p: Plan = wire::decode(&s.payload().to_bytes(), &limits)?;
            if p.action == PlanAction::Follow {
                return anyhow::Ok(p);
            }
        }
    })
    .await??;
    assert!(plan.valid && plan.trajectory.len() >= 2);
    let last = plan.trajectory[plan.trajectory.len() - 1];
    assert!(
        (last[1] - f64::from(goal.x)).abs() < 1e-4 && (last[3] - f64::from(goal.z)).abs() < 1e-4,
        "ends at the goal"
    );
    let counted: CoordinatorStatus = within(Duration::from_secs(30), "a status counting the rejections", async {
        loop {
            let s = status.recv_async().await.z()?;
            let st: CoordinatorStatus = wire::decode(&s.payload().to_bytes(), &limits)?;
            if st.rejected_total >= 8 {
                return anyhow::Ok(st);
            }
        }
    })
    .await??;
    assert_eq!(counted.rejected_total, 8);

    // The plan service: garbage gets an error reply with the rejection; a good request plans.
    let replies =
        client.get(keys.plan_service()).payload(b"\x00garbage".to_vec()).timeout(Duration::from_secs(30)).await.z()?;
    let reply = within(Duration::from_secs(30), "the service's error reply", replies.recv_async()).await?.z()?;
    let err = reply.result().err().map(|e| e.payload().to_bytes().into_owned()).expect("an error reply");
    let rejection: Rejection = wire::decode(&err, &limits)?;
    assert_eq!(rejection.reason, RejectReason::Malformed);
    let request = PlanRequest {
        v: WIRE_VERSION,
        starts: m.iter().map(|x| [x.start.x, x.start.y, x.start.z].map(f64::from)).collect(),
        goals: m.iter().map(|x| [x.goal.x, x.goal.y, x.goal.z].map(f64::from)).collect(),
    };
    let replies =
        client.get(keys.plan_service()).payload(wire::encode(&request)?).timeout(Duration::from_secs(30)).await.z()?;
    let reply = within(Duration::from_secs(30), "the service's reply", replies.recv_async()).await?.z()?;
    let ok = reply.result().map_err(|_| anyhow::anyhow!("an error reply to a good request"))?;
    let answer: PlanReply = wire::decode(&ok.payload().to_bytes(), &limits)?;
    assert_eq!(answer.trajectories.len(), 2);
    assert_eq!(answer.valid, vec![true, true], "two free missions plan valid");

    coordinator.stop().await?;
    client.close().await.z()?;
    fabric.close().await
}
