//! The live view end to end: a real pipeline (node processes on iceoryx2) with
//! `launch --live-view`, and a client written here from Foxglove's WebSocket protocol
//! specification (subprotocol `foxglove.sdk.v1`: JSON text ops, binary message frames) that
//! subscribes, decodes what it gets and edits a parameter the way Foxglove's panel does.

mod common;

use std::collections::HashMap;
use std::net::TcpStream;
use std::process::Stdio;
use std::time::{Duration, Instant};

use common::{cardiotwin, free_port, stderr_of};
use serde_json::{Value, json};
use tungstenite::client::IntoClientRequest;
use tungstenite::{Message, WebSocket};

/// A Foxglove WebSocket client: what the server advertised and what arrived.
struct FoxClient {
    ws: WebSocket<TcpStream>,
    server_info: Option<Value>,
    /// Advertised channels by topic: (channel id, encoding, schema name).
    channels: HashMap<String, (u64, String, String)>,
    /// Subscription id -> topic.
    subscriptions: HashMap<u32, String>,
    /// Payloads received per topic.
    received: HashMap<String, Vec<Vec<u8>>>,
    /// Other JSON ops (parameterValues, status), in arrival order.
    ops: Vec<Value>,
    /// The server closed the connection (the session ended).
    closed: bool,
}

impl FoxClient {
    /// Connects, retrying while the live view starts.
    fn connect(port: u16, within: Duration) -> Self {
        let deadline = Instant::now() + within;
        loop {
            match TcpStream::connect(("127.0.0.1", port)) {
                Ok(stream) => {
                    stream
                        .set_read_timeout(Some(Duration::from_millis(100)))
                        .expect("read timeout");
                    let mut req = format!("ws://127.0.0.1:{port}")
                        .into_client_request()
                        .expect("request");
                    req.headers_mut().insert(
                        "Sec-WebSocket-Protocol",
                        "foxglove.sdk.v1".parse().expect("header"),
                    );
                    let (ws, resp) = tungstenite::client(req, stream).expect("handshake");
                    assert_eq!(
                        resp.headers()
                            .get("Sec-WebSocket-Protocol")
                            .and_then(|v| v.to_str().ok()),
                        Some("foxglove.sdk.v1")
                    );
                    return Self {
                        ws,
                        server_info: None,
                        channels: HashMap::new(),
                        subscriptions: HashMap::new(),
                        received: HashMap::new(),
                        ops: Vec::new(),
                        closed: false,
                    };
                }
                Err(e) => {
                    assert!(
                        Instant::now() < deadline,
                        "no live view on port {port}: {e}"
                    );
                    std::thread::sleep(Duration::from_millis(200));
                }
            }
        }
    }

    fn send(&mut self, v: &Value) {
        self.ws
            .send(Message::text(v.to_string()))
            .expect("send to the live view");
    }

