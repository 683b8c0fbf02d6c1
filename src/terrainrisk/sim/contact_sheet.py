"""A contact sheet for people: per row one frame: image, labels, true trajectory mask, LiDAR."""

from __future__ import annotations

import cv2
import numpy as np

from terrainrisk.core.ontology import palette


def colorize(labels: np.ndarray) -> np.ndarray:
    """RGB image of a label image with the ontology's colours."""
    pal = np.array(palette(), np.uint8).reshape(256, 3)
    return pal[labels]


def overlay(
    image: np.ndarray, mask: np.ndarray, color=(255, 40, 200), alpha: float = 0.5
) -> np.ndarray:
    out = image.astype(np.float32).copy()
    m = mask > 0
    out[m] = (1 - alpha) * out[m] + alpha * np.asarray(color, np.float32)
    return out.astype(np.uint8)


def lidar_panel(image: np.ndarray, uv: np.ndarray, rng_m: np.ndarray) -> np.ndarray:
    out = (image.astype(np.float32) * 0.6).astype(np.uint8)
    if len(uv):
        v = np.clip(255 * (1 - np.clip(rng_m / 40.0, 0, 1)), 0, 255).astype(np.uint8)
        col = cv2.applyColorMap(v.reshape(-1, 1), cv2.COLORMAP_JET).reshape(-1, 3)[:, ::-1]
        ij = np.round(uv).astype(int)
        ok = (
            (ij[:, 0] >= 0)
            & (ij[:, 0] < image.shape[1])
            & (ij[:, 1] >= 0)
            & (ij[:, 1] < image.shape[0])
        )
        out[ij[ok, 1], ij[ok, 0]] = col[ok]
    return out


def make_sheet(rows: list[dict]) -> np.ndarray:
    """Rows of dicts with ``image`` (RGB), ``labels``, ``mask`` (0/255), ``uv`` (N, 2), ``range`` (N,)."""
    lines = []
    for r in rows:
        panels = [
            r["image"],
            colorize(r["labels"]),
            overlay(r["image"], r["mask"]),
            lidar_panel(r["image"], r["uv"], r["range"]),
        ]
        lines.append(np.concatenate([p for p in panels], 1))
    return np.concatenate(lines, 0)
