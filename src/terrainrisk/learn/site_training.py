"""Training one model variant of one site, over several seeds, into ``models/<site>/<variant>/``.

Layout written (by rank 0)::

    model.pt, model.ts, model.onnx   the first seed's model (what ``predict`` uses), exported
    model_int8.onnx                  (VAE) model.onnx quantised to int8 (train.export_onnx_int8)
    seeds/seed_<s>/model.pt          every further seed (the evaluate stage scores them all)
    metrics.json                     the first seed's summary, and ``seeds`` with one per seed
    live/                            dvclive curves of the first seed
    checkpoints/seed_<s>/            resume state of the VAE (not a DVC output)

The set (``MODEL_SET``: everything above but ``checkpoints/``) is replaced as one: it is written
into a temporary folder beside ``models/<site>/<variant>`` (``.<variant>.tmp-<pid>``) that replaces
the folder in one rename once every file, exports included, is complete; the folder's other entries
(``checkpoints/``, DVC's ``.gitignore``, anything else) are carried over. A kill or a failing
export leaves the previous set as it was. A folder without the train stage's marker that holds
model files is refused (see terrainrisk.core.atomic).

Seeds are ``train.seed, train.seed + 1, ...``; each seeds the split, the initial weights (VAE),
the shuffling and noise (VAE) or the pixel sample and EM initialisation (density).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import platform
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from terrainrisk.core.atomic import atomic_dir
from terrainrisk.core.errors import InputError
from terrainrisk.learn.dataset import (
    FramesDataset,
    SiteFrames,
    load_site_frames,
    read_rgb,
    split_frames,
)
from terrainrisk.learn.density import (
    DensityModel,
    FeatureCache,
    fit_mixture,
    map_adapt,
    sample_driven_pixels,
    set_error_scale,
    share_feature_cache,
)
from terrainrisk.learn.export import (
    ExportError,
    export_onnx,
    export_onnx_int8,
    export_torchscript,
)
from terrainrisk.learn.model import ModelConfig, arch_dict, check_input_size
from terrainrisk.learn.risk import MODEL_FORMAT, MODEL_FORMAT_VERSION, calibrate
from terrainrisk.learn.training import TrainConfig, dist_env, fit

log = logging.getLogger(__name__)

MODEL_SET = frozenset(
    {"model.pt", "model.ts", "model.onnx", "model_int8.onnx", "seeds", "metrics.json", "live"}
)
"""The entries of ``models/<site>/<variant>/`` that one training run writes, replaced together."""
MODEL_FILES = frozenset({"model.pt", "model.ts", "model.onnx", "model_int8.onnx", "seeds"})
"""Those of MODEL_SET whose presence, in a folder without the train stage's marker, refuses it."""


class _Interrupted(Exception):
    """Training stopped before the end (stop_after): nothing of the set is written."""


def _git_commit() -> str | None:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10, check=False
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


def seeds_of(model_cfg: ModelConfig, cfg: TrainConfig) -> list[int]:
    """The seeds this variant trains: ``train.seed`` and the next ``n - 1`` integers."""
    n = model_cfg.seeds or cfg.seeds
    return [cfg.seed + i for i in range(n)]


@torch.no_grad()
def validation_errors(
    model: nn.Module, dataset: FramesDataset, batch_size: int = 8
) -> tuple[np.ndarray, np.ndarray]:
    """Errors (float32, flat) of the driven pixels of ``dataset`` and of all its pixels (eval
    mode, deterministic). Neither needs a label: the driven masks are the labels stage's own."""
    model.eval()
    driven, every = [], []
    for i in range(0, len(dataset), max(1, batch_size)):
        items = [dataset[j] for j in range(i, min(i + batch_size, len(dataset)))]
        x = torch.stack([it[0] for it in items])
        m = torch.stack([it[1] for it in items])[:, 0] > 0
        _, err = model.inference(x)
        driven.append(err[m].float().numpy())
        every.append(err.float().numpy().ravel())
    if not driven:
        return np.zeros(0, np.float32), np.zeros(0, np.float32)
    return np.concatenate(driven), np.concatenate(every)


def driven_errors(model: nn.Module, dataset: FramesDataset, batch_size: int = 8) -> np.ndarray:
    """Errors (float32, flat) of the driven pixels of ``dataset`` (eval mode, deterministic)."""
    return validation_errors(model, dataset, batch_size)[0]


