"""Per-point LiDAR time for deskewing, for every common driver layout (``time_field``): tiny bags
written for each layout through extract, the real Luminar recording, and the bad settings."""

from __future__ import annotations

import logging
import re

import numpy as np
import pytest
from real_fixtures import real_fixture
from tinybags import NS, T0, DriveSpec, params_for, point_offsets_s, write_drive

from stages import extract
from terrainrisk.core.config import to_schema
from terrainrisk.core.errors import ConfigError, InputError
from terrainrisk.core.sensors import SensorsConfig
from terrainrisk.io import point_time, pointcloud2
from terrainrisk.io.bags import header_stamp_ns, open_bag
from terrainrisk.io.poses import PoseInterpolator
from terrainrisk.terrain.clouds import CloudParams, LidarScans, ScanCache

LAYOUTS = ["velodyne", "ouster", "livox", "hesai", "luminar"]


def _extract(tmp_path, spec: DriveSpec, time_field=None):
    bag = write_drive(tmp_path / "tiny.bag", spec)
    extra = None
    if time_field is not None:
        extra = {"sensors": {"lidars": {lid: {"time_field": time_field} for lid in spec.lidars}}}
    params = params_for(str(bag), tmp_path, extra)
    out = tmp_path / "ext"
    extract.main(["--params", str(params), "--bag-id", "tiny", "--out", str(out)])
    return out


def _expected(spec: DriveSpec, stamp: int) -> np.ndarray:
    rel = np.delete(point_offsets_s(spec), [3, 5])  # the NaN and the zero point are dropped
    return stamp + np.round(rel * NS).astype(np.int64)


def test_settings_are_the_layouts():
    assert set(point_time.SETTINGS) == {"auto", "none", *point_time.LAYOUTS}


@pytest.mark.parametrize("layout", LAYOUTS)
@pytest.mark.parametrize("setting", ["auto", "preset"])
def test_each_layout_gives_the_written_times(tmp_path, layout, setting):
    spec = DriveSpec(duration_s=0.5, time_layout=layout)
    field = layout if setting == "preset" else None
    out = _extract(tmp_path, spec, field)
    sc = LidarScans.load(out / "scans" / "front", "front", field or "auto")
    assert sc.time_layout is not None
    # livox and hesai share the field `timestamp`: auto finds the first (same reading)
    assert sc.time_layout.name == (layout if layout != "hesai" or field else "livox")
    for i in range(len(sc)):
        t = sc.point_times_ns(i)
        # float64 seconds since 1970 hold ~0.2 us, float64 ns 256 ns: well under a deskew slice
        np.testing.assert_allclose(t - T0, _expected(spec, int(sc.stamp_ns[i])) - T0, atol=1000)


def test_absolute_times_in_microseconds_are_read_as_such():
    stamp = T0 + 123_456_789
    rel = np.array([0.0, 0.05, 0.1])
    us = (stamp + rel * NS) / 1e3
    lay = point_time.LAYOUTS["livox"]
    t, foreign = point_time.point_times_ns(lay, {"timestamp": us}, stamp)
    assert not foreign
    np.testing.assert_allclose(t - stamp, rel * NS, atol=1000)


def test_a_foreign_clock_is_reanchored_at_the_stamp_with_one_warning(tmp_path, caplog):
    spec = DriveSpec(duration_s=0.5, time_layout="luminar", clock_offset_s=-3600.0)
    out = _extract(tmp_path, spec)
    sc = LidarScans.load(out / "scans" / "front", "front")
    with caplog.at_level(logging.WARNING):
        for i in range(len(sc)):
            t = sc.point_times_ns(i)
            np.testing.assert_array_equal(t, _expected(spec, int(sc.stamp_ns[i])))
    warned = [r for r in caplog.records if "another clock" in r.getMessage()]
    assert len(warned) == 1 and "'front'" in warned[0].getMessage()


