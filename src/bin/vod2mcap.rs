//! vod2mcap: convert View-of-Delft radar frames to ratrack MCAP logs (Foxglove and Rerun open
//! them), list what a VoD root holds, or summarise a log.
//!
//! Exit status: 0 success, 1 error, 2 usage error.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Result};
use clap::{ArgGroup, Parser};

use ratrack::dataset::select::parse_frame_range;
use ratrack::dataset::{select, FrameSelection, RadarVariant, SelectError, Split, VodRoot};
use ratrack::log::{
    convert_and_commit, plan_jobs, ConvertOptions, LogWriterOptions, OutputTarget, CHUNK_SIZE,
};
use ratrack::util::progress_bar;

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
}

/// A usage error (exit 2) found after argument parsing.
#[derive(Debug)]
struct Usage(String);
impl std::fmt::Display for Usage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}
impl std::error::Error for Usage {}

fn usage(msg: impl Into<String>) -> anyhow::Error {
    anyhow::Error::new(Usage(msg.into()))
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let _ = e.print();
            return ExitCode::from(e.exit_code().clamp(0, 255) as u8);
        }
    };
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("vod2mcap: error: {e:#}");
            if e.downcast_ref::<Usage>().is_some() {
                eprintln!("Run `vod2mcap --help` for usage.");
                ExitCode::from(2)
            } else {
                ExitCode::from(1)
            }
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    if let Some(path) = &cli.inspect {
        let summary = ratrack::log::summarize(path)?;
        print!("{summary}");
        if let Some(t) = &summary.truncation {
            eprintln!("warning: {t}");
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
        bail!(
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
            bail!(message);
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
    let options = ConvertOptions {
        variant: cli.radar,
        source_root: vod.display().to_string(),
        writer: LogWriterOptions {
            library: format!("vod2mcap {}", env!("CARGO_PKG_VERSION")),
            chunk_size: cli.chunk_size.max(1),
            ..Default::default()
        },
        prefetch: true,
    };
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
    Ok(())
}
