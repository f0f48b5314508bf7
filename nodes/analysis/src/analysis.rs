//! The paper's analysis (Methods, Statistical analysis; SM1.7, SM1.8) over a sweep's results:
//! every anatomy is one job's heart (subject x scenario) seen through one electrode placement.

use std::collections::{BTreeMap, BTreeSet};

use cardiotwin_clinical::{Guideline, Lead, Sex, contiguity_st, st_elevation_threshold_mv};
use cardiotwin_pipeline::Scenario;
use cardiotwin_pipeline::job::{JobResult, LeadResult, SetResult};
use serde::Serialize;

use crate::StudyError;
use crate::stats::{self, MeanSd, mean_sd, median, ols, vif};

/// The precordial leads the regressions pool (unipolar, close together: the paper's choice).
pub const PRECORDIAL: [&str; 6] = ["V1", "V2", "V3", "V4", "V5", "V6"];
/// The twelve leads in report order.
pub const LEADS: [&str; 12] = [
    "I", "II", "III", "aVR", "aVL", "aVF", "V1", "V2", "V3", "V4", "V5", "V6",
];
/// The paper's QRS prolongation cut-point, ms.
pub const QRS_PROLONGED_MS: f64 = 100.0;

/// The three biomarkers of the paper.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Biomarker {
    QrsDurationMs,
    TpteMs,
    StMv,
}

impl Biomarker {
    pub const ALL: [Biomarker; 3] = [Self::QrsDurationMs, Self::TpteMs, Self::StMv];

    pub fn label(self) -> &'static str {
        match self {
            Self::QrsDurationMs => "QRSd (ms)",
            Self::TpteMs => "TpTe (ms)",
            Self::StMv => "ST (mV)",
        }
    }

    pub fn key(self) -> &'static str {
        match self {
            Self::QrsDurationMs => "qrs_duration_ms",
            Self::TpteMs => "tpte_ms",
            Self::StMv => "st_mv",
        }
    }
}

/// The anatomical factors of the regressions, in the paper's order.
pub const FACTORS: [&str; 3] = ["myocardial_volume_ml", "relative_distance", "angle_deg"];

/// How simulated amplitudes become millivolts before thresholds apply (SM1.7).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Calibration {
    /// Amplitudes as the ECG node produced them.
    None,
    /// Scale every amplitude so the healthy baseline anatomies' peak-to-peak QRS amplitude
    /// (mean over anatomies and the twelve leads) equals a clinical reference, as SM1.7 did
    /// with the UK Biobank's healthy population.
    ClinicalQrsPeakToPeak { reference_mv: f64, source: String },
}

/// The factor the analysis applied to amplitudes, and how it was found.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AmplitudeScale {
    pub factor: f64,
    pub calibration: Calibration,
    /// Mean peak-to-peak QRS amplitude of the healthy baseline anatomies before scaling.
    pub simulated_qrs_pp_mv: Option<f64>,
}

/// One subject of the cohort.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SubjectRow {
    pub subject: String,
    pub subject_id: String,
    pub sex: String,
    pub age_years: f64,
    pub myocardial_volume_ml: f64,
}

/// Per scenario, sex and lead: each biomarker over every anatomy (subject x placement).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BiomarkerRow {
    pub scenario: Scenario,
    pub sex: String,
    pub lead: String,
    pub qrs_duration_ms: Option<MeanSd>,
    pub tpte_ms: Option<MeanSd>,
    pub st_mv: Option<MeanSd>,
}

/// Per scenario and sex: the mean over the twelve leads of each anatomy (the paper's
/// Figure 4A), then over the anatomies.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LeadMeanRow {
    pub scenario: Scenario,
    pub sex: String,
    pub qrs_duration_ms: Option<MeanSd>,
    pub tpte_ms: Option<MeanSd>,
    /// Every value, for the distribution plots.
    #[serde(skip)]
    pub qrs_values: Vec<f64>,
    #[serde(skip)]
    pub tpte_values: Vec<f64>,
}

