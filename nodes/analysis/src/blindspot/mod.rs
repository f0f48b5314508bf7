//! Blind-spot maps (the paper's Figures 5A and 6C): where on the chest an infarct's ECG signs
//! can be recorded at all. One simulation's Vm frames serve thousands of virtual electrodes
//! through point lead fields; each is a unipolar lead against the Wilson terminal of the
//! standard limb electrodes, delineated like the diagnosis node delineates V1-V6.
//!
//! The chest is the model's own: the torso is an infinite homogeneous medium, so there is no
//! surface to sample but the one the electrodes imply. The map lies on an elliptic cylinder
//! fitted to the standard placement, the chest model the parametric placement is built on
//! (`Placement::standard`): midline half-way between V1 and V2, half-width from the midline to
//! V6, depth from V6's mid-axillary plane to the sternum (V1/V2), from the right to the left
//! mid-axillary line, over a height centred on V6. Points are a regular grid in arc length
//! and height, so every point stands for the same area of chest.

pub mod svg;

use std::sync::atomic::AtomicBool;

use cardiotwin_clinical::{DelineationConfig, delineate_beat, last_beat_start};
use cardiotwin_ecg::{PointLeadFields, leads::wilson_central_terminal};
use cardiotwin_msgs::{ActivationMap, Anatomy, Diagnosis, EcgBlock, ElectrodeSets};
use cardiotwin_pipeline::Job;
use cardiotwin_pipeline::job::{
    JobError, JobResult, JobWatch, ProgressFn, SetResult, run_job, set_result,
};
use cardiotwin_pipeline::message::mesh_from_anatomy;
use serde::{Deserialize, Serialize};

/// How the map is sampled and read.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MapOptions {
    /// Grid step in arc length and height, mm.
    pub grid_mm: f64,
    /// Height of the map, centred on V6's level, mm.
    pub height_mm: f64,
    /// ST amplitude that counts as elevation, mV (the guideline's cut-point outside V2-V3).
    pub cut_mv: f64,
}

impl Default for MapOptions {
    fn default() -> Self {
        Self {
            grid_mm: 10.0,
            height_mm: 240.0,
            cut_mv: 0.1,
        }
    }
}

/// The elliptic chest of a standard placement: `x = x_m + a sin(psi)`, `y = y_6 - b cos(psi)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Chest {
    pub midline_x_mm: f64,
    pub axillary_y_mm: f64,
    pub half_width_mm: f64,
    pub depth_mm: f64,
    /// V6's height: the map's zero.
    pub v6_z_mm: f64,
}

/// Electrode order in a placement (`Electrode::ALL`): RA, LA, LL, RL, V1..V6.
const V1: usize = 4;
const V6: usize = 9;
pub const PRECORDIAL: [&str; 6] = ["V1", "V2", "V3", "V4", "V5", "V6"];

impl Chest {
    /// Fits the chest to a placement's ten positions (mm, the heart's frame).
    pub fn fit(placement: &[[f64; 3]; 10]) -> Result<Self, String> {
        let (v1, v2, v6) = (placement[V1], placement[V1 + 1], placement[V6]);
        let midline_x_mm = 0.5 * (v1[0] + v2[0]);
        let half_width_mm = v6[0] - midline_x_mm;
        let depth_mm = v6[1] - v1[1].min(v2[1]);
        if !(half_width_mm >= 30.0 && depth_mm >= 30.0) {
            return Err(format!(
                "the standard electrodes do not outline a chest: V6 lies {half_width_mm:.0} mm left of the V1/V2 midline and {depth_mm:.0} mm behind the sternum (both must be at least 30 mm; x points to the patient's left, y posterior)"
            ));
        }
        Ok(Self {
            midline_x_mm,
            axillary_y_mm: v6[1],
            half_width_mm,
            depth_mm,
            v6_z_mm: v6[2],
        })
    }

    fn at(&self, psi: f64, z_mm: f64) -> [f64; 3] {
        [
            self.midline_x_mm + self.half_width_mm * psi.sin(),
            self.axillary_y_mm - self.depth_mm * psi.cos(),
            z_mm,
        ]
    }