def seconds_into_drive(frames) -> np.ndarray:
    """Seconds of each frame since the first frame of its bag (float64, one per row)."""
    t0 = frames.groupby("bag")["stamp_ns"].transform("min")
    return ((frames["stamp_ns"] - t0).to_numpy()) / 1e9


def limit_drive(data: SiteFrames, seconds: float) -> SiteFrames:
    """Only the frames of the first ``seconds`` of each bag (``seconds`` 0: all of them).

    Raises:
        InputError: fewer than 2 frames remain.
    """
    if seconds <= 0:
        return data
    f = data.frames
    kept = f[seconds_into_drive(f) <= seconds].reset_index(drop=True)
    if len(kept) < 2:
        raise InputError(
            f"train.drive_seconds={seconds:g}: {len(kept)} usable frames in the first {seconds:g} s "
            "of driving; need at least 2 (train and validation)"
        )
    log.info("train.drive_seconds=%g: %d of %d frames", seconds, len(kept), len(f))
    return dataclasses.replace(data, frames=kept)


def load_init(path: str | Path, model_cfg: ModelConfig, input_size: tuple[int, int]) -> nn.Module:
    """The model of ``train.init_from``, checked against the variant being trained (a density
    model's hood is its own: the adapted model keeps it).

    Raises:
        InputError: another kind, architecture or input size than this variant's.
    """
    from terrainrisk.learn.risk import load_model

    loaded = load_model(path)
    want = arch_dict(model_cfg, input_size)
    have = {k: loaded.arch.get(k) for k in want if k not in ("output", "hood_polygon")}
    diff = {k: (have[k], want[k]) for k in have if have[k] != want[k]}
    if diff:
        raise InputError(
            f"train.init_from: {path} was trained with other settings than this variant: "
            + ", ".join(f"{k} {a!r} (here {b!r})" for k, (a, b) in diff.items())
        )
    return loaded.model


def fit_density(
    model_cfg: ModelConfig,
    seed: int,
    train_set: FramesDataset,
    val_set: FramesDataset,
    init: DensityModel | None = None,
    relevance: float = 16.0,
    hood_polygon: list | None = None,
    feature_cache: FeatureCache | None = None,
) -> DensityModel:
    """Fit a density model on the driven pixels of ``train_set`` (or MAP-adapt ``init`` to them);
    scale it on ``val_set``. ``hood_polygon`` (``sensors.camera.hood_polygon``) is left out of
    the features' statistics with ``model.exclude_hood``; an ``init`` keeps its own. The model
    looks its features up in ``feature_cache`` (shared by a variant's seeds) until it is
    shared with None."""
    if init is not None:
        hood_polygon = init.hood_polygon
    elif not model_cfg.exclude_hood:
        hood_polygon = None
    model = DensityModel(model_cfg.features, model_cfg.components, train_set.input_size,
                         hood_polygon)  # fmt: skip
    share_feature_cache(model, feature_cache)
    frames = [train_set.load(int(r)) for r in train_set.indices]
    samples = sample_driven_pixels(
        [f[0] for f in frames], [f[1] for f in frames], model.featurize,
        model_cfg.pixels_per_frame, seed, model_cfg.shadows, feature_cache,
    )  # fmt: skip
    if init is not None:
        model.load_state_dict(init.state_dict())
        map_adapt(model, samples, relevance, model_cfg.reg_covar, model_cfg.trim)
    else:
        fit_mixture(
            model, samples, model_cfg.covariance, model_cfg.reg_covar, model_cfg.max_iter, seed,
            model_cfg.inits, model_cfg.trim,
        )  # fmt: skip
    scale_errors_on_validation(model, val_set)
    log.info("density fit: %d pixels, %d components, seed %d", len(samples), model_cfg.components,
             seed)  # fmt: skip
    return model.eval()


def scale_errors_on_validation(model, val_set: FramesDataset) -> None:
    """``set_error_scale`` of a fitted density model from its errors on the driven pixels of the
    validation frames (the train stage's; the density benches call it too)."""
    nll = []
    with torch.no_grad():
        for i in range(len(val_set)):
            x, m, _ = val_set[i]
            nll.append(model.nll(x[None])[0][m[0] > 0].numpy())
    set_error_scale(model, np.concatenate(nll))


