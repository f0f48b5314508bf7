//! The `cardiotwin` command line. `main.rs` only calls [`main_with_args`]; every subcommand
//! is a function here that tests can call.

mod bag;
mod bench_bus;
mod bench_solver;
mod bench_subject;
mod blindspot;
mod commands;
mod delineate;
mod ecg_bag;
mod introspect;
mod launch;
mod param;
mod soak;
mod study;
mod sweep;

use clap::{Parser, Subcommand};

pub use launch::{NODE_KINDS, run_node};

/// The bar long work shows on the terminal: a fraction done, elapsed time and what it is at.
pub(crate) fn percent_bar() -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(1000);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} {percent:>3}% {elapsed} {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar
}

/// cardiotwin: a cardiac digital twin that shows how a heart's anatomy changes its ECG and
/// its diagnosis. Nodes (anatomy, electrodes, solver, ecg, diagnosis) run as separate
/// processes over iceoryx2 (zero-copy shared memory, one host) or Zenoh (between hosts).
#[derive(Debug, Parser)]
#[command(name = "cardiotwin", version, about, long_about = None, propagate_version = true)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the demo: launch_configs/demo.toml, the study at demo scale (two hearts, healthy
    /// and ischemic, 43 electrode placements) on iceoryx2; run it from the repository root.
    Demo(launch::DemoArgs),
    /// Start every node of a launch file as its own process and supervise the session.
    Launch(launch::LaunchArgs),
    /// Run one node in this process (the launcher starts nodes this way), or `node list`: the
    /// nodes on the bus with their state.
    Node(launch::NodeArgs),
    /// Look at topics: `topic list`, `topic echo <topic>`, `topic hz <topic>`.
    #[command(subcommand)]
    Topic(introspect::TopicCommand),
    /// Benchmarks that print figures (they measure; they assert nothing).
    #[command(subcommand)]
    Bench(commands::BenchCommand),
    /// Pace one cell model and print its last-beat biomarkers.
    Cell(commands::CellArgs),
    /// Recompute twelve-lead ECGs offline from a recorded session's VmFrames, for other
    /// electrode sets (`ecg --bag FILE --grid study|baseline|custom`).
    Ecg(ecg_bag::EcgArgs),
    /// Delineate an ECG: a recorded one (WFDB or CSV, any leads: every beat, P, QRS, T, a
    /// median beat) or one simulated beat (--signal simulated); diagnose ST elevation with
    /// --sex and --age.
    Delineate(delineate::DelineateArgs),
    /// Inspect, repair and replay recorded session bags (MCAP): `bag info`, `bag repair`,
    /// `bag replay`.
    #[command(subcommand)]
    Bag(bag::BagCommand),
    /// Build or import a heart, print what it is, and export it to VTK for ParaView.
    Anatomy(commands::AnatomyArgs),
    /// Read and change the parameters of running nodes.
    #[command(subcommand)]
    Param(param::ParamCommand),
    /// Run a sweep (subjects x scenarios x parameters) over local and remote workers,
    /// resumably; `--slurm` writes a job array, `sweep collect` merges results.
    Sweep(sweep::SweepArgs),
    /// Loop the streaming pipeline for minutes or hours with live parameter changes, sample
    /// every node's memory and open files, and check that nothing grows and no iceoryx2
    /// resource is left behind (exit 1 when something does).
    Soak(soak::SoakArgs),
    /// Map where on the chest an infarct's ECG signs can be seen: one simulation, a grid of
    /// virtual electrodes (unipolar, against the Wilson terminal), ST, QRS and Tpeak-Tend at
    /// each; pictures (SVG), tables, a Foxglove point cloud and the distance of each standard
    /// electrode and each study placement from the elevated region.
    Blindspot(blindspot::BlindspotArgs),
    /// Reproduce the paper's study: run a study file's sweep (resumable, local or remote
    /// workers), then its analysis (biomarkers by sex, QRS prolongation, diagnosis changes
    /// with heart position, regressions on anatomy with each factor's share of the sex
    /// difference, anatomy-aware ST thresholds) and a self-contained HTML report with CSV
    /// tables. `--set node.param=value` changes one assumption.
    Study(study::StudyArgs),
}

/// Parses `args` and runs the command; returns the process exit status.
pub fn main_with_args<I, T>(args: I) -> i32
where
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    let cli = match Cli::try_parse_from(args) {
        Ok(c) => c,
        Err(e) => {
            let _ = e.print();
            return if e.use_stderr() { 2 } else { 0 };
        }
    };
    init_logs();
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("cardiotwin: error: {e:#}");
            1
        }
    }
}

fn init_logs() {
    // RustDDS logs its routine discovery chatter (and its own shutdown) at warn and error;
    // the ros2 node reports what fails through its own errors and status.
    let filter = tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| {
        tracing_subscriber::EnvFilter::new(
            "info,zenoh=warn,zenoh_transport=warn,ros2_client=warn,rustdds=off",
        )
    });
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_target(false)
        .try_init();
}

/// Runs a parsed command.
pub fn run(cli: Cli) -> anyhow::Result<i32> {
    match cli.command {
        Command::Demo(a) => launch::demo(&a),
        Command::Launch(a) => launch::launch(&a),
        Command::Node(a) => launch::node(&a),
        Command::Topic(t) => introspect::topic_command(&t),
        Command::Bench(b) => commands::bench(b),
        Command::Cell(a) => commands::cell(&a),
        Command::Ecg(a) => ecg_bag::run(&a),
        Command::Delineate(a) => delineate::run(&a),
        Command::Bag(b) => bag::run(b),
        Command::Anatomy(a) => commands::anatomy(&a),
        Command::Param(c) => param::run(c),
        Command::Sweep(a) => sweep::run(&a),
        Command::Blindspot(a) => blindspot::run(&a),
        Command::Study(a) => study::run(&a),
        Command::Soak(a) => soak::run(&a),
    }
}
