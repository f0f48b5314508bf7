//! A sweep's results on disk: one file per finished job (written whole or not at all, so an
//! interrupted sweep resumes without redoing or duplicating work) and the tables merged from
//! them.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use cardiotwin_pipeline::job::{JobError, JobResult};
use serde::Serialize;

use crate::SweepError;

/// `<output>/jobs/<job id>.json`, plus `results.csv` and `results.jsonl`.
#[derive(Debug, Clone)]
pub struct ResultStore {
    dir: PathBuf,
}

fn io_err(path: &Path) -> impl Fn(std::io::Error) -> SweepError + '_ {
    move |e| SweepError::Io {
        path: path.to_path_buf(),
        source: e,
    }
}

/// What the tables hold.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct TableSummary {
    pub jobs: usize,
    /// Rows of results.csv: job x electrode set x lead.
    pub lead_rows: usize,
    /// Lines of results.jsonl: job x electrode set.
    pub set_rows: usize,
    pub csv: PathBuf,
    pub jsonl: PathBuf,
}

impl ResultStore {
    pub fn open(dir: &Path) -> Result<Self, SweepError> {
        let jobs = dir.join("jobs");
        std::fs::create_dir_all(&jobs).map_err(io_err(&jobs))?;
        Ok(Self {
            dir: dir.to_path_buf(),
        })
    }

