//! `ntm bench`: the paper's experiments regenerated on this machine, Tables 3 to 7:
//! - Table 3: single agents in Stonehenge — A*, "NeRF-Nav-like" (A* then the optimizer),
//!   NTM raw and refined.
//! - Table 4: eight agents in each scene — NTM against prioritized A*, ECBS, "EDG-like"
//!   and the ground truth.
//! - Table 5: computation time against the number of agents (Building Forest) — NTM's
//!   forward pass, NTM with refinement and the gate, ECBS up to 64 agents — and, at the
//!   sizes the model was measured at, the raw network's ICR / ECR / TD on ground truth of
//!   that size.
//! - Table 6: coordination (Building Forest) — NTM given each agent's own A* path, for
//!   fleets of every start/goal family (random and built to conflict) where those paths
//!   conflict.
//! - Table 7: the refinement ablation (Building Forest) — 0, 5 and 10 optimizer steps after
//!   NTM, and the paper-faithful full-attention network when one is bundled.
//!
//! [`run`] measures them all, [`markdown`] writes the report beside the paper's numbers,
//! [`plots`] its pictures.
//!
//! # Method
//! - Queries: fresh ground-truth fleets from the dataset generator (Alg. 3) with the
//!   bench's seed (Tables 5 and 6 seeds derived from it), so that every method answers the same
//!   start/goal sets and the ground truth is at hand. They are not the bundled models'
//!   training data (another seed). Table 5 draws ground truth of each size it measures the
//!   quality at ([`table5`]), bare start/goal sets beyond.
//! - Methods: prioritized space-time A*, ECBS (w = 1.5), "EDG-like" = ECBS then the
//!   optimizer, NTM raw (Alg. 1 on line proposals; in Table 6 on the given paths), NTM +
//!   10 refinement steps and the gate. A search that fails or exhausts its budget counts
//!   as a collision for every agent of the fleet, as in the paper.
//! - Metrics: ECR, ICR (per trajectory), TD (mean length) in the paper's waypoint mode and
//!   continuously; CT = median wall time per fleet (one warm-up first, all methods on the
//!   same thread count).

use std::time::Instant;

use ntm_common::metrics::{CheckMode, Metrics, Thresholds, evaluate};
use ntm_common::sampling::Family;
use ntm_common::stats::Spread;
use ntm_common::{Fleet, Point, Scene};
use serde::Serialize;

use crate::dataset::{
    DatasetError, GenerationConfig, GenerationWorld, Outcome, SplitCounts, attempt, spacetime_to_fleet,
};
use ntm_network::{COORDINATION_SUFFIX, Ntm, NtmError, bundled_weights, plan_and_refine, weights_dirs};
use ntm_planning::optimizer::{Optimizer, OptimizerConfig, Refined};
use ntm_planning::search::astar::{PathQuery, plan_path, to_trajectory};
use ntm_planning::search::ecbs::{EcbsConfig, ecbs};
use ntm_planning::search::prioritized::prioritized;

