//! Per-cluster features: centroid, spread, mean velocities, point count.

use serde::{Deserialize, Serialize};

use crate::dataset::RadarPoint;

/// Summary of one cluster of radar points (population statistics, as RaTrack's object vector).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct ClusterFeatures {
    /// Mean xyz (m, radar frame).
    pub centroid: [f64; 3],
    /// Population variance of x, y, z (m²).
    pub variance: [f64; 3],
    /// Mean raw radial velocity (m/s).
    pub mean_v_r: f64,
    /// Mean ego-compensated radial velocity (m/s).
    pub mean_v_comp: f64,
    /// Population variance of the compensated radial velocity.
    pub var_v_comp: f64,
    /// Mean RCS.
    pub mean_rcs: f64,
    /// Mean scene flow, when the segmenter gives flow.
    pub mean_flow: Option<[f64; 3]>,
    pub n_points: usize,
}

impl ClusterFeatures {
    /// Unit vector from the sensor to the centroid (x axis for a centroid at the origin).
    pub fn direction(&self) -> [f64; 3] {
        let c = self.centroid;
        let r = (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt();
        if r > 1e-9 {
            [c[0] / r, c[1] / r, c[2] / r]
        } else {
            [1.0, 0.0, 0.0]
        }
    }
}

/// Features of the points `indices` of a frame; `v_comp[i]` is point i's compensated radial
/// velocity and `flow` the optional per-point scene flow.
pub fn cluster_features(
    points: &[RadarPoint],
    indices: &[usize],
    v_comp: &[f32],
    flow: Option<&[[f32; 3]]>,
) -> ClusterFeatures {
    let n = indices.len();
    if n == 0 {
        return ClusterFeatures::default();
    }
    let nf = n as f64;
    let mut c = [0.0; 3];
    let (mut vr, mut vc, mut rcs) = (0.0, 0.0, 0.0);
    let mut fl = [0.0; 3];
    for &i in indices {
        let p = &points[i];
        c[0] += p.x as f64;
        c[1] += p.y as f64;
        c[2] += p.z as f64;
        vr += p.v_r as f64;
        vc += v_comp.get(i).copied().unwrap_or(p.v_r_compensated) as f64;
        rcs += p.rcs as f64;
        if let Some(f) = flow.and_then(|f| f.get(i)) {
            for k in 0..3 {
                fl[k] += f[k] as f64;
            }
        }
    }
    for v in c.iter_mut() {
        *v /= nf;
    }
    let mean_vc = vc / nf;
    let mut var = [0.0; 3];
    let mut var_vc = 0.0;
    for &i in indices {
        let p = &points[i];
        let d = [p.x as f64 - c[0], p.y as f64 - c[1], p.z as f64 - c[2]];
        for k in 0..3 {
            var[k] += d[k] * d[k];
        }
        let dv = v_comp.get(i).copied().unwrap_or(p.v_r_compensated) as f64 - mean_vc;
        var_vc += dv * dv;
    }
    for v in var.iter_mut() {
        *v /= nf;
    }
    ClusterFeatures {
        centroid: c,
        variance: var,
        mean_v_r: vr / nf,
        mean_v_comp: mean_vc,
        var_v_comp: var_vc / nf,
        mean_rcs: rcs / nf,
        mean_flow: flow.map(|_| [fl[0] / nf, fl[1] / nf, fl[2] / nf]),
        n_points: n,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn population_statistics() {
        let p = |x: f32, v: f32| RadarPoint { x, y: 1.0, z: 0.0, rcs: 2.0, v_r: v, v_r_compensated: v, time: 0.0 };
        let pts = [p(0.0, 1.0), p(2.0, 3.0), p(100.0, 0.0)];
        let f = cluster_features(&pts, &[0, 1], &[1.0, 3.0, 0.0], None);
        assert_eq!(f.centroid, [1.0, 1.0, 0.0]);
        assert_eq!(f.variance, [1.0, 0.0, 0.0]);
        assert_eq!(f.mean_v_comp, 2.0);
        assert_eq!(f.var_v_comp, 1.0);
        assert_eq!(f.n_points, 2);
        assert!(f.mean_flow.is_none());
    }
}
