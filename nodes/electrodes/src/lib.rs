//! The electrodes node: places the ten electrodes relative to the heart it receives
//! ([`cardiotwin_pipeline::placement`]) and publishes every electrode set (the study's
//! baseline and 42 transforms, or a custom grid), latched; a new anatomy or a change of grid
//! republishes them.

use std::time::Duration;

use cardiotwin_msgs::params::NodeParams;
use cardiotwin_msgs::{Anatomy, ElectrodeSets};
use cardiotwin_pipeline::PlacementParams;
use cardiotwin_pipeline::placement::{HeartPose, electrode_sets};
use cardiotwin_runtime::{NodeContext, NodeError, NodeProgress, NodeState, ParamSpec};

pub const KIND: &str = "electrodes";

pub fn param_specs() -> Vec<ParamSpec> {
    PlacementParams::specs()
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
            let mut sets = electrode_sets(&HeartPose::of_anatomy(&anatomy), &ctx.params.typed()?)
                .map_err(NodeError::library)?;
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
