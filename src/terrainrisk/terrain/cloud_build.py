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
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from omegaconf import DictConfig

from terrainrisk.core import pool
from terrainrisk.core.atomic import atomic_dir
from terrainrisk.core.camera import CameraModel
from terrainrisk.core.config import load_section
from terrainrisk.core.errors import ConfigError, InputError
from terrainrisk.core.vehicle import BodyBox
from terrainrisk.io.bags import bag_config
from terrainrisk.io.poses import PoseInterpolator
from terrainrisk.io.scans import BitsWriter
from terrainrisk.io.tf import load_transforms
from terrainrisk.terrain.clouds import (
    OBSTACLE_METHODS,
    CloudParams,
    FrameCloud,
    LidarScans,
    ProcessedScan,
    ScanCache,
    build_frame_cloud,
    camera_view_crop,
    dust_filter,
    load_lidar_scans,
    processed_scan,
    reference_tree,
    save_frame_cloud,
    scan_neighbours,
    transform_scan,
    uses_neighbours,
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
    jobs: int | None = 0
    """worker processes (0 or null: one per usable core); the outputs do not depend on it, and
    dvc.yaml does not track it"""

    def validate(self) -> None:
        pool.check_jobs(self.jobs, "clouds.jobs")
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
        if self.obstacle_method not in OBSTACLE_METHODS:
            raise ConfigError(
                f"params 'clouds.obstacle_method' must be one of {', '.join(OBSTACLE_METHODS)}, "
                f"got '{self.obstacle_method}'"
            )
        if self.surface_sigma <= 0 or self.surface_band <= 0 or self.surface_iterations < 1:
            raise ConfigError(
                "params 'clouds.surface_sigma/surface_band/surface_iterations' must be > 0, > 0, >= 1"
            )
        if self.surface_exclude is not None and not self.surface_exclude >= 0:
            raise ConfigError(
                f"params 'clouds.surface_exclude' must be >= 0 (m) or null, got {self.surface_exclude}"
            )


RUN_KEYS = ("jobs",)
"""Keys of the section that change how a run is carried out, never its outputs: not recorded in
meta.json, not tracked by dvc.yaml."""


def params_record(cfg: CloudsConfig, body_box: BodyBox) -> dict:
    """The params as meta.json records them: the clouds section with the body box it used
    (``body_box_min/max`` beside ``remove_body``)."""
    out = {}
    for key, value in asdict(cfg).items():
        if key in RUN_KEYS:
            continue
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
    return tfs, lidar_ids, load_lidar_scans(extracted / "scans", lidar_ids, time_fields)


KEPT_FLAGS = ("pre_dust", "kept")
"""``kept/<lidar>_<flag>.npy``, bit-packed (``np.packbits``) over the LiDAR's raw points: kept
after the range and body filters (``pre_dust``), and after dust removal too (``kept``); a scan
that was not processed is all zeros. The bit count is the LiDAR's number of points."""


def _write_kept(job: ScanJob, processed: set, scans: dict[str, LidarScans], folder: Path) -> None:
    """``kept/``, streamed scan by scan from the flags pass 2 spilled (memory flat in the drive)."""
    folder.mkdir()
    for lid, sc in scans.items():
        out = {f: BitsWriter(folder / f"{lid}_{f}.npy") for f in KEPT_FLAGS}
        for i in range(len(sc)):
            n = int(sc.offsets[i + 1] - sc.offsets[i])
            for what, f in zip("pq", KEPT_FLAGS, strict=True):
                if (lid, i) in processed:
                    out[f].append(np.unpackbits(np.load(_spill(job, what, lid, i)), count=n))
                else:
                    out[f].append_zeros(n)
        for w in out.values():
            w.close()


def load_kept(folder: Path, lidar: str, n_points: int) -> dict[str, np.ndarray]:
    """The ``kept/`` flags of one LiDAR as boolean arrays over its raw points."""
    out = {}
    for f in KEPT_FLAGS:
        path = folder / f"{lidar}_{f}.npy"
        if not path.is_file():
            raise InputError(f"{path} not found; run the clouds stage first")
        out[f] = np.unpackbits(np.load(path), count=n_points).astype(bool)
    return out


# --------------------------------------------------------------------------------------------
# every scan once, over a process pool (clouds.jobs, score.jobs)
# --------------------------------------------------------------------------------------------
# A frame's cloud is the union of its window's processed scans, and a scan's dust test reads its
# neighbours' transformed points, so the scans are processed before the frames, in two parallel
# passes over contiguous chunks of scans: (1) deskew into odom with the range and body filters,
# (2) dust removal against the neighbours of pass 1. Each pass writes its points into a spill
# folder (one .npy per scan, read back memory-mapped), so every scan is transformed once and
# filtered once whatever the number of workers, and the frames (3) are then independent: each
# worker merges its frames' windows from the spill. scans.parquet lists the scans in the order
# the sequential ScanCache visits them (``visit_order``), so jobs=N writes what jobs=1 writes.
@dataclass
class ScanJob:
    """What the scan passes share (handed to every worker once)."""

    extracted: Path
    lidar_ids: list[str]
    time_fields: dict[str, str] | None
    T_base_lidar: dict[str, np.ndarray]
    poses: PoseInterpolator
    cfg: CloudParams
    body_box: BodyBox
    spill: Path


def _job_scans() -> dict[str, LidarScans]:
    """The LiDAR scans, loaded once per worker (jobs=1: the caller's)."""
    if "loaded_scans" not in pool.STATE:
        job = pool.STATE["scans"]
        pool.STATE["loaded_scans"] = open_scans(job.extracted, job.time_fields)[2]
    return pool.STATE["loaded_scans"]


def _spill(job: ScanJob, what: str, lidar: str, i: int) -> Path:
    return job.spill / f"{what}{job.lidar_ids.index(lidar)}_{i}.npy"


COUNT_KEYS = ("raw", "finite", "range", "body")
"""pass 1's point counts of a scan (scans.parquet's columns before ``dust``)"""


def _transform_task(keys: list[tuple[str, int]]) -> np.ndarray:
    """Pass 1 over some scans: one row ``[pose found, *COUNT_KEYS]`` each (a compact array: the
    stage keeps one per scan of the drive); points, keep flags and sensor origin to the spill."""
    job: ScanJob = pool.STATE["scans"]
    scans, out = _job_scans(), np.zeros((len(keys), 1 + len(COUNT_KEYS)), np.int64)
    for row, (lid, i) in enumerate(keys):
        pre, counts = transform_scan(scans[lid], i, job.T_base_lidar[lid], job.poses, job.cfg,
                                     job.body_box)  # fmt: skip
        out[row, 1:] = [counts[k] for k in COUNT_KEYS]
        if pre is None:
            continue
        out[row, 0] = 1
        np.save(_spill(job, "t", lid, i), pre[0])
        np.save(_spill(job, "k", lid, i), pre[1])
        np.save(_spill(job, "o", lid, i), pre[3])
    return out


def _filter_task(keys: list[tuple[str, int]]) -> np.ndarray:
    """Pass 2: dust removal of some scans (each has a pose) against their neighbours that have
    one (pass 1 spilled their points); returns their points left after it, spills the processed
    points and their keep flags."""
    job: ScanJob = pool.STATE["scans"]
    scans, out = _job_scans(), np.zeros(len(keys), np.int64)
    dust_cfg = job.cfg.dust
    # per neighbour scan of this chunk: its spilled (points, keep flags), read once, and the dust
    # test's reference tree over them, built once
    refs_of: dict = {}
    for row, (lid, i) in enumerate(keys):
        xyz = np.load(_spill(job, "t", lid, i), mmap_mode="r")
        pre_dust = np.load(_spill(job, "k", lid, i))
        origin = np.load(_spill(job, "o", lid, i))
        nbs = (
            scan_neighbours(scans, lid, i, dust_cfg.temporal_scans)
            if uses_neighbours(dust_cfg)
            else []
        )
        nbs = [k for k in nbs if k in refs_of or _spill(job, "t", *k).is_file()]  # with a pose
        for k in nbs:
            if k not in refs_of:
                ref = (np.load(_spill(job, "t", *k), mmap_mode="r"), np.load(_spill(job, "k", *k)))
                refs_of[k] = (ref, reference_tree(*ref, np.load(_spill(job, "o", *k)), dust_cfg))
        keep, counts = dust_filter(xyz, pre_dust, {}, origin, [refs_of[k][0] for k in nbs],
                                   dust_cfg, [refs_of[k][1] for k in nbs])  # fmt: skip
        for k in [k for k in refs_of if k not in nbs]:  # the chunk walks the scans in order:
            if k[0] == lid and k[1] < i - 2 * dust_cfg.temporal_scans:  # older ones are done
                del refs_of[k]
        ps = processed_scan(scans[lid], i, xyz, keep, counts)
        np.save(_spill(job, "x", lid, i), ps.xyz)
        np.save(_spill(job, "s", lid, i), ps.src)
        np.save(_spill(job, "p", lid, i), np.packbits(pre_dust))  # for kept/, read back in order
        np.save(_spill(job, "q", lid, i), np.packbits(keep))
        out[row] = counts["dust"]
    return out


class SpilledScans:
    """The processed scans of the spill, read as ``ScanCache.get`` gives them (for
    ``build_frame_cloud``): None for a scan without a pose."""

    def __init__(self, job: ScanJob, stamps: dict[str, np.ndarray]):
        self.job, self.p = job, job.cfg
        self.scans = {lid: _Stamps(st) for lid, st in stamps.items()}
        # a worker's frames are consecutive and their windows overlap: each scan is read from the
        # spill once while it stays in the window (~6x fewer reads on the default), not per frame
        self._read: dict[tuple[str, int], ProcessedScan | None] = {}

    def get(self, lidar: str, i: int) -> ProcessedScan | None:
        key = (lidar, i)
        if key not in self._read:
            x = _spill(self.job, "x", lidar, i)
            self._read[key] = (
                ProcessedScan(np.load(x), np.load(_spill(self.job, "s", lidar, i)), {}, None)
                if x.is_file()
                else None
            )
        return self._read[key]

    def evict_before(self, t_ns: int) -> None:
        """Forget the scans stamped before ``t_ns`` (``camera_frame_cloud`` calls it with its
        window's start: frames come in time order, so no later frame reads them)."""
        self._read = {
            k: v for k, v in self._read.items() if self.scans[k[0]].stamp_ns[k[1]] >= t_ns
        }


@dataclass
class _Stamps:
    stamp_ns: np.ndarray


def window_scans(stamp: int, p: CloudParams, stamps: dict[str, np.ndarray], lidar_ids):
    """The scans (lidar, index) in the window of a camera frame, as ``build_frame_cloud`` reads them."""
    lo = stamp - int(p.window_before_s * 1e9)
    hi = stamp + int(p.window_after_s * 1e9)
    for lidar in lidar_ids:
        st = stamps[lidar]
        for i in range(np.searchsorted(st, lo, "left"), np.searchsorted(st, hi, "right")):
            yield lidar, int(i)


def visit_order(frame_stamps, p: CloudParams, scans: dict[str, LidarScans], lidar_ids, ok: dict):
    """The events of a sequential ``ScanCache`` run over ``frame_stamps`` (camera_frame_cloud's
    evictions included): ("no_pose", key) each time a scan without a pose is transformed, and
    ("scan", key) each time a scan is processed, in the order it appends them to its stats."""
    stamps = {lid: scans[lid].stamp_ns for lid in lidar_ids}
    pre, cache, events = set(), set(), []
    margin = int(0.2e9)  # ScanCache.evict_before's

    def transformed(key) -> bool:
        if key not in pre:
            pre.add(key)
            if not ok[key]:
                events.append(("no_pose", key))
        return ok[key]

    for stamp in frame_stamps:
        t = int(stamp) - int(p.window_before_s * 1e9) - margin
        pre = {k for k in pre if stamps[k[0]][k[1]] >= t}
        cache = {k for k in cache if stamps[k[0]][k[1]] >= t}
        for key in window_scans(int(stamp), p, stamps, lidar_ids):
            if key in cache:
                continue
            cache.add(key)
            if not transformed(key):
                continue
            if uses_neighbours(p.dust):
                for nb in scan_neighbours(scans, *key, p.dust.temporal_scans):
                    transformed(nb)
            events.append(("scan", key))
    return events


@dataclass
class ScanRun:
    stats: pd.DataFrame
    """scans.parquet: a row per scan event of ``visit_order``"""
    processed_keys: set
    """the scans pass 2 processed (their points and keep flags are in the spill)"""
    processed: int
    without_pose: int


class _KeyFlags:
    """``flags[(lidar, i)]`` over an array in the order of ``keys`` (a dict of bools per scan of
    the drive costs ~100 bytes each)."""

    def __init__(self, keys: list[tuple[str, int]], flags: np.ndarray) -> None:
        self.row = {k: r for r, k in enumerate(keys)}
        self.flags = flags

    def __getitem__(self, key: tuple[str, int]) -> bool:
        return bool(self.flags[self.row[key]])


def process_scans(px: pool.Pool, job: ScanJob, scans: dict[str, LidarScans], frame_stamps,
                  desc: str = "clouds: scans") -> ScanRun:  # fmt: skip
    """Passes 1 and 2 over every scan the frames at ``frame_stamps`` need, into ``job.spill``.
    What is kept per scan of the drive is a few numbers (memory ~flat in the drive's length)."""
    p, ids = job.cfg, job.lidar_ids
    stamps = {lid: scans[lid].stamp_ns for lid in ids}
    needed = {k for st in frame_stamps for k in window_scans(int(st), p, stamps, ids)}
    wanted = set(needed)
    if uses_neighbours(p.dust):
        for key in needed:
            wanted.update(scan_neighbours(scans, *key, p.dust.temporal_scans))
    keys = sorted(wanted, key=lambda k: (ids.index(k[0]), k[1]))
    del needed, wanted
    tasks = [keys[r.start : r.stop] for r in pool.chunks(len(keys), px.jobs, 8)]
    pass1 = np.concatenate([np.zeros((0, 1 + len(COUNT_KEYS)), np.int64),
                            *px.map(_transform_task, tasks, desc, "scan")])  # fmt: skip
    ok = _KeyFlags(keys, pass1[:, 0].astype(bool))
    events = visit_order(frame_stamps, p, scans, ids, ok)
    todo = list(dict.fromkeys(k for kind, k in events if kind == "scan"))
    tasks = [todo[r.start : r.stop] for r in pool.chunks(len(todo), px.jobs, 8)]
    dust = np.concatenate([np.zeros(0, np.int64), *px.map(_filter_task, tasks, None)])
    for key in keys:  # the transformed points are no longer needed
        for what in "tko":
            _spill(job, what, *key).unlink(missing_ok=True)
    ev_keys = [k for _, k in events]
    is_scan = np.array([kind == "scan" for kind, _ in events], bool)
    todo_row = {k: r for r, k in enumerate(todo)}
    counts = pass1[[ok.row[k] for k in ev_keys], 1:].reshape(len(events), len(COUNT_KEYS))
    dust_col = np.zeros(len(events), np.int64)
    dust_col[is_scan] = dust[[todo_row[k] for k, s in zip(ev_keys, is_scan, strict=True) if s]]
    stats = pd.DataFrame({
        "lidar": np.array([k[0] for k in ev_keys], object),
        "scan": np.array([k[1] for k in ev_keys], np.int64),
        "stamp_ns": np.array([stamps[lid][i] for lid, i in ev_keys], np.int64),
        "pose_ok": is_scan,
        **{c: counts[:, j] for j, c in enumerate(COUNT_KEYS)},
        "dust": dust_col,
    })  # fmt: skip
    n_scans = int(is_scan.sum())
    return ScanRun(stats, set(todo), n_scans, len(events) - n_scans)


@dataclass
class FramesJob:
    """What the clouds stage's frame pass shares."""

    stamps: np.ndarray
    T_odom_cam: list[np.ndarray | None]
    camera: CameraModel
    cfg: CloudsConfig
    frames_dir: Path
    scan_stamps: dict[str, np.ndarray]


def _frames_task(chunk: range) -> list[dict]:
    """Pass 3 of the clouds stage: some frames' clouds, written; their summary rows."""
    job: FramesJob = pool.STATE["frames"]
    sjob: ScanJob = pool.STATE["scans"]
    spilled = SpilledScans(sjob, job.scan_stamps)
    rows = []
    for k in chunk:
        stamp, T_odom_cam = int(job.stamps[k]), job.T_odom_cam[k]
        fc = camera_frame_cloud(spilled, stamp, sjob.lidar_ids, job.camera, T_odom_cam, job.cfg)
        if T_odom_cam is None:
            fc.summary["flags"] = ",".join(f for f in (fc.summary["flags"], "no_camera_pose") if f)
        save_frame_cloud(job.frames_dir / f"{stamp}.npz", fc)
        rows.append({**fc.summary, "file": f"frames/{stamp}.npz"})
    return rows


def build_clouds(
    cfg: CloudsConfig,
    body_box: BodyBox,
    extracted: Path,
    poses_dir: Path,
    out: Path,
    time_fields: dict[str, str] | None = None,
) -> dict:
    """The frame clouds of one extracted bag into ``out`` (atomically). Returns meta.json's
    content. ``time_fields``: per LiDAR id, how its points are timed (``load_config``).
    ``cfg.jobs`` worker processes share the work; the outputs do not depend on their number."""
    for path in (extracted, poses_dir):
        if not path.is_dir():
            raise InputError(f"input folder {path} not found")
    frames_path = extracted / "frames.parquet"
    if not frames_path.is_file():
        raise InputError(f"{frames_path} not found; run the extract stage first")
    jobs = pool.resolve_jobs(cfg.jobs, "clouds.jobs")
    if jobs > 1:
        pool.warm_up([__name__])  # the workers' imports overlap the reading below
    frames = pd.read_parquet(frames_path)
    camera = CameraModel.load(extracted / "camera.yaml")
    poses = PoseInterpolator.from_parquet(
        poses_dir / "poses.parquet", max_gap_ns=int(cfg.max_pose_gap_s * 1e9)
    )
    tfs, lidar_ids, scans = open_scans(extracted, time_fields)
    T_base_lidar = {lid: tfs["lidars"][lid]["T_base_frame"] for lid in lidar_ids}
    T_base_cam = tfs["camera"]["T_base_frame"]

    stamps = np.sort(frames["stamp_ns"].to_numpy(np.int64))
    T_cam_all, cam_ok = poses.interpolate(stamps, return_valid=True)
    T_odom_cam = [T @ T_base_cam if ok else None for T, ok in zip(T_cam_all, cam_ok, strict=True)]
    with atomic_dir(out) as tmp:
        (tmp / "frames").mkdir()
        spill = tmp / ".scans"  # removed before the swap
        spill.mkdir()
        sjob = ScanJob(extracted, lidar_ids, time_fields, T_base_lidar, poses, cfg, body_box, spill)
        fjob = FramesJob(stamps, T_odom_cam, camera, cfg, tmp / "frames",
                         {lid: scans[lid].stamp_ns for lid in lidar_ids})  # fmt: skip
        state = {"scans": sjob, "frames": fjob}
        with pool.Pool(jobs, state, [__name__]) as px:
            pool.STATE["loaded_scans"] = scans  # this process's tasks read the scans it has
            run = process_scans(px, sjob, scans, stamps)
            tasks = pool.chunks(len(stamps), jobs)
            rows = pool.flatten(px.map(_frames_task, tasks, "clouds"))
        _write_kept(sjob, run.processed_keys, scans, tmp / "kept")
        shutil.rmtree(spill)
        summary = pd.DataFrame(rows)
        summary.to_parquet(tmp / "summary.parquet", index=False)
        run.stats.to_parquet(tmp / "scans.parquet", index=False)
        meta = {
            "lidars": lidar_ids,
            "frames": len(stamps),
            "frames_empty": int((summary["kept"] == 0).sum()) if len(summary) else 0,
            "scans_total": sum(len(s) for s in scans.values()),
            "scans_processed": run.processed,
            "scans_without_pose": run.without_pose,
            "params": params_record(cfg, body_box),
        }
        (tmp / "meta.json").write_text(json.dumps(meta, indent=2))
    if run.without_pose:
        log.warning(
            "%d scans had no pose at their time (outside coverage or in a gap) and were skipped",
            run.without_pose,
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
