//! `bench`, `cell` and `delineate`: library calls with the command line's inputs and outputs.

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;
use cardiotwin_solver::{CellCondition, CellSpec};

#[derive(Debug, clap::Subcommand)]
pub enum BenchCommand {
    /// Publisher and subscriber in separate processes: VmFrames of 1.2 million f32 and small
    /// messages over iceoryx2 and Zenoh (loopback TCP), against this machine's memcpy.
    Bus(crate::bench_bus::BusBenchArgs),
    /// The Niederer et al. 2011 N-version benchmark: activation times at P1..P9.
    Niederer(crate::bench_solver::NiedererArgs),
    /// A whole heart (ToR-ORd at 0.5 mm by default) on the CPU or the GPU: cell-steps per
    /// second, state traffic against the device's bandwidth, wall time for three beats.
    Ventricle(crate::bench_solver::VentricleArgs),
    /// Lead-field matrix build time and the per-sample ECG product (W * Vm) against the
    /// memory-bandwidth bound.
    Leadfield(LeadfieldArgs),
    /// Recorded-ECG delineation scored against a folder of annotated WFDB records (the QT
    /// Database's .q1c waves, .atr beats): sensitivity, positive predictivity and the error
    /// of every fiducial.
    Delineation(crate::delineate::DelineationBenchArgs),
    /// The real subject DTI004 simulated with its own electrodes (the demo's stages by
    /// default), its QRS held to its clinical ECG: per-lead correlation after aligning onsets,
    /// and whether each lead's dominant wave and polarity match.
    Subject(crate::bench_subject::SubjectBenchArgs),
    /// Hidden: the subscriber side of `bench bus`.
    #[command(hide = true)]
    BusPeer(crate::bench_bus::BusPeerArgs),
}

#[derive(Debug, clap::Args)]
pub struct LeadfieldArgs {
    /// Mesh cells (1.2 million is one heart at 0.5 mm).
    #[arg(long, default_value_t = 100_000)]
    pub cells: usize,
    /// Electrode positions (430 = 43 sets x 10 electrodes).
    #[arg(long, default_value_t = 430)]
    pub electrodes: usize,
    /// Worker threads.
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, clap::Args)]
pub struct CellArgs {
    /// ms, tt06-endo, tt06-mid, tt06-epi, torord-endo, torord-mid or torord-epi.
    #[arg(long)]
    pub model: String,
    /// The cell's condition: healthy, ischemia, border or infarct (supplement Table 2's
    /// remodelling; `--scenario` is the older name).
    #[arg(long, alias = "scenario", default_value = "healthy")]
    pub condition: String,
    /// Basic cycle length, ms.
    #[arg(long, default_value_t = 1000.0)]
    pub bcl: f64,
    /// Beats to pace; biomarkers are from the last.
    #[arg(long, default_value_t = 100)]
    pub beats: u32,
    /// Time step, ms.
    #[arg(long, default_value_t = 0.01)]
    pub dt: f64,
    /// Write the last beat (t_ms, v_mv, cai_nm) to this CSV file.
    #[arg(long)]
    pub trace: Option<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

pub fn bench(cmd: BenchCommand) -> anyhow::Result<i32> {
    match cmd {
        BenchCommand::Bus(a) => crate::bench_bus::run(&a),
        BenchCommand::BusPeer(a) => crate::bench_bus::peer(&a),
        BenchCommand::Leadfield(a) => {
            let r = cardiotwin_ecg::bench_lead_fields(a.cells, a.electrodes, a.threads)
                .context("lead-field benchmark")?;
            let j = serde_json::to_value(&r)?;
            if a.json {
                println!("{}", serde_json::to_string_pretty(&j)?);
            } else if let Some(o) = j.as_object() {
                for (k, v) in o {
                    println!("{k}: {v}");
                }
            }
            Ok(0)
        }
        BenchCommand::Niederer(a) => crate::bench_solver::niederer(&a),
        BenchCommand::Ventricle(a) => crate::bench_solver::ventricle(&a),
        BenchCommand::Delineation(a) => crate::delineate::bench(&a),
        BenchCommand::Subject(a) => crate::bench_subject::run(&a),
    }
}

pub fn cell(a: &CellArgs) -> anyhow::Result<i32> {
    let spec: CellSpec = a
        .model
        .parse()
        .with_context(|| format!("--model {}", a.model))?;
    let condition: CellCondition = a
        .condition
        .parse()
        .with_context(|| format!("--condition {}", a.condition))?;
    let report = cardiotwin_solver::run_single_cell(spec, condition, a.bcl, a.beats, a.dt)
        .context("pacing the cell")?;
    if let Some(path) = &a.trace {
        let mut f = std::io::BufWriter::new(
            std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?,
        );
        writeln!(f, "t_ms,v_mv,cai_nm")?;
        for i in 0..report.trace.t_ms.len() {
            writeln!(
                f,
                "{},{},{}",
                report.trace.t_ms[i], report.trace.v_mv[i], report.trace.cai_nm[i]
            )?;
        }
        f.flush()
            .with_context(|| format!("writing {}", path.display()))?;
    }
    let mut json = serde_json::to_value(&report)?;
    if let Some(o) = json.as_object_mut() {
        o.remove("trace");
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&json)?);
    } else {
        println!(
            "{} ({}) after {} beats at {} ms:",
            a.model, a.condition, a.beats, a.bcl
        );
        if let Some(o) = json.as_object() {
            for (k, v) in o {
                println!("  {k}: {v}");
            }
        }
    }
    Ok(0)
}

