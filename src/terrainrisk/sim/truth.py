"""Ground truth of the wheel trajectory: true contact points, their visibility, the visible mask.

Contacts (``contacts.parquet``): for camera frame time t, step k (0 .. horizon/step), projected
wheel and side (0 = inner, toward the vehicle's centre line; 1 = outer), the contact point of time
t + k*step in odom; ``visible``: the segment from the camera to the point (lifted by
``simulate.visibility_lift_m``) meets neither the world nor the hood; ``in_image``: in front of
the camera and projecting inside the image.
The mask: pixels whose first hit is terrain within tyre_width/2 (horizontally, and within 0.3 m in
height) of a projected wheel's contact-centre path over [t, t + horizon], outside the hood polygon.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from terrainrisk.core.camera import CameraModel
from terrainrisk.core.geometry import invert, transform_points
from terrainrisk.sim.motion import Trajectory, contact_points_base
from terrainrisk.sim.render import Vehicle
from terrainrisk.sim.world import World


def wheel_paths(
    traj: Trajectory, contacts_base: np.ndarray, t_ns: int, horizon_s: float, dt: float
) -> np.ndarray:
    """(wheels, sides, K, 3) contact points in odom at t, t+dt, ..., t+horizon."""
    k = np.arange(int(round(horizon_s / dt)) + 1)
    T = traj.pose_at(t_ns + np.round(k * dt * 1e9).astype(np.int64))  # (K, 4, 4)
    return np.einsum("kij,wsj->wski", T[:, :3, :3], contacts_base) + T[None, None, :, :3, 3]


def _path_cells(xy: np.ndarray, radius: float, paths_xy: np.ndarray) -> tuple[np.ndarray, float]:
    """Each point's (N, 2) grid cell as floats (NaN stays NaN) and the cell's edge: a little over
    ``radius``, so that two points closer than the radius are at most one cell apart in each
    axis, also after the division's rounding (in float64: at any coordinate a drive reaches);
    and no less than 1/1024 of the paths' extent, so that a path's grid stays small whatever the
    tyre's width."""
    extent = float(np.ptp(paths_xy.reshape(-1, 2), axis=0).max()) if paths_xy.size else 0.0
    cell = max(radius * 1.01, extent / 1024)
    with np.errstate(invalid="ignore"):
        return np.floor(np.asarray(xy, np.float64) / cell), cell


def _near_path(cells: np.ndarray, path_xy: np.ndarray, cell: float) -> np.ndarray:
    """Which points (their ``_path_cells``) may lie within the radius of a path point: those on
    or next to a cell the path passes. A superset of the points within the radius, so that the
    exact test after it (a tree query) sees ~a tenth of the points it saw over the path's
    bounding box: the mask of a default camera frame in 7.6-8.1 against 24-27 ms."""
    path_ij = np.floor(np.asarray(path_xy, np.float64) / cell).astype(np.int64)
    lo = path_ij.min(0) - 1
    shape = path_ij.max(0) - lo + 2
    grid = np.zeros(tuple(shape), bool)
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            grid[path_ij[:, 0] - lo[0] + di, path_ij[:, 1] - lo[1] + dj] = True
    ij = cells - lo
    inside = np.flatnonzero(
        (ij[:, 0] >= 0) & (ij[:, 0] < shape[0]) & (ij[:, 1] >= 0) & (ij[:, 1] < shape[1])
    )
    k = ij[inside].astype(np.int64)
    return inside[grid[k[:, 0], k[:, 1]]]


def trajectory_mask(points: np.ndarray, geom: np.ndarray, centre_paths: np.ndarray, tyre_width: float,
                    hood_mask: np.ndarray) -> np.ndarray:  # fmt: skip
    """uint8 0/255 mask of terrain pixels inside the swept tyre footprints (see module doc)."""
    H, W = geom.shape
    out = np.zeros(H * W, bool)
    ter = np.flatnonzero(geom.reshape(-1) == 0)
    p = points.reshape(-1, 3)[ter]
    cells, cell = _path_cells(p[:, :2], tyre_width / 2, centre_paths[..., :2])
    for path in centre_paths:  # one per wheel
        near = _near_path(cells, path[:, :2], cell)
        if not len(near):
            continue
        d, j = cKDTree(path[:, :2]).query(p[near, :2], distance_upper_bound=tyre_width / 2)
        ok = np.isfinite(d)
        jj = np.minimum(j, len(path) - 1)
        ok &= np.abs(p[near, 2] - path[jj, 2]) < 0.3
        out[ter[near[ok]]] = True
    out = out.reshape(H, W) & (hood_mask == 0)
    return (out * 255).astype(np.uint8)


def contacts_for_frame(traj: Trajectory, world: World, vehicle: Vehicle, cam: CameraModel, T_base_cam: np.ndarray,
                       wheels: list[str], vehicle_cfg, t_ns: int, horizon_s: float, step_s: float,
                       lift: float) -> dict[str, np.ndarray]:  # fmt: skip
    """Rows of contacts.parquet for one camera frame (columns as in the module doc)."""
    cb = contact_points_base(vehicle_cfg, wheels)
    P = wheel_paths(traj, cb, t_ns, horizon_s, step_s)  # (w, s, K, 3)
    nw, ns, K, _ = P.shape
    pts = P.reshape(-1, 3)
    T_wb = traj.pose_at(t_ns)[0]
    T_wc = T_wb @ T_base_cam
    o = T_wc[:3, 3]
    target = pts + [0.0, 0.0, lift]
    vec = target - o
    dist = np.linalg.norm(vec, axis=1)
    dirs = vec / dist[:, None]
    # tfar differs per ray: cast and compare the first hit with the distance
    hits = world.cast(np.broadcast_to(o, dirs.shape), dirs)
    blocked = hits["t"] < dist - 0.02
    T_bw = invert(T_wb)
    ob = np.broadcast_to(T_base_cam[:3, 3], dirs.shape).copy()
    db = dirs @ T_bw[:3, :3].T
    blocked |= vehicle.hood_hit(ob, db) < dist
    pc = transform_points(invert(T_wc), pts)
    front = pc[:, 2] > 0.1
    uv = np.full((len(pts), 2), -1.0)
    if front.any():
        uv[front] = cam.project(pc[front])
    in_image = (
        front & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
    )
    w_idx, s_idx, k_idx = np.meshgrid(np.arange(nw), np.arange(ns), np.arange(K), indexing="ij")
    t_k = t_ns + np.round(k_idx.reshape(-1) * step_s * 1e9).astype(np.int64)
    return {
        "stamp_ns": np.full(len(pts), t_ns, np.int64),
        "k": k_idx.reshape(-1).astype(np.int32),
        "wheel": np.array(wheels, object)[w_idx.reshape(-1)],
        "side": s_idx.reshape(-1).astype(np.int8),
        "t_ns": t_k,
        "x": pts[:, 0],
        "y": pts[:, 1],
        "z": pts[:, 2],
        "visible": ~blocked,
        "in_image": in_image,
    }
