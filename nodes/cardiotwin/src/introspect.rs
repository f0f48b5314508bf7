//! Looking inside a running twin from a terminal: `cardiotwin node list`, `cardiotwin topic
//! list`, `cardiotwin topic echo` and `cardiotwin topic hz`, on iceoryx2 and on Zenoh alike.
//!
//! Nothing here needs the nodes' cooperation beyond what every node already does: each
//! publishes NodeStatus on `status` and its parameters (latched) on `params-<node>`, and every
//! payload starts with its schema id. On iceoryx2 the service list (names
//! `cardiotwin/<session>/<topic>`) and the node list (names `<session>-<node>`, alive or
//! dead) come from iceoryx2 itself; on Zenoh what exists is what arrives under
//! `cardiotwin/**` within the window, plus what the latched topics' queryables answer.

use std::collections::{BTreeMap, BTreeSet, HashMap, VecDeque};
use std::io::Write;
use std::time::{Duration, Instant};

use anyhow::Context;
use cardiotwin_msgs::{Cdr, Header, Message, NodeStatus};
use cardiotwin_runtime::introspect::{
    Feed, IoxNode, IoxService, Origin, PortCounter, iox_nodes, iox_services, is_tool_node,
    open_feed,
};
use cardiotwin_runtime::{ShutdownFlag, TransportKind, ZenohArgs, ZenohConfig, ZenohMode};
use serde::Serialize;
use serde_json::{Value, json};

/// The Zenoh endpoint tried when none is given: where `launch_configs/distributed.toml`'s
/// anatomy node listens.
const DEFAULT_ZENOH_ENDPOINT: &str = "tcp/127.0.0.1:7447";

/// Nodes publish NodeStatus at least every 2 s while running; a node seen some other way
/// (iceoryx2 liveliness, its latched parameters) is waited for this much longer.
const STATUS_GRACE: Duration = Duration::from_millis(2500);

/// Where to look: the transport, the session and, on Zenoh, how to reach it.
#[derive(Debug, Clone, clap::Args)]
pub struct BusArgs {
    /// The session to look at (a launch file's session name unless the launcher was given
    /// another; `cardiotwin node list` shows the sessions there are). Without it: every
    /// cardiotwin session found.
    #[arg(long, value_name = "SESSION")]
    pub session: Option<String>,
    /// iceoryx2 (this host's shared memory: found through iceoryx2's service and node lists)
    /// or zenoh (the network: found through what arrives under `cardiotwin/**`).
    #[arg(long, default_value = "iceoryx2", value_name = "TRANSPORT")]
    pub transport: TransportKind,
    #[command(flatten)]
    pub zenoh_args: ZenohArgs,
}

impl BusArgs {
    fn where_(&self) -> String {
        match &self.session {
            Some(s) => format!("{} (session {s})", self.transport),
            None => format!("{} (any session)", self.transport),
        }
    }

    /// A client of the node it connects to, by default the distributed launch's anatomy node.
    fn zenoh(&self) -> ZenohConfig {
        let mut config = self.zenoh_args.config(ZenohMode::Client);
        if config.connect.is_empty() && config.config_file.is_none() {
            config.connect = vec![DEFAULT_ZENOH_ENDPOINT.to_string()];
        }
        config
    }

    fn check(&self) -> anyhow::Result<()> {
        if let Some(s) = &self.session {
            cardiotwin_runtime::bus::check_name(s).context("--session")?;
        }
        if self.transport == TransportKind::Inproc {
            anyhow::bail!(
                "--transport inproc lives inside one process and cannot be looked into from \
                 another: use iceoryx2 or zenoh"
            );
        }
        Ok(())
    }
}

/// `cardiotwin node list`.
#[derive(Debug, clap::Subcommand)]
pub enum NodeCommand {
    /// List the nodes on the bus: session, name, kind, host, pid, state, progress, when each
    /// was last heard from and (iceoryx2) whether its process is alive.
    ///
    /// Listens to every node's NodeStatus (published at each state change and every 0.5-2 s
    /// while running) for --wait-s; a node known otherwise (iceoryx2 liveliness, its latched
    /// parameters) but not yet heard from is waited for up to 2.5 s longer.
    ///
    /// Examples:
    ///   cardiotwin node list
    ///   cardiotwin node list --session demo --json
    ///   cardiotwin node list --transport zenoh --zenoh-connect tcp/127.0.0.1:7447
    #[command(verbatim_doc_comment)]
    List(NodeListArgs),
}

