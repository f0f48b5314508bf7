//! The twelve standard leads from the ten electrode potentials (docs/science.md section 3), and the
//! scale that says what unit the numbers are in.

use std::f64::consts::PI;

use serde::{Deserialize, Serialize};

use crate::EcgError;
use crate::electrodes::{ELECTRODES_PER_SET, Electrode};

/// How pseudo-ECG integrals become the numbers a lead carries. Recorded with every output
/// ([`TwelveLead::scale`], [`crate::LeadFieldMatrix::scale`]) so the unit and the scale travel
/// with the numbers and a physical trace is never mistaken for a paper-scaled one.
///
/// Both variants scale the same integral `I = Integral sigma_i grad(Vm) . (x - x_e)/|x - x_e|^3 dV`
/// (with sigma in S/m, Vm in mV and lengths in mm, `I` is in (S/m) mV: the mm cancel).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum EcgScale {
    /// Physical millivolts in an infinite homogeneous torso: `phi = I / (4 pi sigma_b)`.
    Physical { sigma_b_s_per_m: f64 },
    /// The paper's empirical conversion (Smith et al., SM1.7): `phi = factor * I`, used
    /// instead of `1/(4 pi sigma_b)`. The paper fitted 0.0392 as the ratio of the healthy UK
    /// Biobank peak-to-peak QRS amplitude to the simulated one. Its numbers came from
    /// MonoAlg3D's `pseudo_bidomain` (src/ecg_library/ecg.c), which evaluates the divergence
    /// form of the integral from its assembled diffusion matrix in µm and divides by
    /// `4 pi sigma_b` with `sigma_b = 20` in its configuration units (the paper's published
    /// config), so its raw values are not this crate's `I`: the factor is kept as the paper
    /// states it and as a field, to be refitted against a clinical population the way SM1.7
    /// did before amplitudes are compared with the paper's. On this crate's `I`, a factor `f`
    /// (in m/S) equals a physical scale with `sigma_b = 1/(4 pi f)`: 2.03 S/m for 0.0392.
    Empirical { factor: f64 },
    /// This project's clinical calibration, in the way of SM1.7: one fixed factor on `I`,
    /// fitted once so that the healthy reference hearts (the parametric female and male at the
    /// demo's settings, baseline electrodes, isotropic source) have the clinical mean
    /// precordial QRS peak-to-peak amplitude [`EcgScale::CLINICAL_TARGET_QRS_PP_MV`]. Being
    /// fixed, it keeps every amplitude difference between anatomies, placements and scenarios
    /// (what the study is about); it only moves the whole ECG into the millivolts the clinical
    /// cut-points are written in.
    Clinical { factor: f64 },
}

impl EcgScale {
    /// Average human torso conductivity, 0.2 S/m: a body-average resistivity of about
    /// 500 Ohm cm (Rush, Abildskov and McFee 1963, Circ Res 12:40, as tabulated in Malmivuo
    /// and Plonsey 1995, Bioelectromagnetism, ch. 7), and the value commonly used with the
    /// homogeneous-torso pseudo-ECG. That model has one conductivity, so the torso average is
    /// the natural choice over blood (about 0.6 S/m) or lung (about 0.05 S/m); amplitudes
    /// scale as 1/sigma_b, so another choice only rescales every lead.
    pub const DEFAULT_SIGMA_B_S_PER_M: f64 = 0.2;
    /// Smith et al. SM1.7 factor from simulated amplitudes to millivolts.
    pub const PAPER_FACTOR: f64 = 0.0392;

    /// The healthy-adult precordial QRS peak-to-peak amplitude the clinical scale is fitted
    /// to, mV: the middle of the 1-2 mV clinical range of docs/science (section 5); age- and
    /// sex-specific normal values are tabulated by Rijnbeek et al. 2014 (J Electrocardiol
    /// 47:914, normalecg.org).
    pub const CLINICAL_TARGET_QRS_PP_MV: f64 = 1.5;
    /// The clinical factor (see [`EcgScale::Clinical`]). The demo's test holds the fit: the
    /// healthy demo hearts' mean V1-V6 QRS peak to peak must stay within 10% of the target.
    pub const CLINICAL_FACTOR: f64 = CLINICAL_FACTOR_FITTED;
    /// The clinical scale.
    pub const CLINICAL: Self = Self::Clinical {
        factor: Self::CLINICAL_FACTOR,
    };

    /// Physical millivolts at the default torso conductivity.
    pub const PHYSICAL_DEFAULT: Self = Self::Physical {
        sigma_b_s_per_m: Self::DEFAULT_SIGMA_B_S_PER_M,
    };
    /// The paper's empirical factor.
    pub const PAPER: Self = Self::Empirical {
        factor: Self::PAPER_FACTOR,
    };

