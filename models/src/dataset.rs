//! Ground-truth datasets (paper Alg. 3): sample start/goal sets, propose trajectories by
//! search, refine them with the optimizer, keep only fleets that pass the continuous
//! environment and inter-agent checks, and count the rest by reason.
//!
//! # Determinism and resumption
//! Attempt `k` draws from its own ChaCha8 stream (`seed`, stream `k`), so its outcome does
//! not depend on threads or on other attempts. Attempts run in chunks of
//! [`CHUNK_ATTEMPTS`] in parallel; each finished chunk is written to `DIR/.partial/`
//! atomically (temporary file, then rename). The accepted fleets, in attempt order, fill
//! train, then val, then test. A run killed at any point and restarted with the same
//! arguments reloads the finished chunks and ends with the same bytes as an uninterrupted
//! run; a restart with other arguments is refused.
//!
//! # On-disk format (see FORMATS.md)
//! `DIR/{train,val,test}.safetensors` with float32 tensors `starts` `[M, N, 3]`, `goals`
//! `[M, N, 3]`, `trajectories` `[M, N, T+1, 4]` (`[t_s, x, y, z]`, scene frame, nu),
//! with [`GenerationConfig::proposals`] also `proposals` (the same shape: every agent's
//! independent A* path, the generator's first proposal), and one metadata entry `ntm`
//! (JSON: scene, fingerprint, split); `DIR/meta.json` holds the whole configuration,
//! counts and rejection counts.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use ntm_common::file::write_atomic;
use ntm_common::grid_sdf::GridSdf;
use ntm_common::metrics::Thresholds;
use ntm_common::sampling::{Family, FreeSpaceSpec, sample_family};
use ntm_common::{ExactSdf, Fleet, Point, Scene, Trajectory};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use ntm_planning::grid::OccupancyGrid;
use ntm_planning::optimizer::{Optimizer, OptimizerConfig};
use ntm_planning::search::SpaceTimePath;
use ntm_planning::search::astar::{PathQuery, plan_path, to_trajectory};
use ntm_planning::search::prioritized::prioritized;
use ntm_planning::{MapSpec, SceneMaps};

/// Attempts per resumable chunk.
pub const CHUNK_ATTEMPTS: usize = 64;
/// The generator's version, recorded in every dataset; bump it when outputs change.
pub const GENERATOR_VERSION: u32 = 2;
/// The name of the optional tensor of independent A* proposals.
pub const PROPOSALS: &str = "proposals";
/// The dataset splits, in the order they are filled.
pub const SPLITS: [&str; 3] = ["train", "val", "test"];

/// Why generation failed.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// Reading or writing a file failed.
    #[error("{path}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The output folder holds a run made with other arguments.
    #[error("{path} holds a generation run with other arguments; delete it or choose another output folder")]
    ConfigMismatch {
        /// The folder.
        path: PathBuf,
    },
    /// A file is not what this generator writes.
    #[error("{path}: corrupt or foreign file")]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        #[source]
        source: Corruption,
    },
    /// The scene's maps could not be built.
    #[error("cannot prepare the scene")]
    Scene(#[from] ntm_planning::MapsError),
    /// A configuration or meta record could not be serialized.
    #[error("cannot serialize the {what}")]
    Serialize {
        /// Which record.
        what: &'static str,
        /// serde_json's words.
        #[source]
        source: serde_json::Error,
    },
    /// A chunk of outcomes could not be encoded.
    #[error("cannot encode the chunk {path}")]
    EncodeChunk {
        /// The chunk's file.
        path: PathBuf,
        /// ciborium's words.
        #[source]
        source: ciborium::ser::Error<std::io::Error>,
    },
    /// Fleets could not be laid out as safetensors (they differ in agent or waypoint count).
    #[error("cannot lay the fleets out as safetensors")]
    Layout(#[source] safetensors::SafeTensorError),
    /// Too many attempts were rejected.
    #[error(
        "gave up after {attempts} attempts with {accepted} of {wanted} fleets accepted (rejections: {rejections:?})"
    )]
    TooManyRejections {
        /// Attempts made.
        attempts: usize,
        /// Fleets accepted.
        accepted: usize,
        /// Fleets wanted.
        wanted: usize,
        /// Rejections by reason.
        rejections: BTreeMap<String, usize>,
    },
}

