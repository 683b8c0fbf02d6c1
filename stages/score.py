"""`score` stage: quality of clouds and labels against the simulator's truth (synthetic drives).

python -m stages.score --bag-id ID --truth data/truth/ID --extracted data/extracted/ID --poses data/poses/ID --clouds data/clouds/ID --labels data/labels/SITE/ID --out metrics/score/ID

Reads ``score``, ``clouds``, ``labels``, ``vehicle`` and ``sensors.camera.hood_polygon``; writes
``metrics.json`` (a DVC metric) into ``--out`` (see ``terrainrisk.terrain.truth_score``).
"""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

from stages._cli import load_params, parser, run_main
from terrainrisk.terrain.truth_score import load_config, score_drive

log = logging.getLogger("score")


def main(argv: list[str] | None = None) -> None:
    ap = parser(__doc__.splitlines()[0])
    ap.add_argument("--bag-id", required=True)
    for name in ("--truth", "--extracted", "--poses", "--clouds", "--labels", "--out"):
        ap.add_argument(name, required=True, type=Path)
    args = ap.parse_args(argv)
    setup = load_config(load_params(args), args.bag_id)
    metrics = score_drive(
        setup, args.truth, args.extracted, args.poses, args.clouds, args.labels, args.out
    )
    log.info("scores: %s", json.dumps({k: v for k, v in metrics.items() if k != "params"}))


if __name__ == "__main__":
    sys.exit(run_main(main))
