//! Fault injection end to end: every node kind of the streaming pipeline SIGKILLed in the
//! middle of a run. The launcher reports which node died and how, stops the others, and fails
//! the session; the recorder's bag is complete when another node died (it was stopped with
//! SIGTERM and finished it), and readable and repairable when the recorder itself was killed.
//! A reader paused past Zenoh's block timeout loses nothing.

mod common;

use std::time::{Duration, Instant};

use common::{
    assert_sigkilled, cardiotwin, launch_outcome, repo_root, sigkill, signal, spawn_logged,
    started_pid, stderr_of, temp_dir, write_temp,
};

/// The streaming pipeline with Mitchell-Schaeffer cells (female heart at `spacing_mm`,
/// `beats` beats). On iceoryx2 with a recorder writing `bag`; or, given a Zenoh endpoint, on
/// Zenoh with the anatomy node listening there as the meeting point, and no recorder.
fn launch_file(
    session: &str,
    spacing_mm: f64,
    beats: u32,
    bag: Option<&str>,
    zenoh_meeting: Option<&str>,
) -> String {
    let (transport, zenoh, anatomy_endpoints) = match zenoh_meeting {
        Some(e) => (
            "zenoh",
            format!("\n[zenoh]\nlisten = [\"tcp/127.0.0.1:0\"]\nconnect = [\"{e}\"]\n"),
            format!("zenoh_listen = [\"{e}\"]\nzenoh_connect = []\n"),
        ),
        None => ("iceoryx2", String::new(), String::new()),
    };
    let (wait_for, recorder) = match bag {
        Some(b) => (
            "ecg,diagnosis,recorder",
            format!(
                "\n[[node]]\nname = \"recorder\"\nkind = \"recorder\"\nrole = \"service\"\n[node.params]\nbag = \"{b}\"\n"
            ),
        ),
        None => ("ecg,diagnosis", String::new()),
    };
    format!(
        r#"[session]
name = "{session}"
transport = "{transport}"
shutdown_grace_s = 5.0
timeout_s = 240.0
{zenoh}
[[node]]
name = "anatomy"
kind = "anatomy"
role = "service"
{anatomy_endpoints}[node.params]
subject = "female"
spacing_mm = {spacing_mm:.1}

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
beats = {beats}
bcl_ms = 600.0
wait_for = "{wait_for}"

[[node]]
name = "ecg"
kind = "ecg"
role = "task"

[[node]]
name = "diagnosis"
kind = "diagnosis"
role = "task"
{recorder}"#
    )
}

fn bag_info(path: &std::path::Path) -> serde_json::Value {
    let o = cardiotwin()
        .args(["bag", "info", "--json"])
        .arg(path)
        .output()
        .expect("bag info runs");
    assert!(
        o.status.success(),
        "bag info {}: {}",
        path.display(),
        stderr_of(&o)
    );
    serde_json::from_slice(&o.stdout).expect("JSON")
}

