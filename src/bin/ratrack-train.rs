//! `ratrack-train`: train the RaTrack network, or check the training step against a golden
//! training set of the original code.
//!
//! ```text
//! ratrack-train --vod ROOT | --logs DIR --out RUN_DIR [--config train.toml | --schedule paper|ratrack2024]
//! ratrack-train --resume RUN_DIR
//! ratrack-train --print-config [--schedule ratrack2024] > train.toml
//! ratrack-train check --golden DIR [--forward DIR]
//! ratrack-train validate --weights FILE --vod ROOT | --logs DIR [--split val] [--json]
//! ```
//!
//! Ctrl-C (or SIGTERM) finishes the current step, saves a resumable checkpoint and exits with
//! 130; a second Ctrl-C exits at once (the run then resumes from its last save).
//!
//! Exit codes (`ratrack::cli`): 0 success (also a run stopped by `--epochs-this-run` /
//! `--steps-this-run`); 1 runtime failure, and `check`: a quantity above its tolerance (an
//! integer field at any step, a float at step 1); 2 usage or bad input; 130 interrupted
//! (resumable).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};
use ratrack::cli::{self, UsageError, VerbosityFlags};
use ratrack::train::golden::{compare, failures, format_table, run_with, summary, GoldenTrainSet};
use ratrack::train::Arithmetic;

// mimalloc: the Rerun SDK and the evaluation allocate many small, short-lived buffers from
// several threads, where glibc's malloc spent a fifth of a `--rerun` replay (see Cargo.toml).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

const TOOL: &str = "ratrack-train";
const EXIT_PARITY: u8 = 1;
const EXIT_INTERRUPTED: u8 = 130;

#[derive(Parser)]
#[command(
    name = "ratrack-train",
    version,
    about = "Train the RaTrack network (Track4D) and check the training step against the original",
    after_help = "Ctrl-C finishes the current step, saves a resumable checkpoint and exits (130).\n\
                  Exit codes: 0 ok, 1 runtime failure or (check) a quantity above its tolerance, \
                  2 usage or bad input, 130 interrupted (resume with --resume)."
)]
#[command(args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    train: TrainArgs,
    #[command(flatten)]
    verbosity: VerbosityFlags,
}

#[derive(Args)]
struct TrainArgs {
    /// VoD root (real or vod-synth) to train on (train split; validation on the val split).
    #[arg(long, conflicts_with_all = ["resume", "logs"])]
    vod: Option<PathBuf>,
    /// Or a directory of vod2mcap logs (one clip per .mcap; split from the log's metadata).
    #[arg(long, conflicts_with = "resume")]
    logs: Option<PathBuf>,
    /// Run directory (created; must not hold a run yet).
    #[arg(long, conflicts_with = "resume")]
    out: Option<PathBuf>,
    /// Training configuration (TOML, see --print-config); default: the --schedule preset.
    #[arg(long, conflicts_with = "resume")]
    config: Option<PathBuf>,
    /// Preset: `paper` (two stages, 16 + 8 epochs, standard GT) or `ratrack2024` (the
    /// original code's configuration and GT rules).
    #[arg(long, default_value = "paper")]
    schedule: String,
    /// Initial weights (checkpoint) instead of the seeded PyTorch-style initialisation.
    #[arg(long, conflicts_with = "resume")]
    init: Option<PathBuf>,
    /// Continue the run in this directory from its last finished epoch.
    #[arg(long)]
    resume: Option<PathBuf>,
    /// Stop after this many epochs (the run stays resumable).
    #[arg(long)]
    epochs_this_run: Option<usize>,
    /// Stop after this many training steps, mid-epoch if need be (the run stays resumable).
    #[arg(long)]
    steps_this_run: Option<u64>,
    /// Print the configuration (preset or --config) as TOML and exit.
    #[arg(long)]
    print_config: bool,
    /// Skip the end-of-training tracking evaluation (the final weights and the classical
    /// tracker replayed on the val split into RUN_DIR/tracking/).
    #[arg(long)]
    no_tracking_eval: bool,
}

#[derive(Subcommand)]
enum Command {
    /// Run a golden training set (train.json, train.safetensors, stage2_start.safetensors,
    /// frames.safetensors) through the port's training step and print the worst deviation
    /// per quantity against its tolerance.
    Check(CheckArgs),
    /// Motion-segmentation precision / recall / F1 and scene-flow EPE of a weight file on a
    /// split (eval mode, standard GT): the per-epoch validation, on any VoD root or logs.
    Validate(ValidateArgs),
}

