"""Stage `report`: gather every evaluation into the paper's Table I, ROC figures and the site
adaptation curves.

    python -m stages.report --eval eval --out reports

Reads params section ``report``; writes ``<out>/table1.md``, ``<out>/table1.csv``,
``<out>/adaptation.csv`` and ``<out>/figures/`` (ROC per training site, adaptation), each
atomically (terrainrisk.eval.report.write_report).
"""

from __future__ import annotations

import sys
from pathlib import Path

from stages._cli import parser, run_main
from terrainrisk.core.config import load_section
from terrainrisk.eval.report import ReportConfig, write_report


def main(argv: list[str] | None = None) -> None:
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--eval", required=True, type=Path, help="folder of evaluations (eval)")
    p.add_argument("--out", required=True, type=Path, help="output folder (reports)")
    args = p.parse_args(argv)
    cfg = load_section(ReportConfig, "report", args.params, args.overrides)
    write_report(cfg, args.eval, args.out)


if __name__ == "__main__":
    sys.exit(run_main(main))
