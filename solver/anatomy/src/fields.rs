//! Per-cell tissue properties derived from the coordinates, identical for every anatomy: cell
//! type by transmural depth, the fast endocardial layer, the apicobasal IKs gradient,
//! rule-based fibres and the early activation sites.

use crate::math::{self, Vec3};
use crate::{AnatomyError, Uvc};
use cardiotwin_solver::{CellType, VoxelMesh};
use serde::{Deserialize, Serialize};

/// How IKs is scaled along the apicobasal coordinate. The paper's text (Methods) gives the
/// factor `2^(2 ab - 1)` and, in the same sentence, "0.2x at the base to 5x at the apex"; the
/// two disagree in range (the formula spans 0.5..2 for ab in [0, 1]) and, in Cobiveco's
/// convention (ab 0 apex, 1 base), in direction (the formula is largest at the base).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum IksGradient {
    /// Default: `2^(1 - 2 ab)`, i.e. the paper's formula with its apicobasal coordinate running
    /// from the base (0) to the apex (1), as MonoAlg3D's input does: 2x at the apex, 0.5x at
    /// the base. This keeps the formula's span and the direction the text and its source
    /// (Szentandrassy et al. 2005: more IKs, shorter APD at the apex) agree on. The formula is
    /// kept over "0.2..5" because a 25-fold span of GKs cannot give the quoted 10 ms APD
    /// difference in ToR-ORd, whose APD is insensitive to IKs; a 4-fold span can.
    ApexHigh,
    /// The formula literally in Cobiveco ab: `2^(2 ab - 1)` (0.5x apex, 2x base).
    Literal,
    /// The text's log-linear 5x at the apex to 0.2x at the base: `5^(1 - 2 ab)`.
    TextRange,
    /// No gradient.
    Uniform,
}

impl IksGradient {
    pub fn factor(self, ab: f64) -> f64 {
        match self {
            Self::ApexHigh => 2f64.powf(1.0 - 2.0 * ab),
            Self::Literal => 2f64.powf(2.0 * ab - 1.0),
            Self::TextRange => 5f64.powf(1.0 - 2.0 * ab),
            Self::Uniform => 1.0,
        }
    }
}

/// Thresholds on the transmural coordinate (1 endocardium, 0 epicardium).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TissueRules {
    /// Cells with `tm >= endo_min_tm` are endocardial. The paper does not state its split; the
    /// default 0.7 / 0.3 (30% endo, 40% mid, 30% epi) is the common choice with ToR-ORd.
    pub endo_min_tm: f64,
    /// Cells with `tm < epi_max_tm` are epicardial.
    pub epi_max_tm: f64,
    /// Innermost fraction of transmurality in the fast endocardial layer (paper: 18%).
    pub fast_layer_fraction: f64,
    /// Conductivity multiplier of that layer (paper: 4); used by
    /// [`EndocardialActivation::FastLayer`] only.
    pub fast_layer_scale: f64,
    pub iks: IksGradient,
    /// How the endocardium spreads the root sites' activation.
    #[serde(default)]
    pub activation: EndocardialActivation,
}

impl Default for TissueRules {
    fn default() -> Self {
        Self {
            endo_min_tm: 0.7,
            epi_max_tm: 0.3,
            fast_layer_fraction: 0.18,
            fast_layer_scale: 4.0,
            iks: IksGradient::ApexHigh,
            activation: EndocardialActivation::default(),
        }
    }
}

/// How the activation of the root sites spreads over the endocardium, the Purkinje system's
/// job. The paper's fast layer (the innermost 18% of the wall at x4) is thinner than a voxel
/// below about 1 mm: at 2 mm it falls into hundreds of unconnected cells and the ventricles
/// fill from a few sites through ordinary myocardium, which is slow, and slower in the heart
/// whose sites happen not to connect (the female demo heart's QRS was the longer for it).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "method", rename_all = "snake_case")]
pub enum EndocardialActivation {
    /// The paper's: the root sites fire at their times and a fast endocardial layer spreads
    /// it: conductivity x `fast_layer_scale` in the innermost `fast_layer_fraction` of the wall
    /// and, so that the layer exists at every spacing, in every voxel on the endocardial
    /// surface.
    FastLayer,
    /// A Purkinje-like schedule (the approach of Gillette et al. 2021, Med Image Anal 71:102080,
    /// and Camps et al. 2024, Med Image Anal 94:103108): every cell of the endocardial layer up
    /// to `max_ab` is stimulated at its root site's time plus its geodesic distance from that
    /// site (shortest path through the ventricle's own myocardium, which for a cavity runs
    /// along its endocardium) over `speed_m_per_s`. No fast layer: the schedule carries the
    /// fast conduction, so it does not depend on the mesh.
    Purkinje { speed_m_per_s: f64, max_ab: f64 },
}