/// Why the bench could not run.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// A scene could not be loaded.
    #[error("cannot load scene '{env}'")]
    Scene {
        /// The scene asked for.
        env: String,
        /// Why it could not be loaded.
        #[source]
        source: ntm_common::scene::SceneError,
    },
    /// A scene's maps could not be built.
    #[error("cannot build the maps of scene '{env}'")]
    Maps {
        /// The scene.
        env: String,
        /// Why they could not be built.
        #[source]
        source: Box<DatasetError>,
    },
    /// No bundled model serves the scene with that many agents.
    #[error("no bundled model for {env} with {agents} agents")]
    NoBundledModel {
        /// The scene.
        env: String,
        /// The agents per query.
        agents: usize,
    },
    /// A model is missing or failed.
    #[error("model")]
    Model(#[from] NtmError),
    /// The generator produced a trajectory that is not one.
    #[error("a generated ground truth is invalid")]
    Trajectory(#[from] ntm_common::trajectory::TrajectoryError),
}

/// What to run.
#[derive(Clone, Debug, Serialize)]
pub struct BenchConfig {
    /// Scenes of Table 4.
    pub scenes: Vec<String>,
    /// Eight-agent fleets per scene (Tables 4 and 7).
    pub fleets: usize,
    /// Single-agent queries (Table 3).
    pub single_fleets: usize,
    /// Agent counts of Table 5.
    pub agent_counts: Vec<usize>,
    /// Repetitions per count in Table 5.
    pub repeats: usize,
    /// Largest agent count of Table 5 whose quality is measured (ground truth generated
    /// at that size: 0.2–1.1 s per fleet of 64 agents here, measured).
    pub quality_max_agents: usize,
    /// Seed of the queries.
    pub seed: u64,
}

impl BenchConfig {
    /// The full run, or the quick smoke run (minutes).
    pub fn new(quick: bool, seed: u64) -> Self {
        let scenes = ["stonehenge", "ice_forest", "building_forest"].map(String::from).to_vec();
        match quick {
            true => Self {
                scenes,
                fleets: 6,
                single_fleets: 8,
                agent_counts: vec![1, 8, 64],
                repeats: 3,
                quality_max_agents: 64,
                seed,
            },
            false => Self {
                scenes,
                fleets: 100,
                single_fleets: 128,
                agent_counts: vec![1, 8, 16, 32, 64, 256, 1024],
                repeats: 10,
                quality_max_agents: 64,
                seed,
            },
        }
    }
}

/// One row of Table 4.
#[derive(Clone, Debug, Serialize)]
pub struct MethodRow {
    /// The method.
    pub method: String,
    /// The paper's waypoint metrics.
    pub waypoints: Metrics,
    /// The continuous ones.
    pub continuous: Metrics,
    /// Mean travel distance over the ground truth's.
    pub td_over_gt: f64,
    /// Fleets the method failed on (counted as collisions).
    pub failures: usize,
    /// Wall time per fleet (s).
    pub ct_s: Option<Spread>,
}

/// Table 4 for one scene.
#[derive(Clone, Debug, Serialize)]
pub struct SceneTable {
    /// The scene.
    pub env: String,
    /// Fleets (of eight agents).
    pub fleets: usize,
    /// One row per method, ground truth first.
    pub rows: Vec<MethodRow>,
    /// Per method, its answer to the first query (for pictures).
    #[serde(skip)]
    pub examples: Vec<(String, Fleet)>,
}

/// One row of Table 5.
#[derive(Clone, Debug, Serialize)]
pub struct TimingRow {
    /// Agents per query.
    pub agents: usize,
    /// Queries (start/goal sets) drawn at this size.
    pub fleets: usize,
    /// NTM forward (s), if the model takes that many agents.
    pub ntm_s: Option<Spread>,
    /// NTM + 10 refinement steps + gate (s).
    pub ntm_refined_s: Option<Spread>,
    /// ECBS (s), successful or not.
    pub ecbs_s: Option<Spread>,
    /// ECBS failures (budget exhausted) among the repetitions.
    pub ecbs_failures: usize,
    /// Quality on ground-truth fleets of this size, when measured: the ground truth, NTM
    /// raw (Alg. 1 on lines) and NTM + 10 refinement steps and the gate; empty otherwise.
    pub quality: Vec<MethodRow>,
    /// Why a column is empty.
    pub note: String,
}

/// One row of the clearing table beside Table 6: from the same conflicting inputs to a
/// fleet that passes the safety gate, optimizer steps (each followed by the gate's checks)
/// until it passes, at most [`CLEAR_STEPS`].
#[derive(Clone, Debug, Serialize)]
pub struct ClearingRow {
    /// The method: the optimizer alone, or the network first.
    pub method: String,
    /// Fleets tried.
    pub fleets: usize,
    /// Fleets that passed the gate within [`CLEAR_STEPS`].
    pub valid: usize,
    /// Optimizer steps per fleet (a fleet that never passed counts its whole budget).
    pub steps: Option<Spread>,
    /// Wall time per fleet (s), the network's forward included.
    pub wall_s: Option<Spread>,
}

/// Everything `ntm bench` measured.
#[derive(Clone, Debug, Serialize)]
pub struct BenchReport {
    /// The configuration.
    pub config: BenchConfig,
    /// Threads rayon used.
    pub threads: usize,
    /// Table 3 (single agents, Stonehenge).
    pub table3: SceneTable,
    /// Table 4.
    pub table4: Vec<SceneTable>,
    /// Table 5 (Building Forest).
    pub table5: Vec<TimingRow>,
    /// Table 6 (coordination, Building Forest).
    pub table6: SceneTable,
    /// Beside Table 6: time to a gate-valid fleet, the optimizer alone and after the network.
    pub clearing: Vec<ClearingRow>,
    /// Table 7 (refinement ablation, Building Forest).
    pub table7: SceneTable,
}

const ECBS: EcbsConfig = EcbsConfig { w: 1.5, max_high_level_nodes: 1_000, max_low_level_expansions: 200_000 };
const REFINE_STEPS: usize = 10;
/// The optimizer's step budget per fleet in the clearing table.
pub const CLEAR_STEPS: usize = 600;
/// File-name suffix of a bundled paper-faithful (full-attention) checkpoint.
const FULL_ATTENTION: &str = "full_attention";

/// The bundled model of `env` for `agents` agents, loaded for `world`'s scene.
fn bundled_model(env: &str, agents: usize, world: &GenerationWorld) -> Result<Ntm, BenchError> {
    let path =
        bundled_weights(env, agents).ok_or_else(|| BenchError::NoBundledModel { env: env.to_owned(), agents })?;
    Ok(Ntm::load(&path, &world.scene)?)
}

/// The bundled `{env}-agents8-{suffix}` model, if there is one.
fn bundled_variant(env: &str, suffix: &str, world: &GenerationWorld) -> Result<Option<Ntm>, BenchError> {
    let path =
        weights_dirs().into_iter().map(|d| d.join(format!("{env}-agents8-{suffix}.safetensors"))).find(|p| p.exists());
    Ok(path.map(|p| Ntm::load(&p, &world.scene)).transpose()?)
}

fn world_for(
    env: &str,
    agents: usize,
    fleets: usize,
    seed: u64,
) -> Result<(GenerationWorld, GenerationConfig), BenchError> {
    let scene = Scene::load(env).map_err(|source| BenchError::Scene { env: env.to_owned(), source })?;
    let cfg = GenerationConfig::new(env, &scene, agents, SplitCounts { train: 0, val: 0, test: fleets }, seed);
    let world =
        GenerationWorld::new(scene, &cfg).map_err(|e| BenchError::Maps { env: env.to_owned(), source: Box::new(e) })?;
    Ok((world, cfg))
}

/// A query and its ground truth: starts, goals (nu) and the ground-truth fleet.
type Query = (Vec<Point>, Vec<Point>, Fleet);

/// Ground-truth fleets from consecutive attempts of the generator.
fn queries(world: &GenerationWorld, cfg: &GenerationConfig, n: usize) -> Result<Vec<Query>, BenchError> {
    let mut out = Vec::with_capacity(n);
    let mut k = 0u64;
    while out.len() < n && k < 50 * n as u64 + 50 {
        if let Outcome::Accepted(inst) = attempt(world, cfg, k) {
            let fleet = inst.ground_truth()?;
            out.push((
                inst.starts.iter().map(|p| Point::from(*p)).collect(),
                inst.goals.iter().map(|p| Point::from(*p)).collect(),
                fleet,
            ));
        }
        k += 1;
    }
    Ok(out)
}

/// Metrics of `fleets` where `None` (a failed method) counts every agent as colliding.
fn row(
    method: &str,
    world: &GenerationWorld,
    th: &Thresholds,
    fleets: &[Option<Fleet>],
    agents: usize,
    gt_td: f64,
    ct: Vec<f64>,
) -> MethodRow {
    let ok: Vec<Fleet> = fleets.iter().flatten().cloned().collect();
    let failures = fleets.len() - ok.len();
    let total = fleets.len() * agents;
    let with_failures = |mut m: Metrics| {
        let (ecr_n, icr_n) = (m.ecr * m.trajectories as f64, m.icr * m.trajectories as f64);
        let failed = (failures * agents) as f64;
        if total > 0 {
            m.ecr = (ecr_n + failed) / total as f64;
            m.icr = (icr_n + failed) / total as f64;
        }
        m.trajectories = total;
        m
    };
    let eval = |mode| with_failures(evaluate(&ok, &world.exact, &world.scene.bounds, th, mode, None));
    let continuous = eval(CheckMode::Continuous);
    MethodRow {
        method: method.to_owned(),
        waypoints: eval(CheckMode::Waypoints),
        td_over_gt: if gt_td > 0.0 { continuous.td_nu / gt_td } else { 0.0 },
        continuous,
        failures,
        ct_s: Spread::of(&ct),
    }
}

fn timed<T>(f: impl FnOnce() -> T) -> (T, f64) {
    let t = Instant::now();
    let out = f();
    (out, t.elapsed().as_secs_f64())
}

/// The multi-agent search baselines of Table 4.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum FleetSearch {
    /// Prioritized space-time A*.
    Prioritized,
    /// ECBS with the suboptimality bound [`ECBS`] sets.
    Ecbs,
}

