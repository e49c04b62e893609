//! Evaluation outputs: the `--json` object, CSV tables, SVG/PNG plots and a readable
//! `report.md`.
//!
//! Everything is rendered in memory first and then written file by file with
//! [`crate::util::write_atomic`], so a failure never leaves a half-written file, and the same
//! results give the same bytes (no timestamps, fixed row and column order, shortest
//! round-trip float formatting). Plots use the bundled DejaVu Sans (see
//! `DejaVuSans-LICENSE.txt`) through plotters' `ab_glyph` backend, so no system font library is
//! needed.

mod analysis;
#[cfg(feature = "plotters")]
mod plots;
pub mod table;
pub mod table_one;

use std::fmt::Write as _;
use std::path::Path;

use serde::Serialize;
use serde_json::{json, Value};

pub use table::{csv_table, TableError};
pub use table_one::{TableOne, TableOneBlock};

use crate::eval::breakdown::{BinSpec, Breakdowns};
use crate::eval::{
    BlockMetrics, BootstrapConfig, BootstrapRun, BootstrapUnit, EvalConfig, GridPoint, Interval,
    PairedComparison, RunResult, SweepRow, SweepThreshold, BOOTSTRAP_METRICS, RECALL_STEPS,
};

/// Everything in force for an evaluation (written as `config`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReportConfig {
    #[serde(flatten)]
    pub eval: EvalConfig,
    pub recall_steps: usize,
    pub mt_ratio_above: f64,
    pub ml_ratio_below: f64,
    pub hota_alphas: String,
    pub gt: String,
    pub pred: Vec<String>,
    pub labels: Vec<String>,
    pub clips: Option<Vec<String>>,
    pub sweep_min_points: Option<Vec<usize>>,
    pub sweep_iou: Option<Vec<f64>>,
    /// Where the sweep cells read their single-threshold metrics.
    pub sweep_threshold: SweepThreshold,
    /// The region of interest (`none`, or the `--roi` parts) and its inside fraction.
    pub roi: String,
    pub roi_min_fraction: f64,
    /// GT objects the region removed.
    pub roi_gt_removed: usize,
    pub breakdown_bins: BinSpec,
    /// `None`: no bootstrap.
    pub bootstrap: Option<BootstrapSummary>,
    pub tool: String,
}

/// The bootstrap as it was run: its parameters, what it resampled and how many units.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BootstrapSummary {
    #[serde(flatten)]
    pub config: BootstrapConfig,
    #[serde(rename = "resampled")]
    pub unit: BootstrapUnit,
    pub units: usize,
}

impl ReportConfig {
    pub fn new(eval: EvalConfig, gt: String, pred: Vec<String>, labels: Vec<String>) -> Self {
        Self {
            eval,
            recall_steps: RECALL_STEPS,
            mt_ratio_above: crate::eval::MT_RATIO,
            ml_ratio_below: crate::eval::ML_RATIO,
            hota_alphas: "0.05:0.95:0.05".into(),
            gt,
            pred,
            labels,
            clips: None,
            sweep_min_points: None,
            sweep_iou: None,
            sweep_threshold: SweepThreshold::default(),
            roi: "none".into(),
            roi_min_fraction: crate::eval::region::DEFAULT_MIN_FRACTION,
            roi_gt_removed: 0,
            breakdown_bins: BinSpec::default(),
            bootstrap: None,
            tool: format!("ratrack-eval {}", env!("CARGO_PKG_VERSION")),
        }
    }
}

/// One evaluated run (prediction set) with its optional sweeps.
#[derive(Debug, Clone, PartialEq)]
pub struct RunReport {
    pub label: String,
    pub result: RunResult,
    /// Combined metrics per validity threshold (at the configured IoU threshold).
    pub sweep_min_points: Vec<GridPoint>,
    /// Combined metrics per IoU threshold (at the configured validity threshold).
    pub sweep_iou: Vec<GridPoint>,
    /// Every (validity threshold, IoU threshold) combination, when both sweeps were asked for.
    pub sweep_grid: Vec<GridPoint>,
    /// By class, range, speed and size, at the operating point.
    pub breakdowns: Option<Breakdowns>,
    /// The run's bootstrap resamples.
    pub bootstrap: Option<BootstrapRun>,
    /// Predictions the region of interest ignored.
    pub roi_ignored: Option<usize>,
}

