"""Visibility by ray casting (labels.occlusion: voxel), by the LiDARs' range images (lidar_range)
and by both (combined) on a hand-built scene: a wall, a bush, a crest and tall grass, against
truth from exact ray marching through the same solids."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from terrainrisk.core.errors import ConfigError, InputError
from terrainrisk.sim.lidar import VLP32C_ELEVATIONS_DEG
from terrainrisk.terrain import lidar_view
from terrainrisk.terrain.clouds import LidarScans
from terrainrisk.terrain.labelling import LabelsConfig
from terrainrisk.terrain.lidar_view import (
    RangeImage,
    beam_layout,
    free_space,
    lidar_verdicts,
    range_image,
)
from terrainrisk.terrain.occlusion import raycast_occluded

CAMERA = np.array([0.0, 0.0, 1.8])
LIDAR = np.array([0.3, 0.0, 2.0])
LIFT = 0.1
GRASS = [(6.0 + 0.4 * i, 1.0 + 0.3 * (i % 2), 0.15, 0.7) for i in range(5)]  # x, y, radius, height


def ground(x: np.ndarray) -> np.ndarray:
    """Flat, then a crest 0.6 m high at x 20-24 (a smooth bump), flat again."""
    return 0.6 * np.clip(1 - np.abs(x - 22.0) / 2.0, 0, None) ** 0.5


def solid(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(inside the terrain, inside an obstacle) of points (N, 3)."""
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    wall = (x >= 10.0) & (x <= 10.3) & (y >= -3.0) & (y <= -0.5) & (z <= 1.5)
    bush = np.linalg.norm(p - [14.0, 1.5, 0.6], axis=1) <= 0.7
    grass = np.zeros(len(p), bool)
    for gx, gy, r, h in GRASS:
        cone_r = r * (1 - z / h)
        grass |= (z >= 0) & (z <= h) & (np.hypot(x - gx, y - gy) <= cone_r)
    return z < ground(x), wall | bush | grass


def blocked_exact(origin: np.ndarray, targets: np.ndarray, step: float = 0.01) -> np.ndarray:
    """Does the segment origin -> target (less its last 2 cm) pass through a solid? (1 cm steps)"""
    vec = targets - origin
    length = np.linalg.norm(vec, axis=1)
    out = np.zeros(len(targets), bool)
    for i in range(0, len(targets), 64):  # chunks of rays, every sample at once within a chunk
        sl = slice(i, i + 64)
        t = np.arange(step, length[sl].max(), step)
        s = origin + vec[sl, None, :] * (t[None, :, None] / length[sl, None, None])
        inside = np.logical_or(*solid(s.reshape(-1, 3))).reshape(s.shape[:2])
        inside &= t[None, :] < length[sl, None] - 0.02
        out[sl] = inside.any(1)
    return out


def lidar_cloud(rng) -> tuple[np.ndarray, np.ndarray]:
    """Surface points the LiDAR sees (not hidden from it), with class 1 on obstacles."""
    gx, gy = np.meshgrid(np.arange(1.0, 32.0, 0.1), np.arange(-4.0, 4.0, 0.1), indexing="ij")
    g = np.stack([gx.ravel(), gy.ravel(), ground(gx.ravel())], 1)
    parts, cls = [g], [np.zeros(len(g), np.uint8)]
    wy, wz = np.meshgrid(np.arange(-3.0, -0.5, 0.05), np.arange(0.0, 1.5, 0.05), indexing="ij")
    parts.append(np.stack([np.full(wy.size, 10.0), wy.ravel(), wz.ravel()], 1))  # its front face
    u = rng.normal(size=(6000, 3))
    parts.append([14.0, 1.5, 0.6] + 0.7 * u / np.linalg.norm(u, axis=1, keepdims=True))
    for gx0, gy0, r, h in GRASS:
        z = rng.uniform(0, h, 800)
        a = rng.uniform(0, 2 * np.pi, 800)
        rr = r * (1 - z / h)
        parts.append(np.stack([gx0 + rr * np.cos(a), gy0 + rr * np.sin(a), z], 1))
    for p in parts[1:]:
        cls.append(np.ones(len(p), np.uint8))
    xyz, c = np.concatenate(parts), np.concatenate(cls)
    # what the LiDAR sees: the segment from it to the point, less the last 5 cm, is free
    seen = ~blocked_exact(
        LIDAR, xyz + 0.05 * (LIDAR - xyz) / np.linalg.norm(LIDAR - xyz, axis=1, keepdims=True)
    )
    return xyz[seen], c[seen]


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(3)
    xyz, cls = lidar_cloud(rng)
    qx, qy = np.meshgrid(np.arange(3.0, 30.0, 0.5), np.arange(-2.75, 3.0, 0.5), indexing="ij")
    contacts = np.stack([qx.ravel(), qy.ravel(), ground(qx.ravel())], 1)
    query = contacts + [0.0, 0.0, LIFT]
    return xyz, cls, query, blocked_exact(CAMERA, query)


