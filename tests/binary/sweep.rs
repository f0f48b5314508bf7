//! `cardiotwin sweep` end to end: real worker processes over iceoryx2 and Zenoh, results on
//! disk, a sweep killed half-way and resumed, a worker killed mid-job, the Slurm path.

mod common;

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use common::{cardiotwin, spawn_logged, stderr_of, stdout_of, temp_dir};
use serde_json::Value;

/// Two subjects x two scenarios (x `vary`), baseline + two transforms, a 4 mm heart and
/// Mitchell-Schaeffer cells: seconds per job.
fn sweep_file(name: &str, vary: &str) -> (PathBuf, PathBuf) {
    let dir = temp_dir("sweep").join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("dir");
    let out = dir.join("out");
    let text = format!(
        r#"
[sweep]
name = "{name}-{pid}"
output = "{out}"
subjects = ["female", "male"]
scenarios = ["healthy", "ischemia-anteroseptal"]

[anatomy]
spacing_mm = 4.0

[electrodes]
grid = "custom"
transforms = '[{{"name": "up-20", "translation_mm": [0, 0, 20]}}, {{"name": "spin+20", "spin_deg": 20}}]'

[solver]
model = "ms"
bcl_ms = 600.0
duration_ms = 450.0
threads = 1
{vary}
"#,
        pid = std::process::id(),
        out = out.display()
    );
    let file = dir.join("sweep.toml");
    std::fs::write(&file, text).expect("write");
    (file, out)
}

fn jsonl_jobs(out: &Path) -> Vec<(String, u64)> {
    let text = std::fs::read_to_string(out.join("results.jsonl")).expect("results.jsonl");
    text.lines()
        .map(|l| {
            let v: Value = serde_json::from_str(l).expect("a JSON line");
            (
                v["job_id"].as_str().unwrap_or_default().to_string(),
                v["set"]["set_id"].as_u64().unwrap_or(u64::MAX),
            )
        })
        .collect()
}

fn csv_rows(out: &Path) -> Vec<String> {
    std::fs::read_to_string(out.join("results.csv"))
        .expect("results.csv")
        .lines()
        .map(String::from)
        .collect()
}

/// Every (job, set) once: no duplicates, nothing missing.
fn assert_complete(out: &Path, jobs: usize) {
    let lines = jsonl_jobs(out);
    let unique: BTreeSet<_> = lines.iter().cloned().collect();
    assert_eq!(unique.len(), lines.len(), "duplicate rows: {lines:?}");
    assert_eq!(lines.len(), jobs * 3, "{lines:?}");
    let job_ids: BTreeSet<_> = lines.iter().map(|(j, _)| j.clone()).collect();
    assert_eq!(job_ids.len(), jobs);
    let rows = csv_rows(out);
    assert_eq!(rows.len(), 1 + jobs * 3 * 12, "header + job x set x lead");
}

