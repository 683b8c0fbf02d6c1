"""A tiny simulate configuration (small world, 3 s drive, small image) shared by the sim tests."""

from __future__ import annotations

from pathlib import Path

from omegaconf import DictConfig

from terrainrisk.core.config import apply_overrides, read_params

ROOT = Path(__file__).resolve().parent.parent

TINY = [
    "simulate.duration_s=3.0",
    "simulate.truth_horizon_s=1.5",
    "simulate.testset.frames=2",
    "simulate.contact_sheet_frames=2",
    "sensors.camera.model.width=160",
    "sensors.camera.model.height=99",
    "sensors.lidar_model.azimuth_resolution_deg=2.0",
]


def tiny_site(site: str = "arroyo") -> list[str]:
    return [
        f"sites.{site}.test_region_m=10",
        f"sites.{site}.world.width_m=60",
        f"sites.{site}.world.resolution_m=1.0",
        f"sites.{site}.world.texture_resolution_m=0.25",
        f"sites.{site}.world.start_margin_m=15",
    ]


def tiny_params(*extra: str, site: str = "arroyo") -> DictConfig:
    return apply_overrides(read_params(ROOT / "params.yaml"), [*TINY, *tiny_site(site), *extra])
