//! The anatomy node: builds a parametric heart or imports a real one
//! ([`cardiotwin_pipeline::heart`]) and publishes it as a latched Anatomy, so nodes that join
//! later still get it.

use cardiotwin_msgs::Anatomy;
use cardiotwin_msgs::params::NodeParams;
use cardiotwin_pipeline::HeartParams;
use cardiotwin_pipeline::heart::{anatomy_msg, build_heart};
use cardiotwin_runtime::{NodeContext, NodeError, NodeProgress, NodeState, ParamSpec};

pub const KIND: &str = "anatomy";

pub fn param_specs() -> Vec<ParamSpec> {
    HeartParams::specs()
}

/// Publishes the heart, serves late joiners, and rebuilds and republishes it whenever a
/// parameter change is accepted (a new subject or spacing), until shutdown.
pub fn run(ctx: &mut NodeContext) -> Result<(), NodeError> {
    let mut publisher: Option<cardiotwin_runtime::Publisher<Anatomy>> = None;
    let mut rebuild = true;
    while !ctx.should_stop() {
        if rebuild {
            let started = std::time::Instant::now();
            let heart = build_heart(&ctx.params.typed()?).map_err(NodeError::library)?;
            let mut msg = anatomy_msg(&heart);
            tracing::info!(
                subject = %msg.subject_id,
                cells = msg.cell_count(),
                volume_ml = format!("{:.1}", msg.myocardial_volume_ml),
                "built the heart in {:.2} s",
                started.elapsed().as_secs_f64()
            );
            let p = match publisher.as_mut() {
                Some(p) => p,
                None => publisher.insert(ctx.bus.publisher_on::<Anatomy>(
                    <Anatomy as cardiotwin_msgs::Message>::TOPIC,
                    msg.encode_len_hint(),
                )?),
            };
            p.publish(&mut msg)?;
            ctx.report(
                NodeState::Running,
                NodeProgress {
                    progress: 1.0,
                    message: format!("{} cells", msg.cell_count()),
                    ..NodeProgress::default()
                },
            )?;
        }
        if let Some(p) = publisher.as_mut() {
            p.serve_late_joiners()?;
        }
        rebuild = !ctx
            .tick(NodeProgress::default, std::time::Duration::from_secs(2))?
            .is_empty();
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    Ok(())
}

trait LenHint {
    fn encode_len_hint(&self) -> usize;
}

impl LenHint for Anatomy {
    /// Bytes of the encoded message, to size the first shared-memory segment.
    fn encode_len_hint(&self) -> usize {
        let n = self.cell_count();
        1024 + n * (12 + 36 + 2 + 8 + 16) + self.stimulus_cells.len() * 9
    }
}
