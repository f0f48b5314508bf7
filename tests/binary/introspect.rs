//! `cardiotwin node list` and `cardiotwin topic list|echo|hz` against real sessions: a
//! launcher with an anatomy service and a solver that sits waiting (`wait_for = "nobody"`),
//! on iceoryx2 and on Zenoh (explicit loopback endpoints, no multicast).

mod common;

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Output, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use common::{free_port, stderr_of};
use serde_json::Value;

fn cardiotwin() -> Command {
    let mut c = common::cardiotwin();
    c.env("RUST_LOG", "info,zenoh=error,zenoh_transport=error");
    c
}

fn write_temp(name: &str, text: &str) -> PathBuf {
    common::write_temp("introspect", name, text)
}

fn run(args: &[&str]) -> Output {
    cardiotwin().args(args).output().expect("cardiotwin runs")
}

fn json_of(o: &Output) -> Value {
    assert!(
        o.status.success(),
        "exit {:?}: {}",
        o.status.code(),
        stderr_of(o)
    );
    serde_json::from_slice(&o.stdout).unwrap_or_else(|e| {
        panic!(
            "not JSON ({e}): {}\n{}",
            String::from_utf8_lossy(&o.stdout),
            stderr_of(o)
        )
    })
}

/// A running launcher; SIGTERM and wait when dropped, so no test leaves nodes behind.
struct Session {
    child: Child,
    id: String,
    anatomy_pid: u32,
    solver_pid: u32,
    log: Vec<String>,
}

impl Session {
    /// Launches `toml` (session name `name`) and waits until the solver sits waiting.
    fn launch(name: &str, toml: &str, bus: &[&str]) -> Self {
        let file = write_temp(&format!("{name}.toml"), toml);
        let mut child = cardiotwin()
            .arg("launch")
            .arg(&file)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("launch starts");
        let stderr = child.stderr.take().expect("stderr");
        let (tx, rx) = mpsc::channel::<String>();
        std::thread::spawn(move || {
            for l in BufReader::new(stderr).lines().map_while(Result::ok) {
                let _ = tx.send(l);
            }
        });
        // The session id is the launch file's name (or, from older launchers, `<name>-<pid>`):
        // found below through `node list`'s session discovery.
        let id = String::new();
        let mut s = Self {
            child,
            id,
            anatomy_pid: 0,
            solver_pid: 0,
            log: Vec::new(),
        };
        let pid_of = |l: &str| l.rsplit(' ').next().and_then(|p| p.parse::<u32>().ok());
        // Generous: two cores shared with other builds.
        let deadline = Instant::now() + Duration::from_secs(120);
        let mut waiting = false;
        while !(waiting && s.anatomy_pid != 0 && s.solver_pid != 0) {
            assert!(
                Instant::now() < deadline,
                "the session never got going: {:#?}",
                s.log
            );
            if let Ok(l) = rx.recv_timeout(Duration::from_millis(100)) {
                if l.contains("node \"anatomy\" (service anatomy) started, pid ") {
                    s.anatomy_pid = pid_of(&l).unwrap_or(0);
                }
                if l.contains("node \"solver\" (task solver) started, pid ") {
                    s.solver_pid = pid_of(&l).unwrap_or(0);
                }
                waiting |= l.starts_with("[solver]") && l.contains("waiting for");
                s.log.push(l);
            }
        }
        s.id = s.discover(name, bus);
        s
    }

    /// The session id: the launch file's name, or `<name>-<launcher pid>` (older launchers).
    fn discover(&self, name: &str, bus: &[&str]) -> String {
        let candidates = [name.to_string(), format!("{name}-{}", self.child.id())];
        candidates
            .iter()
            .find(|c| {
                let mut args = vec![
                    "topic",
                    "list",
                    "--session",
                    c.as_str(),
                    "--wait-s",
                    "0.3",
                    "--json",
                ];
                args.extend_from_slice(bus);
                let o = run(&args);
                serde_json::from_slice::<Value>(&o.stdout)
                    .ok()
                    .and_then(|v| v["topics"].as_array().map(|t| !t.is_empty()))
                    .unwrap_or(false)
            })
            .cloned()
            .unwrap_or_else(|| name.to_string())
    }
}

impl Drop for Session {
    fn drop(&mut self) {
        let _ = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status();
        let _ = self.child.wait();
    }
}

