//! The training configuration: one TOML file, echoed into the run directory.
//!
//! Two schedules ship:
//!
//! * `paper` (default): stage 1 = segmentation loss only (it reaches only the backbone, the
//!   cost volume and the motion classifier), 16 epochs at lr 1e-3; stage 2 = the full loss,
//!   8 epochs at lr 8e-4; lr × 0.97 per epoch within each stage; one Adam throughout
//!   (its state carries over, as in the original); loss weights 0.5 / 0.5 / 1.0, β = 0.4;
//!   `standard` GT rules.
//! * `ratrack2024`: the original code's `configs.yaml`: 8 epochs, lr 1e-3 × 0.97^epoch, the
//!   first 2 (`pretrain_epochs`) segmentation only; `ratrack2024` GT rules (labels one frame
//!   late, unlifted boxes, greedy mapping).
//!
//! Both iterate clips explicitly, pairs sequential within a clip, the state (GRU, previous
//! objects, mapping) reset at each clip start: the original's `num_workers: 4` loader repeated
//! every pair 4 times and covered a quarter of the stream (ratrack-model.md §4.3), so its
//! stream is deliberately not reproduced. No data augmentation.

use serde::{Deserialize, Serialize};

use super::adam::AdamConfig;
use super::labels::GtRules;
use super::losses::{LossWeights, Stage};
use super::net::Arithmetic;
use crate::model::{AffinityCentroid, InputVelocity, TemporalFeature};

/// One stage of the schedule.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StageConfig {
    pub loss: Stage,
    pub epochs: usize,
    /// Learning rate of the stage's first epoch.
    pub lr: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScheduleConfig {
    pub name: String,
    pub stages: Vec<StageConfig>,
    /// Learning rate factor per epoch within a stage (StepLR(1, γ)).
    pub lr_decay: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataConfig {
    pub gt_rules: GtRules,
    /// DBSCAN `min_samples` and the minimum points of a GT object.
    pub min_obj_points: usize,
    pub train_split: String,
    pub val_split: String,
    /// Use at most this many pairs per clip (0 = all), for quick runs.
    pub max_pairs_per_clip: usize,
    /// Validate on at most this many pairs per val clip (0 = as `max_pairs_per_clip`), to bound
    /// the per-epoch validation of a long run.
    #[serde(default)]
    pub val_max_pairs_per_clip: usize,
    /// The region whose points the per-epoch validation counts, as `ratrack-eval --roi`:
    /// `none` (every point, the default) or e.g. `camera-fov` (VoD labels only what the camera
    /// sees, so a mover outside it is "static" in the GT).
    #[serde(default = "default_val_roi")]
    pub val_roi: String,
    /// Shuffle the clip order every epoch (seeded by `seed` and the epoch; pairs stay in order).
    pub shuffle_clips: bool,
    /// Seed of the weight initialisation and of the clip shuffling.
    pub seed: u64,
}

/// The most epochs one stage may ask for.
pub const MAX_EPOCHS: usize = 10_000;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    pub data: DataConfig,
    pub schedule: ScheduleConfig,
    pub loss: LossWeights,
    /// Adam; its `lr` is ignored (the schedule sets it).
    pub adam: AdamConfig,
    /// The network's inputs (a run directory without this table trained with the default).
    #[serde(default)]
    pub model: ModelConfig,
    /// How the steps compute (a run directory without this table trained with the default).
    #[serde(default)]
    pub compute: ComputeConfig,
}

