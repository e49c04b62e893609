//! Motion segmentation from Doppler: the robust ego-velocity fit and the classical segmenter.
//!
//! A static point at unit direction û (from the sensor) reads `v_r = −û·v_ego` (v_r > 0 when
//! receding). [`estimate_ego_velocity`] fits the planar ego velocity `(v_x, v_y)` to a frame's
//! `(û, v_r)` pairs with a deterministic RANSAC over two-point hypotheses followed by
//! least-squares refinement on the inliers, so moving objects and ghost points (outliers) do
//! not bias it. The compensated radial velocity of a point is then `v_r + û·v_ego`: zero for
//! static points, the radial component of the object's ground velocity otherwise.
//!
//! [`DopplerSegmenter`] marks a point as moving when that compensated velocity exceeds a
//! threshold. It uses the file's `v_r_compensated` when that agrees with its own estimate
//! (`velocity_source = "auto"`), so a bad compensation in the data (a wrong odometry speed
//! adds `û·Δv` to every point and floods the mask) is replaced by the re-estimated one.

use rand::{Rng, SeedableRng};

use super::config::{SegmentationConfig, VelocitySource};
use super::{FrameInput, MotionSegmenter, Segmentation, TrackerError};
use crate::dataset::RadarPoint;

/// The result of the ego-velocity fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EgoVelocityEstimate {
    /// Ego velocity in the radar frame (m/s); z is 0 (planar fit).
    pub velocity: [f64; 3],
    /// Points within the inlier threshold of the final fit.
    pub inliers: usize,
    /// Points that took part (finite, beyond the minimum range).
    pub candidates: usize,
}

impl EgoVelocityEstimate {
    pub fn inlier_fraction(&self) -> f64 {
        if self.candidates == 0 {
            0.0
        } else {
            self.inliers as f64 / self.candidates as f64
        }
    }
}

/// Unit direction of a point from the sensor, or `None` within `min_range`.
#[inline]
pub fn unit_direction(p: &RadarPoint, min_range: f64) -> Option<[f64; 3]> {
    let (x, y, z) = (p.x as f64, p.y as f64, p.z as f64);
    let r = (x * x + y * y + z * z).sqrt();
    if !(r.is_finite() && r > min_range.max(1e-9)) {
        return None;
    }
    Some([x / r, y / r, z / r])
}

/// `v_r + û·v_ego`: the radial velocity with the ego motion removed.
#[inline]
pub fn compensate(p: &RadarPoint, v_ego: &[f64; 3]) -> f64 {
    match unit_direction(p, 0.0) {
        Some(u) => p.v_r as f64 + u[0] * v_ego[0] + u[1] * v_ego[1] + u[2] * v_ego[2],
        None => p.v_r as f64,
    }
}

fn solve2(a11: f64, a12: f64, a21: f64, a22: f64, b1: f64, b2: f64) -> Option<[f64; 2]> {
    let det = a11 * a22 - a12 * a21;
    let scale = (a11.abs() + a12.abs()) * (a21.abs() + a22.abs());
    if det.is_nan() || det.abs() <= 1e-6 * scale.max(1e-12) {
        return None;
    }
    Some([(b1 * a22 - a12 * b2) / det, (a11 * b2 - a21 * b1) / det])
}

