"""The train stage end to end on a tiny site, and the risk API on the model file it writes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest
import torch
from omegaconf import OmegaConf
from test_train_fixture import make_frame, make_site

from stages.train import load_configs, main
from terrainrisk.core.errors import ConfigError, InputError
from terrainrisk.learn.risk import calibrated_risk, error_maps, load_model, reconstruct

ROOT = Path(__file__).resolve().parent.parent
TINY = [
    "model.vae.decoder_channels=[32,16,8]",
    "model.vae.bottleneck=16",
    "train.input_size=[32,64]",
    "train.epochs=2",
    "train.batch_size=4",
    "train.grid_images=1",
]


def _params(tmp: Path) -> Path:
    """The repository's model/train sections (as composed from conf/) in a params file."""
    cfg = OmegaConf.load(ROOT / "params.yaml")
    path = tmp / "params.yaml"
    OmegaConf.save(OmegaConf.create({"model": cfg.model, "train": cfg.train,
                                     "sensors": cfg.sensors}), path)  # fmt: skip
    return path


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("stage")
    labels = make_site(tmp / "labels" / "s", bags=("bag_a", "bag_b"), n=7, unusable=1, empty=1)
    out = tmp / "models" / "s"
    main(
        [
            "--site",
            "s",
            "--variant",
            "vae",
            "--labels",
            str(labels),
            "--out",
            str(out),
            "--params",
            str(_params(tmp)),
            *TINY,
        ]
    )
    return out


def test_stage_writes_all_outputs(trained: Path) -> None:
    for name in ("model.pt", "model.ts", "model.onnx", "metrics.json"):
        assert (trained / name).is_file(), name
    assert (trained / "checkpoints" / "seed_0" / "epoch_0002.pt").is_file()
    assert (trained / "live/plots/metrics/val/loss.tsv").is_file()
    m = json.loads((trained / "metrics.json").read_text())
    assert m["frames_total"] == 14 and m["frames_used"] == 10 and m["frames_skipped"] == 4
    assert m["frames_skipped_by_reason"] == {"unusable": 2, "small_mask": 2}
    assert m["frames_train"] + m["frames_val"] == 10 and m["epochs"] == 2
    assert np.isfinite(m["best_val_loss"]) and m["train_images_per_s"] > 0
    obj = torch.load(trained / "model.pt", weights_only=True)  # plain data: safe loading works
    assert obj["format"] == "terrainrisk.vae" and obj["format_version"] == 1
    assert obj["arch"]["input_size"] == [32, 64] and obj["arch"]["bottleneck"] == 16
    assert obj["site"] == "s" and set(obj["provenance"]["frames_sha256"]) == {"bag_a", "bag_b"}
    assert obj["provenance"]["params"]["train"]["epochs"] == 2
    cal = obj["calibration"]
    p = cal["percentiles"]
    assert p["p50"] <= p["p90"] <= p["p95"] <= p["p99"] <= p["p99.9"]
    assert cal["scale"] == pytest.approx(p["p99"]) and 0 < cal["threshold"] < 1


def test_risk_api_round_trip(trained: Path) -> None:
    loaded = load_model(trained / "model.pt")
    assert loaded.input_size == (32, 64) and not loaded.model.training
    rng = np.random.default_rng(5)
    imgs = np.stack([make_frame(rng, 60, 96, s)[0] for s in (0, 4, 8)])
    rec = reconstruct(loaded, imgs)
    assert rec.shape == (3, 32, 64, 3) and rec.dtype == np.float32
    assert rec.min() >= 0 and rec.max() <= 1
    err = error_maps(loaded, imgs, batch_size=2)
    assert err.shape == (3, 32, 64) and err.dtype == np.float32
    single = error_maps(loaded, imgs[1])
    np.testing.assert_allclose(single[0], err[1], atol=1e-6)
    # the exported ONNX model gives the same error maps from the same resized input
    import cv2

    x = np.stack([cv2.resize(i, (64, 32), interpolation=cv2.INTER_AREA) for i in imgs])
    x = (x.astype(np.float32) / 255).transpose(0, 3, 1, 2)
    sess = ort.InferenceSession(str(trained / "model.onnx"), providers=["CPUExecutionProvider"])
    np.testing.assert_allclose(sess.run(["error"], {"image": x})[0], err, atol=1e-5)
    ts = torch.jit.load(str(trained / "model.ts"))
    np.testing.assert_allclose(ts(torch.from_numpy(x))[1].detach().numpy(), err, atol=1e-5)
    # risk: monotone, in [0, 1], 0 at no error, threshold = risk of the raw threshold
    cal = loaded.calibration
    risk = calibrated_risk(err, cal)
    assert risk.shape == err.shape and risk.min() >= 0 and risk.max() <= 1
    order = np.argsort(err.ravel())
    assert np.all(np.diff(risk.ravel()[order]) >= 0)
    assert calibrated_risk(np.array([0.0]), cal)[0] == 0
    assert calibrated_risk(np.array([cal["threshold_raw"]]), cal)[0] == pytest.approx(
        cal["threshold"]
    )


