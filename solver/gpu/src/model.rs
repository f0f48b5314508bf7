//! What each cell model gives the shaders: its WGSL, the rows of its states in the field
//! store, its parameter sets as f32 and its voltage table.

use cardiotwin_solver::ionic::mitchell_schaeffer::MsParams;
use cardiotwin_solver::ionic::table::VoltageTable;
use cardiotwin_solver::ionic::tentusscher2006::Tt06Params;
use cardiotwin_solver::ionic::torord::TorordParams;
use cardiotwin_solver::ionic::{CellModel, MitchellSchaeffer, TenTusscher2006, ToRORd};
use cardiotwin_solver::{CellCondition, CellModelKind, CellType};

/// Rows before the model's: V (hi, lo), the diffusion rate, the IKs multiplier and the
/// activation tracking (see `kernels.wgsl`).
pub(crate) const FRAMEWORK_ROWS: u32 = 10;
pub(crate) const ROW_V: u32 = 0;
pub(crate) const ROW_V_LO: u32 = 1;
pub(crate) const ROW_DV: u32 = 2;
pub(crate) const ROW_IKS: u32 = 3;
pub(crate) const ROW_VPREV: u32 = 4;
pub(crate) const ROW_VMIN: u32 = 5;
pub(crate) const ROW_VPEAK: u32 = 6;
pub(crate) const ROW_DEPOL: u32 = 7;
pub(crate) const ROW_ACT: u32 = 8;
pub(crate) const ROW_REP: u32 = 9;

/// A model as the device runs it.
#[derive(Debug, Clone)]
pub(crate) struct DeviceModel {
    pub source: &'static str,
    /// Row of each state (V first) and whether it is compensated (hi at the row, lo after).
    pub rows: Vec<(u32, bool)>,
    pub total_rows: u32,
    pub nparams: usize,
    /// One parameter set per cell class, `nparams` values each.
    pub params: Vec<f32>,
    /// The authors' initial state of each class (f64, as the CPU has it).
    pub initial: Vec<Vec<f64>>,
    /// rows, cols, V of row 0 (mV), rows per mV, values (pair rates as 1 - decay).
    pub table: (u32, u32, f32, f32, Vec<f32>),
}

/// States of each model stored compensated: V and the concentrations (and CaMKII), whose
/// per-step changes are below f32 resolution (see the crate documentation).
fn compensated(kind: CellModelKind, s: usize) -> bool {
    match kind {
        CellModelKind::MitchellSchaeffer => s == 0,
        CellModelKind::TenTusscher2006 => matches!(s, 0 | 13 | 14 | 15 | 17 | 18),
        CellModelKind::ToRORd => s <= 9,
    }
}

fn layout(kind: CellModelKind, n_states: usize) -> (Vec<(u32, bool)>, u32) {
    let mut rows = vec![(ROW_V, true)];
    let mut next = FRAMEWORK_ROWS;
    for s in 1..n_states {
        let c = compensated(kind, s);
        rows.push((next, c));
        next += 1 + u32::from(c);
    }
    (rows, next)
}

/// The table in f32 with each gate pair's decay factor `exp(-dt / tau)` replaced by
/// `1 - exp(-dt / tau)` (computed in f64, where it is still exact enough).
fn device_table(t: &VoltageTable, pairs: usize) -> (u32, u32, f32, f32, Vec<f32>) {
    let cols = t.cols();
    let values = t
        .values()
        .iter()
        .enumerate()
        .map(|(i, &x)| {
            let col = i % cols;
            if col < 2 * pairs && col % 2 == 1 {
                (1.0 - x) as f32
            } else {
                x as f32
            }
        })
        .collect();
    (
        t.rows() as u32,
        cols as u32,
        t.v_min_mv() as f32,
        t.rows_per_mv() as f32,
        values,
    )
}

fn ms_params(p: &MsParams) -> Vec<f32> {
    [
        p.tau_in_ms,
        p.tau_out_ms,
        p.tau_open_ms,
        p.tau_close_ms,
        p.u_gate,
    ]
    .map(|x| x as f32)
    .to_vec()
}

fn tt06_params(p: &Tt06Params) -> Vec<f32> {
    [
        p.g_na,
        p.g_cal,
        p.g_kr,
        p.g_ks,
        p.g_to,
        p.g_k1,
        p.g_bca,
        p.k_o_mm,
        if p.endo_s_gate { 1.0 } else { 0.0 },
    ]
    .map(|x| x as f32)
    .to_vec()
}

/// In the order of `TOR_P_*` in `torord.wgsl`.
fn torord_params(p: &TorordParams) -> Vec<f32> {
    let cell_type = match p.cell_type {
        CellType::Endo => 0.0,
        CellType::Mid => 1.0,
        CellType::Epi => 2.0,
    };
    [
        cell_type,
        p.ko_mm,
        p.fkatp,
        p.g_na,
        p.g_nal,
        p.g_to,
        p.p_ca,
        p.g_kr,
        p.g_ks,
        p.g_k1,
        p.g_ncx,
        p.p_nak,
        p.g_kb,
        p.p_cab,
        p.up_scale,
        p.cmdn_max,
        p.jrel_scale,
        p.a_camk,
        p.tau_relp_scale,
        p.e_cl_mv,
        p.gamma_1o,
        p.gamma_cao,
        p.g_katp,
    ]
    .map(|x| x as f32)
    .to_vec()
}

fn build<M: CellModel>(
    kind: CellModelKind,
    model: &M,
    classes: &[(CellType, CellCondition)],
    source: &'static str,
    to_f32: impl Fn(&M::Params) -> Vec<f32>,
    table: (u32, u32, f32, f32, Vec<f32>),
) -> DeviceModel {
    let (rows, total_rows) = layout(kind, M::N_STATES);
    let sets: Vec<M::Params> = classes.iter().map(|&(t, s)| model.params(t, s)).collect();
    let params: Vec<f32> = sets.iter().flat_map(&to_f32).collect();
    let nparams = params.len() / sets.len().max(1);
    let initial = sets
        .iter()
        .map(|p| {
            let mut y = vec![0.0; M::N_STATES];
            model.initial_state(p, &mut y);
            y
        })
        .collect();
    DeviceModel {
        source,
        rows,
        total_rows,
        nparams,
        params,
        initial,
        table,
    }
}

impl DeviceModel {
    pub fn new(kind: CellModelKind, classes: &[(CellType, CellCondition)], dt_ms: f64) -> Self {
        match kind {
            CellModelKind::MitchellSchaeffer => build(
                kind,
                &MitchellSchaeffer::default(),
                classes,
                include_str!("shaders/ms.wgsl"),
                ms_params,
                // No voltage terms: a two-row table of nothing keeps the shared code valid.
                (2, 0, 0.0, 1.0, Vec::new()),
            ),
            CellModelKind::TenTusscher2006 => build(
                kind,
                &TenTusscher2006,
                classes,
                include_str!("shaders/tt06.wgsl"),
                tt06_params,
                device_table(&TenTusscher2006.table(dt_ms), 12),
            ),
            CellModelKind::ToRORd => build(
                kind,
                &ToRORd,
                classes,
                include_str!("shaders/torord.wgsl"),
                torord_params,
                device_table(&ToRORd.table(dt_ms), 28),
            ),
        }
    }

    /// `const Y{s}: u32` for every state after V.
    pub fn row_constants(&self) -> String {
        self.rows
            .iter()
            .enumerate()
            .skip(1)
            .map(|(s, (r, _))| format!("const Y{s}: u32 = {r}u;\n"))
            .collect()
    }
}
