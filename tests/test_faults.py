"""Kill safety (issue 18): extract, labels and train are SIGKILLed while they write, at a few
points; the previous output stays exactly as it was (the model set whole, its files consistent),
and a re-run succeeds and removes the killed run's temporary folder.

Each stage runs as a process on tiny inputs; a kill point is the moment the stage's temporary
folder appears beside its output (plus a delay), so the kill lands while the new output is being
written.
"""

from __future__ import annotations

import hashlib
import importlib
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from test_train_fixture import make_site
from tinybags import DriveSpec, params_for, write_drive

from stages import clouds, extract, poses
from stages._cli import run_main

ROOT = Path(__file__).resolve().parent.parent
DELAYS = (0.0, 0.5)
"""Seconds after the temporary folder appears at which the process is killed."""


def snapshot(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file() and "checkpoints" not in p.parts
    }


def temps(out: Path) -> list[Path]:
    return [p for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.")]


def run(argv: list[str]) -> int:
    """Run the stage ``argv[0]`` (``stages.<name>``) in this process."""
    module = importlib.import_module(argv[0])
    return run_main(module.main, argv[1:])


def kill_while_writing(argv: list[str], out: Path, delay: float) -> bool:
    """Start the stage, SIGKILL it ``delay`` s after its temporary folder appears; True if the
    kill landed before the process ended."""
    proc = subprocess.Popen([sys.executable, "-m", *argv], cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)  # fmt: skip
    tmp = out.parent / f".{out.name}.tmp-{proc.pid}"
    deadline = time.monotonic() + 120
    while not tmp.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.005)
    time.sleep(delay)
    killed = proc.poll() is None
    if killed:
        proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=60)
    return killed


def check_kills(argv: list[str], out: Path, consistent=None, delays=DELAYS) -> None:
    assert run(argv) == 0
    before = snapshot(out)
    assert before
    landed = 0
    for delay in delays:
        landed += kill_while_writing(argv, out, delay)
        after = snapshot(out)
        if after != before:  # the kill came after the swap: then the new set is whole
            assert consistent is not None and set(after) == set(before), sorted(after)
            consistent(out)
            before = after
    assert landed, "no kill landed while the stage was running"
    assert run(argv) == 0
    assert temps(out) == [], temps(out)
    if consistent is not None:
        consistent(out)


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("faults")
    bag = write_drive(tmp / "tiny.bag", DriveSpec())
    params = params_for(str(bag), tmp)
    p = ["--params", str(params), "--bag-id", "tiny"]
    assert run_main(extract.main, [*p, "--out", str(tmp / "ext")]) == 0
    assert run_main(poses.main, [*p, "--extracted", str(tmp / "ext"), "--out",
                                 str(tmp / "poses")]) == 0  # fmt: skip
    assert run_main(clouds.main, [*p, "--extracted", str(tmp / "ext"), "--poses",
                                  str(tmp / "poses"), "--out", str(tmp / "clouds")]) == 0  # fmt: skip
    return tmp, params


def test_extract_killed(drive):
    tmp, params = drive
    out = tmp / "ext_k"
    check_kills(["stages.extract", "--params", str(params), "--bag-id", "tiny", "--out",
                 str(out)], out)  # fmt: skip


def test_labels_killed(drive):
    tmp, params = drive
    out = tmp / "labels_k" / "tiny"
    check_kills(["stages.labels", "--params", str(params), "--bag-id", "tiny", "--extracted",
                 str(tmp / "ext"), "--poses", str(tmp / "poses"), "--clouds", str(tmp / "clouds"),
                 "--out", str(out)], out)  # fmt: skip


def model_set_consistent(out: Path) -> None:
    """model.pt, metrics.json and seeds/ are of one run: the same split and calibration."""
    obj = torch.load(out / "model.pt", map_location="cpu", weights_only=True)
    metrics = json.loads((out / "metrics.json").read_text())
    assert obj["provenance"]["split_sha256"] == metrics["split_sha256"]
    assert obj["calibration"]["scale"] == metrics["calibration_scale"]
    assert (
        obj["train_summary"]["total_seconds" if False else "frames_used"] == metrics["frames_used"]
    )
    for s in metrics["seeds"][1:]:
        o = torch.load(out / "seeds" / f"seed_{s['seed']}" / "model.pt", weights_only=True)
        assert o["calibration"]["scale"] == s["calibration_scale"]
    assert (out / "model.ts").is_file() and (out / "model.onnx").is_file()


def test_train_killed_and_failing_export_keep_the_old_set(tmp_path):
    from omegaconf import OmegaConf

    labels = make_site(tmp_path / "labels" / "s", bags=("bag_a",), n=6)
    cfg = OmegaConf.load(ROOT / "params.yaml")
    params = tmp_path / "params.yaml"
    OmegaConf.save(OmegaConf.create({"model": cfg.model, "train": cfg.train,
                                     "sensors": cfg.sensors}), params)  # fmt: skip
    out = tmp_path / "models" / "s" / "density"
    argv = ["stages.train", "--params", str(params), "--site", "s", "--variant", "density",
            "--labels", str(labels), "--out", str(out), "train.seeds=2",
            "model.density.pixels_per_frame=200"]  # fmt: skip
    check_kills(argv, out, model_set_consistent, delays=(1.0,))
    # a kept entry (resume state, DVC's .gitignore) survives the swap
    (out / ".gitignore").write_text("/model.pt\n")
    before = snapshot(out)
    # an export that fails after training leaves the old set whole
    assert run([*argv, "train.export_tolerance=1e-30"]) == 2
    assert snapshot(out) == before
    assert temps(out) == []
