//! Orthotropic conductivity tensors from the local fibre frame. The one place the tensor is
//! built: the diffusion operator and the lead fields both use it.

use serde::{Deserialize, Serialize};

use crate::mesh::VoxelMesh;

/// Conductivities along fibre, sheet and sheet-normal, in S/m (= mS/mm).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Conductivity {
    pub fibre_s_per_m: f64,
    pub sheet_s_per_m: f64,
    pub normal_s_per_m: f64,
}

impl Conductivity {
    /// Niederer et al. 2011 monodomain values (harmonic means of intra- and extracellular),
    /// transversely isotropic.
    pub const NIEDERER_2011: Self = Self {
        fibre_s_per_m: 0.133_417_7,
        sheet_s_per_m: 0.017_606_2,
        normal_s_per_m: 0.017_606_2,
    };

    /// The paper's tissue (Smith et al. 2025, its MonoAlg3D configuration at 0.5 mm): 0.217 S/m
    /// along the fibres, 0.154 S/m across and normal to them (about 0.70 / 0.52 m/s there).
    pub const SMITH_2025: Self = Self {
        fibre_s_per_m: 0.217,
        sheet_s_per_m: 0.154,
        normal_s_per_m: 0.154,
    };

    /// The spacing [`Conductivity::SMITH_2025`] was tuned at, mm.
    pub const SMITH_2025_DX_MM: f64 = 0.5;

    /// sigma = s_f f f^T + s_s s s^T + s_n n n^T, scaled by the cell's conductivity multiplier.
    pub fn tensor(&self, mesh: &VoxelMesh, cell: usize) -> [[f64; 3]; 3] {
        let scale = f64::from(mesh.conductivity_multiplier[cell]);
        let axes = [
            (self.fibre_s_per_m, mesh.fibre[cell]),
            (self.sheet_s_per_m, mesh.sheet[cell]),
            (self.normal_s_per_m, mesh.normal[cell]),
        ];
        let mut t = [[0.0; 3]; 3];
        for (s, v) in axes {
            for (i, row) in t.iter_mut().enumerate() {
                for (j, entry) in row.iter_mut().enumerate() {
                    *entry += scale * s * f64::from(v[i]) * f64::from(v[j]);
                }
            }
        }
        t
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tensor_of_axis_aligned_fibres_is_diagonal() {
        let mut mesh = VoxelMesh::cuboid(1.0, [1, 1, 1]).expect("one cell");
        mesh.conductivity_multiplier[0] = 2.0;
        let t = Conductivity::NIEDERER_2011.tensor(&mesh, 0);
        assert!((t[0][0] - 2.0 * 0.133_417_7).abs() < 1e-12);
        assert!((t[1][1] - 2.0 * 0.017_606_2).abs() < 1e-12);
        assert_eq!(t[0][1], 0.0);
    }
}