#[derive(Debug, clap::Args)]
pub struct NodeListArgs {
    #[command(flatten)]
    pub bus: BusArgs,
    /// Every session found (the default when --session is not given).
    #[arg(long, conflicts_with = "session")]
    pub all: bool,
    /// How long to listen for NodeStatus, seconds.
    #[arg(long, default_value_t = 1.5, value_name = "S")]
    pub wait_s: f64,
    /// Print a JSON object (`transport`, `sessions`, `nodes`) on stdout.
    #[arg(long)]
    pub json: bool,
}

/// `cardiotwin topic list|echo|hz`.
#[derive(Debug, clap::Subcommand)]
pub enum TopicCommand {
    /// List the topics with their schema, publishers and last message.
    ///
    /// iceoryx2: the services named cardiotwin/<session>/<topic>, with publisher and
    /// subscriber counts, and the schema and age of what arrives within --wait-s (a latched
    /// topic's last message arrives at once). Zenoh: what arrives under cardiotwin/** within
    /// --wait-s, plus what the latched topics' queryables answer.
    ///
    /// Examples:
    ///   cardiotwin topic list
    ///   cardiotwin topic list --session demo --json
    #[command(verbatim_doc_comment)]
    List(TopicListArgs),
    /// Print the messages of a topic, decoded: a readable summary, or JSON lines with --json.
    ///
    /// Arrays of more than 16 elements are summarised as {"len", "min", "max", "first"}
    /// unless --full. VmFrames are read in place (in shared memory on iceoryx2). Payloads
    /// that do not decode are reported on stderr and skipped. Exits 0 after --count messages
    /// (or at Ctrl-C), 1 when nothing arrived within --timeout-s.
    ///
    /// Examples:
    ///   cardiotwin topic echo anatomy --count 1
    ///   cardiotwin topic echo status --json | jq .state
    ///   cardiotwin topic echo diagnosis --transport zenoh --json --count 43
    #[command(verbatim_doc_comment)]
    Echo(EchoArgs),
    /// Measure a topic's rate: messages and bytes per second over a sliding window, printed
    /// every second.
    ///
    /// Stops after --count messages, after --duration-s, or at Ctrl-C; --json prints a final
    /// summary on stdout (the per-second lines then go to stderr). Exits 1 when nothing
    /// arrived within --timeout-s.
    ///
    /// Examples:
    ///   cardiotwin topic hz vm
    ///   cardiotwin topic hz status --duration-s 5 --json
    #[command(verbatim_doc_comment)]
    Hz(HzArgs),
}

