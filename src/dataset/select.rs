//! Which frames a tool works on: a choice of clips, a split or a frame range, resolved against
//! the clip table and the radar scans present (what `vod2mcap --clip/--split/--frames` asks
//! for), and the per-clip file inventory of a root (`vod2mcap --list`).

use std::collections::BTreeMap;
use std::fmt;
use std::path::PathBuf;

use super::{Clip, DatasetWarning, RadarVariant, Split, VodRoot};

/// The frames asked for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FrameSelection {
    /// These clips, by name, in the order given (repeats ignored).
    Clips(Vec<String>),
    /// Every clip of a split.
    Split(Split),
    /// Frame ids `first..=last`, grouped by the clips they fall in.
    Frames(u32, u32),
}

/// Why a selection could not be made.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SelectError {
    /// The request itself is wrong (an unknown clip, a malformed range): a usage error.
    #[error("{0}")]
    Usage(String),
    /// The request is fine but the root holds no such frames; `warnings` as in [`Selected`].
    #[error("{message}")]
    Empty {
        message: String,
        warnings: Vec<String>,
    },
}

/// The frames found for a [`FrameSelection`]: per clip, the ascending ids that have a radar
/// scan of the chosen variant; plus what was noticed on the way (missing scans, frames that
/// belong to no clip), for the caller to print.
#[derive(Debug, Clone, Default)]
pub struct Selected {
    pub clips: Vec<(Clip, Vec<u32>)>,
    pub warnings: Vec<String>,
}

impl Selected {
    pub fn frame_count(&self) -> usize {
        self.clips.iter().map(|(_, ids)| ids.len()).sum()
    }
}

/// `A..B`, `A..=B` or `A-B`, inclusive.
pub fn parse_frame_range(s: &str) -> Result<(u32, u32), String> {
    let (a, b) = s
        .split_once("..=")
        .or_else(|| s.split_once(".."))
        .or_else(|| s.split_once('-'))
        .ok_or_else(|| format!("--frames '{s}': expected A..B"))?;
    let num = |t: &str| {
        t.trim()
            .parse::<u32>()
            .map_err(|_| format!("--frames '{s}': '{t}' is not a frame id"))
    };
    let (a, b) = (num(a)?, num(b)?);
    if a > b {
        return Err(format!("--frames '{s}': {a} is after {b}"));
    }
    Ok((a, b))
}

/// Resolve `selection` on `root` for the radar `variant`. Missing radar scans are warned about
/// and skipped; a selection with no radar frame at all is [`SelectError::Empty`].
pub fn select(
    root: &VodRoot,
    selection: &FrameSelection,
    variant: RadarVariant,
) -> Result<Selected, SelectError> {
    let table = root.clips();
    let (clips, range): (Vec<Clip>, Option<(u32, u32)>) = match selection {
        FrameSelection::Clips(names) => {
            let mut v: Vec<Clip> = Vec::new();
            for name in names {
                let c = table
                    .get(name)
                    .map_err(|e| SelectError::Usage(e.to_string()))?;
                if !v.iter().any(|x| x.name == c.name) {
                    v.push(c.clone());
                }
            }
            (v, None)
        }
        FrameSelection::Split(split) => (table.in_split(*split).cloned().collect(), None),
        FrameSelection::Frames(a, b) => {
            (table.overlapping(*a, *b).cloned().collect(), Some((*a, *b)))
        }
    };
    let mut dataset_warnings: Vec<DatasetWarning> = Vec::new();
    let mut out = Selected::default();
    for c in clips {
        let ids: Vec<u32> = root
            .frame_ids_in_variant(&c, variant, &mut dataset_warnings)
            .into_iter()
            .filter(|id| range.is_none_or(|(a, b)| (a..=b).contains(id)))
            .collect();
        if !ids.is_empty() {
            out.clips.push((c, ids));
        }
    }
    for w in &dataset_warnings {
        if range.is_none_or(|(a, b)| w.frame.is_none_or(|f| (a..=b).contains(&f))) {
            out.warnings.push(w.to_string());
        }
    }
    if let Some((a, b)) = range {
        let outside = (a..=b).filter(|&f| table.by_frame(f).is_none()).count();
        if outside > 0 {
            out.warnings.push(format!(
                "warning: {}: {outside} of frames {a}..{b} belong to no clip of the clip table ({}): skipped",
                root.path().display(),
                table.source()
            ));
        }
        if out.frame_count() == 0 {
            let message = format!("{}: no radar frames in {a}..{b}", root.path().display());
            return Err(SelectError::Empty {
                message,
                warnings: out.warnings,
            });
        }
    }
    if out.clips.is_empty() {
        let message = format!(
            "{}: the selection holds no radar frames ({})",
            root.path().display(),
            variant.name()
        );
        return Err(SelectError::Empty {
            message,
            warnings: out.warnings,
        });
    }
    Ok(out)
}

