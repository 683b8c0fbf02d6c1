"""The typed params sections: unknown keys, wrong types and bad overrides are errors naming the key."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest
from omegaconf import OmegaConf

from terrainrisk.core.config import apply_overrides, load_section, select
from terrainrisk.core.errors import ConfigError


@dataclass
class Inner:
    rho: float = 0.35
    """occlusion ratio"""


@dataclass
class Section:
    steps: int = 3
    """number of steps"""
    inner: Inner = field(default_factory=Inner)
    """nested"""

    def validate(self):
        if self.steps <= 0:
            raise ConfigError("params 'sec.steps' must be positive")


def _cfg(**sec):
    return OmegaConf.create({"sec": sec})


def test_loads_and_types():
    obj = load_section(Section, "sec", _cfg(steps=5, inner={"rho": 0.2}))
    assert isinstance(obj, Section) and obj.steps == 5 and obj.inner.rho == pytest.approx(0.2)


def test_unknown_key_names_it():
    with pytest.raises(ConfigError, match="stepz"):
        load_section(Section, "sec", _cfg(stepz=5))


def test_wrong_type_names_key():
    with pytest.raises(ConfigError, match="steps"):
        load_section(Section, "sec", _cfg(steps="many"))


def test_validate_called():
    with pytest.raises(ConfigError, match="positive"):
        load_section(Section, "sec", _cfg(steps=0))


def test_missing_section_lists_known():
    with pytest.raises(ConfigError, match="known keys here: sec"):
        select(_cfg(), "other")


def test_overrides():
    cfg = apply_overrides(_cfg(steps=1), ["sec.steps=7", "sec.inner.rho=0.5"])
    assert load_section(Section, "sec", cfg).steps == 7
    with pytest.raises(ConfigError, match="key=value"):
        apply_overrides(_cfg(), ["nonsense"])
