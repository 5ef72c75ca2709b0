//! What the 3D view shows of a mission, independent of the viewer: the monitor turns the
//! fleet's messages into [`ViewRecord`]s and hands them to a [`ViewSink`] (Rerun's, with the
//! `rerun` feature: `rerun_sink`). Everything is in the site frame (metres,
//! east-north-up, [`SiteFrame`]) and stamped on the mission clock.
//!
//! - The scene's mesh and flyable volume, once.
//! - Every drone's position, as its states report it; its plan, each time one arrives
//!   (a plan replaces the one before); what it flew so far, on every tick.
//! - Events: a drone holding, resuming, arriving; a collision of an airborne drone (flying
//!   or holding) as the states show it (the scene closer than the safety distance along
//!   the curve through two states' positions and velocities, or two drones' latest positions closer than the
//!   inter-agent distance, a sampled check: the simulator's own check is continuous); a
//!   payload the coordinator rejected.
//! - Each round's latency, conflicts before and after, and holds, as time series.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex, PoisonError};

use crate::world::hits_scene;
use ntm_common::metrics::Thresholds;
use ntm_common::site::SiteFrame;
use ntm_common::{Bounds, ExactSdf, Point, Scene, Vector};
use ntm_wire::{AgentMode, AgentState, CoordinatorStatus, Id, Plan, PlanAction, Rejection};

#[cfg(feature = "rerun")]
pub mod rerun_sink;

/// Most drones the view follows: anything on the network can name a new id, and each
/// costs a collision check per state; beyond this many, new ids are not shown.
pub const MAX_VIEWED_DRONES: usize = 1024;

/// A Rerun viewer's default gRPC address (`rerun` listens there when started alone).
pub const DEFAULT_VIEWER_URL: &str = "rerun+http://127.0.0.1:9876/proxy";

/// Where the monitor sends its view in Rerun (the `rerun` feature): a viewer, a file, or
/// both.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct RerunTargets {
    /// A viewer's gRPC proxy URL (`rerun+http://HOST:PORT/proxy`).
    pub connect: Option<String>,
    /// An `.rrd` file to write.
    pub save: Option<std::path::PathBuf>,
}

impl RerunTargets {
    /// Whether any target is set.
    pub fn any(&self) -> bool {
        self.connect.is_some() || self.save.is_some()
    }
}

/// Two drones' latest states further apart in mission time than this (s) are not
/// compared: one of them is stale. Within it, the older is carried forward by its velocity
/// to the newer's time.
const PAIR_CHECK_WINDOW_S: f64 = 0.5;
/// Chords the curve between two states is checked in against the scene.
const STEP_CHORDS: usize = 8;

/// The cubic Hermite curve from `p0` (tangent `m0`, nu per step) to `p1` (tangent `m1`) at
/// `u` in `[0, 1]`.
fn hermite(p0: Point, m0: Vector, p1: Point, m1: Vector, u: f32) -> Point {
    let (u2, u3) = (u * u, u * u * u);
    let h00 = 2.0 * u3 - 3.0 * u2 + 1.0;
    let h10 = u3 - 2.0 * u2 + u;
    let h01 = -2.0 * u3 + 3.0 * u2;
    let h11 = u3 - u2;
    Point::from(p0.coords * h00 + m0 * h10 + p1.coords * h01 + m1 * h11)
}

