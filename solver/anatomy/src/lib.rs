//! Hearts and electrodes for cardiotwin: the anatomy half of issue 5.
//!
//! Every heart, whatever its source, becomes the same [`Heart`]: a
//! [`cardiotwin_solver::VoxelMesh`] of myocardial cells with per-cell universal ventricular
//! coordinates ([`Uvc`], Cobiveco conventions), rule-based fibres, transmural cell types, the
//! fast endocardial layer, the apicobasal IKs gradient and early activation sites placed by
//! coordinates so that equivalent sites exist in every anatomy. Sources:
//! - [`parametric`]: a *parametric* truncated-ellipsoid biventricle (no patient data; its
//!   dimensions come from the paper's supplement Table 1 statistics) and a seeded cohort
//!   generator;
//! - [`dti`]: the real DTI004 point cloud of `data/dti004` with its ten electrodes;
//! - [`vtp`]: a closed biventricular surface in VTK XML PolyData (`cobiveco-geo1/heart.vtp`).
//!
//! [`infarct`] places anteroseptal / inferolateral zones by coordinates, [`electrodes`] holds the
//! electrode sets, the 42 study transforms and the electrode-infarct geometry, [`vtk`] writes a
//! legacy VTK file for ParaView.
//!
//! Frames: all positions are mm in one right-handed frame per heart, the torso / scanner frame
//! of docs/science.md (x toward the patient's left, y posterior, z superior). Cell centres
//! ([`VoxelMesh::centre_mm`]) and electrode positions share it, so the pseudo-ECG can use both
//! directly.

pub mod dti;
pub mod electrodes;
pub mod error;
pub mod fields;
pub mod infarct;
pub mod math;
pub mod parametric;
mod spatial;
pub mod vtk;
pub mod vtp;

pub use cardiotwin_solver::TissueStage;
pub use cardiotwin_solver::VoxelMesh;
pub use electrodes::{Electrode, ElectrodeSet, Transform, TransformGrid};
pub use error::{AnatomyError, ParseError};
pub use fields::{
    ActivationSite, ActivationSiteSpec, EndocardialActivation, StimulusSchedule, TissueRules,
};
pub use infarct::{InfarctLocation, InfarctRequest, InfarctZone};
pub use parametric::{Cohort, CohortGroup, CohortSubject, ParametricSpec};

use math::{Mat3, Vec3};
use serde::{Deserialize, Serialize};

/// Biological sex of the subject an anatomy represents.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Sex {
    Female,
    Male,
}

impl Sex {
    /// "F" or "M", as the `Anatomy` message carries it.
    pub fn code(self) -> &'static str {
        match self {
            Self::Female => "F",
            Self::Male => "M",
        }
    }
}

/// Per-cell universal ventricular coordinates in Cobiveco's conventions (data/README.md):
/// `ab` apicobasal, 0 at the apex to 1 at the base; `tm` transmural, 1 at the endocardium to 0
/// at the epicardium (and 0 on the septal mid-surface, where the LV and RV halves of the septum
/// meet); `tv` transventricular, 0 LV, 1 RV; `rt` rotational in [0, 1): 0 at the posterior
/// (inferior) LV-RV junction, through the free wall (about 1/3 at the LV lateral wall), 2/3 at
/// the anterior junction, then through the septum back to 1. Stored as f32 like the solver's
/// other per-cell fields; one value per mesh cell.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct Uvc {
    pub ab: Vec<f32>,
    pub tm: Vec<f32>,
    pub rt: Vec<f32>,
    pub tv: Vec<f32>,
}

impl Uvc {
    pub fn with_len(n: usize) -> Self {
        Self {
            ab: vec![0.0; n],
            tm: vec![0.0; n],
            rt: vec![0.0; n],
            tv: vec![0.0; n],
        }
    }

    pub fn len(&self) -> usize {
        self.ab.len()
    }

    pub fn is_empty(&self) -> bool {
        self.ab.is_empty()
    }

    /// The region of cell `c`.
    pub fn region(&self, c: usize) -> Region {
        if self.rt[c] > 2.0 / 3.0 + 1e-4 {
            Region::Septum
        } else if self.tv[c] < 0.5 {
            Region::LvFreeWall
        } else {
            Region::RvFreeWall
        }
    }

