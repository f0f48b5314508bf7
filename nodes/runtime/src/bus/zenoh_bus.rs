//! Zenoh between hosts. Zenoh's defaults listen on every interface and scout by multicast, so
//! this transport always sets both explicitly; lossless topics use blocking congestion control
//! (Zenoh drops under load by default) and wait as long as iceoryx2's for a slow reader
//! before giving up on it, and latched topics are served to late joiners by a
//! queryable that answers with the last payload.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use crossbeam_channel::{Receiver, RecvTimeoutError, Sender, bounded};
use serde::{Deserialize, Serialize};
use zenoh::Wait;
use zenoh::qos::CongestionControl;

use super::{
    BusError, RawPublisher, RawSubscriber, STUCK_SUBSCRIBER, TopicSpec, Transport, TransportKind,
};

fn err(op: &'static str, topic: &str, e: impl std::fmt::Display) -> BusError {
    BusError::Zenoh {
        op,
        topic: topic.to_string(),
        reason: e.to_string(),
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum ZenohMode {
    #[default]
    Peer,
    Router,
    Client,
}

impl std::str::FromStr for ZenohMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "peer" => Ok(Self::Peer),
            "router" => Ok(Self::Router),
            "client" => Ok(Self::Client),
            o => Err(format!(
                "unknown zenoh mode {o:?}: expected peer, router or client"
            )),
        }
    }
}

/// How a node joins Zenoh. Endpoints are explicit; multicast scouting is always off.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ZenohConfig {
    #[serde(default)]
    pub mode: ZenohMode,
    /// e.g. `tcp/127.0.0.1:7447`. Empty: listen nowhere (a peer that only connects).
    #[serde(default)]
    pub listen: Vec<String>,
    #[serde(default)]
    pub connect: Vec<String>,
    /// A Zenoh JSON5 config file applied first; the fields above override it.
    #[serde(default)]
    pub config_file: Option<PathBuf>,
    /// Gossip scouting, so peers that meet through a router find each other.
    #[serde(default = "default_gossip")]
    pub gossip: bool,
}

fn default_gossip() -> bool {
    true
}

impl Default for ZenohConfig {
    /// A peer that listens nowhere and connects nowhere, gossip on, multicast off.
    fn default() -> Self {
        Self {
            mode: ZenohMode::Peer,
            listen: vec![],
            connect: vec![],
            config_file: None,
            gossip: true,
        }
    }
}

impl ZenohConfig {
    /// A peer listening on one loopback endpoint and connecting to others.
    pub fn loopback_peer(listen: Option<&str>, connect: &[&str]) -> Self {
        Self {
            mode: ZenohMode::Peer,
            listen: listen.map(|l| vec![l.to_string()]).unwrap_or_default(),
            connect: connect.iter().map(|s| s.to_string()).collect(),
            config_file: None,
            gossip: true,
        }
    }

    /// The Zenoh configuration these settings make (for a session opened outside the bus).
    pub fn to_zenoh(&self) -> Result<zenoh::Config, BusError> {
        let cfg_err =
            |what: &str, e: &dyn std::fmt::Display| BusError::ZenohConfig(format!("{what}: {e}"));
        let mut config = match &self.config_file {
            Some(path) => zenoh::Config::from_file(path)
                .map_err(|e| cfg_err(&path.display().to_string(), &e))?,
            None => zenoh::Config::default(),
        };
        let json = |v: &[String]| serde_json::to_string(v).unwrap_or_else(|_| "[]".into());
        let mode = match self.mode {
            ZenohMode::Peer => "\"peer\"",
            ZenohMode::Router => "\"router\"",
            ZenohMode::Client => "\"client\"",
        };
        let entries = [
            ("mode", mode.to_string()),
            ("listen/endpoints", json(&self.listen)),
            ("connect/endpoints", json(&self.connect)),
            ("scouting/multicast/enabled", "false".to_string()),
            ("scouting/gossip/enabled", self.gossip.to_string()),
            // A blocked lossless put closes the whole link to the slow peer after this
            // (Zenoh's default is 5 s), and every message queued for it is lost: a reader
            // starved of CPU for a few seconds would silently miss the rest of a run.
            (
                "transport/link/tx/queue/congestion_control/block/wait_before_close",
                STUCK_SUBSCRIBER.as_micros().to_string(),
            ),
        ];
        for (key, value) in entries {
            // A config file's endpoints stand unless the launch file names some.
            if self.config_file.is_some() && value == "[]" {
                continue;
            }
            config
                .insert_json5(key, &value)
                .map_err(|e| cfg_err(key, &e))?;
        }
        Ok(config)
    }
}

/// One Zenoh session per process.
#[derive(Clone)]
pub struct ZenohTransport {
    session: zenoh::Session,
    /// Answers other processes' flush queries (see [`Transport::close`] below).
    _flush: Arc<zenoh::query::Queryable<()>>,
}

