//! The Neural Trajectory Model's networks (paper §III-B), in one file.
//!
//! Both variants map `N` input trajectories (straight lines for planning, given
//! trajectories for coordination) of `W = T + 1` waypoints to `N` trajectories with the
//! same endpoints and times: the network predicts displacements of the interior waypoints.
//!
//! - [`Variant::AgentToken`] (ours, designed for cost): one token per agent — for each
//!   waypoint the sinusoidal embedding of its position followed by its context values (see
//!   [`context`]), concatenated over the whole input trajectory (waypoint order is the
//!   positional code) and projected to `d` — so attention across agents costs `N²` not
//!   `(N·W)²`; the head decodes each waypoint's displacement from its agent's token, the
//!   waypoint's own features and context, and the sinusoidal code of its index.
//! - [`Variant::FullAttention`] (paper-faithful): one token per waypoint — the sinusoidal
//!   embedding of its 4D coordinate (followed by its context values if the configuration
//!   asks for any; the paper-faithful default asks for none) plus a learned positional
//!   embedding of its index — with full attention over all `N · W` tokens and a per-token
//!   head.
//!
//! Padded agents are masked out of attention (keys) and ignored by the caller.

use candle_core::{D, DType, Module, Result, Tensor};
use candle_nn::{Linear, VarBuilder, linear};
use serde::{Deserialize, Serialize};

/// Which network.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Variant {
    /// One token per agent, attention across agents.
    AgentToken,
    /// One token per waypoint, full attention (the paper's).
    FullAttention,
}

/// Hyperparameters, stored beside the weights.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelConfig {
    /// The network.
    pub variant: Variant,
    /// Width of the tokens.
    pub d_model: usize,
    /// Transformer blocks.
    pub layers: usize,
    /// Attention heads.
    pub heads: usize,
    /// Hidden width of the feed-forward layers, as a multiple of `d_model`.
    pub ff_mult: usize,
    /// Sinusoidal frequencies per coordinate (`sin, cos (2^k π x)`, `k < F`).
    pub fourier_freqs: usize,
    /// Waypoints per trajectory (`T + 1`).
    pub waypoints: usize,
    /// Duration of the trajectories (s), to normalize time for the 4D embedding.
    pub duration_s: f32,
    /// Scale of the predicted displacements (nu).
    pub output_scale_nu: f32,
    /// Whether each waypoint's embedding also carries the scene's signed distance around
    /// it (see [`sdf_context`]).
    pub sdf_context: bool,
    /// The stencil steps of the context (nu): the SDF at the waypoint and at ±step along
    /// each axis, for every step. (Absent in older files: one step of 0.04 nu.)
    #[serde(default = "default_context_steps")]
    pub context_steps_nu: Vec<f32>,
    /// Whether the context also carries the SDF at the midpoint of each waypoint's
    /// segment to the next (what a segment crossing a thin obstacle meets between
    /// waypoints; the last waypoint, which has no next, gets its own SDF). (Absent in
    /// older files: no.)
    #[serde(default)]
    pub midpoint_context: bool,
    /// Whether each waypoint's context also describes the other agents' inputs at the same
    /// waypoint index (see [`neighbor_context`]). (Absent in older files: no.)
    #[serde(default)]
    pub neighbor_context: bool,
    /// Agent-token variant: the hidden width of the per-waypoint head, as a multiple of
    /// `d_model`. (Absent in older files: 2.)
    #[serde(default = "two")]
    pub head_mult: usize,
}

fn two() -> usize {
    2
}

fn default_context_steps() -> Vec<f32> {
    vec![0.04]
}

/// The SDF values of the context (stencil and midpoints) are `sdf / CONTEXT_SCALE_NU`,
/// clamped to ±1; [`neighbor_context`] has its own scales.
const CONTEXT_SCALE_NU: f32 = 0.1;

/// The length scales of [`neighbor_context`] (nu): near (about the inter-agent safety
/// distance) and far.
pub const NEIGHBOR_SCALES_NU: [f32; 2] = [0.06, 0.2];