#[derive(Debug, clap::Args)]
pub struct TopicListArgs {
    #[command(flatten)]
    pub bus: BusArgs,
    /// How long to listen, seconds.
    #[arg(long, default_value_t = 1.5, value_name = "S")]
    pub wait_s: f64,
    /// Print a JSON object (`transport`, `topics`) on stdout.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, clap::Args)]
pub struct EchoArgs {
    /// The topic: anatomy, electrodes, vm, activation, ecg, diagnosis, status, params-<node>,
    /// param_change, param_ack, sweep (`cardiotwin topic list` shows what is there).
    pub topic: String,
    #[command(flatten)]
    pub bus: BusArgs,
    /// One JSON object per line (the message with its header) instead of a summary.
    #[arg(long)]
    pub json: bool,
    /// Print arrays in full instead of summarising those of more than 16 elements.
    #[arg(long)]
    pub full: bool,
    /// Exit 0 after this many messages.
    #[arg(long, value_name = "N")]
    pub count: Option<u64>,
    /// Give up (exit 1) when no message arrived within this many seconds.
    #[arg(long, default_value_t = 10.0, value_name = "S")]
    pub timeout_s: f64,
}

#[derive(Debug, clap::Args)]
pub struct HzArgs {
    /// The topic to measure (`cardiotwin topic list` shows what is there).
    pub topic: String,
    #[command(flatten)]
    pub bus: BusArgs,
    /// The sliding window the printed rates are computed over, seconds.
    #[arg(long, default_value_t = 5.0, value_name = "S")]
    pub window_s: f64,
    /// Stop after this many messages.
    #[arg(long, value_name = "N")]
    pub count: Option<u64>,
    /// Stop after this many seconds.
    #[arg(long, value_name = "S")]
    pub duration_s: Option<f64>,
    /// Give up (exit 1) when no message arrived within this many seconds.
    #[arg(long, default_value_t = 10.0, value_name = "S")]
    pub timeout_s: f64,
    /// Print a final JSON summary on stdout.
    #[arg(long)]
    pub json: bool,
}

fn seconds(what: &str, s: f64) -> anyhow::Result<Duration> {
    Duration::try_from_secs_f64(s)
        .map_err(|_| anyhow::anyhow!("{what} {s}: expected a non-negative number of seconds"))
}

/// Writes one line on stdout; `false` once stdout is closed (`| head`), so callers stop.
fn out(line: &str) -> bool {
    let mut o = std::io::stdout().lock();
    writeln!(o, "{line}").and_then(|()| o.flush()).is_ok()
}

// ---------------------------------------------------------------------------------------
// What a payload says.

/// The header of any cardiotwin payload (its first field).
fn header_of(bytes: &[u8]) -> Result<Header, cardiotwin_msgs::DecodeError> {
    let mut r = cardiotwin_msgs::cdr::CdrReader::new(bytes)?;
    Header::read_cdr(&mut r)
}

fn age_s(wall_time_ns: i64) -> f64 {
    let now = cardiotwin_runtime::bus::wall_time_ns();
    (now.saturating_sub(wall_time_ns) as f64 / 1e9).max(0.0)
}

/// The readable form of a decoded message: one line of header, then a line per field.
fn render(topic: &str, session: &str, index: u64, bytes: usize, msg: &Value) -> String {
    let mut s = String::new();
    let h = &msg["header"];
    s.push_str(&format!(
        "--- {topic} #{index} (session {session}) {} seq {} sim {} ms from {} ({} bytes, sent {:.1} s ago)\n",
        h["schema"].as_str().unwrap_or("?"),
        h["sequence"],
        h["sim_time_ms"],
        h["source_node"].as_str().unwrap_or("?"),
        bytes,
        h["wall_time_ns"].as_i64().map(age_s).unwrap_or(f64::NAN),
    ));
    if let Value::Object(o) = msg {
        for (k, v) in o {
            if k != "header" {
                s.push_str(&format!("  {k}: {v}\n"));
            }
        }
    }
    s.pop();
    s
}

// ---------------------------------------------------------------------------------------
// node list

#[derive(Debug, Clone, Default, Serialize)]
struct NodeRow {
    session: String,
    name: String,
    kind: Option<String>,
    host: Option<String>,
    pid: Option<u32>,
    state: Option<String>,
    progress: Option<f64>,
    beats_done: Option<u32>,
    sim_time_ms: Option<f64>,
    message: Option<String>,
    /// Seconds since this node's last NodeStatus arrived.
    last_seen_s: Option<f64>,
    /// iceoryx2's verdict on the node's process: alive, dead, inaccessible; null on Zenoh.
    liveliness: Option<String>,
    #[serde(skip)]
    seen_at: Option<Instant>,
}

/// Finds which session an iceoryx2 node name `<session>-<node>` belongs to.
fn split_iox_name<'a>(name: &'a str, sessions: &BTreeSet<String>) -> Option<(String, &'a str)> {
    sessions
        .iter()
        .filter_map(|s| {
            name.strip_prefix(s.as_str())
                .and_then(|r| r.strip_prefix('-'))
                .filter(|n| !n.is_empty())
                .map(|n| (s.clone(), n))
        })
        .max_by_key(|(s, _)| s.len())
}

/// Adds a row for every iceoryx2 node attached to a cardiotwin service, with its liveliness.
fn note_iox_nodes(
    services: &[IoxService],
    nodes: &HashMap<String, IoxNode>,
    sessions: &mut BTreeSet<String>,
    rows: &mut BTreeMap<(String, String), NodeRow>,
) {
    for s in services {
        sessions.insert(s.session.clone());
    }
    for s in services {
        for id in &s.node_ids {
            let Some(n) = nodes.get(id) else {
                continue;
            };
            let name = match split_iox_name(&n.name, sessions) {
                Some((sess, node)) if sess == s.session => node.to_string(),
                Some(_) => continue,
                None if n.name.is_empty() => format!("iceoryx2-node-{}", n.id),
                None => n.name.clone(),
            };
            let row = rows
                .entry((s.session.clone(), name.clone()))
                .or_insert_with(|| NodeRow {
                    session: s.session.clone(),
                    name,
                    ..NodeRow::default()
                });
            row.liveliness = Some(n.liveliness.to_string());
            row.pid = row.pid.or(n.pid);
        }
    }
}

pub fn node_command(cmd: &NodeCommand) -> anyhow::Result<i32> {
    match cmd {
        NodeCommand::List(a) => node_list(a),
    }
}