/// Launches the pipeline, SIGKILLs `victim` once ECG is flowing, and checks the outcome.
fn kill_mid_run(victim: &str) {
    let session = format!("fault{}{}", victim.replace('-', ""), std::process::id());
    let dir = temp_dir("faults");
    let bag = dir.join(format!("{victim}.mcap"));
    let _ = std::fs::remove_file(&bag);
    let file = write_temp(
        "faults",
        &format!("{victim}.toml"),
        &launch_file(&session, 4.0, 40, Some(&bag.display().to_string()), None),
    );
    // A subscriber of the session's ECG: the fault comes once ECG has reached it.
    let transport = std::sync::Arc::new(
        cardiotwin_runtime::bus::IceoryxTransport::new(&format!("{session}-test"))
            .expect("iceoryx2"),
    );
    let bus = cardiotwin_runtime::Bus::new(transport, &session, "test").expect("bus");
    let mut ecg: cardiotwin_runtime::Subscriber<cardiotwin_msgs::EcgBlock> =
        bus.subscriber().expect("ecg subscriber");
    let (child, rx) = common::spawn_launch(&file);
    let deadline = Instant::now() + Duration::from_secs(90);
    let mut log = Vec::new();
    let mut pid = None;
    // A few blocks, not one: a publisher killed with SIGKILL takes its shared memory along,
    // so a block the recorder had not yet taken would vanish with it.
    let mut ecg_seen = 0;
    while !(ecg_seen >= 3 && pid.is_some()) {
        assert!(
            Instant::now() < deadline,
            "{victim}: the run never got going: {log:#?}"
        );
        if ecg.recv(Duration::from_millis(20)).ok().flatten().is_some() {
            ecg_seen += 1;
        }
        while let Ok(l) = rx.try_recv() {
            pid = pid.or(started_pid(&l, victim));
            log.push(l);
        }
    }
    if victim == "recorder" {
        // The recorder writes a chunk at 1 MiB or after a second: kill it once one is on
        // disk, or there is nothing a repair could recover (the header alone is not a chunk).
        let header_only = std::fs::metadata(&bag).map_or(0, |m| m.len());
        while std::fs::metadata(&bag).map_or(0, |m| m.len()) <= header_only {
            assert!(Instant::now() < deadline, "recorder: no chunk ever written");
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    sigkill(pid.expect("pid"));
    drop(ecg);
    let (code, report) = launch_outcome(child, rx, &mut log);
    assert_eq!(code, Some(1), "{victim}: the session must fail: {log:#?}");
    assert_sigkilled(&report, victim);
    let nodes = report["nodes"].as_array().cloned().unwrap_or_default();
    for n in &nodes {
        assert!(
            n["name"] == victim || n["exit"]["kind"] != "killed" || n["stop_requested"] == true,
            "{victim}: only the victim dies unasked: {report}"
        );
    }
    let info = bag_info(&bag);
    if victim == "recorder" {
        assert_eq!(info["complete"], false, "{info}");
        let repaired = dir.join("recorder-repaired.mcap");
        let o = cardiotwin()
            .args(["bag", "repair", "--json"])
            .arg(&bag)
            .arg(&repaired)
            .output()
            .expect("repair runs");
        assert!(o.status.success(), "repair: {}", stderr_of(&o));
        let rep: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
        assert!(rep["messages_recovered"].as_u64() > Some(0), "{rep}");
        assert_eq!(bag_info(&repaired)["complete"], true);
    } else {
        assert_eq!(
            info["complete"], true,
            "{victim}: the recorder finished the bag: {info}"
        );
        assert!(
            common::channel_messages(&info, "ecg") > 0,
            "{victim}: ECG up to the fault is in the bag: {info}"
        );
    }
}

#[test]
fn each_node_kind_killed_mid_run_is_reported_and_the_bag_survives() {
    for victim in [
        "anatomy",
        "electrodes",
        "solver",
        "ecg",
        "diagnosis",
        "recorder",
    ] {
        kill_mid_run(victim);
    }
}

/// `cardiotwin node list --json` of `session`, the entry of `name` if listed.
fn listed(session: &str, name: &str) -> Option<serde_json::Value> {
    let o = cardiotwin()
        .args(["node", "list", "--session", session, "--json"])
        .output()
        .ok()?;
    let list: serde_json::Value = serde_json::from_slice(&o.stdout).ok()?;
    list["nodes"]
        .as_array()?
        .iter()
        .find(|n| n["name"] == name)
        .cloned()
}

/// One latched message of `topic` as JSON, read by a subscriber that joins now.
fn echo_one(session: &str, topic: &str) -> serde_json::Value {
    let o = cardiotwin()
        .args([
            "topic",
            "echo",
            topic,
            "--session",
            session,
            "--count",
            "1",
            "--json",
        ])
        .output()
        .expect("topic echo");
    assert!(o.status.success(), "echo {topic}: {}", stderr_of(&o));
    serde_json::from_slice(&o.stdout).unwrap_or_else(|e| panic!("echo {topic}: {e}"))
}

/// A service node SIGKILLed and started again rejoins its session: the node list shows the new
/// process, a subscriber that joins then gets the latched anatomy from it, and a parameter
/// change reaches it through the same path as before.
#[test]
fn a_killed_node_restarted_rejoins_its_session() {
    let session = format!("rejoin{}", std::process::id());
    let anatomy = || {
        cardiotwin()
            .args([
                "node",
                "anatomy",
                "--session",
                &session,
                "--transport",
                "iceoryx2",
            ])
            .args(["--param", "spacing_mm=4.0"])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .expect("anatomy node")
    };
    let wait_running = |not_pid: Option<u64>| {
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            if let Some(n) = listed(&session, "anatomy")
                && n["state"] == "running"
                && n["pid"].as_u64().is_some()
                && n["pid"].as_u64() != not_pid
            {
                return n;
            }
            assert!(Instant::now() < deadline, "anatomy never listed as running");
            std::thread::sleep(Duration::from_millis(200));
        }
    };
    let mut first = anatomy();
    let before = wait_running(None);
    let heart = echo_one(&session, "anatomy");
    assert_eq!(heart["header"]["source_node"], "anatomy", "{heart}");

    sigkill(i32::try_from(first.id()).expect("pid"));
    let _ = first.wait();
    let killed_at_ns = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i64);
    let mut second = anatomy();
    let after = wait_running(before["pid"].as_u64());
    assert_eq!(
        after["pid"].as_u64(),
        Some(u64::from(second.id())),
        "{after}"
    );

    let again = echo_one(&session, "anatomy");
    assert!(
        again["header"]["wall_time_ns"].as_i64().unwrap_or(0) > killed_at_ns,
        "the anatomy a late joiner gets is the restarted node's: {}",
        again["header"]
    );
    let o = cardiotwin()
        .args([
            "param",
            "set",
            "anatomy",
            "age_years",
            "62",
            "--session",
            &session,
        ])
        .output()
        .expect("param set");
    assert!(o.status.success(), "{}", stderr_of(&o));
    let o = cardiotwin()
        .args([
            "param",
            "get",
            "anatomy",
            "age_years",
            "--session",
            &session,
        ])
        .output()
        .expect("param get");
    assert_eq!(String::from_utf8_lossy(&o.stdout).trim(), "62.0");
    // A clean stop this time: the node removes its iceoryx2 resources itself.
    let _ = std::process::Command::new("kill")
        .args(["-TERM", &second.id().to_string()])
        .status();
    assert!(second.wait().expect("exits").success());
}

