//! What the coordinator knows of its fleet: members (by liveliness), their latest
//! intents, what each is committed to fly, the plans sent, and the mission clock.
//! Pure state: the network loop feeds it samples and publishes what it returns.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use ntm_common::{Point, TimedTrajectory};
use ntm_wire::{
    self as wire, AgentIntent, AgentState, FleetKeys, Id, Limits, Plan, PlanAction, RejectReason, Rejection,
    WIRE_VERSION,
};

use crate::planner::{AgentDecision, Decision, Planner, RoundAgent, RoundOutcome};
use crate::regions::Regions;

/// Refuses a payload on `key` unless the key is `<agent>` + `suffix` for the agent the
/// payload names.
fn check_named_by(keys: &FleetKeys, key: &str, suffix: &str, agent: &Id) -> Result<(), (RejectReason, String)> {
    if keys.agent_of(key).as_ref() != Some(agent) || !key.ends_with(suffix) {
        return Err((RejectReason::Inconsistent, format!("agent {:?} does not match the key {key}", agent.as_str())));
    }
    Ok(())
}

/// How far a time may stray from the mission clock running at `rate` (mission s):
/// [`CLOCK_TOLERANCE`] of wall time at that rate, plus [`CLOCK_SLACK_S`].
fn tolerance_s(rate: f64) -> f64 {
    rate * CLOCK_TOLERANCE.as_secs_f64() + CLOCK_SLACK_S
}

/// The later of `t_s` and `until_s` (mission s), `t_s` when there is none yet.
fn later(until_s: Option<f64>, t_s: f64) -> Option<f64> {
    Some(until_s.map_or(t_s, |u| u.max(t_s)))
}

/// Distance under which two starts are the same mission start (nu): an intent whose
/// start differs from its id's registered start comes from another drone.
const SAME_START_NU: f32 = 1e-4;
/// Wall time the clock observations must span before their rate is trusted.
pub const CLOCK_SPAN: Duration = Duration::from_millis(300);
/// Wall time after a lone observation at which the clock is taken to run in real time.
pub const CLOCK_PATIENCE: Duration = Duration::from_secs(1);
/// Distance under which an intent's trajectory ends at its goal (nu).
const SAME_END_NU: f32 = 1e-3;
/// Distance under which an intent's row repeats our plan's row (nu): the wire carries
/// the plan's float32 values exactly, so this only absorbs a client's own rounding.
const SAME_ROW_NU: f32 = 1e-5;
/// Time under which an intent's time base or row time repeats our plan's (s).
const SAME_TIME_S: f64 = 1e-6;
/// Mission time a lost agent's motion stays committed after it ends at its goal (s): it
/// lands there, then leaves the airspace.
pub const LOST_GRACE_S: f64 = 2.0;
/// Wall time a lost agent stays committed at most: one whose motion does not end at its
/// goal (it hovers where it stopped) is dropped then, so that no sender's state lives
/// forever; its token coming back restores it.
pub const LOST_MAX: Duration = Duration::from_secs(60);
/// Wall time an id that sent an intent may go without a liveliness token: a token and an
/// intent travel apart, so the intent may come first; an id whose token never comes is
/// forgotten then (and told so, `no_token`), so that no sender's state lives forever.
pub const NO_TOKEN_GRACE: Duration = Duration::from_secs(5);
/// Ids without a token kept at once: intents of further ones are refused (`no_token`),
/// so that a flood of made-up ids takes bounded memory.
pub const MAX_WITHOUT_TOKEN: usize = 1024;
/// The largest step an agent's intent `seq` may take past the last one accepted: a drone
/// counts one per intent, so a larger step is a forgery or a bug, and accepting it would
/// lock the agent out of every later intent (`seq_jump`).
pub const MAX_SEQ_STEP: u64 = 100_000;
/// Bounds of the mission clock's rate (mission s per wall s), as the wire states them.
pub use ntm_wire::CLOCK_RATE_BOUNDS;
/// How many agents' declared clock rates the clock keeps (one per agent, the latest):
/// until it has measured the rate, it runs at their median, so that one liar among them
/// moves nothing; an agent beyond these is not heard on its rate.
pub const RATE_CLAIMS: usize = 1024;
/// Wall time by which a state's time may stray from the clock's estimate, at the clock's
/// rate, plus [`CLOCK_SLACK_S`]; a state beyond it is refused (`implausible_time`).
pub const CLOCK_TOLERANCE: Duration = Duration::from_secs(5);
/// Mission time a state may stray from the estimate whatever the rate (s).
pub const CLOCK_SLACK_S: f64 = 1.0;
/// Wall time after the last accepted state at which the clock starts afresh from the next
/// one: a mission restarted (every time new) is taken up within it, while one sender that
/// lies beside honest ones stays refused.
pub const CLOCK_STALE: Duration = Duration::from_secs(5);
/// Wall time between two checks of whether most agents disagree with the clock (a check
/// reads every agent's latest report, so a flood of refused states costs it 10 a second).
pub const CLOCK_QUORUM_EVERY: Duration = Duration::from_millis(100);

/// One agent of the fleet.
#[derive(Clone, Debug, Default)]
struct Member {
    /// Its liveliness token is up.
    alive: bool,
    /// Its latest accepted intent.
    intent: Option<AcceptedIntent>,
    /// What it will fly if nothing changes (mission clock), from when it takes effect on.
    committed: Option<TimedTrajectory>,
    /// What it flies until `committed` takes effect, when that is a plan of ours sent ahead
    /// of its time base: the motion it flew when the plan was sent (with any lead-in of its
    /// own). Rounds see the two joined ([`Member::motion`]), so that a round need not
    /// start after every pending plan, and rounds in quick succession do not push each
    /// other's plans out. `None` once it declares a motion of its own.
    lead_in: Option<TimedTrajectory>,
    /// Our plan it flies toward its goal: `seq` and trajectory.
    following: Option<(u64, TimedTrajectory)>,
    /// The last plan `seq` sent to it.
    plan_seq: u64,
    /// Rounds in a row that told it to hold.
    failures: u32,
    /// Our latest `follow` or `hold`, until the agent's intent answers it.
    awaiting: Option<Awaiting>,
    /// When its token vanished while it was airborne (wall): its link broke or it died,
    /// and it keeps flying what it was committed to, so that motion stays committed (see
    /// [`FleetState::on_liveliness`]).
    lost_at: Option<Instant>,
    /// Its token came back after it was lost, or this coordinator took over from another:
    /// its next intent says what it flies, whatever plan `seq` it names (it counts plans
    /// from 0 again after either).
    rejoined: bool,
    /// When its first intent came (wall): an intent without a token is kept for
    /// [`NO_TOKEN_GRACE`] from then.
    since: Option<Instant>,
    /// Which region's coordinator plans it, when the sky is split ([`crate::regions`]).
    owner: Owner,
    /// The highest term of any plan sent to it, ours or heard: our plans carry at least
    /// this term, so that it follows them after a handover.
    term_floor: u64,
    /// When the latest plan of another coordinator for it was heard (wall).
    heard_at: Option<Instant>,
    /// While it waits on its pad for the plans that send it up: the earliest of their
    /// time bases (mission s), where the first takes it up (a later one follows it); a
    /// hold at or before it keeps the agent down. `None` before the first and after a hold.
    take_off_s: Option<f64>,
}

