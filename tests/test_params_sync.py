"""params.yaml must be exactly what composing conf/ gives when committed; a hand edit (the user's
ablation surface) is told apart from a stale compose and never silently overwritten."""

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


def _copy_repo(tmp_path: Path) -> None:
    import shutil

    for name in ("conf", "tools", ".dvc"):
        shutil.copytree(ROOT / name, tmp_path / name)
    for name in ("params.yaml", "params.yaml.sha256"):
        shutil.copy(ROOT / name, tmp_path / name)


def _compose(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "tools/compose_params.py", *args],
        cwd=tmp_path,
        capture_output=True,
        text=True,
    )


def test_record_matches_committed_params():
    import hashlib

    recorded = (ROOT / "params.yaml.sha256").read_text().split()[0]
    assert recorded == hashlib.sha256((ROOT / "params.yaml").read_bytes()).hexdigest(), (
        "params.yaml.sha256 does not record params.yaml: run `make params` and commit both"
    )


def test_hand_edit_is_kept_and_reported(tmp_path):
    """An edited value in params.yaml: --check names the key (exit 3), `make params` refuses to
    discard it (exit 2, params.yaml unchanged), --force recomposes."""
    _copy_repo(tmp_path)
    params = tmp_path / "params.yaml"
    text = params.read_text()
    assert "\n  rho: 0.25\n" in text
    edited = text.replace("\n  rho: 0.25\n", "\n  rho: 0.3\n", 1)
    params.write_text(edited)
    res = _compose(tmp_path, "--check")
    assert res.returncode == 3, res.stderr
    assert "hand edits" in res.stderr and "labels.rho: 0.3 (conf/ gives 0.25)" in res.stderr
    res = _compose(tmp_path)
    assert res.returncode == 2
    assert "labels.rho" in res.stderr and "FORCE=1" in res.stderr
    assert "Traceback" not in res.stderr
    assert params.read_text() == edited
    res = _compose(tmp_path, "--force")
    assert res.returncode == 0, res.stderr
    assert params.read_text() == text
    assert _compose(tmp_path, "--check").returncode == 0


def test_compose_detects_an_edit(tmp_path):
    """The check really fails when conf/ changes without regenerating params.yaml (a stale
    compose: exit 1, not taken for a hand edit), and recomposing is allowed."""
    _copy_repo(tmp_path)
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
    assert _compose(tmp_path).returncode == 0
    assert "tyre_width: 0.3" in (tmp_path / "params.yaml").read_text()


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
