//! Dev-time measurements: `cargo run --release -p cardiotwin-solver --example solver_bench --
//! niederer DX DT THREADS` or `... ode MODEL CELLS STEPS THREADS`. Prints JSON.

use std::process::ExitCode;

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let num = |i: usize, d: f64| args.get(i).and_then(|s| s.parse::<f64>().ok()).unwrap_or(d);
    let out = match args.first().map(String::as_str) {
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
