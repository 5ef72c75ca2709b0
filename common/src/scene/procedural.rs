//! The three built-in scenes, modelled on the paper's Table 1.
//!
//! | scene | obstacles | vertices (paper) | what |
//! |---|---|---|---|
//! | `stonehenge` | 24 | 10,995 | 8 trilithons (two standing stones and a lintel): 6 in an outer ring, 2 inside |
//! | `ice_forest` | 25 | 10,692 | ice spikes (cones) and trees (a cylinder trunk under a cone) |
//! | `building_forest` | 60 | 20,846 | boxes of varied footprint, yaw and height on a jittered 8×8 grid with an empty plaza |
//!
//! Obstacles are pairwise disjoint (lintels float 0.012 nu above their uprights) so that
//! the signed distance of the mesh is that of the union of solids. Variation comes from a
//! ChaCha8 stream with a fixed seed per scene: the scenes are constants of the project.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::mesh::{MeshBuilder, Placement};
use super::{Scene, SceneSource};
use crate::frame::{Bounds, Point};

/// Vertical clearance between an upright's top and its lintel (nu).
const LINTEL_GAP_NU: f32 = 0.012;

fn flyable(ceiling_nu: f32) -> Bounds {
    Bounds::new(Point::new(-1.0, -1.0, 0.0), Point::new(1.0, 1.0, ceiling_nu))
}

/// One trilithon centred on the ring of radius `radius_nu` at `angle_rad`, its long
/// axis tangent to the ring.
fn trilithon(b: &mut MeshBuilder, rng: &mut ChaCha8Rng, radius_nu: f32, angle_rad: f32) {
    let (s, c) = (libm::sinf(angle_rad), libm::cosf(angle_rad));
    let (cx, cy) = (radius_nu * c, radius_nu * s);
    let yaw = angle_rad + std::f32::consts::FRAC_PI_2;
    let (tx, ty) = (libm::cosf(yaw), libm::sinf(yaw));
    let half_spacing = 0.1;
    let mut top = 0.0f32;
    for side in [-1.0f32, 1.0] {
        let half_height = 0.11 * rng.gen_range(0.94..1.06);
        top = top.max(2.0 * half_height);
        let at = Placement {
            x: cx + side * half_spacing * tx,
            y: cy + side * half_spacing * ty,
            base_z: 0.0,
            yaw_rad: yaw + rng.gen_range(-0.05..0.05),
        };
        b.superellipsoid(at, [0.045, 0.03, half_height], 0.3, 24, 20);
    }
    let lintel = Placement { x: cx, y: cy, base_z: top + LINTEL_GAP_NU, yaw_rad: yaw };
    b.superellipsoid(lintel, [half_spacing + 0.055, 0.028, 0.022], 0.3, 24, 20);
}

/// Stonehenge: 24 stones, ~11k vertices, ceiling 0.5 nu, 25 m per nu.
pub(super) fn stonehenge() -> Scene {
    let mut rng = ChaCha8Rng::seed_from_u64(0x5701);
    let mut b = MeshBuilder::default();
    for k in 0..6 {
        let angle = std::f32::consts::TAU * (k as f32 + 0.5) / 6.0;
        trilithon(&mut b, &mut rng, 0.62, angle);
    }
    for angle in [0.0, std::f32::consts::PI] {
        trilithon(&mut b, &mut rng, 0.27, angle);
    }
    Scene {
        name: "stonehenge".into(),
        mesh: b.finish(),
        bounds: flyable(0.5),
        metres_per_unit: 25.0,
        source: SceneSource::Builtin,
        geo_origin: None,
    }
}