impl EndocardialActivation {
    /// Endocardial conduction speed of the default schedule, m/s: what the paper's fast layer
    /// gives (x4 conductivity, so twice its tissue's 0.52 m/s across the fibres), and, as the
    /// paper tuned its layer, the speed that gives clinical QRS durations. Measured on the
    /// 2 mm demo hearts (median QRS over the twelve leads, female / male; schedule to 0.9 of
    /// the apex-base coordinate, every stimulated cell at 120 uA/uF): 2.0 m/s (the top of the
    /// 1.5-2 m/s that Purkinje-based models use) 50 / 52 ms, 1.4 m/s 62 / 66 ms, 1.2 m/s
    /// 70 / 73 ms, 1.0 m/s 80 / 84 ms; at 1.5 mm over the whole endocardium, 1.0 m/s gives
    /// 75 / 80.5 ms, against the paper's 71.6 / 79.7 ms.
    pub const PURKINJE_SPEED_M_PER_S: f64 = 1.0;
    /// Up to where the schedule reaches: the whole endocardium, as the paper's fast layer
    /// (which has no basal cut). Camps et al. 2024, whose data DTI004 is, stop at 0.9 (the
    /// basal tenth has few Purkinje terminals, Durrer et al. 1970), but on DTI004 with its own
    /// electrodes (`cardiotwin bench subject`, 1.5 mm) 0.9 leaves the base to the myocardium,
    /// whose late superior forces turn I, II and V5 net negative: 4 of 8 leads match the
    /// clinical ECG (mean r 0.37), against 7 of 8 (mean r 0.43) reaching the base.
    pub const PURKINJE_MAX_AB: f64 = 1.0;

    /// The name results carry.
    pub fn name(&self) -> &'static str {
        match self {
            Self::FastLayer => "fast_layer",
            Self::Purkinje { .. } => "purkinje",
        }
    }
}

impl Default for EndocardialActivation {
    fn default() -> Self {
        Self::Purkinje {
            speed_m_per_s: Self::PURKINJE_SPEED_M_PER_S,
            max_ab: Self::PURKINJE_MAX_AB,
        }
    }
}

/// The endocardial layer: the innermost `fast_layer_fraction` of the wall, and every cell on
/// the tissue's boundary in the inner half of the wall (the endocardial surface voxels), so
/// that the layer is at least one voxel thick at any spacing.
pub fn endocardial_layer(mesh: &VoxelMesh, uvc: &Uvc, rules: &TissueRules) -> Vec<bool> {
    let fast_min_tm = 1.0 - rules.fast_layer_fraction;
    (0..mesh.len())
        .map(|c| {
            let tm = f64::from(uvc.tm[c]);
            tm >= fast_min_tm
                || (tm >= 0.5 && mesh.neighbours[c].contains(&cardiotwin_solver::NO_NEIGHBOUR))
        })
        .collect()
}

/// Sets `cell_type`, `conductivity_multiplier` (fast layer) and `iks_scale` from the coordinates,
/// and returns the endocardial layer it found (the Purkinje-like schedule runs over it).
/// Zones and their conductivity are left to [`crate::infarct`].
pub fn apply_tissue_rules(mesh: &mut VoxelMesh, uvc: &Uvc, rules: &TissueRules) -> Vec<bool> {
    let layer = endocardial_layer(mesh, uvc, rules);
    set_tissue(mesh, uvc, rules, &layer);
    layer
}

/// Everything the rules derive from the coordinates, the endocardial layer found once: cell
/// types and multipliers ([`apply_tissue_rules`]), the standard activation sites and, for
/// [`EndocardialActivation::Purkinje`], the schedule.
pub fn apply_rules_and_sites(
    mesh: &mut VoxelMesh,
    uvc: &Uvc,
    rules: &TissueRules,
) -> Result<(Vec<ActivationSite>, Option<StimulusSchedule>), AnatomyError> {
    let layer = apply_tissue_rules(mesh, uvc, rules);
    let sites = place_activation_sites(mesh, uvc, &standard_activation_sites(), &layer)?;
    let schedule = purkinje_schedule(mesh, uvc, &sites, rules.activation, &layer, None);
    Ok((sites, schedule))
}

