#!/usr/bin/env python3
"""Check a ratrack MCAP log with the official Python clients.

    check_mcap.py LOG.mcap [--vod ROOT] [--rerun]

* Reads the log with the `mcap` package and decodes the protobuf channels with
  `mcap-protobuf-support` (both pinned in scripts/py-requirements.txt).
* Checks channels, schemas, encodings, metadata, message counts (against the statistics of the
  summary), the deterministic time base (log_time = 2021-01-01T00:00:00Z + frame x 100 ms,
  sequence = frame), and that every decoded /radar/points message carries exactly the bytes of
  the source `.bin` (ROOT defaults to the log's `source_root` metadata, which holds the path only
  when vod2mcap ran with --record-source-path; otherwise give --vod ROOT).
* With --rerun: imports the log with `rerun mcap convert` (rerun-sdk's CLI), verifies the
  recording with `rerun rrd verify`, and checks with `rerun.experimental.RrdReader` that the
  radar points arrive as Points3D and the /tf transforms as Transform3D.

Exit status 0 when every check passes, 1 otherwise (the failing check is printed).
"""

import argparse
import json
import os
import struct
import subprocess
import sys
import tempfile
from pathlib import Path

from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

EPOCH_NS = 1_609_459_200_000_000_000
PERIOD_NS = 100_000_000
FLOAT32 = 7  # foxglove.PackedElementField.NumericType.FLOAT32
FIELDS = ["x", "y", "z", "rcs", "v_r", "v_r_compensated", "time"]
CHANNELS = {
    "/vod/frame": ("ratrack.FrameInfo", "jsonschema", "json"),
    "/radar/points": ("foxglove.PointCloud", "protobuf", "protobuf"),
    "/tf": ("foxglove.FrameTransform", "protobuf", "protobuf"),
    "/labels/boxes": ("foxglove.SceneUpdate", "protobuf", "protobuf"),
    "/labels/objects": ("ratrack.LabelObjects", "jsonschema", "json"),
}
OPTIONAL = {
    "/ratrack/segmentation": ("ratrack.Segmentation", "jsonschema", "json"),
    "/ratrack/tracks": ("ratrack.Tracks", "jsonschema", "json"),
    "/ratrack/config": ("ratrack.TrackerConfig", "jsonschema", "json"),
}
METADATA_KEYS = [
    "format", "dataset", "clip", "split", "first_frame", "last_frame", "frame_count",
    "radar_variant", "source_root", "converter", "converter_version", "time_base",
]
VARIANT_DIRS = {"radar": ["radar"], "radar_3frames": ["radar_3frames", "radar_3_scans"],
                "radar_5frames": ["radar_5frames", "radar_5_scans"]}


class JsonDecoderFactory(McapDecoderFactory):
    """Decodes the log's JSON channels (`mcap` ships no JSON decoder)."""

    def decoder_for(self, message_encoding, schema):
        if message_encoding == "json":
            return lambda data: json.loads(data)
        return None


class CheckError(Exception):
    pass


def check(cond, what):
    if not cond:
        raise CheckError(what)


