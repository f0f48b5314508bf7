//! Forming the ECGs: twelve leads for every electrode set at once, from each Vm frame,
//! through one lead-field matrix per anatomy and electrode grid, in blocks.
//!
//! The ecg node runs an [`EcgStream`] over the Vm frames it receives; the solver node and a
//! sweep worker run the same stream inline, beside the solver.

use cardiotwin_ecg::{EcgScale, EcgSource, ElectrodeSet, LEADS, LeadFieldMatrix, TwelveLead};
use cardiotwin_msgs::{Anatomy, EcgBlock, ElectrodeSets, Header};
use cardiotwin_solver::{Conductivity, VoxelMesh};

use crate::PipelineError;
use crate::message::mesh_from_anatomy;
use crate::params::EcgParams;

fn sets_of(msg: &ElectrodeSets) -> Result<Vec<ElectrodeSet>, PipelineError> {
    msg.sets
        .iter()
        .map(|s| {
            if s.positions_mm.len() != 30 {
                return Err(PipelineError::Input {
                    what: format!("ElectrodeSets.sets[{}].positions_mm", s.id),
                    reason: format!("{} values, expected 30", s.positions_mm.len()),
                });
            }
            let mut p = [[0.0; 3]; 10];
            for (i, c) in s.positions_mm.chunks_exact(3).enumerate() {
                p[i] = [c[0], c[1], c[2]];
            }
            Ok(ElectrodeSet::new(p))
        })
        .collect()
}

/// Lead fields of one anatomy and electrode grid, and the twelve-lead samples buffered as
/// `[set][lead][sample]` until a block is full.
pub struct EcgStream {
    matrix: LeadFieldMatrix,
    set_ids: Vec<u32>,
    /// Sets left out because an electrode lies in the tissue: (set id, name, why).
    excluded: Vec<(u32, String, String)>,
    scale_name: &'static str,
    scale_factor: f64,
    block_samples: usize,
    potentials: Vec<f64>,
    /// Frames not yet multiplied: the product runs over up to
    /// [`LeadFieldMatrix::BLOCK`] frames at once, reading the matrix once for all of them.
    pending_vm: Vec<f32>,
    pending_t_ms: Vec<f64>,
    samples: Vec<Vec<f32>>,
    t0_ms: f64,
    n: usize,
}

impl std::fmt::Debug for EcgStream {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EcgStream")
            .field("sets", &self.set_ids.len())
            .field("n", &self.n)
            .finish()
    }
}

/// The ECG scale the `scale` and `sigma_b_s_per_m` parameters name.
pub fn ecg_scale(params: &EcgParams) -> Result<EcgScale, PipelineError> {
    match params.scale.as_str() {
        "physical" => Ok(EcgScale::Physical {
            sigma_b_s_per_m: params.sigma_b_s_per_m,
        }),
        "paper" => Ok(EcgScale::PAPER),
        "clinical" => Ok(EcgScale::CLINICAL),
        o => Err(PipelineError::Input {
            what: "parameter scale".into(),
            reason: format!("{o:?}: expected physical, clinical or paper"),
        }),
    }
}

/// The pseudo-ECG source the `source` and `source_sigma_s_per_m` parameters name.
pub fn ecg_source(params: &EcgParams) -> Result<EcgSource, PipelineError> {
    match params.source.as_str() {
        "isotropic" => Ok(EcgSource::Isotropic {
            sigma_s_per_m: params.source_sigma_s_per_m,
        }),
        "tensor" => Ok(EcgSource::Tensor(Conductivity::NIEDERER_2011)),
        o => Err(PipelineError::Input {
            what: "parameter source".into(),
            reason: format!("{o:?}: expected isotropic or tensor"),
        }),
    }
}

