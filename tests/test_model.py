"""The masked VAE: loss, shapes, config checks, weights files."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import torchvision

from terrainrisk.core.errors import ConfigError, InputError
from terrainrisk.learn.model import ModelConfig, TerrainVAE, check_input_size, masked_vae_loss

TINY = {"decoder_channels": [32, 16, 8], "bottleneck": 16}


def _batch(seed: int = 0, n: int = 2, size: tuple[int, int] = (16, 24)):
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(n, 3, *size, generator=g)
    recon = torch.rand(n, 3, *size, generator=g)
    mask = torch.zeros(n, 1, *size)
    mask[:, :, size[0] // 2 :, 4:12] = 1
    mu = torch.randn(n, 8, generator=g)
    logvar = torch.randn(n, 8, generator=g) * 0.1
    return x, recon, mask, mu, logvar


@pytest.mark.parametrize("norm", ["pixels", "mask"])
def test_masked_loss_ignores_pixels_outside_the_mask(norm: str) -> None:
    x, recon, mask, mu, logvar = _batch()
    before = masked_vae_loss(recon, x, mask, mu, logvar, beta=0.5, normalize=norm)
    outside = mask == 0
    x2 = torch.where(outside, torch.rand_like(x), x)
    recon2 = torch.where(outside, torch.full_like(recon, float("nan")), recon)
    after = masked_vae_loss(recon2, x2, mask, mu, logvar, beta=0.5, normalize=norm)
    for key in ("loss", "recon", "kl"):
        assert torch.equal(before[key], after[key]), key
    # ...while a change inside the mask does change the loss
    inside = masked_vae_loss(recon + mask * 0.1, x, mask, mu, logvar, 0.5, norm)
    assert inside["recon"] != before["recon"]


def test_masked_loss_normalisations_and_kl() -> None:
    x, recon, mask, mu, logvar = _batch()
    h, w = x.shape[-2:]
    err = ((recon - x) ** 2).mean(1)
    m = mask[:, 0]
    pix = masked_vae_loss(recon, x, mask, mu, logvar, beta=0.0, normalize="pixels")
    msk = masked_vae_loss(recon, x, mask, mu, logvar, beta=0.0, normalize="mask")
    want_pix = ((err * m).sum((1, 2)) / (h * w)).mean()
    want_msk = ((err * m).sum((1, 2)) / m.sum((1, 2))).mean()
    torch.testing.assert_close(pix["recon"], want_pix)
    torch.testing.assert_close(msk["recon"], want_msk)
    assert pix["loss"] == pix["recon"]  # beta = 0
    # KL of N(0, 1) against the prior is 0 and grows away from it
    zero = masked_vae_loss(recon, x, mask, torch.zeros(2, 8), torch.zeros(2, 8), 1.0)
    assert zero["kl"].item() == 0.0
    kl = masked_vae_loss(recon, x, mask, mu, logvar, beta=2.0)
    assert kl["kl"] > 0
    torch.testing.assert_close(kl["loss"], kl["recon"] + 2.0 * kl["kl"])


@pytest.mark.parametrize("upsample", ["nearest", "bilinear", "transposed"])
def test_vae_shapes_range_and_eval_uses_the_mean(upsample: str) -> None:
    torch.manual_seed(0)
    model = TerrainVAE(ModelConfig(decoder_upsample=upsample, **TINY), (32, 64))
    x = torch.rand(2, 3, 32, 64)
    model.train()
    recon, mu, logvar = model(x)
    assert recon.shape == x.shape and mu.shape == logvar.shape == (2, 16)
    assert recon.min() >= 0 and recon.max() <= 1
    model.eval()
    with torch.no_grad():
        a, mu_a, _ = model(x)
        b, _, _ = model(x, eps=torch.randn(2, 16))  # noise is ignored at inference
        assert torch.equal(a, b)
        assert torch.equal(a, model.decoder(mu_a))


def test_resnet50_and_group_norm_build() -> None:
    model = TerrainVAE(ModelConfig(backbone="resnet50", norm="group", **TINY), (32, 32))
    assert model.mu.in_features == 2048
    assert any(isinstance(m, torch.nn.GroupNorm) for m in model.modules())
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in model.modules())


def test_input_size_the_decoder_cannot_produce_is_a_config_error() -> None:
    cfg = ModelConfig()  # 5 stages -> multiples of 32
    assert check_input_size(cfg, [96, 160]) == (96, 160)
    with pytest.raises(ConfigError, match=r"train.input_size.*multiples of 32.*297x480"):
        check_input_size(cfg, [297, 480])
    with pytest.raises(ConfigError, match="input_size"):
        TerrainVAE(cfg, (100, 100))


def test_bad_config_values_name_the_key() -> None:
    with pytest.raises(ConfigError, match="model.backbone"):
        ModelConfig(backbone="vgg16").validate()
    with pytest.raises(ConfigError, match="model.decoder_upsample"):
        ModelConfig(decoder_upsample="pixelshuffle").validate()


def test_local_weights_are_loaded_and_mismatch_names_both(tmp_path: Path) -> None:
    torch.manual_seed(1)
    ref = torchvision.models.resnet18(weights=None)
    good = tmp_path / "r18.pth"
    torch.save(ref.state_dict(), good)
    model = TerrainVAE(ModelConfig(weights=str(good), **TINY), (32, 32))
    torch.testing.assert_close(model.encoder.conv1.weight, ref.conv1.weight)
    bad = tmp_path / "r50.pth"
    torch.save(torchvision.models.resnet50(weights=None).state_dict(), bad)
    with pytest.raises(InputError, match=r"r50.pth does not match backbone 'resnet18'"):
        TerrainVAE(ModelConfig(weights=str(bad), **TINY), (32, 32))
    with pytest.raises(InputError, match="not found"):
        TerrainVAE(ModelConfig(weights=str(tmp_path / "none.pth"), **TINY), (32, 32))


def test_photometric_normalisation_of_input_and_target() -> None:
    torch.manual_seed(0)
    x = 0.2 + 0.3 * torch.rand(2, 3, 32, 64)
    none = TerrainVAE(ModelConfig(**TINY), (32, 64))
    assert torch.equal(none.target(x), x)  # the paper: RGB as recorded
    shift = TerrainVAE(ModelConfig(photometric="shift", **TINY), (32, 64))
    scale = TerrainVAE(ModelConfig(photometric="scale", **TINY), (32, 64))
    for model in (shift, scale):
        t = model.target(x)
        med = t.flatten(2).median(dim=-1).values
        torch.testing.assert_close(med, torch.full_like(med, 0.5))  # each channel's median
    # shift removes an offset of the whole image, scale a gain per channel (a white balance)
    offset = torch.tensor([0.05, -0.04, 0.02]).view(1, 3, 1, 1)
    torch.testing.assert_close(shift.target(x + offset), shift.target(x))
    gain = torch.tensor([1.3, 0.8, 1.1]).view(1, 3, 1, 1)
    torch.testing.assert_close(scale.target(x * gain), scale.target(x))
    # the error map compares the reconstruction with the normalised image, not the raw one
    scale.eval()
    with torch.no_grad():
        recon, err = scale.inference(x)
    torch.testing.assert_close(err, ((recon - scale.target(x)) ** 2).mean(1))
    # a black channel does not blow up the gain; the target stays in the decoder's [0, 1]
    dark = x.clone()
    dark[:, 2] = 0.0
    t = scale.target(dark)
    assert torch.isfinite(t).all() and t.min() >= 0 and t.max() <= 1
    with pytest.raises(ConfigError, match="model.photometric"):
        ModelConfig(photometric="gamma", **TINY).validate()
