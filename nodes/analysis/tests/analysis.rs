//! The analysis on synthetic sweep results whose biomarkers follow known linear laws: the
//! regressions, shares, transform effects and diagnoses must come back as constructed.

use std::collections::BTreeMap;

use cardiotwin_analysis::analysis::{Biomarker, Calibration, analyse, placement};
use cardiotwin_analysis::{RunSettings, SECTIONS, comparison, write_report};
use cardiotwin_clinical::Guideline;
use cardiotwin_pipeline::Scenario;
use cardiotwin_pipeline::job::{EcgTrace, JobResult, LeadResult, SetResult};

const LEADS: [&str; 12] = [
    "I", "II", "III", "aVR", "aVL", "aVF", "V1", "V2", "V3", "V4", "V5", "V6",
];

/// ST (mV) = 0.95 - 0.002 volume - 0.2 distance - 0.003 angle: near the cut-points, so some
/// anatomies are diagnosed and some not.
const ST: [f64; 4] = [0.95, -0.002, -0.2, -0.003];
/// QRSd (ms) = 20 + 0.5 volume + 3 distance + 0.05 angle.
const QRS: [f64; 4] = [20.0, 0.5, 3.0, 0.05];
/// How much V2's ST rises per mm of tz (the heatmap's known effect).
const ST_PER_TZ_MM: f64 = 0.001;

fn spread(i: usize, k: u64) -> f64 {
    let h = (i as u64 + 7)
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add(k.wrapping_mul(0xBF58_476D_1CE4_E5B9));
    let h = (h ^ (h >> 29)).wrapping_mul(0x94D0_49BB_1331_11EB);
    (h >> 11) as f64 / (1u64 << 53) as f64
}

fn set_names() -> Vec<String> {
    let mut v = vec!["baseline".to_string()];
    for mm in [-30, -20, -10, 10, 20, 30] {
        v.push(format!("tz{mm:+}mm"));
    }
    for deg in [-10, -5, 5, 10] {
        v.push(format!("spin{deg:+}deg"));
    }
    v
}

fn lead_result(name: &str, st: f64, qrs: f64, geometry: Option<(f64, f64)>) -> LeadResult {
    LeadResult {
        lead: name.into(),
        qrs_onset_ms: Some(0.0),
        qrs_offset_ms: Some(qrs),
        qrs_duration_ms: Some(qrs),
        st_mv: Some(st),
        threshold_mv: Some(0.1),
        t_peak_ms: Some(300.0),
        t_end_ms: Some(390.0),
        qt_ms: Some(390.0),
        tpte_ms: Some(90.0 + qrs / 10.0),
        t_amplitude_mv: Some(0.3),
        flags: vec![],
        centre_relative_distance: geometry.map(|(d, _)| d + 0.2),
        zone_distance_mm: geometry.map(|(d, _)| d * 50.0),
        zone_relative_distance: geometry.map(|(d, _)| d),
        zone_angle_deg: geometry.map(|(_, a)| a),
    }
}

