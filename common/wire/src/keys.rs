//! The Zenoh key expressions of one fleet. Every key starts `ntm/v1/<fleet>/`.
//!
//! | key | payload | publisher |
//! |---|---|---|
//! | `ntm/v1/<fleet>/agent/<agent>/intent` | [`crate::AgentIntent`] | agent |
//! | `ntm/v1/<fleet>/agent/<agent>/state` | [`crate::AgentState`] | agent |
//! | `ntm/v1/<fleet>/agent/<agent>/plan` | [`crate::Plan`] | coordinator |
//! | `ntm/v1/<fleet>/agent/<agent>/goal` | [`crate::GoalCommand`] | an operator (the ROS bridge) |
//! | `ntm/v1/<fleet>/coordinator/status` | [`crate::CoordinatorStatus`] | coordinator |
//! | `ntm/v1/<fleet>/coordinator/rejection` | [`crate::Rejection`] | coordinator |
//! | `ntm/v1/<fleet>/coordinator/plan_service` | query: [`crate::PlanRequest`] → [`crate::PlanReply`] | coordinator (queryable) |
//! | `ntm/v1/<fleet>/alive/agent/<agent>` | liveliness token | agent |
//! | `ntm/v1/<fleet>/alive/coordinator` | liveliness token | the active coordinator |
//! | `ntm/v1/<fleet>/alive/candidate/<rank>/<id>` | liveliness token | every coordinator (`rank` zero-padded to 10 digits) |
//!
//! A sky split into regions (WIRE.md, *Regions*) has an election per region, and the
//! coordinators ask each other on keys of their own:
//!
//! | key | payload | publisher |
//! |---|---|---|
//! | `ntm/v1/<fleet>/alive/coordinator/region/<k>` | liveliness token | region `k`'s active coordinator |
//! | `ntm/v1/<fleet>/alive/candidate/region/<k>/<rank>/<id>` | liveliness token | every coordinator of region `k` |
//! | `ntm/v1/<fleet>/region/<k>/approval` | query: [`crate::ApprovalRequest`] → [`crate::ApprovalReply`] | region `k`'s active coordinator |
//! | `ntm/v1/<fleet>/region/<k>/handover` | query: [`crate::Handover`] → [`crate::HandoverReply`] | region `k`'s active coordinator |

use crate::Id;

/// The version chunk every key starts with; bumped with [`crate::WIRE_VERSION`].
pub const KEY_PREFIX: &str = "ntm/v1";
/// The fleet id used when none is given.
pub const DEFAULT_FLEET: &str = "default";

/// Builds and parses the key expressions of one fleet.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FleetKeys {
    /// `ntm/v1/<fleet>`.
    root: String,
    /// The region whose election the coordinator keys name, when the sky is split:
    /// `alive/coordinator/region/<k>`, `alive/candidate/region/<k>/…`.
    region: Option<u32>,
}

impl FleetKeys {
    /// The keys of `fleet`.
    pub fn new(fleet: &Id) -> Self {
        Self { root: format!("{KEY_PREFIX}/{fleet}"), region: None }
    }

    /// The same keys, with the election keys ([`FleetKeys::coordinator_alive`],
    /// [`FleetKeys::candidate`], [`FleetKeys::candidates`]) of region `region`.
    pub fn in_region(self, region: u32) -> Self {
        Self { region: Some(region), ..self }
    }

    /// The election keys' part after `alive/coordinator` / `alive/candidate`: empty for the
    /// whole sky, `/region/<k>` for a region.
    fn scope(&self) -> String {
        self.region.map(|k| format!("/region/{k}")).unwrap_or_default()
    }

