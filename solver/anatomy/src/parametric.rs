//! A *parametric* biventricle: no patient data, only shapes sized from the cohort statistics of
//! the paper's supplement Table 1. Use it where a real anatomy is not needed (tests, CPU runs,
//! studies of size and position) and say so in results.
//!
//! Geometry, in a local cardiac frame (X right-to-left ventricle, Y = Z x X toward the inferior
//! wall, Z long axis apex to base, base plane z = 0, everything at z <= 0):
//! - LV cavity: half prolate spheroid, equatorial radius `a`, apex depth `c = aspect * a`;
//! - LV wall: points outside the cavity within `lv_wall_mm` of it (a true parallel surface, so
//!   the wall thickness is the same everywhere, normal to the surface);
//! - RV cavity: a second half spheroid centred at x = -d, minus the LV (cavity and wall), its
//!   offset `d` chosen so it meets the LV epicardium at +-120 degrees from the lateral wall at
//!   the base (the septum spans a third of the circumference, as in Cobiveco's rt);
//! - RV wall: within `rv_wall_mm` of the RV spheroid, outside it and outside the LV.
//!
//! The septum belongs to the LV wall; where it faces the RV cavity its inner half is LV and its
//! outer half RV (`tv`), and `tm` runs 1 -> 0 -> 1 across it as in Cobiveco.

use crate::electrodes::ElectrodeSet;
use crate::fields::{self, TissueRules};
use crate::math::{self, Mat3, Vec3};
use crate::{AnatomyError, CardiacOrientation, Heart, HeartSource, Sex, Uvc};
use cardiotwin_solver::VoxelMesh;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::f64::consts::{PI, TAU};

/// Largest bounding grid a heart may be voxelised into (about 1 GB of work arrays at most).
pub const MAX_GRID_VOXELS: u64 = 200_000_000;

/// The voxel grid of spacing `h` mm around `points` (mm), with a voxel of margin on every
/// side: its origin and dimensions. Every importer and resampler voxelises through this, so a
/// grid larger than [`MAX_GRID_VOXELS`] is refused the same way everywhere, before anything
/// is allocated.
pub(crate) fn voxel_grid(
    points: impl IntoIterator<Item = Vec3>,
    h: f64,
) -> Result<(Vec3, [u32; 3]), AnatomyError> {
    let (lo, hi) = math::bounding_box(points);
    let origin: Vec3 = std::array::from_fn(|a| ((lo[a] / h).floor() - 1.0) * h);
    let dims: [u32; 3] = std::array::from_fn(|a| ((hi[a] - origin[a]) / h).ceil() as u32 + 2);
    let total: u64 = dims.iter().map(|&d| u64::from(d)).product();
    if total > MAX_GRID_VOXELS {
        return Err(AnatomyError::GridTooLarge {
            cells: total,
            limit: MAX_GRID_VOXELS,
        });
    }
    Ok((origin, dims))
}

/// Everything that defines a parametric heart. Volumes are end-diastolic cavity volumes as in
/// supplement Table 1 ("total cavity volume" = LV + RV).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ParametricSpec {
    pub subject_id: String,
    pub sex: Sex,
    pub age_years: Option<f64>,
    /// Voxel edge, mm (0.5 for research, 1-2 on a CPU).
    pub spacing_mm: f64,
    pub lv_cavity_ml: f64,
    pub rv_cavity_ml: f64,
    /// LV wall thickness, normal to the wall, mm (Table 1 "global LV thickness").
    pub lv_wall_mm: f64,
    pub rv_wall_mm: f64,
    /// LV cavity apex depth over its equatorial radius.
    pub lv_aspect: f64,
    /// RV cavity depth over the LV's outer depth (the RV stops short of the apex).
    pub rv_length_ratio: f64,
    /// When set, both cavities are scaled by one factor (walls and shape kept) until the
    /// myocardial volume of the voxel mesh is this.
    pub target_myocardial_volume_ml: Option<f64>,
    /// Orientation in the torso (SM1.2 Euler angles, degrees).
    pub spin_deg: f64,
    pub verticality_deg: f64,
    pub tilt_deg: f64,
    /// Torso placement: V6 and RL minus the heart centre (x lateral, y posterior, z superior,
    /// mm), from which [`ElectrodeSet::standard`] places all ten electrodes.
    pub v6_offset_mm: Vec3,
    pub rl_offset_mm: Vec3,
}

impl ParametricSpec {
    /// Healthy defaults for one sex: Table 1 UK Biobank means (total cavity volume, LV
    /// thickness, orientation, V6 and RL offsets); the cavity is split 48% LV / 52% RV and the RV wall is 3 mm,
    /// typical end-diastolic values (not in the table).
    pub fn default_for(sex: Sex, spacing_mm: f64) -> Self {
        let g = match sex {
            Sex::Female => CohortGroup::HealthyFemale,
            Sex::Male => CohortGroup::HealthyMale,
        }
        .stats();
        Self {
            subject_id: format!("parametric-{}", sex_tag(sex)),
            sex,
            age_years: Some(g.age_years.0),
            spacing_mm,
            lv_cavity_ml: LV_SHARE * g.cavity_ml.0,
            rv_cavity_ml: (1.0 - LV_SHARE) * g.cavity_ml.0,
            lv_wall_mm: g.lv_wall_mm.0,
            rv_wall_mm: 3.0,
            lv_aspect: 2.0,
            rv_length_ratio: 0.85,
            target_myocardial_volume_ml: None,
            spin_deg: g.spin_deg.0,
            verticality_deg: g.verticality_deg.0,
            tilt_deg: g.tilt_deg.0,
            v6_offset_mm: g.v6_offset_mm.map(|m| m.0),
            rl_offset_mm: g.rl_offset_mm.map(|m| m.0),
        }
    }

