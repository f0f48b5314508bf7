//! Ischemia and infarct remodelling of the paper's supplement Table 2, as multipliers.

use super::CellCondition;

/// Parameter changes of one condition. Channel entries multiply maximal conductances;
/// `a_camk` multiplies the CaMKII autophosphorylation rate and `tau_relp` the time constant of
/// the phosphorylated release (slower calcium release).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Remodelling {
    /// Extracellular potassium (mM) of the ToR-ORd model (healthy 5.0).
    pub ko_mm: f64,
    /// Fraction of IKATP channels open (0 = off).
    pub ikatp_fraction: f64,
    pub ina: f64,
    pub ical: f64,
    pub ikr: f64,
    pub ito: f64,
    pub ik1: f64,
    pub icab: f64,
    pub a_camk: f64,
    pub tau_relp: f64,
}

impl Remodelling {
    pub const HEALTHY: Self = Self {
        ko_mm: 5.0,
        ikatp_fraction: 0.0,
        ina: 1.0,
        ical: 1.0,
        ikr: 1.0,
        ito: 1.0,
        ik1: 1.0,
        icab: 1.0,
        a_camk: 1.0,
        tau_relp: 1.0,
    };

    /// Supplement Table 2, column by column.
    pub fn of(condition: CellCondition) -> Self {
        match condition {
            CellCondition::Healthy => Self::HEALTHY,
            CellCondition::Ischemia => Self {
                ko_mm: 8.5,
                ikatp_fraction: 0.07,
                ina: 0.75,
                ical: 0.75,
                ..Self::HEALTHY
            },
            CellCondition::BorderZone => Self {
                ina: 0.4,
                ical: 0.64,
                ikr: 0.7,
                ito: 0.0,
                ik1: 0.6,
                icab: 1.33,
                a_camk: 1.5,
                tau_relp: 6.0,
                ..Self::HEALTHY
            },
            CellCondition::Infarct => Self {
                ina: 0.4,
                ical: 0.64,
                ikr: 0.375,
                ito: 0.0,
                ik1: 0.6,
                icab: 1.33,
                a_camk: 1.5,
                tau_relp: 6.0,
                ..Self::HEALTHY
            },
        }
    }
}
