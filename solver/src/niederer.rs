//! The Niederer et al. 2011 N-version benchmark (Phil Trans R Soc A 369:4331) as specified in
//! docs/science.md: a 20 x 7 x 3 mm slab with fibres along x, ten Tusscher 2006 epicardial cells
//! from the model's initial state, a 1.5 mm corner-cube stimulus of 50 000 uA/cm^3 for 2 ms,
//! activation at the first 0 mV crossing, reported at the points P1..P9.

use std::collections::BTreeMap;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::backend::TissueSolver;
use crate::conductivity::Conductivity;
use crate::diffusion::DiffusionScheme;
use crate::error::SolverError;
use crate::mesh::{CellType, VoxelMesh};
use crate::monodomain::{CellModelKind, MonodomainConfig, Simulation, TissueStage};
use crate::stimulus::Stimulus;

pub const SLAB_MM: [f64; 3] = [20.0, 7.0, 3.0];
pub const STIMULUS_CUBE_MM: f64 = 1.5;
pub const STIMULUS_UA_PER_CM3: f64 = 50_000.0;
pub const STIMULUS_DURATION_MS: f64 = 2.0;

/// P1 is the stimulus corner, P8 the far corner, P9 the centre.
pub const POINTS_MM: [(&str, [f64; 3]); 9] = [
    ("P1", [0.0, 0.0, 0.0]),
    ("P2", [0.0, 7.0, 0.0]),
    ("P3", [20.0, 0.0, 0.0]),
    ("P4", [20.0, 7.0, 0.0]),
    ("P5", [0.0, 0.0, 3.0]),
    ("P6", [0.0, 7.0, 3.0]),
    ("P7", [20.0, 0.0, 3.0]),
    ("P8", [20.0, 7.0, 3.0]),
    ("P9", [10.0, 3.5, 1.5]),
];

/// What `cardiotwin bench niederer --json` prints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NiedererReport {
    /// Activation time (ms) at each point.
    pub points: BTreeMap<String, f64>,
    pub cells: usize,
    pub steps: u64,
    pub wall_s: f64,
    /// Cells times steps over wall time (whole run: ODE, diffusion, bookkeeping).
    pub cell_steps_per_s: f64,
    /// What ran it (`cpu: 2 threads`, `gpu: <adapter>`).
    pub device: String,
}

/// A box of `size_mm` voxels of `dx_mm` with cell centres at `(i + 1/2) dx`, so the box
/// covers `[0, size]` exactly.
pub fn slab_mesh(dx_mm: f64, size_mm: [f64; 3]) -> Result<VoxelMesh, SolverError> {
    let mut dims = [0u32; 3];
    for a in 0..3 {
        let n = size_mm[a] / dx_mm;
        if !(n.is_finite() && n >= 2.0 - 1e-9 && (n - n.round()).abs() < 1e-6) {
            return Err(SolverError::Parameter {
                name: "dx_mm",
                value: dx_mm,
                expected: "a divisor of every slab side, with at least 2 cells per side",
            });
        }
        dims[a] = n.round() as u32;
    }
    let mut mesh = VoxelMesh::cuboid(dx_mm, dims)?;
    mesh.origin_mm = [0.5 * dx_mm; 3];
    Ok(mesh)
}

/// The benchmark's mesh, configuration and stimulus, for any backend.
pub fn niederer_setup(
    dx_mm: f64,
    dt_ms: f64,
    threads: usize,
    scheme: DiffusionScheme,
) -> Result<(VoxelMesh, MonodomainConfig, Vec<Stimulus>), SolverError> {
    let mut mesh = slab_mesh(dx_mm, SLAB_MM)?;
    mesh.cell_type.fill(CellType::Epi);
    let config = MonodomainConfig {
        dt_ms,
        chi_per_mm: 140.0,
        cm_uf_per_cm2: 1.0,
        conductivity: Conductivity::NIEDERER_2011,
        diffusion: scheme,
        activation_threshold_mv: 0.0,
        stage: TissueStage::Healthy,
        threads,
        // The benchmark is the fixed-step reference.
        stepping: crate::multirate::Stepping::Fixed,
    };
    let stim = Stimulus {
        cells: Stimulus::cells_in_box(&mesh, [0.0; 3], [STIMULUS_CUBE_MM; 3]),
        start_ms: 0.0,
        duration_ms: STIMULUS_DURATION_MS,
        amplitude: Stimulus::amplitude_from_ua_per_cm3(STIMULUS_UA_PER_CM3, 140.0, 1.0),
        period_ms: 0.0,
        beats: 1,
    };
    Ok((mesh, config, vec![stim]))
}

