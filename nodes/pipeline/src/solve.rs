//! The monodomain run of one heart: the solver set up from a mesh and the solver parameters
//! (cell model, conductivities and their calibration, stimuli, backend, pre-pacing), and the
//! ECG formed beside it.

use std::time::Instant;

use cardiotwin_anatomy::StimulatedCells;
use cardiotwin_msgs::{Anatomy, EcgBlock};
use cardiotwin_solver::calibration::calibrate_cv;
use cardiotwin_solver::conductivity::Conductivity;
use cardiotwin_solver::mesh::{CellType, VoxelMesh};
use cardiotwin_solver::monodomain::{CellModelKind, MonodomainConfig, TissueStage};
use cardiotwin_solver::stimulus::Stimulus;
use cardiotwin_solver::{BackendKind, SolverError, Stepping, TissueSolver};

use crate::PipelineError;
use crate::ecg::EcgStream;
use crate::message::mesh_from_anatomy;
use crate::params::SolverParams;
use crate::prepace;

/// The paper's stimulus at the root points (its MonoAlg3D configuration): 120 uA/uF for 2 ms,
/// i.e. 120 mV/ms at Cm = 1 uF/cm^2.
const STIMULUS_UA_PER_UF: f64 = 120.0;
const STIMULUS_MS: f64 = 2.0;

/// A stimulated cell that has not activated this long after its stimulus did not capture.
pub const CAPTURE_WINDOW_MS: f64 = 10.0;

fn stage(name: &str) -> Result<TissueStage, PipelineError> {
    match name {
        "healthy" => Ok(TissueStage::Healthy),
        "ischemia" => Ok(TissueStage::AcuteIschemia),
        "infarct" => Ok(TissueStage::Infarct),
        o => Err(PipelineError::Input {
            what: "parameter stage".into(),
            reason: format!("{o:?}: expected healthy, ischemia or infarct"),
        }),
    }
}

/// The `stepping` parameter ([`Stepping::parse`]); the gpu backend steps every cell every dt.
fn stepping(name: &str, backend: BackendKind) -> Result<Stepping, PipelineError> {
    let stepping = Stepping::parse(name).map_err(|e| PipelineError::Input {
        what: "parameter stepping".into(),
        reason: e.to_string(),
    })?;
    Ok(match backend {
        BackendKind::Gpu => Stepping::Fixed,
        BackendKind::Cpu => stepping,
    })
}

fn model(name: &str) -> Result<CellModelKind, PipelineError> {
    match name {
        "ms" => Ok(CellModelKind::MitchellSchaeffer),
        "tt06" => Ok(CellModelKind::TenTusscher2006),
        "torord" => Ok(CellModelKind::ToRORd),
        o => Err(PipelineError::Input {
            what: "parameter model".into(),
            reason: format!("{o:?}: expected ms, tt06 or torord"),
        }),
    }
}

/// The stimulated cells a received Anatomy carries (the form `Heart::stimulus_cells` gives).
fn stimulated_cells_of(anatomy: &Anatomy) -> StimulatedCells {
    StimulatedCells {
        cells: anatomy.stimulus_cells.clone(),
        times_ms: anatomy.stimulus_times_ms.clone(),
        from_schedule: anatomy
            .stimulus_from_schedule
            .iter()
            .map(|&s| s != 0)
            .collect(),
    }
}

