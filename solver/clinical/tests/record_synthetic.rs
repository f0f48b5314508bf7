//! Whole-record delineation on synthetic strips whose truth is known: sinus rhythm with noise
//! and baseline wander, a long pause, a rhythm without P waves, and another sampling rate.

use cardiotwin_clinical::{Flag, RecordConfig, RecordedEcg, RecordedLead, delineate_record};

fn bump(t: f64, c: f64, w: f64) -> f64 {
    (-((t - c) / w).powi(2)).exp()
}

/// A small deterministic noise source (xorshift), uniform in [-1, 1].
struct Noise(u64);
impl Noise {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 % 20_001) as f64 / 10_000.0 - 1.0
    }
}

/// One lead at `rate_hz` with beats whose R peaks are at `r_ms`: P 160 ms before R (when
/// `p`), a QRS about 90 ms wide, T 260 ms after R; noise of `noise_mv` and a 0.3 Hz wander.
fn strip(rate_hz: f64, seconds: f64, r_ms: &[f64], p: bool, noise_mv: f64) -> RecordedEcg {
    let n = (seconds * rate_hz) as usize;
    let mut noise = Noise(0x9e37_79b9_7f4a_7c15);
    let samples_mv = (0..n)
        .map(|i| {
            let t = i as f64 * 1000.0 / rate_hz;
            let mut v = 0.2 * (2.0 * std::f64::consts::PI * 0.3 * t / 1000.0).sin();
            for &r in r_ms {
                if (t - r).abs() > 700.0 {
                    continue;
                }
                if p {
                    v += 0.15 * bump(t, r - 160.0, 22.0);
                }
                v += -0.15 * bump(t, r - 22.0, 7.0) + 1.4 * bump(t, r, 9.0)
                    - 0.35 * bump(t, r + 24.0, 8.0)
                    + 0.35 * bump(t, r + 260.0, 50.0);
            }
            v + noise_mv * noise.next()
        })
        .collect();
    RecordedEcg {
        rate_hz,
        leads: vec![RecordedLead {
            name: "II".into(),
            samples_mv,
        }],
    }
}

fn nearest(found: &[f64], t: f64) -> f64 {
    found
        .iter()
        .map(|f| (f - t).abs())
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn sinus_rhythm_with_noise_and_wander() {
    let r: Vec<f64> = (0..20).map(|k| 700.0 + 900.0 * f64::from(k)).collect();
    let d = delineate_record(
        &strip(500.0, 19.0, &r, true, 0.03),
        &RecordConfig::default(),
    )
    .expect("delineates");
    let found: Vec<f64> = d.beats.iter().map(|b| b.r_peak_ms).collect();
    let inside: Vec<f64> = r.iter().copied().filter(|&t| t < 18_300.0).collect();
    for &t in &inside {
        assert!(
            nearest(&found, t) < 15.0,
            "beat at {t} ms not found: {found:?}"
        );
    }
    assert!(found.len() <= inside.len(), "extra beats: {found:?}");
    let hr = d.heart_rate_bpm().expect("heart rate");
    assert!((hr - 66.7).abs() < 1.0, "{hr} bpm");
    for b in &d.beats {
        let f = &b.fused;
        let qrs = f.qrs_duration_ms().expect("QRS");
        assert!(
            (50.0..130.0).contains(&qrs),
            "beat {}: QRS {qrs} ms",
            b.index
        );
        let p = f.p_peak_ms.expect("P wave");
        assert!(
            (p - (b.r_peak_ms - 160.0)).abs() < 15.0,
            "beat {}: P at {p}",
            b.index
        );
        let t = f.t_peak_ms.expect("T wave");
        assert!(
            (t - (b.r_peak_ms + 260.0)).abs() < 25.0,
            "beat {}: T at {t}",
            b.index
        );
        let qt = f.qt_ms().expect("QT");
        assert!((300.0..450.0).contains(&qt), "beat {}: QT {qt}", b.index);
    }
    let m = d.median_beat.expect("median beat");
    let f = &m.leads[0].fiducials;
    assert!((m.rr_ms - 900.0).abs() < 3.0, "{}", m.rr_ms);
    assert!(f.qrs_onset_ms.expect("onset") < 0.0 && f.qrs_offset_ms.expect("offset") > 0.0);
    assert!((f.p_peak_ms.expect("P") + 160.0).abs() < 10.0, "{f:?}");
}

#[test]
fn a_pause_holds_no_beat_and_the_beats_around_it_are_found() {
    let mut r: Vec<f64> = (0..6).map(|k| 700.0 + 800.0 * f64::from(k)).collect();
    // A 3.2 s pause, then the rhythm again.
    r.extend((0..6).map(|k| 4700.0 + 3200.0 + 800.0 * f64::from(k)));
    let d = delineate_record(
        &strip(250.0, 13.0, &r, true, 0.02),
        &RecordConfig::default(),
    )
    .expect("delineates");
    let found: Vec<f64> = d.beats.iter().map(|b| b.r_peak_ms).collect();
    for &t in r.iter().filter(|&&t| t < 12_300.0) {
        assert!(
            nearest(&found, t) < 20.0,
            "beat at {t} ms not found: {found:?}"
        );
    }
    assert!(
        !found.iter().any(|&t| t > 4800.0 && t < 7800.0),
        "a beat in the pause: {found:?}"
    );
    let after = d
        .beats
        .iter()
        .find(|b| b.r_peak_ms > 7800.0)
        .expect("the beat after the pause");
    assert!((after.rr_ms.expect("RR") - 3200.0).abs() < 20.0);
    assert!(after.fused.t_end_ms.expect("T end") < after.r_peak_ms + 800.0);
}

#[test]
fn no_p_waves_are_reported_absent() {
    // Irregular RR, no P waves: what atrial fibrillation looks like to a delineator.
    let mut r = Vec::new();
    let mut t = 600.0;
    let mut noise = Noise(12345);
    while t < 14_000.0 {
        r.push(t);
        t += 750.0 + 250.0 * noise.next();
    }
    let d = delineate_record(
        &strip(360.0, 15.0, &r, false, 0.005),
        &RecordConfig::default(),
    )
    .expect("delineates");
    assert!(
        d.beats.len() >= r.len() - 2,
        "{} of {} beats",
        d.beats.len(),
        r.len()
    );
    let absent = d
        .beats
        .iter()
        .filter(|b| b.leads[0].flags.contains(&Flag::PWaveAbsent))
        .count();
    assert!(
        absent * 10 >= d.beats.len() * 8,
        "P absent in only {absent} of {} beats",
        d.beats.len()
    );
}
