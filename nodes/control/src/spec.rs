//! Sweep files: subjects x scenarios x any other parameters. Each combination is one
//! simulation (a job) whose Vm field serves every electrode set, as in the study.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use cardiotwin_pipeline::params::{JOB_NODES, SolverParams, node_specs};
use cardiotwin_pipeline::{Job, Scenario};
use cardiotwin_runtime::{ParamSpec, ParamStore};
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};

use crate::SweepError;

/// The declarations of a job node (one of [`JOB_NODES`]).
fn job_node_specs(kind: &str) -> Vec<ParamSpec> {
    node_specs(kind).unwrap_or_default()
}

/// Parameters a job sets from its subject and scenario; a sweep file may not set them.
const SET_BY_JOB: [(&str, &str); 4] = [
    ("anatomy", "subject"),
    ("anatomy", "zone"),
    ("anatomy", "stage"),
    ("solver", "stage"),
];

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SweepFile {
    sweep: SweepSection,
    #[serde(default)]
    anatomy: toml::Table,
    #[serde(default)]
    electrodes: toml::Table,
    #[serde(default)]
    solver: toml::Table,
    #[serde(default)]
    ecg: toml::Table,
    #[serde(default)]
    diagnosis: toml::Table,
    /// `"node.param" = [values]`: every combination, times subjects x scenarios.
    #[serde(default)]
    vary: BTreeMap<String, Vec<toml::Value>>,
    /// The analysis and report of `cardiotwin study` (cardiotwin-analysis checks it); a sweep
    /// runs the same jobs with or without it.
    #[serde(default, rename = "study")]
    _study: toml::Table,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SweepSection {
    name: String,
    /// Folder of the results (`jobs/`, `results.csv`, `results.jsonl`).
    output: PathBuf,
    subjects: Vec<String>,
    scenarios: Vec<Scenario>,
}

/// A parsed and checked sweep.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepSpec {
    pub name: String,
    /// The file it came from.
    pub file: PathBuf,
    pub output: PathBuf,
    pub subjects: Vec<String>,
    pub scenarios: Vec<Scenario>,
    /// Parameters of every job, per node kind.
    pub base: BTreeMap<String, Map<String, Value>>,
    /// `(node, parameter, values)` varied over every combination.
    pub vary: Vec<(String, String, Vec<Value>)>,
}

fn to_json(v: &toml::Value) -> Value {
    serde_json::to_value(v).unwrap_or(Value::Null)
}

fn slug(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '.' || c == '-' {
                c
            } else {
                '-'
            }
        })
        .collect()
}

impl SweepSpec {
    pub fn load(path: &Path) -> Result<Self, SweepError> {
        let text = std::fs::read_to_string(path).map_err(|e| SweepError::Read {
            path: path.to_path_buf(),
            source: e,
        })?;
        Self::parse(&text, path)
    }

