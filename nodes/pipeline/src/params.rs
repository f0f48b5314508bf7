//! Every stage's parameters, declared once as a typed struct: the nodes publish these
//! declarations, launch files and sweep files are checked against them, and the stages read
//! the fields.

use cardiotwin_anatomy::{EndocardialActivation, InfarctRequest};
use cardiotwin_ecg::EcgScale;
use cardiotwin_msgs::node_params;
use cardiotwin_msgs::params::{NodeParams, ParamSpec};

/// `age_years` when the subject's own age is to be used.
pub const SUBJECTS_OWN_AGE: f64 = -1.0;

node_params! {
    /// The heart to build: the anatomy node's parameters.
    pub struct HeartParams for "anatomy" {
        /// infarct or ischemic zone: none, anteroseptal or inferolateral
        zone: String = "none", NextStep;
        /// ischemia (acute) or infarct (healing scar)
        stage: String = "ischemia", NextStep;
        /// fraction of the myocardium in the zone (core + border)
        zone_fraction: f64 = InfarctRequest::PAPER_FRACTION, NextStep, min 0.01, max 0.6;
        /// Purkinje-like schedule through a healing infarct, as a fraction of its healthy speed
        /// (the infarct tissue's conduction velocity over the healthy one); 0 leaves the
        /// infarct out of the schedule
        infarct_purkinje_speed: f64 = InfarctRequest::INFARCT_PURKINJE_SPEED_FRACTION, NextStep,
            min 0.0, max 1.0;
        /// female or male (parametric defaults), cohort:<seed>:<id> (a subject of the seeded
        /// Table 1 cohort, e.g. cohort:1:postmi-female-03), matched:<seed>:<id> (the same, with
        /// subject nn of every group drawn with the same deviates), or dti004:<folder> (real
        /// subject)
        subject: String = "female", NextStep;
        /// voxel spacing
        spacing_mm: f64 = 2.0, NextStep, unit "mm", min 0.2, max 5.0;
        /// how the endocardium spreads the root sites' activation: purkinje (every endocardial
        /// cell stimulated at its geodesic distance from the roots over purkinje_speed_m_per_s;
        /// works at any spacing) or fast_layer (the paper's x4 innermost 18% of the wall, at
        /// least one voxel thick)
        activation: String = "purkinje", NextStep;
        /// endocardial conduction speed of the purkinje schedule
        purkinje_speed_m_per_s: f64 = EndocardialActivation::PURKINJE_SPEED_M_PER_S, NextStep,
            unit "m/s", min 0.3, max 10.0;
        /// age, for the diagnosis thresholds; -1: the subject's own (parametric and cohort
        /// hearts carry one, 55 for a source without)
        age_years: f64 = SUBJECTS_OWN_AGE, NextStep, unit "years", min SUBJECTS_OWN_AGE,
            max 120.0;
    }
}

node_params! {
    /// Where the electrodes go: the electrodes node's parameters.
    pub struct PlacementParams for "electrodes" {
        /// study (baseline + the 42 transforms), baseline, or custom (the transforms parameter)
        grid: String = "study", NextStep;
        /// custom grid as JSON: [{"name": .., "translation_mm": [x, y, z], "spin_deg": ..,
        /// "verticality_deg": .., "tilt_deg": ..}, ..]
        transforms: String = "[]", NextStep;
    }
}

