//! Anteroseptal and inferolateral infarct / ischemic zones as ellipses in coordinate space
//! (paper Methods): centred at fixed (ab, rt), fully transmural, radii scaled together by
//! bisection until the requested fraction of the myocardium is affected (core + border zone;
//! for acute ischemia the two together are the ischemic zone).

use crate::fields::rt_distance;
use crate::math::{self, Vec3};
use crate::{AnatomyError, Heart};
use cardiotwin_solver::{TissueStage, Zone};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum InfarctLocation {
    /// Left anterior descending territory: mid-apical anterior wall and anterior septum.
    Anteroseptal,
    /// Left circumflex territory: mid inferolateral wall.
    Inferolateral,
}

impl InfarctLocation {
    /// Centre (ab, rt). The paper gives no numbers; these put the centre on the anterior LV
    /// wall just lateral of the anterior junction (rt 2/3), so the zone takes the anterior wall
    /// and the anterior septum, at 35% of the apex-base distance (LAD), and half-way between
    /// the posterior junction and the lateral wall at mid-ventricle (LCx).
    pub fn centre(self) -> (f64, f64) {
        match self {
            Self::Anteroseptal => (0.35, 0.64),
            Self::Inferolateral => (0.45, 0.17),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InfarctRequest {
    pub location: InfarctLocation,
    /// The occlusion's stage: acute ischemia (hours: the whole zone ischemic, conductivity
    /// unchanged, paper Methods) or infarct (weeks: core and border zone, conductivity halved
    /// in both). A zone has no healthy stage.
    pub stage: TissueStage,
    /// Fraction of the myocardium affected (core + border zone); the paper's ischemia affects
    /// 16% ([`InfarctRequest::PAPER_FRACTION`]).
    pub fraction: f64,
    /// Share of the affected volume that is core (the innermost cells in coordinate space);
    /// the paper gives none, 0.7 by default.
    pub core_share: f64,
    /// Ellipse semi-axes at scale 1 in (ab, rt) units; only their ratio matters.
    pub shape_ab: f64,
    pub shape_rt: f64,
    /// Purkinje-like schedule ([`crate::EndocardialActivation::Purkinje`]) in a healing infarct:
    /// its speed through core and border zone over the healthy speed; 0 leaves the zone's
    /// cells out of the schedule (they activate by conduction from the tissue around them).
    /// Ignored in acute ischemia: the paper keeps that tissue's conductivity, and its cables
    /// conduct about as healthy ones do (0.595 against 0.542 m/s at 0.5 mm).
    pub purkinje_speed_fraction: f64,
}

impl InfarctRequest {
    /// The paper's zone: 16% of the myocardium (Discussion: "transmural ischemia affecting 16%
    /// of the myocardium").
    pub const PAPER_FRACTION: f64 = 0.16;

    /// The paper's fast endocardial layer is x4 the conductivity of the tissue it lies in, and
    /// in a healing infarct that tissue conducts at 0.43 of the healthy speed: ToR-ORd cables
    /// at the paper's 0.5 mm, with its conductivities and its infarct remodelling (half the
    /// conductivity, INa x0.4), conduct at 0.233 against 0.542 m/s along the fibres (the solver's
    /// calibration log; both border zone and core). A layer of that tissue conducts at the same
    /// fraction of the healthy layer's speed, so the schedule standing in for it does too.
    /// Measured at 1 mm on the quick study's first matched pair (female / male, V3, baseline
    /// placement): infarct QRS 95 / 104 ms at this fraction, 128 / 137 ms with the zone left
    /// out of the schedule, 73 / 80 ms (no prolongation) at the healthy speed; the paper's
    /// 93.8 / 103.2 ms.
    pub const INFARCT_PURKINJE_SPEED_FRACTION: f64 = 0.43;

    pub fn new(location: InfarctLocation, stage: TissueStage, fraction: f64) -> Self {
        Self {
            location,
            stage,
            fraction,
            core_share: 0.7,
            shape_ab: 1.0,
            shape_rt: 0.45,
            purkinje_speed_fraction: Self::INFARCT_PURKINJE_SPEED_FRACTION,
        }
    }
}

/// A placed zone.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InfarctZone {
    pub request: InfarctRequest,
    /// Final semi-axes in (ab, rt).
    pub radius_ab: f64,
    pub radius_rt: f64,
    pub core_cells: Vec<u32>,
    pub border_cells: Vec<u32>,
    /// (core + border) / all cells.
    pub affected_fraction: f64,
    /// Centroid of the affected cells, mm.
    pub centre_mm: Vec3,
    /// Unit normal of the zone's surface: from the centroid of its endocardial cells (tm >= 0.7)
    /// to that of its epicardial cells (tm < 0.3), i.e. the mean outward wall direction over
    /// the zone (approximates the surface normal at the infarct centre the paper took from
    /// ParaView).
    pub normal: Vec3,
}

/// Cells an LV (LAD or LCx) infarct may reach: the LV free wall and the whole septum, never
/// the RV free wall (whose rotational coordinate stops at the anterior junction's 2/3).
fn eligible(heart: &Heart, c: usize) -> bool {
    heart.uvc.region(c) != crate::Region::RvFreeWall
}

/// Places the zone, sets `mesh.zone` (others reset to healthy) and, for [`TissueStage::Infarct`],
/// conductivity 0.5 (absolute: infarcted endocardium loses the fast layer) in core and border
/// zone; conductivity elsewhere is restored from the heart's tissue rules, and the
/// Purkinje-like schedule is made anew through the zone
/// ([`InfarctRequest::purkinje_speed_fraction`]).
pub fn apply(heart: &mut Heart, req: &InfarctRequest) -> Result<InfarctZone, AnatomyError> {
    AnatomyError::check_range(
        "purkinje_speed_fraction",
        req.purkinje_speed_fraction,
        0.0,
        1.0,
        "the infarct's Purkinje speed over the healthy one, 0 (none) to 1",
    )?;
    if req.stage == TissueStage::Healthy {
        return Err(AnatomyError::Parameter {
            name: "stage",
            value: f64::NAN,
            reason: "a zone is acutely ischemic or infarcted, not healthy",
        });
    }
    let zone = locate(heart, req)?;
    let layer = crate::fields::apply_tissue_rules(&mut heart.mesh, &heart.uvc, &heart.tissue_rules);
    heart.mesh.zone.iter_mut().for_each(|z| *z = Zone::Healthy);
    for &c in &zone.core_cells {
        heart.mesh.zone[c as usize] = Zone::InfarctCore;
    }
    for &c in &zone.border_cells {
        heart.mesh.zone[c as usize] = Zone::BorderZone;
    }
    if req.stage == TissueStage::Infarct {
        for &c in zone.core_cells.iter().chain(&zone.border_cells) {
            heart.mesh.conductivity_multiplier[c as usize] = 0.5;
        }
    }
    reschedule(heart, req, &layer);
    Ok(zone)
}

/// The Purkinje-like schedule over the endocardial `layer` through the zone as `req` says
/// (healthy where it is not an infarct), so that a heart given another zone gets its own
/// schedule back.
fn reschedule(heart: &mut Heart, req: &InfarctRequest, layer: &[bool]) {
    let infarct = req.stage == TissueStage::Infarct;
    let fraction = req.purkinje_speed_fraction;
    let in_zone = |c: usize| heart.mesh.zone[c] != Zone::Healthy;
    let speed: Option<Vec<f64>> = (infarct && fraction > 0.0).then(|| {
        (0..heart.mesh.len())
            .map(|c| if in_zone(c) { fraction } else { 1.0 })
            .collect()
    });
    let mut schedule = crate::fields::purkinje_schedule(
        &heart.mesh,
        &heart.uvc,
        &heart.activation_sites,
        heart.tissue_rules.activation,
        layer,
        speed.as_deref(),
    );
    if let Some(s) = schedule.as_mut().filter(|_| infarct && fraction == 0.0) {
        let (cells, times): (Vec<u32>, Vec<f32>) = s
            .cells
            .iter()
            .zip(&s.times_ms)
            .filter(|(c, _)| !in_zone(**c as usize))
            .unzip();
        (s.cells, s.times_ms) = (cells, times);
    }
    heart.stimulus_schedule = schedule;
}

/// Finds the zone without changing the heart.
pub fn locate(heart: &Heart, req: &InfarctRequest) -> Result<InfarctZone, AnatomyError> {
    AnatomyError::check_range(
        "fraction",
        req.fraction,
        1e-4,
        0.9,
        "0.0001..0.9 of the myocardium",
    )?;
    AnatomyError::check_range("core_share", req.core_share, 0.0, 1.0, "0..1")?;
    AnatomyError::check_range("shape_ab", req.shape_ab, 1e-3, 10.0, "0.001..10")?;
    AnatomyError::check_range("shape_rt", req.shape_rt, 1e-3, 10.0, "0.001..10")?;
    let n = heart.mesh.len();
    let (ab0, rt0) = req.location.centre();
    // Normalised ellipse distance at scale 1; the zone at scale s is q <= s.
    let q: Vec<f64> = (0..n)
        .map(|c| {
            if !eligible(heart, c) {
                return f64::INFINITY;
            }
            let da = (f64::from(heart.uvc.ab[c]) - ab0) / req.shape_ab;
            let dr = rt_distance(f64::from(heart.uvc.rt[c]), rt0) / req.shape_rt;
            (da * da + dr * dr).sqrt()
        })
        .collect();
    let target = (req.fraction * n as f64).round() as usize;
    let available = q.iter().filter(|v| v.is_finite()).count();
    if target > available || target == 0 {
        return Err(AnatomyError::InfarctTooLarge {
            requested: req.fraction,
            available: available as f64 / n as f64,
        });
    }
    let count = |s: f64| q.iter().filter(|&&v| v <= s).count();
    let (mut lo, mut hi) = (0.0, 1.0);
    while count(hi) < target {
        hi *= 2.0;
    }
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if count(mid) < target {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let s = hi;
    let mut affected: Vec<u32> = (0..n).filter(|&c| q[c] <= s).map(|c| c as u32).collect();
    affected.sort_by(|&a, &b| q[a as usize].total_cmp(&q[b as usize]));
    let n_core = (req.core_share * affected.len() as f64).round() as usize;
    let border_cells = affected.split_off(n_core.min(affected.len()));
    let core_cells = affected;
    let mut sum = [0.0; 3];
    let mut endo = ([0.0; 3], 0.0);
    let mut epi = ([0.0; 3], 0.0);
    for &c in core_cells.iter().chain(&border_cells) {
        let p = heart.mesh.centre_mm(c as usize);
        sum = math::add(sum, p);
        let tm = heart.uvc.tm[c as usize];
        if tm >= 0.7 {
            endo = (math::add(endo.0, p), endo.1 + 1.0);
        } else if tm < 0.3 {
            epi = (math::add(epi.0, p), epi.1 + 1.0);
        }
    }
    let total = (core_cells.len() + border_cells.len()) as f64;
    let centre_mm = math::scale(sum, 1.0 / total);
    let normal = if endo.1 > 0.0 && epi.1 > 0.0 {
        math::normalise(math::sub(
            math::scale(epi.0, 1.0 / epi.1),
            math::scale(endo.0, 1.0 / endo.1),
        ))
    } else {
        None
    }
    .or_else(|| math::normalise(math::sub(centre_mm, heart.centre_mm)))
    .ok_or(AnatomyError::Degenerate("infarct normal"))?;
    Ok(InfarctZone {
        request: req.clone(),
        radius_ab: s * req.shape_ab,
        radius_rt: s * req.shape_rt,
        affected_fraction: total / n as f64,
        core_cells,
        border_cells,
        centre_mm,
        normal,
    })
}
