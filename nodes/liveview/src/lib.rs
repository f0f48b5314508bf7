//! The live view node: a running session served to Foxglove over Foxglove's WebSocket
//! protocol (the `foxglove` SDK's server), so a person watches the twin while it runs.
//!
//! It subscribes to the session like the recorder does and serves
//! - the views the recorder writes into bags ([`cardiotwin_msgs::foxglove`]): ECG plots
//!   (the baseline placement on `/cardiotwin/ecg_plot`, every placement on
//!   `/cardiotwin/ecg_plot/<set>`), the heart as a `foxglove.PointCloud` coloured by Vm and
//!   activation time (at most `heart_hz` clouds a second while the solver runs), the baseline
//!   electrodes as a `foxglove.SceneUpdate`, and each diagnosis as a `foxglove.Log` line;
//! - the bus topics themselves as CDR with their ROS 2 schemas (`/cardiotwin/ecg`, ...), which
//!   Foxglove decodes (Vm frames excepted: the heart view shows them);
//! - every node's parameters as Foxglove parameters named `<node>.<param>`: the Parameters
//!   panel shows them, and an edit becomes a ParamChange through [`ParamClient`], the path
//!   `cardiotwin param set` takes, so the node validates it and a refusal reaches the panel
//!   as an error with the node's reason.
//!
//! A viewer that connects late gets the last heart, electrodes and latched topics at once,
//! and a parameter request sent the moment it connects is answered with every node's
//! parameters (held until the live view has heard from each node). Clients offering either
//! name of the protocol, `foxglove.sdk.v1` or the classic `foxglove.websocket.v1`
//! ([`front_door`]), are served on one port, which listens on 127.0.0.1 unless the `address`
//! parameter says otherwise.

pub mod front_door;

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use cardiotwin_msgs::foxglove::{self as views, EcgPlots, ViewMessage, Views};
use cardiotwin_msgs::params::NodeParams;
use cardiotwin_msgs::topics::{PARAMS_PREFIX, TypeInfo, channel_topic, type_for_topic};
use cardiotwin_msgs::vm_frame::VmFrameView;
use cardiotwin_msgs::{Message, NodeStatus, ParamDecl, Params};
use cardiotwin_runtime::bus::check_name;
use cardiotwin_runtime::readers::{DRAIN_LIMIT, Incoming, KeepFn, Readers};
use cardiotwin_runtime::{
    BusError, NodeContext, NodeError, NodeProgress, NodeState, ParamClient, ParamSpec, TypedValue,
};
use crossbeam_channel::{Receiver, Sender, unbounded};
use foxglove::websocket::{
    AnyClient, Capability, ChannelView, Client, GetParametersResponder, Parameter,
    ParameterHandler, ParameterValue, ServerListener, SetParametersResponder,
};
use foxglove::{
    ChannelBuilder, Context, PartialMetadata, RawChannel, Schema, SinkId, WebSocketServer,
    WebSocketServerHandle,
};
use serde_json::Value;

pub const KIND: &str = "liveview";

/// How long a parameter edit waits for the node's answer.
const PARAM_TIMEOUT: Duration = Duration::from_secs(5);

cardiotwin_msgs::node_params! {
    /// The live view's parameters.
    pub struct LiveViewParams for "liveview" {
        /// interface the WebSocket server listens on: 127.0.0.1 keeps it on this host, 0.0.0.0
        /// opens it to the network
        address: String = "127.0.0.1", Restart;
        /// WebSocket port (Foxglove: Open connection, ws://localhost:8765); 0 picks a free one,
        /// the node's status says which
        port: i64 = 8765, Restart, min 0, max 65535;
        /// at most this many heart point clouds a second while Vm frames stream
        heart_hz: f64 = 10.0, NextStep, unit "Hz", min 0.1, max 60.0;
        /// every_set (a plot topic per electrode placement) or baseline (the baseline placement
        /// only)
        ecg_plots: String = "every_set", Restart;
    }
}

pub fn param_specs() -> Vec<ParamSpec> {
    LiveViewParams::specs()
}

/// The bus topics served as CDR besides the views (Vm frames only through the heart view).
const MIRRORED: &[&str] = &[
    "anatomy",
    "electrodes",
    "activation",
    "ecg",
    "diagnosis",
    "param_ack",
    "sweep",
    "status",
];

