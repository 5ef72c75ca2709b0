//! The messages. Field docs give units and frames; `WIRE.md` mirrors them.

use serde::{Deserialize, Serialize};

use crate::lenient;
use crate::site::{Shape, SiteKey};
use crate::{Limits, MAX_ID_LEN, MAX_REQUEST_AGENTS, MAX_WAYPOINTS, WireError, WireMessage};
use ntm_common::trajectory::{Trajectory, TrajectoryError, Waypoint};
use ntm_common::{Bounds, Point};

/// An agent, fleet or coordinator id: 1 to [`MAX_ID_LEN`] bytes of `[A-Za-z0-9_-]`, so
/// that it is one key-expression chunk.
#[derive(Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct Id(String);

/// An id that breaks the rule of [`Id`].
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
#[error("invalid id {0:?}: expected 1 to 64 characters of [A-Za-z0-9_-]")]
pub struct InvalidId(pub String);

impl Id {
    /// The id as text.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl TryFrom<String> for Id {
    type Error = InvalidId;
    fn try_from(s: String) -> Result<Self, InvalidId> {
        let ok = !s.is_empty()
            && s.len() <= MAX_ID_LEN
            && s.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
        if ok { Ok(Self(s)) } else { Err(InvalidId(s)) }
    }
}

impl TryFrom<&str> for Id {
    type Error = InvalidId;
    fn try_from(s: &str) -> Result<Self, InvalidId> {
        Self::try_from(s.to_owned())
    }
}

impl Id {
    /// The `i`-th of a numbered series of ids, `{prefix}{i:03}` (`drone-000`, `drone-001`,
    /// …): the simulator's drawn drones and the credentials made for them.
    pub fn numbered(prefix: &str, i: usize) -> Result<Self, InvalidId> {
        Self::try_from(format!("{prefix}{i:03}"))
    }
}

impl std::str::FromStr for Id {
    type Err = InvalidId;
    fn from_str(s: &str) -> Result<Self, InvalidId> {
        Self::try_from(s)
    }
}

impl From<Id> for String {
    fn from(id: Id) -> String {
        id.0
    }
}

