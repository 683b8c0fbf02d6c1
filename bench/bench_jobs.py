"""Speed of the simulate, clouds and labels stages with ``jobs=2`` against ``jobs=1``, in one run.

simulate: the stage's library call (``simulate_site``: world, drive, bag, truth, test set) of the
drive below with ``simulate.jobs`` = 1 and N (render threads); its bags, truth and test sets are
compared byte for byte too. World building (~10 s a site, one thread) is inside the timed runs.

Simulates a short arroyo drive (the default LiDARs and camera; ``--small-camera``: 160x99),
extracts it and imports its poses, then runs ``build_clouds`` and ``label_drive`` (the stages'
library calls, writing their outputs) with jobs=1 and jobs=N (default 2), best of ``--repeats``
each, and prints the ratio jobs=1 time / jobs=N time (target >= 1.7 on 2 cores). The outputs of
the two runs are compared byte for byte. Pool start-up (forkserver) is inside the timed runs.
On a machine shared with other work the ratio is contaminated: the machine line says the load.

    .venv/bin/python bench/bench_jobs.py [--seconds 8] [--jobs 2] [--repeats 2]
        [--stages simulate,clouds,labels]
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "src"), str(ROOT), str(Path(__file__).parent)]
os.environ.setdefault("TQDM_DISABLE", "1")

from _machine import describe  # noqa: E402
from bench_clouds import make_drive  # noqa: E402

from terrainrisk.terrain import cloud_build, labelling  # noqa: E402


def _files(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def _best(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--site", default="arroyo")
    ap.add_argument(
        "--small-camera",
        action="store_true",
        help="render 160x99 (bench_clouds.py's) instead of sensors.camera.model",
    )
    ap.add_argument("--stages", default="simulate,clouds,labels",
                    help="which to time (a long drive: clouds,labels; the drive is simulated once "
                         "either way)")  # fmt: skip
    args = ap.parse_args()
    stages = args.stages.split(",")
    print(describe())
    print(f"load average before: {os.getloadavg()[0]:.2f} (a shared machine inflates jobs=N)")
    with tempfile.TemporaryDirectory() as tmp:
        d = make_drive(
            Path(tmp) / "drive",
            args.site,
            args.seconds,
            camera=(160, 99) if args.small_camera else None,
        )
        params, bag = d["params"], d["bag_id"]
        ccfg, box, tfields = cloud_build.load_config(params, bag)
        lcfg, vehicle, hood = labelling.load_config(params, bag)
        from terrainrisk.core.config import apply_overrides
        from terrainrisk.sim.drive import simulate_site

        times = {}
        for jobs in (1, args.jobs) if "simulate" in stages else ():
            sim_params = apply_overrides(params, [f"simulate.jobs={jobs}"])
            out = Path(tmp) / f"simulate{jobs}"

            def run(out=out, sim_params=sim_params):
                shutil.rmtree(out, ignore_errors=True)
                simulate_site(sim_params, args.site, out / "drive.bag", out / "truth",
                              out / "testset")  # fmt: skip

            times[jobs] = _best(run, args.repeats)
        if "simulate" in stages:
            same = _files(Path(tmp) / "simulate1") == _files(Path(tmp) / f"simulate{args.jobs}")
            print(f"simulate: jobs=1 {times[1]:6.2f} s, jobs={args.jobs} {times[args.jobs]:6.2f} s"
                  f"  ratio {times[1] / times[args.jobs]:.2f}x  outputs identical: {same}"
                  f"  ({args.seconds:g} s drive)")  # fmt: skip
        outs = {}
        for stage in ("clouds", "labels"):  # labels reads the clouds: both run when it is asked for
            if stage not in stages and not (stage == "clouds" and "labels" in stages):
                continue
            times = {}
            for jobs in (1, args.jobs):
                out = Path(tmp) / f"{stage}{jobs}"
                if stage == "clouds":
                    ccfg.jobs = jobs

                    def run(out=out):
                        shutil.rmtree(out, ignore_errors=True)
                        cloud_build.build_clouds(ccfg, box, d["extracted"], d["poses"], out,
                                                 tfields)  # fmt: skip
                else:
                    lcfg.jobs = jobs

                    def run(out=out):
                        shutil.rmtree(out, ignore_errors=True)
                        labelling.label_drive(lcfg, vehicle, hood, d["extracted"], d["poses"],
                                              outs["clouds"], out)  # fmt: skip

                times[jobs] = _best(run, args.repeats)
                outs.setdefault(stage, out)
            same = _files(Path(tmp) / f"{stage}1") == _files(Path(tmp) / f"{stage}{args.jobs}")
            frames = len(list((Path(tmp) / f"{stage}1").glob("*/*")))
            print(f"{stage:6s}: jobs=1 {times[1]:6.2f} s, jobs={args.jobs} {times[args.jobs]:6.2f} s"
                  f"  ratio {times[1] / times[args.jobs]:.2f}x (target >= 1.7x)  "
                  f"outputs identical: {same}  ({args.seconds:g} s drive, {frames} files)")  # fmt: skip
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
