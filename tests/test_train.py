"""Dataset, split and the training loop (overfitting, resume, NaN handling, dvclive)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from test_train_fixture import make_site

from terrainrisk.core.errors import ConfigError, InputError
from terrainrisk.learn.dataset import FramesDataset, load_site_frames, split_frames
from terrainrisk.learn.model import ModelConfig
from terrainrisk.learn.training import (
    TrainConfig,
    TrainingError,
    fit,
    learning_rate,
    validation_loss,
)

TINY_MODEL = ModelConfig(decoder_channels=[32, 16, 8], bottleneck=16)


def tiny_cfg(**kw) -> TrainConfig:
    # every epoch's resume state written, unless a test says otherwise (the epochs take < 1 s)
    base = {"input_size": [32, 32], "epochs": 3, "batch_size": 4, "grid_images": 0,
            "checkpoint_interval_s": 0.0}  # fmt: skip
    return TrainConfig(**{**base, **kw})


def _sets(root: Path, n_train: int | None = None):
    data = load_site_frames(root, "s", 0.01)
    idx = np.arange(len(data.frames))
    tr = idx if n_train is None else idx[:n_train]
    va = idx if n_train is None else idx[n_train:]
    return FramesDataset(data.frames, tr, (32, 32)), FramesDataset(data.frames, va, (32, 32))


def test_frames_are_filtered_counted_and_resized(tmp_path: Path) -> None:
    root = make_site(tmp_path / "s", bags=("b1", "b0"), n=6, unusable=2, empty=1)
    data = load_site_frames(root, "s", min_mask_share=0.01)
    assert data.total == 12
    assert data.skipped == {"unusable": 4, "small_mask": 2}
    assert len(data.frames) == 6
    assert list(data.frames["bag"]) == ["b0"] * 3 + ["b1"] * 3  # sorted by bag, then time
    assert data.frames.groupby("bag")["stamp_ns"].apply(lambda s: s.is_monotonic_increasing).all()
    assert set(data.tables_sha256) == {"b0", "b1"}
    with pytest.raises(InputError, match=r"4 flagged unusable, 8 with a mask share below"):
        load_site_frames(root, "s", min_mask_share=0.99)
    ds = FramesDataset(data.frames, np.array([0, 2]), (32, 48))
    img, mask, row = ds[1]
    assert img.shape == (3, 32, 48) and img.dtype == torch.float32
    assert img.min() >= 0 and img.max() <= 1
    assert mask.shape == (1, 32, 48) and set(mask.unique().tolist()) <= {0.0, 1.0}
    assert mask.sum() > 0 and row == 2


def test_site_without_usable_frames_names_site_and_reason(tmp_path: Path) -> None:
    root = make_site(tmp_path / "s", n=3, unusable=2, empty=1)
    with pytest.raises(
        InputError, match=r"site 'mojave'.*all 3 frames.*2 flagged unusable, 1 with"
    ):
        load_site_frames(root, "mojave", 0.01)
    with pytest.raises(InputError, match=r"site 'x'.*not found"):
        load_site_frames(tmp_path / "absent", "x", 0.01)
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match=r"site 'x': no bag folder"):
        load_site_frames(tmp_path / "empty", "x", 0.01)
    bad = tmp_path / "bad" / "bag"
    bad.mkdir(parents=True)
    pd.DataFrame({"stamp_ns": [1]}).to_parquet(bad / "frames.parquet")
    with pytest.raises(InputError, match=r"lacks columns \['image_file'"):
        load_site_frames(tmp_path / "bad", "x", 0.01)


def test_splits_are_seeded_disjoint_and_time_blocks_are_contiguous() -> None:
    frames = pd.DataFrame({"bag": ["a"] * 100, "stamp_ns": np.arange(100)})
    tr, va = split_frames(frames, 0.2, seed=3, mode="random")
    assert len(va) == 20 and len(tr) == 80 and not set(tr) & set(va)
    tr2, va2 = split_frames(frames, 0.2, seed=3, mode="random")
    assert np.array_equal(va, va2)
    assert not np.array_equal(va, split_frames(frames, 0.2, seed=4)[1])
    tr, va = split_frames(frames, 0.2, seed=3, mode="time_blocks", blocks=10)
    assert len(va) == 20 and not set(tr) & set(va)
    runs = np.split(va, np.flatnonzero(np.diff(va) != 1) + 1)
    assert all(len(r) % 10 == 0 for r in runs)  # whole blocks of 10 contiguous frames
    with pytest.raises(ConfigError, match="train.split"):
        split_frames(frames, 0.2, 0, mode="alternate")
    with pytest.raises(InputError, match="at least 2"):
        split_frames(frames.iloc[:1], 0.2, 0)


def test_tiny_model_overfits_a_few_frames(tmp_path: Path) -> None:
    train, _ = _sets(make_site(tmp_path / "s", n=4))
    cfg = tiny_cfg(epochs=15, lr=2e-3, beta=0.0, keep_checkpoints=1)
    res = fit(TINY_MODEL, cfg, train, train, tmp_path / "ck")
    first, last = res.history[0]["train_loss"], res.history[-1]["train_loss"]
    assert last < first / 10, (first, last)
    assert res.finished and res.epochs_done == 15 and res.model.training is False


def test_resume_after_interruption_matches_uninterrupted_run(tmp_path: Path) -> None:
    train, val = _sets(make_site(tmp_path / "s", n=10), n_train=8)
    cfg = tiny_cfg(epochs=3)
    full = fit(TINY_MODEL, cfg, train, val, tmp_path / "a", live_dir=tmp_path / "a_live")
    part = fit(TINY_MODEL, cfg, train, val, tmp_path / "b", stop_after=2)
    assert not part.finished and part.epochs_done == 2
    assert sorted(p.name for p in (tmp_path / "b").iterdir()) == [
        "best.pt", "epoch_0001.pt", "epoch_0002.pt"
    ]  # fmt: skip
    resumed = fit(TINY_MODEL, cfg, train, val, tmp_path / "b", live_dir=tmp_path / "b_live")
    assert resumed.resumed_from == 2 and resumed.finished
    a, b = full.model.state_dict(), resumed.model.state_dict()
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    assert [h["val_loss"] for h in full.history] == [h["val_loss"] for h in resumed.history]
    # dvclive curves of the resumed run hold all epochs (re-logged from the checkpoint)
    tsv = pd.read_csv(tmp_path / "b_live/plots/metrics/val/loss.tsv", sep="\t")
    assert list(tsv["step"]) == [0, 1, 2]
    # every epoch already done (a setting the checkpoints ignore changed): the stage's live/
    # outputs are whole again, curves and the last epoch's grid
    with_grid = tiny_cfg(epochs=3, grid_images=2)  # what is shown does not change the weights
    again = fit(TINY_MODEL, with_grid, train, val, tmp_path / "b", live_dir=tmp_path / "c_live")
    assert again.resumed_from == 3 and again.finished
    assert again.train_images_per_s is None and again.data_wait_share is None  # no step: null
    tsv = pd.read_csv(tmp_path / "c_live/plots/metrics/val/loss.tsv", sep="\t")
    assert list(tsv["step"]) == [0, 1, 2]
    grids = sorted(p.name for p in (tmp_path / "c_live/plots/images").rglob("*.png"))
    assert grids == ["epoch_0003.png"]
    # other params: stale checkpoints are not resumed
    other = fit(TINY_MODEL, tiny_cfg(epochs=1, lr=5e-4), train, val, tmp_path / "b")
    assert other.resumed_from is None
    assert sorted(p.name for p in (tmp_path / "b").iterdir()) == ["best.pt", "epoch_0001.pt"]


def test_the_resume_state_is_written_at_the_interval_and_after_the_last_epoch(
    tmp_path: Path,
) -> None:
    """With an interval longer than the run, only the last epoch's (or the interrupted run's last
    epoch's) resume state is written, and resuming from it still gives the uninterrupted weights."""
    train, val = _sets(make_site(tmp_path / "s", n=10), n_train=8)
    cfg = tiny_cfg(epochs=3, checkpoint_interval_s=3600.0)
    full = fit(TINY_MODEL, cfg, train, val, tmp_path / "a")
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == ["best.pt", "epoch_0003.pt"]
    part = fit(TINY_MODEL, cfg, train, val, tmp_path / "b", stop_after=2)
    assert sorted(p.name for p in (tmp_path / "b").iterdir()) == ["best.pt", "epoch_0002.pt"]
    resumed = fit(TINY_MODEL, cfg, train, val, tmp_path / "b")
    assert part.epochs_done == 2 and resumed.resumed_from == 2
    a, b = full.model.state_dict(), resumed.model.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    # the interval does not change what is computed: every-epoch checkpoints resume it too
    every = fit(TINY_MODEL, tiny_cfg(epochs=3), train, val, tmp_path / "a")
    assert every.resumed_from == 3