fn search_fleet(
    world: &GenerationWorld,
    cfg: &GenerationConfig,
    starts: &[Point],
    goals: &[Point],
    search: FleetSearch,
) -> Option<Fleet> {
    let safety = cfg.thresholds.safety_distance_nu;
    let cells = |pts: &[Point]| -> Option<Vec<u32>> {
        pts.iter().map(|p| world.occupancy.entry_cell(p, &world.exact, safety)).collect()
    };
    let (sc, gc) = (cells(starts)?, cells(goals)?);
    let paths = match search {
        FleetSearch::Ecbs => ecbs(&world.occupancy, &sc, &gc, &ECBS).ok()?.0,
        FleetSearch::Prioritized => prioritized(&world.occupancy, &sc, &gc, cfg.max_expansions).ok()?,
    };
    spacetime_to_fleet(&world.occupancy, &paths, starts, goals, cfg.segments, cfg.duration_s).ok()
}

/// A method under test: start and goal sets in, a fleet out (`None`: it failed).
type Method<'m> = Box<dyn Fn(&[Point], &[Point]) -> Option<Fleet> + 'm>;

/// NTM on line proposals, then `steps` optimizer steps and the gate (Alg. 1 with its step).
fn ntm_refined<'m>(ntm: &'m Ntm, refiner: &'m Optimizer<'m>, steps: usize) -> Method<'m> {
    Box::new(move |s, g| {
        let lines = Fleet::lines(s, g, ntm.meta().model.waypoints - 1, ntm.meta().model.duration_s).ok()?;
        plan_and_refine(ntm, refiner, &lines, steps).ok().map(|p| p.refined)
    })
}

/// The ground truth's row, then one row per method on the same queries (one warm-up each).
fn measure(
    world: &GenerationWorld,
    th: &Thresholds,
    qs: &[Query],
    agents: usize,
    methods: &[(String, Method)],
) -> (Vec<MethodRow>, Vec<(String, Fleet)>) {
    let gt: Vec<Option<Fleet>> = qs.iter().map(|(_, _, f)| Some(f.clone())).collect();
    let gt_fleets: Vec<Fleet> = gt.iter().flatten().cloned().collect();
    let gt_td = evaluate(&gt_fleets, &world.exact, &world.scene.bounds, th, CheckMode::Continuous, None).td_nu;
    let mut rows = vec![row("ground truth", world, th, &gt, agents, gt_td, Vec::new())];
    let mut examples: Vec<(String, Fleet)> =
        qs.first().map(|q| ("ground truth".to_owned(), q.2.clone())).into_iter().collect();
    for (name, method) in methods {
        if let Some((s, g, _)) = qs.first() {
            let _ = method(s, g);
        }
        let (fleets, ct): (Vec<Option<Fleet>>, Vec<f64>) = qs.iter().map(|(s, g, _)| timed(|| method(s, g))).unzip();
        if let Some(Some(f)) = fleets.first() {
            examples.push((name.clone(), f.clone()));
        }
        rows.push(row(name, world, th, &fleets, agents, gt_td, ct));
    }
    (rows, examples)
}

