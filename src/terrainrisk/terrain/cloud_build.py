"""The ``clouds`` stage's run: a filtered, segmented 3D terrain model per camera frame of a bag.

``CloudsConfig`` is the schema of the ``clouds`` params section: ``CloudParams`` (the cloud
builder's options) plus the stage's crop and pose-gap keys. ``build_clouds`` writes into ``out``:
``frames/<stamp_ns>.npz`` (see ``terrainrisk.terrain.clouds``), ``summary.parquet`` (one row per
frame: scans used, points merged / pre-cropped / voxelised / kept, ground, obstacle, flags),
``scans.parquet`` (one row per scan: points raw / finite / in range / outside the body / after
dust removal, pose found), ``kept/<lidar>.npz`` (bit-packed flags over every raw point of that
LiDAR: ``pre_dust`` after the range and body filters, ``kept`` after dust removal too; ``n``) and
``meta.json``.
"""

from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from omegaconf import DictConfig
from tqdm import tqdm

from terrainrisk.core.atomic import atomic_dir
from terrainrisk.core.camera import CameraModel
from terrainrisk.core.config import load_section
from terrainrisk.core.errors import ConfigError, InputError
from terrainrisk.core.vehicle import BodyBox
from terrainrisk.io.bags import bag_config
from terrainrisk.io.poses import PoseInterpolator
from terrainrisk.io.tf import load_transforms
from terrainrisk.terrain.clouds import (
    CloudParams,
    FrameCloud,
    LidarScans,
    ScanCache,
    build_frame_cloud,
    camera_view_crop,
    save_frame_cloud,
)

log = logging.getLogger(__name__)


@dataclass
class CloudsConfig(CloudParams):
    crop_to_camera: bool = True
    """keep only points the camera can see (its field of view plus crop_margin_deg)"""
    crop_margin_deg: float = 5.0
    """margin around the camera's field of view kept in each frame's cloud (deg)"""
    segment_margin_deg: float = 30.0
    """wider margin of the region segmented into ground/obstacle before the final crop (deg)"""
    max_pose_gap_s: float = 0.5
    """a scan whose time falls in a pose gap longer than this is skipped, never misplaced"""

    def validate(self) -> None:
        if self.min_range < 0 or self.max_range <= self.min_range:
            raise ConfigError(
                f"params 'clouds.min_range/max_range' must satisfy 0 <= min < max, got {self.min_range}, {self.max_range}"
            )
        if self.window_before_s < 0 or self.window_after_s < 0:
            raise ConfigError("params 'clouds.window_before_s/window_after_s' must be >= 0")
        if self.voxel < 0 or self.ground_cell <= 0 or self.ground_window < self.ground_cell:
            raise ConfigError(
                "params 'clouds.voxel/ground_cell/ground_window' must satisfy voxel >= 0, 0 < cell <= window"
            )
        if not 0 <= self.obstacle_low_height <= self.obstacle_height or self.obstacle_grow < 0:
            raise ConfigError(
                "params 'clouds.obstacle_low_height/obstacle_grow' must satisfy "
                f"0 <= obstacle_low_height <= obstacle_height ({self.obstacle_height}) and grow >= 0"
            )


def params_record(cfg: CloudsConfig, body_box: BodyBox) -> dict:
    """The params as meta.json records them: the clouds section with the body box it used
    (``body_box_min/max`` beside ``remove_body``)."""
    out = {}
    for key, value in asdict(cfg).items():
        out[key] = value
        if key == "remove_body":
            out["body_box_min"], out["body_box_max"] = list(body_box.min), list(body_box.max)
    return out


def camera_frame_cloud(
    cache: ScanCache,
    stamp: int,
    lidar_ids: list[str],
    camera: CameraModel,
    T_odom_cam: np.ndarray | None,
    cfg: CloudsConfig,
) -> FrameCloud:
    """The cloud of the camera frame at ``stamp``: segmented over the camera's view widened by
    ``segment_margin_deg``, kept within ``crop_margin_deg`` of it (uncropped without a camera pose,
    ``T_odom_cam`` None, or with ``crop_to_camera`` off). Scans that left the window are evicted."""
    cache.evict_before(stamp - int(cfg.window_before_s * 1e9))
    pre = crop = None
    if cfg.crop_to_camera and T_odom_cam is not None:
        pre = camera_view_crop(T_odom_cam, camera, cfg.max_range, cfg.segment_margin_deg)
        crop = camera_view_crop(T_odom_cam, camera, cfg.max_range, cfg.crop_margin_deg)
    return build_frame_cloud(cache, stamp, lidar_ids, pre, crop)


def open_scans(
    extracted: Path, time_fields: dict[str, str] | None = None
) -> tuple[dict, list[str], dict[str, LidarScans]]:
    """The extracted bag's transforms, its LiDAR ids and every LiDAR's scans (per-point time by
    ``time_fields``, ``sensors.lidars.<id>.time_field``; auto where not given)."""
    tfs = load_transforms(extracted / "transforms.yaml")
    lidar_ids = list(tfs["lidars"])
    if not lidar_ids:
        raise InputError(f"{extracted / 'transforms.yaml'} lists no LiDARs")
    tf_ = time_fields or {}
    scans = {
        lid: LidarScans.load(extracted / "scans" / f"{lid}.npz", lid, tf_.get(lid, "auto"))
        for lid in lidar_ids
    }
    return tfs, lidar_ids, scans