    fn validate(&self) -> Result<(), AnatomyError> {
        AnatomyError::check_range("spacing_mm", self.spacing_mm, 0.1, 5.0, "must be 0.1..5 mm")?;
        AnatomyError::check_range(
            "lv_cavity_ml",
            self.lv_cavity_ml,
            10.0,
            1000.0,
            "10..1000 ml",
        )?;
        AnatomyError::check_range(
            "rv_cavity_ml",
            self.rv_cavity_ml,
            10.0,
            1000.0,
            "10..1000 ml",
        )?;
        AnatomyError::check_range("lv_wall_mm", self.lv_wall_mm, 1.0, 30.0, "1..30 mm")?;
        AnatomyError::check_range("rv_wall_mm", self.rv_wall_mm, 1.0, 15.0, "1..15 mm")?;
        AnatomyError::check_range("lv_aspect", self.lv_aspect, 1.0, 4.0, "1..4")?;
        AnatomyError::check_range("rv_length_ratio", self.rv_length_ratio, 0.3, 1.0, "0.3..1")?;
        if let Some(v) = self.target_myocardial_volume_ml {
            AnatomyError::check_range(
                "target_myocardial_volume_ml",
                v,
                10.0,
                2000.0,
                "10..2000 ml",
            )?;
        }
        for (name, v) in [
            ("spin_deg", self.spin_deg),
            ("verticality_deg", self.verticality_deg),
            ("tilt_deg", self.tilt_deg),
        ] {
            AnatomyError::check_range(name, v, -360.0, 360.0, "angle must be finite, |a| <= 360")?;
        }
        for v in self.v6_offset_mm.iter().chain(&self.rl_offset_mm) {
            AnatomyError::check_range(
                "electrode offset",
                *v,
                -1000.0,
                1000.0,
                "|offset| <= 1000 mm",
            )?;
        }
        Ok(())
    }

    /// Builds the voxel heart in the torso frame (heart oriented by the spec's Euler angles;
    /// the local base-plane centre at the origin), with the standard electrode placement of
    /// its offsets attached.
    pub fn build(&self) -> Result<Heart, AnatomyError> {
        self.validate()?;
        let mut geom = Geometry::sized(self)?;
        let orientation =
            CardiacOrientation::from_angles(self.spin_deg, self.verticality_deg, self.tilt_deg);
        let mut vox = voxelise(&geom, &orientation.axes, self.spacing_mm)?;
        if let Some(target) = self.target_myocardial_volume_ml {
            // The analytic sizing is exact for the continuous shape; a few secant steps on the
            // cavity scale remove the voxelisation error so the mesh itself meets the target.
            // First slope: the wall volume grows with the cavity surface, i.e. scale^(2/3).
            let mut s0 = geom.scale;
            let mut v0 = vox.myocardial_ml(self.spacing_mm);
            let mut slope = 2.0 / 3.0 * v0 / s0;
            for _ in 0..5 {
                if ((v0 - target) / target).abs() < 0.002 || slope <= 0.0 {
                    break;
                }
                let s1 = (s0 + (target - v0) / slope).clamp(0.5 * s0, 2.0 * s0);
                geom = Geometry::at_scale(self, s1)?;
                vox = voxelise(&geom, &orientation.axes, self.spacing_mm)?;
                let v1 = vox.myocardial_ml(self.spacing_mm);
                if (s1 - s0).abs() > 1e-12 && (v1 - v0).abs() > 1e-12 {
                    slope = (v1 - v0) / (s1 - s0);
                }
                s0 = s1;
                v0 = v1;
            }
        }
        let n = vox.ijk.len();
        let cavity_ml = vox.cavity_ml(self.spacing_mm);
        let mut mesh =
            VoxelMesh::from_active_cells(self.spacing_mm, vox.origin, vox.dims, vox.ijk)?;
        mesh.fibre = vox.frames.iter().map(|f| f[0]).collect();
        mesh.sheet = vox.frames.iter().map(|f| f[1]).collect();
        mesh.normal = vox.frames.iter().map(|f| f[2]).collect();
        debug_assert_eq!(mesh.len(), n);
        let mut heart = Heart::assemble(
            self.subject_id.clone(),
            HeartSource::Parametric(self.clone()),
            Some(self.sex),
            self.age_years,
            mesh,
            vox.uvc,
            orientation,
            &TissueRules::default(),
        )?;
        heart.electrodes = Some(ElectrodeSet::standard(
            heart.centre_mm,
            self.v6_offset_mm,
            self.rl_offset_mm,
        ));
        heart.cavity_volume_ml = Some(cavity_ml);
        Ok(heart)
    }

    /// The resolved shape (radii, offsets) this spec produces before voxelisation.
    pub fn geometry(&self) -> Result<Geometry, AnatomyError> {
        self.validate()?;
        Geometry::sized(self)
    }
}

const LV_SHARE: f64 = 0.48;

fn sex_tag(sex: Sex) -> &'static str {
    match sex {
        Sex::Female => "female",
        Sex::Male => "male",
    }
}

