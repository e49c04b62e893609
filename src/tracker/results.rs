//! RaTrack-format result files, byte for byte as the original `main.py` writes them.
//!
//! `DIR/<clip>/<frame:05>.txt`, one line per tracked object:
//!
//! ```text
//! NA 1 -1 -1 <conf> <track_id> x1 y1 z1 x2 y2 z2 ...
//! ```
//!
//! type `NA`, truncation `1` (read back as the moving flag), occlusion `-1`, alpha `-1`, the
//! confidence and every point's radar-frame xyz as Python `repr` of a float32 value widened to
//! a Python float (e.g. `0.0`, `0.8991849422454834`, `-1.173828125`), the integer track id;
//! fields separated by one space, each line ending in `\n`; a frame without objects gives an
//! empty file. (Checked against the files the authors uploaded under
//! `result/4dmot_runthis/`.) Every file is written atomically.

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

/// Write one frame's result file atomically (temporary file in the same directory, then
/// rename: a reader never sees a partial file).
///
/// Unlike [`crate::util::write_atomic`] this does not fsync each file: a replay writes one
/// small file per frame (8,682 for VoD) and a per-file fsync made `--results` the slowest
/// output by far. The rename keeps every file whole; durability against a power cut is left to
/// the OS, as for any batch of small outputs.
pub fn write_frame_results(
    dir: &Path,
    clip: &str,
    frame: u32,
    points: &[RadarPoint],
    tracks: &[TrackReport],
) -> std::io::Result<PathBuf> {
    let path = result_path(dir, clip, frame);
    let parent = dir.join(clip);
    std::fs::create_dir_all(&parent)?;
    let mut tmp = tempfile::Builder::new().prefix(".result.").suffix(".tmp").tempfile_in(&parent)?;
    std::io::Write::write_all(&mut tmp, frame_results(points, tracks).as_bytes())?;
    crate::util::make_readable(tmp.path())?;
    tmp.persist(&path).map_err(|e| e.error)?;
    Ok(path)
}

/// One parsed result line.
#[derive(Debug, Clone, PartialEq)]
pub struct ResultObject {
    pub track_id: i64,
    pub confidence: f64,
    pub points: Vec<[f64; 3]>,
}

/// Parse a result file (for tests and tools); errors name the line.
pub fn parse_results(text: &str) -> Result<Vec<ResultObject>, String> {
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let f: Vec<&str> = line.split(' ').collect();
        let bad = |why: &str| format!("line {}: {why}: {line:?}", n + 1);
        if f.len() < 6 || f[0] != "NA" || f[1] != "1" || f[2] != "-1" || f[3] != "-1" {
            return Err(bad("not `NA 1 -1 -1 conf id xyz...`"));
        }
        if !(f.len() - 6).is_multiple_of(3) {
            return Err(bad("point coordinates are not a multiple of 3"));
        }
        let confidence: f64 = f[4].parse().map_err(|_| bad("bad confidence"))?;
        let track_id: i64 = f[5].parse().map_err(|_| bad("bad track id"))?;
        let mut points = Vec::new();
        for c in f[6..].chunks(3) {
            let mut p = [0.0; 3];
            for k in 0..3 {
                p[k] = c[k].parse().map_err(|_| bad("bad coordinate"))?;
            }
            points.push(p);
        }
        out.push(ResultObject {
            track_id,
            confidence,
            points,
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
        let parsed = parse_results(&l).unwrap();
        assert_eq!(parsed[0].track_id, 1026);
        assert_eq!(parsed[0].points[0][0] as f32, 6.055317401885986f64 as f32);
        assert!(parse_results("NA 1 -1 -1 0.5 3 1 2\n")
            .unwrap_err()
            .contains("line 1"));
        assert_eq!(frame_results(&[], &[]), "");
    }
}
