//! Finite-volume diffusion operator of the monodomain equation on a voxel mesh.
//!
//! The operator is assembled once as a sparse symmetric matrix `A` with `dV/dt = -A V` (1/ms),
//! `A = K / (chi Cm h^3)`. `K` is the gradient of a discrete energy, which is why it is symmetric
//! (conjugate gradients apply) and has constants in its kernel (no-flux boundaries conserve
//! charge exactly, up to rounding):
//! - diagonal conductivities act through two-point fluxes across each shared face, with the
//!   harmonic mean of the two cells (right at conductivity jumps such as the fast endocardial
//!   layer);
//! - the off-diagonal (cross) terms act through the gradient at each grid vertex, from the
//!   eight cells around it with the mean tensor of those present. At the boundary a missing
//!   cell is a ghost copying its mirror partner (zero normal gradient, i.e. no flux) and the
//!   vertex counts for the fraction of its dual volume inside the tissue.

use rayon::prelude::*;

use crate::conductivity::Conductivity;
use crate::error::SolverError;
use crate::mesh::{NO_NEIGHBOUR, VoxelMesh};

/// Rows per parallel task. Fixed, so partial sums (dot products) are added in the same order
/// whatever the thread count: results are bitwise reproducible.
pub(crate) const CHUNK: usize = 4096;

/// Order in which a missing corner of a vertex block looks for the cell it mirrors: across one
/// face first (x, y, z), then across an edge, then the opposite corner.
const MIRRORS: [usize; 7] = [1, 2, 4, 3, 5, 6, 7];

/// How diffusion is integrated each step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, Default)]
pub enum DiffusionScheme {
    /// Forward Euler; refused when dt exceeds the stability limit.
    Explicit,
    /// Backward Euler solved with Jacobi-preconditioned conjugate gradients.
    Implicit,
    /// Explicit, in up to `MAX_EXPLICIT_SUBSTEPS` equal substeps each below 90% of the
    /// stability limit; implicit when more would be needed.
    #[default]
    Auto,
}

/// Stopping rule of the conjugate gradient: relative residual `|r| / |b|` (with |b| ~ 85 mV
/// sqrt(n), the rms error per cell is below 1e-6 mV).
pub const CG_RELATIVE_TOLERANCE: f64 = 1e-8;
/// Upper bound on conjugate-gradient iterations before a typed error.
pub const CG_MAX_ITERATIONS: usize = 2000;

/// The assembled operator in compressed sparse rows.
#[derive(Debug, Clone)]
pub struct DiffusionOperator {
    row_start: Vec<u32>,
    cols: Vec<u32>,
    /// Entries of `A` in 1/ms.
    vals: Vec<f64>,
    diag: Vec<f64>,
    /// Gershgorin bound on the largest eigenvalue of `A` (1/ms).
    lambda_max_per_ms: f64,
}

/// Scratch vectors of the conjugate gradient, allocated once.
#[derive(Debug, Clone, Default)]
pub struct CgWorkspace {
    pub(crate) r: Vec<f64>,
    z: Vec<f64>,
    p: Vec<f64>,
    q: Vec<f64>,
    partials: Vec<f64>,
    /// Iterations used by the last solve.
    pub last_iterations: usize,
}

impl CgWorkspace {
    pub fn new(n: usize) -> Self {
        Self {
            r: vec![0.0; n],
            z: vec![0.0; n],
            p: vec![0.0; n],
            q: vec![0.0; n],
            partials: vec![0.0; n.div_ceil(CHUNK)],
            last_iterations: 0,
        }
    }
}

