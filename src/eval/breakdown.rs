//! Breakdowns of one run at its operating point: by GT class, by range, by radial speed and
//! by the number of points per object.
//!
//! Nothing is re-matched: the per-object outcome of the operating-point pass
//! ([`super::outcomes`]) is attributed to groups, so the rows of a breakdown add up to the
//! headline counts. The attribution rules:
//!
//! * TP, FN, IDS, FRAG (and MOTP) belong to the **GT object** (its class, its bin); a
//!   trajectory's MT/PT/ML to its class (the most frequent class of its objects);
//! * an FP belongs to the **prediction**: in a bin breakdown to the prediction's own bin; it
//!   has no class, so FP (and MOTA) appear in the all-classes row only;
//! * precision in a bin is the share of the bin's predictions (by their own attribute) that
//!   were matched: matched / (matched + FP);
//! * an object's range is the distance of its points' centroid from the radar (3-D), its
//!   radial speed the absolute mean of its points' ego-motion-compensated radial velocities,
//!   its size its number of distinct points.
//!
//! Bins are `[e0, e1), [e1, e2), …, [e_last, ∞)`. A value that is undefined (MOTA of a bin
//! without GT, precision of a bin without predictions) is `None`, never 0.

use serde::Serialize;

use super::region::PointClouds;
use super::{point_set, Coverage, EvalError, GroundTruth, Predictions, RunOutcome};

/// Default range bin edges (m).
pub const DEFAULT_RANGE_BINS: [f64; 5] = [0.0, 10.0, 20.0, 30.0, 50.0];
/// Default radial-speed bin edges (m/s).
pub const DEFAULT_SPEED_BINS: [f64; 5] = [0.0, 1.0, 3.0, 5.0, 10.0];
/// Default points-per-object bin edges.
pub const DEFAULT_POINTS_BINS: [f64; 4] = [0.0, 10.0, 20.0, 50.0];

/// Parse `--range-bins` style edges: `A,B,C,…`, strictly increasing, finite, not negative.
pub fn parse_edges(flag: &str, spec: &str) -> Result<Vec<f64>, EvalError> {
    let bad = |m: &str| EvalError::Config(format!("{flag} '{spec}': {m}"));
    let v: Vec<f64> = spec
        .split(',')
        .map(|s| s.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| bad("expected comma-separated numbers, e.g. 0,10,20,30,50"))?;
    if v.is_empty() || v.iter().any(|x| !x.is_finite() || *x < 0.0) {
        return Err(bad("edges are finite and not negative"));
    }
    if v.windows(2).any(|w| w[0] >= w[1]) {
        return Err(bad("edges must increase"));
    }
    Ok(v)
}

/// The bin edges of the three bin breakdowns.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BinSpec {
    pub range_m: Vec<f64>,
    pub speed_mps: Vec<f64>,
    pub points: Vec<f64>,
}

impl Default for BinSpec {
    fn default() -> Self {
        BinSpec {
            range_m: DEFAULT_RANGE_BINS.to_vec(),
            speed_mps: DEFAULT_SPEED_BINS.to_vec(),
            points: DEFAULT_POINTS_BINS.to_vec(),
        }
    }
}

/// One bin of a bin breakdown.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct BinRow {
    pub bin: String,
    pub lo: f64,
    /// `None`: open-ended.
    pub hi: Option<f64>,
    /// GT objects in the bin (N).
    #[serde(rename = "GT")]
    pub n_gt: u64,
    #[serde(rename = "TP")]
    pub tp: u64,
    #[serde(rename = "FN")]
    pub fn_: u64,
    /// Predictions of the bin counted as false positives.
    #[serde(rename = "FP")]
    pub fp: u64,
    /// Predictions of the bin that were matched.
    pub matched_predictions: u64,
    #[serde(rename = "IDS")]
    pub ids: u64,
    #[serde(rename = "MOTA")]
    pub mota: Option<f64>,
    pub recall: Option<f64>,
    pub precision: Option<f64>,
}

