//! Reading a ratrack log back frame by frame.

use std::collections::{BTreeMap, HashMap};
use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use mcap::records::Record;
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use mcap::McapError;
use nalgebra::Matrix4;

use super::records::{
    self, FrameInfo, LabelObjects, PoseStatus, FRAME_INFO_SCHEMA_NAME, LABEL_OBJECTS_SCHEMA_NAME,
};
use super::tracks::{
    SegmentationRecord, TracksRecord, TOPIC_CONFIG, TOPIC_SEGMENTATION, TOPIC_TRACKS,
};
use super::vod::ClipInfo;
use super::{
    ChannelDef, LogError, FORMAT, METADATA_CALIBRATION, METADATA_NAME, TOPIC_BOXES, TOPIC_FRAME,
    TOPIC_OBJECTS, TOPIC_POINTS, TOPIC_TF,
};
use crate::dataset::{Calib, Frame, ObjectLabel, Pose, RadarBox, RadarPoint};

/// The channels a ratrack log must have, with their schema names.
const REQUIRED: [(&str, &str); 5] = [
    (TOPIC_FRAME, FRAME_INFO_SCHEMA_NAME),
    (TOPIC_POINTS, "foxglove.PointCloud"),
    (TOPIC_TF, "foxglove.FrameTransform"),
    (TOPIC_BOXES, "foxglove.SceneUpdate"),
    (TOPIC_OBJECTS, LABEL_OBJECTS_SCHEMA_NAME),
];

/// The `ratrack` metadata record of a log, parsed: the clip it holds (the writer's
/// [`ClipInfo`], reachable through `Deref`: `meta.clip`, `meta.first_frame`, ...) plus what the
/// reader learns about the file.
#[derive(Debug, Clone, PartialEq)]
pub struct LogMetadata {
    pub info: ClipInfo,
    pub format: String,
    pub converter: String,
    pub converter_version: String,
    /// The `calibration` record (first frame), when present.
    pub calibration: Option<Calib>,
    /// The MCAP header's `library` string.
    pub library: String,
    /// Whether the file has a summary section (false for a cut-off file).
    pub has_summary: bool,
}

impl std::ops::Deref for LogMetadata {
    type Target = ClipInfo;
    fn deref(&self) -> &ClipInfo {
        &self.info
    }
}

/// One message as stored, for copying into an output log.
#[derive(Debug, Clone)]
pub struct RawMessage {
    pub channel: Arc<ChannelDef>,
    pub sequence: u32,
    pub log_time: u64,
    pub publish_time: u64,
    pub data: Vec<u8>,
}

/// One frame of a ratrack log.
#[derive(Debug, Clone)]
pub struct LogFrame {
    pub clip: String,
    pub frame_id: u32,
    pub timestamp_ns: u64,
    /// Exactly the `.bin` values, in file order.
    pub points: Vec<RadarPoint>,
    /// The ego pose odom ← radar (maps radar points into the odom frame:
    /// `odom_camera · t_camera_radar`); `None` when the frame's pose file is missing or broken.
    pub pose: Option<Matrix4<f64>>,
    /// The three camera poses (odom/map/UTM ← camera), exactly as read from the pose file.
    pub camera_pose: Option<Pose>,
    pub calib: Calib,
    /// Whether the frame has labels (false for test frames without a label file).
    pub labelled: bool,
    /// Labels in file order.
    pub labels: Vec<ObjectLabel>,
    /// The radar-frame box of each label, parallel to `labels`.
    pub label_boxes: Vec<RadarBox>,
    /// Dataset warnings recorded at conversion.
    pub warnings: Vec<String>,
    pub segmentation: Option<SegmentationRecord>,
    pub tracks: Option<TracksRecord>,
    /// Every message of the frame as stored (`/ratrack/config` excluded), for [`LogWriter::copy_frame`](super::LogWriter::copy_frame).
    pub raw: Vec<RawMessage>,
}

