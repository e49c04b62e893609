//! The differentiable network in eval mode (BatchNorm on running statistics) equals the fast
//! inference path: the forward golden frames (`tests/fixtures/ratrack-forward`) through both,
//! every output within 1e-5 relative (max |Δ| / max |ref| per tensor), in both arithmetics
//! and with the `after-norm` temporal feature (inference: the GRU columns of the flow head's
//! first layer kept out of the BatchNorm fold).

#![cfg(feature = "candle")]

use std::path::PathBuf;

use candle_core::{DType, Device};
use ratrack::model::capture::{CapData, Capture};
use ratrack::model::{
    AffinityCentroid, NetOptions, NetState, RadarCloud, RatrackNet, TemporalFeature,
};
use ratrack::train::ops::values;
use ratrack::train::step::{train_step, StepConfig, StepGt, TrackState};
use ratrack::train::{Arithmetic, Pass, TrainNet};

fn frames(dir: &std::path::Path) -> Vec<RadarCloud> {
    let fr = candle_core::safetensors::load(dir.join("frames.safetensors"), &Device::Cpu).unwrap();
    let mut out = Vec::new();
    for k in 0.. {
        let (Some(x), Some(f)) = (
            fr.get(&format!("frame{k}.xyz")),
            fr.get(&format!("frame{k}.feat")),
        ) else {
            break;
        };
        let x: Vec<Vec<f32>> = x.to_dtype(DType::F32).unwrap().to_vec2().unwrap();
        let f: Vec<Vec<f32>> = f.to_dtype(DType::F32).unwrap().to_vec2().unwrap();
        out.push(RadarCloud {
            xyz: x.iter().map(|r| [r[0], r[1], r[2]]).collect(),
            feat: f.iter().map(|r| [r[0], r[1]]).collect(),
            v_comp: Vec::new(),
        });
    }
    out
}

fn rel(got: &[f32], want: &[f32]) -> f64 {
    assert_eq!(got.len(), want.len());
    let m = want.iter().fold(0f64, |a, &b| a.max(b.abs() as f64));
    let d = got
        .iter()
        .zip(want)
        .fold(0f64, |a, (&x, &y)| a.max((x - y).abs() as f64));
    d / m.max(f64::MIN_POSITIVE)
}

fn f32s(cap: &Capture, name: &str) -> Vec<f32> {
    match &cap.tensors[name].data {
        CapData::F32(v) => v.clone(),
        CapData::I64(_) => panic!("{name} is an index tensor"),
    }
}

/// `(N, C)` row-major → `(C, N)` as the capture stores it.
fn channels_first(v: &[f32], n: usize) -> Vec<f32> {
    let c = v.len() / n;
    (0..c)
        .flat_map(|ch| (0..n).map(move |i| v[i * c + ch]))
        .collect()
}

#[test]
fn eval_mode_equals_the_inference_path() {
    let flows = [
        (Arithmetic::Golden, TemporalFeature::Original),
        (Arithmetic::Fast, TemporalFeature::Original),
        (Arithmetic::Fast, TemporalFeature::AfterNorm),
    ]
    .map(|(a, t)| {
        println!("== {a:?} arithmetic, {t:?} temporal feature");
        check_eval_mode(a, t)
    });
    // The variant changes what the flow head computes (the GRU state is not zero after the
    // first frame), and the two arithmetics do not.
    assert_eq!(flows[0].len(), flows[2].len());
    assert!(rel(&flows[1], &flows[0]) <= 1e-5);
    assert!(
        rel(&flows[2], &flows[0]) > 1e-3,
        "after-norm gave the original's flow"
    );
}

