//! The classical tracker on scripted scenes: two objects crossing, an object missing for one
//! frame, an object splitting into two clusters. Frames are built point by point (static
//! clutter plus rigid objects with Doppler consistent with their motion), so the whole
//! pipeline runs: segmentation, DBSCAN, affinity, matching, track management.

use ratrack::dataset::RadarPoint;
use ratrack::tracker::classical::classical_tracker;
use ratrack::tracker::config::{ManagementMode, MatcherKind, TrackerConfig};
use ratrack::tracker::{FrameInput, FrameResult, Tracker};

const DT: f64 = 0.1;

/// A rigid object: centre at time t = c0 + v·t, 9 points on a 3×3 grid of ±`half` m.
#[derive(Clone, Copy)]
struct Obj {
    c0: [f64; 2],
    v: [f64; 2],
    half: f64,
}

impl Obj {
    fn centre(&self, frame: usize) -> [f64; 2] {
        let t = frame as f64 * DT;
        [self.c0[0] + self.v[0] * t, self.c0[1] + self.v[1] * t]
    }
    fn points(&self, frame: usize, out: &mut Vec<RadarPoint>) {
        let c = self.centre(frame);
        for a in [-1.0, 0.0, 1.0] {
            for b in [-1.0, 0.0, 1.0] {
                let (x, y) = (c[0] + a * self.half, c[1] + b * self.half);
                let r = (x * x + y * y).sqrt();
                // Static ego: v_r = v_r_compensated = û·v_object.
                let v_r = (x * self.v[0] + y * self.v[1]) / r;
                out.push(RadarPoint {
                    x: x as f32,
                    y: y as f32,
                    z: 0.0,
                    rcs: 5.0,
                    v_r: v_r as f32,
                    v_r_compensated: v_r as f32,
                    time: 0.0,
                });
            }
        }
    }
}

fn clutter(out: &mut Vec<RadarPoint>) {
    for i in 0..80 {
        let az = -0.9 + 1.8 * i as f64 / 79.0;
        let r = 8.0 + (i * 7 % 40) as f64;
        out.push(RadarPoint {
            x: (r * az.cos()) as f32,
            y: (r * az.sin()) as f32,
            z: 0.5,
            rcs: 0.0,
            v_r: 0.0,
            v_r_compensated: 0.0,
            time: 0.0,
        });
    }
}

/// Runs `frames` frames; `objs(frame)` lists the objects present in that frame.
fn run(cfg: TrackerConfig, frames: usize, objs: impl Fn(usize) -> Vec<Obj>) -> Vec<FrameResult> {
    let mut tr = classical_tracker(cfg);
    (0..frames)
        .map(|f| {
            let mut pts = Vec::new();
            clutter(&mut pts);
            for o in objs(f) {
                o.points(f, &mut pts);
            }
            let mut input = FrameInput::new(&pts);
            input.new_sequence = f == 0;
            input.dt_s = Some(DT);
            tr.process(&input).unwrap()
        })
        .collect()
}

/// The id of the track whose centroid is nearest to `c` (within 1 m).
fn id_near(r: &FrameResult, c: [f64; 2]) -> Option<u64> {
    r.tracks
        .iter()
        .map(|t| (t.id, (t.centroid[0] - c[0]).hypot(t.centroid[1] - c[1])))
        .filter(|(_, d)| *d < 1.0)
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(id, _)| id)
}

fn crossing(matcher: MatcherKind, mode: ManagementMode) {
    // A moves up-right, B down-right 4 m further out; their lateral paths cross at frame 10
    // (y = 0), 4 m apart in x, and both have a clear radial velocity.
    let a = Obj {
        c0: [14.0, -6.0],
        v: [4.0, 6.0],
        half: 0.3,
    };
    let b = Obj {
        c0: [18.0, 6.0],
        v: [4.0, -6.0],
        half: 0.3,
    };
    let mut cfg = TrackerConfig::default();
    cfg.association.matcher = matcher;
    cfg.management.mode = mode;
    let res = run(cfg, 20, |_| vec![a, b]);
    let ida: Vec<_> = res
        .iter()
        .enumerate()
        .map(|(f, r)| id_near(r, a.centre(f)))
        .collect();
    let idb: Vec<_> = res
        .iter()
        .enumerate()
        .map(|(f, r)| id_near(r, b.centre(f)))
        .collect();
    assert!(
        ida.iter().all(|x| x.is_some()) && idb.iter().all(|x| x.is_some()),
        "{ida:?} {idb:?}"
    );
    assert!(ida.iter().all(|x| *x == ida[0]), "A keeps one id: {ida:?}");
    assert!(idb.iter().all(|x| *x == idb[0]), "B keeps one id: {idb:?}");
    assert_ne!(ida[0], idb[0]);
}

#[test]
fn two_objects_crossing_keep_their_ids() {
    crossing(MatcherKind::Sinkhorn, ManagementMode::Coasting);
    crossing(MatcherKind::Hungarian, ManagementMode::Coasting);
    crossing(MatcherKind::Sinkhorn, ManagementMode::Ratrack);
}

