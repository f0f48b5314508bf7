//! VTK XML PolyData import (cobiveco-geo1/heart.vtp) and refusal of broken files.

use cardiotwin_anatomy::vtp::VtpSurface;
use cardiotwin_anatomy::{AnatomyError, Heart};
use std::path::PathBuf;
use std::sync::OnceLock;
use std::time::Instant;

fn path() -> PathBuf {
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../data/cobiveco-geo1/heart.vtp"
    ))
}

fn surface() -> &'static VtpSurface {
    static S: OnceLock<VtpSurface> = OnceLock::new();
    S.get_or_init(|| VtpSurface::from_path(&path()).expect("heart.vtp parses"))
}

fn heart() -> &'static Heart {
    static H: OnceLock<Heart> = OnceLock::new();
    H.get_or_init(|| {
        let t = Instant::now();
        let h = surface().voxelise(1.5, 1.0).expect("voxelises");
        eprintln!(
            "geo1 at 1.5 mm: {} cells, {:.1} ml, {:.2} s; orientation {:.1} / {:.1} / {:.1} deg",
            h.mesh.len(),
            h.myocardial_volume_ml,
            t.elapsed().as_secs_f64(),
            h.orientation.spin_deg,
            h.orientation.verticality_deg,
            h.orientation.tilt_deg
        );
        h
    })
}

#[test]
fn cobiveco_geo1_parses_with_its_published_counts() {
    let s = surface();
    assert_eq!(s.points.len(), 24991);
    assert_eq!(s.triangles.len(), 49978);
    for k in 1..=4u8 {
        assert!(s.class.contains(&k), "class {k} present");
    }
}

#[test]
fn cobiveco_geo1_voxelises_to_a_plausible_heart() {
    let h = heart();
    assert!(
        (50.0..400.0).contains(&h.myocardial_volume_ml),
        "{}",
        h.myocardial_volume_ml
    );
    let u = &h.uvc;
    assert!(u.tv.contains(&1.0) && u.tv.contains(&0.0));
    assert!(u.tm.iter().all(|&t| (0.0..=1.0).contains(&t)));
    assert!(u.tm.iter().any(|&t| t > 0.9) && u.tm.iter().any(|&t| t < 0.1));
    assert!(u.ab.iter().any(|&t| t < 0.1) && u.ab.iter().any(|&t| t > 0.9));
    assert_eq!(h.activation_sites.len(), 5);
    let m = &h.mesh;
    let dot = |a: [f32; 3], b: [f32; 3]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f32>();
    for c in 0..m.len() {
        assert!(
            (dot(m.fibre[c], m.fibre[c]) - 1.0).abs() < 1e-5
                && dot(m.fibre[c], m.sheet[c]).abs() < 1e-5
        );
    }
    let coarse = surface().voxelise(2.0, 1.0).expect("2 mm");
    let r = coarse.myocardial_volume_ml / h.myocardial_volume_ml;
    assert!((r - 1.0).abs() < 0.04, "volume ratio 2 mm / 1.5 mm {r}");
}

const GOOD_ASCII: &str = r#"<?xml version="1.0"?>
<VTKFile type="PolyData" version="0.1" byte_order="LittleEndian">
  <PolyData>
    <Piece NumberOfPoints="4" NumberOfPolys="4">
      <PointData>
        <DataArray type="UInt8" Name="class" format="ascii">2 2 2 2</DataArray>
      </PointData>
      <Points>
        <DataArray type="Float32" NumberOfComponents="3" format="ascii">0 0 0 1 0 0 0 1 0 0 0 1</DataArray>
      </Points>
      <Polys>
        <DataArray type="Int64" Name="connectivity" format="ascii">0 2 1 0 1 3 0 3 2 1 2 3</DataArray>
        <DataArray type="Int64" Name="offsets" format="ascii">3 6 9 12</DataArray>
      </Polys>
    </Piece>
  </PolyData>
</VTKFile>
"#;

fn refused(bytes: &[u8], needle: &str) {
    let err = VtpSurface::parse("t.vtp", bytes).expect_err("must be refused");
    let msg = err.to_string();
    assert!(msg.starts_with("t.vtp: "), "{msg}");
    assert!(msg.contains(needle), "`{msg}` lacks `{needle}`");
}

