"""The evaluate stage end to end with a tiny real model file written through the model's own API."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
import yaml
from test_eval import make_testset

from stages._cli import run_main
from stages.evaluate import main
from terrainrisk.learn.model import ModelConfig, TerrainVAE, arch_dict
from terrainrisk.learn.risk import MODEL_FORMAT, MODEL_FORMAT_VERSION, calibrate


def _write_model(path: Path, version: int = MODEL_FORMAT_VERSION) -> None:
    torch.manual_seed(0)
    cfg = ModelConfig(backbone="resnet18", bottleneck=8, decoder_channels=[8, 8], norm="group")
    model = TerrainVAE(cfg, (16, 16)).eval()
    errors = np.random.default_rng(0).gamma(2.0, 0.01, 5000)
    obj = {
        "format": MODEL_FORMAT,
        "format_version": version,
        "arch": arch_dict(cfg, (16, 16)),
        "state_dict": model.state_dict(),
        "normalization": {
            "mean": model.mean.flatten().tolist(),
            "std": model.std.flatten().tolist(),
        },
        "calibration": calibrate(errors, [50, 95, 99]),
        "site": "arroyo",
        "provenance": {"git_commit": "abc", "params": {"model": {"bottleneck": 8}}},
    }
    torch.save(obj, path)


def _params(tmp_path: Path, root: Path) -> Path:
    params = tmp_path / "params.yaml"
    doc = {"dataset": {"testsets": {"arroyo": {"path": str(root)}}}, "evaluate": {"n_samples": 2}}
    params.write_text(yaml.safe_dump(doc))
    return params


def test_stage_with_a_real_model_file(tmp_path: Path) -> None:
    root = make_testset(tmp_path / "ts", n=3)
    model = tmp_path / "model.pt"
    _write_model(model)
    out = tmp_path / "eval" / "arroyo__arroyo"
    argv = [
        "--params",
        str(_params(tmp_path, root)),
        "--model",
        str(model),
        "--testset-id",
        "arroyo",
        "--out",
        str(out),
    ]
    assert run_main(main, argv) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["model"]["site"] == "arroyo" and m["model"]["bottleneck"] == 8
    assert m["model"]["input_size"] == [16, 16]
    assert (
        m["model"]["provenance"]["git_commit"] == "abc" and "params" not in m["model"]["provenance"]
    )
    assert 0.0 <= m["auroc"] <= 1.0
    assert m["label_free"]["threshold"] == pytest.approx(
        m["model"]["calibration"]["threshold"], abs=1e-6
    )
    assert m["n_images"] == 3 and m["testset"]["index_source"] == "index.parquet"
    assert len(pd.read_csv(out / "roc.csv")) >= 2
    assert (out / "figures" / "samples.png").is_file()


def test_stage_rejects_a_model_of_another_version(tmp_path: Path, capsys) -> None:
    root = make_testset(tmp_path / "ts", n=1)
    model = tmp_path / "model.pt"
    _write_model(model, version=99)
    out = tmp_path / "o"
    argv = [
        "--params",
        str(_params(tmp_path, root)),
        "--model",
        str(model),
        "--testset-id",
        "arroyo",
        "--out",
        str(out),
    ]
    assert run_main(main, argv) == 2
    assert "format_version" in capsys.readouterr().err
    assert not out.exists()
