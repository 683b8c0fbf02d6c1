"""The one schema of the ``sensors`` params section (conf/sensors/): topics, frames, sensor models.

Read by the stages that open a bag (extract, poses), by labels (the hood polygon) and by the
simulator, which renders what it describes (mounts, camera and LiDAR models). Defaults are those
of conf/sensors/rzr.yaml (a test keeps them equal); the entries of ``lidars`` have none.
The schema's types are what every reader needs; ``validate_renderable`` checks what the simulator
needs on top (mounts, at least one LiDAR, the odometry's pose frame being a LiDAR's).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from terrainrisk.core.errors import ConfigError

TIME_FIELDS = ("auto", "none", "velodyne", "ouster", "luminar", "livox", "hesai")
"""settings of ``sensors.lidars.<id>.time_field`` (the layouts of terrainrisk.io.point_time)"""


def _need(cond: bool, key: str, msg: str) -> None:
    if not cond:
        raise ConfigError(f"params '{key}': {msg}")


@dataclass
class Mount:
    xyz: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    """translation (m) of the sensor frame in base_link"""
    rpy: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    """roll, pitch, yaw (rad), R = Rz(yaw) Ry(pitch) Rx(roll)"""


@dataclass
class CameraModelConfig:
    width: int = 480
    """image width (px)"""
    height: int = 297
    """image height (px)"""
    hfov_deg: float = 80.0
    """horizontal field of view (deg) of the undistorted pinhole"""
    D: list[float] = field(default_factory=lambda: [-0.05, 0.01, 0.0005, -0.0003, 0.0])
    """plumb_bob distortion k1 k2 p1 p2 k3"""


@dataclass
class CameraSensor:
    image_topic: str = "/camera/front/image_raw/compressed"
    """sensor_msgs/CompressedImage (JPEG/PNG) or sensor_msgs/Image topic"""
    info_topic: str | None = "/camera/front/camera_info"
    """sensor_msgs/CameraInfo topic; null when ``calibration`` is given instead"""
    frame: str = "camera_front_optical"
    """camera optical frame in the TF tree (z forward, x right, y down)"""
    # a path (str) or an inline mapping: OmegaConf has no union of the two, hence Any
    calibration: Any = None
    """optional calibration instead of CameraInfo: a camera.yaml path or an inline mapping
    (width, height, K, D, distortion_model)"""
    mount: Mount = field(default_factory=lambda: Mount([1.2, 0.0, 1.75], [0.0, 0.20, 0.0]))
    """camera *body* frame (x forward, z up) in base_link, rendered by the simulator (extract
    reads the bag's /tf_static); the optical frame is derived"""
    model: CameraModelConfig = field(default_factory=CameraModelConfig)
    """pinhole + radial-tangential model rendered by the simulator (extract reads CameraInfo)"""
    hood_polygon: list[list[float]] = field(
        default_factory=lambda: [
            [0.0, 1.0], [0.0, 0.93], [0.2, 0.87], [0.8, 0.87], [1.0, 0.93], [1.0, 1.0]
        ]
    )  # fmt: skip
    """the vehicle's own pixels, excluded from every mask: a polygon in normalised image
    coordinates (x right, y down, 0..1); empty for none"""


@dataclass
class LidarSensor:
    topic: str
    """sensor_msgs/PointCloud2 topic"""
    frame: str
    """LiDAR frame in the TF tree"""
    mount: Mount | None = None
    """LiDAR frame in base_link, rendered by the simulator (extract reads /tf_static); null on
    recorded drives"""
    time_field: str | None = None
    """per-point time for deskewing: velodyne (``time``), ouster (``t``), luminar (``time_sec`` +
    ``time_nsec``), livox or hesai (absolute ``timestamp``), auto (detected from the fields
    present; also what null means) or none (no deskew); see terrainrisk.io.point_time"""


@dataclass
class LidarModelConfig:
    rate_hz: float = 10.0
    """spin rate (scans per second)"""
    azimuth_resolution_deg: float = 0.8
    """azimuth step between firings (deg)"""
    max_range: float = 100.0
    """farthest return (m)"""
    min_range: float = 0.5
    """nearest return (m)"""


@dataclass
class OdometrySensor:
    topic: str | None = "/lio_sam/mapping/odometry"
    """nav_msgs/Odometry topic of the odometry (LIO-SAM's mapping odometry); null for none"""
    frame_id: str | None = "odom"
    """header frame of the odometry messages (as the simulator writes them)"""
    child_frame_id: str | None = "odom_mapping"
    """child frame id of the messages (as written; LIO-SAM uses odom_mapping)"""
    pose_frame: str | None = "velodyne_front"
    """the frame whose pose the odometry gives (LIO-SAM: its LiDAR frame); null = base_frame"""


@dataclass
class SensorsConfig:
    """Schema of the ``sensors`` params section."""

    base_frame: str = "base_link"
    """vehicle body frame (REP-105)"""
    odom_frame: str = "odom"
    """odometry frame (REP-105)"""
    tf_static_topic: str | None = "/tf_static"
    """static transforms topic (tf2_msgs/TFMessage)"""
    tf_topic: str | None = "/tf"
    """dynamic transforms topic (read for TF-chain poses, or for mounts with extract.tf_dynamic;
    not written by the simulator)"""
    camera: CameraSensor = field(default_factory=CameraSensor)
    """the camera whose images are extracted"""
    lidars: dict[str, LidarSensor] = field(default_factory=dict)
    """LiDARs by id"""
    lidar_model: LidarModelConfig = field(default_factory=LidarModelConfig)
    """LiDAR model shared by all LiDARs, rendered by the simulator"""
    odometry: OdometrySensor = field(default_factory=OdometrySensor)
    """the odometry topic and the frame it gives the pose of"""

    def validate(self) -> None:
        """What every reader needs: known per-point time settings."""
        for k, li in self.lidars.items():
            _need(li.time_field is None or li.time_field in TIME_FIELDS, f"sensors.lidars.{k}.time_field",
                  f"'{li.time_field}' is not known; expected one of {', '.join(TIME_FIELDS)}")  # fmt: skip

    def validate_renderable(self) -> None:
        """What the simulator needs to render these sensors."""
        m = self.camera.model
        _need(m.width > 0 and m.height > 0, "sensors.camera.model",
              f"size {m.width}x{m.height} must be positive")  # fmt: skip
        _need(
            0 < m.hfov_deg < 170,
            "sensors.camera.model.hfov_deg",
            f"{m.hfov_deg} must be in (0, 170)",
        )
        _need(
            bool(self.camera.info_topic),
            "sensors.camera.info_topic",
            "the simulator writes CameraInfo: set a topic",
        )
        _need(len(self.lidars) > 0, "sensors.lidars", "at least one LiDAR is needed")
        for k, li in self.lidars.items():
            _need(
                li.mount is not None,
                f"sensors.lidars.{k}.mount",
                "the simulator needs every LiDAR's mount",
            )
        frames = [li.frame for li in self.lidars.values()]
        _need(self.odometry.pose_frame in frames, "sensors.odometry.pose_frame",
              f"'{self.odometry.pose_frame}' is not a LiDAR frame; known: {', '.join(frames)}")  # fmt: skip
        _need(
            bool(self.odometry.topic),
            "sensors.odometry.topic",
            "the simulator writes odometry: set a topic",
        )
        _need(
            bool(self.tf_static_topic),
            "sensors.tf_static_topic",
            "the simulator writes /tf_static: set a topic",
        )
        lm = self.lidar_model
        _need(lm.rate_hz > 0, "sensors.lidar_model.rate_hz", "must be > 0")
        _need(
            0 < lm.azimuth_resolution_deg <= 10,
            "sensors.lidar_model.azimuth_resolution_deg",
            "must be in (0, 10]",
        )
        _need(
            0 <= lm.min_range < lm.max_range,
            "sensors.lidar_model.min_range",
            "must be >= 0 and < max_range",
        )
