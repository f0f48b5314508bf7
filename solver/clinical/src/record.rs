//! Whole recorded ECGs (a clinical twelve-lead, a Holter strip, a PhysioNet record): every
//! beat found and delineated, where [`crate::delineate`] takes one beat it is given.
//!
//! The steps, each after a published method and none copied from another project:
//! - **Beat detection**: Pan and Tompkins 1985 (IEEE Trans Biomed Eng 32:230): a 5-15 Hz band
//!   pass, a derivative, squaring and a 150 ms moving-window integration, then adaptive signal
//!   and noise peak levels with a 200 ms refractory period, T-wave discrimination by slope
//!   within 360 ms, and a search back at half the threshold after 1.66 mean RR intervals
//!   without a beat. Several leads are combined by summing their integrated energies, each
//!   normalised by its typical QRS peak, so one noisy lead does not hide a beat.
//! - **QRS and T**: each beat, from 120 ms before its R peak to 62% of the way to the next,
//!   delineated lead by lead in [`crate::ThresholdMode::NoiseAware`] (detrended, smoothed, thresholds
//!   held above the noise floor).
//! - **P wave**: the largest deflection between the end of the previous T wave (or 400 ms
//!   back) and the QRS onset, measured from the line joining the two ends of that segment,
//!   low-passed; onset and offset where it falls to a fraction of its height. Absent (with a
//!   flag) when no deflection clears the noise, as in atrial fibrillation or a flat P.
//! - **Leads fused**: each time the median over the leads that found it (so one lead's outlier
//!   does not move it); amplitudes from the lead with the clearest P, the largest T relative to
//!   its QRS, the largest |ST|.
//!
//! Everything runs at 1 kHz (the record is resampled once), so indices are ms.

use serde::{Deserialize, Serialize};

use crate::delineate::{DelineationConfig, Flag, LeadDelineation, delineate_beat, smooth};
use crate::error::ClinicalError;
use crate::resample::resample_to_1khz;

/// One lead of a recorded ECG: its own name (a standard lead or whatever the record calls it,
/// `MLII`, `V5`, `ECG1`) and its samples in mV at the record's rate.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedLead {
    pub name: String,
    pub samples_mv: Vec<f64>,
}

/// A recorded ECG: leads of equal length sampled at one rate.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedEcg {
    pub rate_hz: f64,
    pub leads: Vec<RecordedLead>,
}

/// Tuning of the recorded-ECG pipeline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordConfig {
    /// The per-beat delineation (noise-aware by default).
    pub delineation: DelineationConfig,
    /// Refractory period of the beat detector, ms.
    pub refractory_ms: f64,
    /// The beat window starts this long before the R peak, ms.
    pub window_before_r_ms: f64,
    /// ... and ends this fraction of the way to the next R peak, ...
    pub window_rr_fraction: f64,
    /// ... but at most this long after it, ms (a pause must not stretch the T search).
    pub window_max_after_r_ms: f64,
    /// P search: at most this long before the QRS onset, ms.
    pub p_search_ms: f64,
    /// P onset and offset: where the P wave falls to this fraction of its height.
    pub p_edge_fraction: f64,
    /// A P wave must be at least this high, mV, ...
    pub p_min_mv: f64,
    /// ... and this many times the noise of its segment.
    pub p_noise_factor: f64,
}

impl Default for RecordConfig {
    fn default() -> Self {
        Self {
            // A wider low-pass than a single beat needs (+-10 ms twice, about 25 Hz): whole
            // records carry more noise than the windows the noise-aware mode was set on, and
            // on the development records it steadied every fiducial (T end SD 31.6 -> 29.0 ms,
            // QRS offset 9.5 -> 8.6 ms).
            delineation: DelineationConfig {
                smoothing_half_width_ms: 10,
                ..DelineationConfig::noise_aware()
            },
            refractory_ms: 200.0,
            window_before_r_ms: 120.0,
            window_rr_fraction: 0.62,
            window_max_after_r_ms: 800.0,
            p_search_ms: 400.0,
            p_edge_fraction: 0.2,
            p_min_mv: 0.02,
            p_noise_factor: 3.0,
        }
    }
}

