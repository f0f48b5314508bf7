//! Electrode sets, the 42 study transforms and VTK export.

use cardiotwin_anatomy::electrodes::{self, Electrode, ElectrodeSet, Transform};
use cardiotwin_anatomy::math;
use cardiotwin_anatomy::vtk::{self, VtkEncoding};
use cardiotwin_anatomy::{CardiacOrientation, ParametricSpec, Sex};
use std::collections::HashSet;

fn angle_of(r: &math::Mat3) -> f64 {
    ((r[0][0] + r[1][1] + r[2][2] - 1.0) / 2.0)
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees()
}

#[test]
fn the_42_transforms_have_the_published_count_steps_and_names() {
    let t = electrodes::study_transforms();
    assert_eq!(t.len(), 42);
    let names: HashSet<&str> = t.iter().map(|t| t.name.as_str()).collect();
    assert_eq!(names.len(), 42, "names are unique");
    let vals = |k: usize| -> Vec<f64> {
        t.iter()
            .map(|t| t.translation_mm[k])
            .filter(|v| *v != 0.0)
            .collect()
    };
    assert_eq!(vals(0), [-30.0, -20.0, -10.0, 10.0, 20.0, 30.0]);
    assert_eq!(vals(2), [-30.0, -20.0, -10.0, 10.0, 20.0, 30.0]);
    // y: anterior (-y) in 10 mm steps to 30 mm, posterior in 5 mm steps to 15 mm.
    assert_eq!(vals(1), [-30.0, -20.0, -10.0, 5.0, 10.0, 15.0]);
    let steps = [-20.0, -15.0, -10.0, -5.0, 5.0, 10.0, 15.0, 20.0];
    let spins: Vec<f64> = t.iter().map(|t| t.spin_deg).filter(|v| *v != 0.0).collect();
    let verts: Vec<f64> = t
        .iter()
        .map(|t| t.verticality_deg)
        .filter(|v| *v != 0.0)
        .collect();
    let tilts: Vec<f64> = t.iter().map(|t| t.tilt_deg).filter(|v| *v != 0.0).collect();
    assert_eq!(spins, steps);
    assert_eq!(verts, steps);
    assert_eq!(tilts, steps);
    // Each transform changes exactly one parameter.
    for tr in &t {
        let moved = tr.translation_mm.iter().filter(|v| **v != 0.0).count()
            + [tr.spin_deg, tr.verticality_deg, tr.tilt_deg]
                .iter()
                .filter(|v| **v != 0.0)
                .count();
        assert_eq!(moved, 1, "{}", tr.name);
    }
    assert!(names.contains("tx+10mm") && names.contains("ty-30mm") && names.contains("spin-5deg"));
    assert!(
        names.contains("vert+20deg") && names.contains("tilt-15deg") && names.contains("ty+5mm")
    );
}

