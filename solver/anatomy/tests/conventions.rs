//! The coordinates mean the same thing in every anatomy: checked against the real Cobiveco
//! coordinates that come with DTI004 (computed by Cobiveco itself), for the parametric heart
//! and the surface-derived coordinates of cobiveco-geo1.

use cardiotwin_anatomy::dti::Dti004;
use cardiotwin_anatomy::math;
use cardiotwin_anatomy::vtp::VtpSurface;
use cardiotwin_anatomy::{Heart, ParametricSpec, Sex};

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../data");

/// Mean position, in the cardiac frame (X right-to-left ventricle, Y toward the inferior wall,
/// Z apex to base), of the cells selected.
fn centroid(h: &Heart, keep: impl Fn(usize) -> bool) -> [f64; 3] {
    let (x, y, z) = (
        math::column(&h.orientation.axes, 0),
        math::column(&h.orientation.axes, 1),
        math::column(&h.orientation.axes, 2),
    );
    let mut s = [0.0; 3];
    let mut n = 0.0;
    for c in (0..h.mesh.len()).filter(|&c| keep(c)) {
        let p = math::sub(h.mesh.centre_mm(c), h.centre_mm);
        s = math::add(s, [math::dot(p, x), math::dot(p, y), math::dot(p, z)]);
        n += 1.0;
    }
    assert!(n > 10.0, "{}: too few cells selected", h.subject_id);
    math::scale(s, 1.0 / n)
}

fn check(h: &Heart) {
    let u = &h.uvc;
    let lv = |lo: f32, hi: f32| {
        move |c: usize| {
            u.tv[c] == 0.0 && (lo..hi).contains(&u.rt[c]) && (0.3..0.8).contains(&u.ab[c])
        }
    };
    let lateral = centroid(h, lv(0.25, 0.42));
    let septum = centroid(h, lv(0.75, 0.92));
    let inferior = centroid(h, lv(0.02, 0.2));
    let anterior = centroid(h, lv(0.48, 0.64));
    let id = &h.subject_id;
    assert!(
        lateral[0] > septum[0] + 10.0,
        "{id}: lateral {lateral:?} septum {septum:?}"
    );
    assert!(
        inferior[1] > anterior[1] + 10.0,
        "{id}: inferior {inferior:?} anterior {anterior:?}"
    );
    let rv = centroid(h, |c| u.tv[c] == 1.0);
    let lvc = centroid(h, |c| u.tv[c] == 0.0);
    assert!(rv[0] < lvc[0], "{id}: RV should lie at -X");
    let apex = centroid(h, |c| u.ab[c] < 0.15);
    let base = centroid(h, |c| u.ab[c] > 0.85);
    assert!(base[2] > apex[2] + 20.0, "{id}: ab runs apex to base");
    // Endocardium (tm near 1) lies closer to the cavity than the epicardium of the LV free wall.
    let endo = centroid(h, |c| lv(0.25, 0.42)(c) && u.tm[c] > 0.8);
    let epi = centroid(h, |c| lv(0.25, 0.42)(c) && u.tm[c] < 0.2);
    assert!(epi[0] > endo[0], "{id}: tm 1 at the endocardium");
}

#[test]
fn coordinate_conventions_agree_across_anatomies() {
    let dti = Dti004::from_dir(format!("{DATA}/dti004").as_ref())
        .expect("DTI004")
        .voxelise(2.0)
        .expect("voxels");
    check(&dti);
    check(
        &ParametricSpec::default_for(Sex::Male, 2.0)
            .build()
            .expect("parametric"),
    );
    let geo1 = VtpSurface::from_path(format!("{DATA}/cobiveco-geo1/heart.vtp").as_ref())
        .expect("vtp")
        .voxelise(2.0, 1.0)
        .expect("voxels");
    check(&geo1);
}

/// Mean helix angle (degrees) of the LV lateral-wall fibres with tm in `range`: the fibre's
/// angle from the circumferential direction `e_l x e_t` toward the long axis, with `e_t` the
/// outward direction from the LV axis (fibres are axes: folded into [-90, 90]).
fn mean_helix(h: &Heart, range: std::ops::Range<f32>) -> f64 {
    let u = &h.uvc;
    let z = h.long_axis;
    // Axis of the LV: centroid of the LV cells, along z.
    let lv: Vec<usize> = (0..h.mesh.len()).filter(|&c| u.tv[c] == 0.0).collect();
    let mut axis_pt = [0.0; 3];
    for &c in &lv {
        axis_pt = math::add(axis_pt, h.mesh.centre_mm(c));
    }
    let axis_pt = math::scale(axis_pt, 1.0 / lv.len() as f64);
    let mut sum = 0.0;
    let mut n = 0.0;
    for &c in &lv {
        if !(0.2..0.45).contains(&u.rt[c])
            || !(0.3..0.8).contains(&u.ab[c])
            || !range.contains(&u.tm[c])
        {
            continue;
        }
        let r = math::reject(math::sub(h.mesh.centre_mm(c), axis_pt), z);
        let Some(e_t) = math::normalise(r) else {
            continue;
        };
        let e_c = math::cross(z, e_t);
        let f = h.mesh.fibre[c].map(f64::from);
        let (fc, fl) = (math::dot(f, e_c), math::dot(f, z));
        let (fc, fl) = if fc < 0.0 { (-fc, -fl) } else { (fc, fl) };
        sum += fl.atan2(fc).to_degrees();
        n += 1.0;
    }
    sum / n
}

#[test]
fn rule_based_fibres_have_the_handedness_of_dti004s_fibres() {
    let dti = Dti004::from_dir(format!("{DATA}/dti004").as_ref())
        .expect("DTI004")
        .voxelise(2.0)
        .expect("voxels");
    let par = ParametricSpec::default_for(Sex::Male, 2.0)
        .build()
        .expect("parametric");
    let (d_endo, d_epi) = (mean_helix(&dti, 0.8..1.01), mean_helix(&dti, 0.0..0.2));
    let (p_endo, p_epi) = (mean_helix(&par, 0.8..1.01), mean_helix(&par, 0.0..0.2));
    eprintln!(
        "helix endo/epi: DTI004 {d_endo:.1} / {d_epi:.1} deg, parametric {p_endo:.1} / {p_epi:.1} deg"
    );
    assert!(p_endo > 30.0 && p_epi < -30.0);
    assert!(
        d_endo > d_epi,
        "DTI004's fibres rotate the same way from endo to epi"
    );
}
