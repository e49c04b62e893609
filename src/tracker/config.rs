//! Every threshold of the tracking pipeline, in one serde record.
//!
//! [`TrackerConfig`] is read from a TOML file (`--config FILE`), may be overridden by
//! command-line flags, is checked with [`TrackerConfig::validate`], and is echoed verbatim
//! (as JSON) into every output so that a result can always be traced to its settings.
//! Missing keys take their defaults, unknown keys are an error (a typo must not silently fall
//! back to a default).

use serde::{Deserialize, Serialize};
use std::path::Path;

use super::TrackerError;

/// Which tracker implementation runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum TrackerKind {
    /// The weight-free classical tracker ([`super::classical::ClassicalTracker`]).
    #[default]
    Classical,
    /// The RaTrack network (needs weights; built by `crate::pipeline::build_tracker`).
    Ratrack,
    /// The AB3DMOT-style box tracker on the classical clusters ([`super::ab3dmot`]).
    Ab3dmot,
}

impl TrackerKind {
    pub fn name(self) -> &'static str {
        match self {
            TrackerKind::Classical => "classical",
            TrackerKind::Ratrack => "ratrack",
            TrackerKind::Ab3dmot => "ab3dmot",
        }
    }
}

impl std::str::FromStr for TrackerKind {
    type Err = String;
    /// The command-line names (`classical`, `ratrack`), through clap's `ValueEnum`.
    fn from_str(s: &str) -> Result<Self, String> {
        <Self as clap::ValueEnum>::from_str(s, false)
            .map_err(|_| format!("unknown tracker '{s}' (expected classical, ratrack or ab3dmot)"))
    }
}

/// Where the ego-compensated radial velocity of each point comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum VelocitySource {
    /// Use the file's `v_r_compensated` when it agrees with the ego velocity re-estimated from
    /// the frame (median disagreement below `max_compensation_error`), otherwise the estimate.
    #[default]
    Auto,
    /// Always the file's `v_r_compensated`.
    Data,
    /// Always `v_r + û·v_ego` with the ego velocity estimated from the frame.
    Estimated,
}

/// Which motion segmentation the classical tracker clusters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum SegmentationMethod {
    /// |compensated radial velocity| > `moving_threshold_mps`.
    #[default]
    Doppler,
    /// The RaTrack network's motion classifier (`--weights`, read with the `[network]`
    /// section's input velocity and `moving_threshold`); a clip's first frame, which has no
    /// previous frame for the network, uses the Doppler rule.
    Network,
}

/// Motion segmentation of the classical tracker.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SegmentationConfig {
    /// `doppler` (default) or `network`.
    pub method: SegmentationMethod,
    /// A point is moving iff |compensated radial velocity| > this (m/s).
    pub moving_threshold_mps: f64,
    pub velocity_source: VelocitySource,
    /// RANSAC hypotheses for the ego-velocity fit (deterministic, seeded per frame).
    pub ransac_iterations: usize,
    /// A point is a static inlier iff |v_r + û·v_ego| <= this (m/s).
    pub ransac_inlier_mps: f64,
    /// Least-squares refinement passes on the inliers after RANSAC.
    pub refine_iterations: usize,
    /// Fewer static inliers than this (fraction of the frame) means the fit is not trusted and
    /// the file's `v_r_compensated` is used as is.
    pub min_inlier_fraction: f64,
    /// `auto` uses the file's compensation only if its median disagreement with the estimate is
    /// at most this (m/s).
    pub max_compensation_error_mps: f64,
    /// Points closer than this (m) are ignored by the ego fit (û is ill-defined there).
    pub min_range_m: f64,
}

impl Default for SegmentationConfig {
    fn default() -> Self {
        Self {
            method: SegmentationMethod::Doppler,
            moving_threshold_mps: 0.3,
            velocity_source: VelocitySource::Auto,
            ransac_iterations: 48,
            ransac_inlier_mps: 0.25,
            refine_iterations: 2,
            min_inlier_fraction: 0.2,
            max_compensation_error_mps: 0.15,
            min_range_m: 0.5,
        }
    }
}

