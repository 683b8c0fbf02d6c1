"""The adaptation curve (adapt stage): points, seeds, the shadow share, the summary and the report."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from test_eval import make_testset
from test_train_fixture import make_site

from terrainrisk.eval.adaptation import AdaptConfig, adaptation_curve, summarise, write_curve
from terrainrisk.eval.model_evaluation import EvaluateConfig, TestsetConfig, evaluate_model_file
from terrainrisk.eval.report import ReportConfig, adaptation_markdown, load_adaptation, write_report
from terrainrisk.learn.model import ModelConfig
from terrainrisk.learn.site_training import train_site
from terrainrisk.learn.training import TrainConfig


def _source(tmp_path: Path) -> tuple[ModelConfig, TrainConfig, Path]:
    model_cfg = ModelConfig(kind="density", features=["L", "a", "b", "L_std5"], components=2,
                            pixels_per_frame=300)  # fmt: skip
    train_cfg = TrainConfig(input_size=[32, 64], seeds=1, grid_images=1)
    src = tmp_path / "models" / "s" / "density"
    train_site(model_cfg, train_cfg, "s", make_site(tmp_path / "labels" / "s", n=6), src,
               variant="density")  # fmt: skip
    return model_cfg, train_cfg, src / "model.pt"


def test_curve_points_seeds_shadow_share_and_report(tmp_path: Path, caplog) -> None:
    model_cfg, train_cfg, source = _source(tmp_path)
    target = make_site(tmp_path / "labels" / "t", n=8, seed=3)  # frames 0.1 s apart: a 0.7 s drive
    cfg = AdaptConfig(seconds=[0.0, 0.35, 0.7, 5.0], seeds=2)
    ts = TestsetConfig(path=str(make_testset(tmp_path / "ts", n=2)))
    curve = adaptation_curve(model_cfg, train_cfg, cfg, EvaluateConfig(), ts, source, "t", target)
    # 0 s: the source as it is, one row; 0.35 and 0.7 s: one row per seed; 5 s is past the drive's
    # end after a point at its end, so it is left out, with a warning
    assert curve["seconds"].tolist() == [0.0, 0.35, 0.35, 0.7, 0.7]
    assert curve["seed"].tolist()[1:] == [0, 1, 0, 1] and pd.isna(curve["seed"].iloc[0])
    assert curve["frames"].tolist() == [0, 4, 4, 8, 8]
    assert "5 s asked" in caplog.text
    shadow = curve["shadow_ground_high_pct"]
    assert shadow.between(0, 100).all()  # every point measures the test set's shadowed ground
    summary = summarise(curve)
    assert summary["seeds"].tolist() == [1, 2, 2]
    at = summary.set_index("seconds")
    assert at.loc[0.0, "auroc_std"] == 0.0 and at.loc[0.0, "shadow_ground_high_pct_std"] == 0.0
    two = curve[curve["seconds"] == 0.7]["shadow_ground_high_pct"]
    assert at.loc[0.7, "shadow_ground_high_pct_mean"] == pytest.approx(two.mean())
    assert at.loc[0.7, "shadow_ground_high_pct_std"] == pytest.approx(two.std(ddof=1), abs=1e-9)

    doc = write_curve(tmp_path / "eval" / "adaptation" / "s_to_t", curve, "s_to_t", "density")
    assert {"shadow_ground_high_pct_mean", "auroc_mean"} <= set(doc["points"][0])
    on_disk = json.loads((tmp_path / "eval/adaptation/s_to_t/metrics.json").read_text())
    assert on_disk == doc
    table = load_adaptation(tmp_path / "eval")
    md = adaptation_markdown(table, "shadow_ground_high_pct", 1)
    assert f"{at.loc[0.7, 'shadow_ground_high_pct_mean']:.1f} ±" in md and "0.7 s" in md


def test_label_free_figures_at_0_s_are_the_evaluate_stages_and_reach_the_report(
    tmp_path: Path,
) -> None:
    model_cfg, train_cfg, source = _source(tmp_path)
    target = make_site(tmp_path / "labels" / "t", n=8, seed=3)
    ts = TestsetConfig(path=str(make_testset(tmp_path / "ts", n=2)))
    curve = adaptation_curve(model_cfg, train_cfg, AdaptConfig(seconds=[0.0, 0.7], seeds=2),
                             EvaluateConfig(), ts, source, "t", target)  # fmt: skip
    # 0 s is the source model as it is: its label-free cell is the evaluate stage's (Table I's)
    doc = evaluate_model_file(EvaluateConfig(), ts, "t", source, tmp_path / "eval" / "s__t")
    base = curve.iloc[0]
    assert base["lf_ground_pct"] == pytest.approx(doc["label_free"]["ground_pct"], abs=1e-3)
    assert base["lf_vegetation_pct"] == pytest.approx(doc["label_free"]["vegetation_pct"], abs=1e-3)
    assert (
        curve[["lf_ground_pct", "lf_vegetation_pct"]].apply(lambda c: c.between(0, 100)).all().all()
    )
    summary = summarise(curve)
    assert {"lf_ground_pct_mean", "lf_ground_pct_std", "lf_vegetation_pct_std"} <= set(summary)
    assert summary.set_index("seconds").loc[0.0, "lf_vegetation_pct_std"] == 0.0

    write_curve(tmp_path / "eval" / "adaptation" / "s_to_t", curve, "s_to_t", "density")
    write_report(ReportConfig(), tmp_path / "eval", tmp_path / "reports")
    md = (tmp_path / "reports" / "table1.md").read_text()
    at = summary.set_index("seconds")
    assert "label-free threshold" in md
    want = f"{at.loc[0.7, 'lf_ground_pct_mean']:.1f} ± {at.loc[0.7, 'lf_ground_pct_std']:.1f} / "
    assert want in md


def test_shadow_share_is_na_without_shadow_masks(tmp_path: Path) -> None:
    model_cfg, train_cfg, source = _source(tmp_path)
    target = make_site(tmp_path / "labels" / "t", n=4, seed=3)
    ts = TestsetConfig(path=str(make_testset(tmp_path / "ts", n=2, shadow=False)))
    curve = adaptation_curve(model_cfg, train_cfg, AdaptConfig(seconds=[0.0, 0.3], seeds=1),
                             EvaluateConfig(), ts, source, "t", target)  # fmt: skip
    assert curve["shadow_ground_high_pct"].isna().all()
    summary = summarise(curve).assign(pair="s_to_t")
    assert summary["shadow_ground_high_pct_std"].isna().all()  # no spread of a missing figure
    assert np.isfinite(summary["auroc_std"]).all()
    assert "n/a" in adaptation_markdown(summary, "shadow_ground_high_pct")
    assert "n/a" not in adaptation_markdown(summary)
