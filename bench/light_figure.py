"""The picture of README "Same place, other light": one view of arroyo's test set at noon, at dusk
and overcast (conf/site/arroyo_dusk.yaml, arroyo_overcast.yaml), and what arroyo's density model
(seed 0, the default's features, fitted as the train stage fits it on arroyo's noon drive) flags
at each test set's theta*.

    .venv/bin/python bench/light_figure.py --data <clone after the other_light run> \
        --out docs/images/other_light.jpg

The view is the arroyo test image with the most vegetation; the other-light test sets hold the same
views (same seed). Green: vegetation at or above theta* (found); magenta: vegetation below it
(missed); red: ground at or above it (false alarm).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import yaml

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

ROOT = Path(__file__).resolve().parent.parent
LIGHTS = (("noon", "arroyo"), ("dusk", "arroyo_dusk"), ("overcast", "arroyo_overcast"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="clone with the three test sets")
    ap.add_argument("--size", default="192,320", help="model input H,W")
    ap.add_argument("--out", type=Path, default=Path("docs/images/other_light.jpg"))
    a = ap.parse_args()
    opts = fit_options(a.size)
    feats = yaml.safe_load((ROOT / "conf/model/density.yaml").read_text())["features"]
    model = B.fitted(a.data, "arroyo", 0, feats, opts, hood=True)
    columns, k = [], None
    for name, testset in LIGHTS:
        items = B.test_items(a.data, testset, opts.size)
        if k is None:
            k = int(np.argmax([(lab == VEGETATION).sum() for _, lab, _ in items]))
        rgb = test_image(a.data, testset, k)
        flagged, s = flagged_at_theta(model, items, k)
        vis = vegetation_overlay(rgb, items[k][1], flagged)
        top = rgb.copy()
        label(top, f"{testset} ({name})")
        label(vis, f"arroyo model: AUROC {s.auroc:.3f} on the test set")
        columns.append(np.concatenate([top, vis], 0))
    write_panels(a.out, columns)
    print(f"wrote {a.out} (test image {k})")


if __name__ == "__main__":
    main()
