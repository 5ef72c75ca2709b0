//! Training (paper §III-C): `loss = λ1 l_gt + λ2 (l_sdist + l_bounds) + λ3 l_inter + λ4 l_dist`
//! with AdamW, linear warm-up and cosine decay, validation each `val_every` epochs
//! (continuous ECR / ICR / TD of the raw outputs on the val split), checkpoints with their
//! optimizer state (resumable), deterministic by seed.
//!
//! - `l_gt` (eq. 3): L1 between predicted and ground-truth waypoints.
//! - `l_sdist` (eq. 4): `max(0, S + m - sdf(p))` at waypoints and at
//!   `env_samples_per_segment` evenly spaced points inside every segment, with the
//!   differentiable grid SDF; `l_bounds` the same hinge on the flyable volume's faces.
//! - `l_inter` (eq. 5): `max(0, D + m - |p_i(t) - p_k(t)|)` for simultaneous waypoints
//!   (and segment midpoints, with `inter_midpoints`).
//! - `l_dist` (eq. 6): `max(0, d - d̂)`, the predicted length's excess over the ground
//!   truth's (the paper's "better than the ground truth" read as a penalty on detours).
//! - `l_kin` (not the paper's; only with `lambda_kin > 0`, added with that weight):
//!   `max(0, |p_{k+1} - 2 p_k + p_{k-1}| - smooth_bound_nu)²` at every interior waypoint,
//!   the zig-zags a flier with an acceleration limit cannot follow (`ntm_common::kinematics`).
//!
//! Inputs (`InputKind`) are the straight lines of eq. (2); for a share of the batches
//! the ground truth displaced by smooth random offsets (zero at the endpoints); and for
//! another (`coordination_share`) what a coordinator feeds the network, drawn per agent:
//! its line, its independent A* path, its ground truth departing late, or its ground truth
//! as it is. So the same model also de-conflicts given trajectories (coordination mode).
//! Agents are dropped at random (masked) so that one model serves 1 to `N` agents.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::{D, DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use ntm_common::metrics::{CheckMode, Thresholds, evaluate};
use ntm_common::{Bounds, ExactSdf, Fleet, Trajectory};
use rand::{Rng, SeedableRng, seq::SliceRandom};
use rand_chacha::ChaCha8Rng;

use ntm_common::grid_sdf::GridSdf;
use ntm_network::checkpoint::{read_meta, write_checkpoint, write_tensors};
use ntm_network::model::{ModelConfig, Network};
use ntm_network::sdf_tensor::SdfTensor;
use ntm_network::{CheckpointMeta, EpochLog, NtmError, Quality, TrainConfig};

use crate::dataset::{Instance, Split};

/// AdamW whose moments can be saved (candle's keeps them private).
struct AdamW {
    vars: Vec<(String, Var)>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    step: usize,
    weight_decay: f64,
}

impl AdamW {
    fn new(varmap: &VarMap, weight_decay: f64) -> candle_core::Result<Self> {
        let data = varmap.data().lock().map_err(|_| candle_core::Error::Msg("poisoned var map".into()))?;
        let mut vars: Vec<(String, Var)> = data.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        let m = vars.iter().map(|(_, v)| v.zeros_like()).collect::<candle_core::Result<_>>()?;
        let v = vars.iter().map(|(_, v)| v.zeros_like()).collect::<candle_core::Result<_>>()?;
        Ok(Self { vars, m, v, step: 0, weight_decay })
    }

    fn step(&mut self, grads: &candle_core::backprop::GradStore, lr: f64) -> candle_core::Result<()> {
        let (b1, b2, eps) = (0.9f64, 0.999f64, 1e-8f64);
        self.step += 1;
        let (c1, c2) = (1.0 - b1.powi(self.step as i32), 1.0 - b2.powi(self.step as i32));
        for (i, (_, var)) in self.vars.iter().enumerate() {
            let Some(g) = grads.get(var) else { continue };
            self.m[i] = ((&self.m[i] * b1)? + (g * (1.0 - b1))?)?;
            self.v[i] = ((&self.v[i] * b2)? + (g.sqr()? * (1.0 - b2))?)?;
            let update = ((&self.m[i] / c1)? / ((&self.v[i] / c2)?.sqrt()? + eps)?)?;
            let decayed = (var.as_tensor() * (1.0 - lr * self.weight_decay))?;
            var.set(&(decayed - (update * lr)?)?)?;
        }
        Ok(())
    }

