"""TorchScript / ONNX exports give the eager model's outputs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnxruntime as ort
import torch

from terrainrisk.learn.export import InferenceModule, export_onnx, export_torchscript
from terrainrisk.learn.model import ModelConfig, TerrainVAE


def _model() -> TerrainVAE:
    torch.manual_seed(0)
    model = TerrainVAE(ModelConfig(decoder_channels=[32, 16, 8], bottleneck=16), (32, 64))
    # a few training-mode passes give BatchNorm non-trivial running statistics
    model.train()
    with torch.no_grad():
        for _ in range(3):
            model(torch.rand(4, 3, 32, 64))
    return model.eval()


def test_torchscript_and_onnx_match_eager(tmp_path: Path) -> None:
    model = _model()
    x = torch.rand(5, 3, 32, 64, generator=torch.Generator().manual_seed(7))
    with torch.no_grad():
        want_r, want_e = InferenceModule(model)(x)
        eager_r, _, _ = model(x)
    assert torch.equal(want_r, eager_r)  # export wrapper = model in eval mode
    torch.testing.assert_close(want_e, ((eager_r - x) ** 2).mean(1))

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
