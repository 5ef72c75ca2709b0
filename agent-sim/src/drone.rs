//! One simulated drone, free of the network: what it flies, how it reacts to plans and to
//! the coordinator's loss, and what it tells the fleet.
//!
//! # Behaviour
//! - It starts *waiting* on its pad at its start, outside the airspace (the world model
//!   does not check it; the coordinator counts it as hovering there). It takes off when
//!   its first plan takes effect: the safety gate checked that plan against every
//!   committed motion. A `hold` before the first plan keeps it on the pad.
//! - A `follow` plan takes effect at the plan's `time_base_s` (it keeps flying what it
//!   flies until then). A `hold` makes it hover where it is at `time_base_s` or, when
//!   it carries rows (a drone flying a path of its own cannot stop on the spot), once it
//!   has braked to rest along them.
//!   `keep_last` changes nothing. Plans taken in but not yet in effect wait in order of
//!   their time base: a new one replaces those that would take effect at or after its own
//!   time base, never one before it (that one still takes the drone to where the new plan
//!   starts).
//! - A `follow` or `hold` that arrives after its `time_base_s` is *refused*: flying it
//!   would mean a catch-up motion nobody gated against the other drones. The drone keeps
//!   flying what it flies (on its pad it stays there) and re-announces its intent at once,
//!   naming the refused plan's `seq`, so that the coordinator, which kept that motion
//!   committed until this answer, plans it again from where it really is.
//! - A `follow` (or a `hold` with rows) whose first row is not where the drone's own
//!   motion puts it at the plan's `time_base_s` was made from a fleet state that is no
//!   longer true (for instance a plan of a coordinator that died after the drone
//!   stopped): it is refused the same way.
//! - When the coordinator's liveliness token vanishes (the coordinator died, or this
//!   drone's link broke) it keeps flying what it flies — the plan the coordinator gated
//!   against every other committed motion, and which the coordinator keeps committed for
//!   a drone it lost — and forgets the plan sequence (a new coordinator counts from 1).
//!   Hovering instead would leave that motion: the others, still flying plans gated
//!   against it, could meet the drone where it stopped.
//! - It follows only the highest coordinator term it has seen in a plan: a plan of a
//!   lower term (a coordinator another one replaced) is ignored.
//! - Kinematics: a point mass with a speed and an acceleration limit ([`Airframe`]). It
//!   tracks the curve its motion asks for — the plan with every corner blended
//!   ([`ntm_common::kinematics::Blended`], from the velocity its previous motion had when
//!   the plan took over), or a hover — with the curve's acceleration as feedforward and a
//!   critically damped correction of its position and velocity errors, the command
//!   clipped to the acceleration limit and the speed to the speed limit. A plan the
//!   coordinator gated (within the limits) is flown to within its corner cuts; a plan over
//!   the limits is still flown as well as the airframe can, and counted
//!   ([`Drone::over_limit_plans`]), as are the time spent at the acceleration limit and
//!   the largest distance from the plan's polyline.
//! - It *arrives* when its plan is over and it has stopped at its goal; then it lands and
//!   leaves the airspace (and the fleet).
//! - A plan is gated with the drone landing at its end: the others' plans may pass there
//!   after it was to land. So a drone whose goal moved after its plan was made, and that
//!   comes to rest at the plan's end before a later plan takes effect, lands there too
//!   (it must not hover where it was cleared to be gone): it waits on the ground, out of
//!   the airspace, and asks from there for a plan to its new goal ([`Drone::landings`]).

use ntm_common::kinematics::{Blended, Limits, State, profile};
use ntm_common::{Point, TimedTrajectory, Vector};
use ntm_wire::{AgentIntent, AgentMode, AgentState, Id, Plan, PlanAction, WIRE_VERSION, from_point, to_rows};

