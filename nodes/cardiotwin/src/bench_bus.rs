//! `cardiotwin bench bus`: one publisher (this process) and one subscriber (a child process)
//! per transport, VmFrames of 1.2 million f32 (4.8 MB) and of 25 f32 (100 bytes). The frame
//! is written once by the publisher (straight into shared memory on iceoryx2) and read once by
//! the subscriber. Latency is publish-to-receive of paced messages; throughput is unpaced.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use cardiotwin_msgs::{NodeStatus, VmFrame};
use cardiotwin_runtime::bus::{Bus, wall_time_ns};
use cardiotwin_runtime::{NodeOptions, TransportKind, open_transport};
use serde::{Deserialize, Serialize};

#[derive(Debug, clap::Args)]
pub struct BusBenchArgs {
    /// Frames per throughput run.
    #[arg(long, default_value_t = 200)]
    pub frames: u32,
    /// Messages per latency run (paced every 2 ms).
    #[arg(long, default_value_t = 500)]
    pub pings: u32,
    /// Cells per large frame.
    #[arg(long, default_value_t = 1_200_000)]
    pub cells: usize,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, clap::Args)]
pub struct BusPeerArgs {
    #[command(flatten)]
    pub node: NodeOptions,
}

/// What the subscriber measured for one run.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PeerStats {
    pub messages: u64,
    pub bytes: u64,
    pub seconds: f64,
    pub latency_us: Vec<f64>,
    pub checksum: f64,
}

#[derive(Debug, Serialize)]
struct RunFigures {
    transport: String,
    payload_bytes: usize,
    mode: &'static str,
    messages_per_s: f64,
    mb_per_s: f64,
    latency_p50_us: f64,
    latency_p99_us: f64,
}

fn percentile(v: &mut [f64], p: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let i = ((v.len() - 1) as f64 * p).round() as usize;
    v[i]
}

fn memcpy_gb_per_s(bytes: usize) -> f64 {
    let src = vec![1u8; bytes];
    let mut dst = vec![0u8; bytes];
    dst.copy_from_slice(&src);
    let reps = 50;
    let t = Instant::now();
    for _ in 0..reps {
        dst.copy_from_slice(std::hint::black_box(&src));
        std::hint::black_box(&mut dst);
    }
    (bytes * reps) as f64 / t.elapsed().as_secs_f64() / 1e9
}

/// The subscriber: reads `count` frames per run; runs are announced by the frame's beat.
pub fn peer(a: &BusPeerArgs) -> anyhow::Result<i32> {
    let transport = open_transport(&a.node, "bench-sub")?;
    let bus = Bus::new(transport, &a.node.session, "bench-sub")?;
    let mut sub = bus.subscriber::<VmFrame>()?;
    let mut ready = bus.publisher::<NodeStatus>()?;
    let mut stats: Option<PeerStats> = None;
    let mut first = Instant::now();
    let mut idle_since = Instant::now();
    loop {
        if stats.is_none() {
            let mut s = NodeStatus {
                node: "bench-sub".into(),
                state: "running".into(),
                ..NodeStatus::default()
            };
            ready.publish(&mut s)?;
        }
        let got = sub.recv_vm_with(Duration::from_millis(50), &mut |f| {
            let now = wall_time_ns();
            let vm = f.vm_mv();
            // Read every value once, as a consumer of the frame would (eight lanes, so the
            // pass runs at memory speed rather than at one add's latency per value).
            let mut lanes = [0f32; 8];
            let chunks = vm.chunks_exact(8);
            let tail: f32 = chunks.remainder().iter().sum();
            for c in chunks {
                for (l, x) in lanes.iter_mut().zip(c) {
                    *l += x;
                }
            }
            let sum = f64::from(lanes.iter().sum::<f32>() + tail);
            (f.final_frame, f.header.wall_time_ns, now, vm.len(), sum)
        })?;
        let Some((last, sent, now, n, sum)) = got else {
            if idle_since.elapsed() > Duration::from_secs(30) {
                bail!("no frames for 30 s");
            }
            continue;
        };
        idle_since = Instant::now();
        let s = stats.get_or_insert_with(|| {
            first = Instant::now();
            PeerStats {
                messages: 0,
                bytes: 0,
                seconds: 0.0,
                latency_us: vec![],
                checksum: 0.0,
            }
        });
        s.messages += 1;
        s.bytes += 4 * n as u64;
        s.latency_us.push((now - sent) as f64 / 1e3);
        s.checksum += sum;
        if last {
            s.seconds = first.elapsed().as_secs_f64();
            println!("{}", serde_json::to_string(s)?);
            stats = None;
        }
        if n == 0 {
            return Ok(0);
        }
    }
}

