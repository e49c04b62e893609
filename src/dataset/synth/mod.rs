//! Synthetic View-of-Delft generator (the library side of `vod-synth`).
//!
//! Writes a dataset in the exact VoD layout that the official devkit (`vod-tudelft` 1.0.3)
//! and [`VodRoot`](crate::dataset::VodRoot) read:
//!
//! ```text
//! OUT/ratrack_clips.csv                     the clip table (real names and first ids)
//! OUT/ratrack_synth.txt                     how it was generated (seed, clips, frames)
//! OUT/radar/training/velodyne/NNNNN.bin     single-scan radar, N x 7 f32, time = 0
//! OUT/radar/training/calib/NNNNN.txt        real VoD calib, Tr = radar -> camera
//! OUT/radar/training/{label_2,pose}         symlinks to the lidar folders (Unix), as in VoD
//! OUT/radar/ImageSets/{train,val,test}.txt
//! OUT/lidar/training/calib/NNNNN.txt        Tr = LiDAR -> camera
//! OUT/lidar/training/velodyne/NNNNN.bin     empty (0 points; the devkit loads a (0, 4) array)
//! OUT/lidar/training/label_2/NNNNN.txt      field 2 = moving flag   (train and val clips only,
//! OUT/lidar/training/label_2_tracking/...   field 2 = track id       as in VoD: test withheld)
//! OUT/lidar/training/pose/NNNNN.json        odom / map / UTM camera poses, planar
//! OUT/lidar/ImageSets/{train,val,test}.txt
//! OUT/radar_3frames/, OUT/radar_5frames/    with `accumulated`: the last 3 / 5 scans moved into
//!                                           the current radar frame, time = 0, −1, …
//! ```
//!
//! With `quirks`, VoD's known broken pose files are reproduced where those frames are
//! generated (`00544.json` incomplete, `01312.json` empty, `06759.json` wrong yaw), to test the
//! missing/broken-pose policy end to end; the devkit check is meant for data without quirks.
//!
//! Clips keep their real names and first frame ids, with `frames_per_clip` frames each
//! (capped at the real clip length), so the embedded real clip table also groups them.
//! Clip selection for `clips = K`: train and val clips alternately (clips at least
//! `frames_per_clip` long first), then test clips; the chosen clips are written in id order.
//! The default (4 clips of 150 frames) gives delft_1, delft_2, delft_3 and delft_14.
//!
//! The simulation: a road with straights and 20–90° curves; an ego that cruises at 4–11 m/s,
//! turns with the road and stops (3–6 s) at least once per clip of 100+ frames; oncoming cars
//! that keep their distance to the car ahead and wait (moving flag 0) while a crossing is in
//! use or for a while on their own, faster cars pulling away ahead, cyclists on bike lanes both
//! ways (Cyclist box plus an overlapping `rider` box with its own track id), pedestrians
//! walking on the sidewalks, and pedestrians, cyclists and a car crossing in front of the ego
//! while it waits (the pedestrians clear its lane before it drives on); no object ever stands
//! inside the ego or inside a vehicle or standing object; parked rows of cars and trucks, parked bicycles and standing
//! pedestrians (moving flag 0); facades, guard rails and poles as unlabelled clutter. Objects
//! enter and leave the field of view and hide each other (azimuth occlusion; the label's
//! `occluded` field says how much). Radar points lie on the visible faces (density ∝ 1/range,
//! position and Doppler noise, RCS by class), plus ground clutter, points below the road and
//! multipath ghosts, within ±60° azimuth, ±15° elevation and 1.6–100 m, 170–400 per scan.
//! `v_r_compensated` is the object's true radial velocity plus noise and `v_r` is derived so
//! that `v_r − v_r_compensated = −û·v_ego` holds to f32 rounding. Labels exist for objects
//! whose box centre is in the camera field of view (±32°) and within 50 m of the LiDAR, with
//! 2D boxes projected through P2. Odom re-anchors once (a jump of several hundred metres) in
//! every clip of 100+ frames, as in the real data; map and UTM stay continuous.
//!
//! Track ids are `1 + 10000·(clip's index in the real table) + k`, unique across the dataset
//! and independent of which other clips are generated. Each clip has its own random stream
//! (ChaCha8, seeded from the seed, stream = the clip's table index), so output is
//! byte-identical for a seed, and a clip's content does not depend on the other clips.
//!
//! Atomic output: everything is written into a temporary directory beside `OUT`, which is
//! renamed to `OUT` at the end; a failed run leaves nothing at `OUT`.