/// `[model]`: what the network is fed, and how its output is read. Replay a trained model
/// with the same values (`ratrack-replay --input-velocity`, `--net-moving-threshold`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// `raw` (default, the original's `v_r`) or `compensated` (`v_r_compensated`).
    #[serde(default)]
    pub input_velocity: InputVelocity,
    /// `original` (default) or `after-norm`: where the GRU output enters the flow head
    /// (`ratrack::model::TemporalFeature`).
    #[serde(default)]
    pub temporal_feature: TemporalFeature,
    /// `current` (default, the original's) or `warped`: which centroid of a current object
    /// the affinity compares with a previous object's (`ratrack::model::AffinityCentroid`).
    #[serde(default)]
    pub affinity_centroid: AffinityCentroid,
    /// A point is moving iff the network's score is above this: 0.5 (default) is the
    /// original's. It changes no training step (the losses use the scores); it is how the
    /// validation, the end-of-training tracking evaluation and a replay read the scores.
    #[serde(default = "default_moving_threshold")]
    pub moving_threshold: f64,
}

impl ModelConfig {
    /// Run a replay's network as these weights were trained: the input velocity, the
    /// temporal feature, the affinity centroid and the moving threshold
    /// (`ratrack-replay --model-config`).
    pub fn apply_to(&self, network: &mut crate::tracker::config::NetworkConfig) {
        network.input_velocity = self.input_velocity;
        network.temporal_feature = self.temporal_feature;
        network.affinity_centroid = self.affinity_centroid;
        network.moving_threshold = self.moving_threshold;
    }
}

fn default_val_roi() -> String {
    "none".into()
}

fn default_moving_threshold() -> f64 {
    crate::tracker::config::ORIGINAL_MOVING_THRESHOLD
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self {
            input_velocity: InputVelocity::default(),
            temporal_feature: TemporalFeature::default(),
            affinity_centroid: AffinityCentroid::default(),
            moving_threshold: default_moving_threshold(),
        }
    }
}

/// `[compute]`: how the training steps do their arithmetic.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ComputeConfig {
    /// `fast` (default: distinct rows weighted in BatchNorm, f32 products) or `golden` (the
    /// original's CPU arithmetic, as the parity tests run it; several times slower).
    #[serde(default)]
    pub arithmetic: Arithmetic,
}

impl DataConfig {
    /// The parsed `val_roi`.
    pub fn val_roi(&self) -> Result<crate::eval::region::Roi, String> {
        crate::eval::region::Roi::parse(std::slice::from_ref(&self.val_roi), 0.5)
            .map_err(|e| format!("data.val_roi: {e}"))
    }

    /// Pairs per val clip (0 = all): `val_max_pairs_per_clip`, or `max_pairs_per_clip` when
    /// that is 0.
    pub fn val_pairs_limit(&self) -> usize {
        match self.val_max_pairs_per_clip {
            0 => self.max_pairs_per_clip,
            n => n,
        }
    }
}

impl TrainConfig {
    /// The paper's two-stage schedule (the default).
    pub fn paper() -> Self {
        Self {
            data: DataConfig {
                gt_rules: GtRules::Standard,
                min_obj_points: 2,
                train_split: "train".into(),
                val_split: "val".into(),
                max_pairs_per_clip: 0,
                val_max_pairs_per_clip: 0,
                val_roi: default_val_roi(),
                shuffle_clips: false,
                seed: 1234,
            },
            schedule: ScheduleConfig {
                name: "paper".into(),
                stages: vec![
                    StageConfig {
                        loss: Stage::Segmentation,
                        epochs: 16,
                        lr: 1e-3,
                    },
                    StageConfig {
                        loss: Stage::Full,
                        epochs: 8,
                        lr: 8e-4,
                    },
                ],
                lr_decay: 0.97,
            },
            loss: LossWeights::default(),
            adam: AdamConfig::default(),
            model: ModelConfig::default(),
            compute: ComputeConfig::default(),
        }
    }

    /// The original code's configuration (`configs.yaml`, `main.py`).
    pub fn ratrack2024() -> Self {
        let mut c = Self::paper();
        c.data.gt_rules = GtRules::Ratrack2024;
        c.schedule = ScheduleConfig {
            name: "ratrack2024".into(),
            stages: vec![
                StageConfig {
                    loss: Stage::Segmentation,
                    epochs: 2,
                    lr: 1e-3,
                },
                StageConfig {
                    loss: Stage::Full,
                    epochs: 6,
                    // StepLR keeps decaying across the pretraining boundary.
                    lr: 1e-3 * 0.97 * 0.97,
                },
            ],
            lr_decay: 0.97,
        };
        c
    }

