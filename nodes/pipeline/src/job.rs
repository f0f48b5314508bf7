//! One job, start to finish in one process: the steps the anatomy, electrodes, solver, ecg
//! and diagnosis nodes run, called in turn on one heart, without shipping Vm fields anywhere.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use cardiotwin_anatomy::Heart;
use cardiotwin_clinical::Sex;
use cardiotwin_msgs::params::{NodeParams, ParamStore};
use cardiotwin_msgs::{ActivationMap, Diagnosis, EcgBlock, ElectrodeSets, Header};
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};

use crate::diagnose::RunTraces;
use crate::ecg::EcgStream;
use crate::geometry::HeartGeometry;
use crate::params::{
    DiagnosisParams, EcgParams, HeartParams, JOB_NODES, PlacementParams, SolverParams, node_specs,
};
use crate::placement::HeartPose;
use crate::solve::{CAPTURE_WINDOW_MS, InlineEcg, SolverRun, ZoneSilence};

/// Why a job did not finish.
#[derive(Debug, thiserror::Error)]
pub enum JobError {
    #[error("job {job}: {message}")]
    Failed { job: String, message: String },
    #[error("cancelled")]
    Cancelled,
}

/// The study's electrophysiology scenarios (docs/science.md section 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Scenario {
    Healthy,
    IschemiaAnteroseptal,
    IschemiaInferolateral,
    InfarctAnteroseptal,
    InfarctInferolateral,
}

impl Scenario {
    pub const ALL: [Scenario; 5] = [
        Self::Healthy,
        Self::IschemiaAnteroseptal,
        Self::IschemiaInferolateral,
        Self::InfarctAnteroseptal,
        Self::InfarctInferolateral,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Self::Healthy => "healthy",
            Self::IschemiaAnteroseptal => "ischemia-anteroseptal",
            Self::IschemiaInferolateral => "ischemia-inferolateral",
            Self::InfarctAnteroseptal => "infarct-anteroseptal",
            Self::InfarctInferolateral => "infarct-inferolateral",
        }
    }

    /// The anatomy node's `zone`.
    pub fn zone(self) -> &'static str {
        match self {
            Self::Healthy => "none",
            Self::IschemiaAnteroseptal | Self::InfarctAnteroseptal => "anteroseptal",
            Self::IschemiaInferolateral | Self::InfarctInferolateral => "inferolateral",
        }
    }

    /// The solver's (and, outside healthy, the anatomy's) `stage`.
    pub fn stage(self) -> &'static str {
        match self {
            Self::Healthy => "healthy",
            Self::IschemiaAnteroseptal | Self::IschemiaInferolateral => "ischemia",
            Self::InfarctAnteroseptal | Self::InfarctInferolateral => "infarct",
        }
    }
}

/// One simulation: a subject in a scenario with its parameters; self-contained, so a worker on
/// another host needs nothing else.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Job {
    /// Position in the sweep (the Slurm array index).
    pub index: usize,
    /// Stable id from the subject, scenario and varied values: the result's file name, so a
    /// resumed sweep recognises finished work even when the grid was extended.
    pub id: String,
    pub subject: String,
    pub scenario: Scenario,
    /// `node.param` = value of the varied parameters.
    pub varied: BTreeMap<String, Value>,
    /// Every node's parameters, complete.
    pub params: BTreeMap<String, Map<String, Value>>,
}

/// Parameters that name a file on the machine that runs the job: a job that came over the
/// network may not choose them (the worker's own defaults apply).
const WORKER_PATHS: [(&str, &str); 1] = [("solver", "prepace_cache")];