/// DBSCAN on weighted per-point features `[x, y, z, v]`, each multiplied by its weight.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ClusteringConfig {
    /// Neighbourhood radius in the weighted feature space (`<=` test, as scikit-learn).
    pub eps: f64,
    /// Minimum neighbourhood size of a core point, the point itself included (as scikit-learn).
    pub min_samples: usize,
    /// Weights of x, y, z (so e.g. 0.5 on z halves vertical distances).
    pub position_weights: [f64; 3],
    /// Weight of the compensated radial velocity (m/s → feature units).
    pub velocity_weight: f64,
    /// Clusters with fewer points are dropped as noise.
    pub min_cluster_points: usize,
    /// After DBSCAN, every point left out (static, or moving noise) whose weighted position
    /// is within this distance of a cluster's moving points joins the nearest such cluster:
    /// parts of an object that move across the beam have almost no Doppler, and a sparse
    /// object's edge returns are DBSCAN noise (m in weighted position space; 0 = off).
    pub absorb_radius_m: f64,
    /// Region of interest: clusters whose centroid azimuth |atan2(y, x)| exceeds this (degrees)
    /// are dropped, e.g. 32 to track only inside VoD's annotated area (the camera field of
    /// view); radar returns outside it carry no labels (0 = off, the whole radar field).
    pub max_azimuth_deg: f64,
}

impl Default for ClusteringConfig {
    fn default() -> Self {
        Self {
            eps: 1.5,
            min_samples: 2,
            position_weights: [1.0, 1.0, 0.5],
            velocity_weight: 0.5,
            min_cluster_points: 2,
            absorb_radius_m: 0.5,
            max_azimuth_deg: 0.0,
        }
    }
}

/// Which matcher turns the affinity matrix into matches.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum MatcherKind {
    /// Log-domain Sinkhorn with a dustbin, mutual best, affinity gate (RaTrack).
    #[default]
    Sinkhorn,
    /// Optimal one-to-one assignment maximising the total affinity, with the same gate.
    Hungarian,
}

/// Association: the classical affinity and the matcher.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AssociationConfig {
    pub matcher: MatcherKind,
    /// Scale of the centroid distance to the predicted centroid (m): affinity =
    /// exp(−½ (d²/σ_pos² + Δv²/σ_vel²)).
    pub position_sigma_m: f64,
    /// σ_pos grows by this fraction per frame a track has coasted (its prediction gets less
    /// certain): σ = position_sigma_m · (1 + growth · misses).
    pub position_sigma_growth: f64,
    /// Scale of the radial-velocity disagreement (m/s).
    pub velocity_sigma_mps: f64,
    /// Pairs whose centroid is farther than this from the prediction get affinity 0 (m).
    pub gate_distance_m: f64,
    /// A match whose affinity is below this is rejected (RaTrack: 0.01).
    pub min_affinity: f64,
    /// Sinkhorn dustbin score in affinity units, divided by `temperature` like the
    /// affinities (RaTrack: 0.9).
    pub dustbin_score: f64,
    /// Sinkhorn iterations (RaTrack: 500).
    pub sinkhorn_iterations: usize,
    /// Stop early once every marginal is within this of its target (0 = never stop early,
    /// as RaTrack).
    pub sinkhorn_tolerance: f64,
    /// Scores fed to Sinkhorn are affinity / temperature (RaTrack: 1, i.e. the affinities are
    /// used directly as log-potentials).
    pub temperature: f64,
    /// After matching, an unmatched cluster whose nearest point is within this distance (m)
    /// of a matched cluster's points, with a similar velocity, is merged into it instead of
    /// starting a new track (one object seen as two fragments). 0 = off (RaTrack).
    pub merge_gap_m: f64,
    /// Largest difference of mean compensated radial velocity for such a merge (m/s).
    pub merge_velocity_mps: f64,
}

