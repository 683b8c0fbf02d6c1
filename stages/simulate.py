"""Render a synthetic site's training drive into a ROS bag, with its ground truth and a test set.

Usage: python -m stages.simulate --site arroyo --bag data/raw/arroyo_train.bag \
    --truth data/truth/arroyo_train --testset data/testsets/arroyo [key=value ...]
"""

from __future__ import annotations

import sys
from pathlib import Path

from omegaconf import DictConfig

from stages._cli import parser, run_main
from terrainrisk.core.config import apply_overrides, read_params, to_schema
from terrainrisk.core.errors import ConfigError
from terrainrisk.core.sensors import SensorsConfig
from terrainrisk.core.vehicle import VehicleConfig
from terrainrisk.sim.config import SimulateConfig, SiteConfig
from terrainrisk.sim.drive import Simulation


def load(
    params: DictConfig, site: str
) -> tuple[SiteConfig, SimulateConfig, SensorsConfig, VehicleConfig]:
    """The typed sections the stage reads: ``sites.<site>``, ``simulate``, ``sensors``, ``vehicle``."""
    sites = params.get("sites") or {}
    if site not in sites:
        raise ConfigError(
            f"unknown site '{site}'; known sites (params 'sites'): {', '.join(sites) or '(none)'}"
        )
    for key in ("simulate", "sensors", "vehicle"):
        if key not in params:
            raise ConfigError(f"params section '{key}' is missing")
    site_cfg = to_schema(params.sites[site], SiteConfig, f"sites.{site}")
    site_cfg.validate(f"sites.{site}")
    sensors = to_schema(params.sensors, SensorsConfig, "sensors")
    sensors.validate_renderable()
    return (site_cfg, to_schema(params.simulate, SimulateConfig, "simulate"), sensors,
            to_schema(params.vehicle, VehicleConfig, "vehicle"))  # fmt: skip


def run(params: DictConfig, site: str, bag: Path, truth: Path, testset: Path) -> dict:
    """Simulate ``site`` and write the bag, the truth folder and the test set (all or nothing)."""
    site_cfg, sim, sensors, vehicle = load(params, site)
    return Simulation(site, site_cfg, sim, sensors, vehicle).run(
        Path(bag), Path(truth), Path(testset)
    )


def main(argv: list[str] | None = None) -> None:
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--site", required=True, help="site preset (a key of params 'sites')")
    p.add_argument("--bag", required=True, type=Path, help="output bag (ROS1 file or ROS2 folder)")
    p.add_argument("--truth", required=True, type=Path, help="output ground-truth folder")
    p.add_argument("--testset", required=True, type=Path, help="output test-set folder")
    args = p.parse_args(argv)
    params = read_params(args.params)
    if args.overrides:
        params = apply_overrides(params, args.overrides)
    run(params, args.site, args.bag, args.truth, args.testset)


if __name__ == "__main__":
    sys.exit(run_main(main))
