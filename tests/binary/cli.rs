//! The `cardiotwin` binary end to end: real node processes over real transports.

mod common;

use std::io::{BufReader, Read};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::{cardiotwin, channel_messages, repo_root, stderr_of};

fn write_temp(name: &str, text: &str) -> PathBuf {
    common::write_temp("cli", name, text)
}

#[test]
fn help_teaches_every_subcommand() {
    let o = cardiotwin().arg("--help").output().expect("runs");
    assert!(o.status.success());
    let text = String::from_utf8_lossy(&o.stdout);
    for sub in ["demo", "launch", "node", "bench", "cell", "delineate"] {
        assert!(text.contains(sub), "--help lacks {sub}: {text}");
    }
    let o = cardiotwin().args(["launch"]).output().expect("runs");
    assert_eq!(
        o.status.code(),
        Some(2),
        "a missing argument is a usage error"
    );
}

#[test]
fn malformed_launch_file_is_refused_before_anything_starts() {
    let p = write_temp(
        "bad.toml",
        "[session]\nname = \"x\"\ntransport = \"iceoryx2\"\n\n[[node]]\nname = \"solver\"\nkind = \"solver\"\nrole = \"taks\"\n",
    );
    let o = cardiotwin().arg("launch").arg(&p).output().expect("runs");
    assert_eq!(o.status.code(), Some(1));
    let err = stderr_of(&o);
    assert!(
        err.contains("bad.toml:8:8: node[0].role: unknown variant"),
        "{err}"
    );
    assert!(!err.contains("started, pid"), "nothing may start: {err}");

    let p = write_temp(
        "kind.toml",
        "[session]\nname = \"x\"\n\n[[node]]\nname = \"r\"\nkind = \"reactor\"\nrole = \"task\"\n",
    );
    let err = stderr_of(&cardiotwin().arg("launch").arg(&p).output().expect("runs"));
    assert!(
        err.contains("kind.toml:6:8: node[0].kind")
            && err.contains("unknown node kind \"reactor\""),
        "{err}"
    );
}

#[test]
fn bad_node_parameters_are_named() {
    let o = cardiotwin()
        .args([
            "node",
            "solver",
            "--session",
            "badparam",
            "--transport",
            "inproc",
            "--param",
            "beats=-3",
        ])
        .output()
        .expect("runs");
    assert_eq!(o.status.code(), Some(1));
    let err = stderr_of(&o);
    assert!(
        err.contains("node solver: parameter beats: -3 is below the minimum 1"),
        "{err}"
    );
    let o = cardiotwin()
        .args([
            "node",
            "solver",
            "--transport",
            "inproc",
            "--param",
            "beat=2",
        ])
        .output()
        .expect("runs");
    assert!(
        stderr_of(&o).contains("unknown parameter \"beat\""),
        "{}",
        stderr_of(&o)
    );
}

/// The launcher reports a node killed with SIGKILL, stops the others and fails the session.
#[test]
fn launcher_reports_a_node_killed_with_sigkill() {
    // The solver waits for a node that never comes, so it is still running when killed.
    let p = write_temp(
        "kill.toml",
        r#"[session]
name = "killtest"
transport = "iceoryx2"
shutdown_grace_s = 3.0
timeout_s = 60.0

[[node]]
name = "anatomy"
kind = "anatomy"
[node.params]
subject = "female"
spacing_mm = 4.0

[[node]]
name = "solver"
kind = "solver"
role = "task"
[node.params]
wait_for = "nobody"
"#,
    );
    let (child, rx) = common::spawn_launch(&p);
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut log = Vec::new();
    let mut solver_pid = None;
    let mut solver_waiting = false;
    while !(solver_waiting && solver_pid.is_some()) {
        assert!(
            Instant::now() < deadline,
            "solver never got going: {log:#?}"
        );
        if let Ok(l) = rx.recv_timeout(Duration::from_millis(100)) {
            solver_pid = solver_pid.or(common::started_pid(&l, "solver"));
            solver_waiting |= l.starts_with("[solver]") && l.contains("waiting for");
            log.push(l);
        }
    }
    common::sigkill(solver_pid.expect("pid"));
    let (code, report) = common::launch_outcome(child, rx, &mut log);
    assert_eq!(code, Some(1), "session must fail: {log:#?}");
    common::assert_sigkilled(&report, "solver");
    let anatomy = report["nodes"]
        .as_array()
        .and_then(|n| n.iter().find(|n| n["name"] == "anatomy"))
        .cloned()
        .unwrap_or_default();
    assert_eq!(
        anatomy["stop_requested"], true,
        "the other node was stopped: {report}"
    );
    assert!(
        log.iter()
            .any(|l| l.contains("node \"solver\" was killed by signal 9 (SIGKILL)")),
        "{log:#?}"
    );
}

