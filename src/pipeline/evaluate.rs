//! `ratrack-eval`'s run: inputs chosen by path, the runs and their labels, the clip filter, the
//! region of interest, the default sweeps of a report, every evaluation with its breakdowns,
//! the bootstrap and paired comparisons, and the [`Report`] the output writers take.
//! The binary parses arguments into an [`EvalRequest`] and prints what [`run`] returns.

use std::path::PathBuf;

use anyhow::Result;

use crate::eval::breakdown::{self, BinSpec};
use crate::eval::gt::GtBuildOptions;
use crate::eval::inputs::{load_gt, load_pred, parse_sweeps, GtSource};
use crate::eval::region::{apply_roi, PointClouds, Roi};
use crate::eval::{
    self, BootstrapConfig, EvalConfig, EvalError, PairedComparison, Predictions, Units,
};
use crate::report::{BootstrapSummary, Report, ReportConfig, RunReport, TableOne, TableOneBlock};

/// Default validity sweep of a report directory (`--out`): 1 to 10 points.
pub const DEFAULT_MIN_POINTS_SWEEP: std::ops::RangeInclusive<usize> = 1..=10;
/// Default IoU sweep of a report directory (`--out`).
pub const DEFAULT_IOU_SWEEP: &str = "0.05:0.95:0.05";

/// What to evaluate.
#[derive(Debug, Clone, Default)]
pub struct EvalRequest {
    /// Ground truth inputs (MCAP logs, directories of them, or one JSON-lines file).
    pub gt: Vec<PathBuf>,
    /// One prediction input per run; empty = the tracks stored in the GT logs.
    pub pred: Vec<PathBuf>,
    /// One label per run, or none (then the file names).
    pub labels: Vec<String>,
    /// The metric configuration (protocol defaults plus overrides), validated by [`run`].
    pub config: EvalConfig,
    /// `--sweep` specs (`min-points=A:B[:STEP]`, `iou=A:B:STEP`).
    pub sweeps: Vec<String>,
    /// Evaluate only these clips (empty = all).
    pub clips: Vec<String>,
    /// Run the default validity and IoU sweeps where none is given (a report directory shows
    /// them).
    pub default_sweeps: bool,
    /// Show a progress bar (still hidden under `RATRACK_QUIET`).
    pub progress: bool,
    /// Where the validity and IoU sweeps read their single-threshold metrics.
    pub sweep_threshold: SweepThreshold,
    /// The region of interest (default: none).
    pub roi: Roi,
    /// The bins of the range, speed and size breakdowns.
    pub bins: BinSpec,
    /// The bootstrap (`resamples: 0` for none).
    pub bootstrap: BootstrapConfig,
}

pub use crate::eval::SweepThreshold;

/// The run labels: the given ones (one per `--pred`), else the file stems, else (when stems
/// repeat) the whole paths.
pub fn run_labels(pred: &[PathBuf], labels: &[String]) -> Result<Vec<String>, EvalError> {
    if !labels.is_empty() && labels.len() != pred.len() {
        return Err(EvalError::Config(format!(
            "{} --label for {} --pred: give one label per run or none",
            labels.len(),
            pred.len()
        )));
    }
    if !labels.is_empty() {
        return Ok(labels.to_vec());
    }
    let stems: Vec<String> = pred
        .iter()
        .map(|p| {
            p.file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| p.display().to_string())
        })
        .collect();
    let unique = stems
        .iter()
        .enumerate()
        .all(|(i, s)| !stems[..i].contains(s));
    Ok(if unique {
        stems
    } else {
        pred.iter().map(|p| p.display().to_string()).collect()
    })
}

/// GT building options of a config: its box rule, its protocol's rider rule, its validity
/// threshold and point matching ([`GtBuildOptions::for_config`]).
pub fn gt_options(cfg: &EvalConfig) -> GtBuildOptions {
    GtBuildOptions::for_config(cfg)
}

