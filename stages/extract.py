"""Stage `extract`: one recorded bag -> camera frames, calibration, extrinsics and LiDAR scans.

    python -m stages.extract --bag-id <id> --out data/extracted/<id> [key=value ...]

Reads ``dataset.bags.<id>``, ``sensors`` (with the bag's ``overrides``) and ``extract``; writes
``frames.parquet``, ``images/``, ``camera.yaml``, ``transforms.yaml``, ``scans/<lidar>/`` and
``manifest.json`` atomically into ``--out`` (see ``terrainrisk.io.extraction``).
"""

from __future__ import annotations

import logging
import sys
import time
from pathlib import Path

from stages._cli import load_params, parser, run_main
from terrainrisk.io.extraction import extract_bag, load_config

log = logging.getLogger("extract")


def main(argv: list[str] | None = None) -> None:
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--bag-id", required=True, help="id of the bag in dataset.bags")
    p.add_argument(
        "--out", required=True, type=Path, help="output folder, e.g. data/extracted/<id>"
    )
    args = p.parse_args(argv)
    cfg, entry, sensors = load_config(load_params(args), args.bag_id)
    t_start = time.perf_counter()
    manifest = extract_bag(cfg, entry, sensors, args.out, args.bag_id)
    frames = manifest["frames"]
    log.info(
        "wrote %s: %d of %d frames, %s scans, in %.1f s",
        args.out,
        frames["selected"],
        frames["available"],
        {k: v["scans"] for k, v in manifest["scans"].items()},
        time.perf_counter() - t_start,
    )


if __name__ == "__main__":
    sys.exit(run_main(main))