#[test]
fn rotations_are_proper_about_the_published_axes() {
    for o in [
        CardiacOrientation::from_angles(41.4, -63.4, -21.2),
        CardiacOrientation::from_angles(44.0, -59.5, -23.6),
        CardiacOrientation::from_angles(10.0, -30.0, 40.0),
    ] {
        let x_prime = math::mat_vec(&math::rot_z(o.spin_deg.to_radians()), [1.0, 0.0, 0.0]);
        let l = o.long_axis();
        for tr in electrodes::study_transforms() {
            let r = tr.rotation(&o).expect("finite");
            assert!((math::det(&r) - 1.0).abs() < 1e-12, "{}", tr.name);
            let rtr = math::mat_mul(&r, &math::transpose(&r));
            for (i, row) in rtr.iter().enumerate() {
                for (j, v) in row.iter().enumerate() {
                    assert!((v - if i == j { 1.0 } else { 0.0 }).abs() < 1e-12);
                }
            }
            let step = tr.spin_deg + tr.verticality_deg + tr.tilt_deg;
            assert!(
                (angle_of(&r) - step.abs()).abs() < 1e-9,
                "{}: angle {}",
                tr.name,
                angle_of(&r)
            );
            let axis = if tr.spin_deg != 0.0 {
                [0.0, 0.0, 1.0]
            } else if tr.verticality_deg != 0.0 {
                x_prime
            } else if tr.tilt_deg != 0.0 {
                l
            } else {
                continue;
            };
            let ra = math::mat_vec(&r, axis);
            assert!(
                math::norm(math::sub(ra, axis)) < 1e-12,
                "{} does not fix its axis",
                tr.name
            );
        }
    }
    // Signs (docs/science.md): +spin turns an anterior apex to the left, +verticality tips it down.
    let o = CardiacOrientation::from_angles(41.4, -63.4, -21.2);
    let apex = math::scale(o.long_axis(), -1.0);
    let spun = math::mat_vec(
        &Transform::custom("s", [0.0; 3], 5.0, 0.0, 0.0)
            .expect("ok")
            .rotation(&o)
            .expect("finite"),
        apex,
    );
    assert!(spun[0] > apex[0]);
    let tipped = math::mat_vec(
        &Transform::custom("v", [0.0; 3], 0.0, 5.0, 0.0)
            .expect("ok")
            .rotation(&o)
            .expect("finite"),
        apex,
    );
    assert!(tipped[2] < apex[2]);
    assert!(Transform::custom("bad", [f64::NAN, 0.0, 0.0], 0.0, 0.0, 0.0).is_err());
    assert!(Transform::custom("bad", [0.0; 3], 0.0, 400.0, 0.0).is_err());
    // A transform built field by field (e.g. deserialised) with a NaN is refused, not a panic.
    let mut nan = Transform::identity();
    nan.tilt_deg = f64::NAN;
    assert!(nan.rotation(&o).is_err());
}

#[test]
fn transforms_move_electrodes_relative_to_the_heart() {
    let c = [10.0, -20.0, 5.0];
    let base = ElectrodeSet::standard(c, [115.6, 32.9, -5.9], [-173.7, -50.6, -205.7]);
    let o = CardiacOrientation::from_angles(41.4, -63.4, -21.2);
    let grid = base.study_grid(c, &o).expect("grid");
    assert_eq!(grid.len(), 43);
    for (k, s) in grid.iter().enumerate() {
        assert_eq!(s.id as usize, k);
    }
    assert_eq!(grid[0].positions_mm, base.positions_mm);
    // tx+10mm: the heart moves 10 mm left, so every electrode sits 10 mm further right of it.
    let tx = grid.iter().find(|s| s.name == "tx+10mm").expect("tx+10mm");
    for e in Electrode::ALL {
        let d = math::sub(tx.position(e), base.position(e));
        assert!(math::norm(math::sub(d, [-10.0, 0.0, 0.0])) < 1e-9);
    }
    // Rotations keep distances to the heart centre.
    for s in &grid[19..] {
        for e in Electrode::ALL {
            let a = math::norm(math::sub(s.position(e), c));
            let b = math::norm(math::sub(base.position(e), c));
            assert!((a - b).abs() < 1e-9, "{} {e:?}", s.name);
        }
    }
}

#[test]
fn standard_placement_uses_table_1_offsets_and_anatomical_order() {
    let c = [1.0, 2.0, 3.0];
    let v6 = [111.1, 28.8, -8.1];
    let rl = [-159.9, -48.3, -208.6];
    let s = ElectrodeSet::standard(c, v6, rl);
    let rel = |e: Electrode| math::sub(s.position(e), c);
    assert!(math::norm(math::sub(rel(Electrode::V6), v6)) < 1e-12);
    assert!(math::norm(math::sub(rel(Electrode::RL), rl)) < 1e-12);
    for v in [Electrode::V1, Electrode::V2, Electrode::V3, Electrode::V4] {
        assert!(rel(v)[1] < -20.0, "{v:?} anterior");
    }
    let xs: Vec<f64> = Electrode::PRECORDIAL.iter().map(|&v| rel(v)[0]).collect();
    assert!(xs.windows(2).all(|w| w[1] > w[0]), "{xs:?}");
    assert!(rel(Electrode::LA)[0] > rel(Electrode::RA)[0]);
    assert!(rel(Electrode::LA)[2] > 100.0 && rel(Electrode::LL)[2] < -150.0);
    let wct = s.wct_mm();
    assert!(math::norm(math::sub(wct, c)) < 200.0);
}

