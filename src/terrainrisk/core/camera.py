"""Camera models: intrinsics, distortion, projection and pixel rays (OpenCV, vectorised).

``camera.yaml`` (written by ``extract``) holds ``width``, ``height``, ``K`` (3x3, row-major lists),
``D`` (list), ``distortion_model`` (plumb_bob, rational_polynomial or equidistant) and ``frame_id``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import yaml

from terrainrisk.core.errors import InputError

DISTORTION_MODELS = ("plumb_bob", "rational_polynomial", "equidistant")
# coefficients each model takes (ROS CameraInfo): plumb_bob k1 k2 p1 p2 [k3], rational_polynomial
# k1 k2 p1 p2 k3 k4 k5 k6, equidistant (OpenCV fisheye, Kannala-Brandt) k1 k2 k3 k4
_D_LENGTHS = {"plumb_bob": (4, 5), "rational_polynomial": (8,), "equidistant": (4,)}


@dataclass
class CameraModel:
    """A calibrated camera (ROS CameraInfo semantics)."""

    width: int
    height: int
    K: np.ndarray
    D: np.ndarray = field(default_factory=lambda: np.zeros(5))
    distortion_model: str = "plumb_bob"
    frame_id: str = ""

    def __post_init__(self) -> None:
        self.K = np.asarray(self.K, float).reshape(3, 3)
        self.D = np.asarray(self.D, float).ravel()
        if self.distortion_model not in DISTORTION_MODELS:
            raise InputError(
                f"camera distortion model '{self.distortion_model}' is not supported; "
                f"expected one of {', '.join(DISTORTION_MODELS)}"
            )
        if self.width <= 0 or self.height <= 0:
            raise InputError(f"camera size {self.width}x{self.height} must be positive")
        if len(self.D) == 0:  # CameraInfo of an undistorted camera may leave D empty
            self.D = np.zeros(4 if self.distortion_model == "equidistant" else 5)
        lengths = _D_LENGTHS[self.distortion_model]
        if len(self.D) not in lengths:
            raise InputError(
                f"camera distortion model '{self.distortion_model}' takes "
                f"{' or '.join(map(str, lengths))} coefficients D; got {len(self.D)}"
            )

    @classmethod
    def from_hfov(
        cls, width: int, height: int, hfov_deg: float, D=(0, 0, 0, 0, 0), frame_id: str = ""
    ) -> CameraModel:
        """A camera with square pixels and principal point at the centre, from its horizontal FOV."""
        f = 0.5 * width / np.tan(np.radians(hfov_deg) / 2)
        K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1]])
        return cls(width, height, K, np.asarray(D, float), "plumb_bob", frame_id)

    # --- projection -------------------------------------------------------------------------
    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Project points in the optical frame (N, 3) to pixels (N, 2), distortion included.

        Points must lie in front of the camera (z > 0); callers clip at a near plane first.
        """
        pts = np.ascontiguousarray(points_cam, dtype=np.float64).reshape(-1, 1, 3)
        if len(pts) == 0:
            return np.zeros((0, 2))
        zero = np.zeros(3)
        if self.distortion_model == "equidistant":
            uv, _ = cv2.fisheye.projectPoints(pts, zero, zero, self.K, self.D[:4])
        else:
            uv, _ = cv2.projectPoints(pts, zero, zero, self.K, self.D)
        return uv.reshape(-1, 2)

    def pixel_rays(self, step: int = 1) -> np.ndarray:
        """Unit ray directions (H', W', 3) in the optical frame through pixel centres (undistorted)."""
        us, vs = np.meshgrid(np.arange(0, self.width, step), np.arange(0, self.height, step))
        rays = self.rays_of(np.stack([us, vs], -1).reshape(-1, 2))
        return rays.reshape(us.shape[0], us.shape[1], 3)

    def half_fov(self) -> tuple[float, float]:
        """Half the horizontal and vertical field of view (rad) around the optical axis.

        The pinhole angles of K for plumb_bob (as the clouds crop always took them); for the
        wide-angle models the largest angle of a ray through the image border, if larger."""
        fx, fy = self.K[0, 0], self.K[1, 1]
        half_h = float(np.arctan2(self.width / 2, fx))
        half_v = float(np.arctan2(self.height / 2, fy))
        if self.distortion_model == "plumb_bob":
            return half_h, half_v
        w, h = self.width - 1, self.height - 1
        t = np.linspace(0, 1, 33)
        border = np.concatenate([np.stack([t * w, 0 * t], 1), np.stack([t * w, 0 * t + h], 1),
                                 np.stack([0 * t, t * h], 1), np.stack([0 * t + w, t * h], 1)])  # fmt: skip
        rays = self.rays_of(border)
        az = np.abs(np.arctan2(rays[:, 0], rays[:, 2]))
        el = np.abs(np.arctan2(rays[:, 1], rays[:, 2]))
        return max(half_h, float(az.max())), max(half_v, float(el.max()))

    def rays_of(self, pixels: np.ndarray) -> np.ndarray:
        """Unit rays (N, 3) in the optical frame through pixels (N, 2) (undistorted)."""
        pix = np.asarray(pixels, np.float64).reshape(-1, 1, 2)
        if self.distortion_model == "equidistant":
            norm = cv2.fisheye.undistortPoints(pix, self.K, self.D[:4])
        else:
            crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-9)
            norm = cv2.undistortPoints(pix, self.K, self.D, None, None, criteria=crit)
        norm = norm.reshape(-1, 2)
        rays = np.concatenate([norm, np.ones((len(norm), 1))], 1)
        return rays / np.linalg.norm(rays, axis=1, keepdims=True)

    # --- (de)serialisation ------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {
            "width": int(self.width),
            "height": int(self.height),
            "K": self.K.tolist(),
            "D": self.D.tolist(),
            "distortion_model": self.distortion_model,
            "frame_id": self.frame_id,
        }

    @classmethod
    def from_dict(cls, d: dict, source: str = "camera calibration") -> CameraModel:
        missing = [k for k in ("width", "height", "K") if k not in d]
        if missing:
            raise InputError(
                f"{source} lacks {', '.join(missing)}; expected width, height, K, D, distortion_model"
            )
        return cls(
            int(d["width"]),
            int(d["height"]),
            np.asarray(d["K"], float),
            np.asarray(d.get("D", [0, 0, 0, 0, 0]), float),
            d.get("distortion_model", "plumb_bob") or "plumb_bob",
            d.get("frame_id", ""),
        )

    def save(self, path: str | Path) -> None:
        Path(path).write_text(yaml.safe_dump(self.to_dict(), sort_keys=False))

    @classmethod
    def load(cls, path: str | Path) -> CameraModel:
        path = Path(path)
        if not path.is_file():
            raise InputError(f"camera calibration {path} not found")
        return cls.from_dict(yaml.safe_load(path.read_text()) or {}, str(path))

    @classmethod
    def from_camera_info(cls, msg) -> CameraModel:
        """From a sensor_msgs/CameraInfo message (ROS1 ``K``/``D`` or ROS2 ``k``/``d`` fields)."""
        K = getattr(msg, "k", None)
        if K is None:
            K = msg.K
        D = getattr(msg, "d", None)
        if D is None:
            D = msg.D
        return cls(
            int(msg.width),
            int(msg.height),
            np.asarray(K, float),
            np.asarray(D, float),
            msg.distortion_model or "plumb_bob",
            msg.header.frame_id,
        )


def polygon_mask(polygon_norm, width: int, height: int) -> np.ndarray:
    """A uint8 mask (255 inside) of a polygon given in normalised image coordinates (0..1)."""
    mask = np.zeros((height, width), np.uint8)
    if polygon_norm is not None and len(polygon_norm) >= 3:
        pts = np.asarray(polygon_norm, float) * [width, height]
        cv2.fillPoly(mask, [np.round(pts).astype(np.int32)], 255)
    return mask
