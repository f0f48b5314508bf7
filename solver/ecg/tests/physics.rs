//! Physics checks of the pseudo-ECG against closed forms and known signs (docs/science.md 3-4).
//!
//! Frame: mm, x toward the patient's left, y posterior, z superior; Vm in mV; S/m.

use std::f64::consts::PI;

use cardiotwin_ecg::{
    ELECTRODES_PER_SET, EcgScale, Electrode, ElectrodeSet, Lead, LeadFieldMatrix, lead_field_row,
};
use cardiotwin_solver::{Conductivity, VoxelMesh};

const REST_MV: f64 = -85.0;
const PLATEAU_MV: f64 = 20.0;
const DELTA_MV: f64 = PLATEAU_MV - REST_MV;

/// Niederer conductivities: fibres along x, so a front whose normal is x sees sigma_f.
const COND: Conductivity = Conductivity::NIEDERER_2011;

/// A slab of `nx x ny x nz` cells at `h` mm with a plane front between cells `i0 - 1` and `i0`:
/// activated (plateau) for i < i0, resting beyond. Returns the mesh, Vm, and the front's x (mm).
fn slab_with_front(h: f64, dims: [u32; 3], i0: u32) -> (VoxelMesh, Vec<f64>, f64) {
    let mesh = VoxelMesh::cuboid(h, dims).expect("valid slab");
    let vm = mesh
        .ijk
        .iter()
        .map(|p| if p[0] < i0 { PLATEAU_MV } else { REST_MV })
        .collect();
    (mesh, vm, (f64::from(i0) - 0.5) * h)
}

fn potential(mesh: &VoxelMesh, vm: &[f64], electrode_mm: [f64; 3], scale: EcgScale) -> f64 {
    let w = lead_field_row(mesh, COND, electrode_mm, scale).expect("electrode outside");
    w.iter().zip(vm).map(|(a, b)| a * b).sum()
}

/// Solid angle of an `a x b` rectangle seen from distance `d` on its central normal.
fn rectangle_solid_angle(a: f64, b: f64, d: f64) -> f64 {
    4.0 * (a * b / ((a * a + 4.0 * d * d) * (b * b + 4.0 * d * d)).sqrt()).asin()
}

/// A uniform activation front is a uniform double layer of strength sigma_f * dVm, so the
/// pseudo-ECG on its resting side is sigma_f dVm Omega / (4 pi sigma_b) (the solid-angle
/// theorem), Omega the solid angle the front subtends.
///
/// Tolerance from the discretisation: the discrete front is two cell layers at +-h/2 of the
/// plane, each with half the jump, summed by the midpoint rule laterally. With f = d/r^3,
/// which is harmonic, the leading errors are +(h^2/8) f_dd from averaging the two layers and
/// -(h^2/24)(f_yy + f_zz) = +(h^2/24) f_dd from the lateral midpoint rule, so the error is
/// sigma_f dVm/(4 pi sigma_b) * (h^2/6) * d^2 Omega/dd^2 + O(h^4). The test requires the
/// measured error to be that leading term within 10% (the O(h^4) rest), and halving h to
/// divide the error by about four.
#[test]
fn uniform_front_in_slab_matches_solid_angle_of_double_layer() {
    let sigma_b = 0.2;
    let scale = EcgScale::Physical {
        sigma_b_s_per_m: sigma_b,
    };
    let side_mm = 10.0;
    let d = 5.0;
    let exact = COND.fibre_s_per_m * DELTA_MV * rectangle_solid_angle(side_mm, side_mm, d)
        / (4.0 * PI * sigma_b);
    // Units: (S/m) mV sr / (S/m) = mV. With Omega = 2 pi / 3 here: 0.1334 * 105 / 6 / 0.2.
    assert!(
        (exact - 0.133_417_7 * 105.0 / 6.0 / 0.2).abs() < 1e-9,
        "Omega = 2 pi/3 at d = a/2"
    );
    let dd = 1e-3;
    let omega_dd = (rectangle_solid_angle(side_mm, side_mm, d + dd)
        - 2.0 * rectangle_solid_angle(side_mm, side_mm, d)
        + rectangle_solid_angle(side_mm, side_mm, d - dd))
        / (dd * dd);
    let mut errors = Vec::new();
    for h in [0.5, 0.25] {
        let n = (side_mm / h).round() as u32;
        let (mesh, vm, x_front) = slab_with_front(h, [6, n, n], 3);
        let centre = (f64::from(n) - 1.0) * h / 2.0;
        let got = potential(&mesh, &vm, [x_front + d, centre, centre], scale);
        let leading = COND.fibre_s_per_m * DELTA_MV / (4.0 * PI * sigma_b) * h * h / 6.0 * omega_dd;
        let err = got - exact;
        assert!(
            (err / leading - 1.0).abs() <= 0.1,
            "h = {h}: {got} mV vs exact {exact} mV, error {err} mV, predicted {leading} mV"
        );
        errors.push(err);
    }
    let ratio = errors[0] / errors[1];
    assert!(
        (3.0..5.0).contains(&ratio),
        "second-order convergence: error ratio {ratio}"
    );
}