#[test]
fn broken_vtp_files_are_refused_clearly() {
    let ok = VtpSurface::parse("t.vtp", GOOD_ASCII.as_bytes()).expect("small ascii file parses");
    let from_reader = VtpSurface::from_reader("t.vtp", GOOD_ASCII.as_bytes()).expect("reader");
    assert_eq!(from_reader, ok);
    assert_eq!(ok.triangles.len(), 4);
    refused(&GOOD_ASCII.as_bytes()[..GOOD_ASCII.len() / 2], "truncated");
    refused(
        GOOD_ASCII.replace("</VTKFile>", "").as_bytes(),
        "never closed",
    );
    refused(
        GOOD_ASCII.replace("2 2 2 2", "2 2 9 2").as_bytes(),
        "class 9",
    );
    refused(
        GOOD_ASCII.replace("0 2 1 0 1 3", "0 2 1 0 1 7").as_bytes(),
        "refers to point 7",
    );
    refused(
        GOOD_ASCII.replace("3 6 9 12", "3 6 9").as_bytes(),
        "3 values, expected 4",
    );
    refused(
        GOOD_ASCII
            .replace("PolyData\" version", "UnstructuredGrid\" version")
            .as_bytes(),
        "not PolyData",
    );
    refused(
        GOOD_ASCII
            .replace(
                "byte_order=\"LittleEndian\"",
                "byte_order=\"LittleEndian\" compressor=\"vtkLZ4DataCompressor\"",
            )
            .as_bytes(),
        "unsupported compressor",
    );
    refused(
        GOOD_ASCII
            .replace("format=\"ascii\">0 0 0 1", "format=\"ascii\">0 x 0 1")
            .as_bytes(),
        "not a number",
    );
    refused(b"hello", "no <VTKFile>");
    refused(GOOD_ASCII.replace("<Points>", "<Points").as_bytes(), "");
    // The real file cut short: the appended section loses its end.
    let real = std::fs::read(path()).expect("read heart.vtp");
    refused(&real[..real.len() - 2000], "truncated");
    // A damaged zlib block inside an otherwise intact file.
    let mut bad = real.clone();
    let at = bad.len() - 100_000;
    for b in &mut bad[at..at + 40] {
        *b = if *b == b'A' { b'B' } else { b'A' };
    }
    assert!(VtpSurface::parse("t.vtp", &bad).is_err());
    match VtpSurface::from_path(&path().with_extension("missing")) {
        Err(AnatomyError::Io { path, .. }) => {
            assert!(path.to_string_lossy().ends_with("heart.missing"))
        }
        other => panic!("expected an I/O error, got {other:?}"),
    }
}

#[test]
fn open_surface_is_refused_at_voxelisation() {
    let mut s = VtpSurface::parse("t.vtp", GOOD_ASCII.as_bytes()).expect("parses");
    s.triangles.pop();
    assert!(s.voxelise(0.1, 10.0).is_err());
}

#[test]
fn no_truncation_or_corruption_panics() {
    // Every prefix of the small file, and many prefixes / byte flips of the real one: each is
    // either parsed or refused, never a panic.
    let small = GOOD_ASCII.as_bytes();
    for end in 0..small.len() {
        let _ = VtpSurface::parse("t.vtp", &small[..end]);
    }
    let real = std::fs::read(path()).expect("read heart.vtp");
    let step = real.len() / 97;
    for end in (0..real.len()).step_by(step) {
        assert!(
            VtpSurface::parse("t.vtp", &real[..end]).is_err(),
            "prefix of {end} bytes accepted"
        );
    }
    let mut flipped = real.clone();
    for k in 0..64 {
        let at = (k * 7919 * 13) % real.len();
        flipped[at] ^= 0x5a;
        let _ = VtpSurface::parse("t.vtp", &flipped);
        flipped[at] = real[at];
    }
    let huge = GOOD_ASCII.replace("NumberOfPoints=\"4\"", "NumberOfPoints=\"99999999999\"");
    refused(huge.as_bytes(), "exceed the limit");
}

#[test]
fn geo1_can_be_placed_in_the_torso_with_a_cohort_orientation() {
    use cardiotwin_anatomy::electrodes::{Electrode, ElectrodeSet};
    use cardiotwin_anatomy::{CardiacOrientation, math};
    let h = surface().voxelise(2.0, 1.0).expect("voxels");
    let target = CardiacOrientation::from_angles(44.0, -59.5, -23.6);
    let placed = h.reoriented(&target).expect("reoriented");
    assert!(
        (placed.myocardial_volume_ml - h.myocardial_volume_ml).abs() / h.myocardial_volume_ml
            < 0.03
    );
    assert!(math::norm(math::sub(placed.centre_mm, h.centre_mm)) < 2.0);
    let apex = placed.long_axis.map(|v| -v);
    assert!(
        apex[0] > 0.0 && apex[1] < 0.0 && apex[2] < 0.0,
        "apex left, anterior, inferior: {apex:?}"
    );
    // The fibres turned with the heart: still unit, still orthogonal to the sheets.
    let m = &placed.mesh;
    let dot = |a: [f32; 3], b: [f32; 3]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f32>();
    assert!(
        (0..m.len()).all(|c| (dot(m.fibre[c], m.fibre[c]) - 1.0).abs() < 1e-4
            && dot(m.fibre[c], m.sheet[c]).abs() < 1e-4)
    );
    // The coordinates travelled with the cells: the RV (tv = 1) lies at -X of the new frame.
    let x = math::column(&placed.orientation.axes, 0);
    let side = |want: f32| {
        let cells: Vec<usize> = (0..m.len()).filter(|&c| placed.uvc.tv[c] == want).collect();
        cells
            .iter()
            .map(|&c| math::dot(m.centre_mm(c), x))
            .sum::<f64>()
            / cells.len() as f64
    };
    assert!(side(1.0) < side(0.0));
    // And standard electrodes now sit where they should: V2 in front of the heart.
    let e = ElectrodeSet::standard(
        placed.centre_mm,
        [111.1, 28.8, -8.1],
        [-159.9, -48.3, -208.6],
    );
    assert!(e.position(Electrode::V2)[1] < placed.centre_mm[1]);
}
