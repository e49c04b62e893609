//! Label files: `label_2` (field 2 = moving flag) and `label_2_tracking` (field 2 = track id),
//! KITTI object lines with single-space separated fields, paired by line index.

use std::path::Path;

use super::{DatasetError, DatasetWarning, ObjectLabel, WarningKind};

/// One parsed label line, before pairing: field 2 is kept as the raw integer.
#[derive(Debug, Clone, PartialEq)]
pub struct LabelLine {
    /// 1-based line number in its file.
    pub line: usize,
    pub class: String,
    /// Field 2: moving flag (`label_2`) or track id (`label_2_tracking`).
    pub field2: i64,
    pub occluded: i32,
    pub alpha: f64,
    pub bbox: [f64; 4],
    pub hwl: [f64; 3],
    pub location: [f64; 3],
    pub rot_y: f64,
    pub score: Option<f64>,
}

fn num(path: &Path, line: usize, idx: usize, s: &str) -> Result<f64, DatasetError> {
    let v: f64 = s.parse().map_err(|_| {
        DatasetError::parse(
            path,
            line,
            format!("field {}: '{s}' is not a number", idx + 1),
        )
    })?;
    if !v.is_finite() {
        return Err(DatasetError::parse(
            path,
            line,
            format!("field {}: '{s}' is not finite", idx + 1),
        ));
    }
    Ok(v)
}

fn int(path: &Path, line: usize, idx: usize, s: &str) -> Result<i64, DatasetError> {
    if let Ok(v) = s.parse::<i64>() {
        return Ok(v);
    }
    // KITTI writes truncation as a float; accept "1.00" but not "0.5".
    let v = num(path, line, idx, s)?;
    if v.fract() == 0.0 && v.abs() < 9.0e15 {
        Ok(v as i64)
    } else {
        Err(DatasetError::parse(
            path,
            line,
            format!("field {}: '{s}' is not an integer", idx + 1),
        ))
    }
}

/// Parse one label line (1-based `line` for messages). Accepts 15 fields (no score), 16 (the VoD
/// ground truth) or 17 (a trailing extra value, ignored); anything else is an error.
pub fn parse_label_line(path: &Path, line: usize, text: &str) -> Result<LabelLine, DatasetError> {
    let f: Vec<&str> = text.split_whitespace().collect();
    if !(15..=17).contains(&f.len()) {
        return Err(DatasetError::parse(
            path,
            line,
            format!("{} fields, expected 16 (class, field 2, occluded, alpha, bbox×4, h w l, x y z, rot_y, score; 15 or 17 also accepted)", f.len()),
        ));
    }
    let n = |i: usize| num(path, line, i, f[i]);
    let occluded = int(path, line, 2, f[2])?;
    use super::limits::{MAX_ABS_COORD_M, MAX_BOX_SIDE_M, VOD_CLASSES};
    if !VOD_CLASSES.contains(&f[0]) {
        return Err(DatasetError::parse(
            path,
            line,
            format!(
                "unknown class '{}' (VoD classes: {})",
                f[0].escape_debug(),
                VOD_CLASSES.join(", ")
            ),
        ));
    }
    let l = LabelLine {
        line,
        class: f[0].to_string(),
        field2: int(path, line, 1, f[1])?,
        occluded: i32::try_from(occluded).map_err(|_| {
            DatasetError::parse(
                path,
                line,
                format!("field 3: occluded {occluded} out of range"),
            )
        })?,
        alpha: n(3)?,
        bbox: [n(4)?, n(5)?, n(6)?, n(7)?],
        hwl: [n(8)?, n(9)?, n(10)?],
        location: [n(11)?, n(12)?, n(13)?],
        rot_y: n(14)?,
        score: if f.len() >= 16 { Some(n(15)?) } else { None },
    };
    // KITTI's DontCare regions carry -1 sizes by convention; every real box has sides > 0.
    if l.class != "DontCare" {
        for (k, (v, side)) in l.hwl.iter().zip(["h", "w", "l"]).enumerate() {
            if !(*v > 0.0 && *v <= MAX_BOX_SIDE_M) {
                return Err(DatasetError::parse(
                    path,
                    line,
                    format!(
                        "field {}: box size {side} = {v} (must be > 0 and <= {MAX_BOX_SIDE_M} m)",
                        9 + k
                    ),
                ));
            }
        }
    }
    if let Some((k, v)) = l
        .location
        .iter()
        .enumerate()
        .find(|(_, v)| v.abs() > MAX_ABS_COORD_M)
    {
        return Err(DatasetError::parse(
            path,
            line,
            format!(
                "field {}: location {v} (|x|, |y|, |z| <= {MAX_ABS_COORD_M} m)",
                12 + k
            ),
        ));
    }
    Ok(l)
}