/// Far from the front the double layer is a point dipole p = -Integral sigma grad(Vm) dV =
/// sigma_f dVm A x_hat, and phi = p . r / (4 pi sigma_b r^3). The first correction of a
/// source of half-width L at distance R is of relative size (L/R)^2 (the first-order term
/// vanishes by the rectangle's symmetry about its centre; the second moment of the rectangle
/// is L^2/3 per unit area and the second derivatives of the dipole kernel are at most about
/// 7.5/R^2 of its on-axis value), so the test allows 3 (L/R)^2 of the on-axis dipole potential
/// p/(4 pi sigma_b R^2), L the half-diagonal of the front.
#[test]
fn far_field_matches_point_dipole() {
    let sigma_b = EcgScale::DEFAULT_SIGMA_B_S_PER_M;
    let scale = EcgScale::default();
    let h = 0.5;
    let (mesh, vm, x_front) = slab_with_front(h, [6, 20, 16], 3);
    let area_mm2 = 20.0 * 16.0 * h * h;
    let centre = [x_front, 9.5 * h, 7.5 * h];
    let half_diagonal = 0.5 * ((20.0 * h).powi(2) + (16.0 * h).powi(2)).sqrt();
    let p = COND.fibre_s_per_m * DELTA_MV * area_mm2; // along +x, (S/m) mV mm^2
    for (dir, radius) in [
        ([1.0, 0.5, 0.3], 150.0),
        ([-0.4, 1.0, -0.7], 200.0),
        ([0.8, -0.2, 0.9], 120.0),
    ] {
        let norm: f64 = dir[0] * dir[0] + dir[1] * dir[1] + dir[2] * dir[2];
        let u: [f64; 3] = std::array::from_fn(|a| dir[a] / norm.sqrt());
        let e: [f64; 3] = std::array::from_fn(|a| centre[a] + radius * u[a]);
        let on_axis = p / (4.0 * PI * sigma_b * radius * radius);
        let dipole = on_axis * u[0];
        let got = potential(&mesh, &vm, e, scale);
        let tol = 3.0 * (half_diagonal / radius).powi(2) * on_axis;
        assert!(
            (got - dipole).abs() <= tol,
            "at {e:?}: {got} mV vs dipole {dipole} mV"
        );
        // The physical order of magnitude: tens of microvolts for a 40 mm^2 front at 15 cm.
        assert!(dipole.abs() > 1e-3 && dipole.abs() < 1.0);
    }
}

