//! ten Tusscher & Panfilov 2006 (Am J Physiol 291:H1088) human ventricular model, 19 states,
//! ported from the published equations as encoded in the Chaste CellML
//! (`TenTusscher2006Epi.cellml`). Cell types follow the paper: endo has g_to = 0.073 and the
//! endocardial s-gate; mid has g_Ks = 0.098; epi g_to = 0.294, g_Ks = 0.392.
//!
//! Scenarios: the ToR-ORd remodelling of supplement Table 2 is carried over where the current
//! exists (INa, ICaL, IKr, Ito, IK1, ICab multipliers; ko raised by the same 3.5 mM in
//! ischemia); IKATP and CaMKII have no counterpart in this model.
//!
//! The stimulus is carried by potassium (`dK_i/dt` includes it, as in the CellML), so long
//! pacing conserves charge.

use super::{
    CellCondition, CellModel, CellView, CellViewMut, LaneKernel, dispatch_block_step, fastmath,
    remodelling::Remodelling, rush_larsen, table::VoltageTable,
};
use crate::mesh::CellType;

pub const TT06_STATE_NAMES: [&str; 19] = [
    "V", "Xr1", "Xr2", "Xs", "m", "h", "j", "d", "f", "f2", "fCass", "s", "r", "Ca_i", "Ca_SR",
    "Ca_ss", "R_prime", "Na_i", "K_i",
];

/// The CellML's initial conditions (epicardial), used for every cell type before pre-pacing.
pub const TT06_INITIAL: [f64; 19] = [
    -85.23, 0.00621, 0.4712, 0.0095, 0.00172, 0.7444, 0.7045, 3.373e-5, 0.7888, 0.9755, 0.9953,
    0.999998, 2.42e-8, 0.000126, 3.64, 0.00036, 0.9073, 8.604, 136.89,
];

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tt06Params {
    pub g_na: f64,
    pub g_cal: f64,
    pub g_kr: f64,
    pub g_ks: f64,
    pub g_to: f64,
    pub g_k1: f64,
    pub g_bca: f64,
    pub k_o_mm: f64,
    /// Endocardial s-gate kinetics (slow recovery of Ito).
    pub endo_s_gate: bool,
}

#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct TenTusscher2006;

// Constants of the CellML.
const R: f64 = 8314.472;
const T: f64 = 310.0;
const F: f64 = 96_485.341_5;
const RTF: f64 = R * T / F;
const CM: f64 = 0.185;
const V_C: f64 = 0.016404;
const V_SR: f64 = 0.001094;
const V_SS: f64 = 5.468e-5;
const NA_O: f64 = 140.0;
const CA_O: f64 = 2.0;
const P_KNA: f64 = 0.03;

/// Voltage-only terms: (steady state, time constant) pairs of the voltage-gated gates, in
/// the order of `PAIR_STATE` (pair 11 is the endocardial s-gate), then current factors.
const NV: usize = 30;
const N_PAIRS: usize = 12;
/// State index of each gate pair (the endocardial s-gate, pair 11, also updates state 11).
const PAIR_STATE: [usize; N_PAIRS] = [1, 2, 3, 4, 5, 6, 7, 8, 9, 11, 12, 11];
const ENDO_S_PAIR: usize = 11;
const EPI_S_PAIR: usize = 9;

#[inline(always)]
fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + x.exp())
}

