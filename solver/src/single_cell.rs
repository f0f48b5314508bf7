//! Single-cell pacing: biomarkers of the last beat, and pre-paced steady states cached by
//! model, cell type, condition and cycle length so tissue runs start from steady state.
//! The cache serialises (serde); keeping it on disk is the caller's business.

use serde::{Deserialize, Serialize};

use crate::error::SolverError;
use crate::ionic::{
    CellCondition, CellModel, MAX_STATES, MitchellSchaeffer, TenTusscher2006, ToRORd,
};
use crate::mesh::CellType;
use crate::monodomain::CellModelKind;

/// A model and one cell type, e.g. `tt06-epi`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct CellSpec {
    pub model: CellModelKind,
    pub cell_type: CellType,
}

impl std::str::FromStr for CellSpec {
    type Err = SolverError;

    /// `ms`, `tt06-endo|mid|epi`, `torord-endo|mid|epi`.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let unknown = || SolverError::UnknownModel(s.to_owned());
        if s == "ms" {
            return Ok(Self {
                model: CellModelKind::MitchellSchaeffer,
                cell_type: CellType::Endo,
            });
        }
        let (model, ty) = s.split_once('-').ok_or_else(unknown)?;
        let model = match model {
            "tt06" => CellModelKind::TenTusscher2006,
            "torord" => CellModelKind::ToRORd,
            _ => return Err(unknown()),
        };
        let cell_type = match ty {
            "endo" => CellType::Endo,
            "mid" => CellType::Mid,
            "epi" => CellType::Epi,
            _ => return Err(unknown()),
        };
        Ok(Self { model, cell_type })
    }
}

impl std::fmt::Display for CellSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.model == CellModelKind::MitchellSchaeffer {
            return f.write_str("ms");
        }
        let ty = match self.cell_type {
            CellType::Endo => "endo",
            CellType::Mid => "mid",
            CellType::Epi => "epi",
        };
        write!(f, "{}-{ty}", self.model.name())
    }
}

/// The last beat, sampled every time step.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CellTrace {
    /// Time since the start of the last beat's stimulus.
    pub t_ms: Vec<f64>,
    pub v_mv: Vec<f64>,
    /// Cytosolic calcium (nM); zeros for Mitchell-Schaeffer, which has none.
    pub cai_nm: Vec<f64>,
}

impl CellTrace {
    pub fn is_empty(&self) -> bool {
        self.t_ms.is_empty()
    }
}

/// Last-beat biomarkers. Clear `trace` (`CellTrace::default()`) to serialise only the eight
/// biomarker keys.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CellReport {
    /// From the time of maximal upstroke velocity to 90 / 50 / 40 % repolarisation.
    pub apd90_ms: f64,
    pub apd50_ms: f64,
    pub apd40_ms: f64,
    /// V at the start of the last beat (diastole).
    pub rmp_mv: f64,
    pub vpeak_mv: f64,
    pub dvdt_max_v_per_s: f64,
    pub cai_diastolic_nm: f64,
    pub cai_peak_nm: f64,
    #[serde(default, skip_serializing_if = "CellTrace::is_empty")]
    pub trace: CellTrace,
}

/// The pacing stimulus of each model's authors: amplitude (mV/ms, i.e. -I_stim in uA/uF) and
/// duration. TT06 CellML: -52 uA/uF for 1 ms; ToR-ORd: -53 uA/uF for 1 ms; Mitchell-Schaeffer:
/// 52 mV/ms for 1 ms (0.52 of its unit range, well above its 0.13 threshold).
pub fn pacing_stimulus(model: CellModelKind) -> (f64, f64) {
    match model {
        CellModelKind::MitchellSchaeffer => (52.0, 1.0),
        CellModelKind::TenTusscher2006 => (52.0, 1.0),
        CellModelKind::ToRORd => (53.0, 1.0),
    }
}

fn check_protocol(bcl_ms: f64, beats: u32, dt_ms: f64, max_dt: f64) -> Result<(), SolverError> {
    if !(bcl_ms.is_finite() && bcl_ms >= 50.0) {
        return Err(SolverError::Parameter {
            name: "bcl_ms",
            value: bcl_ms,
            expected: ">= 50",
        });
    }
    if beats == 0 {
        return Err(SolverError::Parameter {
            name: "beats",
            value: 0.0,
            expected: ">= 1",
        });
    }
    if !(dt_ms.is_finite() && dt_ms > 0.0 && dt_ms <= max_dt) {
        return Err(SolverError::Parameter {
            name: "dt_ms",
            value: dt_ms,
            expected: "> 0 and at most the model's stable step",
        });
    }
    Ok(())
}