    fn state(&self) -> Vec<(String, Tensor)> {
        let mut out = Vec::new();
        for (i, (name, _)) in self.vars.iter().enumerate() {
            out.push((format!("adam.m.{name}"), self.m[i].clone()));
            out.push((format!("adam.v.{name}"), self.v[i].clone()));
        }
        out
    }

    fn load_state(&mut self, tensors: &std::collections::HashMap<String, Tensor>, step: usize) -> Result<(), NtmError> {
        for (i, (name, _)) in self.vars.iter().enumerate() {
            let get = |k: String| {
                tensors.get(&k).cloned().ok_or_else(|| NtmError::Checkpoint(format!("optimizer state lacks {k}")))
            };
            self.m[i] = get(format!("adam.m.{name}"))?;
            self.v[i] = get(format!("adam.v.{name}"))?;
        }
        self.step = step;
        Ok(())
    }
}

/// What training needs of the scene.
#[derive(Debug)]
pub struct TrainWorld<'a> {
    /// Exact SDF, for validation.
    pub exact: &'a ExactSdf,
    /// Grid SDF, for the inputs' context.
    pub grid: &'a GridSdf,
    /// Differentiable grid SDF, for the losses.
    pub sdf: &'a SdfTensor,
    /// The flyable volume.
    pub bounds: Bounds,
    /// The thresholds of the metrics.
    pub thresholds: Thresholds,
}

fn positions(rows: &[Vec<[f32; 4]>]) -> Vec<f32> {
    rows.iter().flat_map(|t| t.iter().flat_map(|r| [r[1], r[2], r[3]])).collect()
}

/// Smooth random offsets, zero at both ends: `Σ_k a_k sin(π k j / (W-1))`, k = 1..3.
fn perturb(rows: &[[f32; 4]], rng: &mut ChaCha8Rng) -> Vec<[f32; 4]> {
    let w = rows.len();
    let amps: Vec<[f32; 3]> = (0..3).map(|_| [0, 1, 2].map(|_| rng.gen_range(-0.06f32..0.06))).collect();
    rows.iter()
        .enumerate()
        .map(|(j, r)| {
            let mut out = *r;
            for (k, a) in amps.iter().enumerate() {
                let s = (std::f32::consts::PI * (k + 1) as f32 * j as f32 / (w - 1) as f32).sin();
                for c in 0..3 {
                    out[c + 1] += a[c] * s;
                }
            }
            out
        })
        .collect()
}

/// What a batch's inputs are (the targets are always the ground truth).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum InputKind {
    /// Every agent's straight line (eq. 2): planning mode.
    Lines,
    /// The ground truth displaced by smooth offsets ([`perturb`]).
    Perturbed,
    /// A coordinator's proposals, per agent ([`proposal`]).
    Coordination,
}

/// The latest departure of a delayed ground truth, as a share of the waypoints.
const MOST_DELAY_SHARE: f32 = 0.25;

/// One agent's input as a coordinator would propose it, one of four drawn uniformly: its
/// straight line `line`, its independent A* path `astar` (the line again where the dataset
/// has none), its ground truth `gt` departing 1 to a quarter of the waypoints late (hovering
/// at its start until then, then along the same path, faster, arriving on time: a plan made
/// for an earlier round, in a fleet whose other plans moved), or `gt` as it is. All three
/// are rows `[t_s, x, y, z]` on the same times.
fn proposal(line: &[[f32; 4]], astar: Option<&[[f32; 4]]>, gt: &[[f32; 4]], rng: &mut ChaCha8Rng) -> Vec<[f32; 4]> {
    match rng.gen_range(0..4) {
        0 => line.to_vec(),
        1 => astar.unwrap_or(line).to_vec(),
        2 => {
            let most = ((gt.len() as f32 * MOST_DELAY_SHARE) as usize).max(1);
            delayed(gt, rng.gen_range(1..=most))
        }
        _ => gt.to_vec(),
    }
}

/// `rows` departing `k` waypoints late: rows `0..=k` at the start, then the path of `rows`
/// re-timed (linearly in the waypoint index) to end at the last row. Times are kept.
fn delayed(rows: &[[f32; 4]], k: usize) -> Vec<[f32; 4]> {
    if rows.len() < 3 {
        return rows.to_vec(); // no waypoint between the ends to wait at
    }
    let last = rows.len() - 1;
    let k = k.min(last.saturating_sub(1));
    (0..rows.len())
        .map(|j| {
            let u = if j <= k { 0.0 } else { (j - k) as f32 * last as f32 / (last - k) as f32 };
            let (i, f) = ((u.floor() as usize).min(last), u.fract());
            let (a, b) = (rows[i], rows[(i + 1).min(last)]);
            [rows[j][0], a[1] + f * (b[1] - a[1]), a[2] + f * (b[2] - a[2]), a[3] + f * (b[3] - a[3])]
        })
        .collect()
}

