"""Frames per second of inference with a trained-model file: RiskPredictor.predict alone, and the
end-to-end ``terrainrisk predict`` on a bag (read + decode + infer + write maps, overlays, video).

The model is the default architecture (ResNet18 encoder, bottleneck 256, decoder 256-128-64-32-16)
at 224x224, randomly initialised (throughput does not depend on the weights), written as the train
stage writes it: model.pt (with a label-free calibration from its own errors), model.ts and
model.onnx through terrainrisk.learn.export. Backends eager / torchscript / onnx, batch 1 and 4, on CPU
and, when available, CUDA (onnx on CUDA only with onnxruntime's CUDAExecutionProvider).

Usage: python bench/bench_predict.py [--seconds 3] [--bag-frames 40] [--threads N] [--skip-e2e]
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).parent))
sys.path.insert(0, str(ROOT / "tests"))
from _machine import describe  # noqa: E402
from tinybags import DriveSpec, write_drive  # noqa: E402

from terrainrisk import cli  # noqa: E402
from terrainrisk.learn.export import export_onnx, export_torchscript  # noqa: E402
from terrainrisk.learn.model import ModelConfig, TerrainVAE, arch_dict  # noqa: E402
from terrainrisk.learn.predict import RiskPredictor  # noqa: E402
from terrainrisk.learn.risk import MODEL_FORMAT, MODEL_FORMAT_VERSION, calibrate  # noqa: E402

SIZE = (224, 224)
BACKENDS = ("eager", "torchscript", "onnx")


def write_model(out: Path) -> Path:
    """A random ResNet18-256 at 224x224 as model.pt / model.ts / model.onnx in ``out``."""
    torch.manual_seed(0)
    cfg = ModelConfig()
    model = TerrainVAE(cfg, SIZE).eval()
    x = torch.rand(2, 3, *SIZE, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        mu, _ = model.encode(x)
        err = ((model.decoder(mu) - x) ** 2).mean(1).numpy()
    cal = calibrate(err, [50.0, 90.0, 95.0, 99.0, 99.9], frames=len(x))
    export_torchscript(model, out / "model.ts", check=x)
    export_onnx(model, out / "model.onnx", check=x)
    obj = {
        "format": MODEL_FORMAT,
        "format_version": MODEL_FORMAT_VERSION,
        "arch": arch_dict(cfg, SIZE),
        "state_dict": model.state_dict(),
        "normalization": {
            "mean": model.mean.flatten().tolist(),
            "std": model.std.flatten().tolist(),
        },
        "calibration": cal,
        "site": "bench",
        "provenance": {},
        "train_summary": {},
    }
    torch.save(obj, out / "model.pt")
    return out / "model.pt"


def devices() -> list[str]:
    return ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


def bench_predict(model_pt: Path, seconds: float, threads: int | None) -> None:
    rng = np.random.default_rng(0)
    imgs = rng.integers(0, 256, (4, *SIZE, 3), dtype=np.uint8)
    for device in devices():
        for backend in BACKENDS:
            try:
                pred = RiskPredictor.from_file(model_pt, backend, device, threads=threads)
            except Exception as exc:  # e.g. onnx on CUDA without the CUDA provider
                print(f"predict {backend:11s} {device}: skipped ({exc})")
                continue
            for batch in (1, 4):
                x = imgs[:batch] if batch > 1 else imgs[0]
                for _ in range(3):  # warm-up (TorchScript profiling runs, cuDNN autotune)
                    pred.predict(x)
                n, t0 = 0, time.perf_counter()
                while time.perf_counter() - t0 < seconds:
                    pred.predict(x)
                    n += 1
                if device.startswith("cuda"):
                    torch.cuda.synchronize()
                dt = (time.perf_counter() - t0) / n
                print(
                    f"predict {backend:11s} {device} batch {batch}: {batch / dt:7.1f} frames/s "
                    f"({dt * 1e3 / batch:.1f} ms/frame, {n} calls, 224x224 uint8 -> risk)"
                )


def bench_e2e(model_pt: Path, tmp: Path, frames: int, threads: int | None) -> None:
    spec = DriveSpec(duration_s=frames / 10.0, width=480, height=297, noise=True)
    bag = write_drive(tmp / "drive.bag", spec)
    mb = bag.stat().st_size / 1e6
    for device in devices():
        for backend in BACKENDS:
            args = cli.build_parser().parse_args(
                ["predict", "--model", str(model_pt), "--bag", str(bag), "--out",
                 str(tmp / f"out_{backend}"), "--backend", backend, "--device", device,
                 *(["--threads", str(threads)] if threads else [])]
            )  # fmt: skip
            try:
                t0 = time.perf_counter()
                s = cli.predict_command(args)
                wall = time.perf_counter() - t0
            except Exception as exc:
                print(f"e2e {backend:11s} {device}: skipped ({exc})")
                continue
            print(
                f"e2e     {backend:11s} {device} batch 4: {s['frames_per_s']:7.1f} frames/s over "
                f"{s['frames']} frames of 480x297 JPEG ({mb:.1f} MB bag; read, decode, infer, write "
                f"PNG maps + JPEG overlays + MP4); {wall:.1f} s with model loading"
            )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0, help="per predict measurement")
    ap.add_argument("--bag-frames", type=int, default=40, help="camera frames in the e2e bag")
    ap.add_argument("--skip-e2e", action="store_true")
    ap.add_argument("--threads", type=int, help="CPU threads for torch and onnxruntime")
    a = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    if a.threads:
        torch.set_num_threads(a.threads)
    print(describe())
    import onnxruntime as ort

    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    print(f"load average {load} (other work on this machine slows every figure)")
    print(f"inference threads: {a.threads or 'library defaults'}")
    print(
        f"torch {torch.__version__} | onnxruntime {ort.__version__} {ort.get_available_providers()}"
    )
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        model_pt = write_model(tmp)
        bench_predict(model_pt, a.seconds, a.threads)
        if not a.skip_e2e:
            bench_e2e(model_pt, tmp, a.bag_frames, a.threads)


if __name__ == "__main__":
    main()
