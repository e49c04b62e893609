//! Helpers shared by the integration tests: the golden forward set in
//! `tests/fixtures/ratrack-forward` (the weights as PyTorch wrote them, `weights.t7`, and a
//! safetensors copy derived from it) and the skip rule ([`skip`]).
#![allow(dead_code)]

pub mod skip;

use std::path::PathBuf;

#[allow(unused_imports)]
pub use skip::{python, skip_or_fail};

/// The golden forward set: `tests/fixtures/ratrack-forward`.
pub fn forward_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/ratrack-forward")
}

/// The golden weights as `torch.save(net.state_dict())` wrote them.
pub fn golden_t7() -> PathBuf {
    forward_dir().join("weights.t7")
}

/// The golden weights as safetensors, written once per test binary from [`golden_t7`] into
/// cargo's per-target scratch directory (the repository keeps only the `.t7`).
#[cfg(feature = "candle")]
pub fn golden_st() -> PathBuf {
    use std::sync::OnceLock;
    static PATH: OnceLock<PathBuf> = OnceLock::new();
    PATH.get_or_init(|| {
        let t7 = golden_t7();
        let store = ratrack::model::weights::WeightStore::load(&t7)
            .unwrap_or_else(|e| panic!("golden weights: {e}"));
        let bytes = store.to_safetensors_bytes().unwrap();
        let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("ratrack-forward");
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("weights.safetensors");
        // Test binaries run in parallel: each writes its own temporary, renamed into place.
        if std::fs::read(&path).ok().as_deref() != Some(&bytes[..]) {
            let mut tmp = tempfile::NamedTempFile::new_in(&dir).unwrap();
            std::io::Write::write_all(&mut tmp, &bytes).unwrap();
            tmp.persist(&path).unwrap();
        }
        path
    })
    .clone()
}

/// Run a binary (quietly) and fail the test with its stderr unless it succeeds.
pub fn run_ok<S: AsRef<std::ffi::OsStr> + std::fmt::Debug>(exe: &str, args: &[S]) {
    let o = std::process::Command::new(exe)
        .args(args)
        .env("RATRACK_QUIET", "1")
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "{exe} {args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// A synthetic VoD root `dir/vod` (`vod-synth --seed SEED --clips CLIPS --frames-per-clip
/// FRAMES`) and the log of its first clip, `dir/clip.mcap` (`vod2mcap --frames 0..99999`), made
/// by the real binaries. Panics with the tool's stderr if either fails.
pub fn synthetic_clip(
    dir: &std::path::Path,
    seed: u32,
    clips: u32,
    frames: u32,
) -> (PathBuf, PathBuf) {
    let vod = dir.join("vod");
    let log = dir.join("clip.mcap");
    for (exe, args) in [
        (
            env!("CARGO_BIN_EXE_vod-synth"),
            vec![
                "--out".to_string(),
                vod.display().to_string(),
                "--seed".into(),
                seed.to_string(),
                "--clips".into(),
                clips.to_string(),
                "--frames-per-clip".into(),
                frames.to_string(),
            ],
        ),
        (
            env!("CARGO_BIN_EXE_vod2mcap"),
            vec![
                "--vod".to_string(),
                vod.display().to_string(),
                "--frames".into(),
                "0..99999".into(),
                "--out".into(),
                log.display().to_string(),
            ],
        ),
    ] {
        run_ok(exe, &args);
    }
    (vod, log)
}
