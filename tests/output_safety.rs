//! Outputs never land on an input or on each other, strings from files never become paths
//! outside the output, a results directory is written as a whole, and Ctrl-C leaves nothing.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

mod common;

const VOD2MCAP: &str = env!("CARGO_BIN_EXE_vod2mcap");
const REPLAY: &str = env!("CARGO_BIN_EXE_ratrack-replay");
const EVAL: &str = env!("CARGO_BIN_EXE_ratrack-eval");

fn run(bin: &str, args: &[&str]) -> Output {
    Command::new(bin).args(args).output().unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A synthetic VoD root with one clip of `frames` frames, and its log.
fn dataset(dir: &Path, frames: u32) -> (PathBuf, PathBuf) {
    common::synthetic_clip(dir, 0, 1, frames)
}

/// Every file under `dir`, relative.
fn files(dir: &Path) -> Vec<String> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push(p.strip_prefix(dir).unwrap().display().to_string());
            }
        }
    }
    out.sort();
    out
}

#[test]
fn an_output_that_resolves_to_an_input_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let (vod, log) = dataset(dir.path(), 4);
    let before = std::fs::read(&log).unwrap();
    std::fs::create_dir(dir.path().join("sub")).unwrap();
    let dotted = dir.path().join("sub/../clip.mcap");
    let link = dir.path().join("link.mcap");
    std::os::unix::fs::symlink(&log, &link).unwrap();
    for out in [&dotted, &link] {
        let o = run(REPLAY, &[s(&log), "--out", s(out)]);
        assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
        assert!(stderr(&o).contains("is the input"), "{}", stderr(&o));
    }
    assert_eq!(
        std::fs::read(&log).unwrap(),
        before,
        "the input was touched"
    );

    // Two outputs of one run on the same path.
    let x = dir.path().join("x.out");
    let o = run(REPLAY, &[s(&log), "--out", s(&x), "--rerun", s(&x)]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("same path"), "{}", stderr(&o));
    assert!(!x.exists());

    // vod2mcap onto a file of the dataset.
    let velodyne = vod.join("radar/training/velodyne");
    let bin = velodyne.join(&files(&velodyne)[0]);
    let before = std::fs::read(&bin).unwrap();
    let o = run(
        VOD2MCAP,
        &["--vod", s(&vod), "--frames", "0..99999", "--out", s(&bin)],
    );
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert_eq!(std::fs::read(&bin).unwrap(), before);

    // An evaluation report into the directory that holds its ground truth.
    let o = run(EVAL, &["--gt", s(&log), "--out", s(dir.path())]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("holds the input"), "{}", stderr(&o));
}

#[test]
fn a_clip_name_that_is_not_a_file_name_is_refused_by_line() {
    let dir = tempfile::tempdir().unwrap();
    let (vod, _) = dataset(dir.path(), 3);
    let table = vod.join("ratrack_clips.csv");
    let text = std::fs::read_to_string(&table).unwrap();
    let name = text
        .lines()
        .nth(1)
        .unwrap()
        .split(',')
        .next()
        .unwrap()
        .to_string();
    std::fs::write(&table, text.replacen(&name, "../../escape", 1)).unwrap();
    let out = dir.path().join("logs");
    let o = run(
        VOD2MCAP,
        &[
            "--vod",
            s(&vod),
            "--frames",
            "0..99999",
            "--out-dir",
            s(&out),
        ],
    );
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("ratrack_clips.csv:2") && err.contains("clip name"),
        "{err}"
    );
    assert!(!out.exists() && !dir.path().join("escape.mcap").exists());
}

#[test]
fn a_results_directory_is_replaced_whole_and_never_merged() {
    let dir = tempfile::tempdir().unwrap();
    let (_, log) = dataset(dir.path(), 5);
    let results = dir.path().join("results");
    let o = run(REPLAY, &[s(&log), "--results", s(&results)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let first = files(&results);
    let clip_dir = results.join(first[0].split('/').next().unwrap());
    assert!(clip_dir.is_dir(), "{first:?}");
    // A stale frame from an earlier, longer run is not merged into the new one.
    std::fs::write(clip_dir.join("99999.txt"), "").unwrap();
    let o = run(REPLAY, &[s(&log), "--results", s(&results)]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(
        files(&results),
        first,
        "stale frame kept or temporaries left"
    );
    // A directory that holds something else is not replaced.
    std::fs::write(clip_dir.join("notes.md"), "mine").unwrap();
    let o = run(REPLAY, &[s(&log), "--results", s(&results)]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("notes.md"), "{}", stderr(&o));
    assert_eq!(
        std::fs::read_to_string(clip_dir.join("notes.md")).unwrap(),
        "mine"
    );
    assert!(
        !files(&results).iter().any(|f| f.contains(".partial.")),
        "{:?}",
        files(&results)
    );
}

/// Ctrl-C during a replay: exit 130, and neither outputs nor temporaries are left.
#[cfg(all(feature = "candle", feature = "rerun"))]
#[test]
fn an_interrupted_replay_leaves_nothing() {
    let dir = tempfile::tempdir().unwrap();
    // The network is slow enough in a debug build to be caught mid-run.
    let (_, log) = dataset(dir.path(), 60);
    let weights = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("datasets/models/ratrack-synth/model.safetensors");
    let outdir = dir.path().join("outs");
    std::fs::create_dir(&outdir).unwrap();
    let (out, rrd, results) = (
        outdir.join("o.mcap"),
        outdir.join("o.rrd"),
        outdir.join("results"),
    );
    let mut child = Command::new(REPLAY)
        .args([
            s(&log),
            "--tracker",
            "ratrack",
            "--weights",
            s(&weights),
            "--out",
            s(&out),
            "--rerun",
            s(&rrd),
            "--results",
            s(&results),
        ])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Wait until frames are being written into the staging directory.
    let t0 = std::time::Instant::now();
    let staged = || {
        std::fs::read_dir(&results).ok().is_some_and(|rd| {
            rd.filter_map(|e| e.ok())
                .any(|e| std::fs::read_dir(e.path()).is_ok_and(|mut d| d.next().is_some()))
        })
    };
    while !staged() {
        assert!(
            child.try_wait().unwrap().is_none(),
            "the replay ended before it could be interrupted"
        );
        assert!(t0.elapsed().as_secs() < 120, "no frame staged in 120 s");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let k = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(k.success());
    let o = child.wait_with_output().unwrap();
    assert_eq!(o.status.code(), Some(130), "{}", stderr(&o));
    let left: Vec<String> = files(&outdir);
    assert!(left.is_empty(), "left behind: {left:?}");
}