def test_a_checkpoint_of_other_code_is_not_resumed(tmp_path: Path, monkeypatch) -> None:
    """After an edit of the training code DVC re-runs the stage: the old checkpoints must not hand
    back the old code's weights as the new run's."""
    from terrainrisk.learn import training

    train, val = _sets(make_site(tmp_path / "s", n=6), n_train=4)
    cfg = tiny_cfg(epochs=2)
    part = fit(TINY_MODEL, cfg, train, val, tmp_path / "ck", stop_after=1)
    assert part.epochs_done == 1
    same = fit(TINY_MODEL, cfg, train, val, tmp_path / "ck")
    assert same.resumed_from == 1  # the same code resumes
    real = training.code_identity
    monkeypatch.setattr(training, "code_identity",
                        lambda: {**real(), "terrainrisk.learn.model": "0" * 64})  # fmt: skip
    edited = fit(TINY_MODEL, cfg, train, val, tmp_path / "ck")
    assert edited.resumed_from is None and edited.epochs_done == 2


def test_the_code_identity_ignores_comments_and_docstrings_not_code(
    tmp_path: Path, monkeypatch
) -> None:
    from terrainrisk.learn import training

    (tmp_path / "weight_code_probe.py").write_text('"""doc"""\ndef f(x):\n    return x + 1\n')
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(training, "WEIGHT_CODE", ("weight_code_probe",))
    base = training.code_identity()
    (tmp_path / "weight_code_probe.py").write_text(
        '"""other doc"""\n\n# why\ndef f(x):\n    """f."""\n    return x + 1  # one\n'
    )
    assert training.code_identity() == base
    (tmp_path / "weight_code_probe.py").write_text('"""doc"""\ndef f(x):\n    return x + 2\n')
    assert training.code_identity() != base