    /// Forgets every stored result (a fresh run of the sweep).
    pub fn clear(&self) -> Result<(), SweepError> {
        let jobs = self.dir.join("jobs");
        std::fs::remove_dir_all(&jobs).map_err(io_err(&jobs))?;
        std::fs::create_dir_all(&jobs).map_err(io_err(&jobs))
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    fn job_path(&self, job_id: &str) -> PathBuf {
        self.dir.join("jobs").join(format!("{job_id}.json"))
    }

    /// The finished jobs, by id. A file that does not parse is reported and left out (its job
    /// runs again and overwrites it).
    pub fn finished(&self) -> Result<BTreeMap<String, JobResult>, SweepError> {
        let jobs = self.dir.join("jobs");
        let mut out = BTreeMap::new();
        let entries = std::fs::read_dir(&jobs).map_err(io_err(&jobs))?;
        for entry in entries {
            let path = entry.map_err(io_err(&jobs))?.path();
            if path.extension().is_none_or(|e| e != "json") {
                continue;
            }
            let bytes = std::fs::read(&path).map_err(io_err(&path))?;
            match serde_json::from_slice::<JobResult>(&bytes) {
                Ok(r) => {
                    out.insert(r.job_id.clone(), r);
                }
                Err(e) => {
                    tracing::warn!("{}: not a job result ({e}); it runs again", path.display())
                }
            }
        }
        Ok(out)
    }

    /// Stores a result unless its job is already stored; returns whether it was new. A second
    /// result for the same job (a re-queued job both workers finished) is dropped, so the table
    /// never holds a job twice; a file there that is not a result is replaced.
    pub fn save(&self, result: &JobResult) -> Result<bool, SweepError> {
        let path = self.job_path(&result.job_id);
        let stored = std::fs::read(&path)
            .ok()
            .is_some_and(|b| serde_json::from_slice::<JobResult>(&b).is_ok());
        if stored {
            return Ok(false);
        }
        let tmp = path.with_extension(format!("tmp-{}", std::process::id()));
        let json = serde_json::to_vec_pretty(result).map_err(|e| {
            SweepError::from(JobError::Failed {
                job: result.job_id.clone(),
                message: e.to_string(),
            })
        })?;
        std::fs::write(&tmp, json).map_err(io_err(&tmp))?;
        std::fs::rename(&tmp, &path).map_err(io_err(&path))?;
        Ok(true)
    }

    /// Writes `results.csv` (one row per job, electrode set and lead) and `results.jsonl` (one
    /// line per job and electrode set) from every stored result, in job order.
    pub fn write_tables(&self) -> Result<TableSummary, SweepError> {
        let mut results: Vec<JobResult> = self.finished()?.into_values().collect();
        results.sort_by_key(|r| (r.index, r.job_id.clone()));
        let csv_path = self.dir.join("results.csv");
        let jsonl_path = self.dir.join("results.jsonl");
        let mut csv = Vec::new();
        let mut jsonl = Vec::new();
        let varied: Vec<String> = {
            let mut keys: Vec<String> = results
                .iter()
                .flat_map(|r| r.varied.keys().cloned())
                .collect();
            keys.sort();
            keys.dedup();
            keys
        };
        let mut header = vec![
            "job_id",
            "subject",
            "subject_id",
            "sex",
            "age_years",
            "scenario",
        ]
        .into_iter()
        .map(String::from)
        .collect::<Vec<_>>();
        header.extend(varied.iter().cloned());
        header.extend(
            [
                "set_id",
                "set_name",
                "set_stemi",
                "lead",
                "qrs_onset_ms",
                "qrs_offset_ms",
                "qrs_duration_ms",
                "st_mv",
                "threshold_mv",
                "lead_elevated",
                "t_peak_ms",
                "t_end_ms",
                "qt_ms",
                "tpte_ms",
                "t_amplitude_mv",
                "myocardial_volume_ml",
                "centre_relative_distance",
                "zone_distance_mm",
                "zone_relative_distance",
                "zone_angle_deg",
            ]
            .map(String::from),
        );
        writeln!(csv, "{}", header.join(",")).ok();
        let opt = |v: Option<f64>| v.map(|x| format!("{x}")).unwrap_or_default();
        let mut lead_rows = 0;
        let mut set_rows = 0;
        for r in &results {
            let mut job_cells = vec![
                r.job_id.clone(),
                r.subject.clone(),
                r.subject_id.clone(),
                r.sex.clone(),
                format!("{}", r.age_years),
                r.scenario.name().to_string(),
            ];
            for k in &varied {
                job_cells.push(r.varied.get(k).map(|v| v.to_string()).unwrap_or_default());
            }
            for s in &r.sets {
                set_rows += 1;
                let line = serde_json::json!({
                    "job_id": r.job_id,
                    "subject": r.subject,
                    "subject_id": r.subject_id,
                    "sex": r.sex,
                    "age_years": r.age_years,
                    "scenario": r.scenario,
                    "varied": r.varied,
                    "set": s,
                });
                writeln!(jsonl, "{line}").ok();
                for l in &s.leads {
                    lead_rows += 1;
                    let mut row = job_cells.clone();
                    row.extend([
                        s.set_id.to_string(),
                        s.set_name.clone(),
                        s.st_elevation.to_string(),
                        l.lead.clone(),
                        opt(l.qrs_onset_ms),
                        opt(l.qrs_offset_ms),
                        opt(l.qrs_duration_ms),
                        opt(l.st_mv),
                        opt(l.threshold_mv),
                        s.elevated_leads.contains(&l.lead).to_string(),
                        opt(l.t_peak_ms),
                        opt(l.t_end_ms),
                        opt(l.qt_ms),
                        opt(l.tpte_ms),
                        opt(l.t_amplitude_mv),
                        format!("{}", r.myocardial_volume_ml),
                        opt(l.centre_relative_distance),
                        opt(l.zone_distance_mm),
                        opt(l.zone_relative_distance),
                        opt(l.zone_angle_deg),
                    ]);
                    let quoted: Vec<String> = row.iter().map(|c| csv_cell(c)).collect();
                    writeln!(csv, "{}", quoted.join(",")).ok();
                }
            }
        }
        write_whole(&csv_path, &csv)?;
        write_whole(&jsonl_path, &jsonl)?;
        Ok(TableSummary {
            jobs: results.len(),
            lead_rows,
            set_rows,
            csv: csv_path,
            jsonl: jsonl_path,
        })
    }
}

fn csv_cell(c: &str) -> String {
    if c.contains([',', '"', '\n']) {
        format!("\"{}\"", c.replace('"', "\"\""))
    } else {
        c.to_string()
    }
}

fn write_whole(path: &Path, bytes: &[u8]) -> Result<(), SweepError> {
    let tmp = path.with_extension(format!("tmp-{}", std::process::id()));
    let mut f = std::fs::File::create(&tmp).map_err(io_err(&tmp))?;
    f.write_all(bytes).map_err(io_err(&tmp))?;
    f.sync_all().map_err(io_err(&tmp))?;
    std::fs::rename(&tmp, path).map_err(io_err(path))
}

#[cfg(test)]
mod tests {
    use super::*;
    use cardiotwin_pipeline::Scenario;
    use cardiotwin_pipeline::job::{JobResult, LeadResult, SetResult};

