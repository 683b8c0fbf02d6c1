"""Choosing the label-free threshold: Ground % / Vegetation % at each rule's threshold, every
site's model on every site's test set, over seeds.

A trained model stores a label-free threshold (``calibration.threshold``, a vehicle has it without
labels; Table I's theta* needs the test labels). Each rule here computes it from what the train
stage has without labels: the errors of the validation frames' driven pixels (per frame) and of
all their pixels (unlabelled, so allowed). This bench fits the models exactly as the train stage
does (``site_training.fit_density`` with ``conf/model/<variant>.yaml``'s features, trim, hood and
input size, its train / validation split, the error scale on the validation driven pixels),
computes every rule's threshold in error units (the risk is a
strictly increasing map of the error, so a threshold on one is a threshold on the other), and
counts, on every test set, the ground pixels below it (Ground %) and the vegetation pixels at or
above it (Vegetation %), as the evaluate stage does (the error map upsampled bilinearly to the
label image; every 4th label pixel in each direction, for speed).

The choice is made on the cells whose test set is a *held-out* site (``--select``, by default
redclay and meadow; trained on any site): the rule with the best worst case of the two figures
wins. The arroyo and mojave test sets are printed, but measure; they do not choose.

The VAE is too slow to fit here; with ``--vae site=<clone>`` the first seed's VAE of that clone
(``models/<site>/vae/model.pt``, its own labels for the validation split) is scored the same way.

Usage, in a clone where the four-site dataset has been built to the labels and test sets
(``dvc exp run -S dataset=four_sites -S '+site@sites.redclay=redclay' -S '+site@sites.meadow=meadow'``)::

    .venv/bin/python bench/bench_threshold.py --data <clone> \
        [--vae arroyo=<clone with models/arroyo/vae> --vae mojave=<...>]

The fits and error maps are cached in ``--cache`` (a folder, one ``.npz`` per model), so rules can
be added and re-measured without refitting.
"""

from __future__ import annotations

import argparse
import hashlib
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(ROOT / "src"))
from _machine import describe  # noqa: E402
from bench_density_features import hood_of  # noqa: E402

from terrainrisk.core.config import to_schema  # noqa: E402
from terrainrisk.eval.testsets import GROUND, VEGETATION, open_testset  # noqa: E402
from terrainrisk.learn.dataset import (  # noqa: E402
    FramesDataset,
    load_site_frames,
    read_rgb,
    resize_rgb,
    split_frames,
)
from terrainrisk.learn.model import ModelConfig  # noqa: E402
from terrainrisk.learn.risk import calibrate  # noqa: E402
from terrainrisk.learn.site_training import fit_density  # noqa: E402

SITES = "arroyo,mojave,redclay,meadow"


def variant_config(variant: str) -> ModelConfig:
    """``conf/model/<variant>.yaml``: the features, trim, hood and input size the train stage
    fits that variant with (the bench measures the current defaults, not a copy of them)."""
    from omegaconf import OmegaConf

    return to_schema(OmegaConf.load(ROOT / "conf/model" / f"{variant}.yaml"), ModelConfig,
                     f"model.{variant}")  # fmt: skip


STRIDE = 4


def _split(data: Path, site: str, seed: int, size):
    frames = load_site_frames(data / "data/labels" / site, site, 0.01).frames
    train_idx, val_idx = split_frames(frames, 0.2, seed, "random", 10)
    return (FramesDataset(frames, train_idx, size, cache=False),
            FramesDataset(frames, val_idx, size, cache=False))  # fmt: skip


def _errors(model, x: torch.Tensor) -> np.ndarray:
    with torch.no_grad():
        return torch.cat([model.inference(x[i : i + 8])[1] for i in range(0, len(x), 8)]).numpy()


def _val_errors(model, val_set: FramesDataset):
    """(error maps, driven masks) of the validation frames, (N, H, W) each."""
    x = torch.stack([val_set[i][0] for i in range(len(val_set))])
    m = torch.stack([val_set[i][1] for i in range(len(val_set))])[:, 0] > 0
    return _errors(model, x), m.numpy()


def test_items(data: Path, testset: str):
    ts = open_testset(data / "data/testsets" / testset)
    lut = ts.class_map.lut()
    return [
        (read_rgb(s.image), lut[cv2.imread(str(s.label), cv2.IMREAD_GRAYSCALE)]) for s in ts.samples
    ]


