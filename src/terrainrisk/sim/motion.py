"""The vehicle's motion: a drive along the trail, poses that follow the terrain, LIO-SAM drift.

All poses are of base_link in the odom (= world) frame; times are int64 ns since the epoch.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.spatial.transform import Rotation, Slerp

from terrainrisk.core.geometry import make_transform, to_pos_quat
from terrainrisk.core.vehicle import WHEELS, VehicleConfig, wheel_centre, wheel_contact_points
from terrainrisk.sim.config import SimulateConfig
from terrainrisk.sim.world import World


def wheel_offsets(vehicle: VehicleConfig, wheel: str) -> tuple[float, float]:
    """(x, y) of a wheel's contact centre in base_link."""
    return wheel_centre(vehicle.wheelbase, vehicle.track, wheel)


def contact_points_base(vehicle: VehicleConfig, wheels: list[str]) -> np.ndarray:
    """(len(wheels), 2, 3) contact points in base_link: [wheel, side] with side 0 inner, 1 outer
    (the same definition as the labels stage's, :func:`terrainrisk.core.vehicle.wheel_contact_points`)."""
    return wheel_contact_points(vehicle.wheelbase, vehicle.track, vehicle.tyre_width, wheels)


def ground_attitude(world: World, vehicle: VehicleConfig, x, y, yaw) -> tuple[np.ndarray, ...]:
    """z, roll, pitch of base_link resting on the terrain at (x, y) with heading ``yaw``."""
    c, s = np.cos(yaw), np.sin(yaw)
    h = {}
    for w in WHEELS:
        wx, wy = wheel_offsets(vehicle, w)
        h[w] = world.height(x + c * wx - s * wy, y + s * wx + c * wy)
    front = (h["front_left"] + h["front_right"]) / 2
    rear = (h["rear_left"] + h["rear_right"]) / 2
    left = (h["front_left"] + h["rear_left"]) / 2
    right = (h["front_right"] + h["rear_right"]) / 2
    pitch = np.arctan2(rear - front, vehicle.wheelbase)  # nose up = negative pitch (REP-103)
    roll = np.arctan2(left - right, vehicle.track)
    return rear, roll, pitch


def poses_from(x, y, z, roll, pitch, yaw) -> np.ndarray:
    """(N, 4, 4) transforms from positions and roll/pitch/yaw."""
    rot = Rotation.from_euler("xyz", np.stack([roll, pitch, yaw], -1))
    return make_transform(rot, np.stack([x, y, z], -1))


def _smooth_noise(rng: np.random.Generator, s: np.ndarray, wavelengths) -> np.ndarray:
    """Sum of sines of ``s`` with random phases, about [-1, 1]."""
    out = np.zeros_like(s, dtype=float)
    for lam in wavelengths:
        out += np.sin(2 * np.pi * s / (lam * rng.uniform(0.8, 1.25)) + rng.uniform(0, 2 * np.pi))
    return out / np.sqrt(len(wavelengths)) / np.sqrt(0.5) / 2


class Trajectory:
    """Poses on a dense time grid, interpolated (linear position, slerp rotation) at any time."""

    def __init__(self, t_ns: np.ndarray, T: np.ndarray, s: np.ndarray) -> None:
        self.t_ns = np.asarray(t_ns, np.int64)
        self.T = T
        self.s = s  # distance driven (m)
        self._slerp = Slerp((self.t_ns - self.t_ns[0]) / 1e9, Rotation.from_matrix(T[:, :3, :3]))

    def pose_at(self, t_ns) -> np.ndarray:
        """(N, 4, 4) base_link poses at times ``t_ns`` (clipped to the simulated span)."""
        tq = np.clip(
            (np.atleast_1d(np.asarray(t_ns, np.int64)) - self.t_ns[0]) / 1e9,
            0,
            (self.t_ns[-1] - self.t_ns[0]) / 1e9,
        )
        tg = (self.t_ns - self.t_ns[0]) / 1e9
        pos = np.stack([np.interp(tq, tg, self.T[:, i, 3]) for i in range(3)], 1)
        return make_transform(self._slerp(tq), pos)

    def distance_at(self, t_ns) -> np.ndarray:
        return np.interp(
            (np.asarray(t_ns, np.int64) - self.t_ns[0]) / 1e9,
            (self.t_ns - self.t_ns[0]) / 1e9,
            self.s,
        )


def trail_arclength(
    world: World, x_max: float, step: float = 0.05
) -> tuple[np.ndarray, np.ndarray]:
    """Arc length table (S, X) of the trail's centre line from x = 0."""
    xs = np.arange(0.0, x_max, step)
    ys = world.trail.y(xs)
    S = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(xs), np.diff(ys)))])
    return S, xs