def test_scene_has_every_kind_of_occlusion(scene):
    _, _, query, truth = scene
    x, y = query[:, 0], query[:, 1]
    assert truth[(x > 10.5) & (x < 14) & (y < -1)].all()  # behind the wall
    assert truth[(x > 24.5) & (x < 27) & (np.abs(y) < 1)].mean() > 0.9  # behind the crest
    assert truth[(x > 14.8) & (x < 16) & (np.abs(y - 1.5) < 0.3)].any()  # behind the bush
    assert not truth[(x < 5.5)].any()  # open ground before the grass
    assert 0.15 < truth.mean() < 0.6


@pytest.mark.parametrize("radius", [0.1, None])
def test_voxel_raycast_precision_recall(scene, radius):
    xyz, cls, query, truth = scene
    occ, ev = raycast_occluded(CAMERA, query, xyz, cls == 1, 0.15, 0.25, 0.15, radius)
    tp = (occ & truth).sum()
    precision, recall = tp / occ.sum(), tp / truth.sum()
    assert precision >= 0.9 and recall >= 0.9, (precision, recall)
    assert ev[occ].all()


def test_voxel_raycast_is_deterministic_and_handles_empty(scene):
    xyz, cls, query, _ = scene
    a = raycast_occluded(CAMERA, query, xyz, cls == 1)
    b = raycast_occluded(CAMERA, query, xyz[::-1], (cls == 1)[::-1])
    assert (a[0] == b[0]).all()
    occ, ev = raycast_occluded(CAMERA, query, np.zeros((0, 3)), np.zeros(0, bool))
    assert not occ.any() and not ev.any()
    occ, ev = raycast_occluded(CAMERA, np.zeros((0, 3)), xyz, cls == 1)
    assert occ.shape == (0,)


def test_unknown_occlusion_test_is_a_config_error():
    with pytest.raises(
        ConfigError, match=r"labels\.occlusion.*'raytrace'.*spherical, voxel, lidar_range, combined"
    ):
        LabelsConfig(occlusion="raytrace").validate()
    LabelsConfig(occlusion="voxel").validate()
    with pytest.raises(ConfigError, match="labels.ray_voxel"):
        LabelsConfig(occlusion="voxel", ray_voxel=0.0).validate()


# --- the LiDARs' own range images (labels.occlusion: lidar_range, combined) -------------------

LATER = LIDAR + [5.0, 0.0, 0.0]  # where the vehicle's LiDAR is a scan ~0.6 s later
AZ_STEP_DEG = 0.8


def lidar_scan(origin: np.ndarray) -> np.ndarray:
    """A VLP-32C-like scan from ``origin`` (the sensor's axes are the scene's) of the forward
    120 deg, its beams below the horizon (nothing in the scene stands above the sensor): the
    first hit of each ray, by 4 cm steps to 60 m, in the sensor frame (no hit: no return)."""
    el = np.radians(VLP32C_ELEVATIONS_DEG[VLP32C_ELEVATIONS_DEG < 0])
    az = np.radians(np.arange(-60.0, 60.0 + 1e-9, AZ_STEP_DEG))
    A, E = np.meshgrid(az, el, indexing="ij")
    dirs = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], -1).reshape(-1, 3)
    t = np.arange(0.04, 60.0, 0.04)
    first = np.full(len(dirs), np.nan)
    for i in range(0, len(dirs), 64):  # chunks of rays, every sample at once within a chunk
        s = origin + dirs[i : i + 64, None, :] * t[None, :, None]
        inside = np.logical_or(*solid(s.reshape(-1, 3))).reshape(s.shape[:2])
        hit = inside.any(1)
        first[i : i + 64][hit] = t[inside.argmax(1)[hit]]
    ok = np.isfinite(first)
    return dirs[ok] * first[ok, None]