fn node_list(args: &NodeListArgs) -> anyhow::Result<i32> {
    args.bus.check()?;
    let window = seconds("--wait-s", args.wait_s)?;
    let mut rows: BTreeMap<(String, String), NodeRow> = BTreeMap::new();
    let mut sessions: BTreeSet<String> = BTreeSet::new();
    let session = args.bus.session.as_deref();
    let started = Instant::now();
    // iceoryx2: liveliness first, before this tool's node removes what dead ones left.
    let mut iox_nodes_by_id: HashMap<String, IoxNode> = HashMap::new();
    let mut before: Vec<IoxService> = Vec::new();
    if args.bus.transport == TransportKind::Iceoryx2 {
        for n in iox_nodes()? {
            if n.pid != Some(std::process::id()) && !is_tool_node(&n.name) {
                iox_nodes_by_id.insert(n.id.clone(), n);
            }
        }
        before = iox_services(session)?;
    }
    let mut feed =
        match open_feed(args.bus.transport, &args.bus.zenoh()).map_err(anyhow::Error::from) {
            Ok(f) => f,
            Err(e) if args.bus.transport == TransportKind::Zenoh => {
                return print_nodes(args, &sessions, &rows, window, Some(format!("{e:#}")));
            }
            Err(e) => return Err(e),
        };
    note_iox_nodes(&before, &iox_nodes_by_id, &mut sessions, &mut rows);
    if let Feed::Zenoh(z) = &mut feed {
        z.follow(args.bus.session.as_deref(), "status", false)?;
        z.follow(args.bus.session.as_deref(), "params-$*", true)?;
    }
    let mut last_refresh: Option<Instant> = None;
    loop {
        // iceoryx2: (re)discover sessions and their nodes; follow status and params.
        if let Feed::Iox(iox) = &mut feed
            && last_refresh.is_none_or(|t| t.elapsed() > Duration::from_millis(250))
        {
            last_refresh = Some(Instant::now());
            for n in iox_nodes()? {
                if n.pid != Some(std::process::id()) && !is_tool_node(&n.name) {
                    iox_nodes_by_id.entry(n.id.clone()).or_insert(n);
                }
            }
            let services = iox_services(session)?;
            note_iox_nodes(&services, &iox_nodes_by_id, &mut sessions, &mut rows);
            for s in &services {
                if (s.topic == "status" || s.topic.starts_with("params-"))
                    && let Err(e) = iox.follow(s)
                {
                    tracing::warn!("{e:#}");
                }
            }
        }
        let waited = started.elapsed();
        let silent = rows
            .values()
            .any(|r| r.seen_at.is_none() && r.liveliness.as_deref() != Some("dead"));
        if waited >= window && (!silent || waited >= window + STATUS_GRACE) {
            break;
        }
        let left = if waited < window {
            window - waited
        } else {
            window + STATUS_GRACE - waited
        };
        let mut on = |o: Origin<'_>, bytes: &[u8]| {
            sessions.insert(o.session.to_string());
            if o.topic == "status" {
                match NodeStatus::decode(bytes) {
                    Ok(st) => {
                        let row = rows
                            .entry((o.session.to_string(), st.node.clone()))
                            .or_insert_with(|| NodeRow {
                                session: o.session.to_string(),
                                name: st.node.clone(),
                                ..NodeRow::default()
                            });
                        row.kind = Some(st.kind);
                        row.host = Some(st.host);
                        row.pid = Some(st.pid);
                        row.state = Some(st.state);
                        row.progress = st.progress.is_finite().then_some(st.progress);
                        row.beats_done = Some(st.beats_done);
                        row.sim_time_ms = Some(st.sim_time_ms);
                        row.message = Some(st.message);
                        row.seen_at = Some(Instant::now());
                    }
                    Err(e) => eprintln!(
                        "cardiotwin: cardiotwin/{}/status: skipped a payload of {} bytes: {e}",
                        o.session,
                        bytes.len()
                    ),
                }
            } else if let Some(node) = o.topic.strip_prefix("params-") {
                rows.entry((o.session.to_string(), node.to_string()))
                    .or_insert_with(|| NodeRow {
                        session: o.session.to_string(),
                        name: node.to_string(),
                        ..NodeRow::default()
                    });
            }
        };
        feed.recv(left.min(Duration::from_millis(250)), &mut on)?;
    }
    let now = Instant::now();
    for r in rows.values_mut() {
        r.last_seen_s = r.seen_at.map(|t| now.duration_since(t).as_secs_f64());
    }
    feed.close();
    print_nodes(args, &sessions, &rows, window, None)
}

