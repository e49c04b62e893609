//! VoD → ratrack log conversion (what `vod2mcap` runs), all-or-nothing across clips.

use std::path::PathBuf;

use super::{ClipInfo, LogError, LogWriterOptions, PendingLog, VodLogWriter};
use crate::dataset::{
    Calib, CalibFile, Clip, DatasetError, DatasetWarning, Frame, RadarVariant, VodRoot,
};

/// Loads frames like [`VodRoot::load_frame_with_warnings`] (same checks, same order), but
/// parses the two calib files only when their text differs from the previous frame's: VoD
/// ships the same calibration in every frame, and parsing it was a tenth of the conversion.
struct FrameLoader<'a> {
    root: &'a VodRoot,
    variant: RadarVariant,
    last_calib: Option<(String, Option<String>, Calib)>,
}

impl<'a> FrameLoader<'a> {
    fn new(root: &'a VodRoot, variant: RadarVariant) -> Self {
        Self {
            root,
            variant,
            last_calib: None,
        }
    }

    fn calib(&mut self, id: u32) -> Result<Calib, DatasetError> {
        let read = |p: &std::path::Path| {
            std::fs::read_to_string(p).map_err(|source| DatasetError::Io {
                path: p.to_path_buf(),
                source,
            })
        };
        let rp = self.root.radar_calib_path(id, self.variant);
        if !rp.is_file() {
            return Err(DatasetError::Missing {
                path: rp,
                what: "radar calib file",
            });
        }
        let radar = read(&rp)?;
        let lidar = match self.root.lidar_calib_path(id).filter(|p| p.is_file()) {
            Some(lp) => Some((read(&lp)?, lp)),
            None => None,
        };
        if let Some((r, l, c)) = &self.last_calib {
            if *r == radar && l.as_deref() == lidar.as_ref().map(|(t, _)| t.as_str()) {
                return Ok(c.clone());
            }
        }
        let rf = CalibFile::parse(&rp, &radar)?;
        let lf = match &lidar {
            Some((text, lp)) => Some(CalibFile::parse(lp, text)?),
            None => None,
        };
        let calib = Calib::from_files(&rf, lf.as_ref())?;
        self.last_calib = Some((radar, lidar.map(|(t, _)| t), calib.clone()));
        Ok(calib)
    }

    fn load(&mut self, id: u32, warnings: &mut Vec<DatasetWarning>) -> Result<Frame, DatasetError> {
        let points = self.root.load_points(id, self.variant)?;
        let calib = self.calib(id)?;
        let labels = self.root.load_labels(id, warnings)?;
        let pose = self.root.load_pose(id, warnings);
        Ok(Frame {
            id,
            points,
            labels,
            calib,
            pose,
        })
    }
}

/// One output log: the frames of one clip.
#[derive(Debug, Clone)]
pub struct ConvertJob {
    pub clip: Clip,
    /// Frame ids to convert, ascending (all with a radar scan).
    pub frames: Vec<u32>,
    pub out: PathBuf,
}

#[derive(Debug, Clone)]
pub struct ConvertOptions {
    pub variant: RadarVariant,
    /// Recorded as the `source_root` metadata.
    pub source_root: String,
    pub writer: LogWriterOptions,
    /// Load and encode on a second thread (the default in `vod2mcap`); `false` does all the
    /// work on the calling thread (same output bytes).
    pub prefetch: bool,
}

#[derive(Debug, thiserror::Error)]
pub enum ConvertError {
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error(transparent)]
    Log(#[from] LogError),
}

