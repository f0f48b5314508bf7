//! ToR-ORd (Tomek et al. 2019, eLife 8:e48890) human ventricular model, 43 states, ported from
//! the published equations as encoded in the authors' CellML (`ToRORd_fkatp_{endo,mid,epi}`,
//! repository jtmff/torord): the fkatp variant, whose IKATP is off unless a condition opens it.
//!
//! Remodelling (paper supplement Table 2): ko, the IKATP open fraction (`fkatp`), and
//! multipliers of GNa, PCa (ICaL with its Na and K components), GKr, Gto, GK1, PCab, the CaMKII
//! autophosphorylation rate `aCaMK` and the phosphorylated-release time constant `tau_relp`.
//! Per-cell IKs scaling multiplies GKs.
//!
//! The stimulus is carried by potassium (`dki/dt` includes it, as in the CellML).

use super::{
    CellCondition, CellModel, CellView, CellViewMut, LaneKernel, dispatch_block_step, fastmath,
    remodelling::Remodelling, rush_larsen, table::VoltageTable,
};
use crate::mesh::CellType;

pub const TORORD_STATE_NAMES: [&str; 43] = [
    "v", "CaMKt", "nai", "nass", "ki", "kss", "cass", "cansr", "cajsr", "cai", "m", "h", "j", "hp",
    "jp", "mL", "hL", "hLp", "a", "iF", "iS", "ap", "iFp", "iSp", "d", "ff", "fs", "fcaf", "fcas",
    "jca", "ffp", "fcafp", "nca_ss", "nca_i", "C1", "C2", "C3", "I", "O", "xs1", "xs2", "Jrel_np",
    "Jrel_p",
];

/// Initial conditions of the authors' CellML files, by cell type.
pub const TORORD_INITIAL_ENDO: [f64; 43] = [
    -88.7638, 0.0111, 12.1025, 12.1029, 142.3002, 142.3002, 7.0305e-5, 1.5211, 1.5214, 8.1583e-5,
    8.0572e-4, 0.8286, 0.8284, 0.6707, 0.8281, 1.629e-4, 0.5255, 0.2872, 9.5098e-4, 0.9996, 0.5936,
    4.8454e-4, 0.9996, 0.6538, 8.1084e-9, 1.0, 0.939, 1.0, 0.9999, 1.0, 1.0, 1.0, 6.6462e-4,
    0.0012, 7.0344e-4, 8.5109e-4, 0.9981, 1.3289e-5, 3.7585e-4, 0.248, 1.7707e-4, 1.6129e-22,
    1.2475e-20,
];
pub const TORORD_INITIAL_EPI: [f64; 43] = [
    -89.14, 0.0129, 12.8363, 12.8366, 142.6951, 142.6951, 5.7672e-5, 1.8119, 1.8102, 6.6309e-5,
    7.4303e-4, 0.836, 0.8359, 0.6828, 0.8357, 1.5166e-4, 0.5401, 0.3034, 9.2716e-4, 0.9996, 0.9996,
    4.724e-4, 0.9996, 0.9996, 0.0, 1.0, 0.9485, 1.0, 0.9999, 1.0, 1.0, 1.0, 3.0853e-4, 5.3006e-4,
    6.7941e-4, 8.2869e-4, 0.9982, 9.5416e-6, 2.7561e-4, 0.2309, 1.6975e-4, 2.8189e-24, 0.0,
];
pub const TORORD_INITIAL_MID: [f64; 43] = [
    -89.1704, 0.0192, 15.0038, 15.0043, 143.0403, 143.0402, 6.5781e-5, 1.9557, 1.9593, 8.166e-5,
    7.3818e-4, 0.8365, 0.8363, 0.6838, 0.8358, 1.5079e-4, 0.5327, 0.2834, 9.2527e-4, 0.9996,
    0.5671, 4.7143e-4, 0.9996, 0.6261, 0.0, 1.0, 0.92, 1.0, 0.9998, 1.0, 1.0, 1.0, 5.1399e-4,
    0.0012, 6.956e-4, 8.2672e-4, 0.9979, 1.8784e-5, 5.4206e-4, 0.2653, 1.6921e-4, 0.0, 0.0,
];

/// Conductances and condition settings of one (cell type, condition).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TorordParams {
    pub cell_type: CellType,
    pub ko_mm: f64,
    pub fkatp: f64,
    pub g_na: f64,
    pub g_nal: f64,
    pub g_to: f64,
    pub p_ca: f64,
    pub g_kr: f64,
    pub g_ks: f64,
    pub g_k1: f64,
    pub g_ncx: f64,
    pub p_nak: f64,
    pub g_kb: f64,
    pub p_cab: f64,
    pub up_scale: f64,
    pub cmdn_max: f64,
    pub jrel_scale: f64,
    pub a_camk: f64,
    pub tau_relp_scale: f64,
    /// Derived constants (no state dependence): E_Cl, extracellular activity coefficients and
    /// the IKATP conductance `fkatp gkatp (ko/5)^0.24 / (1 + (A_atp/K_atp)^2)`.
    pub e_cl_mv: f64,
    pub gamma_1o: f64,
    pub gamma_cao: f64,
    pub g_katp: f64,
}

#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ToRORd;

const R: f64 = 8314.0;
const T: f64 = 310.0;
const F: f64 = 96485.0;
const RTF: f64 = R * T / F;
const NAO: f64 = 140.0;
const CAO: f64 = 1.8;
const CLO: f64 = 150.0;
const CLI: f64 = 24.0;
// Geometry (cm, uL). The model uses 3.14, not pi: kept, since volumes scale every flux.
#[allow(clippy::approx_constant)]
const PI_MODEL: f64 = 3.14;
const L_CM: f64 = 0.01;
const RAD_CM: f64 = 0.0011;
const VCELL: f64 = 1000.0 * PI_MODEL * RAD_CM * RAD_CM * L_CM;
const AGEO: f64 = 2.0 * PI_MODEL * RAD_CM * RAD_CM + 2.0 * PI_MODEL * RAD_CM * L_CM;
const ACAP: f64 = 2.0 * AGEO;
const VMYO: f64 = 0.68 * VCELL;
const VNSR: f64 = 0.0552 * VCELL;
const VJSR: f64 = 0.0048 * VCELL;
const VSS: f64 = 0.02 * VCELL;