fn print_nodes(
    args: &NodeListArgs,
    sessions: &BTreeSet<String>,
    rows: &BTreeMap<(String, String), NodeRow>,
    window: Duration,
    unreachable: Option<String>,
) -> anyhow::Result<i32> {
    let transport = args.bus.transport.to_string();
    if rows.is_empty() {
        match unreachable {
            Some(e) => eprintln!("no cardiotwin nodes found on {}: {e}", args.bus.where_()),
            None => eprintln!(
                "no cardiotwin nodes found on {} within {} s",
                args.bus.where_(),
                window.as_secs_f64()
            ),
        }
    }
    if args.json {
        let nodes: Vec<&NodeRow> = rows.values().collect();
        let v = json!({
            "transport": transport,
            "window_s": window.as_secs_f64(),
            "sessions": sessions,
            "nodes": nodes,
        });
        out(&serde_json::to_string_pretty(&v)?);
        return Ok(0);
    }
    if rows.is_empty() {
        return Ok(0);
    }
    let opt = |v: &Option<String>| v.clone().unwrap_or_else(|| "-".into());
    let mut table = vec![
        [
            "SESSION",
            "NODE",
            "KIND",
            "HOST",
            "PID",
            "STATE",
            "PROGRESS",
            "LAST SEEN",
            "ALIVE",
        ]
        .map(String::from),
    ];
    for r in rows.values() {
        table.push([
            r.session.clone(),
            r.name.clone(),
            opt(&r.kind),
            opt(&r.host),
            r.pid.map_or("-".into(), |p| p.to_string()),
            opt(&r.state),
            r.progress
                .map_or("-".into(), |p| format!("{:.0}%", 100.0 * p)),
            r.last_seen_s
                .map_or("never".into(), |s| format!("{s:.1} s ago")),
            opt(&r.liveliness),
        ]);
    }
    print_table(&table);
    Ok(0)
}

fn print_table<const N: usize>(rows: &[[String; N]]) {
    let mut widths = [0usize; N];
    for r in rows {
        for (w, c) in widths.iter_mut().zip(r) {
            *w = (*w).max(c.chars().count());
        }
    }
    for r in rows {
        let line: Vec<String> = r
            .iter()
            .zip(widths)
            .map(|(c, w)| format!("{c:<w$}"))
            .collect();
        if !out(line.join("  ").trim_end()) {
            return;
        }
    }
}

// ---------------------------------------------------------------------------------------
// topic list

#[derive(Debug, Clone, Default, Serialize)]
struct TopicRow {
    session: String,
    topic: String,
    /// From the first payload seen; null when none arrived in the window.
    schema: Option<String>,
    latched: Option<bool>,
    /// iceoryx2: publishers and subscribers attached to the service; null on Zenoh.
    publishers: Option<usize>,
    subscribers: Option<usize>,
    /// The nodes whose messages arrived (header.source_node).
    sources: BTreeSet<String>,
    messages: u64,
    rate_hz: f64,
    last_size_bytes: Option<usize>,
    /// Seconds since the last message seen was published (its header's wall time).
    last_message_age_s: Option<f64>,
    error: Option<String>,
    #[serde(skip)]
    last_wall_ns: Option<i64>,
}

pub fn topic_command(cmd: &TopicCommand) -> anyhow::Result<i32> {
    match cmd {
        TopicCommand::List(a) => topic_list(a),
        TopicCommand::Echo(a) => echo(a),
        TopicCommand::Hz(a) => hz(a),
    }
}

fn topic_list(args: &TopicListArgs) -> anyhow::Result<i32> {
    args.bus.check()?;
    let window = seconds("--wait-s", args.wait_s)?;
    let session = args.bus.session.as_deref();
    let mut rows: BTreeMap<(String, String), TopicRow> = BTreeMap::new();
    let started = Instant::now();
    let mut feed =
        match open_feed(args.bus.transport, &args.bus.zenoh()).map_err(anyhow::Error::from) {
            Ok(f) => f,
            Err(e) if args.bus.transport == TransportKind::Zenoh => {
                return print_topics(args, &rows, window, Some(format!("{e:#}")));
            }
            Err(e) => return Err(e),
        };
    let counter = match &feed {
        Feed::Iox(_) => Some(PortCounter::new()?),
        Feed::Zenoh(_) => None,
    };
    if let Feed::Zenoh(z) = &mut feed {
        z.follow(args.bus.session.as_deref(), "*", true)?;
    }
    let mut last_refresh: Option<Instant> = None;
    while started.elapsed() < window {
        if let (Feed::Iox(iox), Some(node)) = (&mut feed, &counter)
            && last_refresh.is_none_or(|t| t.elapsed() > Duration::from_millis(250))
        {
            last_refresh = Some(Instant::now());
            for s in iox_services(session)? {
                if iox.follows(&s.session, &s.topic) {
                    continue;
                }
                let key = format!("cardiotwin/{}/{}", s.session, s.topic);
                let row = rows
                    .entry((s.session.clone(), s.topic.clone()))
                    .or_insert_with(|| TopicRow {
                        session: s.session.clone(),
                        topic: s.topic.clone(),
                        latched: Some(s.qos.latched),
                        ..TopicRow::default()
                    });
                // Counted before this tool subscribes, so its own subscriber is not counted.
                match node.counts(&key) {
                    Ok((p, sub)) => {
                        row.publishers = Some(p);
                        row.subscribers = Some(sub);
                    }
                    Err(e) => row.error = Some(format!("{e:#}")),
                }
                if let Err(e) = iox.follow(&s) {
                    row.error = Some(format!("{e:#}"));
                }
            }
        }
        let left = window.saturating_sub(started.elapsed());
        let mut on = |o: Origin<'_>, bytes: &[u8]| {
            let row = rows
                .entry((o.session.to_string(), o.topic.to_string()))
                .or_insert_with(|| TopicRow {
                    session: o.session.to_string(),
                    topic: o.topic.to_string(),
                    ..TopicRow::default()
                });
            row.messages += 1;
            row.last_size_bytes = Some(bytes.len());
            if o.replayed {
                row.latched = Some(true);
            }
            match header_of(bytes) {
                Ok(h) => {
                    row.schema.get_or_insert(h.schema);
                    row.sources.insert(h.source_node);
                    row.last_wall_ns = Some(h.wall_time_ns);
                }
                Err(e) => row.error = Some(format!("undecodable payload: {e}")),
            }
        };
        feed.recv(left.min(Duration::from_millis(250)), &mut on)?;
    }
    if let Feed::Iox(iox) = &mut feed {
        // Lossless publishers wait for every subscriber: stop reading and leave at once.
        iox.unfollow_all();
    }
    let elapsed = started.elapsed().as_secs_f64();
    for r in rows.values_mut() {
        r.last_message_age_s = r.last_wall_ns.map(age_s);
        r.rate_hz = if r.latched == Some(true) || elapsed <= 0.0 {
            0.0
        } else {
            r.messages as f64 / elapsed
        };
        if r.latched.is_none() {
            r.latched = Some(false);
        }
    }
    feed.close();
    print_topics(args, &rows, window, None)
}

