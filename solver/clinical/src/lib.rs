//! Clinical signal library of cardiotwin: reads ECGs (CSV, WFDB), delineates each lead of a
//! beat following Smith et al. SM1.6, and applies the ST-elevation rules of the Fourth
//! Universal Definition of Myocardial Infarction (docs/science.md section 6, issue 7).
//!
//! Everything works on in-memory text and bytes; `read_*` helpers add file paths to errors.
//! Times are ms, amplitudes mV; the delineator runs at 1 kHz and resamples other rates.

pub mod csv;
pub mod delineate;
pub mod diagnosis;
pub mod error;
pub mod lead;
pub mod morphology;
pub mod record;
pub mod report;
pub mod resample;
pub mod score;
pub mod wfdb;

use std::collections::BTreeMap;

pub use crate::csv::{Ecg, parse_csv, read_csv};
pub use crate::delineate::{
    BeatDelineation, BeatSelection, DelineationConfig, Flag, IsoelectricLevel, LeadDelineation,
    ThresholdMode, Thresholds, delineate_beat, delineate_ecg, last_beat_start,
    max_activation_time_ms,
};
pub use crate::diagnosis::{
    Diagnosis, DiagnosisConfig, DiagnosisDetail, Guideline, LeadMeasures, Sex, contiguity_st,
    diagnose, elevated_pairs, st_elevation_threshold_mv,
};
pub use crate::error::{ClinicalError, CsvError, WfdbError};
pub use crate::lead::Lead;
pub use crate::morphology::{Deflection, MorphologyError, QrsMatch, match_qrs};
pub use crate::record::{
    Fiducials, LeadBeat, MedianBeat, RecordBeat, RecordConfig, RecordDelineation, RecordedEcg,
    RecordedLead, delineate_record, detect_beats,
};
pub use crate::report::{LeadReport, Report};

/// Delineates and diagnoses an ECG, end to end: the library side of
/// `cardiotwin delineate --csv FILE --sex {F,M} --age YEARS [--beat-start-ms T] --json`.
///
/// Without `beat_start_ms` the last beat is delineated and times are measured from the first
/// sample; with it, the beat runs from `beat_start_ms` (on the CSV's `t_ms` axis) to the end
/// of the trace and times are measured from it. Paper thresholds and the Fourth Universal
/// Definition are used, as for the simulated ECGs the command is meant for; call
/// [`delineate_ecg`] and [`diagnose`] directly for other settings.
pub fn delineate_csv(
    csv_text: &str,
    sex: Sex,
    age_years: f64,
    beat_start_ms: Option<f64>,
) -> Result<Report, ClinicalError> {
    if !(age_years.is_finite() && age_years >= 0.0) {
        return Err(ClinicalError::InvalidAge { age_years });
    }
    let ecg = parse_csv(csv_text)?;
    let selection = match beat_start_ms {
        Some(start_ms) => BeatSelection::From { start_ms },
        None => BeatSelection::Last,
    };
    report_for_ecg(&ecg, sex, age_years, selection, None)
}

/// Delineates one beat of an ECG (paper mode, for simulated signals) and diagnoses it: the
/// path shared by `cardiotwin delineate` and the diagnosis node.
pub fn report_for_ecg(
    ecg: &Ecg,
    sex: Sex,
    age_years: f64,
    selection: BeatSelection,
    max_activation_time_ms: Option<f64>,
) -> Result<Report, ClinicalError> {
    if !(age_years.is_finite() && age_years >= 0.0) {
        return Err(ClinicalError::InvalidAge { age_years });
    }
    let beat = delineate_ecg(
        ecg,
        selection,
        &DelineationConfig::paper(),
        max_activation_time_ms,
    )?;
    let measures: BTreeMap<Lead, LeadMeasures> = beat
        .leads
        .iter()
        .map(|(l, d)| (*l, LeadMeasures::from(d)))
        .collect();
    let diagnosis = diagnose(&measures, sex, age_years, &DiagnosisConfig::default())?;
    Ok(Report::new(&beat, diagnosis))
}
