"""The paper's Table I from a folder of evaluations, plus label-free and shadow columns and ROCs.

Input: ``<eval>/<model>__<testset>/metrics.json`` (and ``roc.csv``) written by the evaluate stage.
One row per model (backbone, bottleneck, train set), per test set three columns: Ground %,
Vegetation % (at theta*) and AUROC, as in the paper. Two further tables give what a vehicle can
use without labels (Ground % / Vegetation % at the model's label-free threshold, TPR at 5 % FPR)
and the shadow failure (shadowed ground pixels flagged high-risk at theta*, beside Ground %).
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from terrainrisk.core.atomic import atomic_dir, atomic_file
from terrainrisk.core.errors import ConfigError, InputError

log = logging.getLogger(__name__)

#: The paper's Table I (Schmid et al. 2022): (model, n, train) -> {testset: (G %, V %, AUROC)}.
PAPER_TABLE_I = {
    ("ResNet18", 256, "Arroyo"): {"Arroyo": (78.6, 74.7, 0.825), "Mojave": (58.2, 48.7, 0.541)},
    ("ResNet18", 512, "Arroyo"): {"Arroyo": (78.7, 75.4, 0.826), "Mojave": (59.9, 56.6, 0.596)},
    ("ResNet50", 256, "Arroyo"): {"Arroyo": (78.7, 74.6, 0.821), "Mojave": (58.2, 48.4, 0.541)},
    ("ResNet50", 512, "Arroyo"): {"Arroyo": (76.6, 74.8, 0.816), "Mojave": (57.6, 49.4, 0.541)},
    ("ResNet18", 256, "Mojave"): {"Arroyo": (82.6, 79.9, 0.860), "Mojave": (67.8, 74.6, 0.730)},
    ("ResNet18", 512, "Mojave"): {"Arroyo": (85.1, 81.1, 0.888), "Mojave": (67.1, 77.1, 0.737)},
    ("ResNet50", 256, "Mojave"): {"Arroyo": (78.2, 79.9, 0.730), "Mojave": (67.2, 76.4, 0.760)},
    ("ResNet50", 512, "Mojave"): {"Arroyo": (84.5, 79.2, 0.840), "Mojave": (63.1, 76.0, 0.712)},
}


@dataclass(frozen=True)
class Evaluation:
    """One model x test set evaluation, as read from its folder."""

    folder: Path
    variant: str
    backbone: str
    bottleneck: int | None
    train_set: str
    testset: str
    metrics: dict[str, Any]

    @property
    def model_key(self) -> tuple[str, str, int | None, str]:
        return (self.variant, self.backbone, self.bottleneck, self.train_set)

    def roc(self) -> pd.DataFrame | None:
        path = self.folder / "roc.csv"
        if not path.is_file():
            return None
        df = pd.read_csv(path)
        return df if {"fpr", "tpr"} <= set(df.columns) and len(df) else None


def _density_name(model: dict) -> str:
    """``gmm6 a_centred+b_centred+... @192x320`` for a density model's metrics entry (the input
    size: the variants of one report may run at different sizes)."""
    feats = model.get("features") or []
    size = model.get("input_size")
    at = f" @{size[0]}x{size[1]}" if isinstance(size, list) and len(size) == 2 else ""
    return f"gmm{model.get('components') or '?'} {'+'.join(feats)}{at}".strip()


def load_evaluations(eval_dir: str | Path) -> list[Evaluation]:
    """Read every ``<eval_dir>/*/metrics.json``."""
    eval_dir = Path(eval_dir)
    if not eval_dir.is_dir():
        raise InputError(f"evaluation folder {eval_dir} not found (run the evaluate stage first)")
    out, seen = [], {}
    for path in sorted(eval_dir.glob("*/metrics.json")):
        try:
            m = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise InputError(f"{path}: not a readable JSON metrics file: {exc}") from exc
        model, ts = m.get("model"), m.get("testset")
        if not isinstance(model, dict) or not isinstance(ts, dict) or "auroc" not in m:
            raise InputError(
                f"{path}: expected the evaluate stage's metrics (keys model, testset, auroc)"
            )
        folder_model, _, folder_ts = path.parent.name.partition("__")
        kind = model.get("kind", "vae")
        ev = Evaluation(
            folder=path.parent,
            variant=str(model.get("variant") or kind),
            backbone=str(model.get("backbone") or "?") if kind == "vae" else _density_name(model),
            bottleneck=model.get("bottleneck") if kind == "vae" else None,
            train_set=str(model.get("site") or folder_model or "?"),
            testset=str(ts.get("id") or folder_ts or path.parent.name),
            metrics=m,
        )
        key = (ev.model_key, ev.testset)
        if key in seen:
            raise InputError(
                f"{path} and {seen[key]} both evaluate {ev.model_key} on '{ev.testset}'"
            )
        seen[key] = path
        out.append(ev)
    if not out:
        raise InputError(
            f"no evaluations in {eval_dir}; expected {eval_dir}/<model>__<testset>/metrics.json"
        )
    log.info("read %d evaluations from %s", len(out), eval_dir)
    return out


