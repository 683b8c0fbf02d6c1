"""TF tree: composition of chains, walking edges backwards, errors, transforms.yaml round trip."""

from __future__ import annotations

import numpy as np
import pytest

from terrainrisk.core.errors import InputError
from terrainrisk.core.geometry import from_xyz_rpy, invert
from terrainrisk.io.tf import TransformTree, load_transforms, save_transforms

A = from_xyz_rpy([1.0, 0.0, 2.0], [0.1, 0.0, 0.3])
B = from_xyz_rpy([0.0, 0.5, 0.0], [0.0, 0.2, 0.0])
C = from_xyz_rpy([0.2, -0.1, 0.4], [0.0, 0.0, -1.0])


def _tree():
    t = TransformTree()
    t.add_static("base_link", "mast", A)
    t.add_static("mast", "/camera", B)  # leading slash of old ROS1 frame ids is dropped
    t.add_static("lidar", "base_link", C)  # published the "wrong" way round
    return t


def test_chains_compose_and_walk_backwards():
    t = _tree()
    np.testing.assert_allclose(t.lookup_static("base_link", "camera"), A @ B, atol=1e-12)
    np.testing.assert_allclose(t.lookup_static("camera", "base_link"), invert(A @ B), atol=1e-12)
    np.testing.assert_allclose(t.lookup_static("base_link", "lidar"), invert(C), atol=1e-12)
    np.testing.assert_allclose(t.lookup_static("lidar", "camera"), C @ A @ B, atol=1e-12)
    np.testing.assert_allclose(t.lookup_static("mast", "mast"), np.eye(4))
    assert t.reachable_static("base_link") == ["base_link", "camera", "lidar", "mast"]


def test_missing_frames_and_broken_chains_list_the_frames():
    t = _tree()
    with pytest.raises(
        InputError,
        match="frame 'velodyne' is not in the bag's static transforms; frames: base_link, camera, lidar, mast",
    ):
        t.lookup_static("base_link", "velodyne")
    t.add_static("odom", "map", np.eye(4))
    with pytest.raises(InputError, match="no static chain links 'base_link' to 'map'"):
        t.lookup_static("base_link", "map")
    with pytest.raises(InputError, match="no transforms at all"):
        TransformTree().lookup_static("a", "b")


def test_transforms_yaml_round_trip(tmp_path):
    data = {
        "base_frame": "base_link",
        "camera": {"frame": "camera", "T_base_frame": A @ B},
        "lidars": {"front": {"frame": "lidar", "T_base_frame": invert(C)}},
        "pose_frame": {"frame": "lidar", "T_base_frame": invert(C)},
        "static_frames": {"mast": A},
    }
    save_transforms(tmp_path / "t.yaml", data)
    back = load_transforms(tmp_path / "t.yaml")
    np.testing.assert_array_equal(back["camera"]["T_base_frame"], A @ B)  # exact: floats as repr
    np.testing.assert_array_equal(back["lidars"]["front"]["T_base_frame"], invert(C))
    assert back["static_frames"]["mast"].shape == (4, 4)
    (tmp_path / "bad.yaml").write_text(
        "base_frame: b\ncamera: {frame: c, T_base_frame: [[1, 0]]}\nlidars: {}\n"
    )
    with pytest.raises(InputError, match="camera.T_base_frame must be 4x4"):
        load_transforms(tmp_path / "bad.yaml")
    with pytest.raises(InputError, match="not found"):
        load_transforms(tmp_path / "none.yaml")
