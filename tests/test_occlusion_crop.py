"""The fast labels core gives exactly the results of the code it replaced (issue 15 item 1): the
cropped range-image occlusion search (``min_range_image``) those of the whole-cloud one
(``min_range_image_reference``) per query ray on random scenes, and ``label_frame`` those of
``labels.reference_path`` (that search) per frame, and byte for byte through the labels stage on a
tiny simulated drive (tests/simtiny.py); the scanline fill (``fill_polygons``) the per-pixel
point-in-polygon test (``fill_polygons_reference``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from simtiny import run_stage, tiny_drive

from stages import clouds, labels
from terrainrisk.core.camera import CameraModel
from terrainrisk.core.geometry import body_to_optical, from_xyz_rpy, invert
from terrainrisk.core.vehicle import VehicleGeometry
from terrainrisk.terrain.labels import LabelOptions, label_frame, reference_path
from terrainrisk.terrain.occlusion import min_range_image, min_range_image_reference

BAG = "arroyo_train"


def _random_cloud(rng, n: int) -> np.ndarray:
    """Ground, boxes, points all round the camera (behind it, beside it, in its plane z = 0, a
    few centimetres away) and far off: every case the crop must get right."""
    g = np.stack([rng.uniform(-20, 20, n), rng.uniform(1.0, 2.5, n), rng.uniform(0.5, 60, n)], 1)
    boxes = []
    for cx, cz in rng.uniform([-8, 4], [8, 40], (12, 2)):
        m = n // 40
        boxes.append(np.stack([cx + rng.uniform(-0.6, 0.6, m), rng.uniform(-1.0, 1.8, m),
                               cz + rng.uniform(-0.6, 0.6, m)], 1))  # fmt: skip
    around = rng.normal(size=(n // 4, 3)) * rng.uniform(0.02, 80, (n // 4, 1))
    plane = np.stack([rng.uniform(-5, 5, 50), rng.uniform(-5, 5, 50), np.zeros(50)], 1)
    side = np.stack([rng.uniform(-30, 30, 200), rng.uniform(-2, 2, 200), rng.uniform(0, 0.05, 200)], 1)  # fmt: skip
    return np.concatenate([g, *boxes, around, plane, side])


def _random_queries(rng, m: int, wide: bool) -> np.ndarray:
    """Contact points on the ground ahead, some high or low (steep elevations); ``wide``: some
    anywhere round the camera too (behind it, far to the side near +-90 deg azimuth, in its
    plane)."""
    q = np.stack([rng.uniform(-10, 10, m), rng.uniform(1.2, 2.2, m), rng.uniform(1, 45, m)], 1)
    k = max(1, m // 10)
    q[:k, 1] = rng.uniform(-30, 30, k)  # steep
    if wide:
        q[k : 2 * k] = rng.normal(size=(k, 3)) * [20, 5, 3]  # anywhere round the camera
        q[2 * k : 3 * k, 2] = rng.uniform(-1e-3, 0.2, k)  # at the side
    return q


@pytest.mark.parametrize("seed", range(16))
def test_equals_the_reference_on_random_scenes(seed):
    rng = np.random.default_rng(seed)
    cloud = _random_cloud(rng, int(rng.integers(2_000, 40_000)))
    found = 0
    for points in (cloud.astype(np.float32), cloud):  # float32 as in the stage, float64 too
        for wide in (False, True):
            q = _random_queries(rng, int(rng.integers(1, 200)), wide)
            # the reference's image spans the queries' angles: coarse cells when they span all
            gate = float(rng.choice([0.25, 0.5] if wide else [0.1, 0.25, 0.5, 1.0, 2.0]))
            cell = float(rng.choice([0.25, 0.5] if wide else [0.05, 0.1, 0.25, 0.5]))
            below = [None, 0.0, 0.1, 0.3][int(rng.integers(4))]
            new = min_range_image(points, q, gate, cell, below)
            ref = min_range_image_reference(points, q, gate, cell, below)
            np.testing.assert_array_equal(new, ref)
            found += int(np.isfinite(ref).sum())
    assert found > 0


def test_equals_the_reference_at_the_edges():
    """No cloud, no query ahead, one point, every query behind, a cloud only behind."""
    q = np.array([[0.0, 1.0, 10.0], [1.0, 0.0, -5.0]])
    for cloud in (np.zeros((0, 3)), np.array([[0.0, 1.0, 5.0]]), np.array([[0.0, 1.0, -5.0]])):
        for queries in (q, q[1:], np.zeros((0, 3))):
            np.testing.assert_array_equal(
                min_range_image(cloud, queries, 0.5), min_range_image_reference(cloud, queries, 0.5)
            )


def _frame(rng):
    veh = VehicleGeometry(2.67, 1.52, 0.25, [-0.6, -0.85, 0], [3.3, 0.85, 2.1],
                          ["front_left", "front_right"])  # fmt: skip
    T_base_cam = body_to_optical(from_xyz_rpy([1.2, 0, 1.75], [0, rng.uniform(0, 0.3), 0]))
    speed, turn = rng.uniform(1, 10), rng.uniform(-0.3, 0.3)
    t = np.arange(41) * 0.1
    fut = np.stack([from_xyz_rpy([speed * ti, 2 * np.sin(turn * ti), 0.3 * np.sin(ti)],
                                 [0, 0, turn * ti]) for ti in t])  # fmt: skip
    return veh.contact_points(), invert(T_base_cam), fut


@pytest.mark.parametrize("seed", range(6))
def test_label_frame_equals_the_reference(seed):
    rng = np.random.default_rng(100 + seed)
    contacts, T_cam_base, fut = _frame(rng)
    n = 60_000
    x, y = rng.uniform(-5, 60, n), rng.uniform(-25, 25, n)
    cloud = np.stack([x, y, 0.3 * np.sin(x / 8) + rng.uniform(0, 0.1, n)], 1)
    for cx, cy in rng.uniform([5, -8], [45, 8], (25, 2)):
        sel = (np.abs(cloud[:, 0] - cx) < 0.7) & (np.abs(cloud[:, 1] - cy) < 0.7)
        cloud[sel, 2] += rng.uniform(0.3, 2.0, sel.sum())
    cloud = cloud.astype(np.float32)
    cam = CameraModel.from_hfov(480, 297, 80.0)
    # the spherical test: the one whose search the reference path replaces
    for opts in (LabelOptions(occlusion="spherical"),
                 LabelOptions(occlusion="spherical", rho=0.35, gate_deg=0.5, gate_below_deg=None,
                              occlusion_lift=0.0)):  # fmt: skip
        new = label_frame(cam, T_cam_base, fut[0], fut, contacts, cloud, None, opts)
        with reference_path():
            ref = label_frame(cam, T_cam_base, fut[0], fut, contacts, cloud, None, opts)
        assert ref.evidence.any() and ref.mask.any()
        for field in ("mask", "uv", "in_view", "occluded", "evidence", "p_cam"):
            np.testing.assert_array_equal(getattr(new, field), getattr(ref, field), err_msg=field)


@pytest.fixture(scope="module")
def drive(tmp_path_factory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("crop")
    d = tiny_drive(tmp, BAG)
    p = ("--params", d["params"], "--bag-id", BAG)
    run_stage(clouds.main, *p, "--extracted", d["extracted"], "--poses", d["poses"],
              "--out", tmp / "clouds", "clouds.jobs=1")  # fmt: skip
    d["clouds"] = tmp / "clouds"
    return d


def _files(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def test_labels_stage_writes_the_bytes_of_the_reference(drive, tmp_path):
    def run(out: Path) -> dict[str, bytes]:
        run_stage(labels.main, "--params", drive["params"], "--bag-id", BAG,
                  "--extracted", drive["extracted"], "--poses", drive["poses"],
                  "--clouds", drive["clouds"], "--out", out, "labels.jobs=1",
                  "labels.occlusion=spherical")  # fmt: skip
        return _files(out)

    new = run(tmp_path / "new")
    with reference_path():  # jobs=1: the frames are labelled in this process
        ref = run(tmp_path / "ref")
    assert len(ref) > 3 and sorted(new) == sorted(ref)
    assert [name for name in ref if new[name] != ref[name]] == []
    contacts = pd.read_parquet(tmp_path / "ref" / "contacts.parquet")
    assert contacts["evidence"].any()


def test_fill_equals_the_reference_behind_and_beside_the_camera():
    """Polygons crossing the near plane, wholly behind it, reaching past the image's edges, and
    overlapping: the scanline fill equals the per-pixel point-in-polygon test."""
    from terrainrisk.terrain.labels import fill_polygons, fill_polygons_reference

    cam = CameraModel.from_hfov(160, 99, 80.0)
    rng = np.random.default_rng(7)
    for _ in range(40):
        polys = list(rng.normal([0, 1, 8], [6, 2, 8], (int(rng.integers(1, 30)), 4, 3)))
        np.testing.assert_array_equal(
            fill_polygons(cam, polys, 0.5), fill_polygons_reference(cam, polys, 0.5)
        )
    behind = [np.array([[0, 1, -2], [1, 1, -2], [1, 1, -3], [0, 1, -3.0]])]
    assert not fill_polygons(cam, behind, 0.5).any()