/// A count out of a total.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Fraction {
    pub count: usize,
    pub total: usize,
}

impl Fraction {
    pub fn percent(&self) -> Option<f64> {
        (self.total > 0).then(|| 100.0 * self.count as f64 / self.total as f64)
    }
}

/// Per scenario and sex: anatomies whose longest QRS exceeds [`QRS_PROLONGED_MS`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ProlongationRow {
    pub scenario: Scenario,
    pub sex: String,
    pub anatomies: Fraction,
}

/// Per scenario and sex: the STEMI diagnosis under the guideline, on calibrated amplitudes.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StemiRow {
    pub scenario: Scenario,
    pub sex: String,
    /// Subjects diagnosed at their own (baseline) placement.
    pub at_baseline: Fraction,
    /// Anatomies (subject x placement) diagnosed.
    pub anatomies: Fraction,
    /// Subjects whose diagnosis differs between placements: position alone changes it.
    pub changed_by_position: Fraction,
}

/// Per zone scenario, sex and precordial lead: the electrode's place relative to the zone
/// (the paper's Supplementary Tables 4 and 5).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GeometryRow {
    pub scenario: Scenario,
    pub sex: String,
    pub lead: String,
    pub relative_distance: Option<MeanSd>,
    pub angle_deg: Option<MeanSd>,
}

/// A biomarker regressed on the three factors, pooled over V1-V6 and every anatomy of one
/// zone scenario, and each factor's share of the sex difference.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RegressionRow {
    pub scenario: Scenario,
    pub biomarker: Biomarker,
    pub n: usize,
    pub intercept: f64,
    /// Per factor, in [`FACTORS`] order.
    pub coefficients: Vec<f64>,
    pub vif: Vec<f64>,
    pub r_squared: f64,
    /// Female mean minus male mean of the biomarker over the same rows.
    pub sex_difference: f64,
    /// Female minus male mean of each factor.
    pub factor_differences: Vec<f64>,
    /// Coefficient x factor difference: the part of the sex difference each factor explains.
    pub contributions: Vec<f64>,
    /// Contribution over the sex difference, %.
    pub shares_percent: Vec<f64>,
}

/// The effect of moving the heart along one axis of the transforms on one lead's biomarker:
/// per subject the slope over that axis's placements (baseline included), the median over
/// subjects, times the axis's full range (SM1.8, the heatmaps of SM2.3).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TransformEffect {
    pub scenario: Scenario,
    pub biomarker: Biomarker,
    pub axis: String,
    pub lead: String,
    pub effect: f64,
    pub range: f64,
}

/// One row of the anatomy-aware threshold evaluation.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ThresholdRow {
    pub group: String,
    pub sex: String,
    pub anatomies: usize,
    pub guideline_positive: usize,
    pub adjusted_positive: usize,
    /// Positive under the adjusted thresholds, negative under the guideline.
    pub recovered: usize,
    /// Positive under the guideline, negative under the adjusted thresholds.
    pub lost: usize,
}

/// Per-lead ST cut-points scaled by each anatomy's expected ischemic ST (heart size and the
/// electrode's distance from the heart's centre), fitted leave-one-subject-out.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ThresholdStudy {
    pub method: String,
    /// Bounds on the scale applied to the guideline's cut-point.
    pub min_ratio: f64,
    pub max_ratio: f64,
    pub rows: Vec<ThresholdRow>,
    /// Mean adjusted cut-point per sex and precordial lead, mV.
    pub mean_thresholds_mv: Vec<(String, String, f64)>,
}

