//! Point-IoU tracking metrics for point-cluster MOT (4D radar).
//!
//! The evaluator works on a neutral in-memory representation: per sequence, per frame, the
//! ground-truth objects (`gt_id`, a set of point indices into that frame's radar cloud) and
//! the predicted objects (`track_id`, confidence, point indices). Everything that reads files
//! ([`jsonl`], [`ratrack_format`], [`gt`] for boxes) only produces this representation.
//!
//! Definitions follow the shared `docs/metrics.md` (AB3DMOT/KITTI rules, recommended defaults):
//!
//! * validity: objects with fewer than `min_points` distinct points are *dropped* before
//!   anything else (GT and predictions alike under the standard protocol, §2);
//! * per-frame optimal assignment: most matches first, then largest total IoU, gated at
//!   `IoU ≥ thr` ([`assign`], §3.1);
//! * IDS/FRAG with the KITTI trajectory rules including their quirks (§5.1), MT > 0.8,
//!   ML < 0.2 (§6), MOTA/MODA unclipped, `None` when N = 0 (§7, §10);
//! * the AB3DMOT 40-step recall sweep over per-track mean confidences (§8) giving sAMOTA,
//!   AMOTA, AMOTP; the single-threshold metrics at the best-MOTA threshold (§8.5);
//! * HOTA, DetA, AssA as TrackEval defines them, on point IoU ([`hota`]).
//!
//! Two protocols: [`Protocol::Standard`] and [`Protocol::Ratrack2024`], which reproduces the
//! deleted RaTrack evaluator (ratrack-model.md §5.2).

pub mod assign;
pub mod box_compare;
pub mod breakdown;
mod engine;
pub mod gt;
pub mod hota;
pub mod inputs;
pub mod jsonl;
pub mod mcap_input;
pub mod ratrack2024;
pub mod ratrack_format;
pub mod region;
pub mod synth;

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

pub use engine::{
    bootstrap, clear_pass, evaluate, outcomes, sweep_grid, BlockMetrics, BootstrapConfig,
    BootstrapMetric, BootstrapRun, BootstrapUnit, CountMetrics, Counts, Coverage, GridPoint,
    GtOutcome, Interval, OperatingPoint, PairedComparison, PredOutcome, RunOutcome, RunResult,
    SeqOutcome, SweepRow, TrajOutcome, Units, BOOTSTRAP_METRICS,
};
pub use inputs::parse_range;
pub use ratrack2024::PointMatching;

use crate::dataset::BoxRule;

/// Number of recall steps of the AB3DMOT sweep (`num_sample_pts = 41`, step 1/40).
pub const RECALL_STEPS: usize = 40;
/// A trajectory tracked in more than this share of its frames is mostly tracked.
pub const MT_RATIO: f64 = 0.8;
/// A trajectory tracked in less than this share of its frames is mostly lost.
pub const ML_RATIO: f64 = 0.2;

/// One ground-truth object of a frame.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct GtObject {
    pub id: i64,
    /// Indices into the frame's point cloud (duplicates are removed on use, except under
    /// [`PointMatching::CoordinatePairs`], where every copy counts).
    pub points: Vec<u32>,
    /// The label's class (VoD names: `Car`, `Pedestrian`, `Cyclist`, …; a merged rider takes
    /// its vehicle's), when the input says; used by the per-class breakdown only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub class: Option<String>,
}

/// One predicted object of a frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PredObject {
    pub track_id: i64,
    pub confidence: f64,
    pub points: Vec<u32>,
}

/// Objects per sequence and frame. Sequences and frames are kept sorted (BTreeMap), so every
/// result is independent of input order; the order of objects inside a frame is kept.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectSet<T> {
    pub sequences: BTreeMap<String, BTreeMap<u32, Vec<T>>>,
}

impl<T> Default for ObjectSet<T> {
    fn default() -> Self {
        Self::new()
    }
}

pub type GroundTruth = ObjectSet<GtObject>;
pub type Predictions = ObjectSet<PredObject>;

