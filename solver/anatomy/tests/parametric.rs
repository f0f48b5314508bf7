//! Parametric hearts, cohort, tissue fields and infarct zones.

use cardiotwin_anatomy::TissueStage;
use cardiotwin_anatomy::infarct::{self, InfarctLocation, InfarctRequest};
use cardiotwin_anatomy::{
    Cohort, CohortGroup, EndocardialActivation, Heart, ParametricSpec, Region, Sex, TissueRules,
};
use cardiotwin_solver::{CellType, Zone};
use std::sync::OnceLock;

fn female_2mm() -> &'static Heart {
    static H: OnceLock<Heart> = OnceLock::new();
    H.get_or_init(|| {
        ParametricSpec::default_for(Sex::Female, 2.0)
            .build()
            .expect("female heart")
    })
}

fn male_15mm() -> &'static Heart {
    static H: OnceLock<Heart> = OnceLock::new();
    H.get_or_init(|| {
        ParametricSpec::default_for(Sex::Male, 1.5)
            .build()
            .expect("male heart")
    })
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b
}

#[test]
fn default_hearts_meet_requested_cavity_volume_and_wall_thickness() {
    for (sex, h) in [(Sex::Female, 2.0), (Sex::Male, 1.5)] {
        let spec = ParametricSpec::default_for(sex, h);
        let g = spec.geometry().expect("geometry");
        let total = spec.lv_cavity_ml + spec.rv_cavity_ml;
        let got = g.lv_cavity_ml() + g.rv_cavity_ml();
        assert!(rel(got, total) < 0.02, "{sex:?}: cavity {got} vs {total}");
        let wall = g.measured_lv_wall_mm();
        assert!(
            rel(wall, spec.lv_wall_mm) < 0.02,
            "{sex:?}: wall {wall} vs {}",
            spec.lv_wall_mm
        );
        let heart = if sex == Sex::Female {
            female_2mm()
        } else {
            male_15mm()
        };
        let voxel_cavity = heart
            .cavity_volume_ml
            .expect("parametric hearts count their cavities");
        assert!(
            rel(voxel_cavity, total) < 0.02,
            "{sex:?}: voxel cavity {voxel_cavity} vs {total}"
        );
        let analytic = g.myocardial_ml();
        assert!(
            rel(heart.myocardial_volume_ml, analytic) < 0.02,
            "{sex:?}: voxel myocardium {} vs shape {analytic}",
            heart.myocardial_volume_ml
        );
        eprintln!(
            "{sex:?} {h} mm: {} cells, myocardium {:.1} ml (shape {analytic:.1}), cavity {got:.1} ml, wall {wall:.2} mm",
            heart.mesh.len(),
            heart.myocardial_volume_ml
        );
    }
    assert!(female_2mm().myocardial_volume_ml < male_15mm().myocardial_volume_ml);
}

#[test]
fn lv_wall_tm_decreases_outward_and_the_voxel_wall_has_the_requested_thickness() {
    // The lateral LV wall (rt about 1/3) in a mid-ventricular band: its extent along cardiac X
    // is the wall thickness to within the voxel size and the band's slope, and tm falls from
    // endocardium to epicardium along it.
    let h = male_15mm();
    let spec = ParametricSpec::default_for(Sex::Male, 1.5);
    let x = cardiotwin_anatomy::math::column(&h.orientation.axes, 0);
    // Cells of the lateral LV wall near the equatorial plane of the cardiac frame.
    let sel: Vec<usize> = (0..h.mesh.len())
        .filter(|&c| {
            h.uvc.tv[c] == 0.0
                && (0.30..0.36).contains(&h.uvc.rt[c])
                && (0.6..0.7).contains(&h.uvc.ab[c])
        })
        .collect();
    assert!(sel.len() > 20);
    let proj = |c: usize, d: [f64; 3]| -> f64 {
        let p = h.mesh.centre_mm(c);
        (0..3).map(|a| (p[a] - h.centre_mm[a]) * d[a]).sum()
    };
    // tm decreases outward along X (monotone across the wall).
    let mut pts: Vec<(f64, f32)> = sel.iter().map(|&c| (proj(c, x), h.uvc.tm[c])).collect();
    pts.sort_by(|a, b| a.0.total_cmp(&b.0));
    let concordant = pts
        .windows(2)
        .filter(|w| w[1].0 - w[0].0 > 1.0)
        .filter(|w| w[1].1 <= w[0].1 + 0.05)
        .count();
    let pairs = pts.windows(2).filter(|w| w[1].0 - w[0].0 > 1.0).count();
    assert!(
        concordant * 10 >= pairs * 9,
        "tm not decreasing outward: {concordant}/{pairs}"
    );
    let span = pts.last().map(|p| p.0).unwrap_or(0.0) - pts.first().map(|p| p.0).unwrap_or(0.0);
    assert!(
        span > spec.lv_wall_mm - 2.0 * 1.5 && span < spec.lv_wall_mm + 3.0 * 1.5,
        "span {span}"
    );
}

