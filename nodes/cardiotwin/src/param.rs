//! `cardiotwin param`: the control side of live parameters. Changes go to a node as
//! ParamChange messages and come back as ParamAck with when they take effect; declarations
//! are read from each node's latched `params-<node>` topic.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use cardiotwin_msgs::{NodeStatus, Params};
use cardiotwin_runtime::bus::Bus;
use cardiotwin_runtime::{NodeOptions, ParamClient, open_transport};

#[derive(Debug, clap::Subcommand)]
pub enum ParamCommand {
    /// Every parameter of every node (or one node): type, value, unit, range, when it applies.
    List(ListArgs),
    /// One parameter of one node: its value (the JSON text), or the whole declaration with
    /// --json.
    Get(GetArgs),
    /// Change one parameter of one node; prints the node's acknowledgement.
    Set(SetArgs),
}

#[derive(Debug, clap::Args)]
pub struct GetArgs {
    /// The node, e.g. solver.
    #[arg(value_name = "NODE")]
    pub target: String,
    /// The parameter, e.g. conductivity_scale.
    #[arg(value_name = "PARAM")]
    pub param: String,
    /// How long to wait for the node's declaration, seconds.
    #[arg(long, default_value_t = 2.5)]
    pub wait_s: f64,
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub bus: NodeOptions,
}

#[derive(Debug, clap::Args)]
pub struct ListArgs {
    /// Only this node.
    #[arg(long)]
    pub node: Option<String>,
    /// How long to listen for nodes, seconds.
    #[arg(long, default_value_t = 2.5)]
    pub wait_s: f64,
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub bus: NodeOptions,
}

#[derive(Debug, clap::Args)]
pub struct SetArgs {
    /// The node, e.g. anatomy.
    #[arg(value_name = "NODE")]
    pub target: String,
    /// The parameter, e.g. subject.
    #[arg(value_name = "PARAM")]
    pub param: String,
    /// The value as JSON (a bare word is taken as a string): 3, 0.5, true, male.
    pub value: String,
    /// How long to wait for the acknowledgement, seconds.
    #[arg(long, default_value_t = 5.0)]
    pub timeout_s: f64,
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub bus: NodeOptions,
}

fn join(opts: &NodeOptions) -> anyhow::Result<Bus> {
    let name = format!("control-{}", std::process::id());
    let transport = open_transport(opts, &name)
        .with_context(|| format!("joining the {} bus", opts.transport))?;
    Ok(Bus::new(transport, &opts.session, &name)?)
}

pub fn run(cmd: ParamCommand) -> anyhow::Result<i32> {
    match cmd {
        ParamCommand::List(a) => list(&a),
        ParamCommand::Get(a) => get(&a),
        ParamCommand::Set(a) => set(&a),
    }
}

/// A node's latest declaration of its parameters (latched), if it answers within `wait_s`.
fn declared(bus: &Bus, node: &str, wait_s: f64) -> anyhow::Result<Option<Params>> {
    let mut sub = bus.subscriber_on::<Params>(&format!("params-{node}"), 4096)?;
    let until = Instant::now() + Duration::from_secs_f64(wait_s.max(1.0));
    while Instant::now() < until {
        if let Some(p) = sub.recv(Duration::from_millis(100))? {
            return Ok(Some(p));
        }
    }
    Ok(None)
}

fn get(a: &GetArgs) -> anyhow::Result<i32> {
    let bus = join(&a.bus)?;
    let Some(params) = declared(&bus, &a.target, a.wait_s)? else {
        eprintln!(
            "cardiotwin: error: no node {:?} of session {:?} on {} declared parameters within {} s",
            a.target, a.bus.session, a.bus.transport, a.wait_s
        );
        return Ok(1);
    };
    let Some(d) = params.params.iter().find(|d| d.name == a.param) else {
        let known: Vec<&str> = params.params.iter().map(|d| d.name.as_str()).collect();
        eprintln!(
            "cardiotwin: error: node {:?} has no parameter {:?} (it has: {})",
            a.target,
            a.param,
            known.join(", ")
        );
        return Ok(1);
    };
    if a.json {
        println!("{}", serde_json::to_string_pretty(d)?);
    } else {
        println!("{}", d.value_json);
    }
    Ok(0)
}

fn list(a: &ListArgs) -> anyhow::Result<i32> {
    let bus = join(&a.bus)?;
    // Nodes announce themselves on the status topic at least every two seconds.
    let mut status = bus.subscriber::<NodeStatus>()?;
    let mut nodes: Vec<String> = a.node.iter().cloned().collect();
    let deadline = Instant::now() + Duration::from_secs_f64(a.wait_s);
    while a.node.is_none() && Instant::now() < deadline {
        if let Some(s) = status.recv(Duration::from_millis(100))?
            && !nodes.contains(&s.node)
        {
            nodes.push(s.node);
        }
    }
    let mut out: BTreeMap<String, Params> = BTreeMap::new();
    for n in &nodes {
        if let Some(p) = declared(&bus, n, a.wait_s)? {
            out.insert(n.clone(), p);
        }
    }
    if out.is_empty() {
        eprintln!(
            "no node of session {:?} on {} declared parameters within {} s",
            a.bus.session, a.bus.transport, a.wait_s
        );
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        for (n, p) in &out {
            println!("{n}:");
            for d in &p.params {
                let range = match (d.min.is_finite(), d.max.is_finite()) {
                    (true, true) => format!(" [{}, {}]", d.min, d.max),
                    (true, false) => format!(" [>= {}]", d.min),
                    (false, true) => format!(" [<= {}]", d.max),
                    _ => String::new(),
                };
                println!(
                    "  {:<18} {:<6} = {} {}{}  ({}) {}",
                    d.name, d.type_, d.value_json, d.unit, range, d.applies_at, d.description
                );
            }
        }
    }
    Ok(0)
}

fn set(a: &SetArgs) -> anyhow::Result<i32> {
    let bus = join(&a.bus)?;
    let value: serde_json::Value = serde_json::from_str(&a.value)
        .unwrap_or_else(|_| serde_json::Value::from(a.value.as_str()));
    let mut client = ParamClient::new(&bus)?;
    let Some(ack) = client.set(
        &a.target,
        &a.param,
        &value,
        Duration::from_secs_f64(a.timeout_s),
    )?
    else {
        bail!(
            "no node {:?} in session {:?} answered within {} s",
            a.target,
            a.bus.session,
            a.timeout_s
        );
    };
    if a.json {
        println!("{}", serde_json::to_string_pretty(&ack)?);
    } else if ack.accepted {
        println!(
            "{}.{} = {}: accepted, applies at {}",
            ack.node, ack.name, value, ack.applies_at
        );
    } else {
        println!("{}.{}: refused: {}", ack.node, ack.name, ack.reason);
    }
    Ok(if ack.accepted { 0 } else { 1 })
}