/// Voltage-gated states (Rush-Larsen from tabulated or exact voltage terms), one
/// (steady state, time constant) pair each; pairs 24..28 are the epicardial variants of
/// iF, iS, iFp, iSp.
const N_PAIRS: usize = 28;
const PAIR_STATE: [usize; 24] = [
    10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22, 23, 24, 25, 26, 27, 28, 29, 30, 31, 39, 40,
];
/// (pair of the endo/mid variant, pair of the epi variant).
const EPI_PAIRS: [(usize, usize); 4] = [(9, 24), (10, 25), (12, 26), (13, 27)];
/// Columns of voltage-only current factors after the pairs.
const C_AFCAF: usize = 56;
const C_AIF: usize = 57;
const C_E1U: usize = 58;
const C_E2U: usize = 59;
const C_GHK1: usize = 60;
const C_GHK2: usize = 61;
/// 8 IKr rates: alpha, beta, alpha_2, beta_2, alpha_i, beta_i, alpha_C2ToI, beta_ItoC2.
const C_IKR: usize = 62;
const C_HCA: usize = 70;
const C_HNA: usize = 71;
const C_KNAI: usize = 72;
const C_KNAO: usize = 73;
const C_XKB: usize = 74;
const NV: usize = 75;
/// States integrated by Rush-Larsen with concentration-dependent rates: nca_ss, nca_i,
/// Jrel_np, Jrel_p.
const RL_CA: [usize; 4] = [32, 33, 41, 42];
/// States integrated by forward Euler: V, CaMK, concentrations, the IKr Markov chain.
const EULER: [usize; 15] = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 34, 35, 36, 37, 38];

struct Eval {
    inf: [f64; 4],
    tau: [f64; 4],
    /// Derivatives of the `EULER` states (no stimulus).
    d: [f64; 15],
    /// Total rate out of each IKr chain state (1/ms), in `EULER` order (C1, C2, C3, I, O):
    /// the coarse step's exponential update of the chain.
    ikr_out: [f64; 5],
}

#[inline(always)]
fn sig(x: f64) -> f64 {
    1.0 / (1.0 + x.exp())
}

/// `u / (exp(z u) - 1)` with its limit `1/z` at u = 0 (GHK flux at V = 0).
#[inline(always)]
fn ghk(u: f64, z: f64) -> f64 {
    let zu = z * u;
    if zu.abs() < 1e-7 {
        (1.0 - 0.5 * zu) / z
    } else {
        u / zu.exp_m1()
    }
}

/// The Debye-Hueckel constant `1.82e6 (74 T)^-1.5` (pinned against `powf` by a test).
const DEBYE_A: f64 = 0.523_819_024_728_204_7;

/// Debye-Hueckel activity coefficient for valence^2 `z2` at ionic strength `i`.
#[inline(always)]
fn gamma(z2: f64, i: f64) -> f64 {
    let s = i.sqrt();
    fastmath::exp(-DEBYE_A * z2 * (s / (1.0 + s) - 0.3 * i))
}

/// Sodium-calcium exchanger current of one compartment (before its fraction and allo factor).
#[inline(always)]
fn ncx(hca: f64, hna: f64, na: f64, ca: f64) -> f64 {
    const KNA1: f64 = 15.0;
    const KNA2: f64 = 5.0;
    const KNA3: f64 = 88.12;
    const KASYMM: f64 = 12.5;
    const WNA: f64 = 6.0e4;
    const WCA: f64 = 6.0e4;
    const WNACA: f64 = 5.0e3;
    const KCAON: f64 = 1.5e6;
    const KCAOFF: f64 = 5.0e3;
    let h1 = 1.0 + na / KNA3 * (1.0 + hna);
    let h2 = na * hna / (KNA3 * h1);
    let h3 = 1.0 / h1;
    let h4 = 1.0 + na / KNA1 * (1.0 + na / KNA2);
    let h5 = na * na / (h4 * KNA1 * KNA2);
    let h6 = 1.0 / h4;
    let h7 = 1.0 + NAO / KNA3 * (1.0 + 1.0 / hna);
    let h8 = NAO / (KNA3 * hna * h7);
    let h9 = 1.0 / h7;
    let h10 = KASYMM + 1.0 + NAO / KNA1 * (1.0 + NAO / KNA2);
    let h11 = NAO * NAO / (h10 * KNA1 * KNA2);
    let h12 = 1.0 / h10;
    let k1 = h12 * CAO * KCAON;
    let k2 = KCAOFF;
    let k3p = h9 * WCA;
    let k3pp = h8 * WNACA;
    let k3 = k3p + k3pp;
    let k4p = h3 * WCA / hca;
    let k4pp = h2 * WNACA;
    let k4 = k4p + k4pp;
    let k5 = KCAOFF;
    let k6 = h6 * ca * KCAON;
    let k7 = h5 * h2 * WNA;
    let k8 = h8 * h11 * WNA;
    let x1 = k2 * k4 * (k7 + k6) + k5 * k7 * (k2 + k3);
    let x2 = k1 * k7 * (k4 + k5) + k4 * k6 * (k1 + k8);
    let x3 = k1 * k3 * (k7 + k6) + k8 * k6 * (k2 + k3);
    let x4 = k2 * k8 * (k4 + k5) + k3 * k5 * (k1 + k8);
    // One division for the four state fractions; allo = 1 / (1 + (K/ca)^2) as
    // ca^2 / (ca^2 + K^2) (divisions are the costliest vector operations left).
    let inv_sum = 1.0 / (x1 + x2 + x3 + x4);
    let (e1, e2, e3, e4) = (x1 * inv_sum, x2 * inv_sum, x3 * inv_sum, x4 * inv_sum);
    let allo = ca * ca / (ca * ca + 1.5e-4 * 1.5e-4);
    let j_na = 3.0 * (e4 * k7 - e1 * k8) + e3 * k4pp - e2 * k3pp;
    let j_ca = e2 * k2 - e1 * k1;
    allo * (j_na + 2.0 * j_ca)
}

