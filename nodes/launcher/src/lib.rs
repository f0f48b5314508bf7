//! The cardiotwin launcher: reads a launch file, starts each node as its own OS process,
//! forwards their logs under the node's name, and stops the whole session cleanly when it is
//! done, when a node fails, or when the launcher is interrupted.
//!
//! Separate processes rather than threads, so that one node crashing (a solver's segfault, an
//! out-of-memory kill) is reported and contained instead of taking the session down silently,
//! and so that the same nodes run unchanged on one host (iceoryx2) or many (Zenoh).
//!
//! ```no_run
//! use cardiotwin_launcher::{LaunchFile, RunOptions, run_session};
//! use std::process::Command;
//!
//! // The node kinds the `cardiotwin` binary implements; a launch file naming another is refused.
//! const KINDS: &[&str] = &["anatomy", "electrodes", "recorder", "solver", "ecg", "diagnosis"];
//! let launch = LaunchFile::load("launch_configs/demo.toml", KINDS)?;
//! let report = run_session(
//!     &launch,
//!     &|node| {
//!         let mut cmd = Command::new("cardiotwin");
//!         cmd.args(["node", &node.kind, "--name", &node.name, "--session", &launch.session.name]);
//!         cmd
//!     },
//!     &RunOptions::default(),
//! )?;
//! eprint!("{report}");
//! std::process::exit(report.exit_code());
//! # Ok::<(), cardiotwin_launcher::LaunchError>(())
//! ```

mod error;
mod file;
mod report;
pub mod resources;
mod supervise;
mod sys;

pub use error::{InvalidLaunchFile, LaunchError, Problem, ProblemKind};
pub use file::{
    LaunchFile, MAX_GRACE_S, MAX_NAME_LEN, NodeSpec, RecordSpec, Role, SessionSpec, Transport,
    ZenohMode, ZenohSpec,
};
pub use report::{ExitKind, NodeOutcome, SessionOutcome, SessionReport, signal_name};
pub use supervise::{KILL_WAIT, LogSink, MAX_LINE, POLL, RunOptions, run_session};

/// Starts a helper process tied to this one, as the launcher starts nodes: in its own process
/// group, and told to stop (SIGTERM) if this process dies. For programs that manage a few
/// children themselves (`cardiotwin sweep`'s local workers), where one child's exit must not
/// end the others as it ends a launch session.
pub fn spawn_tied(cmd: &mut std::process::Command) -> std::io::Result<std::process::Child> {
    sys::prepare(cmd);
    cmd.spawn()
}

/// Asks a child started by [`spawn_tied`] (and whatever it forked) to stop: SIGTERM to its
/// process group.
pub fn terminate_tied(child: &std::process::Child) -> std::io::Result<()> {
    sys::signal_group(child.id(), libc::SIGTERM)
}
