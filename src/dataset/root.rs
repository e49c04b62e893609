//! A VoD root directory: layout detection, per-frame paths, and frame loading with the
//! missing/broken-file policy described in the [module docs](super).

use std::path::{Path, PathBuf};

use super::calib::CalibFile;
use super::clips::{parse_image_set, ClipTable, CLIP_FILE_NAME};
use super::labels::{pair_labels, read_label_file};
use super::pose::read_pose;
use super::radar::read_radar_bin;
use super::{
    Calib, Clip, DatasetError, DatasetWarning, Frame, ObjectLabel, Pose, RadarPoint, RadarVariant,
    Split, WarningKind,
};

/// Which sub-trees of a VoD root exist (absolute or root-joined paths; `None` = absent).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct VodLayout {
    /// `ROOT/radar` (single scan).
    pub radar: Option<PathBuf>,
    /// `ROOT/radar_3frames` or `ROOT/radar_3_scans`.
    pub radar_3frames: Option<PathBuf>,
    /// `ROOT/radar_5frames` or `ROOT/radar_5_scans`.
    pub radar_5frames: Option<PathBuf>,
    /// `ROOT/lidar`.
    pub lidar: Option<PathBuf>,
    /// `lidar/training/label_2` (or the radar tree's copy).
    pub label_2: Option<PathBuf>,
    /// `lidar/training/label_2_tracking` (RaTrack's place for the tracking release).
    pub label_2_tracking: Option<PathBuf>,
    /// `lidar/training/pose` (or the radar tree's copy).
    pub pose: Option<PathBuf>,
    /// `lidar/training/calib`.
    pub lidar_calib: Option<PathBuf>,
    /// `lidar/ImageSets` (or `radar/ImageSets`).
    pub image_sets: Option<PathBuf>,
    /// `ROOT/ratrack_clips.csv`, written by `vod-synth`.
    pub clip_file: Option<PathBuf>,
}

impl VodLayout {
    /// The tree of a radar variant, if present.
    pub fn radar_tree(&self, v: RadarVariant) -> Option<&Path> {
        match v {
            RadarVariant::Single => self.radar.as_deref(),
            RadarVariant::Accumulated3 => self.radar_3frames.as_deref(),
            RadarVariant::Accumulated5 => self.radar_5frames.as_deref(),
        }
    }

    /// Names of the sub-trees present, for listings.
    pub fn present(&self) -> Vec<&'static str> {
        let mut v = Vec::new();
        let items: [(&'static str, &Option<PathBuf>); 10] = [
            ("radar", &self.radar),
            ("radar_3frames", &self.radar_3frames),
            ("radar_5frames", &self.radar_5frames),
            ("lidar", &self.lidar),
            ("label_2", &self.label_2),
            ("label_2_tracking", &self.label_2_tracking),
            ("pose", &self.pose),
            ("lidar calib", &self.lidar_calib),
            ("ImageSets", &self.image_sets),
            ("ratrack_clips.csv", &self.clip_file),
        ];
        for (name, p) in items {
            if p.is_some() {
                v.push(name);
            }
        }
        v
    }
}

/// An opened VoD root (real or synthetic).
#[derive(Debug, Clone)]
pub struct VodRoot {
    root: PathBuf,
    layout: VodLayout,
    clips: ClipTable,
}

fn dir(p: PathBuf) -> Option<PathBuf> {
    p.is_dir().then_some(p)
}

/// The path of frame `id` in `dir` with extension `ext` (5-digit zero-padded name).
pub fn frame_file(dir: &Path, id: u32, ext: &str) -> PathBuf {
    dir.join(format!("{id:05}.{ext}"))
}

impl VodRoot {
    /// Open a VoD root: checks that it holds at least one radar tree with `training/velodyne`
    /// and loads the clip table (`ROOT/ratrack_clips.csv` if present, else the embedded real one).
    pub fn open(path: impl AsRef<Path>) -> Result<Self, DatasetError> {
        let layout = Self::detect(path.as_ref())?;
        let clips = match &layout.clip_file {
            Some(f) => ClipTable::read(f)?,
            None => ClipTable::vod(),
        };
        Ok(Self {
            root: path.as_ref().to_path_buf(),
            layout,
            clips,
        })
    }

    /// Open with an explicit clip table (ignores `ratrack_clips.csv`).
    pub fn open_with_clips(path: impl AsRef<Path>, clips: ClipTable) -> Result<Self, DatasetError> {
        let layout = Self::detect(path.as_ref())?;
        Ok(Self {
            root: path.as_ref().to_path_buf(),
            layout,
            clips,
        })
    }

