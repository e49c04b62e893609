//! The training loop end to end on a tiny synthetic VoD set (`vod-synth` layout): the loss
//! decreases over two epochs, a run is byte-identical when repeated, and a resumed run equals
//! an uninterrupted one. Also the `ratrack-train` binary's run directory.

#![cfg(feature = "candle")]

use std::path::Path;

use ratrack::dataset::synth::{generate, SynthConfig};
use ratrack::train::config::{StageConfig, TrainConfig};
use ratrack::train::losses::Stage;
use ratrack::train::run::{resume, train, DataSource, RunOptions};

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
        epochs_this_run: epochs,
        progress: false,
    }
}

fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v = Vec::new();
    for name in ["model.last.safetensors", "losses.csv", "epochs.csv", "state.json", "state.safetensors", "config.toml"] {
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
    let seg = config(vec![StageConfig { loss: Stage::Segmentation, epochs: 2, lr: 1e-3 }]);
    let a = tmp.path().join("a");
    let s = train(&opts(&vod, &a, &seg, None)).unwrap();
    assert!(s.finished);
    assert_eq!(s.epochs.len(), 2);
    assert!(s.epochs[0].steps > 0 && s.epochs[0].val_pairs > 0, "{:?}", s.epochs);
    assert!(
        s.epochs[1].loss < s.epochs[0].loss,
        "loss did not decrease: {} -> {}",
        s.epochs[0].loss,
        s.epochs[1].loss
    );
    let b = tmp.path().join("b");
    train(&opts(&vod, &b, &seg, None)).unwrap();
    assert_eq!(files(&a), files(&b), "two identical runs differ");
    assert!(train(&opts(&vod, &b, &seg, None)).is_err(), "an existing run is not overwritten");

    // Two stages (segmentation, then full): interrupted after epoch 1 and resumed == uninterrupted.
    let two = config(vec![
        StageConfig { loss: Stage::Segmentation, epochs: 1, lr: 1e-3 },
        StageConfig { loss: Stage::Full, epochs: 1, lr: 8e-4 },
    ]);
    let full = tmp.path().join("full");
    train(&opts(&vod, &full, &two, None)).unwrap();
    let part = tmp.path().join("part");
    let s = train(&opts(&vod, &part, &two, Some(1))).unwrap();
    assert!(!s.finished);
    let after_one = std::fs::read(part.join("model.last.safetensors")).unwrap();
    let s = resume(&part, None, false).unwrap();
    assert!(s.finished);
    assert_eq!(files(&full), files(&part), "resumed run differs from the uninterrupted one");
    // The checkpoint loads in the inference port (what ratrack-replay --weights reads).
    ratrack::model::RatrackNet::from_weights(&full.join("model.last.safetensors"), Default::default()).unwrap();
    // The same epoch from vod2mcap logs (`--logs`) gives the same weights as from the VoD tree.
    let logs = tmp.path().join("logs");
    for split in ["train", "val"] {
        let st = std::process::Command::new(env!("CARGO_BIN_EXE_vod2mcap"))
            .args(["--vod", vod.to_str().unwrap(), "--split", split, "--out-dir", logs.to_str().unwrap()])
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
    assert!(steps.lines().next().unwrap().starts_with("epoch,step,stage"), "{steps}");
    assert!(steps.contains(",full,"), "{steps}");
    for f in ["losses.svg", "losses.png", "validation.svg", "validation.png", "report.md"] {
        assert!(full.join(f).is_file(), "{f} missing");
    }
    let md = std::fs::read_to_string(full.join("report.md")).unwrap();
    assert!(md.contains("| 2 | full |"), "{md}");
}
