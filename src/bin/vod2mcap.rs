//! vod2mcap: convert View-of-Delft radar frames to ratrack MCAP logs (Foxglove and Rerun open
//! them), list what a VoD root holds, or summarise a log.
//!
//! Exit status (`ratrack::cli`): 0 success, 1 runtime failure, 2 usage or bad input.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::{ArgGroup, Parser};

use ratrack::cli::{self, UsageError, VerbosityFlags};
use ratrack::dataset::select::parse_frame_range;
use ratrack::dataset::{select, FrameSelection, RadarVariant, SelectError, Split, VodRoot};
use ratrack::log::{
    convert_and_commit, plan_jobs, ConvertOptions, LogWriterOptions, OutputTarget, CHUNK_SIZE,
};
use ratrack::util::{check_output_paths, progress_bar, OutputKind};

// mimalloc: the Rerun SDK and the evaluation allocate many small, short-lived buffers from
// several threads, where glibc's malloc spent a fifth of a `--rerun` replay (see Cargo.toml).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

#[derive(Parser, Debug)]
#[command(
    name = "vod2mcap",
    version,
    about = "Convert View-of-Delft radar frames to MCAP logs (one per clip) that Foxglove and Rerun open",
    long_about = "Convert View-of-Delft radar frames to MCAP logs that Foxglove and Rerun open.\n\n\
        Channels: /radar/points (foxglove.PointCloud, the exact .bin floats), /tf (odom->radar ego pose, \
        radar->camera, camera->lidar), /labels/boxes (foxglove.SceneUpdate), /labels/objects (lossless JSON \
        labels), /vod/frame (per-frame JSON info). VoD has no timestamps: frame F is stamped \
        2021-01-01T00:00:00Z + F x 100 ms, and F is the message sequence number.",
    after_help = "Examples:\n  vod2mcap --vod view_of_delft_PUBLIC --list\n  \
        vod2mcap --vod view_of_delft_PUBLIC --split val --out-dir logs/\n  \
        vod2mcap --vod view_of_delft_PUBLIC --clip delft_1 --out delft_1.mcap\n  \
        vod2mcap --vod view_of_delft_PUBLIC --frames 544..700 --radar radar_5frames --out part.mcap\n  \
        vod2mcap --inspect delft_1.mcap",
    group(ArgGroup::new("select").args(["clip", "split", "frames"]).multiple(false)),
    group(ArgGroup::new("output").args(["out", "out_dir"]).multiple(false)),
)]
struct Cli {
    /// VoD root (the directory holding radar/, lidar/, ...).
    #[arg(long, value_name = "ROOT", required_unless_present = "inspect")]
    vod: Option<PathBuf>,

    /// Convert these clips (repeatable), e.g. delft_1.
    #[arg(long, value_name = "NAME", num_args = 1)]
    clip: Vec<String>,

    /// Convert every clip of a split.
    #[arg(long, value_enum)]
    split: Option<Split>,

    /// Convert frame ids A to B inclusive (A..B, A..=B or A-B), grouped by clip.
    #[arg(long, value_name = "A..B")]
    frames: Option<String>,

    /// Output file (the selection must lie in one clip).
    #[arg(long, value_name = "FILE.mcap")]
    out: Option<PathBuf>,

    /// Output directory: one <clip>.mcap per clip.
    #[arg(long, value_name = "DIR")]
    out_dir: Option<PathBuf>,

    /// Radar point clouds to convert.
    #[arg(long, value_enum, default_value_t = RadarVariant::Single)]
    radar: RadarVariant,

    /// List the clips (frame ranges, split, files present) and convert nothing.
    #[arg(long, conflicts_with_all = ["out", "out_dir", "inspect"])]
    list: bool,

    /// Summarise a ratrack MCAP log (metadata, frames, labels) and convert nothing.
    #[arg(long, value_name = "FILE.mcap", conflicts_with_all = ["vod", "clip", "split", "frames", "out", "out_dir"])]
    inspect: Option<PathBuf>,

    /// Target uncompressed MCAP chunk size in bytes.
    #[arg(long, value_name = "BYTES", default_value_t = CHUNK_SIZE, hide = true)]
    chunk_size: u64,

    /// Store the --vod path as given in the log's metadata (`source_root`). By default the
    /// metadata holds only the root's directory name, so the same dataset gives the same bytes
    /// however its path is spelled.
    #[arg(long)]
    record_source_path: bool,

    #[command(flatten)]
    verbosity: VerbosityFlags,
}

const TOOL: &str = "vod2mcap";

