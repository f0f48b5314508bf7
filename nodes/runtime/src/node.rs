//! The context a node runs in: its bus, parameters, status reporting and shutdown.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use cardiotwin_msgs::{Header, NodeStatus, ParamAck, ParamChange, Params};
use serde_json::Value;

use crate::bus::{
    Bus, BusError, IceoryxTransport, InProcTransport, Publisher, Subscriber, Transport,
    TransportKind, ZenohConfig, ZenohMode, ZenohTransport,
};
use crate::params::{ParamError, ParamSpec, ParamStore};

/// How a process reaches a Zenoh session: the flags of every command that joins the bus
/// (nodes, `bag replay`, the graph tools), declared once.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ZenohArgs {
    /// Zenoh mode: peer, router or client (default: peer; client for `node list` and `topic`,
    /// which reach the session through the node they connect to).
    #[arg(long = "zenoh-mode", value_name = "MODE")]
    pub mode: Option<ZenohMode>,
    /// Zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable; default: nowhere).
    #[arg(long = "zenoh-listen", value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Zenoh endpoint to connect to (repeatable; `node list` and `topic` default to
    /// tcp/127.0.0.1:7447, where the anatomy node of launch_configs/distributed.toml listens).
    #[arg(long = "zenoh-connect", value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Zenoh JSON5 config file applied before the flags above (multicast scouting stays off).
    #[arg(long = "zenoh-config", value_name = "FILE")]
    pub config_file: Option<std::path::PathBuf>,
}

impl ZenohArgs {
    /// The session configuration, in `default_mode` unless `--zenoh-mode` says otherwise.
    pub fn config(&self, default_mode: ZenohMode) -> ZenohConfig {
        ZenohConfig {
            mode: self.mode.unwrap_or(default_mode),
            listen: self.listen.clone(),
            connect: self.connect.clone(),
            config_file: self.config_file.clone(),
            gossip: true,
        }
    }
}

/// Options every node takes, on the command line and from launch files alike.
#[derive(Debug, Clone, clap::Args)]
pub struct NodeOptions {
    /// Node name, unique in the session (defaults to the node kind).
    #[arg(long)]
    pub name: Option<String>,
    /// Session id: nodes only talk to nodes of the same session.
    #[arg(long, default_value = "local")]
    pub session: String,
    /// iceoryx2 (one host, zero-copy) or zenoh (between hosts).
    #[arg(long, default_value = "iceoryx2")]
    pub transport: TransportKind,
    #[command(flatten)]
    pub zenoh_args: ZenohArgs,
    /// A parameter as NAME=VALUE (VALUE as JSON, or a bare string); repeatable.
    #[arg(long = "param", value_name = "NAME=VALUE")]
    pub params: Vec<String>,
    /// All parameters as one JSON object (the launcher passes `[node.params]` this way).
    #[arg(long, value_name = "JSON")]
    pub params_json: Option<String>,
}

impl NodeOptions {
    /// Options for a node of this process's tests or tools, on a given transport.
    pub fn new(session: &str, transport: TransportKind) -> Self {
        Self {
            name: None,
            session: session.to_string(),
            transport,
            zenoh_args: ZenohArgs::default(),
            params: vec![],
            params_json: None,
        }
    }

    /// A node is a Zenoh peer unless told otherwise.
    pub fn zenoh(&self) -> ZenohConfig {
        self.zenoh_args.config(ZenohMode::Peer)
    }

    /// The parameter values given, `--params-json` first, then each `--param`.
    pub fn param_values(&self) -> Result<serde_json::Map<String, Value>, ParamError> {
        let mut map = match &self.params_json {
            Some(j) => match serde_json::from_str::<Value>(j) {
                Ok(Value::Object(m)) => m,
                _ => {
                    return Err(ParamError::Invalid {
                        node: self.name.clone().unwrap_or_default(),
                        name: "--params-json".into(),
                        reason: "expected a JSON object".into(),
                    });
                }
            },
            None => serde_json::Map::new(),
        };
        for p in &self.params {
            let (k, v) = p.split_once('=').ok_or_else(|| ParamError::Invalid {
                node: self.name.clone().unwrap_or_default(),
                name: p.clone(),
                reason: "expected NAME=VALUE".into(),
            })?;
            let value = serde_json::from_str(v).unwrap_or_else(|_| Value::from(v));
            map.insert(k.to_string(), value);
        }
        Ok(map)
    }
}

/// Opens the transport the options name; one per process.
pub fn open_transport(opts: &NodeOptions, node_name: &str) -> Result<Arc<dyn Transport>, BusError> {
    Ok(match opts.transport {
        TransportKind::Iceoryx2 => Arc::new(IceoryxTransport::new(&format!(
            "{}-{}",
            opts.session, node_name
        ))?),
        TransportKind::Zenoh => Arc::new(ZenohTransport::open(&opts.zenoh())?),
        TransportKind::Inproc => Arc::new(InProcTransport::new()),
    })
}

