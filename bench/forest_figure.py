"""The picture of docs/risk_models.md "A forest site": a taiga test image, and what a site's density
model (seed 0, fitted as the train stage fits it, the hood left out) flags at theta* with the
four features of the default before and with the default's five (``lc_rg_centred`` added).

    .venv/bin/python bench/forest_figure.py --data <clone with taiga's labels and test set> \
        --site taiga --out docs/images/forest_trees.jpg

The image is the test image with the most vegetation; theta* is the test set's (every image), as
the evaluate stage finds it. Green: vegetation at or above theta* (found); magenta: vegetation
below it (missed); red: ground at or above it (false alarm).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_density_features as B  # noqa: E402
from _figures import (  # noqa: E402
    fit_options,
    flagged_at_theta,
    label,
    test_image,
    vegetation_overlay,
    write_panels,
)

from terrainrisk.eval.testsets import VEGETATION  # noqa: E402

BEFORE = ["lc_inv_mean3", "L_std5", "L_minstd5", "L_minstd11"]
DEFAULT = [*BEFORE, "lc_rg_centred"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="clone with labels and test sets")
    ap.add_argument("--site", default="taiga", help="training site and test set")
    ap.add_argument("--size", default="192,320", help="model input H,W")
    ap.add_argument("--out", type=Path, default=Path("docs/images/forest_trees.jpg"))
    a = ap.parse_args()
    opts = fit_options(a.size)
    items = B.test_items(a.data, a.site, opts.size)
    k = int(np.argmax([(lab == VEGETATION).sum() for _, lab, _ in items]))
    rgb = test_image(a.data, a.site, k)
    panels = [rgb.copy()]
    label(panels[0], f"{a.site} test image")
    for name, feats in (("4 features (before)", BEFORE), ("+ lc_rg_centred (default)", DEFAULT)):
        model = B.fitted(a.data, a.site, 0, feats, opts, hood=True)
        flagged, s = flagged_at_theta(model, items, k)
        veg = items[k][1] == VEGETATION
        vis = vegetation_overlay(rgb, items[k][1], flagged)
        found = 100.0 * (veg & flagged).sum() / max(int(veg.sum()), 1)
        label(vis, f"{name}: AUROC {s.auroc:.3f}, {found:.0f} % of vegetation found")
        panels.append(vis)
    write_panels(a.out, panels)
    print(f"wrote {a.out} (test image {k})")


if __name__ == "__main__":
    main()