    /// Four values per cell in the order (tm, ab, rt, tv), the layout of the `Anatomy`
    /// message's `uvc` field.
    pub fn interleaved_tm_ab_rt_tv(&self) -> Vec<f32> {
        (0..self.len())
            .flat_map(|c| [self.tm[c], self.ab[c], self.rt[c], self.tv[c]])
            .collect()
    }
}

/// The wall a cell belongs to, from its coordinates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Region {
    /// LV cells between the junctions (rt up to 2/3).
    LvFreeWall,
    /// Both halves of the septum (rt past the anterior junction's 2/3).
    Septum,
    /// RV cells between the junctions (their rt stops at 2/3).
    RvFreeWall,
}

/// Where a heart came from, so every result can be traced to its anatomy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum HeartSource {
    /// Generated: no patient data (see [`parametric`]).
    Parametric(ParametricSpec),
    /// Imported from the DTI004 point cloud; `nodes` is the number of mesh nodes read.
    Dti004 { nodes: usize },
    /// Imported from a VTK PolyData surface.
    VtpSurface { points: usize, triangles: usize },
}

/// Orientation of the cardiac axes in the torso frame (paper SM1.2): `axes` has the cardiac X
/// (right ventricle to left ventricle in the short-axis plane), Y = Z x X (toward the inferior
/// wall) and Z (long axis, apex to base) as columns; the Euler angles reproduce it through
/// [`math::euler_rotation`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CardiacOrientation {
    pub axes: Mat3,
    pub spin_deg: f64,
    pub verticality_deg: f64,
    pub tilt_deg: f64,
}

impl CardiacOrientation {
    /// From Euler angles in degrees.
    pub fn from_angles(spin_deg: f64, verticality_deg: f64, tilt_deg: f64) -> Self {
        Self {
            axes: math::euler_rotation(spin_deg, verticality_deg, tilt_deg),
            spin_deg,
            verticality_deg,
            tilt_deg,
        }
    }

    /// From a long axis (apex to base) and an approximate RV-to-LV direction, orthogonalised.
    pub fn from_axes(long_axis: Vec3, rv_to_lv: Vec3) -> Result<Self, AnatomyError> {
        let z = math::normalise(long_axis).ok_or(AnatomyError::Degenerate("long axis"))?;
        let x = math::normalise(math::reject(rv_to_lv, z)).ok_or(AnatomyError::Degenerate(
            "RV-to-LV direction parallel to the long axis",
        ))?;
        let y = math::cross(z, x);
        let axes = math::from_columns(x, y, z);
        let (spin_deg, verticality_deg, tilt_deg) = math::euler_angles(&axes);
        Ok(Self {
            axes,
            spin_deg,
            verticality_deg,
            tilt_deg,
        })
    }

    pub fn long_axis(&self) -> Vec3 {
        math::column(&self.axes, 2)
    }
}

/// A heart ready for the solver: mesh, coordinates and everything the study needs about it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Heart {
    pub subject_id: String,
    pub source: HeartSource,
    pub sex: Option<Sex>,
    pub age_years: Option<f64>,
    pub mesh: VoxelMesh,
    pub uvc: Uvc,
    pub activation_sites: Vec<ActivationSite>,
    /// The endocardial cells stimulated on a Purkinje-like schedule, when the tissue rules ask
    /// for one ([`fields::EndocardialActivation::Purkinje`]).
    #[serde(default)]
    pub stimulus_schedule: Option<fields::StimulusSchedule>,
    /// Number of cells times the cell volume (the paper's definition), ml.
    pub myocardial_volume_ml: f64,
    /// LV + RV cavity volume counted on the voxel grid (Table 1's "total cavity volume"), where
    /// the source defines cavities (parametric hearts).
    pub cavity_volume_ml: Option<f64>,
    /// Centroid of the myocardial cells, mm: the "heart centre" electrode offsets refer to.
    pub centre_mm: Vec3,
    /// Unit long axis, apex to base.
    pub long_axis: Vec3,
    pub orientation: CardiacOrientation,
    /// The subject's own electrodes in the heart's frame, where the source has them (DTI004),
    /// or the standard placement of a cohort subject.
    pub electrodes: Option<ElectrodeSet>,
    /// The rules that set cell types and multipliers (kept so zones can be re-applied).
    pub tissue_rules: TissueRules,
}

