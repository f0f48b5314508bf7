//! `cardiotwin study` end to end at the quick study's smallest setting: the sweep through the
//! control node and two worker processes, the analysis and the report with every section; and
//! its errors.

mod common;

use common::{cardiotwin, repo_root, stderr_of, stdout_of, temp_dir};
use serde_json::Value;

/// Two subjects (one female, one male), healthy and anteroseptal ischemia, 4 mm voxels:
/// about half a minute on two cores.
const SMALLEST: [&str; 8] = [
    "--max-subjects",
    "2",
    "--scenarios",
    "healthy,ischemia-anteroseptal",
    "--set",
    "anatomy.spacing_mm=4.0",
    "--workers",
    "2",
];

#[test]
fn the_quick_study_runs_end_to_end_and_reports_every_section() {
    let out = temp_dir("study").join("quick");
    let _ = std::fs::remove_dir_all(&out);
    let session = format!("study{}", std::process::id());
    let o = cardiotwin()
        .current_dir(repo_root())
        .args(["study", "launch_configs/study-quick.toml"])
        .args(SMALLEST)
        .arg("--output")
        .arg(&out)
        .args(["--session", &session, "--json"])
        .output()
        .expect("study runs");
    assert!(o.status.success(), "study failed: {}", stderr_of(&o));
    let v: Value = serde_json::from_str(&stdout_of(&o)).expect("one JSON document on stdout");
    assert_eq!(v["study"], "study-quick");
    assert_eq!(v["jobs"], 4, "{v}");
    assert_eq!(v["exit_code"], 0);
    let cmp = v["comparison"].as_array().expect("comparison");
    assert!(cmp.len() >= 20, "{cmp:?}");
    let healthy_f = cmp
        .iter()
        .find(|c| c["quantity"] == "Healthy QRSd, mean over leads, female")
        .expect("row");
    assert_eq!(healthy_f["paper"], "71.6 ± 6.8 ms");
    assert!(
        healthy_f["this_run"]
            .as_str()
            .is_some_and(|s| s.ends_with("(n=43)")),
        "one value per placement of the one female subject: {healthy_f}"
    );
    let html_path = v["report"]["html"].as_str().expect("html path");
    assert!(
        html_path.starts_with(out.to_str().expect("utf-8")),
        "{html_path}"
    );
    let html = std::fs::read_to_string(html_path).expect("report.html");
    for id in [
        "settings",
        "headline",
        "cohort",
        "biomarkers",
        "distributions",
        "prolongation",
        "stemi",
        "geometry",
        "regressions",
        "transforms",
        "traces",
        "thresholds",
    ] {
        assert!(
            html.contains(&format!("<h2 id=\"{id}\">")),
            "section {id} missing"
        );
    }
    assert!(
        html.contains("--set anatomy.spacing_mm=4.0"),
        "the change is in the report"
    );
    assert!(html.contains("healthy-female-01") && html.contains("healthy-male-01"));
    // The regressions of the one zone scenario: three biomarkers x three factors.
    let reg = std::fs::read_to_string(out.join("report/regressions.csv")).expect("csv");
    let rows: Vec<&str> = reg.lines().skip(1).collect();
    assert_eq!(rows.len(), 9, "{reg}");
    assert!(rows.iter().all(|r| r.starts_with("ischemia-anteroseptal,")));
    // The electrode geometry the workers stored for the regressions.
    let csv = std::fs::read_to_string(out.join("results.csv")).expect("results.csv");
    let header: Vec<&str> = csv.lines().next().expect("header").split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).expect(name);
    let (lead, scenario, angle) = (col("lead"), col("scenario"), col("zone_angle_deg"));
    let angles: Vec<f64> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect::<Vec<_>>())
        .filter(|c| c[scenario] == "ischemia-anteroseptal" && c[lead] == "V3")
        .map(|c| c[angle].parse().expect("angle"))
        .collect();
    assert_eq!(angles.len(), 2 * 43);
    assert!(
        angles.iter().all(|a| (0.0..=90.0).contains(a)),
        "{angles:?}"
    );

    // The report again from the stored results, without simulating.
    let again = cardiotwin()
        .current_dir(repo_root())
        .args(["study", "launch_configs/study-quick.toml"])
        .args(SMALLEST)
        .arg("--output")
        .arg(&out)
        .arg("--report-only")
        .output()
        .expect("report-only runs");
    assert!(again.status.success(), "{}", stderr_of(&again));
    assert!(stdout_of(&again).contains("study study-quick: 4 simulations analysed"));
}

#[test]
fn bad_study_arguments_are_named() {
    let run = |args: &[&str]| {
        let o = cardiotwin()
            .current_dir(repo_root())
            .arg("study")
            .args(args)
            .output()
            .expect("runs");
        assert!(!o.status.success(), "{args:?} must fail");
        stderr_of(&o)
    };
    let err = run(&[
        "launch_configs/study-quick.toml",
        "--set",
        "anatomy.spacing_mmm=4",
        "--report-only",
    ]);
    assert!(err.contains("spacing_mmm"), "{err}");
    let err = run(&["launch_configs/study-quick.toml", "--set", "spacing=4"]);
    assert!(err.contains("NODE.PARAM=VALUE"), "{err}");
    let err = run(&[
        "launch_configs/study-quick.toml",
        "--scenarios",
        "healthy,infarct-everywhere",
        "--report-only",
    ]);
    assert!(err.contains("infarct-everywhere"), "{err}");
    let empty = temp_dir("study").join("empty");
    let _ = std::fs::remove_dir_all(&empty);
    let err = run(&[
        "launch_configs/study-quick.toml",
        "--report-only",
        "--output",
        empty.to_str().expect("utf-8"),
    ]);
    assert!(err.contains("no finished job"), "{err}");
    let bad = common::write_temp(
        "study",
        "bad.toml",
        "[sweep]\nname = \"b\"\noutput = \"x\"\nsubjects = [\"female\"]\nscenarios = [\"healthy\"]\n\n[study]\ncalibration_qrs_pp_mv = 1.0\n",
    );
    let err = run(&[bad.to_str().expect("utf-8"), "--report-only"]);
    assert!(err.contains("calibration_source"), "{err}");
    let err = run(&["launch_configs/no-such-study.toml"]);
    assert!(err.contains("no-such-study.toml"), "{err}");
}
