"""Per-pixel density models of the driven terrain: a Gaussian mixture over pixel features.

Risk = how unlikely a pixel's features are under a mixture fitted to the driven pixels (the
labels stage's masks) of the training frames. Everything after the fit is a torch module, so the
model file, TorchScript / ONNX export, ``predict`` and ``evaluate`` treat it like the VAE:
``inference(image) -> (image, error)`` with ``error`` in [0, 1).

Features (``model.<variant>.features``), computed per image, at the model input size:

- ``L``, ``a``, ``b``: CIELAB (D65) of the pixel;
- ``L_centred``, ``a_centred``, ``b_centred``: the same minus the image's median of that channel.
  This per-image photometric normalisation removes a site's overall soil colour, exposure and
  colour cast: the dominant surface of a forward-looking drive image is ground, so what stays is
  how a pixel differs from it (grey-green shrubs against any soil);
- ``L_std<k>``: the local standard deviation of L in a k x k window (texture; k odd);
- ``Lrel_std<k>``, ``Lrel_minstd<k>``: as ``L_std<k>`` on L scaled by 50 / the image's median L,
  so a darker or brighter exposure of the same scene (dusk, overcast) keeps its texture; a cast
  shadow inside the image still smooths it, as with L;
- ``L_minstd<k>``, ``logY_minstd<k>``: the smallest ``_std<k>`` among the k x k windows that
  contain the pixel (Kuwahara's choice of the most homogeneous window). A shrub is textured in
  every window; ground next to it, or in its cast shadow, has a window that sees only ground;
- ``<c>_mean<k>`` and ``<c>_contrast<k>`` (c in L, a, b; k odd): the k x k mean of the centred
  channel, and the channel minus it. ``L_contrast21`` (in the default) tells a pixel darker or
  brighter than its surroundings (a shrub's shaded side, the gaps between leaves, a pale stone)
  from flat ground, which a std cannot: it has the sign;
- ``r_chroma_centred``, ``g_chroma_centred``: (R, G) / (R + G + B) of linear RGB minus the
  image's median, and ``logY_std<k>``: the local std of log luminance. Both are unchanged when
  the light's intensity changes; measured on the synthetic sites they do worse than the CIELAB
  features (README "Risk models"): a shadow there is lit by the bluish sky, not by a dimmer sun;
- ``lc_rg_centred``, ``lc_bg_centred``: log(R / G), log(B / G) of linear RGB minus the image's
  median (intensity-invariant log-chromaticity), and ``lc_inv_centred``: their sum / sqrt 2, the
  1-D projection orthogonal to the direction sun-to-sky-only moves a pixel in, so also about
  unchanged across a sky-lit cast shadow of the same surface (``_log_chromaticity``);
- ``logY_contrast<k>``, ``logY_mean<k>``: as ``L_contrast<k>`` on log luminance (a ratio to the
  surroundings, unchanged by exposure); ``<c>_contrastpos<k>``: the contrast's positive part
  (only brighter than the surroundings counts);
- ``lc_inv_std<k>``, ``lc_inv_minstd<k>``: the local std (and least textured window) of
  ``lc_inv_centred``: leaves against soil are textured in it, a cast shadow's edge is not (both
  tried against L's texture and left out of the default: README "Risk models");
- ``lc_inv_mean<k>`` (and ``_contrast``): the k x k mean of ``lc_inv_centred``. A chromaticity
  is a ratio of channels, so its camera noise grows as the pixel darkens (about 1.8x in a shadow
  5x darker than sunlit sand, at the simulated camera's noise); the mean averages it down.

Translation-equivariant by construction (every feature is local or per image), so which image
columns the wheels happened to cover does not matter.

``error = u / (1 + u)`` with ``u = max(nll - floor, 0) / spread``: ``nll`` is the negative
log-likelihood, ``floor`` and ``spread`` its 1st percentile and p99 - p1 on the validation
frames' driven pixels. Strictly increasing above ``floor`` (ties only among the 1 % most typical
pixels) and without saturation in float32 up to ``u`` ~ 1e7, so the evaluation's ROC over
[0, 1] sees the ranking of ``nll``.
"""

from __future__ import annotations

import hashlib
import logging
import math
import re

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from terrainrisk.core.camera import polygon_mask
from terrainrisk.core.errors import ConfigError, InputError

log = logging.getLogger(__name__)

