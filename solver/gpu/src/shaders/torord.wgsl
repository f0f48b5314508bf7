// ToR-ORd 2019 with the study's remodelling, the equations of `ionic/torord.rs` in f32 with
// the CPU's voltage table: columns 0..55 are 28 gate pairs (24..27 the epicardial variants of
// pairs 9, 10, 12, 13), then the current factors at TOR_C_*. Parameters: see TOR_P_*.
const TOR_F: f32 = 96485.0;
const TOR_RTF: f32 = 8314.0 * 310.0 / 96485.0;
const TOR_NAO: f32 = 140.0;
const TOR_CAO: f32 = 1.8;
const TOR_CLI: f32 = 24.0;
const TOR_VCELL: f32 = 1000.0 * 3.14 * 0.0011 * 0.0011 * 0.01;
const TOR_AGEO: f32 = 2.0 * 3.14 * 0.0011 * 0.0011 + 2.0 * 3.14 * 0.0011 * 0.01;
const TOR_ACAP: f32 = 2.0 * TOR_AGEO;
const TOR_VMYO: f32 = 0.68 * TOR_VCELL;
const TOR_VNSR: f32 = 0.0552 * TOR_VCELL;
const TOR_VJSR: f32 = 0.0048 * TOR_VCELL;
const TOR_VSS: f32 = 0.02 * TOR_VCELL;
const TOR_DEBYE_A: f32 = 0.5238190247282047;

const TOR_C_AFCAF: u32 = 56u;
const TOR_C_AIF: u32 = 57u;
const TOR_C_E1U: u32 = 58u;
const TOR_C_E2U: u32 = 59u;
const TOR_C_GHK1: u32 = 60u;
const TOR_C_GHK2: u32 = 61u;
const TOR_C_IKR: u32 = 62u;
const TOR_C_HCA: u32 = 70u;
const TOR_C_HNA: u32 = 71u;
const TOR_C_KNAI: u32 = 72u;
const TOR_C_KNAO: u32 = 73u;
const TOR_C_XKB: u32 = 74u;

const TOR_P_CELL_TYPE: u32 = 0u;
const TOR_P_KO: u32 = 1u;
const TOR_P_G_NA: u32 = 3u;
const TOR_P_G_NAL: u32 = 4u;
const TOR_P_G_TO: u32 = 5u;
const TOR_P_P_CA: u32 = 6u;
const TOR_P_G_KR: u32 = 7u;
const TOR_P_G_KS: u32 = 8u;
const TOR_P_G_K1: u32 = 9u;
const TOR_P_G_NCX: u32 = 10u;
const TOR_P_P_NAK: u32 = 11u;
const TOR_P_G_KB: u32 = 12u;
const TOR_P_P_CAB: u32 = 13u;
const TOR_P_UP_SCALE: u32 = 14u;
const TOR_P_CMDN_MAX: u32 = 15u;
const TOR_P_JREL_SCALE: u32 = 16u;
const TOR_P_A_CAMK: u32 = 17u;
const TOR_P_TAU_RELP_SCALE: u32 = 18u;
const TOR_P_E_CL: u32 = 19u;
const TOR_P_GAMMA_1O: u32 = 20u;
const TOR_P_GAMMA_CAO: u32 = 21u;
const TOR_P_G_KATP: u32 = 22u;

fn tor_gamma(z2: f32, i: f32) -> f32 {
    let s = sqrt(i);
    return exp(-TOR_DEBYE_A * z2 * (s / (1.0 + s) - 0.3 * i));
}

