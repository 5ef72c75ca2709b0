//! The grid SDF as a differentiable candle function of positions: trilinear
//! interpolation whose corner values are constants and whose weights carry the gradient
//! (the same interpolant as [`ntm_common::grid_sdf::GridSdf`]).

use candle_core::{D, DType, Device, Result, Tensor};
use ntm_common::grid_sdf::GridSdf;

/// A grid SDF on a candle device.
#[derive(Debug)]
pub struct SdfTensor {
    values: Tensor,
    origin: Tensor,
    spacing_nu: f64,
    dims: [usize; 3],
    upper: Tensor,
}

impl SdfTensor {
    /// Copies `grid` to `device`.
    pub fn new(grid: &GridSdf, device: &Device) -> Result<Self> {
        let dims = grid.dims();
        let region = grid.region();
        let h = grid.spacing_nu();
        let values = grid.samples().to_vec();
        let n = values.len();
        Ok(Self {
            values: Tensor::from_vec(values, n, device)?,
            origin: Tensor::from_vec(vec![region.min.x, region.min.y, region.min.z], 3, device)?,
            spacing_nu: f64::from(h),
            dims,
            // The last cell's lower corner on each axis, as a float (clamping bound).
            upper: Tensor::from_vec(dims.iter().map(|&d| (d - 2) as f32).collect::<Vec<_>>(), 3, device)?,
        })
    }

    /// Signed distance at `p` (`[..., 3]`, nu): `[...]`, differentiable in `p`.
    pub fn distance(&self, p: &Tensor) -> Result<Tensor> {
        let shape = p.dims()[..p.rank() - 1].to_vec();
        let p = p.reshape(((), 3))?;
        let s = (p.broadcast_sub(&self.origin)? / self.spacing_nu)?;
        let cell = s
            .detach()
            .floor()?
            .broadcast_maximum(&Tensor::zeros(3, DType::F32, p.device())?)?
            .broadcast_minimum(&self.upper)?;
        let u = (s - &cell)?.clamp(0f32, 1f32)?;
        let one_minus = (1.0 - &u)?;
        let (nx, ny) = (self.dims[0] as f64, self.dims[1] as f64);
        let base = {
            let cx = cell.narrow(D::Minus1, 0, 1)?;
            let cy = cell.narrow(D::Minus1, 1, 1)?;
            let cz = cell.narrow(D::Minus1, 2, 1)?;
            ((cx + (cy * nx)?)? + (cz * (nx * ny))?)?.squeeze(D::Minus1)?
        };
        let mut total: Option<Tensor> = None;
        for dz in 0..2 {
            for dy in 0..2 {
                for dx in 0..2 {
                    let offset = dx as f64 + nx * (dy as f64 + ny * dz as f64);
                    let idx = (&base + offset)?.to_dtype(DType::U32)?;
                    let corner = self.values.index_select(&idx, 0)?;
                    let pick = |axis: usize, hi: bool| -> Result<Tensor> {
                        if hi {
                            u.narrow(D::Minus1, axis, 1)?.squeeze(D::Minus1)
                        } else {
                            one_minus.narrow(D::Minus1, axis, 1)?.squeeze(D::Minus1)
                        }
                    };
                    let w = ((pick(0, dx == 1)? * pick(1, dy == 1)?)? * pick(2, dz == 1)?)?;
                    let term = (w * corner)?;
                    total = Some(match total {
                        None => term,
                        Some(t) => (t + term)?,
                    });
                }
            }
        }
        total.ok_or_else(|| candle_core::Error::Msg("empty".into()))?.reshape(shape)
    }
}
