"""The ``labels`` stage's run: self-supervised masks of where the vehicle will drive, per image.

``LabelsConfig`` is the schema of the ``labels`` params section: ``LabelOptions`` (how one frame
is labelled, ``terrainrisk.terrain.labels``) plus the stage's keys. ``label_drive`` writes into
``out`` a training set for the site's model:
    ``images/<stamp_ns>.<ext>`` (the camera images, bytes copied), ``masks/<stamp_ns>.png``
    (uint8 0/255, image size, hood excluded), ``overlays/<stamp_ns>.jpg`` (for people),
    ``frames.parquet`` (one row per frame: ``stamp_ns, image_file, mask_file, overlay_file,
    mask_share, usable, flags, horizon_s, points_projected, points_in_view, points_occluded,
    cloud_points``), ``contacts.parquet`` (one row per contact point: ``stamp_ns, k, wheel, side,
    u, v, z_cam, in_view, occluded, evidence``; side 0 = the tyre's inner edge, 1 = outer) and
    ``meta.json``.
Flags: ``no_pose`` (the frame's time is not covered: skipped), ``slow`` (slower than
``min_speed_mps``: skipped), ``horizon_short`` (the poses end before the horizon, in time or
distance, is reached: what is covered is used), ``no_cloud`` (no frame cloud), ``empty_mask``.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
from omegaconf import DictConfig, OmegaConf

from terrainrisk.core import pool
from terrainrisk.core.atomic import atomic_dir
from terrainrisk.core.camera import CameraModel, polygon_mask
from terrainrisk.core.config import check_range, load_section, select
from terrainrisk.core.errors import ConfigError, InputError
from terrainrisk.core.geometry import invert
from terrainrisk.core.vehicle import BodyBox, VehicleConfig, VehicleGeometry
from terrainrisk.io.bags import bag_config, bag_entry
from terrainrisk.io.poses import PoseInterpolator
from terrainrisk.io.tf import load_transforms
from terrainrisk.terrain.clouds import load_frame_cloud
from terrainrisk.terrain.labels import (
    LabelOptions,
    label_frame,
    overlay,
    speed_ahead,
    trajectory_ahead,
)
from terrainrisk.terrain.lidar_view import LidarImages
from terrainrisk.terrain.occlusion import LIDAR_TESTS
from terrainrisk.terrain.pose_refine import (
    REFINE_METHODS,
    IcpParams,
    PoseChain,
    ScanSets,
    refine_chain,
    refine_trajectory,
)

log = logging.getLogger(__name__)


@dataclass
class LabelsConfig(LabelOptions):
    """Schema of the ``labels`` params section."""

    without_cloud: str = "skip"
    """a frame without a cloud: skip it, or project without occlusion filtering (project)"""
    min_horizon_s: float = 1.0
    """frames whose covered horizon is shorter are flagged unusable"""
    min_mask_share: float = 0.002
    """masks covering less of the image than this are flagged empty_mask (unusable)"""
    max_pose_gap_s: float = 0.5
    """poses further apart than this are a gap; the horizon stops there"""
    overlays: bool = True
    """write an overlay JPEG per frame"""
    min_speed_mps: float = 0.0
    """frames where the vehicle moves slower than this (m/s, mean over ``speed_window_s`` ahead)
    are skipped with the flag ``slow``: a standing vehicle's trajectory is a point; 0 = off"""
    speed_window_s: float = 1.0
    """the time ahead of a frame its speed is measured over (s)"""
    jobs: int | None = 0
    """worker processes (0 or null: one per usable core); the outputs do not depend on it, and
    dvc.yaml does not track it"""
    refine_poses: str = "chain"
    """none: the odometry's relative poses over the horizon as they are; icp: corrected by
    scan-to-map ICP of the LiDAR scans along the horizon against those at the frame, ~4
    registrations a frame; chain: by the drive's chain of scan-to-scan registrations every
    ``chain_link_s``, each serving every frame whose horizon spans it (``pose_refine``; keys
    icp_* and chain_*)"""
    icp_anchor_s: float = 1.0
    """icp: a registration every this far along the horizon (s), and one at its end"""
    icp_voxel: float = 0.2
    """icp: voxel (m) the scans are downsampled to; normals from 3 voxels around"""
    icp_max_dist: float = 0.5
    """icp: correspondences farther apart than this are not matched (m)"""
    icp_iterations: int = 30
    """icp: iterations at most"""
    icp_min_range: float = 1.0
    """icp: scan points nearer the sensor than this are left out (m)"""
    icp_max_range: float = 40.0
    """icp: scan points farther than this are left out (m)"""
    icp_min_points: int = 500
    """icp: a registration needs this many points on either side and matched"""
    icp_min_fitness: float = 0.5
    """icp: share of the scan's points matched, at least"""
    icp_max_rmse: float = 0.3
    """icp: inlier RMSE at most (m)"""
    icp_min_constraint: float = 0.01
    """icp: smallest eigenvalue of the matched normals' mean n nT (0..1/3), at least: a scene
    that does not pin down every translation (a flat plane, one wall) falls back to odometry"""
    icp_max_correction_m: float = 0.5
    """icp: a correction of the odometry larger than this (m) is rejected"""
    icp_max_correction_deg: float = 2.0
    """icp: a correction larger than this (deg) is rejected"""

    chain_link_s: float = 0.5
    """chain: a link every this far along the drive (s); in place of icp_anchor_s"""
    chain_max_dist: float = 0.35
    """chain: correspondence distance at most (m); in place of icp_max_dist"""

    def icp(self) -> IcpParams:
        """The registrations' settings: the icp_* keys, with chain_* in place for ``chain``."""
        p = IcpParams(
            **{f.name: getattr(self, "icp_" + f.name) for f in dataclasses.fields(IcpParams)}
        )
        if self.refine_poses == "chain":
            p = dataclasses.replace(p, anchor_s=self.chain_link_s, max_dist=self.chain_max_dist)
        return p

    def validate(self) -> None:
        super().validate()
        if self.refine_poses not in REFINE_METHODS:
            raise ConfigError(
                f"params 'labels.refine_poses' is '{self.refine_poses}'; expected one of "
                f"{', '.join(REFINE_METHODS)}"
            )
        check_range("labels.icp_anchor_s", self.icp_anchor_s, 0, 60, lo_open=True)
        check_range("labels.icp_voxel", self.icp_voxel, 0, 5, lo_open=True)
        check_range("labels.icp_max_dist", self.icp_max_dist, 0, 10, lo_open=True)
        check_range("labels.icp_iterations", self.icp_iterations, 1, 1000)
        check_range("labels.icp_min_range", self.icp_min_range, 0, 1000)
        check_range(
            "labels.icp_max_range", self.icp_max_range, self.icp_min_range, 1000, lo_open=True
        )
        check_range("labels.icp_min_points", self.icp_min_points, 3, 10**7)
        check_range("labels.icp_min_fitness", self.icp_min_fitness, 0, 1)
        check_range("labels.icp_max_rmse", self.icp_max_rmse, 0, 10, lo_open=True)
        check_range("labels.icp_min_constraint", self.icp_min_constraint, 0, 1 / 3)
        check_range("labels.icp_max_correction_m", self.icp_max_correction_m, 0, 100)
        check_range("labels.icp_max_correction_deg", self.icp_max_correction_deg, 0, 180)
        check_range("labels.chain_link_s", self.chain_link_s, 0, 60, lo_open=True)
        check_range("labels.chain_max_dist", self.chain_max_dist, 0, 10, lo_open=True)
        pool.check_jobs(self.jobs, "labels.jobs")
        check_range("labels.min_horizon_s", self.min_horizon_s, 0)
        check_range("labels.min_mask_share", self.min_mask_share, 0, 1)
        check_range("labels.max_pose_gap_s", self.max_pose_gap_s, 0, lo_open=True)
        check_range("labels.min_speed_mps", self.min_speed_mps, 0, 100)
        check_range("labels.speed_window_s", self.speed_window_s, self.step_s, 60)
        if self.without_cloud not in ("skip", "project"):
            raise ConfigError(
                f"params 'labels.without_cloud' is '{self.without_cloud}'; expected skip or project"
            )


