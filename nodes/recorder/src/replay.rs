//! `cardiotwin bag replay`: publishes a bag's recorded payloads back onto the bus, on their
//! topics, paced by their recorded (log) times divided by a rate. Each payload is decoded with
//! its type, given the target session in its header (nodes refuse messages of another
//! session) and re-encoded; sequence, simulated and wall times are kept.
//!
//! Like the solver, replay can wait for named nodes to report `running` before it sends the
//! first message of a non-latched topic, and it serves latched topics (anatomy, electrodes,
//! parameters) to late joiners meanwhile, so a pipeline started beside it loses nothing.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::Path;
use std::time::{Duration, Instant};

use cardiotwin_msgs::NodeStatus;
use cardiotwin_runtime::bus::RawPublisher;
use cardiotwin_runtime::{Bus, ShutdownFlag, Subscriber};
use mcap::records::MessageHeader;
use serde::Serialize;

use crate::error::BagError;
use crate::read::{BagVisitor, ChannelRec, scan};
use cardiotwin_msgs::topics::{TypeInfo, type_for_schema_name};

/// How to replay.
#[derive(Debug, Clone)]
pub struct ReplayOptions {
    /// Speed factor: 1 keeps the recorded timing, 2 is twice as fast, 0 as fast as possible.
    pub rate: f64,
    /// Bus topics to replay; empty: every recorded topic except `status` (replayed statuses
    /// would impersonate the recorded nodes to the live ones).
    pub topics: Vec<String>,
    /// Nodes that must report `running` before the first non-latched message.
    pub wait_for: Vec<String>,
    /// How long to keep serving latched topics after the last message.
    pub linger: Duration,
}

impl Default for ReplayOptions {
    fn default() -> Self {
        Self {
            rate: 1.0,
            topics: Vec::new(),
            wait_for: Vec::new(),
            linger: Duration::from_secs(1),
        }
    }
}

/// What was replayed.
#[derive(Debug, Clone, Serialize)]
pub struct ReplayReport {
    pub messages: u64,
    pub per_topic: BTreeMap<String, u64>,
    /// Recorded messages of channels not replayed (other topics, JSON views).
    pub skipped: u64,
    pub interrupted: bool,
    pub wall_s: f64,
}

/// The bus topic a channel was recorded from.
fn bus_topic(c: &ChannelRec) -> Option<String> {
    c.metadata
        .get("bus_topic")
        .cloned()
        .or_else(|| c.topic.strip_prefix("/cardiotwin/").map(String::from))
}

/// Largest message per channel, so each publisher's shared memory is sized once.
#[derive(Default)]
struct Sizes(HashMap<u16, usize>);
impl BagVisitor for Sizes {
    fn message(&mut self, c: &ChannelRec, _h: &MessageHeader, data: &[u8]) -> Result<(), BagError> {
        let e = self.0.entry(c.id).or_default();
        *e = (*e).max(data.len());
        Ok(())
    }
}

struct Out {
    topic: String,
    info: TypeInfo,
    publisher: Box<dyn RawPublisher>,
}

struct Player<'a> {
    path: &'a Path,
    bus: &'a Bus,
    opts: &'a ReplayOptions,
    stop: &'a ShutdownFlag,
    outs: HashMap<u16, Out>,
    status: Option<Subscriber<NodeStatus>>,
    waited: bool,
    clock: Option<(u64, Instant)>,
    report: ReplayReport,
    last_serve: Instant,
}

impl Player<'_> {
    fn serve_latched(&mut self) -> Result<(), BagError> {
        for o in self.outs.values_mut() {
            if o.info.qos.latched {
                o.publisher.serve_late_joiners()?;
            }
        }
        self.last_serve = Instant::now();
        Ok(())
    }

    /// Blocks until every node of `wait_for` has reported running (or shutdown).
    fn wait_for_nodes(&mut self) -> Result<(), BagError> {
        let mut missing: BTreeSet<String> = self.opts.wait_for.iter().cloned().collect();
        let Some(status) = &mut self.status else {
            return Ok(());
        };
        if !missing.is_empty() {
            tracing::info!("waiting for {missing:?} to report running");
        }
        let mut status_msgs = Vec::new();
        while !missing.is_empty() && !self.stop.is_raised() {
            if let Some(s) = status.recv(Duration::from_millis(100))? {
                status_msgs.push(s);
            }
            for s in status_msgs.drain(..) {
                if s.state == "running" {
                    missing.remove(&s.node);
                }
            }
            for o in self.outs.values_mut() {
                if o.info.qos.latched {
                    o.publisher.serve_late_joiners()?;
                }
            }
        }
        Ok(())
    }

    /// Sleeps until the recorded time of `log_time`, serving latched topics meanwhile.
    fn pace(&mut self, log_time: u64) -> Result<(), BagError> {
        let (t0, start) = *self.clock.get_or_insert((log_time, Instant::now()));
        if self.opts.rate <= 0.0 {
            return Ok(());
        }
        let offset = log_time.saturating_sub(t0) as f64 / 1e9 / self.opts.rate;
        let due = start + Duration::from_secs_f64(offset);
        loop {
            let now = Instant::now();
            if now >= due || self.stop.is_raised() {
                return Ok(());
            }
            std::thread::sleep((due - now).min(Duration::from_millis(50)));
            if self.last_serve.elapsed() > Duration::from_millis(100) {
                self.serve_latched()?;
            }
        }
    }
}

