"""The labels horizon in time and in distance travelled, and the minimum speed, on a drive that
stops and starts (README "Data layout": flags ``slow`` and ``horizon_short``)."""

from __future__ import annotations

import numpy as np
import pytest

from terrainrisk.core.errors import ConfigError
from terrainrisk.io.poses import PoseInterpolator
from terrainrisk.terrain.labelling import LabelsConfig, _recorded_params
from terrainrisk.terrain.labels import path_length, speed_ahead, trajectory_ahead

NS = 1_000_000_000
T0 = 1_700_000_000 * NS


def stop_and_go() -> PoseInterpolator:
    """5 m/s for 3 s (15 m), standing 3 s, then 1 m/s for 4 s (to 19 m at t = 10 s), at 20 Hz."""
    t = np.arange(0, 10.0001, 0.05)
    x = np.where(t < 3, 5 * t, np.where(t < 6, 15.0, 15.0 + (t - 6)))
    pos = np.stack([x, np.zeros_like(x), np.zeros_like(x)], 1)
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (len(t), 1))
    return PoseInterpolator(T0 + np.round(t * NS).astype(np.int64), pos, quat, max_gap_ns=NS // 2)


def at(s: float) -> int:
    return T0 + int(round(s * NS))


def test_time_horizon_is_the_paper_default():
    T, reached = trajectory_ahead(stop_and_go(), at(0), 0.1, 4.0, None)
    assert len(T) == 41 and reached
    assert path_length(T)[-1] == pytest.approx(15.0)  # 3 s driving, 1 s standing


def test_distance_horizon_ends_where_the_distance_is_driven():
    poses = stop_and_go()
    T, reached = trajectory_ahead(poses, at(0), 0.1, None, 10.0)
    assert reached and len(T) == 21 and path_length(T)[-1] == pytest.approx(10.0)
    # across the stop: 2.5 m to it, 3 s standing, 0.5 m after it at 1 m/s -> 4 s ahead
    T, reached = trajectory_ahead(poses, at(2.5), 0.1, None, 3.0)
    assert reached and len(T) == 41 and path_length(T)[-1] == pytest.approx(3.0)
    # the poses end before 10 m are driven: what is covered, flagged short
    T, reached = trajectory_ahead(poses, at(2.5), 0.1, None, 10.0)
    assert not reached and len(T) == 76 and path_length(T)[-1] == pytest.approx(6.5)


def test_distance_horizon_longer_than_one_chunk():
    # 100 steps are interpolated at a time: 150 steps standing and slow are still followed
    T, reached = trajectory_ahead(stop_and_go(), at(4.0), 0.05, None, 2.5)
    assert reached and len(T) == 91 and path_length(T)[-1] == pytest.approx(2.5)


def test_both_limits_whichever_comes_first():
    poses = stop_and_go()
    T, reached = trajectory_ahead(poses, at(2.5), 0.1, 2.0, 3.0)  # time first
    assert reached and len(T) == 21 and path_length(T)[-1] == pytest.approx(2.5)
    T, reached = trajectory_ahead(poses, at(0), 0.1, 4.0, 5.0)  # distance first
    assert reached and len(T) == 11 and path_length(T)[-1] == pytest.approx(5.0)


def test_not_covered_gives_no_poses():
    T, reached = trajectory_ahead(stop_and_go(), at(-1), 0.1, None, 5.0)
    assert len(T) == 0 and not reached


def test_speed_ahead_sees_the_stop_and_the_restart():
    poses = stop_and_go()
    assert speed_ahead(poses, at(1.0), 0.1, 1.0) == pytest.approx(5.0)
    assert speed_ahead(poses, at(4.0), 0.1, 1.0) == pytest.approx(0.0)
    assert speed_ahead(poses, at(5.5), 0.1, 1.0) == pytest.approx(0.5)  # starts after 0.5 s
    assert speed_ahead(poses, at(9.5), 0.1, 1.0) == pytest.approx(1.0)  # what is covered
    assert speed_ahead(poses, at(10.0), 0.1, 1.0) == 0.0  # not one step covered


@pytest.mark.parametrize(
    ("overrides", "needle"),
    [
        ({"horizon_s": None, "horizon_m": None}, "both are null"),
        ({"horizon_m": 0.0}, "labels.horizon_m"),
        ({"horizon_m": -3.0}, "labels.horizon_m"),
        ({"min_speed_mps": -1.0}, "labels.min_speed_mps"),
        ({"speed_window_s": 0.01}, "labels.speed_window_s"),
    ],
)
def test_bad_horizon_params_name_the_key(overrides, needle):
    with pytest.raises(ConfigError, match=needle):
        LabelsConfig(**overrides).validate()


def test_distance_only_config_is_valid_and_recorded():
    cfg = LabelsConfig(horizon_s=None, horizon_m=15.0, min_speed_mps=0.3)
    cfg.validate()
    rec = _recorded_params(cfg)
    assert rec["horizon_s"] is None and rec["horizon_m"] == 15.0
    assert rec["min_speed_mps"] == 0.3 and rec["speed_window_s"] == 1.0
    # the defaults record exactly the keys the paper's labels were made with
    rec = _recorded_params(LabelsConfig())
    assert "horizon_m" not in rec and "min_speed_mps" not in rec and "speed_window_s" not in rec
