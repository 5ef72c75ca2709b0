//! The messages between the coordinators of a sky split into regions (WIRE.md,
//! *Regions*): a motion that comes near another region asks that region's coordinator
//! first, and a drone that has crossed into another region is handed over to it.

use serde::{Deserialize, Serialize};

use crate::lenient;
use crate::messages::{check_finite, check_len, check_rows};
use crate::{Id, Limits, MAX_REQUEST_AGENTS, WireError, WireMessage};

/// Most regions a sky may be split into.
pub const MAX_REGIONS: u32 = 64;

/// One motion of an agent on the mission clock, as a region's coordinator would commit it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AgentMotion {
    /// The agent.
    pub agent: Id,
    /// Mission-clock time (s) that `t_s = 0` in `trajectory` stands for.
    #[serde(deserialize_with = "lenient::number")]
    pub time_base_s: f64,
    /// `[t_s, x, y, z]` rows (s from `time_base_s`, scene frame nu); the agent stays at
    /// the last row after it.
    #[serde(deserialize_with = "lenient::rows")]
    pub trajectory: Vec<[f64; 4]>,
}

/// A coordinator asks the coordinator of a region its motions come near whether they
/// keep clear of everything that region answers for.
/// Key: [`crate::FleetKeys::region_approval`] of the region asked (a Zenoh query).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ApprovalRequest {
    /// Wire version.
    pub v: u16,
    /// The asking coordinator's region.
    pub region: u32,
    /// The motions, 1 to [`MAX_REQUEST_AGENTS`].
    pub motions: Vec<AgentMotion>,
}

impl WireMessage for ApprovalRequest {
    const KIND: &'static str = "approval request";
    fn validate(&self, limits: &Limits) -> Result<(), WireError> {
        check_region("region", self.region)?;
        check_len("motions", self.motions.len(), 1, MAX_REQUEST_AGENTS)?;
        for (i, m) in self.motions.iter().enumerate() {
            check_finite(&format!("motions[{i}].time_base_s"), &[m.time_base_s])?;
            check_rows(&format!("motions[{i}].trajectory"), &m.trajectory, 2, &limits.bounds)?;
        }
        Ok(())
    }
}

/// The answer to an [`ApprovalRequest`]: per motion, in request order, whether it may be
/// flown. An approved motion is a constraint for the approving region from then on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ApprovalReply {
    /// Wire version.
    pub v: u16,
    /// Per motion of the request.
    pub approved: Vec<bool>,
}

impl WireMessage for ApprovalReply {
    const KIND: &'static str = "approval reply";
    fn validate(&self, _limits: &Limits) -> Result<(), WireError> {
        check_len("approved", self.approved.len(), 1, MAX_REQUEST_AGENTS)
    }
}

/// A coordinator hands one of its agents, now inside the region asked, to that region's
/// coordinator. Key: [`crate::FleetKeys::region_handover`] of the receiving region.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Handover {
    /// Wire version.
    pub v: u16,
    /// The handing region.
    pub region: u32,
    /// The agent.
    pub agent: Id,
    /// The `seq` of the last plan sent to it: the receiver numbers its plans on from it.
    pub seq: u64,
    /// The term of that plan: the receiver's plans to the agent carry at least this term,
    /// so that the agent follows them.
    pub term: u64,
}

impl WireMessage for Handover {
    const KIND: &'static str = "handover";
    fn validate(&self, _limits: &Limits) -> Result<(), WireError> {
        check_region("region", self.region)
    }
}

/// The answer to a [`Handover`]. Accepted: the receiver plans for the agent from now on,
/// and the handing coordinator keeps its last motion as a constraint. Refused: nothing
/// changed (the receiver has not heard that plan yet, say); the handing coordinator tries
/// again later.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HandoverReply {
    /// Wire version.
    pub v: u16,
    /// Whether the receiver took the agent.
    pub accepted: bool,
    /// Why not, when refused; empty otherwise.
    #[serde(default)]
    pub detail: String,
}

impl WireMessage for HandoverReply {
    const KIND: &'static str = "handover reply";
    fn validate(&self, _limits: &Limits) -> Result<(), WireError> {
        Ok(())
    }
}

fn check_region(field: &str, region: u32) -> Result<(), WireError> {
    if region < MAX_REGIONS {
        return Ok(());
    }
    Err(WireError::OutOfBounds { field: field.to_owned(), detail: format!("{region} is not below {MAX_REGIONS}") })
}
