"""One site's simulation: the world, the drive, the sensors into a bag, the truth and a test set.

Conventions of the outputs (see also ``meta.json``):
- odom frame = the simulator's world frame: z up, origin where base_link starts (x = 0 on the
  trail, heading about +x, terrain height 0 there); truth poses and contacts are in it, and the
  odometry (pose of ``sensors.odometry.pose_frame`` in odom) drifts away from it slowly.
- LiDAR truth class :data:`terrainrisk.sim.lidar.DUST` (254) marks dust returns.
- contacts ``side``: 0 = inner (toward the vehicle's centre line), 1 = outer.
- Truth poses cover the drive plus the truth horizon (so every frame has its future contacts);
  the bag covers ``simulate.duration_s``.
"""

from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pandas as pd
import yaml
from omegaconf import DictConfig
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from terrainrisk.core.atomic import atomic_dir, atomic_path
from terrainrisk.core.camera import CameraModel, polygon_mask
from terrainrisk.core.errors import ConfigError
from terrainrisk.core.geometry import (
    body_to_optical,
    from_xyz_rpy,
    invert,
    to_pos_quat,
    transform_points,
)
from terrainrisk.core.ontology import class_id, ids_in_group, to_classes_yaml
from terrainrisk.core.pool import in_order, resolve_jobs
from terrainrisk.core.sensors import SensorsConfig
from terrainrisk.core.vehicle import VehicleConfig
from terrainrisk.io.pcd import write_lio_sam_transformations
from terrainrisk.sim.appearance import Appearance
from terrainrisk.sim.bagwrite import BagWriter
from terrainrisk.sim.config import SimulateConfig, SiteConfig, load_config
from terrainrisk.sim.contact_sheet import make_sheet
from terrainrisk.sim.lidar import DUST, LidarSim
from terrainrisk.sim.motion import (
    _smooth_noise,
    contact_points_base,
    drifted,
    drive,
    key_frames,
    viewpoints,
)
from terrainrisk.sim.render import CameraRenderer, Vehicle
from terrainrisk.sim.truth import contacts_for_frame, trajectory_mask, wheel_paths
from terrainrisk.sim.world import World

log = logging.getLogger(__name__)
NS = 1_000_000_000
GROUND = set(ids_in_group("ground"))


@dataclass
class _Schedule:
    """When each message of the drive is recorded, and the odometry it carries."""

    cam_t: np.ndarray
    """image header stamps (ns)"""
    lid_t: dict[str, np.ndarray]
    """scan stamps (ns) per LiDAR"""
    odo_t: np.ndarray
    """odometry stamps (ns)"""
    T_odom: np.ndarray
    """(N, 4, 4) drifted pose of the pose LiDAR at ``odo_t`` (what LIO-SAM would publish)"""
    events: list[tuple[int, int, str, int, str]]
    """(record time, order, kind tf|cam|lidar|odom, index, lidar id), sorted"""


@dataclass
class _Truth:
    """What the drive's messages leave for the truth folder."""

    lidar: dict[str, dict[str, list]]
    frames: list[dict] = field(default_factory=list)
    contacts: list[dict] = field(default_factory=list)
    sheet: dict[int, dict] = field(default_factory=dict)