/// Distance to the goal under which a drone whose plan is over has arrived (nu).
pub const ARRIVAL_TOLERANCE_NU: f32 = 2e-3;
/// Speed under which a drone at its goal has stopped there (nu/s): one that passes
/// through it faster has not arrived.
pub const ARRIVAL_SPEED_NU_PER_S: f32 = 5e-3;
/// Distance under which a plan's first row is where the drone will be (nu): the
/// coordinator starts plans exactly on the motion the drone declared.
const PLAN_START_TOLERANCE_NU: f32 = 1e-4;
/// Length of the hover trajectory a hovering drone declares (s); the coordinator holds
/// the last position beyond it.
const HOVER_DECLARED_S: f32 = 1.0;
/// Gain of the tracking controller's velocity loop (1/s): a velocity error closes with
/// this rate while the acceleration limit allows (stable with steps up to 0.1 s).
const VELOCITY_GAIN_PER_S: f32 = 10.0;
/// Gain of its position loop (1/s), a quarter of the velocity loop's (no overshoot).
const POSITION_GAIN_PER_S: f32 = 2.5;

/// What the airframe can do.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Airframe {
    /// Its speed limit (nu/s).
    pub max_speed_nu_per_s: f32,
    /// Its acceleration limit (nu/s²).
    pub max_acceleration_nu_per_s2: f32,
}

impl Airframe {
    /// Whether a plan's curve, entered at `entry_nu_per_s`, is within what it can fly.
    fn can_fly(&self, t: &TimedTrajectory, entry_nu_per_s: Vector) -> bool {
        let limits = Limits {
            max_speed_nu_per_s: self.max_speed_nu_per_s,
            max_acceleration_nu_per_s2: self.max_acceleration_nu_per_s2,
            // The cut is the coordinator's margin to judge; the airframe flies any.
            max_corner_cut_nu: f32::INFINITY,
        };
        limits.admits(&profile(&t.trajectory, entry_nu_per_s))
    }
}

/// What the drone is flying.
#[derive(Clone, Debug, PartialEq)]
enum Motion {
    /// Hovering at a point.
    Hover(Point),
    /// Following a plan: its `seq` and trajectory.
    Plan(u64, TimedTrajectory),
    /// Braking to a hover along a hold's rows (held at the last).
    Braking(TimedTrajectory),
}

impl Motion {
    /// Its polyline, unless it hovers.
    fn trajectory(&self) -> Option<&TimedTrajectory> {
        match self {
            Motion::Hover(_) => None,
            Motion::Plan(_, t) | Motion::Braking(t) => Some(t),
        }
    }

    /// Where it wants the drone at `t_s`.
    fn at(&self, t_s: f64) -> Point {
        match self {
            Motion::Hover(p) => *p,
            Motion::Plan(_, t) | Motion::Braking(t) => t.position_at(t_s),
        }
    }

    /// The velocity of its polyline at `t_s` (nu/s): the segment's there, zero in a hover
    /// and outside the polyline's span.
    fn velocity_at(&self, t_s: f64) -> Vector {
        self.trajectory().map_or_else(Vector::zeros, |t| t.trajectory.velocity_at((t_s - t.time_base_s) as f32))
    }

    /// What the drone flies once `pending` takes effect after this motion.
    fn then(&self, pending: &Pending) -> Motion {
        match &pending.next {
            Next::Follow(seq, t) => Motion::Plan(*seq, t.clone()),
            Next::Hold(Some(t)) => Motion::Braking(t.clone()),
            Next::Hold(None) => Motion::Hover(self.at(pending.from_s)),
        }
    }
}

/// The curve the drone tracks: its motion with the corners blended.
#[derive(Clone, Debug, PartialEq)]
enum Reference {
    /// Hovering at a point.
    Hover(Point),
    /// A plan's blended curve and its time base (mission s).
    Plan(f64, Blended),
}

impl Reference {
    /// The curve of `motion`, entered at `entry_nu_per_s`.
    fn of(motion: &Motion, entry_nu_per_s: Vector) -> Self {
        match motion {
            Motion::Hover(p) => Self::Hover(*p),
            Motion::Plan(_, t) | Motion::Braking(t) => {
                Self::Plan(t.time_base_s, Blended::new(&t.trajectory, entry_nu_per_s))
            }
        }
    }

    /// Where, how fast and how accelerating it wants the drone at `t_s` (mission s).
    fn state_at(&self, t_s: f64) -> State {
        match self {
            Self::Hover(p) => {
                State { position: *p, velocity_nu_per_s: Vector::zeros(), acceleration_nu_per_s2: Vector::zeros() }
            }
            Self::Plan(base_s, b) => b.state_at((t_s - base_s) as f32),
        }
    }
}

