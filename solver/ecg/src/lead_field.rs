//! Lead fields: the pseudo-ECG integral as fixed weights over the mesh cells.
//!
//! # Discretisation
//!
//! On a voxel mesh of spacing `h` (mm) with cell centres `x_c`, the integral is the midpoint
//! rule over the cells:
//!
//! ```text
//! phi_e = k * h^3 * sum_c (sigma_c g_c) . (x_c - x_e) / |x_c - x_e|^3
//! ```
//!
//! with `k` from the [`EcgScale`] (`1/(4 pi sigma_b)` for physical mV), `sigma_c` the cell's
//! conductivity tensor ([`Conductivity::tensor`], S/m, including the cell's
//! `conductivity_multiplier`) and `g_c` the discrete gradient of Vm (mV/mm). Along each axis `a`
//!
//! ```text
//! g_c,a = (V[p(c, a)] - V[m(c, a)]) / (2 h)
//! ```
//!
//! where `p` and `m` are the +a and -a face neighbours, and a missing neighbour (a no-flux
//! boundary) is replaced by the cell itself: the mirror ghost `V_ghost = V_c` that makes the
//! normal derivative vanish on the boundary face, consistent with the solver's no-flux
//! condition. Inside the tissue this is the central difference; at a boundary it is the
//! one-sided difference halved; across a one-cell-thick layer it is zero. A uniform Vm
//! therefore gives exactly zero (every row of weights sums to zero in exact arithmetic).
//!
//! Writing `u_c = sigma_c (x_c - x_e)/|x_c - x_e|^3` (symmetric tensor) and collecting the
//! coefficient of each `V_j` (transposing the gradient operator) gives the lead field
//!
//! ```text
//! w_j = k h^2 / 2 * sum_a ( [m(j,a) exists ? u_m(j,a),a : -u_j,a]
//!                         - [p(j,a) exists ? u_p(j,a),a : -u_j,a] )
//! ```
//!
//! so that `sum_j w_j V_j` equals the discrete integral above for every Vm, exactly up to
//! floating-point round-off; [`pseudo_ecg_direct`] evaluates the integral the other way round
//! (gradient first) and the tests hold the two together.
//!
//! Which current sources the ECG sees is the [`EcgSource`]. The physical formula weights
//! `grad(Vm)` by the intracellular tensor sigma_i ([`EcgSource::Tensor`], with each cell's
//! `conductivity_multiplier`). The paper's pseudo-ECG (MonoAlg3D's, in the fork the paper cites)
//! uses a geometry-only Laplacian with no conductivity in the source term, i.e. an isotropic
//! source ([`EcgSource::Isotropic`], the default of the ecg node): with the tensor, transmural
//! and cross-fibre fronts, which dominate the QRS, count 7.6 times less than along-fibre ones
//! and the fast endocardial layer four times more, which shrinks and reshapes the QRS.
//!
//! # Storage and product
//!
//! [`LeadFieldMatrix`] holds one row of f32 weights per electrode (sets of ten, row
//! `set * 10 + electrode`), accumulated in f64 while built. f32 halves the memory and the
//! bandwidth of the per-sample product (which is bound by reading the matrix once) and is
//! ample: each weight is rounded with a relative error of at most 2^-24, so the product
//! differs from the f64 one by at most `2^-24 * sum_j |w_j V_j|`. The product itself
//! accumulates in f64, because the rows sum to zero and the resting Vm (about -85 mV) makes
//! the sum a cancellation of large terms.

use std::fmt;
use std::hash::{Hash, Hasher};

use cardiotwin_solver::{Conductivity, MeshError, NO_NEIGHBOUR, VoxelMesh};
use rayon::prelude::*;

use crate::EcgError;
use crate::electrodes::{ELECTRODES_PER_SET, Electrode, ElectrodeSet};
use crate::leads::{EcgScale, TwelveLead};

/// The conductivity that weights `grad(Vm)` in the source term of the pseudo-ECG.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum EcgSource {
    /// The same scalar at every cell, whatever its fibres or multipliers: the paper's
    /// geometry-only source.
    Isotropic { sigma_s_per_m: f64 },
    /// The tensor of a [`Conductivity`] with each cell's `conductivity_multiplier`: the physical
    /// sigma_i weighting.
    Tensor(Conductivity),
}

impl EcgSource {
    /// The paper's source at its cross-fibre conductivity, 0.154 S/m (its MonoAlg3D
    /// configuration at 0.5 mm): amplitudes come out in the range of the sigma_i one, and
    /// the clinical scale ([`EcgScale::CLINICAL`]) is fitted on top of it.
    pub const PAPER: Self = Self::Isotropic {
        sigma_s_per_m: 0.154,
    };
}

impl From<Conductivity> for EcgSource {
    fn from(c: Conductivity) -> Self {
        Self::Tensor(c)
    }
}

impl From<&Conductivity> for EcgSource {
    fn from(c: &Conductivity) -> Self {
        Self::Tensor(*c)
    }
}

impl From<&EcgSource> for EcgSource {
    fn from(s: &EcgSource) -> Self {
        *s
    }
}

/// Symmetric 3x3 tensor as xx, yy, zz, xy, xz, yz.
type Sym = [f64; 6];

fn sym_of(t: [[f64; 3]; 3]) -> Sym {
    [t[0][0], t[1][1], t[2][2], t[0][1], t[0][2], t[1][2]]
}

fn sym_mul(s: &Sym, v: [f64; 3]) -> [f64; 3] {
    [
        s[0] * v[0] + s[3] * v[1] + s[4] * v[2],
        s[3] * v[0] + s[1] * v[1] + s[5] * v[2],
        s[4] * v[0] + s[5] * v[1] + s[2] * v[2],
    ]
}

/// The per-cell data the lead fields need, checked once per build: the conductivity tensors
/// and the bounding box of the cell centres.
struct Tissue<'m> {
    mesh: &'m VoxelMesh,
    tensors: Vec<Sym>,
    /// Lowest and highest cell-centre coordinates, mm.
    bbox_mm: [[f64; 3]; 2],
}