/// Which coordinator plans an agent when the sky is split into regions.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
enum Owner {
    /// Not told yet (no intent): nobody plans it.
    #[default]
    Unknown,
    /// This coordinator's region (every agent, when the sky is not split).
    Mine,
    /// Another region's coordinator: a constraint here, never replanned.
    Region(u32),
}

impl Member {
    /// Records that plan `seq` told it `decision` at mission time `now_s`: until its
    /// intent answers, both the new motion and the one before (if airborne) are
    /// committed; until the new motion takes effect, the one before is its lead-in.
    fn commit(&mut self, seq: u64, grounded: bool, decision: &Decision, now_s: f64) {
        let (Decision::Follow(next) | Decision::Hold(next)) = decision else { return };
        // Not replanned while unanswered, so this is the motion it flies now.
        let flown = self.motion(now_s);
        let prior = flown.clone().filter(|_| !grounded);
        self.awaiting = Some(Awaiting { seq, prior, followed: self.following.clone() });
        self.take_off_s = match decision {
            Decision::Follow(_) if self.on_pad() => {
                Some(self.take_off_s.map_or(next.time_base_s, |t| t.min(next.time_base_s)))
            }
            _ => None,
        };
        self.following = matches!(decision, Decision::Follow(_)).then(|| (seq, next.clone()));
        self.committed = Some(next.clone());
        self.lead_in = flown;
    }

    /// What it flies from mission time `now_s` on (from its committed motion's start, if
    /// that is later, or `now_s` is not known: `-inf`): its lead-in until its committed
    /// motion takes effect, then that motion.
    fn motion(&self, now_s: f64) -> Option<TimedTrajectory> {
        let committed = self.committed.as_ref()?;
        Some(match &self.lead_in {
            Some(lead_in) => lead_in.followed_by(committed, now_s),
            None => committed.clone(),
        })
    }

    /// It is waiting on its pad: no obstacle until a plan takes it up.
    fn grounded(&self) -> bool {
        self.on_pad() && self.following.is_none()
    }

    /// Its latest intent says it waits on its pad (it may have been sent up since).
    fn on_pad(&self) -> bool {
        self.intent.as_ref().is_some_and(|i| i.grounded)
    }

    /// It is in the airspace (committed to a motion, and not waiting on its pad).
    fn airborne(&self) -> bool {
        self.committed.is_some() && !self.grounded()
    }

    /// It was lost and is kept committed: an obstacle, never replanned.
    fn lost(&self) -> bool {
        !self.alive && self.lost_at.is_some()
    }

    /// Its token has not come (yet): only an intent was heard.
    fn without_token(&self) -> bool {
        !self.alive && self.lost_at.is_none()
    }
}

/// A plan sent and not yet answered: the agent may have taken it in time, or late (and
/// then refused it and kept flying what it flew). Until its intent tells, both motions
/// are committed.
#[derive(Clone, Debug)]
struct Awaiting {
    /// The plan's `seq`.
    seq: u64,
    /// The airborne motion the agent flew before it (`None`: it was on the ground).
    prior: Option<TimedTrajectory>,
    /// Our plan it followed before it, if any: an agent that refuses the new plan late
    /// goes on following that one.
    followed: Option<(u64, TimedTrajectory)>,
}

/// What a round needs of an agent's latest accepted intent.
#[derive(Clone, Debug)]
struct AcceptedIntent {
    /// Its `seq`: older or repeated intents are ignored, and plans echo it.
    seq: u64,
    /// The agent's mission start (nu): an intent from elsewhere is another drone.
    start: Point,
    /// Where it is going (nu).
    goal: Point,
    /// It waits on its pad: no obstacle until a plan takes it up.
    grounded: bool,
}

/// Estimates the mission clock from the times agents report, so that plans start a
/// little ahead of where the agents are (the simulator's clock may run faster than
/// real time).
#[derive(Clone, Debug, Default)]
pub struct MissionClock {
    /// The first (wall, mission s) observation: the rate is measured from it.
    first: Option<(Instant, f64)>,
    /// The latest (wall, mission s) observation: the mission time is extrapolated from it.
    latest: Option<(Instant, f64)>,
    /// Whether the observations are states (then intents are no longer observed).
    from_states: bool,
    /// The latest rate each agent's states declared (at most [`RATE_CLAIMS`] agents).
    claims: BTreeMap<Id, f64>,
    /// Each agent's latest state and whether the clock took it (at most [`RATE_CLAIMS`]
    /// agents): when most of those heard within [`CLOCK_STALE`] were refused and agree
    /// with each other, the clock is the one that is wrong, and it follows them.
    reports: BTreeMap<Id, Report>,
    /// When most agents' disagreement was last looked for (wall).
    quorum_checked: Option<Instant>,
    /// How often most agents took the clock over: each time, every plan sent before was
    /// timed on a clock that was wrong ([`FleetState::on_state`] replans everyone).
    takeovers: u64,
}

/// An agent's latest state as the clock saw it.
#[derive(Clone, Copy, Debug)]
struct Report {
    /// When it came (wall).
    wall: Instant,
    /// Its time (mission s).
    t_s: f64,
    /// The clock refused it (`implausible_time`).
    refused: bool,
}

