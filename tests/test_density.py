"""The density risk models (terrainrisk.learn.density), their training over seeds, and the
aggregation of evaluations over seeds."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from sklearn.mixture import GaussianMixture
from test_train_fixture import make_site

from terrainrisk.core.errors import ConfigError, InputError
from terrainrisk.eval.evaluation import aggregate_seeds, seed_models
from terrainrisk.learn.dataset import FramesDataset, load_site_frames
from terrainrisk.learn.density import (
    LOG_CHROMA_FEATURES,
    DensityModel,
    FeatureCache,
    PixelFeatures,
    cast_shadows,
    check_features,
    fit_mixture,
    min_pool,
    rgb_to_lab,
    sample_driven_pixels,
    share_feature_cache,
)
from terrainrisk.learn.export import export_onnx, export_torchscript
from terrainrisk.learn.model import ModelConfig, check_input_size
from terrainrisk.learn.risk import error_maps, load_model
from terrainrisk.learn.site_training import fit_density, seeds_of, train_site
from terrainrisk.learn.training import TrainConfig

FEATURES = ["a_centred", "b_centred", "L_std5", "L_std11", "L_contrast21"]  # an earlier default


def test_lab_matches_opencv() -> None:
    import cv2

    rng = np.random.default_rng(0)
    img = rng.random((8, 12, 3)).astype(np.float32)
    want = cv2.cvtColor(img, cv2.COLOR_RGB2LAB)
    got = rgb_to_lab(torch.from_numpy(img).permute(2, 0, 1)[None])[0].permute(1, 2, 0).numpy()
    np.testing.assert_allclose(got, want, atol=0.5)  # OpenCV's float Lab is tabulated


def test_features_shapes_and_centring() -> None:
    x = torch.rand(2, 3, 24, 40)
    f = PixelFeatures(["L", "a_centred", "L_std5"])(x)
    assert f.shape == (2, 3, 24, 40)
    # a centred channel has median 0 in every image (the site's overall colour removed)
    assert torch.allclose(f[:, 1].flatten(1).median(1).values, torch.zeros(2), atol=1e-4)
    assert (f[:, 2] >= 0).all()  # a standard deviation


def test_illumination_invariant_features() -> None:
    """Chromaticity of linear RGB and the texture of log luminance do not change when the light's
    intensity does (a shadow of the same light colour, another exposure), unlike L and its std."""
    torch.manual_seed(0)
    lin = torch.rand(1, 3, 24, 40) * 0.5 + 0.1

    def to_srgb(c):
        return torch.where(c > 0.0031308, 1.055 * c.clamp(min=1e-8) ** (1 / 2.4) - 0.055, 12.92 * c)

    names = ["r_chroma_centred", "g_chroma_centred", "logY_std5", "L_std5"]
    bright = PixelFeatures(names)(to_srgb(lin))
    dim = PixelFeatures(names)(to_srgb(lin * 0.4))
    np.testing.assert_allclose(dim[:, :2], bright[:, :2], atol=2e-3)
    # logY_std: the +1/255 floor keeps it finite at black; at these levels the change is small
    assert (dim[:, 2] - bright[:, 2]).abs().mean() < 0.05 * bright[:, 2].abs().mean()
    assert (dim[:, 3] - bright[:, 3]).abs().mean() > 0.2 * bright[:, 3].abs().mean()


def test_window_features_are_local_mean_and_contrast() -> None:
    """``<c>_mean<k>`` is the k x k mean of the centred channel and ``<c>_contrast<k>`` the
    channel minus it: a dark spot on bright ground has negative contrast, flat ground none."""
    import cv2

    x = torch.rand(1, 3, 20, 30)
    f = PixelFeatures(["L_centred", "L_mean5", "L_contrast5", "b_mean3"])(x)[0].numpy()
    want = cv2.blur(f[0], (5, 5), borderType=cv2.BORDER_CONSTANT)
    # away from the border (where the window is cut and its mean taken over what is inside)
    np.testing.assert_allclose(f[1][2:-2, 2:-2], want[2:-2, 2:-2], atol=1e-3)
    np.testing.assert_allclose(f[2], f[0] - f[1], atol=1e-4)
    flat = torch.full((1, 3, 9, 9), 0.6)
    flat[..., 4, 4] = 0.1
    c = PixelFeatures(["L_contrast3"])(flat)[0, 0]
    assert c[4, 4] < -10 and c[0, 0].abs() < 1e-4 and c[3, 3] > 0  # beside the spot: brighter


@pytest.mark.parametrize("k", [1, 3, 5, 7, 11, 21])
def test_min_pool_is_max_pool_of_the_negated_to_the_bit(k: int) -> None:
    """``min_pool`` (the minstd features' window minimum) equals ``-max_pool2d(-x)`` exactly, at
    the image's edges too (windows clipped), with ties, with images smaller than the window, and
    with the 1e9 stand-ins of the hood's windows."""
    import torch.nn.functional as F

    g = torch.Generator().manual_seed(k)
    for shape in [(2, 1, 24, 40), (1, 3, 7, 5), (1, 1, 1, 1), (1, 1, 3, 30)]:
        x = torch.randint(0, 5, shape, generator=g).float() * 0.25  # many ties
        x[..., : shape[2] // 2, :] = torch.rand(
            shape[0], shape[1], shape[2] // 2, shape[3], generator=g
        )
        x[..., 0, 0] = 1e9
        got = min_pool(x, k)
        assert got.dtype == x.dtype and got.shape == x.shape
        assert torch.equal(got, -F.max_pool2d(-x, k, 1, k // 2)), shape


def test_centred_channels_equal_the_whole_image_centring_to_the_bit() -> None:
    """The features centre each channel only when needed; the values are those of centring all
    channels at once (``image_median`` of CIELAB, ``_log_chromaticity``), with a hood too."""
    from terrainrisk.learn.density import _log_chromaticity, image_median, srgb_to_linear

    g = torch.Generator().manual_seed(5)
    x = (torch.rand(2, 3, 24, 32, generator=g) * 255).round() / 255
    names = ["L_centred", "a_centred", "b_centred", *LOG_CHROMA_FEATURES]
    for hood in (None, HOOD):
        model = DensityModel(names, 2, (24, 32), hood)
        t = model.featurize.terrain
        lab = rgb_to_lab(x)
        lc = _log_chromaticity(srgb_to_linear(x))
        want = torch.cat([lab - image_median(lab, t), lc - image_median(lc, t)], 1)
        with torch.no_grad():
            assert torch.equal(model.featurize(x), want)


def test_nll_in_blocks_is_the_nll_of_the_whole_batch(monkeypatch) -> None:
    """``nll`` takes the mixture's terms a block of pixels at a time (an odd block size here, so
    that blocks cross rows and images): the same numbers as over the whole batch at once."""
    import terrainrisk.learn.density as density

    g = torch.Generator().manual_seed(7)
    model = DensityModel(["L_std5", "lc_inv_mean3", "a_centred"], 3, (20, 28))
    model.means.copy_(torch.randn(3, 3, generator=g))
    a = torch.randn(3, 3, 3, generator=g) * 0.3 + torch.eye(3)
    model.prec_chol.copy_(torch.linalg.cholesky(a @ a.transpose(1, 2)))
    x = torch.rand(3, 3, 20, 28, generator=g)
    with torch.no_grad():
        whole = model._nll(model.standardised(x))
        monkeypatch.setattr(density, "NLL_BLOCK_PIXELS", 333)
        blocks = model.nll(x)
    assert blocks.shape == (3, 20, 28) and torch.equal(blocks, whole)


def test_minstd_is_the_least_textured_window_that_holds_the_pixel() -> None:
    """``L_minstd<k>`` is the smallest ``L_std<k>`` over the k x k windows that contain the pixel:
    flat ground beside a textured block keeps a window of flat ground (low where ``L_std`` sees
    the block's edge); inside the block every window is textured."""
    g = torch.Generator().manual_seed(0)
    x = torch.full((1, 3, 24, 40), 0.6)
    x[..., :, 20:] = 0.3 + 0.4 * torch.rand(1, 3, 24, 20, generator=g)  # texture right of col 20
    f = PixelFeatures(["L_std5", "L_minstd5"])(x)[0].numpy()
    std, minstd = f[0], f[1]
    want = np.empty_like(std)
    for r in range(std.shape[0]):
        for c in range(std.shape[1]):
            want[r, c] = std[max(r - 2, 0) : r + 3, max(c - 2, 0) : c + 3].min()
    np.testing.assert_allclose(minstd, want, rtol=1e-6)
    # ground one and two pixels left of the block: the plain std sees the block, minstd does not
    assert std[12, 18] > 5 and std[12, 19] > 5
    assert minstd[12, 18] < 0.3 and minstd[12, 19] < 0.3
    assert minstd[12, 30] > 5  # inside the block


HOOD = [[0.0, 1.0], [0.0, 0.75], [1.0, 0.75], [1.0, 1.0]]  # the bottom quarter of the image


def test_hood_is_left_out_of_the_medians_and_every_window() -> None:
    """With the hood excluded, every feature of a scene pixel is what the image without its hood
    rows gives (medians over the scene, windows over its pixels only, the least textured window
    among those mostly over the scene); with it in, the ground above the hood is textured."""
    g = torch.Generator().manual_seed(3)
    h, w = 32, 40
    x = torch.rand(1, 3, h, w, generator=g) * 0.05 + 0.55  # ground: faint texture
    x[..., 10:16, 5:12] = torch.rand(1, 3, 6, 7, generator=g) * 0.6 + 0.2  # a bush
    x[..., 24:, :] = torch.tensor([0.15, 0.15, 0.18]).view(1, 3, 1, 1)  # the hood, dark grey
    features = ["L_centred", "a_centred", "lc_inv_centred", "lc_inv_mean3", "L_std5",
                "L_minstd11", "logY_contrast5", "r_chroma_centred"]  # fmt: skip
    model = DensityModel(features, 2, (h, w), hood_polygon=HOOD)
    assert model.featurize.terrain is not None and int(model.featurize.terrain.sum()) == 24 * w
    with torch.no_grad():
        masked = model.featurize(x)[0, :, :24]
        cropped = PixelFeatures(features)(x[..., :24, :])[0]
        plain = PixelFeatures(features)(x)[0, :, :24]
    torch.testing.assert_close(masked, cropped, rtol=1e-5, atol=1e-5)
    std = features.index("L_std5")
    assert float(plain[std, 23].mean()) > 5.0 > float(masked[std, 23].max())  # the hood's edge
    # the other sizes the model is called at (predict resizes): the mask follows, nearest
    with torch.no_grad():
        assert model.featurize(torch.rand(1, 3, 16, 20)).shape == (1, len(features), 16, 20)


def test_hood_model_file_keeps_its_polygon(tmp_path) -> None:
    model_cfg, cfg, labels = _cfgs(tmp_path, seeds=1)
    model_cfg.exclude_hood = True
    out = tmp_path / "models" / "s" / "density"
    train_site(model_cfg, cfg, "s", labels, out, variant="density", hood_polygon=HOOD)
    loaded = load_model(out / "model.pt")
    assert loaded.arch["hood_polygon"] == HOOD and loaded.model.hood_polygon == HOOD
    assert loaded.model.featurize.terrain is not None
    x = torch.rand(2, 3, 32, 64)
    with torch.no_grad():
        want = DensityModel(FEATURES, 2, (32, 64), HOOD).featurize(x)
        torch.testing.assert_close(loaded.model.featurize(x), want)
    # without exclude_hood the polygon is not used (the colour floor's plain statistics)
    model_cfg.exclude_hood = False
    train_site(model_cfg, cfg, "s", labels, tmp_path / "plain", variant="density",
               hood_polygon=HOOD)  # fmt: skip
    plain = load_model(tmp_path / "plain" / "model.pt")
    assert plain.arch["hood_polygon"] == [] and plain.model.featurize.terrain is None
    # a model adapted from it keeps the source's hood, whatever this run is given
    model_cfg.exclude_hood = True
    adapt = TrainConfig(input_size=[32, 64], seeds=1, grid_images=1,
                        init_from=str(out / "model.pt"))  # fmt: skip
    train_site(model_cfg, adapt, "s", labels, tmp_path / "a", variant="density", hood_polygon=[])
    assert load_model(tmp_path / "a" / "model.pt").arch["hood_polygon"] == HOOD


def test_hood_covering_the_image_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="hood_polygon.*whole image"):
        DensityModel(FEATURES, 2, (16, 32), [[0, 0], [1, 0], [1, 1], [0, 1]])


def _srgb(lin: torch.Tensor) -> torch.Tensor:
    return torch.where(
        lin > 0.0031308, 1.055 * lin.clamp(min=1e-8) ** (1 / 2.4) - 0.055, 12.92 * lin
    )


def test_log_chromaticity_invariant_across_a_sky_lit_shadow() -> None:
    """A hand-built cast shadow: the same sandy surface lit by sun + bluish sky (left half) and by
    the sky only (right half). ``lc_inv_centred`` stays (almost) the same across it; CIELAB b, the
    log ratios and L_contrast do not; a grey-green shrub differs from the sand in ``lc_inv``."""
    albedo = torch.tensor([0.6, 0.45, 0.3]).view(1, 3, 1, 1)
    sky = torch.tensor([0.232, 0.273, 0.316]).view(1, 3, 1, 1)  # bluish: more blue than red
    light = torch.ones(1, 1, 12, 24)
    img = albedo * (sky + light * (torch.arange(24) < 12).float().view(1, 1, 1, 24))
    names = ["lc_inv_centred", "lc_rg_centred", "lc_bg_centred", "b_centred", "L_contrast21"]
    f = PixelFeatures(names)(_srgb(img.clamp(max=1)))[0]
    sun, shade = f[:, 6, 3], f[:, 6, 20]  # away from the shadow's edge
    step = (shade - sun).abs()
    assert step[0] < 0.02  # lc_inv: the sky-for-sun change is orthogonal to it
    assert step[1] > 0.1 and step[2] > 0.1  # each ratio moves (R/G down, B/G up)
    assert shade[1] < sun[1] and shade[2] > sun[2]
    assert step[3] > 5  # CIELAB b (yellow-blue) moves by several units
    assert shade[4] < -5  # and the shadow is darker than its 21 x 21 surroundings
    shrub = torch.tensor([0.2, 0.3, 0.2]).view(1, 3, 1, 1).expand(1, 3, 12, 24)
    g = PixelFeatures(["lc_inv_centred"])(_srgb(torch.cat([img.clamp(max=1), shrub], 3)))[0, 0]
    assert (g[6, 30] - g[6, 3]).abs() > 10 * step[0]


def test_chromaticity_texture_ignores_a_shadow_edge_but_not_leaves() -> None:
    """``lc_inv_std<k>`` is the local std of ``lc_inv_centred``: across the edge of a sky-lit cast
    shadow on one surface it stays near its floor, where ``L_std<k>`` sees a step of tens of L;
    leaves against soil (a shrub's texture) raise both."""
    albedo = torch.tensor([0.6, 0.45, 0.3]).view(1, 3, 1, 1)
    sky = torch.tensor([0.232, 0.273, 0.316]).view(1, 3, 1, 1)
    sun = (torch.arange(32) < 16).float().view(1, 1, 1, 32)
    img = albedo * (sky + sun * torch.ones(1, 1, 16, 32))
    leaves = torch.tensor([0.1, 0.25, 0.08]).view(1, 3, 1, 1)
    chequer = ((torch.arange(16).view(-1, 1) + torch.arange(16).view(1, -1)) % 2 == 0).float()
    shrub = torch.where(chequer.bool(), leaves.expand(1, 3, 16, 16), albedo * (sky + 1))
    scene = torch.cat([img, shrub], 3).clamp(max=1)
    f = PixelFeatures(["lc_inv_std5", "L_std5", "lc_inv_minstd5"])(_srgb(scene))[0]
    edge = (8, 15)  # the last sunlit column, its 5 x 5 window half in the shadow
    assert float(f[1][edge]) > 10  # L sees the shadow's edge as texture
    assert float(f[0][edge]) < 0.03  # the invariant chromaticity does not
    assert float(f[0][8, 40]) > 10 * float(f[0][edge])  # the chequered leaves and soil
    torch.testing.assert_close(f[2], -torch.nn.functional.max_pool2d(-f[0][None], 5, 1, 2)[0])


def test_relative_and_positive_contrast() -> None:
    """``logY_contrast<k>`` is log luminance minus its k x k mean (the same for a dark spot at any
    exposure); ``L_contrastpos<k>`` keeps only the brighter-than-surroundings part of L's."""
    lin = torch.full((1, 3, 9, 9), 0.4)
    lin[..., 4, 4] = 0.1
    a = PixelFeatures(["logY_contrast3", "L_contrastpos3", "L_contrast3"])(_srgb(lin))[0]
    b = PixelFeatures(["logY_contrast3"])(_srgb(lin * 0.3))[0, 0]
    # log(0.1 / 0.4) * 8 / 9 ~ -1.23; the +1/255 floor moves it a little at 0.3x the light
    assert a[0, 4, 4] < -1 and abs(float(b[4, 4] - a[0, 4, 4])) < 0.1
    assert a[1, 4, 4] == 0 and a[2, 4, 4] < -10 and a[1, 3, 3] == a[2, 3, 3] > 0


def test_smoothed_chromaticity_averages_the_noise_of_a_dark_patch() -> None:
    """``lc_inv_mean<k>`` is the k x k mean of ``lc_inv_centred`` (the pixels inside the image):
    on a flat sky-lit (dark) patch with 8-bit camera noise its spread is a fraction of the
    per-pixel chromaticity's, which is nearly twice the sunlit patch's."""
    rng = np.random.default_rng(2)
    albedo = np.array([0.6, 0.45, 0.3])
    sky = np.array([0.232, 0.273, 0.316])
    lin = np.broadcast_to(albedo * sky, (48, 64, 3)).copy()
    lin[:, :32] = albedo * (sky + 1.0)  # the left half in the sun
    srgb = _srgb(torch.from_numpy(lin).permute(2, 0, 1)[None].float().clamp(max=1))
    noisy = (srgb + torch.from_numpy(rng.normal(0, 2 / 255, srgb.shape)).float()).clamp(0, 1)
    f = PixelFeatures(["lc_inv_centred", "lc_inv_mean5"])(noisy)[0]
    want = torch.nn.functional.avg_pool2d(f[None, :1], 5, 1, 2, count_include_pad=False)[0, 0]
    torch.testing.assert_close(f[1], want)
    inner = (slice(4, -4), slice(40, -4))  # the dark half, away from the edges
    sun = (slice(4, -4), slice(4, 24))
    assert float(f[0][inner].std()) > 1.5 * float(f[0][sun].std())
    assert float(f[1][inner].std()) < 0.35 * float(f[0][inner].std())


def _track_and_foliage(rng: np.random.Generator, h: int = 48, w: int = 64) -> np.ndarray:
    """A frame (h, w, 3) uint8 with 8-bit noise: a sandy track in the lower two thirds, its left
    half in the sun and its right half in a sky-lit shadow, below dark sky-lit foliage whose
    ``lc_inv`` is the sunlit sand's but whose log(R/G) lies beyond the sand's in sun or shade."""
    sand = np.array([0.6, 0.45, 0.3])
    sky = np.array([0.232, 0.273, 0.316])
    sun = sand * (sky + 1)
    inv = np.log(sun[0] / sun[1]) + np.log(sun[2] / sun[1])  # log(R/G) + log(B/G)
    rg = -0.3  # sunlit sand 0.25, in the shadow 0.12
    lin = np.empty((h, w, 3))
    lin[:] = sun
    lin[:, w // 2 :] = sand * sky
    lin[: h // 3] = 0.08 * np.array([np.exp(rg), 1.0, np.exp(inv - rg)])
    srgb = _srgb(torch.from_numpy(lin).permute(2, 0, 1).clamp(max=1)).permute(1, 2, 0).numpy()
    return np.clip(np.round(srgb * 255 + rng.normal(0, 2, srgb.shape)), 0, 255).astype(np.uint8)


def test_default_features_tell_sky_lit_foliage_from_the_track_in_sun_and_shade() -> None:
    """The forest site's failure (docs/risk_models.md "A forest site"): dark foliage lit by the
    sky can share the sunlit track's shadow-invariant chromaticity and, flat, its texture. The
    default features of conf/model/density.yaml, fitted on a track half in the sun and half in a
    sky-lit shadow, call nearly all of that foliage less likely than the track's 99th percentile;
    the invariant chromaticity and texture alone (the default before) call few of it so."""
    from pathlib import Path

    from omegaconf import OmegaConf

    conf = Path(__file__).resolve().parent.parent / "conf/model/density.yaml"
    default = list(OmegaConf.load(conf).features)
    rng = np.random.default_rng(5)
    frames = [_track_and_foliage(rng) for _ in range(6)]
    h, w = frames[0].shape[:2]
    mask = np.zeros((h, w), bool)
    mask[h // 3 + 3 :] = True  # the track, a few rows clear of the foliage
    test = torch.from_numpy(_track_and_foliage(rng)).permute(2, 0, 1)[None].float() / 255
    flagged = {}
    for name, feats in (("default", default),
                        ("before", ["lc_inv_mean3", "L_std5", "L_minstd5", "L_minstd11"])):  # fmt: skip
        model = DensityModel(feats, 2, (h, w))
        samples = sample_driven_pixels(frames, [mask] * len(frames), model.featurize, 1000, 0)
        fit_mixture(model, samples, "full", 1e-3, 100, seed=0)
        with torch.no_grad():
            nll = model.nll(test)[0].numpy()
        # away from the windows that reach an edge (foliage | track, sun | shadow, the border)
        track = np.concatenate([nll[h // 3 + 6 : -3, 3 : w // 2 - 4].ravel(),
                                nll[h // 3 + 6 : -3, w // 2 + 4 : -3].ravel()])  # fmt: skip
        foliage = nll[3 : h // 3 - 4, 3:-3]
        flagged[name] = float(np.mean(foliage > np.quantile(track, 0.99)))
    assert flagged["default"] > 0.95, flagged
    assert flagged["before"] < 0.5, flagged


@pytest.mark.parametrize(
    "bad", [[], ["hue"], ["L_std4"], ["L_std1"], ["logY_std2"], ["r_chroma"], ["L_contrast4"],
            ["a_mean1"], ["Y_contrast5"], ["lc_inv"], ["logY_contrastpos4"], ["L_minstd4"],
            ["a_minstd5"], ["lc_inv_mean4"], ["lc_rg_mean3"], ["lc_inv_std4"], ["lc_rg_std5"]],
)  # fmt: skip
def test_unknown_features_are_config_errors(bad) -> None:
    with pytest.raises(ConfigError, match="model.features"):
        check_features(bad)


def test_trimmed_fit_ignores_the_masks_stray_pixels() -> None:
    """5 % of the 'driven' samples are scattered far from the driven terrain (grass, the edge
    of a bush): untrimmed, the mixture stretches a component over them and a far pixel looks
    familiar; trimmed, it is unlikely, while the driven terrain keeps its fit."""
    rng = np.random.default_rng(3)
    driven = rng.normal(0.0, 1.0, size=(4750, len(FEATURES)))
    stray = rng.uniform(-12.0, 12.0, size=(250, len(FEATURES)))
    samples = np.concatenate([driven, stray])
    nll = {}
    for trim in (0.0, 0.06):
        model = DensityModel(FEATURES, 2, (1, 2))
        fit_mixture(model, samples, "full", 1e-3, 200, seed=0, trim=trim)
        z_stray = (torch.full((len(FEATURES),), 6.0) - model.feat_mean) / model.feat_std
        z_driven = (torch.zeros(len(FEATURES)) - model.feat_mean) / model.feat_std
        y = torch.stack([z_driven, z_stray])[:, None, :] - model.means[None]
        y = torch.einsum("pkd,kde->pke", y, model.prec_chol)
        log_det = torch.diagonal(model.prec_chol, dim1=-2, dim2=-1).log().sum(-1)
        log_prob = -0.5 * (y * y).sum(-1) + log_det + model.log_weights
        nll[trim] = (-torch.logsumexp(log_prob, -1)).numpy()
    assert nll[0.06][1] > nll[0.0][1] + 20  # the stray pixels: familiar untrimmed, unlikely trimmed
    assert abs(nll[0.06][0] - nll[0.0][0]) < 1.0  # the driven terrain: as likely as before


def test_model_nll_equals_scikit_learn() -> None:
    rng = np.random.default_rng(1)
    model = DensityModel(FEATURES, 3, (16, 24))
    x = torch.rand(2, 3, 16, 24)
    with torch.no_grad():
        f = model.featurize(x).permute(0, 2, 3, 1).reshape(-1, len(FEATURES)).double().numpy()
    samples = f[rng.choice(len(f), 500, replace=False)]
    fit_mixture(model, samples, "full", 1e-3, 100, seed=0)
    z = (f - samples.mean(0)) / samples.std(0)
    ref = GaussianMixture(3, covariance_type="full", reg_covar=1e-3, max_iter=100, random_state=0)
    ref.fit((samples - samples.mean(0)) / samples.std(0))
    with torch.no_grad():
        got = model.nll(x).flatten().numpy()
    np.testing.assert_allclose(got, -ref.score_samples(z), rtol=1e-4, atol=1e-3)
    _, err = model.inference(x)
    assert err.shape == (2, 16, 24) and float(err.min()) >= 0 and float(err.max()) < 1


def test_fit_draws_only_driven_pixels() -> None:
    # frames whose undriven half is a colour never seen inside the mask: no sample may carry it
    img = np.zeros((10, 20, 3), np.uint8)
    img[:, :10] = (200, 30, 30)  # red: undriven
    img[:, 10:] = (90, 90, 90)  # grey: driven
    mask = np.zeros((10, 20), bool)
    mask[:, 10:] = True
    featurize = PixelFeatures(["L", "a", "b"])
    samples = sample_driven_pixels([img, img], [mask, mask], featurize, 50, seed=0)
    assert samples.shape == (100, 3)
    assert np.abs(samples[:, 1]).max() < 1.0  # a of grey ~ 0; red has a ~ 60
    with pytest.raises(InputError, match="no training frame has a driven pixel"):
        sample_driven_pixels([img], [np.zeros_like(mask)], featurize, 50, seed=0)


def test_cast_shadows_darken_and_blue_only_the_shadow_keeping_lc_inv() -> None:
    # one flat surface: the shadow is darker and bluer inside, unchanged far from it, and the
    # shadow-invariant chromaticity of the surface barely moves (8-bit rounding only)
    img = np.full((60, 100, 3), (150, 120, 90), np.uint8)
    mask = np.zeros((60, 100), bool)
    mask[40:50, 45:55] = True
    out = cast_shadows(img, mask, np.random.default_rng(3))
    assert out.shape == img.shape and out.dtype == np.uint8
    lum = out.astype(float).sum(-1)
    dark = lum < 0.8 * lum.max()
    import cv2

    n, blobs = cv2.connectedComponents(dark.astype(np.uint8))
    assert n > 1
    for k in range(1, n):  # each shadow (or overlapping group) is centred on a driven pixel
        assert (mask & (blobs == k)).any()
    assert dark.mean() < 0.5  # a few soft ellipses, not the whole frame
    # sizes from a far bush's sliver to a near one's wide shadow (SHADOW_AXES of the height)
    rng = np.random.default_rng(0)
    areas = [(cast_shadows(img, mask, rng).sum(-1) < 0.8 * lum.max()).mean() for _ in range(40)]
    assert min(areas) < 0.01 and max(areas) > 0.05
    assert (out[dark][:, 2] / out[dark][:, 0]).min() >= 90 / 150 - 0.02  # bluer (or as blue)
    feats = PixelFeatures(["lc_inv_centred"])
    before = feats(torch.from_numpy(img.transpose(2, 0, 1))[None].float() / 255)
    after = feats(torch.from_numpy(out.transpose(2, 0, 1))[None].float() / 255)
    assert (after - before).abs().max() < 0.05
    assert np.array_equal(out, cast_shadows(img, mask, np.random.default_rng(3)))  # seeded
    assert np.array_equal(cast_shadows(img, np.zeros_like(mask), np.random.default_rng(3)), img)


def test_shadow_share_replaces_that_share_of_samples_with_shadowed_ones() -> None:
    # a flat grey drive: without shadows every sample has the same L; with shadows = 0.5 about
    # half of them (those inside a synthetic shadow) are darker, and none is brighter
    img = np.full((40, 60, 3), 160, np.uint8)
    mask = np.zeros((40, 60), bool)
    mask[20:, 20:40] = True
    featurize = PixelFeatures(["L"])
    plain = sample_driven_pixels([img] * 4, [mask] * 4, featurize, 200, seed=0)
    shaded = sample_driven_pixels([img] * 4, [mask] * 4, featurize, 200, seed=0, shadows=0.5)
    assert plain.shape == shaded.shape == (800, 1)
    assert np.ptp(plain) < 1e-4
    darker = shaded[:, 0] < plain[0, 0] - 1.0
    assert 0.05 < darker.mean() <= 0.5
    assert shaded.max() <= plain.max() + 1e-4


def _cfgs(tmp_path, seeds: int = 2):
    model_cfg = ModelConfig(kind="density", features=FEATURES, components=2, pixels_per_frame=300)
    cfg = TrainConfig(input_size=[32, 64], seeds=seeds, grid_images=1)
    labels = make_site(tmp_path / "labels" / "s", n=6)
    return model_cfg, cfg, labels


def test_feature_cache_returns_the_features_of_each_image_to_the_bit() -> None:
    torch.manual_seed(0)
    x = torch.rand(5, 3, 24, 40)
    hood = np.ones((24, 40), bool)
    hood[20:, :] = False  # the hood: the bottom rows
    plain = PixelFeatures(["lc_inv_mean3", "L_std5", "L_minstd5"])
    hooded = PixelFeatures(["lc_inv_mean3", "L_std5", "L_minstd5"], hood)
    other = PixelFeatures(["L", "L_std5", "L_minstd11"])
    cache = FeatureCache()
    with torch.no_grad():
        # batches that mix looked-up and new images, in other orders and sizes than before
        for featurize in (plain, hooded, other):
            for batch in (x[:2], x[1:4], x[[4, 0, 2]], x, x[3:4]):
                assert torch.equal(cache.features(featurize, batch), featurize(batch))
    # each (settings, image) computed once: 5 images under three settings
    assert cache.misses == 15 and cache.hits == 3 * (2 + 3 + 3 + 5 + 1) - 15
    # another image, one bit apart, is not another's features
    y = x.clone()
    y[0, 0, 0, 0] = torch.nextafter(y[0, 0, 0, 0], torch.tensor(2.0))
    with torch.no_grad():
        assert torch.equal(cache.features(plain, y[:1]), plain(y[:1]))
    assert cache.misses == 16


def test_feature_cache_stays_within_its_budget() -> None:
    x = torch.rand(6, 3, 24, 40)
    featurize = PixelFeatures(["L", "L_std5"])
    per_image = 2 * 24 * 40 * 4
    cache = FeatureCache(budget_bytes=3 * per_image)
    with torch.no_grad():
        for _ in range(2):
            assert torch.equal(cache.features(featurize, x), featurize(x))
    assert cache.used_bytes == 3 * per_image
    assert cache.misses == 6 + 3 and cache.hits == 3  # past the budget: computed each time


def test_shared_feature_cache_fits_the_same_models_as_none(tmp_path) -> None:
    """A variant's seeds sharing one cache (as train_site and the adaptation curve do) fit,
    scale and score exactly as each computing its own features; export bypasses the cache."""
    model_cfg, cfg, labels = _cfgs(tmp_path)
    data = load_site_frames(labels, "s", 0.01)
    n = len(data.frames)
    train = FramesDataset(data.frames, np.arange(n - 2), (32, 64))
    val = FramesDataset(data.frames, np.arange(n - 3, n), (32, 64))  # one frame in both
    cache = FeatureCache()
    x = torch.stack([val[i][0] for i in range(len(val))])
    for seed in (0, 1):
        alone = fit_density(model_cfg, seed, train, val)
        shared = fit_density(model_cfg, seed, train, val, feature_cache=cache)
        assert shared.feature_cache is cache and alone.feature_cache is None
        for k, v in alone.state_dict().items():
            assert torch.equal(v, shared.state_dict()[k]), k
        with torch.no_grad():
            assert torch.equal(alone.inference(x)[1], shared.inference(x)[1])
        # traced with the cache shared: the graph computes the features itself
        assert export_torchscript(shared, tmp_path / f"m{seed}.ts", check=x) == 0
        traced = torch.jit.load(str(tmp_path / f"m{seed}.ts"))
        with torch.no_grad():
            assert torch.equal(traced(x + 0.01)[1], alone.inference(x + 0.01)[1])
        share_feature_cache(shared, None)
        assert shared.feature_cache is None
    assert cache.hits > cache.misses  # the second seed and the validation looked them up


def test_density_is_low_on_driven_terrain_high_elsewhere(tmp_path) -> None:
    model_cfg, cfg, labels = _cfgs(tmp_path)
    data = load_site_frames(labels, "s", 0.01)
    ds = FramesDataset(data.frames, np.arange(len(data.frames)), (32, 64))
    model = fit_density(model_cfg, 0, ds, ds)
    x, m, _ = ds[0]
    _, err = model.inference(x[None])
    inside, outside = err[0][m[0] > 0], err[0][m[0] == 0]
    assert float(inside.mean()) < float(outside.mean())


def test_train_site_writes_every_seed_and_seeds_differ(tmp_path) -> None:
    model_cfg, cfg, labels = _cfgs(tmp_path, seeds=3)
    assert seeds_of(model_cfg, cfg) == [0, 1, 2]
    assert seeds_of(ModelConfig(seeds=1), cfg) == [0]
    out = tmp_path / "models" / "s" / "density"
    m = train_site(model_cfg, cfg, "s", labels, out, variant="density")
    assert [s["seed"] for s in m["seeds"]] == [0, 1, 2]
    for name in ("model.pt", "model.ts", "model.onnx", "metrics.json"):
        assert (out / name).is_file(), name
    assert (out / "live" / "plots" / "images").is_dir()
    paths = seed_models(out / "model.pt")
    assert [p.parent.name for p in paths] == ["seed_1", "seed_2"]
    states = [load_model(p).model.state_dict() for p in [out / "model.pt", *paths]]
    assert not torch.equal(states[0]["means"], states[1]["means"])  # seeds give other models
    loaded = load_model(out / "model.pt")
    assert loaded.meta["variant"] == "density" and loaded.meta["seed"] == 0
    img = np.full((40, 80, 3), 120, np.uint8)
    e = error_maps(loaded, img[None])
    assert e.shape == (1, 32, 64) and np.isfinite(e).all()


def test_variant_input_size_overrides_train_input_size(tmp_path) -> None:
    # model.<variant>.input_size wins over train.input_size: the fit, the model file's arch and
    # the error maps use it; a bad size names the model key, not the train key
    model_cfg, cfg, labels = _cfgs(tmp_path, seeds=1)
    model_cfg.input_size = [24, 40]
    assert check_input_size(model_cfg, cfg.input_size) == (24, 40)
    out = tmp_path / "models" / "s" / "density"
    train_site(model_cfg, cfg, "s", labels, out, variant="density")
    loaded = load_model(out / "model.pt")
    assert list(loaded.input_size) == [24, 40]
    assert error_maps(loaded, np.full((1, 40, 80, 3), 120, np.uint8)).shape == (1, 24, 40)
    with pytest.raises(ConfigError, match=r"model\.input_size.*at least 8x8"):
        check_input_size(ModelConfig(kind="density", input_size=[4, 40]), [96, 160])
    with pytest.raises(ConfigError, match=r"model\.input_size.*multiples of 32"):
        check_input_size(ModelConfig(kind="vae", input_size=[100, 160]), [96, 160])
    assert check_input_size(ModelConfig(kind="vae"), [96, 160]) == (96, 160)


def test_image_median_is_the_sorted_element_with_ties_and_any_size() -> None:
    # eager selects (kthvalue), exports sort: both must give the ((n - 1) // 2)-th smallest value
    from terrainrisk.learn.density import image_median

    rng = torch.Generator().manual_seed(0)
    for shape in [(2, 3, 48, 80), (1, 1, 5, 7), (3, 2, 4, 4), (1, 1, 1, 1)]:
        x = torch.randn(*shape, generator=rng)
        x[0, 0, : shape[2] // 2] = 0.25  # ties
        flat = x.flatten(2)
        k = (flat.shape[-1] - 1) // 2
        want = flat.sort(dim=-1).values[..., k : k + 1].unsqueeze(-1)
        assert torch.equal(image_median(x), want), shape


def test_exports_match_eager(tmp_path) -> None:
    features = [*FEATURES, "L_minstd5", "lc_inv_centred", "lc_inv_mean3", "lc_inv_std5"]
    for hood in (None, HOOD):
        _check_exports(tmp_path, features, hood)


def _check_exports(tmp_path, features: list[str], hood) -> None:
    model = DensityModel(features, 2, (16, 32), hood)
    x = torch.rand(3, 3, 16, 32)
    # flat windows far from the image's median (sky, deep shadow): where float32 box sums lost
    # the variance's digits and the eager and exported std differed by ~1e-2 of L
    x[0, :, :, :10] = 0.95
    x[0, :, :, 10:14] = 0.05
    with torch.no_grad():
        f = model.featurize(x).permute(0, 2, 3, 1).reshape(-1, len(features)).double().numpy()
    fit_mixture(model, f, "full", 1e-3, 50, seed=0)
    assert export_torchscript(model, tmp_path / "m.ts", check=x, tol=1e-3) <= 1e-4
    assert export_onnx(model, tmp_path / "m.onnx", check=x, tol=1e-3) <= 1e-4


def test_local_std_is_the_float64_window_std() -> None:
    """``L_std<k>``: the std of L over the k x k window's pixels inside the image, floored, to
    float32 precision also where the window is flat and far from the image's median."""
    g = torch.Generator().manual_seed(1)
    x = torch.rand(1, 3, 12, 20, generator=g)
    x[..., :, :8] = 0.97  # flat sky
    f = PixelFeatures(["L_centred", "L_std5"])(x)[0].double().numpy()
    lum, std = f[0], f[1]
    want = np.empty_like(std)
    for r in range(12):
        for c in range(20):
            w = lum[max(r - 2, 0) : r + 3, max(c - 2, 0) : c + 3]
            want[r, c] = np.sqrt(w.var() + 0.25**2)
    np.testing.assert_allclose(std, want, atol=2e-5)
    assert abs(std[6, 2] - 0.25) < 1e-5  # the flat window: the floor


def test_aggregate_seeds_mean_and_sample_std() -> None:
    docs = [
        {"auroc": 0.9, "ground_pct": 80.0, "vegetation_pct": 70.0, "model": {"seed": 0}},
        {"auroc": 0.8, "ground_pct": 90.0, "vegetation_pct": None, "model": {"seed": 1}},
        {"auroc": 0.7, "ground_pct": 85.0, "vegetation_pct": 60.0, "model": {"seed": 2}},
    ]
    agg = aggregate_seeds(docs)
    assert agg["n"] == 3 and [v["seed"] for v in agg["values"]] == [0, 1, 2]
    assert agg["auroc"]["mean"] == pytest.approx(0.8)
    assert agg["auroc"]["std"] == pytest.approx(0.1)  # ddof 1
    assert agg["vegetation_pct"]["mean"] == pytest.approx(65.0)  # None left out
    one = aggregate_seeds(docs[:1])
    assert one["auroc"] == {"mean": 0.9, "std": 0.0}


def test_map_adapt_moves_with_the_amount_of_new_data() -> None:
    from terrainrisk.learn.density import map_adapt

    rng = np.random.default_rng(0)
    model = DensityModel(["L", "a"], 1, (8, 8))
    fit_mixture(model, rng.normal(0.0, 1.0, (2000, 2)), "full", 1e-6, 100, seed=0)
    src = model.means.clone()
    target = np.array([3.0, -2.0])  # in raw feature units (source standardisation ~ N(0, 1))
    few = rng.normal(target, 0.5, (5, 2))
    many = rng.normal(target, 0.5, (5000, 2))
    a = DensityModel(["L", "a"], 1, (8, 8))
    a.load_state_dict(model.state_dict())
    map_adapt(a, few, relevance=16.0, reg_covar=1e-6)
    b = DensityModel(["L", "a"], 1, (8, 8))
    b.load_state_dict(model.state_dict())
    map_adapt(b, many, relevance=16.0, reg_covar=1e-6)
    z_target = torch.from_numpy((target - model.feat_mean.numpy()) / model.feat_std.numpy())
    d_src = (src[0] - z_target.float()).norm()
    d_few = (a.means[0] - z_target.float()).norm()
    d_many = (b.means[0] - z_target.float()).norm()
    assert d_many < 0.05 * d_src < d_few < d_src  # a lot of new driving replaces the model
    # and the adapted covariance is that of the new data (std 0.5 in raw units)
    cov = torch.linalg.inv(b.prec_chol[0] @ b.prec_chol[0].T).numpy()
    np.testing.assert_allclose(np.sqrt(np.diag(cov)) * model.feat_std.numpy(), 0.5, rtol=0.1)


def test_trimmed_adaptation_ignores_stray_new_site_pixels() -> None:
    """A few seconds of a new site's masks with some grass on the track: the trimmed MAP step
    follows the new terrain and leaves the stray cluster out; the plain one pulls a component
    towards it."""
    from terrainrisk.learn.density import map_adapt

    rng = np.random.default_rng(1)
    model = DensityModel(["L", "a"], 2, (8, 8))
    fit_mixture(model, rng.normal(0.0, 1.0, (4000, 2)), "full", 1e-6, 100, seed=0)
    terrain = rng.normal([1.0, 0.5], 0.4, (960, 2))
    stray = rng.normal([-4.0, 4.0], 0.2, (40, 2))  # 4 %: within the 5 % trimmed
    new = np.concatenate([terrain, stray])
    plain, trimmed = (DensityModel(["L", "a"], 2, (8, 8)) for _ in range(2))
    for m, trim in ((plain, 0.0), (trimmed, 0.05)):
        m.load_state_dict(model.state_dict())
        map_adapt(m, new, relevance=16.0, reg_covar=1e-6, trim=trim)
    probe = torch.tensor([[-4.0, 4.0]])
    z = (probe - model.feat_mean) / model.feat_std

    def nll(m):
        d = z[:, None, :] - m.means[None]
        y = torch.einsum("pkd,kde->pke", d, m.prec_chol)
        ld = torch.diagonal(m.prec_chol, dim1=-2, dim2=-1).log().sum(-1)
        return -torch.logsumexp(-0.5 * (y * y).sum(-1) + ld + m.log_weights, -1)

    assert nll(trimmed) > nll(plain) + 5  # the stray cluster stays unlikely when trimmed
    # and both moved to the new terrain
    for m in (plain, trimmed):
        assert (
            (m.means - (torch.tensor([1.0, 0.5]) - m.feat_mean) / m.feat_std).norm(dim=1)
        ).min() < 0.3


def test_init_from_adapts_the_given_model(tmp_path) -> None:
    # a model trained on one site, adapted with another site's first frames: the result starts
    # from the given weights (a large relevance keeps it there), and another source gives
    # another result
    model_cfg, cfg, labels = _cfgs(tmp_path, seeds=1)
    other = make_site(tmp_path / "labels" / "t", n=6, seed=5)
    src = tmp_path / "models" / "s" / "density"
    train_site(model_cfg, cfg, "s", labels, src, variant="density")
    stay = TrainConfig(input_size=[32, 64], seeds=1, grid_images=1, init_from=str(src / "model.pt"),
                       adapt_relevance=1e9, drive_seconds=0.0)  # fmt: skip
    train_site(model_cfg, stay, "t", other, tmp_path / "a", variant="density")
    source = load_model(src / "model.pt").model
    adapted = load_model(tmp_path / "a" / "model.pt").model
    assert torch.allclose(adapted.means, source.means, atol=1e-4)
    assert torch.equal(adapted.feat_mean, source.feat_mean)  # the source's standardisation
    moved = TrainConfig(input_size=[32, 64], seeds=1, grid_images=1, init_from=str(src / "model.pt"),
                        adapt_relevance=1.0)  # fmt: skip
    train_site(model_cfg, moved, "t", other, tmp_path / "b", variant="density")
    assert not torch.allclose(load_model(tmp_path / "b" / "model.pt").model.means, source.means)
    wrong = ModelConfig(kind="density", features=["L", "a"], components=2, pixels_per_frame=300)
    with pytest.raises(InputError, match="other settings than this variant"):
        train_site(wrong, stay, "t", other, tmp_path / "c", variant="density")


def test_drive_seconds_keeps_the_first_seconds(tmp_path) -> None:
    from terrainrisk.learn.site_training import limit_drive

    _, _, labels = _cfgs(tmp_path)
    data = load_site_frames(labels, "s", 0.01)
    t = data.frames["stamp_ns"].to_numpy()
    span = (t.max() - t.min()) / 1e9
    half = limit_drive(data, span / 2)
    assert 2 <= len(half.frames) < len(data.frames)
    assert (half.frames["stamp_ns"] - t.min()).max() <= span / 2 * 1e9
    assert limit_drive(data, 0.0) is data
    with pytest.raises(InputError, match="need at least 2"):
        limit_drive(data, 1e-9)


def test_lrel_texture_is_unchanged_by_exposure_where_l_texture_is_not() -> None:
    """The same scene at 0.3 of the light (linear RGB times 0.3, as at dusk): Lrel_std5 and
    Lrel_minstd5 keep their values, L_std5 falls with the exposure."""
    from terrainrisk.learn.density import PixelFeatures, srgb_to_linear

    g = torch.Generator().manual_seed(0)
    x = torch.rand(1, 3, 40, 60, generator=g) * 0.7 + 0.2
    lin = srgb_to_linear(x) * 0.3
    dim = torch.where(lin > 0.0031308, 1.055 * lin ** (1 / 2.4) - 0.055, 12.92 * lin)
    f = PixelFeatures(["L_std5", "Lrel_std5", "Lrel_minstd5"])
    bright, dark = f(x)[0], f(dim)[0]
    assert float((dark[0] / bright[0]).median()) < 0.75
    for i in (1, 2):
        torch.testing.assert_close(dark[i], bright[i], rtol=1e-3, atol=1e-3)