/// All voltage-only quantities at `v`; time constants (ms) at odd indices below 24.
#[inline(always)]
fn v_terms(v: f64, out: &mut [f64]) {
    out[0] = sigmoid((-26.0 - v) / 7.0);
    out[1] = 450.0 * sigmoid((-45.0 - v) / 10.0) * 6.0 * sigmoid((v + 30.0) / 11.5);
    out[2] = sigmoid((v + 88.0) / 24.0);
    out[3] = 3.0 * sigmoid((-60.0 - v) / 20.0) * 1.12 * sigmoid((v - 60.0) / 20.0);
    out[4] = sigmoid((-5.0 - v) / 14.0);
    out[5] = 1400.0 / (1.0 + ((5.0 - v) / 6.0).exp()).sqrt() * sigmoid((v - 35.0) / 15.0) + 80.0;
    out[6] = sigmoid((-56.86 - v) / 9.03).powi(2);
    out[7] = sigmoid((-60.0 - v) / 5.0)
        * (0.1 * sigmoid((v + 35.0) / 5.0) + 0.1 * sigmoid((v - 50.0) / 200.0));
    let hj_inf = sigmoid((v + 71.55) / 7.43).powi(2);
    let (a_h, b_h, a_j, b_j) = if v < -40.0 {
        (
            0.057 * (-(v + 80.0) / 6.8).exp(),
            2.7 * (0.079 * v).exp() + 310_000.0 * (0.3485 * v).exp(),
            (-25_428.0 * (0.2444 * v).exp() - 6.948e-6 * (-0.04391 * v).exp()) * (v + 37.78)
                / (1.0 + (0.311 * (v + 79.23)).exp()),
            0.02424 * (-0.01052 * v).exp() / (1.0 + (-0.1378 * (v + 40.14)).exp()),
        )
    } else {
        (
            0.0,
            0.77 / (0.13 * (1.0 + ((v + 10.66) / -11.1).exp())),
            0.0,
            0.6 * (0.057 * v).exp() / (1.0 + (-0.1 * (v + 32.0)).exp()),
        )
    };
    out[8] = hj_inf;
    out[9] = 1.0 / (a_h + b_h);
    out[10] = hj_inf;
    out[11] = 1.0 / (a_j + b_j);
    out[12] = sigmoid((-8.0 - v) / 7.5);
    out[13] = (1.4 * sigmoid((-35.0 - v) / 13.0) + 0.25) * 1.4 * sigmoid((v + 5.0) / 5.0)
        + sigmoid((50.0 - v) / 20.0);
    out[14] = sigmoid((v + 20.0) / 7.0);
    out[15] = 1102.5 * (-(v + 27.0).powi(2) / 225.0).exp()
        + 200.0 * sigmoid((13.0 - v) / 10.0)
        + 180.0 * sigmoid((v + 30.0) / 10.0)
        + 20.0;
    out[16] = 0.67 * sigmoid((v + 35.0) / 7.0) + 0.33;
    out[17] = 562.0 * (-(v + 27.0).powi(2) / 240.0).exp()
        + 31.0 * sigmoid((25.0 - v) / 10.0)
        + 80.0 * sigmoid((v + 30.0) / 10.0);
    out[18] = sigmoid((v + 20.0) / 5.0);
    out[19] = 85.0 * (-(v + 45.0).powi(2) / 320.0).exp() + 5.0 * sigmoid((v - 20.0) / 5.0) + 3.0;
    out[20] = sigmoid((20.0 - v) / 6.0);
    out[21] = 9.5 * (-(v + 40.0).powi(2) / 1800.0).exp() + 0.8;
    out[22] = sigmoid((v + 28.0) / 5.0);
    out[23] = 1000.0 * (-(v + 67.0).powi(2) / 1000.0).exp() + 8.0;
    // ICaL driving factors: i_CaL = g d f f2 fCass (c1 Ca_ss - c2 Ca_o).
    let vv = v - 15.0;
    if vv.abs() < 1e-7 {
        // Limit of x / (exp(2x F/RT) - 1) at x = 0 is RT / 2F.
        out[24] = 0.5 * F;
        out[25] = 2.0 * F;
    } else {
        let e2 = (2.0 * vv / RTF).exp();
        let a = 4.0 * vv * F / RTF / (e2 - 1.0);
        out[24] = 0.25 * a * e2;
        out[25] = a;
    }
    out[26] = (0.35 * v / RTF).exp();
    out[27] = (-0.65 * v / RTF).exp();
    out[28] = 1.0 / (1.0 + 0.1245 * (-0.1 * v / RTF).exp() + 0.0353 * (-v / RTF).exp());
    out[29] = 1.0 / (1.0 + ((25.0 - v) / 5.98).exp());
}

