//! Running a session: one OS process per node, their output forwarded line by line, and a
//! supervisor loop that notices the first node to fail and stops the rest.
//!
//! The loop is single-threaded and polls: each turn it forwards the log lines that arrived
//! (waiting at most [`POLL`] for one), checks every child's status without reaping it, reacts
//! to signals and deadlines, and only then decides whether to stop. Every wait is bounded, so
//! the launcher cannot hang on a child that will not die or a pipe that never closes.

use std::io::{self, BufRead, BufReader, Read, Write};
use std::os::unix::process::ExitStatusExt;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender, TryRecvError};
use std::sync::{Arc, Mutex, OnceLock, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use std::{fmt, thread};

use crate::error::LaunchError;
use crate::file::{LaunchFile, NodeSpec, Role};
use crate::report::{ExitKind, NodeOutcome, SessionOutcome, SessionReport};
use crate::sys;

/// How often child status, signals and deadlines are checked when no log line arrives.
pub const POLL: Duration = Duration::from_millis(20);

/// After SIGKILL, how long to wait for the kernel to report the children dead (and their pipes
/// closed) before giving up and returning anyway.
pub const KILL_WAIT: Duration = Duration::from_secs(2);

/// How long a node's last output may take to arrive after its exit is seen, before the exit is
/// reported anyway (its pipe may be held open by a helper process it left behind).
const EXIT_DRAIN: Duration = Duration::from_millis(100);

/// Longest line forwarded in one piece; longer output is split, so a node printing megabytes
/// without a newline cannot make the launcher buffer it all.
pub const MAX_LINE: usize = 64 * 1024;

/// Lines in flight between the reader threads and the supervisor; when full, readers block and
/// so do the children writing, rather than the launcher growing without bound.
const CHANNEL_LINES: usize = 4096;

/// Where forwarded node output and the launcher's own progress lines go.
#[derive(Clone, Default)]
pub enum LogSink {
    /// The launcher's stderr (what `cardiotwin launch` uses).
    #[default]
    Stderr,
    /// Any writer, e.g. an `Arc<Mutex<Vec<u8>>>` that a test reads back.
    Writer(Arc<Mutex<dyn Write + Send>>),
}

impl LogSink {
    /// A sink writing into `w`; keep a clone of the `Arc` to read it back.
    pub fn writer<W: Write + Send + 'static>(w: Arc<Mutex<W>>) -> Self {
        LogSink::Writer(w)
    }

    /// Writes `bytes` whole. Errors are dropped on purpose: a closed terminal must not stop
    /// the launcher from supervising and stopping its children.
    fn write(&self, bytes: &[u8]) {
        if bytes.is_empty() {
            return;
        }
        match self {
            LogSink::Stderr => {
                let mut err = io::stderr().lock();
                let _ = err.write_all(bytes);
                let _ = err.flush();
            }
            LogSink::Writer(w) => {
                let mut w = w.lock().unwrap_or_else(PoisonError::into_inner);
                let _ = w.write_all(bytes);
                let _ = w.flush();
            }
        }
    }
}

impl fmt::Debug for LogSink {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            LogSink::Stderr => f.write_str("LogSink::Stderr"),
            LogSink::Writer(_) => f.write_str("LogSink::Writer(..)"),
        }
    }
}

/// How [`run_session`] runs, beyond what the launch file says.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Where node output goes, each line prefixed `[node] `, and the launcher's own lines,
    /// prefixed `launch: ` (node names cannot contain ':' or spaces, so the two never clash).
    pub log: LogSink,
    /// Catch SIGINT and SIGTERM for the length of the session and stop the nodes cleanly on
    /// them (outcome `Interrupted`; a second signal skips the grace period). Turn off where
    /// the embedding program handles signals itself, or in tests that run sessions in
    /// parallel in one process and must not all see one signal.
    pub handle_signals: bool,
    /// Raise this flag to stop the session as if interrupted: for embedding programs and
    /// tests.
    pub interrupt: Option<Arc<AtomicBool>>,
}

impl Default for RunOptions {
    fn default() -> Self {
        RunOptions {
            log: LogSink::Stderr,
            handle_signals: true,
            interrupt: None,
        }
    }
}

