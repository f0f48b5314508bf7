//! DTI004 import: the real subject with its electrodes, and refusal of broken inputs.

use cardiotwin_anatomy::TissueStage;
use cardiotwin_anatomy::dti::{Dti004, Dti004Sources, FILE_NAMES};
use cardiotwin_anatomy::electrodes::{self, Electrode};
use cardiotwin_anatomy::infarct::{self, InfarctLocation, InfarctRequest};
use cardiotwin_anatomy::{AnatomyError, Heart};
use std::path::PathBuf;
use std::sync::OnceLock;
use std::time::Instant;

fn data_dir() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../data/dti004"))
}

fn subject() -> &'static Dti004 {
    static S: OnceLock<Dti004> = OnceLock::new();
    S.get_or_init(|| {
        let t = Instant::now();
        let s = Dti004::from_dir(&data_dir()).expect("DTI004 parses");
        eprintln!("DTI004 parsed in {:.2} s", t.elapsed().as_secs_f64());
        s
    })
}

fn heart() -> &'static Heart {
    static H: OnceLock<Heart> = OnceLock::new();
    H.get_or_init(|| {
        let s = subject();
        let t = Instant::now();
        let h = s.voxelise(1.5).expect("DTI004 voxelises");
        eprintln!(
            "DTI004 at 1.5 mm: {} cells, {:.1} ml, node spacing {:.2} mm, voxelised in {:.2} s",
            h.mesh.len(),
            h.myocardial_volume_ml,
            s.node_spacing_mm(),
            t.elapsed().as_secs_f64()
        );
        h
    })
}

#[test]
fn dti004_imports_with_electrodes_in_place() {
    let s = subject();
    assert_eq!(s.nodes_mm.len(), 36875);
    let h = heart();
    let e = h.electrodes.as_ref().expect("electrodes");
    let c = h.centre_mm;
    let rel = |el: Electrode| {
        let p = e.position(el);
        [p[0] - c[0], p[1] - c[1], p[2] - c[2]]
    };
    // V1-V4 anterior of the heart centre (y posterior), LA left of RA and of the heart.
    for v in [Electrode::V1, Electrode::V2, Electrode::V3, Electrode::V4] {
        assert!(rel(v)[1] < -30.0, "{v:?} {:?}", rel(v));
    }
    assert!(rel(Electrode::LA)[0] > 50.0 && rel(Electrode::RA)[0] < -50.0);
    assert!(
        rel(Electrode::V6)[0] > 80.0,
        "V6 lateral {:?}",
        rel(Electrode::V6)
    );
    assert!(rel(Electrode::LL)[2] < -150.0 && rel(Electrode::RL)[2] < -150.0);
    // The precordials run right to left.
    let xs: Vec<f64> = Electrode::PRECORDIAL.iter().map(|&v| rel(v)[0]).collect();
    assert!(xs.windows(2).all(|w| w[1] > w[0]), "{xs:?}");
    // Heart orientation: apex anterior, left, inferior.
    let apex = h.long_axis.map(|v| -v);
    assert!(apex[0] > 0.0 && apex[1] < 0.0 && apex[2] < 0.0, "{apex:?}");
    eprintln!(
        "DTI004 orientation: spin {:.1}, verticality {:.1}, tilt {:.1} deg; V6 offset {:?}",
        h.orientation.spin_deg,
        h.orientation.verticality_deg,
        h.orientation.tilt_deg,
        rel(Electrode::V6)
    );
}

#[test]
fn dti004_volume_is_stable_across_spacings_and_fields_are_valid() {
    let h = heart();
    let coarse = subject().voxelise(2.0).expect("2 mm");
    let r = coarse.myocardial_volume_ml / h.myocardial_volume_ml;
    assert!((r - 1.0).abs() < 0.04, "2 mm / 1.5 mm volume ratio {r}");
    assert!((60.0..400.0).contains(&h.myocardial_volume_ml));
    let m = &h.mesh;
    let dot = |a: [f32; 3], b: [f32; 3]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f32>();
    for c in 0..m.len() {
        assert!((dot(m.fibre[c], m.fibre[c]) - 1.0).abs() < 1e-5);
        assert!(dot(m.fibre[c], m.sheet[c]).abs() < 1e-5);
    }
    assert_eq!(h.activation_sites.len(), 5);
    assert!(h.uvc.tv.contains(&1.0));
}

