//! Benchmark: vod2mcap on a VoD-sized dataset (8,682 frames in the 24 VoD clips) against a
//! same-run baseline that reads the same input bytes and zstd-compresses them (same level and
//! chunk size as the MCAP writer) into one output file.
//!
//!     cargo bench --bench vod2mcap
//!
//! The dataset comes from `vod-synth --clips 24 --frames-per-clip 10000` when that binary is
//! built, else from a simple generator here with VoD-like file sizes (≈300 points per scan,
//! labels, calib, pose). `RATRACK_BENCH_VOD=ROOT` benchmarks an existing root instead (the real
//! VoD, for example). `RATRACK_BENCH_REPS` sets the repetitions (default 3; the best is kept).
//!
//! Without `--bench` (as `cargo test --all-targets` runs it), it only does a smoke run on one
//! 20-frame clip, so the test suite stays fast; its figures mean nothing.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use ratrack::dataset::{RadarVariant, VodRoot};
use ratrack::log::{ConvertJob, ConvertOptions, LogWriterOptions, CHUNK_SIZE, ZSTD_LEVEL};

// The binaries' allocator (src/bin/*), so that the figures are what the tools get.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

const RADAR_CALIB: &str = "P0: 1495.468642 0.0 961.272442 0.0 0.0 1495.468642 624.89592 0.0 0.0 0.0 1.0 0.0
P1: 1495.468642 0.0 961.272442 0.0 0.0 1495.468642 624.89592 0.0 0.0 0.0 1.0 0.0
P2: 1495.468642 0.0 961.272442 0.0 0.0 1495.468642 624.89592 0.0 0.0 0.0 1.0 0.0
P3: 1495.468642 0.0 961.272442 0.0 0.0 1495.468642 624.89592 0.0 0.0 0.0 1.0 0.0
R0_rect: 1.0 0.0 0.0 0.0 1.0 0.0 0.0 0.0 1.0
Tr_velo_to_cam: -0.013857 -0.9997468 0.01772762 0.05283124 0.10934269 -0.01913807 -0.99381983 0.98100483 0.99390751 -0.01183297 0.1095802 1.44445002
Tr_imu_to_velo: 
";
const LIDAR_TR: &str = "Tr_velo_to_cam: -0.0079802 -0.9998541 0.0151049 0.151 0.118497 -0.0159445 -0.9928264 -0.461 0.9929224 -0.0061331 0.1186069 -0.915";

