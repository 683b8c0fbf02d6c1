"""``terrainrisk`` command line: ``terrainrisk predict`` scores new drives with a trained model.

    terrainrisk predict --model models/arroyo/density/model.pt --images data/testsets/mojave/images --out predictions/mojave
    terrainrisk predict --model models/arroyo/density/model.pt --bag data/raw/mojave_train.bag --out predictions/drive
    terrainrisk predict --model models/arroyo/density/model.pt --bag data/raw/mojave_train.bag --out-bag predictions/drive_risk.mcap

Give ``--out``, ``--out-bag`` or both (one inference pass writes both). Writes into ``--out`` (all
or nothing: a temporary folder beside it is renamed when complete):

- ``risk/<name>.png``: the risk map at the image's size as a 16-bit grey PNG holding
  ``round(risk * 65535)``, so ``risk = png / 65535`` (within 1/131070); or, with ``--format npy``,
  ``risk/<name>.npy`` float32 in [0, 1];
- ``overlays/<name>.jpg``: the image blended with the risk as a TURBO colour map, with a colour bar
  legend (0 at the bottom, 1 at the top, a white line and label at the label-free threshold);
- ``video.mp4`` (unless ``--no-video``): the overlays in input order as a drive replay (mp4v,
  ``--fps``);
- ``summary.json``: ``frames``, ``seconds``, ``frames_per_s`` (read + infer + write), ``mean_risk``
  (mean over frames of each frame's mean risk), ``high_risk_share`` (likewise, of the pixels above
  the threshold), ``threshold``, ``risk_scale``, ``skipped`` (names of inputs that could not be
  read), ``skipped_reasons`` and ``out_bag`` (with ``--out-bag``: path, kind, risk encoding and
  each topic's message count, else null).

``--out-bag PATH`` (a ``--bag`` source only) writes a ROS bag to replay beside the drive
(Foxglove Studio, RViz); its kind follows the suffix: ``.mcap`` a ROS2 bag as one MCAP file,
``.bag`` a ROS1 bag, any other name a ROS2 bag folder (``metadata.yaml`` + ``<name>.mcap``). With
``<base>`` the image topic without ``/compressed`` (``/camera/front/image_raw``), it holds one
message per readable source image on each of

- ``<base>/risk``: ``sensor_msgs/Image``, ``32FC1`` (little-endian float risk in [0, 1], step
  4 x width) or, with ``--risk-encoding mono8``, ``round(risk * 255)``;
- ``<base>/risk_overlay/compressed``: ``sensor_msgs/CompressedImage``, JPEG of the image blended
  with the TURBO colour map (the camera's size: no legend);
- ``<base>/camera_info``: ``sensor_msgs/CameraInfo``, a copy of the source bag's calibration of the
  same stamp (else the nearest), from ``--camera-info-topic`` (default: ``/ns/camera_info`` for an
  image topic ``/ns/image_raw[/compressed]``, and no CameraInfo with a warning if the bag lacks it);

each with the source image's header stamp and frame id, written at the source message's bag time.
Message definitions are ROS2 Humble's (ROS1 Noetic's for ``.bag``), whatever the source bag was.
The bag is written beside its path and renamed when complete (nothing is left on failure); an
existing path is refused (exit 2, path named) unless ``--force``, and the source bag or the model
never; it may not lie inside ``--out`` or hold it.

Names are file stems for a folder (sorted by name) and header stamps (ns) for a bag (in bag order;
a repeated stamp gets a ``-<k>`` suffix). A folder whose images share a stem (``a.jpg`` and
``a.png``) is refused: both would be written as ``risk/a.png``; rename one.

``--out`` is replaced only when it does not exist, is empty, or is an earlier ``terrainrisk
predict`` output (it carries the marker ``.terrainrisk-output.json`` naming ``predict``); a folder
that holds the input or the model, a file, or any other folder is refused (``--force`` replaces a
folder anyway). Errors (missing or foreign model file, missing input, a bag without the image
topic, an unwritable output, ...) are one line on stderr and exit status 2, as for the stages; an
unexpected exception prints its traceback and a line saying it is a bug.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np
from tqdm import tqdm

from terrainrisk.core.atomic import atomic_dir, check_output, output_policy
from terrainrisk.core.boundary import error_boundary
from terrainrisk.core.errors import InputError

if TYPE_CHECKING:
    from terrainrisk.io.bags import Bag
    from terrainrisk.io.bagwrite import ImageBag

log = logging.getLogger("terrainrisk")

IMAGE_TYPES = ("sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/Image")
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp")
RISK_PNG_MAX = 65535


def risk_blend(image_rgb: np.ndarray, risk: np.ndarray, alpha: float = 0.5) -> np.ndarray:
    """The image blended with the risk as a TURBO colour map: uint8 RGB of the image's size."""
    colour = cv2.applyColorMap(np.round(risk * 255).astype(np.uint8), cv2.COLORMAP_TURBO)[
        :, :, ::-1
    ]
    return (image_rgb.astype(np.float32) * (1 - alpha) + colour.astype(np.float32) * alpha).astype(
        np.uint8
    )