#[test]
fn bad_specs_are_refused() {
    let mut s = ParametricSpec::default_for(Sex::Female, 0.0);
    assert!(matches!(
        s.build(),
        Err(cardiotwin_anatomy::AnatomyError::Parameter {
            name: "spacing_mm",
            ..
        })
    ));
    s.spacing_mm = 1.0;
    s.lv_wall_mm = f64::NAN;
    assert!(matches!(
        s.build(),
        Err(cardiotwin_anatomy::AnatomyError::Parameter {
            name: "lv_wall_mm",
            ..
        })
    ));
    s.lv_wall_mm = 5.0;
    s.spacing_mm = 0.1;
    assert!(matches!(
        s.build(),
        Err(cardiotwin_anatomy::AnatomyError::GridTooLarge { .. })
    ));
    s.spacing_mm = 1.0;
    s.target_myocardial_volume_ml = Some(11.0);
    assert!(
        s.build().is_err(),
        "a tiny myocardium cannot hold 5 mm walls around these cavities"
    );
}

#[test]
fn myocardial_volume_target_is_met_by_the_voxel_mesh() {
    let mut spec = ParametricSpec::default_for(Sex::Female, 2.0);
    spec.target_myocardial_volume_ml = Some(90.0);
    let heart = spec.build().expect("heart");
    assert!(
        rel(heart.myocardial_volume_ml, 90.0) < 0.02,
        "{}",
        heart.myocardial_volume_ml
    );
}

#[test]
fn coordinates_are_in_range_and_monotone() {
    let h = male_15mm();
    let u = &h.uvc;
    for c in 0..h.mesh.len() {
        for v in [u.ab[c], u.tm[c], u.rt[c], u.tv[c]] {
            assert!((0.0..=1.0).contains(&v), "cell {c}: {v}");
        }
        assert!(u.tv[c] == 0.0 || u.tv[c] == 1.0);
    }
    // ab increases along the long axis (apex to base): it is a function of the projection.
    let mut pairs: Vec<(f64, f32)> = (0..h.mesh.len())
        .map(|c| {
            let p = h.mesh.centre_mm(c);
            let d: f64 = (0..3)
                .map(|a| (p[a] - h.centre_mm[a]) * h.long_axis[a])
                .sum();
            (d, u.ab[c])
        })
        .collect();
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
    assert!(
        pairs.windows(2).all(|w| w[1].1 >= w[0].1 - 1e-5),
        "ab not monotone along the long axis"
    );
    // Both ventricles, septum with two endocardia, endocardium and epicardium present.
    assert!(u.tv.contains(&1.0) && u.tv.contains(&0.0));
    assert!(u.tm.iter().any(|&t| t > 0.95) && u.tm.iter().any(|&t| t < 0.05));
    // rt covers the whole circle: free wall below 2/3, septum above.
    assert!(u.rt.iter().any(|&r| r < 0.1) && u.rt.iter().any(|&r| r > 0.9));
}

