//! Whole-record delineation of the eight development QT Database records in data/qtdb-dev:
//! beat detection against the reference beat labels (.atr), and every fiducial against the
//! first cardiologist's wave annotations (.q1c).

use std::path::PathBuf;

use cardiotwin_clinical::score::{
    Fiducial, FiducialSummary, annotated_beats, beat_detection, score_record, summarise,
};
use cardiotwin_clinical::wfdb::{read_annotations, read_record};
use cardiotwin_clinical::{RecordConfig, RecordedEcg, RecordedLead, delineate_record};

const RECORDS: [&str; 8] = [
    "sel100", "sel114", "sel301", "sel803", "sele0104", "sel16265", "sel14046", "sel31",
];

fn qtdb() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../data/qtdb-dev"))
}

fn ecg(name: &str) -> RecordedEcg {
    let r = read_record(&qtdb().join(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
    RecordedEcg {
        rate_hz: r.header.sample_rate_hz,
        leads: (0..r.header.signals.len())
            .map(|i| RecordedLead {
                name: r.header.signals[i].description.clone(),
                samples_mv: r.signal_mv(i).expect("signal"),
            })
            .collect(),
    }
}

#[test]
fn whole_records_against_the_cardiologist() {
    let cfg = RecordConfig::default();
    let mut scored = Vec::new();
    let (mut matched, mut annotated, mut detected) = (0, 0, 0);
    for name in RECORDS {
        let e = ecg(name);
        let rate = e.rate_hz;
        let started = std::time::Instant::now();
        let d = delineate_record(&e, &cfg).expect("delineate");
        let took = started.elapsed();
        if let Ok(atr) = read_annotations(&qtdb().join(format!("{name}.atr"))) {
            let ann: Vec<f64> = atr
                .iter()
                .filter(|a| a.is_beat())
                .map(|a| a.sample as f64 * 1000.0 / rate)
                .collect();
            let det: Vec<f64> = d.beats.iter().map(|b| b.r_peak_ms).collect();
            let (m, a, n) = beat_detection(&det, &ann);
            println!("{name}: {m} of {a} beats found, {n} detected, {took:?}");
            matched += m;
            annotated += a;
            detected += n;
        }
        let m = d.median_beat.as_ref().expect("a median beat");
        for l in &m.leads {
            let qrs = l.fiducials.qrs_duration_ms();
            println!(
                "  median beat {}: QRS {qrs:?} ms, PR {:?} ms, QT {:?} ms",
                l.lead,
                l.fiducials.pr_interval_ms(),
                l.fiducials.qt_ms()
            );
        }
        let q = read_annotations(&qtdb().join(format!("{name}.q1c"))).expect("q1c");
        let r = score_record(name, &d, &annotated_beats(&q, rate));
        scored.push(r);
    }
    println!(
        "beats: sensitivity {:.2}%, positive predictivity {:.2}%",
        100.0 * matched as f64 / annotated as f64,
        100.0 * matched as f64 / detected as f64
    );
    for best in [true, false] {
        println!("{}", if best { "best lead" } else { "fused" });
        for s in summarise(&scored, best) {
            println!(
                "  {:<10} {:>4} of {:>4}: {:+6.1} +- {:5.1} ms (within-record SD {:5.1})",
                s.fiducial.name(),
                s.found,
                s.marked,
                s.mean_ms,
                s.sd_ms,
                s.within_record_sd_ms
            );
        }
    }
    // Measured on these records (best lead, the Martinez protocol; errors = delineator minus
    // cardiologist, ms): P on +9.1 +- 18.9, P peak +1.1 +- 18.0, P off -5.7 +- 18.9, QRS on
    // +0.7 +- 7.8, QRS off +1.4 +- 8.6, T peak -3.5 +- 24.1, T end -7.9 +- 29.0, every wave
    // found in 258-261 of 261 beats; beats 99.96% / 99.96%. The bounds keep a margin over
    // those figures so that a regression shows.
    assert!(
        matched * 1000 >= annotated * 995 && matched * 1000 >= detected * 995,
        "beats: {matched} matched of {annotated} annotated, {detected} detected"
    );
    let bounds = [
        (Fiducial::POnset, 12.0, 24.0),
        (Fiducial::PPeak, 5.0, 23.0),
        (Fiducial::POffset, 9.0, 24.0),
        (Fiducial::QrsOnset, 4.0, 10.0),
        (Fiducial::QrsOffset, 4.0, 11.0),
        (Fiducial::TPeak, 7.0, 30.0),
        (Fiducial::TEnd, 12.0, 35.0),
    ];
    // The fused leads, what the command prints: QRS on +0.8 +- 9.2, off +2.4 +- 12.8, T end
    // -1.1 +- 40.9 ms.
    let fused_bounds = [
        (Fiducial::QrsOnset, 4.0, 12.0),
        (Fiducial::QrsOffset, 6.0, 15.0),
        (Fiducial::TEnd, 8.0, 48.0),
    ];
    check(&summarise(&scored, true), &bounds);
    check(&summarise(&scored, false), &fused_bounds);
}

fn check(summary: &[FiducialSummary], bounds: &[(Fiducial, f64, f64)]) {
    for &(f, mean_bound, sd_bound) in bounds {
        let s = summary
            .iter()
            .find(|s| s.fiducial == f)
            .expect("every fiducial summarised");
        assert!(s.marked >= 250, "{}: {} marked", f.name(), s.marked);
        assert!(
            s.found * 100 >= s.marked * 95,
            "{}: found in {} of {}",
            f.name(),
            s.found,
            s.marked
        );
        assert!(
            s.mean_ms.abs() <= mean_bound && s.sd_ms <= sd_bound,
            "{}: {:+.1} +- {:.1} ms, bounds |mean| <= {mean_bound}, SD <= {sd_bound}",
            f.name(),
            s.mean_ms,
            s.sd_ms
        );
    }
}

#[test]
fn bad_records_are_refused_by_name() {
    let lead = |name: &str, samples_mv: Vec<f64>| RecordedLead {
        name: name.into(),
        samples_mv,
    };
    let err = |e: RecordedEcg| {
        delineate_record(&e, &RecordConfig::default())
            .expect_err("refused")
            .to_string()
    };
    let msg = err(RecordedEcg {
        rate_hz: 50.0,
        leads: vec![lead("II", vec![0.0; 5000])],
    });
    assert!(msg.contains("50 Hz"), "{msg}");
    let msg = err(RecordedEcg {
        rate_hz: 500.0,
        leads: vec![],
    });
    assert!(msg.contains("no lead"), "{msg}");
    let mut nan = vec![0.0; 5000];
    nan[17] = f64::NAN;
    let msg = err(RecordedEcg {
        rate_hz: 500.0,
        leads: vec![lead("V2", nan)],
    });
    assert!(msg.contains("V2") && msg.contains("sample 17"), "{msg}");
    let msg = err(RecordedEcg {
        rate_hz: 500.0,
        leads: vec![lead("I", vec![0.0; 600])],
    });
    assert!(msg.contains("2 s"), "{msg}");
    let msg = err(RecordedEcg {
        rate_hz: 500.0,
        leads: vec![lead("I", vec![0.0; 5000]), lead("II", vec![0.0; 4000])],
    });
    assert!(msg.contains("lead II has 4000"), "{msg}");
    // A flat record has no beat: an empty result, not an error or a panic.
    let d = delineate_record(
        &RecordedEcg {
            rate_hz: 500.0,
            leads: vec![lead("I", vec![0.0; 5000])],
        },
        &RecordConfig::default(),
    )
    .expect("flat");
    assert!(d.beats.is_empty() && d.median_beat.is_none());
}
