//! `bench niederer` and `bench ventricle`: the solver's published benchmark and a whole
//! heart, on the CPU or the GPU backend, with the figures a performance claim needs.

use std::time::Instant;

use anyhow::Context;
use cardiotwin_msgs::params::NodeParams;
use cardiotwin_pipeline::heart::build_heart;
use cardiotwin_pipeline::solve::SolverRun;
use cardiotwin_pipeline::{HeartParams, SolverParams};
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
    /// Voxel spacing, mm (0.5 is the study's resolution; the CPU comparison's default is 1).
    #[arg(long)]
    pub dx: Option<f64>,
    /// Time step, ms (CPU comparison: the demo's 0.02 by default; GPU: 0.01).
    #[arg(long)]
    pub dt: Option<f64>,
    /// Cell model: torord, tt06 or ms.
    #[arg(long, default_value = "torord")]
    pub model: String,
    /// Simulated time to measure, ms (CPU comparison: the demo's 450 ms of a 1000 ms beat,
    /// QRS to T end; GPU: one beat of 1000 ms).
    #[arg(long)]
    pub ms: Option<f64>,
    /// GPU: beats of 1000 ms the wall time is extrapolated to (the study ran three).
    #[arg(long, default_value_t = 3)]
    pub beats: u32,
    /// cpu: the demo's job (pre-paced ToR-ORd, Purkinje activation, 43 electrode placements,
    /// diagnosis) once per stepping mode, each held to the first; gpu: throughput of one run.
    #[arg(long, default_value = "cpu")]
    pub backend: BackendKind,
    /// CPU: the stepping modes to run, the first the reference (fixed, multirate,
    /// multirate:<coarse step in ms>, multirate:coarse=0.2:calm=0.5:wake=1:still=0.05).
    #[arg(long, value_delimiter = ',', default_value = "fixed,multirate")]
    pub stepping: Vec<String>,
    /// CPU: healthy, ischemia-anteroseptal, ... (the sweep's scenario names).
    #[arg(long, default_value = "healthy")]
    pub scenario: String,
    /// Worker threads (CPU; 0: all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// One stepping mode of `bench ventricle` on the CPU.
#[derive(Debug, Serialize)]
pub struct SteppingRun {
    pub stepping: String,
    /// The time loop (cells, diffusion, ECG every 1 ms), without set-up or delineation.
    pub simulation_wall_s: f64,
    /// The whole job, set-up and delineation included.
    pub job_wall_s: f64,
    /// Counted at the reference step: cells x (simulated time / dt) / simulation_wall_s.
    pub effective_cell_steps_per_s: f64,
    /// The reference's simulation_wall_s over this one's.
    pub speedup: f64,
    pub stemi_placements: usize,
    /// Cell-model block updates against the fixed step's (multi-rate only).
    pub ode_work_fraction: Option<f64>,
    /// Against the first mode (absent for the first).
    pub error: Option<cardiotwin_node_control::compare::RunError>,
}

/// What `bench ventricle --json` prints for the CPU comparison.
#[derive(Debug, Serialize)]
pub struct SteppingReport {
    pub device: String,
    pub subject: String,
    pub scenario: String,
    pub model: String,
    pub cells: usize,
    pub dx_mm: f64,
    pub dt_ms: f64,
    pub simulated_ms: f64,
    pub threads: usize,
    pub placements: usize,
    pub runs: Vec<SteppingRun>,
}

