// Mitchell-Schaeffer 2003, as `ionic/mitchell_schaeffer.rs`. Parameters: tau_in, tau_out,
// tau_open, tau_close (ms), u_gate.
const MS_REST_MV: f32 = -85.0;
const MS_SPAN_MV: f32 = 100.0;

fn cell_step(stim: f32, iks: f32, dt: f32) {
    let v = y(R_V);
    let h = y(Y1);
    let u = (v - MS_REST_MV) / MS_SPAN_MV;
    let j_in = h * u * u * (1.0 - u) / prm(0u);
    let j_out = -u / prm(1u);
    var h_inf = 0.0;
    var tau_h = prm(3u);
    if u < prm(4u) {
        h_inf = 1.0;
        tau_h = prm(2u);
    }
    addc(R_V, dt * (MS_SPAN_MV * (j_in + j_out) + stim));
    sety(Y1, rush_larsen(h, h_inf, tau_h, dt));
}
