"""A 3D terrain model per camera frame from several LiDARs and scans.

Each scan is loaded, deskewed, transformed into odom and filtered exactly once (``ScanCache``),
even though it belongs to the windows of several camera frames; a frame's cloud is the union of
its window's processed scans, voxel-downsampled and segmented into ground and obstacle points.

Per-frame output (``data/clouds/<bag>/frames/<stamp_ns>.npz``):
    ``xyz`` float32 (N, 3) in odom; ``cls`` uint8 (0 ground, 1 obstacle); ``lidar`` uint8 (index
    into ``meta.json``'s ``lidars``); ``src`` int32 (index of the point in that LiDAR's
    concatenated scan arrays of ``extract``, so any per-point truth can be looked up).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import ndimage
from scipy.spatial import cKDTree

from terrainrisk.core.errors import InputError
from terrainrisk.core.geometry import invert, norms3, row_norms
from terrainrisk.core.vehicle import BodyBox
from terrainrisk.io import point_time
from terrainrisk.io.scans import ScanStore

log = logging.getLogger(__name__)

GROUND, OBSTACLE = 0, 1
CLASS_NAMES = {GROUND: "ground", OBSTACLE: "obstacle"}


# --------------------------------------------------------------------------------------------
# scans as written by `extract`
# --------------------------------------------------------------------------------------------
class LidarScans:
    """All scans of one LiDAR (a ``ScanStore``: per-scan offsets in memory, points read on demand)
    and how its points are timed."""

    def __init__(self, lidar_id: str, store: ScanStore, time_field: str = "auto") -> None:
        self.lidar_id, self.store, self.time_field = lidar_id, store, time_field
        self.time_layout = point_time.resolve(
            time_field, store.field_names, f"sensors.lidars.{lidar_id}"
        )
        self._warned: set[str] = set()

    @classmethod
    def from_arrays(cls, lidar_id: str, stamp_ns, offsets, fields: dict[str, np.ndarray],
                    time_field: str = "auto") -> LidarScans:  # fmt: skip
        """Scans held in memory (tests, tools)."""
        return cls(lidar_id, ScanStore.from_arrays(stamp_ns, offsets, fields), time_field)

    @classmethod
    def load(cls, folder: str | Path, lidar_id: str, time_field: str = "auto") -> LidarScans:
        """The scans ``extract`` wrote into ``folder`` (``scans/<lidar_id>/``)."""
        folder = Path(folder)
        if not folder.is_dir() and not folder.with_suffix(".npz").is_file():
            raise InputError(
                f"LiDAR '{lidar_id}' is configured but extract wrote no scans for it ({folder} not found)"
            )
        return cls(lidar_id, ScanStore.open(folder), time_field)

    @property
    def stamp_ns(self) -> np.ndarray:
        return self.store.stamp_ns

    @property
    def offsets(self) -> np.ndarray:
        return self.store.offsets

    @property
    def n_points(self) -> int:
        return self.store.n_points

    def _warn_once(self, what: str, msg: str, *args) -> None:
        if what not in self._warned:
            self._warned.add(what)
            log.warning(msg, *args)

    def __len__(self) -> int:
        return len(self.store)

    def xyz(self, i: int) -> np.ndarray:
        return self.store.xyz(i)

    def point_times_ns(self, i: int) -> np.ndarray | None:
        """Per-point absolute times (ns) of scan ``i`` from its time field(s) (``time_layout``);
        None without one (a warning, once per LiDAR, says the scans go without deskew)."""
        lay = self.time_layout
        if lay is None:
            if self.time_field == "auto":
                self._warn_once("none", "LiDAR '%s': scans have no per-point time field (fields %s); "
                                "used without deskew", self.lidar_id, ", ".join(self.store.field_names))  # fmt: skip
            return None
        scan = self.store.scan(i, lay.fields)
        times, foreign = point_time.point_times_ns(lay, scan, int(self.stamp_ns[i]))
        if foreign:
            self._warn_once("clock", "LiDAR '%s': %s point times are more than 1 s from the scan "
                            "stamps (another clock); deskew uses them relative to each scan's first "
                            "point, at the header stamp", self.lidar_id, lay.name)  # fmt: skip
        return times


# --------------------------------------------------------------------------------------------
# filters (each returns a boolean keep-mask)
# --------------------------------------------------------------------------------------------
def range_mask(xyz_sensor: np.ndarray, min_range: float, max_range: float) -> np.ndarray:
    r = row_norms(xyz_sensor)
    return (r >= min_range) & (r <= max_range)


def load_lidar_scans(scans_dir: Path, lidar_ids, time_fields: dict[str, str] | None = None,
                     ) -> dict[str, LidarScans]:  # fmt: skip
    """Every listed LiDAR's scans in ``scans_dir`` (``scans/<lidar_id>/``), with the per-point
    time of ``time_fields`` (``sensors.lidars.<id>.time_field``; auto where not given)."""
    tf_ = time_fields or {}
    return {
        lid: LidarScans.load(Path(scans_dir) / lid, lid, tf_.get(lid, "auto")) for lid in lidar_ids
    }


class LazyLidarScans:
    """A drive's LiDAR scans, opened on first use. Objects handed to pool workers by pickling
    build on it: each worker opens its own scans (``__getstate__`` leaves them out; a subclass
    leaves out its caches too)."""

    def __init__(self, scans_dir: Path, T_base_lidar: dict[str, np.ndarray],
                 time_fields: dict[str, str]) -> None:  # fmt: skip
        self.scans_dir, self.T_base_lidar, self.time_fields = scans_dir, T_base_lidar, time_fields
        self._scans: dict[str, LidarScans] | None = None

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_scans": None}

    @property
    def scans(self) -> dict[str, LidarScans]:
        if self._scans is None:
            self._scans = load_lidar_scans(self.scans_dir, self.T_base_lidar, self.time_fields)
        return self._scans


def outside_box_mask(xyz: np.ndarray, box_min, box_max) -> np.ndarray:
    inside = np.all((xyz >= np.asarray(box_min)) & (xyz <= np.asarray(box_max)), axis=1)
    return ~inside


def finite_mask(xyz: np.ndarray) -> np.ndarray:
    return np.isfinite(xyz).all(1)


def outlier_mask(xyz: np.ndarray, cfg: DustFilter) -> np.ndarray:
    """open3d statistical and/or radius outlier removal; True = keep."""
    keep = np.ones(len(xyz), bool)
    if (
        len(xyz) == 0
        or not cfg.enabled
        or (cfg.radius_nb_points <= 0 and cfg.statistical_nb_neighbors <= 0)
    ):
        return keep
    import open3d as o3d  # only here: its import alone takes seconds (and each pool worker's)

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz.astype(np.float64)))
    idx = np.arange(len(xyz))
    if cfg.radius_nb_points > 0:
        pcd, kept = pcd.remove_radius_outlier(nb_points=cfg.radius_nb_points, radius=cfg.radius)
        idx = idx[np.asarray(kept, int)]
    if cfg.statistical_nb_neighbors > 0 and len(idx) > cfg.statistical_nb_neighbors:
        pcd, kept = pcd.remove_statistical_outlier(
            nb_neighbors=cfg.statistical_nb_neighbors, std_ratio=cfg.std_ratio
        )
        idx = idx[np.asarray(kept, int)]
    keep[:] = False
    keep[idx] = True
    return keep


def transient_mask(xyz: np.ndarray, reference: np.ndarray, radius: float) -> np.ndarray:
    """True for points with no reference point within ``radius``: seen in this scan only."""
    if len(xyz) == 0:
        return np.zeros(0, bool)
    if len(reference) == 0:
        return np.zeros(len(xyz), bool)  # nothing to compare with: no evidence, keep
    d, _ = cKDTree(reference).query(xyz, k=1, distance_upper_bound=radius)
    return ~np.isfinite(d)


def voxel_keep_first(xyz: np.ndarray, voxel: float) -> np.ndarray:
    """Indices of one point per occupied voxel (the first), so per-point attributes stay exact."""
    if voxel <= 0 or len(xyz) == 0:
        return np.arange(len(xyz))
    keys = np.floor(xyz / voxel).astype(np.int64)
    keys -= keys.min(0)
    span = keys.max(0) + 1
    flat = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]  # one int64 per voxel
    # the first point of each voxel in input order: np.unique's first indices, sorted, from a
    # hash table instead of a sort
    return np.flatnonzero(~pd.Series(flat).duplicated(keep="first").to_numpy())


def _cell_grid(xyz: np.ndarray, cell: float):
    """Cell index per point, the grid shape, the lowest z per cell (empty cells filled from the
    nearest occupied one) and which cells are occupied."""
    ij = np.floor(xyz[:, :2] / cell).astype(np.int64)
    ij -= ij.min(0)
    shape = tuple(ij.max(0) + 1)
    flat = ij[:, 0] * shape[1] + ij[:, 1]
    zmin = np.full(shape[0] * shape[1], np.inf)
    np.minimum.at(zmin, flat, xyz[:, 2])
    zmin = zmin.reshape(shape)
    occupied = np.isfinite(zmin)
    if not occupied.all():  # fill empty cells from the nearest occupied one
        _, (ii, jj) = ndimage.distance_transform_edt(~occupied, return_indices=True)
        zmin = zmin[ii, jj]
    return flat, shape, zmin, occupied


def _opening(zmin: np.ndarray, cell: float, window: float) -> np.ndarray:
    """Grey opening of the lowest-z grid with a ``window``-wide square: the ground estimate."""
    size = max(1, int(round(window / cell)) | 1)
    # odd reflection continues slopes linearly past the border, so the opening does not cut
    # the uphill edge of the region (an even reflection would turn a ramp into a ridge there)
    pad = size // 2
    padded = (
        np.pad(zmin, pad, mode="reflect", reflect_type="odd")
        if min(zmin.shape) > 1
        else np.pad(zmin, pad, mode="edge")
    )
    return ndimage.grey_opening(padded, size=(size, size), mode="nearest")[
        pad : -pad or None, pad : -pad or None
    ]


def local_plane(z: np.ndarray, weight: np.ndarray, sigma_cells: float,
                min_weight: float = 0.05) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Height at every cell centre of the plane fitted to ``z`` by least squares with the weights
    ``weight`` times a Gaussian of ``sigma_cells`` around that cell (normalised convolution: nine
    Gaussian filters and the 3x3 normal equations solved per cell). Returns (height, ok); ``ok`` is False where the
    weights within reach sum to less than ``min_weight`` (no ground near: the height is NaN)."""
    w = weight.astype(np.float32)
    mean = float(np.average(z, weights=w)) if w.sum() > 0 else 0.0
    wz = w * (z - mean).astype(np.float32)  # about the mean height: well conditioned in float32
    r = max(1, int(np.ceil(3.0 * sigma_cells)))
    u = np.arange(-r, r + 1, dtype=np.float32)
    k0 = np.exp(-0.5 * (u / sigma_cells) ** 2)
    k0 /= k0.sum()
    # kernels g(u), u g(u), u^2 g(u): the moments about each cell's own centre, directly
    # (correlate1d flips nothing: the offset u is neighbour minus centre)
    k1, k2 = u * k0, u * u * k0

    def rows(a: np.ndarray, ka: np.ndarray) -> np.ndarray:
        return ndimage.correlate1d(a, ka, axis=0, mode="constant")

    def cols(t: np.ndarray, kb: np.ndarray) -> np.ndarray:
        return ndimage.correlate1d(t, kb, axis=1, mode="constant")

    # the nine separable filters share their first (axis 0) passes: five, not nine
    w0, w1, w2, z0, z1 = rows(w, k0), rows(w, k1), rows(w, k2), rows(wz, k0), rows(wz, k1)
    sw, dx, dy = cols(w0, k0), cols(w1, k0), cols(w0, k1)
    dxx, dyy, dxy = cols(w2, k0), cols(w0, k2), cols(w1, k1)
    sz, dxz, dyz = cols(z0, k0), cols(z1, k0), cols(z0, k1)
    ok = sw >= min_weight
    ridge = np.float32(1e-3) * sw  # keeps a collinear neighbourhood solvable (as a flat slope)
    dxx, dyy = dxx + ridge, dyy + ridge
    # the intercept of the 3x3 normal equations by Cramer's rule (vectorised over cells)
    det = sw * (dxx * dyy - dxy * dxy) - dx * (dx * dyy - dxy * dy) + dy * (dx * dxy - dxx * dy)
    num = sz * (dxx * dyy - dxy * dxy) - dx * (dxz * dyy - dxy * dyz) + dy * (dxz * dxy - dxx * dyz)
    ok &= np.abs(det) > 1e-9
    height = np.where(ok, num / np.where(ok, det, 1.0) + mean, np.nan)
    return height, ok


