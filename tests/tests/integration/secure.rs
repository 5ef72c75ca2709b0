//! The secured profile (WIRE.md, *Security*): a router that takes only mutually
//! authenticated TLS and lets each identity do only what its role may. A drone with its
//! own certificate forges another drone's intent, a plan to that drone, a status, a
//! coordinator token and a plan-service answer, over and over while the fleet flies:
//! none of it reaches anyone (counted by a monitor that hears everything it may, and by
//! the victim), and the mission is clean. The same attack on a plain router is delivered
//! (the counts can see it). Without a certificate of the fleet's CA nothing connects; a
//! revoked identity's link opens but nothing it sends gets through.

use std::collections::HashSet;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use ntm_net::credentials::{self, CredentialsSpec, FleetFiles, FleetIdentities};
use ntm_tests::{Expect, Fabric, MONITOR, RunningCoordinator, Z, close_all, within};
use ntm_wire::{self as wire, FleetKeys, Id, Plan, PlanAction, WIRE_VERSION};
use zenoh::sample::SampleKind;

use crate::fabric::fly;
use crate::support::{SERIAL, coordinator_config, missions, planner, swarm_config};

const FLEET: &str = "fsec";

fn ids(names: &[&str]) -> Vec<Id> {
    names.iter().map(|n| Id::try_from(*n).expect("id")).collect()
}

/// Credentials of fleet [`FLEET`] for a router on `tls/127.0.0.1`, written into `dir`.
fn credentials_for(dir: &Path, agents: Vec<Id>) -> anyhow::Result<FleetFiles> {
    let spec = CredentialsSpec {
        identities: FleetIdentities {
            fleet: Id::try_from(FLEET)?,
            coordinators: ids(&["coordinator"]),
            agents,
            monitors: ids(&[MONITOR]),
        },
        router_endpoints: vec!["tls/127.0.0.1:7447".into()],
        router_names: Vec::new(),
        router_listen: vec!["tls/127.0.0.1:0".into()],
        valid_days: 1,
    };
    let files = FleetFiles::new(dir);
    credentials::write_fleet(&files, &spec)?;
    Ok(files)
}

/// What the attacker sends; each payload is told apart by its bytes.
struct Forgeries {
    intent: Vec<u8>,
    plan: Vec<u8>,
    status: Vec<u8>,
    reply: Vec<u8>,
}

impl Forgeries {
    /// A plan that would send `victim` straight up at once (valid on the wire), an
    /// intent in its name with another goal and a poisoning `seq`, a status and a
    /// plan-service answer.
    fn against(victim: &Id) -> anyhow::Result<Self> {
        let plan = Plan {
            v: WIRE_VERSION,
            agent: victim.clone(),
            round: u64::MAX / 2,
            seq: 1,
            intent_seq: 1,
            action: PlanAction::Follow,
            valid: true,
            keep_seq: None,
            time_base_s: 0.0,
            trajectory: vec![[0.0, 0.0, 0.0, 0.1], [1.0, 0.0, 0.0, 0.9]],
            term: Some(u64::MAX / 2),
            coordinator: Some(Id::try_from("forger")?),
            region: None,
        };
        let intent = ntm_wire::AgentIntent {
            v: WIRE_VERSION,
            agent: victim.clone(),
            seq: u64::MAX,
            time_base_s: 0.0,
            start: [0.0, 0.0, 0.1],
            goal: [0.9, 0.9, 0.9],
            trajectory: vec![[0.0, 0.0, 0.0, 0.1], [1.0, 0.0, 0.0, 0.1]],
            grounded: true,
            plan_seq: None,
            late_by_s: None,
        };
        Ok(Self {
            intent: wire::encode(&intent)?,
            plan: wire::encode(&plan)?,
            status: b"forged status".to_vec(),
            reply: b"forged plan-service reply".to_vec(),
        })
    }

    fn all(&self) -> HashSet<Vec<u8>> {
        [&self.intent, &self.plan, &self.status, &self.reply].into_iter().cloned().collect()
    }
}

/// The attacker's standing declarations: a coordinator token and a plan-service
/// queryable that answers with a forgery.
struct Standing {
    _token: Option<zenoh::liveliness::LivelinessToken>,
    _queryable: Option<zenoh::query::Queryable<()>>,
}