def risk_overlay(
    image_rgb: np.ndarray,
    risk: np.ndarray,
    threshold: float,
    alpha: float = 0.5,
    side: np.ndarray | None = None,
) -> np.ndarray:
    """The image blended with the risk as a TURBO colour map, a legend bar, optionally a side panel.

    Returns uint8 RGB (H, [side +] W + legend, 3); the legend is ``max(12, W // 40) + 44`` wide.
    """
    out = risk_blend(image_rgb, risk, alpha)
    h = out.shape[0]
    bar_w = max(12, out.shape[1] // 40)
    ramp = np.linspace(255, 0, h).astype(np.uint8)[:, None].repeat(bar_w, 1)
    bar = cv2.applyColorMap(ramp, cv2.COLORMAP_TURBO)[:, :, ::-1].copy()
    ty = int(round((1 - threshold) * (h - 1)))
    cv2.line(bar, (0, ty), (bar_w - 1, ty), (255, 255, 255), 2)
    legend = np.full((h, bar_w + 44, 3), 255, np.uint8)
    legend[:, :bar_w] = bar
    for text, y in (("1.0", 12), (f"{threshold:.2f}", min(h - 4, max(24, ty + 4))), ("0.0", h - 4)):
        cv2.putText(
            legend, text, (bar_w + 3, y), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 1, cv2.LINE_AA
        )
    panels = [out, legend]
    if side is not None:
        panels.insert(0, cv2.resize(side, (max(1, side.shape[1] * h // side.shape[0]), h)))
    return np.concatenate(panels, 1)


class Skipped:
    """Inputs that could not be read: names in order, and why."""

    def __init__(self) -> None:
        self.names: list[str] = []
        self.reasons: dict[str, str] = {}

    def add(self, name: str, reason: str) -> None:
        self.names.append(name)
        self.reasons[name] = reason
        log.warning("skipping %s: %s", name, reason)


@dataclass(frozen=True)
class FrameMeta:
    """Where a bag's image came from: its header stamp and frame, and its bag (record) time."""

    stamp_ns: int
    t_ns: int
    frame_id: str


Frame = tuple[str, np.ndarray, "FrameMeta | None"]  # (name, RGB, bag metadata or None)


def folder_source(folder: Path, skipped: Skipped) -> tuple[int, Iterator[Frame]]:
    """(number of image files, iterator of (stem, RGB, None)) for a folder; checked before reading."""
    if not folder.is_dir():
        what = "is not a folder" if folder.exists() else "not found"
        raise InputError(f"image folder {folder} {what}")
    files = sorted(
        p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES
    )
    if not files:
        raise InputError(f"image folder {folder} holds no {', '.join(IMAGE_SUFFIXES)} images")
    by_stem: dict[str, Path] = {}
    for p in files:
        if p.stem in by_stem:
            raise InputError(
                f"image folder {folder} holds {by_stem[p.stem].name} and {p.name}: both would be "
                f"written as risk/{p.stem}.*; rename one (outputs are named by file stem)"
            )
        by_stem[p.stem] = p

    def it() -> Iterator[Frame]:
        for p in files:
            bgr = cv2.imread(str(p), cv2.IMREAD_COLOR)
            if bgr is None or bgr.size == 0:
                skipped.add(p.name, "not a readable image")
                continue
            yield p.stem, bgr[:, :, ::-1].copy(), None

    return len(files), it()


def _decode(conn, msg, source: str) -> np.ndarray | None:
    """A camera message as BGR uint8, or None when it cannot be decoded."""
    from terrainrisk.io.images import raw_to_array

    if conn.msgtype.endswith("CompressedImage"):
        buf = np.frombuffer(bytes(memoryview(msg.data)), np.uint8)
        return cv2.imdecode(buf, cv2.IMREAD_COLOR) if buf.size else None
    bgr = raw_to_array(msg, source)
    if bgr.size == 0:
        return None
    if bgr.ndim == 2:
        bgr = cv2.cvtColor(bgr, cv2.COLOR_GRAY2BGR)
    if bgr.dtype != np.uint8:
        bgr = (bgr / 257).round().astype(np.uint8)
    return bgr


def bag_source(
    stack: contextlib.ExitStack, bag_path: Path, topic: str, skipped: Skipped, typestore: str
) -> tuple[int, Iterator[Frame], Bag]:
    """(number of messages, iterator of (stamp name, RGB, FrameMeta), the open bag) for a bag's
    image topic; the bag stays open until ``stack`` closes. The topic is checked before anything
    is read."""
    from terrainrisk.io.bags import header_stamp_ns, open_bag

    if not bag_path.exists():
        raise InputError(f"bag {bag_path} not found (expected a ROS1 .bag file or a ROS2 folder)")
    bag = stack.enter_context(open_bag(bag_path, typestore, source=f"bag {bag_path}"))
    if not bag.has_topic(topic):
        image_topics = [
            f"{t} ({ty}, {n} messages)"
            for t, (ty, n) in sorted(bag.topics().items())
            if ty in IMAGE_TYPES
        ]
        raise InputError(
            f"bag {bag_path} has no image topic '{topic}'; its image topics: "
            f"{', '.join(image_topics) or 'none'} (choose one with --topic)"
        )
    conns = bag.require_topic(topic, IMAGE_TYPES, "image topic")
    total = sum(int(c.msgcount) for c in conns)
    source = f"bag {bag_path} topic {topic}"

    def it() -> Iterator[Frame]:
        seen: dict[str, int] = {}
        for conn, t, msg in bag.messages(conns):
            stamp = header_stamp_ns(msg)
            name = str(stamp)
            k = seen.get(name, 0)
            seen[name] = k + 1
            if k:
                name = f"{name}-{k}"
            try:
                bgr = _decode(conn, msg, source)
            except (InputError, cv2.error) as exc:
                skipped.add(name, f"message at t={t} ns cannot be decoded ({exc})")
                continue
            if bgr is None:
                skipped.add(name, f"message at t={t} ns is not a decodable image")
                continue
            yield name, bgr[:, :, ::-1].copy(), FrameMeta(stamp, t, str(msg.header.frame_id))

    return total, it(), bag


def _batched(it, n: int):
    batch = []
    for item in it:
        batch.append(item)
        if len(batch) == n:
            yield batch
            batch = []
    if batch:
        yield batch


def _write(path: Path, img: np.ndarray, params: list[int] | None = None) -> None:
    if not cv2.imwrite(str(path), img, params or []):
        raise InputError(f"OpenCV could not write {path}")


class _Video:
    """The overlays as an MP4 (mp4v); the frame size is the first overlay's, rounded to even."""

    def __init__(self, path: Path, fps: float) -> None:
        self.path, self.fps = path, fps
        self.writer, self.size = None, None

    def write(self, rgb: np.ndarray) -> None:
        if self.writer is None:
            self.size = (rgb.shape[1] // 2 * 2, rgb.shape[0] // 2 * 2)
            self.writer = cv2.VideoWriter(
                str(self.path), cv2.VideoWriter_fourcc(*"mp4v"), self.fps, self.size
            )
            if not self.writer.isOpened():
                raise InputError(
                    f"OpenCV cannot write MP4 video {self.path} here (no mp4v encoder); "
                    "use --no-video"
                )
        if (rgb.shape[1], rgb.shape[0]) != self.size:
            rgb = cv2.resize(rgb, self.size, interpolation=cv2.INTER_AREA)
        self.writer.write(np.ascontiguousarray(rgb[:, :, ::-1]))

    def close(self) -> None:
        if self.writer is not None:
            self.writer.release()


def _predict_batch(predictor, batch: list[Frame]) -> list[np.ndarray]:
    """Risk maps of a batch: one inference per image size in it; outputs in input order."""
    risks: list[np.ndarray] = [np.empty(0)] * len(batch)
    groups: dict[tuple, list[int]] = {}
    for i, (_, im, _) in enumerate(batch):
        groups.setdefault(im.shape, []).append(i)
    for idx in groups.values():
        for i, r in zip(idx, predictor.predict(np.stack([batch[i][1] for i in idx])), strict=True):
            risks[i] = r
    return risks


def _write_frame(
    tmp: Path,
    name: str,
    img: np.ndarray,
    risk: np.ndarray,
    threshold: float,
    fmt: str,
    labels_dir: Path | None,
    video: _Video | None,
) -> None:
    """risk/<name>.png|npy, overlays/<name>.jpg and a video frame."""
    if fmt == "npy":
        np.save(tmp / "risk" / f"{name}.npy", risk.astype(np.float32))
    else:
        png = np.round(risk.astype(np.float64) * RISK_PNG_MAX).astype(np.uint16)
        _write(tmp / "risk" / f"{name}.png", png)
    side = None
    if labels_dir is not None:
        lab = cv2.imread(str(labels_dir / "overlays" / f"{name}.jpg"), cv2.IMREAD_COLOR)
        side = lab[:, :, ::-1] if lab is not None else None
    ov = risk_overlay(img, risk, threshold, side=side)
    _write(tmp / "overlays" / f"{name}.jpg", ov[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 90])
    if video is not None:
        video.write(ov)


def _check_out(out: Path, inputs: list[Path]) -> None:
    """``out`` is replaced whole: refuse a folder that holds inputs or is not an earlier output
    (the shared rule of terrainrisk.core.atomic, as the stages apply it)."""
    check_output(out, inputs)


def _strip_transport(image_topic: str) -> str:
    """The image topic without image_transport's ``/compressed`` suffix."""
    t = image_topic.rstrip("/")
    return t[: -len("/compressed")] if t.endswith("/compressed") else t


def out_bag_topics(image_topic: str) -> dict[str, str]:
    """The output bag's topics, beside the source image topic without ``/compressed``: ``<base>/risk``,
    ``<base>/risk_overlay/compressed`` and ``<base>/camera_info`` (where image_transport, RViz and
    Foxglove look for the calibration of ``<base>/risk`` and ``<base>/risk_overlay``)."""
    base = _strip_transport(image_topic)
    return {
        "risk": f"{base}/risk",
        "overlay": f"{base}/risk_overlay/compressed",
        "camera_info": f"{base}/camera_info",
    }


def default_camera_info_topic(image_topic: str) -> str:
    """The camera's CameraInfo topic beside its image topic: ``/ns/image_raw[/compressed]`` ->
    ``/ns/camera_info`` (the image_transport convention)."""
    return f"{_strip_transport(image_topic).rpartition('/')[0]}/camera_info"


def _camera_infos(bag: Bag, topic: str | None, image_topic: str) -> list[tuple[int, object]]:
    """The CameraInfo messages of the source bag as (header stamp ns, message), sorted by stamp.

    ``topic`` None: the topic beside the image topic, when the bag has it (else none are written,
    with a note); a topic given explicitly must exist."""
    from terrainrisk.io.bags import header_stamp_ns

    explicit = topic is not None
    topic = topic if explicit else default_camera_info_topic(image_topic)
    if not bag.has_topic(topic):
        if explicit:
            bag.require_topic(topic, ["sensor_msgs/msg/CameraInfo"], "camera info topic")
        log.warning(
            "bag %s has no CameraInfo topic %s; the output bag gets none (name one with "
            "--camera-info-topic)",
            bag.name,
            topic,
        )
        return []
    conns = bag.require_topic(topic, ["sensor_msgs/msg/CameraInfo"], "camera info topic")
    infos = [(header_stamp_ns(m), m) for _, _, m in bag.messages(conns)]
    infos.sort(key=lambda x: x[0])
    return infos


class _RiskBag:
    """Writes each frame's risk image, overlay and CameraInfo into the output bag."""

    def __init__(
        self, bag: ImageBag, image_topic: str, encoding: str, infos: list[tuple[int, object]],
        source_topics: dict,
    ) -> None:  # fmt: skip
        self.bag, self.encoding, self.infos = bag, encoding, infos
        self.topics = out_bag_topics(image_topic)
        if not infos:
            del self.topics["camera_info"]
        clash = sorted(t for t in self.topics.values() if t in source_topics)
        if clash:
            log.warning(
                "the source bag has topic(s) %s too: opened together with it, a viewer shows both",
                ", ".join(clash),
            )
        self.info_stamps = np.array([st for st, _ in infos], np.int64)
        bag.add(self.topics["risk"], "sensor_msgs/msg/Image")
        bag.add(self.topics["overlay"], "sensor_msgs/msg/CompressedImage")
        if infos:
            bag.add(self.topics["camera_info"], "sensor_msgs/msg/CameraInfo")

    def _info(self, stamp_ns: int):
        """The source CameraInfo of this stamp, else the nearest in stamp."""
        j = int(np.searchsorted(self.info_stamps, stamp_ns))
        cands = [k for k in (j - 1, j) if 0 <= k < len(self.infos)]
        k = min(cands, key=lambda k: abs(int(self.info_stamps[k]) - stamp_ns))
        return self.infos[k][1]

    def write(self, meta: FrameMeta, img: np.ndarray, risk: np.ndarray) -> None:
        b, top, st, fid = self.bag, self.topics, meta.stamp_ns, meta.frame_id
        if self.encoding == "mono8":
            arr = np.round(np.clip(risk, 0, 1) * 255).astype(np.uint8)
        else:
            arr = risk.astype(np.float32)
        b.write(top["risk"], meta.t_ns, b.image(top["risk"], st, fid, arr, self.encoding))
        ok, jpg = cv2.imencode(
            ".jpg", risk_blend(img, risk)[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 90]
        )
        if not ok:  # pragma: no cover - OpenCV fails only on unsupported arrays
            raise InputError(f"OpenCV could not encode the overlay of frame {st} as JPEG")
        msg = b.compressed_image(
            top["overlay"], st, fid, jpg.tobytes(), "bgr8; jpeg compressed bgr8"
        )
        b.write(top["overlay"], meta.t_ns, msg)
        if self.infos:
            info = b.camera_info_like(top["camera_info"], st, self._info(st))
            b.write(top["camera_info"], meta.t_ns, info)


def _check_out_bag(out_bag: Path, out: Path | None, inputs: list[Path]) -> None:
    """Refuse an existing --out-bag (unless --force), one that is an input or overlaps --out."""
    from terrainrisk.io.bagwrite import check_bag_target

    if out is not None:
        a, b = out_bag.resolve(), out.resolve()
        if a == b or b in a.parents or a in b.parents:
            raise InputError(
                f"--out-bag {out_bag} and --out {out} overlap (the --out folder is replaced "
                "whole); write the bag beside the folder"
            )
    check_bag_target(out_bag, inputs)


def predict_command(args: argparse.Namespace) -> dict:
    """Run ``terrainrisk predict``; return the summary (written to summary.json with ``--out``;
    ``out_bag`` names the bag, its kind and each topic's message count)."""
    from terrainrisk.learn.predict import RiskPredictor

    if args.batch < 1:
        raise InputError(f"--batch should be >= 1, found {args.batch}")
    if not args.fps > 0:
        raise InputError(f"--fps should be > 0, found {args.fps}")
    labels_dir = Path(args.labels) if args.labels else None
    if labels_dir is not None and not (labels_dir / "overlays").is_dir():
        raise InputError(
            f"labels folder {labels_dir} has no overlays/ (expected a labels stage output)"
        )
    out = Path(args.out) if args.out else None
    out_bag = Path(args.out_bag) if args.out_bag else None
    if out is None and out_bag is None:
        raise InputError(
            "nothing to write: give --out (a folder of risk maps, overlays and a video), "
            "--out-bag (a ROS bag of risk topics), or both"
        )
    if out_bag is not None and not args.bag:
        raise InputError(f"--out-bag {out_bag} needs a --bag source (its stamps and camera)")
    skipped = Skipped()
    src_name = str(args.images or args.bag)
    inputs = [Path(src_name), Path(args.model)]
    if out is not None:
        _check_out(out, inputs)
    if out_bag is not None:
        _check_out_bag(out_bag, out, inputs)
    with contextlib.ExitStack() as stack:
        if args.images:
            total, source = folder_source(Path(args.images), skipped)
            bag = None
        else:
            total, source, bag = bag_source(
                stack, Path(args.bag), args.topic, skipped, args.typestore
            )
        infos = _camera_infos(bag, args.camera_info_topic, args.topic) if out_bag else []
        predictor = RiskPredictor.from_file(
            args.model, args.backend, args.device, args.strict_size, args.threads
        )
        thr = predictor.threshold
        n, risk_sum, high_sum, t0 = 0, 0.0, 0.0, time.perf_counter()
        # entered last, left first: the bag is renamed into place before the --out folder
        tmp = stack.enter_context(atomic_dir(out)) if out is not None else None
        rbag = None
        if out_bag is not None:
            from terrainrisk.io.bagwrite import image_bag

            rbag = _RiskBag(stack.enter_context(image_bag(out_bag)), args.topic,
                            args.risk_encoding, infos, bag.topics())  # fmt: skip
        video = None
        if tmp is not None:
            (tmp / "risk").mkdir()
            (tmp / "overlays").mkdir()
            video = _Video(tmp / "video.mp4", args.fps) if args.video else None
        try:
            with tqdm(total=total, desc="predict", unit="frame") as progress:
                for batch in _batched(source, args.batch):
                    for (name, img, meta), risk in zip(
                        batch, _predict_batch(predictor, batch), strict=True
                    ):
                        if tmp is not None:
                            _write_frame(tmp, name, img, risk, thr, args.format, labels_dir, video)
                        if rbag is not None:
                            rbag.write(meta, img, risk)
                        n += 1
                        risk_sum += float(risk.mean())
                        high_sum += float(predictor.high_risk(risk).mean())
                    progress.update(len(batch))
        finally:
            if video is not None:
                video.close()
        if n == 0:
            raise InputError(
                f"no image could be read from {src_name}; skipped {len(skipped.names)}: "
                f"{', '.join(skipped.names)}"
            )
        dt = max(time.perf_counter() - t0, 1e-9)
        summary = {
            "frames": n,
            "seconds": dt,
            "frames_per_s": n / dt,
            "mean_risk": risk_sum / n,
            "high_risk_share": high_sum / n,
            "threshold": thr,
            "backend": args.backend,
            "device": args.device,
            "model": str(args.model),
            "source": src_name,
            "topic": args.topic if args.bag else None,
            "format": args.format,
            "risk_scale": f"uint16 PNG: risk = value / {RISK_PNG_MAX}"
            if args.format == "png"
            else "float32 .npy: risk in [0, 1]",
            "video": "video.mp4" if video is not None else None,
            "video_fps": args.fps if video is not None else None,
            "out_bag": None
            if rbag is None
            else {
                "path": str(out_bag),
                "kind": rbag.bag.kind,
                "risk_encoding": args.risk_encoding,
                "topics": dict(rbag.bag.counts),
            },
            "skipped": skipped.names,
            "skipped_reasons": skipped.reasons,
        }
        if tmp is not None:
            (tmp / "summary.json").write_text(json.dumps(summary, indent=2))
    wrote = [str(p) for p in (out, out_bag) if p is not None]
    print(
        f"predict: {n} frames at {summary['frames_per_s']:.1f} frames/s, mean risk "
        f"{summary['mean_risk']:.3f}, {100 * summary['high_risk_share']:.1f} % above the threshold "
        f"{thr:.2f}; wrote {' and '.join(wrote)}"
        + (f"; skipped {len(skipped.names)}: {', '.join(skipped.names)}" if skipped.names else "")
    )
    return summary


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="terrainrisk", description="Self-supervised traversability risk."
    )
    sub = ap.add_subparsers(dest="command", required=True)
    p = sub.add_parser(
        "predict", help="risk maps, overlays and a video for a bag or a folder of images"
    )
    p.add_argument("--model", required=True, help="models/<site>/<variant>/model.pt")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--bag", help="a ROS1 .bag file or ROS2 bag folder")
    src.add_argument("--images", help="a folder of images")
    p.add_argument(
        "--topic", default="/camera/front/image_raw/compressed", help="image topic of the bag"
    )
    p.add_argument(
        "--typestore", default="ros2_humble", help="typestore for ROS2 bags without definitions"
    )
    p.add_argument("--out", help="output folder (replaced when complete)")
    p.add_argument(
        "--out-bag",
        help="also (or only) write a ROS bag of risk topics: out.mcap (ROS2, one MCAP file), "
        "out.bag (ROS1) or a folder name (ROS2 bag folder, MCAP storage); needs --bag",
    )
    p.add_argument(
        "--risk-encoding",
        default="32FC1",
        choices=["32FC1", "mono8"],
        help="the bag's risk image: float risk in [0, 1], or mono8 = round(risk x 255)",
    )
    p.add_argument(
        "--camera-info-topic",
        help="CameraInfo topic of the source bag (default: beside the image topic, "
        "/ns/image_raw/compressed -> /ns/camera_info, used when present)",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="replace --out even if it is not an earlier output, and an existing --out-bag",
    )
    p.add_argument(
        "--backend", default="eager", choices=["eager", "torchscript", "onnx", "onnx-int8"]
    )
    p.add_argument("--device", default="cpu", help="cpu or cuda")
    p.add_argument(
        "--format",
        default="png",
        choices=["png", "npy"],
        help="risk maps as 16-bit PNG (risk x 65535) or float32 .npy",
    )
    p.add_argument(
        "--labels",
        help="a labels stage folder of the same bag: its overlays are shown beside the risk",
    )
    p.add_argument("--batch", type=int, default=4, help="images per inference call")
    p.add_argument("--threads", type=int, help="CPU inference threads (default: the libraries')")
    p.add_argument("--fps", type=float, default=10.0, help="frame rate of video.mp4")
    p.add_argument("--video", action=argparse.BooleanOptionalAction, default=True)
    p.add_argument(
        "--strict-size", action="store_true", help="error on images of another size than training"
    )
    return ap


def main(argv: list[str] | None = None) -> int:
    """Entry point: expected failures are one line on stderr and exit status 2 (see module doc)."""
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    args = build_parser().parse_args(argv)
    with output_policy("predict", force=args.force):
        return error_boundary(lambda: predict_command(args), "terrainrisk predict")


if __name__ == "__main__":
    sys.exit(main())
