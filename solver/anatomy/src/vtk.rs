//! Legacy VTK export (`.vtk`, opens in ParaView): the heart as an unstructured grid of voxel
//! cells with every per-cell field, and electrode sets as labelled points.

use crate::electrodes::ElectrodeSet;
use crate::{AnatomyError, Heart};
use std::collections::HashMap;
use std::io::Write;

/// Body encoding of the legacy file. Binary is big-endian, as the legacy format requires.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VtkEncoding {
    Ascii,
    Binary,
}

struct Out<W: Write> {
    w: W,
    enc: VtkEncoding,
}

impl<W: Write> Out<W> {
    fn line(&mut self, s: &str) -> std::io::Result<()> {
        self.w.write_all(s.as_bytes())?;
        self.w.write_all(b"\n")
    }

    fn f32s(&mut self, v: impl Iterator<Item = f32>, per_line: usize) -> std::io::Result<()> {
        match self.enc {
            VtkEncoding::Binary => {
                for x in v {
                    self.w.write_all(&x.to_be_bytes())?;
                }
                self.w.write_all(b"\n")
            }
            VtkEncoding::Ascii => {
                for (k, x) in v.enumerate() {
                    if k > 0 {
                        self.w
                            .write_all(if k % per_line == 0 { b"\n" } else { b" " })?;
                    }
                    write!(self.w, "{x}")?;
                }
                self.w.write_all(b"\n")
            }
        }
    }

    fn i32s(&mut self, v: impl Iterator<Item = i32>, per_line: usize) -> std::io::Result<()> {
        match self.enc {
            VtkEncoding::Binary => {
                for x in v {
                    self.w.write_all(&x.to_be_bytes())?;
                }
                self.w.write_all(b"\n")
            }
            VtkEncoding::Ascii => {
                for (k, x) in v.enumerate() {
                    if k > 0 {
                        self.w
                            .write_all(if k % per_line == 0 { b"\n" } else { b" " })?;
                    }
                    write!(self.w, "{x}")?;
                }
                self.w.write_all(b"\n")
            }
        }
    }

    fn header(&mut self, title: &str) -> std::io::Result<()> {
        self.line("# vtk DataFile Version 3.0")?;
        // The title line is at most 255 characters, one line.
        let t: String = title.chars().filter(|c| *c != '\n').take(200).collect();
        self.line(&t)?;
        self.line(match self.enc {
            VtkEncoding::Ascii => "ASCII",
            VtkEncoding::Binary => "BINARY",
        })
    }
}

