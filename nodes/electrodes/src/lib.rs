//! The electrodes node: places the ten electrodes relative to the heart it receives and
//! publishes every electrode set of the study (baseline and the 42 transforms), latched.

use cardiotwin_anatomy::electrodes::ElectrodeSet as Placement;
use cardiotwin_anatomy::{CardiacOrientation, Electrode};
use cardiotwin_msgs::{Anatomy, ElectrodeSet, ElectrodeSets, Header};
use cardiotwin_runtime::{AppliesAt, NodeContext, NodeError, NodeProgress, NodeState, ParamSpec};

pub const KIND: &str = "electrodes";

/// Heart-centre to electrode offsets of the paper's supplement Table 1 (mm, x left,
/// y posterior, z superior), used when the anatomy brings no electrodes of its own.
pub const V6_OFFSET_MM: [f64; 3] = [116.0, 31.0, -7.0];
pub const RL_OFFSET_MM: [f64; 3] = [-170.0, -50.0, -207.0];

pub fn param_specs() -> Vec<ParamSpec> {
    vec![ParamSpec::string(
        "grid",
        "study",
        AppliesAt::Restart,
        "study (baseline + the 42 transforms) or baseline",
    )]
}

/// The electrode sets for an anatomy.
pub fn electrode_sets(anatomy: &Anatomy, grid: &str) -> Result<ElectrodeSets, NodeError> {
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
    let placements = match grid {
        "study" => baseline
            .study_grid(
                anatomy.centre_mm,
                &CardiacOrientation::from_angles(spin, vert, tilt),
            )
            .map_err(|e| NodeError::Compute(format!("electrode transforms: {e}")))?,
        "baseline" => vec![baseline],
        other => {
            return Err(NodeError::Input {
                what: "parameter grid".into(),
                reason: format!("{other:?}: expected study or baseline"),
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

pub fn run(ctx: &mut NodeContext) -> Result<(), NodeError> {
    let mut anatomy_sub = ctx.bus.subscriber::<Anatomy>()?;
    let mut publisher = ctx.bus.publisher::<ElectrodeSets>()?;
    let Some(anatomy) = ctx.wait_latched(&mut anatomy_sub)? else {
        return Ok(());
    };
    let mut sets = electrode_sets(&anatomy, &ctx.params.string("grid"))?;
    tracing::info!(subject = %anatomy.subject_id, sets = sets.sets.len(), "placed the electrodes");
    publisher.publish(&mut sets)?;
    ctx.report(
        NodeState::Running,
        NodeProgress {
            progress: 1.0,
            message: format!("{} electrode sets", sets.sets.len()),
            ..NodeProgress::default()
        },
    )?;
    ctx.serve_until_shutdown(&mut [&mut publisher])
}