/// What a plan taken in asks the drone to fly.
#[derive(Clone, Debug, PartialEq)]
enum Next {
    /// A `follow`: the plan's `seq` and trajectory.
    Follow(u64, TimedTrajectory),
    /// A `hold`: hover where it is, or once braked to rest along these rows.
    Hold(Option<TimedTrajectory>),
}

/// A plan received but not yet in effect.
#[derive(Clone, Debug, PartialEq)]
struct Pending {
    /// When it takes effect (mission s).
    from_s: f64,
    /// What it asks.
    next: Next,
}

/// What changed when the drone took in a message.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reaction {
    /// Nothing to tell.
    None,
    /// Its intent changed: publish it.
    IntentChanged,
}

/// One drone.
#[derive(Clone, Debug)]
pub struct Drone {
    /// Its id.
    pub id: Id,
    /// Where it started (nu).
    pub start: Point,
    /// Where it is going (nu).
    pub goal: Point,
    /// Where it is (nu).
    pub position: Point,
    /// Its velocity (nu/s).
    pub velocity: Vector,
    /// Its mode.
    pub mode: AgentMode,
    /// What it can fly.
    pub airframe: Airframe,
    motion: Motion,
    /// The curve it tracks (its motion's, blended).
    reference: Reference,
    /// Plans that took effect asking more than the airframe can (over its speed or
    /// acceleration limit, from the velocity it had): flown as well as it can, counted as
    /// a failure of whoever planned them.
    pub over_limit_plans: u64,
    /// Time spent at the acceleration limit (mission s).
    pub saturated_s: f64,
    /// The largest distance from the polyline of its motion seen after a step (nu): the
    /// corner cuts and whatever the limits cost beyond them.
    pub max_tracking_error_nu: f32,
    /// Plans taken in and not yet in effect, in order of `from_s`.
    pending: Vec<Pending>,
    /// The `seq` of the last plan taken in (0: none from this coordinator).
    pub last_plan_seq: u64,
    /// Plans that never arrived (gaps in `seq`).
    pub plan_gaps: u64,
    /// Plans taken in.
    pub plans_received: u64,
    /// `hold` plans taken in.
    pub holds: u64,
    /// Plans refused because they arrived after their `time_base_s`.
    pub late_refused: u64,
    /// Plans refused because they did not start where the drone will be.
    pub stale_refused: u64,
    /// By how much the latest plan refused as late missed its time base (mission s): told
    /// in every intent until a plan is taken in time, so that the coordinator starts its
    /// plans further ahead.
    late_by_s: Option<f64>,
    /// The highest coordinator term seen in a plan: plans of a lower term come from a
    /// coordinator that another has replaced, and are ignored.
    term: u64,
    /// Plans ignored because their term was below the highest term seen.
    pub old_term_ignored: u64,
    /// Times it landed at a plan's end short of its goal (its goal had moved): each one a
    /// late answer to a goal change, flown safely but not as asked.
    pub landings: u64,
    /// It landed short of its goal and has not told the fleet yet ([`Drone::take_landing`]).
    landing_untold: bool,
    intent_seq: u64,
    state_seq: u64,
}

impl Drone {
    /// A drone waiting at `start` with `goal`.
    pub fn new(id: Id, start: Point, goal: Point, airframe: Airframe) -> Self {
        Self {
            id,
            start,
            goal,
            position: start,
            velocity: Vector::zeros(),
            mode: AgentMode::Waiting,
            airframe,
            motion: Motion::Hover(start),
            reference: Reference::Hover(start),
            over_limit_plans: 0,
            saturated_s: 0.0,
            max_tracking_error_nu: 0.0,
            pending: Vec::new(),
            last_plan_seq: 0,
            plan_gaps: 0,
            plans_received: 0,
            holds: 0,
            late_refused: 0,
            stale_refused: 0,
            late_by_s: None,
            term: 0,
            old_term_ignored: 0,
            landings: 0,
            landing_untold: false,
            intent_seq: 0,
            state_seq: 0,
        }
    }

    /// Whether its mission goes on (it has not arrived).
    pub fn on_mission(&self) -> bool {
        self.mode != AgentMode::Arrived
    }