/// The resolved dimensions of a parametric heart, mm, in the local cardiac frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Geometry {
    /// LV cavity equatorial radius and apex depth.
    pub a_lv: f64,
    pub c_lv: f64,
    pub t_lv: f64,
    /// RV spheroid equatorial radius, depth and centre offset along -X.
    pub a_rv: f64,
    pub c_rv: f64,
    pub d_rv: f64,
    pub t_rv: f64,
    /// Cavity scale factor applied to the spec's volumes (1 unless a myocardial volume target
    /// rescaled them).
    pub scale: f64,
}

impl Geometry {
    /// The shape of the spec: its cavity volumes as given, or scaled to meet its myocardial
    /// volume target.
    fn sized(spec: &ParametricSpec) -> Result<Self, AnatomyError> {
        match spec.target_myocardial_volume_ml {
            None => Self::at_scale(spec, 1.0),
            Some(target) => {
                // Myocardial volume grows monotonically with the cavity scale: bisect on it.
                let (mut lo, mut hi) = (0.05_f64, 20.0_f64);
                if Self::at_scale(spec, lo)?.myocardial_ml() > target {
                    return Err(AnatomyError::Parameter {
                        name: "target_myocardial_volume_ml",
                        value: target,
                        reason: "too small for the requested wall thicknesses",
                    });
                }
                for _ in 0..50 {
                    let mid = (lo * hi).sqrt();
                    if Self::at_scale(spec, mid)?.myocardial_ml() < target {
                        lo = mid;
                    } else {
                        hi = mid;
                    }
                }
                Self::at_scale(spec, 0.5 * (lo + hi))
            }
        }
    }

