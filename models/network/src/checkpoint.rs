//! Checkpoint files: `NAME.safetensors` (the weights, keys = the networks' `vb.pp`
//! paths) beside `NAME.json` ([`CheckpointMeta`]: the model's hyperparameters, the scene's
//! fingerprint, T, N, thresholds, the training settings and log, the dataset's SHA-256,
//! the command line); where the bundled weights are found.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use candle_core::Tensor;
use ntm_common::file::write_atomic;
use ntm_common::metrics::Thresholds;
use serde::{Deserialize, Serialize};

use crate::NtmError;
use crate::model::ModelConfig;

/// The version of the checkpoint files.
pub const CHECKPOINT_FORMAT: u32 = 1;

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
    /// Most agents one query may have: the largest fleet size the model was measured at,
    /// its training fleets' (validated each epoch) or one of [`Self::measured`]. Reading a
    /// file that claims more ([`read_meta`]) lowers it to that.
    pub n_max: usize,
    /// The fleet sizes it was measured at beyond its training fleets (`ntm eval
    /// --record`), each raising `n_max`. (Absent in older files: none.)
    #[serde(default)]
    pub measured: Vec<SizeMeasurement>,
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

/// What the network is given for each test fleet.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EvalInputs {
    /// The straight lines of eq. (2) from the starts to the goals (planning, Alg. 1).
    #[default]
    Lines,
    /// The split's `proposals`, every agent's independent A* path (coordination mode: the
    /// conflicting input a coordinator feeds the network).
    Proposals,
}

/// One held-out evaluation of a model on fleets of one size (`ntm eval --record`): what
/// lets the model be used for fleets that large.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SizeMeasurement {
    /// Agents per fleet.
    pub agents: usize,
    /// Fleets evaluated.
    pub fleets: usize,
    /// What the network was given.
    pub inputs: EvalInputs,
    /// The dataset folder as given.
    pub dataset: String,
    /// SHA-256 of its test split file.
    pub dataset_sha256: String,
    /// The raw network's quality there (continuous checks).
    pub raw: Quality,
    /// Share of agents the gate passed after refinement.
    pub valid_fraction: f64,
}

impl CheckpointMeta {
    /// The largest fleet size the model was measured at: its training fleets', or the
    /// largest of [`Self::measured`].
    pub fn measured_n_max(&self) -> usize {
        self.measured.iter().map(|m| m.agents).fold(self.agents, usize::max)
    }

    /// Records `m`, replacing an earlier measurement of the same split with the same
    /// inputs, and raises `n_max` to the largest size measured.
    pub fn record(&mut self, m: SizeMeasurement) {
        self.measured.retain(|o| !(o.dataset_sha256 == m.dataset_sha256 && o.inputs == m.inputs));
        self.measured.push(m);
        self.measured.sort_by(|a, b| (a.agents, a.inputs, &a.dataset).cmp(&(b.agents, b.inputs, &b.dataset)));
        self.n_max = self.measured_n_max();
    }
}

/// Writes a checkpoint's JSON atomically.
pub fn write_meta(path: &Path, meta: &CheckpointMeta) -> Result<(), NtmError> {
    let json = serde_json::to_vec_pretty(meta).map_err(|source| NtmError::Record { path: path.to_owned(), source })?;
    write_atomic(path, &json).map_err(|e| NtmError::Io(path.to_owned(), e))
}

/// Reads a checkpoint's JSON. An `n_max` beyond the largest fleet size the model was
/// measured at ([`CheckpointMeta::measured_n_max`]; older files set it at training, 64
/// whatever the training fleets) is lowered to it: a model is not used beyond what was
/// measured.
pub fn read_meta(path: &Path) -> Result<CheckpointMeta, NtmError> {
    let bytes = std::fs::read(path).map_err(|e| NtmError::Io(path.to_owned(), e))?;
    let mut meta: CheckpointMeta =
        serde_json::from_slice(&bytes).map_err(|source| NtmError::Record { path: path.to_owned(), source })?;
    if meta.format != CHECKPOINT_FORMAT {
        return Err(NtmError::Checkpoint(format!(
            "{}: format {} (this build reads {CHECKPOINT_FORMAT})",
            path.display(),
            meta.format
        )));
    }
    meta.n_max = meta.n_max.min(meta.measured_n_max());
    Ok(meta)
}

/// Writes `tensors` as safetensors to `path` atomically ([`write_atomic`]).
pub fn write_tensors(path: &Path, tensors: &BTreeMap<String, Tensor>) -> Result<(), NtmError> {
    let bytes = safetensors::serialize(tensors.iter(), None)
        .map_err(|source| NtmError::Serialize { path: path.to_owned(), source })?;
    write_atomic(path, &bytes).map_err(|e| NtmError::Io(path.to_owned(), e))
}

/// Writes a checkpoint: the weights, then the JSON beside them (each atomically; the JSON
/// last, so that a JSON always describes weights already on disk).
pub fn write_checkpoint(
    weights: &Path,
    meta_path: &Path,
    tensors: &BTreeMap<String, Tensor>,
    meta: &CheckpointMeta,
) -> Result<(), NtmError> {
    write_tensors(weights, tensors)?;
    write_meta(meta_path, meta)
}

