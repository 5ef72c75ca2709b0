//! What a flier with a speed and an acceleration limit makes of a trajectory.
//!
//! A [`Trajectory`] is piecewise linear: its velocity jumps at every waypoint, which no
//! vehicle can fly. A flier with an acceleration limit turns each waypoint into a
//! *corner*: a parabolic blend (constant acceleration) centred on the waypoint's time, of
//! half-width `τ = min(dt_before, dt_after) / 2`, that takes it from the velocity of the
//! segment before to the velocity of the segment after. Blends of neighbouring corners
//! never overlap (each uses at most half of a segment), so the flown curve ([`Blended`])
//! is continuously differentiable and follows the polyline exactly between corners. A
//! corner of velocity change `Δv` needs the acceleration `|Δv| / 2τ` and passes the
//! waypoint at `|Δv| τ / 4` from it (its *cut*), towards the inside of the turn.
//!
//! The ends are corners too: the first takes the flier from its *entry velocity* (what it
//! flies when the trajectory takes over: zero on a pad or in a hover) to the first
//! segment's, its half-width half the first segment; the last brings it to rest at the
//! last waypoint (a trajectory is held at its end), half-width half the last segment. The
//! first corner's blend starts before the trajectory does: a flier that takes over at the
//! first waypoint's time meets it half-way, and its tracking closes the rest.
//!
//! One definition serves everyone: the coordinator's gate ([`Limits::admits`]), the
//! optimizer's term, the training loss, the simulated drones and the tables
//! ([`Profile`]).
//!
//! # Smoothness
//! The acceleration is constant in each blend and zero between them; [`Profile`]'s
//! smoothness figure is the RMS over consecutive corners of the change of acceleration per
//! unit time (a discrete jerk, nu/s³): zero on a straight flight at constant speed or a
//! constant turn, large on a zig-zag.

use crate::frame::{Point, Vector};
use crate::trajectory::Trajectory;

/// The drones' acceleration limit unless told otherwise (nu/s²): 5 m/s² in Building
/// Forest (100 m per nu: a moderate limit for a multirotor under position control),
/// 1.25 m/s² in Stonehenge, 1 m/s² in Ice Forest. The coordinator's and the simulator's
/// default alike.
pub const DEFAULT_MAX_ACCELERATION_NU_PER_S2: f32 = 0.05;

/// The limits a flier keeps (all > 0).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Limits {
    /// Fastest segment allowed (nu/s).
    pub max_speed_nu_per_s: f32,
    /// Largest corner acceleration allowed (nu/s²).
    pub max_acceleration_nu_per_s2: f32,
    /// Largest corner cut allowed (nu): how far the flown curve may pass from a waypoint,
    /// which the safety margins must cover.
    pub max_corner_cut_nu: f32,
}

impl Limits {
    /// Whether a trajectory whose [`Profile`] is `p` keeps these limits.
    pub fn admits(&self, p: &Profile) -> bool {
        p.max_speed_nu_per_s <= self.max_speed_nu_per_s
            && p.max_acceleration_nu_per_s2 <= self.max_acceleration_nu_per_s2
            && p.max_corner_cut_nu <= self.max_corner_cut_nu
    }
}

/// One corner of a trajectory (see the module doc).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Corner {
    /// The waypoint's time (s, the trajectory's clock).
    pub t_s: f32,
    /// The waypoint (nu).
    pub position: Point,
    /// The velocity before the corner (nu/s).
    pub velocity_in_nu_per_s: Vector,
    /// The velocity after it (nu/s).
    pub velocity_out_nu_per_s: Vector,
    /// Half the blend's duration (s, > 0).
    pub half_width_s: f32,
}

impl Corner {
    /// The blend's constant acceleration (nu/s²).
    pub fn acceleration_nu_per_s2(&self) -> Vector {
        (self.velocity_out_nu_per_s - self.velocity_in_nu_per_s) / (2.0 * self.half_width_s)
    }

    /// How far the blend passes from the waypoint (nu).
    pub fn cut_nu(&self) -> f32 {
        (self.velocity_out_nu_per_s - self.velocity_in_nu_per_s).norm() * self.half_width_s / 4.0
    }
}

