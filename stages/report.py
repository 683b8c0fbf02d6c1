"""Stage `report`: gather every evaluation into the paper's Table I and ROC figures.

    python -m stages.report --eval eval --out reports

Reads params section ``report``; writes ``<out>/table1.md``, ``<out>/table1.csv`` and
``<out>/figures/roc_<trainset>.png``, each atomically.
"""

from __future__ import annotations

import logging
import sys
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from stages._cli import parser, run_main
from terrainrisk.core.atomic import atomic_dir, atomic_file
from terrainrisk.core.config import load_section
from terrainrisk.core.errors import ConfigError
from terrainrisk.eval.report import (
    adaptation_figure,
    adaptation_markdown,
    load_adaptation,
    load_evaluations,
    markdown,
    roc_figures,
    table,
)

log = logging.getLogger("stages.report")


@dataclass
class ReportConfig:
    """The ``report`` params section."""

    decimals: int = 1
    """Decimals of the percentages in table1.md (AUROC always gets 3)."""
    testsets: list[str] = field(default_factory=list)
    """Column order of the test sets; empty: sorted ids (others are appended sorted)."""
    figure_dpi: int = 120
    """Resolution of the ROC figures."""
    paper_reference: bool = True
    """Append the paper's Table I to table1.md for comparison."""

    def validate(self) -> None:
        if not 0 <= self.decimals <= 6:
            raise ConfigError(f"params 'report.decimals': expected 0..6, found {self.decimals}")
        if self.figure_dpi < 20:
            raise ConfigError(
                f"params 'report.figure_dpi': expected >= 20, found {self.figure_dpi}"
            )


def run(cfg: ReportConfig, eval_dir: Path, out: Path) -> None:
    """Read ``eval_dir/*/metrics.json``; write the tables and ROC figures under ``out``."""
    evals = load_evaluations(eval_dir)
    df, order = table(evals, cfg.testsets)
    md = markdown(df, order, decimals=cfg.decimals, paper=cfg.paper_reference)
    adapt = load_adaptation(eval_dir)
    if adapt is not None:
        md += (
            "\n## Site adaptation\n\nAUROC on the new site's test set (mean ± std over seeds) "
            "against the seconds of new-site driving whose labels adapted the model (0 s: the "
            "source model as it is); `adaptation.csv`, `figures/adaptation.png`.\n\n"
            + adaptation_markdown(adapt)
            + "\n"
        )
    out.mkdir(parents=True, exist_ok=True)
    with atomic_dir(out / "figures") as tmp:
        figs = roc_figures(evals, tmp, dpi=cfg.figure_dpi)
        if adapt is not None:
            adaptation_figure(adapt, tmp / "adaptation.png", dpi=cfg.figure_dpi)
    with atomic_file(out / "adaptation.csv", "w") as fh:
        (adapt if adapt is not None else pd.DataFrame(columns=["pair", "seconds"])).to_csv(
            fh, index=False, float_format="%.6g"
        )
    with atomic_file(out / "table1.csv", "w") as fh:
        df.to_csv(fh, index=False, float_format="%.6g")
    with atomic_file(out / "table1.md", "w") as fh:
        fh.write(md)
    log.info(
        "wrote %s/table1.md, table1.csv (%d models x %d test sets), %d ROC figures",
        out,
        len(df),
        len(order),
        len(figs),
    )


def main(argv: list[str] | None = None) -> None:
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--eval", required=True, type=Path, help="folder of evaluations (eval)")
    p.add_argument("--out", required=True, type=Path, help="output folder (reports)")
    args = p.parse_args(argv)
    cfg = load_section(ReportConfig, "report", args.params, args.overrides)
    run(cfg, args.eval, args.out)


if __name__ == "__main__":
    sys.exit(run_main(main))