/// Paces `beats` beats from `y`; records the last one into `trace` when given.
fn pace<M: CellModel>(
    model: &M,
    p: &M::Params,
    y: &mut [f64],
    protocol: (f64, u32, f64),
    stim: (f64, f64),
    mut trace: Option<&mut CellTrace>,
) -> Result<(), SolverError> {
    let (bcl_ms, beats, dt_ms) = protocol;
    let (amp, dur) = stim;
    let steps_per_beat = (bcl_ms / dt_ms).round() as usize;
    let to_nm = |y: &[f64]| M::CAI_INDEX.map_or(0.0, |i| y[i] * 1e6);
    // The tissue loop's tabulated step: pre-paced states match what tissue cells would reach.
    let table = model.table(dt_ms);
    for beat in 0..beats {
        let last = beat + 1 == beats;
        if last && let Some(tr) = trace.as_deref_mut() {
            tr.t_ms.clear();
            tr.v_mv.clear();
            tr.cai_nm.clear();
            tr.t_ms.reserve(steps_per_beat + 1);
            tr.v_mv.reserve(steps_per_beat + 1);
            tr.cai_nm.reserve(steps_per_beat + 1);
            tr.t_ms.push(0.0);
            tr.v_mv.push(y[0]);
            tr.cai_nm.push(to_nm(y));
        }
        for k in 0..steps_per_beat {
            let t0 = k as f64 * dt_ms;
            let overlap = ((t0 + dt_ms).min(dur) - t0).max(0.0);
            model.step_with(&table, p, 1.0, y, amp * overlap / dt_ms, dt_ms);
            if (k as u64).is_multiple_of(crate::monodomain::FLUSH_EVERY_STEPS) {
                // As the tissue does: keep states out of the slow subnormal range.
                for x in y.iter_mut() {
                    if x.abs() < crate::ionic::STATE_FLOOR {
                        *x = 0.0;
                    }
                }
            }
            if last && let Some(tr) = trace.as_deref_mut() {
                tr.t_ms.push(t0 + dt_ms);
                tr.v_mv.push(y[0]);
                tr.cai_nm.push(to_nm(y));
            }
        }
        if !y[0].is_finite() {
            return Err(SolverError::NonFinite {
                cell: 0,
                time_ms: f64::from(beat + 1) * bcl_ms,
            });
        }
    }
    Ok(())
}

/// Biomarkers of one recorded beat.
pub fn biomarkers(trace: &CellTrace) -> Result<CellReport, SolverError> {
    let (t, v) = (&trace.t_ms, &trace.v_mv);
    if v.len() < 3 {
        return Err(SolverError::NoActionPotential);
    }
    let rmp = v[0];
    let (mut i_up, mut dvdt) = (0, f64::NEG_INFINITY);
    for i in 0..v.len() - 1 {
        let d = (v[i + 1] - v[i]) / (t[i + 1] - t[i]);
        if d > dvdt {
            dvdt = d;
            i_up = i;
        }
    }
    let t_up = 0.5 * (t[i_up] + t[i_up + 1]);
    let (i_peak, vpeak) =
        v.iter().enumerate().fold(
            (0, f64::NEG_INFINITY),
            |acc, (i, &x)| if x > acc.1 { (i, x) } else { acc },
        );
    if vpeak < rmp + 40.0 {
        return Err(SolverError::NoActionPotential);
    }
    let apd = |frac: f64| -> Result<f64, SolverError> {
        let level = vpeak - frac * (vpeak - rmp);
        (i_peak..v.len() - 1)
            .find(|&i| v[i] >= level && v[i + 1] < level)
            .map(|i| {
                let f = (v[i] - level) / (v[i] - v[i + 1]);
                t[i] + f * (t[i + 1] - t[i]) - t_up
            })
            .ok_or(SolverError::NoActionPotential)
    };
    let cai = &trace.cai_nm;
    Ok(CellReport {
        apd90_ms: apd(0.9)?,
        apd50_ms: apd(0.5)?,
        apd40_ms: apd(0.4)?,
        rmp_mv: rmp,
        vpeak_mv: vpeak,
        dvdt_max_v_per_s: dvdt,
        cai_diastolic_nm: cai.first().copied().unwrap_or(0.0),
        cai_peak_nm: cai.iter().copied().fold(0.0, f64::max),
        trace: CellTrace::default(),
    })
}

