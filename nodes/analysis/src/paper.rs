//! The paper's headline numbers (docs/science.md section 7; the paper's Results and Supplementary
//! Tables 3-5) set beside what this run obtained.

use cardiotwin_pipeline::Scenario;
use serde::Serialize;

use crate::analysis::{Analysis, Biomarker, Fraction, is_infarct, is_ischemia};
use crate::stats::MeanSd;

/// One headline number: the paper's value and this run's.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ComparisonRow {
    pub quantity: String,
    pub paper: String,
    pub this_run: String,
    /// Where the paper states it.
    pub source: &'static str,
}

fn ms(m: Option<MeanSd>) -> String {
    m.map_or("n/a".into(), |m| {
        format!("{:.1} ± {:.1} ms (n={})", m.mean, m.sd, m.n)
    })
}

fn mv(m: Option<MeanSd>) -> String {
    m.map_or("n/a".into(), |m| {
        format!("{:.3} ± {:.3} mV (n={})", m.mean, m.sd, m.n)
    })
}

fn pct(f: Option<&Fraction>) -> String {
    f.and_then(|f| {
        f.percent()
            .map(|p| format!("{p:.0}% ({}/{})", f.count, f.total))
    })
    .unwrap_or_else(|| "n/a".into())
}

fn sum(fs: impl Iterator<Item = Fraction>) -> Option<Fraction> {
    let mut total = Fraction { count: 0, total: 0 };
    for f in fs {
        total.count += f.count;
        total.total += f.total;
    }
    (total.total > 0).then_some(total)
}

/// Pools a biomarker of one lead over the scenarios `keep` selects, from the per-anatomy
/// means and SDs (a pooled mean and SD of the union).
fn pooled(
    a: &Analysis,
    keep: fn(Scenario) -> bool,
    sex: &str,
    lead: &str,
    b: Biomarker,
) -> Option<MeanSd> {
    let parts: Vec<MeanSd> = a
        .biomarkers
        .iter()
        .filter(|r| keep(r.scenario) && r.sex == sex && r.lead == lead)
        .filter_map(|r| match b {
            Biomarker::QrsDurationMs => r.qrs_duration_ms,
            Biomarker::TpteMs => r.tpte_ms,
            Biomarker::StMv => r.st_mv,
        })
        .collect();
    let n: usize = parts.iter().map(|p| p.n).sum();
    if n == 0 {
        return None;
    }
    let mean = parts.iter().map(|p| p.mean * p.n as f64).sum::<f64>() / n as f64;
    let ss: f64 = parts
        .iter()
        .map(|p| {
            (p.n.saturating_sub(1)) as f64 * p.sd * p.sd + p.n as f64 * (p.mean - mean).powi(2)
        })
        .sum();
    let sd = if n > 1 {
        (ss / (n - 1) as f64).sqrt()
    } else {
        0.0
    };
    Some(MeanSd { mean, sd, n })
}

fn share(a: &Analysis, sc: Scenario, b: Biomarker, factor: usize) -> String {
    a.regressions
        .iter()
        .find(|r| r.scenario == sc && r.biomarker == b)
        .and_then(|r| r.shares_percent.get(factor))
        .map_or("n/a".into(), |s| format!("{s:.0}%"))
}

fn geometry(a: &Analysis, sc: Scenario, lead: &str, angle: bool) -> String {
    let cell = |sex: &str| {
        a.geometry
            .iter()
            .find(|g| g.scenario == sc && g.sex == sex && g.lead == lead)
            .and_then(|g| {
                if angle {
                    g.angle_deg
                } else {
                    g.relative_distance
                }
            })
            .map_or("n/a".into(), |m| format!("{:.1} ± {:.1}", m.mean, m.sd))
    };
    format!("M {} / F {}", cell("M"), cell("F"))
}

/// Every headline number of the paper beside this run's value.
pub fn comparison(a: &Analysis) -> Vec<ComparisonRow> {
    let mut rows = qrs_rows(a);
    rows.extend(st_rows(a));
    rows.extend(diagnosis_rows(a));
    rows.extend(share_rows(a));
    rows.extend(geometry_rows(a));
    rows.extend(healthy_qrs_difference_row(a));
    rows
}

