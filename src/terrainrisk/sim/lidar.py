"""Velodyne VLP-32C-like scans: a spinning sweep cast against the world while the vehicle moves.

Each firing (column) is cast from the LiDAR's pose at its own time, and its points are written
in the LiDAR frame *at that time* (as the driver does), so motion distortion is real. Fields:
``x y z intensity`` (float32), ``ring`` (uint16, 0 = lowest beam), ``time`` (float32 s since the
scan's stamp). Only valid returns are written. Dust (spurious near returns) gets class id
:data:`DUST` in the truth.
"""

from __future__ import annotations

import numpy as np

from terrainrisk.core.ontology import class_id
from terrainrisk.core.sensors import LidarModelConfig
from terrainrisk.sim.config import LidarSimConfig
from terrainrisk.sim.motion import Trajectory
from terrainrisk.sim.render import Vehicle
from terrainrisk.sim.world import World

DUST = 254
"""Truth class id of spurious dust returns (not an ontology class)."""

# VLP-32C beam elevations (deg), -25 .. +15, non-uniform, dense near the horizon
VLP32C_ELEVATIONS_DEG = np.sort(np.array([
    -25.0, -1.0, -1.667, -15.639, -11.31, 0.0, -0.667, -8.843, -7.254, 0.333, -0.333, -6.148,
    -5.333, 1.333, 0.667, -4.0, -4.667, 1.667, 1.0, -3.667, -3.333, 3.333, 2.333, -2.667, -3.0,
    7.0, 4.667, -2.333, -2.0, 15.0, 10.333, -1.333,
]))  # fmt: skip


class LidarSim:
    """One LiDAR mounted at ``T_base_lidar``."""

    def __init__(self, world: World, vehicle: Vehicle, T_base_lidar: np.ndarray, model: LidarModelConfig,
                 cfg: LidarSimConfig, reflectivity: dict[int, float]) -> None:  # fmt: skip
        self.world, self.T_bl, self.model, self.cfg = world, T_base_lidar, model, cfg
        self.ncol = int(round(360.0 / model.azimuth_resolution_deg))
        self.period = 1.0 / model.rate_hz
        el = np.radians(VLP32C_ELEVATIONS_DEG)
        az = (
            -np.arange(self.ncol) * 2 * np.pi / self.ncol
        )  # clockwise seen from above, as Velodynes spin
        A, E = np.meshgrid(az, el, indexing="ij")  # (ncol, 32)
        self.dirs = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], -1)
        self.ring = np.broadcast_to(np.arange(len(el), dtype=np.uint16), A.shape)
        self.az = A
        self.col_time = np.arange(self.ncol) * self.period / self.ncol
        d_base = self.dirs.reshape(-1, 3) @ T_base_lidar[:3, :3].T
        self.t_vehicle = vehicle.hood_hit(
            np.broadcast_to(T_base_lidar[:3, 3], d_base.shape).copy(), d_base
        )
        self.refl = np.full(256, 0.3, np.float32)
        for k, v in reflectivity.items():
            self.refl[k] = v
        self.refl[class_id("vehicle")] = 0.6

    def scan(
        self, traj: Trajectory, stamp_ns: int, rng: np.random.Generator
    ) -> dict[str, np.ndarray]:
        """One sweep starting at ``stamp_ns``: fields of the valid points in message order + truth."""
        nc, nr = self.dirs.shape[:2]
        t_col = stamp_ns + np.round(self.col_time * 1e9).astype(np.int64)
        T_wl = traj.pose_at(t_col) @ self.T_bl  # (ncol, 4, 4)
        dirs_w = np.einsum("cij,crj->cri", T_wl[:, :3, :3], self.dirs).reshape(-1, 3)
        orig_w = np.repeat(T_wl[:, :3, 3], nr, 0)
        hits = self.world.cast(orig_w, dirs_w)
        t = hits["t"]
        pts_w = orig_w + np.where(np.isfinite(t), t, 0)[:, None] * dirs_w
        cls = self.world.classify(hits, pts_w)
        cosi = np.abs(np.einsum("ij,ij->i", hits["normal"], dirs_w))
        veh = self.t_vehicle < t
        t = np.where(veh, self.t_vehicle, t)
        cls[veh] = class_id("vehicle")
        cosi[veh] = 0.8
        m, c = self.model, self.cfg
        n = len(t)
        r = t + c.range_noise_m * rng.standard_normal(n)
        p_drop = (
            c.dropout_base
            + c.dropout_far * np.clip(t / m.max_range, 0, 1) ** 2
            + c.dropout_grazing * (1 - cosi) ** 6
        )
        valid = np.isfinite(t) & (r >= m.min_range) & (t <= m.max_range) & (rng.random(n) >= p_drop)
        intensity = (
            255
            * self.refl[cls]
            * (0.35 + 0.65 * cosi)
            * np.clip(1 + 0.1 * rng.standard_normal(n), 0.5, 1.5)
        )
        dust = np.zeros(n, bool)
        # dust: clumps of spurious near returns in front of whatever is behind them
        for _ in range(rng.poisson(c.dust_clumps_per_scan)):  # a few per scan, not per point
            az0 = rng.uniform(-np.pi, np.pi)
            r0 = rng.uniform(1.0, 6.0)
            daz = np.angle(np.exp(1j * (self.az.reshape(-1) - az0)))
            width = np.radians(rng.uniform(1.5, 4.0))
            near = (np.abs(daz) < width) & (VLP32C_ELEVATIONS_DEG[self.ring.reshape(-1)] < 3.0)
            idx = np.flatnonzero(near)
            k = min(len(idx), max(1, rng.poisson(c.dust_points_per_clump)))
            pick = rng.choice(idx, k, replace=False) if len(idx) else idx
            rd = r0 + 0.3 * rng.standard_normal(len(pick))
            ok = (rd >= max(m.min_range, 0.8)) & ((rd < t[pick]) | ~np.isfinite(t[pick]))
            pick, rd = pick[ok], rd[ok]
            r[pick] = rd
            valid[pick] = True
            dust[pick] = True
            cls[pick] = DUST
            intensity[pick] = rng.uniform(1, 12, len(pick))
        r = np.where(valid, r, 0.0)
        local = self.dirs.reshape(-1, 3) * r[:, None]
        col_of = np.repeat(np.arange(nc), nr)
        v = valid
        out_w = orig_w + dirs_w * r[:, None]
        return {
            "x": local[v, 0].astype(np.float32),
            "y": local[v, 1].astype(np.float32),
            "z": local[v, 2].astype(np.float32),
            "intensity": np.clip(intensity[v], 0, 255).astype(np.float32),
            "ring": self.ring.reshape(-1)[v].astype(np.uint16),
            "time": self.col_time[col_of[v]].astype(np.float32),
            "_cls": cls[v].astype(np.uint8),
            "_dust": dust[v],
            "_world": out_w[v],
        }