/// Runs the command `make` builds until it no longer fails for want of a Zenoh node to
/// connect to (a node just started needs a moment to listen), for up to 10 s.
fn until_reachable(make: impl Fn() -> std::process::Command) -> std::process::Output {
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let o = make().output().expect("runs");
        if o.status.success() || !stderr_of(&o).contains("could not reach a Zenoh node") {
            return o;
        }
        if Instant::now() > deadline {
            return o;
        }
        std::thread::sleep(Duration::from_millis(300));
    }
}

/// Zenoh between two network namespaces, the link down for 15 s (past the 10 s lease, so
/// the sessions close): the anatomy node in one namespace, readers in the other. A reader
/// that stays up through the drop hears the node's status again once the link is back (its
/// session reconnects by itself), and a reader that joins afterwards still gets the latched
/// anatomy, published once, before the drop.
#[test]
fn zenoh_readers_recover_from_a_link_drop_and_latched_topics_still_arrive() {
    let Some(ns) = common::Netns::create('t') else {
        eprintln!("skipped: network namespaces need root (ip netns)");
        return;
    };
    let endpoint = "tcp/10.231.0.1:7470";
    let session = format!("linkdrop-{}", std::process::id());
    let zenoh = |c: &mut std::process::Command| {
        c.args(["--session", &session, "--transport", "zenoh"]);
    };
    let mut anatomy = cardiotwin();
    anatomy.args(["node", "anatomy", "--param", "spacing_mm=4.0"]);
    zenoh(&mut anatomy);
    anatomy.args(["--zenoh-listen", endpoint]);
    let (mut anatomy, _anatomy_log) = common::spawn_logged(ns.wrap(0, &anatomy));
    let echo = |topic: &str, count: &str| {
        let mut c = cardiotwin();
        c.args([
            "topic",
            "echo",
            topic,
            "--json",
            "--count",
            count,
            "--timeout-s",
            "90",
        ]);
        zenoh(&mut c);
        c.args(["--zenoh-connect", endpoint]);
        ns.wrap(1, &c)
    };
    let before = until_reachable(|| echo("anatomy", "1"));
    assert!(before.status.success(), "{}", stderr_of(&before));
    // A reader that stays through the drop; its lines arrive on a channel as they come.
    let mut status = echo("status", "1000000");
    status.stdout(std::process::Stdio::piped());
    let mut status = status.spawn().expect("status reader");
    let (tx, lines) = std::sync::mpsc::channel::<Instant>();
    let out = status.stdout.take().expect("stdout");
    std::thread::spawn(move || {
        use std::io::BufRead;
        for _ in std::io::BufReader::new(out).lines().map_while(Result::ok) {
            if tx.send(Instant::now()).is_err() {
                break;
            }
        }
    });
    lines
        .recv_timeout(Duration::from_secs(60))
        .expect("status arrives before the drop");
    ns.set_link(1, false);
    std::thread::sleep(Duration::from_secs(15));
    while lines.try_recv().is_ok() {}
    let up = Instant::now();
    ns.set_link(1, true);
    let heard = lines
        .recv_timeout(Duration::from_secs(60))
        .expect("the reader hears the node again after the link is back");
    eprintln!("status again {:?} after the link came back", heard - up);
    let after = echo("anatomy", "1").output().expect("echo runs");
    let _ = status.kill();
    let _ = status.wait();
    let _ = anatomy.kill();
    let _ = anatomy.wait();
    assert!(after.status.success(), "{}", stderr_of(&after));
    let (b, a) = (
        String::from_utf8_lossy(&before.stdout),
        String::from_utf8_lossy(&after.stdout),
    );
    assert!(b.contains("\"cells\"") || b.contains("subject"), "{b}");
    assert_eq!(a, b, "the same latched anatomy after the drop");
}

