"""Site adaptation curve: a model of one site, adapted with the labels of the first N seconds of a
new site's driving, scored on the new site's test set (AUROC against seconds of new driving).

At 0 s the source model is scored as it is; at N > 0 s every seed adapts it
(``train.init_from`` semantics: MAP adaptation of a density model, fine-tuning of a VAE) with
``train.drive_seconds = N``. The last point, "all", adapts with the whole drive.
"""

from __future__ import annotations

import dataclasses
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from terrainrisk.core.atomic import atomic_dir
from terrainrisk.core.errors import ConfigError
from terrainrisk.eval.evaluation import ModelScorer, evaluate, shadow_high_risk_pct
from terrainrisk.eval.model_evaluation import EvaluateConfig, TestsetConfig
from terrainrisk.eval.testsets import open_testset
from terrainrisk.learn.dataset import load_site_frames
from terrainrisk.learn.density import FeatureCache, share_feature_cache
from terrainrisk.learn.model import ModelConfig, check_input_size
from terrainrisk.learn.risk import LoadedModel, load_model
from terrainrisk.learn.site_training import adapt_once, limit_drive, seconds_into_drive
from terrainrisk.learn.training import TrainConfig

log = logging.getLogger(__name__)


@dataclass
class AdaptConfig:
    """The ``adapt`` params section (conf/adapt/default.yaml)."""

    variant: str = "density"
    """Model variant (a key of ``model``) whose adaptation curve is measured."""
    seconds: list[float] = field(default_factory=lambda: [0.0, 5.0, 10.0, 30.0])
    """Seconds of new-site driving used (0 = the source model as it is)."""
    seeds: int = 2
    """Seeds per point (train.seed, train.seed + 1, ...): each point is mean +- std."""
    max_images: int = 0
    """Score only the first N test images per point (0 = all)."""

    def validate(self) -> None:
        if not self.seconds or any(s < 0 for s in self.seconds):
            raise ConfigError(
                f"params 'adapt.seconds': expected a non-empty list of values >= 0, found "
                f"{self.seconds}"
            )
        if self.seeds < 1:
            raise ConfigError(f"params 'adapt.seeds': expected >= 1, found {self.seeds}")


@dataclass
class AdaptPair:
    """One entry of ``dataset.adaptation``: adapt ``source``'s model to ``target``."""

    source: str = "???"
    """Training site whose model is adapted."""
    target: str = "???"
    """New site: its labels (data/labels/<target>) adapt, its test set scores."""
    testset: str = "???"
    """Key of ``dataset.testsets`` with the new site's labelled test set."""


def _score(loaded: LoadedModel, testset, ev: EvaluateConfig, ts_cfg: TestsetConfig,
           max_images: int) -> dict:  # fmt: skip
    opts = dataclasses.replace(ev.options(ts_cfg), n_samples=0, max_images=max_images)
    result = evaluate(testset, ModelScorer(loaded, batch_size=ev.batch_size), opts)
    s = result.summary
    shadow = shadow_high_risk_pct(result)
    lf_ground, lf_vegetation = result.label_free_pct()
    # at theta* (the test labels' best threshold, the paper's figures) and at the model's own
    # label-free threshold: an adapted model is calibrated again on the new drive's frames, so the
    # second pair shows whether the threshold a user would deploy holds there
    return {"auroc": s.auroc, "ground_pct": s.ground_pct, "vegetation_pct": s.vegetation_pct,
            "shadow_ground_high_pct": np.nan if shadow is None else shadow,
            "lf_ground_pct": np.nan if lf_ground is None else lf_ground,
            "lf_vegetation_pct": np.nan if lf_vegetation is None else lf_vegetation}  # fmt: skip