fn tor_ncx(hca: f32, hna: f32, na: f32, ca: f32) -> f32 {
    let kna1 = 15.0;
    let kna2 = 5.0;
    let kna3 = 88.12;
    let kasymm = 12.5;
    let wna = 6.0e4;
    let wca = 6.0e4;
    let wnaca = 5.0e3;
    let kcaon = 1.5e6;
    let kcaoff = 5.0e3;
    let h1 = 1.0 + na / kna3 * (1.0 + hna);
    let h2 = na * hna / (kna3 * h1);
    let h3 = 1.0 / h1;
    let h4 = 1.0 + na / kna1 * (1.0 + na / kna2);
    let h5 = na * na / (h4 * kna1 * kna2);
    let h6 = 1.0 / h4;
    let h7 = 1.0 + TOR_NAO / kna3 * (1.0 + 1.0 / hna);
    let h8 = TOR_NAO / (kna3 * hna * h7);
    let h9 = 1.0 / h7;
    let h10 = kasymm + 1.0 + TOR_NAO / kna1 * (1.0 + TOR_NAO / kna2);
    let h11 = TOR_NAO * TOR_NAO / (h10 * kna1 * kna2);
    let h12 = 1.0 / h10;
    let k1 = h12 * TOR_CAO * kcaon;
    let k2 = kcaoff;
    let k3p = h9 * wca;
    let k3pp = h8 * wnaca;
    let k3 = k3p + k3pp;
    let k4p = h3 * wca / hca;
    let k4pp = h2 * wnaca;
    let k4 = k4p + k4pp;
    let k5 = kcaoff;
    let k6 = h6 * ca * kcaon;
    let k7 = h5 * h2 * wna;
    let k8 = h8 * h11 * wna;
    let x1 = k2 * k4 * (k7 + k6) + k5 * k7 * (k2 + k3);
    let x2 = k1 * k7 * (k4 + k5) + k4 * k6 * (k1 + k8);
    let x3 = k1 * k3 * (k7 + k6) + k8 * k6 * (k2 + k3);
    let x4 = k2 * k8 * (k4 + k5) + k3 * k5 * (k1 + k8);
    let inv_sum = 1.0 / (x1 + x2 + x3 + x4);
    let e1 = x1 * inv_sum;
    let e2 = x2 * inv_sum;
    let e3 = x3 * inv_sum;
    let e4 = x4 * inv_sum;
    let allo = ca * ca / (ca * ca + 1.5e-4 * 1.5e-4);
    let j_na = 3.0 * (e4 * k7 - e1 * k8) + e3 * k4pp - e2 * k3pp;
    let j_ca = e2 * k2 - e1 * k1;
    return allo * (j_na + 2.0 * j_ca);
}

fn p4(x: f32) -> f32 {
    let x2 = x * x;
    return x2 * x2;
}

// Buffering factor 1 / (1 + a / x + b / y) as x y / (x y + a y + b x).
fn tor_buffer(a: f32, x: f32, b: f32, y: f32) -> f32 {
    return x * y / (x * y + a * y + b * x);
}