/// One stimulus per distinct (activation time, amplitude) of the anatomy's early sites and
/// schedule, every beat; `amplitude_of` gives each cell's (uA/uF, i.e. mV/ms).
fn stimuli(
    schedule: &StimulatedCells,
    bcl_ms: f64,
    beats: u32,
    amplitude_of: impl Fn(u32, bool) -> f64,
) -> Result<Vec<Stimulus>, PipelineError> {
    if schedule.cells.is_empty() || schedule.cells.len() != schedule.times_ms.len() {
        return Err(PipelineError::Input {
            what: "Anatomy.stimulus_cells".into(),
            reason: format!(
                "{} cells with {} times: need one time per cell, at least one",
                schedule.cells.len(),
                schedule.times_ms.len()
            ),
        });
    }
    if schedule.from_schedule.len() != schedule.cells.len() {
        return Err(PipelineError::Input {
            what: "Anatomy.stimulus_from_schedule".into(),
            reason: format!(
                "{} flags for {} stimulus cells: need one per cell",
                schedule.from_schedule.len(),
                schedule.cells.len()
            ),
        });
    }
    // Keyed by the amplitude's bits: amplitudes are finite, and equal ones share a stimulus.
    let mut groups: std::collections::BTreeMap<(u32, u64), Vec<u32>> = Default::default();
    for ((&c, &t), &scheduled) in schedule
        .cells
        .iter()
        .zip(&schedule.times_ms)
        .zip(&schedule.from_schedule)
    {
        groups
            .entry((
                (t.max(0.0) * 1000.0) as u32,
                amplitude_of(c, scheduled).to_bits(),
            ))
            .or_default()
            .push(c);
    }
    Ok(groups
        .into_iter()
        .map(|((t_us, amplitude), cells)| Stimulus {
            cells,
            start_ms: f64::from(t_us) / 1000.0,
            duration_ms: STIMULUS_MS,
            amplitude: f64::from_bits(amplitude),
            period_ms: bcl_ms,
            beats,
        })
        .collect())
}

/// The stimulus a cell gets, for 2 ms: a root site the paper's 120 uA/uF, since it must drive
/// the tissue around it; a cell of the endocardial schedule the amplitude its steady state was
/// paced with, the model authors' single-cell stimulus (ToR-ORd: 53 uA/uF), since its
/// neighbours are stimulated at nearly the same time and it has almost no sink: at 120 uA/uF
/// such cells overshoot to about +160 mV, which inflates the QRS, masks part of the injury
/// current, and at 1 mm with dt 0.02 ms leaves the physiological range (DTI004, 44 ms into
/// the beat). A healing infarct's cells (core and border zone: INa x0.4, IK1 x0.6, Ito off)
/// get the single-cell amplitude at a root site too: at 120 uA/uF they go non-finite about
/// 33 ms into the beat, fixed step too.
fn stimulus_amplitude(
    mesh: &VoxelMesh,
    stage: TissueStage,
    kind: CellModelKind,
    cell: u32,
    from_schedule: bool,
) -> f64 {
    let in_zone = mesh
        .zone
        .get(cell as usize)
        .is_some_and(|&z| z != cardiotwin_solver::Zone::Healthy);
    if from_schedule || (stage == TissueStage::Infarct && in_zone) {
        cardiotwin_solver::single_cell::pacing_stimulus(kind).0
    } else {
        STIMULUS_UA_PER_UF
    }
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
    pub fn new(sim: &mut dyn TissueSolver, stream: &EcgStream) -> Result<Self, PipelineError> {
        let m = stream.matrix();
        let on_device = sim
            .upload_lead_field(m.weights(), m.rows())
            .map_err(|e| PipelineError::Compute(format!("lead fields on the device: {e}")))?;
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
    ) -> Result<Option<EcgBlock>, PipelineError> {
        if self.on_device {
            sim.lead_field_potentials(&mut self.potentials)
                .map_err(PipelineError::compute)?;
            return stream.push_potentials(t_ms, &self.potentials, last);
        }
        match vm_mv {
            Some(vm) => stream.push(t_ms, vm, last),
            None => {
                self.vm_mv.resize(sim.len(), 0.0);
                sim.write_vm_mv(&mut self.vm_mv)
                    .map_err(PipelineError::compute)?;
                stream.push(t_ms, &self.vm_mv, last)
            }
        }
    }
}