#[test]
fn small_sweep_produces_the_table_and_a_rerun_resumes() {
    let (file, out) = sweep_file("small", "");
    let bag = out.join("sweep.mcap");
    let o = cardiotwin()
        .args(["sweep", "--workers", "2", "--json", "--bag"])
        .arg(&bag)
        .arg(&file)
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", stderr_of(&o));
    let outcome: Value = serde_json::from_slice(&o.stdout).expect("JSON outcome");
    assert_eq!(outcome["jobs"], 4, "{outcome}");
    // The recorder kept the session: four jobs handed out, four results, 4 x 3 diagnoses.
    let info = cardiotwin()
        .args(["bag", "info", "--json"])
        .arg(&bag)
        .output()
        .expect("bag info");
    assert!(info.status.success(), "{}", stderr_of(&info));
    let info: Value = serde_json::from_slice(&info.stdout).expect("JSON");
    let count = |topic: &str| common::channel_messages(&info, topic);
    assert_eq!(info["complete"], true, "{info}");
    assert_eq!(count("sweep"), 8, "{info}");
    assert_eq!(count("diagnosis"), 12, "{info}");
    // The jobs, from the assignments and reports on the sweep topic, and every exported row
    // named by the job its worker was running when it published it.
    let jobs = info["jobs"].as_array().expect("jobs");
    assert_eq!(jobs.len(), 4, "{info}");
    assert!(jobs.iter().all(|j| j["outcome"] == "done"), "{info}");
    let diag_csv = out.join("diagnosis.csv");
    let o = cardiotwin()
        .args(["bag", "export", "--topic", "diagnosis", "--csv"])
        .arg(&diag_csv)
        .arg(&bag)
        .output()
        .expect("bag export");
    assert!(o.status.success(), "{}", stderr_of(&o));
    let text = std::fs::read_to_string(&diag_csv).expect("csv");
    let by_job: BTreeSet<&str> = text
        .lines()
        .skip(1)
        .filter_map(|l| l.split(',').next())
        .collect();
    assert_eq!(
        by_job,
        BTreeSet::from([
            "female_healthy",
            "female_ischemia-anteroseptal",
            "male_healthy",
            "male_ischemia-anteroseptal"
        ]),
        "{text}"
    );
    let o = cardiotwin()
        .args([
            "bag",
            "export",
            "--topic",
            "ecg",
            "--job",
            "male_healthy",
            "--csv",
        ])
        .arg(&diag_csv)
        .arg(&bag)
        .output()
        .expect("bag export");
    assert!(o.status.success(), "{}", stderr_of(&o));
    let text = std::fs::read_to_string(&diag_csv).expect("csv");
    assert!(text.lines().count() > 100, "{text}");
    assert!(
        text.lines().skip(1).all(|l| l.ends_with(",male_healthy")),
        "{text}"
    );
    assert_eq!(outcome["done_now"], 4, "{outcome}");
    assert_eq!(outcome["failed"].as_object().map(|m| m.len()), Some(0));
    assert_complete(&out, 4);
    let rows = csv_rows(&out);
    let header: Vec<&str> = rows[0].split(',').collect();
    for col in [
        "job_id",
        "sex",
        "scenario",
        "set_name",
        "lead",
        "qrs_duration_ms",
        "st_mv",
        "threshold_mv",
        "set_stemi",
    ] {
        assert!(header.contains(&col), "{col} missing from {header:?}");
    }
    let ids: BTreeSet<&str> = rows[1..]
        .iter()
        .filter_map(|r| r.split(',').next())
        .collect();
    assert_eq!(
        ids,
        BTreeSet::from([
            "female_healthy",
            "female_ischemia-anteroseptal",
            "male_healthy",
            "male_ischemia-anteroseptal"
        ])
    );
    // Women's V2 cut-point 0.15 mV, men's (over 40) 0.2 mV: the table says which applied.
    let sex_col = header.iter().position(|c| *c == "sex").expect("sex");
    let lead_col = header.iter().position(|c| *c == "lead").expect("lead");
    let thr_col = header
        .iter()
        .position(|c| *c == "threshold_mv")
        .expect("threshold");
    for r in &rows[1..] {
        let c: Vec<&str> = r.split(',').collect();
        if c[lead_col] == "V2" {
            let expected = if c[sex_col] == "F" { "0.15" } else { "0.2" };
            assert_eq!(c[thr_col], expected, "{r}");
        }
    }
    assert_eq!(outcome["summary"].as_array().map(Vec::len), Some(4));

    // The same file again: every job is done, none runs twice.
    let again = cardiotwin()
        .args(["sweep", "--workers", "1", "--json"])
        .arg(&file)
        .output()
        .expect("runs");
    assert!(again.status.success(), "{}", stderr_of(&again));
    let outcome: Value = serde_json::from_slice(&again.stdout).expect("JSON outcome");
    assert_eq!(outcome["already_done"], 4, "{outcome}");
    assert_eq!(outcome["done_now"], 0, "{outcome}");
    assert_complete(&out, 4);
}

/// Waits for a log line containing `needle`; returns the lines seen.
fn wait_line(
    rx: &std::sync::mpsc::Receiver<String>,
    needle: &str,
    within: Duration,
) -> Vec<String> {
    let deadline = Instant::now() + within;
    let mut seen = Vec::new();
    while Instant::now() < deadline {
        if let Ok(l) = rx.recv_timeout(Duration::from_millis(100)) {
            let hit = l.contains(needle);
            seen.push(l);
            if hit {
                return seen;
            }
        }
    }
    panic!("no line with {needle:?} within {within:?}: {seen:#?}");
}

