//! Per-lead, per-beat delineation following Smith et al. SM1.6: sliding windows over the
//! first and second derivatives, with thresholds that are multiples of the lead's largest
//! absolute voltage so the result does not depend on amplitude units or lead gain.
//!
//! Every index here is a sample at 1 kHz, so an index is also a time in ms from the beat start
//! (the stimulus in a simulation). Waves that are not found are `None` with a [`Flag`] saying
//! why; nothing is filled in with a guessed value.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::csv::Ecg;
use crate::error::ClinicalError;
use crate::lead::Lead;
use crate::resample::{TARGET_RATE_HZ, is_target_rate, resample_to_1khz};

/// Half width of the QRS-onset window on |d2V| (SM1.6 step 1: "3 either side").
const ONSET_HALF: usize = 3;
/// Half width of the QRS-offset window on |d2V| (step 2: "2 either side").
const OFFSET_D2_HALF: usize = 2;
/// Half width of the QRS-offset window on |dV| (step 2: "5 either side").
const OFFSET_DV_HALF: usize = 5;
/// Half width of the T-end window on |dV| (step 4: "3 on either side").
const T_END_HALF: usize = 3;
/// Shortest beat accepted: room for the QRS, the 100 ms gap before the T search and a T wave.
pub const MIN_BEAT_SAMPLES: usize = 200;

/// How the detection thresholds are set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ThresholdMode {
    /// Thresholds are multiples of the lead's max |V| only, as in the paper; right for
    /// noise-free simulated ECGs.
    Paper,
    /// Each threshold is also held above a multiple of the noise floor of its own window
    /// statistic, and the beat is detrended first; for recorded ECGs, where noise and baseline
    /// wander would otherwise trigger the first-crossing searches.
    NoiseAware,
}

/// What amplitudes (ST, T) are read against in [`ThresholdMode::Paper`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum IsoelectricLevel {
    /// The level at the QRS onset: the TQ segment of a simulated beat, which is what a
    /// clinician (and an AC-coupled recorder) takes as the baseline. In acute ischemia the
    /// diastolic injury current depresses it (TQ depression: -0.12 mV in V3 of the demo's male
    /// heart, clinical scale), and that depression is most of the ST elevation a reader
    /// measures (0.16 mV there; 0.04 mV read against zero).
    #[default]
    QrsOnset,
    /// Zero potential, literally as SM1.6 reads it.
    Zero,
}

/// Tuning of the delineator. The factors multiply the lead scale (max |V|, mV) and give a
/// threshold on a windowed mean of |dV| (mV/ms) or |d2V| (mV/ms^2) at 1 kHz.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DelineationConfig {
    /// Threshold mode.
    pub mode: ThresholdMode,
    /// QRS onset: mean |d2V| (+-3) above this x scale.
    pub qrs_onset_d2_factor: f64,
    /// NoiseAware: the T end is where the T wave's mean |dV| (+-3) falls below this fraction
    /// of its steepest value after the T peak.
    pub t_end_slope_fraction: f64,
    /// NoiseAware: half width, ms, of the window of that forward T-end scan (wider than the
    /// paper's 3 so that a short flat stretch of noise on the T wave's descent does not end it).
    pub noise_aware_t_end_half_width_ms: usize,
    /// QRS offset: mean |d2V| (+-2) below this x scale ...
    pub qrs_offset_d2_factor: f64,
    /// ... and mean |dV| (+-5) below this x scale.
    pub qrs_offset_dv_factor: f64,
    /// T end: mean |dV| (+-3) above this x scale, scanning back.
    pub t_end_dv_factor: f64,
    /// The QRS-offset search starts this long after the beat start and after the QRS onset
    /// (the paper: 30 ms after the stimulus, which in a simulation coincides with the onset).
    pub qrs_offset_search_from_ms: f64,
    /// The T-peak search starts this long after the QRS offset (paper: 100 ms).
    pub t_peak_after_offset_ms: f64,
    /// Where the T-peak search may fall back to when the maximum sits on the search edge
    /// (the T peak is earlier than the paper's 100 ms gap): this long after the QRS offset.
    pub t_peak_fallback_after_offset_ms: f64,
    /// ST amplitude is read this long after the QRS offset (paper: 20 ms).
    pub st_after_offset_ms: f64,
    /// Paper mode: the level ST and T amplitudes are read against.
    #[serde(default)]
    pub isoelectric: IsoelectricLevel,
    /// A T wave whose |amplitude| is below this x scale is reported absent.
    pub min_t_amplitude_factor: f64,
    /// NoiseAware: thresholds are at least this many times the noise floor of their statistic.
    pub noise_factor: f64,
    /// NoiseAware: the noise floor of a window statistic is this quantile of it over the beat
    /// (the flattest part of a beat: the PR, ST and TP segments).
    pub noise_quantile: f64,
    /// NoiseAware: half width, ms, of a box filter applied twice before differentiating
    /// (0 turns it off).
    pub smoothing_half_width_ms: usize,
    /// Flag the QRS offset when it is this far or further from the maximum activation time.
    pub activation_tolerance_ms: f64,
}

