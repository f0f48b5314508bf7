//! Fault injection end to end: every node kind of the streaming pipeline SIGKILLed in the
//! middle of a run. The launcher reports which node died and how, stops the others, and fails
//! the session; the recorder's bag is complete when another node died (it was stopped with
//! SIGTERM and finished it), and readable and repairable when the recorder itself was killed.

mod common;

use std::io::Read;
use std::process::Command;
use std::time::{Duration, Instant};

use common::{cardiotwin, repo_root, spawn_logged, stderr_of, temp_dir, write_temp};

/// The pipeline at 4 mm with Mitchell-Schaeffer cells and enough beats to be killed mid-run.
fn launch_file(session: &str, bag: &str) -> String {
    format!(
        r#"[session]
name = "{session}"
transport = "iceoryx2"
shutdown_grace_s = 5.0
timeout_s = 120.0

[[node]]
name = "anatomy"
kind = "anatomy"
role = "service"
[node.params]
subject = "female"
spacing_mm = 4.0

[[node]]
name = "electrodes"
kind = "electrodes"
role = "service"

[[node]]
name = "solver"
kind = "solver"
role = "task"
[node.params]
model = "ms"
beats = 40
bcl_ms = 600.0
wait_for = "ecg,diagnosis,recorder"

[[node]]
name = "ecg"
kind = "ecg"
role = "task"

[[node]]
name = "diagnosis"
kind = "diagnosis"
role = "task"

[[node]]
name = "recorder"
kind = "recorder"
role = "service"
[node.params]
bag = "{bag}"
"#
    )
}

fn bag_info(path: &std::path::Path) -> serde_json::Value {
    let o = cardiotwin()
        .args(["bag", "info", "--json"])
        .arg(path)
        .output()
        .expect("bag info runs");
    assert!(
        o.status.success(),
        "bag info {}: {}",
        path.display(),
        stderr_of(&o)
    );
    serde_json::from_slice(&o.stdout).expect("JSON")
}

/// Launches the pipeline, SIGKILLs `victim` once ECG is flowing, and checks the outcome.
fn kill_mid_run(victim: &str) {
    let session = format!("fault{}{}", victim.replace('-', ""), std::process::id());
    let dir = temp_dir("faults");
    let bag = dir.join(format!("{victim}.mcap"));
    let _ = std::fs::remove_file(&bag);
    let file = write_temp(
        "faults",
        &format!("{victim}.toml"),
        &launch_file(&session, &bag.display().to_string()),
    );
    // A subscriber of the session's ECG: the fault comes once ECG has reached it.
    let transport = std::sync::Arc::new(
        cardiotwin_runtime::bus::IceoryxTransport::new(&format!("{session}-test"))
            .expect("iceoryx2"),
    );
    let bus = cardiotwin_runtime::Bus::new(transport, &session, "test").expect("bus");
    let mut ecg: cardiotwin_runtime::Subscriber<cardiotwin_msgs::EcgBlock> =
        bus.subscriber().expect("ecg subscriber");
    let mut launch = cardiotwin();
    launch
        .current_dir(repo_root())
        .arg("launch")
        .arg(&file)
        .arg("--json");
    let (mut child, rx) = spawn_logged(launch);
    let deadline = Instant::now() + Duration::from_secs(90);
    let mut log = Vec::new();
    let mut pid = None;
    let mut ecg_seen = false;
    let started = format!("node \"{victim}\" (");
    while !(ecg_seen && pid.is_some()) {
        assert!(
            Instant::now() < deadline,
            "{victim}: the run never got going: {log:#?}"
        );
        ecg_seen |= ecg.recv(Duration::from_millis(20)).ok().flatten().is_some();
        while let Ok(l) = rx.try_recv() {
            if l.contains(&started) && l.contains(" started, pid ") {
                pid = l.rsplit(' ').next().and_then(|p| p.parse::<i32>().ok());
            }
            log.push(l);
        }
    }
    let pid = pid.expect("pid");
    let status = Command::new("kill")
        .args(["-KILL", &pid.to_string()])
        .status()
        .expect("kill runs");
    assert!(status.success(), "{victim}: kill");
    drop(ecg);
    let mut out = String::new();
    child
        .stdout
        .take()
        .expect("stdout")
        .read_to_string(&mut out)
        .expect("report");
    let code = child.wait().expect("launcher exits");
    log.extend(rx.iter());
    assert_eq!(
        code.code(),
        Some(1),
        "{victim}: the session must fail: {log:#?}"
    );
    let report: serde_json::Value = serde_json::from_str(&out).expect("JSON report");
    assert_eq!(report["outcome"]["node"], victim, "{report}");
    assert!(
        report["outcome"]["reason"]
            .as_str()
            .unwrap_or("")
            .contains("signal 9 (SIGKILL)"),
        "{report}"
    );
    let nodes = report["nodes"].as_array().cloned().unwrap_or_default();
    for n in &nodes {
        assert!(
            n["name"] == victim || n["exit"]["kind"] != "killed" || n["stop_requested"] == true,
            "{victim}: only the victim dies unasked: {report}"
        );
    }
    let info = bag_info(&bag);
    if victim == "recorder" {
        assert_eq!(info["complete"], false, "{info}");
        let repaired = dir.join("recorder-repaired.mcap");
        let o = cardiotwin()
            .args(["bag", "repair", "--json"])
            .arg(&bag)
            .arg(&repaired)
            .output()
            .expect("repair runs");
        assert!(o.status.success(), "repair: {}", stderr_of(&o));
        let rep: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
        assert!(rep["messages_recovered"].as_u64() > Some(0), "{rep}");
        assert_eq!(bag_info(&repaired)["complete"], true);
    } else {
        assert_eq!(
            info["complete"], true,
            "{victim}: the recorder finished the bag: {info}"
        );
        assert!(
            common::channel_messages(&info, "ecg") > 0,
            "{victim}: ECG up to the fault is in the bag: {info}"
        );
    }
}

#[test]
fn each_node_kind_killed_mid_run_is_reported_and_the_bag_survives() {
    for victim in [
        "anatomy",
        "electrodes",
        "solver",
        "ecg",
        "diagnosis",
        "recorder",
    ] {
        kill_mid_run(victim);
    }
}
