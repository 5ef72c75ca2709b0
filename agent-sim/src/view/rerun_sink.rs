//! The view in Rerun (feature `rerun`): a live viewer over gRPC and/or an `.rrd` file.
//!
//! Entities (site metres, `world` right-handed with z up; timelines `mission`, the
//! mission clock, and `wall`, the monitor's own time since it started):
//! - `world/scene` (`Mesh3D`, static) and `world/volume` (`LineStrips3D`, static: the flyable
//!   volume's edges);
//! - `world/drones/<id>` (`Points3D`: one point, coloured by mode, labelled with its id),
//!   `world/drones/<id>/plan` (`LineStrips3D`: the latest plan, logged once per plan),
//!   `world/drones/<id>/flown` (`LineStrips3D`: what it flew so far);
//! - `world/events` (`Points3D`: where each hold, arrival and collision happened) and
//!   `events` (`TextLog`: every event, collisions and rejections as errors/warnings);
//! - `metrics/round_latency_ms`, `metrics/conflicts_before`, `metrics/conflicts_after`,
//!   `metrics/held`, `metrics/planned` (`Scalars`).

use std::path::PathBuf;
use std::time::Instant;

use rerun::sink::{FileSink, GrpcSink, LogSink};
use rerun::{
    Color, LineStrips3D, Mesh3D, Points3D, RecordingStream, RecordingStreamBuilder, Scalars, TextLog, TextLogLevel,
    ViewCoordinates,
};

use super::{EventKind, RerunTargets, ViewRecord, ViewSink};
use ntm_wire::{AgentMode, PlanAction};

/// The application id recordings carry (the viewer groups recordings by it).
pub const APPLICATION_ID: &str = "ntm";

/// Why the Rerun sink cannot start.
#[derive(Debug, thiserror::Error)]
pub enum RerunError {
    /// Neither a viewer nor a file was given.
    #[error("no Rerun target: give a viewer URL or an .rrd path")]
    NoTarget,
    /// The viewer URL is not a `rerun+http(s)://…/proxy` URL.
    #[error("viewer URL {url:?}")]
    Url {
        /// The URL given.
        url: String,
        /// Why it does not parse.
        #[source]
        source: rerun::external::re_uri::Error,
    },
    /// The recording file cannot be created.
    #[error("recording file {}", .path.display())]
    File {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: rerun::sink::FileSinkError,
    },
    /// The recording stream cannot start.
    #[error("starting the recording")]
    Stream(#[source] rerun::RecordingStreamError),
}

/// The view, logged to Rerun.
#[derive(Debug)]
pub struct RerunSink {
    rec: RecordingStream,
    started: Instant,
}

impl RerunSink {
    /// A recording to `targets`. Connecting to a viewer does not wait for it: what is
    /// logged before it listens is buffered by the SDK.
    pub fn new(targets: &RerunTargets) -> Result<Self, RerunError> {
        let mut sinks: Vec<Box<dyn LogSink>> = Vec::new();
        if let Some(url) = &targets.connect {
            let uri = url.parse().map_err(|source| RerunError::Url { url: url.clone(), source })?;
            sinks.push(Box::new(GrpcSink::new(uri)));
        }
        if let Some(path) = &targets.save {
            let file = FileSink::new(path).map_err(|source| RerunError::File { path: path.clone(), source })?;
            sinks.push(Box::new(file));
        }
        if sinks.is_empty() {
            return Err(RerunError::NoTarget);
        }
        let rec = RecordingStreamBuilder::new(APPLICATION_ID).set_sinks(sinks).map_err(RerunError::Stream)?;
        let sink = Self { rec, started: Instant::now() };
        sink.log_static("world", &ViewCoordinates::RIGHT_HAND_Z_UP());
        Ok(sink)
    }

    fn at(&self, t_s: f64) {
        self.rec.set_duration_secs("mission", t_s);
        self.rec.set_duration_secs("wall", self.started.elapsed().as_secs_f64());
    }

    fn log(&self, path: impl Into<rerun::EntityPath>, what: &impl rerun::AsComponents) {
        if let Err(e) = self.rec.log(path, what) {
            tracing::warn!("rerun: {e}");
        }
    }