/// What is wrong with a corrupt or foreign file ([`DatasetError::Corrupt`]).
#[derive(Debug, thiserror::Error)]
pub enum Corruption {
    /// `meta.json` is not a dataset's meta record.
    #[error("not a dataset meta record")]
    Meta(#[source] serde_json::Error),
    /// A chunk is not a list of attempt outcomes.
    #[error("not a chunk of attempt outcomes")]
    Chunk(#[source] ciborium::de::Error<std::io::Error>),
    /// A split is not safetensors.
    #[error("not safetensors")]
    Safetensors(#[source] safetensors::SafeTensorError),
    /// A split has no `ntm` metadata entry.
    #[error("no ntm metadata")]
    NoInfo,
    /// A split's `ntm` metadata entry is not JSON.
    #[error("the ntm metadata is not JSON")]
    Info(#[source] serde_json::Error),
    /// A split's tensor is missing or unreadable.
    #[error("tensor {name}")]
    Tensor {
        /// The tensor.
        name: &'static str,
        /// safetensors' words.
        #[source]
        source: safetensors::SafeTensorError,
    },
    /// A split's tensor is not float32.
    #[error("{name} is not float32")]
    NotF32 {
        /// The tensor.
        name: &'static str,
    },
    /// A split's tensors do not have the shapes `[M, N, 3]`, `[M, N, 3]`, `[M, N, W, 4]`.
    #[error("inconsistent shapes: starts {starts:?}, goals {goals:?}, trajectories {trajectories:?}")]
    Shapes {
        /// The shape of `starts`.
        starts: Vec<usize>,
        /// The shape of `goals`.
        goals: Vec<usize>,
        /// The shape of `trajectories`.
        trajectories: Vec<usize>,
    },
    /// A split's optional `proposals` tensor is not shaped like its `trajectories`.
    #[error("proposals {proposals:?} are not shaped like the trajectories {trajectories:?}")]
    ProposalShape {
        /// The shape of `proposals`.
        proposals: Vec<usize>,
        /// The shape of `trajectories`.
        trajectories: Vec<usize>,
    },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> DatasetError + '_ {
    move |source| DatasetError::Io { path: path.to_owned(), source }
}

/// Fleets per split.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct SplitCounts {
    /// Training fleets.
    pub train: usize,
    /// Validation fleets.
    pub val: usize,
    /// Test fleets.
    pub test: usize,
}

impl SplitCounts {
    /// All fleets.
    pub fn total(&self) -> usize {
        self.train + self.val + self.test
    }

    fn as_array(&self) -> [usize; 3] {
        [self.train, self.val, self.test]
    }
}

/// Everything that determines a dataset's bytes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GenerationConfig {
    /// The `--env` argument.
    pub env: String,
    /// The scene's fingerprint.
    pub fingerprint: String,
    /// Agents per fleet (N).
    pub agents: usize,
    /// Segments per trajectory (T); trajectories have T+1 waypoints.
    pub segments: usize,
    /// Time from the first to the last waypoint (s).
    pub duration_s: f32,
    /// The seed.
    pub seed: u64,
    /// The shape of the start/goal sets (absent in runs made before families: random).
    #[serde(default)]
    pub family: Family,
    /// Whether each fleet's independent A* paths (every agent planned alone, before the
    /// optimizer separates them) are kept as the tensor `proposals`: the conflicting input a
    /// coordinator feeds the network, for training in coordination mode. (Absent in older
    /// runs: no.)
    #[serde(default)]
    pub proposals: bool,
    /// Fleets per split.
    pub counts: SplitCounts,
    /// The checks every kept fleet passes (continuous).
    pub thresholds: Thresholds,
    /// Start/goal sampling.
    pub sampling: FreeSpaceSpecConfig,
    /// Edge of the search grid's cells (nu).
    pub search_cell_nu: f32,
    /// Spacing of the optimizer's SDF grid (nu).
    pub sdf_grid_nu: f32,
    /// A* expansions per agent.
    pub max_expansions: usize,
    /// Optimizer settings.
    pub optimizer: OptimizerConfig,
    /// Optimizer step budget per proposal.
    pub optimizer_steps: usize,
    /// Generator version.
    pub generator_version: u32,
}

/// [`FreeSpaceSpec`] in serializable form.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FreeSpaceSpecConfig {
    /// Minimum SDF and distance to the volume's faces (nu).
    pub clearance_nu: f32,
    /// Minimum start–start and goal–goal distance (nu).
    pub min_separation_nu: f32,
    /// Minimum start–goal distance (nu).
    pub min_start_goal_nu: f32,
}

impl GenerationConfig {
    /// The defaults for `scene` with `agents` per fleet.
    pub fn new(env: &str, scene: &Scene, agents: usize, counts: SplitCounts, seed: u64) -> Self {
        let thresholds = Thresholds::default();
        Self {
            env: env.to_owned(),
            fingerprint: scene.fingerprint(),
            agents,
            segments: 32,
            duration_s: 32.0,
            seed,
            family: Family::Random,
            proposals: false,
            counts,
            thresholds,
            sampling: FreeSpaceSpecConfig { clearance_nu: 0.05, min_separation_nu: 0.1, min_start_goal_nu: 0.5 },
            search_cell_nu: 1.0 / 32.0,
            sdf_grid_nu: 1.0 / 64.0,
            max_expansions: 400_000,
            // A clearance buffer beyond S (shortcuts and the optimizer keep S + 0.03): ground
            // truth that hugs obstacles at exactly S would teach a regression model to graze them.
            optimizer: OptimizerConfig { thresholds, min_steps: 20, env_margin_nu: 0.03, ..OptimizerConfig::default() },
            optimizer_steps: 600,
            generator_version: GENERATOR_VERSION,
        }
    }
}

/// One accepted fleet.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Instance {
    /// Start per agent (nu).
    pub starts: Vec<[f32; 3]>,
    /// Goal per agent (nu).
    pub goals: Vec<[f32; 3]>,
    /// Trajectory per agent: T+1 rows `[t_s, x, y, z]`.
    pub trajectories: Vec<Vec<[f32; 4]>>,
    /// Each agent's independent A* path on the same times, when the dataset keeps them
    /// ([`GenerationConfig::proposals`]; the file's `proposals` tensor).
    #[serde(default)]
    pub proposals: Option<Vec<Vec<[f32; 4]>>>,
}