/// All voltage-only quantities at `v`: pairs (steady state, time constant in ms) then the
/// current factors (see the `C_*` columns).
#[inline(always)]
fn v_terms(v: f64, o: &mut [f64]) {
    let u = v / RTF;
    let mss = sig(-(v + 56.86) / 9.03).powi(2);
    let tm = 0.1292 * (-((v + 45.79) / 15.54).powi(2)).exp()
        + 0.06487 * (-((v - 4.823) / 51.12).powi(2)).exp();
    let (ah, bh, aj, bj) = if v >= -40.0 {
        (
            0.0,
            0.77 / (0.13 * (1.0 + (-(v + 10.66) / 11.1).exp())),
            0.0,
            0.6 * (0.057 * v).exp() / (1.0 + (-0.1 * (v + 32.0)).exp()),
        )
    } else {
        (
            0.057 * (-(v + 80.0) / 6.8).exp(),
            2.7 * (0.079 * v).exp() + 310_000.0 * (0.3485 * v).exp(),
            (-25_428.0 * (0.2444 * v).exp() - 6.948e-6 * (-0.04391 * v).exp()) * (v + 37.78)
                / (1.0 + (0.311 * (v + 79.23)).exp()),
            0.02424 * (-0.01052 * v).exp() / (1.0 + (-0.1378 * (v + 40.14)).exp()),
        )
    };
    let th = 1.0 / (ah + bh);
    let tj = 1.0 / (aj + bj);
    let hss = sig((v + 71.55) / 7.43).powi(2);
    let hssp = sig((v + 77.55) / 7.43).powi(2);
    let ass = sig(-(v - 14.34) / 14.82);
    let assp = sig(-(v - 24.34) / 14.82);
    let ta = 1.0515
        / (1.0 / (1.2089 * (1.0 + (-(v - 18.4099) / 29.3814).exp()))
            + 3.5 / (1.0 + ((v + 100.0) / 29.3814).exp()));
    let iss = sig((v + 43.94) / 5.711);
    let delta_epi = 1.0 - 0.95 * sig((v + 70.0) / 5.0);
    let tif = 4.562
        + 1.0 / (0.3933 * (-(v + 100.0) / 100.0).exp() + 0.08004 * ((v + 50.0) / 16.59).exp());
    let tis = 23.62
        + 1.0 / (0.001416 * (-(v + 96.52) / 59.05).exp() + 1.78e-8 * ((v + 114.1) / 8.079).exp());
    let dti_develop = 1.354 + 1e-4 / (((v - 167.4) / 15.89).exp() + (-(v - 12.23) / 0.2154).exp());
    let dti_recover = 1.0 - 0.5 * sig((v + 70.0) / 20.0);
    let dti = dti_develop * dti_recover;
    let dss = if v >= 31.4978 {
        1.0
    } else {
        1.0763 * (-1.007 * (-0.0829 * v).exp()).exp()
    };
    let td = 0.6 + 1.0 / ((-0.05 * (v + 6.0)).exp() + (0.09 * (v + 14.0)).exp());
    let fss = sig((v + 19.58) / 3.696);
    let tff =
        7.0 + 1.0 / (0.0045 * (-(v + 20.0) / 10.0).exp() + 0.0045 * ((v + 20.0) / 10.0).exp());
    let tfs = 1000.0 + 1.0 / (3.5e-5 * (-(v + 5.0) / 4.0).exp() + 3.5e-5 * ((v + 5.0) / 6.0).exp());
    let tfcaf = 7.0 + 1.0 / (0.04 * (-(v - 4.0) / 7.0).exp() + 0.04 * ((v - 4.0) / 7.0).exp());
    let tfcas = 100.0 + 1.0 / (0.00012 * (-v / 3.0).exp() + 0.00012 * (v / 7.0).exp());
    let jcass = sig((v + 18.08) / 2.7916);
    let mlss = sig(-(v + 42.85) / 5.264);
    let hlss = sig((v + 87.61) / 7.488);
    let hlssp = sig((v + 93.81) / 7.488);
    let xs1ss = sig(-(v + 11.6) / 8.932);
    let txs1 = 817.3
        + 1.0 / (2.326e-4 * ((v + 48.28) / 17.8).exp() + 0.001292 * (-(v + 210.0) / 230.0).exp());
    let txs2 = 1.0 / (0.01 * ((v - 50.0) / 20.0).exp() + 0.0193 * (-(v + 66.54) / 31.0).exp());
    let pairs: [(f64, f64); N_PAIRS] = [
        (mss, tm),
        (hss, th),
        (hss, tj),
        (hssp, th),
        (hss, 1.46 * tj),
        (mlss, tm),
        (hlss, 200.0),
        (hlssp, 600.0),
        (ass, ta),
        (iss, tif),
        (iss, tis),
        (assp, ta),
        (iss, dti * tif),
        (iss, dti * tis),
        (dss, td),
        (fss, tff),
        (fss, tfs),
        (fss, tfcaf),
        (fss, tfcas),
        (jcass, 75.0),
        (fss, 2.5 * tff),
        (fss, 2.5 * tfcaf),
        (xs1ss, txs1),
        (xs1ss, txs2),
        (iss, tif * delta_epi),
        (iss, tis * delta_epi),
        (iss, dti * tif * delta_epi),
        (iss, dti * tis * delta_epi),
    ];
    for (k, (inf, tau)) in pairs.iter().enumerate() {
        o[2 * k] = *inf;
        o[2 * k + 1] = *tau;
    }
    o[C_AFCAF] = 0.3 + 0.6 * sig((v - 10.0) / 10.0);
    o[C_AIF] = sig((v - 213.6) / 151.2);
    o[C_E1U] = u.exp();
    o[C_E2U] = (2.0 * u).exp();
    o[C_GHK1] = F * ghk(u, 1.0);
    o[C_GHK2] = 4.0 * F * ghk(u, 2.0);
    let alpha_2 = 0.0578 * (0.971 * u).exp();
    let beta_2 = 0.000349 * (-1.062 * u).exp();
    let alpha_i = 0.2533 * (0.5953 * u).exp();
    let beta_i = 0.06525 * (-0.8209 * u).exp();
    let alpha_c2_to_i = 5.2e-5 * (1.525 * u).exp();
    o[C_IKR] = 0.1161 * (0.299 * u).exp();
    o[C_IKR + 1] = 0.2442 * (-1.604 * u).exp();
    o[C_IKR + 2] = alpha_2;
    o[C_IKR + 3] = beta_2;
    o[C_IKR + 4] = alpha_i;
    o[C_IKR + 5] = beta_i;
    o[C_IKR + 6] = alpha_c2_to_i;
    o[C_IKR + 7] = beta_2 * beta_i * alpha_c2_to_i / (alpha_2 * alpha_i);
    o[C_HCA] = (0.167 * u).exp();
    o[C_HNA] = (0.5224 * u).exp();
    o[C_KNAI] = 9.073 * (-0.155 * u / 3.0).exp();
    o[C_KNAO] = 27.78 * ((1.0 + 0.155) * u / 3.0).exp();
    o[C_XKB] = sig(-(v - 10.8968) / 23.9871);
}

/// Replaces the time constants by Rush-Larsen decay factors `exp(-dt / tau)`.
fn to_decay(vt: &mut [f64], dt_ms: f64) {
    for k in 0..N_PAIRS {
        vt[2 * k + 1] = (-dt_ms / vt[2 * k + 1]).exp();
    }
}

