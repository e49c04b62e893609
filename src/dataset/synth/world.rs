//! The simulated world of one clip: a road, the ego drive along it (cruise, turns, stops), and
//! the objects around it (traffic, cyclists, pedestrians, parked and standing objects, static
//! structures). Everything lives in a planar world frame with z = 0 on the ground.

use std::f64::consts::{FRAC_PI_2, PI};

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// Nominal frame period (VoD frames are LiDAR-led at about 10 Hz).
pub const DT: f64 = 0.1;
/// Road sample spacing (m).
const DS: f64 = 0.5;
/// The road starts this far behind the ego's start (m).
const ROAD_BACK: f64 = 150.0;
/// Lateral offsets (m, positive = left of the driving direction).
pub const LANE_EGO: f64 = -1.75;
pub const LANE_ONCOMING: f64 = 1.75;
pub const BIKE_LANE: f64 = 4.0;
pub const PARKING: f64 = 5.7;
pub const SIDEWALK: f64 = 7.5;
/// Radar ahead of the rear axle (m); the radar sits behind the front bumper.
pub const RADAR_AHEAD: f64 = 3.6;

pub fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    rng.sample::<f64, _>(StandardNormal)
}

/// A Poisson sample (Knuth's method; λ here is small). Written out so the stream of random
/// numbers, and with it the output bytes, does not depend on a distribution crate's internals.
pub fn poisson(rng: &mut ChaCha8Rng, lambda: f64) -> usize {
    if lambda <= 0.0 {
        return 0;
    }
    if lambda > 60.0 {
        return (lambda + lambda.sqrt() * gauss(rng)).round().max(0.0) as usize;
    }
    let l = (-lambda).exp();
    let mut k = 0;
    let mut p = 1.0;
    loop {
        p *= rng.random::<f64>();
        if p <= l {
            return k;
        }
        k += 1;
    }
}

fn uniform(rng: &mut ChaCha8Rng, a: f64, b: f64) -> f64 {
    a + (b - a) * rng.random::<f64>()
}

/// A road centre line sampled every 0.5 m of arc length, starting 150 m behind the ego start.
pub struct Road {
    x: Vec<f64>,
    y: Vec<f64>,
    h: Vec<f64>,
    kappa: Vec<f64>,
}

/// A point on the road: position, heading, curvature.
#[derive(Debug, Clone, Copy)]
pub struct RoadPoint {
    pub x: f64,
    pub y: f64,
    pub heading: f64,
    pub kappa: f64,
}

impl RoadPoint {
    /// The point `lat` metres to the left.
    pub fn offset(&self, lat: f64) -> (f64, f64) {
        (
            self.x - lat * self.heading.sin(),
            self.y + lat * self.heading.cos(),
        )
    }
}

impl Road {
    /// Straight stretches and curves (left and right, 20–90°) until `length` metres past s = 0.
    pub fn generate(rng: &mut ChaCha8Rng, length: f64) -> Self {
        let total = ROAD_BACK + length + 200.0;
        let n = (total / DS).ceil() as usize + 1;
        let mut road = Road {
            x: Vec::with_capacity(n),
            y: Vec::with_capacity(n),
            h: Vec::with_capacity(n),
            kappa: Vec::with_capacity(n),
        };
        let (mut x, mut y, mut h) = (0.0, 0.0, uniform(rng, -PI, PI));
        // Segment plan: (length, curvature). The first stretch covers the part behind the start.
        let mut plan: Vec<(f64, f64)> = vec![(ROAD_BACK + uniform(rng, 2.0, 8.0), 0.0)];
        let mut planned = plan[0].0;
        while planned < total {
            // The first curve comes early and is tight, so even a short clip turns.
            let first = plan.len() == 1;
            let straight = if first { 0.0 } else { uniform(rng, 15.0, 70.0) };
            let radius = if first {
                uniform(rng, 15.0, 25.0)
            } else {
                uniform(rng, 15.0, 40.0)
            };
            let angle = uniform(
                rng,
                if first { 35f64 } else { 20f64 }.to_radians(),
                FRAC_PI_2,
            ) * if rng.random::<bool>() { 1.0 } else { -1.0 };
            plan.push((straight, 0.0));
            plan.push((radius * angle.abs(), angle.signum() / radius));
            planned += straight + radius * angle.abs();
        }
        let mut seg = 0;
        let mut left = plan[0].0;
        let mut raw = Vec::with_capacity(n);
        for _ in 0..n {
            while left <= 0.0 && seg + 1 < plan.len() {
                seg += 1;
                left += plan[seg].0;
            }
            raw.push(plan[seg].1);
            left -= DS;
        }
        // Ease curvature in and out over ~8 m (a steering ramp, like a clothoid): a step in
        // curvature would make the radar, ahead of the rear axle, jump sideways.
        let half = 8;
        let mut acc = 0.0;
        let mut smooth = vec![0.0; n];
        for i in 0..n + half {
            if i < n {
                acc += raw[i];
            }
            if i > 2 * half {
                acc -= raw[i - 2 * half - 1];
            }
            if i >= half {
                smooth[i - half] = acc / (2 * half + 1) as f64;
            }
        }
        for k in smooth {
            road.x.push(x);
            road.y.push(y);
            road.h.push(h);
            road.kappa.push(k);
            // Integrate the heading at mid-step for a smooth arc.
            let hm = h + 0.5 * k * DS;
            x += DS * hm.cos();
            y += DS * hm.sin();
            h += k * DS;
        }
        road
    }