impl Instance {
    /// The ground truth as a fleet; an invalid row array is the error (a corrupt file,
    /// never silently one agent fewer).
    pub fn ground_truth(&self) -> Result<Fleet, ntm_common::trajectory::TrajectoryError> {
        Fleet::from_arrays(&self.trajectories)
    }

    /// The straight lines (eq. 2) from the starts to the goals, `segments` segments over
    /// `duration_s`.
    pub fn lines(&self, segments: usize, duration_s: f32) -> Result<Fleet, ntm_common::trajectory::TrajectoryError> {
        let points = |a: &[[f32; 3]]| a.iter().copied().map(Point::from).collect::<Vec<_>>();
        Fleet::lines(&points(&self.starts), &points(&self.goals), segments, duration_s)
    }
}

/// Why an attempt was rejected.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Rejection {
    /// No start/goal set could be drawn.
    Sampling,
    /// A search found no path (or ran out of budget).
    Search,
    /// After refinement an agent still came too close to an obstacle.
    Environment,
    /// After refinement two agents still came too close.
    InterAgent,
}

/// The outcome of one attempt.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Outcome {
    /// Kept.
    Accepted(Instance),
    /// Rejected, and why.
    Rejected(Rejection),
}

/// The scene and the maps one generation run shares across attempts.
#[derive(Debug)]
pub struct GenerationWorld {
    /// The scene.
    pub scene: Scene,
    /// Its exact SDF (checks).
    pub exact: ExactSdf,
    /// Its SDF grid (optimizer gradients).
    pub grid_sdf: GridSdf,
    /// The search grid.
    pub occupancy: OccupancyGrid,
}