LOG_CHROMA_FEATURES = ("lc_rg_centred", "lc_bg_centred", "lc_inv_centred")  # _log_chromaticity's
BASE_FEATURES = (
    "L", "a", "b", "L_centred", "a_centred", "b_centred", "r_chroma_centred", "g_chroma_centred",
    *LOG_CHROMA_FEATURES,
)  # fmt: skip
_STD_RE = re.compile(r"^(L|Lrel|logY|lc_inv)_(std|minstd)(\d+)$")
_WINDOW_RE = re.compile(r"^(L|a|b|logY|lc_inv)_(mean|contrast|contrastpos)(\d+)$")
# the 8-bit black level: floors linear RGB / luminance before a log
_BLACK = 1.0 / 255.0
# local std floors (_local_std), below what an 8-bit camera resolves: one sRGB step is ~0.4 of
# CIELAB L and ~0.01 of log luminance at mid-grey
_STD_FLOOR_L = 0.25
_STD_FLOOR_LOG_Y = 0.005
# Lrel: L's deviations over (the image's median L + 16), i.e. over 116 Y^(1/3) of the median, so
# that a change of exposure (Y times k: L + 16 times k^(1/3)) leaves them as they are; times 66,
# L units at a mid-grey (L 50) median
_L_OFFSET = 16.0
_MID_L = 66.0
COVARIANCES = ("full", "diag")


def check_features(features: list[str], key: str = "model.features") -> None:
    """Raise ConfigError unless every name is a known feature (see module docstring)."""
    if not features:
        raise ConfigError(f"params '{key}': expected a non-empty list of feature names")
    for name in features:
        m = _STD_RE.match(name)
        w = _WINDOW_RE.match(name)
        if name in BASE_FEATURES or (m and int(m.group(3)) % 2 == 1 and int(m.group(3)) >= 3):
            continue
        if w and int(w.group(3)) % 2 == 1 and int(w.group(3)) >= 3:
            continue
        raise ConfigError(
            f"params '{key}': unknown feature '{name}'; expected one of {list(BASE_FEATURES)} "
            "or <L|logY|lc_inv>_<std|minstd><k> / <L|a|b|logY|lc_inv>_<mean|contrast|contrastpos><k> with k "
            "odd and >= 3 (e.g. L_std5, L_minstd5, L_contrast5, logY_contrast21)"
        )


def srgb_to_linear(x: torch.Tensor) -> torch.Tensor:
    """sRGB in [0, 1] -> linear RGB (the sRGB transfer curve undone)."""
    return torch.where(x > 0.04045, ((x.clamp(min=0) + 0.055) / 1.055) ** 2.4, x / 12.92)


def rgb_to_lab(x: torch.Tensor, lin: torch.Tensor | None = None) -> torch.Tensor:
    """sRGB in [0, 1] (N, 3, H, W) -> CIELAB (D65): L in [0, 100], a and b about [-128, 127]."""
    lin = srgb_to_linear(x) if lin is None else lin
    m = torch.tensor(
        [[0.412453, 0.357580, 0.180423], [0.212671, 0.715160, 0.072169],
         [0.019334, 0.119193, 0.950227]],
        dtype=x.dtype, device=x.device,
    )  # fmt: skip
    white = torch.tensor([0.950456, 1.0, 1.088754], dtype=x.dtype, device=x.device)
    xyz = torch.einsum("ij,njhw->nihw", m, lin) / white.view(1, 3, 1, 1)
    d = 6.0 / 29.0
    f = torch.where(xyz > d**3, xyz.clamp(min=1e-12) ** (1.0 / 3.0), xyz / (3 * d * d) + 4.0 / 29.0)
    lum = 116.0 * f[:, 1:2] - 16.0
    a = 500.0 * (f[:, 0:1] - f[:, 1:2])
    b = 200.0 * (f[:, 1:2] - f[:, 2:3])
    return torch.cat([lum, a, b], 1)


def image_median(c: torch.Tensor, terrain: torch.Tensor | None = None) -> torch.Tensor:
    """Per-image, per-channel median of (N, C, H, W) -> (N, C, 1, 1): the ((n - 1) // 2)-th
    smallest value, over the pixels where ``terrain`` (1, 1, H, W; 0 or 1) is 1 if given (the
    vehicle's own body is not the scene). Eager by selection (kthvalue, O(n): a full sort was half
    the density fit's feature time at 192 x 320); traced and exported by sort, which ONNX has: the
    same element, so the same value."""
    flat = c.flatten(2)
    n = flat.shape[-1]
    if terrain is not None:
        n = int(terrain.sum())  # a constant of the model (a buffer), so traced as one
        flat = torch.where(terrain.flatten(2) > 0, flat, torch.full_like(flat, float("inf")))
    k = (n - 1) // 2
    if torch.jit.is_tracing() or torch.jit.is_scripting() or torch.onnx.is_in_onnx_export():
        return flat.sort(dim=-1).values[..., k : k + 1].unsqueeze(-1)
    return flat.kthvalue(k + 1, dim=-1, keepdim=True).values.unsqueeze(-1)


