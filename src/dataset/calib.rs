//! KITTI-style calibration files (`calib/NNNNN.txt`), parsed by key.
//!
//! In `radar*/training/calib` the `Tr_velo_to_cam` line is radar → camera; in
//! `lidar/training/calib` it is LiDAR → camera. Keys with no values (the empty
//! `Tr_imu_to_velo:`) and unknown keys are tolerated.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Matrix4, Vector3};

use super::{Calib, DatasetError};

/// The key/value lines of one calib file.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibFile {
    pub path: PathBuf,
    /// Key → (1-based line, values). Empty value lists are kept.
    pub entries: BTreeMap<String, (usize, Vec<f64>)>,
}

impl CalibFile {
    pub fn parse(path: &Path, text: &str) -> Result<Self, DatasetError> {
        let mut entries = BTreeMap::new();
        for (i, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() {
                continue;
            }
            let Some((key, rest)) = line.split_once(':') else {
                return Err(DatasetError::parse(
                    path,
                    i + 1,
                    format!("expected 'KEY: values', got '{line}'"),
                ));
            };
            let mut vals = Vec::new();
            for tok in rest.split_whitespace() {
                let v: f64 = tok.parse().map_err(|_| {
                    DatasetError::parse(path, i + 1, format!("{key}: '{tok}' is not a number"))
                })?;
                if !v.is_finite() {
                    return Err(DatasetError::parse(
                        path,
                        i + 1,
                        format!("{key}: '{tok}' is not finite"),
                    ));
                }
                vals.push(v);
            }
            if let Some((first, _)) = entries.insert(key.trim().to_string(), (i + 1, vals)) {
                return Err(DatasetError::parse(
                    path,
                    i + 1,
                    format!("key '{}' already given on line {first}", key.trim()),
                ));
            }
        }
        Ok(Self {
            path: path.to_path_buf(),
            entries,
        })
    }

    pub fn read(path: &Path) -> Result<Self, DatasetError> {
        let text = std::fs::read_to_string(path).map_err(|e| DatasetError::io(path, e))?;
        Self::parse(path, &text)
    }

    /// The values of `key`, which must have exactly `n` of them.
    pub fn values(&self, key: &str, n: usize) -> Result<&[f64], DatasetError> {
        match self.entries.get(key) {
            None => Err(DatasetError::parse(
                &self.path,
                0,
                format!("no '{key}:' line"),
            )),
            Some((line, v)) if v.len() != n => Err(DatasetError::parse(
                &self.path,
                *line,
                format!("{key}: {} values, expected {n}", v.len()),
            )),
            Some((_, v)) => Ok(v),
        }
    }

    /// `P2` as a 3×4 row-major matrix.
    pub fn p2(&self) -> Result<[[f64; 4]; 3], DatasetError> {
        let v = self.values("P2", 12)?;
        let mut m = [[0.0; 4]; 3];
        for (r, row) in m.iter_mut().enumerate() {
            row.copy_from_slice(&v[4 * r..4 * r + 4]);
        }
        Ok(m)
    }

    /// `Tr_velo_to_cam` (sensor → camera) as a 4×4 matrix with a `[0 0 0 1]` bottom row.
    pub fn tr_velo_to_cam(&self) -> Result<Matrix4<f64>, DatasetError> {
        let v = self.values("Tr_velo_to_cam", 12)?;
        let mut m = Matrix4::identity();
        for r in 0..3 {
            for c in 0..4 {
                m[(r, c)] = v[4 * r + c];
            }
        }
        let far = m.fixed_view::<3, 1>(0, 3).abs().max() > super::limits::MAX_ABS_COORD_M;
        let problem = check_rigid(&m)
            .err()
            .or_else(|| far.then(|| "the translation is beyond the coordinate range".into()));
        if let Some(why) = problem {
            let line = self.entries.get("Tr_velo_to_cam").map_or(0, |e| e.0);
            return Err(DatasetError::parse(
                &self.path,
                line,
                format!("Tr_velo_to_cam is not a rigid transform: {why}"),
            ));
        }
        Ok(m)
    }
}

/// How far a calibration or pose rotation may be from orthonormal: VoD writes its matrices
/// to 8 digits (errors ~1e-8); a singular, scaled or sheared matrix is off by far more.
pub const RIGID_TOLERANCE: f64 = 1e-3;

