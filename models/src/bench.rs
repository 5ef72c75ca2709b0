//! `ntm bench`: the paper's experiments regenerated on this machine. This first part
//! holds Table 4 (eight agents in each scene: NTM against the search baselines and the
//! ground truth) and Table 5 (computation time against the number of agents).
//!
//! # Method
//! - Queries: fresh ground-truth fleets from the dataset generator (Alg. 3) with the
//!   bench's seed, so that every method answers the same start/goal sets and the ground
//!   truth is at hand. They are not the bundled models' training data (another seed).
//! - Methods: prioritized space-time A*, ECBS (w = 1.5), "EDG-like" = ECBS then the
//!   optimizer, NTM raw (Alg. 1 on line proposals), NTM + 10 refinement steps. A search
//!   that fails or exhausts its budget counts as a collision for every agent of the fleet,
//!   as in the paper.
//! - Metrics: ECR, ICR (per trajectory), TD (mean length) in the paper's waypoint mode and
//!   continuously; CT = median wall time per fleet (one warm-up first, all methods on the
//!   same thread count).

use std::time::Instant;

use ntm_common::metrics::{CheckMode, Metrics, Thresholds, evaluate};
use ntm_common::stats::Spread;
use ntm_common::{Fleet, Point, Scene};
use serde::Serialize;

use crate::dataset::{GenerationConfig, Outcome, SplitCounts, World, attempt, spacetime_to_fleet};
use crate::ntm::{Ntm, NtmError, bundled_weights, plan_and_refine};
use crate::optimizer::{Optimizer, OptimizerConfig};
use crate::search::ecbs::{EcbsConfig, ecbs};
use crate::search::prioritized::prioritized;

/// Why the bench could not run.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// A scene or its maps could not be built.
    #[error("{0}")]
    Scene(String),
    /// A model is missing or failed.
    #[error("model: {0}")]
    Model(#[from] NtmError),
}

/// What to run.
#[derive(Clone, Debug, Serialize)]
pub struct BenchConfig {
    /// Scenes of Table 4.
    pub scenes: Vec<String>,
    /// Eight-agent fleets per scene.
    pub fleets: usize,
    /// Agent counts of Table 5.
    pub agent_counts: Vec<usize>,
    /// Repetitions per count in Table 5.
    pub repeats: usize,
    /// Seed of the queries.
    pub seed: u64,
}

