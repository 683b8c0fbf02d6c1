"""The vehicle: its wheels' contact points in base_link and the schema of the ``vehicle`` params.

One definition serves the labels (projected contact lines), the clouds (the body box) and the
simulator's truth, so that prediction and truth cannot disagree on which point is which.
base_link is the centre of the rear axle on the ground (x forward, y left, z up).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from terrainrisk.core.errors import ConfigError

WHEELS = ("front_left", "front_right", "rear_left", "rear_right")


def wheel_centre(wheelbase: float, track: float, wheel: str) -> tuple[float, float]:
    """(x, y) of a wheel's contact centre in base_link."""
    x = wheelbase if wheel.startswith("front") else 0.0
    y = track / 2 if wheel.endswith("left") else -track / 2
    return x, y


def wheel_contact_points(
    wheelbase: float, track: float, tyre_width: float, wheels: list[str]
) -> np.ndarray:
    """(len(wheels), 2, 3) contact points in base_link: per wheel the two edges of the tyre,
    side 0 inner (toward the centre line), side 1 outer."""
    out = []
    for w in wheels:  # a handful of wheels
        x, y = wheel_centre(wheelbase, track, w)
        half = np.sign(y) * tyre_width / 2
        out.append([[x, y - half, 0.0], [x, y + half, 0.0]])
    return np.asarray(out, float).reshape(len(wheels), 2, 3)


@dataclass
class VehicleGeometry:
    wheelbase: float
    track: float
    tyre_width: float
    body_box_min: list[float]
    body_box_max: list[float]
    projected_wheels: list[str]

    def validate(self) -> None:
        for key in ("wheelbase", "track", "tyre_width"):
            if getattr(self, key) <= 0:
                raise ConfigError(
                    f"params 'vehicle.{key}' must be positive, got {getattr(self, key)}"
                )
        unknown = [w for w in self.projected_wheels if w not in WHEELS]
        if unknown or not self.projected_wheels:
            raise ConfigError(
                f"params 'vehicle.projected_wheels': {unknown or 'empty'}; expected some of {', '.join(WHEELS)}"
            )
        pts = self.contact_points().reshape(-1, 3)
        lo, hi = np.asarray(self.body_box_min), np.asarray(self.body_box_max)
        if np.any(pts[:, :2] < lo[:2] - 0.5) or np.any(pts[:, :2] > hi[:2] + 0.5):
            raise ConfigError(
                "params 'vehicle': wheels lie outside the vehicle's body_box (check wheelbase, track, body_box)"
            )

    def contact_points(self) -> np.ndarray:
        """(W, 2, 3) contact points of the projected wheels (see :func:`wheel_contact_points`)."""
        return wheel_contact_points(
            self.wheelbase, self.track, self.tyre_width, self.projected_wheels
        )


@dataclass
class BodyBox:
    min: list[float] = field(default_factory=lambda: [-0.6, -0.85, 0.0])
    """box corner (m, base_link)"""
    max: list[float] = field(default_factory=lambda: [3.3, 0.85, 2.1])
    """opposite corner (m, base_link)"""


@dataclass
class VehicleConfig:
    """Schema of the ``vehicle`` params section (conf/vehicle/), read by labels, clouds, score and
    the simulator. Defaults are those of conf/vehicle/rzr.yaml (a test keeps them equal)."""

    name: str = "polaris_rzr_s4_1000"
    """vehicle name"""
    wheelbase: float = 2.67
    """rear to front axle (m)"""
    track: float = 1.52
    """between the tyres' centre lines (m)"""
    tyre_width: float = 0.25
    """tyre width (m): the two contact points of a wheel are this far apart"""
    body_box: BodyBox = field(default_factory=BodyBox)
    """the vehicle body in base_link: the clouds stage removes LiDAR returns inside it, the
    simulator casts the vehicle's shadow with it"""
    projected_wheels: list[str] = field(default_factory=lambda: ["front_left", "front_right"])
    """wheels whose contact lines are projected"""

    def validate(self) -> None:
        if self.wheelbase <= 0:
            raise ConfigError(f"params 'vehicle.wheelbase' must be > 0, got {self.wheelbase}")
        if not self.track > self.tyre_width > 0:
            raise ConfigError(
                f"params 'vehicle.track' must exceed tyre_width > 0, got {self.track}, {self.tyre_width}"
            )
        bad = [w for w in self.projected_wheels if w not in WHEELS]
        if bad:
            raise ConfigError(
                f"params 'vehicle.projected_wheels': unknown {bad}; known: {', '.join(WHEELS)}"
            )

    def geometry(self) -> VehicleGeometry:
        g = VehicleGeometry(
            self.wheelbase,
            self.track,
            self.tyre_width,
            list(self.body_box.min),
            list(self.body_box.max),
            list(self.projected_wheels),
        )
        g.validate()
        return g
