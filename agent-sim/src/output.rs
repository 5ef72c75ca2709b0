//! What the simulator and the monitor write: flown trajectories (JSON), a PNG of them,
//! the report (JSON) and its text. Every file is written atomically: a crash never leaves
//! a truncated one under its final name.

use std::fmt::Write as _;
use std::path::Path;

use ntm_common::file::write_atomic;
use ntm_common::stats::Spread;
use ntm_common::{Scene, Trajectory};
use ntm_wire::Id;

use crate::SimError;
use crate::swarm::SwarmReport;

/// Writes `flown` (per drone, `[t_s, x, y, z]` rows, mission s and nu) as JSON:
/// `{"<id>": [[t, x, y, z], ...], ...}`, atomically.
pub fn write_flown(path: &Path, flown: &[(Id, Vec<[f32; 4]>)]) -> Result<(), SimError> {
    let map: serde_json::Map<String, serde_json::Value> =
        flown.iter().map(|(id, rows)| (id.to_string(), serde_json::json!(rows))).collect();
    let text = serde_json::to_string(&map).map_err(|source| SimError::Encode { path: path.to_owned(), source })?;
    write(path, text.as_bytes())
}

/// Writes the report as pretty JSON (the flown trajectories are not part of it), atomically.
pub fn write_report(path: &Path, report: &SwarmReport) -> Result<(), SimError> {
    let text =
        serde_json::to_string_pretty(report).map_err(|source| SimError::Encode { path: path.to_owned(), source })?;
    write(path, text.as_bytes())
}

/// Draws the scene with the flown trajectories (drones with fewer than two points are
/// skipped), atomically (the renderer's own guarantee).
pub fn write_png(path: &Path, scene: &Scene, flown: &[(Id, Vec<[f32; 4]>)]) -> Result<(), SimError> {
    let trajectories: Vec<Trajectory> = flown
        .iter()
        .filter_map(|(_, rows)| {
            let mut rows = rows.clone();
            rows.dedup_by(|b, a| b[0] <= a[0]);
            Trajectory::from_arrays(&rows).ok()
        })
        .collect();
    ntm_render::render_png(scene, &trajectories, path).map_err(SimError::Render)
}

fn write(path: &Path, bytes: &[u8]) -> Result<(), SimError> {
    write_atomic(path, bytes).map_err(|source| SimError::Write { path: path.to_owned(), source })
}

fn spread(s: &Option<Spread>) -> String {
    match s {
        Some(s) => format!("p50 {:.2}  p90 {:.2}  p99 {:.2}  max {:.2}  (n = {})", s.p50, s.p90, s.p99, s.max, s.n),
        None => "no samples".into(),
    }
}

/// The report as text.
pub fn report_text(r: &SwarmReport) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "arrivals            {}/{}{}",
        r.arrived,
        r.agents,
        if r.departed > 0 { format!(" ({} left mid-mission)", r.departed) } else { String::new() }
    );
    let _ = writeln!(out, "env collisions      {} drones", r.env_collisions);
    let _ = writeln!(out, "inter collisions    {} pairs", r.inter_collisions);
    let _ = writeln!(
        out,
        "plans               {} received, {} lost (seq gaps), {} holds, {} refused as late, {} as stale",
        r.plans_received, r.plan_gaps, r.holds, r.late_refused, r.stale_refused
    );
    let _ = writeln!(
        out,
        "flight              {} plans over the airframe's limits, {:.1} drone-s at the acceleration limit, tracking error ≤ {:.4} nu",
        r.over_limit_plans, r.saturated_s, r.max_tracking_error_nu
    );
    let _ = writeln!(out, "round latency ms    {}", spread(&r.round_latency_ms));
    let _ = writeln!(out, "intent→plan ms      {}", spread(&r.intent_to_plan_ms));
    let _ = writeln!(out, "first plan ms       {}", spread(&r.first_plan_ms));
    let _ = writeln!(
        out,
        "replan ms           {} ({} goals changed in flight, {} landed short of them first)",
        spread(&r.replan_ms),
        r.goal_changes,
        r.landings_short
    );
    let _ = writeln!(out, "plan lead mission s {}", spread(&r.plan_lead_s));
    let _ = writeln!(out, "sim plan queue ms   {}", spread(&r.plan_queue_ms));
    let _ = writeln!(out, "sim tick ms         {}", spread(&r.tick_ms));
    let _ = writeln!(
        out,
        "mission             {:.1} s simulated in {:.1} s wall{}",
        r.mission_s,
        r.wall_s,
        if r.timed_out { " (TIMED OUT)" } else { "" }
    );
    out
}
