//! WFDB reading (headers, format 212 and 16, MIT annotations) on synthetic bytes and on the
//! eight QT Database records in data/qtdb-dev, and the validation of the noise-aware
//! delineator against the first cardiologist's annotations (.q1c).

use std::path::PathBuf;

use cardiotwin_clinical::resample::resample_to_1khz;
use cardiotwin_clinical::wfdb::{
    Annotation, Record, decode_signals, parse_annotations, parse_header, read_annotations,
    read_record,
};
use cardiotwin_clinical::{DelineationConfig, WfdbError, delineate_beat};

const RECORDS: [&str; 8] = [
    "sel100", "sel114", "sel301", "sel803", "sele0104", "sel16265", "sel14046", "sel31",
];

fn qtdb() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../data/qtdb-dev"))
}

fn record(name: &str) -> Record {
    read_record(&qtdb().join(name)).unwrap_or_else(|e| panic!("{name}: {e}"))
}

#[test]
fn headers_of_the_qt_database_parse() {
    let text = std::fs::read_to_string(qtdb().join("sel100.hea")).expect("sel100.hea");
    let h = parse_header(&text).expect("header");
    assert_eq!(h.record_name, "sel100");
    assert_eq!(h.sample_rate_hz, 250.0);
    assert_eq!(h.samples_per_signal, 225_000);
    assert_eq!(h.signals.len(), 2);
    let s = &h.signals[0];
    assert_eq!(
        (
            s.format,
            s.gain_adu_per_unit,
            s.baseline_adu,
            s.adc_zero_adu
        ),
        (212, 200.0, 0, 1024)
    );
    assert_eq!(
        (s.adc_resolution_bits, s.initial_value_adu, s.checksum),
        (11, Some(945), Some(-13873))
    );
    assert_eq!(s.description, "MLII");
    assert_eq!(h.signals[1].description, "V5");
    assert!(h.comments.iter().any(|c| c.contains("69 M")));
    // Gain 0 means uncalibrated: WFDB's default of 200 adu/mV applies.
    let text = std::fs::read_to_string(qtdb().join("sel14046.hea")).expect("sel14046.hea");
    assert_eq!(
        parse_header(&text).expect("header").signals[0].gain_adu_per_unit,
        200.0
    );
}

#[test]
fn every_record_decodes_with_matching_checksums() {
    for name in RECORDS {
        let r = record(name);
        assert_eq!(r.samples_adu.len(), 2, "{name}");
        for i in 0..2 {
            assert_eq!(
                r.samples_adu[i].len() as u64,
                r.header.samples_per_signal,
                "{name}"
            );
            // The header's 16-bit checksum and first value are an independent check of the
            // 212 bit layout: one misplaced nibble changes both.
            assert_eq!(r.checksum_matches(i), Some(true), "{name} signal {i}");
        }
        let mv = r.signal_mv(0).expect("signal 0");
        let peak = mv.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        assert!(
            peak > 0.3 && peak < 10.24,
            "{name}: implausible amplitude {peak} mV"
        );
        assert!(r.signal_mv(2).is_err());
    }
}

#[test]
fn annotation_files_hold_the_cardiologist_beats() {
    for name in RECORDS {
        let q = read_annotations(&qtdb().join(format!("{name}.q1c"))).expect("q1c");
        assert!(
            q.windows(2).all(|w| w[0].sample <= w[1].sample),
            "{name}: not sorted"
        );
        let beats: Vec<usize> = (0..q.len()).filter(|&k| q[k].is_beat()).collect();
        assert!(beats.len() >= 29, "{name}: {} beats", beats.len());
        // Every annotated QRS is bracketed by its onset "(" and offset ")".
        let bracketed = beats
            .iter()
            .filter(|&&k| {
                k > 0 && q[k - 1].symbol() == "(" && q.get(k + 1).is_some_and(|a| a.symbol() == ")")
            })
            .count();
        assert!(bracketed >= 29, "{name}: {bracketed} bracketed QRS");
        // The annotated stretch lies in minute 10-15 of the 15-minute record.
        assert!(
            q[0].sample >= 150_000 && q[q.len() - 1].sample < 225_000,
            "{name}"
        );
        if name != "sel31" {
            let atr = read_annotations(&qtdb().join(format!("{name}.atr"))).expect("atr");
            let n = atr.iter().filter(|a| a.is_beat()).count();
            // 15 minutes of sinus-ish rhythm: 40 to 200 beats a minute.
            assert!((600..=3000).contains(&n), "{name}: {n} beats");
        }
    }
}