#[test]
fn dti004_infarct_geometry_for_the_study_grid() {
    let mut h = heart().clone();
    let zone = infarct::apply(
        &mut h,
        &InfarctRequest::new(InfarctLocation::Anteroseptal, TissueStage::Infarct, 0.16),
    )
    .expect("zone");
    assert!((zone.affected_fraction - 0.16).abs() / 0.16 < 0.01);
    let base = h.electrodes.clone().expect("electrodes");
    let grid = base.study_grid(h.centre_mm, &h.orientation).expect("grid");
    assert_eq!(grid.len(), 43);
    for set in &grid {
        let g = electrodes::infarct_geometry(set, &zone, h.myocardial_volume_ml);
        for l in &g.leads {
            assert!(l.distance_mm > 0.0 && (0.0..=90.0).contains(&l.angle_deg));
            assert!(
                (l.distance_cardiac_lengths * h.cardiac_length_mm() - l.distance_mm).abs() < 1e-9
            );
        }
    }
    let g0 = electrodes::infarct_geometry(&grid[0], &zone, h.myocardial_volume_ml);
    // An anteroseptal infarct is closer to V2/V3 than to V6.
    assert!(g0.leads[1].distance_mm < g0.leads[5].distance_mm);
    eprintln!(
        "DTI004 AS baseline: {:?}",
        g0.leads.map(|l| (l.distance_cardiac_lengths, l.angle_deg))
    );
}

/// Small synthetic inputs for the refusal tests.
struct Mini {
    texts: Vec<String>,
}

impl Mini {
    fn new() -> Self {
        let nodes = "0,0,0\n1,0,0\n0,1,0\n0,0,1\n1,1,1\n";
        let vec = "1,0,0\n1,0,0\n1,0,0\n1,0,0\n1,0,0\n";
        let sheet = "0,1,0\n0,1,0\n0,1,0\n0,1,0\n0,1,0\n";
        let sc = "0.5\n0.5\n0.5\n0.5\n0.5\n";
        let e: String = (0..10).map(|i| format!("{i},0,0\n")).collect();
        let texts = vec![
            nodes.into(),
            vec.into(),
            sheet.into(),
            "0,0,1\n0,0,1\n0,0,1\n0,0,1\n0,0,1\n".into(),
            sc.into(),
            sc.into(),
            sc.into(),
            "0\n0\n0\n1\n1\n".into(),
            "0\n1\n".into(),
            "3\n4\n".into(),
            e,
        ];
        Self { texts }
    }

    fn with(mut self, k: usize, text: &str) -> Self {
        self.texts[k] = text.to_owned();
        self
    }

    fn parse(&self) -> Result<Dti004, cardiotwin_anatomy::ParseError> {
        let t = |k: usize| self.texts[k].as_str();
        Dti004::parse(&Dti004Sources {
            xyz: t(0),
            fibre: t(1),
            sheet: t(2),
            normal: t(3),
            ab: t(4),
            tm: t(5),
            rt: t(6),
            tv: t(7),
            lv_endo: t(8),
            rv_endo: t(9),
            electrodes: t(10),
        })
    }
}

#[test]
fn broken_dti_inputs_are_refused_with_file_line_and_reason() {
    assert!(Mini::new().parse().is_ok());
    let cases: Vec<(Mini, &str, &str)> = vec![
        (
            Mini::new().with(0, "0,0,0\n1,0\n"),
            FILE_NAMES[0],
            "line 2, field 2",
        ),
        (
            Mini::new().with(0, "0,0,0\n1,x,0\n"),
            FILE_NAMES[0],
            "not a number",
        ),
        (
            Mini::new().with(1, "1,0,0\n1,0,0\n"),
            FILE_NAMES[1],
            "2 rows",
        ),
        (
            Mini::new().with(5, "0.5\n0.5\n0.5\n0.5\n1.5\n"),
            FILE_NAMES[5],
            "outside [0, 1]",
        ),
        (
            Mini::new().with(8, "0\n9\n"),
            FILE_NAMES[8],
            "not a node index",
        ),
        (
            Mini::new().with(10, "1,2,3\n"),
            FILE_NAMES[10],
            "1 electrode rows",
        ),
        (
            Mini::new().with(4, "0.5\n0.5\n0.5\n0.5\nNaN\n"),
            FILE_NAMES[4],
            "not finite",
        ),
        (
            Mini::new().with(2, "0,1,0,4\n"),
            FILE_NAMES[2],
            "found more",
        ),
    ];
    for (mini, file, needle) in cases {
        let err = mini.parse().expect_err("must be refused");
        let msg = err.to_string();
        assert_eq!(err.file, file);
        assert!(msg.contains(needle), "`{msg}` lacks `{needle}`");
    }
    // A missing directory names the path.
    match Dti004::from_dir(&data_dir().join("nope")) {
        Err(AnatomyError::Io { path, .. }) => assert!(path.ends_with(FILE_NAMES[0])),
        other => panic!("expected an I/O error, got {other:?}"),
    }
}