def adaptation_curve(
    model_cfg: ModelConfig,
    train_cfg: TrainConfig,
    cfg: AdaptConfig,
    ev: EvaluateConfig,
    ts_cfg: TestsetConfig,
    source_model: Path,
    target: str,
    labels: Path,
) -> pd.DataFrame:
    """One row per (seconds, seed): frames used, AUROC, Ground %, Vegetation % and the share of
    shadowed ground flagged at theta* (NaN where the test set has no shadow masks), and Ground %
    and Vegetation % at the model's label-free threshold (``lf_*``)."""
    cfg.validate()
    input_size = check_input_size(model_cfg, train_cfg.input_size)
    testset = open_testset(Path(ts_cfg.path), class_map=ts_cfg.class_map or ev.class_map)
    data = load_site_frames(labels, target, train_cfg.min_mask_share)
    drive_s = float(seconds_into_drive(data.frames).max())
    rows = []
    # every point and seed scores the same test images, and the seeds of a point adapt on the
    # same frames: a density model's features of each are computed once
    cache = FeatureCache()
    source = load_model(source_model)
    share_feature_cache(source.model, cache)
    base = _score(source, testset, ev, ts_cfg, cfg.max_images)
    rows += [{"seconds": 0.0, "seed": None, "frames": 0, **base}]
    for seconds in sorted(s for s in cfg.seconds if s > 0):
        if seconds > drive_s + 1e-9 and rows[-1]["seconds"] >= drive_s:
            log.warning("adapt: %g s asked, the drive of %s has %.1f s; point left out", seconds,
                        target, drive_s)  # fmt: skip
            continue
        use = min(seconds, drive_s)
        subset = limit_drive(data, use)
        for k in range(cfg.seeds):
            seed_cfg = dataclasses.replace(train_cfg, seed=train_cfg.seed + k, drive_seconds=use,
                                           init_from=str(source_model))  # fmt: skip
            loaded = adapt_once(model_cfg, seed_cfg, subset, input_size, cache)
            figures = _score(loaded, testset, ev, ts_cfg, cfg.max_images)
            rows.append({"seconds": use, "seed": seed_cfg.seed, "frames": len(subset.frames),
                         **figures})  # fmt: skip
            log.info("adapt %s: %.0f s (%d frames), seed %d: AUROC %.3f", target, use,
                     len(subset.frames), seed_cfg.seed, figures["auroc"] or float("nan"))  # fmt: skip
    return pd.DataFrame(rows)


def summarise(curve: pd.DataFrame) -> pd.DataFrame:
    """Mean and sample std of the figures per seconds value."""
    g = curve.groupby("seconds")
    out = g[["auroc", "ground_pct", "vegetation_pct", "shadow_ground_high_pct", "lf_ground_pct",
             "lf_vegetation_pct"]].agg(["mean", "std"])  # fmt: skip
    out.columns = [f"{a}_{b}" for a, b in out.columns]
    out.insert(0, "frames", g["frames"].max())
    out.insert(1, "seeds", g["auroc"].count())
    # one seed (the source at 0 s) has no spread; a test set without shadow masks has no shadow
    # figure, and its std stays NaN with its mean
    has_shadow = out["shadow_ground_high_pct_mean"].notna()
    out.loc[has_shadow, "shadow_ground_high_pct_std"] = out.loc[
        has_shadow, "shadow_ground_high_pct_std"
    ].fillna(0.0)
    zero_std = ["auroc", "ground_pct", "vegetation_pct", "lf_ground_pct", "lf_vegetation_pct"]
    return out.reset_index().fillna({f"{c}_std": 0.0 for c in zero_std})


def curve_figure(summary: pd.DataFrame, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.4), dpi=120)
    ax.errorbar(summary["seconds"], summary["auroc_mean"], yerr=summary["auroc_std"], marker="o",
                capsize=3)  # fmt: skip
    ax.set_xlabel("seconds of new-site driving used")
    ax.set_ylabel("AUROC on the new site's test set")
    ax.set_ylim(max(0.0, float(np.nanmin(summary["auroc_mean"])) - 0.1), 1.0)
    ax.grid(alpha=0.3)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def write_curve(out: Path, curve: pd.DataFrame, pair: str, variant: str) -> dict:
    """``curve.csv`` (every seed), ``summary.csv``, ``curve.png`` and ``metrics.json`` into ``out``."""
    summary = summarise(curve)
    doc = {
        "pair": pair,
        "variant": variant,
        "points": [
            {k: (None if pd.isna(v) else float(v)) for k, v in r.items()}
            for r in summary.to_dict("records")
        ],
    }
    with atomic_dir(out) as tmp:
        curve.to_csv(tmp / "curve.csv", index=False, float_format="%.6g")
        summary.to_csv(tmp / "summary.csv", index=False, float_format="%.6g")
        curve_figure(summary, tmp / "curve.png", f"{variant}: {pair.replace('_to_', ' -> ')}")
        (tmp / "metrics.json").write_text(json.dumps(doc, indent=2) + "\n")
    return doc
