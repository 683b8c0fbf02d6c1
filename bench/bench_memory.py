"""Peak memory and time of the extract, poses, clouds and labels stages against drive length.

    .venv/bin/python bench/bench_memory.py [--lengths 10,60,300] [--points 4000] [--jobs 1,2]

For each length it writes a tiny-bag drive (tests/tinybags.py: three LiDARs at 10 Hz with
``--points`` points per scan, a 160x99 textured JPEG camera at 10 Hz, odometry at 20 Hz) into a
temporary folder and runs each stage as ``dvc repro`` runs it (``python -m stages.<name>``, the
repository's params with the bag swapped in), one after the other. Each stage runs in its own
process; its peak memory is sampled every 50 ms as the sum of the resident set sizes of the
stage's process and all its descendants (the process pool's workers with ``jobs`` > 1). (The
kernel's ``ru_maxrss`` is no use here: a child keeps the peak of the parent it was forked from.)

The last column of the summary is the ratio of the longest drive's peak to the shortest's
(the issue's target: <= 1.2 for 300 s against 10 s). The drive's scan data grows with its length
(bag size printed); memory that does not is what the stages are built for: the scans are read one
window at a time (from the bag, or from ``scans/<lidar>/*.npy`` with ``extract.scans: copy``), and
the clouds' keep flags are streamed to disk.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT), str(ROOT / "tests"), str(Path(__file__).parent)]

import psutil  # noqa: E402
from _machine import describe  # noqa: E402
from tinybags import DriveSpec, params_for, write_drive  # noqa: E402

STAGES = ("extract", "poses", "clouds", "labels")


def _tree_rss(proc: psutil.Process) -> int:
    total = 0
    for p in [proc, *proc.children(recursive=True)]:
        with contextlib.suppress(psutil.NoSuchProcess, psutil.AccessDenied):
            total += p.memory_info().rss
    return total


def run_measured(cmd: list[str], env: dict) -> tuple[float, int]:
    """Seconds and the peak summed RSS of the process tree (bytes)."""
    t0 = time.perf_counter()
    child = subprocess.Popen(
        cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    proc = psutil.Process(child.pid)
    peak = [0]
    done = threading.Event()

    def sample() -> None:
        while not done.is_set():
            try:
                peak[0] = max(peak[0], _tree_rss(proc))
            except psutil.NoSuchProcess:
                return
            done.wait(0.05)

    th = threading.Thread(target=sample, daemon=True)
    th.start()
    _, status = os.waitpid(child.pid, 0)
    done.set()
    th.join()
    child.returncode = os.waitstatus_to_exitcode(status)
    err = child.stderr.read().decode(errors="replace")
    if child.returncode:
        raise SystemExit(f"{' '.join(cmd)} failed ({child.returncode}):\n{err[-3000:]}")
    return time.perf_counter() - t0, peak[0]


def stage_commands(params: Path, work: Path, jobs: int) -> dict[str, list[str]]:
    py = [sys.executable, "-m"]
    ex, po = (work.parent / d for d in ("extracted", "poses"))  # shared by the jobs runs
    cl, la = (work / d for d in ("clouds", "labels"))
    j = [f"clouds.jobs={jobs}", f"labels.jobs={jobs}"]
    common = ["--params", str(params), "--bag-id", "tiny"]
    return {
        "extract": [*py, "stages.extract", *common, "--out", str(ex)],
        "poses": [*py, "stages.poses", *common, "--extracted", str(ex), "--out", str(po)],
        "clouds": [*py, "stages.clouds", *common, "--extracted", str(ex), "--poses", str(po),
                   "--out", str(cl), *j],
        "labels": [*py, "stages.labels", *common, "--extracted", str(ex), "--poses", str(po),
                   "--clouds", str(cl), "--out", str(la), *j],
    }  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lengths", default="10,60,300", help="drive lengths in seconds")
    ap.add_argument("--points", type=int, default=4000, help="points per LiDAR scan (3 LiDARs)")
    ap.add_argument("--jobs", default="1,2", help="clouds.jobs / labels.jobs values to run")
    ap.add_argument("--tmp", type=Path, default=None, help="scratch folder (default: system temp)")
    args = ap.parse_args()
    lengths = [float(x) for x in args.lengths.split(",")]
    jobs_list = [int(x) for x in args.jobs.split(",")]
    print(describe())
    print(f"load average before: {os.getloadavg()[0]:.2f}")
    env = {**os.environ, "TQDM_DISABLE": "1", "PYTHONPATH": f"{ROOT / 'src'}:{ROOT}"}
    results: dict[tuple[int, str], dict[float, tuple]] = {}
    for length in lengths:
        with tempfile.TemporaryDirectory(dir=args.tmp, prefix="bench-memory-") as tmp:
            tmp = Path(tmp)
            spec = DriveSpec(
                duration_s=length, width=160, height=99, points=args.points, noise=True
            )
            t0 = time.perf_counter()
            bag = write_drive(tmp / "drive.bag", spec)
            size = bag.stat().st_size
            print(
                f"\n{length:.0f} s drive: bag {size / 1e6:.0f} MB, written in {time.perf_counter() - t0:.0f} s"
            )
            params = params_for(str(bag), tmp)
            for jobs in jobs_list:
                work = tmp / f"jobs{jobs}"
                work.mkdir()
                for stage, cmd in stage_commands(params, work, jobs).items():
                    if jobs != jobs_list[0] and stage in ("extract", "poses"):
                        continue  # no jobs key: measured once
                    sec, peak = run_measured(cmd, env)
                    results.setdefault((jobs, stage), {})[length] = (sec, peak)
                    print(
                        f"  jobs={jobs} {stage:8s} {sec:7.1f} s  peak RSS (tree) {peak / 2**20:7.0f} MiB"
                    )
                shutil.rmtree(work)
    print(f"\nload average after: {os.getloadavg()[0]:.2f}")
    lo, hi = min(lengths), max(lengths)
    print("\n| stage | jobs | " + " | ".join(f"{x:.0f} s: time, peak RSS" for x in lengths)
          + f" | peak {hi:.0f} s / {lo:.0f} s |")  # fmt: skip
    print("|---|---|" + "---|" * len(lengths) + "---|")
    for (jobs, stage), per in results.items():
        cells = [f"{per[x][0]:.1f} s, {per[x][1] / 2**20:.0f} MiB" for x in lengths]
        print(f"| {stage} | {jobs if stage in ('clouds', 'labels') else '-'} | " + " | ".join(cells)
              + f" | {per[hi][1] / per[lo][1]:.2f} |")  # fmt: skip


if __name__ == "__main__":
    main()