/// Refuses what would make `A` meaningless: a bad mesh, non-positive `chi` or `Cm`, negative
/// or non-finite conductivities and multipliers.
fn check_inputs(
    mesh: &VoxelMesh,
    conductivity: &Conductivity,
    chi_per_mm: f64,
    cm_uf_per_cm2: f64,
) -> Result<(), SolverError> {
    mesh.validate()?;
    for (name, value) in [("chi_per_mm", chi_per_mm), ("cm_uf_per_cm2", cm_uf_per_cm2)] {
        if !(value.is_finite() && value > 0.0) {
            return Err(SolverError::Parameter {
                name,
                value,
                expected: "finite and > 0",
            });
        }
    }
    for (name, value) in [
        ("conductivity.fibre_s_per_m", conductivity.fibre_s_per_m),
        ("conductivity.sheet_s_per_m", conductivity.sheet_s_per_m),
        ("conductivity.normal_s_per_m", conductivity.normal_s_per_m),
    ] {
        if !(value.is_finite() && value >= 0.0) {
            return Err(SolverError::Parameter {
                name,
                value,
                expected: "finite and >= 0",
            });
        }
    }
    if let Some(c) = mesh
        .conductivity_multiplier
        .iter()
        .position(|s| !(s.is_finite() && *s >= 0.0))
    {
        return Err(SolverError::Parameter {
            name: "mesh.conductivity_multiplier",
            value: f64::from(mesh.conductivity_multiplier[c]),
            expected: "finite and >= 0",
        });
    }
    Ok(())
}

/// The mesh's cells by grid position, for the corner (vertex) terms' neighbourhoods.
struct CellGrid {
    dims: [u32; 3],
    cell: Vec<u32>,
}

impl CellGrid {
    fn new(mesh: &VoxelMesh) -> Self {
        let dims = mesh.dims;
        let grid_len: usize = dims.iter().map(|&d| d as usize).product();
        let mut g = Self {
            dims,
            cell: vec![NO_NEIGHBOUR; grid_len],
        };
        for (c, p) in mesh.ijk.iter().enumerate() {
            if let Some(f) = g.flat(p.map(i64::from)) {
                g.cell[f] = c as u32;
            }
        }
        g
    }

    fn flat(&self, p: [i64; 3]) -> Option<usize> {
        let dims = self.dims;
        if p.iter()
            .zip(dims.iter())
            .any(|(&a, &d)| a < 0 || a >= i64::from(d))
        {
            return None;
        }
        Some(p[0] as usize + dims[0] as usize * (p[1] as usize + dims[1] as usize * p[2] as usize))
    }

    /// The cell at grid position `p`, if there is one.
    fn lookup(&self, p: [i64; 3]) -> Option<u32> {
        self.flat(p)
            .map(|f| self.cell[f])
            .filter(|&c| c != NO_NEIGHBOUR)
    }
}

/// One row of `A` being assembled: (column, value), the diagonal first.
struct RowEntries(Vec<(u32, f64)>);

impl RowEntries {
    fn new(c: usize) -> Self {
        let mut row = Self(Vec::with_capacity(27));
        row.add(c as u32, 0.0);
        row
    }

    fn add(&mut self, col: u32, v: f64) {
        if let Some(e) = self.0.iter_mut().find(|e| e.0 == col) {
            e.1 += v;
        } else {
            self.0.push((col, v));
        }
    }

    fn sorted(mut self) -> Vec<(u32, f64)> {
        self.0.sort_by_key(|e| e.0);
        self.0
    }
}

/// The two-point flux across each face of cell `c`: the harmonic mean of the two cells'
/// conductivities along the face normal, times `h * scale` (`scale` = 1 / (chi Cm h^3)).
fn face_terms(
    row: &mut RowEntries,
    mesh: &VoxelMesh,
    tensors: &[[[f64; 3]; 3]],
    c: usize,
    h: f64,
    scale: f64,
) {
    let tc = &tensors[c];
    for (slot, &nb) in mesh.neighbours[c].iter().enumerate() {
        if nb == NO_NEIGHBOUR {
            continue;
        }
        let a = slot / 2;
        let s1 = tc[a][a];
        let s2 = tensors[nb as usize][a][a];
        let face = if s1 + s2 > 0.0 {
            2.0 * s1 * s2 / (s1 + s2)
        } else {
            0.0
        };
        let k = face * h * scale;
        row.add(c as u32, k);
        row.add(nb, -k);
    }
}

