"""Extract one recorded bag (the ``extract`` stage) -> camera frames, calibration, extrinsics and LiDAR scans.

``load_config`` reads ``dataset.bags.<id>``, ``sensors`` (with the bag's ``overrides``) and ``extract``; ``extract_bag``
writes, atomically, into ``out``:

- ``frames.parquet``: the selected camera frames, columns ``stamp_ns`` (int64 header stamp),
  ``file`` (``images/<stamp_ns>.jpg`` for JPEG sources, byte-for-byte, ``.png`` otherwise),
  ``bytes``, ``width``, ``height``, ``encoding`` (the source's format/encoding), ``bag_time_ns``
  (recording time), ``index`` (the frame's position among all frames of the topic).
- ``images/``: the image files.
- ``camera.yaml``: ``CameraModel.save`` format, from CameraInfo or ``sensors.camera.calibration``.
- ``transforms.yaml``: extrinsics in base_link (see ``terrainrisk.io.tf``).
- ``scans/<lidar_id>/``: every scan of each LiDAR (see ``terrainrisk.io.scans``). With
  ``extract.scans: reference`` (the default) and a ROS1 bag of uncompressed chunks, an index of
  where each scan's points lie in the bag (the points stay there: the folder needs the bag);
  otherwise, or with ``extract.scans: copy``, one raw ``.npy`` per array: x, y, z, the per-point
  time field(s) and ``extract.scan_fields``. A LiDAR whose scans cannot be referenced is copied,
  with an INFO line saying why.
- ``manifest.json``: the bag's identity, per-topic counts/types/time ranges, what was written.
"""

from __future__ import annotations

import json
import logging
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from terrainrisk.core.atomic import atomic_dir
from terrainrisk.core.camera import CameraModel
from terrainrisk.core.config import select, to_schema
from terrainrisk.core.errors import ConfigError, InputError
from terrainrisk.core.sensors import SensorsConfig
from terrainrisk.io import point_time, pointcloud2
from terrainrisk.io.bag_index import NotReferencable, file_fingerprint, pointcloud2_refs
from terrainrisk.io.bags import (
    BagEntry,
    bag_config,
    header_stamp_ns,
    odometry_positions,
    open_bag,
)
from terrainrisk.io.images import IMAGE_TYPES, FrameSelector, encode_image
from terrainrisk.io.scans import ScanWriter, plan_reference, valid_counts, write_reference
from terrainrisk.io.tf import save_transforms, tree_from_bag

log = logging.getLogger(__name__)

SCAN_MODES = ("reference", "copy")
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"


@dataclass
class SelectConfig:
    mode: str = "time"
    """Which camera frames to keep: every (every n-th), time (min_interval_s apart) or distance."""
    every: int = 1
    """mode every: keep every n-th frame."""
    min_interval_s: float = 0.2
    """mode time: least time between kept frames (0.2 s keeps 5 of the simulator's 10 Hz)."""
    min_distance_m: float = 1.0
    """mode distance: least distance travelled between kept frames (from sensors.odometry.topic)."""
    tolerance: float = 0.1
    """Fraction of the interval/distance forgiven, so that stamp jitter does not skip frames."""
    odometry_span: bool = True
    """Keep only frames inside the time span of sensors.odometry.topic (when the bag has it):
    LIO-SAM starts after the camera, and frames without poses cannot be labelled."""

    def validate(self) -> None:
        if self.mode not in FrameSelector.MODES:
            raise ConfigError(
                f"params 'extract.select.mode' is '{self.mode}'; expected one of {', '.join(FrameSelector.MODES)}"
            )
        if (
            self.every < 1
            or self.min_interval_s < 0
            or self.min_distance_m < 0
            or not 0 <= self.tolerance < 1
        ):
            raise ConfigError(
                "params 'extract.select': every >= 1, min_interval_s >= 0, min_distance_m >= 0, 0 <= tolerance < 1"
            )