/// Why the clock refused a time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImplausibleTime {
    /// The clock's estimate of the time now (mission s).
    pub estimate_s: f64,
    /// How far a time may stray from it now (mission s).
    pub tolerance_s: f64,
}

/// Where a mission time the clock observes comes from.
#[derive(Clone, Debug, PartialEq)]
pub enum ClockSource {
    /// An agent's state: `t_s` is the time now; `rate` its clock's rate, if it says.
    State {
        /// The agent.
        agent: Id,
        /// The state's `clock_rate`.
        rate: Option<f64>,
    },
    /// The start of an agent's intent: the time now for an agent that declares what it
    /// flies from now on, but later for one that echoes a plan not yet in effect. Used only
    /// until the first state arrives (a client that sends intents alone): echoes of plans,
    /// started a lead ahead, would otherwise speed the clock up, and with it the next
    /// plans' lead.
    Intent,
}

impl MissionClock {
    /// Records that mission time `t_s` was current at `wall`, by `source`; refuses a time
    /// far from the estimate (more than the rate × [`CLOCK_TOLERANCE`] +
    /// [`CLOCK_SLACK_S`]), unless the clock went [`CLOCK_STALE`] without a state (then it
    /// starts afresh from this one) or more than half of the agents heard within it were
    /// refused and agree with each other (then it starts afresh from their median; a tie
    /// changes nothing).
    pub fn observe(&mut self, wall: Instant, t_s: f64, source: ClockSource) -> Result<(), ImplausibleTime> {
        if !t_s.is_finite() {
            return Ok(());
        }
        let stale = self.latest.is_some_and(|(w, _)| wall.saturating_duration_since(w) >= CLOCK_STALE);
        match source {
            ClockSource::Intent if self.from_states => return Ok(()),
            ClockSource::State { .. } if !self.from_states || stale => {
                *self = Self { from_states: true, takeovers: self.takeovers, ..Self::default() }
            }
            _ => {}
        }
        if let (Some(estimate_s), Some(rate)) = (self.now_s(wall), self.rate(wall)) {
            let tolerance_s = tolerance_s(rate);
            if (t_s - estimate_s).abs() > tolerance_s {
                let refused = ImplausibleTime { estimate_s, tolerance_s };
                let ClockSource::State { agent, .. } = &source else { return Err(refused) };
                self.report(agent, Report { wall, t_s, refused: true });
                match self.follow_quorum(wall, rate, tolerance_s) {
                    Some(median_s) if (t_s - median_s).abs() <= tolerance_s => {}
                    Some(median_s) => return Err(ImplausibleTime { estimate_s: median_s, tolerance_s }),
                    None => return Err(refused),
                }
            }
        }
        if let ClockSource::State { agent, .. } = &source {
            self.report(agent, Report { wall, t_s, refused: false });
        }
        if let ClockSource::State { agent, rate: Some(rate) } = source
            && (CLOCK_RATE_BOUNDS.0..=CLOCK_RATE_BOUNDS.1).contains(&rate)
            && (self.claims.len() < RATE_CLAIMS || self.claims.contains_key(&agent))
        {
            self.claims.insert(agent, rate);
        }
        self.first.get_or_insert((wall, t_s));
        match self.latest {
            Some((_, latest)) if latest >= t_s => {}
            _ => self.latest = Some((wall, t_s)),
        }
        Ok(())
    }

    /// Keeps `report` as `agent`'s latest, for at most [`RATE_CLAIMS`] agents (those not
    /// heard within [`CLOCK_STALE`] make room).
    fn report(&mut self, agent: &Id, report: Report) {
        if self.reports.len() >= RATE_CLAIMS && !self.reports.contains_key(agent) {
            self.reports.retain(|_, r| report.wall.saturating_duration_since(r.wall) < CLOCK_STALE);
        }
        if self.reports.len() < RATE_CLAIMS || self.reports.contains_key(agent) {
            self.reports.insert(agent.clone(), report);
        }
    }

    /// Starts the clock afresh at `wall` when more than half of the agents heard within
    /// [`CLOCK_STALE`] had their latest state refused and those refused times, carried to
    /// `wall` at `rate`, lie within `tolerance_s` of their median: the clock started from a
    /// liar who reported first, or from states that came late, and the fleet's own times
    /// take over. One agent among honest ones never has a majority; on a tie nothing
    /// changes. Until the rate is measured again, it is the declared rates' median or,
    /// without any, `rate`. Looks at most every [`CLOCK_QUORUM_EVERY`]; returns the median
    /// when it started afresh (the agents that agree with it are no longer counted as
    /// refused).
    fn follow_quorum(&mut self, wall: Instant, rate: f64, tolerance_s: f64) -> Option<f64> {
        if self.quorum_checked.is_some_and(|w| wall.saturating_duration_since(w) < CLOCK_QUORUM_EVERY) {
            return None;
        }
        self.quorum_checked = Some(wall);
        let heard: Vec<&Report> =
            self.reports.values().filter(|r| wall.saturating_duration_since(r.wall) < CLOCK_STALE).collect();
        let now_of = |r: &Report| r.t_s + wall.saturating_duration_since(r.wall).as_secs_f64() * rate;
        let mut refused: Vec<f64> = heard.iter().filter(|r| r.refused).map(|r| now_of(r)).collect();
        if 2 * refused.len() <= heard.len() {
            return None;
        }
        refused.sort_by(f64::total_cmp);
        let median_s = refused[refused.len() / 2];
        let agree = |r: &Report| (now_of(r) - median_s).abs() <= tolerance_s;
        if 2 * heard.iter().filter(|r| r.refused && agree(r)).count() <= heard.len() {
            return None;
        }
        tracing::warn!(
            from_s = self.now_s(wall),
            to_s = median_s,
            agents = heard.len(),
            "most agents disagree with the mission clock: it follows them"
        );
        for r in self.reports.values_mut().filter(|r| r.refused && agree(r)) {
            r.refused = false;
        }
        // Until measured again, the rate is the declared rates' median, or, without any,
        // the rate it ran at (an origin one span back at it).
        self.first = Some(match wall.checked_sub(CLOCK_SPAN) {
            Some(w0) if self.claims.is_empty() => (w0, median_s - rate * CLOCK_SPAN.as_secs_f64()),
            _ => (wall, median_s),
        });
        self.latest = Some((wall, median_s));
        self.takeovers += 1;
        Some(median_s)
    }

