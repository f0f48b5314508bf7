// The time loop's kernels over the cell field store. The generated header before this file
// declares the store (`ld`, `st`), its size (`NCELLS`, also the length of a row; `ROW_STRIDE`), the workgroup
// sizes (`WORKGROUP`, `ECG_THREADS`, `ECG_CELLS_PER_THREAD`), the voltage
// table and parameter layout, and the model's state rows (`Y1`, `Y2`, ...); the model's
// `cell_step` follows it.

// One time step's values; the host writes one per step of a submission, 256 bytes apart.
struct Step {
    t0_ms: f32,
    dt_ms: f32,
    sub_dt_ms: f32,
    // Index of this step's first stimulus-group amplitude in `amps`.
    amp_base: u32,
    threshold_mv: f32,
    // 0: compensated states add in plain f32 (their low word is left alone).
    compensate: u32,
    // 1.0, known only at run time: multiplying by it keeps compilers that reassociate
    // floating point (Mesa's NIR does) from folding the error-free sums below to zero.
    one: f32,
    pad1: u32,
}
@group(1) @binding(0) var<uniform> stp: Step;

// ode_main: the voltage table and parameter sets, then the stimulus amplitudes per stp.
@group(2) @binding(0) var<storage, read> cst: array<f32>;
@group(2) @binding(1) var<storage, read> amps: array<f32>;
// Per cell: parameter set (low 8 bits) and stimulus group (the rest; 0: none).
@group(2) @binding(7) var<storage, read> info: array<u32>;
// spmv_main: row starts (NCELLS + 1) then columns; entries of A (1/ms).
@group(2) @binding(2) var<storage, read> csr_idx: array<u32>;
@group(2) @binding(3) var<storage, read> csr_val: array<f32>;
// update_main: the lowest cell whose V went non-finite (u32 max: none).
@group(2) @binding(4) var<storage, read_write> bad: array<atomic<u32>>;
// ecg_main: lead-field rows of NCELLS weights, and one partial sum per (row, workgroup).
@group(2) @binding(5) var<storage, read> weights: array<f32>;
@group(2) @binding(6) var<storage, read_write> partials: array<f32>;

// Framework rows of the store; the model's rows follow (see the header).
const R_V: u32 = 0u;
const R_V_LO: u32 = 1u;
const R_DV: u32 = 2u;
const R_IKS: u32 = 3u;
const R_VPREV: u32 = 4u;
const R_VMIN: u32 = 5u;
const R_VPEAK: u32 = 6u;
const R_DEPOL: u32 = 7u;
const R_ACT: u32 = 8u;
const R_REP: u32 = 9u;

// The cell this invocation works on.
var<private> C: u32;

fn cell_index(gid: vec3<u32>) -> u32 {
    return gid.x + gid.y * ROW_STRIDE;
}

fn y(r: u32) -> f32 {
    return ld(r, C);
}

fn sety(r: u32, x: f32) {
    st(r, C, x);
}

// Adds `d` to the value held as hi (row r) + lo (row r + 1): an error-free sum (TwoSum)
// whose rounding error goes to lo, so that increments far below the f32 resolution of the
// value (Na_i, K_i: 1e-7 relative per step) accumulate instead of rounding away.
fn addc(r: u32, d: f32) {
    let hi = ld(r, C);
    if stp.compensate == 0u {
        st(r, C, hi + d);
        return;
    }
    let lo = ld(r + 1u, C);
    let one = stp.one;
    let s = (hi + d) * one;
    let bb = (s - hi) * one;
    let err = (hi - (s - bb)) + (d - bb);
    let t = lo + err;
    let h2 = (s + t) * one;
    st(r, C, h2);
    st(r + 1u, C, t - (h2 - s));
}

// Row and weight of the voltage table at V (clamped to the table's range).
var<private> TROW: u32;
var<private> TW: f32;

fn table_at(v: f32) {
    let x = clamp((v - TABLE_VMIN_MV) * TABLE_ROWS_PER_MV, 0.0, f32(TABLE_ROWS - 1u));
    let i = min(u32(x), TABLE_ROWS - 2u);
    TROW = i * TABLE_COLS;
    TW = x - f32(i);
}

// Column `col` of the table at the V of `table_at`, linearly interpolated.
fn vt(col: u32) -> f32 {
    let a = cst[TROW + col];
    return a + TW * (cst[TROW + TABLE_COLS + col] - a);
}

// The cell's parameter set starts here in `cst`.
var<private> PB: u32;

fn prm(k: u32) -> f32 {
    return cst[PB + k];
}

