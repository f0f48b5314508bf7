//! Where the monodomain time loop runs. The CPU [`Simulation`] is the reference; a GPU
//! backend (crate `cardiotwin-solver-gpu`) runs the same equations on a device and is tested
//! against it. Nodes and commands hold a `Box<dyn TissueSolver>` and never know which.

use serde::{Deserialize, Serialize};

use crate::conductivity::Conductivity;
use crate::error::SolverError;
use crate::ionic::CellCondition;
use crate::mesh::{CellType, VoxelMesh};
use crate::monodomain::{CellModelKind, MonodomainConfig, Simulation};
use crate::single_cell::{CellSpec, PrepaceCache};

/// The device a simulation runs on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
pub enum BackendKind {
    /// Rayon threads, f64 throughout: the reference.
    #[default]
    Cpu,
    /// Vulkan compute through wgpu.
    Gpu,
}

impl BackendKind {
    pub fn name(self) -> &'static str {
        match self {
            Self::Cpu => "cpu",
            Self::Gpu => "gpu",
        }
    }
}

impl std::str::FromStr for BackendKind {
    type Err = SolverError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "cpu" => Ok(Self::Cpu),
            "gpu" => Ok(Self::Gpu),
            other => Err(SolverError::UnknownBackend(other.to_owned())),
        }
    }
}

impl std::fmt::Display for BackendKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A running monodomain simulation on some device. Reads take `&mut self` because a device
/// backend copies the values back into host memory first.
pub trait TissueSolver: Send + std::fmt::Debug {
    fn backend(&self) -> BackendKind;
    /// What runs it, for logs and reports (e.g. `cpu: 2 threads`, `gpu: NVIDIA H100 (Vulkan)`).
    fn device(&self) -> String;
    fn model(&self) -> CellModelKind;
    fn config(&self) -> &MonodomainConfig;
    /// Cells of the mesh.
    fn len(&self) -> usize;
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    fn time_ms(&self) -> f64;
    /// Steps taken so far.
    fn steps(&self) -> u64;
    /// The distinct (cell type, condition) classes present in the tissue.
    fn cell_classes(&self) -> Vec<(CellType, CellCondition)>;
    /// Sets every cell of this class to state `y` (V first, mV); returns how many cells.
    fn set_cell_state(
        &mut self,
        cell_type: CellType,
        condition: CellCondition,
        y: &[f64],
    ) -> Result<usize, SolverError>;
    /// Steps until `time_ms() >= t_ms` (to within half a step).
    fn advance_to(&mut self, t_ms: f64) -> Result<(), SolverError>;
    /// Writes V (mV) of every cell into `out` (`len()` values).
    fn write_vm_mv(&mut self, out: &mut [f32]) -> Result<(), SolverError>;
    /// Latest activation time per cell (ms; NaN before the first).
    fn activation_times_ms(&mut self) -> Result<&[f32], SolverError>;
    /// Latest APD90 repolarisation time per cell (ms; NaN until then).
    fn repolarisation_times_ms(&mut self) -> Result<&[f32], SolverError>;
    /// New conductivities from the next step on, on the mesh the simulation was built on.
    fn set_conductivity(
        &mut self,
        mesh: &VoxelMesh,
        conductivity: Conductivity,
    ) -> Result<(), SolverError>;
    /// Block updates of the cell ODEs so far, when the run steps multi-rate (None: every
    /// cell every dt).
    fn step_counts(&self) -> Option<crate::multirate::StepCounts> {
        None
    }
    /// Estimated bytes of state read and written per cell and step, where the backend knows
    /// it (for bandwidth figures).
    fn traffic_bytes_per_cell_step(&self) -> Option<f64> {
        None
    }
    /// Puts a lead-field matrix (`rows` rows of `len()` weights, row-major) where the state
    /// is, so that [`TissueSolver::lead_field_potentials`] can form `W V` without V leaving
    /// the device. False: this backend has no such product, multiply a V frame on the host.
    fn upload_lead_field(&mut self, _weights: &[f32], _rows: usize) -> Result<bool, SolverError> {
        Ok(false)
    }
    /// `W V` at the current V for the uploaded lead field, one potential per row.
    fn lead_field_potentials(&mut self, _out: &mut [f64]) -> Result<(), SolverError> {
        Err(SolverError::Device(format!(
            "the {} backend has no lead-field product of its own",
            self.backend()
        )))
    }

    /// Sets every (cell type, condition) class of the tissue to its pre-paced steady state from
    /// `cache`, pacing missing entries (`beats` at `bcl_ms`, single-cell step `dt_ms`, IKs
    /// unscaled). Returns the number of cells set. Call before the first step.
    fn start_from_steady_state(
        &mut self,
        cache: &mut PrepaceCache,
        bcl_ms: f64,
        beats: u32,
        dt_ms: f64,
    ) -> Result<usize, SolverError> {
        let mut total = 0;
        for (cell_type, condition) in self.cell_classes() {
            let spec = CellSpec {
                model: self.model(),
                cell_type,
            };
            let state = cache
                .get_or_pace(spec, condition, bcl_ms, beats, dt_ms)?
                .state
                .clone();
            total += self.set_cell_state(cell_type, condition, &state)?;
        }
        Ok(total)
    }
}

impl TissueSolver for Simulation {
    fn backend(&self) -> BackendKind {
        BackendKind::Cpu
    }

    fn device(&self) -> String {
        format!("cpu: {} threads", self.threads())
    }

    fn model(&self) -> CellModelKind {
        Simulation::model(self)
    }

    fn config(&self) -> &MonodomainConfig {
        Simulation::config(self)
    }

    fn len(&self) -> usize {
        Simulation::len(self)
    }

    fn time_ms(&self) -> f64 {
        Simulation::time_ms(self)
    }

    fn steps(&self) -> u64 {
        Simulation::steps(self)
    }

    fn cell_classes(&self) -> Vec<(CellType, CellCondition)> {
        Simulation::cell_classes(self)
    }

    fn set_cell_state(
        &mut self,
        cell_type: CellType,
        condition: CellCondition,
        y: &[f64],
    ) -> Result<usize, SolverError> {
        Simulation::set_cell_state(self, cell_type, condition, y)
    }

    fn advance_to(&mut self, t_ms: f64) -> Result<(), SolverError> {
        Simulation::advance_to(self, t_ms)
    }

    fn write_vm_mv(&mut self, out: &mut [f32]) -> Result<(), SolverError> {
        Simulation::write_vm_mv(self, out);
        Ok(())
    }

    fn activation_times_ms(&mut self) -> Result<&[f32], SolverError> {
        Ok(Simulation::activation_times_ms(self))
    }

    fn repolarisation_times_ms(&mut self) -> Result<&[f32], SolverError> {
        Ok(Simulation::repolarisation_times_ms(self))
    }

    fn set_conductivity(
        &mut self,
        mesh: &VoxelMesh,
        conductivity: Conductivity,
    ) -> Result<(), SolverError> {
        Simulation::set_conductivity(self, mesh, conductivity)
    }

    fn step_counts(&self) -> Option<crate::multirate::StepCounts> {
        Simulation::step_counts(self)
    }
}