impl DelineationConfig {
    /// Paper mode, for simulated ECGs.
    pub fn paper() -> Self {
        Self {
            mode: ThresholdMode::Paper,
            qrs_onset_d2_factor: 3.0e-4,
            qrs_offset_d2_factor: 6.0e-4,
            qrs_offset_dv_factor: 5.0e-3,
            t_end_dv_factor: 1.5e-4,
            t_end_slope_fraction: 0.2,
            noise_aware_t_end_half_width_ms: 8,
            qrs_offset_search_from_ms: 30.0,
            t_peak_after_offset_ms: 100.0,
            t_peak_fallback_after_offset_ms: 40.0,
            st_after_offset_ms: 20.0,
            isoelectric: IsoelectricLevel::QrsOnset,
            min_t_amplitude_factor: 0.02,
            noise_factor: 0.0,
            noise_quantile: 0.2,
            smoothing_half_width_ms: 0,
            activation_tolerance_ms: 25.0,
        }
    }

    /// Noise-aware mode, for recorded ECGs.
    pub fn noise_aware() -> Self {
        Self {
            mode: ThresholdMode::NoiseAware,
            noise_factor: 4.0,
            smoothing_half_width_ms: 6,
            ..Self::paper()
        }
    }
}

impl Default for DelineationConfig {
    fn default() -> Self {
        Self::paper()
    }
}

/// Why a value is missing, approximate, or worth a second look. Serialized in snake_case into
/// the report's `flags`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Flag {
    /// The lead is flat (max |V| is zero): nothing can be delineated.
    FlatLead,
    /// NoiseAware: no window between the flat segment before the QRS and its steepest slope
    /// reached the onset threshold; the end of that flat segment is the onset.
    QrsOnsetFallback,
    /// No window reached the QRS-onset threshold.
    QrsOnsetNotFound,
    /// No window met both QRS-offset criteria.
    QrsOffsetNotFound,
    /// The QRS offset is the flattest point after the QRS instead of a threshold crossing.
    QrsOffsetFallback,
    /// The QRS offset is 25 ms or more from the maximum activation time (SM1.6 step 2 check).
    QrsOffsetFarFromActivation,
    /// The beat ends before the ST point 20 ms after the QRS offset.
    StNotMeasurable,
    /// No T wave above the minimum amplitude after the QRS.
    TWaveAbsent,
    /// The T peak was found closer to the QRS than the paper's 100 ms gap.
    TPeakFallback,
    /// The largest |V| is at the end of the beat: the T wave is cut off by the window.
    TWaveTruncated,
    /// Scanning back from the end never exceeded the T-end threshold before the T peak.
    TEndNotFound,
    /// The voltage still changes at the very end of the beat: the T end lies beyond it.
    TEndTruncated,
    /// NoiseAware mode raised at least one threshold above its amplitude-relative value.
    NoiseThresholdsRaised,
    /// The input was resampled to 1 kHz.
    Resampled,
    /// Recorded ECGs: no deflection before the QRS clears the noise (atrial fibrillation, a
    /// flat or buried P wave).
    PWaveAbsent,
}

/// The thresholds a delineation used, so its decisions can be checked by hand.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Thresholds {
    /// Lead scale, max |V| of the (detrended) beat, mV.
    pub scale_mv: f64,
    /// QRS onset, mean |d2V|, mV/ms^2.
    pub qrs_onset_d2: f64,
    /// QRS offset, mean |d2V|, mV/ms^2.
    pub qrs_offset_d2: f64,
    /// QRS offset, mean |dV|, mV/ms.
    pub qrs_offset_dv: f64,
    /// T end, mean |dV|, mV/ms.
    pub t_end_dv: f64,
}

