"""The clouds, labels and score stages as processes would run them (their ``main`` through
``run_main``), on a tiny simulated drive: outputs keep the contracts of README "Data layout".

The drive (3 s, small camera, sparse LiDARs) is simulated, extracted and its poses imported once
per module by the stages themselves; each stage then reads the previous one's folder.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
from omegaconf import OmegaConf
from simtiny import tiny_params

from stages import clouds, extract, labels, poses, score, simulate
from stages._cli import run_main

BAG = "arroyo_train"


def _run(main, *argv) -> None:
    assert run_main(main, [str(a) for a in argv]) == 0


@pytest.fixture(scope="module")
def drive(tmp_path_factory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("stages")
    d = {
        k: tmp / k for k in ("truth", "testset", "extracted", "poses", "clouds", "labels", "score")
    }
    d["bag"] = tmp / f"{BAG}.bag"
    params = tiny_params(
        f"dataset.bags.{BAG}.path={d['bag']}", f"dataset.truth.{BAG}.path={d['truth']}"
    )
    d["params"] = tmp / "params.yaml"
    OmegaConf.save(params, d["params"])
    p = ("--params", d["params"])
    _run(simulate.main, *p, "--site", "arroyo", "--bag", d["bag"], "--truth", d["truth"],
         "--testset", d["testset"])  # fmt: skip
    _run(extract.main, *p, "--bag-id", BAG, "--out", d["extracted"])
    _run(poses.main, *p, "--bag-id", BAG, "--extracted", d["extracted"], "--out", d["poses"])
    return d


@pytest.fixture(scope="module")
def clouds_out(drive) -> Path:
    _run(clouds.main, "--params", drive["params"], "--bag-id", BAG, "--extracted",
         drive["extracted"], "--poses", drive["poses"], "--out", drive["clouds"])  # fmt: skip
    return drive["clouds"]


@pytest.fixture(scope="module")
def labels_out(drive, clouds_out) -> Path:
    _run(labels.main, "--params", drive["params"], "--bag-id", BAG, "--extracted",
         drive["extracted"], "--poses", drive["poses"], "--clouds", clouds_out,
         "--out", drive["labels"])  # fmt: skip
    return drive["labels"]


def test_clouds_stage_writes_one_segmented_cloud_per_frame(drive, clouds_out):
    frames = pd.read_parquet(drive["extracted"] / "frames.parquet")
    summary = pd.read_parquet(clouds_out / "summary.parquet")
    assert sorted(summary["stamp_ns"]) == sorted(frames["stamp_ns"])
    for col in ("scans", "merged", "pre_crop", "voxel", "kept", "ground", "obstacle", "flags"):
        assert col in summary.columns, col
    meta = json.loads((clouds_out / "meta.json").read_text())
    assert meta["lidars"] == ["front", "left", "right"]
    assert meta["frames"] == len(frames) and meta["scans_processed"] <= meta["scans_total"]
    # the body box comes from vehicle.body_box, recorded beside remove_body
    assert meta["params"]["body_box_min"] == [-0.6, -0.85, 0.0]
    z = np.load(clouds_out / summary["file"].iloc[len(summary) // 2])
    assert z["xyz"].dtype == np.float32 and z["xyz"].shape[1] == 3 and len(z["xyz"]) > 100
    assert set(np.unique(z["cls"])) <= {0, 1} and set(np.unique(z["lidar"])) <= {0, 1, 2}
    assert len(z["src"]) == len(z["xyz"])
    scans = pd.read_parquet(clouds_out / "scans.parquet")
    assert {"lidar", "scan", "stamp_ns", "pose_ok", "raw", "dust"} <= set(scans.columns)
    for lid in meta["lidars"]:
        with np.load(clouds_out / "kept" / f"{lid}.npz") as k:
            assert int(k["n"]) > 0


def test_labels_stage_writes_masks_and_tables(drive, labels_out):
    table = pd.read_parquet(labels_out / "frames.parquet")
    assert list(table.columns) == [
        "stamp_ns", "image_file", "mask_file", "overlay_file", "mask_share", "usable", "flags",
        "horizon_s", "points_projected", "points_in_view", "points_occluded", "cloud_points",
    ]  # fmt: skip
    assert table["usable"].sum() >= len(table) // 2
    row = table[table["usable"]].iloc[0]
    mask = cv2.imread(str(labels_out / row["mask_file"]), cv2.IMREAD_UNCHANGED)
    assert mask.dtype == np.uint8 and set(np.unique(mask)) <= {0, 255} and (mask > 0).any()
    assert (labels_out / row["image_file"]).is_file() and (
        labels_out / row["overlay_file"]
    ).is_file()
    contacts = pd.read_parquet(labels_out / "contacts.parquet")
    assert list(contacts.columns) == [
        "stamp_ns", "k", "wheel", "side", "u", "v", "z_cam", "in_view", "occluded", "evidence"
    ]  # fmt: skip
    assert set(contacts["wheel"]) == {"front_left", "front_right"}
    meta = json.loads((labels_out / "meta.json").read_text())
    conf = OmegaConf.to_container(OmegaConf.load(drive["params"]).labels)
    assert meta["params"] == conf and meta["frames"] == len(table)


def test_score_stage_scores_against_the_truth(drive, labels_out):
    out = drive["score"]
    _run(score.main, "--params", drive["params"], "--bag-id", BAG, "--truth", drive["truth"],
         "--extracted", drive["extracted"], "--poses", drive["poses"], "--clouds", drive["clouds"],
         "--labels", labels_out, "--out", out)  # fmt: skip
    m = json.loads((out / "metrics.json").read_text())
    assert set(m) == {"clouds", "labels", "labels_true_poses", "params"}
    for group in ("labels", "labels_true_poses"):
        assert 0.5 < m[group]["mask_iou"] <= 1.0, m[group]
    assert 0.0 <= m["clouds"]["dust_removed"] <= 1.0
    assert 0.0 <= m["clouds"]["obstacle_precision"] <= 1.0
    assert m["clouds"]["registration_median_m_true_poses"] < 0.1


def test_stage_errors_are_one_line(drive, tmp_path, capsys):
    argv = ["--params", str(drive["params"]), "--bag-id", "nope", "--extracted",
            str(drive["extracted"]), "--poses", str(drive["poses"]), "--out", str(tmp_path / "c")]  # fmt: skip
    assert run_main(clouds.main, argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: bag id 'nope' is not configured") and BAG in err
    argv = ["--params", str(drive["params"]), "--bag-id", BAG, "--extracted",
            str(tmp_path / "missing"), "--poses", str(drive["poses"]), "--clouds",
            str(drive["clouds"]), "--out", str(tmp_path / "l")]  # fmt: skip
    assert run_main(labels.main, argv) == 2
    assert "missing not found" in capsys.readouterr().err
    assert not (tmp_path / "l").exists()