@dataclass
class ExtractConfig:
    select: SelectConfig = field(default_factory=SelectConfig)
    """Camera frame selection."""
    default_typestore: str = "ros2_humble"
    """rosbags typestore for ROS2 bags that carry no message definitions."""
    tf_dynamic: bool = False
    """Also take sensor mounts from /tf (first sample of each edge) when /tf_static lacks them."""
    workers: int = 2
    """Threads that encode and write images."""
    png_compression: int = 1
    """zlib level (0-9) of PNGs written from raw images (lossless at any level)."""
    scan_fields: list[str] = field(default_factory=list)
    """PointCloud2 fields written beside x, y, z and the per-point time (e.g. [intensity, ring]);
    the pipeline reads none of them, so by default they are not copied."""
    scans: str = "reference"
    """reference: index where each scan's points lie in the bag and read them from there (ROS1
    bags of uncompressed chunks; others are copied, with an INFO line saying why): the extracted
    folder then needs the bag where it was. copy: copy the points into the extracted folder."""

    def validate(self) -> None:
        self.select.validate()
        if self.scans not in SCAN_MODES:
            raise ConfigError(
                f"params 'extract.scans' is '{self.scans}'; expected one of {', '.join(SCAN_MODES)}"
            )
        if self.workers < 1 or not 0 <= self.png_compression <= 9:
            raise ConfigError("params 'extract': workers must be >= 1 and png_compression 0..9")
        bad = [f for f in self.scan_fields if not isinstance(f, str) or f in ("x", "y", "z")]
        if bad:
            raise ConfigError(
                f"params 'extract.scan_fields' must list PointCloud2 field names other than x, y, z "
                f"(always written); got {bad}"
            )


def _calibration(sensors: SensorsConfig) -> CameraModel | None:
    cal = sensors.camera.calibration
    if cal is None:
        return None
    if isinstance(cal, str):
        return CameraModel.load(cal)
    if isinstance(cal, dict):
        d = dict(cal)
        d.setdefault("frame_id", sensors.camera.frame)
        return CameraModel.from_dict(d, "sensors.camera.calibration")
    raise ConfigError(
        f"params 'sensors.camera.calibration' must be a path or a mapping; got {type(cal).__name__}"
    )


def _transforms(tree, sensors: SensorsConfig) -> dict[str, Any]:
    base = sensors.base_frame
    out: dict[str, Any] = {"base_frame": base}
    out["camera"] = {
        "frame": sensors.camera.frame,
        "T_base_frame": tree.lookup_static(base, sensors.camera.frame),
    }
    out["lidars"] = {
        lid: {"frame": ls.frame, "T_base_frame": tree.lookup_static(base, ls.frame)}
        for lid, ls in sensors.lidars.items()
    }
    pf = sensors.odometry.pose_frame or base
    out["pose_frame"] = {
        "frame": pf,
        "T_base_frame": tree.lookup_static(base, pf) if pf != base else np.eye(4),
    }
    out["static_frames"] = {f: tree.lookup_static(base, f) for f in tree.reachable_static(base)}
    return out


@dataclass
class _Topics:
    """The bag's connections the extraction reads, checked against the configured topics."""

    images: list
    infos: list
    lidars: dict[str, list]

    def all(self) -> list:
        return [*self.images, *self.infos, *(c for cs in self.lidars.values() for c in cs)]


def _topics(bag, sensors: SensorsConfig) -> tuple[_Topics, CameraModel | None]:
    """The connections, and the configured calibration (None: CameraInfo gives it)."""
    cam = sensors.camera
    images = bag.require_topic(cam.image_topic, IMAGE_TYPES, "camera image topic")
    calib = _calibration(sensors)
    infos = []
    if calib is None:
        if not cam.info_topic:
            raise ConfigError(
                "sensors.camera: neither info_topic nor calibration is set; one is needed for camera.yaml"
            )
        infos = bag.require_topic(cam.info_topic, [CAMERA_INFO], "camera info topic")
    lidars = {
        lid: bag.require_topic(ls.topic, [POINTCLOUD2], f"LiDAR '{lid}' topic")
        for lid, ls in sensors.lidars.items()
    }
    return _Topics(images, infos, lidars), calib