EMPTY_ROW = {
    "stamp_ns": 0,
    "image_file": "",
    "mask_file": "",
    "overlay_file": "",
    "mask_share": 0.0,
    "usable": False,
    "flags": "",
    "horizon_s": 0.0,
    "points_projected": 0,
    "points_in_view": 0,
    "points_occluded": 0,
    "cloud_points": 0,
}
"""A row of frames.parquet before the frame is labelled (the columns, in order)."""
CONTACT_COLUMNS = ["stamp_ns", "k", "wheel", "side", "u", "v", "z_cam", "in_view", "occluded", "evidence"]  # fmt: skip
FLAGS = ("no_pose", "slow", "horizon_short", "no_cloud", "empty_mask")
# keys added after the paper's labels were made: meta.json records them (and counts the flag
# ``slow``) only when they are on, so that the default labels stay byte-for-byte what they were
_LATER_KEYS = {"horizon_m": None, "min_speed_mps": 0.0, "speed_window_s": None}
REFINE_COLUMNS = ["stamp_ns", "anchor_s", "scan_s", "accepted", "reason", "fitness", "rmse", "constraint", "dx", "dy", "dz", "droll_deg", "dpitch_deg", "dyaw_deg"]  # fmt: skip
"""``refine.parquet`` (written with ``refine_poses`` on): one row per frame and ICP anchor; the
correction (m, deg; base_link at the frame) is the accepted one, or the one in force on rejection."""
RUN_KEYS = ("jobs",)
"""Keys that change how a run is carried out, never its outputs: not recorded, not tracked by DVC."""
AUTO_FRAMES_PER_JOB = 60
"""With ``jobs`` 0/null, one worker per this many frames at most; an explicit ``jobs`` is used as
given. Labelling a frame takes ~10-20 ms on the default camera, and while the workers start
(~1 s on 2 cores) this process labels frames itself (``pool.Pool.map``): on the default 159-frame
drive two workers took 5.6 s against 7.0 s for one (bench/README.md), below ~120 frames one is
kept (not measured there)."""