node_params! {
    /// The monodomain run: the solver node's parameters (it takes [`EcgParams`] as well, for
    /// its inline ECG).
    pub struct SolverParams for "solver" {
        /// tissue stage: healthy, ischemia (acute, in the anatomy's zone) or infarct (healing
        /// scar: border zone and core)
        stage: String = "healthy", Restart;
        /// cell model: ms (Mitchell-Schaeffer), tt06 or torord
        model: String = "ms", Restart;
        /// beats to simulate
        beats: i64 = 1, Restart, min 1, max 1000;
        /// basic cycle length
        bcl_ms: f64 = 600.0, Restart, unit "ms", min 100.0, max 5000.0;
        /// time step
        dt_ms: f64 = 0.05, Restart, unit "ms", min 0.001, max 0.5;
        /// cell ODE steps: multirate (blocks of cells away from an upstroke take 0.2 ms steps of
        /// an integrator stable there, diffusion keeps dt; ToR-ORd, the one model with such an
        /// integrator: other models, and the gpu backend, step every cell every dt) or fixed
        /// (every cell every dt: the reference); multirate:0.1 sets the coarse step (ms),
        /// multirate:coarse=0.2:calm=0.5:wake=1:still=0.05 every tolerance
        stepping: String = "multirate", Restart;
        /// time between VmFrames (1 ms gives 1 kHz ECGs)
        frame_interval_ms: f64 = 1.0, Restart, unit "ms", min 0.1, max 100.0;
        /// comma-separated nodes that must report running before the first frame (a node
        /// waiting for its inputs reports starting: the ecg node runs once its lead fields are
        /// built)
        wait_for: String = "ecg", Restart;
        /// cpu (the f64 reference) or gpu (Vulkan through wgpu: the best adapter there is, a
        /// clear error when there is none)
        backend: String = "cpu", Restart;
        /// worker threads, 0 = all cores
        threads: i64 = 0, Restart, min 0, max 256;
        /// node: publish Vm frames for the ecg node; inline: compute the ECGs here and publish
        /// EcgBlocks (for a remote solver)
        ecg: String = "node", Restart;
        /// multiplies the tissue conductivities (Niederer 2011 values): coarse meshes conduct
        /// too slowly or block, and a calibrated scale restores the conduction velocity
        conductivity_scale: f64 = 1.0, NextBeat, min 0.01, max 100.0;
        /// tissue conductivities: paper (Smith et al. 2025: 0.217 S/m along, 0.154 S/m across
        /// the fibres, tuned at 0.5 mm) or niederer (Niederer 2011: 0.1334 / 0.0176 S/m,
        /// continuum values)
        conductivity: String = "paper", Restart;
        /// none, or cable: scale the conductivities along and across the fibres until a cable
        /// at this spacing conducts as fast as at the spacing the conductivities were tuned at
        /// (paper: 0.5 mm; niederer: 0.1 mm), the tuneCV strategy of Costa et al. 2013;
        /// ischemic, border-zone and infarct cells get their own cable, so zone tissue conducts
        /// as it does there too; needed at 1-2 mm, where ToR-ORd tissue otherwise conducts far
        /// too slowly or blocks
        cv_calibration: String = "none", Restart;
        /// stop the run here (0: beats x bcl_ms); e.g. 450 ms of a 1000 ms beat covers QRS, ST
        /// and T
        duration_ms: f64 = 0.0, Restart, unit "ms", min 0.0;
        /// single-cell beats at bcl_ms before the tissue run, cached on disk (the paper: 100);
        /// 0 starts from the model's initial state
        prepace_beats: i64 = 0, Restart, min 0, max 1000;
        /// pre-paced states file (JSON); empty: $CARDIOTWIN_CACHE_DIR,
        /// $XDG_CACHE_HOME/cardiotwin or ~/.cache/cardiotwin, prepace-v1.json
        prepace_cache: String = "", Restart;
        /// publish Vm frames (turn off with ecg = inline to ship only ECGs)
        publish_vm: bool = true, Restart;
        /// a sweep job whose zone has cells that never activate: fail (every zone cell must
        /// activate, the default) or report (keep the job and count them in its result: the
        /// paper's protocol, whose fast layer leaves about half of an acutely ischemic zone
        /// unexcited at 0.5 mm, and whose ST includes that)
        zone_block: String = "fail", Restart;
    }
}

node_params! {
    /// The ECG product: the ecg node's parameters, and the solver's for its inline mode.
    pub struct EcgParams for "ecg" {
        /// physical (torso conductivity sigma_b), clinical (fitted so healthy hearts have
        /// clinical precordial QRS amplitudes, as SM1.7 did; see EcgScale::CLINICAL) or paper
        /// (the paper's own 0.0392 factor of SM1.7, for its MonoAlg3D units)
        scale: String = "physical", Restart;
        /// the source term: isotropic (geometry-only, the paper's MonoAlg3D pseudo-ECG, at
        /// source_sigma_s_per_m) or tensor (the monodomain tensor with each cell's multiplier,
        /// Niederer 2011 values)
        source: String = "isotropic", Restart;
        /// conductivity of the isotropic source (the paper's cross-fibre value)
        source_sigma_s_per_m: f64 = 0.154, Restart, unit "S/m", min 0.001, max 10.0;
        /// torso conductivity for physical millivolts
        sigma_b_s_per_m: f64 = EcgScale::DEFAULT_SIGMA_B_S_PER_M, Restart, unit "S/m",
            min 0.01, max 10.0;
        /// samples per EcgBlock
        block_samples: i64 = 100, Restart, unit "samples", min 1, max 10_000;
    }
}