def image_at(origin: np.ndarray, layout=None, xyz=None) -> RangeImage:
    xyz = lidar_scan(origin) if xyz is None else xyz
    T = np.eye(4)
    T[:3, 3] = origin
    layout = layout or beam_layout(xyz, "test")
    img = range_image(xyz, None, 0, lambda t: (np.broadcast_to(T, (len(t), 4, 4)), np.ones(len(t), bool)), layout)  # fmt: skip
    assert img is not None
    return img


@pytest.fixture(scope="module")
def scan_points():
    return [lidar_scan(LIDAR), lidar_scan(LATER)]


@pytest.fixture(scope="module")
def images(scan_points):
    first = image_at(LIDAR, xyz=scan_points[0])
    return [first, image_at(LATER, first.layout, scan_points[1])]


def precision_recall(occ: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    tp = (occ & truth).sum()
    return tp / max(occ.sum(), 1), tp / truth.sum()


def test_beam_layout_is_the_scans(images):
    lay = images[0].layout
    below = np.sort(VLP32C_ELEVATIONS_DEG[VLP32C_ELEVATIONS_DEG < 0])
    # every beam that met the scene within 60 m (-1.667 deg and lower), at its elevation, once;
    # the columns 0.8 deg apart
    assert np.allclose(np.degrees(lay.elevations), below[: len(lay.elevations)], atol=1e-4)
    assert len(lay.elevations) == 15
    assert lay.az_step == pytest.approx(np.radians(AZ_STEP_DEG), rel=1e-4)
    assert lay.columns == 450


def test_lidar_range_against_the_lidars_own_truth_and_the_cameras(scene, images):
    _, _, query, truth_camera = scene
    hidden, clear = lidar_verdicts(images[:1], query, 0.15)
    occ = hidden > clear
    # from the LiDAR's own viewpoint what it flags is hidden; it misses the points whose ray runs
    # between a beam that met the occluder and one that passed over it (the crest's top, the
    # bush's rim, between beams 0.33-0.67 deg apart: 10-30 cm at 25 m)
    p, r = precision_recall(occ, blocked_exact(LIDAR, query))
    assert p >= 0.98 and r >= 0.75, (p, r)
    # from the camera's, 0.2 m lower and 0.3 m behind: the LiDAR sees over what hides the
    # ground from the camera (the parallax), so it misses some, but what it flags is hidden
    p, r = precision_recall(occ, truth_camera)
    assert p >= 0.95 and r >= 0.7, (p, r)
    assert ((hidden + clear) > 0).mean() > 0.85  # most points have evidence


@pytest.mark.parametrize("rule", ["vote", "all_rays"])
def test_combined_precision_recall(scene, images, rule):
    xyz, cls, query, truth = scene
    whole = raycast_occluded(CAMERA, query, xyz, cls == 1, 0.15, 0.25, 0.15, None)[0]
    occ, ev = raycast_occluded(CAMERA, query, xyz, cls == 1, 0.15, 0.25, 0.15, None,
                               seen_through=lambda s: free_space(images, s, 0.15, rule=rule))  # fmt: skip
    p, r = precision_recall(occ, truth)
    p_whole, _ = precision_recall(whole, truth)
    # (measured: vote 0.988 / 0.971, all_rays 0.975 / 1.000 with these two scans)
    assert p >= 0.95 and r >= 0.95, (p, r)
    assert p > p_whole  # the LiDARs' free space clears false blocks of the whole voxels
    assert not (occ & ~whole).any()  # and never blocks what the voxels did not
    assert ev[occ].all()


def test_free_space_is_where_the_lidar_saw_through(images):
    pts = np.array([
        [6.0, -2.0, 1.0],  # open air, before the wall
        [10.15, -2.0, 0.7],  # inside the wall
        [12.0, -2.0, 0.3],  # behind the wall: the LiDAR never saw it
        [14.0, 1.5, 0.6],  # inside the bush
        [8.0, 0.0, -0.5],  # under the ground
    ])  # fmt: skip
    assert list(free_space(images[:1], pts, 0.15)) == [True, False, False, False, False]
    # the margin: a point just in front of the wall is free only without one
    near_wall = np.array([[9.95, -2.0, 1.0]])
    assert free_space(images[:1], near_wall, 0.0)[0]
    assert not free_space(images[:1], near_wall, 0.15)[0]


def test_free_space_by_vote_is_where_the_lidar_saw_through(images):
    pts = np.array([
        [6.0, -2.0, 1.0],  # open air, before the wall
        [10.15, -2.0, 0.7],  # inside the wall: its nearest ray returns at its range
        [12.0, -2.0, 0.3],  # behind the wall: the nearest ray ended before it, no vote
        [14.0, 1.5, 0.6],  # inside the bush
        [8.0, 0.0, -0.5],  # under the ground: no vote
    ])  # fmt: skip
    vote = {"rule": "vote", "max_offset": 0.15}  # the labels stage's: ray_voxel
    expected = [True, False, False, False, False]
    assert list(free_space(images[:1], pts, 0.15, **vote)) == expected
    near_wall = np.array([[9.95, -2.0, 1.0]])
    assert free_space(images[:1], near_wall, 0.0, **vote)[0]
    assert not free_space(images[:1], near_wall, 0.15, **vote)[0]
    # only rays passing within max_offset of a point vote: none within 0 m, nothing is free
    assert not free_space(images, pts, 0.15, rule="vote", max_offset=0.0).any()
    # the votes of all scans are counted: the same scan three times says what it says once
    # (all_rays asks for one scan, vote for a majority)
    three = free_space(images[:1] * 3, pts, 0.15, **vote)
    assert (three == free_space(images[:1], pts, 0.15, **vote)).all()
    assert not free_space([], pts, 0.15, **vote).any()
    assert free_space(images, np.zeros((0, 3)), 0.15, **vote).shape == (0,)
    with pytest.raises(ValueError, match="free-space rule 'any'"):
        free_space(images, pts, 0.15, rule="any")


def test_vote_clears_the_air_just_above_grass_tops(images):
    """The camera's rays to the far track graze the tops of grass tufts and bush rims; the whole
    voxels there block them, and all four rays around such a sample seldom all pass over the
    tuft (the lower ones meet it). The nearest ray does pass over it: the vote clears them."""
    rng = np.random.default_rng(5)
    tops = np.array([(gx, gy, h) for gx, gy, _, h in GRASS])
    above = np.repeat(tops, 40, 0) + np.c_[rng.uniform(-0.05, 0.05, (200, 2)), np.full(200, 0.1)]
    assert not np.logical_or(*solid(above)).any()
    vote = free_space(images, above, 0.15, rule="vote", max_offset=0.15)
    all_rays = free_space(images, above, 0.15, rule="all_rays")
    assert vote.mean() >= 0.95, vote.mean()
    assert vote.mean() > all_rays.mean() + 0.2, (vote.mean(), all_rays.mean())


def test_lidar_views_handle_empty_and_nan_input(images):
    none = np.zeros((0, 3))
    assert free_space(images, none, 0.15).shape == (0,)
    assert not free_space([], np.array([[6.0, -2.0, 1.0]]), 0.15).any()
    hidden, clear = lidar_verdicts([], np.array([[6.0, -2.0, 0.1]]), 0.15)
    assert hidden[0] == 0 and clear[0] == 0
    hidden, clear = lidar_verdicts(images, none, 0.15)
    assert hidden.shape == clear.shape == (0,)
    # NaN points (no return written as NaN) and points at the origin are not returns
    xyz = lidar_scan(LIDAR)
    bad = np.concatenate([xyz, np.full((50, 3), np.nan), np.zeros((5, 3))])
    lay = beam_layout(bad, "test")
    assert len(lay.elevations) == len(images[0].layout.elevations)
    T = np.eye(4)
    img = range_image(bad, None, 0, lambda t: (np.broadcast_to(T, (len(t), 4, 4)), np.ones(len(t), bool)), lay)  # fmt: skip
    assert np.isfinite(img.ranges).sum() == len(xyz)
    # a query point that is NaN gets no verdict and is not free (and no cast of NaN to int)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        hidden, clear = lidar_verdicts(images, np.array([[np.nan, 0.0, 0.0]]), 0.15)
        assert hidden[0] == 0 and clear[0] == 0
        assert not free_space(images, np.array([[np.nan, 0.0, 0.0]]), 0.15)[0]
    # the odometry not covering the scan: no image
    assert range_image(xyz, None, 0, lambda t: (np.full((len(t), 4, 4), np.nan), np.zeros(len(t), bool)), lay) is None  # fmt: skip
    with pytest.raises(InputError, match="too few to find the beams"):
        beam_layout(xyz[:10], "LiDAR 'front'")
    rng = np.random.default_rng(0)
    cloud = rng.normal(size=(5000, 3))  # a point cloud, not a spinning LiDAR's scan
    with pytest.raises(InputError, match="LiDAR 'x'.*spinning multi-beam"):
        beam_layout(cloud, "LiDAR 'x'")
    # beams whose elevations smear (each laser 5 cm above the sensor's origin, returns at 2-40 m):
    # bands, not beams
    el = np.radians(np.repeat(np.linspace(-15.0, 15.0, 16), 400))
    az = np.tile(np.linspace(-np.pi, np.pi, 400, endpoint=False), 16)
    r = np.tile(np.geomspace(2.0, 40.0, 400), 16)
    smeared = np.stack([r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az),
                        r * np.sin(el) + 0.05], 1)  # fmt: skip
    with pytest.raises(InputError, match="LiDAR 's'.*spread over .* deg of elevation"):
        beam_layout(smeared, "LiDAR 's'")
    smeared[:, 2] -= 0.05  # the same beams from the origin: 16 of them
    assert len(beam_layout(smeared, "LiDAR 's'").elevations) == 16


