//! In-process bus for unit tests: the same topics and QoS, over channels.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use crossbeam_channel::{Receiver, RecvTimeoutError, Sender, bounded};

use super::{BusError, RawPublisher, RawSubscriber, TopicSpec, Transport, TransportKind};

#[derive(Default)]
struct Topic {
    subscribers: Vec<Sender<Arc<Vec<u8>>>>,
    latest: Option<Arc<Vec<u8>>>,
}

/// Shared by every node of a test; clone it to hand it to several buses.
#[derive(Clone, Default)]
pub struct InProcTransport {
    topics: Arc<Mutex<HashMap<String, Topic>>>,
}

impl std::fmt::Debug for InProcTransport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("InProcTransport")
    }
}

impl InProcTransport {
    pub fn new() -> Self {
        Self::default()
    }
}

impl Transport for InProcTransport {
    fn kind(&self) -> TransportKind {
        TransportKind::Inproc
    }

    fn publisher(&self, topic: &TopicSpec) -> Result<Box<dyn RawPublisher>, BusError> {
        Ok(Box::new(InProcPublisher {
            topics: self.topics.clone(),
            spec: topic.clone(),
        }))
    }

    fn subscriber(&self, topic: &TopicSpec) -> Result<Box<dyn RawSubscriber>, BusError> {
        let (tx, rx) = bounded(if topic.qos.large { 4 } else { 256 });
        let mut topics = self.topics.lock().map_err(|_| BusError::Closed)?;
        let t = topics.entry(topic.key.clone()).or_default();
        if topic.qos.latched
            && let Some(l) = &t.latest
        {
            let _ = tx.try_send(l.clone());
        }
        t.subscribers.push(tx);
        Ok(Box::new(InProcSubscriber { rx }))
    }
}

struct InProcPublisher {
    topics: Arc<Mutex<HashMap<String, Topic>>>,
    spec: TopicSpec,
}

impl RawPublisher for InProcPublisher {
    fn publish_with(
        &mut self,
        len: usize,
        fill: &mut dyn FnMut(&mut [u8]),
    ) -> Result<(), BusError> {
        let mut bytes = vec![0u8; len];
        fill(&mut bytes);
        let payload = Arc::new(bytes);
        let senders = {
            let mut topics = self.topics.lock().map_err(|_| BusError::Closed)?;
            let t = topics.entry(self.spec.key.clone()).or_default();
            if self.spec.qos.latched {
                t.latest = Some(payload.clone());
            }
            t.subscribers.clone()
        };
        // Sent outside the lock: a lossless send may wait for a slow subscriber.
        let mut alive = Vec::with_capacity(senders.len());
        for s in senders {
            let sent = if self.spec.qos.lossless {
                s.send(payload.clone()).is_ok()
            } else {
                !matches!(
                    s.try_send(payload.clone()),
                    Err(crossbeam_channel::TrySendError::Disconnected(_))
                )
            };
            alive.push(sent);
        }
        if alive.contains(&false)
            && let Ok(mut topics) = self.topics.lock()
            && let Some(t) = topics.get_mut(&self.spec.key)
        {
            // Subscribers that were dropped: their channels are disconnected.
            let mut i = 0;
            t.subscribers.retain(|_| {
                let keep = alive.get(i).copied().unwrap_or(true);
                i += 1;
                keep
            });
        }
        Ok(())
    }
}

struct InProcSubscriber {
    rx: Receiver<Arc<Vec<u8>>>,
}

impl RawSubscriber for InProcSubscriber {
    fn recv_with(
        &mut self,
        timeout: Duration,
        on_payload: &mut dyn FnMut(&[u8]),
    ) -> Result<bool, BusError> {
        match self.rx.recv_timeout(timeout) {
            Ok(p) => {
                on_payload(&p);
                Ok(true)
            }
            Err(RecvTimeoutError::Timeout) => Ok(false),
            Err(RecvTimeoutError::Disconnected) => Err(BusError::Closed),
        }
    }
}
