//! The control node holds its first job until the nodes named in `wait_for` run (a recorder
//! that joins late would otherwise miss the first jobs, and its bag would not hold the sweep),
//! and a sweep stopped midway says so in its status.

use std::sync::Arc;
use std::time::{Duration, Instant};

use cardiotwin_msgs::{NodeStatus, SweepCommand};
use cardiotwin_runtime::bus::{Bus, InProcTransport, Transport};
use cardiotwin_runtime::{
    NodeContext, NodeOptions, NodeProgress, NodeState, ShutdownFlag, TransportKind,
};

const SESSION: &str = "wait-for";

fn node(transport: &Arc<dyn Transport>, name: &str, kind: &str) -> NodeContext {
    let mut opts = NodeOptions::new(SESSION, TransportKind::Inproc);
    opts.name = Some(name.into());
    NodeContext::new(
        transport.clone(),
        &opts,
        kind,
        vec![],
        ShutdownFlag::default(),
    )
    .expect("node")
}

/// The first `job` command seen within `wait`, while `worker` says every 100 ms it is idle.
fn first_job(
    jobs: &mut cardiotwin_runtime::Subscriber<SweepCommand>,
    worker: &mut NodeContext,
    wait: Duration,
) -> Option<SweepCommand> {
    let until = Instant::now() + wait;
    while Instant::now() < until {
        worker
            .report(NodeState::Running, NodeProgress::default())
            .expect("worker status");
        if let Some(cmd) = jobs.recv(Duration::from_millis(100)).expect("receive")
            && cmd.action == "job"
        {
            return Some(cmd);
        }
    }
    None
}

#[test]
fn the_first_job_waits_for_the_nodes_named_in_wait_for_and_a_stop_is_not_done() {
    let dir = std::env::temp_dir().join(format!("cardiotwin-wait-for-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let sweep = dir.join("sweep.toml");
    std::fs::write(
        &sweep,
        format!(
            "[sweep]\nname = \"wait-for\"\noutput = \"{}\"\nsubjects = [\"female\"]\nscenarios = [\"healthy\"]\n",
            dir.join("out").display()
        ),
    )
    .expect("sweep file");
    let transport: Arc<dyn Transport> = Arc::new(InProcTransport::new());
    let shutdown = ShutdownFlag::default();
    let control = {
        let (transport, shutdown) = (transport.clone(), shutdown.clone());
        let mut opts = NodeOptions::new(SESSION, TransportKind::Inproc);
        opts.params = vec![
            format!("sweep={}", sweep.display()),
            "wait_for=rec, other".into(),
            "resume=false".into(),
        ];
        std::thread::spawn(move || {
            let mut ctx = NodeContext::new(
                transport,
                &opts,
                "control",
                cardiotwin_node_control::control_param_specs(),
                shutdown,
            )
            .map_err(|e| e.to_string())?;
            cardiotwin_node_control::run_control(&mut ctx).map_err(|e| e.to_string())
        })
    };
    let bus = Bus::new(transport.clone(), SESSION, "observer").expect("bus");
    let mut jobs = bus.subscriber::<SweepCommand>().expect("subscriber");
    let mut worker = node(&transport, "w", "worker");

    let early = first_job(&mut jobs, &mut worker, Duration::from_secs(2));
    assert!(early.is_none(), "a job went out before rec ran: {early:?}");
    let mut rec = node(&transport, "rec", "recorder");
    rec.report(NodeState::Running, NodeProgress::default())
        .expect("status");
    let still = first_job(&mut jobs, &mut worker, Duration::from_secs(1));
    assert!(
        still.is_none(),
        "a job went out before other ran: {still:?}"
    );

    let mut other = node(&transport, "other", "recorder");
    other
        .report(NodeState::Running, NodeProgress::default())
        .expect("status");
    let job = first_job(&mut jobs, &mut worker, Duration::from_secs(30))
        .expect("a job once rec and other run");
    assert!(
        job.spec_json.contains("\"worker\":\"w\""),
        "{}",
        job.spec_json
    );
    let mut status = bus.subscriber::<NodeStatus>().expect("subscriber");
    shutdown.raise();
    control
        .join()
        .expect("control thread")
        .expect("control ends cleanly when stopped");
    // Stopped with its one job unfinished, it says so rather than "done".
    let mut last = None;
    while let Some(st) = status.recv(Duration::ZERO).expect("receive") {
        if st.node == "control" {
            last = Some(st);
        }
    }
    let last = last.expect("control's status");
    assert_eq!(last.state, "stopping", "{last:?}");
    assert!(
        last.message.contains("interrupted with 0 of 1 jobs done"),
        "{last:?}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