impl RunReport {
    /// The bootstrap interval of `m` at the report's level, if bootstrapped.
    pub fn interval(&self, m: crate::eval::BootstrapMetric, level: f64) -> Option<Interval> {
        self.bootstrap.as_ref()?.interval(m, level)
    }
}

/// The input of every output writer.
#[derive(Debug, Clone, PartialEq)]
pub struct Report {
    pub config: ReportConfig,
    pub runs: Vec<RunReport>,
    /// Every pair of runs on every bootstrapped metric (two or more runs, bootstrap on).
    pub paired: Vec<PairedComparison>,
    /// The runs in Table I's layout under every protocol (`--table-one`).
    pub table_one: Option<TableOne>,
}

impl Report {
    /// The bootstrap's confidence level, when there was one.
    pub fn level(&self) -> Option<f64> {
        self.config.bootstrap.as_ref().map(|b| b.config.level)
    }
}

/// One run in the `--json` shape (field order as serialised).
#[derive(Serialize)]
struct RunJson<'a> {
    #[serde(skip_serializing_if = "Option::is_none")]
    label: Option<&'a str>,
    combined: &'a BlockMetrics,
    all_tracks: &'a BlockMetrics,
    per_clip: &'a std::collections::BTreeMap<String, BlockMetrics>,
    sweep: &'a [SweepRow],
    #[serde(skip_serializing_if = "Option::is_none")]
    sweep_min_points: Option<&'a [GridPoint]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    sweep_iou: Option<&'a [GridPoint]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    sweep_grid: Option<&'a [GridPoint]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    breakdowns: Option<&'a Breakdowns>,
    /// Bootstrap intervals of the combined metrics, by metric name.
    #[serde(skip_serializing_if = "Option::is_none")]
    intervals: Option<std::collections::BTreeMap<&'static str, Option<Interval>>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    roi_ignored_predictions: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    table_one: Option<&'a TableOne>,
    #[serde(skip_serializing_if = "Option::is_none")]
    config: Option<&'a ReportConfig>,
}

fn run_json<'a>(
    r: &'a RunReport,
    label: bool,
    config: Option<&'a ReportConfig>,
    level: Option<f64>,
) -> RunJson<'a> {
    let intervals = level.filter(|_| r.bootstrap.is_some()).map(|l| {
        BOOTSTRAP_METRICS
            .iter()
            .map(|&m| (m.name(), r.interval(m, l)))
            .collect()
    });
    RunJson {
        label: label.then_some(r.label.as_str()),
        combined: &r.result.combined,
        all_tracks: &r.result.all_tracks,
        per_clip: &r.result.per_clip,
        sweep: &r.result.sweep,
        sweep_min_points: (!r.sweep_min_points.is_empty()).then_some(&r.sweep_min_points[..]),
        sweep_iou: (!r.sweep_iou.is_empty()).then_some(&r.sweep_iou[..]),
        sweep_grid: (!r.sweep_grid.is_empty()).then_some(&r.sweep_grid[..]),
        breakdowns: r.breakdowns.as_ref(),
        intervals,
        roi_ignored_predictions: r.roi_ignored,
        table_one: None,
        config,
    }
}

#[derive(Serialize)]
struct MultiJson<'a> {
    runs: Vec<RunJson<'a>>,
    #[serde(skip_serializing_if = "<[_]>::is_empty")]
    paired: &'a [PairedComparison],
    #[serde(skip_serializing_if = "Option::is_none")]
    table_one: Option<&'a TableOne>,
    config: &'a ReportConfig,
}

