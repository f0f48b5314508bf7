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

use super::{CellModel, Scenario, remodelling::Remodelling, rush_larsen, table::VoltageTable};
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
    /// R' is linear in itself: dR/dt = k4 - (k2 Ca_ss + k4) R.
    r_inf: f64,
    r_tau: f64,
}

#[inline(always)]
fn eval(p: &Tt06Params, iks_scale: f64, y: &[f64], vt: &[f64]) -> Eval {
    let v = y[0];
    let (xr1, xr2, xs, m, h, j) = (y[1], y[2], y[3], y[4], y[5], y[6]);
    let (d, f, f2, fcass, s, r) = (y[7], y[8], y[9], y[10], y[11], y[12]);
    let (ca_i, ca_sr, ca_ss, r_prime, na_i, k_i) = (y[13], y[14], y[15], y[16], y[17], y[18]);
    let k_o = p.k_o_mm;

    let e_na = RTF * (NA_O / na_i).ln();
    let e_k = RTF * (k_o / k_i).ln();
    let e_ks = RTF * ((k_o + P_KNA * NA_O) / (k_i + P_KNA * na_i)).ln();
    let e_ca = 0.5 * RTF * (CA_O / ca_i).ln();

    // Currents (uA/uF).
    let i_na = p.g_na * m * m * m * h * j * (v - e_na);
    let i_cal = p.g_cal * d * f * f2 * fcass * (vt[24] * ca_ss - vt[25] * CA_O);
    let i_to = p.g_to * r * s * (v - e_k);
    let i_kr = p.g_kr * (k_o / 5.4).sqrt() * xr1 * xr2 * (v - e_k);
    let i_ks = p.g_ks * iks_scale * xs * xs * (v - e_ks);
    let a_k1 = 0.1 / (1.0 + (0.06 * (v - e_k - 200.0)).exp());
    let b_k1 = (3.0 * (0.0002 * (v - e_k + 100.0)).exp() + (0.1 * (v - e_k - 10.0)).exp())
        / (1.0 + (-0.5 * (v - e_k)).exp());
    let i_k1 = p.g_k1 * a_k1 / (a_k1 + b_k1) * (v - e_k);
    let (e_gam, e_gam1) = (vt[26], vt[27]);
    let i_naca = 1000.0
        * (e_gam * na_i * na_i * na_i * CA_O - e_gam1 * NA_O * NA_O * NA_O * ca_i * 2.5)
        / ((87.5f64.powi(3) + NA_O.powi(3)) * (1.38 + CA_O) * (1.0 + 0.1 * e_gam1));
    let i_nak = 2.724 * k_o / (k_o + 1.0) * na_i / (na_i + 40.0) * vt[28];
    let i_pca = 0.1238 * ca_i / (ca_i + 0.0005);
    let i_pk = 0.0146 * (v - e_k) * vt[29];
    let i_bna = 0.00029 * (v - e_na);
    let i_bca = p.g_bca * (v - e_ca);

    // Calcium handling.
    let kcasr = 2.5 - 1.5 / (1.0 + (1.5 / ca_sr).powi(2));
    let k1 = 0.15 / kcasr;
    let k2 = 0.045 * kcasr;
    let o = k1 * ca_ss * ca_ss * r_prime / (0.06 + k1 * ca_ss * ca_ss);
    let i_rel = 0.102 * o * (ca_sr - ca_ss);
    let i_up = 0.006375 / (1.0 + 0.00025f64.powi(2) / (ca_i * ca_i));
    let i_leak = 0.00036 * (ca_sr - ca_i);
    let i_xfer = 0.0038 * (ca_ss - ca_i);
    let bufc = 1.0 / (1.0 + 0.2 * 0.001 / (ca_i + 0.001).powi(2));
    let bufsr = 1.0 / (1.0 + 10.0 * 0.3 / (ca_sr + 0.3).powi(2));
    let bufss = 1.0 / (1.0 + 0.4 * 0.00025 / (ca_ss + 0.00025).powi(2));
    let dcai = bufc
        * ((i_leak - i_up) * V_SR / V_C + i_xfer
            - (i_bca + i_pca - 2.0 * i_naca) * CM / (2.0 * V_C * F));
    let dcasr = bufsr * (i_up - (i_rel + i_leak));
    let dcass =
        bufss * (-i_cal * CM / (2.0 * V_SS * F) + i_rel * V_SR / V_SS - i_xfer * V_C / V_SS);
    let dnai = -(i_na + i_bna + 3.0 * i_nak + 3.0 * i_naca) / (V_C * F) * CM;
    let dki = -(i_k1 + i_to + i_kr + i_ks + i_pk - 2.0 * i_nak) / (V_C * F) * CM;
    let dv =
        -(i_k1 + i_to + i_kr + i_ks + i_cal + i_nak + i_na + i_bna + i_naca + i_bca + i_pk + i_pca);

    let cass_ratio = (ca_ss / 0.05).powi(2);
    let rp_rate = k2 * ca_ss + 0.005;
    Eval {
        dv,
        dcai,
        dcasr,
        dcass,
        dnai,
        dki,
        fcass_inf: 0.6 / (1.0 + cass_ratio) + 0.4,
        fcass_tau: 80.0 / (1.0 + cass_ratio) + 2.0,
        r_inf: 0.005 / rp_rate,
        r_tau: 1.0 / rp_rate,
    }
}

