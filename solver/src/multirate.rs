//! Multi-rate cell stepping: a cell ODE needs the global dt only around its upstroke. Blocks of
//! [`LANES`] cells that are quiet (at rest, on the plateau, repolarising) advance their ionic
//! model once every `K` global steps with one coarse step of `K dt`
//! ([`CellModel::step_block_coarse`]), while diffusion keeps the global step for every cell.
//! A quiet block wakes, catches up with fine steps and steps at dt again as soon as a stimulus
//! reaches one of its cells or diffusion has depolarised one of them by `wake_mv` since its
//! last update (a front arriving); it turns quiet again once every cell's |dV/dt| has stayed
//! below `calm_mv_per_ms` for `K` fine steps. Cells are grouped into blocks along a Morton
//! curve, so a block is a compact brick of tissue that a front crosses in a few ms. Where one
//! explicit diffusion step of `K dt` is stable, a quiet cell's diffusion row is also applied
//! once per coarse update, with `K dt`, and skipped in between: its V then changes only at its
//! updates, and its neighbours see that V meanwhile.
//!
//! This is the scheme of the local time-stepping methods for cardiac tissue (fine steps where
//! the state changes fast, coarse elsewhere; Qu & Garfinkel 1999, Whiteley 2006), with the
//! operator splitting kept: between two coarse updates a quiet cell's V changes by diffusion
//! only, and the coarse update integrates its ionic current over the whole interval.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::SolverError;
use crate::ionic::{CellModel, LANES};
use crate::mesh::VoxelMesh;

/// How the cell ODEs advance.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub enum Stepping {
    /// Every cell every dt: the reference.
    #[default]
    Fixed,
    /// Quiet blocks of cells take coarse steps (see the module documentation).
    MultiRate(MultiRate),
}

impl Stepping {
    pub fn name(&self) -> &'static str {
        match self {
            Self::Fixed => "fixed",
            Self::MultiRate(_) => "multirate",
        }
    }

    /// `fixed`, `multirate` (the defaults), `multirate:0.1` (the coarse step, ms) or
    /// `multirate:coarse=0.2:calm=1.0:wake=1.0:still=0.05`, any of the keys, in any order.
    pub fn parse(spec: &str) -> Result<Self, SolverError> {
        let bad = |reason: String| SolverError::Stepping {
            spec: spec.to_string(),
            reason,
        };
        let mut parts = spec.split(':');
        match parts.next() {
            Some("fixed") if spec == "fixed" => Ok(Self::Fixed),
            Some("multirate") => {
                let mut m = MultiRate::default();
                for part in parts {
                    let (key, value) = part.split_once('=').unwrap_or(("coarse", part));
                    let value: f64 = value
                        .parse()
                        .map_err(|_| bad(format!("{part:?} is not a number")))?;
                    match key {
                        "coarse" => m.coarse_dt_ms = value,
                        "calm" => m.calm_mv_per_ms = value,
                        "wake" => m.wake_mv = value,
                        "still" => m.still_mv_per_ms = value,
                        other => return Err(bad(format!("unknown key {other:?}"))),
                    }
                }
                m.validate().map_err(|e| bad(e.to_string()))?;
                Ok(Self::MultiRate(m))
            }
            _ => Err(bad("unknown mode".into())),
        }
    }
}

/// The multi-rate scheme's tolerances.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MultiRate {
    /// The coarse step, ms: rounded down to a whole number of dt and capped by the model's
    /// [`CellModel::max_coarse_dt_ms`].
    pub coarse_dt_ms: f64,
    /// A quiet cell depolarised this much by diffusion since its last update wakes its block.
    pub wake_mv: f64,
    /// A block turns quiet once every cell's |dV/dt| stays below this for a coarse interval.
    pub calm_mv_per_ms: f64,
    /// A quiet block whose every cell changed more slowly than this over its last interval
    /// (rest before the front, diastole after repolarisation) takes intervals twice as long,
    /// where the model and the diffusion operator allow them.
    #[serde(default = "default_still")]
    pub still_mv_per_ms: f64,
}

fn default_still() -> f64 {
    0.05
}