    fn at_scale(spec: &ParametricSpec, scale: f64) -> Result<Self, AnatomyError> {
        let v_lv = spec.lv_cavity_ml * 1000.0 * scale;
        let v_rv = spec.rv_cavity_ml * 1000.0 * scale;
        let k = spec.lv_aspect;
        let a_lv = (3.0 * v_lv / (2.0 * PI * k)).cbrt();
        let c_lv = k * a_lv;
        let t_lv = spec.lv_wall_mm;
        let r_e = a_lv + t_lv;
        let c_rv = spec.rv_length_ratio * (c_lv + t_lv);
        let lv_epi = Profile::offset_spheroid(a_lv, c_lv, t_lv);
        let make = |a_rv: f64| {
            let d_rv = 0.5 * r_e + (a_rv * a_rv - 0.75 * r_e * r_e).max(0.0).sqrt();
            Self {
                a_lv,
                c_lv,
                t_lv,
                a_rv,
                c_rv,
                d_rv,
                t_rv: spec.rv_wall_mm,
                scale,
            }
        };
        let (mut lo, mut hi) = (0.8661 * r_e, 6.0 * r_e);
        if make(hi).rv_cavity_ml_with(&lv_epi) * 1000.0 < v_rv {
            return Err(AnatomyError::Parameter {
                name: "rv_cavity_ml",
                value: spec.rv_cavity_ml,
                reason: "too large for this LV",
            });
        }
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if make(mid).rv_cavity_ml_with(&lv_epi) * 1000.0 < v_rv {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        Ok(make(0.5 * (lo + hi)))
    }

    fn z_min(&self) -> f64 {
        -(self.c_lv + self.t_lv)
    }

    /// LV cavity volume of the continuous shape, ml.
    pub fn lv_cavity_ml(&self) -> f64 {
        2.0 / 3.0 * PI * self.a_lv * self.a_lv * self.c_lv / 1000.0
    }

    /// RV cavity volume of the continuous shape (slice quadrature), ml.
    pub fn rv_cavity_ml(&self) -> f64 {
        self.rv_cavity_ml_with(&Profile::offset_spheroid(self.a_lv, self.c_lv, self.t_lv))
    }

    fn rv_cavity_ml_with(&self, lv_epi: &Profile) -> f64 {
        self.integrate(|z| {
            let r_re = spheroid_radius(self.a_rv, self.c_rv, z);
            PI * r_re * r_re - lens_area(r_re, lv_epi.radius(z), self.d_rv)
        })
    }

    /// Myocardial volume of the continuous shape (slice quadrature), ml.
    pub fn myocardial_ml(&self) -> f64 {
        let lv_epi = Profile::offset_spheroid(self.a_lv, self.c_lv, self.t_lv);
        let rv_epi = Profile::offset_spheroid(self.a_rv, self.c_rv, self.t_rv);
        self.integrate(|z| {
            let r_le = spheroid_radius(self.a_lv, self.c_lv, z);
            let r_lo = lv_epi.radius(z);
            let r_re = spheroid_radius(self.a_rv, self.c_rv, z);
            let r_ro = rv_epi.radius(z);
            PI * (r_lo * r_lo - r_le * r_le) + PI * (r_ro * r_ro - r_re * r_re)
                - lens_area(r_ro, r_lo, self.d_rv)
                + lens_area(r_re, r_lo, self.d_rv)
        })
    }

    fn integrate(&self, area_mm2: impl Fn(f64) -> f64) -> f64 {
        let n = 4000;
        let z0 = self.z_min().min(-(self.c_rv + self.t_rv));
        let dz = -z0 / n as f64;
        (0..n)
            .map(|i| area_mm2(z0 + (i as f64 + 0.5) * dz))
            .sum::<f64>()
            * dz
            / 1000.0
    }

    /// LV wall thickness measured on the shape along rays normal to the LV free wall (the
    /// lateral wall, angles -60..60 degrees from cardiac X, at 20-80% of the LV depth), by
    /// marching the classifier in 0.01 mm steps: the mean of the ray lengths, mm.
    pub fn measured_lv_wall_mm(&self) -> f64 {
        let mut sum = 0.0;
        let mut count = 0.0;
        for zi in 0..7 {
            let z = -self.c_lv * (0.2 + 0.1 * f64::from(zi));
            for ai in 0..7 {
                let th = (-60.0 + 20.0 * f64::from(ai)).to_radians();
                let r = spheroid_radius(self.a_lv, self.c_lv, z);
                let q = [r * th.cos(), r * th.sin(), z];
                let n = spheroid_normal(self.a_lv, self.c_lv, q);
                let mut s = 0.0;
                while matches!(
                    self.classify(math::add(q, math::scale(n, s + 0.005))),
                    Some(Sample {
                        tv: _,
                        region: Region::LvWall,
                        ..
                    })
                ) {
                    s += 0.01;
                }
                sum += s;
                count += 1.0;
            }
        }
        sum / count
    }

    /// Classifies a local-frame point: which region, and its coordinates if myocardium.
    fn classify(&self, p: Vec3) -> Option<Sample> {
        if p[2] > 0.0 || p[2] < self.z_min() - 1e-9 {
            return None;
        }
        let rho = (p[0] * p[0] + p[1] * p[1]).sqrt();
        // Cheap tests first: inside a spheroid needs no distance, and sqrt(F) is Lipschitz
        // with constant 1 / min semi-axis, so F > (1 + t / min)^2 is farther than t from it.
        let f_lv = spheroid_f(self.a_lv, self.c_lv, rho, p[2]);
        if f_lv < 1.0 {
            return Some(Sample::cavity());
        }
        let near_lv = f_lv.sqrt() <= 1.0 + self.t_lv / self.a_lv.min(self.c_lv) + 1e-9;
        let (d_lv, q_lv) = if near_lv {
            spheroid_distance(self.a_lv, self.c_lv, rho, p[2])
        } else {
            (f64::INFINITY, (0.0, 0.0))
        };
        let prv = [p[0] + self.d_rv, p[1], p[2]];
        let rho_rv = (prv[0] * prv[0] + prv[1] * prv[1]).sqrt();
        if d_lv <= self.t_lv {
            let out_lv = spheroid_normal_at(self.a_lv, self.c_lv, p, rho, q_lv);
            let inside_rv = spheroid_f(self.a_rv, self.c_rv, rho_rv, p[2]) < 1.0;
            let (tm, tv, outward) = if inside_rv {
                // Septum facing the RV cavity: two endocardia, tm 0 on the mid-surface.
                let h = 0.5 * self.t_lv;
                if d_lv <= h {
                    (1.0 - d_lv / h, 0.0, out_lv)
                } else {
                    (1.0 - (self.t_lv - d_lv) / h, 1.0, math::scale(out_lv, -1.0))
                }
            } else {
                (1.0 - d_lv / self.t_lv, 0.0, out_lv)
            };
            return Some(Sample {
                region: Region::LvWall,
                tm,
                tv,
                outward,
                rt: self.rt_lv(p),
            });
        }
        let f_rv = spheroid_f(self.a_rv, self.c_rv, rho_rv, p[2]);
        if f_rv < 1.0 {
            return Some(Sample::cavity());
        }
        if f_rv.sqrt() > 1.0 + self.t_rv / self.a_rv.min(self.c_rv) + 1e-9 {
            return None;
        }
        let (d_rv, q_rv) = spheroid_distance(self.a_rv, self.c_rv, rho_rv, p[2]);
        if d_rv <= self.t_rv {
            let outward = spheroid_normal_at(self.a_rv, self.c_rv, prv, rho_rv, q_rv);
            return Some(Sample {
                region: Region::RvWall,
                tm: 1.0 - d_rv / self.t_rv,
                tv: 1.0,
                outward,
                rt: self.rt_rv(p),
            });
        }
        None
    }

    /// LV (and septum) rotational coordinate: linear in the angle about the LV axis, 0 at the
    /// posterior junction (+120 degrees from cardiac X), 1/3 lateral, 2/3 anterior junction.
    fn rt_lv(&self, p: Vec3) -> f64 {
        let th = p[1].atan2(p[0]);
        ((2.0 * PI / 3.0 - th).rem_euclid(TAU) / TAU).min(1.0 - 1e-9)
    }

    /// RV free-wall rotational coordinate: linear in the angle about the RV axis between the
    /// two junctions of this short-axis slice, 0 posterior to 2/3 anterior.
    fn rt_rv(&self, p: Vec3) -> f64 {
        let z = p[2];
        let r_re = spheroid_radius(self.a_rv, self.c_rv, z).max(1e-6);
        let r_lo = Profile::offset_radius_at(self.a_lv, self.c_lv, self.t_lv, z);
        let d = self.d_rv;
        let x_j = (r_re * r_re - r_lo * r_lo - d * d) / (2.0 * d);
        let y2 = r_lo * r_lo - x_j * x_j;
        if y2 <= 0.0 {
            return self.rt_lv(p).min(2.0 / 3.0);
        }
        let phi_j = y2.sqrt().atan2(x_j + d); // posterior junction, in (0, pi)
        let phi = p[1].atan2(p[0] + d).rem_euclid(TAU);
        let span = TAU - 2.0 * phi_j;
        (2.0 / 3.0 * (phi - phi_j) / span).clamp(0.0, 2.0 / 3.0)
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Region {
    Cavity,
    LvWall,
    RvWall,
}

#[derive(Debug, Clone, Copy)]
struct Sample {
    region: Region,
    tm: f64,
    tv: f64,
    rt: f64,
    /// Unit direction away from this cell's endocardium, local frame.
    outward: Vec3,
}

impl Sample {
    fn cavity() -> Self {
        Self {
            region: Region::Cavity,
            tm: 0.0,
            tv: 0.0,
            rt: 0.0,
            outward: [0.0; 3],
        }
    }
}

/// The spheroid's implicit function (rho/a)^2 + (z/c)^2: below 1 inside.
fn spheroid_f(a: f64, c: f64, rho: f64, z: f64) -> f64 {
    (rho / a).powi(2) + (z / c).powi(2)
}

/// Radius at height z (z <= 0) of a spheroid with equatorial radius a and polar semi-axis c.
fn spheroid_radius(a: f64, c: f64, z: f64) -> f64 {
    let u = 1.0 - (z / c).powi(2);
    if u > 0.0 { a * u.sqrt() } else { 0.0 }
}

/// Outward unit normal of the spheroid at its surface point q (3D).
fn spheroid_normal(a: f64, c: f64, q: Vec3) -> Vec3 {
    math::normalise([q[0] / (a * a), q[1] / (a * a), q[2] / (c * c)]).unwrap_or([0.0, 0.0, -1.0])
}

/// Outward normal at the closest point (q_rho, q_z) for the point p at radius rho.
fn spheroid_normal_at(a: f64, c: f64, p: Vec3, rho: f64, q: (f64, f64)) -> Vec3 {
    let (ux, uy) = if rho > 1e-9 {
        (p[0] / rho, p[1] / rho)
    } else {
        (1.0, 0.0)
    };
    spheroid_normal(a, c, [q.0 * ux, q.0 * uy, q.1])
}

/// Signed distance (negative inside) from (rho, z) to the ellipse rho^2/a^2 + z^2/c^2 = 1 and
/// the closest point (rho, z) on it; Eberly's robust bisection ("Distance from a point to an
/// ellipse", Geometric Tools, 2013).
fn spheroid_distance(a: f64, c: f64, rho: f64, z: f64) -> (f64, (f64, f64)) {
    let (y0, y1, swap, e0, e1) = if a >= c {
        (rho, z.abs(), false, a, c)
    } else {
        (z.abs(), rho, true, c, a)
    };
    let (x0, x1, dist) = ellipse_closest(e0, e1, y0, y1);
    let inside = (y0 / e0).powi(2) + (y1 / e1).powi(2) < 1.0;
    let (qr, qz) = if swap { (x1, x0) } else { (x0, x1) };
    let qz = if z < 0.0 { -qz } else { qz };
    (if inside { -dist } else { dist }, (qr, qz))
}

fn ellipse_closest(e0: f64, e1: f64, y0: f64, y1: f64) -> (f64, f64, f64) {
    if y1 > 0.0 {
        if y0 > 0.0 {
            let z0 = y0 / e0;
            let z1 = y1 / e1;
            let g = z0 * z0 + z1 * z1 - 1.0;
            if g != 0.0 {
                let r0 = (e0 / e1).powi(2);
                let sbar = ellipse_root(r0, z0, z1, g);
                let x0 = r0 * y0 / (sbar + r0);
                let x1 = y1 / (sbar + 1.0);
                ((x0), (x1), ((x0 - y0).powi(2) + (x1 - y1).powi(2)).sqrt())
            } else {
                (y0, y1, 0.0)
            }
        } else {
            (0.0, e1, (y1 - e1).abs())
        }
    } else {
        let numer0 = e0 * y0;
        let denom0 = e0 * e0 - e1 * e1;
        if numer0 < denom0 {
            let xde0 = numer0 / denom0;
            let x0 = e0 * xde0;
            let x1 = e1 * (1.0 - xde0 * xde0).max(0.0).sqrt();
            (x0, x1, ((x0 - y0).powi(2) + x1 * x1).sqrt())
        } else {
            (e0, 0.0, (y0 - e0).abs())
        }
    }
}

fn ellipse_root(r0: f64, z0: f64, z1: f64, g: f64) -> f64 {
    let n0 = r0 * z0;
    let mut s0 = z1 - 1.0;
    let mut s1 = if g < 0.0 {
        0.0
    } else {
        (n0 * n0 + z1 * z1).sqrt() - 1.0
    };
    let mut s = 0.0;
    for _ in 0..200 {
        s = 0.5 * (s0 + s1);
        if s == s0 || s == s1 || s1 - s0 <= 1e-13 * (1.0 + s.abs()) {
            break;
        }
        let ratio0 = n0 / (s + r0);
        let ratio1 = z1 / (s + 1.0);
        let gg = ratio0 * ratio0 + ratio1 * ratio1 - 1.0;
        if gg > 0.0 {
            s0 = s;
        } else if gg < 0.0 {
            s1 = s;
        } else {
            break;
        }
    }
    s
}

/// Area of the intersection of two discs of radii r1, r2 whose centres are d apart.
fn lens_area(r1: f64, r2: f64, d: f64) -> f64 {
    if r1 <= 0.0 || r2 <= 0.0 || d >= r1 + r2 {
        return 0.0;
    }
    if d <= (r1 - r2).abs() {
        let r = r1.min(r2);
        return PI * r * r;
    }
    let a1 = ((d * d + r1 * r1 - r2 * r2) / (2.0 * d * r1))
        .clamp(-1.0, 1.0)
        .acos();
    let a2 = ((d * d + r2 * r2 - r1 * r1) / (2.0 * d * r2))
        .clamp(-1.0, 1.0)
        .acos();
    let k = (-d + r1 + r2) * (d + r1 - r2) * (d - r1 + r2) * (d + r1 + r2);
    r1 * r1 * a1 + r2 * r2 * a2 - 0.5 * k.max(0.0).sqrt()
}

/// Short-axis radius of a spheroid's outer parallel surface as a table over z.
struct Profile {
    z0: f64,
    dz: f64,
    r: Vec<f64>,
}

impl Profile {
    fn offset_spheroid(a: f64, c: f64, t: f64) -> Self {
        let n = 2000;
        let z0 = -(c + t);
        let dz = -z0 / n as f64;
        let r = (0..=n)
            .map(|i| Self::offset_radius_at(a, c, t, z0 + i as f64 * dz))
            .collect();
        Self { z0, dz, r }
    }

    fn radius(&self, z: f64) -> f64 {
        let u = (z - self.z0) / self.dz;
        if u <= 0.0 {
            return 0.0;
        }
        let i = u.floor() as usize;
        if i + 1 >= self.r.len() {
            return self.r.last().copied().unwrap_or(0.0);
        }
        let f = u - i as f64;
        self.r[i] * (1.0 - f) + self.r[i + 1] * f
    }

    /// Radius at height z of the surface at distance t outside the spheroid (a, c): the curve
    /// q(s) + t n(s), s in [-pi/2, 0], whose height is monotone in s.
    fn offset_radius_at(a: f64, c: f64, t: f64, z: f64) -> f64 {
        if z < -(c + t) {
            return 0.0;
        }
        let point = |s: f64| {
            let (sn, cs) = s.sin_cos();
            let nx = cs / a;
            let nz = sn / c;
            let l = (nx * nx + nz * nz).sqrt();
            (a * cs + t * nx / l, c * sn + t * nz / l)
        };
        let (mut lo, mut hi) = (-PI / 2.0, 0.0);
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if point(mid).1 < z {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        point(0.5 * (lo + hi)).0.max(0.0)
    }
}

struct Voxels {
    origin: Vec3,
    dims: [u32; 3],
    ijk: Vec<[u32; 3]>,
    uvc: Uvc,
    frames: Vec<[[f32; 3]; 3]>,
    cavity_cells: usize,
}

impl Voxels {
    fn myocardial_ml(&self, h: f64) -> f64 {
        self.ijk.len() as f64 * h * h * h / 1000.0
    }

    fn cavity_ml(&self, h: f64) -> f64 {
        self.cavity_cells as f64 * h * h * h / 1000.0
    }
}

fn voxelise(g: &Geometry, axes: &Mat3, h: f64) -> Result<Voxels, AnatomyError> {
    let x_lo = -(g.d_rv + g.a_rv + g.t_rv);
    let x_hi = g.a_lv + g.t_lv;
    let y_hi = (g.a_lv + g.t_lv).max(g.a_rv + g.t_rv);
    let z_lo = g.z_min().min(-(g.c_rv + g.t_rv));
    let mut corners = Vec::with_capacity(8);
    for &x in &[x_lo, x_hi] {
        for &y in &[-y_hi, y_hi] {
            for &z in &[z_lo, 0.0] {
                corners.push(math::mat_vec(axes, [x, y, z]));
            }
        }
    }
    let (origin, dims) = voxel_grid(corners, h)?;
    let rt_axes = math::transpose(axes);
    let long = math::column(axes, 2);
    let z_min = g.z_min();
    let mut out = Voxels {
        origin,
        dims,
        ijk: Vec::new(),
        uvc: Uvc::default(),
        frames: Vec::new(),
        cavity_cells: 0,
    };
    // One z-slice per task; slices are concatenated in order, so the result does not depend
    // on the thread count.
    type Cell = ([u32; 3], [[f32; 3]; 3], [f32; 4]);
    let slices: Vec<(Vec<Cell>, usize)> = (0..dims[2])
        .into_par_iter()
        .map(|k| {
            let mut cells = Vec::new();
            let mut cavity = 0usize;
            for j in 0..dims[1] {
                for i in 0..dims[0] {
                    let p = [
                        origin[0] + h * f64::from(i),
                        origin[1] + h * f64::from(j),
                        origin[2] + h * f64::from(k),
                    ];
                    let local = math::mat_vec(&rt_axes, p);
                    let Some(s) = g.classify(local) else { continue };
                    if s.region == Region::Cavity {
                        cavity += 1;
                        continue;
                    }
                    let outward = math::mat_vec(axes, s.outward);
                    let Some(frame) = fields::fibre_frame(outward, long, s.tm) else {
                        continue;
                    };
                    let ab = ((local[2] - z_min) / -z_min).clamp(0.0, 1.0);
                    let uvc = [
                        ab as f32,
                        s.tm.clamp(0.0, 1.0) as f32,
                        s.rt as f32,
                        s.tv as f32,
                    ];
                    cells.push(([i, j, k], frame, uvc));
                }
            }
            (cells, cavity)
        })
        .collect();
    for (cells, cavity) in slices {
        out.cavity_cells += cavity;
        for (ijk, frame, u) in cells {
            out.ijk.push(ijk);
            out.frames.push(frame);
            out.uvc.ab.push(u[0]);
            out.uvc.tm.push(u[1]);
            out.uvc.rt.push(u[2]);
            out.uvc.tv.push(u[3]);
        }
    }
    if out.ijk.is_empty() {
        return Err(AnatomyError::Degenerate(
            "parametric heart has no myocardial voxel",
        ));
    }
    Ok(out)
}

/// The four cohorts of the paper.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum CohortGroup {
    HealthyMale,
    HealthyFemale,
    PostMiMale,
    PostMiFemale,
}

/// Mean and standard deviation of each drawn parameter.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GroupStats {
    pub age_years: (f64, f64),
    pub cavity_ml: (f64, f64),
    pub lv_wall_mm: (f64, f64),
    /// V6 minus heart centre: lateral (x), posterior (y), superior (z), mm.
    pub v6_offset_mm: [(f64, f64); 3],
    /// RL minus heart centre, mm.
    pub rl_offset_mm: [(f64, f64); 3],
    pub spin_deg: (f64, f64),
    pub verticality_deg: (f64, f64),
    pub tilt_deg: (f64, f64),
}

impl CohortGroup {
    pub const ALL: [Self; 4] = [
        Self::HealthyMale,
        Self::HealthyFemale,
        Self::PostMiMale,
        Self::PostMiFemale,
    ];

    pub fn sex(self) -> Sex {
        match self {
            Self::HealthyMale | Self::PostMiMale => Sex::Male,
            Self::HealthyFemale | Self::PostMiFemale => Sex::Female,
        }
    }

    pub fn post_mi(self) -> bool {
        matches!(self, Self::PostMiMale | Self::PostMiFemale)
    }

    fn tag(self) -> &'static str {
        match self {
            Self::HealthyMale => "healthy-male",
            Self::HealthyFemale => "healthy-female",
            Self::PostMiMale => "postmi-male",
            Self::PostMiFemale => "postmi-female",
        }
    }

    /// Supplement Table 1, UK Biobank extracted population (N = 470, 581, 341, 84): the
    /// distributions the paper's 10-per-group selection was made to replicate.
    pub fn stats(self) -> GroupStats {
        let s = |age, cav, wall, v6, rl, spin, vert, tilt| GroupStats {
            age_years: age,
            cavity_ml: cav,
            lv_wall_mm: wall,
            v6_offset_mm: v6,
            rl_offset_mm: rl,
            spin_deg: spin,
            verticality_deg: vert,
            tilt_deg: tilt,
        };
        match self {
            Self::HealthyMale => s(
                (61.3, 7.6),
                (326.0, 62.0),
                (6.1, 0.6),
                [(115.6, 14.6), (32.9, 8.7), (-5.9, 17.6)],
                [(-173.7, 15.1), (-50.6, 14.6), (-205.7, 17.0)],
                (41.4, 7.6),
                (-63.4, 7.9),
                (-21.2, 7.5),
            ),
            Self::HealthyFemale => s(
                (61.0, 7.5),
                (249.0, 42.0),
                (5.1, 0.5),
                [(111.1, 16.2), (28.8, 7.8), (-8.1, 16.2)],
                [(-159.9, 15.3), (-48.3, 14.3), (-208.6, 16.4)],
                (44.0, 8.4),
                (-59.5, 9.0),
                (-23.6, 8.4),
            ),
            Self::PostMiMale => s(
                (67.3, 6.3),
                (320.0, 63.0),
                (6.3, 0.7),
                [(120.5, 15.5), (32.9, 9.4), (-10.7, 16.4)],
                [(-179.2, 15.1), (-52.5, 16.3), (-209.6, 16.5)],
                (43.0, 8.4),
                (-67.7, 7.6),
                (-19.2, 7.1),
            ),
            Self::PostMiFemale => s(
                (67.1, 6.1),
                (245.0, 47.0),
                (5.5, 0.6),
                [(117.0, 17.7), (26.3, 7.5), (-10.0, 15.6)],
                [(-165.8, 15.9), (-53.7, 15.3), (-209.5, 15.8)],
                (44.8, 9.9),
                (-65.4, 10.0),
                (-21.5, 9.1),
            ),
        }
    }
}

/// One drawn subject: a parametric heart and where its electrodes sit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CohortSubject {
    pub id: String,
    pub group: CohortGroup,
    pub age_years: f64,
    pub cavity_ml: f64,
    pub lv_wall_mm: f64,
    pub v6_offset_mm: Vec3,
    pub rl_offset_mm: Vec3,
    pub spin_deg: f64,
    pub verticality_deg: f64,
    pub tilt_deg: f64,
}

