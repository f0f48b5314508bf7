//! The solver node: runs the monodomain solver ([`cardiotwin_pipeline::solve`]) on the
//! Anatomy it receives and streams Vm frames (zero-copy on iceoryx2), an ActivationMap per
//! beat and its progress; with `ecg = "inline"` it forms the ECGs itself and streams those.

use std::time::{Duration, Instant};

use cardiotwin_msgs::{ActivationMap, Anatomy, EcgBlock, ElectrodeSets, Header, VmFrame};
use cardiotwin_pipeline::SolverParams;
use cardiotwin_pipeline::ecg::EcgStream;
use cardiotwin_pipeline::params::node_specs;
use cardiotwin_pipeline::solve::{CAPTURE_WINDOW_MS, InlineEcg, SolverRun};
use cardiotwin_runtime::{
    NodeContext, NodeError, NodeProgress, NodeState, ParamSpec, Publisher, comma_list,
};

pub const KIND: &str = "solver";

/// The solver's parameters and, for its inline ECG, the ecg node's.
pub fn param_specs() -> Vec<ParamSpec> {
    node_specs(KIND).unwrap_or_default()
}

/// The inline ECG: waits for the electrode sets and builds the stream over the anatomy's mesh.
fn inline_stream(
    ctx: &mut NodeContext,
    anatomy: &Anatomy,
) -> Result<Option<(EcgStream, Publisher<EcgBlock>)>, NodeError> {
    let mut sets_sub = ctx.bus.subscriber::<ElectrodeSets>()?;
    let ecg_pub = ctx.bus.publisher::<EcgBlock>()?;
    let Some(sets) = ctx.wait_latched(&mut sets_sub)? else {
        return Ok(None);
    };
    let stream = EcgStream::from_anatomy(anatomy, &sets, &ctx.params.typed()?)
        .map_err(NodeError::library)?;
    Ok(Some((stream, ecg_pub)))
}