#[test]
fn fibres_are_unit_and_orthogonal_to_sheets() {
    let m = &male_15mm().mesh;
    let dot = |a: [f32; 3], b: [f32; 3]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f32>();
    for c in 0..m.len() {
        assert!((dot(m.fibre[c], m.fibre[c]) - 1.0).abs() < 1e-5);
        assert!((dot(m.sheet[c], m.sheet[c]) - 1.0).abs() < 1e-5);
        assert!((dot(m.normal[c], m.normal[c]) - 1.0).abs() < 1e-5);
        assert!(dot(m.fibre[c], m.sheet[c]).abs() < 1e-5);
        assert!(
            dot(m.normal[c], m.sheet[c]).abs() < 1e-5 && dot(m.normal[c], m.fibre[c]).abs() < 1e-5
        );
    }
}

#[test]
fn tissue_rules_follow_the_coordinates() {
    let purkinje = male_15mm();
    // The default activation is a schedule: no fast layer.
    assert!(
        purkinje
            .mesh
            .conductivity_multiplier
            .iter()
            .all(|&s| s == 1.0)
    );
    let mut h = purkinje.clone();
    h.set_tissue_rules(&TissueRules {
        activation: EndocardialActivation::FastLayer,
        ..TissueRules::default()
    })
    .expect("fast layer");
    assert!(h.stimulus_schedule.is_none());
    let m = &h.mesh;
    for c in 0..m.len() {
        let tm = h.uvc.tm[c];
        let expect = if tm >= 0.7 {
            CellType::Endo
        } else if tm < 0.3 {
            CellType::Epi
        } else {
            CellType::Mid
        };
        assert_eq!(m.cell_type[c], expect);
        let surface = tm >= 0.5 && m.neighbours[c].contains(&cardiotwin_solver::NO_NEIGHBOUR);
        assert_eq!(
            m.conductivity_multiplier[c],
            if tm >= 0.82 || surface { 4.0 } else { 1.0 }
        );
        let ab = f64::from(h.uvc.ab[c]);
        assert!((f64::from(m.iks_scale[c]) - 2f64.powf(1.0 - 2.0 * ab)).abs() < 1e-5);
    }
    let fast = m
        .conductivity_multiplier
        .iter()
        .filter(|&&s| s == 4.0)
        .count() as f64
        / m.len() as f64;
    assert!((0.1..0.45).contains(&fast), "fast layer share {fast}");
}

#[test]
fn activation_sites_exist_on_the_right_endocardium() {
    for h in [female_2mm(), male_15mm()] {
        assert_eq!(h.activation_sites.len(), 5);
        for s in &h.activation_sites {
            // At least a 2.5-voxel radius of endocardium, so a site captures at 2 mm.
            assert!(
                s.cells.len() >= 8,
                "{}: {} cells",
                s.spec.name,
                s.cells.len()
            );
            for &c in &s.cells {
                assert!(h.uvc.tm[c as usize] >= 0.5);
                assert_eq!(h.uvc.tv[c as usize] >= 0.5, s.spec.tv >= 0.5);
            }
        }
    }
}

#[test]
fn the_purkinje_schedule_covers_both_endocardia_in_geodesic_order() {
    for h in [female_2mm(), male_15mm()] {
        let s = h.stimulus_schedule.as_ref().expect("schedule");
        assert_eq!(s.cells.len(), s.times_ms.len());
        let n = h.mesh.len() as f64;
        let share = s.cells.len() as f64 / n;
        assert!((0.1..0.6).contains(&share), "schedule share {share}");
        for side in [false, true] {
            let times: Vec<f32> = s
                .cells
                .iter()
                .zip(&s.times_ms)
                .filter(|(c, _)| (h.uvc.tv[**c as usize] >= 0.5) == side)
                .map(|(_, &t)| t)
                .collect();
            assert!(times.len() > 50, "{side}: {}", times.len());
            let max = times.iter().copied().fold(0.0, f32::max);
            // An endocardium of 10-15 cm^2 is covered at 1 m/s within tens of ms.
            assert!((8.0..100.0).contains(&max), "{side}: last {max} ms");
            assert!(times.iter().all(|&t| t >= 0.0));
        }
        // A root site's own cells fire at once; a cell 20 mm from every root fires >= 10 ms.
        let t_of = |c: u32| s.cells.iter().position(|&x| x == c).map(|i| s.times_ms[i]);
        let root = h.activation_sites[0].cells[0];
        assert!(t_of(root).is_none_or(|t| t < 1.0));
        for (&c, &t) in s.cells.iter().zip(&s.times_ms) {
            let p = h.mesh.centre_mm(c as usize);
            let nearest = h
                .activation_sites
                .iter()
                .map(|site| {
                    let q = site.centre_mm;
                    ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt()
                })
                .fold(f64::INFINITY, f64::min);
            // Geodesic distance is never shorter than the straight line (less a site radius).
            let radius = 2.5 * h.mesh.spacing_mm.max(1.2);
            assert!(
                f64::from(t) + 0.25 >= (nearest - radius) / 2.0,
                "cell {c} at {t} ms, {nearest:.1} mm from the nearest root"
            );
        }
        // The schedule reaches the base, as the paper's fast layer does.
        assert!(s.cells.iter().any(|&c| h.uvc.ab[c as usize] > 0.95));
    }
}