#[test]
fn a_sweep_killed_half_way_resumes_without_redoing_or_duplicating() {
    // Eight jobs, one worker: killed after the second result lands.
    let (file, out) = sweep_file("killed", "[vary]\n\"solver.dt_ms\" = [0.05, 0.025]\n");
    let mut cmd = cardiotwin();
    cmd.args(["sweep", "--workers", "1"]).arg(&file);
    let (mut child, _log) = spawn_logged(cmd);
    let deadline = Instant::now() + Duration::from_secs(300);
    let jobs_dir = out.join("jobs");
    let count = || {
        std::fs::read_dir(&jobs_dir)
            .map(|d| {
                d.filter_map(Result::ok)
                    .filter(|e| e.path().extension().is_some_and(|x| x == "json"))
                    .count()
            })
            .unwrap_or(0)
    };
    while count() < 2 {
        assert!(Instant::now() < deadline, "no results in time");
        assert!(
            child.try_wait().expect("wait").is_none(),
            "sweep ended early"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    child.kill().expect("SIGKILL the sweep");
    let _ = child.wait();
    let before = count();
    assert!((2..8).contains(&before), "{before} results at the kill");
    // Its worker got SIGTERM when the sweep died (PR_SET_PDEATHSIG); give it a moment.
    std::thread::sleep(Duration::from_millis(500));
    let o = cardiotwin()
        .args(["sweep", "--workers", "2", "--json"])
        .arg(&file)
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", stderr_of(&o));
    let outcome: Value = serde_json::from_slice(&o.stdout).expect("JSON outcome");
    assert_eq!(outcome["jobs"], 8, "{outcome}");
    let resumed = outcome["already_done"].as_u64().unwrap_or(0) as usize;
    assert!(resumed >= before, "{outcome}");
    assert_eq!(
        resumed + outcome["done_now"].as_u64().unwrap_or(0) as usize,
        8,
        "{outcome}"
    );
    assert_complete(&out, 8);
}

/// The controller and worker-1 on one host (or network namespace), worker-2 on another; the
/// second worker is SIGKILLed in the middle of a job. The sweep re-queues that job and
/// completes with every result once.
#[test]
fn zenoh_sweep_completes_when_a_worker_is_killed_mid_job() {
    let (file, out) = sweep_file(
        "zenoh",
        // A finer step: each job runs for a few seconds, so it is still running when killed.
        "dt_ms = 0.01\n",
    );
    let netns = common::Netns::create('k');
    let (host_a, port) = match &netns {
        Some(_) => ("10.231.0.1", 7460),
        None => {
            eprintln!("network namespaces unavailable here: the two hosts share loopback");
            ("127.0.0.1", common::free_port())
        }
    };
    let endpoint = format!("tcp/{host_a}:{port}");
    let session = format!("sweep-zenoh-{}", std::process::id());
    let wrap = |i: usize, cmd: std::process::Command| match &netns {
        Some(ns) => ns.wrap(i, &cmd),
        None => cmd,
    };
    let mut control = cardiotwin();
    // A long heartbeat timeout: the killed worker's Zenoh liveliness token, withdrawn when its
    // link drops, is what hands its job on in time.
    control
        .args([
            "sweep",
            "--workers",
            "0",
            "--json",
            "--worker-timeout-s",
            "120",
        ])
        .args(["--session", &session, "--transport", "zenoh"])
        .args(["--zenoh-listen", &endpoint])
        .arg(&file);
    let (mut control, control_log) = spawn_logged(wrap(0, control));
    let worker = |name: &str| {
        let mut w = cardiotwin();
        w.args(["node", "worker", "--name", name, "--session", &session])
            .args(["--transport", "zenoh", "--zenoh-connect", &endpoint]);
        w
    };
    let (mut w1, _w1_log) = spawn_logged(wrap(0, worker("w1")));
    let (mut w2, w2_log) = spawn_logged(wrap(1, worker("w2")));
    wait_line(&w2_log, "started", Duration::from_secs(120));
    std::thread::sleep(Duration::from_millis(300));
    w2.kill().expect("SIGKILL worker 2");
    let _ = w2.wait();
    let killed = Instant::now();
    let outcome = sweep_outcome(&mut control, &control_log, Duration::from_secs(300));
    let after_kill = killed.elapsed();
    let _ = w1.kill();
    let _ = w1.wait();
    assert!(outcome["requeued"].as_u64().unwrap_or(0) >= 1, "{outcome}");
    assert!(
        after_kill < Duration::from_secs(100),
        "the lost job waited for the 120 s heartbeat timeout ({after_kill:?}), not the liveliness token"
    );
    assert_complete(&out, 4);
    let workers: BTreeSet<String> = std::fs::read_dir(out.join("jobs"))
        .expect("jobs")
        .filter_map(Result::ok)
        .filter_map(|e| std::fs::read(e.path()).ok())
        .filter_map(|b| serde_json::from_slice::<Value>(&b).ok())
        .filter_map(|v| v["worker"].as_str().map(String::from))
        .collect();
    assert!(workers.contains("w1"), "{workers:?}");
}

#[test]
fn slurm_script_single_jobs_and_collect() {
    let (file, out) = sweep_file("slurm", "");
    let o = cardiotwin()
        .args(["sweep", "--slurm", "--slurm-cpus", "2"])
        .arg(&file)
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", stderr_of(&o));
    let script = std::fs::read_to_string(out.join("sweep.sbatch")).expect("script");
    assert!(script.starts_with("#!/bin/bash\n"), "{script}");
    assert!(script.contains("#SBATCH --array=0-3\n"), "{script}");
    assert!(script.contains("#SBATCH --cpus-per-task=2\n"), "{script}");
    assert!(
        script.contains("--job \"$SLURM_ARRAY_TASK_ID\""),
        "{script}"
    );
    // What two array tasks do, then the merge.
    for i in ["0", "3"] {
        let o = cardiotwin()
            .args(["sweep", "--job", i])
            .arg(&file)
            .output()
            .expect("runs");
        assert!(o.status.success(), "{}", stderr_of(&o));
        assert!(
            stdout_of(&o).contains("electrode placements"),
            "{}",
            stdout_of(&o)
        );
    }
    let o = cardiotwin()
        .args(["sweep", "--job", "4"])
        .arg(&file)
        .output()
        .expect("runs");
    assert!(!o.status.success());
    assert!(
        stderr_of(&o).contains("--job 4: the sweep has 4 jobs (0 to 3)"),
        "{}",
        stderr_of(&o)
    );
    let o = cardiotwin()
        .args(["sweep", "collect", "--json"])
        .arg(&out)
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", stderr_of(&o));
    let v: Value = serde_json::from_slice(&o.stdout).expect("JSON");
    assert_eq!(v["tables"]["jobs"], 2, "{v}");
    let ids: BTreeSet<String> = jsonl_jobs(&out).into_iter().map(|(j, _)| j).collect();
    assert_eq!(
        ids,
        BTreeSet::from([
            "female_healthy".to_string(),
            "male_ischemia-anteroseptal".to_string()
        ])
    );
}

#[test]
fn bad_sweep_files_and_folders_are_named() {
    let (file, _) = sweep_file("bad", "");
    let text = std::fs::read_to_string(&file).expect("read");
    std::fs::write(&file, text.replace("spacing_mm = 4.0", "spacing_mm = -1.0")).expect("write");
    let o = cardiotwin().arg("sweep").arg(&file).output().expect("runs");
    assert!(!o.status.success());
    let err = stderr_of(&o);
    assert!(
        err.contains(&format!("{}: [anatomy]", file.display())) && err.contains("spacing_mm"),
        "{err}"
    );
    let o = cardiotwin()
        .args(["sweep", "/nonexistent/sweep.toml"])
        .output()
        .expect("runs");
    assert!(stderr_of(&o).contains("/nonexistent/sweep.toml: cannot read sweep file"));
    let o = cardiotwin()
        .args(["sweep", "collect", "/nonexistent"])
        .output()
        .expect("runs");
    assert!(stderr_of(&o).contains("/nonexistent: not a sweep output folder"));
}

/// The paper's fast layer leaves much of an acutely ischemic zone unexcited (at 0.5 mm too,
/// docs/demo.md): by default such a job fails and says how many cells; with `[solver]
/// zone_block = "report"` it is kept and its result counts them; a bad value is named.
#[test]
fn a_blocked_zone_fails_the_job_unless_it_is_reported() {
    let dir = temp_dir("sweep").join("zone-block");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("dir");
    let run = |mode: &str| {
        let out = dir.join(format!("out-{mode}"));
        let file = dir.join(format!("{mode}.toml"));
        let text = format!(
            r#"
[sweep]
name = "zone-block-{mode}-{pid}"
output = "{out}"
subjects = ["male"]
scenarios = ["ischemia-anteroseptal"]

[anatomy]
spacing_mm = 4.0
activation = "fast_layer"

[electrodes]
grid = "baseline"

[solver]
model = "torord"
prepace_beats = 100
bcl_ms = 1000.0
duration_ms = 200.0
dt_ms = 0.02
conductivity = "paper"
cv_calibration = "cable"
threads = 1
zone_block = "{mode}"
"#,
            pid = std::process::id(),
            out = out.display()
        );
        std::fs::write(&file, text).expect("write");
        let o = cardiotwin().arg("sweep").arg(&file).output().expect("runs");
        (o, out)
    };
    let (o, _) = run("fail");
    assert!(!o.status.success());
    let err = format!("{}{}", stdout_of(&o), stderr_of(&o));
    assert!(
        err.contains("zone cells never activated in the last beat") && err.contains("zone_block"),
        "{err}"
    );
    let (o, out) = run("report");
    assert!(o.status.success(), "{}", stderr_of(&o));
    assert!(
        stdout_of(&o).contains("zone cells never activated"),
        "{}",
        stdout_of(&o)
    );
    let job: Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("jobs/male_ischemia-anteroseptal.json"))
            .expect("the job's result"),
    )
    .expect("JSON");
    let zone = job["zone_cells"].as_u64();
    let silent = job["zone_block"]["silent_cells"].as_u64().unwrap_or(0);
    let cells = job["zone_block"]["zone_cells"].as_u64().unwrap_or(0);
    assert!(zone.is_none(), "{job}");
    assert!(silent > 0 && silent < cells, "{job}");
    let (o, _) = run("ignore");
    assert!(!o.status.success());
    let err = format!("{}{}", stdout_of(&o), stderr_of(&o));
    assert!(
        err.contains("zone_block: \"ignore\": expected fail or report"),
        "{err}"
    );
}

