"""What the LiDARs saw along their own rays: each scan as a range image in its own frame.

A spinning multi-beam LiDAR (a Velodyne) fires columns of beams at fixed elevations; each return
lies on a known ray from the sensor as it was when the column fired. A scan is kept as its
**range image**: one row per beam, one column per firing azimuth, the range of the return (NaN
where there was none), with the sensor's pose in odom at each column's time (the scans are
written in the sensor frame at firing time, so no deskew is needed: the pose per column is it).

Looking a point up in a scan's image finds the four rays that bracket its direction (the two
columns either side of its azimuth, the two beams either side of its elevation) and their
ranges. That answers two questions about the point, with no threshold tied to a site:

- **free**: the space at the point is empty as the LiDARs saw it (``free_space``; the
  ``combined`` occlusion test clears the camera-ray samples the cloud's voxels block where the
  LiDARs saw through them). Two rules (``FREE_RULES``). ``vote``: each scan's ray nearest the
  point's direction (its range image read at the nearest cell) votes where it passes within
  ``max_offset`` of the point (the labels stage: ``ray_voxel``): a return beyond the point says
  empty, one at the point's range says occupied, one before it (the point hidden from that view)
  or none says nothing; free when more scans say empty than occupied. ``all_rays``: the four
  rays around the direction all went on past the point in some scan. The four rays are 0.8 deg
  of azimuth and 0.3-1.3 deg of elevation apart (10-40 cm at 25 m), wider than a grass tuft's
  top: ``all_rays`` clears a sample inside a tuft that one scan of a window straddled, and keeps
  one just above a tuft whose lower rays met the tuft in every scan;
- **hidden from the LiDAR**: the two rays just above its direction ended before it: something
  stands between the sensor and the point (``lidar_verdicts``; the ``lidar_range`` test).

A return is "farther" or "nearer" than the point by more than ``margin`` (m): the ranges' noise,
the drift of the odometry between the scan and the frame, and the point's lift above the ground.
"""

from __future__ import annotations

import logging
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from terrainrisk.core.errors import InputError
from terrainrisk.core.geometry import row_norms
from terrainrisk.terrain.clouds import LazyLidarScans

log = logging.getLogger(__name__)

BEAM_GAP_DEG = 0.05
"""Returns whose elevations (in the sensor frame) differ by less than this are one beam's (the
VLP-32C's beams are 0.33 deg apart at the closest, its elevations exact to 1e-5 deg)."""
MAX_BEAMS = 256
"""More elevation clusters than this: not a spinning multi-beam LiDAR (no range image)."""
CACHE_IMAGES = 256
"""Range images kept per process (a frame's window shares most of its scans with the next's)."""


@dataclass
class BeamLayout:
    """A spinning LiDAR's beams: their elevations (rad, ascending) and the azimuth step (rad)."""

    elevations: np.ndarray
    az_step: float

    @property
    def columns(self) -> int:
        return int(round(2 * np.pi / self.az_step))


