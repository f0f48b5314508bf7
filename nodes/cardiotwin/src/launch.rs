//! `demo`, `launch` and `node`: a launch file becomes one OS process per node.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::Context;
use cardiotwin_launcher::{LaunchFile, NodeSpec, Role, RunOptions, Transport, run_session};
use cardiotwin_runtime::{
    NodeContext, NodeError, NodeOptions, NodeProgress, NodeState, ParamSpec, ShutdownFlag,
    open_transport,
};

/// The node kinds this binary runs.
pub const NODE_KINDS: &[&str] = &[
    "anatomy",
    "electrodes",
    "solver",
    "ecg",
    "diagnosis",
    "recorder",
    "control",
    "worker",
    "liveview",
    "ros2",
];

#[derive(Debug, clap::Args)]
pub struct DemoArgs {
    /// Print the session report as JSON on stdout.
    #[arg(long)]
    pub json: bool,
    /// Session id on the bus (default: the launch file's session name).
    #[arg(long)]
    pub session: Option<String>,
    /// Serve the session live to Foxglove: adds a `liveview` node on HOST:PORT (default
    /// 127.0.0.1:8765) and has sweep workers stream their running heart. In Foxglove: Open
    /// connection, Foxglove WebSocket, ws://localhost:8765; import
    /// bags/foxglove-layout.json for the panels.
    #[arg(long, value_name = "HOST:PORT", num_args = 0..=1, default_missing_value = "127.0.0.1:8765")]
    pub live_view: Option<String>,
}

#[derive(Debug, clap::Args)]
pub struct LaunchArgs {
    /// The launch file (TOML): session, transport, nodes and their parameters.
    pub file: PathBuf,
    /// Print the session report as JSON on stdout.
    #[arg(long)]
    pub json: bool,
    /// Session id on the bus (default: the launch file's session name); two sessions with
    /// different ids never see each other's messages.
    #[arg(long)]
    pub session: Option<String>,
    /// Serve the session live to Foxglove: adds a `liveview` node on HOST:PORT (default
    /// 127.0.0.1:8765) and has sweep workers stream their running heart. In Foxglove: Open
    /// connection, Foxglove WebSocket, ws://localhost:8765; import
    /// bags/foxglove-layout.json for the panels.
    #[arg(long, value_name = "HOST:PORT", num_args = 0..=1, default_missing_value = "127.0.0.1:8765")]
    pub live_view: Option<String>,
}

#[derive(Debug, clap::Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct NodeArgs {
    /// `cardiotwin node list`: the nodes on the bus (see `cardiotwin node list --help`).
    #[command(subcommand)]
    pub introspect: Option<crate::introspect::NodeCommand>,
    /// Node kind: anatomy, electrodes, solver, ecg, diagnosis, recorder, control (runs a
    /// sweep), worker (runs the sweep jobs it is given), liveview (serves the session to
    /// Foxglove on ws://127.0.0.1:8765) or ros2 (mirrors it to ROS 2 over DDS and rmw_zenoh).
    #[arg(required = true)]
    pub kind: Option<String>,
    #[command(flatten)]
    pub opts: NodeOptions,
}

pub fn demo(args: &DemoArgs) -> anyhow::Result<i32> {
    let path = Path::new("launch_configs/demo.toml");
    anyhow::ensure!(
        path.exists(),
        "{}: not found; run the demo from the repository root (it also reads launch_configs/demo-sweep.toml and writes bags/)",
        path.display()
    );
    let mut launch = LaunchFile::load(path, NODE_KINDS)?;
    if let Some(at) = &args.live_view {
        add_live_view(&mut launch, at)?;
    }
    let code = supervise(&launch, args.json, args.session.as_deref())?;
    if !args.json {
        print_sweep_summaries(&launch);
    }
    Ok(code)
}

