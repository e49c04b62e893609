//! `ratrack-eval`: point-IoU tracking metrics, sweeps, CSV, plots and a readable report.
//!
//! Exit codes: 0 success, 2 bad input or usage, 1 any other failure (`ratrack::cli`).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::Parser;
use ratrack::cli::{self, VerbosityFlags};
use ratrack::dataset::BoxRule;
use ratrack::eval::breakdown::{parse_edges, BinSpec};
use ratrack::eval::region::Roi;
use ratrack::eval::{
    BootstrapConfig, BootstrapUnit, EvalConfig, IdRules, Protocol, SweepThreshold,
};
use ratrack::pipeline::evaluate::{self, EvalRequest};
use ratrack::report;

// mimalloc: the Rerun SDK and the evaluation allocate many small, short-lived buffers from
// several threads, where glibc's malloc spent a fifth of a `--rerun` replay (see Cargo.toml).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

#[derive(Parser, Debug)]
#[command(
    name = "ratrack-eval",
    version,
    about = "Point-IoU multi-object tracking metrics (sAMOTA, AMOTA, AMOTP, MOTA, MODA, MOTP, MT, ML, IDS, FRAG, HOTA, ...) with sweeps and a report",
    after_help = "Inputs are chosen by what the path is: *.mcap (or a directory of them) is a ratrack log (GT from the labels: radar points inside each moving object's box; tracks from /ratrack/tracks), a directory of <clip>/<frame:05>.txt is a RaTrack result directory, anything else is JSON-lines (GT lines {\"seq\", \"frame\", \"gt_id\", \"points\"}, prediction lines {\"seq\", \"frame\", \"track_id\", \"confidence\", \"points\"}).\n\nExamples:\n  ratrack-eval --gt replay_out.mcap --out reports/run/\n  ratrack-eval --gt logs/ --pred results/ --protocol ratrack2024 --json\n  ratrack-eval --gt gt.jsonl --pred a.jsonl --pred b.jsonl --label A --label B --out reports/ab/\n  ratrack-eval --gt logs/ --pred a/ --pred b/ --roi camera-fov --bootstrap 2000 --out reports/fov/\n  ratrack-eval --gt runs/classical --pred runs/classical --pred runs/ab3dmot --table-one --out reports/cmp/"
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
    /// Name of each run, in --pred order (default: the file name). Without --pred, one --label
    /// may name the tracks of a --gt log written by `ratrack-replay --out`; otherwise it is an error.
    #[arg(long, value_name = "NAME")]
    label: Vec<String>,
    /// standard (every unmatched prediction is an FP) or ratrack2024 (the deleted RaTrack evaluator).
    #[arg(long, value_enum, default_value_t = Protocol::Standard)]
    protocol: Protocol,
    /// How labels become GT boxes: standard (upright in the radar frame, lifted by h/2),
    /// devkit (the VoD devkit's corners, upright along LiDAR z) or ratrack2024 (RaTrack's box:
    /// not lifted, tilted with T_radar_lidar) [default: the protocol's].
    #[arg(long, value_enum, value_name = "RULE")]
    gt_box: Option<BoxRule>,
    /// ID-switch/fragmentation rules: kitti (AB3DMOT, the default) or clear (py-motmetrics).
    #[arg(long, value_enum, default_value_t = IdRules::Kitti)]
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
    /// Region of interest, applied to GT and predictions alike: none (default), camera-fov
    /// (points that project into VoD's 1936x1216 image: the annotated area), azimuth=A:B
    /// (degrees, radar frame), range=R0:R1 (m). Repeat or join with ',' to combine. An object
    /// outside is removed (GT) or ignored (prediction: no TP, no FP). Needs MCAP ground truth.
    #[arg(long, value_name = "REGION")]
    roi: Vec<String>,
    /// An object is inside the --roi when at least this share of its distinct points is.
    #[arg(long, value_name = "F", default_value_t = ratrack::eval::region::DEFAULT_MIN_FRACTION)]
    roi_min_fraction: f64,
    /// Range breakdown bin edges in metres (the last bin is open) [default: 0,10,20,30,50].
    #[arg(long, value_name = "EDGES")]
    range_bins: Option<String>,
    /// Radial-speed breakdown bin edges in m/s [default: 0,1,3,5,10].
    #[arg(long, value_name = "EDGES")]
    speed_bins: Option<String>,
    /// Points-per-object breakdown bin edges [default: 0,10,20,50].
    #[arg(long, value_name = "EDGES")]
    points_bins: Option<String>,
    /// Bootstrap resamples for the confidence intervals and paired comparisons (0: none)
    /// [default: 1000 with --out, else 0].
    #[arg(long, value_name = "N")]
    bootstrap: Option<usize>,
    /// What the bootstrap resamples: auto (clips from 10 clips on, else blocks), clip, block.
    #[arg(long, value_enum, value_name = "UNIT", default_value_t = BootstrapUnit::Auto)]
    bootstrap_unit: BootstrapUnit,
    /// Frames per bootstrap block.
    #[arg(long, value_name = "N", default_value_t = 25)]
    bootstrap_block: usize,
    /// Seed of the bootstrap draws (same seed, same intervals).
    #[arg(long, value_name = "SEED", default_value_t = 2024)]
    bootstrap_seed: u64,
    /// Confidence level of the intervals.
    #[arg(long, value_name = "LEVEL", default_value_t = 0.95)]
    ci_level: f64,
    /// Confidence threshold of the single-threshold metrics (MOTA, HOTA, MT/ML, ...) in the
    /// validity and IoU sweeps: fixed (the headline operating point's, in every cell) or
    /// per-cell (each cell's own best-MOTA threshold).
    #[arg(long, value_enum, value_name = "MODE", default_value_t = SweepThreshold::Fixed)]
    sweep_threshold: SweepThreshold,
    /// Also evaluate under the other protocol and show every run in the layout of the RaTrack
    /// paper's Table I (sAMOTA, AMOTA, AMOTP, MOTA, MODA, MT, ML, HOTA, IDS), one block per
    /// protocol: a section of report.md plus table1.md and table1.csv with --out, the table
    /// on stdout otherwise, `table_one` in --json.
    #[arg(long)]
    table_one: bool,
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
    #[command(flatten)]
    verbosity: VerbosityFlags,
}

