//! The training loop end to end on a tiny synthetic VoD set (`vod-synth` layout): the loss
//! decreases over two epochs, a run is byte-identical when repeated, and a resumed run equals
//! an uninterrupted one. Also the `ratrack-train` binary's run directory.

#![cfg(feature = "candle")]

use std::path::Path;

use ratrack::dataset::synth::{generate, SynthConfig};
use ratrack::train::config::{StageConfig, TrainConfig};
use ratrack::train::losses::Stage;
use ratrack::train::run::{resume, train, DataSource, RunLimits, RunOptions};

fn tiny_set(dir: &Path) {
    let cfg = SynthConfig {
        seed: 3,
        clips: 2,
        frames_per_clip: 4,
        ..SynthConfig::default()
    };
    generate(dir, &cfg, false).unwrap();
}

fn config(stages: Vec<StageConfig>) -> TrainConfig {
    let mut c = TrainConfig::paper();
    c.schedule.stages = stages;
    c.data.max_pairs_per_clip = 2;
    c
}

fn opts(vod: &Path, out: &Path, cfg: &TrainConfig, epochs: Option<usize>) -> RunOptions {
    RunOptions {
        source: DataSource::Vod(vod.to_path_buf()),
        out: out.to_path_buf(),
        config: cfg.clone(),
        init_weights: None,
        limits: RunLimits {
            epochs_this_run: epochs,
            ..RunLimits::default()
        },
        progress: false,
    }
}

fn steps(n: u64) -> RunLimits {
    RunLimits {
        steps_this_run: Some(n),
        ..RunLimits::default()
    }
}

fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v = Vec::new();
    for name in [
        "model.last.safetensors",
        "losses.csv",
        "epochs.csv",
        "state.json",
        "state.safetensors",
        "config.toml",
    ] {
        v.push((name.to_string(), std::fs::read(dir.join(name)).unwrap()));
    }
    v
}

