//! Sweeps: the control node hands out simulations (subject x scenario x parameters) to
//! whichever sweep worker is free, on one host over iceoryx2 or across hosts over Zenoh,
//! re-queues the work of a worker that goes silent, and collects one result per job into a
//! table. A worker runs a whole job itself (anatomy, solver, lead fields for every electrode
//! set, delineation, diagnosis), so only results cross the network, never Vm fields.
//!
//! On the bus both directions are [`SweepCommand`]s: `job` (control to one worker, the
//! [`Assignment`] as JSON) and `result` (worker to control, a [`JobReport`]). Workers announce
//! themselves and their current job in their NodeStatus.

pub mod compare;
pub mod slurm;
pub mod spec;
pub mod store;

use std::collections::{BTreeMap, VecDeque};
use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use cardiotwin_msgs::params::NodeParams;
use cardiotwin_msgs::{
    ActivationMap, Anatomy, Diagnosis, EcgBlock, ElectrodeSets, NodeStatus, SweepCommand, VmFrame,
};
use cardiotwin_pipeline::heart::{Heart, anatomy_msg};
use cardiotwin_pipeline::job::{JobError, JobMessages, JobWatch, ProgressFn};
use cardiotwin_runtime::{
    BusError, NodeContext, NodeError, NodeProgress, NodeState, ParamSpec, Publisher,
};
use serde::{Deserialize, Serialize};

pub use cardiotwin_pipeline::{Job, JobResult, Scenario};
pub use spec::SweepSpec;
pub use store::{ResultStore, TableSummary};

pub const CONTROL_KIND: &str = "control";
pub const WORKER_KIND: &str = "worker";

/// Why a sweep could not go on.
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    #[error("{}: cannot read sweep file: {source}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: {message}", file.display())]
    Spec { file: PathBuf, message: String },
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(transparent)]
    Job(#[from] JobError),
    #[error("slurm: {message}")]
    Slurm { message: String },
    #[error(
        "no sweep worker joined session {session:?} in {waited_s} s: start workers with `cardiotwin node worker --session {session}` (or `cardiotwin sweep --workers N`)"
    )]
    NoWorkers { session: String, waited_s: f64 },
    #[error(transparent)]
    Bus(#[from] BusError),
}

impl From<SweepError> for NodeError {
    fn from(e: SweepError) -> Self {
        match e {
            SweepError::Bus(b) => NodeError::Bus(b),
            other => NodeError::Compute(other.to_string()),
        }
    }
}

/// A job handed to one worker.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Assignment {
    pub worker: String,
    pub job: Job,
}

/// A worker's answer for one job.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct JobReport {
    pub worker: String,
    pub job_id: String,
    pub result: Option<JobResult>,
    pub error: Option<String>,
}

cardiotwin_msgs::node_params! {
    /// The control node's parameters.
    pub struct ControlParams for "control" {
        /// the sweep file (TOML, see launch_configs/demo-sweep.toml)
        sweep: String = "", Restart;
        /// keep the results of an earlier run of the same sweep and run only what is missing;
        /// false starts afresh
        resume: bool = true, Restart;
        /// a worker silent this long is gone: its job goes to another worker
        worker_timeout_s: f64 = 10.0, Restart, unit "s", min 1.0, max 3600.0;
        /// give up when no worker has joined after this long
        startup_timeout_s: f64 = 120.0, Restart, unit "s", min 1.0, max 86400.0;
        /// comma-separated nodes that must be running before the first job goes out (a
        /// recorder, so the bag holds every job)
        wait_for: String = "", Restart;
    }
}

