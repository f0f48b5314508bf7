//! The anatomy node: builds a parametric heart or imports a real one, and publishes it as a
//! latched Anatomy, so nodes that join later still get it.

use std::path::Path;

use cardiotwin_anatomy::{Heart, ParametricSpec, Sex, dti::Dti004};
use cardiotwin_msgs::Anatomy;
use cardiotwin_runtime::convert::anatomy_from_mesh;
use cardiotwin_runtime::{
    AppliesAt, NodeContext, NodeError, NodeProgress, NodeState, ParamSpec, ParamStore,
};

pub const KIND: &str = "anatomy";

pub fn param_specs() -> Vec<ParamSpec> {
    vec![
        ParamSpec::string(
            "subject",
            "female",
            AppliesAt::Restart,
            "female or male (parametric defaults), or dti004:<folder> (real subject)",
        ),
        ParamSpec::f64(
            "spacing_mm",
            2.0,
            "mm",
            (Some(0.2), Some(5.0)),
            AppliesAt::Restart,
            "voxel spacing",
        ),
        ParamSpec::f64(
            "age_years",
            55.0,
            "years",
            (Some(0.0), Some(120.0)),
            AppliesAt::Restart,
            "age, for the diagnosis thresholds",
        ),
    ]
}

/// Builds the heart the parameters name.
pub fn build_heart(params: &ParamStore) -> Result<Heart, NodeError> {
    let subject = params.string("subject");
    let spacing = params.f64("spacing_mm");
    let err = |e: &dyn std::fmt::Display| NodeError::Input {
        what: format!("anatomy subject {subject:?}"),
        reason: e.to_string(),
    };
    let mut heart = match subject.as_str() {
        "female" => ParametricSpec::default_for(Sex::Female, spacing)
            .build()
            .map_err(|e| err(&e))?,
        "male" => ParametricSpec::default_for(Sex::Male, spacing)
            .build()
            .map_err(|e| err(&e))?,
        s if s.starts_with("dti004:") => {
            let dir = Path::new(&s["dti004:".len()..]);
            Dti004::from_dir(dir)
                .and_then(|d| d.voxelise(spacing))
                .map_err(|e| err(&e))?
        }
        _ => return Err(err(&"expected female, male or dti004:<folder>")),
    };
    if heart.age_years.is_none() {
        heart.age_years = Some(params.f64("age_years"));
    }
    Ok(heart)
}

/// The message for a heart.
pub fn anatomy_msg(heart: &Heart) -> Anatomy {
    let mut a = anatomy_from_mesh(&heart.mesh);
    a.subject_id = heart.subject_id.clone();
    a.sex = heart.sex.map(|s| s.code().to_string()).unwrap_or_default();
    a.age_years = heart.age_years.unwrap_or(f64::NAN);
    a.myocardial_volume_ml = heart.myocardial_volume_ml;
    a.centre_mm = heart.centre_mm;
    a.orientation_deg = [
        heart.orientation.spin_deg,
        heart.orientation.verticality_deg,
        heart.orientation.tilt_deg,
    ];
    a.electrodes_mm = heart
        .electrodes
        .as_ref()
        .map(|e| e.positions_mm.iter().flatten().copied().collect())
        .unwrap_or_default();
    let n = heart.mesh.len();
    a.uvc = (0..n)
        .flat_map(|c| {
            [
                heart.uvc.tm[c],
                heart.uvc.ab[c],
                heart.uvc.rt[c],
                heart.uvc.tv[c],
            ]
        })
        .collect();
    for site in &heart.activation_sites {
        for &c in &site.cells {
            a.stimulus_cells.push(c);
            a.stimulus_times_ms.push(site.spec.time_ms as f32);
        }
    }
    a
}

pub fn run(ctx: &mut NodeContext) -> Result<(), NodeError> {
    let started = std::time::Instant::now();
    let heart = build_heart(&ctx.params)?;
    let mut msg = anatomy_msg(&heart);
    tracing::info!(
        subject = %msg.subject_id,
        cells = msg.cell_count(),
        volume_ml = format!("{:.1}", msg.myocardial_volume_ml),
        "built the heart in {:.2} s",
        started.elapsed().as_secs_f64()
    );
    let mut publisher = ctx.bus.publisher_on::<Anatomy>(
        <Anatomy as cardiotwin_msgs::Message>::TOPIC,
        msg.encode_len_hint(),
    )?;
    publisher.publish(&mut msg)?;
    ctx.report(
        NodeState::Running,
        NodeProgress {
            progress: 1.0,
            message: format!("{} cells", msg.cell_count()),
            ..NodeProgress::default()
        },
    )?;
    ctx.serve_until_shutdown(&mut [&mut publisher])
}

trait LenHint {
    fn encode_len_hint(&self) -> usize;
}

impl LenHint for Anatomy {
    /// Bytes of the encoded message, to size the first shared-memory segment.
    fn encode_len_hint(&self) -> usize {
        let n = self.cell_count();
        1024 + n * (12 + 36 + 2 + 8 + 16) + self.stimulus_cells.len() * 8
    }
}