#[test]
fn vtk_export_writes_a_complete_legacy_file() {
    let heart = ParametricSpec::default_for(Sex::Female, 2.5)
        .build()
        .expect("heart");
    let n = heart.mesh.len();
    let mut ascii = Vec::new();
    vtk::write_heart(&heart, &mut ascii, VtkEncoding::Ascii).expect("ascii");
    let text = String::from_utf8(ascii).expect("utf8");
    assert!(text.starts_with("# vtk DataFile Version 3.0\n"));
    assert!(text.contains(&format!("CELLS {n} {}", 9 * n)));
    assert!(text.contains(&format!("CELL_TYPES {n}\n")));
    for f in [
        "SCALARS tm float 1",
        "SCALARS zone float 1",
        "VECTORS fibre float",
        "SCALARS activation float 1",
    ] {
        assert!(text.contains(f), "{f}");
    }
    // The fibre block has one line of three numbers per cell.
    let after = text.split("VECTORS fibre float\n").nth(1).expect("fibres");
    let lines: Vec<&str> = after.lines().take(n).collect();
    assert!(lines.iter().all(|l| l.split(' ').count() == 3));
    let mut bin = Vec::new();
    vtk::write_heart(&heart, &mut bin, VtkEncoding::Binary).expect("binary");
    assert!(bin.starts_with(b"# vtk DataFile Version 3.0\n"));
    let pts_line = text
        .lines()
        .find(|l| l.starts_with("POINTS "))
        .expect("points");
    let np: usize = pts_line
        .split(' ')
        .nth(1)
        .and_then(|v| v.parse().ok())
        .expect("count");
    // Binary: 4 bytes per float / int plus headers.
    assert!(bin.len() > 4 * (3 * np + 10 * n + 18 * n));
    let mut e = Vec::new();
    let sets = heart_sets();
    vtk::write_electrodes(&sets, &mut e, VtkEncoding::Ascii).expect("electrodes");
    assert!(
        String::from_utf8(e)
            .expect("utf8")
            .contains(&format!("POINTS {} float", 10 * sets.len()))
    );
}

fn heart_sets() -> Vec<ElectrodeSet> {
    let c = [0.0; 3];
    ElectrodeSet::standard(c, [115.6, 32.9, -5.9], [-173.7, -50.6, -205.7])
        .study_grid(c, &CardiacOrientation::from_angles(41.4, -63.4, -21.2))
        .expect("grid")
}

#[test]
fn custom_grids_are_numbered_and_validated() {
    use cardiotwin_anatomy::TransformGrid;
    let grid = TransformGrid {
        tx_mm: vec![0.0, 7.5],
        ty_mm: vec![],
        tz_mm: vec![-12.0],
        spin_deg: vec![3.0],
        verticality_deg: vec![],
        tilt_deg: vec![-2.5],
    };
    let t = grid.transforms().expect("valid");
    let names: Vec<&str> = t.iter().map(|t| t.name.as_str()).collect();
    assert_eq!(names, ["tx+7.5mm", "tz-12mm", "spin+3deg", "tilt-2.5deg"]);
    let sets = heart_sets_with(&t);
    assert_eq!(
        sets.iter().map(|s| s.id).collect::<Vec<_>>(),
        [0, 1, 2, 3, 4]
    );
    let json = serde_json::to_string(&grid).expect("json");
    let back: TransformGrid = serde_json::from_str(&json).expect("back");
    assert_eq!(back, grid);
    let mut bad = grid.clone();
    bad.spin_deg.push(f64::INFINITY);
    assert!(bad.transforms().is_err());
    assert_eq!(
        TransformGrid::study().transforms().expect("study"),
        electrodes::study_transforms()
    );
}