/// The cross (off-diagonal tensor) terms of cell `c` over the dual blocks around its eight
/// corners; `weight` is h / 16 / (chi Cm h^3) / 8.
fn corner_terms(
    row: &mut RowEntries,
    mesh: &VoxelMesh,
    tensors: &[[[f64; 3]; 3]],
    grid: &CellGrid,
    c: usize,
    weight: f64,
) {
    let base = mesh.ijk[c].map(i64::from);
    for o in 0..8usize {
        let corner = [
            base[0] - (o & 1) as i64,
            base[1] - ((o >> 1) & 1) as i64,
            base[2] - ((o >> 2) & 1) as i64,
        ];
        let mut present = [None; 8];
        for (q, slot) in present.iter_mut().enumerate() {
            *slot = grid.lookup([
                corner[0] + (q & 1) as i64,
                corner[1] + ((q >> 1) & 1) as i64,
                corner[2] + ((q >> 2) & 1) as i64,
            ]);
        }
        let count = present.iter().filter(|p| p.is_some()).count();
        if count < 2 {
            continue;
        }
        // Missing cells are ghosts copying a mirror partner (no-flux boundary).
        let mut src = [0u32; 8];
        for q in 0..8 {
            src[q] = match present[q] {
                Some(id) => id,
                None => MIRRORS
                    .iter()
                    .find_map(|&m| present[q ^ m])
                    .unwrap_or(c as u32),
            };
        }
        let mut sigma = [[0.0f64; 3]; 3];
        for id in present.iter().flatten() {
            for (a, srow) in sigma.iter_mut().enumerate() {
                for (b, e) in srow.iter_mut().enumerate() {
                    *e += tensors[*id as usize][a][b];
                }
            }
        }
        if sigma[0][1] == 0.0 && sigma[0][2] == 0.0 && sigma[1][2] == 0.0 {
            continue;
        }
        // Mean tensor over the present cells times the inside fraction of the dual block
        // (count / 8): the two factors of count cancel.
        let sign = |q: usize, a: usize| if (q >> a) & 1 == 1 { 1.0 } else { -1.0 };
        for q in (0..8).filter(|&q| src[q] == c as u32) {
            for p in 0..8 {
                let mut v = 0.0;
                for a in 0..3 {
                    for b in 0..3 {
                        if a != b {
                            v += sigma[a][b] * sign(q, a) * sign(p, b);
                        }
                    }
                }
                if v != 0.0 {
                    row.add(src[p], v * weight);
                }
            }
        }
    }
}

impl DiffusionOperator {
    /// Assembles `A` for the mesh's fibres and conductivity multipliers, with `chi` in 1/mm and
    /// `Cm` in uF/cm^2.
    pub fn new(
        mesh: &VoxelMesh,
        conductivity: &Conductivity,
        chi_per_mm: f64,
        cm_uf_per_cm2: f64,
    ) -> Result<Self, SolverError> {
        check_inputs(mesh, conductivity, chi_per_mm, cm_uf_per_cm2)?;
        let n = mesh.len();
        let h = mesh.spacing_mm;
        // uF/mm^3: 1 uF/cm^2 = 0.01 uF/mm^2.
        let capacitance = chi_per_mm * cm_uf_per_cm2 * 0.01;
        let scale = 1.0 / (capacitance * h * h * h);
        let tensors: Vec<[[f64; 3]; 3]> = (0..n).map(|c| conductivity.tensor(mesh, c)).collect();
        let grid = CellGrid::new(mesh);
        // Row by row; each face and vertex quantity is computed the same way from either side,
        // so the matrix is symmetric up to rounding.
        let rows: Vec<Vec<(u32, f64)>> = (0..n)
            .into_par_iter()
            .map(|c| {
                let mut row = RowEntries::new(c);
                face_terms(&mut row, mesh, &tensors, c, h, scale);
                corner_terms(&mut row, mesh, &tensors, &grid, c, h / 16.0 * scale / 8.0);
                row.sorted()
            })
            .collect();
        Ok(Self::from_rows(rows))
    }

