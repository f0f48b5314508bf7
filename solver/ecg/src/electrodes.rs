//! The ten electrodes of the standard twelve-lead ECG and a set of their positions.
//!
//! Positions are in mm in the frame of the heart mesh (docs/science.md section 2: x toward the
//! patient's left, y posterior, z superior). The order RA, LA, LL, RL, V1..V6 is fixed: it is
//! the row order inside a [`crate::LeadFieldMatrix`] set and the order of the potentials that
//! [`crate::TwelveLead::from_electrodes`] takes.

use std::fmt;

use serde::{Deserialize, Serialize};

/// Electrodes in one set; RL (the ground) is carried so a set is complete, but it is in no lead.
pub const ELECTRODES_PER_SET: usize = 10;

/// One of the ten electrodes, in the crate's fixed order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Electrode {
    RA,
    LA,
    LL,
    RL,
    V1,
    V2,
    V3,
    V4,
    V5,
    V6,
}

impl Electrode {
    /// All ten, in row order.
    pub const ALL: [Electrode; ELECTRODES_PER_SET] = [
        Electrode::RA,
        Electrode::LA,
        Electrode::LL,
        Electrode::RL,
        Electrode::V1,
        Electrode::V2,
        Electrode::V3,
        Electrode::V4,
        Electrode::V5,
        Electrode::V6,
    ];
    /// The six chest electrodes, V1 to V6.
    pub const PRECORDIAL: [Electrode; 6] = [
        Electrode::V1,
        Electrode::V2,
        Electrode::V3,
        Electrode::V4,
        Electrode::V5,
        Electrode::V6,
    ];

    /// Position of this electrode in [`Electrode::ALL`] and in a set's rows.
    pub fn index(self) -> usize {
        self as usize
    }

    pub fn name(self) -> &'static str {
        match self {
            Electrode::RA => "RA",
            Electrode::LA => "LA",
            Electrode::LL => "LL",
            Electrode::RL => "RL",
            Electrode::V1 => "V1",
            Electrode::V2 => "V2",
            Electrode::V3 => "V3",
            Electrode::V4 => "V4",
            Electrode::V5 => "V5",
            Electrode::V6 => "V6",
        }
    }
}

impl fmt::Display for Electrode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The positions of the ten electrodes of one placement (one of the study's 43), in mm in the
/// mesh frame, indexed by [`Electrode::index`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ElectrodeSet {
    pub positions_mm: [[f64; 3]; ELECTRODES_PER_SET],
}

impl ElectrodeSet {
    pub fn new(positions_mm: [[f64; 3]; ELECTRODES_PER_SET]) -> Self {
        Self { positions_mm }
    }

    pub fn position_mm(&self, electrode: Electrode) -> [f64; 3] {
        self.positions_mm[electrode.index()]
    }

    /// The same set moved rigidly by `offset_mm` (the study's translations of the heart are
    /// applied to the electrodes with the opposite sign).
    pub fn translated(&self, offset_mm: [f64; 3]) -> Self {
        let mut out = *self;
        for p in &mut out.positions_mm {
            for (x, o) in p.iter_mut().zip(offset_mm) {
                *x += o;
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn electrode_order_is_ra_la_ll_rl_v1_to_v6() {
        let names: Vec<_> = Electrode::ALL.iter().map(|e| e.name()).collect();
        assert_eq!(
            names,
            ["RA", "LA", "LL", "RL", "V1", "V2", "V3", "V4", "V5", "V6"]
        );
        for (i, e) in Electrode::ALL.iter().enumerate() {
            assert_eq!(e.index(), i);
        }
        let set = ElectrodeSet::new([[1.0, 2.0, 3.0]; ELECTRODES_PER_SET]);
        assert_eq!(
            set.translated([1.0, 0.0, -3.0]).position_mm(Electrode::V6),
            [2.0, 2.0, 0.0]
        );
    }
}
