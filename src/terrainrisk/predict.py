"""Onboard use of a trained model: ``RiskPredictor.from_file(path).predict(image) -> risk``.

Risk is the per-pixel reconstruction error mapped to [0, 1] with the model's **label-free**
calibration (``calibration.scale`` from the validation set's driven pixels, see
``terrainrisk.risk``), at the resolution of the image given. ``predictor.threshold`` is the
calibration's label-free threshold: ``risk > threshold`` is the binary high-risk mask.

Backends: ``eager`` (the torch model rebuilt from ``model.pt``), ``torchscript`` (``model.ts``)
and ``onnx`` (``model.onnx`` through onnxruntime). The exported backends run no model code of
ours: ``model.pt`` is read with torch's safe loader for its input size and calibration only.
"""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np

from terrainrisk.errors import InputError
from terrainrisk.risk import calibrated_risk

log = logging.getLogger(__name__)

BACKENDS = ("eager", "torchscript", "onnx")


def _read_header(path: Path) -> dict:
    import torch

    if not path.is_file():
        raise InputError(f"model file {path} not found (expected models/<site>/model.pt)")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise InputError(
            f"model file {path} is not a model written by the train stage ({type(exc).__name__})"
        ) from exc
    if not isinstance(obj, dict) or obj.get("format") != "terrainrisk.vae":
        raise InputError(
            f"model file {path} is not a terrainrisk model (expected format 'terrainrisk.vae')"
        )
    for key in ("arch", "calibration"):
        if key not in obj:
            raise InputError(f"model file {path} lacks '{key}'; it is from an incompatible version")
    return obj


class RiskPredictor:
    """Risk maps in [0, 1] from RGB images, on CPU or CUDA, one image or a batch."""

    def __init__(
        self,
        run_error,
        input_size: tuple[int, int],
        calibration: dict,
        backend: str,
        train_image_size: tuple[int, int] | None = None,
        strict_size: bool = False,
    ) -> None:
        self._run_error = run_error  # float32 (N, 3, H, W) in [0, 1] -> raw error (N, H, W)
        self.input_size = input_size
        self.calibration = calibration
        self.backend = backend
        self.train_image_size = train_image_size
        self.strict_size = strict_size
        self._size_noted = False

    @property
    def threshold(self) -> float:
        """Label-free risk threshold in [0, 1] (from the model's calibration)."""
        return float(self.calibration.get("threshold", 0.5))

    @classmethod
    def from_file(
        cls,
        path: str | Path,
        backend: str = "eager",
        device: str = "cpu",
        strict_size: bool = False,
    ) -> RiskPredictor:
        """Load ``model.pt`` (and, for exported backends, ``model.ts`` / ``model.onnx`` beside it)."""
        path = Path(path)
        if backend not in BACKENDS:
            raise InputError(f"backend '{backend}' unknown; expected one of {', '.join(BACKENDS)}")
        head = _read_header(path)
        input_size = (int(head["arch"]["input_size"][0]), int(head["arch"]["input_size"][1]))
        summary = head.get("train_summary") or {}
        train_size = summary.get("image_size")
        train_size = (int(train_size[0]), int(train_size[1])) if train_size else None
        import torch

        if backend == "eager":
            from terrainrisk.risk import load_model

            loaded = load_model(path, device)

            def run(x: np.ndarray) -> np.ndarray:
                with torch.no_grad():
                    t = torch.from_numpy(x).to(loaded.device)
                    mu, _ = loaded.model.encode(t)
                    rec = loaded.model.decoder(mu)
                    return ((rec - t) ** 2).mean(1).cpu().numpy()

        elif backend == "torchscript":
            ts = path.with_suffix(".ts")
            if not ts.is_file():
                raise InputError(f"TorchScript model {ts} not found beside {path}")
            module = torch.jit.load(str(ts), map_location=device).eval()

            def run(x: np.ndarray) -> np.ndarray:
                with torch.no_grad():
                    return module(torch.from_numpy(x).to(device))[1].cpu().numpy()

        else:
            onnx_path = path.with_suffix(".onnx")
            if not onnx_path.is_file():
                raise InputError(f"ONNX model {onnx_path} not found beside {path}")
            import onnxruntime as ort

            providers = (
                ["CUDAExecutionProvider", "CPUExecutionProvider"]
                if device.startswith("cuda")
                else ["CPUExecutionProvider"]
            )
            sess = ort.InferenceSession(str(onnx_path), providers=providers)
            name = sess.get_inputs()[0].name
            out_names = [o.name for o in sess.get_outputs()]
            err_index = out_names.index("error") if "error" in out_names else 1

            def run(x: np.ndarray) -> np.ndarray:
                return sess.run(None, {name: x})[err_index]

        return cls(run, input_size, dict(head["calibration"]), backend, train_size, strict_size)

    def _prepare(self, images: np.ndarray) -> np.ndarray:
        h, w = self.input_size
        if self.train_image_size and images.shape[1:3] != self.train_image_size:
            msg = (
                f"image size {images.shape[2]}x{images.shape[1]} differs from the training images' "
                f"{self.train_image_size[1]}x{self.train_image_size[0]}"
            )
            if self.strict_size:
                raise InputError(msg + " (strict size checking is on)")
            if not self._size_noted:
                log.warning("%s: resized to the model's input %dx%d", msg, w, h)
                self._size_noted = True
        x = np.stack([cv2.resize(im, (w, h), interpolation=cv2.INTER_AREA) for im in images])
        return np.ascontiguousarray(x.transpose(0, 3, 1, 2), dtype=np.float32) / 255.0

    def raw_error(self, images: np.ndarray) -> np.ndarray:
        """Raw per-pixel error (N, H, W) at the model's input size, for uint8 RGB images."""
        images = np.asarray(images)
        single = images.ndim == 3
        if single:
            images = images[None]
        if images.ndim != 4 or images.shape[-1] != 3:
            raise InputError(
                f"expected RGB image(s) (H, W, 3) or (N, H, W, 3), got shape {images.shape}"
            )
        err = self._run_error(self._prepare(images))
        return err[0] if single else err

    def predict(self, images: np.ndarray) -> np.ndarray:
        """Risk in [0, 1] at each image's own resolution (bilinear), for uint8 RGB images."""
        images = np.asarray(images)
        single = images.ndim == 3
        batch = images[None] if single else images
        raw = self.raw_error(batch)
        risk = calibrated_risk(raw, self.calibration)
        h, w = batch.shape[1:3]
        out = np.stack([cv2.resize(r, (w, h), interpolation=cv2.INTER_LINEAR) for r in risk])
        return out[0] if single else out

    def high_risk(self, risk: np.ndarray) -> np.ndarray:
        """The binary high-risk mask at the label-free threshold."""
        return risk > self.threshold