/// Moves the epicardial variants of the Ito inactivation pairs into their base slots for
/// epicardial cells, so that the update itself has no per-cell branch.
#[inline(always)]
fn select_epi_pairs(p: &TorordParams, vt: &mut [f64]) {
    if p.cell_type == CellType::Epi {
        for (base, e) in EPI_PAIRS {
            vt[2 * base] = vt[2 * e];
            vt[2 * base + 1] = vt[2 * e + 1];
        }
    }
}

#[inline(always)]
fn eval<Y: CellView + ?Sized, W: CellView + ?Sized>(
    p: &TorordParams,
    iks_scale: f64,
    y: &Y,
    vt: &W,
) -> Eval {
    let v = y.at(0);
    let (camkt, nai, nass, ki, kss, cass, cansr, cajsr, cai) = (
        y.at(1),
        y.at(2),
        y.at(3),
        y.at(4),
        y.at(5),
        y.at(6),
        y.at(7),
        y.at(8),
        y.at(9),
    );
    let (m, h, j, hp, jp, ml, hl, hlp) = (
        y.at(10),
        y.at(11),
        y.at(12),
        y.at(13),
        y.at(14),
        y.at(15),
        y.at(16),
        y.at(17),
    );
    let (a, i_f, i_s, ap, i_fp, i_sp) =
        (y.at(18), y.at(19), y.at(20), y.at(21), y.at(22), y.at(23));
    let (d, ff, fs, fcaf, fcas, jca, ffp, fcafp) = (
        y.at(24),
        y.at(25),
        y.at(26),
        y.at(27),
        y.at(28),
        y.at(29),
        y.at(30),
        y.at(31),
    );
    let (nca_ss, nca_i) = (y.at(32), y.at(33));
    let (c1, c2, c3, ikr_i, ikr_o) = (y.at(34), y.at(35), y.at(36), y.at(37), y.at(38));
    let (xs1, xs2, jrel_np, jrel_p) = (y.at(39), y.at(40), y.at(41), y.at(42));
    let ko = p.ko_mm;

    // CaMKII.
    let camkb = 0.05 * (1.0 - camkt) / (1.0 + 0.0015 / cass);
    let camka = camkb + camkt;
    let d_camkt = p.a_camk * camkb * (camkb + camkt) - 0.00068 * camkt;
    let fp = 1.0 / (1.0 + 0.15 / camka);

    // Inlined ln/exp (fastmath) so that the block loop over cells vectorises.
    let e_na = RTF * fastmath::ln(NAO / nai);
    let e_k = RTF * fastmath::ln(ko / ki);
    let e_ks = RTF * fastmath::ln((ko + 0.01833 * NAO) / (ki + 0.01833 * nai));
    let e_cl = p.e_cl_mv;

    // INa.
    let i_na = p.g_na * (v - e_na) * m * m * m * ((1.0 - fp) * h * j + fp * hp * jp);

    // INaL.
    let i_nal = p.g_nal * (v - e_na) * ml * ((1.0 - fp) * hl + fp * hlp);

    // Ito.
    let aif = vt.at(C_AIF);
    let ais = 1.0 - aif;
    let ii = aif * i_f + ais * i_s;
    let ip = aif * i_fp + ais * i_sp;
    let i_to = p.g_to * (v - e_k) * ((1.0 - fp) * a * ii + fp * ap * ip);

    // ICaL and its Na, K components.
    let f = 0.6 * ff + 0.4 * fs;
    let afcaf = vt.at(C_AFCAF);
    let afcas = 1.0 - afcaf;
    let fca = afcaf * fcaf + afcas * fcas;
    let fpl = 0.6 * ffp + 0.4 * fs;
    let fcap = afcaf * fcafp + afcas * fcas;
    let km2n = jca;
    let anca_ss = 1.0 / (500.0 / km2n + (1.0 + 0.002 / cass).powi(4));
    let anca_i = 1.0 / (500.0 / km2n + (1.0 + 0.002 / cai).powi(4));
    let ionic_i = 0.5 * (nai + ki + CLI + 4.0 * cai) * 1e-3;
    let ionic_ss = 0.5 * (nass + kss + CLI + 4.0 * cass) * 1e-3;
    // Valence-2 coefficients are the valence-1 ones to the 4th power (z^2 in the exponent).
    let (g_1i, g_1o, g_1ss) = (gamma(1.0, ionic_i), p.gamma_1o, gamma(1.0, ionic_ss));
    let (g_cai, g_cao, g_cass) = (g_1i.powi(4), p.gamma_cao, g_1ss.powi(4));
    let (e1u, e2u, ghk1, ghk2) = (vt.at(C_E1U), vt.at(C_E2U), vt.at(C_GHK1), vt.at(C_GHK2));
    let phi_cal_ss = ghk2 * (g_cass * cass * e2u - g_cao * CAO);
    let phi_cal_i = ghk2 * (g_cai * cai * e2u - g_cao * CAO);
    let phi_cana_ss = ghk1 * (g_1ss * nass * e1u - g_1o * NAO);
    let phi_cana_i = ghk1 * (g_1i * nai * e1u - g_1o * NAO);
    let phi_cak_ss = ghk1 * (g_1ss * kss * e1u - g_1o * ko);
    let phi_cak_i = ghk1 * (g_1i * ki * e1u - g_1o * ko);
    let pca = p.p_ca;
    let open_ss = d * (f * (1.0 - nca_ss) + jca * fca * nca_ss);
    let open_ssp = d * (fpl * (1.0 - nca_ss) + jca * fcap * nca_ss);
    let open_i = d * (f * (1.0 - nca_i) + jca * fca * nca_i);
    let open_ip = d * (fpl * (1.0 - nca_i) + jca * fcap * nca_i);
    let lcc = |perm: f64, phi_ss: f64, phi_i: f64| -> (f64, f64) {
        let ss = 0.8 * ((1.0 - fp) * perm * phi_ss * open_ss + fp * 1.1 * perm * phi_ss * open_ssp);
        let i = 0.2 * ((1.0 - fp) * perm * phi_i * open_i + fp * 1.1 * perm * phi_i * open_ip);
        (ss, i)
    };
    let (ical_ss, ical_i) = lcc(pca, phi_cal_ss, phi_cal_i);
    let (icana_ss, icana_i) = lcc(0.00125 * pca, phi_cana_ss, phi_cana_i);
    let (icak_ss, icak_i) = lcc(3.574e-4 * pca, phi_cak_ss, phi_cak_i);

    // IKr (Markov chain).
    let [
        alpha,
        beta,
        alpha_2,
        beta_2,
        alpha_i,
        beta_i,
        alpha_c2_to_i,
        beta_i_to_c2,
    ] = [
        vt.at(C_IKR),
        vt.at(C_IKR + 1),
        vt.at(C_IKR + 2),
        vt.at(C_IKR + 3),
        vt.at(C_IKR + 4),
        vt.at(C_IKR + 5),
        vt.at(C_IKR + 6),
        vt.at(C_IKR + 7),
    ];
    let (alpha_1, beta_1) = (0.154375, 0.1911);
    let d_c3 = beta * c2 - alpha * c3;
    let d_c2 = alpha * c3 + beta_1 * c1 - (beta + alpha_1) * c2;
    let d_c1 = alpha_1 * c2 + beta_2 * ikr_o + beta_i_to_c2 * ikr_i
        - (beta_1 + alpha_2 + alpha_c2_to_i) * c1;
    let d_o = alpha_2 * c1 + beta_i * ikr_i - (beta_2 + alpha_i) * ikr_o;
    let d_i = alpha_c2_to_i * c1 + alpha_i * ikr_o - (beta_i_to_c2 + beta_i) * ikr_i;
    let sqrt_ko = (ko / 5.0).sqrt();
    let i_kr = p.g_kr * sqrt_ko * ikr_o * (v - e_k);

    // IKs.
    // x^1.4 as exp(1.4 ln x): within a few ulp of powf, and inlinable.
    let ks_ca = 1.0 + 0.6 / (1.0 + fastmath::exp(1.4 * fastmath::ln(3.8e-5 / cai)));
    let i_ks = p.g_ks * iks_scale * ks_ca * xs1 * xs2 * (v - e_ks);

    // IK1.
    // ak1 / (ak1 + bk1) with ak1 = 4.094 / da and bk1 = nb / db, as one division.
    let da_k1 = 1.0 + fastmath::exp(0.1217 * (v - e_k - 49.934));
    let nb_k1 = 15.72 * fastmath::exp(0.0674 * (v - e_k - 3.257))
        + fastmath::exp(0.0618 * (v - e_k - 594.31));
    let db_k1 = 1.0 + fastmath::exp(-0.1629 * (v - e_k + 14.207));
    let x_k1 = 4.094 * db_k1 / (4.094 * db_k1 + nb_k1 * da_k1);
    let i_k1 = p.g_k1 * sqrt_ko * x_k1 * (v - e_k);

    // INaCa.
    let inaca_i = 0.65 * p.g_ncx * ncx(vt.at(C_HCA), vt.at(C_HNA), nai, cai);
    let inaca_ss = 0.35 * p.g_ncx * ncx(vt.at(C_HCA), vt.at(C_HNA), nass, cass);

    // INaK.
    let (knai, knao) = (vt.at(C_KNAI), vt.at(C_KNAO));
    let (kki, kko, mgadp, mgatp, kmgatp, h_ion) = (0.5, 0.3582, 0.05, 9.8, 1.698e-7, 1e-7);
    let pp = 4.2 / (1.0 + h_ion / 1.698e-7 + nai / 224.0 + ki / 292.0);
    let den_i = (1.0 + nai / knai).powi(3) + (1.0 + ki / kki).powi(2) - 1.0;
    let den_o = (1.0 + NAO / knao).powi(3) + (1.0 + ko / kko).powi(2) - 1.0;
    let a1 = 949.5 * (nai / knai).powi(3) / den_i;
    let b1 = 182.4 * mgadp;
    let a2 = 687.2;
    let b2 = 39.4 * (NAO / knao).powi(3) / den_o;
    let a3 = 1899.0 * (ko / kko).powi(2) / den_o;
    let b3 = 79300.0 * pp * h_ion / (1.0 + mgatp / kmgatp);
    let a4 = 639.0 * mgatp / kmgatp / (1.0 + mgatp / kmgatp);
    let b4 = 40.0 * (ki / kki).powi(2) / den_i;
    let x1 = a4 * a1 * a2 + b2 * b4 * b3 + a2 * b4 * b3 + b3 * a1 * a2;
    let x2 = b2 * b1 * b4 + a1 * a2 * a3 + a3 * b1 * b4 + a2 * a3 * b4;
    let x3 = a2 * a3 * a4 + b3 * b2 * b1 + b2 * b1 * a4 + a3 * a4 * b1;
    let x4 = b4 * b3 * b2 + a3 * a4 * a1 + b2 * a4 * a1 + b3 * b2 * a1;
    let xs = x1 + x2 + x3 + x4;
    let inv_xs = 1.0 / xs;
    let j_nak_na = 3.0 * (x1 * inv_xs * a3 - x2 * inv_xs * b3);
    let j_nak_k = 2.0 * (x4 * inv_xs * b1 - x3 * inv_xs * a1);
    let i_nak = p.p_nak * (j_nak_na + j_nak_k);

    // Background, pump, chloride and KATP currents.
    let i_kb = p.g_kb * vt.at(C_XKB) * (v - e_k);
    let i_nab = 1.9239e-9 * ghk1 * (nai * e1u - NAO);
    let i_cab = p.p_cab * ghk2 * (g_cai * cai * e2u - g_cao * CAO);
    let i_pca = 0.0005 * cai / (0.0005 + cai);
    let i_clca = 0.2843 / (1.0 + 0.1 / cass) * (v - e_cl);
    let i_clb = 0.00198 * (v - e_cl);
    let i_katp = p.g_katp * (v - e_k);

    // Calcium release and uptake.
    let bt = 4.75;
    let btp = 1.25 * bt;
    let cajsr8 = cajsr.powi(8);
    let release_gate = cajsr8 / (cajsr8 + 1.7f64.powi(8));
    let jrel_inf = -0.5 * bt * ical_ss * release_gate * p.jrel_scale;
    let jrel_infp = -0.5 * btp * ical_ss * release_gate * p.jrel_scale;
    // bt / (1 + K / cajsr) = bt cajsr / (cajsr + K), shared by both time constants.
    let jsr_sat = cajsr / (cajsr + 0.0123);
    let tau_rel = (bt * jsr_sat).max(0.001);
    let tau_relp = (btp * jsr_sat).max(0.001) * p.tau_relp_scale;
    let jrel = 1.5378 * ((1.0 - fp) * jrel_np + fp * jrel_p);
    let jupnp = p.up_scale * 0.005425 * cai / (cai + 0.00092);
    let jupp = p.up_scale * 2.75 * 0.005425 * cai / (cai + 0.00092 - 0.00017);
    let jleak = cansr * (0.0048825 / 15.0);
    let jup = (1.0 - fp) * jupnp + fp * jupp - jleak;
    // Constant quotients as one precomputed factor each (here and below).
    let jtr = (cansr - cajsr) * (1.0 / 60.0);
    let jdiff = (cass - cai) * (1.0 / 0.2);
    let jdiff_na = (nass - nai) * 0.5;
    let jdiff_k = (kss - ki) * 0.5;

    // Concentrations.
    let d_nai = -(i_na + i_nal + 3.0 * inaca_i + icana_i + 3.0 * i_nak + i_nab)
        * (ACAP / (F * VMYO))
        + jdiff_na * (VSS / VMYO);
    let d_nass = -(icana_ss + 3.0 * inaca_ss) * (ACAP / (F * VSS)) - jdiff_na;
    let d_ki = -(i_to + i_kr + i_ks + i_k1 + i_kb + i_katp - 2.0 * i_nak + icak_i)
        * (ACAP / (F * VMYO))
        + jdiff_k * (VSS / VMYO);
    let d_kss = -icak_ss * (ACAP / (F * VSS)) - jdiff_k;
    // Buffering factors 1 / (1 + a / X + b / Y) as X Y / (X Y + a Y + b X).
    let buffer = |a: f64, x: f64, b: f64, y: f64| x * y / (x * y + a * y + b * x);
    let bcai = buffer(
        p.cmdn_max * 0.00238,
        (0.00238 + cai).powi(2),
        0.07 * 0.0005,
        (0.0005 + cai).powi(2),
    );
    let d_cai = bcai
        * (-(ical_i + i_pca + i_cab - 2.0 * inaca_i) * (ACAP / (2.0 * F * VMYO))
            - jup * (VNSR / VMYO)
            + jdiff * (VSS / VMYO));
    let bcass = buffer(
        0.047 * 0.00087,
        (0.00087 + cass).powi(2),
        1.124 * 0.0087,
        (0.0087 + cass).powi(2),
    );
    let d_cass = bcass
        * (-(ical_ss - 2.0 * inaca_ss) * (ACAP / (2.0 * F * VSS)) + jrel * (VJSR / VSS) - jdiff);
    let d_cansr = jup - jtr * (VJSR / VNSR);
    let bjsr = (0.8 + cajsr).powi(2);
    let bcajsr = bjsr / (bjsr + 10.0 * 0.8);
    let d_cajsr = bcajsr * (jtr - jrel);
    let d_v = -(i_na
        + i_nal
        + i_to
        + ical_ss
        + ical_i
        + icana_ss
        + icana_i
        + icak_ss
        + icak_i
        + i_kr
        + i_ks
        + i_k1
        + inaca_i
        + inaca_ss
        + i_nak
        + i_nab
        + i_kb
        + i_pca
        + i_cab
        + i_clca
        + i_clb
        + i_katp);

    Eval {
        inf: [
            500.0 * anca_ss / km2n,
            500.0 * anca_i / km2n,
            jrel_inf,
            jrel_infp,
        ],
        tau: [1.0 / km2n, 1.0 / km2n, tau_rel, tau_relp],
        d: [
            d_v, d_camkt, d_nai, d_nass, d_ki, d_kss, d_cass, d_cansr, d_cajsr, d_cai, d_c1, d_c2,
            d_c3, d_i, d_o,
        ],
        ikr_out: [
            beta_1 + alpha_2 + alpha_c2_to_i,
            beta + alpha_1,
            alpha,
            beta_i_to_c2 + beta_i,
            beta_2 + alpha_i,
        ],
    }
}

