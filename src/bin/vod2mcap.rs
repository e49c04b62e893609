//! vod2mcap: convert View-of-Delft radar frames to ratrack MCAP logs (Foxglove and Rerun open
//! them), list what a VoD root holds, or summarise a log.
//!
//! Exit status: 0 success, 1 error, 2 usage error.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{anyhow, bail, Context, Result};
use clap::{ArgGroup, Parser};

use ratrack::dataset::{Clip, RadarVariant, Split, VodRoot};
use ratrack::log::{ConvertJob, ConvertOptions, LogReader, LogWriterOptions, CHUNK_SIZE};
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
    #[arg(long, value_name = "train|val|test")]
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
    #[arg(long, value_name = "radar|radar_3frames|radar_5frames", default_value = "radar", value_parser = parse_variant)]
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

fn parse_variant(s: &str) -> Result<RadarVariant, String> {
    [RadarVariant::Single, RadarVariant::Accumulated3, RadarVariant::Accumulated5]
        .into_iter()
        .find(|v| v.dir_names().contains(&s))
        .ok_or_else(|| format!("unknown radar variant '{s}' (expected radar, radar_3frames or radar_5frames)"))
}

/// `A..B`, `A..=B` or `A-B`, inclusive.
fn parse_frames(s: &str) -> Result<(u32, u32), String> {
    let (a, b) = s
        .split_once("..=")
        .or_else(|| s.split_once(".."))
        .or_else(|| s.split_once('-'))
        .ok_or_else(|| format!("--frames '{s}': expected A..B"))?;
    let num = |t: &str| t.trim().parse::<u32>().map_err(|_| format!("--frames '{s}': '{t}' is not a frame id"));
    let (a, b) = (num(a)?, num(b)?);
    if a > b {
        return Err(format!("--frames '{s}': {a} is after {b}"));
    }
    Ok((a, b))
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
        return inspect(path);
    }
    let vod = cli.vod.clone().ok_or_else(|| usage("--vod ROOT is required"))?;
    let root = VodRoot::open(&vod)?;
    if cli.list {
        return list(&root, &cli);
    }
    if !root.has_variant(cli.radar) {
        bail!("{}: no {} tree (present: {})", vod.display(), cli.radar.name(), root.layout().present().join(", "));
    }
    let selection = select(&root, &cli)?;
    if cli.out.is_none() && cli.out_dir.is_none() {
        return Err(usage("give --out FILE.mcap or --out-dir DIR (or --list)"));
    }
    if let Some(out) = &cli.out {
        if selection.len() > 1 {
            let names: Vec<_> = selection.iter().map(|(c, _)| c.name.as_str()).collect();
            return Err(usage(format!(
                "--out {} writes one clip, but the selection spans {} clips ({}): use --out-dir",
                out.display(),
                names.len(),
                names.join(", ")
            )));
        }
    }
    convert(&root, &vod, &cli, selection)
}