def beam_layout(xyz_sensor: np.ndarray, source: str) -> BeamLayout:
    """The beams of a LiDAR from one of its scans (points in the sensor frame)."""
    xyz = np.asarray(xyz_sensor, np.float64)
    xyz = xyz[np.isfinite(xyz).all(1) & (np.linalg.norm(xyz, axis=1) > 0)]
    if len(xyz) < 100:
        raise InputError(f"{source}: a scan of {len(xyz)} points is too few to find the beams")
    el = np.sort(np.arctan2(xyz[:, 2], np.hypot(xyz[:, 0], xyz[:, 1])))
    cut = np.flatnonzero(np.diff(el) > np.radians(BEAM_GAP_DEG)) + 1
    groups = np.split(el, cut)
    if len(groups) > MAX_BEAMS:
        raise InputError(
            f"{source}: the returns fall into {len(groups)} elevations, more than {MAX_BEAMS}; "
            f"labels.occlusion lidar_range and combined expect a spinning multi-beam LiDAR "
            f"(beams at fixed elevations); for another LiDAR set labels.occlusion to spherical "
            f"or voxel"
        )
    elevations = np.array([g.mean() for g in groups])
    if len(groups) > 1:
        # a beam's returns must sit at one elevation, well apart from the next beam's: where the
        # elevations seen from the sensor's origin smear (laser origins off the centre, a raster
        # scanner, ranges of a few metres) the clusters chain into wide bands, and rows of such
        # a "range image" would mix beams and say free space where there is none
        spread = max(float(g[-1] - g[0]) for g in groups)
        spacing = float(np.median(np.diff(elevations)))
        if spread > 0.5 * spacing:
            raise InputError(
                f"{source}: a beam's returns spread over {np.degrees(spread):.2f} deg of elevation "
                f"against {np.degrees(spacing):.2f} deg between beams; labels.occlusion "
                f"lidar_range and combined expect beams at fixed elevations in the sensor frame"
            )
    # the azimuth step: the median gap between neighbouring returns of the fullest beam
    e = np.arctan2(xyz[:, 2], np.hypot(xyz[:, 0], xyz[:, 1]))
    b = np.clip(np.searchsorted((elevations[1:] + elevations[:-1]) / 2, e), 0, len(elevations) - 1)
    fullest = np.bincount(b).argmax()
    az = np.unique(np.round(np.arctan2(xyz[b == fullest, 1], xyz[b == fullest, 0]), 7))
    gaps = np.diff(az)
    gaps = gaps[gaps > 1e-6]
    if len(gaps) == 0:
        raise InputError(f"{source}: cannot find the azimuth step (one beam, one azimuth)")
    return BeamLayout(elevations, float(np.median(gaps)))


@dataclass
class RangeImage:
    """One scan: ``ranges`` (columns, beams; NaN where no return) and, per column, the sensor's
    pose at the time the column fired (``rot``: odom -> sensor, ``origin``: in odom)."""

    ranges: np.ndarray
    pose: np.ndarray
    """(columns, 12): per column ``rot`` (row-major) then ``origin``, one row so that a look-up
    reads a column's pose in one go"""
    layout: BeamLayout
    ref: int
    """a column with returns near the middle of the scan's time: the first guess of a lookup"""

    @property
    def rot(self) -> np.ndarray:
        return self.pose[:, :9].reshape(-1, 3, 3)

    @property
    def origin(self) -> np.ndarray:
        return self.pose[:, 9:]


def range_image(
    xyz_sensor: np.ndarray,
    t_ns: np.ndarray | None,
    stamp_ns: int,
    T_odom_sensor,
    layout: BeamLayout,
) -> RangeImage | None:
    """The range image of a scan: points in the sensor frame at their firing time, their times
    (ns; None: all at ``stamp_ns``), and ``T_odom_sensor(times) -> ((n, 4, 4), valid)``. None
    when the odometry does not cover the scan."""
    return range_images([(xyz_sensor, t_ns, stamp_ns)], T_odom_sensor, layout)[0]


def range_images(scans: list[tuple], T_odom_sensor, layout: BeamLayout) -> list[RangeImage | None]:
    """``range_image`` of each of one LiDAR's ``scans`` (xyz_sensor, t_ns, stamp_ns), the poses of
    all their columns interpolated in one call (most of a pose look-up's time is per call)."""
    cells = [_cells(xyz, t, int(stamp), layout) for xyz, t, stamp in scans]
    T, valid = T_odom_sensor(_column_times(cells, [stamp for *_, stamp in scans]))
    return _with_poses(cells, T, valid, layout)


def _column_times(cells: list[tuple], stamps: list[int]) -> np.ndarray:
    """The times (ns) of every column of the scans (``_cells``), one scan after the other."""
    return np.concatenate(
        [
            int(stamp) + np.round(col_t).astype(np.int64)
            for (*_, col_t), stamp in zip(cells, stamps, strict=True)
        ]
    )