/// Table 3: single agents in Stonehenge — A*, NeRF-Nav-like (A* + optimizer), NTM.
pub fn table3(config: &BenchConfig) -> Result<SceneTable, BenchError> {
    let env = "stonehenge";
    let (world, cfg) = world_for(env, 1, config.single_fleets, config.seed)?;
    let th = cfg.thresholds;
    let ntm = bundled_model(env, 1, &world)?;
    let qs = queries(&world, &cfg, config.single_fleets)?;
    let optimizer = Optimizer::new(&world.grid_sdf, &world.exact, world.scene.bounds, cfg.optimizer);
    let refiner = Optimizer::new(ntm.grid_sdf(), &world.exact, world.scene.bounds, OptimizerConfig::refinement(th));
    let q = PathQuery {
        safety_nu: th.safety_distance_nu,
        shortcut_slack_nu: cfg.optimizer.env_margin_nu,
        max_expansions: cfg.max_expansions,
    };
    let astar_fleet = |s: &[Point], g: &[Point]| -> Option<Fleet> {
        let path = plan_path(&world.occupancy, &world.exact, s.first()?, g.first()?, &q).ok()?;
        Some(Fleet { trajectories: vec![to_trajectory(&path, cfg.segments, cfg.duration_s).ok()?] })
    };
    let methods: Vec<(String, Method)> = vec![
        ("A*".into(), Box::new(astar_fleet)),
        (
            "NeRF-Nav-like (A* + optimizer)".into(),
            Box::new(|s, g| optimizer.refine(&astar_fleet(s, g)?, cfg.optimizer_steps).ok().map(|r| r.fleet)),
        ),
        ("NTM (raw)".into(), Box::new(|s, g| ntm.plan(s, g).ok())),
        (format!("NTM + {REFINE_STEPS} refinement steps"), ntm_refined(&ntm, &refiner, REFINE_STEPS)),
    ];
    let (rows, examples) = measure(&world, &th, &qs, 1, &methods);
    Ok(SceneTable { env: env.to_owned(), fleets: qs.len(), rows, examples })
}

/// Table 6: coordination on Building Forest. Queries of every start/goal family
/// ([`Family::Mixed`]: the paper's random sets and those built to conflict). Inputs: each
/// agent's own A* path (planned alone, the paper's "trajectories created by other
/// methods"), kept only for fleets where they conflict; then NTM in coordination mode
/// (those trajectories in place of lines), raw and with 10 refinement steps.
pub fn table6(config: &BenchConfig) -> Result<(SceneTable, Vec<ClearingRow>), BenchError> {
    let env = "building_forest";
    let (world, cfg) = world_for(env, 8, config.fleets, config.seed ^ 0x6)?;
    let cfg = GenerationConfig { family: Family::Mixed, ..cfg };
    let th = cfg.thresholds;
    let ntm = bundled_model(env, 8, &world)?;
    let refiner = Optimizer::new(ntm.grid_sdf(), &world.exact, world.scene.bounds, OptimizerConfig::refinement(th));
    let (w, duration_s) = (ntm.meta().model.waypoints, ntm.meta().model.duration_s);
    let q = PathQuery { safety_nu: th.safety_distance_nu, shortcut_slack_nu: 0.0, max_expansions: cfg.max_expansions };
    let independent = |s: &[Point], g: &[Point]| -> Option<Fleet> {
        let trajectories = s
            .iter()
            .zip(g)
            .map(|(a, b)| {
                to_trajectory(&plan_path(&world.occupancy, &world.exact, a, b, &q).ok()?, w - 1, duration_s).ok()
            })
            .collect::<Option<Vec<_>>>()?;
        Some(Fleet { trajectories })
    };
    // Fleets whose independent paths conflict: the coordination problems.
    let inputs: Vec<(Query, Fleet)> = queries(&world, &cfg, 4 * config.fleets)?
        .into_iter()
        .filter_map(|qr| {
            let f = independent(&qr.0, &qr.1)?;
            let c = ntm_common::metrics::check_fleet(&f, &world.exact, &world.scene.bounds, &th, CheckMode::Continuous);
            (!c.pairs.is_empty()).then_some((qr, f))
        })
        .take(config.fleets)
        .collect();
    let qs: Vec<Query> = inputs.iter().map(|(qr, _)| qr.clone()).collect();
    let input_of = |s: &[Point]| inputs.iter().find(|(qr, _)| qr.0.as_slice() == s).map(|(_, f)| f.clone());
    let coordination = bundled_variant(env, COORDINATION_SUFFIX, &world)?;
    let models: Vec<(&str, &Ntm)> = std::iter::once(("NTM", &ntm))
        .chain(coordination.as_ref().map(|m| ("NTM trained for coordination", m)))
        .collect();
    let mut methods: Vec<(String, Method)> =
        vec![("before: independent A* paths".into(), Box::new(|s: &[Point], _: &[Point]| input_of(s)))];
    let (refiner_ref, input_ref) = (&refiner, &input_of);
    for &(name, model) in &models {
        methods.push((format!("after: {name} (raw)"), Box::new(move |s, _| model.coordinate(&input_ref(s)?).ok())));
        methods.push((
            format!("after: {name} + {REFINE_STEPS} refinement steps"),
            Box::new(move |s, _| {
                plan_and_refine(model, refiner_ref, &input_ref(s)?, REFINE_STEPS).ok().map(|p| p.refined)
            }),
        ));
    }
    let (rows, examples) = measure(&world, &th, &qs, 8, &methods);
    let given: Vec<Fleet> = inputs.iter().map(|(_, f)| f.clone()).collect();
    let mut clearing = vec![clearing_row("optimizer alone", &given, |f| refiner.refine(f, CLEAR_STEPS).ok())];
    for &(name, model) in &models {
        clearing.push(clearing_row(&format!("{name}, then the optimizer"), &given, |f| {
            plan_and_refine(model, &refiner, f, CLEAR_STEPS).ok().map(|p| Refined {
                fleet: p.refined,
                check: p.check,
                steps: p.steps,
            })
        }));
    }
    Ok((SceneTable { env: env.to_owned(), fleets: qs.len(), rows, examples }, clearing))
}