    /// How often most agents have taken the clock over (see [`MissionClock::observe`]).
    pub fn takeovers(&self) -> u64 {
        self.takeovers
    }

    /// Mission seconds per wall second: measured once the observations span
    /// [`CLOCK_SPAN`] of wall time; before that, the (lower) median of the rates the live
    /// agents' latest states declared (up to [`RATE_CLAIMS`]); assumed 1 (real time) when a lone observation is
    /// [`CLOCK_PATIENCE`] old (a client that sends intents but no states); else unknown.
    pub fn rate(&self, wall: Instant) -> Option<f64> {
        let (w0, m0) = self.first?;
        let (w1, m1) = self.latest?;
        let span = w1.duration_since(w0);
        if span >= CLOCK_SPAN && m1 > m0 {
            Some(((m1 - m0) / span.as_secs_f64()).clamp(CLOCK_RATE_BOUNDS.0, CLOCK_RATE_BOUNDS.1))
        } else if !self.claims.is_empty() {
            let mut claims: Vec<f64> = self.claims.values().copied().collect();
            claims.sort_by(f64::total_cmp);
            // The lower median: between two, the slower rate, whose too short lead makes
            // plans come late (refused, and the clock soon measured) rather than far ahead.
            Some(claims[(claims.len() - 1) / 2])
        } else if wall.saturating_duration_since(w0) >= CLOCK_PATIENCE {
            Some(1.0)
        } else {
            None
        }
    }

    /// The mission time at `wall`, once the rate is known.
    pub fn now_s(&self, wall: Instant) -> Option<f64> {
        let (w, m) = self.latest?;
        Some(m + wall.saturating_duration_since(w).as_secs_f64() * self.rate(wall)?)
    }
}

/// Wall time over which a reported lateness halves (see [`DeliveryLag`]).
pub const LAG_HALF_LIFE: Duration = Duration::from_secs(10);

/// How late plans reach their agents beyond the lead they were given, from the agents'
/// own reports (`late_by_s` of the intents that refuse a late plan): the largest recent
/// report, halving every [`LAG_HALF_LIFE`] of wall time, so that a slow link widens the
/// lead at once and a link that recovers gives it back within tens of seconds.
#[derive(Clone, Copy, Debug, Default)]
pub struct DeliveryLag {
    /// The current estimate (mission s) and when it was set.
    latest: Option<(Instant, f64)>,
}

impl DeliveryLag {
    /// An agent reported a plan `late_by_s` late at `wall`.
    pub fn observe(&mut self, wall: Instant, late_by_s: f64) {
        if late_by_s.is_finite() && late_by_s > self.at(wall) {
            self.latest = Some((wall, late_by_s));
        }
    }

    /// The estimate at `wall` (mission s; 0 without reports).
    pub fn at(&self, wall: Instant) -> f64 {
        self.latest.map_or(0.0, |(w, lag_s)| {
            let halvings = wall.saturating_duration_since(w).as_secs_f64() / LAG_HALF_LIFE.as_secs_f64();
            lag_s * 0.5f64.powf(halvings)
        })
    }
}

/// The fleet as the coordinator sees it.
#[derive(Debug)]
pub struct FleetState {
    /// The fleet's keys: which agent a sample's key names.
    keys: FleetKeys,
    /// The bounds every payload is checked against.
    limits: Limits,
    /// Every agent known (its token up, or an intent seen) and not gone since, by id:
    /// sorted, so that rounds plan in id order.
    members: BTreeMap<Id, Member>,
    /// Something changed that a round should look at.
    pub dirty: bool,
    /// The mission clock.
    pub clock: MissionClock,
    /// How late plans arrive beyond their lead, by the agents' reports.
    pub lag: DeliveryLag,
    /// Intents and states rejected since start (the plan service counts its own).
    pub rejected_total: u64,
    /// The latest time base of any plan sent or heard (mission s): an intent that echoes a
    /// plan starts no later; one that starts later than it and the clock's now (beyond the
    /// clock's tolerance) is refused, for it would push every round's start after it.
    plans_until_s: Option<f64>,
    /// The regions, when the sky is split: an agent is this coordinator's only if its
    /// mission starts in its region, or it was handed over.
    regions: Option<Regions>,
}

/// An agent [`FleetState::hand_over_candidates`] found inside another region.
#[derive(Clone, Debug, PartialEq)]
pub struct HandoverCandidate {
    /// The agent.
    pub agent: Id,
    /// The region it is in.
    pub region: u32,
    /// The `seq` of the last plan sent to it.
    pub seq: u64,
    /// That plan's term.
    pub term: u64,
}

impl FleetState {
    /// An empty fleet with `keys`, checking payloads against `limits`; `regions` when this
    /// coordinator owns one region of a split sky.
    pub fn new(keys: FleetKeys, limits: Limits, regions: Option<Regions>) -> Self {
        Self {
            keys,
            limits,
            members: BTreeMap::new(),
            dirty: false,
            clock: MissionClock::default(),
            lag: DeliveryLag::default(),
            rejected_total: 0,
            plans_until_s: None,
            regions,
        }
    }

    /// How many ids it keeps state for: live, lost, or waiting for their token.
    pub fn len(&self) -> usize {
        self.members.len()
    }

    /// Whether it keeps no id at all.
    pub fn is_empty(&self) -> bool {
        self.members.is_empty()
    }

    /// Agents whose liveliness token is up, sorted.
    pub fn alive(&self) -> Vec<Id> {
        self.members.iter().filter(|(_, m)| m.alive).map(|(id, _)| id.clone()).collect()
    }