/// Moves the endocardial s-gate pair into the s-gate slot (pair 9) for endocardial cells, so
/// that the update itself has no per-cell branch.
#[inline(always)]
fn select_s_gate(p: &Tt06Params, vt: &mut [f64]) {
    if p.endo_s_gate {
        vt[2 * EPI_S_PAIR] = vt[2 * ENDO_S_PAIR];
        vt[2 * EPI_S_PAIR + 1] = vt[2 * ENDO_S_PAIR + 1];
    }
}

/// The table stores decay factors `exp(-dt / tau)` in place of the time constants.
fn to_decay(vt: &mut [f64], dt_ms: f64) {
    for k in 0..N_PAIRS {
        vt[2 * k + 1] = (-dt_ms / vt[2 * k + 1]).exp();
    }
}

/// Concentration-dependent part: currents, fluxes and the non-gate derivatives.
struct Eval {
    dv: f64,
    dcai: f64,
    dcasr: f64,
    dcass: f64,
    dnai: f64,
    dki: f64,
    fcass_inf: f64,
    fcass_tau: f64,
    /// R' is linear in itself: dR/dt = k4 - (k2 Ca_ss + k4) R; `r_rate` is 1 / tau.
    r_inf: f64,
    r_rate: f64,
}

#[inline(always)]
fn eval<Y: CellView + ?Sized, W: CellView + ?Sized>(
    p: &Tt06Params,
    iks_scale: f64,
    y: &Y,
    vt: &W,
) -> Eval {
    let v = y.at(0);
    let (xr1, xr2, xs, m, h, j) = (y.at(1), y.at(2), y.at(3), y.at(4), y.at(5), y.at(6));
    let (d, f, f2, fcass, s, r) = (y.at(7), y.at(8), y.at(9), y.at(10), y.at(11), y.at(12));
    let (ca_i, ca_sr, ca_ss, r_prime, na_i, k_i) =
        (y.at(13), y.at(14), y.at(15), y.at(16), y.at(17), y.at(18));
    let k_o = p.k_o_mm;

    // Inlined ln/exp (fastmath) so that the block loop over cells vectorises.
    let e_na = RTF * fastmath::ln(NA_O / na_i);
    let e_k = RTF * fastmath::ln(k_o / k_i);
    let e_ks = RTF * fastmath::ln((k_o + P_KNA * NA_O) / (k_i + P_KNA * na_i));
    let e_ca = 0.5 * RTF * fastmath::ln(CA_O / ca_i);

    // Currents (uA/uF).
    let i_na = p.g_na * m * m * m * h * j * (v - e_na);
    let i_cal = p.g_cal * d * f * f2 * fcass * (vt.at(24) * ca_ss - vt.at(25) * CA_O);
    let i_to = p.g_to * r * s * (v - e_k);
    let i_kr = p.g_kr * (k_o / 5.4).sqrt() * xr1 * xr2 * (v - e_k);
    let i_ks = p.g_ks * iks_scale * xs * xs * (v - e_ks);
    // Divisions are the costliest vector operations left, so fractions are combined
    // algebraically where that is exact up to round-off: here a/(a + b) with a = 0.1 / da
    // and b = nb / db is 0.1 db / (0.1 db + nb da).
    let da_k1 = 1.0 + fastmath::exp(0.06 * (v - e_k - 200.0));
    let nb_k1 =
        3.0 * fastmath::exp(0.0002 * (v - e_k + 100.0)) + fastmath::exp(0.1 * (v - e_k - 10.0));
    let db_k1 = 1.0 + fastmath::exp(-0.5 * (v - e_k));
    let x_k1 = 0.1 * db_k1 / (0.1 * db_k1 + nb_k1 * da_k1);
    let i_k1 = p.g_k1 * x_k1 * (v - e_k);
    let (e_gam, e_gam1) = (vt.at(26), vt.at(27));
    let i_naca = 1000.0
        * (e_gam * na_i * na_i * na_i * CA_O - e_gam1 * NA_O * NA_O * NA_O * ca_i * 2.5)
        / ((87.5f64.powi(3) + NA_O.powi(3)) * (1.38 + CA_O) * (1.0 + 0.1 * e_gam1));
    let i_nak = 2.724 * k_o / (k_o + 1.0) * na_i / (na_i + 40.0) * vt.at(28);
    let i_pca = 0.1238 * ca_i / (ca_i + 0.0005);
    let i_pk = 0.0146 * (v - e_k) * vt.at(29);
    let i_bna = 0.00029 * (v - e_na);
    let i_bca = p.g_bca * (v - e_ca);

    // Calcium handling.
    // Calcium handling, with nested fractions 1 / (1 + c / x^2) written x^2 / (x^2 + c) and
    // constant quotients folded into one factor (one division each instead of two).
    let ca_sr2 = ca_sr * ca_sr;
    let kcasr = 2.5 - 1.5 * ca_sr2 / (ca_sr2 + 1.5 * 1.5);
    let k2 = 0.045 * kcasr;
    // O = k1 Ca_ss^2 R' / (0.06 + k1 Ca_ss^2) with k1 = 0.15 / kcasr.
    let ca_ss2 = ca_ss * ca_ss;
    let o = 0.15 * ca_ss2 * r_prime / (0.06 * kcasr + 0.15 * ca_ss2);
    let i_rel = 0.102 * o * (ca_sr - ca_ss);
    let ca_i2 = ca_i * ca_i;
    let i_up = 0.006375 * ca_i2 / (ca_i2 + 0.00025 * 0.00025);
    let i_leak = 0.00036 * (ca_sr - ca_i);
    let i_xfer = 0.0038 * (ca_ss - ca_i);
    let bc = (ca_i + 0.001) * (ca_i + 0.001);
    let bufc = bc / (bc + 0.2 * 0.001);
    let bsr = (ca_sr + 0.3) * (ca_sr + 0.3);
    let bufsr = bsr / (bsr + 10.0 * 0.3);
    let bss = (ca_ss + 0.00025) * (ca_ss + 0.00025);
    let bufss = bss / (bss + 0.4 * 0.00025);
    let dcai = bufc
        * ((i_leak - i_up) * (V_SR / V_C) + i_xfer
            - (i_bca + i_pca - 2.0 * i_naca) * (CM / (2.0 * V_C * F)));
    let dcasr = bufsr * (i_up - (i_rel + i_leak));
    let dcass =
        bufss * (-i_cal * (CM / (2.0 * V_SS * F)) + i_rel * (V_SR / V_SS) - i_xfer * (V_C / V_SS));
    let dnai = -(i_na + i_bna + 3.0 * i_nak + 3.0 * i_naca) * (CM / (V_C * F));
    let dki = -(i_k1 + i_to + i_kr + i_ks + i_pk - 2.0 * i_nak) * (CM / (V_C * F));
    let dv =
        -(i_k1 + i_to + i_kr + i_ks + i_cal + i_nak + i_na + i_bna + i_naca + i_bca + i_pk + i_pca);

    let fcass_den = 1.0 / (1.0 + ca_ss2 * (1.0 / (0.05 * 0.05)));
    let rp_rate = k2 * ca_ss + 0.005;
    let r_tau = 1.0 / rp_rate;
    Eval {
        dv,
        dcai,
        dcasr,
        dcass,
        dnai,
        dki,
        fcass_inf: 0.6 * fcass_den + 0.4,
        fcass_tau: 80.0 * fcass_den + 2.0,
        r_inf: 0.005 * r_tau,
        r_rate: rp_rate,
    }
}

