//! Detection by clustering (`Track4D.clustering`): the 139-d point descriptors of the moving
//! points and the 8 DBSCAN features. DBSCAN itself is [`crate::tracker::Dbscan`] (sklearn-exact).

/// Channels of a point descriptor (`pc1_features_warp`):
/// `[warp 0:3 | xyz 3:6 | flow 6:9 | RCS 9 | v_r 10 | prop_features 11:139]`.
pub const DESC: usize = 139;
/// DBSCAN `eps` and `min_samples` (config `min_obj_points`).
pub const DBSCAN_EPS: f64 = 1.5;
pub const DBSCAN_MIN_SAMPLES: usize = 2;

/// Which descriptor channels feed DBSCAN.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum DbscanSlice {
    /// The original `[3:9] ++ [10:12]` = `[x, y, z, fx, fy, fz, v_r, prop_features[0]]`
    /// (the checkpoint was used with it).
    #[default]
    Original,
    /// The probably intended `[3:9] ++ [9:11]` = `[x, y, z, fx, fy, fz, RCS, v_r]`.
    RcsVr,
}

/// The 8 DBSCAN features of each descriptor row.
pub fn dbscan_features(desc: &[f32], slice: DbscanSlice) -> Vec<[f64; 8]> {
    let extra = match slice {
        DbscanSlice::Original => 10,
        DbscanSlice::RcsVr => 9,
    };
    desc.chunks_exact(DESC)
        .map(|d| {
            let mut f = [0f64; 8];
            for (k, &c) in (3..9).chain(extra..extra + 2).collect::<Vec<_>>().iter().enumerate() {
                f[k] = d[c] as f64;
            }
            f
        })
        .collect()
}