    /// Reads whatever arrives for `d`.
    fn pump(&mut self, d: Duration) {
        let until = Instant::now() + d;
        while Instant::now() < until {
            match self.ws.read() {
                Ok(Message::Text(t)) => self.on_text(t.as_str()),
                Ok(Message::Binary(b)) => self.on_binary(&b),
                Ok(_) => {}
                Err(tungstenite::Error::Io(e))
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) => {}
                Err(tungstenite::Error::ConnectionClosed | tungstenite::Error::AlreadyClosed) => {
                    self.closed = true;
                    return;
                }
                Err(e) => panic!("live view connection: {e}"),
            }
        }
    }

    fn on_text(&mut self, t: &str) {
        let v: Value = serde_json::from_str(t).expect("server ops are JSON");
        match v["op"].as_str() {
            Some("serverInfo") => self.server_info = Some(v),
            Some("advertise") => {
                for c in v["channels"].as_array().expect("channels") {
                    self.channels.insert(
                        c["topic"].as_str().expect("topic").to_string(),
                        (
                            c["id"].as_u64().expect("id"),
                            c["encoding"].as_str().unwrap_or("").to_string(),
                            c["schemaName"].as_str().unwrap_or("").to_string(),
                        ),
                    );
                }
            }
            _ => self.ops.push(v),
        }
    }

    /// Message data: opcode 1, u32 subscription id, u64 log time, payload.
    fn on_binary(&mut self, b: &[u8]) {
        if b.first() != Some(&1) || b.len() < 13 {
            return;
        }
        let sub = u32::from_le_bytes(b[1..5].try_into().expect("4 bytes"));
        if let Some(topic) = self.subscriptions.get(&sub) {
            self.received
                .entry(topic.clone())
                .or_default()
                .push(b[13..].to_vec());
        }
    }

    fn subscribe(&mut self, id: u32, topic: &str) {
        let channel = self
            .channels
            .get(topic)
            .unwrap_or_else(|| panic!("{topic} not advertised: {:?}", self.channels.keys()))
            .0;
        self.subscriptions.insert(id, topic.to_string());
        self.send(&json!({"op": "subscribe", "subscriptions": [{"id": id, "channelId": channel}]}));
    }

    fn json_of(&self, topic: &str) -> Vec<Value> {
        self.received
            .get(topic)
            .map(|v| {
                v.iter()
                    .map(|p| serde_json::from_slice(p).expect("JSON view payload"))
                    .collect()
            })
            .unwrap_or_default()
    }

    /// The `parameterValues` answer to request `id`, waiting up to `within`.
    fn parameter_values(&mut self, id: &str, within: Duration) -> Option<Vec<Value>> {
        let until = Instant::now() + within;
        while Instant::now() < until {
            if let Some(pos) = self
                .ops
                .iter()
                .position(|o| o["op"] == "parameterValues" && o["id"] == id)
            {
                let o = self.ops.remove(pos);
                return o["parameters"].as_array().cloned();
            }
            self.pump(Duration::from_millis(100));
        }
        None
    }
}

/// A small pipeline (a 4 mm female heart, Mitchell-Schaeffer cells, two beats) whose solver
/// waits for the live view and for the test's own node `tester`, so a viewer can subscribe
/// and edit a parameter before the run starts.
fn pipeline_launch(session: &str) -> std::path::PathBuf {
    common::write_temp(
        "liveview",
        &format!("{session}.toml"),
        &format!(
            r#"[session]
name = "{session}"
timeout_s = 240.0

[[node]]
name = "anatomy"
kind = "anatomy"
[node.params]
subject = "female"
spacing_mm = 4.0

[[node]]
name = "electrodes"
kind = "electrodes"

[[node]]
name = "solver"
kind = "solver"
role = "task"
[node.params]
model = "ms"
beats = 2
bcl_ms = 500.0
# The test's own node: the run starts once the client has subscribed.
wait_for = "ecg,liveview,tester"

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
    )
}

/// `cardiotwin launch FILE --live-view 127.0.0.1:PORT`, its stderr piped.
fn launch_with_live_view(file: &std::path::Path, port: u16) -> std::process::Child {
    cardiotwin()
        .arg("launch")
        .arg(file)
        .arg("--live-view")
        .arg(format!("127.0.0.1:{port}"))
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("launch")
}

/// What the solver node itself holds for `conductivity_scale` (`cardiotwin param get`).
fn solver_conductivity_scale(session: &str) -> String {
    let got = cardiotwin()
        .args([
            "param",
            "get",
            "solver",
            "conductivity_scale",
            "--session",
            session,
        ])
        .output()
        .expect("param get");
    assert!(got.status.success(), "{}", stderr_of(&got));
    String::from_utf8_lossy(&got.stdout).trim().to_string()
}

/// Every `/cardiotwin/...` topic a Foxglove layout names (message paths cut at the field).
fn collect_topics(v: &Value, out: &mut Vec<String>) {
    match v {
        Value::String(s) if s.starts_with("/cardiotwin/") => {
            let topic = s.split('.').next().unwrap_or(s).to_string();
            if !out.contains(&topic) {
                out.push(topic);
            }
        }
        Value::Array(a) => a.iter().for_each(|x| collect_topics(x, out)),
        Value::Object(o) => o.iter().for_each(|(k, x)| {
            collect_topics(&Value::String(k.clone()), out);
            collect_topics(x, out);
        }),
        _ => {}
    }
}

fn param<'a>(params: &'a [Value], name: &str) -> Option<&'a Value> {
    params
        .iter()
        .find(|p| p["name"] == name)
        .map(|p| &p["value"])
}