/// The study's grid as shipped: 40 cohort anatomies x 5 scenarios = 200 simulations, as a
/// Slurm array (written, not run).
#[test]
fn the_study_sweep_is_two_hundred_simulations() {
    let out = temp_dir("sweep").join("study-slurm");
    let _ = std::fs::remove_dir_all(&out);
    let text =
        std::fs::read_to_string(common::repo_root().join("launch_configs/study-smith2025.toml"))
            .expect("study-smith2025.toml");
    let file = temp_dir("sweep").join("study-smith2025.toml");
    std::fs::write(
        &file,
        text.replace(
            "output = \"bags/study\"",
            &format!("output = \"{}\"", out.display()),
        ),
    )
    .expect("write");
    let o = cardiotwin()
        .args(["sweep", "--slurm"])
        .arg(&file)
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", stderr_of(&o));
    let script = std::fs::read_to_string(out.join("sweep.sbatch")).expect("script");
    assert!(script.contains("#SBATCH --array=0-199\n"), "{script}");
    assert!(
        stdout_of(&o).contains("200 array tasks"),
        "{}",
        stdout_of(&o)
    );
}

/// Waits (at most `within`) for a `sweep --json` of the four-job file to end, checks it
/// succeeded with every job done now, and returns its JSON outcome.
fn sweep_outcome(
    control: &mut std::process::Child,
    log: &std::sync::mpsc::Receiver<String>,
    within: Duration,
) -> Value {
    let deadline = Instant::now() + within;
    let status = loop {
        if let Some(s) = control.try_wait().expect("wait") {
            break s;
        }
        assert!(Instant::now() < deadline, "sweep did not finish");
        std::thread::sleep(Duration::from_millis(100));
    };
    let mut stdout = String::new();
    use std::io::Read;
    control
        .stdout
        .take()
        .expect("stdout")
        .read_to_string(&mut stdout)
        .expect("read");
    let lines: Vec<String> = log.try_iter().collect();
    assert!(status.success(), "{lines:#?}");
    let outcome: Value = serde_json::from_str(&stdout).expect("JSON outcome");
    assert_eq!(outcome["jobs"], 4, "{outcome}");
    assert_eq!(outcome["done_now"], 4, "{outcome}");
    outcome
}

