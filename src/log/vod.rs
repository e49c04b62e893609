//! Writing VoD frames as a ratrack log (the `vod2mcap` side).

use std::collections::BTreeMap;
use std::path::Path;

use foxglove::messages::{FrameTransform, PointCloud, SceneUpdate};

use super::records::{
    self, frame_info_schema, label_objects_schema, CalibRecord, FrameInfo, PoseRecord, PoseStatus,
    FRAME_INFO_SCHEMA_NAME, LABEL_OBJECTS_SCHEMA_NAME,
};
use super::{
    frame_time_ns, ChannelId, LogError, LogWriter, LogWriterOptions, PendingLog, FORMAT,
    FRAME_CAMERA, FRAME_LIDAR, FRAME_ODOM, FRAME_RADAR, METADATA_CALIBRATION, METADATA_NAME,
    TOPIC_BOXES, TOPIC_FRAME, TOPIC_OBJECTS, TOPIC_POINTS, TOPIC_TF,
};
use crate::dataset::{Calib, Frame, RadarVariant, Split};

pub const CONVERTER_NAME: &str = "vod2mcap";
pub const CONVERTER_VERSION: &str = env!("CARGO_PKG_VERSION");

/// What a log holds, for its `ratrack` metadata record.
#[derive(Debug, Clone, PartialEq)]
pub struct ClipInfo {
    /// e.g. `View-of-Delft`.
    pub dataset: String,
    pub clip: String,
    pub split: Option<Split>,
    /// First and last frame id written (inclusive).
    pub first_frame: u32,
    pub last_frame: u32,
    pub frame_count: usize,
    pub radar_variant: RadarVariant,
    /// The VoD root it was converted from, as given on the command line.
    pub source_root: String,
}

impl ClipInfo {
    /// The `ratrack` metadata record of a log holding this clip: the one list of its keys,
    /// read back by [`ClipInfo::from_metadata_record`].
    pub fn metadata_record(&self) -> BTreeMap<String, String> {
        let mut md = BTreeMap::new();
        let mut put = |k: &str, v: String| {
            md.insert(k.to_string(), v);
        };
        put("format", FORMAT.to_string());
        put("dataset", self.dataset.clone());
        put("clip", self.clip.clone());
        put(
            "split",
            self.split.map_or(String::new(), |s| s.name().to_string()),
        );
        put("first_frame", self.first_frame.to_string());
        put("last_frame", self.last_frame.to_string());
        put("frame_count", self.frame_count.to_string());
        put("radar_variant", self.radar_variant.name().to_string());
        put("source_root", self.source_root.clone());
        put("converter", CONVERTER_NAME.to_string());
        put("converter_version", CONVERTER_VERSION.to_string());
        put(
            "time_base",
            "VoD has no timestamps: t = 2021-01-01T00:00:00Z + frame x 100 ms (nominal 10 Hz); sequence = frame".into(),
        );
        md
    }

    /// The clip fields of a `ratrack` metadata record; `Err(key)` names the first missing or
    /// invalid one. (`format`, `converter` and `converter_version` are the reader's to check.)
    pub fn from_metadata_record(md: &BTreeMap<String, String>) -> Result<Self, &'static str> {
        let get = |k: &str| md.get(k).cloned().unwrap_or_default();
        let split = get("split");
        // The clip name becomes file names downstream (`results/<clip>/`, `<clip>.mcap`).
        crate::util::check_path_component(&get("clip")).map_err(|_| "clip")?;
        Ok(Self {
            dataset: get("dataset"),
            clip: get("clip"),
            split: if split.is_empty() {
                None
            } else {
                Some(split.parse().map_err(|_| "split")?)
            },
            first_frame: get("first_frame").parse().map_err(|_| "first_frame")?,
            last_frame: get("last_frame").parse().map_err(|_| "last_frame")?,
            frame_count: get("frame_count").parse().map_err(|_| "frame_count")?,
            radar_variant: RadarVariant::from_name(&get("radar_variant")).ok_or("radar_variant")?,
            source_root: get("source_root"),
        })
    }
}

struct Channels {
    frame: ChannelId,
    points: ChannelId,
    tf: ChannelId,
    boxes: ChannelId,
    objects: ChannelId,
}

/// Writes VoD frames of one clip as a ratrack log (see the [module docs](super)).
pub struct VodLogWriter {
    w: LogWriter,
    info: ClipInfo,
    channels: Option<Channels>,
    frames_written: usize,
    encoder: FrameEncoder,
}