/// Every node's last declared parameters, shared with the server's parameter handler.
type Declared = Arc<Mutex<BTreeMap<String, Params>>>;

fn lock(d: &Declared) -> std::sync::MutexGuard<'_, BTreeMap<String, Params>> {
    d.lock().unwrap_or_else(PoisonError::into_inner)
}

/// `<node>.<param>` as a Foxglove parameter, typed by the declaration.
pub fn to_foxglove(node: &str, d: &ParamDecl) -> Parameter {
    let name = format!("{node}.{}", d.name);
    match TypedValue::of(d) {
        Some(TypedValue::F64(f)) => Parameter::float64(&name, f),
        Some(TypedValue::I64(i)) => Parameter::integer(&name, i),
        Some(TypedValue::Bool(b)) => Parameter::bool(&name, b),
        Some(TypedValue::Text(s)) => Parameter::string(&name, s),
        None => Parameter::string(&name, d.value_json.clone()),
    }
}

/// A Foxglove parameter value as the JSON a ParamChange carries (None: arrays, maps, NaN).
pub fn to_json(v: &ParameterValue) -> Option<Value> {
    match v {
        ParameterValue::Integer(i) => TypedValue::I64(*i),
        ParameterValue::Float64(f) => TypedValue::F64(*f),
        ParameterValue::Bool(b) => TypedValue::Bool(*b),
        ParameterValue::String(s) => TypedValue::Text(s.clone()),
        ParameterValue::Array(_) | ParameterValue::Dict(_) => return None,
    }
    .to_json()
}

/// `solver.conductivity_scale` -> (`solver`, `conductivity_scale`).
pub fn split_name(name: &str) -> Option<(&str, &str)> {
    let (node, param) = name.split_once('.')?;
    (!node.is_empty() && !param.is_empty()).then_some((node, param))
}

fn current(declared: &Declared, node: &str, param: &str) -> Option<Parameter> {
    let d = lock(declared);
    let p = d.get(node)?;
    p.params
        .iter()
        .find(|x| x.name == param)
        .map(|x| to_foxglove(node, x))
}

/// A parameter edit from a viewer, handed to the thread that talks to the nodes.
struct SetRequest {
    parameters: Vec<Parameter>,
    responder: SetParametersResponder,
}

/// A parameter request that came before the live view had heard from every node.
struct GetRequest {
    names: Vec<String>,
    responder: GetParametersResponder,
    /// Answered with what is known by then, whatever else is missing.
    deadline: Instant,
}

/// What a viewer asked of the parameters; answered by the thread that talks to the nodes.
enum ParamRequest {
    Get(GetRequest),
    Set(SetRequest),
}

/// How long a parameter request waits for the nodes the live view has not heard from yet.
const GET_PATIENCE: Duration = Duration::from_secs(10);

/// Answers the Parameters panel from the declarations, and queues edits and early requests
/// (it must not block).
struct Parameters {
    declared: Declared,
    /// Set once every node the live view has seen has declared its parameters.
    complete: Arc<AtomicBool>,
    edits: Sender<ParamRequest>,
}

/// Every declared parameter, or those of `names`.
fn parameters_named(declared: &Declared, names: &[String]) -> Vec<Parameter> {
    lock(declared)
        .iter()
        .flat_map(|(node, p)| p.params.iter().map(|d| to_foxglove(node, d)))
        .filter(|p| names.is_empty() || names.contains(&p.name))
        .collect()
}

impl ParameterHandler for Parameters {
    fn get(
        &self,
        _client: AnyClient,
        names: Vec<String>,
        _request_id: Option<String>,
        responder: GetParametersResponder,
    ) {
        if self.complete.load(Ordering::SeqCst) {
            responder.respond(parameters_named(&self.declared, &names));
            return;
        }
        let early = GetRequest {
            names,
            responder,
            deadline: Instant::now() + GET_PATIENCE,
        };
        if let Err(e) = self.edits.send(ParamRequest::Get(early))
            && let ParamRequest::Get(r) = e.into_inner()
        {
            r.responder
                .respond(parameters_named(&self.declared, &r.names));
        }
    }

