"""``labels.refine_poses`` icp and chain (terrainrisk.terrain.pose_refine): ICP recovers a known
error of a relative pose on a hand-built scene (ground, a crest, a wall) and falls back to the
odometry where the scene cannot tell (a flat plane) or has too few points."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from terrainrisk.core.errors import ConfigError
from terrainrisk.core.geometry import invert
from terrainrisk.core.vehicle import BodyBox
from terrainrisk.io.poses import PoseInterpolator
from terrainrisk.terrain.clouds import LidarScans
from terrainrisk.terrain.labelling import LabelsConfig
from terrainrisk.terrain.pose_refine import (
    PoseChain,
    ScanSets,
    downsample_with_normals,
    interpolate_corrections,
    refine_chain,
    refine_trajectory,
    register,
)

P = LabelsConfig(refine_poses="icp").icp()
P_CHAIN = LabelsConfig(refine_poses="chain").icp()


def _T(xyz, rpy_deg) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", rpy_deg, degrees=True).as_matrix()
    T[:3, 3] = xyz
    return T


def _apply(T, xyz):
    return xyz @ T[:3, :3].T + T[:3, 3]


def scene(rng: np.random.Generator, n: int = 60000, flat: bool = False, x1: float = 60.0):
    """Points on ground (z = 0) over x in [0, x1], y in [-12, 12], with a crest (a ridge along x
    at y = 4, 2 m high, 1.5 m wide) and walls every 10 m (x = 15, 25, .., facing the vehicle, 3 m high, y in
    [-10, 0]); ``flat``: the ground alone."""
    x = rng.uniform(0, x1, n)
    y = rng.uniform(-12, 12, n)
    z = np.zeros(n) if flat else 2.0 * np.exp(-((y - 4.0) ** 2) / (2 * 1.5**2))
    pts = [np.column_stack([x, y, z])]
    if not flat:
        m = n // 4
        for x0 in np.arange(15.0, x1, 10.0):
            pts.append(np.column_stack([np.full(m, x0) + rng.uniform(0, 0.05, m),
                                        rng.uniform(-10, 0, m), rng.uniform(0, 3, m)]))  # fmt: skip
    return np.concatenate(pts)


def _pair(flat: bool, T_err: np.ndarray, n: int = 60000):
    """Target (map) with normals, and a source sampled anew from the same surfaces, moved by
    ``T_err^-1``: registering it from the identity must find ``T_err``."""
    rng = np.random.default_rng(0)
    tgt, nrm = downsample_with_normals(scene(rng, n, flat), P.voxel)
    src, _ = downsample_with_normals(scene(rng, n, flat), P.voxel)
    return _apply(invert(T_err), src), tgt, nrm


def test_register_recovers_a_known_perturbation():
    T_err = _T([0.06, -0.10, 0.03], [0.1, -0.1, 0.3])
    src, tgt, nrm = _pair(False, T_err)
    r = register(src, tgt, nrm, np.eye(4), P)
    assert r.accepted, r.reason
    assert np.abs(r.T[:3, 3] - T_err[:3, 3]).max() < 0.01
    ang = Rotation.from_matrix(r.T[:3, :3].T @ T_err[:3, :3]).magnitude()
    assert np.degrees(ang) < 0.05
    assert r.constraint > P.min_constraint


def test_flat_plane_falls_back_to_odometry():
    init = _T([0.01, 0.02, 0.0], [0, 0, 0.05])
    src, tgt, nrm = _pair(True, _T([0.3, 0.2, 0.02], [0, 0, 0.5]))
    r = register(src, tgt, nrm, init, P)
    assert not r.accepted
    assert r.reason == "degenerate"
    assert r.constraint < P.min_constraint
    np.testing.assert_array_equal(r.T, init)


def test_too_few_points_fall_back_to_odometry():
    src, tgt, nrm = _pair(False, np.eye(4), n=1500)
    r = register(src[:100], tgt, nrm, np.eye(4), P)
    assert (r.accepted, r.reason) == (False, "few_points")
    np.testing.assert_array_equal(r.T, np.eye(4))


def test_too_large_a_correction_is_rejected():
    T_err = _T([0.06, -0.10, 0.03], [0, 0, 0.3])
    src, tgt, nrm = _pair(False, T_err)
    r = register(src, tgt, nrm, np.eye(4), dataclasses.replace(P, max_correction_m=0.05))
    assert (r.accepted, r.reason) == (False, "too_large")


def test_corrections_interpolate_from_identity_and_hold():
    C1 = _T([0.1, 0.2, 0.0], [0, 0, 1.0])
    C2 = _T([0.2, 0.4, 0.0], [0, 0, 2.0])
    out = interpolate_corrections(np.array([1.0, 2.0]), [C1, C2], np.array([0.0, 0.5, 1.5, 3.0]))
    np.testing.assert_allclose(out[0], np.eye(4), atol=1e-12)
    np.testing.assert_allclose(out[1][:3, 3], [0.05, 0.1, 0.0])
    np.testing.assert_allclose(out[2][:3, 3], [0.15, 0.3, 0.0])
    np.testing.assert_allclose(out[3], C2, atol=1e-12)
    yaw = Rotation.from_matrix(out[1][:3, :3]).as_euler("xyz", degrees=True)[2]
    assert yaw == pytest.approx(0.5)


def _drive(drift_per_s: np.ndarray, flat: bool = False, p=P):
    """A drive along x at 5 m/s over the scene; one LiDAR (at base_link) scanning at 10 Hz what
    lies within 40 m of it (sampled anew each scan); odometry = truth + a drift growing with time
    (``drift_per_s`` m/s, in odom)."""
    rng = np.random.default_rng(1)
    t = np.arange(0, 6.0, 0.05)
    stamps = (t * 1e9).astype(np.int64)
    pos = np.column_stack([5.0 * t, 0.3 * np.sin(0.3 * t), np.zeros_like(t)])
    quat = Rotation.from_euler("z", 0.03 * np.sin(0.3 * t)[:, None]).as_quat()
    truth = PoseInterpolator(stamps, pos, quat)
    odom = PoseInterpolator(stamps, pos + t[:, None] * drift_per_s, quat)
    scan_t = (np.arange(0, 5.5, 0.1) * 1e9).astype(np.int64)
    parts, offsets = [], [0]
    for st in scan_t:
        T = truth.interpolate(np.array([st]))[0]
        pts = scene(rng, 80000, flat, x1=70.0)
        pts = pts[np.linalg.norm(pts[:, :2] - T[:2, 3], axis=1) < 40]
        parts.append(_apply(invert(T), pts).astype(np.float32))
        offsets.append(offsets[-1] + len(pts))
    xyz = np.concatenate(parts)
    scans = LidarScans.from_arrays("front", scan_t, offsets,
                                   {"x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2]})  # fmt: skip
    sets = ScanSets(None, {"front": np.eye(4)}, {}, BodyBox([-1, -1, -1], [1, 1, 1]), p)
    sets._scans = {"front": scans}
    return sets, truth, odom


def _rel(P_, stamp, K, step=0.1):
    T = P_.interpolate(stamp + (np.arange(K) * step * 1e9).astype(np.int64))
    return T, np.einsum("ij,kjl->kil", invert(T[0]), T)


def test_refine_trajectory_recovers_odometry_drift():
    sets, truth, odom = _drive(np.array([0.0, 0.03, 0.01]))  # 12 cm sideways over 4 s
    stamp, K = int(0.5e9), 41
    T_fut, rel_e = _rel(odom, stamp, K)
    _, rel_g = _rel(truth, stamp, K)
    refined, records = refine_trajectory(sets, odom, stamp, T_fut, 0.1)
    assert [r["accepted"] for r in records] == [True] * 4
    rel_r = np.einsum("ij,kjl->kil", invert(refined[0]), refined)
    before = np.abs(rel_e[:, :3, 3] - rel_g[:, :3, 3]).max()
    after = np.abs(rel_r[:, :3, 3] - rel_g[:, :3, 3]).max()
    assert before > 0.1
    assert after < 0.02
    np.testing.assert_allclose(refined[0], T_fut[0])


def test_refine_trajectory_keeps_odometry_on_a_flat_plane():
    sets, _, odom = _drive(np.array([0.0, 0.03, 0.0]), flat=True)
    stamp, K = int(0.5e9), 41
    T_fut, _ = _rel(odom, stamp, K)
    refined, records = refine_trajectory(sets, odom, stamp, T_fut, 0.1)
    assert records and all(r["reason"] == "degenerate" for r in records)
    np.testing.assert_array_equal(refined, T_fut)


def _errors(refined, rel_e, rel_g):
    rel_r = np.einsum("ij,kjl->kil", invert(refined[0]), refined)
    return np.abs(rel_e[:, :3, 3] - rel_g[:, :3, 3]).max(), np.abs(
        rel_r[:, :3, 3] - rel_g[:, :3, 3]
    ).max()


def test_refine_chain_recovers_odometry_drift_at_any_frame_time():
    sets, truth, odom = _drive(np.array([0.0, 0.03, 0.01]), p=P_CHAIN)
    chain = PoseChain(sets, odom)
    K = 41
    for stamp in (int(0.5e9), int(0.73e9), int(1.25e9)):  # on a node, between nodes
        T_fut, rel_e = _rel(odom, stamp, K)
        _, rel_g = _rel(truth, stamp, K)
        refined, records = refine_chain(chain, stamp, T_fut, 0.1)
        assert [r["anchor_s"] for r in records] == pytest.approx(np.arange(1, 9) * 0.5)
        assert [r["accepted"] for r in records] == [True] * 8
        before, after = _errors(refined, rel_e, rel_g)
        assert before > 0.1
        assert after < 0.01
        np.testing.assert_allclose(refined[0], T_fut[0])
        # a record's correction is the left factor that takes the odometry's relative pose
        # to the refined one at its anchor
        rec = records[-1]
        C = np.eye(4)
        C[:3, :3] = Rotation.from_euler(
            "xyz", [rec["droll_deg"], rec["dpitch_deg"], rec["dyaw_deg"]], degrees=True
        ).as_matrix()
        C[:3, 3] = [rec["dx"], rec["dy"], rec["dz"]]
        rel_r = invert(refined[0]) @ refined[40]
        np.testing.assert_allclose((C @ rel_e[40])[:3, 3], rel_r[:3, 3], atol=2e-6)


def test_refine_chain_links_are_each_frames_own_whatever_was_computed_before():
    """A link depends on its two scan sets only: a chain that computed other frames' links first
    (a worker with a different chunk of frames) gives the same poses, so jobs=N writes jobs=1's
    bytes."""
    sets, _, odom = _drive(np.array([0.0, 0.03, 0.01]), p=P_CHAIN)
    stamp, K = int(1.25e9), 41
    T_fut, _ = _rel(odom, stamp, K)
    warm = PoseChain(sets, odom)
    for other in (int(0.2e9), int(0.9e9)):
        refine_chain(warm, other, _rel(odom, other, K)[0], 0.1)
    a, rec_a = refine_chain(warm, stamp, T_fut, 0.1)
    b, rec_b = refine_chain(PoseChain(sets, odom), stamp, T_fut, 0.1)
    np.testing.assert_array_equal(a, b)
    assert rec_a == rec_b


def test_refine_chain_keeps_odometry_on_a_flat_plane_and_past_the_scans():
    sets, _, odom = _drive(np.array([0.0, 0.03, 0.0]), flat=True, p=P_CHAIN)
    chain = PoseChain(sets, odom)
    stamp, K = int(0.5e9), 41
    T_fut, _ = _rel(odom, stamp, K)
    refined, records = refine_chain(chain, stamp, T_fut, 0.1)
    assert records and not any(r["accepted"] for r in records)
    assert all(r["reason"] == "degenerate" for r in records)
    np.testing.assert_allclose(refined, T_fut, atol=1e-9)
    # a frame whose horizon runs past the last scan (5.4 s): the chain stops there, no loop
    stamp = int(4.0e9)
    T_fut, _ = _rel(odom, stamp, 15)
    refined, records = refine_chain(chain, stamp, T_fut, 0.1)
    assert len(records) == 3 and np.isfinite(refined).all()


def test_refine_poses_is_validated():
    with pytest.raises(ConfigError, match="refine_poses"):
        LabelsConfig(refine_poses="gicp").validate()
    LabelsConfig(refine_poses="icp").validate()
    LabelsConfig(refine_poses="chain").validate()


def test_refine_chain_stops_at_a_pose_gap():
    """Odometry missing from 2.0 to 2.8 s: the horizon ends before the gap (as the labels'
    ``trajectory_ahead`` cuts it), the links up to the gap correct the poses, the anchor whose link
    runs into the gap says no_pose, and nothing is NaN."""
    sets, truth, odom = _drive(np.array([0.0, 0.03, 0.01]), p=P_CHAIN)
    keep = (odom.stamps < 2.0e9) | (odom.stamps > 2.8e9)
    gappy = PoseInterpolator(odom.stamps[keep], odom.pos[keep], odom.rot[keep].as_quat(),
                             max_gap_ns=int(0.5e9))  # fmt: skip
    stamp, K = int(0.5e9), 15  # to 1.9 s
    T_fut, _ = _rel(gappy, stamp, K)
    _, rel_g = _rel(truth, stamp, K)
    refined, records = refine_chain(PoseChain(sets, gappy), stamp, T_fut, 0.1)
    assert np.isfinite(refined).all()
    assert [(r["accepted"], r["reason"]) for r in records] == [
        (True, "ok"), (True, "ok"), (False, "no_pose")]  # fmt: skip
    rel_r = np.einsum("ij,kjl->kil", invert(refined[0]), refined)
    assert np.abs(rel_r[:11, :3, 3] - rel_g[:11, :3, 3]).max() < 0.01  # up to 1 s: corrected


def _reads(chain: PoseChain) -> list[int]:
    """Record the links ``chain.link`` is asked for (in order)."""
    asked: list[int] = []
    link = chain.link

    def spy(j: int):
        asked.append(j)
        return link(j)

    chain.link = spy
    return asked


@pytest.mark.parametrize(
    "stamp_s, K, gap",
    [(0.5, 41, False), (0.73, 41, False), (0.0, 41, False), (4.0, 15, False), (5.3, 3, False),
     (0.5, 15, True), (1.3, 7, True)],
)  # fmt: skip
def test_chain_span_is_the_links_a_frame_reads(stamp_s, K, gap):
    """``PoseChain.span`` names every link ``refine_chain`` reads for the frame (on a node, between
    nodes, at the drive's start, past the last scans at 5.4 s), and no other but where a pose gap
    stops the frame's chain early. That is what lets the labels stage compute the links first."""
    sets, _, odom = _drive(np.array([0.0, 0.03, 0.01]), p=P_CHAIN)
    if gap:
        keep = (odom.stamps < 2.0e9) | (odom.stamps > 2.8e9)
        odom = PoseInterpolator(odom.stamps[keep], odom.pos[keep], odom.rot[keep].as_quat(),
                                max_gap_ns=int(0.5e9))  # fmt: skip
    stamp = int(stamp_s * 1e9)
    T_fut, _ = _rel(odom, stamp, K)
    chain = PoseChain(sets, odom)
    span = chain.span(stamp, (len(T_fut) - 1) * 0.1)
    asked = _reads(chain)
    refine_chain(chain, stamp, T_fut, 0.1)
    assert asked and asked == sorted(set(asked))
    if gap:
        assert set(asked) <= set(span)
    else:
        assert asked == list(span)


def test_chain_preloaded_links_are_not_computed_again():
    """The links computed by one chain (another process), preloaded into a fresh chain, give the
    frame the poses and records of computing them itself, without a single registration."""
    sets, _, odom = _drive(np.array([0.0, 0.03, 0.01]), p=P_CHAIN)
    stamp, K = int(1.25e9), 41
    T_fut, _ = _rel(odom, stamp, K)
    horizon = (K - 1) * 0.1
    first = PoseChain(sets, odom)
    links = first.links(first.span(stamp, horizon))
    a, rec_a = refine_chain(PoseChain(sets, odom), stamp, T_fut, 0.1)

    class NoScans:  # the drive's scan index, but no scan set can be read
        def __getattr__(self, name):
            return getattr(sets, name)

        def get(self, *_):
            pytest.fail("a preloaded link was registered again")

    fresh = PoseChain(NoScans(), odom)
    fresh.preload(links)
    b, rec_b = refine_chain(fresh, stamp, T_fut, 0.1)
    np.testing.assert_array_equal(a, b)
    assert rec_a == rec_b
