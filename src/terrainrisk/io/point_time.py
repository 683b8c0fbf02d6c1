"""Per-point LiDAR time (for deskewing) from the PointCloud2 fields of the common drivers.

``sensors.lidars.<id>.time_field`` names one of ``LAYOUTS`` or ``auto`` (the first layout whose
fields the scans have, in the order of ``LAYOUTS``) or ``none`` (no deskew):

========  =========================  =======================================================
layout    fields                     meaning
========  =========================  =======================================================
velodyne  ``time`` (float)           seconds relative to the header stamp (velodyne_pointcloud)
ouster    ``t`` (uint32)             nanoseconds relative to the header stamp (ouster-ros)
luminar   ``time_sec`` + ``time_nsec``  absolute seconds and nanoseconds
livox     ``timestamp``              absolute, float64 or uint64 ns (livox_ros_driver2; µs on
                                     some firmware)
hesai     ``timestamp`` (float64)    absolute seconds (HesaiLidar_ROS_2.0)
========  =========================  =======================================================

An absolute ``timestamp`` is read in the unit (s, ms, µs, ns) that puts it nearest the scan's
header stamp, so livox and hesai read alike. Absolute times more than ``MAX_CLOCK_OFFSET_NS`` from
the header stamp (a LiDAR clock not synchronised with the recorder's) are used relative to the
scan's first point, anchored at the header stamp, with a warning.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from terrainrisk.core.errors import ConfigError, InputError
from terrainrisk.core.sensors import TIME_FIELDS

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TimeLayout:
    name: str
    fields: tuple[str, ...]
    kind: str  # relative_s | relative_ns | sec_nsec | absolute


LAYOUTS: dict[str, TimeLayout] = {
    "velodyne": TimeLayout("velodyne", ("time",), "relative_s"),
    "ouster": TimeLayout("ouster", ("t",), "relative_ns"),
    "luminar": TimeLayout("luminar", ("time_sec", "time_nsec"), "sec_nsec"),
    "livox": TimeLayout("livox", ("timestamp",), "absolute"),
    "hesai": TimeLayout("hesai", ("timestamp",), "absolute"),
}
SETTINGS = TIME_FIELDS
"""auto, none and the layouts (the schema's list, core.sensors.TIME_FIELDS)"""
MAX_CLOCK_OFFSET_NS = 1_000_000_000
"""absolute point times farther than this from the header stamp are taken as a foreign clock"""
_SCALES = (1e9, 1e6, 1e3, 1.0)  # seconds, ms, µs, ns -> ns


def check_setting(setting: str, key: str) -> None:
    """ConfigError unless ``setting`` is one of ``SETTINGS``."""
    if setting not in SETTINGS:
        raise ConfigError(
            f"params '{key}' is '{setting}'; expected one of {', '.join(SETTINGS)} "
            "(velodyne: time, ouster: t, luminar: time_sec + time_nsec, livox/hesai: timestamp)"
        )


def resolve(setting: str, field_names: Iterable[str], source: str) -> TimeLayout | None:
    """The layout of ``setting`` for scans with ``field_names``; None: no per-point time.

    Raises:
        ConfigError: the setting is unknown.
        InputError: a named layout's fields are not among the scans' fields.
    """
    check_setting(setting, f"{source}.time_field")
    names = list(field_names)
    if setting == "none":
        return None
    if setting == "auto":
        return next((lay for lay in LAYOUTS.values() if set(lay.fields) <= set(names)), None)
    lay = LAYOUTS[setting]
    missing = [f for f in lay.fields if f not in names]
    if missing:
        raise InputError(
            f"{source}: time_field '{setting}' needs field(s) {', '.join(missing)}; the scans have "
            f"{', '.join(names)} (set time_field to auto, none or the layout of these fields)"
        )
    return lay


def point_times_ns(
    layout: TimeLayout, fields: dict[str, np.ndarray], stamp_ns: int
) -> tuple[np.ndarray, bool]:
    """Absolute per-point times (int64 ns) of one scan, and whether they came from a foreign clock
    (absolute times far from ``stamp_ns``, re-anchored at it)."""
    stamp_ns = int(stamp_ns)
    if layout.kind == "relative_s":
        t = fields[layout.fields[0]].astype(np.float64)
        return stamp_ns + np.round(t * 1e9).astype(np.int64), False
    if layout.kind == "relative_ns":
        return stamp_ns + fields[layout.fields[0]].astype(np.int64), False
    if layout.kind == "sec_nsec":
        sec, nsec = (fields[f].astype(np.int64) for f in layout.fields)
        t, span_scale = sec * 1_000_000_000 + nsec, None
    else:  # absolute, unit by magnitude: the one that puts the scan nearest its header stamp
        v = fields[layout.fields[0]]
        if len(v) == 0:
            return np.zeros(0, np.int64), False
        mid = float(np.median(v.astype(np.float64)))
        scale = min(_SCALES, key=lambda s: abs(mid * s - stamp_ns))
        t = _scaled(v, scale)
        span_scale = scale
    if len(t) == 0:
        return t, False
    if abs(int(np.median(t)) - stamp_ns) <= MAX_CLOCK_OFFSET_NS:
        return t, False
    # a foreign clock: the offsets within the scan still hold, anchored at the header stamp
    if span_scale is not None:  # and the unit is the one that gives a scan at most 2 s long
        v = fields[layout.fields[0]]
        span = float(v.max()) - float(v.min())
        span_scale = next((s for s in _SCALES if span * s <= 2e9), 1.0)
        t = _scaled(v, span_scale)
    return stamp_ns + (t - t.min()), True


def _scaled(v: np.ndarray, scale: float) -> np.ndarray:
    if scale == 1.0 and v.dtype.kind in "iu":
        return v.astype(np.int64)
    return np.round(v.astype(np.float64) * scale).astype(np.int64)