def _get(m: dict, *keys: str) -> float | None:
    for k in keys:
        m = m.get(k) if isinstance(m, dict) else None
    return (
        m if isinstance(m, (int, float)) and not isinstance(m, bool) and math.isfinite(m) else None
    )


def _tpr_key(m: dict) -> str | None:
    return next((k for k in m if k.startswith("tpr_at_") and k.endswith("pct_fpr")), None)


#: Figures reported as mean (and ``_std``) over seeds when the evaluation has several.
SEED_COLUMNS = ("ground_pct", "vegetation_pct", "auroc")
#: CSV columns per test set: (suffix, getter path).
COLUMNS = (
    ("ground_pct", ("ground_pct",)),
    ("vegetation_pct", ("vegetation_pct",)),
    ("auroc", ("auroc",)),
    ("theta_star", ("theta_star",)),
    ("lf_ground_pct", ("label_free", "ground_pct")),
    ("lf_vegetation_pct", ("label_free", "vegetation_pct")),
    ("lf_threshold", ("label_free", "threshold")),
    ("tpr_at_fpr_pct", None),
    ("shadow_ground_high_pct", ("shadow", "shadow_ground_high_risk_pct")),
    ("lf_shadow_ground_high_pct", ("label_free", "shadow_ground_high_risk_pct")),
)


def table(
    evals: list[Evaluation], testsets: list[str] | None = None
) -> tuple[pd.DataFrame, list[str]]:
    """Wide table: one row per model, ``<testset>_<figure>`` columns; and the test set order."""
    order = list(testsets or [])
    order += sorted({e.testset for e in evals} - set(order))
    rows: dict[tuple, dict[str, Any]] = {}
    for e in evals:
        row = rows.setdefault(
            e.model_key,
            {"variant": e.variant, "model": e.backbone, "bottleneck": e.bottleneck,
             "train_set": e.train_set},
        )  # fmt: skip
        seeds = e.metrics.get("seeds") if isinstance(e.metrics.get("seeds"), dict) else {}
        row[f"{e.testset}_seeds"] = seeds.get("n", 1)
        for suffix in SEED_COLUMNS:  # mean +- std over seeds where the evaluation has them
            row[f"{e.testset}_{suffix}_std"] = _get(seeds, suffix, "std") if seeds else None
        for suffix, keys in COLUMNS:
            if suffix in SEED_COLUMNS and seeds and _get(seeds, suffix, "mean") is not None:
                row[f"{e.testset}_{suffix}"] = _get(seeds, suffix, "mean")
                continue
            if keys is None:
                k = _tpr_key(e.metrics)
                row[f"{e.testset}_{suffix}"] = _get(e.metrics, k) if k else None
            else:
                row[f"{e.testset}_{suffix}"] = _get(e.metrics, *keys)
        row[f"{e.testset}_auroc_undefined_reason"] = e.metrics.get("auroc_undefined_reason")
    extra = ["seeds"] + [f"{c}_std" for c in SEED_COLUMNS] + ["auroc_undefined_reason"]
    cols = ["variant", "model", "bottleneck", "train_set"] + [
        f"{t}_{s}" for t in order for s in [c for c, _ in COLUMNS] + extra
    ]
    df = pd.DataFrame(list(rows.values())).reindex(columns=cols)
    df = df.sort_values(
        ["train_set", "variant", "model", "bottleneck"], key=lambda s: s.astype(str)
    ).reset_index(drop=True)
    return df, order


