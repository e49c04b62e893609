//! Bootstrap confidence intervals of the headline metrics and paired comparisons of runs.
//!
//! What is resampled: whole clips when there are enough of them ([`BootstrapUnit::Clip`]),
//! otherwise non-overlapping blocks of consecutive frames within clips
//! ([`BootstrapUnit::Block`], default 25 frames, 2.5 s of VoD at 10 Hz: longer than most id
//! switches take to show). Block boundaries come from the GT's frame list, so every run of a
//! comparison is cut at the same frames. Each resample draws as many units as there are, with
//! replacement, and re-runs the whole AB3DMOT procedure on them (its recall sweep, its own
//! best-MOTA threshold, HOTA there): the interval covers the choice of operating point too.
//! A block is evaluated as a sequence of its own, so a trajectory cut by a block boundary
//! counts as two (an id switch across the cut is not seen); each track keeps the score (mean
//! confidence) it has over its whole clip, so the confidence sweep is the full data's.
//!
//! Intervals are percentile intervals (linear interpolation between order statistics, as
//! `numpy.percentile`), shifted by the difference between the headline value and the value
//! of the units evaluated one by one (0 for clips; see [`BootstrapRun::interval`]). The draws come from ChaCha8 with a fixed seed, whose output is
//! specified (rand_chacha), so the same inputs give the same intervals on every machine and
//! thread count; the resamples run in parallel and are collected in order.

use rand::{Rng, SeedableRng};
use rayon::prelude::*;

use super::*;

/// What the bootstrap resamples.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum BootstrapUnit {
    /// Clips when there are at least [`BootstrapConfig::min_clips`], otherwise blocks.
    Auto,
    /// Whole clips.
    Clip,
    /// Blocks of [`BootstrapConfig::block_frames`] consecutive frames within clips.
    Block,
}

/// The bootstrap's parameters.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BootstrapConfig {
    /// Number of resamples (0: no bootstrap).
    pub resamples: usize,
    /// Confidence level of the intervals, in (0, 1).
    pub level: f64,
    pub seed: u64,
    pub unit: BootstrapUnit,
    /// Frames per block.
    pub block_frames: usize,
    /// `auto` resamples clips from this many clips on.
    pub min_clips: usize,
}

impl Default for BootstrapConfig {
    fn default() -> Self {
        Self {
            resamples: 1000,
            level: 0.95,
            seed: 2024,
            unit: BootstrapUnit::Auto,
            block_frames: 25,
            min_clips: 10,
        }
    }
}

impl BootstrapConfig {
    pub fn validate(&self) -> Result<(), EvalError> {
        if !(self.level > 0.0 && self.level < 1.0) {
            return Err(EvalError::Config(format!(
                "the bootstrap confidence level must be in (0, 1), got {}",
                self.level
            )));
        }
        if self.block_frames == 0 {
            return Err(EvalError::Config(
                "bootstrap blocks need at least one frame".into(),
            ));
        }
        if self.resamples > 1_000_000 {
            return Err(EvalError::Config(format!(
                "{} bootstrap resamples: at most 1,000,000",
                self.resamples
            )));
        }
        Ok(())
    }
}

/// The metrics the bootstrap gives intervals for, at each resample's operating point.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum BootstrapMetric {
    #[serde(rename = "sAMOTA")]
    Samota,
    #[serde(rename = "AMOTA")]
    Amota,
    #[serde(rename = "MOTA")]
    Mota,
    #[serde(rename = "HOTA")]
    Hota,
    #[serde(rename = "IDS")]
    Ids,
}

pub const BOOTSTRAP_METRICS: [BootstrapMetric; 5] = [
    BootstrapMetric::Samota,
    BootstrapMetric::Amota,
    BootstrapMetric::Mota,
    BootstrapMetric::Hota,
    BootstrapMetric::Ids,
];

impl BootstrapMetric {
    pub fn name(self) -> &'static str {
        match self {
            BootstrapMetric::Samota => "sAMOTA",
            BootstrapMetric::Amota => "AMOTA",
            BootstrapMetric::Mota => "MOTA",
            BootstrapMetric::Hota => "HOTA",
            BootstrapMetric::Ids => "IDS",
        }
    }
    /// Whether a larger value is better (IDS: smaller is).
    pub fn higher_is_better(self) -> bool {
        self != BootstrapMetric::Ids
    }
    /// The metric's value in a result block (`None` where undefined: MOTA without GT).
    pub fn of(self, b: &BlockMetrics) -> Option<f64> {
        match self {
            BootstrapMetric::Samota => Some(b.samota),
            BootstrapMetric::Amota => Some(b.amota),
            BootstrapMetric::Mota => b.mota,
            BootstrapMetric::Hota => Some(b.hota),
            BootstrapMetric::Ids => Some(b.ids as f64),
        }
    }
}

