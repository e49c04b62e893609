//! Bounded mutation fuzzing of every parser (issue 9, item 7): each test mutates valid inputs
//! (truncation at every record, chunk or line boundary, random values in every numeric field,
//! byte flips, deleted/duplicated records, inserted bytes) with a fixed seed, and asserts for
//! every case: no panic, no hang, and either a clean result or an error whose text names the
//! file. The converter and the replay are also run on damaged input: a failed run leaves no
//! output. Harness, environment variables and replaying a failure: `tests/fuzz/mod.rs`;
//! `scripts/fuzz [SECONDS]` runs these tests for longer, with random seeds, in release mode.

mod fuzz;
mod vod2mcap_fixture;

use std::fs;
use std::path::{Path, PathBuf};

use fuzz::mcap::{self as fmcap, Item, Rewrite};
use fuzz::{as_text, mutate, named, run, write_file, Case, Num, Outcome, Plan, Seed};
use rand::Rng;
use ratrack::dataset::calib::{vod_lidar_calib_text, VOD_RADAR_CALIB};
use ratrack::dataset::clips::parse_image_set;
use ratrack::dataset::labels::{pair_labels, read_label_file};
use ratrack::dataset::{
    label_box, parse_label_file, parse_radar_bin, read_radar_bin, BoxRule, Calib, CalibFile,
    ClipTable, RadarVariant, VodRoot, WarningKind, VOD_CLIPS_CSV,
};
use ratrack::log::{
    convert, convert_and_commit, ConvertJob, ConvertOptions, LogReader, LogWriterOptions,
    OutputTarget,
};
use vod2mcap_fixture::{bin_bytes, labels, lidar_calib, pose_text, write_vod, RADAR_CALIB};

fn tempdir() -> tempfile::TempDir {
    tempfile::tempdir().expect("a temporary directory")
}

fn s(p: &Path) -> String {
    p.display().to_string()
}