impl Job {
    /// Checks a job that arrived over the bus as the sweep file's jobs are checked when the
    /// file is read, plus what a file on this machine may do and a stranger may not: its id
    /// is short and file-name safe, every node kind is known and its parameters validate,
    /// and it names no path on this machine (`solver.prepace_cache`).
    pub fn check_remote(&self) -> Result<(), JobError> {
        let fail = |message: String| JobError::Failed {
            job: self.id.chars().take(80).collect(),
            message,
        };
        let safe = |c: char| c.is_ascii_alphanumeric() || "._=+-".contains(c);
        if self.id.is_empty() || self.id.len() > 200 || !self.id.chars().all(safe) {
            return Err(fail(format!(
                "job id {:?}: expected 1 to 200 letters, digits or ._=+-",
                self.id.chars().take(80).collect::<String>()
            )));
        }
        for (node, values) in &self.params {
            if !JOB_NODES.contains(&node.as_str()) {
                return Err(fail(format!(
                    "unknown node [{node}] (expected {})",
                    JOB_NODES.join(", ")
                )));
            }
            for (s, name) in WORKER_PATHS {
                let named = values
                    .get(name)
                    .is_some_and(|v| v.as_str().is_none_or(|p| !p.is_empty()));
                if s == node && named {
                    return Err(fail(format!(
                        "[{node}] {name}: a job from the network may not name a file on the worker"
                    )));
                }
            }
            self.store(node)?;
        }
        Ok(())
    }

    /// Checks every node's parameters of this job.
    pub fn check(&self) -> Result<(), JobError> {
        JOB_NODES
            .iter()
            .try_for_each(|kind| self.store(kind).map(drop))
    }

    /// This job's parameters of one node kind, checked.
    fn store(&self, kind: &str) -> Result<ParamStore, JobError> {
        let empty = Map::new();
        let specs = node_specs(kind).ok_or_else(|| JobError::Failed {
            job: self.id.clone(),
            message: format!("unknown node [{kind}]"),
        })?;
        ParamStore::new(kind, specs)
            .with_values(self.params.get(kind).unwrap_or(&empty))
            .map_err(|e| JobError::Failed {
                job: self.id.clone(),
                message: format!("[{kind}]: {e}"),
            })
    }

    /// This job's parameters of one node kind, typed and checked.
    pub fn params_of<P: NodeParams>(&self) -> Result<P, JobError> {
        self.store(P::NODE)?.typed().map_err(|e| JobError::Failed {
            job: self.id.clone(),
            message: format!("[{}]: {e}", P::NODE),
        })
    }
}

/// One lead's biomarkers; `None` where the delineator found no such point.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LeadResult {
    pub lead: String,
    pub qrs_onset_ms: Option<f64>,
    pub qrs_offset_ms: Option<f64>,
    pub qrs_duration_ms: Option<f64>,
    pub st_mv: Option<f64>,
    /// The ST-elevation cut-point this lead was held to (sex and age specific).
    pub threshold_mv: Option<f64>,
    pub t_peak_ms: Option<f64>,
    pub t_end_ms: Option<f64>,
    pub qt_ms: Option<f64>,
    pub tpte_ms: Option<f64>,
    pub t_amplitude_mv: Option<f64>,
    pub flags: Vec<String>,
    /// Precordial leads: the exploring electrode's distance to the heart's centre in cardiac
    /// lengths; with a zone, its distance to the zone's centre, in mm and in cardiac lengths,
    /// and its lead axis's angle to the zone's normal (see [`crate::geometry`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub centre_relative_distance: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub zone_distance_mm: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub zone_relative_distance: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub zone_angle_deg: Option<f64>,
}

/// The diagnosis of one electrode set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SetResult {
    pub set_id: u32,
    pub set_name: String,
    pub st_elevation: bool,
    pub elevated_leads: Vec<String>,
    pub contiguous_pairs: Vec<String>,
    pub st_depression: bool,
    pub qrs_prolonged: bool,
    pub max_qrs_duration_ms: Option<f64>,
    pub tpte_prolonged: bool,
    pub leads: Vec<LeadResult>,
}