def _with_poses(cells: list[tuple], T_all: np.ndarray, valid_all: np.ndarray, layout: BeamLayout):
    """The scans' range images from their ``_cells`` and the sensor's poses at their columns'
    times (``_column_times``; None for a scan the odometry does not cover)."""
    out = []
    for k, (ranges, count, col_t) in enumerate(cells):
        cols = slice(k * layout.columns, (k + 1) * layout.columns)
        T, valid = T_all[cols], valid_all[cols]
        if not valid[count > 0].all() or not count.any():
            out.append(None)
            continue
        T = np.where(valid[:, None, None], T, T[np.flatnonzero(valid)[0]])
        filled = np.flatnonzero(count)
        ref = int(filled[np.argmin(np.abs(col_t[filled] - np.median(col_t[filled])))])
        pose = np.empty((layout.columns, 12))
        pose[:, :9] = np.transpose(T[:, :3, :3], (0, 2, 1)).reshape(-1, 9)  # odom -> sensor
        pose[:, 9:] = T[:, :3, 3]
        out.append(RangeImage(ranges, pose, layout, ref))
    return out


def _cells(xyz_sensor: np.ndarray, t_ns: np.ndarray | None, stamp_ns: int, layout: BeamLayout):
    """A scan's ranges (columns, beams; float32, NaN: no return), returns per column and each
    column's time relative to ``stamp_ns`` (the mean of its returns'; a column without any: the
    scan's mean)."""
    xyz = np.asarray(xyz_sensor, np.float64)
    r = row_norms(xyz)
    ok = np.isfinite(r) & (r > 0)
    t = np.full(len(r), stamp_ns, np.int64) if t_ns is None else np.asarray(t_ns, np.int64)
    if not ok.all():  # (the extract writes returns only: usually none to drop)
        xyz, r, t = xyz[ok], r[ok], t[ok]
    n_col, el = layout.columns, layout.elevations
    col = np.round(np.arctan2(xyz[:, 1], xyz[:, 0]) / layout.az_step).astype(np.int64) % n_col
    e = np.arcsin(np.clip(xyz[:, 2] / np.maximum(r, 1e-9), -1, 1))
    beam = np.clip(np.searchsorted((el[1:] + el[:-1]) / 2, e), 0, len(el) - 1)
    ranges = np.full(n_col * len(el), np.inf)
    np.minimum.at(ranges, col * len(el) + beam, r)  # two returns in a cell: the nearer
    ranges[~np.isfinite(ranges)] = np.nan
    count = np.bincount(col, minlength=n_col)
    rel = (t - stamp_ns).astype(np.float64)
    mean = rel.mean() if len(rel) else 0.0
    col_t = np.where(count > 0, np.bincount(col, rel, n_col) / np.maximum(count, 1), mean)
    return ranges.reshape(n_col, len(el)).astype(np.float32), count, col_t


def _by_layout(images: list[RangeImage]) -> list[list[RangeImage]]:
    """The images in groups of one beam layout (one LiDAR's), each looked up at once."""
    groups: dict[int, list[RangeImage]] = {}
    for img in images:
        groups.setdefault(id(img.layout), []).append(img)
    return list(groups.values())


PAIRS_PER_CALL = 1 << 18
"""Point-image pairs looked up at once (bounds a look-up's memory to some 100 MB)."""


