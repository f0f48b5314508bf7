//! Nothing a session opens listens beyond loopback unless its launch file says so: every
//! socket of every node process, read from /proc while the session runs, is bound to a
//! loopback address. Its own test binary: the ports are its own.

mod common;

use std::collections::BTreeSet;
use std::time::{Duration, Instant};

use common::{cardiotwin, spawn_logged, started_pid, write_temp};

/// Socket inodes a process holds.
fn socket_inodes(pid: i32) -> BTreeSet<u64> {
    let Ok(fds) = std::fs::read_dir(format!("/proc/{pid}/fd")) else {
        return BTreeSet::new();
    };
    fds.flatten()
        .filter_map(|e| std::fs::read_link(e.path()).ok())
        .filter_map(|l| {
            let l = l.to_string_lossy().into_owned();
            l.strip_prefix("socket:[")?.strip_suffix(']')?.parse().ok()
        })
        .collect()
}

/// A /proc/net address (`0100007F:1F90`, or 32 hex digits for IPv6) is loopback.
fn is_loopback(hex_addr: &str) -> bool {
    let ip = hex_addr.split(':').next().unwrap_or("");
    match ip.len() {
        // Little-endian IPv4: the first octet is the last byte.
        8 => ip.ends_with("7F"),
        // ::1, or ::ffff:127.x.y.z (v4-mapped, the last word little-endian).
        32 => {
            ip == "00000000000000000000000001000000"
                || (ip.starts_with("0000000000000000FFFF0000") && ip.ends_with("7F"))
        }
        _ => false,
    }
}

/// Listening TCP and bound UDP sockets of `inodes` that are not on loopback, as
/// `proto address`.
fn exposed(inodes: &BTreeSet<u64>) -> Vec<String> {
    let mut out = Vec::new();
    for (file, listening_state) in [("tcp", "0A"), ("tcp6", "0A"), ("udp", "07"), ("udp6", "07")] {
        let Ok(text) = std::fs::read_to_string(format!("/proc/net/{file}")) else {
            continue;
        };
        for line in text.lines().skip(1) {
            let f: Vec<&str> = line.split_whitespace().collect();
            if f.len() < 10 {
                continue;
            }
            let (local, state, inode) = (f[1], f[3], f[9].parse::<u64>().unwrap_or(0));
            if state == listening_state && inodes.contains(&inode) && !is_loopback(local) {
                out.push(format!("{file} {local}"));
            }
        }
    }
    out
}

#[test]
fn loopback_addresses_are_recognised() {
    assert!(is_loopback("0100007F:1D17"));
    assert!(!is_loopback("00000000:1D17"), "0.0.0.0 is every interface");
    assert!(!is_loopback("0A00E70A:1D17"));
    assert!(is_loopback("00000000000000000000000001000000:1D17"));
    assert!(!is_loopback("00000000000000000000000000000000:1D17"));
    assert!(is_loopback("0000000000000000FFFF00000100007F:1D17"));
}

/// A session on Zenoh with the live view and the ROS 2 bridge (DDS and rmw_zenoh), every
/// endpoint left at what the launch file gives: while it runs, no node process has a
/// listening or bound socket off loopback, except the DDS side of the ros2 node (RustDDS binds
/// its UDP sockets to 0.0.0.0 and ros2-client offers no bind address), which the node says
/// in a warning; `dds = false` leaves nothing off loopback at all.
/// Runs the session (the ros2 node with or without DDS) and returns how many ros2 UDP
/// sockets were off loopback; anything else off loopback fails.
fn run_session(dds: bool) -> usize {
    let (z, lv, rz) = (
        common::free_port(),
        common::free_port(),
        common::free_port(),
    );
    let session = format!("exposure{}{dds}", std::process::id());
    let file = write_temp(
        "exposure",
        "exposure.toml",
        &format!(
            r#"[session]
name = "{session}"
transport = "zenoh"
shutdown_grace_s = 5.0
timeout_s = 300.0

[zenoh]
mode = "peer"
listen = ["tcp/127.0.0.1:0"]
connect = ["tcp/127.0.0.1:{z}"]

[[node]]
name = "anatomy"
kind = "anatomy"
role = "service"
zenoh_listen = ["tcp/127.0.0.1:{z}"]
zenoh_connect = []
[node.params]
spacing_mm = 4.0

[[node]]
name = "electrodes"
kind = "electrodes"
role = "service"
[node.params]
grid = "baseline"

[[node]]
name = "liveview"
kind = "liveview"
role = "service"
[node.params]
port = {lv}

[[node]]
name = "ros2"
kind = "ros2"
role = "service"
[node.params]
domain_id = 77
dds = {dds}
rmw_zenoh = true
zenoh_listen = "tcp/127.0.0.1:{rz}"

[[node]]
name = "solver"
kind = "solver"
role = "task"
[node.params]
model = "ms"
beats = 4
bcl_ms = 500.0
wait_for = "ecg,diagnosis,liveview,ros2"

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
    let mut launch = cardiotwin();
    launch.arg("launch").arg(&file);
    let (mut launcher, log) = spawn_logged(launch);
    let names = [
        "anatomy",
        "electrodes",
        "liveview",
        "ros2",
        "solver",
        "ecg",
        "diagnosis",
    ];
    let mut pids: Vec<(String, i32)> = Vec::new();
    let mut seen_sockets = 0usize;
    let mut bad: BTreeSet<String> = BTreeSet::new();
    let mut lines = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(240);
    let status = loop {
        for l in log.try_iter() {
            for n in names {
                if let Some(pid) = started_pid(&l, n) {
                    pids.push((n.to_string(), pid));
                }
            }
            lines.push(l);
        }
        for (n, pid) in &pids {
            let inodes = socket_inodes(*pid);
            seen_sockets = seen_sockets.max(inodes.len());
            for e in exposed(&inodes) {
                bad.insert(format!("{n}: {e}"));
            }
        }
        if let Some(s) = launcher.try_wait().expect("wait") {
            break s;
        }
        assert!(Instant::now() < deadline, "session did not end: {lines:#?}");
        std::thread::sleep(Duration::from_millis(100));
    };
    lines.extend(log.try_iter());
    assert!(status.success(), "{lines:#?}");
    assert_eq!(pids.len(), names.len(), "every node started: {pids:?}");
    assert!(seen_sockets > 0, "the nodes' sockets were read");
    let others: Vec<&String> = bad
        .iter()
        .filter(|b| !b.starts_with("ros2: udp "))
        .collect();
    assert!(others.is_empty(), "sockets off loopback: {bad:#?}");
    assert!(
        bad.is_empty()
            || lines
                .iter()
                .any(|l| l.contains("DDS receives on every interface")),
        "the ros2 node says its DDS sockets are off loopback: {bad:#?}"
    );
    bad.len()
}

#[test]
fn a_networked_session_listens_only_on_loopback() {
    assert_eq!(run_session(false), 0, "without DDS nothing is off loopback");
    assert!(
        run_session(true) > 0,
        "RustDDS's wildcard sockets are seen (if not, the exception can go)"
    );
}
