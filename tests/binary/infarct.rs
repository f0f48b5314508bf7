//! A healing infarct against the paper (docs/science.md 7: infarct QRS in V3 93.8 / 103.2 ms,
//! female / male, against 71.6 / 79.7 ms healthy over the leads): the demo's two hearts at
//! 1.5 mm, ToR-ORd from pre-paced states, healthy and anteroseptal infarct, baseline placement.

mod common;

use common::{cardiotwin, repo_root, stderr_of, temp_dir};
use serde_json::Value;

fn v3_qrs_ms(job: &Value) -> f64 {
    job["sets"][0]["leads"]
        .as_array()
        .and_then(|l| l.iter().find(|l| l["lead"] == "V3"))
        .and_then(|l| l["qrs_duration_ms"].as_f64())
        .unwrap_or_else(|| panic!("V3 QRS of {}", job["job_id"]))
}

/// The infarct prolongs the QRS, less in the smaller female heart. Measured at 1.5 mm (V3,
/// female / male, release): healthy 75 / 80 ms, infarct 91 / 101 ms with the Purkinje-like
/// schedule slowed through the zone. At 2 mm with the schedule stopping at 0.9 of the
/// apex-base coordinate: healthy 80 / 83 ms, infarct 89 / 100 ms, 125 / 136 ms with the zone
/// left out of the schedule (it then fills by slow conduction from its edges), 79 / 83 ms with
/// the zone at the healthy speed (no prolongation).
#[test]
fn a_healing_infarct_prolongs_the_qrs_less_in_the_female_heart() {
    let dir = temp_dir("infarct");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("dir");
    let out = dir.join("out");
    let file = dir.join("infarct.toml");
    let text = std::fs::read_to_string(repo_root().join("launch_configs/demo-sweep.toml"))
        .expect("demo sweep file")
        .replace(
            "output = \"bags/demo-sweep\"",
            &format!("output = {:?}", out),
        )
        .replace(
            "name = \"demo\"",
            &format!("name = \"infarct-{}\"", std::process::id()),
        )
        .replace(
            "scenarios = [\"healthy\", \"ischemia-anteroseptal\"]",
            "scenarios = [\"healthy\", \"infarct-anteroseptal\"]",
        )
        .replace("grid = \"study\"", "grid = \"baseline\"");
    assert!(text.contains("infarct-anteroseptal") && text.contains(&format!("{out:?}")));
    std::fs::write(&file, text).expect("write");
    let o = cardiotwin()
        .env("CARDIOTWIN_CACHE_DIR", dir.join("cache"))
        .args(["sweep", file.to_str().expect("path"), "--workers", "2"])
        .output()
        .expect("sweep runs");
    assert!(o.status.success(), "{}", stderr_of(&o));
    let job = |name: &str| -> Value {
        let text = std::fs::read_to_string(out.join("jobs").join(format!("{name}.json")))
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        serde_json::from_str(&text).expect("job JSON")
    };
    let (fh, fi) = (job("female_healthy"), job("female_infarct-anteroseptal"));
    let (mh, mi) = (job("male_healthy"), job("male_infarct-anteroseptal"));
    let [fh, fi, mh, mi] = [&fh, &fi, &mh, &mi].map(v3_qrs_ms);
    for (healthy, infarct, who) in [(fh, fi, "female"), (mh, mi, "male")] {
        assert!(
            infarct >= healthy + 5.0 && infarct <= 115.0,
            "{who}: V3 QRS {healthy} ms healthy, {infarct} ms infarct"
        );
    }
    assert!(fi < mi, "infarct QRS female {fi} ms, male {mi} ms");
}
