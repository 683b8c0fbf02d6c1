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

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_density_features as B  # noqa: E402

from terrainrisk.eval.roc import ScoreHistogram, summarize  # noqa: E402
from terrainrisk.eval.testsets import GROUND, VEGETATION, open_testset, read_sample  # noqa: E402

FEATURES = ["lc_inv_mean3", "L_std5", "L_minstd11"]


def _label(img: np.ndarray, text: str) -> None:
    cv2.putText(img, text, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="clone with labels and test sets")
    ap.add_argument("--site", default="mojave", help="training site and test set")
    ap.add_argument("--size", default="192,320", help="model input H,W")
    ap.add_argument("--out", type=Path, default=Path("docs/images/hood_shadow.jpg"))
    a = ap.parse_args()
    opts = argparse.Namespace(components=6, trim=0.05, shadows=0.0,
                              size=tuple(int(v) for v in a.size.split(",")))  # fmt: skip
    items = B.test_items(a.data, a.site, opts.size)
    k = int(np.argmax([(shadow & (lab == GROUND)).sum() for _, lab, shadow in items]))
    rgb = read_sample(open_testset(a.data / "data/testsets" / a.site).samples[k])[0]
    panels = [rgb.copy()]
    _label(panels[0], f"{a.site} test image")
    for hood in (False, True):
        model = B.fitted(a.data, a.site, 0, FEATURES, opts, hood=hood)
        hist = ScoreHistogram()
        ups = list(B.upsampled_errors(model, items))
        for up, (_, lab, _) in zip(ups, items, strict=True):
            hist.add(up[lab == GROUND], up[lab == VEGETATION])
        _, lab, shadow = items[k]
        flagged = hist.binning.index(ups[k]) >= summarize(hist).theta_edge
        ground = lab == GROUND
        vis = (rgb * 0.55).astype(np.uint8)
        vis[ground & shadow & ~flagged] = (60, 120, 255)
        vis[ground & shadow & flagged] = (255, 40, 200)
        vis[ground & ~shadow & flagged] = (255, 60, 60)
        share = 100.0 * (ground & shadow & flagged).sum() / max(int((ground & shadow).sum()), 1)
        _label(vis, ("hood left out (default)" if hood else "every pixel (before)")
               + f": {share:.0f} % of shadows flagged")  # fmt: skip
        panels.append(vis)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(a.out), cv2.cvtColor(np.concatenate(panels, 1), cv2.COLOR_RGB2BGR),
                [cv2.IMWRITE_JPEG_QUALITY, 88])  # fmt: skip
    print(f"wrote {a.out} (test image {k})")


if __name__ == "__main__":
    main()
