//! Cross-crate tests of ntm and the in-process fabric they run on.
//!
//! # Layout
//! - this library: [`Fabric`] (a Zenoh router on `tcp/127.0.0.1:0`, multicast scouting
//!   off, and client sessions joined to it), a coordinator run as a task
//!   ([`RunningCoordinator`]), and [`within`], the deadline every await of a test gets.
//! - `tests/integration/`: one test binary, one module per area (`workspace`: the crate
//!   graph; `fabric`: coordinator and swarms end to end; `wire`: bad input on the wire).

pub mod proxy;

use std::future::Future;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, anyhow};
use ntm_coordinator::planner::Planner;
use ntm_coordinator::{CoordinatorConfig, RunSummary};
use ntm_net::credentials::FleetFiles;
use ntm_net::{self as net, ZenohArgs};
use ntm_wire::FleetKeys;
use tokio_util::sync::CancellationToken;
use zenoh::sample::SampleKind;

/// Logs of the code under test, filtered by `RUST_LOG` (silent without it), through
/// the test harness's capture.
pub fn init_logging() {
    let _ = tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "off".into()))
        .with_test_writer()
        .try_init();
}

/// Awaits `fut` for at most `limit`; the error names `what` was awaited.
pub async fn within<T>(limit: Duration, what: &str, fut: impl Future<Output = T>) -> anyhow::Result<T> {
    tokio::time::timeout(limit, fut).await.map_err(|_| anyhow!("timed out after {limit:?} waiting for {what}"))
}

/// A Zenoh router on loopback and the endpoint it listens on.
#[derive(Debug)]
pub struct Fabric {
    router: zenoh::Session,
    /// `tcp/127.0.0.1:<port>` (or `tls/…` when secured), read back from the router.
    pub endpoint: String,
    /// The secured profile's files, when the router enforces it: [`Fabric::session`] then
    /// opens as the monitor [`MONITOR`].
    secured: Option<FleetFiles>,
}

/// The monitor identity a secured fabric's plain [`Fabric::session`] uses.
pub const MONITOR: &str = "monitor";

impl Fabric {
    /// Opens the router on `tcp/127.0.0.1:0` and reads back its port.
    pub async fn start() -> anyhow::Result<Self> {
        init_logging();
        let router = net::open(&ZenohArgs::loopback("router", None, Some("tcp/127.0.0.1:0"))).await?;
        let endpoint = bound(&router, "tcp/127.0.0.1:").await?;
        Ok(Self { router, endpoint, secured: None })
    }

    /// Opens a router with the secured profile of `files` (its `router.json5`: mTLS and
    /// access control), listening on `tls/127.0.0.1:0`. The credentials must name
    /// `tls/127.0.0.1:<any port>` as the router's endpoint and have a monitor [`MONITOR`].
    pub async fn start_secured(files: FleetFiles) -> anyhow::Result<Self> {
        init_logging();
        let args = ZenohArgs {
            config_file: Some(files.router()),
            listen: vec!["tls/127.0.0.1:0".into()],
            ..ZenohArgs::default()
        };
        let router = net::open(&args).await?;
        let endpoint = bound(&router, "tls/127.0.0.1:").await?;
        Ok(Self { router, endpoint, secured: Some(files) })
    }

    /// A client session joined to the router (as the monitor when secured).
    pub async fn session(&self) -> anyhow::Result<zenoh::Session> {
        match &self.secured {
            Some(files) => self.session_as(&files.monitor(&ntm_wire::Id::try_from(MONITOR)?)).await,
            None => Ok(net::open(&ZenohArgs::loopback("client", Some(&self.endpoint), None)).await?),
        }
    }

    /// A client session with the Zenoh config `config` (an identity of the secured
    /// profile), dialing this router.
    pub async fn session_as(&self, config: &std::path::Path) -> anyhow::Result<zenoh::Session> {
        let args = ZenohArgs {
            config_file: Some(config.to_owned()),
            connect: vec![self.endpoint.clone()],
            ..ZenohArgs::default()
        };
        Ok(net::open(&args).await?)
    }

    /// A client session that reaches the router through `endpoint` (a [`proxy`]).
    pub async fn session_via(&self, endpoint: &str) -> anyhow::Result<zenoh::Session> {
        Ok(net::open(&ZenohArgs::loopback("client", Some(endpoint), None)).await?)
    }

    /// The router's `host:port`, for a [`proxy`] in front of it.
    pub fn address(&self) -> &str {
        self.endpoint.trim_start_matches("tcp/")
    }

