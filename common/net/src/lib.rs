//! How ntm talks over Zenoh: session configuration shared by every binary (a json5 file
//! passed through as `zenohd` reads it, CLI flags on top) and the delivery settings of
//! every publisher and subscriber, chosen once here.
//!
//! # Delivery
//! Zenoh's `put` drops samples under congestion by default, and a subscriber whose
//! channel is full loses samples when it uses a ring buffer. ntm's messages are few and
//! each matters (a lost plan leaves a drone hovering; a lost intent hides a drone), so:
//! - every publisher is [`Reliability::Reliable`] with [`CongestionControl::Block`]: a
//!   slow link slows the sender instead of losing the message;
//! - plans and replies are `express` (sent at once, not batched) at interactive priority;
//! - every subscriber uses a bounded FIFO channel ([`SUBSCRIBER_QUEUE`]): when it is
//!   full, Zenoh waits for the reader instead of dropping.
//!
//! Sequence numbers in the messages (see `WIRE.md`) make any loss that still happens
//! (a peer restarting, a link cut) visible to the receiver.
//!
//! # Layout
//! - this module: [`ZenohArgs`] (flags and json5 files), publishers, subscribers'
//!   queues, [`put`], [`ask`], the shutdown signal, [`is_isolated`], [`close_all`];
//! - [`credentials`]: the secured profile (a CA, a certificate per identity, the router's
//!   access control and every participant's config).

pub mod credentials;

use std::path::{Path, PathBuf};

use zenoh::handlers::FifoChannel;
use zenoh::qos::{CongestionControl, Priority, Reliability};

/// Capacity of every subscriber's FIFO channel (samples): the coordinator's intent
/// subscriber sees one sample per agent per change, so 4,096 covers a burst of 1,024
/// agents four times over before back-pressure starts.
pub const SUBSCRIBER_QUEUE: usize = 4096;

/// Why a session could not be configured or opened.
#[derive(Debug, thiserror::Error)]
pub enum NetError {
    /// The json5 file could not be read or parsed.
    #[error("zenoh config {path}: {detail}")]
    ConfigFile {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        detail: String,
    },
    /// A CLI override was refused by Zenoh's configuration.
    #[error("zenoh config {key} = {value}: {detail}")]
    Override {
        /// The config key.
        key: &'static str,
        /// The value given.
        value: String,
        /// Zenoh's words.
        detail: String,
    },
    /// Zenoh failed (opening the session, declaring an entity).
    #[error("zenoh")]
    Zenoh(#[source] zenoh::Error),
}

impl From<zenoh::Error> for NetError {
    fn from(e: zenoh::Error) -> Self {
        Self::Zenoh(e)
    }
}

/// Zenoh flags shared by the coordinator, the simulator and the monitor.
#[derive(Clone, Debug, Default, clap::Args)]
pub struct ZenohArgs {
    /// A Zenoh json5 configuration file (the format `zenohd -c` reads); the flags below
    /// override it.
    #[arg(long = "zenoh-config", value_name = "FILE.json5")]
    pub config_file: Option<PathBuf>,
    /// Session mode: peer, client or router.
    #[arg(long, value_parser = ["peer", "client", "router"])]
    pub mode: Option<String>,
    /// Endpoints to connect to, e.g. `tcp/127.0.0.1:7447` (repeatable).
    #[arg(long = "connect", value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Endpoints to listen on, e.g. `tcp/0.0.0.0:7447` (repeatable).
    #[arg(long = "listen", value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Turn multicast scouting off (Docker networks and CI have no UDP multicast).
    #[arg(long)]
    pub no_multicast_scouting: bool,
}

impl ZenohArgs {
    /// The session configuration: the file (or Zenoh's defaults), then the flags.
    pub fn to_config(&self) -> Result<zenoh::Config, NetError> {
        let mut config = match &self.config_file {
            Some(path) => config_from_file(path)?,
            None => zenoh::Config::default(),
        };
        if let Some(mode) = &self.mode {
            set(&mut config, "mode", json_string(mode))?;
        }
        if !self.connect.is_empty() {
            set(&mut config, "connect/endpoints", json_list(&self.connect))?;
        }
        if !self.listen.is_empty() {
            set(&mut config, "listen/endpoints", json_list(&self.listen))?;
        }
        if self.no_multicast_scouting {
            set(&mut config, "scouting/multicast/enabled", "false".into())?;
        }
        Ok(config)
    }

    /// Flags for an in-process session on loopback: `mode`, connecting to `connect`
    /// (if any), listening on `listen` (if any), multicast scouting off.
    pub fn loopback(mode: &str, connect: Option<&str>, listen: Option<&str>) -> Self {
        Self {
            config_file: None,
            mode: Some(mode.to_owned()),
            connect: connect.into_iter().map(str::to_owned).collect(),
            listen: listen.into_iter().map(str::to_owned).collect(),
            no_multicast_scouting: true,
        }
    }
}

/// Reads a json5 (or yaml) configuration file the way `zenohd -c` does.
pub fn config_from_file(path: &Path) -> Result<zenoh::Config, NetError> {
    zenoh::Config::from_file(path).map_err(|e| NetError::ConfigFile { path: path.to_owned(), detail: e.to_string() })
}

fn set(config: &mut zenoh::Config, key: &'static str, value: String) -> Result<(), NetError> {
    config.insert_json5(key, &value).map_err(|e| NetError::Override { key, value, detail: e.to_string() })
}

fn json_string(s: &str) -> String {
    serde_json::Value::String(s.to_owned()).to_string()
}

fn json_list(items: &[String]) -> String {
    serde_json::Value::Array(items.iter().cloned().map(serde_json::Value::String).collect()).to_string()
}

/// Opens a session with `args`.
pub async fn open(args: &ZenohArgs) -> Result<zenoh::Session, NetError> {
    Ok(zenoh::open(args.to_config()?).await?)
}

/// How urgent a publisher's messages are.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Urgency {
    /// Plans, replies, rejections: sent at once at interactive priority.
    Interactive,
    /// Intents, states, status: batched at data priority.
    Data,
}