fn usage(msg: impl Into<String>) -> anyhow::Error {
    anyhow::Error::new(UsageError(msg.into()))
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    cli.verbosity.apply();
    ratrack::util::interrupt::install_cleanup(TOOL);
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => cli::fail(TOOL, &e),
    }
}

/// The dataset's name for the log's metadata: the canonical root's directory name, so
/// `./vod`, `vod/` and `/abs/vod` give the same bytes.
fn dataset_name(root: &std::path::Path) -> String {
    std::fs::canonicalize(root)
        .ok()
        .and_then(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()))
        .unwrap_or_else(|| root.display().to_string())
}

fn run(cli: Cli) -> Result<()> {
    if let Some(path) = &cli.inspect {
        let summary = ratrack::log::summarize(path)?;
        print!("{summary}");
        if let Some(t) = &summary.truncation {
            cli::warn(TOOL, t);
        }
        return Ok(());
    }
    let vod = cli
        .vod
        .clone()
        .ok_or_else(|| usage("--vod ROOT is required"))?;
    let root = VodRoot::open(&vod)?;
    if cli.list {
        print!(
            "{}",
            ratrack::dataset::select::inventory(&root, &cli.clip, cli.split)
        );
        return Ok(());
    }
    if !root.has_variant(cli.radar) {
        ratrack::usage_bail!(
            "{}: no {} tree (present: {})",
            vod.display(),
            cli.radar.name(),
            root.layout().present().join(", ")
        );
    }
    let selection = if !cli.clip.is_empty() {
        FrameSelection::Clips(cli.clip.clone())
    } else if let Some(split) = cli.split {
        FrameSelection::Split(split)
    } else if let Some(f) = &cli.frames {
        let (a, b) = parse_frame_range(f).map_err(usage)?;
        FrameSelection::Frames(a, b)
    } else {
        return Err(usage(
            "choose frames with --clip NAME, --split train|val|test or --frames A..B (or --list)",
        ));
    };
    let selected = match select(&root, &selection, cli.radar) {
        Ok(s) => s,
        Err(SelectError::Usage(m)) => return Err(usage(m)),
        Err(SelectError::Empty { message, warnings }) => {
            warnings.iter().for_each(|w| eprintln!("{w}"));
            ratrack::usage_bail!("{message}");
        }
    };
    selected.warnings.iter().for_each(|w| eprintln!("{w}"));
    let target = match (&cli.out, &cli.out_dir) {
        (Some(f), _) => OutputTarget::File(f.clone()),
        (None, Some(d)) => OutputTarget::Dir(d.clone()),
        (None, None) => return Err(usage("give --out FILE.mcap or --out-dir DIR (or --list)")),
    };
    let total = selected.frame_count();
    let jobs = plan_jobs(selected.clips, &target).map_err(usage)?;
    // No log may land on an input (a file of the dataset, through `..` or links) or on another.
    let outputs: Vec<(&str, &std::path::Path, OutputKind)> = jobs
        .iter()
        .map(|j| {
            (
                if cli.out.is_some() {
                    "--out"
                } else {
                    "--out-dir"
                },
                j.out.as_path(),
                OutputKind::File,
            )
        })
        .collect();
    check_output_paths(&[("--vod", &vod)], &outputs).map_err(usage)?;
    let options = ConvertOptions {
        variant: cli.radar,
        source_root: if cli.record_source_path {
            vod.display().to_string()
        } else {
            dataset_name(&vod)
        },
        writer: LogWriterOptions {
            library: format!("vod2mcap {}", env!("CARGO_PKG_VERSION")),
            chunk_size: cli.chunk_size.max(1),
            ..Default::default()
        },
        prefetch: true,
    };
    cli::detail(format!(
        "{TOOL}: {} frames in {} logs from {}",
        total,
        jobs.len(),
        vod.display()
    ));
    let started = std::time::Instant::now();
    let pb = progress_bar(total as u64, "vod2mcap");
    let result = convert_and_commit(&root, &jobs, &options, &target, |job, _, warnings| {
        pb.set_message(job.clip.name.clone());
        for w in warnings {
            pb.suspend(|| eprintln!("{w}"));
        }
        pb.inc(1);
    });
    pb.finish_and_clear();
    for (path, job) in result?.iter().zip(&jobs) {
        println!(
            "{}: {} frames of {} ({})",
            path.display(),
            job.frames.len(),
            job.clip.name,
            cli.radar.name()
        );
    }
    cli::detail(format!("{TOOL}: {:.2} s", started.elapsed().as_secs_f64()));
    Ok(())
}
