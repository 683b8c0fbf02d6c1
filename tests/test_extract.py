"""Stage `extract` on tiny bags written with rosbags: outputs, selection, formats, bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
import yaml
from tinybags import (
    LIDARS,
    T0,
    DriveSpec,
    T_base,
    image_pixels,
    params_for,
    scan_fields,
    write_drive,
)

from stages import extract
from terrainrisk.core.camera import CameraModel
from terrainrisk.core.errors import ConfigError, InputError
from terrainrisk.io.bags import open_bag
from terrainrisk.io.scans import ScanStore
from terrainrisk.io.tf import load_transforms

ROOT = Path(__file__).resolve().parent.parent


def run_extract(tmp_path, bag, *overrides, extra=None, replace=None, out="ext"):
    params = params_for(str(bag), tmp_path, extra, replace)
    extract.main(
        ["--params", str(params), "--bag-id", "tiny", "--out", str(tmp_path / out), *overrides]
    )
    return tmp_path / out


@pytest.fixture(scope="module")
def ros1_drive(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("drive")
    bag = write_drive(tmp / "tiny.bag")
    out = run_extract(tmp, bag)
    return bag, out


def test_outputs_of_a_simulator_style_ros1_bag(ros1_drive):
    bag, out = ros1_drive
    frames = pd.read_parquet(out / "frames.parquet")
    # 20 frames at 10 Hz thinned to >= 0.2 s apart: every second frame
    assert len(frames) == 10
    assert frames.stamp_ns.dtype == np.int64
    assert (np.diff(frames.stamp_ns) == 200_000_000).all()
    assert frames.stamp_ns.iloc[0] == T0
    assert {
        "stamp_ns",
        "file",
        "bytes",
        "width",
        "height",
        "encoding",
        "bag_time_ns",
        "index",
    } <= set(frames.columns)
    assert (frames.width == 48).all() and (frames.height == 30).all()
    assert frames["index"].tolist() == list(range(0, 20, 2))
    # JPEG kept byte-for-byte: the file is exactly what the bag holds
    with open_bag(bag) as b:
        conns = b.require_topic(
            "/camera/front/image_raw/compressed", ["sensor_msgs/msg/CompressedImage"]
        )
        raw = {
            int(m.header.stamp.sec) * 10**9 + int(m.header.stamp.nanosec): bytes(m.data)
            for _, _, m in b.messages(conns)
        }
    for row in frames.itertuples():
        assert row.file == f"images/{row.stamp_ns}.jpg"
        data = (out / row.file).read_bytes()
        assert data == raw[row.stamp_ns] and len(data) == row.bytes
    assert sorted(p.name for p in (out / "images").iterdir()) == sorted(
        Path(f).name for f in frames.file
    )

    cam = CameraModel.load(out / "camera.yaml")
    assert (cam.width, cam.height, cam.frame_id, cam.distortion_model) == (
        48,
        30,
        "camera_front_optical",
        "plumb_bob",
    )
    assert cam.K[0, 0] == pytest.approx(0.5 * 48 / np.tan(np.radians(40)))
    assert cam.D.tolist() == [-0.05, 0.01, 0.0005, -0.0003, 0.0]

    tr = load_transforms(out / "transforms.yaml")
    assert tr["base_frame"] == "base_link"
    # camera mount is a chain base_link -> camera_front -> camera_front_optical: composed
    np.testing.assert_allclose(
        tr["camera"]["T_base_frame"], T_base("camera_front_optical"), atol=1e-12
    )
    assert tr["camera"]["frame"] == "camera_front_optical"
    for lid, frame in LIDARS.items():
        assert tr["lidars"][lid]["frame"] == frame
        np.testing.assert_allclose(tr["lidars"][lid]["T_base_frame"], T_base(frame), atol=1e-12)
    assert tr["pose_frame"]["frame"] == "velodyne_front"
    np.testing.assert_allclose(
        tr["pose_frame"]["T_base_frame"], T_base("velodyne_front"), atol=1e-12
    )
    assert set(tr["static_frames"]) == {
        "base_link",
        *(m for m in ("camera_front", "camera_front_optical")),
        *LIDARS.values(),
    }


def test_scans_keep_the_used_fields_and_the_point_order(ros1_drive):
    _, out = ros1_drive
    spec = DriveSpec()
    for lid in LIDARS:
        ss = ScanStore.open(out / "scans" / lid)
        assert len(ss) == 20
        assert (np.diff(ss.stamp_ns) > 0).all() and ss.stamp_ns[0] == T0
        assert ss.offsets.dtype == np.int64 and ss.offsets[-1] == 20 * 62
        assert (ss.dropped == 2).all()  # one NaN and one zero point per scan
        # x, y, z and the point time; intensity and ring are not read downstream
        assert sorted(ss.field_names) == ["time", "x", "y", "z"]
        assert ss.dtypes["x"] == np.float32 and ss.dtypes["time"] == np.float32
        for s in (0, 7, 19):
            want = scan_fields(s * 10 + len(lid), spec)
            keep = np.ones(spec.points, bool)
            keep[[3, 5]] = False
            got = ss.scan(s)
            for k in got:
                np.testing.assert_array_equal(got[k], want[k][keep])
        assert ss.xyz(0).shape == (62, 3)


def test_manifest_describes_bag_topics_and_outputs(ros1_drive):
    bag, out = ros1_drive
    m = json.loads((out / "manifest.json").read_text())
    assert m["bag"]["storage"] == "ros1" and m["bag"]["ros_version"] == 1
    assert m["bag"]["bytes"] == bag.stat().st_size and m["bag"]["paths"] == [str(bag)]
    assert m["topics"]["/camera/front/image_raw/compressed"]["count"] == 20
    assert (
        m["topics"]["/camera/front/image_raw/compressed"]["type"]
        == "sensor_msgs/msg/CompressedImage"
    )
    assert m["topics"]["/lio_sam/mapping/odometry"]["count"] == 41
    assert m["topics"]["/velodyne_left/velodyne_points"]["first_ns"] == T0 + 2000
    assert m["frames"]["available"] == 20 and m["frames"]["selected"] == 10
    assert m["scans"]["front"] == {"folder": "scans/front/", "mode": "reference", "scans": 20,
        "points": 1240, "dropped": 40,
        "fields": {"x": "float32", "y": "float32", "z": "float32", "time": "float32"},
        "fields_not_written": ["intensity", "ring"]}  # fmt: skip


@pytest.mark.parametrize(
    ("mode", "expect"),
    [
        ("select.mode=every select.every=3", list(range(0, 20, 3))),
        ("select.mode=distance select.min_distance_m=2.0", list(range(0, 20, 5))),
    ],
)
def test_frame_selection_modes(tmp_path, mode, expect):
    bag = write_drive(tmp_path / "d.bag", DriveSpec(lidars={"front": "velodyne_front"}, points=8))
    out = run_extract(tmp_path, bag, *[f"extract.{kv}" for kv in mode.split()],
                      replace={"sensors.lidars": {"front": {"topic": "/velodyne_front/velodyne_points", "frame": "velodyne_front"}}})  # fmt: skip
    frames = pd.read_parquet(out / "frames.parquet")
    assert frames["index"].tolist() == expect


def test_time_selection_tolerates_stamp_jitter(tmp_path):
    bag = write_drive(
        tmp_path / "d.bag", DriveSpec(camera_stamp_jitter_ns=-4_000_000, lidars={}, points=8)
    )
    out = run_extract(tmp_path, bag, replace={"sensors.lidars": {}})
    assert len(pd.read_parquet(out / "frames.parquet")) == 10


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_ros2_bags_give_the_same_outputs(tmp_path, ros1_drive, storage):
    _, out1 = ros1_drive
    bag = write_drive(tmp_path / "ros2", DriveSpec(ros2=True, storage=storage))
    out = run_extract(tmp_path, bag)
    f1, f2 = pd.read_parquet(out1 / "frames.parquet"), pd.read_parquet(out / "frames.parquet")
    pd.testing.assert_frame_equal(
        f1.drop(columns=["bag_time_ns"]), f2.drop(columns=["bag_time_ns"])
    )
    for f in f1.file:
        assert (out1 / f).read_bytes() == (out / f).read_bytes()
    assert yaml.safe_load((out / "camera.yaml").read_text()) == yaml.safe_load(
        (out1 / "camera.yaml").read_text()
    )
    assert (out / "transforms.yaml").read_text() == (out1 / "transforms.yaml").read_text()
    s1, s2 = ScanStore.open(out1 / "scans/left"), ScanStore.open(out / "scans/left")
    assert s1.field_names == s2.field_names
    for k in s1.field_names:
        np.testing.assert_array_equal(s1.column(k), s2.column(k))
    m = json.loads((out / "manifest.json").read_text())
    assert m["bag"]["storage"] == storage and m["bag"]["ros_version"] == 2


@pytest.mark.parametrize("enc", ["rgb8", "bgr8", "mono8", "mono16", "bayer_rggb8", "png"])
def test_raw_and_png_images_are_written_losslessly(tmp_path, enc):
    bag = write_drive(tmp_path / "d.bag", DriveSpec(image=enc, lidars={}, duration_s=0.4))
    out = run_extract(tmp_path, bag, replace={"sensors.lidars": {}})
    frames = pd.read_parquet(out / "frames.parquet")
    assert (
        len(frames) == 2
        and (frames.encoding.str.contains("png") if enc == "png" else frames.encoding == enc).all()
    )
    for row in frames.itertuples():
        assert row.file.endswith(".png")
        img = cv2.imread(str(out / row.file), cv2.IMREAD_UNCHANGED)
        bgr = image_pixels(row.index, DriveSpec())
        if enc in ("rgb8", "bgr8", "png"):
            np.testing.assert_array_equal(img, bgr)
        elif enc == "mono8":
            np.testing.assert_array_equal(img, bgr[:, :, 1])
        elif enc == "mono16":
            assert img.dtype == np.uint16
            np.testing.assert_array_equal(img, bgr[:, :, 1].astype(np.uint16) * 257)
        else:
            np.testing.assert_array_equal(img, cv2.cvtColor(bgr[:, :, 1], cv2.COLOR_BayerBG2BGR))


def test_calibration_from_config_instead_of_camera_info(tmp_path):
    bag = write_drive(tmp_path / "d.bag", DriveSpec(camera_info=False, lidars={}, duration_s=0.4))
    cal = {
        "width": 48,
        "height": 30,
        "K": [[50, 0, 24], [0, 50, 15], [0, 0, 1]],
        "D": [0.1, 0, 0, 0],
        "distortion_model": "equidistant",
    }
    out = run_extract(
        tmp_path,
        bag,
        extra={"sensors": {"camera": {"calibration": cal, "info_topic": None}}},
        replace={"sensors.lidars": {}},
    )
    cam = CameraModel.load(out / "camera.yaml")
    assert (
        cam.distortion_model == "equidistant"
        and cam.K[0, 0] == 50
        and cam.frame_id == "camera_front_optical"
    )
    # and as a file path
    (tmp_path / "cal.yaml").write_text(yaml.safe_dump(cal))
    out = run_extract(
        tmp_path,
        bag,
        extra={"sensors": {"camera": {"calibration": str(tmp_path / "cal.yaml")}}},
        replace={"sensors.lidars": {}},
        out="e2",
    )
    assert CameraModel.load(out / "camera.yaml").D.tolist() == [0.1, 0, 0, 0]


def test_split_ros1_files_read_as_one(tmp_path):
    a = write_drive(
        tmp_path / "a.bag", DriveSpec(duration_s=1.0, lidars={"front": "velodyne_front"})
    )
    # a second file holding only later camera frames
    from rosbags.rosbag1 import Writer

    from terrainrisk.io.bags import ros1_typestore

    store = ros1_typestore()
    b = tmp_path / "b.bag"
    with open_bag(a) as bag, Writer(b) as w:
        conns = bag.require_topic(
            "/camera/front/image_raw/compressed", ["sensor_msgs/msg/CompressedImage"]
        )
        c = w.add_connection(
            "/camera/front/image_raw/compressed", "sensor_msgs/msg/CompressedImage", typestore=store
        )
        for _, t, msg in bag.messages(conns):
            msg.header.stamp.sec += 1
            w.write(c, t + 10**9, store.serialize_ros1(msg, "sensor_msgs/msg/CompressedImage"))
    out = run_extract(
        tmp_path,
        a,
        # b holds camera frames only, past the odometry of a: keep frames outside its span
        "extract.select.odometry_span=false",
        extra={
            "dataset": {"bags": {"tiny": {"path": [str(a), str(b)]}}},
        },
        replace={
            "sensors.lidars": {
                "front": {"topic": "/velodyne_front/velodyne_points", "frame": "velodyne_front"}
            }
        },
    )
    frames = pd.read_parquet(out / "frames.parquet")
    assert len(frames) == 10 and frames.stamp_ns.iloc[-1] == T0 + 1_800_000_000
    assert len(json.loads((out / "manifest.json").read_text())["bag"]["paths"]) == 2


# --- bad input ---------------------------------------------------------------------------------


def _error(tmp_path, bag, *overrides, extra=None, replace=None, out="bad"):
    with pytest.raises((InputError, ConfigError)) as exc:
        run_extract(tmp_path, bag, *overrides, extra=extra, replace=replace, out=out)
    assert not (tmp_path / out).exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(f".{out}")]  # no temp left
    return str(exc.value)


@pytest.fixture(scope="module")
def small_bag(tmp_path_factory):
    return write_drive(
        tmp_path_factory.mktemp("small") / "s.bag", DriveSpec(duration_s=0.4, points=8)
    )


def test_absent_topic_lists_the_topics_of_the_bag(tmp_path, small_bag):
    msg = _error(tmp_path, small_bag, "sensors.camera.image_topic=/nope")
    assert (
        "'/nope' not found" in msg
        and "/camera/front/camera_info [sensor_msgs/msg/CameraInfo, 4]" in msg
    )
    assert "/velodyne_front/velodyne_points [sensor_msgs/msg/PointCloud2" in msg


def test_topic_of_wrong_type(tmp_path, small_bag):
    msg = _error(tmp_path, small_bag, "sensors.lidars.front.topic=/lio_sam/mapping/odometry")
    assert "has type nav_msgs/msg/Odometry; expected sensor_msgs/msg/PointCloud2" in msg


def test_unsupported_image_encoding(tmp_path):
    bag = write_drive(tmp_path / "y.bag", DriveSpec(image="yuv422", lidars={}, duration_s=0.2))
    msg = _error(tmp_path, bag, replace={"sensors.lidars": {}})
    assert "encoding 'yuv422' is not supported" in msg and "rgb8" in msg


def test_missing_transform_lists_the_frames(tmp_path, small_bag):
    msg = _error(tmp_path, small_bag, "sensors.lidars.front.frame=velodyne_top")
    assert "'velodyne_top'" in msg and "velodyne_left" in msg and "camera_front_optical" in msg


def test_cloud_without_xyz(tmp_path):
    bag = write_drive(
        tmp_path / "c.bag", DriveSpec(lidar_fields=("x", "y", "intensity"), duration_s=0.2)
    )
    msg = _error(tmp_path, bag)
    assert "lacks field(s) z" in msg and "intensity" in msg


def test_truncated_bag(tmp_path, small_bag):
    data = small_bag.read_bytes()
    bad = tmp_path / "trunc.bag"
    bad.write_bytes(data[: len(data) // 2])
    msg = _error(tmp_path, bad)
    assert "trunc.bag" in msg


def test_empty_and_non_bag_files_and_unknown_ids(tmp_path, small_bag):
    (tmp_path / "empty.bag").write_bytes(b"")
    assert "empty (0 bytes)" in _error(tmp_path, tmp_path / "empty.bag")
    (tmp_path / "text.bag").write_text("this is not a bag\n")
    assert "cannot be read as a ROS bag" in _error(tmp_path, tmp_path / "text.bag")
    assert "not found" in _error(tmp_path, tmp_path / "missing.bag")
    params = params_for(str(small_bag), tmp_path)
    with pytest.raises(
        ConfigError, match="bag id 'other' is not configured; dataset.bags has: tiny"
    ):
        extract.main(["--params", str(params), "--bag-id", "other", "--out", str(tmp_path / "x")])
    with pytest.raises(ConfigError, match="extract.select.mode"):
        run_extract(tmp_path, small_bag, "extract.select.mode=sometimes")


def test_failure_keeps_the_previous_output(tmp_path, small_bag):
    out = run_extract(tmp_path, small_bag, out="keep")
    before = sorted(p.name for p in out.rglob("*"))
    with pytest.raises(InputError):
        run_extract(tmp_path, small_bag, "sensors.camera.image_topic=/nope", out="keep")
    assert sorted(p.name for p in out.rglob("*")) == before


def test_cli_prints_one_line_error_and_exits_2(tmp_path, small_bag):
    params = params_for(str(small_bag), tmp_path)
    r = subprocess.run(
        [sys.executable, "-m", "stages.extract", "--params", str(params), "--bag-id", "tiny", "--out", str(tmp_path / "o"),
         "sensors.camera.info_topic=/camera/info"],
        cwd=ROOT, capture_output=True, text=True,
    )  # fmt: skip
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
    assert (
        len(lines) == 1 and "'/camera/info' not found" in lines[0] and "Traceback" not in r.stderr
    )


def test_scan_fields_adds_fields_and_names_a_missing_one(tmp_path):
    bag = write_drive(tmp_path / "d.bag", DriveSpec(lidars={"front": "velodyne_front"}, points=8))
    one = {
        "sensors.lidars": {
            "front": {"topic": "/velodyne_front/velodyne_points", "frame": "velodyne_front"}
        }
    }
    out = run_extract(tmp_path, bag, "extract.scan_fields=[ring]", replace=one)
    ss = ScanStore.open(out / "scans" / "front")
    assert (
        sorted(ss.field_names) == ["ring", "time", "x", "y", "z"] and ss.dtypes["ring"] == np.uint16
    )
    with pytest.raises(
        InputError, match="'extract.scan_fields' asks for reflectivity.*its fields are x, y, z"
    ):
        run_extract(tmp_path, bag, "extract.scan_fields=[reflectivity]", replace=one, out="b")
    with pytest.raises(ConfigError, match="extract.scan_fields"):
        run_extract(tmp_path, bag, "extract.scan_fields=[x]", replace=one, out="c")
    assert not (tmp_path / "b").exists() and not (tmp_path / "c").exists()  # nothing half-written