impl TenTusscher2006 {
    /// Shared update given voltage terms with decay factors (exact or tabulated); `vt`'s
    /// pair 9 must already be this cell's s-gate (see [`select_s_gate`]).
    #[inline(always)]
    fn advance<Y: CellViewMut + ?Sized, W: CellView + ?Sized>(
        p: &Tt06Params,
        iks_scale: f64,
        y: &mut Y,
        vt: &W,
        stim: f64,
        dt: f64,
    ) {
        let e = eval(p, iks_scale, y, vt);
        for k in 0..N_PAIRS - 1 {
            let st = PAIR_STATE[k];
            let (inf, decay) = (vt.at(2 * k), vt.at(2 * k + 1));
            y.set(st, inf + (y.at(st) - inf) * decay);
        }
        y.set(10, rush_larsen(y.at(10), e.fcass_inf, e.fcass_tau, dt));
        y.set(0, y.at(0) + dt * (e.dv + stim));
        y.set(13, y.at(13) + dt * e.dcai);
        y.set(14, y.at(14) + dt * e.dcasr);
        y.set(15, y.at(15) + dt * e.dcass);
        // Rush-Larsen with the rate rather than the time constant (one division fewer).
        let r16 = e.r_inf + (y.at(16) - e.r_inf) * fastmath::exp(-dt * e.r_rate);
        y.set(16, r16);
        y.set(17, y.at(17) + dt * e.dnai);
        // The stimulus current (-stim uA/uF) is carried by K+.
        y.set(18, y.at(18) + dt * (e.dki + stim * CM / (V_C * F)));
    }
}