fn one_transport(kind: TransportKind, a: &BusBenchArgs) -> anyhow::Result<Vec<RunFigures>> {
    let session = format!("bench-{}-{}", kind, std::process::id());
    let mut opts = NodeOptions::new(&session, kind);
    let mut peer_args = vec![
        "bench".to_string(),
        "bus-peer".into(),
        "--session".into(),
        session.clone(),
        "--transport".into(),
        kind.to_string(),
    ];
    if kind == TransportKind::Zenoh {
        let port = std::net::TcpListener::bind("127.0.0.1:0")?
            .local_addr()?
            .port();
        let ep = format!("tcp/127.0.0.1:{port}");
        opts.zenoh_args.listen = vec![ep.clone()];
        peer_args.extend(["--zenoh-connect".into(), ep]);
    }
    let transport = open_transport(&opts, "bench-pub")?;
    let bus = Bus::new(transport, &session, "bench-pub")?;
    let mut publisher = bus.publisher_on::<VmFrame>("vm", 256 + 4 * a.cells)?;
    let mut ready = bus.subscriber::<NodeStatus>()?;
    let mut child = Command::new(std::env::current_exe()?)
        .args(&peer_args)
        .stdout(Stdio::piped())
        .spawn()
        .context("starting the subscriber process")?;
    let mut lines = BufReader::new(child.stdout.take().context("subscriber stdout")?).lines();
    let deadline = Instant::now() + Duration::from_secs(20);
    while ready.recv(Duration::from_millis(100))?.is_none() {
        if Instant::now() > deadline {
            let _ = child.kill();
            bail!("{kind}: the subscriber never came up");
        }
    }
    let mut figures = Vec::new();
    for (cells, mode, count, pace) in [
        (a.cells, "throughput", a.frames, None),
        (a.cells, "latency", a.pings, Some(Duration::from_millis(2))),
        (25, "throughput", a.frames * 10, None),
        (25, "latency", a.pings, Some(Duration::from_millis(2))),
    ] {
        for k in 0..count {
            let last = k + 1 == count;
            publisher.publish_vm_with(0.0, 0, last, cells, &mut |vm| vm.fill(k as f32))?;
            if let Some(p) = pace {
                std::thread::sleep(p);
            }
        }
        let line = lines.next().context("subscriber ended early")??;
        let mut s: PeerStats = serde_json::from_str(&line).context("subscriber output")?;
        let payload = 4 * cells;
        figures.push(RunFigures {
            transport: kind.to_string(),
            payload_bytes: payload,
            mode,
            messages_per_s: s.messages as f64 / s.seconds.max(1e-9),
            mb_per_s: s.bytes as f64 / s.seconds.max(1e-9) / 1e6,
            latency_p50_us: percentile(&mut s.latency_us, 0.5),
            latency_p99_us: percentile(&mut s.latency_us, 0.99),
        });
    }
    // An empty frame tells the subscriber to exit.
    publisher.publish_vm_with(0.0, 0, true, 0, &mut |_| {})?;
    let _ = lines.next();
    let _ = child.wait();
    Ok(figures)
}

pub fn run(a: &BusBenchArgs) -> anyhow::Result<i32> {
    let memcpy = memcpy_gb_per_s(4 * a.cells);
    let mut all = Vec::new();
    for kind in [TransportKind::Iceoryx2, TransportKind::Zenoh] {
        all.extend(one_transport(kind, a)?);
    }
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(
                &serde_json::json!({"memcpy_gb_per_s": memcpy, "runs": all})
            )?
        );
    } else {
        println!(
            "memcpy: {memcpy:.2} GB/s ({} MB buffers)",
            4 * a.cells / 1_000_000
        );
        println!(
            "{:<9} {:>10} {:<10} {:>10} {:>10} {:>10} {:>10}",
            "transport", "bytes", "mode", "msg/s", "MB/s", "p50 us", "p99 us"
        );
        for f in &all {
            println!(
                "{:<9} {:>10} {:<10} {:>10.0} {:>10.1} {:>10.1} {:>10.1}",
                f.transport,
                f.payload_bytes,
                f.mode,
                f.messages_per_s,
                f.mb_per_s,
                f.latency_p50_us,
                f.latency_p99_us
            );
        }
    }
    Ok(0)
}
