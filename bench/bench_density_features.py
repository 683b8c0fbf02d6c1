"""Choosing the density model's features: every site's model on every site's test set, over seeds.

How the default's features were chosen (README "Risk models"): each candidate is fitted, exactly
as the ``train`` stage fits it (``site_training.fit_density``, the stage's train /
validation split), on the labels of every site, and scored on every test set. The choice is made
on the cells whose test set is a *held-out* site (``--select``, by default redclay and meadow):
the candidate with the best worst case wins, ties within the seed spread going to the simpler
one. The arroyo and mojave test sets are printed but measure, they do not choose.

Each cell prints the AUROC and the share of shadowed ground flagged at theta* (the report's
"shadowed ground high-risk %"), both as the evaluate stage computes them (``scored``): the
model's error map (error scale from the validation split's driven pixels, ``set_error_scale``)
upsampled bilinearly to the label image, ground (negative), vegetation (positive) and shadowed
ground pixels (the test set's shadow masks) binned in ``roc.ScoreHistogram``, theta* (the ROC
point nearest (0, 1); the test set's min-max normalisation is monotone, so the bins decide it)
and the shadow share from ``roc.summarize`` / ``roc.share_at_or_above``. On every 4th label
pixel in each direction for speed. The summary gives each candidate's worst held-out AUROC and
worst held-out shadow share, and whether the worst AUROC is within ``--auroc-tolerance`` of the
first candidate's (put the default first).

Usage, in a clone where the four-site dataset has been built to the labels and test sets
(``dvc exp run -S dataset=four_sites -S '+site@sites.redclay=redclay' -S '+site@sites.meadow=meadow'``,
or ``dvc repro`` of those stages after composing it)::

    .venv/bin/python bench/bench_density_features.py --data . \
        --candidate default=a_centred,b_centred,L_std5,L_std11,L_contrast21 \
        --candidate inv=lc_inv_centred,L_std5,L_std11,L_contrast21

``--adapt redclay:meadow,...`` instead measures the site adaptation (``map_adapt``, as the adapt
stage runs it) of the first candidate's source model with the first 5, 10 and 30 s of the new
site's drive, untrimmed against trimmed (``--trim``), per seed.
"""

from __future__ import annotations

import argparse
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

from terrainrisk.eval.roc import ScoreHistogram, share_at_or_above, summarize  # noqa: E402
from terrainrisk.eval.testsets import GROUND, VEGETATION, open_testset, read_sample  # noqa: E402
from terrainrisk.learn.dataset import (  # noqa: E402
    FramesDataset,
    load_site_frames,
    resize_rgb,
    split_frames,
)
from terrainrisk.learn.density import (  # noqa: E402
    DensityModel,
    map_adapt,
    sample_driven_pixels,
)
from terrainrisk.learn.model import ModelConfig  # noqa: E402
from terrainrisk.learn.site_training import fit_density, limit_drive  # noqa: E402

SITES = "arroyo,mojave,redclay,meadow"


def training_frames(data: Path, site: str, seed: int, size: tuple[int, int], seconds: float = 0.0):
    """(image, mask) pairs of the train split, as the train stage draws it for ``seed`` (of the
    first ``seconds`` of the drive; 0: all)."""
    frames = limit_drive(load_site_frames(data / "data/labels" / site, site, 0.01), seconds).frames
    train_idx, _ = split_frames(frames, 0.2, seed, "random", 10)
    ds = FramesDataset(frames, train_idx, size, cache=False)
    return [ds.load(int(r)) for r in ds.indices]


def test_items(data: Path, testset: str, size: tuple[int, int]):
    """(image at the model size, label groups at full size, shadow mask at full size or None) of
    every test image."""
    ts = open_testset(data / "data/testsets" / testset)
    lut = ts.class_map.lut()
    items = []
    for s in ts.samples:
        rgb, label, shadow = read_sample(s)  # the evaluate stage's reader (shadow: mask > 127)
        items.append((resize_rgb(rgb, size), lut[label], shadow))
    return items


def upsampled_errors(model: DensityModel, items):
    """Each test image's error map (``inference``, the model's error scale) upsampled bilinearly
    to its label image, as the evaluate stage scores it; one at a time."""
    x = torch.from_numpy(np.stack([i.transpose(2, 0, 1) for i, _, _ in items])).float() / 255.0
    with torch.no_grad():
        err = torch.cat([model.inference(x[i : i + 16])[1] for i in range(0, len(x), 16)]).numpy()
    for e, (_, lab, _) in zip(err, items, strict=True):
        yield cv2.resize(e, (lab.shape[1], lab.shape[0]), interpolation=cv2.INTER_LINEAR)


