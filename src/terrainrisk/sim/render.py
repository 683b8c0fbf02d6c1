"""The camera: ray-cast rendering of images, semantic labels, cast-shadow masks and hit points.

The vehicle is in base_link: a hood plate whose outline, seen from the camera, is exactly
``sensors.camera.hood_polygon`` (rendered, labelled ``vehicle``), and the body box
(``vehicle.body_box``) that casts the vehicle's shadow.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import open3d as o3d

from terrainrisk.core.camera import CameraModel
from terrainrisk.core.errors import ConfigError
from terrainrisk.core.geometry import invert
from terrainrisk.core.ontology import class_id
from terrainrisk.sim.appearance import Appearance, sensor
from terrainrisk.sim.world import World

VEHICLE = class_id("vehicle")
SKY = class_id("sky")


def _scene(V: np.ndarray, T: np.ndarray) -> o3d.t.geometry.RaycastingScene:
    s = o3d.t.geometry.RaycastingScene()
    if len(T):
        s.add_triangles(o3d.core.Tensor(V.astype(np.float32)), o3d.core.Tensor(T.astype(np.uint32)))
    return s


def _rays(origins: np.ndarray, dirs: np.ndarray) -> o3d.core.Tensor:
    return o3d.core.Tensor(
        np.concatenate([np.broadcast_to(origins, dirs.shape), dirs], 1).astype(np.float32)
    )


def box_mesh(lo, hi) -> tuple[np.ndarray, np.ndarray]:
    m = o3d.geometry.TriangleMesh.create_box(*(np.asarray(hi, float) - np.asarray(lo, float)))
    return np.asarray(m.vertices) + np.asarray(lo, float), np.asarray(m.triangles)


class Vehicle:
    """The ego vehicle's geometry in base_link: hood plate (seen) and body box (shadow)."""

    def __init__(
        self, cam: CameraModel, T_base_cam: np.ndarray, hood_polygon, hood_z: float, body_box
    ) -> None:
        self.hood_z = hood_z
        V, T = self._hood_plate(cam, T_base_cam, hood_polygon, hood_z)
        self.hood_vertices, self.hood_triangles = V, T
        self.hood_scene = _scene(V, T)
        self.body_lo = [body_box.min[0], body_box.min[1], max(body_box.min[2], 0.35)]
        self.body_hi = list(body_box.max)
        bv, bt = box_mesh(self.body_lo, self.body_hi)
        self.body_scene = _scene(bv, bt)

    @staticmethod
    def _hood_plate(cam: CameraModel, T_base_cam, polygon, hood_z: float):
        poly = (
            np.asarray(polygon, float).reshape(-1, 2)
            if polygon is not None and len(polygon)
            else np.zeros((0, 2))
        )
        if len(poly) < 3:
            return np.zeros((0, 3)), np.zeros((0, 3), int)
        # densify the edges (straight in the distorted image) and push image-border vertices
        # a little outside so the plate covers the border pixels
        closed = np.vstack([poly, poly[:1]])
        pts = np.concatenate(
            [
                np.linspace(a, b, 24, endpoint=False)
                for a, b in zip(closed[:-1], closed[1:], strict=True)
            ]
        )
        px = pts * [cam.width, cam.height] - 0.5
        px[:, 0] = np.where(
            pts[:, 0] <= 0.0, -3.0, np.where(pts[:, 0] >= 1.0, cam.width + 2.0, px[:, 0])
        )
        px[:, 1] = np.where(
            pts[:, 1] <= 0.0, -3.0, np.where(pts[:, 1] >= 1.0, cam.height + 2.0, px[:, 1])
        )
        norm = cv2.undistortPoints(px.reshape(-1, 1, 2), cam.K, cam.D, R=None, P=None,
                                   criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-9)).reshape(-1, 2)  # fmt: skip
        d = np.concatenate([norm, np.ones((len(norm), 1))], 1) @ T_base_cam[:3, :3].T
        o = T_base_cam[:3, 3]
        if np.any(d[:, 2] >= -1e-6) or o[2] <= hood_z:
            raise ConfigError(
                "params 'sensors.camera.hood_polygon': the hood outline must lie below the horizon and "
                f"the camera above simulate.hood_height_m ({hood_z} m)"
            )
        lam = (hood_z - o[2]) / d[:, 2]
        ring = o + lam[:, None] * d
        centre = ring.mean(0)
        V = np.vstack([centre, ring])
        n = len(ring)
        T = np.stack([np.zeros(n, int), 1 + np.arange(n), 1 + (np.arange(n) + 1) % n], 1)
        return V, T

    def hood_hit(self, origins_base: np.ndarray, dirs_base: np.ndarray) -> np.ndarray:
        """Distance to the hood plate along rays in base_link (inf where missed)."""
        if len(origins_base) == 0:
            return np.zeros(0)
        return (
            self.hood_scene.cast_rays(_rays(origins_base, dirs_base))["t_hit"]
            .numpy()
            .astype(np.float64)
        )

    def shadow_reach(self, sun_z: float) -> float:
        """Farthest horizontal distance (m) from base_link at which the body can cast a shadow."""
        lo, hi = np.asarray(self.body_lo), np.asarray(self.body_hi)
        corner = float(np.max(np.abs(np.stack([lo[:2], hi[:2]]))) * np.sqrt(2))
        return corner + hi[2] / max(np.tan(np.arcsin(np.clip(sun_z, 1e-3, 1))), 1e-3) + 1.0

    def shadows(self, origins_base: np.ndarray, dirs_base: np.ndarray) -> np.ndarray:
        """Whether rays (base_link) meet the body box."""
        if len(origins_base) == 0:
            return np.zeros(0, bool)
        return self.body_scene.test_occlusions(_rays(origins_base, dirs_base)).numpy().astype(bool)


