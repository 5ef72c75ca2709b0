//! A fault-injecting TCP proxy for loopback tests: it stands between one Zenoh client
//! and the router (one proxy per client, so that a client's reconnections meet the same
//! faults) and makes the link slow, jittery or cut, per direction, on a seeded schedule.
//! The kernel here has no `netem`, so the faults are made in user space.
//!
//! # Behaviour
//! - Every accepted connection gets a connection of its own to the upstream address;
//!   connections are numbered in accept order (a reconnection is the next number).
//! - Each direction delays every chunk it reads by `delay + U(-jitter, +jitter)`, drawn
//!   from a ChaCha8 stream seeded by `(seed, connection, direction)`. TCP keeps bytes in
//!   order, so a chunk never overtakes the one before it: its release time is at least
//!   the previous chunk's.
//! - Each of [`LinkFaults::cuts`] closes every live connection at its offset from the
//!   proxy's start and refuses new ones (closing them at once) for its duration: to the
//!   client and to the router it is a broken link, which Zenoh must notice and repair by
//!   itself.
//! - Each of [`LinkFaults::stalls`] holds every byte in both directions for its duration
//!   (the connections stay open and nothing is lost: a silent link, as a partition that
//!   heals is to TCP); a stall longer than Zenoh's lease makes both ends close the link.
//! - [`ProxyHandle::cut_all_for`] and [`ProxyHandle::stall_all_for`] do the same now, for
//!   scripted scenarios.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::time::Duration;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{Mutex, mpsc, watch};
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

/// One direction's delay.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Delay {
    /// Added to every chunk.
    pub one_way: Duration,
    /// Half-width of the uniform jitter added on top (never below zero in total).
    pub jitter: Duration,
}

/// When a fault comes and how long it lasts: a cut (the link broken at `at`, from the
/// proxy's start, and reconnections refused for `for_`) or a stall (nothing passes for
/// `for_`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Window {
    /// When, from the proxy's start.
    pub at: Duration,
    /// How long it lasts.
    pub for_: Duration,
}

/// The faults of the link.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LinkFaults {
    /// Client → upstream.
    pub up: Delay,
    /// Upstream → client.
    pub down: Delay,
    /// Cuts, in any order.
    pub cuts: Vec<Window>,
    /// Stalls, in any order.
    pub stalls: Vec<Window>,
}

/// Counters of what the proxy did, for the test's report.
#[derive(Debug, Default)]
pub struct ProxyStats {
    /// Connections accepted and connected upstream (reconnections included).
    pub links: AtomicUsize,
    /// Cuts made (scheduled or scripted).
    pub cuts: AtomicUsize,
    /// Connections refused while their link was cut.
    pub refused: AtomicUsize,
    /// Stalls made (scheduled or scripted).
    pub stalls: AtomicUsize,
    /// Bytes relayed, both directions.
    pub bytes: AtomicU64,
}

/// A running proxy; dropping it does not stop it, [`ProxyHandle::stop`] does.
#[derive(Clone)]
pub struct ProxyHandle {
    /// `tcp/127.0.0.1:<port>`: the endpoint clients connect to instead of the router.
    pub endpoint: String,
    /// What it did so far.
    pub stats: Arc<ProxyStats>,
    /// Until when new connections are refused (scripted partitions).
    refuse_until: Arc<Mutex<Option<Instant>>>,
    /// Bumped by a scripted cut: every live link closes on a change.
    cut_epoch: watch::Sender<u64>,
    /// Until when nothing is relayed (a stall); in the past when none is on.
    stalled_until: watch::Sender<Instant>,
    /// Stops the listener and every link.
    stop: CancellationToken,
    /// The listener's and the links' tasks.
    tasks: TaskTracker,
}

impl std::fmt::Debug for ProxyHandle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ProxyHandle").field("endpoint", &self.endpoint).field("stats", &self.stats).finish()
    }
}

/// A scheduled fault and its duration.
#[derive(Clone, Copy, Debug)]
enum Fault {
    /// [`ProxyHandle::cut_all_for`].
    Cut(Duration),
    /// [`ProxyHandle::stall_all_for`].
    Stall(Duration),
}

/// Relay buffer per read (bytes).
const CHUNK: usize = 16 * 1024;

impl ProxyHandle {
    /// Starts a proxy on `127.0.0.1:0` in front of `upstream` (`host:port`), with `seed`
    /// for the jitter draws and `faults` for its link.
    pub async fn start(upstream: &str, seed: u64, faults: LinkFaults) -> std::io::Result<Self> {
        let listener = TcpListener::bind("127.0.0.1:0").await?;
        let endpoint = format!("tcp/{}", listener.local_addr()?);
        let (cut_epoch, _) = watch::channel(0u64);
        let (stalled_until, _) = watch::channel(Instant::now());
        let handle = Self {
            endpoint,
            stats: Arc::new(ProxyStats::default()),
            refuse_until: Arc::new(Mutex::new(None)),
            cut_epoch,
            stalled_until,
            stop: CancellationToken::new(),
            tasks: TaskTracker::new(),
        };
        let start = Instant::now();
        for cut in faults.cuts.clone() {
            handle.schedule(start + cut.at, Fault::Cut(cut.for_));
        }
        for stall in faults.stalls.clone() {
            handle.schedule(start + stall.at, Fault::Stall(stall.for_));
        }
        let h = handle.clone();
        let upstream = upstream.to_owned();
        handle.tasks.spawn(async move { h.accept_loop(listener, upstream, seed, faults).await });
        Ok(handle)
    }

