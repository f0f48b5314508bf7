//! Test fixture: a second process on the bus. `listen` subscribes to every message type and
//! prints each one it receives as a JSON line `{"topic": .., "message": ..}`, until it has one
//! of each or its deadline passes.

use std::collections::BTreeSet;
use std::time::{Duration, Instant};

use anyhow::Context;
use cardiotwin_msgs::{Message, Qos, *};
use cardiotwin_runtime::bus::Bus;
use cardiotwin_runtime::{NodeOptions, open_transport};
use clap::Parser;

#[derive(Parser)]
struct Args {
    #[command(flatten)]
    node: NodeOptions,
    /// Give up after this many seconds.
    #[arg(long, default_value_t = 20.0)]
    deadline_s: f64,
    /// Only these topics (default: all).
    #[arg(long)]
    topic: Vec<String>,
    /// Instead of listening: publish one NodeStatus on `status` and exit at once (a node's
    /// last message before it exits must still reach its subscribers).
    #[arg(long)]
    publish_once: bool,
    /// Keep receiving this long after every topic was seen.
    #[arg(long, default_value_t = 0)]
    linger_ms: u64,
}

fn decode_json(topic: &str, bytes: &[u8]) -> Result<serde_json::Value, DecodeError> {
    fn j<M: Message>(b: &[u8]) -> Result<serde_json::Value, DecodeError> {
        M::decode(b).map(|m| serde_json::to_value(m).unwrap_or_default())
    }
    match topic {
        "anatomy" => j::<Anatomy>(bytes),
        "electrodes" => j::<ElectrodeSets>(bytes),
        "vm" => j::<VmFrame>(bytes),
        "activation" => j::<ActivationMap>(bytes),
        "ecg" => j::<EcgBlock>(bytes),
        "diagnosis" => j::<Diagnosis>(bytes),
        "params" => j::<Params>(bytes),
        "param_change" => j::<ParamChange>(bytes),
        "param_ack" => j::<ParamAck>(bytes),
        "sweep" => j::<SweepCommand>(bytes),
        _ => j::<NodeStatus>(bytes),
    }
}

fn qos(topic: &str) -> Qos {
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

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let transport = open_transport(&args.node, "bus-peer").context("opening the transport")?;
    let bus = Bus::new(transport, &args.node.session, "bus-peer")?;
    if args.publish_once {
        let mut p = bus.publisher::<NodeStatus>()?;
        let mut last = NodeStatus {
            node: "bus-peer".into(),
            state: "done".into(),
            message: "last words".into(),
            ..NodeStatus::default()
        };
        p.publish(&mut last)?;
        bus.close()?;
        return Ok(());
    }
    let topics: Vec<String> = if args.topic.is_empty() {
        ALL_TOPICS.iter().map(|s| s.to_string()).collect()
    } else {
        args.topic.clone()
    };
    let mut subs = Vec::new();
    for t in &topics {
        subs.push((t.clone(), bus.raw_subscriber(t, qos(t), 4096)?));
    }
    println!("{{\"ready\": true}}");
    let deadline = Instant::now() + Duration::from_secs_f64(args.deadline_s);
    let mut seen = BTreeSet::new();
    let mut all_seen_at: Option<Instant> = None;
    while Instant::now() < deadline {
        if seen.len() == topics.len() {
            let at = *all_seen_at.get_or_insert_with(Instant::now);
            if at.elapsed() >= Duration::from_millis(args.linger_ms) {
                break;
            }
        }
        for (t, s) in &mut subs {
            let mut line = None;
            s.recv_with(Duration::from_millis(5), &mut |bytes| {
                line = Some(match decode_json(t, bytes) {
                    Ok(m) => serde_json::json!({"topic": t, "message": m}),
                    Err(e) => {
                        eprintln!("bus-peer: dropped an invalid payload on {t}: {e}");
                        serde_json::json!({"topic": t, "invalid": e.to_string()})
                    }
                });
            })?;
            if let Some(l) = line {
                if l.get("message").is_some() {
                    seen.insert(t.clone());
                }
                println!("{l}");
            }
        }
    }
    if seen.len() < topics.len() {
        anyhow::bail!(
            "deadline passed with {} of {} topics seen",
            seen.len(),
            topics.len()
        );
    }
    Ok(())
}
