//! Typed errors. One enum per input format so a caller can match exactly what was wrong, and
//! one crate-level enum that wraps them with the file path when a `from_path` helper read it.

use std::path::PathBuf;

/// What was wrong with an ECG CSV. Rows are 1-based line numbers of the file (the header is
/// row 1) and columns are 1-based, so the message points at the cell a person would open.
#[derive(Debug, thiserror::Error)]
pub enum CsvError {
    /// The text holds no non-blank line at all.
    #[error("the CSV is empty")]
    Empty,
    /// The first line is not a header starting with `t_ms`.
    #[error("row {row}: missing header, expected the first column to be `t_ms`, found {found:?}")]
    MissingHeader {
        /// Row of the line that should have been the header.
        row: usize,
        /// The first field found there.
        found: String,
    },
    /// A column asked for by name (`--lead NAME=COLUMN`) that the header lacks.
    #[error("no column {name:?} (the header has {found})")]
    MissingColumn {
        /// The column asked for.
        name: String,
        /// The header's columns after t_ms.
        found: String,
    },
    /// The header names no standard lead, so there is nothing to delineate.
    #[error("row {row}: the header names no lead (I, II, III, aVR, aVL, aVF, V1..V6)")]
    NoLeadColumns {
        /// Row of the header.
        row: usize,
    },
    /// A lead (or `t_ms`) appears twice in the header.
    #[error("row {row}, column {column}: duplicate column {name:?}")]
    DuplicateColumn {
        /// Row of the header.
        row: usize,
        /// Column of the second occurrence.
        column: usize,
        /// The duplicated name.
        name: String,
    },
    /// A data row with a different number of fields than the header.
    #[error("row {row}: ragged row, expected {expected} fields as in the header, found {found}")]
    Ragged {
        /// Offending row.
        row: usize,
        /// Fields in the header.
        expected: usize,
        /// Fields in this row.
        found: usize,
    },
    /// A cell of `t_ms` or of a lead column that is not a finite number.
    #[error("row {row}, column {column} ({name}): not a finite number: {value:?}")]
    NotANumber {
        /// Offending row.
        row: usize,
        /// Offending column.
        column: usize,
        /// Header name of the column.
        name: String,
        /// The text of the cell.
        value: String,
    },
    /// Fewer data rows than a delineation needs.
    #[error("only {found} data rows, at least {min} are needed")]
    TooFewRows {
        /// Data rows found.
        found: usize,
        /// Minimum accepted.
        min: usize,
    },
    /// Time that does not increase from one row to the next.
    #[error("row {row}, column 1 (t_ms): time {t_ms} ms does not increase from {previous_ms} ms")]
    NonIncreasingTime {
        /// Offending row.
        row: usize,
        /// Time on this row.
        t_ms: f64,
        /// Time on the row before.
        previous_ms: f64,
    },
    /// A time step that differs from the first step by more than 1 %: a missing or duplicated
    /// sample, which would silently shift every fiducial after it.
    #[error(
        "row {row}, column 1 (t_ms): uneven time step {step_ms} ms, the first step was {expected_ms} ms"
    )]
    UnevenTimeStep {
        /// Offending row.
        row: usize,
        /// The step into this row.
        step_ms: f64,
        /// The first step of the file.
        expected_ms: f64,
    },
}

/// What was wrong with a WFDB header, signal file or annotation file.
#[derive(Debug, thiserror::Error)]
pub enum WfdbError {
    /// The header has no record line.
    #[error("header: no record line")]
    NoRecordLine,
    /// A field of the header that does not parse.
    #[error("header line {line}: bad {field}: {value:?}")]
    BadField {
        /// 1-based line of the header.
        line: usize,
        /// Which field.
        field: &'static str,
        /// The text found.
        value: String,
    },
    /// Multi-segment records (`name/nseg`) are not supported.
    #[error("header line {line}: multi-segment records are not supported")]
    MultiSegment {
        /// 1-based line of the header.
        line: usize,
    },
    /// Fewer signal lines than the record line announces.
    #[error("header: {declared} signals declared, {found} signal lines found")]
    MissingSignalLines {
        /// Signals in the record line.
        declared: usize,
        /// Signal lines present.
        found: usize,
    },
    /// A size read from the header above the cap, refused before anything is allocated.
    #[error("header: {what} = {value} exceeds the cap of {cap}")]
    TooLarge {
        /// Which size.
        what: &'static str,
        /// Value in the header.
        value: u64,
        /// Cap.
        cap: u64,
    },
    /// A storage format other than 212 and 16.
    #[error("signal {signal}: storage format {format} is not supported (212 and 16 are)")]
    UnsupportedFormat {
        /// Signal index.
        signal: usize,
        /// Format number.
        format: u32,
    },
    /// Signals stored in different files, or with different formats, in one decode call.
    #[error("signals are stored in more than one file or format; decode one file at a time")]
    MixedFiles,
    /// The signal file is shorter than the header says.
    #[error("signal file: {needed} bytes needed for {samples} samples per signal, {found} present")]
    Truncated {
        /// Bytes needed.
        needed: u64,
        /// Bytes present.
        found: u64,
        /// Samples per signal in the header.
        samples: u64,
    },
    /// An annotation file that ends in the middle of a record.
    #[error("annotation file: truncated at byte {offset}")]
    AnnotationTruncated {
        /// Byte offset of the incomplete record.
        offset: usize,
    },
    /// A requested signal index beyond the header's signals.
    #[error("signal {signal} requested, the record has {count}")]
    NoSuchSignal {
        /// Requested index.
        signal: usize,
        /// Signals in the record.
        count: usize,
    },
}

/// Every error the crate returns.
#[derive(Debug, thiserror::Error)]
pub enum ClinicalError {
    /// A malformed CSV.
    #[error(transparent)]
    Csv(#[from] CsvError),
    /// A malformed WFDB record or annotation file.
    #[error(transparent)]
    Wfdb(#[from] WfdbError),
    /// A file that could not be read.
    #[error("{}: {source}", path.display())]
    Io {
        /// The path.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// An error in the contents of a file read by a `from_path` helper.
    #[error("{}: {source}", path.display())]
    InFile {
        /// The path.
        path: PathBuf,
        /// What was wrong inside.
        source: Box<ClinicalError>,
    },
    /// An age that is negative or not finite; the ST cut-points depend on it.
    #[error("age {age_years} years is not a finite non-negative number")]
    InvalidAge {
        /// The age given.
        age_years: f64,
    },
    /// A sex other than "F" or "M".
    #[error("sex {0:?} is neither \"F\" nor \"M\"")]
    InvalidSex(String),
    /// A sampling rate that is not finite and positive.
    #[error("sampling rate {hz} Hz is not finite and positive")]
    InvalidSampleRate {
        /// The rate.
        hz: f64,
    },
    /// A beat window that does not lie inside the trace.
    #[error("beat window {start_ms}..{end_ms} ms is outside the trace 0..{trace_ms} ms")]
    BeatWindowOutOfRange {
        /// Window start relative to the first sample.
        start_ms: f64,
        /// Window end relative to the first sample.
        end_ms: f64,
        /// Trace length.
        trace_ms: f64,
    },
    /// A recorded ECG that cannot be delineated as a whole (what is wrong, named).
    #[error("{0}")]
    RecordInput(String),
    /// A beat too short for the sliding windows of the method.
    #[error("beat of {samples} samples at 1 kHz; at least {min} are needed")]
    BeatTooShort {
        /// Samples in the beat.
        samples: usize,
        /// Minimum.
        min: usize,
    },
}
