"""RiskPredictor (eager / TorchScript / ONNX) and ``terrainrisk predict`` on a tiny trained model.

One tiny model is trained once per module by the real train stage (32x64 input, 1 epoch, on 60x96
frames) and exported to model.ts / model.onnx / model_int8.onnx as the stage does.
"""

from __future__ import annotations

import json
import logging
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from omegaconf import OmegaConf
from test_train_fixture import make_frame, make_site
from tinybags import DriveSpec, write_drive

from stages.train import main as train_main
from terrainrisk import cli
from terrainrisk.core.errors import InputError
from terrainrisk.learn import risk
from terrainrisk.learn.predict import (
    MODEL_FORMAT,
    MODEL_FORMAT_VERSION,
    RISK_MAPPING,
    RiskPredictor,
    risk_from_error,
)

ROOT = Path(__file__).resolve().parent.parent
TINY = [
    "model.vae.decoder_channels=[32,16,8]",
    "model.vae.bottleneck=16",
    "train.input_size=[32,64]",
    "train.epochs=1",
    "train.batch_size=4",
    "train.grid_images=1",
]
# Exported backends against eager, on risk in [0, 1]: the train stage checks its exports to
# 1e-4 on the raw error; risk = 1 - exp(-raw / scale) has slope <= 1 / scale, so the risk may
# differ by up to 1e-4 / scale. Measured here: about 1e-6.
RISK_TOL = 1e-4
H, W = 60, 96  # training frames (make_site default)


