//! RaTrack-format result files: the one definition of the format, written by
//! `ratrack-replay --results` and read by `ratrack-eval --pred DIR`.
//!
//! `DIR/<clip>/<frame:05>.txt`, one line per tracked object:
//!
//! ```text
//! NA 1 -1 -1 <conf> <track_id> x1 y1 z1 x2 y2 z2 ...
//! ```
//!
//! **Writing** is byte for byte what the original `main.py` writes: type `NA`, truncation `1`
//! (read back as the moving flag), occlusion `-1`, alpha `-1`, the confidence and every point's
//! radar-frame xyz as Python `repr` of a float32 value widened to a Python float (e.g. `0.0`,
//! `0.8991849422454834`, `-1.173828125`), the integer track id; fields separated by one space,
//! each line ending in `\n`; a frame without objects gives an empty file. (Checked against the
//! files the authors uploaded under `result/4dmot_runthis/`.) Every file is written atomically.
//!
//! **Reading** ([`parse_file`], [`read_dir`]) has one strictness policy, the same for every
//! caller: fields are split at any whitespace and blank lines are skipped (other tools write
//! such files too); a line needs the four leading fields (not interpreted: the original's
//! constants), a confidence, a track id and whole x y z triples; numbers must be finite; an id
//! may be written `7` or `7.0`. Anything else is an error naming the file and line.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::dataset::RadarPoint;

use super::management::TrackReport;

/// Python's `repr(float(x))` for an f64: the shortest string that round-trips, in fixed
/// notation for decimal exponents -4..=15 (always with a fractional part, `1.0`) and in
/// scientific notation otherwise (`1e-05`, `1.5e+16`); `nan`, `inf`, `-inf`.
pub fn py_float_repr(x: f64) -> String {
    if x.is_nan() {
        return "nan".into();
    }
    if x.is_infinite() {
        return if x > 0.0 { "inf".into() } else { "-inf".into() };
    }
    if x == 0.0 {
        return if x.is_sign_negative() {
            "-0.0".into()
        } else {
            "0.0".into()
        };
    }
    // Rust's `{:e}` gives the shortest round-trip digits: "d.ddde±x".
    let sci = format!("{x:e}");
    let (mant, exp) = match sci.split_once('e') {
        Some((m, e)) => (m, e.parse::<i32>().unwrap_or(0)),
        None => (sci.as_str(), 0),
    };
    let (neg, mant) = match mant.strip_prefix('-') {
        Some(m) => (true, m),
        None => (false, mant),
    };
    let digits: String = mant.chars().filter(|c| c.is_ascii_digit()).collect();
    let mut out = String::new();
    if neg {
        out.push('-');
    }
    if (-4..16).contains(&exp) {
        // Fixed notation: the decimal point sits after digit `exp + 1`.
        let point = exp + 1;
        if point <= 0 {
            out.push_str("0.");
            for _ in 0..(-point) {
                out.push('0');
            }
            out.push_str(&digits);
        } else {
            let p = point as usize;
            if digits.len() <= p {
                out.push_str(&digits);
                for _ in digits.len()..p {
                    out.push('0');
                }
                out.push_str(".0");
            } else {
                out.push_str(&digits[..p]);
                out.push('.');
                out.push_str(&digits[p..]);
            }
        }
    } else {
        out.push_str(&digits[..1]);
        if digits.len() > 1 {
            out.push('.');
            out.push_str(&digits[1..]);
        }
        let _ = write!(out, "e{}{:02}", if exp < 0 { '-' } else { '+' }, exp.abs());
    }
    out
}

/// Python's repr of a float32 value (as `float(tensor_value)` prints it).
pub fn py_f32_repr(x: f32) -> String {
    py_float_repr(x as f64)
}

/// One line of a result file (with its trailing `\n`).
pub fn result_line(
    track_id: i64,
    confidence: f32,
    xyz: impl IntoIterator<Item = [f32; 3]>,
) -> String {
    let mut s = String::with_capacity(256);
    s.push_str("NA 1 -1 -1 ");
    s.push_str(&py_f32_repr(confidence));
    let _ = write!(s, " {track_id}");
    for p in xyz {
        for v in p {
            s.push(' ');
            s.push_str(&py_f32_repr(v));
        }
    }
    s.push('\n');
    s
}

/// The whole file content of one frame.
pub fn frame_results(points: &[RadarPoint], tracks: &[TrackReport]) -> String {
    let mut s = String::new();
    for t in tracks {
        let xyz = t
            .points
            .iter()
            .filter_map(|&i| points.get(i))
            .map(|p| p.xyz());
        s.push_str(&result_line(t.id as i64, t.confidence as f32, xyz));
    }
    s
}