/// The streaming solver holds its zone to `zone_block` as a sweep job does: the paper's fast
/// layer at 4 mm leaves much of an acutely ischemic zone unexcited, and under the default
/// `zone_block = "fail"` the solver node fails saying how many cells, so the session fails.
#[test]
fn streaming_solver_fails_on_a_blocked_zone() {
    let p = write_temp(
        "zone-block.toml",
        r#"[session]
name = "zoneblock"
transport = "iceoryx2"
shutdown_grace_s = 3.0
timeout_s = 120.0

[[node]]
name = "anatomy"
kind = "anatomy"
[node.params]
subject = "male"
spacing_mm = 4.0
zone = "anteroseptal"
activation = "fast_layer"

[[node]]
name = "solver"
kind = "solver"
role = "task"
[node.params]
model = "torord"
stage = "ischemia"
prepace_beats = 100
bcl_ms = 1000.0
duration_ms = 200.0
dt_ms = 0.02
conductivity = "paper"
cv_calibration = "cable"
wait_for = ""
"#,
    );
    let cache = common::temp_dir("zone-block-cache");
    let o = cardiotwin()
        .env("CARDIOTWIN_CACHE_DIR", &cache)
        .args(["launch", p.to_str().expect("path")])
        .output()
        .expect("launch runs");
    let err = stderr_of(&o);
    assert!(
        !o.status.success(),
        "a blocked zone must fail the session: {err}"
    );
    assert!(
        err.contains("zone cells never activated in the last beat") && err.contains("zone_block"),
        "{err}"
    );
}

/// The streaming pipeline: every node a real process over iceoryx2, a parametric heart, 43
/// electrode sets.
#[test]
fn pipeline_launch_runs_end_to_end() {
    let o = cardiotwin()
        .current_dir(repo_root())
        .args(["launch", "launch_configs/pipeline.toml", "--json"])
        .output()
        .expect("pipeline runs");
    let err = stderr_of(&o);
    assert!(o.status.success(), "pipeline failed: {err}");
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON report");
    assert_eq!(report["outcome"]["status"], "succeeded", "{report}");
    assert!(
        err.contains("placed the electrodes") && err.contains("sets=43"),
        "{err}"
    );
    assert!(
        err.contains("of 43 electrode placements"),
        "diagnosis summary missing: {err}"
    );
}

/// The Quick start's demo: the control node and two workers over iceoryx2 run the study at
/// demo scale (two hearts, healthy and anteroseptal ischemia, ToR-ORd from pre-paced states,
/// 43 placements each), a recorder keeps the session, and the summary lists the four runs.
#[test]
fn demo_runs_the_study_pipeline_end_to_end() {
    let cache = common::temp_dir("demo-cache");
    let o = cardiotwin()
        .current_dir(repo_root())
        .env("CARDIOTWIN_CACHE_DIR", &cache)
        .arg("demo")
        .output()
        .expect("demo runs");
    let err = stderr_of(&o);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "demo failed: {err}");
    assert!(err.contains("pre-paced"), "{err}");
    assert!(err.contains("conductivities x"), "{err}");
    for (heart, scenario) in [
        ("parametric-female (F", "healthy"),
        ("parametric-female (F", "ischemia-anteroseptal"),
        ("parametric-male (M", "healthy"),
        ("parametric-male (M", "ischemia-anteroseptal"),
    ] {
        assert!(
            out.lines().any(|l| l.contains(heart)
                && l.contains(&format!(" {scenario}: STEMI in "))
                && l.contains("of 43 electrode placements")),
            "{heart} {scenario} missing from the summary: {out}"
        );
    }
    let rows = std::fs::read_to_string(repo_root().join("bags/demo-sweep/results.csv"))
        .expect("results.csv");
    assert_eq!(
        rows.lines().count(),
        1 + 4 * 43 * 12,
        "header + job x set x lead"
    );
    let info = cardiotwin()
        .current_dir(repo_root())
        .args(["bag", "info", "bags/demo.mcap", "--json"])
        .output()
        .expect("bag info");
    assert!(info.status.success(), "{}", stderr_of(&info));
    let info: serde_json::Value = serde_json::from_slice(&info.stdout).expect("JSON");
    assert_eq!(info["complete"], true, "{info}");
    let count = |topic: &str| channel_messages(&info, topic);
    assert_eq!(count("sweep"), 8, "four jobs and four results: {info}");
    assert_eq!(count("diagnosis"), 4 * 43, "{info}");
    assert!(count("ecg") >= 4, "{info}");
    demo_bag_shows_every_heart(&repo_root().join("bags/demo.mcap"));
    demo_ecgs_are_clinical(&repo_root().join("bags/demo-sweep/jobs"));
}

/// Reads the demo's bag with Python's mcap + mcap-ros2-support only (CDR decoded from the
/// schemas in the file): every message decodes, and each message of a worker is put in the
/// job that worker was running when it published it (the sweep topic's assignments and
/// reports, by the publishers' clocks), with nothing from cardiotwin.
const PY_DEMO_BAG: &str = r#"
import json, sys
from collections import defaultdict
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

windows, heart, views, decoded = [], [], defaultdict(int), 0
with open(sys.argv[1], "rb") as f:
    reader, cdr, decoders = make_reader(f), DecoderFactory(), {}
    for schema, channel, message in reader.iter_messages():
        decoded += 1
        if channel.message_encoding == "json":
            json.loads(message.data)
            views[channel.topic] += 1
            continue
        if schema.id not in decoders:
            decoders[schema.id] = cdr.decoder_for("cdr", schema)
        m = decoders[schema.id](message.data)
        h = m.header
        if channel.topic == "/cardiotwin/sweep":
            spec = json.loads(m.spec_json)
            if m.action == "job":
                windows.append({"job": spec["job"]["id"], "worker": spec["worker"],
                                "from": h.wall_time_ns, "to": None})
            elif m.action == "result":
                for w in reversed(windows):
                    if w["job"] == spec["job_id"] and w["worker"] == spec["worker"] and w["to"] is None:
                        w["to"] = h.wall_time_ns
                        break
        elif channel.topic in ("/cardiotwin/anatomy", "/cardiotwin/electrodes",
                               "/cardiotwin/activation", "/cardiotwin/vm"):
            n = len(m.ijk) // 3 if channel.topic == "/cardiotwin/anatomy" else None
            heart.append((channel.topic, h.source_node, h.wall_time_ns, n))
