//! Seeded sampling of free-space points and start/goal sets.
//!
//! A point is free when it lies in the flyable volume shrunk by the clearance (so it is
//! also that far from the ground, the ceiling and the walls) and its exact signed
//! distance exceeds the clearance. Sets also keep a minimum separation between starts
//! and between goals, so that no two agents begin or end in each other's way.

use rand::Rng;

use crate::frame::{Bounds, Point};
use crate::sdf::ExactSdf;

/// Why sampling gave up.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SamplingError {
    /// The flyable volume shrunk by the clearance is empty.
    #[error("no room: the flyable volume shrunk by the clearance {clearance_nu} nu is empty")]
    NoRoom {
        /// The clearance asked for.
        clearance_nu: f32,
    },
    /// The attempt budget ran out before enough points were found.
    #[error(
        "found {found} of {wanted} free points in {attempts} attempts: the clearance or separation is too large for this scene"
    )]
    Exhausted {
        /// Points found.
        found: usize,
        /// Points wanted.
        wanted: usize,
        /// Attempts made.
        attempts: usize,
    },
}

/// What a sample must satisfy.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FreeSpaceSpec {
    /// Minimum signed distance to obstacles and distance to the flyable volume's faces (nu).
    pub clearance_nu: f32,
    /// Minimum distance between any two starts, and between any two goals (nu).
    pub min_separation_nu: f32,
    /// Minimum distance between an agent's start and its goal (nu).
    pub min_start_goal_nu: f32,
    /// Candidate draws allowed per requested point before giving up.
    pub attempts_per_point: usize,
}

impl Default for FreeSpaceSpec {
    fn default() -> Self {
        Self { clearance_nu: 0.05, min_separation_nu: 0.1, min_start_goal_nu: 0.5, attempts_per_point: 10_000 }
    }
}

/// Draws one free point (see the module doc), or `None` after `attempts` misses.
pub fn sample_free_point(
    sdf: &ExactSdf,
    bounds: &Bounds,
    clearance_nu: f32,
    attempts: usize,
    rng: &mut impl Rng,
) -> Option<Point> {
    let region = bounds.shrunk(clearance_nu);
    if !region.is_non_empty() {
        return None;
    }
    (0..attempts).find_map(|_| {
        let p = Point::new(
            rng.gen_range(region.min.x..=region.max.x),
            rng.gen_range(region.min.y..=region.max.y),
            rng.gen_range(region.min.z..=region.max.z),
        );
        (sdf.distance(&p) > clearance_nu).then_some(p)
    })
}

/// Whether `p` is at least `min_nu` from every point of `taken`.
fn apart_from(taken: &[Point], p: &Point, min_nu: f32) -> bool {
    taken.iter().all(|q| (p - q).norm() >= min_nu)
}

/// Draws `n` start/goal pairs: every point free, starts pairwise at least
/// `min_separation_nu` apart, goals likewise, each goal at least `min_start_goal_nu`
/// from its start. Deterministic given the generator's state.
pub fn sample_start_goal_sets(
    sdf: &ExactSdf,
    bounds: &Bounds,
    n: usize,
    spec: &FreeSpaceSpec,
    rng: &mut impl Rng,
) -> Result<(Vec<Point>, Vec<Point>), SamplingError> {
    if !bounds.shrunk(spec.clearance_nu).is_non_empty() {
        return Err(SamplingError::NoRoom { clearance_nu: spec.clearance_nu });
    }
    let budget = spec.attempts_per_point.saturating_mul(n.max(1));
    let mut attempts = 0usize;
    let mut next = |accept: &dyn Fn(&Point) -> bool| -> Option<Point> {
        while attempts < budget {
            attempts += 1;
            if let Some(p) = sample_free_point(sdf, bounds, spec.clearance_nu, 1, rng)
                && accept(&p)
            {
                return Some(p);
            }
        }
        None
    };
    let apart = |taken: &[Point], p: &Point| apart_from(taken, p, spec.min_separation_nu);
    let mut starts: Vec<Point> = Vec::with_capacity(n);
    let mut goals: Vec<Point> = Vec::with_capacity(n);
    for _ in 0..n {
        let Some(s) = next(&|p| apart(&starts, p)) else {
            break;
        };
        let Some(g) = next(&|p| apart(&goals, p) && (p - s).norm() >= spec.min_start_goal_nu) else {
            break;
        };
        starts.push(s);
        goals.push(g);
    }
    if starts.len() < n {
        return Err(SamplingError::Exhausted { found: starts.len(), wanted: n, attempts });
    }
    Ok((starts, goals))
}