fn print_topics(
    args: &TopicListArgs,
    rows: &BTreeMap<(String, String), TopicRow>,
    window: Duration,
    unreachable: Option<String>,
) -> anyhow::Result<i32> {
    if rows.is_empty() {
        match unreachable {
            Some(e) => eprintln!("no cardiotwin topics found on {}: {e}", args.bus.where_()),
            None => eprintln!(
                "no cardiotwin topics found on {} within {} s",
                args.bus.where_(),
                window.as_secs_f64()
            ),
        }
    }
    if args.json {
        let topics: Vec<&TopicRow> = rows.values().collect();
        let v = json!({
            "transport": args.bus.transport.to_string(),
            "window_s": window.as_secs_f64(),
            "topics": topics,
        });
        out(&serde_json::to_string_pretty(&v)?);
        return Ok(0);
    }
    if rows.is_empty() {
        return Ok(0);
    }
    let mut table = vec![
        [
            "SESSION",
            "TOPIC",
            "SCHEMA",
            "PUB/SUB",
            "RATE",
            "LAST MESSAGE",
            "SIZE",
        ]
        .map(String::from),
    ];
    for r in rows.values() {
        let rate = if r.latched == Some(true) {
            "latched".to_string()
        } else {
            format!("{:.1} Hz", r.rate_hz)
        };
        table.push([
            r.session.clone(),
            r.topic.clone(),
            r.schema
                .clone()
                .map(|s| s.trim_start_matches("cardiotwin_msgs/msg/").to_string())
                .or_else(|| r.error.clone())
                .unwrap_or_else(|| "(nothing in the window)".into()),
            match (r.publishers, r.subscribers) {
                (Some(p), Some(s)) => format!("{p}/{s}"),
                _ => "-".into(),
            },
            rate,
            r.last_message_age_s
                .map_or("-".into(), |a| format!("{a:.1} s ago")),
            r.last_size_bytes.map_or("-".into(), human_bytes),
        ]);
    }
    print_table(&table);
    Ok(0)
}

fn human_bytes(b: usize) -> String {
    let b = b as f64;
    if b >= 1e6 {
        format!("{:.1} MB", b / 1e6)
    } else if b >= 1e3 {
        format!("{:.1} kB", b / 1e3)
    } else {
        format!("{b} B")
    }
}

// ---------------------------------------------------------------------------------------
// topic echo and hz: follow one topic.

