//! ST-elevation, ST-depression, QRS and TpTe decisions from per-lead measurements.
//!
//! The cut-points are those of the Fourth Universal Definition of Myocardial Infarction
//! (Thygesen et al., 2018) and of Smith et al. SM1.7 (the paper's simplified rule). Every
//! decision keeps the thresholds and the leads that met them, so a reader can redo it by hand.

use std::collections::BTreeMap;
use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::delineate::LeadDelineation;
use crate::error::ClinicalError;
use crate::lead::Lead;

/// Patient sex, which sets the V2-V3 ST cut-point.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Sex {
    /// Female ("F").
    #[serde(rename = "F")]
    Female,
    /// Male ("M").
    #[serde(rename = "M")]
    Male,
}

impl FromStr for Sex {
    type Err = ClinicalError;
    /// "F" or "M" (lower case accepted), the spelling of the CLI flag and of WFDB headers.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim() {
            "F" | "f" => Ok(Sex::Female),
            "M" | "m" => Ok(Sex::Male),
            other => Err(ClinicalError::InvalidSex(other.to_owned())),
        }
    }
}

impl fmt::Display for Sex {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Sex::Female => "F",
            Sex::Male => "M",
        })
    }
}

/// Which ST-elevation rule to apply.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Guideline {
    /// Fourth Universal Definition (2018): V2-V3 >= 0.20 mV men >= 40 y, >= 0.25 mV men < 40 y,
    /// >= 0.15 mV women; >= 0.10 mV in the other leads.
    #[default]
    FourthUniversal,
    /// Smith et al. SM1.7: V2-V3 >= 0.20 mV men, >= 0.15 mV women, whatever the age;
    /// >= 0.10 mV elsewhere.
    PaperSimplified,
}

/// Cut-points other than the ST-elevation ones.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DiagnosisConfig {
    /// ST-elevation rule.
    pub guideline: Guideline,
    /// ST depression: ST <= -this, mV, in two contiguous leads (0.05 mV).
    pub st_depression_mv: f64,
    /// QRS "prolonged" as the paper counts it: duration > this, ms (100).
    pub qrs_prolonged_ms: f64,
    /// Clinically abnormal QRS: > this, ms (110).
    pub qrs_abnormal_ms: f64,
    /// Bundle-branch-block width: >= this, ms (120).
    pub qrs_bundle_branch_block_ms: f64,
    /// TpTe prolonged: > this, ms (110, the lower end of the 110-120 ms range in use).
    pub tpte_prolonged_ms: f64,
}

impl Default for DiagnosisConfig {
    fn default() -> Self {
        Self {
            guideline: Guideline::FourthUniversal,
            st_depression_mv: 0.05,
            qrs_prolonged_ms: 100.0,
            qrs_abnormal_ms: 110.0,
            qrs_bundle_branch_block_ms: 120.0,
            tpte_prolonged_ms: 110.0,
        }
    }
}

/// ST elevation cut-point, mV, for `lead` (use [`Lead::MinusAVR`] for the Cabrera -aVR).
pub fn st_elevation_threshold_mv(
    lead: Lead,
    sex: Sex,
    age_years: f64,
    guideline: Guideline,
) -> f64 {
    if !lead.is_v2_v3() {
        return 0.10;
    }
    match (guideline, sex) {
        (_, Sex::Female) => 0.15,
        (Guideline::PaperSimplified, Sex::Male) => 0.20,
        (Guideline::FourthUniversal, Sex::Male) if age_years >= 40.0 => 0.20,
        (Guideline::FourthUniversal, Sex::Male) => 0.25,
    }
}

/// The measurements a diagnosis needs from one lead.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct LeadMeasures {
    /// ST amplitude, mV.
    pub st_mv: Option<f64>,
    /// QRS duration, ms.
    pub qrs_duration_ms: Option<f64>,
    /// T peak to T end, ms.
    pub tpte_ms: Option<f64>,
}

impl From<&LeadDelineation> for LeadMeasures {
    fn from(d: &LeadDelineation) -> Self {
        Self {
            st_mv: d.st_mv,
            qrs_duration_ms: d.qrs_duration_ms(),
            tpte_ms: d.tpte_ms(),
        }
    }
}

