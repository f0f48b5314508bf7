//! Stimulus protocols: a set of cells, a pulse and a train of beats.

use serde::{Deserialize, Serialize};

use crate::error::SolverError;
use crate::mesh::VoxelMesh;

/// A train of rectangular pulses applied to a set of cells.
///
/// `amplitude` is a depolarising rate of change of the membrane potential in mV/ms (equal to
/// a current of `-amplitude` uA/uF in the model authors' sign convention). A volume density
/// `I` in uA/cm^3 converts with [`Stimulus::amplitude_from_ua_per_cm3`]: Niederer's
/// 50 000 uA/cm^3 at chi = 140/mm, Cm = 1 uF/cm^2 is 35.714 mV/ms.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Stimulus {
    pub cells: Vec<u32>,
    pub start_ms: f64,
    pub duration_ms: f64,
    /// mV/ms, positive depolarises.
    pub amplitude: f64,
    /// Time between pulse onsets; ignored when `beats == 1`.
    pub period_ms: f64,
    pub beats: u32,
}

impl Stimulus {
    /// mV/ms of a stimulus given as a current per tissue volume (uA/cm^3).
    pub fn amplitude_from_ua_per_cm3(ua_per_cm3: f64, chi_per_mm: f64, cm_uf_per_cm2: f64) -> f64 {
        // uA/mm^3 over uF/mm^3 (chi Cm with 1 uF/cm^2 = 0.01 uF/mm^2).
        (ua_per_cm3 * 1e-3) / (chi_per_mm * cm_uf_per_cm2 * 0.01)
    }

    /// All cells whose centres lie in the closed box `[min_mm, max_mm]`.
    pub fn cells_in_box(mesh: &VoxelMesh, min_mm: [f64; 3], max_mm: [f64; 3]) -> Vec<u32> {
        // A small tolerance so centres exactly on the box face are in (e.g. 1.5 mm cube at
        // dx = 0.5 mm has centres at 0.25, 0.75, 1.25).
        let eps = 1e-9 * mesh.spacing_mm;
        (0..mesh.len())
            .filter(|&c| {
                let p = mesh.centre_mm(c);
                (0..3).all(|a| p[a] >= min_mm[a] - eps && p[a] <= max_mm[a] + eps)
            })
            .map(|c| c as u32)
            .collect()
    }

    /// Refuses a stimulus that is not finite or names a cell outside `0..cells`; `index` is
    /// its place in the simulation's list, for the message.
    pub fn validate(&self, index: usize, cells: usize) -> Result<(), SolverError> {
        let bad = |name, value, expected| {
            Err(SolverError::Parameter {
                name,
                value,
                expected,
            })
        };
        if !(self.duration_ms.is_finite() && self.duration_ms > 0.0) {
            return bad("stimulus.duration_ms", self.duration_ms, "finite and > 0");
        }
        if !self.start_ms.is_finite() {
            return bad("stimulus.start_ms", self.start_ms, "finite");
        }
        if !self.amplitude.is_finite() {
            return bad("stimulus.amplitude", self.amplitude, "finite");
        }
        if self.beats == 0 {
            return bad("stimulus.beats", 0.0, ">= 1");
        }
        if self.beats > 1 && !(self.period_ms.is_finite() && self.period_ms >= self.duration_ms) {
            return bad(
                "stimulus.period_ms",
                self.period_ms,
                ">= duration_ms when beats > 1",
            );
        }
        if let Some(&cell) = self.cells.iter().find(|&&c| c as usize >= cells) {
            return Err(SolverError::StimulusCell {
                stimulus: index,
                cell,
                cells,
            });
        }
        Ok(())
    }

    /// Mean amplitude (mV/ms) over the step `[t0, t0 + dt]`: the exact overlap with the pulses,
    /// so the delivered charge does not depend on how dt divides the pulse.
    pub fn mean_amplitude(&self, t0_ms: f64, dt_ms: f64) -> f64 {
        let t1 = t0_ms + dt_ms;
        let period = if self.beats > 1 {
            self.period_ms
        } else {
            f64::INFINITY
        };
        let rel = t0_ms - self.start_ms;
        let first = if period.is_finite() {
            (rel / period).floor().max(0.0) as u64
        } else {
            0
        };
        let mut overlap = 0.0;
        // At most two pulses can overlap one step (period >= duration).
        for k in first.saturating_sub(1)..first + 2 {
            if k >= u64::from(self.beats) {
                break;
            }
            let on = self.start_ms
                + if period.is_finite() {
                    k as f64 * period
                } else {
                    0.0
                };
            let off = on + self.duration_ms;
            overlap += (t1.min(off) - t0_ms.max(on)).max(0.0);
        }
        self.amplitude * overlap / dt_ms
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn charge_is_exact_whatever_the_step() {
        let s = Stimulus {
            cells: vec![0],
            start_ms: 1.0,
            duration_ms: 2.0,
            amplitude: 10.0,
            period_ms: 100.0,
            beats: 3,
        };
        for dt in [0.03, 0.05, 0.7] {
            let mut total = 0.0;
            let mut t = 0.0;
            while t < 400.0 {
                total += s.mean_amplitude(t, dt) * dt;
                t += dt;
            }
            assert!((total - 3.0 * 2.0 * 10.0).abs() < 1e-6, "dt {dt}: {total}");
        }
        assert!(
            (Stimulus::amplitude_from_ua_per_cm3(50_000.0, 140.0, 1.0) - 35.714_285).abs() < 1e-5
        );
    }
}