cardiotwin_msgs::node_params! {
    /// A sweep worker's parameters.
    pub struct WorkerParams for "worker" {
        /// also publish each job's EcgBlocks and Diagnoses (for a recorder)
        publish_results: bool = true, NextStep;
        /// stream the running job's heart for a live view: its anatomy, electrodes, activation
        /// map and at most this many Vm frames a second (0: off)
        live_view_hz: f64 = 0.0, NextStep, unit "Hz", min 0.0, max 60.0;
        /// stream the running job's heart for a recorder: its anatomy, electrodes, activation
        /// map and a Vm frame every this many simulated ms, whatever the machine's speed (0:
        /// off; with live_view_hz, a frame due by either goes out)
        vm_stride_ms: f64 = 0.0, NextStep, unit "ms", min 0.0, max 10000.0;
    }
}

/// Runs a job here ([`cardiotwin_pipeline::run_job`]), its result naming this host.
pub fn run_job(
    job: &Job,
    worker: &str,
    cancel: &AtomicBool,
    progress: &ProgressFn<'_>,
    watch: &mut dyn JobWatch,
) -> Result<(JobResult, JobMessages), SweepError> {
    let (mut result, messages) =
        cardiotwin_pipeline::run_job(job, worker, cancel, progress, watch)?;
    result.host = cardiotwin_runtime::hostname();
    Ok((result, messages))
}

pub fn control_param_specs() -> Vec<ParamSpec> {
    ControlParams::specs()
}

pub fn worker_param_specs() -> Vec<ParamSpec> {
    WorkerParams::specs()
}

/// A worker's [`JobWatch`]: publishes the running job's heart on the session's anatomy,
/// electrodes, vm and activation topics, so a live view follows it and a recorder keeps every
/// job's heart (a bag's job windows tag each message with its job). A publisher that cannot
/// open (iceoryx2 allows two publishers of a large topic) turns streaming off with a warning;
/// the job itself never fails for it.
struct LiveStream {
    /// Wall-clock interval between frames (a live view), if any.
    interval: Option<Duration>,
    last_frame: Option<Instant>,
    /// Simulated-time stride between frames (a recorder), ms, if any.
    stride_ms: Option<f64>,
    next_frame_ms: f64,
    anatomy: Publisher<Anatomy>,
    electrodes: Publisher<ElectrodeSets>,
    vm: Publisher<VmFrame>,
    activation: Publisher<ActivationMap>,
    off: bool,
}

impl LiveStream {
    /// The publishers for one job (`hz` and `stride_ms` as the worker's `live_view_hz` and
    /// `vm_stride_ms`: 0 is off), or `None`, with a warning when they cannot open, and
    /// silently when both are off.
    fn open(bus: &cardiotwin_runtime::Bus, hz: f64, stride_ms: f64) -> Option<Self> {
        if hz <= 0.0 && stride_ms <= 0.0 {
            return None;
        }
        let open = || -> Result<Self, BusError> {
            Ok(Self {
                interval: (hz > 0.0).then(|| Duration::from_secs_f64(1.0 / hz)),
                last_frame: None,
                stride_ms: (stride_ms > 0.0).then_some(stride_ms),
                next_frame_ms: 0.0,
                anatomy: bus.publisher()?,
                electrodes: bus.publisher()?,
                vm: bus.publisher()?,
                activation: bus.publisher()?,
                off: false,
            })
        };
        open()
            .inspect_err(|e| tracing::warn!("live view streaming off for this job: {e}"))
            .ok()
    }

    fn stop(&mut self, e: &BusError) {
        tracing::warn!("live view streaming off for this job: {e}");
        self.off = true;
    }
}

impl JobWatch for LiveStream {
    fn anatomy(&mut self, heart: &Heart, sets: &ElectrodeSets) {
        if self.off {
            return;
        }
        let r = self
            .anatomy
            .publish(&mut anatomy_msg(heart))
            .and_then(|()| self.electrodes.publish(&mut sets.clone()));
        if let Err(e) = r {
            self.stop(&e);
        }
    }