def test_lidar_keys_are_validated():
    for test in ("lidar_range", "combined"):
        LabelsConfig(occlusion=test).validate()
    with pytest.raises(ConfigError, match=r"labels\.lidar_margin"):
        LabelsConfig(occlusion="combined", lidar_margin=-0.1).validate()
    with pytest.raises(ConfigError, match=r"labels\.lidar_after_s"):
        LabelsConfig(occlusion="combined", lidar_after_s=20.0).validate()
    with pytest.raises(ConfigError, match=r"labels\.lidar_free.*'any'.*vote, all_rays"):
        LabelsConfig(occlusion="combined", lidar_free="any").validate()
    with pytest.raises(ConfigError, match=r"labels\.lidar_before_s"):
        LabelsConfig(lidar_before_s=-1.0).validate()


def test_scans_of_no_spinning_lidar_give_no_evidence_and_a_warning(images, caplog):
    """A LiDAR whose scans have no beams (here random points) gives no range image: the combined
    test is then the voxel test with whole voxels, and the log says why."""
    from terrainrisk.io.poses import PoseInterpolator
    from terrainrisk.terrain.clouds import LidarScans
    from terrainrisk.terrain.lidar_view import LidarImages

    rng = np.random.default_rng(1)
    spin = lidar_scan(LIDAR)
    noise = rng.normal(size=(3000, 3)) * 10
    stores = {
        "spin": LidarScans.from_arrays("spin", [0], [0, len(spin)], dict(zip("xyz", spin.T, strict=True))),
        "odd": LidarScans.from_arrays("odd", [0], [0, len(noise)], dict(zip("xyz", noise.T, strict=True))),
    }  # fmt: skip
    lidar_images = LidarImages(Path("unused"), {"spin": np.eye(4), "odd": np.eye(4)}, {})
    lidar_images._scans = stores
    poses = PoseInterpolator([-(10**9), 10**9], [[0, 0, 0], [0, 0, 0]], [[0, 0, 0, 1]] * 2)
    with caplog.at_level("WARNING"):
        found = lidar_images.window(0, 0.5, 2.0, poses)
    assert len(found) == 1 and found[0].layout.columns == 450
    assert "LiDAR 'odd'" in caplog.text and "no evidence" in caplog.text