/// QRS duration, healthy and infarcted, and how often infarction prolongs it.
fn qrs_rows(a: &Analysis) -> Vec<ComparisonRow> {
    let lead_mean = |sc: Scenario, sex: &str| {
        a.lead_means
            .iter()
            .find(|r| r.scenario == sc && r.sex == sex)
            .and_then(|r| r.qrs_duration_ms)
    };
    let prolonged = |sex: &str| {
        sum(a
            .qrs_prolongation
            .iter()
            .filter(|r| is_infarct(r.scenario) && r.sex == sex)
            .map(|r| r.anatomies.clone()))
    };
    vec![
        ComparisonRow {
            quantity: "Healthy QRSd, mean over leads, female".into(),
            paper: "71.6 ± 6.8 ms".into(),
            this_run: ms(lead_mean(Scenario::Healthy, "F")),
            source: "Results; docs/science.md 7",
        },
        ComparisonRow {
            quantity: "Healthy QRSd, mean over leads, male".into(),
            paper: "79.7 ± 9.3 ms".into(),
            this_run: ms(lead_mean(Scenario::Healthy, "M")),
            source: "Results; docs/science.md 7",
        },
        ComparisonRow {
            quantity: "Infarct QRSd in V3, female (both locations)".into(),
            paper: "93.8 ± 12.3 ms".into(),
            this_run: ms(pooled(a, is_infarct, "F", "V3", Biomarker::QrsDurationMs)),
            source: "Results; docs/science.md 7",
        },
        ComparisonRow {
            quantity: "Infarct QRSd in V3, male (both locations)".into(),
            paper: "103.2 ± 11.1 ms".into(),
            this_run: ms(pooled(a, is_infarct, "M", "V3", Biomarker::QrsDurationMs)),
            source: "Results; docs/science.md 7",
        },
        ComparisonRow {
            quantity: "Infarcted anatomies with max QRSd > 100 ms, female".into(),
            paper: "20%".into(),
            this_run: pct(prolonged("F").as_ref()),
            source: "Results (Figure 4)",
        },
        ComparisonRow {
            quantity: "Infarcted anatomies with max QRSd > 100 ms, male".into(),
            paper: "55%".into(),
            this_run: pct(prolonged("M").as_ref()),
            source: "Results (Figure 4)",
        },
    ]
}

/// ST elevation in the leads facing each ischemic zone.
fn st_rows(a: &Analysis) -> Vec<ComparisonRow> {
    vec![
        ComparisonRow {
            quantity: "Inferolateral ischemia, ST in V6, female".into(),
            paper: "0.41 ± 0.15 mV".into(),
            this_run: mv(pooled(
                a,
                |s| s == Scenario::IschemiaInferolateral,
                "F",
                "V6",
                Biomarker::StMv,
            )),
            source: "Results (Figure 3)",
        },
        ComparisonRow {
            quantity: "Inferolateral ischemia, ST in V6, male".into(),
            paper: "0.49 ± 0.14 mV".into(),
            this_run: mv(pooled(
                a,
                |s| s == Scenario::IschemiaInferolateral,
                "M",
                "V6",
                Biomarker::StMv,
            )),
            source: "Results (Figure 3)",
        },
        ComparisonRow {
            quantity: "Anteroseptal ischemia, ST in V4, female".into(),
            paper: "0.185 mV".into(),
            this_run: mv(pooled(
                a,
                |s| s == Scenario::IschemiaAnteroseptal,
                "F",
                "V4",
                Biomarker::StMv,
            )),
            source: "docs/science.md 7",
        },
        ComparisonRow {
            quantity: "Anteroseptal ischemia, ST in V4, male".into(),
            paper: "0.332 mV".into(),
            this_run: mv(pooled(
                a,
                |s| s == Scenario::IschemiaAnteroseptal,
                "M",
                "V4",
                Biomarker::StMv,
            )),
            source: "docs/science.md 7",
        },
    ]
}

/// How the guideline's diagnosis fares: changed by position alone, and missed.
fn diagnosis_rows(a: &Analysis) -> Vec<ComparisonRow> {
    let changed = |sex: &str| {
        sum(a
            .stemi
            .iter()
            .filter(|r| is_ischemia(r.scenario) && r.sex == sex)
            .map(|r| r.changed_by_position.clone()))
    };
    let missed = sum(a
        .stemi
        .iter()
        .filter(|r| is_ischemia(r.scenario))
        .map(|r| Fraction {
            count: r.anatomies.total - r.anatomies.count,
            total: r.anatomies.total,
        }));
    vec![
        ComparisonRow {
            quantity: "Ischemic subjects whose STEMI diagnosis position alone changes, female"
                .into(),
            paper: "75%".into(),
            this_run: pct(changed("F").as_ref()),
            source: "Discussion (1)",
        },
        ComparisonRow {
            quantity: "Ischemic subjects whose STEMI diagnosis position alone changes, male".into(),
            paper: "65%".into(),
            this_run: pct(changed("M").as_ref()),
            source: "Discussion (1)",
        },
        ComparisonRow {
            quantity: "Ischemic anatomies the guideline misses".into(),
            paper: "58%".into(),
            this_run: pct(missed.as_ref()),
            source: "Discussion",
        },
    ]
}

