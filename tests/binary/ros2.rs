//! ROS 2 interoperability against independent peers, all on loopback:
//! - ROS 2's own type-hash generator (rosidl_generator_type_description, run on our .msg
//!   files) agrees with the RIHS01 hashes cardiotwin computes;
//! - a real rclpy node (Fast DDS) sees the session's nodes and topics in the ROS graph and sets
//!   a parameter through the parameter services, accepted and refused by the cardiotwin node;
//! - Cyclone DDS decodes EcgBlock, Diagnosis and the latched ElectrodeSets by their ROS 2 types;
//! - a Python Zenoh peer receives the rmw_zenoh-style samples on the exact key an rmw_zenoh
//!   subscriber uses and decodes them with rosbags' CDR.
//!
//! The peers come from PyPI (`.ci/run` installs them into a virtual environment and points
//! CARDIOTWIN_ROS_PYTHON at it). Without them these tests say SKIPPED, unless
//! CARDIOTWIN_REQUIRE_ROS_PEERS=1 (CI), where a missing peer fails.

mod common;

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{Receiver, channel};
use std::time::Duration;

use cardiotwin_msgs::type_hash::TypeDescription;
use common::{cardiotwin, free_port, repo_root, stderr_of, tester_node, write_temp};
use serde_json::Value;

const PEERS: &str = "nodes/ros2/tests/peers";
const MSG_DIR: &str = "msgs/ros/cardiotwin_msgs/msg";
const PEER_MODULES: &str =
    "import rclpy, cyclonedds, zenoh, rosbags, rosidl_generator_type_description, rosidl_adapter";

