"""The ``score`` stage's run: quality of clouds and labels against the simulator's truth.

``score_drive`` writes ``metrics.json`` (a DVC metric) with three groups:
    ``clouds``: dust removed / true points lost, obstacle precision / recall, registration
    (median distance between ground points of different LiDARs) with the pipeline's poses and
    with true poses;
    ``labels``: mask IoU / precision and occluded-flag precision / recall of the stage's output
    (LIO-SAM poses);
    ``labels_true_poses``: the same, re-labelled here with the simulator's true poses (and clouds
    rebuilt with them), so the cost of odometry drift shows.
"""

from __future__ import annotations

import json
import logging
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
from omegaconf import DictConfig
from scipy.spatial import cKDTree

from terrainrisk.core import pool
from terrainrisk.core.atomic import atomic_dir
from terrainrisk.core.camera import CameraModel, polygon_mask
from terrainrisk.core.config import load_section
from terrainrisk.core.errors import ConfigError, InputError
from terrainrisk.core.geometry import invert
from terrainrisk.core.vehicle import BodyBox, VehicleGeometry
from terrainrisk.io.poses import PoseInterpolator
from terrainrisk.io.tf import load_transforms
from terrainrisk.terrain import cloud_build, labelling
from terrainrisk.terrain.cloud_build import (
    CloudsConfig,
    ScanJob,
    SpilledScans,
    camera_frame_cloud,
    load_kept,
    process_scans,
)
from terrainrisk.terrain.clouds import (
    GROUND,
    OBSTACLE,
    LidarScans,
    load_frame_cloud,
    load_lidar_scans,
)
from terrainrisk.terrain.labelling import LabelsConfig
from terrainrisk.terrain.labels import label_frame, trajectory_ahead
from terrainrisk.terrain.lidar_view import LidarImages
from terrainrisk.terrain.occlusion import LIDAR_TESTS
from terrainrisk.terrain.scoring import (
    check_aligned,
    dust_scores,
    load_lidar_truth,
    mask_scores,
    obstacle_scores,
    occlusion_scores,
    summarise_masks,
)

log = logging.getLogger(__name__)


@dataclass
class ScoreConfig:
    true_pose_every: int = 2
    """re-label every n-th frame with the true poses (1 = all)"""
    registration_frames: int = 5
    """frames used for the registration figure"""
    jobs: int | None = 0
    """worker processes (0 or null: one per usable core); the metrics do not depend on it, and
    dvc.yaml does not track it"""

    def validate(self) -> None:
        pool.check_jobs(self.jobs, "score.jobs")
        if self.true_pose_every < 1 or self.registration_frames < 0:
            raise ConfigError(
                "params 'score.true_pose_every' must be >= 1 and 'score.registration_frames' >= 0"
            )


def _read_mask(path: Path) -> np.ndarray:
    m = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if m is None:
        raise InputError(f"mask {path} is missing or unreadable")
    return m > 0


def registration_error(xyz: np.ndarray, cls: np.ndarray, lidar: np.ndarray) -> float | None:
    """Median point-to-plane distance from ground points of one LiDAR to the ground of another.

    The plane is fitted to the 8 nearest ground points of the other LiDAR (within 0.5 m): the
    distance along its normal is what a misregistration shows; a point-to-point distance would
    measure the rings' spacing instead.
    """
    rng = np.random.default_rng(0)
    dists = []
    ids = np.unique(lidar)
    for a in ids:
        for b in ids:
            if a >= b:
                continue
            pa = xyz[(lidar == a) & (cls == GROUND)].astype(np.float64)
            pb = xyz[(lidar == b) & (cls == GROUND)].astype(np.float64)
            if len(pa) <= 50 or len(pb) <= 50:
                continue
            if len(pa) > 20000:
                pa = pa[rng.choice(len(pa), 20000, replace=False)]
            d, idx = cKDTree(pb).query(pa, k=8, distance_upper_bound=0.5)
            full = np.isfinite(d).all(1)
            if not full.any():
                continue
            nb = pb[idx[full]]  # (n, 8, 3)
            centre = nb.mean(1)
            centred = nb - centre[:, None]
            cov = np.einsum("nki,nkj->nij", centred, centred)
            normal = np.linalg.eigh(cov)[1][:, :, 0]  # eigenvector of the smallest eigenvalue
            dists.append(np.abs(np.einsum("ni,ni->n", pa[full] - centre, normal)))
    return float(np.median(np.concatenate(dists))) if dists else None


