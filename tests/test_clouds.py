"""The clouds library: transforms into odom, dust removal, ground/obstacle split, scan caching."""

from __future__ import annotations

import numpy as np
import pytest

from terrainrisk.core.geometry import from_xyz_rpy, invert, row_norms, to_pos_quat
from terrainrisk.io.poses import PoseInterpolator
from terrainrisk.terrain.clouds import (
    OBSTACLE,
    REFERENCE_MARGIN_M,
    CloudParams,
    DustFilter,
    LidarScans,
    ScanCache,
    build_frame_cloud,
    camera_view_crop,
    cell_keys,
    dust_cell,
    dust_filter,
    in_sorted,
    outlier_mask,
    reference_tree,
    segment_ground,
    voxel_keep_first,
)

S = 1_000_000_000


def _poses(t_end_s=3.0, speed=5.0, yaw_rate=0.1):
    """A vehicle driving an arc: base_link poses at 100 Hz."""
    t = np.arange(0, t_end_s + 1e-9, 0.01)
    yaw = yaw_rate * t
    T = np.stack(
        [
            from_xyz_rpy([speed * ti, 0.3 * ti, 0.05 * ti], [0, 0.02, y])
            for ti, y in zip(t, yaw, strict=True)
        ]
    )
    pos, quat = to_pos_quat(T)
    return (t * S).astype(np.int64), pos, quat, T


def _scans_of_point(p_odom, T_base_lidar, stamps_ns, interp, lidar_id):
    """Scans each holding one known world point (+ filler) as seen from the LiDAR at its stamp."""
    xs, ys, zs, offs = [], [], [], [0]
    rng = np.random.default_rng(0)
    for st in stamps_ns:
        T_odom_base = interp.interpolate(np.array([st]))[0]
        T_lidar_odom = invert(T_odom_base @ T_base_lidar)
        pts = np.vstack([p_odom, rng.uniform(-20, 20, (50, 3))])
        local = pts @ T_lidar_odom[:3, :3].T + T_lidar_odom[:3, 3]
        xs.append(local[:, 0]), ys.append(local[:, 1]), zs.append(local[:, 2])
        offs.append(offs[-1] + len(local))
    cat = lambda a: np.concatenate(a).astype(np.float32)  # noqa: E731
    return LidarScans.from_arrays(
        lidar_id,
        np.asarray(stamps_ns, np.int64),
        np.asarray(offs, np.int64),
        {"x": cat(xs), "y": cat(ys), "z": cat(zs)},
    )


