"""Throughput of the clouds stage's core (frames/s, real-time ratio) and where its time goes.

For each LiDAR azimuth resolution (default: ``sensors.lidar_model.azimuth_resolution_deg`` of
params.yaml, 0.8 deg, and the real VLP-32C's 0.2 deg at 10 Hz) it simulates a short drive of the
arroyo preset and runs the simulate, extract and poses stages' ``run`` in-process into a
temporary folder (the camera is rendered small, 160x99, to save time: the clouds stage uses only
its field of view, which does not depend on the size). It then times the clouds stage's per-frame
loop with the default window (params ``clouds``, conf/clouds/default.yaml) exactly as
``stages.clouds.run`` runs it, without writing, and splits the time into

- reading: frames.parquet, transforms.yaml, camera.yaml, poses.parquet and the scans ``.npz``;
- transforming: ``ScanCache._transformed`` (deskew into odom, range and body filters);
- filtering: the rest of ``ScanCache._process`` (temporal dust filter, outlier removal);
- segmenting: ``build_frame_cloud`` minus the scan processing: merging the window, the camera
  crops, ``voxel_keep_first`` and ``segment_ground`` (each shown too).

The core is run ``--repeats`` times (the best is kept: the machine may be shared). The ratio is
the drive's duration over the processing time (above 1: faster than real time). The full stage
(``stages.clouds.run``, writing its outputs into the temporary folder) is timed once as well.

    .venv/bin/python bench/bench_clouds.py [--quick] [--seconds 8] [--site arroyo] [--repeats 2]
    .venv/bin/python bench/bench_clouds.py --beams 64 --lidars front --azimuths 0.17   # one 64-beam LiDAR

``--reference`` also times the core with the code the stage ran before (an arctan per point in
the camera crops, a tree over the references for every scan's dust test) in the same run, checks
that both give the same frame clouds, and prints the ratio.

``--beams 64`` renders every LiDAR with 64 beams evenly spaced from -22.5 to +22.5 deg (an
Ouster OS1-64's field of view) instead of the VLP-32C's 32; with ``--azimuths 0.17`` (2118
columns) a scan has ~120k points, the shape of a real 64-beam recording. ``--lidars`` keeps only
the named LiDARs of ``sensors.lidars``. Both change the simulated drive only (the bench patches the
simulator's beam table in-process; nothing in conf/ changes).
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import logging
import os
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "src"), str(ROOT), str(Path(__file__).parent)]
os.environ.setdefault("TQDM_DISABLE", "1")

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from _machine import describe  # noqa: E402
from omegaconf import OmegaConf, open_dict  # noqa: E402

import terrainrisk.terrain.clouds as tc  # noqa: E402
from terrainrisk.core.camera import CameraModel  # noqa: E402
from terrainrisk.core.config import apply_overrides, load_section, read_params, select  # noqa: E402
from terrainrisk.core.vehicle import BodyBox  # noqa: E402
from terrainrisk.io import extraction, pose_import  # noqa: E402
from terrainrisk.io.poses import PoseInterpolator  # noqa: E402
from terrainrisk.io.tf import load_transforms  # noqa: E402
from terrainrisk.sim.drive import simulate_site  # noqa: E402
from terrainrisk.terrain.cloud_build import CloudsConfig, build_clouds  # noqa: E402

PAPER_AZIMUTH_DEG = 0.2  # VLP-32C at 600 rpm (10 Hz)


def make_drive(
    work: Path, site: str, seconds: float, extra: list[str] = (), camera=(160, 99),
    drop_lidars: list[str] = (),
) -> dict:  # fmt: skip
    """Simulate a short drive of ``site``, extract it and import its poses, all under ``work``.

    ``camera``: (width, height) of the rendered camera, or None for ``sensors.camera.model``;
    ``drop_lidars``: ids of ``sensors.lidars`` left out of the drive. A ``site`` that params.yaml
    does not compose (redclay, meadow) is taken from ``conf/site/<site>.yaml``.
    Returns the paths, the params used and timings.
    """
    work.mkdir(parents=True, exist_ok=True)
    bag_id = f"{site}_train"
    paths = {k: work / k for k in ("truth", "testset", "extracted", "poses")}
    paths["bag"] = work / f"{bag_id}.bag"
    base = read_params(ROOT / "params.yaml")
    if site not in base.sites:  # a preset of conf/site/ the composed params leave out
        preset = ROOT / "conf" / "site" / f"{site}.yaml"
        if not preset.is_file():
            raise SystemExit(f"site '{site}': not in params.yaml's sites nor {preset}")
        with open_dict(base):
            base.sites[site] = OmegaConf.load(preset)
    params = apply_overrides(
        base,
        [
            f"simulate.duration_s={seconds}",
            "simulate.testset.frames=1",
            "simulate.contact_sheet_frames=1",
            f"sites.{site}.test_region_m=10",
            *(
                [
                    f"sensors.camera.model.width={camera[0]}",
                    f"sensors.camera.model.height={camera[1]}",
                ]
                if camera
                else []
            ),  # fmt: skip
            f"dataset.bags.{bag_id}.path={paths['bag']}",
            f"dataset.bags.{bag_id}.site={site}",
            *extra,
        ],
    )
    with open_dict(params.sensors.lidars):
        for lid in drop_lidars:
            del params.sensors.lidars[lid]
    t0 = time.perf_counter()
    simulate_site(params, site, paths["bag"], paths["truth"], paths["testset"])
    t1 = time.perf_counter()
    ecfg, entry, sensors = extraction.load_config(params, bag_id)
    manifest = extraction.extract_bag(ecfg, entry, sensors, paths["extracted"], bag_id)
    pcfg, entry, sensors = pose_import.load_config(params, bag_id)
    pose_import.import_poses(pcfg, entry, sensors, paths["extracted"], paths["poses"], bag_id)
    return {**paths, "params": params, "bag_id": bag_id, "simulate_s": t1 - t0,
            "prepare_s": time.perf_counter() - t1, "manifest": manifest}  # fmt: skip


def clouds_config(params) -> tuple[CloudsConfig, BodyBox]:
    """The stage's typed config and the vehicle's body box, as the stage loads them."""
    return load_section(CloudsConfig, "clouds", params), load_section(
        BodyBox, "vehicle.body_box", params
    )


class Timer:
    def __init__(self) -> None:
        self.s: dict[str, float] = defaultdict(float)

    @contextlib.contextmanager
    def __call__(self, key: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.s[key] += time.perf_counter() - t0

    def wrap(self, key: str, fn):
        def timed(*a, **k):
            with self(key):
                return fn(*a, **k)

        return timed


class TimedCache(tc.ScanCache):
    """The stage's ScanCache with its two phases timed (``_transformed`` runs inside ``_process``)."""

    timer: Timer

    def _transformed(self, lidar, i):
        with self.timer("transform"):
            return super()._transformed(lidar, i)

    def _process(self, lidar, i):
        with self.timer("process"):
            return super()._process(lidar, i)