/// One thing the view shows. Positions are site-frame metres; `t_s` is mission time.
#[derive(Clone, Debug, PartialEq)]
pub enum ViewRecord {
    /// The obstacles and the flyable volume (static: shown at every time).
    Scene {
        /// Vertex positions (site m).
        vertices_m: Vec<[f32; 3]>,
        /// Vertex indices of each triangle, counter-clockwise seen from outside.
        triangles: Vec<[u32; 3]>,
        /// The flyable volume's lowest corner (site m).
        volume_min_m: [f32; 3],
        /// The flyable volume's highest corner (site m).
        volume_max_m: [f32; 3],
    },
    /// Where a drone is.
    Drone {
        /// Mission time of its state (s).
        t_s: f64,
        /// The drone.
        agent: Id,
        /// Its position (site m).
        position_m: [f32; 3],
        /// Its flight mode.
        mode: AgentMode,
        /// The radius a drone keeps clear of others (half the inter-agent distance, m).
        radius_m: f32,
    },
    /// A plan arrived for a drone: it replaces the one before.
    Plan {
        /// Mission time it was seen at (the latest state's time, s).
        t_s: f64,
        /// The drone.
        agent: Id,
        /// The plan's `seq`.
        seq: u64,
        /// Follow, hold or keep the last plan.
        action: PlanAction,
        /// The plan's positions (site m), in time order; empty unless `follow`.
        path_m: Vec<[f32; 3]>,
    },
    /// What a drone has flown so far.
    Flown {
        /// Mission time of its latest state (s).
        t_s: f64,
        /// The drone.
        agent: Id,
        /// Its reported positions (site m), in time order.
        path_m: Vec<[f32; 3]>,
    },
    /// Something happened.
    Event {
        /// Mission time it was seen at (s).
        t_s: f64,
        /// What happened.
        kind: EventKind,
        /// Where (site m), when it happened at a place.
        at_m: Option<[f32; 3]>,
        /// What to read in the event log.
        text: String,
    },
    /// A planning round's figures.
    Round {
        /// Mission time it was seen at (s).
        t_s: f64,
        /// From the round's start to its plans' publication (ms).
        latency_ms: f64,
        /// Colliding pairs among the round's input trajectories.
        conflicts_before: u32,
        /// Colliding pairs among its output trajectories.
        conflicts_after: u32,
        /// Drones told to hold.
        held: u32,
        /// Drones it replanned.
        planned: u32,
    },
}

/// What an [`ViewRecord::Event`] is about.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum EventKind {
    /// A drone began to hold.
    Hold,
    /// A holding drone flies again.
    Resume,
    /// A drone arrived.
    Arrival,
    /// A drone came closer to the scene than the safety distance (or left the volume).
    EnvironmentCollision,
    /// Two drones came closer than the inter-agent distance.
    InterAgentCollision,
    /// The coordinator rejected a payload.
    Rejection,
}

impl EventKind {
    /// Whether the event is a fault (shown as a warning or error).
    pub fn is_fault(self) -> bool {
        matches!(self, Self::EnvironmentCollision | Self::InterAgentCollision | Self::Rejection)
    }
}

/// Where the view's records go. A sink that fails logs it and goes on: the view never
/// stops the monitor.
pub trait ViewSink: Send {
    /// Shows `record`.
    fn record(&mut self, record: ViewRecord);
    /// Writes out what is buffered (at the end of the watch).
    fn flush(&mut self) {}
}

/// Keeps every record, shared: the view as a list that its maker can read while the
/// view holds a clone (for tests and for counting).
#[derive(Clone, Debug, Default)]
pub struct Recorded(Arc<Mutex<Vec<ViewRecord>>>);

impl Recorded {
    /// The records so far, in order.
    pub fn records(&self) -> Vec<ViewRecord> {
        self.0.lock().unwrap_or_else(PoisonError::into_inner).clone()
    }
}

impl ViewSink for Recorded {
    fn record(&mut self, record: ViewRecord) {
        self.0.lock().unwrap_or_else(PoisonError::into_inner).push(record);
    }
}

/// The view's state: what it has shown of each drone.
pub struct View {
    site: SiteFrame,
    sdf: ExactSdf,
    bounds: Bounds,
    thresholds: Thresholds,
    drones: BTreeMap<Id, DroneView>,
    /// The latest mission time a state reported (s): the time of records that carry none.
    now_s: f64,
    sink: Box<dyn ViewSink>,
}

/// What the view knows of one drone.
#[derive(Default)]
struct DroneView {
    mode: Option<AgentMode>,
    /// Mission time (s), position (nu) and velocity (nu/s) of its latest state.
    last: Option<(f64, Point, Vector)>,
    /// Its flown positions (site m) and how many were shown on the last tick.
    flown_m: Vec<[f32; 3]>,
    flown_shown: usize,
    /// Whether it has hit the scene already (each drone is reported once, as each pair).
    hit_scene: bool,
    /// The drones it has hit already (ids greater than its own).
    hit_drones: Vec<Id>,
}

