//! The ten ECG electrodes, their standard placement, the 42 study transforms and the
//! electrode-infarct geometry the paper regresses on.
//!
//! Frame (docs/science.md section 2): torso x toward the patient's left, y posterior, z superior, mm,
//! right-handed; electrode positions are absolute in the heart's frame (the frame of its cell
//! centres), so offsets "from the heart centre" are added to [`crate::Heart::centre_mm`].

use crate::infarct::InfarctZone;
use crate::math::{self, Mat3, Vec3};
use crate::{AnatomyError, CardiacOrientation};
use serde::{Deserialize, Serialize};

/// The ten electrodes, in the order of [`ElectrodeSet::positions_mm`]: the ECG crate's, so a
/// placement made here indexes its lead fields without a translation.
pub use cardiotwin_ecg::Electrode;

/// A change of the heart's position and orientation relative to the torso (paper Methods):
/// the heart moves by `translation_mm` and its Euler angles change by the three increments.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Transform {
    pub name: String,
    pub translation_mm: Vec3,
    pub spin_deg: f64,
    pub verticality_deg: f64,
    pub tilt_deg: f64,
}

impl Transform {
    pub fn identity() -> Self {
        Self {
            name: "baseline".to_owned(),
            translation_mm: [0.0; 3],
            spin_deg: 0.0,
            verticality_deg: 0.0,
            tilt_deg: 0.0,
        }
    }

    /// A custom transform; refused if any number is not finite or an angle exceeds 180 deg.
    pub fn custom(
        name: &str,
        translation_mm: Vec3,
        spin_deg: f64,
        verticality_deg: f64,
        tilt_deg: f64,
    ) -> Result<Self, AnatomyError> {
        for v in translation_mm {
            AnatomyError::check_range("translation_mm", v, -500.0, 500.0, "|t| <= 500 mm")?;
        }
        for (n, v) in [
            ("spin_deg", spin_deg),
            ("verticality_deg", verticality_deg),
            ("tilt_deg", tilt_deg),
        ] {
            AnatomyError::check_range(n, v, -180.0, 180.0, "|angle| <= 180 deg")?;
        }
        Ok(Self {
            name: name.to_owned(),
            translation_mm,
            spin_deg,
            verticality_deg,
            tilt_deg,
        })
    }

    /// The rotation of the heart about its centre: with the heart's orientation
    /// `R0 = R(a, b, g)` (SM1.2 Euler angles), the transformed heart has `R(a + da, b + db,
    /// g + dg)` and this returns `R(a + da, b + db, g + dg) R0^T`. A pure spin is a rotation
    /// about torso z, a pure verticality change one about x' = Rz(a) x, a pure tilt one about
    /// the heart's long axis (docs/science.md section 2). Refused if an angle (its own or the
    /// orientation's) or the translation is not finite; for finite angles the determinant is +1
    /// (asserted: a product of rotations, never a reflection).
    pub fn rotation(&self, orientation: &CardiacOrientation) -> Result<Mat3, AnatomyError> {
        for (name, v) in [
            ("spin_deg", self.spin_deg),
            ("verticality_deg", self.verticality_deg),
            ("tilt_deg", self.tilt_deg),
            ("orientation.spin_deg", orientation.spin_deg),
            ("orientation.verticality_deg", orientation.verticality_deg),
            ("orientation.tilt_deg", orientation.tilt_deg),
        ] {
            AnatomyError::check_range(name, v, -720.0, 720.0, "angle must be finite")?;
        }
        for v in self.translation_mm {
            AnatomyError::check_range("translation_mm", v, -1e4, 1e4, "must be finite")?;
        }
        let r0 = math::euler_rotation(
            orientation.spin_deg,
            orientation.verticality_deg,
            orientation.tilt_deg,
        );
        let r1 = math::euler_rotation(
            orientation.spin_deg + self.spin_deg,
            orientation.verticality_deg + self.verticality_deg,
            orientation.tilt_deg + self.tilt_deg,
        );
        let r = math::mat_mul(&r1, &math::transpose(&r0));
        assert!(
            (math::det(&r) - 1.0).abs() < 1e-9,
            "transform rotation is not proper: det {}",
            math::det(&r)
        );
        Ok(r)
    }

