"""``terrainrisk`` command line: ``terrainrisk predict`` scores new drives with a trained model.

    terrainrisk predict --model models/arroyo/model.pt --images data/testsets/mojave/images --out predictions/mojave
    terrainrisk predict --model models/arroyo/model.pt --bag data/raw/mojave_train.bag --out predictions/drive

Writes into ``--out``: ``risk/<name>.png`` (uint16, risk x 65535; or ``.npy`` float32 in [0, 1]
with ``--format npy``), ``overlays/<name>.jpg`` (the image with the risk as a colour map and a
legend), ``video.mp4`` (the overlays as a drive replay) and ``summary.json`` (frames, rate, mean
risk, share above the label-free threshold, skipped inputs). Names are file stems for a folder and
header stamps (ns) for a bag.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from terrainrisk.atomic import atomic_dir
from terrainrisk.errors import InputError, TerrainRiskError

log = logging.getLogger("terrainrisk")

IMAGE_TYPES = ("sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/Image")
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp")


def risk_overlay(
    image_rgb: np.ndarray,
    risk: np.ndarray,
    threshold: float,
    alpha: float = 0.5,
    side: np.ndarray | None = None,
) -> np.ndarray:
    """The image blended with the risk as a TURBO colour map, a legend bar, optionally a side panel."""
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
        panels.insert(0, cv2.resize(side, (side.shape[1] * h // side.shape[0], h)))
    return np.concatenate(panels, 1)


def iter_folder(folder: Path, skipped: list[str]) -> Iterator[tuple[str, np.ndarray]]:
    if not folder.is_dir():
        raise InputError(f"image folder {folder} not found")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise InputError(f"image folder {folder} holds no {', '.join(IMAGE_SUFFIXES)} images")
    for p in files:
        bgr = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if bgr is None:
            skipped.append(p.name)
            log.warning("skipping %s: not a readable image", p)
            continue
        yield p.stem, bgr[:, :, ::-1].copy()


def iter_bag(
    bag_path: Path, topic: str, skipped: list[str], typestore: str
) -> Iterator[tuple[str, np.ndarray]]:
    from terrainrisk.bags import header_stamp_ns, open_bag
    from terrainrisk.images import raw_to_array

    with open_bag(bag_path, typestore, source=f"bag {bag_path}") as bag:
        if not bag.has_topic(topic):
            image_topics = [
                f"{t} ({ty})" for t, (ty, _) in bag.topics().items() if ty in IMAGE_TYPES
            ]
            raise InputError(
                f"bag {bag_path} has no image topic '{topic}'; its image topics: {', '.join(image_topics) or 'none'}"
            )
        conns = bag.require_topic(topic, IMAGE_TYPES, "image topic")
        for conn, _, msg in bag.messages(conns):
            name = str(header_stamp_ns(msg))
            if conn.msgtype.endswith("CompressedImage"):
                bgr = cv2.imdecode(
                    np.frombuffer(bytes(memoryview(msg.data)), np.uint8), cv2.IMREAD_COLOR
                )
            else:
                bgr = raw_to_array(msg, f"bag {bag_path} topic {topic}")
                if bgr.ndim == 2:
                    bgr = cv2.cvtColor(bgr, cv2.COLOR_GRAY2BGR)
                if bgr.dtype != np.uint8:
                    bgr = (bgr / 257).astype(np.uint8)
            if bgr is None:
                skipped.append(name)
                continue
            yield name, bgr[:, :, ::-1].copy()


def _batched(it, n):
    batch = []
    for item in it:
        batch.append(item)
        if len(batch) == n:
            yield batch
            batch = []
    if batch:
        yield batch


def predict_command(args: argparse.Namespace) -> dict:
    from terrainrisk.predict import RiskPredictor

    predictor = RiskPredictor.from_file(args.model, args.backend, args.device, args.strict_size)
    skipped: list[str] = []
    if args.images:
        source = iter_folder(Path(args.images), skipped)
    else:
        source = iter_bag(Path(args.bag), args.topic, skipped, args.typestore)
    labels_dir = Path(args.labels) if args.labels else None
    out = Path(args.out)
    n, risk_sum, high_sum, t0 = 0, 0.0, 0.0, time.perf_counter()
    with atomic_dir(out) as tmp:
        (tmp / "risk").mkdir()
        (tmp / "overlays").mkdir()
        writer, size = None, None
        progress = tqdm(desc="predict", unit="frame")
        for batch in _batched(source, args.batch):
            names = [b[0] for b in batch]
            groups: dict[tuple, list[int]] = {}
            for i, (_, im) in enumerate(batch):
                groups.setdefault(im.shape, []).append(i)
            for idx in groups.values():
                imgs = np.stack([batch[i][1] for i in idx])
                risks = predictor.predict(imgs)
                for i, img, risk in zip(idx, imgs, risks, strict=True):
                    name = names[i]
                    if args.format == "npy":
                        np.save(tmp / "risk" / f"{name}.npy", risk.astype(np.float32))
                    else:
                        cv2.imwrite(
                            str(tmp / "risk" / f"{name}.png"),
                            np.round(risk * 65535).astype(np.uint16),
                        )
                    side = None
                    if labels_dir is not None:
                        lab = cv2.imread(
                            str(labels_dir / "overlays" / f"{name}.jpg"), cv2.IMREAD_COLOR
                        )
                        side = lab[:, :, ::-1] if lab is not None else None
                    ov = risk_overlay(img, risk, predictor.threshold, side=side)
                    cv2.imwrite(
                        str(tmp / "overlays" / f"{name}.jpg"),
                        ov[:, :, ::-1],
                        [cv2.IMWRITE_JPEG_QUALITY, 90],
                    )
                    if args.video:
                        if writer is None:
                            size = (ov.shape[1] // 2 * 2, ov.shape[0] // 2 * 2)
                            writer = cv2.VideoWriter(
                                str(tmp / "video.mp4"),
                                cv2.VideoWriter_fourcc(*"mp4v"),
                                args.fps,
                                size,
                            )
                            if not writer.isOpened():
                                raise InputError(
                                    "OpenCV cannot write MP4 video here (no mp4v encoder); use --no-video"
                                )
                        writer.write(cv2.resize(ov, size)[:, :, ::-1])
                    n += 1
                    risk_sum += float(risk.mean())
                    high_sum += float(predictor.high_risk(risk).mean())
            progress.update(len(batch))
        progress.close()
        if writer is not None:
            writer.release()
        if n == 0:
            raise InputError(
                f"no image could be read from {args.images or args.bag}; skipped: {', '.join(skipped)}"
            )
        dt = time.perf_counter() - t0
        summary = {
            "frames": n,
            "seconds": dt,
            "frames_per_s": n / dt,
            "mean_risk": risk_sum / n,
            "high_risk_share": high_sum / n,
            "threshold": predictor.threshold,
            "backend": args.backend,
            "model": str(args.model),
            "source": str(args.images or args.bag),
            "skipped": skipped,
            "risk_png_scale": "uint16 = round(risk * 65535)"
            if args.format == "png"
            else "float32 risk",
        }
        (tmp / "summary.json").write_text(json.dumps(summary, indent=2))
    print(
        f"predict: {n} frames at {summary['frames_per_s']:.1f} frames/s, mean risk {summary['mean_risk']:.3f}, "
        f"{100 * summary['high_risk_share']:.1f} % above the threshold {predictor.threshold:.2f}; wrote {out}"
        + (f"; skipped {len(skipped)}: {', '.join(skipped)}" if skipped else "")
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
    p.add_argument("--model", required=True, help="models/<site>/model.pt")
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
    p.add_argument("--backend", default="eager", choices=["eager", "torchscript", "onnx"])
    p.add_argument("--device", default="cpu", help="cpu or cuda")
    p.add_argument(
        "--format", default="png", choices=["png", "npy"], help="risk maps as 16-bit PNG or .npy"
    )
    p.add_argument(
        "--labels",
        help="a labels stage folder of the same bag: its overlays are shown beside the risk",
    )
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--fps", type=float, default=10.0)
    p.add_argument("--video", action=argparse.BooleanOptionalAction, default=True)
    p.add_argument(
        "--strict-size", action="store_true", help="error on images of another size than training"
    )
    return ap


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    args = build_parser().parse_args(argv)
    try:
        if args.command == "predict":
            predict_command(args)
    except TerrainRiskError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