impl std::fmt::Debug for View {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("View").field("drones", &self.drones.len()).field("now_s", &self.now_s).finish_non_exhaustive()
    }
}

impl View {
    /// A view of `scene` (its obstacles `sdf`, its collision `thresholds`) into `sink`;
    /// shows the scene at once.
    pub fn new(scene: &Scene, sdf: ExactSdf, thresholds: Thresholds, mut sink: Box<dyn ViewSink>) -> Self {
        let site = scene.site_frame();
        let m = |p: [f32; 3]| to_f32(site.site_m_from_nu(p.map(f64::from)));
        sink.record(ViewRecord::Scene {
            vertices_m: scene.mesh.vertices.iter().map(|&v| m(v)).collect(),
            triangles: scene.mesh.triangles.clone(),
            volume_min_m: m(scene.bounds.min.coords.into()),
            volume_max_m: m(scene.bounds.max.coords.into()),
        });
        Self { site, sdf, bounds: scene.bounds, thresholds, drones: BTreeMap::new(), now_s: 0.0, sink }
    }

    fn site_m(&self, p_nu: &Point) -> [f32; 3] {
        to_f32(self.site.site_m_from_nu([p_nu.x, p_nu.y, p_nu.z].map(f64::from)))
    }

    /// A drone's state: its position, a mode change as an event, collisions along its
    /// step since its previous state. States out of time order are dropped.
    pub fn on_state(&mut self, st: &AgentState) {
        if !self.drones.contains_key(&st.agent) && self.drones.len() >= MAX_VIEWED_DRONES {
            return;
        }
        let p = Point::new(st.position[0] as f32, st.position[1] as f32, st.position[2] as f32);
        let p_m = self.site_m(&p);
        let v =
            Vector::new(st.velocity_nu_per_s[0] as f32, st.velocity_nu_per_s[1] as f32, st.velocity_nu_per_s[2] as f32);
        let drone = self.drones.entry(st.agent.clone()).or_default();
        let previous = drone.last;
        if previous.is_some_and(|(t, ..)| t >= st.t_s) {
            return;
        }
        let previous_mode = drone.mode.replace(st.mode);
        drone.last = Some((st.t_s, p, v));
        drone.flown_m.push(p_m);
        self.now_s = self.now_s.max(st.t_s);
        let radius_m = self.thresholds.inter_distance_nu * self.site.metres_per_unit as f32 / 2.0;
        self.sink.record(ViewRecord::Drone {
            t_s: st.t_s,
            agent: st.agent.clone(),
            position_m: p_m,
            mode: st.mode,
            radius_m,
        });
        if let Some(kind) = mode_event(previous_mode, st.mode) {
            let text = format!("{} {}", st.agent, mode_text(kind));
            self.sink.record(ViewRecord::Event { t_s: st.t_s, kind, at_m: Some(p_m), text });
        }
        if airborne(st.mode) {
            self.check_collisions(st, previous.unwrap_or((st.t_s, p, v)), (p, v));
        }
    }