@dataclass
class CameraFrame:
    image: np.ndarray  # (H, W, 3) uint8 RGB
    labels: np.ndarray  # (H, W) uint8 class ids
    shadow: np.ndarray  # (H, W) bool: ground pixels in cast shadow
    points: np.ndarray  # (H, W, 3) world hit points (nan where sky or vehicle)
    geom: np.ndarray  # (H, W) world geometry id (-1 sky, -2 vehicle)


class CameraRenderer:
    """Renders frames of one camera mounted on the vehicle."""

    def __init__(self, world: World, appearance: Appearance, vehicle: Vehicle, cam: CameraModel,
                 T_base_cam: np.ndarray, vehicle_color, look) -> None:  # fmt: skip
        self.world, self.app, self.vehicle, self.cam = world, appearance, vehicle, cam
        self.T_base_cam = T_base_cam
        self.look = look
        self.rays_cam = cam.pixel_rays().reshape(-1, 3)
        d_base = self.rays_cam @ T_base_cam[:3, :3].T
        t_hood = vehicle.hood_hit(np.broadcast_to(T_base_cam[:3, 3], d_base.shape).copy(), d_base)
        self.hood = np.isfinite(t_hood)
        self.idx_sel = np.flatnonzero(~self.hood)
        self.idx_hood = np.flatnonzero(self.hood)
        self.rays_sel = self.rays_cam[self.idx_sel].astype(np.float32)
        hood_col = np.asarray(vehicle_color, np.float32) / 255.0
        up = np.tile([0.0, 0.0, 1.0], (1, 1))
        self.hood_rgb = appearance.shade(hood_col[None], up, np.ones(1))[0]

    def render(
        self, T_world_base: np.ndarray, rng: np.random.Generator, gain: float = 1.0
    ) -> CameraFrame:
        H, W = self.cam.height, self.cam.width
        T_wc = T_world_base @ self.T_base_cam
        dirs = self.rays_sel @ T_wc[:3, :3].T.astype(np.float32)
        o = T_wc[:3, 3].astype(np.float32)
        hits = self.world.cast(np.broadcast_to(o, dirs.shape), dirs)
        t = hits["t"]
        ok = np.isfinite(t)
        hit = np.flatnonzero(ok)
        pix = self.idx_sel[hit]  # flat pixel index of every hit
        d_hit = dirs[hit]
        th = t[hit].astype(np.float32)
        pts = o + th[:, None] * d_hit
        geom = hits["geom"][hit]
        n = hits["normal"][hit]
        n *= np.where(np.einsum("ij,ij->i", n, d_hit) > 0, -1.0, 1.0).astype(np.float32)[:, None]
        cls = self.world.classify({"geom": geom}, pts)
        # cast shadows: a ray toward the sun from every hit facing it, against the world and (near
        # the vehicle) its body
        sun = self.app.sun.astype(np.float32)
        facing = np.flatnonzero(n @ sun > 0)
        so = pts[facing] + 0.03 * n[facing]
        sd = np.broadcast_to(sun, so.shape)
        blocked = self.world.occluded(so, sd)
        reach = self.vehicle.shadow_reach(float(sun[2]))
        near = np.flatnonzero(np.linalg.norm(so[:, :2] - T_world_base[:2, 3], axis=1) < reach)
        if len(near):
            T_bw = invert(T_world_base)
            blocked[near] |= self.vehicle.shadows(
                so[near] @ T_bw[:3, :3].T + T_bw[:3, 3], sd[near] @ T_bw[:3, :3].T
            )
        lit = np.zeros(len(hit), np.float32)
        lit[facing] = ~blocked
        # albedo and light
        albedo = np.empty((len(hit), 3), np.float32)
        ter = geom == 0
        albedo[ter] = self.app.ground_albedo(pts[ter, 0], pts[ter, 1])
        obj = ~ter
        albedo[obj] = self.app.object_albedo(geom[obj], hits["prim"][hit][obj], pts[obj])
        # assemble full images
        img = np.empty((H * W, 3), np.float32)
        img[self.idx_hood] = self.hood_rgb
        img[self.idx_sel[~ok]] = self.app.sky(dirs[~ok])
        img[pix] = self.app.haze(self.app.shade(albedo, n, lit), th)
        labels = np.full(H * W, VEHICLE, np.uint8)
        labels[self.idx_sel] = SKY
        labels[pix] = cls
        shadow = np.zeros(H * W, bool)
        shadow[pix[facing[blocked]]] = ter[facing[blocked]]
        points = np.full((H * W, 3), np.nan, np.float32)
        points[pix] = pts
        geom_full = np.full(H * W, -2, np.int64)
        geom_full[self.idx_sel] = -1
        geom_full[pix] = geom
        image = sensor(img.reshape(H, W, 3), gain * self.look.gain, self.look.noise_sigma, rng)
        return CameraFrame(image, labels.reshape(H, W), shadow.reshape(H, W), points.reshape(H, W, 3),
                           geom_full.reshape(H, W))  # fmt: skip
