"""Refining the odometry's relative poses over the labels horizon by scan-to-map ICP.

The labels put the contact points of time t + k into the camera of time t with the odometry's
relative pose ``T_odom_base(t)^-1 · T_odom_base(t+k)``. A LIO-SAM-like odometry drifts slowly
(0.4 m / 100 m on the synthetic sites): over a 4 s horizon at 8 m/s that is ~10 cm, mostly
sideways, and it is what costs the masks their precision (``bench/pose_refine.md``: the
translation part of the relative pose error, lateral first, moves the mask; its rotation part
hardly does).

``refine_trajectory`` corrects it with the LiDAR: the scans nearest t (every LiDAR, deskewed with
the odometry) form a local map in base_link at t; at every ``icp_anchor_s`` along the horizon the
scans nearest that time are registered to the map with open3d's point-to-plane ICP, initialised
by the odometry (and the correction found so far), and, when accepted, added to the map
(scan-to-map, so the far anchors register against the nearer scans that overlap them). A
registration is accepted only when its fitness, inlier RMSE, correction size and geometric
constraint (the normals of the matched map points must pin down all three translations: a flat
plane or a single wall does not) pass their thresholds; a rejected anchor is left out (the odometry
stands there). The correction ``C`` (a left factor in base_link at t: ``C · T_rel``) is
interpolated between the accepted anchors (identity at t; translation linearly, rotation by
slerp) and held after the last one. Corrections are rounded (1e-6 m, 1e-7 rad), and the figures
recorded (1e-9), so that the outputs do not depend on the threads' summation order.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from terrainrisk.core.geometry import invert
from terrainrisk.terrain.clouds import CloudParams, LazyLidarScans, transform_scan

REFINE_METHODS = ("none", "icp")
DESKEW_SLICES = 16
CACHE_SCANS = 48  # scan sets kept per process (a frame's anchors are the next frames' too)


@dataclass
class IcpParams:
    """The ``labels.icp_*`` keys (see conf/labels/default.yaml)."""

    anchor_s: float
    voxel: float
    max_dist: float
    iterations: int
    min_range: float
    max_range: float
    min_points: int
    min_fitness: float
    max_rmse: float
    min_constraint: float
    max_correction_m: float
    max_correction_deg: float


@dataclass
class Registration:
    """One anchor's ICP: the correction ``T`` (4, 4) it found and whether it was accepted."""

    T: np.ndarray
    accepted: bool
    reason: str
    fitness: float = 0.0
    rmse: float = 0.0
    constraint: float = 0.0


def _o3d():
    import open3d as o3d  # imported on first use: the labels stage without ICP does not need it

    return o3d


def _cloud(xyz: np.ndarray, normals: np.ndarray | None = None):
    o3d = _o3d()
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(xyz, np.float64)))
    if normals is not None:
        pc.normals = o3d.utility.Vector3dVector(np.asarray(normals, np.float64))
    return pc


def downsample_with_normals(xyz: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """Points voxel-downsampled (open3d, voxel means) and their normals (PCA of up to 30
    neighbours within 3 voxels)."""
    o3d = _o3d()
    pc = _cloud(xyz).voxel_down_sample(voxel)
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * voxel, max_nn=30))
    return np.asarray(pc.points), np.asarray(pc.normals)


def translation_constraint(normals: np.ndarray) -> float:
    """Smallest eigenvalue of the mean ``n nᵀ`` of unit normals (0 .. 1/3): how well
    point-to-plane distances pin the translation down along its worst direction (a plane: ~0)."""
    if len(normals) == 0:
        return 0.0
    n = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    return float(np.linalg.eigvalsh(n.T @ n / len(n))[0])


def _round(T: np.ndarray) -> np.ndarray:
    rv = np.round(Rotation.from_matrix(T[:3, :3]).as_rotvec(), 7)
    out = np.eye(4)
    out[:3, :3] = Rotation.from_rotvec(rv).as_matrix()
    out[:3, 3] = np.round(T[:3, 3], 6)
    return out


