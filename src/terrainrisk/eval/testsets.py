"""Labelled test sets: images, semantic label images, optional shadow masks and a class mapping.

A test set is a folder::

    index.parquet   image_file, label_file, shadow_file (nullable); str paths relative to the folder
    images/*.jpg    RGB camera images
    labels/*.png    uint8 class ids, the size of their image (unless label resizing is allowed)
    shadow/*.png    optional, uint8 0/255: ground pixels in a cast shadow (synthetic sets)
    classes.yaml    {classes: [{id, name, color: [r, g, b], group}]}, group in
                    ground / vegetation / other / ignore

Real sets (RELLIS-3D, RUGD style) may have no ``index.parquet``: images and labels are then paired
by file stem (``images/<stem>.jpg|png`` with ``labels/<stem>.png``). The class mapping may come
from the configuration instead of ``classes.yaml``: ``{ground: [ids], vegetation: [ids],
other: [ids], ignore: [ids]}``. Label ids in neither are counted and ignored by the evaluation.
"""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import yaml

from terrainrisk.core.errors import ConfigError, InputError
from terrainrisk.core.ontology import BY_ID, GROUPS

log = logging.getLogger(__name__)

#: Group codes in the lookup table built by ``ClassMap.lut``; UNKNOWN marks ids not in the map.
GROUND, VEGETATION, OTHER, IGNORE, UNKNOWN = 0, 1, 2, 3, 4
GROUP_CODE = {"ground": GROUND, "vegetation": VEGETATION, "other": OTHER, "ignore": IGNORE}
#: Colours of groups, for ids that have no class colour of their own.
GROUP_COLOR = {
    "ground": (170, 120, 80),
    "vegetation": (40, 140, 40),
    "other": (110, 70, 140),
    "ignore": (0, 0, 0),
}
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")


@dataclass(frozen=True)
class ClassMap:
    """Which label ids are ground, vegetation, other or ignored; with names and colours."""

    groups: dict[int, str]
    names: dict[int, str]
    colors: dict[int, tuple[int, int, int]]
    source: str

    def lut(self) -> np.ndarray:
        """A 256-entry uint8 table: label id -> group code (UNKNOWN for ids not in the map)."""
        table = np.full(256, UNKNOWN, np.uint8)
        for cid, group in self.groups.items():
            table[cid] = GROUP_CODE[group]
        return table

    def palette(self) -> np.ndarray:
        """A (256, 3) uint8 RGB table for colouring label images (unknown ids magenta)."""
        pal = np.tile(np.array([255, 0, 255], np.uint8), (256, 1))
        for cid, color in self.colors.items():
            pal[cid] = color
        return pal

    def ids(self, group: str) -> list[int]:
        return sorted(c for c, g in self.groups.items() if g == group)


def class_map_from_config(mapping: Mapping[str, Sequence[int]], source: str) -> ClassMap:
    """A class map from ``{group: [ids]}`` configuration (ids 0..255, each in one group only)."""
    groups: dict[int, str] = {}
    for group, ids in mapping.items():
        if group not in GROUPS:
            raise ConfigError(
                f"{source}: unknown group '{group}'; expected one of {', '.join(GROUPS)}"
            )
        for cid in ids:
            if not isinstance(cid, int) or not 0 <= cid <= 255:
                raise ConfigError(f"{source}.{group}: label id {cid!r} is not an integer in 0..255")
            if cid in groups and groups[cid] != group:
                raise ConfigError(
                    f"{source}: label id {cid} is in both '{groups[cid]}' and '{group}'"
                )
            groups[cid] = group
    if not groups:
        raise ConfigError(
            f"{source}: the class map is empty; expected {{ground: [ids], vegetation: [ids]}}"
        )
    names = {c: BY_ID[c].name if c in BY_ID else f"id{c}" for c in groups}
    colors = {c: GROUP_COLOR[g] for c, g in groups.items()}
    return ClassMap(groups=groups, names=names, colors=colors, source=source)


def read_classes_yaml(path: Path) -> ClassMap:
    """Read a test set's ``classes.yaml``."""
    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise InputError(f"{path}: cannot read the class mapping: {exc}") from exc
    if not isinstance(doc, dict) or not isinstance(doc.get("classes"), list):
        raise InputError(
            f"{path}: expected a mapping with a 'classes' list, found {type(doc).__name__}"
        )
    groups, names, colors = {}, {}, {}
    for i, entry in enumerate(doc["classes"]):
        try:
            cid, group = int(entry["id"]), str(entry["group"])
            name = str(entry.get("name", f"id{cid}"))
            color = tuple(int(v) for v in entry.get("color", GROUP_COLOR.get(group, (0, 0, 0))))
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"{path}: classes[{i}] needs id and group, found {entry!r}") from exc
        if group not in GROUPS:
            raise InputError(
                f"{path}: classes[{i}] (id {cid}) has group '{group}'; expected one of {', '.join(GROUPS)}"
            )
        if not 0 <= cid <= 255 or len(color) != 3:
            raise InputError(
                f"{path}: classes[{i}]: id must be 0..255 and color [r, g, b], found {entry!r}"
            )
        groups[cid], names[cid], colors[cid] = group, name, color
    return ClassMap(groups=groups, names=names, colors=colors, source=str(path))


@dataclass(frozen=True)
class Sample:
    """One test image: paths of the image, its label image and its optional shadow mask."""

    name: str
    image: Path
    label: Path
    shadow: Path | None


@dataclass(frozen=True)
class TestSet:
    """A test set's samples, class map and identity (sha256 of its index)."""

    __test__ = False  # not a pytest class

    root: Path
    samples: list[Sample]
    class_map: ClassMap
    index_sha256: str
    index_source: str