@dataclass
class ScoreSetup:
    """What ``score_drive`` reads of the params: the ``score`` section and, to rebuild clouds and
    labels with the true poses, the clouds, labels and vehicle sections."""

    score: ScoreConfig
    clouds: CloudsConfig
    body_box: BodyBox
    labels: LabelsConfig
    vehicle: VehicleGeometry
    hood_polygon: list[list[float]]


def _cloud_scores(truth: Path, clouds_dir: Path, scans: dict[str, LidarScans]) -> dict:
    """Dust removal and obstacle class of the stage's clouds against the per-point truth."""
    scan_stats = pd.read_parquet(clouds_dir / "scans.parquet")
    truth_cls_by_lidar, dust_parts = {}, []
    for lid, sc in scans.items():
        tr = load_lidar_truth(truth, lid)
        check_aligned(tr, sc.stamp_ns, sc.offsets, lid)
        truth_cls_by_lidar[lid] = tr["cls"]
        flags = load_kept(clouds_dir / "kept", lid, sc.n_points)
        pre, kept = flags["pre_dust"], flags["kept"]
        processed = np.zeros(len(kept), bool)
        for i in scan_stats.loc[(scan_stats["lidar"] == lid) & scan_stats["pose_ok"], "scan"]:
            processed[sc.offsets[i] : sc.offsets[i + 1]] = True
        dust_parts.append((tr["dust"].astype(bool), pre, kept, processed))
    out = dust_scores(*(np.concatenate([p[i] for p in dust_parts]) for i in range(4)))
    pred, tcls = [], []
    for f in pd.read_parquet(clouds_dir / "summary.parquet")["file"]:
        c = load_frame_cloud(clouds_dir / f)
        for li, lid in enumerate(scans):
            sel = c["lidar"] == li
            pred.append(c["cls"][sel] == OBSTACLE)
            tcls.append(truth_cls_by_lidar[lid][c["src"][sel]])
    return {**out, **obstacle_scores(np.concatenate(pred), np.concatenate(tcls))}


def _true_poses(truth: Path, max_gap_s: float) -> PoseInterpolator:
    gt = pd.read_parquet(truth / "poses_gt.parquet")
    return PoseInterpolator(
        gt["stamp_ns"].to_numpy(np.int64),
        gt[["px", "py", "pz"]].to_numpy(),
        gt[["qx", "qy", "qz", "qw"]].to_numpy(),
        max_gap_ns=int(max_gap_s * 1e9),
    )


def _contact_flags(stamp: int, lab, wheels: list[str]) -> pd.DataFrame:
    k, w, s = np.meshgrid(
        np.arange(lab.in_view.shape[0]), np.arange(len(wheels)), np.arange(2), indexing="ij"
    )
    return pd.DataFrame(
        {
            "stamp_ns": stamp,
            "k": k.ravel(),
            "wheel": np.array(wheels)[w.ravel()],
            "side": s.ravel(),
            "in_view": lab.in_view.ravel(),
            "occluded": lab.occluded.ravel(),
        }
    )