/// Writes `heart` as a legacy VTK unstructured grid of VTK_VOXEL cells (corners shared), with
/// cell data: ab, tm, rt, tv, cell_type (0 endo, 1 mid, 2 epi), zone (0 healthy, 1 border zone,
/// 2 core), conductivity_multiplier, iks_scale, activation (index + 1 of the activation site a cell
/// belongs to, 0 none) and the fibre, sheet and normal vectors. Coordinates are mm in the
/// heart's frame.
pub fn write_heart<W: Write>(heart: &Heart, w: W, enc: VtkEncoding) -> Result<(), AnatomyError> {
    let m = &heart.mesh;
    let n = m.len();
    let mut corner_index: HashMap<[u32; 3], i32> = HashMap::with_capacity(2 * n);
    let mut corners: Vec<[u32; 3]> = Vec::with_capacity(2 * n);
    let mut cells: Vec<[i32; 8]> = Vec::with_capacity(n);
    for p in &m.ijk {
        // VTK_VOXEL order: x fastest, then y, then z.
        let mut ids = [0i32; 8];
        for (k, id) in ids.iter_mut().enumerate() {
            let c = [
                p[0] + (k as u32 & 1),
                p[1] + ((k as u32 >> 1) & 1),
                p[2] + ((k as u32 >> 2) & 1),
            ];
            *id = *corner_index.entry(c).or_insert_with(|| {
                corners.push(c);
                (corners.len() - 1) as i32
            });
        }
        cells.push(ids);
    }
    let h = m.spacing_mm;
    let mut out = Out { w, enc };
    out.header(&format!(
        "cardiotwin heart {} ({} cells, {} mm)",
        heart.subject_id, n, h
    ))?;
    out.line("DATASET UNSTRUCTURED_GRID")?;
    out.line(&format!("POINTS {} float", corners.len()))?;
    out.f32s(
        corners.iter().flat_map(|c| {
            (0..3).map(move |a| (m.origin_mm[a] + h * (f64::from(c[a]) - 0.5)) as f32)
        }),
        3,
    )?;
    out.line(&format!("CELLS {} {}", n, 9 * n))?;
    out.i32s(
        cells
            .iter()
            .flat_map(|ids| std::iter::once(8).chain(ids.iter().copied())),
        9,
    )?;
    out.line(&format!("CELL_TYPES {n}"))?;
    out.i32s(std::iter::repeat_n(11, n), 1)?;
    out.line(&format!("CELL_DATA {n}"))?;
    let mut activation = vec![0f32; n];
    for (k, s) in heart.activation_sites.iter().enumerate() {
        for &c in &s.cells {
            activation[c as usize] = (k + 1) as f32;
        }
    }
    let scalars: [(&str, Vec<f32>); 9] = [
        ("ab", heart.uvc.ab.clone()),
        ("tm", heart.uvc.tm.clone()),
        ("rt", heart.uvc.rt.clone()),
        ("tv", heart.uvc.tv.clone()),
        (
            "cell_type",
            m.cell_type.iter().map(|&t| f32::from(t as u8)).collect(),
        ),
        ("zone", m.zone.iter().map(|&z| f32::from(z as u8)).collect()),
        ("conductivity_multiplier", m.conductivity_multiplier.clone()),
        ("iks_scale", m.iks_scale.clone()),
        ("activation", activation),
    ];
    for (name, v) in scalars {
        out.line(&format!("SCALARS {name} float 1"))?;
        out.line("LOOKUP_TABLE default")?;
        out.f32s(v.into_iter(), 9)?;
    }
    for (name, v) in [
        ("fibre", &m.fibre),
        ("sheet", &m.sheet),
        ("normal", &m.normal),
    ] {
        out.line(&format!("VECTORS {name} float"))?;
        out.f32s(v.iter().flat_map(|x| x.iter().copied()), 3)?;
    }
    out.w.flush()?;
    Ok(())
}

/// Writes electrode sets as legacy VTK PolyData points (10 per set) with point data
/// `electrode` (index in RA, LA, LL, RL, V1..V6) and `set_id`.
pub fn write_electrodes<W: Write>(
    sets: &[ElectrodeSet],
    w: W,
    enc: VtkEncoding,
) -> Result<(), AnatomyError> {
    let mut out = Out { w, enc };
    out.header(&format!("cardiotwin electrodes ({} sets)", sets.len()))?;
    out.line("DATASET POLYDATA")?;
    let np = 10 * sets.len();
    out.line(&format!("POINTS {np} float"))?;
    out.f32s(
        sets.iter().flat_map(|s| {
            s.positions_mm
                .iter()
                .flat_map(|p| p.iter().map(|&v| v as f32))
        }),
        3,
    )?;
    out.line(&format!("VERTICES {} {}", np, 2 * np))?;
    out.i32s((0..np as i32).flat_map(|i| [1, i]), 2)?;
    out.line(&format!("POINT_DATA {np}"))?;
    out.line("SCALARS electrode float 1")?;
    out.line("LOOKUP_TABLE default")?;
    out.f32s(sets.iter().flat_map(|_| (0..10).map(|k| k as f32)), 10)?;
    out.line("SCALARS set_id float 1")?;
    out.line("LOOKUP_TABLE default")?;
    out.f32s(
        sets.iter()
            .flat_map(|s| std::iter::repeat_n(s.id as f32, 10)),
        10,
    )?;
    out.w.flush()?;
    Ok(())
}