def _chunks(todo: np.ndarray, images: list[RangeImage]):
    """``todo`` (point indices) in chunks small enough to look up in all ``images`` at once."""
    per_chunk = max(1, PAIRS_PER_CALL // max(1, len(images)))
    for i in range(0, len(todo), per_chunk):
        yield todo[i : i + per_chunk]


def _bracket(images: list[RangeImage], pts: np.ndarray, nearest: bool = False):
    """For points (M, 3) in odom, in each of the images (K, of one beam layout): their range from
    the sensor, the ranges (K * M, 2, 2) of the four rays around their direction (columns either
    side, beams below then above; NaN: no return or outside the beams) and how far apart those
    rays are at the point's range (m, the larger of the column and the beam spacing); with
    ``nearest``, also the range (K * M) of the one of the four nearest the direction (the nearer
    column's nearer beam) and how far from the point that ray passes (m). Pair ``k * M + m`` is
    point m in image k.

    A window holds tens of scans and the points are a few hundred: the arithmetic runs on all
    pairs at once, and only the reads of each image's rows go image by image (a numpy call per
    image for its columns' poses, one for its ranges, instead of the whole look-up per image)."""
    lay = images[0].layout
    n_col, n = lay.columns, len(pts)
    at = np.tile(pts, (len(images), 1))
    rows = [slice(k * n, (k + 1) * n) for k in range(len(images))]
    pose = np.empty((len(at), 12))
    # the column's own pose: guessed from the scan's middle, then taken at that column
    c = [img.ref for img in images]  # per image: its middle column, then each pair's
    for _ in range(2):
        for k, img in enumerate(images):
            pose[rows[k]] = img.pose[c[k]]
        p = np.einsum("mij,mj->mi", pose[:, :9].reshape(-1, 3, 3), at - pose[:, 9:])
        # a NaN point reads column 0 (its beam is NaN, so it stays outside the beams below)
        fc = np.nan_to_num(np.arctan2(p[:, 1], p[:, 0]) / lay.az_step, nan=0.0)
        column = np.round(fc).astype(np.int64) % n_col
        c = [column[s] for s in rows]
    c0 = np.floor(fc).astype(np.int64) % n_col
    c1 = (c0 + 1) % n_col
    r = row_norms(p)
    e = np.arcsin(np.clip(p[:, 2] / np.maximum(r, 1e-9), -1, 1))
    b1 = np.searchsorted(lay.elevations, e)
    inside = (b1 > 0) & (b1 < len(lay.elevations))
    b1 = np.clip(b1, 1, len(lay.elevations) - 1)
    n_beam = len(lay.elevations)
    cells = np.stack(
        [c0 * n_beam + b1 - 1, c0 * n_beam + b1, c1 * n_beam + b1 - 1, c1 * n_beam + b1], 1
    )
    quad = np.empty((len(at), 4), np.float32)
    for k, img in enumerate(images):
        quad[rows[k]] = img.ranges.reshape(-1)[cells[rows[k]]]
    quad = quad.reshape(-1, 2, 2).astype(np.float64)
    quad[~inside] = np.nan
    spacing = r * np.maximum(lay.az_step, lay.elevations[b1] - lay.elevations[b1 - 1])
    if not nearest:
        return r, quad, spacing
    # the ray nearest the direction: the nearer column, the nearer beam (NaN outside the beams),
    # and how far it passes from the point (m; its angular offsets times the point's range)
    frac = fc - np.floor(fc)
    ic = (frac >= 0.5).astype(np.int64)
    ib = (e - lay.elevations[b1 - 1] >= lay.elevations[b1] - e).astype(np.int64)
    near = quad[np.arange(len(quad)), ic, ib]
    offset = r * np.hypot(lay.az_step * np.abs(frac - ic), np.abs(e - lay.elevations[b1 - 1 + ib]))
    return r, quad, spacing, near, offset


FREE_RULES = ("vote", "all_rays")
"""``free_space``'s rules (``labels.lidar_free``; the module's docstring)."""


def free_space(
    images: list[RangeImage],
    pts: np.ndarray,
    margin: float,
    max_spacing: float = np.inf,
    rule: str = "all_rays",
    max_offset: float = np.inf,
) -> np.ndarray:
    """Which points (M, 3; odom) the scans saw through.

    ``rule`` ``all_rays``: in some scan the four rays around the point's direction, no farther
    apart there than ``max_spacing`` (m), all returned farther than the point by more than
    ``margin`` (m). ``vote``: in each scan the ray nearest the point's direction votes if it
    passes within ``max_offset`` (m) of the point: empty when it returned farther than the point
    by more than ``margin``, occupied when it returned within ``margin`` of the point's range (a
    return nearer than that, or none, does not vote); free when the empty votes outnumber the
    occupied (``max_spacing`` unused)."""
    if rule == "vote":
        return _free_by_vote(images, pts, margin, max_offset)
    if rule != "all_rays":
        raise ValueError(
            f"free-space rule '{rule}' unknown; expected one of {', '.join(FREE_RULES)}"
        )
    free = np.zeros(len(pts), bool)
    for group in _by_layout(images):
        for todo in _chunks(np.flatnonzero(~free), group):
            r, quad, spacing = _bracket(group, pts[todo])
            with np.errstate(invalid="ignore"):
                past = (quad > (r + margin)[:, None, None]).all(axis=(1, 2))  # NaN: not past
            past &= spacing <= max_spacing
            free[todo] |= past.reshape(len(group), len(todo)).any(0)
    return free


def _free_by_vote(
    images: list[RangeImage], pts: np.ndarray, margin: float, max_offset: float
) -> np.ndarray:
    """``free_space`` with ``rule`` vote: the nearest ray of every scan votes (all LiDARs')."""
    empty = np.zeros(len(pts), np.int64)
    occupied = np.zeros(len(pts), np.int64)
    for group in _by_layout(images):
        for todo in _chunks(np.arange(len(pts)), group):
            r, _, _, near, offset = _bracket(group, pts[todo], nearest=True)
            with np.errstate(invalid="ignore"):  # NaN (no return, outside the beams): no vote
                votes = offset <= max_offset
                past = votes & (near > r + margin)
                at = votes & (np.abs(near - r) <= margin)
            empty[todo] += past.reshape(len(group), len(todo)).sum(0)
            occupied[todo] += at.reshape(len(group), len(todo)).sum(0)
    return empty > occupied


def lidar_verdicts(
    images: list[RangeImage], pts: np.ndarray, margin: float
) -> tuple[np.ndarray, np.ndarray]:
    """Per point (M, 3; odom), how many scans say it is hidden from their LiDAR (both rays just
    above its direction ended nearer than it by more than ``margin``) and how many say the line to
    it is clear (both went on to at least its range less ``margin``)."""
    hidden = np.zeros(len(pts), np.int64)
    clear = np.zeros(len(pts), np.int64)
    for group in _by_layout(images):
        for todo in _chunks(np.arange(len(pts)), group):
            r, quad, _ = _bracket(group, pts[todo])
            upper = quad[:, :, 1]  # the beam just above the direction, both columns
            with np.errstate(invalid="ignore"):
                is_hidden = (upper < (r - margin)[:, None]).all(1)
                is_clear = (upper >= (r - margin)[:, None]).all(1)
            hidden[todo] += is_hidden.reshape(len(group), len(todo)).sum(0)
            clear[todo] += is_clear.reshape(len(group), len(todo)).sum(0)
    return hidden, clear


class LidarImages(LazyLidarScans):
    """The drive's LiDAR scans as range images (``range_image``), a frame's window at a time;
    opened lazily (the labels stage hands it to its workers by pickling), recent images cached."""

    def __init__(self, scans_dir: Path, T_base_lidar: dict[str, np.ndarray],
                 time_fields: dict[str, str]) -> None:  # fmt: skip
        super().__init__(scans_dir, T_base_lidar, time_fields)
        self._layouts: dict[str, BeamLayout | None] = {}
        self._cache: OrderedDict = OrderedDict()

    def __getstate__(self) -> dict:
        return {**super().__getstate__(), "_layouts": {}, "_cache": OrderedDict()}

    def _layout(self, lid: str) -> BeamLayout | None:
        """The LiDAR's beams, from its fullest scan; None (and a warning, once) where its scans
        are not a spinning multi-beam LiDAR's: it then gives no evidence (the combined test is
        the voxel test with whole voxels where no LiDAR says more)."""
        if lid not in self._layouts:
            sc = self.scans[lid]
            sizes = np.diff(sc.offsets)
            try:
                if not len(sizes) or sizes.max() == 0:
                    raise InputError(f"LiDAR '{lid}': no scan with points to find its beams in")
                self._layouts[lid] = beam_layout(sc.xyz(int(sizes.argmax())), f"LiDAR '{lid}'")
            except InputError as e:
                log.warning("%s; its scans give the occlusion test no evidence", e)
                self._layouts[lid] = None
        return self._layouts[lid]

    def image(self, lid: str, i: int, poses) -> RangeImage | None:
        return self._images({lid: [i]}, poses)[(lid, i)]

    def _images(self, wanted: dict[str, list[int]], poses) -> dict[tuple, RangeImage | None]:
        """The images of each LiDAR's ``wanted`` scans by (lidar, scan), from the cache or built:
        those missing all at once, the poses of their columns in one interpolation (most of its
        time is per call, and a frame needs a few new scans of each LiDAR)."""
        layouts = {lid: self._layout(lid) for lid in wanted}
        missing = {
            lid: [i for i in scans if (lid, i) not in self._cache]
            for lid, scans in wanted.items()
            if layouts[lid] is not None
        }
        missing = {lid: scans for lid, scans in missing.items() if scans}
        if missing:
            cells, times = {}, []
            for lid, scans in missing.items():
                sc = self.scans[lid]
                cells[lid] = [
                    _cells(sc.xyz(i), sc.point_times_ns(i), int(sc.stamp_ns[i]), layouts[lid])
                    for i in scans
                ]
                times.append(_column_times(cells[lid], [int(sc.stamp_ns[i]) for i in scans]))
            T_odom_base, valid = poses.interpolate(np.concatenate(times), return_valid=True)
            first = 0
            for (lid, scans), t in zip(missing.items(), times, strict=True):
                rows = slice(first, first + len(t))
                first += len(t)
                T = T_odom_base[rows] @ self.T_base_lidar[lid]
                images = _with_poses(cells[lid], T, valid[rows], layouts[lid])
                for i, img in zip(scans, images, strict=True):
                    self._cache[(lid, i)] = img
        out = {}
        for lid, scans in wanted.items():
            for i in scans:
                out[(lid, i)] = self._cache.get((lid, i))
                if (lid, i) in self._cache:
                    self._cache.move_to_end((lid, i))
        while len(self._cache) > CACHE_IMAGES:
            self._cache.popitem(last=False)
        return out

    def window(self, stamp_ns: int, before_s: float, after_s: float, poses) -> list[RangeImage]:
        """The images of every LiDAR's scans stamped within [t - before, t + after], and at least
        each LiDAR's scan nearest t; those the odometry does not cover are left out."""
        wanted = {}
        lo, hi = stamp_ns - int(round(before_s * 1e9)), stamp_ns + int(round(after_s * 1e9))
        for lid, sc in self.scans.items():
            st = sc.stamp_ns
            if len(st) == 0:
                continue
            near = int(np.argmin(np.abs(st - stamp_ns)))
            idx = range(np.searchsorted(st, lo, "left"), np.searchsorted(st, hi, "right"))
            wanted[lid] = sorted({near, *idx})
        found = [
            (abs(int(self.scans[lid].stamp_ns[i]) - stamp_ns), lid, i, img)
            for (lid, i), img in self._images(wanted, poses).items()
            if img is not None
        ]
        # nearest in time first (the views most like the camera's), then in a fixed order
        return [img for *_, img in sorted(found, key=lambda f: f[:3])]