    /// Arc length from the midline to angle `psi` (negative to the right), mm.
    fn arc_mm(&self, psi: f64) -> f64 {
        let n = 400;
        let h = psi / f64::from(n);
        (0..n)
            .map(|i| {
                let p = (f64::from(i) + 0.5) * h;
                (self.half_width_mm * p.cos()).hypot(self.depth_mm * p.sin()) * h
            })
            .sum()
    }

    /// Where a position projects onto the map: (arc length from the midline, height above
    /// V6), mm.
    pub fn project(&self, p: [f64; 3]) -> (f64, f64) {
        let psi = ((p[0] - self.midline_x_mm) / self.half_width_mm)
            .atan2((self.axillary_y_mm - p[1]) / self.depth_mm);
        (self.arc_mm(psi), p[2] - self.v6_z_mm)
    }

    /// The map's points: a grid of step `grid_mm` in arc length and height.
    pub fn grid(&self, grid_mm: f64, height_mm: f64) -> Vec<ChestPoint> {
        let half = std::f64::consts::FRAC_PI_2;
        // Angles at every grid_mm of arc, from the midline out to each side.
        let mut psis = vec![0.0];
        for side in [1.0, -1.0] {
            let mut psi: f64 = 0.0;
            let mut next = grid_mm;
            let step = 0.001 * side;
            let mut arc = 0.0;
            while psi.abs() < half {
                let p = psi + 0.5 * step;
                arc += (self.half_width_mm * p.cos()).hypot(self.depth_mm * p.sin()) * step.abs();
                psi += step;
                if arc >= next {
                    psis.push(psi);
                    next += grid_mm;
                }
            }
        }
        psis.sort_by(f64::total_cmp);
        let rows = (height_mm / grid_mm).floor() as i64 / 2;
        let mut out = Vec::new();
        for k in -rows..=rows {
            let z = self.v6_z_mm + k as f64 * grid_mm;
            for &psi in &psis {
                out.push(ChestPoint {
                    arc_mm: self.arc_mm(psi),
                    height_mm: z - self.v6_z_mm,
                    position_mm: self.at(psi, z),
                });
            }
        }
        out
    }
}

/// A point of the map.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ChestPoint {
    /// Arc length from the midline, mm (negative: the patient's right).
    pub arc_mm: f64,
    /// Height above V6, mm.
    pub height_mm: f64,
    /// In the heart's frame.
    pub position_mm: [f64; 3],
}

/// What the delineator finds at one point.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PointReading {
    pub point: ChestPoint,
    pub st_mv: Option<f64>,
    pub qrs_duration_ms: Option<f64>,
    pub tpte_ms: Option<f64>,
}

/// The biomarkers of one trace.
struct Measured {
    st_mv: Option<f64>,
    qrs_duration_ms: Option<f64>,
    tpte_ms: Option<f64>,
}

/// A precordial electrode on the map.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ElectrodeMark {
    pub electrode: String,
    pub position_mm: [f64; 3],
    pub arc_mm: f64,
    pub height_mm: f64,
    pub st_mv: Option<f64>,
    /// To the nearest map point whose ST reaches the cut-point (0 when this one does; none
    /// when no point does).
    pub distance_to_elevation_mm: Option<f64>,
}

/// One of the study's placements against the map.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlacementMark {
    pub set_name: String,
    /// The diagnosis of this placement's twelve leads (sex- and age-specific cut-points).
    pub st_elevation: bool,
    pub elevated_leads: Vec<String>,
    pub electrodes: Vec<ElectrodeMark>,
}

