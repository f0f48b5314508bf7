//! The recorder node and the bag tools behind `cardiotwin bag`.
//!
//! The recorder subscribes to every topic of its session (or a chosen set) on whatever
//! transport it runs on and writes one MCAP file with profile `ros2`: a channel per bus topic
//! (`/cardiotwin/<topic>`, the bus key in the channel metadata), the ROS 2 `.msg` text as a
//! `ros2msg` schema, the bus payload bytes unchanged as `cdr` messages, log time = when the
//! recorder received a message, publish time = the wall time in its header. A `session`
//! metadata record (launch file, versions, git revision, recorder parameters) is written first
//! and a `parameters` record (every node's last declared values) at a clean finish; parameter
//! traffic (`params-<node>`, `param_change`, `param_ack`) is recorded as channels like any other.
//!
//! Each subscriber has a thread of its own that blocks in the transport's receive (no polling)
//! and hands payloads to the writing thread over a bounded channel, so a burst on one topic
//! never delays another and a slow disk pushes back on the bus instead of growing memory.
//! Chunks are written whole and flushed at 1 MiB or after a second (see [`bag`]), so a
//! recorder killed with SIGKILL leaves a bag readable up to its last chunk; SIGTERM records
//! what the readers still hold (for at most [`cardiotwin_runtime::readers::DRAIN_LIMIT`]) and finishes the summary, well
//! within the launcher's grace.

pub mod bag;
pub mod error;
pub mod export;
pub mod info;
pub mod jobs;
pub mod read;
pub mod replay;
pub mod rosbag2;

use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use cardiotwin_msgs::foxglove;
use cardiotwin_msgs::params::NodeParams;
use cardiotwin_msgs::topics::{PARAMS_PREFIX, TypeInfo, type_for_topic};
use cardiotwin_msgs::{Message, NodeStatus, Params};
use cardiotwin_runtime::bus::wall_time_ns;
use cardiotwin_runtime::readers::{DRAIN_LIMIT, Incoming, Readers, keep_vm_stride};
use cardiotwin_runtime::{NodeContext, NodeError, NodeProgress, NodeState, ParamSpec, comma_list};

pub use bag::{BagWriter, FinishedBag};
pub use error::BagError;
pub use read::{BagScan, RepairReport, repair, scan};

pub const KIND: &str = "recorder";

/// The git revision this binary was built from, when the build knew it.
pub const GIT_REVISION: Option<&str> = option_env!("CARDIOTWIN_GIT_REVISION");

cardiotwin_msgs::node_params! {
    /// The recorder's parameters.
    pub struct RecorderParams for "recorder" {
        /// comma-separated bus topics to record; empty: all of them. "params" includes every
        /// node's params-<node> topic
        topics: String = "", Restart;
        /// keep every Nth VmFrame (by header sequence; the final frame always); 0: record no
        /// VmFrame and do not subscribe to vm
        vm_stride: i64 = 10, Restart, unit "frames", min 0, max 1e6;
        /// output path; empty: bags/<session>.mcap (rosbag2 layout: the folder
        /// bags/<session>/)
        bag: String = "", Restart;
        /// mcap (one file) or rosbag2 (a folder with <name>_0.mcap and metadata.yaml)
        layout: String = "mcap", Restart;
        /// also write JSON views Foxglove renders (ECG plot, heart point cloud, electrodes);
        /// mcap layout only
        foxglove_views: bool = false, Restart;
        /// with foxglove_views: one heart point cloud per this many recorded VmFrames
        heart_vm_stride: i64 = 5, Restart, unit "frames", min 1, max 1e6;
        /// comma-separated node names whose params-<node> topics are subscribed at start;
        /// other nodes are found on the status topic
        nodes: String = "", Restart;
        /// launch file text to store in the session metadata
        launch_text: String = "", Restart;
        /// launch file to read and store in the session metadata (when launch_text is empty)
        launch_file: String = "", Restart;
    }
}