impl GenerationWorld {
    /// Builds the maps of `scene` for `cfg`.
    pub fn new(scene: Scene, cfg: &GenerationConfig) -> Result<Self, DatasetError> {
        let spec = MapSpec {
            grid_sdf_nu: cfg.sdf_grid_nu,
            search_cell_nu: cfg.search_cell_nu,
            safety_distance_nu: cfg.thresholds.safety_distance_nu,
        };
        let SceneMaps { exact, grid_sdf, occupancy } = SceneMaps::build(&scene, &spec)?;
        Ok(Self { scene, exact, grid_sdf, occupancy })
    }
}

/// Space-time grid paths as trajectories: the true start at t = 0, one cell per step,
/// the true goal one step after arrival, everyone holding at the goal until the last
/// arrives; then resampled to `segments + 1` equally spaced times over `duration_s`.
pub fn spacetime_to_fleet(
    grid: &OccupancyGrid,
    paths: &[SpaceTimePath],
    starts: &[Point],
    goals: &[Point],
    segments: usize,
    duration_s: f32,
) -> Result<Fleet, ntm_common::trajectory::TrajectoryError> {
    let steps = paths.iter().map(|p| p.cells.len() + 1).max().unwrap_or(1) as f32;
    let trajectories = paths
        .iter()
        .zip(starts.iter().zip(goals))
        .map(|(p, (s, g))| {
            let mut rows = vec![[0.0, s.x, s.y, s.z]];
            for (t, &c) in p.cells.iter().enumerate() {
                let q = grid.centre(c);
                rows.push([(t + 1) as f32, q.x, q.y, q.z]);
            }
            let arrive = (p.cells.len() + 1) as f32;
            rows.push([arrive, g.x, g.y, g.z]);
            if arrive < steps {
                rows.push([steps, g.x, g.y, g.z]);
            }
            let raw = Trajectory::from_arrays(&rows)?;
            let scaled: Vec<[f32; 4]> = raw
                .resampled(segments)?
                .to_arrays()
                .into_iter()
                .map(|r| [r[0] * duration_s / steps, r[1], r[2], r[3]])
                .collect();
            Trajectory::from_arrays(&scaled)
        })
        .collect::<Result<_, _>>()?;
    Ok(Fleet { trajectories })
}