/// A front moving toward an electrode gives a positive deflection; the electrode it moves away
/// from sees a negative one. Activation time t = x / v with the step from rest to plateau.
#[test]
fn front_moving_toward_electrode_gives_positive_deflection() {
    let h = 0.5;
    let mesh = VoxelMesh::cuboid(h, [40, 12, 6]).expect("slab 20 x 6 x 3 mm");
    let speed_mm_per_ms = 0.5;
    let ahead = [20.0 + 60.0, 3.0, 1.5];
    let behind = [-60.0, 3.0, 1.5];
    let scale = EcgScale::default();
    let w_ahead = lead_field_row(&mesh, COND, ahead, scale).expect("outside");
    let w_behind = lead_field_row(&mesh, COND, behind, scale).expect("outside");
    for t_ms in (4..36).map(f64::from) {
        let vm: Vec<f64> = (0..mesh.len())
            .map(|c| {
                if mesh.centre_mm(c)[0] / speed_mm_per_ms <= t_ms {
                    PLATEAU_MV
                } else {
                    REST_MV
                }
            })
            .collect();
        let a: f64 = w_ahead.iter().zip(&vm).map(|(w, v)| w * v).sum();
        let b: f64 = w_behind.iter().zip(&vm).map(|(w, v)| w * v).sum();
        assert!(
            a > 0.0,
            "t = {t_ms} ms: electrode ahead of the front sees {a} mV"
        );
        assert!(
            b < 0.0,
            "t = {t_ms} ms: electrode behind the front sees {b} mV"
        );
    }
}

/// Lengths cancel: scaling the whole geometry (mesh and electrodes) by 2 leaves the potential
/// of a step front unchanged (it depends on the solid angle only), while it is linear in
/// sigma_i and inverse in sigma_b.
#[test]
fn units_lengths_cancel_and_conductivities_scale_as_stated() {
    let (m1, vm1, x1) = slab_with_front(0.5, [6, 12, 10], 3);
    let (m2, vm2, x2) = slab_with_front(1.0, [6, 12, 10], 3);
    let e1 = [x1 + 7.0, 2.0, -3.0];
    let e2 = [x2 + 14.0, 4.0, -6.0];
    let p1 = potential(&m1, &vm1, e1, EcgScale::default());
    let p2 = potential(&m2, &vm2, e2, EcgScale::default());
    assert!((p1 - p2).abs() <= 1e-12 * p1.abs(), "{p1} vs {p2}");
    let half_sigma_b = potential(
        &m1,
        &vm1,
        e1,
        EcgScale::Physical {
            sigma_b_s_per_m: 0.1,
        },
    );
    assert!((half_sigma_b - 2.0 * p1).abs() <= 1e-12 * p1.abs());
    let mut doubled = m1.clone();
    doubled
        .conductivity_multiplier
        .iter_mut()
        .for_each(|s| *s = 2.0);
    let w = lead_field_row(&doubled, COND, e1, EcgScale::default()).expect("outside");
    let p_doubled: f64 = w.iter().zip(&vm1).map(|(a, b)| a * b).sum();
    assert!((p_doubled - 2.0 * p1).abs() <= 1e-12 * p1.abs());
    // Empirical scale: factor x the unnormalised integral, i.e. 0.0392 * 4 pi * 0.2 * phi.
    let paper = potential(&m1, &vm1, e1, EcgScale::PAPER);
    assert!((paper - 0.0392 * 4.0 * PI * 0.2 * p1).abs() <= 1e-12 * paper.abs());
}

/// A left-ventricle-like cup: a hollow half-ellipsoid, truncated at the base, long axis from
/// base (right, posterior, superior) to apex (left, anterior, inferior).
struct Cup {
    mesh: VoxelMesh,
    /// Activation time (ms) of each cell: apex first along the endocardium (Purkinje-like fast
    /// layer), then endocardium to epicardium through the wall.
    activation_ms: Vec<f64>,
}