    /// Makes `fault` at `at`, unless the proxy stops first.
    fn schedule(&self, at: Instant, fault: Fault) {
        let h = self.clone();
        self.tasks.spawn(async move {
            tokio::select! {
                _ = h.stop.cancelled() => {}
                _ = tokio::time::sleep_until(at) => match fault {
                    Fault::Cut(for_) => h.cut_all_for(for_).await,
                    Fault::Stall(for_) => h.stall_all_for(for_),
                },
            }
        });
    }

    /// Holds every byte of every link, both directions, for `duration` from now (or longer,
    /// if a stall already holds them longer); the connections stay open.
    pub fn stall_all_for(&self, duration: Duration) {
        self.stats.stalls.fetch_add(1, Ordering::Relaxed);
        let end = Instant::now() + duration;
        self.stalled_until.send_modify(|t| *t = (*t).max(end));
    }

    /// Cuts every live connection now and refuses new ones for `duration` (or longer, if
    /// a cut already refuses them longer).
    pub async fn cut_all_for(&self, duration: Duration) {
        self.stats.cuts.fetch_add(1, Ordering::Relaxed);
        let mut until = self.refuse_until.lock().await;
        let end = Instant::now() + duration;
        *until = Some(until.map_or(end, |t| t.max(end)));
        drop(until);
        self.cut_epoch.send_modify(|e| *e += 1);
    }

    /// Stops accepting, closes every link and waits for their tasks.
    pub async fn stop(&self) {
        self.stop.cancel();
        self.tasks.close();
        self.tasks.wait().await;
    }

    async fn accept_loop(self, listener: TcpListener, upstream: String, seed: u64, faults: LinkFaults) {
        let mut next_link = 0usize;
        loop {
            let accepted = tokio::select! {
                _ = self.stop.cancelled() => return,
                a = listener.accept() => a,
            };
            let Ok((client, _)) = accepted else { continue };
            let refused = self.refuse_until.lock().await.is_some_and(|t| Instant::now() < t);
            if refused {
                self.stats.refused.fetch_add(1, Ordering::Relaxed);
                drop(client);
                continue;
            }
            let link = next_link;
            next_link += 1;
            let faults = faults.clone();
            let me = self.clone();
            let upstream = upstream.clone();
            self.tasks.spawn(async move {
                if let Ok(server) = TcpStream::connect(&upstream).await {
                    me.stats.links.fetch_add(1, Ordering::Relaxed);
                    me.relay(link, client, server, faults, seed).await;
                }
            });
        }
    }

    /// Relays connection `link` until either side closes, a cut comes, or the proxy stops.
    async fn relay(&self, link: usize, client: TcpStream, server: TcpStream, faults: LinkFaults, seed: u64) {
        let _ = (client.set_nodelay(true), server.set_nodelay(true));
        let (client_rx, client_tx) = client.into_split();
        let (server_rx, server_tx) = server.into_split();
        let link_done = CancellationToken::new();
        let stream = |direction: u64| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            rng.set_stream(2 * link as u64 + direction);
            rng
        };
        let pump = |rx, tx, delay, direction| {
            let stall = self.stalled_until.subscribe();
            pump(rx, tx, delay, stream(direction), stall, link_done.clone(), self.stats.clone())
        };
        let up = pump(client_rx, server_tx, faults.up, 0);
        let down = pump(server_rx, client_tx, faults.down, 1);
        let mut epoch = self.cut_epoch.subscribe();
        tokio::select! {
            _ = self.stop.cancelled() => {}
            _ = up => {}
            _ = down => {}
            _ = epoch.changed() => {}
        }
        // Dropping the halves closes both sockets: both ends see a broken link.
        link_done.cancel();
    }
}

/// Copies `rx` to `tx`, each chunk released `delay ± jitter` after it was read, never
/// before the previous one and never while `stall` lies ahead; ends when either side
/// closes or `done` is cancelled.
async fn pump(
    mut rx: tokio::net::tcp::OwnedReadHalf,
    mut tx: tokio::net::tcp::OwnedWriteHalf,
    delay: Delay,
    mut rng: ChaCha8Rng,
    stall: watch::Receiver<Instant>,
    done: CancellationToken,
    stats: Arc<ProxyStats>,
) {
    let (queue_tx, mut queue_rx) = mpsc::unbounded_channel::<(Instant, Vec<u8>)>();
    let reader = async {
        let mut buf = vec![0u8; CHUNK];
        let mut last_release = Instant::now();
        loop {
            let n = match rx.read(&mut buf).await {
                Ok(0) | Err(_) => return,
                Ok(n) => n,
            };
            let jitter_s = delay.jitter.as_secs_f64();
            let offset_s = if jitter_s > 0.0 { rng.gen_range(-jitter_s..=jitter_s) } else { 0.0 };
            let total = Duration::from_secs_f64((delay.one_way.as_secs_f64() + offset_s).max(0.0));
            last_release = last_release.max(Instant::now() + total);
            if queue_tx.send((last_release, buf[..n].to_vec())).is_err() {
                return;
            }
        }
    };
    let writer = async {
        while let Some((at, bytes)) = queue_rx.recv().await {
            tokio::time::sleep_until(at).await;
            // A stall may be made (or extended) while we sleep until its end.
            loop {
                let until = *stall.borrow();
                if until <= Instant::now() {
                    break;
                }
                tokio::time::sleep_until(until).await;
            }
            if tx.write_all(&bytes).await.is_err() {
                return;
            }
            stats.bytes.fetch_add(bytes.len() as u64, Ordering::Relaxed);
        }
    };
    tokio::select! {
        _ = done.cancelled() => {}
        _ = reader => {}
        _ = writer => {}
    }
}