    pub fn parse(text: &str, path: &Path) -> Result<Self, SweepError> {
        let bad = |message: String| SweepError::Spec {
            file: path.to_path_buf(),
            message,
        };
        let file: SweepFile = toml::from_str(text).map_err(|e| {
            let at = e
                .span()
                .map(|s| {
                    let line = text[..s.start].matches('\n').count() + 1;
                    let col = s.start - text[..s.start].rfind('\n').map_or(0, |i| i + 1) + 1;
                    format!("{line}:{col}: ")
                })
                .unwrap_or_default();
            bad(format!("{at}{}", e.message()))
        })?;
        cardiotwin_runtime::bus::check_name(&file.sweep.name)
            .map_err(|e| bad(format!("sweep.name: {e}")))?;
        if file.sweep.subjects.is_empty() {
            return Err(bad(
                "sweep.subjects: empty; name at least one subject".into()
            ));
        }
        if file.sweep.scenarios.is_empty() {
            return Err(bad(
                "sweep.scenarios: empty; name at least one scenario".into()
            ));
        }
        let tables = [
            &file.anatomy,
            &file.electrodes,
            &file.solver,
            &file.ecg,
            &file.diagnosis,
        ];
        let mut base = BTreeMap::new();
        for (node, table) in JOB_NODES.iter().zip(tables) {
            let map: Map<String, Value> =
                table.iter().map(|(k, v)| (k.clone(), to_json(v))).collect();
            for (s, p) in SET_BY_JOB {
                if s == *node && map.contains_key(p) {
                    return Err(bad(format!(
                        "{node}.{p}: set by each job from sweep.subjects and sweep.scenarios"
                    )));
                }
            }
            ParamStore::new(node, job_node_specs(node))
                .with_values(&map)
                .map_err(|e| bad(format!("[{node}]: {e}")))?;
            base.insert(node.to_string(), map);
        }
        let mut vary = Vec::new();
        for (key, values) in &file.vary {
            let (node, param) = key
                .split_once('.')
                .filter(|(s, _)| JOB_NODES.contains(s))
                .ok_or_else(|| {
                    bad(format!(
                        "vary.{key:?}: expected \"<node>.<parameter>\" with a node of {}",
                        JOB_NODES.join(", ")
                    ))
                })?;
            if SET_BY_JOB.contains(&(node, param)) {
                return Err(bad(format!(
                    "vary.{key:?}: set by each job from sweep.subjects and sweep.scenarios"
                )));
            }
            if values.is_empty() {
                return Err(bad(format!("vary.{key:?}: no values")));
            }
            let mut store = ParamStore::new(node, job_node_specs(node));
            for v in values {
                store
                    .set(param, &to_json(v))
                    .map_err(|e| bad(format!("vary.{key:?}: {e}")))?;
            }
            vary.push((
                node.to_string(),
                param.to_string(),
                values.iter().map(to_json).collect(),
            ));
        }
        let spec = Self {
            name: file.sweep.name,
            file: path.to_path_buf(),
            output: file.sweep.output,
            subjects: file.sweep.subjects,
            scenarios: file.sweep.scenarios,
            base,
            vary,
        };
        // Every job's parameters are checked now, before any work starts.
        for job in spec.jobs() {
            for node in JOB_NODES {
                ParamStore::new(node, job_node_specs(node))
                    .with_values(&job.params[node])
                    .map_err(|e| bad(format!("job {}: [{node}]: {e}", job.id)))?;
            }
        }
        Ok(spec)
    }

    /// Every job, subjects outermost, then scenarios, then the varied parameters.
    pub fn jobs(&self) -> Vec<Job> {
        let mut combos: Vec<BTreeMap<String, Value>> = vec![BTreeMap::new()];
        for (node, param, values) in &self.vary {
            combos = combos
                .into_iter()
                .flat_map(|c| {
                    values.iter().map(move |v| {
                        let mut c = c.clone();
                        c.insert(format!("{node}.{param}"), v.clone());
                        c
                    })
                })
                .collect();
        }
        let mut jobs = Vec::new();
        for subject in &self.subjects {
            for &scenario in &self.scenarios {
                for varied in &combos {
                    let mut params = self.base.clone();
                    let anatomy = params.entry("anatomy".into()).or_default();
                    anatomy.insert("subject".into(), subject.as_str().into());
                    anatomy.insert("zone".into(), scenario.zone().into());
                    if scenario != Scenario::Healthy {
                        anatomy.insert("stage".into(), scenario.stage().into());
                    }
                    params
                        .entry("solver".into())
                        .or_default()
                        .insert("stage".into(), scenario.stage().into());
                    for (k, v) in varied {
                        if let Some((node, param)) = k.split_once('.') {
                            params
                                .entry(node.into())
                                .or_default()
                                .insert(param.into(), v.clone());
                        }
                    }
                    // The beat delineated is the protocol's last, unless the file says.
                    let solver = ParamStore::new("solver", job_node_specs("solver"))
                        .with_values(&params["solver"])
                        .ok()
                        .and_then(|s| s.typed::<SolverParams>().ok());
                    let diagnosis = params.entry("diagnosis".into()).or_default();
                    if let Some(s) = solver.filter(|_| !diagnosis.contains_key("beat_start_ms")) {
                        let last = (s.beats - 1).max(0) as f64 * s.bcl_ms;
                        diagnosis.insert("beat_start_ms".into(), last.into());
                    }
                    let mut id = format!("{}_{}", slug(subject), scenario.name());
                    for (k, v) in varied {
                        let v = v.as_str().map_or_else(|| v.to_string(), String::from);
                        // Keys are "stage.param", already file-name safe.
                        id.push_str(&format!("_{k}={}", slug(&v)));
                    }
                    jobs.push(Job {
                        index: jobs.len(),
                        id,
                        subject: subject.clone(),
                        scenario,
                        varied: varied.clone(),
                        params,
                    });
                }
            }
        }
        jobs
    }