def _test_errors(model, items, size) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(ground errors, vegetation errors) on every STRIDE-th label pixel, as evaluate upsamples,
    and every pixel's error at the model's resolution (every 2nd row and column; no label
    needed: what a threshold recalibrated on the scored images sees)."""
    x = np.stack([resize_rgb(i, size).transpose(2, 0, 1) for i, _ in items])
    err = _errors(model, torch.from_numpy(x).float() / 255.0)
    g, v = [], []
    for e, (_, lab) in zip(err, items, strict=True):
        up = cv2.resize(e, (lab.shape[1], lab.shape[0]), interpolation=cv2.INTER_LINEAR)
        up, lab = up[::STRIDE, ::STRIDE], lab[::STRIDE, ::STRIDE]
        g.append(up[lab == GROUND])
        v.append(up[lab == VEGETATION])
    return np.concatenate(g), np.concatenate(v), err[:, ::2, ::2].ravel().astype(np.float32)


def _save(path: Path, err, mask, tests: dict) -> None:
    arrays = {"val_err": err.astype(np.float32), "val_mask": mask}
    for t, (g, v, a) in tests.items():
        arrays[f"test_{t}_ground"], arrays[f"test_{t}_veg"], arrays[f"test_{t}_all"] = g, v, a
    np.savez_compressed(path, **arrays)


def _load(path: Path):
    z = np.load(path)
    tests = {}
    for k in z.files:
        if k.startswith("test_") and k.endswith("_ground"):
            t = k[5:-7]
            tests[t] = (z[k], z[f"test_{t}_veg"], z[f"test_{t}_all"])
    return z["val_err"], z["val_mask"], tests


def density_cell(a, variant: str, site: str, seed: int, tests_items) -> Path:
    cfg = variant_config(variant)
    # keyed by the variant's settings too: a cache from another conf/ is not read back
    key = hashlib.sha1((repr(cfg) + "|all").encode()).hexdigest()[:10]
    path = a.cache / f"{variant}_{key}_{site}_{seed}.npz"
    if path.is_file():
        return path
    size = tuple(cfg.input_size) if cfg.input_size else a.size
    train_set, val_set = _split(a.data, site, seed, size)
    model = fit_density(cfg, seed, train_set, val_set, hood_polygon=hood_of(a.data))
    model.eval()
    err, mask = _val_errors(model, val_set)
    tests = {t: _test_errors(model, items, size) for t, items in tests_items.items()}
    _save(path, err, mask, tests)
    return path


def vae_cell(a, site: str, clone: Path, tests_items) -> Path:
    from terrainrisk.learn.risk import load_model

    path = a.cache / f"vae_{site}_0_all.npz"
    if path.is_file():
        return path
    loaded = load_model(clone / "models" / site / "vae" / "model.pt")
    seed = int(loaded.meta.get("seed", 0))
    _, val_set = _split(clone, site, seed, loaded.input_size)
    err, mask = _val_errors(loaded.model, val_set)
    stored = loaded.calibration["threshold_raw"]
    got = float(np.percentile(err[mask], 95))
    print(f"  vae {site}: stored p95 {stored:.5f}, recomputed {got:.5f}", flush=True)
    tests = {t: _test_errors(loaded.model, items, loaded.input_size)
             for t, items in tests_items.items()}  # fmt: skip
    _save(path, err, mask, tests)
    return path


def _otsu(v: np.ndarray, bins: int = 256) -> float:
    """Otsu's cut of ``v`` (the bin edge that maximises the between-class variance)."""
    hist, edges = np.histogram(v, bins=bins)
    p = hist / hist.sum()
    c = 0.5 * (edges[:-1] + edges[1:])
    w0, mu = np.cumsum(p)[:-1], np.cumsum(p * c)
    mu0, mu1 = mu[:-1] / np.maximum(w0, 1e-300), (mu[-1] - mu[:-1]) / np.maximum(1 - w0, 1e-300)
    return float(edges[1 + int(np.argmax(w0 * (1 - w0) * (mu0 - mu1) ** 2))])


def _logit(x):
    x = np.clip(np.asarray(x, np.float64), 1e-6, 1 - 1e-6)
    return np.log(x / (1 - x))


def _expit(z):
    return float(1 / (1 + np.exp(-z)))


