"""Frames per second of the labels core: projection + occlusion + fill (no I/O), on one core.

A 200 000-point cloud (rolling ground with boxes standing on it, float32 as the clouds stage
writes it), 2 wheels x 41 contact lines, a 480x297 camera (and 960x594), both search methods of
the spherical test, with the paper's gate (rho 0.35, a round 0.5 deg gate) and with the default
``labels`` keys of that test (rho 0.25, a 0.25 deg gate cut at the ray, the 0.06 m lift). The
range-image method runs twice in the same run, interleaved: the fast path
(what the stage runs: the cloud cropped to the cells the contact points' gates read before any
trigonometry) and the search it replaced (``labels.reference_path``: the whole-cloud search;
both fill with the scanline fill the stage runs); their outputs are
checked equal, and the ratio printed.
BLAS and OpenCV are held to one thread. Usage: python bench/bench_labels.py [--seconds 3]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _machine import describe  # noqa: E402

from terrainrisk.core.camera import CameraModel  # noqa: E402
from terrainrisk.core.geometry import body_to_optical, from_xyz_rpy, invert  # noqa: E402
from terrainrisk.core.vehicle import VehicleGeometry  # noqa: E402
from terrainrisk.terrain.labels import LabelOptions, label_frame, reference_path  # noqa: E402

FIELDS = ("mask", "uv", "in_view", "occluded", "evidence", "p_cam")


def scene(n=200_000, seed=0):
    rng = np.random.default_rng(seed)
    x, y = rng.uniform(0, 60, n), rng.uniform(-20, 20, n)
    z = 0.3 * np.sin(x / 8) + 0.2 * np.cos(y / 5)
    pts = np.stack([x, y, z], 1)
    for cx, cy in rng.uniform([10, -8], [50, 8], (30, 2)):
        sel = (np.abs(pts[:, 0] - cx) < 0.7) & (np.abs(pts[:, 1] - cy) < 0.7)
        pts[sel, 2] += rng.uniform(0.3, 2.0, sel.sum())
    return pts


def _rate(call, seconds: float) -> float:
    """Frames per second of ``call`` over about ``seconds`` (after one warm-up call)."""
    call()
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        call()
        n += 1
    return n / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0, help="per measurement")
    args = ap.parse_args()
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)
    cv2.setNumThreads(1)
    print(describe())
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    cloud = scene().astype(np.float32)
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
    # the spherical test: the one the 100 frames/s target and the fast search are about (the
    # labels default, combined, needs the LiDAR scans: timed by bench_occlusion_methods.py)
    paper = dict(
        occlusion="spherical", rho=0.35, gate_deg=0.5, gate_below_deg=None, occlusion_lift=0.0
    )
    spherical = dict(occlusion="spherical")
    for w, h in ((480, 297), (960, 594)):
        cam = CameraModel.from_hfov(w, h, 80.0)
        for keys, base in (("paper", paper), ("default", spherical)):
            for method in ("range_image", "kdtree"):
                opts = LabelOptions(**{**base, "method": method})

                def frame(opts=opts, cam=cam):
                    return label_frame(cam, invert(T_base_cam), fut[0], fut, contacts, cloud, None, opts)  # fmt: skip

                what = f"labels core {w}x{h} {keys:7s} {method:11s}"
                if method == "kdtree":
                    print(f"{what}: {_rate(frame, args.seconds):7.1f} frames/s")
                    continue
                new = frame()
                with reference_path():
                    ref = frame()
                same = all(np.array_equal(getattr(new, f), getattr(ref, f)) for f in FIELDS)
                # interleaved halves, so that a change of the machine's load hits both alike
                rates = {"fast": [], "reference": []}
                for _ in range(2):
                    rates["fast"].append(_rate(frame, args.seconds / 2))
                    with reference_path():
                        rates["reference"].append(_rate(frame, args.seconds / 2))
                fast, slow = (float(np.mean(rates[k])) for k in ("fast", "reference"))
                print(
                    f"{what}: fast {fast:7.1f} frames/s, reference {slow:7.1f} frames/s, "
                    f"ratio {fast / slow:5.2f}, outputs {'equal' if same else 'DIFFER'} "
                    f"({len(cloud)} cloud points, {contacts.shape[0]} wheels x {len(fut)} lines)"
                )
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
