//! Dev-time measurements: `cargo run --release -p cardiotwin-solver --example solver_bench --
//! niederer DX DT THREADS` or `... ode MODEL CELLS STEPS THREADS`. Prints JSON.
//!
//! `... report` prints the performance figures: cell-steps/s per core for ten Tusscher
//! and ToR-ORd, ODE alone (3200 cells x 4000 steps, one thread) and end to end on the
//! Niederer slab (dx 0.2 mm, dt 0.05 ms, one thread), with bytes per cell. Each rate is given
//! by wall clock and by this process's CPU time (Linux `/proc/self/stat`), which is the
//! per-core figure that stays meaningful on a loaded machine; the load average is printed.

use std::process::ExitCode;

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let num = |i: usize, d: f64| args.get(i).and_then(|s| s.parse::<f64>().ok()).unwrap_or(d);
    let out = match args.first().map(String::as_str) {
        Some("report") => report(),
        Some("niederer") => {
            cardiotwin_solver::run_niederer(num(1, 0.5), num(2, 0.05), num(3, 1.0) as usize)
                .map(|r| serde_json::to_string(&r).unwrap_or_default())
        }
        Some("ode") => {
            let model = match args.get(1).map(String::as_str) {
                Some("ms") => cardiotwin_solver::CellModelKind::MitchellSchaeffer,
                Some("tt06") => cardiotwin_solver::CellModelKind::TenTusscher2006,
                _ => cardiotwin_solver::CellModelKind::ToRORd,
            };
            cardiotwin_solver::bench_ode(
                model,
                num(2, 100_000.0) as usize,
                num(3, 1000.0) as u64,
                num(4, 1.0) as usize,
            )
            .map(|r| serde_json::to_string(&r).unwrap_or_default())
        }
        Some("cell") => {
            let spec = args.get(1).map_or("tt06-epi", String::as_str).parse();
            let scenario = args.get(2).map_or("healthy", String::as_str).parse();
            match (spec, scenario) {
                (Ok(spec), Ok(scenario)) => cardiotwin_solver::run_single_cell(
                    spec,
                    scenario,
                    1000.0,
                    num(3, 30.0) as u32,
                    num(4, 0.02),
                )
                .map(|mut r| {
                    r.trace = Default::default();
                    serde_json::to_string(&r).unwrap_or_default()
                }),
                (Err(e), _) | (_, Err(e)) => Err(e),
            }
        }
        _ => {
            eprintln!(
                "usage: solver_bench niederer DX DT THREADS | ode ms|tt06|torord CELLS STEPS THREADS | cell MODEL SCENARIO BEATS DT"
            );
            return ExitCode::FAILURE;
        }
    };
    match out {
        Ok(s) => {
            println!("{s}");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

/// This process's user + system CPU time in seconds (0 where /proc is unavailable).
fn cpu_s() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    // Fields after the command name (which is in parentheses and may contain spaces).
    let rest = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<f64> = rest
        .split_whitespace()
        .map(|x| x.parse().unwrap_or(0.0))
        .collect();
    // utime and stime are fields 14 and 15 of the whole line, 12 and 13 after the name.
    let ticks = f.get(11).unwrap_or(&0.0) + f.get(12).unwrap_or(&0.0);
    ticks / 100.0
}

fn report() -> Result<String, cardiotwin_solver::SolverError> {
    use cardiotwin_solver::CellModelKind;
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    #[cfg(target_arch = "x86_64")]
    let simd = if std::arch::is_x86_feature_detected!("avx2") {
        "avx2"
    } else {
        "sse2"
    };
    #[cfg(not(target_arch = "x86_64"))]
    let simd = "portable";
    let mut lines = vec![format!(
        "load average {} | block step: {simd}",
        load.split_whitespace()
            .take(3)
            .collect::<Vec<_>>()
            .join(" ")
    )];
    for (name, kind) in [
        ("tt06", CellModelKind::TenTusscher2006),
        ("torord", CellModelKind::ToRORd),
    ] {
        let (cells, steps) = (3200, 4000);
        let c0 = cpu_s();
        let r = cardiotwin_solver::bench_ode(kind, cells, steps, 1)?;
        let cpu = cpu_s() - c0;
        lines.push(format!(
            "ode {name:6}: {:6.2} M cell-steps/s wall, {:6.2} M per CPU-second, {} bytes/cell",
            r.cell_steps_per_s / 1e6,
            (cells as f64 * steps as f64) / cpu.max(1e-9) / 1e6,
            r.bytes_per_cell
        ));
    }
    let c0 = cpu_s();
    let r = cardiotwin_solver::run_niederer(0.2, 0.05, 1)?;
    let cpu = cpu_s() - c0;
    lines.push(format!(
        "niederer tt06 dx 0.2 dt 0.05: {:6.2} M cell-steps/s wall, {:6.2} M per CPU-second \
         ({} cells x {} steps)",
        r.cell_steps_per_s / 1e6,
        (r.cells as f64 * r.steps as f64) / cpu.max(1e-9) / 1e6,
        r.cells,
        r.steps
    ));
    Ok(lines.join("\n"))
}