    fn result(id: &str, index: usize, worker: &str) -> JobResult {
        JobResult {
            job_id: id.into(),
            index,
            subject: "female".into(),
            subject_id: "parametric-female".into(),
            sex: "F".into(),
            age_years: 61.0,
            scenario: Scenario::Healthy,
            varied: Default::default(),
            cells: 10,
            backend: "cpu".into(),
            ecg_on_device: false,
            activation_method: "purkinje".into(),
            stepping: "multirate".into(),
            simulation_wall_s: 1.0,
            ode_work_fraction: None,
            ecg_scale: "clinical".into(),
            ecg_source: "isotropic".into(),
            myocardial_volume_ml: 88.0,
            simulated_ms: 450.0,
            max_activation_ms: Some(120.0),
            worker: worker.into(),
            host: "h".into(),
            wall_s: 1.0,
            cell_steps_per_s: 1.0,
            sets: vec![SetResult {
                set_id: 0,
                set_name: "baseline, with \"quotes\"".into(),
                st_elevation: false,
                elevated_leads: vec![],
                contiguous_pairs: vec![],
                st_depression: false,
                qrs_prolonged: false,
                max_qrs_duration_ms: None,
                tpte_prolonged: false,
                leads: vec![LeadResult {
                    lead: "V2".into(),
                    qrs_onset_ms: Some(0.0),
                    qrs_offset_ms: None,
                    qrs_duration_ms: None,
                    st_mv: Some(0.05),
                    threshold_mv: Some(0.15),
                    t_peak_ms: None,
                    t_end_ms: None,
                    qt_ms: None,
                    tpte_ms: None,
                    t_amplitude_mv: None,
                    flags: vec![],
                    centre_relative_distance: Some(1.5),
                    zone_distance_mm: Some(90.0),
                    zone_relative_distance: Some(2.0),
                    zone_angle_deg: Some(30.0),
                }],
            }],
            geometry: None,
            baseline_ecg: None,
            excluded_sets: vec![],
            zone_block: None,
        }
    }

    /// The first result of a job wins, a corrupt file counts as not done (its job runs
    /// again), and the tables quote what needs quoting.
    #[test]
    fn first_result_wins_and_corrupt_files_run_again() {
        let dir = std::env::temp_dir().join(format!("ct-store-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let store = ResultStore::open(&dir).expect("opens");
        assert!(store.save(&result("a", 0, "w1")).expect("saves"));
        assert!(
            !store.save(&result("a", 0, "w2")).expect("saves"),
            "second copy dropped"
        );
        std::fs::write(dir.join("jobs/b.json"), b"{\"job_id\": \"b\", trunc").expect("write");
        let done = store.finished().expect("reads");
        assert_eq!(done.len(), 1);
        assert_eq!(done["a"].worker, "w1");
        assert!(
            store.save(&result("b", 1, "w1")).expect("saves"),
            "replaces the corrupt file"
        );
        let t = store.write_tables().expect("tables");
        assert_eq!((t.jobs, t.set_rows, t.lead_rows), (2, 2, 2));
        let csv = std::fs::read_to_string(&t.csv).expect("csv");
        assert!(csv.contains("\"baseline, with \"\"quotes\"\"\""), "{csv}");
        assert!(
            csv.lines()
                .nth(1)
                .is_some_and(|l| l.contains(",0.05,0.15,")),
            "{csv}"
        );
        store.clear().expect("clears");
        assert!(store.finished().expect("reads").is_empty());
        std::fs::remove_dir_all(&dir).ok();
    }
}
