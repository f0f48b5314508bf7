//! Building a heart: a parametric one, a subject of the seeded cohort, or a real subject,
//! with its endocardial activation, age and ischemic or infarcted zone.

use std::path::Path;

pub use cardiotwin_anatomy::Heart;
use cardiotwin_anatomy::{
    EndocardialActivation, InfarctLocation, InfarctRequest, ParametricSpec, Sex, TissueRules,
    TissueStage, dti::Dti004,
};
use cardiotwin_msgs::Anatomy;

use crate::PipelineError;
use crate::message::anatomy_from_mesh;
use crate::params::HeartParams;
use crate::placement::HeartPose;

/// The age given to a heart whose source has none (a DTI004 scan, a surface).
pub const AGE_WHEN_UNKNOWN_YEARS: f64 = 55.0;

/// Builds the heart the parameters name.
pub fn build_heart(params: &HeartParams) -> Result<Heart, PipelineError> {
    let subject = &params.subject;
    let spacing = params.spacing_mm;
    let err = |e: &dyn std::fmt::Display| PipelineError::Input {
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
    let activation = match params.activation.as_str() {
        "purkinje" => EndocardialActivation::Purkinje {
            speed_m_per_s: params.purkinje_speed_m_per_s,
            max_ab: EndocardialActivation::PURKINJE_MAX_AB,
        },
        "fast_layer" => EndocardialActivation::FastLayer,
        o => {
            return Err(PipelineError::Input {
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
    let age = params.age_years;
    if age >= 0.0 {
        heart.age_years = Some(age);
    } else if heart.age_years.is_none() {
        heart.age_years = Some(AGE_WHEN_UNKNOWN_YEARS);
    }
    let location = match params.zone.as_str() {
        "none" => None,
        "anteroseptal" => Some(InfarctLocation::Anteroseptal),
        "inferolateral" => Some(InfarctLocation::Inferolateral),
        o => {
            return Err(PipelineError::Input {
                what: "parameter zone".into(),
                reason: format!("{o:?}: expected none, anteroseptal or inferolateral"),
            });
        }
    };
    if let Some(location) = location {
        let stage = match params.stage.as_str() {
            "ischemia" => TissueStage::AcuteIschemia,
            "infarct" => TissueStage::Infarct,
            o => {
                return Err(PipelineError::Input {
                    what: "parameter stage".into(),
                    reason: format!("{o:?}: expected ischemia or infarct"),
                });
            }
        };
        let zone = cardiotwin_anatomy::infarct::apply(
            &mut heart,
            &InfarctRequest {
                purkinje_speed_fraction: params.infarct_purkinje_speed,
                ..InfarctRequest::new(location, stage, params.zone_fraction)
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
    let pose = HeartPose::of_heart(heart);
    (a.centre_mm, a.orientation_deg, a.electrodes_mm) =
        (pose.centre_mm, pose.orientation_deg, pose.electrodes_mm);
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
    let stimulated = heart.stimulus_cells();
    a.stimulus_from_schedule = stimulated
        .from_schedule
        .iter()
        .map(|&s| u8::from(s))
        .collect();
    (a.stimulus_cells, a.stimulus_times_ms) = (stimulated.cells, stimulated.times_ms);
    a
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn age_years_overrides_the_subjects_own_age_when_set() {
        let store = |v: serde_json::Value| {
            use cardiotwin_msgs::params::NodeParams;
            HeartParams::from_values(v.as_object().expect("object")).expect("valid")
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