/// Eight subjects (four female, smaller and farther), healthy and anteroseptal ischemia.
fn results() -> Vec<JobResult> {
    let mut out = Vec::new();
    for s in 0..8 {
        let female = s % 2 == 0;
        let volume = if female { 90.0 } else { 125.0 } + 10.0 * spread(s, 1);
        for (k, scenario) in [Scenario::Healthy, Scenario::IschemiaAnteroseptal]
            .into_iter()
            .enumerate()
        {
            let ischemic = scenario != Scenario::Healthy;
            let sets = set_names()
                .iter()
                .enumerate()
                .map(|(id, name)| {
                    let tz = placement(name)
                        .filter(|(a, _)| *a == "tz")
                        .map_or(0.0, |p| p.1);
                    let leads = LEADS
                        .iter()
                        .enumerate()
                        .map(|(li, l)| {
                            let precordial = l.starts_with('V');
                            // Geometry per subject and lead: the placements differ only in tz.
                            let i = s * 1000 + li;
                            let d = if female { 2.0 } else { 1.6 } + 0.6 * spread(i, 2);
                            let a = if female { 50.0 } else { 42.0 } + 30.0 * spread(i, 3);
                            let st = if ischemic && precordial {
                                ST[0]
                                    + ST[1] * volume
                                    + ST[2] * d
                                    + ST[3] * a
                                    + if *l == "V2" { ST_PER_TZ_MM * tz } else { 0.0 }
                            } else {
                                0.01
                            };
                            let qrs = QRS[0] + QRS[1] * volume + QRS[2] * d + QRS[3] * a;
                            lead_result(l, st, qrs, (ischemic && precordial).then_some((d, a)))
                        })
                        .collect::<Vec<_>>();
                    let max_qrs = leads
                        .iter()
                        .filter_map(|l| l.qrs_duration_ms)
                        .reduce(f64::max);
                    SetResult {
                        set_id: id as u32,
                        set_name: name.clone(),
                        st_elevation: false,
                        elevated_leads: vec![],
                        contiguous_pairs: vec![],
                        st_depression: false,
                        qrs_prolonged: max_qrs.is_some_and(|q| q > 100.0),
                        max_qrs_duration_ms: max_qrs,
                        tpte_prolonged: false,
                        leads,
                    }
                })
                .collect();
            let trace: BTreeMap<String, Vec<f32>> = LEADS
                .iter()
                .map(|l| {
                    (
                        l.to_string(),
                        (0..400)
                            .map(|t| {
                                if (10..40).contains(&t) {
                                    0.5
                                } else if t == 50 {
                                    -0.5
                                } else {
                                    0.0
                                }
                            })
                            .collect(),
                    )
                })
                .collect();
            out.push(JobResult {
                job_id: format!("s{s}_{}", scenario.name()),
                index: s * 2 + k,
                subject: format!("subject-{s}"),
                subject_id: format!("synthetic-{s}"),
                sex: if female { "F" } else { "M" }.into(),
                age_years: 60.0,
                scenario,
                varied: BTreeMap::new(),
                cells: 1000,
                backend: "cpu".into(),
                ecg_on_device: false,
                activation_method: "purkinje".into(),
                stepping: "multirate".into(),
                simulation_wall_s: 1.0,
                ode_work_fraction: None,
                ecg_scale: "clinical".into(),
                ecg_source: "isotropic".into(),
                myocardial_volume_ml: volume,
                simulated_ms: 400.0,
                max_activation_ms: Some(80.0),
                worker: "w".into(),
                host: "synthetic".into(),
                wall_s: 1.0,
                cell_steps_per_s: 1.0,
                sets,
                geometry: None,
                excluded_sets: vec![],
                baseline_ecg: Some(EcgTrace {
                    t0_ms: 0.0,
                    sample_rate_hz: 1000.0,
                    leads_mv: trace,
                }),
                zone_block: None,
            });
        }
    }
    out
}

fn close(got: f64, want: f64, tol: f64) -> bool {
    (got - want).abs() <= tol * want.abs().max(1e-9)
}