impl Default for AssociationConfig {
    fn default() -> Self {
        Self {
            matcher: MatcherKind::Sinkhorn,
            position_sigma_m: 1.5,
            position_sigma_growth: 0.3,
            velocity_sigma_mps: 1.5,
            gate_distance_m: 5.0,
            min_affinity: 0.01,
            dustbin_score: 0.5,
            sinkhorn_iterations: 100,
            sinkhorn_tolerance: 1e-6,
            temperature: 0.1,
            merge_gap_m: 2.0,
            merge_velocity_mps: 1.0,
        }
    }
}

/// Track management rules.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum ManagementMode {
    /// RaTrack's rules: every unmatched cluster is born at once with confidence 0, a track dies
    /// as soon as it is unmatched, confidence = matched affinity.
    Ratrack,
    /// Tracks coast through up to `max_age` missed frames on a constant-velocity prediction,
    /// are confirmed after `min_hits` matches, confidence grows with age and match quality.
    #[default]
    Coasting,
}

/// Track management.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ManagementConfig {
    pub mode: ManagementMode,
    /// Frames a confirmed track may go unmatched before it dies (coasting).
    pub max_age: u32,
    /// Matches needed before a track is confirmed (coasting).
    pub min_hits: u32,
    /// Frames an unconfirmed track may go unmatched before it dies (0 = on its first miss).
    pub max_age_tentative: u32,
    /// Whether unconfirmed tracks appear in the outputs (with their low confidence).
    pub report_tentative: bool,
    /// Confidence = (1 − exp(−hits / confidence_hits)) · smoothed match affinity (coasting).
    pub confidence_hits: f64,
    /// Confidence is also multiplied by 1 − exp(−n / confidence_points), n = the track's
    /// smoothed cluster size (points): a track built from two or three returns is more often
    /// clutter or a fragment than one built from ten (coasting; 0 = off).
    pub confidence_points: f64,
    /// Smoothing factor of the match affinity (weight of the newest match).
    pub affinity_smoothing: f64,
    /// Smoothing factor of the velocity estimate (weight of the newest displacement).
    pub velocity_smoothing: f64,
    /// Largest change of a track's velocity estimate per matched frame (m/s; 0 = unbounded).
    pub max_velocity_change_mps: f64,
    /// Replace the radial component of a track's velocity by the cluster's mean compensated
    /// Doppler velocity at every match (coasting).
    pub doppler_velocity: bool,
    /// Frame period used when the input gives none (s; VoD is ~10 Hz).
    pub default_dt_s: f64,
    /// Reset track state (not the id counter) at a new sequence.
    pub reset_on_new_sequence: bool,
}

impl ManagementConfig {
    /// The matches after which a track counts as confirmed (for the merged-cluster split):
    /// `min_hits` with coasting tracks; under RaTrack's rules every live track is.
    pub fn confirmed_hits(&self) -> u32 {
        match self.mode {
            ManagementMode::Coasting => self.min_hits,
            ManagementMode::Ratrack => 1,
        }
    }
}

impl Default for ManagementConfig {
    fn default() -> Self {
        Self {
            mode: ManagementMode::Coasting,
            max_age: 5,
            min_hits: 2,
            max_age_tentative: 1,
            report_tentative: true,
            confidence_hits: 3.0,
            confidence_points: 0.0,
            affinity_smoothing: 0.5,
            velocity_smoothing: 0.5,
            max_velocity_change_mps: 2.0,
            doppler_velocity: true,
            default_dt_s: 0.1,
            reset_on_new_sequence: true,
        }
    }
}

/// Which 8 descriptor channels the RaTrack network clusters on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum NetDbscanFeatures {
    /// The original slice `[x, y, z, fx, fy, fz, v_r, prop_features[0]]` (parity).
    #[default]
    Original,
    /// The probably intended `[x, y, z, fx, fy, fz, RCS, v_r]`.
    #[value(alias = "rcs_vr")]
    RcsVr,
}

/// Which radial velocity the network's second input channel (and the DBSCAN features that
/// read it) carries. A model is trained with one and must be run with the same.
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    Eq,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "lowercase")]
pub enum InputVelocity {
    /// The original's: raw `v_r`, relative to the moving ego vehicle (VoD column 4).
    #[default]
    Raw,
    /// `v_r_compensated` (VoD column 5): static points read ~0, so motion is visible in
    /// one frame. Not the original's input; a variant for training new models.
    Compensated,
}