    fn set(
        &self,
        client: AnyClient,
        parameters: Vec<Parameter>,
        _request_id: Option<String>,
        responder: SetParametersResponder,
    ) {
        if let Err(e) = self.edits.send(ParamRequest::Set(SetRequest {
            parameters,
            responder,
        })) {
            client.send_error(format!("the live view is stopping: {e}"));
            if let ParamRequest::Set(r) = e.into_inner() {
                r.responder.respond(Vec::new());
            }
        }
    }
}

/// Tells the main loop who subscribed to what, so latest-value topics reach late viewers.
struct Subscriptions {
    tx: Sender<(Option<SinkId>, String)>,
}

impl ServerListener for Subscriptions {
    fn on_subscribe(&self, client: Client, channel: ChannelView) {
        let _ = self
            .tx
            .send((client.sink_id(), channel.topic().to_string()));
    }
}

/// Applies each viewer edit through the nodes' own validation and answers with what holds
/// now; answers early parameter requests once every node has declared its parameters.
fn serve_edits(
    mut client: ParamClient,
    edits: Receiver<ParamRequest>,
    params: ParamState,
    server: Arc<WebSocketServerHandle>,
    stop: Arc<AtomicBool>,
) -> Result<(), BusError> {
    let ParamState { declared, complete } = params;
    let mut early: Vec<GetRequest> = Vec::new();
    while !stop.load(Ordering::SeqCst) {
        let next = edits.recv_timeout(Duration::from_millis(50));
        let now = Instant::now();
        let ready = complete.load(Ordering::SeqCst);
        let (due, waiting): (Vec<_>, Vec<_>) = std::mem::take(&mut early)
            .into_iter()
            .partition(|r| ready || now >= r.deadline);
        early = waiting;
        for r in due {
            r.responder.respond(parameters_named(&declared, &r.names));
        }
        let req = match next {
            Ok(ParamRequest::Set(r)) => r,
            Ok(ParamRequest::Get(r)) => {
                early.push(r);
                continue;
            }
            Err(crossbeam_channel::RecvTimeoutError::Timeout) => continue,
            Err(crossbeam_channel::RecvTimeoutError::Disconnected) => break,
        };
        let viewer = req.responder.client();
        let mut applied = Vec::new();
        for p in req.parameters {
            let Some((node, param)) = split_name(&p.name) else {
                viewer.send_error(format!(
                    "parameter {:?}: expected <node>.<param>, e.g. solver.conductivity_scale",
                    p.name
                ));
                continue;
            };
            let Some(value) = p.value.as_ref().and_then(to_json) else {
                viewer.send_error(format!(
                    "parameter {}: needs a number, boolean or string value",
                    p.name
                ));
                continue;
            };
            match client.set(node, param, &value, PARAM_TIMEOUT)? {
                None => viewer.send_error(format!(
                    "parameter {}: node {node:?} did not answer within {} s",
                    p.name,
                    PARAM_TIMEOUT.as_secs()
                )),
                Some(ack) if ack.accepted => {
                    tracing::info!(param = %p.name, %value, "set from the live view, applies at {}", ack.applies_at);
                    viewer.send_info(format!(
                        "{} = {value}: accepted, applies at {}",
                        p.name, ack.applies_at
                    ));
                    let decl = ParamDecl {
                        name: param.to_string(),
                        type_: lock(&declared)
                            .get(node)
                            .and_then(|d| d.params.iter().find(|x| x.name == param))
                            .map(|x| x.type_.clone())
                            .unwrap_or_default(),
                        value_json: value.to_string(),
                        ..ParamDecl::default()
                    };
                    applied.push(to_foxglove(node, &decl));
                }
                Some(ack) => {
                    viewer.send_error(format!("{}: refused: {}", p.name, ack.reason));
                    applied.extend(current(&declared, node, param));
                }
            }
        }
        server.publish_parameter_values(applied.clone());
        req.responder.respond(applied);
    }
    Ok(())
}

/// The declarations the parameter answers come from, and whether they are complete.
#[derive(Clone, Default)]
struct ParamState {
    declared: Declared,
    complete: Arc<AtomicBool>,
}

/// The live view waits at least this long before it calls its parameters complete, so that it
/// has heard every running node's status (each node reports once a second).
const HEAR_EVERY_NODE: Duration = Duration::from_secs(3);

/// One bus subscription of the live view.
struct Sub {
    topic: String,
    info: TypeInfo,
}