def _log_density(
    model: nn.Module, val_set: FramesDataset, errors: np.ndarray, live_dir: Path, k: int
) -> None:
    """dvclive record of a density fit: percentiles of the validation driven-pixel ``errors`` and
    an input | error grid."""
    from dvclive import Live

    from terrainrisk.learn.training import error_grid

    with Live(dir=str(live_dir), save_dvc_exp=False, dvcyaml=None, report=None) as live:
        for p in (50, 95, 99):
            live.log_metric(f"val/driven_error_p{p}", float(np.percentile(errors, p)))
        k = min(max(k, 1), len(val_set))
        x = torch.stack([val_set[i][0] for i in range(k)])
        m = torch.stack([val_set[i][1] for i in range(k)])
        with torch.no_grad():
            _, err = model.inference(x)
        # the grid shows input | input | error: a density model reconstructs nothing
        live.log_image("reconstruction/fit.png", error_grid(x, x, m, err))
        live.next_step()


def _train_one(
    model_cfg: ModelConfig,
    cfg: TrainConfig,
    data: SiteFrames,
    input_size: tuple[int, int],
    out: Path,
    first: bool,
    stop_after: int | None,
    live_dir: Path | None = None,
    hood_polygon: list | None = None,
    feature_cache: FeatureCache | None = None,
) -> tuple[nn.Module, dict[str, Any], FramesDataset, FramesDataset] | None:
    """Train one seed (``cfg.seed``); None when interrupted (``stop_after``) or not rank 0. A
    density model keeps looking its features up in ``feature_cache`` (``fit_density``)."""
    t0 = time.perf_counter()
    train_idx, val_idx = split_frames(
        data.frames, cfg.val_fraction, cfg.seed, cfg.split, cfg.split_blocks
    )
    split_sha = hashlib.sha256(train_idx.tobytes() + b"|" + val_idx.tobytes()).hexdigest()
    train_set = FramesDataset(data.frames, train_idx, input_size, cache=cfg.cache_frames)
    val_set = FramesDataset(data.frames, val_idx, input_size, cache=cfg.cache_frames)
    summary: dict[str, Any] = {"seed": cfg.seed, "frames_train": len(train_idx),
                               "frames_val": len(val_idx)}  # fmt: skip
    init = load_init(cfg.init_from, model_cfg, input_size) if cfg.init_from else None
    if model_cfg.kind == "density":
        model: nn.Module = fit_density(
            model_cfg, cfg.seed, train_set, val_set, init, cfg.adapt_relevance, hood_polygon,
            feature_cache,
        )  # fmt: skip
    else:
        result = fit(
            model_cfg, cfg, train_set, val_set, out / "checkpoints" / f"seed_{cfg.seed}",
            live_dir=(live_dir or out / "live") if first else None,
            data_fingerprint={"tables": data.tables_sha256, "split": split_sha},
            stop_after=stop_after,
            init_state=init.state_dict() if init is not None else None,
        )  # fmt: skip
        if dist_env()[0] != 0 or not result.finished:
            return None
        model = result.model
        summary.update(
            best_val_loss=result.best_val_loss, best_epoch=result.best_epoch,
            epochs=result.epochs_done, resumed_from_epoch=result.resumed_from,
            train_images_per_s=result.train_images_per_s, data_wait_share=result.data_wait_share,
            device=result.device, world_size=result.world_size,
            final_train_loss=result.history[-1]["train_loss"] if result.history else None,
            history=result.history,
        )  # fmt: skip
    errors, all_errors = validation_errors(model, val_set, cfg.batch_size)
    if first and model_cfg.kind == "density":  # the VAE's fit() logs its own curves and grids
        _log_density(model, val_set, errors, live_dir or out / "live", cfg.grid_images)
    calibration = calibrate(
        errors, list(cfg.calibration_percentiles), cfg.risk_scale_percentile,
        model_cfg.threshold, frames=len(val_set), all_errors=all_errors,
    )  # fmt: skip
    summary.update(
        split_sha256=split_sha, calibration_scale=calibration["scale"],
        calibration_threshold=calibration["threshold"],
        train_seconds=time.perf_counter() - t0,
    )  # fmt: skip
    summary["calibration"] = calibration
    return model, summary, train_set, val_set