/// The clips and frame ids to convert. Missing radar scans are warned about and skipped.
fn select(root: &VodRoot, cli: &Cli) -> Result<Vec<(Clip, Vec<u32>)>> {
    let table = root.clips();
    let (clips, range): (Vec<Clip>, Option<(u32, u32)>) = if !cli.clip.is_empty() {
        let mut v: Vec<Clip> = Vec::new();
        for name in &cli.clip {
            let c = table.get(name).map_err(|e| usage(e.to_string()))?;
            if !v.iter().any(|x| x.name == c.name) {
                v.push(c.clone());
            }
        }
        (v, None)
    } else if let Some(split) = cli.split {
        (table.in_split(split).cloned().collect(), None)
    } else if let Some(f) = &cli.frames {
        let (a, b) = parse_frames(f).map_err(usage)?;
        (table.overlapping(a, b).cloned().collect(), Some((a, b)))
    } else {
        return Err(usage("choose frames with --clip NAME, --split train|val|test or --frames A..B (or --list)"));
    };
    let mut warnings = Vec::new();
    let mut out = Vec::new();
    for c in clips {
        let ids: Vec<u32> = root
            .frame_ids_in_variant(&c, cli.radar, &mut warnings)
            .into_iter()
            .filter(|id| range.is_none_or(|(a, b)| (a..=b).contains(id)))
            .collect();
        if !ids.is_empty() {
            out.push((c, ids));
        }
    }
    for w in &warnings {
        if range.is_none_or(|(a, b)| w.frame.is_none_or(|f| (a..=b).contains(&f))) {
            eprintln!("{w}");
        }
    }
    if let Some((a, b)) = range {
        let in_clips: usize = out.iter().map(|(_, ids)| ids.len()).sum();
        let outside = (a..=b).filter(|&f| table.by_frame(f).is_none()).count();
        if outside > 0 {
            eprintln!(
                "warning: {}: {outside} of frames {a}..{b} belong to no clip of the clip table ({}): skipped",
                root.path().display(),
                table.source()
            );
        }
        if in_clips == 0 {
            bail!("{}: no radar frames in {a}..{b}", root.path().display());
        }
    }
    if out.is_empty() {
        bail!("{}: the selection holds no radar frames ({})", root.path().display(), cli.radar.name());
    }
    Ok(out)
}

fn convert(root: &VodRoot, vod: &Path, cli: &Cli, selection: Vec<(Clip, Vec<u32>)>) -> Result<()> {
    let total: usize = selection.iter().map(|(_, ids)| ids.len()).sum();
    let mut jobs = Vec::with_capacity(selection.len());
    for (clip, frames) in selection {
        let out = match (&cli.out, &cli.out_dir) {
            (Some(f), _) => f.clone(),
            (None, Some(d)) => d.join(format!("{}.mcap", clip.name)),
            (None, None) => return Err(usage("no output given")),
        };
        jobs.push(ConvertJob { clip, frames, out });
    }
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
    // Remember whether the output directory exists, to remove it again if we fail.
    let created_dir = match &cli.out_dir {
        Some(d) if !d.exists() => Some(d.clone()),
        _ => None,
    };
    let pb = progress_bar(total as u64, "vod2mcap");
    let result = ratrack::log::convert(root, &jobs, &options, |job, _, warnings| {
        pb.set_message(job.clip.name.clone());
        for w in warnings {
            pb.suspend(|| eprintln!("{w}"));
        }
        pb.inc(1);
    });
    pb.finish_and_clear();
    let pending = match result {
        Ok(p) => p,
        Err(e) => {
            if let Some(d) = created_dir {
                let _ = std::fs::remove_dir(d); // only if still empty
            }
            return Err(e.into());
        }
    };
    for (p, job) in pending.into_iter().zip(&jobs) {
        let path = p.path().to_path_buf();
        p.commit().with_context(|| format!("committing {}", path.display()))?;
        println!("{}: {} frames of {} ({})", path.display(), job.frames.len(), job.clip.name, cli.radar.name());
    }
    Ok(())
}

fn count_files(dir: Option<PathBuf>, clip: &Clip, ext: &str) -> Option<usize> {
    let d = dir?;
    Some(clip.frames().filter(|id| d.join(format!("{id:05}.{ext}")).is_file()).count())
}

