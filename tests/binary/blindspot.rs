//! `cardiotwin blindspot` end to end on a small heart: the map, its tables and pictures, its
//! agreement with the ECG the job computes at the standard electrodes, and its errors.

mod common;

use common::{cardiotwin, stderr_of, stdout_of, write_temp};
use serde_json::Value;

/// Mitchell-Schaeffer cells on a 4 mm heart: seconds, not minutes.
const SWEEP: &str = r#"[sweep]
name = "bs"
output = "unused"
subjects = ["female"]
scenarios = ["healthy"]

[anatomy]
spacing_mm = 4.0

[solver]
model = "ms"
bcl_ms = 500.0
beats = 1
duration_ms = 450.0
"#;

const PY_CLOUD: &str = r#"
import base64, json, struct, sys
from mcap.reader import make_reader
with open(sys.argv[1], "rb") as f:
    msgs = list(make_reader(f).iter_messages())
assert len(msgs) == 1, len(msgs)
schema, channel, message = msgs[0]
cloud = json.loads(message.data)
data = base64.b64decode(cloud["data"])
stride = cloud["point_stride"]
names = [f["name"] for f in cloud["fields"]]
k = names.index("elevated")
elevated = sum(struct.unpack_from("<f", data, i + 4 * k)[0] == 1.0 for i in range(0, len(data), stride))
print(json.dumps({"topic": channel.topic, "schema": schema.name, "stride": stride,
                  "bytes": len(data), "fields": names, "elevated": elevated}))
"#;