def test_known_point_seen_by_two_lidars_lands_at_one_place():
    t, pos, quat, _ = _poses()
    interp = PoseInterpolator(t, pos, quat, max_gap_ns=S // 2)
    T_a = from_xyz_rpy([1.0, 0.0, 2.0], [0, 0, 0])
    T_b = from_xyz_rpy([1.6, -0.55, 1.6], [0.0, 0.12, -0.6])
    p = np.array([[12.0, 3.0, 0.5]])
    scans = {
        "a": _scans_of_point(p, T_a, np.arange(1, 20) * S // 10, interp, "a"),
        "b": _scans_of_point(p, T_b, np.arange(1, 20) * S // 10 + S // 20, interp, "b"),
    }
    params = CloudParams(
        deskew=False,
        remove_body=False,
        dust=DustFilter(enabled=False),
        min_range=0.0,
        max_range=1e3,
    )
    cache = ScanCache(scans, {"a": T_a, "b": T_b}, interp, params)
    for lid in ("a", "b"):
        for i in range(len(scans[lid])):
            ps = cache.get(lid, i)
            np.testing.assert_allclose(ps.xyz[0], p[0], atol=1e-4)


def test_dust_filter_removes_planted_outliers_and_keeps_surface():
    rng = np.random.default_rng(3)
    # a dense ground patch (like a LiDAR's near rings) and isolated dust specks in the air
    g = np.stack(
        [rng.uniform(-10, 10, 20000), rng.uniform(-10, 10, 20000), rng.normal(0, 0.02, 20000)], 1
    )
    dust = np.stack([rng.uniform(-6, 6, 40), rng.uniform(-6, 6, 40), rng.uniform(0.5, 2.5, 40)], 1)
    keep = outlier_mask(np.vstack([g, dust]), DustFilter(radius=0.5, radius_nb_points=4))
    assert keep[len(g) :].mean() < 0.05  # >= 95 % of the dust removed
    assert keep[: len(g)].mean() > 0.98  # <= 2 % of the surface lost


def test_temporal_dust_filter_on_planted_dust():
    """Two consecutive scans of the same ground; dust clumps float in one of them only."""
    t, pos, quat, _ = _poses(t_end_s=1.0, speed=0.0, yaw_rate=0.0)
    interp = PoseInterpolator(t, pos, quat, max_gap_ns=S // 2)
    rng = np.random.default_rng(7)

    def ground(n):  # ground 2 m below the sensor, within 8 m
        r, a = np.sqrt(rng.uniform(1.5**2, 8**2, n)), rng.uniform(-np.pi, np.pi, n)
        return np.stack(
            [r * np.cos(a), r * np.sin(a), np.full(n, -2.0) + rng.normal(0, 0.02, n)], 1
        )

    clumps = [
        c + rng.normal(0, 0.15, (12, 3)) for c in rng.uniform([-5, -5, -1.5], [5, 5, 0.5], (6, 3))
    ]
    dust = np.vstack(clumps)
    scan0 = np.vstack([ground(15000), dust])
    scan1 = ground(15000)
    pts = np.vstack([scan0, scan1]).astype(np.float32)
    sc = LidarScans.from_arrays(
        "a",
        np.array([S // 10, 2 * S // 10]),
        np.array([0, len(scan0), len(pts)]),
        {"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2]},
    )
    params = CloudParams(
        deskew=False, remove_body=False, min_range=0.5, dust=DustFilter(temporal_radius=0.3)
    )
    cache = ScanCache({"a": sc}, {"a": np.eye(4)}, interp, params)
    keep = cache.get("a", 0).keep
    is_dust = np.r_[np.zeros(len(scan0) - len(dust), bool), np.ones(len(dust), bool)]
    assert (~keep[is_dust]).mean() >= 0.95  # dust removed
    assert (~keep[~is_dust]).mean() <= 0.02  # true points lost


def test_ground_obstacle_split_on_slope_with_boxes():
    rng = np.random.default_rng(5)
    x, y = rng.uniform(0, 40, 40000), rng.uniform(-10, 10, 40000)
    ground = np.stack([x, y, 0.15 * x + 0.5 * np.sin(x / 6)], 1)  # rolling slope, 15 % grade
    boxes = []
    for cx, cy, h in ((10, 2, 1.0), (25, -4, 0.6), (33, 5, 2.0)):
        bx, by = rng.uniform(cx - 1, cx + 1, 1500), rng.uniform(cy - 1, cy + 1, 1500)
        base = 0.15 * bx + 0.5 * np.sin(bx / 6)
        boxes.append(np.stack([bx, by, base + rng.uniform(0.3, h, 1500)], 1))
    boxes = np.vstack(boxes)
    cls = segment_ground(np.vstack([ground, boxes]), cell=0.5, window=4.0, height_threshold=0.25)
    truth = np.r_[np.zeros(len(ground)), np.ones(len(boxes))]
    pred = cls == OBSTACLE
    precision = (pred & (truth == 1)).sum() / pred.sum()
    recall = (pred & (truth == 1)).sum() / (truth == 1).sum()
    assert precision > 0.95 and recall > 0.95


def test_hysteresis_takes_the_low_flanks_of_a_bush_and_spares_bare_bumps():
    rng = np.random.default_rng(6)
    x, y = rng.uniform(0, 20, 20000), rng.uniform(-5, 5, 20000)
    ground = np.stack([x, y, 0.1 * x], 1)
    # a dome-shaped bush of radius 1 m and height 0.8 m at (10, 0): half its surface is low
    a, r = rng.uniform(0, 2 * np.pi, 3000), np.sqrt(rng.uniform(0, 1, 3000))
    bx, by = 10 + r * np.cos(a), r * np.sin(a)
    bush = np.stack([bx, by, 0.1 * bx + 0.8 * np.sqrt(1 - r**2)], 1)
    # a bare bump 0.15 m high far from any obstacle stays ground
    bump = np.stack([np.full(50, 4.0), np.linspace(-0.2, 0.2, 50), np.full(50, 0.4 + 0.15)], 1)
    xyz = np.vstack([ground, bush, bump])
    single = segment_ground(xyz, 0.25, 4.0, 0.25)
    hyst = segment_ground(xyz, 0.25, 4.0, 0.25, low_height=0.08, grow=0.5)
    low = slice(len(ground), len(ground) + len(bush))
    flank = (bush[:, 2] - 0.1 * bush[:, 0]) < 0.25
    assert flank.mean() > 0.08  # the outer rim of the dome
    assert (single[low][flank] == OBSTACLE).mean() < 0.3
    assert (hyst[low][flank & ((bush[:, 2] - 0.1 * bush[:, 0]) > 0.1)] == OBSTACLE).mean() > 0.95
    assert (hyst[-len(bump) :] == 0).all() and (hyst[: len(ground)] == OBSTACLE).mean() < 0.01


def test_each_scan_processed_once_across_overlapping_windows():
    t, pos, quat, _ = _poses()
    interp = PoseInterpolator(t, pos, quat, max_gap_ns=S // 2)
    T_a = from_xyz_rpy([1.0, 0.0, 2.0], [0, 0, 0])
    scans = {
        "a": _scans_of_point(np.array([[5.0, 0, 0]]), T_a, np.arange(1, 25) * S // 10, interp, "a")
    }
    params = CloudParams(
        window_before_s=0.3, window_after_s=1.0, dust=DustFilter(enabled=False), voxel=0.0
    )
    cache = ScanCache(scans, {"a": T_a}, interp, params)
    stamps = scans["a"].stamp_ns
    touched = set()
    for st in np.arange(3, 20) * S // 10:
        cache.evict_before(int(st) - int(0.3 * S))
        fc = build_frame_cloud(cache, int(st), ["a"])
        in_window = np.flatnonzero((stamps >= st - 0.3 * S) & (stamps <= st + 1.0 * S))
        assert fc.summary["scans"] == len(in_window) >= 9
        touched.update(in_window.tolist())
    # 17 frames x ~13 scans each, yet every scan was processed exactly once
    assert cache.processed == len(touched) == len(cache.keep_flags)
    assert cache.transformed <= len(stamps)  # the dust filter's neighbours are transformed once too


def test_scan_without_pose_is_skipped_and_counted():
    t, pos, quat, _ = _poses(t_end_s=1.0)
    interp = PoseInterpolator(t, pos, quat, max_gap_ns=S // 2)
    T_a = np.eye(4)
    sc = _scans_of_point(np.array([[5.0, 0, 0]]), T_a, [S // 2], interp, "a")
    sc.store.stamp_ns = np.array([5 * S])  # the scan claims a time the poses do not cover
    cache = ScanCache({"a": sc}, {"a": T_a}, interp, CloudParams(dust=DustFilter(enabled=False)))
    fc = build_frame_cloud(cache, 5 * S, ["a"])
    assert fc.summary["scans_without_pose"] == 1 and fc.summary["flags"] == "empty"
    assert cache.skipped_no_pose == [("a", 0)]


def test_voxel_keeps_first_point_per_voxel():
    xyz = np.array([[0.01, 0.01, 0.01], [0.02, 0.02, 0.02], [0.5, 0.0, 0.0]])
    assert list(voxel_keep_first(xyz, 0.1)) == [0, 2]
    assert list(voxel_keep_first(xyz, 0.0)) == [0, 1, 2]


def test_nan_points_dropped_and_counted():
    t, pos, quat, _ = _poses(t_end_s=1.0)
    interp = PoseInterpolator(t, pos, quat, max_gap_ns=S // 2)
    sc = LidarScans.from_arrays(
        "a",
        np.array([S // 2]),
        np.array([0, 3]),
        {
            "x": np.array([5, np.nan, 6], np.float32),
            "y": np.zeros(3, np.float32),
            "z": np.array([0, 0, np.inf], np.float32),
        },
    )
    cache = ScanCache(
        {"a": sc},
        {"a": np.eye(4)},
        interp,
        CloudParams(dust=DustFilter(enabled=False), remove_body=False),
    )
    ps = cache.get("a", 0)
    assert ps.counts["raw"] == 3 and ps.counts["finite"] == 1 and len(ps.xyz) == 1


@pytest.mark.parametrize("missing", ["stamp_ns", "x"])
def test_scan_file_errors(tmp_path, missing):
    from terrainrisk.core.errors import InputError

    folder = tmp_path / "a"
    folder.mkdir()
    arrays = {
        "stamp_ns": np.zeros(1, np.int64),
        "offsets": np.array([0, 0]),
        "dropped": np.zeros(1, np.int64),
        "x": np.zeros(0),
        "y": np.zeros(0),
        "z": np.zeros(0),
    }
    del arrays[missing]
    for k, v in arrays.items():
        np.save(folder / f"{k}.npy", v)
    with pytest.raises(InputError, match=missing):
        LidarScans.load(folder, "a")
    with pytest.raises(InputError, match="LiDAR 'b' is configured"):
        LidarScans.load(tmp_path / "b", "b")


@pytest.mark.parametrize("radius", [0.2, 0.9, 1.5])
def test_dust_test_with_shared_trees_equals_a_tree_per_test(radius):
    """The cached per-scan trees give the masks the per-test tree over the refs' near points
    gives: dust clumps removed, ground seen by the neighbours kept; refs with no point in reach
    (no evidence) and beyond-1-m radii (the per-test path) included. Each shared tree holds only
    its scan's points near its own sensor: refs whose sensor was up to REFERENCE_MARGIN_M away
    (their trees leave out points the test reads unless the margin holds) and one further away
    (the per-test path) give the same masks."""
    rng = np.random.default_rng(3)
    origin = np.array([0.0, 0.0, 1.5])

    def ground(n, shift, half=14.0):
        xy = rng.uniform(-half, half, (n, 2)) + shift
        return np.column_stack([xy, 0.02 * rng.standard_normal(n)])

    scan = np.vstack([ground(6000, 0), rng.normal([4, 1, 2.5], 0.3, (80, 3))])  # ground + a clump
    refs = [(ground(6000, 0.1), rng.random(6000) < 0.9) for _ in range(3)]
    origins = [origin, origin + [REFERENCE_MARGIN_M * 0.99, 0, 0], origin - [0, 3.0, 0]]
    refs.append((ground(500, 40.0), np.ones(500, bool)))  # nothing within reach of the origin
    origins.append(origin + [40.0, 0, 0])
    keep = rng.random(len(scan)) < 0.95
    d = DustFilter(temporal_radius=radius)
    want, c1 = dust_filter(scan, keep, {"raw": len(scan)}, origin, refs, d)
    trees = [reference_tree(*r, o, d) for r, o in zip(refs, origins, strict=True)]
    got, c2 = dust_filter(scan, keep, {"raw": len(scan)}, origin, refs, d, trees[:3])
    ref3, _ = dust_filter(scan, keep, {"raw": len(scan)}, origin, refs[:3], d)
    np.testing.assert_array_equal(got, ref3)
    got, c2 = dust_filter(scan, keep, {"raw": len(scan)}, origin, refs, d, trees)
    np.testing.assert_array_equal(got, want)  # the far ref's tree: the per-test path
    assert c1 == c2
    if radius < 1:  # the clump is removed, the ground that neighbours saw is not
        assert got[6000:].mean() < 0.05 and got[:6000].sum() > 0.9 * keep[:6000].sum()
    # the trees really leave out what no test within the margin reads
    assert trees[0].tree.n < refs[0][1].sum()
    # only a far ref: no evidence, nothing removed by the temporal test
    alone, _ = dust_filter(
        scan, keep, {}, origin, refs[3:], d, [reference_tree(*refs[3], origin, d)]
    )
    ref_alone, _ = dust_filter(scan, keep, {}, origin, refs[3:], d)
    np.testing.assert_array_equal(alone, ref_alone)
    assert alone.sum() == keep.sum()


def test_dust_cells_are_a_shortcut_that_changes_no_mask():
    """Two points in one dust cell are nearer than the temporal radius, so a query whose cell
    holds a ref point is seen without the tree: the masks with the cells equal those without,
    and coordinates beyond the keys' range (or NaN) turn the shortcut off instead of aliasing."""
    rng = np.random.default_rng(8)
    d = DustFilter(temporal_radius=0.2)
    cell = dust_cell(d)
    pts = rng.uniform(-3, 3, (200_000, 3))
    keys = cell_keys(pts, cell)
    order = np.argsort(keys, kind="stable")
    k, p = keys[order], pts[order]
    same = np.flatnonzero(k[1:] == k[:-1])
    assert len(same) > 1000
    assert np.linalg.norm(p[same + 1] - p[same], axis=1).max() < d.temporal_radius
    np.testing.assert_array_equal(
        in_sorted(np.unique(keys[:1000]), keys[:2000]), np.isin(keys[:2000], keys[:1000])
    )
    assert not in_sorted(np.zeros(0, np.int64), keys[:5]).any()
    assert cell_keys(np.array([[0.0, 0.0, 2.0**20 * cell]]), cell) is None
    assert cell_keys(np.array([[0.0, np.nan, 0.0]]), cell) is None

    origin = np.array([0.0, 0.0, 1.5])
    ground = np.column_stack([rng.uniform(-12, 12, (8000, 2)), 0.02 * rng.standard_normal(8000)])
    scan = np.vstack([ground, rng.normal([4, 1, 2.5], 0.3, (80, 3))])
    keep = np.ones(len(scan), bool)
    refs = [
        (ground + rng.normal(0, 0.05, ground.shape), np.ones(len(ground), bool)) for _ in range(2)
    ]
    trees = [reference_tree(*r, origin, d) for r in refs]
    assert all(t.cells is not None for t in trees)
    with_cells, _ = dust_filter(scan, keep, {}, origin, refs, d, trees)
    for t in trees:
        t.cells = None
    without, _ = dust_filter(scan, keep, {}, origin, refs, d, trees)
    np.testing.assert_array_equal(with_cells, without)
    assert with_cells[:8000].mean() > 0.9 and with_cells[8000:].mean() < 0.1


def test_reference_tree_keeps_only_points_near_its_sensor():
    """A 40 m wide ref: its tree holds the points within max_range + 1 + the margin of its
    sensor, so a test whose sensor is within the margin reads everything it could reach."""
    rng = np.random.default_rng(5)
    xyz = np.column_stack([rng.uniform(-40, 40, (20000, 2)), np.zeros(20000)])
    origin = np.array([1.0, 2.0, 1.5])
    d = DustFilter()
    t = reference_tree(xyz, np.ones(len(xyz), bool), origin, d)
    radius = d.max_range + 1.0 + REFERENCE_MARGIN_M
    assert t.tree.n == int((np.linalg.norm(xyz - origin, axis=1) < radius).sum()) < len(xyz)
    assert t.covers(origin + [REFERENCE_MARGIN_M, 0, 0], d.max_range)
    assert not t.covers(origin + [REFERENCE_MARGIN_M + 0.01, 0, 0], d.max_range)


class _Camera:
    def __init__(self, half_h_deg: float, half_v_deg: float) -> None:
        self.half = (np.radians(half_h_deg), np.radians(half_v_deg))

    def half_fov(self):
        return self.half


@pytest.mark.parametrize("half_h,margin", [(40.0, 30.0), (40.0, 5.0), (95.0, 5.0)])
def test_camera_crop_keeps_the_points_inside_the_widened_view(half_h, margin):
    """The crop (tangents, no arctan per point) keeps exactly the points that the angles of the
    transformed window keep: in front of the camera, inside its field of view widened by the
    margin (no horizontal limit from 90 deg on) and within range; NaN points are dropped."""
    rng = np.random.default_rng(5)
    T_odom_cam = from_xyz_rpy([312.4, -87.1, 2.1], [-1.6, 0.05, 0.7])  # a camera far from odom's 0
    xyz = (rng.uniform(-90, 90, (200_000, 3)) * [1, 1, 0.2] + [312.4, -87.1, 0.0]).astype(
        np.float32
    )
    xyz[:50] = np.nan
    cam = _Camera(half_h, 27.4)
    got = camera_view_crop(T_odom_cam, cam, 80.0, margin)(xyz)
    pc = xyz.astype(np.float64) @ invert(T_odom_cam)[:3, :3].T + invert(T_odom_cam)[:3, 3]
    h, v = (np.radians(a + margin) for a in (half_h, 27.4))
    want = (
        (pc[:, 2] > 0.05)
        & ((np.abs(np.arctan2(pc[:, 0], pc[:, 2])) < h) | (h >= np.pi / 2))
        & (np.abs(np.arctan2(pc[:, 1], pc[:, 2])) < v)
        & (np.linalg.norm(pc, axis=1) < 80.0)
    )
    assert 0.05 < want.mean() < 0.6
    np.testing.assert_array_equal(got, want)
    empty = np.zeros((0, 3), np.float32)
    assert camera_view_crop(T_odom_cam, cam, 80.0, margin)(empty).shape == (0,)


def test_voxel_keeps_the_first_point_of_each_voxel():
    rng = np.random.default_rng(3)
    xyz = (rng.normal(size=(20_000, 3)) * [5, 5, 0.5]).astype(np.float32)
    xyz = np.concatenate([xyz, xyz[::3] + 0.01])
    keys = np.floor(xyz / 0.15).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    np.testing.assert_array_equal(voxel_keep_first(xyz, 0.15), np.sort(first))
    assert voxel_keep_first(xyz[:0], 0.15).shape == (0,)
    np.testing.assert_array_equal(voxel_keep_first(xyz, 0.0), np.arange(len(xyz)))


def test_row_norms_are_the_values_of_numpy_norm():
    """The clouds stage's range, dust and camera tests compare row_norms with thresholds: it must
    give np.linalg.norm's values bit for bit, so that its outputs did not change with it."""
    rng = np.random.default_rng(11)
    for scale in (1e-3, 1.0, 80.0, 1e6):
        v = rng.standard_normal((50_000, 3)) * scale
        np.testing.assert_array_equal(row_norms(v), np.linalg.norm(v, axis=1))
    v32 = rng.standard_normal((50_000, 3)).astype(np.float32) * 30
    np.testing.assert_array_equal(row_norms(v32), np.linalg.norm(v32, axis=1))
