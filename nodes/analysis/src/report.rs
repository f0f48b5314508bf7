//! The report a person reads: one self-contained HTML file (inline SVG, no script, no
//! network) and every table as CSV beside it.

use std::fmt::Write;
use std::path::{Path, PathBuf};

use cardiotwin_pipeline::Scenario;
use cardiotwin_pipeline::job::JobResult;

use crate::StudyError;
use crate::analysis::{Analysis, Biomarker, FACTORS, Fraction, LEADS};
use crate::paper::{ComparisonRow, comparison};
use crate::stats::MeanSd;
use crate::svg::{self, BarSeries, FEMALE, MALE, Trace, escape};

/// The sections of the report, in order: (anchor, heading).
pub const SECTIONS: [(&str, &str); 12] = [
    ("settings", "Run settings"),
    ("headline", "The paper's headline numbers beside this run"),
    ("cohort", "Cohort"),
    ("biomarkers", "Biomarkers by lead, sex and scenario"),
    ("distributions", "Distributions by sex"),
    ("prolongation", "QRS prolongation"),
    ("stemi", "ST-elevation diagnosis and heart position"),
    ("geometry", "Electrodes relative to the zone"),
    ("regressions", "What explains the sex differences"),
    (
        "transforms",
        "Effect of each heart translation and rotation",
    ),
    ("traces", "Example ECGs"),
    (
        "thresholds",
        "Beyond the paper: anatomy-aware ST thresholds",
    ),
];

/// What the report says about how the run was made.
#[derive(Debug, Clone, Default)]
pub struct RunSettings {
    pub study_name: String,
    pub study_file: String,
    /// The study file's text, shown verbatim.
    pub study_text: String,
    pub cardiotwin_version: String,
    /// Free lines (machine, command, wall time).
    pub notes: Vec<String>,
}

/// The files a report wrote.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ReportFiles {
    pub html: PathBuf,
    pub tables: Vec<PathBuf>,
    pub json: PathBuf,
}

fn ms(m: Option<MeanSd>) -> String {
    m.map_or(String::new(), |m| format!("{:.1} ± {:.1}", m.mean, m.sd))
}

fn mv(m: Option<MeanSd>) -> String {
    m.map_or(String::new(), |m| format!("{:.3} ± {:.3}", m.mean, m.sd))
}

fn frac(f: &Fraction) -> String {
    f.percent().map_or("n/a".into(), |p| {
        format!("{p:.0}% ({}/{})", f.count, f.total)
    })
}

fn num(v: f64) -> String {
    if !v.is_finite() {
        return "n/a".into();
    }
    let a = v.abs();
    if a >= 100.0 {
        format!("{v:.1}")
    } else if a >= 0.01 {
        format!("{v:.3}")
    } else {
        format!("{v:.2e}")
    }
}

fn table(out: &mut String, header: &[&str], rows: &[Vec<String>]) {
    out.push_str("<table><tr>");
    for h in header {
        let _ = write!(out, "<th>{}</th>", escape(h));
    }
    out.push_str("</tr>");
    for r in rows {
        out.push_str("<tr>");
        for c in r {
            let _ = write!(out, "<td>{}</td>", escape(c));
        }
        out.push_str("</tr>");
    }
    out.push_str("</table>");
}

fn csv_cell(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

fn csv(header: &[&str], rows: &[Vec<String>]) -> String {
    let mut out = header.join(",");
    out.push('\n');
    for r in rows {
        let cells: Vec<String> = r.iter().map(|c| csv_cell(c)).collect();
        out.push_str(&cells.join(","));
        out.push('\n');
    }
    out
}

fn sex_colour(sex: &str) -> &'static str {
    if sex == "F" { FEMALE } else { MALE }
}