/// Values per waypoint of [`neighbor_context`].
const NEIGHBOR_WIDTH: usize = 4 * NEIGHBOR_SCALES_NU.len() + 4;

/// The other agents around each waypoint, the inter-agent counterpart of [`sdf_context`]:
/// for agent `i` at waypoint index `j` and the other valid agents `k` of its fleet at the
/// same index (the same time on a shared time grid), with `r = p_kj - p_ij`:
/// for each scale `σ` of [`NEIGHBOR_SCALES_NU`], with `g_k = exp(-|r|² / 2σ²)`,
/// `tanh(Σ g_k)` and `tanh(Σ g_k r / σ)` (how crowded, and where the crowd is); then the
/// nearest one's `r / 0.2` clamped to ±1 and `min(|r| / 0.2, 1)` (1 and zeros when alone),
/// 0.2 nu being the far scale. Agents farther than three far scales (0.6 nu) are left out
/// of the sums (every `g_k` there is below 0.012) but not of the nearest.
///
/// `positions`: `[B, N, W, 3]` flat (nu); `valid`: `[B, N]` flat, 1 for real agents.
/// Returns `[B, N, W, NEIGHBOR_WIDTH]` flat; padded agents get the values of a lone one.
pub fn neighbor_context(positions: &[f32], agents: usize, waypoints: usize, valid: &[f32]) -> Vec<f32> {
    let fleets = valid.len() / agents.max(1);
    let far = NEIGHBOR_SCALES_NU[NEIGHBOR_SCALES_NU.len() - 1];
    let cutoff_sq = (3.0 * far) * (3.0 * far); // g < 0.012 beyond, for every scale
    let mut out = vec![0.0f32; fleets * agents * waypoints * NEIGHBOR_WIDTH];
    let at = |b: usize, a: usize, j: usize| {
        let o = ((b * agents + a) * waypoints + j) * 3;
        [positions[o], positions[o + 1], positions[o + 2]]
    };
    let tail = 4 * NEIGHBOR_SCALES_NU.len();
    let mut sums = vec![[[0.0f32; 4]; NEIGHBOR_SCALES_NU.len()]; agents];
    let mut nearest = vec![(f32::INFINITY, [0.0f32; 3]); agents];
    for b in 0..fleets {
        let live: Vec<usize> = (0..agents).filter(|&k| valid[b * agents + k] > 0.5).collect();
        for j in 0..waypoints {
            sums.iter_mut().for_each(|s| *s = [[0.0; 4]; NEIGHBOR_SCALES_NU.len()]);
            nearest.iter_mut().for_each(|n| *n = (f32::INFINITY, [0.0; 3]));
            // Each pair once: r_ki = -r_ik, the weights are symmetric.
            for (x, &i) in live.iter().enumerate() {
                let p = at(b, i, j);
                for &k in &live[x + 1..] {
                    let q = at(b, k, j);
                    let r = [q[0] - p[0], q[1] - p[1], q[2] - p[2]];
                    let d_sq = r[0] * r[0] + r[1] * r[1] + r[2] * r[2];
                    if d_sq < nearest[i].0 {
                        nearest[i] = (d_sq, r);
                    }
                    if d_sq < nearest[k].0 {
                        nearest[k] = (d_sq, [-r[0], -r[1], -r[2]]);
                    }
                    if d_sq > cutoff_sq {
                        continue;
                    }
                    for (s, sigma) in NEIGHBOR_SCALES_NU.iter().enumerate() {
                        let g = (-d_sq / (2.0 * sigma * sigma)).exp();
                        sums[i][s][0] += g;
                        sums[k][s][0] += g;
                        for c in 0..3 {
                            sums[i][s][c + 1] += g * r[c] / sigma;
                            sums[k][s][c + 1] -= g * r[c] / sigma;
                        }
                    }
                }
            }
            for i in 0..agents {
                let o = ((b * agents + i) * waypoints + j) * NEIGHBOR_WIDTH;
                let cell = &mut out[o..o + NEIGHBOR_WIDTH];
                for (s, sum) in sums[i].iter().enumerate() {
                    for c in 0..4 {
                        cell[4 * s + c] = sum[c].tanh();
                    }
                }
                let (d_sq, r) = nearest[i];
                for c in 0..3 {
                    cell[tail + c] = (r[c] / far).clamp(-1.0, 1.0);
                }
                cell[tail + 3] = (d_sq.sqrt() / far).min(1.0);
            }
        }
    }
    out
}