fn cup() -> Cup {
    let h = 1.0;
    let (a_endo, c_endo) = (18.0, 36.0); // short and long semi-axes of the cavity, mm
    let q_epi: f64 = 1.45; // epicardium = cavity scaled by q: wall 8 mm at the sides
    let base_cut = 0.3 * c_endo; // base plane, above the centre on the long axis
    let apex_dir = {
        let d = [0.6_f64, -0.4, -0.6];
        let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        [d[0] / n, d[1] / n, d[2] / n]
    };
    let up = [-apex_dir[0], -apex_dir[1], -apex_dir[2]]; // local z': toward the base
    // Two axes perpendicular to it.
    let e1 = {
        let t = [0.0, 0.0, 1.0];
        let dot = t[0] * up[0] + t[1] * up[1] + t[2] * up[2];
        let v = [t[0] - dot * up[0], t[1] - dot * up[1], t[2] - dot * up[2]];
        let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        [v[0] / n, v[1] / n, v[2] / n]
    };
    let e2 = [
        up[1] * e1[2] - up[2] * e1[1],
        up[2] * e1[0] - up[0] * e1[2],
        up[0] * e1[1] - up[1] * e1[0],
    ];
    let extent = q_epi * c_endo + 2.0;
    let n = (2.0 * extent / h).ceil() as u32;
    let origin = [-extent; 3];
    let mut ijk = Vec::new();
    let mut local = Vec::new();
    for k in 0..n {
        for j in 0..n {
            for i in 0..n {
                let x = [
                    origin[0] + h * f64::from(i),
                    origin[1] + h * f64::from(j),
                    origin[2] + h * f64::from(k),
                ];
                let dot = |v: [f64; 3]| x[0] * v[0] + x[1] * v[1] + x[2] * v[2];
                let (lx, ly, lz) = (dot(e1), dot(e2), dot(up));
                let q =
                    ((lx * lx + ly * ly) / (a_endo * a_endo) + lz * lz / (c_endo * c_endo)).sqrt();
                if (1.0..=q_epi).contains(&q) && lz <= base_cut {
                    ijk.push([i, j, k]);
                    local.push((lx, ly, lz, q));
                }
            }
        }
    }
    let mut mesh = VoxelMesh::from_active_cells(h, origin, [n; 3], ijk).expect("valid cup");
    // Circumferential fibres (about the long axis), sheets transmural-ish, normals along it.
    for (c, &(lx, ly, _, _)) in local.iter().enumerate() {
        let r = (lx * lx + ly * ly).sqrt().max(1e-9);
        let (cx, cy) = (-ly / r, lx / r);
        let f: [f64; 3] = std::array::from_fn(|a| cx * e1[a] + cy * e2[a]);
        let s: [f64; 3] = std::array::from_fn(|a| (lx / r) * e1[a] + (ly / r) * e2[a]);
        mesh.fibre[c] = f.map(|v| v as f32);
        mesh.sheet[c] = s.map(|v| v as f32);
        mesh.normal[c] = up.map(|v| v as f32);
    }
    // Endocardial sweep from the apex (lz = -c) to the base in 20 ms, then 25 ms through the
    // wall: the endocardium leads, as with the Purkinje network and the fast endocardial layer.
    let activation_ms = local
        .iter()
        .map(|&(_, _, lz, q)| {
            let along = ((lz / q + c_endo) / (base_cut + c_endo)).clamp(0.0, 1.0);
            let depth = (q - 1.0) / (q_epi - 1.0);
            20.0 * along + 25.0 * depth
        })
        .collect();
    Cup {
        mesh,
        activation_ms,
    }
}

