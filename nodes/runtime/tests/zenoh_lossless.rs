//! Lossless Zenoh topics under a slow reader, over real sessions on loopback:
//! - a reader that stops reading for longer than Zenoh's default 5 s block timeout (a node
//!   starved of CPU on a busy machine, or paused) holds its publisher, and every message
//!   arrives, in order, once it reads again. With Zenoh's default, the publisher's blocked put
//!   closes the link after 5 s and everything queued for the reader is lost;
//! - a publisher that closes while its last messages are still on their way to a slow reader
//!   (the solver ends while the ECG node is seconds behind) delivers them all before it goes.

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use cardiotwin_msgs::Qos;
use cardiotwin_runtime::bus::{Bus, RawPublisher, RawSubscriber, ZenohConfig, ZenohTransport};

const LOSSLESS_LARGE: Qos = Qos {
    latched: false,
    lossless: true,
    large: true,
};

/// 256 KiB messages.
const LEN: usize = 1 << 18;

/// A loopback port nobody listens on right now.
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port")
}

/// Two processes' worth of Zenoh: a writer listening on loopback and a reader connected to
/// it, with the reader's subscription known on the writer's side.
struct Link {
    writer_bus: Bus,
    /// Holds the reader's session open.
    reader_bus: Bus,
    publisher: Box<dyn RawPublisher>,
    sub: Box<dyn RawSubscriber>,
}

fn link(tag: &str) -> Link {
    let session = format!("{tag}{}", std::process::id());
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let writer_side = ZenohTransport::open(&ZenohConfig::loopback_peer(Some(&endpoint), &[]))
        .expect("publisher's session");
    let reader_side = ZenohTransport::open(&ZenohConfig::loopback_peer(None, &[&endpoint]))
        .expect("subscriber's session");
    let writer_bus = Bus::new(Arc::new(writer_side), &session, "writer").expect("bus");
    let reader_bus = Bus::new(Arc::new(reader_side), &session, "reader").expect("bus");
    let mut sub = reader_bus
        .raw_subscriber("probe", LOSSLESS_LARGE, LEN)
        .expect("subscriber");
    let mut publisher = writer_bus
        .raw_publisher("probe", LOSSLESS_LARGE, LEN)
        .expect("publisher");
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        publisher
            .publish_with(8, &mut |b| b.copy_from_slice(&u64::MAX.to_le_bytes()))
            .expect("probe");
        if sub
            .recv_with(Duration::from_millis(100), &mut |_| {})
            .expect("receive")
        {
            break;
        }
        assert!(Instant::now() < deadline, "the subscription never arrived");
    }
    while sub
        .recv_with(Duration::from_millis(200), &mut |_| {})
        .expect("receive")
    {}
    Link {
        writer_bus,
        reader_bus,
        publisher,
        sub,
    }
}

/// Publishes message `i` of the run: `LEN` bytes tagged with `i`.
fn publish_tagged(publisher: &mut dyn RawPublisher, i: usize) {
    let tag = (i as u64).to_le_bytes();
    publisher
        .publish_with(LEN, &mut |b| {
            b.fill(0xA5);
            b[..8].copy_from_slice(&tag);
        })
        .expect("publish");
}

/// The tag of the next whole message within `timeout`, or None.
fn recv_tagged(sub: &mut dyn RawSubscriber, timeout: Duration) -> Option<u64> {
    let mut tag = None;
    let ok = sub
        .recv_with(timeout, &mut |p| {
            assert_eq!(p.len(), LEN, "a whole message");
            tag = p
                .get(..8)
                .and_then(|b| b.try_into().ok())
                .map(u64::from_le_bytes);
        })
        .expect("receive");
    if ok {
        Some(tag.expect("8-byte tag"))
    } else {
        None
    }
}

#[test]
fn a_reader_paused_past_zenohs_block_timeout_loses_nothing() {
    let Link {
        writer_bus: _writer_bus,
        reader_bus: _reader_bus,
        mut publisher,
        mut sub,
    } = link("zenohloss");
    // 64 MiB in all: far more than the reader's queue and loopback's socket buffers hold,
    // so the publisher has to wait for the paused reader.
    const N: usize = 256;
    let sent = Arc::new(AtomicUsize::new(0));
    let count = sent.clone();
    let writer = std::thread::spawn(move || {
        for i in 0..N {
            publish_tagged(&mut *publisher, i);
            count.store(i + 1, Ordering::SeqCst);
        }
        publisher
    });
    std::thread::sleep(Duration::from_secs(8));
    let parked = sent.load(Ordering::SeqCst);
    assert!(
        parked < N,
        "the publisher got through all {N} while the reader was paused: dropped, not delivered"
    );
    let mut got = Vec::with_capacity(N);
    while got.len() < N {
        let tag = recv_tagged(&mut *sub, Duration::from_secs(20));
        let Some(tag) = tag else {
            panic!(
                "only {} of {N} arrived (publisher parked at {parked}): {:?}",
                got.len(),
                got.last()
            );
        };
        got.push(tag);
    }
    let _publisher = writer.join().expect("writer");
    let expected: Vec<u64> = (0..N as u64).collect();
    assert_eq!(got, expected, "publisher parked at {parked}");
}

#[test]
fn a_publisher_that_closes_with_a_backlog_delivers_it() {
    let Link {
        writer_bus,
        reader_bus: _reader_bus,
        mut publisher,
        mut sub,
    } = link("zenohtail");
    const N: usize = 200;
    let writer = std::thread::spawn(move || {
        for i in 0..N {
            publish_tagged(&mut *publisher, i);
        }
        drop(publisher);
        let closing = Instant::now();
        writer_bus.close().expect("close");
        drop(writer_bus);
        closing.elapsed()
    });
    // A reader that takes 40 ms a message: the writer is done long before it is.
    let mut got = Vec::with_capacity(N);
    while got.len() < N {
        let Some(tag) = recv_tagged(&mut *sub, Duration::from_secs(10)) else {
            break;
        };
        got.push(tag);
        std::thread::sleep(Duration::from_millis(40));
    }
    let closing = writer.join().expect("writer");
    eprintln!("the writer's close took {closing:?} (waiting for the reader's backlog)");
    assert_eq!(
        got.len(),
        N,
        "{} of {N} arrived; the writer's close took {closing:?}",
        got.len()
    );
    let expected: Vec<u64> = (0..N as u64).collect();
    assert_eq!(got, expected);
}
