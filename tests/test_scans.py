"""The scan folders extract writes (terrainrisk.io.scans): streamed writing, lazy reading, bad files."""

from __future__ import annotations

import numpy as np
import pytest

from terrainrisk.core.errors import InputError
from terrainrisk.io.scans import BitsWriter, NpyAppender, ScanStore, ScanWriter, npy_header


def _fields(n, seed):
    rng = np.random.default_rng(seed)
    return {
        "x": rng.normal(size=n).astype(np.float32),
        "y": rng.normal(size=n).astype(np.float32),
        "z": rng.normal(size=n).astype(np.float32),
        "ring": rng.integers(0, 32, n).astype(np.uint16),
        "time": rng.random(n).astype(np.float32),
    }


def test_appended_npy_is_a_plain_npy_file(tmp_path):
    w = NpyAppender(tmp_path / "a.npy", np.int32)
    for k in range(4):
        w.append(np.arange(k * 10, k * 10 + k))
    assert w.close() == 6
    a = np.load(tmp_path / "a.npy")
    assert a.dtype == np.int32 and a.tolist() == [10, 20, 21, 30, 31, 32]
    assert np.load(tmp_path / "a.npy", mmap_mode="r").offset == len(npy_header(np.int32, 0)) == 128
    # the header has room for any length a drive can have
    assert len(npy_header(np.dtype("<u8"), 10**18)) == 128


def test_scan_writer_sorts_scans_keeps_point_order_and_selected_fields(tmp_path):
    asked = []
    w = ScanWriter(
        tmp_path / "front",
        "front",
        select=lambda names: asked.append(names) or ["x", "y", "z", "time"],
    )
    scans = {30: _fields(5, 3), 10: _fields(7, 1), 20: _fields(0, 2)}
    for st, f in scans.items():  # out of stamp order
        w.add(st, f, dropped=st // 10)
    summary = w.close()
    assert asked == [["x", "y", "z", "ring", "time"]]
    assert summary == {
        "scans": 3,
        "points": 12,
        "dropped": 6,
        "fields": {"x": "float32", "y": "float32", "z": "float32", "time": "float32"},
        "fields_not_written": ["ring"],
    }
    assert sorted(p.name for p in (tmp_path / "front").iterdir()) == [
        "dropped.npy", "offsets.npy", "stamp_ns.npy", "time.npy", "x.npy", "y.npy", "z.npy"]  # fmt: skip
    ss = ScanStore.open(tmp_path / "front")
    assert ss.stamp_ns.tolist() == [10, 20, 30] and ss.offsets.tolist() == [0, 7, 7, 12]
    assert ss.dropped.tolist() == [1, 2, 3] and ss.field_names == ["time", "x", "y", "z"]
    for i, st in enumerate([10, 20, 30]):
        got = ss.scan(i)
        for k in ("x", "y", "z", "time"):
            np.testing.assert_array_equal(got[k], scans[st][k])
    assert ss.xyz(2).shape == (5, 3) and ss.xyz(2).dtype == np.float32
    assert ss.nearest(24) == 1 and ss.nearest(26) == 2 and ss.nearest(-5) == 0
    np.testing.assert_array_equal(ss.column("x")[7:], scans[30]["x"])


def test_lazy_reads_equal_the_arrays_in_memory(tmp_path):
    w = ScanWriter(tmp_path / "s", "s")
    parts = [_fields(n, n) for n in (4, 9, 1, 6)]
    for k, f in enumerate(parts):
        w.add(k, f, 0)
    w.close()
    disk = ScanStore.open(tmp_path / "s")
    mem = ScanStore.from_arrays(
        range(4), disk.offsets, {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    )
    for i in range(4):
        for k in parts[0]:
            a, b = disk.scan(i)[k], mem.scan(i)[k]
            assert a.dtype == b.dtype
            np.testing.assert_array_equal(a, b)


def test_scan_writer_rejects_changing_and_clashing_fields(tmp_path):
    w = ScanWriter(tmp_path / "a", "LiDAR 'a'")
    w.add(1, _fields(3, 0), 0)
    f = _fields(3, 1)
    f["ring"] = f["ring"].astype(np.uint8)
    with pytest.raises(InputError, match="LiDAR 'a': scan 1 has fields"):
        w.add(2, f, 0)
    w2 = ScanWriter(tmp_path / "b", "LiDAR 'b'")
    with pytest.raises(InputError, match="clash with the scan folder's own arrays"):
        w2.add(1, {**_fields(2, 0), "offsets": np.zeros(2, np.float32)}, 0)
    w3 = ScanWriter(tmp_path / "c", "LiDAR 'c'")
    with pytest.raises(InputError, match="not usable as file names"):
        w3.add(1, {**_fields(2, 0), "../up": np.zeros(2, np.float32)}, 0)


def test_bad_scan_folders_name_what_is_wrong(tmp_path):
    with pytest.raises(InputError, match="not found; run the extract stage"):
        ScanStore.open(tmp_path / "none")
    np.savez(tmp_path / "old.npz", x=np.zeros(1))
    with pytest.raises(InputError, match="older extract.*dvc repro extract"):
        ScanStore.open(tmp_path / "old")
    w = ScanWriter(tmp_path / "s", "s")
    w.add(1, _fields(5, 0), 0)
    w.close()
    (tmp_path / "s" / "offsets.npy").unlink()
    with pytest.raises(InputError, match=r"lacks offsets\.npy; it has"):
        ScanStore.open(tmp_path / "s")
    np.save(tmp_path / "s" / "offsets.npy", np.array([0, 4]))
    with pytest.raises(InputError, match="do not match 1 scans / 5 points"):
        ScanStore.open(tmp_path / "s")
    np.save(tmp_path / "s" / "offsets.npy", np.array([0, 5]))
    (tmp_path / "s" / "y.npy").write_bytes(b"garbage")
    with pytest.raises(InputError, match="unreadable"):
        ScanStore.open(tmp_path / "s")
    with open(
        tmp_path / "s" / "y.npy", "wb"
    ) as fh:  # a header that promises more than the file has
        fh.write(npy_header(np.float32, 5) + b"\0" * 8)
    with pytest.raises(InputError, match="unreadable|truncated"):
        ScanStore.open(tmp_path / "s").read("y", 0, 5)


def test_bits_writer_streams_like_packbits(tmp_path):
    rng = np.random.default_rng(0)
    parts = [rng.random(n) < 0.5 for n in (3, 13, 0, 7, 9, 1)]
    w = BitsWriter(tmp_path / "b.npy")
    for p in parts:
        w.append(p)
    w.append_zeros(5)
    want = np.concatenate([*parts, np.zeros(5, bool)])
    assert w.close() == len(want)
    np.testing.assert_array_equal(np.load(tmp_path / "b.npy"), np.packbits(want))
