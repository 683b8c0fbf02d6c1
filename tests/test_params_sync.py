"""params.yaml must be exactly what composing conf/ gives (it is committed, never edited by hand)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from terrainrisk.core.config import read_params

ROOT = Path(__file__).resolve().parent.parent


def test_params_yaml_matches_conf():
    res = subprocess.run(
        [sys.executable, "tools/compose_params.py", "--check"],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert res.returncode == 0, (
        "params.yaml is out of date with conf/: run `make params` and commit params.yaml\n"
        + res.stderr
    )


def test_compose_detects_an_edit(tmp_path):
    """The check really fails when conf/ changes without regenerating params.yaml."""
    import shutil

    for name in ("conf", "tools", ".dvc"):
        shutil.copytree(ROOT / name, tmp_path / name)
    shutil.copy(ROOT / "params.yaml", tmp_path / "params.yaml")
    vehicle = tmp_path / "conf" / "vehicle" / "rzr.yaml"
    vehicle.write_text(vehicle.read_text().replace("tyre_width: 0.25", "tyre_width: 0.30"))
    res = subprocess.run(
        [sys.executable, "tools/compose_params.py", "--check"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
    )
    assert res.returncode == 1
    assert "make params" in res.stderr


def test_no_hydra_interpolations_in_conf():
    for path in (ROOT / "conf").rglob("*.yaml"):
        assert "${hydra:" not in path.read_text(), f"{path} uses a ${{hydra:...}} interpolation"


def test_every_stage_section_present():
    cfg = read_params(ROOT / "params.yaml")
    for key in (
        "dataset",
        "sites",
        "sensors",
        "vehicle",
        "model",
        "train",
        "simulate",
        "extract",
        "poses",
        "clouds",
        "labels",
        "score",
        "evaluate",
        "report",
    ):
        assert key in cfg, f"params.yaml lacks section {key}"