struct LiveView {
    fox: Arc<Context>,
    views: Views,
    /// Foxglove channel per topic (views and mirrored CDR topics).
    channels: HashMap<String, Arc<RawChannel>>,
    /// The last message of each latest-value topic, for viewers that subscribe later.
    latest: HashMap<String, (u64, Vec<u8>)>,
    subs: Vec<Sub>,
    readers: Readers,
    param_nodes: BTreeSet<String>,
    /// The node whose heart is shown (the source of the last Anatomy), and every node that
    /// has published one.
    following: Option<String>,
    heart_sources: BTreeSet<String>,
    declared: Declared,
    /// Set once every node seen has declared its parameters (after [`HEAR_EVERY_NODE`]).
    params_complete: Arc<AtomicBool>,
    started: Instant,
    /// Minimum interval between heart clouds from Vm frames, ns (from `heart_hz`).
    heart_interval_ns: Arc<AtomicU64>,
    served: u64,
    invalid: u64,
}

fn heart_interval_ns(hz: f64) -> u64 {
    (1e9 / hz.clamp(0.1, 60.0)) as u64
}

/// Keeps a Vm frame when a heart cloud is due (and always the final frame).
fn keep_vm_every(interval_ns: Arc<AtomicU64>) -> KeepFn {
    let mut last: Option<Instant> = None;
    Box::new(move |bytes| {
        let due = last.is_none_or(|t| {
            t.elapsed().as_nanos() >= u128::from(interval_ns.load(Ordering::Relaxed))
        });
        let final_frame = VmFrameView::parse(bytes).is_ok_and(|v| v.final_frame);
        if due || final_frame {
            last = Some(Instant::now());
        }
        due || final_frame
    })
}

fn fox_err(what: &str, e: impl std::fmt::Display) -> NodeError {
    NodeError::Compute(format!("foxglove {what}: {e}"))
}

impl LiveView {
    fn channel(
        &mut self,
        topic: &str,
        encoding: &str,
        schema: Schema,
    ) -> Result<Arc<RawChannel>, NodeError> {
        if let Some(c) = self.channels.get(topic) {
            return Ok(c.clone());
        }
        let c = ChannelBuilder::new(topic)
            .message_encoding(encoding)
            .schema(schema)
            .context(&self.fox)
            .build_raw()
            .map_err(|e| fox_err(&format!("channel {topic}"), e))?;
        self.channels.insert(topic.to_string(), c.clone());
        Ok(c)
    }

    fn view_channel(
        &mut self,
        topic: &str,
        schema_name: &str,
    ) -> Result<Arc<RawChannel>, NodeError> {
        let schema = views::schema_of(schema_name).unwrap_or_default();
        self.channel(
            topic,
            "json",
            Schema::new(schema_name, "jsonschema", schema.into_bytes()),
        )
    }

    /// Advertises every view topic known now (the fixed ones, then one plot per placement).
    fn advertise_views(&mut self) -> Result<(), NodeError> {
        for (topic, schema_name) in self.views.topics() {
            self.view_channel(&topic, schema_name)?;
        }
        Ok(())
    }

    fn serve_view(&mut self, m: &ViewMessage) -> Result<(), NodeError> {
        let c = self.view_channel(&m.topic, m.schema_name)?;
        if m.latched {
            self.latest
                .insert(m.topic.clone(), (m.log_time_ns, m.json.as_bytes().to_vec()));
        }
        if c.has_sinks() {
            c.log_with_meta(
                m.json.as_bytes(),
                PartialMetadata::with_log_time(m.log_time_ns),
            );
            self.served += 1;
        }
        Ok(())
    }

    /// The CDR channel of a bus topic, `/cardiotwin/<topic>` with its ROS 2 schema.
    fn cdr_channel(&mut self, topic: &str, info: &TypeInfo) -> Result<Arc<RawChannel>, NodeError> {
        let schema = Schema::new(
            info.schema_name(),
            "ros2msg",
            info.schema_text().into_bytes(),
        );
        self.channel(&channel_topic(topic), "cdr", schema)
    }