#[test]
fn lateral_crossing_at_close_range_uses_the_prediction() {
    // Two objects moving laterally towards each other at 0.8 m per frame each, passing 2.6 m
    // apart in range: the nearest previous centroid is the wrong one for no frame only because
    // the prediction moves each track along its own velocity.
    let a = Obj {
        c0: [20.0, -4.0],
        v: [6.0, 8.0],
        half: 0.25,
    };
    let b = Obj {
        c0: [22.6, 4.0],
        v: [6.0, -8.0],
        half: 0.25,
    };
    let res = run(TrackerConfig::default(), 10, |_| vec![a, b]);
    let ida: Vec<_> = res
        .iter()
        .enumerate()
        .map(|(f, r)| id_near(r, a.centre(f)))
        .collect();
    let idb: Vec<_> = res
        .iter()
        .enumerate()
        .map(|(f, r)| id_near(r, b.centre(f)))
        .collect();
    assert!(ida.iter().all(|x| x.is_some() && *x == ida[0]), "{ida:?}");
    assert!(idb.iter().all(|x| x.is_some() && *x == idb[0]), "{idb:?}");
}

#[test]
fn object_missing_for_one_frame_keeps_its_id_when_coasting() {
    let a = Obj {
        c0: [15.0, 2.0],
        v: [5.0, 1.0],
        half: 0.3,
    };
    let present = |f: usize| if f == 5 { vec![] } else { vec![a] };
    let res = run(TrackerConfig::default(), 12, present);
    assert!(res[5].tracks.is_empty());
    assert_eq!(res[5].coasting.len(), 1, "the track coasts through the gap");
    let ids: Vec<_> = res
        .iter()
        .enumerate()
        .filter(|(f, _)| *f != 5)
        .map(|(f, r)| id_near(r, a.centre(f)))
        .collect();
    assert!(
        ids.iter().all(|x| x.is_some() && *x == ids[0]),
        "one id across the gap: {ids:?}"
    );
    // Confidence grows with age.
    let c = |f: usize| res[f].tracks[0].confidence;
    assert_eq!(c(0), 0.0);
    assert!(
        c(1) > 0.0 && c(4) > c(1) && c(11) > c(4),
        "{} {} {}",
        c(1),
        c(4),
        c(11)
    );

    // RaTrack's rules: the gap is an id switch (documented behaviour of the original).
    let res = run(TrackerConfig::ratrack_rules(), 12, present);
    let before = id_near(&res[4], a.centre(4)).unwrap();
    let after = id_near(&res[6], a.centre(6)).unwrap();
    assert_ne!(before, after);
}

#[test]
fn object_splitting_into_two_clusters() {
    // One object for 6 frames, then it separates into two parts (3.2 m apart, then drifting
    // further apart laterally, beyond the fragment-merge gap); the track continues on one
    // part and the other part gets a new id.
    let whole = Obj {
        c0: [15.0, 0.0],
        v: [5.0, 0.0],
        half: 0.4,
    };
    let part = Obj {
        c0: [15.0, 0.0],
        v: [5.0, 0.0],
        half: 0.2,
    };
    let split_at = 6;
    let res = run(TrackerConfig::default(), 14, |f| {
        if f < split_at {
            vec![whole]
        } else {
            let d = 1.6 + 0.6 * (f - split_at) as f64;
            let mut l = part;
            let mut r = part;
            let c = whole.centre(f);
            l.c0 = [c[0] - 5.0 * f as f64 * DT, d];
            r.c0 = [c[0] - 5.0 * f as f64 * DT, -d];
            vec![l, r]
        }
    });
    let id0 = res[0].tracks[0].id;
    for r in &res[..split_at] {
        assert_eq!(r.tracks.len(), 1);
        assert_eq!(r.tracks[0].id, id0);
    }
    for (f, r) in res.iter().enumerate().skip(split_at) {
        assert_eq!(
            r.clusters.len(),
            2,
            "frame {f}: two clusters after the split"
        );
        let ids: Vec<u64> = r.tracks.iter().map(|t| t.id).collect();
        assert_eq!(ids.len(), 2);
        assert!(
            ids.contains(&id0),
            "frame {f}: the original id continues on one part: {ids:?}"
        );
        assert_ne!(ids[0], ids[1]);
    }
    // The new part keeps one id from its birth on.
    let new_ids: std::collections::BTreeSet<u64> = res[split_at..]
        .iter()
        .flat_map(|r| r.tracks.iter().map(|t| t.id))
        .filter(|&i| i != id0)
        .collect();
    assert_eq!(new_ids.len(), 1, "{new_ids:?}");
}

#[test]
fn same_input_same_output() {
    let a = Obj {
        c0: [15.0, 2.0],
        v: [5.0, 1.0],
        half: 0.3,
    };
    let r1 = run(TrackerConfig::default(), 6, |_| vec![a]);
    let r2 = run(TrackerConfig::default(), 6, |_| vec![a]);
    assert_eq!(r1, r2);
}

