//! Fault injection end to end: every node kind of the streaming pipeline SIGKILLed in the
//! middle of a run. The launcher reports which node died and how, stops the others, and fails
//! the session; the recorder's bag is complete when another node died (it was stopped with
//! SIGTERM and finished it), and readable and repairable when the recorder itself was killed.

mod common;

use std::time::{Duration, Instant};

use common::{
    assert_sigkilled, cardiotwin, launch_outcome, repo_root, sigkill, spawn_logged, started_pid,
    stderr_of, temp_dir, write_temp,
};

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
    let (child, rx) = spawn_logged(launch);
    let deadline = Instant::now() + Duration::from_secs(90);
    let mut log = Vec::new();
    let mut pid = None;
    // A few blocks, not one: a publisher killed with SIGKILL takes its shared memory along,
    // so a block the recorder had not yet taken would vanish with it.
    let mut ecg_seen = 0;
    while !(ecg_seen >= 3 && pid.is_some()) {
        assert!(
            Instant::now() < deadline,
            "{victim}: the run never got going: {log:#?}"
        );
        if ecg.recv(Duration::from_millis(20)).ok().flatten().is_some() {
            ecg_seen += 1;
        }
        while let Ok(l) = rx.try_recv() {
            pid = pid.or(started_pid(&l, victim));
            log.push(l);
        }
    }
    sigkill(pid.expect("pid"));
    drop(ecg);
    let (code, report) = launch_outcome(child, rx, &mut log);
    assert_eq!(code, Some(1), "{victim}: the session must fail: {log:#?}");
    assert_sigkilled(&report, victim);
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