    fn wants_frame(&mut self, t_ms: f64, final_frame: bool) -> bool {
        let wall_due = self
            .interval
            .is_some_and(|i| self.last_frame.is_none_or(|t| t.elapsed() >= i));
        // A little slack: frame times are multiples of the solver's interval, not the stride.
        let sim_due = self.stride_ms.is_some() && t_ms >= self.next_frame_ms - 1e-6;
        !self.off && (wall_due || sim_due || final_frame)
    }

    fn frame(&mut self, t_ms: f64, beat: u32, final_frame: bool, vm_mv: &[f32]) {
        self.last_frame = Some(Instant::now());
        if let Some(stride) = self.stride_ms {
            while self.next_frame_ms <= t_ms + 1e-6 {
                self.next_frame_ms += stride;
            }
        }
        let r = self
            .vm
            .publish_vm_with(t_ms, beat, final_frame, vm_mv.len(), &mut |out| {
                out.copy_from_slice(vm_mv);
            });
        if let Err(e) = r {
            self.stop(&e);
        }
    }

    fn activation(&mut self, map: &ActivationMap) {
        if self.off {
            return;
        }
        if let Err(e) = self.activation.publish(&mut map.clone()) {
            self.stop(&e);
        }
    }
}

/// What happened during a sweep, for a progress bar or a log.
#[derive(Debug)]
pub enum SweepEvent<'a> {
    Started {
        total: usize,
        already_done: usize,
    },
    WorkerJoined(&'a str),
    WorkerLost {
        worker: &'a str,
        requeued: Vec<String>,
    },
    JobStarted {
        job: &'a str,
        worker: &'a str,
    },
    /// A worker's progress on its job (0 to 1).
    JobProgress {
        worker: &'a str,
        fraction: f64,
    },
    JobDone {
        result: &'a JobResult,
        /// False when the job had been stored already (a re-queued job finished twice).
        new: bool,
    },
    JobFailed {
        job: &'a str,
        worker: &'a str,
        error: &'a str,
    },
}

/// How a sweep ended.
#[derive(Debug, Clone, Serialize)]
pub struct SweepOutcome {
    pub name: String,
    pub jobs: usize,
    /// Done before this run started (resumed).
    pub already_done: usize,
    pub done_now: usize,
    pub duplicates_dropped: usize,
    pub requeued: usize,
    pub failed: BTreeMap<String, String>,
    pub interrupted: bool,
    pub wall_s: f64,
    pub tables: Option<TableSummary>,
    pub summary: Vec<String>,
}

#[derive(Debug)]
struct WorkerSeen {
    last_seen: Instant,
    /// The job its latest status names, if any.
    busy_with: Option<String>,
}

/// Which job a worker's status says it runs: "job <id>: ...".
fn status_job(st: &NodeStatus) -> Option<String> {
    let rest = st.message.strip_prefix("job ")?;
    Some(rest.split(':').next().unwrap_or(rest).to_string())
}

/// The coordinator's bookkeeping of one sweep: which jobs wait, run where, are done or failed,
/// and which workers it has seen.
struct Coordinator<'a> {
    jobs: &'a [Job],
    by_id: BTreeMap<&'a str, usize>,
    done: std::collections::BTreeSet<String>,
    pending: VecDeque<usize>,
    workers: BTreeMap<String, WorkerSeen>,
    /// Job -> (worker, when assigned, whether the worker has since said it runs it).
    assigned: BTreeMap<String, (String, Instant, bool)>,
    failed: BTreeMap<String, String>,
    requeued: usize,
    duplicates: usize,
    done_now: usize,
    last_worker_seen: Instant,
    /// Workers whose Zenoh liveliness token vanished (their process or link died).
    vanished: std::collections::BTreeSet<String>,
}