def ground_surface(zmin: np.ndarray, occupied: np.ndarray, cell: float, window: float,
                   sigma: float, band: float, iterations: int, zmax: np.ndarray | None = None,
                   exclude_height: float = np.inf, exclude: float | None = None) -> np.ndarray:  # fmt: skip
    """A fitted local ground surface: the opening picks the cells whose lowest point is ground
    (within ``band`` above it), a local plane (Gaussian ``sigma`` m) is fitted to those cells'
    lowest points, and the cells within ``band`` above that surface (or below it) are refitted,
    ``iterations`` times. Crests, terrace edges and bumps that the opening cuts come back as
    ground; where no ground cell is within reach the opening stays.

    With ``exclude`` (metres, not None) each fit also leaves out the cells whose highest point
    (``zmax``) stands more than ``exclude_height`` above the estimate before it, and the cells
    within ``exclude`` of them: under a bush or a grass tuft the LiDAR does not see the ground,
    and the lowest point of such a cell is the skirt a few cm above it, which would lift the
    plane there and hide that skirt below the low threshold. The ground under them is then the
    plane of the open ground around."""
    opened = _opening(zmin, cell, window)
    surface = opened
    for _ in range(max(1, iterations)):
        cand = occupied & (zmin - surface < band)
        if exclude is not None and zmax is not None:
            cand &= ~_within_reach(occupied & (zmax - surface > exclude_height), exclude, cell)
        fit, ok = local_plane(zmin, cand, sigma / cell)
        surface = np.where(ok, fit, opened)
    return surface


