"""Typed params sections: load a section of ``params.yaml`` into a dataclass and validate it.

Every stage owns one dataclass schema per params section. ``load_section`` merges the section
into ``OmegaConf.structured(schema)`` so that an unknown key or a wrong type is an error that
names the key, instead of a silent default.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TypeVar

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from terrainrisk.core.errors import ConfigError

T = TypeVar("T")


def read_params(path: str | Path = "params.yaml") -> DictConfig:
    """Read the composed params file (never composes ``conf/``: that is ``make params``)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(
            f"params file {path} not found; expected the composed params.yaml (run `make params`)"
        )
    try:
        cfg = OmegaConf.load(path)
    except Exception as exc:  # yaml errors carry the line
        raise ConfigError(f"params file {path} is not valid YAML: {exc}") from exc
    if not isinstance(cfg, DictConfig):
        raise ConfigError(f"params file {path} must hold a mapping at top level")
    check_params_ids(cfg, str(path))
    return cfg


ID_PATTERN = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_-]*")
"""Ids (bags, sites, test sets, adaptation pairs, model variants): letters, digits, ``_`` and
``-`` (not first). They become folder names and words of dvc.yaml's shell commands."""


def check_id(value: object, where: str) -> str:
    """``value`` if it is a safe id, else a ConfigError naming ``where``."""
    if not isinstance(value, str) or len(value) > 128 or not ID_PATTERN.fullmatch(value):
        raise ConfigError(
            f"{where}: {str(value)[:80]!r} is not a valid id; expected letters, digits, '_' and "
            "'-' (not first), e.g. arroyo_train"
        )
    return value


def _keys(cfg: DictConfig, key: str) -> list:
    node = OmegaConf.select(cfg, key, default=None)
    if isinstance(node, DictConfig):
        return list(node.keys())
    return []


def check_params_ids(cfg: DictConfig, source: str = "params") -> None:
    """Every id of the params (keys of the id sections, and the ids they refer to) is safe.

    Raises:
        ConfigError: naming the key, e.g. ``params 'dataset.bags' key '../evil'``.
    """
    for section in ("sites", "model", "dataset.bags", "dataset.testsets", "dataset.truth",
                    "dataset.adaptation"):  # fmt: skip
        for k in _keys(cfg, section):
            check_id(k, f"{source}: key of '{section}'")
    sites = OmegaConf.select(cfg, "dataset.train_sites", default=None)
    if sites is not None and not OmegaConf.is_dict(sites):
        for i, s in enumerate(sites if OmegaConf.is_list(sites) else [sites]):
            check_id(s, f"{source}: 'dataset.train_sites[{i}]'")
    for bag in _keys(cfg, "dataset.bags"):
        site = OmegaConf.select(cfg, f"dataset.bags.{bag}.site", default=None)
        if site is not None:
            check_id(site, f"{source}: 'dataset.bags.{bag}.site'")
    for section, fields in (("dataset.truth", ("site",)), ("dataset.testsets", ("site",)),
                            ("dataset.adaptation", ("source", "target", "testset"))):  # fmt: skip
        for k in _keys(cfg, section):
            for f in fields:
                v = OmegaConf.select(cfg, f"{section}.{k}.{f}", default=None)
                if v is not None:
                    check_id(v, f"{source}: '{section}.{k}.{f}'")
    for section in ("dataset.bags", "dataset.truth", "dataset.testsets"):
        for k in _keys(cfg, section):
            p = OmegaConf.select(cfg, f"{section}.{k}.path", default=None)
            if isinstance(p, str) and any(c in p for c in "'\"`$\n\r\0"):
                raise ConfigError(
                    f"{source}: '{section}.{k}.path' {p[:80]!r} holds a quote, '$', '`' or a line "
                    "break; expected a plain path (it is a word of dvc.yaml's commands)"
                )
    variant = OmegaConf.select(cfg, "adapt.variant", default=None)
    if variant is not None:
        check_id(variant, f"{source}: 'adapt.variant'")