/// A blind-spot map and its summary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BlindspotMap {
    pub subject_id: String,
    pub sex: String,
    pub age_years: f64,
    pub scenario: String,
    pub options: MapOptions,
    pub ecg_scale: String,
    pub chest: Chest,
    pub points: Vec<PointReading>,
    /// Map points left out because they lie within a mesh spacing of the heart.
    pub points_in_tissue: usize,
    /// Fraction of the mapped chest where ST reaches the cut-point.
    pub elevated_fraction: f64,
    /// The largest ST on the map and where.
    pub max_st_mv: Option<f64>,
    pub max_st_at: Option<ChestPoint>,
    /// The baseline placement's V1-V6.
    pub standard: Vec<ElectrodeMark>,
    /// Every placement of the run (the study's 43 with the study grid).
    pub placements: Vec<PlacementMark>,
    /// Largest difference between the map's traces at V1-V6 and the ECG the job computed
    /// there, mV: the two paths must agree.
    pub standard_leads_max_diff_mv: f64,
    /// The map's unipolar traces at the baseline's V1-V6, 1 kHz from `trace_t0_ms`, mV.
    #[serde(skip)]
    pub standard_traces_mv: Vec<Vec<f64>>,
    pub trace_t0_ms: f64,
}

/// Collects what a map needs while the job runs.
#[derive(Default)]
struct Collect {
    anatomy: Option<Anatomy>,
    sets: Option<ElectrodeSets>,
    times_ms: Vec<f64>,
    frames: Vec<Vec<f32>>,
    activation: Option<ActivationMap>,
}

impl JobWatch for Collect {
    fn anatomy(&mut self, heart: &cardiotwin_anatomy::Heart, sets: &ElectrodeSets) {
        self.anatomy = Some(cardiotwin_pipeline::heart::anatomy_msg(heart));
        self.sets = Some(sets.clone());
    }

    /// Every frame: the map is drawn from the whole beat's V.
    fn wants_frame(&mut self, _t_ms: f64, _final_frame: bool) -> bool {
        true
    }

    fn frame(&mut self, t_ms: f64, _beat: u32, _final_frame: bool, vm_mv: &[f32]) {
        self.times_ms.push(t_ms);
        self.frames.push(vm_mv.to_vec());
    }

    fn activation(&mut self, map: &ActivationMap) {
        self.activation = Some(map.clone());
    }
}

/// Runs `job` and maps its last beat on the chest.
pub fn run_blindspot(
    job: &Job,
    options: &MapOptions,
    progress: &ProgressFn<'_>,
) -> Result<(BlindspotMap, JobResult), JobError> {
    let fail = |message: String| JobError::Failed {
        job: job.id.clone(),
        message,
    };
    if !(options.grid_mm >= 1.0 && options.height_mm >= options.grid_mm) {
        return Err(fail(format!(
            "grid {} mm over {} mm: the step must be at least 1 mm and the height at least one step",
            options.grid_mm, options.height_mm
        )));
    }
    let mut seen = Collect::default();
    let (result, messages) = run_job(
        job,
        "blindspot",
        &AtomicBool::new(false),
        progress,
        &mut seen,
    )?;
    progress(1.0, "mapping the chest");
    let (Some(anatomy), Some(sets)) = (seen.anatomy.take(), seen.sets.take()) else {
        return Err(fail("the job showed no anatomy".into()));
    };
    let ecg: cardiotwin_pipeline::EcgParams = job.params_of()?;
    let scale = cardiotwin_pipeline::ecg::ecg_scale(&ecg).map_err(|e| fail(e.to_string()))?;
    let beat_start_ms = job
        .params_of::<cardiotwin_pipeline::DiagnosisParams>()?
        .beat_start_ms;
    let map = map_frames(
        &anatomy,
        &sets,
        &seen.times_ms,
        &seen.frames,
        scale,
        beat_start_ms,
        result.max_activation_ms,
        options,
    )
    .map_err(fail)?;
    let map = BlindspotMap {
        scenario: job.scenario.name().to_string(),
        sex: result.sex.clone(),
        age_years: result.age_years,
        placements: placements(&map.chest, &map.points, &sets, &result.sets, options.cut_mv),
        standard_leads_max_diff_mv: standard_leads_diff(&map, &sets, &messages.ecg),
        ..map
    };
    Ok((map, result))
}

/// A recorded session's run, as a bag holds it: what a map needs instead of a simulation.
#[derive(Debug, Default)]
pub struct RecordedRun {
    pub anatomy: Option<Anatomy>,
    pub sets: Option<ElectrodeSets>,
    /// Every recorded Vm frame: (sim time, beat, Vm).
    pub frames: Vec<(f64, u32, Vec<f32>)>,
    pub activation: Vec<ActivationMap>,
    pub ecg: Vec<EcgBlock>,
    pub diagnoses: Vec<Diagnosis>,
}

