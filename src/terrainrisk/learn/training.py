"""Training loop of the masked VAE: seeded, resumable, logged, optionally distributed.

Reproducibility design: nothing random is carried from one epoch to the next. At epoch ``e`` the
shuffling is a permutation seeded with ``(seed, e)`` (a ``DistributedSampler``, also with one
process) and the latent noise of frame ``row`` is drawn from a generator seeded with
``(seed, e, row)``. So a run resumed from the checkpoint of epoch ``k`` continues exactly as an
uninterrupted one, and ``P`` DDP processes with batch ``b`` see the same global batches and noise as
one process with batch ``P*b`` (equal up to float rounding with ``model.norm=group``; BatchNorm
statistics are per process while training; before each validation every rank takes rank 0's).

Distributed runs: start the stage with ``torchrun --nproc_per_node=P -m stages.train ...``; the
backend is gloo on CPU and NCCL on CUDA (with gloo beside it for the CPU metric tensors). Only
rank 0 writes checkpoints, logs and outputs.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import os
import re
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
import torch.distributed as dist
from torch.utils.data import DataLoader, DistributedSampler, Subset
from tqdm import tqdm

from terrainrisk.core.atomic import atomic_path
from terrainrisk.core.errors import ConfigError, TerrainRiskError
from terrainrisk.learn.dataset import FramesDataset
from terrainrisk.learn.model import ModelConfig, TerrainVAE, check_input_size, masked_vae_loss

log = logging.getLogger(__name__)

CHECKPOINT_FORMAT = "terrainrisk.checkpoint"
_CKPT_RE = re.compile(r"^epoch_(\d{4,})\.pt$")
# Keys that change how fast or where a run goes, not what it computes: they do not invalidate
# checkpoints (resume on another machine, with other workers, or with other output settings).
_RUNTIME_KEYS = {
    "device", "num_workers", "pin_memory", "threads", "resume", "keep_checkpoints",
    "checkpoint_interval_s",
    "grid_images", "cache_frames", "seeds", "calibration_percentiles", "risk_scale_percentile",
    "export_onnx", "onnx_opset", "export_tolerance", "export_onnx_int8", "int8_calibration_frames",
}  # fmt: skip
_MODEL_RUNTIME_KEYS = {"threshold"}  # the label-free threshold rule: calibration, not weights
# The code that computes the weights: the loop, the model, its input pipeline and what the model
# imports from the package at its top (what a function imports to check a setting is not weights).
# DVC re-runs the train stage after an edit of any of them; a checkpoint of the old code must not be
# resumed then, or the stage hands back the old weights as new ones.
WEIGHT_CODE = (
    "terrainrisk.learn.training", "terrainrisk.learn.model", "terrainrisk.learn.dataset",
    "terrainrisk.learn.density",
)  # fmt: skip


LR_SCHEDULES = ("constant", "cosine")


def learning_rate(cfg: TrainConfig, step: int, steps: int) -> float:
    """The learning rate of optimizer step ``step`` (0-based) of ``steps`` (``lr_schedule``)."""
    if cfg.lr_schedule == "cosine" and steps > 0:
        return cfg.lr * 0.5 * (1.0 + math.cos(math.pi * min(step, steps) / steps))
    return cfg.lr


@dataclass
class TrainConfig:
    """The ``train`` params section (conf/train/<preset>.yaml)."""

    seed: int = 0
    """Seed of the split, the initial weights, the shuffling and the latent noise (the first seed)."""
    seeds: int = 3
    """Seeds trained per site and variant (``seed``, ``seed + 1``, ...): every figure of the report
    is their mean +- std. A variant may train fewer (``model.<variant>.seeds``)."""
    input_size: list[int] = field(default_factory=lambda: [96, 160])
    """Model input [H, W]; images are resized to it (INTER_AREA), masks with nearest neighbour."""
    epochs: int = 8
    """Number of epochs (the VAE's; a density model has none)."""
    batch_size: int = 8
    """Global batch size (split over the DDP processes; must be divisible by their number)."""
    lr: float = 1e-3
    """Adam learning rate (the peak, with ``lr_schedule: cosine``)."""
    lr_schedule: str = "constant"
    """``constant`` (the paper) or ``cosine``: the learning rate falls from ``lr`` to 0 along a
    half cosine over the run's optimizer steps (a function of the step alone, so a resumed run
    continues on the same curve)."""
    weight_decay: float = 0.0
    """Adam weight decay."""
    beta: float = 0.01
    """Weight of the KL term (KL summed over latent dims, divided by w*h like the recon term)."""
    loss_norm: str = "pixels"
    """Masked MSE normalisation: ``pixels`` (1/(w h), the paper) or ``mask`` (mean inside mask)."""
    val_fraction: float = 0.2
    """Share of frames held out for validation and calibration."""
    split: str = "random"
    """``random`` (the paper) or ``time_blocks`` (contiguous blocks: no near-duplicate leakage)."""
    split_blocks: int = 10
    """Number of contiguous blocks for ``split=time_blocks``."""
    min_mask_share: float = 0.01
    """Frames whose mask covers less than this share of the image are left out (and counted)."""
    select: str = "best"
    """Which weights are kept: ``best`` (lowest validation loss) or ``last``."""
    ema_decay: float = 0.99
    """Exponential moving average of the weights (and BatchNorm statistics), updated after every
    optimizer step with this decay; validation, ``select`` and the kept model then use the
    averaged weights. 0 = off (the paper; `conf/train/paper.yaml`)."""
    augment_flip: float = 0.5
    """Probability of a left-right mirror of a training frame and its mask (0 = off, the paper)."""
    augment_shift: float = 0.3
    """Largest horizontal shift (circular, fraction of the width) of a training frame and its mask:
    the driven stripes then appear at many image columns, so the decoder learns to reconstruct
    terrain beyond the few columns the vehicle's wheels cover (0 = off, the paper)."""
    shuffle: bool = True
    """Shuffle the training frames every epoch (seeded)."""
    device: str = "auto"
    """``auto`` (CUDA when available), ``cpu`` or ``cuda``."""
    amp: bool = True
    """Mixed precision (float16 autocast + GradScaler) on CUDA; ignored on CPU."""
    num_workers: int = 0
    """DataLoader worker processes."""
    pin_memory: bool = False
    """Pinned host memory for the DataLoader (useful on CUDA)."""
    threads: int = 0
    """torch CPU threads (0 = torch's default)."""
    cache_frames: bool = True
    """Keep decoded, resized frames in memory after their first use."""
    resume: bool = True
    """Resume from the newest checkpoint in <out>/checkpoints when it was made with the same
    params, data and code; otherwise start afresh (stale checkpoints are removed)."""
    keep_checkpoints: int = 2
    """Per-epoch checkpoints kept (the newest ones; best.pt is kept besides)."""
    checkpoint_interval_s: float = 60.0
    """The resume state (weights, optimizer, average: ~200 MB for ResNet-18) is written after an
    epoch that ends at least this long after the last one written, and after the last epoch; 0 =
    after every epoch. An interruption loses at most this much training."""
    grid_images: int = 4
    """Validation frames shown in the per-epoch input / reconstruction / error grid (0 = none)."""
    calibration_percentiles: list[float] = field(
        default_factory=lambda: [50.0, 90.0, 95.0, 99.0, 99.9]
    )
    """Percentiles of the validation driven-pixel errors stored in model.pt."""
    risk_scale_percentile: float = 99.0
    """Percentile of the validation driven-pixel errors used as risk ``scale``."""
    export_onnx: bool = True
    """Also export model.onnx (needs the onnx and onnxruntime packages)."""
    onnx_opset: int = 17
    """ONNX opset version."""
    export_onnx_int8: bool = True
    """VAE with export_onnx: also write model_int8.onnx, model.onnx quantised to int8 (static QDQ,
    activation ranges from training frames; ``terrainrisk predict --backend onnx-int8``)."""
    int8_calibration_frames: int = 32
    """Training frames (evenly spaced over the training split) that calibrate the int8 ranges."""
    export_tolerance: float = 1e-3
    """Largest absolute difference allowed between exported and eager error maps."""
    init_from: str = ""
    """Site adaptation: a model.pt (of the same variant) to start from instead of scratch: a VAE
    is fine-tuned from its weights, a density model MAP-adapted ('' = train from scratch)."""
    adapt_relevance: float = 16.0
    """Density adaptation: relevance factor r; a component moves to the new data by n / (n + r)
    of the way, n its soft count of new driven pixels."""
    drive_seconds: float = 0.0
    """Use only the first this many seconds of each bag's frames (0 = all): learning curves."""

    def validate(self) -> None:
        """Raise ConfigError for impossible values."""
        checks = [
            ("epochs", self.epochs >= 1, ">= 1"),
            ("seeds", self.seeds >= 1, ">= 1"),
            ("adapt_relevance", self.adapt_relevance > 0, "> 0"),
            ("drive_seconds", self.drive_seconds >= 0, ">= 0"),
            ("batch_size", self.batch_size >= 1, ">= 1"),
            ("lr", self.lr > 0, "> 0"),
            ("lr_schedule", self.lr_schedule in LR_SCHEDULES, " or ".join(map(repr, LR_SCHEDULES))),
            ("beta", self.beta >= 0, ">= 0"),
            ("loss_norm", self.loss_norm in ("pixels", "mask"), "'pixels' or 'mask'"),
            ("split", self.split in ("random", "time_blocks"), "'random' or 'time_blocks'"),
            ("val_fraction", 0 < self.val_fraction < 1, "in (0, 1)"),
            ("min_mask_share", 0 <= self.min_mask_share <= 1, "in [0, 1]"),
            ("select", self.select in ("best", "last"), "'best' or 'last'"),
            ("ema_decay", 0 <= self.ema_decay < 1, "in [0, 1)"),
            ("augment_flip", 0 <= self.augment_flip <= 1, "in [0, 1]"),
            ("augment_shift", 0 <= self.augment_shift <= 0.5, "in [0, 0.5]"),
            ("device", self.device in ("auto", "cpu", "cuda"), "'auto', 'cpu' or 'cuda'"),
            ("num_workers", self.num_workers >= 0, ">= 0"),
            ("keep_checkpoints", self.keep_checkpoints >= 1, ">= 1"),
            ("checkpoint_interval_s", self.checkpoint_interval_s >= 0, ">= 0"),
            ("input_size", len(self.input_size) == 2, "[H, W]"),
            ("risk_scale_percentile", 0 < self.risk_scale_percentile <= 100, "in (0, 100]"),
            ("threads", 0 <= self.threads <= 1024, "in [0, 1024] (0 = torch's default)"),
            ("onnx_opset", 7 <= self.onnx_opset <= 21, "in [7, 21] (torch.onnx's opsets)"),
            ("int8_calibration_frames", self.int8_calibration_frames >= 1, ">= 1"),
            ("export_tolerance", self.export_tolerance > 0, "> 0"),
            ("grid_images", self.grid_images >= 0, ">= 0"),
        ]
        for key, ok, expected in checks:
            if not ok:
                raise ConfigError(
                    f"params 'train.{key}': expected {expected}, found {getattr(self, key)!r}"
                )


class TrainingError(TerrainRiskError):
    """Training could not go on (non-finite loss)."""


@dataclass
class FitResult:
    """What :func:`fit` returns (on every rank; only rank 0 has written files)."""

    model: TerrainVAE
    """The unwrapped model with the selected weights, on CPU, in eval mode."""
    best_epoch: int
    best_val_loss: float
    epochs_done: int
    history: list[dict[str, float]]
    resumed_from: int | None
    train_images_per_s: float | None
    """None when no step ran here (every epoch was resumed): metrics.json writes null, never a
    NaN that strict JSON readers refuse"""
    data_wait_share: float | None
    seconds: float
    device: str
    world_size: int
    finished: bool
    """False when ``stop_after`` ended the run before ``epochs``."""


# ----------------------------------------------------------------------------- distributed


def dist_env() -> tuple[int, int, int]:
    """(rank, world_size, local_rank) from the torchrun environment (0, 1, 0 without it)."""
    return (
        int(os.environ.get("RANK", "0")),
        int(os.environ.get("WORLD_SIZE", "1")),
        int(os.environ.get("LOCAL_RANK", "0")),
    )


def _select_device(cfg: TrainConfig, local_rank: int) -> torch.device:
    if cfg.device == "cuda" and not torch.cuda.is_available():
        raise ConfigError("params 'train.device': 'cuda' requested but CUDA is not available")
    if cfg.device == "cpu" or not torch.cuda.is_available():
        return torch.device("cpu")
    return torch.device("cuda", local_rank % torch.cuda.device_count())


def _init_distributed(world: int, device: torch.device) -> bool:
    if world <= 1:
        return False
    if not dist.is_initialized():
        if device.type == "cuda":
            torch.cuda.set_device(device)
        # NCCL reduces CUDA tensors only; the loop's metric sums and NaN flag are CPU tensors,
        # so on CUDA those go through gloo (one backend per device type)
        dist.init_process_group(backend="cpu:gloo,cuda:nccl" if device.type == "cuda" else "gloo")
    return True


# ----------------------------------------------------------------------------- helpers


def code_identity() -> dict[str, str]:
    """torch's version and, per ``WEIGHT_CODE`` module, the sha256 of its syntax tree without
    docstrings: an edit of a comment, a docstring or the layout keeps the checkpoints."""
    import ast
    import importlib

    out = {"torch": str(torch.__version__)}
    for name in WEIGHT_CODE:
        tree = ast.parse(Path(importlib.import_module(name).__file__).read_text())
        for node in ast.walk(tree):
            body = getattr(node, "body", None)
            if (isinstance(body, list) and body and isinstance(body[0], ast.Expr)
                    and isinstance(body[0].value, ast.Constant)
                    and isinstance(body[0].value.value, str)):  # fmt: skip
                node.body = body[1:] or [ast.Pass()]
        out[name] = hashlib.sha256(ast.dump(tree).encode()).hexdigest()
    return out


def fingerprint(model_cfg: ModelConfig, cfg: TrainConfig, data: dict[str, Any]) -> str:
    """sha256 of everything that determines the trained weights (for safe resume): the params,
    the data and the code (``code_identity``)."""
    train = {k: v for k, v in dataclasses.asdict(cfg).items() if k not in _RUNTIME_KEYS}
    blob = json.dumps(
        {
            "code": code_identity(),
            "model": {
                k: v
                for k, v in dataclasses.asdict(model_cfg).items()
                if k not in _MODEL_RUNTIME_KEYS
            },
            "train": train,
            "data": data,
        },
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(blob.encode()).hexdigest()


def augment(
    x: torch.Tensor, m: torch.Tensor, rows: torch.Tensor, epoch: int, cfg: TrainConfig
) -> tuple[torch.Tensor, torch.Tensor]:
    """Seeded per frame and epoch (so resume and DDP see the same): mirror and shift x and m."""
    if cfg.augment_flip <= 0 and cfg.augment_shift <= 0:
        return x, m
    x, m = x.clone(), m.clone()
    g = torch.Generator()
    width = x.shape[-1]
    for i, row in enumerate(rows.tolist()):  # a loop over the batch (a few frames), not pixels
        g.manual_seed((cfg.seed * 2_000_003 + epoch * 7_919 + int(row) + 17) % (2**63 - 1))
        flip, shift = torch.rand(2, generator=g).tolist()
        if flip < cfg.augment_flip:
            x[i], m[i] = x[i].flip(-1), m[i].flip(-1)
        pixels = int(round((2 * shift - 1) * cfg.augment_shift * width))
        if pixels:
            x[i], m[i] = x[i].roll(pixels, -1), m[i].roll(pixels, -1)
    return x, m


def latent_noise(rows: torch.Tensor, epoch: int, seed: int, n: int) -> torch.Tensor:
    """Standard normal noise (len(rows), n), one seeded generator per frame and epoch."""
    out = torch.empty(len(rows), n)
    g = torch.Generator()
    for i, row in enumerate(rows.tolist()):  # a loop over the batch (a few frames), not pixels
        g.manual_seed((seed * 1_000_003 + epoch * 7_919 + int(row)) % (2**63 - 1))
        out[i] = torch.randn(n, generator=g)
    return out


def _checkpoints(ckpt_dir: Path) -> list[tuple[int, Path]]:
    if not ckpt_dir.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in ckpt_dir.iterdir() if (m := _CKPT_RE.match(p.name))]
    return sorted(found)


def _save(obj: dict[str, Any], path: Path) -> None:
    with atomic_path(path) as tmp:
        torch.save(obj, tmp)


def error_grid(
    images: torch.Tensor,
    recons: torch.Tensor,
    masks: torch.Tensor,
    errors: torch.Tensor | None = None,
) -> np.ndarray:
    """uint8 RGB grid, one row per frame: input (driven region outlined) | reconstruction | error.

    The error column is colour-mapped (inferno) on a scale shared by all rows (its 99th percentile).
    """
    inp = (images.permute(0, 2, 3, 1).clamp(0, 1).numpy() * 255).astype(np.uint8)
    rec = (recons.permute(0, 2, 3, 1).clamp(0, 1).numpy() * 255).astype(np.uint8)
    err = ((recons - images) ** 2).mean(1).numpy() if errors is None else errors.numpy()
    scale = max(float(np.percentile(err, 99)), 1e-8)
    err8 = (np.clip(err / scale, 0, 1) * 255).astype(np.uint8)
    rows = []
    for k in range(len(inp)):  # a few frames
        outlined = inp[k].copy()
        m = (masks[k, 0].numpy() > 0).astype(np.uint8)
        contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(outlined, contours, -1, (0, 255, 0), 1)
        heat = cv2.cvtColor(cv2.applyColorMap(err8[k], cv2.COLORMAP_INFERNO), cv2.COLOR_BGR2RGB)
        rows.append(np.concatenate([outlined, rec[k], heat], axis=1))
    return np.concatenate(rows, axis=0)


@torch.no_grad()
def validation_loss(
    model: TerrainVAE,
    dataset: FramesDataset,
    device: torch.device,
    cfg: TrainConfig,
    all_reduce: bool = False,
) -> dict[str, float]:
    """Validation loss (eval mode: latent mean) summed over ``dataset`` (the calibration's
    driven-pixel errors come from terrainrisk.learn.site_training.driven_errors).

    Args:
        all_reduce: sum over the DDP processes, each of which passes its own shard (every process
            must call it then); False: this process's ``dataset`` only (e.g. rank 0 alone after
            :func:`fit`).

    Returns:
        {"loss", "recon", "kl"}: means over frames.
    """
    model.eval()
    sums = torch.zeros(4, dtype=torch.float64)
    loader = DataLoader(dataset, batch_size=max(1, cfg.batch_size), shuffle=False, num_workers=0)
    for x, m, _ in loader:
        x, m = x.to(device), m.to(device)
        recon, mu, logvar = model(x)
        parts = masked_vae_loss(recon, model.target(x), m, mu, logvar, cfg.beta, cfg.loss_norm)
        n = len(x)
        sums += torch.tensor(
            [parts["loss"].item() * n, parts["recon"].item() * n, parts["kl"].item() * n, n],
            dtype=torch.float64,
        )
    if all_reduce:
        dist.all_reduce(sums)
    n = max(sums[3].item(), 1.0)
    stats = {"loss": sums[0].item() / n, "recon": sums[1].item() / n, "kl": sums[2].item() / n}
    return stats


# ----------------------------------------------------------------------------- fit


@dataclass
class _Run:
    """What one :func:`fit` call carries from epoch to epoch (and what a checkpoint restores)."""

    model: TerrainVAE
    optimizer: torch.optim.Optimizer
    scaler: torch.amp.GradScaler
    fingerprint: str
    device: torch.device
    use_amp: bool
    rank: int
    world: int
    distributed: bool
    ema: torch.optim.swa_utils.AveragedModel | None = None
    history: list[dict[str, float]] = field(default_factory=list)
    best_val: float = math.inf
    best_epoch: int = -1
    start: int = 0
    resumed_from: int | None = None

    @property
    def kept(self) -> TerrainVAE:
        """The weights that are validated, selected and kept: the moving average, if any."""
        return self.model if self.ema is None else self.ema.module


@dataclass
class _EpochStats:
    """Sums over one epoch's batches (this process) and its timings."""

    sums: torch.Tensor  # loss, recon, kl, each times the batch size
    seen: int
    seconds: float
    wait_seconds: float
    images: int  # over all processes


def fit(
    model_cfg: ModelConfig,
    cfg: TrainConfig,
    train_set: FramesDataset,
    val_set: FramesDataset,
    ckpt_dir: str | Path,
    live_dir: str | Path | None = None,
    data_fingerprint: dict[str, Any] | None = None,
    stop_after: int | None = None,
    on_epoch: Callable[[int, dict[str, float]], None] | None = None,
    init_state: dict[str, torch.Tensor] | None = None,
) -> FitResult:
    """Train the VAE, checkpointing every epoch into ``ckpt_dir`` and resuming from it.

    ``init_state``: weights to start from (fine-tuning, ``train.init_from``) instead of the seeded
    random initialisation.

    Args:
        model_cfg, cfg: the ``model`` and ``train`` sections.
        train_set, val_set: frames at ``cfg.input_size``.
        ckpt_dir: folder of ``epoch_NNNN.pt`` (full state for resume) and ``best.pt`` (weights).
        live_dir: dvclive folder (rank 0 logs per-epoch metrics and a reconstruction grid).
        data_fingerprint: identifies the data (tables' sha256, split) for safe resume.
        stop_after: end this call after that many epochs have been done in total (simulates an
            interruption; the checkpoints let a later call continue).
        on_epoch: called on rank 0 after every epoch with (epoch, metrics).

    Raises:
        TrainingError: a non-finite loss (names epoch and batch; checkpoints of earlier epochs
            are kept).
        ConfigError: the input size does not fit the decoder, or batch/world size mismatch.
    """
    t_start = time.perf_counter()
    ckpt_dir = Path(ckpt_dir)
    run = _start_run(model_cfg, cfg, data_fingerprint or {}, init_state)
    _resume(run, cfg, ckpt_dir)
    net: torch.nn.Module = run.model
    if run.distributed:
        net = torch.nn.parallel.DistributedDataParallel(
            run.model, device_ids=[run.device.index] if run.device.type == "cuda" else None
        )
    sampler, loader = _train_loader(train_set, cfg, run)
    val_shard = (
        Subset(val_set, list(range(run.rank, len(val_set), run.world)))
        if run.distributed
        else val_set
    )
    live = _open_live(live_dir, run.history) if run.rank == 0 and live_dir is not None else None

    end = cfg.epochs if stop_after is None else min(cfg.epochs, stop_after)
    steps = cfg.epochs * len(loader)
    # the first weights still weigh (ema_decay ** steps) in the average at the end: more than
    # e^-1 when the average spans more steps than the run has. The VAE preset's 8 epochs of ~15
    # steps with 0.99 are just under that (~30 %), by measurement (docs/risk_models.md)
    if run.ema is not None and run.rank == 0 and steps * (1.0 - cfg.ema_decay) < 1.0:
        log.warning("train.ema_decay %g averages over ~%.0f optimizer steps, more than this run's "
                    "%d: the kept weights stay close to the first ones; lower it (e.g. %.2f) or "
                    "set 0", cfg.ema_decay, 1.0 / (1.0 - cfg.ema_decay), steps,
                    max(0.0, 1.0 - 3.0 / max(steps, 1)))  # fmt: skip
    n_images = 0
    train_time = wait_time = 0.0
    saved_at = time.monotonic()
    try:
        for epoch in range(run.start, end):
            sampler.set_epoch(epoch)
            stats = _train_epoch(run, net, loader, epoch, model_cfg, cfg, ckpt_dir)
            n_images += stats.images
            train_time += stats.seconds
            wait_time += stats.wait_seconds
            metrics = _end_epoch(run, stats, val_shard, epoch, cfg)
            if run.rank == 0:
                due = time.monotonic() - saved_at >= cfg.checkpoint_interval_s
                _save_checkpoints(run, epoch, cfg, ckpt_dir, resume_state=due or epoch + 1 == end)
                saved_at = time.monotonic() if due else saved_at
                if live is not None:
                    _log_live(live, metrics, run.kept, val_set, cfg, run.device)
                if on_epoch is not None:
                    on_epoch(epoch + 1, metrics)
            if run.distributed:
                dist.barrier()
        if live is not None and run.start >= end and run.history:
            # resumed with every epoch already done (a setting the checkpoints do not depend on
            # changed): the last epoch's grid again, or live/plots/images, a stage output, is absent
            _log_grid(live, run.kept, val_set, cfg, run.device, int(run.history[-1]["epoch"]))
    finally:
        if live is not None:
            live.end()

    done = max(run.start, end) if end > run.start else run.start
    model = run.kept
    if cfg.select == "best" and run.best_epoch > 0 and (ckpt_dir / "best.pt").is_file():
        if run.distributed:
            dist.barrier()
        best = torch.load(ckpt_dir / "best.pt", map_location="cpu", weights_only=True)
        model.load_state_dict(best["state_dict"])
    model = model.cpu().eval()
    return FitResult(
        model=model,
        best_epoch=run.best_epoch,
        best_val_loss=run.best_val,
        epochs_done=done,
        history=run.history,
        resumed_from=run.resumed_from,
        train_images_per_s=n_images / train_time if train_time > 0 else None,
        data_wait_share=wait_time / train_time if train_time > 0 else None,
        seconds=time.perf_counter() - t_start,
        device=str(run.device),
        world_size=run.world,
        finished=done >= cfg.epochs,
    )


def _start_run(
    model_cfg: ModelConfig,
    cfg: TrainConfig,
    data_fingerprint: dict[str, Any],
    init_state: dict[str, torch.Tensor] | None,
) -> _Run:
    """Device, process group, seeded model (or ``init_state``) and optimizer."""
    input_size = check_input_size(model_cfg, cfg.input_size)
    rank, world, local_rank = dist_env()
    if cfg.batch_size % world:
        raise ConfigError(
            f"params 'train.batch_size': {cfg.batch_size} is not divisible by the {world} "
            "DDP processes"
        )
    device = _select_device(cfg, local_rank)
    distributed = _init_distributed(world, device)
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    torch.backends.cudnn.benchmark = False
    use_amp = cfg.amp and device.type == "cuda"
    torch.manual_seed(cfg.seed)  # initial weights
    model = TerrainVAE(model_cfg, input_size)
    if init_state is not None:
        model.load_state_dict(init_state)
    model = model.to(device)
    ema = None
    if cfg.ema_decay > 0:
        ema = torch.optim.swa_utils.AveragedModel(
            model,
            multi_avg_fn=torch.optim.swa_utils.get_ema_multi_avg_fn(cfg.ema_decay),
            use_buffers=True,
        )
    return _Run(
        model=model,
        optimizer=torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay),
        scaler=torch.amp.GradScaler("cuda", enabled=use_amp),
        fingerprint=fingerprint(model_cfg, cfg, data_fingerprint),
        device=device,
        use_amp=use_amp,
        rank=rank,
        world=world,
        distributed=distributed,
        ema=ema,
    )