/// The fiducial points of one beat (one lead, or the leads fused). Times are ms from the
/// record's first sample.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Fiducials {
    pub p_onset_ms: Option<f64>,
    pub p_peak_ms: Option<f64>,
    pub p_offset_ms: Option<f64>,
    pub qrs_onset_ms: Option<f64>,
    pub r_peak_ms: Option<f64>,
    pub qrs_offset_ms: Option<f64>,
    pub t_peak_ms: Option<f64>,
    pub t_end_ms: Option<f64>,
    /// ST level 20 ms after the QRS offset, against the PR-to-TP baseline, mV.
    pub st_mv: Option<f64>,
    /// Signed P amplitude, mV.
    pub p_amplitude_mv: Option<f64>,
    /// Signed T amplitude, mV.
    pub t_amplitude_mv: Option<f64>,
}

impl Fiducials {
    pub fn qrs_duration_ms(&self) -> Option<f64> {
        Some(self.qrs_offset_ms? - self.qrs_onset_ms?)
    }
    pub fn pr_interval_ms(&self) -> Option<f64> {
        Some(self.qrs_onset_ms? - self.p_onset_ms?)
    }
    pub fn qt_ms(&self) -> Option<f64> {
        Some(self.t_end_ms? - self.qrs_onset_ms?)
    }
}

/// One lead's part of a beat.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LeadBeat {
    pub lead: String,
    pub fiducials: Fiducials,
    /// Why something is missing or unsure, sorted.
    pub flags: Vec<Flag>,
}

/// One detected beat.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordBeat {
    /// 0-based, in record order.
    pub index: usize,
    /// The detector's R peak, ms.
    pub r_peak_ms: f64,
    /// Interval from the previous beat's R peak, ms.
    pub rr_ms: Option<f64>,
    /// The leads fused (see the module notes).
    pub fused: Fiducials,
    pub leads: Vec<LeadBeat>,
}

/// A whole record delineated.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordDelineation {
    pub rate_hz: f64,
    pub duration_ms: f64,
    pub leads: Vec<String>,
    pub beats: Vec<RecordBeat>,
    /// The median beat of each lead, delineated (none when fewer than three beats fit).
    pub median_beat: Option<MedianBeat>,
}

/// Each lead's sample-by-sample median over the beats aligned at their R peaks, delineated as
/// one beat: the summary a reader takes from a rhythm strip, with the noise of single beats
/// averaged out. Times are ms from the R peak.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MedianBeat {
    pub beats_used: usize,
    /// Median RR interval, ms.
    pub rr_ms: f64,
    pub leads: Vec<LeadBeat>,
}

impl MedianBeat {
    /// What the ST-elevation rules read, for the leads whose names are standard ones.
    pub fn measures(&self) -> std::collections::BTreeMap<crate::Lead, crate::LeadMeasures> {
        self.leads
            .iter()
            .filter_map(|l| {
                let lead = l.lead.parse::<crate::Lead>().ok()?;
                let f = &l.fiducials;
                Some((
                    lead,
                    crate::LeadMeasures {
                        st_mv: f.st_mv,
                        qrs_duration_ms: f.qrs_duration_ms(),
                        tpte_ms: Some(f.t_end_ms? - f.t_peak_ms?),
                    },
                ))
            })
            .collect()
    }
}

impl RecordDelineation {
    /// Mean heart rate over the detected beats, beats per minute.
    pub fn heart_rate_bpm(&self) -> Option<f64> {
        let rr: Vec<f64> = self.beats.iter().filter_map(|b| b.rr_ms).collect();
        (!rr.is_empty()).then(|| 60_000.0 * rr.len() as f64 / rr.iter().sum::<f64>())
    }
}

