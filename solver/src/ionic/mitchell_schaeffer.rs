//! Mitchell & Schaeffer 2003 (Bull Math Biol 65:767): two variables, fast; for tests and demos.
//!
//! The model's variable `u` in 0..1 is mapped to millivolts as `V = -85 + 100 u`, so rest is
//! -85 mV and the peak (u ~ 0.95) about +10 mV; the stimulus (mV/ms) enters as `du/dt += s/100`.
//! Time constants are the paper's, in ms.

use super::{CellCondition, CellModel};
use crate::mesh::CellType;

/// Resting potential and span of the u -> mV map.
pub const MS_REST_MV: f64 = -85.0;
pub const MS_SPAN_MV: f64 = 100.0;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MsParams {
    pub tau_in_ms: f64,
    pub tau_out_ms: f64,
    pub tau_open_ms: f64,
    pub tau_close_ms: f64,
    pub u_gate: f64,
}

/// Mitchell-Schaeffer has no cell types or conditions; one parameter set for all cells.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MitchellSchaeffer {
    pub params: MsParams,
}

impl Default for MitchellSchaeffer {
    fn default() -> Self {
        Self {
            params: MsParams {
                tau_in_ms: 0.3,
                tau_out_ms: 6.0,
                tau_open_ms: 120.0,
                tau_close_ms: 150.0,
                u_gate: 0.13,
            },
        }
    }
}

const NAMES: [&str; 2] = ["V", "h"];

impl MitchellSchaeffer {
    #[inline(always)]
    fn derivs(p: &MsParams, y: &[f64]) -> (f64, f64, f64, f64) {
        let u = (y[0] - MS_REST_MV) / MS_SPAN_MV;
        let h = y[1];
        let j_in = h * u * u * (1.0 - u) / p.tau_in_ms;
        let j_out = -u / p.tau_out_ms;
        // h relaxes to 1 (tau_open) below the gate and to 0 (tau_close) above it.
        let (h_inf, tau_h) = if u < p.u_gate {
            (1.0, p.tau_open_ms)
        } else {
            (0.0, p.tau_close_ms)
        };
        (u, j_in + j_out, h_inf, tau_h)
    }
}

impl CellModel for MitchellSchaeffer {
    type Params = MsParams;
    type Table = ();
    const N_STATES: usize = 2;
    const CAI_INDEX: Option<usize> = None;

    fn state_names(&self) -> &'static [&'static str] {
        &NAMES
    }

    fn params(&self, _cell_type: CellType, _scenario: CellCondition) -> MsParams {
        self.params
    }

    fn initial_state(&self, _p: &MsParams, y: &mut [f64]) {
        y[0] = MS_REST_MV;
        y[1] = 1.0;
    }

    fn rhs(&self, p: &MsParams, _iks: f64, y: &[f64], dy: &mut [f64]) {
        let (_, du, h_inf, tau_h) = Self::derivs(p, y);
        dy[0] = MS_SPAN_MV * du;
        dy[1] = (h_inf - y[1]) / tau_h;
    }

    #[inline(always)]
    fn step(&self, p: &MsParams, _iks: f64, y: &mut [f64], stim_mv_per_ms: f64, dt_ms: f64) {
        let (_, du, h_inf, tau_h) = Self::derivs(p, y);
        y[0] += dt_ms * (MS_SPAN_MV * du + stim_mv_per_ms);
        y[1] = super::rush_larsen(y[1], h_inf, tau_h, dt_ms);
    }

    fn table(&self, _dt_ms: f64) {}

    #[inline(always)]
    fn step_with(
        &self,
        _t: &(),
        p: &MsParams,
        iks: f64,
        y: &mut [f64],
        stim_mv_per_ms: f64,
        dt_ms: f64,
    ) {
        self.step(p, iks, y, stim_mv_per_ms, dt_ms);
    }

    fn max_dt_ms(&self) -> f64 {
        // Forward Euler on du/dt; the upstroke rate h u^2 (1-u) / tau_in peaks near 0.5/ms
        // per unit of u, and tau_in = 0.3 ms; 0.1 ms keeps the upstroke within a few percent.
        0.1
    }
}