impl CohortSubject {
    /// The parametric heart spec of this subject at `spacing_mm`.
    pub fn spec(&self, spacing_mm: f64) -> ParametricSpec {
        let mut spec = ParametricSpec::default_for(self.group.sex(), spacing_mm);
        spec.subject_id = self.id.clone();
        spec.age_years = Some(self.age_years);
        spec.lv_cavity_ml = LV_SHARE * self.cavity_ml;
        spec.rv_cavity_ml = (1.0 - LV_SHARE) * self.cavity_ml;
        spec.lv_wall_mm = self.lv_wall_mm;
        spec.spin_deg = self.spin_deg;
        spec.verticality_deg = self.verticality_deg;
        spec.tilt_deg = self.tilt_deg;
        spec.v6_offset_mm = self.v6_offset_mm;
        spec.rl_offset_mm = self.rl_offset_mm;
        spec
    }

    /// Builds the heart, with the subject's standard electrode placement attached.
    pub fn heart(&self, spacing_mm: f64) -> Result<Heart, AnatomyError> {
        self.spec(spacing_mm).build()
    }
}

/// A seeded cohort: `per_group` subjects of each of the four groups.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Cohort {
    pub seed: u64,
    pub subjects: Vec<CohortSubject>,
}

impl Cohort {
    /// Draws subjects from [`CohortGroup::stats`], each parameter an independent normal
    /// truncated at +-2.5 SD (the table gives no correlations). Reproducible: subject `i` of a
    /// group is drawn from its own `StdRng` (rand's ChaCha12, fixed by Cargo.lock) seeded with
    /// a SplitMix64 mix of (seed, group, i), so it does not depend on `per_group`.
    pub fn generate(seed: u64, per_group: usize) -> Self {
        Self::draw(seed, per_group, false)
    }

