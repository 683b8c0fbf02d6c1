"""DDP training: 2 gloo processes on CPU, started by torchrun, equal one process over the same
global batch.

The module is also the worker: ``python -m torch.distributed.run --nproc-per-node 2
tests/test_train_ddp.py LABELS OUT`` trains twice on every rank (``model.norm=group`` and
``batch``) and writes ``OUT/<norm>/rank<r>.json`` (what the rank saw and reported) and
``OUT/<norm>/rank<r>.pt`` (its final weights), then runs the train stage (``stages.train.run``,
what ``torchrun -m stages.train`` calls) into ``OUT/stage``. One launch for all three, shared by
the tests: process start-up (importing torch and torchvision) is most of the time.

Why equality holds (terrainrisk.learn.training's design): the DistributedSampler permutation depends on
(seed, epoch) only, rank r takes positions r, r+P, ... of it, so with per-rank batch b = B/P the
two ranks' batch k together are exactly the 1-process batch k of size B; the latent noise is
seeded per (seed, epoch, frame); DDP averages the two per-rank mean gradients, which is the mean
over the global batch; and ``model.norm=group`` makes every frame's output independent of the
rest of its batch. What is left is float32 rounding (gradients summed in another order, convolutions
run at batch 2 instead of 4), see ``RTOL``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from terrainrisk.learn.dataset import FramesDataset, load_site_frames
from terrainrisk.learn.model import ModelConfig, TerrainVAE
from terrainrisk.learn.training import TrainConfig, dist_env, fit, validation_loss

# 40-70 s in all on a shared (loaded) 2-core machine, most of it starting torchrun and its workers
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parent.parent
N_TRAIN, N_VAL = 8, 4
INPUT = (32, 64)


def model_cfg(norm: str) -> ModelConfig:
    """Tiny decoder. ``group``: per-frame outputs do not depend on the batch, so DDP equals one
    process up to rounding; ``batch``: BatchNorm statistics are per process while training."""
    return ModelConfig(decoder_channels=[32, 16, 8], bottleneck=16, norm=norm)


# Measured |DDP - 1 process| / value of the per-epoch losses on this setup: at most 4e-7 (float32
# rounding: gradients summed in another order, carried through 4 Adam steps). 1e-4 leaves three orders of
# magnitude of margin for other CPUs / BLAS builds and is still far below what a real mistake
# moves (the test checks that training with per-rank batches alone, i.e. without the gradient
# averaging, differs by more than 100 x RTOL).
RTOL = 1e-4


def train_cfg(batch_size: int = 4) -> TrainConfig:
    return TrainConfig(
        input_size=list(INPUT),
        epochs=2,
        batch_size=batch_size,
        lr=1e-3,
        device="cpu",  # also on a CUDA machine: the 1-process reference must not use AMP
        select="last",  # each rank returns its own replica (best would load rank 0's file)
        grid_images=0,
        resume=False,
        keep_checkpoints=1,
    )


class RecordingFrames(FramesDataset):
    """FramesDataset that remembers which frame rows this process loaded, in order."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.seen: list[int] = []

    def __getitem__(self, i: int):
        item = super().__getitem__(i)
        self.seen.append(int(item[2]))
        return item


def sets(labels: Path) -> tuple[RecordingFrames, RecordingFrames]:
    """The first N_TRAIN frames for training, the next N_VAL for validation."""
    data = load_site_frames(labels, "s", 0.01)
    idx = np.arange(len(data.frames))
    assert len(idx) == N_TRAIN + N_VAL, len(idx)
    return (
        RecordingFrames(data.frames, idx[:N_TRAIN], INPUT),
        RecordingFrames(data.frames, idx[N_TRAIN:], INPUT),
    )


def train(labels: Path, out: Path, norm: str = "group", batch_size: int = 4) -> dict:
    """One training run in this process (a DDP rank under torchrun); writes into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    tr, va = sets(labels)
    rank, world, _ = dist_env()
    res = fit(model_cfg(norm), train_cfg(batch_size), tr, va, out / "ck")
    torch.save(res.model.state_dict(), out / f"rank{rank}.pt")
    info = {
        "rank": rank,
        "env_world": world,
        "world_size": res.world_size,
        "initialized": torch.distributed.is_initialized(),
        "history": res.history,
        "train_rows": tr.seen,
        "val_rows": va.seen,
    }
    (out / f"rank{rank}.json").write_text(json.dumps(info))
    return info


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _torchrun(labels: Path, out: Path) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("RANK", "WORLD_SIZE", "LOCAL_RANK")}
    env.update(OMP_NUM_THREADS="1", CUDA_VISIBLE_DEVICES="")  # gloo on CPU, 1 thread per rank
    cmd = [
        sys.executable, "-m", "torch.distributed.run", "--nnodes", "1", "--nproc-per-node", "2",
        "--master-addr", "127.0.0.1", "--master-port", str(_free_port()),
        str(Path(__file__).resolve()), str(labels), str(out),
    ]  # fmt: skip
    return subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)


def _losses(history: list[dict]) -> np.ndarray:
    return np.array([[h["train_loss"], h["val_loss"]] for h in history])


def _untimed(info: dict) -> list[dict]:
    """A rank's history without its own timing (the rest is all-reduced)."""
    return [{k: v for k, v in h.items() if k != "images_per_s"} for h in info["history"]]


