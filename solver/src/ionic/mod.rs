//! Cell models behind one trait, and their structure-of-arrays state storage.
//!
//! Every model's state vector starts with the membrane potential in mV (`y[0]`); currents are
//! in uA/uF (= mV/ms), so `dV/dt = -I_ion + stim` with the stimulus in mV/ms, positive
//! depolarising. Gates use Rush-Larsen (exact exponential update at frozen voltage), other
//! states forward Euler.

pub mod fastmath;
pub mod mitchell_schaeffer;
pub mod remodelling;
pub mod table;
pub mod tentusscher2006;
pub mod torord;

use serde::{Deserialize, Serialize};

use crate::mesh::CellType;

pub use mitchell_schaeffer::MitchellSchaeffer;
pub use remodelling::Remodelling;
pub use tentusscher2006::TenTusscher2006;
pub use torord::ToRORd;

/// Largest state count of any model (ToR-ORd has 43); sizes the per-cell stack buffer.
pub const MAX_STATES: usize = 48;

/// Electrophysiological condition of one cell (paper, supplement Table 2).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default, PartialOrd, Ord,
)]
pub enum CellCondition {
    #[default]
    Healthy,
    /// Acute ischemia (hours): ko 8.5 mM, IKATP on, INa and ICaL inhibited.
    Ischemia,
    /// Border zone of a healing infarct (weeks).
    BorderZone,
    /// Core of a healing infarct (weeks).
    Infarct,
}

impl std::str::FromStr for CellCondition {
    type Err = crate::error::SolverError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "healthy" => Ok(Self::Healthy),
            "ischemia" => Ok(Self::Ischemia),
            "border" | "border-zone" | "bz" => Ok(Self::BorderZone),
            "infarct" => Ok(Self::Infarct),
            other => Err(crate::error::SolverError::UnknownCellCondition(
                other.to_owned(),
            )),
        }
    }
}

impl CellCondition {
    pub fn name(self) -> &'static str {
        match self {
            Self::Healthy => "healthy",
            Self::Ischemia => "ischemia",
            Self::BorderZone => "border",
            Self::Infarct => "infarct",
        }
    }
}