/// One step given voltage terms with decay factors (exact or tabulated), the cell type's
/// pairs already selected ([`select_epi_pairs`]). `COARSE` is the multi-rate scheme's step for
/// quiet cells: the IKr Markov chain, whose C2 -> C3 rate reaches 48/ms at rest and limits
/// forward Euler to about 0.04 ms, takes an exponential (Rush-Larsen-type) update per state at
/// frozen inflow, `x + dx/dt * (1 - exp(-k dt)) / k` for out-rate `k` (the generalised
/// Rush-Larsen scheme, Sundnes et al. 2009), rescaled so that the chain's occupancy is
/// conserved; every other state is updated as in the fine step.
#[inline(always)]
fn advance<Y: CellViewMut + ?Sized, W: CellView + ?Sized, const COARSE: bool>(
    p: &TorordParams,
    iks_scale: f64,
    y: &mut Y,
    vt: &W,
    stim: f64,
    dt: f64,
) {
    let e = eval(p, iks_scale, y, vt);
    // Written out with constant indices (the lists are PAIR_STATE, RL_CA and EULER, checked
    // in `gate_lists_match_the_unrolled_update`): a loop over the index arrays is not always
    // unrolled, and any loop left inside stops the vectorisation of the loop over a block's
    // cells.
    macro_rules! each {
        ($($k:literal => $s:literal),*; $f:expr) => { $($f($k, $s);)* };
    }
    each!(0 => 10, 1 => 11, 2 => 12, 3 => 13, 4 => 14, 5 => 15, 6 => 16, 7 => 17, 8 => 18, 9 => 19, 10 => 20, 11 => 21, 12 => 22, 13 => 23, 14 => 24, 15 => 25, 16 => 26, 17 => 27, 18 => 28, 19 => 29, 20 => 30, 21 => 31, 22 => 39, 23 => 40; |k: usize, s: usize| {
        let (inf, decay) = (vt.at(2 * k), vt.at(2 * k + 1));
        y.set(s, inf + (y.at(s) - inf) * decay);
    });
    each!(0 => 32, 1 => 33, 2 => 41, 3 => 42; |k: usize, s: usize| {
        y.set(s, rush_larsen(y.at(s), e.inf[k], e.tau[k], dt));
    });
    if COARSE {
        let before = y.at(34) + y.at(35) + y.at(36) + y.at(37) + y.at(38);
        each!(0 => 0, 1 => 1, 2 => 2, 3 => 3, 4 => 4, 5 => 5, 6 => 6, 7 => 7, 8 => 8, 9 => 9; |k: usize, s: usize| {
            y.set(s, y.at(s) + dt * e.d[k]);
        });
        each!(0 => 34, 1 => 35, 2 => 36, 3 => 37, 4 => 38; |k: usize, s: usize| {
            let z = e.ikr_out[k] * dt;
            // (1 - exp(-z)) / z, with its limit 1 where z vanishes.
            let phi = if z > 1e-9 { (1.0 - fastmath::exp(-z)) / z } else { 1.0 };
            y.set(s, y.at(s) + dt * e.d[10 + k] * phi);
        });
        let after = y.at(34) + y.at(35) + y.at(36) + y.at(37) + y.at(38);
        let scale = before / after;
        each!(0 => 34, 1 => 35, 2 => 36, 3 => 37, 4 => 38; |_k: usize, s: usize| {
            y.set(s, y.at(s) * scale);
        });
    } else {
        each!(0 => 0, 1 => 1, 2 => 2, 3 => 3, 4 => 4, 5 => 5, 6 => 6, 7 => 7, 8 => 8, 9 => 9, 10 => 34, 11 => 35, 12 => 36, 13 => 37, 14 => 38; |k: usize, s: usize| {
            y.set(s, y.at(s) + dt * e.d[k]);
        });
    }
    y.set(0, y.at(0) + dt * stim);
    // The stimulus current (-stim uA/uF) is carried by K+.
    y.set(4, y.at(4) + dt * stim * ACAP / (F * VMYO));
}

