//! The Python interpreter of the benchmarks' baselines, and running a baseline script.
//!
//! Baselines that need third-party packages (py-motmetrics, scikit-learn, NumPy) use the bench
//! venv made by `scripts/py-env --bench` (`~/.cache/ratrack/venv-bench`, pinned in
//! `scripts/py-bench-requirements.txt`); `RATRACK_BENCH_PYTHON` overrides it. Without it they
//! fall back to `RATRACK_PYTHON`, then `python3`. A missing interpreter or package is reported
//! by the benchmark ("baseline not run: ...") and the rest of the benchmark still runs.

// Each bench uses the part it needs.
#![allow(dead_code)]

use std::path::PathBuf;
use std::process::{Command, Output};
use std::time::Instant;

/// The interpreter for baselines with third-party packages, and where the choice came from.
pub fn bench_python() -> (String, &'static str) {
    if let Ok(p) = std::env::var("RATRACK_BENCH_PYTHON") {
        return (p, "RATRACK_BENCH_PYTHON");
    }
    if let Some(home) = std::env::var_os("HOME") {
        let p = PathBuf::from(home).join(".cache/ratrack/venv-bench/bin/python");
        if p.is_file() {
            return (p.display().to_string(), "the bench venv");
        }
    }
    if let Ok(p) = std::env::var("RATRACK_PYTHON") {
        return (p, "RATRACK_PYTHON (no bench venv)");
    }
    ("python3".into(), "default (no bench venv)")
}

/// `Err(reason)` unless `py` imports every module in `modules`.
pub fn check_imports(py: &str, modules: &[&str]) -> Result<(), String> {
    let code = format!("import {}", modules.join(", "));
    match Command::new(py).args(["-c", &code]).output() {
        Err(e) => Err(format!("cannot start {py}: {e}")),
        Ok(o) if o.status.success() => Ok(()),
        Ok(o) => {
            let err = String::from_utf8_lossy(&o.stderr);
            let last = err.lines().last().unwrap_or("import failed").trim();
            Err(format!("{py} cannot `{code}`: {last}"))
        }
    }
}

/// How to get the packages, for the "not run" message.
pub const HOW_TO_INSTALL: &str =
    "create the bench venv with `scripts/py-env --bench` (or point RATRACK_BENCH_PYTHON at an interpreter that has them)";

/// Run `py script args...`; `Ok((output, wall seconds))` when it exits 0.
pub fn run_script(py: &str, script: &str, args: &[String]) -> Result<(Output, f64), String> {
    let t = Instant::now();
    match Command::new(py).arg(script).args(args).output() {
        Err(e) => Err(format!("cannot start {py}: {e}")),
        Ok(o) if o.status.success() => Ok((o, t.elapsed().as_secs_f64())),
        Ok(o) => Err(format!(
            "{script} failed ({}): {}",
            o.status,
            String::from_utf8_lossy(&o.stderr).trim()
        )),
    }
}

/// The `PREFIX: 1.234 s` time a script prints on stderr.
pub fn inner_seconds(out: &Output, prefix: &str) -> Option<f64> {
    String::from_utf8_lossy(&out.stderr)
        .lines()
        .find_map(|l| l.strip_prefix(prefix))
        .and_then(|l| l.trim().trim_end_matches(" s").parse().ok())
}
