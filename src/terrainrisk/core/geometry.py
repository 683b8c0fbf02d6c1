"""Rigid transforms as 4x4 matrices, built and applied with scipy's Rotation (vectorised).

Convention: ``T_a_b`` maps points expressed in frame b into frame a (``p_a = T_a_b @ p_b``).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

# Rotation from a camera's optical frame (x right, y down, z forward) to its body frame
# (x forward, y left, z up): the columns are the optical axes written in the body frame.
R_BODY_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def make_transform(rotation: Rotation | np.ndarray, translation: np.ndarray) -> np.ndarray:
    """A 4x4 matrix (or a stack of them) from a Rotation / 3x3 matrices and translations."""
    rot = rotation.as_matrix() if isinstance(rotation, Rotation) else np.asarray(rotation, float)
    t = np.asarray(translation, float)
    shape = rot.shape[:-2]
    out = np.zeros((*shape, 4, 4))
    out[..., :3, :3] = rot
    out[..., :3, 3] = t
    out[..., 3, 3] = 1.0
    return out


def from_xyz_rpy(xyz, rpy) -> np.ndarray:
    """T from a translation and roll/pitch/yaw (rad), R = Rz(yaw) Ry(pitch) Rx(roll) (ROS/URDF)."""
    return make_transform(Rotation.from_euler("xyz", rpy), xyz)


def from_pos_quat(pos: np.ndarray, quat_xyzw: np.ndarray) -> np.ndarray:
    """T (or a stack) from positions (..., 3) and quaternions x y z w (..., 4)."""
    return make_transform(Rotation.from_quat(quat_xyzw), pos)


def to_pos_quat(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions (..., 3) and quaternions x y z w (..., 4) of a transform or stack of them."""
    T = np.asarray(T, float)
    flat = T.reshape(-1, 4, 4)
    quat = Rotation.from_matrix(flat[:, :3, :3]).as_quat()
    return T[..., :3, 3].copy(), quat.reshape(*T.shape[:-2], 4)


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform (or a stack), without a general matrix inverse."""
    T = np.asarray(T, float)
    rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out = np.zeros_like(T)
    out[..., :3, :3] = rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", rt, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def norms3(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    """sqrt(x² + y² + z²) element by element, summed in the order ``np.linalg.norm`` sums the
    three values of a row (x² + y², then + z²), so that it gives that function's values bit for
    bit (a test holds them equal)."""
    s = x * x
    s += y * y
    s += z * z
    return np.sqrt(s, out=s)


def row_norms(v: np.ndarray) -> np.ndarray:
    """The Euclidean norm of each row of an (N, 3) array: ``np.linalg.norm(v, axis=1)``'s values
    (``norms3``), 3-5x faster, with no (N, 3) temporary and no reduction along the short axis."""
    return norms3(v[:, 0], v[:, 1], v[:, 2])


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply one 4x4 transform to points (N, 3); keeps float32 input as float32."""
    pts = np.asarray(points)
    out = pts @ T[:3, :3].T.astype(pts.dtype, copy=False) + T[:3, 3].astype(pts.dtype, copy=False)
    return out


def transform_points_each(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply transform ``T[i]`` (N, 4, 4) to point ``points[i]`` (N, 3)."""
    return np.einsum("nij,nj->ni", T[:, :3, :3], points) + T[:, :3, 3]


def body_to_optical(T_base_body: np.ndarray) -> np.ndarray:
    """Camera mount given as a body frame (x fwd, z up) -> the optical frame's transform."""
    out = np.array(T_base_body, float)
    out[:3, :3] = out[:3, :3] @ R_BODY_OPTICAL
    return out
