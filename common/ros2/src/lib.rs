//! ROS 2 over Zenoh, as ROS 2's Zenoh middleware (`rmw_zenoh_cpp`, Jazzy) puts it on the
//! wire, for the bridge that shows a fleet to ROS 2 tools (`ros2 topic echo`, RViz) and
//! takes goals from them. Independent of ntm's own contract (`ntm-wire`): this crate knows
//! ROS 2, not drones.
//!
//! # Layout
//! - [`msgs`]: the messages (`nav_msgs/Path`, `visualization_msgs/MarkerArray`,
//!   `geometry_msgs/PoseStamped` and what they hold), their DDS names and type hashes.
//! - [`encode`] / [`decode`]: CDR as Fast-CDR writes it for rmw_zenoh: the encapsulation
//!   header `00 01 00 00` (plain CDR, little-endian), then the fields in order, each
//!   aligned to its size from the end of the header (the `cdr-encoding` crate).
//! - [`Graph`]: key expressions and liveliness tokens (`@ros2_lv/...`) of a node, its
//!   publishers and subscriptions, and [`EndpointInfo::attachment`], the sequence number, time
//!   and publisher id every rmw_zenoh sample carries (without it a ROS 2 subscription
//!   drops the sample).
//! - [`topic_name`]: a ROS 2 name for an ntm id (`-` is not allowed in ROS names).
//!
//! The formats follow rmw_zenoh's `docs/design.md` and its sources (`liveliness_utils.cpp`,
//! `attachment_helpers.cpp`, `qos.cpp`); the bytes are checked against an independent CDR
//! implementation (PyPI `rosbags`) in CI. Nothing here was tried against a ROS 2 system.

pub mod msgs;

use std::sync::atomic::{AtomicI64, AtomicU32, Ordering};

use msgs::RosMessage;
use sha2::{Digest, Sha256};

/// Fast-CDR's encapsulation header for plain CDR, little-endian: a zero byte, the
/// representation id 1 (CDR_LE), two bytes of options.
pub const CDR_LE_HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Largest payload [`decode`] takes (bytes): a goal is a few hundred.
pub const MAX_PAYLOAD_BYTES: usize = 1 << 16;

/// Why a payload is no message of the expected type.
#[derive(Debug, thiserror::Error)]
pub enum CdrError {
    /// Larger than [`MAX_PAYLOAD_BYTES`].
    #[error("a {bytes}-byte payload is larger than {MAX_PAYLOAD_BYTES}")]
    TooLarge {
        /// Its size.
        bytes: usize,
    },
    /// Not the little-endian plain-CDR header.
    #[error("not plain little-endian CDR (header {0:02x?}, expected 00 01 00 00)")]
    Header(Vec<u8>),
    /// The body does not parse as the type.
    #[error("not a {ty}: {detail}")]
    Body {
        /// The expected type.
        ty: &'static str,
        /// The parser's words.
        detail: String,
    },
    /// Serialization failed (not expected for these types).
    #[error("cannot encode a {ty}: {detail}")]
    Encode {
        /// The type.
        ty: &'static str,
        /// The serializer's words.
        detail: String,
    },
}

/// A message as rmw_zenoh sends it: [`CDR_LE_HEADER`] and the CDR body.
pub fn encode<M: RosMessage>(msg: &M) -> Result<Vec<u8>, CdrError> {
    let body = cdr_encoding::to_vec::<M, byteorder::LittleEndian>(msg)
        .map_err(|e| CdrError::Encode { ty: M::TYPE, detail: e.to_string() })?;
    let mut out = Vec::with_capacity(CDR_LE_HEADER.len() + body.len());
    out.extend_from_slice(&CDR_LE_HEADER);
    out.extend_from_slice(&body);
    Ok(out)
}

/// A message from rmw_zenoh's bytes; never panics, whatever they hold.
pub fn decode<M: RosMessage>(bytes: &[u8]) -> Result<M, CdrError> {
    if bytes.len() > MAX_PAYLOAD_BYTES {
        return Err(CdrError::TooLarge { bytes: bytes.len() });
    }
    let Some(body) = bytes.strip_prefix(&CDR_LE_HEADER) else {
        return Err(CdrError::Header(bytes.iter().take(4).copied().collect()));
    };
    cdr_encoding::from_bytes::<M, byteorder::LittleEndian>(body)
        .map(|(m, _)| m)
        .map_err(|e| CdrError::Body { ty: M::TYPE, detail: e.to_string() })
}