/// Runs every node of `launch` as its own process until the session ends, and reports how.
///
/// `command_for` builds each node's command (in production `cardiotwin node <kind> ...`); the
/// launcher then sets its stdin to null, pipes its stdout and stderr, and puts it in its own
/// process group, so anything already set for those is replaced.
///
/// The session ends when every task node has exited 0 (`Succeeded`), when any node fails: a
/// task exits non-zero or by a signal, a service exits at all (`Failed`), on SIGINT/SIGTERM or
/// the interrupt flag (`Interrupted`), or at `session.timeout_s` (`TimedOut`). Then every node
/// still running gets SIGTERM (to its whole process group), then SIGKILL after
/// `shutdown_grace_s`; every child is reaped and its remaining output forwarded before this
/// returns. After a success, a service that had to be SIGKILLed, or exited other than cleanly
/// when asked to stop, turns the outcome into `Failed` naming it.
///
/// Returns `Err` only when the session could not be set up: a node that cannot be spawned
/// (the nodes already started are stopped first) or signal handlers that cannot be installed.
pub fn run_session(
    launch: &LaunchFile,
    command_for: &dyn Fn(&NodeSpec) -> Command,
    opts: &RunOptions,
) -> Result<SessionReport, LaunchError> {
    let signals = if opts.handle_signals {
        Some(SignalGuard::install()?)
    } else {
        None
    };
    let (tx, rx) = mpsc::sync_channel(CHANNEL_LINES);
    let mut sup = Supervisor {
        launch,
        sink: &opts.log,
        grace: Duration::from_secs_f64(launch.session.shutdown_grace_s),
        procs: Vec::with_capacity(launch.nodes.len()),
        rx,
        signals,
        user_interrupt: opts.interrupt.clone(),
        began: Instant::now(),
        pending: Vec::new(),
    };
    sup.announce(&format!(
        "session \"{}\": starting {} node(s) over {}",
        launch.session.name,
        launch.nodes.len(),
        launch.session.transport
    ));
    for spec in &launch.nodes {
        if let Err(e) = sup.start(spec, command_for, &tx) {
            drop(tx);
            sup.announce(&format!("{e}; stopping the nodes already started"));
            let _ = sup.supervise(Some(SessionOutcome::Failed {
                node: spec.name.clone(),
                reason: "could not be started".into(),
            }));
            return Err(e);
        }
    }
    // Only the readers hold senders now.
    drop(tx);
    let outcome = sup.supervise(None);
    Ok(sup.report(outcome))
}

/// A line of output or the end of one stream, from a reader thread.
enum Event {
    Line(usize, Vec<u8>),
    Closed(usize),
}

/// One node process and what the supervisor knows about it.
struct Proc<'a> {
    spec: &'a NodeSpec,
    child: Child,
    pid: u32,
    started: Instant,
    exit: Option<(ExitKind, Instant)>,
    /// Set when the exit status came from `try_wait`, which reaps.
    reaped: bool,
    /// Reader threads whose stream has not reached end-of-file.
    open_streams: u8,
    readers: Vec<JoinHandle<()>>,
    stop_requested: bool,
    sigkill_sent: bool,
}

impl Proc<'_> {
    /// Still running, or something in its process group still holds its output pipes open.
    fn lingering(&self) -> bool {
        self.exit.is_none() || self.open_streams > 0
    }
}

/// Deadlines once the session is stopping.
struct Stopping {
    sigkill_at: Instant,
    sigkill_sent_at: Option<Instant>,
}

struct Supervisor<'a> {
    launch: &'a LaunchFile,
    sink: &'a LogSink,
    grace: Duration,
    procs: Vec<Proc<'a>>,
    rx: Receiver<Event>,
    signals: Option<SignalGuard>,
    user_interrupt: Option<Arc<AtomicBool>>,
    began: Instant,
    /// Output gathered in one turn, written to the sink in one call.
    pending: Vec<u8>,
}

