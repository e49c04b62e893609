//! Sensor models: the radar scan of a frame (visible surfaces, range-dependent density,
//! occlusion, noise, RCS by class, clutter, multipath ghosts, Doppler with
//! `v_r − v_r_compensated = −û·v_ego`) and the camera-FOV labels with projected 2D boxes.

use std::f64::consts::PI;

use nalgebra::Vector3;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::world::{gauss, poisson, Class, EgoState, Object, World};
use crate::dataset::geometry::{transform_point, wrap_angle};
use crate::dataset::{Calib, ObjectLabel, RadarBox, RadarPoint};

/// Radar field of view.
pub const MAX_AZIMUTH: f64 = 60.0 * PI / 180.0;
pub const MAX_ELEVATION: f64 = 15.0 * PI / 180.0;
pub const MIN_RANGE: f64 = 1.6;
pub const MAX_RANGE: f64 = 100.0;
/// Camera (annotation) field of view and range.
pub const CAMERA_HALF_FOV: f64 = 32.0 * PI / 180.0;
pub const LABEL_RANGE: f64 = 50.0;
/// Image size (px) the 2D boxes are clipped to: VoD's.
pub const IMAGE_W: f64 = crate::dataset::VOD_IMAGE_SIZE[0];
pub const IMAGE_H: f64 = crate::dataset::VOD_IMAGE_SIZE[1];

/// Fixed sensor geometry derived from the calibration.
pub struct Rig {
    pub calib: Calib,
    /// Radar height above the ground (m).
    pub radar_height: f64,
    /// LiDAR origin in the radar frame.
    pub lidar_in_radar: Vector3<f64>,
}

impl Rig {
    /// Camera height 1.2994 m (VoD's planar poses), the radar below it by the calib offset.
    pub fn new(calib: Calib) -> Self {
        let cam_in_radar = calib.t_radar_camera().fixed_view::<3, 1>(0, 3).into_owned();
        // The LiDAR origin seen from the radar is the translation of t_radar_lidar.
        let lidar_in_radar = calib
            .t_radar_lidar()
            .map(|t| t.fixed_view::<3, 1>(0, 3).into_owned())
            .unwrap_or_else(|| Vector3::new(-2.514, -0.061, 1.153));
        Self {
            radar_height: 1.2994 - cam_in_radar.z,
            lidar_in_radar,
            calib,
        }
    }
}

/// Per-class radar behaviour: points at 8 m, RCS mean/σ (dBsm), extra Doppler spread (m/s).
fn class_radar(c: Class) -> (f64, f64, f64, f64) {
    match c {
        Class::Car => (16.0, 3.0, 6.0, 0.10),
        Class::Truck => (26.0, 9.0, 6.0, 0.10),
        Class::Cyclist => (9.0, -4.0, 5.0, 0.25),
        Class::Pedestrian => (7.0, -9.0, 4.0, 0.35),
        Class::Bicycle => (4.0, -7.0, 4.0, 0.05),
    }
}

/// The radar behaviour of a `rider`: a person on a bicycle reflects like a pedestrian.
fn rider_radar() -> (f64, f64, f64, f64) {
    class_radar(Class::Pedestrian)
}

/// An object placed in the radar frame of one frame.
struct Placed<'a> {
    obj: &'a Object,
    bx: RadarBox,
    /// Velocity in radar axes (world velocity, not relative).
    vel: [f64; 2],
    speed: f64,
    az: (f64, f64),
    rmin: f64,
    top: f64,
}

fn to_radar(e: &EgoState, x: f64, y: f64) -> (f64, f64) {
    let (s, c) = e.yaw.sin_cos();
    let (dx, dy) = (x - e.x, y - e.y);
    (c * dx + s * dy, -s * dx + c * dy)
}

fn place<'a>(rig: &Rig, e: &EgoState, obj: &'a Object, frame: usize) -> Option<Placed<'a>> {
    let st = obj.state(frame)?;
    let (rx, ry) = to_radar(e, st[0], st[1]);
    if rx < -10.0 || rx.hypot(ry) > MAX_RANGE + 10.0 {
        return None;
    }
    let [l, w, h] = obj.lwh;
    let bx = RadarBox {
        center: Vector3::new(rx, ry, h / 2.0 - rig.radar_height),
        lwh: [l, w, h],
        heading: wrap_angle(st[2] - e.yaw),
    };
    let (s, c) = e.yaw.sin_cos();
    let vel = [c * st[3] + s * st[4], -s * st[3] + c * st[4]];
    let corners = bx.corners();
    let mut az = (f64::INFINITY, f64::NEG_INFINITY);
    let mut rmin = f64::INFINITY;
    for p in &corners[..4] {
        if p.x > 0.05 {
            let a = p.y.atan2(p.x);
            az = (az.0.min(a), az.1.max(a));
        }
        rmin = rmin.min(p.x.hypot(p.y));
    }
    Some(Placed {
        obj,
        bx,
        vel,
        speed: st[3].hypot(st[4]),
        az,
        rmin,
        top: h - rig.radar_height,
    })
}