/// Convert every job into a finished, not yet committed log (see [`PendingLog::commit`]):
/// on any error nothing is left behind. `on_frame` is called for each frame as it is
/// converted, with the dataset's warnings about it (for progress and printing).
///
/// A loader thread reads and parses the next frames while this thread encodes and
/// compresses; the output order (and bytes) do not depend on it.
pub fn convert(
    root: &VodRoot,
    jobs: &[ConvertJob],
    options: &ConvertOptions,
    mut on_frame: impl FnMut(&ConvertJob, u32, &[DatasetWarning]),
) -> Result<Vec<PendingLog>, ConvertError> {
    let mut pending = Vec::with_capacity(jobs.len());
    for job in jobs {
        let (first, last) = match (job.frames.first(), job.frames.last()) {
            (Some(&a), Some(&b)) => (a, b),
            _ => {
                return Err(LogError::Usage {
                    path: job.out.clone(),
                    reason: format!("no frames to convert for {}", job.clip.name),
                }
                .into())
            }
        };
        let info = ClipInfo {
            dataset: "View-of-Delft".into(),
            clip: job.clip.name.clone(),
            split: Some(job.clip.split),
            first_frame: first,
            last_frame: last,
            frame_count: job.frames.len(),
            radar_variant: options.variant,
            source_root: options.source_root.clone(),
        };
        let mut w = VodLogWriter::create(&job.out, info, &options.writer)?;
        let encode_err = |reason: String| {
            ConvertError::from(LogError::Write {
                path: job.out.clone(),
                reason,
            })
        };
        if !options.prefetch {
            let mut loader = FrameLoader::new(root, options.variant);
            let mut encoder = w.encoder();
            for &id in &job.frames {
                let mut warnings = Vec::new();
                let frame = loader.load(id, &mut warnings);
                on_frame(job, id, &warnings);
                let texts: Vec<String> = warnings
                    .iter()
                    .map(|w| format!("{}: {}", w.path.display(), w.reason))
                    .collect();
                let enc = encoder.encode(&frame?, &texts).map_err(encode_err)?;
                w.write_encoded(&enc)?;
            }
        } else {
            std::thread::scope(|scope| -> Result<(), ConvertError> {
                let (tx, rx) = std::sync::mpsc::sync_channel(16);
                let variant = options.variant;
                let mut encoder = w.encoder();
                let path = job.out.clone();
                // The loader reads, parses and encodes; this thread writes and compresses.
                scope.spawn(move || {
                    let mut loader = FrameLoader::new(root, variant);
                    for &id in &job.frames {
                        let mut warnings = Vec::new();
                        let encoded = loader
                            .load(id, &mut warnings)
                            .map_err(ConvertError::from)
                            .and_then(|frame| {
                                let texts: Vec<String> = warnings
                                    .iter()
                                    .map(|w| format!("{}: {}", w.path.display(), w.reason))
                                    .collect();
                                encoder.encode(&frame, &texts).map_err(|reason| {
                                    LogError::Write {
                                        path: path.clone(),
                                        reason,
                                    }
                                    .into()
                                })
                            });
                        let failed = encoded.is_err();
                        if tx.send((id, encoded, warnings)).is_err() || failed {
                            break;
                        }
                    }
                });
                // Dropping `rx` on an early return stops the loader.
                for (id, encoded, warnings) in rx {
                    on_frame(job, id, &warnings);
                    w.write_encoded(&encoded?)?;
                }
                Ok(())
            })?;
        }
        if w.frames_written() != job.frames.len() {
            return Err(LogError::Write {
                path: job.out.clone(),
                reason: format!(
                    "{} of {} frames converted",
                    w.frames_written(),
                    job.frames.len()
                ),
            }
            .into());
        }
        pending.push(w.finish_pending()?);
    }
    Ok(pending)
}

/// Where the logs of a selection go: one file (the selection must lie in one clip) or one
/// `<clip>.mcap` per clip in a directory.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum OutputTarget {
    File(PathBuf),
    Dir(PathBuf),
}

/// One [`ConvertJob`] per selected clip. `Err` (a usage error) when a single output file is
/// asked for a selection that spans several clips.
pub fn plan_jobs(
    selected: Vec<(Clip, Vec<u32>)>,
    target: &OutputTarget,
) -> Result<Vec<ConvertJob>, String> {
    if let OutputTarget::File(out) = target {
        if selected.len() > 1 {
            let names: Vec<_> = selected.iter().map(|(c, _)| c.name.as_str()).collect();
            return Err(format!(
                "--out {} writes one clip, but the selection spans {} clips ({}): use --out-dir",
                out.display(),
                names.len(),
                names.join(", ")
            ));
        }
    }
    Ok(selected
        .into_iter()
        .map(|(clip, frames)| {
            let out = match target {
                OutputTarget::File(f) => f.clone(),
                OutputTarget::Dir(d) => d.join(format!("{}.mcap", clip.name)),
            };
            ConvertJob { clip, frames, out }
        })
        .collect())
}

/// [`convert`], then commit every log (each appears only now, complete). When the output
/// directory did not exist and the conversion fails, it is removed again (if still empty).
/// Returns the committed paths, in job order.
pub fn convert_and_commit(
    root: &VodRoot,
    jobs: &[ConvertJob],
    options: &ConvertOptions,
    target: &OutputTarget,
    on_frame: impl FnMut(&ConvertJob, u32, &[DatasetWarning]),
) -> Result<Vec<PathBuf>, ConvertError> {
    let created_dir = match target {
        OutputTarget::Dir(d) if !d.exists() => Some(d.clone()),
        _ => None,
    };
    let pending = match convert(root, jobs, options, on_frame) {
        Ok(p) => p,
        Err(e) => {
            if let Some(d) = created_dir {
                let _ = std::fs::remove_dir(d); // only if still empty
            }
            return Err(e);
        }
    };
    let mut paths = Vec::with_capacity(pending.len());
    for p in pending {
        let path = p.path().to_path_buf();
        p.commit()?;
        paths.push(path);
    }
    Ok(paths)
}