def _selector(sel: SelectConfig, odo: str | None, bag) -> tuple[FrameSelector, tuple | None]:
    """The camera frame selector and the odometry's time span (None: frames are not limited)."""
    track = (None, None)
    if sel.mode == "distance" and not odo:
        raise ConfigError("extract.select.mode is distance but sensors.odometry.topic is not set")
    if sel.mode == "distance" or (sel.odometry_span and odo and bag.has_topic(odo)):
        track = odometry_positions(bag, odo)
        if not len(track[0]):
            raise InputError(f"bag {bag.name}: odometry topic '{odo}' has no messages")
    span = None
    if sel.odometry_span and track[0] is not None:
        span = (int(track[0][0]), int(track[0][-1]))
    selector = FrameSelector(
        sel.mode, sel.every, sel.min_interval_s, sel.min_distance_m, *track, tolerance=sel.tolerance
    )
    return selector, span


def _check_camera(camera: CameraModel, frames: pd.DataFrame, frame: str) -> None:
    """Warn where CameraInfo disagrees with the config or the images; the config's frame wins."""
    if camera.frame_id and camera.frame_id.lstrip("/") != frame:
        log.warning(
            "CameraInfo frame_id '%s' differs from sensors.camera.frame '%s'; using the latter",
            camera.frame_id,
            frame,
        )
    camera.frame_id = frame
    sizes = frames[["width", "height"]].drop_duplicates()
    if len(sizes) > 1 or (int(sizes.iloc[0, 0]), int(sizes.iloc[0, 1])) != (
        camera.width,
        camera.height,
    ):
        log.warning(
            "image sizes %s differ from the calibration's %dx%d",
            sizes.values.tolist(),
            camera.width,
            camera.height,
        )


def _manifest(bag_id, ident, bag, sel, cam, passed, span, frames, calib, camera, tree) -> dict:
    """manifest.json: no wall-clock figures, so the same bag and params give the same bytes."""
    return {
        "bag_id": bag_id,
        "bag": ident,
        "topics": {
            t: {"type": typ, "count": n, **passed.topic_stats.get(t, {})}
            for t, (typ, n) in bag.topics().items()
        },
        "frames": {
            "topic": cam.image_topic,
            "available": passed.n_frames,
            "outside_odometry_span": passed.n_outside,
            "odometry_span_ns": list(span) if span else None,
            "selected": len(frames),
            "selection": OmegaConf.to_container(OmegaConf.structured(sel)),
            "stamp_range_ns": [int(frames.stamp_ns.iloc[0]), int(frames.stamp_ns.iloc[-1])],
            "bytes": int(frames["bytes"].sum()),
        },
        "camera": {
            "source": "calibration" if calib is not None else cam.info_topic,
            "width": camera.width,
            "height": camera.height,
        },
        "scans": passed.scans,
        "tf_frames": tree.frames,
        "written": ["frames.parquet", "images/", "camera.yaml", "transforms.yaml", "manifest.json"]
        + [f"scans/{lid}/" for lid in passed.scans],
    }


def _scan_fields(lid: str, sensors: SensorsConfig, extra: list[str]):
    """What a LiDAR's scan writer keeps of the fields of its first scan: x, y, z, the per-point
    time field(s) of ``sensors.lidars.<id>.time_field`` and ``extract.scan_fields``."""
    li = sensors.lidars[lid]
    source = f"sensors.lidars.{lid} ({li.topic})"

    def select(names: list[str]) -> list[str]:
        layout = point_time.resolve(li.time_field or "auto", names, source)
        missing = [f for f in extra if f not in names]
        if missing:
            raise InputError(
                f"params 'extract.scan_fields' asks for {', '.join(missing)}, which LiDAR '{lid}' "
                f"({li.topic}) does not have; its fields are {', '.join(names)}"
            )
        wanted = {"x", "y", "z", *(layout.fields if layout else ()), *extra}
        return [n for n in names if n in wanted]

    return select


