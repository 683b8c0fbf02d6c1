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
from simtiny import run_stage, tiny_drive

from stages import clouds, labels, score
from stages._cli import run_main
from terrainrisk.io.scans import ScanStore
from terrainrisk.terrain.cloud_build import load_kept

BAG = "arroyo_train"


@pytest.fixture(scope="module")
def drive(tmp_path_factory) -> dict[str, Path]:
    return tiny_drive(tmp_path_factory.mktemp("stages"), BAG, ("clouds", "labels", "score"))


@pytest.fixture(scope="module")
def clouds_out(drive) -> Path:
    run_stage(clouds.main, "--params", drive["params"], "--bag-id", BAG, "--extracted",
              drive["extracted"], "--poses", drive["poses"], "--out", drive["clouds"])  # fmt: skip
    return drive["clouds"]


@pytest.fixture(scope="module")
def labels_out(drive, clouds_out) -> Path:
    run_stage(labels.main, "--params", drive["params"], "--bag-id", BAG, "--extracted",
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
    for lid in meta["lidars"]:  # the streamed keep flags agree with the per-scan counts
        n = ScanStore.open(drive["extracted"] / "scans" / lid).n_points
        flags = load_kept(clouds_out / "kept", lid, n)
        assert not (flags["kept"] & ~flags["pre_dust"]).any()
        rows = scans[(scans["lidar"] == lid) & scans["pose_ok"]]
        assert flags["kept"].sum() == rows["dust"].sum() > 0
        assert flags["pre_dust"].sum() == rows["body"].sum()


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
    # keys added after the paper's labels are recorded only when on (the default labels stay
    # byte-for-byte what they were)
    for key in ("horizon_m", "min_speed_mps", "speed_window_s"):
        conf.pop(key)
    conf.pop("jobs")  # how many workers: never recorded, the outputs do not depend on it
    if conf["refine_poses"] == "none":  # the pose refinement's keys: recorded only when it is on
        for key in [k for k in conf if k == "refine_poses" or k.startswith(("icp_", "chain_"))]:
            conf.pop(key)
    assert ("refine" in meta) == (conf.get("refine_poses", "none") != "none")
    assert meta["params"] == conf and meta["frames"] == len(table)
    assert "slow" not in meta["flags"]


def _stop_for_a_second(poses_dir: Path, out: Path) -> float:
    """The drive's poses with the vehicle standing from 1 s to 2 s (then driving on as before,
    one second late); returns the first pose's time (s)."""
    from terrainrisk.io.poses import PoseInterpolator

    df = pd.read_parquet(poses_dir / "poses.parquet")
    t = df["stamp_ns"].to_numpy(np.int64)
    rel = (t - t[0]) / 1e9
    warped = np.where(rel < 1.0, rel, np.where(rel < 2.0, 1.0, rel - 1.0))
    T = PoseInterpolator.from_parquet(poses_dir).interpolate(
        t[0] + np.round(warped * 1e9).astype(np.int64)
    )
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(T[:, :3, :3]).as_quat()
    out.mkdir()
    pd.DataFrame({"stamp_ns": t, "px": T[:, 0, 3], "py": T[:, 1, 3], "pz": T[:, 2, 3],
                  "qx": q[:, 0], "qy": q[:, 1], "qz": q[:, 2], "qw": q[:, 3]}).to_parquet(
        out / "poses.parquet", index=False)  # fmt: skip
    return t[0] / 1e9


def test_labels_distance_horizon_and_min_speed_on_a_drive_that_stops(drive, clouds_out, tmp_path):
    t0 = _stop_for_a_second(drive["poses"], tmp_path / "poses")
    from terrainrisk.io.poses import PoseInterpolator
    from terrainrisk.terrain.labels import path_length

    start = int(round(t0 * 1e9))
    T = PoseInterpolator.from_parquet(drive["poses"]).interpolate(start + np.arange(101) * 10**7)
    one_second = float(path_length(T)[-1])
    params = OmegaConf.load(drive["params"])
    params.labels.horizon_s = None
    params.labels.horizon_m = one_second  # as far as the vehicle drove in its first second
    params.labels.min_speed_mps = 1.0
    params.labels.speed_window_s = 0.3
    params.labels.min_horizon_s = 0.5
    OmegaConf.save(params, tmp_path / "params.yaml")
    out = tmp_path / "labels"
    run_stage(labels.main, "--params", tmp_path / "params.yaml", "--bag-id", BAG, "--extracted",
              drive["extracted"], "--poses", tmp_path / "poses", "--clouds", clouds_out,
              "--out", out)  # fmt: skip
    table = pd.read_parquet(out / "frames.parquet")
    rel = table["stamp_ns"].to_numpy(np.int64) / 1e9 - t0
    slow = table["flags"].str.contains("slow").to_numpy()
    # standing (the 0.3 s ahead of the frame all within the stop): skipped, no mask
    assert slow[(rel >= 1.0) & (rel <= 1.65)].all()
    assert (table.loc[slow, "mask_file"] == "").all() and not table.loc[slow, "usable"].any()
    assert not slow[(rel < 0.9) | (rel >= 2.0)].any()
    # before the stop: a second of driving ahead takes two seconds (one standing)
    before = (rel > 0.05) & (rel < 0.9)
    assert before.any()
    assert np.allclose(table.loc[before, "horizon_s"], 2.0, atol=0.25), table[before]
    assert table.loc[before, "usable"].all()
    meta = json.loads((out / "meta.json").read_text())
    assert meta["flags"]["slow"] == int(slow.sum()) > 0
    assert meta["params"]["horizon_m"] == pytest.approx(one_second)
    assert meta["params"]["horizon_s"] is None and meta["params"]["min_speed_mps"] == 1.0


def test_score_stage_scores_against_the_truth(drive, labels_out):
    out = drive["score"]
    run_stage(score.main, "--params", drive["params"], "--bag-id", BAG, "--truth", drive["truth"],
              "--extracted", drive["extracted"], "--poses", drive["poses"], "--clouds", drive["clouds"],
              "--labels", labels_out, "--out", out)  # fmt: skip
    m = json.loads((out / "metrics.json").read_text())
    assert set(m) == {"clouds", "labels", "labels_true_poses", "params"}
    for group in ("labels", "labels_true_poses"):
        assert 0.5 < m[group]["mask_iou"] <= 1.0, m[group]
    assert 0.0 <= m["clouds"]["dust_removed"] <= 1.0
    assert 0.0 <= m["clouds"]["obstacle_precision"] <= 1.0
    assert m["clouds"]["registration_median_m_true_poses"] < 0.1


@pytest.mark.parametrize("occlusion", ["combined", "spherical"])
def test_true_pose_relabelling_reads_the_scans_the_occlusion_test_needs(
    drive, labels_out, tmp_path, monkeypatch, occlusion
):
    # the score stage re-labels every frame with the true poses; the LiDAR occlusion tests must
    # get the scans' range images there too (without them combined is a coarser test, and the
    # labels_true_poses group measured that test instead of the labels stage's)
    from terrainrisk.terrain import truth_score

    seen = []
    real = truth_score.label_frame

    def spy(*args, **kwargs):
        seen.append(args[9] if len(args) > 9 else kwargs.get("lidar_images"))
        return real(*args, **kwargs)

    monkeypatch.setattr(truth_score, "label_frame", spy)
    run_stage(score.main, "--params", drive["params"], "--bag-id", BAG, "--truth", drive["truth"],
              "--extracted", drive["extracted"], "--poses", drive["poses"], "--clouds", drive["clouds"],
              "--labels", labels_out, "--out", tmp_path / "s", "score.jobs=1",
              f"labels.occlusion={occlusion}")  # fmt: skip
    assert seen
    if occlusion == "combined":
        assert all(isinstance(images, list) for images in seen)
    else:
        assert all(images is None for images in seen)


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


def test_contacts_table_written_in_row_groups_reads_back_whole(tmp_path, monkeypatch):
    """contacts.parquet is written a row group per few frames (flat memory): the table read
    back is the one the frames' blocks make, in frame order, with the wheel names."""
    import pyarrow.parquet as pq

    from terrainrisk.terrain import labelling

    rng = np.random.default_rng(0)
    wheels = np.array(["front_left", "front_right", "rear_left", "rear_right"])

    def block(stamp, n):
        return {"stamp_ns": np.full(n, stamp, np.int64), "k": np.arange(n, dtype=np.int16),
                "wheel": rng.integers(0, 4, n).astype(np.int16), "side": (np.arange(n) % 2).astype(np.int8),
                "u": rng.random(n), "v": rng.random(n), "z_cam": rng.random(n),
                "in_view": rng.random(n) < 0.9, "occluded": rng.random(n) < 0.1,
                "evidence": rng.random(n) < 0.5}  # fmt: skip

    rows = [block(1000 + s, int(n)) for s, n in enumerate(rng.integers(4, 40, 11))]
    monkeypatch.setattr(labelling, "CONTACT_FRAMES_PER_GROUP", 3)
    labelling._write_contacts(tmp_path / "c.parquet", rows, wheels)
    assert pq.ParquetFile(tmp_path / "c.parquet").metadata.num_row_groups == 4
    got = pd.read_parquet(tmp_path / "c.parquet")
    want = pd.DataFrame(
        {c: np.concatenate([r[c] for r in rows]) for c in labelling.CONTACT_COLUMNS}
    )
    want["wheel"] = wheels[want["wheel"]]
    assert list(got.columns) == labelling.CONTACT_COLUMNS
    pd.testing.assert_frame_equal(got, want, check_dtype=False)
    assert (got["wheel"].isin(wheels)).all() and got["k"].dtype == np.int16
    labelling._write_contacts(tmp_path / "e.parquet", [], wheels)  # no labelled frame
    assert list(pd.read_parquet(tmp_path / "e.parquet").columns) == labelling.CONTACT_COLUMNS
