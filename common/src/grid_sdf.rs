//! A precomputed signed-distance grid with trilinear interpolation and its exact gradient,
//! for the optimizer and the training losses, which query it millions of times.
//!
//! # Error bound
//! The exact SDF is 1-Lipschitz, and trilinear interpolation is a convex combination of
//! the eight corner values with weights `w_i`, so at any point `p` of a cell of edge `h`
//! `|grid(p) - sdf(p)| <= Σ w_i |p - c_i| <= sqrt(Σ w_i |p - c_i|²) <= (√3 / 2) h`
//! (Jensen; `Σ w_i |p - c_i|² = h² Σ_axes u (1 - u) <= 3h²/4`). Away from the medial
//! axis and from the surface's edges the error is O(h²). [`GridSdf::error_bound_nu`]
//! returns the guaranteed bound; the tests check it against the exact SDF.

use rayon::prelude::*;

use crate::frame::{Bounds, Point, Vector};
use crate::sdf::ExactSdf;

/// How far beyond the flyable volume every scene's grid SDF reaches (nu): trajectories
/// the optimizer or a network proposes may leave the volume a little before the bounds
/// term pulls them back, and their samples, gradients and context must stay defined
/// there (outside the grid, interpolation clamps to its faces).
pub const SCENE_GRID_MARGIN_NU: f32 = 0.05;

/// The largest grid [`GridSdf::build`] accepts (samples).
pub const MAX_GRID_SAMPLES: usize = 64 * 1024 * 1024;

/// Why a grid cannot be built.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum GridError {
    /// The spacing is not a positive finite number or the region is empty.
    #[error("invalid grid: spacing {spacing_nu} nu over region {region:?}")]
    Invalid {
        /// The requested spacing.
        spacing_nu: f32,
        /// The requested region.
        region: [f32; 6],
    },
    /// The grid would exceed [`MAX_GRID_SAMPLES`].
    #[error("grid of {samples} samples exceeds the limit of {MAX_GRID_SAMPLES}")]
    TooLarge {
        /// How many samples it would have.
        samples: usize,
    },
}

/// Signed distance sampled on a regular grid (scene frame, nu).
#[derive(Clone, Debug, PartialEq)]
pub struct GridSdf {
    /// Position of sample `[0, 0, 0]`.
    origin: Point,
    /// Distance between neighbouring samples (nu).
    spacing_nu: f32,
    /// Samples per axis (each at least 2).
    dims: [usize; 3],
    /// Sample values, `x` fastest then `y` then `z`.
    values: Vec<f32>,
}

impl GridSdf {
    /// The grid SDF of a scene: `sdf` sampled at `spacing_nu` over its flyable volume
    /// `flyable` grown by [`SCENE_GRID_MARGIN_NU`] — the one grid the optimizer, the
    /// training losses and the network's context all read.
    pub fn for_scene(sdf: &ExactSdf, flyable: &Bounds, spacing_nu: f32) -> Result<Self, GridError> {
        Self::build(sdf, &flyable.grown(SCENE_GRID_MARGIN_NU), spacing_nu)
    }

    /// Samples `sdf` on a grid of spacing `spacing_nu` covering `region` (the grid ends
    /// on or just past `region.max`), in parallel.
    ///
    /// Performance: one exact query per sample; a 2×2×1 nu region at 1/64 nu is ~1.1 M
    /// samples.
    pub fn build(sdf: &ExactSdf, region: &Bounds, spacing_nu: f32) -> Result<Self, GridError> {
        if !(spacing_nu.is_finite() && spacing_nu > 0.0 && region.is_non_empty()) {
            return Err(GridError::Invalid { spacing_nu, region: region.to_array() });
        }
        let size = region.size();
        let mut dims = [0usize; 3];
        for i in 0..3 {
            let cells = (size[i] / spacing_nu).ceil();
            if !cells.is_finite() || cells > MAX_GRID_SAMPLES as f32 {
                return Err(GridError::TooLarge { samples: usize::MAX });
            }
            dims[i] = cells as usize + 1;
        }
        let samples = dims.iter().try_fold(1usize, |acc, &d| acc.checked_mul(d)).unwrap_or(usize::MAX);
        if samples > MAX_GRID_SAMPLES {
            return Err(GridError::TooLarge { samples });
        }
        let origin = region.min;
        let plane = dims[0] * dims[1];
        let mut values = vec![0.0f32; samples];
        values.par_chunks_mut(dims[0]).enumerate().for_each(|(row, out)| {
            let (j, k) = (row % dims[1], row / dims[1]);
            for (i, v) in out.iter_mut().enumerate() {
                let p = origin + Vector::new(i as f32, j as f32, k as f32) * spacing_nu;
                *v = sdf.distance(&p);
            }
        });
        debug_assert_eq!(values.len(), plane * dims[2]);
        Ok(Self { origin, spacing_nu, dims, values })
    }

    /// Distance between neighbouring samples (nu).
    pub fn spacing_nu(&self) -> f32 {
        self.spacing_nu
    }