/// The demo's job (launch_configs/demo-sweep.toml) for one heart, scenario and stepping.
fn demo_job(
    a: &VentricleArgs,
    dx: f64,
    dt: f64,
    ms: f64,
    stepping: &str,
) -> anyhow::Result<cardiotwin_node_control::Job> {
    const DEMO: &str = include_str!("../../../launch_configs/demo-sweep.toml");
    let mut spec = cardiotwin_node_control::SweepSpec::parse(
        DEMO,
        std::path::Path::new("launch_configs/demo-sweep.toml"),
    )
    .context("the demo sweep")?;
    spec.subjects = vec![a.subject.clone()];
    let scenario = cardiotwin_node_control::Scenario::ALL
        .into_iter()
        .find(|s| s.name() == a.scenario)
        .with_context(|| {
            format!(
                "--scenario {:?}: expected one of {}",
                a.scenario,
                cardiotwin_node_control::Scenario::ALL
                    .map(|s| s.name())
                    .join(", ")
            )
        })?;
    spec.scenarios = vec![scenario];
    let set = |spec: &mut cardiotwin_node_control::SweepSpec,
               node: &str,
               k: &str,
               v: serde_json::Value| {
        spec.base
            .entry(node.into())
            .or_default()
            .insert(k.into(), v);
    };
    set(&mut spec, "anatomy", "spacing_mm", json!(dx));
    set(&mut spec, "solver", "dt_ms", json!(dt));
    set(&mut spec, "solver", "duration_ms", json!(ms));
    set(&mut spec, "solver", "model", json!(a.model));
    set(&mut spec, "solver", "threads", json!(a.threads));
    set(&mut spec, "solver", "stepping", json!(stepping));
    let job = spec
        .jobs()
        .into_iter()
        .next()
        .context("the demo sweep has no job")?;
    job.check()?;
    Ok(job)
}

/// `bench ventricle` on the CPU: the same job once per stepping mode, held to the first.
fn ventricle_stepping(a: &VentricleArgs) -> anyhow::Result<i32> {
    let dx = a.dx.unwrap_or(1.0);
    let dt = a.dt.unwrap_or(0.02);
    let ms = a.ms.unwrap_or(450.0);
    anyhow::ensure!(!a.stepping.is_empty(), "--stepping: name at least one mode");
    let mut records = Vec::new();
    let mut runs: Vec<SteppingRun> = Vec::new();
    for mode in &a.stepping {
        let job = demo_job(a, dx, dt, ms, mode).with_context(|| format!("--stepping {mode}"))?;
        let bar = crate::percent_bar();
        let progress = |f: f64, what: &str| {
            bar.set_position((f * 1000.0) as u64);
            bar.set_message(format!("{mode}: {what}"));
        };
        let record = cardiotwin_node_control::compare::record_job(&job, &progress)
            .with_context(|| format!("the {mode} run"))?;
        bar.finish_and_clear();
        let r = &record.result;
        let reference_wall = runs
            .first()
            .map_or(r.simulation_wall_s, |f| f.simulation_wall_s);
        let error = records
            .first()
            .map(|reference| cardiotwin_node_control::compare::compare_runs(reference, &record));
        runs.push(SteppingRun {
            stepping: if r.stepping == "fixed" {
                r.stepping.clone()
            } else {
                mode.clone()
            },
            simulation_wall_s: r.simulation_wall_s,
            job_wall_s: r.wall_s,
            effective_cell_steps_per_s: r.cells as f64 * (r.simulated_ms / dt).round()
                / r.simulation_wall_s.max(1e-9),
            speedup: reference_wall / r.simulation_wall_s.max(1e-9),
            stemi_placements: r.stemi_sets(),
            ode_work_fraction: r.ode_work_fraction,
            error,
        });
        records.push(record);
    }
    let first = &records[0].result;
    let report = SteppingReport {
        device: format!(
            "cpu: {} threads",
            if a.threads == 0 {
                std::thread::available_parallelism().map_or(1, |n| n.get())
            } else {
                a.threads
            }
        ),
        subject: a.subject.clone(),
        scenario: a.scenario.clone(),
        model: a.model.clone(),
        cells: first.cells,
        dx_mm: dx,
        dt_ms: dt,
        simulated_ms: first.simulated_ms,
        threads: a.threads,
        placements: first.sets.len(),
        runs,
    };
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(0);
    }
    println!(
        "{} heart ({}, {}, {} cells at {} mm), {} ms at dt {} ms on {}, {} electrode placements:",
        report.subject,
        report.scenario,
        report.model,
        report.cells,
        report.dx_mm,
        report.simulated_ms,
        report.dt_ms,
        report.device,
        report.placements
    );
    for r in &report.runs {
        println!(
            "  {:<9} {:>8.1} s time loop ({:.1} s job), {:.3e} cell-steps/s effective, x{:.2}, STEMI in {} placements{}",
            r.stepping,
            r.simulation_wall_s,
            r.job_wall_s,
            r.effective_cell_steps_per_s,
            r.speedup,
            r.stemi_placements,
            r.ode_work_fraction
                .map(|w| format!(", {:.1}% of the cell-model updates", 100.0 * w))
                .unwrap_or_default()
        );
        if let Some(e) = &r.error {
            println!(
                "            activation max {:.3} / p99 {:.3} ms, repolarisation max {:.3} / p99 {:.3} ms, APD90 max {:.3} / p99 {:.3} ms",
                e.activation.max_ms,
                e.activation.p99_ms,
                e.repolarisation.max_ms,
                e.repolarisation.p99_ms,
                e.apd90.max_ms,
                e.apd90.p99_ms
            );
            println!(
                "            ECG max |diff| {:.4} mV, lowest correlation {:.6}, QRS duration max diff {:.1} ms, diagnoses {}",
                e.ecg_max_abs_mv,
                e.ecg_min_correlation,
                e.qrs_duration_max_ms,
                if e.differing_diagnoses.is_empty() {
                    "identical".to_string()
                } else {
                    format!("differ in {}", e.differing_diagnoses.join(", "))
                }
            );
        }
    }
    Ok(0)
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
    if a.backend == BackendKind::Cpu {
        return ventricle_stepping(a);
    }
    throughput(a)
}