/// What a sweep whose only worker sits across a misbehaving link reports.
struct LinkRun {
    outcome: Value,
    /// Worker log lines seen while the link was down.
    during_drop: Vec<String>,
}

/// The controller in one network namespace, its only worker in another; once the worker has
/// started its first job the link goes down for `drop`, then comes back shaped to 2 Mbit/s
/// for the rest of the sweep (each result queues behind the last).
fn sweep_over_a_bad_link(tag: char, drop: Duration) -> Option<LinkRun> {
    let Some(ns) = common::Netns::create(tag) else {
        eprintln!("skipped: network namespaces need root (ip netns)");
        return None;
    };
    let (file, out) = sweep_file(&format!("link-{tag}"), "dt_ms = 0.01\n");
    let endpoint = format!("tcp/10.231.0.1:{}", 7460 + u32::from(tag) % 100);
    let session = format!("sweep-link-{tag}-{}", std::process::id());
    let mut control = cardiotwin();
    control
        .args(["sweep", "--workers", "0", "--json"])
        .args(["--session", &session, "--transport", "zenoh"])
        .args(["--zenoh-listen", &endpoint])
        .arg(&file);
    let (mut control, control_log) = spawn_logged(ns.wrap(0, &control));
    let mut worker = cardiotwin();
    worker
        .args(["node", "worker", "--name", "far", "--session", &session])
        .args(["--transport", "zenoh", "--zenoh-connect", &endpoint]);
    let (mut worker, worker_log) = spawn_logged(ns.wrap(1, &worker));
    wait_line(&worker_log, "started", Duration::from_secs(120));
    ns.set_link(1, false);
    std::thread::sleep(drop);
    let during_drop: Vec<String> = worker_log.try_iter().collect();
    ns.set_link(1, true);
    ns.throttle("2mbit");
    let outcome = sweep_outcome(&mut control, &control_log, Duration::from_secs(400));
    let _ = worker.kill();
    let _ = worker.wait();
    assert_complete(&out, 4);
    Some(LinkRun {
        outcome,
        during_drop,
    })
}