def register(
    source: np.ndarray,
    target: np.ndarray,
    target_normals: np.ndarray,
    init: np.ndarray,
    p: IcpParams,
) -> Registration:
    """Point-to-plane ICP of ``source`` (N, 3) to ``target`` (M, 3, with normals) from ``init``
    (4, 4), with the acceptance tests; a rejected one returns ``init``."""
    if len(source) < p.min_points or len(target) < p.min_points:
        return Registration(init, False, "few_points")
    o3d = _o3d()
    reg = o3d.pipelines.registration
    res = reg.registration_icp(
        _cloud(source),
        _cloud(target, target_normals),
        p.max_dist,
        init,
        reg.TransformationEstimationPointToPlane(),
        reg.ICPConvergenceCriteria(max_iteration=p.iterations),
    )
    T = _round(np.asarray(res.transformation))
    corr = np.asarray(res.correspondence_set)
    constraint = translation_constraint(target_normals[corr[:, 1]]) if len(corr) else 0.0
    # the figures rounded too: open3d's threaded sums differ in the last bits from run to run
    out = Registration(T, False, "", round(float(res.fitness), 9), round(float(res.inlier_rmse), 9),
                       round(constraint, 9))  # fmt: skip
    angle = np.degrees(Rotation.from_matrix(T[:3, :3]).magnitude())
    if not np.isfinite(T).all():
        out.reason = "diverged"
    elif len(corr) < p.min_points:
        out.reason = "few_matches"
    elif out.fitness < p.min_fitness:
        out.reason = "fitness"
    elif out.rmse > p.max_rmse:
        out.reason = "rmse"
    elif constraint < p.min_constraint:
        out.reason = "degenerate"
    elif np.linalg.norm(T[:3, 3]) > p.max_correction_m or angle > p.max_correction_deg:
        out.reason = "too_large"
    else:
        out.accepted, out.reason = True, "ok"
    if not out.accepted:
        out.T = init
    return out


def interpolate_corrections(
    anchor_t: np.ndarray, anchor_T: list[np.ndarray], t: np.ndarray
) -> np.ndarray:
    """Corrections (len(t), 4, 4) at times ``t`` (s after the frame) from those at the accepted
    anchors (identity at 0): translation linear, rotation slerp, held after the last anchor."""
    times = np.concatenate([[0.0], np.asarray(anchor_t, float)])
    Ts = [np.eye(4), *anchor_T]
    out = np.broadcast_to(np.eye(4), (len(t), 4, 4)).copy()
    if len(times) == 1:
        return out
    tc = np.clip(np.asarray(t, float), 0.0, times[-1])
    rot = Slerp(times, Rotation.from_matrix(np.stack([T[:3, :3] for T in Ts])))(tc)
    out[:, :3, :3] = rot.as_matrix()
    for i in range(3):
        out[:, i, 3] = np.interp(tc, times, [T[i, 3] for T in Ts])
    return out


class ScanSets(LazyLidarScans):
    """The drive's LiDAR scans, deskewed into odom with the odometry and downsampled with normals,
    a set (the scan of every LiDAR nearest a time) at a time; opened lazily (the labels stage hands
    it to its workers by pickling), the recent sets cached."""

    def __init__(self, scans_dir: Path, T_base_lidar: dict[str, np.ndarray],
                 time_fields: dict[str, str], body_box, p: IcpParams) -> None:  # fmt: skip
        super().__init__(scans_dir, T_base_lidar, time_fields)
        self.body_box, self.p = body_box, p
        self._cache: OrderedDict = OrderedDict()

    def __getstate__(self) -> dict:
        return {**super().__getstate__(), "_cache": OrderedDict()}

    def nearest(self, t_ns: int) -> tuple[int, ...]:
        """Per LiDAR, the index of its scan nearest ``t_ns`` (-1 for a LiDAR without scans)."""
        out = []
        for sc in self.scans.values():
            st = sc.stamp_ns
            if len(st) == 0:
                out.append(-1)
                continue
            i = int(np.clip(np.searchsorted(st, t_ns), 1, len(st) - 1)) if len(st) > 1 else 0
            if i > 0 and abs(int(st[i - 1]) - t_ns) <= abs(int(st[i]) - t_ns):
                i -= 1
            out.append(i)
        return tuple(out)

    def scan_time(self, key: tuple[int, ...]) -> float:
        """Mean stamp (ns) of a set's scans."""
        st = [int(sc.stamp_ns[i]) for sc, i in zip(self.scans.values(), key, strict=True) if i >= 0]
        return float(np.mean(st)) if st else float("nan")

    def get(self, key: tuple[int, ...], poses) -> tuple[np.ndarray, np.ndarray] | None:
        """The set's points (odom) and normals; None where the odometry does not cover a scan."""
        if key in self._cache:
            self._cache.move_to_end(key)
            return self._cache[key]
        p = self.p
        cp = CloudParams(deskew=True, deskew_slices=DESKEW_SLICES, min_range=p.min_range,
                         max_range=p.max_range, remove_body=True)  # fmt: skip
        parts = []
        out = None
        for (lid, sc), i in zip(self.scans.items(), key, strict=True):
            if i < 0:
                continue
            res, _ = transform_scan(sc, i, self.T_base_lidar[lid], poses, cp, self.body_box)
            if res is None:
                parts = None
                break
            parts.append(res[0][res[1]])
        if parts:
            out = downsample_with_normals(np.concatenate(parts), p.voxel)
        self._cache[key] = out
        if len(self._cache) > CACHE_SCANS:
            self._cache.popitem(last=False)
        return out