/// A cell model: equations plus per-cell parameter sets.
///
/// `Params` is the model's parameter set for one (cell type, condition); per-cell IKs scaling is
/// passed separately because it varies continuously over the heart.
pub trait CellModel: Send + Sync + std::fmt::Debug + Clone + 'static {
    type Params: Copy + Send + Sync + std::fmt::Debug;
    /// Precomputed data for a fixed dt (voltage lookup tables), used by the tissue loop.
    type Table: Send + Sync + std::fmt::Debug;
    /// Number of states, including `V` at index 0.
    const N_STATES: usize;
    /// Index of intracellular calcium (mM) in the state vector, if the model has one.
    const CAI_INDEX: Option<usize>;

    fn state_names(&self) -> &'static [&'static str];
    fn params(&self, cell_type: CellType, condition: CellCondition) -> Self::Params;
    /// The model authors' initial conditions for this parameter set.
    fn initial_state(&self, p: &Self::Params, y: &mut [f64]);
    /// All derivatives (per ms) at state `y`, without stimulus. Used for validation.
    fn rhs(&self, p: &Self::Params, iks_scale: f64, y: &[f64], dy: &mut [f64]);
    /// One time step in place: Rush-Larsen for gates, forward Euler otherwise.
    fn step(
        &self,
        p: &Self::Params,
        iks_scale: f64,
        y: &mut [f64],
        stim_mv_per_ms: f64,
        dt_ms: f64,
    );
    /// Builds the tissue loop's precomputed data for steps of `dt_ms`.
    fn table(&self, dt_ms: f64) -> Self::Table;
    /// As [`CellModel::step`], using the precomputed data (tabulated voltage terms, linearly
    /// interpolated); agrees with `step` to interpolation error.
    fn step_with(
        &self,
        table: &Self::Table,
        p: &Self::Params,
        iks_scale: f64,
        y: &mut [f64],
        stim_mv_per_ms: f64,
        dt_ms: f64,
    );
    /// Largest dt (ms) at which the model's explicit parts are known to be stable.
    fn max_dt_ms(&self) -> f64;

    /// Largest step (ms) of [`CellModel::step_block_coarse`]: the step multi-rate stepping
    /// gives cells away from an upstroke. 0 for a model without a coarse integrator of its
    /// own: multi-rate stepping then steps every cell every dt.
    fn max_coarse_dt_ms(&self) -> f64 {
        0.0
    }

    /// [`CellModel::step_block`] for a coarse step of a quiet block (rest, plateau,
    /// repolarisation; no stimulus): a model overrides it where its fine step's explicit parts
    /// limit dt (ToR-ORd's IKr chain), with an integrator stable up to `max_coarse_dt_ms`.
    #[allow(clippy::too_many_arguments)]
    fn step_block_coarse(
        &self,
        table: &Self::Table,
        params: &[Self::Params],
        param_index: &[u8],
        iks: &[f32],
        v: &mut [f64],
        stim: &[f64],
        block: &mut [f64],
        dt_ms: f64,
    ) {
        self.step_block(table, params, param_index, iks, v, stim, block, dt_ms);
    }

    /// [`CellModel::step_with`] for one block of up to [`LANES`] cells of the
    /// structure-of-arrays layout: `v`, `stim`, `param_index` and `iks` hold the block's cells
    /// (all the same length, at most `LANES`), `block` its states 1.., laid out as
    /// `block[(s - 1) * LANES + lane]`. Models override it with a version whose loop over
    /// lanes vectorises; this default steps cell by cell.
    #[allow(clippy::too_many_arguments)]
    fn step_block(
        &self,
        table: &Self::Table,
        params: &[Self::Params],
        param_index: &[u8],
        iks: &[f32],
        v: &mut [f64],
        stim: &[f64],
        block: &mut [f64],
        dt_ms: f64,
    ) {
        let n = Self::N_STATES;
        let mut y = [0.0f64; MAX_STATES];
        for lane in 0..v.len() {
            y[0] = v[lane];
            for s in 1..n {
                y[s] = block[(s - 1) * LANES + lane];
            }
            let p = &params[param_index[lane] as usize];
            self.step_with(
                table,
                p,
                f64::from(iks[lane]),
                &mut y[..n],
                stim[lane],
                dt_ms,
            );
            v[lane] = y[0];
            for s in 1..n {
                block[(s - 1) * LANES + lane] = y[s];
            }
        }
    }
}

/// Cells per block of the structure-of-arrays layout.
pub const LANES: usize = 32;

/// States 1.. of all cells, in blocks of `LANES` cells laid out state-major within the block
/// (`block[s * LANES + lane]`), so one state of neighbouring cells is contiguous and blocks
/// are independent units of parallel work. `V` lives in a separate array shared with diffusion.
#[derive(Debug, Clone)]
pub struct SoaStates {
    pub(crate) n_cells: usize,
    pub(crate) n_states: usize,
    pub(crate) data: Vec<f64>,
}

impl SoaStates {
    /// Allocates for `n_cells` cells of a model with `n_states` states (V included).
    pub fn new(n_cells: usize, n_states: usize) -> Self {
        let blocks = n_cells.div_ceil(LANES);
        Self {
            n_cells,
            n_states,
            data: vec![0.0; blocks * (n_states - 1) * LANES],
        }
    }

    pub fn block_len(&self) -> usize {
        (self.n_states - 1) * LANES
    }

    /// Copies cell `c`'s states 1.. from `y[1..]`.
    pub fn set_cell(&mut self, c: usize, y: &[f64]) {
        let bl = self.block_len();
        let (b, lane) = (c / LANES, c % LANES);
        let block = &mut self.data[b * bl..(b + 1) * bl];
        for s in 1..self.n_states {
            block[(s - 1) * LANES + lane] = y[s];
        }
    }