/// The cells a heart stimulates, one entry per cell: when in the beat, and whether the
/// endocardial schedule stimulates it (a Purkinje-like junction, whose neighbours fire with
/// it) rather than a root site (a volume driving the tissue around it). The solver gives the
/// two different amplitudes.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StimulatedCells {
    pub cells: Vec<u32>,
    pub times_ms: Vec<f32>,
    pub from_schedule: Vec<bool>,
}

impl Heart {
    /// Completes a heart from a mesh whose fibres are set and its coordinates (one value per
    /// cell): computes volume and centre, applies the tissue rules (cell type, fast endocardial
    /// layer, IKs) and places the standard activation sites. Every importer ends here; other
    /// sources (a mesh received from elsewhere) can too.
    #[allow(clippy::too_many_arguments)]
    pub fn assemble(
        subject_id: String,
        source: HeartSource,
        sex: Option<Sex>,
        age_years: Option<f64>,
        mut mesh: VoxelMesh,
        uvc: Uvc,
        orientation: CardiacOrientation,
        rules: &TissueRules,
    ) -> Result<Self, AnatomyError> {
        mesh.validate()?;
        if uvc.len() != mesh.len() || uvc.tm.len() != mesh.len() {
            return Err(AnatomyError::Degenerate(
                "coordinates and mesh differ in length",
            ));
        }
        let (activation_sites, stimulus_schedule) =
            fields::apply_rules_and_sites(&mut mesh, &uvc, rules)?;
        let n = mesh.len() as f64;
        let mut c = [0.0; 3];
        for i in 0..mesh.len() {
            c = math::add(c, mesh.centre_mm(i));
        }
        let centre_mm = math::scale(c, 1.0 / n);
        Ok(Self {
            subject_id,
            source,
            sex,
            age_years,
            myocardial_volume_ml: n * mesh.cell_volume_mm3() / 1000.0,
            cavity_volume_ml: None,
            centre_mm,
            long_axis: orientation.long_axis(),
            orientation,
            activation_sites,
            stimulus_schedule,
            mesh,
            uvc,
            electrodes: None,
            tissue_rules: *rules,
        })
    }

    /// Every stimulated cell once, with its stimulus time (the earliest if two sites share a
    /// cell; a root site before the schedule at the same time), sorted by cell: the
    /// `stimulus_cells` / `stimulus_times_ms` / `stimulus_from_schedule` of the `Anatomy`
    /// message.
    pub fn stimulus_cells(&self) -> StimulatedCells {
        let mut v: Vec<(u32, f32, bool)> = self
            .activation_sites
            .iter()
            .flat_map(|s| {
                s.cells
                    .iter()
                    .map(move |&c| (c, s.spec.time_ms as f32, false))
            })
            .collect();
        if let Some(s) = &self.stimulus_schedule {
            v.extend(s.cells.iter().zip(&s.times_ms).map(|(&c, &t)| (c, t, true)));
        }
        v.sort_by(|a, b| a.0.cmp(&b.0).then(a.1.total_cmp(&b.1)).then(a.2.cmp(&b.2)));
        v.dedup_by_key(|x| x.0);
        let mut out = StimulatedCells::default();
        for (c, t, scheduled) in v {
            out.cells.push(c);
            out.times_ms.push(t);
            out.from_schedule.push(scheduled);
        }
        out
    }