    /// `n` client sessions.
    pub async fn sessions(&self, n: usize) -> anyhow::Result<Vec<zenoh::Session>> {
        let mut v = Vec::with_capacity(n);
        for _ in 0..n {
            v.push(self.session().await?);
        }
        Ok(v)
    }

    /// Closes the router.
    pub async fn close(self) -> anyhow::Result<()> {
        self.router.close().await.map_err(|e| anyhow!("closing the router: {e}"))
    }
}

/// The locator of `router` that starts with `prefix`.
async fn bound(router: &zenoh::Session, prefix: &str) -> anyhow::Result<String> {
    router
        .info()
        .locators()
        .await
        .iter()
        .map(ToString::to_string)
        .find(|l| l.starts_with(prefix))
        .with_context(|| format!("the router reports no {prefix} locator"))
}

/// Closes every session of `sessions` (at once, for at most 30 s; one that cannot close
/// is logged).
pub async fn close_all(sessions: Vec<zenoh::Session>) -> anyhow::Result<()> {
    net::close_all(sessions, Duration::from_secs(30)).await;
    Ok(())
}

/// A coordinator running as a task on its own session.
#[derive(Debug)]
pub struct RunningCoordinator {
    shutdown: CancellationToken,
    handle: tokio::task::JoinHandle<Result<RunSummary, ntm_coordinator::CoordinatorError>>,
    session: zenoh::Session,
}

/// What a started coordinator is waited for: its coordinator token (it is active) or its
/// candidate token (it may stand by, another being active).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Expect {
    /// Return once the fleet's coordinator token is visible.
    Active,
    /// Return once its own candidate token is visible.
    Standby,
}

impl RunningCoordinator {
    /// Starts a coordinator on a session of its own and returns once its liveliness token
    /// is visible on the fabric.
    pub async fn start(fabric: &Fabric, config: CoordinatorConfig, planner: Arc<Planner>) -> anyhow::Result<Self> {
        Self::start_on(fabric, fabric.session().await?, config, planner, Expect::Active).await
    }

    /// Starts a coordinator on `session` (for instance one through a [`proxy`]) and returns
    /// once the token `expect` names is visible on the fabric.
    pub async fn start_on(
        fabric: &Fabric,
        session: zenoh::Session,
        config: CoordinatorConfig,
        planner: Arc<Planner>,
        expect: Expect,
    ) -> anyhow::Result<Self> {
        let keys = match config.regions {
            Some(split) => FleetKeys::new(&config.fleet).in_region(split.index),
            None => FleetKeys::new(&config.fleet),
        };
        let (token, what) = match expect {
            Expect::Active => (keys.coordinator_alive(), "the coordinator's liveliness token"),
            Expect::Standby => (keys.candidate(config.rank, &config.id), "the coordinator's candidate token"),
        };
        let probe = fabric.session().await?;
        let alive = probe.liveliness().declare_subscriber(&token).history(true).await.map_err(|e| anyhow!("{e}"))?;
        let shutdown = CancellationToken::new();
        let handle = tokio::spawn(ntm_coordinator::run(session.clone(), config, planner, shutdown.clone()));
        within(Duration::from_secs(30), what, async {
            while let Ok(s) = alive.recv_async().await {
                if s.kind() == SampleKind::Put {
                    return;
                }
            }
        })
        .await?;
        probe.close().await.map_err(|e| anyhow!("{e}"))?;
        Ok(Self { shutdown, handle, session })
    }

    /// Kills it as a crash would: its task is dropped mid-whatever and its session closed
    /// under it, so that the router drops its tokens (nothing is shut down in order).
    pub async fn kill(self) -> anyhow::Result<()> {
        self.handle.abort();
        let _ = self.handle.await;
        self.session.close().await.map_err(|e| anyhow!("{e}"))
    }

    /// Stops it (its token vanishes) and returns what it did.
    pub async fn stop(self) -> anyhow::Result<RunSummary> {
        self.shutdown.cancel();
        let summary = within(Duration::from_secs(30), "the coordinator to stop", self.handle).await???;
        self.session.close().await.map_err(|e| anyhow!("{e}"))?;
        Ok(summary)
    }
}

/// Zenoh's results (boxed errors) as `anyhow` results, for `?` in tests.
pub trait Z<T> {
    /// The result with its error as text.
    fn z(self) -> anyhow::Result<T>;
}

impl<T, E: std::fmt::Display> Z<T> for Result<T, E> {
    fn z(self) -> anyhow::Result<T> {
        self.map_err(|e| anyhow!("{e}"))
    }
}
