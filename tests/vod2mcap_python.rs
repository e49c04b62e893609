//! The converted logs read with the official Python `mcap` client (points equal the .bin
//! bytes, channels, schemas, counts) and import into Rerun as points and transforms
//! (scripts/check_mcap.py). Runs with the interpreter in RATRACK_PYTHON (scripts/py-env).

mod vod2mcap_fixture;

use std::path::PathBuf;
use std::process::Command;

use vod2mcap_fixture::*;

mod common;

fn python() -> Option<String> {
    common::python("the Python mcap client and Rerun's importer")
}

fn script() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scripts/check_mcap.py")
}

#[test]
fn python_mcap_reads_the_log_and_rerun_imports_it() {
    let Some(py) = python() else { return };
    let dir = tempfile::tempdir().unwrap();
    let vod = write_vod(dir.path());
    let out = dir.path().join("logs");
    let o = vod2mcap(&[
        "--vod",
        s(&vod.root),
        "--split",
        "val",
        "--split",
        "val",
        "--out-dir",
        s(&out),
    ]);
    // --split is single-valued: clap rejects the repeat; use --clip for several clips.
    assert_eq!(o.status.code(), Some(2));
    let o = vod2mcap(&[
        "--vod",
        s(&vod.root),
        "--clip",
        "clip_b",
        "--clip",
        "clip_t",
        "--out-dir",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    if let Ok(keep) = std::env::var("RATRACK_KEEP_LOG") {
        std::fs::copy(out.join("clip_b.mcap"), keep).unwrap();
    }
    for (name, with_rerun) in [("clip_b", true), ("clip_t", false)] {
        let log = out.join(format!("{name}.mcap"));
        let mut cmd = Command::new(&py);
        // The log records the dataset's name, not its path: say where the source is.
        cmd.arg(script()).arg(&log).arg("--vod").arg(&vod.root);
        if with_rerun {
            cmd.arg("--rerun");
        }
        let o = cmd.env("XDG_CONFIG_HOME", dir.path()).output().unwrap();
        let text = format!("{}{}", stdout(&o), stderr(&o));
        assert!(
            o.status.success(),
            "check_mcap.py failed on {name}:\n{text}"
        );
        println!("{text}");
        assert!(text.contains("points equal the .bin bytes"), "{text}");
        if with_rerun {
            assert!(text.contains("Points3D and Transform3D"), "{text}");
        }
    }
}

#[test]
fn python_check_fails_when_points_differ_from_the_source() {
    let Some(py) = python() else { return };
    let dir = tempfile::tempdir().unwrap();
    let vod = write_vod(dir.path());
    let log = dir.path().join("a.mcap");
    let o = vod2mcap(&["--vod", s(&vod.root), "--clip", "clip_a", "--out", s(&log)]);
    assert!(o.status.success(), "{}", stderr(&o));
    // Change one source float after conversion: the check must notice.
    let bin = vod.radar_bin(5);
    let mut b = std::fs::read(&bin).unwrap();
    b[0] ^= 1;
    std::fs::write(&bin, b).unwrap();
    let o = Command::new(&py)
        .arg(script())
        .arg(&log)
        .arg("--vod")
        .arg(&vod.root)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1), "{}{}", stdout(&o), stderr(&o));
    assert!(stderr(&o).contains("00005.bin"), "{}", stderr(&o));
}