/// Declares a publisher with ntm's delivery settings (see the module doc).
pub async fn publisher(
    session: &zenoh::Session,
    key: String,
    urgency: Urgency,
) -> Result<zenoh::pubsub::Publisher<'static>, NetError> {
    let (priority, express) = match urgency {
        Urgency::Interactive => (Priority::InteractiveHigh, true),
        Urgency::Data => (Priority::Data, false),
    };
    Ok(session
        .declare_publisher(key)
        .reliability(Reliability::Reliable)
        .congestion_control(CongestionControl::Block)
        .priority(priority)
        .express(express)
        .await?)
}

/// A subscriber's channel with ntm's delivery settings (see the module doc).
pub fn queue() -> FifoChannel {
    FifoChannel::new(SUBSCRIBER_QUEUE)
}

/// Encodes `msg` and puts it on `publisher`; a failure is logged, not returned: the
/// sequence numbers in the messages let the receiver see what went missing.
pub async fn put<M: ntm_wire::WireMessage>(publisher: &zenoh::pubsub::Publisher<'_>, msg: &M) {
    send(publisher, ntm_wire::encode(msg)).await;
}

/// [`put`], with the positions written in `frame` as `written` says.
pub async fn put_in<M: ntm_wire::WireMessage>(
    publisher: &zenoh::pubsub::Publisher<'_>,
    msg: &M,
    frame: &ntm_common::site::SiteFrame,
    written: ntm_wire::Written,
) {
    send(publisher, ntm_wire::encode_in(msg, frame, written)).await;
}

async fn send(publisher: &zenoh::pubsub::Publisher<'_>, encoded: Result<Vec<u8>, ntm_wire::WireError>) {
    match encoded {
        Ok(bytes) => {
            if let Err(e) = publisher.put(bytes).await {
                tracing::warn!(key = %publisher.key_expr(), "publish failed: {e}");
            }
        }
        Err(e) => tracing::error!("{e}"),
    }
}

/// Sends `request` as a query on `key` to every queryable there and returns the first
/// reply that decodes as `R` (checked against `limits`), or `None`: no reply within
/// `timeout`, only error replies, or none that decodes. A query to several queryables
/// (a region's active coordinator and its standbys) is answered by the one that serves.
pub async fn ask<Q: ntm_wire::WireMessage, R: ntm_wire::WireMessage>(
    session: &zenoh::Session,
    key: String,
    request: &Q,
    limits: &ntm_wire::Limits,
    timeout: std::time::Duration,
) -> Option<R> {
    let bytes = ntm_wire::encode(request).ok()?;
    let replies = session.get(key).payload(bytes).target(zenoh::query::QueryTarget::All).timeout(timeout).await.ok()?;
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result()
            && let Ok(r) = ntm_wire::decode::<R>(&sample.payload().to_bytes(), limits)
        {
            return Some(r);
        }
    }
    None
}

/// Resolves on Ctrl-C or (on Unix) SIGTERM, the signals a terminal and Docker send.
pub async fn shutdown_signal() {
    #[cfg(unix)]
    {
        let mut term = match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(s) => s,
            Err(_) => return std::future::pending().await,
        };
        tokio::select! {
            _ = tokio::signal::ctrl_c() => {}
            _ = term.recv() => {}
        }
    }
    #[cfg(not(unix))]
    let _ = tokio::signal::ctrl_c().await;
}

/// Whether `session` reaches no other Zenoh node: a client or peer with no open transport
/// (its links to the router are down). A router is never isolated by this test: it is the
/// place the others connect to, so it has no link of its own to lose.
///
/// A coordinator that is isolated neither takes over nor stays active (WIRE.md,
/// *Failover*): whatever it published would reach nobody, and what it planned from would
/// already be stale when its link came back.
pub async fn is_isolated(session: &zenoh::Session) -> bool {
    let router = session.config().get_typed::<String>("mode").is_ok_and(|m| m == "router");
    !router && session.info().transports().await.next().is_none()
}

/// Closes `sessions` all at once and waits for them, for at most `deadline`: a session
/// whose link is dead cannot close in order (Zenoh gives up on each after its close
/// timeout, 10 s; measured after a partition, such closes held up the caller for minutes,
/// and blocked the async workers they ran on). So each close runs on a thread of its own,
/// and those still closing at the deadline are left to the process's end. Nothing is
/// returned: one dead link must neither lose what the caller still has to say nor hold
/// it up.
pub async fn close_all(sessions: Vec<zenoh::Session>, deadline: std::time::Duration) {
    use zenoh::Wait as _;
    let total = sessions.len();
    let (done_tx, mut done_rx) = tokio::sync::mpsc::unbounded_channel();
    for session in sessions {
        let done = done_tx.clone();
        std::thread::spawn(move || {
            let _ = done.send(session.close().wait().is_ok());
        });
    }
    drop(done_tx);
    let (mut closed, mut failed) = (0usize, 0usize);
    let _ = tokio::time::timeout(deadline, async {
        while let Some(ok) = done_rx.recv().await {
            if ok { closed += 1 } else { failed += 1 }
        }
    })
    .await;
    if closed < total {
        tracing::warn!(
            total,
            failed,
            left = total - closed - failed,
            "sessions still closing at the deadline, left to the process's end"
        );
    }
}
