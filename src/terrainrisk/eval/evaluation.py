"""Evaluate a risk model on a labelled test set: ROC metrics, per-image errors, figures.

The model enters through a ``Scorer`` (images -> raw error maps, reconstructions, calibrated
risk), so the evaluation itself is testable without a trained network; ``ModelScorer`` wires in
``terrainrisk.learn.risk``.

Per pixel, for each image:

1. raw risk = squared reconstruction error averaged over channels, at model input size
   (``Scorer.error_maps``);
2. optionally smoothed there (``smooth_kernel`` > 1: box or Gaussian; default off, as the paper);
3. brought to the label image's resolution by **bilinear** resizing (``cv2.INTER_LINEAR``; a
   convex combination, so the raw error stays in [0, 1]);
4. binned, ground pixels as negatives and vegetation pixels as positives, into a fixed sqrt-spaced
   histogram over raw error in [0, 1] (``roc.ScoreHistogram``), shadowed ground pixels into a
   subset histogram; ``other`` / ``ignore`` / unknown ids are left out.

Two normalisations to [0, 1]:

- **min-max over the test set** (the paper's): ``(raw - min) / (max - min)`` with min / max over
  all ground and vegetation pixels of the test set. A monotone map of the raw error, so the ROC is
  that of the raw-error histogram; thresholds (theta*, ``roc.csv``) are reported in these units.
  No second pass is needed: the histogram is over raw error, min / max are tracked alongside.
- **label-free**, with the model's calibration (``Scorer.calibrated``, e.g. ``clip(raw / scale,
  0, 1)``), thresholded at the calibration's ``threshold``: Ground % / Vegetation % there are
  counted exactly per pixel, because a vehicle has this threshold and not theta*.
"""

from __future__ import annotations

import functools
import itertools
import json
import logging
import math
from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np
import pandas as pd
from tqdm import tqdm

from terrainrisk.core.errors import ConfigError, InputError
from terrainrisk.eval.roc import (
    Binning,
    RocSummary,
    ScoreHistogram,
    downsample,
    roc_curve,
    share_at_or_above,
    summarize,
)
from terrainrisk.eval.testsets import GROUND, UNKNOWN, VEGETATION, TestSet, read_sample

log = logging.getLogger(__name__)

SHADOW = "shadow_ground"
GROUP_NAMES = ("ground", "vegetation", "other", "ignore", "unknown")


class Scorer(Protocol):
    """What the evaluation needs from a model."""

    calibration: dict

    def error_maps(self, images: np.ndarray) -> np.ndarray:
        """uint8 RGB (N, H, W, 3) -> float32 (N, h, w) raw error in [0, 1] at model size."""
        ...

    def reconstruct(self, images: np.ndarray) -> np.ndarray:
        """uint8 RGB (N, H, W, 3) -> float32 (N, h, w, 3) reconstructions in [0, 1]."""
        ...

    def calibrated(self, raw: np.ndarray) -> np.ndarray:
        """Raw error -> label-free risk in [0, 1] (the model's calibration)."""
        ...


class ModelScorer:
    """A ``Scorer`` over a model file loaded by ``terrainrisk.learn.risk.load_model``."""

    def __init__(self, loaded: Any, batch_size: int = 8) -> None:
        from terrainrisk.learn import risk  # torch only when a real model is evaluated

        self._risk, self.loaded, self.batch_size = risk, loaded, batch_size
        self.calibration = dict(loaded.calibration)

    def error_maps(self, images: np.ndarray) -> np.ndarray:
        return self._risk.error_maps(self.loaded, images, batch_size=self.batch_size)

    def share_feature_cache(self, cache: Any) -> None:
        """A density model looks its features up in ``cache`` (a ``FeatureCache`` shared by the
        seeds scored on the same images); other models compute as before."""
        from terrainrisk.learn.density import share_feature_cache

        share_feature_cache(self.loaded.model, cache)

    def reconstruct(self, images: np.ndarray) -> np.ndarray:
        return self._risk.reconstruct(self.loaded, images)

    def calibrated(self, raw: np.ndarray) -> np.ndarray:
        return np.asarray(self._risk.calibrated_risk(raw, self.calibration), np.float32)