/// A 5 s drop, below Zenoh's 10 s lease: the session survives, and the result the worker
/// finished while its link was down (a job takes about 3 s here) arrives once the link is
/// back. The lossless streams recover: every job done once, none re-queued, every result
/// stored once, through the shaped link too.
#[test]
fn zenoh_sweep_survives_a_short_drop_and_a_throttled_link() {
    let Some(run) = sweep_over_a_bad_link('s', Duration::from_secs(5)) else {
        return;
    };
    let finished_offline = run.during_drop.iter().any(|l| l.contains(": done in"));
    eprintln!("a result was finished while the link was down: {finished_offline}");
    assert_eq!(
        run.outcome["requeued"], 0,
        "nothing was lost: {}",
        run.outcome
    );
}

/// A 20 s drop, past the lease: the controller loses the worker's session, says so and
/// re-queues its job; the worker reconnects when the link is back and the sweep still ends
/// with every result stored once (a late copy of the lost job's result is dropped as a
/// duplicate, not stored twice).
#[test]
fn zenoh_sweep_requeues_across_a_drop_longer_than_the_lease() {
    let Some(run) = sweep_over_a_bad_link('d', Duration::from_secs(20)) else {
        return;
    };
    eprintln!("{}", run.outcome);
    assert!(
        run.outcome["requeued"].as_u64().unwrap_or(0) >= 1,
        "the job in flight was re-queued: {}",
        run.outcome
    );
}