jobs = defaultdict(lambda: defaultdict(int))
cells = {}
for topic, source, t, n in heart:
    owner = [w for w in windows if w["worker"] == source and w["from"] <= t
             and (w["to"] is None or t <= w["to"])]
    job = owner[-1]["job"] if owner else "none"
    jobs[job][topic.rsplit("/", 1)[1]] += 1
    if n is not None:
        cells[job] = n
print(json.dumps({"decoded": decoded, "jobs": jobs, "cells": cells, "views": views}))
"#;

/// Issue 25: every job's heart reached the recorder, tagged with its job, and decodes.
fn demo_bag_shows_every_heart(bag: &std::path::Path) {
    let Some(mut py) = common::python_with_bag_readers() else {
        return;
    };
    let o = py
        .args(["-c", PY_DEMO_BAG])
        .arg(bag)
        .output()
        .expect("python runs");
    assert!(o.status.success(), "python mcap: {}", stderr_of(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON from python");
    let jobs = &v["jobs"];
    assert!(jobs.get("none").is_none(), "heart messages of no job: {v}");
    for job in [
        "female_healthy",
        "female_ischemia-anteroseptal",
        "male_healthy",
        "male_ischemia-anteroseptal",
    ] {
        let j = &jobs[job];
        for (topic, n) in [("anatomy", 1), ("electrodes", 1), ("activation", 1)] {
            assert_eq!(j[topic], n, "{job} {topic}: {v}");
        }
        // A frame every 20 ms of the 450 ms beat, and the last one.
        assert_eq!(j["vm"], 24, "{job} vm frames: {v}");
    }
    assert_ne!(
        v["cells"]["female_healthy"], v["cells"]["male_healthy"],
        "{v}"
    );
    assert!(
        v["views"]["/cardiotwin/heart"].as_u64() >= Some(4 * 24),
        "{v}"
    );
    assert!(
        v["views"]["/cardiotwin/electrodes_scene"].as_u64() >= Some(4),
        "{v}"
    );
}

/// The demo's ECGs against clinical and published values (issue 21; docs/science.md 4 and 7):
/// healthy QRS 70-100 ms with the female shorter (paper: 71.6 vs 79.7 ms), V2-V4 QRS 0.8-3 mV
/// peak to peak in the named clinical scale, the sign checks of a normal activation, no
/// STEMI in a healthy heart, and in anteroseptal ischemia ST elevation of 0.1-0.5 mV in V2-V4
/// of the male baseline and the STEMI criteria met in some placements of both hearts.
fn demo_ecgs_are_clinical(jobs: &std::path::Path) {
    let job = |name: &str| -> serde_json::Value {
        let text = std::fs::read_to_string(jobs.join(format!("{name}.json"))).expect("job file");
        serde_json::from_str(&text).expect("job JSON")
    };
    let baseline = |j: &serde_json::Value| j["sets"][0].clone();
    let lead = |set: &serde_json::Value, name: &str| -> serde_json::Value {
        set["leads"]
            .as_array()
            .and_then(|l| l.iter().find(|l| l["lead"] == name).cloned())
            .unwrap_or_else(|| panic!("lead {name}"))
    };
    let median_qrs = |j: &serde_json::Value| {
        let mut q: Vec<f64> = baseline(j)["leads"]
            .as_array()
            .expect("leads")
            .iter()
            .filter_map(|l| l["qrs_duration_ms"].as_f64())
            .collect();
        q.sort_by(f64::total_cmp);
        assert_eq!(q.len(), 12, "every lead delineated");
        0.5 * (q[5] + q[6])
    };
    // Peak to peak over the QRS and the dominant deflection (+1 up, -1 down from the onset).
    let qrs_shape = |j: &serde_json::Value, name: &str| -> (f64, f64) {
        let l = lead(&baseline(j), name);
        let on = l["qrs_onset_ms"].as_f64().expect("onset") as usize;
        let off = l["qrs_offset_ms"].as_f64().expect("offset") as usize;
        let v: Vec<f64> = j["baseline_ecg"]["leads_mv"][name]
            .as_array()
            .expect("trace")
            .iter()
            .filter_map(|x| x.as_f64())
            .collect();
        let q = &v[on..=off.min(v.len() - 1)];
        let (lo, hi) = q
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
                (a.min(x), b.max(x))
            });
        (hi - lo, if hi - q[0] > q[0] - lo { 1.0 } else { -1.0 })
    };
    let (f, m) = (job("female_healthy"), job("male_healthy"));
    for j in [&f, &m] {
        assert_eq!(j["ecg_scale"], "clinical", "{}", j["subject_id"]);
        assert_eq!(j["ecg_source"], "isotropic");
        assert_eq!(j["activation_method"], "purkinje");
        assert_eq!(j["stepping"], "multirate");
        assert!(
            j["ode_work_fraction"]
                .as_f64()
                .is_some_and(|w| w > 0.0 && w < 0.5),
            "{}",
            j["ode_work_fraction"]
        );
        let q = median_qrs(j);
        assert!(
            (70.0..=100.0).contains(&q),
            "{}: QRS {q} ms",
            j["subject_id"]
        );
        for name in ["V2", "V3", "V4"] {
            let (pp, _) = qrs_shape(j, name);
            assert!(
                (0.8..=3.0).contains(&pp),
                "{} {name}: {pp} mV",
                j["subject_id"]
            );
        }
        for (name, sign) in [("II", 1.0), ("V5", 1.0), ("V6", 1.0), ("aVR", -1.0)] {
            assert_eq!(qrs_shape(j, name).1, sign, "{} {name}", j["subject_id"]);
        }
        assert_eq!(
            j["sets"]
                .as_array()
                .map(|s| s.iter().filter(|s| s["st_elevation"] == true).count()),
            Some(0),
            "healthy STEMI in {}",
            j["subject_id"]
        );
    }
    assert!(median_qrs(&f) < median_qrs(&m), "female QRS shorter");
    // The clinical scale's fit (EcgScale::CLINICAL): the two hearts' mean V1-V6 peak to peak.
    let precordial = ["V1", "V2", "V3", "V4", "V5", "V6"];
    let mean_pp = [&f, &m]
        .iter()
        .flat_map(|j| precordial.iter().map(|n| qrs_shape(j, n).0))
        .sum::<f64>()
        / 12.0;
    assert!(
        (mean_pp / 1.5 - 1.0).abs() < 0.1,
        "mean precordial QRS {mean_pp} mV"
    );
    let male = baseline(&job("male_ischemia-anteroseptal"));
    let st = ["V2", "V3", "V4"]
        .iter()
        .filter_map(|n| lead(&male, n)["st_mv"].as_f64())
        .fold(f64::NEG_INFINITY, f64::max);
    assert!((0.1..=0.5).contains(&st), "male ischemic ST {st} mV");
    for name in ["female_ischemia-anteroseptal", "male_ischemia-anteroseptal"] {
        let stemi = job(name)["sets"]
            .as_array()
            .expect("sets")
            .iter()
            .filter(|s| s["st_elevation"] == true)
            .count();
        assert!(stemi > 0, "{name}: no placement meets the STEMI criteria");
    }
}