/// Runs attempt `k` of the run `cfg` (deterministic in `(cfg, k)`).
pub fn attempt(world: &GenerationWorld, cfg: &GenerationConfig, k: u64) -> Outcome {
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    rng.set_stream(k);
    let spec = FreeSpaceSpec {
        clearance_nu: cfg.sampling.clearance_nu,
        min_separation_nu: cfg.sampling.min_separation_nu,
        min_start_goal_nu: cfg.sampling.min_start_goal_nu,
        attempts_per_point: 10_000,
    };
    let Ok((starts, goals)) = sample_family(cfg.family, &world.exact, &world.scene.bounds, cfg.agents, &spec, &mut rng)
    else {
        return Outcome::Rejected(Rejection::Sampling);
    };
    let optimizer = Optimizer::new(&world.grid_sdf, &world.exact, world.scene.bounds, cfg.optimizer);
    let safety = cfg.thresholds.safety_distance_nu;
    let query = PathQuery {
        safety_nu: safety,
        shortcut_slack_nu: cfg.optimizer.env_margin_nu,
        max_expansions: cfg.max_expansions,
    };
    // Independent A* paths first: the shortest proposals; the optimizer separates agents.
    let independent: Option<Fleet> = starts
        .iter()
        .zip(&goals)
        .map(|(s, g)| {
            let path = plan_path(&world.occupancy, &world.exact, s, g, &query).ok()?;
            to_trajectory(&path, cfg.segments, cfg.duration_s).ok()
        })
        .collect::<Option<Vec<_>>>()
        .map(|trajectories| Fleet { trajectories });
    let Some(proposal) = independent else {
        return Outcome::Rejected(Rejection::Search);
    };
    let kept_proposals = cfg.proposals.then(|| proposal.trajectories.iter().map(Trajectory::to_arrays).collect());
    let mut refined = match optimizer.refine(&proposal, cfg.optimizer_steps) {
        Ok(r) => r,
        Err(_) => return Outcome::Rejected(Rejection::Environment),
    };
    // Agents that still meet: prioritized space-time proposals, which already keep them apart.
    if !refined.check.all_valid() && cfg.agents > 1 && refined.check.inter.iter().any(|&x| x) {
        let cells: Option<(Vec<_>, Vec<_>)> = starts
            .iter()
            .zip(&goals)
            .map(|(s, g)| {
                Some((
                    world.occupancy.entry_cell(s, &world.exact, safety)?,
                    world.occupancy.entry_cell(g, &world.exact, safety)?,
                ))
            })
            .collect::<Option<Vec<_>>>()
            .map(|v| v.into_iter().unzip());
        if let Some((sc, gc)) = cells
            && let Ok(paths) = prioritized(&world.occupancy, &sc, &gc, cfg.max_expansions)
            && let Ok(fleet) =
                spacetime_to_fleet(&world.occupancy, &paths, &starts, &goals, cfg.segments, cfg.duration_s)
            && let Ok(r) = optimizer.refine(&fleet, cfg.optimizer_steps)
            && r.check.all_valid()
        {
            refined = r;
        }
    }
    if !refined.check.all_valid() {
        let inter = refined.check.inter.iter().any(|&x| x);
        return Outcome::Rejected(if inter { Rejection::InterAgent } else { Rejection::Environment });
    }
    let p = |v: &Point| [v.x, v.y, v.z];
    Outcome::Accepted(Instance {
        starts: starts.iter().map(p).collect(),
        goals: goals.iter().map(p).collect(),
        trajectories: refined.fleet.trajectories.iter().map(Trajectory::to_arrays).collect(),
        proposals: kept_proposals,
    })
}

/// What a finished run reports (also `meta.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DatasetMeta {
    /// The configuration.
    pub config: GenerationConfig,
    /// Attempts made until enough fleets were accepted.
    pub attempts: usize,
    /// Rejections among those attempts, by reason.
    pub rejections: BTreeMap<String, usize>,
    /// Fleets per split.
    pub counts: SplitCounts,
}

fn chunk_path(partial: &Path, c: usize) -> PathBuf {
    partial.join(format!("chunk-{c:06}.cbor"))
}

/// Generates (or resumes, or confirms) the dataset of `cfg` in `out`; `progress` is told
/// the number of fleets accepted so far after each chunk.
pub fn generate(
    world: &GenerationWorld,
    cfg: &GenerationConfig,
    out: &Path,
    progress: &dyn Fn(usize),
) -> Result<DatasetMeta, DatasetError> {
    std::fs::create_dir_all(out).map_err(io(out))?;
    if let Some(meta) = finished_run(cfg, out)? {
        progress(meta.counts.total());
        return Ok(meta);
    }
    let partial = open_partial(cfg, out)?;
    let tally = run_attempts(world, cfg, &partial, progress)?;
    let meta =
        DatasetMeta { config: cfg.clone(), attempts: tally.attempts, rejections: tally.rejections, counts: cfg.counts };
    write_splits(&tally.accepted, cfg, out)?;
    let meta_json =
        serde_json::to_vec_pretty(&meta).map_err(|source| DatasetError::Serialize { what: "meta record", source })?;
    let meta_path = out.join("meta.json");
    write_atomic(&meta_path, &meta_json).map_err(io(&meta_path))?;
    std::fs::remove_dir_all(&partial).map_err(io(&partial))?;
    Ok(meta)
}

