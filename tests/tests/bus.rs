//! Two processes exchange every message type over iceoryx2 and over Zenoh (loopback only); a
//! late joiner gets the latched anatomy; garbage bytes are logged and skipped.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use cardiotwin_e2e::{free_port, one_of_each, unique_session};
use cardiotwin_msgs::{Message, Qos};
use cardiotwin_runtime::bus::{Bus, RawPublisher};
use cardiotwin_runtime::{NodeOptions, TransportKind, open_transport};

struct Peer {
    child: Child,
    lines: mpsc::Receiver<String>,
}

impl Drop for Peer {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn spawn_peer(args: &[String]) -> Peer {
    let mut child = Command::new(env!("CARGO_BIN_EXE_bus-peer"))
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("bus-peer starts");
    let stdout = child.stdout.take().expect("piped stdout");
    let (tx, lines) = mpsc::channel();
    std::thread::spawn(move || {
        for l in BufReader::new(stdout).lines().map_while(Result::ok) {
            let _ = tx.send(l);
        }
    });
    Peer { child, lines }
}

fn qos_of(topic: &str) -> Qos {
    use cardiotwin_msgs::*;
    match topic {
        "anatomy" => Anatomy::QOS,
        "electrodes" => ElectrodeSets::QOS,
        "vm" => VmFrame::QOS,
        "activation" => ActivationMap::QOS,
        "params" => Params::QOS,
        "status" => NodeStatus::QOS,
        _ => EcgBlock::QOS,
    }
}

/// Publishes every sample (after `garbage` on the status topic) until the peer has printed
/// one decoded message per topic; returns what it printed.
fn exchange(opts: &NodeOptions, peer_args: Vec<String>, garbage: bool) -> Vec<serde_json::Value> {
    let transport = open_transport(opts, "test-pub").expect("transport");
    let bus = Bus::new(transport, &opts.session, "test-pub").expect("bus");
    let samples = one_of_each();
    let mut pubs: Vec<(Box<dyn RawPublisher>, Vec<u8>)> = samples
        .iter()
        .map(|(topic, _, bytes)| {
            let mut b = bytes.clone();
            // Stamp this session into the payload the way Publisher does: re-encode.
            b = restamp(topic, &b, &opts.session);
            (
                bus.raw_publisher(topic, qos_of(topic), 4096)
                    .expect("publisher"),
                b,
            )
        })
        .collect();
    let peer = spawn_peer(&peer_args);
    let deadline = Instant::now() + Duration::from_secs(30);
    let mut got = Vec::new();
    let mut topics = std::collections::BTreeSet::new();
    // Publish rounds until the peer has seen every topic, lingered and exited (its output
    // channel then disconnects).
    loop {
        assert!(Instant::now() < deadline, "timed out; got {got:?}");
        if garbage {
            let g = b"\x00\x01\x00\x00not a cardiotwin message at all";
            pubs[10]
                .0
                .publish_with(g.len(), &mut |buf| buf.copy_from_slice(g))
                .expect("garbage sent");
        }
        for (p, bytes) in &mut pubs {
            p.publish_with(bytes.len(), &mut |buf| buf.copy_from_slice(bytes))
                .expect("publish");
            p.serve_late_joiners().expect("serve");
        }
        loop {
            match peer.lines.recv_timeout(Duration::from_millis(20)) {
                Ok(l) => {
                    let v: serde_json::Value = serde_json::from_str(&l).expect("peer prints JSON");
                    if let Some(t) = v.get("topic").and_then(|t| t.as_str())
                        && v.get("message").is_some()
                    {
                        topics.insert(t.to_string());
                    }
                    got.push(v);
                }
                Err(mpsc::RecvTimeoutError::Timeout) => break,
                Err(mpsc::RecvTimeoutError::Disconnected) => {
                    assert_eq!(topics.len(), samples.len(), "peer exited early: {got:?}");
                    return got;
                }
            }
        }
    }
}

fn restamp(topic: &str, bytes: &[u8], session: &str) -> Vec<u8> {
    use cardiotwin_msgs::*;
    fn re<M: Message>(b: &[u8], session: &str) -> Vec<u8> {
        let mut m = M::decode(b).expect("sample decodes");
        m.header_mut().session = session.to_string();
        m.encode()
    }
    match topic {
        "anatomy" => re::<Anatomy>(bytes, session),
        "electrodes" => re::<ElectrodeSets>(bytes, session),
        "vm" => re::<VmFrame>(bytes, session),
        "activation" => re::<ActivationMap>(bytes, session),
        "ecg" => re::<EcgBlock>(bytes, session),
        "diagnosis" => re::<Diagnosis>(bytes, session),
        "params" => re::<Params>(bytes, session),
        "param_change" => re::<ParamChange>(bytes, session),
        "param_ack" => re::<ParamAck>(bytes, session),
        "sweep" => re::<SweepCommand>(bytes, session),
        _ => re::<NodeStatus>(bytes, session),
    }
}

fn check_all_types(got: &[serde_json::Value], session: &str) {
    for (topic, expected, _) in one_of_each() {
        let m = got
            .iter()
            .find(|v| v["topic"] == topic && v.get("message").is_some())
            .unwrap_or_else(|| panic!("no {topic} received"));
        let mut want = expected.clone();
        want["header"]["session"] = serde_json::Value::from(session);
        assert_eq!(m["message"], want, "{topic} arrived changed");
    }
}

fn peer_args(opts: &NodeOptions, extra: &[&str]) -> Vec<String> {
    let mut a = vec![
        "--session".to_string(),
        opts.session.clone(),
        "--transport".into(),
        opts.transport.to_string(),
    ];
    for e in &opts.zenoh_args.connect {
        a.extend(["--zenoh-connect".to_string(), e.clone()]);
    }
    a.extend(extra.iter().map(|s| s.to_string()));
    a
}

#[test]
fn every_message_type_crosses_iceoryx2_between_processes_and_garbage_is_skipped() {
    let opts = NodeOptions::new(&unique_session("iox"), TransportKind::Iceoryx2);
    let got = exchange(&opts, peer_args(&opts, &["--linger-ms", "500"]), true);
    check_all_types(&got, &opts.session);
    assert!(
        got.iter()
            .any(|v| v["topic"] == "status" && v.get("invalid").is_some()),
        "the garbage payload was not reported: {got:?}"
    );
}

#[test]
fn every_message_type_crosses_zenoh_between_processes() {
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut opts = NodeOptions::new(&unique_session("zen"), TransportKind::Zenoh);
    opts.zenoh_args.listen = vec![endpoint.clone()];
    let mut peer = NodeOptions::new(&opts.session, TransportKind::Zenoh);
    peer.zenoh_args.connect = vec![endpoint];
    let got = exchange(&opts, peer_args(&peer, &[]), true);
    check_all_types(&got, &opts.session);
}

fn late_joiner(opts: &NodeOptions, peer: &NodeOptions) {
    use cardiotwin_msgs::Anatomy;
    let transport = open_transport(opts, "anatomy").expect("transport");
    let bus = Bus::new(transport, &opts.session, "anatomy").expect("bus");
    let mut publisher = bus.publisher::<Anatomy>().expect("publisher");
    let (_, _, bytes) = one_of_each().into_iter().next().expect("anatomy sample");
    let mut anatomy = Anatomy::decode(&bytes).expect("decodes");
    publisher
        .publish(&mut anatomy)
        .expect("published once, before anyone listens");
    std::thread::sleep(Duration::from_millis(300));
    let peer = spawn_peer(&peer_args(
        peer,
        &["--topic", "anatomy", "--deadline-s", "15"],
    ));
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        assert!(
            Instant::now() < deadline,
            "late joiner never got the anatomy"
        );
        publisher.serve_late_joiners().expect("serve");
        if let Ok(l) = peer.lines.recv_timeout(Duration::from_millis(50)) {
            let v: serde_json::Value = serde_json::from_str(&l).expect("JSON");
            if v["topic"] == "anatomy" {
                assert_eq!(v["message"]["subject_id"], "slab");
                assert_eq!(
                    v["message"]["header"]["sequence"], 0,
                    "the one message published"
                );
                return;
            }
        }
    }
}