/// One clearing row: `method` on every input (one warm-up first), its steps and wall time.
fn clearing_row(method: &str, inputs: &[Fleet], run: impl Fn(&Fleet) -> Option<Refined>) -> ClearingRow {
    if let Some(f) = inputs.first() {
        let _ = run(f);
    }
    let (mut steps, mut wall_s, mut valid) = (Vec::new(), Vec::new(), 0);
    for f in inputs {
        let (r, s) = timed(|| run(f));
        let passed = r.as_ref().is_some_and(|r| r.check.all_valid());
        valid += usize::from(passed);
        steps.push(r.filter(|_| passed).map_or(CLEAR_STEPS, |r| r.steps) as f64);
        wall_s.push(s);
    }
    ClearingRow {
        method: method.to_owned(),
        fleets: inputs.len(),
        valid,
        steps: Spread::of(&steps),
        wall_s: Spread::of(&wall_s),
    }
}

/// Table 7: the refinement ablation on Building Forest (0, 5, 10 optimizer steps).
pub fn table7(config: &BenchConfig) -> Result<SceneTable, BenchError> {
    let env = "building_forest";
    let (world, cfg) = world_for(env, 8, config.fleets, config.seed)?;
    let th = cfg.thresholds;
    let ntm = bundled_model(env, 8, &world)?;
    let qs = queries(&world, &cfg, config.fleets)?;
    let refiner = Optimizer::new(ntm.grid_sdf(), &world.exact, world.scene.bounds, OptimizerConfig::refinement(th));
    // The paper-faithful network (one token per waypoint, full attention), when bundled.
    let full = bundled_variant(env, FULL_ATTENTION, &world)?;
    let mut methods: Vec<(String, Method)> = [0, 5, 10]
        .into_iter()
        .map(|k| (format!("NTM + {k} refinement steps"), ntm_refined(&ntm, &refiner, k)))
        .collect();
    if let Some(full) = &full {
        for k in [0, REFINE_STEPS] {
            methods.push((format!("full attention (paper-faithful) + {k} steps"), ntm_refined(full, &refiner, k)));
        }
    }
    let (rows, examples) = measure(&world, &th, &qs, 8, &methods);
    Ok(SceneTable { env: env.to_owned(), fleets: qs.len(), rows, examples })
}

/// Table 4 for `env`.
pub fn table4(env: &str, config: &BenchConfig) -> Result<SceneTable, BenchError> {
    let (world, cfg) = world_for(env, 8, config.fleets, config.seed)?;
    let th = cfg.thresholds;
    let ntm = bundled_model(env, 8, &world)?;
    let qs = queries(&world, &cfg, config.fleets)?;
    let optimizer = Optimizer::new(&world.grid_sdf, &world.exact, world.scene.bounds, cfg.optimizer);
    let refiner = Optimizer::new(ntm.grid_sdf(), &world.exact, world.scene.bounds, OptimizerConfig::refinement(th));
    let methods: Vec<(String, Method)> = vec![
        ("prioritized A*".into(), Box::new(|s, g| search_fleet(&world, &cfg, s, g, FleetSearch::Prioritized))),
        ("ECBS (w = 1.5)".into(), Box::new(|s, g| search_fleet(&world, &cfg, s, g, FleetSearch::Ecbs))),
        (
            "EDG-like (ECBS + optimizer)".into(),
            Box::new(|s, g| {
                let f = search_fleet(&world, &cfg, s, g, FleetSearch::Ecbs)?;
                optimizer.refine(&f, cfg.optimizer_steps).ok().map(|r| r.fleet)
            }),
        ),
        ("NTM (raw)".into(), Box::new(|s, g| ntm.plan(s, g).ok())),
        (format!("NTM + {REFINE_STEPS} refinement steps"), ntm_refined(&ntm, &refiner, REFINE_STEPS)),
    ];
    let (rows, examples) = measure(&world, &th, &qs, 8, &methods);
    Ok(SceneTable { env: env.to_owned(), fleets: qs.len(), rows, examples })
}