struct Batch {
    input: Tensor,
    context: Option<Tensor>,
    gt: Tensor,
    valid: Tensor,
}

#[allow(clippy::too_many_arguments)] // a private helper of the loop
fn make_batch(
    instances: &[&Instance],
    cfg: &ModelConfig,
    grid: &GridSdf,
    kind: InputKind,
    dropout: f64,
    rng: &mut ChaCha8Rng,
    dev: &Device,
) -> Result<Batch, NtmError> {
    let (w, duration_s) = (cfg.waypoints, cfg.duration_s);
    let (b, n) = (instances.len(), instances[0].starts.len());
    let mut input = Vec::with_capacity(b * n * w * 3);
    let mut gt = Vec::with_capacity(b * n * w * 3);
    let mut valid = Vec::with_capacity(b * n);
    let lines = |inst: &Instance| -> Result<Vec<Vec<[f32; 4]>>, NtmError> {
        Ok(inst.lines(w - 1, duration_s)?.trajectories.iter().map(Trajectory::to_arrays).collect())
    };
    for inst in instances {
        let rows: Vec<Vec<[f32; 4]>> = match kind {
            InputKind::Lines => lines(inst)?,
            InputKind::Perturbed => inst.trajectories.iter().map(|t| perturb(t, rng)).collect(),
            InputKind::Coordination => {
                let astar = |a: usize| inst.proposals.as_ref().and_then(|p| p.get(a)).map(Vec::as_slice);
                let line = lines(inst)?;
                (0..n).map(|a| proposal(&line[a], astar(a), &inst.trajectories[a], rng)).collect()
            }
        };
        input.extend(positions(&rows));
        gt.extend(positions(&inst.trajectories));
        let keep: Vec<f32> = (0..n).map(|_| if rng.gen_bool(dropout) { 0.0 } else { 1.0 }).collect();
        let keep = if keep.iter().all(|&k| k == 0.0) {
            (0..n).map(|i| if i == 0 { 1.0 } else { 0.0 }).collect()
        } else {
            keep
        };
        valid.extend(keep);
    }
    let context = ntm_network::model::context(cfg, grid, &input, n, &valid)
        .map(|c| Tensor::from_vec(c, (b, n, w, cfg.context_width()), dev))
        .transpose()?;
    Ok(Batch {
        context,
        input: Tensor::from_vec(input, (b, n, w, 3), dev)?,
        gt: Tensor::from_vec(gt, (b, n, w, 3), dev)?,
        valid: Tensor::from_vec(valid, (b, n), dev)?,
    })
}