    /// Detect the layout of `root` without opening it.
    pub fn detect(root: &Path) -> Result<VodLayout, DatasetError> {
        let not_vod = |reason: String| DatasetError::NotVod {
            path: root.to_path_buf(),
            reason,
        };
        if !root.exists() {
            return Err(not_vod("does not exist".into()));
        }
        if !root.is_dir() {
            return Err(not_vod("is not a directory".into()));
        }
        let radar_tree = |v: RadarVariant| {
            v.dir_names()
                .iter()
                .map(|n| root.join(n))
                .find(|p| p.join("training").join("velodyne").is_dir())
        };
        let lidar = dir(root.join("lidar"));
        let lt = lidar.as_ref().map(|l| l.join("training"));
        let rt = root.join("radar").join("training");
        let in_trees = |name: &str| {
            lt.as_ref()
                .and_then(|t| dir(t.join(name)))
                .or_else(|| dir(rt.join(name)))
        };
        let layout = VodLayout {
            radar: radar_tree(RadarVariant::Single),
            radar_3frames: radar_tree(RadarVariant::Accumulated3),
            radar_5frames: radar_tree(RadarVariant::Accumulated5),
            label_2: in_trees("label_2"),
            label_2_tracking: in_trees("label_2_tracking"),
            pose: in_trees("pose"),
            lidar_calib: lt.as_ref().and_then(|t| dir(t.join("calib"))),
            image_sets: lidar
                .as_ref()
                .and_then(|l| dir(l.join("ImageSets")))
                .or_else(|| dir(root.join("radar").join("ImageSets"))),
            clip_file: Some(root.join(CLIP_FILE_NAME)).filter(|p| p.is_file()),
            lidar,
        };
        if layout.radar.is_none()
            && layout.radar_3frames.is_none()
            && layout.radar_5frames.is_none()
        {
            let hint = if root.join("training").join("velodyne").is_dir() {
                "; this looks like one VoD sub-dataset (radar/, lidar/, ...): pass its parent directory"
            } else {
                ""
            };
            return Err(not_vod(format!(
                "no radar/training/velodyne (nor radar_3frames, radar_5frames, radar_3_scans, radar_5_scans){hint}"
            )));
        }
        Ok(layout)
    }

    pub fn path(&self) -> &Path {
        &self.root
    }
    pub fn layout(&self) -> &VodLayout {
        &self.layout
    }
    pub fn clips(&self) -> &ClipTable {
        &self.clips
    }
    /// Whether this root has the radar tree of `v`.
    pub fn has_variant(&self, v: RadarVariant) -> bool {
        self.layout.radar_tree(v).is_some()
    }

    fn radar_tree(&self, v: RadarVariant) -> PathBuf {
        self.layout
            .radar_tree(v)
            .map(Path::to_path_buf)
            .unwrap_or_else(|| self.root.join(v.dir_names()[0]))
    }

    /// `<variant tree>/training/velodyne/NNNNN.bin`.
    pub fn radar_path(&self, id: u32, v: RadarVariant) -> PathBuf {
        frame_file(
            &self.radar_tree(v).join("training").join("velodyne"),
            id,
            "bin",
        )
    }

    /// The radar calib of `v` (`<variant tree>/training/calib`), falling back to the single-scan
    /// tree's calib when the variant tree has none.
    pub fn radar_calib_path(&self, id: u32, v: RadarVariant) -> PathBuf {
        let own = frame_file(
            &self.radar_tree(v).join("training").join("calib"),
            id,
            "txt",
        );
        if own.is_file() || v == RadarVariant::Single {
            return own;
        }
        let single = frame_file(
            &self
                .radar_tree(RadarVariant::Single)
                .join("training")
                .join("calib"),
            id,
            "txt",
        );
        if single.is_file() {
            single
        } else {
            own
        }
    }

    fn opt_file(d: &Option<PathBuf>, id: u32, ext: &str) -> Option<PathBuf> {
        d.as_ref().map(|d| frame_file(d, id, ext))
    }
    pub fn lidar_calib_path(&self, id: u32) -> Option<PathBuf> {
        Self::opt_file(&self.layout.lidar_calib, id, "txt")
    }
    pub fn label_path(&self, id: u32) -> Option<PathBuf> {
        Self::opt_file(&self.layout.label_2, id, "txt")
    }
    pub fn tracking_label_path(&self, id: u32) -> Option<PathBuf> {
        Self::opt_file(&self.layout.label_2_tracking, id, "txt")
    }
    pub fn pose_path(&self, id: u32) -> Option<PathBuf> {
        Self::opt_file(&self.layout.pose, id, "json")
    }

    /// Whether frame `id` has a radar `.bin` of variant `v`.
    pub fn has_radar(&self, id: u32, v: RadarVariant) -> bool {
        self.radar_path(id, v).is_file()
    }

    /// The ids of `clip` that have a single-scan radar `.bin`, in order (gaps tolerated).
    pub fn frame_ids_in(&self, clip: &Clip) -> Vec<u32> {
        self.frame_ids_in_variant(clip, RadarVariant::Single, &mut Vec::new())
    }

    /// The ids of `clip` that have a radar `.bin` of `v`; each missing id adds a
    /// [`WarningKind::MissingRadar`] warning (policy: the frame is skipped).
    pub fn frame_ids_in_variant(
        &self,
        clip: &Clip,
        v: RadarVariant,
        warnings: &mut Vec<DatasetWarning>,
    ) -> Vec<u32> {
        let mut ids = Vec::with_capacity(clip.len());
        for id in clip.frames() {
            let p = self.radar_path(id, v);
            if p.is_file() {
                ids.push(id);
            } else {
                warnings.push(DatasetWarning::new(
                    WarningKind::MissingRadar,
                    p,
                    Some(id),
                    format!(
                        "frame {id:05} of clip {} has no radar scan: skipped",
                        clip.name
                    ),
                ));
            }
        }
        ids
    }

