//! The official VoD devkit (`vod-tudelft` 1.0.3) loads every frame vod-synth writes
//! (scripts/check_devkit.py). Needs the Python env: RATRACK_PYTHON (see TEAM.md / scripts/py-env).

use std::path::Path;
use std::process::Command;

mod common;

fn python() -> Option<String> {
    common::python("the VoD devkit")
}

fn check(py: &str, root: &Path) -> (bool, String) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/check_devkit.py");
    let out = Command::new(py)
        .arg(&script)
        .arg(root)
        .env("MPLBACKEND", "Agg")
        .output()
        .unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

#[test]
fn devkit_loads_every_synthetic_frame() {
    let Some(py) = python() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("vod");
    let st = Command::new(env!("CARGO_BIN_EXE_vod-synth"))
        .args([
            "--out",
            root.to_str().unwrap(),
            "--clips",
            "2",
            "--frames-per-clip",
            "20",
            "--seed",
            "5",
        ])
        .env("RATRACK_QUIET", "1")
        .status()
        .unwrap();
    assert!(st.success());
    let (ok, text) = check(&py, &root);
    println!("{text}");
    assert!(ok, "devkit check failed:\n{text}");
    assert!(text.contains("devkit check: 40 frames"), "{text}");

    // The check can fail: a 15-field label line breaks the devkit's FrameLabels.
    let label = root.join("lidar/training/label_2/00550.txt");
    let content = std::fs::read_to_string(&label).unwrap();
    let first = content.lines().next().expect("frame 550 has labels");
    let cut: Vec<&str> = first.split(' ').take(15).collect();
    std::fs::write(&label, content.replacen(first, &cut.join(" "), 1)).unwrap();
    let (ok, text) = check(&py, &root);
    assert!(
        !ok,
        "a 15-field label line passed the devkit check:\n{text}"
    );
}
