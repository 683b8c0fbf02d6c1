"""Onboard use of a trained model: ``RiskPredictor.from_file(path).predict(image) -> risk``.

Risk is the per-pixel reconstruction error mapped to [0, 1] with the model's **label-free**
calibration (``calibration.scale`` from the validation set's driven pixels, see
``terrainrisk.learn.risk``), at the resolution of the image given. ``predictor.threshold`` is the
calibration's label-free threshold: ``risk > threshold`` is the binary high-risk mask.

Backends: ``eager`` (the torch model rebuilt from ``model.pt``), ``torchscript`` (``model.ts``),
``onnx`` (``model.onnx`` through onnxruntime) and ``onnx-int8`` (``model_int8.onnx``: the same
graph quantised to int8 by the train stage, CPU only; see terrainrisk.learn.export). The exported
backends run no model code of
ours: ``model.pt`` is read with torch's safe loader for its input size and calibration only, and
neither ``terrainrisk.learn.model`` nor ``terrainrisk.learn.training`` is imported (the format and the
risk mapping come from ``terrainrisk.learn.modelfile``, which imports no model code).

Image size: every image is resized (area averaging) to the model's input size, and its risk map
is resized back (bilinear) to the image's own size. An image whose size differs from the reference
size (the training images' size when ``model.pt`` records it as ``train_summary.image_size``
[H, W], otherwise the model's input size) is logged once per distinct size; with
``strict_size=True`` it is an InputError naming both sizes.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from terrainrisk.core.errors import InputError
from terrainrisk.learn.modelfile import (  # noqa: F401 (re-exported: part of this module's API)
    MODEL_FORMAT,
    MODEL_FORMAT_VERSION,
    RISK_MAPPING,
    _first_line,
    read_model_file,
    risk_from_error,
)

log = logging.getLogger(__name__)

BACKENDS = ("eager", "torchscript", "onnx", "onnx-int8")
ONNX_FILES = {"onnx": "model.onnx", "onnx-int8": "model_int8.onnx"}
"""The file each onnxruntime backend loads, beside model.pt."""


def _check_device(device: str, backend: str):
    import torch

    try:
        dev = torch.device(device)
    except (RuntimeError, ValueError) as exc:
        raise InputError(f"device '{device}' is not a torch device (expected cpu or cuda)") from exc
    if dev.type not in ("cpu", "cuda"):
        raise InputError(f"device '{device}': expected cpu or cuda[:index]")
    if backend == "onnx-int8" and dev.type == "cuda":
        raise InputError("backend onnx-int8 runs on the CPU (use --device cpu, or onnx on CUDA)")
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise InputError(f"device '{device}' asked for, but torch sees no CUDA device here")
    if backend == "onnx" and dev.type == "cuda":
        import onnxruntime as ort

        if "CUDAExecutionProvider" not in ort.get_available_providers():
            raise InputError(
                f"device '{device}' with backend onnx needs onnxruntime's CUDAExecutionProvider; "
                f"this onnxruntime has {', '.join(ort.get_available_providers())} "
                "(use the torchscript backend on CUDA, or --device cpu)"
            )
    return dev


# One runner per backend: float32 NCHW images in [0, 1] -> raw error maps (N, H, W).
Runner = Callable[[np.ndarray], np.ndarray]


def _eager_runner(path: Path, dev) -> Runner:
    import torch

    from terrainrisk.learn.risk import load_model

    loaded = load_model(path, dev)

    def run(x: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            _, error = loaded.model.inference(torch.from_numpy(x).to(dev))
            return error.float().cpu().numpy()

    return run


def _torchscript_runner(ts: Path, model_pt: Path, dev) -> Runner:
    import torch

    if not ts.is_file():
        raise InputError(f"TorchScript model {ts} not found beside {model_pt}")
    try:
        module = torch.jit.load(str(ts), map_location=dev).eval()
    except Exception as exc:
        raise InputError(
            f"TorchScript model {ts} cannot be loaded ({_first_line(exc)}); re-run the train stage"
        ) from exc

    def run(x: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            return module(torch.from_numpy(x).to(dev))[1].float().cpu().numpy()

    return run


def _onnx_runner(onnx_path: Path, model_pt: Path, dev, threads: int | None) -> Runner:
    if not onnx_path.is_file():
        hint = (
            " (the train stage writes it for VAE models with train.export_onnx_int8: true)"
            if onnx_path.name == ONNX_FILES["onnx-int8"]
            else ""
        )
        raise InputError(f"ONNX model {onnx_path} not found beside {model_pt}{hint}")
    import onnxruntime as ort

    providers: list = ["CPUExecutionProvider"]
    if dev.type == "cuda":
        providers.insert(0, ("CUDAExecutionProvider", {"device_id": dev.index or 0}))
    try:
        opts = ort.SessionOptions()
        if threads is not None:
            opts.intra_op_num_threads = threads
        sess = ort.InferenceSession(str(onnx_path), opts, providers=providers)
    except Exception as exc:
        raise InputError(
            f"ONNX model {onnx_path} cannot be loaded ({_first_line(exc)}); re-run the train stage"
        ) from exc
    name = sess.get_inputs()[0].name
    out_names = [o.name for o in sess.get_outputs()]
    if "error" not in out_names:
        raise InputError(
            f"ONNX model {onnx_path} has outputs {out_names}; expected one named 'error'"
        )

    def run(x: np.ndarray) -> np.ndarray:
        return sess.run(["error"], {name: x})[0]

    return run


def _risk32(raw: np.ndarray, calibration: dict[str, Any]) -> np.ndarray:
    """:func:`risk_from_error` in float32 throughout (a tenth of its time; the same to ~1e-7)."""
    k = np.float32(-1.0 / float(calibration["scale"]))
    risk = np.maximum(raw, np.float32(0)) * k
    np.expm1(risk, out=risk)
    np.negative(risk, out=risk)
    return risk


class RiskPredictor:
    """Risk maps in [0, 1] from uint8 RGB images, on CPU or CUDA, one image or a batch.

    Build it with :meth:`from_file`. Attributes: ``input_size`` (H, W) of the model,
    ``reference_size`` (H, W) that images are checked against, ``calibration``, ``backend``.
    """

    def __init__(
        self,
        run_error: Callable[[np.ndarray], np.ndarray],
        input_size: tuple[int, int],
        calibration: dict[str, Any],
        backend: str,
        train_image_size: tuple[int, int] | None = None,
        strict_size: bool = False,
    ) -> None:
        self._run_error = run_error  # float32 (N, 3, H, W) in [0, 1] -> raw error (N, H, W)
        self.input_size = input_size
        self.calibration = calibration
        self.backend = backend
        self.train_image_size = train_image_size
        self.reference_size = train_image_size or input_size
        self._reference_what = (
            "the training images'" if train_image_size else "the model's input size"
        )
        self.strict_size = strict_size
        self._sizes_noted: set[tuple[int, int]] = set()

    @property
    def threshold(self) -> float:
        """Label-free risk threshold in [0, 1] (from the model's calibration)."""
        return float(self.calibration["threshold"])

    @classmethod
    def from_file(
        cls,
        path: str | Path,
        backend: str = "eager",
        device: str = "cpu",
        strict_size: bool = False,
        threads: int | None = None,
    ) -> RiskPredictor:
        """Load ``model.pt`` (and, for exported backends, ``model.ts`` / ``model.onnx`` /
        ``model_int8.onnx`` beside it).

        Args:
            threads: CPU threads for inference (None: the libraries' defaults). For the onnx ones the
                session's intra-op threads; for ``eager``/``torchscript`` ``torch.set_num_threads``,
                which is process-wide. On a loaded machine fewer threads than cores can be faster.

        Raises:
            InputError: unknown backend or device, a missing or foreign model file, another
                format_version, a missing or unreadable exported file.
        """
        path = Path(path)
        if backend not in BACKENDS:
            raise InputError(f"backend '{backend}' unknown; expected one of {', '.join(BACKENDS)}")
        if threads is not None and threads < 1:
            raise InputError(f"threads should be >= 1, found {threads}")
        head = read_model_file(path)
        dev = _check_device(device, backend)
        input_size = (int(head["arch"]["input_size"][0]), int(head["arch"]["input_size"][1]))
        summary = head.get("train_summary") or {}
        train_size = summary.get("image_size")
        train_size = (int(train_size[0]), int(train_size[1])) if train_size else None
        if threads is not None and backend not in ONNX_FILES:
            import torch

            torch.set_num_threads(threads)
        if backend == "eager":
            run = _eager_runner(path, dev)
        elif backend == "torchscript":
            run = _torchscript_runner(path.with_suffix(".ts"), path, dev)
        else:
            run = _onnx_runner(path.with_name(ONNX_FILES[backend]), path, dev, threads)
        log.info(
            "model %s: backend %s on %s, input %dx%d, threshold %.3f",
            path, backend, dev, input_size[1], input_size[0], head["calibration"]["threshold"],
        )  # fmt: skip
        return cls(run, input_size, dict(head["calibration"]), backend, train_size, strict_size)

    def _check_size(self, size: tuple[int, int]) -> None:
        if size == self.reference_size:
            return
        ref_h, ref_w = self.reference_size
        msg = f"image size {size[1]}x{size[0]} differs from {self._reference_what} {ref_w}x{ref_h}"
        if self.strict_size:
            raise InputError(msg + " (strict size checking is on)")
        if size not in self._sizes_noted:
            h, w = self.input_size
            log.warning("%s: resized to the model's input %dx%d and back", msg, w, h)
            self._sizes_noted.add(size)

    def _prepare(self, images: np.ndarray) -> np.ndarray:
        h, w = self.input_size
        self._check_size(images.shape[1:3])
        if images.shape[1:3] == (h, w):
            x = images
        else:
            x = np.stack([cv2.resize(im, (w, h), interpolation=cv2.INTER_AREA) for im in images])
        x = x.transpose(0, 3, 1, 2).astype(np.float32)  # a C-contiguous copy
        x /= np.float32(255)  # in place: as training divides (not * 1/255)
        return x

    @staticmethod
    def _as_batch(images) -> tuple[np.ndarray, bool]:
        images = np.asarray(images)
        single = images.ndim == 3
        batch = images[None] if single else images
        if batch.ndim != 4 or batch.shape[-1] != 3 or 0 in batch.shape:
            raise InputError(
                f"expected RGB image(s) (H, W, 3) or (N, H, W, 3), got shape {images.shape}"
            )
        if batch.dtype != np.uint8:
            raise InputError(f"expected uint8 RGB images, got dtype {batch.dtype}")
        return batch, single

    def raw_error(self, images: np.ndarray) -> np.ndarray:
        """Raw per-pixel error (N, H, W) at the model's input size, for uint8 RGB images."""
        batch, single = self._as_batch(images)
        err = np.asarray(self._run_error(self._prepare(batch)), dtype=np.float32)
        return err[0] if single else err

    def predict(self, images: np.ndarray) -> np.ndarray:
        """Risk float32 in [0, 1] at each image's own resolution (bilinear), for uint8 RGB
        images (H, W, 3) -> (H, W) or (N, H, W, 3) -> (N, H, W)."""
        batch, single = self._as_batch(images)
        risk = _risk32(self.raw_error(batch), self.calibration)
        h, w = batch.shape[1:3]
        if (h, w) != risk.shape[1:]:
            risk = np.stack([cv2.resize(r, (w, h), interpolation=cv2.INTER_LINEAR) for r in risk])
        return risk[0] if single else risk

    def high_risk(self, risk: np.ndarray) -> np.ndarray:
        """The binary high-risk mask at the label-free threshold."""
        return risk > self.threshold