impl std::fmt::Display for Id {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// Trajectory rows `[t_s, x, y, z]` of a domain trajectory (times relative to its time base).
pub fn to_rows(trajectory: &Trajectory) -> Vec<[f64; 4]> {
    trajectory.waypoints().iter().map(|w| w.to_array().map(f64::from)).collect()
}

/// The domain trajectory of validated rows.
pub fn from_rows(rows: &[[f64; 4]]) -> Result<Trajectory, TrajectoryError> {
    Trajectory::new(rows.iter().map(|r| Waypoint::from_array(r.map(|c| c as f32))).collect())
}

/// A position `[x, y, z]` (nu) as a domain point.
pub fn to_point(p: &[f64; 3]) -> Point {
    Point::new(p[0] as f32, p[1] as f32, p[2] as f32)
}

/// A domain point as a wire position.
pub fn from_point(p: &Point) -> [f64; 3] {
    [p.x, p.y, p.z].map(f64::from)
}

pub(crate) fn check_finite(field: &str, values: &[f64]) -> Result<(), WireError> {
    if values.iter().all(|v| v.is_finite()) { Ok(()) } else { Err(WireError::NonFinite { field: field.to_owned() }) }
}

pub(crate) fn check_point(field: &str, p: &[f64; 3], bounds: &Bounds) -> Result<(), WireError> {
    check_finite(field, p)?;
    if bounds.contains(&to_point(p)) {
        return Ok(());
    }
    let detail = format!("{p:?} is outside the flyable volume {:?}", bounds.to_array());
    Err(WireError::OutOfBounds { field: field.to_owned(), detail })
}

pub(crate) fn check_len(field: &str, len: usize, min: usize, max: usize) -> Result<(), WireError> {
    if (min..=max).contains(&len) {
        return Ok(());
    }
    Err(WireError::WrongLength { field: field.to_owned(), detail: format!("{len}, expected {min} to {max}") })
}

/// Rows: `min_rows..=MAX_WAYPOINTS` of them, finite, in bounds, strictly increasing times.
pub(crate) fn check_rows(field: &str, rows: &[[f64; 4]], min_rows: usize, bounds: &Bounds) -> Result<(), WireError> {
    check_len(field, rows.len(), min_rows, MAX_WAYPOINTS)?;
    for (i, r) in rows.iter().enumerate() {
        check_finite(&format!("{field}[{i}]"), r)?;
        check_point(&format!("{field}[{i}]"), &[r[1], r[2], r[3]], bounds)?;
        // Compared as the f32 the domain keeps, so that what passes here converts.
        if i > 0 && (r[0] as f32) <= (rows[i - 1][0] as f32) {
            return Err(WireError::NonIncreasingTime { field: field.to_owned(), index: i });
        }
    }
    Ok(())
}

/// An agent's intent: where it is going and the trajectory it would fly.
/// Key: [`crate::FleetKeys::intent`]. Published on start, on every change, and periodically.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AgentIntent {
    /// Wire version ([`crate::WIRE_VERSION`]).
    pub v: u16,
    /// The agent; must match the key's agent chunk.
    pub agent: Id,
    /// Increases by at least one with every intent this agent publishes; plans echo it.
    pub seq: u64,
    /// Mission-clock time (s) that `t_s = 0` in `trajectory` stands for.
    #[serde(deserialize_with = "lenient::number")]
    pub time_base_s: f64,
    /// Where the agent starts, or started (scene frame, nu).
    #[serde(deserialize_with = "lenient::point")]
    pub start: [f64; 3],
    /// Where it is going (scene frame, nu).
    #[serde(deserialize_with = "lenient::point")]
    pub goal: [f64; 3],
    /// The agent's current remaining trajectory, `[t_s, x, y, z]` rows (s relative to
    /// `time_base_s`, nu): first row = its current state, last row = the goal.
    #[serde(deserialize_with = "lenient::rows")]
    pub trajectory: Vec<[f64; 4]>,
    /// True while the agent waits on the ground at its start, outside the airspace (it is
    /// no obstacle to others until a plan takes it up); absent means false (airborne).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub grounded: bool,
    /// The `seq` of the latest plan the agent has taken in from this coordinator, flown or
    /// refused as late; 0 before the first. It tells the coordinator whether this intent
    /// answers its latest plan or was sent before that plan reached the agent. Absent for
    /// a client that does not track it: its intents are taken as answers.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plan_seq: Option<u64>,
    /// By how much (mission s, > 0) the plan `plan_seq` came too late, when the agent
    /// refused it as late (see *Late plans* in WIRE.md): the coordinator starts its plans
    /// that much further ahead. Absent otherwise. At most [`MAX_LATE_BY_S`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub late_by_s: Option<f64>,
}

/// The largest `late_by_s` an intent may report (mission s).
pub const MAX_LATE_BY_S: f64 = 600.0;

impl WireMessage for AgentIntent {
    const KIND: &'static str = "agent intent";
    const SITE_KEYS: &'static [SiteKey] = &[
        SiteKey::point("start", "start_m", "start_wgs84"),
        SiteKey::point("goal", "goal_m", "goal_wgs84"),
        SiteKey { nu: "trajectory", metres: "trajectory_m", wgs84: None, shape: Shape::Rows },
    ];
    fn validate(&self, limits: &Limits) -> Result<(), WireError> {
        check_finite("time_base_s", &[self.time_base_s])?;
        if let Some(late) = self.late_by_s {
            check_finite("late_by_s", &[late])?;
            if !(late > 0.0 && late <= MAX_LATE_BY_S) {
                return Err(WireError::OutOfBounds {
                    field: "late_by_s".into(),
                    detail: format!("{late} is not in (0, {MAX_LATE_BY_S}] s"),
                });
            }
        }
        check_point("start", &self.start, &limits.bounds)?;
        check_point("goal", &self.goal, &limits.bounds)?;
        check_rows("trajectory", &self.trajectory, 2, &limits.bounds)
    }
}

