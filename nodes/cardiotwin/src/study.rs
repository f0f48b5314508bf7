//! `cardiotwin study`: run a study file's sweep (the same path as `cardiotwin sweep`, so it
//! resumes and can fan out over hosts), then the paper's analysis and the report.

use std::path::{Path, PathBuf};

use anyhow::Context;
use cardiotwin_analysis::{RunSettings, StudyConfig, analyse, comparison, write_report};
use cardiotwin_node_control::{ResultStore, SweepSpec};
use cardiotwin_runtime::NodeOptions;

use crate::sweep::{SweepArgs, exit_code, print_outcome, sweep_with_workers};

#[derive(Debug, clap::Args)]
pub struct StudyArgs {
    /// The study file: a sweep file (subjects, scenarios, each node's parameters) plus a
    /// `[study]` table (report folder, ST rule, amplitude calibration).
    /// `launch_configs/study-quick.toml` runs on a laptop in under an hour;
    /// `launch_configs/study-smith2025.toml` is the paper's scale.
    pub file: PathBuf,
    /// Change one assumption: `node.param=value` (TOML value; e.g. `anatomy.spacing_mm=3`,
    /// `solver.model="tt06"`), applied to the file before anything runs. Repeatable.
    #[arg(long = "set", value_name = "NODE.PARAM=VALUE")]
    pub set: Vec<String>,
    /// Keep only the first N subjects of the file (their order interleaves the cohort's four
    /// groups, so 2 gives one female and one male).
    #[arg(long, value_name = "N")]
    pub max_subjects: Option<usize>,
    /// Run only these scenarios (comma-separated names).
    #[arg(long, value_delimiter = ',', value_name = "LIST")]
    pub scenarios: Vec<String>,
    /// Results folder instead of the file's `sweep.output` (the report goes to its `report/`
    /// unless `[study] report` says otherwise).
    #[arg(long, value_name = "DIR")]
    pub output: Option<PathBuf>,
    /// Skip the sweep: analyse the results already in the output folder.
    #[arg(long)]
    pub report_only: bool,
    /// Sweep workers to start on this host (0: remote workers only). Default: as many as fit
    /// this machine's cores at the file's `[solver] threads` each.
    #[arg(long)]
    pub workers: Option<usize>,
    /// Forget earlier results and run every job again.
    #[arg(long)]
    pub fresh: bool,
    /// A worker silent this long is gone and its job goes to another (seconds).
    #[arg(long, default_value_t = 10.0)]
    pub worker_timeout_s: f64,
    /// Print what was written and the headline comparison as JSON on stdout.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub opts: NodeOptions,
}