/// Where every process answers flush queries: `cardiotwin/_flush/<zid>`.
const FLUSH_PREFIX: &str = "cardiotwin/_flush";

impl std::fmt::Debug for ZenohTransport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "ZenohTransport({})", self.session.zid())
    }
}

impl ZenohTransport {
    pub fn open(config: &ZenohConfig) -> Result<Self, BusError> {
        let session = zenoh::open(config.to_zenoh()?).wait().map_err(|e| {
            BusError::ZenohConfig(format!("opening a session with {config:?}: {e}"))
        })?;
        let key = format!("{FLUSH_PREFIX}/{}", session.zid());
        let flush = session
            .declare_queryable(key.clone())
            .callback(|query| {
                let key = query.key_expr().clone();
                if let Err(e) = query.reply(key, Vec::<u8>::new()).wait() {
                    tracing::debug!("flush reply failed: {e}");
                }
            })
            .wait()
            .map_err(|e| err("declare queryable", &key, e))?;
        Ok(Self {
            session,
            _flush: Arc::new(flush),
        })
    }

    pub fn session(&self) -> &zenoh::Session {
        &self.session
    }
}

impl Transport for ZenohTransport {
    fn kind(&self) -> TransportKind {
        TransportKind::Zenoh
    }

    fn liveliness_token(&self, key: &str) -> Result<Option<super::LivenessGuard>, BusError> {
        let token = self
            .session
            .liveliness()
            .declare_token(key.to_string())
            .wait()
            .map_err(|e| err("declare liveliness token", key, e))?;
        Ok(Some(Box::new(token)))
    }

    fn liveliness_watch(
        &self,
        prefix: &str,
    ) -> Result<Option<(super::LivenessWatch, super::LivenessGuard)>, BusError> {
        let (tx, rx) = crossbeam_channel::unbounded();
        let subscriber = self
            .session
            .liveliness()
            .declare_subscriber(prefix.to_string())
            .history(true)
            .callback(move |sample| {
                let alive = sample.kind() == zenoh::sample::SampleKind::Put;
                let _ = tx.send((sample.key_expr().as_str().to_string(), alive));
            })
            .wait()
            .map_err(|e| err("declare liveliness subscriber", prefix, e))?;
        Ok(Some((rx, Box::new(subscriber))))
    }

    fn publisher(&self, topic: &TopicSpec) -> Result<Box<dyn RawPublisher>, BusError> {
        let congestion = if topic.qos.lossless {
            CongestionControl::Block
        } else {
            CongestionControl::Drop
        };
        let publisher = self
            .session
            .declare_publisher(topic.key.clone())
            .congestion_control(congestion)
            .wait()
            .map_err(|e| err("declare publisher", &topic.key, e))?;
        let latest: Arc<Mutex<Option<Vec<u8>>>> = Arc::new(Mutex::new(None));
        let queryable = if topic.qos.latched {
            let latest = latest.clone();
            let key = topic.key.clone();
            Some(
                self.session
                    .declare_queryable(topic.key.clone())
                    .callback(move |query| {
                        let payload = latest.lock().ok().and_then(|l| l.clone());
                        if let Some(p) = payload
                            && let Err(e) = query.reply(key.clone(), p).wait()
                        {
                            tracing::warn!(topic = %key, "latched reply failed: {e}");
                        }
                    })
                    .wait()
                    .map_err(|e| err("declare queryable", &topic.key, e))?,
            )
        } else {
            None
        };
        Ok(Box::new(ZenohPublisher {
            key: topic.key.clone(),
            publisher,
            latest,
            _queryable: queryable,
        }))
    }

    /// A session that closes while its last messages are still queued for a slow reader (in
    /// its transmit queue or the socket buffers, megabytes on loopback) loses them: Zenoh
    /// gives the queue a few seconds at most, and a socket closed with unread input is reset,
    /// which discards what the reader's kernel still held. So before closing, a flush query
    /// goes to every other cardiotwin process; it travels each link behind the data sent
    /// before it, and a reader answers only once its receive path has taken all of that, so
    /// when every answer is in (or after [`STUCK_SUBSCRIBER`]) nothing is left in flight.
    fn close(&self) -> Result<(), BusError> {
        let started = std::time::Instant::now();
        let key = format!("{FLUSH_PREFIX}/*");
        match self
            .session
            .get(key.clone())
            .target(zenoh::query::QueryTarget::All)
            .consolidation(zenoh::query::ConsolidationMode::None)
            .congestion_control(CongestionControl::Block)
            .priority(zenoh::qos::Priority::DEFAULT)
            .allowed_destination(zenoh::sample::Locality::Remote)
            .timeout(STUCK_SUBSCRIBER)
            .wait()
        {
            Ok(replies) => {
                let mut answered = 0usize;
                while let Ok(reply) = replies.recv() {
                    answered += usize::from(reply.result().is_ok());
                }
                tracing::debug!(
                    answered,
                    "flushed in {:.3} s",
                    started.elapsed().as_secs_f64()
                );
            }
            Err(e) => tracing::warn!("flush before close: {e}"),
        }
        self.session
            .close()
            .wait()
            .map_err(|e| err("close", "session", e))
    }

