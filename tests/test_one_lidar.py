"""One LiDAR, no hood: the `car` sensors preset (conf/sensors/car.yaml, conf/vehicle/car.yaml)
end to end through simulate, extract, poses, clouds and labels, run as the stages run."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
from omegaconf import OmegaConf
from simtiny import run_stage, simulate_to_poses, tiny_params

from stages import clouds, labels

ROOT = Path(__file__).resolve().parent.parent
BAG = "arroyo_train"


@pytest.fixture(scope="module")
def car_drive(tmp_path_factory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("car")
    d = {k: tmp / k for k in ("truth", "testset", "extracted", "poses", "clouds", "labels")}
    d["bag"] = tmp / f"{BAG}.bag"
    params = tiny_params(
        f"dataset.bags.{BAG}.path={d['bag']}", f"dataset.truth.{BAG}.path={d['truth']}"
    )
    sensors = OmegaConf.load(ROOT / "conf" / "sensors" / "car.yaml")
    sensors.camera.model = params.sensors.camera.model  # the tiny image of simtiny
    sensors.lidar_model = params.sensors.lidar_model
    params.sensors = sensors
    params.vehicle = OmegaConf.load(ROOT / "conf" / "vehicle" / "car.yaml")
    simulate_to_poses(d, params, BAG)
    p = ("--params", d["params"])
    run_stage(clouds.main, *p, "--bag-id", BAG, "--extracted", d["extracted"], "--poses", d["poses"],
              "--out", d["clouds"])  # fmt: skip
    run_stage(labels.main, *p, "--bag-id", BAG, "--extracted", d["extracted"], "--poses", d["poses"],
              "--clouds", d["clouds"], "--out", d["labels"])  # fmt: skip
    return d


def test_one_lidar_no_hood_runs_end_to_end(car_drive):
    d = car_drive
    manifest = json.loads((d["extracted"] / "manifest.json").read_text())
    assert list(manifest["scans"]) == ["roof"]
    meta = json.loads((d["clouds"] / "meta.json").read_text())
    assert meta["lidars"] == ["roof"] and meta["scans_without_pose"] <= 1  # at the ends
    summary = pd.read_parquet(d["clouds"] / "summary.parquet")
    assert (summary["kept"] > 100).all()
    table = pd.read_parquet(d["labels"] / "frames.parquet")
    assert table["usable"].sum() >= len(table) // 2
    # no hood: the trajectory reaches the bottom rows, which the RZR's hood polygon cuts away
    bottom = 0
    for f in table.loc[table["usable"], "mask_file"]:
        m = cv2.imread(str(d["labels"] / f), cv2.IMREAD_UNCHANGED)
        bottom += int((m[int(0.93 * m.shape[0]) :] > 0).sum())
    assert bottom > 0
    contacts = pd.read_parquet(d["labels"] / "contacts.parquet")
    assert contacts.loc[contacts["in_view"], "occluded"].mean() < 0.5


def test_the_presets_compose_and_load():
    from terrainrisk.core.config import to_schema
    from terrainrisk.core.sensors import SensorsConfig
    from terrainrisk.core.vehicle import VehicleConfig

    s = to_schema(OmegaConf.load(ROOT / "conf/sensors/car.yaml"), SensorsConfig, "sensors")
    s.validate_renderable()
    assert list(s.lidars) == ["roof"] and s.camera.hood_polygon == []
    to_schema(OmegaConf.load(ROOT / "conf/vehicle/car.yaml"), VehicleConfig, "vehicle")
    assert np.isfinite(s.camera.model.hfov_deg)
