"""The density model's per-pixel work, this tree against another git revision, in one run.

Times ``PixelFeatures`` and ``DensityModel.nll`` (features, standardisation and the mixture's
terms) on a batch of random images at the model's input size, and the error map of one image
through each model exported to ONNX (onnxruntime, as ``terrainrisk predict --backend onnx``
runs it), with this tree's
``terrainrisk/learn/density.py`` and with the one of ``--rev`` (read from git, loaded beside this
tree's package), alternately, best of ``--repeats``; and checks that both give the same numbers
to the bit. Both models get the same random mixture (the default's 6 components) and the hood of
``params.yaml``, so that the hood's masked statistics are timed too.

    .venv/bin/python bench/bench_density_inference.py --rev HEAD~1 [--batch 8] [--repeats 5]
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch
from omegaconf import OmegaConf

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(Path(__file__).parent), str(ROOT / "src")]

from _machine import describe  # noqa: E402

MODULE = "src/terrainrisk/learn/density.py"


def load(path: Path, name: str):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def best_ms(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times) * 1e3


class _ErrorMap(torch.nn.Module):
    def __init__(self, model: torch.nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.model.inference(x)[1]


def onnx_session(model: torch.nn.Module, example: torch.Tensor, path: Path):
    """The model's error map exported to ONNX (opset 17, dynamic batch), as an onnxruntime
    session on CPU."""
    import warnings

    import onnxruntime as ort

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(_ErrorMap(model), (example,), str(path), input_names=["image"],
                          output_names=["error"], dynamic_axes={"image": {0: "n"}, "error": {0: "n"}},
                          opset_version=17, dynamo=False)  # fmt: skip
    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rev", required=True, help="git revision of this repository to compare with")
    ap.add_argument("--batch", type=int, default=8, help="images per call (evaluate's batch)")
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args()
    params = OmegaConf.load(ROOT / "params.yaml")
    model_cfg = params.model.density
    size = tuple(model_cfg.input_size)
    hood = OmegaConf.to_container(params.sensors.camera.hood_polygon)
    with tempfile.TemporaryDirectory(prefix="bench_density_") as tmp:
        old_file = Path(tmp) / "density_ref.py"
        old_file.write_text(subprocess.run(["git", "show", f"{a.rev}:{MODULE}"], cwd=ROOT,
                                           check=True, capture_output=True, text=True).stdout)  # fmt: skip
        modules = {"reference": load(old_file, "density_ref"), "this tree": load(ROOT / MODULE, "density_new")}  # fmt: skip
    print(describe())
    print(f"features {list(model_cfg.features)}, {model_cfg.components} components, "
          f"{a.batch} images at {size[0]}x{size[1]}, reference {a.rev}")  # fmt: skip
    g = torch.Generator().manual_seed(0)
    x = torch.rand(a.batch, 3, *size, generator=g)
    d, k = len(model_cfg.features), int(model_cfg.components)
    means = torch.randn(k, d, generator=g)
    root = torch.randn(k, d, d, generator=g) * 0.3 + torch.eye(d)
    chol = torch.linalg.cholesky(root @ root.transpose(1, 2))
    models, outs = {}, {}
    for key, mod in modules.items():
        m = mod.DensityModel(list(model_cfg.features), k, size, hood)
        m.means.copy_(means)
        m.prec_chol.copy_(chol)
        models[key] = m.eval()
    times = {key: {"features": float("inf"), "nll": float("inf")} for key in models}
    with torch.no_grad():
        for key, m in models.items():
            outs[key] = (m.featurize(x), m.nll(x))
        for _ in range(2):  # alternating, so that a change in the machine's speed hits both
            for key, m in models.items():
                t = times[key]
                t["features"] = min(t["features"], best_ms(lambda m=m: m.featurize(x), a.repeats))
                t["nll"] = min(t["nll"], best_ms(lambda m=m: m.nll(x), a.repeats))
    same = all(torch.equal(p, q) for p, q in zip(outs["reference"], outs["this tree"], strict=True))
    onnx_out = {}
    with tempfile.TemporaryDirectory(prefix="bench_density_onnx_") as tmp:
        sessions = {key: onnx_session(m, x[:2], Path(tmp) / f"{i}.onnx") for i, (key, m) in enumerate(models.items())}  # fmt: skip
        one = x[:1].numpy()
        for key, sess in sessions.items():
            onnx_out[key] = sess.run(None, {"image": one})[0]
            times[key]["onnx"] = float("inf")
        for _ in range(2):
            for key, sess in sessions.items():
                ms = best_ms(lambda sess=sess: sess.run(None, {"image": one}), a.repeats)
                times[key]["onnx"] = min(times[key]["onnx"], ms)
    same_onnx = bool((onnx_out["reference"] == onnx_out["this tree"]).all())
    print("| what | reference (ms) | this tree (ms) | ratio |\n|---|---|---|---|")
    for what in ("features", "nll", "onnx"):
        ref, new = times["reference"][what], times["this tree"][what]
        print(f"| {what} | {ref:.1f} | {new:.1f} | {ref / new:.2f} |")
    print(f"outputs: eager {'identical' if same else 'DIFFER'}, "
          f"ONNX (one image) {'identical' if same_onnx else 'DIFFER'}")  # fmt: skip


if __name__ == "__main__":
    main()
