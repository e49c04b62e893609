//! `FlowDecoder` (`fd_layer`): the second PointNet++ (`mse`), the 5-layer GRU over the global
//! feature, and `FlowPredictor` (`fp`).

use super::classifier::load_sf_mlp_partial;
use super::dense::{chain, Dense, Mat};
use super::error::Result;
use super::geometry::Geometry;
use super::gru::{Gru, HIDDEN, LAYERS};
use super::params::Params;
use super::pointnet::PnHead;

pub use crate::tracker::config::TemporalFeature;

pub struct FlowDecoder {
    pub mse: PnHead,
    pub gru: Gru,
    fp_mlp: Vec<Dense>,
    fp_conv2: Dense,
}

pub struct FlowOutput {
    /// `prop_features` `(N, 128)`.
    pub prop: Mat,
    /// Predicted flow per point `(N, 3)`.
    pub flow: Mat,
}

impl FlowDecoder {
    pub fn load(p: &Params, prefix: &str, temporal: TemporalFeature) -> Result<Self> {
        // The flow head's input is [prop_features (128), GRU output (128)]; after-norm keeps
        // the GRU columns out of the first BatchNorm.
        let normalised = match temporal {
            TemporalFeature::Original => 256,
            TemporalFeature::AfterNorm => 128,
        };
        let (fp_mlp, fp_conv2) = load_sf_mlp_partial(p, &format!("{prefix}.fp"), normalised)?;
        Ok(Self {
            mse: PnHead::load(p, &format!("{prefix}.mse"), 517)?,
            gru: Gru::load(p, &format!("{prefix}.torchGRU"))?,
            fp_mlp,
            fp_conv2,
        })
    }

    /// `embeddings` = `cat(feature1 (2), pc1_features (256), cor (256))` per point; `h` the GRU
    /// state `(5, 128)`, updated in place (zeros at a clip start).
    pub fn forward(&self, geom: &Geometry, embeddings: &Mat, h: &mut [f32]) -> Result<FlowOutput> {
        debug_assert_eq!(h.len(), LAYERS * HIDDEN);
        let prop = self.mse.forward(geom, embeddings, false)?.l0;
        let gfeat = prop.col_max();
        let out = self.gru.step(&gfeat, h);
        let g = Mat::from_vec(
            prop.rows,
            HIDDEN,
            out.iter()
                .copied()
                .cycle()
                .take(prop.rows * HIDDEN)
                .collect(),
        );
        let x = Mat::hcat(&[&prop, &g]);
        let flow = self.fp_conv2.forward(&chain(&self.fp_mlp, &x)?)?;
        Ok(FlowOutput { prop, flow })
    }
}