/// The training loss of one batch (see the module doc).
fn loss(net: &Network, batch: &Batch, world: &TrainWorld, cfg: &TrainConfig) -> candle_core::Result<Tensor> {
    let pred = net.forward(&batch.input, batch.context.as_ref(), &batch.valid)?;
    let (b, n, w, _) = pred.dims4()?;
    let dev = pred.device();
    let v4 = batch.valid.reshape((b, n, 1, 1))?;
    let agents = batch.valid.sum_all()?.to_scalar::<f32>()?.max(1.0) as f64;
    let l_gt = ((&pred - &batch.gt)?.abs()?.broadcast_mul(&v4)?.sum_all()? / (agents * (w * 3) as f64))?;
    // Environment at waypoints and inside segments, and the volume's faces.
    let (from, to) = (pred.narrow(2, 0, w - 1)?, pred.narrow(2, 1, w - 1)?);
    let inside = |a: f64| -> candle_core::Result<Tensor> { (&from * (1.0 - a))? + (&to * a)? };
    let k = cfg.env_samples_per_segment;
    let mut points = vec![pred.clone()];
    for s in 1..=k {
        points.push(inside(s as f64 / (k + 1) as f64)?);
    }
    let points = Tensor::cat(&points, 2)?;
    let target = f64::from(world.thresholds.safety_distance_nu + cfg.margin_nu);
    let sd = world.sdf.distance(&points)?;
    let v3 = batch.valid.reshape((b, n, 1))?;
    let l_env = ((target - sd)?.relu()?.broadcast_mul(&v3)?.sum_all()? / (agents * (w + k * (w - 1)) as f64))?;
    let s = f64::from(world.thresholds.safety_distance_nu);
    let lo = Tensor::from_vec(world.bounds.min.coords.iter().map(|x| x + s as f32).collect::<Vec<_>>(), 3, dev)?;
    let hi = Tensor::from_vec(world.bounds.max.coords.iter().map(|x| x - s as f32).collect::<Vec<_>>(), 3, dev)?;
    let out = (pred.broadcast_sub(&hi)?.relu()? + lo.broadcast_sub(&pred)?.relu()?)?;
    let l_bounds = (out.broadcast_mul(&v4)?.sum_all()? / (agents * w as f64))?;
    // Inter-agent, simultaneous waypoints (and midpoints).
    let at = if cfg.inter_midpoints { Tensor::cat(&[&pred, &inside(0.5)?], 2)? } else { pred.clone() };
    let samples = at.dim(2)?;
    let diff = at.unsqueeze(2)?.broadcast_sub(&at.unsqueeze(1)?)?;
    let dist = (diff.sqr()?.sum(D::Minus1)? + 1e-12)?.sqrt()?;
    let eye = Tensor::eye(n, DType::F32, dev)?;
    let pair = batch.valid.unsqueeze(2)?.broadcast_mul(&batch.valid.unsqueeze(1)?)?.broadcast_mul(&(1.0 - eye)?)?;
    let pairs = pair.sum_all()?.to_scalar::<f32>()?.max(1.0) as f64;
    let d_target = f64::from(world.thresholds.inter_distance_nu + cfg.margin_nu);
    let l_inter =
        ((d_target - dist)?.relu()?.broadcast_mul(&pair.unsqueeze(3)?)?.sum_all()? / (pairs * samples as f64))?;
    // Length over the ground truth's.
    let seg_len = |p: &Tensor| -> candle_core::Result<Tensor> {
        ((p.narrow(2, 1, w - 1)? - p.narrow(2, 0, w - 1)?)?.sqr()?.sum(D::Minus1)? + 1e-12)?.sqrt()?.sum(D::Minus1)
    };
    let excess = (seg_len(&pred)? - seg_len(&batch.gt)?)?.relu()?;
    let l_dist = (excess.broadcast_mul(&batch.valid)?.sum_all()? / agents)?;
    let [a, e, i, d] = cfg.lambdas;
    let total = ((((l_gt * a)? + ((l_env + l_bounds)? * e)?)? + (l_inter * i)?)? + (l_dist * d)?)?;
    if cfg.lambda_kin == 0.0 || w < 3 {
        return Ok(total); // no extra op: older runs replay to the bit
    }
    total + (smoothness_loss(&pred, &batch.valid, cfg.smooth_bound_nu)? * cfg.lambda_kin)?
}

/// `l_kin` of positions `pred` `[B, N, W ≥ 3, 3]` (nu) whose agents are masked by
/// `valid` `[B, N]` (1 or 0): the mean over valid agents' interior waypoints of `max(0,
/// |p_{k+1} - 2 p_k + p_{k-1}| - bound_nu)²` (nu²).
fn smoothness_loss(pred: &Tensor, valid: &Tensor, bound_nu: f32) -> candle_core::Result<Tensor> {
    let (b, n, w, _) = pred.dims4()?;
    let agents = valid.sum_all()?.to_scalar::<f32>()?.max(1.0) as f64;
    let second = ((pred.narrow(2, 2, w - 2)? - (pred.narrow(2, 1, w - 2)? * 2.0)?)? + pred.narrow(2, 0, w - 2)?)?;
    let bend = (second.sqr()?.sum(D::Minus1)? + 1e-12)?.sqrt()?;
    let over = (bend - f64::from(bound_nu))?.relu()?.sqr()?;
    over.broadcast_mul(&valid.reshape((b, n, 1))?)?.sum_all()? / (agents * (w - 2) as f64)
}