def _relabel_with_true_poses(setup, truth, tfs, camera, scans, stamps, tframes, reg_every,
                             extracted: Path):  # fmt: skip
    """Clouds rebuilt and frames re-labelled with the true poses: per frame the mask scores and the
    contact points' flags, and the registration error of every ``reg_every``-th frame.

    ``score.jobs`` workers share the work as in the clouds stage (every scan processed once, then
    contiguous chunks of frames); the results come back in frame order."""
    gt_poses = _true_poses(truth, setup.clouds.max_pose_gap_s)
    lidar_ids = list(scans)
    T_base_lidar = {lid: tfs["lidars"][lid]["T_base_frame"] for lid in lidar_ids}
    T_base_cam = tfs["camera"]["T_base_frame"]
    lo = setup.labels
    active = []  # (j, stamp, future poses, truth mask) of the frames the true poses cover
    for j, stamp in enumerate(stamps):
        T_fut, _ = trajectory_ahead(gt_poses, int(stamp), lo.step_s, lo.horizon_s, lo.horizon_m)
        if len(T_fut):
            active.append((j, int(stamp), T_fut, truth / tframes.loc[stamp, "trajectory_file"]))
    jobs = pool.resolve_jobs(setup.score.jobs, "score.jobs")
    with tempfile.TemporaryDirectory(prefix="terrainrisk-score-") as spill:
        sjob = ScanJob(extracted, lidar_ids, None, T_base_lidar, gt_poses, setup.clouds,
                       setup.body_box, Path(spill))  # fmt: skip
        # the LiDAR occlusion tests read the scans as range images, placed by the true poses
        images = (
            LidarImages(extracted / "scans",
                        {lid: np.asarray(T, float) for lid, T in T_base_lidar.items()}, {})
            if setup.labels.occlusion in LIDAR_TESTS
            else None
        )  # fmt: skip
        state = {"scans": sjob, "score": (setup, camera, T_base_cam, active, reg_every,
                 {lid: scans[lid].stamp_ns for lid in lidar_ids}, images, gt_poses)}  # fmt: skip
        with pool.Pool(jobs, state, [__name__]) as px:
            pool.STATE["loaded_scans"] = scans  # this process's tasks read the scans it has
            process_scans(px, sjob, scans, [a[1] for a in active], "score: scans")
            tasks = pool.chunks(len(active), jobs)
            results = pool.flatten(px.map(_relabel_task, tasks, "score (true poses)"))
    counts = [r[0] for r in results]
    contact_rows = [r[1] for r in results]
    reg = [r[2][0] for r in results if r[2]]
    return counts, contact_rows, reg


def _relabel_task(chunk: range) -> list[tuple]:
    """Some frames of ``_relabel_with_true_poses``: (mask scores, contact flags, [registration
    error] on the registration frames, else [])."""
    setup, camera, T_base_cam, active, reg_every, scan_stamps, images, gt_poses = pool.STATE[
        "score"
    ]
    spilled = SpilledScans(pool.STATE["scans"], scan_stamps)
    contacts = setup.vehicle.contact_points()
    hood = polygon_mask(setup.hood_polygon, camera.width, camera.height)
    T_cam_base = invert(T_base_cam)
    lidar_ids = pool.STATE["scans"].lidar_ids
    out = []
    for k in chunk:
        j, stamp, T_fut, mask_file = active[k]
        T_odom_cam = T_fut[0] @ T_base_cam
        fc = camera_frame_cloud(spilled, stamp, lidar_ids, camera, T_odom_cam, setup.clouds)
        reg = []
        if reg_every and j % reg_every == 0:
            reg.append(registration_error(fc.xyz, fc.cls, fc.lidar))
        occ_cloud = setup.labels.occluding(fc.xyz, fc.cls)
        lab = label_frame(
            camera,
            T_cam_base,
            T_fut[0],
            T_fut,
            contacts,
            occ_cloud,
            hood,
            setup.labels,
            setup.labels.occluding_cls(fc.cls),
            None
            if images is None
            else images.window(stamp, *setup.labels.lidar_window(), gt_poses),
        )
        out.append((mask_scores(lab.mask > 0, _read_mask(mask_file)),
                    _contact_flags(stamp, lab, setup.vehicle.projected_wheels), reg))  # fmt: skip
    return out