    /// The number the integral `I` is multiplied by: `1/(4 pi sigma_b)` in m/S, or the factor.
    /// Refuses a conductivity or factor that is not finite and positive, since either would
    /// silently produce infinite or sign-flipped ECGs.
    pub fn coefficient(&self) -> Result<f64, EcgError> {
        match *self {
            Self::Physical { sigma_b_s_per_m } => {
                if !(sigma_b_s_per_m.is_finite() && sigma_b_s_per_m > 0.0) {
                    return Err(EcgError::InvalidScale {
                        what: "torso conductivity sigma_b (S/m)",
                        value: sigma_b_s_per_m,
                    });
                }
                Ok(1.0 / (4.0 * PI * sigma_b_s_per_m))
            }
            Self::Empirical { factor } | Self::Clinical { factor } => {
                if !(factor.is_finite() && factor > 0.0) {
                    return Err(EcgError::InvalidScale {
                        what: "empirical factor",
                        value: factor,
                    });
                }
                Ok(factor)
            }
        }
    }

    /// The unit of the numbers: physical mV, or mV by the empirical fit.
    pub fn unit(&self) -> &'static str {
        match self {
            Self::Physical { .. } => "mV",
            Self::Empirical { .. } => "mV (empirical scale)",
            Self::Clinical { .. } => "mV (clinical scale)",
        }
    }
}

/// Fitted on the demo (`launch_configs/demo-sweep.toml`: the parametric female and male at
/// 1.5 mm, Purkinje activation at 1 m/s over the whole endocardium with the schedule's cells
/// paced at the cell model's own amplitude, the paper's conductivities, isotropic 0.154 S/m
/// source): in physical millivolts (`1/(4 pi 0.2 S/m)` = 0.398) their mean V1-V6 QRS peak to
/// peak was 0.780 and 1.052 mV, 0.916 mV together, so 0.398 x 1.5 / 0.916 = 0.651. With it
/// they read 1.28 and 1.72 mV.
const CLINICAL_FACTOR_FITTED: f64 = 0.651;

impl Default for EcgScale {
    fn default() -> Self {
        Self::PHYSICAL_DEFAULT
    }
}

/// The leads: the clinical crate's, so a lead computed here is the lead the diagnosis reads.
pub use cardiotwin_clinical::Lead;

/// The leads in standard order: I, II, III, aVR, aVL, aVF, V1..V6.
pub const LEADS: [Lead; 12] = Lead::STANDARD;

/// One sample of the twelve leads of one electrode set, with its scale. Fields are in standard
/// order and serialise under the clinical lead names, so a JSON reader sees
/// `{"scale": {...}, "I": .., "II": .., ..., "V6": ..}`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TwelveLead {
    pub scale: EcgScale,
    #[serde(rename = "I")]
    pub i: f64,
    #[serde(rename = "II")]
    pub ii: f64,
    #[serde(rename = "III")]
    pub iii: f64,
    #[serde(rename = "aVR")]
    pub avr: f64,
    #[serde(rename = "aVL")]
    pub avl: f64,
    #[serde(rename = "aVF")]
    pub avf: f64,
    #[serde(rename = "V1")]
    pub v1: f64,
    #[serde(rename = "V2")]
    pub v2: f64,
    #[serde(rename = "V3")]
    pub v3: f64,
    #[serde(rename = "V4")]
    pub v4: f64,
    #[serde(rename = "V5")]
    pub v5: f64,
    #[serde(rename = "V6")]
    pub v6: f64,
}

impl TwelveLead {
    /// The leads from the ten electrode potentials (indexed by [`Electrode::index`], in the
    /// unit of `scale`): Einthoven I = LA - RA, II = LL - RA, III = LL - LA; Goldberger
    /// aVR = RA - (LA + LL)/2 and cyclic; precordial Vk = phi(Vk) - WCT with the Wilson central
    /// terminal WCT = (RA + LA + LL)/3. RL is the ground and enters no lead.
    pub fn from_electrodes(potentials: &[f64; ELECTRODES_PER_SET], scale: EcgScale) -> Self {
        let p = |e: Electrode| potentials[e.index()];
        let (ra, la, ll) = (p(Electrode::RA), p(Electrode::LA), p(Electrode::LL));
        let wct = wilson_central_terminal(ra, la, ll);
        Self {
            scale,
            i: la - ra,
            ii: ll - ra,
            iii: ll - la,
            avr: ra - 0.5 * (la + ll),
            avl: la - 0.5 * (ra + ll),
            avf: ll - 0.5 * (ra + la),
            v1: p(Electrode::V1) - wct,
            v2: p(Electrode::V2) - wct,
            v3: p(Electrode::V3) - wct,
            v4: p(Electrode::V4) - wct,
            v5: p(Electrode::V5) - wct,
            v6: p(Electrode::V6) - wct,
        }
    }

