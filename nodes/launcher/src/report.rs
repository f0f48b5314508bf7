//! What a session did: the outcome, and how each node ended.
//!
//! These types are what `cardiotwin launch --json` prints, so they derive `Serialize` and
//! their field names are part of the CLI's output contract.

use std::fmt;

use serde::Serialize;

use crate::file::Role;

/// How one node process ended, as the kernel reported it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ExitKind {
    /// The process called `exit` with this status.
    Code(i32),
    /// The process was terminated by this signal number.
    Signal(i32),
}

impl ExitKind {
    /// True for a process that exited with status 0.
    pub fn success(self) -> bool {
        self == ExitKind::Code(0)
    }

    /// True when this is how a well-behaved process ends after being sent SIGTERM: exit 0,
    /// death by SIGTERM itself, or the shells' `128 + 15`.
    pub fn is_clean_stop(self) -> bool {
        matches!(
            self,
            ExitKind::Code(0) | ExitKind::Signal(libc::SIGTERM) | ExitKind::Code(143)
        )
    }
}

/// Reads like the end of a sentence that starts with the node: `node "ecg" {exit}`.
impl fmt::Display for ExitKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            ExitKind::Code(code) => write!(f, "exited with status {code}"),
            ExitKind::Signal(sig) => match signal_name(sig) {
                Some(name) => write!(f, "was killed by signal {sig} ({name})"),
                None => write!(f, "was killed by signal {sig}"),
            },
        }
    }
}

/// The conventional name of a signal number, for messages a person reads.
pub fn signal_name(sig: i32) -> Option<&'static str> {
    Some(match sig {
        libc::SIGHUP => "SIGHUP",
        libc::SIGINT => "SIGINT",
        libc::SIGQUIT => "SIGQUIT",
        libc::SIGILL => "SIGILL",
        libc::SIGTRAP => "SIGTRAP",
        libc::SIGABRT => "SIGABRT",
        libc::SIGBUS => "SIGBUS",
        libc::SIGFPE => "SIGFPE",
        libc::SIGKILL => "SIGKILL",
        libc::SIGUSR1 => "SIGUSR1",
        libc::SIGSEGV => "SIGSEGV",
        libc::SIGUSR2 => "SIGUSR2",
        libc::SIGPIPE => "SIGPIPE",
        libc::SIGALRM => "SIGALRM",
        libc::SIGTERM => "SIGTERM",
        libc::SIGCHLD => "SIGCHLD",
        libc::SIGCONT => "SIGCONT",
        libc::SIGSTOP => "SIGSTOP",
        libc::SIGTSTP => "SIGTSTP",
        libc::SIGXCPU => "SIGXCPU",
        libc::SIGXFSZ => "SIGXFSZ",
        libc::SIGSYS => "SIGSYS",
        _ => return None,
    })
}

/// How the session as a whole ended.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "status", rename_all = "snake_case")]
pub enum SessionOutcome {
    /// Every task node exited 0 and every service stopped cleanly when asked.
    Succeeded,
    /// A node ended the session: it crashed, exited non-zero, a service exited on its own, or
    /// a service had to be SIGKILLed at the end. `reason` completes the sentence
    /// `node "<node>" <reason>`.
    Failed { node: String, reason: String },
    /// The launcher received SIGINT or SIGTERM (or the caller's interrupt flag was raised).
    Interrupted,
    /// `session.timeout_s` passed before the task nodes finished.
    TimedOut { after_s: f64 },
}

/// Reads after the session's name: `session "demo" {outcome}`.
impl fmt::Display for SessionOutcome {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SessionOutcome::Succeeded => f.write_str("succeeded"),
            SessionOutcome::Failed { node, reason } => {
                write!(f, "failed: node \"{node}\" {reason}")
            }
            SessionOutcome::Interrupted => f.write_str("was interrupted"),
            SessionOutcome::TimedOut { after_s } => write!(f, "timed out after {after_s} s"),
        }
    }
}

/// How one node ended.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NodeOutcome {
    /// The node's `name` in the launch file.
    pub name: String,
    /// The node's `kind` in the launch file.
    pub kind: String,
    /// Task or service.
    pub role: Role,
    /// The OS process id it ran as (also its process-group id).
    pub pid: u32,
    /// How the process ended.
    pub exit: ExitKind,
    /// Seconds from spawn until the launcher saw it exit.
    pub runtime_s: f64,
    /// The launcher asked it to stop (SIGTERM) because the session was ending.
    pub stop_requested: bool,
    /// It was still running when the grace period ran out and was SIGKILLed.
    pub force_killed: bool,
}

/// The result of [`crate::run_session`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SessionReport {
    /// The session's `name` in the launch file.
    pub session: String,
    /// How the session ended.
    pub outcome: SessionOutcome,
    /// Every node that was started, in launch-file order.
    pub nodes: Vec<NodeOutcome>,
}

impl SessionReport {
    /// The process exit status for a CLI to return: 0 on success; 1 when a node failed; 130
    /// (the shells' `128 + SIGINT`) when interrupted; 124 (as `timeout(1)`) when timed out.
    pub fn exit_code(&self) -> i32 {
        match self.outcome {
            SessionOutcome::Succeeded => 0,
            SessionOutcome::Failed { .. } => 1,
            SessionOutcome::Interrupted => 130,
            SessionOutcome::TimedOut { .. } => 124,
        }
    }

    /// The outcome of the node called `name`, if it was started.
    pub fn node(&self, name: &str) -> Option<&NodeOutcome> {
        self.nodes.iter().find(|n| n.name == name)
    }
}

/// The outcome line, then one line per node: what `cardiotwin launch` prints at the end.
impl fmt::Display for SessionReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "session \"{}\" {}", self.session, self.outcome)?;
        for n in &self.nodes {
            write!(
                f,
                "  {:<16} {:<12} {:<7} {} after {:.2} s",
                n.name, n.kind, n.role, n.exit, n.runtime_s
            )?;
            if n.force_killed {
                f.write_str(" (SIGKILLed after the grace period)")?;
            } else if n.stop_requested {
                f.write_str(" (asked to stop)")?;
            }
            writeln!(f)?;
        }
        Ok(())
    }
}