def _resume(run: _Run, cfg: TrainConfig, ckpt_dir: Path) -> None:
    """Continue from the newest checkpoint of the same params and data, or remove stale ones."""
    ckpts = _checkpoints(ckpt_dir)
    if ckpts and cfg.resume:
        try:
            # weights_only: a checkpoint is data (tensors, numbers, strings); a file that needs
            # arbitrary unpickling (e.g. one planted to run code) is refused, never executed
            state = torch.load(ckpts[-1][1], map_location="cpu", weights_only=True)
        except Exception as exc:
            # torch's message advises weights_only=False, i.e. running the file's code: not ours
            if run.rank == 0:
                log.warning("checkpoint %s is not a plain checkpoint (%s: it holds more than "
                            "tensors and plain data): ignored, starting afresh",
                            ckpts[-1][1], type(exc).__name__)  # fmt: skip
            state = {}
        if (
            isinstance(state, dict)
            and state.get("format") == CHECKPOINT_FORMAT
            and state.get("fingerprint") == run.fingerprint
        ):
            run.model.load_state_dict(state["model"])
            run.optimizer.load_state_dict(state["optimizer"])
            if run.ema is not None:
                run.ema.load_state_dict(state["ema"])
            if run.use_amp and state.get("scaler"):
                run.scaler.load_state_dict(state["scaler"])
            run.history = list(state["history"])
            run.best_val, run.best_epoch = state["best_val"], state["best_epoch"]
            run.start = run.resumed_from = int(state["epoch"])
            if run.rank == 0:
                log.info("resuming from %s (%d epochs done)", ckpts[-1][1], run.start)
        else:
            _stale(ckpts, ckpt_dir, run.rank)
    elif ckpts:
        _stale(ckpts, ckpt_dir, run.rank)
    if run.distributed:
        dist.barrier()


