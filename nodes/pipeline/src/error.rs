//! Why a stage failed: its input (named) or its computation.

use cardiotwin_msgs::params::ParamError;

#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// A bad input, named: a parameter, a field of a message, a file.
    #[error("{what}: {reason}")]
    Input { what: String, reason: String },
    /// The computation failed (the solver's, on whatever backend, or the lead fields').
    #[error("{0}")]
    Compute(String),
    #[error(transparent)]
    Param(#[from] ParamError),
}

/// A received Anatomy that does not make a mesh is bad input, named as the message.
impl From<crate::message::AnatomyMsgError> for PipelineError {
    fn from(e: crate::message::AnatomyMsgError) -> Self {
        Self::Input {
            what: "anatomy".into(),
            reason: e.to_string(),
        }
    }
}

impl PipelineError {
    pub(crate) fn compute(e: impl std::fmt::Display) -> Self {
        Self::Compute(e.to_string())
    }
}