/// After a session with control nodes: each sweep's results, a line per job, on stdout.
fn print_sweep_summaries(launch: &LaunchFile) {
    for node in launch.nodes.iter().filter(|n| n.kind == "control") {
        let Some(file) = node.params.get("sweep").and_then(|v| v.as_str()) else {
            continue;
        };
        let Ok(spec) = cardiotwin_node_control::SweepSpec::load(Path::new(file)) else {
            continue;
        };
        let Ok(store) = cardiotwin_node_control::ResultStore::open(spec.output_dir()) else {
            continue;
        };
        let ids: std::collections::BTreeSet<String> =
            spec.jobs().into_iter().map(|j| j.id).collect();
        let mut results: Vec<_> = store
            .finished()
            .unwrap_or_default()
            .into_values()
            .filter(|r| ids.contains(&r.job_id))
            .collect();
        results.sort_by_key(|r| r.index);
        println!("sweep {} ({}):", spec.name, spec.output_dir().display());
        for line in cardiotwin_node_control::summary_lines(&results) {
            println!("  {line}");
        }
    }
}

pub fn launch(args: &LaunchArgs) -> anyhow::Result<i32> {
    let mut launch = LaunchFile::load(&args.file, NODE_KINDS)?;
    if let Some(at) = &args.live_view {
        add_live_view(&mut launch, at)?;
    }
    let code = supervise(&launch, args.json, args.session.as_deref())?;
    if !args.json {
        print_sweep_summaries(&launch);
    }
    Ok(code)
}

/// How often a sweep worker sends its running heart when the session has a live view.
const WORKER_LIVE_VIEW_HZ: f64 = 10.0;

/// `--live-view HOST:PORT`: a `liveview` node serving the session, and sweep workers that
/// stream their running heart to it (unless the launch file sets `live_view_hz` itself).
pub fn add_live_view(launch: &mut LaunchFile, at: &str) -> anyhow::Result<()> {
    let (host, port) = at
        .rsplit_once(':')
        .with_context(|| format!("--live-view {at:?}: expected HOST:PORT, e.g. 127.0.0.1:8765"))?;
    let port: u16 = port.parse().with_context(|| {
        format!("--live-view {at:?}: the port must be a number from 0 to 65535")
    })?;
    anyhow::ensure!(
        !host.is_empty(),
        "--live-view {at:?}: expected HOST:PORT, e.g. 127.0.0.1:8765"
    );
    anyhow::ensure!(
        launch.nodes.iter().all(|n| n.name != "liveview"),
        "--live-view: the launch file already has a node named liveview"
    );
    for n in launch.nodes.iter_mut().filter(|n| n.kind == "worker") {
        n.params
            .entry("live_view_hz")
            .or_insert(toml::Value::Float(WORKER_LIVE_VIEW_HZ));
    }
    let mut params = toml::Table::new();
    params.insert("address".into(), toml::Value::String(host.to_string()));
    params.insert("port".into(), toml::Value::Integer(i64::from(port)));
    launch.nodes.push(NodeSpec {
        name: "liveview".into(),
        kind: "liveview".into(),
        role: Role::Service,
        zenoh_listen: None,
        zenoh_connect: None,
        params,
    });
    Ok(())
}

fn supervise(launch: &LaunchFile, json: bool, session: Option<&str>) -> anyhow::Result<i32> {
    let exe = std::env::current_exe().context("locating the cardiotwin binary")?;
    let session = session.unwrap_or(&launch.session.name).to_string();
    cardiotwin_runtime::bus::check_name(&session).context("--session")?;
    let command_for = |node: &NodeSpec| node_command(&exe, launch, node, &session);
    let report = run_session(launch, &command_for, &RunOptions::default())?;
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        eprintln!("{report}");
    }
    Ok(report.exit_code())
}

