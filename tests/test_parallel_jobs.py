"""``clouds.jobs``, ``labels.jobs`` and ``score.jobs``: a process pool over frames whose outputs are
byte-identical to ``jobs=1``, errors that read the same, and keys that DVC does not track.

The stages run on a tiny simulated drive (tests/simtiny.py), once with jobs=1 and once with
jobs=2; every file they write is compared byte for byte.
"""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from simtiny import ROOT, run_stage, tiny_drive, tiny_params

from stages import clouds, labels, score
from stages._cli import run_main
from terrainrisk.core import pool
from terrainrisk.core.camera import CameraModel
from terrainrisk.core.errors import ConfigError, InputError
from terrainrisk.terrain import cloud_build
from terrainrisk.terrain.clouds import ScanCache

BAG = "arroyo_train"


@pytest.fixture(scope="module")
def drive(tmp_path_factory) -> dict[str, Path]:
    return tiny_drive(tmp_path_factory.mktemp("jobs"), BAG)


def _run(drive: dict[str, Path], out: Path, jobs: int) -> Path:
    p = ("--params", drive["params"], "--bag-id", BAG)
    ex = ("--extracted", drive["extracted"], "--poses", drive["poses"])
    run_stage(clouds.main, *p, *ex, "--out", out / "clouds", f"clouds.jobs={jobs}")
    run_stage(labels.main, *p, *ex, "--clouds", out / "clouds", "--out", out / "labels",
              f"labels.jobs={jobs}")  # fmt: skip
    run_stage(score.main, *p, "--truth", drive["truth"], *ex, "--clouds", out / "clouds",
              "--labels", out / "labels", "--out", out / "score", f"score.jobs={jobs}")  # fmt: skip
    return out


@pytest.fixture(scope="module")
def runs(drive, tmp_path_factory) -> dict[int, Path]:
    base = tmp_path_factory.mktemp("runs")
    return {j: _run(drive, base / f"jobs{j}", j) for j in (1, 2)}


