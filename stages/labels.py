"""`labels` stage: self-supervised masks of where the vehicle will drive, in each image.

python -m stages.labels --bag-id ID --extracted data/extracted/ID --poses data/poses/ID --clouds data/clouds/ID --out data/labels/SITE/ID

Reads ``labels``, ``vehicle`` and ``sensors.camera.hood_polygon``; writes ``images/``, ``masks/``,
``overlays/``, ``frames.parquet``, ``contacts.parquet`` and ``meta.json`` into ``--out`` (see
``terrainrisk.terrain.labelling``).
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path

from stages._cli import load_params, parser, run_main
from terrainrisk.terrain.labelling import label_drive, lidar_time_fields, load_config

log = logging.getLogger("labels")


def main(argv: list[str] | None = None) -> None:
    ap = parser(__doc__.splitlines()[0])
    ap.add_argument("--bag-id", required=True)
    ap.add_argument("--extracted", required=True, type=Path)
    ap.add_argument("--poses", required=True, type=Path)
    ap.add_argument("--clouds", required=True, type=Path)
    ap.add_argument("--out", required=True, type=Path)
    args = ap.parse_args(argv)
    params = load_params(args)
    cfg, vehicle, hood = load_config(params, args.bag_id)
    meta = label_drive(cfg, vehicle, hood, args.extracted, args.poses, args.clouds, args.out,
                       lidar_time_fields(params, args.bag_id))  # fmt: skip
    log.info("wrote %d masks (%d usable) to %s; flags %s", meta["frames"], meta["usable"],
             args.out, meta["flags"])  # fmt: skip


if __name__ == "__main__":
    sys.exit(run_main(main))