    /// `ntm/v1/<fleet>/agent/<agent>/intent`
    pub fn intent(&self, agent: &Id) -> String {
        format!("{}/agent/{agent}/intent", self.root)
    }
    /// Every agent's intent: `ntm/v1/<fleet>/agent/*/intent`
    pub fn intents(&self) -> String {
        format!("{}/agent/*/intent", self.root)
    }
    /// `ntm/v1/<fleet>/agent/<agent>/state`
    pub fn state(&self, agent: &Id) -> String {
        format!("{}/agent/{agent}/state", self.root)
    }
    /// Every agent's state: `ntm/v1/<fleet>/agent/*/state`
    pub fn states(&self) -> String {
        format!("{}/agent/*/state", self.root)
    }
    /// `ntm/v1/<fleet>/agent/<agent>/plan`
    pub fn plan(&self, agent: &Id) -> String {
        format!("{}/agent/{agent}/plan", self.root)
    }
    /// Every agent's plan: `ntm/v1/<fleet>/agent/*/plan`
    pub fn plans(&self) -> String {
        format!("{}/agent/*/plan", self.root)
    }
    /// `ntm/v1/<fleet>/agent/<agent>/goal`
    pub fn goal(&self, agent: &Id) -> String {
        format!("{}/agent/{agent}/goal", self.root)
    }
    /// Every agent's goal commands: `ntm/v1/<fleet>/agent/*/goal`
    pub fn goals(&self) -> String {
        format!("{}/agent/*/goal", self.root)
    }
    /// `ntm/v1/<fleet>/coordinator/status`
    pub fn status(&self) -> String {
        format!("{}/coordinator/status", self.root)
    }
    /// `ntm/v1/<fleet>/coordinator/rejection`
    pub fn rejections(&self) -> String {
        format!("{}/coordinator/rejection", self.root)
    }
    /// `ntm/v1/<fleet>/coordinator/plan_service`
    pub fn plan_service(&self) -> String {
        format!("{}/coordinator/plan_service", self.root)
    }
    /// `ntm/v1/<fleet>/alive/agent/<agent>`
    pub fn agent_alive(&self, agent: &Id) -> String {
        format!("{}/alive/agent/{agent}", self.root)
    }
    /// Every agent's liveliness token: `ntm/v1/<fleet>/alive/agent/*`
    pub fn agents_alive(&self) -> String {
        format!("{}/alive/agent/*", self.root)
    }
    /// `ntm/v1/<fleet>/alive/coordinator` (in a region:
    /// `ntm/v1/<fleet>/alive/coordinator/region/<k>`)
    pub fn coordinator_alive(&self) -> String {
        format!("{}/alive/coordinator{}", self.root, self.scope())
    }
    /// Every active coordinator's token, of the whole sky or of any region:
    /// `ntm/v1/<fleet>/alive/coordinator/**` (which matches `…/alive/coordinator` too).
    pub fn coordinators_alive(&self) -> String {
        format!("{}/alive/coordinator/**", self.root)
    }
    /// `ntm/v1/<fleet>/alive/candidate/<rank>/<id>` (in a region:
    /// `ntm/v1/<fleet>/alive/candidate/region/<k>/<rank>/<id>`), the rank zero-padded to
    /// ten digits so that the keys sort by rank.
    pub fn candidate(&self, rank: u32, id: &Id) -> String {
        format!("{}/alive/candidate{}/{rank:010}/{id}", self.root, self.scope())
    }
    /// Every coordinator's candidate token of the same election:
    /// `ntm/v1/<fleet>/alive/candidate/*/*` (in a region: `…/candidate/region/<k>/*/*`)
    pub fn candidates(&self) -> String {
        format!("{}/alive/candidate{}/*/*", self.root, self.scope())
    }
    /// Every candidate token of every election of the fleet: `ntm/v1/<fleet>/alive/candidate/**`
    pub fn all_candidates(&self) -> String {
        format!("{}/alive/candidate/**", self.root)
    }
    /// The `(rank, id)` a candidate key of this fleet and election names, if it is one.
    pub fn candidate_of(&self, key: &str) -> Option<(u32, Id)> {
        let prefix = format!("/alive/candidate{}/", self.scope());
        let rest = key.strip_prefix(&self.root)?.strip_prefix(prefix.as_str())?;
        let (rank, id) = rest.split_once('/')?;
        if rank.len() != 10 || !rank.bytes().all(|b| b.is_ascii_digit()) {
            return None;
        }
        Some((rank.parse().ok()?, Id::try_from(id).ok()?))
    }
    /// `ntm/v1/<fleet>/region/<region>/approval`
    pub fn region_approval(&self, region: u32) -> String {
        format!("{}/region/{region}/approval", self.root)
    }
    /// `ntm/v1/<fleet>/region/<region>/handover`
    pub fn region_handover(&self, region: u32) -> String {
        format!("{}/region/{region}/handover", self.root)
    }
    /// Every region's keys: `ntm/v1/<fleet>/region/**`
    pub fn regions(&self) -> String {
        format!("{}/region/**", self.root)
    }
    /// Every liveliness token of this fleet: `ntm/v1/<fleet>/alive/**`
    pub fn alive(&self) -> String {
        format!("{}/alive/**", self.root)
    }
    /// Everything of this fleet, for monitors: `ntm/v1/<fleet>/**`
    pub fn everything(&self) -> String {
        format!("{}/**", self.root)
    }

    /// The agent a concrete key of this fleet names (`agent/<id>/…` or
    /// `alive/agent/<id>`), if the key is one and the id is valid.
    pub fn agent_of(&self, key: &str) -> Option<Id> {
        let rest = key.strip_prefix(&self.root)?.strip_prefix('/')?;
        let chunks: Vec<&str> = rest.split('/').collect();
        let id = match chunks.as_slice() {
            ["agent", id, "intent" | "state" | "plan"] => *id,
            ["alive", "agent", id] => *id,
            _ => return None,
        };
        Id::try_from(id).ok()
    }
}
