//! The CSV reader's refusals (row and column named), and `delineate_csv` end to end: beat
//! selection, resampling and the exact JSON shape of issue 7.

mod common;

use cardiotwin_clinical::{
    ClinicalError, CsvError, Flag, Lead, Sex, delineate_csv, parse_csv, read_csv,
};
use common::{Beat, csv_text};

fn csv_err(text: &str) -> CsvError {
    match parse_csv(text) {
        Err(e) => e,
        Ok(_) => panic!("accepted a malformed CSV:\n{text}"),
    }
}

/// Header plus `rows` rows of a 1 kHz trace with two leads (V2 and an extra column).
fn good_rows(rows: usize) -> String {
    let mut s = String::from("t_ms,V2,comment,II\n");
    for i in 0..rows {
        s.push_str(&format!("{i},0.{i},x,-0.5\n"));
    }
    s
}

#[test]
fn a_valid_csv_keeps_known_leads_and_ignores_extra_columns() {
    let ecg = parse_csv(&good_rows(20)).expect("valid");
    assert_eq!(
        ecg.leads.keys().copied().collect::<Vec<_>>(),
        vec![Lead::II, Lead::V2]
    );
    assert!((ecg.sample_rate_hz - 1000.0).abs() < 1e-9);
    assert_eq!(ecg.len(), 20);
    assert_eq!(ecg.leads[&Lead::II][3], -0.5);
    // CRLF line ends and blank lines are accepted.
    let crlf = good_rows(20).replace('\n', "\r\n\r\n");
    assert_eq!(parse_csv(&crlf).expect("crlf").len(), 20);
}

#[test]
fn missing_header_is_refused_at_row_1() {
    let text = good_rows(20).lines().skip(1).collect::<Vec<_>>().join("\n");
    match csv_err(&text) {
        CsvError::MissingHeader { row, found } => {
            assert_eq!(row, 1);
            assert_eq!(found, "0");
        }
        e => panic!("{e}"),
    }
    assert!(matches!(csv_err(""), CsvError::Empty));
    assert!(matches!(
        csv_err("time,V1\n0,1\n"),
        CsvError::MissingHeader { row: 1, .. }
    ));
}

#[test]
fn ragged_row_is_refused_with_its_row() {
    let mut lines: Vec<String> = good_rows(20).lines().map(str::to_owned).collect();
    lines[4] = "3,0.1,x".to_owned(); // row 5 of the file
    let e = csv_err(&lines.join("\n"));
    match &e {
        CsvError::Ragged {
            row,
            expected,
            found,
        } => assert_eq!((*row, *expected, *found), (5, 4, 3)),
        e => panic!("{e}"),
    }
    assert!(e.to_string().starts_with("row 5:"), "{e}");
}

#[test]
fn non_number_is_refused_with_row_and_column() {
    let mut lines: Vec<String> = good_rows(20).lines().map(str::to_owned).collect();
    lines[3] = "2,0.2,x,abc".to_owned(); // row 4, column 4 (II)
    let e = csv_err(&lines.join("\n"));
    match &e {
        CsvError::NotANumber {
            row,
            column,
            name,
            value,
        } => {
            assert_eq!(
                (*row, *column, name.as_str(), value.as_str()),
                (4, 4, "II", "abc")
            );
        }
        e => panic!("{e}"),
    }
    assert!(e.to_string().contains("row 4, column 4 (II)"), "{e}");
    // Infinite and NaN values are not numbers an ECG can hold.
    lines[3] = "2,NaN,x,0".to_owned();
    assert!(matches!(
        csv_err(&lines.join("\n")),
        CsvError::NotANumber {
            row: 4,
            column: 2,
            ..
        }
    ));
    // The extra column is never parsed.
    lines[3] = "2,0.2,not a number either,0".to_owned();
    assert!(parse_csv(&lines.join("\n")).is_ok());
}

#[test]
fn uneven_or_backward_time_is_refused_with_its_row() {
    let mut lines: Vec<String> = good_rows(20).lines().map(str::to_owned).collect();
    lines[6] = "6.5,0.1,x,0".to_owned(); // row 7: a step of 2.5 ms after 1 ms steps
    match csv_err(&lines.join("\n")) {
        CsvError::UnevenTimeStep {
            row,
            step_ms,
            expected_ms,
        } => {
            assert_eq!(row, 7);
            assert!((step_ms - 2.5).abs() < 1e-12 && (expected_ms - 1.0).abs() < 1e-12);
        }
        e => panic!("{e}"),
    }
    lines[6] = "4,0.1,x,0".to_owned();
    assert!(matches!(
        csv_err(&lines.join("\n")),
        CsvError::NonIncreasingTime { row: 7, .. }
    ));
    // Rounded timestamps of a 360 Hz trace are even enough.
    let mut s = String::from("t_ms,I\n");
    for i in 0..40 {
        s.push_str(&format!("{:.2},0\n", i as f64 * 1000.0 / 360.0));
    }
    let ecg = parse_csv(&s).expect("360 Hz");
    assert!((ecg.sample_rate_hz - 360.0).abs() < 0.1);
}

