//! The analysis of results and traces, over the job's result types and no node.
//!
//! The study's analysis and its report (Smith et al., Methods, Statistical analysis; SM1.7,
//! SM1.8): biomarkers by lead, sex and scenario; QRS prolongation; how often heart position
//! alone changes the ST-elevation diagnosis; linear models of each biomarker on myocardial
//! volume, electrode-zone distance and lead-axis angle with variance inflation factors and
//! each factor's share of the sex difference; the effect of each translation and rotation;
//! and, beyond the paper, anatomy-aware ST cut-points. Pure functions over sweep results; the
//! report is one self-contained HTML file and CSV tables.
//!
//! The blind-spot maps ([`blindspot`]): where on the chest a precordial electrode sees a
//! zone's ST elevation, from one job's Vm field or a recorded session, drawn as SVG.

pub mod analysis;
pub mod blindspot;
pub mod config;
pub mod paper;
pub mod report;
pub mod stats;
pub mod svg;
pub mod twin;

use std::path::{Path, PathBuf};

pub use analysis::{Analysis, Biomarker, Calibration, analyse};
pub use config::StudyConfig;
pub use paper::{ComparisonRow, comparison};
pub use report::{ReportFiles, RunSettings, SECTIONS, write_report};

/// Why an analysis or report could not be made.
#[derive(Debug, thiserror::Error)]
pub enum StudyError {
    #[error("{what}: {reason}")]
    Input { what: String, reason: String },
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
}

impl StudyError {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        Self::Io {
            path: path.to_path_buf(),
            source,
        }
    }
}