/// A percentile interval over the resamples where the metric is defined.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Interval {
    pub lo: f64,
    pub hi: f64,
    /// Resamples in which the metric was defined.
    pub resamples: usize,
}

/// One run's bootstrap: per resample, the value of each of [`BOOTSTRAP_METRICS`].
#[derive(Debug, Clone, PartialEq)]
pub struct BootstrapRun {
    pub samples: Vec<[Option<f64>; 5]>,
    /// The metrics on all data, as the headline computes them.
    pub full: [Option<f64>; 5],
    /// The metrics on every unit once, evaluated unit by unit as the resamples are. Equal to
    /// `full` for clip units; for blocks it differs by what the cuts do (a trajectory cut in
    /// two, an id switch across a cut unseen), which [`BootstrapRun::interval`] corrects.
    pub base: [Option<f64>; 5],
}

impl BootstrapRun {
    /// The interval of `m` at `level`; `None` when no resample defines it. The percentile
    /// interval of the resampled values, shifted by `full − base`: block cuts move every
    /// resample by about the same amount (association gets easier when trajectories are
    /// short), and the shift puts that back, so the interval is about the headline value.
    /// With clip units the shift is 0.
    pub fn interval(&self, m: BootstrapMetric, level: f64) -> Option<Interval> {
        let k = metric_index(m);
        let shift = self.full[k].zip(self.base[k]).map_or(0.0, |(f, b)| f - b);
        let v = self.samples.iter().filter_map(|s| s[k]).map(|x| x + shift);
        percentile_interval(v.collect(), level)
    }
}

fn metric_index(m: BootstrapMetric) -> usize {
    BOOTSTRAP_METRICS.iter().position(|&x| x == m).unwrap_or(0)
}

/// The (1 − level)/2 and (1 + level)/2 quantiles, linear between order statistics.
fn percentile_interval(mut v: Vec<f64>, level: f64) -> Option<Interval> {
    if v.is_empty() {
        return None;
    }
    v.sort_unstable_by(f64::total_cmp);
    let q = |p: f64| {
        let pos = p * (v.len() - 1) as f64;
        let (i, frac) = (pos.floor() as usize, pos - pos.floor());
        let j = (i + 1).min(v.len() - 1);
        // Equal neighbours give the value itself (no rounding from the interpolation).
        if v[i] == v[j] {
            v[i]
        } else {
            v[i] + (v[j] - v[i]) * frac
        }
    };
    let a = (1.0 - level) / 2.0;
    Some(Interval {
        lo: q(a),
        hi: q(1.0 - a),
        resamples: v.len(),
    })
}

/// Run A against run B on one metric, over the same resamples.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PairedComparison {
    pub a: String,
    pub b: String,
    pub metric: BootstrapMetric,
    /// A − B on the full data.
    pub difference: Option<f64>,
    /// Interval of A − B over the resamples where both are defined.
    pub interval: Option<Interval>,
    /// Share of those resamples in which A is better than B (ties count for neither).
    pub a_better: Option<f64>,
}

impl PairedComparison {
    /// Compare every pair of runs (in order: run i against each later run j) on every metric.
    /// `points[i]` is run i's full-data result block.
    pub fn all(
        labels: &[String],
        runs: &[BootstrapRun],
        points: &[&BlockMetrics],
        level: f64,
    ) -> Vec<PairedComparison> {
        let mut out = Vec::new();
        for i in 0..runs.len() {
            for j in i + 1..runs.len() {
                for m in BOOTSTRAP_METRICS {
                    let k = metric_index(m);
                    // The block-cut correction of each run (see `BootstrapRun::interval`).
                    let shift =
                        |r: &BootstrapRun| r.full[k].zip(r.base[k]).map_or(0.0, |(f, b)| f - b);
                    let d0 = shift(&runs[i]) - shift(&runs[j]);
                    let diffs: Vec<f64> = runs[i]
                        .samples
                        .iter()
                        .zip(&runs[j].samples)
                        .filter_map(|(a, b)| Some(a[k]? - b[k]? + d0))
                        .collect();
                    let better = diffs
                        .iter()
                        .filter(|&&d| {
                            if m.higher_is_better() {
                                d > 0.0
                            } else {
                                d < 0.0
                            }
                        })
                        .count();
                    let a_better = (!diffs.is_empty()).then(|| better as f64 / diffs.len() as f64);
                    out.push(PairedComparison {
                        a: labels[i].clone(),
                        b: labels[j].clone(),
                        metric: m,
                        difference: m.of(points[i]).zip(m.of(points[j])).map(|(a, b)| a - b),
                        interval: percentile_interval(diffs, level),
                        a_better,
                    });
                }
            }
        }
        out
    }
}

