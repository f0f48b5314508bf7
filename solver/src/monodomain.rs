//! The monodomain time loop: `chi Cm dV/dt = div(sigma grad V) - chi (I_ion + I_stim)`, split
//! (Godunov) into a cell-ODE step then a diffusion step per dt. Activation and repolarisation
//! times are tracked per cell during the run.

use std::sync::Arc;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::conductivity::Conductivity;
use crate::diffusion::{CHUNK, CgWorkspace, DiffusionOperator, DiffusionScheme};
use crate::error::SolverError;
use crate::ionic::{
    CellCondition, CellModel, LANES, MAX_STATES, MitchellSchaeffer, STATE_FLOOR, SoaStates,
    TenTusscher2006, ToRORd,
};
use crate::mesh::{CellType, VoxelMesh, Zone};
use crate::multirate::{BlockInputs, CellOrder, MultiRateTissue, StepCounts, Stepping};
use crate::stimulus::Stimulus;

/// Which cell model a tissue runs. In tissue the cell type of each cell comes from
/// `mesh.cell_type`; [`CellSpec`] pairs a model with one cell type for single-cell runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum CellModelKind {
    MitchellSchaeffer,
    TenTusscher2006,
    ToRORd,
}

impl CellModelKind {
    pub fn name(self) -> &'static str {
        match self {
            Self::MitchellSchaeffer => "ms",
            Self::TenTusscher2006 => "tt06",
            Self::ToRORd => "torord",
        }
    }

    /// The model's largest stable dt ([`CellModel::max_dt_ms`]).
    pub fn max_dt_ms(self) -> f64 {
        match self {
            Self::MitchellSchaeffer => MitchellSchaeffer::default().max_dt_ms(),
            Self::TenTusscher2006 => TenTusscher2006.max_dt_ms(),
            Self::ToRORd => ToRORd.max_dt_ms(),
        }
    }
}

/// Steps between two flushes of tiny cell-state values (see [`STATE_FLOOR`]).
pub const FLUSH_EVERY_STEPS: u64 = 64;

/// `DiffusionScheme::Auto` takes up to this many explicit substeps per step (each a single
/// sparse product); beyond, backward Euler with conjugate gradients is cheaper.
pub const MAX_EXPLICIT_SUBSTEPS: u32 = 4;

/// Disease stage of the whole tissue; with the mesh zones it picks each cell's [`CellCondition`]:
/// in acute ischemia the border zone and core are both ischemic (paper, Methods).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
pub enum TissueStage {
    #[default]
    Healthy,
    AcuteIschemia,
    Infarct,
}

