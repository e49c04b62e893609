//! Pose files (`pose/NNNNN.json`): JSON Lines, three objects with one key each, in the order
//! `odomToCamera`, `mapToCamera`, `UTMToCamera`; each a row-major 4×4 camera → world matrix.

use std::path::Path;

use nalgebra::Matrix4;

use super::{DatasetError, Pose};

/// Why a pose file gave no pose (the reader turns this into a warning, see the module policy).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PoseProblem {
    /// The file is empty (VoD `01312.json`).
    Empty,
    /// Fewer than three usable lines (VoD `00544.json`) or a missing key.
    Short(String),
    /// A line is not valid JSON or not a 16-number matrix.
    Malformed(String),
}

impl std::fmt::Display for PoseProblem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PoseProblem::Empty => write!(f, "empty pose file"),
            PoseProblem::Short(s) => write!(f, "incomplete pose file: {s}"),
            PoseProblem::Malformed(s) => write!(f, "malformed pose file: {s}"),
        }
    }
}

const KEYS: [&str; 3] = ["odomToCamera", "mapToCamera", "UTMToCamera"];

fn matrix(v: &serde_json::Value, key: &str, line: usize) -> Result<Matrix4<f64>, PoseProblem> {
    let arr = v
        .as_array()
        .ok_or_else(|| PoseProblem::Malformed(format!("line {line}: {key} is not a list")))?;
    if arr.len() != 16 {
        return Err(PoseProblem::Malformed(format!(
            "line {line}: {key} has {} numbers, expected 16",
            arr.len()
        )));
    }
    let mut m = Matrix4::zeros();
    for (i, x) in arr.iter().enumerate() {
        let f = x.as_f64().filter(|f| f.is_finite()).ok_or_else(|| {
            PoseProblem::Malformed(format!("line {line}: {key}[{i}] is not a finite number"))
        })?;
        m[(i / 4, i % 4)] = f;
    }
    Ok(m)
}

/// Parse the text of a pose file. Keys are found by name (the devkit also needs them in
/// order, which every real file has); an empty or short file is a [`PoseProblem`], not a panic.
pub fn parse_pose(text: &str) -> Result<Pose, PoseProblem> {
    if text.trim().is_empty() {
        return Err(PoseProblem::Empty);
    }
    let mut found: [Option<Matrix4<f64>>; 3] = [None; 3];
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let v: serde_json::Value = serde_json::from_str(line)
            .map_err(|e| PoseProblem::Malformed(format!("line {}: {e}", i + 1)))?;
        let obj = v
            .as_object()
            .ok_or_else(|| PoseProblem::Malformed(format!("line {}: not a JSON object", i + 1)))?;
        for (k, key) in KEYS.iter().enumerate() {
            if let Some(m) = obj.get(*key) {
                found[k] = Some(matrix(m, key, i + 1)?);
            }
        }
    }
    for (m, key) in found.iter().zip(KEYS) {
        if let Some(m) = m {
            // A pose that is not a rotation plus a translation would bend every point it maps
            // (the ego motion, the world frame): the frame is then taken as without a pose.
            super::calib::check_rigid(m).map_err(|why| {
                PoseProblem::Malformed(format!("{key}: not a rigid transform: {why}"))
            })?;
        }
    }
    match found {
        [Some(odom_camera), Some(map_camera), Some(utm_camera)] => Ok(Pose {
            odom_camera,
            map_camera,
            utm_camera,
        }),
        _ => {
            let missing: Vec<&str> = KEYS
                .iter()
                .zip(&found)
                .filter(|(_, m)| m.is_none())
                .map(|(k, _)| *k)
                .collect();
            Err(PoseProblem::Short(format!("no {}", missing.join(", "))))
        }
    }
}

/// Read a pose file: `Ok(Err(problem))` for an empty, short or malformed file, `Err` only when
/// the file cannot be read at all.
pub fn read_pose(path: &Path) -> Result<Result<Pose, PoseProblem>, DatasetError> {
    let text = std::fs::read_to_string(path).map_err(|e| DatasetError::io(path, e))?;
    Ok(parse_pose(&text))
}

fn write_matrix(out: &mut String, key: &str, m: &Matrix4<f64>) {
    out.push_str("{\"");
    out.push_str(key);
    out.push_str("\": [");
    for i in 0..16 {
        if i > 0 {
            out.push_str(", ");
        }
        let v = m[(i / 4, i % 4)];
        // `{:?}` keeps a ".0" on whole numbers, like the real files; never NaN here.
        out.push_str(&format!("{:?}", if v == 0.0 { 0.0 } else { v }));
    }
    out.push_str("]}\n");
}

impl Pose {
    /// The pose as the three JSON lines of a VoD pose file (exact: parses back to `self`).
    pub fn to_jsonl(&self) -> String {
        let mut s = String::with_capacity(1200);
        write_matrix(&mut s, KEYS[0], &self.odom_camera);
        write_matrix(&mut s, KEYS[1], &self.map_camera);
        write_matrix(&mut s, KEYS[2], &self.utm_camera);
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // The format doc's example pose (a level camera 1.3 m high, 1 m along odom x).
    const POSE: &str = r#"{"odomToCamera": [0.0, 0.0, 1.0, 1.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.3, 0.0, 0.0, 0.0, 1.0]}
{"mapToCamera": [0.0, 0.0, 1.0, 1.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.3, 0.0, 0.0, 0.0, 1.0]}
{"UTMToCamera": [0.0, 0.0, 1.0, 1.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.3, 0.0, 0.0, 0.0, 1.0]}
"#;

    #[test]
    fn parses_real_format() {
        let p = parse_pose(POSE).unwrap();
        assert_eq!(p.odom_camera[(0, 3)], 1.0);
        assert_eq!(p.odom_camera[(2, 3)], 1.3);
        // camera z (forward) maps to odom +x
        assert_eq!(p.odom_camera[(0, 2)], 1.0);
        assert_eq!(p.utm_camera[(3, 3)], 1.0);
        assert_eq!(parse_pose(&p.to_jsonl()).unwrap(), p);
        assert_eq!(p.to_jsonl(), POSE);
    }

    #[test]
    fn broken_files_are_problems() {
        assert_eq!(parse_pose(""), Err(PoseProblem::Empty));
        assert_eq!(parse_pose("\n  \n"), Err(PoseProblem::Empty));
        let first = POSE.lines().next().unwrap();
        assert!(
            matches!(parse_pose(first), Err(PoseProblem::Short(s)) if s.contains("mapToCamera"))
        );
        let cut = &POSE[..POSE.len() - 30];
        assert!(matches!(parse_pose(cut), Err(PoseProblem::Malformed(_))));
        let short = POSE.replace("1.3, 0.0, 0.0, 0.0, 1.0]}\n{\"map", "1.3]}\n{\"map");
        assert!(
            matches!(parse_pose(&short), Err(PoseProblem::Malformed(s)) if s.contains("12 numbers"))
        );
    }
}