    /// Moves a torso-fixed electrode into the transformed heart's frame:
    /// `e_heart = c + R^T (e_torso - c - t)`.
    pub fn apply(&self, e_torso: Vec3, centre_mm: Vec3, r: &Mat3) -> Vec3 {
        let rel = math::sub(math::sub(e_torso, centre_mm), self.translation_mm);
        math::add(centre_mm, math::mat_vec(&math::transpose(r), rel))
    }
}

/// The 42 transforms of the study (paper Methods, docs/science.md section 2), in the order of their
/// numbers 1..=42 (0 is the baseline): x translations -30..30 mm in 10 mm steps (6, no zero),
/// anterior (-y) 10, 20, 30 mm, posterior (+y) 5, 10, 15 mm, z translations -30..30 mm (6),
/// then spin, verticality and tilt -20..20 deg in 5 deg steps (8 each). Names like
/// "tx+10mm", "ty-20mm" (anterior), "spin-5deg".
pub fn study_transforms() -> Vec<Transform> {
    TransformGrid::study().build()
}

/// A grid of transforms that each change one parameter (the study's design); the control node
/// sends one of these for a custom grid. Zeros are skipped (the baseline is always set 0).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TransformGrid {
    /// Translations of the heart along torso x (left), y (posterior), z (superior), mm.
    pub tx_mm: Vec<f64>,
    pub ty_mm: Vec<f64>,
    pub tz_mm: Vec<f64>,
    /// Euler-angle increments, degrees.
    pub spin_deg: Vec<f64>,
    pub verticality_deg: Vec<f64>,
    pub tilt_deg: Vec<f64>,
}

impl TransformGrid {
    /// The paper's 42.
    pub fn study() -> Self {
        let t = vec![-30.0, -20.0, -10.0, 10.0, 20.0, 30.0];
        let a = vec![-20.0, -15.0, -10.0, -5.0, 5.0, 10.0, 15.0, 20.0];
        Self {
            tx_mm: t.clone(),
            ty_mm: vec![-30.0, -20.0, -10.0, 5.0, 10.0, 15.0],
            tz_mm: t,
            spin_deg: a.clone(),
            verticality_deg: a.clone(),
            tilt_deg: a,
        }
    }

    /// The transforms in order x, y, z, spin, verticality, tilt, each list in its given order;
    /// refused if a value is not finite or out of [`Transform::custom`]'s range.
    pub fn transforms(&self) -> Result<Vec<Transform>, AnatomyError> {
        for v in self.tx_mm.iter().chain(&self.ty_mm).chain(&self.tz_mm) {
            AnatomyError::check_range("translation_mm", *v, -500.0, 500.0, "|t| <= 500 mm")?;
        }
        for v in self
            .spin_deg
            .iter()
            .chain(&self.verticality_deg)
            .chain(&self.tilt_deg)
        {
            AnatomyError::check_range("angle_deg", *v, -180.0, 180.0, "|angle| <= 180 deg")?;
        }
        Ok(self.build())
    }