/// `DIR/<clip>/<frame:05>.txt`.
pub fn result_path(dir: &Path, clip: &str, frame: u32) -> PathBuf {
    dir.join(clip).join(format!("{frame:05}.txt"))
}

/// Writes one clip's result files as a whole: frames go to a hidden staging directory
/// `DIR/.<clip>.partial.XXXX`, and [`ResultDirWriter::commit`] renames it to `DIR/<clip>`,
/// replacing an earlier results directory of that clip (never merging with its stale frames).
/// Dropped without a commit (an error, Ctrl-C via [`crate::util::cleanup`]), it leaves
/// nothing.
///
/// The files are not fsynced one by one: a replay writes one small file per frame (8,682 for
/// VoD) and a per-file fsync made `--results` the slowest output by far; the final rename
/// keeps the directory whole.
pub struct ResultDirWriter {
    dir: PathBuf,
    clip: String,
    /// `None` once committed.
    stage: Option<tempfile::TempDir>,
    /// `dir` did not exist before: an uncommitted writer removes it again (if empty).
    created_dir: bool,
    _registered: crate::util::cleanup::Registered,
}

impl Drop for ResultDirWriter {
    fn drop(&mut self) {
        if let Some(stage) = self.stage.take() {
            drop(stage);
            if self.created_dir {
                let _ = std::fs::remove_dir(&self.dir);
            }
        }
    }
}

impl ResultDirWriter {
    /// Start `dir/<clip>`. The clip name must be a safe file name
    /// ([`crate::util::check_path_component`]); an existing `dir/<clip>` must look like a
    /// results directory (only `NNNNN.txt` files), since the commit replaces it.
    pub fn create(dir: &Path, clip: &str) -> std::io::Result<Self> {
        use std::io::{Error, ErrorKind};
        crate::util::check_path_component(clip)
            .map_err(|e| Error::new(ErrorKind::InvalidInput, format!("clip name: {e}")))?;
        let dest = dir.join(clip);
        if dest.exists() {
            check_replaceable(&dest)?;
        }
        let created_dir = !dir.exists();
        std::fs::create_dir_all(dir)?;
        let stage = tempfile::Builder::new()
            .prefix(&format!(".{clip}.partial."))
            .tempdir_in(dir)?;
        let _registered = crate::util::cleanup::register(stage.path());
        Ok(Self {
            dir: dir.to_path_buf(),
            clip: clip.to_string(),
            stage: Some(stage),
            created_dir,
            _registered,
        })
    }

    /// The staging directory (there until the writer is committed or dropped).
    fn stage(&self) -> std::io::Result<&Path> {
        self.stage
            .as_ref()
            .map(|s| s.path())
            .ok_or_else(|| std::io::Error::other("results directory already committed"))
    }

    /// Where frame `frame` will be once committed.
    pub fn final_path(&self, frame: u32) -> PathBuf {
        result_path(&self.dir, &self.clip, frame)
    }

    /// Write one frame's file into the staging directory.
    pub fn write_frame(
        &self,
        frame: u32,
        points: &[RadarPoint],
        tracks: &[TrackReport],
    ) -> std::io::Result<()> {
        let path = self.stage()?.join(format!("{frame:05}.txt"));
        std::fs::write(&path, frame_results(points, tracks))
    }

    /// Move the staging directory into place as `dir/<clip>`, replacing an earlier one.
    pub fn commit(mut self) -> std::io::Result<PathBuf> {
        let dest = self.dir.join(&self.clip);
        let stage_path = self.stage()?.to_path_buf();
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(&stage_path, std::fs::Permissions::from_mode(0o755))?;
        }
        let old = if dest.exists() {
            check_replaceable(&dest)?;
            let old = tempfile::Builder::new()
                .prefix(&format!(".{}.old.", self.clip))
                .tempdir_in(&self.dir)?
                .keep();
            // `old` is an empty directory now: rename replaces it with the earlier results.
            std::fs::rename(&dest, &old)?;
            Some(old)
        } else {
            None
        };
        // From here the staging directory is ours to move (not removed on drop).
        let stage = self.stage.take().map(|s| s.keep()).unwrap_or(stage_path);
        if let Err(e) = std::fs::rename(&stage, &dest) {
            if let Some(old) = &old {
                let _ = std::fs::rename(old, &dest);
            }
            let _ = std::fs::remove_dir_all(&stage);
            return Err(e);
        }
        if let Some(old) = old {
            std::fs::remove_dir_all(old)?;
        }
        Ok(dest)
    }
}