/// Declares the attacker's token and queryable (a refusal by the router is not an error
/// of the attacker's session, so either may be declared and still reach nobody).
async fn stand(attacker: &zenoh::Session, keys: &FleetKeys, forged: &Forgeries) -> Standing {
    let token = attacker.liveliness().declare_token(keys.coordinator_alive()).await.ok();
    let reply = forged.reply.clone();
    let service = keys.plan_service();
    let queryable = attacker
        .declare_queryable(&service)
        .callback(move |query| {
            use zenoh::Wait as _;
            let _ = query.reply(query.key_expr().clone(), reply.clone()).wait();
        })
        .await
        .ok();
    Standing { _token: token, _queryable: queryable }
}

/// Puts the forged intent, plan and status once.
async fn forge(attacker: &zenoh::Session, keys: &FleetKeys, victim: &Id, forged: &Forgeries) {
    let _ = attacker.put(keys.intent(victim), forged.intent.clone()).await;
    let _ = attacker.put(keys.plan(victim), forged.plan.clone()).await;
    let _ = attacker.put(keys.status(), forged.status.clone()).await;
}

/// Counts the samples under `key` whose payload is one of `forged` (and all others).
struct Counter {
    forged: Arc<AtomicUsize>,
    genuine: Arc<AtomicUsize>,
    _subscriber: zenoh::pubsub::Subscriber<()>,
}

async fn count(session: &zenoh::Session, key: String, forged: HashSet<Vec<u8>>) -> anyhow::Result<Counter> {
    let (f, g) = (Arc::new(AtomicUsize::new(0)), Arc::new(AtomicUsize::new(0)));
    let (fc, gc) = (f.clone(), g.clone());
    let subscriber = session
        .declare_subscriber(key)
        .callback(move |s| {
            let counter = if forged.contains(s.payload().to_bytes().as_ref()) { &fc } else { &gc };
            counter.fetch_add(1, Ordering::Relaxed);
        })
        .await
        .z()?;
    Ok(Counter { forged: f, genuine: g, _subscriber: subscriber })
}

/// The replies to one plan-service query (a garbage payload: the real coordinator
/// answers with an error), as (forged, genuine).
async fn ask_service(session: &zenoh::Session, keys: &FleetKeys, forged: &Forgeries) -> anyhow::Result<(usize, usize)> {
    // Every queryable is asked (a forged one, were it routed, would answer too), and the
    // coordinator is given time under a loaded machine (a run of the whole suite once saw
    // no reply within 10 s).
    let replies = session
        .get(keys.plan_service())
        .payload(b"\x00not a request".to_vec())
        .target(zenoh::query::QueryTarget::All)
        .timeout(Duration::from_secs(20))
        .await
        .z()?;
    let (mut bad, mut good) = (0, 0);
    within(Duration::from_secs(30), "the plan service's replies", async {
        while let Ok(reply) = replies.recv_async().await {
            match reply.result() {
                Ok(s) if s.payload().to_bytes().as_ref() == forged.reply.as_slice() => bad += 1,
                _ => good += 1,
            }
        }
    })
    .await?;
    Ok((bad, good))
}