/// Robust planar ego-velocity fit (see the module docs). `None` if fewer than 2 usable points
/// or no non-degenerate hypothesis. Deterministic: the RANSAC sampler is seeded with a
/// constant, so the same frame always gives the same estimate.
pub fn estimate_ego_velocity(
    points: &[RadarPoint],
    cfg: &SegmentationConfig,
) -> Option<EgoVelocityEstimate> {
    // (ux, uy, v_r) of every usable point.
    let data: Vec<[f64; 3]> = points
        .iter()
        .filter(|p| p.v_r.is_finite())
        .filter_map(|p| unit_direction(p, cfg.min_range_m).map(|u| [u[0], u[1], p.v_r as f64]))
        .collect();
    let n = data.len();
    if n < 2 {
        return None;
    }
    let thr = cfg.ransac_inlier_mps;
    let count = |v: [f64; 2]| {
        data.iter()
            .filter(|d| (d[2] + d[0] * v[0] + d[1] * v[1]).abs() <= thr)
            .count()
    };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0x05ee_de90);
    let mut best: Option<([f64; 2], usize)> = None;
    // Adaptive RANSAC: stop once a two-point all-inlier sample has been drawn with 99.9 %
    // probability given the best inlier ratio so far (at most `ransac_iterations`).
    let mut needed = cfg.ransac_iterations.max(1);
    let mut it = 0;
    while it < needed {
        it += 1;
        let a = rng.random_range(0..n);
        let mut b = rng.random_range(0..n - 1);
        if b >= a {
            b += 1;
        }
        let (p, q) = (data[a], data[b]);
        let Some(v) = solve2(p[0], p[1], q[0], q[1], -p[2], -q[2]) else {
            continue;
        };
        let c = count(v);
        if best.is_none_or(|(_, bc)| c > bc) {
            best = Some((v, c));
            let w = c as f64 / n as f64;
            let p_good = w * w;
            if p_good >= 1.0 {
                needed = it;
            } else if p_good > 0.0 {
                let k = ((1.0f64 - 0.999).ln() / (1.0 - p_good).ln()).ceil();
                if k.is_finite() && k >= 0.0 {
                    needed = needed.min((k as usize).max(8));
                }
            }
        }
    }
    let (mut v, mut inl) = best?;
    for _ in 0..cfg.refine_iterations {
        // Least squares on the inliers: minimise Σ (v_r + ux vx + uy vy)².
        let (mut s11, mut s12, mut s22, mut t1, mut t2) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for d in &data {
            if (d[2] + d[0] * v[0] + d[1] * v[1]).abs() <= thr {
                s11 += d[0] * d[0];
                s12 += d[0] * d[1];
                s22 += d[1] * d[1];
                t1 -= d[0] * d[2];
                t2 -= d[1] * d[2];
            }
        }
        match solve2(s11, s12, s12, s22, t1, t2) {
            Some(nv) => {
                let c = count(nv);
                if c < inl {
                    break;
                }
                v = nv;
                inl = c;
            }
            None => break,
        }
    }
    Some(EgoVelocityEstimate {
        velocity: [v[0], v[1], 0.0],
        inliers: inl,
        candidates: n,
    })
}

/// Moving score in [0, 1] from |v| and the threshold: 0.5 exactly at the threshold.
#[inline]
pub fn moving_score(abs_v: f64, threshold: f64) -> f32 {
    if threshold <= 0.0 {
        return if abs_v > 0.0 { 1.0 } else { 0.0 };
    }
    let r = abs_v / threshold;
    (1.0 - (-(r * r) * std::f64::consts::LN_2).exp()) as f32
}

/// The classical segmenter: |compensated radial velocity| > threshold.
#[derive(Debug, Clone)]
pub struct DopplerSegmenter {
    pub cfg: SegmentationConfig,
}

impl DopplerSegmenter {
    pub fn new(cfg: SegmentationConfig) -> Self {
        Self { cfg }
    }
}

