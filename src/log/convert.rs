//! VoD → ratrack log conversion (what `vod2mcap` runs), all-or-nothing across clips.

use std::path::PathBuf;

use super::{ClipInfo, LogError, LogWriterOptions, PendingLog, VodLogWriter};
use crate::dataset::{Clip, DatasetError, DatasetWarning, RadarVariant, VodRoot};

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
                return Err(LogError::Usage { path: job.out.clone(), reason: format!("no frames to convert for {}", job.clip.name) }.into())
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
        std::thread::scope(|scope| -> Result<(), ConvertError> {
            let (tx, rx) = std::sync::mpsc::sync_channel(16);
            let variant = options.variant;
            let mut encoder = w.encoder();
            let path = job.out.clone();
            // The loader reads, parses and encodes; this thread writes and compresses.
            scope.spawn(move || {
                for &id in &job.frames {
                    let mut warnings = Vec::new();
                    let encoded = root.load_frame_with_warnings(id, variant, &mut warnings).map_err(ConvertError::from).and_then(|frame| {
                        let texts: Vec<String> =
                            warnings.iter().map(|w| format!("{}: {}", w.path.display(), w.reason)).collect();
                        encoder.encode(&frame, &texts).map_err(|reason| LogError::Write { path: path.clone(), reason }.into())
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
        if w.frames_written() != job.frames.len() {
            return Err(LogError::Write {
                path: job.out.clone(),
                reason: format!("{} of {} frames converted", w.frames_written(), job.frames.len()),
            }
            .into());
        }
        pending.push(w.finish_pending()?);
    }
    Ok(pending)
}