impl BenchConfig {
    /// The full run, or the quick smoke run (minutes).
    pub fn new(quick: bool, seed: u64) -> Self {
        let scenes = ["stonehenge", "ice_forest", "building_forest"].map(String::from).to_vec();
        match quick {
            true => Self { scenes, fleets: 6, agent_counts: vec![1, 8, 64], repeats: 3, seed },
            false => Self { scenes, fleets: 100, agent_counts: vec![1, 8, 64, 256, 1024], repeats: 10, seed },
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
}

/// One row of Table 5.
#[derive(Clone, Debug, Serialize)]
pub struct TimingRow {
    /// Agents per query.
    pub agents: usize,
    /// NTM forward (s), if the model takes that many agents.
    pub ntm_s: Option<Spread>,
    /// NTM + 10 refinement steps + gate (s).
    pub ntm_refined_s: Option<Spread>,
    /// ECBS (s), successful or not.
    pub ecbs_s: Option<Spread>,
    /// ECBS failures (budget exhausted) among the repetitions.
    pub ecbs_failures: usize,
    /// Why a column is empty.
    pub note: String,
}

/// Everything `ntm bench` measured.
#[derive(Clone, Debug, Serialize)]
pub struct BenchReport {
    /// The configuration.
    pub config: BenchConfig,
    /// Threads rayon used.
    pub threads: usize,
    /// Table 4.
    pub table4: Vec<SceneTable>,
    /// Table 5 (Building Forest).
    pub table5: Vec<TimingRow>,
}

const ECBS: EcbsConfig = EcbsConfig { w: 1.5, max_high_level_nodes: 1_000, max_low_level_expansions: 200_000 };
const REFINE_STEPS: usize = 10;

fn world_for(env: &str, agents: usize, fleets: usize, seed: u64) -> Result<(World, GenerationConfig), BenchError> {
    let scene = Scene::load(env).map_err(|e| BenchError::Scene(e.to_string()))?;
    let cfg = GenerationConfig::new(env, &scene, agents, SplitCounts { train: 0, val: 0, test: fleets }, seed);
    let world = World::new(scene, &cfg).map_err(|e| BenchError::Scene(e.to_string()))?;
    Ok((world, cfg))
}

/// Ground-truth fleets: `(starts, goals, trajectories)`, from consecutive attempts.
fn queries(world: &World, cfg: &GenerationConfig, n: usize) -> Vec<(Vec<Point>, Vec<Point>, Fleet)> {
    let mut out = Vec::with_capacity(n);
    let mut k = 0u64;
    while out.len() < n && k < 50 * n as u64 + 50 {
        if let Outcome::Accepted(inst) = attempt(world, cfg, k) {
            let fleet = Fleet {
                trajectories: inst
                    .trajectories
                    .iter()
                    .filter_map(|rows| ntm_common::Trajectory::from_arrays(rows).ok())
                    .collect(),
            };
            out.push((
                inst.starts.iter().map(|p| Point::from(*p)).collect(),
                inst.goals.iter().map(|p| Point::from(*p)).collect(),
                fleet,
            ));
        }
        k += 1;
    }
    out
}

/// Metrics of `fleets` where `None` (a failed method) counts every agent as colliding.
fn row(
    method: &str,
    world: &World,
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

fn search_fleet(
    world: &World,
    cfg: &GenerationConfig,
    starts: &[Point],
    goals: &[Point],
    use_ecbs: bool,
) -> Option<Fleet> {
    let safety = cfg.thresholds.safety_distance_nu;
    let cells = |pts: &[Point]| -> Option<Vec<u32>> {
        pts.iter().map(|p| world.occupancy.entry_cell(p, &world.exact, safety)).collect()
    };
    let (sc, gc) = (cells(starts)?, cells(goals)?);
    let paths = match use_ecbs {
        true => ecbs(&world.occupancy, &sc, &gc, &ECBS).ok()?.0,
        false => prioritized(&world.occupancy, &sc, &gc, cfg.max_expansions).ok()?,
    };
    spacetime_to_fleet(&world.occupancy, &paths, starts, goals, cfg.segments, cfg.duration_s).ok()
}

/// Table 4 for `env`.
pub fn table4(env: &str, config: &BenchConfig) -> Result<SceneTable, BenchError> {
    let (world, cfg) = world_for(env, 8, config.fleets, config.seed)?;
    let th = cfg.thresholds;
    let ntm = match bundled_weights(env, 8) {
        Some(p) => Ntm::load(&p, &world.scene)?,
        None => return Err(BenchError::Scene(format!("no bundled model for {env}"))),
    };
    let qs = queries(&world, &cfg, config.fleets);
    let gt: Vec<Option<Fleet>> = qs.iter().map(|(_, _, f)| Some(f.clone())).collect();
    let gt_td = {
        let m = evaluate(
            &gt.iter().flatten().cloned().collect::<Vec<_>>(),
            &world.exact,
            &world.scene.bounds,
            &th,
            CheckMode::Continuous,
            None,
        );
        m.td_nu
    };
    let optimizer = Optimizer::new(&world.grid_sdf, &world.exact, world.scene.bounds, cfg.optimizer);
    let refiner = Optimizer::new(ntm.grid_sdf(), &world.exact, world.scene.bounds, OptimizerConfig::refinement(th));
    let mut rows = vec![row("ground truth", &world, &th, &gt, 8, gt_td, Vec::new())];
    type Method<'m> = Box<dyn Fn(&[Point], &[Point]) -> Option<Fleet> + 'm>;
    let methods: Vec<(&str, Method)> = vec![
        ("prioritized A*", Box::new(|s, g| search_fleet(&world, &cfg, s, g, false))),
        ("ECBS (w = 1.5)", Box::new(|s, g| search_fleet(&world, &cfg, s, g, true))),
        (
            "EDG-like (ECBS + optimizer)",
            Box::new(|s, g| {
                let f = search_fleet(&world, &cfg, s, g, true)?;
                optimizer.refine(&f, cfg.optimizer_steps).ok().map(|r| r.fleet)
            }),
        ),
        ("NTM (raw)", Box::new(|s, g| ntm.plan(s, g).ok())),
        (
            "NTM + 10 refinement steps",
            Box::new(|s, g| {
                let lines = Fleet::lines(s, g, ntm.meta().model.waypoints - 1, ntm.meta().model.duration_s).ok()?;
                plan_and_refine(&ntm, &refiner, &lines, REFINE_STEPS).ok().map(|p| p.refined)
            }),
        ),
    ];
    for (name, method) in &methods {
        if let Some((s, g, _)) = qs.first() {
            let _ = method(s, g); // warm-up
        }
        let (fleets, ct): (Vec<Option<Fleet>>, Vec<f64>) = qs.iter().map(|(s, g, _)| timed(|| method(s, g))).unzip();
        rows.push(row(name, &world, &th, &fleets, 8, gt_td, ct));
    }
    Ok(SceneTable { env: env.to_owned(), fleets: qs.len(), rows })
}

/// Table 5 on Building Forest: wall time per query against the number of agents.
pub fn table5(config: &BenchConfig) -> Result<Vec<TimingRow>, BenchError> {
    use rand::SeedableRng;
    let env = "building_forest";
    let (world, cfg) = world_for(env, 8, 1, config.seed)?;
    let th = cfg.thresholds;
    let path = bundled_weights(env, 8).ok_or_else(|| BenchError::Scene(format!("no bundled model for {env}")))?;
    let ntm = Ntm::load(&path, &world.scene)?;
    let refiner = Optimizer::new(ntm.grid_sdf(), &world.exact, world.scene.bounds, OptimizerConfig::refinement(th));
    let (w, duration_s) = (ntm.meta().model.waypoints, ntm.meta().model.duration_s);
    let mut rows = Vec::new();
    for &n in &config.agent_counts {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(config.seed ^ n as u64);
        let spec = ntm_common::sampling::FreeSpaceSpec::default();
        let sets: Vec<(Vec<Point>, Vec<Point>)> = (0..config.repeats)
            .filter_map(|_| {
                ntm_common::sampling::sample_start_goal_sets(&world.exact, &world.scene.bounds, n, &spec, &mut rng).ok()
            })
            .collect();
        let mut notes = Vec::new();
        let fits = n <= ntm.meta().n_max;
        if !fits {
            notes.push(format!("NTM: the model takes at most {} agents", ntm.meta().n_max));
        }
        let (mut net, mut refined, mut searched, mut failures) = (Vec::new(), Vec::new(), Vec::new(), 0);
        for (k, (s, g)) in sets.iter().enumerate() {
            let Ok(lines) = Fleet::lines(s, g, w - 1, duration_s) else { continue };
            if fits {
                let (_, t) = timed(|| ntm.coordinate(&lines));
                if k > 0 || sets.len() == 1 {
                    net.push(t);
                }
                let (_, t) = timed(|| plan_and_refine(&ntm, &refiner, &lines, REFINE_STEPS));
                if k > 0 || sets.len() == 1 {
                    refined.push(t);
                }
            }
            if n <= ECBS_MAX_AGENTS {
                let (f, t) = timed(|| search_fleet(&world, &cfg, s, g, true));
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
            ntm_s: Spread::of(&net),
            ntm_refined_s: Spread::of(&refined),
            ecbs_s: Spread::of(&searched),
            ecbs_failures: failures,
            note: notes.join("; "),
        });
    }
    Ok(rows)
}

/// Most agents ECBS is asked to plan in Table 5.
const ECBS_MAX_AGENTS: usize = 64;

/// Runs everything in `config`; `progress` hears what is being done.
pub fn run(config: &BenchConfig, progress: &dyn Fn(&str)) -> Result<BenchReport, BenchError> {
    let mut table4s = Vec::new();
    for env in &config.scenes {
        progress(&format!("table 4: {env}"));
        table4s.push(table4(env, config)?);
    }
    progress("table 5: building_forest");
    let table5 = table5(config)?;
    Ok(BenchReport { config: config.clone(), threads: rayon::current_num_threads(), table4: table4s, table5 })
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
    let _ = writeln!(out, "# ntm bench

Machine: {machine}; rayon threads: {}. Seed {}. CT: median wall time per query (ms, p10–p90), after a warm-up.
ECR/ICR per trajectory; failed searches count every agent as colliding (paper's rule). `wp` = the paper's waypoint metrics, `cont` = continuous.
", r.threads, r.config.seed);
    for t in &r.table4 {
        let _ = writeln!(
            out,
            "## Table 4 — {} ({} fleets of 8 agents)
",
            t.env, t.fleets
        );
        let _ = writeln!(
            out,
            "| method | ICR wp | ECR wp | ICR cont | ECR cont | TD / GT | failures | CT ms |
|---|---|---|---|---|---|---|---|"
        );
        for m in &t.rows {
            let _ = writeln!(
                out,
                "| {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {} | {} |",
                m.method,
                m.waypoints.icr,
                m.waypoints.ecr,
                m.continuous.icr,
                m.continuous.ecr,
                m.td_over_gt,
                m.failures,
                ms(&m.ct_s)
            );
        }
        let _ = writeln!(out);
    }
    let _ = writeln!(
        out,
        "## Table 5 — computation time against agents (building_forest)

| agents | NTM forward ms | NTM + 10 steps ms | ECBS ms | ECBS failures | note |
|---|---|---|---|---|---|"
    );
    for row in &r.table5 {
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {} | {} |",
            row.agents,
            ms(&row.ntm_s),
            ms(&row.ntm_refined_s),
            ms(&row.ecbs_s),
            row.ecbs_failures,
            row.note
        );
    }
    out
}