pub fn param_specs() -> Vec<ParamSpec> {
    RecorderParams::specs()
}

/// One subscription: its topic, type, and the MCAP channel it is recorded on (none for the
/// status subscription kept only to discover nodes).
struct Sub {
    topic: String,
    info: TypeInfo,
    channel: Option<u16>,
}

/// The recorder's state while it runs.
struct Recorder {
    bag: BagWriter,
    views: Option<foxglove::Views>,
    /// View topic -> its JSON channel in the bag.
    view_channels: BTreeMap<String, u16>,
    subs: Vec<Sub>,
    readers: Readers,
    /// Nodes whose params-<node> topic is subscribed.
    param_nodes: BTreeSet<String>,
    record_params: bool,
    /// Each node's last declared parameter values (name -> JSON), for the final metadata.
    last_params: BTreeMap<String, BTreeMap<String, String>>,
    invalid: u64,
}

impl Recorder {
    fn subscribe(
        &mut self,
        ctx: &NodeContext,
        topic: &str,
        record: bool,
        vm_stride: Option<u64>,
    ) -> Result<(), NodeError> {
        let info = type_for_topic(topic).ok_or_else(|| NodeError::Input {
            what: "parameter topics".into(),
            reason: format!(
                "{topic:?} is no cardiotwin topic: expected one of {} or params-<node>",
                cardiotwin_msgs::ALL_TOPICS.join(", ")
            ),
        })?;
        let raw =
            ctx.bus
                .raw_subscriber(topic, info.qos, if info.qos.large { 1 << 20 } else { 4096 })?;
        let channel = if record {
            Some(
                self.bag
                    .add_cdr_channel(&ctx.bus.key(topic), topic, &info)
                    .map_err(bag_err)?,
            )
        } else {
            None
        };
        let idx = self.subs.len();
        self.subs.push(Sub {
            topic: topic.to_string(),
            info,
            channel,
        });
        self.readers.spawn(idx, raw, vm_stride.map(keep_vm_stride));
        Ok(())
    }

    fn subscribe_params_of(&mut self, ctx: &NodeContext, node: &str) -> Result<(), NodeError> {
        if !self.record_params
            || self.readers.is_stopped()
            || !self.param_nodes.insert(node.to_string())
        {
            return Ok(());
        }
        let topic = format!("{}{node}", PARAMS_PREFIX);
        if cardiotwin_runtime::bus::check_name(&topic).is_err() {
            return Ok(());
        }
        self.subscribe(ctx, &topic, true, None)
    }

    /// Records one payload and feeds the views and the node discovery.
    fn handle(&mut self, ctx: &NodeContext, m: Incoming) -> Result<(), NodeError> {
        let Some(sub) = self.subs.get(m.sub) else {
            return Ok(());
        };
        let (topic, info, channel) = (sub.topic.clone(), sub.info, sub.channel);
        let type_name = info.type_name;
        let header = match info.header_of(&m.bytes) {
            Ok(h) => h,
            Err(why) => {
                self.note_invalid(&topic, &why);
                return Ok(());
            }
        };
        let publish_time = u64::try_from(header.wall_time_ns).unwrap_or(0);
        if let Some(ch) = channel {
            self.bag
                .write(
                    ch,
                    header.sequence as u32,
                    m.log_time,
                    publish_time,
                    &m.bytes,
                )
                .map_err(bag_err)?;
        }
        match type_name {
            "NodeStatus" => {
                if let Ok(s) = NodeStatus::decode(&m.bytes) {
                    self.subscribe_params_of(ctx, &s.node)?;
                }
            }
            "Params" => {
                if let Ok(p) = Params::decode(&m.bytes) {
                    let values = p
                        .params
                        .iter()
                        .map(|d| (d.name.clone(), d.value_json.clone()))
                        .collect();
                    self.last_params.insert(p.node, values);
                }
            }
            _ => {}
        }
        if let Some(v) = &mut self.views {
            let out = foxglove::view_messages(v, type_name, &m.bytes, m.log_time, &|_| true);
            for msg in out {
                self.write_view(&msg)?;
            }
        }
        tracing::trace!(topic, "recorded");
        Ok(())
    }

