//! Import of the DTI004 subject (`data/dti004`, Camps et al. 2024, MIT): the nodes of a
//! tetrahedral biventricular mesh in cm with per-node fibres, sheets, normals and Cobiveco
//! coordinates, the LV / RV endocardial node lists and the ten electrodes, all in one scanner
//! frame (x left, y posterior, z superior). The tetrahedra are not in the data, so the
//! myocardium is recovered from the nodes alone (see [`Dti004::voxelise`]).

use crate::electrodes::ElectrodeSet;
use crate::fields::{self, TissueRules};
use crate::math::{self, Vec3};
use crate::spatial::PointGrid;
use crate::{AnatomyError, CardiacOrientation, Heart, HeartSource, ParseError, Uvc};
use cardiotwin_solver::VoxelMesh;
use rayon::prelude::*;
use std::path::Path;

/// File names inside the DTI004 directory, in the order of [`Dti004Sources`]' fields.
pub const FILE_NAMES: [&str; 11] = [
    "DTI004_coarse_xyz.csv",
    "DTI004_coarse_nodefield_fibre.csv",
    "DTI004_coarse_nodefield_sheet.csv",
    "DTI004_coarse_nodefield_normal.csv",
    "DTI004_coarse_nodefield_ab.csv",
    "DTI004_coarse_nodefield_tm.csv",
    "DTI004_coarse_nodefield_rt.csv",
    "DTI004_coarse_nodefield_tv.csv",
    "DTI004_coarse_boundarynodefield_lvendo.csv",
    "DTI004_coarse_boundarynodefield_rvendo.csv",
    "DTI004_electrode_xyz.csv",
];

/// The subject's clinical ECG, QRS only from its onset (`DTI004_clinical_full_ecg.csv` holds
/// the whole beat): one row per lead of [`CLINICAL_LEADS`], 1 kHz, in the source's own
/// amplitude units.
pub const CLINICAL_QRS_FILE: &str = "DTI004_clinical_qrs_ecg.csv";
/// The leads of the clinical ECG files, in row order.
pub const CLINICAL_LEADS: [&str; 8] = ["I", "II", "V1", "V2", "V3", "V4", "V5", "V6"];
/// Sampling rate of the clinical ECG files.
pub const CLINICAL_SAMPLE_RATE_HZ: f64 = 1000.0;

/// A recorded ECG of the subject: `(lead, samples)` in [`CLINICAL_LEADS`] order.
#[derive(Debug, Clone, PartialEq)]
pub struct ClinicalEcg {
    pub leads: Vec<(&'static str, Vec<f64>)>,
}

impl ClinicalEcg {
    /// Parses one of the clinical ECG files: eight rows of equally many finite numbers.
    pub fn parse(file: &str, text: &str) -> Result<Self, ParseError> {
        let cols = text
            .lines()
            .map(str::trim)
            .find(|l| !l.is_empty())
            .map_or(0, |l| l.split(',').count());
        if cols == 0 {
            return Err(ParseError::new(file, "line 1", "the file is empty"));
        }
        let values = parse_table(file, text, cols)?;
        let rows = values.len() / cols;
        if rows != CLINICAL_LEADS.len() {
            return Err(ParseError::new(
                file,
                "end of file",
                format!(
                    "{rows} rows, expected one per lead {}",
                    CLINICAL_LEADS.join(", ")
                ),
            ));
        }
        Ok(Self {
            leads: CLINICAL_LEADS
                .iter()
                .zip(values.chunks_exact(cols))
                .map(|(&lead, row)| (lead, row.to_vec()))
                .collect(),
        })
    }

    /// Reads the subject's clinical QRS ([`CLINICAL_QRS_FILE`]) from its directory.
    pub fn read_qrs(dir: &Path) -> Result<Self, AnatomyError> {
        let p = dir.join(CLINICAL_QRS_FILE);
        let text = std::fs::read_to_string(&p).map_err(|e| AnatomyError::io(&p, e))?;
        Self::parse(&p.display().to_string(), &text).map_err(AnatomyError::Parse)
    }

    /// The samples of one lead.
    pub fn lead(&self, name: &str) -> Option<&[f64]> {
        self.leads
            .iter()
            .find(|(l, _)| *l == name)
            .map(|(_, v)| v.as_slice())
    }
}

/// The texts of the DTI004 files (for parsing from memory, e.g. in tests or from a bag).
#[derive(Debug, Clone, Copy)]
pub struct Dti004Sources<'a> {
    pub xyz: &'a str,
    pub fibre: &'a str,
    pub sheet: &'a str,
    pub normal: &'a str,
    pub ab: &'a str,
    pub tm: &'a str,
    pub rt: &'a str,
    pub tv: &'a str,
    pub lv_endo: &'a str,
    pub rv_endo: &'a str,
    pub electrodes: &'a str,
}

