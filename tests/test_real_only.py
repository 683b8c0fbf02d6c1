"""Real drives only: without synthetic sites or simulator truth, dvc.yaml still parses, with no
simulate and no score stages (README "Running on your own bags")."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parent.parent

REAL_DATASET = """\
bags:
  drive1:
    path: data/bags/drive1.bag
    site: mysite
    overrides: {}
    poses: {}
train_sites:
  mysite: {}
testsets: {}
"""


def _real_only_repo(tmp_path: Path) -> Path:
    repo = tmp_path / "repo"
    repo.mkdir()
    for name in ("conf", "tools"):
        shutil.copytree(ROOT / name, repo / name)
    shutil.copy(ROOT / "dvc.yaml", repo / "dvc.yaml")
    (repo / "conf" / "dataset" / "real.yaml").write_text(REAL_DATASET)  # no `truth` key
    config = repo / "conf" / "config.yaml"
    lines = [line for line in config.read_text().splitlines() if "site@sites." not in line]
    text = "\n".join(lines).replace("- dataset: synthetic", "- dataset: real")
    config.write_text(text + "\n")
    subprocess.run([sys.executable, "tools/compose_params.py"], cwd=repo, check=True)
    subprocess.run([sys.executable, "-m", "dvc", "init", "--no-scm", "-q"], cwd=repo, check=True)
    return repo


def test_no_sites_and_no_truth_compose_to_empty_mappings_and_parse(tmp_path):
    repo = _real_only_repo(tmp_path)
    params = yaml.safe_load((repo / "params.yaml").read_text())
    assert params["sites"] == {}
    assert params["dataset"]["truth"] == {}
    res = subprocess.run(
        [sys.executable, "-m", "dvc", "stage", "list"], cwd=repo, capture_output=True, text=True
    )
    assert res.returncode == 0, res.stderr
    stages = [line.split()[0] for line in res.stdout.splitlines() if line.strip()]
    assert "extract@drive1" in stages and "labels@drive1" in stages
    assert not [s for s in stages if s.startswith(("simulate@", "score@"))], stages
