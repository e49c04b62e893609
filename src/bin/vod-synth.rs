//! `vod-synth`: write a synthetic View-of-Delft dataset in the exact VoD layout.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use ratrack::cli::{self, VerbosityFlags};
use ratrack::dataset::synth::{generate, SynthConfig};

// mimalloc: the Rerun SDK and the evaluation allocate many small, short-lived buffers from
// several threads, where glibc's malloc spent a fifth of a `--rerun` replay (see Cargo.toml).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// Write a synthetic View-of-Delft dataset (radar/ and lidar/ trees, calib, poses, label_2,
/// label_2_tracking, ImageSets, and the clip table ratrack_clips.csv) that the VoD devkit and
/// every ratrack command read like the real one. Same seed and flags give identical bytes.
///
/// Exit codes: 0 ok, 1 runtime failure (a write failed), 2 usage or bad input.
#[derive(Parser)]
#[command(version)]
struct Args {
    /// Output directory (must not exist, or be empty; written atomically).
    #[arg(long)]
    out: PathBuf,
    /// Random seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Number of clips (1-24; real clip names and first frame ids). The default is a small
    /// train + val set: delft_1, delft_2, delft_3, delft_14.
    #[arg(long, default_value_t = 4)]
    clips: usize,
    /// Frames per clip, capped at the real clip length (`--clips 24 --frames-per-clip 10000`
    /// gives the full 8,682-frame layout).
    #[arg(long, default_value_t = 150)]
    frames_per_clip: usize,
    /// Also write radar_3frames/ and radar_5frames/ (accumulated scans).
    #[arg(long)]
    accumulated: bool,
    /// Reproduce VoD's known broken pose files (00544 incomplete, 01312 empty, 06759 wrong yaw)
    /// where those frames are generated.
    #[arg(long)]
    quirks: bool,
    /// Replace OUT if it holds a dataset written by vod-synth.
    #[arg(long)]
    force: bool,
    #[command(flatten)]
    verbosity: VerbosityFlags,
}

fn main() -> ExitCode {
    let a = Args::parse();
    a.verbosity.apply();
    ratrack::util::interrupt::install_cleanup("vod-synth");
    let cfg = SynthConfig {
        seed: a.seed,
        clips: a.clips,
        frames_per_clip: a.frames_per_clip,
        accumulated: a.accumulated,
        quirks: a.quirks,
    };
    match generate(&a.out, &cfg, a.force) {
        Ok(s) => {
            let names: Vec<&str> = s.clips.iter().map(|c| c.name.as_str()).collect();
            println!(
                "wrote {}: {} clips ({}), {} frames, {} radar points ({:.0}/scan), {} labels ({} moving), {} tracks, {:.1} MB",
                a.out.display(),
                s.clips.len(),
                names.join(", "),
                s.frames,
                s.points,
                s.points as f64 / s.frames.max(1) as f64,
                s.labels,
                s.moving_labels,
                s.tracks,
                s.bytes as f64 / 1e6
            );
            ExitCode::SUCCESS
        }
        Err(e) => cli::fail("vod-synth", &e.into()),
    }
}
