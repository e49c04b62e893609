//! Golden parity: the 6-frame sequence of `shared/golden/ratrack-forward` through the port,
//! every captured tensor within the README's tolerances, every index exact.
//!
//! The golden directory is `$CARGO_MANIFEST_DIR/../shared/golden/ratrack-forward`, or
//! `$RATRACK_GOLDEN`.

use std::path::Path;

use ratrack::model::golden::{compare, default_golden_dir, format_table, GoldenSet};
use ratrack::model::{NetOptions, RatrackNet};

fn check(weights: &str, options: NetOptions) {
    let dir = default_golden_dir(Path::new(env!("CARGO_MANIFEST_DIR")));
    let set = GoldenSet::load(&dir).unwrap();
    let net = RatrackNet::from_weights(&dir.join(weights), options).unwrap();
    let run = set.run(&net).unwrap();
    let rows = compare(&set, &run).unwrap();
    println!("{weights}:\n{}", format_table(&rows));
    // 116 tensors + 8 step-3 internals + 5 cluster lists + max_id.
    assert!(rows.len() >= 130, "only {} rows compared", rows.len());
    let failed: Vec<_> = rows.iter().filter(|r| !r.pass).map(|r| format!("{} ({:.3e})", r.name, r.scaled)).collect();
    assert!(failed.is_empty(), "parity failures with {weights}: {failed:?}");
}

#[test]
fn golden_sequence_matches_every_tensor() {
    check("weights.safetensors", NetOptions::default());
}

/// The original checkpoint format (zip-pickle `state_dict`) gives the same results.
#[test]
fn golden_sequence_from_the_t7_checkpoint() {
    check("weights.t7", NetOptions::default());
}

/// Reusing the previous frame's backbone for pc2 changes no number.
#[test]
fn backbone_reuse_keeps_parity() {
    check("weights.safetensors", NetOptions { reuse_backbone: true, ..NetOptions::default() });
}