def test_the_weight_code_covers_what_it_imports_from_the_package() -> None:
    """Each WEIGHT_CODE module's top-level imports from the package, but core's helpers (errors,
    atomic files), are in WEIGHT_CODE too, and torch's version is part of the identity."""
    import ast
    import importlib

    from terrainrisk.learn import training

    for name in training.WEIGHT_CODE:
        tree = ast.parse(Path(importlib.import_module(name).__file__).read_text())
        imported = {n.module for n in tree.body if isinstance(n, ast.ImportFrom) and n.module}
        ours = {m for m in imported if m.startswith("terrainrisk.") and
                not m.startswith("terrainrisk.core.")}  # fmt: skip
        assert ours <= set(training.WEIGHT_CODE), (name, ours - set(training.WEIGHT_CODE))
    ident = training.code_identity()
    assert ident["torch"] == str(torch.__version__)
    assert set(ident) == {"torch", *training.WEIGHT_CODE}


def test_dvclive_logs_metrics_and_reconstruction_grids(tmp_path: Path) -> None:
    train, val = _sets(make_site(tmp_path / "s", n=6), n_train=4)
    fit(
        TINY_MODEL,
        tiny_cfg(epochs=2, grid_images=2),
        train,
        val,
        tmp_path / "ck",
        tmp_path / "live",
    )
    metrics = tmp_path / "live/plots/metrics"
    for name in ("train/loss", "train/kl", "val/loss", "val/recon", "lr"):
        df = pd.read_csv(metrics / f"{name}.tsv", sep="\t")
        assert list(df["step"]) == [0, 1] and np.isfinite(df.iloc[:, -1]).all()
    grids = sorted((tmp_path / "live/plots/images/reconstruction").glob("*.png"))
    assert [g.name for g in grids] == ["epoch_0001.png", "epoch_0002.png"]
    import cv2

    img = cv2.imread(str(grids[0]))
    assert img.shape == (2 * 32, 3 * 32, 3)  # 2 frames x (input | reconstruction | error)
    assert not (tmp_path / "dvc.yaml").exists() and not (tmp_path / "live/dvc.yaml").exists()