/// A table: its column names and its rows.
type Table = (Vec<&'static str>, Vec<Vec<String>>);

/// Rows of the tables, shared by the HTML and the CSV files.
struct Tables {
    biomarkers: Table,
    stemi: Table,
    prolongation: Table,
    geometry: Table,
    regressions: Table,
    transforms: Table,
    thresholds: Table,
    comparison: Table,
    cohort: Table,
}

fn tables(a: &Analysis, cmp: &[ComparisonRow]) -> Tables {
    Tables {
        biomarkers: biomarker_table(a),
        stemi: stemi_table(a),
        prolongation: prolongation_table(a),
        geometry: geometry_table(a),
        regressions: regression_table(a),
        transforms: transform_table(a),
        thresholds: threshold_table(a),
        comparison: comparison_table(cmp),
        cohort: cohort_table(a),
    }
}

/// Mean, SD and count, or three empty cells.
fn stat(m: Option<MeanSd>) -> Vec<String> {
    m.map_or(vec![String::new(); 3], |m| {
        vec![format!("{}", m.mean), format!("{}", m.sd), m.n.to_string()]
    })
}

/// Count and total.
fn fraction_cells(f: &Fraction) -> Vec<String> {
    vec![f.count.to_string(), f.total.to_string()]
}

/// The column names of a [`stat`] triple.
fn stat_columns(p: &'static str) -> [&'static str; 3] {
    match p {
        "qrs" => ["qrs_duration_ms_mean", "qrs_duration_ms_sd", "qrs_n"],
        "tpte" => ["tpte_ms_mean", "tpte_ms_sd", "tpte_n"],
        "st" => ["st_mv_mean", "st_mv_sd", "st_n"],
        "dist" => [
            "relative_distance_mean",
            "relative_distance_sd",
            "relative_distance_n",
        ],
        _ => ["angle_deg_mean", "angle_deg_sd", "angle_n"],
    }
}

fn biomarker_table(a: &Analysis) -> Table {
    let rows = a
        .biomarkers
        .iter()
        .map(|r| {
            let mut row = vec![r.scenario.name().to_string(), r.sex.clone(), r.lead.clone()];
            row.extend(stat(r.qrs_duration_ms));
            row.extend(stat(r.tpte_ms));
            row.extend(stat(r.st_mv));
            row
        })
        .collect();
    let mut columns = vec!["scenario", "sex", "lead"];
    for p in ["qrs", "tpte", "st"] {
        columns.extend(stat_columns(p));
    }
    (columns, rows)
}

fn stemi_table(a: &Analysis) -> Table {
    let rows = a
        .stemi
        .iter()
        .map(|r| {
            let mut row = vec![r.scenario.name().to_string(), r.sex.clone()];
            row.extend(fraction_cells(&r.at_baseline));
            row.extend(fraction_cells(&r.anatomies));
            row.extend(fraction_cells(&r.changed_by_position));
            row
        })
        .collect();
    (
        vec![
            "scenario",
            "sex",
            "stemi_at_baseline",
            "subjects",
            "stemi_anatomies",
            "anatomies",
            "changed_by_position",
            "subjects",
        ],
        rows,
    )
}

fn prolongation_table(a: &Analysis) -> Table {
    let rows = a
        .qrs_prolongation
        .iter()
        .map(|r| {
            let mut row = vec![r.scenario.name().to_string(), r.sex.clone()];
            row.extend(fraction_cells(&r.anatomies));
            row
        })
        .collect();
    (
        vec!["scenario", "sex", "max_qrs_over_100ms", "anatomies"],
        rows,
    )
}

fn geometry_table(a: &Analysis) -> Table {
    let rows = a
        .geometry
        .iter()
        .map(|r| {
            let mut row = vec![r.scenario.name().to_string(), r.sex.clone(), r.lead.clone()];
            row.extend(stat(r.relative_distance));
            row.extend(stat(r.angle_deg));
            row
        })
        .collect();
    let mut columns = vec!["scenario", "sex", "lead"];
    for p in ["dist", "angle"] {
        columns.extend(stat_columns(p));
    }
    (columns, rows)
}

fn regression_table(a: &Analysis) -> Table {
    let rows = a
        .regressions
        .iter()
        .flat_map(|r| {
            FACTORS.iter().enumerate().map(move |(j, f)| {
                vec![
                    r.scenario.name().to_string(),
                    r.biomarker.key().to_string(),
                    f.to_string(),
                    format!("{}", r.coefficients[j]),
                    format!("{}", r.vif[j]),
                    format!("{}", r.factor_differences[j]),
                    format!("{}", r.contributions[j]),
                    format!("{}", r.shares_percent[j]),
                    format!("{}", r.sex_difference),
                    format!("{}", r.r_squared),
                    r.n.to_string(),
                ]
            })
        })
        .collect();
    (
        vec![
            "scenario",
            "biomarker",
            "factor",
            "coefficient",
            "vif",
            "female_minus_male_factor",
            "contribution",
            "share_percent",
            "female_minus_male_biomarker",
            "r_squared",
            "n",
        ],
        rows,
    )
}

fn transform_table(a: &Analysis) -> Table {
    let rows = a
        .transforms
        .iter()
        .map(|t| {
            vec![
                t.scenario.name().to_string(),
                t.biomarker.key().to_string(),
                t.axis.clone(),
                t.lead.clone(),
                format!("{}", t.effect),
                format!("{}", t.range),
            ]
        })
        .collect();
    (
        vec![
            "scenario",
            "biomarker",
            "axis",
            "lead",
            "effect",
            "axis_range",
        ],
        rows,
    )
}

fn threshold_table(a: &Analysis) -> Table {
    let rows = a
        .thresholds
        .rows
        .iter()
        .map(|r| {
            vec![
                r.group.clone(),
                r.sex.clone(),
                r.anatomies.to_string(),
                r.guideline_positive.to_string(),
                r.adjusted_positive.to_string(),
                r.recovered.to_string(),
                r.lost.to_string(),
            ]
        })
        .collect();
    (
        vec![
            "group",
            "sex",
            "anatomies",
            "guideline_positive",
            "adjusted_positive",
            "recovered",
            "lost",
        ],
        rows,
    )
}

fn comparison_table(cmp: &[ComparisonRow]) -> Table {
    let rows = cmp
        .iter()
        .map(|c| {
            vec![
                c.quantity.clone(),
                c.paper.clone(),
                c.this_run.clone(),
                c.source.to_string(),
            ]
        })
        .collect();
    (vec!["quantity", "paper", "this_run", "source"], rows)
}

fn cohort_table(a: &Analysis) -> Table {
    let rows = a
        .cohort
        .iter()
        .map(|s| {
            vec![
                s.subject.clone(),
                s.subject_id.clone(),
                s.sex.clone(),
                format!("{}", s.age_years),
                format!("{}", s.myocardial_volume_ml),
            ]
        })
        .collect();
    (
        vec![
            "subject",
            "subject_id",
            "sex",
            "age_years",
            "myocardial_volume_ml",
        ],
        rows,
    )
}

const STYLE: &str = "body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}\
table{border-collapse:collapse;margin:.5em 0 1.5em}td,th{border:1px solid #ccc;padding:3px 7px;font-size:13px;text-align:left}\
th{background:#f3f3f3}h2{border-bottom:2px solid #1a9fb5;padding-bottom:3px;margin-top:2em}\
pre{background:#f7f7f7;padding:8px;overflow-x:auto;font-size:12px}.plots svg{margin:4px}.note{color:#555;font-size:13px}";

fn scenarios_of(a: &Analysis) -> Vec<Scenario> {
    let mut s: Vec<Scenario> = a.biomarkers.iter().map(|r| r.scenario).collect();
    s.sort();
    s.dedup();
    s
}

fn per_lead_bars(a: &Analysis, sc: Scenario, b: Biomarker) -> String {
    let cats: Vec<String> = LEADS.iter().map(|l| l.to_string()).collect();
    let series: Vec<BarSeries<'_>> = ["F", "M"]
        .iter()
        .filter(|sex| {
            a.biomarkers
                .iter()
                .any(|r| r.scenario == sc && r.sex == **sex)
        })
        .map(|sex| BarSeries {
            label: if *sex == "F" { "female" } else { "male" },
            colour: sex_colour(sex),
            values: LEADS
                .iter()
                .map(|l| {
                    a.biomarkers
                        .iter()
                        .find(|r| r.scenario == sc && r.sex == *sex && r.lead == *l)
                        .and_then(|r| match b {
                            Biomarker::QrsDurationMs => r.qrs_duration_ms,
                            Biomarker::TpteMs => r.tpte_ms,
                            Biomarker::StMv => r.st_mv,
                        })
                        .map(|m| (m.mean, m.sd))
                })
                .collect(),
        })
        .collect();
    svg::grouped_bars(
        &format!("{} — {}", sc.name(), b.label()),
        b.label(),
        &cats,
        &series,
    )
}

/// Writes `report.html`, the CSV tables and `analysis.json` into `dir`.
pub fn write_report(
    a: &Analysis,
    results: &[JobResult],
    settings: &RunSettings,
    dir: &Path,
) -> Result<ReportFiles, StudyError> {
    std::fs::create_dir_all(dir).map_err(|e| StudyError::io(dir, e))?;
    let cmp = comparison(a);
    let t = tables(a, &cmp);
    let h = report_html(a, results, settings, &t);
    let html = dir.join("report.html");
    write(&html, &h)?;
    let mut files = Vec::new();
    for (name, (header, rows)) in [
        ("comparison.csv", &t.comparison),
        ("cohort.csv", &t.cohort),
        ("biomarkers.csv", &t.biomarkers),
        ("qrs_prolongation.csv", &t.prolongation),
        ("stemi.csv", &t.stemi),
        ("geometry.csv", &t.geometry),
        ("regressions.csv", &t.regressions),
        ("transforms.csv", &t.transforms),
        ("thresholds.csv", &t.thresholds),
    ] {
        let p = dir.join(name);
        write(&p, &csv(header, rows))?;
        files.push(p);
    }
    let json = dir.join("analysis.json");
    let body = serde_json::json!({ "analysis": a, "comparison": cmp });
    write(
        &json,
        &serde_json::to_string_pretty(&body).unwrap_or_default(),
    )?;
    Ok(ReportFiles {
        html,
        tables: files,
        json,
    })
}

/// The report as one self-contained HTML page, section by section ([`SECTIONS`]).
fn report_html(a: &Analysis, results: &[JobResult], settings: &RunSettings, t: &Tables) -> String {
    let scenarios = scenarios_of(a);
    let mut h = String::new();
    let _ = write!(
        h,
        "<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>{} — cardiotwin study report</title><style>{STYLE}</style></head><body><h1>{} — cardiotwin study report</h1>",
        escape(&settings.study_name),
        escape(&settings.study_name)
    );
    let _ = write!(
        h,
        "<p class=\"note\">Reproduces the analysis of Smith et al., <i>Female anatomies disguise ECG abnormalities following myocardial infarction</i> (Methods, Statistical analysis; SM1.7-SM1.8) on this run's simulations. Every number below comes from this run; the paper's are quoted beside them, not used.</p><ul>"
    );
    for (id, title) in SECTIONS {
        let _ = write!(h, "<li><a href=\"#{id}\">{}</a></li>", escape(title));
    }
    h.push_str("</ul>");
    settings_section(&mut h, a, results, settings, &scenarios);
    section(&mut h, "headline");
    table(&mut h, &t.comparison.0, &t.comparison.1);
    section(&mut h, "cohort");
    table(&mut h, &t.cohort.0, &t.cohort.1);
    biomarkers_section(&mut h, a, &scenarios);
    distributions_section(&mut h, a);
    prolongation_section(&mut h, a);
    stemi_section(&mut h, a);
    geometry_section(&mut h, a);
    regressions_section(&mut h, a);
    transforms_section(&mut h, a, &scenarios);
    traces_section(&mut h, a, results, &scenarios);
    thresholds_section(&mut h, a, t);
    h.push_str("</body></html>\n");
    h
}

/// A section's heading, its title from [`SECTIONS`].
fn section(h: &mut String, id: &str) {
    let title = SECTIONS.iter().find(|s| s.0 == id).map_or(id, |s| s.1);
    let _ = write!(h, "<h2 id=\"{id}\">{}</h2>", escape(title));
}

/// How the run was made (file, version, size, wall time, ST rule, amplitude calibration,
/// placements left out), so a reader can tell one report from another.
fn settings_section(
    h: &mut String,
    a: &Analysis,
    results: &[JobResult],
    settings: &RunSettings,
    scenarios: &[Scenario],
) {
    section(h, "settings");
    let total_wall: f64 = results.iter().map(|r| r.wall_s).sum();
    let hosts: std::collections::BTreeSet<&str> = results.iter().map(|r| r.host.as_str()).collect();
    let amp = &a.amplitude;
    let mut lines = vec![
        format!("study file: {}", settings.study_file),
        format!("cardiotwin {}", settings.cardiotwin_version),
        format!(
            "{} simulations ({} subjects x {} scenarios), {} electrode placements each: {} anatomies, {} ECGs",
            a.jobs,
            a.cohort.len(),
            scenarios.len(),
            a.placements,
            a.anatomies,
            results.iter().map(|r| r.sets.len()).sum::<usize>()
        ),
        format!(
            "simulation wall time {:.0} s in all, on {}",
            total_wall,
            hosts.into_iter().collect::<Vec<_>>().join(", ")
        ),
        format!("ST-elevation rule: {:?}", a.guideline),
        match &amp.calibration {
            crate::analysis::Calibration::None => format!(
                "amplitudes as simulated (factor 1; healthy baseline peak-to-peak QRS {} mV)",
                amp.simulated_qrs_pp_mv.map_or("n/a".into(), num)
            ),
            crate::analysis::Calibration::ClinicalQrsPeakToPeak {
                reference_mv,
                source,
            } => format!(
                "amplitudes x {} so the healthy baseline peak-to-peak QRS ({} mV simulated) equals {} mV ({}), as SM1.7",
                num(amp.factor),
                amp.simulated_qrs_pp_mv.map_or("n/a".into(), num),
                num(*reference_mv),
                source
            ),
        },
    ];
    for (subject, set, why) in &a.excluded_placements {
        lines.push(format!("placement {set} of {subject} left out: {why}"));
    }
    lines.extend(settings.notes.iter().cloned());
    h.push_str("<ul>");
    for l in &lines {
        let _ = write!(h, "<li>{}</li>", escape(l));
    }
    h.push_str("</ul>");
    let _ = write!(h, "<pre>{}</pre>", escape(&settings.study_text));
}

/// QRSd, TpTe and ST per lead, sex and scenario: the paper's Figures 4A and 6A.
fn biomarkers_section(h: &mut String, a: &Analysis, scenarios: &[Scenario]) {
    section(h, "biomarkers");
    h.push_str("<p class=\"note\">Mean ± SD over every anatomy (subject x placement). ST 20 ms after QRS offset.</p><div class=\"plots\">");
    for &sc in scenarios {
        for b in Biomarker::ALL {
            h.push_str(&per_lead_bars(a, sc, b));
        }
    }
    h.push_str("</div>");
    let bio_rows: Vec<Vec<String>> = a
        .biomarkers
        .iter()
        .map(|r| {
            vec![
                r.scenario.name().into(),
                r.sex.clone(),
                r.lead.clone(),
                ms(r.qrs_duration_ms),
                ms(r.tpte_ms),
                mv(r.st_mv),
            ]
        })
        .collect();
    table(
        h,
        &[
            "scenario",
            "sex",
            "lead",
            "QRSd (ms)",
            "TpTe (ms)",
            "ST (mV)",
        ],
        &bio_rows,
    );
}

/// Each anatomy's mean over the leads by sex and scenario: the spread behind the means.
fn distributions_section(h: &mut String, a: &Analysis) {
    section(h, "distributions");
    h.push_str(
        "<p class=\"note\">Each anatomy's mean over the twelve leads.</p><div class=\"plots\">",
    );
    for (b, pick) in [(Biomarker::QrsDurationMs, 0), (Biomarker::TpteMs, 1)] {
        let groups: Vec<(String, &str, Vec<f64>)> = a
            .lead_means
            .iter()
            .map(|r| {
                (
                    format!("{} {}", r.sex, r.scenario.name()),
                    sex_colour(&r.sex),
                    if pick == 0 {
                        r.qrs_values.clone()
                    } else {
                        r.tpte_values.clone()
                    },
                )
            })
            .collect();
        h.push_str(&svg::box_plots(
            &format!("{} by sex and scenario", b.label()),
            b.label(),
            &groups,
        ));
    }
    h.push_str("</div>");
    let lm_rows: Vec<Vec<String>> = a
        .lead_means
        .iter()
        .map(|r| {
            vec![
                r.scenario.name().into(),
                r.sex.clone(),
                ms(r.qrs_duration_ms),
                ms(r.tpte_ms),
            ]
        })
        .collect();
    table(
        h,
        &[
            "scenario",
            "sex",
            "QRSd, mean over leads (ms)",
            "TpTe, mean over leads (ms)",
        ],
        &lm_rows,
    );
}

/// How many anatomies cross 100 ms of QRS, by sex (the paper's 20% / 55%).
fn prolongation_section(h: &mut String, a: &Analysis) {
    section(h, "prolongation");
    let pr: Vec<Vec<String>> = a
        .qrs_prolongation
        .iter()
        .map(|r| vec![r.scenario.name().into(), r.sex.clone(), frac(&r.anatomies)])
        .collect();
    table(
        h,
        &["scenario", "sex", "anatomies with max QRSd > 100 ms"],
        &pr,
    );
}

/// The guideline's diagnosis at baseline and over every placement, and how many subjects'
/// diagnosis heart position alone changes.
fn stemi_section(h: &mut String, a: &Analysis) {
    section(h, "stemi");
    let st: Vec<Vec<String>> = a
        .stemi
        .iter()
        .map(|r| {
            vec![
                r.scenario.name().into(),
                r.sex.clone(),
                frac(&r.at_baseline),
                frac(&r.anatomies),
                frac(&r.changed_by_position),
            ]
        })
        .collect();
    table(
        h,
        &[
            "scenario",
            "sex",
            "subjects with STEMI at their own placement",
            "anatomies with STEMI",
            "subjects whose diagnosis position alone changes",
        ],
        &st,
    );
}

/// Where the electrodes sit relative to the zone (cardiac lengths, angle): Supplementary
/// Tables 4-5.
fn geometry_section(h: &mut String, a: &Analysis) {
    section(h, "geometry");
    h.push_str("<p class=\"note\">Distance from each exploring electrode to the zone's centre in cardiac lengths (mm over the cube root of the myocardial volume) and the angle between its lead axis and the zone's outward normal (from the heart's centre through the zone's).</p>");
    let geo: Vec<Vec<String>> = a
        .geometry
        .iter()
        .map(|r| {
            vec![
                r.scenario.name().into(),
                r.sex.clone(),
                r.lead.clone(),
                ms(r.relative_distance).replace(" ms", ""),
                ms(r.angle_deg),
            ]
        })
        .collect();
    table(
        h,
        &[
            "scenario",
            "sex",
            "lead",
            "relative distance",
            "angle (deg)",
        ],
        &geo,
    );
}

/// Each factor's share of the sex difference, from linear models on anatomy (Figure 4B, 6B).
fn regressions_section(h: &mut String, a: &Analysis) {
    section(h, "regressions");
    h.push_str("<p class=\"note\">Each biomarker regressed on myocardial volume (ml), relative electrode-zone distance and lead-axis angle (deg), pooled over V1-V6 and every anatomy of a scenario. A factor's contribution is its coefficient times the female-minus-male difference in it; its share is that over the biomarker's female-minus-male difference.</p><div class=\"plots\">");
    for b in Biomarker::ALL {
        let rows: Vec<&crate::analysis::RegressionRow> =
            a.regressions.iter().filter(|r| r.biomarker == b).collect();
        if rows.is_empty() {
            continue;
        }
        let colours = ["#f2c12e", "#d9534f", "#7a5195", "#2f4b7c"];
        let names: Vec<String> = rows.iter().map(|r| r.scenario.name().to_string()).collect();
        let series: Vec<BarSeries<'_>> = rows
            .iter()
            .enumerate()
            .map(|(i, r)| BarSeries {
                label: names[i].as_str(),
                colour: colours[i % colours.len()],
                values: r
                    .shares_percent
                    .iter()
                    .map(|s| s.is_finite().then_some((*s, 0.0)))
                    .collect(),
            })
            .collect();
        let cats: Vec<String> = ["volume", "distance", "angle"].map(String::from).to_vec();
        h.push_str(&svg::grouped_bars(
            &format!("Share of the sex difference in {}", b.label()),
            "% of F - M",
            &cats,
            &series,
        ));
    }
    h.push_str("</div>");
    let rg: Vec<Vec<String>> = a
        .regressions
        .iter()
        .map(|r| {
            vec![
                r.scenario.name().into(),
                r.biomarker.label().into(),
                r.n.to_string(),
                format!("{:.3}", r.r_squared),
                r.coefficients
                    .iter()
                    .map(|c| num(*c))
                    .collect::<Vec<_>>()
                    .join(" / "),
                r.vif
                    .iter()
                    .map(|v| format!("{v:.2}"))
                    .collect::<Vec<_>>()
                    .join(" / "),
                num(r.sex_difference),
                r.shares_percent
                    .iter()
                    .map(|s| format!("{s:.0}%"))
                    .collect::<Vec<_>>()
                    .join(" / "),
            ]
        })
        .collect();
    table(
        h,
        &[
            "scenario",
            "biomarker",
            "n",
            "R²",
            "coefficients (volume / distance / angle)",
            "VIF",
            "F - M",
            "shares (volume / distance / angle)",
        ],
        &rg,
    );
    for n in &a.regression_notes {
        let _ = write!(h, "<p class=\"note\">not fitted: {}</p>", escape(n));
    }
}

/// Each translation's and rotation's effect per lead (Supplementary Figures 7-8).
fn transforms_section(h: &mut String, a: &Analysis, scenarios: &[Scenario]) {
    section(h, "transforms");
    h.push_str("<p class=\"note\">Per subject, the slope of the biomarker over one axis's placements (baseline included); the median over subjects times the axis's full range (the paper's SM2.3 heatmaps).</p><div class=\"plots\">");
    for &sc in scenarios {
        for b in Biomarker::ALL {
            let mut axes: Vec<String> = a
                .transforms
                .iter()
                .filter(|e| e.scenario == sc && e.biomarker == b)
                .map(|e| e.axis.clone())
                .collect();
            axes.dedup();
            axes.sort();
            axes.dedup();
            if axes.is_empty() {
                continue;
            }
            let cols: Vec<String> = LEADS.iter().map(|l| l.to_string()).collect();
            let values: Vec<Vec<Option<f64>>> = axes
                .iter()
                .map(|ax| {
                    LEADS
                        .iter()
                        .map(|l| {
                            a.transforms
                                .iter()
                                .find(|e| {
                                    e.scenario == sc
                                        && e.biomarker == b
                                        && &e.axis == ax
                                        && e.lead == *l
                                })
                                .map(|e| e.effect)
                        })
                        .collect()
                })
                .collect();
            h.push_str(&svg::heatmap(
                &format!("{} — change in {}", sc.name(), b.label()),
                &axes,
                &cols,
                &values,
                b.label(),
            ));
        }
    }
    h.push_str("</div>");
}

/// Baseline twelve-lead ECGs of one female and one male subject per scenario.
fn traces_section(h: &mut String, a: &Analysis, results: &[JobResult], scenarios: &[Scenario]) {
    section(h, "traces");
    h.push_str("<p class=\"note\">Baseline placement of one female and one male subject per scenario (the first of each in the cohort).</p><div class=\"plots\">");
    for &sc in scenarios {
        let pick = |sex: &str| {
            results
                .iter()
                .find(|r| r.scenario == sc && r.sex == sex && r.baseline_ecg.is_some())
        };
        let mut traces = Vec::new();
        for (sex, r) in [("F", pick("F")), ("M", pick("M"))] {
            let Some(r) = r else { continue };
            let Some(e) = &r.baseline_ecg else { continue };
            traces.push((sex, r.subject.clone(), e));
        }
        if traces.is_empty() {
            continue;
        }
        let labels: Vec<String> = traces.iter().map(|(_, s, _)| s.clone()).collect();
        let tr: Vec<Trace<'_>> = traces
            .iter()
            .zip(&labels)
            .map(|((sex, _, e), label)| Trace {
                label,
                colour: sex_colour(sex),
                t0_ms: e.t0_ms,
                sample_rate_hz: e.sample_rate_hz,
                leads: &e.leads_mv,
            })
            .collect();
        h.push_str(&svg::lead_grid(
            &format!("{} — baseline placement", sc.name()),
            &LEADS,
            &tr,
            a.amplitude.factor,
        ));
    }
    h.push_str("</div>");
}

/// Anatomy-aware ST cut-points against the guideline's (beyond the paper).
fn thresholds_section(h: &mut String, a: &Analysis, t: &Tables) {
    section(h, "thresholds");
    let _ = write!(
        h,
        "<p class=\"note\">Method: {}. Counts are anatomies (subject x placement); ischemia pools both locations. A derivation from simulations to generate hypotheses, not a clinical rule.</p>",
        escape(&a.thresholds.method)
    );
    table(
        h,
        &[
            "group",
            "sex",
            "anatomies",
            "STEMI by guideline",
            "STEMI by adjusted thresholds",
            "recovered (missed by guideline)",
            "lost",
        ],
        &t.thresholds.1,
    );
    let mt: Vec<Vec<String>> = a
        .thresholds
        .mean_thresholds_mv
        .iter()
        .map(|(sex, lead, v)| vec![sex.clone(), lead.clone(), format!("{v:.3}")])
        .collect();
    table(h, &["sex", "lead", "mean adjusted cut-point (mV)"], &mt);
}

fn write(path: &Path, text: &str) -> Result<(), StudyError> {
    std::fs::write(path, text).map_err(|e| StudyError::io(path, e))
}