/// The segments' velocities (nu/s), one per segment.
pub fn segment_velocities_nu_per_s(t: &Trajectory) -> Vec<Vector> {
    t.waypoints().windows(2).map(|w| (w[1].position - w[0].position) / (w[1].t_s - w[0].t_s)).collect()
}

/// The blend half-widths (s) of the corners at waypoint times `times_s` (≥ 2, strictly
/// increasing): half the shorter of the segments on either side (the first and last
/// corners: half their one segment).
pub fn corner_half_widths_s(times_s: &[f32]) -> Vec<f32> {
    let dt: Vec<f32> = times_s.windows(2).map(|p| p[1] - p[0]).collect();
    (0..times_s.len())
        .map(|k| {
            let before = if k == 0 { dt[0] } else { dt[k - 1] };
            let after = if k == dt.len() { dt[k - 1] } else { dt[k] };
            before.min(after) / 2.0
        })
        .collect()
}

/// The corners of `t` flown from `entry_velocity_nu_per_s`: one per waypoint, in order
/// (the first from the entry velocity, the last to rest).
pub fn corners(t: &Trajectory, entry_velocity_nu_per_s: Vector) -> Vec<Corner> {
    let w = t.waypoints();
    let v = segment_velocities_nu_per_s(t);
    let times: Vec<f32> = w.iter().map(|p| p.t_s).collect();
    corner_half_widths_s(&times)
        .into_iter()
        .enumerate()
        .map(|(k, half_width_s)| Corner {
            t_s: w[k].t_s,
            position: w[k].position,
            velocity_in_nu_per_s: if k == 0 { entry_velocity_nu_per_s } else { v[k - 1] },
            velocity_out_nu_per_s: v.get(k).copied().unwrap_or_else(Vector::zeros),
            half_width_s,
        })
        .collect()
}

/// What flying a trajectory asks of a flier: the figures the gate checks and the tables
/// report.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Profile {
    /// The fastest segment (nu/s).
    pub max_speed_nu_per_s: f32,
    /// The largest corner acceleration (nu/s²).
    pub max_acceleration_nu_per_s2: f32,
    /// The largest corner cut (nu).
    pub max_corner_cut_nu: f32,
    /// RMS change of acceleration between consecutive corners per second (nu/s³): the
    /// smoothness figure (0 for a straight flight at constant speed between its ends).
    pub rms_jerk_nu_per_s3: f32,
}

/// The [`Profile`] of `t` flown from `entry_velocity_nu_per_s`.
pub fn profile(t: &Trajectory, entry_velocity_nu_per_s: Vector) -> Profile {
    let c = corners(t, entry_velocity_nu_per_s);
    let max_speed_nu_per_s = segment_velocities_nu_per_s(t).iter().map(|v| v.norm()).fold(0.0, f32::max);
    let max_acceleration_nu_per_s2 = c.iter().map(|k| k.acceleration_nu_per_s2().norm()).fold(0.0, f32::max);
    let max_corner_cut_nu = c.iter().map(Corner::cut_nu).fold(0.0, f32::max);
    let jerk_sq: f64 = c
        .windows(2)
        .map(|k| {
            let j = (k[1].acceleration_nu_per_s2() - k[0].acceleration_nu_per_s2()) / (k[1].t_s - k[0].t_s);
            f64::from(j.norm_squared())
        })
        .sum();
    let rms_jerk_nu_per_s3 = (jerk_sq / (c.len() - 1) as f64).sqrt() as f32;
    Profile { max_speed_nu_per_s, max_acceleration_nu_per_s2, max_corner_cut_nu, rms_jerk_nu_per_s3 }
}

