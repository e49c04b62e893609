//! The trained model in `datasets/models/ratrack-synth` (what the demo's `ratrack-net` run
//! replays: the mean of its last two runs) loads in the inference port with every Track4D key,
//! and its run files agree with it.

#![cfg(feature = "candle")]

use std::path::Path;

use ratrack::model::arch::Architecture;
use ratrack::model::weights::WeightStore;

#[test]
fn shipped_model_loads_with_every_key_and_its_run_files_are_complete() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets/models/ratrack-synth");
    let w = dir.join("model.safetensors");
    let store = WeightStore::load(&w).unwrap();
    assert!(
        store.check(&Architecture::track4d()).is_ok(),
        "not a complete Track4D state dict"
    );
    ratrack::model::RatrackNet::from_weights(&w, Default::default()).unwrap();
    // Trained, not initialised: BatchNorm buffers have moved and counted the training steps.
    let nbt = store
        .tensor("pn_head.sa1.mlps.0.layer0.bn.bn.num_batches_tracked")
        .unwrap();
    assert!(
        nbt.to_scalar::<i64>().unwrap() > 1000,
        "num_batches_tracked {nbt}"
    );
    // The last run's config parses, and epochs.csv has one row per planned epoch.
    let cfg = ratrack::train::config::TrainConfig::from_toml(
        &std::fs::read_to_string(dir.join("config.toml")).unwrap(),
    )
    .unwrap();
    // scripts/demo replays it with this config's [model] table (--model-config), so that it
    // runs as it was trained: `ratrack-net`, its warped-centroid run, its two runs with the
    // tracker aids and `classical-net-seg`.
    assert_eq!(
        cfg.model.input_velocity,
        ratrack::model::InputVelocity::Compensated
    );
    let demo = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/demo"))
        .unwrap();
    assert!(demo.contains("model_config=datasets/models/ratrack-synth/config.toml"));
    assert_eq!(
        demo.matches("--model-config \"$model_config\"").count(),
        5,
        "{demo}"
    );
    let epochs = std::fs::read_to_string(dir.join("epochs.csv")).unwrap();
    assert_eq!(epochs.lines().count() - 1, cfg.total_epochs(), "{epochs}");
    for f in [
        "losses.csv",
        "report.md",
        "tracking/report.md",
        "tracking/summary.csv",
        "stage1/config.toml",
        "stage1/epochs.csv",
        "stage1/losses.csv",
        "run2/config.toml",
        "run2/epochs.csv",
        "run3/config.toml",
        "run3/epochs.csv",
        "run4/config.toml",
        "run4/epochs.csv",
        "run4/losses.csv",
        "average.md",
    ] {
        assert!(dir.join(f).is_file(), "{f} missing");
    }
}
