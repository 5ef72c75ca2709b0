//! The coordinator's flags, and their validation into a [`CoordinatorConfig`].

use std::path::PathBuf;
use std::time::Duration;

use ntm_common::cli::{InvalidArg, positive};
use ntm_common::metrics::Thresholds;
use ntm_net::ZenohArgs;
use ntm_net::credentials::{CredentialsSpec, FleetIdentities};
use ntm_wire::{DEFAULT_FLEET, Id};

use crate::planner::PlannerSettings;
use crate::regions::RegionSplit;
use crate::{CoordinatorConfig, ModelChoice};

/// `--round-budget-ms`'s default: the wall time a planning round may take (ms).
pub const DEFAULT_ROUND_BUDGET_MS: u64 = 150;

/// `coordinator --env NAME [...]`: plans a fleet over Zenoh until interrupted;
/// `coordinator credentials --out DIR [...]`: writes a secured fleet's certificates and
/// Zenoh configs.
#[derive(Clone, Debug, clap::Parser)]
#[command(name = "coordinator", version, about, args_conflicts_with_subcommands = true)]
pub struct Args {
    /// The coordinator (when no subcommand is given).
    #[command(flatten)]
    pub run: RunArgs,
    /// `credentials`: write a fleet's credentials instead of coordinating.
    #[command(subcommand)]
    pub command: Option<Command>,
}

/// Subcommands.
#[derive(Clone, Debug, clap::Subcommand)]
pub enum Command {
    /// Write what a secured fleet needs (WIRE.md, *Security*): a CA, a certificate per
    /// identity (a drone's common name is its agent id), the router's config with its
    /// access control, and one Zenoh config per coordinator, drone and monitor.
    Credentials(CredentialsArgs),
}

/// Flags of `coordinator credentials`.
#[derive(Clone, Debug, clap::Args)]
pub struct CredentialsArgs {
    /// The folder to write (created; a CA already there is reused, so that certificates
    /// handed out before stay valid).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// The fleet id the rules are written for.
    #[arg(long, default_value = DEFAULT_FLEET)]
    pub fleet: String,
    /// Coordinator identities (repeatable).
    #[arg(long = "coordinator", value_name = "ID", default_values_t = [String::from("coordinator")])]
    pub coordinators: Vec<String>,
    /// Drones numbered `<id-prefix>000` … (as `agent-sim --agents N` names them).
    #[arg(long, default_value_t = 0)]
    pub agents: usize,
    /// Prefix of the numbered drones' ids.
    #[arg(long, default_value = "drone-")]
    pub id_prefix: String,
    /// Further drones by id (repeatable).
    #[arg(long = "agent", value_name = "ID")]
    pub extra_agents: Vec<String>,
    /// Monitor identities (repeatable).
    #[arg(long = "monitor", value_name = "ID", default_values_t = [String::from("monitor")])]
    pub monitors: Vec<String>,
    /// Endpoints the participants dial, `tls/<host>:<port>` (repeatable); the router's
    /// certificate is valid for their hosts.
    #[arg(long = "router-endpoint", value_name = "ENDPOINT", default_values_t = [String::from("tls/localhost:7447")])]
    pub router_endpoints: Vec<String>,
    /// Further DNS names or IP addresses the router's certificate is valid for.
    #[arg(long = "router-name", value_name = "NAME")]
    pub router_names: Vec<String>,
    /// Endpoints the router listens on (repeatable).
    #[arg(long = "router-listen", value_name = "ENDPOINT", default_values_t = [String::from("tls/0.0.0.0:7447")])]
    pub router_listen: Vec<String>,
    /// Days the certificates are valid (the CA: ten times as long).
    #[arg(long, default_value_t = 90)]
    pub valid_days: u32,
}

