//! A lossless iceoryx2 topic never drops a message: a publisher whose subscriber has not read
//! yet (here: has not even connected its side, the case iceoryx2 0.10 drops silently) waits,
//! and every message arrives, in order, once the subscriber reads.

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use cardiotwin_msgs::Qos;
use cardiotwin_runtime::bus::{Bus, IceoryxTransport};

const LOSSLESS: Qos = Qos {
    latched: false,
    lossless: true,
    large: false,
};

#[test]
fn a_full_subscriber_holds_the_publisher_and_loses_nothing() {
    let session = format!("ioxloss{}", std::process::id());
    let transport = Arc::new(IceoryxTransport::new(&format!("{session}-a")).expect("iceoryx2"));
    let bus = Bus::new(transport.clone(), &session, "a").expect("bus");
    let mut sub = bus
        .raw_subscriber("probe", LOSSLESS, 64)
        .expect("subscriber");
    let mut publisher = bus.raw_publisher("probe", LOSSLESS, 64).expect("publisher");
    const N: usize = 150;
    let sent = Arc::new(AtomicUsize::new(0));
    let count = sent.clone();
    let writer = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(
            std::env::var("PRE")
                .ok()
                .and_then(|v| v.parse().ok())
                .unwrap_or(0),
        ));
        for i in 0..N {
            let bytes = (i as u64).to_le_bytes();
            publisher
                .publish_with(8, &mut |b| b.copy_from_slice(&bytes))
                .expect("publish");
            count.store(i + 1, Ordering::SeqCst);
        }
    });
    // Nobody reads for a while: the publisher must stop at the subscriber's buffer.
    std::thread::sleep(Duration::from_millis(
        std::env::var("PAUSE")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(1500),
    ));
    let parked = sent.load(Ordering::SeqCst);
    assert!(
        parked < N,
        "the publisher sent all {N} into a subscriber that never read"
    );
    let mut got = Vec::new();
    while got.len() < N {
        let mut v = None;
        let ok = sub
            .recv_with(Duration::from_secs(5), &mut |p| {
                v = p
                    .get(..8)
                    .and_then(|b| b.try_into().ok())
                    .map(u64::from_le_bytes)
            })
            .expect("receive");
        assert!(
            ok,
            "only {} of {N} arrived (publisher parked at {parked})",
            got.len()
        );
        got.push(v.expect("8-byte payload"));
    }
    writer.join().expect("writer");
    let expected: Vec<u64> = (0..N as u64).collect();
    assert_eq!(got, expected, "parked at {parked}");
}