    /// The road at arc length `s` (linear interpolation; clamped at the ends).
    pub fn at(&self, s: f64) -> RoadPoint {
        let f = ((s + ROAD_BACK) / DS).clamp(0.0, (self.x.len() - 2) as f64);
        let i = f.floor() as usize;
        let t = f - i as f64;
        let lerp = |v: &[f64]| v[i] + t * (v[i + 1] - v[i]);
        RoadPoint {
            x: lerp(&self.x),
            y: lerp(&self.y),
            heading: lerp(&self.h),
            kappa: self.kappa[i],
        }
    }

    pub fn heading_at(&self, s: f64) -> f64 {
        self.at(s).heading
    }
}

/// The ego's drive: arc length and speed per frame, for frames −1..=n (one extra on each side
/// for central differences), and the stops.
pub struct EgoDrive {
    /// s[k] is frame k − 1.
    s: Vec<f64>,
    pub stops: Vec<Stop>,
}

/// A stop of the ego: frames (inclusive) during which it stands, and where.
#[derive(Debug, Clone, Copy)]
pub struct Stop {
    pub first: usize,
    pub last: usize,
    pub s: f64,
}

impl EgoDrive {
    /// Cruise at 4–11 m/s with speed changes; stop (brake, wait 3–6 s, go) about every 10–20 s,
    /// at least once in a clip of 100 frames or more.
    pub fn generate(rng: &mut ChaCha8Rng, frames: usize) -> Self {
        let total = frames + 2;
        let mut s = Vec::with_capacity(total);
        let mut stops = Vec::new();
        let mut pos = 0.0;
        let mut v = uniform(rng, 4.0, 9.0);
        let mut target = v;
        // Frame at which the next stop's braking starts.
        let first_stop = if frames >= 100 {
            (frames as f64 * uniform(rng, 0.12, 0.3)) as usize
        } else {
            usize::MAX
        };
        let mut next_brake = first_stop;
        let mut next_change = (uniform(rng, 3.0, 8.0) / DT) as usize;
        let mut hold_until: Option<usize> = None;
        let mut braking = false;
        let mut stop_start = 0;
        for k in 0..total {
            s.push(pos);
            if k >= next_change && !braking && hold_until.is_none() {
                target = uniform(rng, 4.0, 11.0);
                next_change = k + (uniform(rng, 3.0, 8.0) / DT) as usize;
            }
            if k == next_brake {
                braking = true;
            }
            let mut a = (target - v).clamp(-1.0, 1.2) / 1.0;
            if braking {
                a = -2.8;
                if v + a * DT <= 0.0 {
                    v = 0.0;
                    braking = false;
                    stop_start = k + 1;
                    hold_until = Some(k + 1 + (uniform(rng, 3.0, 6.0) / DT) as usize);
                    a = 0.0;
                }
            }
            if let Some(h) = hold_until {
                a = 0.0;
                v = 0.0;
                if k >= h {
                    hold_until = None;
                    // Frames of s are shifted by one (s[0] is frame −1).
                    stops.push(Stop {
                        first: stop_start.saturating_sub(1),
                        last: k.saturating_sub(1),
                        s: pos,
                    });
                    target = uniform(rng, 5.0, 10.0);
                    next_brake = k + (uniform(rng, 10.0, 20.0) / DT) as usize;
                }
            }
            v = (v + a * DT).max(0.0);
            pos += v * DT;
        }
        if let Some(h) = hold_until {
            stops.push(Stop {
                first: stop_start.saturating_sub(1),
                last: h.min(total - 1).saturating_sub(1),
                s: pos,
            });
        }
        Self { s, stops }
    }