/// A running worker is sent jobs over its session's bus by this test, acting as a controller:
/// one tampered with (a file path on the worker, `solver.prepace_cache`), then the same job as
/// the sweep file made it. The worker answers the first with a refusal that names the
/// parameter, without running it, stays up, and does the second.
#[test]
fn a_worker_refuses_a_tampered_job_from_the_bus_and_does_the_next() {
    use cardiotwin_msgs::SweepCommand;
    use cardiotwin_node_control::{Assignment, JobReport, SweepSpec};
    use cardiotwin_runtime::bus::IceoryxTransport;
    use cardiotwin_runtime::{NodeContext, NodeOptions, ShutdownFlag, TransportKind};
    let session = format!("tamper-{}", std::process::id());
    let mut worker = cardiotwin();
    worker.args(["node", "worker", "--name", "w", "--session", &session]);
    let (mut worker, worker_log) = spawn_logged(worker);
    let transport =
        std::sync::Arc::new(IceoryxTransport::new(&format!("{session}-ctl")).expect("iceoryx2"));
    let mut opts = NodeOptions::new(&session, TransportKind::Iceoryx2);
    opts.name = Some("ctl".into());
    let ctx = NodeContext::new(transport, &opts, "test", vec![], ShutdownFlag::default())
        .expect("controller node");
    let mut jobs_out = ctx.bus.publisher::<SweepCommand>().expect("publisher");
    let mut results = ctx.bus.subscriber::<SweepCommand>().expect("subscriber");
    let (file, _) = sweep_file("tamper", "");
    let good = SweepSpec::load(&file).expect("sweep file").jobs()[0].clone();
    let mut tampered = good.clone();
    tampered
        .params
        .get_mut("solver")
        .expect("solver stage")
        .insert("prepace_cache".into(), "/etc/cron.d/cardiotwin".into());
    // The answer to `job`: the first report for which `refusal` says whether it refuses.
    let mut ask = |job: &cardiotwin_node_control::Job, refusal: bool| -> JobReport {
        let spec_json = serde_json::to_string(&Assignment {
            worker: "w".into(),
            job: job.clone(),
        })
        .expect("JSON");
        let deadline = Instant::now() + Duration::from_secs(120);
        let mut next_send = Instant::now();
        loop {
            assert!(Instant::now() < deadline, "no answer from the worker");
            // Until the worker has subscribed, a job may reach no one: send it again.
            if Instant::now() >= next_send {
                next_send = Instant::now() + Duration::from_secs(3);
                jobs_out
                    .publish(&mut SweepCommand {
                        sweep_id: "tamper".into(),
                        action: "job".into(),
                        spec_json: spec_json.clone(),
                        ..SweepCommand::default()
                    })
                    .expect("publish");
            }
            if let Some(cmd) = results.recv(Duration::from_millis(200)).expect("receive")
                && cmd.action == "result"
            {
                let report: JobReport = serde_json::from_str(&cmd.spec_json).expect("a report");
                let refuses = report
                    .error
                    .as_deref()
                    .is_some_and(|e| e.starts_with("refused"));
                if refuses == refusal {
                    return report;
                }
            }
        }
    };
    let refused = ask(&tampered, true);
    let done = ask(&good, false);
    let _ = worker.kill();
    let _ = worker.wait();
    let log: Vec<String> = worker_log.try_iter().collect();
    let why = refused.error.clone().unwrap_or_default();
    assert!(refused.result.is_none(), "{refused:?}");
    assert!(
        why.contains("refused") && why.contains("prepace_cache"),
        "{why}"
    );
    assert!(!std::path::Path::new("/etc/cron.d/cardiotwin").exists());
    assert!(
        done.error.is_none() && done.result.is_some(),
        "{done:?}\n{log:#?}"
    );
}

/// A Slurm whose node can take a job, or None with the reason (a failure instead when
/// CARDIOTWIN_REQUIRE_SLURM is set: `.ci/run` starts a one-node cluster with `.ci/slurm-up`).
fn slurm_cluster() -> Option<()> {
    let why = match std::process::Command::new("sinfo")
        .args(["-h", "-o", "%T"])
        .output()
    {
        Err(e) => format!("sinfo cannot run ({e}): Slurm is not installed"),
        Ok(o) if !o.status.success() => format!(
            "sinfo failed: {} (no slurmctld running?)",
            String::from_utf8_lossy(&o.stderr).trim()
        ),
        Ok(o) => {
            let states = String::from_utf8_lossy(&o.stdout).to_string();
            if states
                .lines()
                .any(|s| matches!(s.trim(), "idle" | "mixed" | "allocated"))
            {
                return Some(());
            }
            format!("no Slurm node is up (sinfo: {states:?})")
        }
    };
    assert!(
        std::env::var_os("CARDIOTWIN_REQUIRE_SLURM").is_none(),
        "CARDIOTWIN_REQUIRE_SLURM is set but {why}"
    );
    println!("SKIPPED: {why}; `.ci/slurm-up` starts a one-node cluster");
    None
}

