//! The clip table (VoD has no clip file on disk) and `ImageSets` split lists.
//!
//! The real table (24 clips, from the maintainers' table in VoD issue #107 and RaTrack's
//! `src/clips/`) ships as `datasets/vod_clips.csv` and is embedded in the library. A dataset
//! written by `vod-synth` carries its own table as `ROOT/ratrack_clips.csv` (same columns:
//! `name,first,last,split`; ids inclusive).

use std::path::Path;

use super::{Clip, DatasetError, Split};

/// The real VoD clip table, as shipped in `datasets/vod_clips.csv`.
pub const VOD_CLIPS_CSV: &str = include_str!("../../datasets/vod_clips.csv");

/// File name of a dataset's own clip table inside its root.
pub const CLIP_FILE_NAME: &str = "ratrack_clips.csv";

/// Clips sorted by first frame, without overlaps.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ClipTable {
    clips: Vec<Clip>,
    /// Where the table came from (a path, or "embedded VoD table").
    source: String,
}

#[derive(serde::Deserialize)]
struct Row {
    name: String,
    first: u32,
    last: u32,
    split: String,
}

impl ClipTable {
    /// The real VoD table embedded from `datasets/vod_clips.csv`.
    pub fn vod() -> Self {
        // The embedded file is checked by a unit test; it is not user input.
        Self::parse(Path::new("datasets/vod_clips.csv"), VOD_CLIPS_CSV)
            .map(|mut t| {
                t.source = "embedded VoD table (datasets/vod_clips.csv)".into();
                t
            })
            .unwrap_or_else(|e| panic!("embedded clip table is broken: {e}"))
    }

    /// Parse a clip CSV (`name,first,last,split` header). Errors name the file and line.
    pub fn parse(path: &Path, text: &str) -> Result<Self, DatasetError> {
        let mut rdr = csv::ReaderBuilder::new()
            .trim(csv::Trim::All)
            .from_reader(text.as_bytes());
        let mut clips = Vec::new();
        for rec in rdr.deserialize::<Row>() {
            let row = rec.map_err(|e| {
                let line = e.position().map(|p| p.line() as usize).unwrap_or(0);
                DatasetError::parse(path, line, format!("clip table: {e}"))
            })?;
            let line = clips.len() + 2;
            // Clip names become file names (`<clip>.mcap`, `results/<clip>/`).
            crate::util::check_path_component(&row.name)
                .map_err(|e| DatasetError::parse(path, line, format!("clip name: {e}")))?;
            let split: Split = row
                .split
                .parse()
                .map_err(|e: String| DatasetError::parse(path, line, e))?;
            if row.first > row.last {
                return Err(DatasetError::parse(
                    path,
                    line,
                    format!("clip {}: first {} > last {}", row.name, row.first, row.last),
                ));
            }
            clips.push((
                line,
                Clip {
                    name: row.name,
                    first: row.first,
                    last: row.last,
                    split,
                },
            ));
        }
        clips.sort_by_key(|(_, c)| c.first);
        for w in clips.windows(2) {
            if w[1].1.first <= w[0].1.last {
                return Err(DatasetError::parse(
                    path,
                    w[1].0,
                    format!("clip {} overlaps clip {}", w[1].1.name, w[0].1.name),
                ));
            }
        }
        let mut names: Vec<&str> = clips.iter().map(|(_, c)| c.name.as_str()).collect();
        names.sort_unstable();
        if let Some(d) = names.windows(2).find(|w| w[0] == w[1]) {
            return Err(DatasetError::parse(
                path,
                0,
                format!("clip name {} appears twice", d[0]),
            ));
        }
        Ok(Self {
            clips: clips.into_iter().map(|(_, c)| c).collect(),
            source: path.display().to_string(),
        })
    }

    pub fn read(path: &Path) -> Result<Self, DatasetError> {
        let text = std::fs::read_to_string(path).map_err(|e| DatasetError::io(path, e))?;
        Self::parse(path, &text)
    }

    /// Build from clips (sorted; overlaps are the caller's responsibility).
    pub fn from_clips(mut clips: Vec<Clip>, source: impl Into<String>) -> Self {
        clips.sort_by_key(|c| c.first);
        Self {
            clips,
            source: source.into(),
        }
    }

    /// The table as CSV text (the format [`ClipTable::parse`] reads).
    pub fn to_csv(&self) -> String {
        let mut s = String::from("name,first,last,split\n");
        for c in &self.clips {
            s.push_str(&format!(
                "{},{:05},{:05},{}\n",
                c.name,
                c.first,
                c.last,
                c.split.name()
            ));
        }
        s
    }

    pub fn clips(&self) -> &[Clip] {
        &self.clips
    }
    pub fn source(&self) -> &str {
        &self.source
    }
    pub fn len(&self) -> usize {
        self.clips.len()
    }
    pub fn is_empty(&self) -> bool {
        self.clips.is_empty()
    }