/// `launch_configs/zenoh-acl.json5` at work: the anatomy node in one network namespace with
/// that policy (naming its side of the veth), listening on loopback and on the link. From the
/// other namespace a reader still gets the anatomy, but a parameter change is dropped by
/// Zenoh before the node sees it (no acknowledgement; `param set` retries for 5 s, then
/// fails); from the node's own host, over loopback, the same change is acknowledged.
#[test]
fn zenoh_acl_refuses_parameter_changes_from_the_network() {
    let Some(ns) = common::Netns::create('a') else {
        eprintln!("skipped: network namespaces need root (ip netns)");
        return;
    };
    let shipped = std::fs::read_to_string(repo_root().join("launch_configs/zenoh-acl.json5"))
        .expect("the shipped policy");
    assert!(shipped.contains("interfaces: [\"eth0\"]"), "{shipped}");
    let dir = temp_dir("acl");
    let policy = dir.join("acl.json5");
    std::fs::write(
        &policy,
        shipped.replace("\"eth0\"", &format!("\"{}\"", ns.link(0))),
    )
    .expect("policy");
    let session = format!("acl-{}", std::process::id());
    let (local, remote) = ("tcp/127.0.0.1:7472", "tcp/10.231.0.1:7472");
    let mut anatomy = cardiotwin();
    anatomy
        .args(["node", "anatomy", "--param", "spacing_mm=4.0"])
        .args(["--session", &session, "--transport", "zenoh"])
        .arg("--zenoh-config")
        .arg(&policy)
        .args(["--zenoh-listen", local, "--zenoh-listen", remote]);
    let (mut anatomy, anatomy_log) = spawn_logged(ns.wrap(0, &anatomy));
    let client = |args: &[&str], endpoint: &str| {
        let mut c = cardiotwin();
        c.args(args)
            .args(["--session", &session, "--transport", "zenoh"])
            .args(["--zenoh-connect", endpoint]);
        c
    };
    let read = until_reachable(|| {
        let c = client(
            &[
                "topic",
                "echo",
                "anatomy",
                "--json",
                "--count",
                "1",
                "--timeout-s",
                "60",
            ],
            remote,
        );
        ns.wrap(1, &c)
    });
    let set = |ns_i: usize, endpoint: &str, value: &str| {
        let c = client(
            &[
                "param",
                "set",
                "anatomy",
                "age_years",
                value,
                "--timeout-s",
                "5",
                "--json",
            ],
            endpoint,
        );
        ns.wrap(ns_i, &c).output().expect("param set runs")
    };
    let from_network = set(1, remote, "61");
    let from_host = set(0, local, "62");
    let _ = anatomy.kill();
    let _ = anatomy.wait();
    let node_log: Vec<String> = anatomy_log.try_iter().collect();
    assert!(read.status.success(), "remote reads: {}", stderr_of(&read));
    assert!(
        !from_network.status.success(),
        "a change from the network is refused: {}",
        String::from_utf8_lossy(&from_network.stdout)
    );
    assert!(
        from_host.status.success(),
        "a change from the host is acknowledged: {}",
        stderr_of(&from_host)
    );
    let ack: serde_json::Value =
        serde_json::from_slice(&from_host.stdout).expect("the acknowledgement as JSON");
    assert_eq!(ack["accepted"], true, "{ack}");
    let applied: Vec<&String> = node_log
        .iter()
        .filter(|l| l.contains("parameter change"))
        .collect();
    assert_eq!(
        applied.len(),
        1,
        "only the host's change reached the node: {applied:#?}"
    );
}

