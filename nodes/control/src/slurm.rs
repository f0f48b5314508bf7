//! A sweep as a Slurm job array: one array task per simulation, each `cardiotwin sweep FILE
//! --job I` writing its result file; `cardiotwin sweep collect` merges them afterwards.
//! [`submit`] and [`unfinished_tasks`] drive `sbatch` and `squeue`, for `sweep --slurm
//! --submit`.

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::SweepError;
use crate::spec::SweepSpec;

/// Single-quotes a path for the shell.
fn sh_quote(p: &Path) -> String {
    format!("'{}'", p.display().to_string().replace('\'', "'\\''"))
}

/// The sbatch script. `exe` and `sweep_file` should be absolute (the tasks start elsewhere);
/// `cpus` per task matches the solver's `threads`.
pub fn job_array_script(
    spec: &SweepSpec,
    exe: &Path,
    sweep_file: &Path,
    workdir: &Path,
    cpus: usize,
) -> Result<String, SweepError> {
    let n = spec.jobs().len();
    if n == 0 {
        return Err(SweepError::Spec {
            file: spec.file.clone(),
            message: "no jobs".into(),
        });
    }
    let logs = log_dir(spec, workdir);
    Ok(format!(
        "#!/bin/bash\n\
         # cardiotwin sweep {name:?}: {n} simulations, one array task each.\n\
         # Submit with `sbatch {script}`; when the array has finished, merge the results with\n\
         # `cardiotwin sweep collect {output}`. A task whose result exists already exits at once,\n\
         # so resubmitting the array only runs what is missing; a task killed by a node failure\n\
         # or `scontrol requeue` runs again (--requeue).\n\
         #SBATCH --job-name=cardiotwin-{name}\n\
         #SBATCH --array=0-{last}\n\
         #SBATCH --cpus-per-task={cpus}\n\
         #SBATCH --output={logs}/%A_%a.log\n\
         #SBATCH --requeue\n\
         set -euo pipefail\n\
         cd {workdir_q}\n\
         exec {exe_q} sweep {file_q} --job \"$SLURM_ARRAY_TASK_ID\"\n",
        name = spec.name,
        script = spec.output_dir().join("sweep.sbatch").display(),
        output = spec.output_dir().display(),
        last = n - 1,
        logs = logs.display(),
        workdir_q = sh_quote(workdir),
        exe_q = sh_quote(exe),
        file_q = sh_quote(sweep_file),
    ))
}

/// Where the array tasks' logs go. Slurm opens a task's `--output` before the script runs, so
/// this folder must exist when the array is submitted: whoever writes the script creates it.
pub fn log_dir(spec: &SweepSpec, workdir: &Path) -> PathBuf {
    workdir.join(spec.output_dir()).join("slurm")
}

fn run_tool(cmd: &mut Command, what: &str) -> Result<String, SweepError> {
    let o = cmd.output().map_err(|e| SweepError::Slurm {
        message: format!("cannot run {what}: {e} (is Slurm installed, and its client on PATH?)"),
    })?;
    if !o.status.success() {
        return Err(SweepError::Slurm {
            message: format!(
                "{what} failed ({}): {}",
                o.status,
                String::from_utf8_lossy(&o.stderr).trim()
            ),
        });
    }
    Ok(String::from_utf8_lossy(&o.stdout).into_owned())
}

/// Submits `script` with `sbatch --parsable`; the array's job id.
pub fn submit(script: &Path) -> Result<String, SweepError> {
    let out = run_tool(
        Command::new("sbatch").arg("--parsable").arg(script),
        "sbatch",
    )?;
    // "<id>" or "<id>;<cluster>".
    let id = out.trim().split(';').next().unwrap_or_default().to_string();
    if id.is_empty() || !id.chars().all(|c| c.is_ascii_digit()) {
        return Err(SweepError::Slurm {
            message: format!("sbatch printed {:?}, not a job id", out.trim()),
        });
    }
    Ok(id)
}

/// Checks `script` with `sbatch --test-only` (nothing is submitted).
pub fn test_only(script: &Path) -> Result<(), SweepError> {
    run_tool(
        Command::new("sbatch").arg("--test-only").arg(script),
        "sbatch --test-only",
    )
    .map(drop)
}

/// How many tasks of array `job_id` are still pending, running or requeued (0 once Slurm has
/// forgotten the array or every task has ended).
pub fn unfinished_tasks(job_id: &str) -> Result<usize, SweepError> {
    let o = Command::new("squeue")
        .args(["-h", "-r", "-j", job_id, "-o", "%T"])
        .env_remove("SQUEUE_FORMAT")
        .output()
        .map_err(|e| SweepError::Slurm {
            message: format!(
                "cannot run squeue: {e} (is Slurm installed, and its client on PATH?)"
            ),
        })?;
    let stderr = String::from_utf8_lossy(&o.stderr);
    if !o.status.success() {
        // An array whose every task ended and was purged is no longer known.
        if stderr.contains("Invalid job id") {
            return Ok(0);
        }
        return Err(SweepError::Slurm {
            message: format!("squeue failed ({}): {}", o.status, stderr.trim()),
        });
    }
    Ok(String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(str::trim)
        .filter(|s| {
            !s.is_empty() && !matches!(*s, "COMPLETED" | "FAILED" | "CANCELLED" | "TIMEOUT")
        })
        .count())
}
