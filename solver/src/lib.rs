//! The physics engine of cardiotwin: voxel hexahedral meshes, cell models, the monodomain time
//! loop. A library with no I/O and no transport: nodes and the CLI feed it and read it.
//!
//! Units throughout: mm, ms, mV; conductivities S/m (= mS/mm); chi 1/mm; Cm uF/cm^2; ionic
//! currents and stimuli uA/uF (= mV/ms). Entry points: [`Simulation`] (tissue),
//! [`run_single_cell`] and [`PrepaceCache`] (one cell, pre-pacing), [`run_niederer`] and
//! [`bench_ode`] (benchmarks). Cell models: Mitchell-Schaeffer, ten Tusscher 2006 and ToR-ORd
//! 2019 ([`ionic`]), validated against their authors' CellML by `tests/rhs_reference.rs`.

// Index loops mirror the stencil and the model equations (state s of lane l), which reads
// closer to the published formulas than zipped iterators.
#![allow(clippy::needless_range_loop)]

pub mod backend;
pub mod calibration;
pub mod conductivity;
pub mod diffusion;
pub mod error;
pub mod ionic;
pub mod mesh;
pub mod monodomain;
pub mod multirate;
pub mod niederer;
pub mod single_cell;
pub mod stimulus;

pub use backend::{BackendKind, TissueSolver};
pub use conductivity::Conductivity;
pub use diffusion::{DiffusionOperator, DiffusionScheme};
pub use error::SolverError;
pub use ionic::{CellCondition, CellModel};
pub use mesh::{CellType, MeshError, NO_NEIGHBOUR, VoxelMesh, Zone};
pub use monodomain::{
    CellModelKind, MonodomainConfig, OdeBenchReport, Simulation, TissueStage, bench_ode,
};
pub use multirate::{MultiRate, StepCounts, Stepping};
pub use niederer::{NiedererReport, run_niederer};
pub use single_cell::{CellReport, CellSpec, CellTrace, PrepaceCache, run_single_cell};
pub use stimulus::Stimulus;