class Simulation:
    """Builds a site's world, vehicle, sensors and drive (nothing written yet)."""

    def __init__(self, name: str, site: SiteConfig, sim: SimulateConfig, sensors: SensorsConfig,
                 vehicle: VehicleConfig) -> None:  # fmt: skip
        self.name, self.site, self.sim, self.sensors, self.vehicle = (
            name,
            site,
            sim,
            sensors,
            vehicle,
        )
        seed = int(site.seed)
        self.seed = seed
        v_max = sim.speed_kmh / 3.6 * (1 + sim.speed_variation)
        self.drive_len = sim.duration_s * v_max
        self.horizon_len = sim.truth_horizon_s * v_max
        self.test_s0 = self.drive_len + self.horizon_len + 25.0
        self.test_s1 = self.test_s0 + site.test_region_m
        need = self.test_s1 + 80.0  # + the camera's view beyond the last test frame
        length = site.world.length_m
        if length == 0:
            length = need + site.world.start_margin_m
        elif length < need + site.world.start_margin_m:
            raise ConfigError(
                f"params 'sites.{name}.world.length_m': {length} m is too short; the drive, horizon and "
                f"test region need {need + site.world.start_margin_m:.0f} m (or 0 = automatic)"
            )
        self.x_range = (-site.world.start_margin_m, length - site.world.start_margin_m)
        # sensors
        cm = sensors.camera.model
        self.cam = CameraModel.from_hfov(
            cm.width, cm.height, cm.hfov_deg, cm.D, frame_id=sensors.camera.frame
        )
        self.T_base_cam = body_to_optical(
            from_xyz_rpy(sensors.camera.mount.xyz, sensors.camera.mount.rpy)
        )
        down = (self.cam.pixel_rays(step=8).reshape(-1, 3) @ self.T_base_cam[:3, :3].T)[:, 2]
        if down.min() > -0.02:
            raise ConfigError(
                "params 'sensors.camera.mount': the camera looks at the sky (no pixel ray points below the "
                f"horizon; lowest ray elevation {np.degrees(np.arcsin(down.min())):.1f} deg); pitch it down"
            )
        self.T_base_lidar = {
            k: from_xyz_rpy(li.mount.xyz, li.mount.rpy) for k, li in sensors.lidars.items()
        }
        self.pose_lidar = next(
            k for k, li in sensors.lidars.items() if li.frame == sensors.odometry.pose_frame
        )
        # world
        log.info("site %s: building world %.0f x %.0f m", name, length, site.world.width_m)
        self.world = World(site, self.x_range, np.random.default_rng([seed, 1]))
        self.app = Appearance(self.world, np.random.default_rng([seed, 2]))
        self.vehicle_geo = Vehicle(
            self.cam,
            self.T_base_cam,
            sensors.camera.hood_polygon,
            sim.hood_height_m,
            vehicle.body_box,
        )
        self.renderer = CameraRenderer(self.world, self.app, self.vehicle_geo, self.cam, self.T_base_cam,
                                       sim.vehicle_color, site.look)  # fmt: skip
        refl = {class_id(k): m.reflectivity for k, m in site.palette.items()}
        self.lidars = {k: LidarSim(self.world, self.vehicle_geo, T, sensors.lidar_model, sim.lidar, refl)
                       for k, T in self.T_base_lidar.items()}  # fmt: skip
        # the drive
        self.start_ns = int(sim.start_time_s) * NS
        span = sim.duration_s + sim.truth_horizon_s + 0.5
        self.traj = drive(
            self.world, vehicle, sim, np.random.default_rng([seed, 3]), self.start_ns, span
        )
        self.end_ns = self.start_ns + int(round(sim.duration_s * NS))
        self.wheels = list(vehicle.projected_wheels)
        self.hood_mask = polygon_mask(sensors.camera.hood_polygon, cm.width, cm.height)
        self.threads = resolve_jobs(sim.jobs, "simulate.jobs")
        # open3d builds a RaycastingScene's index on its first query: make that query now, in one
        # thread, before the render threads query the scenes at the same time
        o, d = np.zeros((1, 3)), np.array([[1.0, 0.0, -0.5]])
        self.world.cast(o, d)
        self.vehicle_geo.hood_hit(o, d)
        self.vehicle_geo.shadows(o, d)

    def _gain_noise(self, t_s: np.ndarray) -> np.ndarray:
        """Slow exposure variation over the drive (same phases every call: seeded)."""
        rng = np.random.default_rng([self.seed, 4])
        return 1 + self.site.look.exposure_variation * _smooth_noise(rng, t_s, [6.0, 15.0])

    # --- schedule ----------------------------------------------------------------------------
    def camera_stamps(self) -> np.ndarray:
        n = int(np.floor((self.sim.duration_s - 0.05) * self.sim.camera_rate_hz))
        return (
            self.start_ns
            + int(0.05 * NS)
            + np.round(np.arange(n) / self.sim.camera_rate_hz * NS).astype(np.int64)
        )

    def lidar_stamps(self, i: int) -> np.ndarray:
        period = 1.0 / self.sensors.lidar_model.rate_hz
        phase = 0.013 * (i + 1)
        n = int(np.floor((self.sim.duration_s - phase) / period))
        return self.start_ns + np.round((phase + np.arange(n) * period) * NS).astype(np.int64)

    def odom_stamps(self) -> np.ndarray:
        p = self.sim.odometry.period_s
        n = int(np.floor((self.sim.duration_s - 0.1) / p)) + 1
        return self.start_ns + np.round((0.1 + np.arange(n) * p) * NS).astype(np.int64)

    # --- run ---------------------------------------------------------------------------------
    def run(self, bag: Path, truth: Path, testset: Path) -> dict:
        with (
            atomic_path(bag) as bag_tmp,
            atomic_dir(truth) as truth_tmp,
            atomic_dir(testset) as test_tmp,
        ):
            summary = self._write_drive(bag_tmp, truth_tmp)
            summary["testset_frames"] = self._write_testset(test_tmp)
        return summary

    def _schedule(self) -> _Schedule:
        """Every message's record time: the static TF, images, scans of each LiDAR, odometry."""
        sim, seed = self.sim, self.seed
        cam_t = self.camera_stamps()
        lidar_ids = list(self.lidars)
        lid_t = {k: self.lidar_stamps(i) for i, k in enumerate(lidar_ids)}
        odo_t = self.odom_stamps()
        # LIO-SAM-like odometry of the pose LiDAR
        T_true_l = self.traj.pose_at(odo_t) @ self.T_base_lidar[self.pose_lidar]
        T_est_l = drifted(
            T_true_l, self.traj.distance_at(odo_t), sim, np.random.default_rng([seed, 5])
        )
        period = 1.0 / self.sensors.lidar_model.rate_hz
        events = [(self.start_ns, 0, "tf", 0, "")]
        events += [
            (int(t + sim.camera_latency_s * NS), 1, "cam", i, "") for i, t in enumerate(cam_t)
        ]
        for j, k in enumerate(lidar_ids):
            lat = int((period + sim.lidar.latency_s) * NS)
            events += [(int(t) + lat, 2 + j, "lidar", i, k) for i, t in enumerate(lid_t[k])]
        events += [
            (int(t + sim.odometry.latency_s * NS), 9, "odom", i, "") for i, t in enumerate(odo_t)
        ]
        events.sort()
        return _Schedule(cam_t, lid_t, odo_t, T_est_l, events)

    def _add_topics(self, bw: BagWriter) -> None:
        sensors = self.sensors
        bw.add(sensors.tf_static_topic, "tf2_msgs/msg/TFMessage", latched=True)
        image_type = (
            "sensor_msgs/msg/CompressedImage"
            if self.sim.image_format == "jpeg"
            else "sensor_msgs/msg/Image"
        )
        bw.add(sensors.camera.image_topic, image_type)
        bw.add(sensors.camera.info_topic, "sensor_msgs/msg/CameraInfo")
        for k in self.lidars:
            bw.add(sensors.lidars[k].topic, "sensor_msgs/msg/PointCloud2")
        bw.add(sensors.odometry.topic, "nav_msgs/msg/Odometry")

    def _write_static_tf(self, bw: BagWriter, rec: int) -> None:
        sensors = self.sensors
        children = {sensors.camera.frame: self.T_base_cam}
        children.update({sensors.lidars[k].frame: T for k, T in self.T_base_lidar.items()})
        topic = sensors.tf_static_topic
        bw.write(topic, rec, bw.tf_message(topic, self.start_ns, sensors.base_frame, children))

    def _lidar_scan(self, lid: str, i: int, t: int) -> dict:
        """Scan ``i`` of LiDAR ``lid`` (stamp ``t``), from its own seeded generator (a worker
        thread runs it)."""
        rng = np.random.default_rng([self.seed, 20 + list(self.lidars).index(lid), i])
        return self.lidars[lid].scan(self.traj, t, rng)

    def _write_scan(
        self, bw: BagWriter, rec: int, lid: str, t: int, scan: dict, sched, truth
    ) -> None:
        """A scan of LiDAR ``lid`` into the bag, its per-point truth into ``truth``."""
        fields = {f: scan[f] for f in ("x", "y", "z", "intensity", "ring", "time")}
        topic = self.sensors.lidars[lid].topic
        bw.write(topic, rec, bw.pointcloud(topic, t, self.sensors.lidars[lid].frame, fields))
        lt = truth.lidar[lid]
        lt["stamp_ns"].append(t)
        lt["cls"].append(scan["_cls"])
        lt["dust"].append(scan["_dust"])
        for j, kp in truth.sheet.items():
            if abs(int(sched.cam_t[j]) - t) < int(0.06 * NS):
                kp.setdefault("world", []).append(scan["_world"])

    def _write_odometry(self, bw: BagWriter, rec: int, i: int, sched) -> None:
        o = self.sensors.odometry
        msg = bw.odometry(
            o.topic, int(sched.odo_t[i]), o.frame_id, o.child_frame_id, sched.T_odom[i]
        )
        bw.write(o.topic, rec, msg)

    def _write_drive(self, bag_path: Path, out: Path) -> dict:
        """The drive's bag at ``bag_path`` and its truth into ``out``; returns the truth's meta."""
        for d in ("labels", "trajectory", "shadow", "lidar", "lio_sam"):
            (out / d).mkdir()
        sched = self._schedule()
        cam_t = sched.cam_t
        nsheet = min(self.sim.contact_sheet_frames, len(cam_t))
        sheet_idx = set(
            np.linspace(0.1 * len(cam_t), 0.8 * len(cam_t), nsheet).astype(int).tolist()
        )
        truth = _Truth(lidar={k: {"stamp_ns": [], "cls": [], "dust": []} for k in self.lidars})

        def render(event: tuple) -> Any:
            _, _, kind, i, lid = event
            if kind == "cam":
                return self._render_camera(out, i, int(cam_t[i]))
            if kind == "lidar":
                return self._lidar_scan(lid, i, int(sched.lid_t[lid][i]))
            return None

        with BagWriter(bag_path, self.sim.bag_format) as bw:
            self._add_topics(bw)
            # frames and scans are rendered ahead by worker threads, written here in order
            rendered = in_order(render, sched.events, self.threads)
            for (rec, _, kind, i, lid), result in tqdm(
                zip(sched.events, rendered, strict=True), total=len(sched.events),
                desc=f"simulate {self.name}", unit="msg", mininterval=2.0,
            ):  # fmt: skip
                if kind == "tf":
                    self._write_static_tf(bw, rec)
                elif kind == "cam":
                    payload, row, rows, keep = result
                    self._write_camera(bw, rec, int(cam_t[i]), payload)
                    truth.frames.append(row)
                    truth.contacts.append(rows)
                    if i in sheet_idx:
                        truth.sheet[i] = keep
                elif kind == "lidar":
                    self._write_scan(bw, rec, lid, int(sched.lid_t[lid][i]), result, sched, truth)
                else:
                    self._write_odometry(bw, rec, i, sched)
            counts = dict(bw.counts)
        no_ground = [f for f in truth.frames if not f.pop("_ground")]
        if len(no_ground) == len(truth.frames):
            raise ConfigError(
                "params 'sensors.camera.mount': no frame of the drive shows any ground; the camera sees none"
            )
        self._write_truth(out, truth, sched)
        meta = self._truth_meta(counts, len(cam_t), len(no_ground))
        (out / "meta.json").write_text(json.dumps(meta, indent=2, default=float))
        log.info("wrote %s: %s", bag_path.name, counts)
        return meta

    def _write_truth(self, out: Path, truth: _Truth, sched: _Schedule) -> None:
        """Frames, contacts, true poses (parquet and TUM), per-point LiDAR truth, LIO-SAM's
        transformations.pcd and the contact sheet."""
        pd.DataFrame(truth.frames).to_parquet(out / "frames.parquet", index=False)
        pd.concat([pd.DataFrame(c) for c in truth.contacts], ignore_index=True).to_parquet(
            out / "contacts.parquet", index=False
        )
        gt_t = self.start_ns + np.round(
            np.arange(0, (self.traj.t_ns[-1] - self.start_ns) / NS, 1 / self.sim.gt_rate_hz) * NS
        ).astype(np.int64)
        pos, quat = to_pos_quat(self.traj.pose_at(gt_t))
        gt = pd.DataFrame({"stamp_ns": gt_t, "px": pos[:, 0], "py": pos[:, 1], "pz": pos[:, 2],
                           "qx": quat[:, 0], "qy": quat[:, 1], "qz": quat[:, 2], "qw": quat[:, 3]})  # fmt: skip
        gt.to_parquet(out / "poses_gt.parquet", index=False)
        tum = np.column_stack([gt_t / 1e9, pos, quat])
        np.savetxt(out / "poses_gt.tum", tum, fmt=["%.9f"] + ["%.6f"] * 3 + ["%.9f"] * 4)
        for k, lt in truth.lidar.items():
            sizes = [len(c) for c in lt["cls"]]
            np.savez_compressed(out / "lidar" / f"{k}.npz", stamp_ns=np.array(lt["stamp_ns"], np.int64),
                                offsets=np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64),
                                cls=np.concatenate(lt["cls"]) if sizes else np.zeros(0, np.uint8),
                                dust=np.concatenate(lt["dust"]) if sizes else np.zeros(0, bool))  # fmt: skip
        keys = key_frames(sched.T_odom)
        kp, kq = to_pos_quat(sched.T_odom[keys])
        rpy = Rotation.from_quat(kq).as_euler("xyz")
        write_lio_sam_transformations(
            out / "lio_sam" / "transformations.pcd", kp, rpy, sched.odo_t[keys]
        )
        self._write_sheet(out / "contact_sheet.png", truth.sheet)

    def _truth_meta(self, counts: dict, camera_frames: int, without_ground: int) -> dict:
        sim, sensors = self.sim, self.sensors
        return {
            "site": self.name, "seed": self.seed, "start_time_ns": self.start_ns, "end_time_ns": self.end_ns,
            "duration_s": sim.duration_s, "bag_format": sim.bag_format, "topics": counts,
            "frames": {"odom": "world frame: z up, origin at base_link's start (x=0 on the trail, terrain z=0)",
                       "odometry_pose_frame": sensors.odometry.pose_frame, "base": sensors.base_frame},
            "drift": asdict(sim.odometry), "lidar": asdict(sim.lidar), "dust_class_id": DUST,
            "contacts_side": {"0": "inner (toward the centre line)", "1": "outer"},
            "truth_horizon_s": sim.truth_horizon_s, "truth_step_s": sim.truth_step_s,
            "camera_frames": camera_frames, "frames_without_ground": without_ground,
            "distance_m": float(self.traj.distance_at(self.end_ns)),
            "world": {"x_range_m": list(self.x_range), "width_m": self.site.world.width_m,
                      "triangles": self.world.n_triangles,
                      "instances": {k: m.count for k, m in self.world.objects.items()}},
            "test_region_s_m": [self.test_s0, self.test_s1],
        }  # fmt: skip

    def _render_camera(self, out: Path, i: int, t: int) -> tuple[Any, dict, dict, dict]:
        """Camera frame ``i`` (stamp ``t``): the image as the bag stores it, its truth files in
        ``out``, its truth row, contact rows and contact-sheet data. Touches no shared state (a
        worker thread runs it); the noise comes from the frame's own seeded generator."""
        sim = self.sim
        rng = np.random.default_rng([self.seed, 10, i])
        T_wb = self.traj.pose_at(t)[0]
        gain = float(self._gain_noise(np.array([(t - self.start_ns) / NS]))[0])
        fr = self.renderer.render(T_wb, rng, gain)
        if sim.image_format == "jpeg":
            ok, buf = cv2.imencode(
                ".jpg", fr.image[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, int(sim.jpeg_quality)]
            )
            payload: Any = buf.tobytes()
        else:
            payload = fr.image
        cb = contact_points_base(self.vehicle, self.wheels).mean(1)[:, None, :]  # tyre centre lines
        paths = wheel_paths(self.traj, cb, t, sim.truth_horizon_s, 0.005)[:, 0]
        mask = trajectory_mask(fr.points, fr.geom, paths, self.vehicle.tyre_width, self.hood_mask)
        cv2.imwrite(str(out / "labels" / f"{t}.png"), fr.labels)
        cv2.imwrite(str(out / "trajectory" / f"{t}.png"), mask)
        cv2.imwrite(str(out / "shadow" / f"{t}.png"), (fr.shadow * 255).astype(np.uint8))
        rows = contacts_for_frame(self.traj, self.world, self.vehicle_geo, self.cam, self.T_base_cam, self.wheels,
                                  self.vehicle, t, sim.truth_horizon_s, sim.truth_step_s, sim.visibility_lift_m)  # fmt: skip
        p, q = to_pos_quat(T_wb)
        row = {"stamp_ns": t, "label_file": f"labels/{t}.png", "trajectory_file": f"trajectory/{t}.png",
               "shadow_file": f"shadow/{t}.png", "px": p[0], "py": p[1], "pz": p[2],
               "qx": q[0], "qy": q[1], "qz": q[2], "qw": q[3],
               "_ground": bool(np.isin(fr.labels, list(GROUND)).any())}  # fmt: skip
        keep = {
            "image": fr.image,
            "labels": fr.labels,
            "mask": mask,
            "T_wc": T_wb @ self.T_base_cam,
        }
        return payload, row, rows, keep

    def _write_camera(self, bw: BagWriter, rec: int, t: int, payload: Any) -> None:
        sensors = self.sensors
        frame_id = sensors.camera.frame
        if self.sim.image_format == "jpeg":
            msg = bw.compressed_image(sensors.camera.image_topic, t, frame_id, payload)
        else:
            msg = bw.raw_image(sensors.camera.image_topic, t, frame_id, payload)
        bw.write(sensors.camera.image_topic, rec, msg)
        bw.write(
            sensors.camera.info_topic, rec, bw.camera_info(sensors.camera.info_topic, t, self.cam)
        )

    def _write_sheet(self, path: Path, sheet: dict[int, dict]) -> None:
        rows = []
        for _, kp in sorted(sheet.items()):
            pts = np.concatenate(kp.get("world", [np.zeros((0, 3))]))
            pc = transform_points(invert(kp["T_wc"]), pts)
            front = pc[:, 2] > 0.5
            uv = self.cam.project(pc[front]) if front.any() else np.zeros((0, 2))
            rows.append({**kp, "uv": uv, "range": np.linalg.norm(pc[front], axis=1)})
        if rows:
            cv2.imwrite(str(path), make_sheet(rows)[:, :, ::-1])

    # --- test set ----------------------------------------------------------------------------
    def _write_testset(self, out: Path) -> int:
        ts = self.sim.testset
        rng = np.random.default_rng([self.seed, 30])
        n = ts.frames
        s = np.sort(rng.uniform(self.test_s0, self.test_s1, n))
        lat = rng.uniform(-ts.lateral_jitter_m, ts.lateral_jitter_m, n)
        dyaw = np.radians(rng.uniform(-ts.yaw_jitter_deg, ts.yaw_jitter_deg, n))
        T = viewpoints(self.world, self.vehicle, s, lat, dyaw)
        for d in ("images", "labels", "shadow"):
            (out / d).mkdir()

        def render(i: int):
            r = np.random.default_rng([self.seed, 31, i])
            gain = 1 + self.site.look.exposure_variation * r.uniform(-1, 1)
            return self.renderer.render(T[i], r, gain)

        rows = []
        for i, fr in tqdm(
            enumerate(in_order(render, range(n), self.threads)), total=n,
            desc=f"testset {self.name}", unit="img", mininterval=2.0,
        ):  # fmt: skip
            name = f"{self.name}_{i:04d}"
            cv2.imwrite(
                str(out / "images" / f"{name}.jpg"),
                fr.image[:, :, ::-1],
                [cv2.IMWRITE_JPEG_QUALITY, int(self.sim.jpeg_quality)],
            )
            cv2.imwrite(str(out / "labels" / f"{name}.png"), fr.labels)
            cv2.imwrite(str(out / "shadow" / f"{name}.png"), (fr.shadow * 255).astype(np.uint8))
            rows.append({"image_file": f"images/{name}.jpg", "label_file": f"labels/{name}.png",
                         "shadow_file": f"shadow/{name}.png"})  # fmt: skip
        pd.DataFrame(rows).to_parquet(out / "index.parquet", index=False)
        (out / "classes.yaml").write_text(yaml.safe_dump(to_classes_yaml(), sort_keys=False))
        return n


def simulate_site(params: DictConfig, site: str, bag: Path, truth: Path, testset: Path) -> dict:
    """Simulate ``site`` and write the bag, the truth folder and the test set (all or nothing)."""
    return Simulation(site, *load_config(params, site)).run(Path(bag), Path(truth), Path(testset))
