"""The simulate stage's bad configurations: one-line ConfigErrors naming the key, no output."""

from __future__ import annotations

import numpy as np
import pytest
from simtiny import ROOT, tiny_params

from stages._cli import run_main
from stages.simulate import main
from terrainrisk.core.errors import ConfigError
from terrainrisk.sim.config import SimulateConfig, load_config
from terrainrisk.sim.drive import Simulation
from terrainrisk.sim.motion import drifted


@pytest.mark.parametrize(
    ("override", "key"),
    [
        ("simulate.speed_kmh=0.0", "simulate.speed_kmh"),
        ("simulate.truth_horizon_s=9.0", "simulate.truth_horizon_s"),
        ("sites.arroyo.objects.bush.density=80.0", "sites.arroyo.objects.bush.density"),
        ("sites.arroyo.objects.rock.size_m=[0.5,0.1]", "sites.arroyo.objects.rock.size_m"),
        ("sites.arroyo.trail.material=bush", "sites.arroyo.trail.material"),
        ("sites.arroyo.terrain.materials.lava=1.0", "sites.arroyo.terrain.materials.lava"),
        ("simulate.bag_format=zip", "simulate.bag_format"),
        ("sites.arroyo.world.length_m=50.0", "sites.arroyo.world.length_m"),
        ("sites.arroyo.sun.elevation_deg=-5.0", "sites.arroyo.sun.elevation_deg"),
        ("simulate.no_such_key=1", "simulate.no_such_key"),
        ("sensors.camera.mount.rpy=[0.0,-0.9,0.0]", "sensors.camera.mount"),
    ],
)
def test_bad_config_names_key(override, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        Simulation("arroyo", *load_config(tiny_params(override), "arroyo"))


def test_unknown_site_lists_known(tmp_path, capsys):
    out = tmp_path / "truth"
    out.mkdir()
    (out / "keep.txt").write_text("old")
    argv = ["--params", str(ROOT / "params.yaml"), "--site", "atlantis", "--bag", str(tmp_path / "b.bag"),
            "--truth", str(out), "--testset", str(tmp_path / "test")]  # fmt: skip
    assert run_main(main, argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: unknown site 'atlantis'") and "arroyo" in err and "mojave" in err
    assert (out / "keep.txt").read_text() == "old" and not (tmp_path / "b.bag").exists()


def test_drift_model_zero_and_bounded():
    rng = np.random.default_rng(0)
    T = np.tile(np.eye(4), (50, 1, 1))
    T[:, 0, 3] = np.linspace(0, 100, 50)
    d = np.linspace(0, 100, 50)
    cfg = SimulateConfig()
    for k in ("drift_m_per_100m", "drift_yaw_deg_per_100m", "noise_m", "noise_deg"):
        setattr(cfg.odometry, k, 0.0)
    assert np.allclose(drifted(T, d, cfg, rng), T, atol=1e-12)
    cfg = SimulateConfig()
    cfg.odometry.noise_m = cfg.odometry.noise_deg = 0.0
    cfg.odometry.drift_yaw_deg_per_100m = 0.0
    est = drifted(T, d, cfg, rng)
    err = np.linalg.norm(est[:, :3, 3] - T[:, :3, 3], axis=1)
    assert np.allclose(err, cfg.odometry.drift_m_per_100m * d / 100)
    # heading drift alone: the estimate follows the true increments rotated by the heading error,
    # so its position error is the integrated heading error, and local motion stays consistent
    cfg = SimulateConfig()
    cfg.odometry.noise_m = cfg.odometry.noise_deg = cfg.odometry.drift_m_per_100m = 0.0
    est = drifted(T, d, cfg, rng)
    rate = np.radians(cfg.odometry.drift_yaw_deg_per_100m / 100)
    err = np.linalg.norm(est[:, :3, 3] - T[:, :3, 3], axis=1)
    assert np.allclose(err, rate * d**2 / 2, rtol=0.02, atol=1e-6)
    rel = np.einsum("ij,njk->nik", np.linalg.inv(est[10]), est[11:20])
    true_rel = np.einsum("ij,njk->nik", np.linalg.inv(T[10]), T[11:20])
    lateral = np.abs(rel[:, 1, 3] - true_rel[:, 1, 3])
    assert lateral.max() < rate * 20 * 20  # heading change over the stretch only
