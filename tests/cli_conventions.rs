//! One command-line convention for every binary (README "Exit codes"): 0 success, 1 runtime
//! failure, 2 usage or bad input; `--quiet` and `--verbose` everywhere; an error printed once.

use std::path::Path;
use std::process::{Command, Output};

mod common;

const VOD2MCAP: &str = env!("CARGO_BIN_EXE_vod2mcap");
const SYNTH: &str = env!("CARGO_BIN_EXE_vod-synth");
const REPLAY: &str = env!("CARGO_BIN_EXE_ratrack-replay");
const EVAL: &str = env!("CARGO_BIN_EXE_ratrack-eval");

/// Every binary this build has.
fn binaries() -> Vec<&'static str> {
    #[allow(unused_mut)]
    let mut v = vec![VOD2MCAP, SYNTH, REPLAY, EVAL];
    #[cfg(feature = "candle")]
    {
        v.push(env!("CARGO_BIN_EXE_ratrack-model"));
        v.push(env!("CARGO_BIN_EXE_ratrack-train"));
    }
    v
}

fn run(bin: &str, args: &[&str]) -> Output {
    Command::new(bin)
        .args(args)
        .env_remove("RATRACK_QUIET")
        .output()
        .unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn every_tool_has_quiet_and_verbose() {
    for bin in binaries() {
        let o = run(bin, &["--help"]);
        assert!(o.status.success(), "{bin} --help");
        let help = String::from_utf8_lossy(&o.stdout);
        for flag in ["--quiet", "--verbose"] {
            assert!(help.contains(flag), "{bin} --help lacks {flag}:\n{help}");
        }
        // Both at once is a usage error.
        let o = run(bin, &["--quiet", "--verbose"]);
        assert_eq!(o.status.code(), Some(2), "{bin}: {}", stderr(&o));
    }
}

#[test]
fn an_unknown_flag_is_exit_2() {
    for bin in binaries() {
        let o = run(bin, &["--no-such-flag"]);
        assert_eq!(o.status.code(), Some(2), "{bin}: {}", stderr(&o));
    }
}

/// A missing input is bad input (exit 2), named, and its OS error text printed once.
#[test]
fn a_missing_input_is_exit_2_and_printed_once() {
    let dir = tempfile::tempdir().unwrap();
    let nope = dir.path().join("nope");
    let n = nope.to_str().unwrap();
    let out = dir.path().join("out.mcap");
    let o_ = out.to_str().unwrap();
    #[allow(unused_mut)]
    let mut cases: Vec<(&str, Vec<&str>)> = vec![
        (VOD2MCAP, vec!["--inspect", n]),
        (VOD2MCAP, vec!["--vod", n, "--list"]),
        (REPLAY, vec![n, "--out", o_]),
        (EVAL, vec!["--gt", n]),
    ];
    #[cfg(feature = "candle")]
    {
        cases.push((env!("CARGO_BIN_EXE_ratrack-model"), vec!["inspect", n]));
        cases.push((
            env!("CARGO_BIN_EXE_ratrack-train"),
            vec!["validate", "--weights", n, "--logs", n],
        ));
    }
    for (bin, args) in cases {
        let o = run(bin, &args);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{bin} {args:?}: {err}");
        assert!(
            err.contains(n),
            "{bin} {args:?} does not name the input: {err}"
        );
        assert_eq!(err.matches("error:").count(), 1, "{bin} {args:?}: {err}");
        assert!(
            err.matches("No such file or directory").count() <= 1,
            "{bin} {args:?}: OS error text doubled: {err}"
        );
        assert!(!err.contains("panicked"), "{err}");
        assert!(!out.exists());
    }
}

/// An output that cannot be written is a runtime failure (exit 1).
#[test]
fn an_unwritable_output_is_exit_1() {
    let dir = tempfile::tempdir().unwrap();
    // A regular file where a directory is needed: nothing can be created below it.
    let blocker = dir.path().join("blocker");
    std::fs::write(&blocker, b"x").unwrap();
    let o = run(
        SYNTH,
        &[
            "--out",
            blocker.join("vod").to_str().unwrap(),
            "--clips",
            "1",
            "--frames-per-clip",
            "3",
        ],
    );
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert_eq!(stderr(&o).matches("error:").count(), 1, "{}", stderr(&o));
}

/// A synthetic log, and `vod2mcap --quiet` on it prints nothing but warnings.
fn synthetic_log(dir: &Path) -> std::path::PathBuf {
    let (vod, log) = common::synthetic_clip(dir, 0, 1, 6);
    let again = dir.join("again.mcap");
    let o = run(
        VOD2MCAP,
        &[
            "--vod",
            vod.to_str().unwrap(),
            "--frames",
            "0..99999",
            "--out",
            again.to_str().unwrap(),
            "--quiet",
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    // --quiet keeps warnings (here: the frames of the range outside the clip) and nothing else.
    let err = stderr(&o);
    assert!(
        err.lines().all(|l| l.starts_with("warning:")),
        "--quiet: {err}"
    );
    log
}

#[test]
fn quiet_silences_stderr_and_verbose_adds_details() {
    let dir = tempfile::tempdir().unwrap();
    let log = synthetic_log(dir.path());
    let out = dir.path().join("r.mcap");
    let args = |extra: &'static str| {
        let mut v = vec![
            log.to_str().unwrap().to_string(),
            "--out".into(),
            out.to_str().unwrap().to_string(),
        ];
        if !extra.is_empty() {
            v.push(extra.into());
        }
        v
    };
    let call = |extra| {
        let a = args(extra);
        let a: Vec<&str> = a.iter().map(|s| s.as_str()).collect();
        run(REPLAY, &a)
    };
    let normal = call("");
    assert!(normal.status.success(), "{}", stderr(&normal));
    assert!(stderr(&normal).contains("frames"), "{}", stderr(&normal));
    let quiet = call("--quiet");
    assert!(quiet.status.success());
    assert!(stderr(&quiet).is_empty(), "--quiet: {}", stderr(&quiet));
    let verbose = call("--verbose");
    assert!(verbose.status.success());
    assert!(
        stderr(&verbose).contains("tracker configuration")
            && stderr(&verbose).contains("[clustering]"),
        "--verbose: {}",
        stderr(&verbose)
    );
    // The environment alias.
    let o = Command::new(REPLAY)
        .args(args(""))
        .env("RATRACK_QUIET", "1")
        .output()
        .unwrap();
    assert!(o.status.success() && o.stderr.is_empty(), "{}", stderr(&o));
    // The output itself does not depend on the verbosity.
    let _ = call("");
    let a = std::fs::read(&out).unwrap();
    let _ = call("--verbose");
    assert_eq!(a, std::fs::read(&out).unwrap());
}
