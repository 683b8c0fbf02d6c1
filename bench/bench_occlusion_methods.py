"""Occlusion tests (``labels.occlusion``) per site: occluded-flag precision / recall, mask IoU /
precision against the simulator's truth, and the labels stage's time per frame, in one run.

For every site's bag of a pipeline checkout (default /work/exp: data/extracted, poses, clouds,
truth, and its composed params.yaml; lidar_range and combined read data/extracted/<bag>/scans/ in
the current layout) and every method, it runs the labels stage's
``label_drive`` in-process (``labels.jobs`` 1, so the time per frame is one core's) into
``--out/labels/<method>/<bag>``, then scores the output as the score stage's ``labels`` group
does (``mask_scores`` / ``summarise_masks`` over the usable frames, ``occlusion_scores`` of
contacts.parquet against the truth's contacts, LIO-SAM poses), and times the labels core alone
in-process (``core_ms_per_frame``: the LiDAR window and ``label_frame``, no I/O); each method's
stage and core times are printed as ratios to spherical's of the same run (without
spherical: to the first method's) (the cores are shared
and noisy: compare within a run). With ``--score-stage`` it also
runs ``python -m stages.score`` on each output (adds nothing to the table; its metrics.json lands
in ``--out/score/<method>/<bag>``). The table is printed as Markdown.

A method may carry its own labels keys after ``+`` (``combined+lidar_free=all_rays``: the
combined test with the free-space rule before issue 17's vote), to compare settings of one test
in one run; its output folder is the spec with ``+`` and ``=`` as ``_``. ``--no-core`` skips the
core timing (a sweep of settings: half the time).

    .venv/bin/python bench/bench_occlusion_methods.py [--data /work/exp] [--out /tmp/occl]
        [--bags arroyo_train,mojave_train,redclay_train,meadow_train]
        [--methods spherical,voxel,lidar_range,combined] [--set labels.key=value ...] [--score-stage]
        [--no-core]
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "src"), str(ROOT), str(Path(__file__).parent)]
os.environ.setdefault("TQDM_DISABLE", "1")

import cv2  # noqa: E402
import pandas as pd  # noqa: E402
from _machine import describe  # noqa: E402

from terrainrisk.core.atomic import output_policy  # noqa: E402
from terrainrisk.core.config import apply_overrides, read_params  # noqa: E402
from terrainrisk.terrain import labelling  # noqa: E402
from terrainrisk.terrain.labels import label_frame, trajectory_ahead  # noqa: E402
from terrainrisk.terrain.scoring import mask_scores, occlusion_scores, summarise_masks  # noqa: E402

BAGS = "arroyo_train,mojave_train,redclay_train,meadow_train"


def _mask(path: Path):
    return cv2.imread(str(path), cv2.IMREAD_UNCHANGED) > 0


def label_metrics(labels_dir: Path, truth: Path) -> dict:
    """The score stage's ``labels`` group (LIO-SAM poses) of one labels output."""
    tframes = pd.read_parquet(truth / "frames.parquet").set_index("stamp_ns")
    lf = pd.read_parquet(labels_dir / "frames.parquet")
    lf = lf[lf["usable"] & lf["stamp_ns"].isin(tframes.index)]
    counts = [
        mask_scores(_mask(labels_dir / r.mask_file), _mask(truth / tframes.loc[r.stamp_ns, "trajectory_file"]))
        for r in lf.itertuples()
    ]  # fmt: skip
    occ = occlusion_scores(
        pd.read_parquet(labels_dir / "contacts.parquet"),
        pd.read_parquet(truth / "contacts.parquet"),
    )
    return {**summarise_masks(counts), **occ}


def run_one(params, data: Path, bag: str, out: Path) -> tuple[dict, float]:
    """Label one bag; returns (meta, seconds per frame)."""
    cfg, vehicle, hood = labelling.load_config(params, bag)
    cfg = dataclasses.replace(cfg, jobs=1)
    t0 = time.perf_counter()
    with output_policy("labels"):
        meta = labelling.label_drive(
            cfg, vehicle, hood, data / "data/extracted" / bag, data / "data/poses" / bag,
            data / "data/clouds" / bag, out,
        )  # fmt: skip
    return meta, (time.perf_counter() - t0) / max(1, meta["frames"])