impl CellModel for TenTusscher2006 {
    type Params = Tt06Params;
    type Table = VoltageTable;
    const N_STATES: usize = 19;
    const CAI_INDEX: Option<usize> = Some(13);

    fn state_names(&self) -> &'static [&'static str] {
        &TT06_STATE_NAMES
    }

    fn params(&self, cell_type: CellType, condition: CellCondition) -> Tt06Params {
        let rm = Remodelling::of(condition);
        let (g_to, g_ks, endo_s_gate) = match cell_type {
            CellType::Endo => (0.073, 0.392, true),
            CellType::Mid => (0.294, 0.098, false),
            CellType::Epi => (0.294, 0.392, false),
        };
        Tt06Params {
            g_na: 14.838 * rm.ina,
            g_cal: 3.98e-5 * rm.ical,
            g_kr: 0.153 * rm.ikr,
            g_ks,
            g_to: g_to * rm.ito,
            g_k1: 5.405 * rm.ik1,
            g_bca: 0.000592 * rm.icab,
            k_o_mm: 5.4 + (rm.ko_mm - Remodelling::HEALTHY.ko_mm),
            endo_s_gate,
        }
    }

    fn initial_state(&self, _p: &Tt06Params, y: &mut [f64]) {
        y[..19].copy_from_slice(&TT06_INITIAL);
    }

    fn rhs(&self, p: &Tt06Params, iks_scale: f64, y: &[f64], dy: &mut [f64]) {
        let mut vt = [0.0; NV];
        v_terms(y[0], &mut vt);
        let e = eval(p, iks_scale, y, &vt[..]);
        let s_pair = if p.endo_s_gate {
            ENDO_S_PAIR
        } else {
            EPI_S_PAIR
        };
        for k in 0..N_PAIRS - 1 {
            let pair = if k == EPI_S_PAIR { s_pair } else { k };
            let st = PAIR_STATE[k];
            dy[st] = (vt[2 * pair] - y[st]) / vt[2 * pair + 1];
        }
        dy[0] = e.dv;
        dy[10] = (e.fcass_inf - y[10]) / e.fcass_tau;
        dy[13] = e.dcai;
        dy[14] = e.dcasr;
        dy[15] = e.dcass;
        dy[16] = (e.r_inf - y[16]) * e.r_rate;
        dy[17] = e.dnai;
        dy[18] = e.dki;
    }

    #[inline(always)]
    fn step(&self, p: &Tt06Params, iks_scale: f64, y: &mut [f64], stim_mv_per_ms: f64, dt_ms: f64) {
        let mut vt = [0.0; NV];
        v_terms(y[0], &mut vt);
        to_decay(&mut vt, dt_ms);
        select_s_gate(p, &mut vt);
        Self::advance(p, iks_scale, y, &vt[..], stim_mv_per_ms, dt_ms);
    }

    fn table(&self, dt_ms: f64) -> VoltageTable {
        VoltageTable::build(NV, |v, row| {
            v_terms(v, row);
            to_decay(row, dt_ms);
        })
    }

    #[inline(always)]
    fn step_with(
        &self,
        table: &VoltageTable,
        p: &Tt06Params,
        iks_scale: f64,
        y: &mut [f64],
        stim_mv_per_ms: f64,
        dt_ms: f64,
    ) {
        let mut vt = [0.0; NV];
        Tt06Lanes::voltage_terms(table, p, y[0], dt_ms, &mut vt);
        Self::advance(p, iks_scale, y, &vt[..], stim_mv_per_ms, dt_ms);
    }

    fn max_dt_ms(&self) -> f64 {
        // Forward Euler on V through the INa upstroke and on the dyadic Ca_ss; the Niederer
        // benchmark's coarsest step.
        0.05
    }

    /// Vectorised over the block's cells: see [`dispatch_block_step`].
    #[inline(never)]
    fn step_block(
        &self,
        table: &VoltageTable,
        params: &[Tt06Params],
        param_index: &[u8],
        iks: &[f32],
        v: &mut [f64],
        stim: &[f64],
        block: &mut [f64],
        dt_ms: f64,
    ) {
        dispatch_block_step::<Tt06Lanes, NV, { TT06_INITIAL.len() - 1 }, false>(
            table,
            params,
            param_index,
            iks,
            v,
            stim,
            block,
            dt_ms,
        );
    }
}