/// Where the GRU's output enters the flow head.
///
/// The original concatenates it to every point's `prop_features` before the first
/// `Conv → BatchNorm` of `FlowPredictor`. It is the same for every point of a frame, and in
/// training mode BatchNorm subtracts each channel's mean over the frame's points, so it is
/// removed: the flow loss cannot reach the GRU, which learns nothing (its output only shifts
/// the running statistics that inference then uses). `after-norm` adds the GRU's part of that
/// convolution after the BatchNorm, `ReLU(BN(W_prop·prop) + W_gru·g)`, with the same weights
/// (no new parameter, the checkpoint layout unchanged), so the frame's temporal feature
/// survives in training and at inference alike. A model must be run with the variant it was
/// trained with.
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    Eq,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "kebab-case")]
pub enum TemporalFeature {
    /// The original's (parity).
    #[default]
    Original,
    /// The GRU's contribution added after the BatchNorm.
    AfterNorm,
}

/// Which position of a current object the affinity MLP compares with a previous object's.
///
/// The affinity's input is `curr − prev` of two 141-d object vectors, and the original puts
/// each object's own centroid first, in its own frame's radar coordinates: the previous
/// object's at t−1, the current one's at t. Their difference is the object's motion plus the
/// ego vehicle's (about 1 m a frame at 36 km/h), and no other channel of the difference can
/// tell the MLP what displacement to expect (the mean-flow channels enter as a difference of
/// two flows, ~0 at constant speed). `warped` gives the current object the centroid of its
/// warped points `pc1 + flow` instead: where the network's own scene flow puts the object at
/// t−1, in t−1's radar coordinates, the previous object's frame. A true match then differs by
/// the flow's error only, at any speed of either vehicle. The stored object vectors (the next
/// frame's previous objects) keep the original centroid, the checkpoint layout is unchanged,
/// and the centroid carries no gradient in training, as in the original. Weights trained with
/// either can be replayed with either (the README's "The affinity centroid" measures both).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum AffinityCentroid {
    /// The original's: the current object's centroid at t.
    #[default]
    Current,
    /// The centroid of the current object's warped points (`pc1 + flow`).
    Warped,
}

/// What the RaTrack network does at a clip's first frame, which has no previous frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum NetFirstFrame {
    /// The original's: no step, no result; the frame only becomes the next step's previous.
    #[default]
    Skip,
    /// A step with the frame as its own previous frame (a cost volume of zero motion): the
    /// frame gets a segmentation, clusters and newborn tracks, which the next frame can
    /// match. The GRU state then starts the clip's second step from this step's output.
    SelfPair,
}

/// The original's moving threshold on the network's scores (`cls > 0.5`, `Track4D.forward`).
pub const ORIGINAL_MOVING_THRESHOLD: f64 = 0.5;

/// The range of a moving threshold on the network's scores, (0, 1), checked under `key`.
pub fn check_moving_threshold(key: &str, t: f64) -> Result<(), String> {
    if t.is_finite() && t > 0.0 && t < 1.0 {
        Ok(())
    } else {
        Err(format!("{key} must be in (0, 1) (got {t})"))
    }
}

