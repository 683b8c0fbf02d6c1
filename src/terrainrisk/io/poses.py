"""Pose sources, pose tables and the pose interpolator.

Sources (each returns stamps in int64 ns, positions (N, 3) and quaternions x y z w (N, 4) of some
frame in odom): ``nav_msgs/Odometry``, ``geometry_msgs/PoseStamped``,
``geometry_msgs/PoseWithCovarianceStamped`` and ``nav_msgs/Path`` topics (``poses_from_bag``), a
TF chain (``tf_chain_poses``), LIO-SAM's ``transformations.pcd`` (``read_lio_sam_pcd``), TUM files
(``read_tum``) and KITTI pose files with their times file (``read_kitti``). ``to_base_link``
turns the pose of a sensor frame into that of base_link: ``T_odom_base = T_odom_f inv(T_base_f)``.

``poses.parquet`` columns: ``stamp_ns`` int64 (sorted, unique), ``px py pz`` float64 (m),
``qx qy qz qw`` float64 (unit): base_link in odom.

``PoseInterpolator`` interpolates position linearly and rotation by scipy's ``Slerp``, vectorised
over query times, and refuses to extrapolate or to bridge gaps longer than ``max_gap_ns``.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from scipy.spatial.transform import Rotation, Slerp

from terrainrisk.core.errors import InputError
from terrainrisk.core.geometry import from_pos_quat, invert, make_transform, to_pos_quat
from terrainrisk.io.pcd import LIO_SAM_FIELDS, read_pcd

log = logging.getLogger(__name__)

COLUMNS = ("stamp_ns", "px", "py", "pz", "qx", "qy", "qz", "qw")
POSE_TYPES = {
    "odometry": ("nav_msgs/msg/Odometry",),
    "pose": ("geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PoseWithCovarianceStamped"),
    "path": ("nav_msgs/msg/Path",),
}
NS = 1_000_000_000


def fmt_range(a: int, b: int) -> str:
    """A time range in ns with its length in seconds, for messages."""
    return f"[{int(a)}, {int(b)}] ns ({(int(b) - int(a)) / NS:.3f} s)"


# --- tables -----------------------------------------------------------------------------------


@dataclass
class PoseTable:
    """Timed poses: ``stamp_ns`` (N,) int64, ``pos`` (N, 3), ``quat`` (N, 4) x y z w."""

    stamp_ns: np.ndarray
    pos: np.ndarray
    quat: np.ndarray
    warnings: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.stamp_ns)

    @property
    def time_range(self) -> tuple[int, int]:
        return int(self.stamp_ns[0]), int(self.stamp_ns[-1])

    def matrices(self) -> np.ndarray:
        """(N, 4, 4) transforms."""
        return from_pos_quat(self.pos, self.quat)

    def to_frame(self) -> pd.DataFrame:
        df = pd.DataFrame({"stamp_ns": np.asarray(self.stamp_ns, np.int64)})
        for i, c in enumerate("xyz"):
            df[f"p{c}"] = self.pos[:, i].astype(np.float64)
        for i, c in enumerate("xyzw"):
            df[f"q{c}"] = self.quat[:, i].astype(np.float64)
        return df

    def save(self, path: str | Path) -> None:
        self.to_frame().to_parquet(path, index=False)


def load_poses(path: str | Path) -> PoseTable:
    """Read ``poses.parquet`` (written by the ``poses`` stage)."""
    path = Path(path)
    if path.is_dir():
        path = path / "poses.parquet"
    if not path.is_file():
        raise InputError(f"pose table {path} not found (written by the poses stage)")
    df = pd.read_parquet(path)
    missing = [c for c in COLUMNS if c not in df.columns]
    if missing:
        raise InputError(
            f"pose table {path} lacks column(s) {', '.join(missing)}; it has {', '.join(df.columns)}"
        )
    return PoseTable(
        df["stamp_ns"].to_numpy(np.int64),
        df[["px", "py", "pz"]].to_numpy(np.float64),
        df[["qx", "qy", "qz", "qw"]].to_numpy(np.float64),
    )


def clean_poses(stamps, pos, quat, source: str, unit_tol: float = 1e-3) -> PoseTable:
    """Sort by stamp, drop duplicate stamps (first kept), normalise non-unit quaternions.

    Raises:
        InputError: no poses; NaN/inf positions or stamps; a zero or NaN quaternion (names its
            stamp).
    """
    stamps = np.asarray(stamps, np.int64).ravel()
    pos = np.asarray(pos, float).reshape(-1, 3)
    quat = np.asarray(quat, float).reshape(-1, 4)
    if not len(stamps):
        raise InputError(f"{source}: no poses found")
    if not (len(stamps) == len(pos) == len(quat)):
        raise InputError(
            f"{source}: {len(stamps)} stamps but {len(pos)} positions / {len(quat)} rotations"
        )
    warnings: list[str] = []
    bad_pos = ~np.isfinite(pos).all(1)
    if bad_pos.any():
        i = int(np.argmax(bad_pos))
        raise InputError(
            f"{source}: {int(bad_pos.sum())} pose(s) have NaN/inf positions, first at stamp {stamps[i]} ns (row {i})"
        )
    norms = np.linalg.norm(quat, axis=1)
    bad_q = ~np.isfinite(norms) | (norms < 1e-9)
    if bad_q.any():
        i = int(np.argmax(bad_q))
        raise InputError(
            f"{source}: {int(bad_q.sum())} pose(s) have a zero or NaN quaternion, first at stamp "
            f"{stamps[i]} ns (row {i}): {quat[i].tolist()}"
        )
    off = np.abs(norms - 1.0) > unit_tol
    if off.any():
        warnings.append(
            f"{int(off.sum())} non-unit quaternion(s) normalised (norms {norms[off].min():.6g}..{norms[off].max():.6g})"
        )
    quat = quat / norms[:, None]
    backwards = int((np.diff(stamps) < 0).sum())
    if backwards:
        warnings.append(f"{backwards} stamp(s) out of order; poses sorted by stamp")
    order = np.argsort(stamps, kind="stable")
    stamps, pos, quat = stamps[order], pos[order], quat[order]
    keep = np.concatenate([[True], np.diff(stamps) > 0])
    dup = int((~keep).sum())
    if dup:
        warnings.append(f"{dup} duplicate stamp(s) removed (first pose kept)")
    for w in warnings:
        log.warning("%s: %s", source, w)
    return PoseTable(stamps[keep], pos[keep], quat[keep], warnings)


def to_base_link(table: PoseTable, T_base_frame: np.ndarray) -> PoseTable:
    """Poses of a frame f in odom -> poses of base_link: ``T_odom_base = T_odom_f inv(T_base_f)``."""
    T = table.matrices() @ invert(np.asarray(T_base_frame, float))
    pos, quat = to_pos_quat(T)
    return PoseTable(table.stamp_ns.copy(), pos, quat, list(table.warnings))


# --- sources ----------------------------------------------------------------------------------


def _stamp(msg) -> int:
    st = msg.header.stamp
    return int(st.sec) * NS + int(st.nanosec)


def _pose_row(p) -> tuple[float, ...]:
    return (
        p.position.x,
        p.position.y,
        p.position.z,
        p.orientation.x,
        p.orientation.y,
        p.orientation.z,
        p.orientation.w,
    )


def poses_from_bag(
    bag, topic: str, kind: str, stamp: str = "header"
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """Stamps, positions, quaternions of a pose topic of an open ``bags.Bag``.

    Args:
        kind: ``odometry`` (nav_msgs/Odometry), ``pose`` (PoseStamped or PoseWithCovarianceStamped)
            or ``path`` (nav_msgs/Path: the poses of its last message).
        stamp: ``header`` (the message's header stamp) or ``bag`` (the recording time).

    Returns:
        ``(stamps, pos, quat, info)``; ``info`` holds the frame ids and message count.
    """
    if kind not in POSE_TYPES:
        raise InputError(
            f"pose source kind '{kind}' does not come from a topic; expected one of {', '.join(POSE_TYPES)}"
        )
    if stamp not in ("header", "bag"):
        raise InputError(f"pose stamp '{stamp}' unknown; expected header or bag")
    conns = bag.require_topic(topic, POSE_TYPES[kind], f"{kind} pose topic")
    stamps: list[int] = []
    rows: list[tuple[float, ...]] = []
    frames: set[str] = set()
    children: set[str] = set()
    count, last_path = 0, None
    for conn, t, msg in bag.messages(conns):
        count += 1
        if kind == "path":
            last_path = msg
            continue
        frames.add(msg.header.frame_id)
        if kind == "odometry":
            children.add(msg.child_frame_id)
            p = msg.pose.pose
        else:
            p = msg.pose.pose if conn.msgtype.endswith("WithCovarianceStamped") else msg.pose
        stamps.append(_stamp(msg) if stamp == "header" else t)
        rows.append(_pose_row(p))
    if last_path is not None:
        frames.add(last_path.header.frame_id)
        for ps in last_path.poses:
            stamps.append(_stamp(ps))
            rows.append(_pose_row(ps.pose))
    arr = np.asarray(rows, float).reshape(-1, 7)
    info = {
        "topic": topic,
        "messages": count,
        "frame_ids": sorted(frames),
        "child_frame_ids": sorted(children),
    }
    return np.asarray(stamps, np.int64), arr[:, :3], arr[:, 3:], info


def tf_chain_poses(
    tree, parent: str, child: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """``T_parent_child`` over time from a ``tf.TransformTree`` with dynamic edges.

    The stamps are those of the chain's densest dynamic edge inside the time range every dynamic
    edge of the chain covers; each other edge is interpolated there (static edges are constant).
    """
    path = tree.path(parent, child, static_only=False)
    dyn = [(p, c) for p, c, _ in path if (p, c) not in tree.static]
    if not dyn:
        raise InputError(
            f"TF chain {parent} -> {child} has no time-varying edge; edges: {tree.describe()}"
        )
    interps = {k: PoseInterpolator(*_dedup(*tree.dynamic[k].arrays())) for k in dyn}
    lo = max(i.time_range[0] for i in interps.values())
    hi = min(i.time_range[1] for i in interps.values())
    if lo > hi:
        raise InputError(f"TF chain {parent} -> {child}: its dynamic edges do not overlap in time")
    densest = max(dyn, key=lambda k: len(interps[k].stamps))
    st = interps[densest].stamps
    st = st[(st >= lo) & (st <= hi)]
    T = np.broadcast_to(np.eye(4), (len(st), 4, 4)).copy()
    for p, c, fwd in path:
        E = (
            interps[(p, c)].interpolate(st)
            if (p, c) in interps
            else np.broadcast_to(tree.static[(p, c)], (len(st), 4, 4))
        )
        T = T @ (E if fwd else invert(E))
    pos, quat = to_pos_quat(T)
    info = {
        "parent_frame": parent,
        "child_frame": child,
        "edges": [f"{p}->{c}" for p, c, _ in path],
    }
    return st, pos, quat, info


def _dedup(st, pos, quat):
    keep = np.concatenate([[True], np.diff(st) > 0]) if len(st) else np.zeros(0, bool)
    q = quat[keep]
    return st[keep], pos[keep], q / np.linalg.norm(q, axis=1, keepdims=True)


def seconds_to_ns(text: str) -> int:
    """Decimal seconds (as written in a text file) to int64 ns without float rounding."""
    s = text.strip()
    if "e" in s.lower():
        value = float(s)
        if not math.isfinite(value) or abs(value) >= MAX_SECONDS:
            raise ValueError(f"time out of range: {text!r}")
        return int(round(value * NS))
    neg = s.startswith("-")
    whole, _, frac = s.lstrip("+-").partition(".")
    if not (whole or frac) or not (whole or "0").isdigit() or (frac and not frac.isdigit()):
        raise ValueError(f"not a decimal number: {text!r}")
    ns = int(whole or "0") * NS + int((frac + "000000000")[:9])
    if ns >= MAX_SECONDS * NS:
        raise ValueError(f"time out of range: {text!r}")
    return -ns if neg else ns


MAX_SECONDS = 9.0e9
"""Largest |time| in seconds that int64 nanoseconds hold (2^63 ns is 9.22e9 s)."""


def seconds_array_to_ns(t: np.ndarray, where: str) -> np.ndarray:
    """float seconds to int64 ns; InputError naming ``where`` for NaN, inf or out-of-range times."""
    t = np.asarray(t, np.float64)
    bad = ~np.isfinite(t) | (np.abs(t) >= MAX_SECONDS)
    if bad.any():
        i = int(np.argmax(bad))
        raise InputError(
            f"{where}: {int(bad.sum())} time(s) are NaN, inf or beyond +-{MAX_SECONDS:g} s, first "
            f"at row {i}: {t[i]!r}; expected seconds"
        )
    return np.round(t * NS).astype(np.int64)


def _numeric_lines(path: Path, ncols: int, what: str) -> tuple[list[list[str]], list[int]]:
    """Split the data lines of a text file (``#`` comments and blank lines skipped)."""
    if not path.is_file():
        raise InputError(f"{what} file {path} not found")
    rows, linenos = [], []
    for i, line in enumerate(path.read_text().splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.replace(",", " ").split()
        if len(parts) != ncols:
            raise InputError(
                f"{path}:{i}: {what} line has {len(parts)} values, expected {ncols}: {s[:80]!r}"
            )
        rows.append(parts)
        linenos.append(i)
    if not rows:
        raise InputError(f"{what} file {path} holds no data lines (empty, or only comments)")
    return rows, linenos


def _floats(path: Path, rows: list[list[str]], linenos: list[int], what: str) -> np.ndarray:
    try:
        return np.asarray(rows, dtype=float).reshape(len(rows), -1)
    except ValueError:
        for parts, i in zip(rows, linenos, strict=True):
            try:
                [float(x) for x in parts]
            except ValueError:
                raise InputError(
                    f"{path}:{i}: {what} line has a value that is not a number: {' '.join(parts)[:80]!r}"
                ) from None
        raise


def read_tum(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """A TUM trajectory: ``timestamp tx ty tz qx qy qz qw`` a line (seconds), ``#`` comments."""
    path = Path(path)
    rows, linenos = _numeric_lines(path, 8, "TUM pose")
    vals = _floats(path, rows, linenos, "TUM pose")
    stamps = []
    for parts, i in zip(rows, linenos, strict=True):
        try:
            stamps.append(seconds_to_ns(parts[0]))
        except ValueError:
            raise InputError(f"{path}:{i}: TUM timestamp {parts[0]!r} is not a number") from None
    return (
        np.asarray(stamps, np.int64),
        vals[:, 1:4],
        vals[:, 4:8],
        {"file": str(path), "lines": len(rows)},
    )


def read_kitti(
    path: str | Path, times_path: str | Path, time_offset_ns: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """KITTI poses (12 numbers a line: the 3x4 row-major ``T_world_frame``) with a times file (s)."""
    path, times_path = Path(path), Path(times_path)
    rows, linenos = _numeric_lines(path, 12, "KITTI pose")
    vals = _floats(path, rows, linenos, "KITTI pose")
    trows, tlines = _numeric_lines(times_path, 1, "KITTI times")
    if len(trows) != len(rows):
        raise InputError(
            f"KITTI: {path} has {len(rows)} poses but {times_path} has {len(trows)} times"
        )
    stamps = []
    for (t,), i in zip(trows, tlines, strict=True):
        try:
            stamps.append(seconds_to_ns(t) + int(time_offset_ns))
        except ValueError:
            raise InputError(f"{times_path}:{i}: KITTI time {t!r} is not a number") from None
    bad = ~np.isfinite(vals).all(1)
    if bad.any():
        i = int(np.argmax(bad))
        raise InputError(
            f"{path}:{linenos[i]}: KITTI pose line has a NaN or inf value; expected 12 numbers"
        )
    M = vals.reshape(-1, 3, 4)
    R = M[:, :, :3]
    # project onto the nearest rotation (KITTI's text has 7 digits): SVD, no hand-made orthogonalising
    u, _, vt = np.linalg.svd(R)
    d = np.sign(np.linalg.det(u @ vt))
    u[:, :, 2] *= d[:, None]
    quat = Rotation.from_matrix(u @ vt).as_quat()
    return (
        np.asarray(stamps, np.int64),
        M[:, :, 3].copy(),
        quat,
        {"file": str(path), "times_file": str(times_path), "lines": len(rows)},
    )


def read_lio_sam_pcd(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """LIO-SAM ``transformations.pcd``: key-frame poses of its LiDAR frame, R = Rz(yaw) Ry(pitch) Rx(roll)."""
    path = Path(path)
    d = read_pcd(path)
    missing = [f for f in LIO_SAM_FIELDS if f not in d]
    if missing:
        raise InputError(
            f"{path}: not a LIO-SAM transformations.pcd; lacks field(s) {', '.join(missing)} (has {', '.join(d)})"
        )
    if d["time"].dtype != np.float64:
        raise InputError(
            f"{path}: LIO-SAM field 'time' is {d['time'].dtype} (SIZE {d['time'].dtype.itemsize}); "
            "expected float64 (TYPE F, SIZE 8): a 4-byte time cannot hold epoch seconds"
        )
    rpy = np.stack([d["roll"], d["pitch"], d["yaw"]], 1).astype(float)
    if not np.isfinite(rpy).all():
        i = int(np.argmax(~np.isfinite(rpy).all(1)))
        raise InputError(f"{path}: key frame {i} has a NaN or inf roll/pitch/yaw")
    quat = Rotation.from_euler("xyz", rpy).as_quat()
    pos = np.stack([d["x"], d["y"], d["z"]], 1).astype(float)
    stamps = seconds_array_to_ns(d["time"], f"{path}: LIO-SAM field 'time'")
    return stamps, pos, quat, {"file": str(path), "key_frames": len(stamps)}


# --- interpolation ----------------------------------------------------------------------------


class PoseInterpolator:
    """Interpolate ``T_odom_base`` at arbitrary times: position linear, rotation by Slerp.

    Args:
        stamps_ns: (N,) strictly increasing int64 stamps.
        pos: (N, 3) positions.
        quat_xyzw: (N, 4) quaternions x y z w.
        max_gap_ns: the longest interval between two poses that may be interpolated across;
            None for no limit.
    """

    def __init__(self, stamps_ns, pos, quat_xyzw, max_gap_ns: int | None = None) -> None:
        self.stamps = np.asarray(stamps_ns, np.int64).ravel()
        self.pos = np.asarray(pos, float).reshape(-1, 3)
        quat = np.asarray(quat_xyzw, float).reshape(-1, 4)
        if not len(self.stamps):
            raise InputError("PoseInterpolator: no poses")
        if not (len(self.stamps) == len(self.pos) == len(quat)):
            raise InputError(
                f"PoseInterpolator: {len(self.stamps)} stamps, {len(self.pos)} positions, {len(quat)} quaternions"
            )
        if (np.diff(self.stamps) <= 0).any():
            i = int(np.argmax(np.diff(self.stamps) <= 0))
            raise InputError(
                f"PoseInterpolator: stamps must increase strictly; stamp {i + 1} ({self.stamps[i + 1]}) follows {self.stamps[i]}"
            )
        self.rot = Rotation.from_quat(quat)
        self.max_gap_ns = None if max_gap_ns is None else int(max_gap_ns)
        self._t0 = int(self.stamps[0])
        rel = (self.stamps - self._t0).astype(np.float64)
        self._slerp = Slerp(rel, self.rot) if len(self.stamps) > 1 else None

    @classmethod
    def from_table(cls, table: PoseTable, max_gap_ns: int | None = None) -> PoseInterpolator:
        return cls(table.stamp_ns, table.pos, table.quat, max_gap_ns)

    @classmethod
    def from_parquet(cls, path: str | Path, max_gap_ns: int | None = None) -> PoseInterpolator:
        """From ``poses.parquet`` (or the folder holding it)."""
        return cls.from_table(load_poses(path), max_gap_ns)

    @property
    def time_range(self) -> tuple[int, int]:
        return int(self.stamps[0]), int(self.stamps[-1])

    def valid(self, t_ns) -> np.ndarray:
        """Which query times lie inside the coverage and not inside a gap longer than max_gap."""
        t = np.asarray(t_ns, np.int64)
        inside = (t >= self.stamps[0]) & (t <= self.stamps[-1])
        if self.max_gap_ns is None or len(self.stamps) == 1:
            return inside if len(self.stamps) > 1 else t == self.stamps[0]
        i = np.clip(np.searchsorted(self.stamps, t, side="right") - 1, 0, len(self.stamps) - 2)
        gap = self.stamps[i + 1] - self.stamps[i]
        on_sample = (t == self.stamps[i]) | (t == self.stamps[i + 1])
        return inside & ((gap <= self.max_gap_ns) | on_sample)

    def interpolate(self, t_ns, return_valid: bool = False):
        """``T_odom_base`` (..., 4, 4) at times ``t_ns`` (int64 ns, any shape).

        Args:
            return_valid: if True return ``(T, valid)`` with NaN matrices where a time is outside
                the coverage or inside a gap longer than max_gap, instead of raising.

        Raises:
            InputError: (when ``return_valid`` is False) a query time is not covered; the message
                gives the queried and the covered ranges.
        """
        t = np.asarray(t_ns, np.int64)
        shape = t.shape
        t = t.ravel()
        ok = self.valid(t)
        if not return_valid and not ok.all():
            raise InputError(self._coverage_message(t, ok))
        tc = np.clip(t, self.stamps[0], self.stamps[-1])
        if self._slerp is None:
            T = np.broadcast_to(
                from_pos_quat(self.pos[0], self.rot[0].as_quat()), (len(t), 4, 4)
            ).copy()
        else:
            i = np.clip(np.searchsorted(self.stamps, tc, side="right") - 1, 0, len(self.stamps) - 2)
            span = (self.stamps[i + 1] - self.stamps[i]).astype(np.float64)
            alpha = ((tc - self.stamps[i]).astype(np.float64) / span)[:, None]
            pos = self.pos[i] + alpha * (self.pos[i + 1] - self.pos[i])
            rot = self._slerp((tc - self._t0).astype(np.float64))
            T = make_transform(rot, pos)
        T[~ok] = np.nan
        T = T.reshape(*shape, 4, 4)
        return (T, ok.reshape(shape)) if return_valid else T

    def _coverage_message(self, t: np.ndarray, ok: np.ndarray) -> str:
        bad = t[~ok]
        outside = (bad < self.stamps[0]) | (bad > self.stamps[-1])
        msg = f"poses cover {fmt_range(*self.time_range)}; {len(bad)} of {len(t)} query time(s) in {fmt_range(bad.min(), bad.max())} "
        if outside.any():
            return msg + f"are not covered ({int(outside.sum())} outside the pose range)"
        i = int(np.searchsorted(self.stamps, bad[0], side="right") - 1)
        return msg + (
            f"fall in gaps longer than max_gap {self.max_gap_ns / NS:.3f} s "
            f"(first gap {fmt_range(self.stamps[i], self.stamps[i + 1])})"
        )


# --- report -----------------------------------------------------------------------------------


SMOOTH_BLOCK = 1_000_000
"""``smooth_poses`` fits at most this many (pose, neighbour) pairs at a time (~100 MB)."""


def _local_quadratic(
    t: np.ndarray, t_rows: np.ndarray, y: np.ndarray, lo: np.ndarray, hi: np.ndarray
) -> np.ndarray:
    """Per row i (a sample at time ``t_rows[i]``), the value at that time of the least-squares
    quadratic in time through the samples ``lo[i]:hi[i]`` of ``t`` (``y`` (N, M, C): sample j's
    value as seen from row i, j = lo[i] + m; padding beyond hi[i] is ignored). Rows with fewer
    than 3 samples give 0 (no change)."""
    n, m = y.shape[:2]
    j = lo[:, None] + np.arange(m)[None]
    w = (j < hi[:, None]).astype(np.float64)
    dt = (t[np.minimum(j, len(t) - 1)] - t_rows[:, None]) * w  # s, 0 on padding
    A = np.stack([np.ones_like(dt), dt, dt * dt], -1) * w[..., None]  # (N, M, 3)
    G = np.einsum("nma,nmb->nab", A, A)
    rhs = np.einsum("nma,nmc->nac", A, y)
    ok = (hi - lo >= 3) & (np.abs(np.linalg.det(G)) > 1e-18)
    out = np.zeros((n, y.shape[2]))
    if ok.any():
        out[ok] = np.linalg.solve(G[ok], rhs[ok])[:, 0, :]
    return out


def smooth_poses(
    table: PoseTable, window_s: float, gap_ns: int
) -> tuple[PoseTable, dict[str, Any]]:
    """The poses with their jitter smoothed: each pose replaced by the value at its time of a
    least-squares quadratic in time through the poses within ``window_s / 2`` of it (position;
    rotation as rotation vectors relative to the pose, so the fit is on SO(3)); a gap longer than
    ``gap_ns`` ends a stretch, and no fit reaches across it. A quadratic over a short window keeps
    a vehicle's motion (speed, turning, and pitch over terrain slower than the window) and
    averages the odometry's pose-to-pose noise. Returns the table and a report of what moved."""
    n = len(table)
    info: dict[str, Any] = {"window_s": float(window_s)}
    if window_s <= 0 or n < 3:
        return table, {**info, "applied": False}
    st = np.asarray(table.stamp_ns, np.int64)
    t = (st - st[0]) / NS
    segment = np.concatenate([[0], np.cumsum(np.diff(st) > gap_ns)])
    key = segment * (t[-1] + 2 * window_s + 1) + t  # times made increasing across stretches
    half = window_s / 2
    lo = np.searchsorted(key, key - half - 1e-9, "left")
    hi = np.searchsorted(key, key + half + 1e-9, "right")
    m = int((hi - lo).max())
    pos = np.asarray(table.pos, np.float64)
    R = Rotation.from_quat(table.quat)
    d_pos, d_rot = np.zeros((n, 3)), np.zeros((n, 3))
    block = max(1, SMOOTH_BLOCK // m)  # IMU-rate odometry holds hundreds of poses a window
    for a in range(0, n, block):
        rows = np.arange(a, min(n, a + block))
        j = np.minimum(lo[rows, None] + np.arange(m)[None], n - 1)
        span = (t, t[rows])
        d_pos[rows] = _local_quadratic(*span, pos[j] - pos[rows, None], lo[rows], hi[rows])
        rel = (R[np.repeat(rows, m)].inv() * R[j.ravel()]).as_rotvec().reshape(len(rows), m, 3)
        d_rot[rows] = _local_quadratic(*span, rel, lo[rows], hi[rows])
    new_pos = pos + d_pos
    new_quat = (R * Rotation.from_rotvec(d_rot)).as_quat()
    moved = np.linalg.norm(d_pos, axis=1)
    turned = np.degrees(np.linalg.norm(d_rot, axis=1))
    info.update(
        applied=True,
        position_change_rms_m=float(np.sqrt(np.mean(moved**2))),
        position_change_max_m=float(moved.max()),
        rotation_change_rms_deg=float(np.sqrt(np.mean(turned**2))),
        rotation_change_max_deg=float(turned.max()),
    )
    return PoseTable(st, new_pos, new_quat, list(table.warnings)), info


def pose_report(table: PoseTable, gap_threshold_ns: int, source: dict[str, Any]) -> dict[str, Any]:
    """Count, rate, time range, gaps longer than the threshold and warnings of a pose table."""
    st = table.stamp_ns
    d = np.diff(st)
    gaps = np.nonzero(d > gap_threshold_ns)[0]
    rate = float(NS / np.median(d)) if len(d) else 0.0
    return {
        "source": source,
        "count": int(len(st)),
        "rate_hz": rate,
        "time_range_ns": [int(st[0]), int(st[-1])],
        "duration_s": float((st[-1] - st[0]) / NS),
        "gap_threshold_s": gap_threshold_ns / NS,
        "gaps": [
            {"start_ns": int(st[i]), "end_ns": int(st[i + 1]), "length_s": float(d[i] / NS)}
            for i in gaps[:100]
        ],
        "gap_count": int(len(gaps)),
        "max_gap_s": float(d.max() / NS) if len(d) else 0.0,
        "path_length_m": float(np.linalg.norm(np.diff(table.pos, axis=0), axis=1).sum()),
        "warnings": list(table.warnings),
    }