fn cell_step(stim: f32, iks: f32, dt: f32) {
    let v = y(R_V);
    table_at(v);
    let camkt = y(Y1);
    let nai = y(Y2);
    let nass = y(Y3);
    let ki = y(Y4);
    let kss = y(Y5);
    let cass = y(Y6);
    let cansr = y(Y7);
    let cajsr = y(Y8);
    let cai = y(Y9);
    let m = y(Y10);
    let h = y(Y11);
    let j = y(Y12);
    let hp = y(Y13);
    let jp = y(Y14);
    let ml = y(Y15);
    let hl = y(Y16);
    let hlp = y(Y17);
    let a = y(Y18);
    let i_f = y(Y19);
    let i_s = y(Y20);
    let ap = y(Y21);
    let i_fp = y(Y22);
    let i_sp = y(Y23);
    let d = y(Y24);
    let ff = y(Y25);
    let fs = y(Y26);
    let fcaf = y(Y27);
    let fcas = y(Y28);
    let jca = y(Y29);
    let ffp = y(Y30);
    let fcafp = y(Y31);
    let nca_ss = y(Y32);
    let nca_i = y(Y33);
    let c1 = y(Y34);
    let c2 = y(Y35);
    let c3 = y(Y36);
    let ikr_i = y(Y37);
    let ikr_o = y(Y38);
    let xs1 = y(Y39);
    let xs2 = y(Y40);
    let jrel_np = y(Y41);
    let jrel_p = y(Y42);
    let ko = prm(TOR_P_KO);
    let epi = prm(TOR_P_CELL_TYPE) > 1.5;

    // CaMKII.
    let camkb = 0.05 * (1.0 - camkt) / (1.0 + 0.0015 / cass);
    let camka = camkb + camkt;
    let d_camkt = prm(TOR_P_A_CAMK) * camkb * (camkb + camkt) - 0.00068 * camkt;
    let fp = 1.0 / (1.0 + 0.15 / camka);

    let e_na = TOR_RTF * log(TOR_NAO / nai);
    let e_k = TOR_RTF * log(ko / ki);
    let e_ks = TOR_RTF * log((ko + 0.01833 * TOR_NAO) / (ki + 0.01833 * nai));
    let e_cl = prm(TOR_P_E_CL);

    let i_na = prm(TOR_P_G_NA) * (v - e_na) * m * m * m * ((1.0 - fp) * h * j + fp * hp * jp);
    let i_nal = prm(TOR_P_G_NAL) * (v - e_na) * ml * ((1.0 - fp) * hl + fp * hlp);

    let aif = vt(TOR_C_AIF);
    let ais = 1.0 - aif;
    let ii = aif * i_f + ais * i_s;
    let ip = aif * i_fp + ais * i_sp;
    let i_to = prm(TOR_P_G_TO) * (v - e_k) * ((1.0 - fp) * a * ii + fp * ap * ip);

    // ICaL and its Na, K components.
    let f = 0.6 * ff + 0.4 * fs;
    let afcaf = vt(TOR_C_AFCAF);
    let afcas = 1.0 - afcaf;
    let fca = afcaf * fcaf + afcas * fcas;
    let fpl = 0.6 * ffp + 0.4 * fs;
    let fcap = afcaf * fcafp + afcas * fcas;
    let km2n = jca;
    let anca_ss = 1.0 / (500.0 / km2n + p4(1.0 + 0.002 / cass));
    let anca_i = 1.0 / (500.0 / km2n + p4(1.0 + 0.002 / cai));
    let ionic_i = 0.5 * (nai + ki + TOR_CLI + 4.0 * cai) * 1e-3;
    let ionic_ss = 0.5 * (nass + kss + TOR_CLI + 4.0 * cass) * 1e-3;
    let g_1i = tor_gamma(1.0, ionic_i);
    let g_1o = prm(TOR_P_GAMMA_1O);
    let g_1ss = tor_gamma(1.0, ionic_ss);
    let g_cai = p4(g_1i);
    let g_cao = prm(TOR_P_GAMMA_CAO);
    let g_cass = p4(g_1ss);
    let e1u = vt(TOR_C_E1U);
    let e2u = vt(TOR_C_E2U);
    let ghk1 = vt(TOR_C_GHK1);
    let ghk2 = vt(TOR_C_GHK2);
    let phi_cal_ss = ghk2 * (g_cass * cass * e2u - g_cao * TOR_CAO);
    let phi_cal_i = ghk2 * (g_cai * cai * e2u - g_cao * TOR_CAO);
    let phi_cana_ss = ghk1 * (g_1ss * nass * e1u - g_1o * TOR_NAO);
    let phi_cana_i = ghk1 * (g_1i * nai * e1u - g_1o * TOR_NAO);
    let phi_cak_ss = ghk1 * (g_1ss * kss * e1u - g_1o * ko);
    let phi_cak_i = ghk1 * (g_1i * ki * e1u - g_1o * ko);
    let pca = prm(TOR_P_P_CA);
    let open_ss = d * (f * (1.0 - nca_ss) + jca * fca * nca_ss);
    let open_ssp = d * (fpl * (1.0 - nca_ss) + jca * fcap * nca_ss);
    let open_i = d * (f * (1.0 - nca_i) + jca * fca * nca_i);
    let open_ip = d * (fpl * (1.0 - nca_i) + jca * fcap * nca_i);
    // 0.8 (ss) and 0.2 (i) of each permeability's flux, phosphorylated part 1.1x.
    let w_ss = 0.8 * ((1.0 - fp) * open_ss + fp * 1.1 * open_ssp);
    let w_i = 0.2 * ((1.0 - fp) * open_i + fp * 1.1 * open_ip);
    let ical_ss = pca * phi_cal_ss * w_ss;
    let ical_i = pca * phi_cal_i * w_i;
    let icana_ss = 0.00125 * pca * phi_cana_ss * w_ss;
    let icana_i = 0.00125 * pca * phi_cana_i * w_i;
    let icak_ss = 3.574e-4 * pca * phi_cak_ss * w_ss;
    let icak_i = 3.574e-4 * pca * phi_cak_i * w_i;

    // IKr (Markov chain).
    let alpha = vt(TOR_C_IKR);
    let beta = vt(TOR_C_IKR + 1u);
    let alpha_2 = vt(TOR_C_IKR + 2u);
    let beta_2 = vt(TOR_C_IKR + 3u);
    let alpha_i = vt(TOR_C_IKR + 4u);
    let beta_i = vt(TOR_C_IKR + 5u);
    let alpha_c2_to_i = vt(TOR_C_IKR + 6u);
    let beta_i_to_c2 = vt(TOR_C_IKR + 7u);
    let alpha_1 = 0.154375;
    let beta_1 = 0.1911;
    let d_c3 = beta * c2 - alpha * c3;
    let d_c2 = alpha * c3 + beta_1 * c1 - (beta + alpha_1) * c2;
    let d_c1 = alpha_1 * c2 + beta_2 * ikr_o + beta_i_to_c2 * ikr_i
        - (beta_1 + alpha_2 + alpha_c2_to_i) * c1;
    let d_o = alpha_2 * c1 + beta_i * ikr_i - (beta_2 + alpha_i) * ikr_o;
    let d_i = alpha_c2_to_i * c1 + alpha_i * ikr_o - (beta_i_to_c2 + beta_i) * ikr_i;
    let sqrt_ko = sqrt(ko / 5.0);
    let i_kr = prm(TOR_P_G_KR) * sqrt_ko * ikr_o * (v - e_k);

    let ks_ca = 1.0 + 0.6 / (1.0 + exp(1.4 * log(3.8e-5 / cai)));
    let i_ks = prm(TOR_P_G_KS) * iks * ks_ca * xs1 * xs2 * (v - e_ks);

    let da_k1 = 1.0 + exp(0.1217 * (v - e_k - 49.934));
    let nb_k1 = 15.72 * exp(0.0674 * (v - e_k - 3.257)) + exp(0.0618 * (v - e_k - 594.31));
    let db_k1 = 1.0 + exp(-0.1629 * (v - e_k + 14.207));
    let x_k1 = 4.094 * db_k1 / (4.094 * db_k1 + nb_k1 * da_k1);
    let i_k1 = prm(TOR_P_G_K1) * sqrt_ko * x_k1 * (v - e_k);

    let inaca_i = 0.65 * prm(TOR_P_G_NCX) * tor_ncx(vt(TOR_C_HCA), vt(TOR_C_HNA), nai, cai);
    let inaca_ss = 0.35 * prm(TOR_P_G_NCX) * tor_ncx(vt(TOR_C_HCA), vt(TOR_C_HNA), nass, cass);

    // INaK.
    let knai = vt(TOR_C_KNAI);
    let knao = vt(TOR_C_KNAO);
    let kki = 0.5;
    let kko = 0.3582;
    let mgadp = 0.05;
    let mgatp = 9.8;
    let kmgatp = 1.698e-7;
    let h_ion = 1e-7;
    let pp = 4.2 / (1.0 + h_ion / 1.698e-7 + nai / 224.0 + ki / 292.0);
    let nai_r = nai / knai;
    let nao_r = TOR_NAO / knao;
    let den_i = (1.0 + nai_r) * (1.0 + nai_r) * (1.0 + nai_r) + (1.0 + ki / kki) * (1.0 + ki / kki) - 1.0;
    let den_o = (1.0 + nao_r) * (1.0 + nao_r) * (1.0 + nao_r) + (1.0 + ko / kko) * (1.0 + ko / kko) - 1.0;
    let a1 = 949.5 * nai_r * nai_r * nai_r / den_i;
    let b1 = 182.4 * mgadp;
    let a2 = 687.2;
    let b2 = 39.4 * nao_r * nao_r * nao_r / den_o;
    let a3 = 1899.0 * (ko / kko) * (ko / kko) / den_o;
    let b3 = 79300.0 * pp * h_ion / (1.0 + mgatp / kmgatp);
    let a4 = 639.0 * mgatp / kmgatp / (1.0 + mgatp / kmgatp);
    let b4 = 40.0 * (ki / kki) * (ki / kki) / den_i;
    let x1 = a4 * a1 * a2 + b2 * b4 * b3 + a2 * b4 * b3 + b3 * a1 * a2;
    let x2 = b2 * b1 * b4 + a1 * a2 * a3 + a3 * b1 * b4 + a2 * a3 * b4;
    let x3 = a2 * a3 * a4 + b3 * b2 * b1 + b2 * b1 * a4 + a3 * a4 * b1;
    let x4 = b4 * b3 * b2 + a3 * a4 * a1 + b2 * a4 * a1 + b3 * b2 * a1;
    let inv_xs = 1.0 / (x1 + x2 + x3 + x4);
    let j_nak_na = 3.0 * (x1 * inv_xs * a3 - x2 * inv_xs * b3);
    let j_nak_k = 2.0 * (x4 * inv_xs * b1 - x3 * inv_xs * a1);
    let i_nak = prm(TOR_P_P_NAK) * (j_nak_na + j_nak_k);

    let i_kb = prm(TOR_P_G_KB) * vt(TOR_C_XKB) * (v - e_k);
    let i_nab = 1.9239e-9 * ghk1 * (nai * e1u - TOR_NAO);
    let i_cab = prm(TOR_P_P_CAB) * ghk2 * (g_cai * cai * e2u - g_cao * TOR_CAO);
    let i_pca = 0.0005 * cai / (0.0005 + cai);
    let i_clca = 0.2843 / (1.0 + 0.1 / cass) * (v - e_cl);
    let i_clb = 0.00198 * (v - e_cl);
    let i_katp = prm(TOR_P_G_KATP) * (v - e_k);

    // Calcium release and uptake.
    let bt = 4.75;
    let btp = 1.25 * bt;
    let cajsr2 = cajsr * cajsr;
    let cajsr8 = p4(cajsr2);
    let k8 = p4(1.7 * 1.7);
    let release_gate = cajsr8 / (cajsr8 + k8);
    let jrel_inf = -0.5 * bt * ical_ss * release_gate * prm(TOR_P_JREL_SCALE);
    let jrel_infp = -0.5 * btp * ical_ss * release_gate * prm(TOR_P_JREL_SCALE);
    let jsr_sat = cajsr / (cajsr + 0.0123);
    let tau_rel = max(bt * jsr_sat, 0.001);
    let tau_relp = max(btp * jsr_sat, 0.001) * prm(TOR_P_TAU_RELP_SCALE);
    let jrel = 1.5378 * ((1.0 - fp) * jrel_np + fp * jrel_p);
    let up = prm(TOR_P_UP_SCALE);
    let jupnp = up * 0.005425 * cai / (cai + 0.00092);
    let jupp = up * 2.75 * 0.005425 * cai / (cai + 0.00092 - 0.00017);
    let jleak = cansr * (0.0048825 / 15.0);
    let jup = (1.0 - fp) * jupnp + fp * jupp - jleak;
    let jtr = (cansr - cajsr) * (1.0 / 60.0);
    let jdiff = (cass - cai) * (1.0 / 0.2);
    let jdiff_na = (nass - nai) * 0.5;
    let jdiff_k = (kss - ki) * 0.5;

    // Concentrations.
    let d_nai = -(i_na + i_nal + 3.0 * inaca_i + icana_i + 3.0 * i_nak + i_nab)
        * (TOR_ACAP / (TOR_F * TOR_VMYO)) + jdiff_na * (TOR_VSS / TOR_VMYO);
    let d_nass = -(icana_ss + 3.0 * inaca_ss) * (TOR_ACAP / (TOR_F * TOR_VSS)) - jdiff_na;
    let d_ki = -(i_to + i_kr + i_ks + i_k1 + i_kb + i_katp - 2.0 * i_nak + icak_i)
        * (TOR_ACAP / (TOR_F * TOR_VMYO)) + jdiff_k * (TOR_VSS / TOR_VMYO);
    let d_kss = -icak_ss * (TOR_ACAP / (TOR_F * TOR_VSS)) - jdiff_k;
    let bcai = tor_buffer(prm(TOR_P_CMDN_MAX) * 0.00238, (0.00238 + cai) * (0.00238 + cai),
        0.07 * 0.0005, (0.0005 + cai) * (0.0005 + cai));
    let d_cai = bcai * (-(ical_i + i_pca + i_cab - 2.0 * inaca_i) * (TOR_ACAP / (2.0 * TOR_F * TOR_VMYO))
        - jup * (TOR_VNSR / TOR_VMYO) + jdiff * (TOR_VSS / TOR_VMYO));
    let bcass = tor_buffer(0.047 * 0.00087, (0.00087 + cass) * (0.00087 + cass),
        1.124 * 0.0087, (0.0087 + cass) * (0.0087 + cass));
    let d_cass = bcass * (-(ical_ss - 2.0 * inaca_ss) * (TOR_ACAP / (2.0 * TOR_F * TOR_VSS))
        + jrel * (TOR_VJSR / TOR_VSS) - jdiff);
    let d_cansr = jup - jtr * (TOR_VJSR / TOR_VNSR);
    let bjsr = (0.8 + cajsr) * (0.8 + cajsr);
    let bcajsr = bjsr / (bjsr + 10.0 * 0.8);
    let d_cajsr = bcajsr * (jtr - jrel);
    let d_v = -(i_na + i_nal + i_to + ical_ss + ical_i + icana_ss + icana_i + icak_ss + icak_i
        + i_kr + i_ks + i_k1 + inaca_i + inaca_ss + i_nak + i_nab + i_kb + i_pca + i_cab + i_clca
        + i_clb + i_katp);

    // Voltage-gated states from the table: pairs 0..21 are states 10..31, 22 and 23 are the
    // IKs gates; epicardial cells take pairs 24..27 for iF, iS, iFp, iSp.
    gate_tab(Y10, 0u);
    gate_tab(Y11, 1u);
    gate_tab(Y12, 2u);
    gate_tab(Y13, 3u);
    gate_tab(Y14, 4u);
    gate_tab(Y15, 5u);
    gate_tab(Y16, 6u);
    gate_tab(Y17, 7u);
    gate_tab(Y18, 8u);
    gate_tab(Y19, select(9u, 24u, epi));
    gate_tab(Y20, select(10u, 25u, epi));
    gate_tab(Y21, 11u);
    gate_tab(Y22, select(12u, 26u, epi));
    gate_tab(Y23, select(13u, 27u, epi));
    gate_tab(Y24, 14u);
    gate_tab(Y25, 15u);
    gate_tab(Y26, 16u);
    gate_tab(Y27, 17u);
    gate_tab(Y28, 18u);
    gate_tab(Y29, 19u);
    gate_tab(Y30, 20u);
    gate_tab(Y31, 21u);
    gate_tab(Y39, 22u);
    gate_tab(Y40, 23u);
    // Rush-Larsen with concentration-dependent rates.
    sety(Y32, rush_larsen(nca_ss, 500.0 * anca_ss / km2n, 1.0 / km2n, dt));
    sety(Y33, rush_larsen(nca_i, 500.0 * anca_i / km2n, 1.0 / km2n, dt));
    sety(Y41, rush_larsen(jrel_np, jrel_inf, tau_rel, dt));
    sety(Y42, rush_larsen(jrel_p, jrel_infp, tau_relp, dt));
    // Forward Euler; V, CaMK and the concentrations compensated.
    addc(R_V, dt * (d_v + stim));
    addc(Y1, dt * d_camkt);
    addc(Y2, dt * d_nai);
    addc(Y3, dt * d_nass);
    // The stimulus current is carried by K+.
    addc(Y4, dt * (d_ki + stim * TOR_ACAP / (TOR_F * TOR_VMYO)));
    addc(Y5, dt * d_kss);
    addc(Y6, dt * d_cass);
    addc(Y7, dt * d_cansr);
    addc(Y8, dt * d_cajsr);
    addc(Y9, dt * d_cai);
    sety(Y34, c1 + dt * d_c1);
    sety(Y35, c2 + dt * d_c2);
    sety(Y36, c3 + dt * d_c3);
    sety(Y37, ikr_i + dt * d_i);
    sety(Y38, ikr_o + dt * d_o);
}