/// The sweep submitted to a real Slurm as a job array and followed to the end: the script
/// passes `sbatch --test-only`, a task requeued while it runs (`scontrol requeue`, as a node
/// failure would) runs again, every result is stored once, and the merged tables equal those
/// of the same sweep run locally.
#[test]
fn a_sweep_runs_as_a_slurm_array_with_a_requeued_task() {
    if slurm_cluster().is_none() {
        return;
    }
    let (file, out) = sweep_file("slurm-array", "");
    let o = cardiotwin()
        .args(["sweep", "--slurm"])
        .arg(&file)
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", stderr_of(&o));
    let script = out.join("sweep.sbatch");
    let o = std::process::Command::new("sbatch")
        .arg("--test-only")
        .arg(&script)
        .output()
        .expect("sbatch runs");
    assert!(o.status.success(), "sbatch --test-only: {}", stderr_of(&o));

    let mut submit = cardiotwin();
    submit
        .args(["sweep", "--slurm", "--submit", "--json"])
        .arg(&file);
    let (mut child, log) = spawn_logged(submit);
    let deadline = Instant::now() + Duration::from_secs(300);
    let mut array = None;
    while array.is_none() {
        assert!(Instant::now() < deadline, "no array submitted");
        if let Ok(l) = log.recv_timeout(Duration::from_secs(1))
            && let Some(rest) = l.strip_prefix("submitted array ")
        {
            array = rest.split(':').next().map(String::from);
        }
    }
    let array = array.expect("array id");
    // Requeue the first task seen running.
    let mut requeued = None;
    while requeued.is_none() && Instant::now() < deadline {
        let o = std::process::Command::new("squeue")
            .args(["-h", "-r", "-j", &array, "-o", "%i %T"])
            .output()
            .expect("squeue");
        let text = String::from_utf8_lossy(&o.stdout).to_string();
        if let Some(task) = text
            .lines()
            .find(|l| l.ends_with(" RUNNING"))
            .and_then(|l| l.split(' ').next())
        {
            let o = std::process::Command::new("scontrol")
                .args(["requeue", task])
                .output()
                .expect("scontrol");
            assert!(
                o.status.success(),
                "scontrol requeue {task}: {}",
                stderr_of(&o)
            );
            requeued = Some(task.to_string());
        } else if text.trim().is_empty() {
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(requeued.is_some(), "no task was seen running to requeue");
    let status = loop {
        if let Some(s) = child.try_wait().expect("wait") {
            break s;
        }
        assert!(
            Instant::now() < deadline,
            "the submitted sweep did not finish"
        );
        std::thread::sleep(Duration::from_millis(200));
    };
    let mut stdout = String::new();
    std::io::Read::read_to_string(&mut child.stdout.take().expect("stdout"), &mut stdout)
        .expect("stdout");
    let lines: Vec<String> = log.try_iter().collect();
    assert!(status.success(), "{}", lines.join("\n"));
    let v: Value = serde_json::from_str(&stdout).expect("JSON summary");
    assert_eq!(v["tables"]["jobs"], 4, "{v}");
    assert_complete(&out, 4);
    assert_eq!(
        std::fs::read_dir(out.join("jobs")).expect("jobs").count(),
        4,
        "one result file per job"
    );

    // The same sweep, local workers, another folder: the same tables.
    let local_out = out.with_file_name("local-out");
    let local_file = file.with_file_name("local.toml");
    let text = std::fs::read_to_string(&file).expect("read");
    std::fs::write(
        &local_file,
        text.replace(
            &format!("{}\"", out.display()),
            &format!("{}\"", local_out.display()),
        ),
    )
    .expect("write");
    let o = cardiotwin()
        .args(["sweep", "--workers", "1"])
        .arg(&local_file)
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", stderr_of(&o));
    for table in ["results.csv", "results.jsonl"] {
        let a = std::fs::read_to_string(out.join(table)).expect("slurm table");
        let b = std::fs::read_to_string(local_out.join(table)).expect("local table");
        assert!(
            a == b,
            "{table} differs between the Slurm array and the local run"
        );
    }
}