    fn subscribe(
        &mut self,
        ctx: &NodeContext,
        topic: &str,
        keep: Option<KeepFn>,
    ) -> Result<(), NodeError> {
        let info = type_for_topic(topic).ok_or_else(|| NodeError::Input {
            what: "live view topics".into(),
            reason: format!("{topic:?} is no cardiotwin topic"),
        })?;
        let raw =
            ctx.bus
                .raw_subscriber(topic, info.qos, if info.qos.large { 1 << 20 } else { 4096 })?;
        if info.type_name != "VmFrame" {
            // Advertised at once, so a viewer sees every topic before its first message.
            self.cdr_channel(topic, &info)?;
        }
        let idx = self.subs.len();
        self.subs.push(Sub {
            topic: topic.to_string(),
            info,
        });
        self.readers.spawn(idx, raw, keep);
        Ok(())
    }

    fn subscribe_params_of(&mut self, ctx: &NodeContext, node: &str) -> Result<(), NodeError> {
        let topic = format!("{PARAMS_PREFIX}{node}");
        if check_name(&topic).is_err()
            || self.readers.is_stopped()
            || !self.param_nodes.insert(node.to_string())
        {
            return Ok(());
        }
        self.subscribe(ctx, &topic, None)
    }

    fn handle(
        &mut self,
        ctx: &NodeContext,
        server: &WebSocketServerHandle,
        m: Incoming,
    ) -> Result<(), NodeError> {
        let Some(sub) = self.subs.get(m.sub) else {
            return Ok(());
        };
        let (topic, info) = (sub.topic.clone(), sub.info);
        let header = match info.header_of(&m.bytes) {
            Ok(h) => h,
            Err(why) => {
                self.note_invalid(&topic, &why);
                return Ok(());
            }
        };
        match info.type_name {
            "NodeStatus" => {
                if let Ok(s) = NodeStatus::decode(&m.bytes) {
                    self.subscribe_params_of(ctx, &s.node)?;
                }
            }
            "Params" => {
                if let Ok(p) = Params::decode(&m.bytes) {
                    let node = p.node.clone();
                    let values: Vec<Parameter> =
                        p.params.iter().map(|d| to_foxglove(&node, d)).collect();
                    lock(&self.declared).insert(node, p);
                    server.publish_parameter_values(values);
                }
            }
            _ => {}
        }
        if info.type_name != "VmFrame" {
            let c = self.cdr_channel(&topic, &info)?;
            if info.qos.latched {
                self.latest
                    .insert(channel_topic(&topic), (m.log_time, m.bytes.clone()));
            }
            if c.has_sinks() {
                c.log_with_meta(&m.bytes, PartialMetadata::with_log_time(m.log_time));
                self.served += 1;
            }
        }
        // Several workers may stream hearts: the views follow the latest anatomy's source, and
        // drop the frames, maps and electrodes of the other hearts. (In a pipeline the anatomy,
        // electrodes and solver are three nodes, and nothing is dropped.)
        let source = &header.source_node;
        match info.type_name {
            "Anatomy" => {
                self.heart_sources.insert(source.clone());
                self.following = Some(source.clone());
            }
            "VmFrame" | "ActivationMap" | "ElectrodeSets"
                if self.heart_sources.contains(source)
                    && self.following.as_ref() != Some(source) =>
            {
                return Ok(());
            }
            _ => {}
        }
        let channels = &self.channels;
        let wants = |t: &str| channels.get(t).is_some_and(|c| c.has_sinks());
        let out = views::view_messages(
            &mut self.views,
            info.type_name,
            &m.bytes,
            m.log_time,
            &wants,
        );
        if info.type_name == "ElectrodeSets" {
            self.advertise_views()?;
        }
        for v in &out {
            self.serve_view(v)?;
        }
        Ok(())
    }

    /// Calls the parameters complete once every node seen on the status topic has declared
    /// its own, and the live view has listened long enough to have seen every running node.
    fn note_params_complete(&self) {
        if self.params_complete.load(Ordering::Relaxed) || self.started.elapsed() < HEAR_EVERY_NODE
        {
            return;
        }
        let declared = lock(&self.declared);
        if self.param_nodes.iter().all(|n| declared.contains_key(n)) {
            self.params_complete.store(true, Ordering::SeqCst);
        }
    }

    /// Sends the last message of a latest-value topic to a viewer that just subscribed.
    fn catch_up(&self, sink: Option<SinkId>, topic: &str) {
        if let (Some(c), Some((t, bytes))) = (self.channels.get(topic), self.latest.get(topic)) {
            c.log_with_meta_to_sink(bytes, PartialMetadata::with_log_time(*t), sink);
        }
    }