def _to(T: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    return xyz @ T[:3, :3].T + T[:3, 3]


def refine_trajectory(
    sets: ScanSets, poses, stamp_ns: int, T_fut: np.ndarray, step_s: float
) -> tuple[np.ndarray, list[dict]]:
    """The future poses ``T_fut`` (K, 4, 4; ``T_fut[0]`` at ``stamp_ns``, then every ``step_s``)
    with their relative poses to t corrected by scan-to-map ICP, and one record per anchor."""
    p = sets.p
    K = len(T_fut)
    horizon = (K - 1) * step_s
    if K < 2 or horizon <= 0:
        return T_fut, []
    T_t = T_fut[0]
    T_inv = invert(T_t)
    ref = sets.get(sets.nearest(stamp_ns), poses)
    n_anchor = max(1, int(np.ceil(horizon / p.anchor_s - 1e-9)))
    anchors = np.minimum(np.arange(1, n_anchor + 1) * p.anchor_s, horizon)
    records: list[dict] = []
    acc_t, acc_T = [], []
    if ref is not None:
        map_xyz, map_n = [_to(T_inv, ref[0])], [ref[1] @ T_inv[:3, :3].T]
    C = np.eye(4)
    for a in anchors:
        key = sets.nearest(stamp_ns + int(round(a * 1e9)))
        src = sets.get(key, poses)
        t_a = (sets.scan_time(key) - stamp_ns) / 1e9
        if ref is None or src is None:
            r = Registration(C, False, "no_scan")
        elif t_a <= 0:
            r = Registration(C, False, "same_scan")
        else:
            r = register(_to(T_inv, src[0]), np.concatenate(map_xyz), np.concatenate(map_n), C, p)
        dt = r.T[:3, 3]
        rpy = Rotation.from_matrix(r.T[:3, :3]).as_euler("xyz", degrees=True)
        records.append({"anchor_s": float(a), "scan_s": float(t_a), "accepted": r.accepted,
                        "reason": r.reason, "fitness": r.fitness, "rmse": r.rmse,
                        "constraint": r.constraint, "dx": dt[0], "dy": dt[1], "dz": dt[2],
                        "droll_deg": rpy[0], "dpitch_deg": rpy[1], "dyaw_deg": rpy[2]})  # fmt: skip
        if r.accepted and (not acc_t or t_a > acc_t[-1]):
            C = r.T
            acc_t.append(t_a)
            acc_T.append(C)
            map_xyz.append(_to(C @ T_inv, src[0]))
            map_n.append(src[1] @ (C @ T_inv)[:3, :3].T)
    if not acc_t:
        return T_fut, records
    Cs = interpolate_corrections(np.array(acc_t), acc_T, np.arange(K) * step_s)
    rel = np.einsum("ij,kjl->kil", T_inv, T_fut)
    return np.einsum("ij,kjl->kil", T_t, np.einsum("kij,kjl->kil", Cs, rel)), records