impl BinRow {
    fn finish(&mut self) {
        let n = self.n_gt as f64;
        self.mota = (self.n_gt > 0).then(|| 1.0 - (self.fn_ + self.fp + self.ids) as f64 / n);
        self.recall = (self.n_gt > 0).then(|| self.tp as f64 / n);
        let np = self.matched_predictions + self.fp;
        self.precision = (np > 0).then(|| self.matched_predictions as f64 / np as f64);
    }
}

/// One class of the per-class breakdown (recall side), or the all-classes row.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct ClassRow {
    pub class: String,
    pub trajectories: u64,
    #[serde(rename = "GT")]
    pub n_gt: u64,
    #[serde(rename = "TP")]
    pub tp: u64,
    #[serde(rename = "FN")]
    pub fn_: u64,
    pub recall: Option<f64>,
    #[serde(rename = "MT")]
    pub mt: Option<f64>,
    #[serde(rename = "PT")]
    pub pt: Option<f64>,
    #[serde(rename = "ML")]
    pub ml: Option<f64>,
    #[serde(rename = "IDS")]
    pub ids: u64,
    #[serde(rename = "FRAG")]
    pub frag: u64,
    #[serde(rename = "MOTP")]
    pub motp: Option<f64>,
    /// All-classes row only (an unmatched prediction has no class).
    #[serde(rename = "FP")]
    pub fp: Option<u64>,
    #[serde(rename = "MOTA")]
    pub mota: Option<f64>,
    #[serde(skip)]
    sum_iou: f64,
    #[serde(skip)]
    coverage: [u64; 3],
}

impl ClassRow {
    fn finish(&mut self) {
        let n = self.n_gt as f64;
        self.recall = (self.n_gt > 0).then(|| self.tp as f64 / n);
        let t = self.trajectories as f64;
        let share = |k: u64| (self.trajectories > 0).then(|| k as f64 / t);
        (self.mt, self.pt, self.ml) = (
            share(self.coverage[0]),
            share(self.coverage[1]),
            share(self.coverage[2]),
        );
        self.motp = (self.tp > 0).then(|| self.sum_iou / self.tp as f64);
        if let Some(fp) = self.fp {
            self.mota = (self.n_gt > 0).then(|| 1.0 - (self.fn_ + fp + self.ids) as f64 / n);
        }
    }
}

/// The class groups of VoD's label names, in report order: `Cyclist` (its rider merged by the
/// GT builder) and a lone `rider` are cyclists; the other moving classes (`motor`,
/// `moped_scooter`, `bicycle`, `truck`, `ride_other`, …) are `other`; a GT without classes
/// (JSON-lines without `class`) is `unlabelled`.
pub const CLASS_GROUPS: [&str; 5] = ["car", "pedestrian", "cyclist", "other", "unlabelled"];

/// The group of a label class.
pub fn class_group(class: Option<&str>) -> &'static str {
    match class {
        None => "unlabelled",
        Some(c) if c.eq_ignore_ascii_case("car") => "car",
        Some(c) if c.eq_ignore_ascii_case("pedestrian") => "pedestrian",
        Some(c) if c.eq_ignore_ascii_case("cyclist") || c.eq_ignore_ascii_case("rider") => {
            "cyclist"
        }
        Some(_) => "other",
    }
}

/// Every breakdown of one run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Breakdowns {
    /// The operating point's confidence threshold (`None`: all tracks kept).
    pub threshold: Option<f64>,
    /// Class groups present in the GT, then `all`.
    pub by_class: Vec<ClassRow>,
    /// `None` when the inputs have no point coordinates (JSON-lines GT).
    pub by_range: Option<Vec<BinRow>>,
    pub by_speed: Option<Vec<BinRow>>,
    pub by_points: Vec<BinRow>,
}

/// What an object's points say about it.
struct ObjectAttrs {
    range: f64,
    speed: f64,
}

