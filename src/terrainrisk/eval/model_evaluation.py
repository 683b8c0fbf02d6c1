"""Evaluating a model file (and its further seeds) on a labelled test set, as the evaluate stage
does: the ``evaluate`` and ``dataset.testsets.<id>`` params schemas and :func:`evaluate_model_file`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from terrainrisk.core.atomic import atomic_dir
from terrainrisk.core.errors import InputError
from terrainrisk.eval.evaluation import (
    EvalOptions,
    ModelScorer,
    Scorer,
    aggregate_seeds,
    evaluate,
    metrics,
    seed_models,
    write_outputs,
)
from terrainrisk.eval.testsets import open_testset

log = logging.getLogger(__name__)


@dataclass
class TestsetConfig:
    """One entry of ``dataset.testsets``."""

    __test__ = False  # not a pytest class

    path: str = "???"
    """Folder of the test set (index.parquet or images/ + labels/, classes.yaml)."""
    class_map: dict[str, list[int]] | None = None
    """``{ground: [ids], vegetation: [ids], other: [ids], ignore: [ids]}`` for this set; replaces
    its classes.yaml and evaluate.class_map."""
    label_resize: bool | None = None
    """Labels of another resolution than their images (same view); null: evaluate.label_resize."""


@dataclass
class EvaluateConfig(EvalOptions):
    """The ``evaluate`` params section: the evaluation options plus where the model runs and the
    default class map."""

    device: str = "cpu"
    """Torch device for the model: cpu, cuda, cuda:N, or auto (cuda when available)."""
    class_map: dict[str, list[int]] | None = None
    """Default ``{group: [ids]}`` for test sets without classes.yaml (null: use classes.yaml)."""

    def options(self, testset: TestsetConfig) -> EvalOptions:
        """The options for one test set (its own ``label_resize`` wins when set)."""
        fields = {f.name: getattr(self, f.name) for f in dataclasses.fields(EvalOptions)}
        if testset.label_resize is not None:
            fields["label_resize"] = testset.label_resize
        opts = EvalOptions(**fields)
        opts.validate()
        return opts


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _device(name: str) -> str:
    if name != "auto":
        return name
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"


def load_scorer(model_path: Path, cfg: EvaluateConfig) -> tuple[Scorer, dict]:
    """Load a model file through ``terrainrisk.learn.risk``; return the scorer and the model's identity."""
    from terrainrisk.learn import risk

    if not model_path.is_file():
        raise InputError(f"model file {model_path} not found (run the train stage first)")
    loaded = risk.load_model(model_path, device=_device(cfg.device))
    meta = dict(getattr(loaded, "meta", {}) or {})
    arch = dict(getattr(loaded, "arch", {}) or {})
    info = {
        "path": str(model_path),
        "sha256": _sha256(model_path),
        "site": meta.get("site"),
        "variant": meta.get("variant"),
        "seed": meta.get("seed"),
        "kind": arch.get("kind", "vae"),
        "backbone": arch.get("backbone"),
        "bottleneck": arch.get("bottleneck"),
        "features": arch.get("features"),
        "components": arch.get("components"),
        "input_size": list(loaded.input_size),
        "calibration": _jsonable(dict(loaded.calibration)),
        "provenance": _provenance(meta.get("provenance")),
    }
    return ModelScorer(loaded, batch_size=cfg.batch_size), info


def _provenance(prov: Any) -> Any:
    """The model's provenance, its (long) params replaced by their sha256 to keep metrics short."""
    if not isinstance(prov, dict):
        return _jsonable(prov)
    out = {k: v for k, v in prov.items() if k != "params"}
    if "params" in prov:
        blob = json.dumps(_jsonable(prov["params"]), sort_keys=True).encode()
        out["params_sha256"] = hashlib.sha256(blob).hexdigest()
    return _jsonable(out)


def _jsonable(x: Any) -> Any:
    """Plain JSON types only (numpy scalars, tuples, paths become numbers, lists, strings)."""
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if x is None or isinstance(x, (bool, int, str)):
        return x
    if isinstance(x, float):
        return x if x == x and abs(x) != float("inf") else None
    if hasattr(x, "item"):
        return _jsonable(x.item())
    return str(x)


def _feature_cache() -> Any:
    from terrainrisk.learn.density import FeatureCache  # torch only when a model is evaluated

    return FeatureCache()


def _share(scorer: Scorer, cache: Any) -> None:
    """``cache`` for a scorer that can use one (``ModelScorer``; test doubles need not)."""
    share = getattr(scorer, "share_feature_cache", None)
    if share is not None:
        share(cache)


def evaluate_model_file(
    cfg: EvaluateConfig,
    testset_cfg: TestsetConfig,
    testset_id: str,
    model_path: Path,
    out: Path,
    scorer_factory: Callable[[Path, EvaluateConfig], tuple[Scorer, dict]] = load_scorer,
) -> dict:
    """Evaluate the model at ``model_path`` on test set ``testset_id``; write ``out``; return metrics."""
    opts = cfg.options(testset_cfg)
    class_map = testset_cfg.class_map or cfg.class_map
    testset = open_testset(Path(testset_cfg.path), class_map=class_map)
    # every seed scores the same images: a density model's features of each are computed once
    cache = _feature_cache()
    scorer, model_info = scorer_factory(Path(model_path), cfg)
    _share(scorer, cache)
    result = evaluate(testset, scorer, opts)
    testset_info = {
        "id": testset_id,
        "path": str(testset_cfg.path),
        "n_images": len(testset.samples),
        "index_source": testset.index_source,
        "index_sha256": testset.index_sha256,
        "class_map_source": testset.class_map.source,
        "label_resize": opts.label_resize,
    }
    doc = metrics(result, scorer, model_info, testset_info)
    per_seed = [doc]
    for extra in seed_models(Path(model_path)):
        extra_scorer, extra_info = scorer_factory(extra, cfg)
        _share(extra_scorer, cache)
        extra_doc = metrics(evaluate(testset, extra_scorer, opts), extra_scorer, extra_info, {})
        per_seed.append(extra_doc)
    doc["seeds"] = aggregate_seeds(per_seed)
    doc["evaluate"] = {
        "smooth_kernel": opts.smooth_kernel,
        "smooth": opts.smooth,
        "roc_bins": opts.roc_bins,
    }
    title = f"model {model_info.get('site')}/{model_info.get('variant')} on {testset_id}"
    with atomic_dir(out) as tmp:
        write_outputs(tmp, result, doc, opts, title=title)
    log.info(
        "%s: AUROC %s, Ground %% %s, Vegetation %% %s",
        out,
        doc["auroc"],
        doc["ground_pct"],
        doc["vegetation_pct"],
    )
    over = doc["seeds"]["auroc"]
    if over["mean"] is None:  # a test set without vegetation or ground: warned above
        log.info("%s: AUROC undefined (%s)", out, doc["auroc_undefined_reason"])
    else:
        log.info("%s: AUROC over %d seeds %s +- %s", out, doc["seeds"]["n"], over["mean"],
                 over["std"])  # fmt: skip
    return doc
