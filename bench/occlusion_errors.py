"""Pictures of the labels stage's typical occlusion errors on the synthetic sites (issue 17 item 5).

For each site's bag of a pipeline checkout (default /work/exp) the labels stage's contact points
(``data/labels/<site>/<bag>/contacts.parquet``) are compared with the simulator's truth
(``data/truth/<bag>/contacts.parquet``) on exactly the points the score stage scores (in view in
both, ``occlusion_scores``), and each point is put in one of four groups:

    TP  flagged occluded, truly hidden        red cross
    FP  flagged occluded, truly visible       yellow circle  ("false occlusion")
    FN  flagged visible, truly hidden         magenta square ("missed occlusion")
    TN  flagged visible, truly visible        small green dot

The frames with the most errors (FP + FN; at least ``--spacing-s`` apart, so they are not the
same view twice) are drawn, one row each: the camera image with the markers, a zoom of it on
the errors (they sit at the far end of the track) and the same zoom of the truth's semantic
labels, into ``--out/occlusion_errors_<site>.jpg``. It prints per site the TP / FP / FN counts,
the precision / recall they give (checked against ``occlusion_scores`` and, where the score stage
ran, ``metrics/score/<bag>/metrics.json``), and what the truth shows at each hidden or falsely
flagged contact pixel: for a truly hidden point the class in front of it (its occluder: ground =
a crest or bank), for a false occlusion the non-ground classes within a few pixels above it.

``--labels DIR`` reads each bag's labels from ``DIR/<bag>/`` instead of the checkout's
``data/labels/<site>/<bag>/`` (e.g. what ``bench/bench_occlusion_methods.py`` wrote into
``<its --out>/labels/<method>``); the score stage's metrics.json is then not compared (it scored
the checkout's labels), and ``--tag`` names the labels in each picture's header.

    .venv/bin/python bench/occlusion_errors.py [--data /work/exp] [--out docs/images]
        [--labels DIR] [--tag TEXT] [--sites arroyo,mojave,redclay,meadow] [--frames 3]
        [--spacing-s 2]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "src")]

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from terrainrisk.core.ontology import BY_ID, palette  # noqa: E402
from terrainrisk.terrain.scoring import occlusion_scores  # noqa: E402

SITES = "arroyo,mojave,redclay,meadow"
KEYS = ["stamp_ns", "k", "wheel", "side"]
# BGR
COLOURS = {"TP": (0, 0, 255), "FP": (0, 230, 255), "FN": (255, 0, 255), "TN": (0, 200, 0)}
LEGEND = [
    ("TP", "hidden, flagged hidden"),
    ("FP", "false occlusion (visible, flagged hidden)"),
    ("FN", "missed occlusion (hidden, flagged visible)"),
    ("TN", "visible, flagged visible"),
]
SCALE = 1.25
ZOOM_MIN = 0.25  # the zoom shows at least this share of the image width


def scored_contacts(pred: pd.DataFrame, truth: pd.DataFrame) -> pd.DataFrame:
    """The score stage's scored contact points, one row each, with ``group`` TP/FP/FN/TN.

    ``occlusion_scores`` (terrainrisk.terrain.scoring) returns only the totals; this is its merge
    and selection, row by row, and ``main`` checks that the totals agree with it."""
    m = pred.merge(truth, on=KEYS, how="inner", suffixes=("", "_truth"))
    m = m[m["in_view"].astype(bool) & m["in_image"].astype(bool)].copy()
    p = m["occluded"].to_numpy(bool)
    t = ~m["visible"].to_numpy(bool)
    m["group"] = np.select([p & t, p & ~t, ~p & t], ["TP", "FP", "FN"], "TN")
    return m


def pick_frames(m: pd.DataFrame, n: int, spacing_ns: int) -> list[int]:
    """The ``n`` frames with the most errors, greedily, at least ``spacing_ns`` apart."""
    err = m[m["group"].isin(["FP", "FN"])].groupby("stamp_ns").size().sort_values(ascending=False)
    chosen: list[int] = []
    for stamp in err.index:
        if all(abs(int(stamp) - c) >= spacing_ns for c in chosen):
            chosen.append(int(stamp))
        if len(chosen) == n:
            break
    return sorted(chosen)


def _marker(img: np.ndarray, group: str, x: int, y: int, size: int = 6) -> None:
    c = COLOURS[group]
    if group == "TN":
        cv2.circle(img, (x, y), max(2, size // 3), c, -1, cv2.LINE_AA)
    elif group == "TP":
        cv2.drawMarker(img, (x, y), c, cv2.MARKER_TILTED_CROSS, int(1.5 * size), 2, cv2.LINE_AA)
    elif group == "FP":
        cv2.circle(img, (x, y), size, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.circle(img, (x, y), size, c, 2, cv2.LINE_AA)
    else:
        cv2.rectangle(img, (x - size, y - size), (x + size, y + size), (0, 0, 0), 3)
        cv2.rectangle(img, (x - size, y - size), (x + size, y + size), c, 2)


def _text(img: np.ndarray, s: str, org: tuple[int, int], scale: float = 0.5) -> None:
    """White text on a dark box (``org``: the box's top left corner)."""
    (w, h), base = cv2.getTextSize(s, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
    x, y = org
    cv2.rectangle(img, (x, y), (x + w + 6, y + h + base + 6), (30, 30, 30), -1)
    cv2.putText(img, s, (x + 3, y + h + 3), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1,
                cv2.LINE_AA)  # fmt: skip


def _labels_bgr(label: np.ndarray) -> np.ndarray:
    pal = np.array(palette(), np.uint8).reshape(256, 3)
    return cv2.cvtColor(pal[label], cv2.COLOR_RGB2BGR)


def _draw(img: np.ndarray, rows: pd.DataFrame, x0: float, y0: float, f: float, size: int) -> None:
    """The markers of ``rows`` on ``img``, a view of the image from (x0, y0) scaled by ``f``."""
    for g in ("TN", "TP", "FN", "FP"):  # errors on top
        for r in rows[rows["group"] == g].itertuples():
            _marker(img, g, int(round((r.u - x0) * f)), int(round((r.v - y0) * f)), size)


def zoom_box(rows: pd.DataFrame, w: int, h: int) -> tuple[int, int, int, int]:
    """A box (x0, y0, bw, bh) of the image's aspect around the frame's errors, at least
    ``ZOOM_MIN`` of the width and padded."""
    err = rows[rows["group"].isin(["FP", "FN"])]
    u0, u1, v0, v1 = err["u"].min(), err["u"].max(), err["v"].min(), err["v"].max()
    bw = max(ZOOM_MIN * w, (u1 - u0) + 30, ((v1 - v0) + 30) * w / h)
    bw = int(min(w, bw))
    bh = int(round(bw * h / w))
    x0 = int(np.clip((u0 + u1) / 2 - bw / 2, 0, w - bw))
    y0 = int(np.clip((v0 + v1) / 2 - bh / 2, 0, h - bh))
    return x0, y0, bw, bh


def render_frame(image: np.ndarray, label: np.ndarray, rows: pd.DataFrame, title: str) -> np.ndarray:  # fmt: skip
    """Camera image with the markers | zoom of it on the errors | the same zoom of the truth's
    semantic labels, and the title."""
    h, w = label.shape
    full = cv2.resize(image, None, fx=SCALE, fy=SCALE, interpolation=cv2.INTER_AREA)
    _draw(full, rows, 0, 0, SCALE, 5)
    x0, y0, bw, bh = zoom_box(rows, w, h)
    cv2.rectangle(full, (int(x0 * SCALE), int(y0 * SCALE)),
                  (int((x0 + bw) * SCALE), int((y0 + bh) * SCALE)), (255, 255, 255), 1)  # fmt: skip
    size = full.shape[1::-1]
    f = size[0] / bw
    zooms = []
    for base, interp in ((image, cv2.INTER_CUBIC), (_labels_bgr(label), cv2.INTER_NEAREST)):
        z = cv2.resize(base[y0 : y0 + bh, x0 : x0 + bw], size, interpolation=interp)
        _draw(z, rows, x0, y0, f, 7)
        zooms.append(z)
    _text(full, title, (4, 4))
    _text(zooms[0], f"zoom x{f:.1f}", (4, 4))
    _text(zooms[1], "zoom, truth: semantic labels", (4, 4))
    gap = np.full((full.shape[0], 4, 3), 255, np.uint8)
    return np.hstack([full, gap, zooms[0], gap, zooms[1]])


def legend(width: int, header: str) -> np.ndarray:
    strip = np.full((58, width, 3), 30, np.uint8)
    _text(strip, header, (4, 2), 0.55)
    x = 10
    for g, s in LEGEND:
        _marker(strip, g, x + 6, 42)
        text = f"{g}: {s}"
        cv2.putText(strip, text, (x + 18, 47), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1,
                    cv2.LINE_AA)  # fmt: skip
        x += 50 + cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.5, 1)[0][0]
    return strip


def _class_at(label: np.ndarray, u: float, v: float) -> int:
    h, w = label.shape
    return int(label[min(h - 1, max(0, int(v))), min(w - 1, max(0, int(u)))])


def _non_ground_above(label: np.ndarray, u: float, v: float, px: int = 4) -> str:
    """The first non-ground class (not sky) in a small window at and above the contact pixel."""
    h, w = label.shape
    u0, v0 = int(u), int(v)
    win = label[max(0, v0 - 2 * px) : min(h, v0 + 2), max(0, u0 - px) : min(w, u0 + px + 1)]
    ids = [int(c) for c in np.unique(win) if BY_ID[int(c)].group in ("vegetation", "other")]
    if not ids:
        return "none"
    # the most frequent of them in the window
    return BY_ID[max(ids, key=lambda c: int((win == c).sum()))].name


def describe_errors(m: pd.DataFrame, truth_labels: Path, tframes: pd.DataFrame) -> dict:
    """Per group, what the truth's label image shows at (TP, FN) or just above (FP) the pixel."""
    out: dict[str, dict[str, int]] = {"TP": {}, "FN": {}, "FP": {}}
    for stamp, rows in m[m["group"] != "TN"].groupby("stamp_ns"):
        label = cv2.imread(
            str(truth_labels / tframes.loc[stamp, "label_file"]), cv2.IMREAD_UNCHANGED
        )
        for r in rows.itertuples():
            if r.group == "FP":
                name = _non_ground_above(label, r.u, r.v)
            else:
                c = BY_ID[_class_at(label, r.u, r.v)]
                name = "ground (crest, bank)" if c.group == "ground" else c.name
            out[r.group][name] = out[r.group].get(name, 0) + 1
    return out


def _share(d: dict[str, int]) -> str:
    n = sum(d.values())
    items = sorted(d.items(), key=lambda kv: -kv[1])
    return ", ".join(f"{k} {v / n:.0%}" for k, v in items if v / n >= 0.02) if n else "-"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path("/work/exp"))
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "images")
    ap.add_argument("--sites", default=SITES)
    ap.add_argument("--frames", type=int, default=3)
    ap.add_argument("--spacing-s", type=float, default=2.0)
    ap.add_argument("--quality", type=int, default=85, help="JPEG quality")
    ap.add_argument("--labels", type=Path, default=None, help="labels of each bag in DIR/<bag>")
    ap.add_argument("--tag", default="", help="what the labels are, for the pictures' headers")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    for site in args.sites.split(","):
        bag = f"{site}_train"
        if args.labels is None:
            labels_dir = args.data / "data" / "labels" / site / bag
        else:
            labels_dir = args.labels / bag
        truth = args.data / "data" / "truth" / bag
        pred = pd.read_parquet(labels_dir / "contacts.parquet")
        tcontacts = pd.read_parquet(truth / "contacts.parquet")
        m = scored_contacts(pred, tcontacts)
        n = m["group"].value_counts().reindex(["TP", "FP", "FN", "TN"], fill_value=0)
        prec = n.TP / (n.TP + n.FP) if n.TP + n.FP else None
        rec = n.TP / (n.TP + n.FN) if n.TP + n.FN else None
        ref = occlusion_scores(pred, tcontacts)
        assert (ref["occluded_precision"], ref["occluded_recall"]) == (prec, rec), (ref, prec, rec)
        mfile = args.data / "metrics" / "score" / bag / "metrics.json"
        if args.labels is not None:
            check = f"labels of {labels_dir}; occlusion_scores agrees"
        elif mfile.is_file():
            lab = json.loads(mfile.read_text())["labels"]
            agree = (lab["occluded_precision"], lab["occluded_recall"]) == (prec, rec)
            check = f"metrics/score: {lab['occluded_precision']:.3f} / {lab['occluded_recall']:.3f}"
            check += " (equal)" if agree else " (DIFFERENT: labels re-run after score?)"
        else:
            check = (
                "metrics/score: none for this bag (score stage not run); occlusion_scores agrees"
            )
        print(f"{site}: TP {n.TP}  FP {n.FP}  FN {n.FN}  TN {n.TN}  "
              f"precision {prec:.3f}  recall {rec:.3f}  [{check}]")  # fmt: skip

        tframes = pd.read_parquet(truth / "frames.parquet").set_index("stamp_ns")
        kinds = describe_errors(m, truth, tframes)
        print(f"  in front of TP (truth class at the pixel): {_share(kinds['TP'])}")
        print(f"  in front of FN (truth class at the pixel): {_share(kinds['FN'])}")
        print(f"  near FP (non-ground class just above):     {_share(kinds['FP'])}")
        far, err = m["z_cam"] > 20.0, m["group"].isin(["FP", "FN"])
        print(f"  beyond 20 m: {far[err].mean():.0%} of the errors, {far.mean():.0%} of the scored "
              f"points; error rate {err[far].mean():.3f} there, {err[~far].mean():.3f} nearer")  # fmt: skip
        for g in ("TP", "FP", "FN"):
            s = m[m["group"] == g]
            if len(s):
                print(f"  {g}: median range {s['z_cam'].median():.1f} m, "
                      f"k (0.1 s steps ahead) median {s['k'].median():.0f}")  # fmt: skip

        lframes = pd.read_parquet(labels_dir / "frames.parquet").set_index("stamp_ns")
        t0 = int(json.loads((truth / "meta.json").read_text())["start_time_ns"])  # bag start
        tiles = []
        for stamp in pick_frames(m, args.frames, int(args.spacing_s * 1e9)):
            rows = m[m["stamp_ns"] == stamp]
            c = rows["group"].value_counts()
            image = cv2.imread(str(labels_dir / lframes.loc[stamp, "image_file"]))
            label = cv2.imread(str(truth / tframes.loc[stamp, "label_file"]), cv2.IMREAD_UNCHANGED)
            title = (f"{site} {stamp} (t {(stamp - t0) / 1e9:.2f} s): TP {c.get('TP', 0)} "
                     f"FP {c.get('FP', 0)} FN {c.get('FN', 0)}")  # fmt: skip
            tiles.append(render_frame(image, label, rows, title))
            print(f"  frame {stamp}: TP {c.get('TP', 0)} FP {c.get('FP', 0)} FN {c.get('FN', 0)}")
        sep = np.full((6, tiles[0].shape[1], 3), 255, np.uint8)
        tag = f", {args.tag}" if args.tag else ""
        header = (f"{site} ({bag}{tag}): occluded-flag precision {prec:.3f}, recall {rec:.3f} "
                  f"(TP {n.TP}, FP {n.FP}, FN {n.FN}); {len(tiles)} frames with the most errors")  # fmt: skip
        body = [legend(tiles[0].shape[1], header)]
        for t in tiles:
            body += [sep, t]
        path = args.out / f"occlusion_errors_{site}.jpg"
        cv2.imwrite(str(path), np.vstack(body), [cv2.IMWRITE_JPEG_QUALITY, args.quality])
        print(f"  wrote {path} ({path.stat().st_size / 1024:.0f} KB)")


if __name__ == "__main__":
    main()