/// Checks a record and brings every lead to 1 kHz.
fn leads_at_1khz(ecg: &RecordedEcg) -> Result<Vec<Vec<f64>>, ClinicalError> {
    if !(ecg.rate_hz.is_finite() && ecg.rate_hz >= 100.0) {
        return Err(ClinicalError::RecordInput(format!(
            "sampling rate {} Hz: a QRS needs at least 100 Hz",
            ecg.rate_hz
        )));
    }
    let Some(first) = ecg.leads.first() else {
        return Err(ClinicalError::RecordInput("the record has no lead".into()));
    };
    let mut out = Vec::with_capacity(ecg.leads.len());
    for l in &ecg.leads {
        if l.samples_mv.len() != first.samples_mv.len() {
            return Err(ClinicalError::RecordInput(format!(
                "lead {} has {} samples, lead {} has {}",
                l.name,
                l.samples_mv.len(),
                first.name,
                first.samples_mv.len()
            )));
        }
        if let Some(i) = l.samples_mv.iter().position(|v| !v.is_finite()) {
            return Err(ClinicalError::RecordInput(format!(
                "lead {}: sample {i} is {} (not a number); fill or cut gaps before delineating",
                l.name, l.samples_mv[i]
            )));
        }
        out.push(resample_to_1khz(&l.samples_mv, ecg.rate_hz)?);
    }
    let ms = out[0].len();
    if ms < 2_000 {
        return Err(ClinicalError::RecordInput(format!(
            "{ms} ms of signal: a record needs at least 2 s to hold a whole beat"
        )));
    }
    Ok(out)
}

/// A second-order Butterworth section (RBJ cookbook form, bilinear transform), run forward.
struct Biquad {
    b: [f64; 3],
    a: [f64; 2],
}

impl Biquad {
    fn butterworth(cutoff_hz: f64, rate_hz: f64, high_pass: bool) -> Self {
        let w0 = 2.0 * std::f64::consts::PI * cutoff_hz / rate_hz;
        let alpha = w0.sin() / std::f64::consts::SQRT_2;
        let c = w0.cos();
        let a0 = 1.0 + alpha;
        let b = if high_pass {
            [(1.0 + c) / 2.0, -(1.0 + c), (1.0 + c) / 2.0]
        } else {
            [(1.0 - c) / 2.0, 1.0 - c, (1.0 - c) / 2.0]
        };
        Self {
            b: b.map(|v| v / a0),
            a: [-2.0 * c / a0, (1.0 - alpha) / a0],
        }
    }

    fn run(&self, x: &[f64]) -> Vec<f64> {
        let (mut x1, mut x2, mut y1, mut y2) = (0.0, 0.0, 0.0, 0.0);
        x.iter()
            .map(|&x0| {
                let y0 = self.b[0] * x0 + self.b[1] * x1 + self.b[2] * x2
                    - self.a[0] * y1
                    - self.a[1] * y2;
                (x2, x1, y2, y1) = (x1, x0, y1, y0);
                y0
            })
            .collect()
    }
}

/// Pan-Tompkins integrated QRS energy of one lead at 1 kHz, normalised by its typical QRS
/// peak (the median of its two-second maxima: most hold a QRS down to 30 beats a minute), and
/// the band-passed lead.
fn qrs_energy(x: &[f64]) -> (Vec<f64>, Vec<f64>) {
    let start = x.first().copied().unwrap_or(0.0);
    let centred: Vec<f64> = x.iter().map(|v| v - start).collect();
    let band = Biquad::butterworth(15.0, 1000.0, false)
        .run(&Biquad::butterworth(5.0, 1000.0, true).run(&centred));
    let n = band.len();
    // Derivative over +-5 ms, squared, integrated over 150 ms (trailing, as the original).
    let sq: Vec<f64> = (0..n)
        .map(|i| {
            let d = band[(i + 5).min(n - 1)] - band[i.saturating_sub(5)];
            d * d
        })
        .collect();
    const WINDOW: usize = 150;
    let mut mwi = Vec::with_capacity(n);
    let mut acc = 0.0;
    for i in 0..n {
        acc += sq[i];
        if i >= WINDOW {
            acc -= sq[i - WINDOW];
        }
        mwi.push(acc.max(0.0) / WINDOW as f64);
    }
    let mut maxima: Vec<f64> = mwi
        .chunks(2000)
        .map(|c| c.iter().fold(0.0_f64, |m, v| m.max(*v)))
        .collect();
    maxima.sort_by(f64::total_cmp);
    let typical = maxima.get(maxima.len() / 2).copied().unwrap_or(0.0);
    if typical > 0.0 {
        for v in &mut mwi {
            *v /= typical;
        }
    }
    (mwi, band)
}