impl<'m> Tissue<'m> {
    /// Checks what the kernels index by or divide by, since a mesh may arrive deserialised
    /// from the network rather than from [`VoxelMesh::from_active_cells`]: no cells, a bad
    /// spacing or a neighbour index past the end would otherwise panic or give NaN weights.
    fn new(mesh: &'m VoxelMesh, source: &EcgSource) -> Result<Self, EcgError> {
        mesh.validate()?;
        if mesh.is_empty() {
            return Err(MeshError::Empty.into());
        }
        if !(mesh.spacing_mm.is_finite() && mesh.spacing_mm > 0.0) {
            return Err(MeshError::Spacing(mesh.spacing_mm).into());
        }
        let cells = mesh.len();
        for (cell, nb) in mesh.neighbours.iter().enumerate() {
            if let Some(&index) = nb
                .iter()
                .find(|&&n| n != NO_NEIGHBOUR && n as usize >= cells)
            {
                return Err(EcgError::Neighbour { cell, index, cells });
            }
        }
        let principal = match source {
            EcgSource::Isotropic { sigma_s_per_m } => {
                vec![("isotropic source conductivity (S/m)", *sigma_s_per_m)]
            }
            EcgSource::Tensor(c) => vec![
                ("fibre conductivity (S/m)", c.fibre_s_per_m),
                ("sheet conductivity (S/m)", c.sheet_s_per_m),
                ("normal conductivity (S/m)", c.normal_s_per_m),
            ],
        };
        for (what, value) in principal {
            if !(value.is_finite() && value >= 0.0) {
                return Err(EcgError::InvalidConductivity { what, value });
            }
        }
        if let Some((cell, &s)) = mesh
            .conductivity_multiplier
            .iter()
            .enumerate()
            .find(|(_, s)| !(s.is_finite() && **s >= 0.0))
        {
            return Err(EcgError::InvalidCellConductivity {
                what: "conductivity_multiplier",
                cell,
                value: f64::from(s),
            });
        }
        let tensors = (0..mesh.len())
            .into_par_iter()
            .map(|c| match source {
                EcgSource::Isotropic { sigma_s_per_m } => [
                    *sigma_s_per_m,
                    *sigma_s_per_m,
                    *sigma_s_per_m,
                    0.0,
                    0.0,
                    0.0,
                ],
                EcgSource::Tensor(k) => sym_of(k.tensor(mesh, c)),
            })
            .collect::<Vec<_>>();
        if let Some(cell) = tensors
            .iter()
            .position(|t| t.iter().any(|x| !x.is_finite()))
        {
            return Err(EcgError::InvalidCellConductivity {
                what: "tensor from fibre/sheet/normal",
                cell,
                value: f64::NAN,
            });
        }
        let mut bbox_mm = [[f64::INFINITY; 3], [f64::NEG_INFINITY; 3]];
        for c in 0..cells {
            let x = mesh.centre_mm(c);
            for a in 0..3 {
                bbox_mm[0][a] = bbox_mm[0][a].min(x[a]);
                bbox_mm[1][a] = bbox_mm[1][a].max(x[a]);
            }
        }
        Ok(Self {
            mesh,
            tensors,
            bbox_mm,
        })
    }

    /// The lead-field weights of up to [`ROWS_PER_PASS`] electrodes (see the module docs),
    /// written to `w`, one f64 row of `cells` values per electrode, back to back.
    fn rows(&self, electrodes_mm: &[[f64; 3]], coefficient: f64, w: &mut [f64]) {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the only requirement of calling a `target_feature(enable = "avx2")`
            // function is that the CPU supports AVX2, checked just above.
            return unsafe { build::rows_avx2(self, electrodes_mm, coefficient, w) };
        }
        build::rows_plain(self, electrodes_mm, coefficient, w);
    }

    /// Refuses a non-finite electrode, or one closer than a voxel spacing to a cell centre
    /// (inside or touching the tissue, where the 1/r^2 kernel is not resolved by one point
    /// per cell). Done before any allocation or overwrite, so a bad set changes nothing.
    fn check_electrode(
        &self,
        set: usize,
        electrode: Electrode,
        e: [f64; 3],
    ) -> Result<(), EcgError> {
        if e.iter().any(|x| !x.is_finite()) {
            return Err(EcgError::ElectrodeNotFinite {
                set,
                electrode,
                position_mm: e,
            });
        }
        let min_distance_mm = self.mesh.spacing_mm;
        // No cell centre is nearer than the box of all centres: torso electrodes are usually
        // well outside it, and this spares a pass over every cell for each of them.
        let to_box: f64 = (0..3)
            .map(|a| {
                (self.bbox_mm[0][a] - e[a])
                    .max(e[a] - self.bbox_mm[1][a])
                    .max(0.0)
                    .powi(2)
            })
            .sum();
        if to_box >= min_distance_mm * min_distance_mm {
            return Ok(());
        }
        let (cell, r2) = (0..self.mesh.len())
            .into_par_iter()
            .map(|c| {
                let x = self.mesh.centre_mm(c);
                (
                    c,
                    (x[0] - e[0]).powi(2) + (x[1] - e[1]).powi(2) + (x[2] - e[2]).powi(2),
                )
            })
            // Ties go to the lower cell index, so the report is the same for any thread count.
            .reduce(
                || (usize::MAX, f64::INFINITY),
                |a, b| {
                    if b.1 < a.1 || (b.1 == a.1 && b.0 < a.0) {
                        b
                    } else {
                        a
                    }
                },
            );
        if r2 < min_distance_mm * min_distance_mm {
            return Err(EcgError::ElectrodeTooClose {
                set,
                electrode,
                cell,
                distance_mm: r2.sqrt(),
                min_distance_mm,
            });
        }
        Ok(())
    }

    fn check_set(&self, set_index: usize, set: &ElectrodeSet) -> Result<(), EcgError> {
        for electrode in Electrode::ALL {
            self.check_electrode(set_index, electrode, set.position_mm(electrode))?;
        }
        Ok(())
    }
}

/// What a matrix was built from, so recomputing one set on a different anatomy is refused
/// instead of silently mixing two meshes in one matrix.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Fingerprint {
    cells: usize,
    hash: u64,
}

impl Fingerprint {
    fn of(mesh: &VoxelMesh, source: &EcgSource) -> Self {
        let mut h = std::collections::hash_map::DefaultHasher::new();
        mesh.spacing_mm.to_bits().hash(&mut h);
        for x in mesh.origin_mm {
            x.to_bits().hash(&mut h);
        }
        mesh.dims.hash(&mut h);
        mesh.ijk.hash(&mut h);
        for field in [&mesh.fibre, &mesh.sheet, &mesh.normal] {
            for v in field {
                for x in v {
                    x.to_bits().hash(&mut h);
                }
            }
        }
        for s in &mesh.conductivity_multiplier {
            s.to_bits().hash(&mut h);
        }
        let sigmas = match source {
            EcgSource::Isotropic { sigma_s_per_m } => [*sigma_s_per_m, f64::NAN, f64::NAN],
            EcgSource::Tensor(c) => [c.fibre_s_per_m, c.sheet_s_per_m, c.normal_s_per_m],
        };
        for s in sigmas {
            s.to_bits().hash(&mut h);
        }
        Self {
            cells: mesh.len(),
            hash: h.finish(),
        }
    }
}

/// Lead fields of every electrode of every electrode set over one mesh: `phi = W Vm`.
///
/// Row `set * 10 + electrode.index()` holds that electrode's weights (dimensionless: mV of
/// potential per mV of Vm, in the matrix's [`EcgScale`]). Memory is `rows * cells * 4` bytes:
/// 430 rows over 1.2 million cells take 2.06 GB, which is why the weights are f32.
pub struct LeadFieldMatrix {
    scale: EcgScale,
    coefficient: f64,
    cells: usize,
    sets: Vec<ElectrodeSet>,
    weights: Vec<f32>,
    fingerprint: Fingerprint,
}

impl fmt::Debug for LeadFieldMatrix {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("LeadFieldMatrix")
            .field("scale", &self.scale)
            .field("sets", &self.sets.len())
            .field("rows", &self.rows())
            .field("cells", &self.cells)
            .field("bytes", &self.memory_bytes())
            .finish()
    }
}

/// For each of `sets`, whether [`LeadFieldMatrix::build`] would take it: an electrode inside
/// or touching the tissue (a heart moved onto its electrodes) is refused with its reason. Lets
/// a caller drop such placements and keep the others. Fails only when the mesh itself is bad.
pub fn check_sets(
    mesh: &VoxelMesh,
    source: impl Into<EcgSource>,
    sets: &[ElectrodeSet],
) -> Result<Vec<Result<(), EcgError>>, EcgError> {
    let source: EcgSource = source.into();
    let tissue = Tissue::new(mesh, &source)?;
    Ok(sets
        .iter()
        .enumerate()
        .map(|(i, set)| tissue.check_set(i, set))
        .collect())
}