/// `launch_configs/distributed.toml` over Zenoh: the pipeline succeeds and an outside Zenoh
/// client connected to tcp/127.0.0.1:7447 receives the session's topics under `cardiotwin/**`.
#[test]
fn distributed_launch_serves_an_outside_zenoh_client() {
    use zenoh::Wait;
    let mut child = cardiotwin()
        .current_dir(repo_root())
        .args(["launch", "launch_configs/distributed.toml", "--json"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("launch starts");
    let stderr = child.stderr.take().expect("stderr");
    let log = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = BufReader::new(stderr).read_to_string(&mut s);
        s
    });
    // Generous: CI machines are slow and busy; the run takes about 10 s on an idle 2-core one.
    let deadline = Instant::now() + Duration::from_secs(120);
    let session = common::zenoh_client("tcp/127.0.0.1:7447", deadline);
    let sub = session
        .declare_subscriber("cardiotwin/**")
        .wait()
        .expect("subscriber");
    let mut topics = std::collections::BTreeSet::new();
    while Instant::now() < deadline && !topics.contains("diagnosis") {
        if let Ok(Some(s)) = sub.recv_timeout(Duration::from_millis(200)) {
            let key = s.key_expr().as_str().to_string();
            if let Some(t) = key.rsplit('/').next() {
                topics.insert(t.to_string());
            }
            let payload = s.payload().to_bytes();
            assert!(
                cardiotwin_msgs::peek_schema(&payload).is_ok(),
                "{key}: not a cardiotwin payload"
            );
        }
    }
    let mut out = String::new();
    child
        .stdout
        .take()
        .expect("stdout")
        .read_to_string(&mut out)
        .expect("report");
    let status = child.wait().expect("exits");
    let err = log.join().unwrap_or_default();
    assert!(status.success(), "distributed session failed: {err}");
    for t in ["vm", "ecg", "diagnosis", "status"] {
        assert!(
            topics.contains(t),
            "outside client never saw {t}: {topics:?}"
        );
    }
}

/// `cardiotwin delineate` on a CSV: the issue's JSON shape, and a malformed file refused with
/// its row and column.
#[test]
fn delineate_reads_a_csv_and_refuses_a_malformed_one() {
    let bump = |t: f64, c: f64, w: f64| (-((t - c) / w).powi(2)).exp();
    let mut csv = String::from("t_ms,I,II,V2,V3\n");
    for i in 0..600 {
        let t = f64::from(i);
        let qrs = 1.2 * bump(t, 40.0, 9.0) - 0.3 * bump(t, 58.0, 6.0);
        let st = 0.3 / (1.0 + (-(t - 62.0) / 2.0).exp()) / (1.0 + ((t - 330.0) / 15.0).exp());
        let v = qrs + 0.35 * bump(t, 300.0, 40.0);
        csv.push_str(&format!("{t},{v},{v},{},{}\n", v + st, v + st));
    }
    let good = write_temp("beat.csv", &csv);
    let o = cardiotwin()
        .arg("delineate")
        .arg("--csv")
        .arg(&good)
        .args([
            "--signal",
            "simulated",
            "--sex",
            "F",
            "--age",
            "50",
            "--json",
        ])
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", stderr_of(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    assert_eq!(j["diagnosis"]["st_elevation"], true, "{j}");
    for key in [
        "qrs_onset_ms",
        "qrs_offset_ms",
        "qrs_duration_ms",
        "t_peak_ms",
        "t_end_ms",
        "tpte_ms",
        "qt_ms",
        "st_mv",
        "t_amplitude_mv",
        "flags",
    ] {
        assert!(j["leads"]["V2"].get(key).is_some(), "V2 lacks {key}: {j}");
    }
    let bad = write_temp("bad.csv", "t_ms,I,II\n0,0.1,0.2\n1,0.1,x\n");
    let o = cardiotwin()
        .arg("delineate")
        .arg("--csv")
        .arg(&bad)
        .args(["--signal", "simulated", "--sex", "M", "--age", "60"])
        .output()
        .expect("runs");
    assert_eq!(o.status.code(), Some(1));
    let err = stderr_of(&o);
    assert!(
        err.contains("bad.csv") && err.contains("row 3") && err.contains("II"),
        "{err}"
    );
    let o = cardiotwin()
        .arg("delineate")
        .arg("--csv")
        .arg(&good)
        .args(["--signal", "simulated", "--sex", "X", "--age", "60"])
        .output()
        .expect("runs");
    assert_eq!(o.status.code(), Some(2), "a bad --sex is a usage error");
}

