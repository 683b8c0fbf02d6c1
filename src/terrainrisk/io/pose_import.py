"""Import the poses of one bag (the ``poses`` stage): a pose source -> base_link poses in odom, with a report.

``load_config`` reads ``dataset.bags.<id>`` (its ``poses`` entry overrides the ``poses`` section), ``sensors`` and
``poses``. The source (``poses.source.kind``) gives the pose of ``pose_frame``; the extrinsic from
``<extracted>/transforms.yaml`` turns it into base_link. ``import_poses`` writes, atomically, into
``out``:

- ``poses.parquet``: ``stamp_ns`` int64, ``px py pz``, ``qx qy qz qw`` float64 (base_link in odom),
  sorted, duplicate stamps removed, the jitter smoothed over ``smooth_s`` (``smooth_poses``).
- ``report.json``: source, count, rate, time range, gaps over ``gap_warn_s``, warnings, the
  extracted frames' time range it covers, and how far the smoothing moved the poses
  (``smoothing``: RMS and largest position and rotation change).
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from omegaconf import DictConfig, OmegaConf

from terrainrisk.core.atomic import atomic_dir
from terrainrisk.core.config import check_range, select, to_schema
from terrainrisk.core.errors import ConfigError, InputError
from terrainrisk.core.sensors import SensorsConfig
from terrainrisk.io.bags import BagEntry, bag_config, open_bag
from terrainrisk.io.poses import (
    NS,
    POSE_TYPES,
    PoseTable,
    clean_poses,
    fmt_range,
    pose_report,
    poses_from_bag,
    read_kitti,
    read_lio_sam_pcd,
    read_tum,
    smooth_poses,
    tf_chain_poses,
    to_base_link,
)
from terrainrisk.io.tf import load_transforms, tree_from_bag

log = logging.getLogger(__name__)

KINDS = ("odometry", "pose", "path", "tf", "lio_sam_pcd", "tum", "kitti")


@dataclass
class PoseSourceConfig:
    kind: str = "odometry"
    """odometry | pose | path | tf | lio_sam_pcd | tum | kitti."""
    topic: str | None = None
    """Bag topic (odometry/pose/path); null: sensors.odometry.topic."""
    file: str | None = None
    """Pose file (lio_sam_pcd, tum, kitti)."""
    times_file: str | None = None
    """kitti: the times file (one time in seconds a line)."""
    time_offset_s: float = 0.0
    """Seconds added to the times of a file source."""
    pose_frame: str | None = None
    """Frame whose pose the source gives; null: sensors.odometry.pose_frame (tf: the child frame)."""
    parent_frame: str | None = None
    """tf: chain parent; null: sensors.odom_frame."""
    child_frame: str | None = None
    """tf: chain child; null: sensors.base_frame."""
    stamp: str = "header"
    """Bag sources: header (message stamps) or bag (recording time)."""

    def validate(self) -> None:
        if self.kind not in KINDS:
            raise ConfigError(
                f"params 'poses.source.kind' is '{self.kind}'; expected one of {', '.join(KINDS)}"
            )
        if self.kind in ("lio_sam_pcd", "tum", "kitti") and not self.file:
            raise ConfigError(f"params 'poses.source.file' must be set for kind {self.kind}")
        if self.kind == "kitti" and not self.times_file:
            raise ConfigError("params 'poses.source.times_file' must be set for kind kitti")
        if self.stamp not in ("header", "bag"):
            raise ConfigError(
                f"params 'poses.source.stamp' is '{self.stamp}'; expected header or bag"
            )


@dataclass
class PosesConfig:
    source: PoseSourceConfig = field(default_factory=PoseSourceConfig)
    """Where the poses come from."""
    gap_warn_s: float = 0.5
    """Gaps between consecutive poses longer than this are listed in report.json."""
    require_coverage: bool = True
    """The poses must cover the extracted camera frames' time range."""
    default_typestore: str = "ros2_humble"
    """rosbags typestore for ROS2 bags without message definitions."""
    smooth_s: float = 0.6
    """The odometry's pose-to-pose jitter smoothed: each pose from a quadratic in time fitted to
    the poses within this window (s; 0 = as recorded). No fit reaches across a gap."""

    def validate(self) -> None:
        self.source.validate()
        if self.gap_warn_s <= 0:
            raise ConfigError(f"params 'poses.gap_warn_s' must be > 0; got {self.gap_warn_s}")
        check_range("poses.smooth_s", self.smooth_s, 0, 10)