/// A pace along a path for [`Trajectory::along_path_timed`]: the share of the path's
/// length covered at the share `u` of the time, for a flier that enters at `entry_share`
/// (its entry speed × duration / length, clamped to `[0, 1 / ramp_share]`), changes speed
/// evenly to its cruise over the first `ramp_share` of the time (in `(0, 0.5]`), cruises,
/// and slows evenly to rest over the last `ramp_share`: continuous speed, constant
/// acceleration in the ramps. A line or a search path timed so is flyable from the
/// flier's state where constant speed is not.
pub fn ramped_progress(entry_share: f64, ramp_share: f64) -> impl Fn(f64) -> f64 {
    let r = ramp_share.clamp(1e-3, 0.5);
    let m0 = if entry_share.is_finite() { entry_share.clamp(0.0, 1.0 / r) } else { 0.0 };
    // Cruise c from the length: m0 r / 2 + c (1 - r) = 1.
    let c = (1.0 - m0 * r / 2.0) / (1.0 - r);
    move |u: f64| {
        let u = u.clamp(0.0, 1.0);
        if u <= r {
            m0 * u + (c - m0) * u * u / (2.0 * r)
        } else if u <= 1.0 - r {
            r * (m0 + c) / 2.0 + c * (u - r)
        } else {
            1.0 - c * (1.0 - u) * (1.0 - u) / (2.0 * r)
        }
    }
}

/// The shortest ramp share (from 0.05 to 0.5) for [`ramped_progress`] whose ramps keep
/// `max_acceleration_nu_per_s2` on a path of `length_nu` flown in `duration_s`, entering
/// at `entry_share` (see [`ramped_progress`]); 0.5, the gentlest, when none does (the
/// path is too long for the time: the gate will say so).
pub fn ramp_share(length_nu: f64, duration_s: f64, entry_share: f64, max_acceleration_nu_per_s2: f64) -> f64 {
    // Shares of length per share of time squared, in nu/s².
    let scale = length_nu / (duration_s * duration_s);
    (5..=50)
        .map(|i| f64::from(i) / 100.0)
        .find(|&r| {
            let m0 = entry_share.clamp(0.0, 1.0 / r);
            let c = (1.0 - m0 * r / 2.0) / (1.0 - r);
            scale * (c - m0).abs().max(c) / r <= max_acceleration_nu_per_s2
        })
        .unwrap_or(0.5)
}

/// The most rows [`brake_along`] makes (their spacing grows beyond `step_s` instead).
const MAX_BRAKE_SEGMENTS: usize = 64;

/// How a flier on `motion` (from its first waypoint on) stops as soon as it can: it
/// leaves the first waypoint at the first segment's velocity and slows evenly at
/// `deceleration_nu_per_s2` along `motion`'s path to rest, `v² / 2a` further on, in
/// `v / a` seconds (rows at most `step_s` apart, at most 64 segments); it is held there
/// (a trajectory is held at its end). What a `hold` asks of a moving agent, which cannot
/// stop on the spot. Its corners ask `deceleration_nu_per_s2` (half of it at the ends)
/// plus whatever the path's own turns ask at the lower speed.
///
/// `None` when the first segment stands still (nothing to brake: the flier can hover
/// where it is). `motion` itself when it comes to rest at its end no further on than that
/// braking would, give or take what its first segment covers (at most `step_s` of it):
/// the first segment's mean speed is below the speed at its start, so without that slack
/// braking along a braking would stop short of where the flier, flying the first, stops.
pub fn brake_along(motion: &Trajectory, deceleration_nu_per_s2: f32, step_s: f32) -> Option<Trajectory> {
    let w = motion.waypoints();
    let speed = segment_velocities_nu_per_s(motion)[0].norm();
    if speed.is_nan() || speed <= 1e-6 {
        return None;
    }
    let stop_nu = speed * speed / (2.0 * deceleration_nu_per_s2);
    let slack_nu = (w[1].position - w[0].position).norm().min(speed * step_s);
    if !(stop_nu.is_finite() && stop_nu + slack_nu < motion.length_nu()) {
        return Some(motion.clone());
    }
    let mut path = vec![w[0].position];
    let mut covered = 0.0;
    for p in w.windows(2) {
        let len = (p[1].position - p[0].position).norm();
        if covered + len >= stop_nu {
            let u = if len > 0.0 { (stop_nu - covered) / len } else { 0.0 };
            path.push(p[0].position + (p[1].position - p[0].position) * u);
            break;
        }
        covered += len;
        path.push(p[1].position);
    }
    let duration_s = speed / deceleration_nu_per_s2;
    let segments = ((duration_s / step_s).ceil() as usize).clamp(1, MAX_BRAKE_SEGMENTS);
    // Even deceleration from the entry speed to rest: s(u) / s(1) = 2u - u².
    let braking = Trajectory::along_path_timed(&path, segments, w[0].t_s, duration_s, |u| u * (2.0 - u));
    Some(braking.unwrap_or_else(|_| motion.clone()))
}