/// Maps the last recorded beat of a session (its first anatomy and electrode sets; the ECG
/// scale of its EcgBlocks, physical when none was recorded).
pub fn map_recorded(run: &RecordedRun, options: &MapOptions) -> Result<BlindspotMap, String> {
    let anatomy = run.anatomy.as_ref().ok_or("no Anatomy message recorded")?;
    let sets = run
        .sets
        .as_ref()
        .ok_or("no ElectrodeSets message recorded")?;
    let last_beat = run
        .frames
        .last()
        .map(|f| f.1)
        .ok_or("no VmFrame recorded (record with vm_stride = 1)")?;
    let frames: Vec<&(f64, u32, Vec<f32>)> =
        run.frames.iter().filter(|f| f.1 == last_beat).collect();
    let times: Vec<f64> = frames.iter().map(|f| f.0).collect();
    if times
        .windows(2)
        .any(|w| (w[1] - w[0] - (times[1] - times[0])).abs() > 1e-6)
    {
        return Err(
            "the recorded Vm frames are not evenly spaced: record with vm_stride = 1".into(),
        );
    }
    let vm: Vec<Vec<f32>> = frames.iter().map(|f| f.2.clone()).collect();
    let scale = match run.ecg.first() {
        Some(b) if b.scale.starts_with("paper") => cardiotwin_ecg::EcgScale::Empirical {
            factor: b.scale_factor,
        },
        Some(b) if b.scale == "clinical" => cardiotwin_ecg::EcgScale::Clinical {
            factor: b.scale_factor,
        },
        Some(b) if b.scale == "physical" => cardiotwin_ecg::EcgScale::Physical {
            sigma_b_s_per_m: b.scale_factor,
        },
        _ => cardiotwin_ecg::EcgScale::PHYSICAL_DEFAULT,
    };
    let max_activation = run
        .activation
        .iter()
        .rfind(|m| m.beat == last_beat)
        .and_then(cardiotwin_pipeline::diagnose::max_activation_ms);
    let map = map_frames(
        anatomy,
        sets,
        &times,
        &vm,
        scale,
        times[0],
        max_activation,
        options,
    )?;
    let names: std::collections::BTreeMap<u32, &str> =
        sets.sets.iter().map(|s| (s.id, s.name.as_str())).collect();
    // The diagnosis node reads the run's final beat once; the last Diagnosis of each set.
    let last: std::collections::BTreeMap<u32, &Diagnosis> = run
        .diagnoses
        .iter()
        .map(|d| (d.electrode_set_id, d))
        .collect();
    let results: Vec<SetResult> = last
        .values()
        .map(|d| set_result(d, names.get(&d.electrode_set_id).copied().unwrap_or("")))
        .collect();
    let (sex, age) = run
        .diagnoses
        .last()
        .map_or((anatomy.sex.clone(), anatomy.age_years), |d| {
            (d.sex.clone(), d.age_years)
        });
    Ok(BlindspotMap {
        scenario: "recorded".into(),
        sex,
        age_years: age,
        placements: placements(&map.chest, &map.points, sets, &results, options.cut_mv),
        standard_leads_max_diff_mv: standard_leads_diff(&map, sets, &run.ecg),
        ..map
    })
}

fn nearest_elevated(points: &[PointReading], cut_mv: f64, p: [f64; 3]) -> Option<f64> {
    points
        .iter()
        .filter(|r| r.st_mv.is_some_and(|s| s >= cut_mv))
        .map(|r| {
            let q = r.point.position_mm;
            ((q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2) + (q[2] - p[2]).powi(2)).sqrt()
        })
        .min_by(f64::total_cmp)
}

fn mark(
    chest: &Chest,
    points: &[PointReading],
    cut_mv: f64,
    name: &str,
    p: [f64; 3],
    st_mv: Option<f64>,
) -> ElectrodeMark {
    let (arc_mm, height_mm) = chest.project(p);
    let distance = if st_mv.is_some_and(|s| s >= cut_mv) {
        Some(0.0)
    } else {
        nearest_elevated(points, cut_mv, p)
    };
    ElectrodeMark {
        electrode: name.to_string(),
        position_mm: p,
        arc_mm,
        height_mm,
        st_mv,
        distance_to_elevation_mm: distance,
    }
}

