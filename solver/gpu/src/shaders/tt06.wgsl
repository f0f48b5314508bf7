// ten Tusscher & Panfilov 2006, the equations of `ionic/tentusscher2006.rs` in f32 with the
// CPU's voltage table (columns 0..23: gate pairs, 24..29: current factors). Parameters:
// g_na, g_cal, g_kr, g_ks, g_to, g_k1, g_bca, k_o (mM), endocardial s-gate (0 or 1).
const TT_F: f32 = 96485.3415;
const TT_RTF: f32 = 8314.472 * 310.0 / 96485.3415;
const TT_CM: f32 = 0.185;
const TT_V_C: f32 = 0.016404;
const TT_V_SR: f32 = 0.001094;
const TT_V_SS: f32 = 5.468e-5;
const TT_NA_O: f32 = 140.0;
const TT_CA_O: f32 = 2.0;
const TT_P_KNA: f32 = 0.03;

fn cell_step(stim: f32, iks: f32, dt: f32) {
    let v = y(R_V);
    table_at(v);
    let xr1 = y(Y1);
    let xr2 = y(Y2);
    let xs = y(Y3);
    let m = y(Y4);
    let h = y(Y5);
    let j = y(Y6);
    let d = y(Y7);
    let f = y(Y8);
    let f2 = y(Y9);
    let fcass = y(Y10);
    let s = y(Y11);
    let r = y(Y12);
    let ca_i = y(Y13);
    let ca_sr = y(Y14);
    let ca_ss = y(Y15);
    let r_prime = y(Y16);
    let na_i = y(Y17);
    let k_i = y(Y18);
    let k_o = prm(7u);

    let e_na = TT_RTF * log(TT_NA_O / na_i);
    let e_k = TT_RTF * log(k_o / k_i);
    let e_ks = TT_RTF * log((k_o + TT_P_KNA * TT_NA_O) / (k_i + TT_P_KNA * na_i));
    let e_ca = 0.5 * TT_RTF * log(TT_CA_O / ca_i);

    let i_na = prm(0u) * m * m * m * h * j * (v - e_na);
    let i_cal = prm(1u) * d * f * f2 * fcass * (vt(24u) * ca_ss - vt(25u) * TT_CA_O);
    let i_to = prm(4u) * r * s * (v - e_k);
    let i_kr = prm(2u) * sqrt(k_o / 5.4) * xr1 * xr2 * (v - e_k);
    let i_ks = prm(3u) * iks * xs * xs * (v - e_ks);
    let da_k1 = 1.0 + exp(0.06 * (v - e_k - 200.0));
    let nb_k1 = 3.0 * exp(0.0002 * (v - e_k + 100.0)) + exp(0.1 * (v - e_k - 10.0));
    let db_k1 = 1.0 + exp(-0.5 * (v - e_k));
    let x_k1 = 0.1 * db_k1 / (0.1 * db_k1 + nb_k1 * da_k1);
    let i_k1 = prm(5u) * x_k1 * (v - e_k);
    let e_gam = vt(26u);
    let e_gam1 = vt(27u);
    let i_naca = 1000.0
        * (e_gam * na_i * na_i * na_i * TT_CA_O - e_gam1 * TT_NA_O * TT_NA_O * TT_NA_O * ca_i * 2.5)
        / ((87.5 * 87.5 * 87.5 + TT_NA_O * TT_NA_O * TT_NA_O) * (1.38 + TT_CA_O) * (1.0 + 0.1 * e_gam1));
    let i_nak = 2.724 * k_o / (k_o + 1.0) * na_i / (na_i + 40.0) * vt(28u);
    let i_pca = 0.1238 * ca_i / (ca_i + 0.0005);
    let i_pk = 0.0146 * (v - e_k) * vt(29u);
    let i_bna = 0.00029 * (v - e_na);
    let i_bca = prm(6u) * (v - e_ca);

    let ca_sr2 = ca_sr * ca_sr;
    let kcasr = 2.5 - 1.5 * ca_sr2 / (ca_sr2 + 1.5 * 1.5);
    let k2 = 0.045 * kcasr;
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
        * ((i_leak - i_up) * (TT_V_SR / TT_V_C) + i_xfer
            - (i_bca + i_pca - 2.0 * i_naca) * (TT_CM / (2.0 * TT_V_C * TT_F)));
    let dcasr = bufsr * (i_up - (i_rel + i_leak));
    let dcass = bufss
        * (-i_cal * (TT_CM / (2.0 * TT_V_SS * TT_F)) + i_rel * (TT_V_SR / TT_V_SS)
            - i_xfer * (TT_V_C / TT_V_SS));
    let dnai = -(i_na + i_bna + 3.0 * i_nak + 3.0 * i_naca) * (TT_CM / (TT_V_C * TT_F));
    let dki = -(i_k1 + i_to + i_kr + i_ks + i_pk - 2.0 * i_nak) * (TT_CM / (TT_V_C * TT_F));
    let dv = -(i_k1 + i_to + i_kr + i_ks + i_cal + i_nak + i_na + i_bna + i_naca + i_bca + i_pk
        + i_pca);
    let fcass_den = 1.0 / (1.0 + ca_ss2 * (1.0 / (0.05 * 0.05)));
    let rp_rate = k2 * ca_ss + 0.005;

    // Gates 1..9 from pairs 0..8, s from pair 9 (pair 11 in endocardial cells), r from 10.
    gate_tab(Y1, 0u);
    gate_tab(Y2, 1u);
    gate_tab(Y3, 2u);
    gate_tab(Y4, 3u);
    gate_tab(Y5, 4u);
    gate_tab(Y6, 5u);
    gate_tab(Y7, 6u);
    gate_tab(Y8, 7u);
    gate_tab(Y9, 8u);
    gate_tab(Y11, select(9u, 11u, prm(8u) > 0.5));
    gate_tab(Y12, 10u);
    sety(Y10, rush_larsen(fcass, 0.6 * fcass_den + 0.4, 80.0 * fcass_den + 2.0, dt));
    addc(R_V, dt * (dv + stim));
    addc(Y13, dt * dcai);
    addc(Y14, dt * dcasr);
    addc(Y15, dt * dcass);
    let r_inf = 0.005 / rp_rate;
    sety(Y16, r_prime + (r_inf - r_prime) * one_minus_exp_neg(dt * rp_rate));
    addc(Y17, dt * dnai);
    // The stimulus current is carried by K+.
    addc(Y18, dt * (dki + stim * TT_CM / (TT_V_C * TT_F)));
}
