"""Loading a trained model file and turning images into error and risk maps.

``models/<site>/<variant>/model.pt`` is a ``torch.save`` of a plain dict (loadable with
``weights_only=True``)::

    format: "terrainrisk.vae"        format_version: 1
    arch: {backbone, bottleneck, input_size [H, W], decoder_channels, decoder_upsample, norm, output}
    state_dict: the TerrainVAE weights
    normalization: {mean: [3], std: [3]}   applied inside the model to RGB in [0, 1]
    calibration: {percentiles: {"p50": e, ...}, driven_pixels, frames, scale, scale_percentile,
                  threshold, threshold_raw, threshold_spec, threshold_pixels, threshold_percentile,
                  mapping, threshold_rule, [all_percentiles, all_pixels]}
    site, provenance {git_commit, params, frames_sha256, split}, train_summary {...}

Risk mapping (``calibration["mapping"] == "1-exp(-raw/scale)"``): ``risk = 1 - exp(-raw / scale)``
with ``scale`` the ``scale_percentile`` (default 99th) percentile of the per-pixel error over the
validation frames' driven pixels. It is strictly increasing (no clipping, so no ties: a ROC of the
risk equals a ROC of the raw error), 0 for a perfect reconstruction and about 0.63 at ``scale``.
The label-free ``threshold`` is the risk of one percentile of the validation frames' errors
(``model.<variant>.threshold``): ``all_p75`` (the density default) the 75th percentile over *all*
their pixels, a pixel is high-risk when it is less typical than 75 % of what the camera saw;
``driven_p95`` (the colour floor and the VAE) the 95th percentile over their driven pixels only.
Chosen on held-out sites (README "Risk models", ``bench/bench_threshold.py``): the driven pixels of
the validation frames are the trail the model was fitted on, and the ground off it is less typical,
so a percentile of them calls much of the ground high-risk.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from terrainrisk.core.errors import ConfigError, InputError
from terrainrisk.learn.dataset import resize_rgb
from terrainrisk.learn.model import build_from_arch
from terrainrisk.learn.modelfile import (  # noqa: F401 (the writer takes them from here)
    MODEL_FORMAT,
    MODEL_FORMAT_VERSION,
    RISK_MAPPING,
    read_model_file,
    risk_from_error,
)


@dataclass
class LoadedModel:
    """A model file, loaded.

    Attributes:
        model: the TerrainVAE or DensityModel in eval mode on ``device``.
        arch: the stored architecture dict.
        input_size: (H, W) the model works at.
        normalization: {mean, std}.
        calibration: see module docstring.
        meta: the remaining entries (site, provenance, train_summary, format...).
    """

    model: torch.nn.Module
    arch: dict[str, Any]
    input_size: tuple[int, int]
    normalization: dict[str, list[float]]
    calibration: dict[str, Any]
    meta: dict[str, Any]

    @property
    def device(self) -> torch.device:
        return next(iter(self.model.state_dict().values())).device


def load_model(path: str | Path, device: str | torch.device = "cpu") -> LoadedModel:
    """Load ``model.pt`` written by the train stage.

    Raises:
        InputError: missing file, not a terrainrisk model, or another format_version.
    """
    path = Path(path)
    obj = read_model_file(path)
    for key in ("state_dict", "normalization"):
        if key not in obj:
            raise InputError(f"model file {path} lacks the entry '{key}'")
    model = build_from_arch(obj["arch"], obj["normalization"])
    try:
        model.load_state_dict(obj["state_dict"])
    except RuntimeError as exc:
        raise InputError(f"model file {path}: weights do not match its arch: {exc}") from exc
    model = model.to(device).eval()
    meta = {
        k: v
        for k, v in obj.items()
        if k not in ("arch", "state_dict", "normalization", "calibration")
    }
    return LoadedModel(
        model=model,
        arch=obj["arch"],
        input_size=(int(obj["arch"]["input_size"][0]), int(obj["arch"]["input_size"][1])),
        normalization=obj["normalization"],
        calibration=obj["calibration"],
        meta=meta,
    )


def preprocess(images: np.ndarray, input_size: tuple[int, int]) -> np.ndarray:
    """uint8 RGB (N, h, w, 3) or (h, w, 3) -> float32 (N, H, W, 3) in [0, 1] at ``input_size``."""
    arr = np.asarray(images)
    if arr.ndim == 3:
        arr = arr[None]
    if arr.ndim != 4 or arr.shape[-1] != 3:
        raise InputError(
            f"images: expected uint8 RGB (N, h, w, 3) or (h, w, 3), found shape {arr.shape}"
        )
    if arr.dtype != np.uint8:
        raise InputError(f"images: expected dtype uint8, found {arr.dtype}")
    resized = np.stack([resize_rgb(a, input_size) for a in arr])  # per image, not per pixel
    return resized.astype(np.float32) / 255.0


def _batches(loaded: LoadedModel, images: np.ndarray, batch_size: int):
    x_all = preprocess(images, loaded.input_size)
    for i in range(0, len(x_all), max(1, batch_size)):
        x = torch.from_numpy(x_all[i : i + batch_size]).permute(0, 3, 1, 2).contiguous()
        x = x.to(loaded.device)
        with torch.no_grad():
            recon, error = loaded.model.inference(x)
        yield recon.float(), error.float()


def reconstruct(loaded: LoadedModel, images: np.ndarray, batch_size: int = 8) -> np.ndarray:
    """Reconstructions float32 (N, H, W, 3) in [0, 1] at the model's input size."""
    out = [r.permute(0, 2, 3, 1).cpu().numpy() for r, _ in _batches(loaded, images, batch_size)]
    return np.concatenate(out).astype(np.float32)