/// A ROS 2 name chunk for an ntm id: ROS names take `[A-Za-z0-9_]` and no leading digit,
/// so `-` becomes `_` and a leading digit gets an `n` before it (`drone-007` →
/// `drone_007`). Two ids can meet in one name (`a-1`, `a_1`): the bridge keeps the first.
pub fn topic_name(id: &str) -> String {
    let mut name: String = id.chars().map(|c| if c.is_ascii_alphanumeric() { c } else { '_' }).collect();
    if name.starts_with(|c: char| c.is_ascii_digit()) || name.is_empty() {
        name.insert(0, 'n');
    }
    name
}

/// The QoS rmw_zenoh writes in a token for a reliable, volatile, keep-last-10 endpoint
/// (`qos_to_keyexpr`: a field equal to rmw_zenoh's default is left empty; its default
/// depth is 42, so 10 is written).
pub const QOS_RELIABLE_VOLATILE_DEPTH_10: &str = "::,10:,:,:,,";

/// What kind of endpoint a liveliness token announces.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Endpoint {
    /// A publisher (`MP`).
    Publisher,
    /// A subscription (`MS`).
    Subscription,
}

/// One ROS 2 node on a Zenoh session: its domain, name and the ids of its entities, as
/// rmw_zenoh numbers them (one counter per context, the node first).
#[derive(Debug)]
pub struct Graph {
    /// The ROS domain id (`ROS_DOMAIN_ID`, 0 by default).
    domain: u32,
    /// The session's Zenoh id, lowercase hex.
    zid: String,
    /// The node's name (no namespace: `/`).
    node: String,
    /// The node's entity id.
    node_id: u32,
    /// The next entity id.
    next_id: AtomicU32,
}

impl Graph {
    /// The node `node` (a ROS name chunk) of the session whose Zenoh id is `zid`.
    pub fn new(domain: u32, zid: &zenoh::session::ZenohId, node: &str) -> Self {
        Self { domain, zid: zid.to_string(), node: node.to_owned(), node_id: 0, next_id: AtomicU32::new(1) }
    }

    /// The node's liveliness token: `@ros2_lv/<domain>/<zid>/<nid>/<nid>/NN/%/%/<node>`
    /// (`%`: the root enclave and namespace, `/` mangled).
    pub fn node_token(&self) -> String {
        format!("@ros2_lv/{}/{}/{}/{}/NN/%/%/{}", self.domain, self.zid, self.node_id, self.node_id, self.node)
    }

    /// The data key expression of topic `topic` (fully qualified, `/ntm/drone_1/plan`)
    /// for messages `M`: `<domain>/<topic without its leading slash>/<dds type>/<hash>`.
    pub fn topic_key<M: RosMessage>(&self, topic: &str) -> String {
        format!("{}/{}/{}/{}", self.domain, topic.trim_start_matches('/'), M::DDS_TYPE, M::TYPE_HASH)
    }

    /// A new endpoint of the node on `topic`: its key expression, its liveliness token
    /// (`.../MP|MS/%/%/<node>/<topic with / as %>/<type>/<hash>/<qos>`) and its publisher
    /// id for the attachments.
    pub fn endpoint<M: RosMessage>(&self, kind: Endpoint, topic: &str) -> EndpointInfo {
        let id = self.next_id.fetch_add(1, Ordering::Relaxed);
        let kind = match kind {
            Endpoint::Publisher => "MP",
            Endpoint::Subscription => "MS",
        };
        let token = format!(
            "@ros2_lv/{}/{}/{}/{}/{kind}/%/%/{}/{}/{}/{}/{QOS_RELIABLE_VOLATILE_DEPTH_10}",
            self.domain,
            self.zid,
            self.node_id,
            id,
            self.node,
            topic.replace('/', "%"),
            M::DDS_TYPE,
            M::TYPE_HASH
        );
        let digest = Sha256::digest(token.as_bytes());
        let mut gid = [0u8; 16];
        gid.copy_from_slice(&digest[..16]);
        EndpointInfo { key: self.topic_key::<M>(topic), token, gid, seq: AtomicI64::new(0) }
    }
}

/// One endpoint of a [`Graph`] node.
#[derive(Debug)]
pub struct EndpointInfo {
    /// Its data key expression.
    pub key: String,
    /// Its liveliness token.
    pub token: String,
    /// Its 16-byte id (rmw's gid): any unique bytes; here the token's SHA-256, cut.
    pub gid: [u8; 16],
    /// The sequence number of its last sample (from 1).
    seq: AtomicI64,
}

