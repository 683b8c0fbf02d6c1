"""Obstacle classification (clouds.obstacle_method): a hand-built cloud with sloped ground, a ditch,
a crest, tall grass, a bush and a rock, which the fitted ground surface gets right; a patch of
grass tufts whose ground the LiDAR does not see; bad input."""

from __future__ import annotations

import numpy as np
import pytest

from terrainrisk.core.errors import ConfigError
from terrainrisk.terrain.cloud_build import CloudsConfig
from terrainrisk.terrain.clouds import GROUND, OBSTACLE, local_plane, segment_ground

SURFACE = dict(method="surface", surface_sigma=1.0, surface_band=0.15, surface_iterations=2,
               surface_exclude=0.25)  # fmt: skip
THRESHOLDS = dict(cell=0.25, window=4.0, height_threshold=0.165, low_height=0.02, grow=0.25)


def terrain(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """A 10 % slope along x, a ditch (0.3 m deep, 3 m wide) across it at x = 4 and a crest (a
    ridge 0.3 m high, 4 m wide at its foot: no flat 4 m window fits on it) at x = -5."""
    z = 0.1 * x
    z -= 0.3 * np.clip(1 - ((x - 4.0) / 1.5) ** 2, 0, None)
    z += 0.3 * np.clip(1 - ((x + 5.0) / 2.0) ** 2, 0, None)
    return z


def scene(seed: int = 0):
    """(xyz, truth obstacle, part name per point): ground every 0.1 m with 1 cm noise, and the
    surfaces of the objects standing on it (only what is above the ground)."""
    rng = np.random.default_rng(seed)
    g = np.arange(-10, 10, 0.1)
    X, Y = np.meshgrid(g, g, indexing="ij")
    x, y = X.ravel(), Y.ravel()
    parts = [(np.stack([x, y, terrain(x, y)], 1), "ground")]

    def shell(cx, cy, rx, ry, rz, lift, n, name):
        d = rng.normal(size=(n, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        p = d * [rx, ry, rz] + [cx, cy, 0.0]
        p[:, 2] += terrain(cx, cy) + lift
        keep = p[:, 2] > terrain(p[:, 0], p[:, 1]) + 0.01
        parts.append((p[keep], name))

    def cone(cx, cy, r, h, n, name):
        t = rng.uniform(0, 1, n)  # fraction of the height
        a = rng.uniform(0, 2 * np.pi, n)
        rr = r * (1 - t)
        p = np.stack([cx + rr * np.cos(a), cy + rr * np.sin(a), terrain(cx, cy) + h * t], 1)
        keep = p[:, 2] > terrain(p[:, 0], p[:, 1]) + 0.01
        parts.append((p[keep], name))

    for i, cx in enumerate(np.arange(-8.0, 8.0, 0.7)):  # a band of tall grass at y = 6
        cone(cx, 6.0 + 0.3 * (i % 3), 0.2, 0.6, 300, "grass")
    shell(1.0, -4.0, 0.6, 0.5, 0.45, 0.15, 3000, "bush")
    shell(-1.5, 3.0, 0.25, 0.2, 0.3, 0.0, 800, "rock")
    xyz = np.concatenate([p for p, _ in parts])
    xyz[:, 2] += 0.01 * rng.standard_normal(len(xyz))
    names = np.concatenate([np.full(len(p), n) for p, n in parts])
    return xyz, names != "ground", names


def part_scores(cls: np.ndarray, truth: np.ndarray, names: np.ndarray, xyz: np.ndarray) -> dict:
    """Share of each part's points classified right (ground parts split by region)."""
    x = xyz[:, 0]
    region = np.where(names != "ground", names,
                      np.where(np.abs(x - 4) < 1.5, "ditch",
                               np.where(np.abs(x + 5) < 2.0, "crest", "slope")))  # fmt: skip
    right = (cls == OBSTACLE) == truth
    return {r: float(right[region == r].mean()) for r in np.unique(region)}


def test_surface_gets_every_part_right():
    xyz, truth, names = scene()
    cls = segment_ground(xyz, **THRESHOLDS, **SURFACE)
    got = part_scores(cls, truth, names, xyz)
    # the slope's few errors are ground within obstacle_grow of an object (1 cm noise over low_height)
    for part in ("slope", "ditch", "crest"):
        assert got[part] >= 0.95, (part, got)
    for part in ("grass", "bush", "rock"):
        assert got[part] >= 0.9, (part, got)
    pred = cls == OBSTACLE
    # precision: the ground right beside the objects (within obstacle_grow, above low_height)
    assert (pred & truth).sum() / pred.sum() >= 0.85
    assert (pred & truth).sum() / truth.sum() >= 0.9


def test_opening_cuts_the_crest_the_surface_keeps():
    """The first method (kept selectable) cuts the crest's top, the ditch's banks and the slope's
    edge: ground it calls obstacle, which the fitted surface keeps."""
    xyz, truth, names = scene()
    old = part_scores(segment_ground(xyz, **THRESHOLDS), truth, names, xyz)
    new = part_scores(segment_ground(xyz, **THRESHOLDS, **SURFACE), truth, names, xyz)
    for part in ("slope", "ditch", "crest"):
        assert old[part] < new[part], (part, old, new)


def tuft_patch(seed: int = 0):
    """(xyz, truth obstacle, true height above the ground): a 10 % slope sampled every 0.1 m, and
    on it a 4 x 4 m patch of grass tufts (cones 0.3 m tall, 0.22 m wide at the foot, every
    0.45 m, 60 points each) with the ground under each tuft unseen, as a LiDAR sees it."""
    rng = np.random.default_rng(seed)
    g = np.arange(-8, 8, 0.1)
    X, Y = np.meshgrid(g, g, indexing="ij")
    x, y = X.ravel(), Y.ravel()
    centres = [(cx + rng.uniform(-0.1, 0.1), cy + rng.uniform(-0.1, 0.1))
               for cx in np.arange(-2, 2, 0.45) for cy in np.arange(-2, 2, 0.45)]  # fmt: skip
    under = np.zeros(len(x), bool)
    for cx, cy in centres:
        under |= (x - cx) ** 2 + (y - cy) ** 2 < 0.22**2
    parts = [np.stack([x[~under], y[~under], 0.1 * x[~under]], 1)]
    for cx, cy in centres:
        t = rng.uniform(0, 1, 60) ** 0.7
        a = rng.uniform(0, 2 * np.pi, 60)
        r = 0.22 * (1 - t)
        parts.append(
            np.stack([cx + r * np.cos(a), cy + r * np.sin(a), 0.1 * cx + 0.3 * t + 0.02], 1)
        )
    xyz = np.concatenate(parts)
    truth = np.arange(len(xyz)) >= len(parts[0])
    height = xyz[:, 2] - 0.1 * xyz[:, 0]
    xyz[:, 2] += 0.01 * rng.standard_normal(len(xyz))
    return xyz, truth, height


def test_surface_leaves_out_the_cells_under_tufts():
    """Within a patch of tufts the lowest point of many cells is a tuft's foot, which lifted the
    plane there (surface_exclude null) and hid the feet below low_height; leaving out the cells
    that hold a tall point, and their neighbours, fits the plane to the open ground instead."""
    xyz, truth, height = tuft_patch()
    feet = truth & (height < 0.1)
    got = {}
    for exclude in (None, 0.25):
        pred = (
            segment_ground(xyz, **THRESHOLDS, **{**SURFACE, "surface_exclude": exclude}) == OBSTACLE
        )
        got[exclude] = (pred[feet].mean(), (pred & truth).sum() / pred.sum(), pred[truth].mean())
    assert got[None][0] < 0.93 and got[0.25][0] > 0.96, got  # the feet found
    assert got[0.25][1] >= 0.93 and got[0.25][2] >= 0.99, got  # precision / recall overall
    # nothing changes far from the patch: the open slope stays ground
    far = segment_ground(xyz, **THRESHOLDS, **SURFACE)[(np.abs(xyz[:, 0]) > 4) & ~truth]
    assert (far == GROUND).all()


def test_local_plane_recovers_a_plane_and_reports_no_ground():
    X, Y = np.meshgrid(np.arange(30.0), np.arange(40.0), indexing="ij")
    z = 2.0 + 0.3 * X - 0.1 * Y
    w = np.zeros_like(z)
    w[::3, ::2] = 1
    w[:, 30:] = 0  # no ground on the right: not ok there, NaN
    h, ok = local_plane(z, w, 2.0)
    inside = ok & (Y < 25)
    assert inside.sum() > 500
    assert np.abs(h[inside] - z[inside]).max() < 5e-3  # float32 moments, a small ridge
    assert not ok[:, 37:].any() and np.isnan(h[:, 37:]).all()


@pytest.mark.parametrize("method", ["opening", "surface"])
def test_bad_input(method):
    kw = {**THRESHOLDS, **SURFACE, "method": method}
    assert segment_ground(np.zeros((0, 3)), **kw).shape == (0,)
    assert (segment_ground(np.full((5, 3), np.nan), **kw) == GROUND).all()
    xyz, truth, _ = scene()
    bad = xyz.copy()
    bad[::50] = np.nan
    bad[1::50, 2] = np.inf
    cls = segment_ground(bad, **kw)
    finite = np.isfinite(bad).all(1)
    assert (cls[~finite] == GROUND).all()
    # the finite points are classified as without the bad ones
    assert np.array_equal(cls[finite], segment_ground(bad[finite], **kw))
    one = segment_ground(np.array([[1.0, 2.0, 3.0]]), **kw)
    assert one.tolist() == [GROUND]
    with pytest.raises(ValueError, match="unknown obstacle method"):
        segment_ground(xyz, **{**kw, "method": "nope"})


def test_surface_exclude_must_be_a_reach_or_null():
    CloudsConfig(surface_exclude=None).validate()
    CloudsConfig(surface_exclude=0.0).validate()
    with pytest.raises(ConfigError, match="clouds.surface_exclude"):
        CloudsConfig(surface_exclude=-0.25).validate()
    with pytest.raises(ConfigError, match="clouds.surface_exclude"):
        CloudsConfig(surface_exclude=float("nan")).validate()
