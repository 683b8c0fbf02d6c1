"""What the benches that read a pipeline clone share (``bench_adapt_relevance.py``,
``light_adapt_figure.py``): the clone's folders as arguments, and its params sections."""

from __future__ import annotations

import argparse
from pathlib import Path

from terrainrisk.core.config import load_section, read_params


def add_clone_args(ap: argparse.ArgumentParser) -> None:
    """--data (the clone), and --labels / --testsets where those lie elsewhere."""
    ap.add_argument(
        "--data", type=Path, required=True, help="pipeline clone (params.yaml, models/)"
    )
    ap.add_argument(
        "--labels", type=Path, help="folder of labels/<site> (default: --data/data/labels)"
    )
    ap.add_argument("--testsets", type=Path,
                    help="folder of test sets (default: --data/data/testsets)")  # fmt: skip


def clone_folders(a: argparse.Namespace) -> tuple[Path, Path]:
    """(labels folder, test sets folder) of ``add_clone_args``'s arguments."""
    return a.labels or a.data / "data/labels", a.testsets or a.data / "data/testsets"


def clone_sections(a: argparse.Namespace, *sections: tuple[type, str]) -> list:
    """The clone's params.yaml sections ``(schema, key)``, each validated by its schema."""
    params = read_params(a.data / "params.yaml")
    return [load_section(schema, key, params) for schema, key in sections]