@dataclass
class EvalOptions:
    """How to evaluate: the ``evaluate`` params section's options (its schema, EvaluateConfig in
    terrainrisk.eval.model_evaluation, extends this class)."""

    batch_size: int = 8
    """Images per forward pass."""
    smooth_kernel: int = 0
    """Smoothing of the raw error map at model size: 0 or 1 = off (the paper), else odd size."""
    smooth: str = "box"
    """Smoothing kernel: box or gaussian."""
    roc_bins: int = 8192
    """Fixed sqrt-spaced bins over raw error in [0, 1] for the streaming ROC."""
    roc_points: int = 300
    """At most this many ROC points in roc.csv."""
    max_fpr: float = 0.05
    """FPR at which the TPR is reported (tpr_at_5pct_fpr)."""
    label_resize: bool = False
    """Allow label images of another size than their image (the risk map is resized to them)."""
    n_samples: int = 6
    """Rows of the sample grid figure (image, reconstruction, error, labels)."""
    hist_bins: int = 30
    """Bins of the per-image mean error histograms."""
    max_images: int = 0
    """Evaluate only the first N images (0 = all), for quick looks."""
    read_threads: int = 2
    """Threads decoding images ahead of the model (0 = read in the main thread)."""

    def validate(self) -> None:
        if self.smooth not in ("box", "gaussian"):
            raise ConfigError(f"evaluate.smooth must be 'box' or 'gaussian', found '{self.smooth}'")
        if self.smooth_kernel > 1 and self.smooth_kernel % 2 == 0:
            raise ConfigError(
                f"evaluate.smooth_kernel must be 0/1 (off) or odd, found {self.smooth_kernel}"
            )
        if (
            self.smooth_kernel < 0
            or self.batch_size < 1
            or self.roc_bins < 16
            or self.roc_points < 2
            or self.read_threads < 0
        ):
            raise ConfigError(
                "evaluate: smooth_kernel >= 0, batch_size >= 1, roc_bins >= 16, roc_points >= 2, "
                f"read_threads >= 0 expected; found {self.smooth_kernel}, {self.batch_size}, "
                f"{self.roc_bins}, {self.roc_points}, {self.read_threads}"
            )
        if not 0.0 < self.max_fpr < 1.0:
            raise ConfigError(f"evaluate.max_fpr must be in (0, 1), found {self.max_fpr}")


@dataclass
class GridSample:
    name: str
    image: np.ndarray
    label: np.ndarray
    raw: np.ndarray
    reconstruction: np.ndarray | None = None


@dataclass
class EvalResult:
    """Everything the evaluation accumulated; ``metrics()`` turns it into metrics.json."""

    hist: ScoreHistogram
    summary: RocSummary
    label_free_threshold: float
    lf_counts: dict[str, int]
    group_pixels: dict[str, int]
    unknown_ids: dict[int, int]
    per_image: pd.DataFrame
    grid: list[GridSample] = field(default_factory=list)
    n_images: int = 0
    palette: np.ndarray | None = None

    @property
    def raw_min(self) -> float | None:
        return self.hist.lo_seen if math.isfinite(self.hist.lo_seen) else None

    @property
    def raw_max(self) -> float | None:
        return self.hist.hi_seen if math.isfinite(self.hist.hi_seen) else None

    def label_free_pct(self) -> tuple[float | None, float | None]:
        """(Ground %, Vegetation %) at the model's label-free threshold; None where the test set
        has no pixel of that group."""
        lf, px = self.lf_counts, self.group_pixels
        return _pct(lf["ground_low"], px["ground"]), _pct(lf["vegetation_high"], px["vegetation"])

    def normalise(self, raw: np.ndarray | float) -> np.ndarray:
        """Min-max over the test set's ground and vegetation pixels, clipped to [0, 1]."""
        lo, hi = self.raw_min or 0.0, self.raw_max or 1.0
        span = hi - lo if hi > lo else 1.0
        return np.clip((np.asarray(raw, np.float64) - lo) / span, 0.0, 1.0)

    def roc_table(self, n_points: int) -> pd.DataFrame:
        """ROC points (``fpr, tpr, threshold``; threshold min-max normalised), a few hundred rows."""
        if self.summary.auroc is None:
            return pd.DataFrame({"fpr": [], "tpr": [], "threshold": []})
        curve = roc_curve(self.hist)
        idx = downsample(curve, n_points)
        return pd.DataFrame(
            {
                "fpr": curve.fpr[idx],
                "tpr": curve.tpr[idx],
                "threshold": self.normalise(curve.threshold[idx]),
            }
        )