/// Options of the RaTrack network (`tracker = "ratrack"`) beyond the original. The defaults
/// compute what the original computes: the one option on, `reuse_backbone`, gives the same
/// bytes (`tests/replay_network.rs`, `tests/model_parity.rs`); every option that changes
/// results is off.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NetworkConfig {
    /// Reuse the previous frame's backbone output as this frame's pc2 (its points are the
    /// previous frame's pc1, so the pass is the same): identical numbers, half the backbone
    /// cost. On by default; `false` recomputes it as the original does.
    pub reuse_backbone: bool,
    /// The DBSCAN feature slice.
    pub dbscan_features: NetDbscanFeatures,
    /// Run on a weight file with missing, unexpected or mis-shaped keys, as long as every
    /// tensor the forward pass uses is present with its shape.
    pub allow_partial: bool,
    /// The radial velocity of the network's input: `raw` (the original's) or `compensated`;
    /// it must be the one the weights were trained with (their run's `[model]` table).
    pub input_velocity: InputVelocity,
    /// Where the GRU output enters the flow head: `original` or `after-norm`; as the weights
    /// were trained (their run's `[model] temporal_feature`).
    pub temporal_feature: TemporalFeature,
    /// Which centroid of a current object the affinity compares: `current` (the original's)
    /// or `warped` (`--model-config` sets the weights' run's `[model] affinity_centroid`).
    pub affinity_centroid: AffinityCentroid,
    /// A point is moving iff the network's score is above this; 0.5 (the default) is the
    /// original's. Use the value the weights' run calibrated (`[model] moving_threshold`).
    pub moving_threshold: f64,
    /// After the network's DBSCAN, every point in no cluster (static, or moving noise) within
    /// this distance of a cluster's points joins the nearest such cluster: the classical
    /// clusterer's `clustering.absorb_radius_m` rule, with its `clustering.position_weights`
    /// (m; 0, the default, is the original: a cluster is its moving points only). Only the
    /// objects' point sets grow; their object vectors, and so the association, stay the
    /// network's. Inference only (training's objects are the original's).
    pub absorb_radius_m: f64,
    /// A clip's first frame: `skip` (the original's: no result) or `self-pair`.
    pub first_frame: NetFirstFrame,
    /// Split a cluster that covers the predictions of two or more confirmed tracks (each
    /// matched in the previous frame) by nearest prediction before the association, as the
    /// classical tracker's `[id_keeping] split_merged` does, with that section's
    /// `split_gate_m` and `split_min_separation_m`; each share's object vector is computed
    /// from its own points. Off by default (the original keeps DBSCAN's clusters).
    pub split_merged: bool,
    /// Threads of the network's pool: 0 (the default) = `RAYON_NUM_THREADS` when set, else
    /// the cores other processes leave idle when the network loads. Results are the same
    /// bytes on any number.
    pub threads: usize,
}

impl Default for NetworkConfig {
    fn default() -> Self {
        Self {
            reuse_backbone: true,
            dbscan_features: NetDbscanFeatures::default(),
            allow_partial: false,
            input_velocity: InputVelocity::default(),
            temporal_feature: TemporalFeature::default(),
            affinity_centroid: AffinityCentroid::default(),
            moving_threshold: ORIGINAL_MOVING_THRESHOLD,
            absorb_radius_m: 0.0,
            first_frame: NetFirstFrame::Skip,
            split_merged: false,
            threads: 0,
        }
    }
}

/// The whole tracker configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct TrackerConfig {
    pub tracker: TrackerKind,
    pub segmentation: SegmentationConfig,
    pub clustering: ClusteringConfig,
    pub association: AssociationConfig,
    pub management: ManagementConfig,
    /// Used by the RaTrack network only.
    pub network: NetworkConfig,
    /// Used by `--tracker ab3dmot` only (with the segmentation and clustering above).
    pub ab3dmot: super::ab3dmot::Ab3dmotConfig,
    /// The classical tracker's id keeping through merged clusters and Doppler dropouts.
    pub id_keeping: super::id_keeping::IdKeepingConfig,
}

/// The most threads `network.threads` may ask for.
pub const MAX_NETWORK_THREADS: usize = 1024;

/// The most Sinkhorn iterations a configuration may ask for (the original uses 100 to 500;
/// each is a pass over the affinity matrix).
pub const MAX_SINKHORN_ITERATIONS: usize = 10_000;

impl TrackerConfig {
    /// RaTrack's own association and track rules (dustbin 0.9, 500 iterations, no early stop,
    /// scores = affinities, gate 0.01, born at once, dead when unmatched), with the classical
    /// segmentation and clustering.
    pub fn ratrack_rules() -> Self {
        let mut c = Self::default();
        c.association.dustbin_score = 0.9;
        c.association.sinkhorn_iterations = 500;
        c.association.sinkhorn_tolerance = 0.0;
        c.association.temperature = 1.0;
        c.association.min_affinity = 0.01;
        c.association.matcher = MatcherKind::Sinkhorn;
        c.association.merge_gap_m = 0.0;
        c.management.mode = ManagementMode::Ratrack;
        c.id_keeping = super::id_keeping::IdKeepingConfig::off();
        c
    }