#[test]
fn a_purkinje_schedule_stops_at_its_max_ab() {
    let mut h = female_2mm().clone();
    let mut rules = h.tissue_rules;
    rules.activation = EndocardialActivation::Purkinje {
        speed_m_per_s: EndocardialActivation::PURKINJE_SPEED_M_PER_S,
        max_ab: 0.8,
    };
    h.set_tissue_rules(&rules).expect("rules");
    let s = h.stimulus_schedule.as_ref().expect("schedule");
    assert!(!s.cells.is_empty());
    assert!(s.cells.iter().all(|&c| h.uvc.ab[c as usize] <= 0.8));
}

#[test]
fn infarct_fraction_matches_request_in_both_locations() {
    let mut h = female_2mm().clone();
    for loc in [
        InfarctLocation::Anteroseptal,
        InfarctLocation::Inferolateral,
    ] {
        for frac in [0.05, 0.16, 0.25] {
            let z = infarct::apply(
                &mut h,
                &InfarctRequest::new(loc, TissueStage::Infarct, frac),
            )
            .expect("zone");
            assert!(
                rel(z.affected_fraction, frac) < 0.01,
                "{loc:?} {frac}: {}",
                z.affected_fraction
            );
            let affected = h.mesh.zone.iter().filter(|&&z| z != Zone::Healthy).count();
            assert_eq!(affected, z.core_cells.len() + z.border_cells.len());
            for &c in z.core_cells.iter().chain(&z.border_cells) {
                assert_eq!(h.mesh.conductivity_multiplier[c as usize], 0.5);
            }
            // Transmural: the zone reaches from endocardium to epicardium.
            let tms: Vec<f32> = z.core_cells.iter().map(|&c| h.uvc.tm[c as usize]).collect();
            assert!(tms.iter().any(|&t| t > 0.9) && tms.iter().any(|&t| t < 0.1));
            let n: f64 = z.normal.iter().map(|v| v * v).sum();
            assert!((n - 1.0).abs() < 1e-9);
        }
    }
    // Acute ischemia keeps conductivity, marks the zone.
    let z = infarct::apply(
        &mut h,
        &InfarctRequest::new(
            InfarctLocation::Anteroseptal,
            TissueStage::AcuteIschemia,
            0.16,
        ),
    )
    .expect("zone");
    assert!(
        z.border_cells
            .iter()
            .all(|&c| h.mesh.conductivity_multiplier[c as usize] >= 1.0)
    );
    assert!(
        infarct::apply(
            &mut h,
            &InfarctRequest::new(InfarctLocation::Anteroseptal, TissueStage::Infarct, 0.95)
        )
        .is_err()
    );
}

