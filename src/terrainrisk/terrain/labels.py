"""Self-supervised labels: the vehicle's future wheel contact lines projected into each image.

For the image at time t the contact points of t, t + step, ..., t + horizon are mapped into the
camera frame of time t (``T_cam_base · T_odom_base(t)^-1 · T_odom_base(t+k) · p``), tested for
occlusion against the frame's cloud (``occlusion.py``), and consecutive contact lines of each wheel
are joined into quadrilaterals that are clipped at a near plane, projected with the camera's
distortion (OpenCV) and filled. A quadrilateral is drawn only where its four corners are visible,
so occluded stretches leave gaps (the paper's Figure 4).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import cv2
import numpy as np

from terrainrisk.core.camera import CameraModel
from terrainrisk.core.config import check_range
from terrainrisk.core.errors import ConfigError
from terrainrisk.core.geometry import invert
from terrainrisk.terrain import occlusion
from terrainrisk.terrain.clouds import OBSTACLE
from terrainrisk.terrain.lidar_view import FREE_RULES, RangeImage, free_space, lidar_verdicts
from terrainrisk.terrain.occlusion import (
    METHODS,
    OCCLUSION_TESTS,
    occluded_points,
    raycast_occluded,
    run_positions,
)


@dataclass
class LabelOptions:
    """How one frame is labelled; the fields are the ``labels`` params keys of the same name
    (``LabelsConfig`` extends them with the stage's own keys)."""

    horizon_s: float | None = 4.0
    """how far ahead the trajectory is projected, in time (s); the paper's tau. null: no time
    limit (then horizon_m must be set)"""
    horizon_m: float | None = None
    """how far ahead the trajectory is projected, in distance travelled (m); null: no distance
    limit. With both set the trajectory ends at whichever limit comes first: a slow robot or a
    car in traffic wants a distance (e.g. 15 m) and horizon_s null"""
    step_s: float = 0.1
    """spacing of the contact lines (s); the paper samples at 10 Hz"""
    occlusion: str = "combined"
    """the occlusion test: combined (the default: voxel with whole voxels, less the ray samples
    the LiDAR scans of the window saw through, by lidar_free; keys ray_voxel, ray_ground_cell,
    ray_end_margin, lidar_*), spherical (the paper's: a cloud point near the ray and closer by the fraction rho;
    keys rho, gate_deg, gate_below_deg, method, cell_deg), voxel (the segment from the camera to
    the point cast through the frame cloud's obstacle voxels and ground height map; keys ray_*)
    or lidar_range (the range images of the LiDAR scans nearest the frame, each in its own
    frame: hidden when more scans' rays just above the point ended before it than went on; key
    lidar_margin)"""
    rho: float = 0.25
    """a contact point is occluded when (p_r - o_r) / p_r > rho"""
    gate_deg: float = 0.25
    """angular gate (deg): cloud points farther than this from a contact point's ray are ignored"""
    gate_below_deg: float | None = 0.0
    """cut of the gate below the ray (deg): points lower than this under a contact point's ray do
    not hide it (the ray passes over them, e.g. a crest's near face); null = a round gate"""
    occlusion_lift: float = 0.06
    """the occlusion test looks at each contact point raised by this much (m): visible when the
    tyre just above it is, so a rut or a stone a few cm high does not cut the trajectory"""
    method: str = "range_image"
    """occlusion search: range_image (fast) or kdtree (exact)"""
    cell_deg: float = 0.25
    """cell of the spherical range image (deg)"""
    ray_voxel: float = 0.15
    """occlusion voxel: edge of the obstacle voxels (m); rays are sampled every half of it"""
    ray_radius: float | None = 0.1
    """occlusion voxel: a ray sample in an occupied voxel is blocked within this distance (m) of
    the mean of the voxel's points; null: anywhere in the voxel"""
    ray_ground_cell: float = 0.25
    """occlusion voxel: cell of the ground height map (m)"""
    ray_end_margin: float = 0.15
    """occlusion voxel: the last metres of a ray before the contact point are not tested"""
    lidar_margin: float = 0.1
    """lidar_range, combined: a LiDAR return is nearer or farther than a point by more than this
    (m): range noise, odometry drift between the scan and the frame, the point's lift (combined
    with the vote: 0.05-0.2 swept, 0.1 best on the worst site, meadow)"""
    lidar_free: str = "vote"
    """combined: which blocked ray samples the LiDARs saw through (``lidar_view.free_space``):
    vote (each scan's ray nearest the sample votes where it passes within ``ray_voxel`` of it,
    empty when it returned beyond the sample, occupied when at it, within ``lidar_margin``; free
    when empty outnumbers occupied) or all_rays (the four rays around the sample all returned
    beyond it in some scan: the rule before issue 17's vote)"""
    lidar_before_s: float = 0.5
    """combined: the scans stamped from this long before the frame (s) ..."""
    lidar_after_s: float = 2.0
    """combined: ... to this long after it are looked through (s; each LiDAR's scan nearest the
    frame always): later scans see the far end of the trajectory from nearer"""
    occluders: str = "all"
    """which cloud points may occlude: all, or obstacles (ground then never hides the trail)"""
    near_plane: float = 0.5
    """quadrilaterals are clipped at this depth in front of the camera (m)"""

    def lidar_window(self) -> tuple[float, float]:
        """Seconds before and after a frame whose LiDAR scans the occlusion test reads:
        ``lidar_range`` the views nearest the camera's, ``combined`` free space seen from
        anywhere in ``lidar_before_s`` / ``lidar_after_s``."""
        if self.occlusion == "lidar_range":
            return 0.0, 0.0
        return self.lidar_before_s, self.lidar_after_s

    def validate(self) -> None:
        if self.horizon_s is None and self.horizon_m is None:
            raise ConfigError(
                "params 'labels.horizon_s/horizon_m': both are null; set a time horizon (s), a "
                "distance horizon (m) or both"
            )
        if self.step_s <= 0 or (self.horizon_s is not None and self.horizon_s < self.step_s):
            raise ConfigError(
                f"params 'labels.horizon_s/step_s' must satisfy 0 < step <= horizon, got {self.horizon_s}, {self.step_s}"
            )
        if not 0 < self.rho < 1:
            raise ConfigError(f"params 'labels.rho' must lie in (0, 1), got {self.rho}")
        if self.occlusion not in OCCLUSION_TESTS:
            raise ConfigError(
                f"params 'labels.occlusion' is '{self.occlusion}'; expected one of "
                f"{', '.join(OCCLUSION_TESTS)}"
            )
        if self.method not in METHODS:
            raise ConfigError(
                f"params 'labels.method' is '{self.method}'; expected one of {', '.join(METHODS)}"
            )
        if self.occluders not in ("all", "obstacles"):
            raise ConfigError(
                f"params 'labels.occluders' is '{self.occluders}'; expected all or obstacles"
            )
        if self.horizon_s is not None:
            check_range("labels.horizon_s", self.horizon_s, 0, 60, lo_open=True)
        if self.horizon_m is not None:
            check_range("labels.horizon_m", self.horizon_m, 0, 1000, lo_open=True)
        check_range("labels.gate_deg", self.gate_deg, 0, 10, lo_open=True)
        if self.gate_below_deg is not None:
            check_range("labels.gate_below_deg", self.gate_below_deg, 0, 10)
        check_range("labels.occlusion_lift", self.occlusion_lift, 0, 2)
        check_range("labels.cell_deg", self.cell_deg, 0, 10, lo_open=True)
        check_range("labels.near_plane", self.near_plane, 0, 100, lo_open=True)
        check_range("labels.ray_voxel", self.ray_voxel, 0, 5, lo_open=True)
        if self.ray_radius is not None:
            check_range("labels.ray_radius", self.ray_radius, 0, 5, lo_open=True)
        check_range("labels.ray_ground_cell", self.ray_ground_cell, 0, 5, lo_open=True)
        check_range("labels.ray_end_margin", self.ray_end_margin, 0, 5)
        check_range("labels.lidar_margin", self.lidar_margin, 0, 5)
        if self.lidar_free not in FREE_RULES:
            raise ConfigError(
                f"params 'labels.lidar_free' is '{self.lidar_free}'; expected one of "
                f"{', '.join(FREE_RULES)}"
            )
        check_range("labels.lidar_before_s", self.lidar_before_s, 0, 10)
        check_range("labels.lidar_after_s", self.lidar_after_s, 0, 10)

    def occluding(self, xyz: np.ndarray, cls: np.ndarray) -> np.ndarray:
        """The points of a frame cloud that may hide a contact point (``occluders``)."""
        return xyz if self.occluders == "all" else xyz[cls == OBSTACLE]

    def occluding_cls(self, cls: np.ndarray) -> np.ndarray:
        """The classes of the points ``occluding`` keeps, in the same order."""
        return cls if self.occluders == "all" else cls[cls == OBSTACLE]


def horizon_offsets_ns(horizon_s: float, step_s: float) -> np.ndarray:
    """Time offsets (ns) of the contact lines: 0, step, ..., horizon."""
    n = int(round(horizon_s / step_s))
    return (np.arange(n + 1) * step_s * 1e9).round().astype(np.int64)


def future_poses(poses, stamp_ns: int, offsets_ns: np.ndarray) -> np.ndarray:
    """Poses T_odom_base at t + offsets, up to the first time the poses do not cover.

    Returns an empty (0, 4, 4) array when t itself is not covered.
    """
    T, valid = poses.interpolate(stamp_ns + offsets_ns, return_valid=True)
    covered = len(valid) if valid.all() else int(np.argmin(valid))
    return T[:covered]


HORIZON_CHUNK = 100  # steps interpolated at a time when only a distance bounds the horizon


def path_length(T: np.ndarray) -> np.ndarray:
    """Distance travelled (m) along poses (K, 4, 4) from the first: (K,), starting at 0."""
    if len(T) == 0:
        return np.zeros(0)
    steps = np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def trajectory_ahead(
    poses, stamp_ns: int, step_s: float, horizon_s: float | None, horizon_m: float | None
) -> tuple[np.ndarray, bool]:
    """Poses T_odom_base at t, t + step, ... until the vehicle has driven ``horizon_m`` metres or
    ``horizon_s`` seconds have passed (whichever comes first; None: that limit is off), or the
    poses end. Returns the poses (K, 4, 4; empty when t is not covered) and whether a limit was
    reached (False: the poses ended first, the horizon is short)."""
    if horizon_s is not None:
        offsets = horizon_offsets_ns(horizon_s, step_s)
        T = future_poses(poses, stamp_ns, offsets)
        reached = len(T) == len(offsets)
    else:  # distance only: interpolate chunk by chunk until the distance or the poses end
        parts, k0, reached = [], 0, False
        step_ns = step_s * 1e9
        while True:
            k = np.arange(k0, k0 + HORIZON_CHUNK)
            chunk = future_poses(poses, stamp_ns, (k * step_ns).round().astype(np.int64))
            parts.append(chunk)
            done = sum(len(p) for p in parts)
            if len(chunk) < HORIZON_CHUNK or path_length(np.concatenate(parts))[-1] >= horizon_m:
                break
            k0 = done
        T = np.concatenate(parts) if parts else np.zeros((0, 4, 4))
    if horizon_m is not None and len(T):
        far = np.flatnonzero(path_length(T) >= horizon_m)
        if len(far):
            T, reached = T[: far[0] + 1], True
    return T, reached


def speed_ahead(poses, stamp_ns: int, step_s: float, window_s: float) -> float:
    """Mean speed (m/s) over the ``window_s`` after t (what the poses cover of it, at least one
    step); 0 when not even one step is covered."""
    T = future_poses(poses, stamp_ns, horizon_offsets_ns(window_s, step_s))
    if len(T) < 2:
        return 0.0
    return float(path_length(T)[-1] / ((len(T) - 1) * step_s))


def contacts_in_camera(
    T_cam_base: np.ndarray,
    T_odom_base_t: np.ndarray,
    T_odom_base_future: np.ndarray,
    contacts_base: np.ndarray,
) -> np.ndarray:
    """Contact points (K, W, 2, 3) of the future poses in the camera frame of time t."""
    T_cam_future = T_cam_base @ invert(T_odom_base_t) @ T_odom_base_future  # (K, 4, 4)
    return (
        np.einsum("kij,wsj->kwsi", T_cam_future[:, :3, :3], contacts_base)
        + T_cam_future[:, None, None, :3, 3]
    )


def clip_polygon_near(poly: np.ndarray, near: float) -> np.ndarray:
    """Clip a 3D polygon (V, 3) to the half-space z >= near (Sutherland-Hodgman, one plane)."""
    out = []
    n = len(poly)
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        ina, inb = a[2] >= near, b[2] >= near
        if ina:
            out.append(a)
        if ina != inb:
            t = (near - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.asarray(out).reshape(-1, 3)


def quad_polygons(p_cam: np.ndarray, visible: np.ndarray) -> list[np.ndarray]:
    """3D quadrilaterals between consecutive contact lines whose four corners are visible.

    Args:
        p_cam: (K, W, 2, 3) contact points in the camera frame.
        visible: (K, W, 2) bool.
    """
    ok = visible[:-1, :, 0] & visible[:-1, :, 1] & visible[1:, :, 0] & visible[1:, :, 1]  # (K-1, W)
    k, w = np.nonzero(ok)
    quads = np.stack([p_cam[k, w, 0], p_cam[k, w, 1], p_cam[k + 1, w, 1], p_cam[k + 1, w, 0]], 1)
    return list(quads)


def projected_polygons(
    camera: CameraModel, polygons: list[np.ndarray], near: float
) -> list[np.ndarray]:
    """The polygons (camera frame) clipped at ``near`` and projected to pixels (x, y), pixel
    centres at integers, as stacks (P, V, 2) of polygons with V vertices; vertices held within a
    few image sizes (far-off ones only cost). A polygon with a non-finite vertex is left out: its
    edges would break the fill's pairing of crossings."""
    if not polygons:
        return []
    lim = 4.0 * max(camera.width, camera.height)
    polys = np.stack(polygons) if len({len(p) for p in polygons}) == 1 else None
    if polys is not None and bool((polys[..., 2] >= near).all()):
        # common case: everything in front of the near plane, project in one call
        stacks = [camera.project(polys.reshape(-1, 3)).reshape(len(polys), -1, 2)]
    else:
        by_size: dict[int, list[np.ndarray]] = {}
        for poly in polygons:
            clipped = clip_polygon_near(poly, near)
            if len(clipped) >= 3:
                by_size.setdefault(len(clipped), []).append(clipped)
        stacks = [camera.project(np.concatenate(g)).reshape(len(g), n, 2)
                  for n, g in sorted(by_size.items())]  # fmt: skip
    finite = [uv[np.isfinite(uv).all(axis=(1, 2))] for uv in stacks]
    return [np.clip(uv, -lim, lim) for uv in finite if len(uv)]


def fill_polygons(camera: CameraModel, polygons: list[np.ndarray], near: float) -> np.ndarray:
    """Fill 3D polygons (camera frame) into a uint8 mask (255 inside), clipping at ``near``.

    A pixel is inside when its centre is (even-odd rule; an edge through a centre counts on its
    left and upper side): the truth's and the test sets' pixels are the scene at the pixel's centre
    ray. cv2.fillPoly also sets the pixels the outline only touches, which widened every stripe by
    ~0.16 px per edge even filled at 4x and area-averaged: a 2.5-pixel far stripe by 14 %. One
    scanline pass over all polygons' edges, vectorised: crossings of each edge with the pixel rows
    it spans, sorted per polygon and row, paired into spans, whose pixels are set."""
    H, W = camera.height, camera.width
    mask = np.zeros((H, W), np.uint8)
    pix = projected_polygons(camera, polygons, near)
    if not pix:
        return mask
    a = np.concatenate([p.reshape(-1, 2) for p in pix])  # edge starts
    b = np.concatenate([np.roll(p, -1, 1).reshape(-1, 2) for p in pix])  # edge ends
    first = np.cumsum([0] + [len(p) for p in pix])[:-1]
    poly = np.concatenate(
        [f + np.repeat(np.arange(len(p)), p.shape[1]) for f, p in zip(first, pix, strict=True)]
    )
    y_lo, y_hi = np.minimum(a[:, 1], b[:, 1]), np.maximum(a[:, 1], b[:, 1])
    # rows i with y_lo <= i < y_hi (half-open: a vertex on a row counts once), inside the image
    r0 = np.maximum(np.ceil(y_lo), 0).astype(np.int64)
    r1 = np.minimum(np.ceil(y_hi), H).astype(np.int64)  # exclusive
    n = np.maximum(r1 - r0, 0)
    if not n.any():
        return mask
    e = np.repeat(np.arange(len(a)), n)
    row = r0[e] + run_positions(n)
    x = a[e, 0] + (row - a[e, 1]) * (b[e, 0] - a[e, 0]) / (b[e, 1] - a[e, 1])
    order = np.lexsort((x, row, poly[e]))  # each (polygon, row) holds an even number of crossings
    x = x[order]
    row = row[order]
    # pixels j with x_start <= j < x_end
    j0 = np.clip(np.ceil(x[0::2]), 0, W).astype(np.int64)
    j1 = np.clip(np.ceil(x[1::2]), 0, W).astype(np.int64)
    length = np.maximum(j1 - j0, 0)
    start = row[0::2] * W + j0  # each span's first pixel, flat
    # every span's pixels, flat (a few thousand: the cost follows the mask, not the image)
    mask.reshape(-1)[np.repeat(start, length) + run_positions(length)] = 255
    return mask


def fill_polygons_reference(
    camera: CameraModel, polygons: list[np.ndarray], near: float
) -> np.ndarray:
    """``fill_polygons`` by the textbook point-in-polygon test of every pixel centre (a crossing
    count of the ray to its right, with the same half-open rule), one polygon at a time: what the
    tests hold the scanline fill to."""
    H, W = camera.height, camera.width
    inside = np.zeros((H, W), bool)
    ys, xs = np.mgrid[0:H, 0:W].astype(float)
    for p in (q for stack in projected_polygons(camera, polygons, near) for q in stack):
        odd = np.zeros((H, W), bool)
        for (x0, y0), (x1, y1) in zip(p, np.roll(p, -1, 0), strict=True):
            if y0 == y1:
                continue
            lo, hi = min(y0, y1), max(y0, y1)
            spans = (ys >= lo) & (ys < hi)
            cross = x0 + (ys - y0) * (x1 - x0) / (y1 - y0)
            odd ^= spans & (cross > xs)
        inside |= odd
    return np.where(inside, np.uint8(255), np.uint8(0))


@dataclass
class FrameLabel:
    mask: np.ndarray  # uint8 (H, W) 0/255
    uv: np.ndarray  # (K, W, 2, 2) projected contact points (NaN where behind the camera)
    in_view: np.ndarray  # (K, W, 2) bool
    occluded: np.ndarray  # (K, W, 2) bool
    evidence: np.ndarray  # (K, W, 2) bool
    p_cam: np.ndarray  # (K, W, 2, 3)


def label_frame(
    camera: CameraModel,
    T_cam_base: np.ndarray,
    T_odom_base_t: np.ndarray,
    T_odom_base_future: np.ndarray,
    contacts_base: np.ndarray,
    cloud_odom: np.ndarray | None,
    hood_mask: np.ndarray | None,
    opts: LabelOptions,
    cloud_cls: np.ndarray | None = None,
    lidar_images: list[RangeImage] | None = None,
) -> FrameLabel:
    """Project, occlusion-filter and fill one frame's future wheel trajectory (no I/O).

    ``cloud_odom`` holds the points that may occlude (``opts.occluding``). The occlusion test looks
    at each contact point raised by ``opts.occlusion_lift`` (m, up in base_link at its time): a
    contact point counts as visible when the tyre just above it is, so a rut or a stone a few
    centimetres high does not cut the trajectory. ``cloud_cls`` (``opts.occluding_cls``) is the
    points' class, which the voxel and combined tests read (None: every point an obstacle).
    ``lidar_images`` are the range images of the frame's LiDAR scans (``LidarImages.window``),
    which the lidar_range and combined tests read (None: no scans, no occlusion evidence from
    them).
    """
    near, lift = opts.near_plane, opts.occlusion_lift
    p_cam = contacts_in_camera(T_cam_base, T_odom_base_t, T_odom_base_future, contacts_base)
    shape = p_cam.shape[:-1]
    flat = p_cam.reshape(-1, 3)
    in_front = flat[:, 2] >= near
    uv = np.full((len(flat), 2), np.nan)
    uv[in_front] = camera.project(flat[in_front])
    in_view = (
        in_front
        & (uv[:, 0] >= 0)
        & (uv[:, 0] < camera.width)
        & (uv[:, 1] >= 0)
        & (uv[:, 1] < camera.height)
    )
    if cloud_odom is not None and len(cloud_odom):
        query = flat
        if lift:
            raised = np.asarray(contacts_base, float) + [0.0, 0.0, lift]
            query = contacts_in_camera(T_cam_base, T_odom_base_t, T_odom_base_future, raised)
            query = query.reshape(-1, 3)
        T_odom_cam = T_odom_base_t @ invert(T_cam_base)
        query_odom = query @ T_odom_cam[:3, :3].T + T_odom_cam[:3, 3]
        images = lidar_images or []
        if opts.occlusion == "lidar_range":
            hidden, clear = lidar_verdicts(images, query_odom, opts.lidar_margin)
            occ, ev = hidden > clear, (hidden + clear) > 0
        elif opts.occlusion in ("voxel", "combined"):
            combined = opts.occlusion == "combined"

            def seen_through(samples: np.ndarray) -> np.ndarray:
                # all_rays ignores max_offset; vote: a scan's nearest ray votes on a sample where
                # it passes within a voxel edge of it
                return free_space(images, samples, opts.lidar_margin, rule=opts.lidar_free,
                                  max_offset=opts.ray_voxel)  # fmt: skip

            occ, ev = raycast_occluded(
                T_odom_cam[:3, 3],
                query_odom,
                cloud_odom,
                np.ones(len(cloud_odom), bool) if cloud_cls is None else cloud_cls == OBSTACLE,
                opts.ray_voxel,
                opts.ray_ground_cell,
                opts.ray_end_margin,
                # combined: the LiDARs' free space trims the voxels, as ray_radius did for voxel
                None if combined else opts.ray_radius,
                seen_through if combined else None,
            )
        else:
            T_cam_odom = (T_cam_base @ invert(T_odom_base_t)).astype(np.float32)
            cloud_cam = (
                np.asarray(cloud_odom, np.float32) @ T_cam_odom[:3, :3].T + T_cam_odom[:3, 3]
            )
            occ, ev = occluded_points(
                cloud_cam,
                query,
                opts.rho,
                opts.gate_deg,
                opts.method,
                opts.cell_deg,
                opts.gate_below_deg,
            )
    else:
        occ = np.zeros(len(flat), bool)
        ev = np.zeros(len(flat), bool)
    occ &= in_front
    # quads are drawn between corners no obstacle hides; the hood is cut out of the mask after
    mask = fill_polygons(camera, quad_polygons(p_cam, (~occ).reshape(shape)), near)
    if hood_mask is not None:
        mask[hood_mask > 0] = 0
        # a contact point seen through the hood is hidden by the vehicle itself
        px = np.floor(uv[in_view]).astype(np.intp)
        under_hood = np.zeros(len(flat), bool)
        under_hood[in_view] = hood_mask[px[:, 1], px[:, 0]] > 0
        occ |= under_hood
    return FrameLabel(
        mask,
        uv.reshape(*shape, 2),
        in_view.reshape(shape),
        occ.reshape(shape),
        ev.reshape(shape),
        p_cam,
    )


def overlay(image_rgb: np.ndarray, label: FrameLabel, alpha: float = 0.45) -> np.ndarray:
    """The image with the visible trajectory in green and occluded contact points as red crosses."""
    out = image_rgb.copy()
    m = label.mask > 0
    green = np.array([40, 220, 60], np.float32)
    out[m] = (out[m].astype(np.float32) * (1 - alpha) + green * alpha).astype(np.uint8)
    uv = label.uv.reshape(-1, 2)
    inv = label.in_view.reshape(-1)
    occ = label.occluded.reshape(-1)
    for (u, v), is_occ in zip(uv[inv], occ[inv], strict=True):  # at most a few hundred markers
        p = (int(round(u)), int(round(v)))
        if is_occ:
            cv2.drawMarker(out, p, (255, 40, 40), cv2.MARKER_TILTED_CROSS, 7, 2)
        else:
            cv2.circle(out, p, 2, (255, 255, 255), -1)
    return out


@contextmanager
def reference_path() -> Iterator[None]:
    """While inside, ``label_frame`` runs the occlusion search it had before issue 15 item 1, over
    the whole cloud (``occlusion.min_range_image_reference``). The tests and
    ``bench/bench_labels.py`` hold the fast path to its outputs; not for the stages. (The fill
    is held to ``fill_polygons_reference`` by the tests alone: that one is a per-pixel test, too
    slow to time beside it.)"""
    saved = occlusion.min_range_image
    occlusion.min_range_image = occlusion.min_range_image_reference
    try:
        yield
    finally:
        occlusion.min_range_image = saved