/// Everything the report shows.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Analysis {
    pub jobs: usize,
    /// Distinct (subject, placement) pairs with results.
    pub anatomies: usize,
    /// (subject, placement, why) left out by the workers: an electrode in the tissue.
    pub excluded_placements: Vec<(String, String, String)>,
    pub placements: usize,
    pub guideline: Guideline,
    pub amplitude: AmplitudeScale,
    pub cohort: Vec<SubjectRow>,
    pub biomarkers: Vec<BiomarkerRow>,
    pub lead_means: Vec<LeadMeanRow>,
    pub qrs_prolongation: Vec<ProlongationRow>,
    pub stemi: Vec<StemiRow>,
    pub geometry: Vec<GeometryRow>,
    pub regressions: Vec<RegressionRow>,
    pub regression_notes: Vec<String>,
    pub transforms: Vec<TransformEffect>,
    pub thresholds: ThresholdStudy,
}

fn sex_of(r: &JobResult) -> Result<Sex, StudyError> {
    r.sex.parse().map_err(|_| StudyError::Input {
        what: format!("job {} sex", r.job_id),
        reason: format!("{:?}: expected F or M", r.sex),
    })
}

fn lead<'a>(s: &'a SetResult, name: &str) -> Option<&'a LeadResult> {
    s.leads.iter().find(|l| l.lead == name)
}

/// The value of one biomarker in one lead, amplitudes scaled by `factor`.
fn value(l: &LeadResult, b: Biomarker, factor: f64) -> Option<f64> {
    match b {
        Biomarker::QrsDurationMs => l.qrs_duration_ms,
        Biomarker::TpteMs => l.tpte_ms,
        Biomarker::StMv => l.st_mv.map(|v| v * factor),
    }
}

/// Peak-to-peak amplitude of a trace's QRS (onset to offset, counted from the trace's first
/// sample), mV.
fn qrs_peak_to_peak(trace: &[f32], rate_hz: f64, l: &LeadResult) -> Option<f64> {
    let (on, off) = (l.qrs_onset_ms?, l.qrs_offset_ms?);
    let idx = |t: f64| (t * rate_hz / 1000.0).round().max(0.0) as usize;
    let w = trace.get(idx(on)..=idx(off).min(trace.len().checked_sub(1)?))?;
    let (lo, hi) = w
        .iter()
        .fold((f32::MAX, f32::MIN), |(lo, hi), v| (lo.min(*v), hi.max(*v)));
    (hi >= lo).then(|| f64::from(hi - lo))
}

/// The amplitude factor for `calibration` from the healthy baseline traces.
fn amplitude_scale(
    results: &[JobResult],
    calibration: &Calibration,
) -> Result<AmplitudeScale, StudyError> {
    let pp: Vec<f64> = results
        .iter()
        .filter(|r| r.scenario == Scenario::Healthy)
        .filter_map(|r| Some((r, r.baseline_ecg.as_ref()?, r.sets.first()?)))
        .flat_map(|(_, ecg, set)| {
            ecg.leads_mv.iter().filter_map(move |(name, trace)| {
                qrs_peak_to_peak(trace, ecg.sample_rate_hz, lead(set, name)?)
            })
        })
        .collect();
    let simulated = stats::mean_sd(pp).map(|m| m.mean);
    let factor = match calibration {
        Calibration::None => 1.0,
        Calibration::ClinicalQrsPeakToPeak { reference_mv, .. } => match simulated {
            Some(s) if s > 0.0 => reference_mv / s,
            _ => {
                return Err(StudyError::Input {
                    what: "calibration".into(),
                    reason: "clinical_qrs_pp_mv needs healthy jobs with baseline ECG traces and a delineated QRS; the sweep has none".into(),
                });
            }
        },
    };
    Ok(AmplitudeScale {
        factor,
        calibration: calibration.clone(),
        simulated_qrs_pp_mv: simulated,
    })
}

/// Splits a transform's set name (`tx-30mm`, `spin+5deg`) into its axis and value.
pub fn placement(set_name: &str) -> Option<(&str, f64)> {
    let at = set_name.find(['+', '-'])?;
    let (axis, rest) = set_name.split_at(at);
    let number = rest.trim_end_matches(|c: char| c.is_ascii_alphabetic());
    Some((axis, number.parse().ok()?))
}