/// The Python with the ROS 2 peers, or None (printed) when this machine lacks them.
fn ros_python() -> Option<PathBuf> {
    let python = std::env::var_os("CARDIOTWIN_ROS_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("python3"));
    let ok = Command::new(&python)
        .args(["-c", PEER_MODULES])
        .output()
        .is_ok_and(|o| o.status.success());
    if ok {
        return Some(python);
    }
    assert!(
        std::env::var("CARDIOTWIN_REQUIRE_ROS_PEERS").as_deref() != Ok("1"),
        "{} lacks the ROS 2 peers (ros-rclpy, ros-rmw-fastrtps-cpp, cyclonedds, eclipse-zenoh, rosbags); .ci/run installs them",
        python.display()
    );
    println!(
        "SKIPPED: {} lacks the ROS 2 peers; set CARDIOTWIN_ROS_PYTHON to a Python that has them (.ci/run shows how)",
        python.display()
    );
    None
}

fn peer(python: &Path, script: &str) -> Command {
    let mut c = Command::new(python);
    c.arg(repo_root().join(PEERS).join(script))
        .current_dir(repo_root())
        .env("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST");
    c
}

#[test]
fn type_hashes_match_the_ros2_generator() {
    let Some(python) = ros_python() else { return };
    let o = peer(&python, "type_hashes.py")
        .arg(MSG_DIR)
        .output()
        .expect("type_hashes.py runs");
    assert!(o.status.success(), "{}", stderr_of(&o));
    let theirs: BTreeMap<String, String> =
        serde_json::from_slice(&o.stdout).expect("hashes as JSON");
    let dir = repo_root().join(MSG_DIR);
    let mut texts = Vec::new();
    for e in std::fs::read_dir(&dir).expect("msg dir") {
        let p = e.expect("entry").path();
        let stem = p
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or_default()
            .to_string();
        texts.push((
            format!("cardiotwin_msgs/{stem}"),
            std::fs::read_to_string(&p).expect("msg"),
        ));
    }
    assert_eq!(
        theirs.len(),
        texts.len(),
        "a hash per .msg file: {theirs:?}"
    );
    let deps: Vec<(&str, &str)> = texts
        .iter()
        .map(|(n, t)| (n.as_str(), t.as_str()))
        .collect();
    for (name, text) in &texts {
        let ours = TypeDescription::from_msg(name, text, &deps)
            .expect("our description")
            .rihs01();
        let full = name.replace('/', "/msg/");
        assert_eq!(Some(&ours), theirs.get(&full), "{full}");
    }
    // The hashes the ros2 node puts in its keys are the same ones.
    for t in cardiotwin_msgs::topics::all_types() {
        assert_eq!(
            Some(&t.type_hash().expect("hash")),
            theirs.get(&t.schema_name()),
            "{}",
            t.schema_name()
        );
    }
}

/// A peer process whose stdout lines arrive on a channel.
struct Peer {
    child: Child,
    lines: Receiver<String>,
    name: &'static str,
}

impl Peer {
    fn spawn(mut cmd: Command, name: &'static str) -> Self {
        let mut child = cmd
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        let out = child.stdout.take().expect("stdout");
        let (tx, lines) = channel();
        std::thread::spawn(move || {
            for l in BufReader::new(out).lines().map_while(Result::ok) {
                let _ = tx.send(l);
            }
        });
        Self { child, lines, name }
    }

    /// The next line, within `within`.
    fn line(&self, within: Duration) -> Result<String, String> {
        self.lines
            .recv_timeout(within)
            .map_err(|e| format!("{}: no output within {within:?} ({e})", self.name))
    }

    fn json(mut self, within: Duration) -> Result<Value, String> {
        let l = self.line(within)?;
        let _ = self.child.wait();
        serde_json::from_str(&l).map_err(|e| format!("{}: {e}: {l}", self.name))
    }
}

/// `r`, or a failure that shows what the session said (a peer that hears nothing usually
/// means a node failed).
fn or_session_log<T>(r: Result<T, String>, launcher: &mut Option<Child>) -> T {
    match r {
        Ok(v) => v,
        Err(e) => {
            let log = launcher.take().map(|mut l| {
                let _ = l.kill();
                l.wait_with_output()
                    .map(|o| stderr_of(&o))
                    .unwrap_or_default()
            });
            panic!("{e}\nsession log:\n{}", log.unwrap_or_default())
        }
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

#[test]
fn ros2_peers_see_the_session_decode_it_and_set_parameters() {
    let Some(python) = ros_python() else { return };
    let pid = std::process::id();
    // A domain of its own, so parallel runs and other ROS 2 traffic never mix with this one.
    let domain = 1 + pid % 200;
    let zenoh_port = free_port();
    let session = format!("ros2t{pid}");
    let launch = write_temp(
        "ros2",
        "ros2.toml",
        &format!(
            r#"
[session]
name = "{session}"
transport = "iceoryx2"
shutdown_grace_s = 5.0
timeout_s = 240.0

[[node]]
name = "anatomy"
kind = "anatomy"
role = "service"
[node.params]
subject = "female"
spacing_mm = 3.0

[[node]]
name = "electrodes"
kind = "electrodes"
role = "service"

[[node]]
name = "ros2"
kind = "ros2"
role = "service"
[node.params]
domain_id = {domain}
rmw_zenoh = true
zenoh_connect = ""
zenoh_listen = "tcp/127.0.0.1:{zenoh_port}"

[[node]]
name = "solver"
kind = "solver"
role = "task"
[node.params]
model = "ms"
beats = 1
bcl_ms = 400.0
wait_for = "ecg,diagnosis,ros2,tester"

[[node]]
name = "ecg"
kind = "ecg"
role = "task"

[[node]]
name = "diagnosis"
kind = "diagnosis"
role = "task"
"#
        ),
    );
    let mut launcher = Some(
        cardiotwin()
            .args(["launch", "--json"])
            .arg(&launch)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("launch"),
    );
    let domain_env = domain.to_string();
    let timeout_s = "120";

    // rclpy: the graph, then anatomy.age_years set to 47 (accepted) and 500 (above its range).
    let mut rclpy = peer(&python, "rclpy_peer.py");
    rclpy
        .args([
            "anatomy,electrodes,ros2",
            "anatomy",
            "age_years",
            "47",
            "500",
            "90",
        ])
        .env("ROS_DOMAIN_ID", &domain_env);
    let graph = or_session_log(
        Peer::spawn(rclpy, "rclpy").json(Duration::from_secs(150)),
        &mut launcher,
    );

    let bus = ["--session", session.as_str(), "--transport", "iceoryx2"];
    let o = cardiotwin()
        .args(["param", "get", "anatomy", "age_years"])
        .args(bus)
        .output()
        .expect("param get");
    let age_on_bus = String::from_utf8_lossy(&o.stdout).trim().to_string();
    // A change made on the cardiotwin side shows on the ROS 2 side.
    let cli_set = cardiotwin()
        .args(["param", "set", "anatomy", "age_years", "52"])
        .args(bus)
        .output()
        .expect("param set");
    let mut reader = peer(&python, "rclpy_peer.py");
    reader
        .args(["--get", "anatomy", "age_years", "30"])
        .env("ROS_DOMAIN_ID", &domain_env);
    let read_back = or_session_log(
        Peer::spawn(reader, "rclpy reader").json(Duration::from_secs(60)),
        &mut launcher,
    );
    // The anatomy node rebuilt the heart with it: a subscriber joining now gets age 52.
    let heart = cardiotwin()
        .args(["topic", "echo", "anatomy", "--count", "1", "--json"])
        .args(bus)
        .output()
        .expect("topic echo");
    let heart: Value = serde_json::from_slice(&heart.stdout).unwrap_or_default();

    let mut cyclone = peer(&python, "cyclone_peer.py");
    cyclone
        .args([MSG_DIR, timeout_s])
        .env("ROS_DOMAIN_ID", &domain_env);
    let cyclone = Peer::spawn(cyclone, "cyclone");
    let mut zenoh = peer(&python, "zenoh_peer.py");
    zenoh
        .args([MSG_DIR, &format!("tcp/127.0.0.1:{zenoh_port}"), timeout_s])
        .env("ROS_DOMAIN_ID", &domain_env);
    let zenoh = Peer::spawn(zenoh, "zenoh");
    for p in [&cyclone, &zenoh] {
        let ready = or_session_log(p.line(Duration::from_secs(150)), &mut launcher);
        assert_eq!(ready, "READY", "{}", p.name);
    }

    // Everyone listens: the solver may start.
    let tester = tester_node(&session, "tester");
    let dds = or_session_log(cyclone.json(Duration::from_secs(150)), &mut launcher);
    let z = or_session_log(zenoh.json(Duration::from_secs(150)), &mut launcher);
    let out = launcher
        .take()
        .expect("launcher")
        .wait_with_output()
        .expect("launcher");
    drop(tester);
    let report: Value = serde_json::from_slice(&out.stdout).unwrap_or_default();
    assert!(
        out.status.success(),
        "session failed: {report}\n{}",
        stderr_of(&out)
    );

    // The ROS graph: every cardiotwin node under /cardiotwin, topics with their ROS 2 types,
    // and the parameter services.
    let nodes: Vec<&str> = graph["nodes"]
        .as_array()
        .map(|a| a.iter().filter_map(Value::as_str).collect())
        .unwrap_or_default();
    for n in ["anatomy", "electrodes", "ros2"] {
        assert!(
            nodes.contains(&format!("/cardiotwin/{n}").as_str()),
            "{graph}"
        );
    }
    assert_eq!(
        graph["topics"]["/cardiotwin/ecg"][0], "cardiotwin_msgs/msg/EcgBlock",
        "{graph}"
    );
    assert_eq!(
        graph["topics"]["/cardiotwin/diagnosis"][0], "cardiotwin_msgs/msg/Diagnosis",
        "{graph}"
    );
    assert!(
        graph["services"]
            .as_array()
            .is_some_and(|s| s.iter().any(|x| x == "/cardiotwin/anatomy/set_parameters")),
        "{graph}"
    );
    // The parameter went through the node's own validation, both ways.
    assert_eq!(graph["good"]["successful"], true, "{graph}");
    assert_eq!(graph["bad"]["successful"], false, "{graph}");
    assert!(
        graph["bad"]["reason"]
            .as_str()
            .is_some_and(|r| r.contains("above the maximum 120")),
        "{graph}"
    );
    assert_eq!(graph["value_after"], 47.0, "{graph}");
    assert!(o.status.success(), "param get: {}", stderr_of(&o));
    assert_eq!(
        age_on_bus, "47.0",
        "the anatomy node holds the value ROS 2 set"
    );
    assert!(cli_set.status.success(), "{}", stderr_of(&cli_set));
    assert_eq!(
        read_back["value"], 52.0,
        "ROS 2 sees the change made with cardiotwin param set: {read_back}"
    );
    assert_eq!(heart["age_years"], 52.0, "{}", heart["header"]);

    // Cyclone DDS decoded the blocks by their ROS 2 type, in order, up to the final one.
    assert_eq!(dds["ecg_final"], true, "{dds}");
    let seqs: Vec<u64> = dds["ecg_sequences"]
        .as_array()
        .map(|a| a.iter().filter_map(Value::as_u64).collect())
        .unwrap_or_default();
    assert!(
        !seqs.is_empty() && seqs.windows(2).all(|w| w[1] == w[0] + 1),
        "{seqs:?}"
    );
    let first = &dds["ecg_first"];
    assert_eq!(first["header"]["schema"], "cardiotwin_msgs/msg/EcgBlock@1");
    assert_eq!(first["header"]["session"], session.as_str());
    assert_eq!(first["leads"].as_array().map(Vec::len), Some(12), "{first}");
    let sets = first["electrode_set_ids"]
        .as_array()
        .map(Vec::len)
        .unwrap_or(0);
    let n = first["n_samples"].as_u64().unwrap_or(0) as usize;
    assert_eq!(
        first["samples_len"].as_u64(),
        Some((sets * 12 * n) as u64),
        "{first}"
    );
    assert!(dds["diagnoses"].as_u64().unwrap_or(0) > 0, "{dds}");
    assert_eq!(
        dds["diagnosis_first"]["header"]["schema"],
        "cardiotwin_msgs/msg/Diagnosis@1"
    );
    assert_eq!(
        dds["diagnosis_first"]["leads"].as_array().map(Vec::len),
        Some(12)
    );
    assert_eq!(
        dds["electrode_sets"].as_u64(),
        Some(sets as u64),
        "latched, late-joining"
    );
    let announced: Vec<&str> = dds["ros_nodes"]
        .as_array()
        .map(|a| a.iter().filter_map(Value::as_str).collect())
        .unwrap_or_default();
    for n in ["/cardiotwin/ros2", "/cardiotwin/anatomy", "/cardiotwin/ecg"] {
        assert!(announced.contains(&n), "Cyclone saw {announced:?}");
    }

    // rmw_zenoh: the same blocks on the hashed key, attachments in order, tokens in the graph.
    assert_eq!(z["ecg_final"], true, "{z}");
    assert_eq!(
        z["ecg"]["count"], dds["ecg_blocks"],
        "both sides got every block"
    );
    let atts = z["ecg"]["attachments"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    for (i, a) in atts.iter().enumerate() {
        assert_eq!(a["seq"].as_i64(), Some(i as i64 + 1), "{a}");
        assert_eq!(a["gid_len"], 16, "{a}");
        assert!(
            a["ts"].as_i64().unwrap_or(0) > 1_600_000_000_000_000_000,
            "{a}"
        );
    }
    assert_eq!(z["ecg"]["first"]["samples"], dds["ecg_first"]["samples"]);
    assert_eq!(z["ecg"]["first"]["header"], dds["ecg_first"]["header"]);
    assert!(z["diagnosis"]["count"].as_u64().unwrap_or(0) > 0, "{z}");
    assert_eq!(
        z["late_electrode_sets"].as_u64(),
        Some(sets as u64),
        "late joiner on Zenoh"
    );
    let tokens: Vec<&str> = z["tokens"]
        .as_array()
        .map(|a| a.iter().filter_map(Value::as_str).collect())
        .unwrap_or_default();
    assert!(
        tokens
            .iter()
            .any(|t| t.starts_with(&format!("@ros2_lv/{domain}/"))
                && t.ends_with("/NN/%/%cardiotwin/ros2")),
        "{tokens:?}"
    );
    let ecg_key = z["keys"]["ecg"].as_str().unwrap_or_default();
    let hash = ecg_key.rsplit('/').next().unwrap_or_default();
    assert!(
        tokens.iter().any(|t| t.contains(
            "/MP/%/%cardiotwin/ros2/%cardiotwin%ecg/cardiotwin_msgs::msg::dds_::EcgBlock_/"
        ) && t.contains(hash)),
        "{tokens:?}"
    );
}