/// The whole per-waypoint context a network of `cfg` reads (`[B, N, W, C]` flat, `C =`
/// [`ModelConfig::context_width`]), or `None` for a network without context: the one
/// place training, inference and the benchmarks build it.
///
/// Per waypoint, in this order and each only if `cfg` asks for it: the SDF stencil of
/// [`sdf_context`] at the waypoint (`1 + 6 · context_steps_nu.len()` values), the SDF at
/// the midpoint of its segment to the next waypoint (1 value; the last waypoint's own),
/// and the other agents around it from [`neighbor_context`] (4 values per scale of
/// [`NEIGHBOR_SCALES_NU`] and 4 for the nearest).
///
/// `positions`: `[B, N, W, 3]` flat (nu); `valid`: `[B, N]` flat, 1 for real agents;
/// `agents` is `N`.
pub fn context(
    cfg: &ModelConfig,
    grid: &ntm_common::grid_sdf::GridSdf,
    positions: &[f32],
    agents: usize,
    valid: &[f32],
) -> Option<Vec<f32>> {
    let width = cfg.context_width();
    if width == 0 {
        return None;
    }
    let w = cfg.waypoints;
    let mut parts: Vec<(Vec<f32>, usize)> = Vec::new();
    if cfg.sdf_context {
        parts.push((sdf_context(grid, positions, &cfg.context_steps_nu), 1 + 6 * cfg.context_steps_nu.len()));
    }
    if cfg.midpoint_context {
        let mids: Vec<f32> = positions
            .chunks_exact(3 * w)
            .flat_map(|t| {
                (0..w).flat_map(move |j| {
                    let k = (j + 1).min(w - 1);
                    (0..3).map(move |c| 0.5 * (t[3 * j + c] + t[3 * k + c]))
                })
            })
            .collect();
        parts.push((sdf_context(grid, &mids, &[]), 1));
    }
    if cfg.neighbor_context {
        parts.push((neighbor_context(positions, agents, w, valid), NEIGHBOR_WIDTH));
    }
    let rows = positions.len() / 3;
    let mut out = Vec::with_capacity(rows * width);
    for r in 0..rows {
        for (values, each) in &parts {
            out.extend_from_slice(&values[r * each..(r + 1) * each]);
        }
    }
    Some(out)
}

/// The scene context of waypoints: for each `[x, y, z]` of `positions` (flat, nu), the
/// scaled SDF at the point and at `±step` along x, y and z for every step of `steps_nu`
/// (`1 + 6 · steps` values). This is the "perception embedding" the paper leaves to future
/// work, in its simplest form: it lets the network see where a proposal meets an obstacle
/// instead of memorizing the scene from trajectories alone.
pub fn sdf_context(grid: &ntm_common::grid_sdf::GridSdf, positions: &[f32], steps_nu: &[f32]) -> Vec<f32> {
    let mut offsets = vec![[0.0f32; 3]];
    for &h in steps_nu {
        for axis in 0..3 {
            for sign in [1.0, -1.0] {
                let mut o = [0.0; 3];
                o[axis] = sign * h;
                offsets.push(o);
            }
        }
    }
    let mut out = Vec::with_capacity(positions.len() / 3 * offsets.len());
    for p in positions.chunks_exact(3) {
        for o in &offsets {
            let q = ntm_common::Point::new(p[0] + o[0], p[1] + o[1], p[2] + o[2]);
            out.push((grid.distance(&q) / CONTEXT_SCALE_NU).clamp(-1.0, 1.0));
        }
    }
    out
}