impl<'a> Supervisor<'a> {
    fn start(
        &mut self,
        spec: &'a NodeSpec,
        command_for: &dyn Fn(&NodeSpec) -> Command,
        tx: &SyncSender<Event>,
    ) -> Result<(), LaunchError> {
        let mut cmd = command_for(spec);
        cmd.stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        sys::prepare(&mut cmd);
        let mut child = cmd.spawn().map_err(|source| LaunchError::Spawn {
            node: spec.name.clone(),
            source,
        })?;
        let pid = child.id();
        let streams: [(Option<Box<dyn Read + Send>>, &str); 2] = [
            (
                child
                    .stdout
                    .take()
                    .map(|s| Box::new(s) as Box<dyn Read + Send>),
                "stdout",
            ),
            (
                child
                    .stderr
                    .take()
                    .map(|s| Box::new(s) as Box<dyn Read + Send>),
                "stderr",
            ),
        ];
        let index = self.procs.len();
        self.procs.push(Proc {
            spec,
            child,
            pid,
            started: Instant::now(),
            exit: None,
            reaped: false,
            open_streams: 0,
            readers: Vec::new(),
            stop_requested: false,
            sigkill_sent: false,
        });
        self.announce(&format!(
            "node \"{}\" ({} {}) started, pid {pid}",
            spec.name, spec.role, spec.kind
        ));
        for (stream, which) in streams {
            let Some(stream) = stream else { continue };
            let tx = tx.clone();
            let handle = thread::Builder::new()
                .name(format!("launch-{}-{which}", spec.name))
                .spawn(move || forward(index, stream, tx))
                .map_err(|source| LaunchError::Thread {
                    node: spec.name.clone(),
                    source,
                })?;
            let p = &mut self.procs[index];
            p.readers.push(handle);
            p.open_streams += 1;
        }
        Ok(())
    }

    /// The supervision loop; `initial` is set when the session must stop straight away.
    fn supervise(&mut self, initial: Option<SessionOutcome>) -> SessionOutcome {
        let timeout = self.launch.session.timeout_s.map(Duration::from_secs_f64);
        let mut outcome = initial;
        let mut stopping: Option<Stopping> = None;
        loop {
            self.pump(POLL);
            let now = Instant::now();

            let exited = self.poll_exits();
            self.drain_exited(&exited);
            for i in exited {
                let spec: &'a NodeSpec = self.procs[i].spec;
                let Some((exit, at)) = self.procs[i].exit else {
                    continue;
                };
                let runtime = at.duration_since(self.procs[i].started).as_secs_f64();
                let failure = match (&outcome, spec.role) {
                    (Some(_), _) => None,
                    (None, Role::Task) if exit.success() => None,
                    (None, Role::Task) => Some(exit.to_string()),
                    (None, Role::Service) => {
                        Some(format!("{exit} while the session was still running"))
                    }
                };
                match failure {
                    None => self.announce(&format!(
                        "node \"{}\" {exit} after {runtime:.2} s",
                        spec.name
                    )),
                    Some(reason) => {
                        self.announce(&format!(
                            "node \"{}\" {reason} (after {runtime:.2} s): stopping the session",
                            spec.name
                        ));
                        outcome = Some(SessionOutcome::Failed {
                            node: spec.name.clone(),
                            reason,
                        });
                    }
                }
            }
            if outcome.is_none()
                && self
                    .procs
                    .iter()
                    .filter(|p| p.spec.role == Role::Task)
                    .all(|p| p.exit.is_some())
            {
                self.announce("every task node finished");
                outcome = Some(SessionOutcome::Succeeded);
            }

            if let Some(sig) = self.signals.as_ref().and_then(SignalGuard::take) {
                let name = crate::report::signal_name(sig).unwrap_or("a signal");
                match (&outcome, &mut stopping) {
                    (None, _) => {
                        self.announce(&format!("received {name}: stopping the session"));
                        outcome = Some(SessionOutcome::Interrupted);
                    }
                    (Some(_), Some(st)) if st.sigkill_sent_at.is_none() => {
                        self.announce(&format!(
                            "received {name} again: killing the remaining nodes now"
                        ));
                        st.sigkill_at = now;
                    }
                    _ => {}
                }
            }
            if outcome.is_none()
                && self
                    .user_interrupt
                    .as_ref()
                    .is_some_and(|f| f.load(Ordering::SeqCst))
            {
                self.announce("interrupted by the caller: stopping the session");
                outcome = Some(SessionOutcome::Interrupted);
            }
            if let Some(limit) = timeout
                && outcome.is_none()
                && now.duration_since(self.began) >= limit
            {
                self.announce(&format!(
                    "session.timeout_s = {} s reached: stopping the session",
                    limit.as_secs_f64()
                ));
                outcome = Some(SessionOutcome::TimedOut {
                    after_s: limit.as_secs_f64(),
                });
            }

            if outcome.is_some() && stopping.is_none() {
                self.request_stop();
                stopping = Some(Stopping {
                    sigkill_at: now + self.grace,
                    sigkill_sent_at: None,
                });
            }
            if let Some(st) = &mut stopping {
                if st.sigkill_sent_at.is_none()
                    && now >= st.sigkill_at
                    && self.procs.iter().any(Proc::lingering)
                {
                    self.kill_remaining();
                    st.sigkill_sent_at = Some(now);
                }
                if !self.procs.iter().any(Proc::lingering) {
                    break;
                }
                if st
                    .sigkill_sent_at
                    .is_some_and(|at| now.duration_since(at) >= KILL_WAIT)
                {
                    for p in self.procs.iter().filter(|p| p.lingering()) {
                        let what = if p.exit.is_none() {
                            "is still running after SIGKILL"
                        } else {
                            "exited, but its output is still held open by a process that \
                             left its process group"
                        };
                        self.pending.extend_from_slice(
                            format!("launch: node \"{}\" {what}; giving up on it\n", p.spec.name)
                                .as_bytes(),
                        );
                    }
                    break;
                }
            }
        }
        self.pump(Duration::ZERO);
        self.reap();
        // `outcome` is always set before the loop can break (stopping needs an outcome).
        let outcome = outcome.unwrap_or(SessionOutcome::Interrupted);
        self.judge_stop(outcome)
    }