fn sexes() -> [&'static str; 2] {
    ["F", "M"]
}

/// Runs the whole analysis.
pub fn analyse(
    results: &[JobResult],
    calibration: &Calibration,
    guideline: Guideline,
) -> Result<Analysis, StudyError> {
    if results.is_empty() {
        return Err(StudyError::Input {
            what: "results".into(),
            reason: "no finished job to analyse".into(),
        });
    }
    for r in results {
        sex_of(r)?;
    }
    let amplitude = amplitude_scale(results, calibration)?;
    let f = amplitude.factor;
    let scenarios: BTreeSet<Scenario> = results.iter().map(|r| r.scenario).collect();
    let cohort = cohort_rows(results);
    let (biomarkers, lead_means, qrs_prolongation) = biomarker_rows(results, &scenarios, f);
    let stemi = stemi_rows(results, &scenarios, f, guideline);
    let zone_scenarios: Vec<Scenario> = scenarios
        .iter()
        .copied()
        .filter(|s| *s != Scenario::Healthy)
        .collect();
    let geometry = geometry_rows(results, &zone_scenarios);
    let (regressions, regression_notes) = regression_rows(results, &zone_scenarios, f);
    let transforms = transform_effects(results, &scenarios, f);
    let thresholds = anatomy_aware_thresholds(results, f, guideline)?;
    let placements = results.iter().map(|r| r.sets.len()).max().unwrap_or(0);
    let anatomies = results
        .iter()
        .flat_map(|r| r.sets.iter().map(move |s| (r.subject.as_str(), s.set_id)))
        .collect::<BTreeSet<_>>()
        .len();
    let excluded_placements = results
        .iter()
        .flat_map(|r| {
            r.excluded_sets
                .iter()
                .map(move |e| (r.subject.clone(), e.set_name.clone(), e.reason.clone()))
        })
        .collect::<BTreeSet<_>>()
        .into_iter()
        .collect();
    Ok(Analysis {
        jobs: results.len(),
        anatomies,
        excluded_placements,
        placements,
        guideline,
        amplitude,
        cohort: cohort.into_values().collect(),
        biomarkers,
        lead_means,
        qrs_prolongation,
        stemi,
        geometry,
        regressions,
        regression_notes,
        transforms,
        thresholds,
    })
}

/// The jobs of one scenario and sex.
fn jobs_of<'a>(
    results: &'a [JobResult],
    sc: Scenario,
    sex: &'a str,
) -> impl Iterator<Item = &'a JobResult> + 'a {
    results
        .iter()
        .filter(move |r| r.scenario == sc && r.sex == sex)
}

/// One row per subject, in subject order.
fn cohort_rows(results: &[JobResult]) -> BTreeMap<String, SubjectRow> {
    let mut cohort: BTreeMap<String, SubjectRow> = BTreeMap::new();
    for r in results {
        cohort
            .entry(r.subject.clone())
            .or_insert_with(|| SubjectRow {
                subject: r.subject.clone(),
                subject_id: r.subject_id.clone(),
                sex: r.sex.clone(),
                age_years: r.age_years,
                myocardial_volume_ml: r.myocardial_volume_ml,
            });
    }

    cohort
}