@pytest.fixture(scope="module")
def model_pt(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("predict_model")
    labels = make_site(tmp / "labels" / "s", bags=("bag_a",), n=6)
    cfg = OmegaConf.load(ROOT / "params.yaml")
    params = tmp / "params.yaml"
    OmegaConf.save(OmegaConf.create({"model": cfg.model, "train": cfg.train,
                                     "sensors": cfg.sensors}), params)  # fmt: skip
    out = tmp / "models" / "s"
    train_main(["--site", "s", "--variant", "vae", "--labels", str(labels), "--out", str(out),
                "--params", str(params), *TINY])  # fmt: skip
    for name in ("model.pt", "model.ts", "model.onnx", "model_int8.onnx"):
        assert (out / name).is_file(), name
    # the resume state (0.5 GB: weights, Adam and EMA of every seed) is not what is tested here
    shutil.rmtree(out / "checkpoints")
    return out / "model.pt"


@pytest.fixture(scope="module")
def images() -> np.ndarray:
    rng = np.random.default_rng(3)
    return np.stack([make_frame(rng, H, W, s)[0] for s in (1, 5, 9)])


@pytest.fixture(scope="module")
def predictors(model_pt: Path) -> dict[str, RiskPredictor]:
    return {
        b: RiskPredictor.from_file(model_pt, backend=b) for b in ("eager", "torchscript", "onnx")
    }


# ---------------------------------------------------------------- RiskPredictor


def test_constants_and_mapping_match_risk_module(model_pt: Path) -> None:
    assert (MODEL_FORMAT, MODEL_FORMAT_VERSION, RISK_MAPPING) == (
        risk.MODEL_FORMAT,
        risk.MODEL_FORMAT_VERSION,
        risk.RISK_MAPPING,
    )
    cal = torch.load(model_pt, weights_only=True)["calibration"]
    raw = np.array([0.0, 1e-4, cal["scale"], 10 * cal["scale"], -1.0], np.float32)
    np.testing.assert_array_equal(risk_from_error(raw, cal), risk.calibrated_risk(raw, cal))


def test_backends_agree_single_and_batch(predictors, images: np.ndarray, model_pt: Path) -> None:
    eager = predictors["eager"].predict(images)
    assert eager.shape == (3, H, W) and eager.dtype == np.float32
    assert eager.min() >= 0.0 and eager.max() <= 1.0 and eager.std() > 0
    # the eager raw error is exactly the evaluation path's error map (same resize and model)
    loaded = risk.load_model(model_pt)
    np.testing.assert_allclose(
        predictors["eager"].raw_error(images), risk.error_maps(loaded, images), atol=1e-6
    )
    for name, pred in predictors.items():
        batch = pred.predict(images)
        assert batch.shape == (3, H, W) and batch.dtype == np.float32, name
        assert batch.min() >= 0.0 and batch.max() <= 1.0, name
        np.testing.assert_allclose(batch, eager, atol=RISK_TOL, err_msg=name)
        for i in range(len(images)):
            single = pred.predict(images[i])
            assert single.shape == (H, W), name
            np.testing.assert_allclose(single, batch[i], atol=RISK_TOL, err_msg=name)
        assert pred.raw_error(images).shape == (3, 32, 64)


def test_threshold_comes_from_calibration(predictors, images: np.ndarray, model_pt: Path) -> None:
    cal = torch.load(model_pt, weights_only=True)["calibration"]
    for pred in predictors.values():
        assert pred.threshold == cal["threshold"] and 0 < pred.threshold < 1
        r = pred.predict(images)
        np.testing.assert_array_equal(pred.high_risk(r), r > cal["threshold"])
    # the threshold is the risk of the raw p95 error: consistent with the mapping
    assert risk_from_error(np.array([cal["threshold_raw"]]), cal)[0] == pytest.approx(
        cal["threshold"], rel=1e-6
    )


def test_exported_backends_do_not_import_model_code(model_pt: Path) -> None:
    code = (
        "import json, sys\nimport numpy as np\nfrom terrainrisk.learn.predict import RiskPredictor\n"
        "img = np.zeros((60, 96, 3), np.uint8)\nout = {}\n"
        "for b in ('torchscript', 'onnx'):\n"
        f"    r = RiskPredictor.from_file({str(model_pt)!r}, backend=b).predict(img)\n"
        "    out[b] = [r.shape, sorted(m for m in sys.modules if m.startswith('terrainrisk'))]\n"
        "print(json.dumps(out))\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         cwd=ROOT)  # fmt: skip
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    for backend, (shape, mods) in out.items():
        assert shape == [60, 96], backend
        assert "terrainrisk.learn.predict" in mods
        for forbidden in (
            "terrainrisk.learn.model",
            "terrainrisk.learn.training",
            "terrainrisk.learn.risk",
        ):
            assert forbidden not in mods, (backend, mods)


def test_other_size_is_resized_with_a_note(predictors, caplog) -> None:
    rng = np.random.default_rng(7)
    big = make_frame(rng, 75, 130, 2)[0]
    pred = predictors["onnx"]
    with caplog.at_level(logging.WARNING, logger="terrainrisk.learn.predict"):
        r = pred.predict(big)
        pred.predict(big)  # the same size is noted once
    assert r.shape == (75, 130) and r.min() >= 0 and r.max() <= 1
    notes = [rec.getMessage() for rec in caplog.records if "differs from" in rec.getMessage()]
    assert len(notes) == 1
    # the train stage records the training images' size: that is the reference
    assert "image size 130x75 differs from the training images' 96x60" in notes[0]
    assert "resized" in notes[0]
    # the map is the model-size map brought back to the image size
    low = risk_from_error(pred.raw_error(big), pred.calibration)
    back = cv2.resize(low, (130, 75), interpolation=cv2.INTER_LINEAR)
    np.testing.assert_allclose(r, back, atol=1e-6)


def test_strict_size_names_both_sizes(model_pt: Path, tmp_path: Path) -> None:
    strict = RiskPredictor.from_file(model_pt, backend="torchscript", strict_size=True)
    ok = strict.predict(np.zeros((60, 96, 3), np.uint8))  # the training images' size passes
    assert ok.shape == (60, 96)
    with pytest.raises(InputError, match=r"image size 64x32 differs from .* 96x60 \(strict"):
        strict.predict(np.zeros((32, 64, 3), np.uint8))
    # a model file without the training images' size falls back to the model's input size
    obj = torch.load(model_pt, weights_only=True)
    del obj["train_summary"]["image_size"]
    (tmp_path / "old").mkdir()
    torch.save(obj, tmp_path / "old" / "model.pt")
    old = RiskPredictor.from_file(tmp_path / "old" / "model.pt", backend="eager", strict_size=True)
    assert old.predict(np.zeros((32, 64, 3), np.uint8)).shape == (32, 64)
    # a model file that records the training images' size uses it as the reference
    obj = torch.load(model_pt, weights_only=True)
    obj["train_summary"]["image_size"] = [H, W]
    (tmp_path / "m").mkdir()
    torch.save(obj, tmp_path / "m" / "model.pt")
    for ext in (".ts", ".onnx"):
        (tmp_path / "m" / f"model{ext}").write_bytes(model_pt.with_suffix(ext).read_bytes())
    p = RiskPredictor.from_file(tmp_path / "m" / "model.pt", backend="onnx", strict_size=True)
    assert p.predict(np.zeros((H, W, 3), np.uint8)).shape == (H, W)
    with pytest.raises(
        InputError, match="image size 130x75 differs from the training images' 96x60"
    ):
        p.predict(np.zeros((75, 130, 3), np.uint8))


def test_bad_inputs_are_input_errors(predictors, model_pt: Path, tmp_path: Path) -> None:
    pred = predictors["eager"]
    with pytest.raises(InputError, match=r"expected RGB image\(s\)"):
        pred.predict(np.zeros((60, 96), np.uint8))
    with pytest.raises(InputError, match="expected uint8"):
        pred.predict(np.zeros((60, 96, 3), np.float32))
    with pytest.raises(InputError, match="backend 'tensorrt' unknown"):
        RiskPredictor.from_file(model_pt, backend="tensorrt")
    with pytest.raises(InputError, match="device 'gpu0' is not a torch device"):
        RiskPredictor.from_file(model_pt, device="gpu0")
    if not torch.cuda.is_available():
        with pytest.raises(InputError, match="no CUDA device"):
            RiskPredictor.from_file(model_pt, device="cuda")
    with pytest.raises(InputError, match="threads should be >= 1, found 0"):
        RiskPredictor.from_file(model_pt, backend="onnx", threads=0)
    assert RiskPredictor.from_file(model_pt, backend="onnx", threads=1).predict(
        np.zeros((H, W, 3), np.uint8)
    ).shape == (H, W)
    lone = tmp_path / "lone"
    lone.mkdir()
    (lone / "model.pt").write_bytes(model_pt.read_bytes())
    with pytest.raises(InputError, match="ONNX model .*model.onnx not found beside"):
        RiskPredictor.from_file(lone / "model.pt", backend="onnx")
    (lone / "model.ts").write_text("not torchscript")
    with pytest.raises(InputError, match="TorchScript model .*model.ts cannot be loaded"):
        RiskPredictor.from_file(lone / "model.pt", backend="torchscript")
    (lone / "model.onnx").write_text("not onnx")
    with pytest.raises(InputError, match="ONNX model .*model.onnx cannot be loaded"):
        RiskPredictor.from_file(lone / "model.pt", backend="onnx")


def _spearman(a: np.ndarray, b: np.ndarray) -> float:
    ra = np.argsort(np.argsort(a.ravel())).astype(np.float64)
    rb = np.argsort(np.argsort(b.ravel())).astype(np.float64)
    return float(np.corrcoef(ra, rb)[0, 1])


def test_int8_backend_loads_and_stays_close_to_float32(
    predictors, images: np.ndarray, model_pt: Path
) -> None:
    """model_int8.onnx (written by the train stage) through predict: the float32 model's shape,
    range and threshold, and nearly its risk on the same (deterministic) frames."""
    int8 = RiskPredictor.from_file(model_pt, backend="onnx-int8", threads=1)
    assert int8.backend == "onnx-int8" and int8.threshold == predictors["onnx"].threshold
    got = int8.predict(images)
    want = predictors["onnx"].predict(images)
    assert got.shape == want.shape == (3, H, W) and got.dtype == np.float32
    assert got.min() >= 0.0 and got.max() <= 1.0 and got.std() > 0
    assert int8.predict(images[0]).shape == (H, W)
    d = np.abs(got.astype(np.float64) - want)
    # measured on this tiny model: max 3e-4, mean 3e-5, Spearman 0.999999, 99.99 % of the
    # pixels on the same side of the threshold (the trained ResNet18 VAEs of the default differ
    # more: max 0.02-0.13, mean 0.0004-0.0025, README "Using a trained model")
    assert d.max() <= 0.01 and d.mean() <= 1e-3, (d.max(), d.mean())
    assert _spearman(got, want) >= 0.999
    assert np.mean(int8.high_risk(got) == predictors["onnx"].high_risk(want)) >= 0.995
    metrics = json.loads((model_pt.parent / "metrics.json").read_text())
    assert 0 <= metrics["export_int8_diff"]["mean_rel_diff"] <= 0.05
    # it is another model file, not the float32 one
    assert (model_pt.parent / "model_int8.onnx").read_bytes() != model_pt.with_suffix(
        ".onnx"
    ).read_bytes()


def test_int8_backend_errors(model_pt: Path, tmp_path: Path) -> None:
    lone = tmp_path / "lone"
    lone.mkdir()
    (lone / "model.pt").write_bytes(model_pt.read_bytes())
    (lone / "model.onnx").write_bytes(model_pt.with_suffix(".onnx").read_bytes())
    with pytest.raises(InputError, match="model_int8.onnx not found beside .*export_onnx_int8"):
        RiskPredictor.from_file(lone / "model.pt", backend="onnx-int8")
    with pytest.raises(InputError, match="onnx-int8 runs on the CPU"):
        RiskPredictor.from_file(model_pt, backend="onnx-int8", device="cuda")


def test_float32_risk_mapping_matches_the_reference(predictors, images) -> None:
    from terrainrisk.learn.predict import _risk32

    pred = predictors["onnx"]
    raw = pred.raw_error(images)
    raw[0, 0, :4] = [-1.0, 0.0, 1.0, 1e-9]  # negatives clip to 0, large errors to ~1
    want = risk_from_error(raw, pred.calibration)
    got = _risk32(raw, pred.calibration)
    assert got.dtype == np.float32 and got.shape == raw.shape
    np.testing.assert_allclose(got, want, rtol=0, atol=2e-7)
    assert got[0, 0, 0] == 0.0 and got[0, 0, 1] == 0.0


# ---------------------------------------------------------------- CLI helpers


def run_cli(args: list[str], capsys) -> tuple[int, str]:
    """Run the CLI in this process; return (exit status, stderr)."""
    capsys.readouterr()
    code = cli.main(["predict", *args])
    return code, capsys.readouterr().err


def one_error_line(stderr: str) -> str:
    lines = [ln for ln in stderr.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and "Traceback" not in stderr, stderr
    return lines[0]


def check_outputs(out: Path, names: list[str], size: tuple[int, int], fmt: str = "png") -> dict:
    """Maps, overlays, video and summary in ``out`` for frames ``names`` of (H, W) ``size``."""
    h, w = size
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == len(names)
    assert summary["frames_per_s"] > 0 and summary["seconds"] > 0
    maps = []
    for name in names:
        if fmt == "png":
            png = cv2.imread(str(out / "risk" / f"{name}.png"), cv2.IMREAD_UNCHANGED)
            assert png is not None and png.dtype == np.uint16 and png.shape == (h, w), name
            maps.append(png.astype(np.float64) / 65535)
        else:
            arr = np.load(out / "risk" / f"{name}.npy")
            assert arr.dtype == np.float32 and arr.shape == (h, w), name
            maps.append(arr.astype(np.float64))
        ov = cv2.imread(str(out / "overlays" / f"{name}.jpg"))
        assert ov is not None and ov.shape[0] == h and ov.shape[1] == w + max(12, w // 40) + 44
    assert sorted(p.stem for p in (out / "risk").iterdir()) == sorted(names)
    maps = np.stack(maps)
    assert maps.min() >= 0 and maps.max() <= 1
    assert summary["mean_risk"] == pytest.approx(maps.mean(axis=(1, 2)).mean(), abs=1e-4)
    thr = summary["threshold"]
    assert summary["high_risk_share"] == pytest.approx((maps > thr).mean(), abs=0.02)
    cap = cv2.VideoCapture(str(out / "video.mp4"))
    assert cap.isOpened()
    ov_w = w + max(12, w // 40) + 44
    assert int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)) == ov_w // 2 * 2
    assert int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)) == h // 2 * 2
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == len(names)
    frames = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(frame)
    cap.release()
    assert len(frames) == len(names)
    summary["_maps"] = maps
    summary["_video"] = frames
    return summary


# ---------------------------------------------------------------- CLI on a folder


def test_cli_folder_writes_maps_overlays_video_summary(model_pt, images, tmp_path, capsys) -> None:
    folder = tmp_path / "imgs"
    folder.mkdir()
    names = [f"frame_{i:02d}" for i in range(len(images))]
    for name, img in zip(names, images, strict=True):
        cv2.imwrite(str(folder / f"{name}.png"), img[:, :, ::-1])
    (folder / "broken.jpg").write_text("this is not a JPEG")
    (folder / "empty.png").write_bytes(b"")
    (folder / "notes.txt").write_text("ignored: not an image suffix")
    out = tmp_path / "pred"
    code, err = run_cli(["--model", str(model_pt), "--images", str(folder), "--out", str(out),
                         "--batch", "2"], capsys)  # fmt: skip
    assert code == 0, err
    s = check_outputs(out, names, (H, W))
    assert s["skipped"] == ["broken.jpg", "empty.png"]
    assert set(s["skipped_reasons"]) == {"broken.jpg", "empty.png"}
    assert s["risk_scale"] == "uint16 PNG: risk = value / 65535"
    # the documented scale round-trips: png / 65535 is the predictor's risk within half a step
    # (the same batches as the CLI's --batch 2: a batch's size can pick another convolution
    # kernel, which moves float32 risk by ~1e-7, as on an AVX2-only CPU)
    predictor = RiskPredictor.from_file(model_pt)
    want = np.concatenate([predictor.predict(images[i : i + 2]) for i in range(0, len(images), 2)])
    assert np.abs(s["_maps"] - want).max() <= 0.5 / 65535 + 1e-6
    # the same run as .npy holds the float risk itself
    out_npy = tmp_path / "pred_npy"
    code, err = run_cli(["--model", str(model_pt), "--images", str(folder), "--out", str(out_npy),
                         "--format", "npy", "--backend", "onnx"], capsys)  # fmt: skip
    assert code == 0, err
    s2 = check_outputs(out_npy, names, (H, W), fmt="npy")
    np.testing.assert_allclose(s2["_maps"], want, atol=RISK_TOL)
    assert s2["backend"] == "onnx" and s2["skipped"] == ["broken.jpg", "empty.png"]
    # the int8 model through the CLI: the same outputs, close to the float32 risk
    out_int8 = tmp_path / "pred_int8"
    code, err = run_cli(["--model", str(model_pt), "--images", str(folder), "--out", str(out_int8),
                         "--format", "npy", "--backend", "onnx-int8", "--no-video"], capsys)  # fmt: skip
    assert code == 0, err
    s3 = json.loads((out_int8 / "summary.json").read_text())
    assert s3["backend"] == "onnx-int8" and s3["frames"] == len(names)
    got = np.stack([np.load(out_int8 / "risk" / f"{n}.npy") for n in names])
    assert got.shape == want.shape and np.abs(got - want).max() <= 0.1
    # an earlier output is replaced whole (here without the video)
    code, err = run_cli(["--model", str(model_pt), "--images", str(folder), "--out", str(out),
                         "--no-video"], capsys)  # fmt: skip
    assert code == 0, err
    assert not (out / "video.mp4").exists() and (out / "summary.json").is_file()
    assert json.loads((out / "summary.json").read_text())["video"] is None


def test_cli_mixed_sizes_keep_input_order(model_pt, tmp_path, capsys) -> None:
    """Images of two sizes in one batch: one inference per size, outputs in input order."""
    folder = tmp_path / "mixed"
    folder.mkdir()
    colours = [(220, 30, 30), (30, 220, 30), (30, 30, 220), (220, 220, 30)]
    sizes = [(60, 96), (48, 80), (60, 96), (48, 80)]
    for i, (c, (h, w)) in enumerate(zip(colours, sizes, strict=True)):
        cv2.imwrite(str(folder / f"{i}.png"), np.full((h, w, 3), c[::-1], np.uint8))
    out = tmp_path / "pred"
    code, err = run_cli(["--model", str(model_pt), "--images", str(folder), "--out", str(out),
                         "--batch", "4", "--backend", "torchscript"], capsys)  # fmt: skip
    assert code == 0, err
    for i, (h, w) in enumerate(sizes):
        assert cv2.imread(str(out / "risk" / f"{i}.png"), cv2.IMREAD_UNCHANGED).shape == (h, w)
    cap = cv2.VideoCapture(str(out / "video.mp4"))
    frames = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(frame.astype(np.float32))
    cap.release()
    assert len(frames) == 4
    vh, vw = frames[0].shape[:2]
    overlays = [
        cv2.resize(cv2.imread(str(out / "overlays" / f"{i}.jpg")), (vw, vh)).astype(np.float32)
        for i in range(4)
    ]
    # video frame k is the overlay of input k (closest of the four), in input order
    for k, frame in enumerate(frames):
        dist = [np.abs(frame - ov).mean() for ov in overlays]
        assert int(np.argmin(dist)) == k, (k, dist)


def test_cli_labels_side_panel(model_pt, images, tmp_path, capsys) -> None:
    folder = tmp_path / "imgs"
    folder.mkdir()
    cv2.imwrite(str(folder / "a.png"), images[0])
    cv2.imwrite(str(folder / "b.png"), images[1])
    labels = tmp_path / "labels"
    (labels / "overlays").mkdir(parents=True)
    cv2.imwrite(str(labels / "overlays" / "a.jpg"), np.full((30, 48, 3), 200, np.uint8))
    out = tmp_path / "pred"
    code, err = run_cli(["--model", str(model_pt), "--images", str(folder), "--out", str(out),
                         "--labels", str(labels), "--no-video"], capsys)  # fmt: skip
    assert code == 0, err
    legend = max(12, W // 40) + 44
    # a: the label overlay scaled to the image height on the left; b has none
    assert cv2.imread(str(out / "overlays" / "a.jpg")).shape == (H, 96 + W + legend, 3)
    assert cv2.imread(str(out / "overlays" / "b.jpg")).shape == (H, W + legend, 3)
    code, err = run_cli(["--model", str(model_pt), "--images", str(folder), "--out", str(out),
                         "--labels", str(tmp_path / "nolabels")], capsys)  # fmt: skip
    assert code == 2 and "has no overlays/" in one_error_line(err)


def test_cli_folder_of_unreadable_images_is_an_error(model_pt, tmp_path, capsys) -> None:
    folder = tmp_path / "bad"
    folder.mkdir()
    (folder / "a.jpg").write_text("x")
    (folder / "b.png").write_text("y")
    out = tmp_path / "pred"
    code, err = run_cli(["--model", str(model_pt), "--images", str(folder), "--out", str(out)],
                        capsys)  # fmt: skip
    assert code == 2
    assert "no image could be read" in one_error_line(err) and "a.jpg, b.png" in err
    assert not out.exists() and [p.name for p in tmp_path.iterdir()] == ["bad"]


def test_cli_strict_size(model_pt, images, tmp_path, capsys) -> None:
    folder = tmp_path / "imgs"
    folder.mkdir()
    cv2.imwrite(str(folder / "a.png"), cv2.resize(images[0], (130, 75)))
    code, err = run_cli(["--model", str(model_pt), "--images", str(folder), "--out",
                         str(tmp_path / "o"), "--strict-size"], capsys)  # fmt: skip
    assert code == 2
    line = one_error_line(err)
    assert "image size 130x75 differs from" in line and "96x60" in line
    assert not (tmp_path / "o").exists()


# ---------------------------------------------------------------- CLI on a bag


@pytest.fixture(scope="module")
def bag(tmp_path_factory) -> Path:
    return write_drive(
        tmp_path_factory.mktemp("bag") / "drive.bag", DriveSpec(duration_s=0.8, width=W, height=H)
    )


def _bag_names(n: int) -> list[str]:
    from tinybags import NS, T0

    return [str(T0 + int(k * NS / 10.0)) for k in range(n)]


def test_cli_bag(model_pt, bag, tmp_path, capsys) -> None:
    out = tmp_path / "pred"
    code, err = run_cli(["--model", str(model_pt), "--bag", str(bag), "--out", str(out),
                         "--backend", "onnx", "--fps", "5"], capsys)  # fmt: skip
    assert code == 0, err
    s = check_outputs(out, _bag_names(8), (H, W))
    assert s["skipped"] == [] and s["source"] == str(bag)
    assert s["topic"] == "/camera/front/image_raw/compressed" and s["video_fps"] == 5


def test_cli_ros2_bag_raw_images(model_pt, tmp_path, capsys) -> None:
    bag2 = write_drive(tmp_path / "ros2", DriveSpec(duration_s=0.3, width=W, height=H, ros2=True,
                                                    image="rgb8"))  # fmt: skip
    out = tmp_path / "pred"
    code, err = run_cli(["--model", str(model_pt), "--bag", str(bag2), "--out", str(out)], capsys)
    assert code == 0, err
    check_outputs(out, _bag_names(3), (H, W))


def test_cli_bag_without_the_topic_lists_image_topics(model_pt, bag, tmp_path, capsys) -> None:
    code, err = run_cli(["--model", str(model_pt), "--bag", str(bag), "--out", str(tmp_path / "o"),
                         "--topic", "/camera/rear/image_raw"], capsys)  # fmt: skip
    assert code == 2
    line = one_error_line(err)
    assert "has no image topic '/camera/rear/image_raw'" in line
    assert (
        "/camera/front/image_raw/compressed (sensor_msgs/msg/CompressedImage, 8 messages)" in line
    )
    assert "velodyne" not in line  # only image topics are listed
    assert not (tmp_path / "o").exists()


def test_cli_bad_model_and_paths(model_pt, bag, images, tmp_path, capsys) -> None:
    folder = tmp_path / "imgs"
    folder.mkdir()
    cv2.imwrite(str(folder / "a.png"), images[0])
    (tmp_path / "text.pt").write_text("hello")
    torch.save({"weights": [1, 2]}, tmp_path / "plain.pt")
    obj = torch.load(model_pt, weights_only=True)
    obj["format_version"] = 2
    torch.save(obj, tmp_path / "v2.pt")
    cases = [
        (["--model", str(tmp_path / "text.pt"), "--images", str(folder)],
         "is not a model written by the train stage"),
        (["--model", str(tmp_path / "plain.pt"), "--images", str(folder)],
         "holds a dict with format=None; expected format 'terrainrisk.vae'"),
        (["--model", str(tmp_path / "v2.pt"), "--images", str(folder)],
         "has format_version 2; this code reads version 1"),
        (["--model", str(tmp_path / "nope" / "model.pt"), "--images", str(folder)],
         "nope/model.pt not found"),
        (["--model", str(model_pt), "--images", str(tmp_path / "no_such_dir")],
         "no_such_dir not found"),
        (["--model", str(model_pt), "--bag", str(tmp_path / "no_such.bag")],
         "no_such.bag not found"),
        (["--model", str(model_pt), "--bag", str(tmp_path / "text.pt")],
         "cannot be read as a ROS bag"),
        (["--model", str(model_pt), "--images", str(folder), "--batch", "0"],
         "--batch should be >= 1"),
        (["--model", str(model_pt), "--images", str(folder), "--out", str(folder)],
         "holds the input"),
        (["--model", str(model_pt), "--images", str(folder), "--out", str(tmp_path)],
         "holds the input"),
        (["--model", str(model_pt), "--images", str(folder), "--out", str(bag.parent)],
         "is not an earlier 'predict' output"),
    ]  # fmt: skip
    bag_files = sorted(bag.parent.iterdir())
    for args, expected in cases:
        out = tmp_path / "o"
        code, err = run_cli(["--out", str(out), *args], capsys)  # a later --out wins
        assert code == 2, (args, err)
        assert expected in one_error_line(err), (expected, err)
        assert not out.exists()
    # nothing was replaced
    assert (folder / "a.png").is_file() and sorted(bag.parent.iterdir()) == bag_files


def test_cli_process_exit_status_and_one_line(model_pt, tmp_path) -> None:
    """As a process (python -m terrainrisk.cli): exit status 2, one error line, no traceback."""
    cmd = [sys.executable, "-m", "terrainrisk.cli", "predict", "--model", str(tmp_path / "x.pt"),
           "--images", str(tmp_path), "--out", str(tmp_path / "o")]  # fmt: skip
    (tmp_path / "a.png").write_bytes(cv2.imencode(".png", np.zeros((4, 4, 3), np.uint8))[1])
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert res.returncode == 2
    assert "Traceback" not in res.stderr
    assert res.stderr.strip().splitlines()[-1] == (
        f"error: model file {tmp_path / 'x.pt'} not found (expected models/<site>/<variant>/model.pt)"
    )


def test_risk_overlay_legend() -> None:
    img = np.full((100, 200, 3), 128, np.uint8)
    r = np.tile(np.linspace(0, 1, 200, dtype=np.float32), (100, 1))
    ov = cli.risk_overlay(img, r, threshold=0.25)
    bar_w = max(12, 200 // 40)
    assert ov.shape == (100, 200 + bar_w + 44, 3) and ov.dtype == np.uint8
    turbo = cv2.applyColorMap(np.arange(256, dtype=np.uint8)[:, None], cv2.COLORMAP_TURBO)[:, 0]
    turbo = turbo[:, ::-1].astype(int)  # RGB
    # the image half-blended with the colour map of its risk
    want = (128 * 0.5 + turbo[np.round(r[0] * 255).astype(int)] * 0.5).astype(int)
    assert np.abs(ov[50, :200].astype(int) - want).max() <= 1
    # the colour bar: 1.0 at the top, 0.0 at the bottom, a white line at the threshold
    bar = ov[:, 200 : 200 + bar_w].astype(int)
    assert np.abs(bar[0, 0] - turbo[255]).max() <= 1 and np.abs(bar[-1, 0] - turbo[0]).max() <= 1
    ty = round(0.75 * 99)
    assert (bar[ty] == 255).all()
    # labels are drawn in the white margin beside the bar
    assert (ov[:, 200 + bar_w :] < 128).any()


def test_colliding_stems_are_refused(model_pt, tmp_path, capsys) -> None:
    """a.jpg and a.png would both be risk/a.png: refused, naming both, nothing written."""
    folder = tmp_path / "imgs"
    folder.mkdir()
    img = np.zeros((8, 8, 3), np.uint8)
    cv2.imwrite(str(folder / "a.jpg"), img)
    cv2.imwrite(str(folder / "a.png"), img)
    out = tmp_path / "o"
    code, err = run_cli(["--model", str(model_pt), "--images", str(folder), "--out", str(out)],
                        capsys)  # fmt: skip
    assert code == 2
    assert "holds a.jpg and a.png: both would be written as risk/a.*" in one_error_line(err)
    assert not out.exists()
