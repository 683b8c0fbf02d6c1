"""Compose conf/ into params.yaml exactly as `dvc exp run` does (DVC's own compose_and_dump).

Usage: python tools/compose_params.py [--check] [--force] [hydra overrides...]

params.yaml is also the place to try a change by hand (edit a value, `dvc repro` re-runs the
stages that read it). So that a recompose never silently discards such an edit, every write
records the sha256 of what it wrote in params.yaml.sha256. A params.yaml whose hash differs from
that record and whose content differs from conf/'s composition holds hand edits: writing refuses,
listing the keys that differ, unless --force; --check exits 3 for hand edits and 1 for a stale
compose (conf/ changed since the last write).

Before params.yaml is written, the composition is checked: an override whose top-level section is
not one of conf/'s (``label.rho=0.99`` for ``labels.rho``) is refused, and so is an id (a key of
dataset.bags, sites, model, ...) that is not a safe identifier (see terrainrisk.core.config). Every
expected failure (a YAML error in conf/, an unknown key, a bad id) is one line on stderr and exit
status 2; params.yaml is then left as it was.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import sys
import tempfile
from pathlib import Path

from terrainrisk.core.boundary import error_boundary
from terrainrisk.core.errors import ConfigError

ROOT = Path(__file__).resolve().parent.parent


def known_sections(conf: Path) -> set[str]:
    """The top-level sections conf/ composes: its config groups and config.yaml's own keys."""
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


RECORD = "params.yaml.sha256"
STALE, HAND_EDITED = 1, 3  # --check exit statuses


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _flatten(doc, prefix: str = "") -> dict[str, object]:
    if isinstance(doc, dict):
        out: dict[str, object] = {}
        for k, v in doc.items():
            out.update(_flatten(v, f"{prefix}{k}."))
        return out if out or not prefix else {prefix[:-1]: {}}
    return {prefix[:-1]: doc}


def differing_keys(edited: Path, composed: Path) -> list[str]:
    """Dotted keys whose values differ between two params files, as 'key: edited (conf/: x)'."""
    import yaml

    a = _flatten(yaml.safe_load(edited.read_text()) or {})
    b = _flatten(yaml.safe_load(composed.read_text()) or {})
    missing = "(absent)"
    return [
        f"{k}: {a.get(k, missing)} (conf/ gives {b.get(k, missing)})"
        for k in sorted(set(a) | set(b))
        if a.get(k, missing) != b.get(k, missing)
    ]


def hand_edited(target: Path, record: Path) -> bool:
    """True when params.yaml is not what the last compose wrote (its recorded hash)."""
    if not target.is_file():
        return False
    if not record.is_file():  # a checkout from before the record existed: nothing to compare
        return False
    return record.read_text().split()[0] != _sha256(target)


def _run(args: argparse.Namespace) -> int:
    target, record = ROOT / "params.yaml", ROOT / RECORD
    with tempfile.TemporaryDirectory(dir=ROOT, prefix=".params.yaml.tmp-") as tmp:
        fresh = Path(tmp) / "params.yaml"
        compose(fresh, args.overrides)
        same = target.is_file() and fresh.read_bytes() == target.read_bytes()
        edited = not same and hand_edited(target, record)
        if args.check:
            if same:
                print("params.yaml is up to date with conf/")
                return 0
            if edited:
                keys = differing_keys(target, fresh)
                print(
                    f"params.yaml has hand edits not in conf/ ({len(keys)} key(s): "
                    f"{'; '.join(keys[:10])}); `dvc repro` uses them; to keep them, move them "
                    "into conf/ and run `make params`",
                    file=sys.stderr,
                )
                return HAND_EDITED
            print(
                "params.yaml differs from conf/; regenerate it with `make params`", file=sys.stderr
            )
            return STALE
        if edited and not args.force:
            keys = differing_keys(target, fresh)
            raise ConfigError(
                f"params.yaml has hand edits that recomposing conf/ would discard ({len(keys)} "
                f"key(s): {'; '.join(keys[:10])}); move them into conf/ (or pass them as "
                "overrides), or discard them with `make params FORCE=1`"
            )
        os.replace(fresh, target)
        record.write_text(f"{_sha256(target)}  params.yaml\n")
        print(f"wrote {target.relative_to(ROOT)}")
        return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument(
        "--check", action="store_true", help="only check that params.yaml is up to date"
    )
    ap.add_argument(
        "--force", action="store_true", help="overwrite params.yaml even if it has hand edits"
    )
    ap.add_argument("overrides", nargs="*")
    args = ap.parse_args(argv)
    result: list[int] = []
    rc = error_boundary(lambda: result.append(_run(args)), "tools/compose_params.py")
    return rc if rc != 0 else result[0]


if __name__ == "__main__":
    sys.exit(main())