fn set_tissue(mesh: &mut VoxelMesh, uvc: &Uvc, rules: &TissueRules, layer: &[bool]) {
    let fast = match rules.activation {
        EndocardialActivation::FastLayer => rules.fast_layer_scale as f32,
        EndocardialActivation::Purkinje { .. } => 1.0,
    };
    for (c, &in_layer) in layer.iter().enumerate() {
        let tm = f64::from(uvc.tm[c]);
        mesh.cell_type[c] = if tm >= rules.endo_min_tm {
            CellType::Endo
        } else if tm < rules.epi_max_tm {
            CellType::Epi
        } else {
            CellType::Mid
        };
        mesh.conductivity_multiplier[c] = if in_layer { fast } else { 1.0 };
        mesh.iks_scale[c] = rules.iks.factor(f64::from(uvc.ab[c])) as f32;
    }
}

/// Rule-based fibre frame at one cell (after Bayer et al. 2012 / Doste et al. 2019, the rule
/// family the paper cites): with `e_t` the unit transmural direction pointing away from the
/// cell's endocardium, `e_l` the long axis (apex to base) made orthogonal to it and
/// `e_c = e_l x e_t` the circumferential direction, the fibre is
/// `cos(a) e_c + sin(a) e_l` with helix angle `a = -60 deg + 120 deg * tm` (+60 at the
/// endocardium, tm = 1, to -60 at the epicardium, tm = 0); the sheet is `e_t` (transmural) and
/// the normal `fibre x sheet`. The three are unit and orthogonal by construction. Where `e_t`
/// is parallel to the long axis (the apex cap) any short-axis direction serves as `e_l`.
pub fn fibre_frame(outward: Vec3, long_axis: Vec3, tm: f64) -> Option<[[f32; 3]; 3]> {
    let e_t = math::normalise(outward)?;
    let e_l = math::normalise(math::reject(long_axis, e_t))
        .or_else(|| math::normalise(math::reject([1.0, 0.0, 0.0], e_t)))
        .or_else(|| math::normalise(math::reject([0.0, 1.0, 0.0], e_t)))?;
    let e_c = math::cross(e_l, e_t);
    let a = (-60.0 + 120.0 * tm.clamp(0.0, 1.0)).to_radians();
    let f = math::add(math::scale(e_c, a.cos()), math::scale(e_l, a.sin()));
    let n = math::cross(f, e_t);
    let to32 = |v: Vec3| [v[0] as f32, v[1] as f32, v[2] as f32];
    Some([to32(f), to32(e_t), to32(n)])
}

/// Makes a fibre / sheet pair read from data unit and orthogonal in f32 (Gram-Schmidt: the
/// sheet loses its fibre component) and sets the normal to `fibre x sheet`. `None` if either is
/// zero or they are parallel.
pub fn orthonormalise(fibre: Vec3, sheet: Vec3) -> Option<[[f32; 3]; 3]> {
    let f = math::normalise(fibre)?;
    let s = math::normalise(math::reject(sheet, f))?;
    let n = math::cross(f, s);
    let to32 = |v: Vec3| [v[0] as f32, v[1] as f32, v[2] as f32];
    Some([to32(f), to32(s), to32(n)])
}

/// An early activation site by coordinates, so that the same site exists in every anatomy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActivationSiteSpec {
    pub name: String,
    pub ab: f64,
    pub rt: f64,
    /// 0 LV, 1 RV.
    pub tv: f64,
    /// Endocardial cells within this distance of the site's centre cell are stimulated.
    pub radius_mm: f64,
    /// Stimulus time relative to the beat, ms.
    pub time_ms: f64,
}

/// The default sites. The paper (Methods, SM1) says its sites were placed on the endocardium
/// with Cobiveco coordinates but lists no values; these follow the earliest endocardial
/// breakthroughs of Durrer et al. 1970 (Circulation 41:899) that human ventricular models of the
/// paper's group use: LV mid-septum, LV high anterior paraseptal, LV low posterior paraseptal,
/// RV septum and RV free wall at the moderator band. All at t = 0 (the fast endocardial layer
/// spreads activation); the radii cover a few cells at 0.5-2 mm.
pub fn standard_activation_sites() -> Vec<ActivationSiteSpec> {
    let site = |name: &str, ab: f64, rt: f64, tv: f64| ActivationSiteSpec {
        name: name.to_owned(),
        ab,
        rt,
        tv,
        radius_mm: 3.0,
        time_ms: 0.0,
    };
    vec![
        site("lv_septal", 0.5, 0.83, 0.0),
        site("lv_anterior_paraseptal", 0.75, 0.62, 0.0),
        site("lv_posterior_paraseptal", 0.35, 0.05, 0.0),
        site("rv_septal", 0.5, 0.83, 1.0),
        site("rv_moderator_band", 0.4, 0.33, 1.0),
    ]
}