/// What a plan tells its agent to do.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PlanAction {
    /// Fly `trajectory`: it passed the safety gate.
    Follow,
    /// Hover: no safe plan was found this round. Where the agent is (no rows), or, for an
    /// agent flying a path of its own, once braked to rest along it (the rows).
    Hold,
    /// Keep flying the last valid plan (its `seq` in `keep_seq`): this round's failed the gate.
    KeepLast,
}

/// Mission time past a plan's last segment's duration after its last row during which
/// the coordinator keeps that row clear (s): its agent comes to rest there half a segment
/// after the row and must be down, out of the airspace, by then (WIRE.md, *Plan*).
pub const LANDING_S: f32 = 1.0;

/// A corrected plan for one agent.
/// Key: [`crate::FleetKeys::plan`]. Published after every planning round that involves the agent.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    /// Wire version.
    pub v: u16,
    /// The agent this plan is for.
    pub agent: Id,
    /// The planning round that produced it.
    pub round: u64,
    /// Increases by one with every plan sent to this agent: a gap means a lost plan.
    pub seq: u64,
    /// The `seq` of the intent this round planned from.
    pub intent_seq: u64,
    /// Follow, hold or keep the last plan.
    pub action: PlanAction,
    /// True exactly when `action` is `follow`: the trajectory passed the continuous
    /// environment and inter-agent checks. Never true for anything else.
    pub valid: bool,
    /// For `keep_last`: the `seq` of the plan to keep; absent otherwise.
    #[serde(default)]
    pub keep_seq: Option<u64>,
    /// Mission-clock time (s) that `t_s = 0` in `trajectory` stands for.
    #[serde(deserialize_with = "lenient::number")]
    pub time_base_s: f64,
    /// For `follow`: `[t_s, x, y, z]` rows. For `hold`: none (hover where the motion
    /// flown puts you at `time_base_s`), or ≥ 2 rows (brake along them to rest at the last,
    /// then hover there). Empty for `keep_last`.
    #[serde(deserialize_with = "lenient::rows")]
    pub trajectory: Vec<[f64; 4]>,
    /// The coordinator's term: it increases with every takeover (WIRE.md, *Failover*).
    /// An agent follows only the highest term it has seen. Absent: 0 (a coordinator
    /// without standbys).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub term: Option<u64>,
    /// The coordinator that sent it. Absent for a coordinator without standbys.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub coordinator: Option<Id>,
    /// The region of the sky its coordinator owns, when the sky is split among several
    /// (WIRE.md, *Regions*). Absent: one coordinator (or one elected set) serves the whole
    /// scene.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub region: Option<u32>,
}

impl Plan {
    /// The plan's rows in `frame`'s site metres, `[t_s, x, y, z]` with `t_s` on the mission
    /// clock (`time_base_s` added): what a viewer draws.
    pub fn rows_site_m(&self, frame: &ntm_common::site::SiteFrame) -> Vec<[f64; 4]> {
        self.trajectory
            .iter()
            .map(|r| {
                let [x, y, z] = frame.site_m_from_nu([r[1], r[2], r[3]]);
                [self.time_base_s + r[0], x, y, z]
            })
            .collect()
    }
}

impl WireMessage for Plan {
    const KIND: &'static str = "plan";
    const SITE_KEYS: &'static [SiteKey] =
        &[SiteKey { nu: "trajectory", metres: "trajectory_m", wgs84: None, shape: Shape::Rows }];
    fn validate(&self, limits: &Limits) -> Result<(), WireError> {
        let inconsistent =
            |detail: &str| Err(WireError::Inconsistent { message: Self::KIND, detail: detail.to_owned() });
        check_finite("time_base_s", &[self.time_base_s])?;
        if self.valid != (self.action == PlanAction::Follow) {
            return inconsistent("valid must be true exactly when action is follow");
        }
        if (self.action == PlanAction::KeepLast) != self.keep_seq.is_some() {
            return inconsistent("keep_seq must be present exactly when action is keep_last");
        }
        match self.action {
            PlanAction::Hold if self.trajectory.is_empty() => Ok(()),
            PlanAction::Follow | PlanAction::Hold => check_rows("trajectory", &self.trajectory, 2, &limits.bounds),
            PlanAction::KeepLast => check_len("trajectory", self.trajectory.len(), 0, 0),
        }
    }
}

