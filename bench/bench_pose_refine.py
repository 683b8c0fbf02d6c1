"""Pose refinement over the labels horizon (``labels.refine_poses``) per site: mask IoU /
precision against the simulator's truth (LIO-SAM poses), the relative pose error at the ICP
anchors against the true poses, and the labels stage's time per frame, off and on in one run.

For every site's bag of a pipeline checkout (``--data``, default /work/exp: data/poses,
data/clouds, data/truth and its composed params.yaml; ``--extracted`` where extract's outputs of
the current layout lie, default ``--data``/data/extracted) and every refinement, it runs the
labels stage's ``label_drive`` in-process (``labels.jobs`` 1, so the time per frame is one core's;
off and on of a site back to back) into ``--out/labels/<refine>/<bag>``, then scores the masks as
the score stage's ``labels`` group does (``mask_scores`` / ``summarise_masks`` over the usable
frames). With the refinement on, ``refine.parquet`` gives the correction at every anchor; the
relative pose ``T(t)^-1 T(t + a)`` of the odometry, and corrected by it, are compared with the
true one (RMS over frames, forward / lateral / vertical in base_link at t, cm). The table is
printed as Markdown.

    .venv/bin/python bench/bench_pose_refine.py [--data /work/exp] [--extracted DIR]
        [--out /tmp/refine] [--bags arroyo_train,mojave_train,redclay_train,meadow_train]
        [--set labels.key=value ...] [--table-only] [--plot docs/images/pose_refine.png]
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "src"), str(ROOT), str(Path(__file__).parent)]
os.environ.setdefault("TQDM_DISABLE", "1")

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from _machine import describe  # noqa: E402
from bench_occlusion_methods import label_metrics  # noqa: E402  (the score stage's labels group)
from scipy.spatial.transform import Rotation  # noqa: E402

from terrainrisk.core.atomic import output_policy  # noqa: E402
from terrainrisk.core.config import apply_overrides, read_params  # noqa: E402
from terrainrisk.core.geometry import invert  # noqa: E402
from terrainrisk.io.poses import PoseInterpolator  # noqa: E402
from terrainrisk.terrain import labelling  # noqa: E402
from terrainrisk.terrain.truth_score import _true_poses  # noqa: E402

BAGS = "arroyo_train,mojave_train,redclay_train,meadow_train"


def _anchor_errors(refine: pd.DataFrame, poses: PoseInterpolator, truth: PoseInterpolator):
    """Per row of refine.parquet whose times both pose sources cover: (row, error of the
    odometry's relative pose t -> t + scan_s, error of the corrected one), translations (m) in
    base_link at t."""
    for r in refine.itertuples():
        t = np.array([r.stamp_ns, r.stamp_ns + int(round(r.scan_s * 1e9))], np.int64)
        Te, ok_e = poses.interpolate(t, return_valid=True)
        Tg, ok_g = truth.interpolate(t, return_valid=True)
        if not (ok_e.all() and ok_g.all()):
            continue
        rel_e, rel_g = invert(Te[0]) @ Te[1], invert(Tg[0]) @ Tg[1]
        C = np.eye(4)
        C[:3, :3] = Rotation.from_euler(
            "xyz", [r.droll_deg, r.dpitch_deg, r.dyaw_deg], degrees=True
        ).as_matrix()
        C[:3, 3] = [r.dx, r.dy, r.dz]  # fmt: skip
        yield r, rel_e[:3, 3] - rel_g[:3, 3], (C @ rel_e)[:3, 3] - rel_g[:3, 3]


def pose_errors(refine: pd.DataFrame, poses: PoseInterpolator, truth: PoseInterpolator) -> dict:
    """RMS (cm) of the relative pose error t -> t + a at the last anchor of each frame, odometry
    and corrected, forward / lateral / vertical; and the share of anchors accepted."""
    last = refine.sort_values("anchor_s").groupby("stamp_ns").tail(1)
    errors = [(before, after) for _, before, after in _anchor_errors(last, poses, truth)]
    before, after = [b for b, _ in errors], [a for _, a in errors]
    rms = lambda v: np.sqrt((np.asarray(v) ** 2).mean(0)) * 100 if v else np.full(3, np.nan)  # noqa: E731
    return {"err_odometry_cm": rms(before), "err_refined_cm": rms(after),
            "accepted": float(refine["accepted"].mean()) if len(refine) else float("nan")}  # fmt: skip


def error_by_anchor(
    refine: pd.DataFrame, poses: PoseInterpolator, truth: PoseInterpolator
) -> pd.DataFrame:
    """Per anchor time (s ahead of the frame): the RMS over frames (cm) of the translation error of
    the relative pose t -> t + a, odometry and refined (all three axes together)."""
    # binned to 0.5 s: the last anchor of a short horizon falls between the regular ones
    rows = [(round(r.anchor_s * 2) / 2, np.linalg.norm(before), np.linalg.norm(after))
            for r, before, after in _anchor_errors(refine, poses, truth)]  # fmt: skip
    df = pd.DataFrame(rows, columns=["anchor_s", "odometry", "refined"])
    g = df.groupby("anchor_s")
    out = g.agg(lambda v: float(np.sqrt((v**2).mean()) * 100)).reset_index()
    return out[g.size().to_numpy() >= 10]  # bins of a few frames only are noise


def plot_errors(curves: dict[tuple[str, str], pd.DataFrame], path: Path) -> None:
    """One panel per bag: the relative pose error against the time ahead, the odometry's and each
    refinement's."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    bags = sorted({b for b, _ in curves})
    fig, axes = plt.subplots(1, len(bags), figsize=(3.2 * len(bags), 3.0), sharey=True,
                             squeeze=False)  # fmt: skip
    for ax, bag in zip(axes[0], bags, strict=True):
        drawn_odometry = False
        for (b, refine), df in sorted(curves.items()):
            if b != bag:
                continue
            if not drawn_odometry:
                ax.plot(df["anchor_s"], df["odometry"], "k--", label="odometry (LIO-SAM)")
                drawn_odometry = True
            ax.plot(df["anchor_s"], df["refined"], marker="o", ms=3, label=refine)
        ax.set_title(bag.removesuffix("_train"))
        ax.set_xlabel("time ahead of the frame (s)")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("relative pose error, RMS (cm)")
    handles = {}
    for ax in axes[0]:
        for h, label in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(label, h)
    axes[0][0].legend(handles.values(), handles.keys(), fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    print(f"wrote {path}")


def run_one(params, extracted: Path, data: Path, bag: str, out: Path) -> tuple[dict, float]:
    """Label one bag; returns (meta, seconds per frame)."""
    cfg, vehicle, hood = labelling.load_config(params, bag)
    cfg = dataclasses.replace(cfg, jobs=1)
    t0 = time.perf_counter()
    with output_policy("labels"):
        meta = labelling.label_drive(
            cfg, vehicle, hood, extracted / bag, data / "data/poses" / bag,
            data / "data/clouds" / bag, out, labelling.lidar_time_fields(params, bag),
        )  # fmt: skip
    return meta, (time.perf_counter() - t0) / max(1, meta["frames"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path("/work/exp"))
    ap.add_argument("--params", type=Path, default=None, help="default: --data/params.yaml")
    ap.add_argument("--extracted", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=Path("/tmp/refine"))
    ap.add_argument("--bags", default=BAGS)
    ap.add_argument("--refine", default="none,icp")
    ap.add_argument("--set", nargs="*", default=[], help="labels.key=value overrides for all")
    ap.add_argument("--table-only", action="store_true", help="score the outputs already in --out")
    ap.add_argument("--plot", type=Path, default=None,
                    help="also draw the relative pose error against the time ahead (PNG)")  # fmt: skip
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    print(describe())
    extracted = args.extracted or args.data / "data/extracted"
    base = apply_overrides(read_params(args.params or args.data / "params.yaml"), args.set)
    rows, curves = [], {}
    for bag in args.bags.split(","):
        truth_dir = args.data / "data/truth" / bag
        for refine in args.refine.split(","):
            params = apply_overrides(base, [f"labels.refine_poses={refine}"])
            out = args.out / "labels" / refine / bag
            if args.table_only:
                if not out.is_dir():  # (a refinement not run for this bag)
                    continue
                spf = float("nan")
            else:
                meta, spf = run_one(params, extracted, args.data, bag, out)
            row = {
                "bag": bag,
                "refine": refine,
                "s_per_frame": spf,
                **label_metrics(out, truth_dir),
            }
            if (out / "refine.parquet").is_file():
                cfg, _, _ = labelling.load_config(params, bag)
                poses = PoseInterpolator.from_parquet(
                    args.data / "data/poses" / bag / "poses.parquet",
                    max_gap_ns=int(cfg.max_pose_gap_s * 1e9),
                )
                truth = _true_poses(truth_dir, cfg.max_pose_gap_s)
                refine_table = pd.read_parquet(out / "refine.parquet")
                row.update(pose_errors(refine_table, poses, truth))
                if args.plot:
                    curves[(bag, refine)] = error_by_anchor(refine_table, poses, truth)
            rows.append(row)
            print(f"{bag} {refine}: mask IoU/P {row['mask_iou']:.3f} / {row['mask_precision']:.3f}"
                  f", {spf * 1e3:.0f} ms/frame", flush=True)  # fmt: skip

    def err(v):
        return "—" if v is None or not np.isfinite(v).all() else "/".join(f"{x:.1f}" for x in v)

    print()
    print("| bag | refine_poses | mask IoU / precision | occluded P / R | rel. pose error at horizon end, odometry -> refined (fwd/lat/vert cm) | anchors accepted | labels ms/frame | time ratio |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    off = {r["bag"]: r["s_per_frame"] for r in rows if r["refine"] == "none"}
    for r in rows:
        e = (f"{err(r['err_odometry_cm'])} -> {err(r['err_refined_cm'])}"
             if "err_odometry_cm" in r else "—")  # fmt: skip
        acc = f"{r['accepted'] * 100:.0f} %" if "accepted" in r else "—"
        ratio = f"{r['s_per_frame'] / off[r['bag']]:.1f}x" if r["bag"] in off else "—"
        ratio = "—" if ratio == "nanx" else ratio
        print(f"| {r['bag']} | {r['refine']} | {r['mask_iou']:.3f} / {r['mask_precision']:.3f} | "
              f"{r['occluded_precision']:.3f} / {r['occluded_recall']:.3f} | {e} | {acc} | {r['s_per_frame'] * 1e3:.0f} | {ratio} |")  # fmt: skip
    worst = {}
    for r in rows:
        score = min(r["mask_iou"] or 0, r["mask_precision"] or 0)
        worst[r["refine"]] = min(worst.get(r["refine"], 1.0), score)
    print()
    print("worst site, min(IoU, precision): " + ", ".join(f"{k} {v:.3f}" for k, v in worst.items()))
    if args.plot and curves:
        plot_errors(curves, args.plot)


if __name__ == "__main__":
    main()
