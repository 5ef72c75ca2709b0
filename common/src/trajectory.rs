//! 4D trajectories: time-stamped waypoints in the scene frame, and fleets of them.
//!
//! A [`Trajectory`] always holds at least two waypoints with finite coordinates and
//! strictly increasing times; motion between waypoints is linear. This is the shape the
//! paper uses: `T + 1` waypoints `(t_j, p_j)`, `j = 0..=T`.

use crate::frame::{Bounds, Point};

/// One 4D waypoint: a time (s) and a position in the scene frame (nu).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Waypoint {
    /// Time (s) on the trajectory's clock.
    pub t_s: f32,
    /// Position (scene frame, nu).
    pub position: Point,
}

impl Waypoint {
    /// A waypoint at time `t_s` and position `(x, y, z)` (nu).
    pub fn new(t_s: f32, x: f32, y: f32, z: f32) -> Self {
        Self { t_s, position: Point::new(x, y, z) }
    }

    /// `[t_s, x, y, z]`, the layout of datasets and of the wire.
    pub fn to_array(&self) -> [f32; 4] {
        [self.t_s, self.position.x, self.position.y, self.position.z]
    }

    /// The inverse of [`Self::to_array`].
    pub fn from_array(a: [f32; 4]) -> Self {
        Self::new(a[0], a[1], a[2], a[3])
    }
}

/// Why waypoints do not form a valid trajectory.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum TrajectoryError {
    /// Fewer than two waypoints.
    #[error("a trajectory needs at least 2 waypoints, got {len}")]
    TooShort {
        /// How many there were.
        len: usize,
    },
    /// A coordinate or time is NaN or infinite.
    #[error("waypoint {index} is not finite")]
    NonFinite {
        /// The waypoint's index.
        index: usize,
    },
    /// A time is not greater than the previous one.
    #[error("waypoint {index}: time {t_s} s is not after the previous waypoint's {previous_s} s")]
    NonIncreasingTime {
        /// The waypoint's index.
        index: usize,
        /// Its time.
        t_s: f32,
        /// The previous waypoint's time.
        previous_s: f32,
    },
    /// A waypoint lies outside the flyable volume.
    #[error("waypoint {index} at ({x}, {y}, {z}) nu is outside the flyable volume")]
    OutOfBounds {
        /// The waypoint's index.
        index: usize,
        /// Its `x` (nu).
        x: f32,
        /// Its `y` (nu).
        y: f32,
        /// Its `z` (nu).
        z: f32,
    },
}

/// A piecewise-linear 4D trajectory (see the module doc for its invariants).
#[derive(Clone, Debug, PartialEq)]
pub struct Trajectory {
    waypoints: Vec<Waypoint>,
}

impl Trajectory {
    /// Validates and wraps waypoints: at least two, finite, strictly increasing times.
    pub fn new(waypoints: Vec<Waypoint>) -> Result<Self, TrajectoryError> {
        if waypoints.len() < 2 {
            return Err(TrajectoryError::TooShort { len: waypoints.len() });
        }
        for (index, w) in waypoints.iter().enumerate() {
            if !w.to_array().iter().all(|c| c.is_finite()) {
                return Err(TrajectoryError::NonFinite { index });
            }
            if index > 0 && w.t_s <= waypoints[index - 1].t_s {
                let previous_s = waypoints[index - 1].t_s;
                return Err(TrajectoryError::NonIncreasingTime { index, t_s: w.t_s, previous_s });
            }
        }
        Ok(Self { waypoints })
    }

    /// The straight-line proposal of the paper's eq. (2): `segments + 1` waypoints
    /// `p_j = s + (g - s) j / T` at equally spaced times `t_j = duration_s · j / T`
    /// (the paper uses `duration_s = T`).
    pub fn line(start: Point, goal: Point, segments: usize, duration_s: f32) -> Result<Self, TrajectoryError> {
        let t = segments as f32;
        let waypoints = (0..=segments)
            .map(|j| {
                let f = j as f32 / t;
                // The ends exactly: `start + (goal - start) * 1` need not round to `goal`.
                let position = if j == segments { goal } else { start + (goal - start) * f };
                Waypoint { t_s: duration_s * f, position }
            })
            .collect();
        Self::new(waypoints)
    }

    /// `segments + 1` waypoints along the polyline `path`, equally spaced in arc length
    /// and in time from `t0_s` to `t0_s + duration_s` (constant speed): how a search
    /// path becomes a trajectory.
    pub fn along_path(path: &[Point], segments: usize, t0_s: f32, duration_s: f32) -> Result<Self, TrajectoryError> {
        Self::along_path_timed(path, segments, t0_s, duration_s, |u| u)
    }

