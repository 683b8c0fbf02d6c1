"""Streaming binned ROC: agreement with scikit-learn, the paper's figures on a hand-made case."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.metrics import roc_auc_score

from terrainrisk.eval.roc import (
    Binning,
    ScoreHistogram,
    auroc,
    downsample,
    roc_curve,
    share_at_or_above,
    summarize,
)


def _stream(hist: ScoreHistogram, neg: np.ndarray, pos: np.ndarray, chunks: int = 7) -> None:
    for n, p in zip(np.array_split(neg, chunks), np.array_split(pos, chunks), strict=True):
        hist.add(n, p)


@pytest.mark.parametrize("scale", ["sqrt", "linear"])
def test_streaming_auroc_matches_sklearn(scale: str) -> None:
    rng = np.random.default_rng(0)
    # squared-error-like scores: crowded near zero, overlapping classes
    neg = (rng.gamma(2.0, 0.004, 400_000)).clip(0, 1).astype(np.float32)
    pos = (rng.gamma(2.0, 0.009, 150_000)).clip(0, 1).astype(np.float32)
    hist = ScoreHistogram(Binning(bins=8192, scale=scale))
    _stream(hist, neg, pos)
    ours = auroc(roc_curve(hist))
    sub_n = rng.choice(neg, 60_000, replace=False)
    sub_p = rng.choice(pos, 20_000, replace=False)
    y = np.r_[np.zeros(sub_n.size), np.ones(sub_p.size)]
    ref = roc_auc_score(y, np.r_[sub_n, sub_p])
    assert abs(ours - ref) < 0.002
    # and against the full data, which the streaming never held as one array
    full = roc_auc_score(np.r_[np.zeros(neg.size), np.ones(pos.size)], np.r_[neg, pos])
    assert abs(ours - full) < 0.001
    assert 0.6 < ours < 0.9


def test_memory_is_independent_of_pixel_count() -> None:
    hist = ScoreHistogram(Binning(bins=1024))
    rng = np.random.default_rng(1)
    for _ in range(5):
        hist.add(rng.random(100_000), rng.random(50_000))
    assert hist.neg.shape == hist.pos.shape == (1024,)
    assert hist.n_neg == 500_000 and hist.n_pos == 250_000


def test_hand_made_case_theta_and_percentages() -> None:
    # 10 ground pixels: 8 at 0.105, 2 at 0.605; 10 vegetation pixels: 1 at 0.305, 9 at 0.705
    neg = np.r_[np.full(8, 0.105), np.full(2, 0.605)]
    pos = np.r_[np.full(1, 0.305), np.full(9, 0.705)]
    hist = ScoreHistogram(Binning(bins=100, scale="linear"))
    hist.add(neg, pos)
    s = summarize(hist, max_fpr=0.05)
    # candidates: thr 0.70 -> (FPR 0, TPR .9) d=.1; thr 0.60 -> (.2, .9); thr 0.30 -> (.2, 1) d=.2
    assert s.theta == pytest.approx(0.70)
    assert s.ground_pct == pytest.approx(100.0)
    assert s.vegetation_pct == pytest.approx(90.0)
    assert s.tpr_at_fpr == pytest.approx(0.9)
    assert s.tpr_at_fpr_threshold == pytest.approx(0.70)
    y = np.r_[np.zeros(10), np.ones(10)]
    assert s.auroc == pytest.approx(roc_auc_score(y, np.r_[neg, pos]))
    assert s.n_neg == 10 and s.n_pos == 10 and s.undefined_reason is None


def test_perfect_reconstruction_has_no_information() -> None:
    hist = ScoreHistogram(Binning())
    hist.add(np.zeros(5000, np.float32), np.zeros(3000, np.float32))
    s = summarize(hist)
    assert s.auroc == pytest.approx(0.5)


def test_labels_as_error_separate_perfectly() -> None:
    hist = ScoreHistogram(Binning())
    hist.add(np.zeros(5000), np.ones(3000))
    s = summarize(hist)
    assert s.auroc == pytest.approx(1.0)
    assert s.ground_pct == pytest.approx(100.0)
    assert s.vegetation_pct == pytest.approx(100.0)
    assert s.tpr_at_fpr == pytest.approx(1.0)
    assert 0.0 < s.theta <= 1.0


@pytest.mark.parametrize(
    ("n_neg", "n_pos", "word"), [(100, 0, "vegetation"), (0, 100, "ground"), (0, 0, "and no")]
)
def test_undefined_auroc_is_none_with_reason(n_neg: int, n_pos: int, word: str) -> None:
    hist = ScoreHistogram(Binning())
    hist.add(np.full(n_neg, 0.1), np.full(n_pos, 0.2))
    s = summarize(hist)
    assert s.auroc is None and s.theta is None and s.ground_pct is None
    assert word in s.undefined_reason
    with pytest.raises(ValueError):
        roc_curve(hist)


def test_subset_share_above_theta() -> None:
    hist = ScoreHistogram(Binning(bins=100, scale="linear"))
    hist.add(np.full(10, 0.105), np.full(10, 0.705))
    hist.add_subset("shadow_ground", np.r_[np.full(3, 0.105), np.full(1, 0.805)])
    s = summarize(hist)
    assert share_at_or_above(hist.subsets["shadow_ground"], s.theta_edge) == pytest.approx(0.25)
    assert share_at_or_above(np.zeros(100, np.int64), 5) is None
    # subsets do not enter the ROC
    assert hist.n_neg == 10


def test_out_of_range_scores_are_clipped_into_end_bins() -> None:
    b = Binning(bins=10, lo=0.0, hi=1.0, scale="linear")
    assert b.index(np.array([-1.0, 0.0, 0.999, 1.0, 5.0])).tolist() == [0, 0, 9, 9, 9]
    e = Binning(bins=4, scale="sqrt").edges()
    assert e.tolist() == pytest.approx([0.0, 1 / 16, 1 / 4, 9 / 16, 1.0])


def test_downsample_keeps_ends_and_few_points() -> None:
    rng = np.random.default_rng(2)
    hist = ScoreHistogram(Binning(bins=8192))
    hist.add(rng.random(20_000) ** 2, rng.random(20_000))
    curve = roc_curve(hist)
    idx = downsample(curve, 300)
    assert len(idx) <= 302 and idx[0] == 0 and idx[-1] == len(curve.fpr) - 1
    assert np.all(np.diff(idx) > 0)
    # the downsampled curve's area stays close to the full one
    area = np.trapezoid(curve.tpr[idx], curve.fpr[idx])
    assert abs(area - auroc(curve)) < 0.002


def test_bad_binning_is_rejected() -> None:
    with pytest.raises(ValueError, match="bins"):
        Binning(bins=1)
    with pytest.raises(ValueError, match="scale"):
        Binning(scale="log")