/// Set by SIGINT/SIGTERM (or by a test); nodes check it between steps.
#[derive(Debug, Clone, Default)]
pub struct ShutdownFlag(Arc<AtomicBool>);

impl ShutdownFlag {
    /// A flag raised by SIGINT and SIGTERM.
    pub fn from_signals() -> std::io::Result<Self> {
        let flag = Self::default();
        for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
            signal_hook::flag::register(sig, flag.0.clone())?;
        }
        Ok(flag)
    }

    pub fn raise(&self) {
        self.0.store(true, Ordering::SeqCst);
    }

    pub fn is_raised(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NodeState {
    Starting,
    Running,
    Done,
    Failed,
    Stopping,
}

impl NodeState {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Starting => "starting",
            Self::Running => "running",
            Self::Done => "done",
            Self::Failed => "failed",
            Self::Stopping => "stopping",
        }
    }
}

/// A node's bus, parameters, status and shutdown flag.
pub struct NodeContext {
    pub bus: Bus,
    pub kind: String,
    pub params: ParamStore,
    pub shutdown: ShutdownFlag,
    status: Publisher<NodeStatus>,
    params_pub: Publisher<Params>,
    changes: Subscriber<ParamChange>,
    acks: Publisher<ParamAck>,
    last_status: Instant,
    /// The state last reported, which [`NodeContext::tick`] repeats: a node that waits for its
    /// inputs stays `starting` until it says it runs, so no peer that waits for it to run
    /// (`wait_for`, `bag replay --wait-for`) sends before it reads.
    state: NodeState,
    last_params: Instant,
    /// This node's liveliness token, where the transport has them (Zenoh): others learn at
    /// once when the process goes, without waiting for its status to stop.
    _alive: Option<crate::bus::LivenessGuard>,
}

impl std::fmt::Debug for NodeContext {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NodeContext")
            .field("bus", &self.bus)
            .field("kind", &self.kind)
            .finish()
    }
}

/// Why a node could not start.
#[derive(Debug, thiserror::Error)]
pub enum ContextError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error(transparent)]
    Param(#[from] ParamError),
}

impl NodeContext {
    /// Joins the bus and declares the node's parameters with the given values.
    pub fn new(
        transport: Arc<dyn Transport>,
        opts: &NodeOptions,
        kind: &str,
        specs: Vec<ParamSpec>,
        shutdown: ShutdownFlag,
    ) -> Result<Self, ContextError> {
        let name = opts.name.clone().unwrap_or_else(|| kind.to_string());
        let params = ParamStore::new(&name, specs).with_values(&opts.param_values()?)?;
        let bus = Bus::new(transport, &opts.session, &name)?;
        let alive = bus.declare_alive()?;
        let mut ctx = Self {
            status: bus.publisher()?,
            params_pub: bus.publisher_on(&format!("params-{name}"), 4096)?,
            changes: bus.subscriber()?,
            acks: bus.publisher()?,
            bus,
            kind: kind.to_string(),
            params,
            shutdown,
            last_status: Instant::now(),
            state: NodeState::Starting,
            last_params: Instant::now(),
            _alive: alive,
        };
        ctx.publish_params()?;
        ctx.report(NodeState::Starting, NodeProgress::default())?;
        Ok(ctx)
    }

    pub fn name(&self) -> &str {
        self.bus.node_name()
    }

    pub fn publish_params(&mut self) -> Result<(), BusError> {
        let mut msg = self.params.to_msg();
        self.params_pub.publish(&mut msg)
    }

    /// Publishes a NodeStatus now.
    pub fn report(&mut self, state: NodeState, p: NodeProgress) -> Result<(), BusError> {
        self.last_status = Instant::now();
        self.state = state;
        let mut msg = NodeStatus {
            header: Header {
                sim_time_ms: p.sim_time_ms,
                ..Header::default()
            },
            node: self.name().to_string(),
            kind: self.kind.clone(),
            host: hostname(),
            pid: std::process::id(),
            state: state.as_str().to_string(),
            progress: p.progress,
            beats_done: p.beats_done,
            sim_time_ms: p.sim_time_ms,
            cell_steps_per_s: p.cell_steps_per_s,
            eta_s: p.eta_s,
            message: p.message,
        };
        self.status.publish(&mut msg)
    }