def extract_bag(
    cfg: ExtractConfig, entry: BagEntry, sensors: SensorsConfig, out: Path, bag_id: str = "bag"
) -> dict:
    """Extract one bag into ``out`` (written atomically). Returns the manifest."""
    source = f"dataset.bags.{bag_id}.path"
    cam = sensors.camera
    with open_bag(entry.path, cfg.default_typestore, source) as bag:
        ident = bag.identity()
        log.info("opened %s: %s, %d messages", bag.name, ident["storage"], ident["message_count"])
        if ident["message_count"] == 0:
            raise InputError(
                f"bag {bag.name} holds no messages; expected camera, LiDAR and TF topics"
            )
        topics, calib = _topics(bag, sensors)
        fields = {lid: _scan_fields(lid, sensors, cfg.scan_fields) for lid in topics.lidars}
        plans, reasons = _reference_plans(cfg, bag, topics, fields)
        copied = _Topics(topics.images, topics.infos,
                         {lid: cs for lid, cs in topics.lidars.items() if lid not in plans})  # fmt: skip
        # the index counts the valid points of each scan (reading x, y, z) beside everything else
        with ThreadPoolExecutor(1) as ref_pool:
            counting = _start_references(ref_pool, plans, entry, bag, source)
            tree = tree_from_bag(
                bag, sensors.tf_static_topic, sensors.tf_topic if cfg.tf_dynamic else None
            )
            if cfg.tf_dynamic:
                tree.dynamic_as_static()
            transforms = _transforms(tree, sensors)
            selector, span = _selector(cfg.select, sensors.odometry.topic, bag)
            with atomic_dir(out) as tmp:
                (tmp / "images").mkdir()
                (tmp / "scans").mkdir()
                passed = _MainPass(
                    cfg, bag, tmp, selector, span, copied, cam.image_topic, fields
                ).run()
                referenced = _write_references(tmp, plans, counting, bag)
                manifest = _finish(tmp, bag_id, ident, bag, cfg, cam, calib, passed, span, tree,
                                   transforms, topics, plans, referenced, reasons)  # fmt: skip
    return manifest


def _finish(tmp, bag_id, ident, bag, cfg, cam, calib, passed, span, tree, transforms, topics,
            plans, referenced, reasons) -> dict:  # fmt: skip
    """Write frames.parquet, camera.yaml, transforms.yaml and manifest.json into ``tmp``."""
    passed.scans = _scans_summary(topics, passed.scans, referenced, reasons, cfg.scans)
    for lid, plan in plans.items():
        passed.topic_stats[topics.lidars[lid][0].topic] = {
            "first_ns": plan.refs[0].time_ns, "last_ns": plan.refs[-1].time_ns,
        }  # fmt: skip
    camera = calib if calib is not None else passed.camera
    if camera is None:
        raise InputError(f"bag {bag.name}: camera info topic '{cam.info_topic}' has no messages")
    if not passed.rows:
        raise InputError(
            f"bag {bag.name}: no camera frames selected from '{cam.image_topic}' ({passed.n_frames} frames, "
            f"{passed.n_outside} outside the odometry span {span})"
        )
    frames = pd.DataFrame(passed.rows).sort_values("stamp_ns", kind="stable").reset_index(drop=True)
    _check_camera(camera, frames, cam.frame)
    frames.to_parquet(tmp / "frames.parquet", index=False)
    camera.save(tmp / "camera.yaml")
    save_transforms(tmp / "transforms.yaml", transforms)
    manifest = _manifest(
        bag_id, ident, bag, cfg.select, cam, passed, span, frames, calib, camera, tree
    )
    (tmp / "manifest.json").write_text(json.dumps(manifest, indent=2))
    return manifest