#[test]
fn foxglove_client_sees_the_running_twin_and_edits_a_parameter() {
    let session = format!("live{}", std::process::id());
    let port = free_port();
    let file = pipeline_launch(&session);
    let mut launcher = launch_with_live_view(&file, port);
    let mut fox = FoxClient::connect(port, Duration::from_secs(60));
    // It listens on loopback only: the kernel's socket table has it on 127.0.0.1.
    if let Ok(tcp) = std::fs::read_to_string("/proc/net/tcp") {
        let listening: Vec<&str> = tcp
            .lines()
            .skip(1)
            .filter_map(|l| {
                let f: Vec<&str> = l.split_whitespace().collect();
                // local_address is IP:PORT in hex; state 0A is LISTEN.
                (f.get(3) == Some(&"0A")
                    && f.get(1)
                        .is_some_and(|a| a.ends_with(&format!(":{port:04X}"))))
                .then(|| f[1])
            })
            .collect();
        assert_eq!(
            listening,
            [format!("0100007F:{port:04X}").as_str()],
            "{tcp}"
        );
    }

    // The server says who it is and that it has parameters; the views are advertised.
    let deadline = Instant::now() + Duration::from_secs(60);
    while !fox.channels.contains_key("/cardiotwin/ecg_plot/baseline") {
        assert!(
            Instant::now() < deadline,
            "advertised only {:?}",
            fox.channels.keys()
        );
        fox.pump(Duration::from_millis(200));
    }
    let info = fox.server_info.clone().expect("serverInfo");
    assert!(
        info["capabilities"]
            .as_array()
            .is_some_and(|c| c.iter().any(|c| c == "parameters")),
        "{info}"
    );
    for (topic, schema) in [
        ("/cardiotwin/ecg_plot", "cardiotwin.EcgSample"),
        ("/cardiotwin/heart", "foxglove.PointCloud"),
        ("/cardiotwin/electrodes_scene", "foxglove.SceneUpdate"),
        ("/cardiotwin/diagnosis_log", "foxglove.Log"),
    ] {
        assert_eq!(fox.channels[topic].1, "json", "{topic}");
        assert_eq!(fox.channels[topic].2, schema, "{topic}");
    }
    assert_eq!(fox.channels["/cardiotwin/ecg"].1, "cdr");
    assert_eq!(
        fox.channels["/cardiotwin/ecg"].2,
        "cardiotwin_msgs/msg/EcgBlock"
    );
    // One plot per electrode placement of the study grid (baseline and 42 transforms).
    let per_set = fox
        .channels
        .keys()
        .filter(|t| t.starts_with("/cardiotwin/ecg_plot/"))
        .count();
    assert_eq!(per_set, 43, "{:?}", fox.channels.keys());
    let second_set = fox
        .channels
        .keys()
        .filter(|t| t.starts_with("/cardiotwin/ecg_plot/") && !t.ends_with("/baseline"))
        .min()
        .cloned()
        .expect("a transformed placement");
    // The committed layout opens on topics the live view serves.
    let layout: Value = serde_json::from_str(
        &std::fs::read_to_string(common::repo_root().join("bags/foxglove-layout.json"))
            .expect("layout"),
    )
    .expect("the layout is JSON");
    let mut named = Vec::new();
    collect_topics(&layout, &mut named);
    assert!(named.len() >= 4, "{named:?}");
    for t in &named {
        assert!(
            fox.channels.contains_key(t),
            "the layout names {t}, which is not served"
        );
    }
    fox.subscribe(1, "/cardiotwin/ecg_plot");
    fox.subscribe(2, "/cardiotwin/heart");
    fox.subscribe(3, "/cardiotwin/electrodes_scene");
    fox.subscribe(4, "/cardiotwin/diagnosis_log");
    fox.subscribe(5, "/cardiotwin/ecg");
    fox.subscribe(6, &second_set);

    // The parameters panel: every node's parameters as <node>.<param>, in the answer to the
    // first request (the live view holds it until it has heard from every node).
    fox.send(&json!({"op": "getParameters", "parameterNames": [], "id": "get"}));
    let all = fox
        .parameter_values("get", Duration::from_secs(15))
        .expect("an answer to getParameters");
    assert_eq!(param(&all, "solver.conductivity_scale"), Some(&json!(1.0)));
    assert_eq!(param(&all, "anatomy.subject"), Some(&json!("female")));

    // An edit goes to the node, which validates it: a bad value is refused with its reason...
    fox.send(&json!({"op": "setParameters", "id": "bad",
        "parameters": [{"name": "solver.conductivity_scale", "value": -1.0}]}));
    let answer = fox
        .parameter_values("bad", Duration::from_secs(10))
        .expect("an answer to the refused edit");
    assert_eq!(
        param(&answer, "solver.conductivity_scale"),
        Some(&json!(1.0))
    );
    let refusal = fox
        .ops
        .iter()
        .find(|o| {
            o["op"] == "status" && o["message"].as_str().is_some_and(|m| m.contains("refused"))
        })
        .cloned()
        .unwrap_or_else(|| panic!("no refusal status: {:?}", fox.ops));
    assert_eq!(refusal["level"], 2, "{refusal}");
    assert!(
        refusal["message"]
            .as_str()
            .is_some_and(|m| m.contains("solver.conductivity_scale")),
        "{refusal}"
    );
    // ... a good one is applied, and the node itself says so.
    fox.send(&json!({"op": "setParameters", "id": "good",
        "parameters": [{"name": "solver.conductivity_scale", "value": 1.5}]}));
    let answer = fox
        .parameter_values("good", Duration::from_secs(10))
        .expect("an answer to the edit");
    assert_eq!(
        param(&answer, "solver.conductivity_scale"),
        Some(&json!(1.5))
    );
    assert_eq!(solver_conductivity_scale(&session), "1.5");

    // Now the run starts: the test's node appears, the solver stops waiting.
    let tester = common::tester_node(&session, "tester");
    let deadline = Instant::now() + Duration::from_secs(120);
    while fox.json_of("/cardiotwin/diagnosis_log").len() < 2 {
        assert!(
            Instant::now() < deadline && !fox.closed,
            "no diagnoses; got {:?}",
            fox.received
                .iter()
                .map(|(k, v)| (k, v.len()))
                .collect::<Vec<_>>()
        );
        fox.pump(Duration::from_millis(200));
    }
    fox.pump(Duration::from_millis(500));
    drop(tester);

    // ECG samples of the baseline placement: simulated time and twelve leads in mV.
    let ecg = fox.json_of("/cardiotwin/ecg_plot");
    assert!(ecg.len() >= 500, "{} ECG samples", ecg.len());
    for lead in [
        "I", "II", "III", "aVR", "aVL", "aVF", "V1", "V2", "V3", "V4", "V5", "V6",
    ] {
        assert!(ecg[10][lead].is_number(), "{lead}: {}", ecg[10]);
    }
    assert_eq!(ecg[10]["electrode_set"], "baseline");
    let v2_range = ecg
        .iter()
        .filter_map(|s| s["V2"].as_f64())
        .fold((f64::MAX, f64::MIN), |(lo, hi), v| (lo.min(v), hi.max(v)));
    assert!(v2_range.1 - v2_range.0 > 0.01, "V2 is flat: {v2_range:?}");
    let other = fox.json_of(&second_set);
    assert_eq!(other.len(), ecg.len(), "{second_set}");
    assert_ne!(other[0]["electrode_set"], "baseline");

    // The heart: a point cloud of every cell, with Vm streaming and activation times at the end.
    let hearts = fox.json_of("/cardiotwin/heart");
    assert!(hearts.len() >= 3, "{} heart clouds", hearts.len());
    let last = hearts.last().expect("a heart");
    assert_eq!(last["point_stride"], 20);
    let fields: Vec<&str> = last["fields"]
        .as_array()
        .expect("fields")
        .iter()
        .filter_map(|f| f["name"].as_str())
        .collect();
    assert_eq!(fields, ["x", "y", "z", "activation_ms", "vm_mv"]);
    let data_len = last["data"].as_str().expect("base64 data").len() / 4 * 3;
    assert!(data_len >= 20 * 500, "{data_len} bytes of points");
    // The electrodes arrived although their only message was sent before the subscription.
    let scene = fox.json_of("/cardiotwin/electrodes_scene");
    assert_eq!(scene.len(), 1);
    assert_eq!(
        scene[0]["entities"][0]["spheres"].as_array().map(Vec::len),
        Some(10)
    );
    // Diagnoses as log lines; the CDR EcgBlock with its encapsulation header.
    let log = fox.json_of("/cardiotwin/diagnosis_log");
    assert!(
        log[0]["message"]
            .as_str()
            .is_some_and(|m| m.contains("beat")),
        "{}",
        log[0]
    );
    let cdr = &fox.received["/cardiotwin/ecg"];
    assert!(!cdr.is_empty());
    assert_eq!(&cdr[0][..4], &[0, 1, 0, 0]);

    // The session ends when the run is done; the live view stops cleanly with it.
    let status = launcher.wait().expect("launcher");
    let mut err = String::new();
    if let Some(mut e) = launcher.stderr.take() {
        use std::io::Read;
        let _ = e.read_to_string(&mut err);
    }
    assert!(status.success(), "{err}");
}

