"""Compose conf/ into params.yaml exactly as `dvc exp run` does (DVC's own compose_and_dump).

Usage: python tools/compose_params.py [--check] [hydra overrides...]

Before params.yaml is written, the composition is checked: an override whose top-level section is
not one of conf/'s (``label.rho=0.99`` for ``labels.rho``) is refused, and so is an id (a key of
dataset.bags, sites, model, ...) that is not a safe identifier (see terrainrisk.core.config). Every
expected failure (a YAML error in conf/, an unknown key, a bad id) is one line on stderr and exit
status 2; params.yaml is then left as it was.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

from terrainrisk.core.boundary import error_boundary
from terrainrisk.core.errors import ConfigError

ROOT = Path(__file__).resolve().parent.parent


def known_sections(conf: Path) -> set[str]:
    """The top-level sections conf/ composes: its config groups and config.yaml's own keys."""
    import yaml

    names = {d.name for d in conf.iterdir() if d.is_dir() and not d.name.startswith((".", "_"))}
    doc = _load_yaml(conf / "config.yaml")
    for key in doc:
        if key != "defaults":
            names.add(str(key))
    for entry in doc.get("defaults", []) or []:
        if isinstance(entry, dict):
            for k in entry:
                group, _, package = str(k).partition("@")
                names.add((package or group).split(".")[0].split("/")[0])
    del yaml
    return names


def _load_yaml(path: Path) -> dict:
    import yaml

    try:
        doc = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {' '.join(str(exc).split())}") from exc
    if not isinstance(doc, dict):
        raise ConfigError(f"{path}: expected a mapping at top level")
    return doc


def check_overrides(overrides: list[str], conf: Path) -> None:
    """Every override names a known top-level section (or config group)."""
    known = known_sections(conf)
    for item in overrides:
        key = item.split("=", 1)[0].lstrip("+~")
        if not key:
            raise ConfigError(f"override {item!r}: expected key=value")
        top = key.split("@")[0].split(".")[0].split("/")[0]
        if top not in known:
            raise ConfigError(
                f"override {item!r}: unknown top-level section '{top}'; expected one of "
                f"{', '.join(sorted(known))}"
            )


def _check_yaml_files(conf: Path) -> None:
    for path in sorted(conf.rglob("*.yaml")):
        _load_yaml(path) if path.name == "config.yaml" else _parse_any(path)


def _parse_any(path: Path) -> None:
    import yaml

    try:
        yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{path}:{mark.line + 1}" if mark is not None else str(path)
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"{where}: not valid YAML ({problem})") from exc


def compose(output: Path, overrides: list[str]) -> None:
    """Compose conf/ with ``overrides`` into ``output``, checked (ConfigError on any failure)."""
    from dvc.utils.hydra import compose_and_dump
    from omegaconf import OmegaConf

    from terrainrisk.core.config import check_params_ids

    conf = ROOT / "conf"
    _check_yaml_files(conf)
    check_overrides(overrides, conf)
    try:
        compose_and_dump(
            output, str(conf), None, "config", str(ROOT / ".dvc" / "hydra_plugins"), overrides
        )
    except Exception as exc:  # hydra / omegaconf: an unknown key, a missing group option, ...
        text = " ".join(str(exc).split())
        cause = exc.__cause__
        if cause is not None:
            text += f" ({' '.join(str(cause).split())})"
        raise ConfigError(f"composing conf/ failed: {text}") from exc
    check_params_ids(OmegaConf.load(output), "composed params")


def _run(args: argparse.Namespace) -> int:
    target = ROOT / "params.yaml"
    with tempfile.TemporaryDirectory(dir=ROOT, prefix=".params.yaml.tmp-") as tmp:
        fresh = Path(tmp) / "params.yaml"
        compose(fresh, args.overrides)
        if not args.check:
            os.replace(fresh, target)
            print(f"wrote {target.relative_to(ROOT)}")
            return 0
        if not target.is_file() or fresh.read_text() != target.read_text():
            print(
                "params.yaml differs from conf/; regenerate it with `make params`", file=sys.stderr
            )
            return 1
    print("params.yaml is up to date with conf/")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument(
        "--check", action="store_true", help="only check that params.yaml is up to date"
    )
    ap.add_argument("overrides", nargs="*")
    args = ap.parse_args(argv)
    result: list[int] = []
    rc = error_boundary(lambda: result.append(_run(args)), "tools/compose_params.py")
    return rc if rc != 0 else result[0]


if __name__ == "__main__":
    sys.exit(main())