impl LogFrame {
    /// The frame as the dataset reader would have returned it, so dataset utilities
    /// ([`EgoGate`](crate::dataset::EgoGate), [`Frame::radar_boxes`]) apply to log frames too.
    pub fn to_frame(&self) -> Frame {
        Frame {
            id: self.frame_id,
            points: self.points.clone(),
            labels: self.labelled.then(|| self.labels.clone()),
            calib: self.calib.clone(),
            pose: self.camera_pose,
        }
    }

    /// The frame's labels with their radar-frame boxes.
    pub fn labelled_boxes(&self) -> impl Iterator<Item = (&ObjectLabel, &RadarBox)> {
        self.labels.iter().zip(&self.label_boxes)
    }
}

/// Where a cut-off or damaged log stopped being readable.
#[derive(Debug, Clone, PartialEq)]
pub struct Truncation {
    pub path: PathBuf,
    /// Number of complete frames read.
    pub frames_read: usize,
    /// The last complete frame.
    pub last_frame: Option<u32>,
    /// The frame that was being read and was dropped because it is incomplete.
    pub dropped_frame: Option<u32>,
    pub file_len: u64,
    pub reason: String,
}

impl fmt::Display for Truncation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}: log is cut off ({}; file is {} bytes): ",
            self.path.display(),
            self.reason,
            self.file_len
        )?;
        match self.last_frame {
            Some(l) => write!(
                f,
                "read {} complete frames, stopped after frame {l:05}",
                self.frames_read
            )?,
            None => write!(f, "no complete frame")?,
        }
        if let Some(d) = self.dropped_frame {
            write!(f, "; incomplete frame {d:05} dropped")?;
        }
        Ok(())
    }
}

enum Data {
    Mmap(memmap2::Mmap),
    Empty,
}

impl Data {
    fn bytes(&self) -> &[u8] {
        match self {
            Data::Mmap(m) => m,
            Data::Empty => &[],
        }
    }
}

/// An open ratrack log. Memory-maps the file; frames are decoded one at a time.
pub struct LogReader {
    path: PathBuf,
    data: Data,
    metadata: LogMetadata,
    records: Vec<(String, BTreeMap<String, String>)>,
    channels: Vec<ChannelDef>,
    tracker_config: Option<serde_json::Value>,
}

/// Records of an MCAP in file order, chunks flattened, with a record length limit so a damaged
/// length field cannot make it allocate without bound.
struct RecordIter<'a> {
    buf: &'a [u8],
    pos: usize,
    reader: LinearReader,
}

impl<'a> RecordIter<'a> {
    fn new(buf: &'a [u8]) -> Self {
        let limit = buf.len().max(1 << 30);
        let reader = LinearReader::new_with_options(
            LinearReaderOptions::default()
                .with_record_length_limit(limit)
                .with_validate_chunk_crcs(true)
                .with_validate_data_section_crc(true),
        );
        Self {
            buf,
            pos: 0,
            reader,
        }
    }

    fn next_record(&mut self) -> Option<Result<Record<'static>, McapError>> {
        while let Some(event) = self.reader.next_event() {
            match event {
                Ok(LinearReadEvent::ReadRequest(need)) => {
                    let n = need.min(self.buf.len() - self.pos);
                    self.reader
                        .insert(n)
                        .copy_from_slice(&self.buf[self.pos..self.pos + n]);
                    self.reader.notify_read(n);
                    self.pos += n;
                }
                Ok(LinearReadEvent::Record { data, opcode }) => {
                    return Some(mcap::parse_record(opcode, data).map(|r| r.into_owned()));
                }
                Err(e) => return Some(Err(e)),
            }
        }
        None
    }
}