/// Every frame pair through both paths; returns the flows (concatenated).
fn check_eval_mode(arithmetic: Arithmetic, temporal: TemporalFeature) -> Vec<f32> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/ratrack-forward");
    let weights = dir.join("weights.t7");
    let fr = frames(&dir);
    assert!(fr.len() >= 3);
    let options = NetOptions {
        temporal,
        ..NetOptions::default()
    };
    let net = RatrackNet::from_weights(&weights, options).unwrap();
    let mut state = NetState::new(&net.options);
    let mut tnet = TrainNet::load(&weights).unwrap();
    tnet.arithmetic = arithmetic;
    tnet.temporal = temporal;
    let before: Vec<_> = tnet.bn.clone();
    let mut flows = Vec::new();
    let mut h = vec![0f32; 5 * 128];
    let mut worst = 0f64;
    for k in 1..fr.len() {
        let mut cap = Capture::new(false);
        net.step(&mut state, &fr[k], &fr[k - 1], Some((&mut cap, k)))
            .unwrap();
        let out = {
            let mut pass = Pass::new(&mut tnet, false);
            pass.forward(&fr[k], &fr[k - 1], &h).unwrap()
        };
        h = out.h_out.clone();
        let n = fr[k].len();
        flows.extend(values(&out.flow).unwrap());
        for (name, got) in [
            ("l0", channels_first(&values(&out.l0).unwrap(), n)),
            (
                "cor_features",
                channels_first(&values(&out.cor).unwrap(), n),
            ),
            (
                "cls_conv2",
                channels_first(&values(&out.cls_conv2).unwrap(), n),
            ),
            ("cls", values(&out.cls).unwrap()),
            (
                "prop_features",
                channels_first(&values(&out.prop).unwrap(), n),
            ),
            ("h", out.h_out.clone()),
            ("flow", channels_first(&values(&out.flow).unwrap(), n)),
        ] {
            let r = rel(&got, &f32s(&cap, &format!("frame{k}.{name}")));
            println!("frame {k} {name:<14} rel {r:.2e}");
            assert!(
                r <= 1e-5,
                "frame {k} {name}: relative deviation {r:.3e} > 1e-5"
            );
            worst = worst.max(r);
        }
    }
    println!("worst relative deviation {worst:.2e}");
    assert_eq!(
        tnet.bn, before,
        "eval mode must not touch the running statistics"
    );
    flows
}

/// The training step in eval mode and the inference path give the same affinities under both
/// affinity centroids (`[model] affinity_centroid`), and `warped` gives other ones than the
/// original's `current`.
#[test]
fn affinity_centroid_is_the_same_in_training_and_inference() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/ratrack-forward");
    let weights = dir.join("weights.t7");
    let fr = frames(&dir);
    let affinities = [AffinityCentroid::Current, AffinityCentroid::Warped].map(|centroid| {
        let options = NetOptions {
            affinity_centroid: centroid,
            ..NetOptions::default()
        };
        let net = RatrackNet::from_weights(&weights, options).unwrap();
        let mut state = NetState::new(&net.options);
        let mut tnet = TrainNet::load(&weights).unwrap();
        tnet.arithmetic = Arithmetic::Fast;
        let cfg = StepConfig {
            affinity_centroid: centroid,
            ..StepConfig::default()
        };
        let mut track = TrackState::default();
        let mut all = Vec::new();
        for k in 1..fr.len() {
            let mut cap = Capture::new(false);
            net.step(&mut state, &fr[k], &fr[k - 1], Some((&mut cap, k)))
                .unwrap();
            let n = fr[k].len();
            let gt = StepGt {
                moving: vec![false; n],
                flow_target: vec![[0.0; 3]; n],
                objects: Vec::new(),
            };
            let res = {
                let mut pass = Pass::new(&mut tnet, false);
                train_step(&mut pass, &mut track, &fr[k], &fr[k - 1], &gt, &cfg).unwrap()
            };
            let want = cap
                .tensors
                .contains_key(&format!("frame{k}.aff_mat"))
                .then(|| f32s(&cap, &format!("frame{k}.aff_mat")));
            match (res.aff_list, want) {
                (Some(got), Some(want)) => {
                    let r = rel(&got, &want);
                    println!(
                        "{centroid:?} frame {k}: {} affinities, rel {r:.2e}",
                        got.len()
                    );
                    assert!(
                        r <= 1e-5,
                        "{centroid:?} frame {k}: relative deviation {r:.3e}"
                    );
                    all.extend(got);
                }
                (None, None) => {}
                (got, want) => panic!(
                    "{centroid:?} frame {k}: training has affinities {}, inference {}",
                    got.is_some(),
                    want.is_some()
                ),
            }
        }
        all
    });
    assert!(
        !affinities[0].is_empty(),
        "no frame with previous and current objects"
    );
    assert_eq!(affinities[0].len(), affinities[1].len());
    assert!(
        rel(&affinities[1], &affinities[0]) > 1e-3,
        "warped gave the original's affinities"
    );
}
