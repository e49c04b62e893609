//! The typed records of a ratrack log: the JSON channels (`/vod/frame`, `/labels/objects`) and
//! the conversions to and from the Foxglove protobuf messages.

use foxglove::messages::{
    Color, CubePrimitive, FrameTransform, KeyValuePair, PackedElementField, PointCloud,
    Pose as FgPose, Quaternion, SceneEntity, SceneEntityDeletion, SceneUpdate, Timestamp,
    Vector3 as FgVector3,
};
use nalgebra::{Matrix3, Matrix4, Rotation3, UnitQuaternion};
use serde::{Deserialize, Serialize};

use crate::dataset::{Calib, ObjectLabel, OrientedBox, Pose, RadarPoint, RadarVariant};

/// Whether the frame's ego pose could be used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PoseStatus {
    /// The pose file was read and the pose is in the log.
    Valid,
    /// No usable pose (missing, empty or broken file; see the frame's `warnings`).
    Missing,
}

/// Exact calibration of one frame (row-major matrices).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibRecord {
    /// P2, 3×4 row-major.
    pub p2: [f64; 12],
    /// radar → camera (`Tr_velo_to_cam` of the radar calib), 4×4 row-major.
    pub t_camera_radar: [f64; 16],
    /// lidar → camera, when the lidar calib exists.
    pub t_camera_lidar: Option<[f64; 16]>,
}

/// Exact camera poses of one frame (row-major; each maps camera points into its world frame).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PoseRecord {
    pub odom_camera: [f64; 16],
    pub map_camera: [f64; 16],
    pub utm_camera: [f64; 16],
}

/// `/vod/frame`: the first message of every frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameInfo {
    pub clip: String,
    pub frame: u32,
    /// The 5-digit file stem, e.g. `"00544"`.
    pub frame_name: String,
    pub radar_variant: RadarVariant,
    /// Number of points in this frame's `/radar/points` message.
    pub n_points: usize,
    /// Whether the frame has labels (a `/labels/objects` message follows, possibly empty).
    pub labelled: bool,
    pub n_labels: usize,
    pub pose_status: PoseStatus,
    /// The three camera poses, exactly as read. The ego pose odom ← radar is
    /// `odom_camera · t_camera_radar` (the `/tf` odom→radar edge; the reader computes it).
    pub pose: Option<PoseRecord>,
    pub calib: CalibRecord,
    /// Dataset warnings about this frame (file + reason).
    #[serde(default)]
    pub warnings: Vec<String>,
}

/// One object of `/labels/objects`: every label field, plus its line index.
///
/// The radar-frame box is not repeated here: it follows exactly from the label and the frame's
/// calibration ([`ObjectLabel::radar_box`], which [`LogReader`](super::LogReader) applies), and
/// `/labels/boxes` carries it for viewers and other languages.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LabelObject {
    /// Line index in the label file (pairs `label_2` with `label_2_tracking`).
    pub index: usize,
    #[serde(flatten)]
    pub label: ObjectLabel,
}

/// `/labels/objects`: the lossless labels of one frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LabelObjects {
    pub clip: String,
    pub frame: u32,
    pub objects: Vec<LabelObject>,
}

pub const FRAME_INFO_SCHEMA_NAME: &str = "ratrack.FrameInfo";
pub const LABEL_OBJECTS_SCHEMA_NAME: &str = "ratrack.LabelObjects";

const MAT16: &str = r#"{"type":"array","items":{"type":"number"},"minItems":16,"maxItems":16}"#;

pub fn frame_info_schema() -> String {
    format!(
        r#"{{"$schema":"https://json-schema.org/draft/2020-12/schema","title":"ratrack.FrameInfo","description":"One VoD frame: clip, frame id, ego pose status, exact calibration and camera poses (row-major, t_a_b maps b into a; the ego pose odom<-radar = pose.odom_camera * calib.t_camera_radar). Time = 2021-01-01T00:00:00Z + frame x 100 ms.","type":"object","required":["clip","frame","frame_name","radar_variant","n_points","labelled","n_labels","pose_status","pose","calib"],"properties":{{"clip":{{"type":"string"}},"frame":{{"type":"integer","minimum":0}},"frame_name":{{"type":"string"}},"radar_variant":{{"enum":["single","accumulated3","accumulated5"]}},"n_points":{{"type":"integer","minimum":0}},"labelled":{{"type":"boolean"}},"n_labels":{{"type":"integer","minimum":0}},"pose_status":{{"enum":["valid","missing"]}},"pose":{{"oneOf":[{{"type":"null"}},{{"type":"object","required":["odom_camera","map_camera","utm_camera"],"properties":{{"odom_camera":{m},"map_camera":{m},"utm_camera":{m}}}}}]}},"calib":{{"type":"object","required":["p2","t_camera_radar","t_camera_lidar"],"properties":{{"p2":{{"type":"array","items":{{"type":"number"}},"minItems":12,"maxItems":12}},"t_camera_radar":{m},"t_camera_lidar":{{"oneOf":[{{"type":"null"}},{m}]}}}}}},"warnings":{{"type":"array","items":{{"type":"string"}}}}}}}}"#,
        m = MAT16
    )
}

