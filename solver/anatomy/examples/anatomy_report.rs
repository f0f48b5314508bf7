//! Builds the default parametric hearts, DTI004 and cobiveco-geo1 at one spacing and prints
//! their sizes and build times; with an output directory, also writes each as legacy VTK
//! (with its electrode sets) for ParaView.
//!
//! `cargo run -p cardiotwin-anatomy --example anatomy_report -- [spacing_mm] [out_dir]`
//! (run from the workspace; the data is read from the repository's `data/`).

use cardiotwin_anatomy::TissueStage;
use cardiotwin_anatomy::dti::Dti004;
use cardiotwin_anatomy::infarct::{self, InfarctLocation, InfarctRequest};
use cardiotwin_anatomy::vtk::{self, VtkEncoding};
use cardiotwin_anatomy::vtp::VtpSurface;
use cardiotwin_anatomy::{AnatomyError, Heart, ParametricSpec, Sex};
use std::path::{Path, PathBuf};
use std::time::Instant;

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../data");

fn report(name: &str, heart: &Heart, seconds: f64, out: Option<&Path>) -> Result<(), AnatomyError> {
    let mut h = heart.clone();
    let zone = infarct::apply(
        &mut h,
        &InfarctRequest::new(InfarctLocation::Anteroseptal, TissueStage::Infarct, 0.16),
    )?;
    println!(
        "{name:<16} {:>8} cells  {:>7.1} ml  centre {:>6.1} {:>6.1} {:>6.1} mm  spin {:>6.1} vert {:>6.1} tilt {:>6.1} deg  built in {seconds:.2} s; AS 16%: radii ab {:.3} rt {:.3}",
        h.mesh.len(),
        h.myocardial_volume_ml,
        h.centre_mm[0],
        h.centre_mm[1],
        h.centre_mm[2],
        h.orientation.spin_deg,
        h.orientation.verticality_deg,
        h.orientation.tilt_deg,
        zone.radius_ab,
        zone.radius_rt,
    );
    if let Some(dir) = out {
        let path = dir.join(format!("{name}.vtk"));
        let f = std::fs::File::create(&path).map_err(|e| AnatomyError::Io {
            path: path.clone(),
            source: e,
        })?;
        vtk::write_heart(&h, std::io::BufWriter::new(f), VtkEncoding::Binary)?;
        if let Some(e) = &h.electrodes {
            let path = dir.join(format!("{name}-electrodes.vtk"));
            let f = std::fs::File::create(&path).map_err(|e| AnatomyError::Io {
                path: path.clone(),
                source: e,
            })?;
            vtk::write_electrodes(
                &e.study_grid(h.centre_mm, &h.orientation)?,
                std::io::BufWriter::new(f),
                VtkEncoding::Binary,
            )?;
        }
    }
    Ok(())
}

fn main() -> Result<(), AnatomyError> {
    let mut args = std::env::args().skip(1);
    let spacing: f64 = args.next().and_then(|s| s.parse().ok()).unwrap_or(1.5);
    let out: Option<PathBuf> = args.next().map(PathBuf::from);
    for sex in [Sex::Female, Sex::Male] {
        let t = Instant::now();
        let h = ParametricSpec::default_for(sex, spacing).build()?;
        report(
            &format!("parametric-{}", sex.code()),
            &h,
            t.elapsed().as_secs_f64(),
            out.as_deref(),
        )?;
    }
    let t = Instant::now();
    let h = Dti004::from_dir(&Path::new(DATA).join("dti004"))?.voxelise(spacing)?;
    report("dti004", &h, t.elapsed().as_secs_f64(), out.as_deref())?;
    let t = Instant::now();
    let h = VtpSurface::from_path(&Path::new(DATA).join("cobiveco-geo1/heart.vtp"))?
        .voxelise(spacing, 1.0)?;
    report(
        "cobiveco-geo1",
        &h,
        t.elapsed().as_secs_f64(),
        out.as_deref(),
    )?;
    Ok(())
}