    pub fn by_name(name: &str) -> Option<Self> {
        match name {
            "paper" => Some(Self::paper()),
            "ratrack2024" => Some(Self::ratrack2024()),
            _ => None,
        }
    }

    pub fn total_epochs(&self) -> usize {
        self.schedule.stages.iter().map(|s| s.epochs).sum()
    }

    /// The stage and learning rate of a (0-based) epoch.
    pub fn epoch_plan(&self, epoch: usize) -> Option<(Stage, f64)> {
        let mut e = epoch;
        for s in &self.schedule.stages {
            if e < s.epochs {
                return Some((s.loss, s.lr * self.schedule.lr_decay.powi(e as i32)));
            }
            e -= s.epochs;
        }
        None
    }

    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("the configuration serialises")
    }

    pub fn from_toml(text: &str) -> Result<Self, String> {
        let c: Self = toml::from_str(text).map_err(|e| e.to_string())?;
        c.validate()?;
        Ok(c)
    }

    /// Check every value against its range; the error names the key.
    pub fn validate(&self) -> Result<(), String> {
        let finite_in = |key: &str, v: f64, lo: f64, hi: f64, lo_open: bool| {
            let ok = v.is_finite() && v <= hi && if lo_open { v > lo } else { v >= lo };
            if ok {
                Ok(())
            } else {
                let open = if lo_open { "(" } else { "[" };
                Err(format!("{key} must be in {open}{lo}, {hi}] (got {v})"))
            }
        };
        if self.schedule.stages.is_empty() {
            return Err("schedule.stages is empty: give at least one stage".into());
        }
        for (i, s) in self.schedule.stages.iter().enumerate() {
            if !(1..=MAX_EPOCHS).contains(&s.epochs) {
                return Err(format!(
                    "schedule.stages[{i}].epochs must be in 1..={MAX_EPOCHS} (got {})",
                    s.epochs
                ));
            }
            finite_in(&format!("schedule.stages[{i}].lr"), s.lr, 0.0, 1.0, true)?;
        }
        finite_in("schedule.lr_decay", self.schedule.lr_decay, 0.0, 1.0, true)?;
        for (key, v) in [
            ("loss.flow", self.loss.flow),
            ("loss.tracking", self.loss.tracking),
            ("loss.seg", self.loss.seg),
            ("loss.beta", self.loss.beta),
        ] {
            finite_in(key, v, 0.0, 1e6, false)?;
        }
        finite_in("adam.beta1", self.adam.beta1, 0.0, 0.999_999, false)?;
        finite_in("adam.beta2", self.adam.beta2, 0.0, 0.999_999_999, false)?;
        finite_in("adam.eps", self.adam.eps, 0.0, 1.0, true)?;
        finite_in("adam.weight_decay", self.adam.weight_decay, 0.0, 1.0, false)?;
        self.data.val_roi()?;
        crate::tracker::config::check_moving_threshold(
            "model.moving_threshold",
            self.model.moving_threshold,
        )?;
        for (key, split) in [
            ("data.train_split", &self.data.train_split),
            ("data.val_split", &self.data.val_split),
        ] {
            split
                .parse::<crate::dataset::Split>()
                .map_err(|e| format!("{key}: {e}"))?;
        }
        if self.data.min_obj_points > crate::dataset::limits::MAX_POINTS_PER_FRAME {
            return Err(format!(
                "data.min_obj_points must be at most {} (got {})",
                crate::dataset::limits::MAX_POINTS_PER_FRAME,
                self.data.min_obj_points
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn toml_round_trip_and_plan() {
        for c in [TrainConfig::paper(), TrainConfig::ratrack2024()] {
            let back = TrainConfig::from_toml(&c.to_toml()).unwrap();
            assert_eq!(back, c);
        }
        let p = TrainConfig::paper();
        assert_eq!(p.total_epochs(), 24);
        assert_eq!(p.epoch_plan(0), Some((Stage::Segmentation, 1e-3)));
        let (s, lr) = p.epoch_plan(17).unwrap();
        assert_eq!(s, Stage::Full);
        assert!((lr - 8e-4 * 0.97).abs() < 1e-15);
        assert_eq!(p.epoch_plan(24), None);
        // The original's lr at its first full-loss epoch (the golden set's stage 2).
        let r = TrainConfig::ratrack2024();
        let (s, lr) = r.epoch_plan(2).unwrap();
        assert_eq!(s, Stage::Full);
        assert!((lr - 0.0009408999999999999).abs() < 1e-18);
        assert!(TrainConfig::from_toml("[data]\nbogus = 1").is_err());
        // Values out of range are refused by key.
        let mut c = TrainConfig::paper();
        c.schedule.stages[1].lr = f64::NAN;
        assert!(c.validate().unwrap_err().contains("schedule.stages[1].lr"));
        let mut c = TrainConfig::paper();
        c.schedule.stages[0].epochs = 0;
        assert!(c.validate().unwrap_err().contains("epochs"));
        let mut c = TrainConfig::paper();
        c.adam.beta2 = 1.5;
        assert!(c.validate().unwrap_err().contains("adam.beta2"));
        let mut c = TrainConfig::paper();
        c.data.val_split = "tset".into();
        assert!(c.validate().unwrap_err().contains("data.val_split"));
        assert!(TrainConfig::ratrack2024().validate().is_ok());
        // `[model]` and `[compute]` default when absent (run directories written before them).
        let mut text = TrainConfig::paper().to_toml();
        let cut = text.find("[model]").expect("serialised [model]");
        text.truncate(cut);
        let old = TrainConfig::from_toml(&text).unwrap();
        assert_eq!(old.model.input_velocity, InputVelocity::Raw);
        assert_eq!(old.model.moving_threshold, 0.5);
        assert_eq!(old.data.val_roi, "none");
        assert_eq!(old.compute.arithmetic, Arithmetic::Fast);
        for t in [0.0, 1.0, f64::NAN] {
            let mut c = TrainConfig::paper();
            c.model.moving_threshold = t;
            assert!(c.validate().unwrap_err().contains("model.moving_threshold"));
        }
        let mut c = TrainConfig::paper();
        c.data.val_roi = "camera-fov".into();
        assert!(c.validate().is_ok());
        c.data.val_roi = "camera".into();
        assert!(c.validate().unwrap_err().contains("data.val_roi"));
        let c = TrainConfig::from_toml(&format!(
            "{text}[model]\ninput_velocity = \"compensated\"\n[compute]\narithmetic = \"golden\"\n"
        ))
        .unwrap();
        assert_eq!(c.model.input_velocity, InputVelocity::Compensated);
        assert_eq!(c.compute.arithmetic, Arithmetic::Golden);
        assert!(
            TrainConfig::from_toml(&format!("{text}[model]\ninput_velocity = \"ego\"\n")).is_err()
        );
        // The affinity centroid defaults to the original's and reaches a replay's network.
        assert_eq!(c.model.affinity_centroid, AffinityCentroid::Current);
        let c = TrainConfig::from_toml(&format!("{text}[model]\naffinity_centroid = \"warped\"\n"))
            .unwrap();
        let mut network = crate::tracker::config::NetworkConfig::default();
        c.model.apply_to(&mut network);
        assert_eq!(network.affinity_centroid, AffinityCentroid::Warped);
        assert!(
            TrainConfig::from_toml(&format!("{text}[model]\naffinity_centroid = \"ego\"\n"))
                .is_err()
        );
    }
}
