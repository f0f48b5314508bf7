//! The solver node: runs the monodomain solver on the Anatomy it receives and streams Vm
//! frames (zero-copy on iceoryx2), an ActivationMap per beat and its progress.

use std::time::{Duration, Instant};

use cardiotwin_msgs::{ActivationMap, Anatomy, EcgBlock, Header, VmFrame};
use cardiotwin_node_ecg::EcgStream;
use cardiotwin_runtime::convert::mesh_from_anatomy;
use cardiotwin_runtime::{
    AppliesAt, NodeContext, NodeError, NodeProgress, NodeState, ParamSpec, ParamStore,
};
use cardiotwin_solver::calibration::calibrate_cv;
use cardiotwin_solver::conductivity::Conductivity;
use cardiotwin_solver::mesh::{CellType, VoxelMesh};
use cardiotwin_solver::monodomain::{CellModelKind, MonodomainConfig, TissueStage};
use cardiotwin_solver::stimulus::Stimulus;
use cardiotwin_solver::{BackendKind, SolverError, TissueSolver};

pub mod prepace;

pub const KIND: &str = "solver";

/// Niederer 2011's stimulus, 50 000 uA/cm^3 for 2 ms.
const STIMULUS_UA_PER_CM3: f64 = 50_000.0;
const STIMULUS_MS: f64 = 2.0;

pub fn param_specs() -> Vec<ParamSpec> {
    let mut specs = vec![
        ParamSpec::string(
            "stage",
            "healthy",
            AppliesAt::Restart,
            "tissue stage: healthy, ischemia (acute, in the anatomy's zone) or infarct (healing scar: border zone and core)",
        ),
        ParamSpec::string(
            "model",
            "ms",
            AppliesAt::Restart,
            "cell model: ms (Mitchell-Schaeffer), tt06 or torord",
        ),
        ParamSpec::i64(
            "beats",
            1,
            "",
            (Some(1.0), Some(1000.0)),
            AppliesAt::Restart,
            "beats to simulate",
        ),
        ParamSpec::f64(
            "bcl_ms",
            600.0,
            "ms",
            (Some(100.0), Some(5000.0)),
            AppliesAt::Restart,
            "basic cycle length",
        ),
        ParamSpec::f64(
            "dt_ms",
            0.05,
            "ms",
            (Some(0.001), Some(0.5)),
            AppliesAt::Restart,
            "time step",
        ),
        ParamSpec::f64(
            "frame_interval_ms",
            1.0,
            "ms",
            (Some(0.1), Some(100.0)),
            AppliesAt::Restart,
            "time between VmFrames (1 ms gives 1 kHz ECGs)",
        ),
        ParamSpec::string(
            "wait_for",
            "ecg",
            AppliesAt::Restart,
            "comma-separated nodes that must be running before the first frame",
        ),
        ParamSpec::string(
            "backend",
            "cpu",
            AppliesAt::Restart,
            "cpu (the f64 reference) or gpu (Vulkan through wgpu: the best adapter there is, a clear error when there is none)",
        ),
        ParamSpec::i64(
            "threads",
            0,
            "",
            (Some(0.0), Some(256.0)),
            AppliesAt::Restart,
            "worker threads, 0 = all cores",
        ),
        ParamSpec::string(
            "ecg",
            "node",
            AppliesAt::Restart,
            "node: publish Vm frames for the ecg node; inline: compute the ECGs here and publish EcgBlocks (for a remote solver)",
        ),
        ParamSpec::f64(
            "conductivity_scale",
            1.0,
            "",
            (Some(0.01), Some(100.0)),
            AppliesAt::NextBeat,
            "multiplies the tissue conductivities (Niederer 2011 values): coarse meshes conduct too slowly or block, and a calibrated scale restores the conduction velocity",
        ),
        ParamSpec::string(
            "cv_calibration",
            "none",
            AppliesAt::Restart,
            "none, or cable: scale the conductivities along and across the fibres until a cable at this spacing conducts as fast as at 0.1 mm (Costa et al. 2013); needed at 1-2 mm, where ToR-ORd tissue otherwise conducts far too slowly or blocks",
        ),
        ParamSpec::f64(
            "duration_ms",
            0.0,
            "ms",
            (Some(0.0), None),
            AppliesAt::Restart,
            "stop the run here (0: beats x bcl_ms); e.g. 450 ms of a 1000 ms beat covers QRS, ST and T",
        ),
        ParamSpec::i64(
            "prepace_beats",
            0,
            "",
            (Some(0.0), Some(1000.0)),
            AppliesAt::Restart,
            "single-cell beats at bcl_ms before the tissue run, cached on disk (the paper: 100); 0 starts from the model's initial state",
        ),
        ParamSpec::string(
            "prepace_cache",
            "",
            AppliesAt::Restart,
            "pre-paced states file (JSON); empty: $CARDIOTWIN_CACHE_DIR, $XDG_CACHE_HOME/cardiotwin or ~/.cache/cardiotwin, prepace-v1.json",
        ),
        ParamSpec::bool(
            "publish_vm",
            true,
            AppliesAt::Restart,
            "publish Vm frames (turn off with ecg = inline to ship only ECGs)",
        ),
    ];
    // The inline ECG takes the ecg node's own parameters.
    specs.extend(cardiotwin_node_ecg::param_specs());
    specs
}

