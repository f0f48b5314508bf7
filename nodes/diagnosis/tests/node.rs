//! The diagnosis node end to end on a generated EcgBlock stream over the in-process bus: one
//! normal electrode set and one with anterior ST elevation, for a woman.

use std::sync::Arc;
use std::thread;
use std::time::{Duration, Instant};

use cardiotwin_msgs::{Anatomy, Diagnosis, EcgBlock, Header};
use cardiotwin_runtime::bus::{Bus, InProcTransport};
use cardiotwin_runtime::{NodeContext, NodeOptions, ShutdownFlag, TransportKind};

const LEADS: [&str; 12] = [
    "I", "II", "III", "aVR", "aVL", "aVF", "V1", "V2", "V3", "V4", "V5", "V6",
];

fn bump(t: f64, centre: f64, width: f64) -> f64 {
    (-((t - centre) / width).powi(2)).exp()
}

/// A simulated-looking beat at 1 kHz: QRS at 40 ms, T wave at 300 ms, and an ST level that
/// rises after the QRS and merges into the T wave (elevation `st_mv`).
fn beat(lead: usize, st_mv: f64) -> Vec<f32> {
    let sign = if lead == 3 { -1.0 } else { 1.0 }; // aVR is inverted
    (0..600)
        .map(|i| {
            let t = f64::from(i);
            let qrs = 1.2 * bump(t, 40.0, 9.0) - 0.3 * bump(t, 58.0, 6.0);
            let st = st_mv
                * (1.0 / (1.0 + (-(t - 62.0) / 2.0).exp()))
                * (1.0 / (1.0 + ((t - 330.0) / 15.0).exp()));
            let tw = 0.35 * bump(t, 300.0, 40.0);
            (sign * (qrs + tw) + st) as f32
        })
        .collect()
}

#[test]
fn diagnosis_node_reads_a_generated_ecg_stream() {
    let transport = Arc::new(InProcTransport::new());
    let opts = NodeOptions::new("diag", TransportKind::Inproc);
    let bus = Bus::new(transport.clone(), "diag", "feeder").expect("bus");
    let mut anatomy_pub = bus.publisher::<Anatomy>().expect("publisher");
    let mut ecg_pub = bus.publisher::<EcgBlock>().expect("publisher");
    let mut diag_sub = bus.subscriber::<Diagnosis>().expect("subscriber");
    anatomy_pub
        .publish(&mut Anatomy {
            subject_id: "f1".into(),
            sex: "F".into(),
            age_years: 50.0,
            ..Anatomy::default()
        })
        .expect("anatomy");

    let shutdown = ShutdownFlag::default();
    let node = {
        let transport = transport.clone();
        let shutdown = shutdown.clone();
        thread::spawn(move || {
            let mut ctx = NodeContext::new(
                transport,
                &opts,
                cardiotwin_node_diagnosis::KIND,
                cardiotwin_node_diagnosis::param_specs(),
                shutdown,
            )
            .expect("context");
            cardiotwin_node_diagnosis::run(&mut ctx)
        })
    };
    // Two sets: 0 normal, 1 with 0.3 mV ST elevation in V2-V4 (over the women's 0.15 mV).
    let traces: Vec<Vec<f32>> = (0..2)
        .flat_map(|set| {
            (0..12).map(move |l| {
                beat(
                    l,
                    if set == 1 && (7..=9).contains(&l) {
                        0.3
                    } else {
                        0.0
                    },
                )
            })
        })
        .collect();
    // Let the node subscribe first; the stream is not latched.
    thread::sleep(Duration::from_millis(300));
    for (k, start) in (0..600).step_by(100).enumerate() {
        let mut samples = Vec::new();
        for tr in &traces {
            samples.extend_from_slice(&tr[start..start + 100]);
        }
        ecg_pub
            .publish(&mut EcgBlock {
                header: Header {
                    sim_time_ms: f64::from(start as u32),
                    ..Header::default()
                },
                sample_rate_hz: 1000.0,
                t0_ms: f64::from(start as u32),
                n_samples: 100,
                unit: "mV".into(),
                scale: "physical".into(),
                scale_factor: 0.2,
                leads: LEADS.iter().map(|s| s.to_string()).collect(),
                electrode_set_ids: vec![0, 1],
                final_block: k == 5,
                samples,
            })
            .expect("block");
    }
    let mut got = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(30);
    while got.len() < 2 && Instant::now() < deadline {
        if let Some(d) = diag_sub.recv(Duration::from_millis(100)).expect("recv") {
            got.push(d);
        }
    }
    let result = node.join().expect("node thread");
    assert!(result.is_ok(), "node failed: {result:?}");
    assert_eq!(got.len(), 2, "one Diagnosis per electrode set");
    let normal = got.iter().find(|d| d.electrode_set_id == 0).expect("set 0");
    let stemi = got.iter().find(|d| d.electrode_set_id == 1).expect("set 1");
    assert!(
        !normal.st_elevation,
        "normal set diagnosed STEMI: {normal:?}"
    );
    assert!(stemi.st_elevation, "elevated set missed: {stemi:?}");
    assert_eq!(stemi.sex, "F");
    assert!(
        stemi.elevated_leads.iter().any(|l| l == "V2")
            && stemi.contiguous_pairs.iter().any(|p| p == "V2-V3"),
        "{stemi:?}"
    );
    let v2 = stemi
        .leads
        .iter()
        .find(|l| l.lead == "V2")
        .expect("V2 measured");
    assert!((v2.st_mv - 0.3).abs() < 0.08, "V2 ST {} mV", v2.st_mv);
    let i = stemi.leads.iter().position(|l| l.lead == "V2").expect("V2");
    assert!(
        (stemi.thresholds_mv[i] - 0.15).abs() < 1e-9,
        "women's V2 cut-point"
    );
    assert!(
        normal.max_qrs_duration_ms > 20.0 && normal.max_qrs_duration_ms < 100.0,
        "QRS {}",
        normal.max_qrs_duration_ms
    );
    drop(shutdown);
}