/// `Ok` when `m`'s rotation block is orthonormal (max |RᵀR − I| within [`RIGID_TOLERANCE`])
/// with determinant +1, its entries finite and its bottom row `[0 0 0 1]`.
pub fn check_rigid(m: &Matrix4<f64>) -> Result<(), String> {
    if m.iter().any(|v| !v.is_finite()) {
        return Err("a value is not finite".into());
    }
    let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    let err = (r.transpose() * r - Matrix3::identity()).abs().max();
    if err > RIGID_TOLERANCE {
        return Err(format!(
            "the rotation is not orthonormal (max |R^T R - I| = {err:.3e} > {RIGID_TOLERANCE})"
        ));
    }
    let det = r.determinant();
    if det <= 0.0 {
        return Err(format!(
            "the rotation has determinant {det:.3} (a reflection)"
        ));
    }
    let bottom = [m[(3, 0)], m[(3, 1)], m[(3, 2)], m[(3, 3)]];
    if bottom != [0.0, 0.0, 0.0, 1.0] {
        return Err(format!("bottom row {bottom:?}, not [0, 0, 0, 1]"));
    }
    Ok(())
}

/// Inverse of a rigid transform `[R|t]` (uses Rᵀ, so it never fails).
pub fn rigid_inverse(m: &Matrix4<f64>) -> Matrix4<f64> {
    let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    let t: Vector3<f64> = m.fixed_view::<3, 1>(0, 3).into_owned();
    let rt = r.transpose();
    let ti = -(rt * t);
    let mut out = Matrix4::identity();
    out.fixed_view_mut::<3, 3>(0, 0).copy_from(&rt);
    out.fixed_view_mut::<3, 1>(0, 3).copy_from(&ti);
    out
}

/// Inverse of a transform: the exact matrix inverse (as the devkit's `np.linalg.inv`), or the
/// rigid inverse when the matrix is singular (never fails).
pub fn inverse(m: &Matrix4<f64>) -> Matrix4<f64> {
    m.try_inverse().unwrap_or_else(|| rigid_inverse(m))
}

impl Calib {
    /// Build from the radar calib file and, if present, the LiDAR calib file of the same frame.
    pub fn from_files(radar: &CalibFile, lidar: Option<&CalibFile>) -> Result<Self, DatasetError> {
        Ok(Calib {
            p2: radar.p2()?,
            t_camera_radar: radar.tr_velo_to_cam()?,
            t_camera_lidar: lidar.map(|l| l.tr_velo_to_cam()).transpose()?,
        })
    }

    /// camera → radar (the inverse of `t_camera_radar`).
    pub fn t_radar_camera(&self) -> Matrix4<f64> {
        inverse(&self.t_camera_radar)
    }

    /// LiDAR → radar, when the LiDAR calib is known.
    pub fn t_radar_lidar(&self) -> Option<Matrix4<f64>> {
        self.t_camera_lidar.map(|l| self.t_radar_camera() * l)
    }

    /// Project a camera-frame point through P2; `None` behind the camera.
    pub fn project(&self, p_camera: &Vector3<f64>) -> Option<[f64; 2]> {
        let p = &self.p2;
        let u = p[0][0] * p_camera.x + p[0][1] * p_camera.y + p[0][2] * p_camera.z + p[0][3];
        let v = p[1][0] * p_camera.x + p[1][1] * p_camera.y + p[1][2] * p_camera.z + p[1][3];
        let w = p[2][0] * p_camera.x + p[2][1] * p_camera.y + p[2][2] * p_camera.z + p[2][3];
        (w > 1e-9).then(|| [u / w, v / w])
    }
}

/// VoD's camera image (width, height) in pixels: the annotated area is what projects into it.
pub const VOD_IMAGE_SIZE: [f64; 2] = [1936.0, 1216.0];

/// The calibration of the public VoD example set (radar and LiDAR files).
pub fn vod_example_calib() -> Result<Calib, DatasetError> {
    let parse = |text: &str| CalibFile::parse(Path::new("vod-example-calib"), text);
    Calib::from_files(
        &parse(VOD_RADAR_CALIB)?,
        Some(&parse(&vod_lidar_calib_text())?),
    )
}