def select(cfg: DictConfig, key: str) -> Any:
    """Return ``cfg[key]`` for a dotted key, or raise a ConfigError naming the key."""
    value = OmegaConf.select(cfg, key, throw_on_missing=False, default=_MISSING)
    if value is _MISSING:
        parent, _, _ = key.rpartition(".")
        known = OmegaConf.select(cfg, parent) if parent else cfg
        options = sorted(known.keys()) if isinstance(known, DictConfig) else []
        raise ConfigError(
            f"params key '{key}' not found; known keys here: {', '.join(map(str, options)) or '(none)'}"
        )
    return value


_MISSING = object()


def apply_overrides(cfg: DictConfig, overrides: Sequence[str]) -> DictConfig:
    """Apply ``key=value`` overrides (dotlist syntax, values parsed as YAML) to a copy of ``cfg``."""
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"override '{item}' must have the form key=value")
    try:
        return OmegaConf.merge(cfg, OmegaConf.from_dotlist(list(overrides)))
    except OmegaConfBaseException as exc:
        raise ConfigError(f"bad override: {exc}") from exc


def to_schema(section: Any, schema: type[T], name: str) -> T:
    """Validate a params section against a dataclass schema and return the typed object.

    Args:
        section: the section as loaded (DictConfig or plain dict).
        schema: a dataclass type; its fields are the only keys allowed.
        name: the section's dotted name, used in error messages.
    """
    base = OmegaConf.structured(schema)
    try:
        merged = OmegaConf.merge(base, section)
        obj = OmegaConf.to_object(merged)
    except OmegaConfBaseException as exc:
        key = getattr(exc, "full_key", None) or getattr(exc, "key", None) or "?"
        msg = str(exc).splitlines()[0]
        raise ConfigError(f"params '{name}.{key}': {msg}") from exc
    check_finite(obj, name)
    validate = getattr(obj, "validate", None)
    if callable(validate):
        validate()
    return obj  # type: ignore[return-value]


def check_finite(obj: Any, name: str) -> None:
    """Every float of a schema object (nested dataclasses, lists, dicts) is finite."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        for f in dataclasses.fields(obj):
            check_finite(getattr(obj, f.name), f"{name}.{f.name}")
    elif isinstance(obj, dict):
        for k, v in obj.items():
            check_finite(v, f"{name}.{k}")
    elif isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj):
            check_finite(v, f"{name}[{i}]")
    elif isinstance(obj, float) and not math.isfinite(obj):
        raise ConfigError(f"params '{name}': expected a finite number, found {obj!r}")


def check_range(name: str, value: float, lo: float | None = None, hi: float | None = None,
                lo_open: bool = False, hi_open: bool = False) -> None:  # fmt: skip
    """ConfigError naming ``name`` unless ``lo <= value <= hi`` (``<`` where open)."""
    ok = True
    if lo is not None:
        ok = ok and (value > lo if lo_open else value >= lo)
    if hi is not None:
        ok = ok and (value < hi if hi_open else value <= hi)
    if not ok:
        left = "(" if lo_open else "["
        right = ")" if hi_open else "]"
        lo_s = "-inf" if lo is None else f"{lo:g}"
        hi_s = "inf" if hi is None else f"{hi:g}"
        raise ConfigError(f"params '{name}': expected a value in {left}{lo_s}, {hi_s}{right}, "
                          f"found {value!r}")  # fmt: skip


def load_section(
    schema: type[T],
    key: str,
    params: str | Path | DictConfig = "params.yaml",
    overrides: Sequence[str] = (),
) -> T:
    """Load ``params[key]`` (after ``overrides``) as a validated ``schema`` object."""
    cfg = params if isinstance(params, DictConfig) else read_params(params)
    if overrides:
        cfg = apply_overrides(cfg, overrides)
    return to_schema(select(cfg, key), schema, key)
