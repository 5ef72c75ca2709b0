//! The wire contract of the coordination system: versioned CBOR messages and the Zenoh
//! key expressions. Nothing else in ntm builds a payload or a key by hand; `WIRE.md`
//! documents the same contract for clients in other languages.
//!
//! # Encoding
//! Every message is one CBOR map with text keys (serde field names), `v` = [`WIRE_VERSION`]
//! among them. Positions are `[x, y, z]` in the scene frame (normalized units), or in
//! their twins' site frame (metres east-north-up, WGS84; [`site`], turned into the scene
//! frame before a message is parsed);
//! trajectories are arrays of `[t_s, x, y, z]` rows with `t_s` in seconds relative to the
//! message's `time_base_s` (seconds on the fleet's mission clock). Receivers accept any
//! CBOR float width and integers where a float is expected, and ignore unknown keys.
//!
//! # Version rule
//! A new optional key may be added within a version. Removing a key or changing its
//! meaning, type or unit bumps [`WIRE_VERSION`] and the key-expression prefix together
//! (`ntm/v1` → `ntm/v2`). A payload whose `v` differs is rejected as
//! [`WireError::UnsupportedVersion`].
//!
//! # Decoding
//! [`decode`] never panics: the payload size is capped ([`MAX_PAYLOAD_BYTES`]), nesting is
//! capped, and after the shape is parsed every message is validated (finite numbers,
//! positions in the flyable volume, lengths, strictly increasing times).

mod keys;
mod lenient;
mod messages;
mod regions;
pub mod site;

pub use keys::{DEFAULT_FLEET, FleetKeys, KEY_PREFIX};
pub use messages::*;
pub use regions::*;
pub use site::{PositionFrame, Written};

use ntm_common::site::SiteFrame;
use ntm_common::{Bounds, Scene};

/// The version every message carries in its `v` key.
pub const WIRE_VERSION: u16 = 1;
/// Payloads larger than this are rejected before parsing (bytes).
pub const MAX_PAYLOAD_BYTES: usize = 1 << 20;
/// Most waypoints a trajectory may have on the wire.
pub const MAX_WAYPOINTS: usize = 1024;
/// Most agents one planning request may ask for: the reply (at most 34 rows of float32
/// values per agent from the coordinator's planner, 5 bytes a number in CBOR: about
/// 0.7 KB an agent) must fit [`MAX_PAYLOAD_BYTES`], and the request its deadline.
pub const MAX_REQUEST_AGENTS: usize = 1024;
/// Longest agent, fleet or coordinator id (bytes).
pub const MAX_ID_LEN: usize = 64;
/// Deepest CBOR nesting accepted (the messages need 4).
const MAX_NESTING: usize = 16;

/// Why a payload was rejected (or, for [`WireError::Encode`], could not be produced).
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum WireError {
    /// The payload exceeds [`MAX_PAYLOAD_BYTES`].
    #[error("payload of {bytes} bytes exceeds the limit of {MAX_PAYLOAD_BYTES}")]
    TooLarge {
        /// Its size.
        bytes: usize,
    },
    /// Not CBOR, or not the shape of the expected message (missing key, wrong type, bad id).
    #[error("malformed {message}: {detail}")]
    Malformed {
        /// The expected message kind.
        message: &'static str,
        /// The parser's words.
        detail: String,
    },
    /// The `v` key is missing or is not [`WIRE_VERSION`] as an unsigned integer.
    #[error("unsupported wire version: {got} (this build speaks `v` = {WIRE_VERSION}, an unsigned integer)")]
    UnsupportedVersion {
        /// What was found: "no `v` key", another number, or a value of another type (a
        /// float `1.0` is not the integer 1 in CBOR).
        got: String,
    },
    /// A number is NaN or infinite.
    #[error("{field} is not finite")]
    NonFinite {
        /// Which field.
        field: String,
    },
    /// A position lies outside the flyable volume, or a number outside its range.
    #[error("{field} is out of bounds: {detail}")]
    OutOfBounds {
        /// Which field.
        field: String,
        /// The value and the bounds.
        detail: String,
    },
    /// An array has the wrong length.
    #[error("{field} has the wrong length: {detail}")]
    WrongLength {
        /// Which field.
        field: String,
        /// Expected and found.
        detail: String,
    },
    /// A trajectory's times do not strictly increase.
    #[error("{field}: time of row {index} is not after the previous row's")]
    NonIncreasingTime {
        /// Which field.
        field: String,
        /// The first offending row.
        index: usize,
    },
    /// Fields contradict each other (a plan marked valid that says hold, ...).
    #[error("inconsistent {message}: {detail}")]
    Inconsistent {
        /// The message kind.
        message: &'static str,
        /// What contradicts what.
        detail: String,
    },
    /// A position given in WGS84 to a receiver whose site frame has no geo origin.
    #[error("{field} is in WGS84, but this site frame has no geo origin (the coordinator's --geo-origin)")]
    NoGeoOrigin {
        /// Which field.
        field: String,
    },
    /// Serialization failed (never expected for in-memory buffers).
    #[error("cannot encode {message}: {detail}")]
    Encode {
        /// The message kind.
        message: &'static str,
        /// The serializer's words.
        detail: String,
    },
}

