"""``poses.smooth_s`` (terrainrisk.io.poses.smooth_poses): the odometry's pose-to-pose jitter is
averaged out, a vehicle's smooth motion is kept exactly, and no fit reaches across a gap."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from terrainrisk.core.errors import ConfigError
from terrainrisk.io.pose_import import PosesConfig
from terrainrisk.io.poses import NS, PoseTable, smooth_poses

GAP = int(0.5 * NS)


def _drive(t: np.ndarray) -> tuple[np.ndarray, Rotation]:
    """Accelerating along x, drifting sideways, climbing, turning and pitching at constant
    rates: every coordinate and rotation vector quadratic (or linear) in time."""
    pos = np.column_stack([8 * t + 0.3 * t**2, 0.2 * t**2, 0.05 * t])
    rot = Rotation.from_rotvec(np.column_stack([0 * t, 0.01 * t, 0.1 * t]))
    return pos, rot


def _table(t: np.ndarray, pos: np.ndarray, rot: Rotation) -> PoseTable:
    return PoseTable(np.round(t * NS).astype(np.int64), pos, rot.as_quat())


def test_a_smooth_motion_is_kept():
    t = np.arange(0, 10, 0.1)
    pos, rot = _drive(t)
    out, info = smooth_poses(_table(t, pos, rot), 0.6, GAP)
    np.testing.assert_allclose(out.pos, pos, atol=1e-6)
    assert (Rotation.from_quat(out.quat).inv() * rot).magnitude().max() < 1e-4  # (the rotvecs
    # relative to each pose are nearly, not exactly, linear: 1e-4 rad is 0.006 deg)
    assert info["applied"] and info["position_change_max_m"] < 1e-6
    np.testing.assert_array_equal(out.stamp_ns, np.round(t * NS).astype(np.int64))


def test_pose_to_pose_noise_is_averaged():
    rng = np.random.default_rng(0)
    t = np.arange(0, 20, 0.15)  # the synthetic odometry's rate
    pos, rot = _drive(t)
    noisy_pos = pos + 0.01 * rng.standard_normal(pos.shape)
    noisy_rot = Rotation.from_rotvec(np.radians(0.05) * rng.standard_normal((len(t), 3))) * rot
    out, info = smooth_poses(_table(t, noisy_pos, noisy_rot), 0.6, GAP)
    inner = slice(3, -3)
    err_before = np.linalg.norm(noisy_pos - pos, axis=1)[inner]
    err_after = np.linalg.norm(out.pos - pos, axis=1)[inner]
    assert np.sqrt(np.mean(err_after**2)) < 0.75 * np.sqrt(np.mean(err_before**2))
    rot_before = (noisy_rot.inv() * rot).magnitude()[inner]
    rot_after = (Rotation.from_quat(out.quat).inv() * rot).magnitude()[inner]
    assert np.sqrt(np.mean(rot_after**2)) < 0.75 * np.sqrt(np.mean(rot_before**2))
    assert 0.003 < info["position_change_rms_m"] < 0.02


def test_no_fit_reaches_across_a_gap():
    """Two stretches 2 s apart, the second 5 m off to the side (a relocalisation): each stretch is
    smoothed alone, so the poses next to the gap do not lean towards the other side."""
    t = np.concatenate([np.arange(0, 5, 0.1), np.arange(7, 12, 0.1)])
    pos, rot = _drive(t)
    pos[t > 6, 1] += 5.0
    out, _ = smooth_poses(_table(t, pos, rot), 0.6, GAP)
    np.testing.assert_allclose(out.pos, pos, atol=1e-6)
    # without the gap rule (a gap threshold longer than the gap) the jump is smeared
    smeared, _ = smooth_poses(_table(t, pos, rot), 5.0, int(3 * NS))
    assert np.abs(smeared.pos - pos).max() > 0.2


def test_off_and_too_short_leave_the_poses_as_they_are():
    t = np.arange(0, 2, 0.1)
    pos, rot = _drive(t)
    table = _table(t, pos + 0.01, rot)
    out, info = smooth_poses(table, 0.0, GAP)
    assert out is table and info == {"window_s": 0.0, "applied": False}
    short = _table(t[:2], pos[:2], rot[:2])
    assert smooth_poses(short, 0.6, GAP)[0] is short
    # a window holding fewer than 3 poses keeps that pose: 0.1 s window at 10 Hz
    out, _ = smooth_poses(table, 0.1, GAP)
    np.testing.assert_allclose(out.pos, table.pos)


def test_smooth_s_is_validated():
    with pytest.raises(ConfigError, match="poses.smooth_s"):
        PosesConfig(smooth_s=-0.1).validate()
    PosesConfig(smooth_s=0.0).validate()


def test_blocks_of_poses_give_the_same_poses(monkeypatch):
    """IMU-rate odometry is fitted a block of poses at a time (memory); the blocks' seams change
    nothing."""
    import terrainrisk.io.poses as poses_mod

    rng = np.random.default_rng(1)
    t = np.arange(0, 6, 0.01)
    pos, rot = _drive(t)
    table = _table(t, pos + 0.01 * rng.standard_normal(pos.shape), rot)
    whole, _ = smooth_poses(table, 0.6, GAP)
    monkeypatch.setattr(poses_mod, "SMOOTH_BLOCK", 500)  # blocks of 8 poses
    blocks, _ = smooth_poses(table, 0.6, GAP)
    np.testing.assert_allclose(blocks.pos, whole.pos, atol=1e-12)
    np.testing.assert_allclose(blocks.quat, whole.quat, atol=1e-12)