    /// A liveliness token appeared (`put`) or vanished on `key` at `wall`; returns the
    /// agent.
    ///
    /// An airborne agent whose token vanishes is *lost*, not gone: its link may have
    /// broken while it flies on (drones keep flying their plan when they lose the
    /// coordinator), so what it was committed to — its plan, and the motion before an
    /// unanswered plan — stays committed and every other plan is gated against it, until
    /// that motion has ended at its goal ([`LOST_GRACE_S`] later) or [`LOST_MAX`] has
    /// passed ([`FleetState::expire_lost`]). An agent on its pad is forgotten at once.
    pub fn on_liveliness(&mut self, key: &str, put: bool, wall: Instant) -> Option<Id> {
        let id = self.keys.agent_of(key)?;
        if put {
            let member = self.members.entry(id.clone()).or_default();
            member.rejoined |= member.lost();
            member.alive = true;
            member.lost_at = None;
        } else {
            match self.members.get_mut(&id) {
                Some(member) if member.airborne() => {
                    member.alive = false;
                    member.lost_at = Some(wall);
                }
                // Gone from its pad (or never planned): forget it, so that the id may
                // come back as a new drone.
                _ => {
                    self.members.remove(&id);
                }
            }
        }
        self.dirty = true;
        Some(id)
    }

    /// Drops the lost agents whose committed motion ended at their goal more than
    /// [`LOST_GRACE_S`] before `now_s` (mission), or that were lost [`LOST_MAX`] before
    /// `wall`; returns how many.
    pub fn expire_lost(&mut self, now_s: f64, wall: Instant) -> usize {
        let before = self.members.len();
        self.members.retain(|id, m| {
            let Some(lost_at) = m.lost_at.filter(|_| !m.alive) else { return true };
            let landed = m.committed.as_ref().zip(m.intent.as_ref()).is_some_and(|(c, i)| {
                let ends_s =
                    m.awaiting.as_ref().and_then(|a| a.prior.as_ref()).map_or(c.end_s(), |p| p.end_s().max(c.end_s()));
                (c.trajectory.last().position - i.goal).norm() <= SAME_END_NU && now_s > ends_s + LOST_GRACE_S
            });
            let expired = landed || wall.saturating_duration_since(lost_at) >= LOST_MAX;
            if expired {
                tracing::info!(agent = %id, landed, "a lost agent is no longer committed");
            }
            !expired
        });
        before - self.members.len()
    }

    /// A state sample on `key`: feeds the mission clock when its agent's token is up
    /// (states are checked, not otherwise used), or the rejection to publish (also
    /// counted). A state of an agent without a token is dropped without a word: a drone's
    /// first states may come before its token does.
    pub fn on_state(&mut self, key: &str, bytes: &[u8], wall: Instant) -> Result<(), Rejection> {
        self.check_state(key, bytes, wall).map_err(|(reason, detail)| self.rejection(key, reason, detail))
    }

    fn check_state(&mut self, key: &str, bytes: &[u8], wall: Instant) -> Result<(), (RejectReason, String)> {
        let state: AgentState = wire::decode(bytes, &self.limits).map_err(|e| (e.reason(), e.to_string()))?;
        check_named_by(&self.keys, key, "/state", &state.agent)?;
        if !self.members.get(&state.agent).is_some_and(|m| m.alive) {
            return Ok(());
        }
        let source = ClockSource::State { agent: state.agent.clone(), rate: state.clock_rate };
        let takeovers = self.clock.takeovers();
        let observed = self.clock.observe(wall, state.t_s, source).map_err(|e| {
            let detail = format!(
                "t_s {} is more than {:.3} s from the mission clock's {:.3} s",
                state.t_s, e.tolerance_s, e.estimate_s
            );
            (RejectReason::ImplausibleTime, detail)
        });
        if self.clock.takeovers() != takeovers {
            self.on_clock_takeover(wall);
        }
        observed
    }

    /// Most agents took the mission clock over: every plan sent was timed on the clock
    /// that was wrong (far ahead of the agents, which then wait for it, or behind them,
    /// which then refuse it as late). So each agent's next intent says what it flies (as
    /// after a takeover from another coordinator), none counts as following a plan of
    /// ours (each is replanned), and the lateness reported against that clock is
    /// forgotten (it would widen every later plan's lead).
    ///
    /// A motion committed to start later than the clock's new now (beyond its tolerance)
    /// is a wait for that clock: the agent hovers (or stands on its pad) where that motion
    /// starts until it is replanned.
    fn on_clock_takeover(&mut self, wall: Instant) {
        let Some(now_s) = self.clock.now_s(wall) else { return };
        let tolerance_s = tolerance_s(self.clock.rate(wall).unwrap_or(1.0));
        for member in self.members.values_mut() {
            member.following = None;
            member.awaiting = None;
            member.lead_in = None; // what it flies is what its next intent says
            member.rejoined = true;
            if let Some(c) = member.committed.as_mut().filter(|c| c.start_s() > now_s + tolerance_s) {
                *c = TimedTrajectory::hover(c.trajectory.first().position, now_s, 1.0);
            }
        }
        self.plans_until_s = None;
        self.lag = DeliveryLag::default();
        self.dirty = true;
    }

    /// Forgets the ids whose intent came [`NO_TOKEN_GRACE`] before `wall` and whose token
    /// never did; returns the rejections to publish (also counted).
    pub fn expire_without_token(&mut self, wall: Instant) -> Vec<Rejection> {
        let expired: Vec<Id> = self
            .members
            .iter()
            .filter(|(_, m)| {
                m.without_token() && m.since.is_some_and(|t| wall.saturating_duration_since(t) >= NO_TOKEN_GRACE)
            })
            .map(|(id, _)| id.clone())
            .collect();
        expired
            .into_iter()
            .map(|id| {
                self.members.remove(&id);
                let detail = format!(
                    "no liveliness token {} came within {NO_TOKEN_GRACE:?} of its intent: the intent is dropped",
                    self.keys.agent_alive(&id)
                );
                self.rejection(&self.keys.intent(&id), RejectReason::NoToken, detail)
            })
            .collect()
    }

    /// A rejection of the payload on `key`, counted.
    fn rejection(&mut self, key: &str, reason: RejectReason, detail: String) -> Rejection {
        self.rejected_total += 1;
        Rejection { v: WIRE_VERSION, agent: self.keys.agent_of(key), key: key.to_owned(), reason, detail }
    }

    /// An intent sample on `key`: accepted, or the rejection to publish (also counted).
    pub fn on_intent(&mut self, key: &str, bytes: &[u8], planner: &Planner, wall: Instant) -> Result<(), Rejection> {
        self.check_intent(key, bytes, planner, wall).map_err(|(reason, detail)| self.rejection(key, reason, detail))
    }