/// Check that every uncompressed chunk's records lie inside the chunk. mcap 0.26's linear reader
/// subtracts an inner record's length from what is left of an uncompressed chunk unchecked: a
/// record (or record header) that overruns its chunk panics with an overflow in debug builds and
/// in release wraps and reads the rest of the file as chunk records. ratrack writes zstd chunks;
/// this guards damaged or foreign logs. A chunk that overruns the file is left to the reader
/// (a cut-off file).
fn check_uncompressed_chunks(b: &[u8]) -> Result<(), String> {
    let u64_at = |at: usize| -> Option<u64> {
        Some(u64::from_le_bytes(
            b.get(at..at.checked_add(8)?)?.try_into().ok()?,
        ))
    };
    let u32_at = |at: usize| -> Option<u32> {
        Some(u32::from_le_bytes(
            b.get(at..at.checked_add(4)?)?.try_into().ok()?,
        ))
    };
    let within = |start: usize, len: u64, end: usize| {
        usize::try_from(len)
            .ok()
            .and_then(|l| start.checked_add(l))
            .filter(|&e| e <= end)
    };
    let mut at = mcap::MAGIC.len();
    while let (Some(&opcode), Some(len)) = (b.get(at), u64_at(at + 1)) {
        let Some(end) = within(at + 9, len, b.len()) else {
            return Ok(());
        };
        // Chunk body: start, end and uncompressed size (u64), CRC (u32), compression (u32
        // length + bytes), records length (u64), records.
        let compression = at + 9 + 28;
        if opcode == mcap::records::op::CHUNK && u32_at(compression) == Some(0) {
            let records = compression + 4 + 8;
            if let Some(rend) = u64_at(compression + 4).and_then(|n| within(records, n, end)) {
                let mut q = records;
                while q < rend {
                    let next = u64_at(q + 1)
                        .filter(|_| q + 9 <= rend)
                        .and_then(|n| within(q + 9, n, rend));
                    match next {
                        Some(n) => q = n,
                        None => {
                            return Err(format!(
                                "the record at byte {q} overruns its chunk (chunk at byte {at}, records end at byte {rend})"
                            ))
                        }
                    }
                }
            }
        }
        at = end;
    }
    Ok(())
}

/// The file ends inside a record: cut off. (`UnexpectedEoc`, a chunk whose records do not
/// fill it, is damage, not a cut.)
fn is_truncation(e: &McapError) -> bool {
    matches!(e, McapError::UnexpectedEof)
}

/// Schemas and channels as they are read.
#[derive(Default)]
struct Channels {
    schemas: HashMap<u16, (String, String, Vec<u8>)>,
    channels: HashMap<u16, Arc<ChannelDef>>,
}

impl Channels {
    fn add_schema(&mut self, header: &mcap::records::SchemaHeader, data: &[u8]) {
        self.schemas.insert(
            header.id,
            (header.name.clone(), header.encoding.clone(), data.to_vec()),
        );
    }
    fn add_channel(&mut self, c: &mcap::records::Channel) -> Result<(), String> {
        let (schema_name, schema_encoding, schema_data) = if c.schema_id == 0 {
            (String::new(), String::new(), Vec::new())
        } else {
            match self.schemas.get(&c.schema_id) {
                Some(s) => s.clone(),
                None => {
                    return Err(format!(
                        "channel {} refers to unknown schema {}",
                        c.topic, c.schema_id
                    ))
                }
            }
        };
        self.channels.entry(c.id).or_insert_with(|| {
            Arc::new(ChannelDef {
                topic: c.topic.clone(),
                schema_name,
                schema_encoding,
                schema_data,
                message_encoding: c.message_encoding.clone(),
                metadata: c.metadata.clone(),
            })
        });
        Ok(())
    }
}

fn parse_matrix<const N: usize>(s: &str) -> Option<[f64; N]> {
    let v: Vec<f64> = from_json(s.as_bytes()).ok()?;
    v.try_into().ok()
}