/// The `--json` object. One run: `combined`, `all_tracks`, `per_clip`, `sweep`, `breakdowns`,
/// `intervals` (with a bootstrap), `config` (plus `sweep_min_points` / `sweep_iou` when those
/// sweeps were asked for). Several runs: `runs` (a list of `{label, combined, …}`), `paired`
/// (with a bootstrap) and `config`.
pub fn json_value(rep: &Report) -> Value {
    serde_json::from_str(&json_text(rep)).unwrap_or(Value::Null)
}

/// Pretty JSON text with a final newline (keys in definition order, not sorted).
pub fn json_text(rep: &Report) -> String {
    let level = rep.level();
    let r = if rep.runs.len() == 1 {
        let mut one = run_json(&rep.runs[0], false, Some(&rep.config), level);
        one.table_one = rep.table_one.as_ref();
        serde_json::to_string_pretty(&one)
    } else {
        serde_json::to_string_pretty(&MultiJson {
            runs: rep
                .runs
                .iter()
                .map(|r| run_json(r, true, None, level))
                .collect(),
            paired: &rep.paired,
            table_one: rep.table_one.as_ref(),
            config: &rep.config,
        })
    };
    let mut s = r.unwrap_or_else(|_| "{}".into());
    s.push('\n');
    s
}

/// A row of `summary.csv`.
#[derive(Serialize, Default)]
struct SummaryRow {
    run: String,
    clip: String,
    #[serde(flatten)]
    metrics: BlockMetrics,
    /// The bootstrap intervals (COMBINED rows of a bootstrapped report; empty otherwise).
    #[serde(flatten)]
    intervals: analysis::IntervalColumns,
    /// The region of interest the row was evaluated in (`none`: everywhere).
    roi: String,
}

/// A row of `sweep_min_points.csv`, `sweep_iou.csv` and `sweep_grid.csv`.
#[derive(Serialize, Default)]
struct SweepTableRow {
    run: String,
    min_points: usize,
    iou_threshold: f64,
    #[serde(flatten)]
    metrics: BlockMetrics,
    roi: String,
}

/// A row of `recall_curve.csv`.
#[derive(Serialize, Default)]
struct RecallCurveRow {
    run: String,
    #[serde(flatten)]
    row: SweepRow,
    roi: String,
}

/// `summary.csv`: per run, one row per clip plus `COMBINED` (fractions, counts as integers).
pub fn summary_csv(rep: &Report) -> Result<Vec<u8>, TableError> {
    let mut rows = Vec::new();
    for r in &rep.runs {
        for (clip, b) in &r.result.per_clip {
            rows.push(SummaryRow {
                run: r.label.clone(),
                clip: clip.clone(),
                metrics: b.clone(),
                intervals: analysis::IntervalColumns::default(),
                roi: rep.config.roi.clone(),
            });
        }
        rows.push(SummaryRow {
            run: r.label.clone(),
            clip: "COMBINED".into(),
            metrics: r.result.combined.clone(),
            intervals: analysis::IntervalColumns::of(r, rep.level()),
            roi: rep.config.roi.clone(),
        });
    }
    csv_table(&rows)
}

fn sweep_csv(
    rep: &Report,
    pick: impl Fn(&RunReport) -> &Vec<GridPoint>,
) -> Result<Vec<u8>, TableError> {
    let mut rows = Vec::new();
    for r in &rep.runs {
        for g in pick(r) {
            rows.push(SweepTableRow {
                run: r.label.clone(),
                min_points: g.min_points,
                iou_threshold: g.iou_threshold,
                metrics: g.combined.clone(),
                roi: rep.config.roi.clone(),
            });
        }
    }
    csv_table(&rows)
}

/// `recall_curve.csv`: the recall sweep rows of every run.
pub fn recall_curve_csv(rep: &Report) -> Result<Vec<u8>, TableError> {
    let mut rows = Vec::new();
    for r in &rep.runs {
        for s in &r.result.sweep {
            rows.push(RecallCurveRow {
                run: r.label.clone(),
                row: s.clone(),
                roi: rep.config.roi.clone(),
            });
        }
    }
    csv_table(&rows)
}

fn pct(v: f64) -> String {
    format!("{:.2}", v * 100.0)
}