/// Runs the network on every fleet of `instances` (lines in) and returns the raw outputs.
pub fn predict(net: &Network, grid: &GridSdf, instances: &[Instance], dev: &Device) -> Result<Vec<Fleet>, NtmError> {
    let cfg = net.config();
    let w = cfg.waypoints;
    let mut out = Vec::with_capacity(instances.len());
    for chunk in instances.chunks(64) {
        let refs: Vec<&Instance> = chunk.iter().collect();
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let batch = make_batch(&refs, cfg, grid, InputKind::Lines, 0.0, &mut rng, dev)?;
        let flat: Vec<f32> =
            net.forward(&batch.input, batch.context.as_ref(), &batch.valid)?.flatten_all()?.to_vec1()?;
        let n = chunk[0].starts.len();
        for (bi, inst) in chunk.iter().enumerate() {
            let trajectories = (0..n)
                .map(|a| {
                    let rows: Vec<[f32; 4]> = (0..w)
                        .map(|j| {
                            let o = ((bi * n + a) * w + j) * 3;
                            [inst.trajectories[a][j][0], flat[o], flat[o + 1], flat[o + 2]]
                        })
                        .collect();
                    Trajectory::from_arrays(&rows).map_err(NtmError::InvalidOutput)
                })
                .collect::<Result<Vec<_>, _>>()?;
            out.push(Fleet { trajectories });
        }
    }
    Ok(out)
}

/// ECR / ICR / TD ratio of `fleets` against `truth` (continuous checks, in parallel).
pub fn quality(fleets: &[Fleet], truth: &[Instance], world: &TrainWorld) -> Result<Quality, NtmError> {
    let truth: Vec<Fleet> = truth.iter().map(Instance::ground_truth).collect::<Result<_, _>>()?;
    let m = |f: &[Fleet]| evaluate(f, world.exact, &world.bounds, &world.thresholds, CheckMode::Continuous, None);
    let (pred, gt) = (m(fleets), m(&truth));
    Ok(Quality { ecr: pred.ecr, icr: pred.icr, td_ratio: pred.td_nu / gt.td_nu.max(1e-12) })
}

/// Where a training run writes: `model.safetensors`, `model.json`, `train_state.safetensors`.
pub fn checkpoint_paths(out: &Path) -> (PathBuf, PathBuf, PathBuf) {
    (out.join("model.safetensors"), out.join("model.json"), out.join("train_state.safetensors"))
}

/// Trains a model on `train`, validating on `val`, writing checkpoints to `out` after each
/// validation; resumes from `out` if it holds a checkpoint of the same configuration.
/// `log` sees every epoch; returning `false` stops training after the next checkpoint
/// (a time budget, or a test's interruption).
#[allow(clippy::too_many_arguments)] // one call site, every argument distinct
pub fn train(
    model_cfg: &ModelConfig,
    cfg: &TrainConfig,
    meta: CheckpointMeta,
    world: &TrainWorld,
    train_split: &Split,
    val_split: &Split,
    out: &Path,
    log: &mut dyn FnMut(&EpochLog) -> bool,
) -> Result<CheckpointMeta, NtmError> {
    std::fs::create_dir_all(out).map_err(|e| NtmError::Io(out.to_owned(), e))?;
    let mut trainer = Trainer::new(model_cfg, cfg, meta, world, out)?;
    let start_epoch = trainer.resume_if_present()?;
    let started = Instant::now();
    let instances: Vec<&Instance> = train_split.instances.iter().collect();
    let total_steps = (instances.len().div_ceil(cfg.batch_size) * cfg.epochs).max(1);
    for epoch in start_epoch..cfg.epochs {
        let loss = trainer.run_epoch(epoch, &instances, total_steps)?;
        let done = epoch + 1;
        let due = done % cfg.val_every.max(1) == 0 || done == cfg.epochs;
        let val = if due { Some(trainer.validate(val_split)?) } else { None };
        let mut entry = EpochLog { epoch: done, loss, val, elapsed_s: started.elapsed().as_secs_f64() };
        let go_on = log(&entry);
        if !go_on && !due {
            // Stopping: validate and checkpoint this epoch even though it is not due.
            entry.val = Some(trainer.validate(val_split)?);
        }
        trainer.meta.log.push(entry);
        if due || !go_on {
            trainer.checkpoint(done)?;
        }
        if !go_on {
            break;
        }
    }
    Ok(trainer.meta)
}

/// A batch's input kind: perturbed with `perturbed_share`, a coordinator's proposals with
/// `coordination_share`, else lines. Without coordination batches no second draw is made,
/// so the stream (and a run) is what it was before they existed.
fn batch_kind(cfg: &TrainConfig, rng: &mut ChaCha8Rng) -> InputKind {
    if rng.gen_bool(cfg.perturbed_share) {
        InputKind::Perturbed
    } else if cfg.coordination_share > 0.0
        && rng.gen_bool((cfg.coordination_share / (1.0 - cfg.perturbed_share).max(1e-9)).min(1.0))
    {
        InputKind::Coordination
    } else {
        InputKind::Lines
    }
}

