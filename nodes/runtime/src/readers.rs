//! The reader threads of a node that listens to many topics at once (the recorder, the live
//! view, the ROS 2 bridge): one thread per subscription, each blocking in its transport's
//! receive, all handing payloads to one bounded channel, so a burst on one topic never delays
//! another and a slow consumer pushes back on the bus instead of growing memory.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use cardiotwin_msgs::vm_frame::VmFrameView;
use crossbeam_channel::{Receiver, Sender, bounded};

use crate::NodeError;
use crate::bus::{BusError, RawSubscriber, wall_time_ns};

/// A payload as a reader thread received it.
#[derive(Debug)]
pub struct Incoming {
    /// Which subscription, as given to [`spawn_reader`].
    pub sub: usize,
    /// Unix time of receipt, ns.
    pub log_time: u64,
    pub bytes: Vec<u8>,
}

/// Decides, before the copy, whether a received payload is kept.
pub type KeepFn = Box<dyn FnMut(&[u8]) -> bool + Send>;

/// A reader filter that keeps one VmFrame in `stride` (and the final one): frames are large
/// and most are dropped.
pub fn keep_vm_stride(stride: u64) -> KeepFn {
    Box::new(move |bytes| {
        VmFrameView::parse(bytes)
            .map(|v| v.final_frame || v.header.sequence.is_multiple_of(stride))
            .unwrap_or(true)
    })
}

/// The reader threads of a node that listens to many topics (the recorder, the live view):
/// one thread per subscription, all handing payloads to one bounded channel.
#[derive(Debug)]
pub struct Readers {
    tx: Sender<Incoming>,
    rx: Receiver<Incoming>,
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<Result<(), BusError>>>,
}

impl Default for Readers {
    fn default() -> Self {
        let (tx, rx) = bounded(1024);
        Self {
            tx,
            rx,
            stop: Arc::new(AtomicBool::new(false)),
            threads: Vec::new(),
        }
    }
}

impl Readers {
    /// Readers that are already stopping: what takes the place of readers being drained,
    /// so nothing subscribed meanwhile is left reading.
    pub fn stopped() -> Self {
        let r = Self::default();
        r.stop.store(true, Ordering::SeqCst);
        r
    }

    /// Whether these readers are stopping (no new subscription is worth making).
    pub fn is_stopped(&self) -> bool {
        self.stop.load(Ordering::SeqCst)
    }

    /// Reads `raw` on a thread of its own; its payloads come out of [`recv`](Self::recv)
    /// tagged `sub`. `keep`, if given, drops payloads before they are copied.
    pub fn spawn(&mut self, sub: usize, raw: Box<dyn RawSubscriber>, keep: Option<KeepFn>) {
        if self.is_stopped() {
            return;
        }
        self.threads.push(spawn_reader(
            sub,
            raw,
            self.tx.clone(),
            self.stop.clone(),
            keep,
        ));
    }

    /// Payloads handed over and not yet received.
    pub fn queued(&self) -> usize {
        self.rx.len()
    }

    /// The next payload, if one arrives within `timeout`.
    pub fn recv(&self, timeout: Duration) -> Option<Incoming> {
        self.rx.recv_timeout(timeout).ok()
    }

    /// Fails when a reader has stopped on its own: with its bus error, or because it panicked.
    pub fn check(&mut self) -> Result<(), NodeError> {
        if let Some(i) = self.threads.iter().position(JoinHandle::is_finished) {
            let h = self.threads.swap_remove(i);
            match h.join() {
                Ok(Ok(())) => {}
                Ok(Err(e)) => return Err(e.into()),
                Err(_) => return Err(NodeError::Compute("a reader thread panicked".into())),
            }
        }
        Ok(())
    }