pub fn label_objects_schema() -> String {
    let v3 = r#"{"type":"array","items":{"type":"number"},"minItems":3,"maxItems":3}"#;
    format!(
        r#"{{"$schema":"https://json-schema.org/draft/2020-12/schema","title":"ratrack.LabelObjects","description":"Every label of a VoD frame: the label_2 line (moving flag) paired by line index with label_2_tracking (track id); KITTI camera-frame fields as in the files. The upright radar-frame box (centre = T_radar_camera*location + (0,0,h/2), heading = -(rot_y + pi/2), size l w h) is in /labels/boxes.","type":"object","required":["clip","frame","objects"],"properties":{{"clip":{{"type":"string"}},"frame":{{"type":"integer","minimum":0}},"objects":{{"type":"array","items":{{"type":"object","required":["index","class","moving","track_id","occluded","alpha","bbox","hwl","location","rot_y","score"],"properties":{{"index":{{"type":"integer","minimum":0}},"class":{{"type":"string"}},"moving":{{"type":["boolean","null"]}},"track_id":{{"type":["integer","null"]}},"occluded":{{"type":"integer"}},"alpha":{{"type":"number"}},"bbox":{{"type":"array","items":{{"type":"number"}},"minItems":4,"maxItems":4}},"hwl":{v3},"location":{v3},"rot_y":{{"type":"number"}},"score":{{"type":["number","null"]}}}}}}}}}}}}"#
    )
}

pub fn mat4_to_row_major(m: &Matrix4<f64>) -> [f64; 16] {
    let mut a = [0.0; 16];
    for r in 0..4 {
        for c in 0..4 {
            a[r * 4 + c] = m[(r, c)];
        }
    }
    a
}

pub fn mat4_from_row_major(a: &[f64; 16]) -> Matrix4<f64> {
    Matrix4::from_row_slice(a)
}

impl CalibRecord {
    pub fn from_calib(c: &Calib) -> Self {
        let mut p2 = [0.0; 12];
        for r in 0..3 {
            p2[r * 4..r * 4 + 4].copy_from_slice(&c.p2[r]);
        }
        Self {
            p2,
            t_camera_radar: mat4_to_row_major(&c.t_camera_radar),
            t_camera_lidar: c.t_camera_lidar.as_ref().map(mat4_to_row_major),
        }
    }
    pub fn to_calib(&self) -> Calib {
        let mut p2 = [[0.0; 4]; 3];
        for (r, row) in p2.iter_mut().enumerate() {
            row.copy_from_slice(&self.p2[r * 4..r * 4 + 4]);
        }
        Calib {
            p2,
            t_camera_radar: mat4_from_row_major(&self.t_camera_radar),
            t_camera_lidar: self.t_camera_lidar.as_ref().map(mat4_from_row_major),
        }
    }
}

impl PoseRecord {
    pub fn from_pose(p: &Pose) -> Self {
        Self {
            odom_camera: mat4_to_row_major(&p.odom_camera),
            map_camera: mat4_to_row_major(&p.map_camera),
            utm_camera: mat4_to_row_major(&p.utm_camera),
        }
    }
    pub fn to_pose(&self) -> Pose {
        Pose {
            odom_camera: mat4_from_row_major(&self.odom_camera),
            map_camera: mat4_from_row_major(&self.map_camera),
            utm_camera: mat4_from_row_major(&self.utm_camera),
        }
    }
}

pub fn fg_timestamp(t_ns: u64) -> Timestamp {
    let sec = u32::try_from(t_ns / 1_000_000_000).unwrap_or(u32::MAX);
    Timestamp::new(sec, (t_ns % 1_000_000_000) as u32)
}

fn identity_pose() -> FgPose {
    FgPose {
        position: Some(FgVector3 {
            x: 0.0,
            y: 0.0,
            z: 0.0,
        }),
        orientation: Some(Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }),
    }
}

/// The fields of `/radar/points`, in `.bin` order, FLOAT32 at offsets 0, 4, ..., 24.
pub fn point_fields() -> Vec<PackedElementField> {
    use foxglove::messages::packed_element_field::NumericType;
    RadarPoint::FIELD_NAMES
        .iter()
        .enumerate()
        .map(|(i, n)| PackedElementField {
            name: (*n).to_string(),
            offset: (i * 4) as u32,
            r#type: NumericType::Float32 as i32,
        })
        .collect()
}

