"""Training frames of one site: the labels stage's images and masks, filtered, split and resized.

Input layout (written by the ``labels`` stage): ``<labels>/<bag_id>/frames.parquet`` with columns
``stamp_ns`` (int64), ``image_file``, ``mask_file`` (str, relative to the bag folder),
``mask_share`` (float), ``usable`` (bool), ``flags`` (str); images are RGB JPEGs and masks uint8
PNGs (0 / 255, 255 = driven and visible) of the same size.
"""

from __future__ import annotations

import hashlib
import logging
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import torch
from torch.utils.data import Dataset

from terrainrisk.core.errors import ConfigError, InputError

log = logging.getLogger(__name__)

FRAME_COLUMNS = ("stamp_ns", "image_file", "mask_file", "mask_share", "usable")
SPLITS = ("random", "time_blocks")


@dataclass
class SiteFrames:
    """The usable frames of a site and what was left out.

    Attributes:
        frames: one row per usable frame, sorted by (bag, stamp_ns), with columns ``bag``,
            ``stamp_ns``, ``image_path``, ``mask_path`` (absolute), ``mask_share``.
        skipped: counts of left-out frames by reason (``unusable``, ``small_mask``).
        total: number of frames in the tables.
        tables_sha256: bag id -> sha256 of its frames.parquet (provenance).
    """

    frames: pd.DataFrame
    skipped: dict[str, int] = field(default_factory=dict)
    total: int = 0
    tables_sha256: dict[str, str] = field(default_factory=dict)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def load_site_frames(labels_dir: str | Path, site: str, min_mask_share: float) -> SiteFrames:
    """Read every bag's ``frames.parquet`` under ``labels_dir`` and keep the usable frames.

    A frame is left out when ``usable`` is False or ``mask_share < min_mask_share`` (an empty
    mask always is).

    Raises:
        InputError: the folder or a table is missing or malformed, a listed file is missing, or
            the site has no usable frames (the message names the site and why).
    """
    root = Path(labels_dir)
    if not root.is_dir():
        raise InputError(
            f"site '{site}': labels folder {root} not found (expected one subfolder per bag)"
        )
    bags = sorted(p for p in root.iterdir() if p.is_dir() and (p / "frames.parquet").is_file())
    if not bags:
        found = sorted(p.name for p in root.iterdir())
        raise InputError(
            f"site '{site}': no bag folder with frames.parquet under {root}; found {found or 'nothing'}"
        )
    parts, shas = [], {}
    total = unusable = small = 0
    for bag in bags:
        table = bag / "frames.parquet"
        try:
            df = pd.read_parquet(table)
        except Exception as exc:
            raise InputError(
                f"site '{site}': {table} is not a readable Parquet table: {exc}"
            ) from exc
        missing = [c for c in FRAME_COLUMNS if c not in df.columns]
        if missing:
            raise InputError(
                f"site '{site}': {table} lacks columns {missing}; found {list(df.columns)}"
            )
        shas[bag.name] = _sha256(table)
        total += len(df)
        usable = df["usable"].astype(bool).to_numpy()
        share = df["mask_share"].astype(float).to_numpy()
        big = (share >= min_mask_share) & (share > 0)
        unusable += int((~usable).sum())
        small += int((usable & ~big).sum())
        keep = df[usable & big]
        parts.append(
            pd.DataFrame(
                {
                    "bag": bag.name,
                    "stamp_ns": keep["stamp_ns"].astype("int64").to_numpy(),
                    "image_path": [str(bag / f) for f in keep["image_file"]],
                    "mask_path": [str(bag / f) for f in keep["mask_file"]],
                    "mask_share": keep["mask_share"].astype(float).to_numpy(),
                }
            )
        )
    frames = pd.concat(parts, ignore_index=True).sort_values(["bag", "stamp_ns"], kind="stable")
    frames = frames.reset_index(drop=True)
    skipped = {"unusable": unusable, "small_mask": small}
    if frames.empty:
        why = (
            "the tables list no frames"
            if total == 0
            else f"all {total} frames were left out ({unusable} flagged unusable, {small} with a mask "
            f"share below train.min_mask_share={min_mask_share})"
        )
        raise InputError(f"site '{site}': no usable training frames in {root}: {why}")
    for col in ("image_path", "mask_path"):
        absent = [p for p in frames[col] if not Path(p).is_file()]
        if absent:
            raise InputError(
                f"site '{site}': {len(absent)} files listed in frames.parquet are missing, "
                f"e.g. {absent[0]}"
            )
    log.info(
        "site %s: %d bags, %d frames, %d usable, left out %d unusable and %d with small masks",
        site, len(bags), total, len(frames), unusable, small,
    )  # fmt: skip
    return SiteFrames(frames=frames, skipped=skipped, total=total, tables_sha256=shas)