/// Anatomy as a service and a solver that waits for a node that never comes. `zenoh`: the
/// session's `[zenoh]` table and the anatomy node's own endpoints, or empty on iceoryx2.
fn launch_file(name: &str, transport: &str, zenoh: (&str, &str)) -> String {
    let (table, anatomy) = zenoh;
    format!(
        r#"[session]
name = "{name}"
transport = "{transport}"
shutdown_grace_s = 3.0
timeout_s = 300.0
{table}
[[node]]
name = "anatomy"
kind = "anatomy"
role = "service"
{anatomy}
[node.params]
subject = "female"
spacing_mm = 4.0

[[node]]
name = "solver"
kind = "solver"
role = "task"
[node.params]
wait_for = "nobody"
"#
    )
}

fn node<'a>(list: &'a Value, name: &str) -> &'a Value {
    list["nodes"]
        .as_array()
        .and_then(|n| n.iter().find(|n| n["name"] == name))
        .unwrap_or_else(|| panic!("node {name} missing: {list:#}"))
}

fn topic<'a>(list: &'a Value, name: &str) -> &'a Value {
    list["topics"]
        .as_array()
        .and_then(|t| t.iter().find(|t| t["topic"] == name))
        .unwrap_or_else(|| panic!("topic {name} missing: {list:#}"))
}