pub mod sensor;
pub mod world;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use self::sensor::{frame_labels, radar_scan, Rig};
use self::world::{build_world, World};
use super::calib::{vod_lidar_calib_text, CalibFile, VOD_RADAR_CALIB};
use super::clips::{format_image_set, ClipTable, CLIP_FILE_NAME};
use super::geometry::planar;
use super::radar::encode_radar_bin;
use super::{inverse, Calib, Clip, ObjectLabel, Pose, RadarPoint, Split};

/// What to generate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SynthConfig {
    pub seed: u64,
    /// Number of clips (1–24).
    pub clips: usize,
    /// Frames per clip, capped at each clip's real length.
    pub frames_per_clip: usize,
    /// Also write the accumulated trees `radar_3frames/` and `radar_5frames/`.
    pub accumulated: bool,
    /// Reproduce VoD's known broken pose files where those frames are generated: `00544.json`
    /// incomplete, `01312.json` empty, `06759.json` with a wrong yaw (the devkit fails on these
    /// frames, as on the real data; ratrack warns and goes on).
    pub quirks: bool,
}

impl Default for SynthConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            clips: 4,
            frames_per_clip: 150,
            accumulated: false,
            quirks: false,
        }
    }
}

/// Errors of the generator.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: already exists and is not empty (pass --force to replace a dataset written by vod-synth)", path.display())]
    Exists { path: PathBuf },
    #[error("{}: exists but was not written by vod-synth (no {CLIP_FILE_NAME}); not replacing it", path.display())]
    NotOurs { path: PathBuf },
    #[error("invalid configuration: {0}")]
    Config(String),
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> SynthError + '_ {
    move |source| SynthError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Totals of a generated dataset.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct SynthSummary {
    /// The generated clips (with their generated `last`).
    pub clips: Vec<Clip>,
    pub frames: usize,
    pub points: usize,
    pub labels: usize,
    pub moving_labels: usize,
    /// Distinct track ids in the labels.
    pub tracks: usize,
    pub bytes: u64,
}

/// The clips a configuration generates: (index in the real table, clip with its generated
/// range), in id order.
pub fn select_clips(cfg: &SynthConfig) -> Result<Vec<(usize, Clip)>, SynthError> {
    let table = ClipTable::vod();
    if cfg.clips == 0 || cfg.clips > table.len() {
        return Err(SynthError::Config(format!(
            "--clips must be 1..={} (got {})",
            table.len(),
            cfg.clips
        )));
    }
    if cfg.frames_per_clip == 0 {
        return Err(SynthError::Config(
            "--frames-per-clip must be at least 1".into(),
        ));
    }
    let by_split = |s: Split| {
        let mut v: Vec<usize> = (0..table.len())
            .filter(|&i| table.clips()[i].split == s)
            .collect();
        // Clips long enough for the requested frames first (stable: table order otherwise).
        v.sort_by_key(|&i| table.clips()[i].len() < cfg.frames_per_clip);
        v
    };
    let (train, val, test) = (
        by_split(Split::Train),
        by_split(Split::Val),
        by_split(Split::Test),
    );
    let mut order = Vec::new();
    for k in 0..train.len().max(val.len()) {
        order.extend(train.get(k));
        order.extend(val.get(k));
    }
    order.extend(test);
    let mut chosen: Vec<usize> = order.into_iter().take(cfg.clips).collect();
    chosen.sort_unstable();
    Ok(chosen
        .into_iter()
        .map(|i| {
            let c = &table.clips()[i];
            let n = c.len().min(cfg.frames_per_clip) as u32;
            (
                i,
                Clip {
                    name: c.name.clone(),
                    first: c.first,
                    last: c.first + n - 1,
                    split: c.split,
                },
            )
        })
        .collect())
}

/// The real calibration the generator writes, parsed.
pub fn vod_calib() -> Calib {
    let radar = CalibFile::parse(Path::new("radar calib"), VOD_RADAR_CALIB);
    let lidar = CalibFile::parse(Path::new("lidar calib"), &vod_lidar_calib_text());
    match (radar, lidar) {
        (Ok(r), Ok(l)) => match Calib::from_files(&r, Some(&l)) {
            Ok(c) => c,
            Err(e) => panic!("embedded calib is broken: {e}"),
        },
        (Err(e), _) | (_, Err(e)) => panic!("embedded calib is broken: {e}"),
    }
}