/// Follows `topic` in the session asked for (or every session that has it), waiting up to
/// `timeout` for it to appear on iceoryx2. `Ok(None)`: it never appeared (already said).
fn follow_topic(args: &BusArgs, topic: &str, timeout: Duration) -> anyhow::Result<Option<Feed>> {
    args.check()?;
    cardiotwin_runtime::bus::check_name(topic).context("topic")?;
    let mut feed = match open_feed(args.transport, &args.zenoh()).map_err(anyhow::Error::from) {
        Ok(f) => f,
        Err(e) => {
            eprintln!(
                "cardiotwin: topic {topic:?}: nothing to follow on {}: {e:#}",
                args.where_()
            );
            return Ok(None);
        }
    };
    match &mut feed {
        Feed::Zenoh(z) => {
            z.follow(args.session.as_deref(), topic, true)?;
        }
        Feed::Iox(iox) => {
            let started = Instant::now();
            loop {
                let services = iox_services(args.session.as_deref())?;
                let matching: Vec<&IoxService> =
                    services.iter().filter(|s| s.topic == topic).collect();
                if !matching.is_empty() {
                    for s in matching {
                        iox.follow(s)?;
                    }
                    break;
                }
                if started.elapsed() >= timeout {
                    let mut there: Vec<String> = services
                        .iter()
                        .map(|s| s.topic.clone())
                        .collect::<BTreeSet<_>>()
                        .into_iter()
                        .collect();
                    if there.is_empty() {
                        there.push("none".into());
                    }
                    eprintln!(
                        "cardiotwin: no topic {topic:?} on {} within {} s (topics there: {})",
                        args.where_(),
                        timeout.as_secs_f64(),
                        there.join(", ")
                    );
                    return Ok(None);
                }
                std::thread::sleep(Duration::from_millis(100));
            }
        }
    }
    Ok(Some(feed))
}

fn never_arrived(args: &BusArgs, topic: &str, timeout: Duration) {
    let hint = match args.transport {
        TransportKind::Zenoh => format!(
            " (nothing published on cardiotwin/{}/{topic} reached {}; `cardiotwin topic \
             list --transport zenoh` shows what flows)",
            args.session.as_deref().unwrap_or("*"),
            args.zenoh().connect.join(", ")
        ),
        _ => " (the topic exists but nothing was published on it)".into(),
    };
    eprintln!(
        "cardiotwin: topic {topic:?} produced no message on {} within {} s{hint}",
        args.where_(),
        timeout.as_secs_f64()
    );
}

fn echo(args: &EchoArgs) -> anyhow::Result<i32> {
    let timeout = seconds("--timeout-s", args.timeout_s)?;
    let shutdown = ShutdownFlag::from_signals().context("installing signal handlers")?;
    let started = Instant::now();
    let Some(mut feed) = follow_topic(&args.bus, &args.topic, timeout)? else {
        return Ok(1);
    };
    let mut printed = 0u64;
    let mut skipped = 0u64;
    let mut closed = false;
    let code = loop {
        if args.count.is_some_and(|n| printed >= n) || closed {
            break 0;
        }
        if shutdown.is_raised() {
            break 0;
        }
        if printed == 0 && started.elapsed() >= timeout {
            never_arrived(&args.bus, &args.topic, timeout);
            break 1;
        }
        let mut on = |o: Origin<'_>, bytes: &[u8]| match cardiotwin_msgs::json::payload_json(
            bytes, args.full,
        ) {
            Ok(v) => {
                printed += 1;
                let line = if args.json {
                    serde_json::to_string(&v).unwrap_or_default()
                } else {
                    render(o.topic, o.session, printed, bytes.len(), &v)
                };
                closed = !out(&line);
            }
            Err(e) => {
                skipped += 1;
                eprintln!(
                    "cardiotwin: cardiotwin/{}/{}: skipped a payload of {} bytes: {e}",
                    o.session,
                    o.topic,
                    bytes.len()
                );
            }
        };
        feed.recv(Duration::from_millis(200), &mut on)?;
    };
    if skipped > 0 {
        eprintln!("cardiotwin: {skipped} undecodable payloads skipped");
    }
    feed.close();
    Ok(code)
}

#[derive(Debug, Serialize)]
struct HzSummary {
    topic: String,
    transport: String,
    sessions: BTreeSet<String>,
    messages: u64,
    bytes: u64,
    duration_s: f64,
    rate_hz: f64,
    bytes_per_s: f64,
    window_s: f64,
    window_rate_hz: f64,
    window_bytes_per_s: f64,
    min_gap_ms: Option<f64>,
    max_gap_ms: Option<f64>,
    mean_size_bytes: Option<f64>,
}