    /// The `seq` of the plan it flies, if any.
    pub fn plan_seq(&self) -> Option<u64> {
        match &self.motion {
            Motion::Plan(seq, _) => Some(*seq),
            Motion::Hover(_) | Motion::Braking(_) => None,
        }
    }

    /// What it flies and what waits, in a few words (the log's account of a collision):
    /// its motion (`hover`, `plan #seq from t`, `braking from t`) and each pending plan's
    /// kind and time base.
    pub fn flying(&self) -> String {
        let motion = match &self.motion {
            Motion::Hover(p) => format!("hover at ({:.3}, {:.3}, {:.3})", p.x, p.y, p.z),
            Motion::Plan(seq, t) => format!("plan #{seq} from {:.2} s", t.time_base_s),
            Motion::Braking(t) => format!("braking from {:.2} s", t.time_base_s),
        };
        let pending: Vec<String> = self
            .pending
            .iter()
            .map(|p| match &p.next {
                Next::Follow(seq, _) => format!("plan #{seq} at {:.2} s", p.from_s),
                Next::Hold(_) => format!("hold at {:.2} s", p.from_s),
            })
            .collect();
        format!("{motion}; pending [{}]", pending.join(", "))
    }

    /// Takes in a plan addressed to it (already decoded and validated) at mission time
    /// `now_s`; refuses it if it is late (see the module doc).
    pub fn on_plan(&mut self, plan: &Plan, now_s: f64) -> Reaction {
        let term = plan.term.unwrap_or(0);
        if term < self.term {
            // From a coordinator another one has replaced (it may not know yet).
            self.old_term_ignored += 1;
            return Reaction::None;
        }
        if term > self.term {
            // A coordinator that took over: it numbers plans on from what it heard, but
            // only its own count matters from now on.
            self.term = term;
            self.last_plan_seq = 0;
        }
        if !self.on_mission() || plan.seq <= self.last_plan_seq {
            return Reaction::None;
        }
        if self.last_plan_seq > 0 {
            // (The first plan after a reset starts a new count: nothing was lost before it.)
            self.plan_gaps += plan.seq - self.last_plan_seq - 1;
        }
        self.last_plan_seq = plan.seq;
        self.plans_received += 1;
        if plan.action != PlanAction::KeepLast && now_s > plan.time_base_s {
            self.late_refused += 1;
            self.late_by_s = Some((now_s - plan.time_base_s).min(ntm_wire::MAX_LATE_BY_S));
            return Reaction::IntentChanged;
        }
        if plan.action != PlanAction::KeepLast {
            // In time: the coordinator's lead suffices now.
            self.late_by_s = None;
        }
        let from_s = plan.time_base_s;
        // On its pad then (no plan taken in takes it up before `from_s`) a hold keeps it
        // there, whatever its rows (WIRE.md), and so does what it declares: a plan that
        // starts along those rows does not start where it is.
        let on_pad = self.mode == AgentMode::Waiting
            && !self.pending.iter().any(|p| p.from_s < from_s && matches!(p.next, Next::Follow(..)));
        let rows = match plan.action {
            PlanAction::KeepLast => return Reaction::None,
            PlanAction::Hold if plan.trajectory.is_empty() || on_pad => None,
            PlanAction::Follow | PlanAction::Hold => match ntm_wire::from_rows(&plan.trajectory) {
                Ok(trajectory) => Some(TimedTrajectory { time_base_s: from_s, trajectory }),
                Err(_) => return Reaction::None,
            },
        };
        if rows.as_ref().is_some_and(|t| {
            (t.trajectory.first().position - self.position_at(from_s)).norm() > PLAN_START_TOLERANCE_NU
        }) {
            self.stale_refused += 1;
            return Reaction::IntentChanged;
        }
        let next = match (plan.action, rows) {
            (PlanAction::Follow, Some(t)) => Next::Follow(plan.seq, t),
            (_, rows) => {
                self.holds += 1;
                Next::Hold(rows)
            }
        };
        self.schedule(Pending { from_s, next });
        Reaction::IntentChanged
    }

    /// The coordinator vanished (or this drone's link to it broke): keep flying what it
    /// flies, a plan taken in and not yet in effect included (the coordinator committed
    /// both), and forget the plan count.
    pub fn on_coordinator_lost(&mut self) -> Reaction {
        self.last_plan_seq = 0;
        Reaction::None
    }