/// The parsed subject, converted to mm.
#[derive(Debug, Clone, PartialEq)]
pub struct Dti004 {
    pub nodes_mm: Vec<Vec3>,
    pub fibre: Vec<Vec3>,
    pub sheet: Vec<Vec3>,
    pub normal: Vec<Vec3>,
    pub ab: Vec<f64>,
    pub tm: Vec<f64>,
    pub rt: Vec<f64>,
    pub tv: Vec<f64>,
    pub lv_endo: Vec<u32>,
    pub rv_endo: Vec<u32>,
    /// In the order LA, RA, LL, RL, V1..V6 of the file; see [`Dti004::electrode_set`].
    pub electrodes_file_order_mm: [Vec3; 10],
}

/// Parses a table of `cols` comma-separated finite numbers per line (blank lines skipped).
pub fn parse_table(file: &str, text: &str, cols: usize) -> Result<Vec<f64>, ParseError> {
    let mut out = Vec::new();
    for (ln, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let mut k = 0;
        for field in line.split(',') {
            k += 1;
            if k > cols {
                return Err(ParseError::at(
                    file,
                    ln + 1,
                    k,
                    format!("expected {cols} fields, found more"),
                ));
            }
            let v: f64 = field.trim().parse().map_err(|_| {
                ParseError::at(
                    file,
                    ln + 1,
                    k,
                    format!("`{}` is not a number", field.trim()),
                )
            })?;
            if !v.is_finite() {
                return Err(ParseError::at(
                    file,
                    ln + 1,
                    k,
                    format!("`{}` is not finite", field.trim()),
                ));
            }
            out.push(v);
        }
        if k < cols {
            return Err(ParseError::at(
                file,
                ln + 1,
                k,
                format!("expected {cols} fields, found {k} (truncated line?)"),
            ));
        }
    }
    Ok(out)
}

fn vec3s(v: &[f64], unit: f64) -> Vec<Vec3> {
    v.chunks_exact(3)
        .map(|c| [c[0] * unit, c[1] * unit, c[2] * unit])
        .collect()
}

fn expect_rows(file: &str, got: usize, want: usize) -> Result<(), ParseError> {
    if got == want {
        Ok(())
    } else {
        Err(ParseError::new(
            file,
            "end of file",
            format!("{got} rows, but the node file has {want} (truncated or from another mesh)"),
        ))
    }
}

impl Dti004 {
    /// Parses the eleven texts. Every per-node file must have one row per node; node lists
    /// must index existing nodes; coordinates lie in [0, 1]. The electrode file has the ten
    /// electrodes LA, RA, LL, RL, V1..V6; the file in the data set has 13 rows whose first
    /// three repeat rows 4-6 (LA, RA, LL), and those are dropped; any other count is refused.
    pub fn parse(s: &Dti004Sources<'_>) -> Result<Self, ParseError> {
        let f = FILE_NAMES;
        let nodes_mm = vec3s(&parse_table(f[0], s.xyz, 3)?, 10.0);
        let n = nodes_mm.len();
        if n < 4 {
            return Err(ParseError::new(
                f[0],
                "end of file",
                format!("only {n} nodes"),
            ));
        }
        let mut vecs = Vec::new();
        for (k, text) in [(1, s.fibre), (2, s.sheet), (3, s.normal)] {
            let v = vec3s(&parse_table(f[k], text, 3)?, 1.0);
            expect_rows(f[k], v.len(), n)?;
            vecs.push(v);
        }
        let mut scalars = Vec::new();
        for (k, text) in [(4, s.ab), (5, s.tm), (6, s.rt), (7, s.tv)] {
            let v = parse_table(f[k], text, 1)?;
            expect_rows(f[k], v.len(), n)?;
            if let Some(i) = v.iter().position(|x| !(-1e-6..=1.0 + 1e-6).contains(x)) {
                return Err(ParseError::new(
                    f[k],
                    format!("row {}", i + 1),
                    format!("{} outside [0, 1]", v[i]),
                ));
            }
            scalars.push(v);
        }
        let list = |k: usize, text: &str| -> Result<Vec<u32>, ParseError> {
            parse_table(f[k], text, 1)?
                .into_iter()
                .enumerate()
                .map(|(i, v)| {
                    if v.fract() == 0.0 && v >= 0.0 && (v as usize) < n {
                        Ok(v as u32)
                    } else {
                        Err(ParseError::new(
                            f[k],
                            format!("row {}", i + 1),
                            format!("{v} is not a node index below {n}"),
                        ))
                    }
                })
                .collect()
        };
        let lv_endo = list(8, s.lv_endo)?;
        let rv_endo = list(9, s.rv_endo)?;
        if lv_endo.is_empty() || rv_endo.is_empty() {
            return Err(ParseError::new(
                f[8],
                "end of file",
                "an endocardial node list is empty",
            ));
        }
        let e = vec3s(&parse_table(f[10], s.electrodes, 3)?, 10.0);
        let e10: &[Vec3] = match e.len() {
            10 => &e,
            13 if e[0..3] == e[3..6] => &e[3..],
            k => {
                return Err(ParseError::new(
                    f[10],
                    "end of file",
                    format!("{k} electrode rows; expected 10 (LA, RA, LL, RL, V1..V6)"),
                ));
            }
        };
        let mut electrodes_file_order_mm = [[0.0; 3]; 10];
        electrodes_file_order_mm.copy_from_slice(e10);
        let mut vecs = vecs.into_iter();
        let mut scalars = scalars.into_iter();
        let mut next_v = || vecs.next().unwrap_or_default();
        let (fibre, sheet, normal) = (next_v(), next_v(), next_v());
        let mut next_s = || scalars.next().unwrap_or_default();
        let (ab, tm, rt, tv) = (next_s(), next_s(), next_s(), next_s());
        Ok(Self {
            nodes_mm,
            fibre,
            sheet,
            normal,
            ab,
            tm,
            rt,
            tv,
            lv_endo,
            rv_endo,
            electrodes_file_order_mm,
        })
    }