/// The `.bin` bytes of `points`: 7 little-endian f32 per point (bit-exact, NaN payloads too).
pub fn points_to_bytes(points: &[RadarPoint]) -> Vec<u8> {
    let mut out = Vec::with_capacity(points.len() * RadarPoint::RECORD_BYTES);
    for p in points {
        for v in p.to_array() {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}

pub fn points_from_bytes(data: &[u8]) -> Result<Vec<RadarPoint>, String> {
    if !data.len().is_multiple_of(RadarPoint::RECORD_BYTES) {
        return Err(format!(
            "{} data bytes is not a multiple of {}",
            data.len(),
            RadarPoint::RECORD_BYTES
        ));
    }
    let n = data.len() / RadarPoint::RECORD_BYTES;
    crate::dataset::limits::check_point_count(n)?;
    data.chunks_exact(RadarPoint::RECORD_BYTES)
        .enumerate()
        .map(|(index, c)| {
            let mut a = [0f32; 7];
            for (i, v) in a.iter_mut().enumerate() {
                *v = f32::from_le_bytes([c[4 * i], c[4 * i + 1], c[4 * i + 2], c[4 * i + 3]]);
            }
            // The same value rules as the `.bin` reader, so a log can't smuggle in what the
            // dataset reader refuses.
            crate::dataset::limits::check_point_values(&a).map_err(|(field, value, why)| {
                format!("point {index}: {field} = {value}: {why}")
            })?;
            Ok(RadarPoint::from_array(a))
        })
        .collect()
}

pub fn point_cloud(points: &[RadarPoint], t_ns: u64) -> PointCloud {
    PointCloud {
        timestamp: Some(fg_timestamp(t_ns)),
        frame_id: super::FRAME_RADAR.to_string(),
        pose: Some(identity_pose()),
        point_stride: RadarPoint::RECORD_BYTES as u32,
        fields: point_fields(),
        data: points_to_bytes(points).into(),
    }
}

/// Decode a `/radar/points` message, checking that its layout is the ratrack one.
pub fn decode_point_cloud(data: &[u8]) -> Result<Vec<RadarPoint>, String> {
    let pc = <PointCloud as prost::Message>::decode(data).map_err(|e| format!("protobuf: {e}"))?;
    if pc.point_stride as usize != RadarPoint::RECORD_BYTES {
        return Err(format!(
            "point_stride {} (expected {})",
            pc.point_stride,
            RadarPoint::RECORD_BYTES
        ));
    }
    if pc.fields != point_fields() {
        let names: Vec<_> = pc.fields.iter().map(|f| f.name.as_str()).collect();
        return Err(format!(
            "fields [{}] are not x,y,z,rcs,v_r,v_r_compensated,time as FLOAT32",
            names.join(",")
        ));
    }
    points_from_bytes(&pc.data)
}

/// A `/tf` edge: `t_parent_child` maps child-frame points into the parent frame (the child's
/// pose in the parent), as `foxglove.FrameTransform` defines it.
pub fn frame_transform(
    parent: &str,
    child: &str,
    t_parent_child: &Matrix4<f64>,
    t_ns: u64,
) -> FrameTransform {
    let r: Matrix3<f64> = t_parent_child.fixed_view::<3, 3>(0, 0).into_owned();
    // Calibration matrices are rounded to 8 digits, so `r` is orthonormal only to ~1e-8: take
    // the quaternion of the matrix as is and normalise it (the nearest-rotation iteration
    // changes it by less than that and costs far more).
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    let q = UnitQuaternion::new_normalize(q.into_inner());
    FrameTransform {
        timestamp: Some(fg_timestamp(t_ns)),
        parent_frame_id: parent.to_string(),
        child_frame_id: child.to_string(),
        translation: Some(FgVector3 {
            x: t_parent_child[(0, 3)],
            y: t_parent_child[(1, 3)],
            z: t_parent_child[(2, 3)],
        }),
        rotation: Some(Quaternion {
            x: q.i,
            y: q.j,
            z: q.k,
            w: q.w,
        }),
    }
}

fn class_color(class: &str, moving: Option<bool>) -> Color {
    let (r, g, b) = match class {
        "Car" => (0.2, 0.5, 1.0),
        "Pedestrian" => (1.0, 0.3, 0.3),
        "Cyclist" => (0.3, 0.9, 0.3),
        "rider" => (1.0, 0.8, 0.2),
        _ => (0.7, 0.7, 0.7),
    };
    let a = if moving == Some(true) { 0.6 } else { 0.3 };
    Color { r, g, b, a }
}

/// The entity id of a label: its track id when known, else `label-<index>`.
pub fn entity_id(index: usize, label: &ObjectLabel) -> String {
    match label.track_id {
        Some(id) => id.to_string(),
        None => format!("label-{index}"),
    }
}

/// Serializes exactly like [`LabelObjects`] (same bytes), from borrowed labels: the
/// converter's path, without cloning every label.
pub(crate) struct LabelObjectsRef<'a> {
    pub clip: &'a str,
    pub frame: u32,
    pub labels: &'a [ObjectLabel],
}

struct LabelObjectRef<'a>(usize, &'a ObjectLabel);

