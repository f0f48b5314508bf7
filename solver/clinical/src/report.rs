//! The report of one beat: per-lead fiducials and the diagnosis, whose serde JSON is exactly
//! the shape of issue 7 (`cardiotwin delineate --json`).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::delineate::{BeatDelineation, Flag, LeadDelineation};
use crate::diagnosis::{Diagnosis, LeadMeasures};
use crate::lead::Lead;

/// One lead of the report. Absent values serialize as JSON `null`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LeadReport {
    /// QRS onset, ms.
    pub qrs_onset_ms: Option<f64>,
    /// QRS offset, ms.
    pub qrs_offset_ms: Option<f64>,
    /// QRS duration, ms.
    pub qrs_duration_ms: Option<f64>,
    /// T peak, ms.
    pub t_peak_ms: Option<f64>,
    /// T end, ms.
    pub t_end_ms: Option<f64>,
    /// T peak to T end, ms.
    pub tpte_ms: Option<f64>,
    /// QT, ms.
    pub qt_ms: Option<f64>,
    /// ST amplitude 20 ms after the QRS offset, mV.
    pub st_mv: Option<f64>,
    /// Signed T amplitude, mV.
    pub t_amplitude_mv: Option<f64>,
    /// Flags (snake_case names).
    pub flags: Vec<Flag>,
}

impl From<&LeadDelineation> for LeadReport {
    fn from(d: &LeadDelineation) -> Self {
        Self {
            qrs_onset_ms: d.qrs_onset_ms,
            qrs_offset_ms: d.qrs_offset_ms,
            qrs_duration_ms: d.qrs_duration_ms(),
            t_peak_ms: d.t_peak_ms,
            t_end_ms: d.t_end_ms,
            tpte_ms: d.tpte_ms(),
            qt_ms: d.qt_ms(),
            st_mv: d.st_mv,
            t_amplitude_mv: d.t_amplitude_mv,
            flags: d.flags.clone(),
        }
    }
}

impl From<&LeadReport> for LeadMeasures {
    fn from(r: &LeadReport) -> Self {
        Self {
            st_mv: r.st_mv,
            qrs_duration_ms: r.qrs_duration_ms,
            tpte_ms: r.tpte_ms,
        }
    }
}

/// Fiducials and diagnosis of one beat.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Report {
    /// Per recorded lead, in print order.
    pub leads: BTreeMap<Lead, LeadReport>,
    /// The decisions.
    pub diagnosis: Diagnosis,
}

impl Report {
    /// Builds the report from a beat's delineation and its diagnosis.
    pub fn new(beat: &BeatDelineation, diagnosis: Diagnosis) -> Self {
        Self {
            leads: beat
                .leads
                .iter()
                .map(|(l, d)| (*l, LeadReport::from(d)))
                .collect(),
            diagnosis,
        }
    }

    /// The report as pretty JSON (what `--json` prints).
    pub fn to_json_pretty(&self) -> Result<String, serde_json::Error> {
        serde_json::to_string_pretty(self)
    }
}
