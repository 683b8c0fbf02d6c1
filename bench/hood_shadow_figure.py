"""The picture of docs/risk_models.md "The vehicle's hood": a test image, and the shadowed ground that a site's
density model (the default's features, seed 0, fitted as the train stage fits it) flags at theta*,
with every pixel in its statistics and with the hood left out (``model.density.exclude_hood``).

    .venv/bin/python bench/hood_shadow_figure.py --data <clone after make repro> --site mojave \
        --out docs/images/hood_shadow.jpg

The image is the test image with the most shadowed ground; theta* is the test set's (every
image), as the evaluate stage finds it. Blue: shadowed ground below theta*; magenta: shadowed
ground at or above it; red: sunlit ground at or above it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_density_features as B  # noqa: E402
from _figures import fit_options, flagged_at_theta, label, test_image, write_panels  # noqa: E402

from terrainrisk.eval.testsets import GROUND  # noqa: E402

FEATURES = ["lc_inv_mean3", "L_std5", "L_minstd11"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="clone with labels and test sets")
    ap.add_argument("--site", default="mojave", help="training site and test set")
    ap.add_argument("--size", default="192,320", help="model input H,W")
    ap.add_argument("--out", type=Path, default=Path("docs/images/hood_shadow.jpg"))
    a = ap.parse_args()
    opts = fit_options(a.size)
    items = B.test_items(a.data, a.site, opts.size)
    k = int(np.argmax([(shadow & (lab == GROUND)).sum() for _, lab, shadow in items]))
    rgb = test_image(a.data, a.site, k)
    panels = [rgb.copy()]
    label(panels[0], f"{a.site} test image")
    for hood in (False, True):
        model = B.fitted(a.data, a.site, 0, FEATURES, opts, hood=hood)
        flagged, _ = flagged_at_theta(model, items, k)
        _, lab, shadow = items[k]
        ground = lab == GROUND
        vis = (rgb * 0.55).astype(np.uint8)
        vis[ground & shadow & ~flagged] = (60, 120, 255)
        vis[ground & shadow & flagged] = (255, 40, 200)
        vis[ground & ~shadow & flagged] = (255, 60, 60)
        share = 100.0 * (ground & shadow & flagged).sum() / max(int((ground & shadow).sum()), 1)
        label(vis, ("hood left out (default)" if hood else "every pixel (before)")
               + f": {share:.0f} % of shadows flagged")  # fmt: skip
        panels.append(vis)
    write_panels(a.out, panels)
    print(f"wrote {a.out} (test image {k})")


if __name__ == "__main__":
    main()