impl TryFrom<&CredentialsArgs> for CredentialsSpec {
    type Error = InvalidArg;
    fn try_from(a: &CredentialsArgs) -> Result<Self, InvalidArg> {
        let ids = |flag: &'static str, v: &[String]| v.iter().map(|s| id(flag, s)).collect::<Result<Vec<_>, _>>();
        let mut agents = (0..a.agents)
            .map(|i| Id::numbered(&a.id_prefix, i).map_err(|e| InvalidArg { flag: "id-prefix", detail: e.to_string() }))
            .collect::<Result<Vec<_>, _>>()?;
        agents.extend(ids("agent", &a.extra_agents)?);
        Ok(CredentialsSpec {
            identities: FleetIdentities {
                fleet: id("fleet", &a.fleet)?,
                coordinators: ids("coordinator", &a.coordinators)?,
                agents,
                monitors: ids("monitor", &a.monitors)?,
            },
            router_endpoints: a.router_endpoints.clone(),
            router_names: a.router_names.clone(),
            router_listen: a.router_listen.clone(),
            valid_days: a.valid_days,
        })
    }
}

/// Flags of the coordinator itself.
#[derive(Clone, Debug, clap::Args)]
pub struct RunArgs {
    /// The scene: a built-in name (stonehenge, ice_forest, building_forest) or a mesh file.
    #[arg(long)]
    pub env: Option<String>,
    /// Where the scene's site frame (metres, east-north-up) lies on Earth: LAT,LON,ALT
    /// (degrees, degrees, metres above the WGS84 ellipsoid), for clients that give positions
    /// in WGS84 (WIRE.md, *Frames and units*); overrides a scene manifest's `geo_origin`.
    #[arg(long, value_name = "LAT,LON,ALT", allow_hyphen_values = true)]
    pub geo_origin: Option<ntm_common::site::Wgs84>,
    /// NTM checkpoint (`.safetensors`, its `.json` beside it); default: the scene's bundled
    /// model, the one trained for coordination where there is one (`models/weights/`).
    #[arg(long, value_name = "PATH", conflicts_with = "no_model")]
    pub model: Option<PathBuf>,
    /// Plan with the optimizer alone (no model); every status says `optimizer_only`.
    #[arg(long)]
    pub no_model: bool,
    /// The fleet id (the `<fleet>` chunk of every key).
    #[arg(long, default_value = DEFAULT_FLEET)]
    pub fleet: String,
    /// This coordinator's id, in its status messages and plans; unique among the fleet's
    /// coordinators.
    #[arg(long, default_value = "coordinator")]
    pub id: String,
    /// Its rank among the fleet's coordinators: when no coordinator is active, the live one
    /// with the lowest (rank, id) takes over; the others stand by (WIRE.md, *Failover*).
    #[arg(long, default_value_t = 0)]
    pub rank: u32,
    /// Regions the sky is split into along x, one coordinator (with its standbys) per
    /// region (WIRE.md, *Regions*); 1: this coordinator serves the whole scene.
    #[arg(long, default_value_t = 1)]
    pub regions: u32,
    /// The region this coordinator serves, 0 (lowest x) to `--regions` − 1.
    #[arg(long, default_value_t = 0)]
    pub region: u32,
    /// Optimizer steps after the network (default 10 with a model, 200 without).
    #[arg(long)]
    pub refine_steps: Option<usize>,
    /// Optimizer steps in a round that replans an agent an earlier round could not plan.
    #[arg(long, default_value_t = 150)]
    pub fallback_steps: usize,
    /// Speed the planning horizon is sized for (nu/s).
    #[arg(long, default_value_t = 0.1)]
    pub cruise_speed: f32,
    /// Speed no plan may demand (nu/s): the drones' limit.
    #[arg(long, default_value_t = 0.25)]
    pub max_speed: f32,
    /// Acceleration no plan may demand (nu/s²): the drones' limit, at every corner of the
    /// curve they fly, from the velocity they have when the plan takes over.
    #[arg(long, default_value_t = ntm_common::kinematics::DEFAULT_MAX_ACCELERATION_NU_PER_S2)]
    pub max_acceleration: f32,
    /// Distance plans keep beyond the safety distances for the drones' tracking error (nu;
    /// twice between agents); also the most a drone may cut a plan's corner by.
    #[arg(long, default_value_t = 0.0025)]
    pub tracking_margin_nu: f32,
    /// Shortest planning horizon (mission s).
    #[arg(long, default_value_t = 4.0)]
    pub min_horizon_s: f32,
    /// The least time a plan starts ahead of the latest mission time (mission s).
    #[arg(long, default_value_t = 0.2)]
    pub lead_s: f64,
    /// Wall time a planning round may take (ms); plans start that far ahead.
    #[arg(long, default_value_t = DEFAULT_ROUND_BUDGET_MS)]
    pub round_budget_ms: u64,
    /// Period of the untriggered rounds (wall ms).
    #[arg(long, default_value_t = 500)]
    pub period_ms: u64,
    /// Zenoh session flags.
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

fn id(flag: &'static str, s: &str) -> Result<Id, InvalidArg> {
    Id::try_from(s).map_err(|e| InvalidArg { flag, detail: e.to_string() })
}

impl TryFrom<&RunArgs> for CoordinatorConfig {
    type Error = InvalidArg;
    fn try_from(a: &RunArgs) -> Result<Self, InvalidArg> {
        let env = a.env.clone().ok_or_else(|| InvalidArg { flag: "env", detail: "is required".into() })?;
        positive("cruise-speed", a.cruise_speed.into())?;
        positive("max-speed", a.max_speed.into())?;
        positive("max-acceleration", a.max_acceleration.into())?;
        positive("min-horizon-s", a.min_horizon_s.into())?;
        positive("period-ms", a.period_ms as f64)?;
        if !(a.lead_s.is_finite() && a.lead_s >= 0.0) {
            return Err(InvalidArg { flag: "lead-s", detail: format!("{} is not a non-negative number", a.lead_s) });
        }
        // Positive: a drone with an acceleration limit cuts every corner a little, the
        // stop at its goal included; with no margin for it no plan could pass.
        positive("tracking-margin-nu", a.tracking_margin_nu.into())?;
        if a.cruise_speed > a.max_speed {
            return Err(InvalidArg {
                flag: "cruise-speed",
                detail: format!("{} exceeds --max-speed {}", a.cruise_speed, a.max_speed),
            });
        }
        let model = match (&a.model, a.no_model) {
            (Some(p), _) => ModelChoice::Path(p.clone()),
            (None, true) => ModelChoice::None,
            (None, false) => ModelChoice::Bundled,
        };
        let default_steps = if model == ModelChoice::None { 200 } else { 10 };
        let regions = match (a.regions, a.region) {
            (1, 0) => None,
            (n, k) => Some(RegionSplit::new(n, k).ok_or_else(|| InvalidArg {
                flag: "regions",
                detail: format!(
                    "--regions {n} --region {k}: the regions are 1 to {} and the region is below them",
                    ntm_wire::MAX_REGIONS
                ),
            })?),
        };
        Ok(CoordinatorConfig {
            env,
            geo_origin: a.geo_origin,
            fleet: id("fleet", &a.fleet)?,
            id: id("id", &a.id)?,
            model,
            settings: PlannerSettings {
                thresholds: Thresholds::default(),
                refine_steps: a.refine_steps.unwrap_or(default_steps),
                fallback_steps: a.fallback_steps.max(a.refine_steps.unwrap_or(default_steps)),
                cruise_speed_nu_per_s: a.cruise_speed,
                max_speed_nu_per_s: a.max_speed,
                max_acceleration_nu_per_s2: a.max_acceleration,
                min_horizon_s: a.min_horizon_s,
                segments: 32,
                tracking_margin_nu: a.tracking_margin_nu,
                pairs: ntm_common::broad_phase::PairSearch::BroadPhase,
                grouping: crate::planner::Grouping::default(),
            },
            lead_s: a.lead_s,
            round_budget: Duration::from_millis(positive("round-budget-ms", a.round_budget_ms as f64)? as u64),
            period: Duration::from_millis(a.period_ms),
            rank: a.rank,
            regions,
        })
    }
}
