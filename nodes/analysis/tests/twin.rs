//! The twin check on a constructed job: a simulated QRS that starts 12 ms into its trace is
//! aligned with a recorded QRS cut at its onset, and a lead of the wrong polarity is found.

use std::collections::BTreeMap;

use cardiotwin_analysis::twin::check_twin;
use cardiotwin_anatomy::dti::{CLINICAL_LEADS, ClinicalEcg};
use cardiotwin_pipeline::Scenario;
use cardiotwin_pipeline::job::{EcgTrace, JobResult, LeadResult, SetResult};

const LEADS: [&str; 12] = [
    "I", "II", "III", "aVR", "aVL", "aVF", "V1", "V2", "V3", "V4", "V5", "V6",
];
const ONSET_MS: usize = 12;

/// An R then an S over 80 samples.
fn rs(r: f64, s: f64) -> Vec<f64> {
    (0..80)
        .map(|i| {
            let t = i as f64;
            r * (-((t - 30.0) / 8.0).powi(2)).exp() - s * (-((t - 55.0) / 8.0).powi(2)).exp()
        })
        .collect()
}

fn lead(name: &str, onset: f64, qrs: f64) -> LeadResult {
    LeadResult {
        lead: name.into(),
        qrs_onset_ms: Some(onset),
        qrs_offset_ms: Some(onset + qrs),
        qrs_duration_ms: Some(qrs),
        st_mv: Some(0.0),
        threshold_mv: Some(0.1),
        t_peak_ms: None,
        t_end_ms: None,
        qt_ms: None,
        tpte_ms: None,
        t_amplitude_mv: None,
        flags: vec![],
        centre_relative_distance: None,
        zone_distance_mm: None,
        zone_relative_distance: None,
        zone_angle_deg: None,
    }
}

/// Every lead R-dominant except V4, which is inverted; lead I's onset is the earliest.
fn job() -> JobResult {
    let trace: BTreeMap<String, Vec<f32>> = LEADS
        .iter()
        .map(|l| {
            let sign = if *l == "V4" { -1.0 } else { 1.0 };
            let mut v = vec![0.0_f32; ONSET_MS];
            v.extend(rs(1.0, 0.3).iter().map(|x| (sign * 1.7 * x) as f32));
            v.extend(std::iter::repeat_n(0.0, 200));
            (l.to_string(), v)
        })
        .collect();
    let leads = LEADS
        .iter()
        .enumerate()
        .map(|(i, l)| lead(l, (ONSET_MS + i.min(3)) as f64, 78.0 + i as f64))
        .collect();
    JobResult {
        job_id: "twin_healthy".into(),
        index: 0,
        subject: "dti004:data/dti004".into(),
        subject_id: "DTI004".into(),
        sex: "M".into(),
        age_years: 60.0,
        scenario: Scenario::Healthy,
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
        myocardial_volume_ml: 100.0,
        simulated_ms: 300.0,
        max_activation_ms: Some(80.0),
        worker: "w".into(),
        host: "test".into(),
        wall_s: 1.0,
        cell_steps_per_s: 1.0,
        sets: vec![SetResult {
            set_id: 0,
            set_name: "baseline".into(),
            st_elevation: false,
            elevated_leads: vec![],
            contiguous_pairs: vec![],
            st_depression: false,
            qrs_prolonged: false,
            max_qrs_duration_ms: Some(89.0),
            tpte_prolonged: false,
            leads,
        }],
        geometry: None,
        excluded_sets: vec![],
        baseline_ecg: Some(EcgTrace {
            t0_ms: 0.0,
            sample_rate_hz: 1000.0,
            leads_mv: trace,
        }),
        zone_block: None,
    }
}

fn recording() -> ClinicalEcg {
    let text: String = CLINICAL_LEADS
        .iter()
        .map(|_| {
            let row: Vec<String> = rs(1.0, 0.3)
                .iter()
                .map(|v| format!("{:.6}", 900.0 * v))
                .collect();
            row.join(",") + "\n"
        })
        .collect();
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
    let mut j = job();
    j.baseline_ecg = None;
    let e = check_twin(&j, &recording()).expect_err("refused");
    assert!(
        e.to_string().contains("twin_healthy kept no baseline ECG"),
        "{e}"
    );
    let mut j = job();
    j.sets[0].set_id = 3;
    assert!(
        check_twin(&j, &recording())
            .expect_err("refused")
            .to_string()
            .contains("no baseline placement")
    );
    let mut j = job();
    if let Some(t) = j.baseline_ecg.as_mut() {
        t.sample_rate_hz = 500.0;
    }
    assert!(
        check_twin(&j, &recording())
            .expect_err("refused")
            .to_string()
            .contains("500 Hz")
    );
    let mut j = job();
    if let Some(t) = j.baseline_ecg.as_mut() {
        t.leads_mv.remove("V5");
    }
    assert!(
        check_twin(&j, &recording())
            .expect_err("refused")
            .to_string()
            .contains("no lead V5")
    );
}
