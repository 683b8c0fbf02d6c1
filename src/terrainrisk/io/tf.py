"""The TF tree of a recording: static and dynamic edges, chains composed, lookups with clear errors.

Edges come from ``tf2_msgs/TFMessage`` (and ROS1's older ``tf/tfMessage``) on ``/tf_static`` and
``/tf``. ``TransformTree.lookup_static(target, source)`` gives ``T_target_source`` composed through
the tree (edges walked either way); a missing frame or a broken chain is an ``InputError`` that
lists the frames the bag has. Time-varying chains (e.g. odom -> base_link) are composed in
``poses.tf_chain_poses``.

``transforms.yaml`` (written by ``extract``; read with ``load_transforms``)::

    base_frame: base_link
    camera: {frame: camera_front_optical, T_base_frame: 4x4 nested lists}
    lidars: {<lidar_id>: {frame: ..., T_base_frame: 4x4}}
    pose_frame: {frame: velodyne_front, T_base_frame: 4x4}   # frame the odometry gives the pose of
    static_frames: {<frame>: 4x4}   # every frame reachable from base_frame through static edges

``T_base_frame`` maps points of that frame into ``base_frame``.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from terrainrisk.core.errors import InputError
from terrainrisk.core.geometry import from_pos_quat, invert

TF_TYPES = ("tf2_msgs/msg/TFMessage", "tf/msg/tfMessage")


def norm_frame(name: str) -> str:
    """Frame ids without the leading slash that ROS1 tf used to allow."""
    return str(name).lstrip("/")


def _transform_matrix(tr) -> np.ndarray:
    t, q = tr.translation, tr.rotation
    quat = np.array([q.x, q.y, q.z, q.w], float)
    n = np.linalg.norm(quat)
    if not np.isfinite(n) or n == 0:
        raise InputError(f"TF transform has an invalid rotation quaternion {quat.tolist()}")
    return from_pos_quat(np.array([t.x, t.y, t.z], float), quat / n)


@dataclass
class DynamicEdge:
    """Samples of one time-varying edge parent -> child."""

    stamps: list[int] = field(default_factory=list)
    pos: list[tuple[float, float, float]] = field(default_factory=list)
    quat: list[tuple[float, float, float, float]] = field(default_factory=list)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Stamps (N,), positions (N, 3), quaternions xyzw (N, 4), sorted by stamp."""
        st = np.asarray(self.stamps, np.int64)
        order = np.argsort(st, kind="stable")
        return (
            st[order],
            np.asarray(self.pos, float).reshape(-1, 3)[order],
            np.asarray(self.quat, float).reshape(-1, 4)[order],
        )


class TransformTree:
    """Static edges (4x4 ``T_parent_child``) and dynamic edges (timed samples) of a TF tree."""

    def __init__(self) -> None:
        self.static: dict[tuple[str, str], np.ndarray] = {}
        self.dynamic: dict[tuple[str, str], DynamicEdge] = {}

    # --- filling ------------------------------------------------------------------------------
    def add_static(self, parent: str, child: str, T_parent_child: np.ndarray) -> None:
        self.static[(norm_frame(parent), norm_frame(child))] = np.asarray(T_parent_child, float)

    def add_message(self, msg, static: bool) -> None:
        """Add every TransformStamped of a TFMessage (static edges: the latest value wins)."""
        for ts in msg.transforms:
            parent, child = norm_frame(ts.header.frame_id), norm_frame(ts.child_frame_id)
            if static:
                self.static[(parent, child)] = _transform_matrix(ts.transform)
            else:
                e = self.dynamic.setdefault((parent, child), DynamicEdge())
                st = ts.header.stamp
                t, q = ts.transform.translation, ts.transform.rotation
                e.stamps.append(int(st.sec) * 1_000_000_000 + int(st.nanosec))
                e.pos.append((t.x, t.y, t.z))
                e.quat.append((q.x, q.y, q.z, q.w))

    def dynamic_as_static(self) -> None:
        """Treat the first sample of each dynamic edge as static (bags that publish mounts on /tf)."""
        for key, e in self.dynamic.items():
            if key not in self.static and e.stamps:
                st, pos, quat = e.arrays()
                self.static[key] = from_pos_quat(pos[0], quat[0] / np.linalg.norm(quat[0]))

    # --- queries ------------------------------------------------------------------------------
    @property
    def frames(self) -> list[str]:
        names = {f for k in (*self.static, *self.dynamic) for f in k}
        return sorted(names)

    def describe(self) -> str:
        if not self.static and not self.dynamic:
            return "no transforms at all"
        parts = []
        if self.static:
            parts.append("static edges " + ", ".join(f"{p}->{c}" for p, c in sorted(self.static)))
        if self.dynamic:
            parts.append("dynamic edges " + ", ".join(f"{p}->{c}" for p, c in sorted(self.dynamic)))
        return "; ".join(parts)

    def path(
        self, target: str, source: str, static_only: bool = True
    ) -> list[tuple[str, str, bool]]:
        """Edges from ``target`` to ``source``: ``(parent, child, forward)``.

        ``forward`` is True where the walk goes parent -> child (multiply by ``T_parent_child``),
        False where it goes child -> parent (multiply by its inverse).

        Raises:
            InputError: a frame is unknown or no chain links the two (lists the frames and edges).
        """
        target, source = norm_frame(target), norm_frame(source)
        edges = list(self.static) + (
            [] if static_only else [k for k in self.dynamic if k not in self.static]
        )
        adj: dict[str, list[tuple[str, str, str, bool]]] = {}
        for p, c in edges:
            adj.setdefault(p, []).append((c, p, c, True))
            adj.setdefault(c, []).append((p, p, c, False))
        if target == source:
            return []
        kind = "static " if static_only else ""
        for f in (target, source):
            if f not in adj:
                raise InputError(
                    f"TF: frame '{f}' is not in the bag's {kind}transforms; frames: {', '.join(self.frames) or '(none)'} ({self.describe()})"
                )
        prev: dict[str, tuple[str, tuple[str, str, bool]]] = {}
        seen, queue = {target}, deque([target])
        while queue:
            f = queue.popleft()
            for nxt, p, c, fwd in adj[f]:
                if nxt not in seen:
                    seen.add(nxt)
                    prev[nxt] = (f, (p, c, fwd))
                    queue.append(nxt)
        if source not in seen:
            raise InputError(
                f"TF: no {kind}chain links '{target}' to '{source}'; frames: {', '.join(self.frames)} ({self.describe()})"
            )
        out, f = [], source
        while f != target:
            f, edge = prev[f]
            out.append(edge)
        return out[::-1]

    def lookup_static(self, target: str, source: str) -> np.ndarray:
        """``T_target_source`` (4x4) composed through static edges."""
        T = np.eye(4)
        for p, c, fwd in self.path(target, source, static_only=True):
            E = self.static[(p, c)]
            T = T @ (E if fwd else invert(E))
        return T

    def reachable_static(self, root: str) -> list[str]:
        """Frames linked to ``root`` by static edges (root included when it is in the tree)."""
        root = norm_frame(root)
        adj: dict[str, set[str]] = {}
        for p, c in self.static:
            adj.setdefault(p, set()).add(c)
            adj.setdefault(c, set()).add(p)
        if root not in adj:
            return []
        seen, queue = {root}, deque([root])
        while queue:
            for n in adj[queue.popleft()]:
                if n not in seen:
                    seen.add(n)
                    queue.append(n)
        return sorted(seen)


