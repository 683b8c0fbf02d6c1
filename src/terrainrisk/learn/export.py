"""Exported inference models: TorchScript (``model.ts``), ONNX (``model.onnx``) and an int8 ONNX
(``model_int8.onnx``, :func:`export_onnx_int8`).

All take one input ``image``: float32 (N, 3, H, W), RGB in [0, 1] at the model's input size
(normalisation is inside), N free. Both give two outputs: ``reconstruction`` float32 (N, 3, H, W)
in [0, 1] and ``error`` float32 (N, H, W), the per-pixel squared error averaged over channels (the
raw error of :func:`terrainrisk.learn.risk.error_maps`; map it to risk with the calibration in model.pt).
Each export is checked against the eager model before it is kept (the int8 one against the float32
ONNX model, to a looser, relative bound).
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


# What the int8 model quantises (QDQ): the encoder and decoder convolutions and the ops between
# them. The decoder's output convolution (pre-sigmoid: an 8-bit step there moves the
# reconstruction by up to ~1 %, a large share of a typical error of ~3 %) and the error tail
# (sigmoid, difference, square, channel mean) stay float32.
INT8_OP_TYPES = (
    "Conv", "Gemm", "Relu", "MaxPool", "Resize", "Add", "GlobalAveragePool", "Flatten", "Reshape",
)  # fmt: skip
# Largest mean |int8 error - float32 error| / mean float32 error accepted on the check images.
# Measured: 0.005-0.009 on the trained ResNet18 VAEs of the default, ~0.03 on briefly fitted
# tiny ones; 0.14-0.7 with ranges from black, grey or noise frames (broken calibrations).
INT8_REL_TOL = 0.1


def _output_conv(model) -> str:
    """Name of the Conv that produces the reconstruction (through at most one activation)."""
    producer = {o: n for n in model.graph.node for o in n.output}
    node = producer.get("reconstruction")
    for _ in range(2):
        if node is None:
            break
        if node.op_type == "Conv":
            return node.name
        node = producer.get(node.input[0])
    raise ExportError("ONNX model: no Conv found right before the 'reconstruction' output")


def int8_difference(fp32: np.ndarray, int8: np.ndarray) -> dict[str, float]:
    """How far int8 raw error maps are from float32 ones: max |diff| and mean |diff| / mean."""
    d = np.abs(np.asarray(int8, np.float64) - np.asarray(fp32, np.float64))
    return {
        "max_abs_diff": float(d.max()),
        "mean_rel_diff": float(d.mean() / max(float(np.abs(fp32).mean()), 1e-12)),
    }


def export_onnx_int8(
    onnx_path: str | Path,
    path: str | Path,
    calibration: np.ndarray,
    check: np.ndarray | None = None,
    rel_tol: float = INT8_REL_TOL,
) -> dict[str, float]:
    """Static int8 quantisation of an exported ``model.onnx`` (onnxruntime QDQ: uint8 activations,
    int8 per-channel weights, min/max ranges), saved atomically to ``path``.

    Args:
        calibration: float32 (N, 3, H, W) images in [0, 1] at the model's input size, as predict
            feeds them (the train stage passes training frames): the activation ranges come
            from these, so they should look like the camera's images.
        check: images to compare int8 and float32 error maps on (default: the calibration images).
        rel_tol: largest mean |int8 - float32| / mean float32 raw error accepted.

    Returns:
        :func:`int8_difference` of the error maps on ``check``.

    Raises:
        ExportError: the int8 model's error maps differ from the float32 model's by more than
            ``rel_tol``, or the graph has no output convolution to keep in float32.
    """
    import tempfile

    import onnx
    import onnxruntime as ort
    from onnxruntime.quantization import (
        CalibrationDataReader,
        CalibrationMethod,
        QuantFormat,
        QuantType,
        quantize_static,
    )
    from onnxruntime.quantization.shape_inference import quant_pre_process

    calibration = np.ascontiguousarray(calibration, dtype=np.float32)
    if calibration.ndim != 4 or calibration.shape[1] != 3 or len(calibration) == 0:
        raise ValueError(f"calibration: expected (N, 3, H, W) images, got {calibration.shape}")
    check = calibration if check is None else np.ascontiguousarray(check, dtype=np.float32)

    class _Images(CalibrationDataReader):
        def __init__(self) -> None:
            self._it = iter([{"image": x[None]} for x in calibration])

        def get_next(self):
            return next(self._it, None)

    with tempfile.TemporaryDirectory(prefix="terrainrisk-int8-") as d:
        pre = Path(d) / "pre.onnx"
        # shape inference and onnxruntime's basic graph optimisations (the recommended input)
        quant_pre_process(str(onnx_path), str(pre), skip_symbolic_shape=True)
        head = _output_conv(onnx.load(str(pre)))
        with atomic_path(path) as tmp, warnings.catch_warnings():
            warnings.simplefilter("ignore")
            quantize_static(
                str(pre),
                str(tmp),
                _Images(),
                quant_format=QuantFormat.QDQ,
                activation_type=QuantType.QUInt8,
                weight_type=QuantType.QInt8,
                per_channel=True,
                op_types_to_quantize=list(INT8_OP_TYPES),
                nodes_to_exclude=[head],
                calibrate_method=CalibrationMethod.MinMax,
            )
            opts = ort.SessionOptions()
            opts.log_severity_level = 3
            sessions = [
                ort.InferenceSession(str(p), opts, providers=["CPUExecutionProvider"])
                for p in (onnx_path, tmp)
            ]
            want, got = (s.run(["error"], {"image": check})[0] for s in sessions)
            diff = int8_difference(want, got)
            if not diff["mean_rel_diff"] <= rel_tol:
                raise ExportError(
                    f"int8 ONNX {path}: error maps differ from the float32 model by "
                    f"{diff['mean_rel_diff']:.3g} of their mean (> {rel_tol:g}); calibration "
                    "images unlike the check images? (train.export_onnx_int8: false skips it)"
                )
    log.info("wrote %s (int8 QDQ from %d images, mean |diff| to float32 %.2g of the error)",
             path, len(calibration), diff["mean_rel_diff"])  # fmt: skip
    return diff