impl LeadFieldMatrix {
    /// Builds the lead fields of every electrode in `sets` over `mesh`, rows in parallel on the
    /// current rayon pool. Cost: `rows * cells` kernel evaluations; f64 scratch of
    /// `ROWS_PER_PASS * cells * 8` bytes per worker thread besides the matrix.
    pub fn build(
        mesh: &VoxelMesh,
        source: impl Into<EcgSource>,
        sets: Vec<ElectrodeSet>,
        scale: EcgScale,
    ) -> Result<Self, EcgError> {
        let source: EcgSource = source.into();
        let coefficient = scale.coefficient()?;
        if sets.is_empty() {
            return Err(EcgError::NoElectrodeSets);
        }
        let tissue = Tissue::new(mesh, &source)?;
        for (i, set) in sets.iter().enumerate() {
            tissue.check_set(i, set)?;
        }
        let cells = mesh.len();
        let rows = sets.len() * ELECTRODES_PER_SET;
        let mut weights = allocate(rows, cells)?;
        let positions: Vec<[f64; 3]> = sets
            .iter()
            .flat_map(|s| s.positions_mm.iter().copied())
            .collect();
        fill_rows(&tissue, &positions, coefficient, &mut weights);
        Ok(Self {
            scale,
            coefficient,
            cells,
            sets,
            weights,
            fingerprint: Fingerprint::of(mesh, &source),
        })
    }

    /// Replaces electrode set `set_index` with `set` and recomputes only its ten rows; every
    /// other row is left untouched (bit for bit). `mesh` and `conductivity` must be the ones
    /// the matrix was built with ([`EcgError::MeshMismatch`] otherwise). On any error the
    /// matrix is unchanged.
    pub fn recompute_set(
        &mut self,
        mesh: &VoxelMesh,
        source: impl Into<EcgSource>,
        set_index: usize,
        set: ElectrodeSet,
    ) -> Result<(), EcgError> {
        let source: EcgSource = source.into();
        if set_index >= self.sets.len() {
            return Err(EcgError::SetIndex {
                index: set_index,
                sets: self.sets.len(),
            });
        }
        if mesh.len() != self.cells || Fingerprint::of(mesh, &source) != self.fingerprint {
            return Err(EcgError::MeshMismatch);
        }
        let tissue = Tissue::new(mesh, &source)?;
        tissue.check_set(set_index, &set)?;
        let start = set_index * ELECTRODES_PER_SET * self.cells;
        let end = start + ELECTRODES_PER_SET * self.cells;
        fill_rows(
            &tissue,
            &set.positions_mm,
            self.coefficient,
            &mut self.weights[start..end],
        );
        self.sets[set_index] = set;
        Ok(())
    }

    /// `out[row] = sum_c W[row, c] * vm_mv[c]`, accumulated in f64. One sample; `vm_mv` has
    /// one value per cell, `out` one per row.
    ///
    /// Groups of [`ROW_GROUP`] rows run in parallel, and each walks the cells in tiles of
    /// [`TILE`] so the tile of Vm stays in cache for all the rows of its group instead of
    /// being streamed again for every row: the matrix is then read once per sample, which is
    /// the bound. The result does not depend on the thread count.
    pub fn apply(&self, vm_mv: &[f32], out: &mut [f64]) -> Result<(), EcgError> {
        if vm_mv.len() != self.cells {
            return Err(EcgError::Length {
                what: "Vm frame",
                expected: self.cells,
                got: vm_mv.len(),
            });
        }
        if out.len() != self.rows() {
            return Err(EcgError::Length {
                what: "electrode potential output",
                expected: self.rows(),
                got: out.len(),
            });
        }
        product(&self.weights, self.cells, vm_mv, out);
        Ok(())
    }

    /// The product for several samples at once, reading each weight once for every
    /// [`BLOCK`](Self::BLOCK) samples instead of once per sample, for when samples can wait a
    /// few ms (the per-sample product is bound by reading the matrix). `vm_mv` holds
    /// `samples` frames back to back; `out` holds `samples` blocks of `rows()` potentials,
    /// sample-major. The same sums as [`apply`](Self::apply), grouped into fewer partial sums
    /// (so the two agree to f64 round-off, not bit for bit).
    pub fn apply_samples(&self, vm_mv: &[f32], out: &mut [f64]) -> Result<(), EcgError> {
        let cells = self.cells;
        let samples = vm_mv.len() / cells;
        if vm_mv.len() != samples * cells {
            return Err(EcgError::Length {
                what: "Vm frames (a whole number of frames)",
                expected: samples * cells,
                got: vm_mv.len(),
            });
        }
        let rows = self.rows();
        if out.len() != samples * rows {
            return Err(EcgError::Length {
                what: "electrode potential output",
                expected: samples * rows,
                got: out.len(),
            });
        }
        // Per row group: ROW_GROUP x samples sums, row-major.
        let per_group: Vec<Vec<f64>> = self
            .weights
            .par_chunks(ROW_GROUP * cells)
            .map_init(
                || vec![0.0_f64; samples * TILE],
                |tiles, w| {
                    let rows_here = w.len() / cells;
                    let mut acc = vec![0.0_f64; rows_here * samples];
                    for start in (0..cells).step_by(TILE) {
                        let end = (start + TILE).min(cells);
                        let len = end - start;
                        for (s, t) in tiles.chunks_mut(TILE).enumerate() {
                            widen(&vm_mv[s * cells + start..s * cells + end], &mut t[..len]);
                        }
                        let tiles = &*tiles;
                        let tile = |s: usize| &tiles[s * TILE..s * TILE + len];
                        for r in 0..rows_here {
                            let wr = &w[r * cells + start..r * cells + end];
                            let acc_r = &mut acc[r * samples..(r + 1) * samples];
                            let mut s = 0;
                            while s + Self::BLOCK <= samples {
                                let d = kernels::dot4(
                                    wr,
                                    [tile(s), tile(s + 1), tile(s + 2), tile(s + 3)],
                                );
                                for (a, x) in acc_r[s..s + Self::BLOCK].iter_mut().zip(d) {
                                    *a += x;
                                }
                                s += Self::BLOCK;
                            }
                            for (k, a) in acc_r.iter_mut().enumerate().skip(s) {
                                *a += kernels::dot(wr, tile(k));
                            }
                        }
                    }
                    acc
                },
            )
            .collect();
        for (g, acc) in per_group.iter().enumerate() {
            let rows_here = acc.len() / samples.max(1);
            for r in 0..rows_here {
                for s in 0..samples {
                    out[s * rows + g * ROW_GROUP + r] = acc[r * samples + s];
                }
            }
        }
        Ok(())
    }

    /// Samples read per pass over the matrix in [`apply_samples`](Self::apply_samples).
    pub const BLOCK: usize = 4;

    /// The twelve leads of every set from the electrode potentials that
    /// [`apply`](Self::apply) wrote, in the matrix's scale.
    pub fn twelve_leads(&self, potentials: &[f64]) -> Result<Vec<TwelveLead>, EcgError> {
        if potentials.len() != self.rows() {
            return Err(EcgError::Length {
                what: "electrode potentials",
                expected: self.rows(),
                got: potentials.len(),
            });
        }
        Ok(potentials
            .chunks_exact(ELECTRODES_PER_SET)
            .map(|p| {
                let p: [f64; ELECTRODES_PER_SET] = std::array::from_fn(|i| p[i]);
                TwelveLead::from_electrodes(&p, self.scale)
            })
            .collect())
    }