/// Gives the ischemic, border-zone and infarct cells of `mesh` a conductivity of their own:
/// their upstroke differs from healthy tissue's, so at a coarse spacing they need another
/// multiplier to conduct as at the reference spacing (acutely ischemic cells at 2 mm: 0.81 of
/// the healthy one). Before, with the healthy cable's multiplier alone, 223 zone cells of a
/// 2 mm heart never activated. Each zone's cable is calibrated along the fibres with its own
/// cells and the conductivity its cells carry (an infarct's half), and its cells' multipliers
/// are scaled by that calibration over the healthy one.
fn calibrate_zones(
    mesh: &mut VoxelMesh,
    kind: CellModelKind,
    stage: TissueStage,
    tissue: Conductivity,
    healthy: &cardiotwin_solver::calibration::CvCalibration,
    dt_ms: f64,
) -> Result<(), SolverError> {
    use cardiotwin_solver::Zone;
    use cardiotwin_solver::calibration::{CableTissue, calibrate_axis};
    if stage == TissueStage::Healthy {
        return Ok(());
    }
    for zone in [Zone::BorderZone, Zone::InfarctCore] {
        let cells: Vec<usize> = (0..mesh.len()).filter(|&c| mesh.zone[c] == zone).collect();
        let Some(multiplier) = cells
            .iter()
            .map(|&c| f64::from(mesh.conductivity_multiplier[c]))
            .reduce(f64::min)
        else {
            continue;
        };
        let cal = calibrate_axis(
            kind,
            CableTissue {
                cell_type: CellType::Endo,
                zone,
                stage,
            },
            tissue.fibre_s_per_m * multiplier,
            mesh.spacing_mm,
            dt_ms,
            healthy.reference_dx_mm,
        )?;
        let ratio = cal.scale / healthy.along.scale;
        tracing::info!(
            "{zone:?} cells ({} of them, {stage:?}): conductivity x{ratio:.2} over healthy tissue, so their cable at {} mm conducts at {:.3} m/s as at {} mm ({:.3})",
            cells.len(),
            mesh.spacing_mm,
            cal.cv_m_per_s,
            healthy.reference_dx_mm,
            cal.target_m_per_s
        );
        for c in cells {
            mesh.conductivity_multiplier[c] *= ratio as f32;
        }
    }
    Ok(())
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
    /// The stimuli the run was built with (root sites and any endocardial schedule).
    pub stimuli: Vec<Stimulus>,
    /// What a job does when zone cells never activate.
    pub zone_block: ZoneBlock,
}

/// How much of a zone never activated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ZoneSilence {
    pub zone_cells: usize,
    pub silent_cells: usize,
}

/// What a run does when cells of its ischemic or infarcted zone never activate
/// (`[solver] zone_block`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ZoneBlock {
    /// The job fails, naming how many: a zone that blocks shows its injury current in the
    /// wrong place, or not at all.
    Fail,
    /// The job is kept and its result counts them: the paper's protocol, to reproduce its
    /// numbers.
    Report,
}

impl ZoneBlock {
    fn parse(s: &str) -> Result<Self, PipelineError> {
        match s {
            "fail" => Ok(Self::Fail),
            "report" => Ok(Self::Report),
            o => Err(PipelineError::Input {
                what: "parameter zone_block".into(),
                reason: format!("{o:?}: expected fail or report"),
            }),
        }
    }
}