#[test]
fn regressions_recover_the_constructed_coefficients_and_shares() {
    let results = results();
    let a = analyse(&results, &Calibration::None, Guideline::PaperSimplified).expect("analysis");
    assert_eq!(a.jobs, 16);
    assert_eq!(a.cohort.len(), 8);
    assert_eq!(a.placements, 11);
    let reg = |b: Biomarker| {
        a.regressions
            .iter()
            .find(|r| r.scenario == Scenario::IschemiaAnteroseptal && r.biomarker == b)
            .expect("regression")
    };
    // QRS follows its law exactly (no tz term): coefficients to 1e-6.
    let q = reg(Biomarker::QrsDurationMs);
    assert_eq!(q.n, 8 * 11 * 6);
    for (got, want) in q.coefficients.iter().zip(&QRS[1..]) {
        assert!(close(*got, *want, 1e-6), "QRS {got} vs {want}");
    }
    assert!(q.r_squared > 0.999_999);
    // Shares: coefficient x (F - M) of the factor over (F - M) of QRS, and they add up to 100%
    // when the law is exact and linear.
    let total: f64 = q.shares_percent.iter().sum();
    assert!((total - 100.0).abs() < 1e-6, "{:?}", q.shares_percent);
    for j in 0..3 {
        let want = 100.0 * q.coefficients[j] * q.factor_differences[j] / q.sex_difference;
        assert!(close(q.shares_percent[j], want, 1e-9));
    }
    assert!(q.factor_differences[0] < -20.0, "female hearts are smaller");
    // Independent factors: low VIF, as the paper's (at most 1.4).
    assert!(q.vif.iter().all(|v| (1.0..3.0).contains(v)), "{:?}", q.vif);
    // ST carries V2's tz term on top: coefficients still come back closely.
    let st = reg(Biomarker::StMv);
    for (got, want) in st.coefficients.iter().zip(&ST[1..]) {
        assert!(close(*got, *want, 0.05), "ST {got} vs {want}");
    }
    // Healthy hearts have no zone: no regression for them.
    assert!(
        a.regressions
            .iter()
            .all(|r| r.scenario != Scenario::Healthy)
    );
}

#[test]
fn transform_effects_diagnoses_and_geometry_follow_the_construction() {
    let results = results();
    let a = analyse(&results, &Calibration::None, Guideline::PaperSimplified).expect("analysis");
    let tz_v2 = a
        .transforms
        .iter()
        .find(|t| {
            t.scenario == Scenario::IschemiaAnteroseptal
                && t.biomarker == Biomarker::StMv
                && t.axis == "tz"
                && t.lead == "V2"
        })
        .expect("tz effect on V2");
    assert!((tz_v2.range - 60.0).abs() < 1e-9);
    assert!(
        close(tz_v2.effect, ST_PER_TZ_MM * 60.0, 1e-6),
        "{}",
        tz_v2.effect
    );
    let tz_v5 = a
        .transforms
        .iter()
        .find(|t| {
            t.scenario == Scenario::IschemiaAnteroseptal
                && t.biomarker == Biomarker::StMv
                && t.axis == "tz"
                && t.lead == "V5"
        })
        .expect("tz effect on V5");
    assert!(tz_v5.effect.abs() < 0.02, "{}", tz_v5.effect);

    // Healthy: ST 0.01 everywhere, never STEMI; ischemia: precordial ST around the
    // cut-points, so some anatomies are diagnosed and some are not.
    let mut ischemic = (0, 0);
    for r in &a.stemi {
        match r.scenario {
            Scenario::Healthy => assert_eq!(r.anatomies.count, 0, "{r:?}"),
            _ => {
                ischemic.0 += r.anatomies.count;
                ischemic.1 += r.anatomies.total;
            }
        }
    }
    assert!(ischemic.0 > 0 && ischemic.0 < ischemic.1, "{ischemic:?}");
    // Female electrodes are farther from the zone, by construction.
    let dist = |sex: &str| {
        a.geometry
            .iter()
            .find(|g| g.sex == sex && g.lead == "V3")
            .and_then(|g| g.relative_distance)
            .expect("distance")
            .mean
    };
    assert!(dist("F") > dist("M") + 0.2);
    // Every anatomy's mean QRS is the mean of its leads.
    let lm = a
        .lead_means
        .iter()
        .find(|r| r.scenario == Scenario::Healthy && r.sex == "F")
        .expect("row");
    assert_eq!(lm.qrs_values.len(), 4 * 11);
    // Calibration to a reference peak-to-peak QRS of 2 mV scales ST by 2 / 1.0 (the traces'
    // QRS spans -0.5 to 0.5 mV).
    let cal = Calibration::ClinicalQrsPeakToPeak {
        reference_mv: 2.0,
        source: "test".into(),
    };
    let scaled = analyse(&results, &cal, Guideline::PaperSimplified).expect("calibrated");
    assert!(
        close(scaled.amplitude.factor, 2.0, 1e-6),
        "{}",
        scaled.amplitude.factor
    );
    let st_of = |x: &cardiotwin_analysis::Analysis| {
        x.biomarkers
            .iter()
            .find(|r| {
                r.scenario == Scenario::IschemiaAnteroseptal && r.sex == "M" && r.lead == "V3"
            })
            .and_then(|r| r.st_mv)
            .expect("st")
            .mean
    };
    assert!(close(st_of(&scaled), 2.0 * st_of(&a), 1e-9));
    // Anatomy-aware thresholds: every ischemic and healthy anatomy is counted once.
    let counted: usize = a.thresholds.rows.iter().map(|r| r.anatomies).sum();
    assert_eq!(counted, 16 * 11);
    assert!(
        a.thresholds
            .rows
            .iter()
            .all(|r| r.adjusted_positive + r.lost >= r.recovered)
    );
}

