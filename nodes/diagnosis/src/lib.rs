//! The diagnosis node: delineates the last beat of every electrode set's twelve leads and
//! publishes the guideline's reading of it ([`cardiotwin_pipeline::diagnose`]).

use std::time::Duration;

use cardiotwin_clinical::Sex;
use cardiotwin_msgs::params::NodeParams;
use cardiotwin_msgs::{ActivationMap, Anatomy, Diagnosis, EcgBlock};
use cardiotwin_pipeline::DiagnosisParams;
use cardiotwin_pipeline::diagnose::{RunTraces, max_activation_ms};
use cardiotwin_runtime::{NodeContext, NodeError, NodeProgress, NodeState, ParamSpec, StreamWatch};

pub const KIND: &str = "diagnosis";

pub fn param_specs() -> Vec<ParamSpec> {
    DiagnosisParams::specs()
}

pub fn run(ctx: &mut NodeContext) -> Result<(), NodeError> {
    let mut anatomy_sub = ctx.bus.subscriber::<Anatomy>()?;
    let mut ecg_sub = ctx.bus.subscriber::<EcgBlock>()?;
    let mut watch = StreamWatch::new(
        &ctx.bus,
        <EcgBlock as cardiotwin_msgs::Message>::TOPIC,
        &["ecg"],
    )?;
    let mut act_sub = ctx.bus.subscriber::<ActivationMap>()?;
    let mut out = ctx.bus.publisher::<Diagnosis>()?;
    let Some(anatomy) = ctx.wait_latched(&mut anatomy_sub)? else {
        return Ok(());
    };
    let params: DiagnosisParams = ctx.params.typed()?;
    let sex_text = match params.sex.as_str() {
        "" => anatomy.sex.clone(),
        s => s.to_string(),
    };
    let sex: Sex = sex_text.parse().map_err(|_| NodeError::Input { what: "sex".into(), reason: format!("{sex_text:?}: expected F or M (set the diagnosis node's sex parameter when the anatomy has none)") })?;
    let age = match params.age_years {
        a if a >= 0.0 => a,
        _ => anatomy.age_years,
    };
    ctx.report(
        NodeState::Running,
        NodeProgress {
            message: "waiting for ECGs".into(),
            ..NodeProgress::default()
        },
    )?;
    let mut traces = RunTraces::default();
    let mut max_activation: Option<f64> = None;
    while !ctx.should_stop() {
        if let Some(a) = act_sub.recv(Duration::ZERO)? {
            max_activation = max_activation_ms(&a);
        }
        let Some(block) = ecg_sub.recv(Duration::from_millis(200))? else {
            watch.check_idle()?;
            ctx.tick(NodeProgress::default, Duration::from_secs(1))?;
            continue;
        };
        watch.observe(&block.header)?;
        traces.add(&block).map_err(NodeError::library)?;
        if block.final_block {
            let mut stemi = 0;
            let beat_start_ms = ctx.params.typed::<DiagnosisParams>()?.beat_start_ms;
            for mut d in traces
                .diagnose(sex, age, beat_start_ms, max_activation)
                .map_err(NodeError::library)?
            {
                stemi += usize::from(d.st_elevation);
                out.publish(&mut d)?;
            }
            let summary = format!(
                "subject {} ({}, {age} y): STEMI criteria met in {stemi} of {} electrode placements",
                anatomy.subject_id,
                sex_text,
                traces.sets.len()
            );
            tracing::info!("{summary}");
            ctx.report(
                NodeState::Done,
                NodeProgress {
                    progress: 1.0,
                    message: summary,
                    ..NodeProgress::default()
                },
            )?;
            return Ok(());
        }
    }
    Ok(())
}