struct Rng(u64);
impl Rng {
    fn f(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// A VoD-layout root for every frame of the embedded VoD clip table (no clip file: the real
/// table applies), with VoD-like sizes.
fn generate(root: &Path, frames_per_clip: usize, clips: usize) {
    let table = ratrack::dataset::ClipTable::vod();
    let d = |p: &str| {
        let p = root.join(p);
        fs::create_dir_all(&p).unwrap();
        p
    };
    let (vel, rcal, lcal, l2, l2t, pose) = (
        d("radar/training/velodyne"),
        d("radar/training/calib"),
        d("lidar/training/calib"),
        d("lidar/training/label_2"),
        d("lidar/training/label_2_tracking"),
        d("lidar/training/pose"),
    );
    let lidar_calib = RADAR_CALIB
        .lines()
        .map(|l| {
            if l.starts_with("Tr_velo") {
                LIDAR_TR
            } else {
                l
            }
        })
        .collect::<Vec<_>>()
        .join("\n")
        + "\n";
    let mut rng = Rng(0x2545_F491_4F6C_DD1D);
    let mut csv = String::from("name,first,last,split\n");
    for clip in table.clips().iter().take(clips) {
        let last = clip.last.min(clip.first + frames_per_clip as u32 - 1);
        csv.push_str(&format!(
            "{},{:05},{:05},{}\n",
            clip.name,
            clip.first,
            last,
            clip.split.name()
        ));
        for f in clip.first..=last {
            let n = 150 + (rng.f() * 250.0) as usize;
            let mut bin = Vec::with_capacity(n * 28);
            for _ in 0..n {
                let r = 1.6 + rng.f() * 98.0;
                let az = (rng.f() - 0.5) * 2.0 * 1.05;
                let vals = [
                    r * az.cos(),
                    r * az.sin(),
                    -1.0 + 3.0 * rng.f(),
                    -30.0 + 50.0 * rng.f(),
                    -8.0 + 16.0 * rng.f(),
                    -2.0 + 4.0 * rng.f(),
                    0.0,
                ];
                for v in vals {
                    bin.extend_from_slice(&(v as f32).to_le_bytes());
                }
            }
            fs::write(vel.join(format!("{f:05}.bin")), bin).unwrap();
            fs::write(rcal.join(format!("{f:05}.txt")), RADAR_CALIB).unwrap();
            fs::write(lcal.join(format!("{f:05}.txt")), &lidar_calib).unwrap();
            let x = 0.35 * f64::from(f);
            let m = format!("[0.0, 0.0, 1.0, {x:?}, -1.0, 0.0, 0.0, {:?}, 0.0, -1.0, 0.0, 1.2994, 0.0, 0.0, 0.0, 1.0]", rng.f());
            fs::write(pose.join(format!("{f:05}.json")), format!("{{\"odomToCamera\": {m}}}\n{{\"mapToCamera\": {m}}}\n{{\"UTMToCamera\": {m}}}\n")).unwrap();
            if clip.split != ratrack::dataset::Split::Test {
                let (mut a, mut b) = (String::new(), String::new());
                for k in 0..(1 + (rng.f() * 8.0) as usize) {
                    let rest = format!(
                        "0 {:.6} 1024.9094 749.8022 1323.8103 1044.4847 1.6 1.8 4.2 {:.4} 2.777677 {:.4} {:.6} 1",
                        rng.f() - 0.5,
                        rng.f() * 10.0 - 5.0,
                        5.0 + rng.f() * 40.0,
                        -rng.f() * 3.0
                    );
                    a.push_str(&format!("Car {} {rest}\n", k % 2));
                    b.push_str(&format!("Car {} {rest}\n", 1000 + k));
                }
                fs::write(l2.join(format!("{f:05}.txt")), a).unwrap();
                fs::write(l2t.join(format!("{f:05}.txt")), b).unwrap();
            }
        }
    }
    fs::write(root.join("ratrack_clips.csv"), csv).unwrap();
}

/// Every input file the converter reads for the frames of the root's clips.
fn input_files(root: &Path) -> Vec<PathBuf> {
    let vod = VodRoot::open(root).unwrap();
    let mut files = Vec::new();
    for clip in vod.clips().clips() {
        for id in vod.frame_ids_in(clip) {
            files.push(vod.radar_path(id, RadarVariant::Single));
            files.push(vod.radar_calib_path(id, RadarVariant::Single));
            for p in [
                vod.lidar_calib_path(id),
                vod.label_path(id),
                vod.tracking_label_path(id),
                vod.pose_path(id),
            ]
            .into_iter()
            .flatten()
            {
                if p.is_file() {
                    files.push(p);
                }
            }
        }
    }
    files
}

/// Baseline: read the input bytes, zstd them in chunk-sized blocks, write one file.
fn baseline(files: &[PathBuf], out: &Path) -> (u64, u64) {
    let mut w = std::io::BufWriter::new(fs::File::create(out).unwrap());
    let mut block = Vec::with_capacity(CHUNK_SIZE as usize + (1 << 16));
    let (mut read, mut written) = (0u64, 0u64);
    let mut cctx = zstd::bulk::Compressor::new(ZSTD_LEVEL as i32).unwrap();
    let mut flush = |block: &mut Vec<u8>, w: &mut std::io::BufWriter<fs::File>| {
        let c = cctx.compress(block).unwrap();
        w.write_all(&c).unwrap();
        block.clear();
        c.len() as u64
    };
    for f in files {
        let b = fs::read(f).unwrap();
        read += b.len() as u64;
        block.extend_from_slice(&b);
        if block.len() as u64 >= CHUNK_SIZE {
            written += flush(&mut block, &mut w);
        }
    }
    if !block.is_empty() {
        written += flush(&mut block, &mut w);
    }
    w.into_inner().unwrap().sync_all().unwrap();
    (read, written)
}

/// What `vod2mcap --vod ROOT --frames 0..99999 --out-dir OUT` does, in process (so the
/// measured code is this checkout's, whatever else writes to the shared target directory).
/// `prefetch = false`: the same on one thread.
fn convert_with(root: &Path, out_dir: &Path, prefetch: bool) {
    let _ = fs::remove_dir_all(out_dir);
    let vod = VodRoot::open(root).unwrap();
    let jobs: Vec<ConvertJob> = vod
        .clips()
        .clips()
        .iter()
        .map(|c| ConvertJob {
            clip: c.clone(),
            frames: vod.frame_ids_in(c),
            out: out_dir.join(format!("{}.mcap", c.name)),
        })
        .filter(|j| !j.frames.is_empty())
        .collect();
    let options = ConvertOptions {
        variant: RadarVariant::Single,
        source_root: root.display().to_string(),
        writer: LogWriterOptions::default(),
        prefetch,
    };
    for p in ratrack::log::convert(&vod, &jobs, &options, |_, _, _| {}).unwrap() {
        p.commit().unwrap();
    }
}

fn convert(root: &Path, out_dir: &Path) {
    convert_with(root, out_dir, true)
}

/// For the breakdown only: the same conversion on one thread (load, encode, compress in turn).
fn convert_serial(root: &Path, out_dir: &Path) {
    convert_with(root, out_dir, false)
}

/// For the breakdown only: the dataset reader alone (parse every frame, write nothing).
fn read_only(root: &Path) -> usize {
    let vod = VodRoot::open(root).unwrap();
    let mut n = 0;
    for clip in vod.clips().clips() {
        for id in vod.frame_ids_in(clip) {
            n += vod
                .load_frame(id, RadarVariant::Single)
                .unwrap()
                .points
                .len();
        }
    }
    n
}

fn dir_size(d: &Path) -> u64 {
    fs::read_dir(d)
        .unwrap()
        .flatten()
        .map(|e| e.metadata().unwrap().len())
        .sum()
}

fn main() {
    // `cargo bench` passes `--bench`; `cargo test` does not: then only a smoke run.
    let full = std::env::args().any(|a| a == "--bench");
    let (n_clips, per_clip) = if full { (24, 10_000) } else { (1, 20) };
    let reps: usize = if full {
        std::env::var("RATRACK_BENCH_REPS")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(3)
    } else {
        1
    };
    if !full {
        println!("smoke run (no --bench): 1 clip of 20 frames; use `cargo bench --bench vod2mcap` for figures");
    }
    let tmp = tempfile::tempdir().unwrap();
    let root = match std::env::var_os("RATRACK_BENCH_VOD") {
        Some(r) => PathBuf::from(r),
        None => {
            let root = tmp.path().join("vod");
            let t = Instant::now();
            let synth = option_env!("CARGO_BIN_EXE_vod-synth");
            match synth {
                Some(exe) => {
                    let (c, f) = (n_clips.to_string(), per_clip.to_string());
                    let o = Command::new(exe)
                        .args([
                            "--out",
                            root.to_str().unwrap(),
                            "--clips",
                            c.as_str(),
                            "--frames-per-clip",
                            f.as_str(),
                        ])
                        .env("RATRACK_QUIET", "1")
                        .output()
                        .unwrap();
                    assert!(
                        o.status.success(),
                        "vod-synth failed: {}",
                        String::from_utf8_lossy(&o.stderr)
                    );
                    println!("dataset: vod-synth --clips {n_clips} --frames-per-clip {per_clip} ({:.1} s)", t.elapsed().as_secs_f64());
                }
                None => {
                    generate(&root, per_clip, n_clips);
                    println!(
                        "dataset: built-in generator, VoD clip table ({:.1} s)",
                        t.elapsed().as_secs_f64()
                    );
                }
            }
            root
        }
    };
    if let Ok(only) = std::env::var("RATRACK_BENCH_ONLY") {
        // For profiling one side: `RATRACK_BENCH_ONLY=serial|convert|baseline|reader`.
        let out = tmp.path().join("only");
        let t = Instant::now();
        match only.as_str() {
            "serial" => convert_serial(&root, &out),
            "convert" => convert(&root, &out),
            "baseline" => drop(baseline(&input_files(&root), &out)),
            _ => drop(std::hint::black_box(read_only(&root))),
        }
        println!("{only}: {:.3} s", t.elapsed().as_secs_f64());
        return;
    }
    let files = input_files(&root);
    let vod = VodRoot::open(&root).unwrap();
    let frames: usize = vod
        .clips()
        .clips()
        .iter()
        .map(|c| vod.frame_ids_in(c).len())
        .sum();
    println!(
        "frames: {frames} in {} clips, {} input files",
        vod.clips().len(),
        files.len()
    );

    let base_out = tmp.path().join("baseline.zst");
    let conv_out = tmp.path().join("logs");
    baseline(&files, &base_out); // warm the page cache
    let (mut best_b, mut best_c, mut best_r, mut best_s) =
        (Duration::MAX, Duration::MAX, Duration::MAX, Duration::MAX);
    let mut bytes = (0, 0);
    // The machine is shared: pair each conversion with a baseline run right before it and
    // report the median of the per-pair ratios besides the best times.
    let mut ratios = Vec::new();
    for _ in 0..reps {
        let t = Instant::now();
        bytes = baseline(&files, &base_out);
        let b = t.elapsed();
        best_b = best_b.min(b);
        let t = Instant::now();
        convert(&root, &conv_out);
        let c = t.elapsed();
        best_c = best_c.min(c);
        ratios.push(c.as_secs_f64() / b.as_secs_f64());
        let t = Instant::now();
        std::hint::black_box(read_only(&root));
        best_r = best_r.min(t.elapsed());
        let t = Instant::now();
        convert_serial(&root, &tmp.path().join("serial"));
        best_s = best_s.min(t.elapsed());
    }
    let (read, zst) = bytes;
    let mcap = dir_size(&conv_out);
    let mb = read as f64 / 1e6;
    let (tb, tc) = (best_b.as_secs_f64(), best_c.as_secs_f64());
    println!(
        "input: {mb:.1} MB; baseline output {:.1} MB, MCAP output {:.1} MB ({} files)",
        zst as f64 / 1e6,
        mcap as f64 / 1e6,
        fs::read_dir(&conv_out).unwrap().count()
    );
    println!(
        "baseline (read + zstd level {ZSTD_LEVEL}): {tb:.3} s  {:.0} frames/s  {:.1} MB/s",
        frames as f64 / tb,
        mb / tb
    );
    println!(
        "vod2mcap:                        {tc:.3} s  {:.0} frames/s  {:.1} MB/s",
        frames as f64 / tc,
        mb / tc
    );
    let tr = best_r.as_secs_f64();
    let ts = best_s.as_secs_f64();
    println!(
        "(breakdown: the dataset reader alone, parsing every frame: {tr:.3} s = {:.2}x baseline;",
        tr / tb
    );
    println!("  the same conversion on one thread: {ts:.3} s = {:.2}x baseline; vod2mcap runs a loader thread)", ts / tb);
    ratios.sort_by(f64::total_cmp);
    let median = ratios[ratios.len() / 2];
    println!(
        "ratio vod2mcap / baseline time: {:.2}x best vs best, {median:.2}x median of {reps} paired runs (target <= 2x)",
        tc / tb
    );
}
