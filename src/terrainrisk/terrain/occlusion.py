"""Occlusion filtering of wheel contact points against a point cloud, in spherical coordinates.

The paper's Algorithm 1 with the sign taken as physics requires (see DESIGN.md §1): a contact
point p is **occluded** when a cloud point o near its ray (within an angular gate) lies closer to
the camera than p by more than the fraction rho: ``(p_r - o_r) / p_r > rho``. Where no cloud point
lies within the gate there is no evidence of occlusion and p counts as visible.

Two implementations answer the same question, "the smallest range of a cloud point within the
angular gate of each query ray": an exact one with a KD-tree over unit vectors (chord distance
is monotonic in angle, so there is no wrap-around at +-180 deg), and a fast one with a spherical
min-range image (cells of ``cell_deg``; the gate becomes the disk of cells within
``ceil(gate / cell)`` of the query's cell).
"""

from __future__ import annotations

from collections.abc import Callable

import cv2
import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

METHODS = ("range_image", "kdtree")


def spherical(points_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Range, azimuth and elevation (rad) of points in a camera optical frame (x right, y down, z fwd)."""
    x, y, z = points_cam[:, 0], points_cam[:, 1], points_cam[:, 2]
    horiz = np.hypot(x, z)
    return np.hypot(horiz, y), np.arctan2(x, z), np.arctan2(-y, horiz)


def min_range_kdtree(
    cloud_cam: np.ndarray,
    query_cam: np.ndarray,
    gate_deg: float,
    below_deg: float | None = None,
) -> np.ndarray:
    """For each query ray, the smallest range among the cloud points within the angular gate (exact).

    With ``below_deg``, cloud points more than that far *below* the ray (in elevation) do not
    count: the ray passes over them (a crest's near face is not an occluder).
    """
    out = np.full(len(query_cam), np.inf)
    if len(cloud_cam) == 0 or len(query_cam) == 0:
        return out
    cloud_cam = cloud_cam[np.linalg.norm(cloud_cam, axis=1) > 1e-6]
    r_cloud, _, e_cloud = spherical(cloud_cam)
    tree = cKDTree(cloud_cam / r_cloud[:, None])
    q = query_cam / np.maximum(np.linalg.norm(query_cam, axis=1, keepdims=True), 1e-9)
    _, _, e_query = spherical(q)
    chord = 2 * np.sin(np.radians(gate_deg) / 2)
    hits = tree.query_ball_point(q, chord, return_sorted=False)
    low = None if below_deg is None else e_query - np.radians(below_deg)
    # one list per query ray (a few hundred per frame), not per cloud point
    for i, idx in enumerate(hits):
        if idx:
            r = r_cloud[idx]
            if low is not None:
                r = r[e_cloud[idx] >= low[i]]
            if len(r):
                out[i] = r.min()
    return out


def min_range_image_reference(
    cloud_cam: np.ndarray,
    query_cam: np.ndarray,
    gate_deg: float,
    cell_deg: float = 0.25,
    below_deg: float | None = None,
) -> np.ndarray:
    """``min_range_image`` computed over the whole cloud (the labels stage's code until issue 15
    item 1): every point in the queries' box gets its spherical coordinates, the whole image is
    min-filtered. The tests and ``bench/bench_labels.py`` hold ``min_range_image`` to its results.
    """
    out = np.full(len(query_cam), np.inf)
    ahead = query_cam[:, 2] > 1e-6
    cloud_cam = cloud_cam[cloud_cam[:, 2] > 1e-6]
    if len(cloud_cam) == 0 or not ahead.any():
        return out
    q = query_cam[ahead]
    # cheap pre-selection in projective coordinates (x/z, y/z) before any trigonometry: only the
    # cloud points within the queries' box, widened by the gate, can matter
    tq = q[:, :2] / q[:, 2:3]
    tc = cloud_cam[:, :2] / cloud_cam[:, 2:3]
    reach_rad = np.radians(gate_deg + 2 * cell_deg)
    slope = 1 + (np.abs(tq).max(0) + np.tan(reach_rad)) ** 2  # d tan / d angle at the box's edge
    lo = tq.min(0) - np.tan(reach_rad) * slope
    hi = tq.max(0) + np.tan(reach_rad) * slope
    sel = (tc[:, 0] >= lo[0]) & (tc[:, 0] <= hi[0]) & (tc[:, 1] >= lo[1]) & (tc[:, 1] <= hi[1])
    cloud_cam = cloud_cam[sel]
    if len(cloud_cam) == 0:
        return out
    cell = np.radians(cell_deg)
    reach = int(np.ceil(gate_deg / cell_deg))
    _, qa, qe = spherical(q)
    rc, ca, ce = spherical(cloud_cam)
    a0, e0 = qa.min() - (reach + 1) * cell, qe.min() - (reach + 1) * cell
    na = int((qa.max() - a0) / cell) + reach + 2
    ne = int((qe.max() - e0) / cell) + reach + 2
    ia = np.floor((ca - a0) / cell).astype(np.int64)
    ie = np.floor((ce - e0) / cell).astype(np.int64)
    inside = (ia >= 0) & (ia < na) & (ie >= 0) & (ie < ne)
    grid = np.full(na * ne, np.inf, dtype=rc.dtype)  # same dtype: ufunc.at is slow when casting
    np.minimum.at(grid, ie[inside] * na + ia[inside], rc[inside])
    yy, xx = np.mgrid[-reach : reach + 1, -reach : reach + 1]
    disk = xx**2 + yy**2 <= (reach + 0.5) ** 2  # the gate is a cone: a disk of cells
    if below_deg is not None:
        # the filter reads grid[j + dy]: footprint rows dy < 0 look at lower elevations
        disk &= yy >= -int(np.ceil(below_deg / cell_deg - 1e-9))
    grid = ndimage.minimum_filter(
        grid.reshape(ne, na), footprint=disk, mode="constant", cval=np.inf
    )
    qi = np.floor((qa - a0) / cell).astype(np.int64)
    qj = np.floor((qe - e0) / cell).astype(np.int64)
    out[ahead] = grid[qj, qi]
    return out


CROP_MARGIN_RAD = 1e-4
"""Slack (rad) of the crop of ``min_range_image`` beyond the cells a query reads: far more than
the rounding of float32 coordinates and of the crop's own arithmetic."""
CROP_LIMIT = 1e3
"""The crop's projective coordinates (x/z, y/z) are clamped to +-this (89.94 deg)."""


def _disk(reach: int, cell_deg: float, below_deg: float | None) -> np.ndarray:
    """The gate's footprint in cells, offsets (dy, dx) from the query's cell where True."""
    yy, xx = np.mgrid[-reach : reach + 1, -reach : reach + 1]
    disk = xx**2 + yy**2 <= (reach + 0.5) ** 2  # the gate is a cone: a disk of cells
    if below_deg is not None:
        # the image is read at row j + dy: footprint rows dy < 0 look at lower elevations
        disk &= yy >= -int(np.ceil(below_deg / cell_deg - 1e-9))
    return disk


def _crop_to_query_cells(cloud_cam: np.ndarray, qa: np.ndarray, qe: np.ndarray, half: float):
    """Indices of the cloud points that may lie within ``half`` (rad) of some query's azimuth
    ``qa`` and elevation ``qe`` (both), found without trigonometry per point: a superset.

    In front of the camera, azimuth a and elevation e map to the projective coordinates
    u = x / z = tan(a) and v = y / z = -tan(e) / cos(a), monotonic in each, so a query's window
    a +- half, e +- half lies inside a rectangle of (u, v). The rectangles, widened by a cell,
    are rasterised into a coarse bitmap, and each point looks its (u, v) up in it (one affine
    transform, two divisions, two clips into the ring and a remap per point). Points
    behind the camera may pass: the caller filters exactly afterwards.
    """
    lim = np.pi / 2 - 1e-6
    a_lo, a_hi = np.clip(qa - half, -lim, lim), np.clip(qa + half, -lim, lim)
    e_lo, e_hi = np.clip(qe - half, -lim, lim), np.clip(qe + half, -lim, lim)
    u_lo, u_hi = np.tan(a_lo), np.tan(a_hi)
    t_lo, t_hi = -np.tan(e_hi), -np.tan(e_lo)  # -tan(e) over the window
    s_lo = 1 / np.cos(np.where((a_lo < 0) & (a_hi > 0), 0.0, np.minimum(abs(a_lo), abs(a_hi))))
    s_hi = 1 / np.cos(np.maximum(abs(a_lo), abs(a_hi)))  # 1 / cos(a) over the window
    v_lo = np.minimum(t_lo * s_lo, t_lo * s_hi)
    v_hi = np.maximum(t_hi * s_lo, t_hi * s_hi)
    axes = []
    for lo, hi in ((u_lo, u_hi), (v_lo, v_hi)):
        open_lo, open_hi = lo <= -CROP_LIMIT, hi >= CROP_LIMIT  # reaching past the clamp
        lo, hi = np.clip(lo, -CROP_LIMIT, CROP_LIMIT), np.clip(hi, -CROP_LIMIT, CROP_LIMIT)
        start, span = lo.min(), hi.max() - lo.min()
        step = max(half / 2, span / 1024, 1e-9)
        n = int(np.ceil(span / step)) + 1
        # coordinate c is read at cell 1 + (c - start) / step (rounded either way: the
        # rectangles are widened by a cell); cells 0 and n + 1 (the ring) hold what lies
        # outside, marked only for a rectangle reaching past the clamp
        i0 = np.where(open_lo, 0, np.floor((lo - start) / step).astype(np.int64))
        i1 = np.where(open_hi, n + 1, np.floor((hi - start) / step).astype(np.int64) + 2)
        axes.append((start, step, n, np.clip(i0, 0, n + 1), np.clip(i1, 0, n + 1)))
    (u0, du, nu, iu0, iu1), (v0, dv, nv, iv0, iv1) = axes
    marked = np.zeros((nv + 2, nu + 2), np.uint8)
    for r0, r1, c0, c1 in zip(iv0, iv1, iu0, iu1, strict=True):  # one per query ray
        marked[r0 : r1 + 1, c0 : c1 + 1] = 1
    # per point: (u, v) in cells, as (x / du + z (1 - u0 / du)) / z and likewise for v
    n_pts = len(cloud_cam)
    affine = np.array([[1 / du, 0, 1 - u0 / du], [0, 1 / dv, 1 - v0 / dv], [0, 0, 1]])
    h = cv2.transform(np.asarray(cloud_cam, np.float32).reshape(-1, 1, 3), affine)
    h = h.reshape(n_pts, 3)
    row = 4096  # cv2.remap takes maps below 32767 rows and columns
    padded = -(-n_pts // row) * row
    cu = np.full(padded, -1.0, np.float32)
    cv = np.full(padded, -1.0, np.float32)
    with np.errstate(divide="ignore", invalid="ignore"):
        np.divide(h[:, 0], h[:, 2], out=cu[:n_pts])
        np.divide(h[:, 1], h[:, 2], out=cv[:n_pts])
    np.clip(cu, 0, nu + 1, out=cu)  # beyond the clamp: into the ring
    np.clip(cv, 0, nv + 1, out=cv)
    hit = cv2.remap(
        marked,
        cu.reshape(-1, row),
        cv.reshape(-1, row),
        cv2.INTER_NEAREST,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=0,
    )
    return np.flatnonzero(hit.reshape(-1)[:n_pts])


def min_range_image(
    cloud_cam: np.ndarray,
    query_cam: np.ndarray,
    gate_deg: float,
    cell_deg: float = 0.25,
    below_deg: float | None = None,
) -> np.ndarray:
    """The same as ``min_range_kdtree`` through a spherical min-range image around the queries.

    Only queries and cloud points in front of the camera (z > 0) take part. ``below_deg`` cuts
    the gate's lower part at that many degrees below the ray (rounded to whole cells).

    The cloud is first cropped, without trigonometry, to the points that may fall into a cell
    some query reads (``_crop_to_query_cells``); those take the steps of
    ``min_range_image_reference`` (the same arithmetic, element by element), and each query
    reads the minimum over its gate's cells directly instead of min-filtering the whole image.
    The result equals the reference's exactly (tests/test_occlusion_crop.py).
    """
    out = np.full(len(query_cam), np.inf)
    ahead = query_cam[:, 2] > 1e-6
    if len(cloud_cam) == 0 or not ahead.any():
        return out
    q = query_cam[ahead]
    cell = np.radians(cell_deg)
    reach = int(np.ceil(gate_deg / cell_deg))
    _, qa, qe = spherical(q)
    # a point read by a query lies in a cell within ``reach`` of the query's: less than
    # reach + 1 cells away in azimuth and in elevation
    cloud_cam = cloud_cam[
        _crop_to_query_cells(cloud_cam, qa, qe, (reach + 1) * cell + CROP_MARGIN_RAD)
    ]
    # from here on the reference's steps, on the cropped points
    cloud_cam = cloud_cam[cloud_cam[:, 2] > 1e-6]
    if len(cloud_cam) == 0:
        return out
    tq = q[:, :2] / q[:, 2:3]
    tc = cloud_cam[:, :2] / cloud_cam[:, 2:3]
    reach_rad = np.radians(gate_deg + 2 * cell_deg)
    slope = 1 + (np.abs(tq).max(0) + np.tan(reach_rad)) ** 2
    lo = tq.min(0) - np.tan(reach_rad) * slope
    hi = tq.max(0) + np.tan(reach_rad) * slope
    sel = (tc[:, 0] >= lo[0]) & (tc[:, 0] <= hi[0]) & (tc[:, 1] >= lo[1]) & (tc[:, 1] <= hi[1])
    cloud_cam = cloud_cam[sel]
    if len(cloud_cam) == 0:
        return out
    rc, ca, ce = spherical(cloud_cam)
    a0, e0 = qa.min() - (reach + 1) * cell, qe.min() - (reach + 1) * cell
    na = int((qa.max() - a0) / cell) + reach + 2
    ne = int((qe.max() - e0) / cell) + reach + 2
    ia = np.floor((ca - a0) / cell).astype(np.int64)
    ie = np.floor((ce - e0) / cell).astype(np.int64)
    inside = (ia >= 0) & (ia < na) & (ie >= 0) & (ie < ne)
    grid = np.full(na * ne, np.inf, dtype=rc.dtype)
    np.minimum.at(grid, ie[inside] * na + ia[inside], rc[inside])
    # each query: the minimum over its footprint's cells (outside the image: nothing)
    dy, dx = np.nonzero(_disk(reach, cell_deg, below_deg))
    qi = np.floor((qa - a0) / cell).astype(np.int64)[:, None] + (dx - reach)
    qj = np.floor((qe - e0) / cell).astype(np.int64)[:, None] + (dy - reach)
    valid = (qi >= 0) & (qi < na) & (qj >= 0) & (qj < ne)
    read = np.where(valid, grid[np.where(valid, qj * na + qi, 0)], np.inf)
    out[ahead] = read.min(1)
    return out


def occluded_points(
    cloud_cam: np.ndarray,
    query_cam: np.ndarray,
    rho: float = 0.35,
    gate_deg: float = 0.5,
    method: str = "range_image",
    cell_deg: float = 0.25,
    below_deg: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Occlusion test of contact points against a cloud, both in the camera frame.

    ``below_deg`` (None: a round gate) limits how far below a contact point's ray a cloud point
    may lie and still count as on the ray.

    Returns:
        ``occluded`` (bool per query) and ``evidence`` (a cloud point was found within the gate).
    """
    if method == "kdtree":
        o_r = min_range_kdtree(cloud_cam, query_cam, gate_deg, below_deg)
    elif method == "range_image":
        o_r = min_range_image(cloud_cam, query_cam, gate_deg, cell_deg, below_deg)
    else:
        raise ValueError(
            f"occlusion method '{method}' unknown; expected one of {', '.join(METHODS)}"
        )
    p_r = np.linalg.norm(query_cam, axis=1)
    evidence = np.isfinite(o_r)
    with np.errstate(invalid="ignore"):
        occluded = evidence & ((p_r - o_r) / np.maximum(p_r, 1e-9) > rho)
    return occluded, evidence


# --- visibility by ray casting through the frame cloud (``labels.occlusion: voxel``) ----------

OCCLUSION_TESTS = ("spherical", "voxel", "lidar_range", "combined")
"""``labels.occlusion``: the paper's spherical test with rho (``occluded_points``); ray casting
through an occupancy structure of the frame cloud (``raycast_occluded``); the LiDARs' own range
images (``lidar_view.lidar_verdicts``); or ray casting through the cloud where the LiDARs did not
see through (``raycast_occluded`` with ``lidar_view.free_space``)."""
LIDAR_TESTS = ("lidar_range", "combined")
"""The occlusion tests that read the LiDAR scans."""


def run_positions(counts: np.ndarray) -> np.ndarray:
    """0, 1, .., counts[0] - 1, 0, 1, .., counts[1] - 1, ...: each element's place in its run, for
    runs of ``counts`` (int) laid end to end (``np.repeat(starts, counts) + run_positions(counts)``
    lists every run's indices)."""
    first = np.cumsum(counts) - counts
    return np.arange(int(counts.sum())) - np.repeat(first, counts)


def _within(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """``np.all((p >= lo) & (p <= hi), axis=1)`` for points (n, d), one axis at a time: the same
    answer, ten times faster (numpy's reduction over a 3-long axis costs more than the tests).
    The bounds' items are numpy scalars of their own dtype, so float32 points are compared in
    float64 against float64 bounds, as the broadcast comparison does."""
    lo, hi = np.asarray(lo), np.asarray(hi)
    out = np.ones(len(p), bool)
    for a in range(p.shape[1]):
        out &= p[:, a] >= lo[a]
        out &= p[:, a] <= hi[a]
    return out


def _keys(ijk: np.ndarray, lo: np.ndarray, dims: np.ndarray) -> np.ndarray:
    """Linear index of integer cells inside the box ``lo .. lo + dims`` (-1 outside)."""
    rel = ijk - lo
    inside = _within(rel, np.zeros_like(dims), dims - 1)
    key = (rel[:, 0] * dims[1] + rel[:, 1]) * dims[2] + rel[:, 2]
    return np.where(inside, key, -1)


def raycast_occluded(
    origin: np.ndarray,
    query: np.ndarray,
    xyz: np.ndarray,
    obstacle: np.ndarray,
    voxel: float = 0.15,
    ground_cell: float = 0.25,
    end_margin: float = 0.15,
    radius: float | None = 0.1,
    seen_through: Callable[[np.ndarray], np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Is the segment from ``origin`` to each query point blocked by the cloud? (gravity-aligned frame)

    Two occupancy structures of the cloud ``xyz`` (N, 3; z up), no threshold tied to a site:

    - the **obstacle** points (``obstacle`` True) fill a voxel grid of edge ``voxel`` (m): a ray
      sample inside an occupied voxel is blocked when it lies within ``radius`` (m; None: anywhere
      in the voxel) of the mean of the voxel's points (a voxel alone fattens every obstacle by
      up to its edge, and rays grazing grass tops and bush rims read as blocked);
    - the **ground** points fill a height map of cell ``ground_cell`` (m), each cell the highest
      ground point in it: a ray sample below its cell's height is blocked (a crest, a bank). A
      cell without ground points says nothing.

    Each segment is sampled every ``voxel / 2`` metres, less the last ``end_margin`` metres
    before the query point (the point's own voxel and cell are not evidence against it).

    ``seen_through`` (the ``combined`` test): given the blocked samples (K, 3), which of them a
    LiDAR saw through (``lidar_view.free_space``); those are not blocked (a voxel's or a height
    cell's extent is not the obstacle's, a ray through empty space is).

    Returns:
        ``occluded`` (bool per query) and ``evidence`` (some sample of the ray met a voxel or a
        height cell the cloud knows).
    """
    n = len(query)
    occluded = np.zeros(n, bool)
    evidence = np.zeros(n, bool)
    if n == 0 or len(xyz) == 0:
        return occluded, evidence
    origin = np.asarray(origin, np.float64)
    query = np.asarray(query, np.float64)
    vec = query - origin
    length = np.linalg.norm(vec, axis=1)
    reach = np.maximum(length - end_margin, 0.0)
    step = voxel / 2
    counts = np.floor(reach / step).astype(np.int64)
    total = int(counts.sum())
    if total == 0:
        return occluded, evidence
    # only the cloud near the rays matters: their bounding box, widened by a cell
    span = np.concatenate([query, origin[None]])
    pad = max(voxel, ground_cell)
    lo_b, hi_b = span.min(0) - pad, span.max(0) + pad
    hi_b[2] = max(hi_b[2], span[:, 2].max() + pad)
    near = _within(xyz, lo_b, hi_b)
    pts, obs = np.asarray(xyz[near], np.float64), np.asarray(obstacle[near], bool)

    ray = np.repeat(np.arange(n), counts)
    j = run_positions(counts)
    # (np.repeat: the values of vec[ray] and length[ray], without a gather's index reads)
    s = (
        origin
        + np.repeat(vec, counts, axis=0) * ((j + 1) * step / np.repeat(length, counts))[:, None]
    )

    blocked = np.zeros(total, bool)
    known = np.zeros(total, bool)
    # ground: a dense height map over the box (cells without ground are -inf: unknown)
    lo_g = np.floor(lo_b[:2] / ground_cell).astype(np.int64)
    dims_g = np.floor(hi_b[:2] / ground_cell).astype(np.int64) - lo_g + 1
    height = np.full(int(dims_g[0] * dims_g[1]), -np.inf)

    def cell(p: np.ndarray) -> np.ndarray:
        gi = np.floor(p[:, :2] / ground_cell).astype(np.int64) - lo_g
        inside = _within(gi, np.zeros_like(dims_g), dims_g - 1)
        return np.where(inside, gi[:, 0] * dims_g[1] + gi[:, 1], -1)

    g = ~obs
    if g.any():
        np.maximum.at(height, cell(pts[g]), pts[g, 2])
        sc = cell(s)
        h = np.where(sc >= 0, height[sc], -np.inf)
        known |= np.isfinite(h)
        blocked |= s[:, 2] < h
    # obstacles: a sorted table of occupied voxel keys inside the box, with the mean of each
    # voxel's points: a sample in an occupied voxel is blocked when within ``radius`` of it
    po = pts[obs]
    lo_v = np.floor(lo_b / voxel).astype(np.int64)
    dims_v = np.floor(hi_b / voxel).astype(np.int64) - lo_v + 1
    pk = _keys(np.floor(po / voxel).astype(np.int64), lo_v, dims_v)
    occ_keys, inv, cnt = np.unique(pk, return_inverse=True, return_counts=True)
    centre = np.stack([np.bincount(inv, po[:, a], len(occ_keys)) for a in range(3)], 1)
    centre = centre.astype(np.float64) / np.maximum(cnt, 1)[:, None]  # (bincount of none: int)
    centre, occ_keys = centre[occ_keys >= 0], occ_keys[occ_keys >= 0]
    if len(occ_keys):
        sk = _keys(np.floor(s / voxel).astype(np.int64), lo_v, dims_v)
        pos = np.minimum(np.searchsorted(occ_keys, sk), len(occ_keys) - 1)
        hit = (occ_keys[pos] == sk) & (sk >= 0)
        if radius is not None:
            hi_ = np.flatnonzero(hit)
            hit[hi_] = np.linalg.norm(s[hi_] - centre[pos[hi_]], axis=1) < radius
        blocked |= hit
        known |= hit
    if seen_through is not None and blocked.any():
        idx = np.flatnonzero(blocked)
        blocked[idx[np.asarray(seen_through(s[idx]), bool)]] = False
    occluded = np.bincount(ray[blocked], minlength=n) > 0
    evidence = np.bincount(ray[known], minlength=n) > 0
    return occluded, evidence
