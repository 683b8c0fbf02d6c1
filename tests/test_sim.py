"""The simulate stage on a tiny config: the bag, the truth and the test set keep their contracts."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
import yaml
from rosbags.highlevel import AnyReader
from scipy.spatial.transform import Rotation, Slerp
from simtiny import tiny_params

from terrainrisk.core.camera import CameraModel
from terrainrisk.core.geometry import from_pos_quat, invert, transform_points
from terrainrisk.core.ontology import ids_in_group, to_classes_yaml
from terrainrisk.io.pcd import LIO_SAM_FIELDS, read_pcd
from terrainrisk.io.pointcloud2 import decode
from terrainrisk.sim.config import load_config
from terrainrisk.sim.drive import Simulation, simulate_site
from terrainrisk.sim.lidar import DUST

NS = 1_000_000_000


def _simulate(root: Path, *extra: str) -> tuple[Path, Path, Path]:
    bag, truth, test = root / "raw" / "arroyo_train.bag", root / "truth", root / "test"
    simulate_site(tiny_params(*extra), "arroyo", bag, truth, test)
    return bag, truth, test


@pytest.fixture(scope="module")
def outputs(tmp_path_factory):
    return _simulate(tmp_path_factory.mktemp("sim"))


@pytest.fixture(scope="module")
def bag_messages(outputs):
    """All messages of the bag, deserialised: topic -> list of (record_ns, msg)."""
    out: dict[str, list] = {}
    with AnyReader([outputs[0]]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t, reader.deserialize(raw, conn.msgtype)))
    return types, out


def _gt(truth: Path):
    gt = pd.read_parquet(truth / "poses_gt.parquet")
    t = gt.stamp_ns.to_numpy()
    pos = gt[["px", "py", "pz"]].to_numpy()
    slerp = Slerp(t / 1e9, Rotation.from_quat(gt[["qx", "qy", "qz", "qw"]].to_numpy()))

    def pose(tq_ns):
        tq = np.atleast_1d(np.asarray(tq_ns, np.int64))
        p = np.stack([np.interp(tq, t, pos[:, i]) for i in range(3)], 1)
        return from_pos_quat(p, slerp(tq / 1e9).as_quat())

    return pose


def _stamp(msg) -> int:
    return int(msg.header.stamp.sec) * NS + int(msg.header.stamp.nanosec)


def _tf_static(bag_messages) -> dict[str, np.ndarray]:
    ((_, tfm),) = bag_messages[1]["/tf_static"]
    out = {}
    for tr in tfm.transforms:
        p, q = tr.transform.translation, tr.transform.rotation
        out[tr.child_frame_id] = from_pos_quat(
            np.array([p.x, p.y, p.z]), np.array([q.x, q.y, q.z, q.w])
        )
        assert tr.header.frame_id == "base_link"
    return out


def test_bag_topics_types_counts_and_stamps(bag_messages):
    types, msgs = bag_messages
    assert types == {
        "/tf_static": "tf2_msgs/msg/TFMessage",
        "/camera/front/image_raw/compressed": "sensor_msgs/msg/CompressedImage",
        "/camera/front/camera_info": "sensor_msgs/msg/CameraInfo",
        "/velodyne_front/velodyne_points": "sensor_msgs/msg/PointCloud2",
        "/velodyne_left/velodyne_points": "sensor_msgs/msg/PointCloud2",
        "/velodyne_right/velodyne_points": "sensor_msgs/msg/PointCloud2",
        "/lio_sam/mapping/odometry": "nav_msgs/msg/Odometry",
    }
    n_img = len(msgs["/camera/front/image_raw/compressed"])
    assert n_img == 29 and len(msgs["/camera/front/camera_info"]) == n_img
    for topic in ("/velodyne_front/velodyne_points", "/velodyne_left/velodyne_points"):
        assert 28 <= len(msgs[topic]) <= 30
    assert 18 <= len(msgs["/lio_sam/mapping/odometry"]) <= 21  # every 0.15 s
    start = 1700000000 * NS
    for topic, items in msgs.items():
        for rec, m in items:
            st = _stamp(m.transforms[0]) if topic == "/tf_static" else _stamp(m)
            assert start <= st <= rec < st + int(0.2 * NS), (
                topic
            )  # recorded shortly after the stamp
    rec_times = [rec for items in msgs.values() for rec, _ in items]
    assert min(rec_times) == start
    # images decode to the configured size; CameraInfo is plumb_bob with P = [K | 0]
    _, img = msgs["/camera/front/image_raw/compressed"][0]
    assert (
        img.format == "rgb8; jpeg compressed bgr8" and img.header.frame_id == "camera_front_optical"
    )
    assert cv2.imdecode(np.asarray(img.data), cv2.IMREAD_COLOR).shape == (99, 160, 3)
    _, info = msgs["/camera/front/camera_info"][0]
    assert info.distortion_model == "plumb_bob" and (info.width, info.height) == (160, 99)
    assert np.allclose(np.reshape(info.P, (3, 4))[:, :3], np.reshape(info.K, (3, 3)))
    _, od = msgs["/lio_sam/mapping/odometry"][0]
    assert (od.header.frame_id, od.child_frame_id) == ("odom", "odom_mapping")
    # clouds: Velodyne fields, only valid points
    _, pc = msgs["/velodyne_front/velodyne_points"][0]
    assert [(f.name, f.datatype) for f in pc.fields] == [
        ("x", 7), ("y", 7), ("z", 7), ("intensity", 7), ("ring", 4), ("time", 7),
    ]  # fmt: skip
    fields, dropped = decode(pc)
    assert dropped == 0 and len(fields["x"]) > 1000
    assert fields["ring"].max() <= 31 and fields["time"].min() >= 0 and fields["time"].max() < 0.1


def test_tf_static_has_camera_and_lidars(bag_messages):
    tf = _tf_static(bag_messages)
    assert set(tf) == {"camera_front_optical", "velodyne_front", "velodyne_left", "velodyne_right"}
    # the optical frame looks forward (z) and a bit down; x is to the right (-y of base_link)
    R = tf["camera_front_optical"][:3, :3]
    assert R[0, 2] > 0.9 and R[2, 2] < 0 and R[1, 0] < -0.9


def test_lidar_points_lie_on_rendered_surfaces(outputs, bag_messages):
    bag, truth, _ = outputs
    sim = Simulation(
        "arroyo", *load_config(tiny_params(), "arroyo")
    )  # same seed and config: same world
    import open3d as o3d

    pose = _gt(truth)
    tf = _tf_static(bag_messages)
    lt = np.load(truth / "lidar" / "front.npz")
    msgs = bag_messages[1]["/velodyne_front/velodyne_points"]
    assert len(lt["stamp_ns"]) == len(msgs) and len(lt["offsets"]) == len(msgs) + 1
    dists, dust_d = [], []
    for s in range(0, len(msgs), 7):
        _, pc = msgs[s]
        f, _ = decode(pc)
        assert _stamp(pc) == lt["stamp_ns"][s]
        cls = lt["cls"][lt["offsets"][s] : lt["offsets"][s + 1]]
        assert len(cls) == len(f["x"])
        t = _stamp(pc) + np.round(f["time"].astype(np.float64) * 1e9).astype(np.int64)
        T = pose(t) @ tf["velodyne_front"]  # the LiDAR at each point's own time (deskew)
        xyz = np.stack([f["x"], f["y"], f["z"]], 1).astype(np.float64)
        w = np.einsum("nij,nj->ni", T[:, :3, :3], xyz) + T[:, :3, 3]
        d = sim.world.scene.compute_distance(o3d.core.Tensor(w.astype(np.float32))).numpy()
        keep = (cls != DUST) & (cls != 10)
        dists.append(d[keep])
        dust_d.append(d[cls == DUST])
    d = np.concatenate(dists)
    print(f"lidar points within 0.1 m of a surface: {np.mean(d < 0.1):.4f}")
    assert np.mean(d < 0.1) > 0.99, np.quantile(d, [0.5, 0.99])  # range noise is 2 cm
    if sum(map(len, dust_d)):
        assert np.median(np.concatenate(dust_d)) > 0.2  # dust floats in the air


def test_lidar_projects_onto_pixels_of_its_class(outputs, bag_messages):
    """With the bag's own /tf_static and CameraInfo, LiDAR points land on pixels of their class."""
    bag, truth, _ = outputs
    pose = _gt(truth)
    tf = _tf_static(bag_messages)
    msgs = bag_messages[1]
    _, info = msgs["/camera/front/camera_info"][0]
    cam = CameraModel.from_camera_info(info)
    frames = pd.read_parquet(truth / "frames.parquet")
    lt = np.load(truth / "lidar" / "front.npz")
    scans = msgs["/velodyne_front/velodyne_points"]
    agree, total = 0, 0
    for i in range(3, len(frames), 6):
        t_cam = int(frames.stamp_ns[i])
        labels = cv2.imread(str(truth / frames.label_file[i]), cv2.IMREAD_UNCHANGED)
        s = int(np.argmin(np.abs(lt["stamp_ns"] - t_cam)))
        f, _ = decode(scans[s][1])
        cls = lt["cls"][lt["offsets"][s] : lt["offsets"][s + 1]]
        t = lt["stamp_ns"][s] + np.round(f["time"].astype(np.float64) * 1e9).astype(np.int64)
        T = pose(t) @ tf["velodyne_front"]
        xyz = np.stack([f["x"], f["y"], f["z"]], 1).astype(np.float64)
        w = np.einsum("nij,nj->ni", T[:, :3, :3], xyz) + T[:, :3, 3]
        pc = transform_points(invert(pose(t_cam)[0] @ tf["camera_front_optical"]), w)
        front = (pc[:, 2] > 1.0) & (cls != DUST) & (cls != 10)
        uv = np.round(cam.project(pc[front])).astype(int)
        c = cls[front]
        inside = (
            (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
        )
        got = labels[uv[inside, 1], uv[inside, 0]]
        agree += int((got == c[inside]).sum())
        total += int(inside.sum())
    assert total > 300
    print(f"lidar points on pixels of their class: {agree / total:.3f} of {total}")
    assert agree / total > 0.85, agree / total  # parallax and edges explain the rest


def test_odometry_gives_truth_up_to_drift(outputs, bag_messages):
    bag, truth, _ = outputs
    pose = _gt(truth)
    T_bl = _tf_static(bag_messages)["velodyne_front"]
    meta = json.loads((truth / "meta.json").read_text())
    drift = meta["drift"]
    dist = meta["distance_m"]
    for _, od in bag_messages[1]["/lio_sam/mapping/odometry"]:
        p, q = od.pose.pose.position, od.pose.pose.orientation
        T_base = from_pos_quat(np.array([p.x, p.y, p.z]), np.array([q.x, q.y, q.z, q.w])) @ invert(
            T_bl
        )
        T_true = pose(_stamp(od))[0]
        err = np.linalg.norm(T_base[:3, 3] - T_true[:3, 3])
        heading = 0.5 * np.radians(drift["drift_yaw_deg_per_100m"] / 100) * dist**2
        assert err < drift["drift_m_per_100m"] * dist / 100 + heading + 5 * drift["noise_m"] + 0.02
        ang = Rotation.from_matrix(T_base[:3, :3].T @ T_true[:3, :3]).magnitude()
        assert (
            np.degrees(ang)
            < drift["drift_yaw_deg_per_100m"] * dist / 100 + 5 * drift["noise_deg"] + 0.01
        )


def test_odometry_exact_without_drift(tmp_path):
    zero = [
        f"simulate.odometry.{k}=0.0"
        for k in ("drift_m_per_100m", "drift_yaw_deg_per_100m", "noise_m", "noise_deg")
    ]
    bag, truth, _ = _simulate(tmp_path, *zero, "simulate.duration_s=2.0", "simulate.truth_horizon_s=1.0",
                              "simulate.testset.frames=1")  # fmt: skip
    pose = _gt(truth)
    with AnyReader([bag]) as r:
        tf = [
            r.deserialize(raw, c.msgtype)
            for c, _, raw in r.messages([c for c in r.connections if c.topic == "/tf_static"])
        ]
        T_bl = {t.child_frame_id: t for t in tf[0].transforms}["velodyne_front"].transform
        T_bl = from_pos_quat(np.array([T_bl.translation.x, T_bl.translation.y, T_bl.translation.z]),
                             np.array([T_bl.rotation.x, T_bl.rotation.y, T_bl.rotation.z, T_bl.rotation.w]))  # fmt: skip
        conns = [c for c in r.connections if c.topic == "/lio_sam/mapping/odometry"]
        n = 0
        for c, _, raw in r.messages(conns):
            od = r.deserialize(raw, c.msgtype)
            p, q = od.pose.pose.position, od.pose.pose.orientation
            T_base = from_pos_quat(
                np.array([p.x, p.y, p.z]), np.array([q.x, q.y, q.z, q.w])
            ) @ invert(T_bl)
            assert np.allclose(T_base, pose(_stamp(od))[0], atol=1e-6)
            n += 1
    assert n >= 10


def test_transformations_pcd(outputs):
    _, truth, _ = outputs
    pcd = read_pcd(truth / "lio_sam" / "transformations.pcd")
    assert tuple(pcd) == LIO_SAM_FIELDS
    assert pcd["time"].dtype == np.float64 and pcd["x"].dtype == np.float32
    n = len(pcd["x"])
    assert n >= 10  # key frames every 1 m over ~25 m
    assert np.array_equal(pcd["intensity"], np.arange(n, dtype=np.float32))
    step = np.linalg.norm(np.diff(np.stack([pcd["x"], pcd["y"], pcd["z"]], 1), axis=0), axis=1)
    assert np.all(step > 0.95) and np.all(np.diff(pcd["time"]) > 0)
    assert 1.7e9 <= pcd["time"][0] < 1.7e9 + 5


def test_truth_tables_and_masks(outputs):
    _, truth, _ = outputs
    frames = pd.read_parquet(truth / "frames.parquet")
    assert list(frames.columns) == ["stamp_ns", "label_file", "trajectory_file", "shadow_file",
                                    "px", "py", "pz", "qx", "qy", "qz", "qw"]  # fmt: skip
    assert len(frames) == 29
    gt = pd.read_parquet(truth / "poses_gt.parquet")
    assert np.all(np.diff(gt.stamp_ns) <= NS // 100)  # >= 100 Hz
    assert gt.stamp_ns.iloc[-1] >= frames.stamp_ns.iloc[-1] + int(1.5 * NS)  # covers the horizon
    tum = np.loadtxt(truth / "poses_gt.tum")
    assert tum.shape == (len(gt), 8) and np.allclose(tum[:, 1], gt.px, atol=1e-5)
    ground = ids_in_group("ground")
    nonempty = 0
    for _, row in frames.iterrows():
        lab = cv2.imread(str(truth / row.label_file), cv2.IMREAD_UNCHANGED)
        traj = cv2.imread(str(truth / row.trajectory_file), cv2.IMREAD_UNCHANGED)
        sh = cv2.imread(str(truth / row.shadow_file), cv2.IMREAD_UNCHANGED)
        assert lab.shape == traj.shape == sh.shape == (99, 160) and lab.dtype == np.uint8
        assert set(np.unique(traj)) <= {0, 255} and set(np.unique(sh)) <= {0, 255}
        assert np.isin(lab[traj > 0], ground).all()  # the trajectory lies on visible ground
        assert np.isin(lab[sh > 0], ground).all()
        assert (lab[-3:] == 10).all()  # the hood
        nonempty += int((traj > 0).sum() > 50)
    assert nonempty >= 0.9 * len(frames)
    c = pd.read_parquet(truth / "contacts.parquet")
    assert list(c.columns) == [
        "stamp_ns",
        "k",
        "wheel",
        "side",
        "t_ns",
        "x",
        "y",
        "z",
        "visible",
        "in_image",
    ]
    assert set(c.wheel) == {"front_left", "front_right"} and set(c.side) == {0, 1}
    assert len(c) == len(frames) * 16 * 2 * 2  # k = 0 .. 1.5 s / 0.1 s
    assert c.visible.mean() > 0.5 and 0.3 < c.in_image.mean() < 1.0
    assert not c[c.k == 0].in_image.any()  # under the front wheels: below the image


def test_testset(outputs):
    _, _, test = outputs
    idx = pd.read_parquet(test / "index.parquet")
    assert list(idx.columns) == ["image_file", "label_file", "shadow_file"] and len(idx) == 2
    for _, row in idx.iterrows():
        img = cv2.imread(str(test / row.image_file))
        lab = cv2.imread(str(test / row.label_file), cv2.IMREAD_UNCHANGED)
        assert img.shape == (99, 160, 3) and lab.shape == (99, 160)
        assert np.isin(lab, ids_in_group("ground")).mean() > 0.1
    assert yaml.safe_load((test / "classes.yaml").read_text()) == to_classes_yaml()


def _digest(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def test_same_seed_identical_files(outputs, tmp_path):
    bag, truth, test = _simulate(tmp_path)
    assert bag.read_bytes() == outputs[0].read_bytes()
    assert _digest(truth) == _digest(outputs[1])
    assert _digest(test) == _digest(outputs[2])


def test_render_threads_write_the_same_bytes(outputs, tmp_path):
    """``simulate.jobs``: frames and scans rendered ahead by threads are written in the order and
    with the bytes of one thread (the module's outputs use the default, one thread)."""
    per_core = _simulate(tmp_path / "per_core", "simulate.jobs=0")
    three = _simulate(tmp_path / "three", "simulate.jobs=3")
    for run in (per_core, three):
        assert run[0].read_bytes() == outputs[0].read_bytes()
        assert _digest(run[1]) == _digest(outputs[1])
        assert _digest(run[2]) == _digest(outputs[2])


@pytest.mark.parametrize(("offset", "tyre"), [(0.0, 0.25), (1e5, 0.25), (0.0, 1e-4)])
def test_trajectory_mask_prefilter_keeps_every_pixel_within_the_tyre(
    offset: float, tyre: float
) -> None:
    """The truth mask's grid prefilter (``truth._near_path``) leaves the mask as the tree query
    over the path's whole bounding box gives it: with points just inside and just outside the
    tyre's half width of a curved path, far from the origin too (the cell's rounding), and for
    a tyre far narrower than the path is long (the grid's cells then follow the path's extent)."""
    from scipy.spatial import cKDTree

    from terrainrisk.sim.truth import trajectory_mask

    rng = np.random.default_rng(1)
    s = np.linspace(0, 30, 801)
    paths = np.stack([np.stack([s, 3 * np.sin(s / 7) + dy, 0.02 * s], 1) for dy in (-0.8, 0.8)])
    paths[..., :2] += offset
    h, w = 60, 80
    base = paths[rng.integers(0, 2, h * w), rng.integers(0, 801, h * w)]
    ang = rng.uniform(0, 2 * np.pi, h * w)
    # distances from a path point: around the half width (both sides of it), and anywhere
    r = np.where(rng.random(h * w) < 0.5, tyre / 2 * (1 + rng.uniform(-1e-3, 1e-3, h * w)),
                 rng.uniform(0, 2.0, h * w))  # fmt: skip
    pts = base + np.stack([r * np.cos(ang), r * np.sin(ang), rng.normal(0, 0.2, h * w)], 1)
    geom = np.where(rng.random((h, w)) < 0.9, 0, 3)
    hood = np.zeros((h, w), np.uint8)
    hood[-5:] = 1
    got = trajectory_mask(pts.reshape(h, w, 3).astype(np.float32), geom, paths, tyre, hood)

    want = np.zeros(h * w, bool)  # the bounding-box filter before the grid
    ter = np.flatnonzero(geom.reshape(-1) == 0)
    p = pts.astype(np.float32)[ter]
    for path in paths:
        lo, hi = path[:, :2].min(0) - tyre, path[:, :2].max(0) + tyre
        near = np.all((p[:, :2] >= lo) & (p[:, :2] <= hi), 1)
        d, j = cKDTree(path[:, :2]).query(p[near, :2], distance_upper_bound=tyre / 2)
        ok = np.isfinite(d) & (np.abs(p[near, 2] - path[np.minimum(j, len(path) - 1), 2]) < 0.3)
        want[ter[np.flatnonzero(near)[ok]]] = True
    want = want.reshape(h, w) & (hood == 0)
    assert 200 < int(want.sum()) < h * w // 2
    np.testing.assert_array_equal(got, (want * 255).astype(np.uint8))