/// A whole recorded record: WFDB with its own lead names, a CSV whose columns are mapped with
/// --lead, every beat as CSV rows, and the errors and the closed pipe a script meets.
#[test]
fn delineate_reads_whole_recorded_records() {
    let record = concat!(env!("CARGO_MANIFEST_DIR"), "/../../data/qtdb-dev/sel100");
    let o = cardiotwin()
        .args([
            "delineate",
            "--wfdb",
            record,
            "--sex",
            "M",
            "--age",
            "69",
            "--json",
        ])
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", stderr_of(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    let d = &j["delineation"];
    assert_eq!(
        d["leads"],
        serde_json::json!(["MLII", "V5"]),
        "{}",
        d["leads"]
    );
    let beats = d["beats"].as_array().expect("beats");
    // The reference labels (.atr) hold 1134 beats in the 15 minutes.
    assert!(
        (1120..=1150).contains(&beats.len()),
        "{} beats",
        beats.len()
    );
    let qrs = beats[10]["fused"]["qrs_offset_ms"]
        .as_f64()
        .expect("QRS offset")
        - beats[10]["fused"]["qrs_onset_ms"]
            .as_f64()
            .expect("QRS onset");
    assert!((60.0..140.0).contains(&qrs), "QRS {qrs} ms");
    assert!(
        beats[10]["fused"]["p_peak_ms"].as_f64().is_some(),
        "{}",
        beats[10]
    );
    // MLII is no standard name: the diagnosis reads V5 alone until --lead II=MLII.
    let read = |j: &serde_json::Value| {
        j["diagnosis"]["thresholds_mv"]
            .as_object()
            .map(|m| m.keys().cloned().collect::<Vec<_>>())
    };
    assert_eq!(read(&j), Some(vec!["V5".to_string()]), "{}", j["diagnosis"]);
    let o = cardiotwin()
        .args([
            "delineate",
            "--wfdb",
            record,
            "--lead",
            "II=MLII",
            "--lead",
            "V5=V5",
        ])
        .args(["--sex", "M", "--age", "69", "--json"])
        .output()
        .expect("runs");
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    assert_eq!(j["delineation"]["leads"], serde_json::json!(["II", "V5"]));
    assert_eq!(j["diagnosis"]["st_elevation"], false, "{}", j["diagnosis"]);
    assert_eq!(read(&j), Some(vec!["II".to_string(), "V5".to_string()]));

    // A CSV with its own column names, 500 Hz: a 1 Hz train of QRS-like bumps with T waves.
    let bump = |t: f64, c: f64, w: f64| (-((t - c) / w).powi(2)).exp();
    let mut csv = String::from("t_ms,MLII,resp\n");
    for i in 0..5000 {
        let t = f64::from(i) * 2.0;
        let ph = t % 1000.0;
        let v = 0.12 * bump(ph, 300.0, 20.0) + 1.2 * bump(ph, 450.0, 8.0)
            - 0.25 * bump(ph, 470.0, 6.0)
            + 0.3 * bump(ph, 700.0, 45.0);
        csv.push_str(&format!("{t},{v},{}\n", (t / 3000.0).sin()));
    }
    let path = write_temp("strip.csv", &csv);
    let o = cardiotwin()
        .arg("delineate")
        .arg("--csv")
        .arg(&path)
        .args(["--lead", "II=MLII", "--beats", "csv"])
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", stderr_of(&o));
    assert!(
        stderr_of(&o).contains("resp"),
        "the unread column is named: {}",
        stderr_of(&o)
    );
    let out = String::from_utf8_lossy(&o.stdout);
    let rows: Vec<&str> = out.lines().collect();
    assert!(
        rows[0].starts_with("beat,r_peak_ms,rr_ms,p_onset_ms"),
        "{out}"
    );
    assert!((8..=11).contains(&(rows.len() - 1)), "{out}");
    let rr: f64 = rows[3]
        .split(',')
        .nth(2)
        .and_then(|v| v.parse().ok())
        .expect("rr");
    assert!((rr - 1000.0).abs() < 5.0, "{out}");

    let o = cardiotwin()
        .arg("delineate")
        .arg("--csv")
        .arg(&path)
        .args(["--lead", "II=ECG1"])
        .output()
        .expect("runs");
    assert_eq!(o.status.code(), Some(1));
    assert!(
        stderr_of(&o).contains("ECG1") && stderr_of(&o).contains("strip.csv"),
        "{}",
        stderr_of(&o)
    );
    let o = cardiotwin()
        .args(["delineate", "--wfdb", record, "--lead", "II"])
        .output()
        .expect("runs");
    assert!(stderr_of(&o).contains("NAME=COLUMN"), "{}", stderr_of(&o));
    // A record with no beat says so.
    let mut flat = String::from("t_ms,II\n");
    for i in 0..3000 {
        flat.push_str(&format!("{i},0.01\n"));
    }
    let o = cardiotwin()
        .arg("delineate")
        .arg("--csv")
        .arg(write_temp("flat.csv", &flat))
        .output()
        .expect("runs");
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr_of(&o).contains("no beat found"), "{}", stderr_of(&o));
    // A reader that closes the pipe early ends the command quietly, without a panic.
    let mut child = cardiotwin()
        .args(["delineate", "--wfdb", record, "--beats", "jsonl"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawns");
    drop(child.stdout.take());
    let o = child.wait_with_output().expect("waits");
    assert!(o.status.success(), "{}", stderr_of(&o));
    assert!(!stderr_of(&o).contains("panicked"), "{}", stderr_of(&o));
}

/// `cardiotwin cell` prints the issue's biomarker keys; `--trace` writes the last beat.
#[test]
fn cell_prints_biomarkers_and_writes_the_trace() {
    let trace = write_temp("ms-trace.csv", "");
    let o = cardiotwin()
        .args([
            "cell", "--model", "ms", "--bcl", "1000", "--beats", "3", "--dt", "0.02", "--json",
            "--trace",
        ])
        .arg(&trace)
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", stderr_of(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    for key in [
        "apd90_ms",
        "apd50_ms",
        "apd40_ms",
        "rmp_mv",
        "vpeak_mv",
        "dvdt_max_v_per_s",
        "cai_diastolic_nm",
        "cai_peak_nm",
    ] {
        assert!(j[key].is_number(), "{key} missing: {j}");
    }
    assert!(
        j["apd90_ms"].as_f64().unwrap_or(0.0) > j["apd50_ms"].as_f64().unwrap_or(f64::MAX),
        "{j}"
    );
    let csv = std::fs::read_to_string(&trace).expect("trace written");
    assert!(
        csv.starts_with("t_ms,v_mv,cai_nm\n") && csv.lines().count() > 1000,
        "trace too short"
    );
    let o = cardiotwin()
        .args(["cell", "--model", "tt07-epi"])
        .output()
        .expect("runs");
    assert_eq!(o.status.code(), Some(1));
    assert!(
        stderr_of(&o).contains("--model tt07-epi"),
        "{}",
        stderr_of(&o)
    );
}