def _box_mean64(c: torch.Tensor, k: int, terrain: torch.Tensor | None = None) -> torch.Tensor:
    """The k x k mean of (N, C, H, W) over the window's pixels inside the image (``avg_pool2d``
    with ``count_include_pad=False``) and, if given, where ``terrain`` is 1 (0 where a window
    holds none), in float64 from an integral image: a float32 box filter's
    sums are rounded in an order each kernel picks, which made the eager and exported std differ by
    up to 1e-2 of L where a flat window lies far from the image's median (float64 average pooling
    is not in ONNX Runtime; cumulative sums, pads and slices are)."""
    h, w = c.shape[-2:]
    r = k // 2

    def box_sum(x: torch.Tensor) -> torch.Tensor:
        # one zero row / column more at the top / left, so that S[i + k] - S[i] sums rows
        # i - r .. i + r of the image
        s = F.pad(x, (r + 1, r, r + 1, r)).cumsum(2).cumsum(3)
        return (
            s[..., k : k + h, k : k + w]
            - s[..., :h, k : k + w]
            - s[..., k : k + h, :w]
            + s[..., :h, :w]
        )

    if terrain is None:
        ones = torch.ones((1, 1, h, w), dtype=torch.float64, device=c.device)
        return box_sum(c.double()) / box_sum(ones)
    t = terrain.double()
    return box_sum(c.double() * t) / box_sum(t).clamp(min=1.0)