    /// Matched draws: subject `i` of every group takes the same standard-normal deviates (the
    /// group's mean plus the same number of its SDs for every parameter), so the four subjects
    /// `i` differ only by their groups' Table 1 differences. A few matched pairs show the sex
    /// effect of the table's means, which a few independent draws (SDs of 16 mm in the V6
    /// offset, 42-62 ml in cavity volume) bury in sampling noise.
    pub fn generate_matched(seed: u64, per_group: usize) -> Self {
        Self::draw(seed, per_group, true)
    }

    fn draw(seed: u64, per_group: usize, matched: bool) -> Self {
        let mut subjects = Vec::with_capacity(4 * per_group);
        for (gi, group) in CohortGroup::ALL.into_iter().enumerate() {
            let st = group.stats();
            for i in 0..per_group {
                let stream = if matched { 0 } else { gi as u64 };
                let mut rng =
                    StdRng::seed_from_u64(splitmix64(seed ^ splitmix64((stream << 32) | i as u64)));
                let mut draw = |(m, sd): (f64, f64)| m + sd * truncated_normal(&mut rng, 2.5);
                subjects.push(CohortSubject {
                    id: format!("{}-{:02}", group.tag(), i + 1),
                    group,
                    age_years: draw(st.age_years),
                    cavity_ml: draw(st.cavity_ml),
                    lv_wall_mm: draw(st.lv_wall_mm),
                    v6_offset_mm: [
                        draw(st.v6_offset_mm[0]),
                        draw(st.v6_offset_mm[1]),
                        draw(st.v6_offset_mm[2]),
                    ],
                    rl_offset_mm: [
                        draw(st.rl_offset_mm[0]),
                        draw(st.rl_offset_mm[1]),
                        draw(st.rl_offset_mm[2]),
                    ],
                    spin_deg: draw(st.spin_deg),
                    verticality_deg: draw(st.verticality_deg),
                    tilt_deg: draw(st.tilt_deg),
                });
            }
        }
        Self { seed, subjects }
    }
}

