//! Voxel hexahedral mesh stored as compact arrays of active cells (structure of arrays), so the
//! time loop walks contiguous memory and neighbours are plain indices.

use serde::{Deserialize, Serialize};

/// Marks a missing face neighbour (a no-flux boundary).
pub const NO_NEIGHBOUR: u32 = u32::MAX;

/// Transmural cell type; the ionic models carry a variant per type.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[repr(u8)]
pub enum CellType {
    #[default]
    Endo = 0,
    Mid = 1,
    Epi = 2,
}

/// Tissue zone; scenario remodelling (ischemia, border zone, infarct core) keys off it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[repr(u8)]
pub enum Zone {
    #[default]
    Healthy = 0,
    BorderZone = 1,
    InfarctCore = 2,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum MeshError {
    #[error("voxel spacing {0} mm is outside 0.05..=5 mm")]
    Spacing(f64),
    #[error("mesh has no active cells")]
    Empty,
    #[error("cell {index} at ijk {ijk:?} lies outside the grid {dims:?}")]
    OutOfGrid {
        index: usize,
        ijk: [u32; 3],
        dims: [u32; 3],
    },
    #[error("cell {index} at ijk {ijk:?} is listed twice")]
    Duplicate { index: usize, ijk: [u32; 3] },
    #[error("field `{field}` has {got} values for {cells} cells")]
    FieldLength {
        field: &'static str,
        got: usize,
        cells: usize,
    },
}

/// A uniform voxel mesh of the active (myocardial) cells of a bounding grid.
///
/// Cell `c` sits at `origin_mm + spacing_mm * ijk[c]` (its centre). Per-cell fields are stored
/// as parallel arrays of length `len()`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VoxelMesh {
    pub spacing_mm: f64,
    /// Centre of grid voxel (0, 0, 0), in mm.
    pub origin_mm: [f64; 3],
    /// Size of the bounding grid in voxels.
    pub dims: [u32; 3],
    /// Grid index of each active cell.
    pub ijk: Vec<[u32; 3]>,
    /// Face neighbours in the order -x, +x, -y, +y, -z, +z; `NO_NEIGHBOUR` at a boundary.
    pub neighbours: Vec<[u32; 6]>,
    /// Unit fibre, sheet and sheet-normal directions per cell.
    pub fibre: Vec<[f32; 3]>,
    pub sheet: Vec<[f32; 3]>,
    pub normal: Vec<[f32; 3]>,
    pub cell_type: Vec<CellType>,
    pub zone: Vec<Zone>,
    /// Multiplier of the conductivity tensor (fast endocardial layer x4, infarct x0.5).
    pub conductivity_multiplier: Vec<f32>,
    /// Multiplier of the slow delayed rectifier IKs (apicobasal gradient).
    pub iks_scale: Vec<f32>,
}

impl VoxelMesh {
    /// Builds a mesh from the active cells of a grid, with fibres along x, sheets along y,
    /// endocardial cells in the healthy zone and unit multipliers; callers then set the fields.
    pub fn from_active_cells(
        spacing_mm: f64,
        origin_mm: [f64; 3],
        dims: [u32; 3],
        ijk: Vec<[u32; 3]>,
    ) -> Result<Self, MeshError> {
        if !(0.05..=5.0).contains(&spacing_mm) {
            return Err(MeshError::Spacing(spacing_mm));
        }
        if ijk.is_empty() {
            return Err(MeshError::Empty);
        }
        let n = ijk.len();
        let grid_len = dims.iter().map(|&d| d as usize).product::<usize>();
        let flat = |p: [u32; 3]| {
            p[0] as usize + dims[0] as usize * (p[1] as usize + dims[1] as usize * p[2] as usize)
        };
        let mut index = vec![NO_NEIGHBOUR; grid_len];
        for (c, &p) in ijk.iter().enumerate() {
            if p.iter().zip(dims.iter()).any(|(&a, &d)| a >= d) {
                return Err(MeshError::OutOfGrid {
                    index: c,
                    ijk: p,
                    dims,
                });
            }
            let slot = &mut index[flat(p)];
            if *slot != NO_NEIGHBOUR {
                return Err(MeshError::Duplicate { index: c, ijk: p });
            }
            *slot = c as u32;
        }
        let neighbours = ijk
            .iter()
            .map(|&p| {
                let mut nb = [NO_NEIGHBOUR; 6];
                for axis in 0..3 {
                    if p[axis] > 0 {
                        let mut q = p;
                        q[axis] -= 1;
                        nb[2 * axis] = index[flat(q)];
                    }
                    if p[axis] + 1 < dims[axis] {
                        let mut q = p;
                        q[axis] += 1;
                        nb[2 * axis + 1] = index[flat(q)];
                    }
                }
                nb
            })
            .collect();
        Ok(Self {
            spacing_mm,
            origin_mm,
            dims,
            ijk,
            neighbours,
            fibre: vec![[1.0, 0.0, 0.0]; n],
            sheet: vec![[0.0, 1.0, 0.0]; n],
            normal: vec![[0.0, 0.0, 1.0]; n],
            cell_type: vec![CellType::Endo; n],
            zone: vec![Zone::Healthy; n],
            conductivity_multiplier: vec![1.0; n],
            iks_scale: vec![1.0; n],
        })
    }