/// What a job produced.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JobResult {
    pub job_id: String,
    pub index: usize,
    pub subject: String,
    /// The anatomy's own id (e.g. parametric-female).
    pub subject_id: String,
    pub sex: String,
    pub age_years: f64,
    pub scenario: Scenario,
    pub varied: BTreeMap<String, Value>,
    pub cells: usize,
    /// The solver backend that ran it ("cpu" or "gpu").
    #[serde(default)]
    pub backend: String,
    /// Whether the ECG's `W V` was formed on the solver's device (only potentials came back).
    #[serde(default)]
    pub ecg_on_device: bool,
    /// How the endocardium was activated: "purkinje" (a schedule from the root sites) or
    /// "fast_layer" (the paper's x4 layer).
    #[serde(default)]
    pub activation_method: String,
    /// The ECG's amplitude scale ("physical", "clinical" or "paper-0.0392") and source term
    /// ("isotropic" or "tensor").
    #[serde(default)]
    pub ecg_scale: String,
    #[serde(default)]
    pub ecg_source: String,
    /// How the cell ODEs advanced: "fixed" (every cell every dt) or "multirate".
    #[serde(default)]
    pub stepping: String,
    /// Seconds of the time loop (wall_s less building the heart, pre-pacing, lead fields and
    /// delineation).
    #[serde(default)]
    pub simulation_wall_s: f64,
    /// Multi-rate stepping: the cell-model updates made, as a fraction of the fixed step's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ode_work_fraction: Option<f64>,
    pub myocardial_volume_ml: f64,
    pub simulated_ms: f64,
    pub max_activation_ms: Option<f64>,
    pub worker: String,
    pub host: String,
    pub wall_s: f64,
    pub cell_steps_per_s: f64,
    pub sets: Vec<SetResult>,
    /// The heart's centre and size, and its ischemic or infarcted zone.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub geometry: Option<HeartGeometry>,
    /// The baseline placement's twelve leads, for the report's example traces.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub baseline_ecg: Option<EcgTrace>,
    /// Electrode sets left out because an electrode lies in or on the tissue.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub excluded_sets: Vec<ExcludedSet>,
    /// Zone cells that never activated in the last beat, when `[solver] zone_block =
    /// "report"` kept the job (otherwise such a job fails).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub zone_block: Option<ZoneSilence>,
}

/// An electrode placement a job could not compute, and why.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExcludedSet {
    pub set_id: u32,
    pub set_name: String,
    pub reason: String,
}

/// Twelve leads of one electrode set: the delineated beat.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EcgTrace {
    /// Sim time of the first sample; the set's delineated times count from it.
    pub t0_ms: f64,
    pub sample_rate_hz: f64,
    /// Lead name -> samples, mV.
    pub leads_mv: std::collections::BTreeMap<String, Vec<f32>>,
}

impl JobResult {
    /// Electrode sets whose ECG meets the STEMI criteria.
    pub fn stemi_sets(&self) -> usize {
        self.sets.iter().filter(|s| s.st_elevation).count()
    }
}

/// A job's products besides its result: the messages a pipeline session would carry.
#[derive(Debug, Default)]
pub struct JobMessages {
    pub ecg: Vec<EcgBlock>,
    pub diagnoses: Vec<Diagnosis>,
}

fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

pub fn set_result(d: &Diagnosis, name: &str) -> SetResult {
    SetResult {
        set_id: d.electrode_set_id,
        set_name: name.to_string(),
        st_elevation: d.st_elevation,
        elevated_leads: d.elevated_leads.clone(),
        contiguous_pairs: d.contiguous_pairs.clone(),
        st_depression: d.st_depression,
        qrs_prolonged: d.qrs_prolonged,
        max_qrs_duration_ms: finite(d.max_qrs_duration_ms),
        tpte_prolonged: d.tpte_prolonged,
        leads: d
            .leads
            .iter()
            .enumerate()
            .map(|(i, l)| LeadResult {
                lead: l.lead.clone(),
                qrs_onset_ms: finite(l.qrs_onset_ms),
                qrs_offset_ms: finite(l.qrs_offset_ms),
                qrs_duration_ms: finite(l.qrs_duration_ms),
                st_mv: finite(l.st_mv),
                threshold_mv: d.thresholds_mv.get(i).copied().and_then(finite),
                t_peak_ms: finite(l.t_peak_ms),
                t_end_ms: finite(l.t_end_ms),
                qt_ms: finite(l.qt_ms),
                tpte_ms: finite(l.tpte_ms),
                t_amplitude_mv: finite(l.t_amplitude_mv),
                flags: l.flags.clone(),
                centre_relative_distance: None,
                zone_distance_mm: None,
                zone_relative_distance: None,
                zone_angle_deg: None,
            })
            .collect(),
    }
}

/// Progress of a running job: the fraction done and what it is doing.
pub type ProgressFn<'a> = dyn Fn(f64, &str) + Sync + 'a;