/// The curve a flier follows along a trajectory: the polyline with every corner blended
/// (see the module doc). Before the first corner's blend it extends the entry velocity
/// backwards; after the last it holds the last waypoint.
#[derive(Clone, Debug, PartialEq)]
pub struct Blended {
    corners: Vec<Corner>,
}

/// Where a flier should be, how fast, and with what acceleration (nu, nu/s, nu/s²).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct State {
    /// Position (nu).
    pub position: Point,
    /// Velocity (nu/s).
    pub velocity_nu_per_s: Vector,
    /// Acceleration (nu/s²).
    pub acceleration_nu_per_s2: Vector,
}

impl Blended {
    /// The blended curve of `t` flown from `entry_velocity_nu_per_s`.
    pub fn new(t: &Trajectory, entry_velocity_nu_per_s: Vector) -> Self {
        Self { corners: corners(t, entry_velocity_nu_per_s) }
    }

    /// The corners (one per waypoint).
    pub fn corners(&self) -> &[Corner] {
        &self.corners
    }

    /// The curve's state at `t_s` (the trajectory's clock).
    pub fn state_at(&self, t_s: f32) -> State {
        // The last corner whose blend starts at or before t_s (the first if none does).
        let k = self.corners.partition_point(|c| c.t_s - c.half_width_s <= t_s).saturating_sub(1);
        let c = &self.corners[k];
        let from_s = t_s - c.t_s;
        if from_s <= c.half_width_s {
            // In the blend (or before the first one: the entry velocity, extended back).
            let into_s = (from_s + c.half_width_s).max(0.0);
            let a = c.acceleration_nu_per_s2();
            return State {
                position: c.position + c.velocity_in_nu_per_s * from_s + a * (into_s * into_s / 2.0),
                velocity_nu_per_s: c.velocity_in_nu_per_s + a * into_s,
                acceleration_nu_per_s2: if into_s > 0.0 { a } else { Vector::zeros() },
            };
        }
        // On the segment after corner k (or held at the end after the last).
        State {
            position: c.position + c.velocity_out_nu_per_s * from_s,
            velocity_nu_per_s: c.velocity_out_nu_per_s,
            acceleration_nu_per_s2: Vector::zeros(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trajectory::{TimedTrajectory, Waypoint};

    fn traj(rows: &[[f32; 4]]) -> Trajectory {
        Trajectory::from_arrays(rows).expect("fixture")
    }

    #[test]
    fn a_right_angle_at_constant_speed_has_the_blend_acceleration_and_cut() {
        // 1 s along x at 0.1 nu/s, then 1 s along y: Δv = (-0.1, 0.1), τ = 0.5 s.
        let t = traj(&[[0.0, 0.0, 0.0, 0.5], [1.0, 0.1, 0.0, 0.5], [2.0, 0.1, 0.1, 0.5]]);
        let c = corners(&t, Vector::new(0.1, 0.0, 0.0));
        assert_eq!(c.len(), 3);
        assert!(c[0].acceleration_nu_per_s2().norm() < 1e-7, "entered at the first segment's velocity");
        let dv = 0.1f32 * 2f32.sqrt();
        assert!((c[1].acceleration_nu_per_s2().norm() - dv).abs() < 1e-6);
        assert!((c[1].cut_nu() - dv * 0.5 / 4.0).abs() < 1e-7);
        // The last corner stops 0.1 nu/s over 1 s.
        assert!((c[2].acceleration_nu_per_s2().norm() - 0.1).abs() < 1e-6);
        let p = profile(&t, Vector::new(0.1, 0.0, 0.0));
        assert!((p.max_speed_nu_per_s - 0.1).abs() < 1e-6);
        assert!((p.max_acceleration_nu_per_s2 - dv).abs() < 1e-6);
    }

    #[test]
    fn the_blended_curve_passes_the_corner_at_its_cut_and_rejoins_the_segments() {
        let t = traj(&[[0.0, 0.0, 0.0, 0.5], [1.0, 0.1, 0.0, 0.5], [2.0, 0.1, 0.1, 0.5]]);
        let b = Blended::new(&t, Vector::new(0.1, 0.0, 0.0));
        let at = |s: f32| b.state_at(s);
        // Before the blend and after it: on the polyline, at the segments' velocities.
        assert!((at(0.25).position - Point::new(0.025, 0.0, 0.5)).norm() < 1e-6);
        assert!((at(0.5).position - Point::new(0.05, 0.0, 0.5)).norm() < 1e-6);
        assert!((at(1.5).position - Point::new(0.1, 0.05, 0.5)).norm() < 1e-6);
        assert!((at(1.5).velocity_nu_per_s - Vector::new(0.0, 0.1, 0.0)).norm() < 1e-6);
        // At the corner's time: the cut, towards the inside of the turn.
        let cut = b.corners()[1].cut_nu();
        let off = at(1.0).position - Point::new(0.1, 0.0, 0.5);
        assert!((off.norm() - cut).abs() < 1e-6, "{} vs {cut}", off.norm());
        assert!(off.x < 0.0 && off.y > 0.0);
        // Continuous in position and velocity everywhere (sampled finely).
        let mut prev = at(-0.2);
        for i in 1..=3000 {
            let s = -0.2 + i as f32 * 1e-3;
            let now = at(s);
            assert!((now.position - prev.position).norm() < 1.1e-3 * 0.15, "jump at {s}");
            assert!((now.velocity_nu_per_s - prev.velocity_nu_per_s).norm() < 1e-3 * 0.15 + 1e-6, "kink at {s}");
            assert!(now.acceleration_nu_per_s2.norm() <= 0.1 * 2f32.sqrt() + 1e-5);
            prev = now;
        }
        // Held at the end.
        assert!((at(5.0).position - Point::new(0.1, 0.1, 0.5)).norm() < 1e-6);
        assert!(at(5.0).velocity_nu_per_s.norm() < 1e-7);
    }

    #[test]
    fn a_take_off_at_cruise_from_rest_asks_for_more_than_a_ramp() {
        // Eight 0.25 s segments at 0.1 nu/s from rest, against the same path ramped.
        let cruise: Vec<[f32; 4]> = (0..=8).map(|j| [j as f32 * 0.25, j as f32 * 0.025, 0.0, 0.5]).collect();
        let abrupt = profile(&traj(&cruise), Vector::zeros());
        assert!((abrupt.max_acceleration_nu_per_s2 - 0.1 / 0.25).abs() < 1e-5);
        let mut x = 0.0f32;
        let ramped: Vec<[f32; 4]> = (0..=8)
            .map(|j| {
                let row = [j as f32 * 0.25, x, 0.0, 0.5];
                x += 0.025 * [0.25, 0.5, 1.0, 1.0, 1.0, 1.0, 0.5, 0.25, 0.0][j];
                row
            })
            .collect();
        let smooth = profile(&traj(&ramped), Vector::zeros());
        assert!(smooth.max_acceleration_nu_per_s2 < abrupt.max_acceleration_nu_per_s2 / 1.9);
        assert!(smooth.max_corner_cut_nu < abrupt.max_corner_cut_nu / 1.9);
        let limits = Limits { max_speed_nu_per_s: 0.25, max_acceleration_nu_per_s2: 0.25, max_corner_cut_nu: 1.0 };
        assert!(!limits.admits(&abrupt) && limits.admits(&smooth));
    }

    #[test]
    fn a_zig_zag_is_rougher_than_a_straight_line_of_the_same_timing() {
        let line: Vec<[f32; 4]> = (0..=10).map(|j| [j as f32 * 0.3, j as f32 * 0.03, 0.0, 0.5]).collect();
        let zig: Vec<[f32; 4]> =
            (0..=10).map(|j| [j as f32 * 0.3, j as f32 * 0.03, if j % 2 == 1 { 0.01 } else { 0.0 }, 0.5]).collect();
        let v0 = Vector::new(0.1, 0.0, 0.0);
        let (smooth, rough) = (profile(&traj(&line), v0), profile(&traj(&zig), v0));
        // The straight line at constant speed: only its stop at the end.
        let stop_jerk = (0.1f32 / 0.3 / 0.3).powi(2);
        assert!((smooth.rms_jerk_nu_per_s3 - (stop_jerk / 10.0).sqrt()).abs() < 1e-4, "{smooth:?}");
        assert!(rough.rms_jerk_nu_per_s3 > 3.0 * smooth.rms_jerk_nu_per_s3, "{rough:?} vs {smooth:?}");
        assert!(rough.max_acceleration_nu_per_s2 > smooth.max_acceleration_nu_per_s2);
    }

    #[test]
    fn a_ramped_path_starts_at_the_entry_speed_ends_at_rest_and_keeps_its_length() {
        let path = [Point::new(0.0, 0.0, 0.5), Point::new(1.0, 0.0, 0.5)];
        // Entering at 0.05 nu/s along the path, 10 s for 1 nu: entry share 0.5.
        let t = Trajectory::along_path_timed(&path, 40, 0.0, 10.0, ramped_progress(0.5, 0.25)).expect("fixture");
        assert_eq!(t.last().position, path[1]);
        let v = segment_velocities_nu_per_s(&t);
        assert!((v[0].x - 0.05).abs() < 0.01, "{:?}", v[0]);
        assert!(v[39].x < 0.01 && v[39].x > 0.0);
        // Monotone, and continuous in speed: every corner small.
        assert!(v.iter().all(|s| s.x > 0.0));
        let p = profile(&t, Vector::new(0.05, 0.0, 0.0));
        let constant = profile(&Trajectory::along_path(&path, 40, 0.0, 10.0).expect("fixture"), Vector::zeros());
        assert!(p.max_acceleration_nu_per_s2 < constant.max_acceleration_nu_per_s2 / 5.0, "{p:?} vs {constant:?}");
        // The cruise in between: (1 - 0.5 · 0.25 / 2) / 0.75 of the mean speed.
        assert!((v[20].x - 0.1 * (1.0 - 0.0625) / 0.75).abs() < 1e-3, "{:?}", v[20]);
        // An entry too fast to slow down in time is clamped, never backwards.
        let f = ramped_progress(100.0, 0.25);
        assert!((0..=100).map(|i| f(f64::from(i) / 100.0)).collect::<Vec<_>>().windows(2).all(|w| w[1] >= w[0]));
        assert!((f(1.0) - 1.0).abs() < 1e-12 && f(0.0) == 0.0);
    }

    #[test]
    fn the_ramp_share_is_the_shortest_that_keeps_the_acceleration() {
        // 1 nu in 10 s from rest: a share r asks (1 / 100) · c / r, c = 1 / (1 - r).
        let r = ramp_share(1.0, 10.0, 0.0, 0.05);
        let asks = |r: f64| 0.01 / (1.0 - r) / r;
        assert!(asks(r) <= 0.05 && asks(r - 0.01) > 0.05, "{r}");
        // Too far for the time: the gentlest.
        assert_eq!(ramp_share(10.0, 10.0, 0.0, 0.05), 0.5);
        // A path flown through at its entry speed needs hardly any ramp but the stop.
        let paced = Trajectory::along_path_timed(
            &[Point::new(0.0, 0.0, 0.5), Point::new(1.0, 0.0, 0.5)],
            32,
            0.0,
            10.0,
            ramped_progress(1.0, ramp_share(1.0, 10.0, 1.0, 0.05)),
        )
        .expect("fixture");
        let p = profile(&paced, Vector::new(0.1, 0.0, 0.0));
        assert!(p.max_acceleration_nu_per_s2 <= 0.05 * 1.01, "{p:?}");
    }

    #[test]
    fn uneven_segments_take_the_shorter_half_width() {
        let t = Trajectory::new(vec![
            Waypoint::new(0.0, 0.0, 0.0, 0.5),
            Waypoint::new(0.2, 0.02, 0.0, 0.5),
            Waypoint::new(1.2, 0.02, 0.1, 0.5),
        ])
        .expect("fixture");
        let c = corners(&t, Vector::zeros());
        assert!((c[0].half_width_s - 0.1).abs() < 1e-6);
        assert!((c[1].half_width_s - 0.1).abs() < 1e-6);
        assert!((c[2].half_width_s - 0.5).abs() < 1e-6);
    }

    #[test]
    fn braking_stops_at_v_squared_over_2a_on_the_path_within_the_deceleration() {
        // At 0.1 nu/s along x for 10 s; braking at 0.035 nu/s² stops 0.1² / 0.07 nu on.
        let line = traj(&[[2.0, 0.0, 0.0, 0.5], [12.0, 1.0, 0.0, 0.5]]);
        let entry = Vector::new(0.1, 0.0, 0.0);
        let b = brake_along(&line, 0.035, 0.25).expect("moving");
        let stop_nu = 0.01 / 0.07;
        assert!((b.first().position - line.first().position).norm() < 1e-7);
        assert_eq!(b.first().t_s, 2.0, "on the motion's clock");
        assert!((b.last().position - Point::new(stop_nu, 0.0, 0.5)).norm() < 1e-5, "{:?}", b.last());
        assert!((b.duration_s() - 0.1 / 0.035).abs() < 1e-5);
        assert!(b.waypoints().windows(2).all(|w| w[1].t_s - w[0].t_s <= 0.25 + 1e-5));
        // Flown from the motion's velocity: within the deceleration, slower and slower, at rest.
        let p = profile(&b, entry);
        assert!(p.max_acceleration_nu_per_s2 <= 0.035 + 1e-4, "{p:?}");
        assert!(p.max_speed_nu_per_s < 0.1);
        let v = segment_velocities_nu_per_s(&b);
        assert!(v.windows(2).all(|v| v[1].x < v[0].x && v[1].x > 0.0), "{v:?}");
        let end = Blended::new(&b, entry).state_at(b.last().t_s + 1.0);
        assert!(end.velocity_nu_per_s.norm() < 1e-7 && (end.position - b.last().position).norm() < 1e-6);
    }

    #[test]
    fn braking_follows_the_path_round_its_turns() {
        // 0.05 nu along x, then along y, at 0.1 nu/s: it stops 0.0929 nu along y.
        let turn = traj(&[[0.0, 0.0, 0.0, 0.5], [0.5, 0.05, 0.0, 0.5], [5.5, 0.05, 0.5, 0.5]]);
        let b = brake_along(&turn, 0.035, 0.25).expect("moving");
        let stop_nu = 0.01 / 0.07;
        assert!((b.last().position - Point::new(0.05, stop_nu - 0.05, 0.5)).norm() < 1e-5, "{:?}", b.last());
        // Every row on the path: on the first leg (y = 0) or the second (x = 0.05).
        for w in b.waypoints() {
            let p = w.position;
            assert!(p.y.abs() < 1e-6 || (p.x - 0.05).abs() < 1e-6, "{p:?} is off the path");
        }
    }

    #[test]
    fn a_still_short_or_braking_motion_is_its_own_braking() {
        let hover = traj(&[[0.0, 0.2, 0.2, 0.5], [1.0, 0.2, 0.2, 0.5], [2.0, 0.5, 0.2, 0.5]]);
        assert_eq!(brake_along(&hover, 0.035, 0.25), None, "at rest now: it hovers where it is");
        // 0.05 nu at 0.1 nu/s: it rests at its end before the 0.14 nu braking would.
        let short = traj(&[[0.0, 0.0, 0.0, 0.5], [0.5, 0.05, 0.0, 0.5]]);
        assert_eq!(brake_along(&short, 0.035, 0.25), Some(short));
        // A braking, from any time on (a row's or between rows), is its own braking.
        let line = traj(&[[0.0, 0.0, 0.0, 0.5], [100.0, 10.0, 0.0, 0.5]]);
        let b = TimedTrajectory { time_base_s: 0.0, trajectory: brake_along(&line, 0.035, 0.25).expect("moving") };
        for t0_s in [0.0, 0.25, 0.3, 1.1, 2.0, 2.7] {
            let rest = b.remainder(t0_s, t0_s);
            assert_eq!(brake_along(&rest, 0.035, 0.25), Some(rest), "from {t0_s} s");
        }
        // A very slow braking is coarser, never longer than 64 segments.
        assert_eq!(brake_along(&line, 1e-3, 0.25).map(|b| b.waypoints().len()), Some(65));
    }
}