    /// The compressed sparse rows of assembled rows, with the diagonal and the Gershgorin
    /// bound.
    fn from_rows(rows: Vec<Vec<(u32, f64)>>) -> Self {
        let n = rows.len();
        let nnz: usize = rows.iter().map(Vec::len).sum();
        let mut row_start = Vec::with_capacity(n + 1);
        let mut cols = Vec::with_capacity(nnz);
        let mut vals = Vec::with_capacity(nnz);
        let mut diag = vec![0.0; n];
        let mut lambda_max_per_ms: f64 = 0.0;
        row_start.push(0u32);
        for (c, row) in rows.into_iter().enumerate() {
            let mut abs_sum = 0.0;
            for (col, v) in row {
                if col as usize == c {
                    diag[c] = v;
                }
                abs_sum += v.abs();
                cols.push(col);
                vals.push(v);
            }
            lambda_max_per_ms = lambda_max_per_ms.max(abs_sum);
            row_start.push(cols.len() as u32);
        }
        Self {
            row_start,
            cols,
            vals,
            diag,
            lambda_max_per_ms,
        }
    }

    pub fn len(&self) -> usize {
        self.diag.len()
    }

    pub fn is_empty(&self) -> bool {
        self.diag.is_empty()
    }

    /// The matrix in compressed sparse rows: row starts (`len() + 1`), column of each entry,
    /// entries of `A` (1/ms), diagonal included. Rows sum to zero (constants are in the kernel),
    /// which lets a GPU form `-A v` from differences `v_j - v_i` without f32 cancellation.
    pub fn csr(&self) -> (&[u32], &[u32], &[f64]) {
        (&self.row_start, &self.cols, &self.vals)
    }

    /// Non-zeros of the matrix (memory figure of the operator).
    pub fn nnz(&self) -> usize {
        self.vals.len()
    }

    /// Largest dt (ms) for which forward Euler is guaranteed stable (Gershgorin bound).
    pub fn max_stable_dt_ms(&self) -> f64 {
        if self.lambda_max_per_ms > 0.0 {
            2.0 / self.lambda_max_per_ms
        } else {
            f64::INFINITY
        }
    }

    /// Checks dt against the explicit stability limit.
    pub fn check_explicit(&self, dt_ms: f64) -> Result<(), SolverError> {
        let max_stable_dt_ms = self.max_stable_dt_ms();
        if dt_ms > max_stable_dt_ms {
            return Err(SolverError::UnstableTimeStep {
                dt_ms,
                max_stable_dt_ms,
            });
        }
        Ok(())
    }

    fn row_dot(&self, c: usize, v: &[f64]) -> f64 {
        let (s, e) = (self.row_start[c] as usize, self.row_start[c + 1] as usize);
        self.cols[s..e]
            .iter()
            .zip(&self.vals[s..e])
            .map(|(&j, &a)| a * v[j as usize])
            .sum()
    }

    /// `out = div(sigma grad v) / (chi Cm)` in mV/ms, i.e. `-A v`.
    pub fn apply(&self, v: &[f64], out: &mut [f64]) {
        out.par_chunks_mut(CHUNK)
            .enumerate()
            .for_each(|(k, chunk)| {
                for (i, o) in chunk.iter_mut().enumerate() {
                    *o = -self.row_dot(k * CHUNK + i, v);
                }
            });
    }

    /// Forward Euler: `v <- v - dt A v`, using `scratch` (same length) for the old values.
    pub fn explicit_step(
        &self,
        v: &mut [f64],
        scratch: &mut [f64],
        dt_ms: f64,
    ) -> Result<(), SolverError> {
        self.check_explicit(dt_ms)?;
        scratch.copy_from_slice(v);
        let old = &*scratch;
        v.par_chunks_mut(CHUNK).enumerate().for_each(|(k, chunk)| {
            for (i, x) in chunk.iter_mut().enumerate() {
                *x -= dt_ms * self.row_dot(k * CHUNK + i, old);
            }
        });
        Ok(())
    }

