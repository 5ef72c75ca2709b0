//! The Neural Trajectory Model (paper §III): networks, training, inference (Alg. 1) with
//! optional refinement by the optimizer and the safety gate, checkpoints and the bundled
//! weights.
//!
//! # Layout
//! - [`model`]: the two networks (ours, one token per agent; the paper's full attention).
//! - [`sdf_tensor`]: the grid SDF as a differentiable candle function.
//! - [`train`]: the training loop, validation, resumable checkpoints.
//! - this file: checkpoint files, [`Ntm`] (load, plan, coordinate) and
//!   [`plan_and_refine`] (Alg. 1 with the optimizer and the gate).
//!
//! # Checkpoints
//! `NAME.safetensors` (the weights, keys = the networks' `vb.pp` paths) beside
//! `NAME.json` ([`CheckpointMeta`]: model hyperparameters, scene fingerprint, T, N, thresholds,
//! the dataset's SHA-256, seed, command line, training log).

pub mod model;
pub mod sdf_tensor;
pub mod train;

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use ntm_common::metrics::{FleetCheck, Thresholds};
use ntm_common::{Fleet, Point, Scene, Trajectory};
use serde::{Deserialize, Serialize};

use crate::optimizer::Optimizer;
use model::{ModelConfig, Network};
use train::{EpochLog, Quality, TrainConfig};

/// Spacing of the grid SDF models read their context from (nu); training uses the same.
pub const CONTEXT_GRID_NU: f32 = 1.0 / 64.0;

/// The version of the checkpoint files.
pub const CHECKPOINT_FORMAT: u32 = 1;

/// Why a model cannot be loaded, trained or run.
#[derive(Debug, thiserror::Error)]
pub enum NtmError {
    /// Reading or writing a file failed.
    #[error("{0}: {1}")]
    Io(PathBuf, std::io::Error),
    /// A tensor operation failed.
    #[error("tensor error: {0}")]
    Candle(#[from] candle_core::Error),
    /// A checkpoint is corrupt, truncated or does not fit its configuration.
    #[error("checkpoint: {0}")]
    Checkpoint(String),
    /// The checkpoint was trained on another scene.
    #[error(
        "the model was trained on scene '{trained}' (fingerprint {trained_fingerprint:.12}…), not on '{scene}' ({scene_fingerprint:.12}…)"
    )]
    SceneMismatch {
        /// The checkpoint's scene.
        trained: String,
        /// Its fingerprint.
        trained_fingerprint: String,
        /// The scene asked for.
        scene: String,
        /// Its fingerprint.
        scene_fingerprint: String,
    },
    /// A query the model cannot answer.
    #[error("{0}")]
    BadQuery(String),
}

/// Everything recorded beside the weights.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CheckpointMeta {
    /// [`CHECKPOINT_FORMAT`].
    pub format: u32,
    /// The scene (`--env`).
    pub env: String,
    /// The scene's fingerprint.
    pub fingerprint: String,
    /// Agents per training fleet.
    pub agents: usize,
    /// Most agents one query may have.
    pub n_max: usize,
    /// The metrics' thresholds.
    pub thresholds: Thresholds,
    /// Network hyperparameters.
    pub model: ModelConfig,
    /// Training settings.
    pub train: TrainConfig,
    /// SHA-256 of the training split file.
    pub dataset_sha256: String,
    /// The dataset folder as given.
    pub dataset: String,
    /// The command line that trained it.
    pub command: String,
    /// Epochs completed.
    pub epochs_done: usize,
    /// Optimizer steps completed.
    pub steps: usize,
    /// Validation quality at the last checkpoint.
    pub val: Option<Quality>,
    /// Per-epoch log.
    pub log: Vec<EpochLog>,
}

/// Reads a checkpoint's JSON.
pub fn read_meta(path: &Path) -> Result<CheckpointMeta, NtmError> {
    let bytes = std::fs::read(path).map_err(|e| NtmError::Io(path.to_owned(), e))?;
    let meta: CheckpointMeta =
        serde_json::from_slice(&bytes).map_err(|e| NtmError::Checkpoint(format!("{}: {e}", path.display())))?;
    if meta.format != CHECKPOINT_FORMAT {
        return Err(NtmError::Checkpoint(format!(
            "{}: format {} (this build reads {CHECKPOINT_FORMAT})",
            path.display(),
            meta.format
        )));
    }
    Ok(meta)
}

/// Writes tensors as safetensors, atomically (temporary file, then rename).
pub(crate) fn write_tensors(path: &Path, tensors: &BTreeMap<String, Tensor>) -> Result<(), NtmError> {
    let tmp = path.with_extension("tmp");
    let map: HashMap<String, Tensor> = tensors.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    candle_core::safetensors::save(&map, &tmp)?;
    std::fs::rename(&tmp, path).map_err(|e| NtmError::Io(path.to_owned(), e))
}