/// f32 field `k` of every point of a `foxglove.PointCloud` (JSON encoding).
fn cloud_field(cloud: &Value, k: usize) -> Vec<f32> {
    let data = base64_decode(cloud["data"].as_str().expect("data"));
    let stride = cloud["point_stride"].as_u64().expect("stride") as usize;
    data.chunks_exact(stride)
        .map(|p| f32::from_le_bytes(p[4 * k..4 * k + 4].try_into().expect("4 bytes")))
        .collect()
}

fn base64_decode(s: &str) -> Vec<u8> {
    let value = |c: u8| match c {
        b'A'..=b'Z' => c - b'A',
        b'a'..=b'z' => c - b'a' + 26,
        b'0'..=b'9' => c - b'0' + 52,
        b'+' => 62,
        _ => 63,
    };
    let bytes: Vec<u8> = s.bytes().filter(|&c| c != b'=').collect();
    let mut out = Vec::with_capacity(bytes.len() * 3 / 4);
    for chunk in bytes.chunks(4) {
        let n = chunk
            .iter()
            .enumerate()
            .fold(0u32, |n, (i, &c)| n | u32::from(value(c)) << (18 - 6 * i));
        out.extend_from_slice(&n.to_be_bytes()[1..chunk.len()]);
    }
    out
}

