//! A simulated QRS held to its subject's recorded one: the check of a digital twin's
//! activation against the clinical ECG (issue 21; Camps et al. 2024 fit theirs the same way).
//!
//! Both complexes start at their QRS onset and are compared over the same window. Only shape
//! is compared (Pearson correlation, which deflection dominates, the sign of the net area), so
//! a recording in its own amplitude units needs no calibration.

use crate::lead::Lead;

/// Which way a complex goes: toward the exploring electrode (an R wave) or away (Q or S).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Deflection {
    Positive,
    Negative,
}

impl Deflection {
    fn of(v: f64) -> Self {
        if v >= 0.0 {
            Self::Positive
        } else {
            Self::Negative
        }
    }

    /// "R" or "S": how a reader names the dominant wave.
    pub fn wave(self) -> &'static str {
        match self {
            Self::Positive => "R",
            Self::Negative => "S",
        }
    }

    /// "+" or "-".
    pub fn sign(self) -> &'static str {
        match self {
            Self::Positive => "+",
            Self::Negative => "-",
        }
    }
}

/// One lead's simulated QRS against the recorded one.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct QrsMatch {
    pub lead: Lead,
    /// Samples compared, from each onset.
    pub window_samples: usize,
    /// Pearson correlation over the window.
    pub correlation: f64,
    /// The sign of the largest excursion (R-dominant or S-dominant).
    pub simulated_dominant: Deflection,
    pub recorded_dominant: Deflection,
    /// The sign of the area under the complex.
    pub simulated_net: Deflection,
    pub recorded_net: Deflection,
}

impl QrsMatch {
    /// The same dominant wave and the same net polarity: what a reader sees first.
    pub fn deflections_match(&self) -> bool {
        self.simulated_dominant == self.recorded_dominant && self.simulated_net == self.recorded_net
    }
}

/// Why two complexes could not be compared.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MorphologyError {
    #[error("lead {lead}: the {which} QRS has fewer than {min} samples ({found})")]
    TooShort {
        lead: Lead,
        which: &'static str,
        min: usize,
        found: usize,
    },
    #[error("lead {lead}: the {which} QRS holds a sample that is not a finite number")]
    NotFinite { lead: Lead, which: &'static str },
    #[error("lead {lead}: the {which} QRS is flat, so it has no shape to correlate")]
    Flat { lead: Lead, which: &'static str },
}

/// Fewest samples worth correlating: 10 ms at 1 kHz.
pub const MIN_SAMPLES: usize = 10;

/// Compares `simulated` and `recorded`, each starting at its QRS onset and sampled at the same
/// rate, over the shorter of the two.
pub fn match_qrs(
    lead: Lead,
    simulated: &[f64],
    recorded: &[f64],
) -> Result<QrsMatch, MorphologyError> {
    let n = simulated.len().min(recorded.len());
    for (which, x) in [("simulated", simulated), ("recorded", recorded)] {
        if x.len() < MIN_SAMPLES {
            return Err(MorphologyError::TooShort {
                lead,
                which,
                min: MIN_SAMPLES,
                found: x.len(),
            });
        }
        if x[..n].iter().any(|v| !v.is_finite()) {
            return Err(MorphologyError::NotFinite { lead, which });
        }
    }
    let (s, r) = (&simulated[..n], &recorded[..n]);
    let mean = |x: &[f64]| x.iter().sum::<f64>() / n as f64;
    let (ms, mr) = (mean(s), mean(r));
    let (mut sr, mut ss, mut rr) = (0.0, 0.0, 0.0);
    for (a, b) in s.iter().zip(r) {
        sr += (a - ms) * (b - mr);
        ss += (a - ms) * (a - ms);
        rr += (b - mr) * (b - mr);
    }
    for (which, var, x) in [("simulated", ss, s), ("recorded", rr, r)] {
        let scale = x.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        if var <= (1e-12 * scale * scale).max(f64::MIN_POSITIVE) * n as f64 {
            return Err(MorphologyError::Flat { lead, which });
        }
    }
    let dominant = |x: &[f64]| {
        let peak = x
            .iter()
            .fold(0.0_f64, |m, &v| if v.abs() > m.abs() { v } else { m });
        Deflection::of(peak)
    };
    let net = |x: &[f64]| Deflection::of(x.iter().sum());
    Ok(QrsMatch {
        lead,
        window_samples: n,
        correlation: sr / (ss * rr).sqrt(),
        simulated_dominant: dominant(s),
        recorded_dominant: dominant(r),
        simulated_net: net(s),
        recorded_net: net(r),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A biphasic complex: an R of height `r` then an S of depth `s`, 80 samples.
    fn rs(r: f64, s: f64) -> Vec<f64> {
        (0..80)
            .map(|i| {
                let t = i as f64;
                r * (-((t - 30.0) / 8.0).powi(2)).exp() - s * (-((t - 55.0) / 8.0).powi(2)).exp()
            })
            .collect()
    }

    #[test]
    fn the_same_shape_in_other_units_correlates_fully_and_matches() {
        let sim = rs(1.0, 0.3);
        let rec: Vec<f64> = sim.iter().map(|v| 750.0 * v + 12.0).collect();
        let m = match_qrs(Lead::V5, &sim, &rec).expect("the complexes compare");
        assert!((m.correlation - 1.0).abs() < 1e-12, "{}", m.correlation);
        assert!(m.deflections_match());
        assert_eq!(m.simulated_dominant, Deflection::Positive);
        assert_eq!(m.window_samples, 80);
    }

    #[test]
    fn an_s_dominant_simulation_of_an_r_dominant_lead_is_a_mismatch() {
        let m = match_qrs(Lead::V4, &rs(0.4, 1.0), &rs(1.0, 0.2)).expect("the complexes compare");
        assert_eq!(m.simulated_dominant, Deflection::Negative);
        assert_eq!(m.recorded_dominant, Deflection::Positive);
        assert!(!m.deflections_match());
        let inverted: Vec<f64> = rs(1.0, 0.2).iter().map(|v| -v).collect();
        let m = match_qrs(Lead::V4, &inverted, &rs(1.0, 0.2)).expect("the complexes compare");
        assert!((m.correlation + 1.0).abs() < 1e-12);
    }

    #[test]
    fn the_window_is_the_shorter_complex() {
        let long = rs(1.0, 0.5);
        let m = match_qrs(Lead::I, &long, &long[..40]).expect("the complexes compare");
        assert_eq!(m.window_samples, 40);
        assert!((m.correlation - 1.0).abs() < 1e-12);
    }

    #[test]
    fn short_flat_and_non_finite_complexes_are_refused_by_name() {
        let good = rs(1.0, 0.5);
        let e = match_qrs(Lead::V1, &good[..5], &good).expect_err("refused");
        assert!(e.to_string().contains("V1") && e.to_string().contains("simulated"));
        let e = match_qrs(Lead::V2, &good, &[3.0; 80]).expect_err("refused");
        assert_eq!(
            e,
            MorphologyError::Flat {
                lead: Lead::V2,
                which: "recorded"
            }
        );
        let mut bad = good.clone();
        bad[7] = f64::NAN;
        assert!(matches!(
            match_qrs(Lead::II, &good, &bad),
            Err(MorphologyError::NotFinite {
                which: "recorded",
                ..
            })
        ));
    }
}
