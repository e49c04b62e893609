//! The architecture of RaTrack's `Track4D` as data: every `state_dict` entry with its shape and
//! dtype, in the true `state_dict` order.
//!
//! The table is built from `docs/ratrack-model.md` Appendix A by the same composition the
//! original modules use (a PointNet++ head, SharedMLP layers with BatchNorm, the cost volume
//! with its two WeightNets, the flow decoder, the affinity MLP), so a mistake in one block shows
//! as a wrong count in the tests rather than a silent typo in a 361-line list. The tests check the
//! result against the golden `weights.t7` (same keys in the same order, same shapes and dtypes),
//! against `weights.safetensors`, and against the appendix's parameter totals.

use std::collections::HashMap;

use candle_core::DType;

/// Whether an entry is a learnable parameter or a buffer (BatchNorm running statistics and
/// `num_batches_tracked`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ParamKind {
    Parameter,
    Buffer,
}

/// One expected `state_dict` entry.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ParamSpec {
    /// The `state_dict` key, e.g. `pn_head.sa1.mlps.0.layer0.conv.weight`.
    pub name: String,
    /// The tensor shape; empty for 0-d tensors (`bin_score`, `num_batches_tracked`).
    pub shape: Vec<usize>,
    /// `F32` for everything except `num_batches_tracked`, which is `I64`.
    pub dtype: DType,
    pub kind: ParamKind,
    /// False for the tensors the original forward pass never reads (marked † in Appendix A).
    /// `num_batches_tracked` is not read in inference either, but is not marked.
    pub used_in_forward: bool,
}

impl ParamSpec {
    /// Number of elements (1 for a 0-d tensor).
    pub fn numel(&self) -> usize {
        self.shape.iter().product()
    }
}

/// An expected set of `state_dict` entries, in order, with lookup by name.
#[derive(Clone, Debug)]
pub struct Architecture {
    name: String,
    params: Vec<ParamSpec>,
    index: HashMap<String, usize>,
}

/// Error building an [`Architecture`] from a list with a repeated key.
#[derive(Debug, thiserror::Error)]
#[error("architecture {arch}: key {key} listed twice")]
pub struct DuplicateKey {
    pub arch: String,
    pub key: String,
}

impl Architecture {
    /// An architecture from an explicit list of entries (for other models, or tests).
    pub fn new(name: impl Into<String>, params: Vec<ParamSpec>) -> Result<Self, DuplicateKey> {
        let name = name.into();
        let mut index = HashMap::with_capacity(params.len());
        for (i, p) in params.iter().enumerate() {
            if index.insert(p.name.clone(), i).is_some() {
                return Err(DuplicateKey {
                    arch: name,
                    key: p.name.clone(),
                });
            }
        }
        Ok(Self {
            name,
            params,
            index,
        })
    }