/// The folders searched for bundled weights, in order: `$NTM_WEIGHTS_DIR`, `weights/`
/// beside the executable, and `models/weights/` of this source tree.
pub fn weights_dirs() -> Vec<PathBuf> {
    let mut dirs = Vec::new();
    if let Some(d) = std::env::var_os("NTM_WEIGHTS_DIR") {
        dirs.push(PathBuf::from(d));
    }
    if let Some(exe_dir) = std::env::current_exe().ok().and_then(|e| e.parent().map(Path::to_owned)) {
        dirs.push(exe_dir.join("weights"));
    }
    dirs.push(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../weights"));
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

/// File-name suffix of a bundled model trained for coordination (`ntm train
/// --coordination-share`: given what a coordinator feeds the network).
pub const COORDINATION_SUFFIX: &str = "coordination";

/// The bundled weights a coordinator runs in `env`: in the first folder of
/// [`weights_dirs`] that has either, `{env}-agents8-coordination.safetensors` (trained
/// for coordination) before `{env}-agents8.safetensors`.
pub fn bundled_coordination_weights(env: &str) -> Option<PathBuf> {
    let names = [format!("{env}-agents8-{COORDINATION_SUFFIX}.safetensors"), format!("{env}-agents8.safetensors")];
    weights_dirs().into_iter().find_map(|d| names.iter().map(|n| d.join(n)).find(|p| p.exists()))
}

/// Training settings (all recorded in the checkpoint).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    /// Passes over the training split.
    pub epochs: usize,
    /// Fleets per step.
    pub batch_size: usize,
    /// Peak learning rate.
    pub learning_rate: f64,
    /// Linear warm-up steps.
    pub warmup_steps: usize,
    /// AdamW weight decay.
    pub weight_decay: f64,
    /// λ1..λ4: ground truth, environment (and bounds), inter-agent, distance.
    pub lambdas: [f64; 4],
    /// Extra clearance asked by the hinge losses (nu).
    pub margin_nu: f32,
    /// Share of batches whose inputs are perturbed ground truth instead of lines.
    pub perturbed_share: f64,
    /// Probability of masking out each agent (at least one stays).
    pub agent_dropout: f64,
    /// Validate every this many epochs (and at the end).
    pub val_every: usize,
    /// The seed of initialization, shuffling and augmentation.
    pub seed: u64,
    /// Points inside each segment where the environment hinge is also applied, evenly
    /// spaced (1: the midpoint). (Absent in older files: 1.)
    #[serde(default = "one")]
    pub env_samples_per_segment: usize,
    /// Whether the inter-agent hinge is also applied at segment midpoints (where agents
    /// crossing between waypoints meet). (Absent in older files: no.)
    #[serde(default)]
    pub inter_midpoints: bool,
    /// Share of batches whose inputs are what a coordinator feeds the network, drawn per
    /// agent: its straight line, its independent A* path (the dataset's `proposals`), its
    /// ground truth departing late (a plan of an earlier round, shifted in time), or its
    /// ground truth as it is (an agent whose plan is kept). (Absent in older files: 0.)
    #[serde(default)]
    pub coordination_share: f64,
    /// λ_kin: the weight of the smoothness hinge on the output's interior corners, `Σ
    /// max(0, |p_{k+1} - 2 p_k + p_{k-1}| - smooth_bound_nu)²` (the velocity change at a
    /// corner times the segment's duration, so a bound in nu whatever the plan's clock:
    /// on a coordinator's grid of `dt` s it is `a_max dt²` for the acceleration limit and
    /// 8 × the corner cut). The ends are left to the coordinator's pacing. (Absent in older
    /// files: 0, no term.)
    #[serde(default)]
    pub lambda_kin: f64,
    /// The bound of the smoothness hinge (nu). (Absent in older files: 0.005.)
    #[serde(default = "default_smooth_bound_nu")]
    pub smooth_bound_nu: f32,
}

fn default_smooth_bound_nu() -> f32 {
    0.005
}

fn one() -> usize {
    1
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            epochs: 60,
            batch_size: 32,
            learning_rate: 2e-3,
            warmup_steps: 200,
            weight_decay: 1e-4,
            lambdas: [1.0, 150.0, 30.0, 0.2],
            margin_nu: 0.05,
            perturbed_share: 0.3,
            agent_dropout: 0.15,
            val_every: 5,
            seed: 0,
            env_samples_per_segment: 3,
            inter_midpoints: true,
            coordination_share: 0.0,
            lambda_kin: 0.0,
            smooth_bound_nu: default_smooth_bound_nu(),
        }
    }
}

/// Raw-output quality on a split (continuous checks).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Quality {
    /// Environment collision rate.
    pub ecr: f64,
    /// Inter-agent collision rate.
    pub icr: f64,
    /// Mean travel distance over the ground truth's.
    pub td_ratio: f64,
}

/// One line of the training log.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpochLog {
    /// Epoch (1-based).
    pub epoch: usize,
    /// Mean training loss.
    pub loss: f64,
    /// Validation quality, on validation epochs.
    pub val: Option<Quality>,
    /// Seconds since the start of training (this process).
    pub elapsed_s: f64,
}