    fn check_intent(
        &mut self,
        key: &str,
        bytes: &[u8],
        planner: &Planner,
        wall: Instant,
    ) -> Result<(), (RejectReason, String)> {
        let msg: AgentIntent = wire::decode(bytes, &self.limits).map_err(|e| (e.reason(), e.to_string()))?;
        check_named_by(&self.keys, key, "/intent", &msg.agent)?;
        let trajectory = wire::from_rows(&msg.trajectory).map_err(|e| (RejectReason::Malformed, e.to_string()))?;
        self.check_intent_start(msg.time_base_s + f64::from(trajectory.first().t_s), wall)?;
        let (start, goal) = (wire::to_point(&msg.start), wire::to_point(&msg.goal));
        let current = trajectory.first().position;
        for (what, p) in [("start", start), ("goal", goal), ("current position", current)] {
            if !planner.is_free(&p) {
                let detail = format!(
                    "{what} {:?} is within the safety distance {} nu of an obstacle",
                    [p.x, p.y, p.z],
                    planner.gate_thresholds().safety_distance_nu
                );
                return Err((RejectReason::InsideObstacle, detail));
            }
        }
        // Counted only for a new id: an intent of a known agent costs no scan of the fleet.
        if !self.members.contains_key(&msg.agent)
            && self.members.values().filter(|m| m.without_token()).count() >= MAX_WITHOUT_TOKEN
        {
            let detail = format!(
                "{MAX_WITHOUT_TOKEN} ids wait for their liveliness token already: declare {} before sending intents",
                self.keys.agent_alive(&msg.agent)
            );
            return Err((RejectReason::NoToken, detail));
        }
        let member = self.members.entry(msg.agent.clone()).or_default();
        member.since.get_or_insert(wall);
        if member.lost() {
            // Its token is not (yet) back: its intent cannot be answered, and its committed
            // motion stays what it was told.
            return Ok(());
        }
        if let Some(known) = member.intent.as_ref().filter(|_| member.alive) {
            if (known.start - start).norm() > SAME_START_NU {
                let detail = format!(
                    "agent {} is already flying from {:?}; this intent starts at {:?}: another drone uses the id",
                    msg.agent,
                    [known.start.x, known.start.y, known.start.z],
                    [start.x, start.y, start.z]
                );
                return Err((RejectReason::DuplicateAgent, detail));
            }
            if msg.seq <= known.seq {
                // Old or repeated: the newer one is already in hand.
                return Ok(());
            }
            if msg.seq - known.seq > MAX_SEQ_STEP {
                let detail =
                    format!("seq {} is more than {MAX_SEQ_STEP} past the last accepted, {}", msg.seq, known.seq);
                return Err((RejectReason::SeqJump, detail));
            }
        }
        let timed = TimedTrajectory { time_base_s: msg.time_base_s, trajectory };
        // Before any state: a time far from the estimate is not a clock reading (it still
        // says what the agent flies).
        let _ = self.clock.observe(wall, timed.start_s(), ClockSource::Intent);
        if let Some(late_by_s) = msg.late_by_s {
            self.lag.observe(wall, late_by_s);
        }
        member.intent = Some(AcceptedIntent { seq: msg.seq, start, goal, grounded: msg.grounded });
        if member.owner == Owner::Unknown {
            // Where its mission starts: every coordinator of the sky finds the same region.
            member.owner = match self.regions {
                Some(r) if r.of(&start) != r.mine() => Owner::Region(r.of(&start)),
                _ => Owner::Mine,
            };
        }
        let rejoined = std::mem::take(&mut member.rejoined);
        if !rejoined && member.awaiting.as_ref().is_some_and(|a| msg.plan_seq.is_some_and(|seen| seen < a.seq)) {
            // Sent before our latest plan reached the agent: it says nothing of that plan.
            return Ok(());
        }
        // It answers our latest plan (or comes from a client that does not say which plans
        // it has seen, taken at its word): from now on it is what the agent flies.
        let followed = member.awaiting.take().and_then(|a| a.followed);
        let flies = |plan: &TimedTrajectory| {
            same_motion(plan, &timed) && (plan.trajectory.last().position - goal).norm() <= SAME_END_NU
        };
        if !member.following.as_ref().is_some_and(|(_, plan)| flies(plan)) {
            // A refusal (it still flies the plan before, if that was ours) or a new intent.
            // Only an echo of our plan (its time base and first row) keeps the lead-in: an
            // agent's own motion starts at its present.
            let echo = member.committed.as_ref().is_some_and(|c| {
                (c.start_s() - timed.start_s()).abs() <= SAME_TIME_S
                    && (c.trajectory.first().position - timed.trajectory.first().position).norm() <= SAME_END_NU
            });
            if !echo {
                member.lead_in = None;
            }
            member.following = followed.filter(|(_, plan)| flies(plan));
            member.committed = Some(timed);
            self.dirty = true;
        }
        Ok(())
    }

    /// Refuses an intent that starts later than both the clock's now and the latest plan
    /// sent or heard, by more than the clock's tolerance (`implausible_time`): a round
    /// starts after every committed motion's start, so one such intent would hold every
    /// later round back (an agent's own motion starts now; an echo, at its plan's time
    /// base).
    fn check_intent_start(&self, start_s: f64, wall: Instant) -> Result<(), (RejectReason, String)> {
        let (Some(now_s), Some(rate)) = (self.clock.now_s(wall), self.clock.rate(wall)) else { return Ok(()) };
        let tolerance_s = tolerance_s(rate);
        let latest_s = self.plans_until_s.map_or(now_s, |t| t.max(now_s));
        if start_s > latest_s + tolerance_s {
            let detail = format!(
                "the intent starts at {start_s} s, more than {tolerance_s:.3} s after both the mission clock's \
                 {now_s:.3} s and the latest plan's time base"
            );
            return Err((RejectReason::ImplausibleTime, detail));
        }
        Ok(())
    }