/// A healing infarct slows the Purkinje-like schedule through it (or leaves it out), acute
/// ischemia does not, and the healthy tissue's schedule is the heart's own either way.
#[test]
fn the_schedule_runs_slower_through_a_healing_infarct() {
    let own = female_2mm();
    let times = |h: &Heart| -> std::collections::HashMap<u32, f32> {
        let s = h.stimulus_schedule.as_ref().expect("schedule");
        s.cells
            .iter()
            .copied()
            .zip(s.times_ms.iter().copied())
            .collect()
    };
    let healthy = times(own);
    let with = |stage, fraction| {
        let mut h = own.clone();
        let req = InfarctRequest {
            purkinje_speed_fraction: fraction,
            ..InfarctRequest::new(InfarctLocation::Anteroseptal, stage, 0.16)
        };
        infarct::apply(&mut h, &req).expect("zone");
        let t = times(&h);
        (h, t)
    };
    let zone_of = |h: &Heart, c: u32| h.mesh.zone[c as usize] != Zone::Healthy;
    let (ischemic, t_ischemic) = with(TissueStage::AcuteIschemia, 0.43);
    assert_eq!(t_ischemic, healthy, "acute ischemia keeps the schedule");
    let (slowed, t_slowed) = with(
        TissueStage::Infarct,
        InfarctRequest::INFARCT_PURKINJE_SPEED_FRACTION,
    );
    let zone_cells: Vec<u32> = t_slowed
        .keys()
        .copied()
        .filter(|&c| zone_of(&slowed, c))
        .collect();
    assert!(
        zone_cells.len() > 20,
        "{} zone cells scheduled",
        zone_cells.len()
    );
    // Every zone cell fires later than in the healthy heart (or as early, at a root site), and
    // on average by several ms; no cell fires earlier anywhere.
    let delay: Vec<f32> = zone_cells
        .iter()
        .map(|c| t_slowed[c] - healthy[c])
        .collect();
    assert!(delay.iter().all(|&d| d >= 0.0));
    let mean = delay.iter().sum::<f32>() / delay.len() as f32;
    assert!(mean > 3.0, "mean delay in the zone {mean} ms");
    assert!(t_slowed.iter().all(|(c, t)| *t >= healthy[c]));
    // Left out: the zone's cells are not scheduled, the rest keep their healthy times.
    let (left_out, t_left_out) = with(TissueStage::Infarct, 0.0);
    assert!(t_left_out.keys().all(|&c| !zone_of(&left_out, c)));
    assert!(t_left_out.iter().all(|(c, t)| *t == healthy[c]));
    assert_eq!(t_left_out.len() + zone_cells.len(), healthy.len());
    assert!(ischemic.mesh.zone.iter().any(|&z| z != Zone::Healthy));
    // A fraction outside 0..1 is refused by name, the heart untouched.
    let mut h = own.clone();
    let bad = InfarctRequest {
        purkinje_speed_fraction: 1.5,
        ..InfarctRequest::new(InfarctLocation::Anteroseptal, TissueStage::Infarct, 0.16)
    };
    let e = infarct::apply(&mut h, &bad).expect_err("1.5").to_string();
    assert!(e.contains("purkinje_speed_fraction"), "{e}");
    assert!(h.mesh.zone.iter().all(|&z| z == Zone::Healthy));
}

#[test]
fn anteroseptal_zone_is_anterior_and_inferolateral_is_inferior_lateral() {
    let h = male_15mm();
    let a = infarct::locate(
        h,
        &InfarctRequest::new(InfarctLocation::Anteroseptal, TissueStage::Infarct, 0.16),
    )
    .expect("AS");
    let i = infarct::locate(
        h,
        &InfarctRequest::new(InfarctLocation::Inferolateral, TissueStage::Infarct, 0.16),
    )
    .expect("IL");
    // Torso frame: anterior is -y.
    assert!(
        a.centre_mm[1] < i.centre_mm[1],
        "AS {:?} IL {:?}",
        a.centre_mm,
        i.centre_mm
    );
    assert!(
        a.normal[1] < 0.0,
        "AS normal {:?} should point anteriorly",
        a.normal
    );
    assert!(i.centre_mm[2] < h.centre_mm[2] + 10.0);
    // LV territories: never the RV free wall. The anteroseptal zone is the anterior LV wall
    // (rt 1/2 to 2/3) and the anterior septum; the inferolateral one the LV free wall.
    for z in [&a, &i] {
        for &c in z.core_cells.iter().chain(&z.border_cells) {
            assert_ne!(h.uvc.region(c as usize), Region::RvFreeWall);
        }
    }
    let cells: Vec<usize> = a
        .core_cells
        .iter()
        .chain(&a.border_cells)
        .map(|&c| c as usize)
        .collect();
    let share = |f: &dyn Fn(usize) -> bool| {
        cells.iter().filter(|&&c| f(c)).count() as f64 / cells.len() as f64
    };
    let anterior_wall =
        share(&|c| h.uvc.region(c) == Region::LvFreeWall && (0.45..=0.67).contains(&h.uvc.rt[c]));
    let anterior_septum =
        share(&|c| h.uvc.region(c) == Region::Septum && (0.66..0.85).contains(&h.uvc.rt[c]));
    assert!(
        anterior_wall > 0.35 && anterior_septum > 0.2 && anterior_wall + anterior_septum > 0.8,
        "anterior wall {anterior_wall:.2}, anterior septum {anterior_septum:.2}"
    );
    assert!(
        i.core_cells
            .iter()
            .all(|&c| h.uvc.region(c as usize) == Region::LvFreeWall)
    );
}

