//! Supervision with real processes: `sh -c` fixture nodes that finish, crash, get killed,
//! ignore SIGTERM, leave helpers behind, or flood their output.

mod common;

use std::process::Command;
use std::sync::atomic::Ordering;
use std::time::Duration;

use cardiotwin_launcher::{ExitKind, LaunchError, NodeSpec, Role, SessionOutcome};
use common::{eventually_gone, number_after, reaped, run, start, start_with};

/// A service that stops cleanly on SIGTERM and says so.
const POLITE_SERVICE: &str =
    "trap 'echo svc-stopping; exit 0' TERM; echo svc-up; while :; do sleep 0.05; done";

/// A service that ignores SIGTERM (its `sleep`s inherit the ignored disposition too).
const STUBBORN_SERVICE: &str = "trap '' TERM; echo stubborn-up; while :; do sleep 0.05; done";

fn assert_all_gone_and_reaped(report: &cardiotwin_launcher::SessionReport) {
    for n in &report.nodes {
        assert!(
            eventually_gone(n.pid),
            "node {} (pid {}) still exists",
            n.name,
            n.pid
        );
        assert!(
            reaped(n.pid),
            "node {} (pid {}) left a zombie",
            n.name,
            n.pid
        );
    }
}

#[test]
fn good_session_of_two_tasks_and_a_service_succeeds_and_stops_the_service() {
    let done = run(&format!(
        r#"
[session]
name = "good"
shutdown_grace_s = 3.0

[[node]]
name = "svc"
kind = "fixture"
params.sh = "{POLITE_SERVICE}"

[[node]]
name = "a"
kind = "fixture"
role = "task"
params.sh = "echo a-start; sleep 0.2; echo a-done"

[[node]]
name = "b"
kind = "fixture"
role = "task"
params.sh = "echo b-start; sleep 0.4; echo b-done"
"#
    ));
    let report = done.report();
    assert_eq!(report.outcome, SessionOutcome::Succeeded, "{}", done.log);
    assert_eq!(report.exit_code(), 0);
    assert_eq!(report.nodes.len(), 3);
    for task in ["a", "b"] {
        let n = report.node(task).expect("task in report");
        assert_eq!(n.exit, ExitKind::Code(0));
        assert_eq!(n.role, Role::Task);
        assert!(!n.stop_requested, "task {task} finished on its own");
    }
    let b = report.node("b").expect("b");
    assert!(
        b.runtime_s >= 0.35 && b.runtime_s < 2.0,
        "b ran {} s",
        b.runtime_s
    );
    let svc = report.node("svc").expect("svc");
    assert_eq!(svc.role, Role::Service);
    assert_eq!(svc.exit, ExitKind::Code(0), "{}", done.log);
    assert!(svc.stop_requested && !svc.force_killed);
    for line in [
        "[a] a-done",
        "[b] b-done",
        "[svc] svc-up",
        "[svc] svc-stopping",
    ] {
        assert!(
            done.log.contains(line),
            "missing {line:?} in:\n{}",
            done.log
        );
    }
    // The service stopped on SIGTERM at once: nobody waited out the 3 s grace.
    assert!(
        done.elapsed < Duration::from_secs(2),
        "took {:?}",
        done.elapsed
    );
    assert_all_gone_and_reaped(report);
}

