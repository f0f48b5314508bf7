//! A subject's twin against its own clinical ECG: the baseline placement's simulated QRS
//! beside the recorded one, lead by lead (issue 21's check on DTI004).
//!
//! Onsets are aligned at the QRS onset of the simulated ECG (the earliest over its twelve
//! leads, as a reader marks one onset for the whole complex) and at the first sample of the
//! recorded QRS, which the source cut at its onset; the window is the recorded QRS.

use cardiotwin_anatomy::dti::{CLINICAL_SAMPLE_RATE_HZ, ClinicalEcg};
use cardiotwin_clinical::{Lead, QrsMatch, match_qrs};
use cardiotwin_pipeline::job::JobResult;
use serde::{Deserialize, Serialize};

use crate::StudyError;

/// The simulated QRS of a job's baseline placement held to a recorded QRS.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TwinCheck {
    pub subject_id: String,
    /// The simulated QRS duration: median of the twelve leads, baseline placement.
    pub simulated_qrs_ms: f64,
    /// The recorded QRS: the length of the clinical QRS window.
    pub recorded_qrs_ms: f64,
    /// Per lead of the recording.
    pub leads: Vec<QrsMatch>,
    pub mean_correlation: f64,
    /// Leads whose dominant wave and net polarity match the recording's.
    pub leads_matching: usize,
}

fn input(reason: impl Into<String>) -> StudyError {
    StudyError::Input {
        what: "twin check".into(),
        reason: reason.into(),
    }
}

/// Compares `result`'s baseline twelve-lead ECG with `recorded` (same sampling rate).
pub fn check_twin(result: &JobResult, recorded: &ClinicalEcg) -> Result<TwinCheck, StudyError> {
    let trace = result
        .baseline_ecg
        .as_ref()
        .ok_or_else(|| input(format!("job {} kept no baseline ECG", result.job_id)))?;
    if (trace.sample_rate_hz - CLINICAL_SAMPLE_RATE_HZ).abs() > 1e-9 {
        return Err(input(format!(
            "the simulated ECG is sampled at {} Hz and the recording at {CLINICAL_SAMPLE_RATE_HZ} Hz",
            trace.sample_rate_hz
        )));
    }
    let baseline = result
        .sets
        .iter()
        .find(|s| s.set_id == 0)
        .ok_or_else(|| input(format!("job {} has no baseline placement", result.job_id)))?;
    let onset_ms = baseline
        .leads
        .iter()
        .filter_map(|l| l.qrs_onset_ms)
        .min_by(f64::total_cmp)
        .ok_or_else(|| input("no lead of the baseline placement has a QRS onset"))?;
    let mut durations: Vec<f64> = baseline
        .leads
        .iter()
        .filter_map(|l| l.qrs_duration_ms)
        .collect();
    durations.sort_by(f64::total_cmp);
    let simulated_qrs_ms = durations
        .get(durations.len() / 2)
        .copied()
        .ok_or_else(|| input("no lead of the baseline placement has a QRS duration"))?;
    let start = (onset_ms * trace.sample_rate_hz / 1000.0).round() as usize;
    let mut leads = Vec::with_capacity(recorded.leads.len());
    let mut recorded_len = 0;
    for (name, rec) in &recorded.leads {
        let lead: Lead = name
            .parse()
            .map_err(|_| input(format!("the recording's lead {name:?} is not a lead")))?;
        let sim = trace
            .leads_mv
            .get(*name)
            .ok_or_else(|| input(format!("the simulated ECG has no lead {name}")))?;
        let sim: Vec<f64> = sim.iter().skip(start).map(|&v| f64::from(v)).collect();
        leads.push(match_qrs(lead, &sim, rec).map_err(|e| input(e.to_string()))?);
        recorded_len = recorded_len.max(rec.len());
    }
    if leads.is_empty() {
        return Err(input("the recording has no lead"));
    }
    let mean_correlation = leads.iter().map(|m| m.correlation).sum::<f64>() / leads.len() as f64;
    Ok(TwinCheck {
        subject_id: result.subject_id.clone(),
        simulated_qrs_ms,
        recorded_qrs_ms: recorded_len as f64 * 1000.0 / CLINICAL_SAMPLE_RATE_HZ,
        leads_matching: leads.iter().filter(|m| m.deflections_match()).count(),
        leads,
        mean_correlation,
    })
}