fn run_model<M: CellModel>(
    model: M,
    spec: CellSpec,
    condition: CellCondition,
    protocol: (f64, u32, f64),
    initial: Option<&[f64]>,
    trace: Option<&mut CellTrace>,
) -> Result<Vec<f64>, SolverError> {
    check_protocol(protocol.0, protocol.1, protocol.2, model.max_dt_ms())?;
    let p = model.params(spec.cell_type, condition);
    let mut y = vec![0.0; M::N_STATES.max(1)];
    match initial {
        Some(s) if s.len() == M::N_STATES => y.copy_from_slice(s),
        Some(s) => {
            return Err(SolverError::StateLength {
                got: s.len(),
                expected: M::N_STATES,
            });
        }
        None => model.initial_state(&p, &mut y),
    }
    debug_assert!(y.len() <= MAX_STATES);
    pace(
        &model,
        &p,
        &mut y,
        protocol,
        pacing_stimulus(spec.model),
        trace,
    )?;
    Ok(y)
}

/// Paces from `initial` (the model's initial state when `None`) and returns the state at the
/// end of the last beat, recording that beat into `trace` when given.
pub fn pace_cell(
    spec: CellSpec,
    condition: CellCondition,
    bcl_ms: f64,
    beats: u32,
    dt_ms: f64,
    initial: Option<&[f64]>,
    trace: Option<&mut CellTrace>,
) -> Result<Vec<f64>, SolverError> {
    let protocol = (bcl_ms, beats, dt_ms);
    match spec.model {
        CellModelKind::MitchellSchaeffer => run_model(
            MitchellSchaeffer::default(),
            spec,
            condition,
            protocol,
            initial,
            trace,
        ),
        CellModelKind::TenTusscher2006 => {
            run_model(TenTusscher2006, spec, condition, protocol, initial, trace)
        }
        CellModelKind::ToRORd => run_model(ToRORd, spec, condition, protocol, initial, trace),
    }
}

/// Paces one cell `beats` beats at `bcl_ms` from the model's initial state and reports the
/// last beat.
pub fn run_single_cell(
    spec: CellSpec,
    condition: CellCondition,
    bcl_ms: f64,
    beats: u32,
    dt_ms: f64,
) -> Result<CellReport, SolverError> {
    run_single_cell_from(spec, condition, bcl_ms, beats, dt_ms, None)
}

/// As [`run_single_cell`], starting from a given state (e.g. a cached steady state).
pub fn run_single_cell_from(
    spec: CellSpec,
    condition: CellCondition,
    bcl_ms: f64,
    beats: u32,
    dt_ms: f64,
    initial: Option<&[f64]>,
) -> Result<CellReport, SolverError> {
    let mut trace = CellTrace::default();
    pace_cell(
        spec,
        condition,
        bcl_ms,
        beats,
        dt_ms,
        initial,
        Some(&mut trace),
    )?;
    let mut report = biomarkers(&trace)?;
    report.trace = trace;
    Ok(report)
}

/// One pre-paced steady state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PrepacedState {
    pub spec: CellSpec,
    /// `scenario` in caches written before the rename.
    #[serde(alias = "scenario")]
    pub condition: CellCondition,
    pub bcl_ms: f64,
    pub beats: u32,
    pub dt_ms: f64,
    /// Full state vector, V first (mV), at the end of the last beat.
    pub state: Vec<f64>,
}

/// In-memory cache of pre-paced states keyed by (spec, condition, bcl). An entry paced with at
/// least as many beats at the same dt satisfies a request.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PrepaceCache {
    pub entries: Vec<PrepacedState>,
}

impl PrepaceCache {
    pub fn get(
        &self,
        spec: CellSpec,
        condition: CellCondition,
        bcl_ms: f64,
    ) -> Option<&PrepacedState> {
        self.entries
            .iter()
            .find(|e| e.spec == spec && e.condition == condition && e.bcl_ms == bcl_ms)
    }