/// Biomarkers per lead, each anatomy's mean over the leads, and QRS prolongation, per
/// scenario and sex (amplitudes scaled by `f`).
fn biomarker_rows(
    results: &[JobResult],
    scenarios: &BTreeSet<Scenario>,
    f: f64,
) -> (Vec<BiomarkerRow>, Vec<LeadMeanRow>, Vec<ProlongationRow>) {
    let by = |sc, sex| jobs_of(results, sc, sex);
    let mut biomarkers = Vec::new();
    let mut lead_means = Vec::new();
    let mut qrs_prolongation = Vec::new();
    for &sc in scenarios {
        for sex in sexes() {
            if by(sc, sex).next().is_none() {
                continue;
            }
            for name in LEADS {
                let ls: Vec<&LeadResult> = by(sc, sex)
                    .flat_map(|r| r.sets.iter())
                    .filter_map(|s| lead(s, name))
                    .collect();
                let of = |b| mean_sd(ls.iter().filter_map(|l| value(l, b, f)));
                biomarkers.push(BiomarkerRow {
                    scenario: sc,
                    sex: sex.into(),
                    lead: name.into(),
                    qrs_duration_ms: of(Biomarker::QrsDurationMs),
                    tpte_ms: of(Biomarker::TpteMs),
                    st_mv: of(Biomarker::StMv),
                });
            }
            let per_anatomy = |b| -> Vec<f64> {
                by(sc, sex)
                    .flat_map(|r| r.sets.iter())
                    .filter_map(|s| stats::mean_sd(s.leads.iter().filter_map(|l| value(l, b, f))))
                    .map(|m| m.mean)
                    .collect()
            };
            let qrs_values = per_anatomy(Biomarker::QrsDurationMs);
            let tpte_values = per_anatomy(Biomarker::TpteMs);
            lead_means.push(LeadMeanRow {
                scenario: sc,
                sex: sex.into(),
                qrs_duration_ms: mean_sd(qrs_values.iter().copied()),
                tpte_ms: mean_sd(tpte_values.iter().copied()),
                qrs_values,
                tpte_values,
            });
            let sets: Vec<&SetResult> = by(sc, sex).flat_map(|r| r.sets.iter()).collect();
            qrs_prolongation.push(ProlongationRow {
                scenario: sc,
                sex: sex.into(),
                anatomies: Fraction {
                    count: sets
                        .iter()
                        .filter(|s| s.max_qrs_duration_ms.is_some_and(|q| q > QRS_PROLONGED_MS))
                        .count(),
                    total: sets.len(),
                },
            });
        }
    }

    (biomarkers, lead_means, qrs_prolongation)
}

/// The guideline's diagnosis on calibrated amplitudes: at baseline, over every placement, and
/// whether heart position alone changes it, per scenario and sex.
fn stemi_rows(
    results: &[JobResult],
    scenarios: &BTreeSet<Scenario>,
    f: f64,
    guideline: Guideline,
) -> Vec<StemiRow> {
    let by = |sc, sex| jobs_of(results, sc, sex);
    // The guideline on calibrated amplitudes, for every anatomy.
    let guideline_stemi = |r: &JobResult, s: &SetResult| -> bool {
        let sex = sex_of(r).unwrap_or(Sex::Female);
        let st = set_st(s, f);
        let thresholds: BTreeMap<Lead, f64> = st
            .keys()
            .map(|l| {
                (
                    *l,
                    st_elevation_threshold_mv(*l, sex, r.age_years, guideline),
                )
            })
            .collect();
        !cardiotwin_clinical::elevated_pairs(&st, &thresholds).is_empty()
    };
    let mut stemi = Vec::new();
    for &sc in scenarios {
        for sex in sexes() {
            let jobs: Vec<&JobResult> = by(sc, sex).collect();
            if jobs.is_empty() {
                continue;
            }
            let outcomes: Vec<Vec<bool>> = jobs
                .iter()
                .map(|r| r.sets.iter().map(|s| guideline_stemi(r, s)).collect())
                .collect();
            stemi.push(StemiRow {
                scenario: sc,
                sex: sex.into(),
                at_baseline: Fraction {
                    count: outcomes.iter().filter(|o| o.first() == Some(&true)).count(),
                    total: outcomes.len(),
                },
                anatomies: Fraction {
                    count: outcomes.iter().flatten().filter(|d| **d).count(),
                    total: outcomes.iter().map(Vec::len).sum(),
                },
                changed_by_position: Fraction {
                    count: outcomes
                        .iter()
                        .filter(|o| o.iter().any(|d| *d) && o.iter().any(|d| !*d))
                        .count(),
                    total: outcomes.len(),
                },
            });
        }
    }

    stemi
}