@dataclass
class _Drive:
    """What labelling every frame of a drive shares: read once from the stage's inputs."""

    extracted: Path
    clouds_dir: Path
    camera: CameraModel
    T_cam_base: np.ndarray
    poses: PoseInterpolator
    contacts: np.ndarray
    hood: np.ndarray
    wheel_names: np.ndarray
    scan_sets: ScanSets | None = None
    """the LiDAR scans the poses are refined with (``refine_poses`` icp or chain), else None"""
    chain: PoseChain | None = None
    """``refine_poses: chain``: the drive's chain of links (empty when handed to the workers:
    ``label_drive`` computes the links first and hands each chunk of frames those it reads)"""
    lidar_images: LidarImages | None = None
    """the LiDAR scans as range images (``occlusion`` lidar_range or combined), else None"""


def _open_drive(cfg, vehicle, hood_polygon, extracted: Path, poses_dir: Path, clouds_dir: Path,
                time_fields: dict[str, str] | None = None):  # fmt: skip
    for path in (extracted, poses_dir, clouds_dir):
        if not path.is_dir():
            raise InputError(f"input folder {path} not found")
    frames_path = extracted / "frames.parquet"
    if not frames_path.is_file():
        raise InputError(f"{frames_path} not found; run the extract stage first")
    frames = pd.read_parquet(frames_path).sort_values("stamp_ns")
    camera = CameraModel.load(extracted / "camera.yaml")
    T_cam_base = invert(load_transforms(extracted / "transforms.yaml")["camera"]["T_base_frame"])
    poses = PoseInterpolator.from_parquet(
        poses_dir / "poses.parquet", max_gap_ns=int(cfg.max_pose_gap_s * 1e9)
    )
    drive = _Drive(
        extracted,
        clouds_dir,
        camera,
        T_cam_base,
        poses,
        vehicle.contact_points(),
        polygon_mask(hood_polygon, camera.width, camera.height),
        np.array(vehicle.projected_wheels),
    )
    if cfg.refine_poses != "none" or cfg.occlusion in LIDAR_TESTS:
        lidars = load_transforms(extracted / "transforms.yaml")["lidars"]
        if not lidars or not (extracted / "scans").is_dir():
            key = "refine_poses" if cfg.refine_poses != "none" else "occlusion"
            raise InputError(
                f"params 'labels.{key}' is {getattr(cfg, key)}, but {extracted} holds no LiDAR "
                f"scans (expected {extracted / 'scans'}/<lidar>/)"
            )
        T_base_lidar = {lid: np.asarray(v["T_base_frame"], float) for lid, v in lidars.items()}
        if cfg.occlusion in LIDAR_TESTS:
            drive.lidar_images = LidarImages(extracted / "scans", T_base_lidar, time_fields or {})
        if cfg.refine_poses != "none":
            drive.scan_sets = ScanSets(
                extracted / "scans",
                T_base_lidar,
                time_fields or {},
                BodyBox(vehicle.body_box_min, vehicle.body_box_max),
                cfg.icp(),
            )
            if cfg.refine_poses == "chain":
                drive.chain = PoseChain(drive.scan_sets, drive.poses)
    return frames, drive


