"""The procedural world: heightfield terrain, a meandering trail, surfaces and object meshes.

World frame = odom frame: z up, x along the trail's general direction; the drive starts at
x = 0 on the trail centre line (heading +x), and the terrain there is at z = 0.
The world is a few big triangle meshes in one open3d ``RaycastingScene``: geometry 0 is the
terrain (surface class from :meth:`World.terrain_class` at the hit point), then one merged mesh
per object class; per-triangle base colours are kept for shading.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d
from scipy.ndimage import gaussian_filter, map_coordinates

from terrainrisk.core.ontology import class_id
from terrainrisk.sim.config import SiteConfig


class ValueNoise:
    """Smooth 2-D value noise in [0, 1] from a seeded random grid (tiles every ``size`` cells)."""

    def __init__(self, rng: np.random.Generator, spacing: float, size: int = 256) -> None:
        self.spacing = float(spacing)
        self.grid = rng.random((size, size)).astype(np.float32)

    def __call__(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        coords = np.stack([np.ravel(x) / self.spacing, np.ravel(y) / self.spacing])
        out = map_coordinates(self.grid, coords, order=1, mode="grid-wrap")
        # smoothstep-like contrast keeps the bilinear cells from showing
        return out.reshape(np.shape(x))


def fractal(noises: list[ValueNoise], x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Sum of octaves (halving weights), normalised to about [0, 1]."""
    acc = np.zeros(np.shape(x), np.float32)
    wsum = 0.0
    for i, n in enumerate(noises):
        w = 0.5**i
        acc += w * n(x, y)
        wsum += w
    return acc / wsum