def open_testset(root: str | Path, class_map: Mapping[str, Sequence[int]] | None = None) -> TestSet:
    """Open a test set folder.

    Args:
        root: the folder.
        class_map: ``{group: [ids]}`` from the configuration; when given it replaces the folder's
            ``classes.yaml``, which is otherwise required.
    """
    root = Path(root)
    if not root.is_dir():
        raise InputError(f"test set folder {root} not found")
    if class_map:
        cmap = class_map_from_config(class_map, source="class_map (config)")
    elif (root / "classes.yaml").is_file():
        cmap = read_classes_yaml(root / "classes.yaml")
    else:
        raise InputError(
            f"test set {root} has no classes.yaml and no class_map is configured; "
            "expected one of them (see README, 'Test sets')"
        )
    index = root / "index.parquet"
    if index.is_file():
        samples, digest = _from_index(root, index), _sha256(index.read_bytes())
        source = "index.parquet"
    else:
        samples = _by_stem(root)
        listing = "\n".join(
            f"{s.image.relative_to(root)}\t{s.label.relative_to(root)}" for s in samples
        )
        digest, source = _sha256(listing.encode()), "stems"
    if not samples:
        raise InputError(f"test set {root} has no images (index.parquet or images/ + labels/)")
    log.info(
        "test set %s: %d images (%s), classes from %s", root, len(samples), source, cmap.source
    )
    return TestSet(
        root=root, samples=samples, class_map=cmap, index_sha256=digest, index_source=source
    )


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _from_index(root: Path, index: Path) -> list[Sample]:
    try:
        df = pd.read_parquet(index)
    except Exception as exc:  # pyarrow raises several types for a bad file
        raise InputError(f"{index}: not a readable Parquet table: {exc}") from exc
    missing = [c for c in ("image_file", "label_file") if c not in df.columns]
    if missing:
        raise InputError(
            f"{index}: missing column(s) {', '.join(missing)}; found {', '.join(map(str, df.columns))}"
        )
    shadows = df["shadow_file"] if "shadow_file" in df.columns else pd.Series([None] * len(df))
    samples = []
    for img, lab, sh in zip(df["image_file"], df["label_file"], shadows, strict=True):
        shadow = (
            None
            if sh is None or (isinstance(sh, float) and np.isnan(sh)) or sh == ""
            else root / str(sh)
        )
        s = Sample(
            name=Path(str(img)).stem, image=root / str(img), label=root / str(lab), shadow=shadow
        )
        for p in (s.image, s.label, s.shadow):
            if p is not None and not p.is_file():
                raise InputError(
                    f"{index}: lists {p.relative_to(root)}, which does not exist in {root}"
                )
        samples.append(s)
    return samples


def _by_stem(root: Path) -> list[Sample]:
    img_dir, lab_dir = root / "images", root / "labels"
    if not img_dir.is_dir() or not lab_dir.is_dir():
        raise InputError(f"test set {root} has no index.parquet and no images/ + labels/ folders")
    images = {p.stem: p for p in sorted(img_dir.iterdir()) if p.suffix.lower() in IMAGE_SUFFIXES}
    labels = {p.stem: p for p in sorted(lab_dir.iterdir()) if p.suffix.lower() == ".png"}
    unpaired = sorted(set(images) ^ set(labels))
    if unpaired:
        log.warning(
            "test set %s: %d file(s) without a partner skipped (e.g. %s)",
            root,
            len(unpaired),
            ", ".join(unpaired[:5]),
        )
    shadow_dir = root / "shadow"
    out = []
    for stem in sorted(set(images) & set(labels)):
        sh = shadow_dir / f"{stem}.png"
        out.append(Sample(stem, images[stem], labels[stem], sh if sh.is_file() else None))
    return out


def read_sample(
    sample: Sample, label_resize: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Read one sample: RGB image (H, W, 3) uint8, label ids (h, w) uint8, shadow (h, w) bool.

    Args:
        sample: the sample.
        label_resize: allow a label image of another size than its image (the documented mapping:
            both cover the same field of view). Otherwise a size mismatch is an InputError.
    """
    bgr = cv2.imread(str(sample.image), cv2.IMREAD_COLOR)
    if bgr is None:
        raise InputError(f"{sample.image}: not a readable image")
    label = cv2.imread(str(sample.label), cv2.IMREAD_UNCHANGED)
    if label is None:
        raise InputError(f"{sample.label}: not a readable label image")
    if label.ndim != 2 or label.dtype != np.uint8:
        raise InputError(
            f"{sample.label}: expected a single-channel uint8 label image of class ids, "
            f"found shape {label.shape} dtype {label.dtype}"
        )
    if label.shape != bgr.shape[:2] and not label_resize:
        raise InputError(
            f"{sample.label}: label size {label.shape[1]}x{label.shape[0]} differs from its image "
            f"{sample.image.name} ({bgr.shape[1]}x{bgr.shape[0]}); set label_resize: true if the "
            "labels cover the same view at another resolution"
        )
    shadow = None
    if sample.shadow is not None:
        sh = cv2.imread(str(sample.shadow), cv2.IMREAD_GRAYSCALE)
        if sh is None:
            raise InputError(f"{sample.shadow}: not a readable shadow mask")
        if sh.shape != label.shape:
            raise InputError(
                f"{sample.shadow}: shadow mask size {sh.shape[1]}x{sh.shape[0]} differs from its "
                f"label image ({label.shape[1]}x{label.shape[0]})"
            )
        shadow = sh > 127
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), label, shadow