/// The placements' V1-V6 on the map, with the ST their own diagnosis measured.
fn placements(
    chest: &Chest,
    points: &[PointReading],
    sets: &ElectrodeSets,
    results: &[SetResult],
    cut_mv: f64,
) -> Vec<PlacementMark> {
    sets.sets
        .iter()
        .filter_map(|s| {
            let r = results.iter().find(|r| r.set_id == s.id)?;
            let electrodes = PRECORDIAL
                .iter()
                .enumerate()
                .filter_map(|(k, name)| {
                    let p = s.positions_mm.chunks_exact(3).nth(V1 + k)?;
                    let st = r
                        .leads
                        .iter()
                        .find(|l| l.lead == *name)
                        .and_then(|l| l.st_mv);
                    Some(mark(chest, points, cut_mv, name, [p[0], p[1], p[2]], st))
                })
                .collect();
            Some(PlacementMark {
                set_name: s.name.clone(),
                st_elevation: r.st_elevation,
                elevated_leads: r.elevated_leads.clone(),
                electrodes,
            })
        })
        .collect()
}

/// The baseline placement: the set named "baseline", else the first.
fn baseline(sets: &ElectrodeSets) -> Option<(u32, [[f64; 3]; 10])> {
    let s = sets
        .sets
        .iter()
        .find(|s| s.name == "baseline")
        .or_else(|| sets.sets.first())?;
    if s.positions_mm.len() != 30 {
        return None;
    }
    Some((
        s.id,
        std::array::from_fn(|e| {
            [
                s.positions_mm[3 * e],
                s.positions_mm[3 * e + 1],
                s.positions_mm[3 * e + 2],
            ]
        }),
    ))
}

