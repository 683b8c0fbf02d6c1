"""The score stage's registration figure measures misregistration, not the LiDARs' ring spacing."""

from __future__ import annotations

import numpy as np

from terrainrisk.terrain.clouds import GROUND
from terrainrisk.terrain.truth_score import registration_error


def _rings(rng, n_rings, offset, z):
    # concentric rings on a gently sloped ground, as one LiDAR samples it (0.6 m apart)
    r = np.repeat(3.0 + 0.6 * np.arange(n_rings) + offset, 400)
    a = np.tile(np.linspace(-1.0, 1.0, 400), n_rings) + rng.normal(0, 1e-3, r.size)
    x, y = r * np.cos(a), r * np.sin(a)
    return np.stack([x, y, 0.05 * x + z], 1)


def test_registration_is_point_to_plane():
    rng = np.random.default_rng(0)
    a = _rings(rng, 12, 0.0, 0.0)
    for shift in (0.0, 0.05):
        b = _rings(rng, 12, 0.3, shift)  # rings interleaved with a's: 0.3 m point-to-point
        xyz = np.vstack([a, b])
        lidar = np.r_[np.zeros(len(a), int), np.ones(len(b), int)]
        cls = np.full(len(xyz), GROUND, np.uint8)
        err = registration_error(xyz, cls, lidar)
        assert abs(err - shift) < 0.01, (shift, err)