/// Fiducials of one lead in one beat. Times are ms from the report's time origin.
///
/// Whatever is found is ordered onset < offset < T peak < T end by construction: the offset
/// search starts 30 ms after the onset, the T-peak search at least 40 ms after the offset, and
/// the T end is searched only after the T peak. A value that could not be found is `None`, and
/// everything that depends on it is `None` too, with the reason in `flags`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LeadDelineation {
    /// QRS onset, ms.
    pub qrs_onset_ms: Option<f64>,
    /// QRS offset (J point), ms.
    pub qrs_offset_ms: Option<f64>,
    /// T peak (largest |V| of the T wave), ms.
    pub t_peak_ms: Option<f64>,
    /// T end, ms.
    pub t_end_ms: Option<f64>,
    /// ST amplitude 20 ms after the QRS offset, mV.
    pub st_mv: Option<f64>,
    /// Signed T amplitude at the T peak, mV.
    pub t_amplitude_mv: Option<f64>,
    /// Flags, sorted, without repeats.
    pub flags: Vec<Flag>,
    /// Thresholds used (absent for a flat lead).
    pub thresholds: Option<Thresholds>,
}

impl LeadDelineation {
    /// QRS duration, offset - onset, ms.
    pub fn qrs_duration_ms(&self) -> Option<f64> {
        Some(self.qrs_offset_ms? - self.qrs_onset_ms?)
    }
    /// T peak to T end, ms.
    pub fn tpte_ms(&self) -> Option<f64> {
        Some(self.t_end_ms? - self.t_peak_ms?)
    }
    /// QT, T end - QRS onset, ms.
    pub fn qt_ms(&self) -> Option<f64> {
        Some(self.t_end_ms? - self.qrs_onset_ms?)
    }

    fn empty(flags: Vec<Flag>) -> Self {
        Self {
            qrs_onset_ms: None,
            qrs_offset_ms: None,
            t_peak_ms: None,
            t_end_ms: None,
            st_mv: None,
            t_amplitude_mv: None,
            flags,
            thresholds: None,
        }
    }

    /// Moves every time by `ms` (from beat-relative to report-relative times).
    fn shifted(mut self, ms: f64) -> Self {
        for t in [
            &mut self.qrs_onset_ms,
            &mut self.qrs_offset_ms,
            &mut self.t_peak_ms,
            &mut self.t_end_ms,
        ]
        .into_iter()
        .flatten()
        {
            *t += ms;
        }
        self
    }
}

/// Windowed means of |x| over `[c - h, c + h]` (clipped at the ends), from prefix sums so each
/// window costs O(1).
struct WindowMean {
    prefix: Vec<f64>,
}

impl WindowMean {
    fn new(x: &[f64]) -> Self {
        let mut prefix = Vec::with_capacity(x.len() + 1);
        prefix.push(0.0);
        let mut acc = 0.0;
        for v in x {
            acc += v.abs();
            prefix.push(acc);
        }
        Self { prefix }
    }

    fn at(&self, c: usize, h: usize) -> f64 {
        let n = self.prefix.len() - 1;
        let lo = c.saturating_sub(h);
        let hi = (c + h + 1).min(n);
        if hi <= lo {
            return 0.0;
        }
        (self.prefix[hi] - self.prefix[lo]) / (hi - lo) as f64
    }

    fn all(&self, h: usize) -> Vec<f64> {
        (0..self.prefix.len() - 1).map(|c| self.at(c, h)).collect()
    }
}

/// Central-difference derivative per sample (one-sided at the ends), as MATLAB's `gradient`.
fn gradient(x: &[f64]) -> Vec<f64> {
    let n = x.len();
    match n {
        0 => Vec::new(),
        1 => vec![0.0],
        _ => (0..n)
            .map(|i| match i {
                0 => x[1] - x[0],
                i if i == n - 1 => x[n - 1] - x[n - 2],
                i => 0.5 * (x[i + 1] - x[i - 1]),
            })
            .collect(),
    }
}

fn quantile(values: &[f64], q: f64) -> f64 {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    let idx = ((v.len() - 1) as f64 * q.clamp(0.0, 1.0)).round() as usize;
    v[idx]
}

fn median(values: &[f64]) -> f64 {
    quantile(values, 0.5)
}