/// Electrode-to-zone distance and lead-axis angle per precordial lead, scenario and sex.
fn geometry_rows(results: &[JobResult], zone_scenarios: &[Scenario]) -> Vec<GeometryRow> {
    let by = |sc, sex| jobs_of(results, sc, sex);
    let mut geometry = Vec::new();
    for &sc in zone_scenarios {
        for sex in sexes() {
            for name in PRECORDIAL {
                let ls: Vec<&LeadResult> = by(sc, sex)
                    .flat_map(|r| r.sets.iter())
                    .filter_map(|s| lead(s, name))
                    .collect();
                if ls.is_empty() {
                    continue;
                }
                geometry.push(GeometryRow {
                    scenario: sc,
                    sex: sex.into(),
                    lead: name.into(),
                    relative_distance: mean_sd(ls.iter().filter_map(|l| l.zone_relative_distance)),
                    angle_deg: mean_sd(ls.iter().filter_map(|l| l.zone_angle_deg)),
                });
            }
        }
    }

    geometry
}

/// Linear models of each biomarker on volume, relative distance and angle, pooled over
/// V1-V6 of every anatomy of each zone scenario, with each factor's share of the sex difference;
/// and a note for each model that could not be fitted.
fn regression_rows(
    results: &[JobResult],
    zone_scenarios: &[Scenario],
    f: f64,
) -> (Vec<RegressionRow>, Vec<String>) {
    let mut regressions = Vec::new();
    let mut regression_notes = Vec::new();
    for &sc in zone_scenarios {
        for b in Biomarker::ALL {
            let mut x = Vec::new();
            let mut y = Vec::new();
            let mut female = Vec::new();
            for r in results.iter().filter(|r| r.scenario == sc) {
                for s in &r.sets {
                    for name in PRECORDIAL {
                        let Some(l) = lead(s, name) else { continue };
                        let (Some(v), Some(d), Some(a)) =
                            (value(l, b, f), l.zone_relative_distance, l.zone_angle_deg)
                        else {
                            continue;
                        };
                        x.push(vec![r.myocardial_volume_ml, d, a]);
                        y.push(v);
                        female.push(r.sex == "F");
                    }
                }
            }
            let fit = match ols(&x, &y) {
                Ok(fit) => fit,
                Err(e) => {
                    regression_notes.push(format!("{} {}: {e}", sc.name(), b.key()));
                    continue;
                }
            };
            let group_mean = |want_f: bool, col: &dyn Fn(usize) -> f64| {
                stats::mean_sd((0..y.len()).filter(|&i| female[i] == want_f).map(col))
                    .map(|m| m.mean)
            };
            let diff = |col: &dyn Fn(usize) -> f64| match (
                group_mean(true, col),
                group_mean(false, col),
            ) {
                (Some(a), Some(b)) => a - b,
                _ => f64::NAN,
            };
            let sex_difference = diff(&|i| y[i]);
            let factor_differences: Vec<f64> =
                (0..FACTORS.len()).map(|j| diff(&|i| x[i][j])).collect();
            let contributions: Vec<f64> = fit
                .coefficients
                .iter()
                .zip(&factor_differences)
                .map(|(c, d)| c * d)
                .collect();
            let shares_percent = contributions
                .iter()
                .map(|c| 100.0 * c / sex_difference)
                .collect();
            regressions.push(RegressionRow {
                scenario: sc,
                biomarker: b,
                n: fit.n,
                intercept: fit.intercept,
                coefficients: fit.coefficients.clone(),
                vif: vif(&x),
                r_squared: fit.r_squared,
                sex_difference,
                factor_differences,
                contributions,
                shares_percent,
            });
        }
    }

    (regressions, regression_notes)
}