/// The finished dataset of `cfg` in `out`, if there is one (a `meta.json`, every split and
/// no `.partial/`); a `meta.json` of other arguments is refused.
fn finished_run(cfg: &GenerationConfig, out: &Path) -> Result<Option<DatasetMeta>, DatasetError> {
    let meta_path = out.join("meta.json");
    if !meta_path.exists() {
        return Ok(None);
    }
    let bytes = std::fs::read(&meta_path).map_err(io(&meta_path))?;
    let meta: DatasetMeta = serde_json::from_slice(&bytes)
        .map_err(|e| DatasetError::Corrupt { path: meta_path.clone(), source: Corruption::Meta(e) })?;
    if &meta.config != cfg {
        return Err(DatasetError::ConfigMismatch { path: out.to_owned() });
    }
    let complete = SPLITS.iter().all(|s| out.join(format!("{s}.safetensors")).exists());
    Ok((complete && !out.join(".partial").exists()).then_some(meta))
}

/// `out/.partial/`, created if need be, with `config.json` written on first use and
/// compared on every later one (a restart with other arguments is refused).
fn open_partial(cfg: &GenerationConfig, out: &Path) -> Result<PathBuf, DatasetError> {
    let config_json =
        serde_json::to_vec_pretty(cfg).map_err(|source| DatasetError::Serialize { what: "configuration", source })?;
    let partial = out.join(".partial");
    std::fs::create_dir_all(&partial).map_err(io(&partial))?;
    let config_path = partial.join("config.json");
    if config_path.exists() {
        if std::fs::read(&config_path).map_err(io(&config_path))? != config_json {
            return Err(DatasetError::ConfigMismatch { path: out.to_owned() });
        }
    } else {
        write_atomic(&config_path, &config_json).map_err(io(&config_path))?;
    }
    Ok(partial)
}

/// The attempts of a run, in attempt order, up to the one that completed the dataset.
struct Tally {
    /// The accepted fleets: train, then val, then test.
    accepted: Vec<Instance>,
    /// Attempts counted (accepted or rejected).
    attempts: usize,
    /// Rejections by reason (the reason's serialized name).
    rejections: BTreeMap<String, usize>,
}

impl Tally {
    /// Counts `outcomes` in order until `wanted` fleets are accepted.
    fn count(&mut self, outcomes: Vec<Outcome>, wanted: usize) {
        for o in outcomes {
            if self.accepted.len() == wanted {
                break;
            }
            self.attempts += 1;
            match o {
                Outcome::Accepted(i) => self.accepted.push(i),
                Outcome::Rejected(r) => {
                    let name =
                        serde_json::to_value(r).ok().and_then(|v| v.as_str().map(str::to_owned)).unwrap_or_default();
                    *self.rejections.entry(name).or_default() += 1;
                }
            }
        }
    }
}

/// Chunk after chunk until `cfg.counts` fleets are accepted (or too many attempts were
/// rejected); `progress` hears the accepted count after each chunk.
fn run_attempts(
    world: &GenerationWorld,
    cfg: &GenerationConfig,
    partial: &Path,
    progress: &dyn Fn(usize),
) -> Result<Tally, DatasetError> {
    let wanted = cfg.counts.total();
    let max_attempts = 50 * wanted + 10 * CHUNK_ATTEMPTS;
    let mut tally = Tally { accepted: Vec::with_capacity(wanted), attempts: 0, rejections: BTreeMap::new() };
    let mut chunk = 0usize;
    while tally.accepted.len() < wanted {
        if tally.attempts >= max_attempts {
            let Tally { accepted, attempts, rejections } = tally;
            return Err(DatasetError::TooManyRejections { attempts, accepted: accepted.len(), wanted, rejections });
        }
        tally.count(chunk_outcomes(world, cfg, partial, chunk)?, wanted);
        progress(tally.accepted.len());
        chunk += 1;
    }
    Ok(tally)
}

/// The outcomes of chunk `chunk`: read back if an earlier run finished it, else run in
/// parallel and written to `partial` atomically.
fn chunk_outcomes(
    world: &GenerationWorld,
    cfg: &GenerationConfig,
    partial: &Path,
    chunk: usize,
) -> Result<Vec<Outcome>, DatasetError> {
    let path = chunk_path(partial, chunk);
    if path.exists() {
        let bytes = std::fs::read(&path).map_err(io(&path))?;
        return ciborium::de::from_reader(bytes.as_slice())
            .map_err(|e| DatasetError::Corrupt { path: path.clone(), source: Corruption::Chunk(e) });
    }
    let first = (chunk * CHUNK_ATTEMPTS) as u64;
    let outcomes: Vec<Outcome> =
        (first..first + CHUNK_ATTEMPTS as u64).into_par_iter().map(|k| attempt(world, cfg, k)).collect();
    let mut bytes = Vec::new();
    ciborium::ser::into_writer(&outcomes, &mut bytes)
        .map_err(|source| DatasetError::EncodeChunk { path: path.clone(), source })?;
    write_atomic(&path, &bytes).map_err(io(&path))?;
    Ok(outcomes)
}