/// Names of what is directly inside `dir`, sorted.
fn entries(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = fs::read_dir(dir)
        .map(|rd| {
            rd.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

/// Every valid seed must parse: otherwise the fuzzer would only test the error path.
fn assert_seeds_accepted(
    name: &str,
    seeds: &[Seed],
    mut f: impl FnMut(&[u8]) -> Result<Outcome, String>,
) {
    for seed in seeds {
        match f(&seed.bytes) {
            Ok(Outcome::Accepted) => {}
            Ok(Outcome::Rejected) => panic!("{name}: the unmutated seed {} is refused", seed.name),
            Err(e) => panic!("{name}: the unmutated seed {}: {e}", seed.name),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Radar `.bin`.

#[test]
fn fuzz_radar_bin() {
    let seeds = vec![
        Seed::f32s("00003.bin", bin_bytes(3)),
        Seed::f32s("00007.bin", bin_bytes(7)[..28 * 5].to_vec()),
    ];
    let dir = tempdir();
    let file = dir.path().join("radar/training/velodyne/00003.bin");
    fs::create_dir_all(file.parent().unwrap()).unwrap();
    let path = PathBuf::from("vod/radar/training/velodyne/00003.bin");
    let check = move |bytes: &[u8], from_file: bool| -> Result<Outcome, String> {
        let (r, name) = if from_file {
            write_file(&file, bytes).map_err(|e| e.to_string())?;
            (read_radar_bin(&file), s(&file))
        } else {
            (parse_radar_bin(&path, bytes), s(&path))
        };
        match r {
            Ok(points) => {
                if points.len() * 28 != bytes.len() {
                    return Err(format!(
                        "{} points from {} bytes",
                        points.len(),
                        bytes.len()
                    ));
                }
                if let Some(p) = points
                    .iter()
                    .find(|p| p.to_array().iter().any(|v| !v.is_finite()))
                {
                    return Err(format!("accepted a non-finite point {p:?}"));
                }
                Ok(Outcome::Accepted)
            }
            Err(e) => named(e.to_string(), &name),
        }
    };
    assert_seeds_accepted("radar_bin", &seeds, |b| check(b, false));
    run("radar_bin", Plan::from_env(1.0), move |case: &mut Case| {
        let (bytes, note) = mutate(&seeds, case.index, &mut case.rng);
        case.note(note);
        check(&bytes, case.index % 64 == 63)
    });
}

// ---------------------------------------------------------------------------------------------
// Label files.

/// 15- and 17-field variants of a label file (no score / a trailing extra value).
fn label_variants(text: &str) -> (String, String) {
    let (mut short, mut long) = (String::new(), String::new());
    for line in text.lines() {
        let f: Vec<&str> = line.split(' ').collect();
        short.push_str(&(f[..15].join(" ") + "\n"));
        long.push_str(&format!("{line} 0.5\n"));
    }
    (short, long)
}

/// Fuzz one label file kind: `moving` chooses `label_2` (else `label_2_tracking`); the parsed
/// lines are paired with the other file of the frame, as the dataset reader does, and boxed.
fn fuzz_labels(name: &str, moving: bool) {
    let pick = |f: u32| if moving { labels(f).0 } else { labels(f).1 };
    let other = |f: u32| if moving { labels(f).1 } else { labels(f).0 };
    let (l15, l17) = label_variants(&pick(2));
    let seeds = vec![
        Seed::text("00002.txt", &pick(2)),
        // Three objects, as frame 2 (they are paired with frame 2's other file).
        Seed::text("00005.txt", &pick(5)),
        Seed::text("15 fields", &l15),
        Seed::text("17 fields", &l17),
    ];
    let sub = if moving {
        "label_2"
    } else {
        "label_2_tracking"
    };
    let other_sub = if moving {
        "label_2_tracking"
    } else {
        "label_2"
    };
    let dir = tempdir();
    let file = dir.path().join(sub).join("00002.txt");
    fs::create_dir_all(file.parent().unwrap()).unwrap();
    let path = PathBuf::from(format!("vod/lidar/training/{sub}/00002.txt"));
    let other_path = PathBuf::from(format!("vod/lidar/training/{other_sub}/00002.txt"));
    let other_lines = parse_label_file(&other_path, &other(2)).unwrap();
    let calib = Calib::from_files(
        &CalibFile::parse(Path::new("r.txt"), RADAR_CALIB).unwrap(),
        Some(&CalibFile::parse(Path::new("l.txt"), &lidar_calib()).unwrap()),
    )
    .unwrap();
    let mut check = move |bytes: &[u8]| -> Result<Outcome, String> {
        let (lines, used) = match as_text(bytes) {
            Some(t) => (parse_label_file(&path, t), path.clone()),
            None => {
                write_file(&file, bytes).map_err(|e| e.to_string())?;
                (read_label_file(&file), file.clone())
            }
        };
        let name = s(&used);
        let lines = match lines {
            Ok(l) => l,
            Err(e) => return named(e.to_string(), &name),
        };
        let (me, them) = (
            (used.as_path(), &lines[..]),
            (other_path.as_path(), &other_lines[..]),
        );
        let (m, t) = if moving {
            (Some(me), Some(them))
        } else {
            (Some(them), Some(me))
        };
        let mut warnings = Vec::new();
        // Alone (the other file missing), then paired.
        let alone = if moving {
            pair_labels(Some(me), None, Some(2), &mut warnings)
        } else {
            pair_labels(None, Some(me), Some(2), &mut warnings)
        };
        if let Err(e) = alone {
            return named(e.to_string(), &name);
        }
        match pair_labels(m, t, Some(2), &mut warnings) {
            Ok(Some(objects)) => {
                for o in &objects {
                    for rule in [BoxRule::Standard, BoxRule::Devkit, BoxRule::Ratrack2024] {
                        let _ = label_box(o, &calib, rule);
                    }
                }
                Ok(Outcome::Accepted)
            }
            Ok(None) => Err("pairing two files gave no labels".into()),
            Err(e) => named(e.to_string(), &name),
        }
    };
    assert_seeds_accepted(name, &seeds, &mut check);
    run(name, Plan::from_env(1.0), move |case: &mut Case| {
        let (bytes, note) = mutate(&seeds, case.index, &mut case.rng);
        case.note(note);
        check(&bytes)
    });
}

#[test]
fn fuzz_label_2() {
    fuzz_labels("label_2", true);
}

#[test]
fn fuzz_label_2_tracking() {
    fuzz_labels("label_2_tracking", false);
}

// ---------------------------------------------------------------------------------------------
// Calibration files.

#[test]
fn fuzz_calib() {
    let seeds = vec![
        Seed::text("radar calib", RADAR_CALIB),
        Seed::text("lidar calib", &lidar_calib()),
        Seed::text("VoD radar calib", VOD_RADAR_CALIB),
        Seed::text("VoD lidar calib", &vod_lidar_calib_text()),
    ];
    let dir = tempdir();
    let file = dir.path().join("calib/00004.txt");
    fs::create_dir_all(file.parent().unwrap()).unwrap();
    let path = PathBuf::from("vod/radar/training/calib/00004.txt");
    let lidar = CalibFile::parse(
        Path::new("vod/lidar/training/calib/00004.txt"),
        &lidar_calib(),
    )
    .unwrap();
    let mut check = move |bytes: &[u8]| -> Result<Outcome, String> {
        let (c, name) = match as_text(bytes) {
            Some(t) => (CalibFile::parse(&path, t), s(&path)),
            None => {
                write_file(&file, bytes).map_err(|e| e.to_string())?;
                (CalibFile::read(&file), s(&file))
            }
        };
        let c = match c {
            Ok(c) => c,
            Err(e) => return named(e.to_string(), &name),
        };
        // As the radar file (with the LiDAR file of the frame), then as the LiDAR file.
        let radar_lidar = [
            Calib::from_files(&c, Some(&lidar)),
            Calib::from_files(&lidar, Some(&c)),
        ];
        for r in radar_lidar {
            match r {
                Ok(calib) => {
                    let _ = calib.t_radar_lidar();
                    let _ = calib.project(&nalgebra::Vector3::new(1.0, 0.5, 10.0));
                }
                Err(e) => return named(e.to_string(), &name),
            }
        }
        Ok(Outcome::Accepted)
    };
    assert_seeds_accepted("calib", &seeds, &mut check);
    run("calib", Plan::from_env(1.0), move |case: &mut Case| {
        let (bytes, note) = mutate(&seeds, case.index, &mut case.rng);
        case.note(note);
        check(&bytes)
    });
}

// ---------------------------------------------------------------------------------------------
// Pose files: a broken pose is a warning naming the file (the frame then has no pose).

#[test]
fn fuzz_pose() {
    let seeds = vec![
        Seed::text("00003.json", &pose_text(3)),
        Seed::text("00011.json", &pose_text(11)),
    ];
    let dir = tempdir();
    let vod = write_vod(dir.path());
    let root = VodRoot::open(&vod.root).unwrap();
    let file = root.pose_path(3).unwrap();
    let mut check = move |bytes: &[u8]| -> Result<Outcome, String> {
        write_file(&file, bytes).map_err(|e| e.to_string())?;
        let mut warnings = Vec::new();
        let pose = root.load_pose(3, &mut warnings);
        if let Some(w) = warnings.iter().find(|w| w.path != file) {
            return Err(format!("a warning about another file: {w:?}"));
        }
        match pose {
            Some(p) => {
                if !warnings.is_empty() {
                    return Err(format!("a pose and a warning: {warnings:?}"));
                }
                let all = [p.odom_camera, p.map_camera, p.utm_camera];
                if all.iter().any(|m| m.iter().any(|v| !v.is_finite())) {
                    return Err("accepted a non-finite pose".into());
                }
                Ok(Outcome::Accepted)
            }
            None if warnings.iter().any(|w| w.kind == WarningKind::BrokenPose) => {
                Ok(Outcome::Rejected)
            }
            None => Err(format!("no pose and no broken-pose warning: {warnings:?}")),
        }
    };
    assert_seeds_accepted("pose", &seeds, &mut check);
    run("pose", Plan::from_env(1.0), move |case: &mut Case| {
        let (bytes, note) = mutate(&seeds, case.index, &mut case.rng);
        case.note(note);
        check(&bytes)
    });
}

// ---------------------------------------------------------------------------------------------
// Clip table and ImageSets.

fn fixture_clip_csv() -> String {
    let mut csv = String::from("name,first,last,split\n");
    for (name, a, b, split) in vod2mcap_fixture::CLIPS {
        csv.push_str(&format!("{name},{a:05},{b:05},{split}\n"));
    }
    csv
}

#[test]
fn fuzz_clip_table() {
    let seeds = vec![
        Seed::text("fixture clips", &fixture_clip_csv()),
        Seed::text("vod_clips.csv", VOD_CLIPS_CSV),
    ];
    let dir = tempdir();
    let file = dir.path().join("ratrack_clips.csv");
    let path = PathBuf::from("vod/ratrack_clips.csv");
    let mut check = move |bytes: &[u8]| -> Result<Outcome, String> {
        let (t, name) = match as_text(bytes) {
            Some(t) => (ClipTable::parse(&path, t), s(&path)),
            None => {
                write_file(&file, bytes).map_err(|e| e.to_string())?;
                (ClipTable::read(&file), s(&file))
            }
        };
        match t {
            Ok(t) => {
                let _ = t.frame_count();
                for c in t.clips() {
                    let _ = (
                        t.by_frame(c.first),
                        t.by_frame(c.last),
                        t.overlapping(c.first, c.last).count(),
                    );
                    if t.get(&c.name).is_err() {
                        return Err(format!("clip {} not found by name", c.name));
                    }
                }
                Ok(Outcome::Accepted)
            }
            Err(e) => named(e.to_string(), &name),
        }
    };
    assert_seeds_accepted("clip_table", &seeds, &mut check);
    run("clip_table", Plan::from_env(1.0), move |case: &mut Case| {
        let (bytes, note) = mutate(&seeds, case.index, &mut case.rng);
        case.note(note);
        check(&bytes)
    });
}

#[test]
fn fuzz_image_set() {
    let ids: String = (0..40).map(|i| format!("{:05}\n", i * 7)).collect();
    let seeds = vec![Seed::text("val.txt", &ids)];
    let dir = tempdir();
    let vod = write_vod(dir.path());
    let root = VodRoot::open(&vod.root).unwrap();
    let file = vod.root.join("lidar/ImageSets/val.txt");
    let path = PathBuf::from("vod/lidar/ImageSets/val.txt");
    let mut check = move |bytes: &[u8]| -> Result<Outcome, String> {
        let (r, name) = match as_text(bytes) {
            Some(t) => (parse_image_set(&path, t).map(Some), s(&path)),
            // Not UTF-8: through the dataset reader, which reads the file.
            None => {
                write_file(&file, bytes).map_err(|e| e.to_string())?;
                (root.image_set(ratrack::dataset::Split::Val), s(&file))
            }
        };
        match r {
            Ok(_) => Ok(Outcome::Accepted),
            Err(e) => named(e.to_string(), &name),
        }
    };
    assert_seeds_accepted("image_set", &seeds, &mut check);
    run("image_set", Plan::from_env(0.25), move |case: &mut Case| {
        let (bytes, note) = mutate(&seeds, case.index, &mut case.rng);
        case.note(note);
        check(&bytes)
    });
}

// ---------------------------------------------------------------------------------------------
// MCAP logs: the reader (`LogReader`), and the replay's records read by the evaluator.

/// The fixture's clip_b frames 10 and 11 (frame 10 with an empty pose file), as vod2mcap writes
/// them (zstd chunks of 4 KiB, so that there are several).
fn converted_log(dir: &Path) -> Vec<u8> {
    let vod = write_vod(dir);
    let root = VodRoot::open(&vod.root).unwrap();
    let clip = root.clips().get("clip_b").unwrap().clone();
    let job = ConvertJob {
        clip,
        frames: vec![10, 11],
        out: dir.join("seed.mcap"),
    };
    let opts = ConvertOptions {
        variant: RadarVariant::Single,
        source_root: "vod".into(),
        writer: LogWriterOptions {
            chunk_size: 4096,
            ..LogWriterOptions::default()
        },
        prefetch: false,
    };
    let pending = convert(&root, &[job], &opts, |_, _, _| {}).unwrap();
    for p in pending {
        p.commit().unwrap();
    }
    fs::read(dir.join("seed.mcap")).unwrap()
}

/// The converted log re-encoded: uncompressed chunks without CRCs (so that flipped bytes reach
/// the record parser), and without chunks.
fn plain_variants(bytes: &[u8]) -> Vec<(&'static str, Vec<u8>)> {
    let (library, items) = fmcap::items(bytes);
    let plain = Rewrite {
        chunked: true,
        crcs: false,
        chunk_size: 2048,
    };
    let flat = Rewrite {
        chunked: false,
        crcs: false,
        chunk_size: 0,
    };
    vec![
        (
            "uncompressed chunks",
            fmcap::write(&library, &items, plain).unwrap(),
        ),
        ("no chunks", fmcap::write(&library, &items, flat).unwrap()),
    ]
}

/// Read a whole log; an error (or the cut-off warning) must name it.
fn read_log(path: &Path) -> Result<Outcome, String> {
    let name = s(path);
    let reader = match LogReader::open(path) {
        Ok(r) => r,
        Err(e) => return named(e.to_string(), &name),
    };
    let _ = reader.metadata().frame_count;
    match reader.read_all() {
        Ok((frames, trunc)) => {
            for f in &frames {
                let frame = f.to_frame();
                let _ = frame.radar_boxes();
                let _ = f.labelled_boxes().count();
            }
            match trunc {
                Some(t) if !t.to_string().contains(&name) => {
                    Err(format!("cut-off warning without the file: {t}"))
                }
                Some(_) => Ok(Outcome::Rejected),
                None => Ok(Outcome::Accepted),
            }
        }
        Err(e) => named(e.to_string(), &name),
    }
}

/// Replay a (damaged) log into `out` and `results/`: on failure no output may be left in
/// `out`'s directory (the MCAP, the result files: both are written whole or not at all).
fn replay_leaves_nothing(input: &Path, out_dir: &Path) -> Result<(), String> {
    use ratrack::pipeline::replay::{replay, ReplayOptions};
    let out = out_dir.join("replayed.mcap");
    let results = out_dir.join("results");
    let r = replay(&ReplayOptions {
        input: input.to_path_buf(),
        out: Some(out.clone()),
        results: Some(results.clone()),
        ..ReplayOptions::default()
    });
    match r {
        Ok(_) => {
            if !out.is_file() || !results.is_dir() {
                return Err("replay succeeded without writing its outputs".into());
            }
            fs::remove_file(&out).map_err(|e| e.to_string())?;
            fs::remove_dir_all(&results).map_err(|e| e.to_string())?;
            Ok(())
        }
        Err(e) => {
            let left = entries(out_dir);
            if !left.is_empty() {
                return Err(format!("a failed replay ({e}) left {left:?} behind"));
            }
            let msg = e.to_string();
            if !msg.contains(&s(input)) && !msg.contains(&s(&out)) && !msg.contains(&s(&results)) {
                return Err(format!("the replay error names neither file: {msg}"));
            }
            Ok(())
        }
    }
}

/// Replace a message's payload with a mutated copy (JSON payloads as text, with their numbers
/// as fields; binary payloads byte-wise) or drop, duplicate, reorder or renumber a message.
fn mutate_messages(
    items: &[Item],
    targets: &[usize],
    rng: &mut rand_chacha::ChaCha8Rng,
) -> (Vec<Item>, String) {
    let mut items = items.to_vec();
    let k = targets[rng.random_range(0..targets.len())];
    let what = fmcap::describe(&items, k);
    let Item::Message(h, data) = items[k].clone() else {
        unreachable!()
    };
    let note = match rng.random_range(0..20) {
        0 => {
            items.remove(k);
            format!("{what} dropped")
        }
        1 => {
            items.insert(k, Item::Message(h, data.clone()));
            format!("{what} duplicated")
        }
        2 if k + 1 < items.len() => {
            items.swap(k, k + 1);
            format!("{what} swapped with the next record")
        }
        3 => {
            let mut h2 = h;
            h2.sequence = [0, 1, 9, 11, 13, u32::MAX][rng.random_range(0..6)];
            let n = format!("{what}: sequence set to {}", h2.sequence);
            items[k] = Item::Message(h2, data);
            n
        }
        _ => {
            let json = data.first() == Some(&b'{');
            let seed = if json {
                Seed::text(&what, &String::from_utf8_lossy(&data))
            } else {
                let mut s = Seed::new(&what, data.clone(), vec![], vec![]);
                // Point values are little-endian f32s at the end of a PointCloud message.
                let n = data.len() / 4;
                s.fields = (n.saturating_sub(200)..n)
                    .map(|i| {
                        (
                            data.len() - 4 * (n - i)..data.len() - 4 * (n - i) + 4,
                            Num::F32,
                        )
                    })
                    .collect();
                s
            };
            let (bytes, n) = mutate(std::slice::from_ref(&seed), u64::MAX, rng);
            items[k] = Item::Message(h, bytes);
            n
        }
    };
    (items, note)
}

#[test]
fn fuzz_mcap_reader() {
    let dir = tempdir();
    let original = converted_log(&dir.path().join("seed"));
    let mut seeds = vec![fmcap::seed("vod2mcap log (zstd)", original.clone())];
    for (name, bytes) in plain_variants(&original) {
        seeds.push(fmcap::seed(name, bytes));
    }
    let (library, items) = fmcap::items(&original);
    let messages: Vec<usize> = (0..items.len())
        .filter(|&k| matches!(items[k], Item::Message(..)))
        .collect();
    let file = dir.path().join("case.mcap");
    let out_dir = dir.path().join("out");
    fs::create_dir_all(&out_dir).unwrap();
    assert_seeds_accepted("mcap_reader", &seeds, |b| {
        fs::write(&file, b).unwrap();
        read_log(&file)
    });
    run(
        "mcap_reader",
        Plan::from_env(1.0),
        move |case: &mut Case| {
            // Even cases: the file's structure; odd cases: one message, re-encoded with correct
            // lengths and CRCs so that the damage reaches the decoders.
            let bytes = if case.index.is_multiple_of(2) {
                let (bytes, note) = mutate(&seeds, case.index / 2, &mut case.rng);
                case.note(note);
                bytes
            } else {
                let (mutated, note) = mutate_messages(&items, &messages, &mut case.rng);
                case.note(note);
                let how = Rewrite {
                    chunked: true,
                    crcs: true,
                    chunk_size: 4096,
                };
                match fmcap::write(&library, &mutated, how) {
                    Some(b) => b,
                    None => return Ok(Outcome::Rejected),
                }
            };
            write_file(&file, &bytes).map_err(|e| e.to_string())?;
            let r = read_log(&file)?;
            if case.index % 64 == 5 {
                replay_leaves_nothing(&file, &out_dir)?;
            }
            Ok(r)
        },
    );
}

#[test]
fn fuzz_replay_mcap_records() {
    use ratrack::eval::gt::GtBuildOptions;
    use ratrack::eval::mcap_input::McapInput;
    use ratrack::pipeline::replay::{replay, ReplayOptions};
    let dir = tempdir();
    fs::write(
        dir.path().join("in.mcap"),
        converted_log(&dir.path().join("seed")),
    )
    .unwrap();
    let replayed = dir.path().join("replayed.mcap");
    replay(&ReplayOptions {
        input: dir.path().join("in.mcap"),
        out: Some(replayed.clone()),
        ..ReplayOptions::default()
    })
    .unwrap();
    let original = fs::read(&replayed).unwrap();
    let (library, items) = fmcap::items(&original);
    let topics = fmcap::topics(&items);
    let ours: Vec<usize> = (0..items.len())
        .filter(|&k| matches!(&items[k], Item::Message(h, _) if topics[&h.channel_id].0.starts_with("/ratrack/")))
        .collect();
    assert!(
        ours.len() >= 6,
        "the replay wrote {} /ratrack messages",
        ours.len()
    );
    // Every number of every /ratrack message, in turn, then random mutations.
    let fields: Vec<(usize, usize)> = ours
        .iter()
        .flat_map(|&k| {
            let Item::Message(_, d) = &items[k] else {
                unreachable!()
            };
            (0..fuzz::number_tokens(d).len()).map(move |f| (k, f))
        })
        .collect();
    let mut plain = plain_variants(&original);
    let plain = fmcap::seed("replay log (uncompressed)", plain.swap_remove(0).1);
    let file = dir.path().join("case.mcap");
    let check = move |path: &Path, ratrack2024: bool| -> Result<Outcome, String> {
        let opts = if ratrack2024 {
            GtBuildOptions::ratrack2024()
        } else {
            GtBuildOptions::standard()
        };
        let mut input = McapInput::default();
        match input.add_log(path, opts) {
            Ok(()) => Ok(Outcome::Accepted),
            Err(e) => named(e.to_string(), &s(path)),
        }
    };
    fs::write(&file, &original).unwrap();
    assert!(matches!(check(&file, false), Ok(Outcome::Accepted)));
    assert!(matches!(check(&file, true), Ok(Outcome::Accepted)));
    let how = Rewrite {
        chunked: true,
        crcs: true,
        chunk_size: 4096,
    };
    run(
        "replay_mcap_records",
        Plan::from_env(1.0),
        move |case: &mut Case| {
            let i = case.index as usize;
            let bytes = if i < fields.len() {
                let (k, f) = fields[i];
                let mut items = items.clone();
                let Item::Message(h, d) = items[k].clone() else {
                    unreachable!()
                };
                let seed = Seed::text(&fmcap::describe(&items, k), &String::from_utf8_lossy(&d));
                let (b, note) = fuzz::replace_field(&seed, f, &mut case.rng);
                case.note(note);
                items[k] = Item::Message(h, b);
                fmcap::write(&library, &items, how)
            } else if case.rng.random_bool(0.2) {
                let (b, note) = mutate(std::slice::from_ref(&plain), u64::MAX, &mut case.rng);
                case.note(note);
                Some(b)
            } else {
                let (mutated, note) = mutate_messages(&items, &ours, &mut case.rng);
                case.note(note);
                fmcap::write(&library, &mutated, how)
            };
            let Some(bytes) = bytes else {
                return Ok(Outcome::Rejected);
            };
            write_file(&file, &bytes).map_err(|e| e.to_string())?;
            check(&file, case.index % 2 == 1)
        },
    );
}

// ---------------------------------------------------------------------------------------------
// JSON-lines GT and predictions.

#[test]
fn fuzz_jsonl() {
    use ratrack::eval::jsonl::{read_gt, read_predictions};
    let gt = "{\"seq\": \"delft_1\", \"frame\": 0, \"gt_id\": 3, \"points\": [12, 40, 41]}\n\
{\"seq\": \"delft_1\", \"frame\": 0, \"gt_id\": 4, \"points\": [1, 2]}\n\
\n\
{\"seq\": \"delft_1\", \"frame\": 1, \"gt_id\": 3, \"points\": [12, 40, 58]}\n\
{\"frame\": 2, \"gt_id\": -7, \"points\": []}\n";
    let pred = "{\"seq\": \"delft_1\", \"frame\": 0, \"track_id\": 7, \"confidence\": 0.83, \"points\": [12, 40, 58]}\n\
{\"seq\": \"delft_1\", \"frame\": 0, \"track_id\": 8, \"confidence\": 0.0, \"points\": [1]}\n\
{\"seq\": \"delft_1\", \"frame\": 1, \"track_id\": 7, \"confidence\": 1.0, \"points\": [12, 40, 41], \"extra\": [1.5, 2]}\n\
{\"frame\": 4294967295, \"track_id\": 1, \"confidence\": 1e-3, \"points\": [4294967295]}\n";
    let seeds = vec![Seed::text("gt.jsonl", gt), Seed::text("pred.jsonl", pred)];
    let dir = tempdir();
    let file = dir.path().join("objects.jsonl");
    let mut check = move |bytes: &[u8]| -> Result<Outcome, String> {
        write_file(&file, bytes).map_err(|e| e.to_string())?;
        let name = s(&file);
        let g = read_gt(&file).map(|_| ());
        let p = read_predictions(&file).map(|_| ());
        let mut outcome = Outcome::Rejected;
        for r in [g, p] {
            match r {
                Ok(()) => outcome = Outcome::Accepted,
                Err(e) => {
                    named(e.to_string(), &name)?;
                }
            }
        }
        Ok(outcome)
    };
    assert_seeds_accepted("jsonl", &seeds, &mut check);
    run("jsonl", Plan::from_env(1.0), move |case: &mut Case| {
        let (bytes, note) = mutate(&seeds, case.index, &mut case.rng);
        case.note(note);
        check(&bytes)
    });
}

// ---------------------------------------------------------------------------------------------
// RaTrack-format result files and directories.

#[test]
fn fuzz_result_files() {
    use ratrack::eval::ratrack_format::to_predictions;
    use ratrack::tracker::results::{parse_file, read_dir, result_line};
    let cloud: Vec<[f32; 3]> = vec![
        [12.436567, -3.118069, -0.654919],
        [12.701294, -3.249309, -0.541022],
        [30.11, 4.02, 1.0],
        [1.0, 2.0, 3.0],
    ];
    let mut text = String::new();
    text.push_str(&result_line(3, 0.873_451_2, [cloud[0], cloud[1]]));
    text.push_str(&result_line(11, 0.0, [cloud[2]]));
    text.push_str("NA 1 -1 -1 0.5 7.0 1.0 2.0 3.0\n");
    let seeds = vec![Seed::text("00012.txt", &text)];
    let dir = tempdir();
    let results = dir.path().join("results");
    let clip_dir = results.join("delft_1");
    fs::create_dir_all(&clip_dir).unwrap();
    let file = clip_dir.join("00012.txt");
    let name = "results/delft_1/00012.txt".to_string();
    let check = move |bytes: &[u8], whole_dir: Option<u32>| -> Result<Outcome, String> {
        if whole_dir.is_none() {
            if let Some(t) = as_text(bytes) {
                return match parse_file(t, &name) {
                    Ok(_) => Ok(Outcome::Accepted),
                    Err(e) => named(e.to_string(), &name),
                };
            }
        }
        // The directory reader, sometimes with a second file for the same frame or a file name
        // that is not a frame number.
        for e in entries(&clip_dir) {
            fs::remove_file(clip_dir.join(e)).map_err(|e| e.to_string())?;
        }
        write_file(&file, bytes).map_err(|e| e.to_string())?;
        match whole_dir {
            Some(1) => write_file(clip_dir.join("12.txt"), bytes).map_err(|e| e.to_string())?,
            Some(2) => {
                write_file(clip_dir.join("frame12.txt"), bytes).map_err(|e| e.to_string())?
            }
            _ => {}
        }
        let rd = match read_dir(&results) {
            Ok(rd) => rd,
            Err(e) => return named(e.to_string(), &s(&clip_dir)),
        };
        match to_predictions(&rd, &results, |_, _| Some(&cloud[..])) {
            Ok(_) => Ok(Outcome::Accepted),
            Err(e) => named(e.to_string(), &s(&clip_dir)),
        }
    };
    assert_seeds_accepted("result_files", &seeds, |b| check(b, None));
    assert_seeds_accepted("result_files", &seeds, |b| check(b, Some(0)));
    run(
        "result_files",
        Plan::from_env(1.0),
        move |case: &mut Case| {
            let (bytes, note) = mutate(&seeds, case.index, &mut case.rng);
            let whole = (case.index % 8 == 7).then(|| case.rng.random_range(0..3));
            case.note(format!("{note} (directory: {whole:?})"));
            check(&bytes, whole)
        },
    );
}

// ---------------------------------------------------------------------------------------------
// Configuration files (TOML).

#[test]
fn fuzz_tracker_config_toml() {
    use ratrack::tracker::config::TrackerConfig;
    let seeds = vec![
        Seed::text(
            "default tracker config",
            &TrackerConfig::default().to_toml_string(),
        ),
        Seed::text(
            "ratrack rules config",
            &TrackerConfig::ratrack_rules().to_toml_string(),
        ),
        Seed::text(
            "partial config",
            "[clustering]\neps = 2.0\n[management]\nmode = \"ratrack\"\n",
        ),
    ];
    let origin = "configs/tracker.toml";
    let dir = tempdir();
    let file = dir.path().join("tracker.toml");
    let mut check = move |bytes: &[u8]| -> Result<Outcome, String> {
        let (r, name) = match as_text(bytes) {
            Some(t) => (TrackerConfig::from_toml_str(t, origin), origin.to_string()),
            // Not UTF-8: through the file reader.
            None => {
                write_file(&file, bytes).map_err(|e| e.to_string())?;
                (TrackerConfig::from_toml_file(&file), s(&file))
            }
        };
        match r {
            Ok(c) => {
                let back = c.to_toml_string();
                TrackerConfig::from_toml_str(&back, "printed").map_err(|e| {
                    format!(
                        "an accepted config does not read back from its own TOML ({e}):\n{back}"
                    )
                })?;
                let _ = c.to_json_string();
                Ok(Outcome::Accepted)
            }
            Err(e) => named(e.to_string(), &name),
        }
    };
    assert_seeds_accepted("tracker_config_toml", &seeds, &mut check);
    run(
        "tracker_config_toml",
        Plan::from_env(1.0),
        move |case: &mut Case| {
            let (bytes, note) = mutate(&seeds, case.index, &mut case.rng);
            case.note(note);
            check(&bytes)
        },
    );
}

/// `ratrack-train --config FILE --print-config`: the binary that reads a training config file.
fn train_print_config(file: &Path) -> (bool, String) {
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_ratrack-train"))
        .arg("--config")
        .arg(file)
        .arg("--print-config")
        .env("RATRACK_QUIET", "1")
        .output()
        .expect("run ratrack-train");
    (
        o.status.success(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[test]
fn fuzz_train_config_toml() {
    use ratrack::train::config::TrainConfig;
    let seeds = vec![
        Seed::text("paper schedule", &TrainConfig::paper().to_toml()),
        Seed::text(
            "ratrack2024 schedule",
            &TrainConfig::ratrack2024().to_toml(),
        ),
    ];
    let dir = tempdir();
    let file = dir.path().join("train.toml");
    let check = move |bytes: &[u8], via_binary: bool| -> Result<Outcome, String> {
        let parsed = as_text(bytes).map(TrainConfig::from_toml);
        let outcome = match &parsed {
            Some(Ok(c)) => {
                let total = c.total_epochs();
                for e in 0..total.min(64) {
                    let _ = c.epoch_plan(e);
                }
                let _ = c.data.val_pairs_limit();
                TrainConfig::from_toml(&c.to_toml())
                    .map_err(|e| format!("does not read back: {e}"))?;
                Outcome::Accepted
            }
            // The library parses text; the binary that reads the file names it (checked on a
            // sample of the cases, a process per case being slow).
            _ => Outcome::Rejected,
        };
        if via_binary {
            write_file(&file, bytes).map_err(|e| e.to_string())?;
            let (ok, stderr) = train_print_config(&file);
            if stderr.contains("panicked") {
                return Err(format!("ratrack-train panicked: {stderr}"));
            }
            match (ok, &outcome) {
                (true, Outcome::Accepted) => {}
                (false, Outcome::Rejected) => {
                    named(stderr, &s(&file))?;
                }
                _ => {
                    return Err(format!(
                        "ratrack-train exit {ok} but the library says {parsed:?}: {stderr}"
                    ))
                }
            }
        }
        Ok(outcome)
    };
    assert_seeds_accepted("train_config_toml", &seeds, |b| check(b, true));
    run(
        "train_config_toml",
        Plan::from_env(1.0),
        move |case: &mut Case| {
            let (bytes, note) = mutate(&seeds, case.index, &mut case.rng);
            case.note(note);
            check(&bytes, case.index % 500 == 250)
        },
    );
}

// ---------------------------------------------------------------------------------------------
// Weight files.

#[cfg(feature = "candle")]
mod weights {
    use super::*;
    use candle_core::{Device, Tensor};
    use ratrack::model::weights::{pickle, WeightStore};
    use std::io::{Cursor, Read, Write};

    /// A small state dict: float matrices and vectors, an int64 scalar.
    fn small_store() -> WeightStore {
        let d = &Device::Cpu;
        let t = vec![
            (
                "enc.weight".to_string(),
                Tensor::from_vec(
                    (0..6).map(|i| i as f32 * 0.5).collect::<Vec<f32>>(),
                    (2, 3),
                    d,
                )
                .unwrap(),
            ),
            (
                "enc.bias".to_string(),
                Tensor::from_vec(vec![0.1f32, -0.2, 0.3], 3, d).unwrap(),
            ),
            (
                "enc.bn.num_batches_tracked".to_string(),
                Tensor::new(1234i64, d).unwrap(),
            ),
            (
                "head.weight".to_string(),
                Tensor::from_vec((0..8).map(|i| i as f32).collect::<Vec<f32>>(), (4, 1, 2), d)
                    .unwrap(),
            ),
        ];
        WeightStore::from_tensors("small", t).unwrap()
    }

    /// The records of a zip archive, in order.
    fn zip_records(bytes: &[u8]) -> Vec<(String, Vec<u8>)> {
        let mut z = zip::ZipArchive::new(Cursor::new(bytes)).unwrap();
        (0..z.len())
            .map(|i| {
                let mut f = z.by_index(i).unwrap();
                let mut v = Vec::new();
                f.read_to_end(&mut v).unwrap();
                (f.name().unwrap().into_owned(), v)
            })
            .collect()
    }

    fn zip_of(records: &[(String, Vec<u8>)]) -> Vec<u8> {
        use zip::write::SimpleFileOptions;
        let mut w = zip::ZipWriter::new(Cursor::new(Vec::new()));
        let o = SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
        for (name, data) in records {
            w.start_file(name.as_str(), o).unwrap();
            w.write_all(data).unwrap();
        }
        w.finish().unwrap().into_inner()
    }

    /// A zip seed: every local header, data start, central directory entry and the end record
    /// are boundaries; their numeric fields (sizes, offsets, CRCs, counts, name lengths) fields.
    fn zip_seed(name: &str, bytes: Vec<u8>) -> Seed {
        let mut bounds = Vec::new();
        let mut fields = Vec::new();
        let mut f = |at: usize, layout: &[(usize, Num)]| {
            for &(off, kind) in layout {
                let w = match kind {
                    Num::U16 => 2,
                    Num::U32 => 4,
                    _ => unreachable!(),
                };
                fields.push((at + off..at + off + w, kind));
            }
        };
        use Num::{U16, U32};
        let local = [
            (4, U16),
            (6, U16),
            (8, U16),
            (10, U16),
            (12, U16),
            (14, U32),
            (18, U32),
            (22, U32),
            (26, U16),
            (28, U16),
        ];
        let central = [
            (4, U16),
            (6, U16),
            (8, U16),
            (10, U16),
            (16, U32),
            (20, U32),
            (24, U32),
            (28, U16),
            (30, U16),
            (32, U16),
            (34, U16),
            (42, U32),
        ];
        let mut z = zip::ZipArchive::new(Cursor::new(&bytes[..])).unwrap();
        for i in 0..z.len() {
            let e = z.by_index(i).unwrap();
            let (h, d, c) = (
                e.header_start() as usize,
                e.data_start().unwrap() as usize,
                e.central_header_start() as usize,
            );
            bounds.extend([h, h + 30, d, d + e.compressed_size() as usize, c, c + 46]);
            f(h, &local);
            f(c, &central);
        }
        let eocd = (0..bytes.len() - 3)
            .rev()
            .find(|&i| bytes[i..i + 4] == *b"PK\x05\x06")
            .unwrap();
        bounds.push(eocd);
        f(
            eocd,
            &[
                (4, U16),
                (6, U16),
                (8, U16),
                (10, U16),
                (12, U32),
                (16, U32),
                (20, U16),
            ],
        );
        Seed::new(name, bytes, bounds, fields)
    }

    /// A pickle seed: every byte a boundary (a pickle is a stream of opcodes), the arguments
    /// of the integer opcodes (BININT1/2/4, LONG1: sizes, strides, offsets, element counts)
    /// fields.
    fn pickle_seed(name: &str, pkl: Vec<u8>) -> Seed {
        let mut fields = Vec::new();
        let mut i = 0;
        while i < pkl.len() {
            match pkl[i] {
                b'K' if i + 1 < pkl.len() => fields.push((i + 1..i + 2, Num::U8)),
                b'M' if i + 2 < pkl.len() => fields.push((i + 1..i + 3, Num::U16)),
                b'J' if i + 4 < pkl.len() => fields.push((i + 1..i + 5, Num::U32)),
                0x8a if i + 1 < pkl.len() => {
                    let n = pkl[i + 1] as usize;
                    if (1..=8).contains(&n) && i + 2 + n <= pkl.len() {
                        fields.push((i + 2..i + 2 + n, if n == 8 { Num::U64 } else { Num::U8 }));
                    }
                }
                _ => {}
            }
            i += 1;
        }
        let len = pkl.len();
        Seed::new(name, pkl, (0..len).collect(), fields)
    }

    fn load(path: &Path) -> Result<Outcome, String> {
        match WeightStore::load(path) {
            Ok(store) => {
                let keys: Vec<String> = store.keys().map(String::from).collect();
                for k in keys {
                    store
                        .tensor(&k)
                        .ok_or_else(|| format!("listed key {k} is not in the store"))?;
                }
                let _ = store.info();
                Ok(Outcome::Accepted)
            }
            Err(e) => named(e.to_string(), &s(path)),
        }
    }

    #[test]
    fn fuzz_pytorch_checkpoint() {
        let t7 = small_store().to_t7_bytes("small").unwrap();
        let records = zip_records(&t7);
        let pkl_at = records
            .iter()
            .position(|(n, _)| n.ends_with("/data.pkl"))
            .unwrap();
        let zip = zip_seed("small.t7", t7.clone());
        let pkl = pickle_seed("small data.pkl", records[pkl_at].1.clone());
        // The real checkpoint's data.pkl, as PyTorch wrote it (read once; its 7 MB of storages
        // are not re-read per case).
        let golden = zip_records_named(&fs::read(super::common_golden_t7()).unwrap(), "/data.pkl");
        let real = pickle_seed("PyTorch data.pkl", golden);
        pickle::read_state_dict(&real.bytes).expect("the real data.pkl reads");
        let dir = tempdir();
        let file = dir.path().join("weights.t7");
        fs::write(&file, &t7).unwrap();
        assert!(matches!(load(&file), Ok(Outcome::Accepted)));
        run(
            "pytorch_checkpoint",
            Plan::from_env(1.0),
            move |case: &mut Case| {
                let sub = case.index / 3;
                match case.index % 3 {
                    // The archive: headers, central directory, storages (CRC-checked).
                    0 => {
                        let (bytes, note) = mutate(std::slice::from_ref(&zip), sub, &mut case.rng);
                        case.note(note);
                        write_file(&file, &bytes).map_err(|e| e.to_string())?;
                        load(&file)
                    }
                    // The pickle, re-zipped with a correct CRC so that it reaches the interpreter
                    // and the storage views.
                    1 => {
                        let (bytes, note) = mutate(std::slice::from_ref(&pkl), sub, &mut case.rng);
                        case.note(note);
                        let mut recs = records.clone();
                        recs[pkl_at].1 = bytes;
                        write_file(&file, zip_of(&recs)).map_err(|e| e.to_string())?;
                        load(&file)
                    }
                    // PyTorch's own pickle, in memory (errors name data.pkl and the byte; the
                    // loader adds the file, as above).
                    _ => {
                        let (bytes, note) = mutate(std::slice::from_ref(&real), sub, &mut case.rng);
                        case.note(note);
                        match pickle::read_state_dict(&bytes) {
                            Ok(_) => Ok(Outcome::Accepted),
                            Err(e) => named(e.to_string(), "data.pkl"),
                        }
                    }
                }
            },
        );
    }

    fn zip_records_named(bytes: &[u8], suffix: &str) -> Vec<u8> {
        let mut z = zip::ZipArchive::new(Cursor::new(bytes)).unwrap();
        let name = z
            .file_names()
            .find_map(|n| {
                n.ok()
                    .filter(|n| n.ends_with(suffix))
                    .map(|n| n.into_owned())
            })
            .unwrap();
        let mut v = Vec::new();
        z.by_name(&name).unwrap().read_to_end(&mut v).unwrap();
        v
    }

    #[test]
    fn fuzz_safetensors() {
        let st = small_store().to_safetensors_bytes().unwrap();
        let n = u64::from_le_bytes(st[..8].try_into().unwrap()) as usize;
        let header = String::from_utf8(st[8..8 + n].to_vec()).unwrap();
        // Boundaries: the header's end and every tensor's data range; fields: the header length,
        // every number of the JSON header (shapes, offsets), every f32 of the data.
        let mut bounds = vec![8, 8 + n];
        let meta: serde_json::Value = serde_json::from_str(&header).unwrap();
        for (k, v) in meta.as_object().unwrap() {
            if k != "__metadata__" {
                let o = &v["data_offsets"];
                bounds.push(8 + n + o[0].as_u64().unwrap() as usize);
                bounds.push(8 + n + o[1].as_u64().unwrap() as usize);
            }
        }
        let mut fields = vec![(0..8, Num::U64)];
        fields.extend(
            fuzz::number_tokens(header.as_bytes())
                .into_iter()
                .map(|r| (r.start + 8..r.end + 8, Num::Text)),
        );
        fields.extend(
            (8 + n..st.len())
                .step_by(4)
                .filter(|i| i + 4 <= st.len())
                .map(|i| (i..i + 4, Num::F32)),
        );
        let seed = Seed::new("small.safetensors", st.clone(), bounds, fields);
        let dir = tempdir();
        let file = dir.path().join("weights.safetensors");
        fs::write(&file, &st).unwrap();
        assert!(matches!(load(&file), Ok(Outcome::Accepted)));
        run(
            "safetensors",
            Plan::from_env(1.0),
            move |case: &mut Case| {
                let (mut bytes, note) =
                    mutate(std::slice::from_ref(&seed), case.index, &mut case.rng);
                // A header edit that changed the header's length: usually fix the length prefix, so
                // that the edit reaches the header parser.
                let delta = bytes.len() as i64 - st.len() as i64;
                let fixed = delta != 0
                    && bytes.len() >= 8
                    && bytes[..8] == st[..8]
                    && case.rng.random_bool(0.7);
                if fixed {
                    let m = (n as i64 + delta).max(0) as u64;
                    bytes[..8].copy_from_slice(&m.to_le_bytes());
                }
                case.note(format!(
                    "{note}{}",
                    if fixed { " (header length fixed)" } else { "" }
                ));
                write_file(&file, &bytes).map_err(|e| e.to_string())?;
                load(&file)
            },
        );
    }
}

fn common_golden_t7() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/ratrack-forward/weights.t7")
}

// ---------------------------------------------------------------------------------------------
// The converter on a damaged dataset: a clean log, or an error naming the file and no output.

#[test]
fn fuzz_convert_leaves_no_output() {
    let dir = tempdir();
    let work = dir.path().join("work");
    let vod = write_vod(&work);
    let frames = [10u32, 11];
    // The inputs of clip_b's first frames, each a seed for its own mutations.
    let mut inputs: Vec<(PathBuf, Seed)> = Vec::new();
    for &f in &frames {
        inputs.push((
            vod.radar_bin(f),
            Seed::f32s(&format!("{f:05}.bin"), fs::read(vod.radar_bin(f)).unwrap()),
        ));
        for p in [vod.label(f), vod.tracking_label(f), vod.pose(f)] {
            let text = fs::read_to_string(&p).unwrap();
            inputs.push((p.clone(), Seed::text(&s(&p), &text)));
        }
        for sub in ["radar", "lidar"] {
            let p = vod.root.join(format!("{sub}/training/calib/{f:05}.txt"));
            let text = fs::read_to_string(&p).unwrap();
            inputs.push((p.clone(), Seed::text(&s(&p), &text)));
        }
    }
    let csv = vod.root.join("ratrack_clips.csv");
    inputs.push((
        csv.clone(),
        Seed::text("ratrack_clips.csv", &fs::read_to_string(&csv).unwrap()),
    ));
    let out_dir = work.join("logs");
    let single = work.join("clip_b.mcap");
    let convert_once = move |into_dir: bool, damaged: &Path| -> Result<Outcome, String> {
        let target = if into_dir {
            OutputTarget::Dir(out_dir.clone())
        } else {
            OutputTarget::File(single.clone())
        };
        let out = if into_dir {
            out_dir.join("clip_b.mcap")
        } else {
            single.clone()
        };
        let result = (|| -> Result<(), String> {
            let root = VodRoot::open(&vod.root).map_err(|e| e.to_string())?;
            let clip = root
                .clips()
                .get("clip_b")
                .map_err(|e| e.to_string())?
                .clone();
            let jobs = vec![ConvertJob {
                clip,
                frames: frames.to_vec(),
                out: out.clone(),
            }];
            let opts = ConvertOptions {
                variant: RadarVariant::Single,
                source_root: "vod".into(),
                writer: LogWriterOptions::default(),
                prefetch: into_dir,
            };
            convert_and_commit(&root, &jobs, &opts, &target, |_, _, _| {})
                .map_err(|e| e.to_string())?;
            Ok(())
        })();
        // Nothing but the dataset in the work directory, unless the run succeeded.
        let left: Vec<String> = entries(&work).into_iter().filter(|e| e != "vod").collect();
        match result {
            Ok(()) => {
                let expect = if into_dir { "logs" } else { "clip_b.mcap" };
                if left != [expect] {
                    return Err(format!("a successful run left {left:?}"));
                }
                let r =
                    LogReader::open(&out).map_err(|e| format!("the output does not open: {e}"))?;
                let (fr, trunc) = r
                    .read_all()
                    .map_err(|e| format!("the output does not read: {e}"))?;
                if fr.len() != frames.len() || trunc.is_some() {
                    return Err(format!("the output holds {} frames", fr.len()));
                }
                let _ = fs::remove_dir_all(work.join("logs"));
                let _ = fs::remove_file(&single);
                Ok(Outcome::Accepted)
            }
            Err(msg) => {
                if !left.is_empty() {
                    return Err(format!("a failed run ({msg}) left {left:?}"));
                }
                // The error names the damaged file.
                named(msg, &s(damaged))
            }
        }
    };
    assert!(matches!(convert_once(true, &csv), Ok(Outcome::Accepted)));
    assert!(matches!(convert_once(false, &csv), Ok(Outcome::Accepted)));
    run(
        "convert_leaves_no_output",
        Plan::from_env(0.1),
        move |case: &mut Case| {
            let k = case.rng.random_range(0..inputs.len());
            let (path, seed) = &inputs[k];
            let (bytes, note) = mutate(std::slice::from_ref(seed), u64::MAX, &mut case.rng);
            case.note(format!("{}: {note}", path.display()));
            write_file(path, &bytes).map_err(|e| e.to_string())?;
            let r = convert_once(case.index.is_multiple_of(2), path);
            write_file(path, &seed.bytes).map_err(|e| e.to_string())?;
            r
        },
    );
}