/// The learning rate of optimizer step `step` (counted from 1) of `total_steps`: linear
/// warm-up to `cfg.learning_rate` over `cfg.warmup_steps`, then cosine decay to 5 % of it.
fn learning_rate(cfg: &TrainConfig, step: usize, total_steps: usize) -> f64 {
    if step <= cfg.warmup_steps {
        cfg.learning_rate * step as f64 / cfg.warmup_steps.max(1) as f64
    } else {
        let f = (step - cfg.warmup_steps) as f64 / (total_steps.saturating_sub(cfg.warmup_steps)).max(1) as f64;
        cfg.learning_rate * (0.05 + 0.95 * 0.5 * (1.0 + (std::f64::consts::PI * f.min(1.0)).cos()))
    }
}

/// One training run's state; [`train`] is the sequence of its steps.
struct Trainer<'a> {
    /// The architecture, for the inputs' context.
    model_cfg: &'a ModelConfig,
    /// The settings: batches, schedule, losses, seed.
    cfg: &'a TrainConfig,
    /// The scene: context grid, loss SDF, validation metrics.
    world: &'a TrainWorld<'a>,
    /// Where every tensor lives.
    dev: Device,
    /// The network's variables by checkpoint key: what is saved and restored.
    varmap: VarMap,
    /// The network, reading `varmap`.
    net: Network,
    /// The optimizer, whose moments are saved for resumption.
    opt: AdamW,
    /// The record written as `model.json`: configuration, progress, log.
    meta: CheckpointMeta,
    /// The output folder, named in errors.
    out: &'a Path,
    /// `model.safetensors`: the weights.
    weights_path: PathBuf,
    /// `model.json`: the record.
    meta_path: PathBuf,
    /// `train_state.safetensors`: weights and optimizer moments, for resumption.
    state_path: PathBuf,
}

impl<'a> Trainer<'a> {
    /// A freshly initialized network (from `cfg.seed`) and optimizer writing into `out`.
    fn new(
        model_cfg: &'a ModelConfig,
        cfg: &'a TrainConfig,
        meta: CheckpointMeta,
        world: &'a TrainWorld<'a>,
        out: &'a Path,
    ) -> Result<Self, NtmError> {
        let dev = Device::Cpu;
        let varmap = VarMap::new();
        let net = Network::new(model_cfg, VarBuilder::from_varmap(&varmap, DType::F32, &dev))?;
        seeded_init(&varmap, cfg.seed, &dev)?;
        let opt = AdamW::new(&varmap, cfg.weight_decay)?;
        let (weights_path, meta_path, state_path) = checkpoint_paths(out);
        Ok(Self { model_cfg, cfg, world, dev, varmap, net, opt, meta, out, weights_path, meta_path, state_path })
    }

    /// Continues from the checkpoint in `out` if there is one (weights, optimizer moments,
    /// log) and returns the first epoch still to run, 0 without one. A checkpoint of
    /// another configuration or dataset is an error, never overwritten.
    fn resume_if_present(&mut self) -> Result<usize, NtmError> {
        if !(self.meta_path.exists() && self.state_path.exists()) {
            return Ok(0);
        }
        let previous = read_meta(&self.meta_path)?;
        if previous.model != self.meta.model
            || previous.train != self.meta.train
            || previous.dataset_sha256 != self.meta.dataset_sha256
        {
            return Err(NtmError::Checkpoint(format!(
                "{} holds a run with another configuration or dataset",
                self.out.display()
            )));
        }
        let state = candle_core::safetensors::load(&self.state_path, &self.dev)?;
        for (name, var) in self.varmap.data().lock().map_err(|_| NtmError::Checkpoint("poisoned".into()))?.iter() {
            let t = state.get(name).ok_or_else(|| NtmError::Checkpoint(format!("state lacks {name}")))?;
            var.set(t)?;
        }
        self.opt.load_state(&state, previous.steps)?;
        self.meta.log = previous.log;
        Ok(previous.epochs_done)
    }

