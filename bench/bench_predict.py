"""Frames per second of inference with a trained-model file: RiskPredictor.predict alone, and the
end-to-end ``terrainrisk predict`` on a bag (read + decode + infer + write maps, overlays, video).

The model is the default architecture (ResNet18 encoder, bottleneck 256, decoder 256-128-64-32-16)
at 224x224, randomly initialised (throughput does not depend on the weights), written as the train
stage writes it: model.pt (with a label-free calibration from its own errors), model.ts,
model.onnx and model_int8.onnx through terrainrisk.learn.export (the int8 ranges from random frames:
right for speed, not for accuracy; bench/bench_int8_accuracy.py measures that on trained models).
Backends eager / torchscript / onnx / onnx-int8, batch 1 and 4, on CPU and, when available, CUDA
(onnx on CUDA only with onnxruntime's CUDAExecutionProvider; onnx-int8 CPU only).

Then ``onnx-int8 vs onnx``: both predictors timed in alternating blocks in this one run (so a
busy machine slows both alike), on 224x224 frames and on 480x297 camera frames (resize in and
out included), with their ratio; and where predict's own work around the model goes (resize,
scaling, risk mapping, resize back). ``--ort-options`` also times onnxruntime session options
against the default, the same way.

Usage: python bench/bench_predict.py [--seconds 3] [--bag-frames 40] [--threads N] [--skip-e2e]
       [--ort-options]
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).parent))
sys.path.insert(0, str(ROOT / "tests"))
from _machine import describe  # noqa: E402
from tinybags import DriveSpec, write_drive  # noqa: E402

from terrainrisk import cli  # noqa: E402
from terrainrisk.learn.export import (  # noqa: E402
    export_onnx,
    export_onnx_int8,
    export_torchscript,
)
from terrainrisk.learn.model import ModelConfig, TerrainVAE, arch_dict  # noqa: E402
from terrainrisk.learn.predict import RiskPredictor, _risk32  # noqa: E402
from terrainrisk.learn.risk import (  # noqa: E402
    MODEL_FORMAT,
    MODEL_FORMAT_VERSION,
    calibrate,
    risk_from_error,
)

SIZE = (224, 224)
BACKENDS = ("eager", "torchscript", "onnx", "onnx-int8")
CAMERA = (297, 480)  # the simulated camera's frames (H, W)


def write_model(out: Path) -> Path:
    """A random ResNet18-256 at 224x224 as model.pt / model.ts / model.onnx / model_int8.onnx."""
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
    calib = np.random.default_rng(2).integers(0, 256, (8, 3, *SIZE)).astype(np.float32) / 255
    export_onnx_int8(out / "model.onnx", out / "model_int8.onnx", calib)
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


def _load() -> str:
    return ", ".join(f"{x:.1f}" for x in os.getloadavg())


def interleaved(fns: dict, seconds: float, block: int) -> dict[str, float]:
    """Seconds per call of each function, timed in alternating blocks of ``block`` calls until
    ``seconds`` have passed (each function warmed up first). The order rotates every round, so
    that no function always follows the same one (onnxruntime's idle threads spin-wait a little
    after a call, taking CPU from whatever runs next)."""
    for f in fns.values():
        for _ in range(3):
            f()
    total = dict.fromkeys(fns, 0.0)
    keys = list(fns)
    calls = 0
    t_end = time.perf_counter() + seconds
    while time.perf_counter() < t_end or calls == 0:
        r = calls // block
        for k in keys[r % len(keys) :] + keys[: r % len(keys)]:
            f = fns[k]
            t0 = time.perf_counter()
            for _ in range(block):
                f()
            total[k] += time.perf_counter() - t0
        calls += block
    return {k: v / calls for k, v in total.items()}


def bench_int8(model_pt: Path, seconds: float, threads: int | None) -> None:
    """onnx-int8 against onnx in one run, and predict's work around the model."""
    print(f"onnx-int8 vs onnx, interleaved in this run (load average {_load()} before):")
    preds = {
        b: RiskPredictor.from_file(model_pt, b, threads=threads) for b in ("onnx", "onnx-int8")
    }
    rng = np.random.default_rng(0)
    for size in (SIZE, CAMERA):
        for batch in (1, 4):
            imgs = rng.integers(0, 256, (batch, *size, 3), dtype=np.uint8)
            x = imgs if batch > 1 else imgs[0]
            t = interleaved({b: (lambda p=p, x=x: p.predict(x)) for b, p in preds.items()}, seconds,
                            block=max(1, 8 // batch))  # fmt: skip
            fp, q = (batch / t[b] for b in ("onnx", "onnx-int8"))
            print(
                f"  {size[1]}x{size[0]} uint8 -> risk, batch {batch}: onnx {fp:6.1f} frames/s | "
                f"onnx-int8 {q:6.1f} frames/s | ratio {q / fp:.2f}"
            )
    # predict's own work at the camera size (model input 224x224): everything but the model
    pred = preds["onnx-int8"]
    imgs = rng.integers(0, 256, (4, *CAMERA, 3), dtype=np.uint8)
    x = pred._prepare(imgs)
    err = pred._run_error(x)
    t = interleaved(
        {
            "predict": lambda: pred.predict(imgs),
            "model": lambda: pred._run_error(x),
            "prepare": lambda: pred._prepare(imgs),
            "risk": lambda: _risk32(err, pred.calibration),
            "risk_float64": lambda: risk_from_error(err, pred.calibration),
            "back": lambda: [
                cv2.resize(r, CAMERA[::-1], interpolation=cv2.INTER_LINEAR) for r in err
            ],
        },
        seconds,
        block=2,
    )
    ms = {k: v * 1e3 / 4 for k, v in t.items()}
    around = ms["predict"] - ms["model"]
    print(
        f"  onnx-int8 predict at {CAMERA[1]}x{CAMERA[0]}, batch 4: {ms['predict']:.1f} ms/frame = "
        f"model {ms['model']:.1f} + around it {around:.1f} ({100 * around / ms['predict']:.0f} %: "
        f"resize in + scale {ms['prepare']:.2f}, risk mapping {ms['risk']:.2f} (float64, before: "
        f"{ms['risk_float64']:.2f}), resize back {ms['back']:.2f})"
    )
    print(f"  load average {_load()} after")


def bench_ort_options(model_pt: Path, seconds: float) -> None:
    """onnxruntime session options on model.onnx, each against the default in one run."""
    import onnxruntime as ort

    def session(**kw):
        o = ort.SessionOptions()
        o.intra_op_num_threads = kw.get("threads", os.cpu_count() or 1)
        o.graph_optimization_level = kw.get("level", ort.GraphOptimizationLevel.ORT_ENABLE_ALL)
        o.execution_mode = kw.get("mode", ort.ExecutionMode.ORT_SEQUENTIAL)
        if "spin" in kw:
            o.add_session_config_entry("session.intra_op.allow_spinning", kw["spin"])
        return ort.InferenceSession(str(model_pt.with_suffix(".onnx")), o,
                                    providers=["CPUExecutionProvider"])  # fmt: skip

    cores = os.cpu_count() or 1
    variants = {
        f"default (all graph optimisations, sequential, {cores} threads)": {},
        "graph optimisation: extended": {"level": ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED},
        "graph optimisation: basic": {"level": ort.GraphOptimizationLevel.ORT_ENABLE_BASIC},
        "execution mode: parallel": {"mode": ort.ExecutionMode.ORT_PARALLEL},
        "intra-op threads: 1": {"threads": 1},
        "no spin-waiting of idle threads": {"spin": "0"},
    }
    x = np.random.default_rng(0).random((1, 3, *SIZE), dtype=np.float32)
    sessions = {k: session(**kw) for k, kw in variants.items()}
    t = interleaved({k: (lambda s=s: s.run(["error"], {"image": x})) for k, s in sessions.items()},
                    seconds * len(variants), block=12)  # fmt: skip
    ref = t[next(iter(t))]
    print(f"onnxruntime session options, model.onnx 224x224 batch 1, interleaved (load {_load()}):")
    for k, v in t.items():
        print(f"  {k:55s} {1 / v:6.1f} frames/s  ratio to default {ref / v:.2f}")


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
    ap.add_argument("--ort-options", action="store_true", help="also time session options")
    a = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    if a.threads:
        torch.set_num_threads(a.threads)
    print(describe())
    import onnxruntime as ort

    print(f"load average {_load()} (other work on this machine slows every figure)")
    print(f"inference threads: {a.threads or 'library defaults'}")
    print(
        f"torch {torch.__version__} | onnxruntime {ort.__version__} {ort.get_available_providers()}"
    )
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        model_pt = write_model(tmp)
        bench_predict(model_pt, a.seconds, a.threads)
        bench_int8(model_pt, 2 * a.seconds, a.threads)
        if a.ort_options:
            bench_ort_options(model_pt, a.seconds)
        if not a.skip_e2e:
            bench_e2e(model_pt, tmp, a.bag_frames, a.threads)


if __name__ == "__main__":
    main()