    /// Copies cell `c`'s states 1.. into `y[1..]`.
    pub fn get_cell(&self, c: usize, y: &mut [f64]) {
        let bl = self.block_len();
        let (b, lane) = (c / LANES, c % LANES);
        let block = &self.data[b * bl..(b + 1) * bl];
        for s in 1..self.n_states {
            y[s] = block[(s - 1) * LANES + lane];
        }
    }

    /// Bytes of state per cell.
    pub fn n_cells(&self) -> usize {
        self.n_cells
    }

    pub fn bytes_per_cell(&self) -> usize {
        (self.n_states - 1) * std::mem::size_of::<f64>()
    }
}

/// Read access to one cell's values by index: a plain slice (single-cell paths), or one lane
/// of a block's lane-major arrays ([`Lane`], [`LaneState`]), so that the same model code
/// serves both without copying a cell out of its block. With constant indices and inlining,
/// a lane access is a unit-stride load in the loop over lanes, which then vectorises.
pub trait CellView {
    fn at(&self, i: usize) -> f64;
}

/// Write access to one cell's states.
pub trait CellViewMut: CellView {
    fn set(&mut self, i: usize, x: f64);
}

impl CellView for [f64] {
    #[inline(always)]
    fn at(&self, i: usize) -> f64 {
        self[i]
    }
}

impl CellViewMut for [f64] {
    #[inline(always)]
    fn set(&mut self, i: usize, x: f64) {
        self[i] = x;
    }
}

/// Lane `l` of lane-major columns `cols[i][l]` (e.g. a block's tabulated voltage terms).
#[derive(Debug)]
pub struct Lane<'a, const N: usize> {
    pub cols: &'a [[f64; LANES]; N],
    pub l: usize,
}

impl<const N: usize> CellView for Lane<'_, N> {
    #[inline(always)]
    fn at(&self, i: usize) -> f64 {
        self.cols[i][self.l]
    }
}

/// Lane `l` of a block's state: index 0 is `V` (its own array), state `s >= 1` is
/// `rows[s - 1][l]`, the [`SoaStates`] layout.
#[derive(Debug)]
pub struct LaneState<'a, const N: usize> {
    pub v: &'a mut [f64; LANES],
    pub rows: &'a mut [[f64; LANES]; N],
    pub l: usize,
}

impl<const N: usize> CellView for LaneState<'_, N> {
    #[inline(always)]
    fn at(&self, i: usize) -> f64 {
        if i == 0 {
            self.v[self.l]
        } else {
            self.rows[i - 1][self.l]
        }
    }
}

impl<const N: usize> CellViewMut for LaneState<'_, N> {
    #[inline(always)]
    fn set(&mut self, i: usize, x: f64) {
        if i == 0 {
            self.v[self.l] = x;
        } else {
            self.rows[i - 1][self.l] = x;
        }
    }
}

/// What a model with tabulated voltage terms gives the shared block step ([`block_step`]):
/// ten Tusscher 2006 and ToR-ORd differ only in these.
pub trait LaneKernel {
    type P: Copy;
    /// V of the padding lanes of a partial block (any resting value: they are not written back).
    const PAD_V: f64;
    /// One cell's voltage terms with decay factors: the table's row at `v` (computed exactly
    /// outside the table's range), with the parameter set's selections applied.
    fn voltage_terms(table: &table::VoltageTable, p: &Self::P, v: f64, dt_ms: f64, row: &mut [f64]);
    /// One step of one cell given its voltage terms.
    fn advance<Y: CellViewMut + ?Sized, W: CellView + ?Sized>(
        p: &Self::P,
        iks_scale: f64,
        y: &mut Y,
        vt: &W,
        stim_mv_per_ms: f64,
        dt_ms: f64,
    );
    /// A coarse step ([`CellModel::step_block_coarse`]); the fine step unless overridden.
    #[inline(always)]
    fn advance_coarse<Y: CellViewMut + ?Sized, W: CellView + ?Sized>(
        p: &Self::P,
        iks_scale: f64,
        y: &mut Y,
        vt: &W,
        stim_mv_per_ms: f64,
        dt_ms: f64,
    ) {
        Self::advance(p, iks_scale, y, vt, stim_mv_per_ms, dt_ms);
    }
}