    fn build(&self) -> Vec<Transform> {
        let mut out = Vec::new();
        let t = |name: String, v: Vec3| Transform {
            name,
            translation_mm: v,
            ..Transform::identity()
        };
        for (axis, list) in [("x", &self.tx_mm), ("y", &self.ty_mm), ("z", &self.tz_mm)] {
            for &s in list.iter().filter(|v| **v != 0.0) {
                let mut v = [0.0; 3];
                v[match axis {
                    "x" => 0,
                    "y" => 1,
                    _ => 2,
                }] = s;
                out.push(t(format!("t{axis}{s:+}mm"), v));
            }
        }
        for (label, k, list) in [
            ("spin", 0, &self.spin_deg),
            ("vert", 1, &self.verticality_deg),
            ("tilt", 2, &self.tilt_deg),
        ] {
            for &a in list.iter().filter(|v| **v != 0.0) {
                let mut tr = Transform::identity();
                tr.name = format!("{label}{a:+}deg");
                match k {
                    0 => tr.spin_deg = a,
                    1 => tr.verticality_deg = a,
                    _ => tr.tilt_deg = a,
                }
                out.push(tr);
            }
        }
        out
    }
}

/// Ten electrode positions with the transform that produced them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ElectrodeSet {
    /// 0 = baseline, 1..=42 the study transforms, larger for custom grids.
    pub id: u32,
    pub name: String,
    pub transform: Transform,
    /// Positions in the order of [`Electrode::ALL`], mm.
    pub positions_mm: [[f64; 3]; 10],
}

impl ElectrodeSet {
    pub fn position(&self, e: Electrode) -> Vec3 {
        self.positions_mm[e.index()]
    }

    /// Wilson's central terminal as a point: the mean of RA, LA and LL.
    pub fn wct_mm(&self) -> Vec3 {
        let s = math::add(
            math::add(self.position(Electrode::RA), self.position(Electrode::LA)),
            self.position(Electrode::LL),
        );
        math::scale(s, 1.0 / 3.0)
    }

    /// Baseline set from given positions (e.g. a subject's own electrodes).
    pub fn baseline(name: &str, positions_mm: [[f64; 3]; 10]) -> Self {
        Self {
            id: 0,
            name: name.to_owned(),
            transform: Transform::identity(),
            positions_mm,
        }
    }

    /// Standard placement on a *parametric* torso from the two offsets supplement Table 1 gives
    /// (V6 and RL minus the heart centre; x lateral, y posterior, z superior, mm). Only those two
    /// are data; the rest follows the textbook placement rules on an elliptic chest:
    /// - midline half-way between V6 and RL in x (RL as far right of the midline as V6 is
    ///   left), chest half-width A = half their x distance, depth half-axis B = 0.83 A (the
    ///   ratio in DTI004, whose V1 lies 0.83 A in front of V6), mid-axillary plane at V6's y;
    /// - precordials on the ellipse (x_m + A sin p, y_6 - B cos p): V1 / V2 25 mm right / left of
    ///   the midline 30 mm above V6's level (4th intercostal space), V4 at p = 30 deg
    ///   (mid-clavicular), V5 at 60 deg (anterior axillary), V6 at 90 deg (mid-axillary), V4-V6
    ///   at V6's height, V3 half-way between V2 and V4;
    /// - LL mirrors RL about the midline; RA / LA infraclavicular (Mason-Likar):
    ///   x_m -/+ 0.75 A, 0.6 B anterior of the mid-axillary plane, 160 mm above V6.
    pub fn standard(heart_centre_mm: Vec3, v6_offset_mm: Vec3, rl_offset_mm: Vec3) -> Self {
        let [v6x, v6y, v6z] = v6_offset_mm;
        let x_m = 0.5 * (v6x + rl_offset_mm[0]);
        let a = (0.5 * (v6x - rl_offset_mm[0])).max(50.0);
        let b = 0.83 * a;
        let on_chest = |psi_rad: f64, z: f64| [x_m + a * psi_rad.sin(), v6y - b * psi_rad.cos(), z];
        let z12 = v6z + 30.0;
        let p1 = (-25.0 / a).asin();
        let p2 = (25.0 / a).asin();
        let p4 = 30f64.to_radians();
        let rel = [
            [x_m - 0.75 * a, v6y - 0.6 * b, v6z + 160.0],
            [x_m + 0.75 * a, v6y - 0.6 * b, v6z + 160.0],
            [
                2.0 * x_m - rl_offset_mm[0],
                rl_offset_mm[1],
                rl_offset_mm[2],
            ],
            rl_offset_mm,
            on_chest(p1, z12),
            on_chest(p2, z12),
            on_chest(0.5 * (p2 + p4), 0.5 * (z12 + v6z)),
            on_chest(p4, v6z),
            on_chest(60f64.to_radians(), v6z),
            v6_offset_mm,
        ];
        let positions_mm = rel.map(|r| math::add(heart_centre_mm, r));
        Self::baseline("standard", positions_mm)
    }