    /// Writes one view message on its JSON channel, adding the channel the first time.
    fn write_view(&mut self, m: &foxglove::ViewMessage) -> Result<(), NodeError> {
        let channel = match self.view_channels.get(&m.topic) {
            Some(c) => *c,
            None => {
                let schema = foxglove::schema_of(m.schema_name).unwrap_or_default();
                let c = self
                    .bag
                    .add_json_channel(&m.topic, m.schema_name, &schema)
                    .map_err(bag_err)?;
                self.view_channels.insert(m.topic.clone(), c);
                c
            }
        };
        self.bag
            .write(
                channel,
                m.sequence,
                m.log_time_ns,
                m.log_time_ns,
                m.json.as_bytes(),
            )
            .map_err(bag_err)
    }

    fn note_invalid(&mut self, topic: &str, why: &str) {
        self.invalid += 1;
        tracing::warn!(
            topic,
            "skipped a payload that is not a valid message: {why}"
        );
    }
}

fn bag_err(e: BagError) -> NodeError {
    NodeError::Compute(e.to_string())
}

/// Where the bag goes, from the `bag` parameter and the session name.
fn bag_path(param: &str, session: &str, rosbag2: bool) -> PathBuf {
    if !param.is_empty() {
        return PathBuf::from(param);
    }
    if rosbag2 {
        PathBuf::from(format!("bags/{session}"))
    } else {
        PathBuf::from(format!("bags/{session}.mcap"))
    }
}

/// What the recorder's parameters ask for, checked.
struct RecordingPlan {
    want_views: bool,
    vm_stride: u64,
    heart_vm_stride: u64,
    topics: Vec<String>,
    /// The rosbag2 folder, when that is the layout.
    dir: Option<PathBuf>,
    file: PathBuf,
    launch_file: String,
    launch_text: String,
    nodes: Vec<String>,
    recorder_params: serde_json::Map<String, serde_json::Value>,
}

impl RecordingPlan {
    fn from_params(ctx: &NodeContext) -> Result<Self, NodeError> {
        let p: RecorderParams = ctx.params.typed()?;
        let layout = p.layout.clone();
        let rosbag2 = match layout.as_str() {
            "mcap" => false,
            "rosbag2" => true,
            other => {
                return Err(NodeError::Input {
                    what: "parameter layout".into(),
                    reason: format!("{other:?}: expected mcap or rosbag2"),
                });
            }
        };
        let want_views = p.foxglove_views;
        if want_views && rosbag2 {
            return Err(NodeError::Input {
                what: "parameter foxglove_views".into(),
                reason: "needs layout = \"mcap\": rosbag2 readers (rosbags) refuse a bag holding JSON channels".into(),
            });
        }
        let requested = comma_list(&p.topics);
        let topics: Vec<String> = if requested.is_empty() {
            cardiotwin_msgs::ALL_TOPICS
                .iter()
                .map(|t| t.to_string())
                .collect()
        } else {
            requested
        };
        let path = bag_path(&p.bag, ctx.bus.session(), rosbag2);
        let (dir, file) = if rosbag2 {
            let (d, f) = rosbag2::layout(&path);
            (Some(d), f)
        } else {
            (None, path.clone())
        };
        let launch_file = p.launch_file.clone();
        let mut launch_text = p.launch_text.clone();
        if launch_text.is_empty() && !launch_file.is_empty() {
            match std::fs::read_to_string(&launch_file) {
                Ok(t) => launch_text = t,
                Err(e) => tracing::warn!("launch file {launch_file} not stored in the bag: {e}"),
            }
        }
        Ok(Self {
            want_views,
            vm_stride: u64::try_from(p.vm_stride).unwrap_or(0),
            heart_vm_stride: u64::try_from(p.heart_vm_stride).unwrap_or(1),
            topics,
            dir,
            file,
            launch_file,
            launch_text,
            nodes: comma_list(&p.nodes),
            recorder_params: param_specs()
                .iter()
                .filter(|s| s.name != "launch_text")
                .filter_map(|s| {
                    ctx.params
                        .get(s.name)
                        .map(|v| (s.name.to_string(), v.clone()))
                })
                .collect(),
        })
    }

