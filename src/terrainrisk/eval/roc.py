"""Streaming ROC over fixed fine bins: AUROC, theta*, Ground % / Vegetation %, TPR at a target FPR.

Pixels are binned as they stream past (one image at a time), so memory depends on the number of
bins, not on the number of pixels. Vegetation pixels are the positives, ground pixels the
negatives; a pixel is predicted positive (high risk) when its score is at or above the threshold.
Thresholds are the bin edges, so the curve is the exact ROC of the scores quantised to the bins,
and the AUROC is the trapezoidal area under it (ties inside a bin count one half, as in
scikit-learn's ``roc_auc_score``).

Binning is uniform in ``f(score)`` with ``f`` the identity (``linear``) or the square root
(``sqrt``): squared reconstruction errors crowd near zero, and sqrt spacing puts most bins there.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

SCALES = ("linear", "sqrt")


@dataclass(frozen=True)
class Binning:
    """Fixed bins over ``[lo, hi]``, uniform in ``f(score)`` (``scale`` linear or sqrt).

    Scores outside the range fall into the first or last bin.
    """

    bins: int = 8192
    lo: float = 0.0
    hi: float = 1.0
    scale: str = "sqrt"

    def __post_init__(self) -> None:
        if self.bins < 2:
            raise ValueError(f"Binning.bins must be >= 2, got {self.bins}")
        if not self.hi > self.lo:
            raise ValueError(f"Binning range must have hi > lo, got [{self.lo}, {self.hi}]")
        if self.scale not in SCALES:
            raise ValueError(f"Binning.scale must be one of {SCALES}, got '{self.scale}'")
        if self.scale == "sqrt" and self.lo < 0:
            raise ValueError(f"sqrt binning needs lo >= 0, got {self.lo}")

    def _f(self, x: np.ndarray | float) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        return np.sqrt(np.maximum(x, 0.0)) if self.scale == "sqrt" else x

    def index(self, scores: np.ndarray) -> np.ndarray:
        """Bin index (int64, in ``[0, bins)``) of each score."""
        f_lo, f_hi = self._f(self.lo), self._f(self.hi)
        t = (self._f(scores) - f_lo) * (self.bins / (f_hi - f_lo))
        return np.clip(np.floor(t), 0, self.bins - 1).astype(np.int64)

    def edges(self) -> np.ndarray:
        """The ``bins + 1`` bin edges in score units (float64, increasing)."""
        f_lo, f_hi = self._f(self.lo), self._f(self.hi)
        fe = np.linspace(f_lo, f_hi, self.bins + 1)
        return fe**2 if self.scale == "sqrt" else fe


@dataclass
class ScoreHistogram:
    """Counts of negative / positive scores per bin, plus optional named subsets of pixels.

    A subset (for example shadowed ground pixels) is a further histogram over the same bins, used
    to report the share of that subset above a threshold chosen on the whole ROC.
    """

    binning: Binning = field(default_factory=Binning)
    neg: np.ndarray = field(init=False)
    pos: np.ndarray = field(init=False)
    subsets: dict[str, np.ndarray] = field(init=False, default_factory=dict)
    lo_seen: float = field(init=False, default=np.inf)
    hi_seen: float = field(init=False, default=-np.inf)

    def __post_init__(self) -> None:
        self.neg = np.zeros(self.binning.bins, np.int64)
        self.pos = np.zeros(self.binning.bins, np.int64)

    def _count(self, scores: np.ndarray) -> np.ndarray:
        scores = np.asarray(scores).ravel()
        if scores.size:
            self.lo_seen = min(self.lo_seen, float(scores.min()))
            self.hi_seen = max(self.hi_seen, float(scores.max()))
        return np.bincount(self.binning.index(scores), minlength=self.binning.bins)

    def add(self, negatives: np.ndarray, positives: np.ndarray) -> None:
        """Add the scores of negative (ground) and positive (vegetation) pixels."""
        self.neg += self._count(negatives)
        self.pos += self._count(positives)

    def add_subset(self, name: str, scores: np.ndarray) -> None:
        """Add scores to the named subset histogram (does not change the ROC or the range)."""
        scores = np.asarray(scores).ravel()
        counts = np.bincount(self.binning.index(scores), minlength=self.binning.bins)
        if name in self.subsets:
            self.subsets[name] += counts
        else:
            self.subsets[name] = counts

    @property
    def n_neg(self) -> int:
        return int(self.neg.sum())

    @property
    def n_pos(self) -> int:
        return int(self.pos.sum())


@dataclass(frozen=True)
class RocCurve:
    """ROC points, one per bin edge ``k``: predicted positive when the score's bin is ``>= k``.

    For scores inside the binning range that is ``score >= edges[k]`` (``threshold``); scores
    outside the range count in the first / last bin.

    Ordered by decreasing threshold: the first point is (0, 0) (threshold above every score), the
    last is (1, 1) (threshold at the bottom of the range).
    """

    fpr: np.ndarray
    tpr: np.ndarray
    threshold: np.ndarray
    edge_index: np.ndarray


def roc_curve(hist: ScoreHistogram) -> RocCurve:
    """The ROC of a histogram (needs at least one negative and one positive)."""
    if hist.n_neg == 0 or hist.n_pos == 0:
        raise ValueError("ROC needs both negative and positive samples")
    edges = hist.binning.edges()
    # positives at or above edge k = sum of bins k..end; k runs from bins (none) down to 0 (all)
    tp = np.concatenate([[0], np.cumsum(hist.pos[::-1])])
    fp = np.concatenate([[0], np.cumsum(hist.neg[::-1])])
    k = np.arange(hist.binning.bins, -1, -1)
    return RocCurve(fpr=fp / fp[-1], tpr=tp / tp[-1], threshold=edges[k], edge_index=k)


def auroc(curve: RocCurve) -> float:
    """Trapezoidal area under the ROC curve."""
    return float(np.trapezoid(curve.tpr, curve.fpr))


def youden_point(curve: RocCurve) -> int:
    """Index of theta* = argmin sqrt((1 - TPR)^2 + FPR^2) (the point closest to (0, 1))."""
    d = np.hypot(1.0 - curve.tpr, curve.fpr)
    return int(np.argmin(d))


def tpr_at_fpr(curve: RocCurve, max_fpr: float) -> tuple[float, int]:
    """Highest TPR among thresholds whose FPR is at most ``max_fpr``, and that point's index.

    Conservative (no interpolation between thresholds): a vehicle can only pick a threshold.
    """
    ok = np.flatnonzero(curve.fpr <= max_fpr + 1e-12)
    i = int(ok[np.argmax(curve.tpr[ok])])
    return float(curve.tpr[i]), i


def share_at_or_above(counts: np.ndarray, edge_index: int) -> float | None:
    """Share of a histogram's samples in bins ``edge_index`` and above (None when empty)."""
    total = int(counts.sum())
    if total == 0:
        return None
    return float(counts[edge_index:].sum() / total)


