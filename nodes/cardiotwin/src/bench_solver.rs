//! `bench niederer` and `bench ventricle`: the solver's published benchmark and a whole
//! heart, on the CPU or the GPU backend, with the figures a performance claim needs.

use std::time::Instant;

use anyhow::Context;
use cardiotwin_runtime::ParamStore;
use cardiotwin_solver::{BackendKind, DiffusionScheme};
use serde::Serialize;
use serde_json::json;

#[derive(Debug, clap::Args)]
pub struct NiedererArgs {
    /// Voxel spacing, mm (the benchmark uses 0.5, 0.2 and 0.1).
    #[arg(long, default_value_t = 0.5)]
    pub dx: f64,
    /// Time step, ms (0.05, 0.01, 0.005).
    #[arg(long, default_value_t = 0.05)]
    pub dt: f64,
    /// Worker threads for the CPU backend (0: all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// cpu (f64 reference) or gpu (Vulkan; fails with the reason when there is no adapter).
    #[arg(long, default_value = "cpu")]
    pub backend: BackendKind,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

pub fn niederer(a: &NiedererArgs) -> anyhow::Result<i32> {
    let (mesh, config, stimuli) =
        cardiotwin_solver::niederer::niederer_setup(a.dx, a.dt, a.threads, DiffusionScheme::Auto)
            .context("Niederer benchmark set-up")?;
    let mut sim = cardiotwin_solver_gpu::tissue_solver(
        a.backend,
        &mesh,
        cardiotwin_solver::niederer::NIEDERER_MODEL,
        config,
        stimuli,
    )
    .with_context(|| format!("Niederer benchmark on the {} backend", a.backend))?;
    let r = cardiotwin_solver::niederer::run_niederer_on(sim.as_mut(), &mesh)
        .context("Niederer benchmark")?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        println!(
            "Niederer 2011 slab, dx {} mm, dt {} ms on {}: {} cells, {} steps, {:.2} s, {:.3e} cell-steps/s",
            a.dx, a.dt, r.device, r.cells, r.steps, r.wall_s, r.cell_steps_per_s
        );
        for (p, t) in &r.points {
            println!("  {p}: {t:.2} ms");
        }
    }
    Ok(0)
}