#[test]
fn late_joiner_gets_the_latched_anatomy_on_iceoryx2() {
    let opts = NodeOptions::new(&unique_session("late-iox"), TransportKind::Iceoryx2);
    late_joiner(&opts, &opts.clone());
}

#[test]
fn late_joiner_gets_the_latched_anatomy_on_zenoh() {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let mut opts = NodeOptions::new(&unique_session("late-zen"), TransportKind::Zenoh);
    opts.zenoh_args.listen = vec![endpoint.clone()];
    let mut peer = NodeOptions::new(&opts.session, TransportKind::Zenoh);
    peer.zenoh_args.connect = vec![endpoint];
    late_joiner(&opts, &peer);
}

/// Router deployments: two peers that only know a router (here a session in router mode,
/// as zenohd would be) meet through it, gossip on.
#[test]
fn peers_meet_through_a_zenoh_router() {
    use cardiotwin_runtime::bus::{ZenohConfig, ZenohMode, ZenohTransport};
    let router_ep = format!("tcp/127.0.0.1:{}", free_port());
    let _router = ZenohTransport::open(&ZenohConfig {
        mode: ZenohMode::Router,
        listen: vec![router_ep.clone()],
        connect: vec![],
        config_file: None,
        gossip: true,
    })
    .expect("router session");
    let mut opts = NodeOptions::new(&unique_session("router"), TransportKind::Zenoh);
    opts.zenoh_args.listen = vec![format!("tcp/127.0.0.1:{}", free_port())];
    opts.zenoh_args.connect = vec![router_ep.clone()];
    let mut peer = NodeOptions::new(&opts.session, TransportKind::Zenoh);
    peer.zenoh_args.connect = vec![router_ep];
    let got = exchange(&opts, peer_args(&peer, &[]), false);
    check_all_types(&got, &opts.session);
}