/// Ice Forest: 25 ice spikes and trees, ~10.4k vertices, ceiling 1 nu, 20 m per nu.
pub(super) fn ice_forest() -> Scene {
    const RINGS: usize = 17;
    let mut rng = ChaCha8Rng::seed_from_u64(0x1CE);
    let mut b = MeshBuilder::default();
    let mut placed: Vec<(f32, f32, f32)> = Vec::new();
    while placed.len() < 25 {
        let r = rng.gen_range(0.05..0.11);
        let (x, y) = (rng.gen_range(-0.85..0.85), rng.gen_range(-0.85..0.85));
        let clear = placed.iter().all(|&(px, py, pr)| {
            let d = libm::sqrtf((x - px) * (x - px) + (y - py) * (y - py));
            d >= r + pr + 0.12
        });
        if !clear {
            continue;
        }
        let height = rng.gen_range(0.35..0.9);
        let profile: Vec<(f32, f32)> = if placed.len().is_multiple_of(2) {
            // An ice spike: a cone whose flanks wobble.
            (0..RINGS)
                .map(|k| {
                    let f = k as f32 / (RINGS - 1) as f32;
                    let wobble = 1.0 + 0.08 * libm::sinf(9.0 * f + x * 13.0);
                    let radius = if k + 1 == RINGS { 0.0 } else { r * libm::powf(1.0 - f, 0.8) * wobble };
                    (radius, height * f)
                })
                .collect()
        } else {
            // A tree: a trunk cylinder, then a canopy cone from a flat skirt to the apex.
            let trunk_top = 0.3 * height;
            let mut p = vec![(0.25 * r, 0.0), (0.25 * r, trunk_top)];
            p.extend((0..RINGS - 2).map(|k| {
                let f = k as f32 / (RINGS - 3) as f32;
                let radius = if k + 3 == RINGS { 0.0 } else { r * (1.0 - f) };
                (radius, trunk_top + (height - trunk_top) * f)
            }));
            p
        };
        let at = Placement { x, y, base_z: 0.0, yaw_rad: 0.0 };
        b.revolution(at, &profile, 26);
        placed.push((x, y, r));
    }
    Scene {
        name: "ice_forest".into(),
        mesh: b.finish(),
        bounds: flyable(1.0),
        metres_per_unit: 20.0,
        source: SceneSource::Builtin,
        geo_origin: None,
    }
}

/// Building Forest: 60 buildings, ~21k vertices, ceiling 1 nu, 100 m per nu.
pub(super) fn building_forest() -> Scene {
    const GRID: usize = 8;
    const CELL_NU: f32 = 1.9 / GRID as f32;
    const WINDOW_NU: f32 = 0.021;
    let mut rng = ChaCha8Rng::seed_from_u64(0xB11D);
    let mut b = MeshBuilder::default();
    for i in 0..GRID {
        for j in 0..GRID {
            // The four central cells are a plaza: 60 buildings remain.
            if (3..=4).contains(&i) && (3..=4).contains(&j) {
                continue;
            }
            let half: [f32; 2] = [rng.gen_range(0.025..0.06), rng.gen_range(0.025..0.06)];
            let height: f32 = if rng.gen_bool(0.2) { rng.gen_range(0.5..0.8) } else { rng.gen_range(0.12..0.45) };
            let yaw = if rng.gen_bool(0.35) { rng.gen_range(0.0..std::f32::consts::FRAC_PI_2) } else { 0.0 };
            let circumradius = libm::sqrtf(half[0] * half[0] + half[1] * half[1]);
            let jitter = (CELL_NU / 2.0 - circumradius - 0.02).max(0.0);
            let x = -0.95 + CELL_NU * (i as f32 + 0.5) + rng.gen_range(-1.0..=1.0) * jitter;
            let y = -0.95 + CELL_NU * (j as f32 + 0.5) + rng.gen_range(-1.0..=1.0) * jitter;
            let cells = |len: f32| ((len / WINDOW_NU).round() as usize).max(1);
            let at = Placement { x, y, base_z: 0.0, yaw_rad: yaw };
            b.lattice_box(
                at,
                [half[0], half[1], height / 2.0],
                [cells(2.0 * half[0]), cells(2.0 * half[1]), cells(height)],
            );
        }
    }
    Scene {
        name: "building_forest".into(),
        mesh: b.finish(),
        bounds: flyable(1.0),
        metres_per_unit: 100.0,
        source: SceneSource::Builtin,
        geo_origin: None,
    }
}