/// An optional percentage; an undefined value is written `–`, never 0.
fn pcto(v: Option<f64>) -> String {
    v.map(pct).unwrap_or_else(|| "–".into())
}

fn thr(v: Option<f64>) -> String {
    v.map(|t| format!("{t:.6}"))
        .unwrap_or_else(|| "none (all tracks)".into())
}

fn md_block_table(out: &mut String, first_col: &str, rows: &[(String, &BlockMetrics)]) {
    let _ = writeln!(
        out,
        "| {first_col} | conf. thr. | sAMOTA | AMOTA | AMOTP | MOTA | MODA | MOTP | HOTA | DetA | AssA | MT | PT | ML | Prec. | Recall | F1 | IDS | FRAG | TP | FP | FN |"
    );
    let _ = writeln!(out, "|---|{}", "---:|".repeat(21));
    for (name, b) in rows {
        let _ = writeln!(
            out,
            "| {name} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            short_thr(b.best_threshold),
            pct(b.samota),
            pct(b.amota),
            pct(b.amotp),
            pcto(b.mota),
            pcto(b.moda),
            pcto(b.motp),
            pct(b.hota),
            pct(b.deta),
            pct(b.assa),
            pcto(b.mt),
            pcto(b.pt),
            pcto(b.ml),
            pcto(b.precision),
            pcto(b.recall),
            pcto(b.f1),
            b.ids,
            b.frag,
            b.tp,
            b.fp,
            b.fn_
        );
    }
    out.push('\n');
}

/// A confidence threshold in a table cell (`all` when every track is kept).
fn short_thr(t: Option<f64>) -> String {
    t.map(|t| format!("{t:.4}")).unwrap_or_else(|| "all".into())
}

fn md_sweep_table(
    out: &mut String,
    key: &str,
    rep: &Report,
    pick: impl Fn(&RunReport) -> &Vec<GridPoint>,
) {
    let _ = writeln!(out, "| run | {key} | sAMOTA | AMOTA | MOTA | MODA | HOTA | MT | ML | IDS | FP | FN | conf. thr. |");
    let _ = writeln!(out, "|---|---:|{}", "---:|".repeat(11));
    for r in &rep.runs {
        for g in pick(r) {
            let b = &g.combined;
            let x = if key == "min points" {
                g.min_points.to_string()
            } else {
                format!("{}", g.iou_threshold)
            };
            let _ = writeln!(
                out,
                "| {} | {x} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                r.label,
                pct(b.samota),
                pct(b.amota),
                pcto(b.mota),
                pcto(b.moda),
                pct(b.hota),
                pcto(b.mt),
                pcto(b.ml),
                b.ids,
                b.fp,
                b.fn_,
                short_thr(b.best_threshold)
            );
        }
    }
    out.push('\n');
}