impl<'a> Coordinator<'a> {
    fn new(jobs: &'a [Job], finished: &BTreeMap<String, JobResult>) -> Self {
        let done: std::collections::BTreeSet<String> = jobs
            .iter()
            .filter(|j| finished.contains_key(&j.id))
            .map(|j| j.id.clone())
            .collect();
        let pending = (0..jobs.len())
            .filter(|&i| !done.contains(&jobs[i].id))
            .collect();
        Self {
            jobs,
            by_id: jobs
                .iter()
                .enumerate()
                .map(|(i, j)| (j.id.as_str(), i))
                .collect(),
            done,
            pending,
            workers: BTreeMap::new(),
            assigned: BTreeMap::new(),
            failed: BTreeMap::new(),
            requeued: 0,
            duplicates: 0,
            done_now: 0,
            last_worker_seen: Instant::now(),
            vanished: Default::default(),
        }
    }

    fn busy(&self) -> bool {
        !self.pending.is_empty() || !self.assigned.is_empty()
    }

    /// Puts `job` back at the head of the queue.
    fn requeue(&mut self, job: &str) {
        self.assigned.remove(job);
        self.pending.push_front(self.by_id[job]);
        self.requeued += 1;
    }

    /// A worker's status: it joined, runs a job, went idle, or left.
    fn on_status(&mut self, st: &NodeStatus, events: &mut dyn FnMut(SweepEvent<'_>)) {
        if st.kind != WORKER_KIND {
            return;
        }
        if matches!(st.state.as_str(), "stopping" | "failed" | "done") {
            self.workers.remove(&st.node);
            return;
        }
        self.last_worker_seen = Instant::now();
        if !self.workers.contains_key(&st.node) {
            events(SweepEvent::WorkerJoined(&st.node));
        }
        let busy_with = status_job(st);
        if busy_with.is_some() {
            events(SweepEvent::JobProgress {
                worker: &st.node,
                fraction: st.progress.clamp(0.0, 1.0),
            });
        }
        if let Some(j) = &busy_with
            && let Some(a) = self.assigned.get_mut(j)
            && a.0 == st.node
        {
            a.2 = true;
        }
        // A worker that says it is idle well after it was given a job, and never said it ran
        // it, never got it. (Idle after running it means its result is on the way: status and
        // results are different topics, so either may arrive first.)
        if busy_with.is_none() {
            let lost: Vec<String> = self
                .assigned
                .iter()
                .filter(|(_, (w, at, ran))| {
                    w == &st.node && !ran && at.elapsed() > Duration::from_secs(5)
                })
                .map(|(j, _)| j.clone())
                .collect();
            for j in lost {
                self.requeue(&j);
            }
        }
        self.workers.insert(
            st.node.clone(),
            WorkerSeen {
                last_seen: Instant::now(),
                busy_with,
            },
        );
    }

    /// A worker's report of a job: stored once when it holds a result, else the job failed.
    fn on_result(
        &mut self,
        cmd: &SweepCommand,
        store: &ResultStore,
        events: &mut dyn FnMut(SweepEvent<'_>),
    ) -> Result<(), SweepError> {
        let report: JobReport = match serde_json::from_str(&cmd.spec_json) {
            Ok(r) => r,
            Err(e) => {
                tracing::warn!(
                    "a result from {} that does not parse: {e}",
                    cmd.header.source_node
                );
                return Ok(());
            }
        };
        let Some(&index) = self.by_id.get(report.job_id.as_str()) else {
            tracing::warn!("a result for job {:?}, not of this sweep", report.job_id);
            return Ok(());
        };
        self.assigned.remove(&report.job_id);
        match (report.result, report.error) {
            (Some(result), _) => {
                self.pending.retain(|&i| i != index);
                let new = !self.done.contains(&report.job_id) && store.save(&result)?;
                if new {
                    self.done.insert(report.job_id.clone());
                    self.done_now += 1;
                } else {
                    self.duplicates += 1;
                }
                self.failed.remove(&report.job_id);
                events(SweepEvent::JobDone {
                    result: &result,
                    new,
                });
            }
            (None, error) => {
                let error = error.unwrap_or_else(|| "no result".into());
                if !self.done.contains(&report.job_id) {
                    self.pending.retain(|&i| i != index);
                    events(SweepEvent::JobFailed {
                        job: &report.job_id,
                        worker: &report.worker,
                        error: &error,
                    });
                    self.failed.insert(report.job_id.clone(), error);
                }
            }
        }
        Ok(())
    }

    /// Workers silent for `timeout` (or whose liveliness vanished) are gone; their jobs go
    /// back to the queue.
    fn drop_silent_workers(&mut self, timeout: Duration, events: &mut dyn FnMut(SweepEvent<'_>)) {
        let silent: Vec<String> = self
            .workers
            .iter()
            .filter(|(n, w)| w.last_seen.elapsed() > timeout || self.vanished.contains(*n))
            .map(|(n, _)| n.clone())
            .collect();
        for w in silent {
            self.workers.remove(&w);
            let lost: Vec<String> = self
                .assigned
                .iter()
                .filter(|(_, (aw, _, _))| aw == &w)
                .map(|(j, _)| j.clone())
                .collect();
            for j in &lost {
                self.requeue(j);
            }
            events(SweepEvent::WorkerLost {
                worker: &w,
                requeued: lost,
            });
        }
    }

    /// Hands the next queued jobs to the idle workers.
    fn assign_idle(
        &mut self,
        sweep_id: &str,
        commands: &mut Publisher<SweepCommand>,
        events: &mut dyn FnMut(SweepEvent<'_>),
    ) -> Result<(), SweepError> {
        let idle: Vec<String> = self
            .workers
            .iter()
            .filter(|(n, w)| {
                w.busy_with.is_none() && !self.assigned.values().any(|(aw, _, _)| aw == *n)
            })
            .map(|(n, _)| n.clone())
            .collect();
        for w in idle {
            let Some(i) = self.pending.pop_front() else {
                break;
            };
            let job = &self.jobs[i];
            let mut cmd = SweepCommand {
                sweep_id: sweep_id.to_string(),
                action: "job".into(),
                spec_json: serde_json::to_string(&Assignment {
                    worker: w.clone(),
                    job: job.clone(),
                })
                .map_err(|e| {
                    SweepError::from(JobError::Failed {
                        job: job.id.clone(),
                        message: e.to_string(),
                    })
                })?,
                ..SweepCommand::default()
            };
            commands.publish(&mut cmd)?;
            self.assigned
                .insert(job.id.clone(), (w.clone(), Instant::now(), false));
            events(SweepEvent::JobStarted {
                job: &job.id,
                worker: &w,
            });
        }
        Ok(())
    }

    fn progress(&self) -> NodeProgress {
        let total = self.jobs.len().max(1) as f64;
        NodeProgress {
            progress: (self.done.len() + self.failed.len()) as f64 / total,
            message: format!(
                "{} of {} jobs done, {} running, {} workers",
                self.done.len(),
                self.jobs.len(),
                self.assigned.len(),
                self.workers.len()
            ),
            ..NodeProgress::default()
        }
    }
}

/// Runs a sweep over the workers of the context's session until every job is stored, the
/// context is told to stop, or no worker joins in time.
pub fn run_sweep(
    ctx: &mut NodeContext,
    spec: &SweepSpec,
    worker_timeout: Duration,
    startup_timeout: Duration,
    events: &mut dyn FnMut(SweepEvent<'_>),
) -> Result<SweepOutcome, SweepError> {
    let started = Instant::now();
    let store = ResultStore::open(spec.output_dir())?;
    let jobs = spec.jobs();
    let mut c = Coordinator::new(&jobs, &store.finished()?);
    let already_done = c.done.len();
    events(SweepEvent::Started {
        total: jobs.len(),
        already_done,
    });
    let mut status_sub = ctx.bus.subscriber::<NodeStatus>()?;
    let mut results_sub = ctx.bus.subscriber::<SweepCommand>()?;
    let mut commands = ctx.bus.publisher::<SweepCommand>()?;
    let mut interrupted = false;
    // On Zenoh a worker's liveliness token vanishes the moment its process or link dies.
    let liveliness = ctx.bus.watch_nodes()?;
    while c.busy() {
        if ctx.should_stop() {
            interrupted = true;
            break;
        }
        while let Some(st) = status_sub.recv(Duration::from_millis(50))? {
            c.on_status(&st, events);
        }
        while let Some(cmd) = results_sub.recv(Duration::ZERO)? {
            if cmd.sweep_id == spec.name && cmd.action == "result" {
                c.on_result(&cmd, &store, events)?;
            }
        }
        while let Some((node, alive)) = liveliness.as_ref().and_then(|w| w.try_next()) {
            if alive {
                c.vanished.remove(&node);
            } else {
                c.vanished.insert(node);
            }
        }
        c.drop_silent_workers(worker_timeout, events);
        c.assign_idle(&spec.name, &mut commands, events)?;
        if c.workers.is_empty()
            && !c.pending.is_empty()
            && c.last_worker_seen.elapsed() > startup_timeout
        {
            return Err(SweepError::NoWorkers {
                session: ctx.bus.session().to_string(),
                waited_s: startup_timeout.as_secs_f64(),
            });
        }
        ctx.tick(|| c.progress(), Duration::from_secs(1))?;
    }
    let tables = Some(store.write_tables()?);
    let stored: Vec<JobResult> = {
        let mut all: Vec<JobResult> = store.finished()?.into_values().collect();
        all.retain(|r| c.by_id.contains_key(r.job_id.as_str()));
        all.sort_by_key(|r| r.index);
        all
    };
    Ok(SweepOutcome {
        name: spec.name.clone(),
        jobs: jobs.len(),
        already_done,
        done_now: c.done_now,
        duplicates_dropped: c.duplicates,
        requeued: c.requeued,
        failed: c.failed,
        interrupted,
        wall_s: started.elapsed().as_secs_f64(),
        tables,
        summary: summary_lines(&stored),
    })
}

/// One line per job: how many electrode placements meet the STEMI criteria, and the QRS.
pub fn summary_lines(results: &[JobResult]) -> Vec<String> {
    results
        .iter()
        .map(|r| {
            let mut qrs: Vec<f64> = r.sets.iter().filter_map(|s| s.max_qrs_duration_ms).collect();
            qrs.sort_by(f64::total_cmp);
            let median = qrs.get(qrs.len() / 2).copied();
            let varied: String = r
                .varied
                .iter()
                .map(|(k, v)| format!(" {k}={v}"))
                .collect();
            let silent = r.zone_block.map_or_else(String::new, |z| {
                format!(
                    ", {} of {} zone cells never activated",
                    z.silent_cells, z.zone_cells
                )
            });
            format!(
                "{} ({}, {:.0} ml, {} cells) {}{varied}: STEMI in {} of {} electrode placements, QRS {} ms{silent}",
                r.subject_id,
                r.sex,
                r.myocardial_volume_ml,
                r.cells,
                r.scenario.name(),
                r.stemi_sets(),
                r.sets.len(),
                median.map_or_else(|| "n/a".into(), |q| format!("{q:.0}")),
            )
        })
        .collect()
}

/// The control node: runs the sweep its `sweep` parameter names, logs each job, and exits 0
/// when every job has a result (non-zero when any failed).
pub fn run_control(ctx: &mut NodeContext) -> Result<(), NodeError> {
    let params: ControlParams = ctx.params.typed()?;
    let path = params.sweep.clone();
    if path.is_empty() {
        return Err(NodeError::Input {
            what: "parameter sweep".into(),
            reason: "empty: name the sweep file".into(),
        });
    }
    let spec = SweepSpec::load(std::path::Path::new(&path))?;
    if !params.resume {
        ResultStore::open(spec.output_dir())?.clear()?;
    }
    let worker_timeout = Duration::from_secs_f64(params.worker_timeout_s);
    let startup_timeout = Duration::from_secs_f64(params.startup_timeout_s);
    ctx.report(NodeState::Running, NodeProgress::default())?;
    let wait_for = cardiotwin_runtime::comma_list(&params.wait_for);
    if !ctx.wait_for_nodes(&wait_for, NodeState::Running)? {
        return Ok(());
    }
    let outcome = run_sweep(ctx, &spec, worker_timeout, startup_timeout, &mut log_event)?;
    for line in &outcome.summary {
        tracing::info!("{line}");
    }
    if let Some(t) = &outcome.tables {
        tracing::info!(
            "{} jobs ({} done now, {} resumed) in {:.1} s; results in {} and {}",
            t.jobs,
            outcome.done_now,
            outcome.already_done,
            outcome.wall_s,
            t.csv.display(),
            t.jsonl.display()
        );
    }
    if !outcome.failed.is_empty() {
        return Err(NodeError::Compute(format!(
            "{} jobs failed: {:?}",
            outcome.failed.len(),
            outcome.failed
        )));
    }
    if outcome.interrupted {
        // Stopped before the end: the session's status must not say the sweep is done.
        let done = outcome.already_done + outcome.done_now;
        let message = format!(
            "interrupted with {done} of {} jobs done; run it again to resume",
            outcome.jobs
        );
        tracing::warn!("{message}");
        ctx.report(
            NodeState::Stopping,
            NodeProgress {
                progress: done as f64 / outcome.jobs.max(1) as f64,
                message,
                ..NodeProgress::default()
            },
        )?;
        return Ok(());
    }
    ctx.report(
        NodeState::Done,
        NodeProgress {
            progress: 1.0,
            ..NodeProgress::default()
        },
    )?;
    Ok(())
}

/// Logs sweep events (the control node's output; `cardiotwin sweep` draws a bar instead).
pub fn log_event(e: SweepEvent<'_>) {
    match e {
        SweepEvent::Started {
            total,
            already_done,
        } => tracing::info!("sweep of {total} jobs, {already_done} already done"),
        SweepEvent::WorkerJoined(w) => tracing::info!("worker {w} joined"),
        SweepEvent::WorkerLost { worker, requeued } => {
            tracing::warn!("worker {worker} went silent; re-queued {requeued:?}")
        }
        SweepEvent::JobStarted { job, worker } => tracing::info!("job {job} -> {worker}"),
        SweepEvent::JobProgress { .. } => {}
        SweepEvent::JobDone { result, new } => tracing::info!(
            "job {} done by {} in {:.1} s{}",
            result.job_id,
            result.worker,
            result.wall_s,
            if new {
                ""
            } else {
                " (already stored: dropped)"
            }
        ),
        SweepEvent::JobFailed { job, worker, error } => {
            tracing::error!("job {job} failed on {worker}: {error}")
        }
    }
}

/// A sweep worker: waits for jobs addressed to it, runs each (in a thread, so its status keeps
/// flowing while it computes) and publishes the result.
pub fn run_worker(ctx: &mut NodeContext) -> Result<(), NodeError> {
    let mut commands = ctx.bus.subscriber::<SweepCommand>()?;
    let mut results = ctx.bus.publisher::<SweepCommand>()?;
    let mut ecg_pub = ctx.bus.publisher::<EcgBlock>()?;
    let mut diag_pub = ctx.bus.publisher::<Diagnosis>()?;
    let idle = || NodeProgress {
        message: "idle".into(),
        ..NodeProgress::default()
    };
    ctx.report(NodeState::Running, idle())?;
    let name = ctx.name().to_string();
    while !ctx.should_stop() {
        ctx.tick(idle, Duration::from_secs(1))?;
        let Some(cmd) = commands.recv(Duration::from_millis(200))? else {
            continue;
        };
        if cmd.action != "job" {
            continue;
        }
        let assignment: Assignment = match serde_json::from_str(&cmd.spec_json) {
            Ok(a) => a,
            Err(e) => {
                tracing::warn!(
                    "a job from {} that does not parse: {e}",
                    cmd.header.source_node
                );
                continue;
            }
        };
        if assignment.worker != name {
            continue;
        }
        let job = assignment.job;
        if let Err(e) = job.check_remote() {
            tracing::error!("refused a job from {}: {e}", cmd.header.source_node);
            let report = JobReport {
                worker: name.clone(),
                job_id: job.id.clone(),
                result: None,
                error: Some(format!("refused: {e}")),
            };
            let mut msg = SweepCommand {
                sweep_id: cmd.sweep_id.clone(),
                action: "result".into(),
                spec_json: serde_json::to_string(&report)
                    .map_err(|e| NodeError::Compute(e.to_string()))?,
                ..SweepCommand::default()
            };
            results.publish(&mut msg)?;
            continue;
        }
        tracing::info!("job {}: started", job.id);
        let state = Mutex::new((0.0, String::from("starting")));
        let cancel = AtomicBool::new(false);
        let progress = |f: f64, what: &str| {
            if let Ok(mut s) = state.lock() {
                *s = (f, what.to_string());
            }
        };
        ctx.report(
            NodeState::Running,
            NodeProgress {
                message: format!("job {}: starting", job.id),
                ..NodeProgress::default()
            },
        )?;
        let params: WorkerParams = ctx.params.typed()?;
        let live = LiveStream::open(&ctx.bus, params.live_view_hz, params.vm_stride_ms);
        let (job_ref, name_ref, cancel_ref, progress_ref) = (&job, &name, &cancel, &progress);
        let outcome = std::thread::scope(|scope| -> Result<_, NodeError> {
            let handle = scope.spawn(move || match live {
                Some(mut live) => run_job(job_ref, name_ref, cancel_ref, progress_ref, &mut live),
                None => run_job(job_ref, name_ref, cancel_ref, progress_ref, &mut ()),
            });
            while !handle.is_finished() {
                if ctx.should_stop() {
                    cancel.store(true, Ordering::Relaxed);
                }
                let (fraction, what) = state.lock().map(|s| s.clone()).unwrap_or_default();
                ctx.tick(
                    || NodeProgress {
                        progress: fraction,
                        message: format!("job {}: {what}", job.id),
                        ..NodeProgress::default()
                    },
                    Duration::from_secs(1),
                )?;
                std::thread::sleep(Duration::from_millis(50));
            }
            handle
                .join()
                .map_err(|_| NodeError::Compute(format!("job {}: the job thread panicked", job.id)))
        })?;
        let report = match outcome {
            Err(SweepError::Job(JobError::Cancelled)) => return Ok(()),
            Ok((result, messages)) => {
                if params.publish_results {
                    for mut b in messages.ecg {
                        ecg_pub.publish(&mut b)?;
                    }
                    for mut d in messages.diagnoses {
                        diag_pub.publish(&mut d)?;
                    }
                }
                tracing::info!(
                    "job {}: done in {:.1} s, STEMI in {} of {} placements",
                    job.id,
                    result.wall_s,
                    result.stemi_sets(),
                    result.sets.len()
                );
                JobReport {
                    worker: name.clone(),
                    job_id: job.id.clone(),
                    result: Some(result),
                    error: None,
                }
            }
            Err(e) => {
                tracing::error!("{e}");
                JobReport {
                    worker: name.clone(),
                    job_id: job.id.clone(),
                    result: None,
                    error: Some(e.to_string()),
                }
            }
        };
        let mut msg = SweepCommand {
            sweep_id: cmd.sweep_id.clone(),
            action: "result".into(),
            spec_json: serde_json::to_string(&report)
                .map_err(|e| NodeError::Compute(e.to_string()))?,
            ..SweepCommand::default()
        };
        results.publish(&mut msg)?;
        ctx.report(NodeState::Running, idle())?;
    }
    Ok(())
}