#[derive(Args)]
struct ValidateArgs {
    /// Weights (safetensors or the original .t7).
    #[arg(long)]
    weights: PathBuf,
    /// VoD root (real or vod-synth).
    #[arg(long, conflicts_with = "logs")]
    vod: Option<PathBuf>,
    /// Or a directory of vod2mcap logs.
    #[arg(long)]
    logs: Option<PathBuf>,
    #[arg(long, default_value = "val")]
    split: String,
    /// The training configuration of the weights (e.g. RUN_DIR/config.toml, or the shipped
    /// model's config.toml): its `[model]` table (input velocity, temporal feature) is how the
    /// network is run. Default: the original's inputs. Every pair of the split is validated.
    #[arg(long)]
    config: Option<PathBuf>,
    /// The region whose points count, as `ratrack-eval --roi`: none (every point, the
    /// default) or camera-fov (VoD labels only what the camera sees), azimuth=A:B, range=R0:R1
    #[arg(long, default_value = "none", value_delimiter = ',')]
    roi: Vec<String>,
    /// The network's moving threshold (default: the config's `[model] moving_threshold`,
    /// else the original's 0.5).
    #[arg(long)]
    moving_threshold: Option<f64>,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct CheckArgs {
    /// Golden training set in the layout of tests/fixtures/ratrack-train.
    #[arg(long)]
    golden: PathBuf,
    /// The forward set holding its weights (weights.safetensors or weights.t7); default: the
    /// sibling directory `ratrack-forward`.
    #[arg(long)]
    forward: Option<PathBuf>,
    /// Accept step-1 deviations up to this multiple of the tolerance (1 = the set's rule).
    #[arg(long, default_value_t = 1.0)]
    max_ratio: f64,
    /// Print every step's table, not only the worst per quantity.
    #[arg(long)]
    all: bool,
    /// The arithmetic of the port's steps: `golden` (the parity rule) or `fast` (what
    /// training runs use by default; shows how far its rounding goes from the original's).
    #[arg(long, value_enum, default_value_t = Arithmetic::Golden)]
    arithmetic: Arithmetic,
}

fn main() -> ExitCode {
    // Before any thread exists (candle reads the variable itself).
    ratrack::train::ops::configure_training_threads();
    ratrack::util::allocator::keep_freed_memory();
    let cli = Cli::parse();
    cli.verbosity.apply();
    match cli.command {
        Some(Command::Check(a)) => check(&a),
        Some(Command::Validate(a)) => validate(&a),
        None => train(&cli.train),
    }
}

fn train(a: &TrainArgs) -> ExitCode {
    use ratrack::train::config::TrainConfig;
    use ratrack::train::run::{resume, train, DataSource, RunLimits, RunOptions};
    let progress = std::io::IsTerminal::is_terminal(&std::io::stderr())
        && ratrack::util::verbosity() > ratrack::util::Verbosity::Quiet;
    let mut interrupt = None;
    let run_dir = a.resume.clone().or_else(|| a.out.clone());
    let result = (|| -> anyhow::Result<Option<ratrack::train::run::RunSummary>> {
        let config = match &a.config {
            Some(p) => ratrack::train::run::read_config(p)?,
            None => TrainConfig::by_name(&a.schedule).ok_or_else(|| {
                UsageError(format!(
                    "--schedule: unknown preset '{}' (paper, ratrack2024)",
                    a.schedule
                ))
            })?,
        };
        if a.print_config {
            print!("{}", config.to_toml());
            return Ok(None);
        }
        let flag = ratrack::util::interrupt::install(
            "ratrack-train: finishing the current step, then saving a resumable checkpoint",
        )
        .map_err(|e| anyhow::anyhow!(e))?;
        interrupt = Some(flag.clone());
        let limits = RunLimits {
            epochs_this_run: a.epochs_this_run,
            steps_this_run: a.steps_this_run,
            interrupt: Some(flag),
        };
        if let Some(dir) = &a.resume {
            return Ok(Some(resume(dir, limits, progress)?));
        }
        let source = match (&a.vod, &a.logs) {
            (Some(v), _) => DataSource::Vod(v.clone()),
            (None, Some(l)) => DataSource::Logs(l.clone()),
            _ => ratrack::usage_bail!("give --vod ROOT or --logs DIR, and --out RUN_DIR (or --resume RUN_DIR, or the check subcommand)"),
        };
        let Some(out) = &a.out else {
            ratrack::usage_bail!("give --out RUN_DIR");
        };
        {
            use ratrack::util::{check_output_paths, OutputKind};
            let mut inputs = Vec::new();
            inputs.extend(a.vod.as_deref().map(|p| ("--vod", p)));
            inputs.extend(a.logs.as_deref().map(|p| ("--logs", p)));
            inputs.extend(a.init.as_deref().map(|p| ("--init", p)));
            inputs.extend(a.config.as_deref().map(|p| ("--config", p)));
            check_output_paths(&inputs, &[("--out", out, OutputKind::Dir)]).map_err(UsageError)?;
        }
        Ok(Some(train(&RunOptions {
            source,
            out: out.clone(),
            config,
            init_weights: a.init.clone(),
            limits,
            progress,
        })?))
    })();
    let result = result.and_then(|s| {
        if let (Some(s), Some(dir)) = (&s, &run_dir) {
            if s.finished && s.global_step > 0 && !a.no_tracking_eval {
                cli::info(format!(
                    "ratrack-train: tracking metrics on the val split -> {}",
                    dir.join("tracking").display()
                ));
                let t = ratrack::pipeline::train::finish_run(dir)?;
                print!("{}", ratrack::report::text_summary(&t.report));
            }
        }
        Ok(s)
    });
    match result {
        Ok(None) => ExitCode::SUCCESS,
        Ok(Some(s)) => {
            for e in &s.epochs {
                println!(
                    "epoch {:>3} {:<12} lr {:.3e}  loss {:.4} (seg {:.4} flow {:.4} tracking {:.4})  val F1 {:.3} EPE {:.3} m",
                    e.epoch, e.stage, e.lr, e.loss, e.seg, e.flow, e.tracking, e.val_f1, e.val_epe
                );
            }
            let interrupted =
                interrupt.is_some_and(|f| f.load(std::sync::atomic::Ordering::SeqCst));
            if s.finished {
                println!("finished ({} steps)", s.global_step);
            } else {
                println!(
                    "stopped after step {}{} (resumable with --resume)",
                    s.global_step,
                    if s.mid_epoch {
                        format!(", inside epoch {}", s.next_epoch)
                    } else {
                        String::new()
                    }
                );
            }
            if interrupted && !s.finished {
                ExitCode::from(EXIT_INTERRUPTED)
            } else {
                ExitCode::SUCCESS
            }
        }
        Err(e) => cli::fail(TOOL, &e),
    }
}

fn validate(a: &ValidateArgs) -> ExitCode {
    use ratrack::train::run::{validate_weights, DataSource};
    let result = (|| -> anyhow::Result<_> {
        let source = match (&a.vod, &a.logs) {
            (Some(v), _) => DataSource::Vod(v.clone()),
            (None, Some(l)) => DataSource::Logs(l.clone()),
            _ => ratrack::usage_bail!("give --vod ROOT or --logs DIR"),
        };
        let mut cfg = ratrack::train::config::TrainConfig::paper();
        if let Some(p) = &a.config {
            cfg.model = ratrack::train::run::read_config(p)?.model;
        }
        if let Some(t) = a.moving_threshold {
            cfg.model.moving_threshold = t;
        }
        cfg.validate().map_err(UsageError)?;
        let roi = ratrack::eval::region::Roi::parse(&a.roi, 0.5)
            .map_err(|e| UsageError(e.to_string()))?;
        validate_weights(&source, &a.split, &a.weights, &cfg, &roi)
    })();
    match result {
        Ok(v) if a.json => {
            println!("{}", serde_json::to_string_pretty(&v).unwrap_or_default());
            ExitCode::SUCCESS
        }
        Ok(v) => {
            println!(
                "{} split '{}': {} clips, {} pairs, {} points (region {}): motion precision {:.3} recall {:.3} F1 {:.3} (score > {}), scene-flow EPE {:.3} m",
                a.weights.display(),
                v.split,
                v.clips,
                v.pairs,
                v.points,
                v.roi,
                v.precision,
                v.recall,
                v.f1,
                v.threshold,
                v.epe
            );
            println!(
                "Doppler rule |v_r_compensated| > {} m/s on the same points: precision {:.3} recall {:.3} F1 {:.3}",
                v.doppler.threshold, v.doppler.precision, v.doppler.recall, v.doppler.f1
            );
            println!("network score threshold sweep:\n  threshold  precision  recall     F1");
            for r in &v.sweep {
                println!(
                    "  {:>9.2}  {:>9.3}  {:>6.3}  {:>5.3}",
                    r.threshold, r.precision, r.recall, r.f1
                );
            }
            ExitCode::SUCCESS
        }
        Err(e) => cli::fail("ratrack-train validate", &e),
    }
}

fn check(a: &CheckArgs) -> ExitCode {
    let forward = a.forward.clone().unwrap_or_else(|| {
        a.golden
            .parent()
            .map(|p| p.join("ratrack-forward"))
            .unwrap_or_else(|| PathBuf::from("ratrack-forward"))
    });
    let result = (|| -> anyhow::Result<_> {
        let set = GoldenTrainSet::load(&a.golden, &forward).map_err(cli::bad_input)?;
        let recs = run_with(&set, a.arithmetic)?;
        compare(&set, &recs)
    })();
    let rows = match result {
        Ok(r) => r,
        Err(e) => return cli::fail("ratrack-train check", &e),
    };
    if a.all {
        println!("{}", format_table(&rows));
    }
    print!("{}", summary(&rows));
    let bad = failures(&rows, a.max_ratio);
    if bad.is_empty() {
        println!(
            "ok: every integer field exact, every step-1 quantity within {}x its tolerance",
            a.max_ratio
        );
        ExitCode::SUCCESS
    } else {
        for r in &bad {
            eprintln!(
                "above tolerance: {}.{} {} ({:.3e} > {:.3e}, ratio {:.2}) {}",
                r.stage, r.step, r.name, r.worst, r.tol, r.ratio, r.detail
            );
        }
        ExitCode::from(EXIT_PARITY)
    }
}