/// The readable `report.md`.
pub fn report_md(rep: &Report) -> String {
    let c = &rep.config;
    let mut o = String::new();
    let names: Vec<&str> = rep.runs.iter().map(|r| r.label.as_str()).collect();
    let _ = writeln!(o, "# Tracking evaluation: {}\n", names.join(", "));
    let _ = writeln!(
        o,
        "Point-IoU multi-object tracking metrics computed by `{}` with the **{}** protocol. \
         Ground truth: `{}`. All values are percentages unless they are counts.\n",
        c.tool,
        c.eval.protocol.name(),
        c.gt
    );
    let _ = writeln!(o, "{}\n", protocol_text(&c.eval));
    if let Some(t) = &rep.table_one {
        table_one::md_table_one(&mut o, t);
    }
    analysis::md_roi(&mut o, rep);

    let _ = writeln!(o, "## Operating point\n");
    let _ = writeln!(
        o,
        "The single-threshold metrics (MOTA, MODA, MOTP, MT/PT/ML, IDS, FRAG, TP/FP/FN, \
         precision, recall, F1, HOTA) are reported at the confidence threshold of the recall \
         sweep with the highest MOTA (tracks whose mean confidence is below it are removed). \
         sAMOTA, AMOTA and AMOTP average over the {RECALL_STEPS} recall steps of the sweep; \
         recall levels that the tracker never reaches count as 0.\n"
    );
    let _ = writeln!(o, "| run | predictions | best-MOTA threshold | recall there | max recall reached (all tracks) | sweep points |");
    let _ = writeln!(o, "|---|---|---:|---:|---:|---:|");
    for (i, r) in rep.runs.iter().enumerate() {
        let _ = writeln!(
            o,
            "| {} | `{}` | {} | {} | {} | {} / {RECALL_STEPS} |",
            r.label,
            c.pred.get(i).map(String::as_str).unwrap_or(""),
            thr(r.result.combined.best_threshold),
            pcto(r.result.combined.recall),
            pcto(r.result.all_tracks.recall),
            r.result.combined.num_sweep_points
        );
    }
    o.push('\n');

    for r in &rep.runs {
        if r.result.tied_frames > 0 || r.result.tie_unchecked_frames > 0 {
            let unchecked = if r.result.tie_unchecked_frames > 0 {
                format!(
                    "; {} frames had a component too large to check",
                    r.result.tie_unchecked_frames
                )
            } else {
                String::new()
            };
            let _ = writeln!(
                o,
                "Run {}: in {} of {} frames the optimal GT–prediction assignment is not unique \
                 (all tracks kept), so the matches there depend on the solver's tie-breaking{unchecked}.\n",
                r.label, r.result.tied_frames, r.result.num_frames
            );
        }
    }
    let _ = writeln!(
        o,
        "## Results at the operating point (all clips combined)\n"
    );
    let rows: Vec<(String, &BlockMetrics)> = rep
        .runs
        .iter()
        .map(|r| (r.label.clone(), &r.result.combined))
        .collect();
    md_block_table(&mut o, "run", &rows);
    analysis::md_intervals(&mut o, rep);
    analysis::md_paired(&mut o, rep);
    let _ = writeln!(
        o,
        "## Results with every track kept (no confidence threshold)\n"
    );
    let rows: Vec<(String, &BlockMetrics)> = rep
        .runs
        .iter()
        .map(|r| (r.label.clone(), &r.result.all_tracks))
        .collect();
    md_block_table(&mut o, "run", &rows);

    let _ = writeln!(o, "## Per clip\n");
    let _ = writeln!(
        o,
        "Each clip is evaluated on its own (its own recall sweep and best threshold).\n"
    );
    for r in &rep.runs {
        if rep.runs.len() > 1 {
            let _ = writeln!(o, "### {}\n", r.label);
        }
        let mut rows: Vec<(String, &BlockMetrics)> = r
            .result
            .per_clip
            .iter()
            .map(|(k, b)| (k.clone(), b))
            .collect();
        rows.push(("**COMBINED**".into(), &r.result.combined));
        md_block_table(&mut o, "clip", &rows);
    }

    analysis::md_breakdowns(&mut o, rep);
    let _ = writeln!(o, "## Recall curve\n");
    let _ = writeln!(
        o,
        "MOTA, false positives and false negatives at each point of the recall sweep, against \
         the nominal (normalised) recall r of that point.\n"
    );
    if cfg!(feature = "plotters") {
        let _ = writeln!(o, "![recall curve](recall_curve.svg)\n");
    }
    if rep.runs.iter().any(|r| !r.sweep_min_points.is_empty()) {
        let _ = writeln!(
            o,
            "## Sensitivity to the validity threshold (minimum points per object)\n"
        );
        let _ = writeln!(
            o,
            "Objects with fewer points are removed before matching (GT{}). IoU threshold {}. {}\n",
            if c.eval.filter_predictions {
                " and predictions"
            } else {
                " only"
            },
            c.eval.iou_threshold,
            analysis::sweep_threshold_text(c.sweep_threshold)
        );
        if cfg!(feature = "plotters") {
            let _ = writeln!(o, "![metrics vs min points](sweep_min_points.svg)\n");
        }
        md_sweep_table(&mut o, "min points", rep, |r| &r.sweep_min_points);
    }
    if rep.runs.iter().any(|r| !r.sweep_iou.is_empty()) {
        let _ = writeln!(o, "## Sensitivity to the point-IoU threshold\n");
        let _ = writeln!(
            o,
            "A GT object and a prediction may be matched when their point IoU is at least the \
             threshold. Validity threshold {} points. {}\n",
            c.eval.min_points,
            analysis::sweep_threshold_text(c.sweep_threshold)
        );
        if cfg!(feature = "plotters") {
            let _ = writeln!(o, "![metrics vs IoU threshold](sweep_iou.svg)\n");
        }
        md_sweep_table(&mut o, "IoU thr.", rep, |r| &r.sweep_iou);
    }
    if rep.runs.iter().any(|r| !r.sweep_grid.is_empty()) {
        let _ = writeln!(
            o,
            "Every combination of the two sweeps is in `sweep_grid.csv` (one row per run, validity \
             threshold and IoU threshold).\n"
        );
    }

    let _ = writeln!(o, "## Configuration\n");
    let _ = writeln!(o, "| parameter | value |");
    let _ = writeln!(o, "|---|---|");
    if let Value::Object(m) = json!(c) {
        for (k, v) in m {
            let _ = writeln!(o, "| {k} | `{}` |", v);
        }
    }
    o.push('\n');
    let _ = writeln!(o, "## Definitions\n");
    let _ = writeln!(
        o,
        "* Objects are sets of radar point indices; point IoU = |G∩P| / |G∪P|.\n\
         * Per frame, GT and predictions are matched by the Hungarian method: most matches \
         first, then the largest IoU sum, only pairs with IoU ≥ the threshold.\n\
         * MOTA = 1 − (FN + FP + IDS)/N, MODA = 1 − (FN + FP)/N (not clipped), MOTP = mean IoU \
         of the matches; N = number of valid GT objects.\n\
         * IDS and FRAG follow the KITTI/AB3DMOT trajectory rules; MT: tracked in more than 80 % \
         of its frames, ML: less than 20 %, PT: the rest (fractions of the GT trajectories).\n\
         * sAMOTA = Σ sMOTA_r / 40, AMOTA = Σ MOTA_r / 40, AMOTP = Σ MOTP_r / 40 over the AB3DMOT \
         recall sweep (a track's score is its mean confidence; whole tracks below the threshold \
         are removed); sMOTA_r = clip(1 − (FN + FP + IDS − (1 − r)·N)/(r·N), 0, 1).\n\
         * HOTA, DetA, AssA: TrackEval's definitions on point IoU, averaged over α = 0.05 … 0.95.\n\
         * A value with a zero denominator (MOTA without GT, precision without predictions, \
         MOTP without matches, MT/ML without GT trajectories) is undefined: `–` here, an empty \
         CSV cell, `null` in JSON and a gap in the plots, never 0.\n\
         * Files: `summary.csv`, `recall_curve.csv`, `sweep_min_points.csv`, `sweep_iou.csv`, \
         `breakdown_*.csv`, `paired.csv`, `metrics.json` hold the same numbers as fractions in \
         [0, 1]."
    );
    o
}

