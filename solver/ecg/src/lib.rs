//! Pseudo-ECGs for cardiotwin: lead fields over the solver's voxel mesh and the twelve
//! standard leads (docs/science.md sections 3 and 4).
//!
//! The pseudo-ECG of an electrode at `x_e` in an infinite homogeneous torso of conductivity
//! `sigma_b` is
//!
//! ```text
//! phi(x_e, t) = 1/(4 pi sigma_b) * Integral sigma_i grad(Vm) . (x - x_e) / |x - x_e|^3 dV
//! ```
//!
//! It is linear in `Vm`, so once the anatomy and the electrode positions are fixed every
//! electrode is a weight vector over the mesh cells (its lead field) and the ECG of every
//! electrode of every electrode set is one matrix-vector product per sample,
//! `phi(t) = W Vm(t)`. That is why moving electrodes never reruns the solver: one Vm field
//! serves all 43 electrode sets of the study.
//!
//! Units: lengths in mm, `Vm` in mV, conductivities in S/m. The length units cancel in the
//! integral (mV/mm * mm^-2 * mm^3 = mV), and `sigma_i / sigma_b` is dimensionless, so
//! [`EcgScale::Physical`] gives millivolts directly. [`EcgScale::Empirical`] records the paper's
//! alternative (a fitted factor, Smith et al. SM1.7). Every output carries its scale.
//!
//! ```
//! use cardiotwin_ecg::{EcgScale, ElectrodeSet, LeadFieldMatrix, Lead};
//! use cardiotwin_solver::{Conductivity, VoxelMesh};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let mesh = VoxelMesh::cuboid(0.5, [8, 6, 4])?;
//! // Ten electrodes (RA, LA, LL, RL, V1..V6) 100 mm from the block, in mm.
//! let set = ElectrodeSet::new(std::array::from_fn(|i| {
//!     let a = i as f64 * 0.6;
//!     [100.0 * a.cos(), 100.0 * a.sin(), 20.0]
//! }));
//! let conductivity = Conductivity::NIEDERER_2011;
//! let matrix = LeadFieldMatrix::build(&mesh, &conductivity, vec![set], EcgScale::default())?;
//! // One Vm frame (mV, f32): activated in the first two columns of cells.
//! let vm: Vec<f32> = mesh.ijk.iter().map(|p| if p[0] < 2 { 20.0 } else { -85.0 }).collect();
//! let mut potentials = vec![0.0; matrix.rows()];
//! matrix.apply(&vm, &mut potentials)?;
//! let leads = matrix.twelve_leads(&potentials)?;
//! assert_eq!(leads[0].scale.unit(), "mV");
//! assert!((leads[0].get(Lead::II) - leads[0].i - leads[0].iii).abs() < 1e-12);
//! # Ok(())
//! # }
//! ```
//!
//! The modules:
//! - [`lead_field`]: the discretisation, [`LeadFieldMatrix`] (f32 weights, f64 accumulation,
//!   built in parallel, one electrode set recomputed on its own) and the direct-integral
//!   reference [`pseudo_ecg_direct`].
//! - [`leads`]: [`EcgScale`], [`Lead`] and [`TwelveLead`] (Einthoven, Goldberger, Wilson).
//! - [`electrodes`]: the ten electrodes and [`ElectrodeSet`].
//! - [`bench`](mod@bench): [`bench_lead_fields`]: build time, per-sample product time and
//!   bandwidth.

pub mod bench;
pub mod electrodes;
pub mod lead_field;
pub mod leads;

pub use bench::{LeadFieldBench, bench_lead_fields};
pub use electrodes::{ELECTRODES_PER_SET, Electrode, ElectrodeSet};
pub use lead_field::{
    EcgSource, LeadFieldMatrix, PointLeadFields, check_sets, lead_field_row, pseudo_ecg_direct,
};
pub use leads::{EcgScale, LEADS, Lead, TwelveLead};

use cardiotwin_solver::MeshError;

/// Everything that can go wrong building or applying lead fields. Each variant names the
/// offending input so a node can report it without a panic.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum EcgError {
    #[error("mesh is inconsistent: {0}")]
    Mesh(#[from] MeshError),
    #[error("no electrode sets given: a lead-field matrix needs at least one")]
    NoElectrodeSets,
    #[error("electrode {electrode} of set {set} has a non-finite coordinate {position_mm:?} mm")]
    ElectrodeNotFinite {
        set: usize,
        electrode: Electrode,
        position_mm: [f64; 3],
    },
    #[error(
        "electrode {electrode} of set {set} is {distance_mm} mm from the centre of cell {cell}, \
         closer than one voxel spacing ({min_distance_mm} mm): it lies in or on the tissue, \
         where the point quadrature of the pseudo-ECG integral is not valid"
    )]
    ElectrodeTooClose {
        set: usize,
        electrode: Electrode,
        cell: usize,
        distance_mm: f64,
        min_distance_mm: f64,
    },
    #[error("{what} must be finite and positive, got {value}")]
    InvalidScale { what: &'static str, value: f64 },
    #[error("{what} must be finite and non-negative, got {value}")]
    InvalidConductivity { what: &'static str, value: f64 },
    #[error("{what} of cell {cell} must be finite and non-negative, got {value}")]
    InvalidCellConductivity {
        what: &'static str,
        cell: usize,
        value: f64,
    },
    #[error("cell {cell} names neighbour {index}, but the mesh has {cells} cells")]
    Neighbour {
        cell: usize,
        index: u32,
        cells: usize,
    },
    #[error("{what} has {got} values, expected {expected}")]
    Length {
        what: &'static str,
        expected: usize,
        got: usize,
    },
    #[error("electrode set {index} does not exist: the matrix has {sets} sets")]
    SetIndex { index: usize, sets: usize },
    #[error(
        "the mesh or conductivity differs from the one the matrix was built for; \
         rebuild the whole matrix instead of recomputing one set"
    )]
    MeshMismatch,
    #[error("a {rows} x {cells} f32 matrix ({bytes} bytes) cannot be allocated")]
    Allocation {
        rows: usize,
        cells: usize,
        bytes: u128,
    },
    #[error("benchmark parameter {what} = {value} is invalid: {reason}")]
    Bench {
        what: &'static str,
        value: usize,
        reason: &'static str,
    },
    #[error("rayon thread pool could not be built: {0}")]
    ThreadPool(String),
}