@dataclass
class _Tally:
    """What :func:`evaluate` accumulates over the test set's images, batch by batch."""

    scorer: Scorer
    opts: EvalOptions
    lut: np.ndarray
    threshold: float
    grid_at: set[int]
    hist: ScoreHistogram = field(init=False)
    lf: dict[str, int] = field(
        default_factory=lambda: dict.fromkeys(
            ("ground_low", "vegetation_high", "shadow_ground", "shadow_ground_high"), 0
        )
    )
    groups: np.ndarray = field(default_factory=lambda: np.zeros(len(GROUP_NAMES), np.int64))
    unknown: np.ndarray = field(default_factory=lambda: np.zeros(256, np.int64))
    rows: list[dict] = field(default_factory=list)
    grid: list[GridSample] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.hist = ScoreHistogram(Binning(bins=self.opts.roc_bins, lo=0.0, hi=1.0, scale="sqrt"))

    def add_batch(self, batch: list[tuple[int, Any, np.ndarray, np.ndarray, np.ndarray | None]]):
        """Score one batch of same-sized images (index, sample, image, label, shadow mask)."""
        images = np.stack([b[2] for b in batch])
        raw_maps = np.asarray(self.scorer.error_maps(images), np.float32)
        if raw_maps.shape[0] != len(batch) or raw_maps.ndim != 3:
            raise InputError(
                f"scorer returned error maps of shape {raw_maps.shape} for {len(batch)} images"
            )
        if not np.isfinite(raw_maps).all():
            bad = [
                b[1].name for b, r in zip(batch, raw_maps, strict=True) if not np.isfinite(r).all()
            ]
            raise InputError(f"the model gave non-finite errors for image(s) {', '.join(bad)}")
        for (k, sample, image, label, shadow), raw in zip(batch, raw_maps, strict=True):
            raw = _to_label_resolution(_smooth(raw, self.opts), label.shape)
            self._add_image(sample.name, raw, label, shadow)
            if k in self.grid_at:
                self.grid.append(GridSample(sample.name, image, label, raw))

    def _add_image(
        self, name: str, raw: np.ndarray, label: np.ndarray, shadow: np.ndarray | None
    ) -> None:
        g = self.lut[label]
        self.groups += np.bincount(g.ravel(), minlength=len(GROUP_NAMES))
        if (g == UNKNOWN).any():
            self.unknown += np.bincount(label[g == UNKNOWN], minlength=256)
        ground, veg = g == GROUND, g == VEGETATION
        r_ground, r_veg = raw[ground], raw[veg]
        self.hist.add(r_ground, r_veg)
        # label-free risk only where it is counted (cheaper than the whole map)
        risk_g = np.asarray(self.scorer.calibrated(r_ground))
        self.lf["ground_low"] += int((risk_g < self.threshold).sum())
        risk_v = np.asarray(self.scorer.calibrated(r_veg))
        self.lf["vegetation_high"] += int((risk_v >= self.threshold).sum())
        if shadow is not None:
            in_shadow = shadow[ground]
            self.hist.add_subset(SHADOW, r_ground[in_shadow])
            self.lf["shadow_ground"] += int(in_shadow.sum())
            self.lf["shadow_ground_high"] += int((risk_g[in_shadow] >= self.threshold).sum())
        self.rows.append(
            {
                "image": name,
                "ground_pixels": int(r_ground.size),
                "vegetation_pixels": int(r_veg.size),
                "ground_mean_error": float(r_ground.mean()) if r_ground.size else math.nan,
                "vegetation_mean_error": float(r_veg.mean()) if r_veg.size else math.nan,
            }
        )


def evaluate(testset: TestSet, scorer: Scorer, opts: EvalOptions) -> EvalResult:
    """Run ``scorer`` over every image of ``testset`` and accumulate the metrics, streaming."""
    opts.validate()
    samples = testset.samples[: opts.max_images] if opts.max_images > 0 else testset.samples
    grid_at = set(
        np.linspace(0, len(samples) - 1, min(opts.n_samples, len(samples)))
        .round()
        .astype(int)
        .tolist()
    )
    tally = _Tally(
        scorer, opts, testset.class_map.lut(), _label_free_threshold(scorer.calibration), grid_at
    )
    batch: list = []
    read = functools.partial(read_sample, label_resize=opts.label_resize)
    loaded = _prefetch(samples, read, opts.read_threads, depth=2 * opts.batch_size)
    for k, (sample, (image, label, shadow)) in enumerate(
        tqdm(loaded, total=len(samples), desc="evaluate", unit="img")
    ):
        if batch and (len(batch) >= opts.batch_size or batch[0][2].shape != image.shape):
            tally.add_batch(batch)
            batch = []
        batch.append((k, sample, image, label, shadow))
    if batch:
        tally.add_batch(batch)
    for gs in tally.grid:
        gs.reconstruction = np.asarray(scorer.reconstruct(gs.image[None]))[0]
    return _result(testset, tally, opts, len(samples))