/// What both transports must show of a running session; `bus` selects the transport.
fn check_session(s: &Session, bus: &[&str]) {
    let args = |extra: &[&str]| -> Vec<String> {
        extra.iter().chain(bus).map(|a| a.to_string()).collect()
    };
    let run_v = |v: Vec<String>| {
        let refs: Vec<&str> = v.iter().map(String::as_str).collect();
        run(&refs)
    };

    // node list: both nodes, with the kind, state and pid the launcher reported.
    let list = json_of(&run_v(args(&[
        "node",
        "list",
        "--session",
        &s.id,
        "--json",
    ])));
    let anatomy = node(&list, "anatomy");
    assert_eq!(anatomy["kind"], "anatomy", "{list:#}");
    assert_eq!(anatomy["state"], "running", "{list:#}");
    assert_eq!(anatomy["pid"], s.anatomy_pid, "{list:#}");
    assert_eq!(anatomy["session"], s.id.as_str(), "{list:#}");
    assert!(
        anatomy["last_seen_s"].as_f64().is_some_and(|t| t < 5.0),
        "{list:#}"
    );
    let solver = node(&list, "solver");
    assert_eq!(solver["kind"], "solver", "{list:#}");
    // It waits for a node that never comes: it has not started stepping.
    assert_eq!(solver["state"], "starting", "{list:#}");
    assert_eq!(solver["pid"], s.solver_pid, "{list:#}");
    assert!(
        solver["host"].as_str().is_some_and(|h| !h.is_empty()),
        "{list:#}"
    );
    assert_eq!(list["nodes"].as_array().map(Vec::len), Some(2), "{list:#}");

    // Without --session the session is discovered.
    let all = json_of(&run_v(args(&["node", "list", "--json"])));
    assert!(
        all["sessions"]
            .as_array()
            .is_some_and(|a| a.iter().any(|x| x == s.id.as_str())),
        "{all:#}"
    );
    assert!(
        all["nodes"].as_array().is_some_and(|n| n
            .iter()
            .any(|n| n["session"] == s.id.as_str() && n["name"] == "solver")),
        "{all:#}"
    );

    // topic list: the latched anatomy and the status topic, with their schemas.
    let topics = json_of(&run_v(args(&[
        "topic",
        "list",
        "--session",
        &s.id,
        "--json",
    ])));
    let a = topic(&topics, "anatomy");
    assert_eq!(a["schema"], "cardiotwin_msgs/msg/Anatomy@2", "{topics:#}");
    assert_eq!(a["latched"], true, "{topics:#}");
    assert!(
        a["sources"]
            .as_array()
            .is_some_and(|x| x.iter().any(|n| n == "anatomy")),
        "{topics:#}"
    );
    let st = topic(&topics, "status");
    assert_eq!(
        st["schema"], "cardiotwin_msgs/msg/NodeStatus@1",
        "{topics:#}"
    );
    topic(&topics, "params-solver");

    // topic echo: the latched anatomy, decoded, its arrays summarised.
    let o = run_v(args(&[
        "topic",
        "echo",
        "anatomy",
        "--session",
        &s.id,
        "--count",
        "1",
        "--json",
    ]));
    assert!(o.status.success(), "{}", stderr_of(&o));
    let text = String::from_utf8_lossy(&o.stdout);
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 1, "one message, one line: {text}");
    let msg: Value = serde_json::from_str(lines[0]).expect("a JSON line");
    assert_eq!(msg["header"]["schema"], "cardiotwin_msgs/msg/Anatomy@2");
    assert_eq!(msg["header"]["session"], s.id.as_str());
    assert_eq!(msg["subject_id"].as_str().map(str::is_empty), Some(false));
    let ijk = &msg["ijk"];
    assert!(ijk["len"].as_u64().is_some_and(|n| n > 16), "{ijk}");
    assert!(ijk["min"].is_number() && ijk["max"].is_number(), "{ijk}");
    assert_eq!(ijk["first"].as_array().map(Vec::len), Some(8), "{ijk}");
    assert_eq!(
        ijk["len"].as_u64(),
        msg["cell_type"]["len"].as_u64().map(|n| 3 * n),
        "three indices per cell"
    );
    assert!(msg["dims"].is_array(), "short arrays stay arrays: {msg}");

    // The readable form names the topic and schema.
    let o = run_v(args(&[
        "topic",
        "echo",
        "status",
        "--session",
        &s.id,
        "--count",
        "2",
    ]));
    assert!(o.status.success(), "{}", stderr_of(&o));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        text.contains("--- status #1") && text.contains("--- status #2"),
        "{text}"
    );
    // Which node's status comes first, and in which state, is the session's timing: any
    // state, rendered as a field line.
    assert!(
        text.contains("NodeStatus@1")
            && text.contains("  state: \"")
            && text.contains("  node: \""),
        "{text}"
    );

    // topic hz: status flows at a positive rate.
    let hz = json_of(&run_v(args(&[
        "topic",
        "hz",
        "status",
        "--session",
        &s.id,
        "--duration-s",
        "2",
        "--json",
    ])));
    assert!(hz["rate_hz"].as_f64().is_some_and(|r| r > 0.0), "{hz:#}");
    assert!(hz["messages"].as_u64().is_some_and(|n| n >= 1), "{hz:#}");
    assert!(
        hz["bytes_per_s"].as_f64().is_some_and(|r| r > 0.0),
        "{hz:#}"
    );
    assert_eq!(hz["topic"], "status");

    // Nothing there: clear messages; an empty list is not an error, a silent topic is.
    let nosuch = format!("nosuch-{}", std::process::id());
    let o = run_v(args(&[
        "node",
        "list",
        "--session",
        &nosuch,
        "--wait-s",
        "0.5",
    ]));
    assert_eq!(o.status.code(), Some(0), "{}", stderr_of(&o));
    assert!(
        stderr_of(&o).contains(&format!(
            "no cardiotwin nodes found on {} (session {nosuch}) within 0.5 s",
            bus[1]
        )),
        "{}",
        stderr_of(&o)
    );
    let o = run_v(args(&[
        "topic",
        "list",
        "--session",
        &nosuch,
        "--wait-s",
        "0.5",
    ]));
    assert_eq!(o.status.code(), Some(0), "{}", stderr_of(&o));
    assert!(
        stderr_of(&o).contains("no cardiotwin topics found"),
        "{}",
        stderr_of(&o)
    );
    let o = run_v(args(&[
        "topic",
        "echo",
        "sweep",
        "--session",
        &s.id,
        "--timeout-s",
        "1",
    ]));
    assert_eq!(o.status.code(), Some(1), "{}", stderr_of(&o));
    let err = stderr_of(&o);
    assert!(
        err.contains("\"sweep\"") && err.contains("within 1 s"),
        "{err}"
    );
    let o = run_v(args(&[
        "topic",
        "hz",
        "nosuchtopic",
        "--session",
        &s.id,
        "--timeout-s",
        "1",
    ]));
    assert_eq!(o.status.code(), Some(1), "{}", stderr_of(&o));
    assert!(
        stderr_of(&o).contains("\"nosuchtopic\""),
        "{}",
        stderr_of(&o)
    );
}

