"""Occlusion filtering: a box standing on a plane hides the contact points behind it."""

from __future__ import annotations

import numpy as np
import pytest

from terrainrisk.terrain.occlusion import min_range_image, min_range_kdtree, occluded_points


def _scene(rng):
    """A camera 1.75 m above a flat plane (optical frame: y down), a 1 m box 10 m ahead."""
    # ground plane y = +1.75 (below the camera), x in [-8, 8], z in [1, 40]
    g = np.stack([rng.uniform(-8, 8, 60000), np.full(60000, 1.75), rng.uniform(1, 40, 60000)], 1)
    # box front face at z = 10, x in [-0.5, 0.5], from the ground up 1.5 m (y from 1.75 to 0.25)
    b = np.stack(
        [rng.uniform(-0.5, 0.5, 4000), rng.uniform(0.25, 1.75, 4000), np.full(4000, 10.0)], 1
    )
    return np.concatenate([g, b])


def _queries():
    """Contact points on the ground along x = 0 (behind the box after z = 10) and x = 3 (clear)."""
    z = np.arange(4.0, 36.0, 1.0)
    centre = np.stack([np.zeros_like(z), np.full_like(z, 1.75), z], 1)
    side = np.stack([np.full_like(z, 3.0), np.full_like(z, 1.75), z], 1)
    return z, centre, side


@pytest.mark.parametrize("method", ["kdtree", "range_image"])
def test_points_behind_box_are_occluded(method):
    rng = np.random.default_rng(0)
    cloud = _scene(rng)
    z, centre, side = _queries()
    occ_c, ev_c = occluded_points(cloud, centre, rho=0.35, gate_deg=0.5, method=method)
    occ_s, _ = occluded_points(cloud, side, rho=0.35, gate_deg=0.5, method=method)
    # the box (top at 1.5 m) hides the ground from the camera (1.75 m high) from z = 10 up to
    # where the line of sight over the box's top lands: z = 10 * 1.75 / (1.75 - 1.5) = 70 m;
    # points a bit beyond 10/(1-rho) ~ 15.4 m and beyond are flagged; in front they are visible
    assert not occ_c[z < 9.5].any()
    assert occ_c[z >= 16].all()
    assert not occ_s.any()
    assert ev_c[z >= 10].all()


def test_methods_agree_on_random_scene():
    rng = np.random.default_rng(1)
    cloud = _scene(rng)
    q = np.stack([rng.uniform(-6, 6, 500), np.full(500, 1.75), rng.uniform(3, 38, 500)], 1)
    a, _ = occluded_points(cloud, q, method="kdtree", gate_deg=0.5)
    b, _ = occluded_points(cloud, q, method="range_image", gate_deg=0.5, cell_deg=0.1)
    assert (a == b).mean() > 0.97


def test_no_cloud_near_ray_is_no_evidence():
    cloud = np.array([[0.0, 0.0, 5.0]])
    q = np.array([[5.0, 0.0, 5.0], [0.0, 0.0, 10.0]])
    for fn in (min_range_kdtree, min_range_image):
        r = fn(cloud, q, 0.5)
        assert np.isinf(r[0]) and r[1] == pytest.approx(5.0)
    occ, ev = occluded_points(cloud, q)
    assert list(ev) == [False, True] and list(occ) == [False, True]


def test_sign_convention_visible_ground_is_not_occluded():
    """A cloud point at the contact point's own range (visible ground) never occludes it."""
    q = np.array([[0.0, 1.75, 20.0]])
    occ, _ = occluded_points(q * 1.001, q)
    assert not occ[0]
    occ, _ = occluded_points(q * 0.5, q)  # something at half the distance on the same ray
    assert occ[0]


@pytest.mark.parametrize("method", ["kdtree", "range_image"])
def test_gate_cut_below_the_ray_spares_a_crest_the_ray_passes_over(method):
    def at(r, el_deg, az_deg=0.0):
        e, a = np.radians(el_deg), np.radians(az_deg)
        return np.array([r * np.cos(e) * np.sin(a), -r * np.sin(e), r * np.cos(e) * np.cos(a)])

    p = at(30.0, -3.0)[None]
    crest_face = np.array([at(15.0, -3.0 - d, a) for d in (0.3, 0.4) for a in (-0.1, 0.1)])
    bush = np.array([at(15.0, -3.0 + d, a) for d in (0.1, 0.3) for a in (-0.1, 0.1)])
    kw = dict(rho=0.35, gate_deg=0.5, method=method, cell_deg=0.1)
    assert occluded_points(crest_face, p, **kw)[0].all()  # round gate: the near face counts
    assert not occluded_points(crest_face, p, below_deg=0.1, **kw)[0].any()
    assert occluded_points(bush, p, below_deg=0.1, **kw)[0].all()  # on / above the ray: hidden
