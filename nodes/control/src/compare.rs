//! One job run twice, and what differs: how a fast stepping mode is held to the fixed-step
//! reference (`cardiotwin bench ventricle`). Activation and repolarisation times per cell,
//! the twelve leads of every electrode placement, and every placement's diagnosis.

use std::sync::atomic::AtomicBool;

use cardiotwin_msgs::ActivationMap;
use cardiotwin_pipeline::Job;
use cardiotwin_pipeline::diagnose::RunTraces;
use cardiotwin_pipeline::job::{JobError, JobResult, JobWatch, ProgressFn, SetResult};
use serde::{Deserialize, Serialize};

use crate::{SweepError, run_job};

/// A finished job with the per-cell maps and traces a comparison needs.
#[derive(Debug, Clone)]
pub struct RunRecord {
    pub result: JobResult,
    pub activation: ActivationMap,
    pub traces: RunTraces,
}

/// Keeps the job's activation map.
#[derive(Default)]
struct KeepActivation(Option<ActivationMap>);

impl JobWatch for KeepActivation {
    fn wants_frame(&mut self, _t_ms: f64, _final_frame: bool) -> bool {
        false
    }
    fn activation(&mut self, map: &ActivationMap) {
        self.0 = Some(map.clone());
    }
}

/// Runs `job` in this process and keeps what [`compare_runs`] reads.
pub fn record_job(job: &Job, progress: &ProgressFn<'_>) -> Result<RunRecord, SweepError> {
    let mut keep = KeepActivation::default();
    let (result, messages) = run_job(job, "bench", &AtomicBool::new(false), progress, &mut keep)?;
    let mut traces = RunTraces::default();
    for block in &messages.ecg {
        traces.add(block).map_err(|e| {
            SweepError::from(JobError::Failed {
                job: job.id.clone(),
                message: e.to_string(),
            })
        })?;
    }
    let activation = keep.0.ok_or_else(|| {
        SweepError::from(JobError::Failed {
            job: job.id.clone(),
            message: "the job published no activation map".into(),
        })
    })?;
    Ok(RunRecord {
        result,
        activation,
        traces,
    })
}

/// Largest and 99th-percentile absolute difference of per-cell times (ms).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TimeError {
    pub max_ms: f64,
    pub p99_ms: f64,
    /// Cells with a time in one run and none (NaN) in the other.
    pub unmatched_cells: usize,
}

fn time_error(a: &[f32], b: &[f32]) -> TimeError {
    let mut unmatched = 0;
    let mut d: Vec<f64> = Vec::with_capacity(a.len());
    for (&x, &y) in a.iter().zip(b) {
        match (x.is_finite(), y.is_finite()) {
            (true, true) => d.push((f64::from(x) - f64::from(y)).abs()),
            (false, false) => {}
            _ => unmatched += 1,
        }
    }
    unmatched += a.len().abs_diff(b.len());
    d.sort_by(f64::total_cmp);
    let pick = |q: f64| {
        if d.is_empty() {
            0.0
        } else {
            d[((d.len() - 1) as f64 * q).round() as usize]
        }
    };
    TimeError {
        max_ms: pick(1.0),
        p99_ms: pick(0.99),
        unmatched_cells: unmatched,
    }
}

/// How one run differs from the reference run of the same job.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunError {
    pub activation: TimeError,
    pub repolarisation: TimeError,
    /// Repolarisation less activation, per cell.
    pub apd90: TimeError,
    /// Over every lead of every electrode placement (mV).
    pub ecg_max_abs_mv: f64,
    /// The lowest Pearson correlation of any lead of any placement with its reference.
    pub ecg_min_correlation: f64,
    /// Placements whose diagnosis (ST elevation, its leads and pairs, ST depression, QRS and
    /// TpTe prolongation) differs from the reference's, with what differs (reference first);
    /// empty: identical.
    pub differing_diagnoses: Vec<String>,
    /// Largest difference of a delineated QRS duration (ms).
    pub qrs_duration_max_ms: f64,
}

fn pearson(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    if n < 2 {
        return f64::NAN;
    }
    let (ma, mb) = (
        a[..n].iter().sum::<f64>() / n as f64,
        b[..n].iter().sum::<f64>() / n as f64,
    );
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in a[..n].iter().zip(&b[..n]) {
        sab += (x - ma) * (y - mb);
        saa += (x - ma) * (x - ma);
        sbb += (y - mb) * (y - mb);
    }
    if saa == 0.0 && sbb == 0.0 {
        return 1.0;
    }
    sab / (saa * sbb).sqrt()
}