@pytest.fixture(scope="module")
def ddp(tmp_path_factory) -> tuple[Path, Path]:
    """(labels, out) after one 2-process torchrun launch of this module's worker."""
    from test_train_fixture import make_site

    tmp = tmp_path_factory.mktemp("ddp")
    labels = make_site(tmp / "labels", bags=("b0", "b1"), n=(N_TRAIN + N_VAL) // 2)
    proc = _torchrun(labels, tmp / "out")
    assert proc.returncode == 0, proc.stderr[-4000:]
    return labels, tmp / "out"


def test_two_processes_equal_one_process_over_the_global_batch(ddp, tmp_path, monkeypatch) -> None:
    labels, out = ddp
    ranks = [json.loads((out / "group" / f"rank{r}.json").read_text()) for r in (0, 1)]
    # both processes ran in one 2-process group
    for r, info in enumerate(ranks):
        assert info["rank"] == r and info["env_world"] == 2
        assert info["world_size"] == 2 and info["initialized"], info
    # ... and both trained: each rank loaded half of every epoch's frames, disjoint halves that
    # together are the training set (and disjoint validation shards covering the validation set)
    per_epoch = N_TRAIN // 2
    assert len(ranks[0]["train_rows"]) == len(ranks[1]["train_rows"]) == 2 * per_epoch
    for e in range(2):
        a = ranks[0]["train_rows"][e * per_epoch : (e + 1) * per_epoch]
        b = ranks[1]["train_rows"][e * per_epoch : (e + 1) * per_epoch]
        assert sorted(a + b) == list(range(N_TRAIN)), (e, a, b)
        va = ranks[0]["val_rows"][e * 2 : (e + 1) * 2]
        vb = ranks[1]["val_rows"][e * 2 : (e + 1) * 2]
        assert sorted(va + vb) == list(range(N_TRAIN, N_TRAIN + N_VAL)), (e, va, vb)
    # the metrics are all-reduced: every rank reports the same numbers
    assert _untimed(ranks[0]) == _untimed(ranks[1])
    # replicas stay in sync (same averaged gradients, same Adam steps)
    w0 = torch.load(out / "group" / "rank0.pt", weights_only=True)
    w1 = torch.load(out / "group" / "rank1.pt", weights_only=True)
    for k in w0:
        assert torch.equal(w0[k], w1[k]), k

    # one process, same global batch of 4
    for key in ("RANK", "WORLD_SIZE", "LOCAL_RANK"):
        monkeypatch.delenv(key, raising=False)
    one = train(labels, tmp_path / "one")
    assert one["world_size"] == 1 and not one["initialized"]
    got, ref = _losses(ranks[0]["history"]), _losses(one["history"])
    assert got.shape == ref.shape == (2, 2)  # (epoch, train/val)
    np.testing.assert_allclose(got, ref, rtol=RTOL, atol=0)
    # weights: measured max |diff| 6e-7 after 4 Adam steps of ~1e-3
    w_one = torch.load(tmp_path / "one" / "rank0.pt", weights_only=True)
    for k in w0:
        np.testing.assert_allclose(w0[k].numpy(), w_one[k].numpy(), rtol=0, atol=1e-5, err_msg=k)

    # the tolerance bites: training moved the losses by far more than RTOL, and per-rank batches
    # of 2 without gradient averaging (what two independent processes would do) land far outside it
    assert np.all(np.abs(ref[1] - ref[0]) > 100 * RTOL * np.abs(ref[0]))
    half = _losses(train(labels, tmp_path / "half", batch_size=2)["history"])
    assert np.all(np.abs(half[:, 0] - ref[:, 0]) > 100 * RTOL * np.abs(ref[:, 0])), (half, ref)


def test_batchnorm_ranks_validate_and_keep_rank0_statistics(ddp) -> None:
    # running statistics are per process while training, but every rank validates with rank 0's
    # (the weights rank 0 saves), so the reported validation loss is that of the saved model and
    # the replicas end identical, buffers included
    labels, out = ddp
    bn = [json.loads((out / "batch" / f"rank{r}.json").read_text()) for r in (0, 1)]
    assert [b["world_size"] for b in bn] == [2, 2]
    assert _untimed(bn[0]) == _untimed(bn[1])
    b0 = torch.load(out / "batch" / "rank0.pt", weights_only=True)
    b1 = torch.load(out / "batch" / "rank1.pt", weights_only=True)
    assert any("running_mean" in k for k in b0)
    for k in b0:
        assert torch.equal(b0[k], b1[k]), k
    model = TerrainVAE(model_cfg("batch"), INPUT)
    model.load_state_dict(b0)
    _, va = sets(labels)
    val = validation_loss(model, va, torch.device("cpu"), train_cfg())
    # measured relative difference 8e-8 (shard sums in another order)
    np.testing.assert_allclose(bn[0]["history"][-1]["val_loss"], val["loss"], rtol=RTOL)


def test_train_stage_under_torchrun_writes_its_outputs(ddp) -> None:
    # rank 0 calibrates (evaluate on the whole validation set, no collective) and exports alone
    _, out = ddp
    stage = out / "stage"
    m = json.loads((stage / "metrics.json").read_text())
    assert m["world_size"] == 2 and m["epochs"] == 2 and np.isfinite(m["best_val_loss"])
    assert m["frames_train"] + m["frames_val"] == N_TRAIN + N_VAL
    obj = torch.load(stage / "model.pt", weights_only=True)
    assert obj["train_summary"]["world_size"] == 2 and 0 < obj["calibration"]["threshold"] < 1
    assert (stage / "model.ts").is_file() and not (stage / "model.onnx").exists()


if __name__ == "__main__":  # a torchrun worker
    labels, out = Path(sys.argv[1]), Path(sys.argv[2])
    for norm in ("group", "batch"):
        train(labels, out / norm, norm=norm)
    sys.path.insert(0, str(ROOT))
    from terrainrisk.learn.site_training import train_site

    stage_cfg = dataclasses.replace(train_cfg(), select="best", export_onnx=False, seeds=1)
    train_site(model_cfg("batch"), stage_cfg, "s", labels, out / "stage", variant="vae")
    torch.distributed.destroy_process_group()