impl ModelConfig {
    /// The default of ours: d = 96, 3 blocks, 4 heads.
    pub fn agent_token(waypoints: usize, duration_s: f32) -> Self {
        Self {
            variant: Variant::AgentToken,
            d_model: 96,
            layers: 3,
            heads: 4,
            ff_mult: 2,
            fourier_freqs: 6,
            waypoints,
            duration_s,
            output_scale_nu: 0.1,
            sdf_context: true,
            context_steps_nu: vec![0.04, 0.12],
            midpoint_context: true,
            neighbor_context: true,
            head_mult: 1,
        }
    }

    /// The paper-faithful variant: d = 128, 4 blocks, 8 heads, full attention.
    pub fn full_attention(waypoints: usize, duration_s: f32) -> Self {
        Self {
            variant: Variant::FullAttention,
            d_model: 128,
            layers: 4,
            heads: 8,
            sdf_context: false,
            midpoint_context: false,
            neighbor_context: false,
            ..Self::agent_token(waypoints, duration_s)
        }
    }

    /// Features of one coordinate after the sinusoidal embedding.
    fn per_coordinate(&self) -> usize {
        1 + 2 * self.fourier_freqs
    }

    /// Context values per waypoint the network expects (0 without context).
    pub fn context_width(&self) -> usize {
        let sdf = if self.sdf_context { 1 + 6 * self.context_steps_nu.len() } else { 0 };
        sdf + usize::from(self.midpoint_context) + if self.neighbor_context { NEIGHBOR_WIDTH } else { 0 }
    }
}

/// `[x, sin(2^k π x), cos(2^k π x)]` for `k < F`, on the last axis.
fn fourier(x: &Tensor, freqs: usize) -> Result<Tensor> {
    let dev = x.device();
    let f: Vec<f32> = (0..freqs).map(|k| std::f32::consts::PI * (1u32 << k) as f32).collect();
    let f = Tensor::from_vec(f, freqs, dev)?;
    let scaled = x.unsqueeze(D::Minus1)?.broadcast_mul(&f)?;
    let mut shape = x.dims().to_vec();
    let last = shape.len() - 1;
    shape[last] *= 2 * freqs;
    let sc = Tensor::cat(&[scaled.sin()?, scaled.cos()?], D::Minus1)?.reshape(shape)?;
    Tensor::cat(&[x.clone(), sc], D::Minus1)
}

/// Layer normalization from differentiable primitives: candle's fused `LayerNorm` has no
/// backward pass, which would silently cut every layer below it out of training.
struct LayerNorm {
    weight: Tensor,
    bias: Tensor,
}

fn layer_norm(d: usize, vb: VarBuilder) -> Result<LayerNorm> {
    Ok(LayerNorm { weight: vb.get(d, "weight")?, bias: vb.get(d, "bias")? })
}

impl LayerNorm {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let centred = x.broadcast_sub(&x.mean_keepdim(D::Minus1)?)?;
        let var = centred.sqr()?.mean_keepdim(D::Minus1)?;
        centred.broadcast_div(&(var + 1e-5)?.sqrt()?)?.broadcast_mul(&self.weight)?.broadcast_add(&self.bias)
    }
}

struct Block {
    ln1: LayerNorm,
    qkv: Linear,
    out: Linear,
    ln2: LayerNorm,
    ff1: Linear,
    ff2: Linear,
    heads: usize,
}

impl Block {
    fn new(cfg: &ModelConfig, vb: VarBuilder) -> Result<Self> {
        let d = cfg.d_model;
        Ok(Self {
            ln1: layer_norm(d, vb.pp("ln1"))?,
            qkv: linear(d, 3 * d, vb.pp("qkv"))?,
            out: linear(d, d, vb.pp("out"))?,
            ln2: layer_norm(d, vb.pp("ln2"))?,
            ff1: linear(d, cfg.ff_mult * d, vb.pp("ff1"))?,
            ff2: linear(cfg.ff_mult * d, d, vb.pp("ff2"))?,
            heads: cfg.heads,
        })
    }

