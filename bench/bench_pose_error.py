"""Where the labels' mask error comes from: the relative pose error t -> t + k of the LIO-SAM
poses against the true ones, split into translation (forward / lateral / vertical in base_link at
t) and rotation (roll / pitch / yaw), and the mask IoU / precision against the truth when only
one component of the error is kept (the rest true); same frames, same frame clouds (the stage's).

    .venv/bin/python bench/bench_pose_error.py SITE [--data /work/exp]

``stage``: the labels stage's masks as written; ``est``: re-projected here with the LIO-SAM poses
(must equal ``stage``); ``gt``: with the true relative poses (the ceiling); the rest: the true
relative poses with one component of the LIO-SAM error put back.
"""

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "src"), str(ROOT)]

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402
from scipy.spatial.transform import Rotation as R  # noqa: E402

from terrainrisk.core.camera import CameraModel, polygon_mask  # noqa: E402
from terrainrisk.core.geometry import invert  # noqa: E402
from terrainrisk.io.poses import PoseInterpolator  # noqa: E402
from terrainrisk.io.tf import load_transforms  # noqa: E402
from terrainrisk.terrain.clouds import load_frame_cloud  # noqa: E402
from terrainrisk.terrain.labelling import load_config  # noqa: E402
from terrainrisk.terrain.labels import horizon_offsets_ns, label_frame  # noqa: E402
from terrainrisk.terrain.scoring import mask_scores, summarise_masks  # noqa: E402
from terrainrisk.terrain.truth_score import _true_poses  # noqa: E402

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("site")
ap.add_argument("--data", type=Path, default=Path("/work/exp"))
ap.add_argument("--params", type=Path, default=None, help="default: --data/params.yaml")
args = ap.parse_args()
site = args.site
EXP = args.data / "data"
bag = f"{site}_train"
params = OmegaConf.load(args.params or args.data / "params.yaml")
cfg, vehicle, hood_poly = load_config(params, bag)
ext = EXP / "extracted" / bag
camera = CameraModel.load(ext / "camera.yaml")
T_cam_base = invert(load_transforms(ext / "transforms.yaml")["camera"]["T_base_frame"])
hood = polygon_mask(hood_poly, camera.width, camera.height)
contacts = vehicle.contact_points()
est = PoseInterpolator.from_parquet(
    EXP / "poses" / bag / "poses.parquet", max_gap_ns=int(cfg.max_pose_gap_s * 1e9)
)
gt = _true_poses(EXP / "truth" / bag, cfg.max_pose_gap_s)
lf = pd.read_parquet(EXP / "labels" / site / bag / "frames.parquet")
lf = lf[lf.usable]
tf = pd.read_parquet(EXP / "truth" / bag / "frames.parquet").set_index("stamp_ns")
off = horizon_offsets_ns(cfg.horizon_s, cfg.step_s)


def rel(P, stamp):
    T, ok = P.interpolate(stamp + off, return_valid=True)
    return invert(T[0]) @ T, ok


variants = [
    "stage",
    "est",
    "gt",
    "trans_only",
    "rot_only",
    "fwd",
    "lat",
    "vert",
    "roll",
    "pitch",
    "yaw",
]
counts = {v: [] for v in variants}
errs = []  # (k, dx, dy, dz, droll, dpitch, dyaw)
for r in lf.itertuples():
    st = int(r.stamp_ns)
    Re, oke = rel(est, st)
    Rg, okg = rel(gt, st)
    n = int(
        min(
            np.argmin(oke) if not oke.all() else len(oke),
            np.argmin(okg) if not okg.all() else len(okg),
        )
    )
    Re, Rg = Re[:n], Rg[:n]
    dt = Re[:, :3, 3] - Rg[:, :3, 3]
    Rerr = np.einsum("kji,kjl->kil", Rg[:, :3, :3], Re[:, :3, :3])  # Rg^T Re
    eul = R.from_matrix(Rerr).as_euler("xyz", degrees=True)
    errs.append(np.column_stack([np.arange(n), dt, eul]))
    T_est_t = est.interpolate(np.array([st]))[0]
    c = load_frame_cloud(EXP / "clouds" / bag / "frames" / f"{st}.npz")
    xyz = cfg.occluding(c["xyz"], c["cls"])
    cloud_t = xyz @ invert(T_est_t)[:3, :3].T + invert(T_est_t)[:3, 3]
    truth_mask = (
        cv2.imread(str(EXP / "truth" / bag / tf.loc[st, "trajectory_file"]), cv2.IMREAD_UNCHANGED)
        > 0
    )
    counts["stage"].append(
        mask_scores(cv2.imread(str(EXP / "labels" / site / bag / r.mask_file), 0) > 0, truth_mask)
    )
    for v in variants[1:]:
        T = Rg.copy()
        if v == "est":
            T = Re
        elif v == "trans_only":
            T[:, :3, 3] = Re[:, :3, 3]
        elif v == "rot_only":
            T[:, :3, :3] = Re[:, :3, :3]
        elif v in ("fwd", "lat", "vert"):
            i = ("fwd", "lat", "vert").index(v)
            T[:, i, 3] = Re[:, i, 3]
        elif v in ("roll", "pitch", "yaw"):
            e = np.zeros_like(eul)
            i = ("roll", "pitch", "yaw").index(v)
            e[:, i] = eul[:, i]
            T[:, :3, :3] = Rg[:, :3, :3] @ R.from_euler("xyz", e, degrees=True).as_matrix()
        lab = label_frame(camera, T_cam_base, np.eye(4), T, contacts, cloud_t, hood, cfg)
        counts[v].append(mask_scores(lab.mask > 0, truth_mask))
E = np.concatenate(errs)
print(f"== {site}: {len(lf)} frames")
for ks in (10, 20, 40):
    e = E[E[:, 0] == ks]
    rms = np.sqrt((e[:, 1:] ** 2).mean(0))
    mean = e[:, 1:].mean(0)
    print(
        f"k={ks / 10:.0f}s  RMS  fwd {rms[0] * 100:.1f} lat {rms[1] * 100:.1f} vert {rms[2] * 100:.1f} cm | roll {rms[3]:.3f} pitch {rms[4]:.3f} yaw {rms[5]:.3f} deg"
        f"   mean fwd {mean[0] * 100:+.1f} lat {mean[1] * 100:+.1f} vert {mean[2] * 100:+.1f} cm"
    )
for v in variants:
    s = summarise_masks(counts[v])
    print(
        f"  {v:11s} IoU {s['mask_iou']:.3f}  precision {s['mask_precision']:.3f}  recall {s['mask_recall']:.3f}"
    )
