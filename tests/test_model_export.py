"""TorchScript / ONNX exports give the eager model's outputs; the int8 ONNX stays near float32."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

from terrainrisk.learn.export import (
    ExportError,
    InferenceModule,
    export_onnx,
    export_onnx_int8,
    export_torchscript,
)
from terrainrisk.learn.model import ModelConfig, TerrainVAE


def _model(photometric: str = "none") -> TerrainVAE:
    torch.manual_seed(0)
    cfg = ModelConfig(decoder_channels=[32, 16, 8], bottleneck=16, photometric=photometric)
    model = TerrainVAE(cfg, (32, 64))
    # a few training-mode passes give BatchNorm non-trivial running statistics
    model.train()
    with torch.no_grad():
        for _ in range(3):
            model(torch.rand(4, 3, 32, 64))
    return model.eval()


@pytest.mark.parametrize("photometric", ["none", "scale"])
def test_torchscript_and_onnx_match_eager(tmp_path: Path, photometric: str) -> None:
    model = _model(photometric)
    x = torch.rand(5, 3, 32, 64, generator=torch.Generator().manual_seed(7))
    with torch.no_grad():
        want_r, want_e = InferenceModule(model)(x)
        eager_r, _, _ = model(x)
    assert torch.equal(want_r, eager_r)  # export wrapper = model in eval mode
    torch.testing.assert_close(want_e, ((eager_r - model.target(x)) ** 2).mean(1))

    assert export_torchscript(model, tmp_path / "m.ts") <= 1e-4
    ts = torch.jit.load(str(tmp_path / "m.ts"))
    with torch.no_grad():
        r, e = ts(x)  # another batch size than the trace
    assert r.shape == (5, 3, 32, 64) and e.shape == (5, 32, 64)
    np.testing.assert_allclose(r.numpy(), want_r.numpy(), atol=1e-5)
    np.testing.assert_allclose(e.numpy(), want_e.numpy(), atol=1e-5)

    assert export_onnx(model, tmp_path / "m.onnx") <= 1e-4
    sess = ort.InferenceSession(str(tmp_path / "m.onnx"), providers=["CPUExecutionProvider"])
    assert [i.name for i in sess.get_inputs()] == ["image"]
    assert [o.name for o in sess.get_outputs()] == ["reconstruction", "error"]
    r, e = sess.run(None, {"image": x.numpy()})
    np.testing.assert_allclose(r, want_r.numpy(), atol=1e-4)
    np.testing.assert_allclose(e, want_e.numpy(), atol=1e-4)
    assert not list(tmp_path.glob(".*tmp"))  # atomic writes left nothing behind


def _images(n: int, seed: int) -> np.ndarray:
    """Smooth, image-like float32 (n, 3, 32, 64) in [0, 1]: colour gradients plus mild noise."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:32, 0:64] / np.array([32.0, 64.0])[:, None, None]
    out = []
    for _ in range(n):
        a, b, c = rng.random((3, 3, 1, 1))
        img = (
            0.2
            + 0.6 * (a * yy + b * xx + c) / (a + b + c)
            + 0.05 * rng.standard_normal((3, 32, 64))
        )
        out.append(np.clip(img, 0, 1))
    return np.stack(out).astype(np.float32)


@pytest.fixture(scope="module")
def fitted_onnx(tmp_path_factory) -> Path:
    """model.onnx of a VAE whose reconstruction follows its input (a random model's is nearly
    constant, so its error is the input's and hides any quantisation): the decoder fitted for
    30 steps on the latents of 16 frames (~1 s)."""
    model = _model()
    data = torch.from_numpy(_images(16, seed=5))
    with torch.no_grad():
        latents = model.encode(data)[0]
    opt = torch.optim.Adam(model.decoder.parameters(), 1e-2)
    model.decoder.train()
    for _ in range(30):
        loss = ((model.decoder(latents) - data) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    model.eval()
    path = tmp_path_factory.mktemp("int8") / "m.onnx"
    export_onnx(model, path, tol=1e-3)
    return path


def test_int8_onnx_is_quantised_and_near_float32(fitted_onnx: Path, tmp_path: Path) -> None:
    calib, check = _images(16, seed=1), _images(4, seed=2)
    diff = export_onnx_int8(fitted_onnx, tmp_path / "m8.onnx", calib, check=check)
    graph = onnx.load(str(tmp_path / "m8.onnx")).graph
    ops = [n.op_type for n in graph.node]
    assert ops.count("QuantizeLinear") >= 10 and ops.count("DequantizeLinear") >= 10
    # the output convolution keeps float32 weights (not a DequantizeLinear output)
    producer = {o: n for n in graph.node for o in n.output}
    head = producer[producer["reconstruction"].input[0]]
    assert head.op_type == "Conv" and producer.get(head.input[1]) is None
    assert [o.name for o in graph.output] == ["reconstruction", "error"]
    sess = {
        p.name: ort.InferenceSession(str(p), providers=["CPUExecutionProvider"])
        for p in (fitted_onnx, tmp_path / "m8.onnx")
    }
    x = _images(3, seed=3)  # deterministic frames neither calibrated nor checked on
    want, got = (s.run(["error"], {"image": x})[0] for s in sess.values())
    assert got.shape == want.shape == (3, 32, 64) and got.dtype == np.float32
    # measured: 0.026 of the mean error, correlation 0.9986; ranges from black frames instead
    # of these give 0.38 and 0.70 (the next test)
    rel = np.abs(got - want).mean() / want.mean()
    assert rel <= 0.06, rel
    assert np.corrcoef(got.ravel(), want.ravel())[0, 1] >= 0.995
    assert 0 <= diff["mean_rel_diff"] <= 0.06 and diff["max_abs_diff"] > 0
    assert not list(tmp_path.glob(".*tmp*"))


def test_int8_onnx_refuses_a_calibration_unlike_the_images(fitted_onnx, tmp_path: Path) -> None:
    """Ranges from black or grey frames clip real activations: the check against float32 fails
    and nothing is written."""
    for const in (0.0, 0.5):
        flat = np.full((4, 3, 32, 64), const, np.float32)
        with pytest.raises(ExportError, match="differ from the float32 model by"):
            export_onnx_int8(fitted_onnx, tmp_path / "m8.onnx", flat, check=_images(4, 2))
        assert not (tmp_path / "m8.onnx").exists()
