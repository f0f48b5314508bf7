//! The anatomy node: builds a parametric heart or imports a real one, and publishes it as a
//! latched Anatomy, so nodes that join later still get it.

use std::path::Path;

use cardiotwin_anatomy::message::anatomy_from_mesh;
use cardiotwin_anatomy::{
    EndocardialActivation, Heart, InfarctLocation, InfarctRequest, ParametricSpec, Sex, Stage,
    TissueRules, dti::Dti004,
};
use cardiotwin_msgs::Anatomy;
use cardiotwin_runtime::{
    AppliesAt, NodeContext, NodeError, NodeProgress, NodeState, ParamSpec, ParamStore,
};

pub const KIND: &str = "anatomy";

pub fn param_specs() -> Vec<ParamSpec> {
    vec![
        ParamSpec::string(
            "zone",
            "none",
            AppliesAt::NextStep,
            "infarct or ischemic zone: none, anteroseptal or inferolateral",
        ),
        ParamSpec::string(
            "stage",
            "ischemia",
            AppliesAt::NextStep,
            "ischemia (acute) or infarct (healing scar)",
        ),
        ParamSpec::f64(
            "zone_fraction",
            InfarctRequest::PAPER_FRACTION,
            "",
            (Some(0.01), Some(0.6)),
            AppliesAt::NextStep,
            "fraction of the myocardium in the zone (core + border)",
        ),
        ParamSpec::f64(
            "infarct_purkinje_speed",
            InfarctRequest::INFARCT_PURKINJE_SPEED_FRACTION,
            "",
            (Some(0.0), Some(1.0)),
            AppliesAt::NextStep,
            "Purkinje-like schedule through a healing infarct, as a fraction of its healthy speed (the infarct tissue's conduction velocity over the healthy one); 0 leaves the infarct out of the schedule",
        ),
        ParamSpec::string(
            "subject",
            "female",
            AppliesAt::NextStep,
            "female or male (parametric defaults), cohort:<seed>:<id> (a subject of the seeded Table 1 cohort, e.g. cohort:1:postmi-female-03), matched:<seed>:<id> (the same, with subject nn of every group drawn with the same deviates), or dti004:<folder> (real subject)",
        ),
        ParamSpec::f64(
            "spacing_mm",
            2.0,
            "mm",
            (Some(0.2), Some(5.0)),
            AppliesAt::NextStep,
            "voxel spacing",
        ),
        ParamSpec::string(
            "activation",
            "purkinje",
            AppliesAt::NextStep,
            "how the endocardium spreads the root sites' activation: purkinje (every endocardial cell stimulated at its geodesic distance from the roots over purkinje_speed_m_per_s; works at any spacing) or fast_layer (the paper's x4 innermost 18% of the wall, at least one voxel thick)",
        ),
        ParamSpec::f64(
            "purkinje_speed_m_per_s",
            EndocardialActivation::PURKINJE_SPEED_M_PER_S,
            "m/s",
            (Some(0.3), Some(10.0)),
            AppliesAt::NextStep,
            "endocardial conduction speed of the purkinje schedule",
        ),
        ParamSpec::f64(
            "age_years",
            SUBJECTS_OWN_AGE,
            "years",
            (Some(SUBJECTS_OWN_AGE), Some(120.0)),
            AppliesAt::NextStep,
            "age, for the diagnosis thresholds; -1: the subject's own (parametric and cohort hearts carry one, 55 for a source without)",
        ),
    ]
}

/// `age_years` when the subject's own age is to be used.
pub const SUBJECTS_OWN_AGE: f64 = -1.0;
/// The age given to a heart whose source has none (a DTI004 scan, a surface).
pub const AGE_WHEN_UNKNOWN_YEARS: f64 = 55.0;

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
        s if s.starts_with("cohort:") => cohort_subject(&s["cohort:".len()..], false)
            .map_err(|e| err(&e))?
            .heart(spacing)
            .map_err(|e| err(&e))?,
        s if s.starts_with("matched:") => cohort_subject(&s["matched:".len()..], true)
            .map_err(|e| err(&e))?
            .heart(spacing)
            .map_err(|e| err(&e))?,
        s if s.starts_with("dti004:") => {
            let dir = Path::new(&s["dti004:".len()..]);
            Dti004::from_dir(dir)
                .and_then(|d| d.voxelise(spacing))
                .map_err(|e| err(&e))?
        }
        _ => {
            return Err(err(
                &"expected female, male, cohort:<seed>:<id>, matched:<seed>:<id> or dti004:<folder>",
            ));
        }
    };
    let activation = match params.string("activation").as_str() {
        "purkinje" => EndocardialActivation::Purkinje {
            speed_m_per_s: params.f64("purkinje_speed_m_per_s"),
            max_ab: EndocardialActivation::PURKINJE_MAX_AB,
        },
        "fast_layer" => EndocardialActivation::FastLayer,
        o => {
            return Err(NodeError::Input {
                what: "parameter activation".into(),
                reason: format!("{o:?}: expected purkinje or fast_layer"),
            });
        }
    };
    if activation != heart.tissue_rules.activation {
        let rules = TissueRules {
            activation,
            ..heart.tissue_rules
        };
        heart.set_tissue_rules(&rules).map_err(|e| err(&e))?;
    }
    let age = params.f64("age_years");
    if age >= 0.0 {
        heart.age_years = Some(age);
    } else if heart.age_years.is_none() {
        heart.age_years = Some(AGE_WHEN_UNKNOWN_YEARS);
    }
    let location = match params.string("zone").as_str() {
        "none" => None,
        "anteroseptal" => Some(InfarctLocation::Anteroseptal),
        "inferolateral" => Some(InfarctLocation::Inferolateral),
        o => {
            return Err(NodeError::Input {
                what: "parameter zone".into(),
                reason: format!("{o:?}: expected none, anteroseptal or inferolateral"),
            });
        }
    };
    if let Some(location) = location {
        let stage = match params.string("stage").as_str() {
            "ischemia" => Stage::AcuteIschemia,
            "infarct" => Stage::Infarct,
            o => {
                return Err(NodeError::Input {
                    what: "parameter stage".into(),
                    reason: format!("{o:?}: expected ischemia or infarct"),
                });
            }
        };
        let zone = cardiotwin_anatomy::infarct::apply(
            &mut heart,
            &InfarctRequest {
                purkinje_speed_fraction: params.f64("infarct_purkinje_speed"),
                ..InfarctRequest::new(location, stage, params.f64("zone_fraction"))
            },
        )
        .map_err(|e| err(&e))?;
        tracing::info!(
            core = zone.core_cells.len(),
            border = zone.border_cells.len(),
            fraction = format!("{:.3}", zone.affected_fraction),
            "{location:?} {stage:?} zone"
        );
    }
    Ok(heart)
}

