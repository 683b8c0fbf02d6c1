"""Stage `train`: one masked VAE per site from the labels of its bags.

    python -m stages.train --site arroyo --labels data/labels/arroyo --out models/arroyo [key=value ...]
    torchrun --nproc_per_node=2 -m stages.train --site arroyo ...   # DDP (gloo on CPU, NCCL on CUDA)

Writes ``<out>/model.pt`` (weights + arch + normalisation + label-free calibration + provenance,
see terrainrisk.learn.risk), ``model.ts`` and ``model.onnx`` (image -> reconstruction, error; see
terrainrisk.learn.export), ``metrics.json``, ``checkpoints/`` (resume) and ``live/`` (dvclive).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import torch
from omegaconf import OmegaConf

from stages._cli import parser, run_main
from terrainrisk.core.atomic import atomic_file, atomic_path
from terrainrisk.core.config import apply_overrides, read_params, select, to_schema
from terrainrisk.learn.dataset import FramesDataset, load_site_frames, read_rgb, split_frames
from terrainrisk.learn.export import export_onnx, export_torchscript
from terrainrisk.learn.model import ModelConfig, arch_dict, check_input_size
from terrainrisk.learn.risk import MODEL_FORMAT, MODEL_FORMAT_VERSION, calibrate
from terrainrisk.learn.training import TrainConfig, dist_env, evaluate, fit

log = logging.getLogger("stages.train")


def _git_commit() -> str | None:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10, check=False
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


def run(
    model_cfg: ModelConfig,
    cfg: TrainConfig,
    site: str,
    labels: str | Path,
    out: str | Path,
    stop_after: int | None = None,
) -> dict[str, Any] | None:
    """Train the site's model and write its outputs into ``out``.

    Args:
        stop_after: end after that many epochs in total without writing the final outputs (the
            checkpoints stay; used to simulate an interruption).

    Returns:
        the metrics written to metrics.json (None on DDP ranks other than 0, or with stop_after).
    """
    t0 = time.perf_counter()
    out = Path(out)
    input_size = check_input_size(model_cfg, cfg.input_size)  # before touching data
    data = load_site_frames(labels, site, cfg.min_mask_share)
    train_idx, val_idx = split_frames(
        data.frames, cfg.val_fraction, cfg.seed, cfg.split, cfg.split_blocks
    )
    split_sha = hashlib.sha256(train_idx.tobytes() + b"|" + val_idx.tobytes()).hexdigest()
    log.info("site %s: %d train and %d validation frames (%s split)", site, len(train_idx),
             len(val_idx), cfg.split)  # fmt: skip
    train_set = FramesDataset(data.frames, train_idx, input_size, cache=cfg.cache_frames)
    val_set = FramesDataset(data.frames, val_idx, input_size, cache=cfg.cache_frames)
    result = fit(
        model_cfg,
        cfg,
        train_set,
        val_set,
        out / "checkpoints",
        live_dir=out / "live",
        data_fingerprint={"tables": data.tables_sha256, "split": split_sha},
        stop_after=stop_after,
    )
    rank, _, _ = dist_env()
    if rank != 0 or not result.finished:
        return None
    model = result.model
    _, errors = evaluate(model, val_set, torch.device("cpu"), cfg, collect_errors=True)
    calibration = calibrate(
        errors if errors is not None else [],
        list(cfg.calibration_percentiles),
        cfg.risk_scale_percentile,
        cfg.risk_threshold_percentile,
        frames=len(val_set),
    )
    check = torch.stack([val_set[i][0] for i in range(min(2, len(val_set)))])
    ts_diff = export_torchscript(model, out / "model.ts", check=check, tol=cfg.export_tolerance)
    onnx_diff = None
    if cfg.export_onnx:
        onnx_diff = export_onnx(
            model, out / "model.onnx", check=check, tol=cfg.export_tolerance, opset=cfg.onnx_opset
        )
    n_frames = len(data.frames)
    summary = {
        "site": site,
        "best_val_loss": result.best_val_loss,
        "best_epoch": result.best_epoch,
        "epochs": result.epochs_done,
        "resumed_from_epoch": result.resumed_from,
        "frames_total": data.total,
        "frames_used": n_frames,
        "frames_skipped": sum(data.skipped.values()),
        "frames_skipped_by_reason": data.skipped,
        "frames_train": len(train_idx),
        "frames_val": len(val_idx),
        # [H, W] of the camera images trained on (predict resizes other sizes, or refuses them)
        "image_size": list(read_rgb(data.frames["image_path"].iloc[0]).shape[:2]),
        "train_images_per_s": result.train_images_per_s,
        "data_wait_share": result.data_wait_share,
        "train_seconds": result.seconds,
        "device": result.device,
        "world_size": result.world_size,
        "final_train_loss": result.history[-1]["train_loss"] if result.history else None,
        "export_max_abs_diff": {"torchscript": ts_diff, "onnx": onnx_diff},
        "calibration_scale": calibration["scale"],
        "calibration_threshold": calibration["threshold"],
    }
    obj = {
        "format": MODEL_FORMAT,
        "format_version": MODEL_FORMAT_VERSION,
        "arch": arch_dict(model_cfg, input_size),
        "state_dict": model.state_dict(),
        "normalization": {
            "mean": model.mean.flatten().tolist(),
            "std": model.std.flatten().tolist(),
        },
        "calibration": calibration,
        "site": site,
        "provenance": {
            "git_commit": _git_commit(),
            "params": {"model": dataclasses.asdict(model_cfg), "train": dataclasses.asdict(cfg)},
            "frames_sha256": data.tables_sha256,
            "split_sha256": split_sha,
            "torch": str(torch.__version__),
            "python": platform.python_version(),
        },
        "train_summary": {**summary, "history": result.history},
    }
    with atomic_path(out / "model.pt") as tmp:
        torch.save(obj, tmp)
    summary["total_seconds"] = time.perf_counter() - t0
    with atomic_file(out / "metrics.json", "w") as fh:
        json.dump(summary, fh, indent=2)
    log.info(
        "site %s: wrote %s (best val loss %.6f at epoch %d, %d frames used, %d left out) in %.0f s",
        site, out / "model.pt", result.best_val_loss, result.best_epoch, n_frames,
        summary["frames_skipped"], summary["total_seconds"],
    )  # fmt: skip
    return summary


def load_configs(params: str | Path, overrides: list[str]) -> tuple[ModelConfig, TrainConfig]:
    """The validated ``model`` and ``train`` sections of the params file (after overrides)."""
    cfg = read_params(params)
    if overrides:
        cfg = apply_overrides(cfg, overrides)
    model_cfg = to_schema(select(cfg, "model"), ModelConfig, "model")
    train_cfg = to_schema(select(cfg, "train"), TrainConfig, "train")
    check_input_size(model_cfg, train_cfg.input_size)
    return model_cfg, train_cfg


def main(argv: list[str] | None = None) -> None:
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--site", required=True, help="training site id (a key of dataset.train_sites)")
    p.add_argument("--labels", required=True, help="data/labels/<site>: one folder per bag")
    p.add_argument("--out", required=True, help="models/<site>")
    args = p.parse_args(argv)
    model_cfg, train_cfg = load_configs(args.params, args.overrides)
    log.info("model %s", OmegaConf.to_yaml(OmegaConf.structured(model_cfg)).replace("\n", " "))
    run(model_cfg, train_cfg, args.site, args.labels, args.out)


if __name__ == "__main__":
    sys.exit(run_main(main))