    fn subscriber(&self, topic: &TopicSpec) -> Result<Box<dyn RawSubscriber>, BusError> {
        let (tx, rx): (Sender<Vec<u8>>, Receiver<Vec<u8>>) =
            bounded(if topic.qos.large { 4 } else { 256 });
        let live = tx.clone();
        // Blocking in the callback when the queue is full pushes back through TCP to a
        // lossless publisher; nothing is dropped here.
        let subscriber = self
            .session
            .declare_subscriber(topic.key.clone())
            .callback(move |sample| {
                let _ = live.send(sample.payload().to_bytes().into_owned());
            })
            .wait()
            .map_err(|e| err("declare subscriber", &topic.key, e))?;
        let latched = if topic.qos.latched {
            query_latched(&self.session, &topic.key, &tx)?;
            Some(LatchedQuery {
                session: self.session.clone(),
                tx,
                last_query: std::time::Instant::now(),
            })
        } else {
            None
        };
        Ok(Box::new(ZenohSubscriber {
            key: topic.key.clone(),
            rx,
            latched,
            last: None,
            _subscriber: subscriber,
        }))
    }
}

struct ZenohPublisher {
    key: String,
    publisher: zenoh::pubsub::Publisher<'static>,
    latest: Arc<Mutex<Option<Vec<u8>>>>,
    _queryable: Option<zenoh::query::Queryable<()>>,
}

impl RawPublisher for ZenohPublisher {
    fn publish_with(
        &mut self,
        len: usize,
        fill: &mut dyn FnMut(&mut [u8]),
    ) -> Result<(), BusError> {
        let mut buf = vec![0u8; len];
        fill(&mut buf);
        if self._queryable.is_some()
            && let Ok(mut l) = self.latest.lock()
        {
            *l = Some(buf.clone());
        }
        self.publisher
            .put(buf)
            .wait()
            .map_err(|e| err("put", &self.key, e))
    }
}

/// Asks the latched topic's queryable for its last value; replies join the live samples.
fn query_latched(
    session: &zenoh::Session,
    key: &str,
    tx: &Sender<Vec<u8>>,
) -> Result<(), BusError> {
    let tx = tx.clone();
    let k = key.to_string();
    session
        .get(key.to_string())
        .callback(move |reply| match reply.result() {
            Ok(sample) => {
                let _ = tx.send(sample.payload().to_bytes().into_owned());
            }
            Err(e) => {
                tracing::debug!(topic = %k, "latched query error: {:?}", e.payload().to_bytes())
            }
        })
        .timeout(Duration::from_secs(5))
        .wait()
        .map_err(|e| err("query latched value", key, e))
}

/// A latched subscriber asks again until it has a value: its first query can go out before
/// the publisher's queryable is reachable, and the one live sample before the subscription has
/// propagated, so a single query could miss the value for good.
struct LatchedQuery {
    session: zenoh::Session,
    tx: Sender<Vec<u8>>,
    last_query: std::time::Instant,
}

/// How often a latched subscriber without a value asks again.
const LATCHED_REQUERY: Duration = Duration::from_millis(500);

struct ZenohSubscriber {
    key: String,
    rx: Receiver<Vec<u8>>,
    latched: Option<LatchedQuery>,
    /// On latched topics the live sample and the query reply may both arrive: deliver once.
    last: Option<Vec<u8>>,
    _subscriber: zenoh::pubsub::Subscriber<()>,
}

impl RawSubscriber for ZenohSubscriber {
    fn recv_with(
        &mut self,
        timeout: Duration,
        on_payload: &mut dyn FnMut(&[u8]),
    ) -> Result<bool, BusError> {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            if self.last.is_none()
                && let Some(q) = self.latched.as_mut()
                && q.last_query.elapsed() >= LATCHED_REQUERY
            {
                q.last_query = std::time::Instant::now();
                query_latched(&q.session, &self.key, &q.tx)?;
            }
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            let wait = if self.latched.is_some() && self.last.is_none() {
                left.min(LATCHED_REQUERY)
            } else {
                left
            };
            match self.rx.recv_timeout(wait) {
                Ok(p) => {
                    if self.latched.is_some() {
                        if self.last.as_deref() == Some(&p[..]) {
                            continue;
                        }
                        self.last = Some(p.clone());
                    }
                    on_payload(&p);
                    return Ok(true);
                }
                Err(RecvTimeoutError::Timeout) if std::time::Instant::now() < deadline => {}
                Err(RecvTimeoutError::Timeout) => return Ok(false),
                Err(RecvTimeoutError::Disconnected) => {
                    return Err(err("receive", &self.key, "session closed"));
                }
            }
        }
    }
}
