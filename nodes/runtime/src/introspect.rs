//! Looking inside running sessions from another process, on iceoryx2 and on Zenoh alike: the
//! services and nodes iceoryx2 lists on this host, and a feed of the payloads of chosen topics
//! (on Zenoh, what arrives under `cardiotwin/**` plus what the latched topics' queryables
//! answer). The `cardiotwin node list` and `topic list | echo | hz` commands are built on it;
//! nothing here needs the nodes' cooperation beyond what every node already does.

use std::collections::HashMap;
use std::sync::Arc;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use cardiotwin_msgs::Qos;
use zenoh::Wait;

use crate::bus::{
    Bus, BusError, IceoryxTransport, RawSubscriber, Transport, TransportKind, ZenohConfig,
    ZenohTransport,
};

/// Why a session could not be looked into.
#[derive(Debug, thiserror::Error)]
pub enum IntrospectError {
    #[error("{0}")]
    Iceoryx(String),
    #[error(
        "could not reach a Zenoh node at {endpoints} (is a session running there? name one of its endpoints with --zenoh-connect)"
    )]
    ZenohUnreachable {
        endpoints: String,
        #[source]
        source: BusError,
    },
    #[error("zenoh: {0}")]
    Zenoh(String),
    #[error("subscribing to {key}")]
    Subscribe {
        key: String,
        #[source]
        source: BusError,
    },
    #[error(transparent)]
    Bus(#[from] BusError),
}

// iceoryx2: the service and node lists.

/// The iceoryx2 service flavour the bus uses.
pub type Svc = iceoryx2::prelude::ipc_threadsafe::Service;

/// One cardiotwin publish-subscribe service on this host.
#[derive(Debug, Clone)]
pub struct IoxService {
    pub session: String,
    pub topic: String,
    pub qos: Qos,
    /// The iceoryx2 nodes attached to the service.
    pub node_ids: Vec<String>,
}

/// One iceoryx2 node on this host.
#[derive(Debug, Clone)]
pub struct IoxNode {
    pub id: String,
    pub name: String,
    pub pid: Option<u32>,
    pub liveliness: &'static str,
}

fn quiet_iceoryx() {
    static QUIET: std::sync::Once = std::sync::Once::new();
    QUIET.call_once(|| iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error));
}

/// `cardiotwin/<session>/<topic>` split, or `None` for any other key.
pub fn split_key(key: &str) -> Option<(&str, &str)> {
    let rest = key.strip_prefix("cardiotwin/")?;
    let (session, topic) = rest.split_once('/')?;
    (!session.is_empty() && !topic.is_empty() && !topic.contains('/')).then_some((session, topic))
}

fn iox_node_of(state: &iceoryx2::prelude::NodeState<Svc>) -> IoxNode {
    use iceoryx2::node::NodeView;
    use iceoryx2::prelude::NodeState;
    let (liveliness, id, details) = match state {
        NodeState::Alive(v) => ("alive", v.id().to_string(), v.details().clone()),
        NodeState::Dead(v) => ("dead", v.id().to_string(), v.details().clone()),
        NodeState::Inaccessible(id) => ("inaccessible", id.to_string(), None),
        NodeState::Undefined(id) => ("undefined", id.to_string(), None),
    };
    IoxNode {
        id,
        name: details
            .as_ref()
            .map(|d| d.name().as_str().to_string())
            .unwrap_or_default(),
        pid: details
            .as_ref()
            .and_then(|d| u32::try_from(d.process_id().value()).ok()),
        liveliness,
    }
}

/// Every cardiotwin publish-subscribe service on this host, optionally of one session.
pub fn iox_services(session: Option<&str>) -> Result<Vec<IoxService>, IntrospectError> {
    use iceoryx2::prelude::{CallbackProgression, Config, Service};
    use iceoryx2::service::static_config::messaging_pattern::MessagingPattern;
    quiet_iceoryx();
    let mut found = Vec::new();
    Svc::list(Config::global_config(), |d| {
        if let MessagingPattern::PublishSubscribe(ps) = d.static_details.messaging_pattern()
            && let Some((s, t)) = split_key(d.static_details.name().as_str())
            && session.is_none_or(|want| want == s)
        {
            found.push(IoxService {
                session: s.to_string(),
                topic: t.to_string(),
                // The bus derives these settings from the message type's QoS (iox.rs).
                qos: Qos {
                    latched: ps.history_size() > 0,
                    lossless: !ps.has_safe_overflow(),
                    large: ps.subscriber_max_buffer_size() <= 4,
                },
                node_ids: d
                    .dynamic_details
                    .as_ref()
                    .map(|dd| dd.nodes.iter().map(|n| iox_node_of(n).id).collect())
                    .unwrap_or_default(),
            });
        }
        CallbackProgression::Continue
    })
    .map_err(|e| IntrospectError::Iceoryx(format!("listing iceoryx2 services: {e}")))?;
    found.sort_by(|a, b| (&a.session, &a.topic).cmp(&(&b.session, &b.topic)));
    Ok(found)
}

