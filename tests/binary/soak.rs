//! `cardiotwin soak` at its smallest: one minute of the streaming pipeline looping with live
//! parameter changes. Its own test binary, so no other test's iceoryx2 files come and go
//! while it checks that no session leaves any behind.

mod common;

use common::{cardiotwin, stderr_of, temp_dir};

#[test]
fn a_minute_of_soak_grows_nothing_and_leaves_no_iceoryx2_resource() {
    let csv = temp_dir("soak").join("soak.csv");
    let o = cardiotwin()
        .args([
            "soak",
            "--minutes",
            "1",
            "--beats",
            "40",
            "--sample-s",
            "1",
            "--json",
        ])
        .arg("--csv")
        .arg(&csv)
        .output()
        .expect("soak runs");
    let err = stderr_of(&o);
    let report: serde_json::Value =
        serde_json::from_slice(&o.stdout).unwrap_or_else(|e| panic!("JSON ({e}): {err}"));
    assert!(o.status.success(), "{report:#}\n{err}");
    assert_eq!(report["ok"], true, "{report:#}");
    assert!(report["sessions"].as_u64().unwrap_or(0) >= 1, "{report:#}");
    let (sent, acked) = (
        report["param_changes_sent"].as_u64().unwrap_or(0),
        report["param_changes_acked"].as_u64().unwrap_or(0),
    );
    // A change sent just as a session ends may find no solver to acknowledge it.
    assert!(
        sent >= 5 && acked + report["sessions"].as_u64().unwrap_or(0) >= sent,
        "{report:#}"
    );
    let nodes = report["nodes"].as_array().expect("nodes");
    for kind in ["anatomy", "electrodes", "solver", "ecg", "diagnosis"] {
        assert!(
            nodes
                .iter()
                .any(|n| n["node"] == kind && n["samples"].as_u64().unwrap_or(0) >= 8),
            "{kind} sampled: {report:#}"
        );
    }
    assert_eq!(
        report["leaked_iceoryx2"],
        serde_json::json!([]),
        "{report:#}"
    );
    let rows = std::fs::read_to_string(&csv).expect("csv");
    assert!(rows.starts_with("seconds,session,node,pid,rss_kib,fds\n"));
    assert!(rows.lines().count() > 40, "{rows}");
    let bad = cardiotwin()
        .args(["soak", "--minutes", "0"])
        .output()
        .expect("runs");
    assert!(!bad.status.success());
    assert!(stderr_of(&bad).contains("--minutes"), "{}", stderr_of(&bad));
}
