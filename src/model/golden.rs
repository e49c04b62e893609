//! Golden forward sets (`tests/fixtures/ratrack-forward` layout): run the sequence through the
//! port and compare every captured tensor with the README's tolerances.

use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};

use super::capture::{CapData, Capture, Captured};
use super::error::{ModelError, Result};
use super::network::{NetState, RadarCloud, RatrackNet};

/// A golden set on disk.
pub struct GoldenSet {
    pub dir: PathBuf,
    pub frames: Vec<RadarCloud>,
    pub expected: HashMap<String, Tensor>,
    /// Step-level clusters (point indices per object) from `expected.json`, keyed by step k.
    pub clusters: Vec<(usize, Vec<Vec<usize>>)>,
    pub max_id_final: Option<i64>,
}

fn gerr(path: &Path, message: impl ToString) -> ModelError {
    ModelError::Golden {
        path: path.to_path_buf(),
        message: message.to_string(),
    }
}

fn load_st(path: &Path) -> Result<HashMap<String, Tensor>> {
    candle_core::safetensors::load(path, &Device::Cpu).map_err(|e| gerr(path, e))
}

impl GoldenSet {
    /// Reads `frames.safetensors`, `expected.safetensors`, `expected.json` and, when present,
    /// `expected_layers.safetensors`.
    pub fn load(dir: &Path) -> Result<Self> {
        let fpath = dir.join("frames.safetensors");
        let fr = load_st(&fpath)?;
        let mut frames = Vec::new();
        for k in 0.. {
            let (Some(x), Some(f)) = (
                fr.get(&format!("frame{k}.xyz")),
                fr.get(&format!("frame{k}.feat")),
            ) else {
                break;
            };
            let x: Vec<Vec<f32>> = x
                .to_dtype(DType::F32)?
                .to_vec2()
                .map_err(|e| gerr(&fpath, e))?;
            let f: Vec<Vec<f32>> = f
                .to_dtype(DType::F32)?
                .to_vec2()
                .map_err(|e| gerr(&fpath, e))?;
            if x.len() != f.len()
                || x.iter().any(|r| r.len() != 3)
                || f.iter().any(|r| r.len() != 2)
            {
                return Err(gerr(&fpath, format!("frame{k}: xyz/feat shapes disagree")));
            }
            frames.push(RadarCloud {
                xyz: x.iter().map(|r| [r[0], r[1], r[2]]).collect(),
                feat: f.iter().map(|r| [r[0], r[1]]).collect(),
                v_comp: Vec::new(),
            });
        }
        if frames.len() < 2 {
            return Err(gerr(&fpath, "needs at least two frames"));
        }
        let mut expected = load_st(&dir.join("expected.safetensors"))?;
        let lpath = dir.join("expected_layers.safetensors");
        if lpath.exists() {
            expected.extend(load_st(&lpath)?);
        }
        let jpath = dir.join("expected.json");
        let mut clusters = Vec::new();
        let mut max_id_final = None;
        if jpath.exists() {
            let text = std::fs::read_to_string(&jpath).map_err(|e| gerr(&jpath, e))?;
            // Python's json writes the non-standard Infinity/NaN (in the margins block).
            let text = text
                .replace("-Infinity", "null")
                .replace("Infinity", "null")
                .replace("NaN", "null");
            let j: serde_json::Value = serde_json::from_str(&text).map_err(|e| gerr(&jpath, e))?;
            max_id_final = j.get("max_id_final").and_then(|v| v.as_i64());
            for (i, s) in j
                .get("steps")
                .and_then(|s| s.as_array())
                .into_iter()
                .flatten()
                .enumerate()
            {
                let k = s
                    .get("frame")
                    .and_then(|v| v.as_u64())
                    .map_or(i + 1, |v| v as usize);
                let c: Vec<Vec<usize>> = s
                    .get("clusters")
                    .and_then(|c| c.as_array())
                    .ok_or_else(|| gerr(&jpath, format!("steps[{i}] has no clusters")))?
                    .iter()
                    .map(|m| {
                        m.as_array()
                            .map(|a| {
                                a.iter()
                                    .filter_map(|x| x.as_u64().map(|x| x as usize))
                                    .collect()
                            })
                            .unwrap_or_default()
                    })
                    .collect();
                clusters.push((k, c));
            }
        }
        Ok(Self {
            dir: dir.to_path_buf(),
            frames,
            expected,
            clusters,
            max_id_final,
        })
    }