fn stage(name: &str) -> Result<TissueStage, NodeError> {
    match name {
        "healthy" => Ok(TissueStage::Healthy),
        "ischemia" => Ok(TissueStage::AcuteIschemia),
        "infarct" => Ok(TissueStage::Infarct),
        o => Err(NodeError::Input {
            what: "parameter stage".into(),
            reason: format!("{o:?}: expected healthy, ischemia or infarct"),
        }),
    }
}

fn model(name: &str) -> Result<CellModelKind, NodeError> {
    match name {
        "ms" => Ok(CellModelKind::MitchellSchaeffer),
        "tt06" => Ok(CellModelKind::TenTusscher2006),
        "torord" => Ok(CellModelKind::ToRORd),
        o => Err(NodeError::Input {
            what: "parameter model".into(),
            reason: format!("{o:?}: expected ms, tt06 or torord"),
        }),
    }
}

/// One stimulus per distinct activation time of the anatomy's early sites, every beat.
fn stimuli(
    anatomy: &Anatomy,
    config: &MonodomainConfig,
    bcl_ms: f64,
    beats: u32,
) -> Result<Vec<Stimulus>, NodeError> {
    if anatomy.stimulus_cells.is_empty()
        || anatomy.stimulus_cells.len() != anatomy.stimulus_times_ms.len()
    {
        return Err(NodeError::Input {
            what: "Anatomy.stimulus_cells".into(),
            reason: format!(
                "{} cells with {} times: need one time per cell, at least one",
                anatomy.stimulus_cells.len(),
                anatomy.stimulus_times_ms.len()
            ),
        });
    }
    let mut by_time: std::collections::BTreeMap<u32, Vec<u32>> = Default::default();
    for (&c, &t) in anatomy
        .stimulus_cells
        .iter()
        .zip(&anatomy.stimulus_times_ms)
    {
        by_time
            .entry((t.max(0.0) * 1000.0) as u32)
            .or_default()
            .push(c);
    }
    let amplitude = Stimulus::amplitude_from_ua_per_cm3(
        STIMULUS_UA_PER_CM3,
        config.chi_per_mm,
        config.cm_uf_per_cm2,
    );
    Ok(by_time
        .into_iter()
        .map(|(t_us, cells)| Stimulus {
            cells,
            start_ms: f64::from(t_us) / 1000.0,
            duration_ms: STIMULUS_MS,
            amplitude,
            period_ms: bcl_ms,
            beats,
        })
        .collect())
}

/// Where a run's inline ECG comes from: on a device backend `W V` is formed where V is and
/// only one potential per electrode comes back; otherwise V is read back and multiplied here.
#[derive(Debug)]
pub struct InlineEcg {
    on_device: bool,
    potentials: Vec<f64>,
    vm_mv: Vec<f32>,
}

impl InlineEcg {
    /// Hands `stream`'s lead fields to the backend, which keeps them if it can.
    pub fn new(sim: &mut dyn TissueSolver, stream: &EcgStream) -> Result<Self, NodeError> {
        let m = stream.matrix();
        let on_device = sim
            .upload_lead_field(m.weights(), m.rows())
            .map_err(|e| NodeError::Compute(format!("lead fields on the device: {e}")))?;
        if on_device {
            tracing::info!(
                rows = m.rows(),
                "inline ECG on the device: W V formed where V is"
            );
        }
        Ok(Self {
            on_device,
            potentials: vec![0.0; if on_device { m.rows() } else { 0 }],
            vm_mv: Vec::new(),
        })
    }