#[test]
fn a_sweep_worker_streams_its_heart_to_the_live_view() {
    let session = format!("livesweep{}", std::process::id());
    let port = free_port();
    let dir = common::temp_dir("liveview");
    let sweep = common::write_temp(
        "liveview",
        "sweep.toml",
        &format!(
            r#"[sweep]
name = "live"
output = "{out}"
subjects = ["female"]
scenarios = ["healthy"]

[anatomy]
spacing_mm = 4.0

[electrodes]
grid = "baseline"

[solver]
model = "ms"
bcl_ms = 500.0
beats = 1
"#,
            out = dir.join("sweep-out").display()
        ),
    );
    // The control node waits for a worker; the test starts one once it watches.
    let file = common::write_temp(
        "liveview",
        "sweep-live.toml",
        &format!(
            r#"[session]
name = "{session}"
timeout_s = 240.0

[[node]]
name = "control"
kind = "control"
role = "task"
[node.params]
sweep = "{sweep}"
resume = false
"#,
            sweep = sweep.display()
        ),
    );
    let mut launcher = launch_with_live_view(&file, port);
    let mut fox = FoxClient::connect(port, Duration::from_secs(60));
    let deadline = Instant::now() + Duration::from_secs(30);
    while !fox.channels.contains_key("/cardiotwin/heart") {
        assert!(Instant::now() < deadline, "{:?}", fox.channels.keys());
        fox.pump(Duration::from_millis(100));
    }
    fox.subscribe(1, "/cardiotwin/heart");
    fox.pump(Duration::from_millis(300));
    let mut worker = cardiotwin()
        .args(["node", "worker", "--name", "w1", "--session", &session])
        .args(["--param", "live_view_hz=50"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("worker");
    // Clouds arrive while the job runs: the anatomy's (no values yet), Vm frames, and the
    // activation map at the end; the session ends when the sweep is done.
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        let clouds = fox.json_of("/cardiotwin/heart");
        let done = clouds
            .last()
            .is_some_and(|c| cloud_field(c, 3).iter().any(|a| a.is_finite()));
        if done || fox.closed {
            break;
        }
        assert!(Instant::now() < deadline, "{} clouds", clouds.len());
        fox.pump(Duration::from_millis(100));
    }
    // The session ends once the control node has the worker's result.
    let status = launcher.wait().expect("launcher");
    let _ = worker.kill();
    let _ = worker.wait();
    let mut err = String::new();
    if let Some(mut e) = launcher.stderr.take() {
        use std::io::Read;
        let _ = e.read_to_string(&mut err);
    }
    assert!(status.success(), "{err}");
    let clouds = fox.json_of("/cardiotwin/heart");
    assert!(clouds.len() >= 3, "{} clouds", clouds.len());
    let cells = cloud_field(&clouds[0], 0).len();
    assert!(cells > 500, "{cells} cells");
    let streamed = clouds
        .iter()
        .filter(|c| {
            let vm = cloud_field(c, 4);
            vm.len() == cells && vm.iter().all(|v| v.is_finite())
        })
        .count();
    assert!(
        streamed >= 2,
        "{streamed} clouds with Vm of {}",
        clouds.len()
    );
    let last = clouds.last().expect("a cloud");
    let activation = cloud_field(last, 3);
    // The job's activation map arrived (at 4 mm without calibration not every cell conducts,
    // so only the activated ones have a time).
    let activated: Vec<f32> = activation.into_iter().filter(|a| a.is_finite()).collect();
    assert!(
        !activated.is_empty(),
        "no activation map in {} clouds",
        clouds.len()
    );
    assert!(
        activated.iter().all(|a| (0.0..=500.0).contains(a)),
        "{activated:?}"
    );
}

#[test]
fn a_bad_live_view_address_is_named() {
    let out = cardiotwin()
        .args([
            "launch",
            "launch_configs/pipeline.toml",
            "--live-view",
            "localhost",
        ])
        .current_dir(common::repo_root())
        .output()
        .expect("run");
    assert!(!out.status.success());
    assert!(
        stderr_of(&out).contains("--live-view \"localhost\": expected HOST:PORT"),
        "{}",
        stderr_of(&out)
    );
    let out = cardiotwin()
        .args([
            "launch",
            "launch_configs/pipeline.toml",
            "--live-view",
            "127.0.0.1:99999",
        ])
        .current_dir(common::repo_root())
        .output()
        .expect("run");
    assert!(!out.status.success());
    assert!(
        stderr_of(&out).contains("the port must be a number"),
        "{}",
        stderr_of(&out)
    );
}

/// Foxglove's own client, `@foxglove/ws-protocol` from npm (installed by `.ci/run` from
/// nodes/liveview/tests/ws-protocol/package-lock.json), offering only the classic
/// `foxglove.websocket.v1` as Lichtblick and older Foxglove Studio releases do: it asks for
/// the parameters the moment it connects and gets every node's, sets one (the node
/// acknowledges it), and receives heart clouds, ECG samples and diagnoses. Without Node.js or
/// the package it skips, saying why; CARDIOTWIN_REQUIRE_FOXGLOVE_CLIENT turns that into a
/// failure.
#[test]
fn foxglove_own_client_on_the_classic_protocol_watches_and_edits() {
    let dir = common::repo_root().join("nodes/liveview/tests/ws-protocol");
    let required = std::env::var_os("CARDIOTWIN_REQUIRE_FOXGLOVE_CLIENT").is_some();
    let node_ok = std::process::Command::new("node")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    let installed = dir
        .join("node_modules/@foxglove/ws-protocol/package.json")
        .exists();
    if !node_ok || !installed {
        let why = if node_ok {
            "@foxglove/ws-protocol is not installed (npm ci --prefix nodes/liveview/tests/ws-protocol)"
        } else {
            "Node.js is not installed"
        };
        assert!(
            !required,
            "CARDIOTWIN_REQUIRE_FOXGLOVE_CLIENT is set but {why}"
        );
        println!("SKIPPED: {why}");
        return;
    }
    let session = format!("livev1{}", std::process::id());
    let port = free_port();
    let file = pipeline_launch(&session);
    let mut launcher = launch_with_live_view(&file, port);
    let launch_log = launcher.stderr.take().map(|mut e| {
        std::thread::spawn(move || {
            let mut s = String::new();
            let _ = std::io::Read::read_to_string(&mut e, &mut s);
            s
        })
    });
    // Connect the moment the port opens, so the first request comes before the live view
    // has heard from every node.
    let deadline = Instant::now() + Duration::from_secs(60);
    while TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(Instant::now() < deadline, "no live view on port {port}");
        std::thread::sleep(Duration::from_millis(50));
    }
    let mut client = std::process::Command::new("node")
        .arg(dir.join("client.mjs"))
        .arg(format!("ws://127.0.0.1:{port}"))
        .arg("180")
        .current_dir(&dir)
        .stdout(Stdio::piped())
        // Node's own errors go straight to the test log (a pipe nobody reads could fill).
        .stderr(Stdio::inherit())
        .spawn()
        .expect("node runs the client");
    let (tx, events) = std::sync::mpsc::channel::<Value>();
    let stdout = client.stdout.take().expect("client stdout");
    std::thread::spawn(move || {
        use std::io::BufRead;
        for line in std::io::BufReader::new(stdout)
            .lines()
            .map_while(Result::ok)
        {
            if let Ok(v) = serde_json::from_str::<Value>(&line) {
                let _ = tx.send(v);
            }
        }
    });
    let mut seen: Vec<Value> = Vec::new();
    let mut wait_for = |event: &str, within: Duration| -> Value {
        let until = Instant::now() + within;
        loop {
            if let Some(v) = seen.iter().find(|v| v["event"] == event) {
                return v.clone();
            }
            let left = until.saturating_duration_since(Instant::now());
            match events.recv_timeout(left) {
                Ok(v) => {
                    assert!(
                        !matches!(v["event"].as_str(), Some("timeout" | "closed")),
                        "the client gave up waiting for {event}: {v} after {seen:?}"
                    );
                    seen.push(v);
                }
                Err(_) => panic!("no {event} from the client within {within:?}: {seen:?}"),
            }
        }
    };
    let open = wait_for("open", Duration::from_secs(30));
    assert_eq!(open["protocol"], "foxglove.websocket.v1", "{open}");
    let params = wait_for("parameters", Duration::from_secs(30));
    for node in [
        "anatomy",
        "diagnosis",
        "ecg",
        "electrodes",
        "liveview",
        "solver",
    ] {
        assert!(
            params["nodes"]
                .as_array()
                .is_some_and(|n| n.iter().any(|x| x == node)),
            "{node} missing from the first answer: {params}"
        );
    }
    assert_eq!(params["conductivity_scale"], 1.0, "{params}");
    assert_eq!(params["subject"], "female", "{params}");
    let set = wait_for("set", Duration::from_secs(30));
    assert_eq!(set["conductivity_scale"], 1.5, "{set}");
    // The node itself holds the new value.
    assert_eq!(solver_conductivity_scale(&session), "1.5");
    wait_for("subscribed", Duration::from_secs(30));

    // The run starts once the test's node appears.
    let tester = common::tester_node(&session, "tester");
    let done = wait_for("done", Duration::from_secs(180));
    drop(tester);
    let got = &done["got"];
    assert!(got["heart"].as_u64() >= Some(2), "{done}");
    assert!(got["heartPoints"].as_u64() >= Some(500), "{done}");
    assert!(got["ecg"].as_u64() >= Some(100), "{done}");
    assert_eq!(got["ecgLeads"].as_array().map(Vec::len), Some(12), "{done}");
    assert!(
        got["diagnosisLine"]
            .as_str()
            .is_some_and(|m| m.contains("beat")),
        "{done}"
    );
    assert!(
        done["statuses"].as_array().is_some_and(|s| s
            .iter()
            .any(|m| m.as_str().is_some_and(|m| m.contains("accepted")))),
        "the node's acknowledgement: {done}"
    );
    let _ = client.wait();
    let status = launcher.wait().expect("launcher");
    let err = launch_log.and_then(|h| h.join().ok()).unwrap_or_default();
    assert!(status.success(), "{err}");
}
