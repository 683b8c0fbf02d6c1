"""Shared command-line handling for the stages: common flags, id checks, one error boundary.

Every stage's ``main`` runs through :func:`run_main`, which

- sets the output policy (the stage's name is the owner of what it writes; ``--force`` lets it
  replace a folder that is not its own earlier output, see terrainrisk.core.atomic);
- turns an expected failure (a TerrainRiskError: bad params, input or output; an OSError: a file
  that cannot be read or written) into one line on stderr and exit status 2;
- lets an unexpected exception print its traceback, followed by a line saying it is a bug
  (exit status 1).
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Callable
from pathlib import Path

from omegaconf import DictConfig

from terrainrisk.core.atomic import check_output, output_policy, set_force
from terrainrisk.core.boundary import error_boundary
from terrainrisk.core.config import apply_overrides, check_id, read_params

ID_FLAGS = ("bag_id", "site", "variant", "testset_id", "pair")
"""Arguments that are ids (keys of params sections): checked against the id pattern."""


class _Parser(argparse.ArgumentParser):
    owned: frozenset[str] | None = None
    """For a stage whose --out keeps foreign entries: the names it replaces (atomic_dir)."""

    def parse_args(self, args=None, namespace=None):  # type: ignore[override]
        ns = super().parse_args(args, namespace)
        set_force(bool(getattr(ns, "force", False)))
        for flag in ID_FLAGS:
            value = getattr(ns, flag, None)
            if isinstance(value, str):
                check_id(value, "--" + flag.replace("_", "-"))
        out = getattr(ns, "out", None)
        if out is not None:
            check_output(Path(out), _inputs(ns), self.owned)
        return ns


def _inputs(ns: argparse.Namespace) -> list[Path]:
    return [
        Path(v)
        for k, v in vars(ns).items()
        if k not in ("out", "params", "overrides") and isinstance(v, (str, Path)) and v
        and k not in ID_FLAGS
    ]  # fmt: skip


def parser(description: str, owned: frozenset[str] | None = None) -> argparse.ArgumentParser:
    """An argument parser with the flags every stage takes.

    Args:
        owned: the entry names of ``--out`` that the stage replaces, when it keeps the others.
    """
    p = _Parser(description=description)
    p.owned = owned
    p.add_argument(
        "--params", default="params.yaml", help="composed params file (default: params.yaml)"
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="replace an existing output even when it is not this stage's earlier output",
    )
    p.add_argument(
        "overrides", nargs="*", help="optional key=value overrides of params, e.g. labels.rho=0.3"
    )
    return p


def load_params(args: argparse.Namespace) -> DictConfig:
    """The params file of ``--params`` with the command line's ``key=value`` overrides applied."""
    return apply_overrides(read_params(args.params), args.overrides)


def run_main(fn: Callable[[list[str] | None], None], argv: list[str] | None = None) -> int:
    """Run a stage's main within its output policy and the error boundary (see module doc)."""
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    _arrow_system_memory()
    stage = fn.__module__.rpartition(".")[2] if fn.__module__ != "__main__" else _main_stage()
    with output_policy(stage):
        return error_boundary(lambda: fn(argv), f"stage {stage}")


def _arrow_system_memory() -> None:
    """Arrow allocates through the C library's malloc: its default pool (mimalloc or jemalloc)
    keeps what a table freed, so a stage that writes its tables a row group at a time still grew
    with the drive (labels: +46 MiB for a 300 s drive against +11 MiB; bench/bench_memory.py)."""
    import pyarrow as pa

    pa.set_memory_pool(pa.system_memory_pool())


def _main_stage() -> str:
    spec = getattr(sys.modules.get("__main__"), "__spec__", None)
    name = getattr(spec, "name", None) or Path(sys.argv[0]).stem
    return name.rpartition(".")[2]