    /// The agents a round looks at: alive or lost (a lost one as unconfirmed: fixed, its
    /// prior motion committed too), with an intent; in id order. Each one's committed
    /// motion is what it flies from the clock's now on, its lead-in included.
    pub fn round_agents(&self) -> Vec<RoundAgent> {
        let now_s = self.now_s();
        self.members
            .iter()
            .filter(|(_, m)| m.alive || m.lost())
            .filter_map(|(id, m)| {
                let intent = m.intent.as_ref()?;
                Some(RoundAgent {
                    id: id.clone(),
                    goal: intent.goal,
                    committed: m.motion(now_s)?,
                    following: m.following.as_ref().map(|(seq, _)| *seq),
                    // An agent we sent up is airborne whatever its last intent said.
                    grounded: m.grounded(),
                    failures: m.failures,
                    // Another region's agent is a constraint, never replanned here.
                    unconfirmed: m.awaiting.is_some() || m.lost() || m.owner != Owner::Mine,
                    prior: m.awaiting.as_ref().and_then(|a| a.prior.clone()),
                    // Only an agent of ours that can be told may be held on its pad.
                    take_off_s: m
                        .take_off_s
                        .filter(|_| m.alive && m.owner == Owner::Mine && m.on_pad() && m.following.is_some()),
                })
            })
            .collect()
    }

    /// A plan another coordinator of the fleet published at `wall` (the active one of this
    /// region while this one stands by, or another region's): recorded as if this one had
    /// sent it, so that on taking over it treats it as a commitment, and another region's
    /// agent is a constraint of every round. The plan's region owns the agent from now on.
    /// Plans for unknown agents, and plans not newer than the last recorded, change nothing.
    pub fn on_heard_plan(&mut self, plan: &Plan, wall: Instant) {
        let now_s = self.clock.now_s(wall).unwrap_or(f64::NEG_INFINITY);
        // Whatever becomes of it here, its agent may echo it.
        if plan.action != PlanAction::KeepLast {
            self.plans_until_s = later(self.plans_until_s, plan.time_base_s);
        }
        let mine = self.regions.map(|r| r.mine());
        let Some(member) = self.members.get_mut(&plan.agent) else { return };
        if plan.seq <= member.plan_seq || member.committed.is_none() {
            return;
        }
        member.owner = match plan.region {
            Some(k) if mine.is_some_and(|m| m != k) => Owner::Region(k),
            _ => Owner::Mine,
        };
        member.term_floor = member.term_floor.max(plan.term.unwrap_or(0));
        member.heard_at = Some(wall);
        let decision = match plan.action {
            PlanAction::Follow => match wire::from_rows(&plan.trajectory) {
                Ok(trajectory) => Decision::Follow(TimedTrajectory { time_base_s: plan.time_base_s, trajectory }),
                Err(_) => return,
            },
            PlanAction::Hold if plan.trajectory.is_empty() => {
                let at = member.motion(now_s).map(|c| c.position_at(plan.time_base_s));
                let Some(at) = at else { return };
                Decision::Hold(TimedTrajectory::hover(at, plan.time_base_s, 1.0))
            }
            PlanAction::Hold => match wire::from_rows(&plan.trajectory) {
                Ok(trajectory) => Decision::Hold(TimedTrajectory { time_base_s: plan.time_base_s, trajectory }),
                Err(_) => return,
            },
            PlanAction::KeepLast => Decision::KeepLast(plan.keep_seq.unwrap_or_default()),
        };
        member.plan_seq = plan.seq;
        let grounded = member.grounded();
        member.commit(plan.seq, grounded, &decision, now_s);
        member.failures = if matches!(decision, Decision::Follow(_)) { 0 } else { member.failures + 1 };
    }

    /// This coordinator takes over from another: every agent's next intent says what it
    /// flies, whatever plan `seq` it names (agents count plans from 0 again when the
    /// active coordinator's token changes); until then what the other coordinator's plans
    /// committed them to stays committed.
    pub fn on_takeover(&mut self) {
        for member in self.members.values_mut() {
            member.rejoined = true;
        }
        self.dirty = true;
    }

    /// The term our next plan to `agent` carries at least: the highest it has been sent.
    pub fn term_floor(&self, agent: &Id) -> u64 {
        self.members.get(agent).map_or(0, |m| m.term_floor)
    }

    /// Records that plans to `agent` carry `term` (at least) from now on.
    pub fn raise_term_floor(&mut self, agent: &Id, term: u64) {
        if let Some(m) = self.members.get_mut(agent) {
            m.term_floor = m.term_floor.max(term);
        }
    }

    /// Whether a motion approved for `agent` at `granted_at` (wall) is superseded at `wall`:
    /// its owner's plan heard since has been answered (what it flies is then committed
    /// here, [`FleetState::on_heard_plan`]), or the agent is not known here [`NO_TOKEN_GRACE`]
    /// after the grant (gone, or never heard of: its intent may come later than the
    /// question about it, so the grant waits for it as an intent waits for its token).
    pub fn supersedes(&self, agent: &Id, granted_at: Instant, wall: Instant) -> bool {
        match self.members.get(agent) {
            Some(m) => m.heard_at.is_some_and(|h| h > granted_at) && m.awaiting.is_none(),
            None => wall.saturating_duration_since(granted_at) >= NO_TOKEN_GRACE,
        }
    }