    /// The clip holding `frame`, if any (ids like VoD's 04048 belong to none).
    pub fn by_frame(&self, frame: u32) -> Option<&Clip> {
        let i = self.clips.partition_point(|c| c.first <= frame);
        i.checked_sub(1)
            .map(|i| &self.clips[i])
            .filter(|c| c.contains(frame))
    }

    pub fn by_name(&self, name: &str) -> Option<&Clip> {
        self.clips.iter().find(|c| c.name == name)
    }

    /// Like [`ClipTable::by_name`], with an error that lists the known clips.
    pub fn get(&self, name: &str) -> Result<&Clip, DatasetError> {
        self.by_name(name).ok_or_else(|| DatasetError::UnknownClip {
            name: name.to_string(),
            table: format!(
                "{}: {}",
                self.source,
                self.clips
                    .iter()
                    .map(|c| c.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        })
    }

    /// Clips of one split, in frame order.
    pub fn in_split(&self, split: Split) -> impl Iterator<Item = &Clip> {
        self.clips.iter().filter(move |c| c.split == split)
    }

    /// Clips that intersect the inclusive frame range `first..=last`.
    pub fn overlapping(&self, first: u32, last: u32) -> impl Iterator<Item = &Clip> {
        self.clips
            .iter()
            .filter(move |c| c.first <= last && c.last >= first)
    }

    /// Total frame ids covered by the table.
    pub fn frame_count(&self) -> usize {
        self.clips.iter().map(Clip::len).sum()
    }
}

/// Parse an `ImageSets/*.txt` list: one 5-digit id per line; blank lines ignored.
pub fn parse_image_set(path: &Path, text: &str) -> Result<Vec<u32>, DatasetError> {
    let mut ids = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let t = line.trim();
        if t.is_empty() {
            continue;
        }
        if !t.bytes().all(|b| b.is_ascii_digit()) {
            return Err(DatasetError::parse(
                path,
                i + 1,
                format!("'{t}' is not a frame id"),
            ));
        }
        ids.push(
            t.parse().map_err(|_| {
                DatasetError::parse(path, i + 1, format!("'{t}' is not a frame id"))
            })?,
        );
    }
    Ok(ids)
}

/// Format frame ids as an `ImageSets` list.
pub fn format_image_set(ids: &[u32]) -> String {
    let mut s = String::with_capacity(ids.len() * 6);
    for id in ids {
        s.push_str(&format!("{id:05}\n"));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedded_table_matches_vod() {
        let t = ClipTable::vod();
        assert_eq!(t.len(), 24);
        assert_eq!(t.frame_count(), 8682);
        let n = |s| t.in_split(s).map(Clip::len).sum::<usize>();
        assert_eq!(
            (n(Split::Train), n(Split::Val), n(Split::Test)),
            (5139, 1296, 2247)
        );
        assert_eq!(t.in_split(Split::Train).count(), 13);
        assert_eq!(t.by_frame(549).unwrap().name, "delft_2");
        assert_eq!(t.by_frame(0).unwrap().name, "delft_1");
        assert_eq!(t.by_frame(9930).unwrap().name, "delft_27");
        assert!(t.by_frame(4048).is_none());
        assert!(t.by_frame(5500).is_none());
        assert!(t.by_frame(9931).is_none());
        assert_eq!(t.by_name("delft_19").unwrap().first, 6759);
        let e = t.get("delft_5").unwrap_err().to_string();
        assert!(e.contains("delft_5") && e.contains("delft_4"), "{e}");
        assert_eq!(
            ClipTable::parse(Path::new("x"), &t.to_csv())
                .unwrap()
                .clips(),
            t.clips()
        );
        assert_eq!(t.overlapping(540, 550).count(), 2);
    }

    #[test]
    fn bad_tables() {
        let p = Path::new("r/ratrack_clips.csv");
        let e = ClipTable::parse(p, "name,first,last,split\na,0,10,train\nb,5,20,val\n")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("overlaps") && e.contains("r/ratrack_clips.csv:3"),
            "{e}"
        );
        let e = ClipTable::parse(p, "name,first,last,split\na,0,10,dev\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains(":2") && e.contains("dev"), "{e}");
        assert!(ClipTable::parse(p, "name,first,last,split\na,x,10,train\n").is_err());
        assert!(ClipTable::parse(p, "name,first,last,split\na,10,1,train\n").is_err());
    }

    #[test]
    fn image_sets() {
        let p = Path::new("ImageSets/train.txt");
        assert_eq!(
            parse_image_set(p, "00000\n00544\n\n").unwrap(),
            vec![0, 544]
        );
        assert_eq!(
            parse_image_set(p, &format_image_set(&[3, 12345])).unwrap(),
            vec![3, 12345]
        );
        let e = parse_image_set(p, "00001\nabc\n").unwrap_err().to_string();
        assert!(e.contains("train.txt:2"), "{e}");
    }
}