impl SolverRun {
    /// Builds the simulation; with `prepace_beats` > 0 every (cell type, scenario) class
    /// starts from its pre-paced steady state, taken from (and added to) the on-disk cache.
    pub fn new(
        mut mesh: VoxelMesh,
        schedule: &StimulatedCells,
        p: &SolverParams,
    ) -> Result<Self, PipelineError> {
        let beats = u32::try_from(p.beats).unwrap_or(1);
        let bcl_ms = p.bcl_ms;
        let kind = model(&p.model)?;
        let zone_block = ZoneBlock::parse(&p.zone_block)?;
        let dt_ms = p.dt_ms;
        let (tissue, reference_dx_mm) = match p.conductivity.as_str() {
            "paper" => (Conductivity::SMITH_2025, Conductivity::SMITH_2025_DX_MM),
            "niederer" => (
                Conductivity::NIEDERER_2011,
                cardiotwin_solver::calibration::REFERENCE_DX_MM,
            ),
            o => {
                return Err(PipelineError::Input {
                    what: "parameter conductivity".into(),
                    reason: format!("{o:?}: expected paper or niederer"),
                });
            }
        };
        let stage = stage(&p.stage)?;
        let base = match p.cv_calibration.as_str() {
            "none" => tissue,
            "cable" => {
                let started = Instant::now();
                let calibration_error = |e: SolverError| {
                    PipelineError::Compute(format!("conduction-velocity calibration: {e}"))
                };
                let cal = calibrate_cv(
                    kind,
                    CellType::Endo,
                    tissue,
                    mesh.spacing_mm,
                    dt_ms,
                    reference_dx_mm,
                )
                .map_err(calibration_error)?;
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
                calibrate_zones(&mut mesh, kind, stage, tissue, &cal, dt_ms)
                    .map_err(calibration_error)?;
                cal.apply(tissue)
            }
            o => {
                return Err(PipelineError::Input {
                    what: "parameter cv_calibration".into(),
                    reason: format!("{o:?}: expected none or cable"),
                });
            }
        };
        let backend: BackendKind =
            p.backend
                .parse()
                .map_err(|e: SolverError| PipelineError::Input {
                    what: "parameter backend".into(),
                    reason: e.to_string(),
                })?;
        let config = MonodomainConfig {
            conductivity: scaled(base, p.conductivity_scale),
            dt_ms,
            threads: usize::try_from(p.threads).unwrap_or(0),
            stage,
            stepping: stepping(&p.stepping, backend)?,
            ..MonodomainConfig::default()
        };
        let stimuli = stimuli(schedule, bcl_ms, beats, |c, scheduled| {
            stimulus_amplitude(&mesh, stage, kind, c, scheduled)
        })?;
        let mut sim =
            cardiotwin_solver_gpu::tissue_solver(backend, &mesh, kind, config, stimuli.clone())
                .map_err(PipelineError::compute)?;
        let prepace_beats = u32::try_from(p.prepace_beats).unwrap_or(0);
        if prepace_beats > 0 && kind != CellModelKind::MitchellSchaeffer {
            let path = prepace::cache_path(&p.prepace_cache)?;
            let started = Instant::now();
            let mut cache = prepace::load(&path);
            let before = cache.entries.len();
            sim.start_from_steady_state(&mut cache, bcl_ms, prepace_beats, dt_ms)
                .map_err(|e| PipelineError::Compute(format!("pre-pacing: {e}")))?;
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
        let duration_ms = p.duration_ms;
        let full_ms = f64::from(beats) * bcl_ms;
        Ok(Self {
            sim,
            beats,
            bcl_ms,
            interval_ms: p.frame_interval_ms,
            total_ms: if duration_ms > 0.0 {
                duration_ms.min(full_ms)
            } else {
                full_ms
            },
            mesh,
            base_conductivity: base,
            stimuli,
            zone_block,
        })
    }

    /// The run of a received Anatomy: its mesh and its stimulus schedule.
    pub fn from_anatomy(anatomy: &Anatomy, p: &SolverParams) -> Result<Self, PipelineError> {
        let mesh = mesh_from_anatomy(anatomy)?;
        Self::new(mesh, &stimulated_cells_of(anatomy), p)
    }

    /// Ischemic or infarcted cells that never activated in the last beat simulated; `None`
    /// when every zone cell did, or there is no zone.
    fn zone_silence(&mut self) -> Result<Option<ZoneSilence>, PipelineError> {
        let beat_start = f64::from(self.beat_at(self.total_ms)) * self.bcl_ms;
        let activation = self
            .sim
            .activation_times_ms()
            .map_err(PipelineError::compute)?;
        let (mut zone_cells, mut silent_cells) = (0, 0);
        for (c, z) in self.mesh.zone.iter().enumerate() {
            if *z == cardiotwin_solver::Zone::Healthy {
                continue;
            }
            zone_cells += 1;
            let a = f64::from(activation.get(c).copied().unwrap_or(f32::NAN));
            if a.is_nan() || a < beat_start {
                silent_cells += 1;
            }
        }
        Ok((silent_cells > 0).then_some(ZoneSilence {
            zone_cells,
            silent_cells,
        }))
    }

    /// [`Self::zone_silence`] under the run's [`ZoneBlock`] rule: `Ok(None)` when the whole
    /// zone activated, `Ok(Some)` when it did not and the rule keeps the run (`report`), an
    /// error naming the count and the spacing when the rule is `fail`.
    pub fn check_zone(&mut self) -> Result<Option<ZoneSilence>, PipelineError> {
        let Some(silence) = self.zone_silence()? else {
            return Ok(None);
        };
        match self.zone_block {
            ZoneBlock::Report => Ok(Some(silence)),
            ZoneBlock::Fail => Err(PipelineError::Compute(format!(
                "{} of the {} zone cells never activated in the last beat: the zone blocks at {} mm (cv_calibration = \"cable\" calibrates zone tissue; [solver] zone_block = \"report\" keeps such a run)",
                silence.silent_cells, silence.zone_cells, self.mesh.spacing_mm
            ))),
        }
    }

    /// Stimulated cells that did not capture in the last beat simulated: not activated within
    /// [`CAPTURE_WINDOW_MS`] of their stimulus (a cell reached earlier by the front counts as
    /// captured). Each with its stimulus time in the beat, ms.
    pub fn uncaptured_cells(&mut self) -> Result<Vec<(u32, f64)>, PipelineError> {
        let beat_start = f64::from(self.beat_at(self.total_ms)) * self.bcl_ms;
        let activation = self
            .sim
            .activation_times_ms()
            .map_err(PipelineError::compute)?;
        let mut out = Vec::new();
        for s in &self.stimuli {
            // A stimulus the run stopped before (or within the window of) proves nothing.
            if beat_start + s.start_ms + CAPTURE_WINDOW_MS > self.total_ms {
                continue;
            }
            for &c in &s.cells {
                let a = f64::from(activation.get(c as usize).copied().unwrap_or(f32::NAN));
                if !(a.is_finite()
                    && a >= beat_start
                    && a <= beat_start + s.start_ms + CAPTURE_WINDOW_MS)
                {
                    out.push((c, s.start_ms));
                }
            }
        }
        Ok(out)
    }

    /// A new `conductivity_scale` from the next step on.
    pub fn set_conductivity_scale(&mut self, k: f64) -> Result<(), PipelineError> {
        self.sim
            .set_conductivity(&self.mesh, scaled(self.base_conductivity, k))
            .map_err(|e| PipelineError::Compute(format!("conductivity_scale {k}: {e}")))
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

#[cfg(test)]
mod tests {
    use super::*;
    use cardiotwin_solver::Zone;

    #[test]
    fn root_sites_get_the_papers_stimulus_and_scheduled_or_infarct_cells_their_pacing_one() {
        let mut mesh = VoxelMesh::cuboid(1.0, [4, 1, 1]).expect("mesh");
        mesh.zone[1] = Zone::BorderZone;
        mesh.zone[2] = Zone::InfarctCore;
        let schedule = StimulatedCells {
            cells: vec![0, 1, 2, 3],
            times_ms: vec![0.0, 0.0, 5.0, 9.0],
            from_schedule: vec![false, false, false, true],
        };
        let (single_cell, _) =
            cardiotwin_solver::single_cell::pacing_stimulus(CellModelKind::ToRORd);
        let run = |stage| {
            let stimuli = stimuli(&schedule, 1000.0, 1, |c, scheduled| {
                stimulus_amplitude(&mesh, stage, CellModelKind::ToRORd, c, scheduled)
            })
            .expect("stimuli");
            assert!(stimuli.iter().all(|s| !s.cells.is_empty()));
            assert!(stimuli.iter().all(|s| s.duration_ms == STIMULUS_MS));
            let mut seen: Vec<(u32, f64, f64)> = stimuli
                .iter()
                .flat_map(|s| s.cells.iter().map(|&c| (c, s.start_ms, s.amplitude)))
                .collect();
            seen.sort_by_key(|v| v.0);
            seen
        };
        assert_eq!(
            run(TissueStage::Infarct),
            vec![
                (0, 0.0, STIMULUS_UA_PER_UF),
                (1, 0.0, single_cell),
                (2, 5.0, single_cell),
                (3, 9.0, single_cell),
            ]
        );
        // Acute ischemia keeps the root sites' stimulus in the zone.
        assert_eq!(
            run(TissueStage::AcuteIschemia),
            vec![
                (0, 0.0, STIMULUS_UA_PER_UF),
                (1, 0.0, STIMULUS_UA_PER_UF),
                (2, 5.0, STIMULUS_UA_PER_UF),
                (3, 9.0, single_cell),
            ]
        );
        // A schedule flag missing is named, not guessed.
        let short = StimulatedCells {
            from_schedule: vec![false],
            ..schedule.clone()
        };
        let e = stimuli(&short, 1000.0, 1, |_, _| 1.0)
            .expect_err("flags shorter than cells")
            .to_string();
        assert!(e.contains("Anatomy.stimulus_from_schedule"), "{e}");
    }
}