def drive(world: World, vehicle: VehicleConfig, sim: SimulateConfig, rng: np.random.Generator,
          start_ns: int, span_s: float, dt: float = 0.002) -> Trajectory:  # fmt: skip
    """The vehicle driving the trail from x = 0 for ``span_s`` seconds (dense poses every ``dt``)."""
    ts = np.arange(0.0, span_s + dt / 2, dt)
    v0 = sim.speed_kmh / 3.6
    speed = v0 * (1 + sim.speed_variation * _smooth_noise(rng, ts, [7.0, 17.0]))
    s = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * dt)])
    S, X = trail_arclength(world, world.x1)
    if s[-1] > S[-1]:
        raise ValueError(f"drive of {s[-1]:.0f} m exceeds the trail ({S[-1]:.0f} m)")
    x = np.interp(s, S, X)
    dy = world.trail.dy(x)
    nrm = np.stack([-dy, np.ones_like(dy)], 1) / np.sqrt(1 + dy**2)[:, None]
    wander = sim.lateral_wander_m * _smooth_noise(rng, s, [35.0, 80.0]) * (1 - np.exp(-s / 15.0))
    px = x + wander * nrm[:, 0]
    py = world.trail.y(x) + wander * nrm[:, 1]
    yaw = np.unwrap(np.arctan2(np.gradient(py), np.gradient(px)))
    z, roll, pitch = ground_attitude(world, vehicle, px, py, yaw)
    # the suspension filters the terrain: smooth height and attitude over ~0.1 s
    sig = 0.05 / dt
    z, roll, pitch = (gaussian_filter1d(a, sig, mode="nearest") for a in (z, roll, pitch))
    t_ns = start_ns + np.round(ts * 1e9).astype(np.int64)
    return Trajectory(t_ns, poses_from(px, py, z, roll, pitch, yaw), s)


def viewpoints(world: World, vehicle: VehicleConfig, s_values: np.ndarray, lateral: np.ndarray,
               dyaw: np.ndarray) -> np.ndarray:  # fmt: skip
    """Poses of a vehicle standing on the trail at arc lengths ``s_values`` (test-set frames)."""
    S, X = trail_arclength(world, world.x1)
    x = np.interp(s_values, S, X)
    dy = world.trail.dy(x)
    nrm = np.stack([-dy, np.ones_like(dy)], 1) / np.sqrt(1 + dy**2)[:, None]
    px = x + lateral * nrm[:, 0]
    py = world.trail.y(x) + lateral * nrm[:, 1]
    yaw = np.arctan2(dy, 1.0) + dyaw
    z, roll, pitch = ground_attitude(world, vehicle, px, py, yaw)
    return poses_from(px, py, z, roll, pitch, yaw)


def drifted(
    T_true: np.ndarray, distance: np.ndarray, sim: SimulateConfig, rng: np.random.Generator
) -> np.ndarray:
    """LIO-SAM-like estimates of poses ``T_true`` (N, 4, 4): slow drift with distance plus noise.

    Like a real odometry, the heading error is integrated: the estimate moves along the true
    increments rotated by its heading error ``psi = drift_yaw_deg_per_100m * distance / 100``, so
    motion over a short stretch is right in the estimate's own frame (what the labels use), while
    the absolute error grows. Position error = that integration (at most ``psi' * distance**2 / 2``)
    + a translation drift ``drift_m_per_100m * distance / 100`` in a random direction (+ noise);
    heading error = ``psi`` (+ noise).
    """
    o = sim.odometry
    n = len(T_true)
    u = rng.standard_normal(3) * [1.0, 1.0, 0.3]
    u /= np.linalg.norm(u)
    yaw_sign = rng.choice([-1.0, 1.0])
    dp = u[None] * (o.drift_m_per_100m * distance / 100.0)[
        :, None
    ] + o.noise_m * rng.standard_normal((n, 3))
    dyaw = np.radians(yaw_sign * o.drift_yaw_deg_per_100m * distance / 100.0)
    drot = np.radians(o.noise_deg) * rng.standard_normal((n, 3))
    drot[:, 2] += dyaw
    R_err = Rotation.from_rotvec(drot)
    out = T_true.copy()
    out[:, :3, :3] = (R_err * Rotation.from_matrix(T_true[:, :3, :3])).as_matrix()
    p = T_true[:, :3, 3]
    if n > 1:
        inc = np.diff(p, axis=0)
        psi = 0.5 * (dyaw[1:] + dyaw[:-1])  # heading error over each increment
        c, s = np.cos(psi), np.sin(psi)
        rotated = np.column_stack(
            [c * inc[:, 0] - s * inc[:, 1], s * inc[:, 0] + c * inc[:, 1], inc[:, 2]]
        )
        p = np.vstack([p[:1], p[:1] + np.cumsum(rotated, axis=0)])
    out[:, :3, 3] = p + dp
    return out


def key_frames(T: np.ndarray, dist_m: float = 1.0, angle_rad: float = 0.2) -> np.ndarray:
    """Indices of LIO-SAM key frames: the first pose, then each moved >= dist_m or turned >= angle_rad."""
    keep = [0]
    pos, quat = to_pos_quat(T)
    rots = Rotation.from_quat(quat)
    for i in range(1, len(T)):  # sequential by nature (each test is against the last key frame)
        j = keep[-1]
        if (
            np.linalg.norm(pos[i] - pos[j]) >= dist_m
            or (rots[j].inv() * rots[i]).magnitude() >= angle_rad
        ):
            keep.append(i)
    return np.array(keep, int)
