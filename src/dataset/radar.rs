//! Radar point-cloud `.bin` files: raw little-endian f32, 7 values per point, no header.

use std::path::Path;

use super::{DatasetError, RadarPoint};

/// Decode the bytes of a radar `.bin`. `path` is only used in error messages.
///
/// Rejects a length that is not a multiple of 28, more points than
/// [`super::limits::MAX_POINTS_PER_FRAME`], and any NaN, infinite or out-of-range value
/// ([`super::limits::check_point_values`], naming the point index and field). An empty file is
/// a valid scan with no points.
pub fn parse_radar_bin(path: &Path, bytes: &[u8]) -> Result<Vec<RadarPoint>, DatasetError> {
    if !bytes.len().is_multiple_of(RadarPoint::RECORD_BYTES) {
        return Err(DatasetError::BinSize {
            path: path.to_path_buf(),
            len: bytes.len() as u64,
        });
    }
    let n = bytes.len() / RadarPoint::RECORD_BYTES;
    super::limits::check_point_count(n).map_err(|reason| DatasetError::OutOfRange {
        path: path.to_path_buf(),
        index: None,
        reason,
    })?;
    let mut points = Vec::with_capacity(n);
    for (index, rec) in bytes.chunks_exact(RadarPoint::RECORD_BYTES).enumerate() {
        let mut a = [0f32; 7];
        for (k, v) in a.iter_mut().enumerate() {
            let b = [rec[4 * k], rec[4 * k + 1], rec[4 * k + 2], rec[4 * k + 3]];
            *v = f32::from_le_bytes(b);
            if !v.is_finite() {
                return Err(DatasetError::NonFinite {
                    path: path.to_path_buf(),
                    index,
                    field: RadarPoint::FIELD_NAMES[k],
                    value: *v,
                });
            }
        }
        if let Err((field, value, why)) = super::limits::check_point_values(&a) {
            return Err(DatasetError::OutOfRange {
                path: path.to_path_buf(),
                index: Some(index),
                reason: format!("{field} = {value}: {why}"),
            });
        }
        points.push(RadarPoint::from_array(a));
    }
    Ok(points)
}

/// Read and decode a radar `.bin` file.
pub fn read_radar_bin(path: &Path) -> Result<Vec<RadarPoint>, DatasetError> {
    let bytes = std::fs::read(path).map_err(|e| DatasetError::io(path, e))?;
    parse_radar_bin(path, &bytes)
}

/// Encode points as a radar `.bin` (the exact inverse of [`parse_radar_bin`]).
pub fn encode_radar_bin(points: &[RadarPoint]) -> Vec<u8> {
    let mut out = Vec::with_capacity(points.len() * RadarPoint::RECORD_BYTES);
    for p in points {
        for v in p.to_array() {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pt(i: f32) -> RadarPoint {
        RadarPoint::from_array([10.0 + i, -2.5, 0.3, -13.0, -2.1, 0.05, 0.0])
    }

    #[test]
    fn round_trip_and_field_order() {
        let pts = vec![pt(0.0), pt(1.0)];
        let bytes = encode_radar_bin(&pts);
        assert_eq!(bytes.len(), 56);
        // x of the first point is the first 4 bytes, little-endian.
        assert_eq!(
            f32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]),
            10.0
        );
        // v_r_compensated is the 6th value.
        assert_eq!(
            f32::from_le_bytes([bytes[20], bytes[21], bytes[22], bytes[23]]),
            0.05
        );
        assert_eq!(parse_radar_bin(Path::new("a.bin"), &bytes).unwrap(), pts);
        assert!(parse_radar_bin(Path::new("e.bin"), &[]).unwrap().is_empty());
    }

    #[test]
    fn rejects_truncated_file() {
        let bytes = encode_radar_bin(&[pt(0.0), pt(1.0)]);
        let err = parse_radar_bin(Path::new("x/00001.bin"), &bytes[..50]).unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("x/00001.bin") && msg.contains("50 bytes") && msg.contains("28"),
            "{msg}"
        );
    }

    #[test]
    fn rejects_nan_and_inf_naming_point() {
        let mut pts = vec![pt(0.0), pt(1.0), pt(2.0)];
        pts[2].y = f32::NAN;
        let err = parse_radar_bin(Path::new("r/00007.bin"), &encode_radar_bin(&pts)).unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("r/00007.bin") && msg.contains("point 2") && msg.contains('y'),
            "{msg}"
        );
        pts[2].y = 0.0;
        pts[1].v_r = f32::INFINITY;
        let err = parse_radar_bin(Path::new("r/00007.bin"), &encode_radar_bin(&pts)).unwrap_err();
        assert!(
            matches!(
                err,
                DatasetError::NonFinite {
                    index: 1,
                    field: "v_r",
                    ..
                }
            ),
            "{err}"
        );
    }

    proptest::proptest! {
        #[test]
        fn bin_round_trip(v in proptest::collection::vec(proptest::array::uniform7(-100.0f32..100.0), 0..50)) {
            let pts: Vec<RadarPoint> = v.into_iter().map(RadarPoint::from_array).collect();
            let back = parse_radar_bin(Path::new("p.bin"), &encode_radar_bin(&pts)).unwrap();
            proptest::prop_assert_eq!(back, pts);
        }

        #[test]
        fn any_cut_is_rejected_or_exact(n in 1usize..5, cut in 1usize..27) {
            let pts = vec![pt(0.0); n];
            let bytes = encode_radar_bin(&pts);
            let r = parse_radar_bin(Path::new("p.bin"), &bytes[..bytes.len() - cut]);
            let is_size_error = matches!(r, Err(DatasetError::BinSize { .. }));
            proptest::prop_assert!(is_size_error);
        }
    }
}
