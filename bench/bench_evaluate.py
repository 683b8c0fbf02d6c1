"""Evaluation throughput (megapixels of label per second) and peak memory.

Builds a synthetic test set (default 1000 images of 960 x 594: smooth random images, blocky random
labels of ground / vegetation / sky, shadow masks) in a temporary folder, then evaluates it in a
fresh subprocess per configuration, so that each peak RSS is that run's own:

- ``metrics``: a zero-cost scorer (error = image intensity at 96 x 160): reading, resizing,
  binning and counting only;
- ``model``: a randomly initialised ResNet18 VAE through ``terrainrisk.learn.risk`` at the default
  model input size, on ``--device`` (cpu, or cuda where available).

Also runs a tenth of the images to show that memory does not grow with the number of pixels.

    .venv/bin/python bench/bench_evaluate.py [--images 1000] [--device cpu] [--input-size 96 160]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import yaml

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "src"), str(ROOT)]


def make_set(root: Path, n: int, h: int, w: int, seed: int = 0) -> None:
    from terrainrisk.core.ontology import to_classes_yaml

    rng = np.random.default_rng(seed)
    for sub in ("images", "labels", "shadow"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    rows = []
    for k in range(n):
        small = rng.integers(0, 256, (h // 32 + 1, w // 32 + 1, 3), dtype=np.uint8)
        img = cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
        lab_small = rng.choice(np.array([0, 1, 3, 5, 7], np.uint8), (h // 40 + 1, w // 40 + 1))
        lab = cv2.resize(lab_small, (w, h), interpolation=cv2.INTER_NEAREST)
        sh = ((rng.random((h // 60 + 1, w // 60 + 1)) < 0.1) * 255).astype(np.uint8)
        sh = cv2.resize(sh, (w, h), interpolation=cv2.INTER_NEAREST) * np.isin(lab, [1, 3])
        name = f"{k:05d}"
        cv2.imwrite(str(root / "images" / f"{name}.jpg"), img, [cv2.IMWRITE_JPEG_QUALITY, 90])
        cv2.imwrite(str(root / "labels" / f"{name}.png"), lab)
        cv2.imwrite(str(root / "shadow" / f"{name}.png"), sh.astype(np.uint8))
        rows.append(
            {
                "image_file": f"images/{name}.jpg",
                "label_file": f"labels/{name}.png",
                "shadow_file": f"shadow/{name}.png",
            }
        )
    pd.DataFrame(rows).to_parquet(root / "index.parquet")
    (root / "classes.yaml").write_text(yaml.safe_dump(to_classes_yaml()))


class IntensityScorer:
    calibration = {"scale": 1.0, "threshold": 0.5}

    def __init__(self, size: tuple[int, int]) -> None:
        self.size = size

    def _r(self, images: np.ndarray) -> np.ndarray:
        return np.stack(
            [cv2.resize(i, self.size[::-1], interpolation=cv2.INTER_AREA) for i in images]
        )

    def error_maps(self, images: np.ndarray) -> np.ndarray:
        return (self._r(images).mean(-1) / 255.0).astype(np.float32)

    def reconstruct(self, images: np.ndarray) -> np.ndarray:
        return self._r(images).astype(np.float32) / 255.0

    def calibrated(self, raw: np.ndarray) -> np.ndarray:
        return np.clip(raw, 0, 1)


def worker(args: argparse.Namespace) -> None:
    import torch

    from terrainrisk.eval.evaluation import EvalOptions, ModelScorer, evaluate, metrics
    from terrainrisk.eval.testsets import open_testset

    size = tuple(args.input_size)
    if args.mode == "model":
        from terrainrisk.learn import risk
        from terrainrisk.learn.model import ModelConfig, TerrainVAE, arch_dict

        torch.manual_seed(0)
        cfg = ModelConfig(backbone=args.backbone)
        net = TerrainVAE(cfg, size)
        tmp = Path(args.set) / "model.pt"
        torch.save(
            {
                "format": risk.MODEL_FORMAT,
                "format_version": risk.MODEL_FORMAT_VERSION,
                "arch": arch_dict(cfg, size),
                "state_dict": net.state_dict(),
                "normalization": {
                    "mean": net.mean.flatten().tolist(),
                    "std": net.std.flatten().tolist(),
                },
                "calibration": risk.calibrate(np.linspace(0, 0.05, 1000), [50, 95, 99]),
                "site": "bench",
            },
            tmp,
        )
        scorer = ModelScorer(risk.load_model(tmp, device=args.device), batch_size=args.batch_size)
    else:
        scorer = IntensityScorer(size)
    ts = open_testset(args.set)
    opts = EvalOptions(batch_size=args.batch_size, max_images=args.limit, n_samples=0)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    if args.device.startswith("cuda"):
        torch.cuda.reset_peak_memory_stats()
    t0 = time.perf_counter()
    res = evaluate(ts, scorer, opts)
    dt = time.perf_counter() - t0
    m = metrics(res, scorer, {}, {})
    out = {
        "images": res.n_images,
        "seconds": dt,
        "mpix": sum(res.group_pixels.values()) / 1e6,
        "rss_before_mib": rss0 / 1024,
        "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "auroc": m["auroc"],
        "gpu_peak_mib": torch.cuda.max_memory_allocated() / 2**20
        if args.device.startswith("cuda")
        else None,
    }
    print("RESULT " + json.dumps(out))


def run_worker(base: list[str], mode: str, limit: int) -> dict:
    cmd = [sys.executable, __file__, "--worker", "--mode", mode, "--limit", str(limit), *base]
    env = {**os.environ, "TQDM_DISABLE": "1"}
    p = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    line = next((ln for ln in p.stdout.splitlines() if ln.startswith("RESULT ")), None)
    if line is None:
        raise SystemExit(f"worker failed:\n{p.stderr[-3000:]}")
    return json.loads(line[7:])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=int, default=1000)
    ap.add_argument("--height", type=int, default=594)
    ap.add_argument("--width", type=int, default=960)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--backbone", default="resnet18")
    ap.add_argument("--input-size", type=int, nargs=2, default=[96, 160])
    ap.add_argument("--batch-size", type=int, default=8)
    ap.add_argument("--modes", nargs="+", default=["metrics", "model"])
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--mode", default="metrics", help=argparse.SUPPRESS)
    ap.add_argument("--limit", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--set", default="", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        worker(args)
        return
    import torch

    print(
        f"machine: {platform.platform()}, {platform.processor() or platform.machine()}, {os.cpu_count()} cores"
    )
    print(
        f"python {platform.python_version()}, torch {torch.__version__}, threads {torch.get_num_threads()}"
    )
    if args.device.startswith("cuda"):
        print(f"gpu: {torch.cuda.get_device_name(0)}")
    with tempfile.TemporaryDirectory(prefix="bench_eval_") as tmp:
        t0 = time.perf_counter()
        make_set(Path(tmp), args.images, args.height, args.width)
        print(
            f"test set: {args.images} images {args.width}x{args.height} built in {time.perf_counter() - t0:.1f} s"
        )
        base = [
            "--set", tmp, "--device", args.device, "--backbone", args.backbone,
            "--batch-size", str(args.batch_size), "--input-size", *map(str, args.input_size),
        ]  # fmt: skip
        for mode in args.modes:
            for limit in (max(1, args.images // 10), args.images):
                r = run_worker(base, mode, limit)
                label = (
                    mode
                    if mode == "metrics"
                    else f"model {args.backbone} {args.input_size[0]}x{args.input_size[1]} {args.device}"
                )
                gpu = (
                    f", GPU peak {r['gpu_peak_mib']:.0f} MiB"
                    if r["gpu_peak_mib"] is not None
                    else ""
                )
                print(
                    f"{label:>32}: {r['images']:5d} images in {r['seconds']:7.1f} s = "
                    f"{r['images'] / r['seconds']:6.1f} img/s, {r['mpix'] / r['seconds']:6.1f} MP/s; "
                    f"peak RSS {r['peak_rss_mib']:.0f} MiB (before evaluating {r['rss_before_mib']:.0f}){gpu}"
                )


if __name__ == "__main__":
    main()
