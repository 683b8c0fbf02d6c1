"""Stage `poses`: a pose source of one bag -> base_link poses in odom, with a report.

    python -m stages.poses --bag-id <id> --extracted data/extracted/<id> --out data/poses/<id>

Reads ``dataset.bags.<id>`` (its ``poses`` entry overrides the ``poses`` section), ``sensors`` and
``poses``; writes ``poses.parquet`` and ``report.json`` atomically into ``--out`` (see
``terrainrisk.io.pose_import``).
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path

from stages._cli import load_params, parser, run_main
from terrainrisk.io.pose_import import import_poses, load_config

log = logging.getLogger("poses")


def main(argv: list[str] | None = None) -> None:
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--bag-id", required=True, help="id of the bag in dataset.bags")
    p.add_argument(
        "--extracted", required=True, type=Path, help="the extract stage's folder of this bag"
    )
    p.add_argument("--out", required=True, type=Path, help="output folder, e.g. data/poses/<id>")
    args = p.parse_args(argv)
    cfg, entry, sensors = load_config(load_params(args), args.bag_id)
    report = import_poses(cfg, entry, sensors, args.extracted, args.out, args.bag_id)
    log.info("wrote %s: %d poses, %.1f Hz, %.1f s, %d gaps > %.2f s", args.out, report["count"],
             report["rate_hz"], report["duration_s"], report["gap_count"], cfg.gap_warn_s)  # fmt: skip


if __name__ == "__main__":
    sys.exit(run_main(main))