/// The map of recorded frames (`times_ms[i]` is frame i's time): point lead fields, unipolar
/// traces against the baseline's Wilson terminal, delineation of the beat from
/// `beat_start_ms` (the last beat when negative) like the diagnosis node.
#[allow(clippy::too_many_arguments)]
pub fn map_frames(
    anatomy: &Anatomy,
    sets: &ElectrodeSets,
    times_ms: &[f64],
    frames: &[Vec<f32>],
    scale: cardiotwin_ecg::EcgScale,
    beat_start_ms: f64,
    max_activation_ms: Option<f64>,
    options: &MapOptions,
) -> Result<BlindspotMap, String> {
    let (_, placement) = baseline(sets).ok_or("no electrode set with ten electrodes")?;
    let chest = Chest::fit(&placement)?;
    let grid = chest.grid(options.grid_mm, options.height_mm);
    let mesh = mesh_from_anatomy(anatomy).map_err(|e| format!("the anatomy: {e}"))?;
    // The ten standard positions first: their Wilson terminal is every point's reference.
    let mut positions: Vec<[f64; 3]> = placement.to_vec();
    positions.extend(grid.iter().map(|p| p.position_mm));
    // The ecg node's default source, so the map's placement ECG is the recorded one.
    let fields = PointLeadFields::build(&mesh, cardiotwin_ecg::EcgSource::PAPER, &positions, scale)
        .map_err(|e| format!("point lead fields: {e}"))?;
    let row_of = |i: usize| fields.kept().binary_search(&i).ok();
    let limb = [row_of(0), row_of(1), row_of(2)];
    let [Some(ra), Some(la), Some(ll)] = limb else {
        return Err("a limb electrode lies within a mesh spacing of the heart".into());
    };
    let rows = fields.kept().len();
    let mut potentials = vec![0.0; rows];
    // traces[row][frame], unipolar.
    let mut traces = vec![Vec::with_capacity(frames.len()); rows];
    for f in frames {
        fields
            .apply(f, &mut potentials)
            .map_err(|e| format!("a Vm frame: {e}"))?;
        let wct = wilson_central_terminal(potentials[ra], potentials[la], potentials[ll]);
        for (t, p) in traces.iter_mut().zip(&potentials) {
            t.push(p - wct);
        }
    }
    let rate_hz = match times_ms {
        [a, b, ..] if b > a => 1000.0 / (b - a),
        _ => return Err("fewer than two Vm frames".into()),
    };
    let t0_ms = times_ms[0];
    let config = DelineationConfig::paper();
    let mut at_1khz = Vec::with_capacity(rows);
    for t in &traces {
        at_1khz.push(
            cardiotwin_clinical::resample::resample_to_1khz(t, rate_hz)
                .map_err(|e| format!("resampling: {e}"))?,
        );
    }
    let start = if beat_start_ms >= 0.0 {
        ((beat_start_ms - t0_ms).round().max(0.0)) as usize
    } else {
        let standard: Vec<&[f64]> = (V1..=V6)
            .filter_map(row_of)
            .map(|r| at_1khz[r].as_slice())
            .collect();
        last_beat_start(&standard)
    };
    let read = |row: usize| -> Result<Measured, String> {
        let x = &at_1khz[row];
        if start >= x.len() {
            return Err(format!(
                "the beat starts at {beat_start_ms} ms, after the last frame"
            ));
        }
        let d = delineate_beat(&x[start..], &config, max_activation_ms)
            .map_err(|e| format!("delineation: {e}"))?;
        Ok(Measured {
            st_mv: d.st_mv,
            qrs_duration_ms: d.qrs_duration_ms(),
            tpte_ms: d.tpte_ms(),
        })
    };
    let mut points = Vec::with_capacity(grid.len());
    for (g, point) in grid.iter().enumerate() {
        let Some(row) = row_of(10 + g) else { continue };
        let m = read(row)?;
        points.push(PointReading {
            point: *point,
            st_mv: m.st_mv,
            qrs_duration_ms: m.qrs_duration_ms,
            tpte_ms: m.tpte_ms,
        });
    }
    let mut standard = Vec::new();
    for (k, name) in PRECORDIAL.iter().enumerate() {
        let st = match row_of(V1 + k) {
            Some(r) => read(r)?.st_mv,
            None => None,
        };
        standard.push(mark(
            &chest,
            &points,
            options.cut_mv,
            name,
            placement[V1 + k],
            st,
        ));
    }
    let measured: Vec<&PointReading> = points.iter().filter(|p| p.st_mv.is_some()).collect();
    let elevated = measured
        .iter()
        .filter(|p| p.st_mv.is_some_and(|s| s >= options.cut_mv))
        .count();
    let max = measured.iter().max_by(|a, b| {
        a.st_mv
            .unwrap_or(f64::MIN)
            .total_cmp(&b.st_mv.unwrap_or(f64::MIN))
    });
    Ok(BlindspotMap {
        subject_id: anatomy.subject_id.clone(),
        sex: anatomy.sex.clone(),
        age_years: anatomy.age_years,
        scenario: String::new(),
        options: options.clone(),
        ecg_scale: match scale {
            cardiotwin_ecg::EcgScale::Physical { sigma_b_s_per_m } => {
                format!("physical (sigma_b {sigma_b_s_per_m} S/m)")
            }
            cardiotwin_ecg::EcgScale::Empirical { factor } => format!("paper (x{factor})"),
            cardiotwin_ecg::EcgScale::Clinical { factor } => format!("clinical (x{factor})"),
        },
        chest,
        points_in_tissue: grid.len() - points.len(),
        elevated_fraction: if measured.is_empty() {
            0.0
        } else {
            elevated as f64 / measured.len() as f64
        },
        max_st_mv: max.and_then(|p| p.st_mv),
        max_st_at: max.map(|p| p.point),
        standard,
        placements: Vec::new(),
        standard_leads_max_diff_mv: f64::NAN,
        standard_traces_mv: (V1..=V6)
            .map(|e| row_of(e).map(|r| at_1khz[r].clone()).unwrap_or_default())
            .collect(),
        trace_t0_ms: t0_ms,
        points,
    })
}