    /// The cached state, pacing (and storing) it first when absent or paced with fewer beats
    /// or another dt.
    pub fn get_or_pace(
        &mut self,
        spec: CellSpec,
        condition: CellCondition,
        bcl_ms: f64,
        beats: u32,
        dt_ms: f64,
    ) -> Result<&PrepacedState, SolverError> {
        let pos = self
            .entries
            .iter()
            .position(|e| e.spec == spec && e.condition == condition && e.bcl_ms == bcl_ms);
        let fresh =
            pos.is_some_and(|i| self.entries[i].beats >= beats && self.entries[i].dt_ms == dt_ms);
        if !fresh {
            let state = pace_cell(spec, condition, bcl_ms, beats, dt_ms, None, None)?;
            let entry = PrepacedState {
                spec,
                condition,
                bcl_ms,
                beats,
                dt_ms,
                state,
            };
            match pos {
                Some(i) => self.entries[i] = entry,
                None => self.entries.push(entry),
            }
        }
        let i = pos.unwrap_or(self.entries.len() - 1);
        Ok(&self.entries[i])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::TissueSolver;

    #[test]
    fn specs_parse_and_print() {
        for s in [
            "ms",
            "tt06-endo",
            "tt06-mid",
            "tt06-epi",
            "torord-endo",
            "torord-mid",
            "torord-epi",
        ] {
            let spec: CellSpec = s.parse().expect("known");
            assert_eq!(spec.to_string(), s);
        }
        assert!(matches!(
            "tt07-epi".parse::<CellSpec>(),
            Err(SolverError::UnknownModel(_))
        ));
    }

    /// ten Tusscher 2006 epi at 1 Hz against docs/science.md's (computed) steady state: APD90 ~301
    /// ms, RMP ~-85.4 mV, Vpeak ~38 mV, dV/dt max ~375 V/s. 30 beats from the CellML initial
    /// state (already close to steady state) at dt = 0.02 ms. Tolerances: APD90 3% (short
    /// pacing leaves slow Na_i/K_i drift of a few ms), RMP 1 mV, Vpeak 3 mV, dV/dt 15%
    /// (forward Euler on V with dt = 0.02 ms vs an adaptive solver).
    #[test]
    fn tt06_epi_steady_state_matches_reference() {
        let spec: CellSpec = "tt06-epi".parse().expect("spec");
        let r = run_single_cell(spec, CellCondition::Healthy, 1000.0, 30, 0.02).expect("runs");
        eprintln!(
            "tt06-epi apd90 {:.1} apd50 {:.1} rmp {:.2} vpeak {:.1} dvdt {:.0} cai {:.0}..{:.0} nM",
            r.apd90_ms,
            r.apd50_ms,
            r.rmp_mv,
            r.vpeak_mv,
            r.dvdt_max_v_per_s,
            r.cai_diastolic_nm,
            r.cai_peak_nm
        );
        assert!(
            (r.apd90_ms - 301.0).abs() < 0.03 * 301.0,
            "apd90 {}",
            r.apd90_ms
        );
        assert!((r.rmp_mv + 85.4).abs() < 1.0, "rmp {}", r.rmp_mv);
        assert!((r.vpeak_mv - 38.0).abs() < 3.0, "vpeak {}", r.vpeak_mv);
        assert!(
            (r.dvdt_max_v_per_s - 375.0).abs() < 0.15 * 375.0,
            "dvdt {}",
            r.dvdt_max_v_per_s
        );
        assert!(r.apd50_ms < r.apd90_ms && r.apd40_ms < r.apd50_ms);
        assert!(r.cai_peak_nm > 3.0 * r.cai_diastolic_nm);
        assert_eq!(r.trace.t_ms.len(), 50_001);
        // Only the eight biomarker keys once the trace is cleared.
        let mut bare = r.clone();
        bare.trace = CellTrace::default();
        let json = serde_json::to_value(&bare).expect("json");
        let keys: Vec<&String> = json.as_object().expect("object").keys().collect();
        assert_eq!(keys.len(), 8);
    }

    /// Cached states round-trip through serde and a second request does not re-pace.
    #[test]
    fn prepace_cache_serialises_and_is_reused() {
        let spec: CellSpec = "ms".parse().expect("spec");
        let mut cache = PrepaceCache::default();
        let a = cache
            .get_or_pace(spec, CellCondition::Healthy, 500.0, 3, 0.05)
            .expect("paced")
            .clone();
        let json = serde_json::to_string(&cache).expect("ser");
        let mut back: PrepaceCache = serde_json::from_str(&json).expect("de");
        assert_eq!(back, cache);
        let b = back
            .get_or_pace(spec, CellCondition::Healthy, 500.0, 2, 0.05)
            .expect("cached")
            .clone();
        assert_eq!(a, b);
        assert_eq!(back.entries.len(), 1);
        let mesh = crate::mesh::VoxelMesh::cuboid(0.5, [4, 2, 2]).expect("mesh");
        let mut sim = crate::monodomain::Simulation::new(
            &mesh,
            CellModelKind::MitchellSchaeffer,
            crate::monodomain::MonodomainConfig::default(),
            vec![],
        )
        .expect("sim");
        assert_eq!(
            sim.start_from_steady_state(&mut back, 500.0, 3, 0.05)
                .expect("set"),
            16
        );
        let mut y = [0.0; 2];
        sim.cell_state(3, &mut y);
        assert_eq!(y.to_vec(), a.state);
    }
}

#[cfg(test)]
mod torord_tests {
    use super::*;

