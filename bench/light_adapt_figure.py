"""The picture of README "Same place, other light", adapting: one view of mojave's test set at noon
and at dusk, and what mojave's density model flags at its own label-free threshold (what a
deployed model flags, no test labels): the noon model as it is, then adapted with the first
seconds of the dusk drive's masks as the adapt stage adapts it (``adapt_once``, first seed), at its
threshold calibrated again on that drive.

    .venv/bin/python bench/light_adapt_figure.py --data <pipeline clone: params.yaml, models/>
        --labels <folder of labels/mojave_dusk> --testsets <folder of the mojave and mojave_dusk
        test sets> --out docs/images/other_light_adapt.jpg

The view is the typical one, not the best: among the mojave test images with some vegetation
(mojave_dusk holds the same views), the one whose three vegetation shares (noon model at noon and
at dusk, adapted model at dusk) are nearest the test sets' (summed absolute difference); those are
printed. Green: vegetation at or above the threshold (found); magenta: vegetation below it
(missed); red: ground at or above it (false alarm). Each panel's figures are of that one image.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "src"), str(Path(__file__).parent)]
os.environ.setdefault("TQDM_DISABLE", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from _clone import add_clone_args, clone_folders, clone_sections  # noqa: E402
from _figures import label, vegetation_overlay, write_panels  # noqa: E402

from terrainrisk.eval.evaluation import ModelScorer  # noqa: E402
from terrainrisk.eval.testsets import GROUND, VEGETATION, open_testset, read_sample  # noqa: E402
from terrainrisk.learn.dataset import load_site_frames  # noqa: E402
from terrainrisk.learn.model import ModelConfig, check_input_size  # noqa: E402
from terrainrisk.learn.risk import load_model  # noqa: E402
from terrainrisk.learn.site_training import adapt_once, limit_drive  # noqa: E402
from terrainrisk.learn.training import TrainConfig  # noqa: E402


def flagged(loaded, rgb: np.ndarray, lab: np.ndarray) -> np.ndarray:
    """Pixels at or above the model's label-free threshold, as the evaluate stage counts them: the
    error map upsampled bilinearly to the label image, calibrated, against the stored risk."""
    scorer = ModelScorer(loaded)
    err = scorer.error_maps(rgb[None])[0]
    up = cv2.resize(err, (lab.shape[1], lab.shape[0]), interpolation=cv2.INTER_LINEAR)
    return scorer.calibrated(up) >= float(loaded.calibration["threshold"])


def panel(
    rgb: np.ndarray, lab: np.ndarray, hit: np.ndarray, title: str, caption: str
) -> np.ndarray:
    veg, ground = lab == VEGETATION, lab == GROUND
    vis = vegetation_overlay(rgb, lab, hit)
    top = rgb.copy()
    label(top, title)
    label(vis, f"{caption}: vegetation {100 * hit[veg].mean():.0f} %, "
               f"ground flagged {100 * hit[ground].mean():.0f} %")  # fmt: skip
    return np.concatenate([top, vis], 0)


MIN_VEGETATION_PX = 2000  # a view with less is not about vegetation


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_clone_args(ap)
    ap.add_argument("--site", default="mojave")
    ap.add_argument(
        "--seconds", type=float, default=5.0, help="seconds of the dusk drive adapted on"
    )
    ap.add_argument("--out", type=Path, default=Path("docs/images/other_light_adapt.jpg"))
    a = ap.parse_args()
    labels, testsets = clone_folders(a)
    dusk = f"{a.site}_dusk"
    model_cfg, train_cfg = clone_sections(a, (ModelConfig, "model.density"), (TrainConfig, "train"))
    source = a.data / "models" / a.site / "density" / "model.pt"
    noon_model = load_model(source)
    drive = load_site_frames(labels / dusk, dusk, train_cfg.min_mask_share)
    adapted = adapt_once(
        model_cfg,
        dataclasses.replace(train_cfg, drive_seconds=a.seconds, init_from=str(source)),
        limit_drive(drive, a.seconds),
        check_input_size(model_cfg, train_cfg.input_size),
    )
    noon_set, dusk_set = (open_testset(testsets / t) for t in (a.site, dusk))
    views = [
        [(rgb, ts.class_map.lut()[lab]) for rgb, lab, _ in map(read_sample, ts.samples)]
        for ts in (noon_set, dusk_set)
    ]
    runs = [(noon_model, 0, "noon model"), (noon_model, 1, "noon model"),
            (adapted, 1, f"adapted, {a.seconds:g} s of dusk")]  # fmt: skip
    hits = [[flagged(m, rgb, lab) for rgb, lab in views[s]] for m, s, _ in runs]
    shares, pooled = [], []
    for (_, s, _), hit in zip(runs, hits, strict=True):
        labs = [lab for _, lab in views[s]]
        per_view = [h[lab == VEGETATION].mean() for h, lab in zip(hit, labs, strict=True)]
        veg = sum(int(h[lab == VEGETATION].sum()) for h, lab in zip(hit, labs, strict=True))
        gnd = sum(int(h[lab == GROUND].sum()) for h, lab in zip(hit, labs, strict=True))
        n_veg = sum(int((lab == VEGETATION).sum()) for lab in labs)
        n_gnd = sum(int((lab == GROUND).sum()) for lab in labs)
        shares.append(np.array(per_view))
        pooled.append((veg / n_veg, gnd / n_gnd))
    enough = np.array([(lab == VEGETATION).sum() >= MIN_VEGETATION_PX for _, lab in views[0]])
    distance = sum(np.abs(sh - p[0]) for sh, p in zip(shares, pooled, strict=True))
    k = int(np.argmin(np.where(enough, distance, np.inf)))
    for (_, s, caption), (v, g) in zip(runs, pooled, strict=True):
        print(f"{caption} on {(a.site, dusk)[s]}: vegetation {100 * v:.1f} %, ground flagged "
              f"{100 * g:.1f} % (every test image)")  # fmt: skip
    columns = [
        panel(*views[s][k], hit[k], f"{(a.site, dusk)[s]} ({('noon', 'dusk')[s]})", caption)
        for (_, s, caption), hit in zip(runs, hits, strict=True)
    ]
    write_panels(a.out, columns)
    print(f"wrote {a.out} (test image {k})")


if __name__ == "__main__":
    main()