def _occluders(cfg: LabelsConfig, drive: _Drive, stamp: int):
    """The frame cloud's points that may occlude, their classes, and how many points the cloud
    has."""
    cloud_file = drive.clouds_dir / "frames" / f"{stamp}.npz"
    if not cloud_file.is_file():
        return None, None, 0
    c = load_frame_cloud(cloud_file)
    return cfg.occluding(c["xyz"], c["cls"]), cfg.occluding_cls(c["cls"]), int(len(c["xyz"]))


def _write_frame(cfg: LabelsConfig, drive: _Drive, image: str, stamp: int, lab, tmp: Path):
    """The frame's image (copied), mask and overlay; returns their relative paths."""
    image_file = f"images/{stamp}{Path(image).suffix}"
    shutil.copyfile(drive.extracted / image, tmp / image_file)
    mask_file = f"masks/{stamp}.png"
    cv2.imwrite(str(tmp / mask_file), lab.mask)
    overlay_file = ""
    if cfg.overlays:
        bgr = cv2.imread(str(drive.extracted / image), cv2.IMREAD_COLOR)
        if bgr is None:
            raise InputError(f"{drive.extracted / image}: not a readable image")
        ov = overlay(bgr[:, :, ::-1].copy(), lab)
        overlay_file = f"overlays/{stamp}.jpg"
        cv2.imwrite(str(tmp / overlay_file), ov[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 85])
    return image_file, mask_file, overlay_file


def _contact_rows(stamp: int, lab, covered: int, wheel_names: np.ndarray) -> dict[str, np.ndarray]:
    """One frame's rows of contacts.parquet, as columns (``wheel`` as an index into
    ``wheel_names``: a frame's rows cost their numbers only, not a DataFrame and a string each,
    so the stage's memory grows by ~40 bytes per contact point, not ~70 kB per frame)."""
    k, w, s = np.meshgrid(
        np.arange(covered), np.arange(len(wheel_names)), np.arange(2), indexing="ij"
    )
    return {
        "stamp_ns": np.full(k.size, stamp, np.int64),
        "k": k.ravel().astype(np.int16),
        "wheel": w.ravel().astype(np.int16),
        "side": s.ravel().astype(np.int8),
        "u": lab.uv[..., 0].ravel(),
        "v": lab.uv[..., 1].ravel(),
        "z_cam": lab.p_cam[..., 2].ravel(),
        "in_view": lab.in_view.ravel(),
        "occluded": lab.occluded.ravel(),
        "evidence": lab.evidence.ravel(),
    }


def _ahead(cfg: LabelsConfig, drive: _Drive, stamp: int) -> tuple[np.ndarray, bool, str]:
    """A frame's poses ahead (``trajectory_ahead``), whether its horizon was reached, and the
    flag it is skipped with ("" when it is labelled)."""
    T_fut, reached = trajectory_ahead(drive.poses, stamp, cfg.step_s, cfg.horizon_s, cfg.horizon_m)
    if len(T_fut) == 0:
        return T_fut, reached, "no_pose"
    if cfg.min_speed_mps > 0 and (
        speed_ahead(drive.poses, stamp, cfg.step_s, cfg.speed_window_s) < cfg.min_speed_mps
    ):
        return T_fut, reached, "slow"
    return T_fut, reached, ""