/// Writes `accepted` (in order) as `out/{train,val,test}.safetensors` of `cfg.counts` fleets.
fn write_splits(accepted: &[Instance], cfg: &GenerationConfig, out: &Path) -> Result<(), DatasetError> {
    let mut rest = accepted;
    for (split, n) in SPLITS.iter().zip(cfg.counts.as_array()) {
        let (mine, tail) = rest.split_at(n);
        rest = tail;
        let bytes = to_safetensors(mine, cfg, split)?;
        let split_path = out.join(format!("{split}.safetensors"));
        write_atomic(&split_path, &bytes).map_err(io(&split_path))?;
    }
    Ok(())
}

fn f32_bytes(values: impl Iterator<Item = f32>) -> Vec<u8> {
    values.flat_map(f32::to_le_bytes).collect()
}

fn to_safetensors(instances: &[Instance], cfg: &GenerationConfig, split: &str) -> Result<Vec<u8>, DatasetError> {
    // One metadata entry: safetensors writes its metadata map in hash order, so several
    // entries would make the bytes differ from run to run.
    let info = serde_json::json!({ "scene": cfg.env, "fingerprint": cfg.fingerprint, "split": split, "agents": cfg.agents, "segments": cfg.segments, "seed": cfg.seed, "generator_version": cfg.generator_version });
    // Every accepted fleet of such a run has its proposals; one without would make the
    // tensor too short, a layout error rather than a silently missing tensor.
    let extra = match cfg.proposals {
        true => {
            let values = instances.iter().flat_map(|i| i.proposals.iter().flatten().flatten().flatten().copied());
            vec![(PROPOSALS, vec![instances.len(), cfg.agents, cfg.segments + 1, 4], values.collect())]
        }
        false => Vec::new(),
    };
    fleets_to_safetensors(instances, cfg.segments + 1, &extra, &info)
}

/// Fleets in the dataset format (see the module doc), with optional extra float32 tensors
/// (name, shape, values) and the `ntm` metadata entry `info`. All fleets must have the
/// same agent count and `waypoints` rows per trajectory.
pub fn fleets_to_safetensors(
    instances: &[Instance],
    waypoints: usize,
    extra: &[(&str, Vec<usize>, Vec<f32>)],
    info: &serde_json::Value,
) -> Result<Vec<u8>, DatasetError> {
    use safetensors::tensor::{Dtype, TensorView};
    let m = instances.len();
    let n = instances.first().map_or(0, |i| i.starts.len());
    let starts = f32_bytes(instances.iter().flat_map(|i| i.starts.iter().flatten().copied()));
    let goals = f32_bytes(instances.iter().flat_map(|i| i.goals.iter().flatten().copied()));
    let trajectories = f32_bytes(instances.iter().flat_map(|i| i.trajectories.iter().flatten().flatten().copied()));
    let extra_bytes: Vec<Vec<u8>> = extra.iter().map(|(_, _, v)| f32_bytes(v.iter().copied())).collect();
    let err = DatasetError::Layout;
    let mut tensors = vec![
        ("starts", TensorView::new(Dtype::F32, vec![m, n, 3], &starts).map_err(err)?),
        ("goals", TensorView::new(Dtype::F32, vec![m, n, 3], &goals).map_err(err)?),
        ("trajectories", TensorView::new(Dtype::F32, vec![m, n, waypoints, 4], &trajectories).map_err(err)?),
    ];
    for ((name, shape, _), bytes) in extra.iter().zip(&extra_bytes) {
        tensors.push((name, TensorView::new(Dtype::F32, shape.clone(), bytes).map_err(err)?));
    }
    let metadata = std::collections::HashMap::from([("ntm".to_owned(), info.to_string())]);
    safetensors::tensor::serialize(tensors, Some(metadata)).map_err(err)
}