impl VodLogWriter {
    /// Start the log and write its `ratrack` metadata record.
    pub fn create(
        path: impl AsRef<Path>,
        info: ClipInfo,
        options: &LogWriterOptions,
    ) -> Result<Self, LogError> {
        let mut w = LogWriter::create(path, options)?;
        let md = info.metadata_record();
        w.write_metadata(METADATA_NAME, &md)?;
        let encoder = FrameEncoder::new(&info);
        Ok(Self {
            w,
            info,
            channels: None,
            frames_written: 0,
            encoder,
        })
    }

    /// The underlying generic writer (to add channels or metadata of your own).
    pub fn writer(&mut self) -> &mut LogWriter {
        &mut self.w
    }

    fn channels(&mut self, first_calib: Option<&Calib>) -> Result<&Channels, LogError> {
        if self.channels.is_none() {
            if let Some(c) = first_calib {
                let rec = CalibRecord::from_calib(c);
                let mut md = BTreeMap::new();
                let js = |v: &[f64]| serde_json::to_string(v).unwrap_or_default();
                md.insert("p2".into(), js(&rec.p2));
                md.insert("t_camera_radar".into(), js(&rec.t_camera_radar));
                md.insert(
                    "t_camera_lidar".into(),
                    rec.t_camera_lidar.as_ref().map_or("null".into(), |m| js(m)),
                );
                md.insert("note".into(), "row-major; t_a_b maps frame b into frame a; values of the first frame, per-frame values are in /vod/frame".into());
                self.w.write_metadata(METADATA_CALIBRATION, &md)?;
            }
            let w = &mut self.w;
            let ch = Channels {
                frame: w.add_json_channel(
                    TOPIC_FRAME,
                    FRAME_INFO_SCHEMA_NAME,
                    &frame_info_schema(),
                )?,
                points: w.add_protobuf_channel::<PointCloud>(TOPIC_POINTS)?,
                tf: w.add_protobuf_channel::<FrameTransform>(TOPIC_TF)?,
                boxes: w.add_protobuf_channel::<SceneUpdate>(TOPIC_BOXES)?,
                objects: w.add_json_channel(
                    TOPIC_OBJECTS,
                    LABEL_OBJECTS_SCHEMA_NAME,
                    &label_objects_schema(),
                )?,
            };
            self.channels = Some(ch);
        }
        match self.channels.as_ref() {
            Some(c) => Ok(c),
            None => Err(LogError::Usage {
                path: self.w.path().to_path_buf(),
                reason: "channels not registered".into(),
            }),
        }
    }

    /// Write every message of one frame. `warnings` are the dataset's warnings about it.
    pub fn write_frame(&mut self, frame: &Frame, warnings: &[String]) -> Result<(), LogError> {
        let enc = self
            .encoder
            .encode(frame, warnings)
            .map_err(|reason| LogError::Write {
                path: self.w.path().to_path_buf(),
                reason,
            })?;
        self.write_encoded(&enc)
    }

    /// A frame encoder for this log, to encode frames on another thread
    /// ([`FrameEncoder::encode`]) and write them here with [`VodLogWriter::write_encoded`].
    pub fn encoder(&self) -> FrameEncoder {
        FrameEncoder::new(&self.info)
    }

    /// Write a frame encoded by [`FrameEncoder::encode`].
    pub fn write_encoded(&mut self, enc: &EncodedFrame) -> Result<(), LogError> {
        let ch = self.channels(Some(&enc.calib))?;
        let ids = [ch.frame, ch.points, ch.tf, ch.boxes, ch.objects];
        for (topic, data) in &enc.messages {
            self.w.write(ids[*topic as usize], enc.id, data)?;
        }
        self.frames_written += 1;
        Ok(())
    }

    pub fn frames_written(&self) -> usize {
        self.frames_written
    }

    /// Finish and rename the log into place (channels are registered even for zero frames).
    pub fn finish(self) -> Result<(), LogError> {
        self.finish_pending()?.commit()
    }

    /// Finish without renaming yet (see [`LogWriter::finish_pending`]).
    pub fn finish_pending(mut self) -> Result<PendingLog, LogError> {
        self.channels(None)?;
        self.w.finish_pending()
    }
}

/// The channel of an encoded message (index into the log's five VoD channels).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VodTopic {
    Frame = 0,
    Points = 1,
    Tf = 2,
    Boxes = 3,
    Objects = 4,
}