#[test]
fn header_without_leads_or_with_duplicates_is_refused() {
    assert!(matches!(
        csv_err("t_ms,foo\n0,1\n"),
        CsvError::NoLeadColumns { row: 1 }
    ));
    assert!(matches!(
        csv_err("t_ms,V1,V1\n0,1,1\n"),
        CsvError::DuplicateColumn {
            row: 1,
            column: 3,
            ..
        }
    ));
    assert!(matches!(
        csv_err(&good_rows(5)),
        CsvError::TooFewRows { found: 5, .. }
    ));
}

#[test]
fn read_csv_names_the_path() {
    let path = std::path::Path::new("/nonexistent/cardiotwin/ecg.csv");
    match read_csv(path) {
        Err(ClinicalError::Io { path: p, .. }) => assert_eq!(p, path),
        other => panic!("{other:?}"),
    }
}

#[test]
fn sex_parses_from_f_and_m() {
    assert_eq!("F".parse::<Sex>().expect("F"), Sex::Female);
    assert_eq!("M".parse::<Sex>().expect("M"), Sex::Male);
    assert!("X".parse::<Sex>().is_err());
    assert_eq!(Sex::Female.to_string(), "F");
}

#[test]
fn delineate_csv_reports_every_lead_in_the_issue_json_shape() {
    let beat = Beat::normal();
    let mut flat_t = Beat::normal();
    flat_t.t_lobes.clear();
    let text = csv_text(
        &[("V2", beat.samples()), ("V3", flat_t.samples())],
        1000.0,
        0.0,
    );
    let report = delineate_csv(&text, Sex::Female, 55.0, None).expect("report");
    let json: serde_json::Value =
        serde_json::from_str(&report.to_json_pretty().expect("json")).expect("parse back");
    let top: Vec<&str> = json
        .as_object()
        .expect("object")
        .keys()
        .map(String::as_str)
        .collect();
    assert_eq!(top, vec!["diagnosis", "leads"]);
    let leads = json["leads"].as_object().expect("leads");
    assert_eq!(leads.keys().collect::<Vec<_>>(), vec!["V2", "V3"]);
    let lead_keys = [
        "flags",
        "qrs_duration_ms",
        "qrs_offset_ms",
        "qrs_onset_ms",
        "qt_ms",
        "st_mv",
        "t_amplitude_mv",
        "t_end_ms",
        "t_peak_ms",
        "tpte_ms",
    ];
    for (_, v) in leads {
        let mut keys: Vec<&str> = v
            .as_object()
            .expect("lead")
            .keys()
            .map(String::as_str)
            .collect();
        keys.sort_unstable();
        assert_eq!(keys, lead_keys);
    }
    // The lead without a T wave: null, never an invented number, and the flag says why.
    assert!(json["leads"]["V3"]["t_end_ms"].is_null());
    assert!(json["leads"]["V3"]["qt_ms"].is_null());
    assert_eq!(
        json["leads"]["V3"]["flags"],
        serde_json::json!(["t_wave_absent"])
    );
    assert!(json["leads"]["V2"]["qt_ms"].is_number());
    let mut diag_keys: Vec<&str> = json["diagnosis"]
        .as_object()
        .expect("diagnosis")
        .keys()
        .map(String::as_str)
        .collect();
    diag_keys.sort_unstable();
    assert_eq!(
        diag_keys,
        vec![
            "contiguous_pairs",
            "elevated_leads",
            "max_qrs_duration_ms",
            "qrs_prolonged",
            "st_depression",
            "st_elevation",
            "thresholds_mv",
            "tpte_prolonged",
        ]
    );
    assert_eq!(
        json["diagnosis"]["thresholds_mv"],
        serde_json::json!({"V2": 0.15, "V3": 0.15})
    );
    // The JSON reads back into the same report (the detail is not part of the JSON).
    let back: cardiotwin_clinical::Report =
        serde_json::from_value(json).expect("report from its own JSON");
    assert_eq!(back.leads, report.leads);
}

#[test]
fn st_elevation_beat_through_csv_is_diagnosed() {
    let mut ste = Beat::normal();
    ste.st_mv = 0.2;
    ste.t_lobes = vec![(180.0, 240.0, 0.4)];
    let text = csv_text(
        &[
            ("V2", ste.samples()),
            ("V3", ste.samples()),
            ("V5", Beat::normal().samples()),
        ],
        1000.0,
        0.0,
    );
    let woman = delineate_csv(&text, Sex::Female, 30.0, None).expect("report");
    assert!(woman.diagnosis.st_elevation);
    assert_eq!(woman.diagnosis.contiguous_pairs, vec![[Lead::V2, Lead::V3]]);
    // 0.2 mV is below the 0.25 mV cut-point of a man under 40.
    let young_man = delineate_csv(&text, Sex::Male, 30.0, None).expect("report");
    assert!(!young_man.diagnosis.st_elevation);
}

