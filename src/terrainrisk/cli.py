"""``terrainrisk`` command line: ``terrainrisk predict`` scores new drives with a trained model.

    terrainrisk predict --model models/arroyo/density/model.pt --images data/testsets/mojave/images --out predictions/mojave
    terrainrisk predict --model models/arroyo/density/model.pt --bag data/raw/mojave_train.bag --out predictions/drive

Writes into ``--out`` (all or nothing: a temporary folder beside it is renamed when complete):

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
  read) and ``skipped_reasons``.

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
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from terrainrisk.core.atomic import atomic_dir, check_output, output_policy
from terrainrisk.core.boundary import error_boundary
from terrainrisk.core.errors import InputError

log = logging.getLogger("terrainrisk")

IMAGE_TYPES = ("sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/Image")
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp")
RISK_PNG_MAX = 65535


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
    colour = cv2.applyColorMap(np.round(risk * 255).astype(np.uint8), cv2.COLORMAP_TURBO)[
        :, :, ::-1
    ]
    out = (image_rgb.astype(np.float32) * (1 - alpha) + colour.astype(np.float32) * alpha).astype(
        np.uint8
    )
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


def folder_source(folder: Path, skipped: Skipped) -> tuple[int, Iterator[tuple[str, np.ndarray]]]:
    """(number of image files, iterator of (stem, RGB)) for a folder; checked before reading."""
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

    def it() -> Iterator[tuple[str, np.ndarray]]:
        for p in files:
            bgr = cv2.imread(str(p), cv2.IMREAD_COLOR)
            if bgr is None or bgr.size == 0:
                skipped.add(p.name, "not a readable image")
                continue
            yield p.stem, bgr[:, :, ::-1].copy()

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
) -> tuple[int, Iterator[tuple[str, np.ndarray]]]:
    """(number of messages, iterator of (stamp name, RGB)) for a bag's image topic; the bag stays
    open until ``stack`` closes. The topic is checked before anything is read."""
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

    def it() -> Iterator[tuple[str, np.ndarray]]:
        seen: dict[str, int] = {}
        for conn, t, msg in bag.messages(conns):
            name = str(header_stamp_ns(msg))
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
            yield name, bgr[:, :, ::-1].copy()

    return total, it()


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


def _predict_batch(predictor, batch: list[tuple[str, np.ndarray]]) -> list[np.ndarray]:
    """Risk maps of a batch: one inference per image size in it; outputs in input order."""
    risks: list[np.ndarray] = [np.empty(0)] * len(batch)
    groups: dict[tuple, list[int]] = {}
    for i, (_, im) in enumerate(batch):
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


def predict_command(args: argparse.Namespace) -> dict:
    """Run ``terrainrisk predict``; return the summary written to summary.json."""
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
    skipped = Skipped()
    out = Path(args.out)
    src_name = str(args.images or args.bag)
    _check_out(out, [Path(src_name), Path(args.model)])
    with contextlib.ExitStack() as stack:
        if args.images:
            total, source = folder_source(Path(args.images), skipped)
        else:
            total, source = bag_source(stack, Path(args.bag), args.topic, skipped, args.typestore)
        predictor = RiskPredictor.from_file(
            args.model, args.backend, args.device, args.strict_size, args.threads
        )
        thr = predictor.threshold
        n, risk_sum, high_sum, t0 = 0, 0.0, 0.0, time.perf_counter()
        with atomic_dir(out) as tmp:
            (tmp / "risk").mkdir()
            (tmp / "overlays").mkdir()
            video = _Video(tmp / "video.mp4", args.fps) if args.video else None
            try:
                with tqdm(total=total, desc="predict", unit="frame") as progress:
                    for batch in _batched(source, args.batch):
                        for (name, img), risk in zip(
                            batch, _predict_batch(predictor, batch), strict=True
                        ):
                            _write_frame(tmp, name, img, risk, thr, args.format, labels_dir, video)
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
                "skipped": skipped.names,
                "skipped_reasons": skipped.reasons,
            }
            (tmp / "summary.json").write_text(json.dumps(summary, indent=2))
    print(
        f"predict: {n} frames at {summary['frames_per_s']:.1f} frames/s, mean risk "
        f"{summary['mean_risk']:.3f}, {100 * summary['high_risk_share']:.1f} % above the threshold "
        f"{thr:.2f}; wrote {out}"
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
    p.add_argument("--out", required=True, help="output folder (replaced when complete)")
    p.add_argument(
        "--force", action="store_true", help="replace --out even if it is not an earlier output"
    )
    p.add_argument("--backend", default="eager", choices=["eager", "torchscript", "onnx"])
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