def test_nan_loss_stops_with_epoch_and_batch(tmp_path: Path) -> None:
    train, val = _sets(make_site(tmp_path / "s", n=10), n_train=8)
    # Adam moves every weight by ~lr on the first step: 1e36 overflows the next forward pass
    cfg = tiny_cfg(epochs=2, lr=1e36)
    with pytest.raises(TrainingError, match=r"epoch 1, batch 2.*no checkpoint was written yet"):
        fit(TINY_MODEL, cfg, train, val, tmp_path / "ck")
    assert not list(tmp_path.glob("ck/epoch_*.pt"))


def test_augmentation_moves_image_and_mask_together_and_is_seeded() -> None:
    from terrainrisk.learn.training import TrainConfig, augment

    rng = np.random.default_rng(0)
    x = torch.from_numpy(rng.random((6, 3, 8, 20), dtype=np.float32))
    m = torch.zeros(6, 1, 8, 20)
    m[:, :, :, 3:5] = 1  # a stripe at columns 3-4
    x[:, :, :, 3:5] = 2.0  # marked pixels under the stripe
    rows = torch.arange(6)
    off = TrainConfig(augment_flip=0.0, augment_shift=0.0)
    xo, mo = augment(x, m, rows, 0, off)
    assert torch.equal(xo, x) and torch.equal(mo, m)  # 0 and 0: the paper's training
    cfg = TrainConfig(augment_flip=0.5, augment_shift=0.3)
    xa, ma = augment(x, m, rows, 0, cfg)
    assert torch.equal(xa[:, 0:1] == 2.0, ma == 1)  # the mask still covers the same pixels
    cols = {tuple(torch.nonzero(ma[i, 0, 0]).ravel().tolist()) for i in range(6)}
    assert len(cols) > 1  # the stripe moved, differently per frame
    xb, mb = augment(x, m, rows, 0, cfg)
    assert torch.equal(xa, xb) and torch.equal(ma, mb)  # seeded by frame and epoch
    xc, _ = augment(x, m, rows, 1, cfg)
    assert not torch.equal(xa, xc)  # another epoch, other draws
    assert torch.equal(x[:, :, :, 3:5], torch.full_like(x[:, :, :, 3:5], 2.0))  # input untouched