def _sliding_min(x: torch.Tensor, k: int, dim: int) -> torch.Tensor:
    """The minimum over the k values centred on each position along ``dim`` (k odd), positions
    outside the tensor left out. Exact (a minimum rounds nothing), by doubling: the minima over
    1, 2, 4, ... values, then two overlapping windows of the largest power of two <= k; ~2 log2 k
    passes where a pooling kernel compares k values per output."""
    n = x.shape[dim]
    pad = [0, 0] * (x.dim() - 1 - dim) + [k // 2, k // 2]
    m = F.pad(x, pad, value=float("inf"))  # (F.pad's list runs from the last dim back)
    w = 1
    while 2 * w <= k:
        m = torch.minimum(m.narrow(dim, 0, m.shape[dim] - w), m.narrow(dim, w, m.shape[dim] - w))
        w *= 2
    # m[i] is now the minimum of the padded x[i : i + w]; w <= k < 2 w
    return torch.minimum(m.narrow(dim, 0, n), m.narrow(dim, k - w, n))


def min_pool(x: torch.Tensor, k: int) -> torch.Tensor:
    """The k x k minimum (k odd, stride 1, centred) of (N, C, H, W), windows clipped at the
    image's edges: ``-F.max_pool2d(-x, k, 1, k // 2)`` to the bit (separable rows then columns,
    each by ``_sliding_min``). On one 192 x 320 channel, 2 cores: 0.08 against 7.4 ms at k = 11,
    0.07 against 2.7 ms at k = 5 (torch's CPU pooling compares every window element)."""
    return _sliding_min(_sliding_min(x, k, 3), k, 2)


def _centred64(c: torch.Tensor, terrain: torch.Tensor | None = None) -> torch.Tensor:
    """``c`` minus its image's median, in float64: what ``_local_std`` takes moments of."""
    return (c - image_median(c, terrain)).double()


def _local_std(c: torch.Tensor, k: int, floor: float, terrain: torch.Tensor | None = None,
               centred: torch.Tensor | None = None) -> torch.Tensor:  # fmt: skip
    """The k x k std of (N, 1, H, W) (floored); ``centred``: ``_centred64(c, terrain)`` if the
    caller has it (several windows of one channel share it)."""
    # var = E[(x - a)^2] - E[x - a]^2 for any constant a: with a = the image's median the moments
    # stay small; in float64 (_box_mean64) their difference keeps its digits in every kernel
    c = _centred64(c, terrain) if centred is None else centred
    mean = _box_mean64(c, k, terrain)
    mean_sq = _box_mean64(c * c, k, terrain)
    # sqrt(var + floor^2): the slope of sqrt at 0 turns rounding noise in a flat window's var into
    # visible std; the floor is below what the camera resolves, so texture is unchanged
    return ((mean_sq - mean * mean).clamp(min=0) + floor**2).sqrt().float()


def _chromaticity(lin: torch.Tensor, terrain: torch.Tensor | None = None) -> torch.Tensor:
    """(r, g) = (R, G) / (R + G + B) of linear RGB, minus the image's median: unchanged when the
    light's intensity changes (a shadow of the same light's colour, an exposure change)."""
    rg = lin[:, :2] / (lin.sum(1, keepdim=True) + 1e-3)
    return rg - image_median(rg, terrain)


def _log_chromaticity(lin: torch.Tensor) -> torch.Tensor:
    """(log R/G, log B/G, (log R/G + log B/G) / sqrt 2) of linear RGB; the features take each
    channel's image median off (``PixelFeatures``).

    The first two are unchanged when the light's intensity changes. The third is the projection
    orthogonal to (-1, 1) / sqrt 2, the direction a pixel moves in (log R/G, log B/G) when it
    loses direct sun and keeps only the bluish sky (R/G falls, B/G rises, by about the same
    amount: a light of a higher colour temperature), so it is also unchanged, to first order,
    across a cast shadow of the same surface (Finlayson et al.'s illuminant-invariant image with
    the direction fixed, not fitted)."""
    log_rgb = torch.log(lin.clamp(min=0) + _BLACK)
    rg = log_rgb[:, 0:1] - log_rgb[:, 1:2]
    bg = log_rgb[:, 2:3] - log_rgb[:, 1:2]
    return torch.cat([rg, bg, (rg + bg) / math.sqrt(2.0)], 1)


class PixelFeatures(nn.Module):
    """RGB in [0, 1] (N, 3, H, W) -> features (N, D, H, W), D = len(features).

    ``terrain`` (H, W; 1 = scene, 0 = the vehicle's own body, ``sensors.camera.hood_polygon``):
    the image medians and every window's statistics are taken over scene pixels only. A hood's
    edge is a step in every channel, so without it the ground just above the hood is "textured"
    in every window that reaches the hood, and the hood's grey pulls the image's medians."""

    def __init__(self, features: list[str], terrain: np.ndarray | None = None) -> None:
        super().__init__()
        check_features(features)
        self.features = list(features)
        t = None  # every pixel is the scene: the plain statistics, bit for bit
        if terrain is not None and not bool(np.all(terrain)):
            t = torch.from_numpy(np.asarray(terrain) > 0).float()[None, None]
            if not t.any():
                raise ConfigError(
                    "params 'sensors.camera.hood_polygon': the hood covers the whole image, "
                    "no scene pixel is left"
                )
        # not persistent: rebuilt from the model file's arch (its polygon), so that model files
        # from before load as they were
        self.register_buffer("terrain", t, persistent=False)

    def _terrain(self, x: torch.Tensor) -> torch.Tensor | None:
        t = self.terrain
        if t is None or t.shape[-2:] == x.shape[-2:]:
            return t
        return (F.interpolate(t, size=x.shape[-2:], mode="nearest") > 0).float()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        terrain = self._terrain(x)
        lin = srgb_to_linear(x.float())
        lab = rgb_to_lab(x, lin)
        chroma = log_y = log_chroma = None
        # a channel minus its image's median, each only when a feature needs it: the medians
        # (a selection over every pixel) were a third of the features' time, and a channel's
        # median does not depend on the others (the same values as centring all three)
        centred_lab: dict[int, torch.Tensor] = {}
        median_lab: dict[int, torch.Tensor] = {}
        centred_lc: dict[int, torch.Tensor] = {}

        def centred(i: int) -> torch.Tensor:  # channel i of CIELAB, centred, (N, 1, H, W)
            if i not in centred_lab:
                c = lab[:, i : i + 1]
                median_lab[i] = image_median(c, terrain)
                centred_lab[i] = c - median_lab[i]
            return centred_lab[i]

        def log_chromaticity(j: int) -> torch.Tensor:  # channel j of _log_chromaticity
            nonlocal log_chroma
            if log_chroma is None:
                log_chroma = _log_chromaticity(lin)
            if j not in centred_lc:
                c = log_chroma[:, j : j + 1]
                centred_lc[j] = c - image_median(c, terrain)
            return centred_lc[j]

        def lc_inv() -> torch.Tensor:  # the shadow-invariant channel, (N, 1, H, W)
            return log_chromaticity(LOG_CHROMA_FEATURES.index("lc_inv_centred"))

        def log_lum() -> torch.Tensor:
            nonlocal log_y
            if log_y is None:
                # luminance (Rec. 709 weights of linear RGB), floored at the 8-bit black level
                y = (lin * lin.new_tensor([0.2126, 0.7152, 0.0722]).view(1, 3, 1, 1)).sum(1)
                log_y = torch.log(y.unsqueeze(1) + _BLACK)
            return log_y

        def window_mean(c: torch.Tensor, k: int) -> torch.Tensor:
            if terrain is None:
                return F.avg_pool2d(c, k, 1, k // 2, count_include_pad=False)
            num = F.avg_pool2d(c * terrain, k, 1, k // 2, count_include_pad=False)
            den = F.avg_pool2d(terrain, k, 1, k // 2, count_include_pad=False)
            return num / den.clamp(min=1e-6)

        # each channel's float64 centring and each (channel, k) std once: L_std5 and L_minstd5
        # share their std, L_minstd11 its centring
        centred64: dict[str, torch.Tensor] = {}
        stds: dict[tuple[str, int], torch.Tensor] = {}

        def local_std(source: str, k: int) -> torch.Tensor:
            if (source, k) not in stds:
                if source == "logY":
                    c, floor = log_lum(), _STD_FLOOR_LOG_Y
                elif source == "lc_inv":  # a difference of logs too: log Y's floor
                    c, floor = lc_inv(), _STD_FLOOR_LOG_Y
                elif source == "Lrel":  # L's texture over the image's median L: not exposure's
                    c = centred(0)
                    c, floor = c * (_MID_L / (median_lab[0] + _L_OFFSET)), _STD_FLOOR_L
                else:
                    c, floor = centred(0), _STD_FLOOR_L
                if source not in centred64:
                    centred64[source] = _centred64(c, terrain)
                stds[(source, k)] = _local_std(c, k, floor, terrain, centred64[source])
            return stds[(source, k)]

        out = []
        for name in self.features:
            if name in ("L", "a", "b"):
                out.append(lab[:, "Lab".index(name)].unsqueeze(1))
            elif name.endswith("_chroma_centred"):
                if chroma is None:
                    chroma = _chromaticity(lin, terrain)
                out.append(chroma[:, "rg".index(name[0])].unsqueeze(1))
            elif name in LOG_CHROMA_FEATURES:
                out.append(log_chromaticity(LOG_CHROMA_FEATURES.index(name)))
            elif name.endswith("_centred"):
                out.append(centred("Lab".index(name[0])))
            elif (w := _WINDOW_RE.match(name)) is not None:
                if w.group(1) == "logY":
                    c = log_lum()
                    c = c - image_median(c, terrain)
                elif w.group(1) == "lc_inv":
                    c = lc_inv()
                else:
                    c = centred("Lab".index(w.group(1)))
                k = int(w.group(3))
                mean = window_mean(c, k)
                if w.group(2) == "mean":
                    out.append(mean)
                elif w.group(2) == "contrast":
                    out.append(c - mean)
                else:  # contrastpos: only brighter than the surroundings counts
                    out.append((c - mean).clamp(min=0))
            else:
                m = _STD_RE.match(name)
                assert m is not None  # check_features: every other name is a std
                k = int(m.group(3))
                std = local_std(m.group(1), k)
                if m.group(2) == "minstd":
                    # the least textured of the k x k windows that contain the pixel (Kuwahara):
                    # ground beside a shrub, or inside the shrub's cast shadow, has one window
                    # that sees only ground, where the plain std also sees the shrub's edge
                    if terrain is None:
                        std = min_pool(std, k)
                    else:
                        # windows mostly over the hood measure a few pixels only: left out of
                        # the min, but for the pixel's own window where no other is left
                        share = _box_mean64(terrain, k).float()
                        big = torch.full_like(std, 1e9)
                        pooled = min_pool(torch.where(share >= 0.5, std, big), k)
                        std = torch.where(pooled < 1e9, pooled, std)
                out.append(std)
        return torch.cat(out, 1)


class FeatureCache:
    """``PixelFeatures`` of images, each image's computed once and then looked up.

    A variant's seeds are fitted on different splits of the same frames, validated on others of
    them, and scored on the same test images. So without a cache every frame's features were
    computed 3-4 times, and the features are most of a density model's time outside EM.
    ``features`` is keyed by the image's bytes and the featurizer's settings (the features, the
    hood), so it can return nothing but what ``featurize(image)`` computes: the features of one
    image do not depend on the others in its batch (tested to the bit), and so the outputs are
    those computed without a cache. ``budget_bytes`` bounds the memory: images past it are
    computed each time, as without a cache."""

    def __init__(self, budget_bytes: int = 1 << 30) -> None:
        self.budget_bytes = int(budget_bytes)
        self.used_bytes = 0
        self.hits = self.misses = 0
        self._store: dict[tuple, torch.Tensor] = {}

    @staticmethod
    def _digest(t: torch.Tensor) -> bytes:
        return hashlib.blake2b(t.contiguous().numpy().tobytes(), digest_size=16).digest()

    def features(self, featurize: PixelFeatures, x: torch.Tensor) -> torch.Tensor:
        """``featurize(x)`` of images (N, 3, H, W): (N, D, H, W)."""
        t = featurize.terrain
        settings = (tuple(featurize.features), b"" if t is None else self._digest(t))
        keys = [(*settings, tuple(img.shape), str(img.dtype), self._digest(img)) for img in x]
        found = [self._store.get(k) for k in keys]
        todo = [i for i, f in enumerate(found) if f is None]
        self.hits += len(keys) - len(todo)
        self.misses += len(todo)
        if todo:  # the missing ones in one batch
            computed = featurize(x[todo])
            for i, f in zip(todo, computed, strict=True):
                found[i] = f
                if self.used_bytes + f.nbytes <= self.budget_bytes and keys[i] not in self._store:
                    self._store[keys[i]] = f.clone()  # its own storage, not the batch's
                    self.used_bytes += f.nbytes
        return torch.stack(found)  # type: ignore[arg-type]


def share_feature_cache(model: nn.Module, cache: FeatureCache | None) -> nn.Module:
    """Let ``model`` (a ``DensityModel``; any other model is left as it is) look its features up
    in ``cache`` (None: compute them, the default); returns the model."""
    if isinstance(model, DensityModel):
        model.feature_cache = cache
    return model


NLL_BLOCK_PIXELS = 1 << 16
"""``DensityModel.nll`` takes the mixture's terms over this many pixels at a time: its (pixels,
components, D) temporaries then stay in the cache (8 images at 192 x 320: 74 against 158 ms on 2
cores), and a pixel's terms are the same numbers in any block (tested)."""


def _tracing() -> bool:
    return torch.jit.is_tracing() or torch.jit.is_scripting() or torch.onnx.is_in_onnx_export()


class DensityModel(nn.Module):
    """Gaussian mixture over standardised pixel features; ``inference`` gives the error map."""

    def __init__(self, features: list[str], components: int, input_size: tuple[int, int],
                 hood_polygon: list | None = None) -> None:  # fmt: skip
        super().__init__()
        self.input_size = (int(input_size[0]), int(input_size[1]))
        self.hood_polygon = [list(map(float, p)) for p in hood_polygon or []]
        terrain = None
        if len(self.hood_polygon) >= 3:
            h, w = self.input_size
            terrain = polygon_mask(self.hood_polygon, w, h) == 0
        self.featurize = PixelFeatures(features, terrain)
        # training and evaluation share one across a variant's seeds (share_feature_cache); not
        # part of the module's state, and never used while tracing or exporting
        self.feature_cache: FeatureCache | None = None
        d, k = len(features), int(components)
        self.register_buffer("feat_mean", torch.zeros(d))
        self.register_buffer("feat_std", torch.ones(d))
        self.register_buffer("means", torch.zeros(k, d))
        self.register_buffer("prec_chol", torch.eye(d).repeat(k, 1, 1))
        self.register_buffer("log_weights", torch.full((k,), -math.log(k)))
        self.register_buffer("nll_floor", torch.zeros(()))
        self.register_buffer("nll_spread", torch.ones(()))

    def standardised(self, x: torch.Tensor) -> torch.Tensor:
        """(N, 3, H, W) RGB -> (N, H, W, D) standardised features."""
        # (on a GPU the features are cheap, and hashing would copy each image to the host)
        if self.feature_cache is not None and x.device.type == "cpu" and not _tracing():
            f = self.feature_cache.features(self.featurize, x)
        else:
            f = self.featurize(x)
        return (f.permute(0, 2, 3, 1) - self.feat_mean) / self.feat_std

    def nll(self, x: torch.Tensor) -> torch.Tensor:
        """Negative log-likelihood per pixel (N, H, W) of images in [0, 1]."""
        z = self.standardised(x)
        n = z.shape[0] * z.shape[1] * z.shape[2]
        tracing = _tracing()
        if tracing or n <= NLL_BLOCK_PIXELS:  # (an export's graph must not unroll a batch's blocks)
            return self._nll(z)
        flat = z.reshape(1, 1, n, z.shape[-1])
        blocks = [
            self._nll(flat[:, :, i : i + NLL_BLOCK_PIXELS]) for i in range(0, n, NLL_BLOCK_PIXELS)
        ]
        return torch.cat(blocks, 2).view(z.shape[:-1])

    def _nll(self, z: torch.Tensor) -> torch.Tensor:
        """``nll`` of standardised features (N, H, W, D)."""
        d = z.shape[-1]
        # y_k = (z - mu_k) @ L_k with L_k the precision's Cholesky factor, as in scikit-learn;
        # the difference first (not z @ L - mu @ L): no cancellation of large terms in float32
        y = torch.einsum("nhwkd,kde->nhwke", z.unsqueeze(-2) - self.means, self.prec_chol)
        log_det = torch.diagonal(self.prec_chol, dim1=-2, dim2=-1).log().sum(-1)
        log_prob = -0.5 * (y * y).sum(-1) + log_det - 0.5 * d * math.log(2 * math.pi)
        return -torch.logsumexp(log_prob + self.log_weights, dim=-1)

    def inference(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(image itself: nothing is reconstructed, error (N, H, W) in [0, 1))."""
        u = (self.nll(image) - self.nll_floor).clamp(min=0) / self.nll_spread
        return image, u / (1.0 + u)


#: Synthetic cast shadows (``cast_shadows``): the share of the light a shadow keeps at green (the
#: sky's share of sun + sky; clear sky about 0.1-0.2, haze and low sun more), and how much bluer
#: than the sunlit ground it is (B/G up and R/G down by this factor: the sky is bluer than the sun).
SHADOW_LIGHT = (0.1, 0.5)
SHADOW_BLUE = (1.0, 1.6)
#: ... and its ellipse's semi-axes, as shares of the image height (log-uniform)
SHADOW_AXES = (0.01, 0.25)


def _srgb_encode(lin: np.ndarray) -> np.ndarray:
    """Linear RGB in [0, 1] -> sRGB in [0, 1] (the inverse of ``srgb_to_linear``)."""
    lin = np.clip(lin, 0.0, 1.0)
    return np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * np.power(lin, 1 / 2.4) - 0.055)


def cast_shadows(img: np.ndarray, mask: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A copy of an 8-bit RGB image (H, W, 3) with 1-3 synthetic cast shadows on the driven area.

    Each shadow is a soft-edged ellipse centred on a random driven pixel (each semi-axis drawn
    log-uniformly from ``SHADOW_AXES`` of the image height, any orientation: from a near bush's
    wide shadow to the thin sliver a far one casts) in which linear RGB is scaled by the sky-only
    light of
    ``SHADOW_LIGHT`` / ``SHADOW_BLUE``, then re-encoded to 8 bits as a camera would. Physics only,
    no site's numbers: a vehicle that drove where no shadow fell still learns that shadowed
    ground is ground (the same surface under less, bluer light).
    """
    import cv2

    h, w = mask.shape
    driven = np.flatnonzero(mask.ravel())
    if driven.size == 0:
        return img.copy()
    shade = np.zeros((h, w), np.float32)
    for _ in range(int(rng.integers(1, 4))):
        cy, cx = np.unravel_index(int(rng.choice(driven)), (h, w))
        axes = (np.exp(rng.uniform(*np.log(SHADOW_AXES), 2)) * h).round().astype(int).clip(min=1)
        cv2.ellipse(shade, (int(cx), int(cy)), (int(axes[0]), int(axes[1])),
                    float(rng.uniform(0, 180)), 0, 360, 1.0, -1)  # fmt: skip
    shade = cv2.GaussianBlur(shade, (0, 0), 1.0)[..., None]  # penumbra of about a pixel
    light = rng.uniform(*SHADOW_LIGHT)
    blue = rng.uniform(*SHADOW_BLUE)
    gain = np.array([light / blue, light, light * blue], np.float32)
    lin = srgb_to_linear(torch.from_numpy(img.astype(np.float32) / 255.0)).numpy()
    lin = lin * (1.0 - shade + shade * gain)
    return np.round(_srgb_encode(lin) * 255.0).astype(np.uint8)


def sample_driven_pixels(
    images: list[np.ndarray], masks: list[np.ndarray], featurize: PixelFeatures, per_frame: int,
    seed: int, shadows: float = 0.0, cache: FeatureCache | None = None,
) -> np.ndarray:  # fmt: skip
    """Features (P, D) of at most ``per_frame`` random driven pixels of each frame (seeded).

    Only pixels with mask True are ever drawn. With ``shadows`` > 0, that share of each frame's
    pixels is drawn from a copy of the frame with synthetic cast shadows (``cast_shadows``)
    instead, at the same driven pixels' positions. ``cache``: where the frames' features are
    looked up (the shadowed copies, drawn anew for each seed, are not kept).

    Raises:
        InputError: no frame has a driven pixel.
    """
    rng = np.random.default_rng(seed)
    out = []
    for img, mask in zip(images, masks, strict=True):
        idx = np.flatnonzero(mask.ravel())
        if idx.size == 0:
            continue
        if idx.size > per_frame:
            idx = np.sort(rng.choice(idx, per_frame, replace=False))
        f = _pixel_features(featurize, img, cache)[idx]
        if shadows > 0:
            n = int(round(shadows * len(idx)))
            pick = rng.choice(len(idx), n, replace=False)
            f[pick] = _pixel_features(featurize, cast_shadows(img, mask, rng))[idx[pick]]
        out.append(f)
    if not out:
        raise InputError("density fit: no training frame has a driven pixel (all masks empty)")
    return np.concatenate(out).astype(np.float64)


def _pixel_features(
    featurize: PixelFeatures, img: np.ndarray, cache: FeatureCache | None = None
) -> np.ndarray:
    """(H * W, D) features of one 8-bit RGB image (H, W, 3), as a FramesDataset item's image."""
    x = torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1))).float()[None] / 255.0
    with torch.no_grad():
        f = featurize(x) if cache is None else cache.features(featurize, x)
        return f[0].flatten(1).T.numpy()


def fit_mixture(
    model: DensityModel, samples: np.ndarray, covariance: str, reg_covar: float, max_iter: int,
    seed: int, inits: int = 1, trim: float = 0.0,
) -> None:  # fmt: skip
    """Fit the mixture (scikit-learn EM, seeded; the most likely of ``inits`` runs) to feature
    samples (P, D); set the buffers."""
    from sklearn.mixture import GaussianMixture

    if covariance not in COVARIANCES:
        raise ConfigError(
            f"params 'model.covariance': expected one of {list(COVARIANCES)}, found '{covariance}'"
        )
    k = model.means.shape[0]
    if len(samples) < 10 * k:
        raise InputError(
            f"density fit: {len(samples)} driven pixels for {k} mixture components "
            f"(expected at least {10 * k}); drive more, or lower the components"
        )
    mean = samples.mean(0)
    std = np.maximum(samples.std(0), 1e-6)
    z = (samples - mean) / std

    def em(data: np.ndarray) -> GaussianMixture:
        return GaussianMixture(
            k, covariance_type=covariance, reg_covar=reg_covar, max_iter=max_iter,
            random_state=seed, n_init=inits,
        ).fit(data)  # fmt: skip

    gmm = em(z)
    if trim > 0:
        # the masks are labels without a human: a few of their pixels are not driven terrain
        # (grass on the track, an edge of a bush); refit without the least likely share of them
        loglik = gmm.score_samples(z)
        gmm = em(z[loglik > np.quantile(loglik, trim)])
    if not gmm.converged_:
        log.warning("density fit: EM did not converge in %d iterations", max_iter)
    prec = gmm.precisions_cholesky_
    if covariance == "diag":
        prec = np.stack([np.diag(p) for p in prec])
    model.feat_mean.copy_(torch.from_numpy(mean).float())
    model.feat_std.copy_(torch.from_numpy(std).float())
    model.means.copy_(torch.from_numpy(gmm.means_).float())
    model.prec_chol.copy_(torch.from_numpy(prec).float())
    model.log_weights.copy_(torch.from_numpy(np.log(gmm.weights_)).float())


def set_error_scale(model: DensityModel, driven_nll: np.ndarray) -> None:
    """``floor`` = p1 and ``spread`` = p99 - p1 of the validation driven pixels' nll."""
    e = np.asarray(driven_nll, np.float64)
    if e.size == 0:
        raise InputError("density fit: the validation frames have no driven pixels")
    lo, hi = np.percentile(e, [1.0, 99.0])
    model.nll_floor.fill_(float(lo))
    model.nll_spread.fill_(max(float(hi - lo), 1e-6))


def _weighted_log_prob(
    z: np.ndarray, mu: np.ndarray, chol: np.ndarray, logw: np.ndarray
) -> np.ndarray:
    """log(w_k N(z | mu_k, (L_k L_k^T)^-1)) per sample and component (P, K), as in nll()."""
    y = np.einsum("pkd,kde->pke", z[:, None, :] - mu[None], chol)
    log_det = np.log(np.diagonal(chol, axis1=1, axis2=2)).sum(1)
    return -0.5 * (y * y).sum(-1) + log_det - 0.5 * z.shape[1] * np.log(2 * np.pi) + logw


def _map_step(
    z: np.ndarray, mu: np.ndarray, chol: np.ndarray, logw: np.ndarray, relevance: float,
    reg_covar: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """One MAP adaptation step of (means, precision Cholesky factors, log weights) to ``z``."""
    d = z.shape[1]
    log_prob = _weighted_log_prob(z, mu, chol, logw)
    log_prob -= log_prob.max(1, keepdims=True)
    resp = np.exp(log_prob)
    resp /= resp.sum(1, keepdims=True)
    n_k = resp.sum(0) + 1e-10
    alpha = n_k / (n_k + relevance)
    new_mu = resp.T @ z / n_k[:, None]
    cov_old = np.linalg.inv(np.einsum("kde,kfe->kdf", chol, chol))  # (L L^T)^-1
    second_old = cov_old + np.einsum("kd,ke->kde", mu, mu)
    second_new = np.einsum("pk,pd,pe->kde", resp, z, z) / n_k[:, None, None]
    w = alpha * n_k / n_k.sum() + (1 - alpha) * np.exp(logw)
    w /= w.sum()
    mu_a = alpha[:, None] * new_mu + (1 - alpha[:, None]) * mu
    second = alpha[:, None, None] * second_new + (1 - alpha[:, None, None]) * second_old
    cov = second - np.einsum("kd,ke->kde", mu_a, mu_a) + reg_covar * np.eye(d)
    # precision Cholesky factor L with L L^T = cov^-1, upper-triangular as scikit-learn stores it
    prec = np.stack([np.linalg.inv(np.linalg.cholesky(c)).T for c in cov])
    return mu_a, prec, np.log(w)


def map_adapt(
    model: DensityModel, samples: np.ndarray, relevance: float, reg_covar: float, trim: float = 0.0
) -> None:
    """Adapt a fitted mixture to new-site feature samples (P, D) by one MAP step (in place).

    Each component moves towards the new data in proportion to how much of it it explains:
    with ``n_k`` the soft count of new samples of component k, its weight, mean and covariance
    become ``a_k * new + (1 - a_k) * old`` with ``a_k = n_k / (n_k + relevance)`` (Reynolds et
    al.'s GMM-UBM adaptation). Little new driving moves the model little; a lot replaces it. The
    feature standardisation of the source model is kept, so risk stays comparable.

    ``trim`` > 0 repeats the step from the source model without that share of the samples least
    likely under the first step's result, as ``fit_mixture`` does: a few seconds of a new site's
    masks hold stray pixels (grass on the track) that would otherwise pull whole components.

    Raises:
        InputError: no samples.
    """
    if len(samples) == 0:
        raise InputError("adaptation: the new site's frames have no driven pixels")
    mean = model.feat_mean.double().numpy()
    std = model.feat_std.double().numpy()
    z = (np.asarray(samples, np.float64) - mean) / std
    source = (model.means.double().numpy(), model.prec_chol.double().numpy(),
              model.log_weights.double().numpy())  # fmt: skip
    mu_a, prec, logw = _map_step(z, *source, relevance, reg_covar)
    if trim > 0:
        loglik = np.logaddexp.reduce(_weighted_log_prob(z, mu_a, prec, logw), axis=1)
        kept = z[loglik > np.quantile(loglik, trim)]
        mu_a, prec, logw = _map_step(kept, *source, relevance, reg_covar)
    model.means.copy_(torch.from_numpy(mu_a).float())
    model.prec_chol.copy_(torch.from_numpy(prec).float())
    model.log_weights.copy_(torch.from_numpy(logw).float())