/// Parse a whole label file. Blank lines are skipped (object order is the order of the
/// non-blank lines, which is what pairing by line index uses).
pub fn parse_label_file(path: &Path, text: &str) -> Result<Vec<LabelLine>, DatasetError> {
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| parse_label_line(path, i + 1, l))
        .collect()
}

/// Read and parse a label file.
pub fn read_label_file(path: &Path) -> Result<Vec<LabelLine>, DatasetError> {
    let text = std::fs::read_to_string(path).map_err(|e| DatasetError::io(path, e))?;
    parse_label_file(path, &text)
}

/// A track id (field 2 of `label_2_tracking`, >= 0) names one object per frame.
fn check_unique_track_ids(path: &Path, lines: &[LabelLine]) -> Result<(), DatasetError> {
    let mut first = std::collections::BTreeMap::new();
    for l in lines.iter().filter(|l| l.field2 >= 0) {
        if let Some(prev) = first.insert(l.field2, l.line) {
            return Err(DatasetError::parse(
                path,
                l.line,
                format!(
                    "track id {} already used on line {prev} of this frame",
                    l.field2
                ),
            ));
        }
    }
    Ok(())
}

fn to_object(l: &LabelLine, moving: Option<bool>, track_id: Option<i64>) -> ObjectLabel {
    ObjectLabel {
        class: l.class.clone(),
        moving,
        track_id,
        occluded: l.occluded,
        alpha: l.alpha,
        bbox: l.bbox,
        hwl: l.hwl,
        location: l.location,
        rot_y: l.rot_y,
        score: l.score,
    }
}

/// Pair `label_2` lines (moving flag) with `label_2_tracking` lines (track id) by index.
///
/// Either side may be absent. Different line counts are an error. When `label_2` holds values
/// other than 0/1 in field 2 (a `label_2` overwritten with the tracking release, as the VoD
/// docs suggest) and there is no tracking file, the values are taken as track ids and a
/// [`WarningKind::LabelsAreTrackIds`] warning is returned. The geometry is taken from
/// `label_2` when both exist (the two files have identical boxes).
pub fn pair_labels(
    moving: Option<(&Path, &[LabelLine])>,
    tracking: Option<(&Path, &[LabelLine])>,
    frame: Option<u32>,
    warnings: &mut Vec<DatasetWarning>,
) -> Result<Option<Vec<ObjectLabel>>, DatasetError> {
    match (moving, tracking) {
        (None, None) => Ok(None),
        (None, Some((tp, t))) => {
            check_unique_track_ids(tp, t)?;
            Ok(Some(
                t.iter()
                    .map(|l| to_object(l, None, Some(l.field2)))
                    .collect(),
            ))
        }
        (Some((mp, m)), None) => {
            if let Some(bad) = m.iter().find(|l| l.field2 != 0 && l.field2 != 1) {
                warnings.push(DatasetWarning::new(
                    WarningKind::LabelsAreTrackIds,
                    mp,
                    frame,
                    format!(
                        "line {}: field 2 is {} (not a 0/1 moving flag): reading field 2 as track ids, moving flag unknown",
                        bad.line, bad.field2
                    ),
                ));
                Ok(Some(
                    m.iter()
                        .map(|l| to_object(l, None, Some(l.field2)))
                        .collect(),
                ))
            } else {
                Ok(Some(
                    m.iter()
                        .map(|l| to_object(l, Some(l.field2 == 1), None))
                        .collect(),
                ))
            }
        }
        (Some((mp, m)), Some((tp, t))) => {
            if m.len() != t.len() {
                return Err(DatasetError::LabelCountMismatch {
                    moving: mp.to_path_buf(),
                    moving_lines: m.len(),
                    tracking: tp.to_path_buf(),
                    tracking_lines: t.len(),
                });
            }
            check_unique_track_ids(tp, t)?;
            let mut out = Vec::with_capacity(m.len());
            for (a, b) in m.iter().zip(t) {
                // With the tracking file beside it, label_2's field 2 is the moving flag.
                if a.field2 != 0 && a.field2 != 1 {
                    return Err(DatasetError::parse(
                        mp,
                        a.line,
                        format!("field 2: moving flag {} (must be 0 or 1)", a.field2),
                    ));
                }

                if a.class != b.class {
                    return Err(DatasetError::parse(
                        tp,
                        b.line,
                        format!(
                            "class '{}' but line {} of {} is '{}'; the files are paired by line index",
                            b.class,
                            a.line,
                            mp.display(),
                            a.class
                        ),
                    ));
                }
                out.push(to_object(a, Some(a.field2 == 1), Some(b.field2)));
            }
            Ok(Some(out))
        }
    }
}