    /// Arc length at frame `f` (0-based; −1 and n allowed).
    pub fn s(&self, f: i64) -> f64 {
        let k = (f + 1).clamp(0, self.s.len() as i64 - 1) as usize;
        self.s[k]
    }

    pub fn distance(&self) -> f64 {
        self.s.last().copied().unwrap_or(0.0)
    }
}

/// Planar ego state of the radar at one frame: world position, yaw, and velocity of the radar
/// in its own axes (x forward, y left).
#[derive(Debug, Clone, Copy)]
pub struct EgoState {
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
    pub v_radar: [f64; 2],
}

/// Radar pose at arc length `s` of the ego lane.
fn radar_at(road: &Road, s: f64) -> (f64, f64, f64) {
    let rp = road.at(s);
    let (ax, ay) = rp.offset(LANE_EGO);
    (
        ax + RADAR_AHEAD * rp.heading.cos(),
        ay + RADAR_AHEAD * rp.heading.sin(),
        rp.heading,
    )
}

pub fn ego_states(road: &Road, drive: &EgoDrive, frames: usize) -> Vec<EgoState> {
    (0..frames as i64)
        .map(|f| {
            let (x, y, yaw) = radar_at(road, drive.s(f));
            let (x0, y0, _) = radar_at(road, drive.s(f - 1));
            let (x1, y1, _) = radar_at(road, drive.s(f + 1));
            // Central difference of the radar position, rotated into the radar's axes.
            let (vx, vy) = ((x1 - x0) / (2.0 * DT), (y1 - y0) / (2.0 * DT));
            let (sn, cs) = yaw.sin_cos();
            EgoState {
                x,
                y,
                yaw,
                v_radar: [cs * vx + sn * vy, -sn * vx + cs * vy],
            }
        })
        .collect()
}

/// Object classes the generator writes (VoD class strings).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Class {
    Car,
    Truck,
    Cyclist,
    Pedestrian,
    Bicycle,
}

impl Class {
    pub fn name(self) -> &'static str {
        match self {
            Class::Car => "Car",
            Class::Truck => "truck",
            Class::Cyclist => "Cyclist",
            Class::Pedestrian => "Pedestrian",
            Class::Bicycle => "bicycle",
        }
    }

    /// Length, width, height (m), rounded to centimetres like the labels.
    fn dims(self, rng: &mut ChaCha8Rng) -> [f64; 3] {
        let r = |rng: &mut ChaCha8Rng, a: f64, b: f64| (uniform(rng, a, b) * 100.0).round() / 100.0;
        match self {
            Class::Car => [r(rng, 3.8, 4.8), r(rng, 1.7, 1.95), r(rng, 1.4, 1.7)],
            Class::Truck => [r(rng, 6.0, 9.0), r(rng, 2.3, 2.5), r(rng, 2.8, 3.5)],
            Class::Cyclist => [r(rng, 1.7, 1.9), r(rng, 0.6, 0.8), r(rng, 1.7, 1.9)],
            Class::Pedestrian => [r(rng, 0.5, 0.9), r(rng, 0.5, 0.7), r(rng, 1.5, 1.9)],
            Class::Bicycle => [r(rng, 1.7, 1.8), r(rng, 0.5, 0.6), r(rng, 1.0, 1.1)],
        }
    }
}

/// How an object moves.
#[derive(Debug, Clone, Copy)]
pub enum Motion {
    /// Fixed in the world.
    Fixed { x: f64, y: f64, yaw: f64 },
    /// Along the road at lateral offset `lat`: s(t) = s0 + dir·∫speed, optionally waiting
    /// (speed 0) during frames `wait`.
    /// `lane` (an index into the builder's lanes) makes it follow the lane's previous vehicle.
    AlongRoad {
        s0: f64,
        lat: f64,
        dir: f64,
        speed: f64,
        wait: Option<(usize, usize)>,
        lane: Option<usize>,
    },
    /// Across the road at arc length `s`: lateral position lat0 + dir·speed·(t − t0).
    Crossing {
        s: f64,
        lat0: f64,
        dir: f64,
        speed: f64,
    },
}