impl CellModel for ToRORd {
    type Params = TorordParams;
    type Table = VoltageTable;
    const N_STATES: usize = 43;
    const CAI_INDEX: Option<usize> = Some(9);

    fn state_names(&self) -> &'static [&'static str] {
        &TORORD_STATE_NAMES
    }

    fn params(&self, cell_type: CellType, condition: CellCondition) -> TorordParams {
        let rm = Remodelling::of(condition);
        let (epi, mid) = (cell_type == CellType::Epi, cell_type == CellType::Mid);
        let ionic_o = 0.5 * (NAO + rm.ko_mm + CLO + 4.0 * CAO) / 1000.0;
        let pick = |e: f64, m: f64| {
            if epi {
                e
            } else if mid {
                m
            } else {
                1.0
            }
        };
        TorordParams {
            cell_type,
            ko_mm: rm.ko_mm,
            fkatp: rm.ikatp_fraction,
            g_na: 11.7802 * rm.ina,
            g_nal: 0.0279 * pick(0.6, 1.0),
            g_to: 0.16 * pick(2.0, 2.0) * rm.ito,
            p_ca: 8.3757e-5 * pick(1.2, 2.0) * rm.ical,
            g_kr: 0.0321 * pick(1.3, 0.8) * rm.ikr,
            g_ks: 0.0011 * pick(1.4, 1.0),
            g_k1: 0.6992 * pick(1.2, 1.3) * rm.ik1,
            g_ncx: 0.0034 * pick(1.1, 1.4),
            p_nak: 15.4509 * pick(0.9, 0.7),
            g_kb: 0.0189 * pick(0.6, 1.0),
            p_cab: 5.9194e-8 * rm.icab,
            up_scale: pick(1.3, 1.0),
            cmdn_max: 0.05 * pick(1.3, 1.0),
            jrel_scale: pick(1.0, 1.7),
            a_camk: 0.05 * rm.a_camk,
            tau_relp_scale: rm.tau_relp,
            e_cl_mv: -RTF * (CLO / CLI).ln(),
            gamma_1o: gamma(1.0, ionic_o),
            gamma_cao: gamma(4.0, ionic_o),
            g_katp: rm.ikatp_fraction * 4.3195 * (rm.ko_mm / 5.0).powf(0.24)
                / (1.0 + (2.0f64 / 0.25).powi(2)),
        }
    }

    fn initial_state(&self, p: &TorordParams, y: &mut [f64]) {
        let src = match p.cell_type {
            CellType::Endo => &TORORD_INITIAL_ENDO,
            CellType::Mid => &TORORD_INITIAL_MID,
            CellType::Epi => &TORORD_INITIAL_EPI,
        };
        y[..43].copy_from_slice(src);
    }

    fn rhs(&self, p: &TorordParams, iks_scale: f64, y: &[f64], dy: &mut [f64]) {
        let mut vt = [0.0; NV];
        v_terms(y[0], &mut vt);
        select_epi_pairs(p, &mut vt);
        let e = eval(p, iks_scale, y, &vt[..]);
        for (k, &s) in PAIR_STATE.iter().enumerate() {
            dy[s] = (vt[2 * k] - y[s]) / vt[2 * k + 1];
        }
        for (k, &s) in RL_CA.iter().enumerate() {
            dy[s] = (e.inf[k] - y[s]) / e.tau[k];
        }
        for (k, &s) in EULER.iter().enumerate() {
            dy[s] = e.d[k];
        }
    }

    #[inline(always)]
    fn step(
        &self,
        p: &TorordParams,
        iks_scale: f64,
        y: &mut [f64],
        stim_mv_per_ms: f64,
        dt_ms: f64,
    ) {
        let mut vt = [0.0; NV];
        v_terms(y[0], &mut vt);
        to_decay(&mut vt, dt_ms);
        select_epi_pairs(p, &mut vt);
        advance::<_, _, false>(p, iks_scale, y, &vt[..], stim_mv_per_ms, dt_ms);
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
        p: &TorordParams,
        iks_scale: f64,
        y: &mut [f64],
        stim_mv_per_ms: f64,
        dt_ms: f64,
    ) {
        let mut vt = [0.0; NV];
        TorordLanes::voltage_terms(table, p, y[0], dt_ms, &mut vt);
        advance::<_, _, false>(p, iks_scale, y, &vt[..], stim_mv_per_ms, dt_ms);
    }

    fn max_dt_ms(&self) -> f64 {
        // Forward Euler on V (INa upstroke), the dyadic calcium (tau 0.2 ms, buffered) and the
        // IKr chain.
        0.05
    }

    fn max_coarse_dt_ms(&self) -> f64 {
        // Away from the upstroke, with the IKr chain updated exponentially: forward Euler on V
        // and the buffered concentrations is stable well beyond this (IK1's slope conductance
        // bounds V's rate near 1/ms); see `coarse_step_follows_the_fine_step`.
        MAX_COARSE_DT_MS
    }

    /// Vectorised over the block's cells: see [`dispatch_block_step`].
    #[inline(never)]
    fn step_block(
        &self,
        table: &VoltageTable,
        params: &[TorordParams],
        param_index: &[u8],
        iks: &[f32],
        v: &mut [f64],
        stim: &[f64],
        block: &mut [f64],
        dt_ms: f64,
    ) {
        dispatch_block_step::<TorordLanes, NV, { TORORD_STATE_NAMES.len() - 1 }, false>(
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

    #[inline(never)]
    fn step_block_coarse(
        &self,
        table: &VoltageTable,
        params: &[TorordParams],
        param_index: &[u8],
        iks: &[f32],
        v: &mut [f64],
        stim: &[f64],
        block: &mut [f64],
        dt_ms: f64,
    ) {
        dispatch_block_step::<TorordLanes, NV, { TORORD_STATE_NAMES.len() - 1 }, true>(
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

/// The coarse step's limit (ms).
pub const MAX_COARSE_DT_MS: f64 = 0.5;

/// ToR-ORd's part of the shared block step.
struct TorordLanes;

impl LaneKernel for TorordLanes {
    type P = TorordParams;
    const PAD_V: f64 = TORORD_INITIAL_ENDO[0];

    #[inline(always)]
    fn voltage_terms(table: &VoltageTable, p: &TorordParams, v: f64, dt_ms: f64, row: &mut [f64]) {
        if !table.lookup(v, row) {
            v_terms(v, row);
            to_decay(row, dt_ms);
        }
        select_epi_pairs(p, row);
    }

    #[inline(always)]
    fn advance<Y: CellViewMut + ?Sized, W: CellView + ?Sized>(
        p: &TorordParams,
        iks_scale: f64,
        y: &mut Y,
        vt: &W,
        stim_mv_per_ms: f64,
        dt_ms: f64,
    ) {
        advance::<_, _, false>(p, iks_scale, y, vt, stim_mv_per_ms, dt_ms);
    }

    #[inline(always)]
    fn advance_coarse<Y: CellViewMut + ?Sized, W: CellView + ?Sized>(
        p: &TorordParams,
        iks_scale: f64,
        y: &mut Y,
        vt: &W,
        stim_mv_per_ms: f64,
        dt_ms: f64,
    ) {
        advance::<_, _, true>(p, iks_scale, y, vt, stim_mv_per_ms, dt_ms);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gate_lists_match_the_unrolled_update() {
        let src = include_str!("torord.rs");
        let list = |a: &[usize]| {
            a.iter()
                .enumerate()
                .map(|(k, s)| format!("{k} => {s}"))
                .collect::<Vec<_>>()
                .join(", ")
        };
        for a in [&PAIR_STATE[..], &RL_CA[..], &EULER[..]] {
            assert!(src.contains(&format!("each!({};", list(a))), "{a:?}");
        }
    }

    /// APD90 (ms) of a ToR-ORd beat stimulated at t = 0 for 1 ms with block steps: every step
    /// at `dt`, or fine steps for the first `fine_ms` and coarse steps of `coarse_dt` after.
    fn apd90_with_coarse_steps(ty: CellType, dt: f64, coarse: Option<(f64, f64)>) -> f64 {
        let m = ToRORd;
        let p = m.params(ty, CellCondition::Healthy);
        let fine = m.table(dt);
        let mut y = [0.0; 43];
        m.initial_state(&p, &mut y);
        let rest = y[0];
        let lanes = crate::ionic::LANES;
        let mut block = vec![0.0; 42 * lanes];
        for s in 1..43 {
            block[(s - 1) * lanes] = y[s];
        }
        let mut v = [y[0]];
        let coarse_table = coarse.map(|(c, _)| m.table(c));
        let (mut t, mut peak) = (0.0, rest);
        while t < 600.0 {
            let stim = [if t < 1.0 { 53.0 } else { 0.0 }];
            let before = v[0];
            let step = match (coarse, &coarse_table) {
                (Some((c, fine_ms)), Some(table)) if t >= fine_ms => {
                    m.step_block_coarse(table, &[p], &[0], &[1.0], &mut v, &stim, &mut block, c);
                    c
                }
                _ => {
                    m.step_block(&fine, &[p], &[0], &[1.0], &mut v, &stim, &mut block, dt);
                    dt
                }
            };
            peak = peak.max(v[0]);
            let level = peak - 0.9 * (peak - rest);
            if t > 20.0 && before >= level && v[0] < level {
                // Interpolated within the step, as the tissue's tracking does.
                return t + step * (before - level) / (before - v[0]);
            }
            t += step;
        }
        f64::NAN
    }

    /// The coarse step of multi-rate stepping (0.2 ms after the upstroke, against the fixed
    /// 0.02 ms step) keeps APD90 within 1.5 ms for every cell type, and stays stable at the
    /// largest coarse step it allows, where forward Euler on the IKr chain diverges.
    #[test]
    fn coarse_step_follows_the_fine_step() {
        for ty in [CellType::Endo, CellType::Mid, CellType::Epi] {
            let reference = apd90_with_coarse_steps(ty, 0.02, None);
            let apd = apd90_with_coarse_steps(ty, 0.02, Some((0.2, 5.0)));
            eprintln!("{ty:?}: APD90 {apd:.2} ms with 0.2 ms coarse steps, {reference:.2} fixed");
            assert!(
                (apd - reference).abs() < 1.5,
                "{ty:?}: {apd} vs {reference}"
            );
            let widest = apd90_with_coarse_steps(ty, 0.02, Some((MAX_COARSE_DT_MS, 5.0)));
            assert!(widest.is_finite(), "{ty:?} at {MAX_COARSE_DT_MS} ms");
        }
        let m = ToRORd;
        let p = m.params(CellType::Endo, CellCondition::Healthy);
        let mut y = [0.0; 43];
        m.initial_state(&p, &mut y);
        for _ in 0..2_000 {
            m.step(&p, 1.0, &mut y, 0.0, MAX_COARSE_DT_MS);
        }
        assert!(
            !y[0].is_finite() || y.iter().any(|x| !x.is_finite() || x.abs() > 1e3),
            "the fine step at {MAX_COARSE_DT_MS} ms should diverge: this is why the coarse one exists"
        );
    }

    #[test]
    fn debye_constant_is_the_formula() {
        assert_eq!(DEBYE_A, 1.82e6 * (74.0 * T).powf(-1.5));
    }

    /// The tabulated step (tissue) follows the exact step (single cell) through an action
    /// potential for every cell type: V within 0.05 mV.
    #[test]
    fn tabulated_step_matches_exact_step_over_an_action_potential() {
        let m = ToRORd;
        let dt = 0.02;
        let table = m.table(dt);
        for ty in [CellType::Endo, CellType::Mid, CellType::Epi] {
            let p = m.params(ty, CellCondition::Healthy);
            let mut a = [0.0; 43];
            m.initial_state(&p, &mut a);
            let mut b = a;
            let mut worst: f64 = 0.0;
            for k in 0..25_000 {
                let stim = if k < 50 { 53.0 } else { 0.0 };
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
        crate::ionic::check_block_builds::<_, TorordLanes, NV, 42>(&ToRORd, &TORORD_INITIAL_EPI);
    }
}