#[test]
fn format_212_and_16_decode_signed_samples() {
    let header = |fmt: u32, n: u64| {
        parse_header(&format!("rec 2 500 {n}\nrec.dat {fmt} 100(10)/mV 12 0 0 0 0 A\nrec.dat {fmt} 100(10)/mV 12 0 0 0 0 B\n"))
            .expect("header")
    };
    // 212: samples (1, -1) and (2047, -2048): b0 = low byte of s0, b1 = high nibbles
    // (s0 in the low nibble), b2 = low byte of s1.
    let dat = [0x01, 0xf0, 0xff, 0xff, 0x87, 0x00];
    let r = decode_signals(&header(212, 2), &dat).expect("212");
    assert_eq!(r.samples_adu, vec![vec![1, 2047], vec![-1, -2048]]);
    assert!((r.signal_mv(0).expect("mv")[0] - (1.0 - 10.0) / 100.0).abs() < 1e-12);
    let dat16 = [0x01, 0x00, 0xff, 0xff, 0x00, 0x80, 0xff, 0x7f];
    let r = decode_signals(&header(16, 2), &dat16).expect("16");
    assert_eq!(r.samples_adu, vec![vec![1, -32768], vec![-1, 32767]]);
    // Truncated file.
    assert!(matches!(
        decode_signals(&header(212, 3), &dat),
        Err(WfdbError::Truncated { .. })
    ));
    // Unknown length: whatever whole frames the file holds.
    let r = decode_signals(&header(16, 0), &dat16).expect("16");
    assert_eq!(r.samples_adu[0].len(), 2);
}

#[test]
fn headers_are_capped_and_checked_before_allocation() {
    assert!(matches!(
        parse_header(
            "big 2 250 4000000000\nbig.dat 212 200 12 0 0 0 0 A\nbig.dat 212 200 12 0 0 0 0 B\n"
        ),
        Err(WfdbError::TooLarge { .. })
    ));
    assert!(matches!(
        parse_header("many 1000 250 10\n"),
        Err(WfdbError::TooLarge { .. })
    ));
    assert!(matches!(
        parse_header("ms/3 2 250 10\n"),
        Err(WfdbError::MultiSegment { line: 1 })
    ));
    assert!(matches!(
        parse_header("r 2 250 10\nr.dat 212 200\n"),
        Err(WfdbError::MissingSignalLines { .. })
    ));
    assert!(matches!(
        parse_header("r 1 abc 10\n"),
        Err(WfdbError::BadField { line: 1, .. })
    ));
    assert!(matches!(
        parse_header("# only a comment\n"),
        Err(WfdbError::NoRecordLine)
    ));
    let h = parse_header("r 1 250 2\nr.dat 80 200 12 0 0 0 0 A\n").expect("header");
    assert!(matches!(
        decode_signals(&h, &[0; 4]),
        Err(WfdbError::UnsupportedFormat { format: 80, .. })
    ));
}