    fn apd(spec: &str, condition: CellCondition) -> CellReport {
        let spec: CellSpec = spec.parse().expect("spec");
        run_single_cell(spec, condition, 1000.0, 20, 0.02).expect("runs")
    }

    /// ToR-ORd 1 Hz APD90 vs docs/science.md's (computed, 200 beats, fkatp CellML): endo 271, mid
    /// 330, epi 238 ms; RMP endo -88.9 mV. 20 beats from the CellML initial states (which are
    /// the authors' steady states) at dt = 0.02 ms: tolerance 3% on APD90 (slow drift left by
    /// short pacing and forward Euler on V; measured: endo 271, mid 327, epi 239) and 0.5 mV on
    /// RMP. Ranking mid > endo > epi.
    #[test]
    fn torord_apd90_by_cell_type_matches_reference_and_ranks() {
        let endo = apd("torord-endo", CellCondition::Healthy);
        let mid = apd("torord-mid", CellCondition::Healthy);
        let epi = apd("torord-epi", CellCondition::Healthy);
        eprintln!(
            "torord apd90 endo {:.1} mid {:.1} epi {:.1}",
            endo.apd90_ms, mid.apd90_ms, epi.apd90_ms
        );
        for (r, want) in [(&endo, 271.0), (&mid, 330.0), (&epi, 238.0)] {
            assert!(
                (r.apd90_ms - want).abs() < 0.03 * want,
                "apd90 {} vs {want}",
                r.apd90_ms
            );
        }
        assert!((endo.rmp_mv + 88.9).abs() < 0.5, "rmp {}", endo.rmp_mv);
        assert!(mid.apd90_ms > endo.apd90_ms && endo.apd90_ms > epi.apd90_ms);
    }

    /// Supplement Table 2 effects (paper Methods, SM Fig 3): acute ischemia shortens the APD and
    /// depolarises rest (ko 8.5 mM, IKATP); the healing infarct prolongs the APD with rest back
    /// near -89 mV; the border zone sits between.
    #[test]
    fn torord_remodelling_shortens_in_ischemia_and_prolongs_in_infarct() {
        let healthy = apd("torord-endo", CellCondition::Healthy);
        let isch = apd("torord-endo", CellCondition::Ischemia);
        let bz = apd("torord-endo", CellCondition::BorderZone);
        let inf = apd("torord-endo", CellCondition::Infarct);
        eprintln!(
            "torord endo apd90 healthy {:.0} ischemia {:.0} bz {:.0} infarct {:.0}; rmp {:.1} / {:.1}",
            healthy.apd90_ms, isch.apd90_ms, bz.apd90_ms, inf.apd90_ms, healthy.rmp_mv, isch.rmp_mv
        );
        assert!(isch.apd90_ms < 0.8 * healthy.apd90_ms);
        assert!(isch.rmp_mv > healthy.rmp_mv + 5.0);
        assert!(inf.apd90_ms > 1.2 * healthy.apd90_ms);
        assert!((inf.rmp_mv - healthy.rmp_mv).abs() < 2.0);
        assert!(healthy.apd90_ms < bz.apd90_ms && bz.apd90_ms < inf.apd90_ms);
    }
}
