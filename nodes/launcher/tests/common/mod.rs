//! Shared fixtures: launch files whose nodes are `sh -c` scripts taken from `params.sh`, run
//! with the log captured in memory.

#![allow(dead_code)] // each test binary uses a different part

use std::process::Command;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use cardiotwin_launcher::{
    LaunchError, LaunchFile, LogSink, NodeSpec, RunOptions, SessionReport, run_session,
};

/// Every fixture node runs `sh -c <params.sh>`, so a test's whole scenario sits in its launch
/// file.
pub fn sh(node: &NodeSpec) -> Command {
    let script = node
        .params
        .get("sh")
        .and_then(|v| v.as_str())
        .expect("fixture node needs params.sh");
    let mut cmd = Command::new("sh");
    cmd.arg("-c").arg(script);
    cmd
}

pub fn launch(text: &str) -> LaunchFile {
    LaunchFile::from_str(text, "fixture.toml").unwrap_or_else(|e| panic!("fixture invalid:\n{e}"))
}

pub type Buffer = Arc<Mutex<Vec<u8>>>;

pub fn text_of(buf: &Buffer) -> String {
    String::from_utf8_lossy(&buf.lock().expect("log buffer")).into_owned()
}

/// A session running on its own thread, so the test can act on it while it runs.
pub struct Running {
    pub log: Buffer,
    pub interrupt: Arc<AtomicBool>,
    pub started: Instant,
    handle: JoinHandle<Result<SessionReport, LaunchError>>,
}

pub struct Finished {
    pub result: Result<SessionReport, LaunchError>,
    pub log: String,
    pub elapsed: Duration,
}

impl Finished {
    pub fn report(&self) -> &SessionReport {
        match &self.result {
            Ok(r) => r,
            Err(e) => panic!("run_session failed: {e}\nlog:\n{}", self.log),
        }
    }
}

pub fn start(text: &str, handle_signals: bool) -> Running {
    start_with(text, handle_signals, sh)
}

pub fn start_with(
    text: &str,
    handle_signals: bool,
    command_for: fn(&NodeSpec) -> Command,
) -> Running {
    let launch = launch(text);
    let log: Buffer = Arc::new(Mutex::new(Vec::new()));
    let interrupt = Arc::new(AtomicBool::new(false));
    let opts = RunOptions {
        log: LogSink::writer(Arc::clone(&log)),
        handle_signals,
        interrupt: Some(Arc::clone(&interrupt)),
    };
    let handle = std::thread::spawn(move || run_session(&launch, &command_for, &opts));
    Running {
        log,
        interrupt,
        started: Instant::now(),
        handle,
    }
}

impl Running {
    /// Waits (at most 10 s) until the log holds `needle`; returns the log so far.
    pub fn wait_for(&self, needle: &str) -> String {
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            let text = text_of(&self.log);
            if text.contains(needle) {
                return text;
            }
            assert!(
                Instant::now() < deadline,
                "log never showed {needle:?}:\n{text}"
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Waits (at most 30 s, far beyond any fixture) for the session to return.
    pub fn finish(self) -> Finished {
        let deadline = Instant::now() + Duration::from_secs(30);
        while !self.handle.is_finished() {
            assert!(
                Instant::now() < deadline,
                "run_session hung:\n{}",
                text_of(&self.log)
            );
            std::thread::sleep(Duration::from_millis(5));
        }
        let result = self.handle.join().expect("run_session panicked");
        Finished {
            result,
            log: text_of(&self.log),
            elapsed: self.started.elapsed(),
        }
    }
}

pub fn run(text: &str) -> Finished {
    start(text, false).finish()
}

/// The number after `key` in `text` (e.g. `pid=` in `[victim] pid=1234`).
pub fn number_after(text: &str, key: &str) -> u32 {
    let at = text.find(key).expect("key in log") + key.len();
    text[at..]
        .chars()
        .take_while(char::is_ascii_digit)
        .collect::<String>()
        .parse()
        .expect("a number after the key")
}

/// Whether `pid` is gone: no such process, or a zombie that is not ours to reap (it was
/// reparented; its new parent reaps it).
pub fn gone(pid: u32) -> bool {
    // SAFETY: kill with signal 0 only checks existence.
    let exists = unsafe { libc::kill(pid as libc::pid_t, 0) } == 0;
    if !exists {
        return true;
    }
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .map(|s| {
            s.rsplit_once(") ")
                .is_some_and(|(_, rest)| rest.starts_with('Z'))
        })
        .unwrap_or(true)
}

/// Waits up to 2 s for `pid` to be gone (a reparented process is reaped by its new parent a
/// moment later).
pub fn eventually_gone(pid: u32) -> bool {
    let deadline = Instant::now() + Duration::from_secs(2);
    while Instant::now() < deadline {
        if gone(pid) {
            return true;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    false
}

/// True when `pid` is no child of ours any more: it was reaped (no zombie left behind).
pub fn reaped(pid: u32) -> bool {
    let mut status = 0;
    // SAFETY: waitpid with WNOHANG on a specific pid; `status` is a valid out-pointer.
    let rc = unsafe { libc::waitpid(pid as libc::pid_t, &mut status, libc::WNOHANG) };
    rc == -1 && std::io::Error::last_os_error().raw_os_error() == Some(libc::ECHILD)
}
