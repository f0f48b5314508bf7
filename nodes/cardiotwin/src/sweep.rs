//! `cardiotwin sweep`: run a sweep file with local and remote workers, one job of it (a Slurm
//! array task), write its Slurm script, or merge the results.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::Context;
use cardiotwin_node_control::{
    CONTROL_KIND, ResultStore, SweepEvent, SweepOutcome, SweepSpec, control_param_specs, run_job,
    slurm, summary_lines,
};
use cardiotwin_runtime::{NodeContext, NodeOptions, ShutdownFlag, TransportKind, open_transport};

#[derive(Debug, clap::Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct SweepArgs {
    #[command(subcommand)]
    pub collect: Option<SweepCommand>,
    /// The sweep file (TOML): subjects, scenarios, each node's parameters, and `[vary]`.
    /// One simulation per subject, scenario and combination of varied values serves every
    /// electrode set. Results go to the file's `output` folder; finished jobs are kept, so
    /// running the same file again resumes.
    #[arg(required = true)]
    pub file: Option<PathBuf>,
    /// Sweep workers to start on this host (each `cardiotwin node worker`); 0 waits for
    /// remote ones only (`cardiotwin node worker --session S --transport zenoh
    /// --zenoh-connect ...` on other hosts). Default: as many as fit this machine's cores
    /// at the file's `[solver] threads` each (threads = 0, all cores: one).
    #[arg(long)]
    pub workers: Option<usize>,
    /// Run only job I (0-based) in this process and store its result: what each Slurm array
    /// task does.
    #[arg(long, value_name = "I")]
    pub job: Option<usize>,
    /// Write a Slurm job-array script (`<output>/sweep.sbatch`, one task per job) and exit.
    #[arg(long)]
    pub slurm: bool,
    /// CPUs per Slurm task (match the solver's `threads`).
    #[arg(long, default_value_t = 1)]
    pub slurm_cpus: usize,
    /// With --slurm: submit the array with sbatch, follow it to the end with a progress bar,
    /// then merge the results (a task that failed is named with its log).
    #[arg(long, requires = "slurm")]
    pub submit: bool,
    /// Record the sweep's session (jobs, results, ECGs, diagnoses, status) to this MCAP bag.
    #[arg(long, value_name = "FILE")]
    pub bag: Option<PathBuf>,
    /// Forget the results of an earlier run of this sweep and run every job again.
    #[arg(long)]
    pub fresh: bool,
    /// A worker silent this long is gone and its job goes to another (seconds).
    #[arg(long, default_value_t = 10.0)]
    pub worker_timeout_s: f64,
    /// Print the outcome as JSON on stdout.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub opts: NodeOptions,
}

#[derive(Debug, clap::Subcommand)]
pub enum SweepCommand {
    /// Merge the job results of a sweep folder into results.csv and results.jsonl (after a
    /// Slurm array, or any time).
    Collect {
        /// The sweep's output folder.
        dir: PathBuf,
        /// Print the summary as JSON on stdout.
        #[arg(long)]
        json: bool,
    },
}

pub fn run(a: &SweepArgs) -> anyhow::Result<i32> {
    if let Some(SweepCommand::Collect { dir, json }) = &a.collect {
        return collect(dir, *json);
    }
    let file = a.file.as_deref().context("a sweep file is required")?;
    let spec = SweepSpec::load(file)?;
    if a.slurm {
        let script = write_slurm(&spec, file, a.slurm_cpus)?;
        if !a.submit {
            println!(
                "{}: {} array tasks; submit with `sbatch {}` (or `cardiotwin sweep {} --slurm --submit`), then `cardiotwin sweep collect {}`",
                script.display(),
                spec.jobs().len(),
                script.display(),
                file.display(),
                spec.output_dir().display()
            );
            return Ok(0);
        }
        return submit_and_follow(&spec, &script, a.json);
    }
    if let Some(i) = a.job {
        return one_job(&spec, i, a.json);
    }
    run_with_workers(&spec, a)
}