/// Every iceoryx2 node on this host, alive or dead.
pub fn iox_nodes() -> Result<Vec<IoxNode>, IntrospectError> {
    use iceoryx2::prelude::{CallbackProgression, Config, Node};
    quiet_iceoryx();
    let mut nodes = Vec::new();
    Node::<Svc>::list(Config::global_config(), |n| {
        nodes.push(iox_node_of(&n));
        CallbackProgression::Continue
    })
    .map_err(|e| IntrospectError::Iceoryx(format!("listing iceoryx2 nodes: {e}")))?;
    Ok(nodes)
}

/// An iceoryx2 node of this tool's own that opens services to count their ports.
pub struct PortCounter {
    node: iceoryx2::prelude::Node<Svc>,
}

impl std::fmt::Debug for PortCounter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PortCounter").finish_non_exhaustive()
    }
}

impl PortCounter {
    pub fn new() -> Result<Self, IntrospectError> {
        let iox = |what: &str, e: String| IntrospectError::Iceoryx(format!("{what}: {e}"));
        quiet_iceoryx();
        let name = iceoryx2::prelude::NodeName::new(&tool_node_name())
            .map_err(|e| iox("naming an iceoryx2 node", format!("{e:?}")))?;
        let node = iceoryx2::prelude::NodeBuilder::new()
            .name(&name)
            .signal_handling_mode(iceoryx2::prelude::SignalHandlingMode::Disabled)
            .create::<Svc>()
            .map_err(|e| iox("creating an iceoryx2 node", e.to_string()))?;
        Ok(Self { node })
    }

    /// Publisher and subscriber counts of the service `key` (opening it registers this
    /// tool's node, which node lists leave out).
    pub fn counts(&self, key: &str) -> Result<(usize, usize), IntrospectError> {
        use iceoryx2::prelude::{Alignment, PortFactory, ServiceName};
        let iox = |e: String| IntrospectError::Iceoryx(format!("opening {key}: {e}"));
        let name = ServiceName::new(key).map_err(|e| iox(format!("service name: {e:?}")))?;
        let align = Alignment::new(8).ok_or_else(|| iox("alignment 8".into()))?;
        let ps = self
            .node
            .service_builder(&name)
            .publish_subscribe::<[u8]>()
            .payload_alignment(align)
            .open()
            .map_err(|e| iox(format!("{e:?}")))?;
        let d = ps.dynamic_config();
        Ok((d.number_of_publishers(), d.number_of_subscribers()))
    }
}

/// The iceoryx2 node name of this tool; excluded from node lists.
fn tool_node_name() -> String {
    format!("cardiotwin-introspect-{}", std::process::id())
}

/// Whether an iceoryx2 node is one of these tools (a `node list` leaves them out).
pub fn is_tool_node(name: &str) -> bool {
    name.starts_with("cardiotwin-introspect-")
}

// A feed: payloads of the followed topics, whatever the transport.

/// Where a payload came from.
#[derive(Debug, Clone, Copy)]
pub struct Origin<'a> {
    pub session: &'a str,
    pub topic: &'a str,
    /// Answered by a latched topic's queryable (Zenoh) rather than published live.
    pub replayed: bool,
}

/// What a feed hands each payload to.
pub type OnPayload<'c> = dyn FnMut(Origin<'_>, &[u8]) + 'c;

struct IoxFollow {
    session: String,
    topic: String,
    sub: Box<dyn RawSubscriber>,
}

impl IoxFollow {
    /// At most one payload of this (session, topic), within `timeout`.
    fn recv(&mut self, timeout: Duration, on: &mut OnPayload<'_>) -> Result<bool, IntrospectError> {
        let (session, topic) = (self.session.as_str(), self.topic.as_str());
        let got = self.sub.recv_with(timeout, &mut |b| {
            on(
                Origin {
                    session,
                    topic,
                    replayed: false,
                },
                b,
            );
        })?;
        Ok(got)
    }
}