def tree_from_bag(bag, static_topic: str | None, dynamic_topic: str | None = None) -> TransformTree:
    """Read ``/tf_static`` (required when given) and optionally ``/tf`` of an open ``bags.Bag``."""
    tree = TransformTree()
    conns = []
    static_ids: set[int] = set()
    if static_topic:
        sc = bag.require_topic(static_topic, TF_TYPES, "static TF topic")
        static_ids = {id(c) for c in sc}
        conns += sc
    if dynamic_topic and bag.has_topic(dynamic_topic):
        conns += bag.require_topic(dynamic_topic, TF_TYPES, "TF topic")
    for conn, _, msg in bag.messages(conns):
        tree.add_message(msg, static=id(conn) in static_ids)
    return tree


# --- transforms.yaml --------------------------------------------------------------------------


def _mat(T: np.ndarray) -> list[list[float]]:
    return [[float(v) for v in row] for row in np.asarray(T, float)]


def save_transforms(path: str | Path, data: dict[str, Any]) -> None:
    """Write the extrinsics dict (4x4 arrays become nested lists)."""

    def conv(x):
        if isinstance(x, np.ndarray):
            return _mat(x)
        if isinstance(x, dict):
            return {k: conv(v) for k, v in x.items()}
        return x

    Path(path).write_text(yaml.safe_dump(conv(data), sort_keys=False, default_flow_style=None))


def load_transforms(path: str | Path) -> dict[str, Any]:
    """Read ``transforms.yaml``; every ``T_base_frame`` (and ``static_frames`` value) as a (4, 4) array.

    Raises:
        InputError: the file is missing or lacks ``base_frame``/``camera``/``lidars``.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"transforms file {path} not found (written by the extract stage)")
    data = yaml.safe_load(path.read_text()) or {}
    missing = [k for k in ("base_frame", "camera", "lidars") if k not in data]
    if missing:
        raise InputError(f"transforms file {path} lacks {', '.join(missing)}")

    def arr(entry: dict, name: str) -> dict:
        T = np.asarray(entry.get("T_base_frame"), float)
        if T.shape != (4, 4):
            raise InputError(
                f"transforms file {path}: {name}.T_base_frame must be 4x4, got shape {T.shape}"
            )
        return {**entry, "T_base_frame": T}

    out = dict(data)
    out["camera"] = arr(data["camera"], "camera")
    out["lidars"] = {k: arr(v, f"lidars.{k}") for k, v in (data["lidars"] or {}).items()}
    if data.get("pose_frame"):
        out["pose_frame"] = arr(data["pose_frame"], "pose_frame")
    out["static_frames"] = {
        k: np.asarray(v, float) for k, v in (data.get("static_frames") or {}).items()
    }
    return out