/// Parses `node.param=value` into its path and TOML value (a bare word is a string).
pub(crate) fn override_of(s: &str) -> anyhow::Result<(String, String, toml::Value)> {
    let (key, value) = s
        .split_once('=')
        .with_context(|| format!("--set {s:?}: expected NODE.PARAM=VALUE"))?;
    let (node, param) = key.trim().split_once('.').with_context(|| {
        format!("--set {s:?}: expected NODE.PARAM=VALUE, e.g. anatomy.spacing_mm=3")
    })?;
    let value = value.trim();
    let parsed = toml::from_str::<toml::Table>(&format!("v = {value}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(value.to_string()));
    Ok((node.to_string(), param.to_string(), parsed))
}

/// The study file's text with the command line's changes applied.
fn effective_text(a: &StudyArgs, text: &str) -> anyhow::Result<(String, Vec<String>)> {
    let mut table: toml::Table =
        toml::from_str(text).with_context(|| format!("{}: not valid TOML", a.file.display()))?;
    let mut notes = Vec::new();
    for s in &a.set {
        let (node, param, value) = override_of(s)?;
        let section = table
            .entry(node.clone())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        let section = section
            .as_table_mut()
            .with_context(|| format!("--set {s:?}: {node} is not a table in the file"))?;
        section.insert(param, value);
        notes.push(format!("--set {s}"));
    }
    let sweep = table
        .get_mut("sweep")
        .and_then(toml::Value::as_table_mut)
        .with_context(|| format!("{}: no [sweep] table", a.file.display()))?;
    if let Some(n) = a.max_subjects {
        anyhow::ensure!(n > 0, "--max-subjects 0: keep at least one subject");
        if let Some(list) = sweep
            .get_mut("subjects")
            .and_then(toml::Value::as_array_mut)
        {
            list.truncate(n);
        }
        notes.push(format!("--max-subjects {n}"));
    }
    if !a.scenarios.is_empty() {
        sweep.insert(
            "scenarios".into(),
            toml::Value::Array(
                a.scenarios
                    .iter()
                    .map(|s| toml::Value::String(s.clone()))
                    .collect(),
            ),
        );
        notes.push(format!("--scenarios {}", a.scenarios.join(",")));
    }
    if let Some(out) = &a.output {
        sweep.insert(
            "output".into(),
            toml::Value::String(out.display().to_string()),
        );
        notes.push(format!("--output {}", out.display()));
    }
    Ok((
        toml::to_string(&table).context("writing the effective study file")?,
        notes,
    ))
}

pub fn run(a: &StudyArgs) -> anyhow::Result<i32> {
    let text = std::fs::read_to_string(&a.file)
        .with_context(|| format!("{}: cannot read the study file", a.file.display()))?;
    let (text, notes) = if a.set.is_empty()
        && a.max_subjects.is_none()
        && a.scenarios.is_empty()
        && a.output.is_none()
    {
        (text, Vec::new())
    } else {
        effective_text(a, &text)?
    };
    let spec = SweepSpec::parse(&text, &a.file)?;
    let config = StudyConfig::parse(&text, &a.file, spec.output_dir())?;
    let mut code = 0;
    if !a.report_only {
        let sweep = SweepArgs {
            collect: None,
            file: Some(a.file.clone()),
            workers: a.workers,
            job: None,
            slurm: false,
            slurm_cpus: 1,
            submit: false,
            bag: None,
            fresh: a.fresh,
            worker_timeout_s: a.worker_timeout_s,
            json: a.json,
            opts: a.opts.clone(),
        };
        let Some(outcome) = sweep_with_workers(&spec, &sweep)? else {
            return Ok(130);
        };
        if !a.json {
            print_outcome(&outcome);
        }
        code = exit_code(&outcome);
        if outcome.interrupted {
            return Ok(code);
        }
    }
    let store = ResultStore::open(spec.output_dir())?;
    let mut results: Vec<_> = store.finished()?.into_values().collect();
    results.sort_by_key(|r| (r.index, r.job_id.clone()));
    anyhow::ensure!(
        !results.is_empty(),
        "{}: no finished job to analyse (run the study without --report-only first)",
        spec.output_dir().display()
    );
    let analysis = analyse(&results, &config.calibration, config.guideline)?;
    let mut run_notes = vec![format!(
        "results: {} ({} of {} jobs finished)",
        spec.output_dir().display(),
        results.len(),
        spec.jobs().len()
    )];
    run_notes.extend(notes);
    let settings = RunSettings {
        study_name: spec.name.clone(),
        study_file: a.file.display().to_string(),
        study_text: text,
        cardiotwin_version: env!("CARGO_PKG_VERSION").to_string(),
        notes: run_notes,
    };
    let files = write_report(&analysis, &results, &settings, &config.report)?;
    let cmp = comparison(&analysis);
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "study": spec.name,
                "jobs": results.len(),
                "report": files,
                "comparison": cmp,
                "exit_code": code,
            }))?
        );
    } else {
        println!(
            "study {}: {} simulations analysed",
            spec.name,
            results.len()
        );
        for c in &cmp {
            println!(
                "  {}: paper {}, this run {}",
                c.quantity, c.paper, c.this_run
            );
        }
        println!("report: {}", display(&files.html));
        println!(
            "tables: {}",
            files
                .tables
                .iter()
                .map(|p| display(p))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    Ok(code)
}

fn display(p: &Path) -> String {
    p.display().to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn overrides_parse_toml_values_and_bare_words() {
        let (st, p, v) = override_of("anatomy.spacing_mm=3").expect("number");
        assert_eq!((st.as_str(), p.as_str()), ("anatomy", "spacing_mm"));
        assert_eq!(v, toml::Value::Integer(3));
        assert_eq!(
            override_of("solver.model=tt06").expect("word").2,
            toml::Value::String("tt06".into())
        );
        assert_eq!(
            override_of("solver.model=\"ms\"").expect("quoted").2,
            toml::Value::String("ms".into())
        );
        assert!(override_of("spacing=3").is_err());
        assert!(override_of("anatomy.spacing_mm").is_err());
    }
}
