"""Scans referenced in the bag (``extract.scans: reference``) read exactly as copied scans, and a
bag that moved, went or changed after extract is a clear error; what cannot be referenced is
copied."""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag1 import Writer
from tinybags import DriveSpec, params_for, write_drive

from stages import extract
from terrainrisk.core.errors import ConfigError, InputError
from terrainrisk.io import pointcloud2
from terrainrisk.io.bag_index import NotReferencable, file_fingerprint, pointcloud2_refs
from terrainrisk.io.bags import header_stamp_ns, open_bag, ros1_typestore
from terrainrisk.io.scans import (
    ScanStore,
    ScanWriter,
    plan_reference,
    valid_counts,
    write_reference,
)

TOPIC = "/lidar/points"
PC2 = "sensor_msgs/msg/PointCloud2"


def run_extract(tmp_path, bag, *overrides, out="ext", extra=None):
    params = params_for(str(bag), tmp_path, extra)
    extract.main(
        ["--params", str(params), "--bag-id", "tiny", "--out", str(tmp_path / out), *overrides]
    )
    return tmp_path / out


def assert_same_reads(a: ScanStore, b: ScanStore) -> None:
    """Every per-scan array, every field of every scan, and ranges across scans, byte for byte."""
    assert a.field_names == b.field_names and a.dtypes == b.dtypes
    for k in ("stamp_ns", "offsets", "dropped"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
    for i in range(len(a)):
        sa, sb = a.scan(i), b.scan(i)
        for k in a.field_names:
            assert sa[k].dtype == sb[k].dtype and sa[k].tobytes() == sb[k].tobytes(), (i, k)
        assert a.xyz(i).tobytes() == b.xyz(i).tobytes()
    for k in a.field_names:
        assert np.asarray(a.column(k)).tobytes() == b.column(k).tobytes()
        n = a.n_points
        for lo, hi in ((0, n), (n // 3, 2 * n // 3 + 1), (1, 2), (n, n)):
            assert a.read(k, lo, hi).tobytes() == b.read(k, lo, hi).tobytes(), (k, lo, hi)


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    """The tiny drive (each scan with a NaN point and a (0, 0, 0) point) extracted both ways."""
    tmp = tmp_path_factory.mktemp("ref")
    bag = write_drive(tmp / "d.bag", DriveSpec(points=300))
    ref = run_extract(tmp, bag, out="ref")
    copy = run_extract(tmp, bag, "extract.scans=copy", out="copy")
    return tmp, bag, ref, copy


def test_reference_and_copy_read_alike(drive):
    _, _, ref, copy = drive
    mr = json.loads((ref / "manifest.json").read_text())
    mc = json.loads((copy / "manifest.json").read_text())
    assert {v["mode"] for v in mr["scans"].values()} == {"reference"}
    assert {v["mode"] for v in mc["scans"].values()} == {"copy"}
    for lid in ("front", "left", "right"):
        a, b = ScanStore.open(copy / "scans" / lid), ScanStore.open(ref / "scans" / lid)
        assert b.referenced and not a.referenced
        assert (a.dropped == 2).all()  # the NaN and the zero point of each scan
        assert_same_reads(a, b)
        assert not list((ref / "scans" / lid).glob("x.npy"))  # no point copied
    strip = {k: v for k, v in mr.items() if k != "scans"}
    assert strip == {k: v for k, v in mc.items() if k != "scans"}  # the rest is the same
    for lid, v in mr["scans"].items():
        assert {**v, "mode": "copy"} == mc["scans"][lid]


def test_bag_renamed_or_deleted_after_extract_is_an_error(tmp_path):
    bag = write_drive(tmp_path / "d.bag", DriveSpec(points=30))
    out = run_extract(tmp_path, bag)
    bag.rename(tmp_path / "elsewhere.bag")
    with pytest.raises(InputError, match=r"d\.bag.*which is not found.*put the bag back there, or "
                       r"re-run the extract stage.*extract\.scans: copy"):  # fmt: skip
        ScanStore.open(out / "scans/front")
    (tmp_path / "elsewhere.bag").rename(bag)
    assert ScanStore.open(out / "scans/front").n_points > 0
    bag.unlink()
    with pytest.raises(InputError, match="not found"):
        ScanStore.open(out / "scans/left")


def test_bag_moved_deleted_or_changed_is_an_error(drive, tmp_path):
    tmp, bag, ref, _ = drive
    moved = tmp_path / "moved.bag"
    shutil.copyfile(bag, moved)
    folder = tmp_path / "ref"
    shutil.copytree(ref, folder)
    meta = json.loads((folder / "scans/front/reference.json").read_text())
    assert meta["bag"]["files"][0]["path"] == str(bag)
    # the bag gone from where extract found it
    _point_reference_at(folder / "scans/front", tmp_path / "gone.bag")
    with pytest.raises(InputError, match=r"gone\.bag.*not found.*re-run the extract stage"):
        ScanStore.open(folder / "scans/front")
    # another file at the bag's path: a different size, then the same size with other contents
    _point_reference_at(folder / "scans/front", moved)
    ScanStore.open(folder / "scans/front")  # an identical copy is fine
    with open(moved, "ab") as fh:
        fh.write(b"\0")
    with pytest.raises(InputError, match=r"is \d+ bytes; extract indexed it at \d+ bytes.*re-run"):
        ScanStore.open(folder / "scans/front")
    data = bytearray(bag.read_bytes())
    data[len(data) // 2] ^= 0xFF
    moved.write_bytes(bytes(data))
    with pytest.raises(InputError, match="other contents than the bag extract indexed"):
        ScanStore.open(folder / "scans/front")


def test_points_changed_after_open_is_an_error(drive, tmp_path):
    _, bag, ref, _ = drive
    moved = tmp_path / "d.bag"
    shutil.copyfile(bag, moved)
    folder = tmp_path / "front"
    shutil.copytree(ref / "scans/front", folder)
    _point_reference_at(folder, moved)
    store = ScanStore.open(folder)
    pos = int(np.load(folder / "bag_pos.npy")[4])
    data = bytearray(moved.read_bytes())
    data[pos : pos + 12] = np.full(3, np.nan, np.float32).tobytes()  # a valid point becomes NaN
    moved.write_bytes(bytes(data))
    store.scan(3)
    with pytest.raises(InputError, match="scan 4 .* valid points, extract counted .* changed"):
        store.scan(4)
    with open(moved, "r+b") as fh:
        fh.truncate(pos + 10)
    with pytest.raises(InputError, match="ends inside scan 5"):
        store.scan(5)


@pytest.mark.parametrize("compression", ["lz4", "bz2"])
def test_compressed_chunks_are_copied(tmp_path, caplog, compression):
    bag = write_drive(tmp_path / "c.bag", DriveSpec(compression=compression, points=40))
    plain = write_drive(tmp_path / "p.bag", DriveSpec(points=40))
    with caplog.at_level(logging.INFO, logger="terrainrisk.io.extraction"):
        out = run_extract(tmp_path, bag, out="c")
    assert f"{compression}-compressed" in caplog.text and "scans copied" in caplog.text
    m = json.loads((out / "manifest.json").read_text())
    assert m["scans"]["front"]["mode"] == "copy"
    assert f"{compression}-compressed" in m["scans"]["front"]["reason"]
    ref = run_extract(tmp_path, plain, out="p")
    for lid in ("front", "left"):
        a, b = ScanStore.open(out / "scans" / lid), ScanStore.open(ref / "scans" / lid)
        assert not a.referenced and b.referenced
        assert_same_reads(a, b)


def test_ros2_bags_are_copied(tmp_path, caplog):
    bag = write_drive(tmp_path / "r2", DriveSpec(ros2=True, points=20))
    with caplog.at_level(logging.INFO, logger="terrainrisk.io.extraction"):
        out = run_extract(tmp_path, bag)
    assert "only ROS1 chunks are indexed" in caplog.text
    m = json.loads((out / "manifest.json").read_text())
    assert {v["mode"] for v in m["scans"].values()} == {"copy"}


def test_bad_scans_setting_is_a_config_error(tmp_path):
    bag = write_drive(tmp_path / "d.bag", DriveSpec(points=10))
    with pytest.raises(
        ConfigError, match="'extract.scans' is 'link'; expected one of reference, copy"
    ):
        run_extract(tmp_path, bag, "extract.scans=link")


# --- clouds as drivers write them: byte order, float64, organised, extra fields, empty scans -----


def _point_reference_at(scan_folder: Path, bag: Path) -> None:
    """Rewrite a referenced scan folder's reference.json so that its (one) bag file is ``bag``."""
    meta_file = scan_folder / "reference.json"
    meta = json.loads(meta_file.read_text())
    meta["bag"]["files"][0]["path"] = str(bag)
    meta_file.write_text(json.dumps(meta))


def _cloud(store, stamp_ns, fields: dict[str, np.ndarray], height=1, bigendian=False, pad=0):
    """A PointCloud2 of ``fields`` in the byte order asked, ``height`` rows, ``pad`` bytes after
    each point."""
    order = ">" if bigendian else "<"
    dt = np.dtype([(k, v.dtype.newbyteorder(order)) for k, v in fields.items()])
    step = dt.itemsize + pad
    full = np.dtype({"names": dt.names, "formats": [dt.fields[n][0] for n in dt.names],
                     "offsets": [dt.fields[n][1] for n in dt.names], "itemsize": step})  # fmt: skip
    n = len(next(iter(fields.values())))
    rec = np.zeros(n, full)
    for k, v in fields.items():
        rec[k] = v
    T = store.types
    PF = T["sensor_msgs/msg/PointField"]
    return T[PC2](
        header=T["std_msgs/msg/Header"](
            seq=0,
            stamp=T["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9),
            frame_id="lidar",
        ),
        height=height,
        width=n // height,
        fields=[
            PF(
                name=k,
                offset=full.fields[k][1],
                datatype=pointcloud2.CODES[v.dtype.newbyteorder("=")],
                count=1,
            )
            for k, v in fields.items()
        ],  # fmt: skip
        is_bigendian=bigendian,
        point_step=step,
        row_step=step * (n // height),
        data=np.frombuffer(rec.tobytes(), np.uint8),
        is_dense=False,
    )


def _points(rng, n, xyz_dtype):
    p = {
        "x": rng.normal(0, 10, n).astype(xyz_dtype),
        "y": rng.normal(0, 10, n).astype(xyz_dtype),
        "z": rng.normal(0, 1, n).astype(xyz_dtype),
        "intensity": rng.uniform(0, 255, n).astype(np.float32),
        "ring": (np.arange(n) % 16).astype(np.uint16),
        "t": np.arange(n, dtype=np.uint32) * 1000,
    }
    if n:
        bad = rng.choice(n, size=max(1, n // 10), replace=False)
        kinds = [np.nan, np.inf, 0.0]
        for j, b in enumerate(bad):
            for c in ("x", "y", "z"):
                p[c][b] = kinds[j % 3]
        p["y"][bad[0]] = 1.0  # NaN x only: still dropped
    return p


def _write_clouds(path, clouds):
    store = ros1_typestore()
    with Writer(path) as w:
        c = w.add_connection(TOPIC, PC2, typestore=store)
        for t, msg in clouds:
            w.write(c, t, store.serialize_ros1(msg, PC2))
    return path


def _copy(bag, folder, select):
    with open_bag(bag) as b:
        conns = b.require_topic(TOPIC, [PC2])
        w = ScanWriter(folder, "copy", select)
        for _, _, msg in b.messages(conns):
            fields, dropped = pointcloud2.decode(msg)
            w.add(header_stamp_ns(msg), fields, dropped)
        w.close()
    return ScanStore.open(folder)


def _reference(bag, folder, select):
    with open_bag(bag) as b:
        conns = b.require_topic(TOPIC, [PC2])
        plan = plan_reference(pointcloud2_refs(b, conns, "ref"), "ref", select)
        files = [{"path": str(bag), **file_fingerprint(bag)}]
        write_reference(
            folder, plan, {"source": "test", "files": files}, valid_counts(plan, b.paths)
        )
    return ScanStore.open(folder)


@pytest.mark.parametrize(
    ("bigendian", "xyz_dtype", "height"),
    [(False, np.float32, 1), (True, np.float32, 1), (True, np.float64, 4), (False, np.float64, 2)],
)
def test_driver_layouts_read_alike(tmp_path, bigendian, xyz_dtype, height):
    rng = np.random.default_rng(7)
    store = ros1_typestore()
    stamps = [5, 3, 4, 9, 9, 1]  # out of order, with a tie: both sort them alike
    clouds = []
    for k, s in enumerate(stamps):
        n = 0 if k == 2 else 8 * (k + 3)
        msg = _cloud(store, 10**9 * 100 + s * 10**8, _points(rng, n, xyz_dtype), height=height if n else 1,
                     bigendian=bigendian, pad=3)  # fmt: skip
        clouds.append((10**9 * 100 + k * 10**7, msg))
    bag = _write_clouds(tmp_path / "c.bag", clouds)

    def select(names):
        return [n for n in names if n in ("x", "y", "z", "t", "ring")]

    a, b = _copy(bag, tmp_path / "copy", select), _reference(bag, tmp_path / "ref", select)
    assert b.referenced and a.dtypes["x"] == np.float32 and a.dtypes["t"].isnative
    assert a.dropped.sum() > 0
    assert_same_reads(a, b)


def test_padded_rows_and_layout_changes_cannot_be_referenced(tmp_path):
    rng = np.random.default_rng(1)
    store = ros1_typestore()
    msg = _cloud(store, 10**11, _points(rng, 8, np.float32), height=2)
    msg.row_step += 4
    row, pad = msg.point_step * 4, np.zeros(4, np.uint8)  # two rows of 4 points, 4 bytes after each
    msg.data = np.concatenate([msg.data[:row], pad, msg.data[row:], pad])
    bag = _write_clouds(tmp_path / "p.bag", [(10**11, msg)])
    with open_bag(bag) as b, pytest.raises(NotReferencable, match="padded rows"):
        plan_reference(pointcloud2_refs(b, b.require_topic(TOPIC, [PC2]), "p"), "p")
    p = _points(rng, 8, np.float32)
    m1 = _cloud(store, 10**11, p)
    m2 = _cloud(store, 2 * 10**11, {k: p[k] for k in ("y", "x", "z")})
    bag = _write_clouds(tmp_path / "l.bag", [(10**11, m1), (2 * 10**11, m2)])
    with open_bag(bag) as b, pytest.raises(NotReferencable, match="another field layout"):
        plan_reference(pointcloud2_refs(b, b.require_topic(TOPIC, [PC2]), "l"), "l")


def test_split_bags_reference_each_file(tmp_path):
    rng = np.random.default_rng(3)
    store = ros1_typestore()
    first = [(10**11 + k * 10**8, _cloud(store, 10**11 + k * 10**8, _points(rng, 20, np.float32)))
             for k in range(3)]  # fmt: skip
    second = [(10**11 + k * 10**8, _cloud(store, 10**11 + k * 10**8, _points(rng, 30, np.float32)))
              for k in range(3, 6)]  # fmt: skip
    a, b = _write_clouds(tmp_path / "a.bag", first), _write_clouds(tmp_path / "b.bag", second)
    with open_bag([a, b]) as bag:
        conns = bag.require_topic(TOPIC, [PC2])
        plan = plan_reference(pointcloud2_refs(bag, conns, "s"), "s")
        files = [{"path": str(p), **file_fingerprint(p)} for p in (a, b)]
        write_reference(
            tmp_path / "ref",
            plan,
            {"source": "test", "files": files},
            valid_counts(plan, bag.paths),
        )
        w = ScanWriter(tmp_path / "copy", "copy")
        for _, _, msg in bag.messages(conns):
            w.add(header_stamp_ns(msg), *pointcloud2.decode(msg))
        w.close()
    ref = ScanStore.open(tmp_path / "ref")
    assert np.load(tmp_path / "ref/bag_file.npy").tolist() == [0, 0, 0, 1, 1, 1]
    assert_same_reads(ScanStore.open(tmp_path / "copy"), ref)


def test_positioned_reads_yield_what_rosbags_yields(tmp_path):
    """Bag.raw_messages reads ROS1 messages in place: the same messages, bytes and order as
    rosbags' chunk reads, for any subset of connections and for split files (with time ties)."""
    a = write_drive(tmp_path / "a.bag", DriveSpec(duration_s=1.0, points=16))
    b = write_drive(tmp_path / "b.bag", DriveSpec(duration_s=0.5, points=8, odom_hz=40))

    def key(items):
        return [(c.topic, id(c.owner), t, bytes(raw)) for c, t, raw in items]

    for paths in ([a], [a, b]):
        with open_bag(paths) as bag:
            conns = list(bag.reader.connections)
            for subset in (conns, conns[::2], conns[1:2], conns[::-1]):
                fast = key(bag.raw_messages(subset))
                slow = key(bag.reader.messages(connections=list(subset)))
                assert fast == slow and len(fast) > 0


def test_stages_reading_scans_depend_on_the_bag():
    """clouds, labels and score read the points from the bag: DVC must re-run them when it changes."""
    import yaml
    from simtiny import ROOT

    stages = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    for name in ("extract", "poses", "clouds", "labels"):
        assert "${item.path}" in stages[name]["do"]["deps"], name  # foreach over dataset.bags
    assert "data/raw/${key}.bag" in stages["score"]["do"]["deps"]  # foreach over dataset.truth