/// Table 5 on Building Forest: wall time per query against the number of agents and, up to
/// [`BenchConfig::quality_max_agents`] (and the model's `n_max`), the quality of the raw
/// network and of NTM + 10 steps on ground-truth fleets of that size.
///
/// Sizes with quality draw their queries from the generator (Alg. 3, the paper's random
/// start/goal family; the same free-space sampling as the eight-agent fleets: clearance
/// 0.05 nu, starts and goals 0.1 nu apart, a fleet that cannot be drawn or planned is
/// rejected and the next one tried); larger sizes draw bare start/goal sets, timed only.
pub fn table5(config: &BenchConfig) -> Result<Vec<TimingRow>, BenchError> {
    use rand::SeedableRng;
    let env = "building_forest";
    // Another seed than Table 4's, whose eight-agent fleets would otherwise come back.
    let (world, cfg) = world_for(env, 8, 1, config.seed ^ 0x5)?;
    let th = cfg.thresholds;
    let ntm = bundled_model(env, 8, &world)?;
    let refiner = Optimizer::new(ntm.grid_sdf(), &world.exact, world.scene.bounds, OptimizerConfig::refinement(th));
    let (w, duration_s) = (ntm.meta().model.waypoints, ntm.meta().model.duration_s);
    let mut rows = Vec::new();
    for &n in &config.agent_counts {
        let fits = n <= ntm.meta().n_max;
        let mut notes = Vec::new();
        let (sets, quality) = if fits && n <= config.quality_max_agents {
            let qs = queries(&world, &GenerationConfig { agents: n, ..cfg.clone() }, config.repeats)?;
            let methods: Vec<(String, Method)> = vec![
                ("NTM (raw)".into(), Box::new(|s, g| ntm.plan(s, g).ok())),
                (format!("NTM + {REFINE_STEPS} refinement steps"), ntm_refined(&ntm, &refiner, REFINE_STEPS)),
            ];
            let (quality, _) = measure(&world, &th, &qs, n, &methods);
            (qs.into_iter().map(|(s, g, _)| (s, g)).collect(), quality)
        } else {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(config.seed ^ n as u64);
            let spec = ntm_common::sampling::FreeSpaceSpec::default();
            let sets: Vec<(Vec<Point>, Vec<Point>)> = (0..config.repeats)
                .filter_map(|_| {
                    ntm_common::sampling::sample_start_goal_sets(&world.exact, &world.scene.bounds, n, &spec, &mut rng)
                        .ok()
                })
                .collect();
            notes.push(match fits {
                true => format!("quality not measured above {} agents (this run's setting)", config.quality_max_agents),
                false => format!(
                    "NTM: beyond the {} agents it was measured at (its n_max): forward timed only, no refinement",
                    ntm.meta().n_max
                ),
            });
            (sets, Vec::new())
        };
        let (mut net, mut refined, mut searched, mut failures) = (Vec::new(), Vec::new(), Vec::new(), 0);
        for (k, (s, g)) in sets.iter().enumerate() {
            let Ok(lines) = Fleet::lines(s, g, w - 1, duration_s) else { continue };
            let (_, t) = timed(|| ntm.infer_any(&lines.trajectories));
            if k > 0 || sets.len() == 1 {
                net.push(t);
            }
            if fits && quality.is_empty() {
                let (_, t) = timed(|| plan_and_refine(&ntm, &refiner, &lines, REFINE_STEPS));
                if k > 0 || sets.len() == 1 {
                    refined.push(t);
                }
            }
            if n <= ECBS_MAX_AGENTS {
                let (f, t) = timed(|| search_fleet(&world, &cfg, s, g, FleetSearch::Ecbs));
                searched.push(t);
                failures += usize::from(f.is_none());
            }
        }
        if n > ECBS_MAX_AGENTS {
            notes.push(format!("ECBS: not run above {ECBS_MAX_AGENTS} agents (a cap of this bench; not measured)"));
        }
        if sets.len() < config.repeats {
            notes.push(format!("{} of {} start/goal sets could be drawn", sets.len(), config.repeats));
        }
        rows.push(TimingRow {
            agents: n,
            fleets: sets.len(),
            ntm_s: Spread::of(&net),
            ntm_refined_s: quality.get(2).map_or_else(|| Spread::of(&refined), |r| r.ct_s),
            ecbs_s: Spread::of(&searched),
            ecbs_failures: failures,
            quality,
            note: notes.join("; "),
        });
    }
    Ok(rows)
}

/// Most agents ECBS is asked to plan in Table 5.
const ECBS_MAX_AGENTS: usize = 64;

/// Runs everything in `config`; `progress` hears what is being done.
pub fn run(config: &BenchConfig, progress: &dyn Fn(&str)) -> Result<BenchReport, BenchError> {
    progress("table 3: stonehenge, single agents");
    let table3 = table3(config)?;
    let mut table4s = Vec::new();
    for env in &config.scenes {
        progress(&format!("table 4: {env}"));
        table4s.push(table4(env, config)?);
    }
    progress("table 5: building_forest");
    let table5 = table5(config)?;
    progress("table 6: coordination, building_forest");
    let (table6, clearing) = table6(config)?;
    progress("table 7: refinement ablation, building_forest");
    let table7 = table7(config)?;
    Ok(BenchReport {
        config: config.clone(),
        threads: rayon::current_num_threads(),
        table3,
        table4: table4s,
        table5,
        table6,
        clearing,
        table7,
    })
}

fn ms(s: &Option<Spread>) -> String {
    match s {
        Some(s) => format!("{:.2} ({:.2}–{:.2})", s.p50 * 1e3, s.p10 * 1e3, s.p90 * 1e3),
        None => "—".into(),
    }
}