/// A Zenoh JSON5 config file is applied, and the launch file's endpoints override it.
#[test]
fn zenoh_config_file_is_read_and_bad_files_are_named() {
    use cardiotwin_runtime::bus::{ZenohConfig, ZenohTransport};
    let dir = std::env::temp_dir().join(unique_session("zcfg"));
    std::fs::create_dir_all(&dir).expect("dir");
    let bad = dir.join("bad.json5");
    std::fs::write(&bad, "{ mode: ").expect("write");
    let cfg = ZenohConfig {
        config_file: Some(bad.clone()),
        ..ZenohConfig::default()
    };
    let e = ZenohTransport::open(&cfg).expect_err("broken file");
    assert!(e.to_string().contains("bad.json5"), "{e}");
    let good = dir.join("good.json5");
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    std::fs::write(&good, format!("{{ mode: \"peer\", listen: {{ endpoints: [\"{ep}\"] }}, scouting: {{ multicast: {{ enabled: false }} }} }}")).expect("write");
    let t = ZenohTransport::open(&ZenohConfig {
        config_file: Some(good),
        ..ZenohConfig::default()
    })
    .expect("good file");
    let listening = std::net::TcpStream::connect(ep.trim_start_matches("tcp/")).is_ok();
    drop(t);
    assert!(listening, "the file's listen endpoint was not used");
}

/// A node's last message before it exits reaches a subscriber that is waiting for it (on
/// iceoryx2 a subscriber cannot take samples of a publisher that is gone, so the publisher
/// keeps its memory briefly after its last send). Repeated to catch the race.
#[test]
fn last_message_of_an_exiting_node_is_not_lost_on_iceoryx2() {
    use cardiotwin_msgs::NodeStatus;
    let opts = NodeOptions::new(&unique_session("last"), TransportKind::Iceoryx2);
    let transport = open_transport(&opts, "test-sub").expect("transport");
    let bus = Bus::new(transport, &opts.session, "test-sub").expect("bus");
    let mut sub = bus.subscriber::<NodeStatus>().expect("subscriber");
    for round in 0..5 {
        let mut peer = Command::new(env!("CARGO_BIN_EXE_bus-peer"))
            .args(peer_args(&opts, &["--publish-once"]))
            .spawn()
            .expect("peer runs");
        let got = sub.recv(Duration::from_secs(10)).expect("recv");
        let status = peer.wait().expect("peer exits");
        assert!(status.success(), "round {round}: peer failed");
        let m = got
            .unwrap_or_else(|| panic!("round {round}: the exiting node's last message was lost"));
        assert_eq!(m.message, "last words");
    }
}
