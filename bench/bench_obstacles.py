"""Obstacle classes per site (issue 17 item 3): precision / recall of the clouds stage's
ground / obstacle segmentation against the simulator's per-point truth, for several settings of
the ``clouds`` section in one run.

Each site's frame windows are captured once (``--cache``): the scan passes of the clouds stage
(deskew, range and body filters, dust removal) run as the stage runs them, and for every
``--every``-th camera frame the merged window around the camera, pre-cropped to the segmented
region (``merge_window``), is saved with each point's LiDAR and source index and the final
camera crop. The capture is kept by bag and frames only: delete ``--cache`` after changing what
the scan passes read (the dust or range keys, the poses). Each setting then downsamples and
segments (``segment_window``) and crops those windows as ``build_frame_cloud`` does and
counts its points against the truth as the score stage's ``clouds`` group does
(``obstacle_scores``). The table gives per site P / R and the worst of all of them, the figure a
default is chosen on.

A setting is a name and clouds keys: ``--setting low0=obstacle_low_height=0.0`` (keys of
``CloudParams``, several separated by ``,``; values read as YAML, ``null`` for None). ``default`` (the params as they are) always runs
first.

    .venv/bin/python bench/bench_obstacles.py --site /work/fresh:arroyo_train
        --site /work/fresh:mojave_train --site /work/sites:redclay_train [--every 6]
        [--cache /tmp/obstacle_windows] [--setting NAME=KEY=VALUE[,KEY=VALUE...]]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "src"), str(ROOT), str(Path(__file__).parent)]
os.environ.setdefault("TQDM_DISABLE", "1")

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from _machine import describe  # noqa: E402

from terrainrisk.core import pool  # noqa: E402
from terrainrisk.core.camera import CameraModel  # noqa: E402
from terrainrisk.core.config import apply_overrides, load_section, read_params  # noqa: E402
from terrainrisk.io.poses import PoseInterpolator  # noqa: E402
from terrainrisk.io.tf import load_transforms  # noqa: E402
from terrainrisk.terrain import cloud_build  # noqa: E402
from terrainrisk.terrain.clouds import camera_view_crop, merge_window, segment_window  # noqa: E402
from terrainrisk.terrain.scoring import load_lidar_truth, obstacle_scores  # noqa: E402


def capture(workspace: Path, bag: str, every: int, offset: int, out: Path, jobs: int) -> None:
    """The pre-cropped windows of every ``every``-th frame of ``bag`` into ``out/<stamp>.npz``
    (run in the workspace: a scan index reads its points from the bag at its relative path)."""
    out, cwd = out.resolve(), Path.cwd()
    os.chdir(workspace)
    try:
        _capture(Path("."), bag, every, offset, out, jobs)
    finally:
        os.chdir(cwd)


def _capture(workspace: Path, bag: str, every: int, offset: int, out: Path, jobs: int) -> None:
    params = read_params(workspace / "params.yaml")
    cfg, body_box, time_fields = cloud_build.load_config(params, bag)
    extracted = workspace / "data/extracted" / bag
    frames = pd.read_parquet(extracted / "frames.parquet")
    camera = CameraModel.load(extracted / "camera.yaml")
    poses = PoseInterpolator.from_parquet(
        workspace / "data/poses" / bag / "poses.parquet", max_gap_ns=int(cfg.max_pose_gap_s * 1e9)
    )
    tfs, lidar_ids, scans = cloud_build.open_scans(extracted, time_fields)
    T_base_lidar = {lid: tfs["lidars"][lid]["T_base_frame"] for lid in lidar_ids}
    stamps = np.sort(frames["stamp_ns"].to_numpy(np.int64))[offset::every]
    T_cam, ok = poses.interpolate(stamps, return_valid=True)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as spill:
        sjob = cloud_build.ScanJob(extracted, lidar_ids, time_fields, T_base_lidar, poses, cfg,
                                   body_box, Path(spill))  # fmt: skip
        with pool.Pool(jobs, {"scans": sjob}, [cloud_build.__name__]) as px:
            pool.STATE["loaded_scans"] = scans
            cloud_build.process_scans(px, sjob, scans, stamps)
        scan_stamps = {lid: scans[lid].stamp_ns for lid in lidar_ids}
        spilled = cloud_build.SpilledScans(sjob, scan_stamps)
        for stamp, T, good in zip(stamps, T_cam, ok, strict=True):
            if not good:
                continue
            T_odom_cam = T @ tfs["camera"]["T_base_frame"]
            spilled.evict_before(int(stamp) - int(cfg.window_before_s * 1e9))
            pre = camera_view_crop(T_odom_cam, camera, cfg.max_range, cfg.segment_margin_deg)
            xyz, lidar, src, _ = merge_window(spilled, int(stamp), lidar_ids, pre)
            if not len(xyz):
                continue
            crop = camera_view_crop(T_odom_cam, camera, cfg.max_range, cfg.crop_margin_deg)(xyz)
            np.savez(out / f"{stamp}.npz", xyz=xyz, lidar=lidar, src=src, crop=crop,
                     lidar_ids=np.array(lidar_ids))  # fmt: skip


def score_site(windows: Path, truth: dict[str, np.ndarray], p) -> tuple[dict, float]:
    pred, tcls, t0 = [], [], time.perf_counter()
    for f in sorted(windows.glob("*.npz")):
        with np.load(f) as z:
            w = {k: z[k] for k in z.files}
        keep, cls = segment_window(w["xyz"], p)
        crop = w["crop"][keep]
        lid, src = w["lidar"][keep][crop], w["src"][keep][crop]
        pred.append(cls[crop] == 1)
        tc = np.zeros(len(src), np.int64)
        for li, name in enumerate(w["lidar_ids"]):
            s = lid == li
            tc[s] = truth[str(name)][src[s]]
        tcls.append(tc)
    return obstacle_scores(np.concatenate(pred), np.concatenate(tcls)), time.perf_counter() - t0


def parse_setting(spec: str) -> tuple[str, list[str]]:
    """``NAME=KEY=VALUE[,KEY=VALUE...]`` -> (NAME, ``clouds.KEY=VALUE`` overrides, YAML values)."""
    name, _, keys = spec.partition("=")
    return name, [f"clouds.{kv}" for kv in keys.split(",") if kv]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--site", action="append", required=True, help="WORKSPACE:BAG")
    ap.add_argument("--every", type=int, default=6)
    ap.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "obstacle_windows")
    ap.add_argument("--setting", action="append", default=[])
    ap.add_argument("--jobs", type=int, default=0)
    ap.add_argument("--offset", type=int, default=0, help="first frame of the every-th")
    ap.add_argument("--params", type=Path, default=ROOT / "params.yaml",
                    help="the clouds section of the settings (the scan passes of the capture "
                         "use each workspace's own params.yaml)")  # fmt: skip
    args = ap.parse_args()
    print(describe())
    settings = [("default", [])] + [parse_setting(s) for s in args.setting]
    params = read_params(args.params)
    # each setting validated as the stage validates its section (a bad key or value: its message)
    configs = {
        name: load_section(cloud_build.CloudsConfig, "clouds", apply_overrides(params, over))
        for name, over in settings
    }
    rows = []
    for spec in args.site:
        ws, bag = spec.rsplit(":", 1)
        ws = Path(ws)
        windows = (
            args.cache / f"{bag}_every{args.every}"
            if not args.offset
            else args.cache / f"{bag}_every{args.every}_from{args.offset}"
        )
        if not windows.is_dir():
            t0 = time.perf_counter()
            jobs = pool.resolve_jobs(args.jobs, "jobs")
            capture(ws, bag, args.every, args.offset, windows.with_suffix(".tmp"), jobs)
            windows.with_suffix(".tmp").rename(windows)
            print(f"{bag}: windows captured in {time.perf_counter() - t0:.1f} s")
        truth = {}
        for lid in base_lidars(ws, bag):
            truth[lid] = load_lidar_truth(ws / "data/truth" / bag, lid)["cls"]
        for name, _ in settings:
            s, secs = score_site(windows, truth, configs[name])
            rows.append({"setting": name, "site": bag.removesuffix("_train"),
                         "P": s["obstacle_precision"], "R": s["obstacle_recall"], "s": secs})  # fmt: skip
    df = pd.DataFrame(rows)
    sites = list(dict.fromkeys(df["site"]))
    print("\n| setting | " + " | ".join(f"{s} P / R" for s in sites) + " | worst | s per site |")
    print("|---|" + "---|" * (len(sites) + 2))
    for name, _ in settings:
        d = df[df["setting"] == name].set_index("site")
        cells = [f"{d.loc[s, 'P']:.3f} / {d.loc[s, 'R']:.3f}" for s in sites]
        worst = min(d["P"].min(), d["R"].min())
        print(f"| {name} | " + " | ".join(cells) + f" | {worst:.4f} | {d['s'].mean():.1f} |")


def base_lidars(ws: Path, bag: str) -> list[str]:
    return list(load_transforms(ws / "data/extracted" / bag / "transforms.yaml")["lidars"])


if __name__ == "__main__":
    main()