    /// One pass over `instances`, one optimizer step per batch; returns the mean batch loss.
    fn run_epoch(&mut self, epoch: usize, instances: &[&Instance], total_steps: usize) -> Result<f64, NtmError> {
        // One stream per epoch, drawn in a fixed order (shuffle, then per batch the input
        // kind and the batch's own draws): a resumed run draws what an uninterrupted one did.
        let mut rng = ChaCha8Rng::seed_from_u64(self.cfg.seed);
        rng.set_stream(1 + epoch as u64);
        let mut order = instances.to_vec();
        order.shuffle(&mut rng);
        let mut sum = 0.0;
        for chunk in order.chunks(self.cfg.batch_size) {
            let kind = batch_kind(self.cfg, &mut rng);
            let batch =
                make_batch(chunk, self.model_cfg, self.world.grid, kind, self.cfg.agent_dropout, &mut rng, &self.dev)?;
            let l = loss(&self.net, &batch, self.world, self.cfg)?;
            sum += f64::from(l.to_scalar::<f32>()?);
            let lr = learning_rate(self.cfg, self.opt.step + 1, total_steps);
            self.opt.step(&l.backward()?, lr)?;
        }
        Ok(sum / instances.len().div_ceil(self.cfg.batch_size) as f64)
    }

    /// The network's raw outputs on `val`, measured against its ground truth.
    fn validate(&self, val: &Split) -> Result<Quality, NtmError> {
        quality(&predict(&self.net, self.world.grid, &val.instances, &self.dev)?, &val.instances, self.world)
    }

    /// Records `done` epochs (and the last log entry's validation) and writes the weights,
    /// `model.json`, then the resumable state.
    fn checkpoint(&mut self, done: usize) -> Result<(), NtmError> {
        self.meta.epochs_done = done;
        self.meta.steps = self.opt.step;
        self.meta.val = self.meta.log.last().and_then(|e| e.val.clone());
        let weights: BTreeMap<String, Tensor> = {
            let data = self.varmap.data().lock().map_err(|_| NtmError::Checkpoint("poisoned".into()))?;
            data.iter().map(|(k, v)| (k.clone(), v.as_tensor().clone())).collect()
        };
        write_checkpoint(&self.weights_path, &self.meta_path, &weights, &self.meta)?;
        let mut state = weights;
        state.extend(self.opt.state());
        write_tensors(&self.state_path, &state)
    }
}