/// A set's ST per lead in the contiguity vocabulary, amplitudes scaled by `factor`.
fn set_st(s: &SetResult, factor: f64) -> BTreeMap<Lead, f64> {
    contiguity_st(
        s.leads
            .iter()
            .filter_map(|l| Some((l.lead.parse::<Lead>().ok()?, l.st_mv? * factor))),
    )
}

fn transform_effects(
    results: &[JobResult],
    scenarios: &BTreeSet<Scenario>,
    factor: f64,
) -> Vec<TransformEffect> {
    let axes: BTreeSet<String> = results
        .iter()
        .flat_map(|r| r.sets.iter())
        .filter_map(|s| placement(&s.set_name).map(|(a, _)| a.to_string()))
        .collect();
    let mut out = Vec::new();
    for &sc in scenarios {
        for b in Biomarker::ALL {
            for axis in &axes {
                for name in LEADS {
                    let mut slopes = Vec::new();
                    let mut range = 0.0_f64;
                    for r in results.iter().filter(|r| r.scenario == sc) {
                        let pts: Vec<(f64, f64)> = r
                            .sets
                            .iter()
                            .filter_map(|s| {
                                let at = if s.set_name == "baseline" {
                                    0.0
                                } else {
                                    match placement(&s.set_name) {
                                        Some((a, v)) if a == axis => v,
                                        _ => return None,
                                    }
                                };
                                Some((at, value(lead(s, name)?, b, factor)?))
                            })
                            .collect();
                        if pts.len() < 2 {
                            continue;
                        }
                        let (lo, hi) = pts.iter().fold((f64::MAX, f64::MIN), |(lo, hi), p| {
                            (lo.min(p.0), hi.max(p.0))
                        });
                        range = range.max(hi - lo);
                        let x: Vec<Vec<f64>> = pts.iter().map(|p| vec![p.0]).collect();
                        let y: Vec<f64> = pts.iter().map(|p| p.1).collect();
                        if let Ok(fit) = ols(&x, &y) {
                            slopes.push(fit.coefficients[0]);
                        }
                    }
                    if let Some(m) = median(slopes) {
                        out.push(TransformEffect {
                            scenario: sc,
                            biomarker: b,
                            axis: axis.clone(),
                            lead: name.into(),
                            effect: m * range,
                            range,
                        });
                    }
                }
            }
        }
    }
    out
}

const MIN_RATIO: f64 = 0.5;
const MAX_RATIO: f64 = 2.0;

/// Acute ischemia, either location (the scenario's solver stage).
pub(crate) fn is_ischemia(s: Scenario) -> bool {
    s.stage() == "ischemia"
}

/// Chronic infarct, either location.
pub(crate) fn is_infarct(s: Scenario) -> bool {
    s.stage() == "infarct"
}

/// Fits, per precordial lead, the ischemic ST on what a clinician could know of an anatomy
/// (myocardial volume; the exploring electrode's distance from the heart's centre), without
/// `held_out`; falls back to the distance alone when the training subjects' volumes cannot
/// be told apart from it.
fn fit_expected_st(
    results: &[JobResult],
    held_out: &str,
    factor: f64,
) -> BTreeMap<&'static str, (stats::LinearFit, bool, f64)> {
    let mut fits = BTreeMap::new();
    for name in PRECORDIAL {
        let mut x_full = Vec::new();
        let mut y = Vec::new();
        for r in results
            .iter()
            .filter(|r| is_ischemia(r.scenario) && r.subject != held_out)
        {
            for s in &r.sets {
                let Some(l) = lead(s, name) else { continue };
                let (Some(st), Some(d)) = (l.st_mv, l.centre_relative_distance) else {
                    continue;
                };
                x_full.push(vec![r.myocardial_volume_ml, d]);
                y.push(st * factor);
            }
        }
        let reference = stats::mean_sd(y.iter().copied()).map_or(0.0, |m| m.mean);
        if let Ok(fit) = ols(&x_full, &y) {
            fits.insert(name, (fit, true, reference));
        } else {
            let x: Vec<Vec<f64>> = x_full.iter().map(|r| vec![r[1]]).collect();
            if let Ok(fit) = ols(&x, &y) {
                fits.insert(name, (fit, false, reference));
            }
        }
    }
    fits
}