_PER_IMAGE_COLUMNS = (
    "image",
    "ground_pixels",
    "vegetation_pixels",
    "ground_mean_error",
    "vegetation_mean_error",
)


def _result(testset: TestSet, tally: _Tally, opts: EvalOptions, n_images: int) -> EvalResult:
    unknown_ids = {int(i): int(tally.unknown[i]) for i in np.flatnonzero(tally.unknown)}
    if unknown_ids:
        log.warning(
            "label ids not in the class map (%s) were ignored: %s",
            testset.class_map.source,
            ", ".join(f"{i} ({n} px)" for i, n in unknown_ids.items()),
        )
    summary = summarize(tally.hist, max_fpr=opts.max_fpr)
    if summary.undefined_reason:
        log.warning("AUROC undefined for %s: %s", testset.root, summary.undefined_reason)
    log.info(
        "evaluated %d images, %d ground and %d vegetation pixels",
        n_images,
        tally.hist.n_neg,
        tally.hist.n_pos,
    )
    return EvalResult(
        hist=tally.hist,
        summary=summary,
        label_free_threshold=tally.threshold,
        lf_counts=tally.lf,
        group_pixels={n: int(c) for n, c in zip(GROUP_NAMES, tally.groups, strict=True)},
        unknown_ids=unknown_ids,
        per_image=pd.DataFrame(tally.rows, columns=list(_PER_IMAGE_COLUMNS)),
        grid=tally.grid,
        n_images=n_images,
        palette=testset.class_map.palette(),
    )


def _prefetch(items: list, fn: Callable, threads: int, depth: int) -> Iterator[tuple[Any, Any]]:
    """Yield ``(item, fn(item))`` in order, reading up to ``depth`` items ahead in threads.

    Decoding images releases the GIL, so reading overlaps the scoring; at most ``depth`` decoded
    samples are held, keeping memory independent of the test set's size.
    """
    if threads <= 0:
        for it in items:
            yield it, fn(it)
        return
    with ThreadPoolExecutor(max_workers=threads, thread_name_prefix="read") as pool:
        pending: deque = deque()
        source = iter(items)
        for it in itertools.islice(source, depth):
            pending.append((it, pool.submit(fn, it)))
        while pending:
            it, fut = pending.popleft()
            nxt = next(source, None)
            if nxt is not None:
                pending.append((nxt, pool.submit(fn, nxt)))
            yield it, fut.result()


def _label_free_threshold(calibration: dict) -> float:
    thr = calibration.get("threshold") if isinstance(calibration, dict) else None
    if thr is None or not 0.0 <= float(thr) <= 1.0:
        raise InputError(
            f"model calibration has no label-free 'threshold' in [0, 1]; found keys "
            f"{', '.join(sorted(calibration)) if isinstance(calibration, dict) else calibration!r}"
        )
    return float(thr)


def _smooth(raw: np.ndarray, opts: EvalOptions) -> np.ndarray:
    k = opts.smooth_kernel
    if k <= 1:
        return raw
    if opts.smooth == "gaussian":
        return cv2.GaussianBlur(raw, (k, k), 0, borderType=cv2.BORDER_REFLECT)
    return cv2.blur(raw, (k, k), borderType=cv2.BORDER_REFLECT)


def _to_label_resolution(raw: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    if raw.shape == shape:
        return raw
    return cv2.resize(raw, (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)


def _pct(num: int, den: int) -> float | None:
    return None if den == 0 else 100.0 * num / den


def _r(x: float | None, nd: int = 6) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), nd)


