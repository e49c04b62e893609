//! `ratrack-eval`: point-IoU tracking metrics, sweeps, CSV, plots and a readable report.
//!
//! Exit codes: 0 success, 2 bad input or usage, 1 any other failure.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::Parser;
use ratrack::dataset::BoxRule;
use ratrack::eval::gt::GtBuildOptions;
use ratrack::eval::inputs::{load_gt, load_pred, parse_sweeps, GtSource};
use ratrack::eval::{self, EvalConfig, EvalError, IdRules, Predictions, Protocol};
use ratrack::report::{self, Report, ReportConfig, RunReport};

#[derive(Parser, Debug)]
#[command(
    name = "ratrack-eval",
    version,
    about = "Point-IoU multi-object tracking metrics (sAMOTA, AMOTA, AMOTP, MOTA, MODA, MOTP, MT, ML, IDS, FRAG, HOTA, ...) with sweeps and a report",
    after_help = "Inputs are chosen by what the path is: *.mcap (or a directory of them) is a ratrack log (GT from the labels: radar points inside each moving object's box; tracks from /ratrack/tracks), a directory of <clip>/<frame:05>.txt is a RaTrack result directory, anything else is JSON-lines (GT lines {\"seq\", \"frame\", \"gt_id\", \"points\"}, prediction lines {\"seq\", \"frame\", \"track_id\", \"confidence\", \"points\"}).\n\nExamples:\n  ratrack-eval --gt replay_out.mcap --out reports/run/\n  ratrack-eval --gt logs/ --pred results/ --protocol ratrack2024 --json\n  ratrack-eval --gt gt.jsonl --pred a.jsonl --pred b.jsonl --label A --label B --out reports/ab/"
)]
struct Args {
    /// Ground truth: a ratrack MCAP log (or a directory of them, one per clip; repeatable), or
    /// a JSON-lines file. A log written by `ratrack-replay --out` also holds the tracks: then
    /// --pred may be left out.
    #[arg(long, value_name = "GT", required = true)]
    gt: Vec<PathBuf>,
    /// Predictions: a JSON-lines file, a RaTrack result directory (<clip>/<frame:05>.txt, needs
    /// an MCAP ground truth for the point coordinates) or replay-output MCAP logs; repeat for
    /// several runs.
    #[arg(long, value_name = "PRED")]
    pred: Vec<PathBuf>,
    /// Name of each run, in --pred order (default: the file name).
    #[arg(long, value_name = "NAME")]
    label: Vec<String>,
    /// standard (every unmatched prediction is an FP) or ratrack2024 (the deleted RaTrack evaluator).
    #[arg(long, default_value = "standard")]
    protocol: Protocol,
    /// How labels become GT boxes: standard (upright in the radar frame, lifted by h/2),
    /// devkit (the VoD devkit's corners, upright along LiDAR z) or ratrack2024 (RaTrack's box:
    /// not lifted, tilted with T_radar_lidar) [default: the protocol's].
    #[arg(long, value_enum, value_name = "RULE")]
    gt_box: Option<BoxRule>,
    /// ID-switch/fragmentation rules: kitti (AB3DMOT, the default) or clear (py-motmetrics).
    #[arg(long, value_name = "kitti|clear", default_value = "kitti")]
    id_rules: IdRules,
    /// Validity threshold: objects with fewer distinct points are removed [default: 5].
    #[arg(long, value_name = "N")]
    min_points: Option<usize>,
    /// Point-IoU match threshold (a pair matches if IoU >= T) [default: 0.25].
    #[arg(long, value_name = "T")]
    iou: Option<f64>,
    /// Parameter sweep: min-points=A:B[:STEP] or iou=A:B:STEP (repeatable). With --out, both
    /// default to min-points=1:10 and iou=0.05:0.95:0.05. Giving both also evaluates every
    /// combination (sweep_grid.csv, `sweep_grid` in --json).
    #[arg(long, value_name = "PARAM=A:B[:STEP]")]
    sweep: Vec<String>,
    /// Evaluate only these clips (repeatable).
    #[arg(long, value_name = "NAME")]
    clip: Vec<String>,
    /// Print the results as one JSON object on stdout.
    #[arg(long)]
    json: bool,
    /// Write summary.csv, sweep and recall CSVs, plots, metrics.json and report.md here.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Instead of evaluating: build the GT of the --gt logs under each box rule (standard,
    /// devkit, ratrack2024) and print how many GT objects change between them (Markdown, or
    /// JSON with --json).
    #[arg(long, conflicts_with_all = ["pred", "out", "gt_box"])]
    compare_gt_boxes: bool,
}

fn main() -> ExitCode {
    let args = Args::parse();
    match run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("ratrack-eval: error: {e:#}");
            if e.chain().any(|c| c.downcast_ref::<EvalError>().is_some()) {
                ExitCode::from(2)
            } else {
                ExitCode::from(1)
            }
        }
    }
}

fn labels(args: &Args) -> Result<Vec<String>> {
    if !args.label.is_empty() && args.label.len() != args.pred.len() {
        return Err(EvalError::Config(format!(
            "{} --label for {} --pred: give one label per run or none",
            args.label.len(),
            args.pred.len()
        ))
        .into());
    }
    if !args.label.is_empty() {
        return Ok(args.label.clone());
    }
    let stems: Vec<String> = args
        .pred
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
        args.pred.iter().map(|p| p.display().to_string()).collect()
    })
}

