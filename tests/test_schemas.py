"""conf/ is the only source of default values: every default a params schema carries is the value
that conf/ composes for that key (params.yaml, which test_params_sync keeps equal to conf/).

A schema may leave a field without default (then conf/ must give it), and a key that conf/ does not
spell must default to null. Entries of mappings (``sensors.lidars.<id>``, ``sites.<site>``,
``dataset.bags.<id>``) have no defaults to compare: their schemas carry none.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from omegaconf import OmegaConf

from terrainrisk.core.config import read_params, to_schema
from terrainrisk.core.sensors import LidarSensor, SensorsConfig
from terrainrisk.core.vehicle import VehicleConfig
from terrainrisk.eval.adaptation import AdaptConfig
from terrainrisk.eval.model_evaluation import EvaluateConfig
from terrainrisk.eval.report import ReportConfig
from terrainrisk.io.bags import BagEntry
from terrainrisk.io.extraction import ExtractConfig
from terrainrisk.io.pose_import import PosesConfig
from terrainrisk.learn.training import TrainConfig
from terrainrisk.sim.config import SimulateConfig, SiteConfig
from terrainrisk.terrain.cloud_build import CloudsConfig
from terrainrisk.terrain.labelling import LabelsConfig
from terrainrisk.terrain.truth_score import ScoreConfig

ROOT = Path(__file__).resolve().parent.parent
PARAMS = read_params(ROOT / "params.yaml")

# params section -> its one schema
SECTIONS = {
    "train": TrainConfig,
    "evaluate": EvaluateConfig,
    "adapt": AdaptConfig,
    "report": ReportConfig,
    "sensors": SensorsConfig,
    "vehicle": VehicleConfig,
    "simulate": SimulateConfig,
    "extract": ExtractConfig,
    "poses": PosesConfig,
    "clouds": CloudsConfig,
    "labels": LabelsConfig,
    "score": ScoreConfig,
}
# schemas of mapping entries: no defaults at all
ENTRIES = {"sites": SiteConfig, "dataset.bags": BagEntry, "sensors.lidars": LidarSensor}

_ABSENT = object()


def _defaults(schema) -> dict:
    """The schema's defaults as a plain tree (MISSING fields left out)."""
    return OmegaConf.to_container(OmegaConf.structured(schema), throw_on_missing=False)


def _disagreements(default, conf, key: str) -> list[str]:
    if isinstance(default, dict):
        if not default:  # an empty mapping (lidars, objects, ...): entries come from conf/
            return []
        out = []
        for k, v in default.items():
            sub = conf.get(k, _ABSENT) if isinstance(conf, dict) else _ABSENT
            out += _disagreements(v, sub, f"{key}.{k}")
        return out
    if default == "???":  # no default: conf/ gives it
        return []
    if conf is _ABSENT:
        return [] if default is None else [f"{key}: default {default!r}, conf/ lacks the key"]
    if default != conf:
        return [f"{key}: default {default!r}, conf/ {conf!r}"]
    return []


@pytest.mark.parametrize("section", sorted(SECTIONS))
def test_schema_defaults_equal_conf(section: str) -> None:
    conf = OmegaConf.to_container(OmegaConf.select(PARAMS, section), resolve=True)
    bad = _disagreements(_defaults(SECTIONS[section]), conf, section)
    assert not bad, "schema defaults that disagree with conf/:\n" + "\n".join(bad)


@pytest.mark.parametrize("section", sorted(SECTIONS))
def test_conf_section_loads_into_its_schema(section: str) -> None:
    to_schema(OmegaConf.select(PARAMS, section), SECTIONS[section], section)


@pytest.mark.parametrize("key", sorted(ENTRIES))
def test_entry_schemas_have_no_value_defaults(key: str) -> None:
    """Mapping entries take every value from conf/ (null = "not given" is the only default)."""
    defaults = _defaults(ENTRIES[key])
    bad = [
        k
        for k, v in defaults.items()
        if v != "???" and v is not None and not (isinstance(v, dict) and _all_missing(v))
    ]
    assert not bad, f"{ENTRIES[key].__name__} has defaults for {bad}"


def _all_missing(tree: dict) -> bool:
    return all(_all_missing(v) if isinstance(v, dict) else v == "???" for v in tree.values())


def _composed_site(preset: str) -> dict:
    """conf/site/<preset>.yaml as `-S '+site@sites.<name>=<preset>'` composes it (a preset may
    extend another through its defaults list)."""
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(str(ROOT / "conf"), version_base=None):
        cfg = compose("config", overrides=[f"+site@sites.preset_under_test={preset}"])
    return OmegaConf.to_container(cfg.sites.preset_under_test, resolve=True)


@pytest.mark.parametrize("preset", sorted(p.stem for p in (ROOT / "conf/site").glob("*.yaml")))
def test_every_site_preset_loads_and_validates(preset: str) -> None:
    """Each conf/site preset (the held-out ones too, which the default run does not compose) is a
    complete SiteConfig that the simulate stage accepts."""
    site = to_schema(OmegaConf.create(_composed_site(preset)), SiteConfig, preset)
    site.validate(f"sites.{preset}")


@pytest.mark.parametrize(
    ("base_name", "variant"),
    [("arroyo", "arroyo_dusk"), ("arroyo", "arroyo_overcast"), ("mojave", "mojave_dusk"),
     ("taiga", "taiga_sun")],
)  # fmt: skip
def test_light_variants_are_their_sites_world_in_other_light(base_name: str, variant: str) -> None:
    """The other-light presets keep every key of their site but the light (the same places: the
    same seed, terrain, objects and palette), and do change the sun."""
    base, other = _composed_site(base_name), _composed_site(variant)
    assert set(other) == set(base)
    assert {k for k in base if base[k] != other[k]} <= {"sun", "look"}
    assert other["sun"] != base["sun"]