/// All messages of one frame, encoded, in write order.
#[derive(Debug, Clone)]
pub struct EncodedFrame {
    pub id: u32,
    /// The frame's calibration (for the log's `calibration` metadata record).
    pub calib: Calib,
    pub messages: Vec<(VodTopic, Vec<u8>)>,
}

/// Encodes VoD frames into their log messages; holds no file, so it can run on a loader
/// thread while the writer compresses the previous frames.
#[derive(Debug, Clone)]
pub struct FrameEncoder {
    clip: String,
    variant: RadarVariant,
    /// The extrinsic `/tf` edges of the last calibration (VoD's calib is the same in every
    /// frame): recomputed only when it changes.
    extrinsics: Option<(Calib, Vec<FrameTransform>)>,
}

fn protobuf<T: foxglove::Encode>(msg: &T) -> Result<Vec<u8>, String> {
    let mut buf = Vec::with_capacity(msg.encoded_len().unwrap_or(256));
    msg.encode(&mut buf)
        .map_err(|e| format!("encoding protobuf: {e}"))?;
    Ok(buf)
}

fn json<T: serde::Serialize>(msg: &T) -> Result<Vec<u8>, String> {
    serde_json::to_vec(msg).map_err(|e| format!("encoding JSON: {e}"))
}

impl FrameEncoder {
    pub fn new(info: &ClipInfo) -> Self {
        Self {
            clip: info.clip.clone(),
            variant: info.radar_variant,
            extrinsics: None,
        }
    }

    /// Encode every message of `frame` (see the [module docs](super) for the channels).
    pub fn encode(&mut self, frame: &Frame, warnings: &[String]) -> Result<EncodedFrame, String> {
        let id = frame.id;
        let t = frame_time_ns(id);
        let t_odom_radar = frame
            .pose
            .as_ref()
            .map(|p| p.odom_camera * frame.calib.t_camera_radar);
        let info = FrameInfo {
            clip: self.clip.clone(),
            frame: id,
            frame_name: format!("{id:05}"),
            radar_variant: self.variant,
            n_points: frame.points.len(),
            labelled: frame.labels.is_some(),
            n_labels: frame.labels.as_ref().map_or(0, Vec::len),
            pose_status: if frame.pose.is_some() {
                PoseStatus::Valid
            } else {
                PoseStatus::Missing
            },
            pose: frame.pose.as_ref().map(PoseRecord::from_pose),
            calib: CalibRecord::from_calib(&frame.calib),
            warnings: warnings.to_vec(),
        };
        let mut messages = Vec::with_capacity(7);
        messages.push((VodTopic::Frame, json(&info)?));
        messages.push((
            VodTopic::Points,
            protobuf(&records::point_cloud(&frame.points, t))?,
        ));
        if let Some(t_or) = &t_odom_radar {
            messages.push((
                VodTopic::Tf,
                protobuf(&records::frame_transform(FRAME_ODOM, FRAME_RADAR, t_or, t))?,
            ));
        }
        if self
            .extrinsics
            .as_ref()
            .is_none_or(|(c, _)| *c != frame.calib)
        {
            let mut tfs = vec![records::frame_transform(
                FRAME_RADAR,
                FRAME_CAMERA,
                &frame.calib.t_radar_camera(),
                t,
            )];
            if let Some(t_camera_lidar) = &frame.calib.t_camera_lidar {
                tfs.push(records::frame_transform(
                    FRAME_CAMERA,
                    FRAME_LIDAR,
                    t_camera_lidar,
                    t,
                ));
            }
            self.extrinsics = Some((frame.calib.clone(), tfs));
        }
        if let Some((_, tfs)) = &mut self.extrinsics {
            for tf in tfs.iter_mut() {
                tf.timestamp = Some(records::fg_timestamp(t));
                messages.push((VodTopic::Tf, protobuf(tf)?));
            }
        }
        if let Some(labels) = &frame.labels {
            // The one box geometry (standard rule: VoD's upright radar-frame boxes).
            let boxes = crate::dataset::boxes::label_boxes(
                labels,
                &frame.calib,
                crate::dataset::BoxRule::Standard,
            )
            .map_err(|e| e.to_string())?;
            messages.push((
                VodTopic::Boxes,
                protobuf(&records::scene_update(labels, &boxes, t))?,
            ));
            messages.push((
                VodTopic::Objects,
                json(&records::LabelObjectsRef {
                    clip: &self.clip,
                    frame: id,
                    labels,
                })?,
            ));
        }
        Ok(EncodedFrame {
            id,
            calib: frame.calib.clone(),
            messages,
        })
    }
}