fn splitmix64(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// Standard normal by Box-Muller, redrawn until within +-limit.
fn truncated_normal(rng: &mut StdRng, limit: f64) -> f64 {
    loop {
        let u1: f64 = rng.random::<f64>();
        let u2: f64 = rng.random::<f64>();
        if u1 <= f64::MIN_POSITIVE {
            continue;
        }
        let z = (-2.0 * u1.ln()).sqrt() * (TAU * u2).cos();
        if z.abs() <= limit {
            return z;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_voxel_grid_has_a_margin_and_refuses_a_grid_too_large() {
        let (origin, dims) = voxel_grid([[0.0, 0.0, 0.0], [10.0, 4.0, 1.0]], 2.0).expect("grid");
        assert_eq!(origin, [-2.0, -2.0, -2.0]);
        assert_eq!(dims, [8, 5, 4]);
        // Every point lies at least a voxel inside.
        for (a, hi) in [10.0, 4.0, 1.0].into_iter().enumerate() {
            assert!(origin[a] + f64::from(dims[a]) * 2.0 >= hi + 2.0);
        }
        let far = voxel_grid([[0.0; 3], [1000.0, 1000.0, 1000.0]], 0.1);
        assert!(matches!(
            far,
            Err(AnatomyError::GridTooLarge {
                limit: MAX_GRID_VOXELS,
                ..
            })
        ));
    }

    #[test]
    fn ellipse_distance_matches_simple_cases() {
        // Sphere of radius 10: distance is |p| - 10.
        let (d, q) = spheroid_distance(10.0, 10.0, 3.0, -4.0);
        assert!((d + 5.0).abs() < 1e-9, "{d}");
        assert!(
            (q.0 - 6.0).abs() < 1e-6 && (q.1 + 8.0).abs() < 1e-6,
            "{q:?}"
        );
        let (d, _) = spheroid_distance(10.0, 20.0, 0.0, -25.0);
        assert!((d - 5.0).abs() < 1e-9);
        let (d, _) = spheroid_distance(10.0, 20.0, 12.0, 0.0);
        assert!((d - 2.0).abs() < 1e-9);
    }

    #[test]
    fn lens_area_limits() {
        assert_eq!(lens_area(1.0, 1.0, 3.0), 0.0);
        assert!((lens_area(1.0, 2.0, 0.5) - PI).abs() < 1e-12);
        // Two unit circles at distance 1: 2 pi / 3 - sqrt(3) / 2.
        assert!((lens_area(1.0, 1.0, 1.0) - (2.0 * PI / 3.0 - 3f64.sqrt() / 2.0)).abs() < 1e-12);
    }
}