def _within_reach(cells: np.ndarray, reach: float, cell: float) -> np.ndarray:
    """The grid's ``cells`` and those within ``reach`` m of them (``round(reach / cell)`` steps of
    4-neighbour dilation), as obstacle_grow and surface_exclude measure their reach."""
    steps = int(round(reach / cell))
    return ndimage.binary_dilation(cells, iterations=steps) if steps and cells.any() else cells


def _classify_heights(height: np.ndarray, flat: np.ndarray, shape: tuple, cell: float,
                      height_threshold: float, low_height: float | None,
                      grow: float) -> np.ndarray:  # fmt: skip
    """Obstacles by height above the ground estimate, with hysteresis (see segment_ground)."""
    cls = np.zeros(len(height), np.uint8)
    seed = height > height_threshold
    cls[seed] = OBSTACLE
    if low_height is not None and low_height < height_threshold and seed.any():
        near = np.zeros(shape[0] * shape[1], bool)
        near[flat[seed]] = True
        near = _within_reach(near.reshape(shape), grow, cell).ravel()
        cls[near[flat] & (height > low_height)] = OBSTACLE
    return cls


OBSTACLE_METHODS = ("opening", "surface")


def segment_ground(
    xyz: np.ndarray,
    cell: float,
    window: float,
    height_threshold: float,
    low_height: float | None = None,
    grow: float = 0.0,
    method: str = "opening",
    surface_sigma: float = 1.0,
    surface_band: float = 0.15,
    surface_iterations: int = 2,
    surface_exclude: float | None = None,
) -> np.ndarray:
    """Ground (0) / obstacle (1) by height above a ground estimate on a grid.

    ``method`` "opening" (the first one): the lowest point per ``cell`` is opened (grey erosion
    then dilation) with a ``window``-wide structuring element: objects narrower than the window
    vanish from the estimate while planar slopes survive, so bushes, rocks and logs stand out; but
    it cuts every convex shape narrower than the window too (crests, terrace edges, bumps), whose
    ground then reads as obstacle. "surface": ``ground_surface``, a local plane fitted to the
    lowest points of the cells the opening calls ground, refitted to the cells near it; with
    ``surface_exclude`` not None, every fit leaves out the cells that hold a point higher than
    ``height_threshold`` above the estimate before it, and those within ``surface_exclude`` m.
    Points higher than ``height_threshold`` above the estimate are obstacles; with hysteresis
    (``low_height``, ``grow`` metres) so are the points higher than ``low_height`` in cells
    within ``grow`` of such a point: the low flanks of a bush, which a single threshold would call
    ground. Non-finite points are ground and take no part in the estimate.
    """
    if method not in OBSTACLE_METHODS:
        raise ValueError(
            f"unknown obstacle method '{method}'; known: {', '.join(OBSTACLE_METHODS)}"
        )
    cls = np.zeros(len(xyz), np.uint8)
    finite = np.isfinite(xyz).all(1) if len(xyz) else np.zeros(0, bool)
    if not finite.any():
        return cls
    pts = xyz[finite] if not finite.all() else xyz
    flat, shape, zmin, occupied = _cell_grid(pts, cell)
    if method == "opening":
        ground = _opening(zmin, cell, window)
    else:
        zmax = None
        if surface_exclude is not None:
            zmax = np.full(shape[0] * shape[1], -np.inf)
            np.maximum.at(zmax, flat, pts[:, 2])
            zmax = zmax.reshape(shape)
        ground = ground_surface(zmin, occupied, cell, window, surface_sigma, surface_band,
                                surface_iterations, zmax, height_threshold,
                                surface_exclude)  # fmt: skip
    height = pts[:, 2] - ground.ravel()[flat]
    cls[finite] = _classify_heights(height, flat, shape, cell, height_threshold, low_height, grow)
    return cls