    /// A full box of `dims` voxels, e.g. the Niederer slab.
    pub fn cuboid(spacing_mm: f64, dims: [u32; 3]) -> Result<Self, MeshError> {
        let mut ijk = Vec::with_capacity(dims.iter().map(|&d| d as usize).product());
        for k in 0..dims[2] {
            for j in 0..dims[1] {
                for i in 0..dims[0] {
                    ijk.push([i, j, k]);
                }
            }
        }
        Self::from_active_cells(spacing_mm, [0.0; 3], dims, ijk)
    }

    pub fn len(&self) -> usize {
        self.ijk.len()
    }

    pub fn is_empty(&self) -> bool {
        self.ijk.is_empty()
    }

    pub fn cell_volume_mm3(&self) -> f64 {
        self.spacing_mm.powi(3)
    }

    /// Centre of cell `c` in mm.
    pub fn centre_mm(&self, c: usize) -> [f64; 3] {
        let p = self.ijk[c];
        std::array::from_fn(|a| self.origin_mm[a] + self.spacing_mm * f64::from(p[a]))
    }

    /// Checks that every per-cell field has one value per cell (after callers edited them).
    pub fn validate(&self) -> Result<(), MeshError> {
        let cells = self.len();
        let lens = [
            ("neighbours", self.neighbours.len()),
            ("fibre", self.fibre.len()),
            ("sheet", self.sheet.len()),
            ("normal", self.normal.len()),
            ("cell_type", self.cell_type.len()),
            ("zone", self.zone.len()),
            (
                "conductivity_multiplier",
                self.conductivity_multiplier.len(),
            ),
            ("iks_scale", self.iks_scale.len()),
        ];
        for (field, got) in lens {
            if got != cells {
                return Err(MeshError::FieldLength { field, got, cells });
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cuboid_neighbours_are_faces_and_boundaries_are_marked() {
        let m = VoxelMesh::cuboid(0.5, [3, 2, 2]).expect("valid cuboid");
        assert_eq!(m.len(), 12);
        // Cell 0 at (0,0,0): no -x/-y/-z neighbour, +x is cell 1, +y is cell 3, +z is cell 6.
        assert_eq!(
            m.neighbours[0],
            [NO_NEIGHBOUR, 1, NO_NEIGHBOUR, 3, NO_NEIGHBOUR, 6]
        );
        assert_eq!(m.centre_mm(1), [0.5, 0.0, 0.0]);
        m.validate().expect("fields consistent");
    }

    #[test]
    fn bad_cells_are_refused() {
        assert_eq!(
            VoxelMesh::from_active_cells(1.0, [0.0; 3], [2, 2, 2], vec![[0, 0, 0], [0, 0, 0]]),
            Err(MeshError::Duplicate {
                index: 1,
                ijk: [0, 0, 0]
            })
        );
        assert!(matches!(
            VoxelMesh::from_active_cells(1.0, [0.0; 3], [2, 2, 2], vec![[2, 0, 0]]),
            Err(MeshError::OutOfGrid { .. })
        ));
        assert_eq!(
            VoxelMesh::cuboid(0.0, [1, 1, 1]),
            Err(MeshError::Spacing(0.0))
        );
    }
}