/// [`CellModel::step_block`] (or with `COARSE`, [`CellModel::step_block_coarse`]) for a
/// [`LaneKernel`] with `NV` voltage terms and `NR + 1` states, choosing the AVX2 build at run
/// time where the CPU has it.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub fn dispatch_block_step<K: LaneKernel, const NV: usize, const NR: usize, const COARSE: bool>(
    table: &table::VoltageTable,
    params: &[K::P],
    param_index: &[u8],
    iks: &[f32],
    v: &mut [f64],
    stim: &[f64],
    block: &mut [f64],
    dt_ms: f64,
) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: `block_step_avx2` only requires AVX2, which the CPU has (checked just
        // above); its arguments carry no other obligation.
        unsafe {
            block_step_avx2::<K, NV, NR, COARSE>(
                table,
                params,
                param_index,
                iks,
                v,
                stim,
                block,
                dt_ms,
            )
        };
        return;
    }
    block_step::<K, NV, NR, COARSE>(table, params, param_index, iks, v, stim, block, dt_ms);
}

/// [`block_step`] compiled with AVX2: four f64 lanes per instruction instead of SSE2's two.
/// No FMA is enabled, so the results are bit-identical to the SSE2 build (LLVM does not fuse
/// multiply-adds unasked).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
pub(crate) fn block_step_avx2<
    K: LaneKernel,
    const NV: usize,
    const NR: usize,
    const COARSE: bool,
>(
    table: &table::VoltageTable,
    params: &[K::P],
    param_index: &[u8],
    iks: &[f32],
    v: &mut [f64],
    stim: &[f64],
    block: &mut [f64],
    dt_ms: f64,
) {
    block_step::<K, NV, NR, COARSE>(table, params, param_index, iks, v, stim, block, dt_ms);
}

/// The vectorised block step: a scalar pass gathers each cell's voltage terms (and its
/// parameters) into lane-major scratch, then one straight-line loop over the lanes does the
/// model arithmetic through [`LaneState`] / [`Lane`] views, which LLVM vectorises (no calls,
/// no branches, unit-stride access).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(crate) fn block_step<K: LaneKernel, const NV: usize, const NR: usize, const COARSE: bool>(
    table: &table::VoltageTable,
    params: &[K::P],
    param_index: &[u8],
    iks: &[f32],
    v: &mut [f64],
    stim: &[f64],
    block: &mut [f64],
    dt_ms: f64,
) {
    let n = v.len();
    // Lanes past `n` (the last, partial block) compute on padding and are not written back.
    let mut vl = [K::PAD_V; LANES];
    let mut sl = [0.0; LANES];
    let mut il = [1.0; LANES];
    let mut pl = [params[0]; LANES];
    for l in 0..n {
        vl[l] = v[l];
        sl[l] = stim[l];
        il[l] = f64::from(iks[l]);
        pl[l] = params[param_index[l] as usize];
    }
    let mut vt = [[0.0; LANES]; NV];
    for l in 0..LANES {
        let mut row = [0.0; NV];
        K::voltage_terms(table, &pl[l], vl[l], dt_ms, &mut row);
        for c in 0..NV {
            vt[c][l] = row[c];
        }
    }
    let (rows, _) = block.as_chunks_mut::<LANES>();
    let rows: &mut [[f64; LANES]; NR] = (&mut rows[..NR])
        .try_into()
        .expect("block holds the model's states");
    for l in 0..LANES {
        let mut y = LaneState {
            v: &mut vl,
            rows: &mut *rows,
            l,
        };
        let vt = Lane { cols: &vt, l };
        if COARSE {
            K::advance_coarse(&pl[l], il[l], &mut y, &vt, sl[l], dt_ms);
        } else {
            K::advance(&pl[l], il[l], &mut y, &vt, sl[l], dt_ms);
        }
    }
    v.copy_from_slice(&vl[..n]);
}