    /// The same heart turned about its centre so that its cardiac axes get the `target`
    /// orientation in this frame, resampled on a new grid of the same spacing (each new voxel
    /// takes the cell its centre comes from, nearest voxel). Use it to place a heart whose file
    /// frame is not the torso frame (e.g. cobiveco-geo1) with a cohort orientation before
    /// [`ElectrodeSet::standard`]. Coordinates are carried, fibres, sheets and normals turn
    /// with the heart, tissue rules and activation sites are re-applied; zones are reset to
    /// healthy (re-apply [`infarct::apply`]) and torso-fixed electrodes are kept as they are.
    pub fn reoriented(&self, target: &CardiacOrientation) -> Result<Heart, AnatomyError> {
        use rayon::prelude::*;
        let m = &self.mesh;
        let h = m.spacing_mm;
        let c = self.centre_mm;
        let rot = math::mat_mul(&target.axes, &math::transpose(&self.orientation.axes));
        let back = math::transpose(&rot);
        let (origin, dims) = parametric::voxel_grid(
            (0..m.len()).map(|i| math::add(c, math::mat_vec(&rot, math::sub(m.centre_mm(i), c)))),
            h,
        )?;
        let old_dims = m.dims.map(|d| d as usize);
        let mut index = vec![u32::MAX; old_dims.iter().product()];
        for (i, p) in m.ijk.iter().enumerate() {
            index[p[0] as usize + old_dims[0] * (p[1] as usize + old_dims[1] * p[2] as usize)] =
                i as u32;
        }
        let slices: Vec<Vec<([u32; 3], u32)>> = (0..dims[2])
            .into_par_iter()
            .map(|k| {
                let mut out = Vec::new();
                for j in 0..dims[1] {
                    for i in 0..dims[0] {
                        let q = [
                            origin[0] + h * f64::from(i),
                            origin[1] + h * f64::from(j),
                            origin[2] + h * f64::from(k),
                        ];
                        let s = math::add(c, math::mat_vec(&back, math::sub(q, c)));
                        let g: [f64; 3] =
                            std::array::from_fn(|a| ((s[a] - m.origin_mm[a]) / h).round());
                        if (0..3).any(|a| g[a] < 0.0 || g[a] >= old_dims[a] as f64) {
                            continue;
                        }
                        let flat = g[0] as usize
                            + old_dims[0] * (g[1] as usize + old_dims[1] * g[2] as usize);
                        if index[flat] != u32::MAX {
                            out.push(([i, j, k], index[flat]));
                        }
                    }
                }
                out
            })
            .collect();
        let (ijk, from): (Vec<[u32; 3]>, Vec<u32>) = slices.into_iter().flatten().unzip();
        if ijk.is_empty() {
            return Err(AnatomyError::Degenerate("reoriented heart has no voxel"));
        }
        let mut mesh = VoxelMesh::from_active_cells(h, origin, dims, ijk)?;
        let turn = |v: [f32; 3]| {
            let r = math::mat_vec(&rot, v.map(f64::from));
            r.map(|x| x as f32)
        };
        let mut uvc = Uvc::with_len(mesh.len());
        for (n, &o) in from.iter().enumerate() {
            let o = o as usize;
            mesh.fibre[n] = turn(m.fibre[o]);
            mesh.sheet[n] = turn(m.sheet[o]);
            mesh.normal[n] = turn(m.normal[o]);
            uvc.ab[n] = self.uvc.ab[o];
            uvc.tm[n] = self.uvc.tm[o];
            uvc.rt[n] = self.uvc.rt[o];
            uvc.tv[n] = self.uvc.tv[o];
        }
        let mut heart = Heart::assemble(
            self.subject_id.clone(),
            self.source.clone(),
            self.sex,
            self.age_years,
            mesh,
            uvc,
            *target,
            &self.tissue_rules,
        )?;
        heart.electrodes = self.electrodes.clone();
        heart.cavity_volume_ml = self.cavity_volume_ml;
        Ok(heart)
    }

    /// Re-applies other tissue rules (cell types, fast layer, IKs, endocardial activation):
    /// sites and schedule are placed anew; zones are reset to healthy (re-apply
    /// [`infarct::apply`] after this).
    pub fn set_tissue_rules(&mut self, rules: &TissueRules) -> Result<(), AnatomyError> {
        self.mesh.zone.fill(cardiotwin_solver::Zone::Healthy);
        (self.activation_sites, self.stimulus_schedule) =
            fields::apply_rules_and_sites(&mut self.mesh, &self.uvc, rules)?;
        self.tissue_rules = *rules;
        Ok(())
    }

    /// Cube root of the myocardial volume in mm: the paper's "cardiac length".
    pub fn cardiac_length_mm(&self) -> f64 {
        (self.myocardial_volume_ml * 1000.0).cbrt()
    }
}