    /// Whether `W V` is formed on the solver's device.
    pub fn on_device(&self) -> bool {
        self.on_device
    }

    /// One ECG sample at the solver's current time; `vm_mv` is V when the caller has already
    /// read it back (used only where the product is formed here).
    pub fn sample(
        &mut self,
        sim: &mut dyn TissueSolver,
        stream: &mut EcgStream,
        t_ms: f64,
        last: bool,
        vm_mv: Option<&[f32]>,
    ) -> Result<Option<EcgBlock>, NodeError> {
        if self.on_device {
            sim.lead_field_potentials(&mut self.potentials)
                .map_err(compute_error)?;
            return stream.push_potentials(t_ms, &self.potentials, last);
        }
        match vm_mv {
            Some(vm) => stream.push(t_ms, vm, last),
            None => {
                self.vm_mv.resize(sim.len(), 0.0);
                sim.write_vm_mv(&mut self.vm_mv).map_err(compute_error)?;
                stream.push(t_ms, &self.vm_mv, last)
            }
        }
    }
}

/// A failure of the computation (the solver's, on whatever backend) as the node reports it.
fn compute_error(e: impl std::fmt::Display) -> NodeError {
    NodeError::Compute(e.to_string())
}

fn scaled(c: Conductivity, k: f64) -> Conductivity {
    Conductivity {
        fibre_s_per_m: c.fibre_s_per_m * k,
        sheet_s_per_m: c.sheet_s_per_m * k,
        normal_s_per_m: c.normal_s_per_m * k,
    }
}

/// A simulation set up from an anatomy and the solver parameters, ready to run.
#[derive(Debug)]
pub struct SolverRun {
    pub sim: Box<dyn TissueSolver>,
    pub beats: u32,
    pub bcl_ms: f64,
    pub interval_ms: f64,
    /// Where the run stops: `beats x bcl_ms` or the `duration_ms` parameter.
    pub total_ms: f64,
    pub mesh: VoxelMesh,
    /// The conductivities before `conductivity_scale` (after any calibration).
    pub base_conductivity: Conductivity,
}

