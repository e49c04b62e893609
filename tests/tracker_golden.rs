//! The reusable RaTrack pieces against the original code's golden outputs
//! (`tests/fixtures/ratrack-forward`, produced with scikit-learn 1.9.1 and torch):
//! DBSCAN(1.5, 2) labels on the exact 8-d feature arrays, `log_optimal_transport(aff, 0.9,
//! 500)`, the mutual-argmax `indices1`, and the ids / confidences / `max_id` of RaTrack's
//! track rules over the 5-step sequence.

#![cfg(feature = "candle")]

use std::collections::HashMap;
use std::path::PathBuf;

use candle_core::{Device, Tensor};
use nalgebra::DMatrix;
use ratrack::tracker::dbscan::{clusters_from_labels, Dbscan};
use ratrack::tracker::management::{Detection, RatrackManager, TrackManager};
use ratrack::tracker::sinkhorn::{log_optimal_transport, mutual_best, SinkhornMatcher};
use ratrack::tracker::Matcher;

fn golden_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/ratrack-forward")
}

struct Golden {
    t: HashMap<String, Tensor>,
    json: serde_json::Value,
}

impl Golden {
    fn load() -> Self {
        let dir = golden_dir();
        let t = candle_core::safetensors::load(dir.join("expected.safetensors"), &Device::Cpu)
            .unwrap_or_else(|e| panic!("{}: {e}", dir.join("expected.safetensors").display()));
        // Python's json writes Infinity/NaN, which are not JSON: blank them out.
        let text = std::fs::read_to_string(dir.join("expected.json")).unwrap();
        let text = text
            .replace("-Infinity", "null")
            .replace("Infinity", "null")
            .replace("NaN", "null");
        let json: serde_json::Value = serde_json::from_str(&text).unwrap();
        Self { t, json }
    }
    fn get(&self, k: &str) -> &Tensor {
        self.t
            .get(k)
            .unwrap_or_else(|| panic!("missing tensor {k}"))
    }
    fn i64s(&self, k: &str) -> Vec<i64> {
        self.get(k).to_vec1::<i64>().unwrap()
    }
    fn f32s(&self, k: &str) -> Vec<f32> {
        self.get(k).to_vec1::<f32>().unwrap()
    }
    fn mat(&self, k: &str) -> DMatrix<f64> {
        let v = self.get(k).to_vec2::<f32>().unwrap();
        DMatrix::from_fn(v.len(), v[0].len(), |i, j| v[i][j] as f64)
    }
    fn clusters(&self, step: usize) -> Vec<Vec<usize>> {
        let s = &self.json["steps"][step - 1]["clusters"];
        s.as_array()
            .unwrap()
            .iter()
            .map(|c| {
                c.as_array()
                    .unwrap()
                    .iter()
                    .map(|x| x.as_u64().unwrap() as usize)
                    .collect()
            })
            .collect()
    }
}

#[test]
fn dbscan_matches_sklearn_on_ratrack_features() {
    let g = Golden::load();
    let db = Dbscan::new(1.5, 2).unwrap();
    for k in 1..=5 {
        let f = g
            .get(&format!("frame{k}.dbscan_features"))
            .to_vec2::<f32>()
            .unwrap();
        let feats: Vec<[f64; 8]> = f
            .iter()
            .map(|r| std::array::from_fn(|c| r[c] as f64))
            .collect();
        let want = g.i64s(&format!("frame{k}.dbscan_labels"));
        let got = db.fit(&feats).unwrap();
        let got_l: Vec<i64> = got.labels.iter().map(|&l| l as i64).collect();
        assert_eq!(got_l, want, "frame {k} labels");
        // Clusters mapped back to frame point indices equal the golden object lists.
        let moving = g.i64s(&format!("frame{k}.moving_idx"));
        let clusters: Vec<Vec<usize>> = clusters_from_labels(&got.labels, got.n_clusters)
            .into_iter()
            .map(|c| c.into_iter().map(|i| moving[i] as usize).collect())
            .collect();
        assert_eq!(clusters, g.clusters(k), "frame {k} clusters");
    }
}

#[test]
fn sinkhorn_and_mutual_best_match_ratrack() {
    let g = Golden::load();
    for k in 2..=5 {
        let aff = g.mat(&format!("frame{k}.aff_mat"));
        let want = g.mat(&format!("frame{k}.sinkhorn"));
        let got = log_optimal_transport(&aff, 0.9, 500);
        assert_eq!(got.shape(), want.shape());
        let err = (&got - &want).abs().max();
        assert!(err < 1e-4, "frame {k}: sinkhorn max |Δ| = {err}");
        let (m, n) = aff.shape();
        let idx: Vec<i64> = mutual_best(&got, m, n)
            .into_iter()
            .map(|x| x.map_or(-1, |i| i as i64))
            .collect();
        assert_eq!(
            idx,
            g.i64s(&format!("frame{k}.indices1")),
            "frame {k} indices1"
        );
        let gated: Vec<i64> = SinkhornMatcher::RATRACK
            .match_affinity(&aff)
            .into_iter()
            .map(|x| x.map_or(-1, |i| i as i64))
            .collect();
        assert_eq!(gated, idx, "the 0.01 gate never fires in this set");
    }
}

#[test]
fn ratrack_track_rules_reproduce_ids_and_confidences() {
    let g = Golden::load();
    let mut mgr = RatrackManager::new();
    for k in 1..=5 {
        let dets: Vec<Detection> = g
            .clusters(k)
            .into_iter()
            .map(|points| Detection {
                points,
                ..Default::default()
            })
            .collect();
        mgr.begin_frame(None, 0.1);
        let m = mgr.tracks().len();
        let aff = if k == 1 {
            DMatrix::zeros(0, dets.len())
        } else {
            g.mat(&format!("frame{k}.aff_mat"))
        };
        assert_eq!(
            aff.shape(),
            (m, dets.len()),
            "frame {k}: rows = previous objects"
        );
        let prev_ids: Vec<u64> = mgr.tracks().iter().map(|t| t.id).collect();
        if let Some(p) = g.json["steps"][k - 1]["prev_track_ids"].as_array() {
            let want: Vec<u64> = p.iter().map(|x| x.as_u64().unwrap()).collect();
            assert_eq!(prev_ids, want, "frame {k}: previous object order");
        }
        let matches = SinkhornMatcher::RATRACK.match_affinity(&aff);
        let out = mgr.update(dets, &matches, &aff);
        let ids: Vec<i64> = out.iter().map(|t| t.id as i64).collect();
        assert_eq!(ids, g.i64s(&format!("frame{k}.track_ids")), "frame {k} ids");
        let confs = g.f32s(&format!("frame{k}.confs"));
        for (t, c) in out.iter().zip(&confs) {
            assert!(
                (t.confidence - *c as f64).abs() < 1e-6,
                "frame {k}: conf {} vs {c}",
                t.confidence
            );
        }
        let max_id = g
            .get(&format!("frame{k}.max_id"))
            .to_scalar::<i64>()
            .unwrap();
        assert_eq!(mgr.next_id() as i64, max_id, "frame {k} max_id");
    }
}
