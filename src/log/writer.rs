//! The generic MCAP writer: register channels, write messages at a frame's timestamp.

use std::collections::BTreeMap;
use std::io::{self, BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use mcap::records::{MessageHeader, Metadata};

use super::reader::{LogFrame, LogReader};
use super::{frame_time_ns, LogError};
use crate::util::AtomicFile;

/// zstd level of the chunks (zstd's own default). The benchmark baseline uses the same level.
pub const ZSTD_LEVEL: u32 = 3;
/// Target uncompressed chunk size.
pub const CHUNK_SIZE: u64 = 1 << 20;

/// Options of a [`LogWriter`].
#[derive(Debug, Clone)]
pub struct LogWriterOptions {
    /// The MCAP header's `library` string, e.g. `vod2mcap 0.1.0`.
    pub library: String,
    /// Target uncompressed chunk size in bytes (small values only make sense in tests).
    pub chunk_size: u64,
    /// zstd compression level.
    pub zstd_level: u32,
}

impl Default for LogWriterOptions {
    fn default() -> Self {
        Self {
            library: format!("ratrack {}", env!("CARGO_PKG_VERSION")),
            chunk_size: CHUNK_SIZE,
            zstd_level: ZSTD_LEVEL,
        }
    }
}

/// A channel of an output log, as returned by the `add_*_channel` methods.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct ChannelId(u16);

/// Everything that defines a channel: topic, schema, message encoding, channel metadata.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelDef {
    pub topic: String,
    /// Empty for a schemaless channel.
    pub schema_name: String,
    pub schema_encoding: String,
    pub schema_data: Vec<u8>,
    pub message_encoding: String,
    pub metadata: BTreeMap<String, String>,
}

impl ChannelDef {
    /// A Foxglove protobuf channel (`foxglove.PointCloud`, `foxglove.FrameTransform`, ...).
    pub fn protobuf<T: foxglove::Encode>(topic: &str) -> Self {
        let (schema_name, schema_encoding, schema_data) = match T::get_schema() {
            Some(s) => (s.name, s.encoding, s.data.into_owned()),
            None => (String::new(), String::new(), Vec::new()),
        };
        Self {
            topic: topic.to_string(),
            schema_name,
            schema_encoding,
            schema_data,
            message_encoding: T::get_message_encoding(),
            metadata: BTreeMap::new(),
        }
    }

    /// A JSON channel described by a JSON Schema.
    pub fn json(topic: &str, schema_name: &str, json_schema: &str) -> Self {
        Self {
            topic: topic.to_string(),
            schema_name: schema_name.to_string(),
            schema_encoding: "jsonschema".to_string(),
            schema_data: json_schema.as_bytes().to_vec(),
            message_encoding: "json".to_string(),
            metadata: BTreeMap::new(),
        }
    }
}

/// `AtomicFile` with `Seek`, which the MCAP writer needs to patch chunk headers.
struct AtomicSink(AtomicFile);

impl Write for AtomicSink {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.0.file().write(buf)
    }
    fn flush(&mut self) -> io::Result<()> {
        self.0.file().flush()
    }
}

impl Seek for AtomicSink {
    fn seek(&mut self, pos: SeekFrom) -> io::Result<u64> {
        self.0.file().seek(pos)
    }
}

/// Writes an MCAP log to a temporary file next to `path`; [`LogWriter::finish`] renames it
/// into place. Dropping the writer without `finish` leaves nothing behind.
///
/// Messages must be written frame by frame with non-decreasing frame ids (the reader groups
/// contiguous messages of one `sequence` into a frame); metadata should be written first.
pub struct LogWriter {
    path: PathBuf,
    inner: Option<mcap::Writer<BufWriter<AtomicSink>>>,
    topics: BTreeMap<String, (ChannelId, ChannelDef)>,
    last_sequence: Option<u32>,
    messages: u64,
    buf: Vec<u8>,
}

