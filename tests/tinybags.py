"""Tiny recordings for the extract/poses tests, written with rosbags' own writers.

``write_drive`` writes a bag laid out as the simulator's (CompressedImage JPEG + CameraInfo,
/tf_static with a chained camera mount, three PointCloud2 LiDARs, LIO-SAM-style nav_msgs/Odometry
of the front LiDAR's frame) for a vehicle on a known trajectory ``truth_pose(t)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from terrainrisk.core.geometry import from_pos_quat, from_xyz_rpy, to_pos_quat
from terrainrisk.io import pointcloud2
from terrainrisk.io.bags import ros1_typestore

NS = 1_000_000_000
T0 = 1_700_000_000 * NS  # start of the recordings

MOUNTS = {
    # parent, child, xyz, rpy
    "camera_front": ("base_link", "camera_front", [1.2, 0.0, 1.75], [0.0, 0.2, 0.0]),
    "camera_front_optical": (
        "camera_front",
        "camera_front_optical",
        [0.0, 0.0, 0.0],
        [-np.pi / 2, 0.0, -np.pi / 2],
    ),
    "velodyne_front": ("base_link", "velodyne_front", [1.0, 0.0, 2.0], [0.0, 0.0, 0.0]),
    "velodyne_left": ("base_link", "velodyne_left", [1.6, 0.55, 1.6], [0.0, 0.12, 0.6]),
    "velodyne_right": ("base_link", "velodyne_right", [1.6, -0.55, 1.6], [0.0, 0.12, -0.6]),
}
LIDARS = {"front": "velodyne_front", "left": "velodyne_left", "right": "velodyne_right"}


def truth_pose(t_ns) -> np.ndarray:
    """T_odom_base of the tiny drive: 4 m/s along a gentle left curve, with some pitch."""
    t = (np.asarray(t_ns, np.int64) - T0) / NS
    yaw = 0.05 * t
    pos = np.stack([4.0 * t * np.cos(yaw / 2), 4.0 * t * np.sin(yaw / 2), 0.1 * np.sin(t)], -1)
    rot = Rotation.from_euler("xyz", np.stack([0.02 * np.sin(t), 0.03 * np.cos(t), yaw], -1))
    return from_pos_quat(pos, rot.as_quat())


def T_base(frame: str) -> np.ndarray:
    """T_base_link_<frame> of the mounts above (chains composed)."""
    T = np.eye(4)
    chain = []
    while frame != "base_link":
        parent, _, xyz, rpy = MOUNTS[frame]
        chain.append(from_xyz_rpy(xyz, rpy))
        frame = parent
    for E in reversed(chain):
        T = T @ E
    return T


@dataclass
class DriveSpec:
    duration_s: float = 2.0
    camera_hz: float = 10.0
    lidar_hz: float = 10.0
    odom_hz: float = 20.0
    width: int = 48
    height: int = 30
    points: int = 64  # per scan, before the invalid ones
    image: str = "jpeg"  # jpeg | png | rgb8 | bgr8 | mono8 | mono16 | bayer_rggb8 | yuv422
    ros2: bool = False
    storage: str = "sqlite3"  # ros2 storage
    lidars: dict[str, str] = field(default_factory=lambda: dict(LIDARS))
    tf_static: bool = True
    odometry: bool = True
    camera_info: bool = True
    lidar_fields: tuple[str, ...] = ("x", "y", "z", "intensity", "ring", "time")
    camera_stamp_jitter_ns: int = 0
    # per-point time as a driver writes it (the `time` of lidar_fields replaced):
    # velodyne | ouster | livox | hesai | luminar | none; clock_offset_s shifts absolute times
    time_layout: str = "velodyne"
    clock_offset_s: float = 0.0
    noise: bool = False  # textured images (realistic JPEG sizes, for benchmarks)
    compression: str | None = None  # ROS1 chunk compression: None, "bz2" or "lz4"


def _header(store, stamp_ns: int, frame: str, ros2: bool):
    Time = store.types["builtin_interfaces/msg/Time"]
    Header = store.types["std_msgs/msg/Header"]
    t = Time(sec=int(stamp_ns // NS), nanosec=int(stamp_ns % NS))
    if ros2:
        return Header(stamp=t, frame_id=frame)
    return Header(seq=0, stamp=t, frame_id=frame)


def _tf_message(store, stamp_ns, edges, ros2):
    TS = store.types["geometry_msgs/msg/TransformStamped"]
    Tr = store.types["geometry_msgs/msg/Transform"]
    V = store.types["geometry_msgs/msg/Vector3"]
    Q = store.types["geometry_msgs/msg/Quaternion"]
    out = []
    for parent, child, T in edges:
        p, q = to_pos_quat(T)
        out.append(
            TS(
                header=_header(store, stamp_ns, parent, ros2),
                child_frame_id=child,
                transform=Tr(
                    translation=V(x=p[0], y=p[1], z=p[2]),
                    rotation=Q(x=q[0], y=q[1], z=q[2], w=q[3]),
                ),
            )
        )
    return store.types["tf2_msgs/msg/TFMessage"](transforms=out)


def image_pixels(k: int, spec: DriveSpec) -> np.ndarray:
    """A BGR test picture for frame k (a gradient that moves with k)."""
    ys, xs = np.mgrid[0 : spec.height, 0 : spec.width]
    b = ((xs * 5 + k * 7) % 256).astype(np.uint8)
    g = ((ys * 8) % 256).astype(np.uint8)
    r = np.full_like(b, (k * 20) % 256)
    return np.stack([b, g, r], -1)


def _image_message(store, k, stamp, spec: DriveSpec, ros2: bool):
    hdr = _header(store, stamp, "camera_front_optical", ros2)
    bgr = image_pixels(k, spec)
    if spec.noise:
        noise = np.random.default_rng(k).integers(0, 64, bgr.shape, dtype=np.uint8)
        bgr = cv2.add(cv2.GaussianBlur(noise, (3, 3), 0), bgr)
    if spec.image in ("jpeg", "png"):
        ok, buf = cv2.imencode(".jpg" if spec.image == "jpeg" else ".png", bgr)
        assert ok
        Msg = store.types["sensor_msgs/msg/CompressedImage"]
        fmt = "rgb8; jpeg compressed bgr8" if spec.image == "jpeg" else "bgr8; png compressed bgr8"
        return "sensor_msgs/msg/CompressedImage", Msg(header=hdr, format=fmt, data=buf.ravel())
    Msg = store.types["sensor_msgs/msg/Image"]
    enc = spec.image
    if enc == "rgb8":
        arr = bgr[:, :, ::-1]
    elif enc == "bgr8":
        arr = bgr
    elif enc in ("mono8", "bayer_rggb8"):
        arr = bgr[:, :, 1]
    elif enc == "mono16":
        arr = (bgr[:, :, 1].astype(np.uint16) * 257).astype("<u2")
    else:  # an encoding the project does not support
        arr = bgr[:, :, :2]
    arr = np.ascontiguousarray(arr)
    step = arr.strides[0]
    data = np.frombuffer(arr.tobytes(), np.uint8)
    return "sensor_msgs/msg/Image", Msg(
        header=hdr,
        height=spec.height,
        width=spec.width,
        encoding=enc,
        is_bigendian=0,
        step=step,
        data=data,
    )


def _camera_info(store, stamp, spec: DriveSpec, ros2: bool):
    f = 0.5 * spec.width / np.tan(np.radians(40))
    K = np.array([f, 0, (spec.width - 1) / 2, 0, f, (spec.height - 1) / 2, 0, 0, 1], float)
    P = np.array([f, 0, (spec.width - 1) / 2, 0, 0, f, (spec.height - 1) / 2, 0, 0, 0, 1, 0], float)
    D = np.array([-0.05, 0.01, 0.0005, -0.0003, 0.0])
    Roi = store.types["sensor_msgs/msg/RegionOfInterest"]
    Msg = store.types["sensor_msgs/msg/CameraInfo"]
    kw = dict(
        header=_header(store, stamp, "camera_front_optical", ros2), height=spec.height, width=spec.width,
        distortion_model="plumb_bob", binning_x=0, binning_y=0,
        roi=Roi(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
    )  # fmt: skip
    if ros2:
        return Msg(d=D, k=K, r=np.eye(3).ravel(), p=P, **kw)
    return Msg(D=D, K=K, R=np.eye(3).ravel(), P=P, **kw)


def point_offsets_s(spec: DriveSpec) -> np.ndarray:
    """Every scan's per-point times relative to its header stamp (s)."""
    return np.linspace(0, 0.1, spec.points)