/// The shape of a start/goal set. [`Family::Random`] draws every point on its own (the
/// paper's sets, whose straight lines rarely meet); the others are built so that the
/// agents' straight lines do meet, as the coordinator's proposals do when it needs the
/// network: a dataset of them shows the network what de-conflicting is.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Family {
    /// Every start and goal drawn on its own (the default; the paper's sets).
    #[default]
    Random,
    /// Pairs that swap places, head on (A → B and B → A); an odd agent out is random.
    Swap,
    /// Two streams of parallel lanes crossing at right angles over one point.
    Crossing,
    /// Starts evenly on a level ring, each goal the opposite point of the ring.
    Ring,
    /// Starts anywhere, each goal the start mirrored through one shared point: every
    /// straight line passes that point at mid-flight.
    Centre,
    /// A burst from neighbouring pads: starts on a grid of pads at the lowest free
    /// altitude, goals on a grid twice as wide elsewhere, turned half a turn (every line
    /// crosses the others between the grids).
    Takeoff,
    /// Each fleet one of [`FAMILIES`], drawn uniformly from the fleet's own stream: one
    /// dataset that teaches the network every shape (the paper's sets among them).
    Mixed,
}

/// Every family of one shape, in the order `--family` lists them ([`Family::Mixed`] draws
/// from these).
pub const FAMILIES: [Family; 6] =
    [Family::Random, Family::Swap, Family::Crossing, Family::Ring, Family::Centre, Family::Takeoff];

impl Family {
    /// Its name on the command line and in files.
    pub fn name(self) -> &'static str {
        match self {
            Family::Random => "random",
            Family::Swap => "swap",
            Family::Crossing => "crossing",
            Family::Ring => "ring",
            Family::Centre => "centre",
            Family::Takeoff => "takeoff",
            Family::Mixed => "mixed",
        }
    }

    /// The family named `name`, if any.
    pub fn from_name(name: &str) -> Option<Self> {
        FAMILIES.into_iter().chain([Family::Mixed]).find(|f| f.name() == name)
    }
}

/// Structure draws a family may make before it gives up (each costs up to two exact SDF
/// queries per agent).
pub const FAMILY_DRAWS: usize = 1000;

/// Draws `n` start/goal pairs of `family` that keep `spec` as [`sample_start_goal_sets`]'s
/// do (every point free, starts and goals pairwise apart, each goal far enough from its
/// start). A structured family draws its shape (centre, size, heading) afresh until one
/// fits the free space, at most [`FAMILY_DRAWS`] times. Deterministic given the
/// generator's state.
pub fn sample_family(
    family: Family,
    sdf: &ExactSdf,
    bounds: &Bounds,
    n: usize,
    spec: &FreeSpaceSpec,
    rng: &mut impl Rng,
) -> Result<(Vec<Point>, Vec<Point>), SamplingError> {
    let family = match family {
        Family::Mixed => FAMILIES[rng.gen_range(0..FAMILIES.len())],
        one => one,
    };
    if family == Family::Random {
        return sample_start_goal_sets(sdf, bounds, n, spec, rng);
    }
    let region = bounds.shrunk(spec.clearance_nu);
    if !region.is_non_empty() {
        return Err(SamplingError::NoRoom { clearance_nu: spec.clearance_nu });
    }
    for _ in 0..FAMILY_DRAWS {
        let drawn = match family {
            Family::Random | Family::Mixed => None, // drawn above, point by point; resolved above
            Family::Swap => swap(sdf, bounds, n, spec, rng),
            Family::Crossing => Some(crossing(&region, n, spec, rng)),
            Family::Ring => ring(&region, n, spec, rng),
            Family::Centre => centre(sdf, bounds, &region, n, spec, rng),
            Family::Takeoff => takeoff(&region, n, spec, rng),
        };
        if let Some((starts, goals)) = drawn
            && keeps(sdf, &region, spec, &starts, &goals)
        {
            return Ok((starts, goals));
        }
    }
    Err(SamplingError::Exhausted { found: 0, wanted: n, attempts: FAMILY_DRAWS })
}

