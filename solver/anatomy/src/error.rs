//! Typed errors. Parse errors name the file (as the caller called it), where in it (line and
//! field, or the XML element) and why, so a broken input is found without a debugger.

use cardiotwin_solver::mesh::MeshError;
use std::path::PathBuf;

/// A malformed, truncated or unsupported input file.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}: {location}: {reason}")]
pub struct ParseError {
    /// The file's name or path as given by the caller.
    pub file: String,
    /// Where: "line 12, field 3", "element <DataArray Name=\"Points\">", "end of file".
    pub location: String,
    pub reason: String,
}

impl ParseError {
    pub fn new(file: &str, location: impl Into<String>, reason: impl Into<String>) -> Self {
        Self {
            file: file.to_owned(),
            location: location.into(),
            reason: reason.into(),
        }
    }

    /// At a 1-based line and field of a text table.
    pub fn at(file: &str, line: usize, field: usize, reason: impl Into<String>) -> Self {
        Self::new(file, format!("line {line}, field {field}"), reason)
    }
}

#[derive(Debug, thiserror::Error)]
pub enum AnatomyError {
    #[error(transparent)]
    Parse(#[from] ParseError),
    #[error("reading {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("writing VTK: {0}")]
    Write(#[from] std::io::Error),
    #[error(transparent)]
    Mesh(#[from] MeshError),
    #[error("parameter `{name}` = {value} is invalid: {reason}")]
    Parameter {
        name: &'static str,
        value: f64,
        reason: &'static str,
    },
    #[error("degenerate geometry: {0}")]
    Degenerate(&'static str),
    #[error("voxel grid of {cells} voxels is too large (limit {limit}); use a coarser spacing")]
    GridTooLarge { cells: u64, limit: u64 },
    #[error("no cell matches activation site `{0}` (no endocardial cell on its ventricle)")]
    ActivationSite(String),
    #[error(
        "requested {requested:.3} of the myocardium affected, but only {available:.3} lies in the \
         eligible region"
    )]
    InfarctTooLarge { requested: f64, available: f64 },
}

impl AnatomyError {
    pub(crate) fn io(path: &std::path::Path, source: std::io::Error) -> Self {
        Self::Io {
            path: path.to_owned(),
            source,
        }
    }

    pub(crate) fn check_range(
        name: &'static str,
        value: f64,
        lo: f64,
        hi: f64,
        reason: &'static str,
    ) -> Result<(), Self> {
        if value.is_finite() && (lo..=hi).contains(&value) {
            Ok(())
        } else {
            Err(Self::Parameter {
                name,
                value,
                reason,
            })
        }
    }
}