    /// Parse a TOML document; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, TrackerError> {
        let cfg: Self = toml::from_str(text).map_err(|e| TrackerError::Config {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        cfg.validate().map_err(|message| TrackerError::Config {
            origin: origin.to_string(),
            message,
        })?;
        Ok(cfg)
    }

    /// Read and validate a TOML file.
    pub fn from_toml_file(path: &Path) -> Result<Self, TrackerError> {
        let text = std::fs::read_to_string(path).map_err(|e| TrackerError::Config {
            origin: path.display().to_string(),
            message: e.to_string(),
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// The TOML form (for `--print-config` and documentation).
    pub fn to_toml_string(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_default()
    }

    /// The JSON form echoed into outputs (compact, deterministic key order).
    pub fn to_json_string(&self) -> String {
        serde_json::to_string(self).unwrap_or_default()
    }

    /// Check every value for range; the message names the offending key.
    /// Checks every value against its documented range (`--print-config` lists the keys; the
    /// README's "Bad input" section the ranges); the error names the key.
    pub fn validate(&self) -> Result<(), String> {
        fn pos(name: &str, v: f64) -> Result<(), String> {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(format!("{name} must be a finite number > 0 (got {v})"))
            }
        }
        fn nonneg(name: &str, v: f64) -> Result<(), String> {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(format!("{name} must be a finite number >= 0 (got {v})"))
            }
        }
        fn unit(name: &str, v: f64) -> Result<(), String> {
            if (0.0..=1.0).contains(&v) {
                Ok(())
            } else {
                Err(format!("{name} must be in [0, 1] (got {v})"))
            }
        }
        let s = &self.segmentation;
        nonneg("segmentation.moving_threshold_mps", s.moving_threshold_mps)?;
        pos("segmentation.ransac_inlier_mps", s.ransac_inlier_mps)?;
        unit("segmentation.min_inlier_fraction", s.min_inlier_fraction)?;
        nonneg(
            "segmentation.max_compensation_error_mps",
            s.max_compensation_error_mps,
        )?;
        nonneg("segmentation.min_range_m", s.min_range_m)?;
        let c = &self.clustering;
        pos("clustering.eps", c.eps)?;
        if c.min_samples == 0 || c.min_samples > crate::dataset::limits::MAX_POINTS_PER_FRAME {
            return Err(format!(
                "clustering.min_samples must be in 1..={} (got {})",
                crate::dataset::limits::MAX_POINTS_PER_FRAME,
                c.min_samples
            ));
        }
        if c.max_azimuth_deg > 180.0 {
            return Err(format!(
                "clustering.max_azimuth_deg must be in [0, 180] (got {})",
                c.max_azimuth_deg
            ));
        }
        for (i, w) in c.position_weights.iter().enumerate() {
            nonneg(&format!("clustering.position_weights[{i}]"), *w)?;
        }
        nonneg("clustering.velocity_weight", c.velocity_weight)?;
        nonneg("clustering.absorb_radius_m", c.absorb_radius_m)?;
        if self.segmentation.method == SegmentationMethod::Network
            && self.tracker != TrackerKind::Classical
        {
            return Err(format!(
                "segmentation.method = \"network\" applies to the classical tracker, not to {}",
                self.tracker.name()
            ));
        }
        check_moving_threshold("network.moving_threshold", self.network.moving_threshold)?;
        nonneg("network.absorb_radius_m", self.network.absorb_radius_m)?;
        if self.network.threads > MAX_NETWORK_THREADS {
            return Err(format!(
                "network.threads must be in 0..={MAX_NETWORK_THREADS} (0 = automatic; got {})",
                self.network.threads
            ));
        }
        nonneg("clustering.max_azimuth_deg", c.max_azimuth_deg)?;
        let a = &self.association;
        pos("association.position_sigma_m", a.position_sigma_m)?;
        pos("association.velocity_sigma_mps", a.velocity_sigma_mps)?;
        nonneg("association.position_sigma_growth", a.position_sigma_growth)?;
        pos("association.gate_distance_m", a.gate_distance_m)?;
        // Affinities are probabilities (Sinkhorn's matrix entries): a threshold beyond [0, 1]
        // would silently reject or accept everything.
        unit("association.min_affinity", a.min_affinity)?;
        if !(1..=MAX_SINKHORN_ITERATIONS).contains(&a.sinkhorn_iterations) {
            return Err(format!(
                "association.sinkhorn_iterations must be in 1..={MAX_SINKHORN_ITERATIONS} (got {})",
                a.sinkhorn_iterations
            ));
        }
        if !a.dustbin_score.is_finite() {
            return Err("association.dustbin_score must be finite".into());
        }
        nonneg("association.sinkhorn_tolerance", a.sinkhorn_tolerance)?;
        pos("association.temperature", a.temperature)?;
        nonneg("association.merge_gap_m", a.merge_gap_m)?;
        nonneg("association.merge_velocity_mps", a.merge_velocity_mps)?;
        let m = &self.management;
        pos("management.confidence_hits", m.confidence_hits)?;
        nonneg("management.confidence_points", m.confidence_points)?;
        unit("management.affinity_smoothing", m.affinity_smoothing)?;
        unit("management.velocity_smoothing", m.velocity_smoothing)?;
        pos("management.default_dt_s", m.default_dt_s)?;
        nonneg(
            "management.max_velocity_change_mps",
            m.max_velocity_change_mps,
        )?;
        self.ab3dmot.validate()?;
        self.id_keeping.validate()?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn toml_round_trip_and_partial_files() {
        let c = TrackerConfig::default();
        let back = TrackerConfig::from_toml_str(&c.to_toml_string(), "x").unwrap();
        assert_eq!(c, back);
        let partial = "[clustering]\neps = 2.0\n[management]\nmode = \"ratrack\"\n";
        let p = TrackerConfig::from_toml_str(partial, "p.toml").unwrap();
        assert_eq!(p.clustering.eps, 2.0);
        assert_eq!(p.clustering.min_samples, 2);
        assert_eq!(p.management.mode, ManagementMode::Ratrack);
    }

    #[test]
    fn bad_values_and_unknown_keys_name_the_key() {
        let e = TrackerConfig::from_toml_str("[clustering]\neps = -1.0\n", "bad.toml").unwrap_err();
        let s = e.to_string();
        assert!(
            s.contains("bad.toml") && s.contains("clustering.eps"),
            "{s}"
        );
        let e =
            TrackerConfig::from_toml_str("[clustering]\nepsilon = 1.0\n", "typo.toml").unwrap_err();
        assert!(e.to_string().contains("epsilon"), "{e}");
    }

    #[test]
    fn network_tracker_aids_parse_default_off_and_are_checked() {
        let n = TrackerConfig::default().network;
        assert_eq!(
            (n.first_frame, n.split_merged, n.absorb_radius_m),
            (NetFirstFrame::Skip, false, 0.0)
        );
        let text =
            "[network]\nfirst_frame = \"self-pair\"\nsplit_merged = true\nabsorb_radius_m = 0.5\n";
        let n = TrackerConfig::from_toml_str(text, "aids.toml")
            .unwrap()
            .network;
        assert_eq!(
            (n.first_frame, n.split_merged, n.absorb_radius_m),
            (NetFirstFrame::SelfPair, true, 0.5)
        );
        for bad in [
            "absorb_radius_m = -0.1",
            "absorb_radius_m = nan",
            "first_frame = \"twice\"",
        ] {
            let e = TrackerConfig::from_toml_str(&format!("[network]\n{bad}\n"), "b.toml")
                .unwrap_err()
                .to_string();
            let key = bad.split(' ').next().unwrap();
            assert!(e.contains("b.toml") && e.contains(key), "{bad}: {e}");
        }
    }
}