    /// The bag's "session" metadata record.
    fn session_metadata(&self, ctx: &NodeContext) -> BTreeMap<String, String> {
        let mut meta = BTreeMap::from([
            ("session".to_string(), ctx.bus.session().to_string()),
            (
                "transport".to_string(),
                ctx.bus.transport_kind().to_string(),
            ),
            (
                "cardiotwin_version".to_string(),
                env!("CARGO_PKG_VERSION").to_string(),
            ),
            ("recorder_node".to_string(), ctx.name().to_string()),
            ("started_unix_ns".to_string(), wall_time_ns().to_string()),
            ("topics".to_string(), self.topics.join(",")),
            (
                "recorder_params".to_string(),
                serde_json::Value::Object(self.recorder_params.clone()).to_string(),
            ),
            (
                "msgs_schema_note".to_string(),
                "payloads are cardiotwin CDR; header.schema names type and version".to_string(),
            ),
        ]);
        if let Some(rev) = GIT_REVISION {
            meta.insert("git_revision".into(), rev.into());
        }
        if !self.launch_text.is_empty() {
            meta.insert("launch_text".into(), self.launch_text.clone());
        }
        if !self.launch_file.is_empty() {
            meta.insert("launch_file".into(), self.launch_file.clone());
        }
        meta
    }
}

/// The Foxglove views, with their fixed channels added to `bag` from the start so every bag
/// of a session has them.
fn open_views(
    bag: &mut BagWriter,
    plan: &RecordingPlan,
) -> Result<(Option<foxglove::Views>, BTreeMap<String, u16>), NodeError> {
    let mut channels = BTreeMap::new();
    if !plan.want_views {
        return Ok((None, channels));
    }
    let v = foxglove::Views::new(plan.heart_vm_stride, foxglove::EcgPlots::Baseline);
    for (topic, schema_name) in v.topics() {
        let schema = foxglove::schema_of(schema_name).unwrap_or_default();
        let c = bag
            .add_json_channel(&topic, schema_name, &schema)
            .map_err(bag_err)?;
        channels.insert(topic, c);
    }
    Ok((Some(v), channels))
}

/// Closes the bag with the last parameters of every node and, for rosbag2, its
/// metadata.yaml. What stopped the recording (a full disk, say) is the error to report; a bag
/// that could not be finished after it is expected and only noted: its chunks so far are on
/// disk.
fn finish_bag(
    rec: Recorder,
    plan: &RecordingPlan,
    result: Result<(), NodeError>,
) -> Result<(), NodeError> {
    let Recorder {
        mut bag,
        last_params,
        invalid,
        ..
    } = rec;
    let params_meta: BTreeMap<String, String> = last_params
        .iter()
        .map(|(node, values)| {
            (
                node.clone(),
                serde_json::to_string(values).unwrap_or_default(),
            )
        })
        .collect();
    let finished = bag
        .write_metadata("parameters", params_meta)
        .and_then(|()| bag.finish())
        .map_err(bag_err);
    let (result, finished) = match (result, finished) {
        (Err(e), Err(f)) => {
            tracing::warn!(
                "after the recording failed, the bag could not be finished either: {f}; `cardiotwin bag repair` completes what was written"
            );
            return Err(e);
        }
        (_, Err(f)) => return Err(f),
        (r, Ok(finished)) => (r, finished),
    };
    if let Some(dir) = &plan.dir {
        let name = plan
            .file
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        rosbag2::write_metadata(
            dir,
            &name,
            &finished.channels,
            finished.start_ns,
            finished.end_ns,
        )
        .map_err(bag_err)?;
    }
    let where_ = plan
        .dir
        .as_ref()
        .unwrap_or(&plan.file)
        .display()
        .to_string();
    tracing::info!(
        messages = finished.messages,
        bytes = finished.bytes,
        invalid,
        "bag {where_} finished: {} messages, {:.2} MiB",
        finished.messages,
        finished.bytes as f64 / f64::from(1 << 20)
    );
    result
}

