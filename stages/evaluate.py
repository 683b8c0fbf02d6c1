"""Stage `evaluate`: score a trained model on a labelled test set (metrics, ROC, figures).

    python -m stages.evaluate --model models/<site>/<variant>/model.pt --testset-id <id> --out eval/<site>_<variant>__<id>

Reads params sections ``dataset.testsets.<id>`` and ``evaluate``; writes ``<out>/metrics.json``,
``<out>/roc.csv`` (fpr, tpr, threshold) and ``<out>/figures/``, all at once. Every further seed
of the model (``seeds/seed_<s>/model.pt`` beside it) is scored too: ``metrics.json`` ``seeds``.
"""

from __future__ import annotations

import sys
from pathlib import Path

from stages._cli import parser, run_main
from terrainrisk.core.config import load_section, read_params
from terrainrisk.eval.model_evaluation import EvaluateConfig, TestsetConfig, evaluate_model_file


def main(argv: list[str] | None = None) -> None:
    p = parser(__doc__.splitlines()[0])
    p.add_argument(
        "--model", required=True, type=Path, help="model file (models/<site>/<variant>/model.pt)"
    )
    p.add_argument("--testset-id", required=True, help="key of dataset.testsets")
    p.add_argument(
        "--out", required=True, type=Path, help="output folder (eval/<site>_<variant>__<id>)"
    )
    args = p.parse_args(argv)
    params = read_params(args.params)
    cfg = load_section(EvaluateConfig, "evaluate", params, args.overrides)
    ts_cfg = load_section(
        TestsetConfig, f"dataset.testsets.{args.testset_id}", params, args.overrides
    )
    evaluate_model_file(cfg, ts_cfg, args.testset_id, args.model, args.out)


if __name__ == "__main__":
    sys.exit(run_main(main))