/// An object whose centre is `c` and velocity `v` at frame `f` (for paths that are not one
/// straight line).
fn at(f: usize, c: [f64; 2], v: [f64; 2], half: f64) -> Obj {
    let t = f as f64 * DT;
    Obj {
        c0: [c[0] - v[0] * t, c[1] - v[1] * t],
        v,
        half,
    }
}

/// Two pedestrians walking away from the sensor at 1.4 m/s, 3 m apart; from frame 10 they
/// close in to 1 m (their nearest points 0.5 m apart: one DBSCAN cluster) and walk together
/// for 16 frames (longer than `max_age`), then part again.
fn pedestrians_merging(f: usize) -> Vec<Obj> {
    let ft = f as f64;
    let (y, vy) = match f {
        0..=9 => (1.5, 0.0),
        10..=17 => (1.5 - 0.125 * (ft - 9.0), -1.25),
        18..=33 => (0.5, 0.0),
        34..=41 => (0.5 + 0.125 * (ft - 33.0), 1.25),
        _ => (1.5, 0.0),
    };
    let x = 8.0 + 1.4 * ft * DT;
    vec![
        at(f, [x, y], [1.4, vy], 0.25),
        at(f, [x, -y], [1.4, -vy], 0.25),
    ]
}

fn ids_along(res: &[FrameResult], objs: impl Fn(usize) -> Vec<Obj>, k: usize) -> Vec<Option<u64>> {
    res.iter()
        .enumerate()
        .map(|(f, r)| id_near(r, objs(f)[k].centre(f)))
        .collect()
}

#[test]
fn merged_pedestrians_keep_both_ids_only_with_split_merged() {
    let frames = 50;
    let mut cfg = TrackerConfig::default();
    assert!(cfg.id_keeping.split_merged, "on by default");
    let res = run(cfg.clone(), frames, pedestrians_merging);
    // Both visible in every frame from the second on (tracks confirm at min_hits = 2) and
    // one id each, different ones.
    let a = ids_along(&res, pedestrians_merging, 0);
    let b = ids_along(&res, pedestrians_merging, 1);
    for (f, (x, y)) in a.iter().zip(&b).enumerate().skip(1) {
        assert!(x.is_some() && y.is_some(), "frame {f}: {a:?} {b:?}");
    }
    assert!(a[1..].iter().all(|x| *x == a[1]), "A keeps its id: {a:?}");
    assert!(b[1..].iter().all(|x| *x == b[1]), "B keeps its id: {b:?}");
    assert_ne!(a[1], b[1]);
    // While walking together they are one cluster for DBSCAN, two after the split.
    assert_eq!(res[25].clusters.len(), 2, "{:?}", res[25].clusters);

    // Without it: one cluster, one track for both, and one of them comes back with a new id.
    cfg.id_keeping.split_merged = false;
    let res = run(cfg, frames, pedestrians_merging);
    assert_eq!(res[25].clusters.len(), 1);
    assert_eq!(res[25].tracks.len(), 1);
    let before = [res[5].tracks[0].id, res[5].tracks[1].id];
    let after: Vec<u64> = res[frames - 1].tracks.iter().map(|t| t.id).collect();
    assert_eq!(after.len(), 2);
    assert!(
        after.iter().any(|id| !before.contains(id)),
        "an id switch without the split: {before:?} -> {after:?}"
    );
}

/// A cyclist crossing the beam 12 m ahead at 2 m/s: every point's Doppler stays below the
/// 0.3 m/s moving threshold while its centre is within 1.4 m of the x axis, 14 frames (more
/// than `max_age`).
fn beam_crossing(f: usize) -> Vec<Obj> {
    vec![at(f, [12.0, -6.0 + 0.2 * f as f64], [0.0, 2.0], 0.4)]
}

#[test]
fn an_object_crossing_the_beam_keeps_its_id_with_readmission() {
    let frames = 60;
    let mut cfg = TrackerConfig::default();
    assert!(!cfg.id_keeping.readmit_static, "off by default");
    cfg.id_keeping.readmit_static = true;
    let res = run(cfg.clone(), frames, beam_crossing);
    // The Doppler dropout is real: in the middle frame no point is moving for the segmenter.
    let mid = 30;
    assert!(
        res[mid].moving_score.iter().all(|&s| s < 0.5),
        "no Doppler at frame {mid}"
    );
    let ids = ids_along(&res, beam_crossing, 0);
    assert!(
        ids[1..].iter().all(|x| x.is_some() && *x == ids[1]),
        "one id through the dropout: {ids:?}"
    );
    // The re-admitted points are reported as the object's (and as moving).
    assert!(res[mid].tracks[0].points.len() >= 2);
    assert!(res[mid].tracks[0]
        .points
        .iter()
        .all(|&p| res[mid].moving[p]));

    // Without re-admission the track coasts, dies after max_age and comes back with a new id.
    let mut off = cfg;
    off.id_keeping.readmit_static = false;
    let res = run(off, frames, beam_crossing);
    assert!(res[mid].tracks.is_empty());
    let first = res[1].tracks[0].id;
    let last = res[frames - 1].tracks[0].id;
    assert_ne!(first, last, "an id switch without re-admission");
}
