"""Writing the simulated recording as a real ROS bag with rosbags (ROS1 .bag, ROS2 sqlite3/mcap).

Messages are built from the bag's own typestore (ROS1 Noetic or ROS2 Humble definitions), so any
ROS tool reads them. Record times are passed by the caller (header stamp + recorder latency).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from terrainrisk.core.camera import CameraModel
from terrainrisk.core.geometry import to_pos_quat
from terrainrisk.io.pointcloud2 import make_message

# a latched /tf_static as ROS2 recorders store it (transient local durability)
_LATCHED_QOS = (
    "- history: 3\n  depth: 0\n  reliability: 1\n  durability: 1\n  deadline:\n    sec: 2147483647\n"
    "    nsec: 4294967295\n  lifespan:\n    sec: 2147483647\n    nsec: 4294967295\n  liveliness: 1\n"
    "  liveliness_lease_duration:\n    sec: 2147483647\n    nsec: 4294967295\n"
    "  avoid_ros_namespace_conventions: false\n"
)


class BagWriter:
    """A ROS bag being written: ``add`` topics, then ``write`` message objects."""

    def __init__(self, path: str | Path, fmt: str = "rosbag1") -> None:
        self.fmt = fmt
        self.ros1 = fmt == "rosbag1"
        self.ts = get_typestore(Stores.ROS1_NOETIC if self.ros1 else Stores.ROS2_HUMBLE)
        if "tf2_msgs/msg/TFMessage" not in self.ts.types:  # the Noetic store lacks tf2_msgs
            self.ts.register(
                get_types_from_msg(
                    "geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"
                )
            )
        if self.ros1:
            self.writer = Writer1(path)
        else:
            plugin = StoragePlugin.MCAP if fmt == "mcap" else StoragePlugin.SQLITE3
            self.writer = Writer2(path, version=9, storage_plugin=plugin)
        self.conns: dict[str, object] = {}
        self.types: dict[str, str] = {}
        self._seq: dict[str, int] = {}
        self.counts: dict[str, int] = {}

    def __enter__(self) -> BagWriter:
        self.writer.open()
        return self

    def __exit__(self, *exc) -> None:
        self.writer.close()

    def add(self, topic: str, msgtype: str, latched: bool = False) -> None:
        if self.ros1:
            conn = self.writer.add_connection(topic, msgtype, typestore=self.ts, callerid="/sim_recorder",
                                              latching=1 if latched else None)  # fmt: skip
        else:
            conn = self.writer.add_connection(topic, msgtype, typestore=self.ts,
                                              offered_qos_profiles=_LATCHED_QOS if latched else "")  # fmt: skip
        self.conns[topic] = conn
        self.types[topic] = msgtype
        self.counts[topic] = 0

    def write(self, topic: str, record_ns: int, msg) -> None:
        t = self.types[topic]
        data = self.ts.serialize_ros1(msg, t) if self.ros1 else self.ts.serialize_cdr(msg, t)
        self.writer.write(self.conns[topic], int(record_ns), data)
        self.counts[topic] += 1

    # --- message builders --------------------------------------------------------------------
    def _T(self, name: str):
        return self.ts.types[name]

    def header(self, topic: str, stamp_ns: int, frame_id: str):
        stamp = self._T("builtin_interfaces/msg/Time")(
            sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000)
        )
        H = self._T("std_msgs/msg/Header")
        if self.ros1:
            seq = self._seq.get(topic, 0)
            self._seq[topic] = seq + 1
            return H(seq=seq, stamp=stamp, frame_id=frame_id)
        return H(stamp=stamp, frame_id=frame_id)

    def tf_message(self, topic: str, stamp_ns: int, parent: str, children: dict[str, np.ndarray]):
        """tf2_msgs/TFMessage with parent -> child transforms (4x4 T_parent_child)."""
        TS, Tr = (
            self._T("geometry_msgs/msg/TransformStamped"),
            self._T("geometry_msgs/msg/Transform"),
        )
        V3, Q = self._T("geometry_msgs/msg/Vector3"), self._T("geometry_msgs/msg/Quaternion")
        out = []
        for child, T in children.items():
            p, q = to_pos_quat(T)
            out.append(TS(header=self.header(topic, stamp_ns, parent), child_frame_id=child,
                          transform=Tr(translation=V3(x=p[0], y=p[1], z=p[2]), rotation=Q(x=q[0], y=q[1], z=q[2], w=q[3]))))  # fmt: skip
        return self._T("tf2_msgs/msg/TFMessage")(transforms=out)

    def camera_info(self, topic: str, stamp_ns: int, cam: CameraModel):
        K = cam.K.ravel().astype(np.float64)
        P = np.zeros((3, 4))
        P[:, :3] = cam.K
        roi = self._T("sensor_msgs/msg/RegionOfInterest")(
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        )
        common = dict(header=self.header(topic, stamp_ns, cam.frame_id), height=cam.height, width=cam.width,
                      distortion_model=cam.distortion_model, binning_x=0, binning_y=0, roi=roi)  # fmt: skip
        arrays = dict(D=cam.D.astype(np.float64), K=K, R=np.eye(3).ravel(), P=P.ravel())
        if not self.ros1:
            arrays = {k.lower(): v for k, v in arrays.items()}
        return self._T("sensor_msgs/msg/CameraInfo")(**common, **arrays)

    def compressed_image(self, topic: str, stamp_ns: int, frame_id: str, jpeg: bytes):
        return self._T("sensor_msgs/msg/CompressedImage")(header=self.header(topic, stamp_ns, frame_id),
                                                          format="rgb8; jpeg compressed bgr8",
                                                          data=np.frombuffer(jpeg, np.uint8))  # fmt: skip

    def raw_image(self, topic: str, stamp_ns: int, frame_id: str, rgb: np.ndarray):
        h, w = rgb.shape[:2]
        return self._T("sensor_msgs/msg/Image")(header=self.header(topic, stamp_ns, frame_id), height=h, width=w,
                                                encoding="rgb8", is_bigendian=0, step=3 * w,
                                                data=np.ascontiguousarray(rgb).reshape(-1))  # fmt: skip

    def odometry(self, topic: str, stamp_ns: int, frame_id: str, child: str, T: np.ndarray):
        p, q = to_pos_quat(T)
        G = "geometry_msgs/msg/"
        pose = self._T(G + "Pose")(position=self._T(G + "Point")(x=p[0], y=p[1], z=p[2]),
                                   orientation=self._T(G + "Quaternion")(x=q[0], y=q[1], z=q[2], w=q[3]))  # fmt: skip
        zero = self._T(G + "Vector3")(x=0.0, y=0.0, z=0.0)
        twist = self._T(G + "Twist")(linear=zero, angular=zero)
        return self._T("nav_msgs/msg/Odometry")(
            header=self.header(topic, stamp_ns, frame_id), child_frame_id=child,
            pose=self._T(G + "PoseWithCovariance")(pose=pose, covariance=np.zeros(36)),
            twist=self._T(G + "TwistWithCovariance")(twist=twist, covariance=np.zeros(36)),
        )  # fmt: skip

    def pointcloud(self, topic: str, stamp_ns: int, frame_id: str, fields: dict[str, np.ndarray]):
        return make_message(self.ts, self.header(topic, stamp_ns, frame_id), fields)