    /// [`Self::along_path`] at the pace `progress`: waypoint `j`, at time `t0_s +
    /// duration_s · j / segments`, lies at the share `progress(j / segments)` of the
    /// path's length. `progress` must rise from 0 at 0 to 1 at 1 (for instance
    /// [`crate::kinematics::ramped_progress`]: speeding up from an entry speed and slowing
    /// to rest).
    pub fn along_path_timed(
        path: &[Point],
        segments: usize,
        t0_s: f32,
        duration_s: f32,
        progress: impl Fn(f64) -> f64,
    ) -> Result<Self, TrajectoryError> {
        if path.len() < 2 || segments == 0 {
            return Err(TrajectoryError::TooShort { len: path.len().min(segments + 1) });
        }
        let mut cumulative = Vec::with_capacity(path.len());
        let mut total = 0.0f64;
        cumulative.push(0.0);
        for w in path.windows(2) {
            total += f64::from((w[1] - w[0]).norm());
            cumulative.push(total);
        }
        let mut seg = 0usize;
        let waypoints = (0..=segments)
            .map(|j| {
                let f = j as f64 / segments as f64;
                let s = total * progress(f).clamp(0.0, 1.0);
                while seg + 2 < path.len() && cumulative[seg + 1] < s {
                    seg += 1;
                }
                let len = cumulative[seg + 1] - cumulative[seg];
                let u = if len > 0.0 { ((s - cumulative[seg]) / len).clamp(0.0, 1.0) } else { 0.0 };
                let position = path[seg] + (path[seg + 1] - path[seg]) * u as f32;
                let position = if j == segments { path[path.len() - 1] } else { position };
                Waypoint { t_s: t0_s + duration_s * f as f32, position }
            })
            .collect();
        Self::new(waypoints)
    }

    /// Wraps `[t_s, x, y, z]` rows (see [`Self::new`]).
    pub fn from_arrays(rows: &[[f32; 4]]) -> Result<Self, TrajectoryError> {
        Self::new(rows.iter().copied().map(Waypoint::from_array).collect())
    }

    /// The waypoints, in time order.
    pub fn waypoints(&self) -> &[Waypoint] {
        &self.waypoints
    }

    /// The waypoints as `[t_s, x, y, z]` rows.
    pub fn to_arrays(&self) -> Vec<[f32; 4]> {
        self.waypoints.iter().map(Waypoint::to_array).collect()
    }

    /// First waypoint.
    pub fn first(&self) -> &Waypoint {
        &self.waypoints[0]
    }

    /// Last waypoint.
    pub fn last(&self) -> &Waypoint {
        &self.waypoints[self.waypoints.len() - 1]
    }

    /// Time from the first to the last waypoint (s).
    pub fn duration_s(&self) -> f32 {
        self.last().t_s - self.first().t_s
    }

    /// The same motion, then held at its last position for `duration_s` more (a waypoint
    /// appended there); unchanged where `duration_s` is not a positive number (or too small
    /// to move the end's time in `f32`).
    pub fn held_for(&self, duration_s: f32) -> Self {
        let last = *self.last();
        let t_s = last.t_s + duration_s;
        let mut held = self.clone();
        if t_s.is_finite() && t_s > last.t_s {
            held.waypoints.push(Waypoint { t_s, position: last.position });
        }
        held
    }

    /// Whether it stays at one point (a hover, or waiting on a pad).
    pub fn is_stationary(&self) -> bool {
        let first = self.first().position;
        self.waypoints.iter().all(|w| (w.position - first).norm() <= 1e-6)
    }

    /// Travel distance: the sum of segment lengths (nu).
    pub fn length_nu(&self) -> f32 {
        self.waypoints.windows(2).map(|w| f64::from((w[1].position - w[0].position).norm())).sum::<f64>() as f32
    }

    /// Position at time `t_s` by linear interpolation; clamped to the end positions
    /// outside the trajectory's time span.
    pub fn position_at(&self, t_s: f32) -> Point {
        let w = &self.waypoints;
        if t_s <= w[0].t_s {
            return w[0].position;
        }
        // First waypoint at or after t_s.
        let k = w.partition_point(|p| p.t_s < t_s);
        interpolated(w, k, t_s)
    }

