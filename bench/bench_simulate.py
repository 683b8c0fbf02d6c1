"""Simulator throughput: camera frames/s and LiDAR scans/s, separately, and the world's memory.

Per site preset (``sites.<site>`` of params.yaml, the composed config; default arroyo and mojave)
a fresh subprocess builds the stage's ``Simulation`` from the typed configs exactly as
``stages.simulate`` does (world, appearance, renderer, LiDARs, drive), so its peak RSS
(``VmHWM``, the kernel's peak RSS of the process; ``resource.getrusage`` where there is none)
is that site's own. It then times, on poses spread over the drive:

- ``CameraRenderer.render`` at the embedded default camera size (``sensors.camera.model``,
  480x297) and at the paper's 960x594 (same hfov and distortion, renderer rebuilt on the same
  world);
- ``LidarSim.scan`` of the front VLP-32C (one full sweep) at the default azimuth resolution
  (``sensors.lidar_model.azimuth_resolution_deg``) and at the real VLP-32C's 0.2 deg at 10 Hz.

It also prints the rendering-only real-time factor of a drive (simulated seconds per wall second
for ``simulate.camera_rate_hz`` frames and one scan per LiDAR per period each simulated second;
no JPEG, bag writing or truth). Nothing is written outside the subprocesses' memory.

    .venv/bin/python bench/bench_simulate.py [--quick] [--sites arroyo,mojave]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "src"), str(ROOT), str(Path(__file__).parent)]

from _machine import describe  # noqa: E402

PAPER_SIZE = (960, 594)
PAPER_AZIMUTH_DEG = 0.2  # VLP-32C at 600 rpm (10 Hz)


def _rss_mib() -> float:
    """Peak RSS of this process so far (MiB).

    ``VmHWM`` of /proc/self/status where there is one: ``getrusage``'s ``ru_maxrss`` survives
    fork + exec on Linux, so a worker would report at least its parent's peak (torch's, here).
    """
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux


def _rate(fn, n: int) -> tuple[float, float]:
    """(calls per second, seconds per call) of ``fn(i)`` for i in 0..n-1 after one warm-up call."""
    fn(0)
    t0 = time.perf_counter()
    for i in range(n):
        fn(i)
    dt = (time.perf_counter() - t0) / n
    return 1.0 / dt, dt


def worker(site_name: str, frames: int, scans: int) -> dict:
    import numpy as np

    from terrainrisk.core.camera import CameraModel
    from terrainrisk.core.config import read_params
    from terrainrisk.sim.config import load_config
    from terrainrisk.sim.drive import Simulation
    from terrainrisk.sim.lidar import LidarSim
    from terrainrisk.sim.render import CameraRenderer, Vehicle

    params = read_params(ROOT / "params.yaml")
    site, sim_cfg, sensors, vehicle = load_config(params, site_name)
    rss0 = _rss_mib()
    t0 = time.perf_counter()
    sim = Simulation(site_name, site, sim_cfg, sensors, vehicle)
    build_s = time.perf_counter() - t0
    rss_world = _rss_mib()
    out: dict = {
        "site": site_name,
        "world_m": [float(sim.x_range[1] - sim.x_range[0]), float(site.world.width_m)],
        "resolution_m": float(site.world.resolution_m),
        "build_s": build_s,
        "rss_before_mib": rss0,
        "rss_world_mib": rss_world,
        "camera": [],
        "lidar": [],
        "lidars": len(sim.lidars),
        "camera_rate_hz": float(sim_cfg.camera_rate_hz),
        "lidar_rate_hz": float(sensors.lidar_model.rate_hz),
    }
    # poses spread over the drive (not the start only: the view changes along the trail)
    cam_t = sim.camera_stamps()
    T_cam = sim.traj.pose_at(cam_t[np.linspace(0, len(cam_t) - 1, frames + 1).astype(int)])
    cm = sensors.camera.model
    for w, h in [(cm.width, cm.height), PAPER_SIZE]:
        if (w, h) == (cm.width, cm.height):
            renderer = sim.renderer
        else:
            cam = CameraModel.from_hfov(w, h, cm.hfov_deg, cm.D, frame_id=sensors.camera.frame)
            veh = Vehicle(
                cam, sim.T_base_cam, sensors.camera.hood_polygon, sim_cfg.hood_height_m,
                vehicle.body_box,
            )  # fmt: skip
            renderer = CameraRenderer(sim.world, sim.app, veh, cam, sim.T_base_cam,
                                      sim_cfg.vehicle_color, site.look)  # fmt: skip
        fps, dt = _rate(
            lambda i, r=renderer: r.render(T_cam[i % len(T_cam)], np.random.default_rng([7, i])),
            frames,
        )
        out["camera"].append({"size": f"{w}x{h}", "fps": fps, "ms": dt * 1e3})
    lid = next(iter(sim.lidars))
    lid_t = sim.lidar_stamps(0)
    stamps = lid_t[np.linspace(0, len(lid_t) - 1, scans + 1).astype(int)]
    base = sim.lidars[lid]
    for az in (sensors.lidar_model.azimuth_resolution_deg, PAPER_AZIMUTH_DEG):
        model = replace(sensors.lidar_model, azimuth_resolution_deg=float(az))
        ls = LidarSim(sim.world, sim.vehicle_geo, base.T_bl, model, sim_cfg.lidar, {})
        ls.refl = base.refl  # same reflectivities as the stage's LiDARs
        npts = []

        def scan(i, ls=ls, npts=npts):
            s = ls.scan(sim.traj, int(stamps[i % len(stamps)]), np.random.default_rng([8, i]))
            npts.append(len(s["x"]))

        sps, dt = _rate(scan, scans)
        out["lidar"].append(
            {"az_deg": float(az), "rays": ls.ncol * 32, "points": float(np.mean(npts)),
             "sps": sps, "ms": dt * 1e3, "lidar": lid}
        )  # fmt: skip
    out["rss_end_mib"] = _rss_mib()
    return out


def run_worker(site: str, frames: int, scans: int) -> dict:
    cmd = [
        sys.executable,
        __file__,
        "--worker",
        site,
        "--frames",
        str(frames),
        "--scans",
        str(scans),
    ]
    p = subprocess.run(
        cmd, capture_output=True, text=True, check=False, env={**os.environ, "TQDM_DISABLE": "1"}
    )
    line = next((ln for ln in p.stdout.splitlines() if ln.startswith("RESULT ")), None)
    if line is None:
        raise SystemExit(f"worker for site {site} failed:\n{p.stderr[-3000:]}")
    return json.loads(line[7:])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer frames and scans per figure")
    ap.add_argument(
        "--sites", default="arroyo,mojave", help="site presets (keys of params 'sites')"
    )
    ap.add_argument(
        "--frames", type=int, default=0, help="camera frames per size (default 20, quick 6)"
    )
    ap.add_argument(
        "--scans", type=int, default=0, help="LiDAR scans per resolution (default 60, quick 15)"
    )
    ap.add_argument("--worker", default="", help=argparse.SUPPRESS)
    args = ap.parse_args()
    frames = args.frames or (6 if args.quick else 20)
    scans = args.scans or (15 if args.quick else 60)
    if args.worker:
        print("RESULT " + json.dumps(worker(args.worker, frames, scans)))
        return
    print(describe())
    print(f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', '(unset)')}; "
          f"{frames} camera frames per size, {scans} scans per resolution, poses spread over the drive")  # fmt: skip
    rows = []
    for site in args.sites.split(","):
        r = run_worker(site, frames, scans)
        rows.append(r)
        L, W = r["world_m"]
        print(f"\nsite {site}: world {L:.0f} x {W:.0f} m at {r['resolution_m']} m, built in "
              f"{r['build_s']:.1f} s; peak RSS {r['rss_world_mib']:.0f} MiB after building "
              f"(+{r['rss_world_mib'] - r['rss_before_mib']:.0f} over {r['rss_before_mib']:.0f} MiB of imports), "
              f"{r['rss_end_mib']:.0f} MiB at the end")  # fmt: skip
        for c in r["camera"]:
            print(
                f"  camera {c['size']:>8}         : {c['fps']:7.2f} frames/s ({c['ms']:7.1f} ms/frame)"
            )
        for li in r["lidar"]:
            print(f"  lidar {li['lidar']} az {li['az_deg']:.1f} deg : {li['sps']:7.2f} scans/s  ({li['ms']:7.1f} ms/scan, "
                  f"{li['rays']} rays, {li['points']:.0f} points)")  # fmt: skip
        n_l, cam_hz, l_hz = r["lidars"], r["camera_rate_hz"], r["lidar_rate_hz"]
        for c in r["camera"]:
            for li in r["lidar"]:
                wall = cam_hz * c["ms"] / 1e3 + n_l * l_hz * li["ms"] / 1e3
                print(f"  real-time factor {c['size']:>8} + {n_l} lidars az {li['az_deg']:.1f}: "
                      f"{1 / wall:.3f} simulated s per wall s (rendering only)")  # fmt: skip
    print("\nsummary: camera frames/s, front-LiDAR scans/s, peak RSS after building the world")
    cams = [c["size"] for c in rows[0]["camera"]]
    lids = [f"{li['az_deg']:.1f} deg" for li in rows[0]["lidar"]]
    head = ["site", *(f"cam {s}" for s in cams), *(f"lidar {a}" for a in lids), "RSS MiB"]
    print(" | ".join(f"{h:>13}" for h in head))
    for r in rows:
        vals = [f"{c['fps']:.2f}" for c in r["camera"]] + [f"{li['sps']:.2f}" for li in r["lidar"]]
        print(" | ".join(f"{v:>13}" for v in [r["site"], *vals, f"{r['rss_world_mib']:.0f}"]))


if __name__ == "__main__":
    main()