    fn note_invalid(&mut self, topic: &str, why: &str) {
        self.invalid += 1;
        tracing::warn!(
            topic,
            "skipped a payload that is not a valid message: {why}"
        );
    }
}

/// Serves the session to Foxglove until shutdown.
pub fn run(ctx: &mut NodeContext) -> Result<(), NodeError> {
    let p: LiveViewParams = ctx.params.typed()?;
    let address = p.address.clone();
    let port = u16::try_from(p.port).map_err(|_| NodeError::Input {
        what: "parameter port".into(),
        reason: format!("{}: expected 0 to 65535", p.port),
    })?;
    let ecg_plots = match p.ecg_plots.as_str() {
        "every_set" => EcgPlots::EverySet,
        "baseline" => EcgPlots::Baseline,
        other => {
            return Err(NodeError::Input {
                what: "parameter ecg_plots".into(),
                reason: format!("{other:?}: expected every_set or baseline"),
            });
        }
    };
    let heart_interval = Arc::new(AtomicU64::new(heart_interval_ns(p.heart_hz)));
    let params = ParamState::default();
    let (edits_tx, edits_rx) = unbounded();
    let (subs_tx, subs_rx) = unbounded();
    let fox = Context::new();
    let session = ctx.bus.session().to_string();
    let door =
        std::net::TcpListener::bind((address.as_str(), port)).map_err(|e| NodeError::Input {
            what: format!("parameters address/port ({address}:{port})"),
            reason: format!("the live view cannot listen there: {e}"),
        })?;
    // The SDK's server itself only on loopback: viewers reach it through the front door.
    let server = WebSocketServer::new()
        .name(format!("cardiotwin session {session}"))
        .bind("127.0.0.1", 0)
        .context(&fox)
        .capabilities([Capability::Parameters])
        .supported_encodings(["json", "cdr"])
        .parameter_handler(Arc::new(Parameters {
            declared: params.declared.clone(),
            complete: params.complete.clone(),
            edits: edits_tx,
        }))
        .listener(Arc::new(Subscriptions { tx: subs_tx }))
        .start_blocking()
        .map_err(|e| NodeError::Input {
            what: format!("parameters address/port ({address}:{port})"),
            reason: format!("the Foxglove WebSocket server could not start: {e}"),
        })?;
    let server = Arc::new(server);
    let public_port = door.local_addr().map_or(port, |a| a.port());
    let closing = Arc::new(AtomicBool::new(false));
    let door = front_door::spawn(
        door,
        std::net::SocketAddr::from(([127, 0, 0, 1], server.port())),
        closing.clone(),
    )
    .map_err(|e| NodeError::Compute(format!("the live view's listener: {e}")))?;
    let url = format!("ws://{address}:{public_port}");
    tracing::info!(
        "live view on {url} (foxglove.sdk.v1 and foxglove.websocket.v1): in Foxglove, Open connection, Foxglove WebSocket, {url}"
    );
    let editing = Arc::new(AtomicBool::new(false));
    let editor = {
        let client = ParamClient::new(&ctx.bus)?;
        let (params, server, stop) = (params.clone(), server.clone(), editing.clone());
        std::thread::spawn(move || serve_edits(client, edits_rx, params, server, stop))
    };
    let mut live = LiveView {
        fox,
        views: Views::new(1, ecg_plots),
        channels: HashMap::new(),
        latest: HashMap::new(),
        subs: Vec::new(),
        readers: Readers::default(),
        param_nodes: BTreeSet::new(),
        following: None,
        heart_sources: BTreeSet::new(),
        declared: params.declared.clone(),
        params_complete: params.complete.clone(),
        started: Instant::now(),
        heart_interval_ns: heart_interval.clone(),
        served: 0,
        invalid: 0,
    };
    let result = serve(ctx, &mut live, &server, &subs_rx, &url);
    // What the readers still hand over (the run's last frames and maps) is served too.
    let mut readers = std::mem::replace(&mut live.readers, Readers::stopped());
    let left = readers.drain(DRAIN_LIMIT, |m| {
        if let Err(e) = live.handle(ctx, &server, m) {
            tracing::warn!("while stopping: {e}");
        }
    });
    if left > 0 {
        tracing::warn!("{left} reader(s) still busy when the live view stopped");
    }
    editing.store(true, Ordering::SeqCst);
    match editor.join() {
        Ok(Err(e)) => tracing::warn!("parameter editor stopped with an error: {e}"),
        Err(_) => tracing::warn!("parameter editor panicked"),
        Ok(Ok(())) => {}
    }
    drop(live);
    // The editor's clone is gone with it: this is the last handle, and stopping closes every
    // viewer's connection.
    if let Ok(server) = Arc::try_unwrap(server) {
        server.stop().wait_blocking();
    }
    closing.store(true, Ordering::SeqCst);
    if door.join().is_err() {
        tracing::warn!("the live view's listener panicked");
    }
    result
}

