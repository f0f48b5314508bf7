//! The diagnosis rules case by case, on both sides of every cut-point (Fourth Universal
//! Definition 2018; Smith et al. SM1.7 for the simplified rule; docs/science.md section 6).

use std::collections::BTreeMap;

use cardiotwin_clinical::{
    ClinicalError, Diagnosis, DiagnosisConfig, Guideline, Lead, LeadMeasures, Sex, diagnose,
    st_elevation_threshold_mv,
};

/// Every standard lead at ST 0 except the given ones.
fn st_leads(st: &[(Lead, f64)]) -> BTreeMap<Lead, LeadMeasures> {
    let mut m: BTreeMap<Lead, LeadMeasures> = Lead::STANDARD
        .iter()
        .map(|l| {
            (
                *l,
                LeadMeasures {
                    st_mv: Some(0.0),
                    qrs_duration_ms: Some(90.0),
                    tpte_ms: Some(90.0),
                },
            )
        })
        .collect();
    for (l, v) in st {
        m.insert(
            *l,
            LeadMeasures {
                st_mv: Some(*v),
                ..m[l]
            },
        );
    }
    m
}

fn dx(st: &[(Lead, f64)], sex: Sex, age: f64) -> Diagnosis {
    diagnose(&st_leads(st), sex, age, &DiagnosisConfig::default()).expect("valid age")
}

fn dx_with(st: &[(Lead, f64)], sex: Sex, age: f64, guideline: Guideline) -> Diagnosis {
    let cfg = DiagnosisConfig {
        guideline,
        ..DiagnosisConfig::default()
    };
    diagnose(&st_leads(st), sex, age, &cfg).expect("valid age")
}

/// Just under and exactly at a cut-point: 1 uV apart.
const EPS: f64 = 1e-3 * 1e-3;

#[test]
fn v2_v3_cut_points_by_sex_and_age() {
    for (sex, age, cut) in [
        (Sex::Female, 25.0, 0.15),
        (Sex::Female, 70.0, 0.15),
        (Sex::Male, 39.9, 0.25),
        (Sex::Male, 40.0, 0.20),
        (Sex::Male, 75.0, 0.20),
    ] {
        for l in [Lead::V2, Lead::V3] {
            assert_eq!(
                st_elevation_threshold_mv(l, sex, age, Guideline::FourthUniversal),
                cut
            );
        }
        let below = dx(&[(Lead::V2, cut - EPS), (Lead::V3, cut - EPS)], sex, age);
        assert!(!below.st_elevation, "{sex} {age}: {cut} - eps elevated");
        assert!(below.elevated_leads.is_empty());
        let at = dx(&[(Lead::V2, cut), (Lead::V3, cut)], sex, age);
        assert!(at.st_elevation, "{sex} {age}: {cut} not elevated");
        assert_eq!(at.elevated_leads, vec![Lead::V2, Lead::V3]);
        assert_eq!(at.contiguous_pairs, vec![[Lead::V2, Lead::V3]]);
        assert_eq!(at.thresholds_mv[&Lead::V2], cut);
        assert_eq!(at.thresholds_mv[&Lead::V3], cut);
        assert_eq!(at.thresholds_mv[&Lead::V4], 0.10);
    }
}

#[test]
fn the_paper_rule_ignores_age() {
    for age in [25.0, 39.9, 40.0, 70.0] {
        assert_eq!(
            st_elevation_threshold_mv(Lead::V2, Sex::Male, age, Guideline::PaperSimplified),
            0.20
        );
        assert_eq!(
            st_elevation_threshold_mv(Lead::V3, Sex::Female, age, Guideline::PaperSimplified),
            0.15
        );
    }
    // 0.22 mV in V2-V3 of a 30-year-old man: STEMI for the paper, not for the guideline.
    let st = [(Lead::V2, 0.22), (Lead::V3, 0.22)];
    assert!(dx_with(&st, Sex::Male, 30.0, Guideline::PaperSimplified).st_elevation);
    assert!(!dx_with(&st, Sex::Male, 30.0, Guideline::FourthUniversal).st_elevation);
    let below = [(Lead::V2, 0.2 - EPS), (Lead::V3, 0.2 - EPS)];
    assert!(!dx_with(&below, Sex::Male, 30.0, Guideline::PaperSimplified).st_elevation);
}