/// The box of a Cyclist's rider: on the bike, slightly behind its centre, from the ground to
/// the rider's height; it overlaps the Cyclist box (which includes the rider), as in VoD.
fn rider_box(rig: &Rig, o: &Placed) -> Option<(i64, RadarBox)> {
    let (rid, [rl, rw, rh]) = o.obj.rider?;
    let back = o.bx.to_radar(&Vector3::new(-0.1, 0.0, 0.0)) - o.bx.center;
    let bx = RadarBox {
        center: Vector3::new(
            o.bx.center.x + back.x,
            o.bx.center.y + back.y,
            rh / 2.0 - rig.radar_height,
        ),
        lwh: [rl, rw, rh],
        heading: o.bx.heading,
    };
    Some((rid, bx))
}

fn occluded(placed: &[Placed], me: usize, p: &Vector3<f64>) -> bool {
    let r = p.x.hypot(p.y);
    let a = p.y.atan2(p.x);
    placed.iter().enumerate().any(|(j, o)| {
        j != me && a >= o.az.0 && a <= o.az.1 && o.rmin < r - 0.3 && p.z * (o.rmin / r) < o.top
    })
}

fn in_fov(p: &Vector3<f64>) -> bool {
    let r = p.norm();
    let rxy = p.x.hypot(p.y);
    p.x > 0.0
        && (MIN_RANGE..=MAX_RANGE).contains(&r)
        && p.y.atan2(p.x).abs() <= MAX_AZIMUTH
        && p.z.atan2(rxy).abs() <= MAX_ELEVATION
}

/// A point before it becomes a record: position, absolute radial velocity, RCS.
struct Raw {
    p: Vector3<f64>,
    v_comp: f64,
    rcs: f64,
    /// Clutter may be thinned to keep the scan within the point budget; object points never.
    clutter: bool,
}

fn radial(p: &Vector3<f64>, v: [f64; 2]) -> f64 {
    let n = p.norm();
    if n < 1e-9 {
        0.0
    } else {
        (p.x * v[0] + p.y * v[1]) / n
    }
}

/// Sample points on the visible vertical faces of a box, clamped just inside it.
fn sample_object(rng: &mut ChaCha8Rng, o: &Placed, n: usize, out: &mut Vec<Vector3<f64>>) {
    let [l, w, h] = o.bx.lwh;
    // (normal in box coordinates, face area)
    let faces = [
        ([1.0, 0.0], w * h),
        ([-1.0, 0.0], w * h),
        ([0.0, 1.0], l * h),
        ([0.0, -1.0], l * h),
    ];
    let mut weights = [0.0; 4];
    let (s, c) = o.bx.heading.sin_cos();
    for (k, (nl, area)) in faces.iter().enumerate() {
        let n = [c * nl[0] - s * nl[1], s * nl[0] + c * nl[1]];
        let fc = [
            o.bx.center.x + n[0] * (l / 2.0 * nl[0].abs() + w / 2.0 * nl[1].abs()),
            o.bx.center.y + n[1] * (l / 2.0 * nl[0].abs() + w / 2.0 * nl[1].abs()),
        ];
        let d = fc[0].hypot(fc[1]).max(1e-6);
        let facing = -(n[0] * fc[0] + n[1] * fc[1]) / d;
        weights[k] = if facing > 0.0 { area * facing } else { 0.0 };
    }
    let total: f64 = weights.iter().sum();
    if total <= 0.0 {
        return;
    }
    let (z_lo, z_hi) = match o.obj.class {
        Class::Car | Class::Truck => (0.1, 0.8),
        _ => (0.1, 0.95),
    };
    let m = 0.03;
    for _ in 0..n {
        let mut u = rng.random::<f64>() * total;
        let mut k = 0;
        while k < 3 && u > weights[k] {
            u -= weights[k];
            k += 1;
        }
        let nl = faces[k].0;
        let inset = rng.random::<f64>() * 0.15;
        let (mut x, mut y) = if nl[0] != 0.0 {
            (
                nl[0] * (l / 2.0) * (1.0 - inset),
                (rng.random::<f64>() - 0.5) * w,
            )
        } else {
            (
                (rng.random::<f64>() - 0.5) * l,
                nl[1] * (w / 2.0) * (1.0 - inset),
            )
        };
        let mut z = -h / 2.0 + h * (z_lo + (z_hi - z_lo) * rng.random::<f64>());
        x = (x + 0.04 * gauss(rng)).clamp(-l / 2.0 + m, l / 2.0 - m);
        y = (y + 0.04 * gauss(rng)).clamp(-w / 2.0 + m, w / 2.0 - m);
        z = (z + 0.06 * gauss(rng)).clamp(-h / 2.0 + m, h / 2.0 - m);
        out.push(o.bx.to_radar(&Vector3::new(x, y, z)));
    }
}