fn anatomy_aware_thresholds(
    results: &[JobResult],
    factor: f64,
    guideline: Guideline,
) -> Result<ThresholdStudy, StudyError> {
    let subjects: BTreeSet<&str> = results.iter().map(|r| r.subject.as_str()).collect();
    // (group, sex) -> counts
    let mut rows: BTreeMap<(String, String), ThresholdRow> = BTreeMap::new();
    let mut sums: BTreeMap<(String, String), (f64, usize)> = BTreeMap::new();
    for subject in &subjects {
        let fits = fit_expected_st(results, subject, factor);
        for r in results.iter().filter(|r| r.subject == *subject) {
            let group = match r.scenario {
                Scenario::Healthy => "healthy",
                s if is_ischemia(s) => "ischemia",
                _ => continue,
            };
            let sex = sex_of(r)?;
            for s in &r.sets {
                let st = set_st(s, factor);
                let base: BTreeMap<Lead, f64> = st
                    .keys()
                    .map(|l| {
                        (
                            *l,
                            st_elevation_threshold_mv(*l, sex, r.age_years, guideline),
                        )
                    })
                    .collect();
                let mut adjusted = base.clone();
                for name in PRECORDIAL {
                    let (Ok(lead_id), Some(l)) = (name.parse::<Lead>(), lead(s, name)) else {
                        continue;
                    };
                    let (Some((fit, with_volume, reference)), Some(d)) =
                        (fits.get(name), l.centre_relative_distance)
                    else {
                        continue;
                    };
                    let x = if *with_volume {
                        vec![r.myocardial_volume_ml, d]
                    } else {
                        vec![d]
                    };
                    let expected = fit.predict(&x);
                    let ratio = if *reference > 0.0 && expected.is_finite() {
                        (expected / reference).clamp(MIN_RATIO, MAX_RATIO)
                    } else {
                        1.0
                    };
                    if let Some(t) = adjusted.get_mut(&lead_id) {
                        *t *= ratio;
                        let e = sums
                            .entry((r.sex.clone(), name.to_string()))
                            .or_insert((0.0, 0));
                        e.0 += *t;
                        e.1 += 1;
                    }
                }
                let by_guideline = !cardiotwin_clinical::elevated_pairs(&st, &base).is_empty();
                let by_adjusted = !cardiotwin_clinical::elevated_pairs(&st, &adjusted).is_empty();
                let row = rows
                    .entry((group.to_string(), r.sex.clone()))
                    .or_insert_with(|| ThresholdRow {
                        group: group.into(),
                        sex: r.sex.clone(),
                        anatomies: 0,
                        guideline_positive: 0,
                        adjusted_positive: 0,
                        recovered: 0,
                        lost: 0,
                    });
                row.anatomies += 1;
                row.guideline_positive += usize::from(by_guideline);
                row.adjusted_positive += usize::from(by_adjusted);
                row.recovered += usize::from(by_adjusted && !by_guideline);
                row.lost += usize::from(by_guideline && !by_adjusted);
            }
        }
    }
    Ok(ThresholdStudy {
        method: "per precordial lead, the guideline cut-point times the anatomy's expected ischemic ST over the cohort's mean (a linear model of ST in ischemia on myocardial volume and the electrode's distance from the heart's centre in cardiac lengths), bounded to [0.5, 2]; fitted leaving the anatomy's own subject out; limb leads keep the guideline".into(),
        min_ratio: MIN_RATIO,
        max_ratio: MAX_RATIO,
        rows: rows.into_values().collect(),
        mean_thresholds_mv: sums
            .into_iter()
            .map(|((sex, lead), (sum, n))| (sex, lead, sum / n as f64))
            .collect(),
    })
}