def downsample(curve: RocCurve, n_points: int = 300) -> np.ndarray:
    """Indices of at most ``n_points`` ROC points spread evenly along the curve's length.

    Keeps both end points and every change of direction coarser than the spacing, so the plotted
    curve looks like the full one while ``roc.csv`` stays a few hundred rows.
    """
    n = len(curve.fpr)
    if n <= n_points:
        return np.arange(n)
    step = np.hypot(np.diff(curve.fpr), np.diff(curve.tpr))
    s = np.concatenate([[0.0], np.cumsum(step)])
    targets = np.linspace(0.0, s[-1], n_points)
    idx = np.searchsorted(s, targets, side="left")
    return np.unique(np.concatenate([[0], np.clip(idx, 0, n - 1), [n - 1]]))


@dataclass(frozen=True)
class RocSummary:
    """The paper's figures from one histogram; None (with ``undefined_reason``) when undefined.

    ``theta`` is in score units; ``ground_pct`` is the share of ground (negative) pixels below it,
    ``vegetation_pct`` the share of vegetation (positive) pixels at or above it, in percent.
    """

    auroc: float | None
    theta: float | None
    theta_edge: int | None
    ground_pct: float | None
    vegetation_pct: float | None
    tpr_at_fpr: float | None
    tpr_at_fpr_threshold: float | None
    max_fpr: float
    n_neg: int
    n_pos: int
    undefined_reason: str | None = None


def summarize(hist: ScoreHistogram, max_fpr: float = 0.05) -> RocSummary:
    """AUROC, theta*, Ground % / Vegetation % at theta*, and TPR at ``max_fpr`` of a histogram."""
    n_neg, n_pos = hist.n_neg, hist.n_pos
    if n_neg == 0 or n_pos == 0:
        missing = [name for name, n in (("ground", n_neg), ("vegetation", n_pos)) if n == 0]
        reason = f"no {' and no '.join(missing)} pixels in the test set"
        return RocSummary(None, None, None, None, None, None, None, max_fpr, n_neg, n_pos, reason)
    curve = roc_curve(hist)
    i = youden_point(curve)
    tpr5, j = tpr_at_fpr(curve, max_fpr)
    return RocSummary(
        auroc=auroc(curve),
        theta=float(curve.threshold[i]),
        theta_edge=int(curve.edge_index[i]),
        ground_pct=100.0 * (1.0 - float(curve.fpr[i])),
        vegetation_pct=100.0 * float(curve.tpr[i]),
        tpr_at_fpr=tpr5,
        tpr_at_fpr_threshold=float(curve.threshold[j]),
        max_fpr=max_fpr,
        n_neg=n_neg,
        n_pos=n_pos,
    )