def _train_loader(
    train_set: FramesDataset, cfg: TrainConfig, run: _Run
) -> tuple[DistributedSampler, DataLoader]:
    sampler = DistributedSampler(
        train_set, num_replicas=run.world, rank=run.rank, shuffle=cfg.shuffle, seed=cfg.seed
    )
    loader = DataLoader(
        train_set,
        batch_size=cfg.batch_size // run.world,
        sampler=sampler,
        # a trailing batch of 1 breaks BatchNorm; keep it only when there is no full batch at all
        drop_last=len(sampler) >= cfg.batch_size // run.world,
        num_workers=cfg.num_workers,
        pin_memory=cfg.pin_memory and run.device.type == "cuda",
        persistent_workers=cfg.num_workers > 0,
    )
    return sampler, loader


def _train_epoch(
    run: _Run,
    net: torch.nn.Module,
    loader: DataLoader,
    epoch: int,
    model_cfg: ModelConfig,
    cfg: TrainConfig,
    ckpt_dir: Path,
) -> _EpochStats:
    """One pass over this process's shard: augmented, seeded latent noise, one step per batch."""
    net.train()
    sums = torch.zeros(3, dtype=torch.float64)
    seen = 0
    wait = 0.0
    bar = tqdm(
        total=len(loader), desc=f"epoch {epoch + 1}/{cfg.epochs}", unit="batch",
        disable=run.rank != 0, leave=False,
    )  # fmt: skip
    t_epoch = t_ready = time.perf_counter()
    steps = cfg.epochs * len(loader)
    for b, (x, m, rows) in enumerate(loader):
        wait += time.perf_counter() - t_ready
        for group in run.optimizer.param_groups:
            group["lr"] = learning_rate(cfg, epoch * len(loader) + b, steps)
        x, m = augment(x, m, rows, epoch, cfg)
        x = x.to(run.device, non_blocking=True)
        m = m.to(run.device, non_blocking=True)
        eps = latent_noise(rows, epoch, cfg.seed, model_cfg.bottleneck).to(run.device)
        with torch.autocast(run.device.type, dtype=torch.float16, enabled=run.use_amp):
            recon, mu, logvar = net(x, eps)
        parts = masked_vae_loss(recon, run.model.target(x), m, mu, logvar, cfg.beta, cfg.loss_norm)
        loss = parts["loss"]
        _check_finite(loss, epoch, b, run.distributed, ckpt_dir)
        run.optimizer.zero_grad(set_to_none=True)
        run.scaler.scale(loss).backward()
        run.scaler.step(run.optimizer)
        run.scaler.update()
        if run.ema is not None:
            run.ema.update_parameters(run.model)
        n = len(x)
        sums += torch.tensor(
            [loss.item() * n, parts["recon"].item() * n, parts["kl"].item() * n],
            dtype=torch.float64,
        )
        seen += n
        rate = seen * run.world / max(time.perf_counter() - t_epoch, 1e-9)
        bar.set_postfix(loss=f"{loss.item():.5f}", img_s=f"{rate:.1f}")
        bar.update()
        t_ready = time.perf_counter()
    bar.close()
    return _EpochStats(sums, seen, time.perf_counter() - t_epoch, wait, seen * run.world)