/// Sees a job's heart while it runs: a worker streams it to a live view. `()` watches nothing.
pub trait JobWatch {
    fn anatomy(&mut self, _heart: &Heart, _sets: &ElectrodeSets) {}
    /// Whether it takes this frame's V: on a GPU backend V stays on the device otherwise.
    /// No default, so that a watch that needs every frame cannot lose them by omission.
    fn wants_frame(&mut self, t_ms: f64, final_frame: bool) -> bool;
    /// A frame it asked for with [`JobWatch::wants_frame`].
    fn frame(&mut self, _t_ms: f64, _beat: u32, _final_frame: bool, _vm_mv: &[f32]) {}
    fn activation(&mut self, _map: &ActivationMap) {}
}

impl JobWatch for () {
    fn wants_frame(&mut self, _t_ms: f64, _final_frame: bool) -> bool {
        false
    }
}

/// Turns a node's or the solver's error into this job's failure.
fn failed<E: std::fmt::Display>(job: &Job) -> impl Fn(E) -> JobError + '_ {
    move |e| JobError::Failed {
        job: job.id.clone(),
        message: e.to_string(),
    }
}

/// Fails the job when the heart did not activate as built: a root site that did not capture
/// (named), or zone cells that never activated (an ischemic zone that blocks shows its injury
/// current in the wrong place, or not at all); with `zone_block = "report"` it returns those
/// instead.
fn check_activation(
    job: &Job,
    heart: &Heart,
    run: &mut SolverRun,
) -> Result<Option<ZoneSilence>, JobError> {
    let fail = |message: String| JobError::Failed {
        job: job.id.clone(),
        message,
    };
    let uncaptured: std::collections::HashSet<u32> = run
        .uncaptured_cells()
        .map_err(failed(job))?
        .into_iter()
        .map(|(c, _)| c)
        .collect();
    for site in &heart.activation_sites {
        let missed = site.cells.iter().filter(|c| uncaptured.contains(c)).count();
        if missed > 0 {
            return Err(fail(format!(
                "activation site {} did not capture: {missed} of its {} cells had not activated {} ms after the stimulus (a stronger stimulus, a larger site radius or a finer spacing makes it capture)",
                site.spec.name,
                site.cells.len(),
                CAPTURE_WINDOW_MS
            )));
        }
    }
    let silence = run.check_zone().map_err(|e| fail(e.to_string()))?;
    if let Some(z) = silence {
        tracing::warn!(
            "job {}: {} of the {} zone cells never activated in the last beat (zone_block = \"report\")",
            job.id,
            z.silent_cells,
            z.zone_cells
        );
    }
    Ok(silence)
}

/// What the time loop of a job produced.
struct Simulated {
    traces: RunTraces,
    messages: JobMessages,
    sample_rate_hz: f64,
    wall_s: f64,
}

/// The job's time loop: every frame advanced, watched, and turned into ECG samples.
fn simulate(
    job: &Job,
    run: &mut SolverRun,
    stream: &mut EcgStream,
    ecg_source: &mut InlineEcg,
    cancel: &AtomicBool,
    progress: &ProgressFn<'_>,
    watch: &mut dyn JobWatch,
) -> Result<Simulated, JobError> {
    let frames = run.frames();
    let mut vm = vec![0.0_f32; run.sim.len()];
    let mut traces = RunTraces::default();
    let mut messages = JobMessages::default();
    let mut sample_rate_hz = 0.0;
    let started = Instant::now();
    for k in 0..=frames {
        if cancel.load(Ordering::Relaxed) {
            return Err(JobError::Cancelled);
        }
        let t = k as f64 * run.interval_ms;
        run.sim.advance_to(t).map_err(failed(job))?;
        let watched = watch.wants_frame(t, k == frames);
        if watched {
            run.sim.write_vm_mv(&mut vm).map_err(failed(job))?;
            watch.frame(t, run.beat_at(t), k == frames, &vm);
        }
        let block = ecg_source
            .sample(
                run.sim.as_mut(),
                stream,
                t,
                k == frames,
                watched.then_some(vm.as_slice()),
            )
            .map_err(failed(job))?;
        if let Some(block) = block {
            sample_rate_hz = block.sample_rate_hz;
            traces.add(&block).map_err(failed(job))?;
            messages.ecg.push(block);
        }
        if k % 20 == 0 {
            progress(
                t / run.total_ms,
                &format!("simulating {t:.0} of {:.0} ms", run.total_ms),
            );
        }
    }
    let wall_s = started.elapsed().as_secs_f64();
    if let Some(c) = run.sim.step_counts() {
        tracing::info!(
            "multi-rate cell steps: {} fine, {} coarse ({} steps each), {} still ({} each) block updates: {:.1}% of the fixed step's",
            c.fine,
            c.coarse,
            c.coarse_steps,
            c.still,
            2 * c.coarse_steps,
            100.0 * c.work_fraction(run.sim.steps())
        );
    }
    Ok(Simulated {
        traces,
        messages,
        sample_rate_hz,
        wall_s,
    })
}