/// Moving average over `[c - h, c + h]` (clipped at the ends); applied twice it is a
/// triangular low-pass that keeps the waves' timing (it is symmetric) while cutting the
/// sample-to-sample noise that dominates a second derivative.
fn box_filter(x: &[f64], h: usize) -> Vec<f64> {
    let n = x.len();
    let mut prefix = Vec::with_capacity(n + 1);
    prefix.push(0.0);
    let mut acc = 0.0;
    for v in x {
        acc += v;
        prefix.push(acc);
    }
    (0..n)
        .map(|c| {
            let lo = c.saturating_sub(h);
            let hi = (c + h + 1).min(n);
            (prefix[hi] - prefix[lo]) / (hi - lo) as f64
        })
        .collect()
}

/// [`box_filter`] applied twice: a triangular low-pass.
pub(crate) fn smooth(x: &[f64], h: usize) -> Vec<f64> {
    box_filter(&box_filter(x, h), h)
}

/// Removes the straight line through the medians of the first and last 10 ms, so baseline
/// wander within the beat neither inflates |dV| in the TP segment nor biases the ST amplitude.
fn detrend(x: &[f64]) -> Vec<f64> {
    let n = x.len();
    let k = 10.min(n / 4).max(1);
    let a = median(&x[..k]);
    let b = median(&x[n - k..]);
    let (ca, cb) = (
        (k as f64 - 1.0) / 2.0,
        n as f64 - 1.0 - (k as f64 - 1.0) / 2.0,
    );
    let slope = if cb > ca { (b - a) / (cb - ca) } else { 0.0 };
    x.iter()
        .enumerate()
        .map(|(i, v)| v - (a + slope * (i as f64 - ca)))
        .collect()
}

/// One beat ready for the searches: the signal (detrended and smoothed in NoiseAware mode)
/// and its windowed derivative statistics.
struct BeatSignal {
    x: Vec<f64>,
    wd2: WindowMean,
    wdv: WindowMean,
    /// Mean |dV| over +-3 samples at every centre.
    slope3: Vec<f64>,
    noise_aware: bool,
}

impl BeatSignal {
    fn new(beat: &[f64], config: &DelineationConfig) -> Self {
        let noise_aware = config.mode == ThresholdMode::NoiseAware;
        let x: Vec<f64> = if noise_aware {
            let y = detrend(beat);
            match config.smoothing_half_width_ms {
                0 => y,
                h => smooth(&y, h),
            }
        } else {
            beat.to_vec()
        };
        let dv = gradient(&x);
        let d2 = gradient(&dv);
        let wd2 = WindowMean::new(&d2);
        let wdv = WindowMean::new(&dv);
        let slope3 = wdv.all(ONSET_HALF);
        Self {
            x,
            wd2,
            wdv,
            slope3,
            noise_aware,
        }
    }

    fn len(&self) -> usize {
        self.x.len()
    }

    /// Flat as the QRS-offset criteria define it (small slope and small curvature).
    fn flat_at(&self, c: usize, th: &Thresholds) -> bool {
        self.wd2.at(c, OFFSET_D2_HALF) < th.qrs_offset_d2
            && self.wdv.at(c, OFFSET_DV_HALF) < th.qrs_offset_dv
    }
}

/// The thresholds: multiples of the lead scale, and in NoiseAware mode held above the noise
/// floor of their own statistic.
fn thresholds(
    s: &BeatSignal,
    scale: f64,
    config: &DelineationConfig,
    flags: &mut Vec<Flag>,
) -> Thresholds {
    let mut th = Thresholds {
        scale_mv: scale,
        qrs_onset_d2: config.qrs_onset_d2_factor * scale,
        qrs_offset_d2: config.qrs_offset_d2_factor * scale,
        qrs_offset_dv: config.qrs_offset_dv_factor * scale,
        t_end_dv: config.t_end_dv_factor * scale,
    };
    if s.noise_aware && config.noise_factor > 0.0 {
        let q = config.noise_quantile;
        let mut raised = false;
        let mut raise = |base: f64, floor: f64| {
            let v = config.noise_factor * floor;
            if v > base {
                raised = true;
                v
            } else {
                base
            }
        };
        th.qrs_onset_d2 = raise(th.qrs_onset_d2, quantile(&s.wd2.all(ONSET_HALF), q));
        th.qrs_offset_d2 = raise(th.qrs_offset_d2, quantile(&s.wd2.all(OFFSET_D2_HALF), q));
        th.qrs_offset_dv = raise(th.qrs_offset_dv, quantile(&s.wdv.all(OFFSET_DV_HALF), q));
        th.t_end_dv = raise(th.t_end_dv, quantile(&s.wdv.all(T_END_HALF), q));
        if raised {
            flags.push(Flag::NoiseThresholdsRaised);
        }
    }
    th
}