#[test]
fn a_map_is_drawn_tabled_and_agrees_with_the_ecg_at_the_standard_electrodes() {
    let sweep = write_temp("blindspot", "small.toml", SWEEP);
    let out = common::temp_dir("blindspot").join("map");
    let run = cardiotwin()
        .args([
            "blindspot",
            "--anatomy",
            "female",
            "--scenario",
            "ischemia-anteroseptal",
        ])
        .arg("--sweep")
        .arg(&sweep)
        .arg("--out")
        .arg(&out)
        .args(["--grid-mm", "10", "--cut-mv", "0.003", "--json"])
        .output()
        .expect("run");
    assert!(run.status.success(), "{}", stderr_of(&run));
    let s: Value = serde_json::from_str(&stdout_of(&run)).expect("JSON summary");
    assert_eq!(s["scenario"], "ischemia-anteroseptal");
    assert_eq!(s["sex"], "F");
    // The map's own traces at V1-V6 are the job's ECG there (f64 point lead fields against
    // the ecg node's f32 matrix and blocks).
    let diff = s["standard_leads_max_diff_mv"].as_f64().expect("diff");
    assert!(diff < 1e-4, "map and ECG differ by {diff} mV");
    // ... and so the delineated ST at the standard electrodes is the diagnosis's.
    let placements = s["placements"].as_array().expect("placements");
    assert_eq!(placements.len(), 43, "the study grid");
    let baseline = placements
        .iter()
        .find(|p| p["set_name"] == "baseline")
        .expect("baseline placement");
    let standard = s["standard"].as_array().expect("standard");
    assert_eq!(standard.len(), 6);
    for (m, d) in standard
        .iter()
        .zip(baseline["electrodes"].as_array().expect("V1-V6"))
    {
        assert_eq!(m["electrode"], d["electrode"]);
        let (a, b) = (m["st_mv"].as_f64(), d["st_mv"].as_f64());
        assert!(
            matches!((a, b), (Some(a), Some(b)) if (a - b).abs() < 1e-3),
            "{}: map {a:?}, diagnosis {b:?}",
            m["electrode"]
        );
    }

    // The table: a regular grid of thousands of points, the elevated fraction its own count.
    let csv = std::fs::read_to_string(out.join("map.csv")).expect("map.csv");
    let rows: Vec<Vec<&str>> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    assert!(rows.len() >= 800, "{} points", rows.len());
    let measured = rows.iter().filter(|r| !r[5].is_empty()).count();
    let elevated = rows.iter().filter(|r| r[8] == "true").count();
    assert!(
        elevated > 0 && elevated < measured,
        "{elevated} of {measured}"
    );
    let fraction = s["elevated_fraction"].as_f64().expect("fraction");
    assert!((fraction - elevated as f64 / measured as f64).abs() < 1e-9);
    for r in rows.iter().filter(|r| r[8] == "true") {
        assert!(r[5].parse::<f64>().expect("st") >= 0.003);
    }
    // Standard electrodes in the region are at distance 0, the others at a positive one.
    for m in standard {
        let inside = m["st_mv"].as_f64().is_some_and(|v| v >= 0.003);
        let d = m["distance_to_elevation_mm"].as_f64().expect("a distance");
        assert_eq!(inside, d == 0.0, "{m}");
    }
    let largest = s["max_st_mv"].as_f64().expect("max");
    let from_table = rows
        .iter()
        .filter_map(|r| r[5].parse::<f64>().ok())
        .fold(f64::MIN, f64::max);
    assert!((largest - from_table).abs() < 1e-9);

    // Pictures a person reads, and the point cloud Foxglove renders.
    for name in ["map-st.svg", "map-tpte.svg", "map-qrs.svg"] {
        let svg = std::fs::read_to_string(out.join(name)).expect("svg");
        assert!(
            svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"),
            "{name}"
        );
        for e in ["V1", "V2", "V3", "V4", "V5", "V6"] {
            assert!(svg.contains(&format!(">{e}</text>")), "{name} marks {e}");
        }
    }
    let st_svg = std::fs::read_to_string(out.join("map-st.svg")).expect("svg");
    assert_eq!(
        st_svg
            .matches(r#"stroke="black" stroke-width="1.5""#)
            .count(),
        elevated,
        "every elevated point is outlined"
    );
    // Read back by an independent reader (Python mcap): one cloud, every point, 7 floats each.
    if let Some(mut py) = common::python_with_bag_readers() {
        let o = py
            .args(["-c", PY_CLOUD])
            .arg(out.join("blindspot.mcap"))
            .output()
            .expect("python3");
        assert!(o.status.success(), "{}", stderr_of(&o));
        let v: Value = serde_json::from_str(&stdout_of(&o)).expect("reader output");
        assert_eq!(v["topic"], "/cardiotwin/blindspot");
        assert_eq!(v["schema"], "foxglove.PointCloud");
        assert_eq!(v["stride"], 28);
        assert_eq!(v["bytes"], 28 * rows.len() as u64);
        assert_eq!(
            v["fields"],
            serde_json::json!(["x", "y", "z", "st_mv", "qrs_ms", "tpte_ms", "elevated"])
        );
        assert_eq!(v["elevated"], elevated as u64);
    }
    let placements_csv = std::fs::read_to_string(out.join("placements.csv")).expect("csv");
    assert_eq!(placements_csv.lines().count(), 1 + 43 * 6);
}

#[test]
fn a_recorded_session_is_mapped_without_simulating_again() {
    let bag = common::temp_dir("blindspot").join("recorded.mcap");
    let launch = write_temp(
        "blindspot",
        "record.toml",
        &format!(
            r#"[session]
name = "bsrec{pid}"
timeout_s = 120.0

[[node]]
name = "anatomy"
kind = "anatomy"
[node.params]
spacing_mm = 4.0

[[node]]
name = "electrodes"
kind = "electrodes"

[[node]]
name = "solver"
kind = "solver"
role = "task"
[node.params]
model = "ms"
beats = 2
bcl_ms = 400.0
wait_for = "ecg,diagnosis,recorder"

[[node]]
name = "ecg"
kind = "ecg"
role = "task"

[[node]]
name = "diagnosis"
kind = "diagnosis"
role = "task"
[node.params]
beat_start_ms = 400.0

[[node]]
name = "recorder"
kind = "recorder"
[node.params]
bag = "{bag}"
vm_stride = 1
"#,
            pid = std::process::id(),
            bag = bag.display()
        ),
    );
    let rec = cardiotwin()
        .arg("launch")
        .arg(&launch)
        .output()
        .expect("launch");
    assert!(rec.status.success(), "{}", stderr_of(&rec));
    let out = common::temp_dir("blindspot").join("from-bag");
    let run = cardiotwin()
        .args(["blindspot", "--bag"])
        .arg(&bag)
        .arg("--out")
        .arg(&out)
        .arg("--json")
        .output()
        .expect("run");
    assert!(run.status.success(), "{}", stderr_of(&run));
    let s: Value = serde_json::from_str(&stdout_of(&run)).expect("JSON summary");
    assert_eq!(s["scenario"], "recorded");
    // The second beat is mapped, and its traces are the recorded ECG's.
    assert_eq!(s["trace_t0_ms"], 400.0);
    let diff = s["standard_leads_max_diff_mv"].as_f64().expect("diff");
    assert!(diff < 1e-4, "map and recorded ECG differ by {diff} mV");
    let placements = s["placements"].as_array().expect("placements");
    assert_eq!(
        placements.len(),
        43,
        "the recorded diagnoses of the second beat"
    );
    let baseline = placements
        .iter()
        .find(|p| p["set_name"] == "baseline")
        .expect("baseline");
    for (m, d) in s["standard"]
        .as_array()
        .expect("standard")
        .iter()
        .zip(baseline["electrodes"].as_array().expect("V1-V6"))
    {
        let (a, b) = (m["st_mv"].as_f64(), d["st_mv"].as_f64());
        assert!(
            matches!((a, b), (Some(a), Some(b)) if (a - b).abs() < 1e-3),
            "{}: map {a:?}, recorded diagnosis {b:?}",
            m["electrode"]
        );
    }
    // A bag without Vm frames (the committed sample) says what it lacks.
    let sample = common::repo_root().join("bags/sample/demo-sample.mcap");
    let no_vm = cardiotwin()
        .args(["blindspot", "--bag"])
        .arg(&sample)
        .arg("--out")
        .arg(common::temp_dir("blindspot").join("none"))
        .output()
        .expect("run");
    assert!(!no_vm.status.success());
    let e = stderr_of(&no_vm);
    assert!(
        e.contains("demo-sample.mcap") && e.contains("record with vm_stride = 1"),
        "{e}"
    );
}

#[test]
fn an_unknown_subject_or_scenario_is_refused_with_the_choices() {
    let sweep = write_temp("blindspot", "refuse.toml", SWEEP);
    let bad_scenario = cardiotwin()
        .args(["blindspot", "--anatomy", "female", "--scenario", "stemi"])
        .arg("--sweep")
        .arg(&sweep)
        .output()
        .expect("run");
    assert!(!bad_scenario.status.success());
    let e = stderr_of(&bad_scenario);
    assert!(
        e.contains("--scenario \"stemi\": expected one of healthy, ischemia-anteroseptal, ischemia-inferolateral, infarct-anteroseptal, infarct-inferolateral"),
        "{e}"
    );
    let bad_subject = cardiotwin()
        .args(["blindspot", "--anatomy", "nobody", "--scenario", "healthy"])
        .arg("--sweep")
        .arg(&sweep)
        .output()
        .expect("run");
    assert!(!bad_subject.status.success());
    let e = stderr_of(&bad_subject);
    assert!(
        e.contains("\"nobody\"")
            && e.contains(
                "expected female, male, cohort:<seed>:<id>, matched:<seed>:<id> or dti004:<folder>"
            ),
        "{e}"
    );
    let bad_grid = cardiotwin()
        .args([
            "blindspot",
            "--anatomy",
            "female",
            "--scenario",
            "healthy",
            "--grid-mm",
            "0",
        ])
        .arg("--sweep")
        .arg(&sweep)
        .output()
        .expect("run");
    assert!(!bad_grid.status.success());
    assert!(
        stderr_of(&bad_grid).contains("the step must be at least 1 mm"),
        "{}",
        stderr_of(&bad_grid)
    );
}