def _reference_plans(cfg: ExtractConfig, bag, topics: _Topics, fields: dict):
    """Per LiDAR, the plan of its scans' index in the bag (``extract.scans: reference``), or why
    its scans are copied."""
    plans, reasons = {}, {}
    if cfg.scans != "reference":
        return plans, reasons
    for lid, conns in topics.lidars.items():
        source = f"LiDAR '{lid}' topic {conns[0].topic}"
        try:
            refs = pointcloud2_refs(bag, conns, source)
            if refs:  # none: the copy says the topic has no messages
                plans[lid] = plan_reference(refs, source, fields[lid])
        except NotReferencable as e:
            reasons[lid] = str(e)
            log.info("LiDAR '%s': scans copied into the extracted folder (extract.scans: "
                     "reference is not possible: %s)", lid, e)  # fmt: skip
    return plans, reasons


def _start_references(pool, plans: dict, entry: BagEntry, bag, source: str) -> dict:
    """Start counting the valid points of each planned LiDAR's scans; ``{lid: future}`` and,
    under ``None``, the future of the bag's identity for ``reference.json``."""
    if not plans:
        return {}
    given = [entry.path] if isinstance(entry.path, str) else list(entry.path)

    def identity() -> dict:
        files = [
            {"path": str(g), **file_fingerprint(p)} for g, p in zip(given, bag.paths, strict=True)
        ]
        return {"source": source, "files": files}

    out = {lid: pool.submit(valid_counts, plan, bag.paths) for lid, plan in plans.items()}
    out[None] = pool.submit(identity)
    return out


def _write_references(tmp: Path, plans: dict, counting: dict, bag) -> dict:
    """Write each planned LiDAR's index (``scans/<lid>/``); their summaries."""
    if not plans:
        return {}
    ident = counting[None].result()
    return {
        lid: write_reference(tmp / "scans" / lid, plan, ident, counting[lid].result())
        for lid, plan in plans.items()
    }


def _scans_summary(topics: _Topics, copied: dict, referenced: dict, reasons: dict, mode: str):
    """manifest.json's ``scans``, per LiDAR in the configured order: how its scans are kept."""
    out = {}
    for lid in topics.lidars:
        if lid in referenced:
            out[lid] = {"folder": f"scans/{lid}/", "mode": "reference", **referenced[lid]}
        else:
            why = {"reason": reasons[lid]} if lid in reasons else {}
            out[lid] = {"folder": f"scans/{lid}/", "mode": "copy", **why, **copied[lid]}
    return out


@dataclass
class _Passed:
    """What the pass over the messages found and wrote."""

    rows: list[dict]
    """one per written image (frames.parquet's rows, in completion order)"""
    camera: CameraModel | None
    """from the first CameraInfo"""
    scans: dict[str, dict]
    """per LiDAR: its scans file and what ScanWriter.close reports"""
    topic_stats: dict[str, dict]
    """per topic: first and last record time"""
    n_frames: int
    """camera frames in the bag"""
    n_outside: int
    """of those, outside the odometry's time span"""