/// What differs between two diagnoses of a placement, in words (empty: identical).
fn diagnosis_difference(a: &SetResult, b: &SetResult) -> Vec<String> {
    let mut d = Vec::new();
    let mut flag = |what: &str, x: bool, y: bool| {
        if x != y {
            d.push(format!("{what} {x} vs {y}"));
        }
    };
    flag("ST elevation", a.st_elevation, b.st_elevation);
    flag("ST depression", a.st_depression, b.st_depression);
    flag("QRS prolonged", a.qrs_prolonged, b.qrs_prolonged);
    flag("TpTe prolonged", a.tpte_prolonged, b.tpte_prolonged);
    // The figure behind a flipped flag: how near its cut-point the reference was.
    let longest = |s: &SetResult, f: fn(&cardiotwin_pipeline::job::LeadResult) -> Option<f64>| {
        s.leads.iter().filter_map(f).fold(f64::NAN, f64::max)
    };
    if a.tpte_prolonged != b.tpte_prolonged {
        d.push(format!(
            "longest TpTe {:.1} vs {:.1} ms",
            longest(a, |l| l.tpte_ms),
            longest(b, |l| l.tpte_ms)
        ));
    }
    if a.qrs_prolonged != b.qrs_prolonged {
        d.push(format!(
            "longest QRS {:.1} vs {:.1} ms",
            longest(a, |l| l.qrs_duration_ms),
            longest(b, |l| l.qrs_duration_ms)
        ));
    }
    if a.elevated_leads != b.elevated_leads {
        d.push(format!(
            "elevated leads {:?} vs {:?}",
            a.elevated_leads, b.elevated_leads
        ));
    }
    if a.contiguous_pairs != b.contiguous_pairs {
        d.push(format!(
            "contiguous pairs {:?} vs {:?}",
            a.contiguous_pairs, b.contiguous_pairs
        ));
    }
    d
}

/// `run` against `reference` (the same job, another stepping).
pub fn compare_runs(reference: &RunRecord, run: &RunRecord) -> RunError {
    let (ra, rr) = (
        &reference.activation.activation_ms,
        &reference.activation.repolarisation_ms,
    );
    let (a, r) = (
        &run.activation.activation_ms,
        &run.activation.repolarisation_ms,
    );
    let apd = |act: &[f32], rep: &[f32]| -> Vec<f32> {
        act.iter().zip(rep).map(|(a, r)| r - a).collect()
    };
    let mut ecg_max: f64 = 0.0;
    let mut ecg_min_corr: f64 = 1.0;
    for (id, set) in &reference.traces.sets {
        let other = run.traces.sets.get(id);
        for (lead, x) in set {
            let Some(y) = other.and_then(|s| s.get(lead)) else {
                ecg_min_corr = f64::NAN;
                continue;
            };
            for (p, q) in x.iter().zip(y) {
                ecg_max = ecg_max.max((p - q).abs());
            }
            ecg_min_corr = ecg_min_corr.min(pearson(x, y));
        }
    }
    let mut differing = Vec::new();
    let mut qrs_max: f64 = 0.0;
    for s in &reference.result.sets {
        match run.result.sets.iter().find(|o| o.set_id == s.set_id) {
            Some(o) => {
                let d = diagnosis_difference(s, o);
                if !d.is_empty() {
                    differing.push(format!("{}: {}", s.set_name, d.join(", ")));
                }
                for (l, m) in s.leads.iter().zip(&o.leads) {
                    if let (Some(x), Some(y)) = (l.qrs_duration_ms, m.qrs_duration_ms) {
                        qrs_max = qrs_max.max((x - y).abs());
                    }
                }
            }
            None => differing.push(format!("{}: not diagnosed", s.set_name)),
        }
    }
    RunError {
        activation: time_error(ra, a),
        repolarisation: time_error(rr, r),
        apd90: time_error(&apd(ra, rr), &apd(a, r)),
        ecg_max_abs_mv: ecg_max,
        ecg_min_correlation: ecg_min_corr,
        differing_diagnoses: differing,
        qrs_duration_max_ms: qrs_max,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn time_error_takes_max_and_p99_and_counts_unmatched_cells() {
        let a: Vec<f32> = (0..200).map(|i| i as f32).collect();
        let mut b = a.clone();
        b[0] += 5.0;
        b[1] += 0.5;
        b[3] -= 0.5;
        b[2] = f32::NAN;
        let e = time_error(&a, &b);
        assert_eq!(e.max_ms, 5.0);
        assert_eq!(e.p99_ms, 0.5);
        assert_eq!(e.unmatched_cells, 1);
    }

    #[test]
    fn pearson_is_one_for_a_scaled_copy_and_minus_one_for_a_flipped_one() {
        let a = [0.0, 1.0, 3.0, 2.0];
        let b: Vec<f64> = a.iter().map(|x| 2.0 * x + 1.0).collect();
        let c: Vec<f64> = a.iter().map(|x| -x).collect();
        assert!((pearson(&a, &b) - 1.0).abs() < 1e-12);
        assert!((pearson(&a, &c) + 1.0).abs() < 1e-12);
    }
}
