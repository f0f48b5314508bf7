//! One error type for the solver's fallible entry points, so callers match on causes, not text.

use crate::mesh::MeshError;

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SolverError {
    #[error(transparent)]
    Mesh(#[from] MeshError),
    /// The explicit diffusion step would diverge: forward Euler needs `dt <= 2 / lambda_max`.
    #[error(
        "explicit diffusion with dt = {dt_ms} ms is unstable on this mesh: the limit is {max_stable_dt_ms:.6} ms \
         (use a smaller dt or the implicit scheme)"
    )]
    UnstableTimeStep { dt_ms: f64, max_stable_dt_ms: f64 },
    #[error("parameter `{name}` = {value} is out of range: {expected}")]
    Parameter {
        name: &'static str,
        value: f64,
        expected: &'static str,
    },
    #[error("stimulus {stimulus} names cell {cell} but the mesh has {cells} cells")]
    StimulusCell {
        stimulus: usize,
        cell: u32,
        cells: usize,
    },
    #[error(
        "conjugate gradient did not converge in {iterations} iterations (relative residual {residual:e})"
    )]
    NotConverged { iterations: usize, residual: f64 },
    #[error("membrane potential became non-finite at cell {cell}, t = {time_ms} ms")]
    NonFinite { cell: usize, time_ms: f64 },
    #[error("could not build a thread pool of {threads} threads: {reason}")]
    ThreadPool { threads: usize, reason: String },
    #[error("unknown cell model `{0}` (expected ms, tt06-endo|mid|epi, torord-endo|mid|epi)")]
    UnknownModel(String),
    #[error("unknown cell condition `{0}` (expected healthy, ischemia, border, infarct)")]
    UnknownCellCondition(String),
    #[error("state vector has {got} values, the model has {expected} states")]
    StateLength { got: usize, expected: usize },
    #[error("the cell did not produce an action potential on the last beat")]
    NoActionPotential,
    #[error("unknown backend `{0}` (expected cpu or gpu)")]
    UnknownBackend(String),
    #[error(
        "stepping {spec:?}: {reason} (expected fixed, multirate, multirate:<coarse ms> or multirate:coarse=<ms>:calm=<mV/ms>:wake=<mV>:still=<mV/ms>)"
    )]
    Stepping { spec: String, reason: String },
    /// A device backend could not start or run (no adapter, a limit, a lost device).
    #[error("GPU backend: {0}")]
    Device(String),
}
