//! Scoring a delineator against annotated records, the way the field reports it.
//!
//! - **Beats** (the MIT-BIH convention, ANSI/AAMI EC57): a detected beat matches an annotated
//!   one within 150 ms; sensitivity = matched / annotated, positive predictivity = matched /
//!   detected.
//! - **Waves** (Martinez et al. 2004, IEEE Trans Biomed Eng 51:570, on the QT Database): each
//!   annotated beat (a `.q1c` QRS label) is matched to the detected beat whose R peak is within
//!   150 ms; for every fiducial the cardiologist marked, the error is delineator minus
//!   annotation, ms, taken from the lead where it is smallest ("best of the leads", their
//!   protocol, since the annotator looked at both) and also from the fused leads. Reported as
//!   how many were found, the mean and SD over all beats, and the mean of the records' SDs.

use serde::{Deserialize, Serialize};

use crate::record::{Fiducials, RecordDelineation};
use crate::wfdb::Annotation;

/// Beat-matching tolerance, ms (EC57).
pub const BEAT_TOLERANCE_MS: f64 = 150.0;

/// The fiducial points scored, in the order the tables print them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Fiducial {
    POnset,
    PPeak,
    POffset,
    QrsOnset,
    QrsOffset,
    TPeak,
    TEnd,
}

impl Fiducial {
    pub const ALL: [Self; 7] = [
        Self::POnset,
        Self::PPeak,
        Self::POffset,
        Self::QrsOnset,
        Self::QrsOffset,
        Self::TPeak,
        Self::TEnd,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Self::POnset => "P onset",
            Self::PPeak => "P peak",
            Self::POffset => "P offset",
            Self::QrsOnset => "QRS onset",
            Self::QrsOffset => "QRS offset",
            Self::TPeak => "T peak",
            Self::TEnd => "T end",
        }
    }

    fn of(self, f: &Fiducials) -> Option<f64> {
        match self {
            Self::POnset => f.p_onset_ms,
            Self::PPeak => f.p_peak_ms,
            Self::POffset => f.p_offset_ms,
            Self::QrsOnset => f.qrs_onset_ms,
            Self::QrsOffset => f.qrs_offset_ms,
            Self::TPeak => f.t_peak_ms,
            Self::TEnd => f.t_end_ms,
        }
    }
}

/// The cardiologist's marks of one beat, ms from the record start.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct AnnotatedBeat {
    pub qrs_ms: f64,
    pub marks: Vec<(Fiducial, f64)>,
}

/// The annotated beats of a QT Database style wave annotation (`.q1c`): each QRS label with
/// the `(`/`)` around it, the P wave (`(` `p` `)`) before it and the T wave (`t`, `)`) after.
pub fn annotated_beats(annotations: &[Annotation], rate_hz: f64) -> Vec<AnnotatedBeat> {
    let ms = |a: &Annotation| a.sample as f64 * 1000.0 / rate_hz;
    let sym = |k: usize| annotations.get(k).map(Annotation::symbol);
    let mut out = Vec::new();
    for (k, a) in annotations.iter().enumerate() {
        if !a.is_beat() {
            continue;
        }
        let mut marks = Vec::new();
        if k > 0 && sym(k - 1) == Some("(") {
            marks.push((Fiducial::QrsOnset, ms(&annotations[k - 1])));
        }
        if sym(k + 1) == Some(")") {
            marks.push((Fiducial::QrsOffset, ms(&annotations[k + 1])));
        }
        // The P wave: the last `p` before this QRS and after the previous one.
        let mut j = k;
        while j > 0 {
            j -= 1;
            let b = &annotations[j];
            if b.is_beat() {
                break;
            }
            if b.symbol() == "p" {
                marks.push((Fiducial::PPeak, ms(b)));
                if j > 0 && sym(j - 1) == Some("(") {
                    marks.push((Fiducial::POnset, ms(&annotations[j - 1])));
                }
                if sym(j + 1) == Some(")") {
                    marks.push((Fiducial::POffset, ms(&annotations[j + 1])));
                }
                break;
            }
        }
        // The T wave: the first `t` after this QRS and before the next one.
        for (j, b) in annotations.iter().enumerate().skip(k + 1) {
            if b.is_beat() {
                break;
            }
            if b.symbol() == "t" {
                marks.push((Fiducial::TPeak, ms(b)));
                if let Some(end) = annotations[j + 1..]
                    .iter()
                    .take_while(|c| !c.is_beat() && c.symbol() != "(")
                    .find(|c| c.symbol() == ")")
                {
                    marks.push((Fiducial::TEnd, ms(end)));
                }
                break;
            }
        }
        out.push(AnnotatedBeat {
            qrs_ms: ms(a),
            marks,
        });
    }
    out
}

