"""How far the int8 model (``model_int8.onnx``, ``predict --backend onnx-int8``) moves the risk of
a trained VAE from its float32 ONNX model, on labelled test images.

For a trained ``models/<site>/vae/model.pt`` it quantises ``model.onnx`` as the train stage does
(``terrainrisk.learn.export.export_onnx_int8``; ranges from ``--frames`` frames evenly spaced over
the site's labels-stage images, i.e. its training images; the stage itself uses the training
split only), into ``--out`` beside copies of model.pt and model.onnx (the model folder is not
touched). Then, over every image of each ``--testset``, both ``RiskPredictor``s (onnx and onnx-int8)
give risk maps at the image's size, and the bench prints per test set: the largest and mean
absolute risk difference over all pixels, the Spearman correlation of the two risks over the
pixels (a random 10^6 of them), the share of pixels on the same side of the model's threshold, and
the AUROC of each (vegetation positive, ground negative, pixels of other classes left out), plus
both predictors' frames/s on these images (interleaved, same run).

Usage (a clone where the pipeline ran)::

    .venv/bin/python bench/bench_int8_accuracy.py --model models/arroyo/vae/model.pt \\
        --labels data/labels/arroyo --testset data/testsets/arroyo --testset data/testsets/mojave \\
        --out /tmp/int8_arroyo
"""

from __future__ import annotations

import argparse
import logging
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import describe  # noqa: E402

from terrainrisk.eval.testsets import GROUND, VEGETATION, open_testset, read_sample  # noqa: E402
from terrainrisk.learn.dataset import load_site_frames, read_rgb  # noqa: E402
from terrainrisk.learn.export import export_onnx_int8  # noqa: E402
from terrainrisk.learn.predict import RiskPredictor  # noqa: E402


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    ra = np.empty(a.size)
    ra[np.argsort(a, kind="stable")] = np.arange(a.size)
    rb = np.empty(b.size)
    rb[np.argsort(b, kind="stable")] = np.arange(b.size)
    return float(np.corrcoef(ra, rb)[0, 1])


def write_int8(model_pt: Path, labels: Path, out: Path, frames: int) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    for name in ("model.pt", "model.onnx"):
        shutil.copyfile(model_pt.with_name(name), out / name)
    pred = RiskPredictor.from_file(out / "model.pt", backend="onnx")
    data = load_site_frames(labels, "bench", 0.0).frames
    picks = np.unique(np.linspace(0, len(data) - 1, min(frames, len(data))).round().astype(int))
    imgs = np.stack([read_rgb(data["image_path"].iloc[int(i)]) for i in picks])
    x = pred._prepare(imgs)  # the model's input, as predict (and training) resize it
    t0 = time.perf_counter()
    diff = export_onnx_int8(out / "model.onnx", out / "model_int8.onnx", x, check=x[::4])
    print(
        f"quantised {model_pt} from {len(picks)} of {len(data)} frames of {labels} in "
        f"{time.perf_counter() - t0:.1f} s; on every 4th of them: mean |diff| of the raw error "
        f"{diff['mean_rel_diff']:.4f} of its mean, max {diff['max_abs_diff']:.2g}"
    )
    return diff


def compare(out: Path, testset: Path, rng: np.random.Generator) -> None:
    preds = {b: RiskPredictor.from_file(out / "model.pt", backend=b) for b in ("onnx", "onnx-int8")}
    thr = preds["onnx"].threshold
    ts = open_testset(testset)
    lut = ts.class_map.lut()
    dmax, dsum, n_px, same = 0.0, 0.0, 0, 0
    risks: dict[str, list[np.ndarray]] = {b: [] for b in preds}
    every: dict[str, list[np.ndarray]] = {b: [] for b in preds}
    ys: list[np.ndarray] = []
    secs = dict.fromkeys(preds, 0.0)
    for k, sample in enumerate(ts.samples):
        img, label, _ = read_sample(sample, label_resize=True)
        r = {}
        for b in preds if k % 2 == 0 else list(preds)[::-1]:  # alternate the order
            t0 = time.perf_counter()
            r[b] = preds[b].predict(img)
            secs[b] += time.perf_counter() - t0
        d = np.abs(r["onnx-int8"].astype(np.float64) - r["onnx"])
        dmax, dsum, n_px = max(dmax, float(d.max())), dsum + float(d.sum()), n_px + d.size
        same += int(((r["onnx-int8"] > thr) == (r["onnx"] > thr)).sum())
        group = lut[label]
        if r["onnx"].shape != label.shape:
            import cv2

            r = {b: cv2.resize(v, label.shape[::-1], interpolation=cv2.INTER_LINEAR)
                 for b, v in r.items()}  # fmt: skip
        keep = (group == GROUND) | (group == VEGETATION)
        ys.append(group[keep] == VEGETATION)
        for b, v in r.items():
            risks[b].append(v[keep])
            every[b].append(v.ravel())
    from sklearn.metrics import roc_auc_score

    y = np.concatenate(ys)
    auc = {b: roc_auc_score(y, np.concatenate(v)) for b, v in risks.items()}
    a, b = (np.concatenate(every[k]) for k in ("onnx", "onnx-int8"))
    sub = rng.choice(a.size, min(a.size, 1_000_000), replace=False)
    n = len(ts.samples)
    print(
        f"  {testset}: {n} images, {y.size} ground/vegetation pixels | risk |int8 - fp32| max "
        f"{dmax:.4f}, mean {dsum / n_px:.5f} | Spearman {spearman(a[sub], b[sub]):.5f} | same side "
        f"of the threshold {thr:.3f}: {100 * same / n_px:.2f} % | AUROC fp32 {auc['onnx']:.4f}, "
        f"int8 {auc['onnx-int8']:.4f} (diff {auc['onnx-int8'] - auc['onnx']:+.4f}) | frames/s "
        f"fp32 {n / secs['onnx']:.1f}, int8 {n / secs['onnx-int8']:.1f} (ratio "
        f"{secs['onnx'] / secs['onnx-int8']:.2f})"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True, type=Path, help="models/<site>/vae/model.pt")
    ap.add_argument("--labels", required=True, type=Path, help="data/labels/<site> (calibration)")
    ap.add_argument("--testset", required=True, type=Path, action="append")
    ap.add_argument("--out", required=True, type=Path, help="scratch folder for the model copies")
    ap.add_argument("--frames", type=int, default=32, help="calibration frames (train default)")
    a = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    print(describe())
    print("load average " + ", ".join(f"{x:.1f}" for x in os.getloadavg()))
    write_int8(a.model, a.labels, a.out, a.frames)
    rng = np.random.default_rng(0)
    for t in a.testset:
        compare(a.out, t, rng)


if __name__ == "__main__":
    main()
