"""How far a model's AUROC moves when its training data changes by float noise only.

The question behind it: a second machine produces upstream outputs that differ from this one's
in float noise (labels metrics equal to 1e-5; a mask pixel here and there on a boundary; a JPEG a
few bytes apart). A Table I figure that moves by more than that noise moves is not a measurement.
This bench reproduces such noise on the labels stage's own output and retrains:

- masks: each pixel within one pixel of the mask's boundary flips with probability ``--flip``;
- images: each 8-bit channel value moves by +-1 with probability ``--lsb`` (re-encoded as JPEG
  at quality 95, as the labels stage writes them).

Every perturbed copy is trained with the same seed as the reference (so only the data differ),
by the pipeline's own ``train`` and ``evaluate`` stages, and the bench prints the reference AUROC,
each copy's, and the largest absolute difference per test set.

Usage (after `dvc repro`, from the repository root)::

    .venv/bin/python bench/bench_stability.py --site mojave --variant density --copies 3
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import describe  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def perturb_labels(src: Path, dst: Path, flip: float, lsb: float, seed: int) -> dict[str, int]:
    """Copy the labels folder ``src`` (one sub-folder per bag) to ``dst`` with float-noise-sized
    changes to its masks and images; returns the number of changed mask pixels and values."""
    shutil.copytree(src, dst)
    rng = np.random.default_rng(seed)
    changed = {"mask_pixels": 0, "image_values": 0}
    kernel = np.ones((3, 3), np.uint8)
    for frames_file in sorted(dst.glob("*/frames.parquet")):
        bag = frames_file.parent
        frames = pd.read_parquet(frames_file)
        for row in frames.itertuples():
            mask_path = bag / row.mask_file
            mask = cv2.imread(str(mask_path), cv2.IMREAD_UNCHANGED)
            if mask is not None and mask.any():
                on = mask > 0
                band = cv2.dilate(on.astype(np.uint8), kernel) != cv2.erode(
                    on.astype(np.uint8), kernel
                )
                flips = band & (rng.random(mask.shape) < flip)
                changed["mask_pixels"] += int(flips.sum())
                mask = np.where(flips, np.where(on, 0, mask.max()), mask).astype(mask.dtype)
                cv2.imwrite(str(mask_path), mask)
            image_path = bag / row.image_file
            image = cv2.imread(str(image_path), cv2.IMREAD_COLOR)
            if image is not None:
                moves = rng.random(image.shape) < lsb
                step = rng.choice(np.array([-1, 1], np.int16), size=image.shape)
                changed["image_values"] += int(moves.sum())
                image = np.clip(image.astype(np.int16) + moves * step, 0, 255).astype(np.uint8)
                cv2.imwrite(str(image_path), image, [cv2.IMWRITE_JPEG_QUALITY, 95])
    return changed


def train_and_evaluate(
    labels: Path, work: Path, site: str, variant: str, testsets: list[str], overrides: list[str]
) -> dict[str, float]:
    """AUROC per test set of one model trained on ``labels`` by the train and evaluate stages."""
    model_dir = work / "model"
    run = [sys.executable, "-m"]
    subprocess.run(
        [*run, "stages.train", "--site", site, "--variant", variant, "--labels", str(labels),
         "--out", str(model_dir), *overrides],
        cwd=ROOT, check=True, capture_output=True,
    )  # fmt: skip
    out = {}
    for ts in testsets:
        ev = work / f"eval_{ts}"
        subprocess.run(
            [*run, "stages.evaluate", "--model", str(model_dir / "model.pt"), "--testset-id", ts,
             "--out", str(ev), "evaluate.n_samples=0"],
            cwd=ROOT, check=True, capture_output=True,
        )  # fmt: skip
        out[ts] = json.loads((ev / "metrics.json").read_text())["auroc"]
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--site", default="mojave", help="training site (data/labels/<site>)")
    ap.add_argument("--variant", default="density", help="a key of the params' model section")
    ap.add_argument("--testsets", default="arroyo,mojave", help="comma-separated test set ids")
    ap.add_argument("--copies", type=int, default=3, help="perturbed copies to train")
    ap.add_argument("--flip", type=float, default=0.02, help="boundary pixel flip probability")
    ap.add_argument("--lsb", type=float, default=0.01, help="probability of a +-1 value change")
    ap.add_argument("overrides", nargs="*", help="params overrides for train, e.g. train.seed=1")
    args = ap.parse_args()
    labels = ROOT / "data" / "labels" / args.site
    if not (labels.is_dir() and any(labels.glob("*/frames.parquet"))):
        print(f"error: {labels} has no labels; run `dvc repro` first", file=sys.stderr)
        return 2
    testsets = args.testsets.split(",")
    seed_override = [f"model.{args.variant}.seeds=1"]
    print(describe())
    print(f"site {args.site}, variant {args.variant}, flip {args.flip}, lsb {args.lsb}")
    with tempfile.TemporaryDirectory(prefix="bench_stability_") as tmp:
        tmp = Path(tmp)
        t0 = time.perf_counter()
        ref = train_and_evaluate(labels, tmp / "ref", args.site, args.variant, testsets,
                                 seed_override + args.overrides)  # fmt: skip
        print(f"reference: {json.dumps(ref)} ({time.perf_counter() - t0:.0f} s)")
        deltas: dict[str, list[float]] = {ts: [] for ts in testsets}
        for c in range(args.copies):
            copy = tmp / f"labels_{c}"
            changed = perturb_labels(labels, copy, args.flip, args.lsb, seed=1000 + c)
            got = train_and_evaluate(copy, tmp / f"copy_{c}", args.site, args.variant, testsets,
                                     seed_override + args.overrides)  # fmt: skip
            for ts in testsets:
                deltas[ts].append(got[ts] - ref[ts])
            print(f"copy {c}: {json.dumps(got)} changed {json.dumps(changed)}")
            shutil.rmtree(copy)
    print("| test set | reference AUROC | largest abs. change over copies |")
    print("|---|---|---|")
    for ts in testsets:
        print(f"| {ts} | {ref[ts]:.3f} | {max(abs(d) for d in deltas[ts]):.4f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
