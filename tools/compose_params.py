"""Compose conf/ into params.yaml exactly as `dvc exp run` does (DVC's own compose_and_dump).

Usage: python tools/compose_params.py [--check] [hydra overrides...]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from dvc.utils.hydra import compose_and_dump

ROOT = Path(__file__).resolve().parent.parent


def compose(output: Path, overrides: list[str]) -> None:
    compose_and_dump(
        output, str(ROOT / "conf"), None, "config", str(ROOT / ".dvc" / "hydra_plugins"), overrides
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument(
        "--check", action="store_true", help="only check that params.yaml is up to date"
    )
    ap.add_argument("overrides", nargs="*")
    args = ap.parse_args()
    target = ROOT / "params.yaml"
    if not args.check:
        compose(target, args.overrides)
        print(f"wrote {target.relative_to(ROOT)}")
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        fresh = Path(tmp) / "params.yaml"
        compose(fresh, args.overrides)
        if not target.is_file() or fresh.read_text() != target.read_text():
            print(
                "params.yaml differs from conf/; regenerate it with `make params`", file=sys.stderr
            )
            return 1
    print("params.yaml is up to date with conf/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