/// Pan-Tompkins beat detection over all leads at 1 kHz; the R peak of each beat, ms.
pub fn detect_beats(leads_1khz: &[Vec<f64>], refractory_ms: f64) -> Vec<usize> {
    let Some(n) = leads_1khz.first().map(Vec::len) else {
        return Vec::new();
    };
    let mut energy = vec![0.0; n];
    let mut band_abs = vec![0.0; n];
    for x in leads_1khz {
        let (e, b) = qrs_energy(x);
        let scale = b.iter().fold(0.0_f64, |m, v| m.max(v.abs())).max(1e-12);
        for i in 0..n {
            energy[i] += e[i];
            band_abs[i] += b[i].abs() / scale;
        }
    }
    let refractory = refractory_ms.max(50.0).round() as usize;
    // Candidate peaks: local maxima of the energy that are the largest within +-refractory/2.
    let half = refractory / 2;
    let mut candidates = Vec::new();
    let mut i = 1;
    while i + 1 < n {
        if energy[i] > energy[i - 1] && energy[i] >= energy[i + 1] {
            let lo = i.saturating_sub(half);
            let hi = (i + half).min(n - 1);
            if (lo..=hi).all(|j| energy[j] <= energy[i]) {
                candidates.push(i);
                i += half;
                continue;
            }
        }
        i += 1;
    }
    // Slope of the band-passed signal in the 150 ms before a peak (T-wave discrimination).
    let slope = |p: usize| {
        let lo = p.saturating_sub(150);
        (lo + 1..=p)
            .map(|j| (band_abs[j] - band_abs[j - 1]).abs())
            .fold(0.0_f64, f64::max)
    };
    let mut spk = 0.5;
    let mut npk = energy.iter().sum::<f64>() / n as f64;
    let mut beats: Vec<usize> = Vec::new();
    let mut last_slope = 0.0;
    let mut rr: Vec<usize> = Vec::new();
    let mut since_last: Vec<usize> = Vec::new();
    for &p in &candidates {
        let threshold = npk + 0.25 * (spk - npk);
        // Search back: a long gap since the last beat holds a missed one above half the
        // threshold (the highest such peak).
        if let Some(&last) = beats.last()
            && !rr.is_empty()
        {
            let mean_rr = rr.iter().sum::<usize>() as f64 / rr.len() as f64;
            if (p - last) as f64 > 1.66 * mean_rr
                && let Some(&m) = since_last
                    .iter()
                    .filter(|&&c| c > last + refractory && energy[c] > 0.5 * threshold)
                    .max_by(|&&a, &&b| energy[a].total_cmp(&energy[b]))
            {
                spk = 0.25 * energy[m] + 0.75 * spk;
                rr.push(m - last);
                if rr.len() > 8 {
                    rr.remove(0);
                }
                beats.push(m);
                last_slope = slope(m);
            }
        }
        let e = energy[p];
        let after_last = beats.last().is_none_or(|&l| p > l + refractory);
        if e > threshold && after_last {
            let s = slope(p);
            let t_wave = beats
                .last()
                .is_some_and(|&l| p - l < 360 && s < 0.5 * last_slope);
            if !t_wave {
                spk = 0.125 * e + 0.875 * spk;
                if let Some(&l) = beats.last() {
                    rr.push(p - l);
                    if rr.len() > 8 {
                        rr.remove(0);
                    }
                }
                beats.push(p);
                last_slope = s;
                since_last.clear();
                continue;
            }
        }
        npk = 0.125 * e + 0.875 * npk;
        since_last.push(p);
    }
    // The integration trails the QRS: the R peak is the largest band-passed deflection in the
    // 200 ms before the energy peak.
    beats
        .into_iter()
        .map(|p| {
            let lo = p.saturating_sub(200);
            (lo..=p)
                .max_by(|&a, &b| band_abs[a].total_cmp(&band_abs[b]))
                .unwrap_or(p)
        })
        .collect()
}

/// A P wave found in one lead, times in samples of the lead (1 kHz).
#[derive(Debug, Clone, Copy)]
struct PWave {
    onset: usize,
    peak: usize,
    offset: usize,
    amplitude_mv: f64,
    /// Height over the segment's noise.
    snr: f64,
}