def _pipeline_registration(clouds_dir: Path, stamps: np.ndarray) -> list[float | None]:
    """Registration error of the stage's own clouds (LIO-SAM poses) at ``stamps``."""
    out = []
    for stamp in stamps:
        f = clouds_dir / "frames" / f"{stamp}.npz"
        if f.is_file():
            c = load_frame_cloud(f)
            out.append(registration_error(c["xyz"], c["cls"], c["lidar"]))
    return out


def _median(v: list) -> float | None:
    known = [x for x in v if x is not None]
    return float(np.median(known)) if known else None


def score_drive(
    setup: ScoreSetup,
    truth: Path,
    extracted: Path,
    poses_dir: Path,
    clouds_dir: Path,
    labels_dir: Path,
    out: Path,
) -> dict:
    """Score the clouds and labels of one synthetic drive against its truth; writes
    ``out/metrics.json`` (atomically) and returns it."""
    cfg = setup.score
    for path in (truth, extracted, poses_dir, clouds_dir, labels_dir):
        if not path.is_dir():
            raise InputError(f"input folder {path} not found")
    if pool.resolve_jobs(cfg.jobs, "score.jobs") > 1:
        pool.warm_up([__name__])  # the workers' imports overlap the scoring below
    tfs = load_transforms(extracted / "transforms.yaml")
    camera = CameraModel.load(extracted / "camera.yaml")
    lidar_ids = json.loads((clouds_dir / "meta.json").read_text())["lidars"]
    scans = load_lidar_scans(extracted / "scans", lidar_ids)
    metrics: dict = {"clouds": _cloud_scores(truth, clouds_dir, scans), "labels": {}}
    metrics["labels_true_poses"] = {}

    # the stage's labels (LIO-SAM poses)
    tframes = pd.read_parquet(truth / "frames.parquet").set_index("stamp_ns")
    lframes = pd.read_parquet(labels_dir / "frames.parquet")
    lframes = lframes[lframes["usable"] & lframes["stamp_ns"].isin(tframes.index)]
    counts = [
        mask_scores(
            _read_mask(labels_dir / r.mask_file),
            _read_mask(truth / tframes.loc[r.stamp_ns, "trajectory_file"]),
        )
        for r in lframes.itertuples()
    ]
    tcontacts = pd.read_parquet(truth / "contacts.parquet")
    metrics["labels"] = {
        **summarise_masks(counts),
        **occlusion_scores(pd.read_parquet(labels_dir / "contacts.parquet"), tcontacts),
    }

    # the same with true poses, and the registration with either poses on the same frames
    stamps = lframes["stamp_ns"].to_numpy(np.int64)[:: cfg.true_pose_every]
    reg_every = (
        max(1, len(stamps) // max(1, cfg.registration_frames)) if cfg.registration_frames else 0
    )
    counts, contact_rows, reg_true = _relabel_with_true_poses(
        setup, truth, tfs, camera, scans, stamps, tframes, reg_every, extracted
    )
    if contact_rows:
        metrics["labels_true_poses"] = {
            **summarise_masks(counts),
            **occlusion_scores(pd.concat(contact_rows, ignore_index=True), tcontacts),
        }
    reg_pipe = _pipeline_registration(clouds_dir, stamps[::reg_every]) if reg_every else []
    metrics["clouds"]["registration_median_m_true_poses"] = _median(reg_true)
    metrics["clouds"]["registration_median_m_pipeline_poses"] = _median(reg_pipe)
    metrics["params"] = {k: v for k, v in asdict(cfg).items() if k != "jobs"}
    with atomic_dir(out) as tmp:
        (tmp / "metrics.json").write_text(json.dumps(metrics, indent=2))
    return metrics


def load_config(params: DictConfig, bag_id: str) -> ScoreSetup:
    """The sections ``score_drive`` reads (``bag_id`` must be configured)."""
    # synthetic drives only: the simulator's scans carry `time`, found by time_field auto
    clouds, body_box, _ = cloud_build.load_config(params, bag_id)
    labels, vehicle, hood = labelling.load_config(params, bag_id)
    score = load_section(ScoreConfig, "score", params)
    return ScoreSetup(score, clouds, body_box, labels, vehicle, hood)