impl EndpointInfo {
    /// The attachment of this endpoint's next sample, sent at `unix_ns` (ns since the Unix
    /// epoch): sequence number (i64), source timestamp (i64), gid (16 bytes), with
    /// zenoh-ext's serializer as rmw_zenoh's zenoh-cpp writes them (little-endian
    /// integers; the gid as a sequence: its length 16, then its bytes).
    pub fn attachment(&self, unix_ns: i64) -> zenoh::bytes::ZBytes {
        let seq = self.seq.fetch_add(1, Ordering::Relaxed) + 1;
        let mut s = zenoh_ext::ZSerializer::new();
        s.serialize(seq);
        s.serialize(unix_ns);
        s.serialize(self.gid);
        s.finish()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use msgs::*;

    /// A Path with one pose in frame "map", encoded as Fast-CDR would: checked byte for
    /// byte (rosbags' `serialize_cdr` gives the same 100 bytes; CI re-checks it).
    #[test]
    fn a_path_is_fast_cdr_bytes() {
        let header = Header { stamp: Time { sec: 1, nanosec: 2 }, frame_id: "map".into() };
        let pose = Pose {
            position: Point { x: 1.0, y: 2.0, z: 3.0 },
            orientation: Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 },
        };
        let path = Path { header: header.clone(), poses: vec![PoseStamped { header, pose }] };
        let bytes = encode(&path).expect("encodes");
        let f = |x: f64| x.to_le_bytes().to_vec();
        let mut want = vec![0, 1, 0, 0, 1, 0, 0, 0, 2, 0, 0, 0, 4, 0, 0, 0, b'm', b'a', b'p', 0, 1, 0, 0, 0];
        want.extend([1, 0, 0, 0, 2, 0, 0, 0, 4, 0, 0, 0, b'm', b'a', b'p', 0]);
        want.extend([0, 0, 0, 0]); // to 8-byte alignment from the end of the header (offset 36 -> 40)
        for x in [1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0] {
            want.extend(f(x));
        }
        assert_eq!(bytes.len(), 100);
        assert_eq!(bytes, want);
        assert_eq!(decode::<Path>(&bytes).expect("decodes"), path);
    }

    #[test]
    fn garbage_is_an_error() {
        assert!(matches!(decode::<PoseStamped>(b"\x00\x00\x00\x00abc"), Err(CdrError::Header(_))));
        assert!(matches!(decode::<PoseStamped>(&[0, 1, 0, 0, 9]), Err(CdrError::Body { .. })));
        assert!(decode::<MarkerArray>(&[0, 1, 0, 0, 0xff, 0xff, 0xff, 0xff]).is_err());
        assert!(matches!(decode::<Path>(&vec![0; MAX_PAYLOAD_BYTES + 1]), Err(CdrError::TooLarge { .. })));
    }

    #[test]
    fn names_tokens_and_keys() {
        assert_eq!(topic_name("drone-007"), "drone_007");
        assert_eq!(topic_name("7up"), "n7up");
        let zid: zenoh::session::ZenohId = "a1b2c3".parse().expect("zid");
        let g = Graph::new(0, &zid, "ntm_bridge");
        assert_eq!(g.node_token(), "@ros2_lv/0/a1b2c3/0/0/NN/%/%/ntm_bridge");
        let e = g.endpoint::<Path>(Endpoint::Publisher, "/ntm/drone_1/plan");
        assert_eq!(
            e.key,
            "0/ntm/drone_1/plan/nav_msgs::msg::dds_::Path_/RIHS01_1957a5bb3cee5da65c4e52e52b65a93df227efce4c20f8458b36e73066ca334b"
        );
        assert_eq!(
            e.token,
            "@ros2_lv/0/a1b2c3/0/1/MP/%/%/ntm_bridge/%ntm%drone_1%plan/nav_msgs::msg::dds_::Path_/RIHS01_1957a5bb3cee5da65c4e52e52b65a93df227efce4c20f8458b36e73066ca334b/::,10:,:,:,,"
        );
        // Attachments: seq from 1, little-endian, the gid as a 16-long sequence.
        let a = e.attachment(1_700_000_000_000_000_000).to_bytes().into_owned();
        assert_eq!(a.len(), 33);
        assert_eq!(a[..8], 1i64.to_le_bytes());
        assert_eq!(a[8..16], 1_700_000_000_000_000_000i64.to_le_bytes());
        assert_eq!(a[16], 16);
        assert_eq!(a[17..], e.gid);
        assert_eq!(e.attachment(0).to_bytes()[..8], 2i64.to_le_bytes());
    }

    #[test]
    fn times_from_seconds() {
        assert_eq!(Time::from_secs(12.25), Time { sec: 12, nanosec: 250_000_000 });
        assert_eq!(Time::from_secs(-3.0), Time::default());
        assert_eq!(Time::from_secs(f64::NAN), Time::default());
    }
}
