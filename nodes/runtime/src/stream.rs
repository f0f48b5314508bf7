//! What a reader of a lossless stream (VmFrames into the ECG node, ECG blocks into the
//! diagnosis) checks so that a lost message fails the run loudly instead of leaving a hole in
//! an ECG or a node waiting for a final message that will never come. Publishers number their
//! messages (`Header::sequence`), so a gap shows; and a publisher reports `done` on the status
//! topic once it sent its last message (or, on Zenoh, its liveliness token goes when it
//! leaves), so a lost tail shows too.

use std::collections::{BTreeMap, BTreeSet};
use std::time::{Duration, Instant};

use cardiotwin_msgs::{Header, NodeStatus};

use crate::bus::{Bus, BusError, NodeWatch, Subscriber};
use crate::node::NodeState;

/// How long a reader waits for the next message after its publisher ended (reported done or
/// failed, or left the network) before it calls the rest of the stream lost. Queued messages keep arriving while it waits, so this
/// only needs to cover a pause in delivery, not the whole backlog.
pub const FINAL_MESSAGE_GRACE: Duration = Duration::from_secs(15);

/// A lossless stream that lost messages.
#[derive(Debug, thiserror::Error)]
pub enum StreamLoss {
    #[error(
        "{topic}: {missing} message(s) from {source_node} never arrived (sequence {expected} \
         expected, {got} came, at {sim_time_ms} ms): lost in transit, or a bag recorded at a \
         lower rate replayed into a node that needs every message"
    )]
    Gap {
        topic: String,
        source_node: String,
        expected: u64,
        got: u64,
        missing: u64,
        sim_time_ms: f64,
    },
    #[error(
        "{topic}: {source_node} {how}, but its final message never arrived ({seen}, and \
         nothing came for {waited_s:.0} s): the rest of the stream was lost"
    )]
    Tail {
        topic: String,
        source_node: String,
        /// "reported done", "failed" or "left the network".
        how: &'static str,
        /// What did arrive: "the last one here is at 412 ms", or "none ever arrived here".
        seen: String,
        waited_s: f64,
    },
}

/// Where one publisher's stream stands.
#[derive(Debug, Clone)]
struct SourceState {
    next_sequence: u64,
    last_sim_time_ms: f64,
}

/// Checks one stream's messages for gaps, and its publishers' ends (a done or failed report,
/// or their liveliness token withdrawn) for a lost tail.
pub struct StreamWatch {
    topic: String,
    /// Node kinds that publish this stream (the ECG node's VmFrames come from a `solver`),
    /// watched even before a message of theirs arrived.
    producer_kinds: Vec<String>,
    status: Subscriber<NodeStatus>,
    nodes: Option<NodeWatch>,
    sources: BTreeMap<String, SourceState>,
    producers: BTreeSet<String>,
    last_message: Instant,
    /// Producers that ended, when this reader learnt it, and how.
    ended: BTreeMap<String, (Instant, &'static str)>,
    grace: Duration,
}

impl std::fmt::Debug for StreamWatch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "StreamWatch({})", self.topic)
    }
}

impl StreamWatch {
    /// Watches `topic` on `bus`, published by nodes of `producer_kinds` (and any node whose
    /// messages arrive). Create it with the stream's subscriber, before the publisher starts,
    /// so that its end cannot pass unseen.
    pub fn new(bus: &Bus, topic: &str, producer_kinds: &[&str]) -> Result<Self, BusError> {
        Self::with_grace(bus, topic, producer_kinds, FINAL_MESSAGE_GRACE)
    }

    /// As [`StreamWatch::new`] with another grace period for the final message.
    pub fn with_grace(
        bus: &Bus,
        topic: &str,
        producer_kinds: &[&str],
        grace: Duration,
    ) -> Result<Self, BusError> {
        Ok(Self {
            topic: bus.key(topic),
            producer_kinds: producer_kinds.iter().map(|k| k.to_string()).collect(),
            status: bus.subscriber()?,
            nodes: bus.watch_nodes()?,
            sources: BTreeMap::new(),
            producers: BTreeSet::new(),
            last_message: Instant::now(),
            ended: BTreeMap::new(),
            grace,
        })
    }

    /// Notes one message of the stream; an error when messages before it went missing. A
    /// sequence that goes back is a restarted publisher, which starts a new stream.
    pub fn observe(&mut self, header: &Header) -> Result<(), StreamLoss> {
        self.last_message = Instant::now();
        self.drain_status();
        let next = SourceState {
            next_sequence: header.sequence.saturating_add(1),
            last_sim_time_ms: header.sim_time_ms,
        };
        let previous = self.sources.insert(header.source_node.clone(), next);
        self.producers.insert(header.source_node.clone());
        match previous {
            Some(p) if header.sequence > p.next_sequence => Err(StreamLoss::Gap {
                topic: self.topic.clone(),
                source_node: header.source_node.clone(),
                expected: p.next_sequence,
                got: header.sequence,
                missing: header.sequence - p.next_sequence,
                sim_time_ms: header.sim_time_ms,
            }),
            Some(p) if header.sequence < p.next_sequence => {
                tracing::info!(topic = %self.topic, source = %header.source_node, "sequence restarted at {}: a new publisher", header.sequence);
                self.ended.remove(&header.source_node);
                Ok(())
            }
            _ => Ok(()),
        }
    }

