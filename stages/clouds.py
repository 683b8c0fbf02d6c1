"""`clouds` stage: a filtered, segmented 3D terrain model per selected camera frame.

python -m stages.clouds --bag-id ID --extracted data/extracted/ID --poses data/poses/ID --out data/clouds/ID

Reads ``clouds``, ``vehicle.body_box`` and ``sensors.lidars.<id>.time_field``; writes ``frames/<stamp_ns>.npz``, ``summary.parquet``,
``scans.parquet``, ``kept/<lidar>_{pre_dust,kept}.npy`` and ``meta.json`` into ``--out`` (see
``terrainrisk.terrain.cloud_build``).
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path

from stages._cli import load_params, parser, run_main
from terrainrisk.terrain.cloud_build import build_clouds, load_config

log = logging.getLogger("clouds")


def main(argv: list[str] | None = None) -> None:
    ap = parser(__doc__.splitlines()[0])
    ap.add_argument("--bag-id", required=True)
    ap.add_argument("--extracted", required=True, type=Path)
    ap.add_argument("--poses", required=True, type=Path)
    ap.add_argument("--out", required=True, type=Path)
    args = ap.parse_args(argv)
    cfg, body_box, time_fields = load_config(load_params(args), args.bag_id)
    meta = build_clouds(cfg, body_box, args.extracted, args.poses, args.out, time_fields)
    log.info(
        "wrote %d frame clouds to %s (%d of %d scans processed, each once)",
        meta["frames"],
        args.out,
        meta["scans_processed"],
        meta["scans_total"],
    )


if __name__ == "__main__":
    sys.exit(run_main(main))