impl SolverRun {
    /// Builds the simulation; with `prepace_beats` > 0 every (cell type, scenario) class
    /// starts from its pre-paced steady state, taken from (and added to) the on-disk cache.
    pub fn new(anatomy: &Anatomy, p: &ParamStore) -> Result<Self, NodeError> {
        let mesh = mesh_from_anatomy(anatomy).map_err(|e| NodeError::Input {
            what: "anatomy".into(),
            reason: e.to_string(),
        })?;
        let beats = u32::try_from(p.i64("beats")).unwrap_or(1);
        let bcl_ms = p.f64("bcl_ms");
        let kind = model(&p.string("model"))?;
        let dt_ms = p.f64("dt_ms");
        let base = match p.string("cv_calibration").as_str() {
            "none" => Conductivity::NIEDERER_2011,
            "cable" => {
                let started = Instant::now();
                let cal = calibrate_cv(
                    kind,
                    CellType::Endo,
                    Conductivity::NIEDERER_2011,
                    mesh.spacing_mm,
                    dt_ms,
                )
                .map_err(|e| NodeError::Compute(format!("conduction-velocity calibration: {e}")))?;
                tracing::info!(
                    "conductivities x{:.2} along and x{:.2} across the fibres: cables at {} mm conduct at {:.3} / {:.3} m/s as at {} mm ({:.3} / {:.3}); calibrated in {:.1} s",
                    cal.along.scale,
                    cal.across.scale,
                    mesh.spacing_mm,
                    cal.along.cv_m_per_s,
                    cal.across.cv_m_per_s,
                    cal.reference_dx_mm,
                    cal.along.target_m_per_s,
                    cal.across.target_m_per_s,
                    started.elapsed().as_secs_f64()
                );
                cal.apply(Conductivity::NIEDERER_2011)
            }
            o => {
                return Err(NodeError::Input {
                    what: "parameter cv_calibration".into(),
                    reason: format!("{o:?}: expected none or cable"),
                });
            }
        };
        let config = MonodomainConfig {
            conductivity: scaled(base, p.f64("conductivity_scale")),
            dt_ms,
            threads: usize::try_from(p.i64("threads")).unwrap_or(0),
            stage: stage(&p.string("stage"))?,
            ..MonodomainConfig::default()
        };
        let stimuli = stimuli(anatomy, &config, bcl_ms, beats)?;
        let backend: BackendKind =
            p.string("backend")
                .parse()
                .map_err(|e: SolverError| NodeError::Input {
                    what: "parameter backend".into(),
                    reason: e.to_string(),
                })?;
        let mut sim = cardiotwin_solver_gpu::tissue_solver(backend, &mesh, kind, config, stimuli)
            .map_err(compute_error)?;
        let prepace_beats = u32::try_from(p.i64("prepace_beats")).unwrap_or(0);
        if prepace_beats > 0 && kind != CellModelKind::MitchellSchaeffer {
            let path = prepace::cache_path(&p.string("prepace_cache"))?;
            let started = Instant::now();
            let mut cache = prepace::load(&path);
            let before = cache.entries.len();
            sim.start_from_steady_state(&mut cache, bcl_ms, prepace_beats, dt_ms)
                .map_err(|e| NodeError::Compute(format!("pre-pacing: {e}")))?;
            if cache.entries.len() != before {
                prepace::save(&path, &cache)?;
                tracing::info!(
                    "pre-paced {} cell classes ({prepace_beats} beats at {bcl_ms} ms) in {:.1} s, cached in {}",
                    cache.entries.len() - before,
                    started.elapsed().as_secs_f64(),
                    path.display()
                );
            } else {
                tracing::info!("pre-paced states from {}", path.display());
            }
        }
        let duration_ms = p.f64("duration_ms");
        let full_ms = f64::from(beats) * bcl_ms;
        Ok(Self {
            sim,
            beats,
            bcl_ms,
            interval_ms: p.f64("frame_interval_ms"),
            total_ms: if duration_ms > 0.0 {
                duration_ms.min(full_ms)
            } else {
                full_ms
            },
            mesh,
            base_conductivity: base,
        })
    }

    /// A new `conductivity_scale` from the next step on.
    pub fn set_conductivity_scale(&mut self, k: f64) -> Result<(), NodeError> {
        self.sim
            .set_conductivity(&self.mesh, scaled(self.base_conductivity, k))
            .map_err(|e| NodeError::Compute(format!("conductivity_scale {k}: {e}")))
    }

    /// Frames after the one at t = 0.
    pub fn frames(&self) -> u64 {
        (self.total_ms / self.interval_ms).round() as u64
    }

    /// Time steps between two frames.
    pub fn steps_per_frame(&self) -> f64 {
        (self.interval_ms / self.sim.config().dt_ms)
            .round()
            .max(1.0)
    }

    /// The beat (0-based) a sim time falls in.
    pub fn beat_at(&self, t_ms: f64) -> u32 {
        ((t_ms / self.bcl_ms) as u32).min(self.beats - 1)
    }
}