/// The radar scan of one frame (single scan, `time` = 0), in a shuffled order.
pub fn radar_scan(rng: &mut ChaCha8Rng, rig: &Rig, world: &World, frame: usize) -> Vec<RadarPoint> {
    let e = &world.ego[frame];
    let placed: Vec<Placed> = world
        .objects
        .iter()
        .filter_map(|o| place(rig, e, o, frame))
        .collect();
    let mut raw: Vec<Raw> = Vec::with_capacity(400);
    let mut pts = Vec::new();

    // Objects; a Cyclist's rider has returns of its own (sampled on the rider's box, which
    // lies inside the Cyclist's), so a rider box holds points as on real data.
    let riders: Vec<Option<Placed>> = placed
        .iter()
        .map(|o| rider_box(rig, o).map(|(_, bx)| Placed { bx, ..*o }))
        .collect();
    let sources = placed
        .iter()
        .enumerate()
        .map(|(i, o)| (i, o, class_radar(o.obj.class)));
    let rider_sources = riders
        .iter()
        .enumerate()
        .filter_map(|(i, r)| r.as_ref().map(|r| (i, r, rider_radar())));
    for (i, o, (base, rcs_mu, rcs_sd, dopp)) in sources.chain(rider_sources) {
        let r = o.bx.center.x.hypot(o.bx.center.y);
        if o.az.0 > MAX_AZIMUTH || o.az.1 < -MAX_AZIMUTH || r > MAX_RANGE {
            continue;
        }
        let lambda = base * (8.0 / r.max(4.0)).powf(0.9);
        pts.clear();
        let n = poisson(rng, lambda);
        sample_object(rng, o, n, &mut pts);
        for p in &pts {
            if !in_fov(p) || occluded(&placed, i, p) {
                continue;
            }
            let v_comp =
                radial(p, o.vel) + (0.05 + if o.speed > 0.3 { dopp } else { 0.0 }) * gauss(rng);
            let rcs = rcs_mu + rcs_sd * gauss(rng) - 4.0 * (r / 50.0);
            raw.push(Raw {
                p: *p,
                v_comp,
                rcs,
                clutter: false,
            });
            // Multipath ghost: the same return seen via a longer path, further out.
            if rng.random::<f64>() < 0.05 {
                let k = 1.4 + 0.6 * rng.random::<f64>();
                let a = p.y.atan2(p.x) + 0.01 * gauss(rng);
                let rr = p.x.hypot(p.y) * k;
                let g = Vector3::new(
                    rr * a.cos(),
                    rr * a.sin(),
                    p.z * (1.0 + 0.5 * rng.random::<f64>()),
                );
                if in_fov(&g) {
                    raw.push(Raw {
                        p: g,
                        v_comp: v_comp * (0.9 + 0.2 * rng.random::<f64>()),
                        rcs: -18.0 + 5.0 * gauss(rng),
                        clutter: false,
                    });
                }
            }
        }
    }

    // Static structures: facades and guard rails, thinned with range; poles.
    let (sn, cs) = e.yaw.sin_cos();
    for (line, (z0, z1), rcs_mu) in &world.structures.lines {
        for q in line {
            let (dx, dy) = (q[0] - e.x, q[1] - e.y);
            if dx.abs() > 110.0 || dy.abs() > 110.0 {
                continue;
            }
            let (x, y) = (cs * dx + sn * dy, -sn * dx + cs * dy);
            if x <= 1.0 {
                continue;
            }
            let r = x.hypot(y);
            if rng.random::<f64>() >= (8.0 / r).min(0.9) {
                continue;
            }
            let z = z0 + (z1 - z0) * rng.random::<f64>() - rig.radar_height;
            let p = Vector3::new(x + 0.05 * gauss(rng), y + 0.05 * gauss(rng), z);
            if in_fov(&p) && !occluded(&placed, usize::MAX, &p) {
                raw.push(Raw {
                    p,
                    v_comp: 0.05 * gauss(rng),
                    rcs: rcs_mu + 6.0 * gauss(rng),
                    clutter: true,
                });
            }
        }
    }
    for q in &world.structures.poles {
        let (dx, dy) = (q[0] - e.x, q[1] - e.y);
        let (x, y) = (cs * dx + sn * dy, -sn * dx + cs * dy);
        let r = x.hypot(y);
        if x <= 1.0 || r > MAX_RANGE {
            continue;
        }
        for _ in 0..poisson(rng, (25.0 / r).min(6.0)) {
            let p = Vector3::new(
                x + 0.04 * gauss(rng),
                y + 0.04 * gauss(rng),
                3.0 * rng.random::<f64>() - rig.radar_height,
            );
            if in_fov(&p) && !occluded(&placed, usize::MAX, &p) {
                raw.push(Raw {
                    p,
                    v_comp: 0.05 * gauss(rng),
                    rcs: 3.0 + 5.0 * gauss(rng),
                    clutter: true,
                });
            }
        }
    }

    // Ground and diffuse clutter up to this scan's budget (some of it below the road surface,
    // as in the unfiltered VoD scans).
    let target = 170 + (rng.random::<f64>() * 170.0) as usize;
    let mut tries = 0;
    let mut n_ground = 0;
    while (raw.len() < target || n_ground < 10) && tries < 2000 {
        tries += 1;
        let a = (2.0 * rng.random::<f64>() - 1.0) * MAX_AZIMUTH;
        let r = 2.0 * 40f64.powf(rng.random::<f64>());
        let z = if rng.random::<f64>() < 0.1 {
            -rig.radar_height - 0.2 - 0.8 * rng.random::<f64>()
        } else {
            -rig.radar_height + 0.1 * gauss(rng)
        };
        let p = Vector3::new(r * a.cos(), r * a.sin(), z);
        if in_fov(&p) {
            raw.push(Raw {
                p,
                v_comp: 0.08 * gauss(rng),
                rcs: -20.0 + 6.0 * gauss(rng),
                clutter: true,
            });
            n_ground += 1;
        }
    }
    // Keep within 400 points by thinning clutter (never object points).
    while raw.len() > 400 {
        let idx: Vec<usize> = raw
            .iter()
            .enumerate()
            .filter(|(_, r)| r.clutter)
            .map(|(i, _)| i)
            .collect();
        if idx.is_empty() {
            break;
        }
        let k = idx[(rng.random::<f64>() * idx.len() as f64) as usize % idx.len()];
        raw.swap_remove(k);
    }
    // Shuffle (Fisher–Yates) so object points are not contiguous.
    for i in (1..raw.len()).rev() {
        let j = (rng.random::<f64>() * (i + 1) as f64) as usize % (i + 1);
        raw.swap(i, j);
    }
    let v_ego = [e.v_radar[0], e.v_radar[1]];
    raw.iter()
        .map(|r| {
            let x = r.p.x as f32;
            let y = r.p.y as f32;
            let z = r.p.z as f32;
            let v_comp = r.v_comp as f32;
            // v_r − v_r_comp = −û·v_ego, with û from the stored (f32) position.
            let q = Vector3::new(f64::from(x), f64::from(y), f64::from(z));
            let v_r = (f64::from(v_comp) - radial(&q, v_ego)) as f32;
            RadarPoint {
                x,
                y,
                z,
                rcs: r.rcs.clamp(-57.0, 51.0) as f32,
                v_r,
                v_r_compensated: v_comp,
                time: 0.0,
            }
        })
        .collect()
}