def _end_epoch(
    run: _Run, stats: _EpochStats, val_shard, epoch: int, cfg: TrainConfig
) -> dict[str, float]:
    """Reduce the epoch's sums over the processes, validate, and record the metrics."""
    sums = stats.sums
    if run.distributed:
        sums = torch.cat([sums, torch.tensor([float(stats.seen)], dtype=torch.float64)])
        dist.all_reduce(sums)
        seen_all = sums[3].item()
        # BatchNorm running stats are per process: validate (and keep) rank 0's, the weights
        # it saves, on every rank
        for buf in run.kept.buffers():
            dist.broadcast(buf, 0)
    else:
        seen_all = float(stats.seen)
    val = validation_loss(run.kept, val_shard, run.device, cfg, all_reduce=run.distributed)
    metrics = {
        "epoch": epoch + 1,
        "train_loss": sums[0].item() / seen_all,
        "train_recon": sums[1].item() / seen_all,
        "train_kl": sums[2].item() / seen_all,
        "val_loss": val["loss"],
        "val_recon": val["recon"],
        "val_kl": val["kl"],
        "lr": run.optimizer.param_groups[0]["lr"],
        "images_per_s": seen_all / max(stats.seconds, 1e-9),
    }
    run.history.append(metrics)
    improved = val["loss"] < run.best_val
    if improved:
        run.best_val, run.best_epoch = val["loss"], epoch + 1
    if run.rank == 0:
        log.info(
            "epoch %d/%d: train loss %.6f, val loss %.6f (kl %.4f), %.1f img/s%s",
            epoch + 1, cfg.epochs, metrics["train_loss"], val["loss"], val["kl"],
            metrics["images_per_s"], " *best" if improved else "",
        )  # fmt: skip
    return metrics