/// An agent's flight mode.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AgentMode {
    /// On the ground or hovering at its start, waiting for a first plan.
    Waiting,
    /// Flying a valid plan.
    Flying,
    /// Hovering in place on a `hold`, or because its plans stopped coming.
    Holding,
    /// At its goal.
    Arrived,
}

/// An agent's state.
/// Key: [`crate::FleetKeys::state`]. Published at the agent's state rate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AgentState {
    /// Wire version.
    pub v: u16,
    /// The agent.
    pub agent: Id,
    /// Increases with every state this agent publishes.
    pub seq: u64,
    /// Mission-clock time of this state (s).
    #[serde(deserialize_with = "lenient::number")]
    pub t_s: f64,
    /// Position (scene frame, nu).
    #[serde(deserialize_with = "lenient::point")]
    pub position: [f64; 3],
    /// Velocity (scene frame, nu/s).
    #[serde(deserialize_with = "lenient::point")]
    pub velocity_nu_per_s: [f64; 3],
    /// Flight mode.
    pub mode: AgentMode,
    /// `seq` of the plan being flown; absent before the first.
    #[serde(default)]
    pub plan_seq: Option<u64>,
    /// How fast the agent's mission clock runs: mission seconds per wall second (1: real
    /// time), in [`CLOCK_RATE_BOUNDS`]. Optional: with it the coordinator plans at once
    /// instead of first measuring the rate (WIRE.md, *The mission clock*).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clock_rate: Option<f64>,
}

/// The clock rates (mission s per wall s) a state may state, and the coordinator measures
/// at most.
pub const CLOCK_RATE_BOUNDS: (f64, f64) = (1e-2, 1e3);

impl WireMessage for AgentState {
    const KIND: &'static str = "agent state";
    const SITE_KEYS: &'static [SiteKey] = &[
        SiteKey::point("position", "position_m", "position_wgs84"),
        SiteKey { nu: "velocity_nu_per_s", metres: "velocity_m_per_s", wgs84: None, shape: Shape::Velocity },
    ];
    fn validate(&self, limits: &Limits) -> Result<(), WireError> {
        check_finite("t_s", &[self.t_s])?;
        if let Some(rate) = self.clock_rate {
            check_finite("clock_rate", &[rate])?;
            let (lo, hi) = CLOCK_RATE_BOUNDS;
            if !(lo..=hi).contains(&rate) {
                return Err(WireError::OutOfBounds {
                    field: "clock_rate".into(),
                    detail: format!("{rate} is not in [{lo}, {hi}] mission s per wall s"),
                });
            }
        }
        check_finite("velocity_nu_per_s", &self.velocity_nu_per_s)?;
        check_point("position", &self.position, &limits.bounds)
    }
}

/// Which planner the coordinator runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PlannerKind {
    /// The Neural Trajectory Model, then the optimizer, then the safety gate.
    Ntm,
    /// The optimizer alone, then the safety gate (no model loaded).
    OptimizerOnly,
}

/// The outcome of one planning round.
/// Key: [`crate::FleetKeys::status`]. Published after every round.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CoordinatorStatus {
    /// Wire version.
    pub v: u16,
    /// The coordinator that ran the round.
    pub coordinator: Id,
    /// The round's id; increases by one per round.
    pub round: u64,
    /// The planner used.
    pub planner: PlannerKind,
    /// Agents in the round.
    pub agents: u32,
    /// Agents the round replanned (sent a plan); 0 for a round that only looked.
    #[serde(default)]
    pub planned: u32,
    /// From the round's start to its plans' publication (ms).
    #[serde(deserialize_with = "lenient::number")]
    pub latency_ms: f64,
    /// Colliding agent pairs among the input trajectories (continuous check).
    pub conflicts_before: u32,
    /// Colliding agent pairs among the output trajectories (continuous check).
    pub conflicts_after: u32,
    /// Environment collision rate of the output trajectories.
    #[serde(deserialize_with = "lenient::number")]
    pub ecr_after: f64,
    /// Inter-agent collision rate of the output trajectories.
    #[serde(deserialize_with = "lenient::number")]
    pub icr_after: f64,
    /// Agents told to hold this round, sorted.
    pub held: Vec<Id>,
    /// Agents told to keep their last valid plan this round, sorted.
    pub kept_last: Vec<Id>,
    /// Payloads rejected since the coordinator started.
    pub rejected_total: u64,
    /// The coordinator's term (see [`Plan::term`]); absent: 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub term: Option<u64>,
    /// The region its coordinator owns (see [`Plan::region`]); absent: the whole scene.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub region: Option<u32>,
}