#[test]
fn iceoryx2_session_is_listed_echoed_and_measured() {
    // Unique per test run: the launcher's session id is the launch file's session name.
    let name = format!("ix-iox-{}", std::process::id());
    let bus = ["--transport", "iceoryx2"];
    let s = Session::launch(&name, &launch_file(&name, "iceoryx2", ("", "")), &bus);
    check_session(&s, &bus);
    // iceoryx2 also knows whether each node's process is alive.
    let list = json_of(&run(&["node", "list", "--session", &s.id, "--json"]));
    assert_eq!(node(&list, "anatomy")["liveliness"], "alive", "{list:#}");
    assert_eq!(node(&list, "solver")["liveliness"], "alive", "{list:#}");
    let topics = json_of(&run(&["topic", "list", "--session", &s.id, "--json"]));
    assert_eq!(topic(&topics, "anatomy")["publishers"], 1, "{topics:#}");

    // Garbage on the status topic is reported on stderr and skipped; real messages still come.
    let transport = cardiotwin_runtime::bus::IceoryxTransport::new(&format!(
        "ix-garbage-{}",
        std::process::id()
    ))
    .expect("iceoryx2 node");
    let bus = cardiotwin_runtime::Bus::new(std::sync::Arc::new(transport), &s.id, "garbage")
        .expect("bus");
    let mut garbage = bus
        .raw_publisher(
            "status",
            <cardiotwin_msgs::NodeStatus as cardiotwin_msgs::Message>::QOS,
            256,
        )
        .expect("publisher");
    let echo = cardiotwin()
        .args([
            "topic",
            "echo",
            "status",
            "--session",
            &s.id,
            "--count",
            "2",
            "--json",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("echo starts");
    let pid = echo.id();
    let waiter = std::thread::spawn(move || echo.wait_with_output());
    let deadline = Instant::now() + Duration::from_secs(30);
    while !waiter.is_finished() && Instant::now() < deadline {
        garbage
            .publish_with(8, &mut |b| b.copy_from_slice(b"garbage!"))
            .expect("publish");
        std::thread::sleep(Duration::from_millis(50));
    }
    if !waiter.is_finished() {
        let _ = Command::new("kill")
            .args(["-KILL", &pid.to_string()])
            .status();
    }
    let o = waiter.join().expect("joins").expect("echo output");
    assert!(o.status.success(), "{}", stderr_of(&o));
    let err = stderr_of(&o);
    assert!(err.contains("skipped a payload of 8 bytes"), "{err}");
    let text = String::from_utf8_lossy(&o.stdout);
    assert_eq!(text.lines().count(), 2, "{text}");
    for l in text.lines() {
        let v: Value = serde_json::from_str(l).expect("JSON line");
        assert_eq!(
            v["header"]["schema"], "cardiotwin_msgs/msg/NodeStatus@1",
            "{l}"
        );
    }
    drop(garbage);
    // The non-JSON table.
    let o = run(&["node", "list", "--session", &s.id]);
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        text.starts_with("SESSION") && text.contains("solver") && text.contains("alive"),
        "{text}"
    );
    drop(s);
}

#[test]
fn zenoh_session_is_listed_echoed_and_measured() {
    let name = format!("ix-zenoh-{}", std::process::id());
    let port = free_port();
    // The anatomy node listens on the free port and every other node connects there; each
    // also listens on a loopback port of its own. Multicast scouting is always off.
    let table = format!(
        "\n[zenoh]\nmode = \"peer\"\nlisten = [\"tcp/127.0.0.1:0\"]\nconnect = [\"tcp/127.0.0.1:{port}\"]\ngossip = true\n"
    );
    let anatomy = format!("zenoh_listen = [\"tcp/127.0.0.1:{port}\"]\nzenoh_connect = []");
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let bus = ["--transport", "zenoh", "--zenoh-connect", &endpoint];
    let s = Session::launch(
        &name,
        &launch_file(&name, "zenoh", (&table, &anatomy)),
        &bus,
    );
    check_session(&s, &bus);
    drop(s);
}

/// Nothing running at the endpoint: the list says so (exit 0), echo gives up (exit 1).
#[test]
fn nothing_there_is_said_clearly() {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let o = run(&[
        "node",
        "list",
        "--transport",
        "zenoh",
        "--zenoh-connect",
        &endpoint,
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr_of(&o));
    let err = stderr_of(&o);
    assert!(
        err.contains("no cardiotwin nodes found on zenoh") && err.contains(&endpoint),
        "{err}"
    );
    let o = run(&[
        "topic",
        "echo",
        "ecg",
        "--transport",
        "zenoh",
        "--zenoh-connect",
        &endpoint,
        "--timeout-s",
        "1",
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr_of(&o));
    let o = run(&[
        "topic",
        "echo",
        "ecg",
        "--session",
        &format!("absent-{}", std::process::id()),
        "--timeout-s",
        "0.5",
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr_of(&o));
    assert!(
        stderr_of(&o).contains("no topic \"ecg\" on iceoryx2"),
        "{}",
        stderr_of(&o)
    );
    // `node <kind>` still runs a node; `node` alone is a usage error.
    assert_eq!(run(&["node"]).status.code(), Some(2));
    let o = run(&["node", "list", "--session", "Bad Name"]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr_of(&o));
}