/// One generated frame.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthFrame {
    pub id: u32,
    pub points: Vec<RadarPoint>,
    /// `None` for test clips (labels withheld, as in VoD).
    pub labels: Option<Vec<ObjectLabel>>,
    pub pose: Pose,
    /// The radar ego poses (world x, y, yaw) used to accumulate scans.
    pub ego_xy_yaw: [f64; 3],
}

/// Accumulate the last `n` scans into the frame of scan `t` (VoD `radar_3frames` /
/// `radar_5frames`): older scans are moved by the ego motion, `time` is −k for the scan k
/// frames back; velocities and RCS are kept. Fewer scans exist at the start of a clip.
pub fn accumulate(frames: &[SynthFrame], t: usize, n: usize) -> Vec<RadarPoint> {
    let pose = |f: &SynthFrame| planar(f.ego_xy_yaw[0], f.ego_xy_yaw[1], 0.0, f.ego_xy_yaw[2]);
    let to_current = inverse(&pose(&frames[t]));
    let mut out = Vec::new();
    for k in 0..n.min(t + 1) {
        let old = &frames[t - k];
        let m = to_current * pose(old);
        for p in &old.points {
            let q = super::geometry::transform_point(
                &m,
                &nalgebra::Vector3::new(f64::from(p.x), f64::from(p.y), f64::from(p.z)),
            );
            out.push(RadarPoint {
                x: q.x as f32,
                y: q.y as f32,
                z: q.z as f32,
                time: -(k as f32),
                ..*p
            });
        }
    }
    out
}

/// Generate one clip in memory. `table_index` is the clip's index in the real table.
pub fn synth_clip(seed: u64, table_index: usize, clip: &Clip) -> Vec<SynthFrame> {
    let rig = Rig::new(vod_calib());
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(table_index as u64);
    let frames = clip.len();
    let world = build_world(&mut rng, frames, 10_000 * table_index as i64);
    let poses = clip_poses(&mut rng, &rig, &world, frames);
    let labelled = clip.split != Split::Test;
    (0..frames)
        .map(|f| SynthFrame {
            id: clip.first + f as u32,
            points: radar_scan(&mut rng, &rig, &world, f),
            labels: labelled.then(|| frame_labels(&rig, &world, f)),
            pose: poses[f],
            ego_xy_yaw: [world.ego[f].x, world.ego[f].y, world.ego[f].yaw],
        })
        .collect()
}

/// Camera poses: odom starts at the first frame and re-anchors once mid-clip (clips of 100+
/// frames); map is a fixed planar transform of the world; UTM is zone 31N near Delft.
fn clip_poses(rng: &mut ChaCha8Rng, rig: &Rig, world: &World, frames: usize) -> Vec<Pose> {
    use rand::Rng;
    let t_radar_camera = rig.calib.t_radar_camera();
    let e0 = &world.ego[0];
    let odom0 = inverse(&planar(e0.x, e0.y, 0.0, e0.yaw));
    let jump = planar(
        rng.random_range(-900.0..900.0),
        rng.random_range(300.0..900.0),
        0.0,
        rng.random_range(-3.0..3.0),
    );
    let reanchor = if frames >= 100 {
        (frames as f64 * rng.random_range(0.3..0.7)) as usize
    } else {
        usize::MAX
    };
    let map = planar(
        rng.random_range(-2000.0..2000.0),
        rng.random_range(-2000.0..2000.0),
        0.0,
        rng.random_range(-3.1..3.1),
    );
    let utm = planar(
        593_000.0 + rng.random_range(0.0..1000.0),
        5_762_000.0 + rng.random_range(0.0..1000.0),
        0.0,
        1.1f64.to_radians(),
    );
    (0..frames)
        .map(|f| {
            let e = &world.ego[f];
            let world_camera = planar(e.x, e.y, rig.radar_height, e.yaw) * t_radar_camera;
            let odom = if f >= reanchor { jump * odom0 } else { odom0 };
            let map_camera = map * world_camera;
            Pose {
                odom_camera: rigid_row(odom * world_camera),
                map_camera: rigid_row(map_camera),
                utm_camera: rigid_row(utm * map_camera),
            }
        })
        .collect()
}

