//! A bag's ECGs and diagnoses as CSV tables, every row named by the sweep job it belongs to
//! (the session's name in a bag that is no sweep), for spreadsheets and scripts.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use cardiotwin_msgs::{Diagnosis, EcgBlock, Header, Message};

use crate::error::BagError;
use crate::jobs::SweepJobs;
use crate::read::{BagVisitor, ChannelRec, MessageHeader, scan};

/// Which table to write.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExportTable {
    /// One row per ECG sample of one electrode set: `t_ms`, a column per lead (mV), `job`.
    Ecg { set_id: u32 },
    /// One row per lead of every Diagnosis: `job`, the set, the lead's fiducials and findings.
    Diagnosis,
}

/// A table made from a bag.
#[derive(Debug, Clone, PartialEq)]
pub struct Exported {
    pub csv: String,
    pub rows: usize,
    /// Recorded messages of these types that did not decode (skipped).
    pub invalid: usize,
    /// Whether the bag was finished (an unfinished one is read up to its last chunk).
    pub complete: bool,
}

/// The recorded EcgBlocks and Diagnoses of a bag, and its sweep jobs.
#[derive(Default)]
struct Collect {
    ecg: Vec<EcgBlock>,
    diagnosis: Vec<Diagnosis>,
    jobs: SweepJobs,
    invalid: usize,
}

impl Collect {
    /// The job a message belongs to, or its session in a bag that is no sweep.
    fn job_of<'a>(&'a self, h: &'a Header) -> &'a str {
        if self.jobs.jobs.is_empty() {
            return &h.session;
        }
        self.jobs.job_of(h).unwrap_or("")
    }
}

impl BagVisitor for Collect {
    fn message(
        &mut self,
        channel: &ChannelRec,
        header: &MessageHeader,
        data: &[u8],
    ) -> Result<(), BagError> {
        // JSON view channels and other types are not CDR of these schemas: skipped.
        let Ok(schema) = cardiotwin_msgs::peek_schema(data) else {
            return Ok(());
        };
        if schema == EcgBlock::schema_id() {
            match EcgBlock::decode(data) {
                Ok(b) => self.ecg.push(b),
                Err(_) => self.invalid += 1,
            }
        } else if schema == Diagnosis::schema_id() {
            match Diagnosis::decode(data) {
                Ok(d) => self.diagnosis.push(d),
                Err(_) => self.invalid += 1,
            }
        } else {
            self.jobs.message(channel, header, data)?;
        }
        Ok(())
    }
}

fn content(path: &Path, what: String) -> BagError {
    BagError::Content {
        path: PathBuf::from(path),
        what,
    }
}

/// ` in job "x"` for messages, or nothing.
fn in_job(job: Option<&str>) -> String {
    job.map(|j| format!(" in job {j:?}")).unwrap_or_default()
}

/// The table `table` of the MCAP file at `path`, only `job`'s rows when given. A bag with no
/// row to write is an error that says what it does hold.
pub fn export_csv(
    path: &Path,
    table: ExportTable,
    job: Option<&str>,
) -> Result<Exported, BagError> {
    let mut c = Collect::default();
    let report = scan(path, &mut c)?;
    let wanted = |j: &str| job.is_none_or(|want| want == j);
    let mut csv = String::new();
    let mut rows = 0;
    match table {
        ExportTable::Ecg { set_id } => {
            let mut leads: Vec<String> = Vec::new();
            for b in &c.ecg {
                let job = c.job_of(&b.header);
                if !wanted(job) {
                    continue;
                }
                let Some(si) = b.electrode_set_ids.iter().position(|&id| id == set_id) else {
                    continue;
                };
                if leads.is_empty() {
                    leads = b.leads.clone();
                    let _ = writeln!(csv, "t_ms,{},job", leads.join(","));
                }
                if b.leads != leads {
                    return Err(content(path, "EcgBlocks with different lead lists".into()));
                }
                let dt_ms = 1000.0 / b.sample_rate_hz;
                for k in 0..b.n_samples as usize {
                    let _ = write!(csv, "{}", b.t0_ms + k as f64 * dt_ms);
                    for li in 0..leads.len() {
                        let v = b
                            .lead(si, li)
                            .and_then(|l| l.get(k))
                            .copied()
                            .unwrap_or(f32::NAN);
                        let _ = write!(csv, ",{v}");
                    }
                    let _ = writeln!(csv, ",{job}");
                    rows += 1;
                }
            }
            if rows == 0 {
                return Err(content(
                    path,
                    format!(
                        "no ECG samples of electrode set {set_id}{} (the bag has {} EcgBlocks)",
                        in_job(job),
                        c.ecg.len()
                    ),
                ));
            }
        }
        ExportTable::Diagnosis => {
            let _ = writeln!(
                csv,
                "job,electrode_set_id,lead,qrs_onset_ms,qrs_offset_ms,qrs_duration_ms,t_peak_ms,t_end_ms,tpte_ms,qt_ms,st_mv,t_amplitude_mv,st_elevation,qrs_prolonged,tpte_prolonged,flags"
            );
            for d in &c.diagnosis {
                let job = c.job_of(&d.header);
                if !wanted(job) {
                    continue;
                }
                for l in &d.leads {
                    let _ = writeln!(
                        csv,
                        "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
                        job,
                        d.electrode_set_id,
                        l.lead,
                        l.qrs_onset_ms,
                        l.qrs_offset_ms,
                        l.qrs_duration_ms,
                        l.t_peak_ms,
                        l.t_end_ms,
                        l.tpte_ms,
                        l.qt_ms,
                        l.st_mv,
                        l.t_amplitude_mv,
                        d.st_elevation,
                        d.qrs_prolonged,
                        d.tpte_prolonged,
                        l.flags.join(";")
                    );
                    rows += 1;
                }
            }
            if rows == 0 {
                return Err(content(
                    path,
                    format!("no Diagnosis messages recorded{}", in_job(job)),
                ));
            }
        }
    }
    Ok(Exported {
        csv,
        rows,
        invalid: c.invalid,
        complete: report.complete,
    })
}