/// Where the QRS-onset search found the QRS.
struct QrsOnset {
    onset: Option<usize>,
    /// The steepest slope of the beat (the QRS).
    anchor: usize,
    /// Where the forward scan started (NoiseAware: the flat segment before the anchor).
    scan_from: usize,
}

/// (1) QRS onset: the first window whose mean |d2V| exceeds the threshold; the onset is the
/// first index of that window. NoiseAware starts that forward scan at the flat segment just
/// before the steepest slope of the beat (the QRS), so a P wave or noise earlier in the
/// window cannot trigger it.
fn qrs_onset(s: &BeatSignal, th: &Thresholds, flags: &mut Vec<Flag>) -> QrsOnset {
    let n = s.len();
    let anchor = (0..n)
        .max_by(|&a, &b| s.slope3[a].total_cmp(&s.slope3[b]))
        .unwrap_or(0);
    let scan_from = if s.noise_aware {
        // A turning point inside the QRS (small slope, large curvature) does not qualify.
        (0..anchor)
            .rev()
            .find(|&c| s.flat_at(c, th))
            .unwrap_or(0)
            .max(ONSET_HALF)
    } else {
        ONSET_HALF
    };
    let scan_to = if s.noise_aware {
        anchor.max(scan_from)
    } else {
        n - ONSET_HALF
    };
    let onset = match (scan_from..scan_to).find(|&c| s.wd2.at(c, ONSET_HALF) > th.qrs_onset_d2) {
        Some(c) => Some(c - ONSET_HALF),
        None if s.noise_aware && scan_from < anchor => {
            flags.push(Flag::QrsOnsetFallback);
            Some(scan_from)
        }
        None => None,
    };
    QrsOnset {
        onset,
        anchor,
        scan_from,
    }
}

/// (2) QRS offset: from 30 ms after the start (and after the onset), the earliest centre
/// where mean |d2V| (+-2) and then mean |dV| (+-5) are below their thresholds; else the
/// flattest centre within 200 ms, flagged.
fn qrs_offset(
    s: &BeatSignal,
    th: &Thresholds,
    config: &DelineationConfig,
    onset: usize,
    anchor: usize,
    flags: &mut Vec<Flag>,
) -> Option<usize> {
    let from = config.qrs_offset_search_from_ms.max(0.0).round() as usize;
    let mut search_start = from.max(onset + from).max(OFFSET_DV_HALF);
    if s.noise_aware {
        // Not before the steepest QRS slope: a notch early in the QRS is not its end.
        search_start = search_start.max(anchor);
    }
    let search_end = s.len().saturating_sub(OFFSET_DV_HALF);
    (search_start..search_end)
        .find(|&c| s.flat_at(c, th))
        .or_else(|| {
            let end = (search_start + 200).min(search_end);
            let best = (search_start..end).min_by(|&a, &b| {
                s.wdv
                    .at(a, OFFSET_DV_HALF)
                    .total_cmp(&s.wdv.at(b, OFFSET_DV_HALF))
            });
            if best.is_some() {
                flags.push(Flag::QrsOffsetFallback);
            }
            best
        })
}

/// The isoelectric level amplitudes are read against. Paper: the level at the QRS onset (the
/// simulated beat's TQ segment; see IsoelectricLevel), or zero. NoiseAware: the line from the
/// flat segment before the QRS (the PR segment) to the end of the beat (the TP segment),
/// which is how a reader levels a recorded ECG.
fn isoelectric_level(
    s: &BeatSignal,
    config: &DelineationConfig,
    onset: usize,
    scan_from: usize,
) -> Vec<f64> {
    let (x, n) = (&s.x, s.len());
    if s.noise_aware {
        let a = median(&x[scan_from.saturating_sub(8)..=scan_from]);
        let b = median(&x[n - 10..]);
        let (ca, cb) = (scan_from as f64 - 4.0, n as f64 - 5.5);
        let slope = if cb > ca { (b - a) / (cb - ca) } else { 0.0 };
        (0..n).map(|i| a + slope * (i as f64 - ca)).collect()
    } else {
        match config.isoelectric {
            IsoelectricLevel::QrsOnset => vec![x[onset]; n],
            IsoelectricLevel::Zero => vec![0.0; n],
        }
    }
}

