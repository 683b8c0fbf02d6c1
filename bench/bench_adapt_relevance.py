"""The site adaptation at several MAP relevances (``train.adapt_relevance``): AUROC and Ground % /
Vegetation % at the adapted model's own label-free threshold, per pair and seconds of new driving.

Runs the adapt stage's ``adaptation_curve`` in-process with every setting of a pipeline clone's
``params.yaml`` but the relevance, so the 16 row is what the stage writes (``reports/adaptation.csv``).
Changing ``train.adapt_relevance`` through ``dvc exp run`` would retrain every model of the run,
because the train stages depend on the whole ``train`` section; this measures the adapt stage only.

    .venv/bin/python bench/bench_adapt_relevance.py --data <pipeline clone: params.yaml, models/>
        --labels <folder of labels/<site>> --testsets <folder of test sets>
        --pairs mojave:mojave_dusk,arroyo:arroyo_dusk --relevance 16,1000,10000,100000
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "src"), str(Path(__file__).parent)]
os.environ.setdefault("TQDM_DISABLE", "1")

from _clone import add_clone_args, clone_folders, clone_sections  # noqa: E402
from _machine import describe  # noqa: E402

from terrainrisk.eval.adaptation import AdaptConfig, adaptation_curve, summarise  # noqa: E402
from terrainrisk.eval.model_evaluation import EvaluateConfig, TestsetConfig  # noqa: E402
from terrainrisk.learn.model import ModelConfig  # noqa: E402
from terrainrisk.learn.training import TrainConfig  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_clone_args(ap)
    ap.add_argument(
        "--pairs", required=True, help="source:target,... (the target's test set has its name)"
    )
    ap.add_argument("--relevance", default="16,1000,10000")
    ap.add_argument("--seconds", default="0,5,30")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--variant", default="density")
    a = ap.parse_args()
    labels, testsets = clone_folders(a)
    model_cfg, train_cfg, ev = clone_sections(
        a, (ModelConfig, f"model.{a.variant}"), (TrainConfig, "train"), (EvaluateConfig, "evaluate")
    )
    cfg = AdaptConfig(variant=a.variant, seconds=[float(s) for s in a.seconds.split(",")],
                      seeds=a.seeds)  # fmt: skip
    print(describe())
    print(f"\n{a.variant}, mean ± std over {a.seeds} seeds (0 s: the source model's first seed)\n")
    print(
        "| relevance | pair | seconds | AUROC | Ground % / Vegetation % at the label-free threshold |"
    )
    print("|---|---|---|---|---|")
    for rel in [float(r) for r in a.relevance.split(",")]:
        for pair in a.pairs.split(","):
            src, tgt = pair.split(":")
            curve = adaptation_curve(
                model_cfg, dataclasses.replace(train_cfg, adapt_relevance=rel), cfg, ev,
                TestsetConfig(path=str(testsets / tgt)), a.data / "models" / src / a.variant /
                "model.pt", tgt, labels / tgt,
            )  # fmt: skip
            for r in summarise(curve).itertuples():
                print(f"| {rel:g} | {src} → {tgt} | {r.seconds:g} | {r.auroc_mean:.3f} ± "
                      f"{r.auroc_std:.3f} | {r.lf_ground_pct_mean:.1f} / "
                      f"{r.lf_vegetation_pct_mean:.1f} |", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
