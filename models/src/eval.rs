//! `ntm eval`: a model on a dataset's held-out test split — the raw network (Alg. 1),
//! then refinement and the safety gate — against the split's ground truth, with the
//! paper's metrics at waypoints and in continuous time.
//!
//! The gate's verdicts are recounted by [`sampled_collisions`], which shares no code
//! with the gate's analytic checks (it samples positions densely in time and queries the
//! exact SDF and the pairwise distances at each sample), so that a bug in the gate shows
//! up as collisions among trajectories it called valid.

use std::time::Instant;

use ntm_common::metrics::{CheckMode, Metrics, Thresholds, evaluate};
use ntm_common::stats::Spread;
use ntm_common::{Bounds, ExactSdf, Fleet, Point, Trajectory};
pub use ntm_network::EvalInputs;
use ntm_network::{Ntm, NtmError, plan_and_refine};
use ntm_planning::optimizer::{Optimizer, OptimizerConfig};
use serde::Serialize;

use crate::dataset::{Instance, Split};

/// Samples per segment of [`sampled_collisions`]: with the bundled models' segment
/// lengths (≤ 0.2 nu) a sample every ≤ 0.003 nu, a tenth of the smallest threshold.
pub const RECOUNT_SAMPLES_PER_SEGMENT: usize = 64;

/// Metrics of one set of fleets, waypoint and continuous.
#[derive(Clone, Debug, Serialize)]
pub struct BothMetrics {
    /// At the waypoints (the paper's).
    pub waypoints: Metrics,
    /// Along the linear motion between them.
    pub continuous: Metrics,
}

/// The refined rows' own figures.
#[derive(Clone, Debug, Serialize)]
pub struct RefinedReport {
    /// The metrics.
    #[serde(flatten)]
    pub metrics: BothMetrics,
    /// Continuous TD over the ground truth's.
    pub td_over_gt: f64,
    /// Share of agents the gate passed.
    pub valid_fraction: f64,
    /// Agents the gate passed that [`sampled_collisions`] finds colliding (an environment
    /// collision or a pair counts each agent involved once).
    pub collisions_among_valid: usize,
}

/// The raw network's figures.
#[derive(Clone, Debug, Serialize)]
pub struct RawReport {
    /// The metrics.
    #[serde(flatten)]
    pub metrics: BothMetrics,
    /// Continuous TD over the ground truth's.
    pub td_over_gt: f64,
}

/// Median computation times (s).
#[derive(Clone, Debug, Serialize)]
pub struct MedianTimes {
    /// The network's forward pass.
    pub network: Option<f64>,
    /// Refinement and the gate.
    pub refine_and_gate: Option<f64>,
}

/// The evaluation of one model on one test split.
#[derive(Clone, Debug, Serialize)]
pub struct EvalReport {
    /// Fleets evaluated.
    pub fleets: usize,
    /// What the network was given.
    pub inputs: EvalInputs,
    /// The inputs' own metrics (how conflicted the network's input was).
    pub input: BothMetrics,
    /// The metrics' thresholds (the model's).
    pub thresholds: Thresholds,
    /// Optimizer steps of the refined rows.
    pub refine_steps: usize,
    /// The split's ground truth.
    pub ground_truth: BothMetrics,
    /// The network's raw output.
    pub raw: RawReport,
    /// After refinement and the gate.
    pub refined: RefinedReport,
    /// Median computation times.
    pub ct_s_median: MedianTimes,
    /// Wall time of the evaluation (s).
    pub wall_s: f64,
}

/// The report and the planned fleets (in the split's order).
#[derive(Debug)]
pub struct Evaluation {
    /// The figures.
    pub report: EvalReport,
    /// The network's output per test fleet.
    pub raw: Vec<Fleet>,
    /// After refinement, per test fleet.
    pub refined: Vec<Fleet>,
    /// The gate's verdict per agent, fleet after fleet.
    pub valid: Vec<bool>,
}

