//! The ECG CSV: a header `t_ms,<lead>,...` (any subset of the twelve leads, extra columns
//! ignored), one row per sample, amplitudes in mV.
//!
//! The reader is strict on purpose: a missing sample or a stray character would otherwise shift
//! or corrupt fiducials without any visible sign, so every malformation is refused with its row
//! and column.

use std::collections::BTreeMap;
use std::path::Path;

use crate::error::{ClinicalError, CsvError};
use crate::lead::Lead;

/// Fewest data rows accepted: the derivative windows of the method need a few dozen samples
/// even at low sampling rates.
pub const MIN_ROWS: usize = 16;

/// Relative tolerance on each time step against the first step. Timestamps printed with a few
/// decimals round by far less than 1 %, while a dropped sample is a 100 % jump.
const STEP_TOLERANCE: f64 = 0.01;

/// A multi-lead ECG sampled uniformly.
#[derive(Debug, Clone, PartialEq)]
pub struct Ecg {
    /// Sampling rate, Hz.
    pub sample_rate_hz: f64,
    /// Time of the first sample, ms, as written in the source.
    pub t0_ms: f64,
    /// Samples per lead, mV, all of the same length.
    pub leads: BTreeMap<Lead, Vec<f64>>,
}

impl Ecg {
    /// Samples per lead (0 when there is no lead).
    pub fn len(&self) -> usize {
        self.leads.values().next().map_or(0, Vec::len)
    }

    /// True when there are no samples.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Duration from the first to one past the last sample, ms.
    pub fn duration_ms(&self) -> f64 {
        self.len() as f64 * 1000.0 / self.sample_rate_hz
    }
}

fn parse_cell(row: usize, column: usize, name: &str, cell: &str) -> Result<f64, CsvError> {
    match cell.trim().parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        _ => Err(CsvError::NotANumber {
            row,
            column,
            name: name.to_owned(),
            value: cell.to_owned(),
        }),
    }
}

/// Parses the CSV text. Blank lines are skipped (they still count as rows for the numbering);
/// `\r\n` line ends are accepted.
pub fn parse_csv(text: &str) -> Result<Ecg, CsvError> {
    let mut seen: Vec<Lead> = Vec::new();
    let table = parse_columns(
        text,
        &[],
        &mut |row, column, name| match name.parse::<Lead>() {
            Ok(lead) if lead != Lead::MinusAVR => {
                if seen.contains(&lead) {
                    return Err(CsvError::DuplicateColumn {
                        row,
                        column,
                        name: name.to_owned(),
                    });
                }
                seen.push(lead);
                Ok(true)
            }
            _ => Ok(false),
        },
    )?;
    Ok(Ecg {
        sample_rate_hz: table.sample_rate_hz,
        t0_ms: table.t0_ms,
        leads: seen
            .into_iter()
            .zip(table.columns.into_iter().map(|(_, v)| v))
            .collect(),
    })
}

/// A recorded ECG from a CSV with any column names: every column after `t_ms` is a lead of
/// that name, or, when `leads` maps names to columns (`("II", "MLII")`), just those, renamed.
/// Returns the ECG and the columns it did not read (for a warning); a mapped column that is
/// missing is an error.
pub fn parse_recorded_csv(
    text: &str,
    leads: &[(String, String)],
) -> Result<(crate::record::RecordedEcg, Vec<String>), CsvError> {
    let required: Vec<&str> = leads.iter().map(|(_, c)| c.as_str()).collect();
    let table = parse_columns(text, &required, &mut |_, _, name| {
        Ok(leads.is_empty() || leads.iter().any(|(_, c)| c == name))
    })?;
    let ignored: Vec<String> = table
        .all_names
        .iter()
        .filter(|n| !table.columns.iter().any(|(c, _)| c == *n))
        .cloned()
        .collect();
    let mut out = Vec::new();
    for (column, samples_mv) in table.columns {
        let name = leads
            .iter()
            .find(|(_, c)| *c == column)
            .map_or(column, |(n, _)| n.clone());
        out.push(crate::record::RecordedLead { name, samples_mv });
    }
    Ok((
        crate::record::RecordedEcg {
            rate_hz: table.sample_rate_hz,
            leads: out,
        },
        ignored,
    ))
}

