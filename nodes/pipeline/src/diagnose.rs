//! Delineating and diagnosing: the last beat of every electrode set's twelve leads, read as
//! the guideline reads it (ST elevation with sex- and age-specific cut-points, QRS and TpTe
//! prolongation), with the thresholds that decided it.

use std::collections::BTreeMap;

use cardiotwin_clinical::{Ecg, Lead, Sex};
use cardiotwin_msgs::{ActivationMap, Diagnosis, EcgBlock, Header, LeadMeasurement};

use crate::PipelineError;

/// One set's samples, per lead name.
pub type SetTraces = BTreeMap<String, Vec<f64>>;

/// The twelve leads of every electrode set of one run, gathered block by block.
#[derive(Debug, Default, Clone)]
pub struct RunTraces {
    /// Sim time of the first sample.
    pub t0_ms: Option<f64>,
    pub sets: BTreeMap<u32, SetTraces>,
}

impl RunTraces {
    pub fn add(&mut self, block: &EcgBlock) -> Result<(), PipelineError> {
        self.t0_ms.get_or_insert(block.t0_ms);
        for (si, &id) in block.electrode_set_ids.iter().enumerate() {
            let set = self.sets.entry(id).or_default();
            for (li, name) in block.leads.iter().enumerate() {
                let lead = block.lead(si, li).ok_or_else(|| PipelineError::Input {
                    what: "EcgBlock.samples".into(),
                    reason: "shorter than sets x leads x n_samples".into(),
                })?;
                set.entry(name.clone())
                    .or_default()
                    .extend(lead.iter().map(|&v| f64::from(v)));
            }
        }
        Ok(())
    }

    /// Diagnoses every set's beat.
    pub fn diagnose(
        &self,
        sex: Sex,
        age_years: f64,
        beat_start_ms: f64,
        max_activation_ms: Option<f64>,
    ) -> Result<Vec<Diagnosis>, PipelineError> {
        let t0_ms = self.t0_ms.unwrap_or(0.0);
        self.sets
            .iter()
            .map(|(&id, set)| {
                diagnose_set(
                    id,
                    set,
                    t0_ms,
                    sex,
                    age_years,
                    beat_start_ms,
                    max_activation_ms,
                )
            })
            .collect()
    }
}

/// The latest activation time of a map (ms from the run's start), for the delineator's check
/// that QRS ends after the last cell has activated.
pub fn max_activation_ms(map: &ActivationMap) -> Option<f64> {
    let times: Vec<f64> = map
        .activation_ms
        .iter()
        .filter(|t| t.is_finite())
        .map(|&t| f64::from(t) - map.header.sim_time_ms.min(0.0))
        .collect();
    cardiotwin_clinical::max_activation_time_ms(&times)
}

/// Reads one electrode set's beat and returns the Diagnosis message.
pub fn diagnose_set(
    set_id: u32,
    traces: &SetTraces,
    t0_ms: f64,
    sex: Sex,
    age_years: f64,
    beat_start_ms: f64,
    max_activation_ms: Option<f64>,
) -> Result<Diagnosis, PipelineError> {
    let mut leads = BTreeMap::new();
    for (name, v) in traces {
        let lead: Lead = name.parse().map_err(|e| PipelineError::Input {
            what: format!("EcgBlock lead {name:?}"),
            reason: format!("{e}"),
        })?;
        leads.insert(lead, v.clone());
    }
    let ecg = Ecg {
        sample_rate_hz: 1000.0,
        t0_ms,
        leads,
    };
    let report = cardiotwin_clinical::report_for_ecg(
        &ecg,
        sex,
        age_years,
        // A simulation knows where its beats start: the protocol, not a QRS detector, picks the
        // beat (as the paper delineates the last paced beat).
        if beat_start_ms >= 0.0 {
            cardiotwin_clinical::BeatSelection::From {
                start_ms: beat_start_ms,
            }
        } else {
            cardiotwin_clinical::BeatSelection::Last
        },
        max_activation_ms,
    )
    .map_err(|e| PipelineError::Compute(format!("electrode set {set_id}: {e}")))?;
    let nan = |v: Option<f64>| v.unwrap_or(f64::NAN);
    let d = &report.diagnosis;
    let lead_rows: Vec<LeadMeasurement> = report
        .leads
        .iter()
        .map(|(l, r)| LeadMeasurement {
            lead: l.name().to_string(),
            qrs_onset_ms: nan(r.qrs_onset_ms),
            qrs_offset_ms: nan(r.qrs_offset_ms),
            qrs_duration_ms: nan(r.qrs_duration_ms),
            t_peak_ms: nan(r.t_peak_ms),
            t_end_ms: nan(r.t_end_ms),
            tpte_ms: nan(r.tpte_ms),
            qt_ms: nan(r.qt_ms),
            st_mv: nan(r.st_mv),
            t_amplitude_mv: nan(r.t_amplitude_mv),
            flags: r.flags.iter().map(serde_json_name).collect(),
        })
        .collect();
    let thresholds: Vec<f64> = report
        .leads
        .keys()
        .map(|l| d.thresholds_mv.get(l).copied().unwrap_or(f64::NAN))
        .collect();
    Ok(Diagnosis {
        header: Header {
            sim_time_ms: t0_ms,
            ..Header::default()
        },
        electrode_set_id: set_id,
        beat: 0,
        sex: match sex {
            Sex::Female => "F".into(),
            Sex::Male => "M".into(),
        },
        age_years,
        guideline: format!("{:?}", d.detail.guideline),
        leads: lead_rows,
        st_elevation: d.st_elevation,
        elevated_leads: d
            .elevated_leads
            .iter()
            .map(|l| l.name().to_string())
            .collect(),
        contiguous_pairs: d
            .contiguous_pairs
            .iter()
            .map(|[a, b]| format!("{}-{}", a.name(), b.name()))
            .collect(),
        thresholds_mv: thresholds,
        st_depression: d.st_depression,
        qrs_prolonged: d.qrs_prolonged,
        max_qrs_duration_ms: nan(d.max_qrs_duration_ms),
        tpte_prolonged: d.tpte_prolonged,
        flags: vec![],
    })
}

fn serde_json_name<T: serde::Serialize>(v: &T) -> String {
    serde_json::to_value(v)
        .ok()
        .and_then(|j| j.as_str().map(String::from))
        .unwrap_or_default()
}
