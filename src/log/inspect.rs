//! A summary of a ratrack log (`vod2mcap --inspect`): its metadata, channels and what its
//! frames hold, counted by reading every complete frame.

use std::fmt;
use std::path::{Path, PathBuf};

use super::{LogError, LogMetadata, LogReader};

/// What a log holds; its `Display` is the `--inspect` listing.
#[derive(Debug, Clone)]
pub struct LogSummary {
    pub path: PathBuf,
    pub metadata: LogMetadata,
    pub topics: Vec<String>,
    pub frames: usize,
    /// First and last frame id read.
    pub frame_span: Option<(u32, u32)>,
    pub points: usize,
    pub labelled_frames: usize,
    pub objects: usize,
    pub moving_objects: usize,
    pub frames_without_pose: usize,
    pub tracked_frames: usize,
    pub has_tracker_config: bool,
    /// The reader's warning when the file is cut off.
    pub truncation: Option<String>,
}

/// Read `path` through and count. A log whose metadata promises frames but that yields none
/// (and is not cut off) is an error.
pub fn summarize(path: &Path) -> Result<LogSummary, LogError> {
    let r = LogReader::open(path)?;
    let mut s = LogSummary {
        path: path.to_path_buf(),
        metadata: r.metadata().clone(),
        topics: r.channels().iter().map(|c| c.topic.clone()).collect(),
        frames: 0,
        frame_span: None,
        points: 0,
        labelled_frames: 0,
        objects: 0,
        moving_objects: 0,
        frames_without_pose: 0,
        tracked_frames: 0,
        has_tracker_config: r.tracker_config().is_some(),
        truncation: None,
    };
    let mut frames = r.frames();
    for f in frames.by_ref() {
        let f = f?;
        s.frames += 1;
        let first = s.frame_span.map_or(f.frame_id, |(a, _)| a);
        s.frame_span = Some((first, f.frame_id));
        s.points += f.points.len();
        s.labelled_frames += usize::from(f.labelled);
        s.objects += f.labels.len();
        s.moving_objects += f.labels.iter().filter(|l| l.moving == Some(true)).count();
        s.frames_without_pose += usize::from(f.pose.is_none());
        s.tracked_frames += usize::from(f.tracks.is_some());
    }
    s.truncation = frames.truncation().map(|t| t.to_string());
    if s.frames == 0 && s.metadata.frame_count > 0 && s.truncation.is_none() {
        return Err(LogError::Corrupt {
            path: path.to_path_buf(),
            reason: format!(
                "no frames although the metadata says {}",
                s.metadata.frame_count
            ),
        });
    }
    Ok(s)
}

impl fmt::Display for LogSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let md = &self.metadata;
        writeln!(f, "{}", self.path.display())?;
        writeln!(
            f,
            "  {} clip {} (split {}), frames {:05}..{:05} ({} written), {}, from {}",
            md.dataset,
            md.clip,
            md.split.map_or("-", |s| s.name()),
            md.first_frame,
            md.last_frame,
            md.frame_count,
            md.radar_variant.name(),
            md.source_root
        )?;
        writeln!(
            f,
            "  converter {} {} (MCAP library `{}`)",
            md.converter, md.converter_version, md.library
        )?;
        writeln!(f, "  channels: {}", self.topics.join(", "))?;
        match self.frame_span {
            Some((a, b)) => writeln!(
                f,
                "  {} frames ({a:05}..{b:05}), {} radar points ({:.1}/frame)",
                self.frames,
                self.points,
                self.points as f64 / self.frames as f64
            )?,
            None => writeln!(f, "  0 frames")?,
        }
        writeln!(
            f,
            "  {} labelled frames, {} objects ({} moving), {} frames without ego pose",
            self.labelled_frames, self.objects, self.moving_objects, self.frames_without_pose
        )?;
        if self.tracked_frames > 0 || self.has_tracker_config {
            writeln!(f, "  tracker output in {} frames", self.tracked_frames)?;
        }
        Ok(())
    }
}