def _model_file(
    model: nn.Module, model_cfg: ModelConfig, cfg: TrainConfig, site: str, variant: str,
    input_size: tuple[int, int], data: SiteFrames, summary: dict[str, Any],
) -> dict[str, Any]:  # fmt: skip
    mean = getattr(model, "mean", None)
    std = getattr(model, "std", None)
    calibration = summary.pop("calibration")
    return {
        "format": MODEL_FORMAT,
        "format_version": MODEL_FORMAT_VERSION,
        "arch": arch_dict(model_cfg, input_size, getattr(model, "hood_polygon", None)),
        "state_dict": model.state_dict(),
        "normalization": {
            "mean": mean.flatten().tolist() if mean is not None else [0.0, 0.0, 0.0],
            "std": std.flatten().tolist() if std is not None else [1.0, 1.0, 1.0],
        },
        "calibration": calibration,
        "site": site,
        "variant": variant,
        "seed": cfg.seed,
        "provenance": {
            "git_commit": _git_commit(),
            "params": {"model": dataclasses.asdict(model_cfg), "train": dataclasses.asdict(cfg)},
            "frames_sha256": data.tables_sha256,
            "split_sha256": summary["split_sha256"],
            "torch": str(torch.__version__),
            "python": platform.python_version(),
        },
        "train_summary": summary,
    }


def train_site(
    model_cfg: ModelConfig,
    cfg: TrainConfig,
    site: str,
    labels: str | Path,
    out: str | Path,
    variant: str = "model",
    stop_after: int | None = None,
    hood_polygon: list | None = None,
) -> dict[str, Any] | None:
    """Train every seed of one model variant for ``site`` and write ``out`` (see module doc).

    Args:
        hood_polygon: ``sensors.camera.hood_polygon``, the vehicle's own pixels, which a density
            model with ``exclude_hood`` leaves out of its statistics.
        stop_after: (VAE) end after that many epochs of the first seed without writing the final
            outputs (the checkpoints stay; used to simulate an interruption).

    Returns:
        the metrics written to metrics.json (None on DDP ranks other than 0, or with stop_after).
    """
    t0 = time.perf_counter()
    out = Path(out)
    model_cfg.validate()
    cfg.validate()
    input_size = check_input_size(model_cfg, cfg.input_size)  # before touching data
    data = limit_drive(load_site_frames(labels, site, cfg.min_mask_share), cfg.drive_seconds)
    seeds = seeds_of(model_cfg, cfg)
    log.info("site %s, variant %s (%s): %d frames, seeds %s", site, variant, model_cfg.kind,
             len(data.frames), seeds)  # fmt: skip
    rank = dist_env()[0]
    try:
        if rank != 0:  # DDP: only rank 0 writes; the others train alongside
            _train_seeds(model_cfg, cfg, site, variant, data, input_size, seeds, out, stop_after,
                         out / f".rank{rank}-unused", t0, hood_polygon)  # fmt: skip
            return None
        with atomic_dir(out, owned=MODEL_SET, guarded=MODEL_FILES) as tmp:
            metrics = _train_seeds(model_cfg, cfg, site, variant, data, input_size, seeds, out,
                                   stop_after, tmp, t0, hood_polygon)  # fmt: skip
    except _Interrupted:
        return None
    log.info("site %s, variant %s: wrote %s (model.pt, exports and %d further seeds) in %.0f s",
             site, variant, out, len(seeds) - 1, metrics["total_seconds"])  # fmt: skip
    return metrics