    /// Stops the readers and hands `handle` what they still deliver until every one has
    /// finished (received meanwhile, so a full channel cannot keep them from finishing), or
    /// until `limit` has passed: a node that is stopping must finish its files within the
    /// launcher's grace even when a transport keeps a reader busy. Returns how many readers
    /// were still running then (left behind; the process ends them).
    pub fn drain(&mut self, limit: Duration, mut handle: impl FnMut(Incoming)) -> usize {
        self.stop.store(true, Ordering::SeqCst);
        let deadline = Instant::now() + limit;
        loop {
            match self.rx.recv_timeout(Duration::from_millis(20)) {
                Ok(m) => handle(m),
                Err(_)
                    if self.threads.iter().all(JoinHandle::is_finished) && self.rx.is_empty() =>
                {
                    break;
                }
                Err(_) => {}
            }
            if Instant::now() >= deadline {
                break;
            }
        }
        let (done, running): (Vec<_>, Vec<_>) =
            self.threads.drain(..).partition(JoinHandle::is_finished);
        for h in done {
            if let Ok(Err(e)) = h.join() {
                tracing::warn!("reader stopped with an error: {e}");
            }
        }
        running.len()
    }
}

/// Receives on one subscriber until `stop`, then drains what is already queued; `keep`, if
/// given, drops payloads before they are copied.
fn spawn_reader(
    sub: usize,
    mut raw: Box<dyn RawSubscriber>,
    tx: Sender<Incoming>,
    stop: Arc<AtomicBool>,
    mut keep: Option<KeepFn>,
) -> JoinHandle<Result<(), BusError>> {
    std::thread::spawn(move || {
        loop {
            let stopping = stop.load(Ordering::SeqCst);
            let timeout = if stopping {
                Duration::ZERO
            } else {
                Duration::from_millis(100)
            };
            let got = raw.recv_with(timeout, &mut |bytes| {
                if let Some(keep) = &mut keep
                    && !keep(bytes)
                {
                    return;
                }
                let _ = tx.send(Incoming {
                    sub,
                    log_time: u64::try_from(wall_time_ns()).unwrap_or(0),
                    bytes: bytes.to_vec(),
                });
            })?;
            if stopping && !got {
                return Ok(());
            }
        }
    })
}

/// How long a stopping node keeps handling what its readers still deliver before it finishes
/// (the recorder its bag): well inside the launcher's default grace of 5 s.
pub const DRAIN_LIMIT: Duration = Duration::from_secs(2);

#[cfg(test)]
mod tests {
    use super::*;

    /// A subscriber whose transport never runs dry (a publisher that keeps sending, or a
    /// transport that keeps reporting a payload).
    struct Flood;

    impl RawSubscriber for Flood {
        fn recv_with(
            &mut self,
            _timeout: Duration,
            on_payload: &mut dyn FnMut(&[u8]),
        ) -> Result<bool, BusError> {
            on_payload(&[0u8; 8]);
            Ok(true)
        }
    }

    /// A subscriber with two payloads left, then nothing.
    struct Two(u8);

    impl RawSubscriber for Two {
        fn recv_with(
            &mut self,
            timeout: Duration,
            on_payload: &mut dyn FnMut(&[u8]),
        ) -> Result<bool, BusError> {
            if self.0 < 2 {
                self.0 += 1;
                on_payload(&[self.0]);
                return Ok(true);
            }
            std::thread::sleep(timeout);
            Ok(false)
        }
    }

    #[test]
    fn drain_hands_over_what_is_left_and_ends() {
        let mut r = Readers::default();
        r.spawn(0, Box::new(Two(0)), None);
        let mut got = Vec::new();
        let left = r.drain(Duration::from_secs(30), |m| got.push(m.bytes));
        assert_eq!(left, 0);
        assert_eq!(got, vec![vec![1], vec![2]]);
    }

    #[test]
    fn drain_gives_up_on_a_reader_that_never_runs_dry() {
        let mut r = Readers::default();
        r.spawn(0, Box::new(Flood), None);
        r.spawn(1, Box::new(Two(0)), None);
        let started = Instant::now();
        let mut from_two = 0;
        let left = r.drain(Duration::from_millis(300), |m| {
            if m.sub == 1 {
                from_two += 1;
            }
        });
        assert_eq!(left, 1, "the flooded reader is left behind");
        assert_eq!(
            from_two, 2,
            "the other reader's payloads are all handed over"
        );
        assert!(
            started.elapsed() < Duration::from_secs(20),
            "drain must end"
        );
    }

    #[test]
    fn stopped_readers_start_nothing() {
        let mut r = Readers::stopped();
        assert!(r.is_stopped());
        r.spawn(0, Box::new(Flood), None);
        let left = r.drain(Duration::from_millis(200), |_| {});
        assert_eq!(left, 0);
        assert!(Readers::default().queued() == 0 && !Readers::default().is_stopped());
    }
}