/// An existing `DIR/<clip>` is replaced only if it holds nothing but result files.
fn check_replaceable(dest: &Path) -> std::io::Result<()> {
    use std::io::{Error, ErrorKind};
    let foreign = std::fs::read_dir(dest)?.filter_map(|e| e.ok()).find(|e| {
        let n = e.file_name();
        let n = n.to_string_lossy();
        let is_result = n.len() == 9
            && n.ends_with(".txt")
            && n[..5].bytes().all(|b| b.is_ascii_digit())
            && e.file_type().is_ok_and(|t| t.is_file());
        !is_result
    });
    match foreign {
        Some(e) => Err(Error::new(
            ErrorKind::AlreadyExists,
            format!(
                "{} exists and holds {}, which is not a result file; not replacing it",
                dest.display(),
                e.file_name().to_string_lossy()
            ),
        )),
        None => Ok(()),
    }
}

/// One object line of a result file.
#[derive(Debug, Clone, PartialEq)]
pub struct ResultObject {
    pub track_id: i64,
    pub confidence: f64,
    pub points: Vec<[f64; 3]>,
    /// 1-based line number in its file (for error messages).
    pub line: usize,
}

/// Result files of one directory: clip → frame → objects.
pub type ResultDir = BTreeMap<String, BTreeMap<u32, Vec<ResultObject>>>;

/// A result file or directory that does not read.
#[derive(Debug, thiserror::Error)]
pub enum ResultsError {
    #[error("{path}:{line}: {msg}")]
    Parse {
        path: String,
        line: usize,
        msg: String,
    },
    #[error("{path}: {msg}")]
    Input { path: String, msg: String },
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
}

/// Parse the text of one result file; `name` is used in error messages.
pub fn parse_file(text: &str, name: &str) -> Result<Vec<ResultObject>, ResultsError> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let lineno = i + 1;
        let err = |msg: String| ResultsError::Parse {
            path: name.to_string(),
            line: lineno,
            msg,
        };
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.is_empty() {
            continue;
        }
        if f.len() < 6 || !(f.len() - 6).is_multiple_of(3) {
            return Err(err(format!(
                "expected 'NA 1 -1 -1 <conf> <id>' followed by x y z triples, got {} fields",
                f.len()
            )));
        }
        let conf: f64 = f[4]
            .parse()
            .map_err(|_| err(format!("confidence '{}' is not a number", f[4])))?;
        if !(0.0..=1.0).contains(&conf) {
            return Err(err(format!(
                "confidence '{}' is not a finite number in [0, 1]",
                f[4]
            )));
        }
        let track_id =
            parse_id(f[5]).ok_or_else(|| err(format!("track id '{}' is not an integer", f[5])))?;
        let mut points = Vec::with_capacity((f.len() - 6) / 3);
        for c in f[6..].chunks(3) {
            let mut p = [0.0f64; 3];
            for (k, s) in c.iter().enumerate() {
                p[k] = s
                    .parse()
                    .map_err(|_| err(format!("coordinate '{s}' is not a number")))?;
                if !p[k].is_finite() {
                    return Err(err(format!("coordinate '{s}' is not finite")));
                }
            }
            points.push(p);
        }
        out.push(ResultObject {
            track_id,
            confidence: conf,
            points,
            line: lineno,
        });
    }
    Ok(out)
}

/// Integer ids, also written as `7.0` by some tools.
fn parse_id(s: &str) -> Option<i64> {
    if let Ok(v) = s.parse::<i64>() {
        return Some(v);
    }
    let v: f64 = s.parse().ok()?;
    (v.fract() == 0.0 && v.abs() < 9.0e15).then_some(v as i64)
}