/// Subject `<id>` (`<group>-<nn>`, e.g. `healthy-male-07`) of the cohort drawn with `<seed>`:
/// `"<seed>:<id>"`. Subject n of a group does not depend on how many are drawn. `matched`:
/// from [`cardiotwin_anatomy::Cohort::generate_matched`] (subject n of every group shares its
/// deviates).
pub fn cohort_subject(
    seed_and_id: &str,
    matched: bool,
) -> Result<cardiotwin_anatomy::CohortSubject, String> {
    let (seed, id) = seed_and_id
        .split_once(':')
        .ok_or("expected cohort:<seed>:<id>, e.g. cohort:1:healthy-female-03")?;
    let seed: u64 = seed
        .parse()
        .map_err(|_| format!("cohort seed {seed:?}: expected a whole number"))?;
    let n: usize = id
        .rsplit('-')
        .next()
        .and_then(|n| n.parse().ok())
        .filter(|n| (1..=1000).contains(n))
        .ok_or_else(|| format!("cohort subject {id:?}: expected <group>-<nn> with nn from 01"))?;
    let cohort = if matched {
        cardiotwin_anatomy::Cohort::generate_matched(seed, n)
    } else {
        cardiotwin_anatomy::Cohort::generate(seed, n)
    };
    cohort
        .subjects
        .into_iter()
        .find(|s| s.id == id)
        .ok_or_else(|| {
            format!(
                "cohort subject {id:?}: the groups are healthy-male, healthy-female, postmi-male and postmi-female"
            )
        })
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
    (a.stimulus_cells, a.stimulus_times_ms) = heart.stimulus_cells();
    a
}

/// Publishes the heart, serves late joiners, and rebuilds and republishes it whenever a
/// parameter change is accepted (a new subject or spacing), until shutdown.
pub fn run(ctx: &mut NodeContext) -> Result<(), NodeError> {
    let mut publisher: Option<cardiotwin_runtime::Publisher<Anatomy>> = None;
    let mut rebuild = true;
    while !ctx.should_stop() {
        if rebuild {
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
        1024 + n * (12 + 36 + 2 + 8 + 16) + self.stimulus_cells.len() * 8
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn age_years_overrides_the_subjects_own_age_when_set() {
        let store = |v: serde_json::Value| {
            ParamStore::new("anatomy", param_specs())
                .with_values(v.as_object().expect("object"))
                .expect("valid")
        };
        let own = ParametricSpec::default_for(Sex::Female, 5.0)
            .build()
            .expect("heart")
            .age_years;
        let default = build_heart(&store(serde_json::json!({"spacing_mm": 5.0}))).expect("heart");
        assert_eq!(default.age_years, own, "the subject's own age by default");
        let set = build_heart(&store(
            serde_json::json!({"spacing_mm": 5.0, "age_years": 47.0}),
        ))
        .expect("heart");
        assert_eq!(set.age_years, Some(47.0));
    }

    #[test]
    fn cohort_subjects_are_named_and_bad_ones_refused() {
        let s = cohort_subject("1:postmi-female-03", false).expect("a subject");
        assert_eq!(s.id, "postmi-female-03");
        assert_eq!(s.group.sex(), Sex::Female);
        assert_eq!(
            s,
            cohort_subject("1:postmi-female-03", false).expect("again"),
            "seeded"
        );
        assert_ne!(
            s,
            cohort_subject("2:postmi-female-03", false).expect("other seed")
        );
        for (bad, needle) in [
            ("1", "expected cohort:<seed>:<id>"),
            ("x:healthy-male-01", "seed \"x\""),
            ("1:healthy-male-00", "nn from 01"),
            ("1:sick-male-01", "the groups are"),
        ] {
            let e = cohort_subject(bad, false).expect_err(bad);
            assert!(e.contains(needle), "{bad}: {e}");
        }
    }
}
