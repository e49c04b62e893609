//! Golden parity: the 6-frame sequence of `shared/golden/ratrack-forward` through the port,
//! every captured tensor within the README's tolerances, every index exact.

use std::path::Path;

use ratrack::model::golden::{compare, default_golden_dir, format_table, GoldenSet};
use ratrack::model::{NetOptions, RatrackNet};

#[test]
fn golden_sequence_matches_every_tensor() {
    let dir = default_golden_dir(Path::new(env!("CARGO_MANIFEST_DIR")));
    let set = GoldenSet::load(&dir).unwrap();
    let net = RatrackNet::from_weights(&dir.join("weights.safetensors"), NetOptions::default()).unwrap();
    let run = set.run(&net).unwrap();
    let rows = compare(&set, &run).unwrap();
    println!("{}", format_table(&rows));
    assert!(rows.len() > 100, "only {} rows compared", rows.len());
    let failed: Vec<_> = rows.iter().filter(|r| !r.pass).map(|r| r.name.clone()).collect();
    assert!(failed.is_empty(), "parity failures: {failed:?}");
}
