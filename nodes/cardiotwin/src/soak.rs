//! `cardiotwin soak`: the streaming pipeline looping for minutes or hours with live parameter
//! changes, each node's memory and open files sampled over time, and the iceoryx2 resources
//! checked after every session: the evidence that a long run neither grows nor leaks.

use std::collections::{BTreeMap, BTreeSet};
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{Receiver, channel};
use std::time::{Duration, Instant};

use anyhow::Context;
use cardiotwin_launcher::resources;
use serde::Serialize;

#[derive(Debug, clap::Args)]
#[command(after_help = "Examples:
  cardiotwin soak --minutes 1            # the CI test's size
  cardiotwin soak --minutes 240 --csv soak.csv --json > soak.json   # by hand")]
pub struct SoakArgs {
    /// How long to soak, minutes.
    #[arg(long, default_value_t = 10.0)]
    pub minutes: f64,
    /// Seconds between samples of every node process.
    #[arg(long, default_value_t = 2.0)]
    pub sample_s: f64,
    /// Seconds between live parameter changes (the solver's conductivity_scale, 1.0 <-> 1.25).
    #[arg(long, default_value_t = 5.0)]
    pub change_s: f64,
    /// Beats of each session before it ends and the next starts (400 ms each, Mitchell-Schaeffer
    /// cells on a 4 mm heart, the ECG of the baseline electrodes).
    #[arg(long, default_value_t = 200)]
    pub beats: u32,
    /// Write every sample (seconds, session, node, pid, rss_kib, fds) to this CSV file.
    #[arg(long)]
    pub csv: Option<PathBuf>,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
}

/// What `soak --json` prints.
#[derive(Debug, Serialize)]
pub struct SoakReport {
    pub seconds: f64,
    pub sessions: u32,
    pub param_changes_sent: u32,
    pub param_changes_acked: u32,
    pub samples: usize,
    pub nodes: Vec<resources::NodeTrend>,
    /// iceoryx2 files (/dev/shm and /tmp/iceoryx2) made during a session and still there
    /// after it ended.
    pub leaked_iceoryx2: Vec<String>,
    pub ok: bool,
}

fn launch_file(session: &str, beats: u32) -> String {
    format!(
        r#"# Written by `cardiotwin soak`: the streaming pipeline, small and long.
[session]
name = "{session}"
transport = "iceoryx2"
shutdown_grace_s = 5.0

[[node]]
name = "anatomy"
kind = "anatomy"
role = "service"
[node.params]
spacing_mm = 4.0

[[node]]
name = "electrodes"
kind = "electrodes"
role = "service"
[node.params]
grid = "baseline"

[[node]]
name = "solver"
kind = "solver"
role = "task"
[node.params]
model = "ms"
beats = {beats}
bcl_ms = 400.0
wait_for = "ecg,diagnosis"

[[node]]
name = "ecg"
kind = "ecg"
role = "task"

[[node]]
name = "diagnosis"
kind = "diagnosis"
role = "task"
"#
    )
}

/// The launcher's `node "<name>" (<role> <kind>) started, pid N` line.
fn started(line: &str) -> Option<(String, i32)> {
    let rest = line.split("node \"").nth(1)?;
    let (name, rest) = rest.split_once('"')?;
    let pid = rest.split(" started, pid ").nth(1)?.trim().parse().ok()?;
    Some((name.to_string(), pid))
}