/// `bench ventricle --backend gpu`: one fixed-step run's throughput and state traffic.
fn throughput(a: &VentricleArgs) -> anyhow::Result<i32> {
    let (dx, dt, ms) = (
        a.dx.unwrap_or(0.5),
        a.dt.unwrap_or(0.01),
        a.ms.unwrap_or(1000.0),
    );
    let setup = Instant::now();
    let mut anatomy_params = HeartParams::store("anatomy");
    anatomy_params
        .set("subject", &json!(a.subject))
        .context("--subject")?;
    anatomy_params
        .set("spacing_mm", &json!(dx))
        .context("--dx")?;
    let heart = build_heart(&anatomy_params.typed()?).context("the heart")?;
    let mut p = SolverParams::store("solver");
    for (k, v) in [
        ("model", json!(a.model)),
        ("dt_ms", json!(dt)),
        ("backend", json!(a.backend.name())),
        ("threads", json!(a.threads)),
        ("beats", json!(1)),
        ("bcl_ms", json!(1000.0)),
        ("duration_ms", json!(ms)),
        ("prepace_beats", json!(0)),
    ] {
        p.set(k, &v)
            .with_context(|| format!("solver parameter {k}"))?;
    }
    let mut run = SolverRun::new(heart.mesh.clone(), &heart.stimulus_cells(), &p.typed()?)
        .with_context(|| format!("ventricle on the {} backend", a.backend))?;
    let setup_s = setup.elapsed().as_secs_f64();
    let cells = run.sim.len();
    let bar = indicatif::ProgressBar::new(ms.ceil() as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} ms {elapsed} {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let started = Instant::now();
    let mut t = 0.0;
    while t < ms {
        t = (t + 10.0).min(ms);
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
        dx_mm: dx,
        dt_ms: dt,
        simulated_ms: run.sim.time_ms(),
        steps,
        setup_s,
        wall_s,
        cell_steps_per_s: rate,
        extrapolated_beats: a.beats,
        extrapolated_wall_s: wall_s * f64::from(a.beats) * 1000.0 / ms.max(1e-9),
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