def _save_checkpoints(
    run: _Run, epoch: int, cfg: TrainConfig, ckpt_dir: Path, resume_state: bool = True
) -> None:
    """best.pt when this epoch improved; with ``resume_state`` the full resume state, and prune
    old epochs. (best.pt is written at every improvement: ``select: best`` reads it at the end.)"""
    if run.best_epoch == epoch + 1:
        _save({"state_dict": run.kept.state_dict(), "epoch": epoch + 1, "val_loss":
               run.best_val}, ckpt_dir / "best.pt")  # fmt: skip
    if not resume_state:
        return
    _save(
        {
            "format": CHECKPOINT_FORMAT,
            "fingerprint": run.fingerprint,
            "epoch": epoch + 1,
            "model": run.model.state_dict(),
            "optimizer": run.optimizer.state_dict(),
            "ema": run.ema.state_dict() if run.ema is not None else None,
            "scaler": run.scaler.state_dict() if run.use_amp else None,
            "history": run.history,
            "best_val": run.best_val,
            "best_epoch": run.best_epoch,
        },
        ckpt_dir / f"epoch_{epoch + 1:04d}.pt",
    )
    for _, old in _checkpoints(ckpt_dir)[: -cfg.keep_checkpoints]:
        old.unlink(missing_ok=True)