/// Column names of the [`Inventory`], in order.
pub const INVENTORY_COLUMNS: [&str; 7] = [
    "radar",
    "radar_3frames",
    "radar_5frames",
    "label_2",
    "label_2_tracking",
    "pose",
    "calib",
];

/// One clip's row of the [`Inventory`]: its files per [`INVENTORY_COLUMNS`] (`None`: the
/// folder is absent).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct InventoryRow {
    pub clip: Clip,
    pub files: [Option<usize>; 7],
}

/// What a VoD root holds, clip by clip (`vod2mcap --list`); its `Display` is the listing.
#[derive(Debug, Clone)]
pub struct Inventory {
    pub root: PathBuf,
    pub present: Vec<&'static str>,
    pub clip_table: String,
    pub clip_count: usize,
    pub clip_frames: usize,
    /// Ordered by first frame.
    pub rows: Vec<InventoryRow>,
}

fn count_files(dir: Option<PathBuf>, clip: &Clip, ext: &str) -> Option<usize> {
    let d = dir?;
    Some(
        clip.frames()
            .filter(|id| d.join(format!("{id:05}.{ext}")).is_file())
            .count(),
    )
}

/// The inventory of `root`, restricted to the named clips (when any) and to a split.
pub fn inventory(root: &VodRoot, clips: &[String], split: Option<Split>) -> Inventory {
    let l = root.layout();
    let variants = [
        RadarVariant::Single,
        RadarVariant::Accumulated3,
        RadarVariant::Accumulated5,
    ];
    let mut rows: BTreeMap<u32, InventoryRow> = BTreeMap::new();
    for clip in root.clips().clips() {
        if !clips.is_empty() && !clips.contains(&clip.name) {
            continue;
        }
        if split.is_some_and(|s| s != clip.split) {
            continue;
        }
        let radar = variants.map(|v| {
            count_files(
                l.radar_tree(v).map(|t| t.join("training").join("velodyne")),
                clip,
                "bin",
            )
        });
        let calib = l.radar.as_ref().map(|r| r.join("training").join("calib"));
        let files = [
            radar[0],
            radar[1],
            radar[2],
            count_files(l.label_2.clone(), clip, "txt"),
            count_files(l.label_2_tracking.clone(), clip, "txt"),
            count_files(l.pose.clone(), clip, "json"),
            count_files(calib, clip, "txt"),
        ];
        rows.insert(
            clip.first,
            InventoryRow {
                clip: clip.clone(),
                files,
            },
        );
    }
    Inventory {
        root: root.path().to_path_buf(),
        present: l.present(),
        clip_table: root.clips().source().to_string(),
        clip_count: root.clips().len(),
        clip_frames: root.clips().frame_count(),
        rows: rows.into_values().collect(),
    }
}

impl fmt::Display for Inventory {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "VoD root: {}", self.root.display())?;
        writeln!(f, "present: {}", self.present.join(", "))?;
        writeln!(
            f,
            "clip table: {} ({} clips, {} frames)",
            self.clip_table, self.clip_count, self.clip_frames
        )?;
        writeln!(
            f,
            "{:<10} {:>11} {:>5} {:>5}  {}",
            "clip",
            "frames",
            "n",
            "split",
            INVENTORY_COLUMNS.join(" ")
        )?;
        for r in &self.rows {
            let cells: Vec<String> = r
                .files
                .iter()
                .zip(INVENTORY_COLUMNS)
                .map(|(c, name)| {
                    let s = c.map_or("-".to_string(), |n| n.to_string());
                    format!("{s:>w$}", w = name.len())
                })
                .collect();
            writeln!(
                f,
                "{:<10} {:>11} {:>5} {:>5}  {}",
                r.clip.name,
                format!("{:05}-{:05}", r.clip.first, r.clip.last),
                r.clip.len(),
                r.clip.split.name(),
                cells.join(" ")
            )?;
        }
        writeln!(f, "(file counts per clip; '-' = folder absent)")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_ranges() {
        assert_eq!(parse_frame_range("544..700"), Ok((544, 700)));
        assert_eq!(parse_frame_range("544..=700"), Ok((544, 700)));
        assert_eq!(parse_frame_range("544-700"), Ok((544, 700)));
        assert!(parse_frame_range("700..544").unwrap_err().contains("after"));
        assert!(parse_frame_range("a..5")
            .unwrap_err()
            .contains("not a frame id"));
        assert!(parse_frame_range("5").is_err());
    }
}
