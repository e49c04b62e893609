//! The value ranges every reader enforces (README "Bad input"): what a radar point, a label
//! box or a frame may hold before a tool refuses it. VoD's own values lie far inside them
//! (coordinates < 100 m, |v_r| < 50 m/s, RCS in about -40..60 dBsm, < 1,000 points a scan);
//! the bounds only catch corrupt data and units mixed up.

use super::RadarPoint;

/// |x|, |y|, |z| of a radar point or a box centre, in metres.
pub const MAX_ABS_COORD_M: f64 = 1e4;
/// |v_r| and |v_r_compensated|, in m/s.
pub const MAX_ABS_VELOCITY_MPS: f64 = 1e3;
/// The radar cross-section range, in dBsm.
pub const RCS_RANGE_DBSM: (f64, f64) = (-100.0, 100.0);
/// |time| of an accumulated point, in seconds (VoD: 0, -0.1, ...).
pub const MAX_ABS_TIME_S: f64 = 1e3;
/// Points in one frame: a frame with more is refused (VoD has < 1,000; the tracker's DBSCAN
/// and the network are quadratic in places, so a corrupt huge frame would run for minutes).
pub const MAX_POINTS_PER_FRAME: usize = 20_000;
/// A label box side (h, w, l), in metres: > 0 and at most this.
pub const MAX_BOX_SIDE_M: f64 = 100.0;

/// The class strings VoD's label files hold (docs: vod-format.md "Class strings"), plus
/// KITTI's `DontCare`.
pub const VOD_CLASSES: &[&str] = &[
    "Car",
    "Pedestrian",
    "Cyclist",
    "rider",
    "bicycle",
    "bicycle_rack",
    "human_depiction",
    "moped_scooter",
    "motor",
    "ride_other",
    "ride_uncertain",
    "truck",
    "vehicle_other",
    "DontCare",
];

/// Why a point's values are out of range: `(field, value, the range)`.
pub fn check_point_values(a: &[f32; 7]) -> Result<(), (&'static str, f32, String)> {
    for (k, &v) in a.iter().enumerate() {
        let name = RadarPoint::FIELD_NAMES[k];
        if !v.is_finite() {
            return Err((name, v, "not finite".into()));
        }
        let x = v as f64;
        let ok = match k {
            0..=2 => x.abs() <= MAX_ABS_COORD_M,
            3 => (RCS_RANGE_DBSM.0..=RCS_RANGE_DBSM.1).contains(&x),
            4 | 5 => x.abs() <= MAX_ABS_VELOCITY_MPS,
            _ => x.abs() <= MAX_ABS_TIME_S,
        };
        if !ok {
            let range = match k {
                0..=2 => format!("|{name}| <= {MAX_ABS_COORD_M} m"),
                3 => format!("rcs in [{}, {}] dBsm", RCS_RANGE_DBSM.0, RCS_RANGE_DBSM.1),
                4 | 5 => format!("|{name}| <= {MAX_ABS_VELOCITY_MPS} m/s"),
                _ => format!("|time| <= {MAX_ABS_TIME_S} s"),
            };
            return Err((name, v, format!("out of range ({range})")));
        }
    }
    Ok(())
}

/// A frame of `n` points within [`MAX_POINTS_PER_FRAME`]?
pub fn check_point_count(n: usize) -> Result<(), String> {
    if n > MAX_POINTS_PER_FRAME {
        return Err(format!(
            "{n} points in one frame (at most {MAX_POINTS_PER_FRAME}; VoD has < 1,000)"
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn absurd_values_are_named() {
        let ok = [10.0, -2.0, 0.5, 5.0, -3.0, 0.1, 0.0];
        assert!(check_point_values(&ok).is_ok());
        for (k, v, what) in [
            (0, 2e4, "x"),
            (3, 500.0, "rcs"),
            (4, -5e3, "v_r"),
            (2, f32::NAN, "z"),
            (6, f32::INFINITY, "time"),
        ] {
            let mut a = ok;
            a[k] = v;
            let (name, _, _) = check_point_values(&a).unwrap_err();
            assert_eq!(name, what);
        }
        assert!(check_point_count(MAX_POINTS_PER_FRAME).is_ok());
        assert!(check_point_count(MAX_POINTS_PER_FRAME + 1).is_err());
    }
}