#[test]
fn other_leads_use_0_1_mv_whatever_the_sex() {
    for sex in [Sex::Female, Sex::Male] {
        for pair in [
            [Lead::V4, Lead::V5],
            [Lead::II, Lead::AVF],
            [Lead::AVL, Lead::I],
            [Lead::AVF, Lead::III],
        ] {
            let below = dx(&[(pair[0], 0.1 - EPS), (pair[1], 0.1 - EPS)], sex, 60.0);
            assert!(!below.st_elevation, "{pair:?} below");
            let at = dx(&[(pair[0], 0.1), (pair[1], 0.1)], sex, 60.0);
            assert!(at.st_elevation, "{pair:?} at");
            assert_eq!(at.contiguous_pairs, vec![pair]);
        }
    }
}

#[test]
fn one_lead_or_non_contiguous_leads_are_not_st_elevation() {
    // A single lead.
    let one = dx(&[(Lead::V4, 0.3)], Sex::Male, 60.0);
    assert!(!one.st_elevation);
    assert_eq!(one.elevated_leads, vec![Lead::V4]);
    // V2 and V4 skip V3.
    assert!(!dx(&[(Lead::V2, 0.3), (Lead::V4, 0.3)], Sex::Male, 60.0).st_elevation);
    // I and II are not neighbours in the Cabrera order (-aVR sits between them).
    assert!(!dx(&[(Lead::I, 0.2), (Lead::II, 0.2)], Sex::Male, 60.0).st_elevation);
    // aVL and III are the two ends of the limb order.
    assert!(!dx(&[(Lead::AVL, 0.2), (Lead::III, 0.2)], Sex::Male, 60.0).st_elevation);
    // V6 and I belong to different orders.
    assert!(!dx(&[(Lead::V6, 0.2), (Lead::I, 0.2)], Sex::Male, 60.0).st_elevation);
    // V1-V2 are contiguous (V1 at 0.1 mV, V2 at its 0.2 mV cut-point).
    let v1v2 = dx(&[(Lead::V1, 0.1), (Lead::V2, 0.2)], Sex::Male, 60.0);
    assert_eq!(v1v2.contiguous_pairs, vec![[Lead::V1, Lead::V2]]);
    // V1 at 0.1 mV with V2 at 0.1 mV: V2 needs 0.2 mV, so no pair.
    assert!(!dx(&[(Lead::V1, 0.1), (Lead::V2, 0.1)], Sex::Male, 60.0).st_elevation);
}

#[test]
fn minus_avr_joins_the_cabrera_order_with_inverted_sign() {
    // ST depression of 0.1 mV in aVR is 0.1 mV elevation in -aVR, contiguous with I and II.
    let d = dx(&[(Lead::AVR, -0.1), (Lead::II, 0.1)], Sex::Male, 60.0);
    assert!(d.st_elevation);
    assert_eq!(d.contiguous_pairs, vec![[Lead::MinusAVR, Lead::II]]);
    assert_eq!(d.elevated_leads, vec![Lead::II, Lead::MinusAVR]);
    assert_eq!(d.thresholds_mv[&Lead::MinusAVR], 0.10);
    assert!(!d.thresholds_mv.contains_key(&Lead::AVR));
    let d = dx(&[(Lead::AVR, -0.1), (Lead::I, 0.1)], Sex::Male, 60.0);
    assert_eq!(d.contiguous_pairs, vec![[Lead::I, Lead::MinusAVR]]);
    // Just short of it.
    assert!(!dx(&[(Lead::AVR, -0.1 + EPS), (Lead::II, 0.1)], Sex::Male, 60.0).st_elevation);
    // ST elevation in aVR is not elevation in -aVR.
    assert!(!dx(&[(Lead::AVR, 0.3), (Lead::II, 0.1)], Sex::Male, 60.0).st_elevation);
    // The -aVR key serializes as "-aVR".
    let json = serde_json::to_value(&d).expect("json");
    assert_eq!(json["thresholds_mv"]["-aVR"], 0.1);
}

