"""The synthetic sites' semantic classes and how evaluation groups them.

Label images are uint8 PNGs of these ids. ``group`` is what evaluation uses: ``ground`` pixels are
the negatives of the ROC, ``vegetation`` the positives; ``other`` (rocks, logs) and ``ignore``
(sky, the vehicle, void) take no part in Ground % / Vegetation % / AUROC.
"""

from __future__ import annotations

from dataclasses import dataclass

GROUPS = ("ground", "vegetation", "other", "ignore")


@dataclass(frozen=True)
class SemanticClass:
    id: int
    name: str
    color: tuple[int, int, int]
    group: str


CLASSES: tuple[SemanticClass, ...] = (
    SemanticClass(0, "sky", (135, 190, 235), "ignore"),
    SemanticClass(1, "trail", (170, 120, 80), "ground"),
    SemanticClass(2, "gravel", (150, 150, 150), "ground"),
    SemanticClass(3, "sand", (230, 200, 140), "ground"),
    SemanticClass(4, "hardpack", (190, 160, 120), "ground"),
    SemanticClass(5, "bush", (40, 140, 40), "vegetation"),
    SemanticClass(6, "tree", (20, 90, 20), "vegetation"),
    SemanticClass(7, "grass", (150, 220, 80), "vegetation"),
    SemanticClass(8, "rock", (110, 70, 140), "other"),
    SemanticClass(9, "log", (120, 60, 20), "other"),
    SemanticClass(10, "vehicle", (230, 30, 30), "ignore"),
    SemanticClass(255, "void", (0, 0, 0), "ignore"),
)

BY_NAME = {c.name: c for c in CLASSES}
BY_ID = {c.id: c for c in CLASSES}


def class_id(name: str) -> int:
    """The id of a class by name (KeyError names the known classes)."""
    try:
        return BY_NAME[name].id
    except KeyError:
        raise KeyError(f"unknown class '{name}'; known: {', '.join(BY_NAME)}") from None


def ids_in_group(group: str) -> list[int]:
    """Class ids that evaluation counts in ``group`` (ground, vegetation, other, ignore)."""
    if group not in GROUPS:
        raise KeyError(f"unknown group '{group}'; known: {', '.join(GROUPS)}")
    return [c.id for c in CLASSES if c.group == group]


def palette() -> list[int]:
    """A 256-entry flat RGB palette for colouring label images."""
    pal = [0] * (256 * 3)
    for c in CLASSES:
        pal[c.id * 3 : c.id * 3 + 3] = list(c.color)
    return pal


def to_classes_yaml() -> dict:
    """The class mapping as written into a test set's ``classes.yaml``."""
    return {
        "classes": [
            {"id": c.id, "name": c.name, "color": list(c.color), "group": c.group} for c in CLASSES
        ]
    }