    /// RaTrack's `Track4D` with `configs_eval.yaml`: the 361 entries of Appendix A.
    pub fn track4d() -> Self {
        let mut b = Builder::default();
        b.param("bin_score", &[], false);
        b.pn_head("pn_head", 5);
        b.feature_correlator("fc_layer");
        b.flow_decoder("fd_layer");
        b.affinity("affinity.affinity");
        // The builder never produces a name twice (the tests check all 361 are distinct), so
        // the index is built directly rather than through the fallible `new`.
        let index = b
            .params
            .iter()
            .enumerate()
            .map(|(i, p)| (p.name.clone(), i))
            .collect();
        Self {
            name: "Track4D".into(),
            params: b.params,
            index,
        }
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    /// All entries in `state_dict` order.
    pub fn params(&self) -> &[ParamSpec] {
        &self.params
    }

    pub fn get(&self, name: &str) -> Option<&ParamSpec> {
        self.index.get(name).map(|&i| &self.params[i])
    }

    /// Position of `name` in `state_dict` order.
    pub fn position(&self, name: &str) -> Option<usize> {
        self.index.get(name).copied()
    }

    pub fn contains(&self, name: &str) -> bool {
        self.index.contains_key(name)
    }

    pub fn len(&self) -> usize {
        self.params.len()
    }

    pub fn is_empty(&self) -> bool {
        self.params.is_empty()
    }

    /// Total elements of the learnable parameters (Appendix A: 1,816,031 for Track4D).
    pub fn parameter_count(&self) -> usize {
        self.params
            .iter()
            .filter(|p| p.kind == ParamKind::Parameter)
            .map(ParamSpec::numel)
            .sum()
    }

    /// Total elements of all float entries, parameters and BatchNorm running statistics
    /// (Appendix A: 1,822,495 for Track4D).
    pub fn float_count(&self) -> usize {
        self.params
            .iter()
            .filter(|p| p.dtype == DType::F32)
            .map(ParamSpec::numel)
            .sum()
    }
}

/// Appends entries in registration order, mirroring how `nn.Module.state_dict` walks modules:
/// a module's own parameters, then its buffers, then its children in registration order.
#[derive(Default)]
struct Builder {
    params: Vec<ParamSpec>,
}

impl Builder {
    fn push(&mut self, name: String, shape: &[usize], dtype: DType, kind: ParamKind, used: bool) {
        self.params.push(ParamSpec {
            name,
            shape: shape.to_vec(),
            dtype,
            kind,
            used_in_forward: used,
        });
    }

    fn param(&mut self, name: &str, shape: &[usize], used: bool) {
        self.push(
            name.to_string(),
            shape,
            DType::F32,
            ParamKind::Parameter,
            used,
        );
    }

    /// `nn.BatchNorm{1,2}d(c)`: weight, bias, running_mean, running_var, num_batches_tracked.
    fn batch_norm(&mut self, prefix: &str, c: usize, used: bool) {
        self.param(&format!("{prefix}.weight"), &[c], used);
        self.param(&format!("{prefix}.bias"), &[c], used);
        self.push(
            format!("{prefix}.running_mean"),
            &[c],
            DType::F32,
            ParamKind::Buffer,
            used,
        );
        self.push(
            format!("{prefix}.running_var"),
            &[c],
            DType::F32,
            ParamKind::Buffer,
            used,
        );
        self.push(
            format!("{prefix}.num_batches_tracked"),
            &[],
            DType::I64,
            ParamKind::Buffer,
            used,
        );
    }

    /// `nn.Conv2d(cin, cout, 1)` (or Conv1d with the trailing 1 dropped: not used here).
    fn conv1x1(&mut self, prefix: &str, cout: usize, cin: usize, bias: bool, used: bool) {
        self.param(&format!("{prefix}.weight"), &[cout, cin, 1, 1], used);
        if bias {
            self.param(&format!("{prefix}.bias"), &[cout], used);
        }
    }

    fn linear(&mut self, prefix: &str, out: usize, inp: usize, used: bool) {
        self.param(&format!("{prefix}.weight"), &[out, inp], used);
        self.param(&format!("{prefix}.bias"), &[out], used);
    }

    /// One layer of the pointnet2 `SharedMLP`: a bias-free 1×1 conv then `BatchNorm2d` wrapped
    /// in a `BNBase` (hence the doubled `bn.bn`).
    fn shared_mlp_layer(&mut self, prefix: &str, cout: usize, cin: usize) {
        self.conv1x1(&format!("{prefix}.conv"), cout, cin, false, true);
        self.batch_norm(&format!("{prefix}.bn.bn"), cout, true);
    }

    /// A `SharedMLP` with channel list `[cin, c1, c2, ...]`.
    fn shared_mlp(&mut self, prefix: &str, channels: &[usize]) {
        for (i, w) in channels.windows(2).enumerate() {
            self.shared_mlp_layer(&format!("{prefix}.layer{i}"), w[1], w[0]);
        }
    }

