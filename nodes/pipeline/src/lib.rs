//! The stages of one simulation, as libraries over domain types with no bus: each node is a
//! thin adapter over one of these (it reads its parameters, subscribes, calls the stage,
//! publishes), and a sweep worker calls them all in one process without shipping a Vm field
//! or turning its mesh into a message and back.
//!
//! - [`heart`]: build a heart (parametric, cohort, real subject) with its zone;
//! - [`placement`]: the electrode sets around it;
//! - [`solve`]: the monodomain run, on the CPU or a GPU;
//! - [`ecg`]: the twelve-lead pseudo-ECGs of every electrode set;
//! - [`diagnose`]: delineation and the guideline's reading;
//! - [`job`]: one job end to end, its scenario and its result.

pub mod diagnose;
pub mod ecg;
mod error;
pub mod geometry;
pub mod heart;
pub mod job;
pub mod message;
pub mod params;
pub mod placement;
pub mod prepace;
pub mod solve;

pub use error::PipelineError;
pub use job::{Job, JobError, JobResult, Scenario, run_job};
pub use params::{DiagnosisParams, EcgParams, HeartParams, PlacementParams, SolverParams};