impl Default for MultiRate {
    /// 0.2 ms coarse steps: ToR-ORd's APD90 within about 1 ms of the fixed 0.02 ms step
    /// (`coarse_step_follows_the_fine_step`); a front wakes a block after its first 1 mV.
    fn default() -> Self {
        Self {
            coarse_dt_ms: 0.2,
            wake_mv: 1.0,
            calm_mv_per_ms: 0.5,
            still_mv_per_ms: default_still(),
        }
    }
}

impl MultiRate {
    pub fn validate(&self) -> Result<(), SolverError> {
        for (name, value) in [
            ("stepping.coarse_dt_ms", self.coarse_dt_ms),
            ("stepping.wake_mv", self.wake_mv),
            ("stepping.calm_mv_per_ms", self.calm_mv_per_ms),
            ("stepping.still_mv_per_ms", self.still_mv_per_ms),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(SolverError::Parameter {
                    name,
                    value,
                    expected: "finite and > 0",
                });
            }
        }
        Ok(())
    }

    /// Global steps per coarse step for a model and dt (1: the scheme cannot take larger steps).
    pub fn coarse_steps(&self, max_coarse_dt_ms: f64, dt_ms: f64) -> u32 {
        let coarse = self.coarse_dt_ms.min(max_coarse_dt_ms);
        // A hair of tolerance so that 0.2 / 0.02 counts as 10; at most MAX_COARSE_STEPS.
        ((coarse / dt_ms) * (1.0 + 1e-9))
            .floor()
            .clamp(1.0, f64::from(MAX_COARSE_STEPS)) as u32
    }
}

/// Most global steps in one coarse step: diffusion row steps are bytes, up to twice this.
pub const MAX_COARSE_STEPS: u32 = 127;

/// Where each mesh cell sits in the multi-rate layout: cells sorted along a Morton (Z-order)
/// curve of their grid indices.
#[derive(Debug, Clone)]
pub struct CellOrder {
    /// Position -> mesh cell.
    pub order: Vec<u32>,
    /// Mesh cell -> position.
    pub position: Vec<u32>,
}

/// The grid index's bits interleaved (21 bits per axis).
fn morton_key(ijk: [u32; 3]) -> u64 {
    let spread = |x: u32| -> u64 {
        let mut x = u64::from(x) & 0x1f_ffff;
        x = (x | (x << 32)) & 0x1f_0000_0000_ffff;
        x = (x | (x << 16)) & 0x1f_0000_ff00_00ff;
        x = (x | (x << 8)) & 0x100f_00f0_0f00_f00f;
        x = (x | (x << 4)) & 0x10c3_0c30_c30c_30c3;
        x = (x | (x << 2)) & 0x1249_2492_4924_9249;
        x
    };
    spread(ijk[0]) | (spread(ijk[1]) << 1) | (spread(ijk[2]) << 2)
}

impl CellOrder {
    pub fn morton(mesh: &VoxelMesh) -> Self {
        let mut order: Vec<u32> = (0..mesh.len() as u32).collect();
        order.sort_by_key(|&c| morton_key(mesh.ijk[c as usize]));
        let mut position = vec![0u32; order.len()];
        for (p, &c) in order.iter().enumerate() {
            position[c as usize] = p as u32;
        }
        Self { order, position }
    }

    pub fn len(&self) -> usize {
        self.order.len()
    }

    pub fn is_empty(&self) -> bool {
        self.order.is_empty()
    }

    /// `out[p] = mesh_values[order[p]]`.
    pub fn gather<T: Copy + Send + Sync>(&self, mesh_values: &[T], out: &mut [T]) {
        out.par_chunks_mut(CHUNK)
            .zip(self.order.par_chunks(CHUNK))
            .for_each(|(o, ord)| {
                for (x, &c) in o.iter_mut().zip(ord) {
                    *x = mesh_values[c as usize];
                }
            });
    }

    /// `mesh_values[c] = values[position[c]]`.
    pub fn scatter<T: Copy + Send + Sync>(&self, values: &[T], mesh_values: &mut [T]) {
        mesh_values
            .par_chunks_mut(CHUNK)
            .zip(self.position.par_chunks(CHUNK))
            .for_each(|(o, pos)| {
                for (x, &p) in o.iter_mut().zip(pos) {
                    *x = values[p as usize];
                }
            });
    }
}

const CHUNK: usize = 4096;