def _fmt(x: Any, nd: int) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "n/a"
    return f"{x:.{nd}f}"


def _pm(r: pd.Series, testset: str, figure: str, nd: int) -> str:
    """``mean ± std`` over seeds of ``<testset>_<figure>`` (just the value for one seed)."""
    col = f"{testset}_{figure}"
    std, seeds = r.get(f"{col}_std"), r.get(f"{testset}_seeds")
    text = _fmt(r[col], nd)
    one_seed = seeds is not None and not pd.isna(seeds) and int(seeds) <= 1
    if text != "n/a" and std is not None and not pd.isna(std) and not one_seed:
        text += f" ± {std:.{nd}f}"
    return text


def _md_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


_TABLE1_INTRO = (
    "Ground % = ground pixels below theta* (low risk), Vegetation % = vegetation pixels at or "
    "above theta* (high risk), theta* = argmin sqrt((1 - TPR)^2 + FPR^2) on the test set's "
    "min-max normalised risk (vegetation positive, ground negative). Figures are mean ± std "
    "over the seeds (sample std; the first seed only in the tables below)."
)
_HEAD = ["Model", "Architecture", "Train set"]


def _row_base(r: pd.Series) -> list[str]:
    """The three columns that name a row: variant, architecture, train set."""
    bn = r["bottleneck"]
    arch = str(r["model"]) + ("" if pd.isna(bn) else f"/{int(bn)}")
    return [str(r["variant"]), arch, str(r["train_set"])]


def _table1(df: pd.DataFrame, order: list[str], decimals: int) -> str:
    """Ground %, Vegetation % and AUROC per test set, mean ± std over the seeds."""
    return _md_table(
        _HEAD + ["Seeds"]
        + [f"{t} {c}" for t in order for c in ("Ground %", "Vegetation %", "AUROC")],
        [
            _row_base(r)
            + [str(int(max((r.get(f"{t}_seeds") or 1) for t in order)))]
            + [
                v
                for t in order
                for v in (
                    _pm(r, t, "ground_pct", decimals),
                    _pm(r, t, "vegetation_pct", decimals),
                    _pm(r, t, "auroc", 3),
                )
            ]
            for _, r in df.iterrows()
        ],
    )  # fmt: skip


def _columns_table(
    df: pd.DataFrame, order: list[str], decimals: int, columns: dict[str, str]
) -> str:
    """One column per (test set, metric key) of ``columns`` (key -> header), first seed."""
    return _md_table(
        _HEAD + [f"{t} {header}" for t in order for header in columns.values()],
        [
            _row_base(r) + [_fmt(r[f"{t}_{key}"], decimals) for t in order for key in columns]
            for _, r in df.iterrows()
        ],
    )


