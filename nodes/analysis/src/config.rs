//! The `[study]` table of a study file (a sweep file plus this table): how the analysis reads
//! the sweep's results and where the report goes.

use std::path::{Path, PathBuf};

use cardiotwin_clinical::Guideline;
use serde::Deserialize;

use crate::StudyError;
use crate::analysis::Calibration;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct File {
    #[serde(default)]
    study: StudySection,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct StudySection {
    report: Option<PathBuf>,
    guideline: Option<Guideline>,
    calibration_qrs_pp_mv: Option<f64>,
    calibration_source: Option<String>,
}

/// What `cardiotwin study` does with a sweep's results.
#[derive(Debug, Clone, PartialEq)]
pub struct StudyConfig {
    /// Folder of the report (default `<sweep output>/report`).
    pub report: PathBuf,
    /// The ST-elevation rule (default the paper's: 0.2 / 0.15 mV in V2-V3, 0.1 elsewhere).
    pub guideline: Guideline,
    pub calibration: Calibration,
}

impl StudyConfig {
    /// Reads the `[study]` table of `text` (other tables belong to the sweep and are not
    /// looked at); `output` is the sweep's output folder.
    pub fn parse(text: &str, file: &Path, output: &Path) -> Result<Self, StudyError> {
        let table: toml::Table = toml::from_str(text).map_err(|e| StudyError::Input {
            what: file.display().to_string(),
            reason: e.to_string(),
        })?;
        let only_study: toml::Table = table.into_iter().filter(|(k, _)| k == "study").collect();
        let f: File = only_study
            .try_into()
            .map_err(|e: toml::de::Error| StudyError::Input {
                what: format!("{} [study]", file.display()),
                reason: e.message().to_string(),
            })?;
        let s = f.study;
        let calibration = match (s.calibration_qrs_pp_mv, s.calibration_source) {
            (None, None) => Calibration::None,
            (Some(v), Some(source)) if v.is_finite() && v > 0.0 && !source.trim().is_empty() => {
                Calibration::ClinicalQrsPeakToPeak {
                    reference_mv: v,
                    source,
                }
            }
            (Some(v), Some(_)) if !(v.is_finite() && v > 0.0) => {
                return Err(StudyError::Input {
                    what: format!("{} [study] calibration_qrs_pp_mv", file.display()),
                    reason: format!("{v}: expected a positive amplitude in mV"),
                });
            }
            _ => {
                return Err(StudyError::Input {
                    what: format!("{} [study]", file.display()),
                    reason: "calibration_qrs_pp_mv and calibration_source go together: the clinical reference amplitude and where it comes from".into(),
                });
            }
        };
        Ok(Self {
            report: s.report.unwrap_or_else(|| output.join("report")),
            guideline: s.guideline.unwrap_or(Guideline::PaperSimplified),
            calibration,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<StudyConfig, StudyError> {
        StudyConfig::parse(text, Path::new("s.toml"), Path::new("out"))
    }

    #[test]
    fn defaults_and_a_full_table() {
        let c = parse("[sweep]\nname = \"x\"\n").expect("no [study]");
        assert_eq!(c.report, PathBuf::from("out/report"));
        assert_eq!(c.guideline, Guideline::PaperSimplified);
        assert_eq!(c.calibration, Calibration::None);
        let c = parse(
            "[study]\nreport = \"r\"\nguideline = \"fourth_universal\"\ncalibration_qrs_pp_mv = 1.5\ncalibration_source = \"ref\"\n",
        )
        .expect("full");
        assert_eq!(c.report, PathBuf::from("r"));
        assert_eq!(c.guideline, Guideline::FourthUniversal);
        assert!(
            matches!(c.calibration, Calibration::ClinicalQrsPeakToPeak { reference_mv, .. } if reference_mv == 1.5)
        );
    }

    #[test]
    fn bad_tables_name_the_field() {
        let e = parse("[study]\nreprot = \"r\"\n").expect_err("typo");
        assert!(
            e.to_string().contains("[study]") && e.to_string().contains("reprot"),
            "{e}"
        );
        let e = parse("[study]\ncalibration_qrs_pp_mv = 1.5\n").expect_err("no source");
        assert!(e.to_string().contains("calibration_source"), "{e}");
        let e = parse("[study]\ncalibration_qrs_pp_mv = -1.0\ncalibration_source = \"x\"\n")
            .expect_err("negative");
        assert!(e.to_string().contains("calibration_qrs_pp_mv"), "{e}");
        let e = parse("[study]\nguideline = \"nice\"\n").expect_err("guideline");
        assert!(
            e.to_string().contains("guideline") || e.to_string().contains("nice"),
            "{e}"
        );
    }
}