fn heart_sets_with(t: &[Transform]) -> Vec<ElectrodeSet> {
    let c = [0.0; 3];
    ElectrodeSet::standard(c, [115.6, 32.9, -5.9], [-173.7, -50.6, -205.7])
        .grid(t, c, &CardiacOrientation::from_angles(41.4, -63.4, -21.2))
        .expect("grid")
}

/// Reads a binary legacy VTK file back: the section headers and their big-endian payloads.
fn read_binary_vtk(b: &[u8]) -> Vec<(String, Vec<f64>)> {
    let mut pos = 0;
    let line = |pos: &mut usize| -> String {
        let end = b[*pos..].iter().position(|&c| c == b'\n').expect("newline") + *pos;
        let s = String::from_utf8(b[*pos..end].to_vec()).expect("utf8 header");
        *pos = end + 1;
        s
    };
    for _ in 0..4 {
        line(&mut pos);
    }
    let mut out = Vec::new();
    let mut cell_count = 0usize;
    while pos < b.len() {
        let head = line(&mut pos);
        let f: Vec<&str> = head.split(' ').collect();
        let (count, float) = match f[0] {
            "POINTS" => (3 * f[1].parse::<usize>().expect("n"), true),
            "CELLS" => (f[2].parse().expect("size"), false),
            "CELL_TYPES" => (f[1].parse().expect("n"), false),
            "CELL_DATA" => {
                cell_count = f[1].parse().expect("n");
                continue;
            }
            "SCALARS" => {
                line(&mut pos); // LOOKUP_TABLE
                (cell_count, true)
            }
            "VECTORS" => (3 * cell_count, true),
            other => panic!("unexpected section {other}"),
        };
        let vals = (0..count)
            .map(|k| {
                let w = [
                    b[pos + 4 * k],
                    b[pos + 4 * k + 1],
                    b[pos + 4 * k + 2],
                    b[pos + 4 * k + 3],
                ];
                if float {
                    f64::from(f32::from_be_bytes(w))
                } else {
                    f64::from(i32::from_be_bytes(w))
                }
            })
            .collect();
        pos += 4 * count;
        assert_eq!(b[pos], b'\n', "{head}: payload must end with a newline");
        pos += 1;
        out.push((head, vals));
    }
    out
}

#[test]
fn binary_vtk_round_trips_the_fields() {
    let heart = ParametricSpec::default_for(Sex::Male, 3.0)
        .build()
        .expect("heart");
    let mut bin = Vec::new();
    vtk::write_heart(&heart, &mut bin, VtkEncoding::Binary).expect("binary");
    let sections = read_binary_vtk(&bin);
    let get = |name: &str| {
        &sections
            .iter()
            .find(|(h, _)| h.starts_with(name))
            .expect(name)
            .1
    };
    let n = heart.mesh.len();
    assert_eq!(get("CELL_TYPES").len(), n);
    assert!(get("CELL_TYPES").iter().all(|&t| t == 11.0));
    let tm = get("SCALARS tm");
    assert_eq!(tm.len(), n);
    for (v, want) in tm.iter().zip(&heart.uvc.tm) {
        assert_eq!(*v as f32, *want);
    }
    let fibre = get("VECTORS fibre");
    assert_eq!(fibre[3 * 7 + 2] as f32, heart.mesh.fibre[7][2]);
    // Every voxel's 8 corners are distinct points one spacing apart along the axes.
    let pts = get("POINTS");
    let cells = get("CELLS");
    let corner = |k: usize| [pts[3 * k], pts[3 * k + 1], pts[3 * k + 2]];
    let ids: Vec<usize> = cells[1..9].iter().map(|&v| v as usize).collect();
    let d = math::sub(corner(ids[7]), corner(ids[0]));
    assert!(d.iter().all(|v| (v - 3.0).abs() < 1e-4), "{d:?}");
}