def _stale(ckpts: list[tuple[int, Path]], ckpt_dir: Path, rank: int) -> list:
    """Checkpoints from other params, data or code: remove them so they cannot be resumed later."""
    if rank == 0:
        log.warning(
            "checkpoints in %s were made with other params, data or code (or resume is off); "
            "starting afresh",
            ckpt_dir,
        )
        for _, p in ckpts:
            p.unlink(missing_ok=True)
        (ckpt_dir / "best.pt").unlink(missing_ok=True)
    return []


def _check_finite(
    loss: torch.Tensor, epoch: int, batch: int, distributed: bool, ckpt_dir: Path
) -> None:
    bad = torch.tensor([0.0 if torch.isfinite(loss).item() else 1.0])
    if distributed:
        dist.all_reduce(bad)  # every process stops together instead of hanging in backward
    if bad.item() > 0:
        last = _checkpoints(ckpt_dir)
        keep = f"last good checkpoint {last[-1][1]}" if last else "no checkpoint was written yet"
        raise TrainingError(
            f"non-finite loss ({loss.item()}) at epoch {epoch + 1}, batch {batch + 1}; training "
            f"stopped ({keep}); lower train.lr or check the input frames"
        )


def _open_live(live_dir: str | Path, history: list[dict[str, float]]):
    from dvclive import Live

    live = Live(dir=str(live_dir), save_dvc_exp=False, dvcyaml=None, report=None)
    for metrics in history:  # a resumed run re-logs the epochs before the interruption
        _log_metrics(live, metrics)
        live.next_step()
    return live


