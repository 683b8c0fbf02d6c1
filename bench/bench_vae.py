"""The paper's VAE over seeds: one site's model, trained as the ``train`` stage trains it, scored
on several test sets (AUROC and the share of shadowed ground at or above theta*).

How the VAE preset's ``model.vae.photometric`` and ``train.ema_decay`` were chosen
(docs/risk_models.md "The VAE preset, 2026-12-22"), and ``train.epochs`` ("How long to train the
VAE"): the model of a held-out site (saltpan; steppe too for the epochs) for each candidate,
seeds 0-2, in-site and on two other held-out sites' test sets; the arroyo and mojave test sets
measure, they do not choose. Each seed is ``training.fit`` on the train stage's split of that seed (``split_frames``),
from ``params.yaml`` with the ``-S`` overrides; the cells are computed as
``bench_density_features.scored`` computes them (the evaluate stage's histogram, theta* and shadow
share, on every 4th label pixel).

Usage, in a clone where the site's labels and the test sets have been built::

    OMP_NUM_THREADS=1 .venv/bin/python bench/bench_vae.py --labels <clone>/data/labels/saltpan \\
        --site saltpan --test saltpan=<clone>/data/testsets/saltpan \\
        --test redclay=<clone>/data/testsets/redclay --test meadow=<clone>/data/testsets/meadow \\
        --name preset -S train.threads=1
    # the paper's form: add -S model.vae.photometric=none -S train.ema_decay=0
    # AUROC along the epochs of each seed's run instead (every 2nd epoch): add --curve 2

(``train.threads=1``: on 2 cores shared with other work, torch's spinning threads slowed a
training 17-fold.) A seed takes ~4-6 min on 2 CPU cores.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(ROOT / "src"))
from _machine import describe  # noqa: E402
from bench_density_features import scored, test_items  # noqa: E402

from terrainrisk.core.config import load_section  # noqa: E402
from terrainrisk.learn.dataset import FramesDataset, load_site_frames, split_frames  # noqa: E402
from terrainrisk.learn.model import ModelConfig  # noqa: E402
from terrainrisk.learn.training import TrainConfig, fit  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--labels", required=True, help="data/labels/<site> of a built clone")
    p.add_argument("--site", required=True)
    p.add_argument(
        "--test", action="append", required=True, help="name=<clone>/data/testsets/<name>"
    )
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--variant", default="vae", help="key of params.model (a VAE variant)")
    p.add_argument("--params", default=str(ROOT / "params.yaml"))
    p.add_argument("--name", default="candidate")
    p.add_argument("--curve", type=int, default=0, metavar="N",
                   help="instead: every N epochs along each seed's run, the weights of that epoch "
                        "(train.select last) scored, one row per epoch")  # fmt: skip
    p.add_argument("-S", action="append", default=[], help="model.<variant>.K=V or train.K=V")
    a = p.parse_args()
    print(describe(), flush=True)
    prefix = f"model.{a.variant}."
    model_cfg = load_section(ModelConfig, f"model.{a.variant}", a.params,
                             [o for o in a.S if o.startswith(prefix)])  # fmt: skip
    base = load_section(TrainConfig, "train", a.params, [o for o in a.S if o.startswith("train.")])
    size = tuple(base.input_size)
    tests = {}
    for t in a.test:
        name, path = t.split("=", 1)
        path = Path(path)
        tests[name] = test_items(path.parent.parent.parent, path.name, size)
    data = load_site_frames(a.labels, a.site, base.min_mask_share)
    cells: dict[str, list[tuple[float, float | None]]] = {n: [] for n in tests}
    for seed in [int(s) for s in a.seeds.split(",")]:
        cfg = dataclasses.replace(base, seed=seed)
        tr, va = split_frames(data.frames, cfg.val_fraction, seed, cfg.split, cfg.split_blocks)
        train_set = FramesDataset(data.frames, tr, size, cache=True)
        val_set = FramesDataset(data.frames, va, size, cache=True)
        if a.curve > 0:
            curve(a.name, model_cfg, dataclasses.replace(cfg, select="last"), train_set, val_set,
                  tests, a.curve)  # fmt: skip
            continue
        t0 = time.perf_counter()
        with tempfile.TemporaryDirectory() as ckpt:
            result = fit(model_cfg, cfg, train_set, val_set, ckpt)
        row = {"seconds": round(time.perf_counter() - t0, 1), "best_epoch": result.best_epoch}
        for name, items in tests.items():
            auroc, shadow = scored(result.model.eval(), items)
            cells[name].append((auroc, shadow))
            row[name] = [round(auroc, 4), None if shadow is None else round(shadow, 1)]
        print(a.name, "seed", seed, json.dumps(row), flush=True)
    if a.curve > 0:
        return
    parts = [a.name]
    for name, got in cells.items():
        aurocs = np.array([g[0] for g in got])
        std = aurocs.std(ddof=1) if len(aurocs) > 1 else 0.0
        shadows = [g[1] for g in got if g[1] is not None]
        parts.append(f"{name} {aurocs.mean():.3f} ± {std:.3f}"
                     + (f" (shadowed {np.mean(shadows):.1f} %)" if shadows else ""))  # fmt: skip
    print("SUMMARY", " | ".join(parts), flush=True)


def curve(name, model_cfg, cfg, train_set, val_set, tests, every: int) -> None:
    """One seed's run, stopped every ``every`` epochs and resumed from its checkpoint (the same
    steps as one uninterrupted run): the AUROC of that epoch's weights on each test set, beside
    the validation loss the ``best`` selection reads."""
    with tempfile.TemporaryDirectory() as ckpt:
        for epoch in range(every, cfg.epochs + 1, every):
            result = fit(model_cfg, cfg, train_set, val_set, ckpt, stop_after=epoch)
            row = {"epoch": epoch, "val_loss": round(result.history[-1]["val_loss"], 9)}
            for test, items in tests.items():
                row[test] = round(scored(result.model.eval(), items)[0], 4)
            print(name, "seed", cfg.seed, "CURVE", json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