/// One block's stepping state.
#[derive(Debug, Clone, Copy, Default)]
struct BlockRate {
    quiet: bool,
    /// Quiet: global steps per update (the coarse steps, or twice that when still).
    interval: u32,
    /// Quiet: global steps whose ODE (and coarse diffusion) is not yet applied. Fine:
    /// consecutive calm steps.
    count: u32,
    fine_updates: u64,
    coarse_updates: u64,
    still_updates: u64,
}

/// Block updates of a multi-rate run so far.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub struct StepCounts {
    /// Block-steps at dt (including catch-up steps after a wake).
    pub fine: u64,
    /// Coarse block-steps (each covering `coarse_steps` global steps).
    pub coarse: u64,
    /// Block-steps of still blocks (each covering twice `coarse_steps`).
    #[serde(default)]
    pub still: u64,
    pub coarse_steps: u32,
    pub blocks: u64,
}

impl StepCounts {
    /// Fraction of the fixed-step reference's block updates this run made.
    pub fn work_fraction(&self, global_steps: u64) -> f64 {
        let reference = (self.blocks * global_steps).max(1) as f64;
        (self.fine + self.coarse + self.still) as f64 / reference
    }
}

/// A tissue's multi-rate state: its layout, its coarse-step table and each block's rate.
#[derive(Debug, Clone)]
pub(crate) struct MultiRateTissue<T> {
    pub(crate) cells: CellOrder,
    pub(crate) scheme: MultiRate,
    pub(crate) coarse_steps: u32,
    pub(crate) coarse_table: T,
    /// Twice the coarse step, for still blocks (None where the model or the diffusion
    /// operator do not allow it).
    pub(crate) still_table: Option<T>,
    /// V and stimulus of the step in layout order.
    v: Vec<f64>,
    stim: Vec<f64>,
    /// V after each cell's last ODE update.
    v_ref: Vec<f64>,
    blocks: Vec<BlockRate>,
    /// Whether quiet cells also take their diffusion in coarse steps (set by the simulation
    /// where one explicit step of the coarse dt is stable).
    pub(crate) coarse_diffusion: bool,
    /// Whether a still block's diffusion may take twice the coarse step too (or diffusion
    /// steps every dt anyway).
    pub(crate) still_diffusion: bool,
    /// Per cell, the steps of dt its diffusion row takes this step: 0 (a quiet cell between
    /// its updates), 1, or the steps since its last update (a quiet cell's update, or its
    /// wake). In layout order, and in mesh order for the operator.
    row_steps_layout: Vec<u8>,
    pub(crate) row_steps: Vec<u8>,
}

/// What the block loop needs from the tissue, in layout order.
pub(crate) struct BlockInputs<'a, M: CellModel> {
    pub model: &'a M,
    pub table: &'a M::Table,
    pub params: &'a [M::Params],
    pub param_index: &'a [u8],
    pub iks: &'a [f32],
    pub states: &'a mut [f64],
    pub block_len: usize,
}

impl<T: Send + Sync> MultiRateTissue<T> {
    pub(crate) fn new(
        cells: CellOrder,
        scheme: MultiRate,
        coarse_steps: u32,
        coarse_table: T,
        still_table: Option<T>,
    ) -> Self {
        let n = cells.len();
        Self {
            blocks: vec![BlockRate::default(); n.div_ceil(LANES)],
            v: vec![0.0; n],
            stim: vec![0.0; n],
            v_ref: vec![f64::NAN; n],
            coarse_diffusion: false,
            still_diffusion: true,
            row_steps_layout: vec![1; n],
            row_steps: vec![1; n],
            cells,
            scheme,
            coarse_steps,
            coarse_table,
            still_table,
        }
    }

    pub(crate) fn counts(&self) -> StepCounts {
        StepCounts {
            fine: self.blocks.iter().map(|b| b.fine_updates).sum(),
            coarse: self.blocks.iter().map(|b| b.coarse_updates).sum(),
            still: self.blocks.iter().map(|b| b.still_updates).sum(),
            coarse_steps: self.coarse_steps,
            blocks: self.blocks.len() as u64,
        }
    }