def error_maps(loaded: LoadedModel, images: np.ndarray, batch_size: int = 8) -> np.ndarray:
    """Per-pixel error in [0, 1] at the model's input size, float32 (N, H, W): for a VAE the
    squared reconstruction error averaged over the colour channels, for a density model its
    compressed negative log-likelihood (terrainrisk.learn.density)."""
    out = [e.cpu().numpy() for _, e in _batches(loaded, images, batch_size)]
    return np.concatenate(out).astype(np.float32)


def calibrated_risk(raw: np.ndarray, calibration: dict[str, Any]) -> np.ndarray:
    """Map raw errors to risk in [0, 1]: ``1 - exp(-raw / scale)`` (see module docstring)."""
    mapping = calibration.get("mapping", RISK_MAPPING)
    if mapping != RISK_MAPPING:
        raise InputError(f"calibration mapping '{mapping}' unknown; expected '{RISK_MAPPING}'")
    return risk_from_error(raw, calibration)


_RULE_RE = re.compile(r"^(driven|all)_p(\d+(?:\.\d+)?)$")


def parse_threshold_rule(rule: str, key: str = "model.threshold") -> tuple[str, float]:
    """``driven_p<q>`` or ``all_p<q>`` -> (pixels, q) with q in (0, 100).

    Raises:
        ConfigError: another form.
    """
    m = _RULE_RE.match(str(rule))
    q = float(m.group(2)) if m else -1.0
    if not m or not 0.0 < q < 100.0:
        raise ConfigError(
            f"params '{key}': expected driven_p<q> (the q-th percentile of the validation frames' "
            f"driven-pixel errors) or all_p<q> (of all their pixels), 0 < q < 100; found {rule!r}"
        )
    return m.group(1), q


def calibrate(
    driven_errors: np.ndarray,
    percentiles: list[float],
    scale_percentile: float = 99.0,
    threshold: str = "driven_p95",
    frames: int | None = None,
    all_errors: np.ndarray | None = None,
) -> dict[str, Any]:
    """Label-free calibration from the errors of the validation frames (no labels: the driven
    masks are the labels stage's own).

    Args:
        driven_errors: errors of the validation pixels inside the driven masks (the risk scale,
            the percentiles and ``driven_p<q>`` thresholds come from them).
        threshold: the label-free threshold rule (``model.<variant>.threshold``):
            ``driven_p<q>`` the q-th percentile of ``driven_errors``; ``all_p<q>`` the q-th
            percentile of ``all_errors``, the errors of every pixel of the validation frames.
        all_errors: needed by ``all_p<q>``.

    Raises:
        InputError: no driven pixels, or ``all_p<q>`` without ``all_errors``.
        ConfigError: an unknown threshold rule.
    """
    pixels, q = parse_threshold_rule(threshold)
    e = np.asarray(driven_errors, dtype=np.float64).ravel()
    if e.size == 0:
        raise InputError("calibration: the validation frames have no driven pixels")
    pct = {f"p{p:g}": float(np.percentile(e, p)) for p in percentiles}
    scale = max(float(np.percentile(e, scale_percentile)), 1e-12)
    cal: dict[str, Any] = {
        "percentiles": pct,
        "mean": float(e.mean()),
        "driven_pixels": int(e.size),
        "frames": int(frames) if frames is not None else None,
        "mapping": RISK_MAPPING,
        "scale": scale,
        "scale_percentile": float(scale_percentile),
    }
    if pixels == "driven":
        thr_raw = float(np.percentile(e, q))
        text = (
            f"risk of the p{q:g} error of validation driven pixels: higher risk = reconstructed "
            f"worse than {q:g}% of driven terrain"
        )
    else:
        a = np.asarray(all_errors if all_errors is not None else [], np.float64).ravel()
        if a.size == 0:
            raise InputError(f"calibration: threshold rule '{threshold}' needs all_errors")
        thr_raw = float(np.percentile(a, q))
        cal["all_percentiles"] = {f"p{p:g}": float(np.percentile(a, p)) for p in percentiles}
        cal["all_pixels"] = int(a.size)
        text = (
            f"risk of the p{q:g} error of all pixels of the validation frames: higher risk = "
            f"less typical than {q:g}% of what the camera saw"
        )
    cal.update(
        threshold_raw=thr_raw, threshold_pixels=pixels, threshold_percentile=q,
        threshold_rule=text, threshold_spec=str(threshold),
    )  # fmt: skip
    cal["threshold"] = float(calibrated_risk(np.array([thr_raw]), cal)[0])
    return cal
