"""Throughput of the `extract` stage against a bare rosbags read and against `cp`, same bag.

    .venv/bin/python bench/bench_extract.py [--seconds 10] [--sizes 480x297,960x594] [--bag X.bag]

Without ``--bag`` it writes a simulator-style ROS1 bag per image size (textured JPEG camera at
10 Hz, CameraInfo, /tf_static, three VLP-32C-sized PointCloud2 topics at 10 Hz, odometry) into a
temporary folder. The bare loop reads and deserialises exactly the messages the stage reads
(camera, camera info, LiDARs, /tf_static); `cp` copies the bag to the same disk (neither is synced
to disk, and each reads the bag from the file cache, as the stage does in a pipeline). The stage
runs twice per repeat, with ``extract.scans: reference`` (the default: the scans stay in the bag,
``scans/<lidar>/`` is an index into it; the stage still reads x, y, z of every point once, to count
the valid ones) and with ``extract.scans: copy`` (x, y, z and the point time copied out, 16 of the
simulator's 22 bytes per point, each point written once). All are timed in the same run. Prints,
per mode, the bag MB/s, the ratios extract / cp and extract / bare read, and the bytes extract
wrote per bag byte (scans, and images and tables).
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]  # stages/ and the tiny-bag writer of the tests

from omegaconf import OmegaConf  # noqa: E402
from tinybags import DriveSpec, params_for, write_drive  # noqa: E402

from terrainrisk.core.config import read_params  # noqa: E402
from terrainrisk.io.bags import open_bag  # noqa: E402
from terrainrisk.io.extraction import extract_bag, load_config  # noqa: E402


def bare_read(bag_path, sensors) -> tuple[float, int, int]:
    """Seconds, payload bytes and camera frames of a bare read + deserialise loop."""
    topics = {sensors.camera.image_topic, sensors.camera.info_topic, sensors.tf_static_topic}
    topics |= {ls.topic for ls in sensors.lidars.values()}
    t0 = time.perf_counter()
    nbytes = frames = 0
    with open_bag(bag_path) as bag:
        conns = [c for c in bag.reader.connections if c.topic in topics]
        for conn, _, raw in bag.reader.messages(connections=conns):
            bag.reader.deserialize(raw, conn.msgtype)
            nbytes += len(raw)
            frames += conn.topic == sensors.camera.image_topic
    return time.perf_counter() - t0, nbytes, frames


def _tree_bytes(folder: Path) -> int:
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())


def bench_one(bag_path: Path, work: Path, repeats: int) -> None:
    size = bag_path.stat().st_size / 1e6
    best = {
        "bare": float("inf"),
        "cp": float("inf"),
        "reference": float("inf"),
        "copy": float("inf"),
    }
    written, scans = {}, {}
    for r in range(repeats):
        for mode in ("reference", "copy"):
            params = read_params(
                params_for(str(bag_path), work, extra={"extract": {"scans": mode}})
            )
            cfg, entry, sensors = load_config(params, "tiny")
            if mode == "reference":
                sec, nbytes, frames = bare_read(bag_path, sensors)
                best["bare"] = min(best["bare"], sec)
                t0 = time.perf_counter()
                shutil.copyfile(bag_path, work / "copy.bag")
                best["cp"] = min(best["cp"], time.perf_counter() - t0)
                (work / "copy.bag").unlink()
            out = work / f"out_{mode}{r}"
            t0 = time.perf_counter()
            m = extract_bag(cfg, entry, sensors, out, "tiny")
            best[mode] = min(best[mode], time.perf_counter() - t0)
            modes = {v["mode"] for v in m["scans"].values()}
            if modes != {mode}:
                raise SystemExit(f"extract.scans={mode} kept the scans as {modes}")
            written[mode] = _tree_bytes(out)
            scans[mode] = _tree_bytes(out / "scans")
            shutil.rmtree(out)
    mb = nbytes / 1e6
    print(f"  bag {bag_path.name}: {size:.1f} MB on disk, {mb:.1f} MB payload read, {frames} camera frames, "
          f"{m['frames']['selected']} selected ({OmegaConf.to_yaml(OmegaConf.create(m['frames']['selection'])).split()[1]})")  # fmt: skip
    print(
        f"  bare rosbags read+deserialise : {best['bare']:6.3f} s  {size / best['bare']:7.1f} MB/s"
    )
    print(f"  cp of the bag, same disk      : {best['cp']:6.3f} s  {size / best['cp']:7.1f} MB/s")
    for mode in ("reference", "copy"):
        sec = best[mode]
        print(f"  extract, scans: {mode:<9}    : {sec:6.3f} s  {size / sec:7.1f} MB/s  "
              f"{frames / sec:7.1f} frames/s  stage / cp {best['cp'] / sec:.2f} (goal >= 0.5)  "
              f"stage / bare {best['bare'] / sec:.2f}  bytes written per bag byte "
              f"{written[mode] / 1e6 / size:.4f} (scans {scans[mode] / 1e6 / size:.4f}, images and "
              f"tables {(written[mode] - scans[mode]) / 1e6 / size:.4f})")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="length of the generated drive")
    ap.add_argument("--sizes", default="480x297,960x594", help="image sizes of the generated bags")
    ap.add_argument(
        "--points", type=int, default=14400, help="points per LiDAR scan (VLP-32C: 32 x 450)"
    )
    ap.add_argument("--bag", type=Path, help="benchmark this ROS1 bag instead (simulator layout)")
    ap.add_argument("--repeats", type=int, default=2, help="best of n runs")
    args = ap.parse_args()
    print(f"machine: {platform.platform()}, {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"python {platform.python_version()}")  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if args.bag:
            bench_one(args.bag.resolve(), tmp, args.repeats)
            return
        for size in args.sizes.split(","):
            w, h = (int(v) for v in size.split("x"))
            bag = tmp / f"drive_{w}x{h}.bag"
            t0 = time.perf_counter()
            write_drive(
                bag,
                DriveSpec(
                    duration_s=args.seconds, width=w, height=h, points=args.points, noise=True
                ),
            )
            print(
                f"image {w}x{h}, {args.seconds:.0f} s drive (bag written in {time.perf_counter() - t0:.1f} s):"
            )
            bench_one(bag, tmp, args.repeats)


if __name__ == "__main__":
    main()
