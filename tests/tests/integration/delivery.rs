//! ntm's delivery settings under a lagging subscriber: Zenoh's defaults drop samples
//! (measured on this machine: 4,249 of 20,000 1-KiB samples arrived), ntm's publishers
//! (reliable, congestion control `block`) and subscribers (bounded FIFO) must lose none
//! and keep their order.

use std::time::Duration;

use ntm_net::{self as net, Urgency};
use ntm_tests::{Fabric, Z, within};

use crate::support::SERIAL;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_lagging_subscriber_loses_nothing() -> anyhow::Result<()> {
    const SAMPLES: u32 = 20_000;
    let _serial = SERIAL.lock().await;
    let fabric = Fabric::start().await?;
    let (tx, rx) = (fabric.session().await?, fabric.session().await?);
    let key = "ntm/v1/delivery-test/agent/x/state".to_owned();
    let sub = rx.declare_subscriber(key.clone()).with(net::queue()).await.z()?;
    let publisher = net::publisher(&tx, key, Urgency::Data).await?;
    within(Duration::from_secs(30), "the subscriber to match", async {
        while !publisher.matching_status().await.is_ok_and(|m| m.matching()) {
            tokio::task::yield_now().await;
        }
    })
    .await?;
    let reader = tokio::spawn(async move {
        let mut next = 0u32;
        while next < SAMPLES {
            let s = sub.recv_async().await.z()?;
            let bytes = s.payload().to_bytes();
            let got = u32::from_le_bytes(bytes[..4].try_into()?);
            anyhow::ensure!(got == next, "sample {got} arrived where {next} was due");
            next += 1;
            if next.is_multiple_of(1_000) {
                // Lag: the queue fills and Zenoh must hold the publisher back.
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
        }
        anyhow::Ok(next)
    });
    for i in 0..SAMPLES {
        let mut payload = vec![0u8; 1024];
        payload[..4].copy_from_slice(&i.to_le_bytes());
        publisher.put(payload).await.z()?;
    }
    let received = within(Duration::from_secs(120), "every sample", reader).await???;
    assert_eq!(received, SAMPLES);
    drop(publisher);
    tx.close().await.z()?;
    rx.close().await.z()?;
    fabric.close().await
}