impl BagVisitor for Player<'_> {
    fn message(&mut self, c: &ChannelRec, h: &MessageHeader, data: &[u8]) -> Result<(), BagError> {
        if self.stop.is_raised() {
            self.report.interrupted = true;
            return Ok(());
        }
        let Some(latched) = self.outs.get(&c.id).map(|o| o.info.qos.latched) else {
            self.report.skipped += 1;
            return Ok(());
        };
        if !latched && !self.waited {
            self.waited = true;
            self.wait_for_nodes()?;
            // Recorded time starts again here: the wait is not part of the recording.
            self.clock = None;
        }
        self.pace(h.log_time)?;
        let session = self.bus.session().to_string();
        let path = self.path;
        let Some(out) = self.outs.get_mut(&c.id) else {
            return Ok(());
        };
        let bytes = out
            .info
            .restamp(data, &session)
            .map_err(|e| BagError::Content {
                path: path.to_path_buf(),
                what: format!(
                    "message {} of {} is not a valid {}: {e}",
                    h.sequence, c.topic, out.info.type_name
                ),
            })?;
        // A full subscriber blocks the publish; meanwhile the latched topics are served, since
        // that subscriber's node may still wait for one of them before it reads this topic (on
        // iceoryx2 a node gets a latched topic's history only once its first receive has
        // connected its side and the publisher has updated its connections since): served
        // only before, both sides waited, and CI saw the ecg node never get the anatomy.
        let started = Instant::now();
        loop {
            let Some(out) = self.outs.get_mut(&c.id) else {
                return Ok(());
            };
            let sent = out.publisher.publish_within(
                bytes.len(),
                &mut |buf| buf.copy_from_slice(&bytes),
                Duration::from_millis(100),
            )?;
            if sent {
                break;
            }
            if started.elapsed() > cardiotwin_runtime::bus::STUCK_SUBSCRIBER {
                return Err(BagError::Content {
                    path: path.to_path_buf(),
                    what: format!(
                        "replaying {}: no subscriber took a message for {} s",
                        c.topic,
                        cardiotwin_runtime::bus::STUCK_SUBSCRIBER.as_secs()
                    ),
                });
            }
            self.serve_latched()?;
        }
        let Some(out) = self.outs.get(&c.id) else {
            return Ok(());
        };
        *self.report.per_topic.entry(out.topic.clone()).or_default() += 1;
        self.report.messages += 1;
        if self.last_serve.elapsed() > Duration::from_millis(100) {
            self.serve_latched()?;
        }
        Ok(())
    }
}

/// Replays the bag at `path` onto `bus` (whose session the messages are moved to).
pub fn replay(
    path: &Path,
    bus: &Bus,
    opts: &ReplayOptions,
    stop: &ShutdownFlag,
) -> Result<ReplayReport, BagError> {
    // First pass: the whole file is checked before anything is published.
    let mut sizes = Sizes::default();
    let first = scan(path, &mut sizes)?;
    first.require_complete()?;
    let mut outs = HashMap::new();
    let mut known = BTreeSet::new();
    for c in first.channels.values() {
        if c.message_encoding != "cdr" {
            continue;
        }
        let Some(schema) = first.schema_of(c) else {
            continue;
        };
        let (Some(info), Some(topic)) = (type_for_schema_name(&schema.name), bus_topic(c)) else {
            continue;
        };
        known.insert(topic.clone());
        let wanted = if opts.topics.is_empty() {
            topic != "status"
        } else {
            opts.topics.contains(&topic)
        };
        if !wanted {
            continue;
        }
        let hint = sizes.0.get(&c.id).copied().unwrap_or(4096).max(256);
        let publisher = bus.raw_publisher(&topic, info.qos, hint)?;
        outs.insert(
            c.id,
            Out {
                topic,
                info,
                publisher,
            },
        );
    }
    if let Some(t) = opts.topics.iter().find(|t| !known.contains(*t)) {
        return Err(BagError::Content {
            path: path.to_path_buf(),
            what: format!(
                "no recorded topic {t:?}; the bag holds {}",
                known.into_iter().collect::<Vec<_>>().join(", ")
            ),
        });
    }
    let status = if opts.wait_for.is_empty() {
        None
    } else {
        Some(bus.subscriber::<NodeStatus>()?)
    };
    let started = Instant::now();
    let mut player = Player {
        path,
        bus,
        opts,
        stop,
        outs,
        status,
        waited: false,
        clock: None,
        report: ReplayReport {
            messages: 0,
            per_topic: BTreeMap::new(),
            skipped: 0,
            interrupted: false,
            wall_s: 0.0,
        },
        last_serve: Instant::now(),
    };
    scan(path, &mut player)?;
    let linger_until = Instant::now() + opts.linger;
    while Instant::now() < linger_until && !stop.is_raised() {
        player.serve_latched()?;
        std::thread::sleep(Duration::from_millis(50));
    }
    let mut report = player.report;
    report.wall_s = started.elapsed().as_secs_f64();
    Ok(report)
}