/// A placed activation site: the mesh cells to stimulate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActivationSite {
    pub spec: ActivationSiteSpec,
    /// Centre of the cell that best matches the coordinates, mm.
    pub centre_mm: Vec3,
    pub cells: Vec<u32>,
}

/// Distance on the rotational coordinate, which wraps at 1.
pub fn rt_distance(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(1.0);
    d.min(1.0 - d)
}

/// Fewest voxels across a root site's radius: a site of one or two voxels at a coarse spacing
/// does not capture tissue coupled as strongly as a calibrated coarse mesh is.
pub const SITE_MIN_RADIUS_VOXELS: f64 = 2.5;

/// For each spec: among the endocardial layer's cells of its ventricle (the innermost tenth of
/// the wall where there are any), the cell nearest in (ab, rt) is the centre; the site is
/// every cell of `layer` (see [`endocardial_layer`]) on that ventricle within `radius_mm` of it, or 2.5 voxels where that is
/// more (always at least the centre cell).
pub fn place_activation_sites(
    mesh: &VoxelMesh,
    uvc: &Uvc,
    specs: &[ActivationSiteSpec],
    layer: &[bool],
) -> Result<Vec<ActivationSite>, AnatomyError> {
    specs
        .iter()
        .map(|spec| {
            let lv = spec.tv < 0.5;
            let on_side = |c: usize| (uvc.tv[c] < 0.5) == lv;
            let innermost = (0..mesh.len()).any(|c| on_side(c) && uvc.tm[c] >= 0.9);
            let best = (0..mesh.len())
                .filter(|&c| {
                    on_side(c)
                        && if innermost {
                            uvc.tm[c] >= 0.9
                        } else {
                            layer[c]
                        }
                })
                .map(|c| {
                    let d_ab = f64::from(uvc.ab[c]) - spec.ab;
                    let d_rt = rt_distance(f64::from(uvc.rt[c]), spec.rt);
                    (c, d_ab * d_ab + d_rt * d_rt)
                })
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .ok_or_else(|| AnatomyError::ActivationSite(spec.name.clone()))?
                .0;
            let centre_mm = mesh.centre_mm(best);
            let radius = spec.radius_mm.max(SITE_MIN_RADIUS_VOXELS * mesh.spacing_mm);
            let r2 = radius * radius;
            let mut cells: Vec<u32> = (0..mesh.len())
                .filter(|&c| {
                    on_side(c) && layer[c] && {
                        let d = math::sub(mesh.centre_mm(c), centre_mm);
                        math::dot(d, d) <= r2
                    }
                })
                .map(|c| c as u32)
                .collect();
            if cells.is_empty() {
                cells.push(best as u32);
            }
            Ok(ActivationSite {
                spec: spec.clone(),
                centre_mm,
                cells,
            })
        })
        .collect()
}

/// Cells stimulated on a schedule, each at its own time: the Purkinje-like endocardial
/// activation of [`EndocardialActivation::Purkinje`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct StimulusSchedule {
    pub cells: Vec<u32>,
    /// Stimulus time of each cell relative to the beat, ms (rounded to
    /// [`SCHEDULE_RESOLUTION_MS`]).
    pub times_ms: Vec<f32>,
}

/// Schedule times are rounded to this, so cells share stimuli (a few hundred per beat, not
/// one per cell) at no cost in the activation sequence a 0.25 ms grid can resolve.
pub const SCHEDULE_RESOLUTION_MS: f64 = 0.25;