    /// Its positions at times that never decrease, each exactly [`Self::position_at`]'s,
    /// without a search per time: for walking along a time grid.
    pub fn cursor(&self) -> PositionCursor<'_> {
        PositionCursor { waypoints: &self.waypoints, next: 0 }
    }

    /// Velocity at time `t_s` (nu/s): the velocity of the segment that `t_s` lies in (the
    /// one it starts, at a waypoint's time); zero outside the trajectory's time span,
    /// where it is held at its ends.
    pub fn velocity_at(&self, t_s: f32) -> crate::frame::Vector {
        let w = &self.waypoints;
        // First waypoint after t_s.
        let k = w.partition_point(|p| p.t_s <= t_s);
        if k == 0 || k >= w.len() {
            return crate::frame::Vector::zeros();
        }
        let (a, b) = (&w[k - 1], &w[k]);
        (b.position - a.position) / (b.t_s - a.t_s)
    }

    /// The same motion sampled at `segments + 1` equally spaced times over the same span.
    pub fn resampled(&self, segments: usize) -> Result<Self, TrajectoryError> {
        let (t0, span) = (self.first().t_s, self.duration_s());
        let waypoints = (0..=segments)
            .map(|j| {
                let t_s = if j == segments { self.last().t_s } else { t0 + span * j as f32 / segments as f32 };
                Waypoint { t_s, position: self.position_at(t_s) }
            })
            .collect();
        Self::new(waypoints)
    }

    /// Checks that every waypoint lies in `bounds` (the volume is convex, so the
    /// segments between them do too).
    pub fn check_in(&self, bounds: &Bounds) -> Result<(), TrajectoryError> {
        match self.waypoints.iter().position(|w| !bounds.contains(&w.position)) {
            None => Ok(()),
            Some(index) => {
                let p = self.waypoints[index].position;
                Err(TrajectoryError::OutOfBounds { index, x: p.x, y: p.y, z: p.z })
            }
        }
    }
}

/// The trajectories of `N` agents planned together; agent `i` is `trajectories[i]`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Fleet {
    /// One trajectory per agent.
    pub trajectories: Vec<Trajectory>,
}

impl Fleet {
    /// Straight-line proposals (eq. 2) for every start/goal pair.
    pub fn lines(starts: &[Point], goals: &[Point], segments: usize, duration_s: f32) -> Result<Self, TrajectoryError> {
        let trajectories = starts
            .iter()
            .zip(goals)
            .map(|(s, g)| Trajectory::line(*s, *g, segments, duration_s))
            .collect::<Result<_, _>>()?;
        Ok(Self { trajectories })
    }

    /// A fleet from one `[t_s, x, y, z]` row array per agent; the first invalid
    /// trajectory is the error (no agent is ever dropped).
    pub fn from_arrays(rows: &[Vec<[f32; 4]>]) -> Result<Self, TrajectoryError> {
        let trajectories = rows.iter().map(|r| Trajectory::from_arrays(r)).collect::<Result<_, _>>()?;
        Ok(Self { trajectories })
    }

    /// Number of agents.
    pub fn len(&self) -> usize {
        self.trajectories.len()
    }

    /// Whether the fleet has no agents.
    pub fn is_empty(&self) -> bool {
        self.trajectories.is_empty()
    }
}

/// Shortest time step kept between two waypoints when cutting a trajectory (s): rows
/// closer to the cut than this are merged into it, so that times stay strictly increasing.
const CUT_EPS_S: f32 = 1e-4;

/// The position at `t_s` on waypoints `w`, given `k`, the first waypoint at or after
/// `t_s` (`k ≥ 1`; `k = w.len()`: past the end, held at the last position).
fn interpolated(w: &[Waypoint], k: usize, t_s: f32) -> Point {
    if k >= w.len() {
        return w[w.len() - 1].position;
    }
    let (a, b) = (&w[k - 1], &w[k]);
    let u = (t_s - a.t_s) / (b.t_s - a.t_s);
    a.position + (b.position - a.position) * u
}

/// A trajectory's positions at times that never decrease ([`Trajectory::cursor`]).
#[derive(Clone, Debug)]
pub struct PositionCursor<'a> {
    /// The trajectory's waypoints.
    waypoints: &'a [Waypoint],
    /// The first waypoint at or after the latest time asked for (0 before any).
    next: usize,
}

impl PositionCursor<'_> {
    /// The position at `t_s`, [`Trajectory::position_at`]'s to the bit; `t_s` must not be
    /// earlier than the time asked for before (an earlier one gets a position between
    /// later waypoints).
    pub fn at(&mut self, t_s: f32) -> Point {
        let w = self.waypoints;
        if t_s <= w[0].t_s {
            return w[0].position;
        }
        while self.next < w.len() && w[self.next].t_s < t_s {
            self.next += 1;
        }
        interpolated(w, self.next, t_s)
    }
}