def _chain_spans(cfg: LabelsConfig, drive: _Drive, frames: pd.DataFrame) -> list[range]:
    """Per frame, the chain's links its refinement reads (``PoseChain.span``; empty for a frame
    that is skipped)."""
    spans = []
    for stamp in frames["stamp_ns"].to_numpy(np.int64):
        T_fut, _, skip = _ahead(cfg, drive, int(stamp))
        horizon = (len(T_fut) - 1) * cfg.step_s
        ok = not skip and len(T_fut) >= 2 and horizon > 0
        spans.append(drive.chain.span(int(stamp), horizon) if ok else range(0))
    return spans


def _label_one(cfg: LabelsConfig, drive: _Drive, fr, tmp: Path):
    """One frame: its row of frames.parquet, its contact points (None when not labelled) and its
    pose refinement's records (None without one)."""
    stamp = int(fr.stamp_ns)
    row = {**EMPTY_ROW, "stamp_ns": stamp}
    flags = []
    T_fut, reached, skip = _ahead(cfg, drive, stamp)
    covered = len(T_fut)
    if skip:
        return {**row, "flags": skip}, None, None
    if not reached:
        flags.append("horizon_short")
    refine = None
    if drive.scan_sets is not None:
        if drive.chain is not None:
            T_fut, records = refine_chain(drive.chain, stamp, T_fut, cfg.step_s)
        else:
            T_fut, records = refine_trajectory(drive.scan_sets, drive.poses, stamp, T_fut,
                                               cfg.step_s)  # fmt: skip
        refine = pd.DataFrame(records, columns=REFINE_COLUMNS[1:]).assign(stamp_ns=stamp)
    cloud, cloud_cls, row["cloud_points"] = _occluders(cfg, drive, stamp)
    if cloud is None or row["cloud_points"] == 0:
        flags.append("no_cloud")
        if cfg.without_cloud == "skip":
            return {**row, "flags": ",".join(flags)}, None, refine
    images = None
    if drive.lidar_images is not None:
        images = drive.lidar_images.window(stamp, *cfg.lidar_window(), drive.poses)
    lab = label_frame(
        drive.camera,
        drive.T_cam_base,
        T_fut[0],
        T_fut,
        drive.contacts,
        cloud,
        drive.hood,
        cfg,
        cloud_cls,
        images,
    )
    share = float((lab.mask > 0).mean())
    horizon = (covered - 1) * cfg.step_s
    if share < cfg.min_mask_share:
        flags.append("empty_mask")
    image_file, mask_file, overlay_file = _write_frame(cfg, drive, fr.file, stamp, lab, tmp)
    row = {
        **row,
        "image_file": image_file,
        "mask_file": mask_file,
        "overlay_file": overlay_file,
        "mask_share": share,
        "horizon_s": horizon,
        # frames without a cloud only get here when configured to project without one
        "usable": "empty_mask" not in flags and horizon >= cfg.min_horizon_s,
        "flags": ",".join(flags),
        "points_projected": int(lab.in_view.size),
        "points_in_view": int(lab.in_view.sum()),
        "points_occluded": int((lab.occluded & lab.in_view).sum()),
    }
    return row, _contact_rows(stamp, lab, covered, drive.wheel_names), refine