#[test]
fn mit_annotations_decode_skip_num_chn_and_aux() {
    let word = |code: u16, inc: u16| ((code << 10) | inc).to_le_bytes();
    let mut b = Vec::new();
    // SKIP by 100000 samples (PDP-11 order: high word, then low word).
    b.extend_from_slice(&word(59, 0));
    b.extend_from_slice(&(1u16).to_le_bytes()); // high 16 bits of 100000
    b.extend_from_slice(&((100_000u32 & 0xffff) as u16).to_le_bytes());
    b.extend_from_slice(&word(39, 5)); // "(" at +5
    b.extend_from_slice(&word(60, 1)); // its num = 1
    b.extend_from_slice(&word(1, 10)); // "N" at +10, num persists
    b.extend_from_slice(&word(62, 1)); // its chan = 1
    b.extend_from_slice(&word(63, 3)); // aux of 3 bytes, padded to 4
    b.extend_from_slice(b"abc\0");
    b.extend_from_slice(&word(40, 7)); // ")" at +7
    b.extend_from_slice(&word(0, 0)); // end
    let a = parse_annotations(&b).expect("annotations");
    let summary: Vec<(u64, &str, i8, u8)> = a
        .iter()
        .map(|x: &Annotation| (x.sample, x.symbol(), x.num, x.chan))
        .collect();
    assert_eq!(
        summary,
        vec![
            (100_005, "(", 1, 0),
            (100_015, "N", 1, 1),
            (100_022, ")", 1, 1)
        ]
    );
    assert_eq!(a[1].aux.as_deref(), Some("abc"));
    assert!(a[1].is_beat() && !a[0].is_beat());
    // A SKIP cut short.
    assert!(matches!(
        parse_annotations(&b[..4]),
        Err(WfdbError::AnnotationTruncated { .. })
    ));
}

fn mean_sd(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    (
        m,
        (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0)).sqrt(),
    )
}