    /// Reads the files from a directory (names in [`FILE_NAMES`]) and parses them; errors name
    /// the full path.
    pub fn from_dir(dir: &Path) -> Result<Self, AnatomyError> {
        let mut texts = Vec::with_capacity(11);
        for name in &FILE_NAMES {
            let p = dir.join(name);
            texts.push(std::fs::read_to_string(&p).map_err(|e| AnatomyError::io(&p, e))?);
        }
        let t = |k: usize| texts[k].as_str();
        let src = Dti004Sources {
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
        };
        Self::parse(&src).map_err(|mut e| {
            e.file = dir.join(&e.file).display().to_string();
            AnatomyError::Parse(e)
        })
    }

    /// The subject's electrodes as a baseline set in [`crate::Electrode::ALL`] order.
    pub fn electrode_set(&self) -> ElectrodeSet {
        let e = &self.electrodes_file_order_mm;
        // File order LA, RA, LL, RL, V1..V6 -> RA, LA, LL, RL, V1..V6.
        let mut p = *e;
        p[0] = e[1];
        p[1] = e[0];
        ElectrodeSet::baseline("DTI004", p)
    }

    /// Median distance from a node to its nearest other node, mm (sampled).
    pub fn node_spacing_mm(&self) -> f64 {
        let grid = PointGrid::new(&self.nodes_mm, 4.0);
        let mut buf = Vec::new();
        let mut d: Vec<f64> = (0..self.nodes_mm.len())
            .step_by(7)
            .filter_map(|i| {
                grid.within(self.nodes_mm[i], 8.0, &mut buf);
                buf.iter()
                    .filter(|&&j| j != i)
                    .map(|&j| math::norm(math::sub(self.nodes_mm[j], self.nodes_mm[i])))
                    .filter(|&x| x > 1e-9)
                    .min_by(f64::total_cmp)
            })
            .collect();
        d.sort_by(f64::total_cmp);
        d.get(d.len() / 2).copied().unwrap_or(1.0)
    }

