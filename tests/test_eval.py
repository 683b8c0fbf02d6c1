"""Evaluation on tiny hand-made test sets: AUROC extremes, percentages, shadows, bad input, stage."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
import yaml
from sklearn.metrics import roc_auc_score

from stages.evaluate import main
from terrainrisk.core.errors import ConfigError, InputError
from terrainrisk.core.ontology import to_classes_yaml
from terrainrisk.eval.evaluation import EvalOptions, evaluate, metrics
from terrainrisk.eval.model_evaluation import EvaluateConfig, TestsetConfig
from terrainrisk.eval.model_evaluation import evaluate_model_file as run
from terrainrisk.eval.testsets import open_testset, read_sample

H, W = 30, 40
TRAIL, SAND, BUSH, SKY = 1, 3, 5, 0
GROUND_V, VEG_V, SHADOW_V, SKY_V = 30, 220, 240, 128


def _label(k: int) -> np.ndarray:
    """Sky on top, ground below with a vegetation block whose width varies with k."""
    lab = np.full((H, W), TRAIL, np.uint8)
    lab[:8] = SKY
    lab[20:, : W // 2] = SAND
    lab[10:25, 25 : 30 + k] = BUSH
    return lab


def make_testset(
    root: Path,
    n: int = 4,
    shadow: bool = True,
    index: bool = True,
    classes: bool = True,
    label_shape: tuple[int, int] | None = None,
) -> Path:
    """Images whose intensity encodes the label: ground dark, vegetation bright, shadow brightest."""
    for sub in ("images", "labels", "shadow"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    rows = []
    for k in range(n):
        lab = _label(k)
        img = np.full((H, W), SKY_V, np.uint8)
        img[np.isin(lab, [TRAIL, SAND])] = GROUND_V
        img[lab == BUSH] = VEG_V
        sh = np.zeros((H, W), np.uint8)
        if shadow:
            sh[26:, 2:8] = 255  # inside sand
            img[sh > 0] = SHADOW_V
        name = f"{k:04d}"
        cv2.imwrite(str(root / "images" / f"{name}.png"), np.dstack([img] * 3))
        out_lab = (
            lab
            if label_shape is None
            else cv2.resize(lab, label_shape[::-1], interpolation=cv2.INTER_NEAREST)
        )
        cv2.imwrite(str(root / "labels" / f"{name}.png"), out_lab)
        if shadow:
            cv2.imwrite(str(root / "shadow" / f"{name}.png"), sh)
        rows.append(
            {
                "image_file": f"images/{name}.png",
                "label_file": f"labels/{name}.png",
                "shadow_file": f"shadow/{name}.png" if shadow else None,
            }
        )
    if index:
        pd.DataFrame(rows).to_parquet(root / "index.parquet")
    if classes:
        (root / "classes.yaml").write_text(yaml.safe_dump(to_classes_yaml()))
    return root


class IntensityScorer:
    """'Labels as error': the image intensity (which encodes the labels) is the error."""

    def __init__(self, size: tuple[int, int] | None = None, threshold: float = 0.5) -> None:
        self.size = size
        self.calibration = {"scale": 1.0, "threshold": threshold}

    def _resize(self, images: np.ndarray) -> np.ndarray:
        if self.size is None:
            return images
        return np.stack(
            [cv2.resize(i, self.size[::-1], interpolation=cv2.INTER_AREA) for i in images]
        )

    def error_maps(self, images: np.ndarray) -> np.ndarray:
        return (self._resize(images).mean(axis=-1) / 255.0).astype(np.float32)

    def reconstruct(self, images: np.ndarray) -> np.ndarray:
        return self._resize(images).astype(np.float32) / 255.0

    def calibrated(self, raw: np.ndarray) -> np.ndarray:
        return np.clip(raw / self.calibration["scale"], 0, 1)


class PerfectScorer(IntensityScorer):
    """Reconstructs everything perfectly: zero error everywhere."""

    def error_maps(self, images: np.ndarray) -> np.ndarray:
        return np.zeros(images.shape[:3], np.float32)


class NoiseScorer(IntensityScorer):
    """Intensity plus seeded noise, at image size (so the test can recompute it per pixel)."""

    def error_maps(self, images: np.ndarray) -> np.ndarray:
        base = images.mean(axis=-1) / 255.0
        seed = int(images.sum()) % (2**32)
        noise = np.random.default_rng(seed).normal(0, 0.35, base.shape)
        return np.clip(base * 0.3 + noise * 0.1 + 0.2, 0, 1).astype(np.float32)


def _metrics(root: Path, scorer, **opts) -> dict:
    ts = open_testset(root)
    res = evaluate(ts, scorer, EvalOptions(**opts))
    return metrics(res, scorer, {"site": "x"}, {"id": "t"})


def test_perfect_reconstruction_scores_auroc_half(tmp_path: Path) -> None:
    m = _metrics(make_testset(tmp_path / "ts"), PerfectScorer(size=(16, 16)))
    assert m["auroc"] == pytest.approx(0.5)


def test_labels_as_error_score_one_with_exact_percentages(tmp_path: Path) -> None:
    root = make_testset(tmp_path / "ts", shadow=False)
    m = _metrics(root, IntensityScorer())
    assert m["auroc"] == pytest.approx(1.0)
    assert m["ground_pct"] == pytest.approx(100.0)
    assert m["vegetation_pct"] == pytest.approx(100.0)
    assert m["tpr_at_5pct_fpr"] == pytest.approx(100.0)
    assert 0.0 <= m["theta_star"] <= 1.0
    assert m["label_free"]["ground_pct"] == pytest.approx(100.0)
    assert m["label_free"]["vegetation_pct"] == pytest.approx(100.0)
    labels = np.stack([_label(k) for k in range(4)])
    assert m["pixels"]["vegetation"] == int((labels == BUSH).sum())
    assert m["pixels"]["ground"] == int(np.isin(labels, [TRAIL, SAND]).sum())
    assert m["pixels"]["ignore"] == int((labels == SKY).sum())
    assert m["shadow"]["shadow_ground_high_risk_pct"] is None  # no shadow masks in this set
    # min-max over ground + vegetation pixels
    assert m["normalisation"]["raw_min"] == pytest.approx(GROUND_V / 255, abs=1e-6)
    assert m["normalisation"]["raw_max"] == pytest.approx(VEG_V / 255, abs=1e-6)


def test_model_resolution_error_is_resized_to_labels(tmp_path: Path) -> None:
    # a model at 12x16: its map is resized bilinearly to the 30x40 labels
    m = _metrics(make_testset(tmp_path / "ts", shadow=False), IntensityScorer(size=(12, 16)))
    assert m["auroc"] > 0.9
    assert sum(m["pixels"].values()) == 4 * H * W


def test_shadowed_ground_share_above_theta(tmp_path: Path) -> None:
    root = make_testset(tmp_path / "ts", shadow=True)
    m = _metrics(root, IntensityScorer())
    labels = np.stack([_label(k) for k in range(4)])
    n_ground = int(np.isin(labels, [TRAIL, SAND]).sum())
    n_shadow = 4 * 4 * 6
    # shadow pixels are brighter than vegetation: all high-risk at theta*, the rest of ground low
    assert m["shadow"]["shadow_ground_pixels"] == n_shadow
    assert m["shadow"]["shadow_ground_high_risk_pct"] == pytest.approx(100.0)
    assert m["ground_pct"] == pytest.approx(100.0 * (1 - n_shadow / n_ground), abs=1e-3)
    assert m["vegetation_pct"] == pytest.approx(100.0)
    assert m["label_free"]["shadow_ground_high_risk_pct"] == pytest.approx(100.0)


def test_streamed_auroc_matches_sklearn_over_pixels(tmp_path: Path) -> None:
    root = make_testset(tmp_path / "ts", n=6)
    ts = open_testset(root)
    scorer = NoiseScorer()
    m = metrics(evaluate(ts, scorer, EvalOptions(batch_size=4)), scorer, {}, {})
    ys, ss = [], []
    for s in ts.samples:
        img, lab, _ = read_sample(s)
        err = scorer.error_maps(img[None])[0]
        keep = np.isin(lab, [TRAIL, SAND, BUSH])
        ys.append(lab[keep] == BUSH)
        ss.append(err[keep])
    ref = roc_auc_score(np.concatenate(ys), np.concatenate(ss))
    assert abs(m["auroc"] - ref) < 0.002
    assert 0.55 < ref < 0.99


def test_unknown_label_ids_are_counted_and_warned(tmp_path: Path, caplog) -> None:
    root = make_testset(tmp_path / "ts", n=2, shadow=False)
    lab = cv2.imread(str(root / "labels" / "0000.png"), cv2.IMREAD_UNCHANGED)
    lab[:2, :5] = 42
    cv2.imwrite(str(root / "labels" / "0000.png"), lab)
    with caplog.at_level(logging.WARNING):
        m = _metrics(root, IntensityScorer())
    assert m["unknown_label_ids"] == {"42": 10}
    assert m["pixels"]["unknown"] == 10
    assert "42 (10 px)" in caplog.text
    assert m["auroc"] == pytest.approx(1.0)


def test_label_size_mismatch_is_an_error_unless_mapped(tmp_path: Path) -> None:
    root = make_testset(tmp_path / "ts", n=2, shadow=False, label_shape=(60, 80))
    with pytest.raises(InputError, match="label size 80x60 differs"):
        _metrics(root, IntensityScorer())
    m = _metrics(root, IntensityScorer(), label_resize=True)
    assert m["pixels"]["ground"] + m["pixels"]["vegetation"] + m["pixels"]["ignore"] == 2 * 60 * 80
    assert m["auroc"] > 0.95


def test_no_vegetation_gives_undefined_auroc(tmp_path: Path) -> None:
    root = make_testset(tmp_path / "ts", n=2, shadow=False)
    for p in (root / "labels").glob("*.png"):
        lab = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        lab[lab == BUSH] = TRAIL
        cv2.imwrite(str(p), lab)
    m = _metrics(root, IntensityScorer())
    assert m["auroc"] is None and m["ground_pct"] is None and m["theta_star"] is None
    assert "no vegetation" in m["auroc_undefined_reason"]
    json.dumps(m, allow_nan=False)  # no NaN smuggled into metrics.json


def test_no_vegetation_stage_run_writes_its_figures_without_warnings(
    tmp_path: Path, caplog
) -> None:
    """A site without vegetation (a bare test region) is an input, not an error: the stage writes
    every output, the ROC figure says why it has no curve, and matplotlib has nothing to warn of."""
    import warnings

    root = make_testset(tmp_path / "ts", n=2, shadow=False)
    for p in (root / "labels").glob("*.png"):
        lab = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        lab[lab == BUSH] = TRAIL
        cv2.imwrite(str(p), lab)
    out = tmp_path / "eval" / "x__t"
    caplog.set_level(logging.INFO)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        doc = run(EvaluateConfig(n_samples=2), TestsetConfig(path=str(root)), "t",
                  tmp_path / "model.pt", out, scorer_factory=_factory(IntensityScorer()))  # fmt: skip
    assert doc["auroc"] is None
    assert "AUROC undefined (no vegetation" in caplog.text and "None +- None" not in caplog.text
    for name in ("roc.png", "error_histograms.png", "samples.png"):
        assert (out / "figures" / name).stat().st_size > 0


def test_stem_paired_set_with_config_class_map(tmp_path: Path) -> None:
    root = make_testset(tmp_path / "ts", n=3, shadow=False, index=False, classes=False)
    with pytest.raises(InputError, match="no classes.yaml"):
        open_testset(root)
    ts = open_testset(root, class_map={"ground": [1, 3], "vegetation": [5], "ignore": [0]})
    assert ts.index_source == "stems" and len(ts.samples) == 3
    assert ts.class_map.ids("ground") == [1, 3]
    scorer = IntensityScorer()
    m = metrics(evaluate(ts, scorer, EvalOptions()), scorer, {}, {})
    assert m["auroc"] == pytest.approx(1.0)
    with pytest.raises(ConfigError, match="both"):
        open_testset(root, class_map={"ground": [1], "vegetation": [1]})
    with pytest.raises(ConfigError, match="unknown group"):
        open_testset(root, class_map={"road": [1]})


def test_index_listing_a_missing_file_is_an_error(tmp_path: Path) -> None:
    root = make_testset(tmp_path / "ts", n=2, shadow=False)
    (root / "labels" / "0001.png").unlink()
    with pytest.raises(InputError, match="labels/0001.png"):
        open_testset(root)


def test_missing_label_free_threshold_is_an_error(tmp_path: Path) -> None:
    scorer = IntensityScorer()
    scorer.calibration = {"scale": 1.0}
    with pytest.raises(InputError, match="threshold"):
        _metrics(make_testset(tmp_path / "ts", n=1), scorer)


def _factory(scorer):
    def make(path: Path, cfg: EvaluateConfig):
        return scorer, {
            "path": str(path),
            "site": "arroyo",
            "backbone": "resnet18",
            "bottleneck": 256,
        }

    return make


def test_stage_run_writes_metrics_roc_and_figures(tmp_path: Path) -> None:
    root = make_testset(tmp_path / "ts", n=5)
    out = tmp_path / "eval" / "arroyo__arroyo"
    doc = run(
        EvaluateConfig(n_samples=3),
        TestsetConfig(path=str(root)),
        "arroyo",
        tmp_path / "model.pt",
        out,
        scorer_factory=_factory(NoiseScorer()),
    )
    on_disk = json.loads((out / "metrics.json").read_text())
    assert on_disk["auroc"] == doc["auroc"] and 0.5 < on_disk["auroc"] < 1.0
    assert on_disk["testset"]["id"] == "arroyo" and len(on_disk["testset"]["index_sha256"]) == 64
    assert on_disk["model"]["backbone"] == "resnet18"
    roc = pd.read_csv(out / "roc.csv")
    assert list(roc.columns) == ["fpr", "tpr", "threshold"]
    assert 2 <= len(roc) <= 302
    assert roc["fpr"].is_monotonic_increasing and roc["threshold"].is_monotonic_decreasing
    assert roc["threshold"].between(0, 1).all()
    for name in ("roc.png", "error_histograms.png", "samples.png", "per_image.csv"):
        assert (out / "figures" / name).stat().st_size > 0
    assert len(pd.read_csv(out / "figures" / "per_image.csv")) == 5
    assert not list(out.parent.glob(".*tmp"))


def test_stage_failure_leaves_previous_output(tmp_path: Path) -> None:
    root = make_testset(tmp_path / "ts", n=2, shadow=False)
    out = tmp_path / "eval" / "x"
    out.mkdir(parents=True)
    (out / "metrics.json").write_text("{}")
    (root / "labels" / "0001.png").write_bytes(b"not a png")
    with pytest.raises(InputError, match="0001.png"):
        run(
            EvaluateConfig(),
            TestsetConfig(path=str(root)),
            "t",
            tmp_path / "m.pt",
            out,
            _factory(IntensityScorer()),
        )
    assert (out / "metrics.json").read_text() == "{}"
    assert sorted(p.name for p in out.parent.iterdir()) == ["x"]


def test_stage_cli_reports_bad_config_and_missing_model(tmp_path: Path, capsys) -> None:
    from stages._cli import run_main

    root = make_testset(tmp_path / "ts", n=1)
    params = tmp_path / "params.yaml"
    params.write_text(
        yaml.safe_dump({"dataset": {"testsets": {"t": {"path": str(root)}}}, "evaluate": {}})
    )
    argv = [
        "--params",
        str(params),
        "--model",
        str(tmp_path / "none.pt"),
        "--testset-id",
        "t",
        "--out",
        str(tmp_path / "o"),
    ]
    assert run_main(main, argv) == 2
    assert "model file" in capsys.readouterr().err
    assert run_main(main, [*argv, "evaluate.smooth_kernel=4"]) == 2
    assert "smooth_kernel" in capsys.readouterr().err
    assert run_main(main, [*argv, "evaluate.bogus=1"]) == 2
    assert "bogus" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_smoothing_blurs_the_error_map(tmp_path: Path) -> None:
    root = make_testset(tmp_path / "ts", n=2, shadow=False)
    sharp = _metrics(root, IntensityScorer())
    smooth = _metrics(root, IntensityScorer(), smooth_kernel=5, smooth="gaussian")
    box = _metrics(root, IntensityScorer(), smooth_kernel=5)
    assert sharp["auroc"] == pytest.approx(1.0)
    for m in (smooth, box):
        # brighter sky and vegetation bleed into the ground near them
        assert m["per_image_mean_error"]["ground"] > sharp["per_image_mean_error"]["ground"] + 1e-3
        assert 0.8 < m["auroc"] <= 1.0
    with pytest.raises(ConfigError, match="odd"):
        _metrics(root, IntensityScorer(), smooth_kernel=4)