node_params! {
    /// Whom the guideline reads the ECG for: the diagnosis node's parameters.
    pub struct DiagnosisParams for "diagnosis" {
        /// F or M; empty: from the anatomy
        sex: String = "", NextBeat;
        /// age; -1: from the anatomy
        age_years: f64 = -1.0, NextBeat, unit "years", min -1.0, max 120.0;
        /// sim time where the delineated (final) beat starts, e.g. 2000 for the third beat at
        /// 1 Hz; -1: detect the last beat from the signal
        beat_start_ms: f64 = 0.0, NextBeat, unit "ms", min -1.0;
    }
}

/// The node kinds a job takes parameters for, in the order a job runs them.
pub const JOB_NODES: [&str; 5] = ["anatomy", "electrodes", "solver", "ecg", "diagnosis"];

/// Everything a node of this kind declares: the solver also takes the ecg parameters, for its
/// inline ECG. `None` for a kind that is not one of [`JOB_NODES`].
pub fn node_specs(kind: &str) -> Option<Vec<ParamSpec>> {
    Some(match kind {
        "anatomy" => HeartParams::specs(),
        "electrodes" => PlacementParams::specs(),
        "solver" => [SolverParams::specs(), EcgParams::specs()].concat(),
        "ecg" => EcgParams::specs(),
        "diagnosis" => DiagnosisParams::specs(),
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn declarations_come_from_the_structs() {
        let specs = HeartParams::specs();
        let spacing = specs
            .iter()
            .find(|s| s.name == "spacing_mm")
            .expect("declared");
        assert_eq!(spacing.unit, "mm");
        assert_eq!((spacing.min, spacing.max), (Some(0.2), Some(5.0)));
        assert_eq!(spacing.default, serde_json::json!(2.0));
        assert_eq!(spacing.description, "voxel spacing");
        let zone = specs.iter().find(|s| s.name == "zone").expect("declared");
        assert_eq!(zone.min, None);
        let solver = node_specs("solver").expect("a job node");
        assert!(solver.iter().any(|s| s.name == "block_samples"));
        assert!(node_specs("worker").is_none());
    }

    #[test]
    fn values_over_the_defaults_are_checked_and_typed() {
        let given = serde_json::json!({"spacing_mm": 3.0, "subject": "male"});
        let p = HeartParams::from_values(given.as_object().expect("object")).expect("valid");
        assert_eq!(p.spacing_mm, 3.0);
        assert_eq!(p.subject, "male");
        assert_eq!(p.zone, "none", "a default");
        for (bad, needle) in [
            (
                serde_json::json!({"spacing": 3.0}),
                "unknown parameter \"spacing\"",
            ),
            (serde_json::json!({"spacing_mm": "3"}), "expected a number"),
            (serde_json::json!({"spacing_mm": 9.0}), "above the maximum"),
        ] {
            let e =
                HeartParams::from_values(bad.as_object().expect("object")).expect_err("refused");
            assert!(e.to_string().contains(needle), "{e}");
        }
    }

    #[test]
    fn one_store_serves_two_structs() {
        let mut store = cardiotwin_msgs::params::ParamStore::new(
            "solver",
            node_specs("solver").expect("a job node"),
        );
        store
            .set("block_samples", &serde_json::json!(50))
            .expect("an ecg parameter");
        store
            .set("beats", &serde_json::json!(3))
            .expect("a solver one");
        let solver: SolverParams = store.typed().expect("solver");
        let ecg: EcgParams = store.typed().expect("ecg");
        assert_eq!((solver.beats, ecg.block_samples), (3, 50));
    }
}