/// The last beat's activation and repolarisation times.
fn activation_map(job: &Job, run: &mut SolverRun) -> Result<ActivationMap, JobError> {
    Ok(ActivationMap {
        header: Header {
            sim_time_ms: run.total_ms,
            ..Header::default()
        },
        beat: run.beat_at(run.total_ms),
        activation_ms: run.sim.activation_times_ms().map_err(failed(job))?.to_vec(),
        repolarisation_ms: run
            .sim
            .repolarisation_times_ms()
            .map_err(failed(job))?
            .to_vec(),
    })
}

/// The patient the cut-points are for: `[diagnosis] sex` and `age_years`, else the heart's.
fn patient(
    job: &Job,
    diagnosis: &DiagnosisParams,
    heart: &Heart,
) -> Result<(String, Sex, f64), JobError> {
    let sex_text = match diagnosis.sex.as_str() {
        "" => heart.sex.map(|s| s.code().to_string()).unwrap_or_default(),
        s => s.to_string(),
    };
    let sex: Sex = sex_text.parse().map_err(|_| JobError::Failed {
        job: job.id.clone(),
        message: format!(
            "sex {sex_text:?}: expected F or M (set [diagnosis] sex when the anatomy has none)"
        ),
    })?;
    let age = match diagnosis.age_years {
        a if a >= 0.0 => a,
        _ => heart.age_years.unwrap_or(f64::NAN),
    };
    Ok((sex_text, sex, age))
}

/// One result per electrode set, with the precordial leads' geometry to the zone.
fn set_results(
    diagnoses: &[Diagnosis],
    sets: &ElectrodeSets,
    geometry: Option<&HeartGeometry>,
) -> Vec<SetResult> {
    let names: std::collections::BTreeMap<u32, &str> =
        sets.sets.iter().map(|s| (s.id, s.name.as_str())).collect();
    let mut out: Vec<SetResult> = diagnoses
        .iter()
        .map(|d| set_result(d, names.get(&d.electrode_set_id).copied().unwrap_or("")))
        .collect();
    if let Some(h) = geometry {
        for s in &mut out {
            for (lead, g) in h.precordial(sets, s.set_id) {
                if let Some(l) = s.leads.iter_mut().find(|l| l.lead == lead) {
                    l.centre_relative_distance = Some(g.centre_relative_distance);
                    l.zone_distance_mm = g.zone.map(|z| z.distance_mm);
                    l.zone_relative_distance = g.zone.map(|z| z.relative_distance);
                    l.zone_angle_deg = g.zone.map(|z| z.angle_deg);
                }
            }
        }
    }
    out
}

/// The baseline placement's twelve leads, from the delineated beat's start (the diagnosis
/// counts its times from there), or the whole run when the delineator found the last beat
/// itself (times from the first sample).
fn baseline_trace(
    sets: &ElectrodeSets,
    traces: &RunTraces,
    beat_start_ms: f64,
    sample_rate_hz: f64,
) -> Option<EcgTrace> {
    let t0 = traces.t0_ms.unwrap_or(0.0);
    let (trace_t0, skip) = if beat_start_ms >= 0.0 {
        let skip = ((beat_start_ms - t0) * sample_rate_hz / 1000.0)
            .round()
            .max(0.0) as usize;
        (beat_start_ms, skip)
    } else {
        (t0, 0)
    };
    sets.sets
        .first()
        .and_then(|s| traces.sets.get(&s.id))
        .map(|set| EcgTrace {
            t0_ms: trace_t0,
            sample_rate_hz,
            leads_mv: set
                .iter()
                .map(|(lead, v)| {
                    (
                        lead.clone(),
                        v.iter().skip(skip).map(|&x| x as f32).collect(),
                    )
                })
                .collect(),
        })
}