impl EcgStream {
    /// Builds the lead fields (the expensive part: once per anatomy and grid).
    pub fn new(
        mesh: &VoxelMesh,
        sets: &ElectrodeSets,
        params: &EcgParams,
    ) -> Result<Self, PipelineError> {
        let scale = ecg_scale(params)?;
        let source = ecg_source(params)?;
        let (scale_name, scale_factor) = match scale {
            EcgScale::Physical { sigma_b_s_per_m } => ("physical", sigma_b_s_per_m),
            EcgScale::Empirical { factor } => ("paper-0.0392", factor),
            EcgScale::Clinical { factor } => ("clinical", factor),
        };
        let started = std::time::Instant::now();
        let all = sets_of(sets)?;
        // A placement that puts an electrode in the tissue (a large translation of a heart
        // that sits close to the chest) has no valid pseudo-ECG: leave it out and say so,
        // rather than lose the run's other placements.
        let checks = cardiotwin_ecg::check_sets(mesh, source, &all)
            .map_err(|e| PipelineError::Compute(e.to_string()))?;
        let mut kept = Vec::new();
        let mut set_ids = Vec::new();
        let mut excluded = Vec::new();
        for ((set, msg), check) in all.into_iter().zip(&sets.sets).zip(checks) {
            match check {
                Ok(()) => {
                    kept.push(set);
                    set_ids.push(msg.id);
                }
                Err(e) => {
                    tracing::warn!("electrode set {} ({}) left out: {e}", msg.id, msg.name);
                    excluded.push((msg.id, msg.name.clone(), e.to_string()));
                }
            }
        }
        if kept.is_empty() {
            return Err(PipelineError::Input {
                what: "ElectrodeSets".into(),
                reason: format!(
                    "every electrode set has an electrode in or on the tissue: {}",
                    excluded.first().map_or("", |e| e.2.as_str())
                ),
            });
        }
        let matrix = LeadFieldMatrix::build(mesh, source, kept, scale)
            .map_err(|e| PipelineError::Compute(e.to_string()))?;
        tracing::info!(
            sets = set_ids.len(),
            cells = mesh.len(),
            mib = matrix.memory_bytes() / (1 << 20),
            "lead fields built in {:.2} s",
            started.elapsed().as_secs_f64()
        );
        let n_sets = set_ids.len();
        Ok(Self {
            potentials: vec![0.0; matrix.rows() * LeadFieldMatrix::BLOCK],
            pending_vm: Vec::with_capacity(matrix.cells() * LeadFieldMatrix::BLOCK),
            pending_t_ms: Vec::with_capacity(LeadFieldMatrix::BLOCK),
            matrix,
            set_ids,
            excluded,
            scale_name,
            scale_factor,
            block_samples: usize::try_from(params.block_samples).unwrap_or(100),
            samples: vec![Vec::new(); n_sets * 12],
            t0_ms: 0.0,
            n: 0,
        })
    }

    /// The stream over a received Anatomy's mesh.
    pub fn from_anatomy(
        anatomy: &Anatomy,
        sets: &ElectrodeSets,
        params: &EcgParams,
    ) -> Result<Self, PipelineError> {
        Self::new(&mesh_from_anatomy(anatomy)?, sets, params)
    }

    pub fn sets(&self) -> usize {
        self.set_ids.len()
    }

    /// Sets left out because an electrode lies in the tissue: (set id, name, why).
    pub fn excluded(&self) -> &[(u32, String, String)] {
        &self.excluded
    }

    /// The lead fields, for a backend that forms `W V` where the state is.
    pub fn matrix(&self) -> &LeadFieldMatrix {
        &self.matrix
    }

    /// Adds one Vm frame (one sample of every lead of every set); returns a block when one
    /// is full or the frame is the run's last. Frames wait (at most
    /// [`LeadFieldMatrix::BLOCK`] - 1 of them, never past a block's end) so that one pass over
    /// the matrix serves several frames.
    pub fn push(
        &mut self,
        t_ms: f64,
        vm_mv: &[f32],
        last: bool,
    ) -> Result<Option<EcgBlock>, PipelineError> {
        let cells = self.matrix.cells();
        if vm_mv.len() != cells {
            return Err(PipelineError::Input {
                what: "VmFrame".into(),
                reason: format!("{} values for a mesh of {cells} cells", vm_mv.len()),
            });
        }
        self.pending_vm.extend_from_slice(vm_mv);
        self.pending_t_ms.push(t_ms);
        let pending = self.pending_t_ms.len();
        if pending < LeadFieldMatrix::BLOCK && self.n + pending < self.block_samples && !last {
            return Ok(None);
        }
        let rows = self.matrix.rows();
        let mut potentials = std::mem::take(&mut self.potentials);
        potentials.resize(pending * rows, 0.0);
        self.matrix
            .apply_samples(&self.pending_vm, &mut potentials)
            .map_err(|e| PipelineError::Compute(e.to_string()))?;
        let mut times = [0.0; LeadFieldMatrix::BLOCK];
        times[..pending].copy_from_slice(&self.pending_t_ms);
        self.pending_t_ms.clear();
        self.pending_vm.clear();
        let mut block = None;
        for (k, (&t, p)) in times.iter().zip(potentials.chunks(rows)).enumerate() {
            let leads = self
                .matrix
                .twelve_leads(p)
                .map_err(|e| PipelineError::Compute(e.to_string()))?;
            // Only the last frame can close a block: frames never wait past a block's end.
            if let Some(b) = self.push_leads(t, &leads, last && k + 1 == pending)? {
                block = Some(b);
            }
        }
        self.potentials = potentials;
        Ok(block)
    }