/// `cardiotwin bench niederer` prints P1..P9 in the issue's JSON shape (coarse case: fast).
#[test]
fn niederer_bench_prints_the_nine_points() {
    let o = cardiotwin()
        .args(["bench", "niederer", "--dx", "0.5", "--dt", "0.05", "--json"])
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", stderr_of(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    for p in 1..=9 {
        assert!(
            j["points"][format!("P{p}")].is_number(),
            "P{p} missing: {j}"
        );
    }
    for k in ["cells", "steps", "wall_s", "cell_steps_per_s"] {
        assert!(j[k].is_number(), "{k} missing: {j}");
    }
    let p1 = j["points"]["P1"].as_f64().unwrap_or(f64::NAN);
    let p8 = j["points"]["P8"].as_f64().unwrap_or(f64::NAN);
    assert!(
        p1 < p8,
        "the far corner activates after the stimulus corner: {j}"
    );
}

/// `cardiotwin bench subject`: DTI004 with its own electrodes against its clinical QRS (coarse
/// and short here: the benchmark's figures are docs/demo.md's), and its bad inputs named.
#[test]
fn subject_bench_holds_dti004_to_its_clinical_qrs() {
    let o = cardiotwin()
        .current_dir(repo_root())
        .args([
            "bench",
            "subject",
            "--set",
            "anatomy.spacing_mm=4",
            "--set",
            "solver.duration_ms=200",
            "--json",
        ])
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", stderr_of(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    assert_eq!(j["subject_id"], "DTI004", "{j}");
    assert_eq!(j["recorded_qrs_ms"].as_f64(), Some(89.0), "{j}");
    let leads = j["leads"].as_array().expect("leads");
    let names: Vec<&str> = leads.iter().filter_map(|l| l["lead"].as_str()).collect();
    assert_eq!(names, ["I", "II", "V1", "V2", "V3", "V4", "V5", "V6"]);
    for l in leads {
        let r = l["correlation"].as_f64().unwrap_or(f64::NAN);
        assert!((-1.0..=1.0).contains(&r), "{l}");
        assert_eq!(l["window_samples"].as_u64(), Some(89), "{l}");
    }
    // The subject's own V1 is S-dominant and its V6 R-dominant.
    assert_eq!(leads[2]["recorded_dominant"], "negative");
    assert_eq!(leads[7]["recorded_dominant"], "positive");
    let matching = leads
        .iter()
        .filter(|l| {
            l["simulated_dominant"] == l["recorded_dominant"]
                && l["simulated_net"] == l["recorded_net"]
        })
        .count() as u64;
    assert_eq!(j["leads_matching"].as_u64(), Some(matching), "{j}");
    assert!(j["cells"].as_u64().unwrap_or(0) > 1000, "{j}");

    let o = cardiotwin()
        .current_dir(repo_root())
        .args(["bench", "subject", "--subject", "/nonexistent/dti004"])
        .output()
        .expect("runs");
    assert!(!o.status.success());
    assert!(
        stderr_of(&o).contains("/nonexistent/dti004/DTI004_clinical_qrs_ecg.csv"),
        "{}",
        stderr_of(&o)
    );
    let o = cardiotwin()
        .current_dir(repo_root())
        .args(["bench", "subject", "--set", "spacing_mm=4"])
        .output()
        .expect("runs");
    assert!(!o.status.success());
    assert!(
        stderr_of(&o).contains("--set \"spacing_mm=4\""),
        "{}",
        stderr_of(&o)
    );
}