/// Set the bottom row to exactly `[0 0 0 1]` (products with the calib inverse leave 1 − 1e-16).
fn rigid_row(mut m: nalgebra::Matrix4<f64>) -> nalgebra::Matrix4<f64> {
    m[(3, 0)] = 0.0;
    m[(3, 1)] = 0.0;
    m[(3, 2)] = 0.0;
    m[(3, 3)] = 1.0;
    m
}

fn labels_text(labels: &[ObjectLabel], tracking: bool) -> String {
    let mut s = String::new();
    for l in labels {
        s.push_str(&if tracking {
            l.to_tracking_line()
        } else {
            l.to_label_2_line()
        });
        s.push('\n');
    }
    s
}

struct Dirs {
    radar3_velo: PathBuf,
    radar3_calib: PathBuf,
    radar5_velo: PathBuf,
    radar5_calib: PathBuf,
    radar_velo: PathBuf,
    radar_calib: PathBuf,
    lidar_calib: PathBuf,
    lidar_velo: PathBuf,
    label_2: PathBuf,
    label_2_tracking: PathBuf,
    pose: PathBuf,
}

fn write(path: PathBuf, bytes: &[u8]) -> Result<u64, SynthError> {
    std::fs::write(&path, bytes).map_err(io(&path))?;
    Ok(bytes.len() as u64)
}

/// The pose file text, broken on purpose for VoD's known broken frames when `quirks` is set.
fn pose_text(pose: &Pose, id: u32, quirks: bool) -> String {
    let text = pose.to_jsonl();
    match (quirks, id) {
        // Incomplete: the first line and part of the second.
        (true, 544) => text[..text.find('\n').map_or(0, |i| i + 40).min(text.len())].to_string(),
        (true, 1312) => String::new(),
        (true, 6759) => {
            // Yawed 25° about the camera's own position.
            let wrong = |m: nalgebra::Matrix4<f64>| {
                let (x, y) = (m[(0, 3)], m[(1, 3)]);
                rigid_row(planar(x, y, 0.0, 25f64.to_radians()) * planar(-x, -y, 0.0, 0.0) * m)
            };
            Pose {
                odom_camera: wrong(pose.odom_camera),
                map_camera: wrong(pose.map_camera),
                utm_camera: wrong(pose.utm_camera),
            }
            .to_jsonl()
        }
        _ => text,
    }
}

fn write_clip(
    dirs: &Dirs,
    cfg: &SynthConfig,
    table_index: usize,
    clip: &Clip,
    bar: &indicatif::ProgressBar,
) -> Result<SynthSummary, SynthError> {
    let radar_calib = VOD_RADAR_CALIB.as_bytes();
    let lidar_calib = vod_lidar_calib_text();
    let mut sum = SynthSummary {
        clips: vec![clip.clone()],
        ..Default::default()
    };
    let mut tracks = std::collections::BTreeSet::new();
    let frames = synth_clip(cfg.seed, table_index, clip);
    for (t, f) in frames.iter().enumerate() {
        let n = format!("{:05}", f.id);
        if cfg.accumulated {
            for (k, velo, calib) in [
                (3, &dirs.radar3_velo, &dirs.radar3_calib),
                (5, &dirs.radar5_velo, &dirs.radar5_calib),
            ] {
                sum.bytes += write(
                    velo.join(format!("{n}.bin")),
                    &encode_radar_bin(&accumulate(&frames, t, k)),
                )?;
                sum.bytes += write(calib.join(format!("{n}.txt")), radar_calib)?;
            }
        }
        sum.bytes += write(
            dirs.radar_velo.join(format!("{n}.bin")),
            &encode_radar_bin(&f.points),
        )?;
        sum.bytes += write(dirs.radar_calib.join(format!("{n}.txt")), radar_calib)?;
        sum.bytes += write(
            dirs.lidar_calib.join(format!("{n}.txt")),
            lidar_calib.as_bytes(),
        )?;
        sum.bytes += write(dirs.lidar_velo.join(format!("{n}.bin")), &[])?;
        sum.bytes += write(
            dirs.pose.join(format!("{n}.json")),
            pose_text(&f.pose, f.id, cfg.quirks).as_bytes(),
        )?;
        if let Some(labels) = &f.labels {
            sum.bytes += write(
                dirs.label_2.join(format!("{n}.txt")),
                labels_text(labels, false).as_bytes(),
            )?;
            sum.bytes += write(
                dirs.label_2_tracking.join(format!("{n}.txt")),
                labels_text(labels, true).as_bytes(),
            )?;
            sum.labels += labels.len();
            sum.moving_labels += labels.iter().filter(|l| l.moving == Some(true)).count();
            tracks.extend(labels.iter().filter_map(|l| l.track_id));
        }
        sum.frames += 1;
        sum.points += f.points.len();
        bar.inc(1);
    }
    sum.tracks = tracks.len();
    Ok(sum)
}