# --------------------------------------------------------------------------------------------
# configuration (validated by the stage's schema; plain dataclasses here)
# --------------------------------------------------------------------------------------------
@dataclass
class DustFilter:
    enabled: bool = True
    """remove dust and outliers from each scan (near points only, see max_range)"""
    max_range: float = 10.0
    """only points closer than this to the sensor are tested (m): dust is a near phenomenon, and
    far returns are too sparse for neighbourhood tests"""
    temporal_radius: float = 0.2
    """temporal consistency: a near point with no point of the neighbouring scans (same LiDAR
    before/after, other LiDARs nearest in time) within this radius (m) is transient: dust.
    0 disables"""
    temporal_scans: int = 2
    """scans of the same LiDAR each side compared with (and of each other LiDAR: the nearest in
    time and its neighbours up to this many minus one): more scans cover more of the surface"""
    radius: float = 0.5
    """open3d radius outlier removal: neighbourhood radius (m)"""
    radius_nb_points: int = 0
    """open3d radius outlier removal: minimum neighbours within radius (0 disables)"""
    statistical_nb_neighbors: int = 0
    """open3d statistical outlier removal: neighbours considered (0 disables)"""
    std_ratio: float = 2.0
    """open3d statistical outlier removal: standard-deviation ratio"""


@dataclass
class CloudParams:
    window_before_s: float = 0.3
    """scans up to this long before the camera time belong to its cloud"""
    window_after_s: float = 1.0
    """scans up to this long after the camera time (they see the terrain ahead closer)"""
    deskew: bool = True
    """motion-compensate each point with its `time` field where present"""
    deskew_slices: int = 16
    """poses interpolated per scan for deskewing (points take the nearest slice)"""
    min_range: float = 1.0
    """range crop, minimum (m, from the sensor)"""
    max_range: float = 80.0
    """range crop, maximum (m)"""
    remove_body: bool = True
    """drop returns inside the vehicle's body box (``vehicle.body_box``, base_link)"""
    dust: DustFilter = field(default_factory=DustFilter)
    """dust and outlier removal per scan"""
    voxel: float = 0.15
    """voxel size (m) of the merged frame cloud; 0 keeps every point"""
    ground_cell: float = 0.25
    """segmentation grid cell (m)"""
    ground_window: float = 4.0
    """width (m) of the opening that removes objects from the ground estimate"""
    obstacle_height: float = 0.165
    """points higher than this above the ground estimate are obstacles (m)"""
    obstacle_low_height: float = 0.02
    """hysteresis: near an obstacle point, points higher than this are obstacles too (m)"""
    obstacle_grow: float = 0.25
    """reach (m) of that neighbourhood; 0 with obstacle_low_height = obstacle_height turns it off"""
    obstacle_method: str = "surface"
    """ground estimate the heights are measured from: "opening" (grey opening of the lowest point
    per cell) or "surface" (a local plane fitted to the ground cells, ``ground_surface``)"""
    surface_sigma: float = 1.0
    """surface: Gaussian radius (m) of the local plane fit"""
    surface_band: float = 0.15
    """surface: cells whose lowest point is at most this high above the estimate are ground (m)"""
    surface_iterations: int = 2
    """surface: fits, each to the ground cells of the previous estimate (the first: the opening)"""
    surface_exclude: float | None = 0.25
    """surface: each fit leaves out the cells holding a point higher than obstacle_height above
    the previous estimate, and the cells within this reach of them (m); null: no such cells left
    out (before issue 17's second pass)"""