def _time_fields(spec: DriveSpec, stamp_ns: int) -> dict[str, np.ndarray]:
    rel = point_offsets_s(spec)
    ns = stamp_ns + int(round(spec.clock_offset_s * NS)) + np.round(rel * NS).astype(np.int64)
    lay = spec.time_layout
    if lay == "velodyne":
        return {"time": rel.astype(np.float32)}
    if lay == "ouster":
        return {"t": np.round(rel * NS).astype(np.uint32)}
    if lay == "livox":
        return {"timestamp": ns.astype(np.float64)}
    if lay == "hesai":
        return {"timestamp": ns // NS + (ns % NS) / 1e9}
    if lay == "luminar":
        return {"time_sec": (ns // NS).astype(np.uint32), "time_nsec": (ns % NS).astype(np.uint32)}
    return {}


def scan_fields(s: int, spec: DriveSpec, stamp_ns: int = T0) -> dict[str, np.ndarray]:
    """The points of scan s (with a NaN point and a zero point that the decoder drops)."""
    n = spec.points
    rng = np.random.default_rng(s)
    out = {
        "x": rng.uniform(-20, 20, n).astype(np.float32),
        "y": rng.uniform(-20, 20, n).astype(np.float32),
        "z": rng.uniform(-2, 2, n).astype(np.float32),
        "intensity": rng.uniform(0, 255, n).astype(np.float32),
        "ring": (np.arange(n) % 32).astype(np.uint16),
        "time": np.linspace(0, 0.1, n).astype(np.float32),
    }
    out["x"][3], out["y"][3], out["z"][3] = np.nan, np.nan, np.nan
    out["x"][5], out["y"][5], out["z"][5] = 0, 0, 0
    out = {k: v for k, v in out.items() if k in spec.lidar_fields}
    if spec.time_layout != "velodyne" and "time" in out:
        del out["time"]
        out.update(_time_fields(spec, stamp_ns))
    return out


def _odometry(store, stamp, ros2):
    T = truth_pose(stamp) @ T_base("velodyne_front")
    p, q = to_pos_quat(T)
    G = store.types
    pose = G["geometry_msgs/msg/Pose"](
        position=G["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
        orientation=G["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
    )
    V = G["geometry_msgs/msg/Vector3"]
    return G["nav_msgs/msg/Odometry"](
        header=_header(store, stamp, "odom", ros2),
        child_frame_id="odom_mapping",
        pose=G["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=G["geometry_msgs/msg/TwistWithCovariance"](
            twist=G["geometry_msgs/msg/Twist"](linear=V(x=0, y=0, z=0), angular=V(x=0, y=0, z=0)),
            covariance=np.zeros(36),
        ),
    )


def write_drive(path: Path, spec: DriveSpec | None = None) -> Path:
    """Write the tiny drive to ``path`` (a .bag file, or a ROS2 folder when ``spec.ros2``)."""
    spec = spec or DriveSpec()
    path = Path(path)
    if spec.ros2:
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.typesys import Stores, get_typestore

        store = get_typestore(Stores.ROS2_HUMBLE)
        plugin = StoragePlugin.MCAP if spec.storage == "mcap" else StoragePlugin.SQLITE3
        writer = Writer(path, version=9, storage_plugin=plugin)
        ser = store.serialize_cdr
    else:
        from rosbags.rosbag1 import Writer

        store = ros1_typestore()
        writer = Writer(path)
        if spec.compression:
            writer.set_compression(Writer.CompressionFormat[spec.compression.upper()])
        ser = store.serialize_ros1
    msgs: list[tuple[int, str, str, object]] = []  # (bag time, topic, type, msg)
    if spec.tf_static:
        edges = [(p, c, from_xyz_rpy(xyz, rpy)) for p, c, xyz, rpy in MOUNTS.values()]
        msgs.append(
            (T0, "/tf_static", "tf2_msgs/msg/TFMessage", _tf_message(store, T0, edges, spec.ros2))
        )
    n_cam = int(spec.duration_s * spec.camera_hz)
    for k in range(n_cam):
        stamp = T0 + int(k * NS / spec.camera_hz) + (spec.camera_stamp_jitter_ns if k % 2 else 0)
        typ, m = _image_message(store, k, stamp, spec, spec.ros2)
        msgs.append((stamp + 1000, "/camera/front/image_raw/compressed", typ, m))
        if spec.camera_info:
            msgs.append(
                (
                    stamp + 1000,
                    "/camera/front/camera_info",
                    "sensor_msgs/msg/CameraInfo",
                    _camera_info(store, stamp, spec, spec.ros2),
                )
            )
    for s in range(int(spec.duration_s * spec.lidar_hz)):
        stamp = T0 + int(s * NS / spec.lidar_hz)
        for lid, frame in spec.lidars.items():
            m = pointcloud2.make_message(
                store,
                _header(store, stamp, frame, spec.ros2),
                scan_fields(s * 10 + len(lid), spec, stamp),
            )
            msgs.append(
                (stamp + 2000, f"/velodyne_{lid}/velodyne_points", "sensor_msgs/msg/PointCloud2", m)
            )
    if spec.odometry:
        for i in range(int(spec.duration_s * spec.odom_hz) + 1):
            stamp = T0 + int(i * NS / spec.odom_hz)
            msgs.append(
                (
                    stamp + 3000,
                    "/lio_sam/mapping/odometry",
                    "nav_msgs/msg/Odometry",
                    _odometry(store, stamp, spec.ros2),
                )
            )
    msgs.sort(key=lambda x: x[0])
    with writer:
        conns = {}
        for _, topic, typ, _ in msgs:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, typ, typestore=store)
        for t, topic, typ, m in msgs:
            writer.write(conns[topic], t, ser(m, typ))
    return path


def params_for(bag_path, tmp_path: Path, extra: dict | None = None, replace: dict | None = None):
    """The repository's composed params with one bag ``tiny`` pointing at ``bag_path``.

    ``extra`` is merged on top; ``replace`` maps dotted keys to values that replace them whole.
    """
    from omegaconf import OmegaConf

    from terrainrisk.core.config import read_params

    root = Path(__file__).resolve().parent.parent
    params = read_params(root / "params.yaml")
    params.dataset.bags = OmegaConf.create(
        {"tiny": {"path": bag_path, "site": "arroyo", "overrides": {}, "poses": {}}}
    )
    if extra:
        params = OmegaConf.merge(params, OmegaConf.create(extra))
    for key, value in (replace or {}).items():
        OmegaConf.update(params, key, value, merge=False)
    p = tmp_path / "params.yaml"
    OmegaConf.save(params, p)
    return p
