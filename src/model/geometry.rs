//! The index structure of a PointNet++ pass over one cloud: FPS levels, ball-query groups and
//! three-NN interpolation weights. It depends only on the xyz, so it is computed once per
//! cloud and shared by both PointNet++ heads (`pn_head` and `fd_layer.mse` run on the same xyz
//! and select the same indices), and it can be carried from a frame's pc1 pass to the next
//! frame's pc2 pass.
//!
//! Each level has 512 *positions* (the FPS output, which pads with copies of index 0 when the
//! input is smaller), but positions with the same original point always carry identical
//! features (same centroid, same ball, same neighbours), so features are stored and computed
//! per *slot*, one per distinct original point. The selections themselves run on the full
//! position lists, exactly as the kernels do.

use rayon::prelude::*;

use super::ops::{ball_query, farthest_point_sample, three_nn_weights, Xyz};

/// Queries per parallel task of the ball queries and three-NN searches (each query scans a
/// level of 512 positions, so a task is a few tens of microseconds).
const QUERIES_PER_TASK: usize = 64;

/// `npoint` of every SA layer (config `npoints`).
pub const NPOINT: usize = 512;

/// Radii and group sizes of the three MSG set-abstraction layers.
pub const SA_RADII: [[f32; 2]; 3] = [[2.0, 4.0], [4.0, 8.0], [8.0, 16.0]];
pub const SA_NSAMPLES: [[usize; 2]; 3] = [[4, 8], [8, 16], [16, 32]];

/// One level of the hierarchy.
#[derive(Clone, Debug)]
pub struct Level {
    /// Coordinates per position.
    pub xyz: Vec<Xyz>,
    /// Original point index per position.
    pub orig: Vec<usize>,
    /// Slot (row of the level's feature matrix) per position.
    pub pos_slot: Vec<u32>,
    /// First position of each slot.
    pub slot_pos: Vec<usize>,
}

impl Level {
    fn from_points(xyz: &[Xyz]) -> Self {
        let n = xyz.len();
        Self {
            xyz: xyz.to_vec(),
            orig: (0..n).collect(),
            pos_slot: (0..n as u32).collect(),
            slot_pos: (0..n).collect(),
        }
    }

    fn sampled(input: &Level, fps: &[usize]) -> Self {
        let mut slot_of_orig = std::collections::HashMap::new();
        let mut pos_slot = Vec::with_capacity(fps.len());
        let mut slot_pos = Vec::new();
        let mut orig = Vec::with_capacity(fps.len());
        let mut xyz = Vec::with_capacity(fps.len());
        for (p, &i) in fps.iter().enumerate() {
            let o = input.orig[i];
            orig.push(o);
            xyz.push(input.xyz[i]);
            let s = *slot_of_orig.entry(o).or_insert_with(|| {
                slot_pos.push(p);
                slot_pos.len() - 1
            });
            pos_slot.push(s as u32);
        }
        Self {
            xyz,
            orig,
            pos_slot,
            slot_pos,
        }
    }

    pub fn slots(&self) -> usize {
        self.slot_pos.len()
    }

    /// Coordinates per slot, flat `(slots, 3)`.
    pub fn slot_xyz(&self) -> Vec<f32> {
        self.slot_pos.iter().flat_map(|&p| self.xyz[p]).collect()
    }
}

/// A set-abstraction layer's selections.
#[derive(Clone, Debug)]
pub struct SaGeom {
    /// FPS indices into the input level's positions (the golden `fps_sa*`).
    pub fps: Vec<usize>,
    pub level: Level,
    /// Per scale: for each output slot, `nsample` input-level *slots*, flat.
    pub groups: [Vec<u32>; 2],
}

/// A feature-propagation layer's three neighbours (input-level slots) and weights per
/// output slot.
#[derive(Clone, Debug)]
pub struct FpGeom {
    pub idx: Vec<u32>,
    pub w: Vec<f32>,
}

/// Everything index-like about one cloud's PointNet++ pass.
#[derive(Clone, Debug)]
pub struct Geometry {
    pub l0: Level,
    pub sa: [SaGeom; 3],
    /// fp3 (l3 → l2), fp2 (l2 → l1), fp1 (l1 → l0).
    pub fp: [FpGeom; 3],
}

fn sa_geom(input: &Level, layer: usize) -> SaGeom {
    let fps = farthest_point_sample(&input.xyz, NPOINT);
    let level = Level::sampled(input, &fps);
    let groups = [0, 1].map(|s| {
        let ns = SA_NSAMPLES[layer][s];
        let mut g = vec![0u32; level.slots() * ns];
        g.par_chunks_mut(ns * QUERIES_PER_TASK)
            .zip(level.slot_pos.par_chunks(QUERIES_PER_TASK))
            .for_each(|(out, slots)| {
                let mut hits = Vec::with_capacity(ns);
                for (o, &p) in out.chunks_exact_mut(ns).zip(slots) {
                    ball_query(&input.xyz, &level.xyz[p], SA_RADII[layer][s], ns, &mut hits);
                    for (o, &h) in o.iter_mut().zip(&hits) {
                        *o = input.pos_slot[h];
                    }
                }
            });
        g
    });
    SaGeom { fps, level, groups }
}

fn fp_geom(unknown: &Level, known: &Level) -> FpGeom {
    let mut idx = vec![0u32; unknown.slots() * 3];
    let mut w = vec![0f32; unknown.slots() * 3];
    idx.par_chunks_mut(3 * QUERIES_PER_TASK)
        .zip(w.par_chunks_mut(3 * QUERIES_PER_TASK))
        .zip(unknown.slot_pos.par_chunks(QUERIES_PER_TASK))
        .for_each(|((idx, w), slots)| {
            for ((io, wo), &p) in idx
                .chunks_exact_mut(3)
                .zip(w.chunks_exact_mut(3))
                .zip(slots)
            {
                let (i, wt) = three_nn_weights(&known.xyz, &unknown.xyz[p]);
                for (o, &k) in io.iter_mut().zip(&i) {
                    *o = known.pos_slot[k];
                }
                wo.copy_from_slice(&wt);
            }
        });
    FpGeom { idx, w }
}

impl Geometry {
    /// The selections for a cloud of at least one point.
    pub fn new(xyz: &[Xyz]) -> Self {
        let l0 = Level::from_points(xyz);
        let s1 = sa_geom(&l0, 0);
        let s2 = sa_geom(&s1.level, 1);
        let s3 = sa_geom(&s2.level, 2);
        let fp = [
            fp_geom(&s2.level, &s3.level),
            fp_geom(&s1.level, &s2.level),
            fp_geom(&l0, &s1.level),
        ];
        Self {
            l0,
            sa: [s1, s2, s3],
            fp,
        }
    }

    /// The input level of SA layer `k` (0-based).
    pub fn sa_input(&self, k: usize) -> &Level {
        if k == 0 {
            &self.l0
        } else {
            &self.sa[k - 1].level
        }
    }
}