/// Errors of one record, ms, per fiducial: (best lead, fused leads), and how many were marked.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RecordErrors {
    pub record: String,
    /// Annotated beats, and how many of them the detector found.
    pub annotated_beats: usize,
    pub matched_beats: usize,
    /// Per fiducial (in [`Fiducial::ALL`] order): marks, errors of the best lead, errors of the
    /// fused leads.
    pub marked: Vec<usize>,
    pub best_lead_errors_ms: Vec<Vec<f64>>,
    pub fused_errors_ms: Vec<Vec<f64>>,
}

/// Scores one delineated record against its annotated beats.
pub fn score_record(
    record: &str,
    delineation: &RecordDelineation,
    annotated: &[AnnotatedBeat],
) -> RecordErrors {
    let k = Fiducial::ALL.len();
    let mut out = RecordErrors {
        record: record.to_string(),
        annotated_beats: annotated.len(),
        marked: vec![0; k],
        best_lead_errors_ms: vec![Vec::new(); k],
        fused_errors_ms: vec![Vec::new(); k],
        ..RecordErrors::default()
    };
    let beats = &delineation.beats;
    for a in annotated {
        let p = beats.partition_point(|b| b.r_peak_ms < a.qrs_ms);
        let nearest = [p.checked_sub(1), Some(p)]
            .into_iter()
            .flatten()
            .filter_map(|i| beats.get(i))
            .min_by(|x, y| {
                (x.r_peak_ms - a.qrs_ms)
                    .abs()
                    .total_cmp(&(y.r_peak_ms - a.qrs_ms).abs())
            })
            .filter(|b| (b.r_peak_ms - a.qrs_ms).abs() <= BEAT_TOLERANCE_MS);
        for &(f, _) in &a.marks {
            out.marked[f as usize] += 1;
        }
        let Some(b) = nearest else { continue };
        out.matched_beats += 1;
        for &(f, t) in &a.marks {
            let i = f as usize;
            if let Some(v) = f.of(&b.fused) {
                out.fused_errors_ms[i].push(v - t);
            }
            if let Some(e) = b
                .leads
                .iter()
                .filter_map(|l| f.of(&l.fiducials))
                .map(|v| v - t)
                .min_by(|x, y| x.abs().total_cmp(&y.abs()))
            {
                out.best_lead_errors_ms[i].push(e);
            }
        }
    }
    out
}

/// Sensitivity and positive predictivity of the detected beats against annotated beat times
/// (ms), each annotation matched at most once within [`BEAT_TOLERANCE_MS`].
pub fn beat_detection(detected_ms: &[f64], annotated_ms: &[f64]) -> (usize, usize, usize) {
    let mut matched = 0;
    let mut j = 0;
    for &a in annotated_ms {
        while j < detected_ms.len() && detected_ms[j] < a - BEAT_TOLERANCE_MS {
            j += 1;
        }
        if j < detected_ms.len() && (detected_ms[j] - a).abs() <= BEAT_TOLERANCE_MS {
            matched += 1;
            j += 1;
        }
    }
    (matched, annotated_ms.len(), detected_ms.len())
}

/// One row of the summary table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FiducialSummary {
    pub fiducial: Fiducial,
    pub marked: usize,
    pub found: usize,
    pub mean_ms: f64,
    pub sd_ms: f64,
    /// Mean of the per-record SDs (records with at least three errors).
    pub within_record_sd_ms: f64,
}

fn mean_sd(v: &[f64]) -> (f64, f64) {
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    let var = if v.len() > 1 {
        v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    (m, var.sqrt())
}

/// The table over records: best-lead errors when `best_lead`, else the fused leads'.
pub fn summarise(records: &[RecordErrors], best_lead: bool) -> Vec<FiducialSummary> {
    Fiducial::ALL
        .iter()
        .map(|&f| {
            let i = f as usize;
            let pick = |r: &RecordErrors| {
                if best_lead {
                    r.best_lead_errors_ms[i].clone()
                } else {
                    r.fused_errors_ms[i].clone()
                }
            };
            let all: Vec<f64> = records.iter().flat_map(pick).collect();
            let (mean_ms, sd_ms) = mean_sd(&all);
            let sds: Vec<f64> = records
                .iter()
                .map(pick)
                .filter(|e| e.len() >= 3)
                .map(|e| mean_sd(&e).1)
                .collect();
            FiducialSummary {
                fiducial: f,
                marked: records.iter().map(|r| r.marked[i]).sum(),
                found: all.len(),
                mean_ms,
                sd_ms,
                within_record_sd_ms: mean_sd(&sds).0,
            }
        })
        .collect()
}