def scored(model: DensityModel, items, stride: int = 4) -> tuple[float, float | None]:
    """(AUROC, % of shadowed ground at or above theta*) as the evaluate stage computes them: the
    error map (``inference``, the model's error scale) upsampled bilinearly to the label image,
    ground / vegetation / shadowed ground binned into ``roc.ScoreHistogram``, theta* and the
    shadow share from ``roc.summarize`` and ``roc.share_at_or_above`` (theta* = the point nearest
    (0, 1) of the test set's ROC; min-max normalisation is monotone, so the bins decide). On every
    ``stride``-th label pixel in each direction; None when the test set has no shadow masks."""
    hist = ScoreHistogram()
    shadows = False
    for up, (_, lab, shadow) in zip(upsampled_errors(model, items), items, strict=True):
        up, lab = up[::stride, ::stride], lab[::stride, ::stride]
        ground = lab == GROUND
        hist.add(up[ground], up[lab == VEGETATION])
        if shadow is not None:
            shadows = True
            hist.add_subset("shadow_ground", up[ground & shadow[::stride, ::stride]])
    s = summarize(hist)
    share = share_at_or_above(hist.subsets["shadow_ground"], s.theta_edge) if shadows else None
    return float(s.auroc), None if share is None else 100.0 * share


def hood_of(data: Path) -> list:
    """``sensors.camera.hood_polygon`` of the clone's params.yaml."""
    from omegaconf import OmegaConf

    return OmegaConf.to_container(OmegaConf.load(data / "params.yaml").sensors.camera.hood_polygon)


def fitted(
    data: Path, site: str, seed: int, feats: list[str], a, hood: bool = False
) -> DensityModel:
    """The train stage's fit (``fit_density``): the mixture on the train split's driven pixels,
    the error scale on the validation split's; ``hood``: ``model.exclude_hood`` with the clone's
    hood polygon."""
    frames = load_site_frames(data / "data/labels" / site, site, 0.01).frames
    train_idx, val_idx = split_frames(frames, 0.2, seed, "random", 10)
    model_cfg = ModelConfig(
        kind="density", features=feats, components=a.components, covariance="full",
        reg_covar=1e-3, pixels_per_frame=2000, max_iter=200, inits=1, trim=a.trim,
        shadows=a.shadows, exclude_hood=hood,
    )  # fmt: skip
    train_set = FramesDataset(frames, train_idx, a.size, cache=False)
    val_set = FramesDataset(frames, val_idx, a.size, cache=False)
    return fit_density(model_cfg, seed, train_set, val_set,
                       hood_polygon=hood_of(data) if hood else None)  # fmt: skip


def _cell(model: DensityModel, items) -> str:
    auc, shadow = scored(model, items)
    return f"{auc:.3f}" + ("" if shadow is None else f" ({shadow:.1f} %)")


