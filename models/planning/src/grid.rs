//! A 3D occupancy grid of the flyable volume, derived from the exact SDF with a safety
//! margin: the shared map of every search (A*, prioritized planning, ECBS).
//!
//! A cell is free when its centre lies in the flyable volume shrunk by the margin and
//! its signed distance exceeds the margin. With `margin = S + (√3/2) h`, the straight
//! segment between the centres of two free 26-neighbours stays at least `S` from
//! obstacles: every point of it is within `(√3/2) h` of one of the two centres and the
//! SDF is 1-Lipschitz.

use ntm_common::metrics::segment_collides;
use ntm_common::{Bounds, ExactSdf, Point, Vector};
use rayon::prelude::*;

/// A cell index: `x + nx * (y + ny * z)`.
pub type Cell = u32;

/// Why a grid cannot be made.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum GridBuildError {
    /// Resolution not positive and finite, or more than [`MAX_CELLS`] cells.
    #[error("invalid occupancy grid: cell size {cell_nu} nu over {size:?} nu")]
    Invalid {
        /// The requested cell size.
        cell_nu: f32,
        /// The volume's size.
        size: [f32; 3],
    },
}

/// The largest grid accepted (cells).
pub const MAX_CELLS: usize = 1 << 26;

/// Free/blocked cells over a box (scene frame, nu).
#[derive(Clone, Debug)]
pub struct OccupancyGrid {
    /// Corner of cell `[0, 0, 0]` (nu).
    origin: Point,
    /// Edge of a cell (nu).
    cell_nu: f32,
    /// Cells per axis.
    dims: [u32; 3],
    /// One flag per cell, indexed like [`Cell`].
    free: Vec<bool>,
}

/// The 26 neighbour offsets and their lengths in cells.
fn offsets() -> &'static [([i32; 3], f32); 26] {
    static OFFSETS: std::sync::OnceLock<[([i32; 3], f32); 26]> = std::sync::OnceLock::new();
    OFFSETS.get_or_init(|| {
        let mut out = [([0; 3], 0.0); 26];
        let mut k = 0;
        for dz in -1..=1 {
            for dy in -1..=1 {
                for dx in -1..=1 {
                    if (dx, dy, dz) != (0, 0, 0) {
                        out[k] = ([dx, dy, dz], ((dx * dx + dy * dy + dz * dz) as f32).sqrt());
                        k += 1;
                    }
                }
            }
        }
        out
    })
}

impl OccupancyGrid {
    /// The margin that makes straight moves between free neighbours keep `safety_nu` (see the module doc).
    pub fn margin_for(safety_nu: f32, cell_nu: f32) -> f32 {
        safety_nu + 0.5 * 3.0f32.sqrt() * cell_nu
    }

    /// Cells of edge `cell_nu` tiling `bounds`, free where the SDF exceeds `margin_nu`
    /// (evaluated in parallel at cell centres).
    pub fn from_sdf(sdf: &ExactSdf, bounds: &Bounds, cell_nu: f32, margin_nu: f32) -> Result<Self, GridBuildError> {
        let size = bounds.size();
        let invalid = || GridBuildError::Invalid { cell_nu, size: [size.x, size.y, size.z] };
        if !(cell_nu.is_finite() && cell_nu > 0.0) {
            return Err(invalid());
        }
        let mut dims = [0u32; 3];
        for a in 0..3 {
            let n = (size[a] / cell_nu).floor();
            if !(1.0..=MAX_CELLS as f32).contains(&n) {
                return Err(invalid());
            }
            dims[a] = n as u32;
        }
        let cells = dims.iter().map(|&d| d as usize).product::<usize>();
        if cells > MAX_CELLS {
            return Err(invalid());
        }
        let mut grid = Self { origin: bounds.min, cell_nu, dims, free: vec![false; cells] };
        let inner = bounds.shrunk(margin_nu);
        let centres: Vec<Point> = (0..cells as u32).map(|c| grid.centre(c)).collect();
        grid.free = centres.par_iter().map(|p| inner.contains(p) && sdf.distance(p) > margin_nu).collect();
        Ok(grid)
    }