def _rules(names: list[str], extra: bool) -> dict:
    """Rule name -> f(validation error maps, driven masks) -> threshold in error units. The
    library's rules (``model.<variant>.threshold``: driven_p<q>, all_p<q>) go through
    ``calibrate`` as the train stage calls it; ``--extra`` adds the others tried."""

    def library(spec):
        def rule(err, mask):
            cal = calibrate(err[mask], [50.0], 99.0, spec, all_errors=err.ravel())
            return cal["threshold_raw"]

        return rule

    rules = {n: library(n) for n in names}
    if not extra:
        return rules

    def frame_max(p):  # the worst frame's percentile of its driven pixels
        return lambda err, mask: float(
            max(np.percentile(e[m], p) for e, m in zip(err, mask, strict=True) if m.any())
        )

    def otsu_all(err, mask):  # a two-mode split of all pixels, on the logit of the error
        return _expit(_otsu(_logit(err.ravel())))

    def otsu_above(p):  # Otsu over the pixels less typical than the driven p-th percentile
        def rule(err, mask):
            lo = np.percentile(err[mask], p)
            a = err.ravel()
            return max(float(lo), _expit(_otsu(_logit(a[a > lo]))))

        return rule

    def fence(k):  # Tukey's fence on the logit of the driven errors: q3 + k (q3 - q1)
        def rule(err, mask):
            q1, q3 = np.percentile(_logit(err[mask]), [25, 75])
            return _expit(q3 + k * (q3 - q1))

        return rule

    def gap(f, pa):  # f of the way from the driven p95 to the all-pixel pa-th percentile (logit)
        def rule(err, mask):
            lo = _logit(np.percentile(err[mask], 95))
            hi = _logit(np.percentile(err.ravel(), pa))
            return _expit(lo + f * max(hi - lo, 0.0))

        return rule

    for spec in ("driven_p99", "driven_p99.9", "all_p50", "all_p70", "all_p77.5", "all_p80"):
        rules[spec] = library(spec)
    rules |= {f"frame_max_p{p:g}": frame_max(p) for p in (95, 99)}
    rules["otsu_logit_all"] = otsu_all
    rules |= {f"otsu_above_driven_p{p:g}": otsu_above(p) for p in (80, 95)}
    rules |= {f"fence_logit_k{k:g}": fence(k) for k in (1.5, 3)}
    rules |= {f"gap0.5_all_p{pa:g}": gap(0.5, pa) for pa in (50, 70)}
    return rules


def _test_rules(names: list[str]) -> dict:
    """Rule name -> f(every pixel's error over the scored test set's images) -> threshold: the
    library's all_p<q> recomputed on the images being scored instead of the training drive's
    validation frames (label-free: no mask, no label; "recal_" + the rule's name)."""

    def recal(q: float):
        return lambda every: float(np.percentile(every, q))

    return {f"recal_{n}": recal(float(n[len("all_p") :])) for n in names if n.startswith("all_p")}


def _oracle(g: np.ndarray, v: np.ndarray) -> float:
    """The best min(Ground %, Vegetation %) any threshold gives (needs the test labels)."""
    cand = np.quantile(np.concatenate([g, v]), np.linspace(0.002, 0.998, 500))
    return 100 * max(min(float((g < c).mean()), float((v >= c).mean())) for c in cand)


def _cell(arr) -> str:
    arr = np.asarray(arr)
    m = arr.mean(0)
    if len(arr) < 2:
        return f"{m[0]:.1f} / {m[1]:.1f}"
    sd = arr.std(0, ddof=1)
    return f"{m[0]:.1f} ± {sd[0]:.1f} / {m[1]:.1f} ± {sd[1]:.1f}"