/// The command that runs one node of a launch: `cardiotwin node <kind> --name ... --session
/// ... --transport ...` with its Zenoh endpoints and parameters.
pub(crate) fn node_command(
    exe: &Path,
    launch: &LaunchFile,
    node: &NodeSpec,
    session: &str,
) -> Command {
    let mut cmd = Command::new(exe);
    let transport = match launch.session.transport {
        Transport::Iceoryx2 => "iceoryx2",
        Transport::Zenoh => "zenoh",
    };
    cmd.args([
        "node",
        &node.kind,
        "--name",
        &node.name,
        "--session",
        session,
        "--transport",
        transport,
    ]);
    if let Some(z) = &launch.zenoh {
        let mode = serde_json::to_value(z.mode)
            .ok()
            .and_then(|v| v.as_str().map(String::from))
            .unwrap_or_else(|| "peer".into());
        cmd.args(["--zenoh-mode", &mode]);
        for l in launch.zenoh_listen_for(node) {
            cmd.args(["--zenoh-listen", l]);
        }
        for c in launch.zenoh_connect_for(node) {
            cmd.args(["--zenoh-connect", c]);
        }
        if let Some(f) = launch.zenoh_config_path() {
            cmd.arg("--zenoh-config").arg(f);
        }
    }
    let params = serde_json::to_string(&node.params).unwrap_or_else(|_| "{}".into());
    cmd.args(["--params-json", &params]);
    cmd
}

fn specs(kind: &str) -> Option<Vec<ParamSpec>> {
    Some(match kind {
        "anatomy" => cardiotwin_node_anatomy::param_specs(),
        "electrodes" => cardiotwin_node_electrodes::param_specs(),
        "solver" => cardiotwin_node_solver::param_specs(),
        "ecg" => cardiotwin_node_ecg::param_specs(),
        "diagnosis" => cardiotwin_node_diagnosis::param_specs(),
        "recorder" => cardiotwin_node_recorder::param_specs(),
        "control" => cardiotwin_node_control::control_param_specs(),
        "worker" => cardiotwin_node_control::worker_param_specs(),
        "liveview" => cardiotwin_node_liveview::param_specs(),
        "ros2" => cardiotwin_node_ros2::param_specs(),
        _ => return None,
    })
}

/// Runs one node to completion in this process.
pub fn run_node(kind: &str, opts: &NodeOptions, shutdown: ShutdownFlag) -> anyhow::Result<()> {
    let specs = specs(kind).with_context(|| {
        format!(
            "unknown node kind {kind:?}: expected one of {}",
            NODE_KINDS.join(", ")
        )
    })?;
    let name = opts.name.clone().unwrap_or_else(|| kind.to_string());
    let transport = open_transport(opts, &name)
        .with_context(|| format!("node {name}: joining the {} bus", opts.transport))?;
    let mut ctx = NodeContext::new(transport, opts, kind, specs, shutdown)
        .with_context(|| format!("node {name}: starting"))?;
    let result: Result<(), NodeError> = match kind {
        "anatomy" => cardiotwin_node_anatomy::run(&mut ctx),
        "electrodes" => cardiotwin_node_electrodes::run(&mut ctx),
        "solver" => cardiotwin_node_solver::run(&mut ctx),
        "ecg" => cardiotwin_node_ecg::run(&mut ctx),
        "recorder" => cardiotwin_node_recorder::run(&mut ctx),
        "control" => cardiotwin_node_control::run_control(&mut ctx),
        "worker" => cardiotwin_node_control::run_worker(&mut ctx),
        "liveview" => cardiotwin_node_liveview::run(&mut ctx),
        "ros2" => cardiotwin_node_ros2::run(&mut ctx),
        _ => cardiotwin_node_diagnosis::run(&mut ctx),
    };
    if let Err(e) = &result {
        let _ = ctx.report(
            NodeState::Failed,
            NodeProgress {
                message: e.to_string(),
                ..NodeProgress::default()
            },
        );
    }
    result.with_context(|| format!("node {name}"))
}

pub fn node(args: &NodeArgs) -> anyhow::Result<i32> {
    if let Some(cmd) = &args.introspect {
        return crate::introspect::node_command(cmd);
    }
    let kind = args.kind.as_deref().context("a node kind is required")?;
    let shutdown = ShutdownFlag::from_signals().context("installing signal handlers")?;
    run_node(kind, &args.opts, shutdown)?;
    Ok(0)
}