def _log_metrics(live, metrics: dict[str, float]) -> None:
    for key in ("loss", "recon", "kl"):
        live.log_metric(f"train/{key}", metrics[f"train_{key}"])
        live.log_metric(f"val/{key}", metrics[f"val_{key}"])
    live.log_metric("lr", metrics["lr"])
    live.log_metric("images_per_s", metrics["images_per_s"])


def _log_live(live, metrics, model, val_set, cfg: TrainConfig, device) -> None:
    _log_metrics(live, metrics)
    _log_grid(live, model, val_set, cfg, device, int(metrics["epoch"]))
    live.next_step()


def _log_grid(live, model, val_set, cfg: TrainConfig, device, epoch: int) -> None:
    """The input / reconstruction / error grid of ``epoch`` into live/plots/images."""
    k = min(cfg.grid_images, len(val_set))
    if k > 0:
        items = [val_set[i] for i in range(k)]
        x = torch.stack([it[0] for it in items])
        m = torch.stack([it[1] for it in items])
        model.eval()
        with torch.no_grad():
            x = x.to(device)
            recon, _, _ = model(x)
            x = model.target(x).cpu()  # what the VAE reconstructs (photometric normalisation)
        grid = error_grid(x, recon.float().cpu(), m)
        live.log_image(f"reconstruction/epoch_{epoch:04d}.png", grid)