pub(crate) fn write_checkpoint(
    weights: &Path,
    meta_path: &Path,
    tensors: &BTreeMap<String, Tensor>,
    meta: &CheckpointMeta,
) -> Result<(), NtmError> {
    write_tensors(weights, tensors)?;
    let json = serde_json::to_vec_pretty(meta).map_err(|e| NtmError::Checkpoint(e.to_string()))?;
    let tmp = meta_path.with_extension("tmp");
    std::fs::write(&tmp, json)
        .and_then(|_| std::fs::rename(&tmp, meta_path))
        .map_err(|e| NtmError::Io(meta_path.to_owned(), e))
}

/// Straight-line proposals (eq. 2) for start/goal arrays.
pub fn lines_for(starts: &[[f32; 3]], goals: &[[f32; 3]], segments: usize, duration_s: f32) -> Vec<Trajectory> {
    starts
        .iter()
        .zip(goals)
        .filter_map(|(s, g)| Trajectory::line(Point::from(*s), Point::from(*g), segments, duration_s).ok())
        .collect()
}

/// The folders searched for bundled weights, in order: `$NTM_WEIGHTS_DIR`, `weights/`
/// beside the executable, and this crate's `weights/`.
pub fn weights_dirs() -> Vec<PathBuf> {
    let mut dirs = Vec::new();
    if let Some(d) = std::env::var_os("NTM_WEIGHTS_DIR") {
        dirs.push(PathBuf::from(d));
    }
    if let Some(exe_dir) = std::env::current_exe().ok().and_then(|e| e.parent().map(Path::to_owned)) {
        dirs.push(exe_dir.join("weights"));
    }
    dirs.push(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("weights"));
    dirs
}

/// The bundled weights of `env` for `agents` agents (eight-agent models serve any count
/// up to their `n_max`), if present.
pub fn bundled_weights(env: &str, agents: usize) -> Option<PathBuf> {
    let names = if agents == 1 {
        vec![format!("{env}-agents1.safetensors"), format!("{env}-agents8.safetensors")]
    } else {
        vec![format!("{env}-agents8.safetensors")]
    };
    weights_dirs().into_iter().flat_map(|d| names.iter().map(move |n| d.join(n))).find(|p| p.exists())
}

/// The device inference runs on: the first CUDA GPU when built with the `cuda` feature
/// and one is present, else the CPU.
pub fn inference_device() -> Device {
    #[cfg(feature = "cuda")]
    if let Ok(d) = Device::new_cuda(0) {
        return d;
    }
    Device::Cpu
}

/// A loaded model, ready to plan.
#[derive(Debug)]
pub struct Ntm {
    net: Network,
    meta: CheckpointMeta,
    device: Device,
    /// The scene's grid SDF, for the inputs' context.
    grid: ntm_common::grid_sdf::GridSdf,
}

impl Ntm {
    /// Loads `weights` (and the JSON beside it) for `scene`: a checkpoint of another scene,
    /// a corrupt or truncated file, or weights that do not fit the configuration are errors.
    pub fn load(weights: &Path, scene: &Scene) -> Result<Self, NtmError> {
        let meta = read_meta(&weights.with_extension("json"))?;
        let fingerprint = scene.fingerprint();
        if meta.fingerprint != fingerprint {
            return Err(NtmError::SceneMismatch {
                trained: meta.env.clone(),
                trained_fingerprint: meta.fingerprint.clone(),
                scene: scene.name.clone(),
                scene_fingerprint: fingerprint,
            });
        }
        let bytes = std::fs::read(weights).map_err(|e| NtmError::Io(weights.to_owned(), e))?;
        let device = inference_device();
        let bad = |e: candle_core::Error| {
            NtmError::Checkpoint(format!(
                "{}: corrupt, truncated or not matching its configuration: {e}",
                weights.display()
            ))
        };
        let vb = VarBuilder::from_buffered_safetensors(bytes, DType::F32, &device).map_err(bad)?;
        let net = Network::new(&meta.model, vb).map_err(bad)?;
        let exact = ntm_common::ExactSdf::new(&scene.mesh).map_err(|e| NtmError::BadQuery(e.to_string()))?;
        let grid = ntm_common::grid_sdf::GridSdf::build(&exact, &scene.bounds.grown(0.05), CONTEXT_GRID_NU)
            .map_err(|e| NtmError::BadQuery(e.to_string()))?;
        Ok(Self { net, meta, device, grid })
    }

    /// The checkpoint's record.
    pub fn meta(&self) -> &CheckpointMeta {
        &self.meta
    }

    /// The scene's grid SDF the model reads its context from (built at load; the
    /// optimizer can share it).
    pub fn grid_sdf(&self) -> &ntm_common::grid_sdf::GridSdf {
        &self.grid
    }

