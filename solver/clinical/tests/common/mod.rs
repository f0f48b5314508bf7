//! Synthetic beats with exactly known fiducials, and a small seeded PRNG, shared by the tests.
//!
//! Waves are compactly supported bumps, so each fiducial is an exact sample: a wave starts and
//! ends where its bump's support does. QRS deflections are sin^4 bumps (smooth to the second
//! derivative, as a depolarisation front is), T waves sin^2 bumps (smooth to the first, which
//! keeps their end visible to a slope threshold, as in a recorded T wave).

#![allow(dead_code)]

use std::f64::consts::PI;

/// `amp * sin^p(pi (t - start) / width)` on `[start, start + width]`, else 0.
pub fn bump(t: f64, start: f64, width: f64, amp: f64, p: i32) -> f64 {
    if t <= start || t >= start + width {
        0.0
    } else {
        amp * (PI * (t - start) / width).sin().powi(p)
    }
}

/// C2 step from 0 (t <= start) to 1 (t >= start + width).
pub fn smootherstep(t: f64, start: f64, width: f64) -> f64 {
    let u = ((t - start) / width).clamp(0.0, 1.0);
    u * u * u * (u * (6.0 * u - 15.0) + 10.0)
}

/// A beat description; every time in ms from the beat start.
#[derive(Debug, Clone)]
pub struct Beat {
    /// Samples (1 kHz).
    pub len_ms: usize,
    /// QRS onset: start of the Q bump.
    pub qrs_onset_ms: f64,
    /// R peak amplitude, mV.
    pub r_mv: f64,
    /// QRS duration: the S bump ends at onset + this.
    pub qrs_ms: f64,
    /// T waves as (start, width, amplitude) sin^2 lobes.
    pub t_lobes: Vec<(f64, f64, f64)>,
    /// ST plateau level, mV, rising inside the QRS and falling with the T wave.
    pub st_mv: f64,
}

impl Beat {
    /// A normal beat: onset 20 ms, QRS 64 ms, upright T from 180 to 420 ms (peak 300 ms).
    pub fn normal() -> Self {
        Self {
            len_ms: 600,
            qrs_onset_ms: 20.0,
            r_mv: 1.0,
            qrs_ms: 64.0,
            t_lobes: vec![(180.0, 240.0, 0.3)],
            st_mv: 0.0,
        }
    }

    /// QRS offset (end of the S bump), ms.
    pub fn qrs_offset_ms(&self) -> f64 {
        self.qrs_onset_ms + self.qrs_ms
    }

    /// T end: end of the last T lobe, ms.
    pub fn t_end_ms(&self) -> f64 {
        self.t_lobes
            .iter()
            .map(|(s, w, _)| s + w)
            .fold(f64::NEG_INFINITY, f64::max)
    }

    /// Voltage at time t, mV.
    pub fn value(&self, t: f64) -> f64 {
        let on = self.qrs_onset_ms;
        let d = self.qrs_ms;
        // Q, R, S as fractions of the QRS duration: Q [0, 0.25], R [0.125, 0.69], S [0.5, 1].
        let q = bump(t, on, 0.25 * d, -0.1 * self.r_mv, 4);
        let r = bump(t, on + 0.125 * d, 0.5625 * d, self.r_mv, 4);
        let s = bump(t, on + 0.5 * d, 0.5 * d, -0.3 * self.r_mv, 4);
        let t_wave: f64 = self
            .t_lobes
            .iter()
            .map(|(s0, w, a)| bump(t, *s0, *w, *a, 2))
            .sum();
        let st = if self.st_mv != 0.0 {
            // Rises over the middle of the QRS, falls over the second half of the T wave.
            let t_start = self
                .t_lobes
                .first()
                .map_or(self.qrs_offset_ms() + 100.0, |l| l.0);
            let t_end = self.t_end_ms();
            let fall_start = 0.5 * (t_start + t_end);
            self.st_mv
                * (smootherstep(t, on + 0.45 * d, 0.45 * d)
                    - smootherstep(t, fall_start, t_end - fall_start))
        } else {
            0.0
        };
        q + r + s + t_wave + st
    }

    /// The beat at 1 kHz.
    pub fn samples(&self) -> Vec<f64> {
        (0..self.len_ms).map(|i| self.value(i as f64)).collect()
    }

    /// The beat at `rate_hz`.
    pub fn samples_at(&self, rate_hz: f64) -> Vec<f64> {
        let n = (self.len_ms as f64 * rate_hz / 1000.0).floor() as usize;
        (0..n)
            .map(|i| self.value(i as f64 * 1000.0 / rate_hz))
            .collect()
    }

    /// True T peak: the largest |V| from 100 ms after the QRS offset (the method's definition,
    /// evaluated on the noise-free signal).
    pub fn t_peak_ms(&self) -> f64 {
        let lo = (self.qrs_offset_ms() + 100.0) as usize;
        let x = self.samples();
        (lo..x.len())
            .max_by(|a, b| x[*a].abs().total_cmp(&x[*b].abs()))
            .map_or(f64::NAN, |i| i as f64)
    }
}

/// SplitMix64 then Box-Muller: a deterministic Gaussian source for the noise tests.
#[derive(Debug)]
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    pub fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    pub fn gaussian(&mut self) -> f64 {
        let (u1, u2) = (self.uniform(), self.uniform());
        (-2.0 * u1.ln()).sqrt() * (2.0 * PI * u2).cos()
    }
}

/// CSV text with `t_ms` and the given leads, all carrying the same samples at `rate_hz`.
pub fn csv_text(leads: &[(&str, Vec<f64>)], rate_hz: f64, t0_ms: f64) -> String {
    let mut s = String::from("t_ms");
    for (name, _) in leads {
        s.push(',');
        s.push_str(name);
    }
    s.push('\n');
    let n = leads.iter().map(|(_, v)| v.len()).min().unwrap_or(0);
    for i in 0..n {
        s.push_str(&format!("{:.4}", t0_ms + i as f64 * 1000.0 / rate_hz));
        for (_, v) in leads {
            s.push_str(&format!(",{:.6}", v[i]));
        }
        s.push('\n');
    }
    s
}