/// iceoryx2: one subscriber per followed (session, topic), polled in turn.
pub struct IoxFeed {
    transport: Arc<dyn Transport>,
    buses: HashMap<String, Bus>,
    subs: Vec<IoxFollow>,
    next: usize,
}

impl std::fmt::Debug for IoxFeed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let follows: Vec<String> = self
            .subs
            .iter()
            .map(|s| format!("{}/{}", s.session, s.topic))
            .collect();
        f.debug_struct("IoxFeed")
            .field("follows", &follows)
            .finish_non_exhaustive()
    }
}

impl IoxFeed {
    fn new() -> Result<Self, IntrospectError> {
        let transport = IceoryxTransport::new(&tool_node_name()).map_err(|e| {
            IntrospectError::Iceoryx(format!("joining iceoryx2 (is /dev/shm writable?): {e}"))
        })?;
        Ok(Self {
            transport: Arc::new(transport),
            buses: HashMap::new(),
            subs: Vec::new(),
            next: 0,
        })
    }

    pub fn follows(&self, session: &str, topic: &str) -> bool {
        self.subs
            .iter()
            .any(|s| s.session == session && s.topic == topic)
    }

    pub fn follow(&mut self, s: &IoxService) -> Result<(), IntrospectError> {
        if self.follows(&s.session, &s.topic) {
            return Ok(());
        }
        let bus = match self.buses.get(&s.session) {
            Some(b) => b.clone(),
            None => {
                let b = Bus::new(self.transport.clone(), &s.session, "introspect")?;
                self.buses.insert(s.session.clone(), b.clone());
                b
            }
        };
        let sub =
            bus.raw_subscriber(&s.topic, s.qos, 4096)
                .map_err(|e| IntrospectError::Subscribe {
                    key: format!("cardiotwin/{}/{}", s.session, s.topic),
                    source: e,
                })?;
        self.subs.push(IoxFollow {
            session: s.session.clone(),
            topic: s.topic.clone(),
            sub,
        });
        Ok(())
    }

    pub fn unfollow_all(&mut self) {
        self.subs.clear();
    }

    pub fn recv(
        &mut self,
        timeout: Duration,
        on: &mut OnPayload<'_>,
    ) -> Result<bool, IntrospectError> {
        let deadline = Instant::now() + timeout;
        loop {
            let n = self.subs.len();
            if n == 1 {
                return self.subs[0].recv(timeout, on);
            }
            for i in 0..n {
                let k = (self.next + i) % n;
                let got = self.subs[k].recv(Duration::ZERO, on)?;
                if got {
                    self.next = (k + 1) % n;
                    return Ok(true);
                }
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(false);
            }
            std::thread::sleep(left.min(Duration::from_millis(2)));
        }
    }
}

struct ZenohItem {
    key: String,
    bytes: Vec<u8>,
    replayed: bool,
}

/// Zenoh: subscribers and latched-topic queries on key expressions, into one queue.
pub struct ZenohFeed {
    transport: ZenohTransport,
    tx: mpsc::Sender<ZenohItem>,
    rx: mpsc::Receiver<ZenohItem>,
    subs: Vec<zenoh::pubsub::Subscriber<()>>,
    /// The last payload per key, to deliver a latched message once when the live sample and
    /// the query's answer both arrive.
    last: HashMap<String, (u64, bool)>,
}

fn hash_of(b: &[u8]) -> u64 {
    use std::hash::{Hash, Hasher};
    let mut h = std::collections::hash_map::DefaultHasher::new();
    b.hash(&mut h);
    h.finish()
}

impl std::fmt::Debug for ZenohFeed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ZenohFeed")
            .field("subscribers", &self.subs.len())
            .finish_non_exhaustive()
    }
}

impl ZenohFeed {
    fn new(cfg: &ZenohConfig) -> Result<Self, IntrospectError> {
        let transport =
            ZenohTransport::open(cfg).map_err(|e| IntrospectError::ZenohUnreachable {
                endpoints: cfg.connect.join(", "),
                source: e,
            })?;
        let (tx, rx) = mpsc::channel();
        Ok(Self {
            transport,
            tx,
            rx,
            subs: Vec::new(),
            last: HashMap::new(),
        })
    }