def _train_seeds(
    model_cfg: ModelConfig, cfg: TrainConfig, site: str, variant: str, data: SiteFrames,
    input_size: tuple[int, int], seeds: list[int], out: Path, stop_after: int | None,
    tmp: Path, t0: float, hood_polygon: list | None = None,
) -> dict[str, Any]:  # fmt: skip
    """Train every seed and write the whole set into ``tmp`` (checkpoints go to ``out``)."""
    per_seed: list[dict[str, Any]] = []
    extra: list[tuple[int, dict[str, Any]]] = []
    primary = None
    cache = FeatureCache() if model_cfg.kind == "density" else None
    for k, seed in enumerate(seeds):
        seed_cfg = dataclasses.replace(cfg, seed=seed)
        done = _train_one(model_cfg, seed_cfg, data, input_size, out, k == 0, stop_after,
                          live_dir=tmp / "live", hood_polygon=hood_polygon,
                          feature_cache=cache)  # fmt: skip
        if done is None:
            raise _Interrupted
        model, summary, train_set, val_set = done
        obj = _model_file(model, model_cfg, seed_cfg, site, variant, input_size, data, summary)
        per_seed.append({k2: v for k2, v in summary.items() if k2 != "history"})
        if k == 0:
            primary = (model, obj, train_set, val_set)
        else:
            extra.append((seed, obj))
    assert primary is not None
    model, obj, train_set, val_set = primary
    if cache is not None:
        share_feature_cache(model, None)  # the exports are checked against plain eager
        log.info("density features of %d images computed, %d looked up (%.0f MB kept)",
                 cache.misses, cache.hits, cache.used_bytes / 2**20)  # fmt: skip
    check = torch.stack([val_set[i][0] for i in range(min(2, len(val_set)))])
    ts_diff = export_torchscript(model, tmp / "model.ts", check=check, tol=cfg.export_tolerance)
    onnx_diff = None
    if cfg.export_onnx:
        onnx_diff = export_onnx(
            model, tmp / "model.onnx", check=check, tol=cfg.export_tolerance, opset=cfg.onnx_opset
        )
    int8_diff = None
    if cfg.export_onnx and cfg.export_onnx_int8 and model_cfg.kind == "vae":
        # activation ranges from training frames, evenly spaced; checked on the validation frames
        picks = np.linspace(0, len(train_set) - 1, min(cfg.int8_calibration_frames, len(train_set)))
        calib = torch.stack([train_set[int(i)][0] for i in np.unique(picks.round())])
        try:
            int8_diff = export_onnx_int8(
                tmp / "model.onnx", tmp / "model_int8.onnx", calib.numpy(), check=check.numpy()
            )
        except ExportError as exc:  # an optional file: the set is written without it
            log.warning(
                "%s; model_int8.onnx not written (predict --backend onnx-int8 refuses)", exc
            )
            int8_diff = {"skipped": str(exc)}
    metrics: dict[str, Any] = {
        "site": site,
        "variant": variant,
        "kind": model_cfg.kind,
        **per_seed[0],
        "frames_total": data.total,
        "frames_used": len(data.frames),
        "frames_skipped": sum(data.skipped.values()),
        "frames_skipped_by_reason": data.skipped,
        # [H, W] of the camera images trained on (predict resizes other sizes, or refuses them)
        "image_size": list(read_rgb(data.frames["image_path"].iloc[0]).shape[:2]),
        "export_max_abs_diff": {"torchscript": ts_diff, "onnx": onnx_diff},
        # model_int8.onnx against model.onnx on the same check frames (None: not asked for;
        # {"skipped": why} when the int8 model failed its check and was not written)
        "export_int8_diff": int8_diff,
        "seeds": per_seed,
    }
    obj["train_summary"] = {**obj["train_summary"], **{k: v for k, v in metrics.items()
                                                       if k != "seeds"}}  # fmt: skip
    torch.save(obj, tmp / "model.pt")
    (tmp / "seeds").mkdir()
    for seed, o in extra:
        (tmp / "seeds" / f"seed_{seed}").mkdir()
        torch.save(o, tmp / "seeds" / f"seed_{seed}" / "model.pt")
    metrics["total_seconds"] = time.perf_counter() - t0
    (tmp / "metrics.json").write_text(json.dumps(metrics, indent=2, default=float))
    return metrics


def adapt_once(
    model_cfg: ModelConfig, cfg: TrainConfig, data: SiteFrames, input_size: tuple[int, int],
    feature_cache: FeatureCache | None = None,
):  # fmt: skip
    """Train (or adapt, with ``cfg.init_from``) one seed on ``data`` in memory: a LoadedModel.

    VAE checkpoints go to a temporary folder that is removed afterwards. A density model looks
    its features up in ``feature_cache`` (shared by the calls of one adaptation curve).
    """
    import tempfile

    from terrainrisk.learn.risk import LoadedModel

    with tempfile.TemporaryDirectory(prefix="terrainrisk-adapt-") as tmp:
        done = _train_one(model_cfg, cfg, data, input_size, Path(tmp), False, None,
                          feature_cache=feature_cache)  # fmt: skip
    if done is None:
        raise InputError("adaptation: training did not finish")
    model, summary, _, _ = done
    return LoadedModel(
        model=model.eval(),
        arch=arch_dict(model_cfg, input_size, getattr(model, "hood_polygon", None)),
        input_size=input_size,
        normalization={"mean": [0.0] * 3, "std": [1.0] * 3},
        calibration=summary["calibration"],
        meta={"seed": cfg.seed},
    )