def markdown(df: pd.DataFrame, order: list[str], decimals: int = 1, paper: bool = True) -> str:
    """Table I as Markdown, then the label-free and the shadow tables, then notes."""
    label_free = _columns_table(df, order, decimals, {
        "lf_ground_pct": "Ground % (label-free)",
        "lf_vegetation_pct": "Vegetation % (label-free)",
        "tpr_at_fpr_pct": "TPR @ 5 % FPR",
    })  # fmt: skip
    shadows = _columns_table(df, order, decimals, {
        "ground_pct": "Ground %", "shadow_ground_high_pct": "shadowed ground high-risk %",
    })  # fmt: skip
    goals = _goals_table(df, order, decimals, _row_base)
    notes = []
    for _, r in df.iterrows():
        for t in order:
            reason = r.get(f"{t}_auroc_undefined_reason")
            if isinstance(reason, str) and reason:
                notes.append(f"- {' '.join(_row_base(r))} on {t}: AUROC undefined ({reason}).")
    parts = [
        "# Table I: traversability risk against semantic labels",
        "",
        _TABLE1_INTRO,
        "",
        _table1(df, order, decimals),
        "",
        "## Without labels: the model's own calibration",
        "",
        "Ground % / Vegetation % at the label-free threshold stored in the model (a vehicle has it; "
        "theta* needs the test labels), and the TPR at 5 % FPR.",
        "",
        label_free,
        "",
        "## Shadows",
        "",
        "Share of shadowed ground pixels flagged high-risk at theta* (the paper reports about 60 %), "
        "beside the overall Ground %; n/a where the test set has no shadow masks.",
        "",
        shadows,
    ]
    if goals:
        parts += [
            "",
            "## Quality goals",
            "",
            "In-site = the test set of the site the model was trained on. Goals: AUROC >= 0.95 "
            "in-site and >= 0.85 across sites; Ground % and Vegetation % >= 88 in-site.",
            "",
            goals,
        ]
    if notes:
        parts += ["", "Notes:", "", *notes]
    if paper:
        parts += [
            "",
            "## The paper's Table I (Schmid et al., IROS 2022), for reference",
            "",
            _paper_table(),
        ]
    return "\n".join(parts) + "\n"


GOALS = {"in_auroc": 0.95, "cross_auroc": 0.85, "in_pct": 88.0}


def _goals_table(df: pd.DataFrame, order: list[str], decimals: int, base) -> str:
    """One line per model and test set: the figure against its goal, met or not."""
    rows = []
    for _, r in df.iterrows():
        for t in order:
            au = r[f"{t}_auroc"]
            if pd.isna(au):
                continue
            in_site = t == r["train_set"]
            g, v = r[f"{t}_ground_pct"], r[f"{t}_vegetation_pct"]
            ok = au >= (GOALS["in_auroc"] if in_site else GOALS["cross_auroc"])
            if in_site:
                ok = ok and g >= GOALS["in_pct"] and v >= GOALS["in_pct"]
            rows.append(
                base(r)
                + [t, "in-site" if in_site else "cross-site", _fmt(au, 3), _fmt(g, decimals),
                   _fmt(v, decimals), "met" if ok else "not met"]
            )  # fmt: skip
    head = ["Model", "Architecture", "Train set", "Test set", "Kind", "AUROC", "Ground %",
            "Vegetation %", "Goal"]  # fmt: skip
    return _md_table(head, rows) if rows else ""


def _paper_table() -> str:
    sites = ("Arroyo", "Mojave")
    rows = [
        [m, str(n), tr]
        + [f"{v:.3f}" if i == 2 else f"{v:.1f}" for s in sites for i, v in enumerate(d[s])]
        for (m, n, tr), d in PAPER_TABLE_I.items()
    ]
    head = ["Model", "Bottleneck", "Train set"] + [
        f"{s} {c}" for s in sites for c in ("Ground %", "Vegetation %", "AUROC")
    ]
    return _md_table(head, rows)


