"""extract + poses on bags the simulator writes: imported base poses vs the simulator's truth.

The simulator's odometry is the pose of the front LiDAR with a drift (``simulate.odometry``:
``drift_m_per_100m``, ``drift_yaw_deg_per_100m``) and white noise (``noise_m``, ``noise_deg``).
With drift and noise set to 0 the imported base_link poses equal the truth (to 1 mm / 0.01 deg:
float32-free paths, only interpolation of the 200 Hz truth); with the defaults, they stay within
the configured drift over the distance driven plus 4 sigma of noise (position error also picks
up the heading error over the 1 to 2 m lever arm of the LiDAR).
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
from scipy.spatial.transform import Rotation
from simtiny import tiny_params

from terrainrisk.io import extraction, pose_import
from terrainrisk.io.poses import PoseInterpolator, load_poses
from terrainrisk.sim.drive import simulate_site

EXACT = [
    "simulate.odometry.drift_m_per_100m=0.0",
    "simulate.odometry.drift_yaw_deg_per_100m=0.0",
    "simulate.odometry.noise_m=0.0",
    "simulate.odometry.noise_deg=0.0",
]


def _run(tmp_path, extra):
    params = tiny_params(*extra, f"dataset.bags.arroyo_train.path={tmp_path / 'a.bag'}")
    simulate_site(params, "arroyo", tmp_path / "a.bag", tmp_path / "truth", tmp_path / "test")
    ecfg, entry, sensors = extraction.load_config(params, "arroyo_train")
    manifest = extraction.extract_bag(ecfg, entry, sensors, tmp_path / "ext", "arroyo_train")
    pcfg, entry, sensors = pose_import.load_config(params, "arroyo_train")
    report = pose_import.import_poses(
        pcfg, entry, sensors, tmp_path / "ext", tmp_path / "poses", "arroyo_train"
    )
    gt = pd.read_parquet(tmp_path / "truth" / "poses_gt.parquet")
    truth = PoseInterpolator(
        gt.stamp_ns.to_numpy(np.int64),
        gt[["px", "py", "pz"]].to_numpy(),
        gt[["qx", "qy", "qz", "qw"]].to_numpy(),
    )
    table = load_poses(tmp_path / "poses")
    T = truth.interpolate(table.stamp_ns)
    pos_err = np.linalg.norm(T[:, :3, 3] - table.pos, axis=1)
    rot_err = np.degrees(
        (Rotation.from_matrix(T[:, :3, :3]).inv() * Rotation.from_quat(table.quat)).magnitude()
    )
    dist = float(np.linalg.norm(np.diff(gt[["px", "py", "pz"]].to_numpy(), axis=0), axis=1).sum())
    meta = json.loads((tmp_path / "truth" / "meta.json").read_text())
    return manifest, report, pos_err, rot_err, dist, meta["drift"], params


def test_exact_odometry_gives_the_truth(tmp_path):
    manifest, report, pos_err, rot_err, _, _, _ = _run(tmp_path, [*EXACT, "poses.smooth_s=0"])
    assert pos_err.max() < 1e-3 and rot_err.max() < 0.01
    # frames before LIO-SAM's first pose are left out, so the poses cover every kept frame
    assert report["frames_covered"] and manifest["frames"]["selected"] >= 10
    assert manifest["scans"]["front"]["scans"] >= 25 and set(manifest["scans"]) == {
        "front",
        "left",
        "right",
    }


def test_drifting_odometry_stays_within_the_configured_drift(tmp_path):
    _, report, pos_err, rot_err, dist, drift, _ = _run(tmp_path, [])
    assert drift["drift_m_per_100m"] > 0 and dist > 5
    rot_bound = drift["drift_yaw_deg_per_100m"] * dist / 100 + 4 * drift["noise_deg"]
    pos_bound = (
        drift["drift_m_per_100m"] * dist / 100
        + 0.5 * np.radians(drift["drift_yaw_deg_per_100m"] / 100) * dist**2  # integrated heading
        + 4 * drift["noise_m"]
        + 2.5 * np.radians(rot_bound)
    )
    assert rot_err.max() <= rot_bound, (rot_err.max(), rot_bound)
    assert pos_err.max() <= pos_bound, (pos_err.max(), pos_bound)
    assert pos_err.max() > 1e-3  # the drift is really there
    assert report["source"]["pose_frame"] == "velodyne_front"


def test_mojave_preset_extracts_and_imports(tmp_path):
    params = tiny_params(f"dataset.bags.mojave_train.path={tmp_path / 'm.bag'}", site="mojave")
    simulate_site(params, "mojave", tmp_path / "m.bag", tmp_path / "truth", tmp_path / "test")
    ecfg, entry, sensors = extraction.load_config(params, "mojave_train")
    extraction.extract_bag(ecfg, entry, sensors, tmp_path / "ext", "mojave_train")
    pcfg, entry, sensors = pose_import.load_config(params, "mojave_train")
    report = pose_import.import_poses(
        pcfg, entry, sensors, tmp_path / "ext", tmp_path / "poses", "mojave_train"
    )
    assert report["frames_covered"]


def test_the_smoothing_keeps_the_vehicles_motion_and_averages_the_noise(tmp_path):
    """``poses.smooth_s`` (default 0.6 s) on the simulator's drive, pitching over the terrain:
    exact odometry stays within 5 mm and 0.05 deg of the truth (measured: 0.5 mm, 0.016 deg), and
    the default odometry's white noise is averaged (its pose-to-pose error 0.55x in position,
    0.78x in rotation; the drift is the same either way)."""
    _, report, pos_err, rot_err, _, _, _ = _run(tmp_path / "exact", EXACT)
    assert report["smoothing"]["applied"]
    assert pos_err.max() < 5e-3 and rot_err.max() < 0.05
    noisy = {}
    for smooth in ("0", "0.6"):
        _, _, pos_err, rot_err, *_ = _run(tmp_path / smooth, [f"poses.smooth_s={smooth}"])
        # the drift is the same either way: compare what changes from pose to pose
        noisy[smooth] = (np.std(np.diff(pos_err)), np.std(np.diff(rot_err)))
    assert noisy["0.6"][0] < 0.7 * noisy["0"][0] and noisy["0.6"][1] < 0.9 * noisy["0"][1]
