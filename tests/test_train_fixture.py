"""Tiny label folders in the labels stage's layout, for the model and train tests.

``make_site`` is imported by the other test_model*/test_train* files; the tests here check that the
fixture itself follows the input contract.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pandas as pd


def make_frame(
    rng: np.random.Generator, h: int, w: int, shift: int
) -> tuple[np.ndarray, np.ndarray]:
    """A synthetic RGB frame (sky, green bush texture, brown trail) and a trapezoid trail mask."""
    yy, xx = np.mgrid[0:h, 0:w]
    img = np.empty((h, w, 3), np.float32)
    img[:] = (150, 110, 70)  # trail
    horizon = h // 3
    img[yy < horizon] = (140, 180, 230)  # sky
    bush = (yy >= horizon) & ((xx + shift) % w < w // 4)
    img[bush] = (40, 120, 40)
    img += rng.normal(0, 12, size=img.shape) * (bush[..., None] * 2 + 0.5)
    img = np.clip(img, 0, 255).astype(np.uint8)
    mask = np.zeros((h, w), np.uint8)
    poly = np.array(
        [[w // 3, h - 1], [2 * w // 3, h - 1], [w // 2 + 4, horizon + 4], [w // 2 - 4, horizon + 4]]
    )
    cv2.fillPoly(mask, [poly.astype(np.int32)], 255)
    return img, mask


def make_site(
    root: Path,
    bags: tuple[str, ...] = ("bag_a",),
    n: int = 8,
    size: tuple[int, int] = (60, 96),
    unusable: int = 0,
    empty: int = 0,
    seed: int = 0,
) -> Path:
    """Write ``root/<bag>/frames.parquet`` + images/ + masks/ for each bag; return ``root``.

    The first ``unusable`` frames of each bag get ``usable=False``; the next ``empty`` frames get an
    empty mask (mask_share 0).
    """
    rng = np.random.default_rng(seed)
    h, w = size
    for b, bag in enumerate(bags):
        d = root / bag
        (d / "images").mkdir(parents=True)
        (d / "masks").mkdir()
        rows = []
        for i in range(n):
            stamp = 1_700_000_000_000_000_000 + b * 10**12 + i * 100_000_000
            img, mask = make_frame(rng, h, w, shift=3 * i)
            if unusable <= i < unusable + empty:
                mask[:] = 0
            cv2.imwrite(str(d / f"images/{stamp}.jpg"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
            cv2.imwrite(str(d / f"masks/{stamp}.png"), mask)
            rows.append(
                {
                    "stamp_ns": np.int64(stamp),
                    "image_file": f"images/{stamp}.jpg",
                    "mask_file": f"masks/{stamp}.png",
                    "mask_share": float((mask > 0).mean()),
                    "usable": i >= unusable,
                    "flags": "" if i >= unusable else "pose_gap",
                }
            )
        pd.DataFrame(rows).to_parquet(d / "frames.parquet", index=False)
    return root


def test_fixture_follows_contract(tmp_path: Path) -> None:
    root = make_site(tmp_path / "site", bags=("a", "b"), n=3, unusable=1)
    for bag in ("a", "b"):
        df = pd.read_parquet(root / bag / "frames.parquet")
        assert list(df.columns) == [
            "stamp_ns",
            "image_file",
            "mask_file",
            "mask_share",
            "usable",
            "flags",
        ]
        assert df["stamp_ns"].dtype == np.int64
        assert df["usable"].tolist() == [False, True, True]
        img = cv2.imread(str(root / bag / df["image_file"][1]))
        mask = cv2.imread(str(root / bag / df["mask_file"][1]), cv2.IMREAD_GRAYSCALE)
        assert img.shape[:2] == mask.shape == (60, 96)
        assert set(np.unique(mask)) <= {0, 255}
        assert abs(df["mask_share"][1] - (mask > 0).mean()) < 1e-12