/// `cardiotwin anatomy`: a parametric heart with an anteroseptal zone, exported to VTK.
#[test]
fn anatomy_builds_a_heart_with_a_zone_and_exports_vtk() {
    let vtk = write_temp("heart.vtk", "");
    let o = cardiotwin()
        .args([
            "anatomy",
            "--subject",
            "male",
            "--spacing-mm",
            "3",
            "--zone",
            "anteroseptal",
            "--zone-fraction",
            "0.2",
            "--json",
            "--vtk",
        ])
        .arg(&vtk)
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", stderr_of(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    assert_eq!(j["sex"], "M");
    let cells = j["cells"].as_f64().unwrap_or(0.0);
    let zone = j["border_zone_cells"].as_f64().unwrap_or(0.0)
        + j["infarct_core_cells"].as_f64().unwrap_or(0.0);
    assert!(
        (zone / cells - 0.2).abs() < 0.01,
        "zone fraction {}",
        zone / cells
    );
    let head = std::fs::read(&vtk).expect("vtk written");
    assert!(
        head.starts_with(b"# vtk DataFile Version"),
        "not a legacy VTK file"
    );
    let o = cardiotwin()
        .args(["anatomy", "--subject", "dti004:/nonexistent"])
        .output()
        .expect("runs");
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr_of(&o).contains("/nonexistent"), "{}", stderr_of(&o));
}

/// `cardiotwin param list/set` against a running session: declarations with units and
/// ranges, an accepted change with when it applies, a refused one with the reason.
#[test]
fn param_list_and_set_reach_running_nodes() {
    let p = write_temp(
        "params.toml",
        r#"[session]
name = "paramtest"
timeout_s = 90.0

[[node]]
name = "anatomy"
kind = "anatomy"
[node.params]
spacing_mm = 4.0

[[node]]
name = "solver"
kind = "solver"
role = "task"
[node.params]
wait_for = "nobody"
"#,
    );
    let mut launcher = cardiotwin()
        .arg("launch")
        .arg(&p)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("launch");
    let bus = ["--session", "paramtest", "--transport", "iceoryx2"];
    let deadline = Instant::now() + Duration::from_secs(60);
    let listed = loop {
        let o = cardiotwin()
            .args(["param", "list", "--json"])
            .args(bus)
            .output()
            .expect("runs");
        let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap_or_default();
        if j.get("anatomy").is_some() && j.get("solver").is_some() {
            break j;
        }
        assert!(
            Instant::now() < deadline,
            "nodes never listed: {}",
            stderr_of(&o)
        );
    };
    let spacing = listed["anatomy"]["params"]
        .as_array()
        .and_then(|a| a.iter().find(|d| d["name"] == "spacing_mm"))
        .cloned()
        .unwrap_or_default();
    assert_eq!(spacing["value_json"], "4.0");
    assert_eq!(spacing["unit"], "mm");
    assert_eq!(spacing["applies_at"], "next_step");

    let o = cardiotwin()
        .args(["param", "set", "anatomy", "spacing_mm", "99", "--json"])
        .args(bus)
        .output()
        .expect("runs");
    assert_eq!(o.status.code(), Some(1), "out of range must be refused");
    let ack: serde_json::Value = serde_json::from_slice(&o.stdout).expect("ack JSON");
    assert!(
        ack["reason"]
            .as_str()
            .unwrap_or("")
            .contains("above the maximum 5"),
        "{ack}"
    );

    let o = cardiotwin()
        .args(["param", "set", "anatomy", "subject", "male"])
        .args(bus)
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", stderr_of(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("accepted, applies at next_step"));
    let o = cardiotwin()
        .args(["param", "get", "anatomy", "subject"])
        .args(bus)
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", stderr_of(&o));
    assert_eq!(String::from_utf8_lossy(&o.stdout).trim(), "\"male\"");
    let o = cardiotwin()
        .args(["param", "get", "anatomy", "spacing"])
        .args(bus)
        .output()
        .expect("runs");
    assert_eq!(o.status.code(), Some(1));
    assert!(
        stderr_of(&o).contains("has no parameter \"spacing\" (it has: zone, stage"),
        "{}",
        stderr_of(&o)
    );

    let o = cardiotwin()
        .args(["param", "set", "nosuch", "x", "1", "--timeout-s", "1.5"])
        .args(bus)
        .output()
        .expect("runs");
    assert_eq!(o.status.code(), Some(1));
    assert!(
        stderr_of(&o).contains("no node \"nosuch\""),
        "{}",
        stderr_of(&o)
    );

    let _ = Command::new("kill")
        .args(["-TERM", &launcher.id().to_string()])
        .status();
    let status = launcher.wait().expect("launcher exits");
    assert_eq!(status.code(), Some(130), "interrupted session");
}