def test_lidar_views_of_a_window_are_those_of_each_scan(scene, images, monkeypatch):
    # the look-ups run over all scans of a layout at once (and in chunks of pairs): each point's
    # answer is still the one the scans give one by one
    _, _, query, _ = scene
    pts = np.concatenate([query, query + [0.0, 0.0, 0.5], query[:50] * 0.5])
    window = [images[0], images[1], images[0]]
    one_by_one = [free_space([img], pts, 0.15) for img in window]
    assert (free_space(window, pts, 0.15) == np.any(one_by_one, 0)).all()
    vote = {"rule": "vote", "max_offset": 0.15}
    voted = free_space(window, pts, 0.15, **vote)
    verdicts = [lidar_verdicts([img], pts, 0.15) for img in window]
    hidden, clear = lidar_verdicts(window, pts, 0.15)
    assert (hidden == sum(v[0] for v in verdicts)).all()
    assert (clear == sum(v[1] for v in verdicts)).all()
    monkeypatch.setattr(lidar_view, "PAIRS_PER_CALL", 7)  # chunks of 2 points (3 scans)
    assert (free_space(window, pts, 0.15) == np.any(one_by_one, 0)).all()
    assert (lidar_verdicts(window, pts, 0.15)[0] == hidden).all()
    # the votes are counted over every chunk and scan of the window: the same verdicts
    assert (free_space(window, pts, 0.15, **vote) == voted).all()
    assert 0.05 < voted.mean() < 0.95


