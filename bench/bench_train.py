"""Training and inference throughput of the masked VAE (ResNet18, bottleneck 256).

Training = forward + masked VAE loss + backward + Adam step, as in terrainrisk.learn.training.fit (float16
autocast + GradScaler on CUDA when the preset has ``amp: true``); inference = eval-mode forward and
the per-pixel error map, under ``torch.inference_mode``. Synthetic random images and masks (no I/O,
no decoding: the loader's cost is not in these figures). Input sizes: the embedded default
(conf/train/default.yaml ``input_size``) and the paper's 224x224 (conf/train/paper.yaml), each at
the batch sizes of both presets. Figures are medians of per-batch times; each line ends with the
1-minute load average, because on a shared machine other processes change them many times over.
Seconds per epoch = ``--frames`` split by the preset's ``val_fraction``: training frames / training
rate + validation frames / inference rate.

Usage: python bench/bench_train.py [--device cpu cuda] [--frames 160] [--seconds 3]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import torch
from omegaconf import OmegaConf

sys.path.insert(0, str(Path(__file__).parent))
from _machine import describe  # noqa: E402

from terrainrisk.learn.model import ModelConfig, TerrainVAE, masked_vae_loss, per_pixel_error  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def _timed(step, device: torch.device, min_seconds: float, min_iters: int = 5) -> float:
    """Median seconds per call of ``step`` (after 2 warm-up calls), over at least ``min_seconds``
    and ``min_iters`` calls. The median, not the mean: on a shared machine another process that
    takes the cores for a moment slows a few calls many times over (OpenMP threads spin-wait)."""
    for _ in range(2):
        step()
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    times: list[float] = []
    t_end = time.perf_counter() + min_seconds
    while len(times) < min_iters or time.perf_counter() < t_end:
        t0 = time.perf_counter()
        step()
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def bench(
    model_cfg: ModelConfig,
    size: tuple[int, int],
    batch: int,
    device: torch.device,
    train: dict,
    min_seconds: float,
) -> tuple[float, float]:
    """(training images/s, inference images/s) at ``size`` and ``batch`` on ``device``."""
    torch.manual_seed(0)
    model = TerrainVAE(model_cfg, size).to(device)
    opt = torch.optim.Adam(model.parameters(), lr=train["lr"])
    use_amp = bool(train["amp"]) and device.type == "cuda"
    scaler = torch.amp.GradScaler("cuda", enabled=use_amp)
    h, w = size
    x = torch.rand(batch, 3, h, w, device=device)
    m = (torch.rand(batch, 1, h, w, device=device) > 0.7).float()
    eps = torch.randn(batch, model_cfg.bottleneck, device=device)

    def train_step() -> None:
        model.train()
        with torch.autocast(device.type, dtype=torch.float16, enabled=use_amp):
            recon, mu, logvar = model(x, eps)
        loss = masked_vae_loss(recon, x, m, mu, logvar, train["beta"], train["loss_norm"])["loss"]
        opt.zero_grad(set_to_none=True)
        scaler.scale(loss).backward()
        scaler.step(opt)
        scaler.update()

    def infer_step() -> None:
        model.eval()
        with torch.inference_mode():
            recon, _, _ = model(x)
            per_pixel_error(recon, x)

    t_train = _timed(train_step, device, min_seconds)
    t_infer = _timed(infer_step, device, min_seconds)
    return batch / t_train, batch / t_infer


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--device",
        nargs="+",
        choices=("cpu", "cuda"),
        default=None,
        help="devices to measure (default: cpu, and cuda when available)",
    )
    p.add_argument("--frames", type=int, default=160, help="frames of one site (default 160)")
    p.add_argument("--seconds", type=float, default=3.0, help="least time per measurement")
    args = p.parse_args(argv)
    devices = args.device or (["cpu", "cuda"] if torch.cuda.is_available() else ["cpu"])
    if "cuda" in devices and not torch.cuda.is_available():
        raise SystemExit("error: --device cuda requested but CUDA is not available")

    model_cfg = ModelConfig(
        **OmegaConf.to_container(OmegaConf.load(ROOT / "conf/model/resnet18.yaml"))
    )
    model_cfg.bottleneck = 256
    presets = {
        name: OmegaConf.to_container(OmegaConf.load(ROOT / f"conf/train/{name}.yaml"))
        for name in ("default", "paper")
    }
    sizes = {name: tuple(cfg["input_size"]) for name, cfg in presets.items()}
    batches = sorted({int(cfg["batch_size"]) for cfg in presets.values()}, reverse=True)

    print(describe())
    print(
        f"ResNet18, bottleneck {model_cfg.bottleneck}, decoder {model_cfg.decoder_channels} "
        f"({model_cfg.decoder_upsample}, {model_cfg.norm} norm); synthetic tensors; "
        f"epoch = {args.frames} frames"
    )
    for dev_name in devices:
        device = torch.device(dev_name)
        for preset, (h, w) in sizes.items():
            train = presets[preset]
            n_val = round(train["val_fraction"] * args.frames)
            n_train = args.frames - n_val
            for batch in batches:
                tr, inf = bench(model_cfg, (h, w), batch, device, train, args.seconds)
                epoch = n_train / tr + n_val / inf
                amp = " amp" if train["amp"] and device.type == "cuda" else ""
                print(
                    f"{dev_name}{amp} {h}x{w} ({preset} preset) batch {batch}: train "
                    f"{tr:7.1f} img/s, inference {inf:7.1f} img/s, "
                    f"{epoch:7.2f} s/epoch ({n_train} train + {n_val} val frames); "
                    f"load average {os.getloadavg()[0]:.1f}"
                )


if __name__ == "__main__":
    main()