impl TissueStage {
    pub fn condition(self, zone: Zone) -> CellCondition {
        match (self, zone) {
            (_, Zone::Healthy) | (Self::Healthy, _) => CellCondition::Healthy,
            (Self::AcuteIschemia, _) => CellCondition::Ischemia,
            (Self::Infarct, Zone::BorderZone) => CellCondition::BorderZone,
            (Self::Infarct, Zone::InfarctCore) => CellCondition::Infarct,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MonodomainConfig {
    pub dt_ms: f64,
    /// Surface-to-volume ratio.
    pub chi_per_mm: f64,
    pub cm_uf_per_cm2: f64,
    pub conductivity: Conductivity,
    pub diffusion: DiffusionScheme,
    /// Upward crossing that defines activation (default 0 mV, as Niederer 2011).
    pub activation_threshold_mv: f64,
    pub stage: TissueStage,
    /// Worker threads of a pool owned by the simulation; 0 uses rayon's global pool.
    /// Results are bitwise identical for any thread count (fixed-order reductions).
    pub threads: usize,
    /// Every cell every dt (the reference), or multi-rate cell steps.
    #[serde(default)]
    pub stepping: Stepping,
}

impl Default for MonodomainConfig {
    /// The Niederer 2011 benchmark values.
    fn default() -> Self {
        Self {
            dt_ms: 0.05,
            chi_per_mm: 140.0,
            cm_uf_per_cm2: 1.0,
            conductivity: Conductivity::NIEDERER_2011,
            diffusion: DiffusionScheme::Auto,
            activation_threshold_mv: 0.0,
            stage: TissueStage::Healthy,
            threads: 0,
            stepping: Stepping::Fixed,
        }
    }
}

/// Per-cell bookkeeping for activation and APD90 repolarisation.
#[derive(Debug, Clone, Copy)]
struct Track {
    v_prev: f64,
    /// Lowest V since the last repolarisation: the resting level of the next beat.
    v_min: f32,
    v_peak: f32,
    depolarised: bool,
}

/// A cell model with its per-cell parameter index and state.
#[derive(Debug, Clone)]
struct Tissue<M: CellModel> {
    model: M,
    params: Vec<M::Params>,
    keys: Vec<(CellType, CellCondition)>,
    param_index: Vec<u8>,
    iks: Vec<f32>,
    states: SoaStates,
    table: M::Table,
    /// With multi-rate stepping, `param_index`, `iks` and `states` are in its cell layout
    /// (position `p` holds mesh cell `order[p]`); otherwise in mesh order.
    multirate: Option<MultiRateTissue<M::Table>>,
}

impl<M: CellModel> Tissue<M> {
    fn new(
        model: M,
        mesh: &VoxelMesh,
        stage: TissueStage,
        dt_ms: f64,
        stepping: Stepping,
        v: &mut [f64],
    ) -> Self {
        let (keys, mut param_index) = classify_cells(mesh, stage);
        let mut iks = mesh.iks_scale.clone();
        let multirate = match stepping {
            Stepping::Fixed => None,
            Stepping::MultiRate(scheme) => {
                let k = scheme.coarse_steps(model.max_coarse_dt_ms(), dt_ms);
                (k > 1).then(|| {
                    let cells = CellOrder::morton(mesh);
                    let mut p = param_index.clone();
                    cells.gather(&param_index, &mut p);
                    param_index = p;
                    let mut x = iks.clone();
                    cells.gather(&iks, &mut x);
                    iks = x;
                    let table = model.table(dt_ms * f64::from(k));
                    let still = (dt_ms * f64::from(2 * k) <= model.max_coarse_dt_ms())
                        .then(|| model.table(dt_ms * f64::from(2 * k)));
                    MultiRateTissue::new(cells, scheme, k, table, still)
                })
            }
        };
        let params: Vec<M::Params> = keys.iter().map(|&(t, s)| model.params(t, s)).collect();
        let mut states = SoaStates::new(mesh.len(), M::N_STATES);
        let mut y = [0.0; MAX_STATES];
        for p in 0..mesh.len() {
            model.initial_state(&params[param_index[p] as usize], &mut y);
            let c = multirate.as_ref().map_or(p, |m| m.cells.order[p] as usize);
            v[c] = y[0];
            states.set_cell(p, &y);
        }
        Self {
            params,
            keys,
            param_index,
            iks,
            states,
            table: model.table(dt_ms),
            model,
            multirate,
        }
    }

    /// Position of mesh cell `c` in the state arrays.
    fn position(&self, c: usize) -> usize {
        self.multirate
            .as_ref()
            .map_or(c, |m| m.cells.position[c] as usize)
    }

    /// Overwrites every cell of (cell type, condition) with the state `y` (e.g. a cached
    /// pre-paced steady state).
    fn set_state(&mut self, key: (CellType, CellCondition), y: &[f64], v: &mut [f64]) -> usize {
        let Some(idx) = self.keys.iter().position(|k| *k == key) else {
            return 0;
        };
        let mut count = 0;
        for p in 0..self.param_index.len() {
            if self.param_index[p] as usize == idx {
                let c = self
                    .multirate
                    .as_ref()
                    .map_or(p, |m| m.cells.order[p] as usize);
                v[c] = y[0];
                self.states.set_cell(p, y);
                count += 1;
            }
        }
        if let Some(m) = self.multirate.as_mut() {
            m.reset();
        }
        count
    }

    /// One step of every cell's ODE; `any_stim` false: `stim` is zero everywhere.
    fn ode_step(
        &mut self,
        v: &mut [f64],
        stim: &[f64],
        any_stim: bool,
        dt_ms: f64,
        step_index: u64,
    ) {
        if let Some(m) = self.multirate.as_mut() {
            let block_len = self.states.block_len();
            let inputs = BlockInputs {
                model: &self.model,
                table: &self.table,
                params: &self.params,
                param_index: &self.param_index,
                iks: &self.iks,
                states: &mut self.states.data,
                block_len,
            };
            m.step(inputs, v, any_stim.then_some(stim), dt_ms, step_index);
            return;
        }
        let bl = self.states.block_len();
        let model = &self.model;
        let params = &self.params;
        let table = &self.table;
        self.states
            .data
            .par_chunks_mut(bl)
            .zip(v.par_chunks_mut(LANES))
            .zip(stim.par_chunks(LANES))
            .zip(
                self.param_index
                    .par_chunks(LANES)
                    .zip(self.iks.par_chunks(LANES)),
            )
            .for_each(|(((block, vb), sb), (pb, ib))| {
                model.step_block(table, params, pb, ib, vb, sb, block, dt_ms);
            });
    }

    /// Zeroes state values below [`STATE_FLOOR`] before they turn subnormal: at least 10 000
    /// steps of decay separate the floor from the subnormal range, so a pass every
    /// [`FLUSH_EVERY_STEPS`] steps keeps every value out of it.
    fn flush_tiny_states(&mut self) {
        self.states.data.par_chunks_mut(1 << 14).for_each(|chunk| {
            for x in chunk {
                if x.abs() < STATE_FLOOR {
                    *x = 0.0;
                }
            }
        });
    }

    fn cell_state(&self, c: usize, v: f64, y: &mut [f64]) {
        y[0] = v;
        self.states.get_cell(self.position(c), y);
    }
}

#[derive(Debug, Clone)]
enum AnyTissue {
    Ms(Tissue<MitchellSchaeffer>),
    Tt(Tissue<TenTusscher2006>),
    Tor(Tissue<ToRORd>),
}

macro_rules! with_tissue {
    ($self:expr, $t:ident => $body:expr) => {
        match $self {
            AnyTissue::Ms($t) => $body,
            AnyTissue::Tt($t) => $body,
            AnyTissue::Tor($t) => $body,
        }
    };
}

impl AnyTissue {
    /// Lets quiet cells take their diffusion in coarse steps where the operator allows it:
    /// one explicit substep per step, and one step of the coarse dt within 90% of the
    /// stability limit.
    fn couple_diffusion(&mut self, op: &DiffusionOperator, substeps: u32, dt_ms: f64) {
        with_tissue!(self, t => if let Some(m) = t.multirate.as_mut() {
            let stable = |steps: u32| dt_ms * f64::from(steps) <= 0.9 * op.max_stable_dt_ms();
            m.coarse_diffusion = substeps == 1 && stable(m.coarse_steps);
            m.still_diffusion = !m.coarse_diffusion || stable(2 * m.coarse_steps);
        });
    }

    /// Per mesh cell, the steps of dt its diffusion row takes this step, when quiet cells
    /// take coarse diffusion steps.
    fn row_steps(&self) -> Option<&[u8]> {
        with_tissue!(self, t => t
            .multirate
            .as_ref()
            .filter(|m| m.coarse_diffusion)
            .map(|m| m.row_steps.as_slice()))
    }
}

/// What every backend refuses before building anything: an invalid mesh, a dt that is not
/// finite and positive or exceeds the cell model's stable step, a threshold that is not
/// finite, a stimulus that is not finite or names a cell outside the mesh.
pub fn check_setup(
    mesh: &VoxelMesh,
    model: CellModelKind,
    config: &MonodomainConfig,
    stimuli: &[Stimulus],
) -> Result<(), SolverError> {
    mesh.validate()?;
    if !(config.dt_ms.is_finite() && config.dt_ms > 0.0) {
        return Err(SolverError::Parameter {
            name: "dt_ms",
            value: config.dt_ms,
            expected: "finite and > 0",
        });
    }
    if config.dt_ms > model.max_dt_ms() {
        return Err(SolverError::Parameter {
            name: "dt_ms",
            value: config.dt_ms,
            expected: "at most the cell model's stable step (see CellModel::max_dt_ms)",
        });
    }
    if !config.activation_threshold_mv.is_finite() {
        return Err(SolverError::Parameter {
            name: "activation_threshold_mv",
            value: config.activation_threshold_mv,
            expected: "finite",
        });
    }
    for (i, s) in stimuli.iter().enumerate() {
        s.validate(i, mesh.len())?;
    }
    if let Stepping::MultiRate(m) = &config.stepping {
        m.validate()?;
    }
    Ok(())
}

/// A live conductivity change of a simulation of `cells` cells built on `mesh` with
/// `config`: the new configuration and diffusion operator (refusing another mesh).
pub fn reconfigure(
    config: &MonodomainConfig,
    cells: usize,
    mesh: &VoxelMesh,
    conductivity: Conductivity,
) -> Result<(MonodomainConfig, DiffusionOperator), SolverError> {
    if mesh.len() != cells {
        return Err(SolverError::Parameter {
            name: "mesh",
            value: mesh.len() as f64,
            expected: "the mesh the simulation was built on",
        });
    }
    let mut config = config.clone();
    config.conductivity = conductivity;
    let op = DiffusionOperator::new(mesh, &conductivity, config.chi_per_mm, config.cm_uf_per_cm2)?;
    Ok((config, op))
}

/// The distinct (cell type, condition) classes of a tissue in order of first appearance, and
/// each cell's index into them: one parameter set per class.
pub fn classify_cells(
    mesh: &VoxelMesh,
    stage: TissueStage,
) -> (Vec<(CellType, CellCondition)>, Vec<u8>) {
    let mut keys: Vec<(CellType, CellCondition)> = Vec::new();
    let mut param_index = Vec::with_capacity(mesh.len());
    for c in 0..mesh.len() {
        let key = (mesh.cell_type[c], stage.condition(mesh.zone[c]));
        let idx = keys.iter().position(|k| *k == key).unwrap_or_else(|| {
            keys.push(key);
            keys.len() - 1
        });
        param_index.push(idx as u8);
    }
    (keys, param_index)
}

/// Equal forward-Euler substeps of a step of `dt_ms`, each below 90% of the operator's
/// stability limit.
pub fn explicit_substeps(dt_ms: f64, op: &DiffusionOperator) -> u64 {
    (dt_ms / (0.9 * op.max_stable_dt_ms())).ceil().max(1.0) as u64
}

/// Explicit substeps per step for the scheme and operator (0: implicit).
fn substeps_for(config: &MonodomainConfig, op: &DiffusionOperator) -> Result<u32, SolverError> {
    Ok(match config.diffusion {
        DiffusionScheme::Explicit => {
            op.check_explicit(config.dt_ms)?;
            1
        }
        DiffusionScheme::Implicit => 0,
        DiffusionScheme::Auto => {
            let k = explicit_substeps(config.dt_ms, op);
            if k <= u64::from(MAX_EXPLICIT_SUBSTEPS) {
                k as u32
            } else {
                0
            }
        }
    })
}

/// A running monodomain simulation on one mesh.
#[derive(Debug)]
pub struct Simulation {
    config: MonodomainConfig,
    kind: CellModelKind,
    /// Explicit diffusion substeps per step; 0 = implicit.
    substeps: u32,
    op: DiffusionOperator,
    tissue: AnyTissue,
    stimuli: Vec<Stimulus>,
    v: Vec<f64>,
    stim: Vec<f64>,
    scratch: Vec<f64>,
    cg: CgWorkspace,
    track: Vec<Track>,
    activation_ms: Vec<f32>,
    repolarisation_ms: Vec<f32>,
    steps: u64,
    t0_ms: f64,
    pool: Option<Arc<rayon::ThreadPool>>,
}

impl Simulation {
    pub fn new(
        mesh: &VoxelMesh,
        model: CellModelKind,
        config: MonodomainConfig,
        stimuli: Vec<Stimulus>,
    ) -> Result<Self, SolverError> {
        check_setup(mesh, model, &config, &stimuli)?;
        let n = mesh.len();
        let pool = if config.threads > 0 {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(config.threads)
                .build()
                .map_err(|e| SolverError::ThreadPool {
                    threads: config.threads,
                    reason: e.to_string(),
                })?;
            Some(Arc::new(pool))
        } else {
            None
        };
        let build = || -> Result<(DiffusionOperator, AnyTissue, Vec<f64>), SolverError> {
            let op = DiffusionOperator::new(
                mesh,
                &config.conductivity,
                config.chi_per_mm,
                config.cm_uf_per_cm2,
            )?;
            let mut v = vec![0.0; n];
            let tissue = match model {
                CellModelKind::MitchellSchaeffer => AnyTissue::Ms(Tissue::new(
                    MitchellSchaeffer::default(),
                    mesh,
                    config.stage,
                    config.dt_ms,
                    config.stepping,
                    &mut v,
                )),
                CellModelKind::TenTusscher2006 => AnyTissue::Tt(Tissue::new(
                    TenTusscher2006,
                    mesh,
                    config.stage,
                    config.dt_ms,
                    config.stepping,
                    &mut v,
                )),
                CellModelKind::ToRORd => AnyTissue::Tor(Tissue::new(
                    ToRORd,
                    mesh,
                    config.stage,
                    config.dt_ms,
                    config.stepping,
                    &mut v,
                )),
            };
            Ok((op, tissue, v))
        };
        let (op, tissue, v) = match &pool {
            Some(p) => p.install(build)?,
            None => build()?,
        };
        let substeps = substeps_for(&config, &op)?;
        let mut tissue = tissue;
        tissue.couple_diffusion(&op, substeps, config.dt_ms);
        let track = v
            .iter()
            .map(|&x| Track {
                v_prev: x,
                v_min: x as f32,
                v_peak: x as f32,
                depolarised: false,
            })
            .collect();
        Ok(Self {
            substeps,
            kind: model,
            op,
            tissue,
            stimuli,
            stim: vec![0.0; n],
            scratch: vec![0.0; n],
            cg: CgWorkspace::new(n),
            track,
            activation_ms: vec![f32::NAN; n],
            repolarisation_ms: vec![f32::NAN; n],
            v,
            steps: 0,
            t0_ms: 0.0,
            pool,
            config,
        })
    }

    /// Sets every cell of this cell type and condition to state `y` (V first, mV), e.g. a
    /// pre-paced steady state; returns how many cells were set. Call before the first step.
    pub fn set_cell_state(
        &mut self,
        cell_type: CellType,
        condition: CellCondition,
        y: &[f64],
    ) -> Result<usize, SolverError> {
        let expected = self.n_states();
        if y.len() != expected {
            return Err(SolverError::StateLength {
                got: y.len(),
                expected,
            });
        }
        let v = &mut self.v;
        let count = with_tissue!(&mut self.tissue, t => t.set_state((cell_type, condition), y, v));
        for (tr, &x) in self.track.iter_mut().zip(&self.v) {
            *tr = Track {
                v_prev: x,
                v_min: x as f32,
                v_peak: x as f32,
                depolarised: false,
            };
        }
        Ok(count)
    }

    /// Block updates so far, with multi-rate stepping (None: every cell steps every dt).
    pub fn step_counts(&self) -> Option<StepCounts> {
        with_tissue!(&self.tissue, t => t.multirate.as_ref().map(|m| m.counts()))
    }

    pub fn n_states(&self) -> usize {
        with_tissue!(&self.tissue, t => t.states.n_states)
    }

    /// Bytes per cell of the time loop's arrays (states, V, bookkeeping, operator rows).
    pub fn bytes_per_cell(&self) -> f64 {
        let n = self.len().max(1) as f64;
        let states = with_tissue!(&self.tissue, t => t.states.data.len() * 8 + t.param_index.len() + t.iks.len() * 4);
        let per_cell_arrays =
            self.len() * (8 * 3 + std::mem::size_of::<Track>() + 4 * 2) + self.cg.r.len() * 8 * 4;
        let op = self.op.nnz() * 12 + self.op.len() * 12;
        (states + per_cell_arrays + op) as f64 / n
    }

    /// Full state of cell `c` (V first), for inspection and tests.
    pub fn cell_state(&self, c: usize, y: &mut [f64]) {
        let v = self.v[c];
        with_tissue!(&self.tissue, t => t.cell_state(c, v, y));
    }

    /// The distinct (cell type, condition) classes present in the tissue.
    pub fn cell_classes(&self) -> Vec<(CellType, CellCondition)> {
        with_tissue!(&self.tissue, t => t.keys.clone())
    }

    pub fn model(&self) -> CellModelKind {
        self.kind
    }

    /// Worker threads the time loop uses.
    pub fn threads(&self) -> usize {
        match &self.pool {
            Some(p) => p.current_num_threads(),
            None => rayon::current_num_threads(),
        }
    }

    pub fn config(&self) -> &MonodomainConfig {
        &self.config
    }

    /// Whether diffusion runs explicitly (`Auto` resolved at construction).
    pub fn is_explicit(&self) -> bool {
        self.substeps > 0
    }

    /// Explicit diffusion substeps per time step (0 when implicit).
    pub fn diffusion_substeps(&self) -> u32 {
        self.substeps
    }

    pub fn operator(&self) -> &DiffusionOperator {
        &self.op
    }

    /// Iterations of the last conjugate-gradient solve (0 when explicit).
    pub fn last_cg_iterations(&self) -> usize {
        self.cg.last_iterations
    }

    pub fn time_ms(&self) -> f64 {
        self.t0_ms + self.steps as f64 * self.config.dt_ms
    }

    pub fn steps(&self) -> u64 {
        self.steps
    }

    pub fn len(&self) -> usize {
        self.v.len()
    }

    pub fn is_empty(&self) -> bool {
        self.v.is_empty()
    }

    /// Membrane potential (mV) of every cell.
    pub fn vm_mv(&self) -> &[f64] {
        &self.v
    }

    /// Writes V (mV) into `out` in one pass; writes `min(out.len(), len())` cells.
    pub fn write_vm_mv(&self, out: &mut [f32]) {
        let mut run = || {
            out.par_chunks_mut(CHUNK)
                .zip(self.v.par_chunks(CHUNK))
                .for_each(|(o, v)| {
                    for (oi, vi) in o.iter_mut().zip(v) {
                        *oi = *vi as f32;
                    }
                })
        };
        match &self.pool {
            Some(p) => p.install(run),
            None => run(),
        }
    }

    /// Time (ms) of the most recent upstroke through the activation threshold, linearly
    /// interpolated within the step; NaN where the cell has not activated yet.
    pub fn activation_times_ms(&self) -> &[f32] {
        &self.activation_ms
    }

    /// Time (ms) at which the most recent action potential fell below 90% repolarisation
    /// (`V_peak - 0.9 (V_peak - V_rest)`, rest = lowest V before the upstroke); NaN until then.
    pub fn repolarisation_times_ms(&self) -> &[f32] {
        &self.repolarisation_ms
    }

    /// Changes the tissue conductivities from the next step on (a live parameter change):
    /// rebuilds the diffusion operator on `mesh`, the mesh the simulation was built on, and
    /// picks the explicit substeps again (refusing, as at start, a step that would diverge).
    pub fn set_conductivity(
        &mut self,
        mesh: &VoxelMesh,
        conductivity: Conductivity,
    ) -> Result<(), SolverError> {
        let (config, op) = reconfigure(&self.config, self.len(), mesh, conductivity)?;
        self.substeps = substeps_for(&config, &op)?;
        self.tissue
            .couple_diffusion(&op, self.substeps, config.dt_ms);
        self.op = op;
        self.config = config;
        Ok(())
    }

    /// Advances one dt: cell ODEs (with stimulus), then diffusion, then activation tracking.
    pub fn step(&mut self) -> Result<(), SolverError> {
        match self.pool.clone() {
            Some(p) => p.install(|| self.step_inner()),
            None => self.step_inner(),
        }
    }

    /// Steps until `time_ms() >= t_ms` (to within half a step).
    pub fn advance_to(&mut self, t_ms: f64) -> Result<(), SolverError> {
        let dt = self.config.dt_ms;
        let run = |s: &mut Self| -> Result<(), SolverError> {
            while s.time_ms() + 0.5 * dt < t_ms {
                s.step_inner()?;
            }
            Ok(())
        };
        match self.pool.clone() {
            Some(p) => p.install(|| run(self)),
            None => run(self),
        }
    }

    fn step_inner(&mut self) -> Result<(), SolverError> {
        let dt = self.config.dt_ms;
        let t0 = self.time_ms();
        let mut any_stim = false;
        for s in &self.stimuli {
            let a = s.mean_amplitude(t0, dt);
            if a != 0.0 {
                any_stim = true;
                for &c in &s.cells {
                    self.stim[c as usize] += a;
                }
            }
        }
        let (v, stim) = (&mut self.v, &self.stim);
        let step_index = self.steps;
        with_tissue!(&mut self.tissue, t => t.ode_step(v, stim, any_stim, dt, step_index));
        if self.steps.is_multiple_of(FLUSH_EVERY_STEPS) {
            with_tissue!(&mut self.tissue, t => t.flush_tiny_states());
        }
        if any_stim {
            for s in &self.stimuli {
                for &c in &s.cells {
                    self.stim[c as usize] = 0.0;
                }
            }
        }
        if let Some(steps) = self.tissue.row_steps() {
            self.op
                .explicit_step_per_row(&mut self.v, &mut self.scratch, dt, steps);
        } else if self.substeps > 0 {
            let sub = dt / f64::from(self.substeps);
            for _ in 0..self.substeps {
                self.op.explicit_step(&mut self.v, &mut self.scratch, sub)?;
            }
        } else {
            self.op.implicit_step(&mut self.v, &mut self.cg, dt)?;
        }
        self.steps += 1;
        self.track_events(t0, dt)
    }

    fn track_events(&mut self, t0: f64, dt: f64) -> Result<(), SolverError> {
        let thr = self.config.activation_threshold_mv;
        // A quiet cell between its coarse updates kept its V this step (no ODE update, no
        // diffusion row): nothing to track, exactly.
        let row_steps = self.tissue.row_steps();
        let bad = self
            .v
            .par_chunks(CHUNK)
            .zip(self.track.par_chunks_mut(CHUNK))
            .zip(
                self.activation_ms
                    .par_chunks_mut(CHUNK)
                    .zip(self.repolarisation_ms.par_chunks_mut(CHUNK)),
            )
            .enumerate()
            .filter_map(|(k, ((vc, tc), (ac, rc)))| {
                let mut first_bad = None;
                let steps = row_steps.map(|s| &s[k * CHUNK..k * CHUNK + vc.len()]);
                for i in 0..vc.len() {
                    if steps.is_some_and(|s| s[i] == 0) {
                        continue;
                    }
                    let v = vc[i];
                    if !v.is_finite() {
                        first_bad.get_or_insert(k * CHUNK + i);
                        continue;
                    }
                    let tr = &mut tc[i];
                    let vp = tr.v_prev;
                    if !tr.depolarised {
                        if vp < thr && v >= thr {
                            let f = (thr - vp) / (v - vp);
                            ac[i] = (t0 + f * dt) as f32;
                            rc[i] = f32::NAN;
                            tr.depolarised = true;
                            tr.v_peak = v as f32;
                        } else {
                            tr.v_min = tr.v_min.min(v as f32);
                        }
                    } else {
                        tr.v_peak = tr.v_peak.max(v as f32);
                        let rest = f64::from(tr.v_min);
                        let level = f64::from(tr.v_peak) - 0.9 * (f64::from(tr.v_peak) - rest);
                        if vp >= level && v < level {
                            let f = (vp - level) / (vp - v);
                            rc[i] = (t0 + f * dt) as f32;
                            tr.depolarised = false;
                            tr.v_min = v as f32;
                        }
                    }
                    tr.v_prev = v;
                }
                first_bad
            })
            .min();
        match bad {
            Some(cell) => Err(SolverError::NonFinite {
                cell,
                time_ms: t0 + dt,
            }),
            None => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn slab_ms(dx: f64, len_mm: f64, dt: f64, scheme: DiffusionScheme) -> Simulation {
        let nx = (len_mm / dx).round() as u32;
        let mesh = VoxelMesh::cuboid(dx, [nx, 3, 3]).expect("mesh");
        let cells = Stimulus::cells_in_box(&mesh, [0.0; 3], [1.0, 10.0, 10.0]);
        let stim = Stimulus {
            cells,
            start_ms: 0.0,
            duration_ms: 2.0,
            amplitude: 40.0,
            period_ms: 0.0,
            beats: 1,
        };
        let config = MonodomainConfig {
            dt_ms: dt,
            diffusion: scheme,
            ..MonodomainConfig::default()
        };
        Simulation::new(&mesh, CellModelKind::MitchellSchaeffer, config, vec![stim]).expect("sim")
    }

    /// Conduction velocity along the fibre from activation times at 1/4 and 3/4 of the slab.
    fn cv_m_per_s(sim: &Simulation, dx: f64, len_mm: f64) -> f64 {
        let nx = (len_mm / dx).round() as usize;
        let (i1, i2) = (nx / 4, 3 * nx / 4);
        let t = sim.activation_times_ms();
        let dt_ms = f64::from(t[i2] - t[i1]);
        (i2 - i1) as f64 * dx / dt_ms
    }

    /// Mitchell-Schaeffer on a 6 x 0.3 x 0.3 mm slab (dx = 0.1 mm) with Niederer conductivities:
    /// it propagates end to end, activation increases along the fibre, and the velocity is
    /// in a physiological range (0.25 - 1.0 m/s; the paper constants with D = 0.095 mm^2/ms give
    /// about 0.33 m/s, slower than human ventricle because tau_in = 0.3 ms).
    /// Repolarisation follows (APD90 of Mitchell-Schaeffer with these constants ~ 300-450 ms).
    #[test]
    fn mitchell_schaeffer_propagates_with_sane_velocity_and_repolarises() {
        let (dx, len) = (0.1, 6.0);
        let mut sim = slab_ms(dx, len, 0.02, DiffusionScheme::Auto);
        assert!(sim.is_explicit());
        sim.advance_to(40.0).expect("run");
        let act = sim.activation_times_ms().to_vec();
        assert!(act.iter().all(|a| a.is_finite()), "all cells activate");
        let cv = cv_m_per_s(&sim, dx, len);
        eprintln!("Mitchell-Schaeffer cv {cv:.3} m/s");
        assert!((0.25..1.0).contains(&cv), "cv {cv} m/s");
        let mut vm = vec![0.0f32; sim.len()];
        sim.write_vm_mv(&mut vm);
        assert!(vm.iter().all(|&v| (-90.0..20.0).contains(&v)));
        sim.advance_to(600.0).expect("run");
        let rep = sim.repolarisation_times_ms();
        let apd = f64::from(rep[0] - act[0]);
        eprintln!("Mitchell-Schaeffer apd90 {apd:.1} ms");
        assert!((250.0..500.0).contains(&apd), "apd90 {apd} ms");
    }

    /// Explicit and implicit diffusion agree on activation times to within a few steps.
    #[test]
    fn explicit_and_implicit_schemes_agree() {
        let (dx, len) = (0.25, 6.0);
        let mut a = slab_ms(dx, len, 0.02, DiffusionScheme::Explicit);
        let mut b = slab_ms(dx, len, 0.02, DiffusionScheme::Implicit);
        a.advance_to(25.0).expect("run");
        b.advance_to(25.0).expect("run");
        for (x, y) in a.activation_times_ms().iter().zip(b.activation_times_ms()) {
            assert!((x - y).abs() < 0.2, "{x} vs {y}");
        }
    }

    #[test]
    fn unstable_explicit_dt_is_refused() {
        let mesh = VoxelMesh::cuboid(0.1, [10, 3, 3]).expect("mesh");
        let config = MonodomainConfig {
            dt_ms: 0.05,
            diffusion: DiffusionScheme::Explicit,
            ..MonodomainConfig::default()
        };
        let err = Simulation::new(
            &mesh,
            CellModelKind::MitchellSchaeffer,
            config.clone(),
            vec![],
        )
        .expect_err("unstable");
        assert!(matches!(err, SolverError::UnstableTimeStep { .. }), "{err}");
        let auto = MonodomainConfig {
            diffusion: DiffusionScheme::Auto,
            ..config
        };
        let sim = Simulation::new(
            &mesh,
            CellModelKind::MitchellSchaeffer,
            auto.clone(),
            vec![],
        )
        .expect("auto");
        // Limit ~0.041 ms: two explicit substeps of 0.025 ms.
        assert_eq!(sim.diffusion_substeps(), 2);
        let fine = VoxelMesh::cuboid(0.05, [10, 3, 3]).expect("mesh");
        let sim =
            Simulation::new(&fine, CellModelKind::MitchellSchaeffer, auto, vec![]).expect("auto");
        // Limit ~0.010 ms: more than MAX_EXPLICIT_SUBSTEPS, so backward Euler.
        assert!(!sim.is_explicit());
    }

    #[test]
    fn ode_bench_reports_throughput_and_memory() {
        let r = bench_ode(CellModelKind::ToRORd, 96, 60, 1).expect("bench");
        assert!(r.cell_steps_per_s > 0.0 && r.wall_s > 0.0);
        assert_eq!(r.bytes_per_cell, 42 * 8 + 13);
        assert!(bench_ode(CellModelKind::ToRORd, 0, 1, 1).is_err());
    }

    /// The per-cell IKs multiplier reaches the model: two uncoupled ToR-ORd cells with IKs x0.2
    /// (base) and x5 (apex) repolarise in that order.
    #[test]
    fn iks_scale_per_cell_changes_repolarisation() {
        let mut mesh =
            VoxelMesh::from_active_cells(1.0, [0.0; 3], [3, 1, 1], vec![[0, 0, 0], [2, 0, 0]])
                .expect("mesh");
        mesh.iks_scale = vec![0.2, 5.0];
        let stim = Stimulus {
            cells: vec![0, 1],
            start_ms: 0.0,
            duration_ms: 1.0,
            amplitude: 53.0,
            period_ms: 0.0,
            beats: 1,
        };
        let config = MonodomainConfig {
            dt_ms: 0.02,
            ..MonodomainConfig::default()
        };
        let mut sim =
            Simulation::new(&mesh, CellModelKind::ToRORd, config, vec![stim]).expect("sim");
        sim.advance_to(400.0).expect("run");
        let rep = sim.repolarisation_times_ms();
        eprintln!(
            "repolarisation with IKs x0.2 {:.1} ms, x5 {:.1} ms",
            rep[0], rep[1]
        );
        assert!(rep[0] > rep[1] + 3.0, "{rep:?}");
    }

    /// With a train of two beats, activation and repolarisation times are those of the latest
    /// beat, and repolarisation follows activation by an APD90 that the run measured itself.
    #[test]
    fn activation_and_repolarisation_track_the_latest_beat() {
        let mesh = VoxelMesh::cuboid(0.25, [8, 1, 1]).expect("mesh");
        let stim = Stimulus {
            cells: vec![0],
            start_ms: 0.0,
            duration_ms: 1.0,
            amplitude: 52.0,
            period_ms: 500.0,
            beats: 2,
        };
        let config = MonodomainConfig {
            dt_ms: 0.05,
            ..MonodomainConfig::default()
        };
        let mut sim = Simulation::new(&mesh, CellModelKind::MitchellSchaeffer, config, vec![stim])
            .expect("sim");
        sim.advance_to(450.0).expect("beat 1");
        let first = sim.activation_times_ms()[7];
        assert!(first > 0.0 && first < 20.0, "{first}");
        assert!(sim.repolarisation_times_ms()[7].is_finite());
        sim.advance_to(520.0).expect("beat 2 upstroke");
        let second = sim.activation_times_ms()[7];
        assert!(
            (second - first - 500.0).abs() < 5.0,
            "{first} then {second}"
        );
        assert!(
            sim.repolarisation_times_ms()[7].is_nan(),
            "cleared at the new upstroke"
        );
        sim.advance_to(990.0).expect("beat 2");
        let apd = sim.repolarisation_times_ms()[7] - second;
        assert!((200.0..450.0).contains(&apd), "apd {apd}");
    }

    /// Multi-rate stepping against the fixed-step reference on a ToR-ORd slab through a whole
    /// beat: the same activation to 0.25 ms, repolarisation to 2 ms, a small fraction of the
    /// reference's cell updates, and results that do not depend on the thread count. Models
    /// without a coarse integrator step every cell.
    #[test]
    fn multirate_follows_the_fixed_step_reference() {
        let run = |stepping: Stepping, threads: usize, model: CellModelKind| {
            let mesh = VoxelMesh::cuboid(0.5, [24, 6, 4]).expect("mesh");
            let cells = Stimulus::cells_in_box(&mesh, [0.0; 3], [0.6, 10.0, 10.0]);
            let stim = Stimulus {
                cells,
                start_ms: 1.0,
                duration_ms: 1.0,
                amplitude: 80.0,
                period_ms: 0.0,
                beats: 1,
            };
            let config = MonodomainConfig {
                dt_ms: 0.02,
                conductivity: Conductivity::NIEDERER_2011,
                threads,
                stepping,
                ..MonodomainConfig::default()
            };
            let mut sim = Simulation::new(&mesh, model, config, vec![stim]).expect("sim");
            sim.advance_to(420.0).expect("run");
            sim
        };
        let multirate = Stepping::MultiRate(crate::multirate::MultiRate::default());
        let reference = run(Stepping::Fixed, 1, CellModelKind::ToRORd);
        let fast = run(multirate, 1, CellModelKind::ToRORd);
        let (ra, rr) = (
            reference.activation_times_ms(),
            reference.repolarisation_times_ms(),
        );
        let (a, r) = (fast.activation_times_ms(), fast.repolarisation_times_ms());
        let worst = |x: &[f32], y: &[f32]| {
            x.iter()
                .zip(y)
                .map(|(p, q)| (p - q).abs())
                .fold(0.0f32, f32::max)
        };
        assert!(ra.iter().chain(rr).all(|t| t.is_finite()), "a whole beat");
        let (da, dr) = (worst(ra, a), worst(rr, r));
        let counts = fast.step_counts().expect("multi-rate");
        let work = counts.work_fraction(fast.steps());
        eprintln!("multi-rate: activation {da:.3} ms, repolarisation {dr:.3} ms, work {work:.3}");
        assert!(
            da < 0.25 && dr < 2.0,
            "activation {da}, repolarisation {dr}"
        );
        assert!(work < 0.3, "{counts:?}");
        let two = run(multirate, 2, CellModelKind::ToRORd);
        assert_eq!(two.vm_mv(), fast.vm_mv());
        assert!(
            run(multirate, 1, CellModelKind::MitchellSchaeffer)
                .step_counts()
                .is_none()
        );
    }

    /// Same result with 1 and 2 threads, bit for bit.
    #[test]
    fn results_do_not_depend_on_thread_count() {
        let run = |threads| {
            let mesh = VoxelMesh::cuboid(0.25, [100, 50, 2]).expect("mesh");
            let cells = Stimulus::cells_in_box(&mesh, [0.0; 3], [0.5, 0.5, 1.0]);
            let stim = Stimulus {
                cells,
                start_ms: 0.0,
                duration_ms: 1.0,
                amplitude: 50.0,
                period_ms: 0.0,
                beats: 1,
            };
            let config = MonodomainConfig {
                dt_ms: 0.05,
                threads,
                diffusion: DiffusionScheme::Implicit,
                ..MonodomainConfig::default()
            };
            let mut sim =
                Simulation::new(&mesh, CellModelKind::MitchellSchaeffer, config, vec![stim])
                    .expect("sim");
            sim.advance_to(5.0).expect("run");
            sim.vm_mv().to_vec()
        };
        assert_eq!(run(1), run(2));
    }
}

/// ODE-only throughput (the cell models without diffusion), for the performance report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OdeBenchReport {
    pub model: CellModelKind,
    pub cells: usize,
    pub steps: u64,
    pub threads: usize,
    pub dt_ms: f64,
    pub wall_s: f64,
    pub cell_steps_per_s: f64,
    pub cell_steps_per_s_per_thread: f64,
    /// State, V, parameter index and IKs multiplier per cell (the time loop's ODE memory).
    pub bytes_per_cell: usize,
}

/// Times `steps` ODE steps of `cells` cells (a third each endo, mid, epi, healthy) from the
/// model's initial state with a 1 ms stimulus at the start, so the loop runs through an
/// upstroke and plateau as in tissue.
pub fn bench_ode(
    model: CellModelKind,
    cells: usize,
    steps: u64,
    threads: usize,
) -> Result<OdeBenchReport, SolverError> {
    if cells == 0 {
        return Err(SolverError::Parameter {
            name: "cells",
            value: 0.0,
            expected: ">= 1",
        });
    }
    let threads_used = if threads == 0 {
        rayon::current_num_threads()
    } else {
        threads
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads_used)
        .build()
        .map_err(|e| SolverError::ThreadPool {
            threads: threads_used,
            reason: e.to_string(),
        })?;
    let side = u32::try_from(cells).map_err(|_| SolverError::Parameter {
        name: "cells",
        value: cells as f64,
        expected: "< 2^32",
    })?;
    let mut mesh = VoxelMesh::cuboid(1.0, [side, 1, 1])?;
    for (c, t) in mesh.cell_type.iter_mut().enumerate() {
        *t = [CellType::Endo, CellType::Mid, CellType::Epi][c % 3];
    }
    let dt_ms = 0.02;
    let mut v = vec![0.0; cells];
    let stim_on = vec![52.0; cells];
    let stim_off = vec![0.0; cells];
    fn time<M: CellModel>(
        t: &mut Tissue<M>,
        v: &mut [f64],
        on: &[f64],
        off: &[f64],
        steps: u64,
        dt: f64,
    ) -> f64 {
        let start = std::time::Instant::now();
        for k in 0..steps {
            let stim = if (k as f64) * dt < 1.0 { on } else { off };
            t.ode_step(v, stim, true, dt, k);
        }
        start.elapsed().as_secs_f64()
    }
    let (wall_s, bytes) = pool.install(|| match model {
        CellModelKind::MitchellSchaeffer => {
            let mut t = Tissue::new(
                MitchellSchaeffer::default(),
                &mesh,
                TissueStage::Healthy,
                dt_ms,
                Stepping::Fixed,
                &mut v,
            );
            (
                time(&mut t, &mut v, &stim_on, &stim_off, steps, dt_ms),
                t.states.bytes_per_cell(),
            )
        }
        CellModelKind::TenTusscher2006 => {
            let mut t = Tissue::new(
                TenTusscher2006,
                &mesh,
                TissueStage::Healthy,
                dt_ms,
                Stepping::Fixed,
                &mut v,
            );
            (
                time(&mut t, &mut v, &stim_on, &stim_off, steps, dt_ms),
                t.states.bytes_per_cell(),
            )
        }
        CellModelKind::ToRORd => {
            let mut t = Tissue::new(
                ToRORd,
                &mesh,
                TissueStage::Healthy,
                dt_ms,
                Stepping::Fixed,
                &mut v,
            );
            (
                time(&mut t, &mut v, &stim_on, &stim_off, steps, dt_ms),
                t.states.bytes_per_cell(),
            )
        }
    });
    if let Some(c) = v.iter().position(|x| !x.is_finite()) {
        return Err(SolverError::NonFinite {
            cell: c,
            time_ms: steps as f64 * dt_ms,
        });
    }
    let rate = cells as f64 * steps as f64 / wall_s.max(1e-12);
    Ok(OdeBenchReport {
        model,
        cells,
        steps,
        threads: threads_used,
        dt_ms,
        wall_s,
        cell_steps_per_s: rate,
        cell_steps_per_s_per_thread: rate / threads_used as f64,
        bytes_per_cell: bytes + 8 + 1 + 4,
    })
}