/// A synthetic "tetrahedral mesh node" cloud of a thick spherical shell (radii 20 and 30 mm):
/// nodes on both surfaces and on interior spheres, about 1.4 mm apart, as in DTI004.
fn shell_cloud() -> Dti004 {
    let (r_in, r_out, s) = (20.0f64, 30.0f64, 1.4f64);
    let layers = ((r_out - r_in) / s).round() as usize;
    let mut nodes = Vec::new();
    let mut lv_endo = Vec::new();
    let mut rv_endo = Vec::new();
    for l in 0..=layers {
        let r = r_in + (r_out - r_in) * l as f64 / layers as f64;
        let n = (4.0 * std::f64::consts::PI * r * r / (s * s)).round() as usize;
        let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
        for i in 0..n {
            let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
            let rho = (1.0 - z * z).sqrt();
            let th = golden * i as f64;
            let p = [r * rho * th.cos(), r * rho * th.sin(), r * z];
            if l == 0 {
                if p[0] > 0.0 {
                    lv_endo.push(nodes.len() as u32)
                } else {
                    rv_endo.push(nodes.len() as u32)
                }
            }
            nodes.push(p);
        }
    }
    let n = nodes.len();
    let tm: Vec<f64> = nodes
        .iter()
        .map(|p| (r_out - p.iter().map(|v| v * v).sum::<f64>().sqrt()) / (r_out - r_in))
        .collect();
    Dti004 {
        fibre: vec![[1.0, 0.0, 0.0]; n],
        sheet: vec![[0.0, 1.0, 0.0]; n],
        normal: vec![[0.0, 0.0, 1.0]; n],
        ab: nodes
            .iter()
            .map(|p| (p[2] + r_out) / (2.0 * r_out))
            .collect(),
        tm: tm.iter().map(|t| t.clamp(0.0, 1.0)).collect(),
        rt: nodes
            .iter()
            .map(|p| p[1].atan2(p[0]).rem_euclid(std::f64::consts::TAU) / std::f64::consts::TAU)
            .collect(),
        tv: nodes
            .iter()
            .map(|p| if p[0] < 0.0 { 1.0 } else { 0.0 })
            .collect(),
        nodes_mm: nodes,
        lv_endo,
        rv_endo,
        electrodes_file_order_mm: [[0.0; 3]; 10],
    }
}

#[test]
fn point_cloud_inside_test_is_unbiased_on_a_spherical_shell() {
    let cloud = shell_cloud();
    let exact = 4.0 / 3.0 * std::f64::consts::PI * (30f64.powi(3) - 20f64.powi(3)) / 1000.0;
    for h in [1.0, 1.5, 2.0] {
        let heart = cloud.voxelise(h).expect("shell voxelises");
        let v = heart.myocardial_volume_ml;
        eprintln!("shell at {h} mm: {v:.2} ml vs {exact:.2} ml");
        assert!((v - exact).abs() / exact < 0.02, "{h} mm: {v} vs {exact}");
    }
}

#[test]
fn dti004_clinical_qrs_reads_as_eight_leads_and_broken_files_are_named() {
    use cardiotwin_anatomy::dti::{CLINICAL_LEADS, ClinicalEcg};
    let ecg = ClinicalEcg::read_qrs(&data_dir()).expect("the shipped clinical QRS parses");
    let names: Vec<&str> = ecg.leads.iter().map(|(l, _)| *l).collect();
    assert_eq!(names, CLINICAL_LEADS);
    assert!(ecg.leads.iter().all(|(_, v)| v.len() == 89));
    // The subject's R-dominant V6 and S-dominant V1 (its clinical record).
    let peak = |l: &str| {
        ecg.lead(l)
            .expect("the lead is there")
            .iter()
            .fold(0.0_f64, |m, &v| if v.abs() > m.abs() { v } else { m })
    };
    assert!(peak("V6") > 0.0 && peak("V1") < 0.0);

    let e = ClinicalEcg::parse("q.csv", "1,2,3\n4,5,6\n").expect_err("refused");
    assert!(e.reason.contains("2 rows"), "{e:?}");
    let e = ClinicalEcg::parse("q.csv", "1,2,3\n4,x,6\n").expect_err("refused");
    assert_eq!(
        (e.file.as_str(), e.location.as_str()),
        ("q.csv", "line 2, field 2")
    );
    let e = ClinicalEcg::parse("q.csv", "1,2,3\n4,5\n").expect_err("refused");
    assert!(e.reason.contains("truncated"), "{e:?}");
    assert!(ClinicalEcg::parse("q.csv", "\n\n").is_err());
    let missing = ClinicalEcg::read_qrs(std::path::Path::new("/nonexistent")).expect_err("refused");
    assert!(missing.to_string().contains("DTI004_clinical_qrs_ecg.csv"));
}