/// A remote solver computes the ECGs itself (`ecg = "inline"`) and ships no Vm fields: the
/// pipeline without an ecg node still ends in a diagnosis of every electrode set.
#[test]
fn solver_with_inline_ecg_feeds_the_diagnosis_without_vm_frames() {
    let p = write_temp("inline.toml", &common::inline_ecg_launch("inlinetest", ""));
    let o = cardiotwin().arg("launch").arg(&p).output().expect("runs");
    let err = stderr_of(&o);
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains("[solver]") && err.contains("lead fields built"),
        "the solver built the lead fields: {err}"
    );
    assert!(err.contains("of 1 electrode placements"), "{err}");
}

/// A parameter set from another process changes the running solver: conductivity x4 from the
/// next beat on, and the wave that followed crosses the heart in much less time than the one
/// before the change.
#[test]
fn a_live_conductivity_change_speeds_up_the_next_beats() {
    use cardiotwin_msgs::ActivationMap;
    use cardiotwin_runtime::bus::IceoryxTransport;
    use cardiotwin_runtime::{
        NodeContext, NodeOptions, NodeProgress, NodeState, ShutdownFlag, TransportKind,
    };
    let session = format!("condtest{}", std::process::id());
    let p = write_temp(
        "conductivity.toml",
        &format!(
            r#"[session]
name = "{session}"
timeout_s = 240.0

[[node]]
name = "anatomy"
kind = "anatomy"
[node.params]
spacing_mm = 3.0
# The tissue, not a Purkinje schedule, carries the wave: that is what the conductivity speeds.
activation = "fast_layer"

[[node]]
name = "solver"
kind = "solver"
role = "task"
[node.params]
model = "ms"
beats = 3
bcl_ms = 1000.0
dt_ms = 0.02
cv_calibration = "cable"
publish_vm = false
wait_for = "tester"
"#
        ),
    );
    let mut launcher = cardiotwin()
        .arg("launch")
        .arg(&p)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("launch");
    let transport =
        std::sync::Arc::new(IceoryxTransport::new(&format!("{session}-tester")).expect("iceoryx2"));
    let mut opts = NodeOptions::new(&session, TransportKind::Iceoryx2);
    opts.name = Some("tester".into());
    let mut ctx = NodeContext::new(transport, &opts, "test", vec![], ShutdownFlag::default())
        .expect("tester node");
    let mut maps = ctx.bus.subscriber::<ActivationMap>().expect("subscriber");
    ctx.report(NodeState::Running, NodeProgress::default())
        .expect("report");
    let deadline = Instant::now() + Duration::from_secs(200);
    let mut median_ms = Vec::new();
    while median_ms.len() < 3 {
        assert!(Instant::now() < deadline, "only {} maps", median_ms.len());
        let _ = ctx.tick(NodeProgress::default, Duration::from_millis(500));
        let Some(m) = maps.recv(Duration::from_millis(200)).expect("recv") else {
            continue;
        };
        let start = f64::from(m.beat) * 1000.0;
        let mut t: Vec<f64> = m
            .activation_ms
            .iter()
            .map(|&a| f64::from(a) - start)
            .filter(|a| a.is_finite() && *a >= 0.0)
            .collect();
        t.sort_by(f64::total_cmp);
        assert!(
            t.len() > m.activation_ms.len() / 2,
            "beat {} did not conduct",
            m.beat
        );
        median_ms.push(t[t.len() / 2]);
        if m.beat == 0 {
            let o = cardiotwin()
                .args(["param", "set", "solver", "conductivity_scale", "4"])
                .args(["--session", &session, "--transport", "iceoryx2"])
                .output()
                .expect("param set");
            assert!(o.status.success(), "{}", stderr_of(&o));
            assert!(
                String::from_utf8_lossy(&o.stdout).contains("applies at next_beat"),
                "{}",
                String::from_utf8_lossy(&o.stdout)
            );
        }
    }
    let status = launcher.wait().expect("launcher exits");
    let mut log = String::new();
    let _ = launcher
        .stderr
        .take()
        .map(|mut e| e.read_to_string(&mut log));
    assert!(status.success(), "{log}");
    assert!(log.contains("conductivity x4 from"), "{log}");
    eprintln!("median activation time per beat, ms: {median_ms:?}");
    // Conduction velocity grows about as sqrt(sigma): half the time at x4.
    assert!(
        median_ms[2] < 0.75 * median_ms[0],
        "median activation per beat {median_ms:?}"
    );
}

/// Every launch file shipped in launch_configs/ loads: valid TOML, known node kinds.
#[test]
fn every_shipped_launch_file_loads() {
    let dir = common::repo_root().join("launch_configs");
    let mut loaded = Vec::new();
    for e in std::fs::read_dir(&dir).expect("launch_configs") {
        let p = e.expect("entry").path();
        let text = std::fs::read_to_string(&p).expect("readable");
        // Sweep and study files live beside the launch files; only launch files have [session].
        if !text.lines().any(|l| l.trim() == "[session]") {
            continue;
        }
        cardiotwin_launcher::LaunchFile::load(&p, cardiotwin::NODE_KINDS)
            .unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        loaded.push(p.file_name().map(|n| n.to_string_lossy().into_owned()));
    }
    assert!(loaded.contains(&Some("ros2.toml".into())), "{loaded:?}");
    assert!(loaded.contains(&Some("demo.toml".into())), "{loaded:?}");
}