/// The resampling units of a GT: per clip, the first frame number of each block.
#[derive(Debug, Clone, PartialEq)]
pub struct Units {
    /// What was resampled (never `Auto`).
    pub unit: BootstrapUnit,
    /// (clip, first frame of the block); a clip unit starts at frame 0.
    pub starts: Vec<(String, u32)>,
}

impl Units {
    pub fn of(gt: &GroundTruth, cfg: &BootstrapConfig) -> Units {
        let unit = match cfg.unit {
            BootstrapUnit::Auto if gt.sequences.len() >= cfg.min_clips => BootstrapUnit::Clip,
            BootstrapUnit::Auto => BootstrapUnit::Block,
            u => u,
        };
        let mut starts = Vec::new();
        for (clip, frames) in &gt.sequences {
            if unit == BootstrapUnit::Clip {
                starts.push((clip.clone(), 0));
                continue;
            }
            for (i, &f) in frames.keys().enumerate() {
                if i % cfg.block_frames == 0 {
                    // The first block also takes prediction frames before the GT's first.
                    starts.push((clip.clone(), if i == 0 { 0 } else { f }));
                }
            }
        }
        Units { unit, starts }
    }
    pub fn len(&self) -> usize {
        self.starts.len()
    }
    pub fn is_empty(&self) -> bool {
        self.starts.is_empty()
    }
}

/// The unit draws of every resample (the same for every run, which pairs the comparisons).
fn draws(n_units: usize, cfg: &BootstrapConfig) -> Vec<Vec<usize>> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(cfg.seed);
    (0..cfg.resamples)
        .map(|_| (0..n_units).map(|_| rng.random_range(0..n_units)).collect())
        .collect()
}

/// Bootstrap every run over the same resamples of `units`.
pub fn bootstrap(
    gt: &GroundTruth,
    preds: &[&Predictions],
    cfg: &EvalConfig,
    bcfg: &BootstrapConfig,
    units: &Units,
) -> Result<Vec<BootstrapRun>, EvalError> {
    cfg.validate()?;
    bcfg.validate()?;
    let draws = draws(units.len(), bcfg);
    preds
        .iter()
        .map(|pred| bootstrap_run(gt, pred, cfg, units, &draws))
        .collect()
}