fn protocol_text(c: &EvalConfig) -> String {
    match c.protocol {
        crate::eval::Protocol::Standard => "Protocol `standard`: every unmatched prediction is a \
             false positive; objects below the validity threshold are removed from GT and \
             predictions alike; each track's mean confidence is computed once."
            .into(),
        crate::eval::Protocol::Ratrack2024 => {
            "Protocol `ratrack2024` reproduces the deleted RaTrack \
             evaluator: per clip the first two GT frames and, separately, the first two result \
             frames are skipped; GT boxes are RaTrack's (the label location as the centre, not \
             lifted by h/2, tilted with the LiDAR extrinsics); a rider with 5 points of its own \
             keeps its id and takes every point of the label file's last other line; common \
             points are counted as coordinate pairs, duplicates included; predictions are not \
             filtered by size; an unmatched prediction is only a false positive if it was \
             matched in an earlier pass of the sweep (the KITTI 25-px height rule ignores every \
             other point-only prediction), and track means are re-averaged in every pass. Its \
             numbers are not comparable with `standard` ones: FP is close to 0."
                .into()
        }
    }
}

/// Write the whole report directory: summary.csv, sweep_min_points.csv, sweep_iou.csv,
/// recall_curve.csv, metrics.json, report.md and the plots (SVG and PNG). Every file is
/// rendered before the first one is written; each is written atomically.
pub fn write_dir(dir: &Path, rep: &Report) -> anyhow::Result<Vec<std::path::PathBuf>> {
    use anyhow::Context;
    let mut files: Vec<(String, Vec<u8>)> = vec![
        ("summary.csv".into(), summary_csv(rep)?),
        (
            "sweep_min_points.csv".into(),
            sweep_csv(rep, |r| &r.sweep_min_points)?,
        ),
        ("sweep_iou.csv".into(), sweep_csv(rep, |r| &r.sweep_iou)?),
        ("recall_curve.csv".into(), recall_curve_csv(rep)?),
    ];
    if rep.runs.iter().any(|r| !r.sweep_grid.is_empty()) {
        files.push(("sweep_grid.csv".into(), sweep_csv(rep, |r| &r.sweep_grid)?));
    }
    files.extend(analysis::csv_files(rep)?);
    if let Some(t) = &rep.table_one {
        let mut md = String::new();
        table_one::md_table_one(&mut md, t);
        files.push(("table1.csv".into(), table_one::table_one_csv(rep, t)?));
        files.push(("table1.md".into(), md.into_bytes()));
    }
    files.extend([
        ("metrics.json".into(), json_text(rep).into_bytes()),
        ("report.md".into(), report_md(rep).into_bytes()),
    ]);
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    #[cfg(feature = "plotters")]
    {
        let scratch = tempfile::Builder::new()
            .prefix(".ratrack-eval-plots.")
            .tempdir_in(dir)
            .with_context(|| format!("creating a scratch directory in {}", dir.display()))?;
        let _registered = crate::util::cleanup::register(scratch.path());
        files.extend(plots::render_all(rep, scratch.path())?);
    }
    let mut written = Vec::new();
    for (name, bytes) in &files {
        let p = dir.join(name);
        crate::util::write_atomic(&p, bytes).with_context(|| format!("writing {}", p.display()))?;
        written.push(p);
    }
    Ok(written)
}