    /// Publishes progress, in the state last reported, at most every `every` and handles
    /// pending parameter changes; returns the changes accepted since the last call.
    pub fn tick(
        &mut self,
        p: impl FnOnce() -> NodeProgress,
        every: Duration,
    ) -> Result<Vec<String>, BusError> {
        if self.last_status.elapsed() >= every {
            self.report(self.state, p())?;
        }
        if self.last_params.elapsed() >= Duration::from_millis(200) {
            self.last_params = Instant::now();
            self.params_pub.serve_late_joiners()?;
        }
        let mut accepted = Vec::new();
        while let Some(change) = self.changes.recv(Duration::ZERO)? {
            let repeat = self.params.is_repeat(&change);
            if let Some(mut ack) = self.params.apply(&change) {
                tracing::info!(param = %change.name, accepted = ack.accepted, "parameter change {}", ack.reason);
                if ack.accepted && !repeat {
                    accepted.push(change.name.clone());
                }
                self.acks.publish(&mut ack)?;
            }
        }
        if !accepted.is_empty() {
            self.publish_params()?;
        }
        Ok(accepted)
    }

    pub fn should_stop(&self) -> bool {
        self.shutdown.is_raised()
    }
}

/// What a node reports about its progress.
#[derive(Debug, Clone, PartialEq)]
pub struct NodeProgress {
    pub progress: f64,
    pub beats_done: u32,
    pub sim_time_ms: f64,
    pub cell_steps_per_s: f64,
    pub eta_s: f64,
    pub message: String,
}

impl Default for NodeProgress {
    fn default() -> Self {
        Self {
            progress: f64::NAN,
            beats_done: 0,
            sim_time_ms: 0.0,
            cell_steps_per_s: 0.0,
            eta_s: f64::NAN,
            message: String::new(),
        }
    }
}

/// This machine's name, as NodeStatus reports it.
pub fn hostname() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|h| h.trim().to_string())
        .or_else(|_| std::env::var("HOSTNAME"))
        .unwrap_or_else(|_| "localhost".into())
}

/// Why a node stopped with an error; the binary prints it and exits non-zero.
#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error(transparent)]
    Context(#[from] ContextError),
    #[error(transparent)]
    Param(#[from] ParamError),
    #[error("{what}: {reason}")]
    Input { what: String, reason: String },
    #[error("{0}")]
    Compute(String),
    #[error(transparent)]
    Lost(#[from] crate::stream::StreamLoss),
    /// A stage library's failure (cardiotwin-pipeline's), as it says it.
    #[error(transparent)]
    Library(Box<dyn std::error::Error + Send + Sync>),
}

impl NodeError {
    /// A library's error, for `.map_err(NodeError::library)`.
    pub fn library(e: impl std::error::Error + Send + Sync + 'static) -> Self {
        Self::Library(Box::new(e))
    }

    /// A failed computation, for `.map_err(NodeError::compute)`.
    pub fn compute(e: impl std::fmt::Display) -> Self {
        Self::Compute(e.to_string())
    }
}

impl NodeContext {
    /// Waits for one message of a latched topic, serving parameter changes meanwhile.
    pub fn wait_latched<M: cardiotwin_msgs::Message>(
        &mut self,
        sub: &mut Subscriber<M>,
    ) -> Result<Option<M>, NodeError> {
        while !self.should_stop() {
            if let Some(m) = sub.recv(Duration::from_millis(100))? {
                return Ok(Some(m));
            }
            self.tick(NodeProgress::default, Duration::from_secs(1))?;
        }
        Ok(None)
    }

    /// Waits until every named node has reported `state` on the status topic.
    pub fn wait_for_nodes(
        &mut self,
        names: &[String],
        state: NodeState,
    ) -> Result<bool, NodeError> {
        let mut status: Subscriber<NodeStatus> = self.bus.subscriber()?;
        let mut missing: std::collections::BTreeSet<&str> =
            names.iter().map(String::as_str).collect();
        while !missing.is_empty() {
            if self.should_stop() {
                return Ok(false);
            }
            if let Some(s) = status.recv(Duration::from_millis(100))?
                && s.state == state.as_str()
            {
                missing.remove(s.node.as_str());
            }
            self.tick(NodeProgress::default, Duration::from_secs(1))?;
        }
        Ok(true)
    }

    /// Serves late joiners of latched publishers until shutdown (for nodes that publish once).
    pub fn serve_until_shutdown(
        &mut self,
        latched: &mut [&mut dyn LatchedPublisher],
    ) -> Result<(), NodeError> {
        while !self.should_stop() {
            for p in latched.iter_mut() {
                p.serve()?;
            }
            self.tick(NodeProgress::default, Duration::from_secs(2))?;
            std::thread::sleep(Duration::from_millis(50));
        }
        Ok(())
    }
}

/// A latched publisher whose last message new subscribers must get.
pub trait LatchedPublisher {
    fn serve(&mut self) -> Result<(), BusError>;
}

impl<M: cardiotwin_msgs::Message> LatchedPublisher for Publisher<M> {
    fn serve(&mut self) -> Result<(), BusError> {
        self.serve_late_joiners()
    }
}