def split_frames(
    frames: pd.DataFrame, val_fraction: float, seed: int, mode: str = "random", blocks: int = 10
) -> tuple[np.ndarray, np.ndarray]:
    """Split frame indices into train and validation.

    ``random``: a seeded permutation, the first ``round(val_fraction * N)`` go to validation.
    ``time_blocks``: the frames (sorted by bag, time) are cut into ``blocks`` contiguous blocks and
    whole blocks are drawn at random for validation until ``val_fraction`` is reached, so that
    near-duplicate neighbours do not sit on both sides of the split.

    Returns:
        (train_idx, val_idx), sorted int64 arrays; both non-empty.

    Raises:
        InputError: fewer than 2 frames.
        ConfigError: unknown mode or a fraction outside (0, 1).
    """
    n = len(frames)
    if mode not in SPLITS:
        raise ConfigError(f"params 'train.split': expected one of {list(SPLITS)}, found '{mode}'")
    if not 0.0 < val_fraction < 1.0:
        raise ConfigError(f"params 'train.val_fraction': expected in (0, 1), found {val_fraction}")
    if n < 2:
        raise InputError(
            f"need at least 2 usable frames to split into train and validation, found {n}"
        )
    rng = np.random.default_rng(seed)
    n_val = min(max(1, round(val_fraction * n)), n - 1)
    if mode == "random":
        val = rng.permutation(n)[:n_val]
    else:
        chunks = [c for c in np.array_split(np.arange(n), min(max(2, blocks), n)) if len(c)]
        val_parts, count = [], 0
        for k in rng.permutation(len(chunks)):
            if count >= n_val:
                break
            val_parts.append(chunks[k])
            count += len(chunks[k])
        val = np.concatenate(val_parts)
        if len(val) >= n:  # every block drawn: give one block back to training
            val = np.concatenate(val_parts[:-1])
    is_val = np.zeros(n, dtype=bool)
    is_val[val] = True
    return np.flatnonzero(~is_val).astype(np.int64), np.flatnonzero(is_val).astype(np.int64)


def read_rgb(path: str | Path) -> np.ndarray:
    """Read an image file as uint8 RGB (H, W, 3)."""
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise InputError(f"image {path} could not be read (expected a JPEG/PNG colour image)")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def resize_rgb(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Resize uint8 RGB (h, w, 3) to (H, W) = ``size`` with area averaging."""
    h, w = size
    if img.shape[:2] == (h, w):
        return img
    return cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)


class FramesDataset(Dataset):
    """Frames and masks resized to the model input.

    Items are ``(image, mask, index)``: image float32 (3, H, W) in [0, 1], mask float32 (1, H, W)
    in {0, 1} (nearest-neighbour resize), and the frame's index in ``frames`` (used to seed the
    latent noise per sample).

    Args:
        frames: table from :func:`load_site_frames`.
        indices: which rows to serve.
        input_size: (H, W).
        cache: keep decoded, resized frames in memory (per process/worker).
    """

    def __init__(
        self,
        frames: pd.DataFrame,
        indices: np.ndarray,
        input_size: tuple[int, int],
        cache: bool = True,
    ) -> None:
        self.images = frames["image_path"].to_numpy()
        self.masks = frames["mask_path"].to_numpy()
        self.indices = np.asarray(indices, dtype=np.int64)
        self.input_size = (int(input_size[0]), int(input_size[1]))
        self.cache = cache
        self._store: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def __len__(self) -> int:
        return len(self.indices)

    def load(self, row: int) -> tuple[np.ndarray, np.ndarray]:
        """uint8 RGB (H, W, 3) and bool mask (H, W) of frame ``row`` at the input size."""
        if row in self._store:
            return self._store[row]
        img = read_rgb(self.images[row])
        mask = cv2.imread(str(self.masks[row]), cv2.IMREAD_GRAYSCALE)
        if mask is None:
            raise InputError(f"mask {self.masks[row]} could not be read (expected a uint8 PNG)")
        if mask.shape != img.shape[:2]:
            raise InputError(
                f"mask {self.masks[row]} is {mask.shape[1]}x{mask.shape[0]}, but its image "
                f"{self.images[row]} is {img.shape[1]}x{img.shape[0]}"
            )
        h, w = self.input_size
        img = resize_rgb(img, (h, w))
        mask = cv2.resize(mask, (w, h), interpolation=cv2.INTER_NEAREST) > 127
        if self.cache:
            self._store[row] = (img, mask)
        return img, mask

    def __getitem__(self, i: int) -> tuple[torch.Tensor, torch.Tensor, int]:
        row = int(self.indices[i])
        img, mask = self.load(row)
        image = torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1))).float() / 255.0
        m = torch.from_numpy(mask.astype(np.float32))[None]
        return image, m, row
