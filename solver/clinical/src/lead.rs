//! The twelve standard leads, plus the inverted aVR of the Cabrera display.
//!
//! Leads are an enum rather than strings so that contiguity (which leads neighbour which) is
//! decided by the type, and so a misspelt lead name fails at parse time instead of silently
//! dropping out of the diagnosis.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

/// One ECG lead. The declaration order is the conventional print order, which is also the
/// order of every map keyed by lead in a [`crate::Report`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum Lead {
    /// Limb lead I (LA - RA).
    I,
    /// Limb lead II (LL - RA).
    II,
    /// Limb lead III (LL - LA).
    III,
    /// Augmented lead aVR.
    #[serde(rename = "aVR")]
    AVR,
    /// Augmented lead aVL.
    #[serde(rename = "aVL")]
    AVL,
    /// Augmented lead aVF.
    #[serde(rename = "aVF")]
    AVF,
    /// Precordial V1.
    V1,
    /// Precordial V2.
    V2,
    /// Precordial V3.
    V3,
    /// Precordial V4.
    V4,
    /// Precordial V5.
    V5,
    /// Precordial V6.
    V6,
    /// -aVR, the sign-inverted aVR that the Cabrera order places between I and II. It is never
    /// a recorded column: the diagnosis derives it from aVR (its ST amplitude is minus aVR's).
    #[serde(rename = "-aVR")]
    MinusAVR,
}

impl Lead {
    /// The twelve recorded leads in print order (without the derived -aVR).
    pub const STANDARD: [Lead; 12] = [
        Lead::I,
        Lead::II,
        Lead::III,
        Lead::AVR,
        Lead::AVL,
        Lead::AVF,
        Lead::V1,
        Lead::V2,
        Lead::V3,
        Lead::V4,
        Lead::V5,
        Lead::V6,
    ];

    /// Precordial leads in anatomical order; neighbours in this list are contiguous.
    pub const PRECORDIAL: [Lead; 6] = [Lead::V1, Lead::V2, Lead::V3, Lead::V4, Lead::V5, Lead::V6];

    /// Limb leads in the Cabrera order (aVL, I, -aVR, II, aVF, III); neighbours are contiguous.
    pub const CABRERA: [Lead; 6] = [
        Lead::AVL,
        Lead::I,
        Lead::MinusAVR,
        Lead::II,
        Lead::AVF,
        Lead::III,
    ];

    /// The name used in CSV headers and JSON keys.
    pub fn name(self) -> &'static str {
        match self {
            Lead::I => "I",
            Lead::II => "II",
            Lead::III => "III",
            Lead::AVR => "aVR",
            Lead::AVL => "aVL",
            Lead::AVF => "aVF",
            Lead::V1 => "V1",
            Lead::V2 => "V2",
            Lead::V3 => "V3",
            Lead::V4 => "V4",
            Lead::V5 => "V5",
            Lead::V6 => "V6",
            Lead::MinusAVR => "-aVR",
        }
    }

    /// Its column in a recorded twelve-lead trace ([`Lead::STANDARD`]); `None` for -aVR,
    /// which no recording carries.
    pub fn index(self) -> Option<usize> {
        Lead::STANDARD.iter().position(|&l| l == self)
    }

    /// True for V2 and V3, the leads whose ST cut-points depend on sex and age.
    pub fn is_v2_v3(self) -> bool {
        matches!(self, Lead::V2 | Lead::V3)
    }
}

impl fmt::Display for Lead {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A lead name that is not one of the twelve standard names or "-aVR".
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown lead name {0:?}")]
pub struct UnknownLead(pub String);

impl FromStr for Lead {
    type Err = UnknownLead;

    /// Exact, case-sensitive names ("aVR", not "AVR"), because the CSV header format is fixed
    /// and a lenient match could map an unrelated column onto a lead.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Lead::STANDARD
            .iter()
            .chain(std::iter::once(&Lead::MinusAVR))
            .copied()
            .find(|l| l.name() == s)
            .ok_or_else(|| UnknownLead(s.to_owned()))
    }
}
