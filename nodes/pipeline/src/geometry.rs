//! Where the electrodes sit relative to the ischemic or infarcted zone, the anatomical
//! factors of the paper's regressions (Statistical analysis): the distance from each exploring
//! electrode to the zone's centre in "cardiac lengths" (mm over the cube root of the
//! myocardial volume in mm^3), and the angle between the lead axis and the zone's normal; and,
//! for every run, each electrode's distance to the heart's centre (how far the heart sits
//! from it: what an anatomy-aware threshold can know without knowing where the infarct is).

use cardiotwin_msgs::ElectrodeSets;
use cardiotwin_solver::mesh::{VoxelMesh, Zone};
use serde::{Deserialize, Serialize};

/// The heart of a run and its zone, if the scenario has one.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HeartGeometry {
    /// Mean centre of every cell, mm, heart frame: where the lead axes meet (the paper's
    /// Wilson terminal "near the centre of the heart").
    pub heart_centre_mm: [f64; 3],
    /// Cube root of the myocardial volume, mm: one "cardiac length".
    pub cardiac_length_mm: f64,
    pub zone: Option<ZoneGeometry>,
}

/// The ischemic or infarcted zone: its centre and outward direction.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ZoneGeometry {
    /// Mean centre of the zone's cells (border zone and core), mm, heart frame.
    pub centre_mm: [f64; 3],
    /// Unit vector from the heart's centre through the zone's: the outward normal of a closed
    /// ventricular shell at the zone's centre (the paper took the surface normal there).
    pub normal: [f64; 3],
}

/// One exploring electrode relative to the heart and its zone.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LeadGeometry {
    /// Electrode to the heart's centre, in cardiac lengths.
    pub centre_relative_distance: f64,
    pub zone: Option<LeadZoneGeometry>,
}

/// One exploring electrode relative to the zone.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LeadZoneGeometry {
    pub distance_mm: f64,
    /// `distance_mm` in cardiac lengths.
    pub relative_distance: f64,
    /// Angle between the lead axis (electrode to heart centre, a line) and the zone normal,
    /// 0 to 90 degrees: 0 when the electrode looks straight at the zone (or straight away).
    pub angle_deg: f64,
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn norm(a: [f64; 3]) -> f64 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}

fn mean_centre(mesh: &VoxelMesh, keep: impl Fn(usize) -> bool) -> Option<[f64; 3]> {
    let mut sum = [0.0; 3];
    let mut n = 0usize;
    for c in (0..mesh.len()).filter(|&c| keep(c)) {
        let p = mesh.centre_mm(c);
        for a in 0..3 {
            sum[a] += p[a];
        }
        n += 1;
    }
    (n > 0).then(|| sum.map(|s| s / n as f64))
}

impl HeartGeometry {
    /// The heart of `mesh` (`None` for an empty mesh or volume). A zone whose centre is the
    /// heart's has no direction and counts as none.
    pub fn of(mesh: &VoxelMesh, myocardial_volume_ml: f64) -> Option<Self> {
        let heart_centre_mm = mean_centre(mesh, |_| true)?;
        let cardiac_length_mm = (myocardial_volume_ml * 1000.0).cbrt();
        if cardiac_length_mm.is_nan() || cardiac_length_mm <= 0.0 {
            return None;
        }
        let zone = mean_centre(mesh, |c| mesh.zone[c] != Zone::Healthy).and_then(|centre_mm| {
            let out = sub(centre_mm, heart_centre_mm);
            let len = norm(out);
            (len > 1e-9).then(|| ZoneGeometry {
                centre_mm,
                normal: out.map(|v| v / len),
            })
        });
        Some(Self {
            heart_centre_mm,
            cardiac_length_mm,
            zone,
        })
    }

    /// An electrode at `position_mm` (heart frame).
    pub fn lead(&self, position_mm: [f64; 3]) -> LeadGeometry {
        let axis = sub(position_mm, self.heart_centre_mm);
        let len = norm(axis);
        let zone = self.zone.map(|z| {
            let distance_mm = norm(sub(position_mm, z.centre_mm));
            let cos = if len > 0.0 {
                ((axis[0] * z.normal[0] + axis[1] * z.normal[1] + axis[2] * z.normal[2]) / len)
                    .abs()
                    .min(1.0)
            } else {
                1.0
            };
            LeadZoneGeometry {
                distance_mm,
                relative_distance: distance_mm / self.cardiac_length_mm,
                angle_deg: cos.acos().to_degrees(),
            }
        });
        LeadGeometry {
            centre_relative_distance: len / self.cardiac_length_mm,
            zone,
        }
    }

    /// The precordial leads V1-V6 of set `set_id`: lead name and geometry of its exploring
    /// electrode.
    pub fn precordial(&self, sets: &ElectrodeSets, set_id: u32) -> Vec<(String, LeadGeometry)> {
        let Some(set) = sets.sets.iter().find(|s| s.id == set_id) else {
            return Vec::new();
        };
        sets.electrode_names
            .iter()
            .enumerate()
            .filter(|(_, n)| matches!(n.as_str(), "V1" | "V2" | "V3" | "V4" | "V5" | "V6"))
            .filter_map(|(i, n)| {
                let p = set.positions_mm.get(3 * i..3 * i + 3)?;
                Some((n.clone(), self.lead([p[0], p[1], p[2]])))
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn heart() -> HeartGeometry {
        HeartGeometry {
            heart_centre_mm: [0.0; 3],
            cardiac_length_mm: 50.0,
            zone: Some(ZoneGeometry {
                centre_mm: [0.0, -30.0, 0.0],
                normal: [0.0, -1.0, 0.0],
            }),
        }
    }

    fn zone_of(p: [f64; 3]) -> LeadZoneGeometry {
        heart().lead(p).zone.expect("zone")
    }

    #[test]
    fn an_electrode_over_the_zone_looks_straight_at_it() {
        let g = heart().lead([0.0, -130.0, 0.0]);
        assert!((g.centre_relative_distance - 2.6).abs() < 1e-9);
        let z = g.zone.expect("zone");
        assert!((z.distance_mm - 100.0).abs() < 1e-9);
        assert!((z.relative_distance - 2.0).abs() < 1e-9);
        assert!(z.angle_deg.abs() < 1e-6);
        // Straight behind the heart the axis is the same line.
        assert!(zone_of([0.0, 80.0, 0.0]).angle_deg.abs() < 1e-6);
    }

    #[test]
    fn a_lateral_electrode_is_at_ninety_and_forty_five_degrees() {
        assert!((zone_of([100.0, 0.0, 0.0]).angle_deg - 90.0).abs() < 1e-6);
        assert!((zone_of([100.0, -100.0, 0.0]).angle_deg - 45.0).abs() < 1e-6);
    }

    #[test]
    fn a_healthy_heart_has_no_zone() {
        let mesh = VoxelMesh::cuboid(1.0, [4, 4, 4]).expect("mesh");
        let h = HeartGeometry::of(&mesh, 0.064).expect("heart");
        assert!(h.zone.is_none());
        assert!((h.cardiac_length_mm - 4.0).abs() < 1e-9);
        let mut mesh = mesh;
        for c in 0..mesh.len() {
            if mesh.ijk[c][1] == 0 {
                mesh.zone[c] = Zone::InfarctCore;
            }
        }
        let z = HeartGeometry::of(&mesh, 0.064)
            .and_then(|h| h.zone)
            .expect("zone");
        assert!((z.normal[1] + 1.0).abs() < 1e-9, "{z:?}");
    }
}
