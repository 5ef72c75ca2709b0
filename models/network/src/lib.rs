//! The Neural Trajectory Model (paper §III): the networks, their context features,
//! checkpoints and inference (Alg. 1) with optional refinement by the optimizer and the
//! safety gate. Training lives with the offline tools (`ntm-models`); this crate is what a
//! planner needs to run a trained model.
//!
//! # Layout
//! - [`model`]: the two networks (ours, one token per agent; the paper's full attention)
//!   and their context features.
//! - [`sdf_tensor`]: the grid SDF as a differentiable candle function (the training
//!   losses).
//! - [`checkpoint`]: checkpoint files ([`CheckpointMeta`], reading and atomic writing) and
//!   the bundled weights.
//! - this file: [`Ntm`] (load, plan, coordinate) and [`plan_and_refine`] (Alg. 1 with the
//!   optimizer and the gate).

pub mod checkpoint;
pub mod model;
pub mod sdf_tensor;

use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use ntm_common::grid_sdf::GridSdf;
use ntm_common::metrics::FleetCheck;
use ntm_common::{Fleet, Point, Scene, Trajectory};
use ntm_planning::maps::{GRID_SDF_NU, exact_sdf};
use ntm_planning::optimizer::Optimizer;

pub use checkpoint::{
    CHECKPOINT_FORMAT, COORDINATION_SUFFIX, CheckpointMeta, EpochLog, EvalInputs, Quality, SizeMeasurement,
    TrainConfig, bundled_coordination_weights, bundled_weights, read_meta, weights_dirs, write_meta,
};
use model::Network;

/// Spacing of the grid SDF models read their context from (nu); training uses the same.
pub const CONTEXT_GRID_NU: f32 = GRID_SDF_NU;

/// Why a model cannot be loaded, trained or run.
#[derive(Debug, thiserror::Error)]
pub enum NtmError {
    /// Reading or writing a file failed.
    #[error("{}", .0.display())]
    Io(PathBuf, #[source] std::io::Error),
    /// A tensor operation failed.
    #[error("tensor operation")]
    Candle(#[from] candle_core::Error),
    /// A trajectory (the network's input, or a dataset's) is invalid.
    #[error("invalid trajectory")]
    Trajectory(#[from] ntm_common::trajectory::TrajectoryError),
    /// The network produced a trajectory that is not one (not finite).
    #[error("the network produced an invalid trajectory")]
    InvalidOutput(#[source] ntm_common::trajectory::TrajectoryError),
    /// The optimizer refused the network's output.
    #[error("refinement")]
    Refine(#[from] ntm_planning::optimizer::OptimizerError),
    /// A checkpoint is corrupt, truncated or does not fit its configuration.
    #[error("checkpoint: {0}")]
    Checkpoint(String),
    /// A checkpoint's JSON could not be read or written.
    #[error("checkpoint record {}", .path.display())]
    Record {
        /// The JSON file.
        path: PathBuf,
        /// serde_json's words.
        #[source]
        source: serde_json::Error,
    },
    /// Tensors could not be serialized as safetensors.
    #[error("cannot serialize the tensors of {}", .path.display())]
    Serialize {
        /// The file they were for.
        path: PathBuf,
        /// The safetensors error.
        #[source]
        source: safetensors::SafeTensorError,
    },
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
    /// The scene's maps cannot be built.
    #[error("the scene's maps")]
    Scene(#[source] Box<ntm_planning::MapsError>),
    /// A query the model cannot answer.
    #[error("{0}")]
    BadQuery(String),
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
    grid: GridSdf,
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
        let exact = exact_sdf(scene).map_err(|e| NtmError::Scene(Box::new(e)))?;
        let grid = GridSdf::for_scene(&exact, &scene.bounds, CONTEXT_GRID_NU)
            .map_err(|e| NtmError::Scene(Box::new(ntm_planning::MapsError::GridSdf(e))))?;
        Ok(Self { net, meta, device, grid })
    }

    /// The checkpoint's record.
    pub fn meta(&self) -> &CheckpointMeta {
        &self.meta
    }

    /// The model allowed to plan fleets of up to `agents` agents, beyond its `n_max`, so
    /// that they can be measured (`ntm eval`); what it plans there is unmeasured until the
    /// measurement is recorded ([`CheckpointMeta::record`]).
    pub fn for_measurement_at(mut self, agents: usize) -> Self {
        self.meta.n_max = self.meta.n_max.max(agents);
        self
    }

    /// The scene's grid SDF the model reads its context from (built at load; the
    /// optimizer can share it).
    pub fn grid_sdf(&self) -> &GridSdf {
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
            .collect::<Result<_, _>>()?;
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
                Trajectory::from_arrays(&rows).map_err(NtmError::InvalidOutput)
            })
            .collect()
    }

    /// Planning (Alg. 1 lines 1–2): straight lines from `starts` to `goals`, through the network.
    pub fn plan(&self, starts: &[Point], goals: &[Point]) -> Result<Fleet, NtmError> {
        let lines = Fleet::lines(starts, goals, self.meta.model.waypoints - 1, self.meta.model.duration_s)?;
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
    let r = optimizer.refine(&raw, k)?;
    Ok(Planned {
        raw,
        refined: r.fleet,
        check: r.check,
        network_s,
        refine_s: t.elapsed().as_secs_f64(),
        steps: r.steps,
    })
}