/// Whether a set keeps `spec` inside `region` (the volume shrunk by the clearance).
fn keeps(sdf: &ExactSdf, region: &Bounds, spec: &FreeSpaceSpec, starts: &[Point], goals: &[Point]) -> bool {
    let free = |p: &Point| region.contains(p) && sdf.distance(p) > spec.clearance_nu;
    let apart = |ps: &[Point]| ps.iter().enumerate().all(|(i, p)| apart_from(&ps[i + 1..], p, spec.min_separation_nu));
    starts.iter().chain(goals).all(free)
        && apart(starts)
        && apart(goals)
        && starts.iter().zip(goals).all(|(s, g)| (g - s).norm() >= spec.min_start_goal_nu)
}

/// A point uniform in the middle half of `region` (x, y) at any of its heights.
fn inner_point(region: &Bounds, rng: &mut impl Rng) -> Point {
    let mut mid = |lo: f32, hi: f32| {
        let (c, h) = ((lo + hi) / 2.0, (hi - lo) / 4.0);
        rng.gen_range(c - h..=c + h)
    };
    let (x, y) = (mid(region.min.x, region.max.x), mid(region.min.y, region.max.y));
    Point::new(x, y, rng.gen_range(region.min.z..=region.max.z))
}

/// The largest horizontal distance from `c` that stays inside `region`.
fn room_xy(region: &Bounds, c: &Point) -> f32 {
    [c.x - region.min.x, region.max.x - c.x, c.y - region.min.y, region.max.y - c.y]
        .into_iter()
        .fold(f32::MAX, f32::min)
}

fn swap(
    sdf: &ExactSdf,
    bounds: &Bounds,
    n: usize,
    spec: &FreeSpaceSpec,
    rng: &mut impl Rng,
) -> Option<(Vec<Point>, Vec<Point>)> {
    let (mut starts, mut goals) = (Vec::with_capacity(n), Vec::with_capacity(n));
    let free = |rng: &mut _| sample_free_point(sdf, bounds, spec.clearance_nu, 100, rng);
    for _ in 0..n / 2 {
        let a = free(rng)?;
        let b = free(rng)?;
        starts.extend([a, b]);
        goals.extend([b, a]);
    }
    if n % 2 == 1 {
        starts.push(free(rng)?);
        goals.push(free(rng)?);
    }
    Some((starts, goals))
}

/// Lane offsets for `m` agents: a grid across the stream (sideways, and up where the
/// height allows), `spacing_nu` apart, centred on the stream's axis.
fn lanes(m: usize, spacing_nu: f32, height_nu: f32) -> Vec<(f32, f32)> {
    let layers = ((height_nu / spacing_nu).floor() as usize + 1).clamp(1, m.max(1));
    let across = m.div_ceil(layers);
    let centred = |k: usize, count: usize| (k as f32 - (count as f32 - 1.0) / 2.0) * spacing_nu;
    (0..m).map(|k| (centred(k % across, across), centred(k / across, m.div_ceil(across)))).collect()
}

