"""The share of ground points that the clouds stage classes as obstacle, against the ground's local
slope: per truth-ground point of every 10th frame cloud, the slope of the plane through its
truth-ground neighbours within 1 m (PCA), binned (README "Steep ground").

    .venv/bin/python bench/obstacle_slopes.py --data <pipeline clone> --bag cliffs_train

Reads the clone's data/clouds/<bag>, data/truth/<bag> (the simulator's class per LiDAR point) and
data/extracted/<bag>/transforms.yaml (the LiDARs in the order the frame clouds number them). Also
prints the obstacle class's precision / recall over the frames read, to check the join against the
score stage's.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "src"))

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from scipy.spatial import cKDTree  # noqa: E402

from terrainrisk.core.ontology import ids_in_group  # noqa: E402
from terrainrisk.io.tf import load_transforms  # noqa: E402
from terrainrisk.terrain.clouds import OBSTACLE, load_frame_cloud  # noqa: E402
from terrainrisk.terrain.scoring import load_lidar_truth  # noqa: E402

BINS = [0, 10, 20, 30, 40, 50, 90]


def slopes(xyz: np.ndarray, radius: float = 1.0, min_points: int = 6) -> np.ndarray:
    """Degrees from horizontal of the plane through each point's neighbours (NaN where too few)."""
    out = np.full(len(xyz), np.nan)
    for j, nb in enumerate(cKDTree(xyz).query_ball_point(xyz, radius)):
        if len(nb) >= min_points:
            p = xyz[nb] - xyz[nb].mean(0)
            normal = np.linalg.eigh(p.T @ p)[1][:, 0]
            out[j] = np.degrees(np.arccos(min(1.0, abs(normal[2]))))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="pipeline clone")
    ap.add_argument("--bag", required=True)
    ap.add_argument("--every", type=int, default=10, help="every n-th frame cloud")
    a = ap.parse_args()
    clouds, truth = a.data / "data/clouds" / a.bag, a.data / "data/truth" / a.bag
    lidars = list(load_transforms(a.data / "data/extracted" / a.bag / "transforms.yaml")["lidars"])
    cls = {lid: load_lidar_truth(truth, lid)["cls"] for lid in lidars}
    ground_ids = ids_in_group("ground")
    obstacle_ids = ids_in_group("vegetation") + ids_in_group("other")
    parts, tp, fp, fn = [], 0, 0, 0
    for f in pd.read_parquet(clouds / "summary.parquet")["file"].tolist()[:: a.every]:
        c = load_frame_cloud(clouds / f)
        # the frame cloud's LiDAR index i is the i-th LiDAR of the scans, as the score stage reads it
        order = np.concatenate([np.flatnonzero(c["lidar"] == i) for i in range(len(lidars))])
        t = np.concatenate([cls[lid][c["src"][c["lidar"] == i]] for i, lid in enumerate(lidars)])
        xyz, obstacle = c["xyz"][order], c["cls"][order] == OBSTACLE
        ground, true_obstacle = np.isin(t, ground_ids), np.isin(t, obstacle_ids)
        tp += int((obstacle & true_obstacle).sum())
        fp += int((obstacle & ground).sum())
        fn += int((~obstacle & true_obstacle).sum())
        parts.append(pd.DataFrame({"obstacle": obstacle[ground], "slope": slopes(xyz[ground])}))
    d = pd.concat(parts, ignore_index=True)
    d["slope_deg"] = pd.cut(d["slope"], BINS)
    print(f"{a.bag}, every {a.every}th frame: obstacle precision {tp / max(tp + fp, 1):.3f}, recall "
          f"{tp / max(tp + fn, 1):.3f}; {len(d)} ground points, {100 * d['obstacle'].mean():.2f} % "
          "classed obstacle\n")  # fmt: skip
    print("| local slope | ground points | classed obstacle | of all false obstacles |")
    print("|---|---|---|---|")
    n_false = int(d["obstacle"].sum())
    for b, g in d.groupby("slope_deg", observed=True):
        print(f"| {b.left:g}–{b.right:g}° | {len(g)} | {100 * g['obstacle'].mean():.1f} % | "
              f"{100 * g['obstacle'].sum() / max(n_false, 1):.0f} % |")  # fmt: skip


if __name__ == "__main__":
    main()