impl<T> ObjectSet<T> {
    pub fn new() -> Self {
        Self {
            sequences: BTreeMap::new(),
        }
    }
    /// Add an object to (seq, frame).
    pub fn push(&mut self, seq: &str, frame: u32, obj: T) {
        self.frame_mut(seq, frame).push(obj);
    }
    /// The object list of (seq, frame), created empty if absent (an empty frame still counts
    /// as a frame of the sequence, e.g. for the ratrack2024 "skip the first two files" rule).
    pub fn frame_mut(&mut self, seq: &str, frame: u32) -> &mut Vec<T> {
        self.sequences
            .entry(seq.to_string())
            .or_default()
            .entry(frame)
            .or_default()
    }
    /// Total number of objects.
    pub fn num_objects(&self) -> usize {
        self.sequences
            .values()
            .flat_map(|f| f.values())
            .map(Vec::len)
            .sum()
    }
    /// Keep only the named sequences.
    pub fn retain_sequences(&mut self, keep: &[String]) {
        self.sequences.retain(|k, _| keep.iter().any(|c| c == k));
    }
}

/// Errors of the evaluator and its readers. Every message names the input it came from.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error("{source_name}: sequence '{seq}' frame {frame}: duplicate {what} id {id}")]
    DuplicateId {
        source_name: String,
        seq: String,
        frame: u32,
        what: &'static str,
        id: i64,
    },
    #[error("{path}:{line}: {msg}")]
    Parse {
        path: String,
        line: usize,
        msg: String,
    },
    #[error("{path}: {msg}")]
    Input { path: String, msg: String },
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("invalid configuration: {0}")]
    Config(String),
}

/// Which evaluator to reproduce.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Protocol {
    /// metrics.md's recommended defaults: every unmatched prediction is a false positive.
    #[default]
    Standard,
    /// The deleted RaTrack evaluator (ratrack-model.md §5.2), quirks included.
    Ratrack2024,
}

impl Protocol {
    /// Every other protocol, in declaration order.
    pub fn others(self) -> Vec<Protocol> {
        <Protocol as clap::ValueEnum>::value_variants()
            .iter()
            .copied()
            .filter(|p| *p != self)
            .collect()
    }

    pub fn name(self) -> &'static str {
        match self {
            Protocol::Standard => "standard",
            Protocol::Ratrack2024 => "ratrack2024",
        }
    }
}

impl std::str::FromStr for Protocol {
    type Err = String;
    /// The command-line names (`standard`, `ratrack2024`), through clap's `ValueEnum`.
    fn from_str(s: &str) -> Result<Self, String> {
        <Self as clap::ValueEnum>::from_str(s, false)
            .map_err(|_| format!("unknown protocol '{s}' (expected standard or ratrack2024)"))
    }
}

/// The confidence threshold of the single-threshold metrics (MOTA, HOTA, MT/ML, …) in the
/// cells of the validity and IoU sweeps (`--sweep-threshold`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum SweepThreshold {
    /// The headline operating point's threshold in every cell, so that a cell's change comes
    /// from the swept parameter alone.
    #[default]
    Fixed,
    /// Each cell's own best-MOTA threshold (AB3DMOT's procedure run per cell).
    PerCell,
}

/// Which unmatched predictions count as false positives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FpRule {
    /// Every unmatched (valid, kept) prediction is an FP.
    AllUnmatched,
    /// The ratrack2024 quirk: KITTI's "ignore tracker boxes with 2-D height ≤ 25 px" rule
    /// stays active and point-only entries have no 2-D box, so an unmatched prediction is
    /// ignored unless its `valid` flag was set by a match in an *earlier pass* of the sweep
    /// (the flag is never reset between passes). Pass order: all tracks, the sweep rows in
    /// order, then the best-threshold pass.
    MatchedInEarlierPass,
}