    /// A (new) coordinator appeared: plans count from 1 again.
    pub fn on_coordinator_found(&mut self) {
        self.last_plan_seq = 0;
    }

    /// Queues `next`: it replaces the pending plans that would take effect at or after it,
    /// and follows those before it.
    fn schedule(&mut self, next: Pending) {
        self.pending.retain(|p| p.from_s < next.from_s);
        self.pending.push(next);
    }

    /// Where what the drone will fly (its motion, then each pending plan from its time base
    /// on) puts it at `t_s`.
    fn position_at(&self, t_s: f64) -> Point {
        let due = self.pending.iter().take_while(|p| p.from_s <= t_s);
        due.fold(self.motion.clone(), |m, p| m.then(p)).at(t_s)
    }

    /// Where the polyline of its motion is at `t_s` (what the coordinator committed).
    fn target(&self, t_s: f64) -> Point {
        self.motion.at(t_s)
    }

    /// Advances from `t0_s` to `t1_s` (mission s); returns the motion `(from, to)` for
    /// the collision checks, `None` when it is not in the airspace (waiting on its pad,
    /// or arrived).
    pub fn step(&mut self, t0_s: f64, t1_s: f64) -> Option<(Point, Point)> {
        if !self.on_mission() {
            return None;
        }
        let due = self.pending.iter().take_while(|p| p.from_s <= t1_s).count();
        for p in self.pending.drain(..due) {
            // It enters the new motion with the velocity its old one has there.
            let entry = self.motion.velocity_at(p.from_s);
            self.motion = self.motion.then(&p);
            self.reference = Reference::of(&self.motion, entry);
            if let Some(t) = self.motion.trajectory().filter(|t| !self.airframe.can_fly(t, entry)) {
                self.over_limit_plans += 1;
                let flown = profile(&t.trajectory, entry);
                tracing::debug!(
                    drone = %self.id,
                    plan = match &p.next {
                        Next::Follow(seq, _) => format!("follow #{seq}"),
                        Next::Hold(Some(_)) => "hold with rows".to_owned(),
                        Next::Hold(None) => "hold in place".to_owned(),
                    },
                    from_s = p.from_s,
                    entry_nu_per_s = entry.norm(),
                    max_speed_nu_per_s = flown.max_speed_nu_per_s,
                    max_acceleration_nu_per_s2 = flown.max_acceleration_nu_per_s2,
                    "a plan over the airframe's limits"
                );
            }
            match p.next {
                Next::Follow(..) => self.mode = AgentMode::Flying,
                Next::Hold(_) if self.mode != AgentMode::Waiting => self.mode = AgentMode::Holding,
                Next::Hold(_) => {}
            }
        }
        if self.mode == AgentMode::Waiting {
            // On its pad: not in the airspace until its first plan takes it up.
            return None;
        }
        let from = self.position;
        self.track(t0_s, t1_s);
        self.max_tracking_error_nu = self.max_tracking_error_nu.max((self.position - self.target(t1_s)).norm());
        if let Motion::Plan(_, t) = &self.motion
            && t1_s >= t.end_s()
            && self.velocity.norm() <= ARRIVAL_SPEED_NU_PER_S
        {
            let end = t.trajectory.last().position;
            if (self.position - self.goal).norm() <= ARRIVAL_TOLERANCE_NU {
                self.mode = AgentMode::Arrived;
            } else if (self.position - end).norm() <= ARRIVAL_TOLERANCE_NU {
                self.land_short(end);
            }
        }
        Some((from, self.position))
    }

    /// Lands at `end`, its plan's end, short of its (moved) goal: on the ground there, out
    /// of the airspace, until a plan takes it up again.
    fn land_short(&mut self, end: Point) {
        self.mode = AgentMode::Waiting;
        self.motion = Motion::Hover(end);
        self.reference = Reference::Hover(end);
        self.position = end;
        self.velocity = Vector::zeros();
        self.landings += 1;
        self.landing_untold = true;
    }

    /// Whether it landed short of its goal since the last call: its intent (now from the
    /// ground) is to be published at once.
    pub fn take_landing(&mut self) -> bool {
        std::mem::take(&mut self.landing_untold)
    }