    /// Forwards the output that has arrived, waiting up to `wait` for the first line.
    fn pump(&mut self, wait: Duration) {
        let mut first = if wait.is_zero() {
            None
        } else {
            match self.rx.recv_timeout(wait) {
                Ok(ev) => Some(ev),
                Err(RecvTimeoutError::Timeout) => None,
                // Every stream is closed (nodes may close their output and run on): still
                // wait, or the loop would spin.
                Err(RecvTimeoutError::Disconnected) => {
                    thread::sleep(wait);
                    None
                }
            }
        };
        // Bounded, so a flood of output cannot starve the status checks.
        for _ in 0..CHANNEL_LINES {
            let ev = match first.take() {
                Some(ev) => ev,
                None => match self.rx.try_recv() {
                    Ok(ev) => ev,
                    Err(TryRecvError::Empty | TryRecvError::Disconnected) => break,
                },
            };
            match ev {
                Event::Line(i, line) => {
                    let name = &self.procs[i].spec.name;
                    self.pending.reserve(name.len() + line.len() + 4);
                    self.pending.push(b'[');
                    self.pending.extend_from_slice(name.as_bytes());
                    self.pending.extend_from_slice(b"] ");
                    self.pending.extend_from_slice(&line);
                    self.pending.push(b'\n');
                }
                Event::Closed(i) => {
                    let p = &mut self.procs[i];
                    p.open_streams = p.open_streams.saturating_sub(1);
                }
            }
        }
        self.flush();
    }

    /// Gives the output a just-exited node wrote last (a panic message, say) up to
    /// [`EXIT_DRAIN`] to arrive, so that it is forwarded before the launcher reports the exit.
    fn drain_exited(&mut self, exited: &[usize]) {
        let until = Instant::now() + EXIT_DRAIN;
        while exited.iter().any(|&i| self.procs[i].open_streams > 0) && Instant::now() < until {
            self.pump(Duration::from_millis(5));
        }
    }

    fn flush(&mut self) {
        self.sink.write(&self.pending);
        self.pending.clear();
    }

    /// A line of the launcher's own, in the same stream as the nodes' output so the order of
    /// events is plain.
    fn announce(&mut self, msg: &str) {
        tracing::debug!(target: "cardiotwin_launcher", "{msg}");
        self.pending.extend_from_slice(b"launch: ");
        self.pending.extend_from_slice(msg.as_bytes());
        self.pending.push(b'\n');
        self.flush();
    }

    /// Records the exit of every child that has exited since the last turn; returns their
    /// indices.
    fn poll_exits(&mut self) -> Vec<usize> {
        let mut newly = Vec::new();
        for (i, p) in self.procs.iter_mut().enumerate() {
            if p.exit.is_some() {
                continue;
            }
            let exit = match sys::peek_exit(p.pid) {
                Ok(exit) => exit,
                // Someone else is reaping children (or waitid is unavailable): fall back on
                // std, which reaps.
                Err(_) => match p.child.try_wait() {
                    Ok(Some(status)) => {
                        p.reaped = true;
                        Some(exit_kind(status))
                    }
                    Ok(None) => None,
                    Err(e) => {
                        tracing::warn!(node = %p.spec.name, "cannot read exit status: {e}");
                        p.reaped = true;
                        Some(ExitKind::Code(-1))
                    }
                },
            };
            if let Some(exit) = exit {
                p.exit = Some((exit, Instant::now()));
                newly.push(i);
            }
        }
        newly
    }