/// Test helper: `K`'s block step in the SSE2 and the AVX2 build, and `model`'s per-cell
/// `step_with`, over 3 000 steps of a partial block of mixed parameter sets with stimuli,
/// agree bit for bit.
#[cfg(test)]
pub(crate) fn check_block_builds<M, K, const NV: usize, const NR: usize>(model: &M, initial: &[f64])
where
    M: CellModel<Table = table::VoltageTable>,
    K: LaneKernel<P = M::Params>,
{
    use crate::mesh::CellType;
    let dt = 0.02;
    let table = model.table(dt);
    let params = [
        model.params(CellType::Endo, CellCondition::Healthy),
        model.params(CellType::Mid, CellCondition::Healthy),
        model.params(CellType::Epi, CellCondition::Ischemia),
    ];
    let n = LANES - 3;
    let idx: Vec<u8> = (0..n).map(|c| (c % 3) as u8).collect();
    let iks = vec![1.0f32; n];
    let mut cells = vec![initial.to_vec(); n];
    let mut block = vec![0.0; NR * LANES];
    for (c, y) in cells.iter().enumerate() {
        for s in 1..=NR {
            block[(s - 1) * LANES + c] = y[s];
        }
    }
    let mut v: Vec<f64> = cells.iter().map(|y| y[0]).collect();
    #[cfg(target_arch = "x86_64")]
    let avx2 = std::arch::is_x86_feature_detected!("avx2");
    let (mut v2, mut block2) = (v.clone(), block.clone());
    for k in 0..3_000 {
        let stim: Vec<f64> = (0..n)
            .map(|c| if k / 50 == c { 60.0 } else { 0.0 })
            .collect();
        for (c, y) in cells.iter_mut().enumerate() {
            model.step_with(&table, &params[idx[c] as usize], 1.0, y, stim[c], dt);
        }
        block_step::<K, NV, NR, false>(&table, &params, &idx, &iks, &mut v, &stim, &mut block, dt);
        #[cfg(target_arch = "x86_64")]
        if avx2 {
            // SAFETY: AVX2 is present (checked above).
            unsafe {
                block_step_avx2::<K, NV, NR, false>(
                    &table,
                    &params,
                    &idx,
                    &iks,
                    &mut v2,
                    &stim,
                    &mut block2,
                    dt,
                )
            };
            assert!(v.iter().zip(&v2).all(|(a, b)| a.to_bits() == b.to_bits()));
            assert!(
                block
                    .iter()
                    .zip(&block2)
                    .all(|(a, b)| a.to_bits() == b.to_bits())
            );
        }
    }
    for (c, y) in cells.iter().enumerate() {
        assert_eq!(v[c].to_bits(), y[0].to_bits());
        for s in 1..=NR {
            assert_eq!(
                block[(s - 1) * LANES + c].to_bits(),
                y[s].to_bits(),
                "state {s}"
            );
        }
    }
}

/// State values below this are zero. A gate relaxing towards a steady state of exactly 0
/// (ToR-ORd's ICaL gate d at rest) otherwise sinks into subnormal numbers in diastole and
/// stays there (a subnormal times a decay factor near 1 rounds back to itself), and subnormal
/// arithmetic is many times slower: from 100-beat pre-paced states it slowed whole-heart
/// ToR-ORd runs 1.7x. Flushing in the vectorised step itself costs more than it saves, so the
/// tissue flushes its states every few steps instead (see `FLUSH_EVERY_STEPS`).
pub const STATE_FLOOR: f64 = 1e-200;

/// Exact update of a gate `dg/dt = (inf - g) / tau` over `dt` at frozen voltage (Rush-Larsen).
#[inline(always)]
pub fn rush_larsen(g: f64, inf: f64, tau_ms: f64, dt_ms: f64) -> f64 {
    inf + (g - inf) * fastmath::exp(-dt_ms / tau_ms)
}