class _Planted:
    """An object whose unpickling runs code (what a hostile checkpoint would carry)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def test_a_planted_checkpoint_is_not_executed(tmp_path: Path, caplog) -> None:
    root = make_site(tmp_path / "s", n=6)
    tr, va = _sets(root, n_train=4)
    ckpt = tmp_path / "ckpt"
    ckpt.mkdir()
    marker = tmp_path / "PWNED"
    torch.save({"format": "terrainrisk.checkpoint", "payload": _Planted(marker)},
               ckpt / "epoch_0001.pt")  # fmt: skip
    with caplog.at_level("WARNING"):
        result = fit(TINY_MODEL, tiny_cfg(epochs=1), tr, va, ckpt)
    assert not marker.exists()  # the planted code never ran
    assert result.resumed_from is None and result.epochs_done == 1  # trained afresh
    assert "not a plain checkpoint" in caplog.text
    assert "weights_only=False" not in caplog.text  # torch's advice to run the file's code


def test_moving_average_of_the_weights_is_kept_and_resumed(tmp_path: Path) -> None:
    train, val = _sets(make_site(tmp_path / "s", n=10), n_train=8)
    cfg = tiny_cfg(epochs=3, ema_decay=0.9, select="last")
    raw = fit(TINY_MODEL, tiny_cfg(epochs=3, select="last", ema_decay=0.0), train, val,
              tmp_path / "raw")  # fmt: skip
    full = fit(TINY_MODEL, cfg, train, val, tmp_path / "a")
    # the same steps (same seed), but the kept weights are the average, not the last step's
    ck = torch.load(tmp_path / "a/epoch_0003.pt", weights_only=True)
    last = ck["model"]
    for k, v in raw.model.state_dict().items():
        assert torch.equal(v, last[k]), k  # the optimizer's weights are unchanged by the average
    kept = full.model.state_dict()
    assert any(not torch.equal(kept[k], last[k]) for k in kept if kept[k].is_floating_point())
    # the average is what the validation loss was computed on
    torch.testing.assert_close(
        validation_loss(full.model, val, torch.device("cpu"), cfg)["loss"],
        full.history[-1]["val_loss"],
    )
    # an interrupted run resumes its average too
    fit(TINY_MODEL, cfg, train, val, tmp_path / "b", stop_after=2)
    resumed = fit(TINY_MODEL, cfg, train, val, tmp_path / "b")
    assert resumed.resumed_from == 2
    for k, v in resumed.model.state_dict().items():
        assert torch.equal(v, kept[k]), k
    with pytest.raises(ConfigError, match="ema_decay"):
        tiny_cfg(ema_decay=1.0).validate()


def test_cosine_schedule_falls_to_zero_and_resumes_on_the_curve(tmp_path: Path) -> None:
    cfg = tiny_cfg(epochs=3, lr=1e-3, lr_schedule="cosine")
    assert learning_rate(cfg, 0, 30) == pytest.approx(1e-3)
    assert learning_rate(cfg, 15, 30) == pytest.approx(5e-4)
    assert learning_rate(cfg, 30, 30) == pytest.approx(0.0, abs=1e-15)
    rates = [learning_rate(cfg, s, 30) for s in range(31)]
    assert all(a > b for a, b in zip(rates, rates[1:], strict=False))
    assert learning_rate(tiny_cfg(lr=1e-3), 29, 30) == 1e-3  # constant: the paper's
    train, val = _sets(make_site(tmp_path / "s", n=10), n_train=8)  # 2 steps per epoch
    full = fit(TINY_MODEL, cfg, train, val, tmp_path / "a")
    # the epoch's last step's rate is what the history records: steps 1, 3, 5 of 6
    expected = [learning_rate(cfg, s, 6) for s in (1, 3, 5)]
    assert [h["lr"] for h in full.history] == pytest.approx(expected)
    const = fit(TINY_MODEL, tiny_cfg(epochs=3, lr=1e-3), train, val, tmp_path / "c")
    changed = [k for k, v in const.model.state_dict().items()
               if v.is_floating_point() and not torch.equal(v, full.model.state_dict()[k])]  # fmt: skip
    assert changed  # the schedule changes the steps
    fit(TINY_MODEL, cfg, train, val, tmp_path / "b", stop_after=1)
    resumed = fit(TINY_MODEL, cfg, train, val, tmp_path / "b")
    assert resumed.resumed_from == 1
    for k, v in resumed.model.state_dict().items():
        assert torch.equal(v, full.model.state_dict()[k]), k
    with pytest.raises(ConfigError, match="lr_schedule"):
        tiny_cfg(lr_schedule="linear").validate()


def test_moving_average_longer_than_the_run_is_warned_about(tmp_path: Path, caplog) -> None:
    train, val = _sets(make_site(tmp_path / "s", n=10), n_train=8)  # 2 steps per epoch
    with caplog.at_level("WARNING", logger="terrainrisk.learn.training"):
        fit(TINY_MODEL, tiny_cfg(epochs=1, ema_decay=0.99), train, val, tmp_path / "a")
    assert (
        "train.ema_decay 0.99 averages over ~100 optimizer steps, more than this run's 2"
        in caplog.text
    )
    caplog.clear()
    with caplog.at_level("WARNING", logger="terrainrisk.learn.training"):
        fit(TINY_MODEL, tiny_cfg(epochs=1, ema_decay=0.4), train, val, tmp_path / "b")
    assert "ema_decay" not in caplog.text  # ~1.7 steps: within the run's 2