/// The ECG node over Zenoh stopped with SIGSTOP for 8 s in the middle of a run (a reader
/// starved of CPU on a busy machine; longer than Zenoh's default 5 s block timeout, after
/// which the solver's blocked put would close the link and drop every frame queued for it).
/// The solver waits for it, and after SIGCONT every frame arrives: the session succeeds and
/// the ECG node streamed all 601 frames.
#[test]
fn a_zenoh_reader_paused_mid_run_loses_no_frame() {
    use zenoh::Wait;
    let session = format!("paused{}", std::process::id());
    let endpoint = format!("tcp/127.0.0.1:{}", common::free_port());
    // SIGSTOP freezes the whole process, its Zenoh keep-alives too, so on a busy machine the
    // peers' 10 s lease could run out soon after the 8 s pause and close the links for that
    // reason instead. A 30 s lease keeps this test about the blocked put.
    write_temp(
        "faults",
        "paused-zenoh.json5",
        "{ transport: { link: { tx: { lease: 30000 } } } }\n",
    );
    let file = write_temp(
        "faults",
        "paused.toml",
        &launch_file(&session, 2.0, 1, None, Some(&endpoint)).replace(
            "[zenoh]\n",
            "[zenoh]\nconfig_file = \"paused-zenoh.json5\"\n",
        ),
    );
    let (child, rx) = common::spawn_launch(&file);
    let deadline = Instant::now() + Duration::from_secs(120);
    let client = common::zenoh_client(&endpoint, deadline);
    // The pause comes once ECG is flowing, so the solver is mid-run.
    let blocks = client
        .declare_subscriber(format!("cardiotwin/{session}/ecg"))
        .wait()
        .expect("ECG subscriber");
    let mut log = Vec::new();
    let mut pid = None;
    let mut flowing = false;
    while !(flowing && pid.is_some()) {
        assert!(
            Instant::now() < deadline,
            "the run never got going: {log:#?}"
        );
        flowing |= matches!(blocks.recv_timeout(Duration::from_millis(20)), Ok(Some(_)));
        while let Ok(l) = rx.try_recv() {
            pid = pid.or(started_pid(&l, "ecg"));
            log.push(l);
        }
    }
    let pid = pid.expect("the ECG node's pid");
    signal(pid, "STOP");
    std::thread::sleep(Duration::from_secs(8));
    signal(pid, "CONT");
    drop(blocks);
    let (code, report) = launch_outcome(child, rx, &mut log);
    let _ = client.close().wait();
    assert_eq!(code, Some(0), "the session succeeds: {report}\n{log:#?}");
    assert!(
        log.iter()
            .any(|l| l.contains("[ecg]") && l.contains("last frame") && l.contains("frames=601")),
        "the ECG node streamed every frame: {log:#?}"
    );
}
