//! The monodomain solver on a GPU: wgpu compute shaders (WGSL) on Vulkan, the same equations
//! as the CPU reference in `cardiotwin-solver`, checked against it by this crate's tests.
//!
//! State stays on the device for the whole run: cell models, diffusion, stimulus, activation
//! and repolarisation tracking and the lead-field product all run there, many steps per
//! submission; only requested Vm frames, maps and ECG samples come back.
//!
//! Precision, per variable (evidence in `tests/agreement.rs`):
//! - arithmetic is f32 (every GPU has it at full rate; naga's f64 transcendental functions
//!   are not trustworthy: `exp` of f64 is wrongly lowered);
//! - V and the concentrations (and CaMKII) are stored as two f32 words, hi + lo, and updated
//!   with an error-free sum: their per-step changes are 1e-7 of their value and vanish in a
//!   single f32, so Na_i and K_i would drift (measured with `GpuOptions::compensated` off);
//! - gates are single f32: Rush-Larsen moves them towards a bounded steady state, so rounding
//!   does not accumulate, and the tables hold `1 - exp(-dt / tau)` rather than the decay
//!   factor, whose distance from 1 is the whole rate.

mod device;
mod model;
mod simulation;

pub use device::{GpuDevice, adapter_summary, copy_bandwidth_gb_s};
pub use simulation::{GpuOptions, GpuSimulation};

use cardiotwin_solver::{
    BackendKind, CellModelKind, MonodomainConfig, Simulation, SolverError, Stimulus, TissueSolver,
    VoxelMesh,
};

/// A simulation on the chosen backend: the one place that knows both.
pub fn tissue_solver(
    backend: BackendKind,
    mesh: &VoxelMesh,
    model: CellModelKind,
    config: MonodomainConfig,
    stimuli: Vec<Stimulus>,
) -> Result<Box<dyn TissueSolver>, SolverError> {
    Ok(match backend {
        BackendKind::Cpu => Box::new(Simulation::new(mesh, model, config, stimuli)?),
        BackendKind::Gpu => Box::new(GpuSimulation::new(mesh, model, config, stimuli)?),
    })
}

/// Whether a test suite can run its GPU checks here: true with an adapter (named on stderr);
/// false, with the reason on stderr, where there is none, so that a machine without a GPU
/// skips them. Panics instead where `CARDIOTWIN_REQUIRE_GPU=1` (CI, which installs Mesa's
/// software driver): there a missing adapter is a broken setup, not a reason to skip.
pub fn have_gpu_for_tests() -> bool {
    match adapter_summary() {
        Ok(a) => {
            eprintln!("GPU adapter: {a}");
            true
        }
        Err(e) => {
            assert!(
                std::env::var("CARDIOTWIN_REQUIRE_GPU").as_deref() != Ok("1"),
                "CARDIOTWIN_REQUIRE_GPU=1 but {e}"
            );
            eprintln!("skipped: {e}");
            false
        }
    }
}
