"""Typed params sections: load a section of ``params.yaml`` into a dataclass and validate it.

Every stage owns one dataclass schema per params section. ``load_section`` merges the section
into ``OmegaConf.structured(schema)`` so that an unknown key or a wrong type is an error that
names the key, instead of a silent default.
"""

from __future__ import annotations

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
    return cfg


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
    validate = getattr(obj, "validate", None)
    if callable(validate):
        validate()
    return obj  # type: ignore[return-value]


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
