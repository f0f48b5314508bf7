//! `cardiotwin bag`: inspect, repair and replay the bags the recorder node writes.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Context;
use cardiotwin_node_recorder::export::{ExportTable, export_csv};
use cardiotwin_node_recorder::info::BagInfo;
use cardiotwin_node_recorder::jobs::SweepJobs;
use cardiotwin_node_recorder::replay::{ReplayOptions, replay};
use cardiotwin_node_recorder::{repair, rosbag2, scan};
use cardiotwin_runtime::{
    Bus, NodeOptions, ShutdownFlag, TransportKind, ZenohArgs, open_transport,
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
    /// ECGs and biomarkers to CSV: `--topic ecg` writes one electrode set's twelve leads
    /// (`t_ms,I,...,V6,job`, the format `cardiotwin delineate --signal simulated --csv` reads),
    /// `--topic diagnosis` every set's per-lead measurements and decisions; each row names the
    /// sweep job it belongs to, and `--job` keeps one.
    Export(ExportArgs),
}

#[derive(Debug, clap::Args)]
pub struct ExportArgs {
    /// The bag: an .mcap file, or a rosbag2 folder holding one.
    pub file: PathBuf,
    /// ecg or diagnosis.
    #[arg(long)]
    pub topic: String,
    /// Electrode set id, for --topic ecg (0 is the baseline placement).
    #[arg(long, default_value_t = 0)]
    pub set: u32,
    /// Only this sweep job's messages (`bag info` lists the jobs); every row names its job
    /// either way (or the session, in a bag that is no sweep).
    #[arg(long)]
    pub job: Option<String>,
    /// The CSV file to write.
    #[arg(long)]
    pub csv: PathBuf,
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
    #[command(flatten)]
    pub zenoh_args: ZenohArgs,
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
    /// Replay again from the start until interrupted (Ctrl-C).
    #[arg(long = "loop")]
    pub repeat: bool,
    /// Print the report as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

pub fn run(cmd: BagCommand) -> anyhow::Result<i32> {
    match cmd {
        BagCommand::Info(a) => info(&a),
        BagCommand::Repair(a) => repair_cmd(&a),
        BagCommand::Replay(a) => replay_cmd(&a),
        BagCommand::Export(a) => export(&a),
    }
}

/// The MCAP file of a bag path: the file itself, or the `<name>_0.mcap` of a rosbag2 folder.
pub(crate) fn mcap_file(path: &Path) -> anyhow::Result<PathBuf> {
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
    let mut jobs = SweepJobs::default();
    let s = scan(&file, &mut jobs)?;
    let info = BagInfo::from_scan(&s);
    if a.json {
        let mut v = serde_json::to_value(&info)?;
        if let Some(o) = v.as_object_mut() {
            o.insert("jobs".into(), serde_json::to_value(&jobs.jobs)?);
        }
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        print!("{}", info.to_text());
        if !jobs.jobs.is_empty() {
            println!("sweep jobs: {}", jobs.by_id().len());
            for w in &jobs.jobs {
                let took = w
                    .reported_ns
                    .map(|r| format!("{:.1} s", r.saturating_sub(w.assigned_ns) as f64 / 1e9))
                    .unwrap_or_default();
                println!(
                    "  {:<40} {:<12} {:<10} {took}",
                    w.job_id, w.worker, w.outcome
                );
            }
        }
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
    opts.zenoh_args = a.zenoh_args.clone();
    let transport = open_transport(&opts, "replay")
        .with_context(|| format!("replay: joining the {} bus", a.transport))?;
    let bus = Bus::new(transport, &a.session, "replay").context("replay: session name")?;
    let ro = ReplayOptions {
        rate: a.rate,
        topics: a.topics.clone(),
        wait_for: a.wait_for.clone(),
        linger: Duration::from_secs_f64(a.linger_s),
    };
    let mut report = replay(&file, &bus, &ro, &shutdown)?;
    let mut rounds = 1u64;
    while a.repeat && !report.interrupted && !shutdown.is_raised() {
        report = replay(&file, &bus, &ro, &shutdown)?;
        rounds += 1;
    }
    if rounds > 1 {
        eprintln!("replayed {} {rounds} times", file.display());
    }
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

fn export(a: &ExportArgs) -> anyhow::Result<i32> {
    let file = mcap_file(&a.file)?;
    let table = match a.topic.as_str() {
        "ecg" => ExportTable::Ecg { set_id: a.set },
        "diagnosis" => ExportTable::Diagnosis,
        other => anyhow::bail!("--topic {other}: expected ecg or diagnosis"),
    };
    let t = export_csv(&file, table, a.job.as_deref())?;
    if t.invalid > 0 {
        eprintln!(
            "{}: {} recorded messages did not decode and were skipped",
            file.display(),
            t.invalid
        );
    }
    std::fs::write(&a.csv, &t.csv).with_context(|| format!("writing {}", a.csv.display()))?;
    println!(
        "{} rows of {} from {}{} to {}",
        t.rows,
        a.topic,
        file.display(),
        if t.complete { "" } else { " (unfinished bag)" },
        a.csv.display()
    );
    Ok(0)
}