#[test]
fn training_decreases_the_loss_repeats_exactly_and_resumes_exactly() {
    let tmp = tempfile::tempdir().unwrap();
    let vod = tmp.path().join("vod");
    tiny_set(&vod);

    // Two segmentation epochs: the loss decreases, and a second run gives the same bytes.
    let seg = config(vec![StageConfig {
        loss: Stage::Segmentation,
        epochs: 2,
        lr: 1e-3,
    }]);
    let a = tmp.path().join("a");
    let s = train(&opts(&vod, &a, &seg, None)).unwrap();
    assert!(s.finished);
    assert_eq!(s.epochs.len(), 2);
    assert!(
        s.epochs[0].steps > 0 && s.epochs[0].val_pairs > 0,
        "{:?}",
        s.epochs
    );
    assert!(
        s.epochs[1].loss < s.epochs[0].loss,
        "loss did not decrease: {} -> {}",
        s.epochs[0].loss,
        s.epochs[1].loss
    );
    let b = tmp.path().join("b");
    train(&opts(&vod, &b, &seg, None)).unwrap();
    assert_eq!(files(&a), files(&b), "two identical runs differ");
    assert!(
        train(&opts(&vod, &b, &seg, None)).is_err(),
        "an existing run is not overwritten"
    );

    // Two stages (segmentation, then full): interrupted after epoch 1 and resumed == uninterrupted.
    let two = config(vec![
        StageConfig {
            loss: Stage::Segmentation,
            epochs: 1,
            lr: 1e-3,
        },
        StageConfig {
            loss: Stage::Full,
            epochs: 1,
            lr: 8e-4,
        },
    ]);
    let full = tmp.path().join("full");
    let full_summary = train(&opts(&vod, &full, &two, None)).unwrap();
    let part = tmp.path().join("part");
    let s = train(&opts(&vod, &part, &two, Some(1))).unwrap();
    assert!(!s.finished);
    let after_one = std::fs::read(part.join("model.last.safetensors")).unwrap();
    let s = resume(&part, RunLimits::default(), false).unwrap();
    assert!(s.finished);
    assert_eq!(
        files(&full),
        files(&part),
        "resumed run differs from the uninterrupted one"
    );

    // Stopped inside a clip (what Ctrl-C does: finish the step, save, exit), twice, once in each
    // stage, then resumed to the end == uninterrupted.
    let mid = tmp.path().join("mid");
    let mut o = opts(&vod, &mid, &two, None);
    o.limits = steps(1);
    let s = train(&o).unwrap();
    assert!(
        !s.finished && s.mid_epoch && s.global_step == 1 && s.epochs.is_empty(),
        "{s:?}"
    );
    let st = std::fs::read_to_string(mid.join("state.json")).unwrap();
    assert!(
        st.contains("\"mid_epoch\"") && st.contains("\"pair\": 1"),
        "{st}"
    );
    let s = resume(&mid, steps(2), false).unwrap();
    assert!(
        !s.finished && s.mid_epoch && s.global_step == 3 && s.next_epoch == 1,
        "{s:?}"
    );
    let s = resume(&mid, RunLimits::default(), false).unwrap();
    assert!(s.finished && !s.mid_epoch);
    assert_eq!(
        files(&full),
        files(&mid),
        "a run resumed mid-clip differs from the uninterrupted one"
    );

    // The interrupt flag (set by the Ctrl-C / SIGTERM handler) stops after the current step.
    let intr = tmp.path().join("intr");
    let mut o = opts(&vod, &intr, &two, None);
    o.limits.interrupt = Some(std::sync::Arc::new(std::sync::atomic::AtomicBool::new(
        true,
    )));
    let s = train(&o).unwrap();
    assert!(s.mid_epoch && s.global_step == 1, "{s:?}");
    assert!(
        intr.join("model.last.safetensors").is_file() && intr.join("state.safetensors").is_file()
    );
    // The checkpoint loads in the inference port (what ratrack-replay --weights reads).
    ratrack::model::RatrackNet::from_weights(
        &full.join("model.last.safetensors"),
        Default::default(),
    )
    .unwrap();
    // The same epoch from vod2mcap logs (`--logs`) gives the same weights as from the VoD tree.
    let logs = tmp.path().join("logs");
    for split in ["train", "val"] {
        let st = std::process::Command::new(env!("CARGO_BIN_EXE_vod2mcap"))
            .args([
                "--vod",
                vod.to_str().unwrap(),
                "--split",
                split,
                "--out-dir",
                logs.to_str().unwrap(),
            ])
            .status()
            .unwrap();
        assert!(st.success());
    }
    let from_logs = tmp.path().join("from_logs");
    let mut o = opts(&vod, &from_logs, &two, Some(1));
    o.source = DataSource::Logs(logs.clone());
    train(&o).unwrap();
    assert_eq!(
        std::fs::read(from_logs.join("model.last.safetensors")).unwrap(),
        after_one,
        "training from logs differs from training on the VoD tree"
    );
    let steps = std::fs::read_to_string(full.join("losses.csv")).unwrap();
    assert!(
        steps
            .lines()
            .next()
            .unwrap()
            .starts_with("epoch,step,stage"),
        "{steps}"
    );
    assert!(steps.contains(",full,"), "{steps}");
    for f in [
        "losses.svg",
        "losses.png",
        "validation.svg",
        "validation.png",
        "report.md",
    ] {
        assert!(full.join(f).is_file(), "{f} missing");
    }
    let md = std::fs::read_to_string(full.join("report.md")).unwrap();
    assert!(md.contains("| 2 | full |"), "{md}");

    // `ratrack-train validate` on the final weights reproduces the last epoch's validation.
    let v = ratrack::train::run::validate_weights(
        &DataSource::Vod(vod.clone()),
        "val",
        &full.join("model.last.safetensors"),
        &two,
        &ratrack::eval::region::Roi::default(),
    )
    .unwrap();
    let last = full_summary.epochs.last().unwrap();
    assert_eq!(
        (v.pairs, v.precision, v.recall, v.f1),
        (
            last.val_pairs,
            last.val_precision,
            last.val_recall,
            last.val_f1
        )
    );
    // The sweep's 0.50 row is the default threshold's score; the Doppler rule counts the
    // same points; the camera's field of view keeps a part of them, and the same pairs.
    let half = v.sweep.iter().find(|r| r.threshold == 0.5).unwrap();
    assert_eq!(
        (half.precision, half.recall, half.f1),
        (v.precision, v.recall, v.f1)
    );
    let d = &v.doppler;
    assert_eq!(d.tp + d.fp + d.fn_ + d.tn, v.points);
    assert_eq!(v.roi, "none");
    let fov = ratrack::train::run::validate_weights(
        &DataSource::Vod(vod.clone()),
        "val",
        &full.join("model.last.safetensors"),
        &two,
        &ratrack::eval::region::Roi::parse(&["camera-fov".into()], 0.5).unwrap(),
    )
    .unwrap();
    assert_eq!((fov.pairs, fov.roi.as_str()), (v.pairs, "camera-fov"));
    assert!(
        0 < fov.points && fov.points < v.points,
        "{} of {}",
        fov.points,
        v.points
    );

    // The end of a run: the final weights and the classical tracker replayed on the val split
    // and evaluated (what `ratrack-train` does after the last epoch), twice with the same bytes.
    let t = ratrack::pipeline::train::finish_run(&full).unwrap();
    let labels: Vec<&str> = t.report.runs.iter().map(|r| r.label.as_str()).collect();
    assert_eq!(labels, ["ratrack", "classical"]);
    assert!(
        t.report.runs[0].result.all_counts.n_gt > 0,
        "no GT on the val clip"
    );
    let tracking_md = std::fs::read(full.join("tracking/report.md")).unwrap();
    let md = std::fs::read_to_string(full.join("report.md")).unwrap();
    assert_eq!(
        md.matches("## Tracking metrics (val split)").count(),
        1,
        "{md}"
    );
    assert!(md.contains("sAMOTA") && md.contains("classical"), "{md}");
    ratrack::pipeline::train::finish_run(&full).unwrap();
    assert_eq!(
        std::fs::read(full.join("tracking/report.md")).unwrap(),
        tracking_md,
        "not deterministic"
    );
    assert_eq!(
        std::fs::read_to_string(full.join("report.md")).unwrap(),
        md,
        "the section is replaced, not appended"
    );
}

/// Found by `tests/fuzz_parsers.rs`: a training config that cannot be read at all (missing, a
/// directory, not UTF-8) gave the bare OS error ("No such file or directory"), without the
/// file's name, from `ratrack-train --config` and from `--resume`.
#[test]
fn unreadable_config_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("missing.toml");
    let not_utf8 = dir.path().join("latin1.toml");
    std::fs::write(&not_utf8, b"[data]\nname = \"caf\xe9\"\n").unwrap();
    for p in [missing, dir.path().to_path_buf(), not_utf8] {
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_ratrack-train"))
            .arg("--config")
            .arg(&p)
            .arg("--print-config")
            .env("RATRACK_QUIET", "1")
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{}", p.display());
        assert!(
            stderr.contains(&p.display().to_string()),
            "stderr does not name {}: {stderr}",
            p.display()
        );
    }
    let run_dir = dir.path().join("run");
    std::fs::create_dir(&run_dir).unwrap();
    let err = resume(&run_dir, RunLimits::default(), false).err().unwrap();
    let msg = format!("{err:#}");
    let cfg = run_dir.join("config.toml").display().to_string();
    assert!(msg.contains(&cfg), "{msg}");
}
