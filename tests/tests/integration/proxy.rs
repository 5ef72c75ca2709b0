//! The fault proxy itself, against a TCP echo server: known delays, cuts and stalls.

use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use ntm_tests::proxy::{Delay, LinkFaults, ProxyHandle, Window};
use ntm_tests::within;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};

const LIMIT: Duration = Duration::from_secs(10);

/// An echo server on loopback; returns `host:port`.
async fn echo_server() -> anyhow::Result<String> {
    let listener = TcpListener::bind("127.0.0.1:0").await?;
    let addr = listener.local_addr()?.to_string();
    tokio::spawn(async move {
        while let Ok((mut s, _)) = listener.accept().await {
            tokio::spawn(async move {
                let mut buf = [0u8; 1024];
                while let Ok(n) = s.read(&mut buf).await {
                    if n == 0 || s.write_all(&buf[..n]).await.is_err() {
                        break;
                    }
                }
            });
        }
    });
    Ok(addr)
}

fn addr_of(endpoint: &str) -> &str {
    endpoint.trim_start_matches("tcp/")
}

async fn round_trip(s: &mut TcpStream) -> anyhow::Result<Duration> {
    let t = Instant::now();
    s.write_all(b"ping").await?;
    let mut buf = [0u8; 4];
    s.read_exact(&mut buf).await?;
    anyhow::ensure!(&buf == b"ping", "echoed {buf:?}");
    Ok(t.elapsed())
}

#[tokio::test]
async fn delays_add_up_per_direction_and_jitter_stays_in_its_band() -> anyhow::Result<()> {
    let upstream = echo_server().await?;
    let faults = LinkFaults {
        up: Delay { one_way: Duration::from_millis(60), jitter: Duration::from_millis(20) },
        down: Delay { one_way: Duration::from_millis(40), jitter: Duration::ZERO },
        ..Default::default()
    };
    let proxy = ProxyHandle::start(&upstream, 7, faults).await?;
    let mut s = within(LIMIT, "connect", TcpStream::connect(addr_of(&proxy.endpoint))).await??;
    for _ in 0..5 {
        let rtt = within(LIMIT, "echo", round_trip(&mut s)).await??;
        // 60 ± 20 up plus 40 down, and some scheduling slack above.
        assert!(rtt >= Duration::from_millis(80), "{rtt:?}");
        assert!(rtt < Duration::from_millis(250), "{rtt:?}");
    }
    proxy.stop().await;
    Ok(())
}

#[tokio::test]
async fn a_cut_breaks_the_link_and_refuses_reconnection_for_its_duration() -> anyhow::Result<()> {
    let upstream = echo_server().await?;
    let cut = Window { at: Duration::from_millis(200), for_: Duration::from_millis(600) };
    let proxy = ProxyHandle::start(&upstream, 1, LinkFaults { cuts: vec![cut], ..Default::default() }).await?;
    let mut s = within(LIMIT, "connect", TcpStream::connect(addr_of(&proxy.endpoint))).await??;
    within(LIMIT, "echo before the cut", round_trip(&mut s)).await??;
    // The cut closes the link: the read sees the end of the stream (or an error).
    let mut buf = [0u8; 1];
    let n = within(LIMIT, "the cut", s.read(&mut buf)).await?.unwrap_or(0);
    assert_eq!(n, 0, "the link is closed by the cut");
    let cut_seen = Instant::now();
    // Reconnections are closed at once while the cut lasts...
    let mut refused = 0;
    let reconnected = loop {
        let mut s = within(LIMIT, "reconnect", TcpStream::connect(addr_of(&proxy.endpoint))).await??;
        match within(LIMIT, "echo after reconnecting", round_trip(&mut s)).await? {
            Ok(_) => break cut_seen.elapsed(),
            Err(_) => refused += 1,
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    assert!(refused > 0, "reconnections during the cut were refused");
    assert!(reconnected >= Duration::from_millis(500), "the link came back after {reconnected:?}");
    assert_eq!(proxy.stats.cuts.load(Ordering::Relaxed), 1);
    assert!(proxy.stats.refused.load(Ordering::Relaxed) >= refused);
    proxy.stop().await;
    Ok(())
}

#[tokio::test]
async fn a_stall_holds_every_byte_for_its_duration_and_keeps_the_link() -> anyhow::Result<()> {
    let upstream = echo_server().await?;
    let stall = Window { at: Duration::from_millis(200), for_: Duration::from_millis(600) };
    let proxy = ProxyHandle::start(&upstream, 1, LinkFaults { stalls: vec![stall], ..Default::default() }).await?;
    let started = Instant::now();
    let mut s = within(LIMIT, "connect", TcpStream::connect(addr_of(&proxy.endpoint))).await??;
    let before = within(LIMIT, "echo before the stall", round_trip(&mut s)).await??;
    assert!(before < Duration::from_millis(150), "{before:?}");
    tokio::time::sleep_until((started + Duration::from_millis(300)).into()).await;
    // Sent 300 ms in, inside the stall: it comes back when the stall ends (800 ms), on the
    // same connection.
    within(LIMIT, "echo through the stall", round_trip(&mut s)).await??;
    let back = started.elapsed();
    assert!(back >= Duration::from_millis(780), "the stall held the bytes: back after {back:?}");
    assert!(back < Duration::from_millis(1500), "{back:?}");
    let after = within(LIMIT, "echo after the stall", round_trip(&mut s)).await??;
    assert!(after < Duration::from_millis(150), "{after:?}");
    assert_eq!(proxy.stats.links.load(Ordering::Relaxed), 1, "one connection throughout");
    assert_eq!(proxy.stats.stalls.load(Ordering::Relaxed), 1);
    proxy.stop().await;
    Ok(())
}