/// Every parameter of one evaluation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalConfig {
    pub protocol: Protocol,
    /// Validity threshold: objects with fewer distinct points are dropped.
    pub min_points: usize,
    /// Match gate: a pair may be matched if `IoU >= iou_threshold`.
    pub iou_threshold: f64,
    /// Apply the validity threshold to predictions too (standard: yes; ratrack2024: no,
    /// "trackers are not filtered by point count").
    pub filter_predictions: bool,
    /// Frames skipped at the start of every sequence (ratrack2024: the first 2 files). The
    /// frames of a sequence are the union of its GT and prediction frames (an MCAP GT lists
    /// every labelled frame, even one without objects).
    pub skip_first_frames: usize,
    /// Skip the first `skip_first_frames` GT frames and, separately, the first prediction
    /// frames of each sequence, then pair the rest by frame number (ratrack2024: the original
    /// drops the first two files of each directory); otherwise the first frames of the union.
    pub skip_per_side: bool,
    pub fp_rule: FpRule,
    /// metrics.md §8.6: AB3DMOT writes track means back into the detections and re-averages
    /// them in every later pass, which moves means by an ulp. Off in `standard` (clean
    /// semantics), on in `ratrack2024` (its evaluator is AB3DMOT's script).
    pub reaverage_quirk: bool,
    /// How labels become GT boxes (`--gt-box`; standard: upright, lifted by h/2; ratrack2024:
    /// RaTrack's unlifted, tilted box). Used by the GT builder ([`crate::dataset::boxes`]).
    pub gt_box: BoxRule,
    /// How common points are counted: index sets (standard) or the original's coordinate
    /// pairs, duplicates included (ratrack2024, [`ratrack2024`]).
    pub point_matching: PointMatching,
    /// How ID switches and fragmentations are counted.
    pub id_rules: IdRules,
}

/// ID-switch and fragmentation counting rules (metrics.md §5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum IdRules {
    /// KITTI/AB3DMOT trajectory rules (§5.1), quirks included: the default.
    #[default]
    Kitti,
    /// CLEAR MOT as py-motmetrics counts them (§5.2): a switch is a matched frame whose id
    /// differs from the GT's last partner however long ago; FRAG = matched runs − 1. Only the
    /// counting differs: the per-frame matching stays the same.
    Clear,
}

impl std::str::FromStr for IdRules {
    type Err = String;
    /// `kitti`, `clear`, through clap's `ValueEnum`.
    fn from_str(s: &str) -> Result<Self, String> {
        <Self as clap::ValueEnum>::from_str(s, false)
            .map_err(|_| format!("unknown id rules '{s}' (expected kitti or clear)"))
    }
}

impl EvalConfig {
    pub fn standard() -> Self {
        Self {
            protocol: Protocol::Standard,
            min_points: 5,
            iou_threshold: 0.25,
            filter_predictions: true,
            skip_first_frames: 0,
            skip_per_side: false,
            fp_rule: FpRule::AllUnmatched,
            reaverage_quirk: false,
            gt_box: BoxRule::Standard,
            point_matching: PointMatching::IndexSets,
            id_rules: IdRules::Kitti,
        }
    }
    pub fn ratrack2024() -> Self {
        Self {
            protocol: Protocol::Ratrack2024,
            min_points: 5,
            iou_threshold: 0.25,
            filter_predictions: false,
            skip_first_frames: 2,
            skip_per_side: true,
            fp_rule: FpRule::MatchedInEarlierPass,
            reaverage_quirk: true,
            gt_box: BoxRule::Ratrack2024,
            point_matching: PointMatching::CoordinatePairs,
            id_rules: IdRules::Kitti,
        }
    }
    pub fn for_protocol(p: Protocol) -> Self {
        match p {
            Protocol::Standard => Self::standard(),
            Protocol::Ratrack2024 => Self::ratrack2024(),
        }
    }
    pub fn validate(&self) -> Result<(), EvalError> {
        if !(self.iou_threshold.is_finite()
            && self.iou_threshold > 0.0
            && self.iou_threshold <= 1.0)
        {
            return Err(EvalError::Config(format!(
                "IoU threshold must be in (0, 1], got {}",
                self.iou_threshold
            )));
        }
        Ok(())
    }
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self::standard()
    }
}