class Trail:
    """The trail's centre line y = c(x) (a sum of meanders with c(0) = c'(0) = 0)."""

    def __init__(self, rng: np.random.Generator, amplitude: float, wavelength: float) -> None:
        ratios = np.array([1.0, 0.43, 2.6])
        self.k = 2 * np.pi / (wavelength * ratios * rng.uniform(0.8, 1.25, 3))
        self.a = amplitude * np.array([1.0, 0.35, 0.8]) * rng.choice([-1.0, 1.0], 3)
        self.a /= np.sqrt(len(self.a))

    def y(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, float)[..., None]
        return (self.a * (1 - np.cos(self.k * x))).sum(-1)

    def dy(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, float)[..., None]
        return (self.a * self.k * np.sin(self.k * x)).sum(-1)

    def signed_distance(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Approximate signed lateral distance (m, + left) of points from the centre line."""
        return (np.asarray(y) - self.y(x)) / np.sqrt(1 + self.dy(x) ** 2)


@dataclass
class ObjectMeshes:
    vertices: np.ndarray  # (V, 3) float32
    triangles: np.ndarray  # (T, 3) uint32
    colors: np.ndarray  # (T, 3) float32 per-triangle albedo
    count: int


def _template(kind: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit template mesh of an object class: vertices, triangles, per-triangle part (0/1)."""
    if kind in ("bush", "rock"):
        m = o3d.geometry.TriangleMesh.create_sphere(
            radius=0.5, resolution=6 if kind == "bush" else 4
        )
        v, t = np.asarray(m.vertices), np.asarray(m.triangles)
        return v, t, np.zeros(len(t), int)
    if kind == "grass":
        m = o3d.geometry.TriangleMesh.create_cone(radius=0.5, height=1.0, resolution=7, split=1)
        v, t = np.asarray(m.vertices), np.asarray(m.triangles)
        return v, t, np.zeros(len(t), int)
    if kind == "log":
        m = o3d.geometry.TriangleMesh.create_cylinder(
            radius=0.5, height=1.0, resolution=10, split=1
        )
        v = np.asarray(m.vertices)[:, [2, 0, 1]]  # axis along x
        return v, np.asarray(m.triangles), np.zeros(len(m.triangles), int)
    if kind == "tree":
        trunk = o3d.geometry.TriangleMesh.create_cylinder(
            radius=0.05, height=0.45, resolution=6, split=1
        )
        trunk.translate([0, 0, 0.225])
        crown = o3d.geometry.TriangleMesh.create_sphere(radius=0.5, resolution=6)
        cv = np.asarray(crown.vertices) * [0.6, 0.6, 0.65] + [0, 0, 0.65]
        tv = np.asarray(trunk.vertices)
        v = np.concatenate([tv, cv])
        t = np.concatenate([np.asarray(trunk.triangles), np.asarray(crown.triangles) + len(tv)])
        part = np.concatenate(
            [np.ones(len(trunk.triangles), int), np.zeros(len(crown.triangles), int)]
        )
        return v, t, part
    raise KeyError(kind)


class World:
    """Terrain, trail, surfaces and objects of one site, with a ray-casting scene."""

    def __init__(
        self, site: SiteConfig, x_range: tuple[float, float], rng: np.random.Generator
    ) -> None:
        self.site = site
        w = site.world
        self.x0, self.x1 = float(x_range[0]), float(x_range[1])
        self.y0, self.y1 = -w.width_m / 2, w.width_m / 2
        self.res = w.resolution_m
        self.trail = Trail(rng, site.trail.curve_amplitude_m, site.trail.curve_wavelength_m)
        self.trail_class = class_id(site.trail.material)
        self.half_width = site.trail.width_m / 2
        self._edge_noise = ValueNoise(rng, 4.0)
        mats = site.terrain.materials
        self.material_ids = np.array([class_id(k) for k in mats], np.uint8)
        self.material_weights = np.array([mats[k] for k in mats], np.float32)
        self._material_noise = [
            [
                ValueNoise(rng, site.terrain.material_scale_m),
                ValueNoise(rng, site.terrain.material_scale_m / 3),
            ]
            for _ in mats
        ]
        self._build_heightfield(rng)
        self._build_surface_map()
        self.objects: dict[str, ObjectMeshes] = {}
        self._place_objects(rng)
        self._build_scene()

    # --- terrain -----------------------------------------------------------------------------
    def _build_heightfield(self, rng: np.random.Generator) -> None:
        t = self.site.terrain
        nx = int(np.ceil((self.x1 - self.x0) / self.res)) + 1
        ny = int(np.ceil((self.y1 - self.y0) / self.res)) + 1
        self.gx = self.x0 + np.arange(nx) * self.res
        self.gy = self.y0 + np.arange(ny) * self.res
        X, Y = np.meshgrid(self.gx, self.gy, indexing="ij")
        Z = np.zeros_like(X)
        for lam, amp in zip(t.wavelengths_m, t.amplitudes_m, strict=True):
            n = ValueNoise(rng, lam)
            # cubic interpolation of the coarse grid: smooth hills instead of facets
            coords = np.stack([X.ravel() / lam, Y.ravel() / lam])
            Z += (
                amp
                * 2
                * (
                    map_coordinates(n.grid, coords, order=3, mode="grid-wrap").reshape(X.shape)
                    - 0.5
                )
            )
        # washes: shallow smooth channels crossing the world at random angles
        for _ in range(t.washes):
            cx = rng.uniform(self.x0, self.x1)
            ang = rng.uniform(-1.0, 1.0)
            d = (X - cx) * np.cos(ang) + Y * np.sin(ang)
            width = rng.uniform(6, 14)
            Z -= t.wash_depth_m * np.exp(-0.5 * (d / width) ** 2)
        # rim hills along the side edges hide the world's end
        edge = np.clip((np.abs(Y) - (self.y1 - 30.0)) / 30.0, 0, 1)
        Z += t.rim_height_m * edge**2
        # the trail: a smoothed, slightly sunken band so a vehicle can drive it
        dist = np.abs(self.trail.signed_distance(X, Y))
        smooth = gaussian_filter(Z, sigma=4.0 / self.res, mode="nearest")
        band = np.clip(1 - (dist - self.half_width) / t.trail_flatten_m, 0, 1)
        band = band * band * (3 - 2 * band)
        Z = Z * (1 - band) + smooth * band
        Z -= t.trail_depth_m * np.clip(1 - (dist - self.half_width) / 1.0, 0, 1)
        # keep fine bumps on the trail (ruts, stones), smaller than off-trail
        self.Z = Z - self._bilinear(Z, 0.0, 0.0)

    def _bilinear(self, Z: np.ndarray, x, y) -> np.ndarray:
        fx = (np.asarray(x, float) - self.x0) / self.res
        fy = (np.asarray(y, float) - self.y0) / self.res
        return map_coordinates(
            Z, np.stack([np.ravel(fx), np.ravel(fy)]), order=1, mode="nearest"
        ).reshape(np.shape(fx))

    def height(self, x, y) -> np.ndarray:
        """Terrain height (m) at world xy (bilinear on the heightfield)."""
        return self._bilinear(self.Z, x, y)

    def terrain_class(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Surface class id (uint8) of terrain points at world xy."""
        x = np.asarray(x, float)
        y = np.asarray(y, float)
        d = np.abs(self.trail.signed_distance(x, y))
        edge = self.half_width + self.site.trail.edge_noise_m * 2 * (self._edge_noise(x, y) - 0.5)
        scores = np.stack(
            [
                w * (0.7 * n0(x, y) + 0.3 * n1(x, y))
                for w, (n0, n1) in zip(self.material_weights, self._material_noise, strict=True)
            ]
        )
        out = self.material_ids[np.argmax(scores, 0)]
        return np.where(d < edge, self.trail_class, out).astype(np.uint8)

    def _build_surface_map(self) -> None:
        """Rasterise the surface classes (world-coordinate map, ``world.texture_resolution_m``)."""
        r = self.site.world.texture_resolution_m
        self.tex_res = r
        self.tex_nx = int(np.ceil((self.x1 - self.x0) / r)) + 1
        self.tex_ny = int(np.ceil((self.y1 - self.y0) / r)) + 1
        self.class_map = np.empty((self.tex_nx, self.tex_ny), np.uint8)
        ys = self.y0 + np.arange(self.tex_ny) * r
        for i0, i1 in self.tex_blocks():
            X, Y = np.meshgrid(self.x0 + np.arange(i0, i1) * r, ys, indexing="ij")
            self.class_map[i0:i1] = self.terrain_class(X, Y)

    def tex_blocks(self, rows: int = 400):
        """Row blocks of the texture raster (bounded memory while building it)."""
        for i0 in range(0, self.tex_nx, rows):
            yield i0, min(i0 + rows, self.tex_nx)

    def tex_index(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ix = np.clip(np.rint((x - self.x0) / self.tex_res), 0, self.tex_nx - 1).astype(np.intp)
        iy = np.clip(np.rint((y - self.y0) / self.tex_res), 0, self.tex_ny - 1).astype(np.intp)
        return ix, iy

    def surface_class(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Surface class of terrain points from the raster (fast; what labels and LiDAR use)."""
        return self.class_map[self.tex_index(x, y)]

    # --- objects -----------------------------------------------------------------------------
    def _place_objects(self, rng: np.random.Generator) -> None:
        area = (self.x1 - self.x0) * (self.y1 - self.y0)
        for kind in ("bush", "tree", "grass", "rock", "log"):
            spec = self.site.objects.get(kind)
            if spec is None or (spec.density <= 0 and spec.trail_density <= 0):
                continue
            dmap = ValueNoise(rng, 25.0)
            # off-trail: Poisson candidates thinned by the density map
            n = rng.poisson(spec.density * area / 100.0)
            x = rng.uniform(self.x0, self.x1, n)
            y = rng.uniform(self.y0, self.y1, n)
            m = dmap(x, y)
            p = np.clip((m - spec.patchiness * 0.6) / (1 - spec.patchiness * 0.6), 0, 1)
            keep = (rng.random(n) < p) & (
                np.abs(self.trail.signed_distance(x, y)) > spec.clearance_m
            )
            x, y = x[keep], y[keep]
            # on and beside the trail
            band = self.half_width + 1.0
            nt = rng.poisson(spec.trail_density * (self.x1 - self.x0) * 2 * band / 100.0)
            tx = rng.uniform(self.x0, self.x1, nt)
            ty = self.trail.y(tx) + rng.uniform(-band, band, nt)
            x, y = np.concatenate([x, tx]), np.concatenate([y, ty])
            if len(x):
                self.objects[kind] = self._instances(kind, x, y, spec.size_m, rng)

    def _instances(self, kind: str, x, y, size_m, rng: np.random.Generator) -> ObjectMeshes:
        v, t, part = _template(kind)
        n, nv = len(x), len(v)
        size = rng.uniform(size_m[0], size_m[1], n)
        yaw = rng.uniform(0, 2 * np.pi, n)
        if kind == "bush":
            scale = np.stack(
                [size, size * rng.uniform(0.7, 1.0, n), size * rng.uniform(0.6, 1.0, n)], 1
            )
            lift = scale[:, 2] * 0.35
        elif kind == "tree":
            scale = np.stack([size * 0.7, size * 0.7, size], 1)
            lift = np.zeros(n)
        elif kind == "grass":
            scale = np.stack([size * 0.8, size * 0.8, size], 1)
            lift = np.zeros(n)
        elif kind == "rock":
            scale = np.stack(
                [size, size * rng.uniform(0.6, 1.0, n), size * rng.uniform(0.4, 0.8, n)], 1
            )
            lift = scale[:, 2] * 0.15
        else:  # log: length x diameter
            diam = np.clip(size * rng.uniform(0.08, 0.14, n), 0.12, 0.5)
            scale = np.stack([size, diam, diam], 1)
            lift = diam * 0.4
        # per-instance, per-vertex radial jitter: no two bushes or rocks alike
        jitter = 1 + (0.18 if kind in ("bush", "rock") else 0.05) * rng.standard_normal((n, nv, 1))
        if kind in ("tree", "log"):
            jitter = 1 + 0.08 * rng.standard_normal((n, nv, 1)) * (
                part_vertex_mask(t, part, nv)[None, :, None] == 0
            )
        local = v[None] * jitter * scale[:, None, :]
        c, s = np.cos(yaw), np.sin(yaw)
        R = np.stack(
            [
                np.stack([c, -s, np.zeros(n)], 1),
                np.stack([s, c, np.zeros(n)], 1),
                np.tile([0, 0, 1.0], (n, 1)),
            ],
            1,
        )
        z = self.height(x, y) + lift - 0.05
        world = np.einsum("nij,nvj->nvi", R, local) + np.stack([x, y, z], 1)[:, None, :]
        tris = (t[None] + (np.arange(n) * nv)[:, None, None]).reshape(-1, 3)
        pal = self.site.palette[kind]
        base = np.asarray(pal.color, np.float32) / 255.0
        inst = base * np.clip(1 + pal.variation * rng.standard_normal((n, 1)), 0.4, 1.8)
        inst = inst * np.clip(
            1 + 0.5 * pal.variation * rng.standard_normal((n, 3)), 0.6, 1.4
        )  # hue shift
        cols = np.repeat(inst[:, None, :], len(t), 1)
        if kind == "tree":  # trunk in bark brown
            cols[:, part == 1] = np.array([0.28, 0.2, 0.13], np.float32)
        return ObjectMeshes(
            world.reshape(-1, 3).astype(np.float32),
            tris.astype(np.uint32),
            cols.reshape(-1, 3).astype(np.float32),
            n,
        )

    # --- scene -------------------------------------------------------------------------------
    def terrain_mesh(self) -> tuple[np.ndarray, np.ndarray]:
        nx, ny = len(self.gx), len(self.gy)
        X, Y = np.meshgrid(self.gx, self.gy, indexing="ij")
        V = np.stack([X, Y, self.Z], -1).reshape(-1, 3).astype(np.float32)
        i, j = np.meshgrid(np.arange(nx - 1), np.arange(ny - 1), indexing="ij")
        a = (i * ny + j).ravel()
        b, c, d = a + ny, a + 1, a + ny + 1
        T = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)]).astype(np.uint32)
        return V, T

    def _build_scene(self) -> None:
        self.scene = o3d.t.geometry.RaycastingScene()
        V, T = self.terrain_mesh()
        ids = [self.scene.add_triangles(o3d.core.Tensor(V), o3d.core.Tensor(T))]
        # geometry id -> class id (255 for terrain: its class comes from terrain_class)
        self.geom_class = [255]
        self.geom_colors: list[np.ndarray | None] = [None]
        for kind, m in self.objects.items():
            ids.append(
                self.scene.add_triangles(o3d.core.Tensor(m.vertices), o3d.core.Tensor(m.triangles))
            )
            self.geom_class.append(class_id(kind))
            self.geom_colors.append(m.colors)
        assert ids == list(range(len(ids)))
        self.geom_class = np.array(self.geom_class, np.uint8)
        self.n_triangles = int(len(T) + sum(len(m.triangles) for m in self.objects.values()))

    def cast(self, origins: np.ndarray, dirs: np.ndarray) -> dict[str, np.ndarray]:
        """Cast rays (N, 3) against the world: t (inf = miss), geom (-1 = miss), prim, normal."""
        rays = o3d.core.Tensor(np.concatenate([origins, dirs], 1).astype(np.float32))
        r = self.scene.cast_rays(rays)
        t = r["t_hit"].numpy().astype(np.float64)
        geom = r["geometry_ids"].numpy().astype(np.int64)
        geom[~np.isfinite(t)] = -1
        return {"t": t, "geom": geom, "prim": r["primitive_ids"].numpy().astype(np.int64),
                "normal": r["primitive_normals"].numpy()}  # fmt: skip

    def occluded(self, origins: np.ndarray, dirs: np.ndarray, tfar: float = np.inf) -> np.ndarray:
        """Whether each ray meets the world before ``tfar`` (bool, N)."""
        if len(origins) == 0:
            return np.zeros(0, bool)
        rays = o3d.core.Tensor(np.concatenate([origins, dirs], 1).astype(np.float32))
        return self.scene.test_occlusions(rays, tfar=float(tfar)).numpy().astype(bool)

    def classify(self, hits: dict[str, np.ndarray], points: np.ndarray) -> np.ndarray:
        """Class id per hit (0 = sky for misses)."""
        geom = hits["geom"]
        out = np.zeros(len(geom), np.uint8)
        obj = geom > 0
        out[obj] = self.geom_class[geom[obj]]
        ter = geom == 0
        out[ter] = self.surface_class(points[ter, 0], points[ter, 1])
        return out


def part_vertex_mask(t: np.ndarray, part: np.ndarray, nv: int) -> np.ndarray:
    """Per-vertex part label from per-triangle part labels (1 wins)."""
    out = np.zeros(nv, int)
    out[t[part == 1].ravel()] = 1
    return out
