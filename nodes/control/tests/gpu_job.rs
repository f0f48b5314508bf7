//! A sweep job on the GPU backend forms its ECG's `W V` on the device, so only one potential
//! per electrode comes back each frame, and it delineates and diagnoses as the CPU job does.
//! Without an adapter this skips with a message, except under `CARDIOTWIN_REQUIRE_GPU=1` (CI,
//! on Mesa's software driver), where it fails.

use std::sync::atomic::AtomicBool;

use cardiotwin_node_control::{JobResult, SweepSpec, run_job};
use cardiotwin_solver_gpu::have_gpu_for_tests;

fn job_on(backend: &str) -> JobResult {
    let dir = std::env::temp_dir().join(format!(
        "cardiotwin-gpu-job-{backend}-{}",
        std::process::id()
    ));
    std::fs::create_dir_all(&dir).expect("dir");
    let file = dir.join("sweep.toml");
    std::fs::write(
        &file,
        format!(
            r#"[sweep]
name = "gpu-job"
output = "{out}"
subjects = ["female"]
scenarios = ["ischemia-anteroseptal"]

[anatomy]
spacing_mm = 4.0

[electrodes]
grid = "custom"
transforms = '[{{"name": "up-20", "translation_mm": [0, 0, 20]}}]'

[solver]
model = "ms"
bcl_ms = 600.0
duration_ms = 450.0
backend = "{backend}"
"#,
            out = dir.join("out").display()
        ),
    )
    .expect("sweep file");
    let job = SweepSpec::load(&file).expect("sweep file").jobs()[0].clone();
    let (result, _) = run_job(&job, "w", &AtomicBool::new(false), &|_, _| {}, &mut ())
        .unwrap_or_else(|e| panic!("{backend} job: {e}"));
    let _ = std::fs::remove_dir_all(&dir);
    result
}

#[test]
fn a_gpu_job_forms_its_ecg_on_the_device_and_diagnoses_as_the_cpu_does() {
    if !have_gpu_for_tests() {
        return;
    }
    let cpu = job_on("cpu");
    let gpu = job_on("gpu");
    assert_eq!((cpu.backend.as_str(), cpu.ecg_on_device), ("cpu", false));
    assert_eq!((gpu.backend.as_str(), gpu.ecg_on_device), ("gpu", true));
    let (a, b) = (
        cpu.baseline_ecg.expect("CPU traces"),
        gpu.baseline_ecg.expect("GPU traces"),
    );
    assert_eq!(a.leads_mv.len(), 12);
    let peak = a
        .leads_mv
        .values()
        .flatten()
        .fold(0.0_f32, |m, v| m.max(v.abs()));
    let mut worst = 0.0_f32;
    for (lead, x) in &a.leads_mv {
        let y = &b.leads_mv[lead];
        assert_eq!(x.len(), y.len(), "{lead}: samples");
        for (p, q) in x.iter().zip(y) {
            worst = worst.max((p - q).abs());
        }
    }
    eprintln!("baseline traces: worst difference {worst:.3e} mV of a {peak:.3} mV peak");
    // f32 on the device against the f64 reference. V agrees to 6e-5 mV in the agreement tests,
    // mostly at the wavefront, and this coarse heart's leads are small differences of large
    // potentials: on lavapipe the traces differ by 1.4e-5 mV of a 0.061 mV peak (2.3e-4). 5e-3
    // of the peak leaves room for another device's rounding and still fails on a wrong or
    // missing lead-field row, whose error is of the order of the peak.
    assert!(peak > 0.02, "a real ECG: {peak} mV peak");
    assert!(worst <= 5e-3 * peak, "{worst} mV of {peak} mV");
    assert_eq!(cpu.sets.len(), gpu.sets.len());
    for (c, g) in cpu.sets.iter().zip(&gpu.sets) {
        assert_eq!(c.st_elevation, g.st_elevation, "set {}", c.set_name);
        assert_eq!(c.elevated_leads, g.elevated_leads, "set {}", c.set_name);
    }
}