/// Load the inputs and evaluate every run (with its sweeps). `warn` receives the warnings
/// (sequences a run has but the GT lacks, result files outside the GT, an empty GT).
pub fn run(req: &EvalRequest, warn: &mut dyn FnMut(String)) -> Result<Report> {
    let cfg = &req.config;
    cfg.validate()?;
    let sweeps = parse_sweeps(&req.sweeps)?;
    let opts = gt_options(cfg);
    let mut src = load_gt(&req.gt, opts, &mut *warn)?;
    // Runs: each --pred, or the tracks stored in the GT logs.
    let mut inputs: Vec<(String, Predictions)> = Vec::new();
    if req.pred.is_empty() {
        if req.labels.len() > 1 {
            return Err(EvalError::Config(
                "one run (the tracks of the --gt logs): give at most one --label".into(),
            )
            .into());
        }
        let tracks = match &mut src {
            GtSource::Mcap(m) => m.tracks.take(),
            GtSource::Jsonl(_) => None,
        };
        let Some(t) = tracks else {
            if !req.labels.is_empty() {
                return Err(EvalError::Config(
                    "--label names a --pred run, and no --pred is given (only a --gt log written by `ratrack-replay --out` carries its own tracks, which one --label may name)".into(),
                )
                .into());
            }
            return Err(EvalError::Config(
                "--pred is required unless --gt is a log written by `ratrack-replay --out` (with /ratrack/tracks)".into(),
            )
            .into());
        };
        let label = req.labels.first().cloned().unwrap_or_else(|| {
            req.gt
                .first()
                .and_then(|g| g.file_stem())
                .map_or("tracks".into(), |s| s.to_string_lossy().into_owned())
        });
        // The same duplicate-id rule as for a --pred run (and as for JSON-lines).
        let names: Vec<String> = req.gt.iter().map(|p| p.display().to_string()).collect();
        crate::eval::validate_predictions(&t, &names.join(", "))?;
        inputs.push((label, t));
    } else {
        let labels = run_labels(&req.pred, &req.labels)?;
        for (path, label) in req.pred.iter().zip(&labels) {
            inputs.push((label.clone(), load_pred(path, &src, opts, &mut *warn)?));
        }
    }
    let pred_names: Vec<String> = if req.pred.is_empty() {
        &req.gt
    } else {
        &req.pred
    }
    .iter()
    .map(|p| p.display().to_string())
    .collect();
    if !req.clips.is_empty() {
        let gt = src.gt_mut();
        for c in &req.clips {
            if !gt.sequences.contains_key(c) {
                return Err(EvalError::Input {
                    path: req
                        .gt
                        .first()
                        .map(|p| p.display().to_string())
                        .unwrap_or_default(),
                    msg: format!("no clip '{c}' in the ground truth"),
                }
                .into());
            }
        }
        gt.retain_sequences(&req.clips);
    }
    // Each run's sequences: those the GT lacks are ignored (warned), --clip keeps its clips.
    for (label, pred) in &mut inputs {
        let gt = src.gt();
        let unknown: Vec<&str> = pred
            .sequences
            .keys()
            .filter(|k| !gt.sequences.contains_key(*k))
            .map(String::as_str)
            .collect();
        if !unknown.is_empty() && req.clips.is_empty() {
            warn(format!(
                "run {label}: sequences not in the ground truth are ignored: {}",
                unknown.join(", ")
            ));
        }
        if !req.clips.is_empty() {
            pred.retain_sequences(&req.clips);
        }
    }
    // The region of interest, on GT and predictions alike, before anything else.
    let gt_name = req
        .gt
        .iter()
        .map(|p| p.display().to_string())
        .collect::<Vec<_>>()
        .join(", ");
    let roi_effect = {
        let empty = PointClouds::new();
        let (frames, gt) = match &mut src {
            GtSource::Mcap(m) => (&m.frames, &mut m.gt),
            GtSource::Jsonl(g) => (&empty, g),
        };
        let mut preds: Vec<&mut Predictions> = inputs.iter_mut().map(|i| &mut i.1).collect();
        apply_roi(&req.roi, frames, gt, &mut preds, &gt_name)?
    };
    let clouds = match &src {
        GtSource::Mcap(m) => Some(&m.frames),
        GtSource::Jsonl(_) => None,
    };
    if !req.roi.is_none() && roi_effect.gt_kept == 0 {
        warn(format!(
            "--roi {}: no GT object is inside the region",
            req.roi.describe()
        ));
    }
    let gt = src.gt();
    let (mp_sweep, iou_sweep) = if req.default_sweeps {
        (
            Some(
                sweeps
                    .min_points
                    .clone()
                    .unwrap_or_else(|| DEFAULT_MIN_POINTS_SWEEP.collect()),
            ),
            Some(
                sweeps
                    .iou
                    .clone()
                    .unwrap_or_else(|| eval::parse_range(DEFAULT_IOU_SWEEP).unwrap_or_default()),
            ),
        )
    } else {
        (sweeps.min_points.clone(), sweeps.iou.clone())
    };

    let mut rc = ReportConfig::new(
        cfg.clone(),
        gt_name,
        pred_names,
        inputs.iter().map(|i| i.0.clone()).collect(),
    );
    rc.clips = (!req.clips.is_empty()).then(|| req.clips.clone());
    rc.sweep_min_points = mp_sweep.clone();
    rc.sweep_iou = iou_sweep.clone();
    rc.sweep_threshold = req.sweep_threshold;
    rc.roi = req.roi.describe();
    rc.roi_min_fraction = req.roi.min_fraction;
    rc.breakdown_bins = req.bins.clone();

    let units = Units::of(gt, &req.bootstrap);
    let boot_on = req.bootstrap.resamples > 0 && !units.is_empty();
    if boot_on {
        rc.bootstrap = Some(BootstrapSummary {
            config: req.bootstrap.clone(),
            unit: units.unit,
            units: units.len(),
        });
    }
    // Each run: its evaluation, sweeps and breakdowns, then (bootstrap) its resamples.
    let steps = inputs.len() as u64 * if boot_on { 2 } else { 1 };
    let pb = crate::util::progress_bar(steps, "evaluating");
    if !req.progress {
        pb.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let mut runs = Vec::new();
    for (label, pred) in &inputs {
        pb.set_message(label.clone());
        let result = eval::evaluate(gt, pred, cfg)?;
        let op = match req.sweep_threshold {
            SweepThreshold::Fixed => eval::OperatingPoint::Fixed(result.combined.best_threshold),
            SweepThreshold::PerCell => eval::OperatingPoint::BestMota,
        };
        let sweep_min_points = match &mp_sweep {
            Some(v) => eval::sweep_grid(gt, pred, cfg, v, &[cfg.iou_threshold], op)?,
            None => Vec::new(),
        };
        let sweep_iou = match &iou_sweep {
            Some(v) => eval::sweep_grid(gt, pred, cfg, &[cfg.min_points], v, op)?,
            None => Vec::new(),
        };
        let sweep_grid = match (&sweeps.min_points, &sweeps.iou) {
            (Some(m), Some(i)) => eval::sweep_grid(gt, pred, cfg, m, i, op)?,
            _ => Vec::new(),
        };
        let outcome = eval::outcomes(gt, pred, cfg, eval::OperatingPoint::BestMota)?;
        let breakdowns = breakdown::breakdowns(&outcome, gt, pred, clouds, &req.bins);
        runs.push(RunReport {
            label: label.clone(),
            result,
            sweep_min_points,
            sweep_iou,
            sweep_grid,
            breakdowns: Some(breakdowns),
            bootstrap: None,
            roi_ignored: (!req.roi.is_none())
                .then(|| roi_effect.predictions_ignored.get(runs.len()).copied())
                .flatten(),
        });
        pb.inc(1);
    }
    let mut paired = Vec::new();
    if boot_on {
        let preds: Vec<&Predictions> = inputs.iter().map(|i| &i.1).collect();
        let mut boots = Vec::with_capacity(preds.len());
        for (i, p) in preds.iter().enumerate() {
            pb.set_message(format!(
                "{}: {} resamples",
                inputs[i].0, req.bootstrap.resamples
            ));
            boots.extend(eval::bootstrap(gt, &[*p], cfg, &req.bootstrap, &units)?);
            pb.inc(1);
        }
        let labels: Vec<String> = runs.iter().map(|r| r.label.clone()).collect();
        let points: Vec<&eval::BlockMetrics> = runs.iter().map(|r| &r.result.combined).collect();
        paired = PairedComparison::all(&labels, &boots, &points, req.bootstrap.level);
        for (r, b) in runs.iter_mut().zip(boots) {
            r.bootstrap = Some(b);
        }
    }
    rc.roi_gt_removed = roi_effect.gt_removed;
    pb.finish_and_clear();
    if runs.iter().all(|r| r.result.all_counts.n_gt == 0) {
        warn(format!(
            "the ground truth has no valid object (min points {}): MOTA and MODA are undefined",
            cfg.min_points
        ));
    }
    Ok(Report {
        config: rc,
        runs,
        paired,
        table_one: None,
    })
}

/// `protocol`'s configuration with `like`'s validity threshold, IoU threshold and id rules
/// (the choices a command makes for every protocol; the GT box rule stays the protocol's).
pub fn protocol_config(protocol: eval::Protocol, like: &EvalConfig) -> EvalConfig {
    let mut c = EvalConfig::for_protocol(protocol);
    c.min_points = like.min_points;
    c.iou_threshold = like.iou_threshold;
    c.id_rules = like.id_rules;
    c
}

/// The report's runs in Table I's layout under its own protocol and every other one
/// ([`crate::report::table_one`]). The other protocols re-read the inputs with their own GT
/// rules and evaluate the headline only (no sweeps, no bootstrap); their warnings repeat
/// the first pass's and are not shown again.
pub fn table_one(req: &EvalRequest, rep: &Report) -> Result<TableOne> {
    let own = &req.config;
    let mut blocks = vec![TableOneBlock {
        protocol: own.protocol,
        config: own.clone(),
        rows: rep
            .runs
            .iter()
            .map(|r| (r.label.clone(), r.result.combined.clone()))
            .collect(),
    }];
    for p in own.protocol.others() {
        let other = EvalRequest {
            config: protocol_config(p, own),
            sweeps: Vec::new(),
            default_sweeps: false,
            progress: false,
            bootstrap: BootstrapConfig {
                resamples: 0,
                ..req.bootstrap.clone()
            },
            ..req.clone()
        };
        let r = run(&other, &mut |_| {})?;
        blocks.push(TableOneBlock {
            protocol: p,
            config: other.config,
            rows: r
                .runs
                .into_iter()
                .map(|r| (r.label, r.result.combined))
                .collect(),
        });
    }
    Ok(TableOne { blocks })
}
