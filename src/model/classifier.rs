//! `ClsPredictor(256, [128, 64, 32])` (`fd_layer.cp`): the motion classifier.

use super::dense::{chain, Act, Dense, Mat};
use super::error::Result;
use super::params::Params;

/// Three (Conv no-bias → BN → ReLU) layers, Conv 32→3 (no bias), Linear 3→1, sigmoid.
pub struct ClsPredictor {
    mlp: Vec<Dense>,
    conv2: Dense,
    linear: Dense,
}

pub struct ClsOutput {
    /// `conv2` output per point, `(N, 3)`.
    pub conv2: Mat,
    /// Sigmoid motion score per point.
    pub cls: Vec<f32>,
}

/// The `sf_mlp` + `conv2` stack shared by the classifier and the flow predictor.
pub fn load_sf_mlp(p: &Params, prefix: &str) -> Result<(Vec<Dense>, Dense)> {
    load_sf_mlp_partial(p, prefix, 256)
}

/// [`load_sf_mlp`] with only the first `normalised` input columns of the first layer under
/// its BatchNorm (see [`Dense::conv_bn_partial`]).
pub fn load_sf_mlp_partial(
    p: &Params,
    prefix: &str,
    normalised: usize,
) -> Result<(Vec<Dense>, Dense)> {
    let mut mlp = Vec::new();
    for (i, (o, c)) in [(128, 256), (64, 128), (32, 64)].into_iter().enumerate() {
        mlp.push(Dense::conv_bn_partial(
            p,
            &format!("{prefix}.sf_mlp.{i}.0.weight"),
            &format!("{prefix}.sf_mlp.{i}.1"),
            o,
            c,
            if i == 0 { normalised } else { c },
            Act::Relu,
        )?);
    }
    let conv2 = Dense::conv(p, &format!("{prefix}.conv2"), 3, 32, false, Act::Identity)?;
    Ok((mlp, conv2))
}

pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

impl ClsPredictor {
    pub fn load(p: &Params, prefix: &str) -> Result<Self> {
        let (mlp, conv2) = load_sf_mlp(p, prefix)?;
        let linear = Dense::linear(p, &format!("{prefix}.linear"), 1, 3, Act::Identity)?;
        Ok(Self { mlp, conv2, linear })
    }

    pub fn forward(&self, cor: &Mat) -> Result<ClsOutput> {
        let conv2 = self.conv2.forward(&chain(&self.mlp, cor)?)?;
        let logit = self.linear.forward(&conv2)?.data;
        Ok(ClsOutput {
            conv2,
            cls: logit.into_iter().map(sigmoid).collect(),
        })
    }
}