/// One object of the world, with its pose per frame of its life.
#[derive(Debug, Clone)]
pub struct Object {
    pub track_id: i64,
    pub class: Class,
    pub lwh: [f64; 3],
    /// The rider of a Cyclist: its own track id and box size; the box sits on the cyclist's.
    pub rider: Option<(i64, [f64; 3])>,
    /// First frame of life.
    pub first: usize,
    /// Per frame from `first`: world x, y, yaw, vx, vy.
    pub states: Vec<[f64; 5]>,
}

impl Object {
    pub fn state(&self, frame: usize) -> Option<&[f64; 5]> {
        frame
            .checked_sub(self.first)
            .and_then(|k| self.states.get(k))
    }
}

/// A facade or guard rail: points along it every 0.5 m (world xy), height range (z0, z1) above
/// the ground, RCS mean.
pub type StructureLine = (Vec<[f64; 2]>, (f64, f64), f64);

/// Static structures: wall / guard-rail polylines and poles.
pub struct Structures {
    pub lines: Vec<StructureLine>,
    pub poles: Vec<[f64; 2]>,
}

/// The whole simulated clip.
pub struct World {
    pub road: Road,
    pub ego: Vec<EgoState>,
    pub objects: Vec<Object>,
    pub structures: Structures,
}

struct Builder<'a> {
    rng: &'a mut ChaCha8Rng,
    road: &'a Road,
    frames: usize,
    next_id: i64,
    objects: Vec<Object>,
    /// Per vehicle lane: the last vehicle's first frame and arc length per frame.
    lanes: [Option<(usize, Vec<f64>)>; 2],
    /// Oncoming-lane crossings in use: (start of the crossing band, stop line the car centres
    /// wait behind, first frame, last frame).
    blocks: Vec<(f64, f64, usize, usize)>,
    /// Objects crossing the road: (arc length, lat0, dir, speed, first frame, half length).
    crossers: Vec<(f64, f64, f64, f64, usize, f64)>,
}

const LANE_KEY_ONCOMING: usize = 0;
const LANE_KEY_EGO: usize = 1;