fn attrs(points: &[u32], seq: &str, frame: u32, clouds: &PointClouds) -> Option<ObjectAttrs> {
    let f = clouds.get(&(seq.to_string(), frame))?;
    let (mut c, mut v, mut n) = ([0.0f64; 3], 0.0f64, 0usize);
    for &i in points {
        let p = f.xyz.get(i as usize)?;
        for k in 0..3 {
            c[k] += f64::from(p[k]);
        }
        v += f64::from(*f.v_r_compensated.get(i as usize)?);
        n += 1;
    }
    (n > 0).then(|| {
        let m = n as f64;
        ObjectAttrs {
            range: ((c[0] / m).powi(2) + (c[1] / m).powi(2) + (c[2] / m).powi(2)).sqrt(),
            speed: (v / m).abs(),
        }
    })
}

fn bin_rows(edges: &[f64], unit: &str) -> Vec<BinRow> {
    let fmt = |x: f64| format!("{x}");
    (0..edges.len())
        .map(|i| {
            let hi = edges.get(i + 1).copied();
            BinRow {
                bin: match hi {
                    Some(h) => format!("{}–{} {unit}", fmt(edges[i]), fmt(h)),
                    None => format!("≥ {} {unit}", fmt(edges[i])),
                },
                lo: edges[i],
                hi,
                ..BinRow::default()
            }
        })
        .collect()
}

/// The bin of `x`: the last edge ≤ x (`None` below the first edge).
fn bin_of(edges: &[f64], x: f64) -> Option<usize> {
    edges.iter().rposition(|&e| e <= x)
}

