"""Occlusion ratio rho x angular gate: occluded-flag precision / recall and mask IoU vs truth.

Simulates a short drive of a site preset (default arroyo, the default camera of params.yaml,
480x297) and runs the simulate, extract and poses stages' ``run`` in-process into a temporary
folder. Then, like the ``score`` stage's ``labels_true_poses`` group, it builds each extracted
frame's cloud with the simulator's true poses (``ScanCache`` + ``build_frame_cloud``, params
``clouds``) once, and labels every frame with ``label_frame`` for each (``labels.rho``,
``labels.gate_deg``) pair, the other ``labels`` params as configured (method, cell, occluders).
Scores (``terrainrisk.terrain.scoring``):

- occluded precision / recall: the occluded flag of each contact point in view against the
  truth's ``visible`` (contacts.parquet; a point is truly occluded when not visible);
- mask IoU / precision / recall: the filled mask against the truth's visible trajectory mask.

With ``--test combined`` it sweeps the ``combined`` test's keys instead (``labels.lidar_margin`` x
``labels.lidar_after_s`` x ``labels.occlusion_lift``, the LiDAR scans of the drive as range
images, ``terrain.lidar_view.LidarImages``); otherwise the ``spherical`` test's rho x gate. A site
that params.yaml does not compose (redclay, meadow) comes from ``conf/site/<site>.yaml``.

    .venv/bin/python bench/bench_occlusion_sweep.py [--quick] [--seconds 10] [--site arroyo]
        [--rho 0.15,0.25,0.35,0.5] [--gate 0.25,0.5,1.0] [--poses true|pipeline]
    .venv/bin/python bench/bench_occlusion_sweep.py --test combined [--site meadow]
        [--margin 0.05,0.1,0.15] [--after 1,2,3] [--lifts 0.05,0.1,0.15] [--poses true|pipeline]
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import logging
import os
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "src"), str(ROOT), str(Path(__file__).parent)]
os.environ.setdefault("TQDM_DISABLE", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from _machine import describe  # noqa: E402
from bench_clouds import clouds_config, make_drive  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

from terrainrisk.core.camera import CameraModel, polygon_mask  # noqa: E402
from terrainrisk.core.config import load_section, select  # noqa: E402
from terrainrisk.core.geometry import invert  # noqa: E402
from terrainrisk.core.vehicle import VehicleConfig  # noqa: E402
from terrainrisk.io.poses import PoseInterpolator  # noqa: E402
from terrainrisk.io.tf import load_transforms  # noqa: E402
from terrainrisk.terrain.cloud_build import camera_frame_cloud  # noqa: E402
from terrainrisk.terrain.clouds import (  # noqa: E402
    LidarScans,
    ScanCache,
)
from terrainrisk.terrain.labelling import LabelsConfig, lidar_time_fields  # noqa: E402
from terrainrisk.terrain.labels import future_poses, horizon_offsets_ns, label_frame  # noqa: E402
from terrainrisk.terrain.lidar_view import LidarImages  # noqa: E402
from terrainrisk.terrain.scoring import mask_scores, occlusion_scores, summarise_masks  # noqa: E402


def frames_to_label(
    d: dict, clouds_cfg, body_box, labels_cfg, use_true_poses: bool
) -> tuple[list[dict], CameraModel, np.ndarray]:
    """Per extracted frame with a truth frame: future poses, its cloud (odom) and the true mask.

    Also the camera and ``T_cam_base``. Frames whose poses cover less than
    ``labels.min_horizon_s`` are left out, as the labels stage flags them unusable.
    """
    ext, truth = d["extracted"], d["truth"]
    tfs = load_transforms(ext / "transforms.yaml")
    camera = CameraModel.load(ext / "camera.yaml")
    T_base_cam = tfs["camera"]["T_base_frame"]
    lidar_ids = list(tfs["lidars"])
    scans = {lid: LidarScans.load(ext / "scans" / lid, lid) for lid in lidar_ids}
    gap = int(clouds_cfg.max_pose_gap_s * 1e9)
    if use_true_poses:
        gt = pd.read_parquet(truth / "poses_gt.parquet")
        poses = PoseInterpolator(
            gt["stamp_ns"].to_numpy(np.int64),
            gt[["px", "py", "pz"]].to_numpy(),
            gt[["qx", "qy", "qz", "qw"]].to_numpy(),
            max_gap_ns=gap,
        )
    else:
        poses = PoseInterpolator.from_parquet(d["poses"] / "poses.parquet", max_gap_ns=gap)
    cache = ScanCache(
        scans,
        {lid: tfs["lidars"][lid]["T_base_frame"] for lid in lidar_ids},
        poses,
        clouds_cfg,
        body_box,
    )
    tframes = pd.read_parquet(truth / "frames.parquet").set_index("stamp_ns")
    stamps = np.sort(pd.read_parquet(ext / "frames.parquet")["stamp_ns"].to_numpy(np.int64))
    offsets = horizon_offsets_ns(labels_cfg.horizon_s, labels_cfg.step_s)
    min_k = int(round(labels_cfg.min_horizon_s / labels_cfg.step_s)) + 1
    out = []
    for stamp in stamps:
        if stamp not in tframes.index:
            continue
        T_fut = future_poses(poses, int(stamp), offsets)
        if len(T_fut) < min_k:
            continue
        T_odom_cam = T_fut[0] @ T_base_cam
        fc = camera_frame_cloud(cache, int(stamp), lidar_ids, camera, T_odom_cam, clouds_cfg)
        cloud = labels_cfg.occluding(fc.xyz, fc.cls)
        cloud_cls = labels_cfg.occluding_cls(fc.cls)
        truth_mask = cv2.imread(str(truth / tframes.loc[stamp, "trajectory_file"]), cv2.IMREAD_UNCHANGED) > 0  # fmt: skip
        out.append({"stamp": int(stamp), "T_fut": T_fut, "cloud": cloud, "cloud_cls": cloud_cls,
                    "truth_mask": truth_mask})  # fmt: skip
    return out, camera, invert(T_base_cam), poses


def sweep_one(frames, camera, T_cam_base, contacts, wheels, hood, cfg, rho, gate, tcontacts,
              lidar=None):  # fmt: skip
    """One setting over every frame. ``lidar``: (LidarImages, poses) for the combined test, whose
    keys ``cfg`` carries (rho and gate then unused)."""
    counts, rows = [], []
    swept = dataclasses.replace(cfg, rho=rho, gate_deg=gate)
    t0 = time.perf_counter()
    for f in frames:
        T_fut = f["T_fut"]
        images = None
        if lidar is not None:
            images = lidar[0].window(f["stamp"], *swept.lidar_window(), lidar[1])
        lab = label_frame(camera, T_cam_base, T_fut[0], T_fut, contacts, f["cloud"], hood, swept,
                          f["cloud_cls"], images)  # fmt: skip
        counts.append(mask_scores(lab.mask > 0, f["truth_mask"]))
        k, w, s = np.meshgrid(
            np.arange(len(f["T_fut"])), np.arange(len(wheels)), np.arange(2), indexing="ij"
        )
        rows.append(
            pd.DataFrame(
                {
                    "stamp_ns": f["stamp"],
                    "k": k.ravel(),
                    "wheel": wheels[w.ravel()],
                    "side": s.ravel(),
                    "in_view": lab.in_view.ravel(),
                    "occluded": lab.occluded.ravel(),
                }
            )  # fmt: skip
        )
    dt = time.perf_counter() - t0
    pred = pd.concat(rows, ignore_index=True)
    # points flagged among those scored (in view in both), as occlusion_scores selects them
    m = pred.merge(tcontacts, on=["stamp_ns", "k", "wheel", "side"], how="inner")
    flagged = int((m["occluded"] & m["in_view"] & m["in_image"].astype(bool)).sum())
    return {**summarise_masks(counts), **occlusion_scores(pred, tcontacts), "flagged": flagged,
            "s": dt}  # fmt: skip


def _f(v) -> str:
    return "   n/a" if v is None else f"{v:6.3f}"


@contextlib.contextmanager
def drive_inputs(args, occlusion: str):
    """A fresh drive of ``args.site`` simulated, extracted and posed in a temporary folder (kept
    while the ``with`` block runs), its frames to label (``frames_to_label``) and what every
    sweep point shares: the labels config with ``occlusion``, camera, hood mask, truth contacts,
    wheels and contact lines."""
    seconds = args.seconds or (6.0 if args.quick else 12.0)
    print(describe())
    with tempfile.TemporaryDirectory(prefix="bench_occ_") as tmp:
        t0 = time.perf_counter()
        d = make_drive(Path(tmp), args.site, seconds, camera=None)
        params = d["params"]
        clouds_cfg, body_box = clouds_config(params)
        cfg = dataclasses.replace(load_section(LabelsConfig, "labels", params), occlusion=occlusion)
        vehicle = load_section(VehicleConfig, "vehicle", params).geometry()
        hood_poly = OmegaConf.to_container(select(params, "sensors.camera.hood_polygon"))
        frames, camera, T_cam_base, poses = frames_to_label(
            d, clouds_cfg, body_box, cfg, args.poses == "true"
        )
        yield SimpleNamespace(
            drive=d, params=params, cfg=cfg, frames=frames, camera=camera, T_cam_base=T_cam_base,
            poses=poses, hood=polygon_mask(hood_poly, camera.width, camera.height),
            tcontacts=pd.read_parquet(d["truth"] / "contacts.parquet"),
            wheels=np.array(vehicle.projected_wheels), contacts=vehicle.contact_points(),
            header=(f"site {args.site}, {seconds:.0f} s drive, camera {camera.width}x"
                    f"{camera.height}, {len(frames)} frames labelled with {args.poses} poses "
                    f"(inputs built in {time.perf_counter() - t0:.0f} s)"),
        )  # fmt: skip


def _print_counts(r: dict) -> None:
    print(f"contact points in view (pred and truth): {r['contact_points']}, truly occluded: "
          f"{r['truly_occluded']} ({100 * r['truly_occluded'] / max(1, r['contact_points']):.1f} %)")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a 6 s drive instead of 12 s")
    ap.add_argument("--seconds", type=float, default=0.0, help="drive length (s)")
    ap.add_argument("--site", default="arroyo")
    ap.add_argument("--rho", default="0.15,0.25,0.35,0.5")
    ap.add_argument(
        "--gate", default="", help="gates (deg); default: half, 1x and 2x labels.gate_deg"
    )
    ap.add_argument(
        "--below",
        default="",
        help="gate cuts below the ray (deg, 'none' = round gate); default: the config's",
    )
    ap.add_argument(
        "--lift", type=float, default=None, help="labels.occlusion_lift (m); default: the config's"
    )
    ap.add_argument("--poses", choices=("true", "pipeline"), default="true",
                    help="true: the simulator's poses (as score's labels_true_poses); pipeline: LIO-SAM's")  # fmt: skip
    ap.add_argument("--test", choices=("spherical", "combined"), default="spherical",
                    help="the occlusion test swept (labels.occlusion)")  # fmt: skip
    ap.add_argument("--margin", default="0.05,0.1,0.15", help="combined: labels.lidar_margin (m)")
    ap.add_argument("--after", default="1,2,3", help="combined: labels.lidar_after_s (s)")
    ap.add_argument("--lifts", default="0.05,0.1,0.15", help="combined: labels.occlusion_lift (m)")
    args = ap.parse_args()
    if args.test == "combined":
        combined_sweep(args)
        return
    logging.basicConfig(level=logging.WARNING)
    with drive_inputs(args, "spherical") as x:
        cfg = x.cfg
        gates = (
            [float(g) for g in args.gate.split(",")]
            if args.gate
            else [cfg.gate_deg / 2, cfg.gate_deg, cfg.gate_deg * 2]
        )
        rhos = [float(r) for r in args.rho.split(",")]
        belows = (
            [None if b == "none" else float(b) for b in args.below.split(",")]
            if args.below
            else [cfg.gate_below_deg]
        )
        print(f"{x.header}; labels method {cfg.method}, cell {cfg.cell_deg} deg, "
              f"occluders {cfg.occluders}; defaults rho {cfg.rho}, gate {cfg.gate_deg} deg (*)")  # fmt: skip
        res = []
        default_below = cfg.gate_below_deg
        if args.lift is not None:
            cfg.occlusion_lift = args.lift
        for below in belows:
            cfg.gate_below_deg = below
            for rho in rhos:
                for gate in gates:
                    r = sweep_one(x.frames, x.camera, x.T_cam_base, x.contacts, x.wheels, x.hood,
                                  cfg, rho, gate, x.tcontacts)  # fmt: skip
                    res.append((rho, gate, below, r))
    _print_counts(res[0][3])
    print(f"\n{'rho':>5} {'gate':>6} {'below':>5} | {'occ prec':>8} {'occ rec':>8} | {'mask IoU':>8} "
          f"{'mask P':>7} {'mask R':>7} | flagged | ms/frame")  # fmt: skip
    for rho, gate, below, r in res:
        star = (
            "*"
            if np.isclose(rho, cfg.rho)
            and np.isclose(gate, cfg.gate_deg)
            and below == default_below
            else " "
        )
        bl = "none" if below is None else f"{below:.2f}"
        print(f"{rho:5.2f} {gate:5.2f} {bl:>5}{star} |   {_f(r['occluded_precision'])}   {_f(r['occluded_recall'])} |   "
              f"{_f(r['mask_iou'])}  {_f(r['mask_precision'])}  {_f(r['mask_recall'])} | "
              f"{r['flagged']:>7} | {1e3 * r['s'] / max(1, r['frames']):7.1f}")  # fmt: skip


def combined_sweep(args) -> None:
    """``--test combined``: lidar_margin x lidar_after_s x occlusion_lift, the other keys as
    configured (labels.occlusion combined)."""
    with drive_inputs(args, "combined") as x:
        cfg, d = x.cfg, x.drive
        tfs = load_transforms(d["extracted"] / "transforms.yaml")
        T_base_lidar = {k: np.asarray(v["T_base_frame"], float) for k, v in tfs["lidars"].items()}
        images = LidarImages(d["extracted"] / "scans", T_base_lidar,
                             lidar_time_fields(x.params, d["bag_id"]))  # fmt: skip
        print(f"{x.header}; combined, lidar_free {cfg.lidar_free}, "
              f"lidar_before_s {cfg.lidar_before_s}; defaults margin {cfg.lidar_margin}, after "
              f"{cfg.lidar_after_s} s, lift {cfg.occlusion_lift} m (*)")  # fmt: skip
        res = []
        for lift in [float(v) for v in args.lifts.split(",")]:
            for after in [float(v) for v in args.after.split(",")]:
                for margin in [float(v) for v in args.margin.split(",")]:
                    c = dataclasses.replace(cfg, lidar_margin=margin, lidar_after_s=after,
                                            occlusion_lift=lift)  # fmt: skip
                    r = sweep_one(x.frames, x.camera, x.T_cam_base, x.contacts, x.wheels, x.hood,
                                  c, cfg.rho, cfg.gate_deg, x.tcontacts, (images, x.poses))  # fmt: skip
                    res.append((margin, after, lift, r))
    _print_counts(res[0][3])
    print(f"\n{'margin':>6} {'after':>5} {'lift':>5}  | {'occ prec':>8} {'occ rec':>8} | "
          f"{'mask IoU':>8} {'mask P':>7} | ms/frame")  # fmt: skip
    for margin, after, lift, r in res:
        star = "*" if (np.isclose(margin, cfg.lidar_margin) and np.isclose(after, cfg.lidar_after_s)
                       and np.isclose(lift, cfg.occlusion_lift)) else " "  # fmt: skip
        print(f"{margin:6.3f} {after:5.1f} {lift:5.2f}{star} |   {_f(r['occluded_precision'])}   "
              f"{_f(r['occluded_recall'])} |   {_f(r['mask_iou'])}  {_f(r['mask_precision'])} | "
              f"{1e3 * r['s'] / max(1, r['frames']):7.1f}")  # fmt: skip


if __name__ == "__main__":
    main()
