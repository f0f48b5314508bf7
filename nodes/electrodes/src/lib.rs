//! The electrodes node: places the ten electrodes relative to the heart it receives and
//! publishes every electrode set (the study's baseline and 42 transforms, or a custom grid),
//! latched; a new anatomy or a change of grid republishes them.

use std::time::Duration;

use cardiotwin_anatomy::electrodes::ElectrodeSet as Placement;
use cardiotwin_anatomy::{AnatomyError, CardiacOrientation, Electrode, Transform};
use cardiotwin_msgs::{Anatomy, ElectrodeSet, ElectrodeSets, Header};
use cardiotwin_runtime::{AppliesAt, NodeContext, NodeError, NodeProgress, NodeState, ParamSpec};

pub const KIND: &str = "electrodes";

/// Heart-centre to electrode offsets of the paper's supplement Table 1 (mm, x left,
/// y posterior, z superior), used when the anatomy brings no electrodes of its own.
pub const V6_OFFSET_MM: [f64; 3] = [116.0, 31.0, -7.0];
pub const RL_OFFSET_MM: [f64; 3] = [-170.0, -50.0, -207.0];

pub fn param_specs() -> Vec<ParamSpec> {
    vec![
        ParamSpec::string(
            "grid",
            "study",
            AppliesAt::NextStep,
            "study (baseline + the 42 transforms), baseline, or custom (the transforms parameter)",
        ),
        ParamSpec::string(
            "transforms",
            "[]",
            AppliesAt::NextStep,
            "custom grid as JSON: [{\"name\": .., \"translation_mm\": [x, y, z], \"spin_deg\": .., \"verticality_deg\": .., \"tilt_deg\": ..}, ..]",
        ),
    ]
}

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

fn custom_transforms(json: &str) -> Result<Vec<Transform>, NodeError> {
    let bad = |reason: String| NodeError::Input {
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

/// The electrode sets for an anatomy: `grid` is study, baseline or custom (then
/// `transforms_json` lists the transforms).
pub fn electrode_sets(
    anatomy: &Anatomy,
    grid: &str,
    transforms_json: &str,
) -> Result<ElectrodeSets, NodeError> {
    let baseline = if anatomy.electrodes_mm.len() == 30 {
        let mut p = [[0.0; 3]; 10];
        for (i, c) in anatomy.electrodes_mm.chunks_exact(3).enumerate() {
            p[i] = [c[0], c[1], c[2]];
        }
        Placement::baseline("baseline", p)
    } else if anatomy.electrodes_mm.is_empty() {
        Placement::standard(anatomy.centre_mm, V6_OFFSET_MM, RL_OFFSET_MM)
    } else {
        return Err(NodeError::Input {
            what: "Anatomy.electrodes_mm".into(),
            reason: format!(
                "{} values, expected 30 or none",
                anatomy.electrodes_mm.len()
            ),
        });
    };
    let [spin, vert, tilt] = anatomy.orientation_deg;
    let orientation = CardiacOrientation::from_angles(spin, vert, tilt);
    let transform_err = |e: AnatomyError| NodeError::Compute(format!("electrode transforms: {e}"));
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
            return Err(NodeError::Input {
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

/// Publishes the electrode sets of the latest anatomy; a new anatomy or an accepted change of
/// the grid republishes them.
pub fn run(ctx: &mut NodeContext) -> Result<(), NodeError> {
    let mut anatomy_sub = ctx.bus.subscriber::<Anatomy>()?;
    let mut publisher = ctx.bus.publisher::<ElectrodeSets>()?;
    let Some(mut anatomy) = ctx.wait_latched(&mut anatomy_sub)? else {
        return Ok(());
    };
    let mut dirty = true;
    while !ctx.should_stop() {
        if dirty {
            let mut sets = electrode_sets(
                &anatomy,
                &ctx.params.string("grid"),
                &ctx.params.string("transforms"),
            )?;
            tracing::info!(subject = %anatomy.subject_id, sets = sets.sets.len(), "placed the electrodes");
            publisher.publish(&mut sets)?;
            let progress = NodeProgress {
                progress: 1.0,
                message: format!("{} electrode sets", sets.sets.len()),
                ..NodeProgress::default()
            };
            ctx.report(NodeState::Running, progress)?;
            dirty = false;
        }
        publisher.serve_late_joiners()?;
        if let Some(a) = anatomy_sub.recv(Duration::from_millis(50))? {
            anatomy = a;
            dirty = true;
        }
        dirty |= !ctx
            .tick(NodeProgress::default, Duration::from_secs(2))?
            .is_empty();
    }
    Ok(())
}
