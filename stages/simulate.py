"""Render a synthetic site's training drive into a ROS bag, with its ground truth and a test set.

Usage: python -m stages.simulate --site arroyo --bag data/raw/arroyo_train.bag \
    --truth data/truth/arroyo_train --testset data/testsets/arroyo [key=value ...]

Reads ``sites.<site>``, ``simulate``, ``sensors`` and ``vehicle`` (see ``terrainrisk.sim``).
"""

from __future__ import annotations

import sys
from pathlib import Path

from stages._cli import load_params, parser, run_main
from terrainrisk.sim.drive import simulate_site


def main(argv: list[str] | None = None) -> None:
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--site", required=True, help="site preset (a key of params 'sites')")
    p.add_argument("--bag", required=True, type=Path, help="output bag (ROS1 file or ROS2 folder)")
    p.add_argument("--truth", required=True, type=Path, help="output ground-truth folder")
    p.add_argument("--testset", required=True, type=Path, help="output test-set folder")
    args = p.parse_args(argv)
    simulate_site(load_params(args), args.site, args.bag, args.truth, args.testset)


if __name__ == "__main__":
    sys.exit(run_main(main))