/// Electrodes in the heart-centred frame (x left, y posterior, z superior), mm; V6 and RL from
/// the supplement's Table 1 offsets (docs/science.md 3), the others at their usual torso sites.
fn standard_set() -> ElectrodeSet {
    let mut p = [[0.0; 3]; ELECTRODES_PER_SET];
    p[Electrode::RA.index()] = [-190.0, 0.0, 200.0];
    p[Electrode::LA.index()] = [190.0, 0.0, 200.0];
    p[Electrode::LL.index()] = [110.0, 0.0, -380.0];
    p[Electrode::RL.index()] = [-170.0, -50.0, -207.0];
    p[Electrode::V1.index()] = [-30.0, -110.0, 25.0];
    p[Electrode::V2.index()] = [25.0, -110.0, 25.0];
    p[Electrode::V3.index()] = [60.0, -105.0, 5.0];
    p[Electrode::V4.index()] = [90.0, -95.0, -15.0];
    p[Electrode::V5.index()] = [112.0, -45.0, -12.0];
    p[Electrode::V6.index()] = [116.0, 31.0, -7.0];
    ElectrodeSet::new(p)
}

/// Apex-first (endocardial) activation of the cup gives the normal QRS polarities: positive in
/// II, V5 and V6, negative in aVR (docs/science.md 4). "Positive QRS" = the largest-magnitude
/// deflection and the net area both positive.
#[test]
fn apex_first_activation_gives_positive_ii_v5_v6_and_negative_avr() {
    let Cup {
        mesh,
        activation_ms,
    } = cup();
    assert!(mesh.len() > 20_000, "cup has {} cells", mesh.len());
    let matrix = LeadFieldMatrix::build(&mesh, COND, vec![standard_set()], EcgScale::default())
        .expect("electrodes outside the heart");
    let mut potentials = vec![0.0; matrix.rows()];
    let mut traces: Vec<[f64; 12]> = Vec::new();
    // From 2 ms before the first cell activates to well after the last (45 ms).
    for t_ms in -2..=60 {
        let vm: Vec<f32> = activation_ms
            .iter()
            .map(|&ta| {
                if ta <= f64::from(t_ms) {
                    PLATEAU_MV as f32
                } else {
                    REST_MV as f32
                }
            })
            .collect();
        matrix.apply(&vm, &mut potentials).expect("lengths match");
        let leads = matrix.twelve_leads(&potentials).expect("lengths match");
        assert_eq!(leads[0].scale, EcgScale::default());
        traces.push(leads[0].values());
    }
    let summary = |lead: Lead| {
        let v: Vec<f64> = traces
            .iter()
            .map(|t| t[lead.index().expect("recorded")])
            .collect();
        let peak = v
            .iter()
            .copied()
            .fold(0.0_f64, |m, x| if x.abs() > m.abs() { x } else { m });
        (peak, v.iter().sum::<f64>())
    };
    for lead in [Lead::II, Lead::V5, Lead::V6] {
        let (peak, area) = summary(lead);
        assert!(
            peak > 0.0 && area > 0.0,
            "{}: peak {peak} mV, area {area} mV ms",
            lead.name()
        );
    }
    let (peak, area) = summary(Lead::AVR);
    assert!(
        peak < 0.0 && area < 0.0,
        "aVR: peak {peak} mV, area {area} mV ms"
    );
    // Before activation and after it is complete, Vm is uniform and every lead is flat (up to
    // the f32 rounding of the weights, 2^-24 of sum |w Vm|).
    let largest = traces.iter().flatten().fold(0.0_f64, |m, x| m.max(x.abs()));
    for t in [traces[0], traces[traces.len() - 1]] {
        for (lead, v) in t.iter().enumerate() {
            assert!(
                v.abs() <= 1e-4 * largest,
                "lead {} not flat: {v} mV",
                lead_name(lead)
            );
        }
    }
    for lead in cardiotwin_ecg::LEADS {
        eprintln!("{:>4}: peak {:+.4} mV", lead.name(), summary(lead).0);
    }
    // Physically sized for this small symmetric cup, whose transmural fronts see only the
    // cross-fibre conductivity and largely cancel: tens of microvolts, not volts or nanovolts.
    let (peak_ii, _) = summary(Lead::II);
    assert!(peak_ii > 1e-3 && peak_ii < 5.0, "II peak {peak_ii} mV");
}

fn lead_name(index: usize) -> &'static str {
    cardiotwin_ecg::LEADS[index].name()
}