def test_bad_model_files_are_input_errors(tmp_path: Path, trained: Path) -> None:
    with pytest.raises(InputError, match="not found"):
        load_model(tmp_path / "none.pt")
    (tmp_path / "text.pt").write_text("hello")
    with pytest.raises(InputError, match="not a model written by the train stage"):
        load_model(tmp_path / "text.pt")
    torch.save({"state_dict": {}}, tmp_path / "plain.pt")
    with pytest.raises(InputError, match=r"format=None; expected format 'terrainrisk.vae'"):
        load_model(tmp_path / "plain.pt")
    obj = torch.load(trained / "model.pt", weights_only=True)
    obj["format_version"] = 2
    torch.save(obj, tmp_path / "v2.pt")
    with pytest.raises(InputError, match="format_version 2; this code reads version 1"):
        load_model(tmp_path / "v2.pt")


def test_stage_errors_are_one_line_with_status_2(tmp_path: Path) -> None:
    params = _params(tmp_path)
    labels = make_site(tmp_path / "labels" / "s", n=3, unusable=3)
    cmd = [sys.executable, "-m", "stages.train", "--site", "mojave", "--variant", "vae", "--labels", str(labels),
           "--out", str(tmp_path / "out"), "--params", str(params), *TINY]  # fmt: skip
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == 2
    last = res.stderr.strip().splitlines()[-1]
    assert last.startswith("error: site 'mojave': no usable training frames")
    assert "3 flagged unusable" in last
    assert not (tmp_path / "out" / "model.pt").exists()


def test_incompatible_input_size_fails_before_training(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="multiples of 32; found 297x480"):
        load_configs(_params(tmp_path), ["train.input_size=[297,480]"], "vae")
    with pytest.raises(ConfigError, match="train.nonsense"):
        load_configs(_params(tmp_path), ["train.nonsense=1"], "vae")
    with pytest.raises(ConfigError, match="no variant 'nope'"):
        load_configs(_params(tmp_path), [], "nope")


def test_the_hood_reaches_the_density_default_only(tmp_path: Path) -> None:
    # the density default leaves sensors.camera.hood_polygon out of its statistics, the colour
    # floor and the VAE do not read it; a params file without the key names it
    hood = OmegaConf.to_container(OmegaConf.load(ROOT / "params.yaml").sensors.camera.hood_polygon)
    assert len(hood) >= 3
    assert load_configs(_params(tmp_path), [], "density")[2] == hood
    assert load_configs(_params(tmp_path), [], "colour")[2] == []
    assert load_configs(_params(tmp_path), [], "vae")[2] == []
    bare = tmp_path / "bare.yaml"
    cfg = OmegaConf.load(ROOT / "params.yaml")
    OmegaConf.save(OmegaConf.create({"model": cfg.model, "train": cfg.train}), bare)
    with pytest.raises(ConfigError, match="sensors.camera.hood_polygon"):
        load_configs(bare, [], "density")


def test_presets_and_resnet50_512_compose(tmp_path: Path) -> None:
    from dvc.utils.hydra import compose_and_dump

    for overrides, variant, check in [
        (["model=resnet50", "model.vae50.bottleneck=512"], "vae50",
         lambda m, t: m.backbone == "resnet50" and m.bottleneck == 512),
        (["train=paper"], "vae", lambda m, t: t.input_size == [224, 224] and t.lr == 1e-4
         and t.batch_size == 4 and t.epochs == 100),
        (["model=colour"], "colour", lambda m, t: m.kind == "density" and m.features[0] == "L"),
    ]:  # fmt: skip
        out = tmp_path / "params.yaml"
        compose_and_dump(
            out, str(ROOT / "conf"), None, "config", str(ROOT / ".dvc/hydra_plugins"), overrides
        )
        m, t, _ = load_configs(out, [], variant)
        assert check(m, t), overrides
