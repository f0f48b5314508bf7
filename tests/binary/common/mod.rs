//! Helpers the binary's integration tests share.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

/// The binary under test, logging at info.
pub fn cardiotwin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_cardiotwin"));
    c.env("RUST_LOG", "info");
    c
}

pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// A folder of this test process, under the system temp dir.
pub fn temp_dir(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("cardiotwin-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

pub fn write_temp(tag: &str, name: &str, text: &str) -> PathBuf {
    let p = temp_dir(tag).join(name);
    std::fs::write(&p, text).expect("write temp file");
    p
}

pub fn stderr_of(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

pub fn stdout_of(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// A TCP port free on loopback right now.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

/// Messages recorded on a bus topic, from `cardiotwin bag info --json` (0 when absent).
pub fn channel_messages(info: &serde_json::Value, topic: &str) -> u64 {
    info["channels"]
        .as_array()
        .and_then(|c| {
            c.iter().find(|c| {
                c["bus_key"]
                    .as_str()
                    .is_some_and(|k| k.ends_with(&format!("/{topic}")))
            })
        })
        .and_then(|c| c["messages"].as_u64())
        .unwrap_or(0)
}

/// A node of the test process on a session's iceoryx2 bus, reporting `running` every 300 ms
/// until dropped: a launch file's `wait_for` names it to hold a run until the test is ready.
pub struct TesterNode {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

pub fn tester_node(session: &str, name: &str) -> TesterNode {
    use cardiotwin_runtime::bus::IceoryxTransport;
    use cardiotwin_runtime::{
        NodeContext, NodeOptions, NodeProgress, NodeState, ShutdownFlag, TransportKind,
    };
    use std::sync::atomic::Ordering;
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let (session, name, flag) = (session.to_string(), name.to_string(), stop.clone());
    let thread = std::thread::spawn(move || {
        let transport = std::sync::Arc::new(
            IceoryxTransport::new(&format!("{session}-{name}")).expect("iceoryx2"),
        );
        let mut opts = NodeOptions::new(&session, TransportKind::Iceoryx2);
        opts.name = Some(name);
        let mut ctx = NodeContext::new(transport, &opts, "test", vec![], ShutdownFlag::default())
            .expect("tester node");
        while !flag.load(Ordering::SeqCst) {
            ctx.report(NodeState::Running, NodeProgress::default())
                .expect("report");
            std::thread::sleep(std::time::Duration::from_millis(300));
        }
    });
    TesterNode {
        stop,
        thread: Some(thread),
    }
}

impl Drop for TesterNode {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// python3 with the independent bag readers (mcap, mcap-ros2-support, rosbags), or None
/// (printed) when python3 itself is missing. Missing packages fail the test: `.ci/run`
/// installs them.
pub fn python_with_bag_readers() -> Option<Command> {
    match Command::new("python3").arg("--version").output() {
        Ok(o) if o.status.success() => {}
        _ => {
            println!("SKIPPED: python3 is not installed, so the independent readers cannot run");
            return None;
        }
    }
    let o = Command::new("python3")
        .args(["-c", "import mcap, mcap_ros2, rosbags"])
        .output()
        .expect("python3 runs");
    assert!(
        o.status.success(),
        "python3 lacks mcap / mcap-ros2-support / rosbags (run .ci/run, which installs the pinned versions): {}",
        stderr_of(&o)
    );
    Some(Command::new("python3"))
}

/// Spawns `cmd` with stdout piped and its stderr read line by line on a thread: the lines
/// come out of the receiver, which ends when the process closes stderr.
pub fn spawn_logged(mut cmd: Command) -> (std::process::Child, std::sync::mpsc::Receiver<String>) {
    use std::io::{BufRead, BufReader};
    let mut child = cmd
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawns");
    let (tx, rx) = std::sync::mpsc::channel();
    let err = child.stderr.take().expect("stderr");
    std::thread::spawn(move || {
        for line in BufReader::new(err).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    (child, rx)
}

/// `cardiotwin launch FILE --json` from the repository root, spawned as `spawn_logged` does.
pub fn spawn_launch(
    file: &std::path::Path,
) -> (std::process::Child, std::sync::mpsc::Receiver<String>) {
    let mut launch = cardiotwin();
    launch
        .current_dir(repo_root())
        .arg("launch")
        .arg(file)
        .arg("--json");
    spawn_logged(launch)
}

/// The pid in the launcher's `node "<node>" (<role> <kind>) started, pid N` line, if `line`
/// is that line.
pub fn started_pid(line: &str, node: &str) -> Option<i32> {
    if !(line.contains(&format!("node \"{node}\" (")) && line.contains(" started, pid ")) {
        return None;
    }
    line.rsplit(' ').next().and_then(|p| p.parse().ok())
}

/// Sends SIGKILL to `pid`.
pub fn sigkill(pid: i32) {
    signal(pid, "KILL");
}

/// Sends the signal `name` (`KILL`, `STOP`, `CONT`, ...) to `pid`.
pub fn signal(pid: i32, name: &str) {
    let status = Command::new("kill")
        .args([&format!("-{name}"), &pid.to_string()])
        .status()
        .expect("kill runs");
    assert!(status.success(), "kill -{name} {pid}");
}

/// Waits for a `launch --json` started with [`spawn_logged`] to exit: its exit code and JSON
/// report; the rest of its log is appended to `log`.
pub fn launch_outcome(
    mut child: std::process::Child,
    rx: std::sync::mpsc::Receiver<String>,
    log: &mut Vec<String>,
) -> (Option<i32>, serde_json::Value) {
    use std::io::Read;
    let mut out = String::new();
    child
        .stdout
        .take()
        .expect("stdout")
        .read_to_string(&mut out)
        .expect("report");
    let code = child.wait().expect("launcher exits");
    log.extend(rx.iter());
    let report = serde_json::from_str(&out).unwrap_or_else(|e| panic!("JSON report ({e}): {out}"));
    (code.code(), report)
}

/// The session's outcome names `node` as killed by SIGKILL.
pub fn assert_sigkilled(report: &serde_json::Value, node: &str) {
    assert_eq!(report["outcome"]["node"], node, "{report}");
    assert!(
        report["outcome"]["reason"]
            .as_str()
            .unwrap_or("")
            .contains("signal 9 (SIGKILL)"),
        "{report}"
    );
}

/// Two network namespaces joined by a veth pair (10.231.0.1 and 10.231.0.2), when this machine lets us make them (root with
/// CAP_SYS_ADMIN); removed on drop.
pub struct Netns {
    names: [String; 2],
    links: [String; 2],
}

fn ip(args: &[&str]) -> bool {
    std::process::Command::new("ip")
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

impl Netns {
    /// Two namespaces named after `tag` (one letter: tests run in parallel) and this process.
    pub fn create(tag: char) -> Option<Self> {
        let id = std::process::id() % 10_000;
        let names = [format!("ct{tag}a-{id}"), format!("ct{tag}b-{id}")];
        let (a, b) = (names[0].as_str(), names[1].as_str());
        let (va, vb) = (format!("ct{tag}a{id}"), format!("ct{tag}b{id}"));
        let ok = ip(&["netns", "add", a])
            && ip(&["netns", "add", b])
            && ip(&[
                "link", "add", &va, "netns", a, "type", "veth", "peer", "name", &vb, "netns", b,
            ])
            && ip(&["-n", a, "addr", "add", "10.231.0.1/24", "dev", &va])
            && ip(&["-n", b, "addr", "add", "10.231.0.2/24", "dev", &vb])
            && ip(&["-n", a, "link", "set", &va, "up"])
            && ip(&["-n", b, "link", "set", &vb, "up"])
            && ip(&["-n", a, "link", "set", "lo", "up"])
            && ip(&["-n", b, "link", "set", "lo", "up"]);
        let ns = Netns {
            names,
            links: [va, vb],
        };
        ok.then_some(ns)
    }

    /// Namespace `i`'s end of the veth pair.
    pub fn link(&self, i: usize) -> &str {
        &self.links[i]
    }

    /// Takes namespace `i`'s end of the link down or up: packets are dropped, not refused.
    pub fn set_link(&self, i: usize, up: bool) {
        let state = if up { "up" } else { "down" };
        assert!(
            ip(&["-n", &self.names[i], "link", "set", &self.links[i], state]),
            "link {state}"
        );
    }

    /// Shapes both ends to `rate` with a token bucket (the kernel here has no netem): large
    /// messages queue and arrive late.
    pub fn throttle(&self, rate: &str) {
        for i in 0..2 {
            let ok = ip(&[
                "netns",
                "exec",
                &self.names[i],
                "tc",
                "qdisc",
                "replace",
                "dev",
                &self.links[i],
                "root",
                "tbf",
                "rate",
                rate,
                "burst",
                "16kbit",
                "latency",
                "10s",
            ]);
            assert!(ok, "tc tbf on {}", self.links[i]);
        }
    }

    /// `cmd` run inside namespace `i`.
    pub fn wrap(&self, i: usize, cmd: &std::process::Command) -> std::process::Command {
        let mut w = std::process::Command::new("ip");
        w.args(["netns", "exec", &self.names[i]])
            .arg(cmd.get_program())
            .args(cmd.get_args());
        for (k, v) in cmd.get_envs() {
            if let Some(v) = v {
                w.env(k, v);
            }
        }
        w
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        for n in &self.names {
            let _ = std::process::Command::new("ip")
                .args(["netns", "del", n])
                .status();
        }
    }
}

/// A launch file for the smallest pipeline with the solver's ECG computed inline (no ecg
/// node, no Vm frames): anatomy at 3 mm, the baseline electrodes, the solver and the
/// diagnosis. `solver_params` are extra `key = value` lines for the solver.
pub fn inline_ecg_launch(session: &str, solver_params: &str) -> String {
    format!(
        r#"[session]
name = "{session}"
timeout_s = 300.0

[[node]]
name = "anatomy"
kind = "anatomy"
[node.params]
spacing_mm = 3.0

[[node]]
name = "electrodes"
kind = "electrodes"
[node.params]
grid = "baseline"

[[node]]
name = "solver"
kind = "solver"
role = "task"
[node.params]
ecg = "inline"
publish_vm = false
wait_for = "diagnosis"
bcl_ms = 500.0
{solver_params}

[[node]]
name = "diagnosis"
kind = "diagnosis"
role = "task"
"#
    )
}

/// An outside Zenoh client (not a cardiotwin node) of the session whose meeting point listens
/// on `endpoint`, retried until `deadline` while the launched node starts listening.
pub fn zenoh_client(endpoint: &str, deadline: std::time::Instant) -> zenoh::Session {
    use zenoh::Wait;
    let mut config = zenoh::Config::default();
    for (k, v) in [
        ("mode", "\"client\"".to_string()),
        ("connect/endpoints", format!("[\"{endpoint}\"]")),
        ("listen/endpoints", "[]".to_string()),
        ("scouting/multicast/enabled", "false".to_string()),
    ] {
        config.insert_json5(k, &v).expect("config");
    }
    loop {
        match zenoh::open(config.clone()).wait() {
            Ok(s) => return s,
            Err(e) => {
                assert!(
                    std::time::Instant::now() < deadline,
                    "could not reach {endpoint}: {e}"
                );
                std::thread::sleep(std::time::Duration::from_millis(100));
            }
        }
    }
}