    /// One step of the tracking controller from `t0_s` to `t1_s` (see the module doc):
    /// a cascade of a position loop (a square-root controller: the correcting velocity is
    /// proportional to a small error and grows as the square root of a large one, so that
    /// it can always be braked within half the acceleration limit: no overshoot when
    /// saturated) and a velocity loop, the curve's velocity and acceleration fed forward;
    /// a constant acceleration over the step, the velocity's mean moving the position.
    fn track(&mut self, t0_s: f64, t1_s: f64) {
        let dt = (t1_s - t0_s) as f32;
        if dt <= 0.0 {
            return;
        }
        let (r0, r1) = (self.reference.state_at(t0_s), self.reference.state_at(t1_s));
        let limit = self.airframe.max_acceleration_nu_per_s2;
        let correction = sqrt_controller(r0.position - self.position, POSITION_GAIN_PER_S, limit / 2.0);
        // The curve's mean acceleration over the step, then the velocity loop.
        let want = (r1.velocity_nu_per_s - r0.velocity_nu_per_s) / dt
            + (r0.velocity_nu_per_s + correction - self.velocity) * VELOCITY_GAIN_PER_S;
        let a = if want.norm() > limit {
            self.saturated_s += f64::from(dt);
            want * (limit / want.norm())
        } else {
            want
        };
        let mut v1 = self.velocity + a * dt;
        if v1.norm() > self.airframe.max_speed_nu_per_s {
            v1 *= self.airframe.max_speed_nu_per_s / v1.norm();
        }
        self.position += (self.velocity + v1) * (dt / 2.0);
        self.velocity = v1;
    }

    /// Its intent at mission time `now_s`: what it will fly from its time base on.
    pub fn intent(&mut self, now_s: f64) -> AgentIntent {
        self.intent_seq += 1;
        // The latest plan taken in: the one the coordinator answers for.
        let (time_base_s, trajectory) = match (self.pending.last(), &self.motion) {
            (Some(Pending { next: Next::Follow(_, t) | Next::Hold(Some(t)), .. }), _)
            | (None, Motion::Plan(_, t) | Motion::Braking(t)) => (t.time_base_s, to_rows(&t.trajectory)),
            (Some(p), _) => hover_rows(p.from_s, self.position_at(p.from_s)),
            (None, Motion::Hover(p)) => hover_rows(now_s, *p),
        };
        AgentIntent {
            v: WIRE_VERSION,
            agent: self.id.clone(),
            seq: self.intent_seq,
            time_base_s,
            start: from_point(&self.start),
            goal: from_point(&self.goal),
            trajectory,
            grounded: self.mode == AgentMode::Waiting && self.pending.is_empty(),
            plan_seq: Some(self.last_plan_seq),
            late_by_s: self.late_by_s,
        }
    }

    /// Its state at mission time `now_s`.
    pub fn state(&mut self, now_s: f64) -> AgentState {
        self.state_seq += 1;
        AgentState {
            v: WIRE_VERSION,
            agent: self.id.clone(),
            seq: self.state_seq,
            t_s: now_s,
            position: from_point(&self.position),
            velocity_nu_per_s: [self.velocity.x, self.velocity.y, self.velocity.z].map(f64::from),
            mode: self.mode,
            plan_seq: self.plan_seq(),
            clock_rate: None,
        }
    }
}

/// The velocity (nu/s) that corrects a position error `error` (nu): `gain · e` while the
/// error is small, `sqrt(2 a (|e| - a / 2 gain²))` beyond `a / gain²` (ArduPilot's square
/// root controller), so that braking at `acceleration` (nu/s²) stops it at the target.
fn sqrt_controller(error: Vector, gain: f32, acceleration: f32) -> Vector {
    let e = error.norm();
    let linear = acceleration / (gain * gain);
    if e <= linear {
        return error * gain;
    }
    error * ((2.0 * acceleration * (e - linear / 2.0)).sqrt() / e)
}

fn hover_rows(t0_s: f64, p: Point) -> (f64, Vec<[f64; 4]>) {
    (t0_s, to_rows(&TimedTrajectory::hover(p, t0_s, HOVER_DECLARED_S).trajectory))
}