/// Liveliness events on `key` (puts, deletes) as they come.
async fn token_events(
    session: &zenoh::Session,
    key: String,
) -> anyhow::Result<zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>> {
    session.liveliness().declare_subscriber(key).history(true).await.z()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_secured_fleet_flies_while_a_drone_forges_and_nothing_forged_gets_through() -> anyhow::Result<()> {
    let _serial = SERIAL.lock().await;
    let dir = tempfile::tempdir()?;
    let mission = missions(8, 11, "drone-");
    let files = credentials_for(dir.path(), mission.iter().map(|m| m.id.clone()).collect())?;
    let fabric = Fabric::start_secured(files.clone()).await?;
    let keys = FleetKeys::new(&Id::try_from(FLEET)?);
    let (attacker_id, victim) = (mission[0].id.clone(), mission[1].id.clone());
    let forged = Forgeries::against(&victim)?;

    // A monitor hears all it may (everything of the fleet); the victim's own identity
    // listens on its plan key too.
    let observer = fabric.session().await?;
    let on_victim_plan = count(&observer, keys.plan(&victim), forged.all()).await?;
    let on_victim_intent = count(&observer, keys.intent(&victim), forged.all()).await?;
    let on_status = count(&observer, keys.status(), forged.all()).await?;
    let victim_session = fabric.session_as(&files.agent(&victim)).await?;
    let at_victim = count(&victim_session, keys.plan(&victim), forged.all()).await?;
    let coordinator_token = token_events(&observer, keys.coordinator_alive()).await?;

    let coordinator_session = fabric.session_as(&files.coordinator(&Id::try_from("coordinator")?)).await?;
    let coordinator = RunningCoordinator::start_on(
        &fabric,
        coordinator_session,
        coordinator_config(FLEET),
        planner(),
        Expect::Active,
    )
    .await?;

    // The attacker: drone 000's own certificate, forging for drone 001 every 100 ms.
    let attacker = fabric.session_as(&files.agent(&attacker_id)).await?;
    let standing = stand(&attacker, &keys, &forged).await;
    let rounds = Arc::new(AtomicUsize::new(0));
    let forging = {
        let (attacker, keys, victim, rounds) = (attacker.clone(), keys.clone(), victim.clone(), rounds.clone());
        let forged = Forgeries::against(&victim)?;
        tokio::spawn(async move {
            loop {
                forge(&attacker, &keys, &victim, &forged).await;
                rounds.fetch_add(1, Ordering::Relaxed);
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        })
    };

    let mut sessions = Vec::new();
    for m in &mission {
        sessions.push(fabric.session_as(&files.agent(&m.id)).await?);
    }
    let report = fly(&sessions, &swarm_config(FLEET, mission)).await?;
    assert_eq!(report.arrived, 8);
    let (bad_replies, good_replies) = ask_service(&observer, &keys, &forged).await?;
    forging.abort();

    let seen = |c: &Counter| (c.forged.load(Ordering::Relaxed), c.genuine.load(Ordering::Relaxed));
    let rounds = rounds.load(Ordering::Relaxed);
    assert!(rounds >= 10, "the attacker forged throughout the mission ({rounds} rounds)");
    eprintln!(
        "{rounds} rounds of forgeries (intent, plan, status); forged/genuine samples heard: victim's plan {:?} (at the victim {:?}), victim's intent {:?}, status {:?}; \
         plan-service replies {bad_replies}/{good_replies}",
        seen(&on_victim_plan),
        seen(&at_victim),
        seen(&on_victim_intent),
        seen(&on_status)
    );
    for (what, c) in [
        ("the victim's plan key", &on_victim_plan),
        ("the victim itself", &at_victim),
        ("the victim's intent key", &on_victim_intent),
        ("the status key", &on_status),
    ] {
        let (f, g) = seen(c);
        assert_eq!(f, 0, "a forgery reached {what}");
        assert!(g > 0, "{what}: the genuine traffic was heard (the count can see)");
    }
    assert_eq!((bad_replies, good_replies), (0, 1), "only the coordinator answers the plan service");

    // The attacker's coordinator token did not get in: when the coordinator stops, its
    // token's deletion reaches the fleet.
    let summary = coordinator.stop().await?;
    within(Duration::from_secs(10), "the coordinator token's deletion", async {
        while let Ok(s) = coordinator_token.recv_async().await {
            if s.kind() == SampleKind::Delete {
                return;
            }
        }
    })
    .await?;
    assert_eq!(summary.rejected_total, 1, "only the garbage plan-service query was rejected: {summary:?}");
    drop(standing);
    close_all(sessions).await?;
    close_all(vec![attacker, victim_session, observer]).await?;
    fabric.close().await
}

/// The control of the test above: the same attack on a router without the profile
/// reaches the victim, the monitor and the plan service's askers.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn without_the_profile_the_same_forgeries_are_delivered() -> anyhow::Result<()> {
    let _serial = SERIAL.lock().await;
    let fabric = Fabric::start().await?;
    let keys = FleetKeys::new(&Id::try_from(FLEET)?);
    let victim = Id::try_from("drone-001")?;
    let forged = Forgeries::against(&victim)?;
    let observer = fabric.session().await?;
    let victim_session = fabric.session().await?;
    let at_victim = count(&victim_session, keys.plan(&victim), forged.all()).await?;
    let on_intent = count(&observer, keys.intent(&victim), forged.all()).await?;
    let on_status = count(&observer, keys.status(), forged.all()).await?;
    let coordinator_token = token_events(&observer, keys.coordinator_alive()).await?;
    let attacker = fabric.session().await?;
    let standing = stand(&attacker, &keys, &forged).await;
    within(Duration::from_secs(10), "the forgeries to arrive", async {
        loop {
            forge(&attacker, &keys, &victim, &forged).await;
            let arrived = [&at_victim, &on_intent, &on_status].iter().all(|c| c.forged.load(Ordering::Relaxed) > 0);
            if arrived {
                return;
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    })
    .await?;
    let token = within(Duration::from_secs(10), "the forged coordinator token", coordinator_token.recv_async()).await?;
    assert_eq!(token.z()?.kind(), SampleKind::Put);
    assert_eq!(ask_service(&observer, &keys, &forged).await?, (1, 0), "the forged queryable answers");
    drop(standing);
    close_all(vec![attacker, victim_session, observer]).await?;
    fabric.close().await
}

/// A client config like `config` but presenting no certificate of its own.
fn without_certificate(config: &Path, out: &Path) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(config)?;
    let json: String = text.lines().filter(|l| !l.trim_start().starts_with("//")).collect::<Vec<_>>().join("\n");
    let mut value: serde_json::Value = serde_json::from_str(&json)?;
    let tls = value["transport"]["link"]["tls"].as_object_mut().ok_or_else(|| anyhow::anyhow!("no tls section"))?;
    assert!(tls.remove("connect_certificate_base64").is_some() && tls.remove("connect_private_key_base64").is_some());
    std::fs::write(out, serde_json::to_string(&value)?)?;
    Ok(())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn only_the_fleet_s_live_identities_get_through() -> anyhow::Result<()> {
    let _serial = SERIAL.lock().await;
    let dir = tempfile::tempdir()?;
    let other = tempfile::tempdir()?;
    let (kept, revoked) = (Id::try_from("drone-000")?, Id::try_from("drone-001")?);
    // drone-001 is revoked: the fleet is written again without it (same CA).
    credentials_for(dir.path(), vec![kept.clone(), revoked.clone()])?;
    let files = credentials_for(dir.path(), vec![kept.clone()])?;
    let foreign = credentials_for(other.path(), vec![kept.clone()])?;
    let fabric = Fabric::start_secured(files.clone()).await?;
    let keys = FleetKeys::new(&Id::try_from(FLEET)?);

    // No certificate, another CA's certificate, plain TCP: no session opens.
    let bare = dir.path().join("bare.json5");
    without_certificate(&files.monitor(&Id::try_from(MONITOR)?), &bare)?;
    assert!(fabric.session_as(&bare).await.is_err(), "a client without a certificate connected");
    assert!(fabric.session_as(&foreign.agent(&kept)).await.is_err(), "a certificate of another CA connected");
    let tcp = fabric.endpoint.replace("tls/", "tcp/");
    assert!(fabric.session_via(&tcp).await.is_err(), "a plain TCP client connected");

    // The revoked drone's link opens (Zenoh's TLS takes no revocation list), but what it
    // publishes reaches nobody, while the kept drone's does.
    let observer = fabric.session().await?;
    let heard_kept = count(&observer, keys.intent(&kept), HashSet::new()).await?;
    let heard_revoked = count(&observer, keys.intent(&revoked), HashSet::new()).await?;
    let kept_session = fabric.session_as(&files.agent(&kept)).await?;
    let revoked_session = fabric.session_as(&files.agent(&revoked)).await?;
    within(Duration::from_secs(10), "the kept drone's intents", async {
        while heard_kept.genuine.load(Ordering::Relaxed) < 10 {
            let _ = kept_session.put(keys.intent(&kept), b"intent".to_vec()).await;
            let _ = revoked_session.put(keys.intent(&revoked), b"intent".to_vec()).await;
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    })
    .await?;
    assert_eq!(heard_revoked.genuine.load(Ordering::Relaxed), 0, "the revoked drone got through");
    close_all(vec![observer, kept_session, revoked_session]).await?;
    fabric.close().await
}
