"""Bag opening, PointCloud2 decoding through its fields, image decoding helpers."""

from __future__ import annotations

from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from terrainrisk.core.errors import ConfigError, InputError
from terrainrisk.io import pointcloud2
from terrainrisk.io.bags import bag_paths
from terrainrisk.io.images import (
    FrameSelector,
    encode_compressed,
    jpeg_size,
    png_size,
    raw_to_array,
)


def _cloud(rec: np.ndarray, fields, height=1, row_pad=0, bigendian=False):
    """A PointCloud2-like message (the decoder reads only these attributes)."""
    step = rec.dtype.itemsize
    width = len(rec) // height
    rows = rec.reshape(height, width)
    data = b"".join(r.tobytes() + b"\0" * row_pad for r in rows)
    pf = [SimpleNamespace(name=n, offset=o, datatype=d, count=1) for n, o, d in fields]
    return SimpleNamespace(height=height, width=width, fields=pf, is_bigendian=bigendian, point_step=step,
                           row_step=width * step + row_pad, data=np.frombuffer(data, np.uint8))  # fmt: skip


@pytest.mark.parametrize("bigendian", [False, True])
def test_decode_organised_padded_cloud_any_offsets(bigendian):
    e = ">" if bigendian else "<"
    # padding inside the point (Velodyne-style 16-byte alignment) and at the end of each row
    dt = np.dtype({"names": ["x", "y", "z", "intensity", "ring", "time"],
                   "formats": [e + "f4", e + "f4", e + "f4", e + "f4", e + "u2", e + "f8"],
                   "offsets": [0, 4, 8, 16, 20, 24], "itemsize": 32})  # fmt: skip
    n = 12
    rec = np.zeros(n, dt)
    rec["x"], rec["y"], rec["z"] = np.arange(n) + 1.0, -np.arange(n), 0.5
    rec["intensity"], rec["ring"], rec["time"] = (
        np.arange(n) * 10,
        np.arange(n) % 4,
        np.arange(n) * 1e-3,
    )
    rec["x"][2] = np.nan
    rec["x"][7], rec["y"][7], rec["z"][7] = 0, 0, 0
    fields = [
        ("x", 0, 7),
        ("y", 4, 7),
        ("z", 8, 7),
        ("intensity", 16, 7),
        ("ring", 20, 4),
        ("time", 24, 8),
    ]
    out, dropped = pointcloud2.decode(_cloud(rec, fields, height=3, row_pad=8, bigendian=bigendian))
    keep = np.ones(n, bool)
    keep[[2, 7]] = False
    assert dropped == 2 and list(out) == ["x", "y", "z", "intensity", "ring", "time"]
    for k in out:
        assert out[k].dtype.isnative
        np.testing.assert_array_equal(out[k], rec[k][keep].astype(rec[k].dtype.newbyteorder("=")))
    assert (
        out["x"].dtype == np.float32
        and out["ring"].dtype == np.uint16
        and out["time"].dtype == np.float64
    )


def test_decode_rejects_cloud_without_xyz_and_short_data():
    dt = np.dtype([("x", "<f4"), ("y", "<f4"), ("i", "<f4")])
    msg = _cloud(np.zeros(4, dt), [("x", 0, 7), ("y", 4, 7), ("i", 8, 7)])
    with pytest.raises(InputError, match="lacks field\\(s\\) z; it has x, y, i"):
        pointcloud2.decode(msg, "topic /v")
    dt = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
    msg = _cloud(np.zeros(4, dt), [("x", 0, 7), ("y", 4, 7), ("z", 8, 7)])
    msg.data = msg.data[:-4]
    with pytest.raises(InputError, match="expected 1 rows of 48 bytes"):
        pointcloud2.decode(msg)


def test_image_headers_and_raw_decoding():
    img = np.random.default_rng(0).integers(0, 255, (37, 53, 3), dtype=np.uint8)
    jpg = cv2.imencode(".jpg", img)[1].tobytes()
    png = cv2.imencode(".png", img)[1].tobytes()
    assert jpeg_size(jpg) == (53, 37) and png_size(png) == (53, 37)
    assert jpeg_size(png) is None and png_size(jpg) is None
    enc = encode_compressed(SimpleNamespace(format="jpeg", data=np.frombuffer(jpg, np.uint8)))
    assert (enc.ext, enc.width, enc.height, enc.data) == ("jpg", 53, 37, jpg)
    with pytest.raises(InputError, match="format 'h264' .* is not supported; expected JPEG or PNG"):
        encode_compressed(
            SimpleNamespace(format="h264", data=np.frombuffer(b"\0\0\0\1abc", np.uint8)), "/cam"
        )
    # a raw rgb8 image with row padding (step > width * 3)
    padded = np.zeros((37, 53 * 3 + 5), np.uint8)
    padded[:, : 53 * 3] = img[:, :, ::-1].reshape(37, -1)
    msg = SimpleNamespace(
        encoding="rgb8", height=37, width=53, step=53 * 3 + 5, is_bigendian=0, data=padded.ravel()
    )
    np.testing.assert_array_equal(raw_to_array(msg), img)
    be = SimpleNamespace(
        encoding="mono16",
        height=2,
        width=2,
        step=4,
        is_bigendian=1,
        data=np.frombuffer(np.array([[1, 256], [2, 3]], ">u2").tobytes(), np.uint8),
    )
    np.testing.assert_array_equal(raw_to_array(be), [[1, 256], [2, 3]])


def test_frame_selector_modes():
    st = np.arange(10) * 100_000_000
    sel = FrameSelector("time", min_interval_s=0.3)
    assert [i for i, t in enumerate(st) if sel.offer(int(t))] == [0, 3, 6, 9]
    sel = FrameSelector("every", every=4)
    assert [i for i, t in enumerate(st) if sel.offer(int(t))] == [0, 4, 8]
    track_t = np.array([0, 1_000_000_000])
    sel = FrameSelector(
        "distance", min_distance_m=2.5, track_stamps_ns=track_t, track_pos=[[0, 0, 0], [10, 0, 0]]
    )
    assert [i for i, t in enumerate(st) if sel.offer(int(t))] == [0, 3, 6, 9]  # 1 m per frame
    with pytest.raises(InputError, match="needs an odometry track"):
        FrameSelector("distance")


def test_bag_paths_checks(tmp_path):
    (tmp_path / "a.bag").write_bytes(b"x")
    (tmp_path / "b").mkdir()
    assert bag_paths(str(tmp_path / "a.bag")) == [tmp_path / "a.bag"]
    with pytest.raises(InputError, match="split ROS1 .bag files"):
        bag_paths([str(tmp_path / "a.bag"), str(tmp_path / "b")])
    with pytest.raises(ConfigError, match="empty"):
        bag_paths([])
    with pytest.raises(InputError, match="not found: .*nope.bag"):
        bag_paths(["nope.bag"], "dataset.bags.x.path")