/// A plain-text summary for the terminal.
pub fn text_summary(rep: &Report) -> String {
    let mut o = String::new();
    if rep.config.roi != "none" {
        let _ = writeln!(
            o,
            "region of interest: {} ({} GT objects outside removed)",
            rep.config.roi, rep.config.roi_gt_removed
        );
    }
    let _ = writeln!(
        o,
        "{:<16} {:>7} {:>7} {:>7} {:>7} {:>7} {:>7} {:>7} {:>6} {:>6} {:>6} {:>7} {:>7}  best thr",
        "run/clip",
        "sAMOTA",
        "AMOTA",
        "AMOTP",
        "MOTA",
        "MODA",
        "HOTA",
        "MT",
        "ML",
        "IDS",
        "FRAG",
        "FP",
        "FN"
    );
    for r in &rep.runs {
        let mut rows: Vec<(String, &BlockMetrics)> = r
            .result
            .per_clip
            .iter()
            .map(|(k, b)| (format!("  {k}"), b))
            .collect();
        rows.insert(0, (r.label.clone(), &r.result.combined));
        for (name, b) in rows {
            let _ = writeln!(
                o,
                "{:<16} {:>7} {:>7} {:>7} {:>7} {:>7} {:>7} {:>7} {:>6} {:>6} {:>6} {:>7} {:>7}  {}",
                name,
                pct(b.samota),
                pct(b.amota),
                pct(b.amotp),
                pcto(b.mota),
                pcto(b.moda),
                pct(b.hota),
                pcto(b.mt),
                pcto(b.ml),
                b.ids,
                b.frag,
                b.fp,
                b.fn_,
                thr(b.best_threshold)
            );
        }
    }
    o
}