fn run(args: Args) -> Result<()> {
    let mut cfg = EvalConfig::for_protocol(args.protocol);
    if let Some(m) = args.min_points {
        cfg.min_points = m;
    }
    if let Some(t) = args.iou {
        cfg.iou_threshold = t;
    }
    cfg.id_rules = args.id_rules;
    if let Some(b) = args.gt_box {
        cfg.gt_box = b;
    }
    cfg.validate()?;
    let sweeps = parse_sweeps(&args.sweep)?;
    let opts = GtBuildOptions::for_config(&cfg);
    let mut warn = |w: String| eprintln!("ratrack-eval: warning: {w}");
    if args.compare_gt_boxes {
        let c = eval::box_compare::compare_gt_boxes(&args.gt, &cfg, &mut warn)?;
        if args.json {
            println!("{}", serde_json::to_string_pretty(&c)?);
        } else {
            print!("{}", c.markdown());
        }
        return Ok(());
    }
    let mut src = load_gt(&args.gt, opts, &mut warn)?;
    // Runs: each --pred, or the tracks stored in the GT logs.
    let mut inputs: Vec<(String, Predictions)> = Vec::new();
    let labels = if args.pred.is_empty() {
        Vec::new()
    } else {
        labels(&args)?
    };
    if args.pred.is_empty() {
        if args.label.len() > 1 {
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
            return Err(EvalError::Config(
                "--pred is required unless --gt is a log written by `ratrack-replay --out` (with /ratrack/tracks)"
                    .into(),
            )
            .into());
        };
        let label = args.label.first().cloned().unwrap_or_else(|| {
            args.gt[0]
                .file_stem()
                .map_or("tracks".into(), |s| s.to_string_lossy().into_owned())
        });
        inputs.push((label, t));
    } else {
        for (path, label) in args.pred.iter().zip(&labels) {
            inputs.push((label.clone(), load_pred(path, &src, opts, &mut warn)?));
        }
    }
    let pred_names: Vec<String> = if args.pred.is_empty() {
        args.gt.iter().map(|p| p.display().to_string()).collect()
    } else {
        args.pred.iter().map(|p| p.display().to_string()).collect()
    };
    let gt = src.gt_mut();
    if !args.clip.is_empty() {
        for c in &args.clip {
            if !gt.sequences.contains_key(c) {
                return Err(EvalError::Input {
                    path: args.gt[0].display().to_string(),
                    msg: format!("no clip '{c}' in the ground truth"),
                }
                .into());
            }
        }
        gt.retain_sequences(&args.clip);
    }
    let gt = src.gt();
    let (mp_sweep, iou_sweep) = if args.out.is_some() {
        (
            Some(
                sweeps
                    .min_points
                    .clone()
                    .unwrap_or_else(|| (1..=10).collect()),
            ),
            Some(
                sweeps
                    .iou
                    .clone()
                    .unwrap_or_else(|| eval::parse_range("0.05:0.95:0.05").unwrap_or_default()),
            ),
        )
    } else {
        (sweeps.min_points.clone(), sweeps.iou.clone())
    };

    let mut rc = ReportConfig::new(
        cfg.clone(),
        args.gt
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(", "),
        pred_names,
        inputs.iter().map(|i| i.0.clone()).collect(),
    );
    rc.clips = (!args.clip.is_empty()).then(|| args.clip.clone());
    rc.sweep_min_points = mp_sweep.clone();
    rc.sweep_iou = iou_sweep.clone();

    let pb = ratrack::util::progress_bar(inputs.len() as u64, "evaluating");
    let mut runs = Vec::new();
    for (label, mut pred) in inputs {
        pb.set_message(label.clone());
        let unknown: Vec<&String> = pred
            .sequences
            .keys()
            .filter(|k| !gt.sequences.contains_key(*k))
            .collect();
        if !unknown.is_empty() && args.clip.is_empty() {
            eprintln!(
                "ratrack-eval: warning: run {label}: sequences not in the ground truth are ignored: {}",
                unknown.iter().map(|s| s.as_str()).collect::<Vec<_>>().join(", ")
            );
        }
        if !args.clip.is_empty() {
            pred.retain_sequences(&args.clip);
        }
        let result = eval::evaluate(gt, &pred, &cfg)?;
        let sweep_min_points = match &mp_sweep {
            Some(v) => eval::sweep_grid(gt, &pred, &cfg, v, &[cfg.iou_threshold])?,
            None => Vec::new(),
        };
        let sweep_iou = match &iou_sweep {
            Some(v) => eval::sweep_grid(gt, &pred, &cfg, &[cfg.min_points], v)?,
            None => Vec::new(),
        };
        let sweep_grid = match (&sweeps.min_points, &sweeps.iou) {
            (Some(m), Some(i)) => eval::sweep_grid(gt, &pred, &cfg, m, i)?,
            _ => Vec::new(),
        };
        runs.push(RunReport {
            label,
            result,
            sweep_min_points,
            sweep_iou,
            sweep_grid,
        });
        pb.inc(1);
    }
    pb.finish_and_clear();
    let rep = Report { config: rc, runs };
    if let Some(dir) = &args.out {
        let files = report::write_dir(dir, &rep)
            .with_context(|| format!("writing the report to {}", dir.display()))?;
        eprintln!(
            "ratrack-eval: wrote {} files to {}",
            files.len(),
            dir.display()
        );
    }
    if args.json {
        print!("{}", report::json_text(&rep));
    } else if args.out.is_none() {
        print!("{}", report::text_summary(&rep));
    }
    if rep.runs.iter().all(|r| r.result.all_counts.n_gt == 0) {
        eprintln!(
            "ratrack-eval: warning: the ground truth has no valid object (min points {}): MOTA and MODA are undefined",
            cfg.min_points
        );
    }
    Ok(())
}
