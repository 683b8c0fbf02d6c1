"""Exported inference models: TorchScript (``model.ts``) and ONNX (``model.onnx``).

Both take one input ``image``: float32 (N, 3, H, W), RGB in [0, 1] at the model's input size
(normalisation is inside), N free. Both give two outputs: ``reconstruction`` float32 (N, 3, H, W)
in [0, 1] and ``error`` float32 (N, H, W), the per-pixel squared error averaged over channels (the
raw error of :func:`terrainrisk.learn.risk.error_maps`; map it to risk with the calibration in model.pt).
Each export is checked against the eager model before it is kept.
"""

from __future__ import annotations

import logging
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from terrainrisk.core.atomic import atomic_path
from terrainrisk.core.errors import TerrainRiskError

log = logging.getLogger(__name__)


class ExportError(TerrainRiskError):
    """An exported model does not reproduce the eager model."""


class InferenceModule(nn.Module):
    """image (N, 3, H, W) in [0, 1] -> (reconstruction (N, 3, H, W), error (N, H, W))."""

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.model.inference(image)


def _example(model: nn.Module, n: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.rand(n, 3, *model.input_size, generator=g)


def _eager(model: nn.Module, x: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    with torch.no_grad():
        r, e = InferenceModule(model).eval()(x)
    return r.numpy(), e.numpy()


def _compare(
    name: str, got: list[np.ndarray], want: tuple[np.ndarray, np.ndarray], tol: float
) -> float:
    diff = max(float(np.abs(g - w).max()) for g, w in zip(got, want, strict=True))
    if not diff <= tol:
        raise ExportError(
            f"{name}: exported output differs from the eager model by {diff:g} (> {tol:g})"
        )
    return diff


def export_torchscript(
    model: nn.Module, path: str | Path, check: torch.Tensor | None = None, tol: float = 1e-4
) -> float:
    """Trace the inference module to TorchScript, check it on ``check`` (default: random images,
    another batch size than the trace), save atomically; return the largest difference."""
    model = model.cpu().eval()
    module = InferenceModule(model).eval()
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # torch.jit deprecation notices
        traced = torch.jit.trace(module, _example(model, 2), check_trace=False)
    x = check if check is not None else _example(model, 3, seed=1)
    with torch.no_grad():
        got = [t.numpy() for t in traced(x)]
    diff = _compare(f"TorchScript {path}", got, _eager(model, x), tol)
    with atomic_path(path) as tmp:
        traced.save(str(tmp))
    log.info("wrote %s (TorchScript, max |diff| to eager %.2g)", path, diff)
    return diff


def export_onnx(
    model: nn.Module,
    path: str | Path,
    check: torch.Tensor | None = None,
    tol: float = 1e-4,
    opset: int = 17,
) -> float:
    """Export the inference module to ONNX (dynamic batch), run it with onnxruntime on ``check``,
    compare with eager, save atomically; return the largest difference."""
    import onnx
    import onnxruntime as ort

    model = model.cpu().eval()
    module = InferenceModule(model).eval()
    x = check if check is not None else _example(model, 3, seed=1)
    with atomic_path(path) as tmp:
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            torch.onnx.export(
                module,
                (_example(model, 2),),
                str(tmp),
                dynamo=False,  # the TorchScript-based exporter: no onnxscript dependency
                input_names=["image"],
                output_names=["reconstruction", "error"],
                dynamic_axes={"image": {0: "n"}, "reconstruction": {0: "n"}, "error": {0: "n"}},
                opset_version=opset,
            )
        onnx.checker.check_model(str(tmp))
        sess = ort.InferenceSession(str(tmp), providers=["CPUExecutionProvider"])
        got = sess.run(None, {"image": x.numpy()})
        diff = _compare(f"ONNX {path}", got, _eager(model, x), tol)
    log.info("wrote %s (ONNX opset %d, max |diff| to eager %.2g)", path, opset, diff)
    return diff