/// The smallest id that occurs more than once.
fn first_duplicate(ids: impl Iterator<Item = i64>) -> Option<i64> {
    let mut ids: Vec<i64> = ids.collect();
    ids.sort_unstable();
    ids.windows(2).find(|w| w[0] == w[1]).map(|w| w[0])
}

/// Check that ids are unique per (sequence, frame) (metrics.md §10: a duplicate id is an input
/// error) and that confidences are finite.
pub fn validate_gt(gt: &GroundTruth, source_name: &str) -> Result<(), EvalError> {
    for (seq, frames) in &gt.sequences {
        for (&frame, objs) in frames {
            if let Some(id) = first_duplicate(objs.iter().map(|o| o.id)) {
                return Err(EvalError::DuplicateId {
                    source_name: source_name.to_string(),
                    seq: seq.clone(),
                    frame,
                    what: "gt",
                    id,
                });
            }
        }
    }
    Ok(())
}

/// See [`validate_gt`].
pub fn validate_predictions(pred: &Predictions, source_name: &str) -> Result<(), EvalError> {
    for (seq, frames) in &pred.sequences {
        for (&frame, objs) in frames {
            if let Some(id) = first_duplicate(objs.iter().map(|o| o.track_id)) {
                return Err(EvalError::DuplicateId {
                    source_name: source_name.to_string(),
                    seq: seq.clone(),
                    frame,
                    what: "track",
                    id,
                });
            }
            if let Some(o) = objs.iter().find(|o| !o.confidence.is_finite()) {
                return Err(EvalError::Input {
                    path: source_name.to_string(),
                    msg: format!(
                        "sequence '{seq}' frame {frame}: track {} has a non-finite confidence",
                        o.track_id
                    ),
                });
            }
        }
    }
    Ok(())
}

/// Point IoU of two sorted, duplicate-free index lists: |G∩P| / |G∪P| (0 if the union is empty).
pub fn point_iou(a: &[u32], b: &[u32]) -> f64 {
    let inter = intersection_len(a, b);
    let union = a.len() + b.len() - inter;
    if union == 0 {
        0.0
    } else {
        inter as f64 / union as f64
    }
}

/// |a ∩ b| of two sorted, duplicate-free lists.
pub fn intersection_len(a: &[u32], b: &[u32]) -> usize {
    let (mut i, mut j, mut n) = (0, 0, 0);
    while i < a.len() && j < b.len() {
        match a[i].cmp(&b[j]) {
            std::cmp::Ordering::Less => i += 1,
            std::cmp::Ordering::Greater => j += 1,
            std::cmp::Ordering::Equal => {
                n += 1;
                i += 1;
                j += 1;
            }
        }
    }
    n
}

/// Sorted, duplicate-free copy of an index list.
pub fn point_set(points: &[u32]) -> Vec<u32> {
    let mut v = points.to_vec();
    v.sort_unstable();
    v.dedup();
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iou_counts_sets() {
        assert_eq!(point_iou(&[1, 2, 3], &[2, 3, 4]), 0.5);
        assert_eq!(point_iou(&[], &[]), 0.0);
        assert_eq!(point_set(&[3, 1, 3, 2]), vec![1, 2, 3]);
    }

    #[test]
    fn duplicate_ids_rejected() {
        let mut gt = GroundTruth::new();
        gt.push(
            "s",
            0,
            GtObject {
                id: 1,
                points: vec![1],
                class: None,
            },
        );
        gt.push(
            "s",
            0,
            GtObject {
                id: 1,
                points: vec![2],
                class: None,
            },
        );
        let e = validate_gt(&gt, "gt.jsonl").unwrap_err();
        assert!(e.to_string().contains("duplicate gt id 1"), "{e}");
    }
}