/// Largest |map trace - job ECG| at the baseline's V1-V6 over the run, mV. The map keeps only
/// readings, so the traces are recomputed at the six positions here (six rows, cheap).
fn standard_leads_diff(map: &BlindspotMap, sets: &ElectrodeSets, blocks: &[EcgBlock]) -> f64 {
    let Some((id, _)) = baseline(sets) else {
        return f64::NAN;
    };
    let mut worst: f64 = 0.0;
    let mut compared = 0usize;
    for b in blocks {
        let Some(si) = b.electrode_set_ids.iter().position(|&s| s == id) else {
            continue;
        };
        for (k, name) in PRECORDIAL.iter().enumerate() {
            let Some(li) = b.leads.iter().position(|l| l == name) else {
                continue;
            };
            let Some(lead) = b.lead(si, li) else { continue };
            let Some(reference) = map.standard_traces_mv.get(k) else {
                continue;
            };
            let dt_ms = if b.sample_rate_hz > 0.0 {
                1000.0 / b.sample_rate_hz
            } else {
                1.0
            };
            for (i, v) in lead.iter().enumerate() {
                // The map's traces are at 1 kHz from trace_t0_ms.
                let at = (b.t0_ms + i as f64 * dt_ms - map.trace_t0_ms).round();
                if at < 0.0 {
                    continue;
                }
                if let Some(r) = reference.get(at as usize) {
                    worst = worst.max((f64::from(*v) - r).abs());
                    compared += 1;
                }
            }
        }
    }
    if compared == 0 { f64::NAN } else { worst }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cardiotwin_ecg::EcgScale;
    use cardiotwin_solver::mesh::VoxelMesh;

    /// A chest around a 10 mm cube at (4.5, 4.5, 4.5): V1/V2 60 mm in front, V6 80 mm to the
    /// left at the cube's height, limb electrodes far above and below.
    fn placement() -> [[f64; 3]; 10] {
        let c = [4.5, 4.5, 4.5];
        let at = |x: f64, y: f64, z: f64| [c[0] + x, c[1] + y, c[2] + z];
        [
            at(-120.0, -30.0, 250.0),
            at(120.0, -30.0, 250.0),
            at(60.0, 0.0, -300.0),
            at(-60.0, 0.0, -300.0),
            at(-25.0, -60.0, 30.0),
            at(25.0, -60.0, 30.0),
            at(45.0, -55.0, 15.0),
            at(60.0, -40.0, 0.0),
            at(72.0, -25.0, 0.0),
            at(80.0, 0.0, 0.0),
        ]
    }

    /// Potentials against the Wilson terminal on the map for a Vm that rises along `g`.
    fn map_of(g: [f64; 3]) -> (Vec<ChestPoint>, Vec<f64>) {
        let mesh = VoxelMesh::cuboid(1.0, [10, 10, 10]).expect("mesh");
        let vm: Vec<f32> = (0..mesh.len())
            .map(|c| {
                let x = mesh.centre_mm(c);
                (g[0] * x[0] + g[1] * x[1] + g[2] * x[2]) as f32
            })
            .collect();
        let p = placement();
        let chest = Chest::fit(&p).expect("chest");
        let grid = chest.grid(10.0, 200.0);
        let mut positions = p.to_vec();
        positions.extend(grid.iter().map(|q| q.position_mm));
        let fields = PointLeadFields::build(
            &mesh,
            cardiotwin_solver::conductivity::Conductivity::NIEDERER_2011,
            &positions,
            EcgScale::PHYSICAL_DEFAULT,
        )
        .expect("fields");
        assert_eq!(
            fields.kept().len(),
            positions.len(),
            "every point is outside the cube"
        );
        let mut phi = vec![0.0; positions.len()];
        fields.apply(&vm, &mut phi).expect("apply");
        let wct = wilson_central_terminal(phi[0], phi[1], phi[2]);
        (grid, phi[10..].iter().map(|v| v - wct).collect())
    }

    fn argmax(v: &[f64]) -> usize {
        (0..v.len())
            .max_by(|&a, &b| v[a].total_cmp(&v[b]))
            .expect("points")
    }

    /// A current dipole `p` at the cube's centre, against the same Wilson terminal: the
    /// potential theory gives, up to a positive factor.
    fn dipole(p: [f64; 3], grid: &[ChestPoint]) -> Vec<f64> {
        let at = |e: [f64; 3]| {
            let r = [e[0] - 4.5, e[1] - 4.5, e[2] - 4.5];
            let d = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
            (p[0] * r[0] + p[1] * r[1] + p[2] * r[2]) / d.powi(3)
        };
        let l = placement();
        let wct = wilson_central_terminal(at(l[0]), at(l[1]), at(l[2]));
        grid.iter().map(|q| at(q.position_mm) - wct).collect()
    }

    fn correlation(a: &[f64], b: &[f64]) -> f64 {
        let n = a.len() as f64;
        let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
        let cov: f64 = a.iter().zip(b).map(|(x, y)| (x - ma) * (y - mb)).sum();
        let va: f64 = a.iter().map(|x| (x - ma).powi(2)).sum();
        let vb: f64 = b.iter().map(|y| (y - mb).powi(2)).sum();
        cov / (va * vb).sqrt()
    }

    #[test]
    fn a_dipole_is_largest_where_theory_puts_it() {
        // Vm rising along g drives the source current, and the dipole, along -sigma g: the
        // fibres run along x, so sigma is diagonal (along, across, across).
        let c = cardiotwin_solver::conductivity::Conductivity::NIEDERER_2011;
        let sigma = [c.fibre_s_per_m, c.sheet_s_per_m, c.normal_s_per_m];
        for g in [
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0],
            [-1.0, 4.0, 0.0],
        ] {
            let (grid, phi) = map_of(g);
            let p = [-sigma[0] * g[0], -sigma[1] * g[1], -sigma[2] * g[2]];
            let theory = dipole(p, &grid);
            let (m, t) = (grid[argmax(&phi)], grid[argmax(&theory)]);
            assert!(
                (m.arc_mm - t.arc_mm).abs() <= 10.5 && (m.height_mm - t.height_mm).abs() <= 10.5,
                "g {g:?}: map peak {m:?}, dipole peak {t:?}"
            );
            let r = correlation(&phi, &theory);
            assert!(r > 0.99, "g {g:?}: correlation {r}");
        }
        // Rising to the patient's left, the peak is on the right of the chest and the trough
        // on the left.
        let (grid, phi) = map_of([1.0, 0.0, 0.0]);
        assert!(grid[argmax(&phi)].arc_mm < -50.0);
        let neg: Vec<f64> = phi.iter().map(|v| -v).collect();
        assert!(grid[argmax(&neg)].arc_mm > 50.0);
    }

    #[test]
    fn the_chest_passes_through_v1_v2_and_v6() {
        let p = placement();
        let chest = Chest::fit(&p).expect("chest");
        let (arc6, h6) = chest.project(p[V6]);
        assert!(h6.abs() < 1e-9);
        let grid = chest.grid(10.0, 200.0);
        let max_arc = grid.iter().map(|q| q.arc_mm).fold(f64::MIN, f64::max);
        assert!(
            (arc6 - max_arc).abs() < 10.0,
            "V6 at {arc6}, map to {max_arc}"
        );
        let (arc1, _) = chest.project(p[V1]);
        let (arc2, _) = chest.project(p[V1 + 1]);
        assert!((arc1 + arc2).abs() < 1e-6 && arc1 < 0.0, "{arc1} {arc2}");
        // A regular grid: 21 rows over 200 mm, equal arc steps.
        let rows: std::collections::BTreeSet<i64> =
            grid.iter().map(|q| q.height_mm.round() as i64).collect();
        assert_eq!(rows.len(), 21);
        let mut arcs: Vec<f64> = grid
            .iter()
            .filter(|q| q.height_mm == 0.0)
            .map(|q| q.arc_mm)
            .collect();
        arcs.sort_by(f64::total_cmp);
        for w in arcs.windows(2) {
            assert!((w[1] - w[0] - 10.0).abs() < 0.1, "{w:?}");
        }
        // Electrodes that outline no chest are refused with the reason.
        let mut flat = p;
        flat[V6] = [10.0, 4.5, 4.5];
        assert!(Chest::fit(&flat).is_err_and(|e| e.contains("do not outline a chest")));
    }
}
