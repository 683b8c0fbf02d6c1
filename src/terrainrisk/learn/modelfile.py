"""The model file ``models/<site>/<variant>/model.pt``: its format, reading and checking it, and
the risk mapping it stores. The one place both the training side (writer, ``risk``) and the
onboard side (``predict``, which must not import model code) take it from.

A ``torch.save`` of a plain dict (loadable with ``weights_only=True``)::

    format: "terrainrisk.vae"   format_version: 1   (the name predates the density models)
    arch: {kind: vae | density, input_size [H, W], ...the kind's architecture}
    state_dict, normalization {mean, std}
    calibration: {percentiles, scale, threshold, mapping, ...}  (terrainrisk.learn.risk.calibrate)
    site, variant, seed, provenance {git_commit, params, frames_sha256, split}, train_summary
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from terrainrisk.core.errors import InputError

MODEL_FORMAT = "terrainrisk.vae"
MODEL_FORMAT_VERSION = 1
RISK_MAPPING = "1-exp(-raw/scale)"


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def read_model_file(path: Path) -> dict[str, Any]:
    """The model file's dict, checked for format, version, arch and calibration.

    Raises:
        InputError: a missing or foreign file, another format version, or malformed entries
            (each names the file and what was expected).
    """
    import torch

    if not path.is_file():
        what = "is a folder" if path.is_dir() else "not found"
        raise InputError(f"model file {path} {what} (expected models/<site>/<variant>/model.pt)")
    import pickle

    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        # torch's message suggests loading it unrestricted: never do that with a file of unknown
        # origin (unpickling can run code); a train stage model file never needs it
        raise InputError(
            f"model file {path} is refused: it holds Python objects other than tensors and plain "
            "data (loading it could run code); expected a model.pt written by the train stage"
        ) from exc
    except Exception as exc:
        raise InputError(
            f"model file {path} is not a model written by the train stage (torch cannot load it: "
            f"{_first_line(exc)})"
        ) from exc
    if not isinstance(obj, dict) or obj.get("format") != MODEL_FORMAT:
        found = (
            f"a dict with format={obj.get('format')!r}"
            if isinstance(obj, dict)
            else f"a {type(obj).__name__}"
        )
        raise InputError(f"model file {path} holds {found}; expected format '{MODEL_FORMAT}'")
    if obj.get("format_version") != MODEL_FORMAT_VERSION:
        raise InputError(
            f"model file {path} has format_version {obj.get('format_version')!r}; this code reads "
            f"version {MODEL_FORMAT_VERSION} (re-run the train stage)"
        )
    for key in ("arch", "calibration"):
        if not isinstance(obj.get(key), dict):
            raise InputError(f"model file {path} lacks the entry '{key}'")
    size = obj["arch"].get("input_size")
    if not (isinstance(size, list | tuple) and len(size) == 2 and all(int(s) > 0 for s in size)):
        raise InputError(f"model file {path}: arch.input_size should be [H, W], found {size!r}")
    cal = obj["calibration"]
    mapping = cal.get("mapping", RISK_MAPPING)
    if mapping != RISK_MAPPING:
        raise InputError(
            f"model file {path}: calibration mapping '{mapping}' unknown; expected '{RISK_MAPPING}'"
        )
    scale, thr = cal.get("scale"), cal.get("threshold")
    if not isinstance(scale, int | float) or not np.isfinite(scale) or scale <= 0:
        raise InputError(f"model file {path}: calibration.scale should be > 0, found {scale!r}")
    if not isinstance(thr, int | float) or not 0.0 <= thr <= 1.0:
        raise InputError(
            f"model file {path}: calibration.threshold should be in [0, 1], found {thr!r}"
        )
    return obj


def risk_from_error(raw: np.ndarray, calibration: dict[str, Any]) -> np.ndarray:
    """Raw error -> risk in [0, 1]: ``1 - exp(-raw / scale)`` (as terrainrisk.learn.risk.calibrated_risk)."""
    scale = float(calibration["scale"])
    raw = np.asarray(raw, dtype=np.float64)
    return (-np.expm1(-np.maximum(raw, 0.0) / scale)).astype(np.float32)
