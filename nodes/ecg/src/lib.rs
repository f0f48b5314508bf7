//! The ecg node: turns each Vm frame into twelve-lead ECGs for every electrode set at once
//! ([`cardiotwin_pipeline::ecg`]) and streams EcgBlocks.

use std::time::Duration;

use cardiotwin_msgs::params::NodeParams;
use cardiotwin_msgs::{Anatomy, EcgBlock, ElectrodeSets, VmFrame};
use cardiotwin_pipeline::EcgParams;
use cardiotwin_pipeline::ecg::EcgStream;
use cardiotwin_runtime::{
    NodeContext, NodeError, NodeProgress, NodeState, ParamSpec, Publisher, StreamWatch,
};

pub const KIND: &str = "ecg";

pub fn param_specs() -> Vec<ParamSpec> {
    EcgParams::specs()
}

/// Waits for the anatomy and the electrode sets and builds the stream over them.
fn stream_for_session(
    ctx: &mut NodeContext,
) -> Result<Option<(EcgStream, Publisher<EcgBlock>)>, NodeError> {
    let mut anatomy_sub = ctx.bus.subscriber::<Anatomy>()?;
    let mut sets_sub = ctx.bus.subscriber::<ElectrodeSets>()?;
    let ecg_pub = ctx.bus.publisher::<EcgBlock>()?;
    let Some(anatomy) = ctx.wait_latched(&mut anatomy_sub)? else {
        return Ok(None);
    };
    let Some(sets) = ctx.wait_latched(&mut sets_sub)? else {
        return Ok(None);
    };
    let stream = EcgStream::from_anatomy(&anatomy, &sets, &ctx.params.typed()?)
        .map_err(NodeError::library)?;
    Ok(Some((stream, ecg_pub)))
}

pub fn run(ctx: &mut NodeContext) -> Result<(), NodeError> {
    let mut vm_sub = ctx.bus.subscriber::<VmFrame>()?;
    let mut watch = StreamWatch::new(
        &ctx.bus,
        <VmFrame as cardiotwin_msgs::Message>::TOPIC,
        &["solver"],
    )?;
    let Some((mut stream, mut ecg_pub)) = stream_for_session(ctx)? else {
        return Ok(());
    };
    ctx.report(
        NodeState::Running,
        NodeProgress {
            message: "lead fields ready".into(),
            ..NodeProgress::default()
        },
    )?;
    let mut frames = 0u64;
    while !ctx.should_stop() {
        let got = vm_sub.recv_vm_with(Duration::from_millis(200), &mut |frame| {
            let r = stream.push(frame.header.sim_time_ms, &frame.vm_mv(), frame.final_frame);
            (r, frame.header.clone(), frame.final_frame)
        })?;
        let Some((block, header, last)) = got else {
            watch.check_idle()?;
            ctx.tick(NodeProgress::default, Duration::from_secs(1))?;
            continue;
        };
        watch.observe(&header)?;
        let t_ms = header.sim_time_ms;
        if let Some(mut b) = block.map_err(NodeError::library)? {
            ecg_pub.publish(&mut b)?;
        }
        frames += 1;
        if last {
            tracing::info!(
                frames,
                "last frame: ECGs of {} electrode sets streamed",
                stream.sets()
            );
            ctx.report(
                NodeState::Done,
                NodeProgress {
                    progress: 1.0,
                    sim_time_ms: t_ms,
                    ..NodeProgress::default()
                },
            )?;
            return Ok(());
        }
        ctx.tick(
            || NodeProgress {
                sim_time_ms: t_ms,
                ..NodeProgress::default()
            },
            Duration::from_millis(500),
        )?;
    }
    Ok(())
}
