//! Recording and replay end to end: a real session recorded by recorder nodes, read back by
//! independent readers (Python `mcap` + `mcap-ros2-support`, `rosbags`), replayed into fresh
//! nodes, and bags that were killed, cut short or corrupted.

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use cardiotwin_msgs::{Diagnosis, EcgBlock, Message};
use cardiotwin_node_recorder::read::{BagVisitor, ChannelRec, MessageHeader, NoVisit};

fn cardiotwin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_cardiotwin"));
    c.env("RUST_LOG", "info");
    c
}

fn temp_dir() -> PathBuf {
    let d = std::env::temp_dir().join(format!("cardiotwin-bag-{}", std::process::id()));
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

fn text(o: &Output) -> String {
    format!(
        "status {:?}\nstdout:\n{}\nstderr:\n{}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// A loopback port nobody listens on right now.
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

/// The bags of one recorded session, shared by the tests that read them.
struct Recorded {
    /// Plain MCAP with Foxglove views, every VmFrame.
    mcap: PathBuf,
    /// rosbag2 layout folder.
    rosbag2: PathBuf,
}

/// Records one small pipeline session over Zenoh with two recorders (plain MCAP with views and
/// every VmFrame; rosbag2 layout). Zenoh, because iceoryx2 allows only four subscribers on the
/// anatomy topic and the pipeline already holds them.
fn recorded() -> &'static Recorded {
    static R: OnceLock<Recorded> = OnceLock::new();
    R.get_or_init(|| {
        let dir = temp_dir();
        let port = free_port();
        let mcap = dir.join("session.mcap");
        let rosbag2 = dir.join("session_rosbag2");
        let launch = format!(
            r#"[session]
name = "bagrec"
transport = "zenoh"
shutdown_grace_s = 5.0
timeout_s = 240.0

[zenoh]
mode = "peer"
listen = ["tcp/127.0.0.1:0"]
connect = ["tcp/127.0.0.1:{port}"]
gossip = true

[[node]]
name = "anatomy"
kind = "anatomy"
role = "service"
zenoh_listen = ["tcp/127.0.0.1:{port}"]
zenoh_connect = []
[node.params]
subject = "female"
spacing_mm = 2.0

[[node]]
name = "electrodes"
kind = "electrodes"
role = "service"

[[node]]
name = "solver"
kind = "solver"
role = "task"
[node.params]
model = "ms"
beats = 1
bcl_ms = 600.0
wait_for = "ecg,diagnosis,rec,rosrec"

[[node]]
name = "ecg"
kind = "ecg"
role = "task"

[[node]]
name = "diagnosis"
kind = "diagnosis"
role = "task"

[[node]]
name = "rec"
kind = "recorder"
role = "service"
[node.params]
bag = "{mcap}"
vm_stride = 1
foxglove_views = true
launch_text = "recorded by tests/binary/bag.rs"

[[node]]
name = "rosrec"
kind = "recorder"
role = "service"
[node.params]
bag = "{rosbag2}"
layout = "rosbag2"
"#,
            mcap = mcap.display(),
            rosbag2 = rosbag2.display()
        );
        let file = dir.join("bagrec.toml");
        std::fs::write(&file, launch).expect("launch file");
        let o = cardiotwin()
            .arg("launch")
            .arg(&file)
            .output()
            .expect("launch runs");
        assert!(o.status.success(), "recording session failed: {}", text(&o));
        Recorded { mcap, rosbag2 }
    })
}

/// Every message of a bag as (bus topic, payload), in file order.
#[derive(Default)]
struct Collect(Vec<(String, Vec<u8>)>);
impl BagVisitor for Collect {
    fn message(
        &mut self,
        c: &ChannelRec,
        _h: &MessageHeader,
        data: &[u8],
    ) -> Result<(), cardiotwin_node_recorder::BagError> {
        if let Some(t) = c.metadata.get("bus_topic") {
            self.0.push((t.clone(), data.to_vec()));
        }
        Ok(())
    }
}

fn messages(path: &Path) -> Vec<(String, Vec<u8>)> {
    let mut c = Collect::default();
    cardiotwin_node_recorder::scan(path, &mut c).expect("bag reads");
    c.0
}

fn python() -> Option<Command> {
    common::python_with_bag_readers()
}

const PY_MCAP: &str = r#"
import json, sys
from collections import Counter
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

path = sys.argv[1]
counts, encodings, first = Counter(), {}, {}
with open(path, "rb") as f:
    reader = make_reader(f, decoder_factories=[DecoderFactory()])
    header = reader.get_header()
    summary = reader.get_summary()
    metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    for schema, channel, message in reader.iter_messages():
        encodings[channel.topic] = [schema.encoding if schema else "", channel.message_encoding]
        counts[channel.topic] += 1
        if channel.message_encoding == "cdr":
            # Decoded from the schema embedded in the file, with no cardiotwin code.
            decoder = DecoderFactory().decoder_for("cdr", schema)
            m = decoder(message.data)
            assert m.header.schema.startswith(schema.name + "@"), (m.header.schema, schema.name)
            if channel.topic == "/cardiotwin/ecg" and channel.topic not in first:
                first[channel.topic] = {"n_samples": m.n_samples, "leads": list(m.leads),
                                        "samples": len(m.samples), "sets": len(m.electrode_set_ids)}
            if channel.topic == "/cardiotwin/diagnosis" and channel.topic not in first:
                first[channel.topic] = {"leads": len(m.leads), "sex": m.sex}
        elif channel.message_encoding == "json":
            json.loads(message.data)
print(json.dumps({"profile": header.profile, "counts": counts, "encodings": encodings,
                  "first": first, "metadata": metadata,
                  "statistics": summary.statistics.message_count if summary and summary.statistics else None}))
"#;

const PY_ROSBAGS: &str = r#"
import json, sys
from collections import Counter
from pathlib import Path
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore, get_types_from_msg

path = Path(sys.argv[1])
store = get_typestore(Stores.EMPTY)
counts = Counter()
with Reader(path) as reader:
    # Register every type from the .msg text the bag embeds (dependencies after '=' lines).
    types = {}
    for c in reader.connections:
        text = c.msgdef.data
        parts = text.split("=" * 80 + "\n")
        types.update(get_types_from_msg(parts[0], c.msgtype))
        for dep in parts[1:]:
            first, _, body = dep.partition("\n")
            name = first.removeprefix("MSG: ").strip()
            pkg, _, t = name.partition("/")
            types.update(get_types_from_msg(body, f"{pkg}/msg/{t}"))
    store.register(types)
    ecg = None
    for c, t, raw in reader.messages():
        m = store.deserialize_cdr(raw, c.msgtype)
        counts[c.topic] += 1
        if c.topic == "/cardiotwin/ecg" and ecg is None:
            ecg = int(m.n_samples)
    print(json.dumps({"counts": counts, "message_count": reader.message_count,
                      "types": sorted({c.msgtype for c in reader.connections}), "ecg_n_samples": ecg}))
"#;

#[test]
fn python_mcap_decodes_every_ros2_message_of_a_recorded_session() {
    let r = recorded();
    let Some(mut py) = python() else { return };
    let o = py
        .args(["-c", PY_MCAP])
        .arg(&r.mcap)
        .output()
        .expect("python runs");
    assert!(
        o.status.success(),
        "python mcap reader failed: {}",
        text(&o)
    );
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON from python");
    assert_eq!(v["profile"], "ros2", "{v}");
    let counts = &v["counts"];
    // One beat of 600 ms at 1 kHz frames: 601 VmFrames, 7 EcgBlocks of <= 100 samples,
    // one Diagnosis per electrode set (43), latched anatomy and electrodes once.
    assert_eq!(counts["/cardiotwin/vm"], 601, "{v}");
    assert_eq!(counts["/cardiotwin/ecg"], 7, "{v}");
    assert_eq!(counts["/cardiotwin/diagnosis"], 43, "{v}");
    assert_eq!(counts["/cardiotwin/anatomy"], 1, "{v}");
    assert_eq!(counts["/cardiotwin/electrodes"], 1, "{v}");
    assert!(counts["/cardiotwin/params_ecg"].as_u64() >= Some(1), "{v}");
    assert_eq!(
        v["encodings"]["/cardiotwin/ecg"],
        serde_json::json!(["ros2msg", "cdr"])
    );
    assert_eq!(v["first"]["/cardiotwin/ecg"]["n_samples"], 100, "{v}");
    assert_eq!(v["first"]["/cardiotwin/ecg"]["sets"], 43, "{v}");
    assert_eq!(
        v["first"]["/cardiotwin/ecg"]["samples"],
        43 * 12 * 100,
        "{v}"
    );
    // Foxglove views: a plot message per ECG sample, point clouds, electrode spheres.
    assert_eq!(counts["/cardiotwin/ecg_plot"], 601, "{v}");
    assert!(counts["/cardiotwin/heart"].as_u64() >= Some(2), "{v}");
    assert_eq!(counts["/cardiotwin/electrodes_scene"], 1, "{v}");
    assert_eq!(
        v["encodings"]["/cardiotwin/heart"],
        serde_json::json!(["jsonschema", "json"])
    );
    let session = &v["metadata"]["session"];
    assert_eq!(
        session["cardiotwin_version"],
        env!("CARGO_PKG_VERSION"),
        "{v}"
    );
    assert_eq!(
        session["launch_text"], "recorded by tests/binary/bag.rs",
        "{v}"
    );
    assert!(v["metadata"]["parameters"]["ecg"].is_string(), "{v}");
    let total: u64 = counts
        .as_object()
        .map(|m| m.values().filter_map(serde_json::Value::as_u64).sum())
        .unwrap_or(0);
    assert_eq!(
        v["statistics"].as_u64(),
        Some(total),
        "summary statistics: {v}"
    );
}

#[test]
fn rosbags_opens_the_rosbag2_layout() {
    let r = recorded();
    assert!(r.rosbag2.join("metadata.yaml").exists());
    assert!(r.rosbag2.join("session_rosbag2_0.mcap").exists());
    let Some(mut py) = python() else { return };
    let o = py
        .args(["-c", PY_ROSBAGS])
        .arg(&r.rosbag2)
        .output()
        .expect("python runs");
    assert!(o.status.success(), "rosbags failed: {}", text(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON from python");
    // vm_stride defaults to 10: frames 0, 10, ..., 600.
    assert_eq!(v["counts"]["/cardiotwin/vm"], 61, "{v}");
    assert_eq!(v["counts"]["/cardiotwin/diagnosis"], 43, "{v}");
    assert_eq!(v["ecg_n_samples"], 100, "{v}");
    let total: u64 = v["counts"]
        .as_object()
        .map(|m| m.values().filter_map(serde_json::Value::as_u64).sum())
        .unwrap_or(0);
    assert_eq!(
        v["message_count"].as_u64(),
        Some(total),
        "metadata.yaml count: {v}"
    );
    assert!(
        v["types"]
            .as_array()
            .is_some_and(|t| t.iter().any(|x| x == "cardiotwin_msgs/msg/EcgBlock")),
        "{v}"
    );
}

#[test]
fn bag_info_reports_channels_counts_and_session() {
    let r = recorded();
    let o = cardiotwin()
        .args(["bag", "info", "--json"])
        .arg(&r.mcap)
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", text(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    assert_eq!(v["complete"], true, "{v}");
    assert!(v["duration_s"].as_f64().is_some_and(|d| d > 0.0), "{v}");
    let ecg = v["channels"]
        .as_array()
        .and_then(|c| c.iter().find(|c| c["topic"] == "/cardiotwin/ecg"))
        .cloned()
        .unwrap_or_default();
    assert_eq!(ecg["messages"], 7, "{v}");
    assert_eq!(ecg["schema"], "cardiotwin_msgs/msg/EcgBlock", "{v}");
    assert!(
        ecg["bus_key"]
            .as_str()
            .is_some_and(|k| k.starts_with("cardiotwin/bagrec") && k.ends_with("/ecg")),
        "{v}"
    );
    assert_eq!(v["metadata"]["session"]["transport"], "zenoh", "{v}");
    let o = cardiotwin()
        .args(["bag", "info"])
        .arg(&r.rosbag2)
        .output()
        .expect("runs");
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success() && out.contains("state:     complete"),
        "{}",
        text(&o)
    );
}

fn spawn_node(kind: &str, session: &str, params: &[&str]) -> Child {
    let mut c = cardiotwin();
    c.args([
        "node",
        kind,
        "--name",
        kind,
        "--session",
        session,
        "--transport",
        "iceoryx2",
    ]);
    for p in params {
        c.args(["--param", p]);
    }
    let log = std::fs::File::create(node_log(kind, session)).expect("node log");
    c.stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .expect("node starts")
}

/// Where [`spawn_node`] writes a node's log.
fn node_log(kind: &str, session: &str) -> PathBuf {
    temp_dir().join(format!("{session}-{kind}.log"))
}

/// The logs of `kinds`' nodes in `session`, for a failure message.
fn node_logs(kinds: &[&str], session: &str) -> String {
    kinds
        .iter()
        .map(|k| {
            let text = std::fs::read_to_string(node_log(k, session)).unwrap_or_default();
            format!("--- {k} node:\n{text}")
        })
        .collect()
}

fn wait_exit(child: &mut Child, what: &str, deadline: Instant) -> std::process::ExitStatus {
    loop {
        if let Some(s) = child.try_wait().expect("wait") {
            return s;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("{what} did not exit in time");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Header fields that legitimately differ between the live and the replayed run: the session
/// (replay moves messages to a new one) and the wall time of publication.
fn normalise_header(h: &mut cardiotwin_msgs::Header) {
    h.session.clear();
    h.wall_time_ns = 0;
}

#[test]
fn replay_into_fresh_nodes_reproduces_ecg_and_diagnosis() {
    let r = recorded();
    let session = format!("replay-{}", std::process::id());
    let out = temp_dir().join("replayed.mcap");
    let bag_param = format!("bag={}", out.display());
    let mut rec = spawn_node("recorder", &session, &["topics=ecg,diagnosis", &bag_param]);
    let mut ecg = spawn_node("ecg", &session, &[]);
    let mut diag = spawn_node("diagnosis", &session, &[]);
    let o = cardiotwin()
        .args(["bag", "replay"])
        .arg(&r.mcap)
        .args([
            "--session",
            &session,
            "--transport",
            "iceoryx2",
            "--rate",
            "0",
            "--topics",
            "anatomy,electrodes,vm,activation",
            "--wait-for",
            "ecg,diagnosis,recorder",
        ])
        .output()
        .expect("replay runs");
    assert!(
        o.status.success(),
        "replay failed: {}\n{}",
        text(&o),
        node_logs(&["ecg", "diagnosis", "recorder"], &session)
    );
    assert!(
        String::from_utf8_lossy(&o.stdout).contains("vm 601"),
        "{}",
        text(&o)
    );
    let deadline = Instant::now() + Duration::from_secs(120);
    assert!(wait_exit(&mut ecg, "ecg", deadline).success());
    assert!(wait_exit(&mut diag, "diagnosis", deadline).success());
    // Let the recorder take the last Diagnosis, then stop it as the launcher would.
    std::thread::sleep(Duration::from_millis(500));
    let _ = Command::new("kill")
        .args(["-TERM", &rec.id().to_string()])
        .status();
    assert!(wait_exit(&mut rec, "recorder", deadline).success());

    let pick = |path: &Path| {
        let mut ecg: BTreeMap<u64, EcgBlock> = BTreeMap::new();
        let mut diag: BTreeMap<u32, Diagnosis> = BTreeMap::new();
        for (topic, data) in messages(path) {
            match topic.as_str() {
                "ecg" => {
                    let mut m = EcgBlock::decode(&data).expect("EcgBlock");
                    normalise_header(&mut m.header);
                    ecg.insert(m.header.sequence, m);
                }
                "diagnosis" => {
                    let mut m = Diagnosis::decode(&data).expect("Diagnosis");
                    normalise_header(&mut m.header);
                    diag.insert(m.electrode_set_id, m);
                }
                _ => {}
            }
        }
        (ecg, diag)
    };
    let (live_ecg, live_diag) = pick(&r.mcap);
    let (re_ecg, re_diag) = pick(&out);
    assert_eq!(live_ecg.len(), 7);
    assert_eq!(re_ecg.len(), live_ecg.len(), "replayed EcgBlocks");
    for (seq, live) in &live_ecg {
        let re = &re_ecg[seq];
        // Bit for bit: every sample's f32 bits, then every other field.
        let bits = |b: &EcgBlock| b.samples.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert!(bits(live) == bits(re), "EcgBlock {seq}: samples differ");
        assert_eq!(live.encode(), re.encode(), "EcgBlock {seq}");
    }
    assert_eq!(live_diag.len(), 43);
    assert_eq!(
        re_diag.len(),
        live_diag.len(),
        "replayed Diagnosis messages"
    );
    for (id, live) in &live_diag {
        let (mut live, mut re) = (live.clone(), re_diag[id].clone());
        // The diagnosis node reads the ActivationMap (published after the last VmFrame) only
        // between ECG blocks, so whether the final block saw it is a race in the live run as
        // in the replay; the one thing it changes is this per-lead flag.
        for d in [&mut live, &mut re] {
            for l in &mut d.leads {
                l.flags.retain(|f| f != "qrs_offset_far_from_activation");
            }
        }
        // Compared through CDR, so NaN fields (not-found fiducials) compare by their bits.
        assert!(
            live.encode() == re.encode(),
            "Diagnosis of set {id}:\nlive   {live:?}\nreplay {re:?}"
        );
    }
}

/// A small complete bag written through the crate, for the damage tests.
fn small_bag(path: &Path) {
    let mut bag = cardiotwin_node_recorder::BagWriter::create(path).expect("create");
    let info = cardiotwin_msgs::topics::type_for_topic("ecg").expect("type");
    let ch = bag
        .add_cdr_channel("cardiotwin/t/ecg", "ecg", &info)
        .expect("channel");
    for i in 0..40u64 {
        let mut m = EcgBlock {
            n_samples: 100,
            samples: (0..43 * 12 * 100)
                .map(|k| ((k as u64 * 7 + i) % 1000) as f32)
                .collect(),
            ..EcgBlock::default()
        };
        m.header.schema = EcgBlock::schema_id();
        m.header.session = "t".into();
        m.header.sequence = i;
        bag.write(ch, i as u32, 1_000 + i, 1_000 + i, &m.encode())
            .expect("write");
    }
    bag.finish().expect("finish");
}

#[test]
fn sigkilled_recorder_leaves_a_bag_that_repair_completes() {
    use cardiotwin_runtime::bus::IceoryxTransport;
    use cardiotwin_runtime::{Bus, Subscriber};
    let session = format!("kill-{}", std::process::id());
    let dir = temp_dir();
    let path = dir.join("killed.mcap");
    let bag_param = format!("bag={}", path.display());
    let mut rec = spawn_node("recorder", &session, &["topics=ecg,status", &bag_param]);
    let transport =
        std::sync::Arc::new(IceoryxTransport::new(&format!("{session}-test")).expect("iceoryx2"));
    let bus = Bus::new(transport, &session, "test").expect("bus");
    let mut status: Subscriber<cardiotwin_msgs::NodeStatus> = bus.subscriber().expect("status");
    let mut ecg = bus.publisher::<EcgBlock>().expect("publisher");
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        assert!(Instant::now() < deadline, "recorder never reported running");
        if let Some(s) = status.recv(Duration::from_millis(200)).expect("recv")
            && s.node == "recorder"
            && s.state == "running"
        {
            break;
        }
    }
    // About 2.5 MiB: at least two chunks are closed by size, the rest by age.
    for i in 0..12 {
        let mut m = EcgBlock {
            n_samples: 100,
            samples: (0..43 * 12 * 100)
                .map(|k| (k % 97) as f32 * 0.01 + i as f32)
                .collect(),
            ..EcgBlock::default()
        };
        ecg.publish(&mut m).expect("publish");
    }
    std::thread::sleep(Duration::from_millis(1500));
    let _ = rec.kill();
    let _ = rec.wait();

    let o = cardiotwin()
        .args(["bag", "info", "--json"])
        .arg(&path)
        .output()
        .expect("runs");
    assert!(o.status.success(), "info on a killed bag: {}", text(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    assert_eq!(v["complete"], false, "{v}");
    assert!(v["messages"].as_u64() > Some(0), "{v}");
    let o = cardiotwin()
        .args(["bag", "info"])
        .arg(&path)
        .output()
        .expect("runs");
    assert!(
        String::from_utf8_lossy(&o.stdout).contains("UNFINISHED"),
        "{}",
        text(&o)
    );

    let repaired = dir.join("repaired.mcap");
    let o = cardiotwin()
        .args(["bag", "repair", "--json"])
        .arg(&path)
        .arg(&repaired)
        .output()
        .expect("runs");
    assert!(o.status.success(), "repair: {}", text(&o));
    let rep: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    let recovered = rep["messages_recovered"].as_u64().unwrap_or(0);
    assert!(recovered > 0, "{rep}");
    let ecg_count = messages(&repaired)
        .iter()
        .filter(|(t, _)| t == "ecg")
        .count();
    assert_eq!(
        ecg_count, 12,
        "every EcgBlock was flushed before the kill: {rep}"
    );
    let s = cardiotwin_node_recorder::scan(&repaired, &mut NoVisit).expect("repaired reads");
    assert!(s.complete, "repaired bag is complete");
    assert_eq!(s.messages, recovered);
    if let Some(mut py) = python() {
        let o = py
            .args(["-c", PY_MCAP])
            .arg(&repaired)
            .output()
            .expect("python");
        assert!(
            o.status.success(),
            "python reads the repaired bag: {}",
            text(&o)
        );
    }
}

/// A full disk, as the kernel reports it to a process over its file-size limit (EFBIG, with
/// SIGXFSZ ignored so the write fails rather than kills): the recorder stops with an error that
/// names the bag and the cause, and what it wrote before is readable and repairable. Over
/// Zenoh on loopback: iceoryx2's shared-memory files would meet the same limit.
#[test]
fn a_full_disk_stops_the_recorder_with_a_named_error_and_the_bag_so_far_intact() {
    use cardiotwin_runtime::{Bus, NodeOptions, Subscriber, TransportKind, open_transport};
    let session = format!("full-{}", std::process::id());
    let dir = temp_dir();
    let path = dir.join("full.mcap");
    let _ = std::fs::remove_file(&path);
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let mut opts = NodeOptions::new(&session, TransportKind::Zenoh);
    opts.zenoh_args.listen = vec![endpoint.clone()];
    let transport = open_transport(&opts, "test").expect("zenoh on loopback");
    // 2 MiB of file: room for a chunk or two, not for the 4 MiB published below.
    let script = format!(
        "trap '' XFSZ; ulimit -f 2048; exec \"$0\" node recorder --name recorder --session {session} --transport zenoh --zenoh-connect {endpoint} --param topics=ecg,status --param bag={}",
        path.display()
    );
    let mut rec = Command::new("bash")
        .args(["-c", &script, env!("CARGO_BIN_EXE_cardiotwin")])
        .env("RUST_LOG", "info")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("recorder starts");
    let bus = Bus::new(transport, &session, "test").expect("bus");
    let mut status: Subscriber<cardiotwin_msgs::NodeStatus> = bus.subscriber().expect("status");
    let mut ecg = bus.publisher::<EcgBlock>().expect("publisher");
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        if let Ok(Some(st)) = rec.try_wait() {
            let mut err = String::new();
            if let Some(mut e) = rec.stderr.take() {
                let _ = std::io::Read::read_to_string(&mut e, &mut err);
            }
            panic!("the recorder exited before recording ({st}): {err}");
        }
        assert!(Instant::now() < deadline, "recorder never reported running");
        if let Some(s) = status.recv(Duration::from_millis(200)).expect("recv")
            && s.node == "recorder"
            && s.state == "running"
        {
            break;
        }
    }
    let mut published = 0;
    for i in 0..20 {
        if matches!(rec.try_wait(), Ok(Some(_))) {
            break;
        }
        let mut m = EcgBlock {
            n_samples: 100,
            // Noise, so compression cannot make the 2.5 MiB fit.
            samples: (0..43 * 12 * 100u64)
                .map(|k| {
                    let h = (k + 1 + 100_000 * i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
                    (h >> 40) as f32 * 1e-6
                })
                .collect(),
            ..EcgBlock::default()
        };
        ecg.publish(&mut m).expect("publish");
        published += 1;
        std::thread::sleep(Duration::from_millis(100));
    }
    drop(ecg);
    let st = wait_exit(
        &mut rec,
        "recorder on a full disk",
        Instant::now() + Duration::from_secs(30),
    );
    let mut err = String::new();
    if let Some(mut e) = rec.stderr.take() {
        let _ = std::io::Read::read_to_string(&mut e, &mut err);
    }
    assert!(
        !st.success(),
        "the recorder must fail on a full disk: {err}"
    );
    assert!(
        err.contains(&path.display().to_string()) && err.contains("File too large"),
        "the error names the bag and the cause: {err}"
    );
    let written = std::fs::metadata(&path).expect("bag").len();
    assert!(written <= 2048 * 1024, "{written}");

    let o = cardiotwin()
        .args(["bag", "info", "--json"])
        .arg(&path)
        .output()
        .expect("runs");
    assert!(
        o.status.success(),
        "info on the bag of a full disk: {}",
        text(&o)
    );
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    assert_eq!(v["complete"], false, "{v}");
    let repaired = dir.join("full-repaired.mcap");
    let o = cardiotwin()
        .args(["bag", "repair", "--json"])
        .arg(&path)
        .arg(&repaired)
        .output()
        .expect("runs");
    assert!(o.status.success(), "repair: {}", text(&o));
    let ecg_count = messages(&repaired)
        .iter()
        .filter(|(t, _)| t == "ecg")
        .count();
    assert!(
        ecg_count > 0 && ecg_count < published,
        "the chunks written before the disk filled are kept ({ecg_count} of {published})"
    );
}

#[test]
fn corrupt_and_truncated_bags_give_clear_errors() {
    let dir = temp_dir();
    let good = dir.join("good.mcap");
    small_bag(&good);
    let bytes = std::fs::read(&good).expect("read");

    // Cut short: readable up to the cut, reported as unfinished, refused by replay.
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).expect("write");
    let o = cardiotwin()
        .args(["bag", "info"])
        .arg(&cut)
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        String::from_utf8_lossy(&o.stdout).contains("UNFINISHED"),
        "{}",
        text(&o)
    );
    let o = cardiotwin()
        .args(["bag", "replay", "--rate", "0", "--session", "nowhere"])
        .arg(&cut)
        .output()
        .expect("runs");
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(
        err.contains(&cut.display().to_string()) && err.contains("unfinished"),
        "{}",
        text(&o)
    );

    // Not MCAP at all.
    let junk = dir.join("junk.mcap");
    std::fs::write(&junk, b"this is not a bag\n").expect("write");
    for sub in ["info", "repair"] {
        let o = cardiotwin()
            .args(["bag", sub])
            .arg(&junk)
            .output()
            .expect("runs");
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{}", text(&o));
        assert!(
            err.contains(&junk.display().to_string()) && err.contains("not an MCAP file"),
            "{}",
            text(&o)
        );
    }

    // Damaged in the middle of the data: a clear error, and repair keeps what came before.
    let bad = dir.join("bad.mcap");
    let mut b = bytes.clone();
    let mid = b.len() / 2;
    for x in &mut b[mid..mid + 64] {
        *x ^= 0x5a;
    }
    std::fs::write(&bad, &b).expect("write");
    let o = cardiotwin()
        .args(["bag", "info"])
        .arg(&bad)
        .output()
        .expect("runs");
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(
        err.contains(&bad.display().to_string()) && err.contains("damaged"),
        "{}",
        text(&o)
    );
    let o = cardiotwin()
        .args(["bag", "repair"])
        .arg(&bad)
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        String::from_utf8_lossy(&o.stdout).contains("recovered"),
        "{}",
        text(&o)
    );
    let s = cardiotwin_node_recorder::scan(&bad, &mut NoVisit).expect("repaired in place");
    assert!(s.complete && s.messages < 40, "{} messages", s.messages);

    let o = cardiotwin()
        .args(["bag", "info"])
        .arg(dir.join("missing.mcap"))
        .output()
        .expect("runs");
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("missing.mcap") && !err.contains("panicked"),
        "{}",
        text(&o)
    );
}

/// `bag export`: the baseline set's twelve leads as the CSV `delineate` reads (and that
/// reading finds the same ST elevation decision the diagnosis node recorded), and every set's
/// biomarkers.
#[test]
fn bag_export_writes_ecg_and_biomarker_csv() {
    let r = recorded();
    let dir = temp_dir();
    let ecg_csv = dir.join("ecg-set0.csv");
    let o = cardiotwin()
        .args(["bag", "export"])
        .arg(&r.mcap)
        .args(["--topic", "ecg", "--set", "0", "--csv"])
        .arg(&ecg_csv)
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", text(&o));
    let csv = std::fs::read_to_string(&ecg_csv).expect("csv written");
    let mut lines = csv.lines();
    assert_eq!(
        lines.next(),
        Some("t_ms,I,II,III,aVR,aVL,aVF,V1,V2,V3,V4,V5,V6,job")
    );
    let rows: Vec<&str> = lines.collect();
    assert!(rows.len() > 100, "{} samples", rows.len());
    assert!(rows.iter().all(|l| l.split(',').count() == 14));
    // No sweep in this session: every row names the session instead of a job.
    let sessions: std::collections::BTreeSet<&str> =
        rows.iter().filter_map(|l| l.rsplit(',').next()).collect();
    assert!(
        sessions.len() == 1 && sessions.iter().all(|s| s.contains("bagrec")),
        "{sessions:?}"
    );
    let o = cardiotwin()
        .arg("delineate")
        .arg("--csv")
        .arg(&ecg_csv)
        .args([
            "--signal",
            "simulated",
            "--sex",
            "F",
            "--age",
            "55",
            "--json",
        ])
        .output()
        .expect("runs");
    assert!(
        o.status.success(),
        "the exported CSV is delineate's input: {}",
        text(&o)
    );

    let diag_csv = dir.join("diagnosis.csv");
    let o = cardiotwin()
        .args(["bag", "export"])
        .arg(&r.mcap)
        .args(["--topic", "diagnosis", "--csv"])
        .arg(&diag_csv)
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", text(&o));
    let csv = std::fs::read_to_string(&diag_csv).expect("csv written");
    assert!(csv.starts_with("job,electrode_set_id,lead,qrs_onset_ms"));
    assert_eq!(csv.lines().count(), 1 + 43 * 12, "43 sets x 12 leads");

    let o = cardiotwin()
        .args(["bag", "export"])
        .arg(&r.mcap)
        .args(["--topic", "ecg", "--set", "99", "--csv"])
        .arg(&ecg_csv)
        .output()
        .expect("runs");
    assert_eq!(o.status.code(), Some(1));
    assert!(
        text(&o).contains("no ECG samples of electrode set 99"),
        "{}",
        text(&o)
    );
}

/// `cardiotwin ecg --bag`: the recorded Vm frames give back the recorded baseline ECG (same
/// anatomy, same lead fields), serve all 43 study sets, and a custom set somewhere else.
#[test]
fn ecg_from_a_bag_reproduces_the_recording_and_serves_other_sets() {
    let r = recorded();
    let dir = temp_dir();
    let recorded_csv = dir.join("recorded-baseline.csv");
    let o = cardiotwin()
        .args(["bag", "export"])
        .arg(&r.mcap)
        .args(["--topic", "ecg", "--set", "0", "--csv"])
        .arg(&recorded_csv)
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", text(&o));
    let rows = |p: &Path| -> Vec<Vec<f64>> {
        std::fs::read_to_string(p)
            .expect("csv")
            .lines()
            .skip(1)
            .map(|l| {
                l.split(',')
                    .map(|c| c.parse().unwrap_or(f64::NAN))
                    .collect()
            })
            .collect()
    };
    let recorded_rows = rows(&recorded_csv);
    let study_csv = dir.join("recomputed-study.csv");
    let o = cardiotwin()
        .args(["ecg", "--bag"])
        .arg(&r.mcap)
        .args(["--grid", "study", "--json", "--csv"])
        .arg(&study_csv)
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", text(&o));
    let summary: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    assert_eq!(summary["electrode_sets"], 43, "{summary}");
    assert_eq!(summary["frame_interval_ms"], 1.0, "{summary}");
    assert_eq!(summary["frames"].as_u64(), Some(recorded_rows.len() as u64));
    let study = rows(&study_csv);
    assert_eq!(study.len(), 43 * recorded_rows.len());
    let baseline: Vec<&Vec<f64>> = study.iter().filter(|r| r[1] == 0.0).collect();
    assert_eq!(baseline.len(), recorded_rows.len());
    for (a, b) in recorded_rows.iter().zip(&baseline) {
        assert_eq!(a[0], b[0], "sample times");
        for lead in 0..12 {
            let (x, y) = (a[1 + lead], b[2 + lead]);
            assert!(
                (x - y).abs() <= 1e-6 * x.abs().max(1e-3),
                "t {} lead {lead}: {x} vs {y}",
                a[0]
            );
        }
    }
    // A heart 30 mm higher in the chest: other potentials from the same Vm.
    let custom_csv = dir.join("recomputed-custom.csv");
    let o = cardiotwin()
        .args(["ecg", "--bag"])
        .arg(&r.mcap)
        .args([
            "--grid",
            "custom",
            "--transforms",
            r#"[{"name": "up-30", "translation_mm": [0, 0, 30]}]"#,
        ])
        .arg("--csv")
        .arg(&custom_csv)
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", text(&o));
    let custom = rows(&custom_csv);
    let diff = custom
        .chunks(2)
        .flat_map(|p| (2..14).map(move |l| (p[0][l] - p[1][l]).abs()))
        .fold(0.0, f64::max);
    assert!(
        diff > 1e-4,
        "the moved set gives the same ECG: max diff {diff}"
    );
    let o = cardiotwin()
        .args(["ecg", "--bag"])
        .arg(&r.mcap)
        .args(["--grid", "sideways"])
        .output()
        .expect("runs");
    assert!(!o.status.success());
    assert!(
        text(&o).contains("--grid / --transforms") && text(&o).contains("sideways"),
        "{}",
        text(&o)
    );
}
