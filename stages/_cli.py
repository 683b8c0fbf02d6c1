"""Shared command-line handling for the stages: common flags and one-line errors."""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Callable

from omegaconf import DictConfig

from terrainrisk.core.config import apply_overrides, read_params
from terrainrisk.core.errors import TerrainRiskError


def parser(description: str) -> argparse.ArgumentParser:
    """An argument parser with the flags every stage takes."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument(
        "--params", default="params.yaml", help="composed params file (default: params.yaml)"
    )
    p.add_argument(
        "overrides", nargs="*", help="optional key=value overrides of params, e.g. labels.rho=0.3"
    )
    return p


def load_params(args: argparse.Namespace) -> DictConfig:
    """The params file of ``--params`` with the command line's ``key=value`` overrides applied."""
    return apply_overrides(read_params(args.params), args.overrides)


def run_main(fn: Callable[[list[str] | None], None], argv: list[str] | None = None) -> int:
    """Run a stage's main; a TerrainRiskError becomes one line on stderr and exit status 2."""
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        fn(argv)
    except TerrainRiskError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0
