//! The launcher itself dies (SIGKILL, so it can clean up nothing): its nodes must not run on
//! as orphans. The test runs a launcher in a separate process, this same test binary
//! re-executed into the ignored helper test below.

mod common;

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use cardiotwin_launcher::{LogSink, RunOptions, run_session};

const HELPER: &str = "launcher_process_for_the_orphan_test";

#[test]
#[ignore = "a launcher process, started by nodes_are_stopped_when_the_launcher_itself_is_killed"]
fn launcher_process_for_the_orphan_test() {
    let launch = common::launch(
        r#"
[session]
name = "orphans"

[[node]]
name = "victim"
kind = "fixture"
role = "task"
params.sh = "echo pid=$$; exec sleep 30"
"#,
    );
    let opts = RunOptions {
        log: LogSink::Stderr,
        ..RunOptions::default()
    };
    let _ = run_session(&launch, &common::sh, &opts);
}

#[test]
fn nodes_are_stopped_when_the_launcher_itself_is_killed() {
    let exe = std::env::current_exe().expect("test binary path");
    let mut launcher = Command::new(exe)
        .args([
            HELPER,
            "--exact",
            "--ignored",
            "--nocapture",
            "--test-threads=1",
        ])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start the launcher process");
    let stderr = launcher.stderr.take().expect("piped");
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            if let Some(pid) = line.strip_prefix("[victim] pid=") {
                let _ = tx.send(pid.trim().parse::<u32>().ok());
                return;
            }
        }
        let _ = tx.send(None);
    });
    let node = rx.recv_timeout(Duration::from_secs(10));
    let _ = launcher.kill();
    let _ = launcher.wait();
    let node = node
        .expect("the launcher process reported its node in time")
        .expect("a pid");
    assert!(
        common::eventually_gone(node),
        "node {node} outlived its launcher"
    );
}
