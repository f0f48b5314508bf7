//! The anatomy and electrodes nodes together on the in-process bus: both topics are latched
//! (a late subscriber gets them), the study grid has 43 sets, and parameter changes from a
//! control node republish them.

use std::sync::Arc;
use std::thread;
use std::time::{Duration, Instant};

use cardiotwin_msgs::{Anatomy, ElectrodeSets, Header, ParamAck, ParamChange};
use cardiotwin_runtime::bus::{Bus, InProcTransport, Transport};
use cardiotwin_runtime::{NodeContext, NodeOptions, ShutdownFlag, TransportKind};

/// A node's entry point.
type RunFn = fn(&mut NodeContext) -> Result<(), cardiotwin_runtime::NodeError>;

fn spawn_node(
    transport: Arc<dyn Transport>,
    kind: &'static str,
    params: &[&str],
    shutdown: ShutdownFlag,
) -> thread::JoinHandle<Result<(), String>> {
    let mut opts = NodeOptions::new("nodes", TransportKind::Inproc);
    opts.params = params.iter().map(|s| s.to_string()).collect();
    thread::spawn(move || {
        let (specs, run): (_, RunFn) = match kind {
            "anatomy" => (
                cardiotwin_node_anatomy::param_specs(),
                cardiotwin_node_anatomy::run,
            ),
            _ => (
                cardiotwin_node_electrodes::param_specs(),
                cardiotwin_node_electrodes::run,
            ),
        };
        let mut ctx =
            NodeContext::new(transport, &opts, kind, specs, shutdown).map_err(|e| e.to_string())?;
        run(&mut ctx).map_err(|e| e.to_string())
    })
}

fn next<M: cardiotwin_msgs::Message>(sub: &mut cardiotwin_runtime::Subscriber<M>, what: &str) -> M {
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        assert!(Instant::now() < deadline, "no {what}");
        if let Some(m) = sub.recv(Duration::from_millis(100)).expect("recv") {
            return m;
        }
    }
}

#[test]
fn latched_anatomy_and_electrodes_republish_on_parameter_changes() {
    let transport: Arc<dyn Transport> = Arc::new(InProcTransport::new());
    let shutdown = ShutdownFlag::default();
    let anatomy = spawn_node(
        transport.clone(),
        "anatomy",
        &["subject=female", "spacing_mm=3.0"],
        shutdown.clone(),
    );
    let electrodes = spawn_node(transport.clone(), "electrodes", &[], shutdown.clone());
    let bus = Bus::new(transport.clone(), "nodes", "control").expect("bus");
    let mut sets_sub = bus.subscriber::<ElectrodeSets>().expect("sub");
    let first = next(&mut sets_sub, "electrode sets");
    assert_eq!(first.sets.len(), 43, "baseline + 42 transforms");
    assert_eq!(
        first.electrode_names,
        ["RA", "LA", "LL", "RL", "V1", "V2", "V3", "V4", "V5", "V6"]
    );
    assert!(
        first
            .sets
            .iter()
            .enumerate()
            .all(|(i, s)| s.id as usize == i && s.positions_mm.len() == 30)
    );

    // A subscriber that joins after both were published still gets them.
    let mut late_anatomy = bus.subscriber::<Anatomy>().expect("sub");
    let a = next(&mut late_anatomy, "latched anatomy");
    assert_eq!(a.sex, "F");
    assert!(
        a.cell_count() > 1000
            && a.stimulus_cells.len() == a.stimulus_times_ms.len()
            && !a.stimulus_cells.is_empty()
    );
    let mut late_sets = bus.subscriber::<ElectrodeSets>().expect("sub");
    assert_eq!(next(&mut late_sets, "latched sets").sets.len(), 43);

    // The control node asks for a custom grid; the change is acknowledged and republished.
    let mut change = bus.publisher::<ParamChange>().expect("pub");
    let mut acks = bus.subscriber::<ParamAck>().expect("sub");
    let custom = r#"[{"name": "up-15mm", "translation_mm": [0, 0, 15]}, {"name": "spin+10", "spin_deg": 10}]"#;
    for (name, value) in [
        ("transforms", serde_json::to_string(custom).expect("json")),
        ("grid", "\"custom\"".to_string()),
    ] {
        change
            .publish(&mut ParamChange {
                header: Header::default(),
                target_node: "electrodes".into(),
                name: name.into(),
                value_json: value,
                request_id: 1,
            })
            .expect("change");
        let ack = next(&mut acks, "ack");
        assert!(ack.accepted && ack.applies_at == "next_step", "{ack:?}");
    }
    let mut custom_sets = next(&mut sets_sub, "custom sets");
    while custom_sets.sets.len() != 3 {
        custom_sets = next(&mut sets_sub, "custom sets");
    }
    assert_eq!(custom_sets.sets[1].name, "up-15mm");
    assert_eq!(custom_sets.sets[1].translation_mm, [0.0, 0.0, 15.0]);

    // A bad value is refused with the reason, nothing republished from it.
    change
        .publish(&mut ParamChange {
            header: Header::default(),
            target_node: "anatomy".into(),
            name: "spacing_mm".into(),
            value_json: "99".into(),
            request_id: 2,
        })
        .expect("change");
    let ack = next(&mut acks, "ack");
    assert!(
        !ack.accepted && ack.reason.contains("above the maximum"),
        "{ack:?}"
    );

    // A new subject: the anatomy is rebuilt and the electrodes follow it.
    change
        .publish(&mut ParamChange {
            header: Header::default(),
            target_node: "anatomy".into(),
            name: "subject".into(),
            value_json: "\"male\"".into(),
            request_id: 3,
        })
        .expect("change");
    let mut a2 = next(&mut late_anatomy, "rebuilt anatomy");
    while a2.sex != "M" {
        a2 = next(&mut late_anatomy, "rebuilt anatomy");
    }
    assert!(
        a2.myocardial_volume_ml > a.myocardial_volume_ml,
        "male default heart is larger"
    );
    shutdown.raise();
    assert_eq!(anatomy.join().expect("thread"), Ok(()));
    assert_eq!(electrodes.join().expect("thread"), Ok(()));
}