    /// The value of one lead (-aVR, the Cabrera display's, is minus aVR).
    pub fn get(&self, lead: Lead) -> f64 {
        match lead.index() {
            Some(i) => self.values()[i],
            None => -self.avr,
        }
    }

    /// All twelve in standard order ([`LEADS`]).
    pub fn values(&self) -> [f64; 12] {
        [
            self.i, self.ii, self.iii, self.avr, self.avl, self.avf, self.v1, self.v2, self.v3,
            self.v4, self.v5, self.v6,
        ]
    }
}

/// The Wilson central terminal, the mean of the three limb electrodes: the reference of the
/// precordial leads.
pub fn wilson_central_terminal(ra: f64, la: f64, ll: f64) -> f64 {
    (ra + la + ll) / 3.0
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Deterministic pseudo-random potentials (a 64-bit LCG), so the test needs no crate.
    fn potentials(seed: u64) -> [f64; ELECTRODES_PER_SET] {
        let mut s = seed;
        std::array::from_fn(|_| {
            s = s
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            ((s >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 4.0
        })
    }

    #[test]
    fn einthoven_and_goldberger_identities_hold_to_round_off() {
        for seed in 0..1000 {
            let p = potentials(seed);
            let l = TwelveLead::from_electrodes(&p, EcgScale::default());
            let mag = p.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
            // A few roundings of numbers no larger than 2 * mag each.
            let tol = 8.0 * f64::EPSILON * mag;
            assert!(
                (l.ii - (l.i + l.iii)).abs() <= tol,
                "II != I + III for seed {seed}"
            );
            assert!(
                (l.avr + l.avl + l.avf).abs() <= tol,
                "aVR + aVL + aVF != 0 for seed {seed}"
            );
        }
    }

    #[test]
    fn precordial_leads_use_wilson_terminal_and_rl_enters_no_lead() {
        let mut p = [0.0; ELECTRODES_PER_SET];
        p[Electrode::RA.index()] = 0.3;
        p[Electrode::LA.index()] = 0.6;
        p[Electrode::LL.index()] = 1.2;
        p[Electrode::V4.index()] = 2.0;
        let l = TwelveLead::from_electrodes(&p, EcgScale::default());
        assert!((l.v4 - (2.0 - 0.7)).abs() < 1e-15);
        assert!((l.v1 + 0.7).abs() < 1e-15);
        assert!((l.i - 0.3).abs() < 1e-15 && (l.ii - 0.9).abs() < 1e-15);
        p[Electrode::RL.index()] = 123.0;
        assert_eq!(TwelveLead::from_electrodes(&p, EcgScale::default()), l);
    }

    #[test]
    fn twelve_lead_serialises_with_names_in_standard_order_and_its_scale() {
        let p = potentials(7);
        let l = TwelveLead::from_electrodes(&p, EcgScale::PAPER);
        let json = serde_json::to_string(&l).expect("serialises");
        let names: Vec<_> = LEADS.iter().map(|lead| lead.name()).collect();
        let mut at = json.find("\"scale\"").expect("scale is recorded");
        for name in names {
            let key = format!("\"{name}\":");
            let found = json[at..].find(&key).map(|i| i + at);
            let Some(next) = found else {
                panic!("{name} missing or out of order in {json}")
            };
            at = next;
        }
        assert!(json.contains("\"kind\":\"empirical\"") && json.contains("0.0392"));
        let back: TwelveLead = serde_json::from_str(&json).expect("round trips");
        assert_eq!(back.scale, l.scale);
        // serde_json without `float_roundtrip` may be off by one ulp when parsing.
        for (a, b) in back.values().iter().zip(l.values()) {
            assert!((a - b).abs() <= 2.0 * f64::EPSILON * b.abs(), "{a} vs {b}");
        }
        for (i, lead) in LEADS.into_iter().enumerate() {
            assert_eq!(l.get(lead), l.values()[i]);
        }
        assert_eq!(l.get(Lead::MinusAVR), -l.avr);
    }

    #[test]
    fn scale_constants_are_right_and_bad_scales_are_refused() {
        // 1/(4 pi 0.2 S/m) = 0.397887 m/S.
        let k = EcgScale::default().coefficient().expect("default is valid");
        assert!((k - 0.397_887_357_729_738).abs() < 1e-12);
        assert_eq!(EcgScale::default().unit(), "mV");
        assert_eq!(EcgScale::PAPER.coefficient(), Ok(0.0392));
        assert!(EcgScale::PAPER.unit().contains("empirical"));
        for bad in [0.0, -0.2, f64::NAN, f64::INFINITY] {
            assert!(
                EcgScale::Physical {
                    sigma_b_s_per_m: bad
                }
                .coefficient()
                .is_err()
            );
            assert!(EcgScale::Empirical { factor: bad }.coefficient().is_err());
        }
    }
}