    /// As [`EcgStream::push`] for electrode potentials already formed (`W V`, one per row of
    /// [`EcgStream::matrix`]), e.g. by the solver's device.
    pub fn push_potentials(
        &mut self,
        t_ms: f64,
        potentials: &[f64],
        last: bool,
    ) -> Result<Option<EcgBlock>, PipelineError> {
        let leads = self
            .matrix
            .twelve_leads(potentials)
            .map_err(|e| PipelineError::Compute(e.to_string()))?;
        self.push_leads(t_ms, &leads, last)
    }

    /// Buffers one sample of every lead of every set; a block when one is full or last.
    fn push_leads(
        &mut self,
        t_ms: f64,
        leads: &[TwelveLead],
        last: bool,
    ) -> Result<Option<EcgBlock>, PipelineError> {
        if self.n == 0 {
            self.t0_ms = t_ms;
        }
        for (s, tl) in leads.iter().enumerate() {
            for (l, v) in tl.values().iter().enumerate() {
                self.samples[s * 12 + l].push(*v as f32);
            }
        }
        self.n += 1;
        if self.n < self.block_samples && !last {
            return Ok(None);
        }
        let mut out = Vec::with_capacity(self.samples.len() * self.n);
        for row in &mut self.samples {
            out.append(row);
        }
        let n = std::mem::take(&mut self.n);
        Ok(Some(EcgBlock {
            header: Header {
                sim_time_ms: self.t0_ms,
                ..Header::default()
            },
            sample_rate_hz: 1000.0,
            t0_ms: self.t0_ms,
            n_samples: u32::try_from(n).unwrap_or(u32::MAX),
            unit: "mV".into(),
            scale: self.scale_name.into(),
            scale_factor: self.scale_factor,
            leads: LEADS.iter().map(|l| l.name().to_string()).collect(),
            electrode_set_ids: self.set_ids.clone(),
            final_block: last,
            samples: out,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 10 x 6 x 4 slab and two electrode sets well outside it.
    fn stream(block_samples: i64) -> EcgStream {
        let mesh = VoxelMesh::cuboid(1.0, [10, 6, 4]).expect("mesh");
        let set = |id: u32, dx: f64| cardiotwin_msgs::ElectrodeSet {
            id,
            name: format!("set{id}"),
            positions_mm: (0..10)
                .flat_map(|e| {
                    let a = f64::from(e) * 0.6;
                    [
                        5.0 + dx + 40.0 * a.cos(),
                        3.0 + 40.0 * a.sin(),
                        2.0 + 5.0 * a,
                    ]
                })
                .collect(),
            ..Default::default()
        };
        let sets = ElectrodeSets {
            sets: vec![set(0, 0.0), set(1, 7.0)],
            ..Default::default()
        };
        let params = EcgParams {
            block_samples,
            ..EcgParams::default()
        };
        EcgStream::new(&mesh, &sets, &params).expect("stream")
    }

    /// A front crossing the slab: sample `k`.
    fn frame(k: usize) -> Vec<f32> {
        (0..240)
            .map(|c| {
                if c % 10 <= k {
                    20.0
                } else {
                    -85.0 - c as f32 * 0.01
                }
            })
            .collect()
    }

    #[test]
    fn frames_wait_for_one_pass_over_the_matrix_and_give_the_per_frame_leads() {
        let frames = 10;
        let mut s = stream(4);
        let mut blocks = Vec::new();
        for k in 0..frames {
            if let Some(b) = s.push(k as f64, &frame(k), k + 1 == frames).expect("push") {
                blocks.push(b);
            }
        }
        // Blocks close at 4, 8 and the last frame, as without waiting.
        let lens: Vec<u32> = blocks.iter().map(|b| b.n_samples).collect();
        assert_eq!(lens, [4, 4, 2]);
        assert!(blocks[2].final_block && !blocks[1].final_block);
        assert_eq!(blocks[1].t0_ms, 4.0);
        // Each sample equals the product of its own frame alone.
        let reference = stream(1);
        let rows = reference.matrix.rows();
        for k in 0..frames {
            let mut p = vec![0.0; rows];
            reference.matrix.apply(&frame(k), &mut p).expect("apply");
            let leads = reference.matrix.twelve_leads(&p).expect("leads");
            let b = &blocks[k / 4];
            for (si, tl) in leads.iter().enumerate() {
                for (li, want) in tl.values().iter().enumerate() {
                    let got = b.lead(si, li).expect("lead")[k % 4];
                    assert!(
                        (f64::from(got) - want).abs() < 1e-6,
                        "sample {k} set {si} lead {li}"
                    );
                }
            }
        }
        // A frame of the wrong size is refused, named.
        let e = s.push(0.0, &[0.0; 3], false).expect_err("3 values");
        assert!(e.to_string().contains("VmFrame"), "{e}");
    }
}
