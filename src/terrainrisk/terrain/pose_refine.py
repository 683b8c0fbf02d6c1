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

REFINE_METHODS = ("none", "icp", "chain")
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
        records.append(_record(a, r, scan_s=t_a))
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


class PoseChain:
    """The odometry corrected along the whole drive by a chain of scan-to-scan registrations
    (``labels.refine_poses: chain``): the scan sets nearest the times ``t0 + j * anchor_s`` are the
    chain's nodes, and each link registers node j + 1's set to node j's in base_link at node j
    (point-to-plane ICP from the odometry's relative pose, with ``register``'s tests; a rejected
    link keeps the odometry's). A frame's relative poses are the product of the links over its
    horizon, interpolated between the nodes (``refine_chain``).

    Where ``refine_trajectory`` registers ~4 anchors per frame against a map at the frame (each
    camera frame its own registrations), a link serves every frame whose horizon spans it: one
    registration per ``anchor_s`` of driving, computed when a frame first needs it and cached.
    A link depends on its two scan sets only, so the labels stage computes the links its frames
    ``span`` first, spread over its workers, and hands each chunk of frames those it reads
    (``preload``): the result does not depend on ``jobs``."""

    def __init__(self, sets: ScanSets, poses) -> None:
        self.sets, self.poses = sets, poses
        self.t0 = int(poses.stamps[0])
        self._nodes: dict[int, tuple[tuple[int, ...], float, np.ndarray | None]] = {}
        self._links: dict[int, tuple[np.ndarray, Registration]] = {}

    @property
    def step_ns(self) -> int:
        return int(round(self.sets.p.anchor_s * 1e9))

    def node(self, j: int) -> tuple[tuple[int, ...], float, np.ndarray | None]:
        """Node j: its scan set's key, the set's mean stamp (ns) and the odometry's pose there
        (None where it has none)."""
        if j not in self._nodes:
            key = self.sets.nearest(self.t0 + j * self.step_ns)
            t = self.sets.scan_time(key)
            T = None
            if np.isfinite(t):
                Ts, ok = self.poses.interpolate(np.array([int(round(t))], np.int64),
                                                return_valid=True)  # fmt: skip
                T = Ts[0] if ok[0] else None
            self._nodes[j] = (key, t, T)
        return self._nodes[j]

    def start(self, stamp_ns: int) -> int:
        """The node a frame at ``stamp_ns`` starts from: the last one at or before it (a node's
        scans lie within half a scan period of its grid time, so one step back suffices)."""
        j = max(0, (stamp_ns - self.t0) // self.step_ns)
        if j > 0 and not self.node(j)[1] <= stamp_ns:
            j -= 1
        return int(j)

    def span(self, stamp_ns: int, horizon_s: float) -> range:
        """The links ``refine_chain`` may read for a frame at ``stamp_ns`` with this horizon: from
        its start node while the link starts before the horizon's end, up to the last scans (it
        reads fewer where a pose gap stops it). Computing these first, in any process, gives the
        frame the links it would compute itself (``preload``)."""
        j = m = self.start(stamp_ns)
        end_ns = stamp_ns + horizon_s * 1e9
        while self.node(m)[1] < end_ns:
            m += 1
            if not self.node(m)[1] > self.node(m - 1)[1]:  # past the last scans
                break
        return range(j, m)

    def links(self, js) -> dict[int, tuple]:
        """Links ``js``, computed (or taken from the cache): {j: ``link(j)``}."""
        return {j: self.link(j) for j in js}

    def preload(self, links: dict[int, tuple]) -> None:
        """Take links computed elsewhere (``links``) into the cache."""
        self._links.update(links)

    def forget_before(self, j: int) -> None:
        """Drop the nodes and links before node j: a process labels its frames in time order, so
        the chain's memory stays flat in drive length (a frame that goes back recomputes them,
        to the same result)."""
        for table in (self._nodes, self._links):
            for old in [i for i in table if i < j]:
                del table[old]

    def link(self, j: int) -> tuple[np.ndarray, Registration]:
        """Node j + 1's pose in base_link at node j, corrected (4, 4), and the registration."""
        if j in self._links:
            return self._links[j]
        (key0, t0, T0), (key1, t1, T1) = self.node(j), self.node(j + 1)
        if T0 is None or T1 is None:
            out = (None, Registration(np.eye(4), False, "no_pose"))
        else:
            odom_rel = invert(T0) @ T1
            ref = self.sets.get(key0, self.poses)
            src = self.sets.get(key1, self.poses)
            if ref is None or src is None:
                r = Registration(np.eye(4), False, "no_scan")
            elif not t1 > t0:
                r = Registration(np.eye(4), False, "same_scan")
            else:
                inv0 = invert(T0)
                r = register(_to(inv0, src[0]), _to(inv0, ref[0]), ref[1] @ inv0[:3, :3].T,
                             np.eye(4), self.sets.p)  # fmt: skip
            out = (r.T @ odom_rel, r)
        self._links[j] = out
        return out


def refine_chain(
    chain: PoseChain, stamp_ns: int, T_fut: np.ndarray, step_s: float
) -> tuple[np.ndarray, list[dict]]:
    """``refine_trajectory`` by the drive's chain of links: the future poses ``T_fut`` (K, 4, 4;
    ``T_fut[0]`` at ``stamp_ns``, then every ``step_s``) with their relative poses to t corrected,
    and one record per ``anchor_s`` along the horizon (the correction in force there, as a left
    factor in base_link at t, like ``refine_trajectory``'s)."""
    p = chain.sets.p
    K = len(T_fut)
    horizon = (K - 1) * step_s
    if K < 2 or horizon <= 0:
        return T_fut, []
    # the last node at or before the frame, then every node up to one past the horizon's end
    j = chain.start(stamp_ns)
    chain.forget_before(j)
    _, s0, T0 = chain.node(j)
    n_anchor = max(1, int(np.ceil(horizon / p.anchor_s - 1e-9)))
    anchors = np.minimum(np.arange(1, n_anchor + 1) * p.anchor_s, horizon)
    if T0 is None:
        return T_fut, [_record(a, Registration(np.eye(4), False, "no_pose")) for a in anchors]
    inv0 = invert(T0)
    end_ns = stamp_ns + horizon * 1e9
    node_t, node_E, links = [0.0], [np.eye(4)], []  # links: (start time ns, registration)
    P = np.eye(4)  # node m's corrected pose in base_link at node j
    m = j
    while chain.node(m)[1] < end_ns:
        R, r = chain.link(m)
        t_start = chain.node(m)[1]
        _, t1, T1 = chain.node(m + 1)
        links.append((t_start, r))
        if R is None or T1 is None or not t1 > t_start:  # a pose gap, or past the last scans
            break
        P = P @ R
        node_t.append((t1 - s0) / 1e9)
        node_E.append(_round(P @ invert(inv0 @ T1)))  # the correction at node m + 1
        m += 1
    X = np.einsum("ij,kjl->kil", inv0, T_fut)  # the frame's poses in base_link at node j
    tau = (stamp_ns - s0) / 1e9 + np.arange(K) * step_s
    E = interpolate_corrections(np.array(node_t[1:]), node_E[1:], tau)
    Xc = np.einsum("kij,kjl->kil", E, X)
    rel = np.einsum("ij,kjl->kil", invert(Xc[0]), Xc)
    rel[0] = np.eye(4)  # (the frame's own pose stays the odometry's, to the bit)
    refined = np.einsum("ij,kjl->kil", T_fut[0], rel)
    records = []
    odom_rel = np.einsum("ij,kjl->kil", invert(T_fut[0]), T_fut)
    for a in anchors:
        k = min(K - 1, int(round(a / step_s)))
        C = _round(rel[k] @ invert(odom_rel[k]))
        # the links the correction at the anchor rests on: every one that starts before it
        used = [r for t_start, r in links if t_start < stamp_ns + a * 1e9]
        bad = [r for r in used if not r.accepted]
        last = used[-1] if used else Registration(np.eye(4), False, "no_scan")
        rec = _record(k * step_s, last, C)
        rec["accepted"], rec["reason"] = bool(used) and not bad, (bad or [last])[0].reason
        records.append(rec)
    return refined, records


def _record(a: float, r: Registration, C: np.ndarray | None = None,
            scan_s: float | None = None) -> dict:  # fmt: skip
    """A row of refine.parquet (``labelling.REFINE_COLUMNS`` less the stamp): the correction
    ``C`` in force at ``a`` s after the frame (default: the registration's own), measured at
    ``scan_s`` s after it (default: ``a``; ``refine_trajectory``: its scans' mean time)."""
    C = r.T if C is None else C
    dt = C[:3, 3]
    rpy = Rotation.from_matrix(C[:3, :3]).as_euler("xyz", degrees=True)
    return {"anchor_s": float(a), "scan_s": float(a if scan_s is None else scan_s),
            "accepted": r.accepted, "reason": r.reason,
            "fitness": r.fitness, "rmse": r.rmse, "constraint": r.constraint, "dx": dt[0],
            "dy": dt[1], "dz": dt[2], "droll_deg": rpy[0], "dpitch_deg": rpy[1],
            "dyaw_deg": rpy[2]}  # fmt: skip