    /// What this coordinator's airborne agents other than `except` may fly: each one's
    /// committed motion, its lead-in, and the motion before an unanswered plan.
    pub fn own_motions<'a>(&'a self, except: &'a Id) -> impl Iterator<Item = &'a TimedTrajectory> + 'a {
        self.members.iter().filter(move |(id, m)| *id != except && m.owner == Owner::Mine && m.airborne()).flat_map(
            |(_, m)| {
                let prior = m.awaiting.as_ref().and_then(|a| a.prior.as_ref());
                m.committed.iter().chain(&m.lead_in).chain(prior)
            },
        )
    }

    /// Whether `agent` is this coordinator's to plan.
    pub fn owns(&self, agent: &Id) -> bool {
        self.members.get(agent).is_some_and(|m| m.owner == Owner::Mine)
    }

    /// This coordinator's agents that fly our plan, answered, and whose position at
    /// mission time `now_s` lies at least the regions' reach inside another region: to be
    /// handed to that region's coordinator. Empty when the sky is not split.
    pub fn hand_over_candidates(&self, now_s: f64) -> Vec<HandoverCandidate> {
        let Some(regions) = self.regions else { return Vec::new() };
        self.members
            .iter()
            .filter(|(_, m)| m.owner == Owner::Mine && m.alive && m.awaiting.is_none() && m.following.is_some())
            .filter_map(|(id, m)| {
                let at = m.motion(now_s)?.position_at(now_s);
                let region = regions.of(&at);
                (region != regions.mine() && regions.depth_in(&at, region) >= regions.reach_nu)
                    .then(|| HandoverCandidate { agent: id.clone(), region, seq: m.plan_seq, term: m.term_floor })
            })
            .collect()
    }

    /// `agent` was handed to `region`'s coordinator: a constraint here from now on.
    pub fn handed_over(&mut self, agent: &Id, region: u32) {
        if let Some(m) = self.members.get_mut(agent) {
            m.owner = Owner::Region(region);
            self.dirty = true;
        }
    }

    /// Region `from` hands `agent` over, its last plan `seq` of `term`: taken when this
    /// coordinator has heard that plan (and its answer) from that region, else why not.
    pub fn take_handover(&mut self, from: u32, agent: &Id, seq: u64, term: u64) -> Result<(), String> {
        let Some(m) = self.members.get_mut(agent) else { return Err(format!("agent {agent} is not known here")) };
        if m.owner == Owner::Mine && m.plan_seq == seq {
            // Taken already (the answer was lost): the same answer again.
            return Ok(());
        }
        if m.owner != Owner::Region(from) {
            return Err(format!("agent {agent} is not region {from}'s here ({:?})", m.owner));
        }
        if m.plan_seq != seq || m.awaiting.is_some() {
            return Err(format!("plan {seq} for {agent} has not been heard and answered here (last {})", m.plan_seq));
        }
        m.owner = Owner::Mine;
        m.term_floor = m.term_floor.max(term);
        self.dirty = true;
        Ok(())
    }

    /// The mission clock's now (s), `-inf` while it is not known (a lead-in then counts
    /// from its start).
    fn now_s(&self) -> f64 {
        self.clock.now_s(Instant::now()).unwrap_or(f64::NEG_INFINITY)
    }

    /// Records a round's decisions and returns the plans to publish, in agent order.
    /// Agents that left during the round get none.
    pub fn apply(&mut self, round: u64, agents: &[RoundAgent], outcome: &RoundOutcome) -> Vec<Plan> {
        let now_s = self.now_s();
        let mut plans = Vec::with_capacity(outcome.decisions.len());
        for AgentDecision { index, decision, .. } in &outcome.decisions {
            let Some(agent) = agents.get(*index) else { continue };
            let Some(member) = self.members.get_mut(&agent.id) else { continue };
            let Some(intent_seq) = member.intent.as_ref().map(|x| x.seq) else { continue };
            // Told already (a hold changes nothing it flies): saying it again would only
            // make it republish its intent. A hold after its own path, or after keep_last,
            // changes what it flies, and is told.
            let told_already = matches!(decision, Decision::Hold(hold)
                if member.failures > 0
                    && member.following.is_none()
                    && member.motion(now_s).is_some_and(|c| flies_already(&c, hold)));
            member.failures = if matches!(decision, Decision::Follow(_)) { 0 } else { member.failures + 1 };
            if told_already {
                continue;
            }
            let (action, keep_seq, trajectory) = match decision {
                Decision::Follow(plan) => (PlanAction::Follow, None, wire::to_rows(&plan.trajectory)),
                // A hover needs no rows (the agent hovers where it is); a braking does.
                Decision::Hold(motion) if motion.trajectory.is_stationary() => (PlanAction::Hold, None, Vec::new()),
                Decision::Hold(motion) => (PlanAction::Hold, None, wire::to_rows(&motion.trajectory)),
                Decision::KeepLast(seq) => (PlanAction::KeepLast, Some(*seq), Vec::new()),
                Decision::KeepOwnPath => continue, // nothing to tell: it flies on as it declared
            };
            member.plan_seq += 1;
            tracing::debug!(agent = %agent.id, seq = member.plan_seq, ?action, time_base_s = outcome.t0_s, rows = trajectory.len(), first = ?trajectory.first(), last = ?trajectory.last(), "told");
            member.commit(member.plan_seq, agent.grounded, decision, now_s);
            if !matches!(decision, Decision::KeepLast(_)) {
                self.plans_until_s = later(self.plans_until_s, outcome.t0_s);
            }
            plans.push(Plan {
                v: WIRE_VERSION,
                agent: agent.id.clone(),
                round,
                seq: member.plan_seq,
                intent_seq,
                valid: action == PlanAction::Follow,
                action,
                keep_seq,
                time_base_s: outcome.t0_s,
                trajectory,
                term: None,
                coordinator: None,
                region: None,
            });
        }
        plans
    }
}

/// Whether an agent that flies `committed` flies `hold` already, from `hold`'s time base
/// on: each one's rows lie on the other (within [`SAME_ROW_NU`]), both held at their ends,
/// so the two piecewise-linear motions are the same.
fn flies_already(committed: &TimedTrajectory, hold: &TimedTrajectory) -> bool {
    let from_s = hold.time_base_s;
    let rows_on = |a: &TimedTrajectory, b: &TimedTrajectory| {
        a.trajectory.waypoints().iter().all(|w| {
            let t_s = (a.time_base_s + f64::from(w.t_s)).max(from_s);
            (b.position_at(t_s) - a.position_at(t_s)).norm() <= SAME_ROW_NU
        })
    };
    rows_on(committed, hold) && rows_on(hold, committed)
}

/// Whether `b` repeats `a`: the same time base and the same rows (an agent's intent
/// echoing the plan it took in).
fn same_motion(a: &TimedTrajectory, b: &TimedTrajectory) -> bool {
    let (ra, rb) = (a.trajectory.waypoints(), b.trajectory.waypoints());
    (a.time_base_s - b.time_base_s).abs() <= SAME_TIME_S
        && ra.len() == rb.len()
        && ra.iter().zip(rb).all(|(x, y)| {
            f64::from((x.t_s - y.t_s).abs()) <= SAME_TIME_S && (x.position - y.position).norm() <= SAME_ROW_NU
        })
}