def shadow_high_risk_pct(result: EvalResult) -> float | None:
    """Share (%) of the shadowed ground pixels at or above theta*; None without shadow masks or
    without a theta*."""
    shadow_hist = result.hist.subsets.get(SHADOW)
    if shadow_hist is None or result.summary.theta_edge is None:
        return None
    share = share_at_or_above(shadow_hist, result.summary.theta_edge)
    return None if share is None else 100 * share


def metrics(result: EvalResult, scorer: Scorer, model: dict, testset: dict) -> dict:
    """The metrics.json document: the paper's figures, label-free figures, shadows, provenance."""
    s, lf = result.summary, result.lf_counts
    lf_ground, lf_vegetation = result.label_free_pct()
    theta_raw = s.theta
    shadow_high = shadow_high_risk_pct(result)
    theta_cal = (
        None
        if theta_raw is None
        else float(np.asarray(scorer.calibrated(np.array([theta_raw], np.float32)))[0])
    )
    pim = result.per_image
    return {
        "auroc": _r(s.auroc),
        "auroc_undefined_reason": s.undefined_reason,
        "ground_pct": _r(s.ground_pct, 3),
        "vegetation_pct": _r(s.vegetation_pct, 3),
        "theta_star": _r(None if theta_raw is None else float(result.normalise(theta_raw))),
        "theta_star_raw": _r(theta_raw, 8),
        "theta_star_calibrated": _r(theta_cal),
        f"tpr_at_{round(100 * s.max_fpr)}pct_fpr": _r(
            None if s.tpr_at_fpr is None else 100 * s.tpr_at_fpr, 3
        ),
        "label_free": {
            "threshold": _r(result.label_free_threshold),
            "ground_pct": _r(lf_ground, 3),
            "vegetation_pct": _r(lf_vegetation, 3),
            "shadow_ground_high_risk_pct": _r(
                _pct(lf["shadow_ground_high"], lf["shadow_ground"]), 3
            ),
        },
        "shadow": {
            "shadow_ground_pixels": int(lf["shadow_ground"]),
            "shadow_ground_high_risk_pct": _r(shadow_high, 3),
            "ground_pct": _r(s.ground_pct, 3),
        },
        "normalisation": {
            "min_max_over": "ground and vegetation pixels of the test set",
            "raw_min": _r(result.raw_min, 8),
            "raw_max": _r(result.raw_max, 8),
        },
        "per_image_mean_error": {
            "ground": _r(
                float(np.nanmean(pim["ground_mean_error"]))
                if pim["ground_mean_error"].notna().any()
                else None,
                8,
            ),
            "vegetation": _r(
                float(np.nanmean(pim["vegetation_mean_error"]))
                if pim["vegetation_mean_error"].notna().any()
                else None,
                8,
            ),
        },
        "pixels": dict(result.group_pixels),
        "unknown_label_ids": {str(k): v for k, v in result.unknown_ids.items()},
        "n_images": result.n_images,
        "model": model,
        "testset": testset,
    }


SEED_FIGURES = ("auroc", "ground_pct", "vegetation_pct")


def seed_models(model_path: Path) -> list[Path]:
    """The further seeds' model files beside ``model_path`` (``seeds/seed_<s>/model.pt``), by seed."""
    folder = Path(model_path).parent / "seeds"
    found = [p for p in folder.glob("seed_*/model.pt")] if folder.is_dir() else []

    def seed(p: Path) -> int:
        tail = p.parent.name[len("seed_") :]
        return int(tail) if tail.isdigit() else 1 << 30

    return sorted(found, key=seed)


def aggregate_seeds(docs: list[dict]) -> dict:
    """Mean and sample std (ddof 1; 0 for one seed) of the headline figures over seed metrics.

    Undefined figures (None) are left out of their mean; ``n`` counts the documents.
    """
    out: dict = {"n": len(docs), "values": []}
    for d in docs:
        out["values"].append(
            {"seed": (d.get("model") or {}).get("seed"), **{k: d.get(k) for k in SEED_FIGURES}}
        )
    for key in SEED_FIGURES:
        vals = np.array([d[key] for d in docs if d.get(key) is not None], np.float64)
        out[key] = {
            "mean": _r(float(vals.mean())) if vals.size else None,
            "std": _r(float(vals.std(ddof=1)) if vals.size > 1 else 0.0) if vals.size else None,
        }
    return out