    /// The radar points of a frame. A missing file is [`DatasetError::Missing`].
    pub fn load_points(&self, id: u32, v: RadarVariant) -> Result<Vec<RadarPoint>, DatasetError> {
        let p = self.radar_path(id, v);
        if !p.is_file() {
            return Err(DatasetError::Missing {
                path: p,
                what: "radar scan",
            });
        }
        read_radar_bin(&p)
    }

    /// The calibration of a frame: the radar calib is required, the LiDAR calib optional.
    pub fn load_calib(&self, id: u32, v: RadarVariant) -> Result<Calib, DatasetError> {
        let rp = self.radar_calib_path(id, v);
        if !rp.is_file() {
            return Err(DatasetError::Missing {
                path: rp,
                what: "radar calib file",
            });
        }
        let radar = CalibFile::read(&rp)?;
        let lidar = match self.lidar_calib_path(id).filter(|p| p.is_file()) {
            Some(lp) => Some(CalibFile::read(&lp)?),
            None => None,
        };
        Calib::from_files(&radar, lidar.as_ref())
    }

    /// The labels of a frame (`label_2` paired with `label_2_tracking`): `None` when neither file
    /// exists (test frames); a malformed file or mismatched pair is an error.
    pub fn load_labels(
        &self,
        id: u32,
        warnings: &mut Vec<DatasetWarning>,
    ) -> Result<Option<Vec<ObjectLabel>>, DatasetError> {
        let read = |p: Option<PathBuf>| -> Result<Option<(PathBuf, Vec<_>)>, DatasetError> {
            match p.filter(|p| p.is_file()) {
                Some(p) => {
                    let lines = read_label_file(&p)?;
                    Ok(Some((p, lines)))
                }
                None => Ok(None),
            }
        };
        let m = read(self.label_path(id))?;
        let t = read(self.tracking_label_path(id))?;
        pair_labels(
            m.as_ref().map(|(p, l)| (p.as_path(), l.as_slice())),
            t.as_ref().map(|(p, l)| (p.as_path(), l.as_slice())),
            Some(id),
            warnings,
        )
    }

    /// The pose of a frame. Never an error: a missing, unreadable, empty or short file gives
    /// `None` and a [`WarningKind::MissingPose`] / [`WarningKind::BrokenPose`] warning.
    pub fn load_pose(&self, id: u32, warnings: &mut Vec<DatasetWarning>) -> Option<Pose> {
        let Some(p) = self.pose_path(id) else {
            let p = self.root.join("lidar").join("training").join("pose");
            warnings.push(DatasetWarning::new(
                WarningKind::MissingPose,
                p,
                Some(id),
                "no pose directory: pose unknown",
            ));
            return None;
        };
        if !p.is_file() {
            warnings.push(DatasetWarning::new(
                WarningKind::MissingPose,
                p,
                Some(id),
                "no pose file: pose unknown",
            ));
            return None;
        }
        match read_pose(&p) {
            Ok(Ok(pose)) => Some(pose),
            Ok(Err(problem)) => {
                warnings.push(DatasetWarning::new(
                    WarningKind::BrokenPose,
                    p,
                    Some(id),
                    format!("{problem}: pose unknown"),
                ));
                None
            }
            Err(e) => {
                warnings.push(DatasetWarning::new(
                    WarningKind::BrokenPose,
                    p,
                    Some(id),
                    format!("{e}: pose unknown"),
                ));
                None
            }
        }
    }

    /// Load a frame; warnings (missing or broken pose, ...) are appended to `warnings`.
    pub fn load_frame_with_warnings(
        &self,
        id: u32,
        v: RadarVariant,
        warnings: &mut Vec<DatasetWarning>,
    ) -> Result<Frame, DatasetError> {
        let points = self.load_points(id, v)?;
        let calib = self.load_calib(id, v)?;
        let labels = self.load_labels(id, warnings)?;
        let pose = self.load_pose(id, warnings);
        Ok(Frame {
            id,
            points,
            labels,
            calib,
            pose,
        })
    }

    /// Load a frame, discarding warnings (use [`VodRoot::load_frame_with_warnings`] to see why a
    /// pose is `None`).
    pub fn load_frame(&self, id: u32, v: RadarVariant) -> Result<Frame, DatasetError> {
        self.load_frame_with_warnings(id, v, &mut Vec::new())
    }

    /// The ids of `ImageSets/<split>.txt`, `None` when the file does not exist.
    pub fn image_set(&self, split: Split) -> Result<Option<Vec<u32>>, DatasetError> {
        let Some(d) = &self.layout.image_sets else {
            return Ok(None);
        };
        let p = d.join(format!("{}.txt", split.name()));
        if !p.is_file() {
            return Ok(None);
        }
        let text = std::fs::read_to_string(&p).map_err(|e| DatasetError::io(&p, e))?;
        parse_image_set(&p, &text).map(Some)
    }
}