/// Overwrites every variable of `varmap` from a ChaCha8 stream seeded by `seed`, in name
/// order (candle's CPU generator cannot be seeded): uniform `±1/√fan_in` for weights,
/// zeros for biases, ones for layer-norm gains, `N(0, 0.02)`-like for positional
/// embeddings, and a head 100× smaller so that training starts from the input trajectories.
pub fn seeded_init(varmap: &VarMap, seed: u64, device: &Device) -> candle_core::Result<()> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let data = varmap.data().lock().map_err(|_| candle_core::Error::Msg("poisoned var map".into()))?;
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    for name in names {
        let var = &data[name];
        let shape = var.shape().clone();
        let count = shape.elem_count();
        let values: Vec<f32> = if name.ends_with(".bias") {
            vec![0.0; count]
        } else if name.contains(".ln") || name.starts_with("ln") || name.contains("ln_f") {
            vec![1.0; count]
        } else if name.ends_with("pos") {
            (0..count).map(|_| rng.gen_range(-0.035f32..0.035)).collect()
        } else {
            let fan_in = *shape.dims().last().unwrap_or(&1) as f32;
            let bound = 1.0 / fan_in.sqrt() * if name.starts_with("head") { 0.01 } else { 1.0 };
            (0..count).map(|_| rng.gen_range(-bound..bound)).collect()
        };
        var.set(&Tensor::from_vec(values, shape, device)?)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Known answers of the schedule: half the peak mid warm-up, the peak at its end, half
    /// way down the cosine at the middle of the decay, 5 % of the peak at the end and after.
    #[test]
    fn the_learning_rate_warms_up_linearly_then_decays_to_a_twentieth() {
        let cfg = TrainConfig { learning_rate: 2e-3, warmup_steps: 200, ..TrainConfig::default() };
        let lr = |step| learning_rate(&cfg, step, 1_200);
        let close = |a: f64, b: f64| (a - b).abs() < 1e-12;
        assert!(close(lr(100), 1e-3), "{}", lr(100));
        assert!(close(lr(200), 2e-3), "{}", lr(200));
        assert!(close(lr(700), 2e-3 * (0.05 + 0.95 * 0.5)), "{}", lr(700));
        assert!(close(lr(1_200), 1e-4) && close(lr(5_000), 1e-4), "{} {}", lr(1_200), lr(5_000));
        assert!(lr(201) < lr(200) && lr(1_199) > lr(1_200));
    }

    /// Known answers: a straight line at constant speed has no bends; a zig-zag of 0.01 nu
    /// bends 0.04 nu at every interior waypoint, 0.035 over a bound of 0.005; a masked
    /// agent counts for nothing.
    #[test]
    fn the_smoothness_loss_is_the_bends_over_the_bound() {
        let dev = Device::Cpu;
        let line: Vec<f32> = (0..5).flat_map(|j| [0.1 * j as f32, 0.0, 0.5]).collect();
        let zig: Vec<f32> = (0..5).flat_map(|j| [0.1 * j as f32, if j % 2 == 1 { 0.01 } else { -0.01 }, 0.5]).collect();
        let pred = Tensor::from_vec([line.clone(), zig.clone(), zig].concat(), (1, 3, 5, 3), &dev).expect("fixture");
        let value = |valid: Vec<f32>| {
            let valid = Tensor::from_vec(valid, (1, 3), &dev).expect("fixture");
            smoothness_loss(&pred, &valid, 0.005).expect("fixture").to_scalar::<f32>().expect("fixture")
        };
        assert!(value(vec![1.0, 0.0, 0.0]) < 1e-10, "a straight line");
        let zig_zag = 0.035f32 * 0.035;
        assert!((value(vec![0.0, 1.0, 0.0]) - zig_zag).abs() < 1e-7, "{}", value(vec![0.0, 1.0, 0.0]));
        assert!((value(vec![1.0, 1.0, 0.0]) - zig_zag / 2.0).abs() < 1e-7, "the mean over the valid agents");
        assert!((value(vec![1.0, 1.0, 1.0]) - zig_zag * 2.0 / 3.0).abs() < 1e-7);
    }

    /// Rows `[t, x, 0, 0]` with `x = xs[j]`, one second apart.
    fn rows(xs: &[f32]) -> Vec<[f32; 4]> {
        xs.iter().enumerate().map(|(j, &x)| [j as f32, x, 0.0, 0.0]).collect()
    }

    /// Known answers: no delay is the path itself; two waypoints late on a 5-row path the
    /// agent waits at its start, then covers the path at double the index rate, on time.
    #[test]
    fn a_delayed_path_waits_at_its_start_then_arrives_on_time() {
        let path = rows(&[0.0, 1.0, 2.0, 3.0, 4.0]);
        assert_eq!(delayed(&path, 0), path);
        assert_eq!(delayed(&path, 2), rows(&[0.0, 0.0, 0.0, 2.0, 4.0]));
        // Between rows: three late on 7 rows, the index runs at 6/3 = 2 per waypoint.
        let path = rows(&[0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0]);
        assert_eq!(delayed(&path, 3), rows(&[0.0, 0.0, 0.0, 0.0, 20.0, 40.0, 60.0]));
        let odd = delayed(&path, 2);
        assert_eq!(odd[3], [3.0, 15.0, 0.0, 0.0], "index 1.5: half way between rows 1 and 2");
        // A delay too long for the path still moves on the last step.
        assert_eq!(delayed(&path, 99).last(), path.last());
        // Nothing to wait at on a path of one segment (or a malformed file's fewer rows).
        for short in [rows(&[0.0, 1.0]), rows(&[0.0]), Vec::new()] {
            assert_eq!(delayed(&short, 1), short);
        }
    }

    /// Each of the four proposals comes up, nothing else does, and a delay is at most a
    /// quarter of the waypoints; without an A* path its draw is the line.
    #[test]
    fn a_coordinators_proposal_is_a_line_an_astar_path_a_late_or_a_kept_plan() {
        let line = rows(&(0..33).map(|j| j as f32 / 32.0).collect::<Vec<_>>());
        let astar = rows(&(0..33).map(|j| (j as f32 / 32.0).sqrt()).collect::<Vec<_>>());
        let gt = rows(&(0..33).map(|j| (j as f32 / 32.0).powi(2)).collect::<Vec<_>>());
        let most = (33.0 * MOST_DELAY_SHARE) as usize;
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut seen = [0usize; 4];
        for _ in 0..400 {
            let p = proposal(&line, Some(&astar), &gt, &mut rng);
            let kind = if p == line {
                0
            } else if p == astar {
                1
            } else if p == gt {
                3
            } else {
                assert!((1..=most).any(|k| p == delayed(&gt, k)), "{p:?}");
                2
            };
            seen[kind] += 1;
        }
        assert!(seen.iter().all(|&n| n > 60), "{seen:?}");
        for _ in 0..40 {
            let p = proposal(&line, None, &gt, &mut rng);
            assert!(p != astar, "no A* path to give");
        }
    }
}
