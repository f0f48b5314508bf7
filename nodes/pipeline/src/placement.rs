//! Placing the ten electrodes around a heart: the study's baseline and its 42 transforms, or
//! a custom grid, as electrode sets.

use cardiotwin_anatomy::electrodes::ElectrodeSet as Placement;
use cardiotwin_anatomy::{AnatomyError, CardiacOrientation, Electrode, Heart, Transform};
use cardiotwin_msgs::{Anatomy, ElectrodeSet, ElectrodeSets, Header};

use crate::PipelineError;
use crate::params::PlacementParams;

/// Heart-centre to electrode offsets of the paper's supplement Table 1 (mm, x left,
/// y posterior, z superior), used when the anatomy brings no electrodes of its own.
pub const V6_OFFSET_MM: [f64; 3] = [116.0, 31.0, -7.0];
pub const RL_OFFSET_MM: [f64; 3] = [-170.0, -50.0, -207.0];

/// One transform of a custom grid, as the `transforms` parameter spells it.
#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct CustomTransform {
    name: String,
    #[serde(default)]
    translation_mm: [f64; 3],
    #[serde(default)]
    spin_deg: f64,
    #[serde(default)]
    verticality_deg: f64,
    #[serde(default)]
    tilt_deg: f64,
}

fn custom_transforms(json: &str) -> Result<Vec<Transform>, PipelineError> {
    let bad = |reason: String| PipelineError::Input {
        what: "parameter transforms".into(),
        reason,
    };
    let list: Vec<CustomTransform> = serde_json::from_str(json).map_err(|e| bad(e.to_string()))?;
    list.iter()
        .enumerate()
        .map(|(i, t)| {
            Transform::custom(
                &t.name,
                t.translation_mm,
                t.spin_deg,
                t.verticality_deg,
                t.tilt_deg,
            )
            .map_err(|e| bad(format!("[{i}] {:?}: {e}", t.name)))
        })
        .collect()
}

/// Where a heart sits and its own electrodes, if it brings them: what placing electrodes
/// needs of it, from a heart built here or an Anatomy received.
#[derive(Debug, Clone, PartialEq)]
pub struct HeartPose {
    pub centre_mm: [f64; 3],
    /// Spin, verticality and tilt.
    pub orientation_deg: [f64; 3],
    /// The ten electrodes' positions (30 values), or none.
    pub electrodes_mm: Vec<f64>,
}

impl HeartPose {
    pub fn of_heart(heart: &Heart) -> Self {
        Self {
            centre_mm: heart.centre_mm,
            orientation_deg: [
                heart.orientation.spin_deg,
                heart.orientation.verticality_deg,
                heart.orientation.tilt_deg,
            ],
            electrodes_mm: heart
                .electrodes
                .as_ref()
                .map(|e| e.positions_mm.iter().flatten().copied().collect())
                .unwrap_or_default(),
        }
    }

    pub fn of_anatomy(anatomy: &Anatomy) -> Self {
        Self {
            centre_mm: anatomy.centre_mm,
            orientation_deg: anatomy.orientation_deg,
            electrodes_mm: anatomy.electrodes_mm.clone(),
        }
    }
}

/// The electrode sets around a heart: `grid` is study, baseline or custom (then `transforms`
/// lists the transforms).
pub fn electrode_sets(
    anatomy: &HeartPose,
    params: &PlacementParams,
) -> Result<ElectrodeSets, PipelineError> {
    let (grid, transforms_json) = (params.grid.as_str(), params.transforms.as_str());
    let baseline = if anatomy.electrodes_mm.len() == 30 {
        let mut p = [[0.0; 3]; 10];
        for (i, c) in anatomy.electrodes_mm.chunks_exact(3).enumerate() {
            p[i] = [c[0], c[1], c[2]];
        }
        Placement::baseline("baseline", p)
    } else if anatomy.electrodes_mm.is_empty() {
        Placement::standard(anatomy.centre_mm, V6_OFFSET_MM, RL_OFFSET_MM)
    } else {
        return Err(PipelineError::Input {
            what: "Anatomy.electrodes_mm".into(),
            reason: format!(
                "{} values, expected 30 or none",
                anatomy.electrodes_mm.len()
            ),
        });
    };
    let [spin, vert, tilt] = anatomy.orientation_deg;
    let orientation = CardiacOrientation::from_angles(spin, vert, tilt);
    let transform_err =
        |e: AnatomyError| PipelineError::Compute(format!("electrode transforms: {e}"));
    let placements = match grid {
        "study" => baseline
            .study_grid(anatomy.centre_mm, &orientation)
            .map_err(transform_err)?,
        "baseline" => vec![baseline],
        "custom" => baseline
            .grid(
                &custom_transforms(transforms_json)?,
                anatomy.centre_mm,
                &orientation,
            )
            .map_err(transform_err)?,
        other => {
            return Err(PipelineError::Input {
                what: "parameter grid".into(),
                reason: format!("{other:?}: expected study, baseline or custom"),
            });
        }
    };
    Ok(ElectrodeSets {
        header: Header::default(),
        electrode_names: Electrode::ALL
            .iter()
            .map(|e| e.name().to_string())
            .collect(),
        sets: placements
            .iter()
            .map(|p| ElectrodeSet {
                id: p.id,
                name: p.name.clone(),
                translation_mm: p.transform.translation_mm,
                spin_deg: p.transform.spin_deg,
                verticality_deg: p.transform.verticality_deg,
                tilt_deg: p.transform.tilt_deg,
                positions_mm: p.positions_mm.iter().flatten().copied().collect(),
            })
            .collect(),
    })
}
