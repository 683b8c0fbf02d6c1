"""The label-free threshold stored in model.pt (terrainrisk.learn.risk.calibrate,
``model.<variant>.threshold``): its rules on hand-built error distributions, and that the train
stage computes it from the validation frames alone (no test set, no labels)."""

from __future__ import annotations

import inspect

import numpy as np
import pytest
import torch
from test_train_fixture import make_site

from terrainrisk.core.errors import ConfigError, InputError
from terrainrisk.learn.dataset import FramesDataset, load_site_frames, split_frames
from terrainrisk.learn.model import ModelConfig
from terrainrisk.learn.risk import calibrate, calibrated_risk, load_model, parse_threshold_rule
from terrainrisk.learn.site_training import train_site
from terrainrisk.learn.training import TrainConfig


def _scene(rng):
    """Driven pixels: the trail, tight and low. All pixels: 75 % ground, wider than the trail
    (off-trail ground is less typical than the trail), and 25 % vegetation, high."""
    driven = rng.uniform(0.0, 0.1, 2000)
    ground = rng.uniform(0.0, 0.4, 7500)
    veg = rng.uniform(0.6, 1.0, 2500)
    return driven, np.concatenate([ground, veg]), ground, veg


def test_all_pixel_rule_separates_where_the_driven_rule_flags_the_ground() -> None:
    driven, every, ground, veg = _scene(np.random.default_rng(0))
    old = calibrate(driven, [50, 95], 99.0, "driven_p95")
    new = calibrate(driven, [50, 95], 99.0, "all_p75", all_errors=every)
    assert old["threshold_raw"] == pytest.approx(np.percentile(driven, 95))
    assert new["threshold_raw"] == pytest.approx(np.percentile(every, 75))
    # the old rule calls three quarters of the ground high-risk; p75 of all lies in the gap
    assert (ground < old["threshold_raw"]).mean() < 0.3
    assert 0.4 <= new["threshold_raw"] <= 0.6
    assert (ground < new["threshold_raw"]).mean() == 1.0 and (
        veg >= new["threshold_raw"]
    ).mean() == 1.0
    # the stored threshold is the risk of the raw one, through the same mapping as predict
    assert new["threshold"] == pytest.approx(
        float(calibrated_risk(np.array([new["threshold_raw"]]), new)[0])
    )
    assert new["scale"] == old["scale"] == pytest.approx(np.percentile(driven, 99))
    assert new["threshold_pixels"] == "all" and new["threshold_spec"] == "all_p75"
    assert 0.0 < old["threshold"] < new["threshold"] < 1.0


def test_rules_are_checked() -> None:
    assert parse_threshold_rule("all_p75") == ("all", 75.0)
    assert parse_threshold_rule("driven_p99.5") == ("driven", 99.5)
    for bad in ("p95", "all_75", "all_p0", "all_p100", "labels_p95", ""):
        with pytest.raises(ConfigError):
            parse_threshold_rule(bad)
    with pytest.raises(ConfigError):
        ModelConfig(kind="density", threshold="otsu").validate()
    with pytest.raises(InputError):  # an all-pixel rule without all pixels
        calibrate(np.linspace(0, 1, 10), [50], 99.0, "all_p75")


def test_calibration_takes_no_labels() -> None:
    params = set(inspect.signature(calibrate).parameters)
    assert params == {"driven_errors", "percentiles", "scale_percentile", "threshold", "frames",
                      "all_errors"}  # fmt: skip


def test_train_stage_threshold_is_p75_of_the_validation_frames(tmp_path) -> None:
    """The stored threshold is recomputed here from the validation frames' error maps alone:
    the train stage sees no test set and no labels beyond its own driven masks."""
    model_cfg = ModelConfig(
        kind="density", features=["a_centred", "b_centred", "L_std5"], components=2,
        pixels_per_frame=300, threshold="all_p75",
    )  # fmt: skip
    cfg = TrainConfig(input_size=[32, 64], seeds=1, grid_images=1)
    labels = make_site(tmp_path / "labels" / "s", n=6)
    out = tmp_path / "models" / "s" / "density"
    train_site(model_cfg, cfg, "s", labels, out, variant="density")
    loaded = load_model(out / "model.pt")
    cal = loaded.calibration
    data = load_site_frames(labels, "s", cfg.min_mask_share)
    _, val_idx = split_frames(data.frames, cfg.val_fraction, cfg.seed, cfg.split, cfg.split_blocks)
    val = FramesDataset(data.frames, val_idx, (32, 64))
    x = torch.stack([val[i][0] for i in range(len(val))])
    m = torch.stack([val[i][1] for i in range(len(val))])[:, 0] > 0
    with torch.no_grad():
        err = loaded.model.inference(x)[1].numpy()
    assert cal["threshold_spec"] == "all_p75" and cal["all_pixels"] == err.size
    assert cal["threshold_raw"] == pytest.approx(float(np.percentile(err, 75)), rel=1e-5)
    assert cal["scale"] == pytest.approx(float(np.percentile(err[m.numpy()], 99)), rel=1e-5)
    # the same weights with the old rule: only the threshold differs
    old = ModelConfig(**{**model_cfg.__dict__, "threshold": "driven_p95"})
    train_site(old, cfg, "s", labels, tmp_path / "old", variant="density")
    cal_old = load_model(tmp_path / "old" / "model.pt").calibration
    assert cal_old["scale"] == pytest.approx(cal["scale"])
    assert cal_old["threshold_raw"] == pytest.approx(
        float(np.percentile(err[m.numpy()], 95)), rel=1e-5
    )
