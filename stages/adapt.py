"""Stage `adapt`: the site adaptation curve of one (source site -> new site) pair.

    python -m stages.adapt --pair arroyo_to_mojave --out eval/adaptation/arroyo_to_mojave

Reads ``dataset.adaptation.<pair>`` (source, target, testset), ``adapt``, ``model.<adapt.variant>``,
``train``, ``evaluate`` and ``dataset.testsets.<testset>``; adapts
``models/<source>/<variant>/model.pt`` with the first N seconds of ``data/labels/<target>`` and
writes ``curve.csv``, ``summary.csv``, ``curve.png`` and ``metrics.json`` (see
terrainrisk.eval.adaptation).
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path

from stages._cli import load_params, parser, run_main
from terrainrisk.core.config import select, to_schema
from terrainrisk.eval.adaptation import AdaptConfig, AdaptPair, adaptation_curve, write_curve
from terrainrisk.eval.model_evaluation import EvaluateConfig, TestsetConfig
from terrainrisk.learn.model import ModelConfig
from terrainrisk.learn.training import TrainConfig

log = logging.getLogger("stages.adapt")


def main(argv: list[str] | None = None) -> None:
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--pair", required=True, help="key of dataset.adaptation")
    p.add_argument("--out", required=True, type=Path, help="eval/adaptation/<pair>")
    p.add_argument(
        "--models", default="models", type=Path, help="folder of models/<site>/<variant>"
    )
    p.add_argument("--labels", default="data/labels", type=Path, help="folder of labels/<site>")
    args = p.parse_args(argv)
    params = load_params(args)
    pair = to_schema(select(params, f"dataset.adaptation.{args.pair}"), AdaptPair,
                     f"dataset.adaptation.{args.pair}")  # fmt: skip
    cfg = to_schema(select(params, "adapt"), AdaptConfig, "adapt")
    model_cfg = to_schema(select(params, f"model.{cfg.variant}"), ModelConfig,
                          f"model.{cfg.variant}")  # fmt: skip
    train_cfg = to_schema(select(params, "train"), TrainConfig, "train")
    ev = to_schema(select(params, "evaluate"), EvaluateConfig, "evaluate")
    ts = to_schema(select(params, f"dataset.testsets.{pair.testset}"), TestsetConfig,
                   f"dataset.testsets.{pair.testset}")  # fmt: skip
    source = args.models / pair.source / cfg.variant / "model.pt"
    curve = adaptation_curve(model_cfg, train_cfg, cfg, ev, ts, source, pair.target,
                             args.labels / pair.target)  # fmt: skip
    doc = write_curve(args.out, curve, args.pair, cfg.variant)
    for point in doc["points"]:
        log.info("%s: %5.1f s: AUROC %.3f +- %.3f", args.pair, point["seconds"],
                 point["auroc_mean"], point["auroc_std"])  # fmt: skip


if __name__ == "__main__":
    sys.exit(run_main(main))