fn round(v: f64, decimals: i32) -> f64 {
    let k = 10f64.powi(decimals);
    let r = (v * k).round() / k;
    if r == 0.0 {
        0.0
    } else {
        r
    }
}

/// KITTI camera-frame box corners (x along l, y from 0 to −h, z along w, rotated by rot_y).
fn kitti_corners(loc: &Vector3<f64>, hwl: [f64; 3], rot_y: f64) -> [Vector3<f64>; 8] {
    let [h, w, l] = hwl;
    let xs = [
        l / 2.0,
        l / 2.0,
        -l / 2.0,
        -l / 2.0,
        l / 2.0,
        l / 2.0,
        -l / 2.0,
        -l / 2.0,
    ];
    let ys = [0.0, 0.0, 0.0, 0.0, -h, -h, -h, -h];
    let zs = [
        w / 2.0,
        -w / 2.0,
        -w / 2.0,
        w / 2.0,
        w / 2.0,
        -w / 2.0,
        -w / 2.0,
        w / 2.0,
    ];
    let (s, c) = rot_y.sin_cos();
    let mut out = [Vector3::zeros(); 8];
    for k in 0..8 {
        out[k] = Vector3::new(
            c * xs[k] + s * zs[k] + loc.x,
            ys[k] + loc.y,
            -s * xs[k] + c * zs[k] + loc.z,
        );
    }
    out
}