    /// The scene along the drone's step from its previous state `(t_s, position, velocity)`
    /// to this one's `(position, velocity)` (nu, nu/s) — the cubic through both states'
    /// positions and velocities, the curve a drone with an acceleration limit flies
    /// between two samples (a straight chord would cut its turns), in
    /// [`STEP_CHORDS`] chords — then its latest position against every other drone's
    /// (carried to this state's time by its velocity), each drone and pair reported once.
    fn check_collisions(&mut self, st: &AgentState, from: (f64, Point, Vector), now: (Point, Vector)) {
        let s = self.thresholds.safety_distance_nu;
        let to = now.0;
        let at_m = self.site_m(&to);
        let step_s = (st.t_s - from.0) as f32;
        let along = |u: f32| hermite(from.1, from.2 * step_s, now.0, now.1 * step_s, u);
        let hit = (0..STEP_CHORDS).any(|k| {
            let (u0, u1) = (k as f32 / STEP_CHORDS as f32, (k + 1) as f32 / STEP_CHORDS as f32);
            hits_scene(&along(u0), &along(u1), &self.sdf, &self.bounds, s)
        });
        if hit
            && let Some(d) = self.drones.get_mut(&st.agent)
            && !std::mem::replace(&mut d.hit_scene, true)
        {
            let text = format!("{} closer than {s} nu to the scene (or out of the volume)", st.agent);
            self.sink.record(ViewRecord::Event {
                t_s: st.t_s,
                kind: EventKind::EnvironmentCollision,
                at_m: Some(at_m),
                text,
            });
        }
        let d = self.thresholds.inter_distance_nu;
        let close: Vec<Id> = self
            .drones
            .iter()
            .filter(|(id, other)| {
                **id != st.agent
                    && other.mode.is_some_and(airborne)
                    && other.last.is_some_and(|(t, q, v)| {
                        let dt = st.t_s - t;
                        dt.abs() <= PAIR_CHECK_WINDOW_S && (q + v * dt as f32 - to).norm() < d
                    })
            })
            .map(|(id, _)| id.clone())
            .collect();
        for other in close {
            let (low, high) = if other < st.agent { (other, st.agent.clone()) } else { (st.agent.clone(), other) };
            let Some(first) = self.drones.get_mut(&low) else { continue };
            if first.hit_drones.contains(&high) {
                continue;
            }
            first.hit_drones.push(high.clone());
            let text = format!("{low} and {high} closer than {d} nu");
            self.sink.record(ViewRecord::Event {
                t_s: st.t_s,
                kind: EventKind::InterAgentCollision,
                at_m: Some(at_m),
                text,
            });
        }
    }

    /// A plan for a drone the view follows (or may still follow).
    /// A `keep_last` changes nothing the drone flies: it is not shown.
    pub fn on_plan(&mut self, plan: &Plan) {
        if plan.action == PlanAction::KeepLast {
            return;
        }
        if !self.drones.contains_key(&plan.agent) && self.drones.len() >= MAX_VIEWED_DRONES {
            return;
        }
        let path_m = plan.rows_site_m(&self.site).iter().map(|r| to_f32([r[1], r[2], r[3]])).collect();
        self.sink.record(ViewRecord::Plan {
            t_s: self.now_s,
            agent: plan.agent.clone(),
            seq: plan.seq,
            action: plan.action,
            path_m,
        });
    }

    /// A round's figures.
    pub fn on_status(&mut self, st: &CoordinatorStatus) {
        self.sink.record(ViewRecord::Round {
            t_s: self.now_s,
            latency_ms: st.latency_ms,
            conflicts_before: st.conflicts_before,
            conflicts_after: st.conflicts_after,
            held: u32::try_from(st.held.len()).unwrap_or(u32::MAX),
            planned: st.planned,
        });
    }

    /// A rejection, as an event.
    pub fn on_rejection(&mut self, r: &Rejection) {
        let text = format!("rejected {} ({:?}): {}", r.key, r.reason, r.detail);
        self.sink.record(ViewRecord::Event { t_s: self.now_s, kind: EventKind::Rejection, at_m: None, text });
    }

    /// What each drone flew, for the drones that moved since the last tick.
    pub fn on_tick(&mut self) {
        for (agent, d) in &mut self.drones {
            if d.flown_m.len() > d.flown_shown.max(1) {
                d.flown_shown = d.flown_m.len();
                let t_s = d.last.map_or(self.now_s, |(t, ..)| t);
                self.sink.record(ViewRecord::Flown { t_s, agent: agent.clone(), path_m: d.flown_m.clone() });
            }
        }
    }

    /// Shows the last flown paths and flushes the sink.
    pub fn finish(mut self) {
        self.on_tick();
        self.sink.flush();
    }
}