impl ObjectLabel {
    /// The label as a VoD/KITTI line with the given field 2 (moving flag or track id), single
    /// spaces, no newline. Numbers are written in their shortest exact form (so a line read
    /// back gives identical values); the score is written only when present.
    pub fn to_line(&self, field2: i64) -> String {
        let mut s = format!(
            "{} {} {} {} {} {} {} {} {} {} {} {} {} {} {}",
            self.class,
            field2,
            self.occluded,
            self.alpha,
            self.bbox[0],
            self.bbox[1],
            self.bbox[2],
            self.bbox[3],
            self.hwl[0],
            self.hwl[1],
            self.hwl[2],
            self.location[0],
            self.location[1],
            self.location[2],
            self.rot_y
        );
        if let Some(score) = self.score {
            s.push_str(&format!(" {score}"));
        }
        s
    }

    /// The `label_2` line (field 2 = moving flag, 0 when unknown).
    pub fn to_label_2_line(&self) -> String {
        self.to_line(i64::from(self.moving == Some(true)))
    }

    /// The `label_2_tracking` line (field 2 = track id, −1 when unknown).
    pub fn to_tracking_line(&self) -> String {
        self.to_line(self.track_id.unwrap_or(-1))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // Lines in the real VoD format (from the format doc's synthetic example).
    const L2: &str = "Car 0 0 -1.695151 1024.9094 749.8022 1323.8103 1044.4847 1.6 1.8 4.2 1.5 2.777677 12.0 -1.5707963 1\n\
Pedestrian 1 1 0.218669 557.3240 723.0065 695.9474 1030.5854 1.75 0.6 0.7 -2.0 2.360129 9.0 0.0 1\n\
Cyclist 1 0 2.944197 1160.9930 757.6847 1364.4875 947.7732 1.8 0.7 1.9 3.0 3.162990 15.0 -3.1415926 1\n";
    const L2T: &str = "Car 17 0 -1.695151 1024.9094 749.8022 1323.8103 1044.4847 1.6 1.8 4.2 1.5 2.777677 12.0 -1.5707963 1\n\
Pedestrian 1757 1 0.218669 557.3240 723.0065 695.9474 1030.5854 1.75 0.6 0.7 -2.0 2.360129 9.0 0.0 1\n\
Cyclist 3 0 2.944197 1160.9930 757.6847 1364.4875 947.7732 1.8 0.7 1.9 3.0 3.162990 15.0 -3.1415926 1\n";

    #[test]
    fn parses_real_lines_and_pairs_by_index() {
        let (pm, pt) = (
            Path::new("label_2/00000.txt"),
            Path::new("label_2_tracking/00000.txt"),
        );
        let m = parse_label_file(pm, L2).unwrap();
        let t = parse_label_file(pt, L2T).unwrap();
        let mut w = Vec::new();
        let objs = pair_labels(Some((pm, &m)), Some((pt, &t)), Some(0), &mut w)
            .unwrap()
            .unwrap();
        assert!(w.is_empty());
        assert_eq!(objs.len(), 3);
        assert_eq!(objs[0].class, "Car");
        assert_eq!(objs[0].moving, Some(false));
        assert_eq!(objs[0].track_id, Some(17));
        assert_eq!(objs[1].moving, Some(true));
        assert_eq!(objs[1].track_id, Some(1757));
        assert_eq!(objs[1].occluded, 1);
        assert_eq!(objs[0].hwl, [1.6, 1.8, 4.2]);
        assert_eq!(objs[0].location, [1.5, 2.777677, 12.0]);
        assert_eq!(objs[2].rot_y, "-3.1415926".parse::<f64>().unwrap());
        assert_eq!(objs[2].score, Some(1.0));
        assert_eq!(objs[2].bbox, [1160.9930, 757.6847, 1364.4875, 947.7732]);
    }

    #[test]
    fn field_counts() {
        let p = Path::new("l/00001.txt");
        let line16 = L2.lines().next().unwrap();
        let f: Vec<&str> = line16.split(' ').collect();
        let line15 = f[..15].join(" ");
        assert_eq!(parse_label_line(p, 1, &line15).unwrap().score, None);
        let line17 = format!("{line16} 0.5");
        assert_eq!(parse_label_line(p, 1, &line17).unwrap().score, Some(1.0));
        let line14 = f[..14].join(" ");
        let msg = parse_label_line(p, 4, &line14).unwrap_err().to_string();
        assert!(
            msg.contains("l/00001.txt:4") && msg.contains("14 fields"),
            "{msg}"
        );
        let line18 = format!("{line16} 0.5 7");
        assert!(parse_label_line(p, 2, &line18).is_err());
        let bad = line16.replace("1024.9094", "abc");
        let msg = parse_label_line(p, 3, &bad).unwrap_err().to_string();
        assert!(
            msg.contains("l/00001.txt:3") && msg.contains("abc"),
            "{msg}"
        );
        let nan = line16.replace("1024.9094", "nan");
        assert!(parse_label_line(p, 3, &nan).is_err());
    }

    #[test]
    fn mismatched_counts_and_classes() {
        let (pm, pt) = (Path::new("a/00002.txt"), Path::new("b/00002.txt"));
        let m = parse_label_file(pm, L2).unwrap();
        let t = parse_label_file(pt, L2T).unwrap();
        let mut w = Vec::new();
        let err = pair_labels(Some((pm, &m)), Some((pt, &t[..2])), None, &mut w).unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("a/00002.txt") && msg.contains("b/00002.txt"),
            "{msg}"
        );
        let mut t2 = t.clone();
        t2.swap(0, 1);
        assert!(pair_labels(Some((pm, &m)), Some((pt, &t2)), None, &mut w).is_err());
    }