    /// `PNHead(npoint=512, in_channels)`: three multi-scale set-abstraction layers (two scales
    /// each; every scale's MLP takes the previous level's features plus 3 xyz channels), three
    /// feature-propagation layers, and the three linear layers that fold each SA output.
    fn pn_head(&mut self, prefix: &str, in_channels: usize) {
        for s in 0..2 {
            self.shared_mlp(
                &format!("{prefix}.sa1.mlps.{s}"),
                &[in_channels, 16, 16, 32],
            );
        }
        self.shared_mlp(&format!("{prefix}.sa2.mlps.0"), &[32 + 3, 32, 32]);
        self.shared_mlp(&format!("{prefix}.sa2.mlps.1"), &[32 + 3, 32, 64]);
        for s in 0..2 {
            self.shared_mlp(&format!("{prefix}.sa3.mlps.{s}"), &[64 + 3, 64, 64]);
        }
        self.shared_mlp(&format!("{prefix}.fp3.mlp"), &[128, 128]);
        self.shared_mlp(&format!("{prefix}.fp2.mlp"), &[160, 128]);
        self.shared_mlp(&format!("{prefix}.fp1.mlp"), &[128, 128]);
        self.linear(&format!("{prefix}.linear1"), 32, 64, true);
        self.linear(&format!("{prefix}.linear2"), 64, 96, true);
        self.linear(&format!("{prefix}.linear3"), 64, 128, true);
    }

    /// PointPWC `WeightNet(3, 256, [8, 8])`: biased 1×1 convs, then BatchNorms the forward
    /// pass never applies.
    fn weight_net(&mut self, prefix: &str) {
        let chans = [3, 8, 8, 256];
        for (i, w) in chans.windows(2).enumerate() {
            self.conv1x1(&format!("{prefix}.mlp_convs.{i}"), w[1], w[0], true, true);
        }
        for (i, &c) in chans[1..].iter().enumerate() {
            self.batch_norm(&format!("{prefix}.mlp_bns.{i}"), c, false);
        }
    }

    /// `FeatureCorrelator(nsample=16, in_channel=515, mlp=[256, 256, 256])`.
    fn feature_correlator(&mut self, prefix: &str) {
        let chans = [515, 256, 256, 256];
        for (i, w) in chans.windows(2).enumerate() {
            self.conv1x1(&format!("{prefix}.mlp_convs.{i}"), w[1], w[0], true, true);
        }
        self.linear(&format!("{prefix}.cls_mlp"), 1, 16, false);
        self.weight_net(&format!("{prefix}.weightnet1"));
        self.weight_net(&format!("{prefix}.weightnet2"));
    }

    /// The `sf_mlp` stack shared by `ClsPredictor` and `FlowPredictor`: 256→128→64→32, each a
    /// bias-free conv (`.k.0`) and a BatchNorm (`.k.1`), then a bias-free conv2 to 3 channels.
    fn sf_predictor(&mut self, prefix: &str) {
        let chans = [256, 128, 64, 32];
        for (i, w) in chans.windows(2).enumerate() {
            self.conv1x1(&format!("{prefix}.sf_mlp.{i}.0"), w[1], w[0], false, true);
            self.batch_norm(&format!("{prefix}.sf_mlp.{i}.1"), w[1], true);
        }
        self.conv1x1(&format!("{prefix}.conv2"), 3, 32, false, true);
    }

    /// `FlowDecoder`: the second PointNet++ (`mse`, input [feat 2, f1 256, cost 256, xyz 3]),
    /// the flow predictor, the motion classifier, three unused blocks, and the 5-layer GRU.
    fn flow_decoder(&mut self, prefix: &str) {
        self.pn_head(&format!("{prefix}.mse"), 2 + 256 + 256 + 3);
        self.sf_predictor(&format!("{prefix}.fp"));
        self.sf_predictor(&format!("{prefix}.cp"));
        self.linear(&format!("{prefix}.cp.linear"), 1, 3, true);
        self.linear(&format!("{prefix}.mlp2.0"), 1, 3, false);
        self.gru(&format!("{prefix}.gru2"), 1, 256, 256, false);
        for gate in ["z", "r", "q"] {
            let p = format!("{prefix}.pnnGru.conv{gate}");
            self.conv1x1(
                &format!("{p}.mlp_convs.0"),
                128,
                128 + 128 + 3,
                false,
                false,
            );
            self.batch_norm(&format!("{p}.mlp_bns.0"), 128, false);
        }
        self.gru(&format!("{prefix}.torchGRU"), 5, 128, 128, true);
    }

