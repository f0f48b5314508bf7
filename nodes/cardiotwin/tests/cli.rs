//! The `cardiotwin` binary end to end: real node processes over real transports.

use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

fn cardiotwin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_cardiotwin"));
    c.env("RUST_LOG", "info");
    c
}

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn write_temp(name: &str, text: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("cardiotwin-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let p = dir.join(name);
    std::fs::write(&p, text).expect("write launch file");
    p
}

fn stderr_of(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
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
    let mut child = cardiotwin()
        .arg("launch")
        .arg(&p)
        .arg("--json")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("launch starts");
    let stderr = child.stderr.take().expect("stderr");
    let (tx, rx) = std::sync::mpsc::channel::<String>();
    let reader = std::thread::spawn(move || {
        for l in BufReader::new(stderr).lines().map_while(Result::ok) {
            let _ = tx.send(l);
        }
    });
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
            if l.contains("node \"solver\" (task solver) started, pid ") {
                solver_pid = l.rsplit(' ').next().and_then(|p| p.parse::<i32>().ok());
            }
            solver_waiting |= l.starts_with("[solver]") && l.contains("waiting for");
            log.push(l);
        }
    }
    let pid = solver_pid.expect("pid");
    let status = Command::new("kill")
        .args(["-KILL", &pid.to_string()])
        .status()
        .expect("kill runs");
    assert!(status.success());
    let mut out = String::new();
    child
        .stdout
        .take()
        .expect("stdout")
        .read_to_string(&mut out)
        .expect("report");
    let code = child.wait().expect("launcher exits");
    let _ = reader.join();
    log.extend(rx.try_iter());
    assert_eq!(code.code(), Some(1), "session must fail: {log:#?}");
    let report: serde_json::Value = serde_json::from_str(&out).expect("JSON report");
    assert_eq!(report["outcome"]["node"], "solver", "{report}");
    assert!(
        report["outcome"]["reason"]
            .as_str()
            .unwrap_or("")
            .contains("signal 9 (SIGKILL)"),
        "{report}"
    );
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

/// The demo: every node a real process over iceoryx2, a parametric heart, 43 electrode sets.
#[test]
fn demo_runs_the_pipeline_end_to_end() {
    let o = cardiotwin()
        .current_dir(repo_root())
        .args(["demo", "--json"])
        .output()
        .expect("demo runs");
    let err = stderr_of(&o);
    assert!(o.status.success(), "demo failed: {err}");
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
    let mut config = zenoh::Config::default();
    for (k, v) in [
        ("mode", "\"client\""),
        ("connect/endpoints", "[\"tcp/127.0.0.1:7447\"]"),
        ("listen/endpoints", "[]"),
        ("scouting/multicast/enabled", "false"),
    ] {
        config.insert_json5(k, v).expect("config");
    }
    let stderr = child.stderr.take().expect("stderr");
    let log = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = BufReader::new(stderr).read_to_string(&mut s);
        s
    });
    // Generous: CI machines are slow and busy; the run takes about 10 s on an idle 2-core one.
    let deadline = Instant::now() + Duration::from_secs(120);
    let session = loop {
        match zenoh::open(config.clone()).wait() {
            Ok(s) => break s,
            Err(e) => {
                assert!(Instant::now() < deadline, "could not reach 7447: {e}");
                std::thread::sleep(Duration::from_millis(100));
            }
        }
    };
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