fn collect(dir: &Path, json: bool) -> anyhow::Result<i32> {
    anyhow::ensure!(
        dir.join("jobs").is_dir(),
        "{}: not a sweep output folder (no jobs/ inside)",
        dir.display()
    );
    let store = ResultStore::open(dir)?;
    let tables = store.write_tables()?;
    let mut results: Vec<_> = store.finished()?.into_values().collect();
    results.sort_by_key(|r| r.index);
    let summary = summary_lines(&results);
    if json {
        println!(
            "{}",
            serde_json::to_string_pretty(
                &serde_json::json!({"tables": tables, "summary": summary})
            )?
        );
    } else {
        for l in &summary {
            println!("{l}");
        }
        println!(
            "{} jobs: {} ({} rows), {} ({} rows)",
            tables.jobs,
            tables.csv.display(),
            tables.lead_rows,
            tables.jsonl.display(),
            tables.set_rows
        );
    }
    Ok(0)
}

/// Writes `<output>/sweep.sbatch` (and the folder its tasks log to); the script's path.
fn write_slurm(spec: &SweepSpec, file: &Path, cpus: usize) -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe().context("locating the cardiotwin binary")?;
    let cwd = std::env::current_dir().context("the working directory")?;
    let abs_file = std::fs::canonicalize(file).with_context(|| file.display().to_string())?;
    let script = slurm::job_array_script(spec, &exe, &abs_file, &cwd, cpus.max(1))?;
    let logs = slurm::log_dir(spec, &cwd);
    std::fs::create_dir_all(&logs).with_context(|| logs.display().to_string())?;
    let path = spec.output_dir().join("sweep.sbatch");
    std::fs::write(&path, script).with_context(|| path.display().to_string())?;
    Ok(path)
}

/// `sweep --slurm --submit`: sbatch, then the array followed through the result files as
/// they appear and squeue until no task is left, then the merge.
fn submit_and_follow(spec: &SweepSpec, script: &Path, json: bool) -> anyhow::Result<i32> {
    let n = spec.jobs().len();
    let dir = spec.output_dir();
    let store = ResultStore::open(dir)?;
    let id = slurm::submit(script)?;
    eprintln!("submitted array {id}: {n} tasks ({})", script.display());
    let bar = indicatif::ProgressBar::new(n as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} jobs, {elapsed} {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    loop {
        let done = store.finished()?.len();
        bar.set_position(done as u64);
        let left = slurm::unfinished_tasks(&id)?;
        bar.set_message(format!("{left} tasks queued or running"));
        if left == 0 {
            break;
        }
        std::thread::sleep(Duration::from_secs(2));
    }
    bar.finish_and_clear();
    let finished = store.finished()?;
    let missing: Vec<String> = spec
        .jobs()
        .iter()
        .filter(|j| !finished.contains_key(&j.id))
        .map(|j| format!("{} ({})", j.index, j.id))
        .collect();
    if !missing.is_empty() {
        anyhow::bail!(
            "array {id} ended without the results of job(s) {}: see {}/{id}_<job>.log; resubmitting runs only what is missing",
            missing.join(", "),
            dir.join("slurm").display()
        );
    }
    collect(dir, json)
}

fn one_job(spec: &SweepSpec, i: usize, json: bool) -> anyhow::Result<i32> {
    let jobs = spec.jobs();
    let job = jobs.get(i).with_context(|| {
        format!(
            "--job {i}: the sweep has {} jobs (0 to {})",
            jobs.len(),
            jobs.len().saturating_sub(1)
        )
    })?;
    let store = ResultStore::open(spec.output_dir())?;
    if store.finished()?.contains_key(&job.id) {
        eprintln!("job {} ({}) is done already", i, job.id);
        return Ok(0);
    }
    let cancel = Arc::new(AtomicBool::new(false));
    let shutdown = ShutdownFlag::from_signals().context("installing signal handlers")?;
    let watcher = {
        let cancel = cancel.clone();
        std::thread::spawn(move || {
            while !cancel.load(Ordering::Relaxed) {
                if shutdown.is_raised() {
                    cancel.store(true, Ordering::Relaxed);
                }
                std::thread::sleep(Duration::from_millis(100));
            }
        })
    };
    let worker = format!("job-{i}");
    let outcome = run_job(job, &worker, &cancel, &|_, _| {}, &mut ());
    cancel.store(true, Ordering::Relaxed);
    let _ = watcher.join();
    let (result, _) = outcome?;
    store.save(&result)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&result)?);
    } else {
        for l in summary_lines(std::slice::from_ref(&result)) {
            println!("{l}");
        }
    }
    Ok(0)
}