    #[test]
    fn one_sided_and_overwritten_label_2() {
        let pm = Path::new("a/00003.txt");
        let t = parse_label_file(pm, L2T).unwrap();
        let mut w = Vec::new();
        let objs = pair_labels(None, Some((pm, &t)), None, &mut w)
            .unwrap()
            .unwrap();
        assert_eq!(objs[1].track_id, Some(1757));
        assert_eq!(objs[1].moving, None);
        // label_2 overwritten with tracking ids: taken as ids, with a warning.
        let objs = pair_labels(Some((pm, &t)), None, Some(3), &mut w)
            .unwrap()
            .unwrap();
        assert_eq!(objs[1].track_id, Some(1757));
        assert_eq!(w.len(), 1);
        assert_eq!(w[0].kind, WarningKind::LabelsAreTrackIds);
        assert!(pair_labels(None, None, None, &mut w).unwrap().is_none());
        assert_eq!(parse_label_file(pm, "").unwrap().len(), 0);
    }

    #[test]
    fn line_round_trip() {
        let p = Path::new("x");
        let m = parse_label_file(p, L2).unwrap();
        let t = parse_label_file(p, L2T).unwrap();
        let mut w = Vec::new();
        let objs = pair_labels(Some((p, &m)), Some((p, &t)), None, &mut w)
            .unwrap()
            .unwrap();
        for o in &objs {
            let back_m = parse_label_line(p, 1, &o.to_label_2_line()).unwrap();
            let back_t = parse_label_line(p, 1, &o.to_tracking_line()).unwrap();
            let again = pair_labels(Some((p, &[back_m])), Some((p, &[back_t])), None, &mut w)
                .unwrap()
                .unwrap();
            assert_eq!(&again[0], o);
            assert!(!o.to_label_2_line().contains("  "));
        }
    }

    proptest::proptest! {
        #[test]
        fn any_label_round_trips(
            class in proptest::sample::select(super::super::limits::VOD_CLASSES),
            moving: bool, tid in 0i64..1_000_000, occ in 0i32..3,
            f in proptest::array::uniform12(-2000.0f64..2000.0),
            hwl in proptest::array::uniform3(0.01f64..100.0),
        ) {
            let o = ObjectLabel {
                class: class.to_string(), moving: Some(moving), track_id: Some(tid), occluded: occ, alpha: f[0],
                bbox: [f[1], f[2], f[3], f[4]], hwl, location: [f[8], f[9], f[10]],
                rot_y: f[11], score: Some(1.0),
            };
            let p = Path::new("x");
            let m = parse_label_line(p, 1, &o.to_label_2_line()).unwrap();
            let t = parse_label_line(p, 1, &o.to_tracking_line()).unwrap();
            let back = pair_labels(Some((p, &[m])), Some((p, &[t])), None, &mut Vec::new()).unwrap().unwrap();
            proptest::prop_assert_eq!(&back[0], &o);
        }
    }
}