#[test]
fn st_depression_needs_0_05_mv_in_two_contiguous_leads() {
    let below = dx(
        &[(Lead::V5, -0.05 + EPS), (Lead::V6, -0.05 + EPS)],
        Sex::Female,
        60.0,
    );
    assert!(!below.st_depression);
    let at = dx(&[(Lead::V5, -0.05), (Lead::V6, -0.05)], Sex::Female, 60.0);
    assert!(at.st_depression);
    assert_eq!(at.detail.depression_pairs, vec![[Lead::V5, Lead::V6]]);
    assert_eq!(at.detail.depressed_leads, vec![Lead::V5, Lead::V6]);
    assert!(!dx(&[(Lead::V4, -0.1), (Lead::V6, -0.1)], Sex::Female, 60.0).st_depression);
    // aVR at +0.05 mV is -aVR depressed by 0.05 mV, contiguous with II.
    let avr = dx(&[(Lead::AVR, 0.05), (Lead::II, -0.05)], Sex::Female, 60.0);
    assert_eq!(
        avr.detail.depression_pairs,
        vec![[Lead::MinusAVR, Lead::II]]
    );
}

fn with_qrs(qrs: f64, tpte: f64) -> Diagnosis {
    let mut m = st_leads(&[]);
    m.insert(
        Lead::V1,
        LeadMeasures {
            st_mv: Some(0.0),
            qrs_duration_ms: Some(qrs),
            tpte_ms: Some(tpte),
        },
    );
    diagnose(&m, Sex::Male, 60.0, &DiagnosisConfig::default()).expect("valid")
}

#[test]
fn qrs_prolongation_at_100_110_and_120_ms() {
    let d = with_qrs(100.0, 90.0);
    assert!(!d.qrs_prolonged);
    assert_eq!(d.max_qrs_duration_ms, Some(100.0));
    let d = with_qrs(100.0 + EPS, 90.0);
    assert!(d.qrs_prolonged && !d.detail.qrs_abnormal);
    assert_eq!(d.detail.prolonged_qrs_leads, vec![Lead::V1]);
    let d = with_qrs(110.0, 90.0);
    assert!(d.qrs_prolonged && !d.detail.qrs_abnormal);
    let d = with_qrs(110.0 + EPS, 90.0);
    assert!(d.detail.qrs_abnormal && !d.detail.qrs_bundle_branch_block_width);
    let d = with_qrs(120.0 - EPS, 90.0);
    assert!(!d.detail.qrs_bundle_branch_block_width);
    let d = with_qrs(120.0, 90.0);
    assert!(d.detail.qrs_bundle_branch_block_width);
}

#[test]
fn tpte_prolonged_above_110_ms() {
    let d = with_qrs(90.0, 110.0);
    assert!(!d.tpte_prolonged);
    assert_eq!(d.detail.max_tpte_ms, Some(110.0));
    let d = with_qrs(90.0, 110.0 + EPS);
    assert!(d.tpte_prolonged);
    assert_eq!(d.detail.prolonged_tpte_leads, vec![Lead::V1]);
    assert_eq!(d.detail.tpte_prolonged_threshold_ms, 110.0);
}

#[test]
fn missing_measurements_decide_nothing() {
    let mut m = BTreeMap::new();
    m.insert(
        Lead::V2,
        LeadMeasures {
            st_mv: None,
            qrs_duration_ms: None,
            tpte_ms: None,
        },
    );
    m.insert(
        Lead::V3,
        LeadMeasures {
            st_mv: Some(0.5),
            qrs_duration_ms: None,
            tpte_ms: None,
        },
    );
    let d = diagnose(&m, Sex::Female, 50.0, &DiagnosisConfig::default()).expect("valid");
    assert!(!d.st_elevation && !d.qrs_prolonged && !d.tpte_prolonged);
    assert_eq!(d.max_qrs_duration_ms, None);
    assert_eq!(d.thresholds_mv.keys().collect::<Vec<_>>(), vec![&Lead::V3]);
    let json = serde_json::to_value(&d).expect("json");
    assert!(json["max_qrs_duration_ms"].is_null());
}

#[test]
fn invalid_ages_are_refused() {
    for age in [-1.0, f64::NAN, f64::INFINITY] {
        assert!(matches!(
            diagnose(&st_leads(&[]), Sex::Male, age, &DiagnosisConfig::default()),
            Err(ClinicalError::InvalidAge { .. })
        ));
    }
}
