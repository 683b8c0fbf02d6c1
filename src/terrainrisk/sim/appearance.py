"""How surfaces look: world-coordinate textures, Lambert shading with sky ambient, sky, sensor.

Textures are functions of the world position, so a patch of ground looks the same from every
frame. All functions work on flat arrays of hit points (vectorised).
"""

from __future__ import annotations

import numpy as np

from terrainrisk.core.ontology import class_id
from terrainrisk.sim.config import SiteConfig
from terrainrisk.sim.world import ValueNoise, World

ALBEDO_SCALE = 200.0


def sun_direction(site: SiteConfig) -> np.ndarray:
    """Unit vector toward the sun in the world frame."""
    az, el = np.radians(site.sun.azimuth_deg), np.radians(site.sun.elevation_deg)
    return np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])


class Appearance:
    """Albedo of every hit, light and sky of one site."""

    def __init__(self, world: World, rng: np.random.Generator) -> None:
        self.world = world
        self.site = world.site
        self.sun = sun_direction(self.site)
        self.textures: dict[int, tuple] = {}
        for name, mat in self.site.palette.items():
            g = max(mat.grain_m, 0.02)
            self.textures[class_id(name)] = (
                np.asarray(mat.color, np.float32) / 255.0,
                float(mat.variation),
                [ValueNoise(rng, g), ValueNoise(rng, g * 4), ValueNoise(rng, g * 16)],
                ValueNoise(rng, g * 8),  # hue
            )
        self._track_noise = ValueNoise(rng, 6.0)
        self._obj_noise = [ValueNoise(rng, 0.15), ValueNoise(rng, 0.6)]
        self._fine = ValueNoise(rng, 0.03)
        s = self.site.sun
        zen = np.asarray(s.sky_zenith, np.float32) / 255.0
        self.ambient_rgb = s.ambient * (zen / zen.mean()) ** 0.25  # sky light is bluish
        # the ground's albedo rasterised once in world coordinates (uint8, ALBEDO_SCALE per unit)
        w = world
        self.albedo_map = np.empty((w.tex_nx, w.tex_ny, 3), np.uint8)
        ys = w.y0 + np.arange(w.tex_ny) * w.tex_res
        for i0, i1 in w.tex_blocks():
            X, Y = np.meshgrid(w.x0 + np.arange(i0, i1) * w.tex_res, ys, indexing="ij")
            a = self.terrain_albedo(w.class_map[i0:i1].ravel(), X.ravel(), Y.ravel())
            self.albedo_map[i0:i1] = np.clip(a * ALBEDO_SCALE, 0, 255).reshape(i1 - i0, w.tex_ny, 3)

    def ground_albedo(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Albedo of terrain points: bilinear in the raster, times a fine grain."""
        w = self.world
        fx = np.clip((x - w.x0) / w.tex_res, 0, w.tex_nx - 1.001)
        fy = np.clip((y - w.y0) / w.tex_res, 0, w.tex_ny - 1.001)
        ix, iy = fx.astype(np.intp), fy.astype(np.intp)
        ax, ay = (fx - ix)[:, None].astype(np.float32), (fy - iy)[:, None].astype(np.float32)
        m = self.albedo_map
        top = m[ix, iy] * (1 - ay) + m[ix, iy + 1] * ay
        bot = m[ix + 1, iy] * (1 - ay) + m[ix + 1, iy + 1] * ay
        a = (top * (1 - ax) + bot * ax) / ALBEDO_SCALE
        return a * (0.9 + 0.2 * self._fine(x, y))[:, None]

    def terrain_albedo(self, cls: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        out = np.zeros((len(cls), 3), np.float32)
        for cid in np.unique(cls):
            sel = cls == cid
            base, var, octs, hue = self.textures[int(cid)]
            xs, ys = x[sel], y[sel]
            f = 0.5 * octs[0](xs, ys) + 0.3 * octs[1](xs, ys) + 0.2 * octs[2](xs, ys)
            b = 1 + 2.2 * var * (f - 0.5)
            h = hue(xs, ys) - 0.5
            col = base[None] * b[:, None] * (1 + var * np.stack([h, 0.3 * h, -h], 1))
            out[sel] = col
        # tyre tracks: darker ruts at the wheels' lateral offsets, patchy along the trail
        trail = cls == self.world.trail_class
        if trail.any():
            d = self.world.trail.signed_distance(x[trail], y[trail])
            half = 1.52 / 2
            rut = np.exp(-0.5 * ((np.abs(np.abs(d) - half)) / 0.15) ** 2)
            strength = self.site.trail.track_darkening * (
                0.5 + self._track_noise(x[trail], y[trail])
            )
            out[trail] *= (1 - strength * rut)[:, None]
        return out

    def object_albedo(self, geom: np.ndarray, prim: np.ndarray, points: np.ndarray) -> np.ndarray:
        out = np.zeros((len(geom), 3), np.float32)
        for g in np.unique(geom):
            sel = geom == g
            out[sel] = self.world.geom_colors[int(g)][prim[sel]]
        # fine structure (leaves, cracks) in world coordinates
        px, py, pz = points[:, 0], points[:, 1], points[:, 2]
        f = 0.6 * self._obj_noise[0](px + 0.7 * pz, py - 0.4 * pz) + 0.4 * self._obj_noise[1](
            px - 0.5 * pz, py + 0.8 * pz
        )
        return out * (0.7 + 0.6 * f)[:, None]

    def shade(self, albedo: np.ndarray, normals: np.ndarray, lit: np.ndarray) -> np.ndarray:
        """Lambert under the sun (where ``lit``) plus bluish sky ambient; linear RGB 0..1+."""
        ndl = np.clip(normals @ self.sun, 0, None) * lit
        # ambient: more sky for surfaces facing up
        sky_vis = 0.6 + 0.4 * np.clip(normals[:, 2], 0, 1)
        light = self.ambient_rgb[None] * sky_vis[:, None] + self.site.sun.intensity * ndl[:, None]
        return albedo * light

    def sky(self, dirs: np.ndarray) -> np.ndarray:
        s = self.site.sun
        zen = np.asarray(s.sky_zenith, np.float32) / 255.0
        hor = np.asarray(s.sky_horizon, np.float32) / 255.0
        a = np.clip(dirs[:, 2], 0, 1) ** 0.6
        col = hor[None] * (1 - a[:, None]) + zen[None] * a[:, None]
        glow = np.clip(dirs @ self.sun, 0, 1) ** 40
        return col + 0.5 * glow[:, None]

    def haze(self, rgb: np.ndarray, dist: np.ndarray) -> np.ndarray:
        hor = np.asarray(self.site.sun.sky_horizon, np.float32) / 255.0
        k = (1 - np.exp(-dist / 700.0))[:, None]
        return rgb * (1 - k) + hor[None] * k


def sensor(
    rgb_lin: np.ndarray, gain: float, noise_sigma: float, rng: np.random.Generator
) -> np.ndarray:
    """Linear RGB (H, W, 3) -> uint8 through exposure, a gamma-like tone curve and noise."""
    v = np.clip(rgb_lin * np.float32(gain), 0, None)
    v = 255.0 * (v / (1 + 0.15 * v)) ** (1 / 1.6)  # soft shoulder, display gamma
    v += rng.normal(0.0, noise_sigma, v.shape).astype(np.float32)
    return np.clip(v, 0, 255).astype(np.uint8)