    /// SIGTERM to the process group of every node still running (or whose helpers still hold
    /// its output open).
    fn request_stop(&mut self) {
        let mut names = Vec::new();
        for p in self.procs.iter_mut().filter(|p| p.lingering()) {
            if let Err(e) = sys::signal_group(p.pid, libc::SIGTERM) {
                tracing::warn!(node = %p.spec.name, "cannot send SIGTERM: {e}");
            }
            if p.exit.is_none() {
                p.stop_requested = true;
                let spec: &'a NodeSpec = p.spec;
                names.push(spec.name.as_str());
            }
        }
        if !names.is_empty() {
            let msg = format!(
                "stopping {}: SIGTERM now, SIGKILL after {} s",
                names.join(", "),
                self.grace.as_secs_f64()
            );
            self.announce(&msg);
        }
    }

    fn kill_remaining(&mut self) {
        let mut names = Vec::new();
        for p in self.procs.iter_mut().filter(|p| p.lingering()) {
            if let Err(e) = sys::signal_group(p.pid, libc::SIGKILL) {
                tracing::warn!(node = %p.spec.name, "cannot send SIGKILL: {e}");
            }
            p.sigkill_sent = true;
            names.push(p.spec.name.clone());
        }
        if !names.is_empty() {
            self.announce(&format!("sending SIGKILL to {}", names.join(", ")));
        }
    }

    /// Reaps every child (they have all exited unless SIGKILL itself failed) and joins the
    /// reader threads that finished; a reader still blocked on a pipe held open by an escaped
    /// grandchild is left to end on its own.
    fn reap(&mut self) {
        for p in &mut self.procs {
            if !p.reaped && p.exit.is_some() {
                match p.child.wait() {
                    Ok(_) => p.reaped = true,
                    Err(e) => tracing::warn!(node = %p.spec.name, "cannot reap: {e}"),
                }
            }
            if p.open_streams == 0 {
                for h in p.readers.drain(..) {
                    let _ = h.join();
                }
            }
        }
    }

    /// After a success, services must have stopped cleanly when asked: one that needed
    /// SIGKILL, or exited with an error, fails the session.
    fn judge_stop(&self, outcome: SessionOutcome) -> SessionOutcome {
        if outcome != SessionOutcome::Succeeded {
            return outcome;
        }
        let grace = self.grace.as_secs_f64();
        let mut verdict = None;
        for p in self.procs.iter().filter(|p| p.stop_requested) {
            let reason = match p.exit {
                Some((ExitKind::Signal(libc::SIGKILL), _)) if p.sigkill_sent => {
                    format!("did not stop within {grace} s of SIGTERM and was killed with SIGKILL")
                }
                Some((exit, _)) if !exit.is_clean_stop() => format!("{exit} when asked to stop"),
                Some(_) => continue,
                None => "could not be stopped, even with SIGKILL".into(),
            };
            verdict = Some(SessionOutcome::Failed {
                node: p.spec.name.clone(),
                reason,
            });
            break;
        }
        verdict.unwrap_or(outcome)
    }

    fn report(&mut self, outcome: SessionOutcome) -> SessionReport {
        let now = Instant::now();
        let nodes = self
            .procs
            .iter()
            .map(|p| {
                let (exit, at) = p.exit.unwrap_or((ExitKind::Signal(libc::SIGKILL), now));
                NodeOutcome {
                    name: p.spec.name.clone(),
                    kind: p.spec.kind.clone(),
                    role: p.spec.role,
                    pid: p.pid,
                    exit,
                    runtime_s: at.duration_since(p.started).as_secs_f64(),
                    stop_requested: p.stop_requested,
                    force_killed: p.sigkill_sent && exit == ExitKind::Signal(libc::SIGKILL),
                }
            })
            .collect();
        let report = SessionReport {
            session: self.launch.session.name.clone(),
            outcome,
            nodes,
        };
        self.announce(&format!(
            "session \"{}\" {}",
            report.session, report.outcome
        ));
        report
    }
}