    pub fn scale(&self) -> EcgScale {
        self.scale
    }

    pub fn sets(&self) -> &[ElectrodeSet] {
        &self.sets
    }

    pub fn rows(&self) -> usize {
        self.sets.len() * ELECTRODES_PER_SET
    }

    pub fn cells(&self) -> usize {
        self.cells
    }

    /// The weights of one electrode (one row).
    pub fn row(&self, set: usize, electrode: Electrode) -> Option<&[f32]> {
        let r = set.checked_mul(ELECTRODES_PER_SET)? + electrode.index();
        self.weights.get(r * self.cells..(r + 1) * self.cells)
    }

    /// All weights, row-major (`rows() x cells()`, row `set * 10 + electrode`): the layout
    /// to upload to another backend (a GPU) that runs the same product.
    pub fn weights(&self) -> &[f32] {
        &self.weights
    }

    /// Bytes held by the weights (the rest of the struct is negligible).
    pub fn memory_bytes(&self) -> usize {
        self.weights.len() * std::mem::size_of::<f32>()
    }
}

/// `out[row] = sum_c weights[row, c] * vm_mv[c]` for row-major `weights` of `out.len()` rows
/// (lengths checked by the caller); see [`LeadFieldMatrix::apply`].
fn product(weights: &[f32], cells: usize, vm_mv: &[f32], out: &mut [f64]) {
    out.par_chunks_mut(ROW_GROUP)
        .zip(weights.par_chunks(ROW_GROUP * cells))
        .for_each_init(
            || vec![0.0_f64; TILE],
            |tile, (o, w)| {
                let mut acc = [0.0_f64; ROW_GROUP];
                for start in (0..cells).step_by(TILE) {
                    let end = (start + TILE).min(cells);
                    let v = &mut tile[..end - start];
                    widen(&vm_mv[start..end], v);
                    for (r, a) in acc.iter_mut().enumerate().take(o.len()) {
                        *a += kernels::dot(&w[r * cells + start..r * cells + end], v);
                    }
                }
                o.copy_from_slice(&acc[..o.len()]);
            },
        );
}

/// Lead fields of single points, for body-surface maps: row `i` is the potential at the
/// `i`-th kept point (not a lead: subtract the Wilson terminal for a unipolar one), in the
/// scale's unit, with the same weights [`LeadFieldMatrix`] gives an electrode there.
pub struct PointLeadFields {
    scale: EcgScale,
    cells: usize,
    kept: Vec<usize>,
    weights: Vec<f32>,
}

impl fmt::Debug for PointLeadFields {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("PointLeadFields")
            .field("scale", &self.scale)
            .field("points", &self.kept.len())
            .field("cells", &self.cells)
            .finish()
    }
}

impl PointLeadFields {
    /// Builds the rows of `points_mm`, leaving out the points that are not finite or lie
    /// within one mesh spacing of a cell centre, where the integral has no meaning (an
    /// electrode is refused there). [`kept`](Self::kept) says which points have rows.
    pub fn build(
        mesh: &VoxelMesh,
        source: impl Into<EcgSource>,
        points_mm: &[[f64; 3]],
        scale: EcgScale,
    ) -> Result<Self, EcgError> {
        let source: EcgSource = source.into();
        let coefficient = scale.coefficient()?;
        let tissue = Tissue::new(mesh, &source)?;
        let kept: Vec<usize> = (0..points_mm.len())
            .filter(|&i| {
                tissue
                    .check_electrode(0, Electrode::RA, points_mm[i])
                    .is_ok()
            })
            .collect();
        let positions: Vec<[f64; 3]> = kept.iter().map(|&i| points_mm[i]).collect();
        let cells = mesh.len();
        let mut weights = allocate(positions.len(), cells)?;
        fill_rows(&tissue, &positions, coefficient, &mut weights);
        Ok(Self {
            scale,
            cells,
            kept,
            weights,
        })
    }

    /// Indices (into the points given to [`build`](Self::build)) of the rows, in row order.
    pub fn kept(&self) -> &[usize] {
        &self.kept
    }

    pub fn scale(&self) -> EcgScale {
        self.scale
    }

    /// The potential at every kept point for one Vm frame.
    pub fn apply(&self, vm_mv: &[f32], out: &mut [f64]) -> Result<(), EcgError> {
        if vm_mv.len() != self.cells {
            return Err(EcgError::Length {
                what: "Vm frame",
                expected: self.cells,
                got: vm_mv.len(),
            });
        }
        if out.len() != self.kept.len() {
            return Err(EcgError::Length {
                what: "point potential output",
                expected: self.kept.len(),
                got: out.len(),
            });
        }
        product(&self.weights, self.cells, vm_mv, out);
        Ok(())
    }
}

/// A zeroed `rows * cells` f32 buffer, or a typed error instead of an abort when it is too big.
fn allocate(rows: usize, cells: usize) -> Result<Vec<f32>, EcgError> {
    let too_big = || EcgError::Allocation {
        rows,
        cells,
        bytes: rows as u128 * cells as u128 * std::mem::size_of::<f32>() as u128,
    };
    let len = rows.checked_mul(cells).ok_or_else(too_big)?;
    let mut v = Vec::new();
    v.try_reserve_exact(len).map_err(|_| too_big())?;
    // Zeroed in parallel: at 2 GB the first touch of every page is a visible part of a build.
    v.par_extend(rayon::iter::repeat_n(0.0, len));
    Ok(v)
}

/// Fills consecutive rows of `weights` with the lead fields of `positions`, in parallel over
/// groups of [`ROWS_PER_PASS`] rows.
fn fill_rows(tissue: &Tissue<'_>, positions: &[[f64; 3]], coefficient: f64, weights: &mut [f32]) {
    let cells = tissue.mesh.len();
    weights
        .par_chunks_mut(ROWS_PER_PASS * cells)
        .zip(positions.par_chunks(ROWS_PER_PASS))
        .for_each_init(
            || vec![0.0_f64; ROWS_PER_PASS * cells],
            |acc, (rows, group)| {
                let acc = &mut acc[..group.len() * cells];
                tissue.rows(group, coefficient, acc);
                // Rounded once, after all the f64 sums: relative error at most 2^-24 per weight.
                for (out, w) in rows.iter_mut().zip(acc.iter()) {
                    *out = *w as f32;
                }
            },
        );
}

/// Electrodes whose rows are built in one pass over the mesh: the mesh data (84 bytes per
/// cell of tensor, neighbours and grid index) is then read once per group instead of once
/// per electrode, which is what bounds the build at a million cells.
pub const ROWS_PER_PASS: usize = 4;

/// The lead-field build kernel.
///
/// Cells are taken in chunks of [`CHUNK`](build::CHUNK): first `u_c` (scaled by
/// `k h^2 / 2`) for the whole chunk, a loop without stores to shared data that the compiler
/// vectorises, square roots and divisions included; then the transposed gradient applied
/// as a scatter, `+u_c,a` onto `p(c, a)` and `-u_c,a` onto `m(c, a)` (the cell itself where
/// the neighbour is missing). That sums exactly the terms of the gather formula in the module
/// docs, with one f64 of scratch per cell and row instead of a stored `u` for every cell.
/// As for the product, an AVX2 copy of the same code is chosen at run time; there is no fused
/// multiply-add, and IEEE square root and division are correctly rounded on both, so the two
/// give bit-identical weights (a test holds them to it).
mod build {
    use super::{NO_NEIGHBOUR, Tissue, sym_mul};