    /// [`Self::log`] for what holds at every time.
    fn log_static(&self, path: &str, what: &impl rerun::AsComponents) {
        if let Err(e) = self.rec.log_static(path, what) {
            tracing::warn!("rerun: {path}: {e}");
        }
    }
}

impl ViewSink for RerunSink {
    fn record(&mut self, record: ViewRecord) {
        match record {
            ViewRecord::Scene { vertices_m, triangles, volume_min_m, volume_max_m } => {
                let mesh = Mesh3D::new(vertices_m)
                    .with_triangle_indices(triangles)
                    .with_albedo_factor(rerun::Rgba32::from_rgb(150, 150, 160));
                let volume = LineStrips3D::new(box_edges(volume_min_m, volume_max_m))
                    .with_colors([Color::from_rgb(110, 110, 110)])
                    .with_radii([rerun::Radius::new_ui_points(1.0)]);
                self.log_static("world/scene", &mesh);
                self.log_static("world/volume", &volume);
            }
            ViewRecord::Drone { t_s, agent, position_m, mode, radius_m } => {
                self.at(t_s);
                let point = Points3D::new([position_m])
                    .with_radii([radius_m])
                    .with_colors([mode_color(mode)])
                    .with_labels([agent.as_str()]);
                self.log(format!("world/drones/{agent}"), &point);
            }
            ViewRecord::Plan { t_s, agent, path_m, action, .. } => {
                self.at(t_s);
                let strip = LineStrips3D::new([path_m]).with_colors([plan_color(action)]);
                self.log(format!("world/drones/{agent}/plan"), &strip);
            }
            ViewRecord::Flown { t_s, agent, path_m } => {
                self.at(t_s);
                let strip = LineStrips3D::new([path_m]).with_colors([Color::from_rgb(80, 160, 255)]);
                self.log(format!("world/drones/{agent}/flown"), &strip);
            }
            ViewRecord::Event { t_s, kind, at_m, text } => {
                self.at(t_s);
                let level = if kind == EventKind::Rejection {
                    TextLogLevel::WARN
                } else if kind.is_fault() {
                    TextLogLevel::ERROR
                } else {
                    TextLogLevel::INFO
                };
                self.log("events", &TextLog::new(text).with_level(level));
                if let Some(p) = at_m {
                    let color = if kind.is_fault() { Color::from_rgb(255, 0, 0) } else { Color::from_rgb(255, 200, 0) };
                    self.log("world/events", &Points3D::new([p]).with_colors([color]).with_radii([0.5]));
                }
            }
            ViewRecord::Round { t_s, latency_ms, conflicts_before, conflicts_after, held, planned } => {
                self.at(t_s);
                for (name, value) in [
                    ("metrics/round_latency_ms", latency_ms),
                    ("metrics/conflicts_before", f64::from(conflicts_before)),
                    ("metrics/conflicts_after", f64::from(conflicts_after)),
                    ("metrics/held", f64::from(held)),
                    ("metrics/planned", f64::from(planned)),
                ] {
                    self.log(name, &Scalars::new([value]));
                }
            }
        }
    }

    fn flush(&mut self) {
        if let Err(e) = self.rec.flush_blocking() {
            tracing::warn!("rerun: flushing: {e}");
        }
    }
}

/// A plan's colour: a `follow`'s path, a `hold`'s braking (a hold in place or a
/// `keep_last` has no path: an empty strip clears the one shown before).
fn plan_color(action: PlanAction) -> Color {
    match action {
        PlanAction::Follow => Color::from_rgb(0, 200, 120),
        PlanAction::Hold | PlanAction::KeepLast => Color::from_rgb(200, 120, 0),
    }
}

/// The twelve edges of the box from `min` to `max` (site m), as line strips (a wire box:
/// unlike a solid one it hides nothing and is not picked under the pointer).
fn box_edges(min: [f32; 3], max: [f32; 3]) -> Vec<Vec<[f32; 3]>> {
    let corner = |i: usize| [0, 1, 2].map(|k| if i >> k & 1 == 1 { max[k] } else { min[k] });
    (0..8)
        .flat_map(|i| (0..3).filter(move |k| i >> k & 1 == 0).map(move |k| vec![corner(i), corner(i | 1 << k)]))
        .collect()
}

fn mode_color(mode: AgentMode) -> Color {
    match mode {
        AgentMode::Waiting => Color::from_rgb(160, 160, 160),
        AgentMode::Flying => Color::from_rgb(40, 120, 255),
        AgentMode::Holding => Color::from_rgb(255, 160, 0),
        AgentMode::Arrived => Color::from_rgb(0, 200, 80),
    }
}