def write_outputs(
    out: Path, result: EvalResult, doc: dict, opts: EvalOptions, title: str = ""
) -> None:
    """Write ``metrics.json``, ``roc.csv`` and ``figures/`` into the folder ``out`` (must exist)."""
    out = Path(out)
    (out / "metrics.json").write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n")
    roc = result.roc_table(opts.roc_points)
    roc.to_csv(out / "roc.csv", index=False, float_format="%.6g")
    figs = out / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    result.per_image.to_csv(figs / "per_image.csv", index=False, float_format="%.8g")
    error_histograms(result.per_image, figs / "error_histograms.png", opts.hist_bins, title)
    roc_figure(roc, doc, figs / "roc.png", title)
    if result.grid:
        sample_grid(result, figs / "samples.png", title)
    log.info("wrote %s (metrics.json, roc.csv with %d points, figures/)", out, len(roc))


# ---- figures (matplotlib, Agg) ------------------------------------------------------------------


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def error_histograms(per_image: pd.DataFrame, path: Path, bins: int = 30, title: str = "") -> None:
    """The paper's Fig. 5: histograms of per-image mean raw error inside ground and vegetation."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 3.6), dpi=120)
    g = per_image["ground_mean_error"].dropna().to_numpy()
    v = per_image["vegetation_mean_error"].dropna().to_numpy()
    both = np.r_[g, v]
    edges = (
        np.linspace(
            both.min(), both.max() if both.max() > both.min() else both.min() + 1e-6, bins + 1
        )
        if both.size
        else bins
    )
    if g.size:
        ax.hist(g, bins=edges, alpha=0.6, color="#aa7850", label=f"ground ({g.size} images)")
    if v.size:
        ax.hist(v, bins=edges, alpha=0.6, color="#288c28", label=f"vegetation ({v.size} images)")
    ax.set_xlabel("mean reconstruction error in region (squared error, per image)")
    ax.set_ylabel("images")
    ax.set_title(title or "per-image mean error")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def roc_figure(roc: pd.DataFrame, doc: dict, path: Path, title: str = "") -> None:
    """ROC curve with theta* and the label-free operating point marked."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(4.5, 4.5), dpi=120)
    ax.plot([0, 1], [0, 1], ls=":", color="grey", lw=1)
    if len(roc):
        ax.plot(roc["fpr"], roc["tpr"], color="C0", label=f"AUROC {doc['auroc']:.3f}")
        g, v = doc["ground_pct"], doc["vegetation_pct"]
        ax.plot(1 - g / 100, v / 100, "o", color="C3", label=f"theta* {doc['theta_star']:.3f}")
        lf = doc["label_free"]
        if lf["ground_pct"] is not None and lf["vegetation_pct"] is not None:
            ax.plot(
                1 - lf["ground_pct"] / 100,
                lf["vegetation_pct"] / 100,
                "s",
                color="C2",
                label=f"label-free {lf['threshold']:.3f}",
            )
    else:
        ax.text(
            0.5, 0.5, f"AUROC undefined:\n{doc['auroc_undefined_reason']}", ha="center", va="center"
        )
    ax.set_xlabel("FPR (ground flagged high-risk)")
    ax.set_ylabel("TPR (vegetation flagged high-risk)")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_title(title or "ROC")
    if ax.get_legend_handles_labels()[0]:  # an undefined ROC draws no curve to name
        ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def sample_grid(result: EvalResult, path: Path, title: str = "") -> None:
    """The paper's Fig. 6: image, reconstruction, error map (min-max normalised), labels."""
    plt = _plt()
    n = len(result.grid)
    fig, axes = plt.subplots(n, 4, figsize=(12, 2.2 * n + 0.4), dpi=100, squeeze=False)
    pal = result.palette if result.palette is not None else np.zeros((256, 3), np.uint8)
    for row, gs in zip(axes, result.grid, strict=True):
        err = result.normalise(gs.raw)
        panels = (gs.image, gs.reconstruction, err, pal[gs.label])
        for ax, img, name in zip(
            row, panels, ("image", "reconstruction", "error (min-max)", "labels"), strict=True
        ):
            if img is None:
                ax.set_axis_off()
                continue
            if name.startswith("error"):
                ax.imshow(img, cmap="inferno", vmin=0.0, vmax=1.0)
            else:
                ax.imshow(np.clip(img, 0, 255 if img.dtype == np.uint8 else 1))
            ax.set_xticks([])
            ax.set_yticks([])
            if row is axes[0]:
                ax.set_title(name)
        row[0].set_ylabel(gs.name, fontsize=7)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