/// The radar calib file of the public VoD example set (real values). The LiDAR file is the same
/// but for its `Tr_velo_to_cam` line ([`VOD_LIDAR_TR_LINE`]).
pub const VOD_RADAR_CALIB: &str = "P0: 1495.468642 0.0 961.272442 0.0 0.0 1495.468642 624.89592 0.0 0.0 0.0 1.0 0.0
P1: 1495.468642 0.0 961.272442 0.0 0.0 1495.468642 624.89592 0.0 0.0 0.0 1.0 0.0
P2: 1495.468642 0.0 961.272442 0.0 0.0 1495.468642 624.89592 0.0 0.0 0.0 1.0 0.0
P3: 1495.468642 0.0 961.272442 0.0 0.0 1495.468642 624.89592 0.0 0.0 0.0 1.0 0.0
R0_rect: 1.0 0.0 0.0 0.0 1.0 0.0 0.0 0.0 1.0
Tr_velo_to_cam: -0.013857 -0.9997468 0.01772762 0.05283124 0.10934269 -0.01913807 -0.99381983 0.98100483 0.99390751 -0.01183297 0.1095802 1.44445002
Tr_imu_to_velo: 
";

/// The LiDAR → camera line of the real VoD LiDAR calib file.
pub const VOD_LIDAR_TR_LINE: &str = "Tr_velo_to_cam: -0.0079802 -0.9998541 0.0151049 0.151 0.118497 -0.0159445 -0.9928264 -0.461 0.9929224 -0.0061331 0.1186069 -0.915";

/// The real VoD LiDAR calib file text.
pub fn vod_lidar_calib_text() -> String {
    VOD_RADAR_CALIB
        .lines()
        .map(|l| {
            if l.starts_with("Tr_velo_to_cam:") {
                VOD_LIDAR_TR_LINE
            } else {
                l
            }
        })
        .fold(String::new(), |mut s, l| {
            s.push_str(l);
            s.push('\n');
            s
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_real_calib_by_key() {
        let f =
            CalibFile::parse(Path::new("radar/training/calib/00000.txt"), VOD_RADAR_CALIB).unwrap();
        assert_eq!(f.entries["Tr_imu_to_velo"].1.len(), 0);
        let l = CalibFile::parse(
            Path::new("lidar/training/calib/00000.txt"),
            &vod_lidar_calib_text(),
        )
        .unwrap();
        let c = Calib::from_files(&f, Some(&l)).unwrap();
        assert_eq!(c.p2[0][0], 1495.468642);
        assert_eq!(c.p2[1][2], 624.89592);
        assert_eq!(c.t_camera_radar[(0, 3)], 0.05283124);
        assert_eq!(c.t_camera_radar[(3, 3)], 1.0);
        assert_eq!(c.t_camera_lidar.unwrap()[(2, 3)], -0.915);
        // radar → camera → radar is the identity.
        let id = c.t_radar_camera() * c.t_camera_radar;
        assert!((id - Matrix4::identity()).abs().max() < 1e-5);
        // t_lidar_radar translation is (+2.514, +0.061, −1.153) m (format doc, verified).
        let t_lidar_radar = inverse(&c.t_radar_lidar().unwrap());
        let t = t_lidar_radar.fixed_view::<3, 1>(0, 3);
        assert!(
            (t[0] - 2.514).abs() < 0.01
                && (t[1] - 0.061).abs() < 0.01
                && (t[2] + 1.153).abs() < 0.01,
            "{t}"
        );
    }

    #[test]
    fn order_and_stray_keys_do_not_matter() {
        let mut lines: Vec<&str> = VOD_RADAR_CALIB.lines().collect();
        lines.reverse();
        let text = format!("Foo: 1 2\n\n{}", lines.join("\n"));
        let f = CalibFile::parse(Path::new("c.txt"), &text).unwrap();
        assert_eq!(f.p2().unwrap()[0][2], 961.272442);
    }

    #[test]
    fn errors_name_file_and_line() {
        let bad = VOD_RADAR_CALIB.replace(
            "961.272442 0.0 0.0 1495.468642 624.89592 0.0 0.0 0.0 1.0 0.0\nP3",
            "961.272442 0.0\nP3",
        );
        let f = CalibFile::parse(Path::new("k/00009.txt"), &bad).unwrap();
        let msg = f.p2().unwrap_err().to_string();
        assert!(msg.contains("k/00009.txt:3") && msg.contains("P2"), "{msg}");
        let msg = CalibFile::parse(Path::new("k/00009.txt"), "P2: 1 x")
            .unwrap_err()
            .to_string();
        assert!(msg.contains("k/00009.txt:1"), "{msg}");
        let f = CalibFile::parse(Path::new("k/1.txt"), "P2: 1 2 3 4 5 6 7 8 9 10 11 12").unwrap();
        assert!(f
            .tr_velo_to_cam()
            .unwrap_err()
            .to_string()
            .contains("Tr_velo_to_cam"));
    }
}