def report(variant: str, models, rules: dict, sites: list[str], select: list[str]) -> None:
    """Print one variant's tables: per rule Ground % / Vegetation % per cell, then the summary."""
    got: dict[tuple[str, str, str], list[tuple[float, float]]] = {}
    best: dict[tuple[str, str], list[float]] = {}
    for site, _seed, path in models:
        err, mask, tests = _load(path)
        for t, (g, v, _) in tests.items():
            best.setdefault((site, t), []).append(_oracle(g, v))
        for rname, rule in rules.items():
            thr = None if rname.startswith("recal_") else rule(err, mask)
            for t, (g, v, every) in tests.items():
                at = rule(every) if thr is None else thr
                got.setdefault((rname, site, t), []).append(
                    (100 * float((g < at).mean()), 100 * float((v >= at).mean()))
                )
    n_seeds = len({s for _, s, _ in models})
    trained = list(dict.fromkeys(s for s, _, _ in models))
    tests_all = [t for t in sites if (trained[0], t) in best]
    print(f"\n## {variant} ({n_seeds} seed(s)): Ground % / Vegetation % at the label-free threshold "
          "(mean ± std over seeds; * = a held-out test set, which chooses)")  # fmt: skip
    head = "| rule | train \\ test | " + " | ".join(tests_all) + " |"
    print("\n" + head + "\n" + "|---" * (len(tests_all) + 2) + "|")
    for site in trained:
        cells = " | ".join(f"{np.mean(best[(site, t)]):.1f}" for t in tests_all)
        print(f"| best min(G, V), test labels | {site} | {cells} |")
    summary = []
    for rname in rules:
        held, per_seed = [], []
        for site in trained:
            row = []
            for t in tests_all:
                arr = np.array(got[(rname, site, t)])
                row.append(_cell(arr) + ("*" if t in select else ""))
                if t in select:
                    m = arr.mean(0)
                    held.append((float(min(m)), f"{site} → {t}",
                                 float(np.mean(best[(site, t)]) - min(m))))  # fmt: skip
                    per_seed.append(arr.min(1))
            print(f"| {rname} | {site} | " + " | ".join(row) + " |")
        worst = min(held)
        seed_worst = np.min(np.stack(per_seed), 0)  # each seed's worst held-out cell
        summary.append((rname, worst, seed_worst, max(h[2] for h in held),
                        np.mean([h[0] for h in held])))  # fmt: skip
    print(f"\n{variant}, held-out cells (test set in {', '.join(select)}): worst min(Ground %, "
          "Vegetation %), its cell, each seed's worst (mean ± std), the largest shortfall from "
          "the best threshold (test labels), the mean min")  # fmt: skip
    print("| rule | worst | cell | per seed | largest shortfall | mean |")
    print("|---|---|---|---|---|---|")
    for rname, worst, sw, short, mean in summary:
        sd = f" ± {np.std(sw, ddof=1):.1f}" if len(sw) > 1 else ""
        print(
            f"| {rname} | {worst[0]:.1f} | {worst[1]} | {np.mean(sw):.1f}{sd} | {short:.1f} | "
            f"{mean:.1f} |"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=ROOT, help="clone with the four sites' data")
    ap.add_argument("--sites", default=SITES, help="training sites and test sets")
    ap.add_argument("--select", default="redclay,meadow", help="held-out test sets that choose")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--variants", default="density,colour")
    ap.add_argument("--vae", action="append", default=[], help="site=clone with its vae model")
    ap.add_argument("--size", default="96,160",
                    help="model input H,W of a variant without its own input_size")  # fmt: skip
    ap.add_argument("--cache", type=Path, default=Path("/tmp/bench_threshold"))
    ap.add_argument("--rules", default="driven_p95,all_p75", help="library rules (old,new)")
    ap.add_argument("--extra", action="store_true", help="also the rules tried along the way")
    ap.add_argument("--tests", default="",
                    help="further test sets, scored by every model, trained on by none")  # fmt: skip
    ap.add_argument("--recalibrate", action="store_true",
                    help="also each all_p rule recomputed on the scored test set's images")  # fmt: skip
    a = ap.parse_args()
    torch.set_num_threads(1)
    a.size = tuple(int(v) for v in a.size.split(","))
    a.cache.mkdir(parents=True, exist_ok=True)
    sites, seeds = a.sites.split(","), [int(s) for s in a.seeds.split(",")]
    select = a.select.split(",")
    print(describe())
    t0 = time.perf_counter()
    extra_tests = [t for t in a.tests.split(",") if t]
    tests_items = {t: test_items(a.data, t) for t in sites + extra_tests}
    cells: dict[str, list[tuple[str, int, Path]]] = {}
    for variant in a.variants.split(","):
        for site in sites:
            for seed in seeds:
                p = density_cell(a, variant, site, seed, tests_items)
                cells.setdefault(variant, []).append((site, seed, p))
        print(f"{variant}: fitted or cached ({time.perf_counter() - t0:.0f} s)", flush=True)
    for spec in a.vae:
        site, clone = spec.split("=", 1)
        cells.setdefault("vae", []).append((site, 0, vae_cell(a, site, Path(clone), tests_items)))
    rules = _rules(a.rules.split(","), a.extra)
    if a.recalibrate:
        rules |= _test_rules(list(rules))
    for variant, models in cells.items():
        report(variant, models, rules, sites + extra_tests, select)
    print(f"\n({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