const TOOL: &str = "ratrack-eval";

fn main() -> ExitCode {
    let args = Args::parse();
    args.verbosity.apply();
    ratrack::util::interrupt::install_cleanup(TOOL);
    match run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => cli::fail(TOOL, &e),
    }
}

fn run(args: Args) -> Result<()> {
    let mut config = EvalConfig::for_protocol(args.protocol);
    if let Some(m) = args.min_points {
        config.min_points = m;
    }
    if let Some(t) = args.iou {
        config.iou_threshold = t;
    }
    config.id_rules = args.id_rules;
    if let Some(b) = args.gt_box {
        config.gt_box = b;
    }
    if args.compare_gt_boxes {
        config.validate()?;
        let mut warn = |w: String| cli::warn(TOOL, w);
        let c = ratrack::eval::box_compare::compare_gt_boxes(&args.gt, &config, &mut warn)?;
        if args.json {
            println!("{}", serde_json::to_string_pretty(&c)?);
        } else {
            print!("{}", c.markdown());
        }
        return Ok(());
    }
    if let Some(out) = &args.out {
        use ratrack::util::{check_output_paths, OutputKind};
        let inputs: Vec<(&str, &std::path::Path)> = args
            .gt
            .iter()
            .map(|p| ("--gt", p.as_path()))
            .chain(args.pred.iter().map(|p| ("--pred", p.as_path())))
            .collect();
        check_output_paths(&inputs, &[("--out", out, OutputKind::Dir)])
            .map_err(ratrack::cli::UsageError)?;
    }
    let mut bins = BinSpec::default();
    for (flag, spec, edges) in [
        ("--range-bins", &args.range_bins, &mut bins.range_m),
        ("--speed-bins", &args.speed_bins, &mut bins.speed_mps),
        ("--points-bins", &args.points_bins, &mut bins.points),
    ] {
        if let Some(s) = spec {
            *edges = parse_edges(flag, s)?;
        }
    }
    let bootstrap = BootstrapConfig {
        resamples: args
            .bootstrap
            .unwrap_or(if args.out.is_some() { 1000 } else { 0 }),
        level: args.ci_level,
        seed: args.bootstrap_seed,
        unit: args.bootstrap_unit,
        block_frames: args.bootstrap_block,
        ..BootstrapConfig::default()
    };
    bootstrap.validate()?;
    let req = EvalRequest {
        gt: args.gt,
        pred: args.pred,
        labels: args.label,
        config,
        sweeps: args.sweep,
        clips: args.clip,
        default_sweeps: args.out.is_some(),
        progress: true,
        sweep_threshold: args.sweep_threshold,
        roi: Roi::parse(&args.roi, args.roi_min_fraction)?,
        bins,
        bootstrap,
    };
    cli::detail(format!("{TOOL}: configuration: {:?}", req.config));
    let started = std::time::Instant::now();
    let mut rep = evaluate::run(&req, &mut |w| cli::warn(TOOL, w))?;
    if args.table_one {
        rep.table_one = Some(evaluate::table_one(&req, &rep)?);
    }
    cli::detail(format!(
        "{TOOL}: evaluated in {:.2} s",
        started.elapsed().as_secs_f64()
    ));
    if let Some(dir) = &args.out {
        let files = report::write_dir(dir, &rep)
            .with_context(|| format!("writing the report to {}", dir.display()))?;
        cli::info(format!(
            "{TOOL}: wrote {} files to {}",
            files.len(),
            dir.display()
        ));
    }
    if args.json {
        print!("{}", report::json_text(&rep));
    } else if args.out.is_none() {
        match &rep.table_one {
            Some(t) => {
                let mut s = String::new();
                report::table_one::md_table_one(&mut s, t);
                print!("{s}");
            }
            None => print!("{}", report::text_summary(&rep)),
        }
    }
    Ok(())
}