#[derive(Debug, clap::Args)]
pub struct AnatomyArgs {
    /// female or male (parametric defaults), or dti004:<folder> (the real subject).
    #[arg(long, default_value = "female")]
    pub subject: String,
    /// Voxel spacing, mm.
    #[arg(long, default_value_t = 1.5)]
    pub spacing_mm: f64,
    /// none, anteroseptal or inferolateral.
    #[arg(long, default_value = "none")]
    pub zone: String,
    /// ischemia or infarct.
    #[arg(long, default_value = "ischemia")]
    pub stage: String,
    /// Fraction of the myocardium in the zone.
    #[arg(long, default_value_t = 0.15)]
    pub zone_fraction: f64,
    /// Write the mesh and its per-cell fields as legacy VTK (binary) for ParaView.
    #[arg(long)]
    pub vtk: Option<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// Builds a heart through the anatomy node's own path, so what this prints is what the
/// anatomy node publishes.
pub fn anatomy(a: &AnatomyArgs) -> anyhow::Result<i32> {
    let mut values = serde_json::Map::new();
    values.insert("subject".into(), a.subject.clone().into());
    values.insert("spacing_mm".into(), a.spacing_mm.into());
    values.insert("zone".into(), a.zone.clone().into());
    values.insert("stage".into(), a.stage.clone().into());
    values.insert("zone_fraction".into(), a.zone_fraction.into());
    let params =
        <cardiotwin_pipeline::HeartParams as cardiotwin_msgs::params::NodeParams>::from_values(
            &values,
        )?;
    let heart = cardiotwin_pipeline::heart::build_heart(&params)?;
    if let Some(path) = &a.vtk {
        let f = std::io::BufWriter::new(
            std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?,
        );
        cardiotwin_anatomy::vtk::write_heart(
            &heart,
            f,
            cardiotwin_anatomy::vtk::VtkEncoding::Binary,
        )
        .with_context(|| format!("writing {}", path.display()))?;
    }
    let zones = |z: cardiotwin_solver::Zone| heart.mesh.zone.iter().filter(|&&c| c == z).count();
    let summary = serde_json::json!({
        "subject_id": heart.subject_id,
        "sex": heart.sex.map(|s| s.code()),
        "cells": heart.mesh.len(),
        "spacing_mm": heart.mesh.spacing_mm,
        "myocardial_volume_ml": heart.myocardial_volume_ml,
        "centre_mm": heart.centre_mm,
        "orientation_deg": [heart.orientation.spin_deg, heart.orientation.verticality_deg, heart.orientation.tilt_deg],
        "activation_sites": heart.activation_sites.len(),
        "border_zone_cells": zones(cardiotwin_solver::Zone::BorderZone),
        "infarct_core_cells": zones(cardiotwin_solver::Zone::InfarctCore),
        "vtk": a.vtk.as_ref().map(|p| p.display().to_string()),
    });
    if a.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else if let Some(o) = summary.as_object() {
        for (k, v) in o {
            println!("{k}: {v}");
        }
    }
    Ok(0)
}