impl LogWriter {
    /// Start a log at `path` (created atomically on [`finish`](Self::finish)).
    pub fn create(path: impl AsRef<Path>, options: &LogWriterOptions) -> Result<Self, LogError> {
        let path = path.as_ref().to_path_buf();
        let file = AtomicFile::create(&path).map_err(|source| LogError::Io {
            path: path.clone(),
            source,
        })?;
        let inner = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(options.zstd_level)
            // Single-threaded zstd: identical bytes on every machine, and the 2-core CI has
            // nothing to spare anyway.
            .compression_threads(0)
            .chunk_size(Some(options.chunk_size))
            .library(options.library.clone())
            .create(BufWriter::with_capacity(1 << 16, AtomicSink(file)))
            .map_err(|e| LogError::Write {
                path: path.clone(),
                reason: e.to_string(),
            })?;
        Ok(Self {
            path,
            inner: Some(inner),
            topics: BTreeMap::new(),
            last_sequence: None,
            messages: 0,
            buf: Vec::new(),
        })
    }

    /// The final path of the log.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn mcap(&mut self) -> Result<&mut mcap::Writer<BufWriter<AtomicSink>>, LogError> {
        match self.inner.as_mut() {
            Some(w) => Ok(w),
            None => Err(LogError::Usage {
                path: self.path.clone(),
                reason: "log writer already finished".into(),
            }),
        }
    }

    fn werr(&self, e: impl std::fmt::Display) -> LogError {
        LogError::Write {
            path: self.path.clone(),
            reason: e.to_string(),
        }
    }

    /// Register a channel. Registering the same definition twice returns the same id; a
    /// different definition for a known topic is an error.
    pub fn add_channel(&mut self, def: &ChannelDef) -> Result<ChannelId, LogError> {
        if let Some((id, known)) = self.topics.get(&def.topic) {
            if known == def {
                return Ok(*id);
            }
            return Err(LogError::Usage {
                path: self.path.clone(),
                reason: format!(
                    "channel {} registered twice with different schemas",
                    def.topic
                ),
            });
        }
        let w = self.mcap()?;
        let res = (|| {
            let schema_id = if def.schema_name.is_empty() && def.schema_encoding.is_empty() {
                0
            } else {
                w.add_schema(&def.schema_name, &def.schema_encoding, &def.schema_data)?
            };
            w.add_channel(schema_id, &def.topic, &def.message_encoding, &def.metadata)
        })();
        let id = ChannelId(res.map_err(|e| self.werr(e))?);
        self.topics.insert(def.topic.clone(), (id, def.clone()));
        Ok(id)
    }

    /// Register a Foxglove protobuf channel.
    pub fn add_protobuf_channel<T: foxglove::Encode>(
        &mut self,
        topic: &str,
    ) -> Result<ChannelId, LogError> {
        self.add_channel(&ChannelDef::protobuf::<T>(topic))
    }

    /// Register a JSON channel with a JSON Schema.
    pub fn add_json_channel(
        &mut self,
        topic: &str,
        schema_name: &str,
        json_schema: &str,
    ) -> Result<ChannelId, LogError> {
        self.add_channel(&ChannelDef::json(topic, schema_name, json_schema))
    }

    /// Number of messages written so far.
    pub fn messages_written(&self) -> u64 {
        self.messages
    }

    /// The channel registered for `topic`.
    pub fn channel(&self, topic: &str) -> Option<ChannelId> {
        self.topics.get(topic).map(|(id, _)| *id)
    }

    /// Write one message with explicit header fields (used when copying a log).
    pub fn write_raw(
        &mut self,
        channel: ChannelId,
        sequence: u32,
        log_time: u64,
        publish_time: u64,
        data: &[u8],
    ) -> Result<(), LogError> {
        if let Some(last) = self.last_sequence {
            if sequence < last {
                return Err(LogError::Usage {
                    path: self.path.clone(),
                    reason: format!("frame {sequence} written after frame {last}: messages must be written in frame order"),
                });
            }
        }
        self.last_sequence = Some(sequence);
        self.messages += 1;
        let header = MessageHeader {
            channel_id: channel.0,
            sequence,
            log_time,
            publish_time,
        };
        let res = self.mcap()?.write_to_known_channel(&header, data);
        res.map_err(|e| self.werr(e))
    }

    /// Write one message of frame `frame`: `sequence = frame`, log and publish time =
    /// [`frame_time_ns`]`(frame)`.
    pub fn write(&mut self, channel: ChannelId, frame: u32, data: &[u8]) -> Result<(), LogError> {
        let t = frame_time_ns(frame);
        self.write_raw(channel, frame, t, t, data)
    }

    /// Encode and write a protobuf (Foxglove) message.
    pub fn write_protobuf<T: foxglove::Encode>(
        &mut self,
        channel: ChannelId,
        frame: u32,
        msg: &T,
    ) -> Result<(), LogError> {
        let mut buf = std::mem::take(&mut self.buf);
        buf.clear();
        if let Some(n) = msg.encoded_len() {
            buf.reserve(n);
        }
        let res = match msg.encode(&mut buf) {
            Ok(()) => self.write(channel, frame, &buf),
            Err(e) => Err(self.werr(format!("encoding protobuf: {e}"))),
        };
        self.buf = buf;
        res
    }

    /// Serialize and write a JSON message.
    pub fn write_json<T: serde::Serialize>(
        &mut self,
        channel: ChannelId,
        frame: u32,
        msg: &T,
    ) -> Result<(), LogError> {
        let mut buf = std::mem::take(&mut self.buf);
        buf.clear();
        let res = match serde_json::to_writer(&mut buf, msg) {
            Ok(()) => self.write(channel, frame, &buf),
            Err(e) => Err(self.werr(format!("encoding JSON: {e}"))),
        };
        self.buf = buf;
        res
    }

    /// Write an MCAP metadata record (write these before the messages).
    pub fn write_metadata(
        &mut self,
        name: &str,
        entries: &BTreeMap<String, String>,
    ) -> Result<(), LogError> {
        let md = Metadata {
            name: name.to_string(),
            metadata: entries.clone(),
        };
        let res = self.mcap()?.write_metadata(&md);
        res.map_err(|e| self.werr(e))
    }

    /// Copy every metadata record of `input`.
    pub fn copy_metadata(&mut self, input: &LogReader) -> Result<(), LogError> {
        for (name, entries) in input.metadata_records() {
            self.write_metadata(name, entries)?;
        }
        Ok(())
    }

    /// Register every channel of `input` (same topics, schemas and encodings).
    pub fn copy_channels(&mut self, input: &LogReader) -> Result<(), LogError> {
        for def in input.channels() {
            self.add_channel(def)?;
        }
        Ok(())
    }

    /// Write every input message of `frame` unchanged (same sequence and times), registering
    /// channels not seen yet. Tracker messages for the frame can be written right after.
    pub fn copy_frame(&mut self, frame: &LogFrame) -> Result<(), LogError> {
        for m in &frame.raw {
            let ch = self.add_channel(&m.channel)?;
            self.write_raw(ch, m.sequence, m.log_time, m.publish_time, &m.data)?;
        }
        Ok(())
    }

    /// Copy a whole log: metadata, channels and the messages of every complete frame.
    /// Returns the number of frames copied and the truncation warning of the input, if any.
    pub fn copy_log(
        &mut self,
        input: &LogReader,
    ) -> Result<(usize, Option<super::Truncation>), LogError> {
        self.copy_metadata(input)?;
        self.copy_channels(input)?;
        let mut frames = input.frames();
        let mut n = 0;
        for f in frames.by_ref() {
            self.copy_frame(&f?)?;
            n += 1;
        }
        Ok((n, frames.truncation().cloned()))
    }

    /// Finish the MCAP (last chunk, summary, footer), flush, fsync and rename into place.
    /// On error nothing is left at the destination.
    pub fn finish(self) -> Result<(), LogError> {
        self.finish_pending()?.commit()
    }

    /// Finish the MCAP into its temporary file without renaming it yet, so that several logs
    /// can be committed together once all of them succeeded (dropping the result removes it).
    pub fn finish_pending(mut self) -> Result<PendingLog, LogError> {
        let mut w = match self.inner.take() {
            Some(w) => w,
            None => {
                return Err(LogError::Usage {
                    path: self.path.clone(),
                    reason: "log writer already finished".into(),
                })
            }
        };
        w.finish().map_err(|e| self.werr(e))?;
        let buf = w.into_inner();
        let sink = buf.into_inner().map_err(|e| self.werr(e.error()))?;
        Ok(PendingLog {
            file: sink.0,
            path: self.path.clone(),
        })
    }
}

/// A finished log still in its temporary file; [`PendingLog::commit`] renames it into place.
pub struct PendingLog {
    file: AtomicFile,
    path: PathBuf,
}

impl PendingLog {
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// fsync and rename into place.
    pub fn commit(self) -> Result<(), LogError> {
        let path = self.path;
        self.file
            .commit()
            .map_err(|source| LogError::Io { path, source })
    }
}