def _write_kept(cache: ScanCache, scans: dict[str, LidarScans], folder: Path) -> None:
    """``kept/<lidar>.npz``: per raw point of each LiDAR, kept after range and body filters
    (``pre_dust``) and after dust removal too (``kept``), bit-packed."""
    folder.mkdir()
    for lid, sc in scans.items():
        pre_dust = np.zeros(len(sc.fields["x"]), bool)
        keep = np.zeros(len(sc.fields["x"]), bool)
        for (l2, i), (pre, kept) in cache.keep_flags.items():
            if l2 == lid:
                pre_dust[sc.offsets[i] : sc.offsets[i + 1]] = pre
                keep[sc.offsets[i] : sc.offsets[i + 1]] = kept
        np.savez(
            folder / f"{lid}.npz",
            pre_dust=np.packbits(pre_dust),
            kept=np.packbits(keep),
            n=len(keep),
        )


def build_clouds(
    cfg: CloudsConfig,
    body_box: BodyBox,
    extracted: Path,
    poses_dir: Path,
    out: Path,
    time_fields: dict[str, str] | None = None,
) -> dict:
    """The frame clouds of one extracted bag into ``out`` (atomically). Returns meta.json's
    content. ``time_fields``: per LiDAR id, how its points are timed (``load_config``)."""
    for path in (extracted, poses_dir):
        if not path.is_dir():
            raise InputError(f"input folder {path} not found")
    frames_path = extracted / "frames.parquet"
    if not frames_path.is_file():
        raise InputError(f"{frames_path} not found; run the extract stage first")
    frames = pd.read_parquet(frames_path)
    camera = CameraModel.load(extracted / "camera.yaml")
    poses = PoseInterpolator.from_parquet(
        poses_dir / "poses.parquet", max_gap_ns=int(cfg.max_pose_gap_s * 1e9)
    )
    tfs, lidar_ids, scans = open_scans(extracted, time_fields)
    T_base_lidar = {lid: tfs["lidars"][lid]["T_base_frame"] for lid in lidar_ids}
    T_base_cam = tfs["camera"]["T_base_frame"]
    cache = ScanCache(scans, T_base_lidar, poses, cfg, body_box)

    stamps = np.sort(frames["stamp_ns"].to_numpy(np.int64))
    T_cam_all, cam_ok = poses.interpolate(stamps, return_valid=True)
    rows = []
    with atomic_dir(out) as tmp:
        (tmp / "frames").mkdir()
        for stamp, T_odom_base, ok in tqdm(
            zip(stamps, T_cam_all, cam_ok, strict=True),
            total=len(stamps),
            desc="clouds",
            unit="frame",
        ):
            T_odom_cam = T_odom_base @ T_base_cam if ok else None
            fc = camera_frame_cloud(cache, int(stamp), lidar_ids, camera, T_odom_cam, cfg)
            if not ok:
                fc.summary["flags"] = ",".join(
                    f for f in (fc.summary["flags"], "no_camera_pose") if f
                )
            save_frame_cloud(tmp / "frames" / f"{stamp}.npz", fc)
            rows.append({**fc.summary, "file": f"frames/{stamp}.npz"})
        summary = pd.DataFrame(rows)
        summary.to_parquet(tmp / "summary.parquet", index=False)
        pd.DataFrame(cache.stats).to_parquet(tmp / "scans.parquet", index=False)
        _write_kept(cache, scans, tmp / "kept")
        meta = {
            "lidars": lidar_ids,
            "frames": len(stamps),
            "frames_empty": int((summary["kept"] == 0).sum()) if len(summary) else 0,
            "scans_total": sum(len(s) for s in scans.values()),
            "scans_processed": cache.processed,
            "scans_without_pose": len(cache.skipped_no_pose),
            "params": params_record(cfg, body_box),
        }
        (tmp / "meta.json").write_text(json.dumps(meta, indent=2))
    if cache.skipped_no_pose:
        log.warning(
            "%d scans had no pose at their time (outside coverage or in a gap) and were skipped",
            len(cache.skipped_no_pose),
        )
    return meta


def load_config(params: DictConfig, bag_id: str) -> tuple[CloudsConfig, BodyBox, dict[str, str]]:
    """The ``clouds`` section, ``vehicle.body_box`` and each LiDAR's ``time_field`` (from the
    bag's sensors, its overrides merged; ``bag_id`` must be configured)."""
    _, sensors, _ = bag_config(params, bag_id)
    time_fields = {lid: li.time_field or "auto" for lid, li in sensors.lidars.items()}
    return (
        load_section(CloudsConfig, "clouds", params),
        load_section(BodyBox, "vehicle.body_box", params),
        time_fields,
    )