impl WireMessage for CoordinatorStatus {
    const KIND: &'static str = "coordinator status";
    fn validate(&self, _limits: &Limits) -> Result<(), WireError> {
        check_finite("latency_ms", &[self.latency_ms])?;
        for (field, rate) in [("ecr_after", self.ecr_after), ("icr_after", self.icr_after)] {
            check_finite(field, &[rate])?;
            if !(0.0..=1.0).contains(&rate) {
                return Err(WireError::OutOfBounds { field: field.into(), detail: format!("{rate} is not in [0, 1]") });
            }
        }
        Ok(())
    }
}

/// Why a payload was rejected: the [`Rejection::reason`] codes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RejectReason {
    /// Not CBOR, or not the message's shape.
    Malformed,
    /// `v` missing or not spoken here.
    UnsupportedVersion,
    /// Larger than the payload limit.
    TooLarge,
    /// A NaN or infinite number.
    NonFinite,
    /// A position outside the flyable volume.
    OutOfBounds,
    /// An array of the wrong length.
    WrongLength,
    /// Trajectory times that do not strictly increase.
    NonIncreasingTime,
    /// Fields that contradict each other, or an id that does not match the key.
    Inconsistent,
    /// A start, goal or current position inside an obstacle's safety distance.
    InsideObstacle,
    /// Another live agent already uses this id.
    DuplicateAgent,
    /// The coordinator failed (its planner, or the task that ran it), not the payload: the
    /// same request may succeed when sent again.
    Internal,
    /// An intent of an agent whose liveliness token did not come (within 5 s), or of one
    /// more id while 1,024 wait for theirs.
    NoToken,
    /// An intent `seq` more than 100,000 past the last one accepted for the agent.
    SeqJump,
    /// A state whose time is far from the mission clock's estimate.
    ImplausibleTime,
    /// A position in WGS84 to a coordinator whose site frame has no geo origin.
    NoGeoOrigin,
}

/// A rejected payload, so that its sender learns why.
/// Key: [`crate::FleetKeys::rejections`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Rejection {
    /// Wire version.
    pub v: u16,
    /// The agent the payload came from, when the key names a valid one.
    #[serde(default)]
    pub agent: Option<Id>,
    /// The key expression the payload arrived on.
    pub key: String,
    /// The reason code.
    pub reason: RejectReason,
    /// A human-readable explanation.
    pub detail: String,
}

impl WireMessage for Rejection {
    const KIND: &'static str = "rejection";
    fn validate(&self, _limits: &Limits) -> Result<(), WireError> {
        Ok(())
    }
}

/// A one-shot planning request to the coordinator's queryable.
/// Key: [`crate::FleetKeys::plan_service`] (a Zenoh query with this payload).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlanRequest {
    /// Wire version.
    pub v: u16,
    /// Start positions, one per agent (scene frame, nu).
    #[serde(deserialize_with = "lenient::points")]
    pub starts: Vec<[f64; 3]>,
    /// Goal positions, one per agent, in the same order (scene frame, nu).
    #[serde(deserialize_with = "lenient::points")]
    pub goals: Vec<[f64; 3]>,
}