/// Compute every breakdown of one run from its outcome and the (ROI-filtered) inputs it was
/// evaluated on. `clouds` gives the range and speed breakdowns (`None`: left out).
pub fn breakdowns(
    outcome: &RunOutcome,
    gt: &GroundTruth,
    pred: &Predictions,
    clouds: Option<&PointClouds>,
    bins: &BinSpec,
) -> Breakdowns {
    let mut classes: Vec<ClassRow> = CLASS_GROUPS
        .iter()
        .map(|c| ClassRow {
            class: c.to_string(),
            ..ClassRow::default()
        })
        .collect();
    let mut all = ClassRow {
        class: "all".into(),
        fp: Some(0),
        ..ClassRow::default()
    };
    let mut range = bin_rows(&bins.range_m, "m");
    let mut speed = bin_rows(&bins.speed_mps, "m/s");
    let mut size = bin_rows(&bins.points, "points");
    let mut have_attrs = clouds.is_some();
    for s in &outcome.sequences {
        let gframes = gt.sequences.get(&s.name);
        let pframes = pred.sequences.get(&s.name);
        let mut traj_votes: Vec<[u64; 5]> = vec![[0; 5]; s.trajectories.len()];
        for g in &s.gt {
            let Some(obj) = gframes
                .and_then(|f| f.get(&g.frame))
                .and_then(|v| v.get(g.index as usize))
            else {
                continue;
            };
            let group = class_group(obj.class.as_deref());
            let ci = CLASS_GROUPS.iter().position(|&c| c == group).unwrap_or(4);
            traj_votes[g.trajectory as usize][ci] += 1;
            let pts = point_set(&obj.points);
            let a = clouds.and_then(|c| attrs(&pts, &s.name, g.frame, c));
            have_attrs &= a.is_some();
            for row in [&mut classes[ci], &mut all] {
                row.n_gt += 1;
                match g.iou {
                    Some(iou) => {
                        row.tp += 1;
                        row.sum_iou += iou;
                    }
                    None => row.fn_ += 1,
                }
                row.ids += u64::from(g.id_switch);
                row.frag += u64::from(g.fragmentation);
            }
            let add = |rows: &mut [BinRow], edges: &[f64], x: f64| {
                if let Some(b) = bin_of(edges, x) {
                    let r = &mut rows[b];
                    r.n_gt += 1;
                    if g.iou.is_some() {
                        r.tp += 1;
                    } else {
                        r.fn_ += 1;
                    }
                    r.ids += u64::from(g.id_switch);
                }
            };
            add(&mut size, &bins.points, pts.len() as f64);
            if let Some(a) = a {
                add(&mut range, &bins.range_m, a.range);
                add(&mut speed, &bins.speed_mps, a.speed);
            }
        }
        for (t, votes) in s.trajectories.iter().zip(&traj_votes) {
            // The most frequent class; ties go to the first group in report order.
            let ci = (0..5).max_by_key(|&i| (votes[i], 5 - i)).unwrap_or(4);
            let k = match t.coverage {
                Coverage::MostlyTracked => 0,
                Coverage::PartiallyTracked => 1,
                Coverage::MostlyLost => 2,
            };
            for row in [&mut classes[ci], &mut all] {
                row.trajectories += 1;
                row.coverage[k] += 1;
            }
        }
        for p in &s.pred {
            if p.false_positive {
                all.fp = all.fp.map(|f| f + 1);
            }
            if !(p.matched || p.false_positive) {
                continue;
            }
            let Some(obj) = pframes
                .and_then(|f| f.get(&p.frame))
                .and_then(|v| v.get(p.index as usize))
            else {
                continue;
            };
            let pts = point_set(&obj.points);
            let add = |rows: &mut [BinRow], edges: &[f64], x: f64| {
                if let Some(b) = bin_of(edges, x) {
                    if p.matched {
                        rows[b].matched_predictions += 1;
                    } else {
                        rows[b].fp += 1;
                    }
                }
            };
            add(&mut size, &bins.points, pts.len() as f64);
            match clouds.and_then(|c| attrs(&pts, &s.name, p.frame, c)) {
                Some(a) => {
                    add(&mut range, &bins.range_m, a.range);
                    add(&mut speed, &bins.speed_mps, a.speed);
                }
                None => have_attrs = false,
            }
        }
    }
    let mut by_class: Vec<ClassRow> = classes
        .into_iter()
        .filter(|c| c.trajectories > 0)
        .chain(std::iter::once(all))
        .collect();
    by_class.iter_mut().for_each(ClassRow::finish);
    for rows in [&mut range, &mut speed, &mut size] {
        rows.iter_mut().for_each(BinRow::finish);
    }
    Breakdowns {
        threshold: outcome.threshold,
        by_class,
        by_range: have_attrs.then_some(range),
        by_speed: have_attrs.then_some(speed),
        by_points: size,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::region::FramePoints;
    use crate::eval::{outcomes, EvalConfig, GtObject, OperatingPoint, PredObject};

    fn gt_obj(id: i64, points: Vec<u32>, class: &str) -> GtObject {
        GtObject {
            id,
            points,
            class: Some(class.into()),
        }
    }
    fn pred_obj(track_id: i64, points: Vec<u32>) -> PredObject {
        PredObject {
            track_id,
            confidence: 1.0,
            points,
        }
    }

    /// One frame: a car at 5 m (matched), a pedestrian at 15 m (missed), a false positive at
    /// exactly 10 m (a bin boundary: it belongs to the 10–20 m bin).
    fn case() -> (GroundTruth, Predictions, PointClouds) {
        let mut xyz = Vec::new();
        for _ in 0..5 {
            xyz.push([5.0, 0.0, 0.0]);
        }
        for _ in 0..5 {
            xyz.push([15.0, 0.0, 0.0]);
        }
        for _ in 0..5 {
            xyz.push([10.0, 0.0, 0.0]);
        }
        let v: Vec<f32> = (0..15).map(|i| if i < 5 { -2.0 } else { 0.5 }).collect();
        let mut clouds = PointClouds::new();
        clouds.insert(
            ("s".into(), 0),
            FramePoints {
                xyz,
                v_r_compensated: v,
                calib: None,
            },
        );
        let mut gt = GroundTruth::new();
        gt.push("s", 0, gt_obj(1, (0..5).collect(), "Car"));
        gt.push("s", 0, gt_obj(2, (5..10).collect(), "Pedestrian"));
        let mut pred = Predictions::new();
        pred.push("s", 0, pred_obj(10, (0..5).collect()));
        pred.push("s", 0, pred_obj(11, (10..15).collect()));
        (gt, pred, clouds)
    }

    #[test]
    fn hand_computed_breakdowns() {
        let (gt, pred, clouds) = case();
        let cfg = EvalConfig::standard();
        let o = outcomes(&gt, &pred, &cfg, OperatingPoint::Fixed(None)).unwrap();
        let b = breakdowns(&o, &gt, &pred, Some(&clouds), &BinSpec::default());
        // Per class: the car is found, the pedestrian is not; the FP is in the all row only.
        let names: Vec<&str> = b.by_class.iter().map(|c| c.class.as_str()).collect();
        assert_eq!(names, ["car", "pedestrian", "all"]);
        let (car, ped, all) = (&b.by_class[0], &b.by_class[1], &b.by_class[2]);
        assert_eq!(
            (car.tp, car.fn_, car.recall, car.mt),
            (1, 0, Some(1.0), Some(1.0))
        );
        assert_eq!(
            (ped.tp, ped.fn_, ped.recall, ped.ml),
            (0, 1, Some(0.0), Some(1.0))
        );
        assert_eq!((car.fp, ped.fp, all.fp), (None, None, Some(1)));
        assert_eq!(ped.motp, None, "no TP: MOTP undefined, not 0");
        assert_eq!(all.mota, Some(1.0 - 2.0 / 2.0));
        // By range: 0–10 m holds the car and its match; the FP at exactly 10 m and the missed
        // pedestrian at 15 m are in 10–20 m; the other bins are empty and undefined.
        let r = b.by_range.as_ref().unwrap();
        assert_eq!(
            (r[0].n_gt, r[0].tp, r[0].fp, r[0].precision),
            (1, 1, 0, Some(1.0))
        );
        assert_eq!(
            (r[1].n_gt, r[1].fn_, r[1].fp, r[1].mota),
            (1, 1, 1, Some(-1.0))
        );
        assert_eq!(r[1].precision, Some(0.0));
        assert_eq!((r[2].mota, r[2].recall, r[2].precision), (None, None, None));
        assert_eq!(r[4].bin, "≥ 50 m");
        // By speed: the car moves at 2 m/s (1–3 bin), the pedestrian at 0.5 (0–1).
        let s = b.by_speed.as_ref().unwrap();
        assert_eq!((s[0].n_gt, s[1].n_gt, s[1].tp), (1, 1, 1));
        // By size: every object has 5 points.
        assert_eq!((b.by_points[0].n_gt, b.by_points[0].fp), (2, 1));
        // Without coordinates there is no range or speed breakdown.
        let b = breakdowns(&o, &gt, &pred, None, &BinSpec::default());
        assert!(b.by_range.is_none() && b.by_speed.is_none());
    }

    #[test]
    fn rows_add_up_to_the_headline_counts() {
        let spec = crate::eval::synth::SynthSpec {
            sequences: 2,
            frames_per_sequence: 60,
            ..crate::eval::synth::SynthSpec::bench()
        };
        let (gt, pred) = crate::eval::synth::generate(&spec);
        let cfg = EvalConfig::standard();
        let o = outcomes(&gt, &pred, &cfg, OperatingPoint::BestMota).unwrap();
        let b = breakdowns(&o, &gt, &pred, None, &BinSpec::default());
        let c = o.counts;
        let classes = &b.by_class[..b.by_class.len() - 1];
        assert_eq!(
            classes.len(),
            2,
            "the synthetic GT has cars and pedestrians"
        );
        assert_eq!(classes.iter().map(|r| r.tp).sum::<u64>(), c.tp);
        assert_eq!(classes.iter().map(|r| r.ids).sum::<u64>(), c.ids);
        assert_eq!(classes.iter().map(|r| r.frag).sum::<u64>(), c.frag);
        assert_eq!(b.by_class.last().unwrap().fp, Some(c.fp));
        assert_eq!(b.by_points.iter().map(|r| r.fp).sum::<u64>(), c.fp);
        assert_eq!(b.by_points.iter().map(|r| r.fn_).sum::<u64>(), c.fn_);
    }

    #[test]
    fn edges_parse() {
        assert_eq!(
            parse_edges("--range-bins", "0, 10,20").unwrap(),
            vec![0.0, 10.0, 20.0]
        );
        for bad in ["", "0,0", "5,1", "a", "-1,2", "0,inf"] {
            assert!(parse_edges("--range-bins", bad).is_err(), "{bad}");
        }
    }
}