    /// This set moved by `t` relative to a heart with the given centre and orientation.
    pub fn transformed(
        &self,
        t: &Transform,
        id: u32,
        centre_mm: Vec3,
        orientation: &CardiacOrientation,
    ) -> Result<Self, AnatomyError> {
        let r = t.rotation(orientation)?;
        Ok(Self {
            id,
            name: t.name.clone(),
            transform: t.clone(),
            positions_mm: self.positions_mm.map(|e| t.apply(e, centre_mm, &r)),
        })
    }

    /// The 43 sets of the study: this (baseline, id 0) and the 42 transforms (ids 1..=42).
    pub fn study_grid(
        &self,
        centre_mm: Vec3,
        orientation: &CardiacOrientation,
    ) -> Result<Vec<Self>, AnatomyError> {
        self.grid(&study_transforms(), centre_mm, orientation)
    }

    /// Baseline plus a custom grid; transform `k` gets id `k + 1`.
    pub fn grid(
        &self,
        transforms: &[Transform],
        centre_mm: Vec3,
        orientation: &CardiacOrientation,
    ) -> Result<Vec<Self>, AnatomyError> {
        let mut base = self.clone();
        base.id = 0;
        std::iter::once(Ok(base))
            .chain(
                transforms
                    .iter()
                    .enumerate()
                    .map(|(k, t)| self.transformed(t, k as u32 + 1, centre_mm, orientation)),
            )
            .collect()
    }
}

/// Geometry of one precordial lead relative to an infarct.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LeadInfarctGeometry {
    pub electrode: Electrode,
    /// Electrode to infarct centre, mm.
    pub distance_mm: f64,
    /// The same over the cube root of the myocardial volume (the paper's "cardiac lengths").
    pub distance_cardiac_lengths: f64,
    /// Angle between the lead axis and the infarct normal, degrees in [0, 90]. The lead axis is
    /// the line from the exploring electrode to Wilson's central terminal taken as the mean
    /// position of RA, LA and LL (paper Methods); the normal is [`InfarctZone::normal`]. Both
    /// are lines, so the acute angle is reported (the paper's values all lie below 90).
    pub angle_deg: f64,
}

/// Per electrode set, the geometry the study regresses on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ElectrodeInfarctGeometry {
    pub set_id: u32,
    pub set_name: String,
    pub leads: [LeadInfarctGeometry; 6],
}

pub fn infarct_geometry(
    set: &ElectrodeSet,
    zone: &InfarctZone,
    myocardial_volume_ml: f64,
) -> ElectrodeInfarctGeometry {
    let length_mm = (myocardial_volume_ml * 1000.0).cbrt();
    let wct = set.wct_mm();
    let leads = Electrode::PRECORDIAL.map(|e| {
        let p = set.position(e);
        let distance_mm = math::norm(math::sub(p, zone.centre_mm));
        let axis = math::normalise(math::sub(wct, p)).unwrap_or([0.0, 0.0, 1.0]);
        let c = math::dot(axis, zone.normal).abs().clamp(0.0, 1.0);
        LeadInfarctGeometry {
            electrode: e,
            distance_mm,
            distance_cardiac_lengths: distance_mm / length_mm,
            angle_deg: c.acos().to_degrees(),
        }
    });
    ElectrodeInfarctGeometry {
        set_id: set.id,
        set_name: set.name.clone(),
        leads,
    }
}
