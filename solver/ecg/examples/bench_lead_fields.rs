//! Prints the lead-field benchmark as JSON:
//! `cargo run --release -p cardiotwin-ecg --example bench_lead_fields -- CELLS ELECTRODES THREADS`
//! (defaults: 100000 cells, 430 electrodes, all cores).

use std::process::ExitCode;

fn arg(args: &[String], i: usize, default: usize) -> Result<usize, String> {
    match args.get(i) {
        None => Ok(default),
        Some(s) => s.parse().map_err(|e| format!("argument {i} ({s:?}): {e}")),
    }
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().collect();
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let parsed = (|| {
        Ok::<_, String>((
            arg(&args, 1, 100_000)?,
            arg(&args, 2, 430)?,
            arg(&args, 3, cores)?,
        ))
    })();
    let (cells, electrodes, threads) = match parsed {
        Ok(v) => v,
        Err(e) => {
            eprintln!("usage: bench_lead_fields [CELLS] [ELECTRODES] [THREADS]: {e}");
            return ExitCode::from(2);
        }
    };
    match cardiotwin_ecg::bench_lead_fields(cells, electrodes, threads) {
        Ok(report) => match serde_json::to_string_pretty(&report) {
            Ok(json) => {
                println!("{json}");
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("cannot serialise the report: {e}");
                ExitCode::FAILURE
            }
        },
        Err(e) => {
            eprintln!("benchmark failed: {e}");
            ExitCode::FAILURE
        }
    }
}