# --------------------------------------------------------------------------------------------
# scan processing with a cache: each scan once
# --------------------------------------------------------------------------------------------
@dataclass
class ProcessedScan:
    xyz: np.ndarray  # float32 (M, 3) in odom
    src: np.ndarray  # int32 (M,) index into the LiDAR's concatenated arrays
    counts: dict[str, int]
    keep: np.ndarray  # bool over the raw points of the scan (after all per-scan filters)


class ScanCache:
    """Processes scans on demand, once each, and forgets those that left every window.

    Two cached phases: ``_transformed`` (deskew into odom, range and body filters) and ``get``
    (dust removal, which compares a scan with its neighbours' transformed points).
    """

    share_trees = True
    """dust test against one cached tree per reference scan (False: a tree per test, the previous
    code, which gives the same masks; bench/bench_clouds.py --reference times it)"""

    def __init__(
        self,
        scans: dict[str, LidarScans],
        T_base_lidar: dict[str, np.ndarray],
        poses,
        params: CloudParams,
        body_box: BodyBox | None = None,
    ):
        self.scans = scans
        self.body_box = body_box if body_box is not None else BodyBox()
        self.T_base_lidar = T_base_lidar
        self.poses = poses
        self.p = params
        self._cache: dict[tuple[str, int], ProcessedScan | None] = {}
        self._pre: dict[tuple[str, int], tuple | None] = {}
        # the dust test's, per reference scan
        self._trees: dict[tuple[str, int], ReferenceTree] = {}
        self.processed = 0  # how many scans were processed (tests check: once each)
        self.transformed = 0
        self.skipped_no_pose: list[tuple[str, int]] = []
        self.stats: list[dict] = []
        # per scan: points left after range + body filters, and after dust removal too
        self.keep_flags: dict[tuple[str, int], tuple[np.ndarray, np.ndarray]] = {}

    def get(self, lidar: str, i: int) -> ProcessedScan | None:
        key = (lidar, i)
        if key not in self._cache:
            self._cache[key] = self._process(lidar, i)
        return self._cache[key]

    def evict_before(self, t_ns: int) -> None:
        # keep one scan of margin: the dust filter of the next scan still compares with it
        margin = int(0.2e9)
        for cache in (self._cache, self._pre, self._trees):
            for key in [k for k in cache if self.scans[k[0]].stamp_ns[k[1]] < t_ns - margin]:
                del cache[key]

    def _transformed(self, lidar: str, i: int):
        """(xyz_odom, keep, counts, sensor origin in odom) of a scan, or None without a pose."""
        key = (lidar, i)
        if key in self._pre:
            return self._pre[key]
        self.transformed += 1
        pre, counts = transform_scan(
            self.scans[lidar], i, self.T_base_lidar[lidar], self.poses, self.p, self.body_box
        )
        self._pre[key] = pre
        if pre is None:
            self.skipped_no_pose.append(key)
            self.stats.append(no_pose_row(lidar, i, int(self.scans[lidar].stamp_ns[i]), counts))
        return pre

    def _neighbours(self, lidar: str, i: int) -> list[tuple[str, int]]:
        """The scans a scan's dust test compares with: same LiDAR before/after, others nearest."""
        return scan_neighbours(self.scans, lidar, i, self.p.dust.temporal_scans)

    def _process(self, lidar: str, i: int) -> ProcessedScan | None:
        pre = self._transformed(lidar, i)
        if pre is None:
            return None
        self.processed += 1
        xyz_odom, keep, counts, origin = pre
        refs, trees = [], []
        if uses_neighbours(self.p.dust):
            for key in self._neighbours(lidar, i):
                other = self._transformed(*key)
                if other is not None:
                    refs.append(other[:2])
                    if self.share_trees and key not in self._trees:
                        self._trees[key] = reference_tree(other[0], other[1], other[3], self.p.dust)
                    trees.append(self._trees.get(key))
        trees = trees if self.share_trees else None
        keep, counts = dust_filter(xyz_odom, keep, counts, origin, refs, self.p.dust, trees)
        self.keep_flags[(lidar, i)] = (pre[1].copy(), keep)
        stamp = int(self.scans[lidar].stamp_ns[i])
        self.stats.append({"lidar": lidar, "scan": i, "stamp_ns": stamp, "pose_ok": True, **counts})
        return processed_scan(self.scans[lidar], i, xyz_odom, keep, counts)