#[derive(Debug, clap::Args)]
pub struct VentricleArgs {
    /// The heart, as the anatomy node's `subject`: female, male (parametric),
    /// cohort:<seed>:<id> or dti004:<folder>.
    #[arg(long, default_value = "female")]
    pub subject: String,
    /// Voxel spacing, mm (0.5 is the study's resolution).
    #[arg(long, default_value_t = 0.5)]
    pub dx: f64,
    /// Time step, ms.
    #[arg(long, default_value_t = 0.01)]
    pub dt: f64,
    /// Cell model: torord, tt06 or ms.
    #[arg(long, default_value = "torord")]
    pub model: String,
    /// Simulated time to measure, ms (one beat at 1000 ms by default).
    #[arg(long, default_value_t = 1000.0)]
    pub ms: f64,
    /// Beats of 1000 ms the wall time is extrapolated to (the study ran three).
    #[arg(long, default_value_t = 3)]
    pub beats: u32,
    /// cpu or gpu.
    #[arg(long, default_value = "cpu")]
    pub backend: BackendKind,
    /// Worker threads for the CPU backend (0: all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// What `bench ventricle --json` prints.
#[derive(Debug, Serialize)]
pub struct VentricleReport {
    pub device: String,
    pub subject: String,
    pub model: String,
    pub cells: usize,
    pub dx_mm: f64,
    pub dt_ms: f64,
    pub simulated_ms: f64,
    pub steps: u64,
    /// Building the mesh, operator and state (and compiling shaders on a GPU).
    pub setup_s: f64,
    pub wall_s: f64,
    pub cell_steps_per_s: f64,
    /// `wall_s` scaled to `beats` x 1000 ms: an extrapolation, not a run.
    pub extrapolated_beats: u32,
    pub extrapolated_wall_s: f64,
    /// Estimated state traffic (GPU: every state row read and written per step).
    pub state_gb_per_s: Option<f64>,
    /// The device's own buffer-copy bandwidth (read + write), for comparison.
    pub device_copy_gb_per_s: Option<f64>,
}

pub fn ventricle(a: &VentricleArgs) -> anyhow::Result<i32> {
    let setup = Instant::now();
    let mut anatomy_params = ParamStore::new("anatomy", cardiotwin_node_anatomy::param_specs());
    anatomy_params
        .set("subject", &json!(a.subject))
        .context("--subject")?;
    anatomy_params
        .set("spacing_mm", &json!(a.dx))
        .context("--dx")?;
    let heart = cardiotwin_node_anatomy::build_heart(&anatomy_params).context("the heart")?;
    let anatomy = cardiotwin_node_anatomy::anatomy_msg(&heart);
    let mut p = ParamStore::new("solver", cardiotwin_node_solver::param_specs());
    for (k, v) in [
        ("model", json!(a.model)),
        ("dt_ms", json!(a.dt)),
        ("backend", json!(a.backend.name())),
        ("threads", json!(a.threads)),
        ("beats", json!(1)),
        ("bcl_ms", json!(1000.0)),
        ("duration_ms", json!(a.ms)),
        ("prepace_beats", json!(0)),
    ] {
        p.set(k, &v)
            .with_context(|| format!("solver parameter {k}"))?;
    }
    let mut run = cardiotwin_node_solver::SolverRun::new(&anatomy, &p)
        .with_context(|| format!("ventricle on the {} backend", a.backend))?;
    let setup_s = setup.elapsed().as_secs_f64();
    let cells = run.sim.len();
    let bar = indicatif::ProgressBar::new(a.ms.ceil() as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} ms {elapsed} {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let started = Instant::now();
    let mut t = 0.0;
    while t < a.ms {
        t = (t + 10.0).min(a.ms);
        run.sim.advance_to(t).context("the run")?;
        bar.set_position(t as u64);
    }
    // The device may still be working: a read waits for it.
    let mut vm = vec![0.0f32; cells];
    run.sim.write_vm_mv(&mut vm).context("reading V")?;
    let wall_s = started.elapsed().as_secs_f64();
    bar.finish_and_clear();
    let steps = run.sim.steps();
    let rate = cells as f64 * steps as f64 / wall_s.max(1e-12);
    let state_gb_per_s = run
        .sim
        .traffic_bytes_per_cell_step()
        .map(|b| b * rate / 1e9);
    let device_copy_gb_per_s = match a.backend {
        BackendKind::Gpu => {
            Some(cardiotwin_solver_gpu::copy_bandwidth_gb_s().context("device bandwidth")?)
        }
        BackendKind::Cpu => None,
    };
    let r = VentricleReport {
        device: run.sim.device(),
        subject: a.subject.clone(),
        model: a.model.clone(),
        cells,
        dx_mm: a.dx,
        dt_ms: a.dt,
        simulated_ms: run.sim.time_ms(),
        steps,
        setup_s,
        wall_s,
        cell_steps_per_s: rate,
        extrapolated_beats: a.beats,
        extrapolated_wall_s: wall_s * f64::from(a.beats) * 1000.0 / a.ms.max(1e-9),
        state_gb_per_s,
        device_copy_gb_per_s,
    };
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        println!(
            "{} ventricle ({}, {} cells at {} mm), {} ms at dt {} ms on {}:",
            r.subject, r.model, r.cells, r.dx_mm, r.simulated_ms, r.dt_ms, r.device
        );
        println!(
            "  set-up {:.1} s; {} steps in {:.2} s: {:.3e} cell-steps/s",
            r.setup_s, r.steps, r.wall_s, r.cell_steps_per_s
        );
        println!(
            "  {} beats of 1000 ms would take {:.1} s (extrapolated from this run)",
            r.extrapolated_beats, r.extrapolated_wall_s
        );
        if let (Some(s), Some(d)) = (r.state_gb_per_s, r.device_copy_gb_per_s) {
            println!(
                "  state traffic {s:.0} GB/s (estimated) against {d:.0} GB/s measured copy bandwidth"
            );
        }
    }
    Ok(0)
}
