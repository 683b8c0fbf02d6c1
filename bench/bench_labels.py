"""Frames per second of the labels core: projection + occlusion + fill (no I/O), on one core.

A 200 000-point cloud (rolling ground with boxes standing on it, float32 as the clouds stage
writes it), 2 wheels x 41 contact lines, a 480x297 camera (and 960x594), both search methods of
the spherical test, with the paper's gate (rho 0.35, a round 0.5 deg gate) and with the default
``labels`` keys of that test (rho 0.25, a 0.25 deg gate cut at the ray, the 0.06 m lift). The
range-image method runs twice in the same run, interleaved: the fast path
(what the stage runs: the cloud cropped to the cells the contact points' gates read before any
trigonometry) and the search it replaced (``labels.reference_path``: the whole-cloud search;
both fill with the scanline fill the stage runs); their outputs are
checked equal, and the ratio printed. The fill alone is timed against the one it replaced
(cv2.fillPoly at 4x, area-averaged; kept in this file), with the pixels each sets.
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
from terrainrisk.terrain.labels import (  # noqa: E402
    LabelOptions,
    contacts_in_camera,
    fill_polygons,
    label_frame,
    projected_polygons,
    quad_polygons,
    reference_path,
)

FIELDS = ("mask", "uv", "in_view", "occluded", "evidence", "p_cam")


def fill_fillpoly_4x(camera: CameraModel, polygons: list[np.ndarray], near: float) -> np.ndarray:
    """The fill the labels stage ran until 2026-12-21, kept here only to time against: cv2.fillPoly
    at 4x the image (3 sub-pixel bits), area-averaged over the polygons' box, pixels at least half
    covered. It sets every pixel the outline touches, so its stripes are wider than their area."""
    s, shift = 4, 3
    mask = np.zeros((camera.height, camera.width), np.uint8)
    pix = [q for stack in projected_polygons(camera, polygons, near) for q in stack]
    if not pix:
        return mask
    fine = np.zeros((camera.height * s, camera.width * s), np.uint8)
    scaled = [np.round(((p + 0.5) * s - 0.5) * (1 << shift)).astype(np.int32) for p in pix]
    cv2.fillPoly(fine, scaled, 255, lineType=cv2.LINE_8, shift=shift)
    pts = np.concatenate(scaled)
    x0, y0 = (np.maximum(pts.min(0) >> shift, 0) // s - 1).clip(0)
    x1, y1 = np.minimum((pts.max(0) >> shift) // s + 2, [camera.width, camera.height])
    if x1 > x0 and y1 > y0:
        box = fine[y0 * s : y1 * s, x0 * s : x1 * s]
        cover = cv2.resize(box, (int(x1 - x0), int(y1 - y0)), interpolation=cv2.INTER_AREA)
        mask[y0:y1, x0:x1][cover >= 128] = 255
    return mask


def _time_fill(cam: CameraModel, polygons: list[np.ndarray], seconds: float) -> None:
    """The scanline fill against the fill it replaced, alternating, on the same polygons."""
    rates = {"scanline": [], "fillPoly 4x": []}
    for _ in range(2):
        rates["scanline"].append(_rate(lambda: fill_polygons(cam, polygons, 0.5), seconds / 4))
        rates["fillPoly 4x"].append(
            _rate(lambda: fill_fillpoly_4x(cam, polygons, 0.5), seconds / 4)
        )
    new, old = (1e3 / float(np.mean(rates[k])) for k in rates)
    n_new = int((fill_polygons(cam, polygons, 0.5) > 0).sum())
    n_old = int((fill_fillpoly_4x(cam, polygons, 0.5) > 0).sum())
    print(
        f"fill {cam.width}x{cam.height}, {len(polygons)} quads: scanline {new:.2f} ms, fillPoly 4x "
        f"{old:.2f} ms, ratio {old / new:4.2f}; pixels {n_new} against {n_old} ({n_new / n_old - 1:+.1%})"
    )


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
        p_cam = contacts_in_camera(invert(T_base_cam), fut[0], fut, contacts)
        _time_fill(cam, quad_polygons(p_cam, np.ones(p_cam.shape[:3], bool)), args.seconds)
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