# --------------------------------------------------------------------------------------------
# the two phases of a scan's processing, as functions (ScanCache and the process pool share them)
# --------------------------------------------------------------------------------------------
def transform_scan(sc: LidarScans, i: int, T_bl: np.ndarray, poses, p: CloudParams,
                   body_box: BodyBox) -> tuple[tuple | None, dict[str, int]]:  # fmt: skip
    """Scan ``i`` deskewed into odom with the range and body filters: ((xyz_odom float64, keep,
    counts, sensor origin in odom) or None without a pose, counts)."""
    xyz = sc.xyz(i).astype(np.float64)
    counts = {"raw": len(xyz)}
    keep = finite_mask(xyz)
    counts["finite"] = int(keep.sum())
    xyz = np.where(keep[:, None], xyz, 0.0)
    keep &= range_mask(xyz, p.min_range, p.max_range)
    counts["range"] = int(keep.sum())
    xyz_base = xyz @ T_bl[:3, :3].T + T_bl[:3, 3]
    if p.remove_body:
        keep &= outside_box_mask(xyz_base, body_box.min, body_box.max)
    counts["body"] = int(keep.sum())
    # poses at the points' times (deskew) or at the scan stamp
    times = sc.point_times_ns(i) if p.deskew else None
    stamp = int(sc.stamp_ns[i])
    if times is None or len(times) == 0:
        T, ok = poses.interpolate(np.array([stamp]), return_valid=True)
        which = np.zeros(len(xyz), int)
    else:
        t0, t1 = int(times.min()), int(times.max())
        slices = np.linspace(t0, t1, max(2, p.deskew_slices)) if t1 > t0 else np.array([t0])
        T, ok = poses.interpolate(slices.astype(np.int64), return_valid=True)
        which = np.clip(
            np.round((times - t0) / max(1, t1 - t0) * (len(slices) - 1)).astype(int),
            0,
            len(slices) - 1,
        )
    if not ok.all():
        return None, counts
    xyz_odom = np.einsum("nij,nj->ni", T[which, :3, :3], xyz_base) + T[which, :3, 3]
    origin = (T[0] @ T_bl)[:3, 3]
    return (xyz_odom, keep, counts, origin), counts


def no_pose_row(lidar: str, i: int, stamp: int, counts: dict[str, int]) -> dict:
    """The scans.parquet row of a scan without a pose at its time."""
    return {"lidar": lidar, "scan": i, "stamp_ns": stamp, "pose_ok": False, **counts, "dust": 0}


def uses_neighbours(d: DustFilter) -> bool:
    """Whether a scan's dust test reads its neighbouring scans (the temporal test)."""
    return bool(d.enabled and d.temporal_radius > 0)


def scan_neighbours(
    scans: dict[str, LidarScans], lidar: str, i: int, temporal_scans: int
) -> list[tuple[str, int]]:
    """The scans a scan's dust test compares with: same LiDAR before/after, others nearest."""
    n = max(1, temporal_scans)
    near = [j for j in range(i - n, i + n + 1) if j != i]
    out = [(lidar, j) for j in near if 0 <= j < len(scans[lidar])]
    t = scans[lidar].stamp_ns[i]
    for other, sc in scans.items():
        if other != lidar and len(sc):
            j = int(np.argmin(np.abs(sc.stamp_ns - t)))
            for jj in range(j - n + 1, j + n):  # the nearest in time and its neighbours
                if 0 <= jj < len(sc) and abs(int(sc.stamp_ns[jj]) - int(t)) < 0.3e9:
                    out.append((other, jj))
    return out


def dust_filter(
    xyz_odom: np.ndarray,
    keep: np.ndarray,
    counts: dict[str, int],
    origin: np.ndarray,
    refs: list[tuple[np.ndarray, np.ndarray]],
    d: DustFilter,
    ref_trees: list[ReferenceTree] | None = None,
) -> tuple[np.ndarray, dict[str, int]]:
    """The keep-mask after dust removal (a new array) and the counts with ``dust``; ``refs``: the
    (xyz_odom, keep) of the neighbouring scans that have a pose (``scan_neighbours``).

    ``ref_trees``, when given: one ``reference_tree`` per ref, built once per scan by the caller
    and shared by every scan whose test reads it (a scan is the neighbour of ~10 others), instead
    of one tree over the refs' near points per test. The answer is the same: a tested point is
    within ``max_range`` of the origin, so every reference point within ``temporal_radius`` of it
    is among the refs' points within ``max_range + 1`` that the tree per test holds (for
    ``temporal_radius`` <= 1 m; beyond, the tree per test is used), and a shared tree holds every
    point of its scan within ``max_range + 1 + REFERENCE_MARGIN_M`` of that scan's own sensor
    (the tree per test is used too when a ref's sensor was further than the margin from this
    one's)."""
    keep = keep.copy()
    if d.enabled:
        near = keep & (row_norms(xyz_odom - origin) < d.max_range)
        if d.temporal_radius > 0 and refs:
            idx = np.flatnonzero(near)
            reach = d.max_range + 1.0
            if (
                ref_trees is not None
                and d.temporal_radius <= 1.0
                and all(t.covers(origin, d.max_range) for t in ref_trees)
            ):
                # the tree per test would hold the refs' points within reach of the origin:
                # none (and so no evidence: keep) when no ref has a point that near
                trees = [t for t in ref_trees if t.tree.n and t.tree.query(origin, k=1)[0] < reach]
                if trees and len(idx):
                    query = xyz_odom[idx]
                    keys = cell_keys(query, dust_cell(d))
                    seen = np.zeros(len(idx), bool)
                    for ref in trees:
                        todo = np.flatnonzero(~seen)
                        if keys is not None and ref.cells is not None:
                            # a ref point in the same cell is nearer than the radius: seen,
                            # without a tree query (64 % of the queries on a 64-beam drive)
                            same = in_sorted(ref.cells, keys[todo])
                            seen[todo[same]] = True
                            todo = todo[~same]
                        dist, _ = ref.tree.query(query[todo], k=1,
                                                 distance_upper_bound=d.temporal_radius)  # fmt: skip
                        seen[todo[np.isfinite(dist)]] = True
                    keep[idx[~seen]] = False
            else:
                parts = []
                for oxyz, okeep in refs:
                    sel = okeep & (row_norms(oxyz - origin) < reach)
                    parts.append(oxyz[sel])
                keep[
                    idx[transient_mask(xyz_odom[idx], np.concatenate(parts), d.temporal_radius)]
                ] = False
        near &= keep
        idx = np.flatnonzero(near)
        keep[idx[~outlier_mask(xyz_odom[idx], d)]] = False
    return keep, {**counts, "dust": int(keep.sum())}


