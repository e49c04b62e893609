//! GT generation with the `ratrack2024` rules against the original's GT of every golden
//! training step (`tests/fixtures/ratrack-train`: `fop_pc1/2`, `gt_flow`, `pc1_compensated`,
//! `ego_motion`, the masks), read from the set's `vod/` tree through `ratrack::dataset`.

#![cfg(feature = "candle")]

use std::path::PathBuf;

use candle_core::{DType, Device};
use ratrack::dataset::{RadarVariant, VodRoot};
use ratrack::model::ops::Xyz;
use ratrack::train::labels::{ego_motion, pair_gt, GtRules, PairInputs};

#[test]
fn ratrack2024_rules_reproduce_the_original_gt() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/ratrack-train");
    let root = VodRoot::open(dir.join("vod")).unwrap();
    let text = std::fs::read_to_string(dir.join("train.json"))
        .unwrap()
        .replace("NaN", "null");
    let j: serde_json::Value = serde_json::from_str(&text).unwrap();
    let st = candle_core::safetensors::load(dir.join("train.safetensors"), &Device::Cpu).unwrap();
    let f64s = |k: &str| {
        st[k]
            .to_dtype(DType::F64)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f64>()
            .unwrap()
    };
    let i64s = |k: &str| {
        st[k]
            .to_dtype(DType::I64)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<i64>()
            .unwrap()
    };
    let rules = GtRules::Ratrack2024;
    let mut worst_flow = 0f64;
    let mut worst_comp = 0f64;
    for rec in j["steps"].as_array().unwrap() {
        let p = format!("s{}.step{}", rec["stage"], rec["step"]);
        let f1 = rec["pc1_frame"].as_u64().unwrap() as u32;
        let f2 = rec["pc2_frame"].as_u64().unwrap() as u32;
        let fr1 = root.load_frame(f1, RadarVariant::Single).unwrap();
        let fr2 = root.load_frame(f2, RadarVariant::Single).unwrap();
        let lb1 = root
            .load_frame(rules.label_frame_for_pc1(f1), RadarVariant::Single)
            .unwrap();
        let lb2 = root
            .load_frame(rules.label_frame_for_pc2(f1, f2), RadarVariant::Single)
            .unwrap();
        assert_eq!(rec["label_file_pc1"].as_u64().unwrap() as u32, lb1.id);
        assert_eq!(rec["label_file_pc2"].as_u64().unwrap() as u32, lb2.id);
        let xyz =
            |f: &ratrack::dataset::Frame| f.points.iter().map(|q| q.xyz()).collect::<Vec<Xyz>>();
        let (pc1, pc2) = (xyz(&fr1), xyz(&fr2));
        let t_ego = ego_motion(
            fr1.pose.as_ref().unwrap(),
            &fr1.calib,
            fr2.pose.as_ref().unwrap(),
            &fr2.calib,
            rules,
        );
        let want_ego = f64s(&format!("{p}.ego_motion"));
        for r in 0..4 {
            for c in 0..4 {
                assert!(
                    (t_ego[(r, c)] - want_ego[r * 4 + c]).abs() < 1e-6,
                    "{p} ego_motion[{r},{c}]"
                );
            }
        }
        let g = pair_gt(
            &PairInputs {
                pc1: &pc1,
                pc2: &pc2,
                labels1: lb1.labels.as_deref().unwrap(),
                calib_labels1: &lb1.calib,
                labels2: lb2.labels.as_deref().unwrap(),
                calib_labels2: &lb2.calib,
                t_ego,
            },
            rules,
            2,
        )
        .unwrap();
        // Boxes: centre, rotation, extent.
        for b in &g.boxes1 {
            let jb = &rec["fop_pc1"]["boxes"][b.id.to_string()];
            for i in 0..3 {
                assert!(
                    (b.geometry.center[i] - jb["center"][i].as_f64().unwrap()).abs() < 1e-6,
                    "{p} box {} centre",
                    b.id
                );
                assert!((b.geometry.lwh[i] - jb["extent"][i].as_f64().unwrap()).abs() < 1e-6);
                for k in 0..3 {
                    assert!(
                        (b.geometry.axes[(i, k)] - jb["R"][i][k].as_f64().unwrap()).abs() < 1e-6,
                        "{p} box {} R",
                        b.id
                    );
                }
            }
        }
        // Masks, per-point object ids, objects before and after the merge: exact.
        for (side, obj, key) in [("pc1", &g.obj1, "fop_pc1"), ("pc2", &g.obj2, "fop_pc2")] {
            let m: Vec<i64> = obj.moving.iter().map(|&b| b as i64).collect();
            assert_eq!(m, i64s(&format!("{p}.{side}.gt_cls")), "{p} {side} gt_cls");
            assert_eq!(
                obj.cls_obj_id,
                i64s(&format!("{p}.{side}.cls_obj_id")),
                "{p} {side} cls_obj_id"
            );
            let want_order: Vec<i64> = rec[key]["objs_in_box_order"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_i64().unwrap())
                .collect();
            assert_eq!(
                obj.objs_idx.iter().map(|o| o.0).collect::<Vec<_>>(),
                want_order,
                "{p} {side}"
            );
            for (id, idx) in &obj.objs_idx {
                let w: Vec<usize> = rec[key]["objs_idx"][id.to_string()]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|v| v.as_u64().unwrap() as usize)
                    .collect();
                assert_eq!(idx, &w, "{p} {side} objs_idx {id}");
            }
            let want_gt: Vec<(i64, Vec<usize>)> = rec[key]["gt_objects"]
                .as_array()
                .unwrap()
                .iter()
                .map(|id| {
                    let id = id.as_i64().unwrap();
                    let pts = rec[key]["gt_objects_point_indices"][id.to_string()]
                        .as_array()
                        .unwrap()
                        .iter()
                        .map(|v| v.as_u64().unwrap() as usize)
                        .collect();
                    (id, pts)
                })
                .collect();
            assert_eq!(obj.objects, want_gt, "{p} {side} gt_objects");
        }
        // Compensated positions and flow targets.
        let wc = f64s(&format!("{p}.pc1_compensated"));
        for (i, c) in g.compensated.iter().enumerate() {
            for k in 0..3 {
                worst_comp = worst_comp.max((c[k] - wc[i * 4 + k]).abs());
            }
        }
        let wf = f64s(&format!("{p}.gt_flow"));
        let n = pc1.len();
        for (i, t) in g.step.flow_target.iter().enumerate() {
            for k in 0..3 {
                worst_flow = worst_flow.max((t[k] - wf[k * n + i]).abs());
            }
        }
    }
    println!("worst |Δ| pc1_compensated {worst_comp:.2e} m, gt_flow {worst_flow:.2e} m");
    assert!(worst_comp <= 2e-5, "pc1_compensated {worst_comp:e}");
    assert!(worst_flow <= 2e-5, "gt_flow {worst_flow:e}");
}