def _files(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


@pytest.mark.parametrize("stage", ["clouds", "labels", "score"])
def test_jobs_2_writes_the_bytes_of_jobs_1(runs, stage):
    one, two = _files(runs[1] / stage), _files(runs[2] / stage)
    assert len(one) > 1
    assert sorted(one) == sorted(two)
    differ = [name for name in one if one[name] != two[name]]
    assert not differ, f"{stage}: {differ} differ between jobs=1 and jobs=2"
    assert not [n for n in one if ".scans" in n or ".tmp-" in n]  # no spill left behind


def test_chain_refinement_with_jobs_2_writes_the_bytes_of_jobs_1(drive, runs, tmp_path):
    """``refine_poses: chain``: the links are computed first, spread over the workers, and each
    chunk of frames is handed those it reads; the poses, and so every file, are those of one
    process computing them all."""
    p = ("--params", drive["params"], "--bag-id", BAG)
    ex = ("--extracted", drive["extracted"], "--poses", drive["poses"])
    outs = {}
    for jobs in (1, 2):
        outs[jobs] = tmp_path / f"labels{jobs}"
        run_stage(labels.main, *p, *ex, "--clouds", runs[1] / "clouds", "--out", outs[jobs],
                  f"labels.jobs={jobs}", "labels.refine_poses=chain")  # fmt: skip
    one, two = _files(outs[1]), _files(outs[2])
    assert "refine.parquet" in one and sorted(one) == sorted(two)
    assert not [name for name in one if one[name] != two[name]]
    refine = pd.read_parquet(outs[1] / "refine.parquet")
    assert len(refine) and refine["accepted"].any()


def test_jobs_is_not_recorded_in_the_outputs(runs):
    for rel in ("clouds/meta.json", "labels/meta.json", "score/metrics.json"):
        assert '"jobs"' not in (runs[2] / rel).read_text(), rel


def test_scan_passes_match_the_sequential_scan_cache(drive, runs):
    """The parallel scan passes give each frame the cloud, and scans.parquet the rows (in their
    order, no-pose scans included), of one ScanCache visiting the frames in order."""
    params = tiny_params()
    cfg, box, tfs_ = cloud_build.load_config(params, BAG)
    tfs, lidar_ids, scans = cloud_build.open_scans(drive["extracted"], tfs_)
    from terrainrisk.io.poses import PoseInterpolator

    poses = PoseInterpolator.from_parquet(
        drive["poses"] / "poses.parquet", max_gap_ns=int(cfg.max_pose_gap_s * 1e9)
    )
    T_bl = {lid: tfs["lidars"][lid]["T_base_frame"] for lid in lidar_ids}
    cache = ScanCache(scans, T_bl, poses, cfg, box)
    camera = CameraModel.load(drive["extracted"] / "camera.yaml")
    stamps = np.sort(pd.read_parquet(drive["extracted"] / "frames.parquet")["stamp_ns"].to_numpy())
    T, ok = poses.interpolate(stamps, return_valid=True)
    T_base_cam = tfs["camera"]["T_base_frame"]
    for stamp, T_ob, good in zip(stamps, T, ok, strict=True):
        fc = cloud_build.camera_frame_cloud(
            cache, int(stamp), lidar_ids, camera, T_ob @ T_base_cam if good else None, cfg
        )
        with np.load(runs[2] / "clouds" / "frames" / f"{stamp}.npz") as z:
            for key in ("xyz", "cls", "lidar", "src"):
                np.testing.assert_array_equal(z[key], getattr(fc, key))
    got = pd.read_parquet(runs[2] / "clouds" / "scans.parquet")
    pd.testing.assert_frame_equal(got, pd.DataFrame(cache.stats))
    assert (~got["pose_ok"]).any()  # the tiny drive has scans without a pose: order tested


def test_spilled_scans_are_read_once_while_in_the_window(tmp_path, monkeypatch):
    """A worker's frames overlap: a scan is read from the spill once until the window leaves it
    (evict_before), then read again if asked; a scan without a pose (no spill file) is None."""
    from terrainrisk.terrain.clouds import CloudParams

    job = cloud_build.ScanJob(tmp_path, ["a", "b"], None, {}, None, CloudParams(), None, tmp_path)
    for i in range(3):
        np.save(tmp_path / f"x1_{i}.npy", np.full((2, 3), i, np.float32))
        np.save(tmp_path / f"s1_{i}.npy", np.zeros(2, np.uint8))
    loads = []
    real_load = np.load
    monkeypatch.setattr(
        cloud_build.np, "load", lambda f, *a, **k: loads.append(f) or real_load(f, *a, **k)
    )
    spilled = cloud_build.SpilledScans(
        job, {"a": np.zeros(0, np.int64), "b": np.array([0, 10, 20, 30])}
    )
    first = spilled.get("b", 1)
    assert spilled.get("b", 1) is first and len(loads) == 2  # points and sources, once
    np.testing.assert_array_equal(first.xyz, np.full((2, 3), 1, np.float32))
    assert spilled.get("b", 3) is None and spilled.get("b", 3) is None
    spilled.get("b", 2)
    assert len(loads) == 4
    spilled.evict_before(15)  # scan 1 (stamp 10) left the window, scan 2 (20) did not
    spilled.get("b", 2)
    assert len(loads) == 4
    again = spilled.get("b", 1)
    assert again is not first and len(loads) == 6
    np.testing.assert_array_equal(again.xyz, first.xyz)


def test_a_worker_error_reads_as_with_jobs_1_and_leaves_no_output(drive, runs, tmp_path, capsys):
    extracted = tmp_path / "extracted"
    shutil.copytree(drive["extracted"], extracted)
    frames = pd.read_parquet(extracted / "frames.parquet").sort_values("stamp_ns")
    (extracted / frames["file"].iloc[len(frames) // 2]).write_bytes(b"not an image")
    errors = []
    for jobs in (1, 2):
        out = tmp_path / f"labels{jobs}"
        argv = ["--params", str(drive["params"]), "--bag-id", BAG, "--extracted", str(extracted),
                "--poses", str(drive["poses"]), "--clouds", str(runs[1] / "clouds"), "--out",
                str(out), f"labels.jobs={jobs}"]  # fmt: skip
        assert run_main(labels.main, argv) == 2
        errors.append(
            [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("error:")]
        )
        assert not out.exists()
        assert not [p.name for p in tmp_path.iterdir() if ".tmp-" in p.name]
    assert errors[0] == errors[1] and len(errors[0]) == 1
    assert "not a readable image" in errors[0][0]


def _fail_at(chunk: range) -> list[int]:
    for k in chunk:
        if k in (5, 17):
            raise InputError(f"frame {k} is corrupt")
    return list(chunk)


def test_pool_returns_in_task_order_and_raises_the_first_failure():
    for jobs in (1, 2):
        with pool.Pool(jobs, {}, [__name__]) as px:
            assert pool.flatten(px.map(_square_chunk, pool.chunks(20, jobs), None)) == [
                k * k for k in range(20)
            ]
        with pytest.raises(InputError, match="frame 5 is corrupt"):
            pool.run_chunks(jobs, {}, _fail_at, 20, None)


def _square_chunk(chunk: range) -> list[int]:
    return [k * k for k in chunk]


def _pid_chunk(chunk: range) -> list[tuple[int, int]]:
    time.sleep(0.01)
    return [(k, os.getpid()) for k in chunk]


def test_pool_works_here_while_the_workers_start():
    """Until a worker answers, the calling process takes the last tasks itself (the submission
    that starts the first worker waits for the fork server, ~1 s on 2 cores); order is kept."""
    with pool.Pool(2, {}, [__name__]) as px:
        out = pool.flatten(px.map(_pid_chunk, pool.chunks(40, 2), None))
    assert [k for k, _ in out] == list(range(40))
    assert dict(out)[39] == os.getpid()  # the last chunk: taken before any worker could answer


def test_pool_leaves_later_maps_to_the_workers():
    """Once the workers are up, this process takes no task of a later map: it would be one
    process more than the cores the workers already use."""
    with pool.Pool(2, {}, [__name__]) as px:
        px.map(_pid_chunk, pool.chunks(40, 2), None)
        out = pool.flatten(px.map(_pid_chunk, pool.chunks(40, 2), None))
    assert [k for k, _ in out] == list(range(40))
    assert os.getpid() not in {pid for _, pid in out}


def _open3d_threads_chunk(chunk: range) -> list[tuple[int, int]]:
    import open3d as o3d

    time.sleep(0.05)
    return [(os.getpid(), o3d.utility.get_max_threads()) for _ in chunk]


def test_pool_holds_open3d_to_one_thread_per_process():
    """Open3D runs on oneTBB, which no thread environment variable reaches: a preloaded Open3D
    runs one thread in every worker and in this process while it takes tasks, and this
    process's own limit comes back afterwards."""
    o3d = pytest.importorskip("open3d")
    before = o3d.utility.get_max_threads()
    with pool.Pool(2, {}, [__name__, "open3d"]) as px:
        out = pool.flatten(px.map(_open3d_threads_chunk, pool.chunks(40, 2), None))
    assert {n for _, n in out} == {1}
    assert len({pid for pid, _ in out}) >= 2  # workers and this process both ran tasks
    assert o3d.utility.get_max_threads() == before


def test_jobs_default_is_the_usable_cores():
    assert pool.resolve_jobs(0) == pool.resolve_jobs(None) == len(os.sched_getaffinity(0))
    assert pool.resolve_jobs(3) == 3
    with pytest.raises(ConfigError, match="clouds.jobs"):
        pool.resolve_jobs(-1, "clouds.jobs")
    assert pool.chunks(10, 1) == [range(10)]
    parts = pool.chunks(10, 2)
    assert [k for r in parts for k in r] == list(range(10)) and len(parts) > 2


def test_dvc_tracks_every_key_of_the_sections_but_jobs():
    """Changing *.jobs must not re-run a stage: dvc.yaml lists the keys of simulate, clouds,
    labels and score explicitly, jobs left out; a key added to a section must be added there
    too."""
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    stages = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    reads = {"simulate": ["simulate"], "clouds": ["clouds"], "labels": ["labels"],
             "score": ["clouds", "labels", "score"]}  # fmt: skip
    for stage, sections in reads.items():
        tracked = stages[stage]["do"]["params"]
        for section in sections:
            assert "jobs" in params[section]
            assert section not in tracked, f"{stage}: the whole '{section}' section is tracked"
            assert f"{section}.jobs" not in tracked
            want = {f"{section}.{k}" for k in params[section] if k != "jobs"}
            have = {k for k in tracked if k.startswith(f"{section}.")}
            assert have == want, f"{stage}: {sorted(want ^ have)}"