/// Runs a job; `cancel` stops it between frames (then the error is [`JobError::Cancelled`]).
pub fn run_job(
    job: &Job,
    worker: &str,
    cancel: &AtomicBool,
    progress: &ProgressFn<'_>,
    watch: &mut dyn JobWatch,
) -> Result<(JobResult, JobMessages), JobError> {
    let started = Instant::now();
    progress(0.0, "building the anatomy");
    let heart = crate::heart::build_heart(&job.params_of::<HeartParams>()?).map_err(failed(job))?;
    let sets = crate::placement::electrode_sets(
        &HeartPose::of_heart(&heart),
        &job.params_of::<PlacementParams>()?,
    )
    .map_err(failed(job))?;
    watch.anatomy(&heart, &sets);
    progress(0.0, "pre-pacing the cells");
    let mut run = SolverRun::new(
        heart.mesh.clone(),
        &heart.stimulus_cells(),
        &job.params_of::<SolverParams>()?,
    )
    .map_err(failed(job))?;
    progress(0.0, "building the lead fields");
    // The solver's own mesh: the lead fields are over the same cells.
    let ecg_params: EcgParams = job.params_of()?;
    let mut stream = EcgStream::new(&run.mesh, &sets, &ecg_params).map_err(failed(job))?;
    let mut ecg_source = InlineEcg::new(run.sim.as_mut(), &stream).map_err(failed(job))?;
    let cells = run.sim.len();
    let work = run.frames() as f64 * run.steps_per_frame() * cells as f64;
    let Simulated {
        traces,
        mut messages,
        sample_rate_hz,
        wall_s: sim_wall,
    } = simulate(
        job,
        &mut run,
        &mut stream,
        &mut ecg_source,
        cancel,
        progress,
        watch,
    )?;
    let zone_block = check_activation(job, &heart, &mut run)?;
    let activation = activation_map(job, &mut run)?;
    watch.activation(&activation);
    let max_activation = crate::diagnose::max_activation_ms(&activation);
    let diagnosis: DiagnosisParams = job.params_of()?;
    let (sex_text, sex, age) = patient(job, &diagnosis, &heart)?;
    progress(1.0, "delineating");
    messages.diagnoses = traces
        .diagnose(sex, age, diagnosis.beat_start_ms, max_activation)
        .map_err(failed(job))?;
    let geometry = HeartGeometry::of(&run.mesh, heart.myocardial_volume_ml);
    let result = JobResult {
        job_id: job.id.clone(),
        index: job.index,
        subject: job.subject.clone(),
        subject_id: heart.subject_id.clone(),
        sex: sex_text,
        age_years: age,
        scenario: job.scenario,
        varied: job.varied.clone(),
        cells,
        backend: run.sim.backend().name().to_string(),
        ecg_on_device: ecg_source.on_device(),
        activation_method: heart.tissue_rules.activation.name().to_string(),
        ecg_scale: ecg_params.scale.clone(),
        ecg_source: ecg_params.source.clone(),
        stepping: match run.sim.step_counts() {
            Some(_) => "multirate",
            None => "fixed",
        }
        .to_string(),
        simulation_wall_s: sim_wall,
        ode_work_fraction: run
            .sim
            .step_counts()
            .map(|c| c.work_fraction(run.sim.steps())),
        myocardial_volume_ml: heart.myocardial_volume_ml,
        simulated_ms: run.total_ms,
        max_activation_ms: max_activation,
        worker: worker.to_string(),
        // The worker knows its host.
        host: String::new(),
        wall_s: started.elapsed().as_secs_f64(),
        cell_steps_per_s: work / sim_wall.max(1e-9),
        sets: set_results(&messages.diagnoses, &sets, geometry.as_ref()),
        baseline_ecg: baseline_trace(&sets, &traces, diagnosis.beat_start_ms, sample_rate_hz),
        geometry,
        excluded_sets: stream
            .excluded()
            .iter()
            .map(|(set_id, set_name, reason)| ExcludedSet {
                set_id: *set_id,
                set_name: set_name.clone(),
                reason: reason.clone(),
            })
            .collect(),
        zone_block,
    };
    Ok((result, messages))
}
