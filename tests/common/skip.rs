//! Skipping a test whose fixture or external tool is missing, never silently.
//!
//! A test that cannot run calls [`skip_or_fail`] and returns. With `CI` set to anything
//! non-empty, or `RATRACK_REQUIRE_ALL=1`, that is a failure (the call panics). Otherwise it
//! writes `skipped: <test>: <reason>` to the terminal (past libtest's output capture, so that it
//! shows even when the test "passes") and appends the same line to the file named by
//! `RATRACK_SKIP_LOG`, from which `scripts/test` prints its summary line.
//!
//! One file for both kinds of test: the integration tests include it through
//! `tests/common/mod.rs`, the library's unit tests through `#[path]` in `src/lib.rs`.
#![allow(dead_code)]

use std::io::Write;
use std::path::Path;

/// Whether every test must run: `CI` set non-empty, or `RATRACK_REQUIRE_ALL=1`.
pub fn skips_forbidden() -> bool {
    std::env::var_os("CI").is_some_and(|v| !v.is_empty())
        || std::env::var_os("RATRACK_REQUIRE_ALL").is_some_and(|v| v == "1")
}

/// `<test binary>::<test>`: the binary's name without cargo's `-<hash>` suffix, and the name
/// libtest gives the test's thread.
pub fn current_test() -> String {
    let bin = std::env::args_os()
        .next()
        .and_then(|p| {
            Path::new(&p)
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
        })
        .map(|s| match s.rsplit_once('-') {
            Some((name, hash)) if hash.chars().all(|c| c.is_ascii_hexdigit()) => name.to_string(),
            _ => s,
        })
        .unwrap_or_else(|| "?".into());
    let thread = std::thread::current();
    format!("{bin}::{}", thread.name().unwrap_or("?"))
}

/// The calling test cannot run, because of `reason`: fails it when skips are forbidden
/// ([`skips_forbidden`]), else reports the skip. The caller returns right after.
#[track_caller]
pub fn skip_or_fail(reason: &str) {
    let test = current_test();
    if skips_forbidden() {
        panic!(
            "{test}: {reason}; a test may not be skipped when CI is set or RATRACK_REQUIRE_ALL=1"
        );
    }
    let line = format!("skipped: {test}: {reason}");
    // Straight to the file descriptor: libtest captures print!/eprint! of a passing test.
    let _ = writeln!(std::io::stderr(), "{line}");
    if let Some(log) = std::env::var_os("RATRACK_SKIP_LOG").filter(|v| !v.is_empty()) {
        let written = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log)
            .and_then(|mut f| f.write_all(format!("{line}\n").as_bytes()));
        if let Err(e) = written {
            panic!(
                "{test}: cannot record the skip in RATRACK_SKIP_LOG={}: {e}",
                Path::new(&log).display()
            );
        }
    }
}

/// The interpreter of the test-only Python venv (`RATRACK_PYTHON`, from `scripts/py-env`), or
/// a skip (see [`skip_or_fail`]) naming `what` the test checks with it.
#[track_caller]
pub fn python(what: &str) -> Option<String> {
    match std::env::var("RATRACK_PYTHON") {
        Ok(p) if !p.is_empty() => Some(p),
        _ => {
            skip_or_fail(&format!(
                "RATRACK_PYTHON not set, {what} not checked \
                 (run with RATRACK_PYTHON=$(scripts/py-env))"
            ));
            None
        }
    }
}