/// The P wave of `x` (1 kHz) in `from..to` (`to` the QRS onset), if one clears the noise.
fn find_p_wave(x: &[f64], from: usize, to: usize, cfg: &RecordConfig) -> Option<PWave> {
    if to <= from + 60 || to > x.len() {
        return None;
    }
    let seg = smooth(&x[from..to], 8);
    let m = seg.len();
    let end = |s: &[f64]| s.iter().sum::<f64>() / s.len() as f64;
    let a = end(&seg[..10]);
    let b = end(&seg[m - 5..]);
    let d: Vec<f64> = (0..m)
        .map(|i| seg[i] - (a + (b - a) * i as f64 / (m - 1) as f64))
        .collect();
    // Noise: the spread of what the low-pass removed, over the raw segment.
    let raw = &x[from..to];
    let mut hf: Vec<f64> = raw.iter().zip(&seg).map(|(r, s)| (r - s).abs()).collect();
    hf.sort_by(f64::total_cmp);
    let noise = hf[hf.len() / 2] * 1.4826;
    // Not in the 15 ms at either end, where the baseline line is anchored.
    let inner = 15..m.saturating_sub(15);
    let peak = inner
        .clone()
        .max_by(|&i, &j| d[i].abs().total_cmp(&d[j].abs()))?;
    let amp = d[peak];
    let snr = amp.abs() / noise.max(1e-6);
    if amp.abs() < cfg.p_min_mv || snr < cfg.p_noise_factor {
        return None;
    }
    // The wave's extent: where it falls to a fraction of its height on either side ...
    let edge = cfg.p_edge_fraction * amp.abs();
    let same_side = |i: usize| d[i] * amp.signum() > edge;
    let lo = (0..peak).rev().find(|&i| !same_side(i)).unwrap_or(0);
    let hi = (peak..m).find(|&i| !same_side(i)).unwrap_or(m - 1);
    // ... and the onset and offset where the tangents at its steepest rise and fall meet the
    // baseline (less sensitive to noise on the flat ends than a level crossing).
    let up = |i: usize| amp.signum() * (d[(i + 1).min(m - 1)] - d[i.saturating_sub(1)]) / 2.0;
    let rise = (lo..=peak).max_by(|&i, &j| up(i).total_cmp(&up(j)))?;
    let fall = (peak..=hi).min_by(|&i, &j| up(i).total_cmp(&up(j)))?;
    let tangent = |i: usize, fallback: usize| {
        let slope = up(i);
        if slope.abs() < 1e-9 {
            return fallback;
        }
        let t = i as f64 - amp.signum() * d[i] / slope;
        if t.is_finite() {
            t.round().clamp(0.0, (m - 1) as f64) as usize
        } else {
            fallback
        }
    };
    let onset = tangent(rise, lo).min(peak);
    let offset = tangent(fall, hi).max(peak);
    Some(PWave {
        onset: from + onset,
        peak: from + peak,
        offset: from + offset,
        amplitude_mv: amp,
        snr,
    })
}

/// Delineates every beat of a recorded ECG.
pub fn delineate_record(
    ecg: &RecordedEcg,
    cfg: &RecordConfig,
) -> Result<RecordDelineation, ClinicalError> {
    let leads = leads_at_1khz(ecg)?;
    let n = leads[0].len();
    let r_peaks = detect_beats(&leads, cfg.refractory_ms);
    let mut beats = Vec::with_capacity(r_peaks.len());
    // Per lead, where the previous beat's T wave ended (the P search starts after it).
    let mut prev_t_end: Vec<Option<usize>> = vec![None; leads.len()];
    for (k, &r) in r_peaks.iter().enumerate() {
        let rr_prev = (k > 0).then(|| r - r_peaks[k - 1]);
        let rr_next = r_peaks.get(k + 1).map(|&nx| nx - r).or(rr_prev);
        let before = cfg.window_before_r_ms.round() as usize;
        let (Some(start), Some(rr_next)) = (r.checked_sub(before), rr_next) else {
            continue;
        };
        let after = (cfg.window_rr_fraction * rr_next as f64).min(cfg.window_max_after_r_ms);
        let end = (r + after.round() as usize).min(n);
        if end <= start + crate::delineate::MIN_BEAT_SAMPLES {
            continue;
        }
        let mut lead_beats = Vec::with_capacity(leads.len());
        let mut p_waves = Vec::with_capacity(leads.len());
        for (li, x) in leads.iter().enumerate() {
            let (b, t_size, p_snr) =
                lead_beat(&ecg.leads[li].name, x, start, end, r, prev_t_end[li], cfg)?;
            prev_t_end[li] = b.fiducials.t_end_ms.map(|t| t as usize);
            p_waves.push(p_snr);
            lead_beats.push((b, t_size));
        }
        let fused = fuse(&lead_beats, &p_waves, r as f64);
        beats.push(RecordBeat {
            index: beats.len(),
            r_peak_ms: r as f64,
            rr_ms: rr_prev.map(|v| v as f64),
            fused,
            leads: lead_beats.into_iter().map(|(b, _)| b).collect(),
        });
    }
    let median_beat = median_beat(ecg, &leads, &r_peaks, cfg)?;
    Ok(RecordDelineation {
        rate_hz: ecg.rate_hz,
        duration_ms: n as f64,
        leads: ecg.leads.iter().map(|l| l.name.clone()).collect(),
        beats,
        median_beat,
    })
}