    /// `x`: `[B, L, d]`; `mask`: `[B, 1, 1, L]`, 0 for real tokens and -1e9 for padding.
    fn forward(&self, x: &Tensor, mask: &Tensor) -> Result<Tensor> {
        let (b, l, d) = x.dims3()?;
        let hd = d / self.heads;
        let qkv = self.qkv.forward(&self.ln1.forward(x)?)?.reshape((b, l, 3, self.heads, hd))?;
        let q = qkv.narrow(2, 0, 1)?.squeeze(2)?.transpose(1, 2)?.contiguous()?;
        let k = qkv.narrow(2, 1, 1)?.squeeze(2)?.transpose(1, 2)?.contiguous()?;
        let v = qkv.narrow(2, 2, 1)?.squeeze(2)?.transpose(1, 2)?.contiguous()?;
        let scores = (q.matmul(&k.t()?)? / (hd as f64).sqrt())?.broadcast_add(mask)?;
        // The composed softmax: its fused sibling is not differentiable.
        let att = candle_nn::ops::softmax(&scores, D::Minus1)?.matmul(&v)?;
        let att = att.transpose(1, 2)?.reshape((b, l, d))?;
        let x = (x + self.out.forward(&att)?)?;
        let h = self.ff2.forward(&self.ff1.forward(&self.ln2.forward(&x)?)?.gelu()?)?;
        x + h
    }
}

/// A Neural Trajectory Model network (either variant).
pub struct Network {
    cfg: ModelConfig,
    embed: Linear,
    pos: Option<Tensor>,
    blocks: Vec<Block>,
    ln_f: LayerNorm,
    head: Linear,
    /// Agent-token variant: the hidden layer of the per-waypoint head.
    head_hidden: Option<Linear>,
}

impl std::fmt::Debug for Network {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Network").field("cfg", &self.cfg).finish_non_exhaustive()
    }
}