/// (3) T peak: largest |V| from 100 ms after the offset to the end of the beat (`y` is the
/// levelled beat). NoiseAware measures |V| from the line joining the ST point to the end of
/// the beat instead, so a depressed or elevated ST segment (a recorded ischaemic ECG) is not
/// taken for the T wave.
fn t_peak(
    s: &BeatSignal,
    scale: f64,
    y: &[f64],
    offset: usize,
    st_idx: usize,
    config: &DelineationConfig,
    flags: &mut Vec<Flag>,
) -> Option<usize> {
    let n = y.len();
    let height: Vec<f64> = if s.noise_aware && st_idx + 1 < n {
        let y_st = y[st_idx];
        let span = (n - 1 - st_idx) as f64;
        (0..n)
            .map(|i| {
                let w = ((n - 1) as f64 - i as f64) / span;
                (y[i] - y_st * w.clamp(0.0, 1.0)).abs()
            })
            .collect()
    } else {
        y.iter().map(|v| v.abs()).collect()
    };
    let argmax_abs = |lo: usize, hi: usize| -> Option<usize> {
        (lo..hi).max_by(|&a, &b| height[a].total_cmp(&height[b]))
    };
    let t_lo = offset + config.t_peak_after_offset_ms.max(0.0).round() as usize;
    let mut peak = if t_lo < n { argmax_abs(t_lo, n) } else { None };
    if let Some(p) = peak
        && p == t_lo
    {
        // The maximum sits on the left edge: the T peak is earlier than the 100 ms gap.
        let lo = offset + config.t_peak_fallback_after_offset_ms.max(0.0).round() as usize;
        if lo < t_lo {
            peak = argmax_abs(lo, n);
            flags.push(Flag::TPeakFallback);
        }
    }
    match peak {
        Some(p) if height[p] < config.min_t_amplitude_factor * scale => {
            flags.push(Flag::TWaveAbsent);
            None
        }
        Some(p) if p + 1 >= n => {
            flags.push(Flag::TWaveTruncated);
            None
        }
        Some(p) => Some(p),
        None => {
            flags.push(Flag::TWaveAbsent);
            None
        }
    }
}

/// (4) T end. Paper: scanning back from the end of the beat, the first window whose mean
/// |dV| exceeds the threshold. NoiseAware scans forward instead, from the steepest point of
/// the T wave's second half, to the first window whose mean |dV| falls below the threshold,
/// a fraction of that steepest slope: scanning back from the end would stop on the next P
/// wave or on noise, which recorded beats always have.
fn t_end(
    s: &BeatSignal,
    th: &Thresholds,
    peak: usize,
    config: &DelineationConfig,
    flags: &mut Vec<Flag>,
) -> Option<usize> {
    let last = s.len() - 1 - T_END_HALF;
    if s.noise_aware {
        let hi = (peak + 200).min(last);
        let steep = (peak + 1..hi).max_by(|&a, &b| s.slope3[a].total_cmp(&s.slope3[b]));
        let found = steep.and_then(|st| {
            // Relative to the T wave's own slope only: the amplitude-relative threshold is
            // meant for noise-free beats and, raised by noise, would end the T wave early.
            let t = config.t_end_slope_fraction * s.slope3[st];
            (st..=last).find(|&c| s.wdv.at(c, config.noise_aware_t_end_half_width_ms) < t)
        });
        if found.is_none() {
            flags.push(Flag::TEndNotFound);
        }
        found
    } else {
        match (peak + 1..=last)
            .rev()
            .find(|&c| s.wdv.at(c, T_END_HALF) > th.t_end_dv)
        {
            Some(c) if c == last => {
                flags.push(Flag::TEndTruncated);
                None
            }
            Some(c) => Some(c),
            None => {
                flags.push(Flag::TEndNotFound);
                None
            }
        }
    }
}

