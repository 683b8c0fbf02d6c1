"""Wheel-trajectory projection: analytic pixels on a plane, distortion, near-plane clipping."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from terrainrisk.core.camera import CameraModel
from terrainrisk.core.errors import ConfigError
from terrainrisk.core.geometry import body_to_optical, from_xyz_rpy, invert
from terrainrisk.core.vehicle import VehicleGeometry
from terrainrisk.terrain.labels import LabelOptions, clip_polygon_near, fill_polygons, label_frame

# the paper's rho and a round 0.5 deg gate, no lift
OPTS = LabelOptions(rho=0.35, gate_deg=0.5, gate_below_deg=None, occlusion_lift=0.0)


def _vehicle(**kw):
    args = dict(
        wheelbase=2.67,
        track=1.52,
        tyre_width=0.25,
        body_box_min=[-0.6, -0.85, 0.0],
        body_box_max=[3.3, 0.85, 2.1],
        projected_wheels=["front_left", "front_right"],
    )
    args.update(kw)
    v = VehicleGeometry(**args)
    v.validate()
    return v


def _straight_drive(speed=8.0, steps=41, dt=0.1):
    T = np.tile(np.eye(4), (steps, 1, 1))
    T[:, 0, 3] = speed * dt * np.arange(steps)
    return T


def test_straight_drive_projects_to_expected_pixels():
    cam = CameraModel.from_hfov(480, 300, 80.0)
    T_base_cam = body_to_optical(from_xyz_rpy([1.2, 0, 1.75], [0, 0, 0]))  # level camera
    veh = _vehicle()
    fut = _straight_drive()
    lab = label_frame(cam, invert(T_base_cam), fut[0], fut, veh.contact_points(), None, None, OPTS)
    # contact point of the left tyre's outer side (side 1) at time k: base (2.67 + 0.8 k, 0.885, 0)
    # in the level camera: X = -0.885, Y = 1.75, Z = 2.67 + 0.8 k - 1.2
    k = np.arange(41)
    Z = 2.67 + 0.8 * k - 1.2
    f, cx, cy = cam.K[0, 0], cam.K[0, 2], cam.K[1, 2]
    u_exp = cx + f * (-(0.76 + 0.125)) / Z
    v_exp = cy + f * 1.75 / Z
    np.testing.assert_allclose(lab.uv[:, 0, 1, 0], u_exp, atol=1e-6)
    np.testing.assert_allclose(lab.uv[:, 0, 1, 1], v_exp, atol=1e-6)
    # the filled mask: a pixel between the left tyre's two projected lines at Z = 10 m is set,
    # a pixel between the two wheels is not
    Z0 = 10.0
    v0 = int(round(cy + f * 1.75 / Z0))
    u_left = int(round(cx + f * (-0.76) / Z0))
    assert lab.mask[v0, u_left] == 255
    assert lab.mask[v0, int(round(cx))] == 0
    assert not lab.occluded.any()


def test_distortion_matches_opencv_project_points():
    D = np.array([-0.2, 0.05, 0.001, -0.002, 0.0])
    cam = CameraModel(640, 480, np.array([[500, 0, 320], [0, 505, 240], [0, 0, 1.0]]), D)
    rng = np.random.default_rng(0)
    pts = np.stack([rng.uniform(-3, 3, 100), rng.uniform(-2, 2, 100), rng.uniform(2, 30, 100)], 1)
    ref, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), cam.K, D)
    np.testing.assert_allclose(cam.project(pts), ref.reshape(-1, 2), atol=1e-9)
    # pixel rays invert the distortion: projecting a ray gives back its pixel
    rays = cam.pixel_rays(step=37).reshape(-1, 3)
    back = cam.project(rays)
    us, vs = np.meshgrid(np.arange(0, 640, 37), np.arange(0, 480, 37))
    np.testing.assert_allclose(back, np.stack([us.ravel(), vs.ravel()], 1), atol=1e-3)


def test_near_plane_clip_keeps_quads_sane():
    cam = CameraModel.from_hfov(200, 100, 90.0)
    # a ground quad from 2 m behind the camera to 5 m in front, 1 m below it
    quad = np.array([[-0.5, 1.0, -2.0], [0.5, 1.0, -2.0], [0.5, 1.0, 5.0], [-0.5, 1.0, 5.0]])
    clipped = clip_polygon_near(quad, 0.5)
    assert len(clipped) == 4 and clipped[:, 2].min() == pytest.approx(0.5)
    mask = fill_polygons(cam, [quad], near=0.5)
    # projected through the camera the quad would flip; clipped, it fills the bottom centre only
    assert mask[99, 100] == 255 and mask[:40].sum() == 0
    ys, xs = np.nonzero(mask)
    assert xs.min() > 0 or ys.min() > 45  # bounded, not smeared across the image


def test_vehicle_config_errors_name_the_key():
    with pytest.raises(ConfigError, match="tyre_width"):
        _vehicle(tyre_width=0.0)
    with pytest.raises(ConfigError, match="body_box"):
        _vehicle(wheelbase=9.0)
    with pytest.raises(ConfigError, match="projected_wheels"):
        _vehicle(projected_wheels=["middle"])


def _image_quad(cam: CameraModel, uv: np.ndarray, depth: float = 10.0) -> np.ndarray:
    """A camera-frame quad at ``depth`` whose corners project to the pixels ``uv`` (4, 2)."""
    x = (uv[:, 0] - cam.K[0, 2]) / cam.K[0, 0] * depth
    y = (uv[:, 1] - cam.K[1, 2]) / cam.K[1, 1] * depth
    return np.c_[x, y, np.full(len(uv), depth)]


def test_fill_counts_the_pixels_whose_centres_are_inside():
    """Pixel centres at integers: a square from x 10.0 to 13.0 holds the centres 10, 11 and 12
    (an edge through a centre counts on its left and upper side); one from 10.2 to 12.7 holds
    11 and 12. cv2.fillPoly set every pixel the outline touched, which made both wider."""
    cam = CameraModel.from_hfov(40, 30, 60.0)
    for x0, x1, cols in [(10.0, 13.0, [10, 11, 12]), (10.2, 12.7, [11, 12])]:
        uv = np.array([[x0, 5.0], [x1, 5.0], [x1, 9.0], [x0, 9.0]])
        mask = fill_polygons(cam, [_image_quad(cam, uv)], near=0.5)
        ys, xs = np.nonzero(mask)
        assert sorted(set(xs)) == cols and sorted(set(ys)) == [5, 6, 7, 8]


def test_thin_far_stripes_fill_their_area():
    """A wheel track far ahead is a stripe 1.5-4 pixels wide: the mask's pixel count is its area
    within 2 % over many random placements (cv2.fillPoly at 4x, area-averaged: 10-23 % more)."""
    cam = CameraModel.from_hfov(480, 297, 90.0)
    rng = np.random.default_rng(0)
    for width in (1.5, 2.5, 4.0):
        filled = area = 0.0
        for _ in range(200):
            ang = rng.uniform(-0.5, 0.5)
            d = np.array([np.sin(ang), np.cos(ang)])
            n = np.array([d[1], -d[0]])
            o = rng.uniform([100, 100], [300, 200])
            uv = np.array([o, o + n * width, o + n * width + 20 * d, o + 20 * d])
            filled += (fill_polygons(cam, [_image_quad(cam, uv)], near=0.5) > 0).sum()
            area += 20 * width
        assert filled / area == pytest.approx(1.0, abs=0.02), width


def test_a_polygon_with_a_nan_vertex_is_left_out():
    """A NaN vertex would break the scanline fill's pairing of crossings (and smear spans across
    the other polygons): the polygon is left out, the others fill as they would alone."""
    cam = CameraModel.from_hfov(120, 80, 60.0)
    good = [
        _image_quad(cam, np.array([[10.0, 10.0], [30.0, 10.0], [30.0, 40.0], [10.0, 40.0]])),
        _image_quad(cam, np.array([[60.0, 20.0], [90.0, 25.0], [85.0, 70.0], [55.0, 60.0]])),
    ]
    bad = _image_quad(cam, np.array([[40.0, 5.0], [70.0, 5.0], [70.0, 50.0], [40.0, 50.0]]))
    bad[2, 1] = np.nan
    alone = fill_polygons(cam, good, near=0.5)
    assert alone.any()
    np.testing.assert_array_equal(fill_polygons(cam, [good[0], bad, good[1]], near=0.5), alone)
    # the same where the near-plane clip takes the slow path (polygons of different sizes)
    tri = _image_quad(cam, np.array([[100.0, 60.0], [110.0, 60.0], [105.0, 70.0], [100.0, 60.0]]))[
        :3
    ]
    both = fill_polygons(cam, [*good, tri], near=0.5)
    np.testing.assert_array_equal(fill_polygons(cam, [good[0], bad, good[1], tri], near=0.5), both)