def core_ms_per_frame(params, data: Path, bag: str) -> float:
    """The labels core alone, in-process, ms per frame: the frame's LiDAR window (its range
    images built as the stage builds them, cached across frames) and ``label_frame``
    (projection, occlusion test, fill); no file read or written in the timing, every frame with
    a trajectory and a cloud."""
    cfg, vehicle, hood = labelling.load_config(params, bag)
    d = data / "data"
    frames, drive = labelling._open_drive(cfg, vehicle, hood, d / "extracted" / bag, d / "poses" / bag,
                                          d / "clouds" / bag)  # fmt: skip
    total, n = 0.0, 0
    for fr in frames.itertuples(index=False):
        stamp = int(fr.stamp_ns)
        T_fut, _ = trajectory_ahead(drive.poses, stamp, cfg.step_s, cfg.horizon_s, cfg.horizon_m)
        cloud, cloud_cls, n_points = labelling._occluders(cfg, drive, stamp)
        if len(T_fut) < 2 or cloud is None or n_points == 0:
            continue
        t0 = time.perf_counter()
        images = None
        if drive.lidar_images is not None:
            images = drive.lidar_images.window(stamp, *cfg.lidar_window(), drive.poses)
        label_frame(drive.camera, drive.T_cam_base, T_fut[0], T_fut, drive.contacts, cloud,
                    drive.hood, cfg, cloud_cls, images)  # fmt: skip
        total += time.perf_counter() - t0
        n += 1
    return total / max(1, n) * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path("/work/exp"))
    ap.add_argument("--out", type=Path, default=Path("/tmp/occl"))
    ap.add_argument("--bags", default=BAGS)
    ap.add_argument("--methods", default="spherical,voxel,lidar_range,combined")
    ap.add_argument("--set", nargs="*", default=[], help="labels.key=value overrides for all")
    ap.add_argument("--score-stage", action="store_true")
    ap.add_argument("--no-core", action="store_true", help="skip the in-process core timing")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    print(describe())
    base = apply_overrides(read_params(args.data / "params.yaml"), args.set)
    rows = []
    for bag in args.bags.split(","):
        for method in args.methods.split(","):
            name, *keys = method.split("+")
            extra = [f"labels.{k}" for k in keys]
            params = apply_overrides(base, [f"labels.occlusion={name}", *extra])
            out = args.out / "labels" / method.replace("+", "_").replace("=", "_") / bag
            meta, spf = run_one(params, args.data, bag, out)
            m = label_metrics(out, args.data / "data/truth" / bag)
            core = float("nan") if args.no_core else core_ms_per_frame(params, args.data, bag)
            rows.append({"bag": bag, "method": method, "s_per_frame": spf, "core_ms": core, **m})
            print(f"{bag} {method}: occluded P/R {m['occluded_precision']:.3f} / "
                  f"{m['occluded_recall']:.3f}, mask IoU/P {m['mask_iou']:.3f} / "
                  f"{m['mask_precision']:.3f}, {spf * 1e3:.1f} ms/frame, core {core:.1f} ms/frame",
                  flush=True)  # fmt: skip
            if args.score_stage:
                d, b = args.data / "data", bag
                cmd = [sys.executable, "-m", "stages.score", "--params", str(args.data / "params.yaml"),
                       "--bag-id", b, "--truth", str(d / "truth" / b), "--extracted",
                       str(d / "extracted" / b), "--poses", str(d / "poses" / b), "--clouds",
                       str(d / "clouds" / b), "--labels", str(out), "--out",
                       str(args.out / "score" / out.parent.name / b), f"labels.occlusion={name}",
                       *args.set, *extra]  # fmt: skip
                subprocess.run(cmd, check=True, cwd=ROOT)
    print()
    print("| bag | occlusion | occluded P / R | mask IoU / P | labels ms/frame | core ms/frame |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['bag']} | {r['method']} | {r['occluded_precision']:.3f} / "
              f"{r['occluded_recall']:.3f} | {r['mask_iou']:.3f} / {r['mask_precision']:.3f} | "
              f"{r['s_per_frame'] * 1e3:.1f} | {r['core_ms']:.1f} |")  # fmt: skip
    print()
    for bag in dict.fromkeys(r["bag"] for r in rows):
        by = {r["method"]: r for r in rows if r["bag"] == bag}
        ref = "spherical" if "spherical" in by else next(iter(by))
        if len(by) > 1:
            ratios = [f"{m} {r['s_per_frame'] / by[ref]['s_per_frame']:.2f}x stage"
                      + ("" if args.no_core else f", {r['core_ms'] / by[ref]['core_ms']:.2f}x core")
                      for m, r in by.items() if m != ref]  # fmt: skip
            print(f"{bag}, against {ref} in this run: " + "; ".join(ratios))
    worst = {}
    for r in rows:
        score = min(r["occluded_precision"] or 0, r["occluded_recall"] or 0)
        worst[r["method"]] = min(worst.get(r["method"], 1.0), score)
    print()
    print(
        "worst site, min(P, R) per method: " + ", ".join(f"{k} {v:.3f}" for k, v in worst.items())
    )


if __name__ == "__main__":
    main()