/// A trajectory on a fleet's mission clock: `trajectory`'s times are seconds after
/// `time_base_s`. The coordinator and the simulator reason in mission time; the wire
/// carries the same pair (`time_base_s` and rows).
#[derive(Clone, Debug, PartialEq)]
pub struct TimedTrajectory {
    /// Mission-clock time (s) that `t_s = 0` of `trajectory` stands for.
    pub time_base_s: f64,
    /// The motion, times relative to `time_base_s`.
    pub trajectory: Trajectory,
}

impl TimedTrajectory {
    /// Hovering at `position` from mission time `t0_s` for `duration_s` (> 0).
    pub fn hover(position: Point, t0_s: f64, duration_s: f32) -> Self {
        let d = duration_s.max(CUT_EPS_S * 2.0);
        let waypoints = vec![Waypoint { t_s: 0.0, position }, Waypoint { t_s: d, position }];
        Self { time_base_s: t0_s, trajectory: Trajectory { waypoints } }
    }

    /// Mission time (s) of the first waypoint.
    pub fn start_s(&self) -> f64 {
        self.time_base_s + f64::from(self.trajectory.first().t_s)
    }

    /// Mission time (s) of the last waypoint.
    pub fn end_s(&self) -> f64 {
        self.time_base_s + f64::from(self.trajectory.last().t_s)
    }

    /// Position at mission time `t_s` (held at the ends outside the span).
    pub fn position_at(&self, t_s: f64) -> Point {
        self.trajectory.position_at((t_s - self.time_base_s) as f32)
    }

    /// This motion from mission time `from_s` (or its start, if later) until `next`
    /// starts, then `next`: what an agent flies that has taken in `next` ahead of its
    /// time base (until then it keeps flying what it flew). `next` itself when it starts
    /// at or before then. The result's time base is that start. Between this motion's
    /// last row before `next` starts and `next`'s first row it runs straight, so it is
    /// this motion only when `next` begins where this motion is then (a plan starts where
    /// the motion before it puts the agent at its time base).
    pub fn followed_by(&self, next: &TimedTrajectory, from_s: f64) -> TimedTrajectory {
        let from_s = from_s.max(self.start_s());
        let lead_s = (next.start_s() - from_s) as f32;
        if lead_s <= CUT_EPS_S * 2.0 {
            return next.clone();
        }
        let relative = |t: &TimedTrajectory, w: &Waypoint| (t.time_base_s + f64::from(w.t_s) - from_s) as f32;
        let mut waypoints = vec![Waypoint { t_s: 0.0, position: self.position_at(from_s) }];
        for w in self.trajectory.waypoints() {
            let t_s = relative(self, w);
            if t_s > waypoints[waypoints.len() - 1].t_s + CUT_EPS_S && t_s < lead_s - CUT_EPS_S {
                waypoints.push(Waypoint { t_s, position: w.position });
            }
        }
        for w in next.trajectory.waypoints() {
            let t_s = relative(next, w);
            if t_s > waypoints[waypoints.len() - 1].t_s + CUT_EPS_S {
                waypoints.push(Waypoint { t_s, position: w.position });
            }
        }
        TimedTrajectory { time_base_s: from_s, trajectory: Trajectory { waypoints } }
    }

    /// The motion from mission time `t0_s` on, with times relative to `t0_s`: first the
    /// position at `t0_s`, then the later waypoints, then (if the trajectory ends before
    /// `until_s`) hovering at its last position until `until_s`. Always a valid trajectory.
    pub fn remainder(&self, t0_s: f64, until_s: f64) -> Trajectory {
        let mut waypoints = vec![Waypoint { t_s: 0.0, position: self.position_at(t0_s) }];
        for w in self.trajectory.waypoints() {
            let t_s = (self.time_base_s + f64::from(w.t_s) - t0_s) as f32;
            if t_s > waypoints[waypoints.len() - 1].t_s + CUT_EPS_S {
                waypoints.push(Waypoint { t_s, position: w.position });
            }
        }
        let last = waypoints[waypoints.len() - 1];
        let until = ((until_s - t0_s) as f32).max(CUT_EPS_S * 2.0);
        if until > last.t_s + CUT_EPS_S || waypoints.len() < 2 {
            waypoints.push(Waypoint { t_s: until.max(last.t_s + CUT_EPS_S * 2.0), position: last.position });
        }
        Trajectory { waypoints }
    }
}