pub fn run(ctx: &mut NodeContext) -> Result<(), NodeError> {
    let mut anatomy_sub = ctx.bus.subscriber::<Anatomy>()?;
    let Some(anatomy) = ctx.wait_latched(&mut anatomy_sub)? else {
        return Ok(());
    };
    let wait_for = ctx.params.list("wait_for");
    let mut run = SolverRun::new(&anatomy, &ctx.params)?;
    let (beats, bcl_ms, interval_ms, total_ms) =
        (run.beats, run.bcl_ms, run.interval_ms, run.total_ms);
    let kind = run.sim.model();
    let cells = run.sim.len();
    let mut inline = match ctx.params.string("ecg").as_str() {
        "node" => None,
        "inline" => match cardiotwin_node_ecg::stream_for_session(ctx)? {
            Some((stream, ecg_pub)) => {
                let source = InlineEcg::new(run.sim.as_mut(), &stream)?;
                Some((stream, ecg_pub, source))
            }
            None => return Ok(()),
        },
        o => {
            return Err(NodeError::Input {
                what: "parameter ecg".into(),
                reason: format!("{o:?}: expected node or inline"),
            });
        }
    };
    let publish_vm = ctx.params.bool("publish_vm");
    let mut vm_pub = ctx.bus.publisher_on::<VmFrame>(
        <VmFrame as cardiotwin_msgs::Message>::TOPIC,
        256 + 4 * cells,
    )?;
    let mut act_pub = ctx.bus.publisher_on::<ActivationMap>(
        <ActivationMap as cardiotwin_msgs::Message>::TOPIC,
        256 + 8 * cells,
    )?;
    tracing::info!(subject = %anatomy.subject_id, cells, model = kind.name(), beats, bcl_ms, "solver ready; waiting for {wait_for:?}");
    if !ctx.wait_for_nodes(&wait_for, NodeState::Running)? {
        return Ok(());
    }
    let frames = run.frames();
    let started = Instant::now();
    let steps_per_frame = run.steps_per_frame();
    let mut new_conductivity = false;
    for k in 0..=frames {
        if ctx.should_stop() {
            tracing::warn!("stopped at {:.1} ms of {total_ms} ms", run.sim.time_ms());
            return Ok(());
        }
        let t = k as f64 * interval_ms;
        run.sim.advance_to(t).map_err(compute_error)?;
        let beat = run.beat_at(t);
        if publish_vm {
            let mut read = Ok(());
            vm_pub.publish_vm_with(t, beat, k == frames, cells, &mut |out| {
                read = run.sim.write_vm_mv(out);
            })?;
            read.map_err(compute_error)?;
        }
        if let Some((stream, ecg_pub, source)) = inline.as_mut() {
            // No V is kept here (a VmFrame takes it straight into shared memory): the source
            // reads what it needs.
            let block = source.sample(run.sim.as_mut(), stream, t, k == frames, None)?;
            if let Some(mut block) = block {
                ecg_pub.publish(&mut block)?;
            }
        }
        let beat_end = k > 0 && (((k as f64) * interval_ms) % bcl_ms).abs() < interval_ms * 0.5;
        if beat_end || k == frames {
            // The beat just completed (at a beat's end `t` already names the next one).
            let done = run.beat_at((t - 0.5 * interval_ms).max(0.0));
            let mut m = ActivationMap {
                header: Header {
                    sim_time_ms: t,
                    ..Header::default()
                },
                beat: done,
                activation_ms: run
                    .sim
                    .activation_times_ms()
                    .map_err(compute_error)?
                    .to_vec(),
                repolarisation_ms: run
                    .sim
                    .repolarisation_times_ms()
                    .map_err(compute_error)?
                    .to_vec(),
            };
            act_pub.publish(&mut m)?;
            // Changes that apply at the next beat take effect here, between two beats.
            if std::mem::take(&mut new_conductivity) && k < frames {
                let scale = ctx.params.f64("conductivity_scale");
                run.set_conductivity_scale(scale)?;
                tracing::info!("conductivity x{scale} from {t} ms (beat {})", done + 1);
            }
        }
        let wall = started.elapsed().as_secs_f64();
        let accepted = ctx.tick(
            || NodeProgress {
                progress: t / total_ms,
                beats_done: beat,
                sim_time_ms: t,
                cell_steps_per_s: (k as f64 * steps_per_frame * cells as f64) / wall.max(1e-9),
                eta_s: if t > 0.0 {
                    wall * (total_ms - t) / t
                } else {
                    f64::NAN
                },
                message: String::new(),
            },
            Duration::from_millis(500),
        )?;
        new_conductivity |= accepted.iter().any(|p| p == "conductivity_scale");
    }
    let wall = started.elapsed().as_secs_f64();
    let rate = (frames as f64 * steps_per_frame * cells as f64) / wall.max(1e-9);
    tracing::info!(
        "simulated {total_ms} ms on {cells} cells in {wall:.2} s ({:.2e} cell-steps/s)",
        rate
    );
    ctx.report(
        NodeState::Done,
        NodeProgress {
            progress: 1.0,
            beats_done: beats,
            sim_time_ms: total_ms,
            cell_steps_per_s: rate,
            eta_s: 0.0,
            message: String::new(),
        },
    )?;
    Ok(())
}