/// The reasoning behind a [`Diagnosis`] that the report's JSON shape has no room for.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct DiagnosisDetail {
    /// Rule used.
    pub guideline: Guideline,
    /// Leads with ST <= -`st_depression_threshold_mv`.
    pub depressed_leads: Vec<Lead>,
    /// Contiguous pairs of depressed leads.
    pub depression_pairs: Vec<[Lead; 2]>,
    /// ST-depression cut-point, mV (positive; a lead is depressed at ST <= minus it).
    pub st_depression_threshold_mv: f64,
    /// Leads whose QRS duration exceeds the paper's cut-point.
    pub prolonged_qrs_leads: Vec<Lead>,
    /// QRS cut-point of the paper, ms.
    pub qrs_prolonged_threshold_ms: f64,
    /// Max QRS duration above the clinical abnormal cut-point (> 110 ms).
    pub qrs_abnormal: bool,
    /// Max QRS duration at or above the bundle-branch-block cut-point (>= 120 ms).
    pub qrs_bundle_branch_block_width: bool,
    /// Leads with a prolonged TpTe.
    pub prolonged_tpte_leads: Vec<Lead>,
    /// Longest TpTe over the leads, ms.
    pub max_tpte_ms: Option<f64>,
    /// TpTe cut-point, ms.
    pub tpte_prolonged_threshold_ms: f64,
}

/// Diagnosis of one beat. Serializes to exactly the report's `diagnosis` object; the
/// [`DiagnosisDetail`] stays out of the JSON (`#[serde(skip)]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Diagnosis {
    /// ST elevation in at least two contiguous leads.
    pub st_elevation: bool,
    /// Leads at or above their cut-point (-aVR included when aVR is recorded).
    pub elevated_leads: Vec<Lead>,
    /// Contiguous pairs of elevated leads.
    pub contiguous_pairs: Vec<[Lead; 2]>,
    /// The ST-elevation cut-point applied to each lead with a measured ST, mV.
    pub thresholds_mv: BTreeMap<Lead, f64>,
    /// ST depression in at least two contiguous leads.
    pub st_depression: bool,
    /// Max QRS duration above the paper's 100 ms.
    pub qrs_prolonged: bool,
    /// Longest QRS duration over the leads, ms (null when no lead has one).
    pub max_qrs_duration_ms: Option<f64>,
    /// TpTe above the cut-point in at least one lead.
    pub tpte_prolonged: bool,
    /// Reasoning not in the JSON.
    #[serde(skip)]
    pub detail: DiagnosisDetail,
}

/// Pairs of neighbours in `order` that both satisfy `hit`.
fn contiguous(order: &[Lead], hit: &dyn Fn(Lead) -> bool) -> Vec<[Lead; 2]> {
    order
        .windows(2)
        .filter(|w| hit(w[0]) && hit(w[1]))
        .map(|w| [w[0], w[1]])
        .collect()
}

/// ST per lead in the contiguity vocabulary: aVR enters as -aVR with its sign inverted.
pub fn contiguity_st(st_by_lead: impl IntoIterator<Item = (Lead, f64)>) -> BTreeMap<Lead, f64> {
    let mut st = BTreeMap::new();
    for (lead, v) in st_by_lead {
        match lead {
            Lead::AVR => {
                st.insert(Lead::MinusAVR, -v);
            }
            Lead::MinusAVR => {}
            l => {
                st.insert(l, v);
            }
        }
    }
    st
}

/// Contiguous pairs (precordial, then Cabrera) of leads whose ST (from [`contiguity_st`]) is
/// at or above its cut-point; a lead with no cut-point is never elevated. The rule behind
/// every ST-elevation diagnosis, whatever chose the cut-points.
pub fn elevated_pairs(
    st: &BTreeMap<Lead, f64>,
    thresholds_mv: &BTreeMap<Lead, f64>,
) -> Vec<[Lead; 2]> {
    let elevated = |l: Lead| match (st.get(&l), thresholds_mv.get(&l)) {
        (Some(v), Some(t)) => *v >= *t,
        _ => false,
    };
    let mut pairs = contiguous(&Lead::PRECORDIAL, &elevated);
    pairs.extend(contiguous(&Lead::CABRERA, &elevated));
    pairs
}