fn bootstrap_run(
    gt: &GroundTruth,
    pred: &Predictions,
    cfg: &EvalConfig,
    units: &Units,
    draws: &[Vec<usize>],
) -> Result<BootstrapRun, EvalError> {
    let full = evaluate(gt, pred, cfg)?;
    let raw = build_raw(gt, pred, cfg);
    let mut unit_seqs: Vec<PSeq> = Vec::with_capacity(units.len());
    for r in &raw {
        let full = PSeq::build(r, cfg.min_points, cfg.filter_predictions);
        let starts: Vec<u32> = units
            .starts
            .iter()
            .filter(|(c, _)| *c == r.name)
            .map(|s| s.1)
            .collect();
        for (k, &s) in starts.iter().enumerate() {
            let end = starts.get(k + 1).copied().unwrap_or(u32::MAX);
            let lo = r.frame_nums.partition_point(|&f| f < s);
            let hi = r.frame_nums.partition_point(|&f| f < end);
            let mut p = PSeq::build_frames(
                &r.name,
                &r.frames[lo..hi],
                &r.frame_nums[lo..hi],
                cfg.min_points,
                cfg.filter_predictions,
            );
            // Each track keeps its whole-clip score.
            for (t, id) in p.track_ids.iter().enumerate() {
                if let Some(ft) = full.track_ids.iter().position(|x| x == id) {
                    p.track_mean[t] = full.track_mean[ft];
                }
            }
            unit_seqs.push(p);
        }
    }
    let gunits: Vec<GSeq<'_>> = unit_seqs
        .iter()
        .map(|p| GSeq::build(p, cfg.iou_threshold))
        .collect();
    let metrics_of = |d: &[usize]| {
        let gseqs: Vec<&GSeq<'_>> = d.iter().map(|&u| &gunits[u]).collect();
        let pr = run_procedure(&gseqs, cfg, OperatingPoint::BestMota, false);
        let pseqs: Vec<&PSeq> = d.iter().map(|&u| &unit_seqs[u]).collect();
        let h = hota_for(&pseqs, &pr.best_active);
        let b = BlockMetrics::new(&pr.best_counts, &pr.summary, &h, pr.best_threshold);
        BOOTSTRAP_METRICS.map(|m| m.of(&b))
    };
    let samples = draws.par_iter().map(|d| metrics_of(d)).collect();
    let every: Vec<usize> = (0..unit_seqs.len()).collect();
    Ok(BootstrapRun {
        samples,
        full: BOOTSTRAP_METRICS.map(|m| m.of(&full.combined)),
        base: metrics_of(&every),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::PredObject;

    fn synth() -> (GroundTruth, Predictions) {
        let spec = crate::eval::synth::SynthSpec {
            sequences: 2,
            frames_per_sequence: 80,
            ..crate::eval::synth::SynthSpec::bench()
        };
        crate::eval::synth::generate(&spec)
    }

    fn perfect(gt: &GroundTruth) -> Predictions {
        let mut p = Predictions::new();
        for (seq, frames) in &gt.sequences {
            for (&f, objs) in frames {
                *p.frame_mut(seq, f) = objs
                    .iter()
                    .map(|o| PredObject {
                        track_id: o.id,
                        confidence: 0.9,
                        points: o.points.clone(),
                    })
                    .collect();
            }
        }
        p
    }

    #[test]
    fn interval_of_a_constant_metric_is_a_point() {
        let (gt, _) = synth();
        let pred = perfect(&gt);
        let cfg = EvalConfig::standard();
        let b = BootstrapConfig {
            resamples: 50,
            ..BootstrapConfig::default()
        };
        let units = Units::of(&gt, &b);
        assert_eq!(units.unit, BootstrapUnit::Block);
        let run = &bootstrap(&gt, &[&pred], &cfg, &b, &units).unwrap()[0];
        for (m, want) in [(BootstrapMetric::Mota, 1.0), (BootstrapMetric::Ids, 0.0)] {
            let i = run.interval(m, 0.95).unwrap();
            assert_eq!((i.lo, i.hi, i.resamples), (want, want, 50), "{m:?}");
        }
        // sAMOTA is 1 up to AB3DMOT's short sweep (a resample with fewer than 40 TPs has
        // fewer than 40 recall points).
        let s = run.interval(BootstrapMetric::Samota, 0.95).unwrap();
        assert!(s.lo > 0.999 && s.hi == 1.0, "{s:?}");
    }

    #[test]
    fn a_run_against_itself_differs_by_nothing() {
        let (gt, pred) = synth();
        let cfg = EvalConfig::standard();
        let b = BootstrapConfig {
            resamples: 40,
            ..BootstrapConfig::default()
        };
        let units = Units::of(&gt, &b);
        let runs = bootstrap(&gt, &[&pred, &pred], &cfg, &b, &units).unwrap();
        let point = evaluate(&gt, &pred, &cfg).unwrap().combined;
        // The metric does vary over resamples (else the test would prove nothing).
        let mota = runs[0].interval(BootstrapMetric::Mota, 0.95).unwrap();
        assert!(mota.hi > mota.lo, "{mota:?}");
        let labels = ["a".to_string(), "a".to_string()];
        for c in PairedComparison::all(&labels, &runs, &[&point, &point], 0.95) {
            assert_eq!(c.difference, Some(0.0));
            let i = c.interval.unwrap();
            assert_eq!((i.lo, i.hi), (0.0, 0.0), "{:?}", c.metric);
            assert_eq!(c.a_better, Some(0.0));
        }
    }

    #[test]
    fn same_seed_same_intervals_and_units_follow_the_gt() {
        let (gt, pred) = synth();
        let cfg = EvalConfig::standard();
        let b = BootstrapConfig {
            resamples: 30,
            block_frames: 20,
            ..BootstrapConfig::default()
        };
        let units = Units::of(&gt, &b);
        assert_eq!(units.len(), 8, "2 clips x 80 frames in blocks of 20");
        let r1 = bootstrap(&gt, &[&pred], &cfg, &b, &units).unwrap();
        let r2 = bootstrap(&gt, &[&pred], &cfg, &b, &units).unwrap();
        assert_eq!(r1, r2);
        let clips = Units::of(
            &gt,
            &BootstrapConfig {
                unit: BootstrapUnit::Clip,
                ..b
            },
        );
        assert_eq!(clips.len(), 2);
    }

    #[test]
    fn percentiles_interpolate() {
        let i = percentile_interval((0..=100).map(f64::from).collect(), 0.9).unwrap();
        assert!(
            (i.lo - 5.0).abs() < 1e-9 && (i.hi - 95.0).abs() < 1e-9,
            "{i:?}"
        );
        let i = percentile_interval(vec![1.0, 2.0], 0.5).unwrap();
        assert_eq!((i.lo, i.hi), (1.25, 1.75));
        assert!(percentile_interval(Vec::new(), 0.95).is_none());
    }
}