/// The report as Markdown.
pub fn markdown(r: &BenchReport, machine: &str) -> String {
    use std::fmt::Write as _;
    let mut out = String::new();
    let _ = writeln!(out, "# ntm bench\n");
    let _ = writeln!(
        out,
        "Machine: {machine}; rayon threads: {}. Seed {}. CT: median wall time per query (ms, p10–p90), after a warm-up.",
        r.threads, r.config.seed
    );
    let _ = writeln!(
        out,
        "ECR/ICR per trajectory; failed searches count every agent as colliding (the paper's rule). \
         `wp` = the paper's waypoint metrics, `cont` = continuous.\n"
    );
    let _ = writeln!(out, "## Table 3 — single agents, {} ({} queries)\n", r.table3.env, r.table3.fleets);
    method_table(&mut out, &r.table3, PAPER_TABLE3);
    for t in &r.table4 {
        let _ = writeln!(out, "## Table 4 — {} ({} fleets of 8 agents)\n", t.env, t.fleets);
        method_table(&mut out, t, PAPER_TABLE4.iter().find(|(e, _)| *e == t.env).map_or("", |(_, p)| p));
    }
    let _ = writeln!(out, "## Table 5 — computation time and quality against agents (building_forest)\n");
    let _ = writeln!(
        out,
        "| agents | fleets | NTM forward ms | raw ICR wp / cont | raw ECR wp / cont | raw TD / GT | NTM + 10 steps ms | refined ICR / ECR cont | ECBS ms | ECBS failures | note |"
    );
    let _ = writeln!(out, "|---|---|---|---|---|---|---|---|---|---|---|");
    for row in &r.table5 {
        let (raw, refined) = (row.quality.get(1), row.quality.get(2));
        let dash = || "—".to_owned();
        let modes = |pick: fn(&Metrics) -> f64| {
            raw.map_or_else(dash, |m| format!("{:.3} / {:.3}", pick(&m.waypoints), pick(&m.continuous)))
        };
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            row.agents,
            row.fleets,
            ms(&row.ntm_s),
            modes(|m| m.icr),
            modes(|m| m.ecr),
            raw.map_or_else(dash, |m| format!("{:.3}", m.td_over_gt)),
            ms(&row.ntm_refined_s),
            refined.map_or_else(dash, |m| format!("{:.3} / {:.3}", m.continuous.icr, m.continuous.ecr)),
            ms(&row.ecbs_s),
            row.ecbs_failures,
            row.note
        );
    }
    let _ = writeln!(out, "\n{PAPER_TABLE5}\n");
    let _ = writeln!(
        out,
        "## Table 6 — coordination, {} ({} conflicting fleets of 8 agents, every start/goal family)\n",
        r.table6.env, r.table6.fleets
    );
    method_table(&mut out, &r.table6, PAPER_TABLE6);
    let _ = writeln!(
        out,
        "### Beside Table 6 — to a gate-valid fleet from the same inputs (optimizer steps of the refinement, at most {CLEAR_STEPS})\n"
    );
    let _ = writeln!(out, "| method | valid fleets | steps p50 | steps p90 | wall ms p50 | wall ms p90 |");
    let _ = writeln!(out, "|---|---|---|---|---|---|");
    for c in &r.clearing {
        let (st, wl) = (c.steps.as_ref(), c.wall_s.as_ref());
        let _ = writeln!(
            out,
            "| {} | {} / {} | {} | {} | {} | {} |",
            c.method,
            c.valid,
            c.fleets,
            st.map_or("—".into(), |s| format!("{:.0}", s.p50)),
            st.map_or("—".into(), |s| format!("{:.0}", s.p90)),
            wl.map_or("—".into(), |s| format!("{:.1}", s.p50 * 1e3)),
            wl.map_or("—".into(), |s| format!("{:.1}", s.p90 * 1e3)),
        );
    }
    if let Some((alone, nets)) = r.clearing.split_first() {
        let _ = writeln!(out);
        for net in nets {
            if let (Some(a), Some(n), Some(aw), Some(nw)) = (alone.steps, net.steps, alone.wall_s, net.wall_s) {
                let _ = writeln!(
                    out,
                    "{}: {:.1}x fewer steps and {:.1}x less wall time than the optimizer alone at the median (a median of 0 steps counted as 1; the issue's bar: 5x and 3x).\n",
                    net.method,
                    a.p50 / n.p50.max(1.0),
                    aw.p50 / nw.p50.max(1e-9)
                );
            }
        }
    }
    let _ =
        writeln!(out, "## Table 7 — refinement ablation, {} ({} fleets of 8 agents)\n", r.table7.env, r.table7.fleets);
    method_table(&mut out, &r.table7, PAPER_TABLE7);
    let _ = writeln!(
        out,
        "Pictures beside this report: `trajectories-<scene>.png` (NTM + 10 steps, first query), `metrics-<scene>.png`, `ct_vs_agents.png`."
    );
    out
}

const PAPER_TABLE3: &str = "Paper (128 queries): NeRF-Nav ECR 0.0653, TD 1.2567, CT 2.0 s; A* ECR 0.104, TD 1.098, \
     CT 0.184 s; NTM ECR 0.054, TD 1.1448, CT 0.0025 s; ground truth TD 1.1011.";

/// The paper's Table 4 (ICR, ECR, TD in its units, CT), per scene.
const PAPER_TABLE4: [(&str, &str); 3] = [
    (
        "stonehenge",
        "Paper: EDG ICR 0.048, ECR 0.312, TD 1.705, CT 0.017 s; ECBS 0.088 / 0.325 / 1.992 / 0.21 s; \
         NTM 0.032 / 0.027 / 1.877 / 0.0025 s; ground truth TD 1.598.",
    ),
    (
        "ice_forest",
        "Paper: EDG ICR 0.033, ECR 0.146, TD 5.717, CT 0.022 s; ECBS 0.0412 / 0.187 / 5.871 / 0.32 s; \
         NTM 0.022 / 0.0 / 5.179 / 0.0021 s; ground truth 0.004 / 0.004 / 5.109.",
    ),
    (
        "building_forest",
        "Paper: EDG ICR 0.0521, ECR 0.083, TD 1.115, CT 0.042 s; ECBS 0.121 / 0.107 / 1.219 / 0.35 s; \
         NTM 0.024 / 0.012 / 0.994 / 0.0025 s; ground truth 0.009 / 0.003 / 0.924.",
    ),
];

