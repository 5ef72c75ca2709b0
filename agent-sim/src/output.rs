//! What the simulator and the monitor write: flown trajectories (JSON), a PNG of them,
//! and the report's text.

use std::fmt::Write as _;
use std::path::Path;

use ntm_common::stats::Spread;
use ntm_common::{Scene, Trajectory};
use ntm_wire::Id;

use crate::SimError;
use crate::swarm::SwarmReport;

/// Writes `flown` (per drone, `[t_s, x, y, z]` rows, mission s and nu) as JSON:
/// `{"<id>": [[t, x, y, z], ...], ...}`.
pub fn write_flown(path: &Path, flown: &[(Id, Vec<[f32; 4]>)]) -> Result<(), SimError> {
    let map: serde_json::Map<String, serde_json::Value> =
        flown.iter().map(|(id, rows)| (id.to_string(), serde_json::json!(rows))).collect();
    let text = serde_json::to_string(&map).map_err(|e| SimError::Output(path.to_owned(), e.to_string()))?;
    std::fs::write(path, text).map_err(|e| SimError::Output(path.to_owned(), e.to_string()))
}

/// Draws the scene with the flown trajectories (drones with fewer than two points are skipped).
pub fn write_png(path: &Path, scene: &Scene, flown: &[(Id, Vec<[f32; 4]>)]) -> Result<(), SimError> {
    let trajectories: Vec<Trajectory> = flown
        .iter()
        .filter_map(|(_, rows)| {
            let mut rows = rows.clone();
            rows.dedup_by(|b, a| b[0] <= a[0]);
            Trajectory::from_arrays(&rows).ok()
        })
        .collect();
    ntm_render::render_png(scene, &trajectories, path).map_err(|e| SimError::Output(path.to_owned(), e.to_string()))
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
    let _ = writeln!(out, "round latency ms    {}", spread(&r.round_latency_ms));
    let _ = writeln!(out, "intent→plan ms      {}", spread(&r.intent_to_plan_ms));
    let _ = writeln!(
        out,
        "mission             {:.1} s simulated in {:.1} s wall{}",
        r.mission_s,
        r.wall_s,
        if r.timed_out { " (TIMED OUT)" } else { "" }
    );
    out
}
