//! `cardiotwin ecg --bag FILE`: the twelve leads recomputed offline from a recorded session's
//! anatomy and VmFrames, for electrode sets other than the ones recorded (a moved heart, a
//! custom grid), with the same lead fields the ecg node builds.

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;
use cardiotwin_msgs::params::NodeParams;
use cardiotwin_msgs::{Anatomy, Message, VmFrame};
use cardiotwin_node_recorder::read::{BagVisitor, ChannelRec, MessageHeader, scan};
use cardiotwin_pipeline::ecg::EcgStream;
use cardiotwin_pipeline::message::mesh_from_anatomy;
use cardiotwin_pipeline::placement::{HeartPose, electrode_sets};
use cardiotwin_pipeline::{EcgParams, PlacementParams};
use serde::Serialize;

#[derive(Debug, clap::Args)]
pub struct EcgArgs {
    /// The recorded session (.mcap, or a rosbag2 folder holding one); it needs the anatomy
    /// and VmFrames (the recorder keeps every `vm_stride`-th frame: 1 for a 1 kHz ECG).
    #[arg(long)]
    pub bag: PathBuf,
    /// Electrode sets: study (baseline + the 42 transforms), baseline, or custom.
    #[arg(long, default_value = "study")]
    pub grid: String,
    /// With --grid custom: the transforms as JSON, as the electrodes node's `transforms`
    /// parameter: [{"name": .., "translation_mm": [x, y, z], "spin_deg": .., ..}, ..].
    #[arg(long, default_value = "[]")]
    pub transforms: String,
    /// physical (torso conductivity) or paper (the 0.0392 factor).
    #[arg(long, default_value = "physical")]
    pub scale: String,
    /// Write the leads here: one row per frame and electrode set (t_ms, set_id, I .. V6).
    #[arg(long)]
    pub csv: Option<PathBuf>,
    /// Print the summary as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

/// The anatomy, then the frames, of a bag (two passes, so the frames can stream).
#[derive(Default)]
struct FirstAnatomy {
    anatomy: Option<Anatomy>,
}

impl BagVisitor for FirstAnatomy {
    fn message(
        &mut self,
        _c: &ChannelRec,
        _h: &MessageHeader,
        data: &[u8],
    ) -> Result<(), cardiotwin_node_recorder::BagError> {
        if self.anatomy.is_none()
            && cardiotwin_msgs::peek_schema(data).is_ok_and(|s| s == Anatomy::schema_id())
        {
            self.anatomy = Anatomy::decode(data).ok();
        }
        Ok(())
    }
}

struct Frames {
    stream: EcgStream,
    out: Option<std::io::BufWriter<std::fs::File>>,
    frames: usize,
    invalid: usize,
    times_ms: Vec<f64>,
    error: Option<anyhow::Error>,
}

impl BagVisitor for Frames {
    fn message(
        &mut self,
        _c: &ChannelRec,
        _h: &MessageHeader,
        data: &[u8],
    ) -> Result<(), cardiotwin_node_recorder::BagError> {
        if self.error.is_some()
            || !cardiotwin_msgs::peek_schema(data).is_ok_and(|s| s == VmFrame::schema_id())
        {
            return Ok(());
        }
        let Ok(frame) = VmFrame::decode(data) else {
            self.invalid += 1;
            return Ok(());
        };
        let t = frame.header.sim_time_ms;
        match self.stream.push(t, &frame.vm_mv, true) {
            Ok(Some(block)) => {
                self.frames += 1;
                self.times_ms.push(t);
                if let Some(out) = self.out.as_mut() {
                    for (si, id) in block.electrode_set_ids.iter().enumerate() {
                        let mut line = format!("{t},{id}");
                        for li in 0..block.leads.len() {
                            let v = block.lead(si, li).and_then(|l| l.first()).copied();
                            line.push_str(&format!(",{}", v.unwrap_or(f32::NAN)));
                        }
                        if let Err(e) = writeln!(out, "{line}") {
                            self.error = Some(e.into());
                        }
                    }
                }
            }
            Ok(None) => {}
            Err(e) => self.error = Some(anyhow::anyhow!("frame at {t} ms: {e}")),
        }
        Ok(())
    }
}

#[derive(Debug, Serialize)]
struct EcgSummary {
    bag: PathBuf,
    subject_id: String,
    cells: usize,
    electrode_sets: usize,
    frames: usize,
    /// Median time between recorded frames: the ECG's sampling interval.
    frame_interval_ms: Option<f64>,
    csv: Option<PathBuf>,
}

pub fn run(a: &EcgArgs) -> anyhow::Result<i32> {
    let file = crate::bag::mcap_file(&a.bag)?;
    let mut first = FirstAnatomy::default();
    scan(&file, &mut first)?;
    let anatomy = first
        .anatomy
        .with_context(|| format!("{}: no Anatomy message recorded", file.display()))?;
    let mesh = mesh_from_anatomy(&anatomy)
        .with_context(|| format!("{}: the recorded anatomy", file.display()))?;
    let placement = PlacementParams {
        grid: a.grid.clone(),
        transforms: a.transforms.clone(),
    };
    let sets = electrode_sets(&HeartPose::of_anatomy(&anatomy), &placement)
        .context("--grid / --transforms")?;
    let mut params = EcgParams::store("ecg");
    params
        .set("scale", &a.scale.as_str().into())
        .context("--scale")?;
    params
        .set("block_samples", &1.into())
        .context("block_samples")?;
    let stream = EcgStream::new(&mesh, &sets, &params.typed()?)?;
    let mut csv_file = match &a.csv {
        Some(p) => Some(std::io::BufWriter::new(
            std::fs::File::create(p).with_context(|| p.display().to_string())?,
        )),
        None => None,
    };
    if let Some(f) = csv_file.as_mut() {
        let leads: Vec<&str> = cardiotwin_ecg::LEADS.iter().map(|l| l.name()).collect();
        writeln!(f, "t_ms,set_id,{}", leads.join(","))?;
    }
    let mut frames = Frames {
        stream,
        out: csv_file,
        frames: 0,
        invalid: 0,
        times_ms: Vec::new(),
        error: None,
    };
    scan(&file, &mut frames)?;
    if let Some(e) = frames.error.take() {
        return Err(e.context(format!("{}", file.display())));
    }
    anyhow::ensure!(
        frames.frames > 0,
        "{}: no VmFrames recorded (record with the recorder's vm_stride >= 1)",
        file.display()
    );
    if frames.invalid > 0 {
        eprintln!(
            "{}: {} VmFrames did not decode and were skipped",
            file.display(),
            frames.invalid
        );
    }
    if let Some(mut f) = frames.out.take() {
        f.flush()?;
    }
    let mut gaps: Vec<f64> = frames.times_ms.windows(2).map(|w| w[1] - w[0]).collect();
    gaps.sort_by(f64::total_cmp);
    let summary = EcgSummary {
        bag: file.clone(),
        subject_id: anatomy.subject_id.clone(),
        cells: mesh.len(),
        electrode_sets: sets.sets.len(),
        frames: frames.frames,
        frame_interval_ms: gaps.get(gaps.len() / 2).copied(),
        csv: a.csv.clone(),
    };
    if a.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        println!(
            "{}: {} ({} cells), {} electrode sets, {} frames{}{}",
            file.display(),
            summary.subject_id,
            summary.cells,
            summary.electrode_sets,
            summary.frames,
            summary
                .frame_interval_ms
                .map(|d| format!(" every {d} ms"))
                .unwrap_or_default(),
            a.csv
                .as_ref()
                .map(|p| format!(" -> {}", p.display()))
                .unwrap_or_default()
        );
    }
    Ok(0)
}