#[test]
fn node_killed_with_sigkill_by_pid_is_reported_and_the_others_are_stopped() {
    let session = start(
        &format!(
            r#"
[session]
name = "crash"
shutdown_grace_s = 3.0

[[node]]
name = "svc"
kind = "fixture"
params.sh = "{POLITE_SERVICE}"

[[node]]
name = "worker"
kind = "fixture"
role = "task"
params.sh = "sleep 30"

[[node]]
name = "ecg"
kind = "fixture"
role = "task"
params.sh = "echo pid=$$; exec sleep 30"
"#
        ),
        false,
    );
    let log = session.wait_for("[ecg] pid=");
    session.wait_for("[svc] svc-up");
    let pid = number_after(&log, "[ecg] pid=");
    // SAFETY: signalling a process this test's session started.
    assert_eq!(unsafe { libc::kill(pid as libc::pid_t, libc::SIGKILL) }, 0);

    let done = session.finish();
    let report = done.report();
    assert_eq!(
        report.outcome,
        SessionOutcome::Failed {
            node: "ecg".into(),
            reason: "was killed by signal 9 (SIGKILL)".into()
        },
        "{}",
        done.log
    );
    assert!(
        report
            .outcome
            .to_string()
            .contains(r#"node "ecg" was killed by signal 9 (SIGKILL)"#)
    );
    assert!(
        done.log
            .contains(r#"launch: node "ecg" was killed by signal 9 (SIGKILL)"#)
    );
    assert_ne!(report.exit_code(), 0);
    let ecg = report.node("ecg").expect("ecg");
    assert_eq!(ecg.pid, pid);
    assert_eq!(ecg.exit, ExitKind::Signal(9));
    assert!(!ecg.stop_requested);
    let worker = report.node("worker").expect("worker");
    assert_eq!(worker.exit, ExitKind::Signal(libc::SIGTERM));
    assert!(worker.stop_requested && !worker.force_killed);
    let svc = report.node("svc").expect("svc");
    assert_eq!(svc.exit, ExitKind::Code(0));
    assert!(done.log.contains("[svc] svc-stopping"));
    assert!(
        done.elapsed < Duration::from_secs(5),
        "took {:?}",
        done.elapsed
    );
    assert_all_gone_and_reaped(report);
}

#[test]
fn node_that_crashes_late_by_killing_itself_is_reported() {
    let done = run(&format!(
        r#"
[session]
name = "late-crash"
shutdown_grace_s = 2.0

[[node]]
name = "svc"
kind = "fixture"
params.sh = "{POLITE_SERVICE}"

[[node]]
name = "crasher"
kind = "fixture"
role = "task"
params.sh = "echo working; sleep 0.3; kill -9 $$"
"#
    ));
    let report = done.report();
    assert_eq!(
        report.outcome,
        SessionOutcome::Failed {
            node: "crasher".into(),
            reason: "was killed by signal 9 (SIGKILL)".into()
        }
    );
    let crasher = report.node("crasher").expect("crasher");
    assert_eq!(crasher.exit, ExitKind::Signal(9));
    assert!(
        crasher.runtime_s >= 0.25,
        "crashed after {} s",
        crasher.runtime_s
    );
    assert!(done.log.contains("[crasher] working"));
    assert_eq!(report.node("svc").expect("svc").exit, ExitKind::Code(0));
    assert_all_gone_and_reaped(report);
}

#[test]
fn task_exit_status_is_reported_and_the_session_fails() {
    let done = run(r#"
[session]
name = "status"
shutdown_grace_s = 2.0

[[node]]
name = "long"
kind = "fixture"
role = "task"
params.sh = "sleep 30"

[[node]]
name = "x"
kind = "fixture"
role = "task"
params.sh = "echo about to fail >&2; exit 3"
"#);
    let report = done.report();
    assert_eq!(
        report.outcome,
        SessionOutcome::Failed {
            node: "x".into(),
            reason: "exited with status 3".into()
        }
    );
    assert_eq!(
        report.outcome.to_string(),
        r#"failed: node "x" exited with status 3"#
    );
    assert_eq!(report.exit_code(), 1);
    assert_eq!(report.node("x").expect("x").exit, ExitKind::Code(3));
    let last_words = done
        .log
        .find("[x] about to fail")
        .expect("stderr is forwarded too");
    let reported = done
        .log
        .find(r#"launch: node "x" exited with status 3"#)
        .expect("exit reported");
    assert!(
        last_words < reported,
        "a node's last output comes before its exit is reported:\n{}",
        done.log
    );
    assert_eq!(
        report.node("long").expect("long").exit,
        ExitKind::Signal(libc::SIGTERM)
    );
    assert!(done.elapsed < Duration::from_secs(3));
    assert_all_gone_and_reaped(report);
}

#[test]
fn service_exiting_on_its_own_fails_the_session() {
    let done = run(r#"
[session]
name = "early"
shutdown_grace_s = 2.0

[[node]]
name = "long"
kind = "fixture"
role = "task"
params.sh = "sleep 30"

[[node]]
name = "svc"
kind = "fixture"
params.sh = "sleep 0.1; exit 0"
"#);
    let report = done.report();
    match &report.outcome {
        SessionOutcome::Failed { node, reason } => {
            assert_eq!(node, "svc");
            assert!(reason.contains("exited with status 0 while the session was still running"));
        }
        other => panic!("expected a failure, got {other:?}"),
    }
    assert_all_gone_and_reaped(report);
}

#[test]
fn service_ignoring_sigterm_is_sigkilled_after_the_grace_and_reported() {
    let done = run(&format!(
        r#"
[session]
name = "stubborn"
shutdown_grace_s = 0.5

[[node]]
name = "stubborn"
kind = "fixture"
params.sh = "{STUBBORN_SERVICE}"

[[node]]
name = "t"
kind = "fixture"
role = "task"
params.sh = "sleep 0.3"
"#
    ));
    let report = done.report();
    assert_eq!(
        report.outcome,
        SessionOutcome::Failed {
            node: "stubborn".into(),
            reason: "did not stop within 0.5 s of SIGTERM and was killed with SIGKILL".into()
        },
        "{}",
        done.log
    );
    assert_eq!(report.exit_code(), 1);
    let n = report.node("stubborn").expect("stubborn");
    assert_eq!(n.exit, ExitKind::Signal(9));
    assert!(n.stop_requested && n.force_killed);
    assert!(done.log.contains("launch: sending SIGKILL to stubborn"));
    // Waited out the grace (0.3 s task + 0.5 s), but not much longer.
    assert!(
        done.elapsed >= Duration::from_millis(750),
        "took {:?}",
        done.elapsed
    );
    assert!(
        done.elapsed < Duration::from_secs(3),
        "took {:?}",
        done.elapsed
    );
    assert_all_gone_and_reaped(report);
}

#[test]
fn service_exiting_with_an_error_when_asked_to_stop_fails_the_session() {
    let done = run(r#"
[session]
name = "unclean"
shutdown_grace_s = 2.0

[[node]]
name = "svc"
kind = "fixture"
params.sh = "trap 'echo cannot finish the bag >&2; exit 1' TERM; while :; do sleep 0.05; done"

[[node]]
name = "t"
kind = "fixture"
role = "task"
params.sh = "sleep 0.2"
"#);
    let report = done.report();
    assert_eq!(
        report.outcome,
        SessionOutcome::Failed {
            node: "svc".into(),
            reason: "exited with status 1 when asked to stop".into()
        },
        "{}",
        done.log
    );
    assert!(done.log.contains("[svc] cannot finish the bag"));
    assert_all_gone_and_reaped(report);
}

#[test]
fn node_that_closes_its_output_is_still_supervised() {
    // All output pipes closed while the nodes run: the loop must keep polling (and not spin).
    let done = run(r#"
[session]
name = "quiet"
shutdown_grace_s = 1.0

[[node]]
name = "svc"
kind = "fixture"
params.sh = "exec >&- 2>&-; while :; do sleep 0.05; done"

[[node]]
name = "t"
kind = "fixture"
role = "task"
params.sh = "exec >&- 2>&-; sleep 0.3"
"#);
    let report = done.report();
    assert_eq!(report.outcome, SessionOutcome::Succeeded, "{}", done.log);
    assert!(report.node("t").expect("t").runtime_s >= 0.25);
    assert_all_gone_and_reaped(report);
}

#[test]
fn interrupt_flag_stops_every_node_and_reports_interrupted() {
    let session = start(
        &format!(
            r#"
[session]
name = "interrupt"
shutdown_grace_s = 0.5

[[node]]
name = "svc"
kind = "fixture"
params.sh = "{POLITE_SERVICE}"

[[node]]
name = "stubborn"
kind = "fixture"
params.sh = "{STUBBORN_SERVICE}"

[[node]]
name = "long"
kind = "fixture"
role = "task"
params.sh = "sleep 30"
"#
        ),
        false,
    );
    session.wait_for("[svc] svc-up");
    session.wait_for("[stubborn] stubborn-up");
    session.interrupt.store(true, Ordering::SeqCst);
    let done = session.finish();
    let report = done.report();
    assert_eq!(report.outcome, SessionOutcome::Interrupted);
    assert_eq!(report.exit_code(), 130);
    assert_eq!(report.node("svc").expect("svc").exit, ExitKind::Code(0));
    let stubborn = report.node("stubborn").expect("stubborn");
    assert!(stubborn.force_killed, "ignored SIGTERM, so SIGKILLed");
    assert_eq!(
        report.node("long").expect("long").exit,
        ExitKind::Signal(libc::SIGTERM)
    );
    assert!(done.elapsed < Duration::from_secs(3));
    assert_all_gone_and_reaped(report);
}

#[test]
fn session_timeout_stops_a_task_that_never_finishes() {
    let done = run(r#"
[session]
name = "hung"
shutdown_grace_s = 0.5
timeout_s = 0.4

[[node]]
name = "hung"
kind = "fixture"
role = "task"
params.sh = "sleep 30"
"#);
    let report = done.report();
    assert_eq!(report.outcome, SessionOutcome::TimedOut { after_s: 0.4 });
    assert_eq!(report.exit_code(), 124);
    assert!(done.elapsed < Duration::from_secs(2));
    assert_all_gone_and_reaped(report);
}

#[test]
fn logs_are_forwarded_line_by_line_with_prefixes_and_nothing_is_lost() {
    const LINES: usize = 3000;
    let flood = format!(
        "i=0; while [ $i -lt {LINES} ]; do echo \\\"out $i\\\"; echo \\\"err $i\\\" >&2; \
         i=$((i+1)); done; printf 'tail-without-newline'"
    );
    let done = run(&format!(
        r#"
[session]
name = "logs"
shutdown_grace_s = 2.0

[[node]]
name = "svc"
kind = "fixture"
params.sh = "trap 'echo bye-1; echo bye-2 >&2; exit 0' TERM; echo up; while :; do sleep 0.05; done"

[[node]]
name = "one"
kind = "fixture"
role = "task"
params.sh = "{flood}"

[[node]]
name = "two"
kind = "fixture"
role = "task"
params.sh = "{flood}"

[[node]]
name = "wide"
kind = "fixture"
role = "task"
params.sh = "head -c 200000 /dev/zero | tr '\\0' x; echo; echo after-wide"
"#
    ));
    let report = done.report();
    assert_eq!(report.outcome, SessionOutcome::Succeeded, "{}", done.log);

    for line in done.log.lines() {
        assert!(
            line.starts_with('[') || line.starts_with("launch: "),
            "unprefixed or torn line: {line:?}"
        );
    }
    for node in ["one", "two"] {
        for stream in ["out", "err"] {
            let prefix = format!("[{node}] {stream} ");
            let seen: Vec<usize> = done
                .log
                .lines()
                .filter_map(|l| l.strip_prefix(&prefix))
                .map(|n| n.parse().expect("line number"))
                .collect();
            assert_eq!(
                seen,
                (0..LINES).collect::<Vec<_>>(),
                "{node} {stream}: lines lost, duplicated or reordered"
            );
        }
        assert!(
            done.log
                .contains(&format!("[{node}] tail-without-newline\n")),
            "last line without a newline is forwarded"
        );
    }
    // Lines from a service's SIGTERM handler, written while it stops, still arrive.
    assert!(done.log.contains("[svc] bye-1\n"));
    assert!(done.log.contains("[svc] bye-2\n"));
    // A 200 kB line arrives whole, split at MAX_LINE.
    let xs: Vec<&str> = done
        .log
        .lines()
        .filter_map(|l| l.strip_prefix("[wide] "))
        .filter(|l| l.starts_with('x'))
        .collect();
    assert_eq!(xs.iter().map(|l| l.len()).sum::<usize>(), 200_000);
    assert!(xs.iter().all(|l| l.len() <= cardiotwin_launcher::MAX_LINE));
    assert_eq!(
        xs.len(),
        200_000usize.div_ceil(cardiotwin_launcher::MAX_LINE)
    );
    assert!(done.log.contains("[wide] after-wide\n"));
}

#[test]
fn helpers_a_node_leaves_behind_are_stopped_with_it() {
    let done = run(r#"
[session]
name = "helpers"
shutdown_grace_s = 2.0

[[node]]
name = "leaver"
kind = "fixture"
role = "task"
params.sh = "sleep 30 & echo helper=$!"

[[node]]
name = "t"
kind = "fixture"
role = "task"
params.sh = "sleep 0.3"
"#);
    let report = done.report();
    assert_eq!(report.outcome, SessionOutcome::Succeeded, "{}", done.log);
    let helper = number_after(&done.log, "[leaver] helper=");
    assert!(
        eventually_gone(helper),
        "helper {helper} outlived the session"
    );
    // The helper held the node's stdout open: the launcher killed it rather than wait 30 s.
    assert!(
        done.elapsed < Duration::from_secs(3),
        "took {:?}",
        done.elapsed
    );
    assert_all_gone_and_reaped(report);
}

#[test]
fn node_that_cannot_be_spawned_is_an_error_and_the_started_ones_are_stopped() {
    fn command_for(node: &NodeSpec) -> Command {
        if node.name == "missing" {
            Command::new("/nonexistent/cardiotwin-node")
        } else {
            common::sh(node)
        }
    }
    let session = start_with(
        &format!(
            r#"
[session]
name = "spawn"
shutdown_grace_s = 2.0

[[node]]
name = "svc"
kind = "fixture"
params.sh = "{POLITE_SERVICE}"

[[node]]
name = "missing"
kind = "fixture"
role = "task"
"#
        ),
        false,
        command_for,
    );
    let done = session.finish();
    match &done.result {
        Err(LaunchError::Spawn { node, .. }) => assert_eq!(node, "missing"),
        other => panic!("expected a spawn error, got {other:?}"),
    }
    let msg = done
        .result
        .as_ref()
        .err()
        .map(ToString::to_string)
        .unwrap_or_default();
    assert!(
        msg.starts_with(r#"node "missing" could not be started: "#),
        "{msg}"
    );
    let svc = number_after(
        &done.log,
        r#"launch: node "svc" (service fixture) started, pid "#,
    );
    assert!(eventually_gone(svc), "svc outlived the failed start");
    assert!(reaped(svc));
    assert!(done.log.contains("launch: stopping svc"), "{}", done.log);
}

#[test]
fn report_serializes_for_json_output() {
    let done = run(r#"
[session]
name = "json"

[[node]]
name = "t"
kind = "fixture"
role = "task"
params.sh = "exit 0"
"#);
    let report = done.report();
    let json = serde_json::to_value(report).expect("serializes");
    assert_eq!(json["session"], "json");
    assert_eq!(json["outcome"]["status"], "succeeded");
    assert_eq!(json["nodes"][0]["name"], "t");
    assert_eq!(json["nodes"][0]["role"], "task");
    assert_eq!(json["nodes"][0]["exit"]["code"], 0);

    let failed = cardiotwin_launcher::SessionReport {
        session: "s".into(),
        outcome: SessionOutcome::Failed {
            node: "ecg".into(),
            reason: "was killed by signal 9 (SIGKILL)".into(),
        },
        nodes: vec![],
    };
    let json = serde_json::to_value(&failed).expect("serializes");
    assert_eq!(json["outcome"]["status"], "failed");
    assert_eq!(json["outcome"]["node"], "ecg");
}