    /// `nn.GRU(input, hidden, layers)`: per layer weight_ih, weight_hh, bias_ih, bias_hh, with
    /// the three gates (r, z, n) stacked along dim 0.
    fn gru(&mut self, prefix: &str, layers: usize, input: usize, hidden: usize, used: bool) {
        for l in 0..layers {
            let inp = if l == 0 { input } else { hidden };
            self.param(
                &format!("{prefix}.weight_ih_l{l}"),
                &[3 * hidden, inp],
                used,
            );
            self.param(
                &format!("{prefix}.weight_hh_l{l}"),
                &[3 * hidden, hidden],
                used,
            );
            self.param(&format!("{prefix}.bias_ih_l{l}"), &[3 * hidden], used);
            self.param(&format!("{prefix}.bias_hh_l{l}"), &[3 * hidden], used);
        }
    }

    /// The affinity MLP on 141-d object differences: Linear layers at the even indices of an
    /// `nn.Sequential`, activations in between.
    fn affinity(&mut self, prefix: &str) {
        let chans = [141, 564, 282, 70, 35, 1];
        for (i, w) in chans.windows(2).enumerate() {
            self.linear(&format!("{prefix}.{}", 2 * i), w[1], w[0], true);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn track4d_matches_appendix_a_totals() {
        let a = Architecture::track4d();
        assert_eq!(a.len(), 361);
        assert_eq!(a.parameter_count(), 1_816_031);
        assert_eq!(a.float_count(), 1_822_495);
        let bn_groups = a
            .params()
            .iter()
            .filter(|p| p.name.ends_with(".num_batches_tracked"))
            .count();
        assert_eq!(bn_groups, 49, "Appendix: 49 BatchNorms");
        assert_eq!(361 - 4 * bn_groups, 165);
        let i64s: Vec<_> = a
            .params()
            .iter()
            .filter(|p| p.dtype == DType::I64)
            .collect();
        assert_eq!(i64s.len(), 49);
        assert!(i64s.iter().all(|p| p.shape.is_empty()));
    }

    #[test]
    fn order_and_lookup() {
        let a = Architecture::track4d();
        assert_eq!(a.params()[0].name, "bin_score");
        assert!(a.params()[0].shape.is_empty());
        assert_eq!(a.params()[1].name, "pn_head.sa1.mlps.0.layer0.conv.weight");
        assert_eq!(a.params()[360].name, "affinity.affinity.8.bias");
        let p = a.get("fd_layer.mse.sa1.mlps.1.layer0.conv.weight").unwrap();
        assert_eq!(p.shape, vec![16, 517, 1, 1]);
        assert_eq!(a.position("pn_head.sa1.mlps.0.layer0.conv.weight"), Some(1));
        assert!(
            !a.get("fd_layer.pnnGru.convq.mlp_bns.0.weight")
                .unwrap()
                .used_in_forward
        );
        assert!(
            a.get("fd_layer.torchGRU.bias_hh_l4")
                .unwrap()
                .used_in_forward
        );
        assert!(a.get("nope").is_none());
    }

    #[test]
    fn duplicate_keys_are_refused() {
        let p = ParamSpec {
            name: "a".into(),
            shape: vec![1],
            dtype: DType::F32,
            kind: ParamKind::Parameter,
            used_in_forward: true,
        };
        let err = Architecture::new("t", vec![p.clone(), p]).unwrap_err();
        assert!(err.to_string().contains("key a listed twice"), "{err}");
    }
}