impl WireMessage for PlanRequest {
    const KIND: &'static str = "plan request";
    const SITE_KEYS: &'static [SiteKey] = &[
        SiteKey { nu: "starts", metres: "starts_m", wgs84: Some("starts_wgs84"), shape: Shape::Points },
        SiteKey { nu: "goals", metres: "goals_m", wgs84: Some("goals_wgs84"), shape: Shape::Points },
    ];
    fn validate(&self, limits: &Limits) -> Result<(), WireError> {
        check_len("starts", self.starts.len(), 1, MAX_REQUEST_AGENTS)?;
        check_len("goals", self.goals.len(), self.starts.len(), self.starts.len())?;
        for (i, (s, g)) in self.starts.iter().zip(&self.goals).enumerate() {
            check_point(&format!("starts[{i}]"), s, &limits.bounds)?;
            check_point(&format!("goals[{i}]"), g, &limits.bounds)?;
        }
        Ok(())
    }
}

/// The reply to a [`PlanRequest`]: one trajectory per agent, in request order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlanReply {
    /// Wire version.
    pub v: u16,
    /// The planner used.
    pub planner: PlannerKind,
    /// Per agent, `[t_s, x, y, z]` rows (s from the start of the plan, nu).
    #[serde(deserialize_with = "lenient::fleet_rows")]
    pub trajectories: Vec<Vec<[f64; 4]>>,
    /// Per agent: whether its trajectory passed the safety gate.
    pub valid: Vec<bool>,
    /// Planning time (ms).
    #[serde(deserialize_with = "lenient::number")]
    pub latency_ms: f64,
    /// Per agent, why it is not valid (`None` where it is). Optional: empty when absent
    /// (a coordinator before this key).
    #[serde(default)]
    pub reasons: Vec<Option<Uncleared>>,
}

/// Why the plan service could not clear an agent: the [`PlanReply::reasons`] codes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Uncleared {
    /// Its trajectory comes within the safety distance of an obstacle, leaves the flyable
    /// volume or is faster than the speed limit.
    Unsafe,
    /// Its trajectory comes within the inter-agent distance of another agent's, in every
    /// departure tried within the service's budget.
    Conflicts,
}

impl WireMessage for PlanReply {
    const KIND: &'static str = "plan reply";
    const SITE_KEYS: &'static [SiteKey] =
        &[SiteKey { nu: "trajectories", metres: "trajectories_m", wgs84: None, shape: Shape::RowsList }];
    fn validate(&self, limits: &Limits) -> Result<(), WireError> {
        check_len("trajectories", self.trajectories.len(), 1, MAX_REQUEST_AGENTS)?;
        check_len("valid", self.valid.len(), self.trajectories.len(), self.trajectories.len())?;
        if !self.reasons.is_empty() {
            check_len("reasons", self.reasons.len(), self.trajectories.len(), self.trajectories.len())?;
        }
        check_finite("latency_ms", &[self.latency_ms])?;
        for (i, rows) in self.trajectories.iter().enumerate() {
            check_rows(&format!("trajectories[{i}]"), rows, 2, &limits.bounds)?;
        }
        Ok(())
    }
}

/// An operator's command to an agent: fly to `goal` instead (the agent announces it in its
/// next intent, and the coordinator plans it there). Key: [`crate::FleetKeys::goal`]. An
/// agent takes a command whose `seq` is above the last it took, and ignores the others; an
/// agent that has arrived (landed) takes none.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GoalCommand {
    /// Wire version.
    pub v: u16,
    /// The agent; must match the key's agent chunk.
    pub agent: Id,
    /// Increases with every command its sender sends to this agent.
    pub seq: u64,
    /// The new goal (scene frame, nu; or its twins `goal_m`, `goal_wgs84`).
    #[serde(deserialize_with = "lenient::point")]
    pub goal: [f64; 3],
    /// Who sent it (for the agent's log), if it says.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub operator: Option<Id>,
}

impl WireMessage for GoalCommand {
    const KIND: &'static str = "goal command";
    const SITE_KEYS: &'static [SiteKey] = &[SiteKey::point("goal", "goal_m", "goal_wgs84")];
    fn validate(&self, limits: &Limits) -> Result<(), WireError> {
        check_point("goal", &self.goal, &limits.bounds)
    }
}