impl Builder<'_> {
    /// Oncoming cars wait behind the crossing at `cross_s` while an object crossing from
    /// `lat0` (direction `dir`, `speed`, half length `half`) is in or near their lane.
    /// `s` is the crossing object's own arc length (the crossing spans cross_s − 1.5 to + 7).
    #[allow(clippy::too_many_arguments)]
    fn block_oncoming(
        &mut self,
        cross_s: f64,
        s: f64,
        t0: usize,
        lat0: f64,
        dir: f64,
        speed: f64,
        half: f64,
    ) {
        self.crossers.push((s, lat0, dir, speed, t0, half));
        let near = |k: f64| (lat0 + dir * speed * DT * k - LANE_ONCOMING).abs() < 1.0 + half + 0.7;
        let ks: Vec<usize> = (0..600).filter(|k| near(*k as f64)).collect();
        if let (Some(a), Some(z)) = (ks.first(), ks.last()) {
            self.blocks.push((
                cross_s - 5.0,
                cross_s + 12.0,
                (t0 + a).saturating_sub(40),
                t0 + z + 5,
            ));
        }
    }

    fn id(&mut self) -> i64 {
        self.next_id += 1;
        self.next_id
    }

    /// Simulate `motion` from `first` until the object is far from the ego or the clip ends.
    fn add(&mut self, class: Class, motion: Motion, first: usize, ego_s: &[f64]) {
        let lwh = class.dims(self.rng);
        let mut states = Vec::new();
        match motion {
            Motion::Fixed { x, y, yaw } => {
                states = vec![[x, y, yaw, 0.0, 0.0]; self.frames.saturating_sub(first)]
            }
            Motion::Crossing {
                s,
                lat0,
                dir,
                speed,
            } => {
                let rp = self.road.at(s);
                let yaw = rp.heading + dir * FRAC_PI_2;
                for k in 0..self.frames.saturating_sub(first) {
                    let lateral = speed * DT * k as f64;
                    if (lat0 + dir * lateral).abs() > 14.0 && lateral > 1.0 {
                        break;
                    }
                    let (x, y) = rp.offset(lat0 + dir * lateral);
                    states.push([x, y, yaw, speed * yaw.cos(), speed * yaw.sin()]);
                }
            }
            Motion::AlongRoad {
                s0,
                lat,
                dir,
                speed,
                wait,
                lane,
            } => {
                // Arc length per frame; a vehicle that starts behind the lane's previous vehicle
                // keeps at least FOLLOW_GAP behind it (it slows down and waits with it).
                const FOLLOW_GAP: f64 = 9.0;
                let leader = lane
                    .and_then(|l| self.lanes[l].as_ref())
                    .filter(|(lf, ls)| first >= *lf && first - lf < ls.len());
                // Enter behind the lane's previous vehicle.
                let s0 = match leader {
                    Some((lf, ls)) => {
                        let ls0 = ls[first - lf];
                        if dir > 0.0 {
                            s0.min(ls0 - FOLLOW_GAP)
                        } else {
                            s0.max(ls0 + FOLLOW_GAP)
                        }
                    }
                    None => s0,
                };
                if dir > 0.0
                    && s0 < ego_s[first.min(ego_s.len() - 1)] + RADAR_AHEAD + 6.0
                    && lane.is_some()
                {
                    return; // no room ahead of the ego
                }
                let mut svals: Vec<f64> = Vec::new();
                let mut s = s0;
                for (f, &es) in ego_s.iter().enumerate().take(self.frames).skip(first) {
                    if let Some(ls) = leader.and_then(|(lf, ls)| ls.get(f - lf)) {
                        s = if dir > 0.0 {
                            s.min(ls - FOLLOW_GAP)
                        } else {
                            s.max(ls + FOLLOW_GAP)
                        };
                    }
                    // Leave the world when far behind or far ahead of the ego.
                    if (s < es - 30.0 || s > es + 130.0) && !svals.is_empty() {
                        break;
                    }
                    svals.push(s);
                    let waiting = wait.is_some_and(|(a, b)| f >= a && f <= b);
                    let mut next = s + if waiting { 0.0 } else { dir * speed * DT };
                    if lane == Some(LANE_KEY_ONCOMING) {
                        for &(_, line, a, z) in &self.blocks {
                            if (a..=z).contains(&(f + 1)) && s >= line {
                                next = next.max(line);
                            }
                        }
                    }
                    s = next;
                }
                // A car that would be on a crossing while it is in use (it entered before it
                // could stop) is not added at all.
                if lane == Some(LANE_KEY_ONCOMING) {
                    let conflict = svals.iter().enumerate().any(|(k, &s)| {
                        self.blocks.iter().any(|&(lo, line, a, z)| {
                            (a..=z).contains(&(first + k)) && s > lo && s < line - 0.01
                        })
                    });
                    if conflict {
                        return;
                    }
                }
                // Pedestrians and cyclists along the road do not walk through a crossing in use.
                if lane.is_none() {
                    let conflict = svals.iter().enumerate().any(|(k, &s)| {
                        let f = first + k;
                        self.crossers
                            .iter()
                            .any(|&(cs, lat0, cdir, cspeed, t0, half)| {
                                f >= t0 && (s - cs).abs() < half + 1.2 && {
                                    let lat_c = lat0 + cdir * cspeed * DT * (f - t0) as f64;
                                    (lat_c - lat).abs() < half + 1.2
                                }
                            })
                    });
                    if conflict {
                        return;
                    }
                }
                let n = svals.len();
                for k in 0..n {
                    let rp = self.road.at(svals[k]);
                    let (x, y) = rp.offset(lat);
                    let yaw = if dir > 0.0 {
                        rp.heading
                    } else {
                        rp.heading + PI
                    };
                    // Speed from the arc length (central difference), scaled to the lane:
                    // a lane offset from the centre line runs 1 − κ·lat as fast.
                    let (a, b) = (k.saturating_sub(1), (k + 1).min(n - 1));
                    let ds = if b > a {
                        (svals[b] - svals[a]).abs() / ((b - a) as f64 * DT)
                    } else {
                        0.0
                    };
                    let vv = ds * (1.0 - rp.kappa * lat);
                    states.push([x, y, yaw, vv * yaw.cos(), vv * yaw.sin()]);
                }
                if let Some(l) = lane {
                    self.lanes[l] = Some((first, svals));
                }
            }
        }
        if states.is_empty() {
            return;
        }
        let track_id = self.id();
        let rider = if class == Class::Cyclist {
            let r = |v: f64| (v * 100.0).round() / 100.0;
            let dims = [
                r(uniform(self.rng, 0.7, 0.8)),
                r(uniform(self.rng, 0.5, 0.6)),
                r(lwh[2] - uniform(self.rng, 0.05, 0.15)),
            ];
            Some((self.id(), dims))
        } else {
            None
        };
        self.objects.push(Object {
            track_id,
            class,
            lwh,
            rider,
            first,
            states,
        });
    }
}

