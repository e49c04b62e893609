//! A small hand-written VoD root for the vod2mcap end-to-end tests (the real formats, with
//! lines as in the shared vod-format doc), plus helpers to run the binary.
#![allow(dead_code)]

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

pub const RADAR_CALIB: &str = "P0: 1495.468642 0.0 961.272442 0.0 0.0 1495.468642 624.89592 0.0 0.0 0.0 1.0 0.0
P1: 1495.468642 0.0 961.272442 0.0 0.0 1495.468642 624.89592 0.0 0.0 0.0 1.0 0.0
P2: 1495.468642 0.0 961.272442 0.0 0.0 1495.468642 624.89592 0.0 0.0 0.0 1.0 0.0
P3: 1495.468642 0.0 961.272442 0.0 0.0 1495.468642 624.89592 0.0 0.0 0.0 1.0 0.0
R0_rect: 1.0 0.0 0.0 0.0 1.0 0.0 0.0 0.0 1.0
Tr_velo_to_cam: -0.013857 -0.9997468 0.01772762 0.05283124 0.10934269 -0.01913807 -0.99381983 0.98100483 0.99390751 -0.01183297 0.1095802 1.44445002
Tr_imu_to_velo: 
";

pub fn lidar_calib() -> String {
    RADAR_CALIB.replace(
        "Tr_velo_to_cam: -0.013857 -0.9997468 0.01772762 0.05283124 0.10934269 -0.01913807 -0.99381983 0.98100483 0.99390751 -0.01183297 0.1095802 1.44445002",
        "Tr_velo_to_cam: -0.0079802 -0.9998541 0.0151049 0.151 0.118497 -0.0159445 -0.9928264 -0.461 0.9929224 -0.0061331 0.1186069 -0.915",
    )
}

/// Label lines (moving flag in field 2) and the same with track ids.
pub fn labels(frame: u32) -> (String, String) {
    let dz = f64::from(frame % 10) * 0.5;
    let rows = [
        ("Car", 0, 17, format!("0 -1.695151 1024.9094 749.8022 1323.8103 1044.4847 1.6 1.8 4.2 1.5 2.777677 {} -1.5707963 1", 12.0 + dz)),
        ("Pedestrian", 1, 1757, format!("1 0.218669 557.3240 723.0065 695.9474 1030.5854 1.75 0.6 0.7 -2.0 2.360129 {} 0.0 1", 9.0 + dz)),
        ("Cyclist", 1, 23, format!("0 2.944197 1160.9930 757.6847 1364.4875 947.7732 1.8 0.7 1.9 3.0 3.162990 {} -3.1415926 1", 15.0 + dz)),
    ];
    let n = (frame % 3 + 1) as usize;
    let mut m = String::new();
    let mut t = String::new();
    for (class, moving, id, rest) in rows.iter().take(n) {
        m.push_str(&format!("{class} {moving} {rest}\n"));
        t.push_str(&format!("{class} {id} {rest}\n"));
    }
    (m, t)
}

pub fn pose_text(frame: u32) -> String {
    let x = 0.5 * f64::from(frame) + 1.0;
    let m = format!(
        "[0.0, 0.0, 1.0, {x:?}, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.2994, 0.0, 0.0, 0.0, 1.0]"
    );
    format!("{{\"odomToCamera\": {m}}}\n{{\"mapToCamera\": {m}}}\n{{\"UTMToCamera\": {m}}}\n")
}

/// Deterministic points of a frame, as .bin bytes.
pub fn bin_bytes(frame: u32) -> Vec<u8> {
    let mut out = Vec::new();
    let n = 40 + (frame as usize * 13) % 60;
    let mut s = 0x2545_F491_4F6C_DD1Du64 ^ u64::from(frame);
    let mut rnd = || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 40) as f32 / (1u64 << 24) as f32
    };
    for _ in 0..n {
        let vals = [
            2.0 + 60.0 * rnd(),
            -20.0 + 40.0 * rnd(),
            -1.0 + 3.0 * rnd(),
            -30.0 + 50.0 * rnd(),
            -5.0 + 10.0 * rnd(),
            -2.0 + 4.0 * rnd(),
            0.0,
        ];
        for v in vals {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}

/// Clips of the fixture: (name, first, last, split).
pub const CLIPS: [(&str, u32, u32, &str); 3] = [
    ("clip_a", 0, 9, "train"),
    ("clip_b", 10, 14, "val"),
    ("clip_t", 15, 17, "test"),
];

pub struct Vod {
    pub root: PathBuf,
}

impl Vod {
    pub fn radar_bin(&self, f: u32) -> PathBuf {
        self.root
            .join(format!("radar/training/velodyne/{f:05}.bin"))
    }
    pub fn label(&self, f: u32) -> PathBuf {
        self.root.join(format!("lidar/training/label_2/{f:05}.txt"))
    }
    pub fn tracking_label(&self, f: u32) -> PathBuf {
        self.root
            .join(format!("lidar/training/label_2_tracking/{f:05}.txt"))
    }
    pub fn pose(&self, f: u32) -> PathBuf {
        self.root.join(format!("lidar/training/pose/{f:05}.json"))
    }
}

/// Write the fixture root under `dir/vod`. Frame 10 (first of clip_b) has an empty pose file,
/// as the real delft_3 start does; test frames 15-17 have no labels.
pub fn write_vod(dir: &Path) -> Vod {
    let root = dir.join("vod");
    let d = |p: &str| {
        let p = root.join(p);
        fs::create_dir_all(&p).unwrap();
        p
    };
    let vel = d("radar/training/velodyne");
    let rcal = d("radar/training/calib");
    let lcal = d("lidar/training/calib");
    let l2 = d("lidar/training/label_2");
    let l2t = d("lidar/training/label_2_tracking");
    let pose = d("lidar/training/pose");
    let sets = d("lidar/ImageSets");
    let mut csv = String::from("name,first,last,split\n");
    for (name, a, b, split) in CLIPS {
        csv.push_str(&format!("{name},{a:05},{b:05},{split}\n"));
        let mut ids = String::new();
        for f in a..=b {
            ids.push_str(&format!("{f:05}\n"));
            fs::write(vel.join(format!("{f:05}.bin")), bin_bytes(f)).unwrap();
            fs::write(rcal.join(format!("{f:05}.txt")), RADAR_CALIB).unwrap();
            fs::write(lcal.join(format!("{f:05}.txt")), lidar_calib()).unwrap();
            fs::write(
                pose.join(format!("{f:05}.json")),
                if f == 10 { String::new() } else { pose_text(f) },
            )
            .unwrap();
            if split != "test" {
                let (m, t) = labels(f);
                fs::write(l2.join(format!("{f:05}.txt")), m).unwrap();
                fs::write(l2t.join(format!("{f:05}.txt")), t).unwrap();
            }
        }
        fs::write(sets.join(format!("{split}.txt")), ids).unwrap();
    }
    fs::write(root.join("ratrack_clips.csv"), csv).unwrap();
    Vod { root }
}

pub fn vod2mcap(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_vod2mcap"))
        .args(args)
        .env("RATRACK_QUIET", "1")
        .output()
        .unwrap()
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// Every file under `dir` (recursively), for "nothing left behind" checks.
pub fn files_under(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    if let Ok(rd) = fs::read_dir(dir) {
        for e in rd.flatten() {
            let p = e.path();
            if p.is_dir() {
                out.extend(files_under(&p));
            } else {
                out.push(p);
            }
        }
    }
    out
}

pub fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}