    /// The output folder, relative to the working directory unless absolute.
    pub fn output_dir(&self) -> &Path {
        &self.output
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const FILE: &str = r#"
[sweep]
name = "small"
output = "out"
subjects = ["female", "male"]
scenarios = ["healthy", "ischemia-anteroseptal"]

[anatomy]
spacing_mm = 4.0

[solver]
model = "ms"
beats = 2
bcl_ms = 500.0

[vary]
"solver.dt_ms" = [0.05, 0.1]
"#;

    /// Every job of a file passes the remote check; the same job tampered with in transit
    /// (a path on the worker, an unknown node, a bad value, a hostile id) is refused with
    /// what is wrong named.
    #[test]
    fn jobs_from_the_network_are_checked_like_a_file() {
        let spec = SweepSpec::parse(FILE, Path::new("small.toml")).expect("parses");
        let jobs = spec.jobs();
        for j in &jobs {
            j.check_remote().expect("a file's job passes");
        }
        let refused = |f: &dyn Fn(&mut Job)| {
            let mut j = jobs[0].clone();
            f(&mut j);
            j.check_remote().expect_err("refused").to_string()
        };
        let e = refused(&|j| {
            j.params
                .get_mut("solver")
                .expect("solver")
                .insert("prepace_cache".into(), "/etc/cron.d/x".into());
        });
        assert!(
            e.contains("prepace_cache") && e.contains("may not name a file"),
            "{e}"
        );
        let e = refused(&|j| {
            j.params.insert("shell".into(), Map::new());
        });
        assert!(e.contains("unknown node [shell]"), "{e}");
        let e = refused(&|j| {
            j.params
                .get_mut("anatomy")
                .expect("anatomy")
                .insert("spacing_mm".into(), (-1.0).into());
        });
        assert!(e.contains("[anatomy]") && e.contains("spacing_mm"), "{e}");
        let e = refused(&|j| j.id = "../../etc/passwd".into());
        assert!(e.contains("job id"), "{e}");
        let e = refused(&|j| j.id = "x".repeat(5000));
        assert!(e.contains("job id") && e.len() < 400, "{e}");
    }

    #[test]
    fn jobs_cover_the_grid_with_stable_ids() {
        let spec = SweepSpec::parse(FILE, Path::new("small.toml")).expect("parses");
        let jobs = spec.jobs();
        assert_eq!(jobs.len(), 2 * 2 * 2);
        assert_eq!(jobs[0].id, "female_healthy_solver.dt_ms=0.05");
        assert_eq!(jobs[3].id, "female_ischemia-anteroseptal_solver.dt_ms=0.1");
        let ids: std::collections::BTreeSet<_> = jobs.iter().map(|j| &j.id).collect();
        assert_eq!(ids.len(), jobs.len(), "ids are unique");
        let j = &jobs[3];
        assert_eq!(j.params["anatomy"]["zone"], "anteroseptal");
        assert_eq!(j.params["anatomy"]["stage"], "ischemia");
        assert_eq!(j.params["solver"]["stage"], "ischemia");
        assert_eq!(j.params["solver"]["dt_ms"], 0.1);
        assert_eq!(j.params["diagnosis"]["beat_start_ms"], 500.0, "last beat");
        assert_eq!(
            j.params_of::<cardiotwin_pipeline::HeartParams>()
                .expect("valid")
                .spacing_mm,
            4.0
        );
    }

    #[test]
    fn bad_files_name_the_field() {
        let cases = [
            (
                FILE.replace("spacing_mm = 4.0", "spacing_mm = 99.0"),
                "[anatomy]",
            ),
            (FILE.replace("\"healthy\",", "\"healty\","), "6:"),
            (
                FILE.replace("[solver]", "[solver]\nstage = \"healthy\""),
                "solver.stage",
            ),
            (
                FILE.replace("\"solver.dt_ms\"", "\"solvr.dt_ms\""),
                "vary.\"solvr.dt_ms\"",
            ),
            (
                FILE.replace("[0.05, 0.1]", "[0.05, 9.0]"),
                "vary.\"solver.dt_ms\"",
            ),
            (FILE.replace("model = \"ms\"", "modle = \"ms\""), "modle"),
            (
                FILE.replace("subjects = [\"female\", \"male\"]", "subjects = []"),
                "sweep.subjects",
            ),
        ];
        for (text, needle) in cases {
            let err = SweepSpec::parse(&text, Path::new("small.toml"))
                .expect_err("refused")
                .to_string();
            assert!(
                err.starts_with("small.toml: ") && err.contains(needle),
                "{needle}: {err}"
            );
        }
    }
}