/// Build the world of one clip. `id_base` makes track ids unique across the dataset.
pub fn build_world(rng: &mut ChaCha8Rng, frames: usize, id_base: i64) -> World {
    let drive = EgoDrive::generate(rng, frames);
    let road = Road::generate(rng, drive.distance() + 10.0);
    let ego = ego_states(&road, &drive, frames);
    let ego_s: Vec<f64> = (0..frames as i64).map(|f| drive.s(f)).collect();
    let s_end = drive.distance();
    let mut b = Builder {
        rng,
        road: &road,
        frames,
        next_id: id_base,
        objects: Vec::new(),
        lanes: [None, None],
        blocks: Vec::new(),
        crossers: Vec::new(),
    };

    // Parked rows (both sides), with gaps; some trucks. Row intervals are kept so crossings
    // do not run through them.
    let mut rows: Vec<(f64, f64)> = Vec::new();
    for side in [-1.0, 1.0] {
        let mut s = -20.0;
        while s < s_end + 110.0 {
            s += uniform(b.rng, 10.0, 60.0);
            if b.rng.random::<f64>() < 0.55 {
                let n = 2 + (b.rng.random::<f64>() * 7.0) as usize;
                let start = s;
                for _ in 0..n {
                    let class = if b.rng.random::<f64>() < 0.08 {
                        Class::Truck
                    } else {
                        Class::Car
                    };
                    let rp = b.road.at(s);
                    let (x, y) = rp.offset(side * PARKING);
                    let flip = if b.rng.random::<f64>() < 0.2 { PI } else { 0.0 };
                    let yaw = rp.heading + flip + 0.03 * gauss(b.rng);
                    b.add(class, Motion::Fixed { x, y, yaw }, 0, &ego_s);
                    // Spacing measured along the parking lane (shorter than along the centre
                    // line on the inside of a curve).
                    let gap = if class == Class::Truck {
                        10.0
                    } else {
                        uniform(b.rng, 5.5, 7.0)
                    };
                    s += gap / (1.0 - b.road.at(s).kappa * side * PARKING).max(0.3);
                }
                rows.push((start - 3.0, s));
            }
        }
    }
    // Parked bicycles and standing pedestrians on the sidewalks.
    let mut s = 0.0;
    while s < s_end + 100.0 {
        s += uniform(b.rng, 15.0, 50.0);
        let side = if b.rng.random::<bool>() { 1.0 } else { -1.0 };
        let rp = b.road.at(s);
        if b.rng.random::<f64>() < 0.5 {
            let lat = side * (SIDEWALK + 1.8);
            let step = 0.95 / (1.0 - rp.kappa * lat).max(0.3);
            for k in 0..(2 + (b.rng.random::<f64>() * 4.0) as usize) {
                let (x, y) = b.road.at(s + step * k as f64).offset(lat);
                b.add(
                    Class::Bicycle,
                    Motion::Fixed {
                        x,
                        y,
                        yaw: rp.heading + FRAC_PI_2,
                    },
                    0,
                    &ego_s,
                );
            }
        } else {
            let (x, y) = rp.offset(side * (SIDEWALK + uniform(b.rng, 1.2, 1.5)));
            let yaw = uniform(b.rng, -PI, PI);
            b.add(Class::Pedestrian, Motion::Fixed { x, y, yaw }, 0, &ego_s);
        }
    }

    // While the ego waits at a stop: pedestrians, cyclists and a car cross in front of it.
    let stops = drive.stops.clone();
    let mut crossings: Vec<f64> = Vec::new();
    for stop in stops {
        let cross_s = stop.s + RADAR_AHEAD + uniform(b.rng, 5.0, 10.0);
        {
            // Clear the crossing of parked objects: parked rows were placed first, so drop
            // the ones whose boxes would stand on the crosswalk.
            let road = b.road;
            b.objects.retain(|o| {
                let (Some(st), Some(last)) = (o.states.first(), o.states.last()) else {
                    return true;
                };
                let parked = st[3] == 0.0 && st[4] == 0.0 && st == last;
                let rp = road.at(cross_s);
                let (dx, dy) = (st[0] - rp.x, st[1] - rp.y);
                let along = dx * rp.heading.cos() + dy * rp.heading.sin();
                // The crosswalk and the cyclist and car crossings (up to 7 m beyond it).
                !parked || !(-4.5..=11.5).contains(&along)
            });
        }
        crossings.push(cross_s);
        // Pedestrians walk across the ego lane while the ego waits for them, and have cleared
        // it a second before it drives on.
        let n_ped = 1 + (b.rng.random::<f64>() * 4.0) as usize;
        for k in 0..n_ped {
            let dir = if b.rng.random::<bool>() { 1.0 } else { -1.0 };
            let speed = uniform(b.rng, 1.1, 1.6);
            let lat0 = -dir * (SIDEWALK + 0.5);
            // Lateral distance until the far edge of the ego lane is clear (ped half width 0.4).
            let clear = if dir > 0.0 {
                (LANE_EGO + 1.0 + 0.4) - lat0
            } else {
                lat0 - (LANE_EGO - 1.0 - 0.4)
            };
            let start = stop.last as f64 - 10.0 - clear / speed / DT - 6.0 * k as f64;
            let (t0, lat0) = if start < 0.0 {
                (0, lat0 - dir * speed * start * DT)
            } else {
                (start as usize, lat0)
            };
            let s = cross_s + uniform(b.rng, -1.5, 1.5);
            let t0 = t0.min(frames.saturating_sub(1));
            b.add(
                Class::Pedestrian,
                Motion::Crossing {
                    s,
                    lat0,
                    dir,
                    speed,
                },
                t0,
                &ego_s,
            );
            b.block_oncoming(cross_s, s, t0, lat0, dir, speed, 0.5);
        }
        if b.rng.random::<f64>() < 0.7 {
            let dir = if b.rng.random::<bool>() { 1.0 } else { -1.0 };
            let t0 = (stop.first + 15).min(frames.saturating_sub(1));
            let speed = uniform(b.rng, 4.0, 6.0);
            b.add(
                Class::Cyclist,
                Motion::Crossing {
                    s: cross_s + 3.0,
                    lat0: -dir * 13.0,
                    dir,
                    speed,
                },
                t0,
                &ego_s,
            );
            b.block_oncoming(cross_s, cross_s + 3.0, t0, -dir * 13.0, dir, speed, 1.0);
        }
        if b.rng.random::<f64>() < 0.6 {
            let dir = if b.rng.random::<bool>() { 1.0 } else { -1.0 };
            let t0 = (stop.first + 25).min(frames.saturating_sub(1));
            let speed = uniform(b.rng, 5.0, 8.0);
            b.add(
                Class::Car,
                Motion::Crossing {
                    s: cross_s + 7.0,
                    lat0: -dir * 13.5,
                    dir,
                    speed,
                },
                t0,
                &ego_s,
            );
            b.block_oncoming(cross_s, cross_s + 7.0, t0, -dir * 13.5, dir, speed, 2.5);
        }
    }
    // Traffic, spawned over the clip relative to the ego (and a few already there at frame 0).
    for f in 0..frames {
        let es = ego_s[f];
        let r = b.rng.random::<f64>();
        let initial = f == 0;
        let reps = if initial { 4 } else { 1 };
        for rep in 0..reps {
            // Initial vehicles in increasing distance, so each can follow the one ahead of it.
            let ahead = if initial {
                uniform(b.rng, 10.0 + 16.0 * rep as f64, 20.0 + 16.0 * rep as f64)
            } else {
                uniform(b.rng, 70.0, 100.0)
            };
            // Oncoming cars (some waiting for a while: moving flag 0 while they wait).
            if initial || r < 0.035 {
                let wait = (b.rng.random::<f64>() < 0.2).then(|| {
                    let a = f + (uniform(b.rng, 1.0, 4.0) / DT) as usize;
                    (a, a + (uniform(b.rng, 2.0, 5.0) / DT) as usize)
                });
                let class = if b.rng.random::<f64>() < 0.07 {
                    Class::Truck
                } else {
                    Class::Car
                };
                let speed = uniform(b.rng, 5.0, 12.0);
                b.add(
                    class,
                    Motion::AlongRoad {
                        s0: es + ahead,
                        lat: LANE_ONCOMING,
                        dir: -1.0,
                        speed,
                        wait,
                        lane: Some(LANE_KEY_ONCOMING),
                    },
                    f,
                    &ego_s,
                );
            }
            // Cyclists on the bike lanes, both directions (the ego overtakes the same-direction ones).
            if initial || (0.035..0.085).contains(&r) {
                let same = b.rng.random::<bool>();
                let (lat, dir, s0) = if same {
                    (-BIKE_LANE, 1.0, es + uniform(b.rng, 15.0, 50.0))
                } else {
                    (BIKE_LANE, -1.0, es + ahead)
                };
                let speed = uniform(b.rng, 3.5, 6.5);
                b.add(
                    Class::Cyclist,
                    Motion::AlongRoad {
                        s0,
                        lat,
                        dir,
                        speed,
                        wait: None,
                        lane: None,
                    },
                    f,
                    &ego_s,
                );
            }
            // Pedestrians walking on the sidewalks.
            if initial || (0.085..0.135).contains(&r) {
                let side = if b.rng.random::<bool>() { 1.0 } else { -1.0 };
                let dir = if b.rng.random::<bool>() { 1.0 } else { -1.0 };
                // Walkers keep right on the sidewalk by direction, so opposite walkers pass each other.
                let lat = side * SIDEWALK + dir * side * -0.35 + uniform(b.rng, -0.1, 0.1);
                let s0 = es + uniform(b.rng, 8.0, 60.0);
                let speed = uniform(b.rng, 0.9, 1.7);
                b.add(
                    Class::Pedestrian,
                    Motion::AlongRoad {
                        s0,
                        lat,
                        dir,
                        speed,
                        wait: None,
                        lane: None,
                    },
                    f,
                    &ego_s,
                );
            }
            // A faster car ahead in the ego lane, pulling away.
            let near_stop = drive
                .stops
                .iter()
                .any(|st| f + 80 >= st.first && f <= st.last);
            if ((0.135..0.145).contains(&r) || (initial && b.rng.random::<f64>() < 0.5))
                && !near_stop
            {
                let speed = uniform(b.rng, 12.5, 15.0);
                let s0 = es + uniform(b.rng, 12.0, 25.0);
                b.add(
                    Class::Car,
                    Motion::AlongRoad {
                        s0,
                        lat: LANE_EGO,
                        dir: 1.0,
                        speed,
                        wait: None,
                        lane: Some(LANE_KEY_EGO),
                    },
                    f,
                    &ego_s,
                );
            }
        }
    }
    let mut objects = std::mem::take(&mut b.objects);
    objects.sort_by_key(|o| o.track_id);

    // Static structures: building facades with gaps, guard rails, poles.
    let mut lines = Vec::new();
    let mut poles = Vec::new();
    for side in [-1.0, 1.0] {
        let mut s = -30.0;
        while s < s_end + 120.0 {
            let len = uniform(rng_of(&mut b), 10.0, 60.0);
            let lat = side * uniform(rng_of(&mut b), 11.0, 14.0);
            // Facades leave the side streets at the crossings open.
            let pts: Vec<[f64; 2]> = (0..(len / 0.5) as usize)
                .map(|k| s + 0.5 * k as f64)
                .filter(|s| crossings.iter().all(|c| (s - c).abs() > 8.0))
                // On the inside of a curve an offset line folds over itself: leave it out.
                .filter(|s| road.at(*s).kappa * lat < 0.6)
                .map(|s| {
                    let (x, y) = road.at(s).offset(lat);
                    [x, y]
                })
                .collect();
            lines.push((pts, (0.0, 4.0), -4.0));
            s += len + uniform(rng_of(&mut b), 2.0, 15.0);
        }
        let mut s = -30.0;
        while s < s_end + 120.0 {
            s += uniform(rng_of(&mut b), 12.0, 30.0);
            let (x, y) = road.at(s).offset(side * (SIDEWALK - 1.2));
            poles.push([x, y]);
        }
        let mut s = uniform(rng_of(&mut b), 0.0, 80.0);
        while s < s_end + 100.0 {
            let len = uniform(rng_of(&mut b), 20.0, 50.0);
            if !rows.iter().any(|(a, z)| s + len > *a && s < *z) {
                let pts: Vec<[f64; 2]> = (0..(len / 0.5) as usize)
                    .map(|k| {
                        let (x, y) = road.at(s + 0.5 * k as f64).offset(side * 3.0);
                        [x, y]
                    })
                    .collect();
                lines.push((pts, (0.3, 0.8), -1.0));
            }
            s += len + uniform(rng_of(&mut b), 60.0, 200.0);
        }
    }
    World {
        road,
        ego,
        objects,
        structures: Structures { lines, poles },
    }
}

fn rng_of<'a>(b: &'a mut Builder<'_>) -> &'a mut ChaCha8Rng {
    b.rng
}