/// Delineates one beat of one lead. `beat` is at 1 kHz with index 0 at the beat start (the
/// stimulus of a simulation); times in the result are ms from the beat start.
/// `max_activation_time_ms` (from the beat start) enables the SM1.6 offset check.
pub fn delineate_beat(
    beat: &[f64],
    config: &DelineationConfig,
    max_activation_time_ms: Option<f64>,
) -> Result<LeadDelineation, ClinicalError> {
    let n = beat.len();
    if n < MIN_BEAT_SAMPLES {
        return Err(ClinicalError::BeatTooShort {
            samples: n,
            min: MIN_BEAT_SAMPLES,
        });
    }
    let s = BeatSignal::new(beat, config);
    let scale = s.x.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    if !(scale.is_finite() && scale > 0.0) {
        return Ok(LeadDelineation::empty(vec![Flag::FlatLead]));
    }
    let mut flags = Vec::new();
    let th = thresholds(&s, scale, config, &mut flags);
    let mut out = LeadDelineation::empty(Vec::new());
    out.thresholds = Some(th);
    let done = |mut out: LeadDelineation, flags: Vec<Flag>| {
        out.flags = finish_flags(flags);
        Ok(out)
    };

    let QrsOnset {
        onset,
        anchor,
        scan_from,
    } = qrs_onset(&s, &th, &mut flags);
    let Some(onset) = onset else {
        flags.push(Flag::QrsOnsetNotFound);
        return done(out, flags);
    };
    out.qrs_onset_ms = Some(onset as f64);

    let Some(offset) = qrs_offset(&s, &th, config, onset, anchor, &mut flags) else {
        flags.push(Flag::QrsOffsetNotFound);
        return done(out, flags);
    };
    out.qrs_offset_ms = Some(offset as f64);
    if let Some(mat) = max_activation_time_ms
        && (offset as f64 - mat).abs() >= config.activation_tolerance_ms
    {
        flags.push(Flag::QrsOffsetFarFromActivation);
    }

    let level = isoelectric_level(&s, config, onset, scan_from);
    let y: Vec<f64> = s.x.iter().zip(&level).map(|(v, l)| v - l).collect();
    // ST amplitude 20 ms after the offset.
    let st_idx = offset + config.st_after_offset_ms.max(0.0).round() as usize;
    match y.get(st_idx) {
        Some(v) => out.st_mv = Some(*v),
        None => flags.push(Flag::StNotMeasurable),
    }

    let Some(peak) = t_peak(&s, scale, &y, offset, st_idx, config, &mut flags) else {
        return done(out, flags);
    };
    out.t_peak_ms = Some(peak as f64);
    out.t_amplitude_mv = Some(y[peak]);
    out.t_end_ms = t_end(&s, &th, peak, config, &mut flags).map(|c| c as f64);
    done(out, flags)
}

fn finish_flags(mut flags: Vec<Flag>) -> Vec<Flag> {
    flags.sort();
    flags.dedup();
    flags
}

/// The maximum activation time of a simulation as SM1.6 defines it: three scaled median
/// absolute deviations above the median (robust to a few outlying late nodes).
/// `None` for an empty or non-finite set.
pub fn max_activation_time_ms(activation_times_ms: &[f64]) -> Option<f64> {
    if activation_times_ms.is_empty() || activation_times_ms.iter().any(|t| !t.is_finite()) {
        return None;
    }
    let med = median(activation_times_ms);
    let dev: Vec<f64> = activation_times_ms
        .iter()
        .map(|t| (t - med).abs())
        .collect();
    // 1.4826 scales the MAD to the standard deviation of a normal distribution (MATLAB's
    // "scaled MAD").
    Some(med + 3.0 * 1.4826 * median(&dev))
}

/// Which beat of a trace to delineate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BeatSelection {
    /// The last beat: from shortly before the last QRS complex to the end of the trace (the
    /// whole trace when it holds one beat). Times are measured from the first sample.
    Last,
    /// From `start_ms` (the trace's own time axis) to the end of the trace; times are
    /// measured from `start_ms`.
    From {
        /// Beat start, ms.
        start_ms: f64,
    },
    /// From `start_ms` to `end_ms` (the trace's own time axis); times from `start_ms`.
    Window {
        /// Beat start, ms.
        start_ms: f64,
        /// Beat end, ms.
        end_ms: f64,
    },
}

/// How far before the last QRS detection the automatic last beat starts, ms: long enough to
/// hold the QRS onset (detection sits on the steep upstroke, 10-30 ms after the onset), short
/// enough to stay clear of the previous T wave.
const LAST_BEAT_LEAD_IN_MS: usize = 60;