    /// Run the sequence as the original eval loop does: steps k = 1.. with pc1 = frame k,
    /// pc2 = frame k−1, the GRU state and previous objects carried over.
    pub fn run(&self, net: &RatrackNet) -> Result<GoldenRun> {
        let mut state = NetState::new(&net.options);
        let mut cap = Capture::new(true);
        let mut clusters = Vec::new();
        for k in 1..self.frames.len() {
            let out = net.step(
                &mut state,
                &self.frames[k],
                &self.frames[k - 1],
                Some((&mut cap, k)),
            )?;
            clusters.push((k, out.clusters));
        }
        Ok(GoldenRun {
            capture: cap,
            clusters,
            max_id: state.max_id(),
        })
    }
}

/// The port's outputs over a golden sequence.
pub struct GoldenRun {
    pub capture: Capture,
    pub clusters: Vec<(usize, Vec<Vec<usize>>)>,
    pub max_id: i64,
}

/// How a tensor is compared.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Rule {
    /// Integers, equal element for element.
    Exact,
    /// Integer rows compared as sorted sets.
    RowSets,
    /// `max|port − golden| ≤ tol · max|golden|`.
    Relative(f64),
    /// `max|port − golden| ≤ tol`.
    Absolute(f64),
}

/// The README's tolerance for a tensor name (`frame{k}.<name>`).
pub fn rule_for(name: &str) -> Rule {
    let base = name.split_once('.').map_or(name, |(_, b)| b);
    match base {
        "fps_sa1" | "fps_sa2" | "fps_sa3" | "moving_idx" | "dbscan_labels" | "indices1"
        | "track_ids" | "max_id" => Rule::Exact,
        "knn_p2p" | "knn_self" => Rule::RowSets,
        "cls" => Rule::Absolute(1e-4),
        "aff_mat" | "confs" => Rule::Absolute(1e-5),
        "sinkhorn" => Rule::Absolute(1e-4),
        "pc1_warp" => Rule::Absolute(1e-5),
        _ => Rule::Relative(1e-4),
    }
}

/// One row of the parity table.
#[derive(Clone, Debug)]
pub struct Row {
    pub name: String,
    pub rule: Rule,
    /// Max |Δ| (float) or number of mismatching elements/rows (integer rules).
    pub error: f64,
    /// The error scaled as the rule compares it (`error / max|golden|` for relative).
    pub scaled: f64,
    pub pass: bool,
    pub note: String,
}

fn golden_values(t: &Tensor) -> Result<(Vec<f64>, bool)> {
    let is_int = matches!(t.dtype(), DType::I64 | DType::U32 | DType::U8);
    let v: Vec<f64> = t.to_dtype(DType::F64)?.flatten_all()?.to_vec1()?;
    Ok((v, is_int))
}