impl Serialize for LabelObjectRef<'_> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeStruct;
        let l = self.1;
        // Field order of `LabelObject`: index, then `ObjectLabel`'s fields in declaration order.
        let mut st = s.serialize_struct("LabelObject", 11)?;
        st.serialize_field("index", &self.0)?;
        st.serialize_field("class", &l.class)?;
        st.serialize_field("moving", &l.moving)?;
        st.serialize_field("track_id", &l.track_id)?;
        st.serialize_field("occluded", &l.occluded)?;
        st.serialize_field("alpha", &l.alpha)?;
        st.serialize_field("bbox", &l.bbox)?;
        st.serialize_field("hwl", &l.hwl)?;
        st.serialize_field("location", &l.location)?;
        st.serialize_field("rot_y", &l.rot_y)?;
        st.serialize_field("score", &l.score)?;
        st.end()
    }
}

impl Serialize for LabelObjectsRef<'_> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::{SerializeSeq, SerializeStruct};
        struct Objects<'a>(&'a [ObjectLabel]);
        impl Serialize for Objects<'_> {
            fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                let mut seq = s.serialize_seq(Some(self.0.len()))?;
                for (i, l) in self.0.iter().enumerate() {
                    seq.serialize_element(&LabelObjectRef(i, l))?;
                }
                seq.end()
            }
        }
        let mut st = s.serialize_struct("LabelObjects", 3)?;
        st.serialize_field("clip", self.clip)?;
        st.serialize_field("frame", &self.frame)?;
        st.serialize_field("objects", &Objects(self.labels))?;
        st.end()
    }
}

/// `/labels/boxes`: delete everything of the previous frame, then one cube entity per object
/// (`boxes[i]` is the radar-frame box of `labels[i]`; the cube's orientation is the rotation of
/// the box's whole transform, so a tilted rule's box is drawn tilted).
pub fn scene_update(labels: &[ObjectLabel], boxes: &[OrientedBox], t_ns: u64) -> SceneUpdate {
    let ts = fg_timestamp(t_ns);
    let entities = labels
        .iter()
        .zip(boxes)
        .enumerate()
        .map(|(index, (label, b))| {
            let c = [b.center.x, b.center.y, b.center.z];
            let q = b.orientation();
            let kv = |k: &str, v: String| KeyValuePair {
                key: k.to_string(),
                value: v,
            };
            SceneEntity {
                timestamp: Some(ts),
                frame_id: super::FRAME_RADAR.to_string(),
                id: entity_id(index, label),
                lifetime: None,
                frame_locked: true,
                metadata: vec![
                    kv("class", label.class.clone()),
                    kv(
                        "moving",
                        label.moving.map_or("unknown".into(), |m| m.to_string()),
                    ),
                    kv(
                        "track_id",
                        label.track_id.map_or("none".into(), |t| t.to_string()),
                    ),
                ],
                cubes: vec![CubePrimitive {
                    pose: Some(FgPose {
                        position: Some(FgVector3 {
                            x: c[0],
                            y: c[1],
                            z: c[2],
                        }),
                        orientation: Some(Quaternion {
                            x: q.i,
                            y: q.j,
                            z: q.k,
                            w: q.w,
                        }),
                    }),
                    size: Some(FgVector3 {
                        x: b.lwh[0],
                        y: b.lwh[1],
                        z: b.lwh[2],
                    }),
                    color: Some(class_color(&label.class, label.moving)),
                }],
                ..Default::default()
            }
        })
        .collect();
    scene_update_replacing_all(ts, entities)
}

/// A `SceneUpdate` that first deletes every entity of earlier messages on its topic, then adds
/// `entities`: each frame's scene stands alone (boxes of the previous frame never linger).
pub fn scene_update_replacing_all(ts: Timestamp, entities: Vec<SceneEntity>) -> SceneUpdate {
    SceneUpdate {
        deletions: vec![SceneEntityDeletion {
            timestamp: Some(ts),
            r#type: foxglove::messages::scene_entity_deletion::Type::All as i32,
            id: String::new(),
        }],
        entities,
    }
}