impl WireError {
    /// The reason code a [`Rejection`] carries for this error.
    pub fn reason(&self) -> RejectReason {
        match self {
            Self::TooLarge { .. } => RejectReason::TooLarge,
            Self::Malformed { .. } | Self::Encode { .. } => RejectReason::Malformed,
            Self::UnsupportedVersion { .. } => RejectReason::UnsupportedVersion,
            Self::NonFinite { .. } => RejectReason::NonFinite,
            Self::OutOfBounds { .. } => RejectReason::OutOfBounds,
            Self::WrongLength { .. } => RejectReason::WrongLength,
            Self::NonIncreasingTime { .. } => RejectReason::NonIncreasingTime,
            Self::Inconsistent { .. } => RejectReason::Inconsistent,
            Self::NoGeoOrigin { .. } => RejectReason::NoGeoOrigin,
        }
    }
}

/// What a receiver checks a message against.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Limits {
    /// The flyable volume of the fleet's scene: every position must lie in it.
    pub bounds: Bounds,
    /// The scene's site frame: how positions in metres or WGS84 map into the scene frame.
    pub frame: SiteFrame,
}

impl Limits {
    /// The limits of a fleet flying `scene`.
    pub fn of(scene: &Scene) -> Self {
        Self { bounds: scene.bounds, frame: scene.site_frame() }
    }
}

/// A message of the contract: its kind's name and its content checks.
pub trait WireMessage: serde::Serialize + serde::de::DeserializeOwned {
    /// The message's name in errors and in `WIRE.md`.
    const KIND: &'static str;
    /// Its position keys, which have site-frame twins ([`site`]).
    const SITE_KEYS: &'static [site::SiteKey] = &[];
    /// Content checks after the shape is parsed (finite, in bounds, lengths, times).
    fn validate(&self, limits: &Limits) -> Result<(), WireError>;
}

/// Encodes `msg` as CBOR (see the module doc), positions in normalized units.
pub fn encode<M: WireMessage>(msg: &M) -> Result<Vec<u8>, WireError> {
    let mut out = Vec::new();
    ciborium::ser::into_writer(msg, &mut out)
        .map_err(|e| WireError::Encode { message: M::KIND, detail: e.to_string() })?;
    Ok(out)
}

/// Encodes `msg` with its positions written as `written` says, in `frame`'s metres.
pub fn encode_in<M: WireMessage>(msg: &M, frame: &SiteFrame, written: Written) -> Result<Vec<u8>, WireError> {
    if written == Written::Nu || M::SITE_KEYS.is_empty() {
        return encode(msg);
    }
    let failed = |detail: String| WireError::Encode { message: M::KIND, detail };
    let mut value = ciborium::Value::serialized(msg).map_err(|e| failed(e.to_string()))?;
    if let ciborium::Value::Map(entries) = &mut value {
        site::to_site_frame(entries, M::SITE_KEYS, frame, written);
    }
    let mut out = Vec::new();
    ciborium::ser::into_writer(&value, &mut out).map_err(|e| failed(e.to_string()))?;
    Ok(out)
}

/// Decodes and validates one message; never panics, whatever `bytes` hold.
pub fn decode<M: WireMessage>(bytes: &[u8], limits: &Limits) -> Result<M, WireError> {
    decode_in_frame(bytes, limits).map(|(msg, _)| msg)
}

/// [`decode`], also telling in which frame the message gave its positions (a reply
/// answers in the same).
pub fn decode_in_frame<M: WireMessage>(bytes: &[u8], limits: &Limits) -> Result<(M, PositionFrame), WireError> {
    if bytes.len() > MAX_PAYLOAD_BYTES {
        return Err(WireError::TooLarge { bytes: bytes.len() });
    }
    let malformed = |detail: String| WireError::Malformed { message: M::KIND, detail };
    let mut value: ciborium::Value =
        ciborium::de::from_reader_with_recursion_limit(bytes, MAX_NESTING).map_err(|e| malformed(e.to_string()))?;
    let ciborium::Value::Map(entries) = &mut value else {
        return Err(malformed("not a CBOR map".into()));
    };
    let version = entries.iter().find_map(|(k, v)| (k.as_text() == Some("v")).then_some(v));
    match version.map(|v| (v, v.as_integer().map(i128::from))) {
        Some((_, Some(n))) if n == i128::from(WIRE_VERSION) => {}
        Some((_, Some(n))) => return Err(WireError::UnsupportedVersion { got: format!("`v` = {n}") }),
        Some((v, None)) => return Err(WireError::UnsupportedVersion { got: format!("`v` = {v:?}, not an integer") }),
        None => return Err(WireError::UnsupportedVersion { got: "no `v` key".into() }),
    }
    let frame = site::to_scene_frame(entries, M::SITE_KEYS, &limits.frame, &limits.bounds, M::KIND)?;
    let msg: M = value.deserialized().map_err(|e| malformed(e.to_string()))?;
    msg.validate(limits)?;
    Ok((msg, frame))
}