    /// Forward Euler with a step of its own per row: `v_i <- v_i - steps_i dt (A v)_i`, a row
    /// with 0 steps left as it is (multi-rate stepping's quiet cells between updates). The
    /// caller keeps `max(steps) dt` within the stability limit.
    pub fn explicit_step_per_row(
        &self,
        v: &mut [f64],
        scratch: &mut [f64],
        dt_ms: f64,
        steps: &[u8],
    ) {
        scratch.copy_from_slice(v);
        let old = &*scratch;
        v.par_chunks_mut(CHUNK)
            .zip(steps.par_chunks(CHUNK))
            .enumerate()
            .for_each(|(k, (chunk, st))| {
                for (i, (x, &s)) in chunk.iter_mut().zip(st).enumerate() {
                    if s != 0 {
                        *x -= dt_ms * f64::from(s) * self.row_dot(k * CHUNK + i, old);
                    }
                }
            });
    }

    /// Backward Euler: solves `(I + dt A) v_new = v` in place, starting from `v` itself.
    pub fn implicit_step(
        &self,
        v: &mut [f64],
        ws: &mut CgWorkspace,
        dt_ms: f64,
    ) -> Result<(), SolverError> {
        let n = self.len();
        if ws.r.len() != n {
            *ws = CgWorkspace::new(n);
        }
        let CgWorkspace {
            r,
            z,
            p,
            q,
            partials,
            last_iterations,
        } = ws;
        // b = v (old). x0 = v, so r0 = b - (I + dt A) x0 = -dt A v.
        let b_norm = dot(v, v, partials).sqrt();
        r.par_chunks_mut(CHUNK).enumerate().for_each(|(k, chunk)| {
            for (i, x) in chunk.iter_mut().enumerate() {
                *x = -dt_ms * self.row_dot(k * CHUNK + i, v);
            }
        });
        let jacobi = |r: &[f64], z: &mut [f64]| {
            z.par_chunks_mut(CHUNK)
                .zip(r.par_chunks(CHUNK))
                .enumerate()
                .for_each(|(k, (zc, rc))| {
                    for (i, (zi, ri)) in zc.iter_mut().zip(rc).enumerate() {
                        *zi = ri / (1.0 + dt_ms * self.diag[k * CHUNK + i]);
                    }
                });
        };
        let tol = CG_RELATIVE_TOLERANCE * b_norm.max(f64::MIN_POSITIVE);
        let mut r_norm = dot(r, r, partials).sqrt();
        if r_norm <= tol {
            *last_iterations = 0;
            return Ok(());
        }
        jacobi(r, z);
        p.copy_from_slice(z);
        let mut rz = dot(r, z, partials);
        for it in 1..=CG_MAX_ITERATIONS {
            let pp = &*p;
            q.par_chunks_mut(CHUNK).enumerate().for_each(|(k, chunk)| {
                for (i, x) in chunk.iter_mut().enumerate() {
                    let c = k * CHUNK + i;
                    *x = pp[c] + dt_ms * self.row_dot(c, pp);
                }
            });
            let pq = dot(p, q, partials);
            if pq <= 0.0 {
                return Err(SolverError::NotConverged {
                    iterations: it,
                    residual: r_norm / b_norm,
                });
            }
            let alpha = rz / pq;
            v.par_chunks_mut(CHUNK)
                .zip(r.par_chunks_mut(CHUNK))
                .zip(p.par_chunks(CHUNK).zip(q.par_chunks(CHUNK)))
                .for_each(|((vc, rc), (pc, qc))| {
                    for i in 0..vc.len() {
                        vc[i] += alpha * pc[i];
                        rc[i] -= alpha * qc[i];
                    }
                });
            r_norm = dot(r, r, partials).sqrt();
            if r_norm <= tol {
                *last_iterations = it;
                return Ok(());
            }
            jacobi(r, z);
            let rz_new = dot(r, z, partials);
            let beta = rz_new / rz;
            rz = rz_new;
            p.par_chunks_mut(CHUNK)
                .zip(z.par_chunks(CHUNK))
                .for_each(|(pc, zc)| {
                    for (pi, zi) in pc.iter_mut().zip(zc) {
                        *pi = zi + beta * *pi;
                    }
                });
        }
        Err(SolverError::NotConverged {
            iterations: CG_MAX_ITERATIONS,
            residual: r_norm / b_norm.max(f64::MIN_POSITIVE),
        })
    }
}