def check_mcap(path, vod):
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory(), JsonDecoderFactory()])
        header = reader.get_header()
        summary = reader.get_summary()
        check(summary is not None, "no summary section")
        # Channels and schemas.
        topics = {}
        for ch in summary.channels.values():
            sch = summary.schemas.get(ch.schema_id)
            topics[ch.topic] = (sch.name if sch else "", sch.encoding if sch else "", ch.message_encoding)
        for topic, want in CHANNELS.items():
            check(topics.get(topic) == want, f"channel {topic}: {topics.get(topic)} != {want}")
        for topic, got in topics.items():
            check(topic in CHANNELS or OPTIONAL.get(topic) == got, f"unexpected channel {topic} {got}")
        for sch in summary.schemas.values():
            if sch.encoding == "jsonschema":
                json.loads(sch.data)  # must be valid JSON
        # Metadata.
        md = {}
        for m in reader.iter_metadata():
            md[m.name] = dict(m.metadata)
        check("ratrack" in md, f"no ratrack metadata record (have {sorted(md)})")
        r = md["ratrack"]
        missing = [k for k in METADATA_KEYS if k not in r]
        check(not missing, f"ratrack metadata lacks {missing}")
        check(r["format"] == "ratrack-vod-mcap/1", f"format {r['format']}")
        check("calibration" in md and len(json.loads(md["calibration"]["p2"])) == 12, "calibration record")
        check(header.library.startswith("vod2mcap ") or header.library.startswith("ratrack "), f"library {header.library}")
        root = Path(vod or r["source_root"])
        variant_dir = next((root / d for d in VARIANT_DIRS[r["radar_variant"]] if (root / d).is_dir()), None)
        check(variant_dir is not None, f"{root}: no {r['radar_variant']} tree")

        # Messages, decoded.
        counts = {}
        want_counts = {"/vod/frame": 0, "/radar/points": 0, "/tf": 0, "/labels/boxes": 0, "/labels/objects": 0}
        frames = []
        xyz = []
        info = None
        n_points = 0
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            topic = channel.topic
            counts[topic] = counts.get(topic, 0) + 1
            frame = message.sequence
            check(message.log_time == EPOCH_NS + frame * PERIOD_NS, f"{topic} frame {frame}: log_time {message.log_time}")
            check(message.publish_time == message.log_time, f"{topic} frame {frame}: publish_time")
            if topic == "/vod/frame":
                info = decoded if isinstance(decoded, dict) else json.loads(message.data)
                check(info["frame"] == frame, f"/vod/frame {frame}: frame field {info['frame']}")
                frames.append(frame)
                want_counts["/vod/frame"] += 1
                want_counts["/radar/points"] += 1
                want_counts["/tf"] += (info["pose"] is not None) + 1 + (info["calib"]["t_camera_lidar"] is not None)
                if info["labelled"]:
                    want_counts["/labels/boxes"] += 1
                    want_counts["/labels/objects"] += 1
                continue
            check(info is not None and info["frame"] == frame, f"{topic} frame {frame} before its /vod/frame")
            if topic == "/radar/points":
                check(decoded.frame_id == "radar", f"points frame_id {decoded.frame_id}")
                check(decoded.point_stride == 28, f"point_stride {decoded.point_stride}")
                got = [(fl.name, fl.offset, fl.type) for fl in decoded.fields]
                check(got == [(n, 4 * i, FLOAT32) for i, n in enumerate(FIELDS)], f"fields {got}")
                ts = decoded.timestamp.seconds * 1_000_000_000 + decoded.timestamp.nanos
                check(ts == message.log_time, f"points timestamp {ts}")
                src = variant_dir / "training" / "velodyne" / f"{frame:05d}.bin"
                check(bytes(decoded.data) == src.read_bytes(), f"frame {frame}: points differ from {src}")
                check(len(decoded.data) // 28 == info["n_points"], f"frame {frame}: n_points")
                n_points += len(decoded.data) // 28
                raw = bytes(decoded.data)
                for i in range(0, len(raw), 28):
                    xyz.append(struct.unpack_from("<3f", raw, i))
            elif topic == "/tf":
                pair = (decoded.parent_frame_id, decoded.child_frame_id)
                check(pair in [("odom", "radar"), ("radar", "camera"), ("camera", "lidar")], f"tf {pair}")
                q = decoded.rotation
                check(abs(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w - 1) < 1e-9, f"tf {pair}: quaternion not unit")
            elif topic == "/labels/boxes":
                check(len(decoded.entities) == info["n_labels"], f"frame {frame}: {len(decoded.entities)} boxes")
                for e in decoded.entities:
                    keys = {kv.key for kv in e.metadata}
                    check({"class", "moving", "track_id"} <= keys, f"box metadata {keys}")
                    check(e.frame_id == "radar" and len(e.cubes) == 1, "box entity")
            elif topic == "/labels/objects":
                objs = decoded if isinstance(decoded, dict) else json.loads(message.data)
                check(len(objs["objects"]) == info["n_labels"], f"frame {frame}: objects")
        stats = summary.statistics
        by_topic = {summary.channels[cid].topic: n for cid, n in stats.channel_message_counts.items()}
        for topic, n in want_counts.items():
            check(counts.get(topic, 0) == n, f"{topic}: {counts.get(topic, 0)} messages, expected {n}")
            check(by_topic.get(topic, 0) == n, f"{topic}: summary statistics say {by_topic.get(topic, 0)}")
        check(len(frames) == int(r["frame_count"]), f"{len(frames)} frames, metadata says {r['frame_count']}")
        check(frames == sorted(frames), "frames out of order")
        if frames:
            check((frames[0], frames[-1]) == (int(r["first_frame"]), int(r["last_frame"])), "frame range")
    print(f"ok: {path}: {len(frames)} frames, {n_points} points, channels and counts match, points equal the .bin bytes")
    return xyz, counts.get("/tf", 0)


def rerun_cli():
    exe = Path(sys.executable).parent / "rerun"
    return str(exe) if exe.exists() else "rerun"


def check_rerun(path, want_xyz, n_tf):
    import rerun  # noqa: F401  (fails clearly when rerun-sdk is missing)
    from rerun.experimental import RrdReader

    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, XDG_CONFIG_HOME=tmp, RERUN_ANALYTICS="0")
        cli = rerun_cli()
        subprocess.run([cli, "analytics", "disable"], env=env, check=False, capture_output=True)
        rrd = Path(tmp) / "out.rrd"
        p = subprocess.run([cli, "mcap", "convert", str(path), "-o", str(rrd)], env=env, capture_output=True, text=True)
        check(p.returncode == 0 and rrd.exists(), f"rerun mcap convert failed: {p.stderr[-2000:]}")
        p = subprocess.run([cli, "rrd", "verify", str(rrd)], env=env, capture_output=True, text=True)
        check(p.returncode == 0, f"rerun rrd verify failed: {p.stderr[-2000:]}")
        store = RrdReader(str(rrd)).store()
        cols = {(c.entity_path, c.archetype, c.component) for c in store.schema().component_columns()}
        check(("/radar/points", "rerun.archetypes.Points3D", "Points3D:positions") in cols,
              "no Points3D positions on /radar/points")
        check(("/tf", "rerun.archetypes.Transform3D", "Transform3D:translation") in cols,
              "no Transform3D on /tf")
        # The positions are the x, y, z of the log's points (same f32 values), frame by frame.
        got_xyz, tf_rows = [], 0
        for chunk in store.stream().to_chunks():
            entity = str(chunk.entity_path)
            batch = chunk.to_record_batch()
            names = batch.schema.names
            if entity == "/radar/points" and "Points3D:positions" in names:
                for row in batch.column(names.index("Points3D:positions")).to_pylist():
                    got_xyz.extend(tuple(p) for p in row or [])
            if entity == "/tf" and "Transform3D:translation" in names:
                tf_rows += sum(1 for r in batch.column(names.index("Transform3D:translation")).to_pylist() if r)
        check(sorted(got_xyz) == sorted(want_xyz), f"Rerun has {len(got_xyz)} points, the log {len(want_xyz)}")
        check(tf_rows == n_tf, f"Rerun has {tf_rows} transforms, the log {n_tf}")
    print(f"ok: {path}: rerun import has Points3D and Transform3D ({len(got_xyz)} points, {tf_rows} transforms)")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("log", type=Path)
    ap.add_argument("--vod", type=Path, help="VoD root (default: the log's source_root metadata)")
    ap.add_argument("--rerun", action="store_true", help="also check the Rerun import")
    a = ap.parse_args()
    try:
        xyz, n_tf = check_mcap(a.log, a.vod)
        if a.rerun:
            check_rerun(a.log, xyz, n_tf)
    except CheckError as e:
        print(f"FAIL: {a.log}: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