class _Drive:
    """Poses along x at 5 m/s from t = 0, known until ``until_ns``."""

    def __init__(self, until_ns: int) -> None:
        self.until_ns = until_ns

    def interpolate(self, t, return_valid=False):
        t = np.asarray(t, np.int64)
        T = np.tile(np.eye(4), (len(t), 1, 1))
        T[:, 0, 3] = t * 5e-9
        return T, t <= self.until_ns


def test_lidar_images_window_is_its_scans_built_one_by_one(scan_points):
    # a window's images are built together (one pose interpolation for all LiDARs) and cached:
    # each is the image range_image makes of its scan alone; one the poses miss is left out
    xyz = [scan_points[0], scan_points[1], scan_points[0]]
    stamps = np.array([0, 100_000_000, 200_000_000])
    offsets = np.concatenate([[0], np.cumsum([len(x) for x in xyz])])
    fields = dict(zip("xyz", np.concatenate(xyz).astype(np.float32).T, strict=True))
    T_side = np.eye(4)
    T_side[:3, 3] = [0.1, 0.5, -0.2]
    mounts = {"front": np.eye(4), "side": T_side}
    lidars = lidar_view.LidarImages(Path("unused"), mounts, {})
    lidars._scans = {lid: LidarScans.from_arrays(lid, stamps, offsets, fields) for lid in mounts}
    poses = _Drive(until_ns=150_000_000)
    window = lidars.window(100_000_000, 0.1, 0.1, poses)
    assert len(window) == 4  # scans 0 and 1 of each LiDAR; scan 2 is past the poses
    expected = {}
    for lid, T_bl in mounts.items():
        layout = lidars._layout(lid)
        for i in range(3):
            expected[(lid, i)] = range_image(xyz[i].astype(np.float32), None, int(stamps[i]),
                                             lambda t, T_bl=T_bl: (poses.interpolate(t)[0] @ T_bl, poses.interpolate(t)[1]),
                                             layout)  # fmt: skip
    assert expected[("front", 2)] is None and lidars.image("side", 2, poses) is None
    # nearest in time first: scan 1 of front, of side, then scan 0 of each
    for img, key in zip(
        window, [("front", 1), ("side", 1), ("front", 0), ("side", 0)], strict=True
    ):
        want = expected[key]
        assert img.ref == want.ref and img.layout is want.layout
        for name in ("ranges", "origin", "rot"):
            assert np.array_equal(getattr(img, name), getattr(want, name), equal_nan=True)
    assert lidars.image("front", 1, poses) is window[0]  # from the cache
