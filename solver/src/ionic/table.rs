//! Lookup tables of voltage-only terms (gate steady states, Rush-Larsen decay factors,
//! exponential current factors), linearly interpolated: the classic way to take most of the
//! transcendental calls out of the tissue ODE step. Built once per dt.

/// Equally spaced rows from `v_min_mv` in `step_mv`, `cols` values per row.
#[derive(Debug, Clone)]
pub struct VoltageTable {
    v_min_mv: f64,
    inv_step: f64,
    rows: usize,
    cols: usize,
    data: Vec<f64>,
}

/// Table range and spacing. 0.05 mV keeps the linear-interpolation error of the steepest
/// tabulated term (h/j rates, e-fold 2.9 mV) below 4e-5 relative; V outside the range falls
/// back to exact evaluation.
pub const TABLE_V_MIN_MV: f64 = -120.0;
pub const TABLE_V_MAX_MV: f64 = 80.0;
pub const TABLE_STEP_MV: f64 = 0.05;

impl VoltageTable {
    pub fn build(cols: usize, f: impl Fn(f64, &mut [f64])) -> Self {
        let rows = ((TABLE_V_MAX_MV - TABLE_V_MIN_MV) / TABLE_STEP_MV).round() as usize + 1;
        let mut data = vec![0.0; rows * cols];
        for (r, row) in data.chunks_exact_mut(cols).enumerate() {
            f(TABLE_V_MIN_MV + r as f64 * TABLE_STEP_MV, row);
        }
        Self {
            v_min_mv: TABLE_V_MIN_MV,
            inv_step: 1.0 / TABLE_STEP_MV,
            rows,
            cols,
            data,
        }
    }

    /// Interpolates row values at `v` into `out`; false (and `out` untouched) outside range.
    #[inline(always)]
    pub fn lookup(&self, v: f64, out: &mut [f64]) -> bool {
        let x = (v - self.v_min_mv) * self.inv_step;
        if !(x >= 0.0 && x < (self.rows - 1) as f64) {
            return false;
        }
        let i = x as usize;
        let w = x - i as f64;
        let lo = &self.data[i * self.cols..(i + 1) * self.cols];
        let hi = &self.data[(i + 1) * self.cols..(i + 2) * self.cols];
        for ((o, a), b) in out.iter_mut().zip(lo).zip(hi) {
            *o = a + w * (b - a);
        }
        true
    }

    /// Rows (voltages) of the table.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Values per row.
    pub fn cols(&self) -> usize {
        self.cols
    }

    /// Voltage of row 0 (mV).
    pub fn v_min_mv(&self) -> f64 {
        self.v_min_mv
    }

    /// Rows per mV.
    pub fn rows_per_mv(&self) -> f64 {
        self.inv_step
    }

    /// Row-major values, `rows() * cols()` of them (what a GPU uploads).
    pub fn values(&self) -> &[f64] {
        &self.data
    }

    pub fn bytes(&self) -> usize {
        self.data.len() * std::mem::size_of::<f64>()
    }
}