fn list(root: &VodRoot, cli: &Cli) -> Result<()> {
    let l = root.layout();
    println!("VoD root: {}", root.path().display());
    println!("present: {}", l.present().join(", "));
    println!("clip table: {} ({} clips, {} frames)", root.clips().source(), root.clips().len(), root.clips().frame_count());
    let variants = [RadarVariant::Single, RadarVariant::Accumulated3, RadarVariant::Accumulated5];
    let cols: Vec<&str> = vec!["radar", "radar_3frames", "radar_5frames", "label_2", "label_2_tracking", "pose", "calib"];
    println!("{:<10} {:>11} {:>5} {:>5}  {}", "clip", "frames", "n", "split", cols.join(" "));
    let mut rows: BTreeMap<u32, String> = BTreeMap::new();
    for clip in root.clips().clips() {
        if !cli.clip.is_empty() && !cli.clip.contains(&clip.name) {
            continue;
        }
        if cli.split.is_some_and(|s| s != clip.split) {
            continue;
        }
        let mut cells = Vec::new();
        for v in variants {
            let dir = l.radar_tree(v).map(|t| t.join("training").join("velodyne"));
            cells.push(count_files(dir, clip, "bin"));
        }
        cells.push(count_files(l.label_2.clone(), clip, "txt"));
        cells.push(count_files(l.label_2_tracking.clone(), clip, "txt"));
        cells.push(count_files(l.pose.clone(), clip, "json"));
        let calib = l.radar.as_ref().map(|r| r.join("training").join("calib"));
        cells.push(count_files(calib, clip, "txt"));
        let cells: Vec<String> = cells
            .iter()
            .zip(&cols)
            .map(|(c, name)| {
                let s = c.map_or("-".to_string(), |n| n.to_string());
                format!("{s:>w$}", w = name.len())
            })
            .collect();
        rows.insert(
            clip.first,
            format!(
                "{:<10} {:>11} {:>5} {:>5}  {}",
                clip.name,
                format!("{:05}-{:05}", clip.first, clip.last),
                clip.len(),
                clip.split.name(),
                cells.join(" ")
            ),
        );
    }
    for r in rows.values() {
        println!("{r}");
    }
    println!("(file counts per clip; '-' = folder absent)");
    Ok(())
}

fn inspect(path: &Path) -> Result<()> {
    let r = LogReader::open(path)?;
    let md = r.metadata();
    println!("{}", path.display());
    println!(
        "  {} clip {} (split {}), frames {:05}..{:05} ({} written), {}, from {}",
        md.dataset,
        md.clip,
        md.split.map_or("-", |s| s.name()),
        md.first_frame,
        md.last_frame,
        md.frame_count,
        md.radar_variant.name(),
        md.source_root
    );
    println!("  converter {} {} (MCAP library `{}`)", md.converter, md.converter_version, md.library);
    let topics: Vec<&str> = r.channels().iter().map(|c| c.topic.as_str()).collect();
    println!("  channels: {}", topics.join(", "));
    let mut frames = r.frames();
    let (mut n, mut points, mut labelled, mut objects, mut moving, mut no_pose, mut tracked) = (0, 0, 0, 0, 0, 0, 0);
    let (mut first, mut last) = (None, None);
    for f in frames.by_ref() {
        let f = f?;
        n += 1;
        first.get_or_insert(f.frame_id);
        last = Some(f.frame_id);
        points += f.points.len();
        labelled += usize::from(f.labelled);
        objects += f.labels.len();
        moving += f.labels.iter().filter(|l| l.moving == Some(true)).count();
        no_pose += usize::from(f.pose.is_none());
        tracked += usize::from(f.tracks.is_some());
    }
    match (first, last) {
        (Some(a), Some(b)) => println!("  {n} frames ({a:05}..{b:05}), {points} radar points ({:.1}/frame)", points as f64 / n as f64),
        _ => println!("  0 frames"),
    }
    println!("  {labelled} labelled frames, {objects} objects ({moving} moving), {no_pose} frames without ego pose");
    if tracked > 0 || r.tracker_config().is_some() {
        println!("  tracker output in {tracked} frames");
    }
    if let Some(t) = frames.truncation() {
        eprintln!("warning: {t}");
    }
    if n == 0 && md.frame_count > 0 && frames.truncation().is_none() {
        return Err(anyhow!("{}: no frames although the metadata says {}", path.display(), md.frame_count));
    }
    Ok(())
}