// Rush-Larsen from tabulated pair k: steady state in column 2k, 1 - exp(-dt / tau) in
// column 2k + 1 (stored that way because exp(-dt / tau) itself is within 1e-5 of 1 for the
// slow gates, where f32 keeps only two digits of the rate).
fn gate_tab(r: u32, k: u32) {
    let g = y(r);
    let inf = vt(2u * k);
    sety(r, g + (inf - g) * vt(2u * k + 1u));
}

// 1 - exp(-x) without the cancellation at small x.
fn one_minus_exp_neg(x: f32) -> f32 {
    if x < 1e-3 {
        return x * (1.0 - x * (0.5 - x * (1.0 / 6.0)));
    }
    return 1.0 - exp(-x);
}

// Rush-Larsen with a time constant computed in the stp.
fn rush_larsen(g: f32, inf: f32, tau_ms: f32, dt_ms: f32) -> f32 {
    return g + (inf - g) * one_minus_exp_neg(dt_ms / tau_ms);
}

@compute @workgroup_size(WORKGROUP)
fn ode_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    C = cell_index(gid);
    if C >= NCELLS {
        return;
    }
    let ci = info[C];
    PB = PARAM_BASE + (ci & 0xffu) * NPARAMS;
    let stim = amps[stp.amp_base + (ci >> 8u)];
    cell_step(stim, y(R_IKS), stp.dt_ms);
}

// -A V as sum_j a_ij (V_j - V_i) (rows of A sum to zero): differences of nearby potentials
// are exact in f32, where a_ii V_i + sum a_ij V_j would cancel 85 mV terms.
@compute @workgroup_size(WORKGROUP)
fn spmv_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    C = cell_index(gid);
    if C >= NCELLS {
        return;
    }
    let vi = y(R_V);
    var acc = 0.0;
    let end = csr_idx[C + 1u];
    for (var k = csr_idx[C]; k < end; k++) {
        let j = csr_idx[NCELLS + 1u + k];
        acc += csr_val[k] * (ld(R_V, j) - vi);
    }
    sety(R_DV, -acc);
}

// The last diffusion substep of a step also tracks activation and repolarisation.
override TRACK: bool = false;

fn is_finite(x: f32) -> bool {
    return (bitcast<u32>(x) & 0x7f800000u) != 0x7f800000u;
}

fn nan() -> f32 {
    return bitcast<f32>(0x7fc00000u);
}

// Activation: upward crossing of the threshold, interpolated in the stp. Repolarisation:
// the downward crossing of V_peak - 0.9 (V_peak - V_rest), rest the lowest V before it.
fn track() {
    let v = y(R_V);
    if !is_finite(v) {
        atomicMin(&bad[0], C);
        return;
    }
    let vp = y(R_VPREV);
    let thr = stp.threshold_mv;
    let t0 = stp.t0_ms;
    let dt = stp.dt_ms;
    if y(R_DEPOL) == 0.0 {
        if vp < thr && v >= thr {
            let f = (thr - vp) / (v - vp);
            sety(R_ACT, t0 + f * dt);
            sety(R_REP, nan());
            sety(R_DEPOL, 1.0);
            sety(R_VPEAK, v);
        } else {
            sety(R_VMIN, min(y(R_VMIN), v));
        }
    } else {
        let peak = max(y(R_VPEAK), v);
        sety(R_VPEAK, peak);
        let level = peak - 0.9 * (peak - y(R_VMIN));
        if vp >= level && v < level {
            let f = (vp - level) / (vp - v);
            sety(R_REP, t0 + f * dt);
            sety(R_DEPOL, 0.0);
            sety(R_VMIN, v);
        }
    }
    sety(R_VPREV, v);
}

@compute @workgroup_size(WORKGROUP)
fn update_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    C = cell_index(gid);
    if C >= NCELLS {
        return;
    }
    addc(R_V, stp.sub_dt_ms * y(R_DV));
    if TRACK {
        track();
    }
}

// Lead-field product W V: each workgroup sums ECG_THREADS x ECG_CELLS_PER_THREAD cells of
// one row into one partial; the host adds the partials in f64, in a fixed order.
var<workgroup> red: array<f32, ECG_THREADS>;

@compute @workgroup_size(ECG_THREADS)
fn ecg_main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let row = wid.y;
    let base = wid.x * ECG_THREADS * ECG_CELLS_PER_THREAD;
    var acc = 0.0;
    for (var k = 0u; k < ECG_CELLS_PER_THREAD; k++) {
        let c = base + k * ECG_THREADS + li;
        if c < NCELLS {
            acc += weights[row * NCELLS + c] * ld(R_V, c);
        }
    }
    red[li] = acc;
    workgroupBarrier();
    for (var s = ECG_THREADS / 2u; s > 0u; s >>= 1u) {
        if li < s {
            red[li] += red[li + s];
        }
        workgroupBarrier();
    }
    if li == 0u {
        partials[row * ECG_GROUPS + wid.x] = red[0];
    }
}