REFERENCE_MARGIN_M = 5.0
"""How far (m) the sensor of a scan under the dust test may be from a neighbour's for the
neighbour's shared tree to serve it: 0.2-0.3 s apart (``scan_neighbours``) at up to 17-25 m/s."""


CELL_BITS = 21
"""bits per axis of a ``cell_keys`` key (three in an int64): +-2**20 cells of the dust test's
~0.115 m, +-120 km around the odometry origin"""


def dust_cell(d: DustFilter) -> float:
    """The cell edge of the dust test's same-cell shortcut: any two points in one cell are less
    than ``temporal_radius`` apart (the diagonal, with 0.1 % to spare for rounding)."""
    return d.temporal_radius / np.sqrt(3.0) * 0.999


def cell_keys(xyz: np.ndarray, cell: float) -> np.ndarray | None:
    """One int64 key per point for its cell of a grid of ``cell`` m fixed in the odometry frame,
    or None when a point lies beyond the keys' range (``CELL_BITS``) or is not finite."""
    ijk = np.floor(xyz / cell)
    half = 2 ** (CELL_BITS - 1)
    if len(ijk) and not (np.abs(ijk).max() < half):  # also False for NaN
        return None
    ijk = ijk.astype(np.int64) + half
    return (ijk[:, 0] << (2 * CELL_BITS)) | (ijk[:, 1] << CELL_BITS) | ijk[:, 2]


def in_sorted(sorted_keys: np.ndarray, keys: np.ndarray) -> np.ndarray:
    """Whether each of ``keys`` is in ``sorted_keys`` (ascending, unique)."""
    if len(sorted_keys) == 0:
        return np.zeros(len(keys), bool)
    pos = np.minimum(np.searchsorted(sorted_keys, keys), len(sorted_keys) - 1)
    return sorted_keys[pos] == keys


@dataclass
class ReferenceTree:
    """A scan's kept points near its sensor, as the dust test of its neighbours reads them."""

    tree: cKDTree
    origin: np.ndarray
    radius: float
    """the tree holds every kept point within this distance of ``origin``"""
    cells: np.ndarray | None = None
    """the sorted ``cell_keys`` of the same points (``dust_cell``), or None"""

    def covers(self, origin: np.ndarray, max_range: float) -> bool:
        """Whether it holds every kept point within ``max_range + 1`` m of ``origin``."""
        return bool(np.linalg.norm(origin - self.origin) + max_range + 1.0 <= self.radius)


def reference_tree(
    xyz_odom: np.ndarray, keep: np.ndarray, origin: np.ndarray, d: DustFilter
) -> ReferenceTree:
    """A scan's kept points within ``d.max_range + 1 + REFERENCE_MARGIN_M`` of its sensor (the
    only ones a neighbour's dust test can read: 51-60 % of a 64-beam scan's), as the dust test
    of its neighbours reads them (``dust_filter``).

    Built by the sliding-midpoint rule without shrinking the nodes (``balanced_tree`` and
    ``compact_nodes`` off): 1.9x faster to build than scipy's default median splits on a
    71k-point 64-beam scan (11.5 against 22.2 ms, idle machine), with queries as fast; a
    nearest-neighbour distance does not depend on how the tree splits, so the dust test's answer
    is the same."""
    radius = d.max_range + 1.0 + REFERENCE_MARGIN_M
    sel = keep & (row_norms(xyz_odom - origin) < radius)
    points = xyz_odom[sel]
    tree = cKDTree(points, balanced_tree=False, compact_nodes=False)
    keys = cell_keys(points, dust_cell(d)) if d.temporal_radius > 0 else None
    cells = np.unique(keys) if keys is not None else None
    return ReferenceTree(tree, np.asarray(origin, float), radius, cells)


def processed_scan(
    sc: LidarScans, i: int, xyz_odom: np.ndarray, keep: np.ndarray, counts: dict[str, int]
) -> ProcessedScan:
    idx = np.flatnonzero(keep)
    return ProcessedScan(
        xyz_odom[idx].astype(np.float32), (sc.offsets[i] + idx).astype(np.int32), counts, keep
    )


@dataclass
class FrameCloud:
    xyz: np.ndarray
    cls: np.ndarray
    lidar: np.ndarray
    src: np.ndarray
    summary: dict