/// The benchmark's cell model.
pub const NIEDERER_MODEL: CellModelKind = CellModelKind::TenTusscher2006;

/// The benchmark set up on the CPU and ready to run (tests use it for other measurements).
pub fn niederer_simulation(
    dx_mm: f64,
    dt_ms: f64,
    threads: usize,
    scheme: DiffusionScheme,
) -> Result<Simulation, SolverError> {
    let (mesh, config, stimuli) = niederer_setup(dx_mm, dt_ms, threads, scheme)?;
    Simulation::new(&mesh, NIEDERER_MODEL, config, stimuli)
}

/// Runs until every cell has activated (at most `max_ms`); returns false on timeout.
pub fn run_until_activated(sim: &mut dyn TissueSolver, max_ms: f64) -> Result<bool, SolverError> {
    while sim.time_ms() < max_ms {
        let next = sim.time_ms() + 1.0;
        sim.advance_to(next)?;
        if sim.activation_times_ms()?.iter().all(|t| t.is_finite()) {
            return Ok(true);
        }
    }
    Ok(false)
}

/// Trilinear interpolation of a per-cell field of a full box mesh at `p_mm`, extrapolating
/// linearly from the outermost two cell centres for points between them and the box faces
/// (P1..P8 lie on corners, half a cell beyond the nearest centre).
pub fn interpolate_box(mesh: &VoxelMesh, field: &[f32], p_mm: [f64; 3]) -> f64 {
    let mut base = [0usize; 3];
    let mut w = [0.0f64; 3];
    for a in 0..3 {
        let n = mesh.dims[a] as usize;
        let u = (p_mm[a] - mesh.origin_mm[a]) / mesh.spacing_mm;
        let i0 = (u.floor().max(0.0) as usize).min(n.saturating_sub(2));
        base[a] = i0;
        w[a] = u - i0 as f64;
    }
    let [nx, ny, _] = mesh.dims.map(|d| d as usize);
    let mut acc = 0.0;
    for corner in 0..8usize {
        let o = [corner & 1, (corner >> 1) & 1, (corner >> 2) & 1];
        let idx = (base[0] + o[0]) + nx * ((base[1] + o[1]) + ny * (base[2] + o[2]));
        let weight: f64 = (0..3)
            .map(|a| if o[a] == 1 { w[a] } else { 1.0 - w[a] })
            .product();
        acc += weight * f64::from(field[idx]);
    }
    acc
}

/// Runs the benchmark at one resolution on the CPU with `threads` worker threads (0: rayon's
/// default).
pub fn run_niederer(dx_mm: f64, dt_ms: f64, threads: usize) -> Result<NiedererReport, SolverError> {
    let mut sim = niederer_simulation(dx_mm, dt_ms, threads, DiffusionScheme::Auto)?;
    let mesh = slab_mesh(dx_mm, SLAB_MM)?;
    run_niederer_on(&mut sim, &mesh)
}