impl TenTusscher2006 {
    /// Shared update given voltage terms with decay factors (exact or tabulated).
    #[inline(always)]
    fn advance(p: &Tt06Params, iks_scale: f64, y: &mut [f64], vt: &[f64], stim: f64, dt: f64) {
        let e = eval(p, iks_scale, y, vt);
        let s_pair = if p.endo_s_gate {
            ENDO_S_PAIR
        } else {
            EPI_S_PAIR
        };
        for k in 0..N_PAIRS - 1 {
            let pair = if k == EPI_S_PAIR { s_pair } else { k };
            let st = PAIR_STATE[k];
            let (inf, decay) = (vt[2 * pair], vt[2 * pair + 1]);
            y[st] = inf + (y[st] - inf) * decay;
        }
        y[10] = rush_larsen(y[10], e.fcass_inf, e.fcass_tau, dt);
        y[0] += dt * (e.dv + stim);
        y[13] += dt * e.dcai;
        y[14] += dt * e.dcasr;
        y[15] += dt * e.dcass;
        y[16] = rush_larsen(y[16], e.r_inf, e.r_tau, dt);
        y[17] += dt * e.dnai;
        // The stimulus current (-stim uA/uF) is carried by K+.
        y[18] += dt * (e.dki + stim * CM / (V_C * F));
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

    fn params(&self, cell_type: CellType, scenario: Scenario) -> Tt06Params {
        let rm = Remodelling::of(scenario);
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
        let e = eval(p, iks_scale, y, &vt);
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
        dy[16] = (e.r_inf - y[16]) / e.r_tau;
        dy[17] = e.dnai;
        dy[18] = e.dki;
    }

    #[inline(always)]
    fn step(&self, p: &Tt06Params, iks_scale: f64, y: &mut [f64], stim_mv_per_ms: f64, dt_ms: f64) {
        let mut vt = [0.0; NV];
        v_terms(y[0], &mut vt);
        to_decay(&mut vt, dt_ms);
        Self::advance(p, iks_scale, y, &vt, stim_mv_per_ms, dt_ms);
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
        if !table.lookup(y[0], &mut vt) {
            v_terms(y[0], &mut vt);
            to_decay(&mut vt, dt_ms);
        }
        Self::advance(p, iks_scale, y, &vt, stim_mv_per_ms, dt_ms);
    }

    fn max_dt_ms(&self) -> f64 {
        // Forward Euler on V through the INa upstroke and on the dyadic Ca_ss; the Niederer
        // benchmark's coarsest step.
        0.05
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
            let p = m.params(ty, Scenario::Healthy);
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
}
