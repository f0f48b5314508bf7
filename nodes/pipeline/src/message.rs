//! Between the Anatomy message and the solver's mesh: the one place this mapping lives, for
//! every node that publishes or receives an anatomy (the bus itself knows nothing of meshes).

use cardiotwin_msgs::Anatomy;
use cardiotwin_solver::{CellType, MeshError, VoxelMesh, Zone};

#[derive(Debug, thiserror::Error)]
pub enum AnatomyMsgError {
    #[error("Anatomy.{field}: {got} values for {cells} cells (expected {per_cell} per cell)")]
    FieldLength {
        field: &'static str,
        got: usize,
        cells: usize,
        per_cell: usize,
    },
    #[error("Anatomy.{field}[{index}]: invalid value {value}")]
    Value {
        field: &'static str,
        index: usize,
        value: u8,
    },
    #[error("Anatomy: {0}")]
    Mesh(#[from] MeshError),
}

fn triples(field: &'static str, v: &[f32], cells: usize) -> Result<Vec<[f32; 3]>, AnatomyMsgError> {
    if v.len() != 3 * cells {
        return Err(AnatomyMsgError::FieldLength {
            field,
            got: v.len(),
            cells,
            per_cell: 3,
        });
    }
    Ok(v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect())
}

/// Rebuilds the voxel mesh (neighbours included) that an Anatomy message describes.
pub fn mesh_from_anatomy(a: &Anatomy) -> Result<VoxelMesh, AnatomyMsgError> {
    let cells = a.cell_type.len();
    if a.ijk.len() != 3 * cells {
        return Err(AnatomyMsgError::FieldLength {
            field: "ijk",
            got: a.ijk.len(),
            cells,
            per_cell: 3,
        });
    }
    let ijk = a.ijk.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
    let mut mesh = VoxelMesh::from_active_cells(a.spacing_mm, a.origin_mm, a.dims, ijk)?;
    mesh.fibre = triples("fibre", &a.fibre, cells)?;
    mesh.sheet = triples("sheet", &a.sheet, cells)?;
    mesh.normal = triples("normal", &a.normal, cells)?;
    mesh.cell_type = a
        .cell_type
        .iter()
        .enumerate()
        .map(|(i, &t)| match t {
            0 => Ok(CellType::Endo),
            1 => Ok(CellType::Mid),
            2 => Ok(CellType::Epi),
            value => Err(AnatomyMsgError::Value {
                field: "cell_type",
                index: i,
                value,
            }),
        })
        .collect::<Result<_, _>>()?;
    if a.zone.len() != cells {
        return Err(AnatomyMsgError::FieldLength {
            field: "zone",
            got: a.zone.len(),
            cells,
            per_cell: 1,
        });
    }
    mesh.zone = a
        .zone
        .iter()
        .enumerate()
        .map(|(i, &z)| match z {
            0 => Ok(Zone::Healthy),
            1 => Ok(Zone::BorderZone),
            2 => Ok(Zone::InfarctCore),
            value => Err(AnatomyMsgError::Value {
                field: "zone",
                index: i,
                value,
            }),
        })
        .collect::<Result<_, _>>()?;
    mesh.conductivity_multiplier = a.conductivity_multiplier.clone();
    mesh.iks_scale = a.iks_scale.clone();
    mesh.validate()?;
    Ok(mesh)
}

/// The mesh part of an Anatomy message (the caller fills subject, sites and electrodes).
pub fn anatomy_from_mesh(mesh: &VoxelMesh) -> Anatomy {
    let flat = |v: &[[f32; 3]]| v.iter().flatten().copied().collect::<Vec<f32>>();
    Anatomy {
        spacing_mm: mesh.spacing_mm,
        origin_mm: mesh.origin_mm,
        dims: mesh.dims,
        ijk: mesh.ijk.iter().flatten().copied().collect(),
        fibre: flat(&mesh.fibre),
        sheet: flat(&mesh.sheet),
        normal: flat(&mesh.normal),
        cell_type: mesh.cell_type.iter().map(|&t| t as u8).collect(),
        zone: mesh.zone.iter().map(|&z| z as u8).collect(),
        conductivity_multiplier: mesh.conductivity_multiplier.clone(),
        iks_scale: mesh.iks_scale.clone(),
        ..Anatomy::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mesh_survives_the_message_and_bad_fields_are_named() {
        let mut mesh = VoxelMesh::cuboid(1.0, [3, 2, 1]).expect("mesh");
        mesh.cell_type[1] = CellType::Epi;
        mesh.zone[2] = Zone::InfarctCore;
        let msg = anatomy_from_mesh(&mesh);
        assert_eq!(mesh_from_anatomy(&msg).expect("back"), mesh);
        let mut bad = msg.clone();
        bad.fibre.pop();
        let e = mesh_from_anatomy(&bad).expect_err("short fibre field");
        assert!(e.to_string().contains("Anatomy.fibre"), "{e}");
        let mut bad = msg;
        bad.zone[0] = 9;
        assert!(
            mesh_from_anatomy(&bad)
                .expect_err("zone 9")
                .to_string()
                .contains("zone[0]")
        );
    }
}
