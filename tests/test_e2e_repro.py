"""End to end: the real `dvc repro` on a tiny configuration in a temporary copy of the repository,
then the team workflow on that copy: push to a folder remote and to an S3-compatible server on
loopback, pull into a second clean clone, and an ablation that re-runs only what it must."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parent.parent
# the tiny configuration is made the default of the copy (so `dvc exp run -S ...` composes it too)
TINY_DEFAULTS = {
    "- dataset: synthetic": "- dataset: tiny",
    "- simulate: default": "- simulate: tiny",
    "- train: default": "- train: tiny",
}
# paths left out of the copy, relative to the repository root (the pipeline's outputs, caches)...
SKIP = {
    ".git",
    ".venv",
    "data",
    "models",
    "eval",
    "reports",
    "metrics",
    "dvclive",
    ".dvc/cache",
    ".dvc/tmp",
    "dvc_plots",
    "dvc.lock",
}
# ...and names left out at any depth (src/terrainrisk/eval is a package, not the eval/ output)
SKIP_ANYWHERE = {".pytest_cache", ".ruff_cache", "__pycache__"}
GIT = ["git", "-c", "user.email=test@terrainrisk", "-c", "user.name=test"]

pytestmark = pytest.mark.slow


def _copy_repo(dst: Path) -> None:
    def ignore(folder, names):
        rel = Path(folder).relative_to(ROOT)
        return [
            n
            for n in names
            if (rel / n).as_posix() in SKIP or n in SKIP_ANYWHERE or n.endswith(".pyc")
        ]

    shutil.copytree(ROOT, dst, ignore=ignore)


def _env(extra: dict | None = None) -> dict:
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env.update(extra or {})
    return env


def run(cmd: list[str], cwd: Path, timeout: int = 900, check: bool = True, env: dict | None = None):
    res = subprocess.run(
        cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout, env=_env(env)
    )
    if check:
        assert res.returncode == 0, (
            f"{' '.join(cmd)} failed ({res.returncode}):\n{res.stdout[-4000:]}\n{res.stderr[-4000:]}"
        )
    return res


DVC = [sys.executable, "-m", "dvc"]


@pytest.fixture(scope="module")
def tiny_repo(tmp_path_factory) -> Path:
    """A git + DVC copy of the repository with the tiny configuration, reproduced once."""
    repo = tmp_path_factory.mktemp("e2e") / "repo"
    _copy_repo(repo)
    config = repo / "conf" / "config.yaml"
    text = config.read_text()
    for old, new in TINY_DEFAULTS.items():
        assert old in text, f"conf/config.yaml lacks '{old}'"
        text = text.replace(old, new)
    text = "\n".join(line for line in text.splitlines() if "site@sites.mojave" not in line) + "\n"
    config.write_text(text)
    run([sys.executable, "tools/compose_params.py"], repo)
    run(["git", "init", "-q"], repo)
    run([*GIT, "add", "-A"], repo)
    run([*GIT, "commit", "-qm", "tiny configuration"], repo)
    res = run([*DVC, "repro"], repo, timeout=1500)
    (repo / "repro.log").write_text(res.stdout + res.stderr)
    return repo


def test_dvc_repro_end_to_end(tiny_repo):
    repo = tiny_repo
    assert (repo / "data/raw/arroyo_train.bag").is_file()
    for variant in ("density", "colour", "vae"):
        assert (repo / f"models/arroyo/{variant}/model.pt").is_file(), variant
    labels = json.loads((repo / "data/labels/arroyo/arroyo_train/meta.json").read_text())
    assert labels["usable"] > 0
    score = json.loads((repo / "metrics/score/arroyo_train/metrics.json").read_text())
    assert score["labels"]["mask_iou"] is not None and score["labels"]["mask_iou"] > 0.3
    for variant in ("density", "colour", "vae"):
        ev = json.loads((repo / f"eval/arroyo_{variant}__arroyo/metrics.json").read_text())
        assert 0.0 <= ev["auroc"] <= 1.0, variant
        seeds = ev["seeds"]
        assert seeds["n"] == 2, variant  # train=tiny: 2 seeds (the VAE too: model.vae.seeds 0)
        assert 0.0 <= seeds["auroc"]["mean"] <= 1.0 and seeds["auroc"]["std"] >= 0.0
    table = (repo / "reports/table1.md").read_text()
    assert all(f"| {v} |" in table for v in ("density", "colour", "vae")), table
    shown = run([*DVC, "metrics", "show", "--json"], repo).stdout
    assert "mask_iou" in shown
    # a second repro has nothing to do, and the workspace is clean
    again = run([*DVC, "repro"], repo).stdout
    assert "Running stage" not in again
    assert json.loads(run([*DVC, "status", "--json"], repo).stdout.strip() or "{}") == {}


def _outputs(repo: Path) -> list[Path]:
    lock = yaml.safe_load((repo / "dvc.lock").read_text())
    return sorted({repo / o["path"] for st in lock["stages"].values() for o in st.get("outs", [])})


def _digest(path: Path) -> dict[str, str]:
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    return {
        str(p.relative_to(path.parent)): hashlib.sha256(p.read_bytes()).hexdigest() for p in files
    }


def _commit_run(repo: Path, message: str) -> None:
    run([*GIT, "add", "-A"], repo)
    run([*GIT, "commit", "-qm", message], repo, check=False)


def _push_pull_roundtrip(
    repo: Path, tmp: Path, remote_url: str, modify: list[list[str]], env: dict | None = None
):
    run([*DVC, "remote", "add", "-f", "-d", "store", remote_url], repo)
    for m in modify:
        run([*DVC, "remote", "modify", "store", *m], repo)
    _commit_run(repo, "run + remote")
    run([*DVC, "push"], repo, env=env)
    clone = tmp / "clone"
    run(["git", "clone", "-q", str(repo), str(clone)], tmp)
    run([*DVC, "pull"], clone, env=env)
    for out in _outputs(repo):
        assert _digest(clone / out.relative_to(repo)) == _digest(out), f"{out} differs after pull"
    assert json.loads(run([*DVC, "status", "--json"], clone).stdout.strip() or "{}") == {}
    again = run([*DVC, "repro"], clone).stdout
    assert "Running stage" not in again
    return clone


def test_folder_remote_roundtrip(tiny_repo, tmp_path):
    _push_pull_roundtrip(tiny_repo, tmp_path, str(tmp_path / "remote"), [])
    assert any((tmp_path / "remote").rglob("*"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_s3_remote_roundtrip_and_failed_push(tiny_repo, tmp_path):
    boto3 = pytest.importorskip("boto3")
    from moto.server import ThreadedMotoServer

    port = _free_port()
    server = ThreadedMotoServer(ip_address="127.0.0.1", port=port, verbose=False)
    server.start()
    creds = {
        "AWS_ACCESS_KEY_ID": "testing",
        "AWS_SECRET_ACCESS_KEY": "testing",
        "AWS_DEFAULT_REGION": "us-east-1",
    }
    endpoint = f"http://127.0.0.1:{port}"
    try:
        s3 = boto3.client(
            "s3",
            endpoint_url=endpoint,
            region_name="us-east-1",
            aws_access_key_id="testing",
            aws_secret_access_key="testing",
        )
        s3.create_bucket(Bucket="terrainrisk")
        _push_pull_roundtrip(
            tiny_repo, tmp_path, "s3://terrainrisk/store", [["endpointurl", endpoint]], creds
        )
        listed = s3.list_objects_v2(Bucket="terrainrisk").get("KeyCount", 0)
        assert listed > 0
    finally:
        server.stop()
    # the server is down: a push fails with DVC's error and the local cache is intact
    cache = tiny_repo / ".dvc" / "cache"
    before = _digest(cache)
    (tiny_repo / "data" / "extra.txt").write_text("new data\n")
    run([*DVC, "add", "data/extra.txt"], tiny_repo)
    res = run(
        [*DVC, "push", "-r", "store"],
        tiny_repo,
        check=False,
        env={**creds, "AWS_MAX_ATTEMPTS": "1"},
        timeout=300,
    )
    assert res.returncode != 0
    after = _digest(cache)
    assert all(after.get(k) == v for k, v in before.items()), (
        "a failed push changed the local cache"
    )


def test_model_ablation_reruns_only_train_evaluate_report(tiny_repo):
    import torch

    # one seed (model.vae50.seeds): what is tested is what re-runs, and resnet50 is slow to train
    ablation = ["model=resnet50", "model.vae50.bottleneck=512", "model.vae50.seeds=1"]
    res = run(
        [*DVC, "exp", "run", *[a for s in ablation for a in ("-S", s)]], tiny_repo, timeout=900
    )
    ran = {
        line.split("'")[1] for line in res.stdout.splitlines() if line.startswith("Running stage")
    }
    assert ran, res.stdout
    assert all(name.split("@")[0] in {"train", "evaluate", "report"} for name in ran), ran
    assert any(name.startswith("train") for name in ran)
    # the experiment's results are in the workspace: that variant was trained and evaluated
    arch = torch.load(tiny_repo / "models/arroyo/vae50/model.pt", weights_only=True)["arch"]
    assert (arch["backbone"], arch["bottleneck"]) == ("resnet50", 512)
    assert "resnet50" in (tiny_repo / "reports/table1.md").read_text()
    shown = run([*DVC, "exp", "show", "--json"], tiny_repo).stdout
    assert "auroc" in shown.lower()


PER_BAG_STAGES = ("simulate", "extract", "poses", "clouds", "labels")


def test_run_cache_shares_per_bag_stages_between_machines(tiny_repo, tmp_path):
    """Machine A pushes its run-cache to a shared remote; machine B, a clone that has never seen
    A's dvc.lock, pulls the run-cache and reproduces the per-bag stages without running any:
    every one is restored from A's results, byte-identical."""
    remote = tmp_path / "shared"
    run([*DVC, "remote", "add", "-f", "shared", str(remote)], tiny_repo)
    run([*DVC, "push", "-r", "shared", "--run-cache"], tiny_repo)
    first = run(["git", "rev-list", "--max-parents=0", "HEAD"], tiny_repo).stdout.split()[0]
    machine_b = tmp_path / "machine_b"
    run(["git", "clone", "-q", str(tiny_repo), str(machine_b)], tmp_path)
    run(["git", "checkout", "-q", first], machine_b)
    assert not (machine_b / "dvc.lock").exists()  # B has only the code and params
    run([*DVC, "remote", "add", "-f", "-d", "shared", str(remote)], machine_b)
    # fetch, not pull: B has no dvc.lock to check out. fetch --run-cache downloads the run log
    # only; repro --pull downloads the outputs of each stage it restores from it
    run([*DVC, "fetch", "--run-cache"], machine_b)
    res = run([*DVC, "repro", "--pull", *PER_BAG_STAGES], machine_b)
    assert "Running stage" not in res.stdout, res.stdout + res.stderr
    assert "is cached - skipping run" in res.stdout, res.stdout
    lock = yaml.safe_load((machine_b / "dvc.lock").read_text())
    restored = [name for name in lock["stages"] if name.split("@")[0] in PER_BAG_STAGES]
    assert {name.split("@")[0] for name in restored} == set(PER_BAG_STAGES), restored
    for name in restored:
        for out in lock["stages"][name].get("outs", []):
            got, want = machine_b / out["path"], tiny_repo / out["path"]
            assert _digest(got) == _digest(want), f"{out['path']} differs on machine B"