    /// Samples per axis.
    pub fn dims(&self) -> [usize; 3] {
        self.dims
    }

    /// The box the samples span.
    pub fn region(&self) -> Bounds {
        let far = Vector::new((self.dims[0] - 1) as f32, (self.dims[1] - 1) as f32, (self.dims[2] - 1) as f32)
            * self.spacing_nu;
        Bounds::new(self.origin, self.origin + far)
    }

    /// The sample values, `x` fastest then `y` then `z`, starting at [`Self::region`]'s `min`.
    pub fn samples(&self) -> &[f32] {
        &self.values
    }

    /// The guaranteed bound `(√3 / 2) h` on `|grid - exact|` inside the region (nu).
    pub fn error_bound_nu(&self) -> f32 {
        0.5 * 3.0f32.sqrt() * self.spacing_nu
    }

    /// The cell of `p` clamped into the region: its lower corner, the position inside it
    /// (`[0, 1]` per axis), and the clamped point.
    fn locate(&self, p: &Point) -> ([usize; 3], [f32; 3], Point) {
        let region = self.region();
        let mut q = *p;
        for a in 0..3 {
            q[a] = q[a].clamp(region.min[a], region.max[a]);
        }
        let mut cell = [0usize; 3];
        let mut u = [0f32; 3];
        for a in 0..3 {
            let s = (q[a] - self.origin[a]) / self.spacing_nu;
            // `as` truncates towards zero and saturates (NaN and below zero give 0): the
            // floor of the clamped coordinate, without a call to `floorf`.
            let c = (s as usize).min(self.dims[a] - 2);
            cell[a] = c;
            u[a] = (s - c as f32).clamp(0.0, 1.0);
        }
        (cell, u, q)
    }

    /// The eight samples at the corners of the cell at `cell`, `[di][dj][dk]`, read once.
    fn corners(&self, cell: [usize; 3]) -> [[[f32; 2]; 2]; 2] {
        let [i, j, k] = cell;
        let row = |dj: usize, dk: usize| {
            let at = i + self.dims[0] * (j + dj + self.dims[1] * (k + dk));
            [self.values[at], self.values[at + 1]]
        };
        let (r00, r10, r01, r11) = (row(0, 0), row(1, 0), row(0, 1), row(1, 1));
        let x = |di: usize| [[r00[di], r01[di]], [r10[di], r11[di]]];
        [x(0), x(1)]
    }

    /// The interpolant's two `x` faces (bilinear in `y, z`) of a cell with samples `c`
    /// ([`Self::corners`]), at `u`.
    fn faces(c: &[[[f32; 2]; 2]; 2], u: [f32; 3]) -> (f32, f32) {
        let face = |di: usize| {
            let y0 = lerp(c[di][0][0], c[di][1][0], u[1]);
            let y1 = lerp(c[di][0][1], c[di][1][1], u[1]);
            lerp(y0, y1, u[2])
        };
        (face(0), face(1))
    }

    /// Interpolated signed distance at `p` (nu). Outside the region the value at the
    /// nearest point of the region plus the distance to it (still 1-Lipschitz).
    pub fn distance(&self, p: &Point) -> f32 {
        let (cell, u, q) = self.locate(p);
        let (f0, f1) = Self::faces(&self.corners(cell), u);
        lerp(f0, f1, u[0]) + (p - q).norm()
    }

    /// Interpolated signed distance at `p` (nu) and its gradient (dimensionless), the
    /// exact derivative of the interpolant (and of the extension outside the region).
    pub fn distance_and_gradient(&self, p: &Point) -> (f32, Vector) {
        let (cell, u, q) = self.locate(p);
        let cs = self.corners(cell);
        let c = |di: usize, dj: usize, dk: usize| cs[di][dj][dk];
        // The two x faces, then along x; likewise for the gradient.
        let (f0, f1) = Self::faces(&cs, u);
        let value = lerp(f0, f1, u[0]);
        let dx = (f1 - f0) / self.spacing_nu;
        let dy = {
            let at = |dj: usize| {
                let z0 = lerp(c(0, dj, 0), c(1, dj, 0), u[0]);
                let z1 = lerp(c(0, dj, 1), c(1, dj, 1), u[0]);
                lerp(z0, z1, u[2])
            };
            (at(1) - at(0)) / self.spacing_nu
        };
        let dz = {
            let at = |dk: usize| {
                let y0 = lerp(c(0, 0, dk), c(1, 0, dk), u[0]);
                let y1 = lerp(c(0, 1, dk), c(1, 1, dk), u[0]);
                lerp(y0, y1, u[1])
            };
            (at(1) - at(0)) / self.spacing_nu
        };
        let mut gradient = Vector::new(dx, dy, dz);
        let outside = p - q;
        let out_dist = outside.norm();
        if out_dist > 0.0 {
            for a in 0..3 {
                if outside[a] != 0.0 {
                    gradient[a] = outside[a] / out_dist;
                }
            }
        }
        (value + out_dist, gradient)
    }
}

fn lerp(a: f32, b: f32, t: f32) -> f32 {
    a + (b - a) * t
}