impl LogReader {
    /// Open a ratrack log: checks it is MCAP, has the `ratrack` metadata and the ratrack
    /// channels, and reads the tracker configuration if present.
    pub fn open(path: impl AsRef<Path>) -> Result<Self, LogError> {
        let path = path.as_ref().to_path_buf();
        let file = std::fs::File::open(&path).map_err(|source| LogError::Io {
            path: path.clone(),
            source,
        })?;
        let len = file
            .metadata()
            .map_err(|source| LogError::Io {
                path: path.clone(),
                source,
            })?
            .len();
        let data = if len == 0 {
            Data::Empty
        } else {
            // SAFETY: the map is read-only; a log modified while it is being read can give
            // garbage records, which the MCAP parser reports as errors.
            let m = unsafe { memmap2::Mmap::map(&file) }.map_err(|source| LogError::Io {
                path: path.clone(),
                source,
            })?;
            Data::Mmap(m)
        };
        let bytes = data.bytes();
        if bytes.len() < mcap::MAGIC.len() || !bytes.starts_with(mcap::MAGIC) {
            let reason = if bytes.is_empty() {
                "the file is empty".to_string()
            } else {
                "no MCAP magic at the start".to_string()
            };
            return Err(LogError::NotMcap { path, reason });
        }
        check_uncompressed_chunks(bytes).map_err(|reason| LogError::Corrupt {
            path: path.clone(),
            reason,
        })?;
        let summary = mcap::Summary::read(bytes).ok().flatten();

        // Pre-scan: header, metadata, schemas and channels up to the first frame message.
        let mut library = String::new();
        let mut records = Vec::new();
        let mut chans = Channels::default();
        let mut tracker_config = None;
        let mut it = RecordIter::new(bytes);
        let mut cut_off = false;
        while let Some(rec) = it.next_record() {
            let rec = match rec {
                Ok(r) => r,
                Err(e) if is_truncation(&e) => {
                    cut_off = true;
                    break;
                }
                Err(e) => {
                    return Err(LogError::Corrupt {
                        path,
                        reason: e.to_string(),
                    })
                }
            };
            match rec {
                Record::Header(h) => library = h.library,
                Record::Metadata(m) => records.push((m.name, m.metadata)),
                Record::Schema { header, data } => chans.add_schema(&header, &data),
                Record::Channel(c) => {
                    chans.add_channel(&c).map_err(|reason| LogError::Corrupt {
                        path: path.clone(),
                        reason,
                    })?
                }
                Record::Message { header, data } => {
                    let topic = chans
                        .channels
                        .get(&header.channel_id)
                        .map(|c| c.topic.clone());
                    if topic.as_deref() == Some(TOPIC_CONFIG) {
                        let v: serde_json::Value =
                            from_json(&data).map_err(|e| LogError::BadMessage {
                                path: path.clone(),
                                frame: header.sequence,
                                topic: TOPIC_CONFIG.into(),
                                reason: e,
                            })?;
                        tracker_config = Some(v);
                    } else {
                        break;
                    }
                }
                Record::DataEnd(_) => break,
                _ => {}
            }
        }

        // All channels: the summary's if there is one, else those seen so far.
        let mut channels: Vec<ChannelDef> =
            chans.channels.values().map(|c| (**c).clone()).collect();
        if let Some(s) = &summary {
            for c in s.channels.values() {
                if !channels.iter().any(|d| d.topic == c.topic) {
                    let (schema_name, schema_encoding, schema_data) = match &c.schema {
                        Some(s) => (s.name.clone(), s.encoding.clone(), s.data.to_vec()),
                        None => (String::new(), String::new(), Vec::new()),
                    };
                    channels.push(ChannelDef {
                        topic: c.topic.clone(),
                        schema_name,
                        schema_encoding,
                        schema_data,
                        message_encoding: c.message_encoding.clone(),
                        metadata: c.metadata.clone(),
                    });
                }
            }
        }
        channels.sort_by(|a, b| a.topic.cmp(&b.topic));
        let topics = || {
            if channels.is_empty() {
                "no channels".to_string()
            } else {
                format!(
                    "channels: {}",
                    channels
                        .iter()
                        .map(|c| c.topic.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                )
            }
        };
        let writer = if library.is_empty() {
            String::new()
        } else {
            format!(", written by `{library}`")
        };

        let md = match records.iter().find(|(n, _)| n == METADATA_NAME) {
            Some((_, m)) => m,
            None if cut_off => {
                return Err(LogError::Corrupt {
                    path,
                    reason: format!(
                    "the file ({} bytes) is cut off before its `{METADATA_NAME}` metadata record",
                    bytes.len()
                ),
                })
            }
            None => {
                return Err(LogError::Foreign {
                    path,
                    reason: format!(
                        "no `{METADATA_NAME}` metadata record{writer} ({})",
                        topics()
                    ),
                })
            }
        };
        let get = |k: &str| md.get(k).cloned().unwrap_or_default();
        let format = get("format");
        if format != FORMAT {
            return Err(LogError::Foreign {
                path,
                reason: format!("unsupported format `{format}` (expected `{FORMAT}`)"),
            });
        }
        for (topic, schema) in REQUIRED {
            match channels.iter().find(|c| c.topic == topic) {
                None if cut_off => {
                    return Err(LogError::Corrupt {
                        path,
                        reason: format!(
                            "the file ({} bytes) is cut off before its channel {topic}",
                            bytes.len()
                        ),
                    })
                }
                None => {
                    return Err(LogError::Foreign {
                        path,
                        reason: format!("no channel {topic} ({})", topics()),
                    })
                }
                Some(c) if c.schema_name != schema => {
                    return Err(LogError::Foreign {
                        path,
                        reason: format!(
                            "channel {topic} has schema `{}` (expected `{schema}`)",
                            c.schema_name
                        ),
                    })
                }
                Some(_) => {}
            }
        }
        let bad_md = |k: &str| LogError::Foreign {
            path: path.clone(),
            reason: match md.get(k).map(|v| crate::util::check_path_component(v)) {
                Some(Err(why)) if k == "clip" => {
                    format!("metadata `clip` is not a safe file name: {why}")
                }
                _ => format!("metadata `{k}` is missing or invalid"),
            },
        };
        let calibration = records
            .iter()
            .find(|(n, _)| n == METADATA_CALIBRATION)
            .and_then(|(_, m)| {
                let p2: [f64; 12] = parse_matrix(m.get("p2")?)?;
                let t_camera_radar: [f64; 16] = parse_matrix(m.get("t_camera_radar")?)?;
                let t_camera_lidar: Option<[f64; 16]> =
                    m.get("t_camera_lidar").and_then(|s| parse_matrix(s));
                Some(
                    records::CalibRecord {
                        p2,
                        t_camera_radar,
                        t_camera_lidar,
                    }
                    .to_calib(),
                )
            });
        let metadata = LogMetadata {
            info: ClipInfo::from_metadata_record(md).map_err(bad_md)?,
            format,
            converter: get("converter"),
            converter_version: get("converter_version"),
            calibration,
            library,
            has_summary: summary.is_some(),
        };
        Ok(Self {
            path,
            data,
            metadata,
            records,
            channels,
            tracker_config,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn metadata(&self) -> &LogMetadata {
        &self.metadata
    }

    /// Every MCAP metadata record (name, entries), in file order.
    pub fn metadata_records(&self) -> &[(String, BTreeMap<String, String>)] {
        &self.records
    }

    /// Every channel of the log, sorted by topic.
    pub fn channels(&self) -> &[ChannelDef] {
        &self.channels
    }

    pub fn has_channel(&self, topic: &str) -> bool {
        self.channels.iter().any(|c| c.topic == topic)
    }

    /// The `/ratrack/config` message, when the log has one (replay output).
    pub fn tracker_config(&self) -> Option<&serde_json::Value> {
        self.tracker_config.as_ref()
    }

    /// Iterate the complete frames in file (= frame) order. A cut-off file ends the iteration
    /// early; [`Frames::truncation`] then says where. Damage other than a cut-off is an error.
    pub fn frames(&self) -> Frames<'_> {
        Frames {
            reader: self,
            it: RecordIter::new(self.data.bytes()),
            chans: Channels::default(),
            pending: Vec::new(),
            done: false,
            truncation: None,
            frames_read: 0,
            last_frame: None,
        }
    }

    /// Read every complete frame, with the truncation warning if the file is cut off.
    pub fn read_all(&self) -> Result<(Vec<LogFrame>, Option<Truncation>), LogError> {
        let mut frames = self.frames();
        let v = frames.by_ref().collect::<Result<Vec<_>, _>>()?;
        Ok((v, frames.truncation().cloned()))
    }
}

/// Iterator over the frames of a [`LogReader`].
pub struct Frames<'a> {
    reader: &'a LogReader,
    it: RecordIter<'a>,
    chans: Channels,
    /// Messages of the frame being read.
    pending: Vec<RawMessage>,
    done: bool,
    truncation: Option<Truncation>,
    frames_read: usize,
    last_frame: Option<u32>,
}

impl Frames<'_> {
    /// Set when the file was cut off: where reading stopped.
    pub fn truncation(&self) -> Option<&Truncation> {
        self.truncation.as_ref()
    }

    fn corrupt(&self, reason: String) -> LogError {
        LogError::Corrupt {
            path: self.reader.path.clone(),
            reason,
        }
    }

    fn finish_pending(&mut self) -> Option<Result<LogFrame, LogError>> {
        if self.pending.is_empty() {
            return None;
        }
        let msgs = std::mem::take(&mut self.pending);
        let res = decode_frame(&self.reader.path, msgs);
        if let Ok(f) = &res {
            self.frames_read += 1;
            self.last_frame = Some(f.frame_id);
        }
        Some(res)
    }
}

impl Iterator for Frames<'_> {
    type Item = Result<LogFrame, LogError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        loop {
            let rec = match self.it.next_record() {
                Some(Ok(r)) => r,
                Some(Err(e)) if is_truncation(&e) => {
                    self.done = true;
                    self.truncation = Some(Truncation {
                        path: self.reader.path.clone(),
                        frames_read: self.frames_read,
                        last_frame: self.last_frame,
                        dropped_frame: self.pending.first().map(|m| m.sequence),
                        file_len: self.reader.data.bytes().len() as u64,
                        reason: e.to_string(),
                    });
                    self.pending.clear();
                    return None;
                }
                Some(Err(e)) => {
                    self.done = true;
                    let reason = match self.last_frame {
                        Some(l) => format!("{e} (after frame {l:05})"),
                        None => e.to_string(),
                    };
                    return Some(Err(self.corrupt(reason)));
                }
                None => {
                    // Only reached after the end magic, i.e. the data section ended cleanly.
                    self.done = true;
                    return self.finish_pending();
                }
            };
            match rec {
                Record::Schema { header, data } => self.chans.add_schema(&header, &data),
                Record::Channel(c) => {
                    if let Err(reason) = self.chans.add_channel(&c) {
                        self.done = true;
                        return Some(Err(self.corrupt(reason)));
                    }
                }
                Record::Message { header, data } => {
                    let channel = match self.chans.channels.get(&header.channel_id) {
                        Some(c) => c.clone(),
                        None => {
                            self.done = true;
                            return Some(Err(self.corrupt(format!(
                                "message of frame {} on unknown channel {}",
                                header.sequence, header.channel_id
                            ))));
                        }
                    };
                    if channel.topic == TOPIC_CONFIG {
                        continue;
                    }
                    let msg = RawMessage {
                        channel,
                        sequence: header.sequence,
                        log_time: header.log_time,
                        publish_time: header.publish_time,
                        data: data.into_owned(),
                    };
                    let new_frame = self
                        .pending
                        .first()
                        .is_some_and(|m| m.sequence != msg.sequence);
                    if new_frame {
                        let out = self.finish_pending();
                        self.pending.push(msg);
                        if out.as_ref().is_some_and(|r| r.is_err()) {
                            self.done = true;
                        }
                        return out;
                    }
                    self.pending.push(msg);
                }
                Record::DataEnd(_) => {
                    self.done = true;
                    return self.finish_pending();
                }
                _ => {}
            }
        }
    }
}