/// Local workers: `cardiotwin node worker` processes on the controller's session and
/// transport, their output appended to `log`. Each is on its own: one that dies does not stop
/// the others (the sweep re-queues its job).
fn spawn_workers(
    opts: &NodeOptions,
    workers: usize,
    bag: Option<&Path>,
    log: &Path,
) -> anyhow::Result<Vec<std::process::Child>> {
    let transport = match opts.transport {
        TransportKind::Iceoryx2 => "iceoryx2",
        TransportKind::Zenoh => "zenoh",
        TransportKind::Inproc => {
            anyhow::bail!("--transport inproc: workers are processes; use iceoryx2 or zenoh")
        }
    };
    if opts.transport == TransportKind::Zenoh {
        anyhow::ensure!(
            !opts.zenoh_args.listen.is_empty(),
            "--transport zenoh with local workers: give --zenoh-listen ENDPOINT for them to connect to"
        );
    }
    let exe = std::env::current_exe().context("locating the cardiotwin binary")?;
    let mut children = Vec::new();
    let mut nodes: Vec<(String, &str, Vec<String>)> = (1..=workers)
        .map(|i| (format!("worker-{i}"), "worker", vec![]))
        .collect();
    if let Some(bag) = bag {
        nodes.push((
            "recorder".into(),
            "recorder",
            vec!["--param".into(), format!("bag={}", bag.display())],
        ));
    }
    for (name, kind, params) in &nodes {
        let out = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(log)
            .with_context(|| log.display().to_string())?;
        let err = out.try_clone().with_context(|| log.display().to_string())?;
        let mut cmd = std::process::Command::new(&exe);
        cmd.args(["node", kind, "--name", name])
            .args(params)
            .args(["--session", &opts.session, "--transport", transport])
            .stdin(std::process::Stdio::null())
            .stdout(out)
            .stderr(err);
        if opts.transport == TransportKind::Zenoh {
            cmd.args(["--zenoh-mode", "peer"]);
            for e in &opts.zenoh_args.listen {
                cmd.args(["--zenoh-connect", e]);
            }
        }
        children.push(
            cardiotwin_launcher::spawn_tied(&mut cmd)
                .with_context(|| format!("starting {name}"))?,
        );
    }
    Ok(children)
}

/// Stops the local workers: SIGTERM, then SIGKILL after five seconds.
fn stop_workers(children: &mut [std::process::Child]) {
    for c in children.iter() {
        let _ = cardiotwin_launcher::terminate_tied(c);
    }
    let deadline = std::time::Instant::now() + Duration::from_secs(5);
    for c in children.iter_mut() {
        while matches!(c.try_wait(), Ok(None)) && std::time::Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(50));
        }
        if matches!(c.try_wait(), Ok(None)) {
            let _ = c.kill();
        }
        let _ = c.wait();
    }
}

fn run_with_workers(spec: &SweepSpec, a: &SweepArgs) -> anyhow::Result<i32> {
    let Some(outcome) = sweep_with_workers(spec, a)? else {
        return Ok(130);
    };
    if a.json {
        println!("{}", serde_json::to_string_pretty(&outcome)?);
    } else {
        print_outcome(&outcome);
    }
    Ok(exit_code(&outcome))
}

/// The exit status of a sweep: 130 interrupted, 1 with failed jobs, else 0.
pub(crate) fn exit_code(outcome: &SweepOutcome) -> i32 {
    if outcome.interrupted {
        130
    } else if outcome.failed.is_empty() {
        0
    } else {
        1
    }
}

/// The summary lines, where the tables went, and the failures.
pub(crate) fn print_outcome(outcome: &SweepOutcome) {
    for l in &outcome.summary {
        println!("{l}");
    }
    if let Some(t) = &outcome.tables {
        println!(
            "{} of {} jobs stored ({} now, {} resumed, {} re-queued, {} duplicates dropped) in {:.1} s: {} and {}",
            t.jobs,
            outcome.jobs,
            outcome.done_now,
            outcome.already_done,
            outcome.requeued,
            outcome.duplicates_dropped,
            outcome.wall_s,
            t.csv.display(),
            t.jsonl.display()
        );
    }
    for (job, e) in &outcome.failed {
        println!("failed: {job}: {e}");
    }
}

