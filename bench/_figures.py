"""What the pictures of docs/risk_models.md and README share (``hood_shadow_figure.py``,
``forest_figure.py``, ``light_figure.py``): a density model fitted as the train stage fits it, what
it flags at the test set's theta*, and the panels written side by side."""

from __future__ import annotations

import argparse
from pathlib import Path

import bench_density_features as B
import cv2
import numpy as np

from terrainrisk.eval.roc import ScoreHistogram, summarize
from terrainrisk.eval.testsets import GROUND, VEGETATION, open_testset, read_sample


def fit_options(size: str) -> argparse.Namespace:
    """``bench_density_features.fitted``'s options at the default's components, trim and shadows,
    for a model input ``size`` "H,W"."""
    return argparse.Namespace(components=6, trim=0.05, shadows=0.0,
                              size=tuple(int(v) for v in size.split(",")))  # fmt: skip


def flagged_at_theta(model, items, k: int):
    """(image ``k``'s pixels at or above theta*, the test set's ROC summary): theta* over every
    test image's ground and vegetation, as the evaluate stage finds it, on the error maps
    upsampled to the label images."""
    hist = ScoreHistogram()
    ups = list(B.upsampled_errors(model, items))
    for up, (_, lab, _) in zip(ups, items, strict=True):
        hist.add(up[lab == GROUND], up[lab == VEGETATION])
    s = summarize(hist)
    return hist.binning.index(ups[k]) >= s.theta_edge, s


def test_image(data: Path, testset: str, k: int) -> np.ndarray:
    """Test image ``k`` of ``testset`` in the clone ``data``, RGB at its full size."""
    return read_sample(open_testset(data / "data/testsets" / testset).samples[k])[0]


def vegetation_overlay(rgb: np.ndarray, lab: np.ndarray, flagged: np.ndarray) -> np.ndarray:
    """The image darkened, with vegetation at or above theta* green (found), below it magenta
    (missed), and ground at or above it red (false alarm)."""
    veg, ground = lab == VEGETATION, lab == GROUND
    vis = (rgb * 0.55).astype(np.uint8)
    vis[veg & flagged] = (60, 220, 90)
    vis[veg & ~flagged] = (255, 40, 200)
    vis[ground & flagged] = (255, 60, 60)
    return vis


def label(img: np.ndarray, text: str) -> None:
    cv2.putText(img, text, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)


def write_panels(out: Path, panels: list[np.ndarray]) -> None:
    """The RGB panels side by side as a JPEG."""
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), cv2.cvtColor(np.concatenate(panels, 1), cv2.COLOR_RGB2BGR),
                [cv2.IMWRITE_JPEG_QUALITY, 88])  # fmt: skip
