//! SIGINT and SIGTERM sent to the launcher itself. A test binary of its own, with one test:
//! the signals go to the whole test process, so no other session may be running beside it.

mod common;

use std::time::Duration;

use cardiotwin_launcher::{ExitKind, SessionOutcome};
use common::{eventually_gone, reaped, start};

fn raise(sig: i32) {
    // SAFETY: signalling our own process; run_session has its handlers installed (they are
    // registered before the first node starts, and the test waits for a node's output).
    assert_eq!(unsafe { libc::kill(libc::getpid(), sig) }, 0);
}

const SESSION: &str = r#"
[session]
name = "signals"
shutdown_grace_s = GRACE

[[node]]
name = "svc"
kind = "fixture"
params.sh = "trap 'echo svc-stopping; exit 0' TERM; echo svc-up; while :; do sleep 0.05; done"

[[node]]
name = "stubborn"
kind = "fixture"
params.sh = "trap '' TERM; echo stubborn-up; while :; do sleep 0.05; done"

[[node]]
name = "long"
kind = "fixture"
role = "task"
params.sh = "sleep 30"
"#;

#[test]
fn sigint_and_sigterm_to_the_launcher_stop_every_node_and_report_interrupted() {
    for sig in [libc::SIGINT, libc::SIGTERM] {
        let session = start(&SESSION.replace("GRACE", "0.5"), true);
        session.wait_for("[svc] svc-up");
        session.wait_for("[stubborn] stubborn-up");
        raise(sig);
        let done = session.finish();
        let report = done.report();
        assert_eq!(report.outcome, SessionOutcome::Interrupted, "{}", done.log);
        assert_eq!(report.exit_code(), 130);
        let name = cardiotwin_launcher::signal_name(sig).expect("named");
        assert!(
            done.log
                .contains(&format!("launch: received {name}: stopping the session"))
        );
        assert_eq!(report.node("svc").expect("svc").exit, ExitKind::Code(0));
        assert!(done.log.contains("[svc] svc-stopping"));
        assert!(report.node("stubborn").expect("stubborn").force_killed);
        assert_eq!(
            report.node("long").expect("long").exit,
            ExitKind::Signal(libc::SIGTERM)
        );
        for n in &report.nodes {
            assert!(
                eventually_gone(n.pid) && reaped(n.pid),
                "{} left behind",
                n.name
            );
        }
        assert!(
            done.elapsed < Duration::from_secs(4),
            "took {:?}",
            done.elapsed
        );
    }

    // A second Ctrl-C skips the grace period: the node ignoring SIGTERM is killed at once
    // instead of after 20 s.
    let session = start(&SESSION.replace("GRACE", "20.0"), true);
    session.wait_for("[stubborn] stubborn-up");
    session.wait_for("[svc] svc-up");
    raise(libc::SIGINT);
    session.wait_for("launch: stopping");
    raise(libc::SIGINT);
    let done = session.finish();
    let report = done.report();
    assert_eq!(report.outcome, SessionOutcome::Interrupted);
    assert!(
        done.log
            .contains("received SIGINT again: killing the remaining nodes now")
    );
    assert!(report.node("stubborn").expect("stubborn").force_killed);
    assert!(
        done.elapsed < Duration::from_secs(5),
        "took {:?}",
        done.elapsed
    );
}