    /// Follows `cardiotwin/<session|*>/<topic>` (topic may be a pattern such as `*`), and
    /// with `query` asks the latched topics among them for their last message.
    pub fn follow(
        &mut self,
        session: Option<&str>,
        topic: &str,
        query: bool,
    ) -> Result<(), IntrospectError> {
        let key = format!("cardiotwin/{}/{topic}", session.unwrap_or("*"));
        let tx = self.tx.clone();
        let sub = self
            .transport
            .session()
            .declare_subscriber(key.clone())
            .callback(move |s| {
                let _ = tx.send(ZenohItem {
                    key: s.key_expr().as_str().to_string(),
                    bytes: s.payload().to_bytes().into_owned(),
                    replayed: false,
                });
            })
            .wait()
            .map_err(|e| IntrospectError::Zenoh(format!("subscribing to {key}: {e}")))?;
        self.subs.push(sub);
        if query {
            self.query(&key)?;
        }
        Ok(())
    }

    /// Asks the latched topics' queryables matching `key` for their last message.
    fn query(&self, key: &str) -> Result<(), IntrospectError> {
        let tx = self.tx.clone();
        self.transport
            .session()
            .get(key)
            .target(zenoh::query::QueryTarget::All)
            .consolidation(zenoh::query::ConsolidationMode::None)
            .timeout(Duration::from_secs(3))
            .callback(move |reply| {
                if let Ok(s) = reply.result() {
                    let _ = tx.send(ZenohItem {
                        key: s.key_expr().as_str().to_string(),
                        bytes: s.payload().to_bytes().into_owned(),
                        replayed: true,
                    });
                }
            })
            .wait()
            .map_err(|e| IntrospectError::Zenoh(format!("querying {key}: {e}")))
    }

    pub fn recv(
        &mut self,
        timeout: Duration,
        on: &mut OnPayload<'_>,
    ) -> Result<bool, IntrospectError> {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let item = match self.rx.recv_timeout(left) {
                Ok(i) => i,
                Err(mpsc::RecvTimeoutError::Timeout) => return Ok(false),
                Err(mpsc::RecvTimeoutError::Disconnected) => {
                    return Err(IntrospectError::Zenoh("the session closed".into()));
                }
            };
            let h = hash_of(&item.bytes);
            let dup = self
                .last
                .get(&item.key)
                .is_some_and(|&(lh, lr)| lh == h && (lr || item.replayed));
            self.last.insert(item.key.clone(), (h, item.replayed));
            if dup {
                continue;
            }
            let Some((session, topic)) = split_key(&item.key) else {
                continue;
            };
            on(
                Origin {
                    session,
                    topic,
                    replayed: item.replayed,
                },
                &item.bytes,
            );
            return Ok(true);
        }
    }

    /// Undeclares the subscribers and closes the session.
    pub fn close(self) {
        drop(self.subs);
        let _ = self.transport.close();
    }
}

/// Payloads of the followed topics, whatever the transport.
#[derive(Debug)]
pub enum Feed {
    Iox(IoxFeed),
    Zenoh(ZenohFeed),
}

impl Feed {
    /// Hands at most one payload to `on`; whether one came within `timeout`.
    pub fn recv(
        &mut self,
        timeout: Duration,
        on: &mut OnPayload<'_>,
    ) -> Result<bool, IntrospectError> {
        match self {
            Self::Iox(f) => f.recv(timeout, on),
            Self::Zenoh(f) => f.recv(timeout, on),
        }
    }

    /// Closes the Zenoh session, if any (iceoryx2 needs nothing).
    pub fn close(self) {
        if let Self::Zenoh(z) = self {
            z.close();
        }
    }
}

/// A feed on `transport` (a Zenoh client of `zenoh`), or why there is nothing to look at
/// (Zenoh unreachable, no shared memory).
pub fn open_feed(transport: TransportKind, zenoh: &ZenohConfig) -> Result<Feed, IntrospectError> {
    Ok(match transport {
        TransportKind::Zenoh => Feed::Zenoh(ZenohFeed::new(zenoh)?),
        _ => Feed::Iox(IoxFeed::new()?),
    })
}

/// Every iceoryx2 file there is: shared memory and the node and service records.
pub fn iceoryx2_files() -> std::collections::BTreeSet<String> {
    let mut out = std::collections::BTreeSet::new();
    let mut walk = vec![std::path::PathBuf::from("/tmp/iceoryx2")];
    if let Ok(d) = std::fs::read_dir("/dev/shm") {
        for e in d.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if name.starts_with("iox2_") {
                out.insert(format!("/dev/shm/{name}"));
            }
        }
    }
    while let Some(dir) = walk.pop() {
        if let Ok(d) = std::fs::read_dir(&dir) {
            for e in d.flatten() {
                let p = e.path();
                if p.is_dir() {
                    walk.push(p);
                } else {
                    out.insert(p.display().to_string());
                }
            }
        }
    }
    out
}