def _write_tables(cfg: LabelsConfig, rows, contact_rows, wheel_names, tmp: Path,
                  refine_rows=None) -> dict:  # fmt: skip
    """frames.parquet, contacts.parquet, refine.parquet (with ``refine_poses`` on) and meta.json;
    returns the meta."""
    table = pd.DataFrame(rows)
    table.to_parquet(tmp / "frames.parquet", index=False)
    _write_contacts(tmp / "contacts.parquet", contact_rows, np.asarray(wheel_names))
    counts = {
        f: int(table["flags"].str.contains(f).sum())
        for f in FLAGS
        if f != "slow" or cfg.min_speed_mps > 0
    }
    meta = {
        "frames": len(table),
        "usable": int(table["usable"].sum()),
        "flags": counts,
        "mean_mask_share": float(table.loc[table["usable"], "mask_share"].mean())
        if table["usable"].any()
        else 0.0,
        "params": _recorded_params(cfg),
        "wheels": list(wheel_names),
    }
    if cfg.refine_poses != "none":
        ref = (pd.concat(refine_rows, ignore_index=True)[REFINE_COLUMNS] if refine_rows
               else pd.DataFrame(columns=REFINE_COLUMNS))  # fmt: skip
        ref.to_parquet(tmp / "refine.parquet", index=False)
        meta["refine"] = {
            "anchors": len(ref),
            "accepted": int(ref["accepted"].sum()) if len(ref) else 0,
            "rejected": {str(k): int(v) for k, v in
                         ref.loc[~ref["accepted"].astype(bool), "reason"].value_counts().sort_index().items()},
        }  # fmt: skip
    (tmp / "meta.json").write_text(json.dumps(meta, indent=2))
    return meta


CONTACT_FRAMES_PER_GROUP = 200
"""contacts.parquet is written a row group per this many frames (~30k rows): converting and
encoding the whole drive's table at once took ~300 bytes per row of memory (pandas' string
objects, Arrow's buffers, the encoder's pages), 80 MiB for a 300 s drive."""