/// Write the dataset into `dir` (which must exist). Not atomic on its own: see [`generate`].
pub fn write_dataset(dir: &Path, cfg: &SynthConfig) -> Result<SynthSummary, SynthError> {
    let clips = select_clips(cfg)?;
    let lt = dir.join("lidar").join("training");
    let rt = dir.join("radar").join("training");
    let r3 = dir.join("radar_3frames").join("training");
    let r5 = dir.join("radar_5frames").join("training");
    let dirs = Dirs {
        radar3_velo: r3.join("velodyne"),
        radar3_calib: r3.join("calib"),
        radar5_velo: r5.join("velodyne"),
        radar5_calib: r5.join("calib"),
        radar_velo: rt.join("velodyne"),
        radar_calib: rt.join("calib"),
        lidar_calib: lt.join("calib"),
        lidar_velo: lt.join("velodyne"),
        label_2: lt.join("label_2"),
        label_2_tracking: lt.join("label_2_tracking"),
        pose: lt.join("pose"),
    };
    let mut all = vec![
        &dirs.radar_velo,
        &dirs.radar_calib,
        &dirs.lidar_calib,
        &dirs.lidar_velo,
        &dirs.label_2,
        &dirs.label_2_tracking,
        &dirs.pose,
    ];
    if cfg.accumulated {
        all.extend([
            &dirs.radar3_velo,
            &dirs.radar3_calib,
            &dirs.radar5_velo,
            &dirs.radar5_calib,
        ]);
    }
    for d in all {
        std::fs::create_dir_all(d).map_err(io(d))?;
    }
    // As in VoD, the radar trees link label_2 and pose to the lidar tree.
    #[cfg(unix)]
    {
        let mut trees = vec![&rt];
        if cfg.accumulated {
            trees.extend([&r3, &r5]);
        }
        for tree in trees {
            for name in ["label_2", "label_2_tracking", "pose"] {
                let link = tree.join(name);
                std::os::unix::fs::symlink(Path::new("../../lidar/training").join(name), &link)
                    .map_err(io(&link))?;
            }
        }
    }

    let total: usize = clips.iter().map(|(_, c)| c.len()).sum();
    let bar = crate::util::progress_bar(total as u64, "vod-synth");
    // Clips are independent (own random stream, own files): generate them in parallel.
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<(usize, Result<SynthSummary, SynthError>)>> = Mutex::new(Vec::new());
    let threads = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
        .min(clips.len())
        .max(1);
    std::thread::scope(|s| {
        for _ in 0..threads {
            s.spawn(|| loop {
                let k = next.fetch_add(1, Ordering::SeqCst);
                let Some((ti, clip)) = clips.get(k) else {
                    break;
                };
                let r = write_clip(&dirs, cfg, *ti, clip, &bar);
                let failed = r.is_err();
                if let Ok(mut v) = results.lock() {
                    v.push((k, r));
                }
                if failed {
                    next.store(clips.len(), Ordering::SeqCst);
                }
            });
        }
    });
    bar.finish_and_clear();
    let mut results = results.into_inner().unwrap_or_default();
    results.sort_by_key(|(k, _)| *k);
    let mut sum = SynthSummary::default();
    for (_, r) in results {
        let r = r?;
        sum.clips.extend(r.clips);
        sum.frames += r.frames;
        sum.points += r.points;
        sum.labels += r.labels;
        sum.moving_labels += r.moving_labels;
        sum.tracks += r.tracks;
        sum.bytes += r.bytes;
    }
    if sum.frames != total {
        return Err(SynthError::Config(format!(
            "internal: wrote {} of {total} frames",
            sum.frames
        )));
    }

    let table = ClipTable::from_clips(
        clips.iter().map(|(_, c)| c.clone()).collect(),
        CLIP_FILE_NAME,
    );
    write(dir.join(CLIP_FILE_NAME), table.to_csv().as_bytes())?;
    let trees: &[&str] = if cfg.accumulated {
        &["lidar", "radar", "radar_3frames", "radar_5frames"]
    } else {
        &["lidar", "radar"]
    };
    for tree in trees {
        let d = dir.join(tree).join("ImageSets");
        std::fs::create_dir_all(&d).map_err(io(&d))?;
        for split in [Split::Train, Split::Val, Split::Test] {
            let ids: Vec<u32> = table.in_split(split).flat_map(Clip::frames).collect();
            write(
                d.join(format!("{}.txt", split.name())),
                format_image_set(&ids).as_bytes(),
            )?;
        }
    }
    let info = format!(
        "generated by vod-synth (ratrack {}): --seed {} --clips {} --frames-per-clip {}{}{}\n",
        env!("CARGO_PKG_VERSION"),
        cfg.seed,
        cfg.clips,
        cfg.frames_per_clip,
        if cfg.accumulated {
            " --accumulated"
        } else {
            ""
        },
        if cfg.quirks { " --quirks" } else { "" },
    );
    write(dir.join("ratrack_synth.txt"), info.as_bytes())?;
    Ok(sum)
}