    pub(super) const CHUNK: usize = 256;

    #[inline(always)]
    pub(super) fn rows_plain(
        tissue: &Tissue<'_>,
        electrodes_mm: &[[f64; 3]],
        coefficient: f64,
        w: &mut [f64],
    ) {
        let mesh = tissue.mesh;
        let cells = mesh.len();
        w.fill(0.0);
        let h = mesh.spacing_mm;
        let o = mesh.origin_mm;
        let k = coefficient * h * h * 0.5;
        let own = |n: u32, c: usize| if n == NO_NEIGHBOUR { c } else { n as usize };
        let mut u = [[0.0_f64; CHUNK]; 3];
        for start in (0..cells).step_by(CHUNK) {
            let end = (start + CHUNK).min(cells);
            let ijk = &mesh.ijk[start..end];
            let tensors = &tissue.tensors[start..end];
            let neighbours = &mesh.neighbours[start..end];
            for (row, e) in w.chunks_exact_mut(cells).zip(electrodes_mm) {
                for (i, (p, t)) in ijk.iter().zip(tensors).enumerate() {
                    // The same expression as `VoxelMesh::centre_mm`, so the direct integral
                    // sees the same centres to the bit.
                    let d = [
                        o[0] + h * f64::from(p[0]) - e[0],
                        o[1] + h * f64::from(p[1]) - e[1],
                        o[2] + h * f64::from(p[2]) - e[2],
                    ];
                    let r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
                    let scale = k / (r2 * r2.sqrt());
                    let v = sym_mul(t, d);
                    u[0][i] = scale * v[0];
                    u[1][i] = scale * v[1];
                    u[2][i] = scale * v[2];
                }
                for (i, nb) in neighbours.iter().enumerate() {
                    let c = start + i;
                    for (a, ua) in u.iter().enumerate() {
                        row[own(nb[2 * a + 1], c)] += ua[i];
                        row[own(nb[2 * a], c)] -= ua[i];
                    }
                }
            }
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    pub(super) fn rows_avx2(
        tissue: &Tissue<'_>,
        electrodes_mm: &[[f64; 3]],
        coefficient: f64,
        w: &mut [f64],
    ) {
        rows_plain(tissue, electrodes_mm, coefficient, w);
    }
}

/// Copies a tile of f32 Vm into f64 once, so the rows of a group share the conversion.
fn widen(from: &[f32], to: &mut [f64]) {
    for (t, f) in to.iter_mut().zip(from) {
        *t = f64::from(*f);
    }
}

/// Rows that share one pass over a tile of Vm in the product.
pub const ROW_GROUP: usize = 8;
/// Cells per tile in the product: 16 KiB of f32 Vm, which stays in L1/L2 while the rows of a
/// group read it.
pub const TILE: usize = 4096;

/// The product's inner loops: f32 weights and Vm, f64 accumulation.
///
/// The plain versions are written with independent accumulators so the compiler vectorises
/// them; on x86-64 the same code is also compiled with AVX2 enabled and chosen at run time,
/// since the default x86-64 target only has SSE2 and the f32-to-f64 conversions then limit
/// the product before memory bandwidth does. Both versions do the same operations in the same
/// order (no fused multiply-add), so their results are bit-identical.
mod kernels {
    const L: usize = 16;
    const L4: usize = 4;

    #[inline(always)]
    fn dot_plain(w: &[f32], v: &[f64]) -> f64 {
        let mut acc = [0.0_f64; L];
        let wc = w.chunks_exact(L);
        let vc = v.chunks_exact(L);
        let tail: f64 = wc
            .remainder()
            .iter()
            .zip(vc.remainder())
            .map(|(a, b)| f64::from(*a) * b)
            .sum();
        for (a, b) in wc.zip(vc) {
            for k in 0..L {
                acc[k] += f64::from(a[k]) * b[k];
            }
        }
        acc.iter().sum::<f64>() + tail
    }

    #[inline(always)]
    fn dot4_plain(w: &[f32], v: [&[f64]; 4]) -> [f64; 4] {
        let mut acc = [[0.0_f64; L4]; 4];
        let n = w.len() / L4 * L4;
        let [v0, v1, v2, v3] = v.map(|x| x[..n].chunks_exact(L4));
        for ((((wk, a), b), c), d) in w[..n].chunks_exact(L4).zip(v0).zip(v1).zip(v2).zip(v3) {
            for k in 0..L4 {
                let wf = f64::from(wk[k]);
                acc[0][k] += wf * a[k];
                acc[1][k] += wf * b[k];
                acc[2][k] += wf * c[k];
                acc[3][k] += wf * d[k];
            }
        }
        std::array::from_fn(|s| {
            let tail: f64 = w[n..]
                .iter()
                .zip(&v[s][n..])
                .map(|(a, b)| f64::from(*a) * b)
                .sum();
            acc[s].iter().sum::<f64>() + tail
        })
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn dot_avx2(w: &[f32], v: &[f64]) -> f64 {
        dot_plain(w, v)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn dot4_avx2(w: &[f32], v: [&[f64]; 4]) -> [f64; 4] {
        dot4_plain(w, v)
    }

    /// `sum w_i v_i` over the common length.
    pub(super) fn dot(w: &[f32], v: &[f64]) -> f64 {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the only requirement of calling a `target_feature(enable = "avx2")`
            // function is that the CPU supports AVX2, checked just above.
            return unsafe { dot_avx2(w, v) };
        }
        dot_plain(w, v)
    }

    /// Four dot products of `w` with frames of the same length, one pass over `w`.
    pub(super) fn dot4(w: &[f32], v: [&[f64]; 4]) -> [f64; 4] {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: as in `dot`, AVX2 support is checked just above.
            return unsafe { dot4_avx2(w, v) };
        }
        dot4_plain(w, v)
    }

    #[cfg(test)]
    mod tests {
        #[test]
        fn dispatched_and_plain_kernels_agree_bit_for_bit() {
            let n = 4096 + 37;
            let w: Vec<f32> = (0..n)
                .map(|i| ((i * 37) % 101) as f32 * 1e-3 - 0.05)
                .collect();
            let f: Vec<Vec<f64>> = (0..4)
                .map(|s| (0..n).map(|i| ((i * (s + 3)) % 97) as f64 - 85.0).collect())
                .collect();
            let d = super::dot(&w, &f[0]);
            assert_eq!(d.to_bits(), super::dot_plain(&w, &f[0]).to_bits());
            let exact: f64 = w.iter().zip(&f[0]).map(|(a, b)| f64::from(*a) * b).sum();
            assert!((d - exact).abs() < 1e-9 * exact.abs().max(1.0));
            let frames = [&f[0][..], &f[1][..], &f[2][..], &f[3][..]];
            let d4 = super::dot4(&w, frames);
            assert_eq!(
                d4.map(f64::to_bits),
                super::dot4_plain(&w, frames).map(f64::to_bits)
            );
            for s in 0..4 {
                let e: f64 = w.iter().zip(&f[s]).map(|(a, b)| f64::from(*a) * b).sum();
                assert!((d4[s] - e).abs() < 1e-9 * e.abs().max(1.0));
            }
        }
    }
}

/// The f64 lead field of one electrode, before rounding to f32: the reference the f32 matrix
/// is checked against, and the row for callers that need full precision. A refused position
/// is reported as electrode RA of set 0.
pub fn lead_field_row(
    mesh: &VoxelMesh,
    source: impl Into<EcgSource>,
    electrode_mm: [f64; 3],
    scale: EcgScale,
) -> Result<Vec<f64>, EcgError> {
    let source: EcgSource = source.into();
    let coefficient = scale.coefficient()?;
    let tissue = Tissue::new(mesh, &source)?;
    tissue.check_electrode(0, Electrode::RA, electrode_mm)?;
    let mut w = vec![0.0; mesh.len()];
    tissue.rows(&[electrode_mm], coefficient, &mut w);
    Ok(w)
}

/// The discretised pseudo-ECG evaluated directly (gradient of Vm first, then the integral),
/// in f64: `k h^3 sum_c (sigma_c g_c) . (x_c - x_e)/|x_c - x_e|^3` with the mirror-ghost
/// gradient of the module docs. Slow (one pass per electrode per sample); the lead fields
/// must reproduce it to round-off. A refused position is reported as electrode RA of set 0.
pub fn pseudo_ecg_direct(
    mesh: &VoxelMesh,
    source: impl Into<EcgSource>,
    electrode_mm: [f64; 3],
    vm_mv: &[f64],
    scale: EcgScale,
) -> Result<f64, EcgError> {
    let source: EcgSource = source.into();
    let coefficient = scale.coefficient()?;
    if vm_mv.len() != mesh.len() {
        return Err(EcgError::Length {
            what: "Vm field",
            expected: mesh.len(),
            got: vm_mv.len(),
        });
    }
    let tissue = Tissue::new(mesh, &source)?;
    tissue.check_electrode(0, Electrode::RA, electrode_mm)?;
    let h = mesh.spacing_mm;
    let mut sum = 0.0;
    for (c, nb) in mesh.neighbours.iter().enumerate() {
        let v = |n: u32| {
            if n == NO_NEIGHBOUR {
                vm_mv[c]
            } else {
                vm_mv[n as usize]
            }
        };
        let g: [f64; 3] = std::array::from_fn(|a| (v(nb[2 * a + 1]) - v(nb[2 * a])) / (2.0 * h));
        let flux = sym_mul(&tissue.tensors[c], g);
        let x = mesh.centre_mm(c);
        let d: [f64; 3] = std::array::from_fn(|a| x[a] - electrode_mm[a]);
        let r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
        let r3 = r2 * r2.sqrt();
        sum += (flux[0] * d[0] + flux[1] * d[1] + flux[2] * d[2]) / r3;
    }
    Ok(coefficient * h.powi(3) * sum)
}

#[cfg(test)]
mod tests {
    /// The isotropic source is the tensor one with the same scalar on every axis and no cell
    /// multiplier: the fast layer or an infarct's halved conductivity change nothing in it.
    #[test]
    fn an_isotropic_source_ignores_fibres_and_cell_multipliers() {
        let mut mesh = VoxelMesh::cuboid(1.0, [6, 5, 4]).expect("mesh");
        let set = ElectrodeSet::new(std::array::from_fn(|i| {
            let a = i as f64 * 0.7;
            [60.0 * a.cos(), 60.0 * a.sin(), 15.0 + i as f64]
        }));
        let sigma = 0.154;
        let iso = EcgSource::Isotropic {
            sigma_s_per_m: sigma,
        };
        let same = Conductivity {
            fibre_s_per_m: sigma,
            sheet_s_per_m: sigma,
            normal_s_per_m: sigma,
        };
        let a =
            LeadFieldMatrix::build(&mesh, iso, vec![set], EcgScale::default()).expect("isotropic");
        let b =
            LeadFieldMatrix::build(&mesh, same, vec![set], EcgScale::default()).expect("tensor");
        let close = |x: &[f32], y: &[f32]| {
            x.iter()
                .zip(y)
                .all(|(p, q)| (p - q).abs() <= 1e-6 * (1.0 + q.abs()))
        };
        assert!(close(a.weights(), b.weights()));
        for c in 0..mesh.len() {
            mesh.conductivity_multiplier[c] = if c % 3 == 0 { 4.0 } else { 0.5 };
        }
        let a2 =
            LeadFieldMatrix::build(&mesh, iso, vec![set], EcgScale::default()).expect("isotropic");
        let b2 =
            LeadFieldMatrix::build(&mesh, same, vec![set], EcgScale::default()).expect("tensor");
        assert!(
            close(a2.weights(), a.weights()),
            "isotropic ignores the multipliers"
        );
        assert!(
            !close(b2.weights(), b.weights()),
            "the tensor source sees them"
        );
    }
    use super::*;

    /// An irregular block: a 9 x 7 x 5 box with a hole and a missing corner, fibres rotated off
    /// the axes and a non-uniform conductivity scale, so every boundary case of the gradient
    /// and the full tensor are exercised.
    fn irregular_mesh() -> VoxelMesh {
        let mut ijk = Vec::new();
        for k in 0..5u32 {
            for j in 0..7u32 {
                for i in 0..9u32 {
                    let hole = (3..5).contains(&i) && (2..4).contains(&j) && k >= 1;
                    let corner = i >= 7 && j >= 5;
                    let spike = j == 6 && k == 4 && i < 3; // a one-cell-thick strip
                    if !hole && !corner && (!spike || i == 1) {
                        ijk.push([i, j, k]);
                    }
                }
            }
        }
        let mut m = VoxelMesh::from_active_cells(0.5, [-2.0, 1.0, 0.5], [9, 7, 5], ijk)
            .expect("valid mesh");
        for c in 0..m.len() {
            let t = c as f32 * 0.37;
            let f = [t.cos() * 0.8, t.sin() * 0.8, 0.6_f32];
            let s = [-t.sin(), t.cos(), 0.0];
            let n = [
                f[1] * s[2] - f[2] * s[1],
                f[2] * s[0] - f[0] * s[2],
                f[0] * s[1] - f[1] * s[0],
            ];
            m.fibre[c] = f;
            m.sheet[c] = s;
            m.normal[c] = n;
            m.conductivity_multiplier[c] = 1.0 + (c % 5) as f32 * 0.5;
        }
        m
    }

    fn vm_field(n: usize) -> Vec<f32> {
        (0..n)
            .map(|c| -85.0 + 105.0 * (((c * 7919) % 101) as f32 / 100.0))
            .collect()
    }

    fn set_around(centre: [f64; 3], radius_mm: f64, turn: f64) -> ElectrodeSet {
        ElectrodeSet::new(std::array::from_fn(|i| {
            let a = turn + i as f64 * 0.7;
            let b = (i as f64 * 0.9).sin();
            [
                centre[0] + radius_mm * a.cos() * b.cos(),
                centre[1] + radius_mm * a.sin() * b.cos(),
                centre[2] + radius_mm * b.sin(),
            ]
        }))
    }

    #[test]
    fn check_sets_names_each_set_with_an_electrode_in_the_tissue() {
        let mesh = irregular_mesh();
        let c = Conductivity::NIEDERER_2011;
        let clear = set_around([0.0, 3.0, 1.5], 12.0, 0.3);
        let mut inside = clear;
        inside.positions_mm[Electrode::V1.index()] = mesh.centre_mm(4);
        let checks = check_sets(&mesh, c, &[clear, inside, clear]).expect("mesh is fine");
        assert_eq!(checks.len(), 3);
        assert!(checks[0].is_ok() && checks[2].is_ok());
        assert!(matches!(
            checks[1],
            Err(EcgError::ElectrodeTooClose {
                set: 1,
                electrode: Electrode::V1,
                cell: 4,
                ..
            })
        ));
        // The matrix of the clear sets builds; with the bad one it is refused.
        assert!(LeadFieldMatrix::build(&mesh, c, vec![clear, clear], EcgScale::PAPER).is_ok());
        assert!(LeadFieldMatrix::build(&mesh, c, vec![clear, inside], EcgScale::PAPER).is_err());
    }

    #[test]
    fn point_lead_fields_match_the_electrode_rows_and_skip_points_in_tissue() {
        let mesh = irregular_mesh();
        let c = Conductivity::NIEDERER_2011;
        let set = set_around([0.0, 3.0, 1.5], 12.0, 0.3);
        let matrix = LeadFieldMatrix::build(&mesh, c, vec![set], EcgScale::PAPER).expect("matrix");
        // The set's electrodes, with a point inside the block and a NaN among them.
        let mut points: Vec<[f64; 3]> = set.positions_mm.to_vec();
        points.insert(3, mesh.centre_mm(10));
        points.push([f64::NAN, 0.0, 0.0]);
        let fields = PointLeadFields::build(&mesh, c, &points, EcgScale::PAPER).expect("fields");
        assert_eq!(fields.kept(), &[0, 1, 2, 4, 5, 6, 7, 8, 9, 10]);
        let vm = vm_field(mesh.len());
        let mut from_points = vec![0.0; fields.kept().len()];
        fields.apply(&vm, &mut from_points).expect("apply");
        let mut from_matrix = vec![0.0; matrix.rows()];
        matrix.apply(&vm, &mut from_matrix).expect("apply");
        assert_eq!(
            from_points, from_matrix,
            "the same weights and the same product"
        );
        assert!(fields.apply(&vm[1..], &mut from_points).is_err());
    }

    #[test]
    fn lead_field_equals_direct_integral_to_round_off() {
        let mesh = irregular_mesh();
        let cond = Conductivity::NIEDERER_2011;
        let vm32 = vm_field(mesh.len());
        let vm: Vec<f64> = vm32.iter().map(|&v| f64::from(v)).collect();
        let scale = EcgScale::default();
        let sets = vec![
            set_around([0.0, 2.5, 1.5], 30.0, 0.1),
            set_around([0.0; 3], 8.0, 2.0),
        ];
        let matrix = LeadFieldMatrix::build(&mesh, cond, sets.clone(), scale).expect("builds");
        let mut out = vec![0.0; matrix.rows()];
        matrix.apply(&vm32, &mut out).expect("lengths match");
        for (s, set) in sets.iter().enumerate() {
            for e in Electrode::ALL {
                let x = set.position_mm(e);
                let direct = pseudo_ecg_direct(&mesh, cond, x, &vm, scale).expect("valid");
                let w = lead_field_row(&mesh, cond, x, scale).expect("valid");
                let f64_product: f64 = w.iter().zip(&vm).map(|(a, b)| a * b).sum();
                let magnitude: f64 = w.iter().zip(&vm).map(|(a, b)| (a * b).abs()).sum();
                // Same sum in a different order: a few ulps of the sum of magnitudes.
                let tol64 = 64.0 * f64::EPSILON * magnitude;
                assert!(
                    (f64_product - direct).abs() <= tol64,
                    "set {s} {e}: {f64_product} vs {direct} (tol {tol64})"
                );
                // f32 storage: each weight within 2^-24 relative, so the product is within
                // 2^-24 * sum |w v| (plus the f64 round-off above).
                let got = out[s * ELECTRODES_PER_SET + e.index()];
                let tol32 = magnitude * 2f64.powi(-24) + tol64;
                assert!(
                    (got - direct).abs() <= tol32,
                    "set {s} {e}: {got} vs {direct}"
                );
                assert!(direct.abs() > 1e3 * tol64, "test field must give a signal");
            }
        }
    }

    #[test]
    fn rows_sum_to_zero_so_uniform_vm_gives_no_signal() {
        let mesh = irregular_mesh();
        let w = lead_field_row(
            &mesh,
            Conductivity::NIEDERER_2011,
            [9.0, -4.0, 20.0],
            EcgScale::PAPER,
        )
        .expect("valid");
        let sum: f64 = w.iter().sum();
        let magnitude: f64 = w.iter().map(|x| x.abs()).sum();
        assert!(
            sum.abs() <= 64.0 * f64::EPSILON * magnitude,
            "row sum {sum} of {magnitude}"
        );
        assert!(magnitude > 0.0);
    }

    #[test]
    fn apply_samples_matches_apply_per_sample() {
        let mesh = irregular_mesh();
        let cond = Conductivity::NIEDERER_2011;
        let matrix = LeadFieldMatrix::build(
            &mesh,
            cond,
            vec![set_around([0.0, 2.5, 1.5], 25.0, 0.4)],
            EcgScale::default(),
        )
        .expect("builds");
        let n = mesh.len();
        let samples = 6; // one block of four and a remainder of two
        let frames: Vec<f32> = (0..samples * n)
            .map(|i| -85.0 + ((i * 31) % 97) as f32)
            .collect();
        let mut block = vec![0.0; samples * matrix.rows()];
        matrix
            .apply_samples(&frames, &mut block)
            .expect("lengths match");
        for s in 0..samples {
            let mut one = vec![0.0; matrix.rows()];
            matrix
                .apply(&frames[s * n..(s + 1) * n], &mut one)
                .expect("lengths match");
            for (r, v) in one.iter().enumerate() {
                let b = block[s * matrix.rows() + r];
                assert!(
                    (b - v).abs() <= 1e-12 * v.abs().max(1e-9),
                    "sample {s} row {r}"
                );
            }
        }
    }

    #[test]
    fn recomputing_one_set_changes_only_that_sets_rows() {
        let mesh = irregular_mesh();
        let cond = Conductivity::NIEDERER_2011;
        let scale = EcgScale::default();
        let sets: Vec<_> = (0..3)
            .map(|i| set_around([0.0, 2.5, 1.5], 20.0 + 5.0 * i as f64, i as f64))
            .collect();
        let mut matrix = LeadFieldMatrix::build(&mesh, cond, sets.clone(), scale).expect("builds");
        let before: Vec<Vec<f32>> = (0..3)
            .flat_map(|s| Electrode::ALL.map(|e| (s, e)))
            .map(|(s, e)| matrix.row(s, e).map(<[f32]>::to_vec).unwrap_or_default())
            .collect();
        let moved = sets[1].translated([10.0, -5.0, 3.0]);
        matrix
            .recompute_set(&mesh, cond, 1, moved)
            .expect("same mesh");
        let mut fresh_sets = sets.clone();
        fresh_sets[1] = moved;
        let fresh = LeadFieldMatrix::build(&mesh, cond, fresh_sets, scale).expect("builds");
        for s in 0..3 {
            for e in Electrode::ALL {
                let now = matrix.row(s, e).unwrap_or_default();
                if s == 1 {
                    assert_ne!(now, &before[s * ELECTRODES_PER_SET + e.index()][..]);
                    assert_eq!(
                        now,
                        fresh.row(s, e).unwrap_or_default(),
                        "set 1 {e} as rebuilt"
                    );
                } else {
                    assert_eq!(
                        now,
                        &before[s * ELECTRODES_PER_SET + e.index()][..],
                        "set {s} {e}"
                    );
                }
            }
        }
        assert_eq!(matrix.sets()[1], moved);

        // A different anatomy, a bad index or a bad electrode is refused and changes nothing.
        let mut other = mesh.clone();
        other.conductivity_multiplier[3] = 4.0;
        assert_eq!(
            matrix.recompute_set(&other, cond, 0, sets[0]),
            Err(EcgError::MeshMismatch)
        );
        let faster = Conductivity {
            fibre_s_per_m: 0.2,
            ..cond
        };
        assert_eq!(
            matrix.recompute_set(&mesh, faster, 0, sets[0]),
            Err(EcgError::MeshMismatch)
        );
        assert_eq!(
            matrix.recompute_set(&mesh, cond, 3, sets[0]),
            Err(EcgError::SetIndex { index: 3, sets: 3 })
        );
        let mut inside = sets[2];
        inside.positions_mm[Electrode::V3.index()] = mesh.centre_mm(10);
        assert!(matches!(
            matrix.recompute_set(&mesh, cond, 2, inside),
            Err(EcgError::ElectrodeTooClose {
                set: 2,
                electrode: Electrode::V3,
                cell: 10,
                ..
            })
        ));
        for e in Electrode::ALL {
            assert_eq!(
                matrix.row(2, e).unwrap_or_default(),
                &before[20 + e.index()][..]
            );
        }
    }

    #[test]
    fn build_kernels_agree_bit_for_bit_across_dispatch_and_grouping() {
        let mesh = irregular_mesh();
        assert!(mesh.len() > build::CHUNK, "covers a chunk boundary");
        let tissue = Tissue::new(&mesh, &Conductivity::NIEDERER_2011.into()).expect("valid");
        let electrodes = [[20.0, 3.0, 1.0], [-15.0, 30.0, 9.0], [0.0, 0.0, 40.0]];
        let n = mesh.len();
        let mut dispatched = vec![0.0; 3 * n];
        let mut plain = vec![0.0; 3 * n];
        tissue.rows(&electrodes, 0.4, &mut dispatched);
        build::rows_plain(&tissue, &electrodes, 0.4, &mut plain);
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&dispatched), bits(&plain));
        for (g, e) in electrodes.iter().enumerate() {
            let mut one = vec![0.0; n];
            tissue.rows(&[*e], 0.4, &mut one);
            assert_eq!(bits(&one), bits(&dispatched[g * n..(g + 1) * n]));
        }
    }