def adaptation(a, feats: list[str], seeds: list[int], hood: bool = False) -> None:
    import copy

    print(f"\nadaptation of {feats}: AUROC on the new site's test set (and its shadowed ground "
          f"flagged at theta* %), untrimmed / trim {a.trim}, relevance {a.relevance:g}")  # fmt: skip
    for pair in a.adapt.split(","):
        src, dst = pair.split(":")
        items = test_items(a.data, dst, a.size)
        for seed in seeds:
            model = fitted(a.data, src, seed, feats, a, hood=hood)
            row = [f"0 s {_cell(model, items)}"]
            for secs in (5.0, 10.0, 30.0):
                frames = training_frames(a.data, dst, seed, a.size, secs)
                samples = sample_driven_pixels([f[0] for f in frames], [f[1] for f in frames],
                                               model.featurize, 2000, seed)  # fmt: skip
                got = []
                for trim in (0.0, a.trim):
                    m = copy.deepcopy(model)
                    map_adapt(m, samples, a.relevance, 1e-3, trim)
                    got.append(_cell(m, items))
                row.append(f"{secs:g} s {' / '.join(got)}")
            print(f"  {src} -> {dst} seed {seed}: " + ", ".join(row), flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=ROOT, help="clone with the four sites' data")
    ap.add_argument("--candidate", action="append", required=True,
                    help="name=feature,feature,...[;hood] (repeatable; ';hood': model."
                    "exclude_hood with the clone's sensors.camera.hood_polygon)")  # fmt: skip
    ap.add_argument("--sites", default=SITES, help="training sites and test sets")
    ap.add_argument("--tests", default="",
                    help="further test sets, scored and not trained on (e.g. arroyo_dusk)")  # fmt: skip
    ap.add_argument("--select", default="redclay,meadow", help="held-out test sets that choose")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--components", type=int, default=6)
    ap.add_argument("--trim", type=float, default=0.05)
    ap.add_argument("--size", default="96,160", help="model input H,W")
    ap.add_argument("--shadows", type=float, default=0.0,
                    help="share of the driven pixel samples drawn from copies with synthetic cast "
                    "shadows (model.<variant>.shadows)")  # fmt: skip
    ap.add_argument("--auroc-tolerance", type=float, default=0.005,
                    help="a candidate passes when its worst held-out AUROC is at most this below "
                    "the first candidate's")  # fmt: skip
    ap.add_argument("--adapt", default="", help="source:new,... pairs: measure adaptation instead")
    ap.add_argument(
        "--relevance", type=float, default=16.0, help="MAP relevance (train.adapt_relevance)"
    )
    a = ap.parse_args()
    torch.set_num_threads(1)
    size = a.size = tuple(int(v) for v in a.size.split(","))
    sites, seeds = a.sites.split(","), [int(s) for s in a.seeds.split(",")]
    select = a.select.split(",")
    print(describe())
    if a.adapt:
        feats, _, opts = a.candidate[0].split("=", 1)[1].partition(";")
        adaptation(a, feats.split(","), seeds, hood=opts == "hood")
        return
    tests = {t: test_items(a.data, t, size) for t in sites + [t for t in a.tests.split(",") if t]}
    summary = []
    for cand in a.candidate:
        name, spec = cand.split("=", 1)
        feats, _, opts = spec.partition(";")
        t0 = time.perf_counter()
        cells: dict[tuple[str, str], list[tuple[float, float | None]]] = {}
        for site in sites:
            for seed in seeds:
                model = fitted(a.data, site, seed, feats.split(","), a, hood=opts == "hood")
                for t, items in tests.items():
                    cells.setdefault((site, t), []).append(scored(model, items))
        print(f"\n{name}: {spec} ({len(seeds)} seeds, {time.perf_counter() - t0:.0f} s)")
        print("  cell: AUROC mean ± std; shadowed ground at or above theta* %, mean ± std")
        auc, shad = {}, {}
        for (site, t), v in cells.items():
            auc[site, t] = float(np.mean([r[0] for r in v]))
            sh = [r[1] for r in v if r[1] is not None]
            shad[site, t] = float(np.mean(sh)) if sh else None
            mark = "  (chooses)" if t in select else ""
            sh_txt = f"{shad[site, t]:5.1f} ± {np.std(sh):4.1f} %" if sh else "  n/a (no masks)"
            print(f"  {site:>8} -> {t:<8} {auc[site, t]:.3f} ± {np.std([r[0] for r in v]):.3f}"
                  f"   {sh_txt}{mark}", flush=True)  # fmt: skip
        held = [c for c in auc if c[1] in select]
        worst_auc = min(held, key=lambda c: auc[c])
        held_sh = [c for c in held if shad[c] is not None]
        worst_sh = max(held_sh, key=lambda c: shad[c]) if held_sh else None
        summary.append((name, auc[worst_auc], worst_auc, worst_sh and shad[worst_sh], worst_sh,
                        float(np.mean([auc[c] for c in held]))))  # fmt: skip
    print(
        "\ncandidate: worst / mean held-out AUROC, worst held-out shadowed ground % at theta* ("
        + ", ".join(select)
        + f" test sets); passes = worst AUROC within {a.auroc_tolerance} of "
        "the first candidate's"
    )
    base = summary[0][1]
    for name, worst, wc, sh, sc, mean in summary:
        sh_txt = "n/a" if sh is None else f"{sh:5.1f} ({sc[0]} -> {sc[1]})"
        ok = "passes" if worst >= base - a.auroc_tolerance else "FAILS"
        print(f"  {name:<16} {worst:.3f} ({wc[0]} -> {wc[1]}) / {mean:.3f}   {sh_txt}   {ok}")


if __name__ == "__main__":
    main()
