//! The GPU backend from the command line and in a launched pipeline. Where there is no
//! adapter these tests skip with a message, except under `CARDIOTWIN_REQUIRE_GPU=1` (CI, on
//! Mesa's software driver), where they fail; the no-adapter error is checked everywhere.

mod common;

use cardiotwin_solver_gpu::have_gpu_for_tests;
use common::{cardiotwin, stderr_of};

fn niederer(backend: &str) -> serde_json::Value {
    let o = cardiotwin()
        .args(["bench", "niederer", "--dx", "0.5", "--dt", "0.05", "--json"])
        .args(["--backend", backend])
        .output()
        .expect("runs");
    assert!(o.status.success(), "{backend}: {}", stderr_of(&o));
    serde_json::from_slice(&o.stdout).expect("JSON")
}

/// `bench niederer --backend gpu` reports the nine points of the CPU run to 0.01 ms (the
/// agreement tests bound the activation-time difference at 1e-3 ms per cell) and names the
/// device.
#[test]
fn niederer_on_the_gpu_matches_the_cpu() {
    if !have_gpu_for_tests() {
        return;
    }
    let gpu = niederer("gpu");
    let cpu = niederer("cpu");
    assert!(
        gpu["device"]
            .as_str()
            .is_some_and(|d| d.starts_with("gpu: ")),
        "{gpu}"
    );
    assert_eq!(gpu["steps"], cpu["steps"]);
    for p in 1..=9 {
        let key = format!("P{p}");
        let (a, b) = (
            gpu["points"][&key].as_f64().unwrap_or(f64::NAN),
            cpu["points"][&key].as_f64().unwrap_or(f64::NAN),
        );
        assert!((a - b).abs() < 0.01, "{key}: gpu {a} cpu {b}");
    }
}

/// Without a Vulkan driver the GPU backend fails at once with the reason and what to do,
/// and the CPU backend still runs.
#[test]
fn no_adapter_is_a_clear_error() {
    let o = cardiotwin()
        .env("VK_DRIVER_FILES", "/nonexistent/icd.json")
        .env("VK_ICD_FILENAMES", "/nonexistent/icd.json")
        .args(["bench", "niederer", "--dx", "0.5", "--backend", "gpu"])
        .output()
        .expect("runs");
    let err = stderr_of(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("no Vulkan GPU adapter found") && err.contains("--backend cpu"),
        "{err}"
    );
    let o = cardiotwin()
        .args(["bench", "niederer", "--backend", "quantum"])
        .output()
        .expect("runs");
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr_of(&o).contains("unknown backend `quantum`"));
}

/// A launched pipeline whose solver node runs on the GPU (`backend = "gpu"`), forming the
/// inline ECG's `W V` on the device, ends in a diagnosis as on the CPU; a solver node asked for a backend that does not exist fails
/// with the parameter named.
#[test]
fn a_pipeline_runs_its_solver_on_the_gpu() {
    let launch = |backend: &str| {
        let p = common::write_temp(
            "gpu",
            &format!("{backend}.toml"),
            &common::inline_ecg_launch(
                &format!("gpu{backend}"),
                &format!("backend = \"{backend}\""),
            ),
        );
        cardiotwin().arg("launch").arg(&p).output().expect("runs")
    };
    let o = launch("abacus");
    assert!(!o.status.success());
    assert!(
        stderr_of(&o).contains("unknown backend `abacus`"),
        "{}",
        stderr_of(&o)
    );
    if !have_gpu_for_tests() {
        return;
    }
    let o = launch("gpu");
    let err = stderr_of(&o);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("GPU adapter"), "{err}");
    assert!(err.contains("inline ECG on the device"), "{err}");
    assert!(err.contains("of 1 electrode placements"), "{err}");
}

fn ventricle(args: &[&str]) -> serde_json::Value {
    let o = cardiotwin()
        .args(["bench", "ventricle"])
        .args(args)
        .arg("--json")
        .output()
        .expect("runs");
    assert!(o.status.success(), "{args:?}: {}", stderr_of(&o));
    serde_json::from_slice(&o.stdout).expect("JSON")
}

/// `bench ventricle` on the CPU: the demo's job on a coarse heart with the fixed-step
/// reference and multi-rate stepping, the second held to the first (activation, ECG of every
/// placement, diagnoses) with the figures a speed claim needs.
#[test]
fn ventricle_bench_holds_multirate_stepping_to_the_fixed_step_reference() {
    let r = ventricle(&["--dx", "3", "--threads", "1"]);
    assert!(r["cells"].as_u64().is_some_and(|c| c > 100), "{r}");
    assert_eq!(r["placements"], 43, "{r}");
    let runs = r["runs"].as_array().expect("runs");
    assert_eq!(runs.len(), 2, "{r}");
    assert_eq!(runs[0]["stepping"], "fixed");
    assert!(runs[0]["error"].is_null(), "the reference: {r}");
    assert_eq!(runs[1]["stepping"], "multirate");
    for run in runs {
        for k in [
            "simulation_wall_s",
            "job_wall_s",
            "effective_cell_steps_per_s",
            "speedup",
        ] {
            assert!(run[k].as_f64().is_some_and(|x| x > 0.0), "{k}: {r}");
        }
    }
    let e = &runs[1]["error"];
    let max = |k: &str| e[k]["max_ms"].as_f64().unwrap_or(f64::NAN);
    assert!(max("activation") < 0.5, "{r}");
    assert!(max("apd90") < 2.0, "{r}");
    assert!(
        e["ecg_min_correlation"].as_f64().is_some_and(|c| c > 0.999),
        "{r}"
    );
    assert!(e["differing_diagnoses"].is_array(), "{r}");
}

/// `bench ventricle --backend gpu` on a coarse heart: the figures a throughput claim needs,
/// the state traffic and the device's copy bandwidth.
#[test]
fn ventricle_bench_reports_gpu_throughput() {
    if !have_gpu_for_tests() {
        return;
    }
    let gpu = ventricle(&[
        "--backend",
        "gpu",
        "--dx",
        "3",
        "--ms",
        "20",
        "--model",
        "tt06",
    ]);
    assert!(gpu["cells"].as_u64().is_some_and(|c| c > 100), "{gpu}");
    assert_eq!(gpu["steps"], 2000, "20 ms at dt 0.01: {gpu}");
    for k in [
        "wall_s",
        "cell_steps_per_s",
        "extrapolated_wall_s",
        "setup_s",
        "state_gb_per_s",
        "device_copy_gb_per_s",
    ] {
        assert!(gpu[k].as_f64().is_some_and(|x| x > 0.0), "{k}: {gpu}");
    }
}