/// Validation against the QT Database: every beat the first cardiologist annotated, both
/// leads delineated in noise-aware mode after resampling from 250 Hz to 1 kHz.
///
/// The beat window is what the delineator needs to be given (it is not a beat detector): it
/// starts 120 ms before the beat's .atr label (the q1c label for sel31, which has no .atr),
/// inside the PR segment, and ends at 62 % of the RR interval, before the next P wave. Leads
/// are combined as for a global measurement: the earliest QRS onset, the latest QRS offset,
/// and the T end of the lead whose T wave is largest relative to its QRS.
///
/// Measured (260 beats, errors = delineator - cardiologist, ms, mean +- SD):
/// QRS onset +1.4 +- 9.9, QRS offset +6.8 +- 13.6, T end -24.2 +- 42.8.
/// Published delineators reach about +-8 ms (SD) on the QRS boundaries and 15-30 ms on the
/// T end (Laguna et al. 1997; Martinez et al. 2004 report 4.6 +- 7.7, 0.8 +- 8.7 and
/// -1.6 +- 18.1). The QRS figures are close to that; the T end is worse, mostly in the
/// ischaemic records (sel301 from the ST change database, sele0104 from the European ST-T
/// database, sel31), where the T wave is small, flat or follows a depressed ST segment and a
/// threshold on the slope ends it early. The asserted bounds keep about 30 % margin over the
/// measured figures so a regression shows without the test being brittle.
#[test]
fn delineator_against_the_cardiologist_annotations() {
    let cfg = DelineationConfig::noise_aware();
    let mut err = [Vec::new(), Vec::new(), Vec::new()];
    let mut annotated = [0usize; 3];
    for name in RECORDS {
        let r = record(name);
        let leads: Vec<Vec<f64>> = (0..2).map(|i| r.signal_mv(i).expect("signal")).collect();
        let q = read_annotations(&qtdb().join(format!("{name}.q1c"))).expect("q1c");
        let labels: Vec<u64> = match read_annotations(&qtdb().join(format!("{name}.atr"))) {
            Ok(a) => a.iter().filter(|a| a.is_beat()).map(|a| a.sample).collect(),
            Err(_) => q.iter().filter(|a| a.is_beat()).map(|a| a.sample).collect(),
        };
        let mut rec_err = [Vec::new(), Vec::new(), Vec::new()];
        for (k, a) in q.iter().enumerate() {
            if !a.is_beat() {
                continue;
            }
            let onset = (k > 0 && q[k - 1].symbol() == "(").then(|| q[k - 1].sample as f64);
            let offset = q
                .get(k + 1)
                .filter(|b| b.symbol() == ")")
                .map(|b| b.sample as f64);
            let mut t_end = None;
            let mut in_t = false;
            for b in &q[k + 1..] {
                if b.is_beat() {
                    break;
                }
                in_t |= b.symbol() == "t";
                if in_t && b.symbol() == ")" {
                    t_end = Some(b.sample as f64);
                    break;
                }
            }
            // The beat label within 150 ms, and the next one for the RR interval.
            let Some(i) = labels.iter().position(|s| s.abs_diff(a.sample) < 38) else {
                continue;
            };
            let Some(next) = labels.get(i + 1) else {
                continue;
            };
            let r_peak = labels[i] as f64;
            let start = (r_peak - 30.0).round() as usize; // 120 ms at 250 Hz
            let end = (r_peak + 0.62 * (*next as f64 - r_peak)).round() as usize;
            let mut per_lead = Vec::new();
            for lead in &leads {
                let beat = resample_to_1khz(&lead[start..end], 250.0).expect("resample");
                let d = delineate_beat(&beat, &cfg, None).expect("delineate");
                // Back to 250 Hz samples of the record.
                let at = |t: Option<f64>| t.map(|ms| start as f64 + ms / 4.0);
                let t_size = match (d.t_amplitude_mv, d.thresholds) {
                    (Some(t), Some(th)) => t.abs() / th.scale_mv,
                    _ => 0.0,
                };
                per_lead.push((
                    at(d.qrs_onset_ms),
                    at(d.qrs_offset_ms),
                    at(d.t_end_ms),
                    t_size,
                ));
            }
            let found = [
                per_lead.iter().filter_map(|d| d.0).reduce(f64::min),
                per_lead.iter().filter_map(|d| d.1).reduce(f64::max),
                per_lead
                    .iter()
                    .filter(|d| d.2.is_some())
                    .max_by(|a, b| a.3.total_cmp(&b.3))
                    .and_then(|d| d.2),
            ];
            for (j, reference) in [onset, offset, t_end].into_iter().enumerate() {
                if let Some(reference) = reference {
                    annotated[j] += 1;
                    if let Some(f) = found[j] {
                        rec_err[j].push((f - reference) * 4.0);
                    }
                }
            }
        }
        let s = rec_err.each_ref().map(|e| mean_sd(e));
        println!(
            "{name}: onset {:+.1} +- {:.1}, offset {:+.1} +- {:.1}, T end {:+.1} +- {:.1} ms",
            s[0].0, s[0].1, s[1].0, s[1].1, s[2].0, s[2].1
        );
        for j in 0..3 {
            err[j].extend_from_slice(&rec_err[j]);
        }
    }
    let names = ["QRS onset", "QRS offset", "T end"];
    // (|mean| bound, SD bound), ms.
    let bounds = [(6.0, 13.0), (10.0, 18.0), (32.0, 56.0)];
    for j in 0..3 {
        let (m, sd) = mean_sd(&err[j]);
        println!(
            "{}: {:+.1} +- {:.1} ms over {} of {} annotated beats",
            names[j],
            m,
            sd,
            err[j].len(),
            annotated[j]
        );
        assert!(
            annotated[j] >= 250,
            "{}: only {} annotated beats",
            names[j],
            annotated[j]
        );
        assert!(
            err[j].len() * 100 >= annotated[j] * 97,
            "{}: found in {} of {} beats",
            names[j],
            err[j].len(),
            annotated[j]
        );
        assert!(
            m.abs() <= bounds[j].0 && sd <= bounds[j].1,
            "{}: error {m:+.1} +- {sd:.1} ms, bounds |mean| <= {}, SD <= {}",
            names[j],
            bounds[j].0,
            bounds[j].1
        );
    }
}