fn compare_one(name: &str, golden: &Tensor, got: Option<&Captured>) -> Result<Row> {
    let rule = rule_for(name);
    let mut row = Row {
        name: name.to_string(),
        rule,
        error: f64::INFINITY,
        scaled: f64::INFINITY,
        pass: false,
        note: String::new(),
    };
    let Some(got) = got else {
        row.note = "not produced by the port".into();
        return Ok(row);
    };
    if got.shape != golden.dims() {
        row.note = format!("shape {:?}, golden {:?}", got.shape, golden.dims());
        return Ok(row);
    }
    let (g, _) = golden_values(golden)?;
    let p: Vec<f64> = match &got.data {
        CapData::F32(v) => v.iter().map(|&x| x as f64).collect(),
        CapData::I64(v) => v.iter().map(|&x| x as f64).collect(),
    };
    match rule {
        Rule::Exact => {
            let bad = g.iter().zip(&p).filter(|(a, b)| a != b).count();
            row.error = bad as f64;
            row.scaled = bad as f64;
            row.pass = bad == 0;
        }
        Rule::RowSets => {
            let w = *golden.dims().last().unwrap_or(&1);
            let bad = g
                .chunks(w.max(1))
                .zip(p.chunks(w.max(1)))
                .filter(|(a, b)| {
                    let mut a = a.to_vec();
                    let mut b = b.to_vec();
                    a.sort_by(f64::total_cmp);
                    b.sort_by(f64::total_cmp);
                    a != b
                })
                .count();
            row.error = bad as f64;
            row.scaled = bad as f64;
            row.pass = bad == 0;
        }
        Rule::Relative(tol) | Rule::Absolute(tol) => {
            let err = g
                .iter()
                .zip(&p)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            let err = if g.iter().zip(&p).any(|(a, b)| a.is_nan() != b.is_nan()) {
                f64::INFINITY
            } else {
                err
            };
            let scale = if matches!(rule, Rule::Relative(_)) {
                g.iter()
                    .map(|a| a.abs())
                    .fold(0.0, f64::max)
                    .max(f64::MIN_POSITIVE)
            } else {
                1.0
            };
            row.error = err;
            row.scaled = err / scale;
            row.pass = row.scaled <= tol;
        }
    }
    Ok(row)
}

/// Compare every tensor of the golden set, plus the cluster lists and the final `max_id`.
pub fn compare(set: &GoldenSet, run: &GoldenRun) -> Result<Vec<Row>> {
    let mut names: Vec<&String> = set.expected.keys().collect();
    names.sort_by_key(|n| {
        let (f, b) = n.split_once('.').unwrap_or((n, ""));
        (
            f.trim_start_matches("frame")
                .parse::<usize>()
                .unwrap_or(usize::MAX),
            b.to_string(),
        )
    });
    let mut rows = Vec::new();
    for name in names {
        rows.push(compare_one(
            name,
            &set.expected[name],
            run.capture.tensors.get(name),
        )?);
    }
    for (k, want) in &set.clusters {
        let got = run.clusters.iter().find(|(kk, _)| kk == k).map(|(_, c)| c);
        let pass = got == Some(want);
        rows.push(Row {
            name: format!("frame{k}.clusters (expected.json)"),
            rule: Rule::Exact,
            error: if pass { 0.0 } else { 1.0 },
            scaled: if pass { 0.0 } else { 1.0 },
            pass,
            note: if pass {
                String::new()
            } else {
                format!("got {got:?}")
            },
        });
    }
    if let Some(want) = set.max_id_final {
        let pass = run.max_id == want;
        rows.push(Row {
            name: "max_id_final (expected.json)".into(),
            rule: Rule::Exact,
            error: (run.max_id - want).abs() as f64,
            scaled: (run.max_id - want).abs() as f64,
            pass,
            note: String::new(),
        });
    }
    Ok(rows)
}

/// A fixed-width table of the rows.
pub fn format_table(rows: &[Row]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<34} {:<14} {:>12} {:>12}  result",
        "tensor", "rule", "max |Δ|", "scaled"
    );
    for r in rows {
        let rule = match r.rule {
            Rule::Exact => "exact".to_string(),
            Rule::RowSets => "row sets".to_string(),
            Rule::Relative(t) => format!("rel {t:.0e}"),
            Rule::Absolute(t) => format!("abs {t:.0e}"),
        };
        let _ = writeln!(
            s,
            "{:<34} {:<14} {:>12.3e} {:>12.3e}  {}{}",
            r.name,
            rule,
            r.error,
            r.scaled,
            if r.pass { "ok" } else { "FAIL" },
            if r.note.is_empty() {
                String::new()
            } else {
                format!(" ({})", r.note)
            }
        );
    }
    s
}

/// The golden forward set in the repository: `<manifest>/tests/fixtures/ratrack-forward`.
pub fn default_golden_dir(manifest_dir: &Path) -> PathBuf {
    manifest_dir.join("tests/fixtures/ratrack-forward")
}