fn decode_frame(path: &Path, msgs: Vec<RawMessage>) -> Result<LogFrame, LogError> {
    let frame = msgs[0].sequence;
    let bad = |topic: &str, reason: String| LogError::BadMessage {
        path: path.to_path_buf(),
        frame,
        topic: topic.to_string(),
        reason,
    };
    let one = |topic: &str| -> Result<Option<&RawMessage>, LogError> {
        let mut it = msgs.iter().filter(|m| m.channel.topic == topic);
        let first = it.next();
        if it.next().is_some() {
            return Err(bad(topic, "more than one message in the frame".into()));
        }
        Ok(first)
    };

    let info_msg = one(TOPIC_FRAME)?
        .ok_or_else(|| bad(TOPIC_FRAME, "the frame has no /vod/frame message".into()))?;
    let info: FrameInfo = from_json(&info_msg.data).map_err(|e| bad(TOPIC_FRAME, e))?;
    if info.frame != frame {
        return Err(bad(
            TOPIC_FRAME,
            format!(
                "frame field {} differs from the message sequence",
                info.frame
            ),
        ));
    }

    let points = match one(TOPIC_POINTS)? {
        Some(m) => records::decode_point_cloud(&m.data).map_err(|r| bad(TOPIC_POINTS, r))?,
        None => return Err(bad(TOPIC_POINTS, "missing".into())),
    };
    if points.len() != info.n_points {
        return Err(bad(
            TOPIC_POINTS,
            format!("{} points, /vod/frame says {}", points.len(), info.n_points),
        ));
    }

    let calib = info.calib.to_calib();
    let (labels, label_boxes) = match one(TOPIC_OBJECTS)? {
        Some(m) => {
            let lo: LabelObjects = from_json(&m.data).map_err(|e| bad(TOPIC_OBJECTS, e))?;
            if !info.labelled || lo.objects.len() != info.n_labels {
                return Err(bad(
                    TOPIC_OBJECTS,
                    format!(
                        "{} objects, /vod/frame says {}",
                        lo.objects.len(),
                        info.n_labels
                    ),
                ));
            }
            let boxes = lo
                .objects
                .iter()
                .map(|o| o.label.radar_box(&calib))
                .collect();
            (lo.objects.into_iter().map(|o| o.label).collect(), boxes)
        }
        None if info.labelled => {
            return Err(bad(
                TOPIC_OBJECTS,
                "missing although the frame is labelled".into(),
            ))
        }
        None => (Vec::new(), Vec::new()),
    };

    let segmentation = match one(TOPIC_SEGMENTATION)? {
        Some(m) => {
            let s: SegmentationRecord =
                from_json(&m.data).map_err(|e| bad(TOPIC_SEGMENTATION, e))?;
            if s.scores.len() != points.len() || s.moving.len() != points.len() {
                return Err(bad(
                    TOPIC_SEGMENTATION,
                    format!(
                        "{} scores / {} flags for {} points",
                        s.scores.len(),
                        s.moving.len(),
                        points.len()
                    ),
                ));
            }
            Some(s)
        }
        None => None,
    };
    let tracks = match one(TOPIC_TRACKS)? {
        Some(m) => {
            let t: TracksRecord = from_json(&m.data).map_err(|e| bad(TOPIC_TRACKS, e))?;
            if let Some(i) = t
                .objects
                .iter()
                .flat_map(|o| &o.points)
                .find(|&&i| i as usize >= points.len())
            {
                return Err(bad(
                    TOPIC_TRACKS,
                    format!("point index {i} out of range ({} points)", points.len()),
                ));
            }
            Some(t)
        }
        None => None,
    };

    let camera_pose = info.pose.as_ref().map(records::PoseRecord::to_pose);
    if (info.pose_status == PoseStatus::Valid) != camera_pose.is_some() {
        return Err(bad(
            TOPIC_FRAME,
            "pose_status contradicts the pose field".into(),
        ));
    }
    Ok(LogFrame {
        clip: info.clip,
        frame_id: frame,
        timestamp_ns: info_msg.log_time,
        points,
        // The same product as the converter's, so the same bits.
        pose: camera_pose.map(|p| p.odom_camera * calib.t_camera_radar),
        camera_pose,
        calib,
        labelled: info.labelled,
        labels,
        label_boxes,
        warnings: info.warnings,
        segmentation,
        tracks,
        raw: msgs,
    })
}

/// One JSON document of a log channel. serde_json's `float_roundtrip` feature (enabled in
/// Cargo.toml) parses every f64 correctly rounded, so what the writer serialized comes back
/// bit-exactly.
fn from_json<T: serde::de::DeserializeOwned>(bytes: &[u8]) -> Result<T, String> {
    serde_json::from_slice(bytes).map_err(|e| e.to_string())
}
