//! What can go wrong while recording, reading, repairing or replaying a bag. Every variant that
//! concerns a file names it, so a user can tell which bag is at fault.

use std::path::PathBuf;

use cardiotwin_runtime::BusError;

/// Why a bag could not be written, read, repaired or replayed.
#[derive(Debug, thiserror::Error)]
pub enum BagError {
    #[error("{path}: {op}: {source}")]
    Io {
        path: PathBuf,
        op: &'static str,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {op}: {}", with_causes(source))]
    Mcap {
        path: PathBuf,
        op: &'static str,
        #[source]
        source: mcap::McapError,
    },
    #[error("{path}: not an MCAP file ({reason})")]
    NotMcap { path: PathBuf, reason: String },
    #[error(
        "{path}: damaged after {messages} readable messages: {reason}; `cardiotwin bag repair` keeps the readable part"
    )]
    Damaged {
        path: PathBuf,
        messages: u64,
        reason: String,
    },
    #[error(
        "{path}: unfinished bag (the recorder did not write its summary: {reason}); run `cardiotwin bag repair {path}` first"
    )]
    Unfinished { path: PathBuf, reason: String },
    #[error("{path}: {what}")]
    Content { path: PathBuf, what: String },
    #[error("parameter {name}: {reason}")]
    Param { name: String, reason: String },
    #[error(transparent)]
    Bus(#[from] BusError),
}

/// An error and what caused it: the mcap crate's I/O error says only "I/O error from
/// writing", its cause says "File too large" or "No space left on device".
fn with_causes(e: &dyn std::error::Error) -> String {
    let mut s = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        s.push_str(": ");
        s.push_str(&c.to_string());
        cause = c.source();
    }
    s
}

impl BagError {
    pub(crate) fn io(path: &std::path::Path, op: &'static str, source: std::io::Error) -> Self {
        Self::Io {
            path: path.to_path_buf(),
            op,
            source,
        }
    }

    pub(crate) fn mcap(path: &std::path::Path, op: &'static str, source: mcap::McapError) -> Self {
        Self::Mcap {
            path: path.to_path_buf(),
            op,
            source,
        }
    }
}