#[test]
fn the_report_has_every_section_and_its_tables() {
    let results = results();
    let a = analyse(&results, &Calibration::None, Guideline::PaperSimplified).expect("analysis");
    assert!(comparison(&a).len() >= 20);
    let dir = std::env::temp_dir().join(format!("ct-study-report-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let files = write_report(
        &a,
        &results,
        &RunSettings {
            study_name: "synthetic <test>".into(),
            study_file: "none".into(),
            study_text: "[sweep]\nname = \"synthetic\"\n".into(),
            cardiotwin_version: "test".into(),
            notes: vec![],
        },
        &dir,
    )
    .expect("report");
    let html = std::fs::read_to_string(&files.html).expect("html");
    for (id, title) in SECTIONS {
        assert!(
            html.contains(&format!("id=\"{id}\"")),
            "section {id} missing"
        );
        assert!(html.contains(title), "{title}");
    }
    assert!(html.contains("synthetic &lt;test&gt;") && !html.contains("<test>"));
    assert!(html.contains("<svg") && !html.contains("<script"));
    assert!(
        html.contains("71.6 ± 6.8 ms"),
        "the paper's healthy female QRSd is quoted"
    );
    assert_eq!(files.tables.len(), 9);
    let reg = std::fs::read_to_string(dir.join("regressions.csv")).expect("csv");
    let rows: Vec<&str> = reg.lines().collect();
    assert!(rows[0].starts_with("scenario,biomarker,factor,coefficient,vif"));
    assert_eq!(rows.len(), 1 + 3 * 3, "three biomarkers x three factors");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&files.json).expect("json")).expect("parse");
    assert!(
        json["analysis"]["regressions"]
            .as_array()
            .is_some_and(|r| r.len() == 3)
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_inputs_are_named() {
    let err = analyse(&[], &Calibration::None, Guideline::PaperSimplified).expect_err("empty");
    assert!(err.to_string().contains("no finished job"), "{err}");
    let mut r = results();
    r[0].sex = "X".into();
    let err = analyse(&r, &Calibration::None, Guideline::PaperSimplified).expect_err("sex");
    assert!(err.to_string().contains("s0_healthy sex"), "{err}");
    let mut r = results();
    for j in &mut r {
        j.baseline_ecg = None;
    }
    let cal = Calibration::ClinicalQrsPeakToPeak {
        reference_mv: 1.0,
        source: "x".into(),
    };
    let err = analyse(&r, &cal, Guideline::PaperSimplified).expect_err("no traces");
    assert!(err.to_string().contains("baseline ECG traces"), "{err}");
}

/// The twin check (`cardiotwin bench subject`) on a constructed job: a simulated QRS that
/// starts 12 ms into its trace is aligned with a recorded QRS cut at its onset, and the
/// inverted lead is the one found.
mod twin_check {
    use super::*;
    use cardiotwin_analysis::twin::check_twin;
    use cardiotwin_anatomy::dti::{CLINICAL_LEADS, ClinicalEcg};

    const ONSET_MS: usize = 12;

    /// An R then a smaller S, two triangles over 80 samples.
    fn rs() -> Vec<f64> {
        (0..80)
            .map(|i| {
                let t = f64::from(i);
                (1.0 - (t - 30.0).abs() / 12.0).max(0.0)
                    - 0.3 * (1.0 - (t - 55.0).abs() / 10.0).max(0.0)
            })
            .collect()
    }

    /// Every lead R-dominant except V4, which is inverted; lead I's onset is the earliest.
    fn job() -> JobResult {
        let mut j = results().swap_remove(0);
        j.job_id = "twin_healthy".into();
        j.sets.truncate(1);
        for (i, l) in j.sets[0].leads.iter_mut().enumerate() {
            l.qrs_onset_ms = Some((ONSET_MS + i.min(3)) as f64);
            l.qrs_duration_ms = Some(78.0 + i as f64);
        }
        let trace = LEADS
            .iter()
            .map(|l| {
                let sign = if *l == "V4" { -1.0 } else { 1.0 };
                let mut v = vec![0.0_f32; ONSET_MS];
                v.extend(rs().iter().map(|x| (sign * 1.7 * x) as f32));
                v.extend(std::iter::repeat_n(0.0, 200));
                (l.to_string(), v)
            })
            .collect();
        j.baseline_ecg = Some(EcgTrace {
            t0_ms: 0.0,
            sample_rate_hz: 1000.0,
            leads_mv: trace,
        });
        j
    }

    fn recording() -> ClinicalEcg {
        let row: Vec<String> = rs().iter().map(|v| format!("{:.6}", 900.0 * v)).collect();
        let text = format!("{}\n", row.join(",")).repeat(CLINICAL_LEADS.len());
        ClinicalEcg::parse("recorded.csv", &text).expect("parses")
    }

    #[test]
    fn onsets_are_aligned_and_the_inverted_lead_is_the_one_that_fails() {
        let c = check_twin(&job(), &recording()).expect("the check runs");
        assert_eq!(c.leads.len(), 8);
        assert_eq!(c.leads_matching, 7);
        assert_eq!(c.recorded_qrs_ms, 80.0);
        // The twelve durations 78..89 ms: the median is the seventh.
        assert_eq!(c.simulated_qrs_ms, 84.0);
        for m in &c.leads {
            let want = if m.lead.to_string() == "V4" {
                -1.0
            } else {
                1.0
            };
            assert!((m.correlation - want).abs() < 1e-4, "{m:?}");
            assert_eq!(m.deflections_match(), want > 0.0, "{m:?}");
        }
        assert!((c.mean_correlation - 0.75).abs() < 1e-4);
    }

    #[test]
    fn a_job_without_what_the_check_reads_is_refused_by_name() {
        let refused = |j: &JobResult| {
            check_twin(j, &recording())
                .expect_err("refused")
                .to_string()
        };
        let mut j = job();
        j.baseline_ecg = None;
        assert!(refused(&j).contains("twin_healthy kept no baseline ECG"));
        let mut j = job();
        j.sets[0].set_id = 3;
        assert!(refused(&j).contains("no baseline placement"));
        let mut j = job();
        if let Some(t) = j.baseline_ecg.as_mut() {
            t.sample_rate_hz = 500.0;
        }
        assert!(refused(&j).contains("500 Hz"));
        let mut j = job();
        if let Some(t) = j.baseline_ecg.as_mut() {
            t.leads_mv.remove("V5");
        }
        assert!(refused(&j).contains("no lead V5"));
    }
}