/// Read a result directory: every sub-directory is a clip, every `<number>.txt` a frame.
/// Other files are ignored; a `.txt` file whose stem is not a number is an error.
pub fn read_dir(root: &Path) -> Result<ResultDir, ResultsError> {
    let io = |p: &Path, e| ResultsError::Io {
        path: p.display().to_string(),
        source: e,
    };
    let mut out = ResultDir::new();
    let mut clips: Vec<_> = std::fs::read_dir(root)
        .map_err(|e| io(root, e))?
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| io(root, e))?;
    clips.sort_by_key(|e| e.file_name());
    for c in clips {
        let cpath = c.path();
        if !cpath.is_dir() {
            continue;
        }
        let clip = c.file_name().to_string_lossy().into_owned();
        let frames = out.entry(clip).or_default();
        let mut files: Vec<_> = std::fs::read_dir(&cpath)
            .map_err(|e| io(&cpath, e))?
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| io(&cpath, e))?;
        files.sort_by_key(|e| e.file_name());
        for f in files {
            let fpath = f.path();
            if fpath.extension().and_then(|e| e.to_str()) != Some("txt") {
                continue;
            }
            let stem = fpath.file_stem().and_then(|s| s.to_str()).unwrap_or("");
            let frame: u32 = stem.parse().map_err(|_| ResultsError::Input {
                path: fpath.display().to_string(),
                msg: "result file name is not a frame number (expected <frame:05>.txt)".into(),
            })?;
            let text = std::fs::read_to_string(&fpath).map_err(|e| io(&fpath, e))?;
            let objs = parse_file(&text, &fpath.display().to_string())?;
            if frames.insert(frame, objs).is_some() {
                return Err(ResultsError::Input {
                    path: fpath.display().to_string(),
                    msg: format!(
                        "a second result file for frame {frame} (e.g. 00042.txt and 42.txt)"
                    ),
                });
            }
        }
    }
    out.retain(|_, frames| !frames.is_empty());
    if out.is_empty() {
        return Err(ResultsError::Input {
            path: root.display().to_string(),
            msg: "no result file (<clip>/<frame:05>.txt) in this directory: nothing to evaluate"
                .into(),
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn python_float_repr() {
        // Values from the authors' uploaded result files and Python's documented behaviour.
        assert_eq!(py_f32_repr(0.0), "0.0");
        assert_eq!(
            py_f32_repr(0.8991849422454834f64 as f32),
            "0.8991849422454834"
        );
        assert_eq!(py_float_repr(-1.173828125), "-1.173828125");
        assert_eq!(
            py_f32_repr(6.055317401885986f64 as f32),
            "6.055317401885986"
        );
        assert_eq!(
            py_f32_repr(-0.009482345543801785f64 as f32),
            "-0.009482345543801785"
        );
        assert_eq!(py_float_repr(1.0), "1.0");
        assert_eq!(py_float_repr(100.0), "100.0");
        assert_eq!(py_float_repr(1e-5), "1e-05");
        assert_eq!(py_float_repr(1.5e-5), "1.5e-05");
        assert_eq!(py_float_repr(0.0001), "0.0001");
        assert_eq!(py_float_repr(1e16), "1e+16");
        assert_eq!(py_float_repr(1234567890123456.0), "1234567890123456.0");
        assert_eq!(py_float_repr(-2.5e20), "-2.5e+20");
        assert_eq!(py_float_repr(0.1), "0.1");
        assert_eq!(py_f32_repr(0.1), "0.10000000149011612");
    }

    #[test]
    fn line_format_and_round_trip() {
        let l = result_line(
            1026,
            0.0,
            [[
                6.055317401885986f64 as f32,
                0.4097197651863098f64 as f32,
                0.2771589457988739f64 as f32,
            ]],
        );
        assert_eq!(
            l,
            "NA 1 -1 -1 0.0 1026 6.055317401885986 0.4097197651863098 0.2771589457988739\n"
        );
        let parsed = parse_file(&l, "f").unwrap();
        assert_eq!(parsed[0].track_id, 1026);
        assert_eq!(parsed[0].points[0][0] as f32, 6.055317401885986f64 as f32);
        assert!(parse_file("NA 1 -1 -1 0.5 3 1 2\n", "f")
            .unwrap_err()
            .to_string()
            .starts_with("f:1:"));
        assert_eq!(frame_results(&[], &[]), "");
    }

    // Lines as the original `main_utils.py` writes them: float32 values promoted to Python
    // floats (long reprs), integer ids, a newborn track with confidence 0.0.
    const SAMPLE: &str = "NA 1 -1 -1 0.8734512329101562 3 12.436567306518555 -3.1180691719055176 -0.6549193859100342 12.7012939453125 -3.2493088245391846 -0.5410218834877014\n\
NA 1 -1 -1 0.0 11 30.110000610351562 4.019999980926514 1.0\n";

    #[test]
    fn parses_original_format() {
        let objs = parse_file(SAMPLE, "00012.txt").unwrap();
        assert_eq!(objs.len(), 2);
        assert_eq!(objs[0].track_id, 3);
        assert_eq!(objs[0].confidence, 0.8734512329101562);
        assert_eq!(objs[0].points.len(), 2);
        assert_eq!(
            objs[1].points,
            vec![[30.110000610351562, 4.019999980926514, 1.0]]
        );
        assert!(parse_file("", "e.txt").unwrap().is_empty());
        assert_eq!(
            parse_file("NA 1 -1 -1 0.5 7.0 1 2 3\n\n", "f").unwrap()[0].track_id,
            7
        );
    }

    #[test]
    fn bad_lines_name_file_and_line() {
        let e = parse_file("NA 1 -1 -1 0.5 3 1.0 2.0\n", "x/00001.txt")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("x/00001.txt:1:"), "{e}");
        let e = parse_file("NA 1 -1 -1 0.5 3 1 2 3\nNA 1 -1 -1 nan 4 1 2 3\n", "f")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("f:2:"), "{e}");
        assert!(parse_file("NA 1 -1 -1 0.5 abc 1 2 3\n", "f").is_err());
        assert!(parse_file("NA 1 -1 -1 0.5 3 1 inf 3\n", "f").is_err());
    }
}