def read_source(
    cfg: PosesConfig, entry: BagEntry, sensors: SensorsConfig, bag_id: str
) -> tuple[PoseTable, dict, str]:
    """Poses of the configured source (cleaned) with a description, and the frame they are of."""
    src = cfg.source
    offset = int(round(src.time_offset_s * NS))
    desc: dict[str, Any] = {"kind": src.kind}
    pose_frame = src.pose_frame or sensors.odometry.pose_frame or sensors.base_frame
    if src.kind in POSE_TYPES or src.kind == "tf":
        with open_bag(entry.path, cfg.default_typestore, f"dataset.bags.{bag_id}.path") as bag:
            desc["bag"] = bag.name
            if src.kind == "tf":
                parent = src.parent_frame or sensors.odom_frame
                child = src.child_frame or sensors.base_frame
                tree = tree_from_bag(
                    bag,
                    sensors.tf_static_topic if bag.has_topic(sensors.tf_static_topic) else None,
                    sensors.tf_topic,
                )
                stamps, pos, quat, info = tf_chain_poses(tree, parent, child)
                pose_frame = src.pose_frame or child
            else:
                topic = src.topic or sensors.odometry.topic
                if not topic:
                    raise ConfigError(
                        f"params 'poses.source.topic' is not set and sensors.odometry.topic is empty (kind {src.kind})"
                    )
                stamps, pos, quat, info = poses_from_bag(bag, topic, src.kind, src.stamp)
        stamps = stamps + offset
    elif src.kind == "tum":
        stamps, pos, quat, info = read_tum(src.file)
        stamps = stamps + offset
    elif src.kind == "kitti":
        stamps, pos, quat, info = read_kitti(src.file, src.times_file, offset)
    else:
        stamps, pos, quat, info = read_lio_sam_pcd(src.file)
        stamps = stamps + offset
    desc.update(info)
    desc["pose_frame"] = pose_frame
    name = (
        desc.get("topic")
        or desc.get("file")
        or f"{desc.get('parent_frame')}->{desc.get('child_frame')}"
    )
    table = clean_poses(stamps, pos, quat, f"pose source {src.kind} {name}")
    return table, desc, pose_frame


def extrinsic(transforms: dict, frame: str, path: Path) -> np.ndarray:
    """``T_base_frame`` of ``frame`` from a loaded transforms.yaml."""
    if frame == transforms["base_frame"]:
        return np.eye(4)
    pf = transforms.get("pose_frame")
    if pf and pf.get("frame") == frame:
        return pf["T_base_frame"]
    if frame in transforms.get("static_frames", {}):
        return transforms["static_frames"][frame]
    known = sorted({transforms["base_frame"], *(transforms.get("static_frames") or {})})
    raise InputError(
        f"{path}: no transform from {transforms['base_frame']} to pose frame '{frame}'; frames: {', '.join(known)}"
    )


def import_poses(
    cfg: PosesConfig,
    entry: BagEntry,
    sensors: SensorsConfig,
    extracted: Path,
    out: Path,
    bag_id: str = "bag",
) -> dict:
    """Import the poses of one bag into ``out`` (atomically). Returns the report."""
    tpath = Path(extracted) / "transforms.yaml"
    transforms = load_transforms(tpath)
    table, desc, pose_frame = read_source(cfg, entry, sensors, bag_id)
    T_base_pf = extrinsic(transforms, pose_frame, tpath)
    base = to_base_link(table, T_base_pf)
    gap_ns = int(round(cfg.gap_warn_s * NS))  # a gap both warns and bounds the smoothing
    base, smoothing = smooth_poses(base, cfg.smooth_s, gap_ns)
    report = pose_report(base, gap_ns, desc)
    report["smoothing"] = smoothing
    report["T_base_pose_frame"] = T_base_pf.tolist()
    fpath = Path(extracted) / "frames.parquet"
    if fpath.is_file():
        fst = pd.read_parquet(fpath, columns=["stamp_ns"])["stamp_ns"].to_numpy(np.int64)
        if len(fst):
            lo, hi = int(fst.min()), int(fst.max())
            report["frames_range_ns"] = [lo, hi]
            p0, p1 = base.time_range
            covered = lo >= p0 and hi <= p1
            report["frames_covered"] = bool(covered)
            if not covered and cfg.require_coverage:
                raise InputError(
                    f"poses of bag '{bag_id}' ({desc['kind']}) cover {fmt_range(p0, p1)} but the extracted "
                    f"camera frames span {fmt_range(lo, hi)}"
                )
    elif cfg.require_coverage:
        raise InputError(
            f"{fpath} not found; the poses stage checks coverage of the extracted frames"
        )
    with atomic_dir(out) as tmp:
        base.save(tmp / "poses.parquet")
        (tmp / "report.json").write_text(json.dumps(report, indent=2))
    return report


def load_config(params: DictConfig, bag_id: str) -> tuple[PosesConfig, BagEntry, SensorsConfig]:
    entry, sensors, _ = bag_config(params, bag_id)
    section = select(params, "poses")
    if entry.poses:
        section = OmegaConf.merge(section, entry.poses)
    return to_schema(section, PosesConfig, "poses"), entry, sensors