    #[test]
    fn matrix_and_product_do_not_depend_on_the_thread_count() {
        let mesh = irregular_mesh();
        let cond = Conductivity::NIEDERER_2011;
        let sets = vec![
            set_around([0.0, 2.5, 1.5], 30.0, 0.1),
            set_around([1.0; 3], 12.0, 1.0),
        ];
        let vm = vm_field(mesh.len());
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("pool");
            pool.install(|| {
                let m = LeadFieldMatrix::build(&mesh, cond, sets.clone(), EcgScale::default())
                    .expect("builds");
                let mut out = vec![0.0; m.rows()];
                m.apply(&vm, &mut out).expect("lengths match");
                (
                    m.weights().to_vec(),
                    out.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
                )
            })
        };
        assert_eq!(run(1), run(3));
    }

    #[test]
    fn bad_inputs_are_refused_with_typed_errors() {
        let mesh = irregular_mesh();
        let cond = Conductivity::NIEDERER_2011;
        let ok = set_around([0.0; 3], 30.0, 0.0);
        let scale = EcgScale::default();
        assert_eq!(
            LeadFieldMatrix::build(&mesh, cond, vec![], scale).map(|_| ()),
            Err(EcgError::NoElectrodeSets)
        );
        let mut nan = ok;
        nan.positions_mm[Electrode::LA.index()][1] = f64::NAN;
        assert!(matches!(
            LeadFieldMatrix::build(&mesh, cond, vec![ok, nan], scale),
            Err(EcgError::ElectrodeNotFinite {
                set: 1,
                electrode: Electrode::LA,
                ..
            })
        ));
        assert!(matches!(
            LeadFieldMatrix::build(
                &mesh,
                cond,
                vec![ok],
                EcgScale::Physical {
                    sigma_b_s_per_m: 0.0
                }
            ),
            Err(EcgError::InvalidScale { .. })
        ));
        let mut broken = mesh.clone();
        broken.fibre.pop();
        assert!(matches!(
            LeadFieldMatrix::build(&broken, cond, vec![ok], scale),
            Err(EcgError::Mesh(_))
        ));
        // Just outside the box of cell centres but nearer than a spacing to a boundary cell.
        let edge = (0..mesh.len())
            .max_by(|&a, &b| mesh.centre_mm(a)[0].total_cmp(&mesh.centre_mm(b)[0]))
            .unwrap_or_default();
        let mut grazing = ok;
        let x = mesh.centre_mm(edge);
        grazing.positions_mm[Electrode::V5.index()] = [x[0] + 0.6 * mesh.spacing_mm, x[1], x[2]];
        assert!(matches!(
            LeadFieldMatrix::build(&mesh, cond, vec![grazing], scale),
            Err(EcgError::ElectrodeTooClose {
                electrode: Electrode::V5,
                ..
            })
        ));
        grazing.positions_mm[Electrode::V5.index()] = [x[0] + 1.5 * mesh.spacing_mm, x[1], x[2]];
        assert!(LeadFieldMatrix::build(&mesh, cond, vec![grazing], scale).is_ok());
        let nan = Conductivity {
            sheet_s_per_m: f64::NAN,
            ..cond
        };
        assert!(matches!(
            LeadFieldMatrix::build(&mesh, nan, vec![ok], scale),
            Err(EcgError::InvalidConductivity { .. })
        ));
        let mut dangling = mesh.clone();
        dangling.neighbours[2][1] = mesh.len() as u32 + 5;
        assert!(matches!(
            LeadFieldMatrix::build(&dangling, cond, vec![ok], scale),
            Err(EcgError::Neighbour { cell: 2, .. })
        ));
        let mut flat = mesh.clone();
        flat.spacing_mm = 0.0;
        assert!(matches!(
            LeadFieldMatrix::build(&flat, cond, vec![ok], scale),
            Err(EcgError::Mesh(MeshError::Spacing(_)))
        ));
        let mut negative = mesh.clone();
        negative.conductivity_multiplier[4] = -1.0;
        assert!(matches!(
            LeadFieldMatrix::build(&negative, cond, vec![ok], scale),
            Err(EcgError::InvalidCellConductivity { cell: 4, .. })
        ));
        let matrix = LeadFieldMatrix::build(&mesh, cond, vec![ok], scale).expect("builds");
        let mut out = vec![0.0; 10];
        assert!(matches!(
            matrix.apply(&[0.0; 3], &mut out),
            Err(EcgError::Length { .. })
        ));
        let vm = vec![0.0; mesh.len()];
        assert!(matches!(
            matrix.apply(&vm, &mut out[..9]),
            Err(EcgError::Length { .. })
        ));
        assert!(matches!(
            matrix.twelve_leads(&out[..9]),
            Err(EcgError::Length { .. })
        ));
        assert!(matches!(
            pseudo_ecg_direct(&mesh, cond, [0.0; 3], &[0.0], scale),
            Err(EcgError::Length { .. })
        ));
        assert_eq!(matrix.memory_bytes(), 10 * mesh.len() * 4);
        assert!(format!("{matrix:?}").contains("rows: 10"));
    }
}