def reference_crop(T_odom_cam: np.ndarray, camera, max_range: float, margin_deg: float = 5.0):
    """The camera crop as the stage computed it before (an arctan per point), for --reference."""
    T_cam_odom = np.linalg.inv(T_odom_cam)
    half_h, half_v = (a + np.radians(margin_deg) for a in camera.half_fov())

    def crop(xyz: np.ndarray) -> np.ndarray:
        pc = xyz.astype(np.float64) @ T_cam_odom[:3, :3].T + T_cam_odom[:3, 3]
        z = pc[:, 2]
        return ((z > 0.05) & (np.abs(np.arctan2(pc[:, 0], z)) < half_h)
                & (np.abs(np.arctan2(pc[:, 1], z)) < half_v) & (np.linalg.norm(pc, axis=1) < max_range))  # fmt: skip

    return crop


def time_core(cfg, box: BodyBox, extracted: Path, poses_dir: Path, reference: bool = False) -> dict:
    """The loop of ``stages.clouds.run`` without writing, timed by phase (``reference``: with the
    previous crop and dust-test code)."""
    tm = Timer()
    t_all = time.perf_counter()
    with tm("read"):
        frames = pd.read_parquet(extracted / "frames.parquet")
        tfs = load_transforms(extracted / "transforms.yaml")
        camera = CameraModel.load(extracted / "camera.yaml")
        pose_i = PoseInterpolator.from_parquet(
            poses_dir / "poses.parquet", max_gap_ns=int(cfg.max_pose_gap_s * 1e9)
        )
        lidar_ids = list(tfs["lidars"])
        scans = {lid: tc.LidarScans.load(extracted / "scans" / lid, lid) for lid in lidar_ids}
    T_base_lidar = {lid: tfs["lidars"][lid]["T_base_frame"] for lid in lidar_ids}
    T_base_cam = tfs["camera"]["T_base_frame"]
    cache = TimedCache(scans, T_base_lidar, pose_i, cfg, box)
    cache.timer = tm
    cache.share_trees = not reference
    view_crop = reference_crop if reference else tc.camera_view_crop
    stamps = np.sort(frames["stamp_ns"].to_numpy(np.int64))
    T_cam_all, cam_ok = pose_i.interpolate(stamps, return_valid=True)
    saved = tc.voxel_keep_first, tc.segment_ground
    tc.voxel_keep_first = tm.wrap("voxel", tc.voxel_keep_first)
    tc.segment_ground = tm.wrap("segment", tc.segment_ground)
    kept, digests = [], []
    try:
        for stamp, T_odom_base, ok in zip(stamps, T_cam_all, cam_ok, strict=True):
            with tm("frame"):
                cache.evict_before(int(stamp) - int(cfg.window_before_s * 1e9))
                pre = crop = None
                if cfg.crop_to_camera and ok:
                    T_odom_cam = T_odom_base @ T_base_cam
                    pre = tm.wrap("crop", view_crop(T_odom_cam, camera, cfg.max_range,
                                                    cfg.segment_margin_deg))  # fmt: skip
                    crop = tm.wrap("crop", view_crop(T_odom_cam, camera, cfg.max_range,
                                                     cfg.crop_margin_deg))  # fmt: skip
                fc = tc.build_frame_cloud(cache, int(stamp), lidar_ids, pre, crop)
            kept.append(fc.summary)
            digests.append(hashlib.sha1(fc.xyz.tobytes() + fc.cls.tobytes()).hexdigest())
    finally:
        tc.voxel_keep_first, tc.segment_ground = saved
    total = time.perf_counter() - t_all
    s = tm.s
    seg = s["frame"] - s["process"]
    summ = pd.DataFrame(kept)
    raw = [int(sc.offsets[-1]) for sc in scans.values()]
    return {
        "frames": len(stamps),
        "total": total,
        "read": s["read"],
        "transform": s["transform"],
        "filter": s["process"] - s["transform"],
        "segment_all": seg,
        "crop": s["crop"],
        "voxel": s["voxel"],
        "segment": s["segment"],
        "merge": seg - s["crop"] - s["voxel"] - s["segment"],
        "other": total - s["read"] - s["frame"],
        "scans": sum(len(sc) for sc in scans.values()),
        "points_per_scan": sum(raw) / max(1, sum(len(sc) for sc in scans.values())),
        "processed": cache.processed,
        "merged": float(summ["merged"].mean()) if len(summ) else 0.0,
        "kept": float(summ["kept"].mean()) if len(summ) else 0.0,
        "span_s": float((stamps[-1] - stamps[0]) / 1e9) if len(stamps) > 1 else 0.0,
        "digests": digests,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a 5 s drive instead of 8 s")
    ap.add_argument("--seconds", type=float, default=0.0, help="drive length (s)")
    ap.add_argument("--site", default="arroyo")
    ap.add_argument(
        "--repeats", type=int, default=0, help="best of n core runs (default 2, quick 1)"
    )
    ap.add_argument("--azimuths", default="", help="comma list (deg); default: params' and 0.2")
    ap.add_argument("--reference", action="store_true", help="also time the previous code")
    ap.add_argument(
        "--beams", type=int, choices=(32, 64), default=32, help="LiDAR beams (see above)"
    )
    ap.add_argument(
        "--lidars", default="", help="comma list of sensors.lidars ids to keep (default: all)"
    )
    args = ap.parse_args()
    if args.beams == 64:
        import terrainrisk.sim.lidar as sim_lidar

        sim_lidar.VLP32C_ELEVATIONS_DEG = np.linspace(-22.5, 22.5, 64)
    logging.basicConfig(level=logging.WARNING)
    seconds = args.seconds or (5.0 if args.quick else 8.0)
    repeats = args.repeats or (1 if args.quick else 2)
    base = read_params(ROOT / "params.yaml")
    drop = []
    if args.lidars:
        keep = args.lidars.split(",")
        unknown = [k for k in keep if k not in base.sensors.lidars]
        if unknown:
            raise SystemExit(f"--lidars {unknown}: sensors.lidars has {list(base.sensors.lidars)}")
        drop = [k for k in base.sensors.lidars if k not in keep]
    az_default = float(select(base, "sensors.lidar_model.azimuth_resolution_deg"))
    azimuths = (
        [float(a) for a in args.azimuths.split(",")]
        if args.azimuths
        else [az_default, PAPER_AZIMUTH_DEG]
    )
    print(describe())
    cfg0, _ = clouds_config(base)
    print(f"clouds window -{cfg0.window_before_s} s .. +{cfg0.window_after_s} s, voxel {cfg0.voxel} m, "
          f"dust temporal_radius {cfg0.dust.temporal_radius} m, deskew {cfg0.deskew}; {args.beams}-beam LiDARs "
          f"{args.lidars or ','.join(base.sensors.lidars)}; site {args.site}, "
          f"{seconds:.0f} s drive, core best of {repeats}; OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', '(unset)')}")  # fmt: skip
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_clouds_") as tmp:
        for az in azimuths:
            work = Path(tmp) / f"az{az}"
            d = make_drive(
                work,
                args.site,
                seconds,
                [f"sensors.lidar_model.azimuth_resolution_deg={az}"],
                drop_lidars=drop,
            )
            cfg, box = clouds_config(d["params"])
            runs, refs = [], []
            for _ in range(repeats):  # alternating, so a change of load hits both
                runs.append(time_core(cfg, box, d["extracted"], d["poses"]))
                if args.reference:
                    refs.append(time_core(cfg, box, d["extracted"], d["poses"], reference=True))
            r = min(runs, key=lambda x: x["total"])
            if refs:
                ref = min(refs, key=lambda x: x["total"])
                same = ref["digests"] == r["digests"]
                print(f"  reference core (previous crop and dust code): {ref['total']:6.2f} s, "
                      f"this code {r['total']:6.2f} s: ratio {ref['total'] / r['total']:.2f}; "
                      f"frame clouds {'identical' if same else 'DIFFERENT'}")  # fmt: skip
            t0 = time.perf_counter()
            build_clouds(cfg, box, d["extracted"], d["poses"], work / "clouds")
            r["stage"] = time.perf_counter() - t0
            r["az"], r["sim_s"], r["prep_s"] = az, d["simulate_s"], d["prepare_s"]
            rows.append(r)
            t = r["total"]
            print(f"\nazimuth {az:.1f} deg: {r['scans']} scans of {r['points_per_scan']:.0f} points, "
                  f"{r['frames']} frames (drive simulated in {r['sim_s']:.1f} s, extract+poses {r['prep_s']:.1f} s); "
                  f"mean {r['merged']:.0f} points merged, {r['kept']:.0f} kept per frame")  # fmt: skip
            print(
                f"  core: {t:6.2f} s = {r['frames'] / t:6.2f} frames/s, drive/processing {seconds / t:5.2f}"
            )
            print(f"  full stage with writes: {r['stage']:6.2f} s = {r['frames'] / r['stage']:6.2f} frames/s, "
                  f"drive/processing {seconds / r['stage']:5.2f}")  # fmt: skip
            for k, name in (("read", "reading"), ("transform", "transforming"), ("filter", "filtering (dust)"),
                            ("segment_all", "segmenting (all)"), ("merge", "  merge window"), ("crop", "  camera crops"),
                            ("voxel", "  voxel"), ("segment", "  segment_ground"), ("other", "other")):  # fmt: skip
                print(f"  {name:18s}: {r[k]:6.2f} s  {100 * r[k] / t:5.1f} %")
    print("\nsummary")
    head = [
        "azimuth",
        "frames/s",
        "drive/proc",
        "read %",
        "transf %",
        "filter %",
        "segm %",
        "stage fr/s",
    ]
    print(" | ".join(f"{h:>10}" for h in head))
    for r in rows:
        t = r["total"]
        vals = [f"{r['az']:.1f} deg", f"{r['frames'] / t:.2f}", f"{seconds / t:.2f}",
                *(f"{100 * r[k] / t:.1f}" for k in ("read", "transform", "filter", "segment_all")),
                f"{r['frames'] / r['stage']:.2f}"]  # fmt: skip
        print(" | ".join(f"{v:>10}" for v in vals))


if __name__ == "__main__":
    main()
