"""What machine a benchmark ran on (printed with every figure), and how fast it was at the time.

A 2-core vm's speed moves with its neighbours: on one vm the labels core ran 222-237 frames/s at
01:47 and 64-78 frames/s at 02:07, with nothing else running on it either time (2026-12-22). So
every bench prints ``reference_ms()`` in its header (``describe``): a fixed single-threaded numpy
workload of the kind the stages run. When it moves between two runs, the host did; it follows the
stages' speed only roughly (its product with the labels core's frames/s varied by +-13 % over a
minute), so it flags a slow moment rather than corrects for it. Ratios within one run hold.
"""

from __future__ import annotations

import os
import platform
import time

import numpy as np


def reference_ms(repeats: int = 5) -> float:
    """Best of ``repeats`` timings (ms) of a fixed single-threaded workload: per-point float32
    arithmetic, a gather and a sort over 250 000 points. The same work on every
    machine and every call (seeded), no BLAS (its thread count varies)."""
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(250_000, 3)).astype(np.float32)
    idx = rng.integers(0, len(pts), len(pts))
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        r = np.sqrt((pts * pts).sum(1))
        a = np.arctan2(pts[:, 0], pts[:, 2])
        key = np.floor(a * 100).astype(np.int64) * 1000 + np.floor(r * 10).astype(np.int64)
        order = np.argsort(key[idx], kind="stable")
        _ = r[order].cumsum()
        best = min(best, time.perf_counter() - t0)
    return 1e3 * best


def describe() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        import torch

        threads = torch.get_num_threads()
        gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "none"
    except Exception:  # torch is optional for some benches
        threads, gpu = "?", "?"
    return (
        f"{platform.node()} | {cpu} | {os.cpu_count()} cores | torch threads {threads} | "
        f"GPU {gpu} | Python {platform.python_version()} | reference workload "
        f"{reference_ms():.0f} ms (bench/_machine.py: lower is faster)"
    )