fn spawn_launcher(file: &Path) -> anyhow::Result<(Child, Receiver<String>)> {
    let exe = std::env::current_exe().context("this program's path")?;
    let mut child = Command::new(exe)
        .arg("launch")
        .arg(file)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .context("starting the launcher")?;
    let err = child.stderr.take().context("launcher stderr")?;
    let (tx, rx) = channel();
    std::thread::spawn(move || {
        for line in BufReader::new(err).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    Ok((child, rx))
}

/// Sets the solver's conductivity_scale through the session's bus, as a user would.
fn param_change(session: &str, value: f64) -> bool {
    let Ok(exe) = std::env::current_exe() else {
        return false;
    };
    Command::new(exe)
        .args([
            "param",
            "set",
            "solver",
            "conductivity_scale",
            &value.to_string(),
        ])
        .args(["--session", session, "--timeout-s", "3"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

pub fn run(a: &SoakArgs) -> anyhow::Result<i32> {
    if !(a.minutes > 0.0 && a.sample_s > 0.0 && a.change_s > 0.0) {
        anyhow::bail!("--minutes, --sample-s and --change-s must be positive");
    }
    let dir = std::env::temp_dir().join(format!("cardiotwin-soak-{}", std::process::id()));
    std::fs::create_dir_all(&dir).with_context(|| format!("{}", dir.display()))?;
    let mut csv = match &a.csv {
        Some(p) => {
            let mut f = std::fs::File::create(p).with_context(|| format!("{}", p.display()))?;
            std::io::Write::write_all(&mut f, b"seconds,session,node,pid,rss_kib,fds\n")?;
            Some(f)
        }
        None => None,
    };
    let started_at = Instant::now();
    let end = started_at + Duration::from_secs_f64(a.minutes * 60.0);
    let bar = indicatif::ProgressBar::new((a.minutes * 60.0).ceil() as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} s {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let (mut sessions, mut sent, mut acked, mut samples) = (0u32, 0u32, 0u32, 0usize);
    let mut nodes = Vec::new();
    let mut leaked = BTreeSet::new();
    while Instant::now() < end {
        sessions += 1;
        let session = format!("soak-{}-{sessions}", std::process::id());
        let file = dir.join("soak.toml");
        std::fs::write(&file, launch_file(&session, a.beats))
            .with_context(|| format!("{}", file.display()))?;
        let before = cardiotwin_runtime::introspect::iceoryx2_files();
        let (mut launcher, log) = spawn_launcher(&file)?;
        let mut pids: BTreeMap<String, i32> = BTreeMap::new();
        let mut series: BTreeMap<String, Vec<(u64, u64)>> = BTreeMap::new();
        let (mut next_sample, mut next_change) = (Instant::now(), Instant::now());
        let mut scale = 1.0;
        let status = loop {
            for line in log.try_iter() {
                if let Some((name, pid)) = started(&line) {
                    pids.insert(name, pid);
                }
            }
            if let Some(s) = launcher.try_wait().context("waiting for the launcher")? {
                break Some(s);
            }
            let now = Instant::now();
            if now >= end {
                // SIGINT: the launcher stops the session the way Ctrl-C does.
                let _ = Command::new("kill")
                    .args(["-INT", &launcher.id().to_string()])
                    .status();
                break None;
            }
            if now >= next_sample {
                next_sample = now + Duration::from_secs_f64(a.sample_s);
                let t = started_at.elapsed().as_secs_f64();
                for (name, &pid) in &pids {
                    if let Some((rss, fds)) = resources::sample(pid) {
                        series.entry(name.clone()).or_default().push((rss, fds));
                        samples += 1;
                        if let Some(f) = csv.as_mut() {
                            std::io::Write::write_all(
                                f,
                                format!("{t:.1},{sessions},{name},{pid},{rss},{fds}\n").as_bytes(),
                            )?;
                        }
                    }
                }
                bar.set_position(t as u64);
                bar.set_message(format!("session {sessions}, {} nodes", pids.len()));
            }
            if now >= next_change && pids.contains_key("solver") {
                next_change = now + Duration::from_secs_f64(a.change_s);
                scale = if scale == 1.0 { 1.25 } else { 1.0 };
                sent += 1;
                acked += u32::from(param_change(&session, scale));
            }
            std::thread::sleep(Duration::from_millis(100));
        };
        let status = match status {
            Some(s) => s,
            None => launcher.wait().context("waiting for the launcher")?,
        };
        // A session that ended by itself must have succeeded; one stopped at the end of the
        // soak exits 130.
        if !(status.success() || status.code() == Some(130)) {
            let tail: Vec<String> = log.try_iter().collect();
            anyhow::bail!(
                "session {sessions} failed ({status}); the launcher's last lines:\n{}",
                tail.iter()
                    .rev()
                    .take(20)
                    .rev()
                    .cloned()
                    .collect::<Vec<_>>()
                    .join("\n")
            );
        }
        for (name, s) in &series {
            nodes.push(resources::trend(sessions, name, pids[name], s));
        }
        // The node processes are gone; what they made must be too.
        std::thread::sleep(Duration::from_millis(500));
        leaked.extend(
            cardiotwin_runtime::introspect::iceoryx2_files()
                .difference(&before)
                .cloned(),
        );
    }
    bar.finish_and_clear();
    let _ = std::fs::remove_dir_all(&dir);
    let ok = leaked.is_empty() && nodes.iter().all(|n| n.growth.is_none());
    let report = SoakReport {
        seconds: started_at.elapsed().as_secs_f64(),
        sessions,
        param_changes_sent: sent,
        param_changes_acked: acked,
        samples,
        nodes,
        leaked_iceoryx2: leaked.into_iter().collect(),
        ok,
    };
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!(
            "soak: {:.0} s, {} sessions, {} samples, {} of {} parameter changes acknowledged",
            report.seconds,
            report.sessions,
            report.samples,
            report.param_changes_acked,
            report.param_changes_sent
        );
        for n in &report.nodes {
            println!(
                "  session {} {:<11} pid {:>7}: RSS {} -> {} KiB (max {}), fds {} -> {}{}",
                n.session,
                n.node,
                n.pid,
                n.rss_settled_kib,
                n.rss_last_kib,
                n.rss_max_kib,
                n.fds_settled,
                n.fds_last,
                n.growth
                    .as_ref()
                    .map(|g| format!("  GROWING: {g}"))
                    .unwrap_or_default()
            );
        }
        if report.leaked_iceoryx2.is_empty() {
            println!("  no iceoryx2 file left behind");
        } else {
            println!("  iceoryx2 files left behind: {:?}", report.leaked_iceoryx2);
        }
    }
    Ok(if ok { 0 } else { 1 })
}