/// Local workers that keep this machine's cores busy without oversubscribing them: cores over
/// each job's solver threads (0 threads, all cores: one worker).
pub(crate) fn workers_that_fit(spec: &SweepSpec) -> usize {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let threads = spec
        .base
        .get("solver")
        .and_then(|s| s.get("threads"))
        .and_then(serde_json::Value::as_u64)
        .unwrap_or(0) as usize;
    cores.checked_div(threads).map_or(1, |n| n.max(1))
}

/// Runs `spec` on the control node with `a.workers` local workers (and any remote ones) and
/// a progress bar; `None` when interrupted before the sweep started.
pub(crate) fn sweep_with_workers(
    spec: &SweepSpec,
    a: &SweepArgs,
) -> anyhow::Result<Option<SweepOutcome>> {
    let mut opts = a.opts.clone();
    if opts.session == "local" {
        // Its own session, so two sweeps on one host never trade work.
        opts.session = format!("sweep-{}", spec.name);
    }
    let name = opts
        .name
        .clone()
        .unwrap_or_else(|| CONTROL_KIND.to_string());
    let shutdown = ShutdownFlag::from_signals().context("installing signal handlers")?;
    let transport = open_transport(&opts, &name)
        .with_context(|| format!("joining the {} bus", opts.transport))?;
    let mut ctx = NodeContext::new(
        transport,
        &opts,
        CONTROL_KIND,
        control_param_specs(),
        shutdown.clone(),
    )
    .context("starting the control node")?;
    let store_dir = spec.output_dir().to_path_buf();
    std::fs::create_dir_all(&store_dir).with_context(|| store_dir.display().to_string())?;
    if a.fresh {
        ResultStore::open(&store_dir)?.clear()?;
    }
    let mut children = spawn_workers(
        &opts,
        a.workers.unwrap_or_else(|| workers_that_fit(spec)),
        a.bag.as_deref(),
        &store_dir.join("workers.log"),
    )?;
    if a.bag.is_some()
        && !ctx.wait_for_nodes(
            &["recorder".to_string()],
            cardiotwin_runtime::NodeState::Running,
        )?
    {
        stop_workers(&mut children);
        return Ok(None);
    }
    let bar = indicatif::ProgressBar::new(0);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} jobs, ETA {eta}  {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    let mut in_flight: std::collections::BTreeMap<String, f64> = Default::default();
    let mut done = 0u64;
    let mut events = |e: SweepEvent<'_>| {
        match &e {
            SweepEvent::Started {
                total,
                already_done,
            } => {
                bar.set_length(*total as u64 * 100);
                done = *already_done as u64;
                bar.set_position(done * 100);
                bar.println(format!(
                    "sweep {}: {total} jobs, {already_done} done already; session {}",
                    spec.name, opts.session
                ));
            }
            SweepEvent::JobProgress { worker, fraction } => {
                in_flight.insert(worker.to_string(), *fraction);
            }
            SweepEvent::JobDone { result, new } => {
                in_flight.remove(&result.worker);
                if *new {
                    done += 1;
                    bar.println(summary_lines(std::slice::from_ref(result)).join(""));
                }
            }
            SweepEvent::JobFailed { job, worker, error } => {
                in_flight.remove(*worker);
                done += 1;
                bar.println(format!("job {job} failed on {worker}: {error}"));
            }
            SweepEvent::WorkerLost { worker, requeued } => {
                in_flight.remove(*worker);
                bar.println(format!(
                    "worker {worker} went silent; re-queued {requeued:?}"
                ));
            }
            SweepEvent::WorkerJoined(w) => bar.println(format!("worker {w} joined")),
            SweepEvent::JobStarted { .. } => {}
        }
        let partial: f64 = in_flight.values().sum();
        bar.set_position(done * 100 + (partial * 100.0) as u64);
        bar.set_message(format!("{} running", in_flight.len()));
    };
    let outcome = cardiotwin_node_control::run_sweep(
        &mut ctx,
        spec,
        Duration::from_secs_f64(a.worker_timeout_s),
        Duration::from_secs(120),
        &mut events,
    );
    bar.finish_and_clear();
    stop_workers(&mut children);
    Ok(Some(outcome?))
}