/// Whether a drone in `mode` is in the air, where collisions count (as the simulator's
/// own check: not on its pad before its first plan, not landed at its goal).
fn airborne(mode: AgentMode) -> bool {
    matches!(mode, AgentMode::Flying | AgentMode::Holding)
}

fn to_f32(p: [f64; 3]) -> [f32; 3] {
    p.map(|x| x as f32)
}

/// The event a mode change is, if any.
fn mode_event(before: Option<AgentMode>, now: AgentMode) -> Option<EventKind> {
    match (before, now) {
        (Some(b), n) if b == n => None,
        (_, AgentMode::Holding) => Some(EventKind::Hold),
        (Some(AgentMode::Holding), AgentMode::Flying) => Some(EventKind::Resume),
        (_, AgentMode::Arrived) => Some(EventKind::Arrival),
        _ => None,
    }
}

fn mode_text(kind: EventKind) -> &'static str {
    match kind {
        EventKind::Hold => "holds",
        EventKind::Resume => "flies again",
        EventKind::Arrival => "arrived",
        _ => "",
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ntm_wire::WIRE_VERSION;

    fn state(agent: &str, t_s: f64, p: [f64; 3], mode: AgentMode) -> AgentState {
        AgentState {
            v: WIRE_VERSION,
            agent: Id::try_from(agent).expect("id"),
            seq: (t_s * 10.0) as u64,
            t_s,
            position: p,
            velocity_nu_per_s: [0.0; 3],
            mode,
            plan_seq: None,
            clock_rate: None,
        }
    }

    fn view() -> (View, Recorded, Scene) {
        let scene = Scene::builtin("stonehenge").expect("built-in");
        let sdf = ExactSdf::new(&scene.mesh).expect("sdf");
        let shared = Recorded::default();
        (View::new(&scene, sdf, Thresholds::default(), Box::new(shared.clone())), shared, scene)
    }

    fn events(s: &Recorded) -> Vec<EventKind> {
        s.records()
            .iter()
            .filter_map(|r| if let ViewRecord::Event { kind, .. } = r { Some(*kind) } else { None })
            .collect()
    }

    #[test]
    fn the_scene_is_shown_once_in_site_metres() {
        let (_view, shared, scene) = view();
        let records = shared.records();
        let [ViewRecord::Scene { vertices_m, triangles, volume_min_m, volume_max_m }] = records.as_slice() else {
            panic!("expected the scene alone, got {records:?}")
        };
        assert_eq!(triangles, &scene.mesh.triangles);
        assert_eq!(vertices_m.len(), scene.mesh.vertices.len());
        let site = scene.site_frame();
        let expect = site.site_m_from_nu(scene.mesh.vertices[7].map(f64::from));
        for k in 0..3 {
            assert!((f64::from(vertices_m[7][k]) - expect[k]).abs() < 1e-3);
        }
        // A built-in's site origin is its centre on the ground: the volume spans it.
        let size_m = (scene.bounds.max - scene.bounds.min) * scene.metres_per_unit;
        for k in 0..3 {
            assert!((volume_max_m[k] - volume_min_m[k] - size_m[k]).abs() < 1e-3, "axis {k}");
        }
        assert_eq!(volume_min_m[2], 0.0);
    }

    #[test]
    fn modes_become_events_and_flown_paths_grow() {
        let (mut view, shared, _) = view();
        let high = 0.45;
        view.on_state(&state("a", 0.0, [-0.9, -0.9, high], AgentMode::Waiting));
        view.on_state(&state("a", 0.1, [-0.9, -0.85, high], AgentMode::Flying));
        view.on_state(&state("a", 0.2, [-0.9, -0.85, high], AgentMode::Holding));
        view.on_state(&state("a", 0.15, [0.0, 0.0, high], AgentMode::Flying)); // late: dropped
        view.on_tick();
        view.on_state(&state("a", 0.3, [-0.9, -0.8, high], AgentMode::Flying));
        view.on_state(&state("a", 0.4, [-0.9, -0.8, high], AgentMode::Arrived));
        view.on_tick();
        view.on_tick(); // nothing new: nothing shown
        assert_eq!(events(&shared), [EventKind::Hold, EventKind::Resume, EventKind::Arrival]);
        let records = shared.records();
        let drones = records.iter().filter(|r| matches!(r, ViewRecord::Drone { .. })).count();
        assert_eq!(drones, 5);
        let flown: Vec<usize> = records
            .iter()
            .filter_map(|r| if let ViewRecord::Flown { path_m, .. } = r { Some(path_m.len()) } else { None })
            .collect();
        assert_eq!(flown, [3, 5]);
    }

    #[test]
    fn collisions_are_events_once_each() {
        let (mut view, shared, scene) = view();
        let d = Thresholds::default().inter_distance_nu as f64;
        let z = 0.45;
        // Two drones a half distance apart, twice: one event.
        for t in [0.0, 0.1] {
            view.on_state(&state("b", t, [0.5, 0.5, z], AgentMode::Flying));
            view.on_state(&state("a", t, [0.5 + d / 2.0, 0.5, z], AgentMode::Flying));
        }
        // Two on their pads as close (on the ground, not yet flying): not compared.
        view.on_state(&state("p", 0.1, [0.2, -0.5, 0.0], AgentMode::Waiting));
        view.on_state(&state("q", 0.1, [0.2 + d / 2.0, -0.5, 0.0], AgentMode::Waiting));
        // A third one as close, but its state a second older than theirs: not compared.
        view.on_state(&state("c", 0.1 - 1.0 + 1e-9, [0.5, 0.5 + d / 2.0, z], AgentMode::Flying));
        // A drone that flies out through the ceiling: one event, however long it stays.
        let top = f64::from(scene.bounds.max.z);
        view.on_state(&state("e", 0.0, [-0.5, 0.5, top - 0.01], AgentMode::Flying));
        view.on_state(&state("e", 0.1, [-0.5, 0.5, top + 0.01], AgentMode::Flying));
        view.on_state(&state("e", 0.2, [-0.5, 0.5, top + 0.02], AgentMode::Flying));
        assert_eq!(events(&shared), [EventKind::InterAgentCollision, EventKind::EnvironmentCollision]);
        let records = shared.records();
        let texts: Vec<&str> = records
            .iter()
            .filter_map(|r| if let ViewRecord::Event { text, .. } = r { Some(text.as_str()) } else { None })
            .collect();
        assert!(texts[0].starts_with("a and b"), "{texts:?}");
    }

    #[test]
    fn plans_are_shown_in_metres_and_the_view_is_bounded() {
        let (mut view, shared, scene) = view();
        let mut plan = Plan {
            v: WIRE_VERSION,
            agent: Id::try_from("a").expect("id"),
            round: 1,
            seq: 3,
            intent_seq: 1,
            action: PlanAction::Follow,
            valid: true,
            keep_seq: None,
            time_base_s: 2.0,
            trajectory: vec![[0.0, 0.1, 0.2, 0.3], [1.0, 0.2, 0.2, 0.3]],
            term: None,
            coordinator: None,
            region: None,
        };
        view.on_plan(&plan);
        for k in 0..MAX_VIEWED_DRONES + 5 {
            view.on_state(&state(&format!("d{k}"), 1.0, [-0.9, -0.9 + k as f64 * 1e-3, 0.45], AgentMode::Waiting));
        }
        plan.agent = Id::try_from("newcomer").expect("id");
        view.on_plan(&plan);
        let records = shared.records();
        let plans: Vec<&ViewRecord> = records.iter().filter(|r| matches!(r, ViewRecord::Plan { .. })).collect();
        let [ViewRecord::Plan { path_m, seq: 3, t_s, .. }] = plans.as_slice() else { panic!("{plans:?}") };
        assert_eq!(*t_s, 0.0);
        let mpu = scene.metres_per_unit;
        assert!((path_m[1][0] - path_m[0][0] - 0.1 * mpu).abs() < 1e-3);
        let drones = records.iter().filter(|r| matches!(r, ViewRecord::Drone { .. })).count();
        assert_eq!(drones, MAX_VIEWED_DRONES);
    }
}