    /// Every block back to fine steps (after a state change from outside, e.g. a pre-paced
    /// steady state): the next steps re-establish which are quiet.
    pub(crate) fn reset(&mut self) {
        for b in &mut self.blocks {
            b.quiet = false;
            b.count = 0;
        }
        self.v_ref.fill(f64::NAN);
    }

    /// Global step `step_index` of every cell's ODE, `v` and `stim` in mesh order (`None`: no
    /// stimulus anywhere this step).
    pub(crate) fn step<M: CellModel<Table = T>>(
        &mut self,
        t: BlockInputs<'_, M>,
        v: &mut [f64],
        stim: Option<&[f64]>,
        dt_ms: f64,
        step_index: u64,
    ) {
        self.cells.gather(v, &mut self.v);
        if let Some(stim) = stim {
            self.cells.gather(stim, &mut self.stim);
        }
        let k = self.coarse_steps;
        let scheme = self.scheme;
        let coarse_diffusion = self.coarse_diffusion;
        let still_table = self.still_table.as_ref().filter(|_| self.still_diffusion);
        let on_still_boundary = (step_index + 1).is_multiple_of(2 * u64::from(k));
        // Diffusion steps of a row: the steps since the cell's last update when quiet cells
        // take coarse diffusion steps, else every step.
        let row = |steps_due: u32| -> u8 { if coarse_diffusion { steps_due as u8 } else { 1 } };
        // Quiet blocks update together, on the last step of every K: between updates every
        // quiet cell sees its quiet neighbours' V of the same instant.
        let boundary = (step_index + 1).is_multiple_of(u64::from(k));
        let coarse_table = &self.coarse_table;
        let zeros = [0.0; LANES];
        let stimulus = stim.is_some();
        let BlockInputs {
            model,
            table,
            params,
            param_index,
            iks,
            states,
            block_len,
        } = t;
        states
            .par_chunks_mut(block_len)
            .zip(self.v.par_chunks_mut(LANES))
            .zip(self.stim.par_chunks(LANES))
            .zip(self.v_ref.par_chunks_mut(LANES))
            .zip(self.blocks.par_iter_mut())
            .zip(
                param_index
                    .par_chunks(LANES)
                    .zip(iks.par_chunks(LANES))
                    .zip(self.row_steps_layout.par_chunks_mut(LANES)),
            )
            .for_each(|(((((block, vb), sb), rb), rate), ((pb, ib), steps))| {
                let n = vb.len();
                let sb = if stimulus { sb } else { &zeros[..n] };
                let stimulated = stimulus && sb.iter().any(|&s| s != 0.0);
                let mut fine_updates = 0u64;
                let mut fine = |vb: &mut [f64], sb: &[f64], block: &mut [f64]| {
                    model.step_block(table, params, pb, ib, vb, sb, block, dt_ms);
                    fine_updates += 1;
                };
                if rate.quiet {
                    let pending = rate.count + 1;
                    let woke = stimulated
                        || vb
                            .iter()
                            .zip(rb.iter())
                            .any(|(v, r)| v - r > scheme.wake_mv);
                    if woke {
                        for _ in 1..pending {
                            fine(vb, &zeros[..n], block);
                        }
                        fine(vb, sb, block);
                        rate.quiet = false;
                        rate.count = 0;
                        rb.copy_from_slice(vb);
                        // The diffusion of the steps it skipped, with this one's.
                        steps.fill(row(pending));
                    } else if pending == rate.interval {
                        let table = match still_table {
                            Some(t) if rate.interval == 2 * k => t,
                            _ => coarse_table,
                        };
                        let span_ms = dt_ms * f64::from(pending);
                        let before_max = vb
                            .iter()
                            .zip(rb.iter())
                            .fold(0.0f64, |m, (v, r)| m.max((v - r).abs()));
                        model.step_block_coarse(
                            table,
                            params,
                            pb,
                            ib,
                            vb,
                            &zeros[..n],
                            block,
                            span_ms,
                        );
                        if pending == k {
                            rate.coarse_updates += 1;
                        } else {
                            rate.still_updates += 1;
                        }
                        rate.count = 0;
                        steps.fill(row(pending));
                        // Still: every cell moved less than the tolerance over the interval
                        // (diffusion since the last update, and this update's own change).
                        let change = vb
                            .iter()
                            .zip(rb.iter())
                            .fold(before_max, |m, (v, r)| m.max((v - r).abs()));
                        let still = still_table.is_some()
                            && on_still_boundary
                            && change < scheme.still_mv_per_ms * span_ms;
                        rate.interval = if still { 2 * k } else { k };
                        rb.copy_from_slice(vb);
                    } else {
                        rate.count = pending;
                        steps.fill(row(0));
                    }
                } else {
                    fine(vb, sb, block);
                    steps.fill(1);
                    let limit = scheme.calm_mv_per_ms * dt_ms;
                    // NaN references (the first step) are not calm.
                    let calm = !stimulated
                        && vb
                            .iter()
                            .zip(rb.iter())
                            .all(|(v, r)| (v - r).abs() <= limit);
                    rate.count = if calm { rate.count + 1 } else { 0 };
                    rb.copy_from_slice(vb);
                    if rate.count >= k && boundary {
                        rate.quiet = true;
                        rate.interval = k;
                        rate.count = 0;
                    }
                }
                rate.fine_updates += fine_updates;
            });
        self.cells.scatter(&self.v, v);
        if coarse_diffusion {
            self.cells
                .scatter(&self.row_steps_layout, &mut self.row_steps);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn morton_order_is_a_permutation_and_keeps_blocks_compact() {
        let mesh = VoxelMesh::cuboid(1.0, [40, 20, 10]).expect("mesh");
        let cells = CellOrder::morton(&mesh);
        let mut seen = vec![false; mesh.len()];
        for (p, &c) in cells.order.iter().enumerate() {
            assert!(!seen[c as usize]);
            seen[c as usize] = true;
            assert_eq!(cells.position[c as usize] as usize, p);
        }
        // A block of 32 is a 4 x 4 x 2 brick along a Morton curve; in raster order it is a
        // row 32 voxels long.
        for block in cells.order.chunks(LANES) {
            let extent = |a: usize| {
                let v: Vec<u32> = block.iter().map(|&c| mesh.ijk[c as usize][a]).collect();
                v.iter().max().unwrap_or(&0) - v.iter().min().unwrap_or(&0)
            };
            assert!(extent(0) < 4 && extent(1) < 4 && extent(2) < 2, "{block:?}");
        }
        let values: Vec<f64> = (0..mesh.len()).map(|c| c as f64).collect();
        let mut laid_out = vec![0.0; mesh.len()];
        cells.gather(&values, &mut laid_out);
        let mut back = vec![0.0; mesh.len()];
        cells.scatter(&laid_out, &mut back);
        assert_eq!(back, values);
    }

    #[test]
    fn stepping_specs_parse_and_bad_ones_are_named() {
        assert_eq!(Stepping::parse("fixed").ok(), Some(Stepping::Fixed));
        let Ok(Stepping::MultiRate(m)) = Stepping::parse("multirate:calm=1.5:0.1") else {
            panic!("multirate:calm=1.5:0.1 parses");
        };
        assert_eq!((m.coarse_dt_ms, m.calm_mv_per_ms), (0.1, 1.5));
        assert_eq!(m.wake_mv, MultiRate::default().wake_mv);
        for bad in [
            "fixed:0.1",
            "multirate:fast",
            "multirate:calm=-1",
            "multirate:tol=1",
            "rk4",
        ] {
            let e = Stepping::parse(bad).expect_err(bad).to_string();
            assert!(e.contains(bad), "{e}");
        }
    }

    #[test]
    fn coarse_steps_are_whole_steps_capped_by_the_model() {
        let m = MultiRate::default();
        assert_eq!(m.coarse_steps(0.5, 0.02), 10);
        assert_eq!(m.coarse_steps(0.5, 0.03), 6);
        assert_eq!(m.coarse_steps(0.1, 0.02), 5);
        assert_eq!(m.coarse_steps(0.0, 0.02), 1, "no coarse integrator");
        assert_eq!(m.coarse_steps(0.5, 0.001), MAX_COARSE_STEPS);
        assert!(m.validate().is_ok());
        let bad = MultiRate {
            wake_mv: f64::NAN,
            ..m
        };
        let e = bad.validate().expect_err("NaN");
        assert!(e.to_string().contains("stepping.wake_mv"), "{e}");
    }
}