    /// Call while waiting for the next message: an error once a producer of this stream
    /// ended and nothing has come for the grace period since.
    pub fn check_idle(&mut self) -> Result<(), StreamLoss> {
        self.drain_status();
        let quiet = self.last_message.elapsed();
        if quiet < self.grace {
            return Ok(());
        }
        let Some((node, (_, how))) = self
            .ended
            .iter()
            .find(|(_, (since, _))| since.elapsed() >= self.grace)
        else {
            return Ok(());
        };
        let seen = match self.sources.get(node) {
            Some(s) => format!("the last one here is at {} ms", s.last_sim_time_ms),
            None => "none ever arrived here".into(),
        };
        Err(StreamLoss::Tail {
            topic: self.topic.clone(),
            source_node: node.clone(),
            how,
            seen,
            waited_s: quiet.as_secs_f64(),
        })
    }

    /// Takes the status reports and liveliness changes queued so far (on every call: a full
    /// status queue would hold up the stream itself on Zenoh, where one link carries both).
    fn drain_status(&mut self) {
        while let Ok(Some(s)) = self.status.recv(Duration::ZERO) {
            if self.producer_kinds.contains(&s.kind) {
                self.producers.insert(s.node.clone());
            }
            let how = match s.state.as_str() {
                x if x == NodeState::Done.as_str() => "reported done",
                x if x == NodeState::Failed.as_str() => "failed",
                _ => continue,
            };
            if self.producers.contains(&s.node) {
                self.ended.entry(s.node).or_insert((Instant::now(), how));
            }
        }
        while let Some((node, alive)) = self.nodes.as_ref().and_then(NodeWatch::try_next) {
            if !self.producers.contains(&node) {
                continue;
            }
            if alive {
                // Back after a link drop: only its own report ends it now.
                if matches!(self.ended.get(&node), Some((_, LEFT))) {
                    self.ended.remove(&node);
                }
            } else {
                self.ended.entry(node).or_insert((Instant::now(), LEFT));
            }
        }
    }
}

/// How a producer ended whose liveliness token went.
const LEFT: &str = "left the network";

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use super::*;
    use crate::bus::InProcTransport;

    fn header(source: &str, sequence: u64) -> Header {
        Header {
            sequence,
            sim_time_ms: sequence as f64,
            source_node: source.into(),
            ..Header::default()
        }
    }

    fn bus(t: &InProcTransport, node: &str) -> Bus {
        Bus::new(Arc::new(t.clone()), "streamwatch", node).expect("bus")
    }

    fn report(bus: &Bus, node: &str, kind: &str, state: NodeState) {
        let mut status = bus.publisher::<NodeStatus>().expect("status publisher");
        status
            .publish(&mut NodeStatus {
                node: node.into(),
                kind: kind.into(),
                state: state.as_str().into(),
                ..NodeStatus::default()
            })
            .expect("status");
    }

    #[test]
    fn a_gap_in_a_publishers_sequence_is_a_loss_naming_it() {
        let t = InProcTransport::new();
        let mut watch = StreamWatch::new(&bus(&t, "ecg"), "vm", &[]).expect("watch");
        for s in 0..5 {
            watch.observe(&header("solver", s)).expect("in order");
        }
        // Another publisher's numbering is its own.
        watch
            .observe(&header("replay", 40))
            .expect("first of another source");
        let err = watch.observe(&header("solver", 8)).expect_err("3 lost");
        let text = err.to_string();
        assert!(
            matches!(
                err,
                StreamLoss::Gap {
                    missing: 3,
                    expected: 5,
                    got: 8,
                    ..
                }
            ),
            "{text}"
        );
        assert!(
            text.contains("solver") && text.contains("cardiotwin/streamwatch/vm"),
            "{text}"
        );
        // A restarted publisher numbers from 0 again: a new stream, not a loss.
        watch.observe(&header("solver", 0)).expect("restart");
        watch
            .observe(&header("solver", 1))
            .expect("restart continues");
    }

    #[test]
    fn a_producer_done_without_its_final_message_is_a_lost_tail() {
        let t = InProcTransport::new();
        let solver = bus(&t, "solver");
        let grace = Duration::from_millis(300);
        let mut watch =
            StreamWatch::with_grace(&bus(&t, "ecg"), "vm", &["solver"], grace).expect("watch");
        watch.observe(&header("solver", 0)).expect("first");
        // Done reports of nodes that publish nothing here, and running reports, change nothing.
        report(&solver, "recorder", "recorder", NodeState::Done);
        report(&solver, "solver", "solver", NodeState::Running);
        std::thread::sleep(grace * 2);
        watch.check_idle().expect("the producer is still running");
        report(&solver, "solver", "solver", NodeState::Done);
        watch.check_idle().expect("within the grace period");
        std::thread::sleep(grace * 2);
        let err = watch.check_idle().expect_err("the tail never came");
        assert!(
            matches!(&err, StreamLoss::Tail { source_node, how: "reported done", .. } if source_node == "solver"),
            "{err}"
        );
        assert!(err.to_string().contains("at 0 ms"), "{err}");
    }

    #[test]
    fn a_producer_of_the_named_kind_done_before_any_message_is_a_lost_stream() {
        let t = InProcTransport::new();
        let grace = Duration::from_millis(200);
        let mut watch =
            StreamWatch::with_grace(&bus(&t, "ecg"), "vm", &["solver"], grace).expect("watch");
        report(&bus(&t, "solver-2"), "solver-2", "solver", NodeState::Done);
        watch.check_idle().expect("the report just came");
        std::thread::sleep(grace * 2);
        let err = watch.check_idle().expect_err("nothing ever came");
        assert!(err.to_string().contains("none ever arrived"), "{err}");
        // Without the kind, a node that never published here is not this stream's producer.
        let mut other = StreamWatch::with_grace(&bus(&t, "ecg"), "vm", &[], grace).expect("watch");
        report(&bus(&t, "solver-2"), "solver-2", "solver", NodeState::Done);
        other.check_idle().expect("the report just came");
        std::thread::sleep(grace * 2);
        other.check_idle().expect("not a producer of this stream");
    }
}
