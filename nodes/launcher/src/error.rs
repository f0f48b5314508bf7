//! The launcher's one error type.

use std::fmt;
use std::io;
use std::path::PathBuf;

/// Everything that stops a launch file from being loaded or a session from being run.
///
/// A node that crashes is *not* an error: it is a [`crate::SessionOutcome::Failed`] in the
/// report, because the session ran and the caller wants to know how each node ended.
#[derive(Debug, thiserror::Error)]
pub enum LaunchError {
    /// The launch file could not be read at all.
    #[error("{}: cannot read launch file: {source}", path.display())]
    Read {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    /// The launch file was read but is malformed or inconsistent; nothing was started.
    #[error(transparent)]
    Invalid(#[from] InvalidLaunchFile),
    /// A node's process could not be spawned; the nodes already started were stopped.
    #[error("node \"{node}\" could not be started: {source}")]
    Spawn {
        node: String,
        #[source]
        source: io::Error,
    },
    /// A thread to forward a node's output could not be started; the nodes already started
    /// were stopped.
    #[error("cannot start the thread forwarding the output of node \"{node}\": {source}")]
    Thread {
        node: String,
        #[source]
        source: io::Error,
    },
    /// SIGINT/SIGTERM handlers could not be installed, so the launcher could not promise to
    /// stop its children on Ctrl-C; nothing was started.
    #[error("cannot install the SIGINT/SIGTERM handlers: {0}")]
    Signals(#[source] io::Error),
}

/// Which stage found a problem in a launch file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ProblemKind {
    /// Not valid TOML.
    Syntax,
    /// Valid TOML that does not fit the schema: unknown field, wrong type, missing field.
    Schema,
    /// Fits the schema, but the values do not make a runnable session (duplicate names, an
    /// unknown node kind, no task nodes, ...).
    Invalid,
}

/// One thing wrong with a launch file, located as precisely as the parser allows.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Problem {
    /// Which stage found it.
    pub kind: ProblemKind,
    /// 1-based line, when known.
    pub line: Option<usize>,
    /// 1-based column (in characters), when known.
    pub column: Option<usize>,
    /// Dotted path of the field, such as `node[2].role` (0-based index into `[[node]]`);
    /// empty when the problem is not about one field (a syntax error, the file as a whole).
    pub field: String,
    /// What is wrong, for a person.
    pub message: String,
}

/// A launch file that was refused, with every problem found.
///
/// Displays one line per problem, `file:line:col: field: message`, the form editors and
/// terminals turn into a jump to the spot.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub struct InvalidLaunchFile {
    /// The launch file as the caller named it.
    pub file: PathBuf,
    /// At least one problem.
    pub problems: Vec<Problem>,
}

impl fmt::Display for InvalidLaunchFile {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, p) in self.problems.iter().enumerate() {
            if i > 0 {
                writeln!(f)?;
            }
            write!(f, "{}", self.file.display())?;
            if let Some(line) = p.line {
                write!(f, ":{line}")?;
                if let Some(col) = p.column {
                    write!(f, ":{col}")?;
                }
            }
            f.write_str(": ")?;
            if !p.field.is_empty() {
                write!(f, "{}: ", p.field)?;
            }
            f.write_str(&p.message)?;
        }
        Ok(())
    }
}
