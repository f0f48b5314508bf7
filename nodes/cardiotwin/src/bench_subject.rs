//! `cardiotwin bench subject`: the real subject DTI004 simulated with its own electrodes, its
//! QRS held to its clinical ECG lead by lead (issue 21's morphology check).

use std::path::PathBuf;

use anyhow::Context;
use cardiotwin_analysis::twin::{TwinCheck, check_twin};
use cardiotwin_anatomy::dti::ClinicalEcg;
use cardiotwin_node_control::{Scenario, SweepSpec};

#[derive(Debug, clap::Args)]
pub struct SubjectBenchArgs {
    /// The subject's folder: the DTI004 files with its clinical ECG
    /// (`DTI004_clinical_qrs_ecg.csv`).
    #[arg(long, default_value = "data/dti004")]
    pub subject: PathBuf,
    /// The sweep file whose node parameters the simulation takes (its subjects and scenarios
    /// replaced by this subject, healthy).
    #[arg(long, default_value = "launch_configs/demo-sweep.toml")]
    pub sweep: PathBuf,
    /// Overrides one node parameter of the sweep, e.g. `--set anatomy.spacing_mm=1.5` or
    /// `--set anatomy.purkinje_speed_m_per_s=1.4`; repeat for more. The data set states no
    /// sex or age, so the job's diagnosis (which the check does not read) takes a man of 60.
    #[arg(long = "set", value_name = "NODE.PARAM=VALUE")]
    pub set: Vec<String>,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

pub fn run(a: &SubjectBenchArgs) -> anyhow::Result<i32> {
    let recorded = ClinicalEcg::read_qrs(&a.subject)
        .with_context(|| format!("--subject {}", a.subject.display()))?;
    let mut spec = SweepSpec::load(&a.sweep)?;
    spec.subjects = vec![format!("dti004:{}", a.subject.display())];
    spec.scenarios = vec![Scenario::Healthy];
    // The data set states no sex or age; the job's diagnosis needs one and this check reads
    // none of it.
    let diagnosis = spec.base.entry("diagnosis".into()).or_default();
    diagnosis.insert("sex".into(), "M".into());
    diagnosis.insert("age_years".into(), 60.0.into());
    for s in &a.set {
        let (node, param, value) = crate::study::override_of(s)?;
        spec.base
            .entry(node)
            .or_default()
            .insert(param, serde_json::to_value(value)?);
    }
    let job = spec
        .jobs()
        .into_iter()
        .next()
        .context("the sweep makes no job")?;
    job.check()
        .with_context(|| format!("{}", a.sweep.display()))?;
    let bar = crate::percent_bar();
    let record = cardiotwin_node_control::compare::record_job(&job, &|f, what| {
        bar.set_position((f * 1000.0) as u64);
        bar.set_message(what.to_string());
    })?;
    bar.finish_and_clear();
    let check = check_twin(&record.result, &recorded)?;
    if a.json {
        let mut v = serde_json::to_value(&check)?;
        v["cells"] = record.result.cells.into();
        v["activation_method"] = record.result.activation_method.clone().into();
        v["simulation_wall_s"] = record.result.simulation_wall_s.into();
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        for l in summary_lines(
            &check,
            record.result.cells,
            &record.result.activation_method,
        ) {
            println!("{l}");
        }
    }
    Ok(0)
}

fn summary_lines(c: &TwinCheck, cells: usize, activation: &str) -> Vec<String> {
    let mut out = vec![
        format!(
            "{} ({cells} cells, {activation} activation) against its clinical ECG, onsets aligned:",
            c.subject_id
        ),
        format!(
            "  QRS {:.0} ms simulated (median of 12 leads), {:.0} ms recorded",
            c.simulated_qrs_ms, c.recorded_qrs_ms
        ),
        "  lead      r  dominant sim/rec  net sim/rec".into(),
    ];
    for m in &c.leads {
        out.push(format!(
            "  {:<4} {:>6.2}  {:>8}/{:<7}  {:>3}/{:<3} {}",
            m.lead.to_string(),
            m.correlation,
            m.simulated_dominant.wave(),
            m.recorded_dominant.wave(),
            m.simulated_net.sign(),
            m.recorded_net.sign(),
            if m.deflections_match() { "" } else { "differs" }
        ));
    }
    out.push(format!(
        "  mean r {:.2}; {} of {} leads with the recorded dominant wave and polarity",
        c.mean_correlation,
        c.leads_matching,
        c.leads.len()
    ));
    out
}