def test_scans_without_a_time_field_go_without_deskew_with_one_warning_per_lidar(tmp_path, caplog):
    spec = DriveSpec(duration_s=0.5, time_layout="none")
    out = _extract(tmp_path, spec)
    with caplog.at_level(logging.WARNING):
        for lid in spec.lidars:
            sc = LidarScans.load(out / "scans" / lid, lid)
            assert sc.time_layout is None
            assert all(sc.point_times_ns(i) is None for i in range(len(sc)))
    warned = [r.getMessage() for r in caplog.records if "without deskew" in r.getMessage()]
    assert len(warned) == len(spec.lidars)
    assert all(any(f"'{lid}'" in w for w in warned) for lid in spec.lidars)
    # time_field none: the same, by choice, and silent
    caplog.clear()
    sc = LidarScans.load(out / "scans" / "front", "front", "none")
    assert sc.point_times_ns(0) is None and not caplog.records


def test_unknown_time_field_setting_is_a_clear_error():
    sensors = {"lidars": {"front": {"topic": "/p", "frame": "f", "time_field": "velodyn"}}}
    with pytest.raises(ConfigError) as exc:
        to_schema(sensors, SensorsConfig, "sensors")
    msg = str(exc.value)
    assert "sensors.lidars.front.time_field" in msg and "'velodyn'" in msg
    assert all(name in msg for name in LAYOUTS)
    with pytest.raises(ConfigError, match="velodyn"):
        point_time.resolve("velodyn", ["x", "y", "z", "time"], "sensors.lidars.front")


def test_a_layout_whose_fields_the_scans_lack_fails_extract_naming_them(tmp_path):
    spec = DriveSpec(duration_s=0.5, time_layout="velodyne")
    with pytest.raises(InputError) as exc:
        _extract(tmp_path, spec, "ouster")
    msg = str(exc.value)
    assert "time_field 'ouster' needs field(s) t" in msg and "time" in msg
    # the LiDAR whose first scan comes first in the bag is named
    assert re.search(r"sensors\.lidars\.(front|left|right) \(/velodyne_", msg)
    assert not (tmp_path / "ext").exists()


def _luminar_scans() -> LidarScans:
    bag = real_fixture("bags/luminar_truck.bag")
    stamps, parts = [], []
    with open_bag(bag) as b:
        conns = b.require_topic("/luminar_pointcloud", ["sensor_msgs/msg/PointCloud2"])
        for _, _, msg in b.messages(conns):
            fields, _ = pointcloud2.decode(msg)
            stamps.append(header_stamp_ns(msg))
            parts.append(fields)
    offsets = np.concatenate([[0], np.cumsum([len(p["x"]) for p in parts])])
    fields = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    return LidarScans.from_arrays(
        "luminar", np.array(stamps, np.int64), offsets.astype(np.int64), fields
    )


def test_real_luminar_recording_is_timed_and_deskewed():
    sc = _luminar_scans()
    assert len(sc) == 5 and sc.time_layout.name == "luminar"  # found by auto
    for i in range(len(sc)):
        t = sc.point_times_ns(i) - int(sc.stamp_ns[i])
        # the driver stamps a scan with its last point; a sweep lasts ~88 ms
        assert t.max() == 0 and -0.1e9 < t.min() < -0.08e9
    # deskew while driving 10 m/s straight ahead: a point moves by 10 m/s x its time before the
    # scan's last point, relative to the not-deskewed cloud (which takes the pose at the stamp)
    t0, t1 = int(sc.stamp_ns[0]) - NS, int(sc.stamp_ns[-1]) + NS
    ts = np.arange(t0, t1, NS // 100)
    pos = np.stack([10.0 * (ts - t0) / NS, 0 * ts, 0 * ts], 1)
    poses = PoseInterpolator(ts, pos, np.tile([0.0, 0, 0, 1], (len(ts), 1)))
    moved = {}
    for deskew in (True, False):
        p = CloudParams(deskew=deskew, remove_body=False, min_range=0.5, max_range=300.0)
        p.dust.enabled = False
        cache = ScanCache({"luminar": sc}, {"luminar": np.eye(4)}, poses, p)
        moved[deskew] = cache._transformed("luminar", 2)[0]
    t = (sc.point_times_ns(2) - int(sc.stamp_ns[2])) / 1e9
    keep = np.linalg.norm(sc.xyz(2), axis=1) >= 0.5
    dx = (moved[True] - moved[False])[keep]
    # the 16 deskew slices place each point within a slice's motion (~6 cm here)
    np.testing.assert_allclose(dx[:, 0], 10.0 * t[keep], atol=0.06)
    assert np.abs(dx[:, 1:]).max() < 1e-6