/// A label for a box when it is annotatable: in the camera FOV, ≤ 50 m from the LiDAR, in
/// front of the camera. `None` otherwise.
fn make_label(
    rig: &Rig,
    class: &str,
    bx: &RadarBox,
    moving: bool,
    track_id: i64,
    occluded: i32,
) -> Option<ObjectLabel> {
    let [l, w, h] = bx.lwh;
    if (bx.center - rig.lidar_in_radar).norm() > LABEL_RANGE {
        return None;
    }
    let bottom = bx.center - Vector3::new(0.0, 0.0, h / 2.0);
    let loc = transform_point(&rig.calib.t_camera_radar, &bottom);
    if loc.z < 1.0 || loc.x.atan2(loc.z).abs() > CAMERA_HALF_FOV {
        return None;
    }
    let location = [round(loc.x, 6), round(loc.y, 6), round(loc.z, 6)];
    let rot_y = round(bx.rot_y(), 7);
    let hwl = [h, w, l];
    let loc = Vector3::new(location[0], location[1], location[2]);
    let corners = kitti_corners(&loc, hwl, rot_y);
    let mut bb = [
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    ];
    for c in &corners {
        if c.z < 0.1 {
            return None;
        }
        let [u, v] = rig.calib.project(c)?;
        bb = [bb[0].min(u), bb[1].min(v), bb[2].max(u), bb[3].max(v)];
    }
    let bbox = [
        round(bb[0].clamp(0.0, IMAGE_W - 1.0), 4),
        round(bb[1].clamp(0.0, IMAGE_H - 1.0), 4),
        round(bb[2].clamp(0.0, IMAGE_W - 1.0), 4),
        round(bb[3].clamp(0.0, IMAGE_H - 1.0), 4),
    ];
    if bbox[2] - bbox[0] < 1.0 || bbox[3] - bbox[1] < 1.0 {
        return None;
    }
    Some(ObjectLabel {
        class: class.to_string(),
        moving: Some(moving),
        track_id: Some(track_id),
        occluded,
        alpha: round(wrap_angle(rot_y - loc.x.atan2(loc.z)), 6),
        bbox,
        hwl,
        location,
        rot_y,
        score: Some(1.0),
    })
}

/// Share of an azimuth interval hidden behind nearer objects (16 samples).
fn occlusion_level(placed: &[Placed], me: usize) -> i32 {
    let o = &placed[me];
    if !o.az.0.is_finite() || !o.az.1.is_finite() {
        return 0;
    }
    let n = 16;
    let hidden = (0..n)
        .filter(|k| {
            let a = o.az.0 + (o.az.1 - o.az.0) * (*k as f64 + 0.5) / n as f64;
            placed
                .iter()
                .enumerate()
                .any(|(j, q)| j != me && a >= q.az.0 && a <= q.az.1 && q.rmin < o.rmin - 0.3)
        })
        .count() as f64
        / n as f64;
    if hidden < 0.1 {
        0
    } else if hidden <= 0.8 {
        1
    } else {
        2
    }
}

/// The labels of one frame, in track-id order (a Cyclist's `rider` follows it).
pub fn frame_labels(rig: &Rig, world: &World, frame: usize) -> Vec<ObjectLabel> {
    let e = &world.ego[frame];
    let placed: Vec<Placed> = world
        .objects
        .iter()
        .filter_map(|o| place(rig, e, o, frame))
        .collect();
    let mut out = Vec::new();
    for (i, o) in placed.iter().enumerate() {
        let moving = o.speed > 0.3;
        let occ = occlusion_level(&placed, i);
        let Some(label) = make_label(rig, o.obj.class.name(), &o.bx, moving, o.obj.track_id, occ)
        else {
            continue;
        };
        out.push(label);
        if let Some((rid, rb)) = rider_box(rig, o) {
            if let Some(r) = make_label(rig, "rider", &rb, moving, rid, occ) {
                out.push(r);
            }
        }
    }
    out
}