#[test]
fn cohort_is_reproducible_and_matches_table_1() {
    let a = Cohort::generate(7, 10);
    let b = Cohort::generate(7, 10);
    assert_eq!(a, b);
    assert_ne!(a, Cohort::generate(8, 10));
    // Subject i does not depend on the group size.
    assert_eq!(Cohort::generate(7, 3).subjects[0], a.subjects[0]);
    let big = Cohort::generate(1, 400);
    for g in CohortGroup::ALL {
        let st = g.stats();
        let s: Vec<_> = big.subjects.iter().filter(|s| s.group == g).collect();
        let mean = |f: &dyn Fn(&&cardiotwin_anatomy::CohortSubject) -> f64| {
            s.iter().map(f).sum::<f64>() / s.len() as f64
        };
        assert!((mean(&|s| s.cavity_ml) - st.cavity_ml.0).abs() < 3.0 * st.cavity_ml.1 / 20.0);
        assert!(
            (mean(&|s| s.v6_offset_mm[2]) - st.v6_offset_mm[2].0).abs()
                < 3.0 * st.v6_offset_mm[2].1 / 20.0
        );
        assert!((mean(&|s| s.spin_deg) - st.spin_deg.0).abs() < 3.0 * st.spin_deg.1 / 20.0);
    }
    // A cohort subject builds, with its electrodes and the drawn orientation.
    let subj = &a.subjects[1];
    let heart = subj.heart(2.0).expect("subject heart");
    assert!((heart.orientation.spin_deg - subj.spin_deg).abs() < 1e-9);
    let e = heart.electrodes.as_ref().expect("electrodes");
    let v6 = e.positions_mm[9];
    for (k, v) in v6.iter().enumerate() {
        assert!((v - heart.centre_mm[k] - subj.v6_offset_mm[k]).abs() < 1e-9);
    }
}

#[test]
fn heart_serialises() {
    let json = serde_json::to_string(&female_2mm().activation_sites).expect("json");
    assert!(json.contains("lv_septal"));
    let small = ParametricSpec::default_for(Sex::Male, 3.0)
        .build()
        .expect("heart");
    let back: Heart =
        serde_json::from_str(&serde_json::to_string(&small).expect("json")).expect("parse");
    // serde_json's default float parsing is not always correctly rounded: compare structure
    // exactly and numbers to a few ulps.
    assert_eq!(back.mesh.ijk, small.mesh.ijk);
    assert_eq!(back.mesh.zone, small.mesh.zone);
    assert_eq!(back.activation_sites.len(), small.activation_sites.len());
    let close = |a: &[f32], b: &[f32]| {
        a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() <= 1e-6)
    };
    assert!(
        close(&back.uvc.tm, &small.uvc.tm) && close(&back.mesh.iks_scale, &small.mesh.iks_scale)
    );
    assert!((back.myocardial_volume_ml - small.myocardial_volume_ml).abs() < 1e-9);
    let stimulated = small.stimulus_cells();
    let cells = &stimulated.cells;
    assert_eq!(cells.len(), stimulated.times_ms.len());
    assert_eq!(cells.len(), stimulated.from_schedule.len());
    assert!(cells.windows(2).all(|w| w[0] < w[1]));
    // Root-site cells are told from the schedule's (the solver stimulates them differently).
    let roots: std::collections::BTreeSet<u32> = small
        .activation_sites
        .iter()
        .flat_map(|s| s.cells.iter().copied())
        .collect();
    for (c, &scheduled) in cells.iter().zip(&stimulated.from_schedule) {
        assert_eq!(scheduled, !roots.contains(c), "cell {c}");
    }
    assert!(!roots.is_empty() && stimulated.from_schedule.iter().any(|&s| s));
    assert_eq!(
        small.uvc.interleaved_tm_ab_rt_tv().len(),
        4 * small.mesh.len()
    );
}