    /// Voxelises the point cloud at `spacing_mm`. Inside test, with `s` the median node
    /// spacing: a voxel centre is myocardium when its nearest node is within `s` and, if that
    /// node is on the boundary, the centre lies on the inner side of the boundary's tangent
    /// plane there. A node is on the boundary when the centroid of its neighbours within
    /// `2.5 s` is offset from it by more than `0.2 * 2.5 s` (an interior node's neighbours
    /// surround it; a surface node's lie on one side, offset about 3/8 of the radius); that
    /// offset is the inward normal. This half-space test follows the surface to within the
    /// node spacing without the outward bias a plain distance threshold has (about the
    /// threshold times the surface area, tens of ml here). Each voxel takes the fibre, sheet
    /// (re-orthonormalised) and coordinates of its nearest node.
    pub fn voxelise(&self, spacing_mm: f64) -> Result<Heart, AnatomyError> {
        AnatomyError::check_range("spacing_mm", spacing_mm, 0.1, 5.0, "must be 0.1..5 mm")?;
        let h = spacing_mm;
        let s = self.node_spacing_mm();
        let grid = PointGrid::new(&self.nodes_mm, (2.5 * s).max(h));
        let radius = 2.5 * s;
        let mut buf = Vec::new();
        let inward: Vec<Option<Vec3>> = self
            .nodes_mm
            .iter()
            .map(|&p| {
                grid.within(p, radius, &mut buf);
                if buf.len() < 2 {
                    return None;
                }
                let mut c = [0.0; 3];
                for &j in &buf {
                    c = math::add(c, math::sub(self.nodes_mm[j], p));
                }
                let m = math::scale(c, 1.0 / (buf.len() - 1) as f64);
                (math::norm(m) > 0.2 * radius)
                    .then(|| math::normalise(m))
                    .flatten()
            })
            .collect();
        let (origin, dims) = crate::parametric::voxel_grid(self.nodes_mm.iter().copied(), h)?;
        // One z-slice per task, concatenated in order (independent of the thread count).
        let slices: Vec<Vec<([u32; 3], usize)>> = (0..dims[2])
            .into_par_iter()
            .map(|k| {
                let mut out = Vec::new();
                for j in 0..dims[1] {
                    for i in 0..dims[0] {
                        let p = [
                            origin[0] + h * f64::from(i),
                            origin[1] + h * f64::from(j),
                            origin[2] + h * f64::from(k),
                        ];
                        let Some((q, _)) = grid.nearest(p, s) else {
                            continue;
                        };
                        if let Some(nin) = inward[q]
                            && math::dot(math::sub(p, self.nodes_mm[q]), nin) < 0.0
                        {
                            continue;
                        }
                        out.push(([i, j, k], q));
                    }
                }
                out
            })
            .collect();
        let (ijk, node_of): (Vec<[u32; 3]>, Vec<usize>) = slices.into_iter().flatten().unzip();
        if ijk.is_empty() {
            return Err(AnatomyError::Degenerate(
                "no voxel inside the DTI004 point cloud",
            ));
        }
        let mut mesh = VoxelMesh::from_active_cells(h, origin, dims, ijk)?;
        let mut uvc = Uvc::with_len(mesh.len());
        for (c, &q) in node_of.iter().enumerate() {
            let fr = fields::orthonormalise(self.fibre[q], self.sheet[q])
                .or_else(|| fields::orthonormalise(self.fibre[q], self.normal[q]))
                .unwrap_or([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);
            mesh.fibre[c] = fr[0];
            mesh.sheet[c] = fr[1];
            mesh.normal[c] = fr[2];
            uvc.ab[c] = self.ab[q].clamp(0.0, 1.0) as f32;
            uvc.tm[c] = self.tm[q].clamp(0.0, 1.0) as f32;
            uvc.rt[c] = self.rt[q].clamp(0.0, 1.0) as f32;
            uvc.tv[c] = if self.tv[q] >= 0.5 { 1.0 } else { 0.0 };
        }
        let orientation = CardiacOrientation::from_axes(self.long_axis(), self.rv_to_lv())?;
        let mut heart = Heart::assemble(
            "DTI004".to_owned(),
            HeartSource::Dti004 {
                nodes: self.nodes_mm.len(),
            },
            None,
            None,
            mesh,
            uvc,
            orientation,
            &TissueRules::default(),
        )?;
        heart.electrodes = Some(self.electrode_set());
        Ok(heart)
    }

    fn centroid(&self, keep: impl Fn(usize) -> bool) -> Vec3 {
        let mut c = [0.0; 3];
        let mut k = 0.0;
        for (i, &p) in self.nodes_mm.iter().enumerate() {
            if keep(i) {
                c = math::add(c, p);
                k += 1.0;
            }
        }
        math::scale(c, 1.0 / f64::max(k, 1.0))
    }

    /// Apex to base: centroid of nodes with ab > 0.9 minus that of nodes with ab < 0.1.
    pub fn long_axis(&self) -> Vec3 {
        math::sub(
            self.centroid(|i| self.ab[i] > 0.9),
            self.centroid(|i| self.ab[i] < 0.1),
        )
    }

    /// RV endocardium centroid to LV endocardium centroid.
    pub fn rv_to_lv(&self) -> Vec3 {
        let mut lv = vec![false; self.nodes_mm.len()];
        let mut rv = vec![false; self.nodes_mm.len()];
        self.lv_endo.iter().for_each(|&i| lv[i as usize] = true);
        self.rv_endo.iter().for_each(|&i| rv[i as usize] = true);
        math::sub(self.centroid(|i| lv[i]), self.centroid(|i| rv[i]))
    }
}