/// One split read back: `[M][N]` starts and goals, `[M][N]` trajectories.
#[derive(Clone, Debug, PartialEq)]
pub struct Split {
    /// Fleets.
    pub instances: Vec<Instance>,
    /// The `ntm` metadata entry.
    pub info: serde_json::Value,
}

/// Reads `DIR/<split>.safetensors` (a dataset's split: its `ntm` metadata entry is required).
pub fn read_split(dir: &Path, split: &str) -> Result<Split, DatasetError> {
    read_safetensors(&dir.join(format!("{split}.safetensors")), true)
}

/// Reads fleets from any file in the dataset format: the three tensors `starts`, `goals`
/// and `trajectories`, nothing else required, any number of waypoints. Its `ntm` metadata
/// entry, if there is one, is `info` (`Null` without).
pub fn read_fleets(path: &Path) -> Result<Split, DatasetError> {
    read_safetensors(path, false)
}

/// The reader of both: a file without the `ntm` metadata entry is refused (before its
/// tensors are looked at) when `info_required`.
fn read_safetensors(path: &Path, info_required: bool) -> Result<Split, DatasetError> {
    let bytes = std::fs::read(path).map_err(io(path))?;
    let corrupt = |source: Corruption| DatasetError::Corrupt { path: path.to_owned(), source };
    let st = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| corrupt(Corruption::Safetensors(e)))?;
    let (_, header) =
        safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| corrupt(Corruption::Safetensors(e)))?;
    let info = match header.metadata().as_ref().and_then(|m| m.get("ntm")) {
        Some(json) => serde_json::from_str(json).map_err(|e| corrupt(Corruption::Info(e)))?,
        None if info_required => return Err(corrupt(Corruption::NoInfo)),
        None => serde_json::Value::Null,
    };
    let tensor = |name: &'static str| -> Result<(Vec<usize>, Vec<f32>), DatasetError> {
        let t = st.tensor(name).map_err(|source| corrupt(Corruption::Tensor { name, source }))?;
        if t.dtype() != safetensors::Dtype::F32 {
            return Err(corrupt(Corruption::NotF32 { name }));
        }
        let values = t.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
        Ok((t.shape().to_vec(), values))
    };
    let (ss, starts) = tensor("starts")?;
    let (gs, goals) = tensor("goals")?;
    let (ts, trajectories) = tensor("trajectories")?;
    let shapes = || corrupt(Corruption::Shapes { starts: ss.clone(), goals: gs.clone(), trajectories: ts.clone() });
    let [m, n, 3] = ss[..] else { return Err(shapes()) };
    if gs != ss || ts.len() != 4 || ts[0] != m || ts[1] != n || ts[3] != 4 {
        return Err(shapes());
    }
    let w = ts[2];
    let proposals = match st.names().contains(&PROPOSALS) {
        true => {
            let (ps, values) = tensor(PROPOSALS)?;
            if ps != ts {
                return Err(corrupt(Corruption::ProposalShape { proposals: ps, trajectories: ts }));
            }
            Some(values)
        }
        false => None,
    };
    let rows = |values: &[f32], i: usize| -> Vec<Vec<[f32; 4]>> {
        (0..n).map(|a| (0..w).map(|j| [0, 1, 2, 3].map(|c| values[((i * n + a) * w + j) * 4 + c])).collect()).collect()
    };
    let instances = (0..m)
        .map(|i| Instance {
            starts: (0..n).map(|a| [0, 1, 2].map(|c| starts[(i * n + a) * 3 + c])).collect(),
            goals: (0..n).map(|a| [0, 1, 2].map(|c| goals[(i * n + a) * 3 + c])).collect(),
            trajectories: rows(&trajectories, i),
            proposals: proposals.as_deref().map(|p| rows(p, i)),
        })
        .collect();
    Ok(Split { instances, info })
}