#[test]
fn male_cohort_electrode_infarct_distances_are_near_supplement_table_4() {
    // Mean distance, in cardiac lengths, from V1..V6 to the infarct centre in healthy male
    // anatomies (supplement Table 4: SD 0.2-0.5). The parametric chain (heart, torso placement,
    // infarct) should land within 0.35 of each mean.
    use cardiotwin_anatomy::electrodes;
    let table4_as = [2.1, 1.6, 1.5, 1.7, 2.1, 2.7];
    let table4_il = [2.9, 2.4, 2.2, 2.2, 2.0, 2.1];
    let cohort = Cohort::generate(2025, 6);
    let subjects: Vec<_> = cohort
        .subjects
        .iter()
        .filter(|s| s.group == CohortGroup::HealthyMale)
        .collect();
    let mut sums = [[0.0; 6]; 2];
    for s in &subjects {
        let h = s.heart(2.5).expect("heart");
        let e = h.electrodes.clone().expect("electrodes");
        for (k, loc) in [
            InfarctLocation::Anteroseptal,
            InfarctLocation::Inferolateral,
        ]
        .into_iter()
        .enumerate()
        {
            let z = infarct::locate(&h, &InfarctRequest::new(loc, TissueStage::Infarct, 0.16))
                .expect("zone");
            let g = electrodes::infarct_geometry(&e, &z, h.myocardial_volume_ml);
            for (l, lead) in g.leads.iter().enumerate() {
                sums[k][l] += lead.distance_cardiac_lengths / subjects.len() as f64;
            }
        }
    }
    for (k, table) in [table4_as, table4_il].iter().enumerate() {
        for l in 0..6 {
            assert!(
                (sums[k][l] - table[l]).abs() < 0.35,
                "{} V{}: {:.2} vs {}",
                ["AS", "IL"][k],
                l + 1,
                sums[k][l],
                table[l]
            );
        }
    }
}

#[test]
fn matched_draws_share_their_deviates_across_groups() {
    let c = Cohort::generate_matched(1, 3);
    assert_eq!(c, Cohort::generate_matched(1, 3));
    let z = |s: &cardiotwin_anatomy::CohortSubject| {
        let st = s.group.stats();
        [
            (s.cavity_ml - st.cavity_ml.0) / st.cavity_ml.1,
            (s.v6_offset_mm[2] - st.v6_offset_mm[2].0) / st.v6_offset_mm[2].1,
            (s.spin_deg - st.spin_deg.0) / st.spin_deg.1,
        ]
    };
    for i in 1..=3 {
        let of = |g: CohortGroup| {
            c.subjects
                .iter()
                .find(|s| s.group == g && s.id.ends_with(&format!("-{i:02}")))
                .expect("subject")
        };
        let f = z(of(CohortGroup::HealthyFemale));
        for g in CohortGroup::ALL {
            let other = z(of(g));
            for k in 0..3 {
                assert!(
                    (f[k] - other[k]).abs() < 1e-12,
                    "{g:?} {i}: {f:?} vs {other:?}"
                );
            }
        }
    }
    // Independent draws do not share them.
    let ind = Cohort::generate(1, 1);
    assert_ne!(
        z(&ind.subjects[0])[0],
        z(&ind.subjects[1])[0],
        "independent groups"
    );
}
