"""Quality of clouds and labels against the simulator's exact truth (synthetic drives only).

Nothing here is used to make labels: these functions only compare what the pipeline produced
with ``data/truth/<bag>/`` so the figures of issues 5 and 6 are measured, not claimed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from terrainrisk.core.errors import InputError
from terrainrisk.core.ontology import ids_in_group

DUST_CLASS = 254  # the simulator's class value for spurious (dust) returns


def _ratio(num: float, den: float) -> float | None:
    return float(num) / float(den) if den else None


def load_lidar_truth(truth_dir: Path, lidar_id: str) -> dict[str, np.ndarray]:
    path = truth_dir / "lidar" / f"{lidar_id}.npz"
    if not path.is_file():
        raise InputError(f"LiDAR truth {path} not found (written by the simulate stage)")
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def check_aligned(truth: dict, stamps_ns: np.ndarray, offsets: np.ndarray, lidar_id: str) -> None:
    """The truth's per-point arrays must line up with extract's scans (same scans, same points)."""
    if (
        len(truth["stamp_ns"]) != len(stamps_ns)
        or not np.array_equal(truth["stamp_ns"], stamps_ns)
        or not np.array_equal(truth["offsets"], offsets)
    ):
        raise InputError(
            f"LiDAR '{lidar_id}': truth has {len(truth['stamp_ns'])} scans / {truth['offsets'][-1]} points, "
            f"extract has {len(stamps_ns)} / {offsets[-1]}: they must describe the same scans"
        )


def dust_scores(
    truth_dust: np.ndarray, pre_dust: np.ndarray, kept: np.ndarray, processed: np.ndarray
) -> dict:
    """Share of spurious returns removed, and of true points the dust filter lost.

    Args:
        truth_dust: bool per raw point, True for the simulator's spurious returns.
        pre_dust: bool per raw point, True where the point survived the range and body filters.
        kept: bool per raw point, True where it survived the dust filter too.
        processed: bool per raw point, True for points of scans the clouds stage processed.
    """
    dust = truth_dust & processed
    true_pts = ~truth_dust & pre_dust & processed
    return {
        "dust_points": int(dust.sum()),
        "dust_removed": _ratio((dust & ~kept).sum(), dust.sum()),
        "true_points_lost": _ratio((true_pts & ~kept).sum(), true_pts.sum()),
    }


def obstacle_scores(pred_obstacle: np.ndarray, truth_cls: np.ndarray) -> dict:
    """Precision and recall of the obstacle class against the class of the surface each point hit."""
    ground = np.isin(truth_cls, ids_in_group("ground"))
    obstacle = np.isin(truth_cls, ids_in_group("vegetation") + ids_in_group("other"))
    valid = ground | obstacle
    p, t = pred_obstacle[valid], obstacle[valid]
    return {
        "points_scored": int(valid.sum()),
        "obstacle_precision": _ratio((p & t).sum(), p.sum()),
        "obstacle_recall": _ratio((p & t).sum(), t.sum()),
    }


def mask_scores(pred: np.ndarray, truth: np.ndarray) -> dict:
    """Pixel counts for IoU and precision of a predicted mask against the true one (bool arrays)."""
    return {
        "tp": int((pred & truth).sum()),
        "fp": int((pred & ~truth).sum()),
        "fn": int((~pred & truth).sum()),
    }


def summarise_masks(counts: list[dict]) -> dict:
    tp = sum(c["tp"] for c in counts)
    fp = sum(c["fp"] for c in counts)
    fn = sum(c["fn"] for c in counts)
    return {
        "frames": len(counts),
        "mask_iou": _ratio(tp, tp + fp + fn),
        "mask_precision": _ratio(tp, tp + fp),
        "mask_recall": _ratio(tp, tp + fn),
    }


def occlusion_scores(pred: pd.DataFrame, truth: pd.DataFrame) -> dict:
    """Precision/recall of the occluded flag per contact point, over points in view in both.

    ``pred`` has ``stamp_ns, k, wheel, side, in_view, occluded``; ``truth`` has
    ``stamp_ns, k, wheel, side, in_image, visible``.
    """
    keys = ["stamp_ns", "k", "wheel", "side"]
    m = pred.merge(truth, on=keys, how="inner", suffixes=("", "_truth"))
    m = m[m["in_view"].astype(bool) & m["in_image"].astype(bool)]
    p = m["occluded"].to_numpy(bool)
    t = ~m["visible"].to_numpy(bool)
    return {
        "contact_points": int(len(m)),
        "truly_occluded": int(t.sum()),
        "occluded_precision": _ratio((p & t).sum(), p.sum()),
        "occluded_recall": _ratio((p & t).sum(), t.sum()),
    }
