#!/usr/bin/env python3
"""Load every frame of a VoD-layout dataset through the official devkit (vod-tudelft 1.0.3)
and check a few invariants. Used by tests/synth_devkit.rs on vod-synth output; also works on
the real dataset.

    python scripts/check_devkit.py ROOT [--frames ID ...]

Per frame (ids from ROOT/ratrack_clips.csv if present, else every radar .bin):
  * FrameDataLoader(KittiLocations(ROOT), "NNNNN"): radar_data is N x 7 float32, 150-400 points
    on vod-synth data (--min-points/--max-points), finite;
  * FrameTransformMatrix: radar, LiDAR and projection matrices, and the odom/map/UTM poses;
  * FrameLabels(raw_labels).labels_dict and get_transformed_3d_label_corners(labels,
    t_radar_lidar, t_camera_lidar): finite corners; the devkit's box centre (built via the
    LiDAR) agrees with ratrack's (T_radar_camera * location + h/2) within 0.3 m;
  * label_2_tracking has as many lines as label_2;
  * v_r - v_r_compensated = -u.v_ego holds (least-squares fit, max residual < 1e-3).
Over the dataset: some labels have a 2D box taller than 40 px (the evaluator ignores the rest).
Exit code 0 when everything passes; the first failures are printed.
"""

import argparse
import csv
import os
import sys

import numpy as np

from vod.configuration import KittiLocations
from vod.frame import FrameDataLoader, FrameLabels, FrameTransformMatrix
from vod.visualization.helpers import get_transformed_3d_label_corners


def frame_ids(root):
    clip_file = os.path.join(root, "ratrack_clips.csv")
    if os.path.isfile(clip_file):
        ids = []
        with open(clip_file) as f:
            for row in csv.DictReader(f):
                ids.extend(range(int(row["first"]), int(row["last"]) + 1))
        return ids
    velo = os.path.join(root, "radar", "training", "velodyne")
    return sorted(int(n[:-4]) for n in os.listdir(velo) if n.endswith(".bin"))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("root")
    ap.add_argument("--frames", nargs="*", type=int)
    ap.add_argument("--min-points", type=int, default=150)
    ap.add_argument("--max-points", type=int, default=400)
    a = ap.parse_args()

    kl = KittiLocations(root_dir=a.root)
    ids = a.frames or frame_ids(a.root)
    failures = []
    n_labels = n_tall = n_points = n_frames = n_unlabelled = 0

    def fail(fid, msg):
        failures.append(f"frame {fid:05d}: {msg}")

    for fid in ids:
        name = f"{fid:05d}"
        fdl = FrameDataLoader(kitti_locations=kl, frame_number=name)
        radar = fdl.radar_data
        if radar is None:
            fail(fid, "no radar data")
            continue
        n_frames += 1
        if radar.ndim != 2 or radar.shape[1] != 7 or radar.dtype != np.float32:
            fail(fid, f"radar data shape {radar.shape} dtype {radar.dtype}")
            continue
        n_points += len(radar)
        if not (a.min_points <= len(radar) <= a.max_points):
            fail(fid, f"{len(radar)} radar points")
        if not np.isfinite(radar).all():
            fail(fid, "non-finite radar values")

        tm = FrameTransformMatrix(fdl)
        for attr in ("t_camera_radar", "t_radar_camera", "t_camera_lidar", "t_radar_lidar",
                     "camera_projection_matrix", "t_odom_camera", "t_map_camera", "t_utm_camera"):
            m = getattr(tm, attr)
            if m is None or not np.isfinite(m).all():
                fail(fid, f"{attr} missing or not finite")

        # Ego velocity from Doppler: v_r - v_comp = -u . v_ego.
        if len(radar) >= 3:
            u = radar[:, :3].astype(np.float64)
            u /= np.linalg.norm(u, axis=1, keepdims=True)
            b = -(radar[:, 4].astype(np.float64) - radar[:, 5].astype(np.float64))
            v, *_ = np.linalg.lstsq(u, b, rcond=None)
            res = np.abs(u @ v - b).max()
            if res > 1e-3:
                fail(fid, f"v_r relation residual {res:.2e}")

        label_file = os.path.join(a.root, "lidar", "training", "label_2", name + ".txt")
        if not os.path.isfile(label_file):
            n_unlabelled += 1  # test frames have no labels (the devkit would log an error)
            continue
        raw = fdl.raw_labels
        if raw is None:
            fail(fid, "label_2 file exists but the devkit read no labels")
            continue
        labels = FrameLabels(raw)
        lab = labels.labels_dict
        n_labels += len(lab)
        track_file = os.path.join(a.root, "lidar", "training", "label_2_tracking", name + ".txt")
        if os.path.isfile(track_file):
            with open(track_file) as f:
                n_track = sum(1 for line in f if line.strip())
            if n_track != len(raw):
                fail(fid, f"{len(raw)} label_2 lines but {n_track} label_2_tracking lines")
        for line in raw:
            f = line.split()
            if float(f[7]) - float(f[5]) > 40.0:
                n_tall += 1
        if not lab:
            continue
        corners = get_transformed_3d_label_corners(labels, tm.t_radar_lidar, tm.t_camera_lidar)
        for k, (l, c) in enumerate(zip(lab, corners)):
            pts = np.asarray(c["corners_3d_transformed"])[:, :3]
            if pts.shape != (8, 3) or not np.isfinite(pts).all():
                fail(fid, f"label {k}: corners {pts.shape}")
                continue
            devkit_centre = pts.mean(axis=0)
            ours = (tm.t_radar_camera @ np.array([l["x"], l["y"], l["z"], 1.0]))[:3]
            ours[2] += l["h"] / 2.0
            if np.linalg.norm(devkit_centre - ours) > 0.3:
                fail(fid, f"label {k}: devkit centre {devkit_centre} vs radar-frame centre {ours}")

    if n_labels and n_tall == 0:
        failures.append("no label has a 2D box taller than 40 px (the evaluator would ignore all)")
    if n_frames == 0:
        failures.append("no frames loaded")
    print(f"devkit check: {n_frames} frames ({n_unlabelled} without labels), {n_points} radar points, "
          f"{n_labels} labels ({n_tall} taller than 40 px), {len(failures)} failures")
    for f in failures[:20]:
        print("FAIL", f)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