fn hz(args: &HzArgs) -> anyhow::Result<i32> {
    let timeout = seconds("--timeout-s", args.timeout_s)?;
    let window = seconds("--window-s", args.window_s)?.max(Duration::from_millis(100));
    let duration = args
        .duration_s
        .map(|d| seconds("--duration-s", d))
        .transpose()?;
    let shutdown = ShutdownFlag::from_signals().context("installing signal handlers")?;
    let Some(mut feed) = follow_topic(&args.bus, &args.topic, timeout)? else {
        return Ok(1);
    };
    let started = Instant::now();
    let mut recent: VecDeque<(Instant, usize)> = VecDeque::new();
    let mut sessions = BTreeSet::new();
    let (mut messages, mut bytes) = (0u64, 0u64);
    let (mut min_gap, mut max_gap): (Option<f64>, Option<f64>) = (None, None);
    let mut last_at: Option<Instant> = None;
    let mut last_print = Instant::now();
    let window_rates = |recent: &VecDeque<(Instant, usize)>, now: Instant| {
        let span = now.duration_since(started).min(window).as_secs_f64();
        let n = recent.len() as f64;
        let b: usize = recent.iter().map(|&(_, b)| b).sum();
        if span > 0.0 {
            (n / span, b as f64 / span)
        } else {
            (0.0, 0.0)
        }
    };
    let code = loop {
        let now = Instant::now();
        if args.count.is_some_and(|n| messages >= n)
            || duration.is_some_and(|d| now.duration_since(started) >= d)
            || shutdown.is_raised()
        {
            break if messages == 0 && !shutdown.is_raised() {
                never_arrived(&args.bus, &args.topic, now.duration_since(started));
                1
            } else {
                0
            };
        }
        if messages == 0 && now.duration_since(started) >= timeout {
            never_arrived(&args.bus, &args.topic, timeout);
            break 1;
        }
        let mut on = |o: Origin<'_>, b: &[u8]| {
            let t = Instant::now();
            sessions.insert(o.session.to_string());
            if let Some(l) = last_at {
                let gap = t.duration_since(l).as_secs_f64() * 1e3;
                min_gap = Some(min_gap.map_or(gap, |m: f64| m.min(gap)));
                max_gap = Some(max_gap.map_or(gap, |m: f64| m.max(gap)));
            }
            last_at = Some(t);
            messages += 1;
            bytes += b.len() as u64;
            recent.push_back((t, b.len()));
        };
        let mut wait = Duration::from_millis(100);
        if let Some(d) = duration {
            wait = wait.min(d.saturating_sub(now.duration_since(started)));
        }
        feed.recv(wait, &mut on)?;
        let now = Instant::now();
        while recent
            .front()
            .is_some_and(|&(t, _)| now.duration_since(t) > window)
        {
            recent.pop_front();
        }
        if last_print.elapsed() >= Duration::from_secs(1) {
            last_print = Instant::now();
            let (r, bps) = window_rates(&recent, now);
            let line = format!(
                "{}: {r:.2} msg/s  {}/s  ({} in the last {:.1} s, {messages} in all)",
                args.topic,
                human_bytes(bps as usize),
                recent.len(),
                now.duration_since(started).min(window).as_secs_f64()
            );
            if args.json {
                eprintln!("{line}");
            } else if !out(&line) {
                break 0;
            }
        }
    };
    feed.close();
    if code != 0 {
        return Ok(code);
    }
    let now = Instant::now();
    let elapsed = now.duration_since(started).as_secs_f64();
    let (wr, wb) = window_rates(&recent, now);
    let summary = HzSummary {
        topic: args.topic.clone(),
        transport: args.bus.transport.to_string(),
        sessions,
        messages,
        bytes,
        duration_s: elapsed,
        rate_hz: if elapsed > 0.0 {
            messages as f64 / elapsed
        } else {
            0.0
        },
        bytes_per_s: if elapsed > 0.0 {
            bytes as f64 / elapsed
        } else {
            0.0
        },
        window_s: window.as_secs_f64(),
        window_rate_hz: wr,
        window_bytes_per_s: wb,
        min_gap_ms: min_gap,
        max_gap_ms: max_gap,
        mean_size_bytes: (messages > 0).then(|| bytes as f64 / messages as f64),
    };
    if args.json {
        out(&serde_json::to_string_pretty(&summary)?);
    } else {
        out(&format!(
            "{}: {} messages in {:.1} s: {:.2} msg/s, {}/s",
            summary.topic,
            summary.messages,
            summary.duration_s,
            summary.rate_hz,
            human_bytes(summary.bytes_per_s as usize)
        ));
    }
    Ok(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iceoryx_node_names_split_at_the_longest_session() {
        let sessions: BTreeSet<String> = ["a".to_string(), "a-b".to_string()].into();
        assert_eq!(
            split_iox_name("a-b-solver", &sessions),
            Some(("a-b".to_string(), "solver"))
        );
        assert_eq!(split_iox_name("zzz", &sessions), None);
        assert_eq!(
            cardiotwin_runtime::introspect::split_key("cardiotwin/s1/vm"),
            Some(("s1", "vm"))
        );
        assert_eq!(
            cardiotwin_runtime::introspect::split_key("other/s1/vm"),
            None
        );
    }
}
