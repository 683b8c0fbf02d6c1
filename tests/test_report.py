"""The report stage: Table I layout from evaluate outputs, undefined AUROC, ROC figures, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest
import yaml
from test_eval import IntensityScorer, NoiseScorer, PerfectScorer, make_testset

from stages._cli import run_main
from stages.report import main
from terrainrisk.core.errors import InputError
from terrainrisk.eval.evaluation import aggregate_seeds
from terrainrisk.eval.model_evaluation import EvaluateConfig, TestsetConfig
from terrainrisk.eval.model_evaluation import evaluate_model_file as run_evaluate
from terrainrisk.eval.report import ReportConfig
from terrainrisk.eval.report import write_report as run


def _evals(tmp_path: Path) -> Path:
    """eval/<site>__<testset> for two 'models' (sites) on two test sets."""
    sets = {
        "arroyo": make_testset(tmp_path / "ts_a", n=2),
        "mojave": make_testset(tmp_path / "ts_m", n=2, shadow=False),
    }
    scorers = {"arroyo": IntensityScorer(), "mojave": NoiseScorer()}
    for site, scorer in scorers.items():
        for ts_id, root in sets.items():

            def factory(path, cfg, scorer=scorer, site=site):
                return scorer, {"site": site, "backbone": "resnet18", "bottleneck": 256}

            run_evaluate(EvaluateConfig(n_samples=1), TestsetConfig(path=str(root)), ts_id,
                         tmp_path / "m.pt", tmp_path / "eval" / f"{site}__{ts_id}", factory)  # fmt: skip
    return tmp_path / "eval"


def test_report_table1_layout_and_figures(tmp_path: Path) -> None:
    eval_dir = _evals(tmp_path)
    out = tmp_path / "reports"
    run(ReportConfig(testsets=["mojave"]), eval_dir, out)
    df = pd.read_csv(out / "table1.csv")
    assert list(df.columns[:4]) == ["variant", "model", "bottleneck", "train_set"]
    assert df["train_set"].tolist() == ["arroyo", "mojave"]
    # test set order from config: mojave first
    assert df.columns[4].startswith("mojave_")
    a = df.set_index("train_set").loc["arroyo"]
    m_aa = json.loads((eval_dir / "arroyo__arroyo" / "metrics.json").read_text())
    assert a["arroyo_auroc"] == pytest.approx(m_aa["auroc"], abs=1e-6)
    assert a["mojave_auroc"] == pytest.approx(1.0)  # no shadows there: labels-as-error
    assert a["arroyo_ground_pct"] == pytest.approx(m_aa["ground_pct"], abs=1e-4)
    assert a["arroyo_shadow_ground_high_pct"] == pytest.approx(100.0)
    assert pd.isna(a["mojave_shadow_ground_high_pct"])  # that set has no shadow masks
    assert a["arroyo_tpr_at_fpr_pct"] == pytest.approx(m_aa["tpr_at_5pct_fpr"])
    md = (out / "table1.md").read_text()
    assert (
        "| Model | Architecture | Train set | Seeds | mojave Ground % | mojave Vegetation % "
        "| mojave AUROC |" in md
    )
    assert (
        "| vae | resnet18/256 | arroyo | 1 |" in md
        and "1.000 |" in md
        and "0.000" not in md.split("##")[0]
    )
    assert "label-free" in md and "shadowed ground high-risk %" in md
    assert "0.888" in md  # the paper's reference table
    assert "| vae | resnet18/256 | mojave | mojave | in-site | 1.000 | 100.0 | 100.0 | met |" in md
    assert (
        "| vae | resnet18/256 | mojave | arroyo | cross-site | 0.980 | 97.0 | 100.0 | met |" in md
    )
    for site in ("arroyo", "mojave"):
        assert (out / "figures" / f"roc_{site}.png").stat().st_size > 0


def test_report_shows_undefined_auroc_with_reason(tmp_path: Path) -> None:
    root = make_testset(tmp_path / "ts", n=1, shadow=False)
    out_eval = tmp_path / "eval" / "arroyo__arroyo"
    run_evaluate(EvaluateConfig(), TestsetConfig(path=str(root)), "arroyo", tmp_path / "m.pt", out_eval,
                 lambda p, c: (PerfectScorer(), {"site": "arroyo", "backbone": "resnet50", "bottleneck": 512}))  # fmt: skip
    doc = json.loads((out_eval / "metrics.json").read_text())
    doc.update(
        auroc=None,
        ground_pct=None,
        vegetation_pct=None,
        auroc_undefined_reason="no vegetation pixels in the test set",
    )
    doc["seeds"] = aggregate_seeds([doc])
    (out_eval / "metrics.json").write_text(json.dumps(doc))
    run(ReportConfig(paper_reference=False), tmp_path / "eval", tmp_path / "reports")
    md = (tmp_path / "reports" / "table1.md").read_text()
    assert "| vae | resnet50/512 | arroyo | 1 | n/a | n/a | n/a |" in md
    assert "AUROC undefined (no vegetation pixels in the test set)" in md
    assert "0.888" not in md


def test_report_bad_input(tmp_path: Path, capsys) -> None:
    (tmp_path / "eval").mkdir()
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump({"report": {}}))
    argv = ["--params", str(params), "--eval", str(tmp_path / "eval"), "--out", str(tmp_path / "r")]
    assert run_main(main, argv) == 2
    assert "no evaluations" in capsys.readouterr().err
    bad = tmp_path / "eval" / "a__b"
    bad.mkdir()
    (bad / "metrics.json").write_text("{not json")
    with pytest.raises(InputError, match="a__b/metrics.json"):
        run(ReportConfig(), tmp_path / "eval", tmp_path / "r")
    assert not (tmp_path / "r" / "table1.md").exists()
    assert run_main(main, [*argv, "report.decimals=9"]) == 2
    assert "report.decimals" in capsys.readouterr().err


def test_density_architecture_names_features_and_input_size() -> None:
    from terrainrisk.eval.report import _density_name

    entry = {"components": 6, "features": ["lc_inv_centred", "L_std5"], "input_size": [192, 320]}
    assert _density_name(entry) == "gmm6 lc_inv_centred+L_std5 @192x320"
    assert _density_name({"components": 2, "features": ["L"]}) == "gmm2 L"
