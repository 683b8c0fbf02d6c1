"""Frames per second of the labels core: projection + occlusion + fill (no I/O).

A 200 000-point cloud (rolling ground with boxes standing on it), 2 wheels x 41 contact lines, a
480x297 camera (and 960x594), both occlusion methods. Usage: python bench/bench_labels.py
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _machine import describe  # noqa: E402

from terrainrisk.core.camera import CameraModel  # noqa: E402
from terrainrisk.core.geometry import body_to_optical, from_xyz_rpy, invert  # noqa: E402
from terrainrisk.core.vehicle import VehicleGeometry  # noqa: E402
from terrainrisk.terrain.labels import LabelOptions, label_frame  # noqa: E402


def scene(n=200_000, seed=0):
    rng = np.random.default_rng(seed)
    x, y = rng.uniform(0, 60, n), rng.uniform(-20, 20, n)
    z = 0.3 * np.sin(x / 8) + 0.2 * np.cos(y / 5)
    pts = np.stack([x, y, z], 1)
    for cx, cy in rng.uniform([10, -8], [50, 8], (30, 2)):
        sel = (np.abs(pts[:, 0] - cx) < 0.7) & (np.abs(pts[:, 1] - cy) < 0.7)
        pts[sel, 2] += rng.uniform(0.3, 2.0, sel.sum())
    return pts


def main() -> None:
    print(describe())
    cloud = scene()
    veh = VehicleGeometry(
        2.67, 1.52, 0.25, [-0.6, -0.85, 0], [3.3, 0.85, 2.1], ["front_left", "front_right"]
    )
    contacts = veh.contact_points()
    T_base_cam = body_to_optical(from_xyz_rpy([1.2, 0, 1.75], [0, 0.2, 0]))
    t = np.arange(41) * 0.1
    fut = np.stack(
        [
            from_xyz_rpy(
                [8.3 * ti, 2.0 * np.sin(ti / 2), 0.3 * np.sin(8.3 * ti / 8)], [0, 0, 0.1 * ti]
            )
            for ti in t
        ]
    )
    for w, h in ((480, 297), (960, 594)):
        cam = CameraModel.from_hfov(w, h, 80.0)
        for method in ("range_image", "kdtree"):
            opts = LabelOptions(rho=0.35, gate_deg=0.5, gate_below_deg=None, occlusion_lift=0.0,
                                method=method)  # fmt: skip
            label_frame(cam, invert(T_base_cam), fut[0], fut, contacts, cloud, None, opts)
            n, t0 = 0, time.perf_counter()
            while time.perf_counter() - t0 < 3.0:
                label_frame(cam, invert(T_base_cam), fut[0], fut, contacts, cloud, None, opts)
                n += 1
            dt = (time.perf_counter() - t0) / n
            print(
                f"labels core {w}x{h} {method:11s}: {1 / dt:7.1f} frames/s ({dt * 1e3:.2f} ms/frame, "
                f"{len(cloud)} cloud points, {contacts.shape[0]} wheels x {len(fut)} lines)"
            )


if __name__ == "__main__":
    main()