/// Dot product with per-chunk partial sums added in a fixed order (deterministic).
fn dot(a: &[f64], b: &[f64], partials: &mut [f64]) -> f64 {
    partials
        .par_iter_mut()
        .zip(a.par_chunks(CHUNK).zip(b.par_chunks(CHUNK)))
        .for_each(|(s, (ac, bc))| *s = ac.iter().zip(bc).map(|(x, y)| x * y).sum());
    partials.iter().sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rotated_mesh(n: u32, angle_rad: f32) -> VoxelMesh {
        let mut m = VoxelMesh::cuboid(0.1, [n, n, 4]).expect("mesh");
        let (s, c) = angle_rad.sin_cos();
        for cell in 0..m.len() {
            m.fibre[cell] = [c, s, 0.0];
            m.sheet[cell] = [-s, c, 0.0];
        }
        m
    }

    #[test]
    fn operator_is_symmetric_conservative_and_refuses_unstable_dt() {
        let mut m = rotated_mesh(8, 0.6);
        m.conductivity_multiplier[5] = 4.0;
        let op = DiffusionOperator::new(&m, &Conductivity::NIEDERER_2011, 140.0, 1.0).expect("op");
        let n = op.len();
        // Symmetry: A_ij == A_ji to rounding.
        for c in 0..n {
            for k in op.row_start[c] as usize..op.row_start[c + 1] as usize {
                let j = op.cols[k] as usize;
                let back = (op.row_start[j] as usize..op.row_start[j + 1] as usize)
                    .find(|&kk| op.cols[kk] as usize == c)
                    .map(|kk| op.vals[kk])
                    .expect("transpose entry");
                assert!((back - op.vals[k]).abs() <= 1e-12 * op.vals[k].abs().max(1.0));
            }
        }
        // Constants are in the kernel: no-flux boundaries.
        let ones = vec![1.0; n];
        let mut out = vec![0.0; n];
        op.apply(&ones, &mut out);
        assert!(out.iter().all(|x| x.abs() < 1e-9));
        let dt_max = op.max_stable_dt_ms();
        let mut v = vec![0.0; n];
        let mut s = vec![0.0; n];
        assert!(matches!(
            op.explicit_step(&mut v, &mut s, dt_max * 1.01),
            Err(SolverError::UnstableTimeStep { .. })
        ));
        assert!(op.explicit_step(&mut v, &mut s, dt_max * 0.99).is_ok());
    }

    /// Charge (sum of V times the uniform cell volume) is conserved by both schemes.
    #[test]
    fn charge_is_conserved_with_no_flux_boundaries() {
        let m = rotated_mesh(10, 0.4);
        let op = DiffusionOperator::new(&m, &Conductivity::NIEDERER_2011, 140.0, 1.0).expect("op");
        let n = op.len();
        let init: Vec<f64> = (0..n).map(|c| ((c * 7919) % 101) as f64 - 50.0).collect();
        let total0: f64 = init.iter().sum();
        let mut v = init.clone();
        let mut s = vec![0.0; n];
        for _ in 0..50 {
            op.explicit_step(&mut v, &mut s, 0.02).expect("stable");
        }
        let total1: f64 = v.iter().sum();
        assert!(
            (total1 - total0).abs() < 1e-9 * n as f64,
            "explicit {total0} -> {total1}"
        );
        let mut v = init;
        let mut ws = CgWorkspace::new(n);
        for _ in 0..10 {
            op.implicit_step(&mut v, &mut ws, 0.5).expect("converges");
        }
        let total2: f64 = v.iter().sum();
        // CG stops at relative residual 1e-8 of |b| ~ 30 sqrt(n); the sum of the residual is at
        // most sqrt(n) |r| ~ 3e-7 n per solve, 3e-6 n for the ten.
        assert!(
            (total2 - total0).abs() < 3e-6 * n as f64,
            "implicit {total0} -> {total2}"
        );
        // Variance decreases (diffusion smooths).
        let var: f64 = v.iter().map(|x| (x - total0 / n as f64).powi(2)).sum();
        assert!(var < 0.5 * 50.0 * 50.0 / 3.0 * n as f64);
    }

    /// Cross terms: a Gaussian diffused by a rotated tensor follows the analytic covariance
    /// `Sigma(t) = Sigma0 + 2 D t`, including its off-diagonal (xy) part.
    #[test]
    fn rotated_tensor_spreads_a_gaussian_along_the_fibre() {
        let n = 41u32;
        let angle = std::f32::consts::FRAC_PI_4;
        let (s, c) = angle.sin_cos();
        // Three layers in z: cross terms live on vertices whose eight cells all exist.
        let mut m3 = VoxelMesh::cuboid(0.1, [n, n, 3]).expect("mesh");
        for cell in 0..m3.len() {
            m3.fibre[cell] = [c, s, 0.0];
            m3.sheet[cell] = [-s, c, 0.0];
        }
        let cond = Conductivity {
            fibre_s_per_m: 0.14,
            sheet_s_per_m: 0.014,
            normal_s_per_m: 0.014,
        };
        let op = DiffusionOperator::new(&m3, &cond, 140.0, 1.0).expect("op");
        let d_f = 0.14 / 1.4;
        let d_s = 0.014 / 1.4;
        let sigma0 = 0.2f64;
        let centre = 2.0;
        let mut v: Vec<f64> = (0..m3.len())
            .map(|cell| {
                let p = m3.centre_mm(cell);
                let (x, y) = (p[0] - centre, p[1] - centre);
                (-(x * x + y * y) / (2.0 * sigma0 * sigma0)).exp()
            })
            .collect();
        let mut ws = CgWorkspace::new(m3.len());
        let dt = 0.05;
        let steps = 10;
        for _ in 0..steps {
            op.implicit_step(&mut v, &mut ws, dt).expect("cg");
        }
        let t = dt * f64::from(steps);
        // Second moments of the middle layer.
        let (mut m0, mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0, 0.0);
        for cell in 0..m3.len() {
            if m3.ijk[cell][2] != 1 {
                continue;
            }
            let p = m3.centre_mm(cell);
            let (x, y) = (p[0] - centre, p[1] - centre);
            m0 += v[cell];
            sxx += v[cell] * x * x;
            syy += v[cell] * y * y;
            sxy += v[cell] * x * y;
        }
        let (sxx, syy, sxy) = (sxx / m0, syy / m0, sxy / m0);
        eprintln!("second moments xx {sxx:.5} yy {syy:.5} xy {sxy:.5}");
        // Analytic: fibre at 45 degrees: Dxx = Dyy = (Df + Ds)/2, Dxy = (Df - Ds)/2.
        let exp_xx = sigma0 * sigma0 + 2.0 * t * (d_f + d_s) / 2.0;
        let exp_xy = 2.0 * t * (d_f - d_s) / 2.0;
        // The scheme is exact on quadratics and backward Euler grows second moments exactly
        // linearly, so only the boundary (5 sigma away) and rounding remain: 0.5%.
        assert!(
            (sxx - exp_xx).abs() < 0.005 * exp_xx,
            "sxx {sxx} vs {exp_xx}"
        );
        assert!(
            (syy - exp_xx).abs() < 0.005 * exp_xx,
            "syy {syy} vs {exp_xx}"
        );
        assert!(
            (sxy - exp_xy).abs() < 0.005 * exp_xy,
            "sxy {sxy} vs {exp_xy}"
        );
    }
}