fn serve(
    ctx: &mut NodeContext,
    live: &mut LiveView,
    server: &WebSocketServerHandle,
    subscribed: &Receiver<(Option<SinkId>, String)>,
    url: &str,
) -> Result<(), NodeError> {
    live.advertise_views()?;
    for t in MIRRORED {
        live.subscribe(ctx, t, None)?;
    }
    live.subscribe(
        ctx,
        "vm",
        Some(keep_vm_every(live.heart_interval_ns.clone())),
    )?;
    let own = ctx.name().to_string();
    live.subscribe_params_of(ctx, &own)?;
    ctx.report(
        NodeState::Running,
        NodeProgress {
            message: format!("serving {url}"),
            ..NodeProgress::default()
        },
    )?;
    while !ctx.should_stop() {
        if let Some(m) = live.readers.recv(Duration::from_millis(50)) {
            live.handle(ctx, server, m)?;
        }
        while let Ok((sink, topic)) = subscribed.try_recv() {
            live.catch_up(sink, &topic);
        }
        live.note_params_complete();
        live.readers.check()?;
        let (clients, served) = (server.client_count(), live.served);
        let changed = ctx.tick(
            || NodeProgress {
                message: format!("serving {url}: {clients} viewers, {served} messages sent"),
                ..NodeProgress::default()
            },
            Duration::from_secs(1),
        )?;
        if changed.iter().any(|c| c == "heart_hz") {
            live.heart_interval_ns.store(
                heart_interval_ns(ctx.params.typed::<LiveViewParams>()?.heart_hz),
                Ordering::Relaxed,
            );
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn decl(name: &str, type_: &str, value_json: &str) -> ParamDecl {
        ParamDecl {
            name: name.into(),
            type_: type_.into(),
            value_json: value_json.into(),
            ..ParamDecl::default()
        }
    }

    #[test]
    fn declarations_become_typed_foxglove_parameters() {
        let f = to_foxglove("solver", &decl("conductivity_scale", "f64", "2.0"));
        assert_eq!(f.name, "solver.conductivity_scale");
        assert_eq!(f.value, Some(ParameterValue::Float64(2.0)));
        let i = to_foxglove("solver", &decl("beats", "i64", "3"));
        assert_eq!(i.value, Some(ParameterValue::Integer(3)));
        let b = to_foxglove("recorder", &decl("foxglove_views", "bool", "true"));
        assert_eq!(b.value, Some(ParameterValue::Bool(true)));
        let s = to_foxglove("anatomy", &decl("subject", "string", "\"female\""));
        assert_eq!(s.value, Some(ParameterValue::String("female".into())));
    }

    #[test]
    fn edits_become_param_change_json() {
        assert_eq!(
            to_json(&ParameterValue::Float64(1.5)),
            Some(Value::from(1.5))
        );
        assert_eq!(to_json(&ParameterValue::Integer(4)), Some(Value::from(4)));
        assert_eq!(to_json(&ParameterValue::Float64(f64::NAN)), None);
        assert_eq!(to_json(&ParameterValue::Array(vec![])), None);
        assert_eq!(split_name("solver.bcl_ms"), Some(("solver", "bcl_ms")));
        assert_eq!(split_name("bcl_ms"), None);
        assert_eq!(split_name(".x"), None);
    }

    #[test]
    fn heart_rate_limits_clouds() {
        assert_eq!(heart_interval_ns(10.0), 100_000_000);
        assert_eq!(heart_interval_ns(1000.0), heart_interval_ns(60.0));
    }
}