pub fn run(ctx: &mut NodeContext) -> Result<(), NodeError> {
    let mut anatomy_sub = ctx.bus.subscriber::<Anatomy>()?;
    let Some(anatomy) = ctx.wait_latched(&mut anatomy_sub)? else {
        return Ok(());
    };
    let params: SolverParams = ctx.params.typed()?;
    let wait_for = comma_list(&params.wait_for);
    let mut run = SolverRun::from_anatomy(&anatomy, &params).map_err(NodeError::library)?;
    let (beats, bcl_ms, interval_ms, total_ms) =
        (run.beats, run.bcl_ms, run.interval_ms, run.total_ms);
    let kind = run.sim.model();
    let cells = run.sim.len();
    let mut inline = match params.ecg.as_str() {
        "node" => None,
        "inline" => match inline_stream(ctx, &anatomy)? {
            Some((stream, ecg_pub)) => {
                let source =
                    InlineEcg::new(run.sim.as_mut(), &stream).map_err(NodeError::library)?;
                Some((stream, ecg_pub, source))
            }
            None => return Ok(()),
        },
        o => {
            return Err(NodeError::Input {
                what: "parameter ecg".into(),
                reason: format!("{o:?}: expected node or inline"),
            });
        }
    };
    let publish_vm = params.publish_vm;
    let mut vm_pub = ctx.bus.publisher_on::<VmFrame>(
        <VmFrame as cardiotwin_msgs::Message>::TOPIC,
        256 + 4 * cells,
    )?;
    let mut act_pub = ctx.bus.publisher_on::<ActivationMap>(
        <ActivationMap as cardiotwin_msgs::Message>::TOPIC,
        256 + 8 * cells,
    )?;
    tracing::info!(subject = %anatomy.subject_id, cells, model = kind.name(), beats, bcl_ms, "solver ready; waiting for {wait_for:?}");
    if !ctx.wait_for_nodes(&wait_for, NodeState::Running)? {
        return Ok(());
    }
    ctx.report(NodeState::Running, NodeProgress::default())?;
    let frames = run.frames();
    let started = Instant::now();
    let steps_per_frame = run.steps_per_frame();
    let mut new_conductivity = false;
    for k in 0..=frames {
        if ctx.should_stop() {
            tracing::warn!("stopped at {:.1} ms of {total_ms} ms", run.sim.time_ms());
            return Ok(());
        }
        let t = k as f64 * interval_ms;
        run.sim.advance_to(t).map_err(NodeError::compute)?;
        let beat = run.beat_at(t);
        if publish_vm {
            let mut read = Ok(());
            vm_pub.publish_vm_with(t, beat, k == frames, cells, &mut |out| {
                read = run.sim.write_vm_mv(out);
            })?;
            read.map_err(NodeError::compute)?;
        }
        if let Some((stream, ecg_pub, source)) = inline.as_mut() {
            // No V is kept here (a VmFrame takes it straight into shared memory): the source
            // reads what it needs.
            let block = source
                .sample(run.sim.as_mut(), stream, t, k == frames, None)
                .map_err(NodeError::library)?;
            if let Some(mut block) = block {
                ecg_pub.publish(&mut block)?;
            }
        }
        let beat_end = k > 0 && (((k as f64) * interval_ms) % bcl_ms).abs() < interval_ms * 0.5;
        if beat_end || k == frames {
            // The beat just completed (at a beat's end `t` already names the next one).
            let done = run.beat_at((t - 0.5 * interval_ms).max(0.0));
            let mut m = ActivationMap {
                header: Header {
                    sim_time_ms: t,
                    ..Header::default()
                },
                beat: done,
                activation_ms: run
                    .sim
                    .activation_times_ms()
                    .map_err(NodeError::compute)?
                    .to_vec(),
                repolarisation_ms: run
                    .sim
                    .repolarisation_times_ms()
                    .map_err(NodeError::compute)?
                    .to_vec(),
            };
            act_pub.publish(&mut m)?;
            // Changes that apply at the next beat take effect here, between two beats.
            if std::mem::take(&mut new_conductivity) && k < frames {
                let scale = ctx.params.typed::<SolverParams>()?.conductivity_scale;
                run.set_conductivity_scale(scale)
                    .map_err(NodeError::library)?;
                tracing::info!("conductivity x{scale} from {t} ms (beat {})", done + 1);
            }
        }
        let wall = started.elapsed().as_secs_f64();
        let accepted = ctx.tick(
            || NodeProgress {
                progress: t / total_ms,
                beats_done: beat,
                sim_time_ms: t,
                cell_steps_per_s: (k as f64 * steps_per_frame * cells as f64) / wall.max(1e-9),
                eta_s: if t > 0.0 {
                    wall * (total_ms - t) / t
                } else {
                    f64::NAN
                },
                message: String::new(),
            },
            Duration::from_millis(500),
        )?;
        new_conductivity |= accepted.iter().any(|p| p == "conductivity_scale");
    }
    let missed = run.uncaptured_cells().map_err(NodeError::library)?;
    if !missed.is_empty() {
        tracing::warn!(
            "{} stimulated cells did not capture (not activated within {CAPTURE_WINDOW_MS} ms of their stimulus), e.g. cell {} stimulated at {} ms",
            missed.len(),
            missed[0].0,
            missed[0].1
        );
    }
    // As a sweep job: a zone that blocks shows its injury current in the wrong place, so
    // under `zone_block = "fail"` the node fails naming it (its frames are already out).
    if let Some(z) = run.check_zone().map_err(NodeError::library)? {
        tracing::warn!(
            "{} of the {} zone cells never activated in the last beat (zone_block = \"report\")",
            z.silent_cells,
            z.zone_cells
        );
    }
    let wall = started.elapsed().as_secs_f64();
    let rate = (frames as f64 * steps_per_frame * cells as f64) / wall.max(1e-9);
    tracing::info!(
        "simulated {total_ms} ms on {cells} cells in {wall:.2} s ({:.2e} cell-steps/s)",
        rate
    );
    ctx.report(
        NodeState::Done,
        NodeProgress {
            progress: 1.0,
            beats_done: beats,
            sim_time_ms: total_ms,
            cell_steps_per_s: rate,
            eta_s: 0.0,
            message: String::new(),
        },
    )?;
    Ok(())
}