def build_frame_cloud(
    cache: ScanCache, stamp_ns: int, lidar_ids: list[str], pre_crop=None, crop=None
) -> FrameCloud:
    """Merge the processed scans of every LiDAR in the window around ``stamp_ns``.

    Args:
        pre_crop: optional callable ``xyz_odom -> keep mask`` applied to the merged window before
            downsampling and segmentation (a generous region around the camera's view: the ground
            estimate needs the terrain around what the camera sees, not behind the vehicle).
        crop: optional callable applied after segmentation (the camera's view itself), so a
            frame keeps only what its image can see.
    """
    xyz, lid, src, summary = merge_window(cache, stamp_ns, lidar_ids, pre_crop)
    keep, cls = segment_window(xyz, cache.p)
    xyz, lid, src = xyz[keep], lid[keep], src[keep]
    summary["voxel"] = len(xyz)
    if crop is not None and len(xyz):
        m = crop(xyz)
        xyz, lid, src, cls = xyz[m], lid[m], src[m], cls[m]
    summary["kept"] = len(xyz)
    summary["ground"] = int((cls == GROUND).sum())
    summary["obstacle"] = int((cls == OBSTACLE).sum())
    summary["flags"] = "empty" if len(xyz) == 0 else ""
    return FrameCloud(xyz.astype(np.float32), cls, lid, src.astype(np.int32), summary)


def merge_window(cache: ScanCache, stamp_ns: int, lidar_ids: list[str], pre_crop=None):
    """The processed scans of every LiDAR in the window around ``stamp_ns``, merged in LiDAR then
    scan order and ``pre_crop``-ped: (xyz, lidar index, source index, summary counts)."""
    p = cache.p
    lo = stamp_ns - int(p.window_before_s * 1e9)
    hi = stamp_ns + int(p.window_after_s * 1e9)
    parts, n_scans, n_skipped = [], 0, 0
    for li, lidar in enumerate(lidar_ids):
        st = cache.scans[lidar].stamp_ns
        for i in range(np.searchsorted(st, lo, "left"), np.searchsorted(st, hi, "right")):
            ps = cache.get(lidar, i)
            if ps is None:
                n_skipped += 1
                continue
            n_scans += 1
            parts.append((ps.xyz, np.full(len(ps.xyz), li, np.uint8), ps.src))
    if parts:
        xyz = np.concatenate([a for a, _, _ in parts])
        lid = np.concatenate([b for _, b, _ in parts])
        src = np.concatenate([c for _, _, c in parts])
    else:
        xyz, lid, src = np.zeros((0, 3), np.float32), np.zeros(0, np.uint8), np.zeros(0, np.int32)
    summary = {
        "stamp_ns": int(stamp_ns),
        "scans": n_scans,
        "scans_without_pose": n_skipped,
        "merged": len(xyz),
    }
    if pre_crop is not None and len(xyz):
        m = pre_crop(xyz)
        xyz, lid, src = xyz[m], lid[m], src[m]
    summary["pre_crop"] = len(xyz)
    return xyz, lid, src, summary


def segment_window(xyz: np.ndarray, p: CloudParams) -> tuple[np.ndarray, np.ndarray]:
    """A merged window downsampled (``voxel_keep_first``) and segmented (``segment_ground``) with
    the clouds params: the indices of the points kept and their classes."""
    keep = voxel_keep_first(xyz, p.voxel)
    cls = segment_ground(
        xyz[keep].astype(np.float64),
        p.ground_cell,
        p.ground_window,
        p.obstacle_height,
        p.obstacle_low_height,
        p.obstacle_grow,
        p.obstacle_method,
        p.surface_sigma,
        p.surface_band,
        p.surface_iterations,
        p.surface_exclude,
    )
    return keep, cls


def camera_view_crop(T_odom_cam: np.ndarray, camera, max_range: float, margin_deg: float = 5.0):
    """A crop keeping points in front of the camera, within its field of view plus a margin."""
    T_cam_odom = invert(T_odom_cam)
    R, t = T_cam_odom[:3, :3], T_cam_odom[:3, 3]
    half_h, half_v = (a + np.radians(margin_deg) for a in camera.half_fov())
    # |atan2(x, z)| < h for z > 0 is |x| < z tan(h) (always true from h = 90 deg): no arctan
    # per point (a crop of 820k points: 56 ms against 75-94 ms; the transform is the rest)
    tan_h, tan_v = (np.tan(a) if a < np.pi / 2 else np.inf for a in (half_h, half_v))

    def crop(xyz: np.ndarray) -> np.ndarray:
        # the points as rows x, y, z of a (3, N) array: contiguous rows instead of strided columns
        # (1.44M random points, a microbench: 27 against 105-135 ms, the same mask)
        x, y, z = R @ xyz.T.astype(np.float64) + t[:, None]
        keep = z > 0.05
        keep &= np.abs(x) < z * tan_h
        keep &= np.abs(y) < z * tan_v
        keep &= norms3(x, y, z) < max_range
        return keep

    return crop


def save_frame_cloud(path: Path, fc: FrameCloud) -> None:
    np.savez(path, xyz=fc.xyz, cls=fc.cls, lidar=fc.lidar, src=fc.src)


def load_frame_cloud(path: str | Path) -> dict[str, np.ndarray]:
    path = Path(path)
    if not path.is_file():
        raise InputError(f"frame cloud {path} not found")
    with np.load(path) as z:
        return {k: z[k] for k in z.files}
