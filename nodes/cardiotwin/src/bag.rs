//! `cardiotwin bag`: inspect, repair and replay the bags the recorder node writes.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Context;
use cardiotwin_node_recorder::info::BagInfo;
use cardiotwin_node_recorder::replay::{ReplayOptions, replay};
use cardiotwin_node_recorder::{repair, rosbag2, scan};
use cardiotwin_runtime::{
    Bus, NodeOptions, ShutdownFlag, TransportKind, ZenohMode, open_transport,
};

#[derive(Debug, clap::Subcommand)]
pub enum BagCommand {
    /// Channels, schemas, message counts, time range and session metadata of a bag (also of
    /// an unfinished one, which it says).
    Info(InfoArgs),
    /// Rewrite an unfinished or damaged bag as a complete file, keeping every message up to
    /// the first broken record.
    Repair(RepairArgs),
    /// Publish a bag's messages back onto the bus, moved to a target session, with their
    /// recorded timing (or faster).
    Replay(ReplayArgs),
}

#[derive(Debug, clap::Args)]
pub struct InfoArgs {
    /// The bag: an .mcap file, or a rosbag2 folder holding one.
    pub file: PathBuf,
    /// Print the report as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, clap::Args)]
pub struct RepairArgs {
    /// The bag to repair: an .mcap file or a rosbag2 folder.
    pub input: PathBuf,
    /// Where to write the complete bag; default: replace the input (written beside it, then
    /// renamed). A rosbag2 folder gets its metadata.yaml rewritten too.
    pub output: Option<PathBuf>,
    /// Print the report as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// The bag: an .mcap file, or a rosbag2 folder holding one.
    pub file: PathBuf,
    /// Session to publish into (nodes only accept messages of their own session).
    #[arg(long, default_value = "local")]
    pub session: String,
    /// iceoryx2 (one host, zero-copy) or zenoh (between hosts).
    #[arg(long, default_value = "iceoryx2")]
    pub transport: TransportKind,
    /// Zenoh mode: peer, router or client.
    #[arg(long, default_value = "peer")]
    pub zenoh_mode: ZenohMode,
    /// Zenoh endpoint to listen on (repeatable).
    #[arg(long)]
    pub zenoh_listen: Vec<String>,
    /// Zenoh endpoint to connect to (repeatable).
    #[arg(long)]
    pub zenoh_connect: Vec<String>,
    /// Speed factor on the recorded timing: 1 as recorded, 2 twice as fast, 0 as fast as
    /// possible.
    #[arg(long, default_value_t = 1.0)]
    pub rate: f64,
    /// Bus topics to replay, comma-separated (e.g. anatomy,electrodes,vm); default: every
    /// recorded topic except status.
    #[arg(long, value_delimiter = ',')]
    pub topics: Vec<String>,
    /// Nodes that must report running before the first non-latched message, comma-separated
    /// (as the solver's wait_for).
    #[arg(long, value_delimiter = ',')]
    pub wait_for: Vec<String>,
    /// Seconds to keep serving latched topics after the last message.
    #[arg(long, default_value_t = 1.0)]
    pub linger_s: f64,
    /// Print the report as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

pub fn run(cmd: BagCommand) -> anyhow::Result<i32> {
    match cmd {
        BagCommand::Info(a) => info(&a),
        BagCommand::Repair(a) => repair_cmd(&a),
        BagCommand::Replay(a) => replay_cmd(&a),
    }
}

/// The MCAP file of a bag path: the file itself, or the `<name>_0.mcap` of a rosbag2 folder.
fn mcap_file(path: &Path) -> anyhow::Result<PathBuf> {
    if !path.is_dir() {
        return Ok(path.to_path_buf());
    }
    let (_, file) = rosbag2::layout(path);
    if file.exists() {
        return Ok(file);
    }
    let mut found: Vec<PathBuf> = std::fs::read_dir(path)
        .with_context(|| format!("{}: listing the bag folder", path.display()))?
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    found.sort();
    found
        .into_iter()
        .next()
        .with_context(|| format!("{}: a folder with no .mcap file in it", path.display()))
}

fn info(a: &InfoArgs) -> anyhow::Result<i32> {
    let file = mcap_file(&a.file)?;
    let s = scan(&file, &mut cardiotwin_node_recorder::read::NoVisit)?;
    let info = BagInfo::from_scan(&s);
    if a.json {
        println!("{}", serde_json::to_string_pretty(&info)?);
    } else {
        print!("{}", info.to_text());
    }
    Ok(0)
}

fn repair_cmd(a: &RepairArgs) -> anyhow::Result<i32> {
    let input = mcap_file(&a.input)?;
    let rosbag_dir = a.input.is_dir().then(|| a.input.clone());
    let output = match (&a.output, &rosbag_dir) {
        (None, _) => input.clone(),
        (Some(o), Some(_)) => {
            let (_, f) = rosbag2::layout(o);
            f
        }
        (Some(o), None) => o.clone(),
    };
    let report = repair(&input, &output)?;
    if rosbag_dir.is_some() {
        // The folder's metadata.yaml is rebuilt from what the repaired file holds.
        let s = scan(&output, &mut cardiotwin_node_recorder::read::NoVisit)?;
        let channels: Vec<_> = s
            .channels
            .values()
            .filter(|c| c.message_encoding == "cdr")
            .map(|c| cardiotwin_node_recorder::bag::ChannelStats {
                topic: c.topic.clone(),
                type_name: s.schema_of(c).map(|x| x.name.clone()).unwrap_or_default(),
                offered_qos: c
                    .metadata
                    .get("offered_qos_profiles")
                    .cloned()
                    .unwrap_or_default(),
                messages: s.counts.get(&c.id).copied().unwrap_or(0),
            })
            .collect();
        let dir = output.parent().unwrap_or(Path::new("."));
        let name = output
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        rosbag2::write_metadata(dir, &name, &channels, s.start_ns, s.end_ns)?;
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        let how = match (&report.stopped, report.was_complete) {
            (_, true) => "the bag was already complete".to_string(),
            (Some(why), false) => format!("reading stopped: {why}"),
            (None, false) => "the bag had no summary".to_string(),
        };
        println!(
            "repaired {} -> {}: recovered {} messages on {} channels, {} metadata records ({how})",
            report.input.display(),
            report.output.display(),
            report.messages_recovered,
            report.channels,
            report.metadata_records
        );
    }
    Ok(0)
}

fn replay_cmd(a: &ReplayArgs) -> anyhow::Result<i32> {
    anyhow::ensure!(
        a.rate.is_finite() && a.rate >= 0.0,
        "--rate {}: expected a number >= 0 (0: as fast as possible)",
        a.rate
    );
    anyhow::ensure!(
        a.linger_s.is_finite() && a.linger_s >= 0.0,
        "--linger-s {}: expected seconds >= 0",
        a.linger_s
    );
    let file = mcap_file(&a.file)?;
    let shutdown = ShutdownFlag::from_signals().context("installing signal handlers")?;
    let mut opts = NodeOptions::new(&a.session, a.transport);
    opts.name = Some("replay".into());
    opts.zenoh_mode = a.zenoh_mode;
    opts.zenoh_listen = a.zenoh_listen.clone();
    opts.zenoh_connect = a.zenoh_connect.clone();
    let transport = open_transport(&opts, "replay")
        .with_context(|| format!("replay: joining the {} bus", a.transport))?;
    let bus = Bus::new(transport, &a.session, "replay").context("replay: session name")?;
    let ro = ReplayOptions {
        rate: a.rate,
        topics: a.topics.clone(),
        wait_for: a.wait_for.clone(),
        linger: Duration::from_secs_f64(a.linger_s),
    };
    let report = replay(&file, &bus, &ro, &shutdown)?;
    bus.close().context("replay: closing the bus")?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        let topics: Vec<String> = report
            .per_topic
            .iter()
            .map(|(t, n)| format!("{t} {n}"))
            .collect();
        println!(
            "replayed {} messages of {} into session {} in {:.2} s ({}){}",
            report.messages,
            file.display(),
            a.session,
            report.wall_s,
            topics.join(", "),
            if report.interrupted {
                ", interrupted"
            } else {
                ""
            }
        );
    }
    Ok(if report.interrupted { 130 } else { 0 })
}