/// The regressions: the shares of the sex differences and the collinearity of the factors.
fn share_rows(a: &Analysis) -> Vec<ComparisonRow> {
    let max_vif = a
        .regressions
        .iter()
        .flat_map(|r| r.vif.iter().copied())
        .filter(|v| v.is_finite())
        .reduce(f64::max);
    let qrs_size_shares: Vec<String> = a
        .regressions
        .iter()
        .filter(|r| r.biomarker == Biomarker::QrsDurationMs)
        .filter_map(|r| {
            Some(format!(
                "{} {:.0}%",
                r.scenario.name(),
                r.shares_percent.first()?
            ))
        })
        .collect();
    vec![
    ComparisonRow {
        quantity: "Share of the QRSd sex difference from cardiac size".into(),
        paper: "85-91%".into(),
        this_run: if qrs_size_shares.is_empty() { "n/a".into() } else { qrs_size_shares.join(", ") },
        source: "Results (Figure 4B)",
    },
    ComparisonRow {
        quantity: "Share of the ST sex difference from electrode-infarct distance, anteroseptal ischemia".into(),
        paper: "43%".into(),
        this_run: share(a, Scenario::IschemiaAnteroseptal, Biomarker::StMv, 1),
        source: "Results (Figure 6B)",
    },
    ComparisonRow {
        quantity: "Share of the ST sex difference from electrode-infarct distance, inferolateral ischemia".into(),
        paper: "68%".into(),
        this_run: share(a, Scenario::IschemiaInferolateral, Biomarker::StMv, 1),
        source: "Results (Figure 6B)",
    },
    ComparisonRow {
        quantity: "Share of the ST sex difference from the lead-axis angle, anteroseptal / inferolateral ischemia".into(),
        paper: "19% / 14%".into(),
        this_run: format!(
            "{} / {}",
            share(a, Scenario::IschemiaAnteroseptal, Biomarker::StMv, 2),
            share(a, Scenario::IschemiaInferolateral, Biomarker::StMv, 2)
        ),
        source: "Results (Figure 6B)",
    },
    ComparisonRow {
        quantity: "Largest VIF of the three factors".into(),
        paper: "1.4".into(),
        this_run: max_vif.map_or("n/a".into(), |v| format!("{v:.2}")),
        source: "Supplementary Table 3",
    },
    ]
}

/// Where the electrodes sit relative to the zones (Supplementary Tables 4 and 5).
fn geometry_rows(a: &Analysis) -> Vec<ComparisonRow> {
    vec![
        ComparisonRow {
            quantity: "V3 electrode to anteroseptal infarct, cardiac lengths".into(),
            paper: "M 1.5 ± 0.2 / F 1.7 ± 0.4".into(),
            this_run: geometry(a, Scenario::InfarctAnteroseptal, "V3", false),
            source: "Supplementary Table 4",
        },
        ComparisonRow {
            quantity: "V3 lead axis to anteroseptal infarct normal, degrees".into(),
            paper: "M 44.7 ± 14.2 / F 49.5 ± 12.1".into(),
            this_run: geometry(a, Scenario::InfarctAnteroseptal, "V3", true),
            source: "Supplementary Table 5",
        },
        ComparisonRow {
            quantity: "V6 electrode to inferolateral infarct, cardiac lengths".into(),
            paper: "M 2.1 ± 0.4 / F 2.2 ± 0.5".into(),
            this_run: geometry(a, Scenario::InfarctInferolateral, "V6", false),
            source: "Supplementary Table 4",
        },
    ]
}

/// How much shorter the female QRS is in V3, when both sexes were run healthy.
fn healthy_qrs_difference_row(a: &Analysis) -> Option<ComparisonRow> {
    let healthy = |s: Scenario| s == Scenario::Healthy;
    let f = pooled(a, healthy, "F", "V3", Biomarker::QrsDurationMs)?;
    let m = pooled(a, healthy, "M", "V3", Biomarker::QrsDurationMs)?;
    Some(ComparisonRow {
        quantity: "Healthy QRSd in V3, female shorter than male by".into(),
        paper: "up to 11 ± 3% (all stages)".into(),
        this_run: format!("{:.0}%", 100.0 * (m.mean - f.mean) / m.mean),
        source: "Results (Figure 4A)",
    })
}