def roc_figures(evals: list[Evaluation], out_dir: Path, dpi: int = 120) -> list[Path]:
    """One ROC figure per train set (``roc_<trainset>.png``), a curve per model and test set."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    for train_set in sorted({e.train_set for e in evals}):
        fig, ax = plt.subplots(figsize=(5, 5), dpi=dpi)
        ax.plot([0, 1], [0, 1], ls=":", color="grey", lw=1)
        for e in sorted(
            (e for e in evals if e.train_set == train_set),
            key=lambda e: (e.testset, e.model_key[:2]),
        ):
            roc = e.roc()
            name = f"{e.variant} on {e.testset}"
            if roc is None:
                ax.plot([], [], label=f"{name}: AUROC n/a")
                continue
            ls = "-" if e.testset == train_set else "--"
            au = e.metrics.get("auroc")
            ax.plot(
                roc["fpr"],
                roc["tpr"],
                ls=ls,
                label=f"{name}: AUROC {au:.3f}" if au is not None else name,
            )
        ax.set_xlabel("FPR (ground flagged high-risk)")
        ax.set_ylabel("TPR (vegetation flagged high-risk)")
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
        ax.set_title(f"trained on {train_set}")
        ax.legend(loc="lower right", fontsize=7)
        fig.tight_layout()
        path = out_dir / f"roc_{train_set}.png"
        fig.savefig(path)
        plt.close(fig)
        written.append(path)
    return written


def load_adaptation(eval_dir: str | Path) -> pd.DataFrame | None:
    """Every ``<eval_dir>/adaptation/<pair>/summary.csv`` in one table (a ``pair`` column), or
    None when there is none."""
    parts = []
    for path in sorted(Path(eval_dir).glob("adaptation/*/summary.csv")):
        try:
            df = pd.read_csv(path)
        except (OSError, ValueError) as exc:
            raise InputError(f"{path}: not a readable adaptation summary: {exc}") from exc
        if not {"seconds", "auroc_mean", "auroc_std"} <= set(df.columns):
            raise InputError(f"{path}: expected columns seconds, auroc_mean, auroc_std")
        parts.append(df.assign(pair=path.parent.name))
    if not parts:
        return None
    df = pd.concat(parts, ignore_index=True)
    return df[["pair", *[c for c in df.columns if c != "pair"]]]


def _mean_std_cell(by: pd.DataFrame, name: str, sec: float, decimals: int) -> str:
    """``name``'s "mean ± std" at ``sec`` seconds of a pair's summary; n/a without it."""
    mean = by[f"{name}_mean"].get(sec, np.nan) if f"{name}_mean" in by else np.nan
    if pd.isna(mean):
        return "n/a"
    std = by[f"{name}_std"].get(sec, 0.0)
    return f"{mean:.{decimals}f} ± {0.0 if pd.isna(std) else std:.{decimals}f}"


def adaptation_markdown(df: pd.DataFrame, figure: str | tuple[str, ...] = "auroc",
                        decimals: int = 3) -> str:  # fmt: skip
    """``figure`` (mean +- std over seeds; AUROC by default; several: one cell "a / b") against
    seconds of new-site driving, one row per pair; n/a where a pair has no such point or figure."""
    figures = (figure,) if isinstance(figure, str) else tuple(figure)
    secs = sorted(df["seconds"].unique())
    rows = []
    for pair, g in df.groupby("pair", sort=True):
        by = g.set_index("seconds")
        cells = [" / ".join(_mean_std_cell(by, f, sec, decimals) for f in figures) for sec in secs]
        rows.append([pair.replace("_to_", " → ")] + cells)
    head = ["Source → new site"] + [f"{s:g} s" for s in secs]
    return _md_table(head, rows)


def adaptation_figure(df: pd.DataFrame, path: Path, dpi: int = 120) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5), dpi=dpi)
    for pair, g in df.groupby("pair", sort=True):
        g = g.sort_values("seconds")
        ax.errorbar(g["seconds"], g["auroc_mean"], yerr=g["auroc_std"], marker="o", capsize=3,
                    label=pair.replace("_to_", " → "))  # fmt: skip
    ax.set_xlabel("seconds of new-site driving used")
    ax.set_ylabel("AUROC on the new site's test set")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("site adaptation")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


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


def write_report(cfg: ReportConfig, eval_dir: Path, out: Path) -> None:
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
        if adapt.get("shadow_ground_high_pct_mean", pd.Series(dtype=float)).notna().any():
            md += (
                "\nShadowed ground flagged high-risk at theta* (%, mean ± std over seeds), from "
                "the same points:\n\n"
                + adaptation_markdown(adapt, "shadow_ground_high_pct", cfg.decimals)
                + "\n"
            )
        # adaptation summaries written before the adapt stage gave the label-free figures lack them
        if "lf_ground_pct_mean" in adapt:
            md += (
                "\nGround % / Vegetation % at each model's own label-free threshold (what a "
                "deployed model flags; an adapted model is calibrated again on the new drive's "
                "frames), mean ± std over seeds, from the same points:\n\n"
                + adaptation_markdown(adapt, ("lf_ground_pct", "lf_vegetation_pct"), cfg.decimals)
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