/// The Purkinje-like schedule: geodesic distance from each ventricle's root sites (Dijkstra
/// over the 26-neighbourhood of the ventricle's own cells, edge length the distance between
/// centres), time = the nearest root's time + distance / speed, for every endocardial-layer
/// cell with `ab <= max_ab`. `speed_scale`, one per cell, multiplies the speed where the
/// network runs through remodelled tissue (an edge takes the mean of its two cells'); `None`
/// is 1 everywhere. `None` for [`EndocardialActivation::FastLayer`].
pub(crate) fn purkinje_schedule(
    mesh: &VoxelMesh,
    uvc: &Uvc,
    sites: &[ActivationSite],
    activation: EndocardialActivation,
    layer: &[bool],
    speed_scale: Option<&[f64]>,
) -> Option<StimulusSchedule> {
    let EndocardialActivation::Purkinje {
        speed_m_per_s,
        max_ab,
    } = activation
    else {
        return None;
    };
    let n = mesh.len();
    let dims = mesh.dims.map(|d| d as usize);
    let flat = |p: [u32; 3]| p[0] as usize + dims[0] * (p[1] as usize + dims[1] * p[2] as usize);
    let mut index = vec![u32::MAX; dims.iter().product()];
    for (c, &p) in mesh.ijk.iter().enumerate() {
        index[flat(p)] = c as u32;
    }
    let lv = |c: usize| uvc.tv[c] < 0.5;
    // Times in ms; mm / (m/s) = ms.
    let mut time = vec![f64::INFINITY; n];
    let mut heap = std::collections::BinaryHeap::new();
    for site in sites {
        for &c in &site.cells {
            let c = c as usize;
            if site.spec.time_ms < time[c] {
                time[c] = site.spec.time_ms;
                heap.push(std::cmp::Reverse((OrdF64(site.spec.time_ms), c)));
            }
        }
    }
    let h = mesh.spacing_mm;
    let mut offsets = Vec::with_capacity(26);
    for dz in -1i64..=1 {
        for dy in -1i64..=1 {
            for dx in -1i64..=1 {
                if (dx, dy, dz) != (0, 0, 0) {
                    let len = h * ((dx * dx + dy * dy + dz * dz) as f64).sqrt();
                    offsets.push(([dx, dy, dz], len / speed_m_per_s));
                }
            }
        }
    }
    while let Some(std::cmp::Reverse((OrdF64(t), c))) = heap.pop() {
        if t > time[c] {
            continue;
        }
        let p = mesh.ijk[c];
        for &(d, cost) in &offsets {
            let q: [i64; 3] = std::array::from_fn(|a| i64::from(p[a]) + d[a]);
            if (0..3).any(|a| q[a] < 0 || q[a] >= dims[a] as i64) {
                continue;
            }
            let m = index[flat(q.map(|x| x as u32))];
            if m == u32::MAX || lv(m as usize) != lv(c) {
                continue;
            }
            let m = m as usize;
            let cost = match speed_scale {
                Some(k) => cost / (0.5 * (k[c] + k[m])),
                None => cost,
            };
            if t + cost < time[m] {
                time[m] = t + cost;
                heap.push(std::cmp::Reverse((OrdF64(t + cost), m)));
            }
        }
    }
    let mut schedule = StimulusSchedule::default();
    for c in 0..n {
        if layer[c] && f64::from(uvc.ab[c]) <= max_ab && time[c].is_finite() {
            schedule.cells.push(c as u32);
            let t = (time[c] / SCHEDULE_RESOLUTION_MS).round() * SCHEDULE_RESOLUTION_MS;
            schedule.times_ms.push(t as f32);
        }
    }
    Some(schedule)
}

/// A total order on the finite times Dijkstra compares.
#[derive(Debug, Clone, Copy, PartialEq)]
struct OrdF64(f64);

impl Eq for OrdF64 {}

impl PartialOrd for OrdF64 {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for OrdF64 {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        self.0.total_cmp(&other.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fibre_frame_is_orthonormal_with_published_helix() {
        let z = [0.0, 0.0, 1.0];
        let endo = fibre_frame([1.0, 0.0, 0.0], z, 1.0).expect("frame");
        let epi = fibre_frame([1.0, 0.0, 0.0], z, 0.0).expect("frame");
        // Helix angle = elevation of the fibre above the short-axis plane.
        let elev = |f: [f32; 3]| f64::from(f[2]).asin().to_degrees();
        assert!((elev(endo[0]) - 60.0).abs() < 1e-4);
        assert!((elev(epi[0]) + 60.0).abs() < 1e-4);
        for fr in [
            endo,
            epi,
            fibre_frame([0.3, 0.2, 0.9], z, 0.4).expect("frame"),
        ] {
            let d = |a: [f32; 3], b: [f32; 3]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f32>();
            for v in fr {
                assert!((d(v, v) - 1.0).abs() < 1e-6);
            }
            assert!(d(fr[0], fr[1]).abs() < 1e-6 && d(fr[1], fr[2]).abs() < 1e-6);
        }
        assert!(
            fibre_frame([0.0, 0.0, 1.0], z, 0.5).is_some(),
            "apex cap has a frame"
        );
    }

    #[test]
    fn iks_gradient_choices() {
        let g = IksGradient::ApexHigh;
        assert!((g.factor(0.0) - 2.0).abs() < 1e-12 && (g.factor(1.0) - 0.5).abs() < 1e-12);
        assert!((IksGradient::TextRange.factor(0.0) - 5.0).abs() < 1e-12);
        assert!((IksGradient::Literal.factor(1.0) - 2.0).abs() < 1e-12);
    }
}