/// Ten Tusscher's part of the shared block step.
struct Tt06Lanes;

impl LaneKernel for Tt06Lanes {
    type P = Tt06Params;
    const PAD_V: f64 = TT06_INITIAL[0];

    #[inline(always)]
    fn voltage_terms(table: &VoltageTable, p: &Tt06Params, v: f64, dt_ms: f64, row: &mut [f64]) {
        if !table.lookup(v, row) {
            v_terms(v, row);
            to_decay(row, dt_ms);
        }
        select_s_gate(p, row);
    }

    #[inline(always)]
    fn advance<Y: CellViewMut + ?Sized, W: CellView + ?Sized>(
        p: &Tt06Params,
        iks_scale: f64,
        y: &mut Y,
        vt: &W,
        stim_mv_per_ms: f64,
        dt_ms: f64,
    ) {
        TenTusscher2006::advance(p, iks_scale, y, vt, stim_mv_per_ms, dt_ms);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The tabulated step (tissue) follows the exact step (single cell) through a whole action
    /// potential: V within 0.05 mV, far below the forward-Euler error at this dt (the table's
    /// interpolation error is ~1e-5 relative).
    #[test]
    fn tabulated_step_matches_exact_step_over_an_action_potential() {
        let m = TenTusscher2006;
        for ty in [CellType::Endo, CellType::Epi] {
            let p = m.params(ty, CellCondition::Healthy);
            let dt = 0.02;
            let table = m.table(dt);
            let mut a = TT06_INITIAL;
            let mut b = TT06_INITIAL;
            let mut worst: f64 = 0.0;
            for k in 0..25_000 {
                let stim = if k < 50 { 52.0 } else { 0.0 };
                m.step(&p, 1.0, &mut a, stim, dt);
                m.step_with(&table, &p, 1.0, &mut b, stim, dt);
                worst = worst.max((a[0] - b[0]).abs());
            }
            eprintln!("{ty:?}: tabulated vs exact max |dV| {worst:.2e} mV");
            assert!(worst < 0.05, "{ty:?}: max |dV| {worst} mV");
        }
    }

    /// The SSE2 and AVX2 builds of the block step agree bit for bit (no FMA either way), and
    /// the SSE2 one with the per-cell step (the integration test covers the dispatched one).
    #[test]
    fn block_step_builds_agree_bitwise() {
        crate::ionic::check_block_builds::<_, Tt06Lanes, NV, 18>(&TenTusscher2006, &TT06_INITIAL);
    }
}