/// The columns of a CSV that `select` chose (given the header's row, the 1-based column and its
/// name), checked row by row.
struct Columns {
    sample_rate_hz: f64,
    t0_ms: f64,
    /// Every column name after `t_ms`.
    all_names: Vec<String>,
    columns: Vec<(String, Vec<f64>)>,
}

fn parse_columns(
    text: &str,
    required: &[&str],
    select: &mut dyn FnMut(usize, usize, &str) -> Result<bool, CsvError>,
) -> Result<Columns, CsvError> {
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim_end_matches('\r')))
        .filter(|(_, l)| !l.trim().is_empty());

    let (header_row, header) = lines.next().ok_or(CsvError::Empty)?;
    let names: Vec<&str> = header.split(',').map(str::trim).collect();
    let first = names.first().copied().unwrap_or_default();
    if first != "t_ms" {
        return Err(CsvError::MissingHeader {
            row: header_row,
            found: first.to_owned(),
        });
    }
    let mut chosen: Vec<usize> = Vec::new();
    for (i, name) in names.iter().enumerate().skip(1) {
        if *name == "t_ms" || names[1..i].contains(name) {
            return Err(CsvError::DuplicateColumn {
                row: header_row,
                column: i + 1,
                name: (*name).to_owned(),
            });
        }
        if select(header_row, i + 1, name)? {
            chosen.push(i);
        }
    }
    // The header alone decides these, before any row is read.
    if let Some(missing) = required.iter().find(|r| !names[1..].contains(r)) {
        return Err(CsvError::MissingColumn {
            name: (*missing).to_owned(),
            found: names[1..].join(","),
        });
    }
    if chosen.is_empty() {
        return Err(CsvError::NoLeadColumns { row: header_row });
    }

    let mut times: Vec<f64> = Vec::new();
    let mut columns: Vec<Vec<f64>> = vec![Vec::new(); chosen.len()];
    let mut first_step: Option<f64> = None;
    for (row, line) in lines {
        let cells: Vec<&str> = line.split(',').collect();
        if cells.len() != names.len() {
            return Err(CsvError::Ragged {
                row,
                expected: names.len(),
                found: cells.len(),
            });
        }
        let t = parse_cell(row, 1, "t_ms", cells[0])?;
        if let Some(&previous_ms) = times.last() {
            let step = t - previous_ms;
            if step <= 0.0 {
                return Err(CsvError::NonIncreasingTime {
                    row,
                    t_ms: t,
                    previous_ms,
                });
            }
            match first_step {
                None => first_step = Some(step),
                Some(expected_ms) => {
                    if (step - expected_ms).abs() > STEP_TOLERANCE * expected_ms {
                        return Err(CsvError::UnevenTimeStep {
                            row,
                            step_ms: step,
                            expected_ms,
                        });
                    }
                }
            }
        }
        times.push(t);
        for (k, col) in chosen.iter().enumerate() {
            columns[k].push(parse_cell(row, col + 1, names[*col], cells[*col])?);
        }
    }
    if times.len() < MIN_ROWS {
        return Err(CsvError::TooFewRows {
            found: times.len(),
            min: MIN_ROWS,
        });
    }
    // The mean step over the whole file is more precise than any single rounded step.
    let n = times.len();
    let mean_step_ms = (times[n - 1] - times[0]) / (n - 1) as f64;
    Ok(Columns {
        sample_rate_hz: 1000.0 / mean_step_ms,
        t0_ms: times[0],
        all_names: names[1..].iter().map(|n| (*n).to_owned()).collect(),
        columns: chosen
            .iter()
            .map(|&c| names[c].to_owned())
            .zip(columns)
            .collect(),
    })
}

/// Reads and parses a CSV file; errors carry the path.
pub fn read_csv(path: &Path) -> Result<Ecg, ClinicalError> {
    let text = std::fs::read_to_string(path).map_err(|source| ClinicalError::Io {
        path: path.to_owned(),
        source,
    })?;
    parse_csv(&text).map_err(|e| ClinicalError::InFile {
        path: path.to_owned(),
        source: Box::new(e.into()),
    })
}