/// Start index (1 kHz) of the last beat: QRS complexes are where the summed, per-lead
/// normalised |dV| crosses 30 % of its maximum, at least 250 ms apart.
pub fn last_beat_start(leads: &[&[f64]]) -> usize {
    let n = leads.iter().map(|l| l.len()).min().unwrap_or(0);
    if n == 0 {
        return 0;
    }
    let mut envelope = vec![0.0; n];
    for lead in leads {
        let dv = gradient(&lead[..n]);
        let m = dv.iter().fold(0.0_f64, |a, v| a.max(v.abs()));
        if m > 0.0 && m.is_finite() {
            for (e, v) in envelope.iter_mut().zip(&dv) {
                *e += v.abs() / m;
            }
        }
    }
    let peak = envelope.iter().fold(0.0_f64, |a, v| a.max(*v));
    if peak <= 0.0 {
        return 0;
    }
    let mut detections = Vec::new();
    let mut i = 0;
    while i < n {
        if envelope[i] > 0.3 * peak {
            detections.push(i);
            i += 250;
        } else {
            i += 1;
        }
    }
    match detections.as_slice() {
        [] | [_] => 0,
        [.., last] => last.saturating_sub(LAST_BEAT_LEAD_IN_MS),
    }
}

/// Delineation of every lead of one beat.
#[derive(Debug, Clone, PartialEq)]
pub struct BeatDelineation {
    /// Per lead.
    pub leads: BTreeMap<Lead, LeadDelineation>,
    /// Start of the delineated beat, ms from the time origin of the reported times.
    pub beat_start_ms: f64,
    /// End of the delineated beat, ms from the same origin.
    pub beat_end_ms: f64,
}

/// Resamples every lead to 1 kHz when needed, selects the beat and delineates each lead.
/// `max_activation_time_ms` is measured from the beat start.
pub fn delineate_ecg(
    ecg: &Ecg,
    selection: BeatSelection,
    config: &DelineationConfig,
    max_activation_time_ms: Option<f64>,
) -> Result<BeatDelineation, ClinicalError> {
    let resampled = !is_target_rate(ecg.sample_rate_hz);
    let mut leads_1k: BTreeMap<Lead, Vec<f64>> = BTreeMap::new();
    for (lead, samples) in &ecg.leads {
        leads_1k.insert(*lead, resample_to_1khz(samples, ecg.sample_rate_hz)?);
    }
    let n = leads_1k.values().map(Vec::len).min().unwrap_or(0);
    let trace_ms = n as f64 * 1000.0 / TARGET_RATE_HZ;
    // Window bounds in ms from the first sample (= 1 kHz indices).
    let (start_rel, end_rel) = match selection {
        BeatSelection::Last => {
            let refs: Vec<&[f64]> = leads_1k.values().map(Vec::as_slice).collect();
            (last_beat_start(&refs) as f64, trace_ms)
        }
        BeatSelection::From { start_ms } => (start_ms - ecg.t0_ms, trace_ms),
        BeatSelection::Window { start_ms, end_ms } => (start_ms - ecg.t0_ms, end_ms - ecg.t0_ms),
    };
    if !(start_rel.is_finite()
        && end_rel.is_finite()
        && start_rel >= 0.0
        && start_rel < end_rel
        && end_rel <= trace_ms)
    {
        return Err(ClinicalError::BeatWindowOutOfRange {
            start_ms: start_rel,
            end_ms: end_rel,
            trace_ms,
        });
    }
    let start = start_rel.round() as usize;
    let end = (end_rel.round() as usize).min(n);
    // Times from the first sample for the last beat, from the chosen start otherwise.
    let origin = match selection {
        BeatSelection::Last => 0,
        _ => start,
    };
    let mut out = BTreeMap::new();
    for (lead, samples) in &leads_1k {
        let mut d = delineate_beat(&samples[start..end], config, max_activation_time_ms)?
            .shifted(start as f64 - origin as f64);
        if resampled {
            d.flags.push(Flag::Resampled);
            d.flags = finish_flags(d.flags);
        }
        out.insert(*lead, d);
    }
    Ok(BeatDelineation {
        leads: out,
        beat_start_ms: start as f64 - origin as f64,
        beat_end_ms: end as f64 - origin as f64,
    })
}
