"""End to end: the real `dvc repro` on a tiny configuration in a temporary copy of the repository."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
TINY = ["dataset=tiny", "~site@sites.mojave", "simulate=tiny", "train=tiny"]
SKIP = {".git", ".venv", "data", "models", "eval", "reports", "metrics", "dvclive", ".dvc/cache", ".dvc/tmp",
        ".pytest_cache", ".ruff_cache", "__pycache__", "dvc_plots"}


def _copy_repo(dst: Path) -> None:
    def ignore(folder, names):
        rel = Path(folder).relative_to(ROOT)
        return [n for n in names if (rel / n).as_posix() in SKIP or n in SKIP or n.endswith(".pyc")]

    shutil.copytree(ROOT, dst, ignore=ignore)


def _run(cmd: list[str], cwd: Path, timeout: int = 900) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    res = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env)
    assert res.returncode == 0, f"{' '.join(cmd)} failed ({res.returncode}):\n{res.stdout[-4000:]}\n{res.stderr[-4000:]}"
    return res


def make_tiny_repo(tmp: Path) -> Path:
    """A git + DVC copy of the repository whose params.yaml is the tiny configuration."""
    repo = tmp / "repo"
    _copy_repo(repo)
    _run([sys.executable, "tools/compose_params.py", *TINY], repo)
    _run(["git", "init", "-q"], repo)
    _run(["git", "-c", "user.email=t@t", "-c", "user.name=t", "add", "-A"], repo)
    _run(["git", "-c", "user.email=t@t", "-c", "user.name=t", "commit", "-qm", "tiny"], repo)
    return repo


@pytest.mark.slow
def test_dvc_repro_end_to_end(tmp_path):
    repo = make_tiny_repo(tmp_path)
    dvc = [sys.executable, "-m", "dvc"]
    _run([*dvc, "repro"], repo, timeout=1500)
    # every stage's outputs exist and the metrics make sense
    assert (repo / "data/raw/arroyo_train.bag").is_file()
    assert (repo / "models/arroyo/model.pt").is_file()
    labels = json.loads((repo / "data/labels/arroyo/arroyo_train/meta.json").read_text())
    assert labels["usable"] > 0
    score = json.loads((repo / "metrics/score/arroyo_train/metrics.json").read_text())
    assert score["labels"]["mask_iou"] is not None and score["labels"]["mask_iou"] > 0.3
    ev = json.loads((repo / "eval/arroyo__arroyo/metrics.json").read_text())
    assert "auroc" in json.dumps(ev).lower()
    assert (repo / "reports/table1.md").is_file()
    shown = _run([*dvc, "metrics", "show", "--json"], repo).stdout
    assert "mask_iou" in shown
    # a second repro has nothing to do, and the workspace is clean
    again = _run([*dvc, "repro"], repo).stdout
    assert "Running stage" not in again
    status = _run([*dvc, "status", "--json"], repo).stdout.strip()
    assert json.loads(status or "{}") == {}