/// One lead of one beat: QRS and T in `x[start..end]`, the R peak near `r`, the P wave
/// between the previous T end (or `p_search_ms` back) and the QRS onset. Also the T size
/// relative to the QRS and the P wave's height over noise, for fusing the leads.
fn lead_beat(
    name: &str,
    x: &[f64],
    start: usize,
    end: usize,
    r: usize,
    prev_t_end: Option<usize>,
    cfg: &RecordConfig,
) -> Result<(LeadBeat, f64, Option<f64>), ClinicalError> {
    let d = delineate_beat(&x[start..end], &cfg.delineation, None)?;
    let mut f = fiducials_of(&d, start as f64);
    let mut flags = d.flags.clone();
    f.r_peak_ms = Some(r_peak_in(x, r) as f64);
    let p = f.qrs_onset_ms.and_then(|on| {
        let on = on as usize;
        let lo = on.saturating_sub(cfg.p_search_ms.round() as usize);
        let from = prev_t_end.filter(|&t| t > lo && t < on).unwrap_or(lo);
        find_p_wave(x, from, on, cfg)
    });
    match p {
        Some(p) => {
            f.p_onset_ms = Some(p.onset as f64);
            f.p_peak_ms = Some(p.peak as f64);
            f.p_offset_ms = Some(p.offset as f64);
            f.p_amplitude_mv = Some(p.amplitude_mv);
        }
        None => flags.push(Flag::PWaveAbsent),
    }
    flags.sort();
    flags.dedup();
    let t_size = match (d.t_amplitude_mv, d.thresholds) {
        (Some(t), Some(th)) if th.scale_mv > 0.0 => t.abs() / th.scale_mv,
        _ => 0.0,
    };
    Ok((
        LeadBeat {
            lead: name.to_string(),
            fiducials: f,
            flags,
        },
        t_size,
        p.map(|p| p.snr),
    ))
}

/// At most this many beats (evenly spread over the record) go into the median beat.
const MEDIAN_BEATS_MAX: usize = 300;

fn median_beat(
    ecg: &RecordedEcg,
    leads: &[Vec<f64>],
    r_peaks: &[usize],
    cfg: &RecordConfig,
) -> Result<Option<MedianBeat>, ClinicalError> {
    let mut rr: Vec<usize> = r_peaks.windows(2).map(|w| w[1] - w[0]).collect();
    if rr.len() < 2 {
        return Ok(None);
    }
    rr.sort_unstable();
    let rr_med = rr[rr.len() / 2];
    let pre = ((0.4 * rr_med as f64) as usize).max(cfg.window_before_r_ms.round() as usize + 60);
    let post = (cfg.window_rr_fraction * rr_med as f64)
        .min(cfg.window_max_after_r_ms)
        .round() as usize;
    let n = leads[0].len();
    let fits: Vec<usize> = r_peaks
        .iter()
        .copied()
        .filter(|&r| r >= pre && r + post <= n)
        .collect();
    if fits.len() < 3 || pre + post <= crate::delineate::MIN_BEAT_SAMPLES {
        return Ok(None);
    }
    let step = fits.len().div_ceil(MEDIAN_BEATS_MAX);
    let used: Vec<usize> = fits.into_iter().step_by(step).collect();
    let mut out = Vec::with_capacity(leads.len());
    let mut column = vec![0.0; used.len()];
    for (li, x) in leads.iter().enumerate() {
        let median: Vec<f64> = (0..pre + post)
            .map(|j| {
                for (c, &r) in column.iter_mut().zip(&used) {
                    *c = x[r - pre + j];
                }
                let mid = column.len() / 2;
                *column.select_nth_unstable_by(mid, f64::total_cmp).1
            })
            .collect();
        let start = pre - cfg.window_before_r_ms.round() as usize;
        let (mut b, _, _) = lead_beat(
            &ecg.leads[li].name,
            &median,
            start,
            pre + post,
            pre,
            None,
            cfg,
        )?;
        shift_fiducials(&mut b.fiducials, -(pre as f64));
        out.push(b);
    }
    Ok(Some(MedianBeat {
        beats_used: used.len(),
        rr_ms: rr_med as f64,
        leads: out,
    }))
}

