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

fn ventricle(backend: &str) -> serde_json::Value {
    let o = cardiotwin()
        .args([
            "bench",
            "ventricle",
            "--dx",
            "3",
            "--ms",
            "20",
            "--model",
            "tt06",
        ])
        .args(["--backend", backend, "--json"])
        .output()
        .expect("runs");
    assert!(o.status.success(), "{backend}: {}", stderr_of(&o));
    serde_json::from_slice(&o.stdout).expect("JSON")
}

/// `bench ventricle` on a coarse heart: the same cells and steps on both backends, the
/// figures a throughput claim needs, and (GPU) the state traffic and the device's copy
/// bandwidth.
#[test]
fn ventricle_bench_reports_throughput_on_both_backends() {
    let cpu = ventricle("cpu");
    assert!(cpu["cells"].as_u64().is_some_and(|c| c > 100), "{cpu}");
    assert_eq!(cpu["steps"], 2000, "20 ms at dt 0.01: {cpu}");
    for k in [
        "wall_s",
        "cell_steps_per_s",
        "extrapolated_wall_s",
        "setup_s",
    ] {
        assert!(cpu[k].as_f64().is_some_and(|x| x > 0.0), "{k}: {cpu}");
    }
    assert!(cpu["state_gb_per_s"].is_null());
    if !have_gpu_for_tests() {
        return;
    }
    let gpu = ventricle("gpu");
    assert_eq!(gpu["cells"], cpu["cells"]);
    assert_eq!(gpu["steps"], cpu["steps"]);
    assert!(
        gpu["state_gb_per_s"].as_f64().is_some_and(|x| x > 0.0),
        "{gpu}"
    );
    assert!(
        gpu["device_copy_gb_per_s"]
            .as_f64()
            .is_some_and(|x| x > 0.0),
        "{gpu}"
    );
}