/// Records the session until shutdown, then finishes the bag.
pub fn run(ctx: &mut NodeContext) -> Result<(), NodeError> {
    let plan = RecordingPlan::from_params(ctx)?;
    let mut bag = BagWriter::create(&plan.file).map_err(bag_err)?;
    bag.write_metadata("session", plan.session_metadata(ctx))
        .map_err(bag_err)?;
    let (views, view_channels) = open_views(&mut bag, &plan)?;
    let mut rec = Recorder {
        bag,
        views,
        view_channels,
        subs: Vec::new(),
        readers: Readers::default(),
        param_nodes: BTreeSet::new(),
        record_params: plan.topics.iter().any(|t| t == "params"),
        last_params: BTreeMap::new(),
        invalid: 0,
    };
    let result = record(ctx, &mut rec, &plan.topics, plan.vm_stride, &plan.nodes);
    // Whatever happened, stop the readers and close the file properly.
    let drained = drain(ctx, &mut rec);
    finish_bag(rec, &plan, result)?;
    drained
}
fn record(
    ctx: &mut NodeContext,
    rec: &mut Recorder,
    topics: &[String],
    vm_stride: u64,
    nodes: &[String],
) -> Result<(), NodeError> {
    for t in topics {
        if t == "vm" {
            if vm_stride > 0 {
                rec.subscribe(ctx, t, true, Some(vm_stride))?;
            }
            continue;
        }
        rec.subscribe(ctx, t, true, None)?;
    }
    if !topics.iter().any(|t| t == "status") {
        // Kept to find the nodes of the session (their params-<node> topics), not recorded.
        rec.subscribe(ctx, "status", false, None)?;
    }
    let own = ctx.name().to_string();
    rec.subscribe_params_of(ctx, &own)?;
    for n in nodes {
        rec.subscribe_params_of(ctx, n)?;
    }
    let where_ = rec.bag.path().display().to_string();
    tracing::info!(topics = topics.len(), "recording to {where_}");
    ctx.report(
        NodeState::Running,
        NodeProgress {
            message: format!("recording to {where_}"),
            ..NodeProgress::default()
        },
    )?;
    while !ctx.should_stop() {
        if let Some(m) = rec.readers.recv(Duration::from_millis(100)) {
            rec.handle(ctx, m)?;
        }
        rec.bag.flush_if_due().map_err(bag_err)?;
        rec.readers.check()?;
        let messages = rec.bag.messages();
        ctx.tick(
            || NodeProgress {
                message: format!("{messages} messages"),
                ..NodeProgress::default()
            },
            Duration::from_secs(1),
        )?;
    }
    Ok(())
}

/// Stops the readers and records what they still deliver until every one has finished (or
/// [`DRAIN_LIMIT`] has passed). No subscription is added meanwhile.
fn drain(ctx: &NodeContext, rec: &mut Recorder) -> Result<(), NodeError> {
    let started = Instant::now();
    let queued = rec.readers.queued();
    tracing::info!(
        queued,
        "stopping: recording what the readers still hold, then finishing the bag"
    );
    let mut first_err = None;
    let mut readers = std::mem::replace(&mut rec.readers, Readers::stopped());
    let left = readers.drain(DRAIN_LIMIT, |m| {
        if let Err(e) = rec.handle(ctx, m) {
            first_err.get_or_insert(e);
        }
    });
    if left > 0 {
        tracing::warn!(
            "{left} reader(s) still busy after {:.1} s; finishing the bag without them",
            started.elapsed().as_secs_f64()
        );
    }
    first_err.map_or(Ok(()), Err)
}