fn crossing(region: &Bounds, n: usize, spec: &FreeSpaceSpec, rng: &mut impl Rng) -> (Vec<Point>, Vec<Point>) {
    let c = inner_point(region, rng);
    let heading = rng.gen_range(0.0..std::f32::consts::TAU);
    let half_nu = rng.gen_range(spec.min_start_goal_nu / 2.0..=(spec.min_start_goal_nu / 2.0).max(room_xy(region, &c)));
    let spacing_nu = spec.min_separation_nu * 1.5;
    let height_nu = (region.max.z - region.min.z).min(2.0 * (c.z - region.min.z).min(region.max.z - c.z));
    let (mut starts, mut goals) = (Vec::with_capacity(n), Vec::with_capacity(n));
    for (stream, m) in [(0, n.div_ceil(2)), (1, n / 2)] {
        let a = heading + stream as f32 * std::f32::consts::FRAC_PI_2;
        let (along, side) = (Point::new(a.cos(), a.sin(), 0.0).coords, Point::new(-a.sin(), a.cos(), 0.0).coords);
        for (u, v) in lanes(m, spacing_nu, height_nu) {
            let lane = c + side * u + Point::new(0.0, 0.0, v).coords;
            starts.push(lane - along * half_nu);
            goals.push(lane + along * half_nu);
        }
    }
    (starts, goals)
}

fn ring(region: &Bounds, n: usize, spec: &FreeSpaceSpec, rng: &mut impl Rng) -> Option<(Vec<Point>, Vec<Point>)> {
    let c = inner_point(region, rng);
    // Neighbours on the ring at least the separation apart; each goal across from its start.
    let spread = if n > 1 { 2.0 * (std::f32::consts::PI / n as f32).sin() } else { 1.0 };
    let min_r = (spec.min_start_goal_nu / 2.0).max(spec.min_separation_nu / spread);
    let max_r = room_xy(region, &c);
    if min_r > max_r {
        return None;
    }
    let r = rng.gen_range(min_r..=max_r);
    let phase = rng.gen_range(0.0..std::f32::consts::TAU);
    let at = |k: f32| {
        let a = phase + k * std::f32::consts::TAU / n as f32;
        Point::new(c.x + r * a.cos(), c.y + r * a.sin(), c.z)
    };
    let starts = (0..n).map(|i| at(i as f32)).collect();
    let goals = (0..n).map(|i| at(i as f32 + n as f32 / 2.0)).collect();
    Some((starts, goals))
}

fn centre(
    sdf: &ExactSdf,
    bounds: &Bounds,
    region: &Bounds,
    n: usize,
    spec: &FreeSpaceSpec,
    rng: &mut impl Rng,
) -> Option<(Vec<Point>, Vec<Point>)> {
    let c = inner_point(region, rng);
    let (mut starts, mut goals): (Vec<Point>, Vec<Point>) = (Vec::with_capacity(n), Vec::with_capacity(n));
    for _ in 0..n {
        let (s, g) = (0..100).find_map(|_| {
            let s = sample_free_point(sdf, bounds, spec.clearance_nu, 1, rng)?;
            let g = Point::from(2.0 * c.coords - s.coords);
            let apart = |ps: &[Point], p: &Point| apart_from(ps, p, spec.min_separation_nu);
            let fits = region.contains(&g) && sdf.distance(&g) > spec.clearance_nu;
            (fits && apart(&starts, &s) && apart(&goals, &g) && (g - s).norm() >= spec.min_start_goal_nu)
                .then_some((s, g))
        })?;
        starts.push(s);
        goals.push(g);
    }
    Some((starts, goals))
}

fn takeoff(region: &Bounds, n: usize, spec: &FreeSpaceSpec, rng: &mut impl Rng) -> Option<(Vec<Point>, Vec<Point>)> {
    // Pads on a square grid at the lowest free altitude; the goals on a grid twice as wide
    // elsewhere, turned half a turn: every line crosses the others between the two grids.
    let (pads, far) = (inner_point(region, rng), inner_point(region, rng));
    let spacing_nu = spec.min_separation_nu * 1.2;
    let side = (n as f32).sqrt().ceil() as usize;
    let centred = |k: usize| (k as f32 - (side as f32 - 1.0) / 2.0) * spacing_nu;
    let offset = |i: usize| Point::new(centred(i % side), centred(i / side), 0.0).coords;
    let starts = (0..n).map(|i| Point::new(pads.x, pads.y, region.min.z) + offset(i)).collect();
    let goals = (0..n).map(|i| far - 2.0 * offset(i)).collect();
    Some((starts, goals))
}