/// Applies the rules to per-lead measurements. aVR enters the limb contiguity as -aVR with its
/// ST sign inverted. A lead without a measured ST is neither elevated nor depressed.
pub fn diagnose(
    leads: &BTreeMap<Lead, LeadMeasures>,
    sex: Sex,
    age_years: f64,
    config: &DiagnosisConfig,
) -> Result<Diagnosis, ClinicalError> {
    if !(age_years.is_finite() && age_years >= 0.0) {
        return Err(ClinicalError::InvalidAge { age_years });
    }
    let st = contiguity_st(leads.iter().filter_map(|(l, m)| Some((*l, m.st_mv?))));
    let thresholds_mv: BTreeMap<Lead, f64> = st
        .keys()
        .map(|l| {
            (
                *l,
                st_elevation_threshold_mv(*l, sex, age_years, config.guideline),
            )
        })
        .collect();
    let elevated = |l: Lead| match (st.get(&l), thresholds_mv.get(&l)) {
        (Some(v), Some(t)) => *v >= *t,
        _ => false,
    };
    let depressed = |l: Lead| st.get(&l).is_some_and(|v| *v <= -config.st_depression_mv);
    let elevated_leads: Vec<Lead> = st.keys().copied().filter(|l| elevated(*l)).collect();
    let contiguous_pairs = elevated_pairs(&st, &thresholds_mv);
    let depressed_leads: Vec<Lead> = st.keys().copied().filter(|l| depressed(*l)).collect();
    let mut depression_pairs = contiguous(&Lead::PRECORDIAL, &depressed);
    depression_pairs.extend(contiguous(&Lead::CABRERA, &depressed));

    let qrs: Vec<(Lead, f64)> = leads
        .iter()
        .filter_map(|(l, m)| Some((*l, m.qrs_duration_ms?)))
        .collect();
    let max_qrs_duration_ms = qrs.iter().map(|(_, d)| *d).reduce(f64::max);
    let prolonged_qrs_leads: Vec<Lead> = qrs
        .iter()
        .filter(|(_, d)| *d > config.qrs_prolonged_ms)
        .map(|(l, _)| *l)
        .collect();
    let tpte: Vec<(Lead, f64)> = leads
        .iter()
        .filter_map(|(l, m)| Some((*l, m.tpte_ms?)))
        .collect();
    let prolonged_tpte_leads: Vec<Lead> = tpte
        .iter()
        .filter(|(_, d)| *d > config.tpte_prolonged_ms)
        .map(|(l, _)| *l)
        .collect();

    Ok(Diagnosis {
        st_elevation: !contiguous_pairs.is_empty(),
        elevated_leads,
        contiguous_pairs,
        thresholds_mv,
        st_depression: !depression_pairs.is_empty(),
        qrs_prolonged: max_qrs_duration_ms.is_some_and(|d| d > config.qrs_prolonged_ms),
        max_qrs_duration_ms,
        tpte_prolonged: !prolonged_tpte_leads.is_empty(),
        detail: DiagnosisDetail {
            guideline: config.guideline,
            depressed_leads,
            depression_pairs,
            st_depression_threshold_mv: config.st_depression_mv,
            prolonged_qrs_leads,
            qrs_prolonged_threshold_ms: config.qrs_prolonged_ms,
            qrs_abnormal: max_qrs_duration_ms.is_some_and(|d| d > config.qrs_abnormal_ms),
            qrs_bundle_branch_block_width: max_qrs_duration_ms
                .is_some_and(|d| d >= config.qrs_bundle_branch_block_ms),
            max_tpte_ms: tpte.iter().map(|(_, d)| *d).reduce(f64::max),
            prolonged_tpte_leads,
            tpte_prolonged_threshold_ms: config.tpte_prolonged_ms,
        },
    })
}
