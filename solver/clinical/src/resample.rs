//! Resampling to 1 kHz, the rate the SM1.6 windows are defined at (a window of +-3 samples is
//! +-3 ms only at 1 kHz).
//!
//! A natural cubic spline is used rather than linear interpolation because the method
//! thresholds the second derivative: a piecewise-linear signal has a second derivative that is
//! zero between the original samples and a spike at each of them, while the spline is twice
//! continuously differentiable.

use crate::error::ClinicalError;

/// The rate every delineation runs at, Hz.
pub const TARGET_RATE_HZ: f64 = 1000.0;

/// True when `hz` is 1 kHz to within 0.1 %, so no resampling is needed.
pub fn is_target_rate(hz: f64) -> bool {
    (hz - TARGET_RATE_HZ).abs() <= 1e-3 * TARGET_RATE_HZ
}

/// Resamples `samples` taken at `rate_hz` onto a 1 kHz grid starting at the first sample and
/// ending at or before the last one. Returns the input unchanged at 1 kHz.
pub fn resample_to_1khz(samples: &[f64], rate_hz: f64) -> Result<Vec<f64>, ClinicalError> {
    if !(rate_hz.is_finite() && rate_hz > 0.0) {
        return Err(ClinicalError::InvalidSampleRate { hz: rate_hz });
    }
    if is_target_rate(rate_hz) || samples.len() < 2 {
        return Ok(samples.to_vec());
    }
    let n = samples.len();
    let m = second_derivatives(samples);
    // Output sample k sits at k ms = k * rate / 1000 input samples.
    let ratio = rate_hz / TARGET_RATE_HZ;
    let last = ((n - 1) as f64 / ratio).floor() as usize;
    let mut out = Vec::with_capacity(last + 1);
    for k in 0..=last {
        let x = k as f64 * ratio;
        let i = (x.floor() as usize).min(n - 2);
        let t = x - i as f64;
        let (y0, y1) = (samples[i], samples[i + 1]);
        let (m0, m1) = (m[i], m[i + 1]);
        // Cubic spline on a unit interval in terms of the knot second derivatives.
        let a = 1.0 - t;
        out.push(a * y0 + t * y1 + ((a * a * a - a) * m0 + (t * t * t - t) * m1) / 6.0);
    }
    Ok(out)
}

/// Second derivatives at the knots of the natural cubic spline through `y` on unit spacing
/// (tridiagonal system 1-4-1 solved by the Thomas algorithm).
fn second_derivatives(y: &[f64]) -> Vec<f64> {
    let n = y.len();
    let mut m = vec![0.0; n];
    if n < 3 {
        return m;
    }
    // Interior equations: m[i-1] + 4 m[i] + m[i+1] = 6 (y[i-1] - 2 y[i] + y[i+1]).
    let inner = n - 2;
    let mut c_prime = vec![0.0; inner];
    let mut d_prime = vec![0.0; inner];
    for k in 0..inner {
        let i = k + 1;
        let rhs = 6.0 * (y[i - 1] - 2.0 * y[i] + y[i + 1]);
        if k == 0 {
            c_prime[k] = 1.0 / 4.0;
            d_prime[k] = rhs / 4.0;
        } else {
            let denom = 4.0 - c_prime[k - 1];
            c_prime[k] = 1.0 / denom;
            d_prime[k] = (rhs - d_prime[k - 1]) / denom;
        }
    }
    for k in (0..inner).rev() {
        let next = if k + 1 < inner { m[k + 2] } else { 0.0 };
        m[k + 1] = d_prime[k] - c_prime[k] * next;
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spline_reproduces_a_sine_sampled_at_250_hz() {
        let f_hz = 5.0;
        let src: Vec<f64> = (0..250)
            .map(|i| (2.0 * std::f64::consts::PI * f_hz * i as f64 / 250.0).sin())
            .collect();
        let out = resample_to_1khz(&src, 250.0).expect("valid rate");
        assert_eq!(out.len(), 997);
        for (k, v) in out.iter().enumerate().skip(20).take(950) {
            let truth = (2.0 * std::f64::consts::PI * f_hz * k as f64 / 1000.0).sin();
            assert!((v - truth).abs() < 1e-4, "k {k}: {v} vs {truth}");
        }
    }

    #[test]
    fn rejects_a_non_positive_rate() {
        assert!(resample_to_1khz(&[0.0, 1.0], 0.0).is_err());
        assert!(resample_to_1khz(&[0.0, 1.0], f64::NAN).is_err());
    }
}