/// Evaluates `ntm` on `test` in `exact`'s scene within `bounds`, given `inputs`, refining
/// with `refine_steps` optimizer steps. A split without proposals asked for them is
/// [`NtmError::BadQuery`].
pub fn evaluate_model(
    ntm: &Ntm,
    exact: &ExactSdf,
    bounds: &Bounds,
    test: &Split,
    inputs: EvalInputs,
    refine_steps: usize,
) -> Result<Evaluation, NtmError> {
    let th = ntm.meta().thresholds;
    let optimizer = Optimizer::new(ntm.grid_sdf(), exact, *bounds, OptimizerConfig::refinement(th));
    let segments = ntm.meta().model.waypoints - 1;
    let started = Instant::now();
    let (mut given, mut raw, mut refined, mut valid) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut network_s, mut refine_s) = (Vec::new(), Vec::new());
    for inst in &test.instances {
        let input = match inputs {
            EvalInputs::Lines => inst.lines(segments, ntm.meta().model.duration_s)?,
            EvalInputs::Proposals => Fleet::from_arrays(
                inst.proposals.as_ref().ok_or_else(|| NtmError::BadQuery("the split has no proposals".into()))?,
            )?,
        };
        let p = plan_and_refine(ntm, &optimizer, &input, refine_steps)?;
        valid.extend((0..input.len()).map(|i| p.check.valid(i)));
        given.push(input);
        network_s.push(p.network_s);
        refine_s.push(p.refine_s);
        raw.push(p.raw);
        refined.push(p.refined);
    }
    let truth: Vec<Fleet> = test.instances.iter().map(Instance::ground_truth).collect::<Result<_, _>>()?;
    let (ct_net, ct_ref) = (Spread::of(&network_s).map(|s| s.p50), Spread::of(&refine_s).map(|s| s.p50));
    let both = |fleets: &[Fleet], ct: Option<f64>| BothMetrics {
        waypoints: evaluate(fleets, exact, bounds, &th, CheckMode::Waypoints, ct),
        continuous: evaluate(fleets, exact, bounds, &th, CheckMode::Continuous, ct),
    };
    let gt = both(&truth, None);
    let input_m = both(&given, None);
    let raw_m = both(&raw, ct_net);
    let ref_m = both(&refined, ct_net.zip(ct_ref).map(|(a, b)| a + b));
    let mut collisions_among_valid = 0;
    let mut k = 0;
    for f in &refined {
        let passed: Vec<usize> = (0..f.len()).filter(|i| valid[k + i]).collect();
        collisions_among_valid += sampled_collisions(f, &passed, exact, bounds, &th, RECOUNT_SAMPLES_PER_SEGMENT);
        k += f.len();
    }
    let gt_td = gt.continuous.td_nu;
    let report = EvalReport {
        fleets: test.instances.len(),
        inputs,
        input: input_m,
        thresholds: th,
        refine_steps,
        raw: RawReport { td_over_gt: raw_m.continuous.td_nu / gt_td, metrics: raw_m },
        refined: RefinedReport {
            td_over_gt: ref_m.continuous.td_nu / gt_td,
            valid_fraction: valid.iter().filter(|&&v| v).count() as f64 / valid.len().max(1) as f64,
            collisions_among_valid,
            metrics: ref_m,
        },
        ground_truth: gt,
        ct_s_median: MedianTimes { network: ct_net, refine_and_gate: ct_ref },
        wall_s: started.elapsed().as_secs_f64(),
    };
    Ok(Evaluation { report, raw, refined, valid })
}

/// Agents among `agents` of `fleet` that collide, found by sampling every agent's
/// position `samples_per_segment` times per segment of the longest trajectory's time span
/// (on one common time grid, so pairs are compared at the same instant): a sample outside
/// `bounds`, closer than `safety_distance_nu` to the scene (exact SDF), or closer than
/// `inter_distance_nu` to another listed agent's sample makes the agent(s) collide.
///
/// Independent of [`ntm_common::metrics::check_fleet`] by design (no closed-form closest
/// approach, no adaptive stepping); as a sampled check it can only miss a violation that
/// lies entirely between two samples, never report one that is not there.
pub fn sampled_collisions(
    fleet: &Fleet,
    agents: &[usize],
    exact: &ExactSdf,
    bounds: &Bounds,
    thresholds: &Thresholds,
    samples_per_segment: usize,
) -> usize {
    let trajectories: Vec<&Trajectory> = agents.iter().map(|&i| &fleet.trajectories[i]).collect();
    let Some(segments) = trajectories.iter().map(|t| t.waypoints().len() - 1).max() else { return 0 };
    let t0 = trajectories.iter().map(|t| t.first().t_s).fold(f32::INFINITY, f32::min);
    let t1 = trajectories.iter().map(|t| t.last().t_s).fold(f32::NEG_INFINITY, f32::max);
    let steps = segments * samples_per_segment.max(1);
    let mut hit = vec![false; trajectories.len()];
    for s in 0..=steps {
        let t = t0 + (t1 - t0) * s as f32 / steps as f32;
        let at: Vec<Point> = trajectories.iter().map(|tr| tr.position_at(t)).collect();
        for (i, p) in at.iter().enumerate() {
            if !bounds.contains(p) || exact.distance(p) < thresholds.safety_distance_nu {
                hit[i] = true;
            }
            for (k, q) in at.iter().enumerate().skip(i + 1) {
                if (p - q).norm() < thresholds.inter_distance_nu {
                    hit[i] = true;
                    hit[k] = true;
                }
            }
        }
    }
    hit.iter().filter(|&&h| h).count()
}