def _write_contacts(path: Path, contact_rows: list[dict], wheel_names: np.ndarray) -> None:
    """contacts.parquet from the frames' column blocks (``_contact_rows``), a row group at a time."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    if not contact_rows:
        pd.DataFrame(columns=CONTACT_COLUMNS).to_parquet(path, index=False)
        return
    writer = None
    try:
        for start in range(0, len(contact_rows), CONTACT_FRAMES_PER_GROUP):
            part = contact_rows[start : start + CONTACT_FRAMES_PER_GROUP]
            columns = {c: np.concatenate([r[c] for r in part]) for c in CONTACT_COLUMNS}
            columns["wheel"] = wheel_names[columns["wheel"]]
            table = pa.Table.from_pandas(pd.DataFrame(columns), preserve_index=False)
            if writer is None:
                writer = pq.ParquetWriter(path, table.schema)
            writer.write_table(table)
    finally:
        if writer is not None:
            writer.close()


def _recorded_params(cfg: LabelsConfig) -> dict:
    """The params meta.json records: every key, less those of ``_LATER_KEYS`` while off."""
    out = asdict(cfg)
    for key in RUN_KEYS:
        del out[key]
    for key, off in _LATER_KEYS.items():
        if out[key] == off or (key == "speed_window_s" and cfg.min_speed_mps == 0):
            del out[key]
    if cfg.occlusion not in LIDAR_TESTS:  # unused: meta.json as before the LiDAR tests existed
        for key in [k for k in out if k.startswith("lidar_")]:
            del out[key]
    if cfg.refine_poses == "none":  # off: the labels' meta.json as before the refinement existed
        for key in [k for k in out if k == "refine_poses" or k.startswith(("icp_", "chain_"))]:
            del out[key]
    return out


def label_drive(
    cfg: LabelsConfig,
    vehicle: VehicleGeometry,
    hood_polygon: list[list[float]],
    extracted: Path,
    poses_dir: Path,
    clouds_dir: Path,
    out: Path,
    time_fields: dict[str, str] | None = None,
) -> dict:
    """Label every extracted frame of a bag into ``out`` (atomically). Returns meta.json's content.
    ``time_fields``: each LiDAR's per-point time field (``lidar_time_fields``; auto where not
    given), read by the pose refinement's deskew."""
    jobs = pool.resolve_jobs(cfg.jobs, "labels.jobs")
    if not cfg.jobs:  # auto: a worker's start pays only over some hundred frames
        n = len(pd.read_parquet(extracted / "frames.parquet", columns=["stamp_ns"])) if (
            extracted / "frames.parquet").is_file() else 0  # fmt: skip
        jobs = max(1, min(jobs, n // AUTO_FRAMES_PER_JOB))
    # the registrations' Open3D, held to one thread per worker only where it is preloaded
    preload = [__name__, *(["open3d"] if cfg.refine_poses != "none" else [])]
    if jobs > 1:
        pool.warm_up(preload)  # the workers' imports overlap the reading below
    frames, drive = _open_drive(cfg, vehicle, hood_polygon, extracted, poses_dir, clouds_dir,
                                time_fields)  # fmt: skip
    rows, contact_rows, refine_rows = [], [], []
    with atomic_dir(out) as tmp:
        for sub in ("images", "masks", "overlays"):
            (tmp / sub).mkdir()
        # contiguous chunks of frames over cfg.jobs workers, results in frame order: the files
        # and tables are those of jobs=1
        state = {"labels": (cfg, drive, frames, tmp)}
        parts = pool.chunks(len(frames), jobs)
        with pool.Pool(jobs, state, preload) as px:
            if drive.chain is None:
                tasks = [(part, {}) for part in parts]
            else:
                # the chain's links first, each once, spread over the workers (a link spans
                # several frames' horizons, so chunks of frames would each compute their
                # neighbours' too); then each chunk of frames gets the links it reads
                spans = _chain_spans(cfg, drive, frames)
                need = sorted({j for sp in spans for j in sp})
                cuts = pool.chunks(len(need), jobs, per_job=8)
                links = {}
                for part in px.map(_link_task, [need[c.start : c.stop] for c in cuts],
                                   "chain links", "link"):  # fmt: skip
                    links.update(part)
                tasks = []
                for part in parts:
                    js = {j for sp in spans[part.start : part.stop] for j in sp}
                    tasks.append((part, {j: links[j] for j in sorted(js)}))
            done = px.map(_label_task, tasks, "labels", "frame", size=lambda t: len(t[0]))
        for row, contacts, refine in pool.flatten(done):
            rows.append(row)
            if contacts is not None:
                contact_rows.append(contacts)
            if refine is not None:
                refine_rows.append(refine)
        return _write_tables(cfg, rows, contact_rows, drive.wheel_names, tmp, refine_rows)


def _link_task(js: list[int]) -> dict[int, tuple]:
    """Some links of the drive's pose chain (``PoseChain.link``)."""
    return pool.STATE["labels"][1].chain.links(js)


def _label_task(task: tuple[range, dict]) -> list[tuple]:
    """Some frames of ``label_drive``, labelled and written: (row, contacts, refine) each. The
    task: the frames' indices and the chain links they read (empty without the chain)."""
    chunk, links = task
    cfg, drive, frames, tmp = pool.STATE["labels"]
    if links:
        drive.chain.preload(links)
    part = frames.iloc[chunk.start : chunk.stop]
    out = []
    for fr in part.itertuples(index=False):
        row, contacts, *rest = _label_one(cfg, drive, fr, tmp)
        if contacts is not None:  # one block of numbers, not ten small arrays per frame
            contacts = np.rec.fromarrays(list(contacts.values()), names=list(contacts))
        out.append((row, contacts, *rest))
    return out


def lidar_time_fields(params: DictConfig, bag_id: str) -> dict[str, str]:
    """Each LiDAR's ``sensors.lidars.<id>.time_field`` for the bag (its overrides merged)."""
    _, sensors, _ = bag_config(params, bag_id)
    return {lid: li.time_field or "auto" for lid, li in sensors.lidars.items()}


def load_config(
    params: DictConfig, bag_id: str
) -> tuple[LabelsConfig, VehicleGeometry, list[list[float]]]:
    """The ``labels`` section, the vehicle's geometry and the hood polygon
    (``sensors.camera.hood_polygon``); ``bag_id`` must be configured."""
    bag_entry(params, bag_id)
    cfg = load_section(LabelsConfig, "labels", params)
    vehicle = load_section(VehicleConfig, "vehicle", params).geometry()
    hood = OmegaConf.to_container(select(params, "sensors.camera.hood_polygon"))
    return cfg, vehicle, hood