/// Runs the benchmark set up by [`niederer_setup`] on `mesh`, on whatever backend `sim` is.
pub fn run_niederer_on(
    sim: &mut dyn TissueSolver,
    mesh: &VoxelMesh,
) -> Result<NiedererReport, SolverError> {
    let start = Instant::now();
    // The slowest published codes at 0.5 mm activate P8 by ~150 ms.
    run_until_activated(sim, 500.0)?;
    let wall_s = start.elapsed().as_secs_f64();
    let act = sim.activation_times_ms()?;
    let points = POINTS_MM
        .iter()
        .map(|(name, p)| ((*name).to_owned(), interpolate_box(mesh, act, *p)))
        .collect();
    let steps = sim.steps();
    Ok(NiedererReport {
        points,
        cells: sim.len(),
        steps,
        wall_s,
        cell_steps_per_s: sim.len() as f64 * steps as f64 / wall_s.max(1e-12),
        device: sim.device(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::NO_NEIGHBOUR;

    /// A TT06-epi strip along x (fibre axis `fibre`), stimulated over its first `stim_mm`;
    /// returns (activation times, mesh).
    fn strip(
        dx: f64,
        size_mm: [f64; 3],
        fibre: [f32; 3],
        sheet: [f32; 3],
        dt: f64,
        t_end: f64,
    ) -> (Vec<f32>, VoxelMesh) {
        let mut mesh = slab_mesh(dx, size_mm).expect("mesh");
        mesh.cell_type.fill(CellType::Epi);
        mesh.fibre.fill(fibre);
        mesh.sheet.fill(sheet);
        let n = [
            sheet[1] * fibre[2] - sheet[2] * fibre[1],
            sheet[2] * fibre[0] - sheet[0] * fibre[2],
            sheet[0] * fibre[1] - sheet[1] * fibre[0],
        ];
        mesh.normal.fill([-n[0], -n[1], -n[2]]);
        let stim = Stimulus {
            cells: Stimulus::cells_in_box(&mesh, [0.0; 3], [1.0, 1e3, 1e3]),
            start_ms: 0.0,
            duration_ms: 2.0,
            amplitude: 35.714,
            period_ms: 0.0,
            beats: 1,
        };
        let config = MonodomainConfig {
            dt_ms: dt,
            ..MonodomainConfig::default()
        };
        let mut sim = Simulation::new(&mesh, CellModelKind::TenTusscher2006, config, vec![stim])
            .expect("sim");
        sim.advance_to(t_end).expect("run");
        (sim.activation_times_ms().to_vec(), mesh)
    }

    fn at(mesh: &VoxelMesh, act: &[f32], p: [f64; 3]) -> f64 {
        interpolate_box(mesh, act, p)
    }

    /// The benchmark at its coarsest resolution: every cell activates, P1 (inside the stimulus)
    /// first, the far corner P8 last, the centre P9 in between, and activation is monotone
    /// along each slab edge.
    #[test]
    fn niederer_coarse_activates_in_order() {
        let r = run_niederer(0.5, 0.05, 1).expect("runs");
        eprintln!("niederer dx 0.5 dt 0.05: {:?}", r.points);
        let p = |k: &str| r.points[k];
        assert!(p("P1") < STIMULUS_DURATION_MS);
        for k in ["P2", "P3", "P4", "P5", "P6", "P7", "P9"] {
            assert!(p("P1") < p(k) && p(k) < p("P8"), "{k} = {}", p(k));
        }
        assert!(p("P3") < p("P4") && p("P5") < p("P6"));
        assert_eq!(r.cells, 40 * 14 * 6);
        let sim = niederer_simulation(0.5, 0.05, 1, DiffusionScheme::Auto).expect("sim");
        let bytes = sim.bytes_per_cell();
        eprintln!("niederer tissue memory: {bytes:.0} bytes per cell (TT06, 7-point operator)");
        assert!(bytes < 400.0, "{bytes}");
    }

    /// Activation converges as dx shrinks, along fibres (dx 0.5, 0.25, 0.125 mm) and across
    /// them (0.25, 0.125, 0.0625 mm: at 0.5 mm the transverse front blocks, the known failure
    /// of coarse grids at Niederer's transverse conductivity): successive differences of the
    /// arrival time 5 mm from the stimulus shrink by more than 40% per halving.
    #[test]
    fn activation_converges_as_dx_shrinks() {
        let cases = [
            (
                "along",
                [1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [0.5, 0.25, 0.125],
            ),
            (
                "across",
                [0.0, 1.0, 0.0],
                [-1.0, 0.0, 0.0],
                [0.25, 0.125, 0.0625],
            ),
        ];
        for (label, fibre, sheet, dxs) in cases {
            let times: Vec<f64> = dxs
                .iter()
                .map(|&dx| {
                    let (act, mesh) =
                        strip(dx, [6.0, 2.0 * dx, 2.0 * dx], fibre, sheet, 0.025, 45.0);
                    at(&mesh, &act, [5.0, dx, dx])
                })
                .collect();
            eprintln!("{label} fibres: arrival at 5 mm for dx {dxs:?}: {times:?}");
            let d1 = (times[0] - times[1]).abs();
            let d2 = (times[1] - times[2]).abs();
            assert!(times.iter().all(|t| t.is_finite()));
            assert!(d2 < 0.6 * d1, "{label}: differences {d1} then {d2}");
        }
    }

    /// Conduction velocity along fibres over across fibres tends to sqrt(sigma_l / sigma_t)
    /// (= 2.75 for Niederer's values, exact for the continuum monodomain): the ratio at
    /// dx = 0.05 mm is within 5% and closer than at 0.1 mm (the transverse front, 3x
    /// shorter, is less resolved). Along-fibre velocity in 0.4 - 1.0 m/s.
    #[test]
    fn conduction_velocity_along_and_across_fibres() {
        let cv = |fibre, sheet, dx: f64| {
            let (act, mesh) = strip(dx, [3.0, 2.0 * dx, 2.0 * dx], fibre, sheet, 0.02, 25.0);
            let t1 = at(&mesh, &act, [1.0, dx, dx]);
            let t2 = at(&mesh, &act, [2.5, dx, dx]);
            1.5 / (t2 - t1)
        };
        let expected = (0.133_417_7f64 / 0.017_606_2).sqrt();
        let ratios: Vec<f64> = [0.1, 0.05]
            .iter()
            .map(|&dx| {
                let along = cv([1.0, 0.0, 0.0], [0.0, 1.0, 0.0], dx);
                let across = cv([0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], dx);
                eprintln!("dx {dx}: cv along {along:.3} m/s, across {across:.3} m/s, ratio {:.3} (continuum {expected:.3})", along / across);
                assert!((0.4..1.0).contains(&along), "along {along}");
                along / across
            })
            .collect();
        assert!(
            (ratios[1] - expected).abs() < 0.05 * expected,
            "ratio {}",
            ratios[1]
        );
        assert!((ratios[1] - expected).abs() < (ratios[0] - expected).abs());
    }

    /// A slab with oblique fibres, and the same slab turned 90 degrees about z (grid, fibres,
    /// sheets and stimulus), give the same activation map up to rounding (cross terms
    /// included: the fibres are at 30 degrees to the grid).
    #[test]
    fn rotated_fibre_slab_equals_unrotated_result_rotated() {
        let run = |mesh: &VoxelMesh, stim_cells: Vec<u32>| {
            let stim = Stimulus {
                cells: stim_cells,
                start_ms: 0.0,
                duration_ms: 2.0,
                amplitude: 35.714,
                period_ms: 0.0,
                beats: 1,
            };
            let config = MonodomainConfig {
                dt_ms: 0.05,
                ..MonodomainConfig::default()
            };
            let mut sim =
                Simulation::new(mesh, CellModelKind::MitchellSchaeffer, config, vec![stim])
                    .expect("sim");
            sim.advance_to(25.0).expect("run");
            sim.activation_times_ms().to_vec()
        };
        let (a, b, c) = (16u32, 10u32, 3u32);
        let angle = 30f32.to_radians();
        let (s, co) = angle.sin_cos();
        let mut orig = VoxelMesh::cuboid(0.25, [a, b, c]).expect("mesh");
        orig.fibre.fill([co, s, 0.0]);
        orig.sheet.fill([-s, co, 0.0]);
        let stim = Stimulus::cells_in_box(&orig, [0.0; 3], [0.5, 0.5, 1.0]);
        let act_o = run(&orig, stim.clone());
        // Rotation by +90 degrees about z: (x, y) -> (-y, x); cell (i, j, k) -> (b-1-j, i, k).
        let mut rot = VoxelMesh::cuboid(0.25, [b, a, c]).expect("mesh");
        rot.fibre.fill([-s, co, 0.0]);
        rot.sheet.fill([-co, -s, 0.0]);
        let image = |cell: usize| {
            let [i, j, k] = orig.ijk[cell];
            ((b - 1 - j) + b * (i + a * k)) as usize
        };
        let stim_rot = stim
            .iter()
            .map(|&cell| image(cell as usize) as u32)
            .collect();
        let act_r = run(&rot, stim_rot);
        let mut finite = 0;
        for cell in 0..orig.len() {
            let (x, y) = (act_o[cell], act_r[image(cell)]);
            assert!(
                (x.is_nan() && y.is_nan()) || (x - y).abs() < 1e-3,
                "cell {cell}: {x} vs {y}"
            );
            finite += usize::from(x.is_finite());
        }
        assert!(
            finite > orig.len() / 2,
            "the front crossed most of the slab"
        );
        assert_eq!(orig.neighbours[0][0], NO_NEIGHBOUR);
    }
}