const PAPER_TABLE5: &str = "Paper (a GPU): CT 2.53 ms for one agent, 2.58 ms for eight, 2.72 ms for 64 (\"collision-free\" \
     at 64, no rates given); the CT here is this machine's CPU. Quality: the ground truth generated at each size (Alg. 3, \
     the paper's random starts and goals), NTM given straight lines (Alg. 1); the issue's bar: raw ICR and ECR ≤ 0.03 \
     (continuous) at 64 agents.";

const PAPER_TABLE6: &str = "Paper (Building Forest, 61 conflicting batches): before ICR 0.8688, ECR 0.1475; after \
     coordination ICR 0.0164, ECR 0.0328.";

const PAPER_TABLE7: &str = "Paper (Building Forest): before optimization ICR 0.024, ECR 0.012, TD 0.994, CT 0.0025 s; \
     five steps 0.021 / 0.009 / 0.962 / 0.1652 s; ten steps 0.018 / 0.005 / 0.943 / 0.3207 s.";

/// One method table (ICR and ECR in both modes, TD, flyability, failures, CT), then the
/// paper's numbers.
fn method_table(out: &mut String, t: &SceneTable, paper: &str) {
    use std::fmt::Write as _;
    let _ = writeln!(
        out,
        "| method | ICR wp | ECR wp | ICR cont | ECR cont | TD nu | TD / GT | max acc p50 / worst nu/s² | cut worst nu | jerk nu/s³ | failures | CT ms |"
    );
    let _ = writeln!(out, "|---|---|---|---|---|---|---|---|---|---|---|---|");
    for m in &t.rows {
        let _ = writeln!(
            out,
            "| {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} / {:.3} | {:.4} | {:.3} | {} | {} |",
            m.method,
            m.waypoints.icr,
            m.waypoints.ecr,
            m.continuous.icr,
            m.continuous.ecr,
            m.continuous.td_nu,
            m.td_over_gt,
            m.continuous.flyability.max_acceleration_p50_nu_per_s2,
            m.continuous.flyability.max_acceleration_worst_nu_per_s2,
            m.continuous.flyability.max_corner_cut_worst_nu,
            m.continuous.flyability.rms_jerk_mean_nu_per_s3,
            m.failures,
            ms(&m.ct_s)
        );
    }
    let _ = writeln!(
        out,
        "\n{paper} (The scenes here are procedural reconstructions in normalized units: compare rates and ratios, not distances. \
         Flyability, not in the paper: each trajectory flown from rest on its own clock, one second per segment; \
         `max acc` its largest corner acceleration, `cut` how far a blended corner passes from its waypoint, `jerk` the mean RMS jerk (ntm_common::kinematics).)\n"
    );
}

/// Writes the report's pictures into `dir`: the refined NTM plans of each scene's first
/// query, CT against agents (log axes), and the collision rates of every method per scene.
pub fn plots(r: &BenchReport, dir: &std::path::Path) -> Result<Vec<std::path::PathBuf>, ntm_render::RenderError> {
    use ntm_render::{bar_chart_png, line_chart_png, render_png};
    let mut written = Vec::new();
    for t in &r.table4 {
        if let (Ok(scene), Some((_, fleet))) =
            (Scene::load(&t.env), t.examples.iter().find(|(m, _)| m.starts_with("NTM +")))
        {
            let p = dir.join(format!("trajectories-{}.png", t.env));
            render_png(&scene, &fleet.trajectories, &p)?;
            written.push(p);
        }
        let categories: Vec<String> = t.rows.iter().map(|m| m.method.replace(" refinement steps", "")).collect();
        let series = vec![
            ("ECR (continuous)".to_owned(), t.rows.iter().map(|m| m.continuous.ecr).collect()),
            ("ICR (continuous)".to_owned(), t.rows.iter().map(|m| m.continuous.icr).collect()),
            ("ECR (waypoints)".to_owned(), t.rows.iter().map(|m| m.waypoints.ecr).collect()),
            ("ICR (waypoints)".to_owned(), t.rows.iter().map(|m| m.waypoints.icr).collect()),
        ];
        let p = dir.join(format!("metrics-{}.png", t.env));
        bar_chart_png(&p, &format!("Table 4, {}: collision rates", t.env), &categories, &series)?;
        written.push(p);
    }
    let column = |name: &str, pick: &dyn Fn(&TimingRow) -> &Option<Spread>| {
        let pts = r.table5.iter().filter_map(|row| pick(row).map(|s| (row.agents as f64, s.p50 * 1e3))).collect();
        (name.to_owned(), pts)
    };
    let series = vec![
        column("NTM forward", &|row| &row.ntm_s),
        column("NTM + 10 steps", &|row| &row.ntm_refined_s),
        column("ECBS (w = 1.5)", &|row| &row.ecbs_s),
    ];
    let p = dir.join("ct_vs_agents.png");
    line_chart_png(&p, "Table 5: median time per query, building_forest", "agents", "ms", &series)?;
    written.push(p);
    Ok(written)
}