#[test]
fn a_250_hz_csv_is_resampled_and_delineated() {
    let beat = Beat::normal();
    let text = csv_text(&[("II", beat.samples_at(250.0))], 250.0, 0.0);
    let report = delineate_csv(&text, Sex::Male, 60.0, None).expect("report");
    let ii = &report.leads[&Lead::II];
    assert!(ii.flags.contains(&Flag::Resampled), "{:?}", ii.flags);
    for (what, got, truth, tol) in [
        ("onset", ii.qrs_onset_ms, beat.qrs_onset_ms, 8.0),
        ("offset", ii.qrs_offset_ms, beat.qrs_offset_ms(), 8.0),
        ("T peak", ii.t_peak_ms, beat.t_peak_ms(), 4.0),
        ("T end", ii.t_end_ms, beat.t_end_ms(), 8.0),
    ] {
        let g = got.unwrap_or_else(|| panic!("{what} missing"));
        assert!((g - truth).abs() <= tol, "{what}: {g} vs {truth}");
    }
}

#[test]
fn the_last_beat_is_the_default_and_beat_start_moves_the_time_origin() {
    let beat = Beat::normal().samples();
    let three: Vec<f64> = beat.iter().chain(&beat).chain(&beat).copied().collect();
    // The file's time axis starts at 100 ms.
    let text = csv_text(&[("V5", three.clone()), ("I", three)], 1000.0, 100.0);
    let single = delineate_csv(
        &csv_text(&[("V5", beat)], 1000.0, 0.0),
        Sex::Male,
        60.0,
        None,
    )
    .expect("single");
    let s = &single.leads[&Lead::V5];
    // Default: last beat, times from the first sample.
    let last = delineate_csv(&text, Sex::Male, 60.0, None).expect("last");
    let l = &last.leads[&Lead::V5];
    for (a, b) in [
        (l.qrs_onset_ms, s.qrs_onset_ms),
        (l.t_end_ms, s.t_end_ms),
        (l.t_peak_ms, s.t_peak_ms),
    ] {
        let (a, b) = (a.expect("found"), b.expect("found"));
        assert!((a - (b + 1200.0)).abs() <= 1.0, "{a} vs {b} + 1200");
    }
    // --beat-start-ms on the file's axis: the second beat starts at 700 ms; times from there.
    let chosen = delineate_csv(&text, Sex::Male, 60.0, Some(1300.0)).expect("chosen");
    let c = &chosen.leads[&Lead::V5];
    assert_eq!(c.qrs_onset_ms, s.qrs_onset_ms);
    assert_eq!(c.qrs_offset_ms, s.qrs_offset_ms);
    assert_eq!(c.t_end_ms, s.t_end_ms);
    // A beat start outside the trace is refused.
    assert!(matches!(
        delineate_csv(&text, Sex::Male, 60.0, Some(50.0)),
        Err(ClinicalError::BeatWindowOutOfRange { .. })
    ));
    assert!(matches!(
        delineate_csv(&text, Sex::Male, f64::NAN, None),
        Err(ClinicalError::InvalidAge { .. })
    ));
}

#[test]
fn a_chosen_window_delineates_that_beat_only() {
    use cardiotwin_clinical::{BeatSelection, DelineationConfig, delineate_ecg};
    let beat = Beat::normal().samples();
    let two: Vec<f64> = beat.iter().chain(&beat).copied().collect();
    let ecg = parse_csv(&csv_text(&[("V4", two)], 1000.0, 0.0)).expect("csv");
    let cfg = DelineationConfig::paper();
    let first = delineate_ecg(
        &ecg,
        BeatSelection::Window {
            start_ms: 0.0,
            end_ms: 600.0,
        },
        &cfg,
        None,
    )
    .expect("first beat");
    let second = delineate_ecg(
        &ecg,
        BeatSelection::Window {
            start_ms: 600.0,
            end_ms: 1200.0,
        },
        &cfg,
        None,
    )
    .expect("second beat");
    assert_eq!(first.leads[&Lead::V4], second.leads[&Lead::V4]);
    assert_eq!((second.beat_start_ms, second.beat_end_ms), (0.0, 600.0));
    for bad in [
        (-1.0, 600.0),
        (600.0, 600.0),
        (0.0, 1300.0),
        (f64::NAN, 10.0),
    ] {
        assert!(matches!(
            delineate_ecg(
                &ecg,
                BeatSelection::Window {
                    start_ms: bad.0,
                    end_ms: bad.1
                },
                &cfg,
                None
            ),
            Err(ClinicalError::BeatWindowOutOfRange { .. })
        ));
    }
}