    /// The network (for benchmarks and training tools).
    pub fn network(&self) -> &Network {
        &self.net
    }

    /// Runs the network on `inputs` (one fleet; each resampled to the model's waypoint
    /// count over its own time span) and returns the raw output trajectories.
    pub fn infer(&self, inputs: &[Trajectory]) -> Result<Vec<Trajectory>, NtmError> {
        let n = inputs.len();
        if n == 0 || n > self.meta.n_max {
            return Err(NtmError::BadQuery(format!("the model plans 1 to {} agents, asked for {n}", self.meta.n_max)));
        }
        self.infer_any(inputs)
    }

    /// [`Self::infer`] without the trained agent limit: the network takes any number of
    /// agents, but its quality beyond `n_max` is unmeasured (the benchmarks time it there).
    pub fn infer_any(&self, inputs: &[Trajectory]) -> Result<Vec<Trajectory>, NtmError> {
        let n = inputs.len();
        if n == 0 {
            return Err(NtmError::BadQuery("no agents to plan".into()));
        }
        let w = self.meta.model.waypoints;
        let resampled: Vec<Trajectory> = inputs
            .iter()
            .map(|t| if t.waypoints().len() == w { Ok(t.clone()) } else { t.resampled(w - 1) })
            .collect::<Result<_, _>>()
            .map_err(|e| NtmError::BadQuery(e.to_string()))?;
        let flat: Vec<f32> = resampled
            .iter()
            .flat_map(|t| t.waypoints().iter().flat_map(|p| [p.position.x, p.position.y, p.position.z]))
            .collect();
        let cfg = &self.meta.model;
        let context = model::context(cfg, &self.grid, &flat, n, &vec![1.0; n])
            .map(|c| Tensor::from_vec(c, (1, n, w, cfg.context_width()), &self.device))
            .transpose()?;
        let x = Tensor::from_vec(flat, (1, n, w, 3), &self.device)?;
        let valid = Tensor::ones((1, n), DType::F32, &self.device)?;
        let out: Vec<f32> = self.net.forward(&x, context.as_ref(), &valid)?.flatten_all()?.to_vec1()?;
        resampled
            .iter()
            .enumerate()
            .map(|(a, t)| {
                let rows: Vec<[f32; 4]> = t
                    .waypoints()
                    .iter()
                    .enumerate()
                    .map(|(j, p)| {
                        let o = (a * w + j) * 3;
                        [p.t_s, out[o], out[o + 1], out[o + 2]]
                    })
                    .collect();
                Trajectory::from_arrays(&rows)
                    .map_err(|e| NtmError::BadQuery(format!("the network produced an invalid trajectory: {e}")))
            })
            .collect()
    }

    /// Planning (Alg. 1 lines 1–2): straight lines from `starts` to `goals`, through the network.
    pub fn plan(&self, starts: &[Point], goals: &[Point]) -> Result<Fleet, NtmError> {
        let lines = Fleet::lines(starts, goals, self.meta.model.waypoints - 1, self.meta.model.duration_s)
            .map_err(|e| NtmError::BadQuery(e.to_string()))?;
        Ok(Fleet { trajectories: self.infer(&lines.trajectories)? })
    }

    /// Coordination: given (possibly conflicting) trajectories in place of the lines.
    pub fn coordinate(&self, fleet: &Fleet) -> Result<Fleet, NtmError> {
        Ok(Fleet { trajectories: self.infer(&fleet.trajectories)? })
    }
}

/// A plan with its refinement and its gate.
#[derive(Clone, Debug, PartialEq)]
pub struct Planned {
    /// The network's output.
    pub raw: Fleet,
    /// After `k` optimizer steps at most (equal to `raw` for `k = 0`).
    pub refined: Fleet,
    /// The safety gate on `refined`: per agent, whether it passed the continuous checks.
    /// Nothing that failed is ever reported valid.
    pub check: FleetCheck,
    /// Network time (s).
    pub network_s: f64,
    /// Refinement and gate time (s).
    pub refine_s: f64,
    /// Optimizer steps taken.
    pub steps: usize,
}

/// Alg. 1 with its optional step: the network on `input` (lines or given trajectories),
/// then at most `k` optimizer steps, then the safety gate.
pub fn plan_and_refine(ntm: &Ntm, optimizer: &Optimizer, input: &Fleet, k: usize) -> Result<Planned, NtmError> {
    let t = Instant::now();
    let raw = ntm.coordinate(input)?;
    let network_s = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let r = optimizer.refine(&raw, k).map_err(|e| NtmError::BadQuery(e.to_string()))?;
    Ok(Planned {
        raw,
        refined: r.fleet,
        check: r.check,
        network_s,
        refine_s: t.elapsed().as_secs_f64(),
        steps: r.steps,
    })
}