/// Generate a dataset at `out` atomically: built in a temporary directory beside `out`, then
/// renamed. `out` must not exist or be an empty directory; with `force`, an existing dataset
/// written by vod-synth (it has `ratrack_clips.csv`) is replaced.
pub fn generate(out: &Path, cfg: &SynthConfig, force: bool) -> Result<SynthSummary, SynthError> {
    select_clips(cfg)?;
    let mut replace = false;
    if out.exists() {
        let empty = out.is_dir() && std::fs::read_dir(out).map_err(io(out))?.next().is_none();
        if !empty {
            if !force {
                return Err(SynthError::Exists {
                    path: out.to_path_buf(),
                });
            }
            if !out.join(CLIP_FILE_NAME).is_file() {
                return Err(SynthError::NotOurs {
                    path: out.to_path_buf(),
                });
            }
        }
        replace = true;
    }
    let parent = match out.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    std::fs::create_dir_all(&parent).map_err(io(&parent))?;
    let name = out
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "vod".into());
    let tmp = tempfile::Builder::new()
        .prefix(&format!(".{name}.vod-synth-"))
        .tempdir_in(&parent)
        .map_err(io(&parent))?;
    let registered = crate::util::cleanup::register(tmp.path());
    let sum = write_dataset(tmp.path(), cfg)?;
    drop(registered);
    let built = tmp.keep();
    let old = if replace {
        let trash = parent.join(format!(".{name}.vod-synth-old-{}", std::process::id()));
        std::fs::rename(out, &trash).map_err(io(out))?;
        Some(trash)
    } else {
        None
    };
    if let Err(source) = std::fs::rename(&built, out) {
        // Put the old dataset back and drop the new one.
        if let Some(t) = &old {
            let _ = std::fs::rename(t, out);
        }
        let _ = std::fs::remove_dir_all(&built);
        return Err(SynthError::Io {
            path: out.to_path_buf(),
            source,
        });
    }
    if let Some(t) = old {
        std::fs::remove_dir_all(&t).map_err(io(&t))?;
    }
    Ok(sum)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clip_selection() {
        let c = select_clips(&SynthConfig::default()).unwrap();
        let names: Vec<&str> = c.iter().map(|(_, c)| c.name.as_str()).collect();
        assert_eq!(names, ["delft_1", "delft_2", "delft_3", "delft_14"]);
        assert!(c.iter().all(|(_, c)| c.len() == 150));
        assert_eq!(c[1].1.first, 544);
        let all = select_clips(&SynthConfig {
            clips: 24,
            frames_per_clip: 10_000,
            ..Default::default()
        })
        .unwrap();
        assert_eq!(all.iter().map(|(_, c)| c.len()).sum::<usize>(), 8682);
        assert_eq!(
            all.iter().map(|(_, c)| c.clone()).collect::<Vec<_>>(),
            ClipTable::vod().clips()
        );
        assert!(select_clips(&SynthConfig {
            clips: 25,
            ..Default::default()
        })
        .is_err());
        assert!(select_clips(&SynthConfig {
            clips: 0,
            ..Default::default()
        })
        .is_err());
    }
}