fn exit_kind(status: std::process::ExitStatus) -> ExitKind {
    match (status.code(), status.signal()) {
        (Some(code), _) => ExitKind::Code(code),
        (None, Some(sig)) => ExitKind::Signal(sig),
        (None, None) => ExitKind::Code(-1),
    }
}

/// A reader thread: sends `stream` line by line until end-of-file, then `Closed`.
fn forward(index: usize, stream: Box<dyn Read + Send>, tx: SyncSender<Event>) {
    let mut reader = BufReader::with_capacity(MAX_LINE, stream);
    let mut buf = Vec::new();
    loop {
        buf.clear();
        match (&mut reader)
            .take(MAX_LINE as u64)
            .read_until(b'\n', &mut buf)
        {
            Ok(0) => break,
            Ok(_) => {
                if buf.last() == Some(&b'\n') {
                    buf.pop();
                    if buf.last() == Some(&b'\r') {
                        buf.pop();
                    }
                }
                if tx
                    .send(Event::Line(index, std::mem::take(&mut buf)))
                    .is_err()
                {
                    // The supervisor has returned; nobody is listening any more.
                    return;
                }
            }
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(_) => break,
        }
    }
    let _ = tx.send(Event::Closed(index));
}

/// SIGINT/SIGTERM caught for the length of one session.
///
/// signal-hook never puts back a signal's default action, so that a process whose session is
/// over can still be stopped with Ctrl-C, a conditional "default action" is registered once per
/// process ahead of the sessions' flags, and armed whenever no session is running.
struct SignalGuard {
    ids: Vec<signal_hook::SigId>,
    sigint: Arc<AtomicBool>,
    sigterm: Arc<AtomicBool>,
}

/// Armed (true) while no session runs: SIGINT/SIGTERM then act as if never caught.
static DEFAULT_WHEN_IDLE: OnceLock<Result<Arc<AtomicBool>, String>> = OnceLock::new();
/// Sessions running now, so the idle default is re-armed only when the last one ends.
static ACTIVE_SESSIONS: Mutex<usize> = Mutex::new(0);

impl SignalGuard {
    fn install() -> Result<Self, LaunchError> {
        let idle = DEFAULT_WHEN_IDLE
            .get_or_init(|| {
                let flag = Arc::new(AtomicBool::new(true));
                for sig in [libc::SIGINT, libc::SIGTERM] {
                    signal_hook::flag::register_conditional_default(sig, Arc::clone(&flag))
                        .map_err(|e| e.to_string())?;
                }
                Ok(flag)
            })
            .as_ref()
            .map_err(|e| LaunchError::Signals(io::Error::other(e.clone())))?;
        {
            let mut active = ACTIVE_SESSIONS
                .lock()
                .unwrap_or_else(PoisonError::into_inner);
            *active += 1;
            idle.store(false, Ordering::SeqCst);
        }
        let mut guard = SignalGuard {
            ids: Vec::new(),
            sigint: Arc::new(AtomicBool::new(false)),
            sigterm: Arc::new(AtomicBool::new(false)),
        };
        for (sig, flag) in [
            (libc::SIGINT, Arc::clone(&guard.sigint)),
            (libc::SIGTERM, Arc::clone(&guard.sigterm)),
        ] {
            // On error `guard` drops, undoing what was registered so far.
            let id = signal_hook::flag::register(sig, flag).map_err(LaunchError::Signals)?;
            guard.ids.push(id);
        }
        Ok(guard)
    }

    /// The signal received since the last call, if any (each delivery is reported once).
    fn take(&self) -> Option<i32> {
        if self.sigint.swap(false, Ordering::SeqCst) {
            Some(libc::SIGINT)
        } else if self.sigterm.swap(false, Ordering::SeqCst) {
            Some(libc::SIGTERM)
        } else {
            None
        }
    }
}

impl Drop for SignalGuard {
    fn drop(&mut self) {
        for id in self.ids.drain(..) {
            signal_hook::low_level::unregister(id);
        }
        let mut active = ACTIVE_SESSIONS
            .lock()
            .unwrap_or_else(PoisonError::into_inner);
        *active = active.saturating_sub(1);
        if *active == 0
            && let Some(Ok(idle)) = DEFAULT_WHEN_IDLE.get()
        {
            idle.store(true, Ordering::SeqCst);
        }
    }
}

impl fmt::Debug for SignalGuard {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("SignalGuard").finish_non_exhaustive()
    }
}