impl Network {
    /// Builds the network; `vb.pp(...)` paths are the checkpoint keys.
    pub fn new(cfg: &ModelConfig, vb: VarBuilder) -> Result<Self> {
        let d = cfg.d_model;
        let w = cfg.waypoints;
        let per_waypoint = 3 * cfg.per_coordinate() + cfg.context_width();
        let (embed_in, head_in, pos, head_hidden) = match cfg.variant {
            Variant::AgentToken => (
                w * per_waypoint,
                cfg.head_mult * d,
                None,
                Some(linear(d + per_waypoint + 2 * cfg.fourier_freqs, cfg.head_mult * d, vb.pp("head_hidden"))?),
            ),
            Variant::FullAttention => {
                (4 * cfg.per_coordinate() + cfg.context_width(), d, Some(vb.get((w, d), "pos")?), None)
            }
        };
        Ok(Self {
            cfg: cfg.clone(),
            embed: linear(embed_in, d, vb.pp("embed"))?,
            pos,
            blocks: (0..cfg.layers).map(|i| Block::new(cfg, vb.pp(format!("block{i}")))).collect::<Result<_>>()?,
            ln_f: layer_norm(d, vb.pp("ln_f"))?,
            head: linear(head_in, 3, vb.pp("head"))?,
            head_hidden,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &ModelConfig {
        &self.cfg
    }

    /// `x`: `[B, N, W, 3]` input positions (nu); `context`: `[B, N, W, C]` from
    /// [`context`] when the configuration asks for one; `valid`: `[B, N]` 1 for real
    /// agents, 0 for padding. Returns `[B, N, W, 3]`: the same endpoints, displaced interior
    /// waypoints.
    pub fn forward(&self, x: &Tensor, context: Option<&Tensor>, valid: &Tensor) -> Result<Tensor> {
        let (b, n, w, _) = x.dims4()?;
        let cfg = &self.cfg;
        let d = cfg.d_model;
        let dev = x.device();
        let key_mask = ((valid.to_dtype(DType::F32)? - 1.0)? * 1e9)?; // 0 valid, -1e9 padding
        let with_context = |features: Tensor| -> Result<Tensor> {
            match (cfg.context_width() > 0, context) {
                (true, Some(c)) => Tensor::cat(&[features, c.clone()], D::Minus1),
                (true, None) => Err(candle_core::Error::Msg("this model needs the context of its inputs".into())),
                (false, _) => Ok(features),
            }
        };
        let delta = match cfg.variant {
            Variant::AgentToken => {
                let features = with_context(fourier(x, cfg.fourier_freqs)?)?;
                let tokens = self.embed.forward(&features.reshape((b, n, ()))?)?;
                let mask = key_mask.reshape((b, 1, 1, n))?;
                let h = self.run_blocks(tokens, &mask)?;
                // The head decodes each waypoint from its agent's token, its own features and
                // the sinusoidal code of its index: local corrections need local inputs.
                let t: Vec<f32> = (0..w).map(|j| j as f32 / (w - 1) as f32).collect();
                let t = fourier(&Tensor::from_vec(t, (w, 1), dev)?, cfg.fourier_freqs)?.narrow(
                    D::Minus1,
                    1,
                    2 * cfg.fourier_freqs,
                )?;
                let hidden = self.head_hidden.as_ref().ok_or_else(|| candle_core::Error::Msg("no head".into()))?;
                // The hidden layer reads [agent token, waypoint features, index code]; its
                // weight splits into those three column blocks, so the token's part is
                // computed once per agent and the index code's once per waypoint, then
                // broadcast (the same sums as on the concatenation, at a third of the cost).
                let weight = hidden.weight();
                let f_width = features.dim(D::Minus1)?;
                let part =
                    |x: &Tensor, from: usize, width: usize| x.broadcast_matmul(&weight.narrow(1, from, width)?.t()?);
                let from_token = part(&h, 0, d)?.reshape((b, n, 1, cfg.head_mult * d))?;
                let from_features = part(&features.contiguous()?, d, f_width)?;
                let from_index = part(&t, d + f_width, 2 * cfg.fourier_freqs)?.reshape((1, 1, w, cfg.head_mult * d))?;
                let mut pre = from_features.broadcast_add(&from_token)?.broadcast_add(&from_index)?;
                if let Some(bias) = hidden.bias() {
                    pre = pre.broadcast_add(bias)?;
                }
                self.head.forward(&pre.gelu()?)?.narrow(2, 1, w - 2)?
            }
            Variant::FullAttention => {
                let t: Vec<f32> = (0..w).map(|j| j as f32 / (w - 1) as f32).collect();
                let t = Tensor::from_vec(t, (1, 1, w, 1), dev)?.broadcast_as((b, n, w, 1))?;
                let coords = Tensor::cat(&[t, x.clone()], D::Minus1)?;
                let pos = self.pos.as_ref().ok_or_else(|| candle_core::Error::Msg("no positional embedding".into()))?;
                let tokens = self
                    .embed
                    .forward(&with_context(fourier(&coords, cfg.fourier_freqs)?)?.contiguous()?)?
                    .broadcast_add(pos)?
                    .reshape((b, n * w, d))?;
                let mask = key_mask.unsqueeze(2)?.broadcast_as((b, n, w))?.reshape((b, 1, 1, n * w))?;
                let h = self.run_blocks(tokens, &mask)?;
                self.head.forward(&h)?.reshape((b, n, w, 3))?.narrow(2, 1, w - 2)?
            }
        };
        let delta = (delta * f64::from(cfg.output_scale_nu))?;
        let interior = (x.narrow(2, 1, w - 2)? + delta)?;
        Tensor::cat(&[x.narrow(2, 0, 1)?, interior, x.narrow(2, w - 1, 1)?], 2)
    }

    fn run_blocks(&self, mut h: Tensor, mask: &Tensor) -> Result<Tensor> {
        for block in &self.blocks {
            h = block.forward(&h, mask)?;
        }
        self.ln_f.forward(&h)
    }
}