impl MotionSegmenter for DopplerSegmenter {
    fn segment(&mut self, input: &FrameInput) -> Result<Segmentation, TrackerError> {
        let pts = input.points;
        let cfg = &self.cfg;
        let est = estimate_ego_velocity(pts, cfg);
        let trusted = est.filter(|e| e.inlier_fraction() >= cfg.min_inlier_fraction);
        let data_v: Vec<f64> = pts.iter().map(|p| p.v_r_compensated as f64).collect();
        let use_estimate = match (cfg.velocity_source, trusted) {
            (VelocitySource::Data, _) | (_, None) => false,
            (VelocitySource::Estimated, Some(_)) => true,
            (VelocitySource::Auto, Some(e)) => {
                let mut diffs: Vec<f64> = pts
                    .iter()
                    .zip(&data_v)
                    .map(|(p, d)| (d - compensate(p, &e.velocity)).abs())
                    .filter(|x| x.is_finite())
                    .collect();
                if diffs.is_empty() {
                    false
                } else {
                    let mid = diffs.len() / 2;
                    let (_, med, _) = diffs.select_nth_unstable_by(mid, f64::total_cmp);
                    *med > cfg.max_compensation_error_mps
                }
            }
        };
        let velocity: Vec<f32> = match (use_estimate, trusted) {
            (true, Some(e)) => pts
                .iter()
                .map(|p| compensate(p, &e.velocity) as f32)
                .collect(),
            _ => data_v.iter().map(|&v| v as f32).collect(),
        };
        let thr = cfg.moving_threshold_mps;
        let mut score = Vec::with_capacity(pts.len());
        let mut moving = Vec::with_capacity(pts.len());
        for &v in &velocity {
            let a = (v as f64).abs();
            let ok = a.is_finite();
            score.push(if ok { moving_score(a, thr) } else { 0.0 });
            moving.push(ok && a > thr);
        }
        Ok(Segmentation {
            score,
            moving,
            flow: None,
            radial_velocity: velocity,
            ego_velocity: est.map(|e| e.velocity),
            used_estimated_compensation: use_estimate,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Static points around the sensor seen from an ego moving at `v`, plus `k` movers.
    pub(crate) fn scene(v: [f64; 3], movers: usize) -> Vec<RadarPoint> {
        let mut out = Vec::new();
        for i in 0..120 {
            let az = -1.0 + 2.0 * (i as f64) / 119.0;
            let r = 5.0 + (i % 17) as f64 * 2.0;
            let (x, y, z) = (r * az.cos(), r * az.sin(), 0.3 * ((i % 5) as f64 - 2.0));
            let n = (x * x + y * y + z * z).sqrt();
            let v_r = -(x * v[0] + y * v[1] + z * v[2]) / n;
            out.push(RadarPoint {
                x: x as f32,
                y: y as f32,
                z: z as f32,
                rcs: 0.0,
                v_r: v_r as f32,
                v_r_compensated: 0.0,
                time: 0.0,
            });
        }
        for k in 0..movers {
            let (x, y) = (15.0 + k as f64, -3.0 + k as f64);
            let n = (x * x + y * y).sqrt();
            let v_obj = [5.0, 0.0];
            let v_rc = (x * v_obj[0] + y * v_obj[1]) / n;
            let v_r = v_rc - (x * v[0] + y * v[1]) / n;
            out.push(RadarPoint {
                x: x as f32,
                y: y as f32,
                z: 0.0,
                rcs: 5.0,
                v_r: v_r as f32,
                v_r_compensated: v_rc as f32,
                time: 0.0,
            });
        }
        out
    }

    #[test]
    fn ego_velocity_is_recovered_despite_movers() {
        let truth = [8.0, 0.7, 0.0];
        let pts = scene(truth, 30);
        let e = estimate_ego_velocity(&pts, &SegmentationConfig::default()).unwrap();
        assert!(
            (e.velocity[0] - truth[0]).abs() < 0.05 && (e.velocity[1] - truth[1]).abs() < 0.05,
            "{e:?}"
        );
        assert!(e.inliers >= 120);
    }

    #[test]
    fn bad_compensation_does_not_flood_the_mask() {
        let truth = [8.0, 0.0, 0.0];
        let mut pts = scene(truth, 5);
        // The file's compensation used a 3 m/s wrong speed: every static point looks moving.
        for p in pts.iter_mut() {
            let u = unit_direction(p, 0.0).unwrap();
            p.v_r_compensated = (p.v_r as f64 + u[0] * (truth[0] - 3.0)) as f32;
        }
        let mut seg = DopplerSegmenter::new(SegmentationConfig::default());
        let input = FrameInput::new(&pts);
        let s = seg.segment(&input).unwrap();
        assert!(s.used_estimated_compensation);
        let n_moving = s.moving.iter().filter(|m| **m).count();
        assert_eq!(n_moving, 5, "only the movers");
        assert!(s.moving[120..].iter().all(|m| *m));
        // With the data's compensation forced, the mask floods.
        let cfg = SegmentationConfig {
            velocity_source: VelocitySource::Data,
            ..Default::default()
        };
        let s = DopplerSegmenter::new(cfg).segment(&input).unwrap();
        assert!(s.moving.iter().filter(|m| **m).count() > 60);
    }

    #[test]
    fn score_is_half_at_threshold() {
        assert!((moving_score(0.5, 0.5) - 0.5).abs() < 1e-6);
        assert!(moving_score(0.0, 0.5) == 0.0);
        assert!(moving_score(5.0, 0.5) > 0.99);
    }

    #[test]
    fn degenerate_frames() {
        assert!(estimate_ego_velocity(&[], &SegmentationConfig::default()).is_none());
        let mut seg = DopplerSegmenter::new(SegmentationConfig::default());
        let s = seg.segment(&FrameInput::new(&[])).unwrap();
        assert!(s.moving.is_empty());
    }
}