fn shift_fiducials(f: &mut Fiducials, ms: f64) {
    for t in [
        &mut f.p_onset_ms,
        &mut f.p_peak_ms,
        &mut f.p_offset_ms,
        &mut f.qrs_onset_ms,
        &mut f.r_peak_ms,
        &mut f.qrs_offset_ms,
        &mut f.t_peak_ms,
        &mut f.t_end_ms,
    ]
    .into_iter()
    .flatten()
    {
        *t += ms;
    }
}

/// The sample of largest deflection from the local median within +-40 ms of `r`.
fn r_peak_in(x: &[f64], r: usize) -> usize {
    let lo = r.saturating_sub(40);
    let hi = (r + 40).min(x.len() - 1);
    let mut w: Vec<f64> = x[lo..=hi].to_vec();
    w.sort_by(f64::total_cmp);
    let base = w[w.len() / 2];
    (lo..=hi)
        .max_by(|&a, &b| (x[a] - base).abs().total_cmp(&(x[b] - base).abs()))
        .unwrap_or(r)
}

/// One lead's delineation of a beat window that starts at `start_ms` of the record.
fn fiducials_of(d: &LeadDelineation, start_ms: f64) -> Fiducials {
    let mut f = Fiducials {
        qrs_onset_ms: d.qrs_onset_ms,
        qrs_offset_ms: d.qrs_offset_ms,
        t_peak_ms: d.t_peak_ms,
        t_end_ms: d.t_end_ms,
        st_mv: d.st_mv,
        t_amplitude_mv: d.t_amplitude_mv,
        ..Fiducials::default()
    };
    shift_fiducials(&mut f, start_ms);
    f
}

/// The leads of one beat fused into one set of fiducials: each time the median over the leads
/// that found it (the mean of the middle two for an even count), so one lead's outlier does not
/// move it; amplitudes from the lead with the clearest wave (P), the largest T relative to its
/// QRS, the largest |ST|.
fn fuse(leads: &[(LeadBeat, f64)], p_snr: &[Option<f64>], r_ms: f64) -> Fiducials {
    let fid = |i: usize| &leads[i].0.fiducials;
    let median = |pick: fn(&Fiducials) -> Option<f64>| {
        let mut v: Vec<f64> = (0..leads.len()).filter_map(|i| pick(fid(i))).collect();
        v.sort_by(f64::total_cmp);
        let n = v.len();
        match n {
            0 => None,
            _ if n % 2 == 1 => Some(v[n / 2]),
            _ => Some(0.5 * (v[n / 2 - 1] + v[n / 2])),
        }
    };
    let best = |score: &dyn Fn(usize) -> Option<f64>| {
        (0..leads.len())
            .filter_map(|i| score(i).map(|s| (i, s)))
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(i, _)| i)
    };
    let p_lead = best(&|i| p_snr[i]);
    let t_lead = best(&|i| fid(i).t_amplitude_mv.map(|_| leads[i].1));
    let st_lead = best(&|i| fid(i).st_mv.map(f64::abs));
    Fiducials {
        p_onset_ms: median(|f| f.p_onset_ms),
        p_peak_ms: median(|f| f.p_peak_ms),
        p_offset_ms: median(|f| f.p_offset_ms),
        p_amplitude_mv: p_lead.and_then(|i| fid(i).p_amplitude_mv),
        qrs_onset_ms: median(|f| f.qrs_onset_ms),
        r_peak_ms: Some(r_ms),
        qrs_offset_ms: median(|f| f.qrs_offset_ms),
        t_peak_ms: median(|f| f.t_peak_ms),
        t_end_ms: median(|f| f.t_end_ms),
        t_amplitude_mv: t_lead.and_then(|i| fid(i).t_amplitude_mv),
        st_mv: st_lead.and_then(|i| fid(i).st_mv),
    }
}