class _MainPass:
    """One pass over image, info and LiDAR messages.

    Images are encoded and written, and clouds decoded, by a thread pool (numpy, OpenCV and file
    writes release the GIL); decoded scans are streamed to disk in message order per LiDAR.
    """

    def __init__(self, cfg, bag, tmp: Path, selector, span, topics: _Topics, image_topic: str,
                 scan_fields: dict):  # fmt: skip
        self.cfg, self.bag, self.tmp, self.selector, self.span = cfg, bag, tmp, selector, span
        self.topics, self.image_topic = topics, image_topic
        self.img_ids = {id(c) for c in topics.images}
        self.info_ids = {id(c) for c in topics.infos}
        self.lidar_of = {id(c): lid for lid, cs in topics.lidars.items() for c in cs}
        self.writers = {
            lid: ScanWriter(
                tmp / "scans" / lid, f"LiDAR '{lid}' topic {cs[0].topic}", scan_fields[lid]
            )
            for lid, cs in topics.lidars.items()
        }
        self.queued: dict[str, deque] = {lid: deque() for lid in topics.lidars}
        self.stats: dict[str, dict] = {}
        self.rows: list[dict] = []
        self.pending: deque = deque()
        self.seen_stamps: set[int] = set()
        self.camera_model, self.n_frames, self.dup, self.outside = None, 0, 0, 0
        self.limit = 4 * cfg.workers  # bound the memory held by queued messages

    def _write(self, msg, msgtype, stamp, t, index):
        enc = encode_image(msg, msgtype, self.image_topic, self.cfg.png_compression)
        rel = f"images/{stamp}.{enc.ext}"
        (self.tmp / rel).write_bytes(enc.data)
        return {"stamp_ns": stamp, "file": rel, "bytes": len(enc.data), "width": enc.width, "height": enc.height,
                "encoding": enc.encoding, "bag_time_ns": t, "index": index}  # fmt: skip

    @staticmethod
    def _decode(msg, source):
        fields, dropped = pointcloud2.decode(msg, source)
        return header_stamp_ns(msg), fields, dropped

    def _drain(self, lid, keep):
        q = self.queued[lid]
        while q and (len(q) > keep or q[0].done()):
            self.writers[lid].add(*q.popleft().result())

    def _on_image(self, pool, conn, t, msg) -> None:
        stamp = header_stamp_ns(msg)
        self.n_frames += 1
        if stamp in self.seen_stamps:
            self.dup += 1
            return
        if self.span is not None and not self.span[0] <= stamp <= self.span[1]:
            self.outside += 1
            return
        if self.selector.offer(stamp):
            self.seen_stamps.add(stamp)
            args = (msg, conn.msgtype, stamp, t, self.n_frames - 1)
            self.pending.append(pool.submit(self._write, *args))
            while self.pending and (len(self.pending) > self.limit or self.pending[0].done()):
                self.rows.append(self.pending.popleft().result())

    def _messages(self, pool) -> None:
        conns = self.topics.all()
        total = sum(int(c.msgcount) for c in conns)
        for conn, t, msg in tqdm(
            self.bag.messages(conns), total=total, desc="extract", unit="msg", mininterval=1.0
        ):
            st = self.stats.setdefault(conn.topic, {"first_ns": t, "last_ns": t})
            st["last_ns"] = t
            cid = id(conn)
            if cid in self.img_ids:
                self._on_image(pool, conn, t, msg)
            elif cid in self.info_ids:
                if self.camera_model is None:
                    self.camera_model = CameraModel.from_camera_info(msg)
            else:
                lid = self.lidar_of[cid]
                self.queued[lid].append(pool.submit(self._decode, msg, self.writers[lid].source))
                self._drain(lid, self.limit)
        self.rows.extend(f.result() for f in self.pending)
        for lid in self.queued:
            self._drain(lid, 0)

    def run(self) -> _Passed:
        with ThreadPoolExecutor(self.cfg.workers) as pool:
            self._messages(pool)
        if self.dup:
            log.warning("%d camera frame(s) with a repeated header stamp skipped", self.dup)
        for w in self.writers.values():
            if not len(w):
                raise InputError(f"bag {self.bag.name}: {w.source} has no messages")
        scans = {lid: {"folder": f"scans/{lid}/", **w.close()} for lid, w in self.writers.items()}
        if self.outside:
            log.info("%d camera frame(s) outside the odometry's time span %s skipped",
                     self.outside, self.span)  # fmt: skip
        return _Passed(self.rows, self.camera_model, scans, self.stats, self.n_frames, self.outside)


def load_config(params: DictConfig, bag_id: str) -> tuple[ExtractConfig, BagEntry, SensorsConfig]:
    """The ``extract`` section, the bag's entry and its sensors (with the bag's overrides)."""
    entry, sensors, _ = bag_config(params, bag_id)
    return to_schema(select(params, "extract"), ExtractConfig, "extract"), entry, sensors