    /// A grid from explicit flags (`x` fastest), for tests and synthetic maps.
    pub fn from_cells(origin: Point, cell_nu: f32, dims: [u32; 3], free: Vec<bool>) -> Self {
        assert_eq!(free.len(), dims.iter().map(|&d| d as usize).product::<usize>(), "one flag per cell");
        Self { origin, cell_nu, dims, free }
    }

    /// Edge of a cell (nu).
    pub fn cell_nu(&self) -> f32 {
        self.cell_nu
    }

    /// Cells per axis.
    pub fn dims(&self) -> [u32; 3] {
        self.dims
    }

    /// Number of cells.
    pub fn len(&self) -> usize {
        self.free.len()
    }

    /// Whether the grid has no cells.
    pub fn is_empty(&self) -> bool {
        self.free.is_empty()
    }

    /// Whether `cell` is free.
    pub fn is_free(&self, cell: Cell) -> bool {
        self.free[cell as usize]
    }

    /// Integer coordinates of a cell.
    pub fn coords(&self, cell: Cell) -> [i32; 3] {
        let [nx, ny, _] = self.dims;
        [(cell % nx) as i32, ((cell / nx) % ny) as i32, (cell / (nx * ny)) as i32]
    }

    /// The cell at integer coordinates, if inside the grid.
    pub fn cell_at(&self, c: [i32; 3]) -> Option<Cell> {
        let inside = (0..3).all(|a| c[a] >= 0 && (c[a] as u32) < self.dims[a]);
        inside.then(|| c[0] as u32 + self.dims[0] * (c[1] as u32 + self.dims[1] * c[2] as u32))
    }

    /// Centre of a cell (nu).
    pub fn centre(&self, cell: Cell) -> Point {
        let c = self.coords(cell);
        self.origin + Vector::new(c[0] as f32 + 0.5, c[1] as f32 + 0.5, c[2] as f32 + 0.5) * self.cell_nu
    }

    /// The cell containing `p`, if inside the grid.
    pub fn cell_of(&self, p: &Point) -> Option<Cell> {
        let rel = (p - self.origin) / self.cell_nu;
        self.cell_at([rel.x.floor() as i32, rel.y.floor() as i32, rel.z.floor() as i32])
    }

    /// Free 26-neighbours of `cell` with the move length in cells.
    pub fn free_neighbours(&self, cell: Cell) -> impl Iterator<Item = (Cell, f32)> + '_ {
        let c = self.coords(cell);
        offsets().iter().filter_map(move |(d, len)| {
            let n = self.cell_at([c[0] + d[0], c[1] + d[1], c[2] + d[2]])?;
            self.is_free(n).then_some((n, *len))
        })
    }

    /// The free cell nearest to `p` (within two cells) from which the straight segment to
    /// `p` keeps `safety_nu` from obstacles: where a search enters and leaves the grid.
    pub fn entry_cell(&self, p: &Point, sdf: &ExactSdf, safety_nu: f32) -> Option<Cell> {
        let rel = (p - self.origin) / self.cell_nu;
        let base = [rel.x.floor() as i32, rel.y.floor() as i32, rel.z.floor() as i32];
        let mut candidates: Vec<(f32, Cell)> = Vec::new();
        for dz in -2..=2 {
            for dy in -2..=2 {
                for dx in -2..=2 {
                    if let Some(c) = self.cell_at([base[0] + dx, base[1] + dy, base[2] + dz])
                        && self.is_free(c)
                    {
                        candidates.push(((self.centre(c) - p).norm(), c));
                    }
                }
            }
        }
        candidates.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        candidates.into_iter().map(|(_, c)| c).find(|&c| !segment_collides(p, &self.centre(c), sdf, safety_nu))
    }
}
