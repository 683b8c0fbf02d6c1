"""The masked variational autoencoder: a torchvision ResNet encoder, a Gaussian bottleneck and an
upsampling decoder back to the input resolution (Schmid et al., IROS 2022, Sec. III-C).

The model takes RGB images in [0, 1] (N, 3, H, W), normalises them internally with the stored
mean/std for the encoder, and returns a reconstruction in [0, 1] (sigmoid output), the latent mean
and the latent log-variance. In training mode the latent is a reparameterised sample; in eval mode
it is the mean, so inference is deterministic.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import nn

from terrainrisk.core.errors import ConfigError, InputError
from terrainrisk.learn.density import image_median

KINDS = ("vae", "density")
BACKBONES = {"resnet18": 512, "resnet50": 2048}
UPSAMPLE_MODES = ("nearest", "bilinear", "transposed")
NORMS = ("batch", "group")
PHOTOMETRIC = ("none", "shift", "scale")
# ImageNet statistics: the usual input normalisation of a ResNet, also without pretrained weights.
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


@dataclass
class ModelConfig:
    """One variant of the ``model`` params section (``model.<variant>``, conf/model/<variant>.yaml).

    One schema for every kind; the keys of the other kind are ignored (and kept at conf's values).
    """

    kind: str = "vae"
    """``vae`` (the paper's masked VAE) or ``density`` (a per-pixel Gaussian mixture,
    terrainrisk.learn.density)."""
    seeds: int = 0
    """Seeds trained for this variant (0 = ``train.seeds``): lets a slow variant train fewer."""
    input_size: list[int] | None = None
    """[H, W] this variant's input, or None for ``train.input_size``: a per-pixel density model is
    cheap at a size a VAE is not."""
    backbone: str = "resnet18"
    """Encoder: torchvision ``resnet18`` or ``resnet50``."""
    bottleneck: int = 256
    """Latent size n (256 or 512 in the paper)."""
    decoder_channels: list[int] = field(default_factory=lambda: [256, 128, 64, 32, 16])
    """Channels of the decoder's stages; each stage doubles the resolution, so the input height and
    width must be divisible by 2**len(decoder_channels)."""
    decoder_upsample: str = "nearest"
    """Decoder upsampling: ``nearest`` or ``bilinear`` (+ 3x3 conv), or ``transposed`` convolution."""
    norm: str = "batch"
    """Normalisation layers of encoder and decoder: ``batch`` (BatchNorm, the ResNet default) or
    ``group`` (GroupNorm: independent of the batch, so DDP equals one process exactly)."""
    photometric: str = "none"
    """VAE: per-image photometric normalisation of what the VAE sees and reconstructs (its input
    and target): ``none`` (the paper: RGB as recorded), ``shift`` (each channel minus the image's
    median of it, plus 0.5) or ``scale`` (each channel times 0.5 / the image's median of it: grey
    world, a von Kries white balance). Clipped to [0, 1], the decoder's range."""
    weights: str = ""
    """Optional local file with backbone weights (a torchvision ResNet state_dict); '' = random init.
    Nothing is downloaded."""
    features: list[str] = field(
        default_factory=lambda: [
            "lc_inv_mean3",
            "L_std5",
            "L_minstd5",
            "L_minstd11",
            "lc_rg_centred",
        ]
    )
    """density: pixel features (terrainrisk.learn.density: L, a, b, *_centred, *_chroma_centred,
    lc_rg_centred, lc_bg_centred, lc_inv_centred, <L|Lrel|logY|lc_inv>_<std|minstd><k>,
    <L|a|b|logY|lc_inv>_<mean|contrast|contrastpos><k>)."""
    components: int = 6
    """density: Gaussian mixture components."""
    covariance: str = "full"
    """density: ``full`` or ``diag`` covariance matrices."""
    reg_covar: float = 1e-3
    """density: added to the covariance diagonals (standardised feature units)."""
    pixels_per_frame: int = 2000
    """density: driven pixels drawn at random from each training frame for the fit."""
    max_iter: int = 200
    """density: EM iterations at most."""
    inits: int = 1
    """density: EM runs from different seeded k-means starts; the most likely fit is kept (EM
    on these features has several optima, and one run can land in either as the data move)."""
    trim: float = 0.05
    """density: share of the least likely training pixels dropped before a second fit (robust to
    the masks' own errors: pixels of a mask that are not driven terrain)."""
    shadows: float = 0.0
    """density: share of each training frame's driven-pixel samples drawn from a copy of the frame
    with synthetic cast shadows (terrainrisk.learn.density.cast_shadows); 0 = off."""
    exclude_hood: bool = False
    """density: take the image medians and every window's statistics over the scene only, leaving
    out the vehicle's own pixels (``sensors.camera.hood_polygon``, stored in the model file); a
    model adapted from another (``train.init_from``) keeps that model's hood."""
    threshold: str = "driven_p95"
    """The label-free threshold stored in model.pt (terrainrisk.learn.risk.calibrate):
    ``driven_p<q>`` the q-th percentile of the validation frames' driven-pixel errors, ``all_p<q>``
    of all their pixels. Not a training setting: it does not change the weights."""

    def validate(self) -> None:
        """Raise ConfigError for impossible values."""
        if self.kind not in KINDS:
            raise ConfigError(
                f"params 'model.kind': expected one of {list(KINDS)}, found '{self.kind}'"
            )
        if self.seeds < 0:
            raise ConfigError(f"params 'model.seeds': expected >= 0, found {self.seeds}")
        from terrainrisk.learn.risk import parse_threshold_rule

        parse_threshold_rule(self.threshold)
        if self.kind == "density":
            from terrainrisk.learn.density import COVARIANCES, check_features

            check_features(self.features)
            checks = [
                ("components", self.components >= 1, ">= 1"),
                ("covariance", self.covariance in COVARIANCES, f"one of {list(COVARIANCES)}"),
                ("reg_covar", self.reg_covar > 0, "> 0"),
                ("pixels_per_frame", self.pixels_per_frame >= 1, ">= 1"),
                ("max_iter", self.max_iter >= 1, ">= 1"),
                ("inits", self.inits >= 1, ">= 1"),
                ("trim", 0.0 <= self.trim < 0.5, "in [0, 0.5)"),
                ("shadows", 0.0 <= self.shadows <= 1.0, "in [0, 1]"),
            ]
            for key, ok, expected in checks:
                if not ok:
                    raise ConfigError(
                        f"params 'model.{key}': expected {expected}, found {getattr(self, key)!r}"
                    )
            return
        if self.backbone not in BACKBONES:
            raise ConfigError(
                f"params 'model.backbone': expected one of {sorted(BACKBONES)}, found '{self.backbone}'"
            )
        if self.bottleneck < 1:
            raise ConfigError(f"params 'model.bottleneck': expected >= 1, found {self.bottleneck}")
        if not self.decoder_channels or any(c < 1 for c in self.decoder_channels):
            raise ConfigError(
                "params 'model.decoder_channels': expected a non-empty list of positive ints, "
                f"found {self.decoder_channels}"
            )
        if self.decoder_upsample not in UPSAMPLE_MODES:
            raise ConfigError(
                f"params 'model.decoder_upsample': expected one of {list(UPSAMPLE_MODES)}, "
                f"found '{self.decoder_upsample}'"
            )
        if self.norm not in NORMS:
            raise ConfigError(
                f"params 'model.norm': expected one of {list(NORMS)}, found '{self.norm}'"
            )
        if self.photometric not in PHOTOMETRIC:
            raise ConfigError(
                f"params 'model.photometric': expected one of {list(PHOTOMETRIC)}, "
                f"found '{self.photometric}'"
            )


def check_input_size(cfg: ModelConfig, input_size: tuple[int, int] | list[int]) -> tuple[int, int]:
    """The variant's input size (H, W): ``cfg.input_size`` if set, else ``input_size`` (the
    ``train.input_size``), checked against what the model can take.

    Raises:
        ConfigError: naming the key, the size and the factor it must be divisible by.
    """
    key = "model.input_size" if cfg.input_size is not None else "train.input_size"
    if cfg.input_size is not None:
        input_size = cfg.input_size
    if len(input_size) != 2:
        raise ConfigError(f"params '{key}': expected [H, W], found {list(input_size)}")
    h, w = int(input_size[0]), int(input_size[1])
    if cfg.kind == "density":
        if h < 8 or w < 8:
            raise ConfigError(f"params '{key}': expected at least 8x8, found {h}x{w}")
        return h, w
    factor = 2 ** len(cfg.decoder_channels)
    if h < factor or w < factor or h % factor or w % factor:
        raise ConfigError(
            f"params '{key}': the decoder ({len(cfg.decoder_channels)} upsampling stages "
            f"of model.decoder_channels) produces sizes that are multiples of {factor}; "
            f"found {h}x{w} (use e.g. {max(factor, h // factor * factor)}x"
            f"{max(factor, w // factor * factor)})"
        )
    return h, w


def _norm_layer(kind: str):
    if kind == "batch":
        return nn.BatchNorm2d
    # GroupNorm with up to 32 groups that divide the channel count.
    return lambda c: nn.GroupNorm(next(g for g in (32, 16, 8, 4, 2, 1) if c % g == 0), c)


class Decoder(nn.Module):
    """Latent vector -> image: a linear map to a coarse grid, then 2x upsampling stages."""

    def __init__(
        self,
        latent: int,
        input_size: tuple[int, int],
        channels: list[int],
        upsample: str,
        norm: str,
    ) -> None:
        super().__init__()
        factor = 2 ** len(channels)
        self.grid = (input_size[0] // factor, input_size[1] // factor)
        self.c0 = channels[0]
        self.fc = nn.Linear(latent, self.c0 * self.grid[0] * self.grid[1])
        make_norm = _norm_layer(norm)
        stages: list[nn.Module] = []
        c_in = self.c0
        for i in range(len(channels)):
            c_out = channels[i + 1] if i + 1 < len(channels) else channels[-1]
            if upsample == "transposed":
                up: list[nn.Module] = [
                    nn.ConvTranspose2d(c_in, c_out, 4, stride=2, padding=1, bias=False)
                ]
            else:
                up = [
                    nn.Upsample(scale_factor=2, mode=upsample),
                    nn.Conv2d(c_in, c_out, 3, padding=1, bias=False),
                ]
            stages.append(nn.Sequential(*up, make_norm(c_out), nn.ReLU(inplace=True)))
            c_in = c_out
        self.stages = nn.Sequential(*stages)
        self.head = nn.Conv2d(c_in, 3, 3, padding=1)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        x = torch.relu(self.fc(z)).view(z.shape[0], self.c0, self.grid[0], self.grid[1])
        return torch.sigmoid(self.head(self.stages(x)))


class TerrainVAE(nn.Module):
    """ResNet encoder, mu/logvar bottleneck, upsampling decoder.

    ``forward(x)`` takes RGB in [0, 1] (N, 3, H, W) and returns ``(recon, mu, logvar)``: ``recon``
    reconstructs ``target(x)``, the image after the ``photometric`` normalisation (``x`` itself for
    ``none``). The latent noise can be passed as ``eps`` (N, n) so that it does not depend on how a
    batch is composed (this keeps DDP and resumed runs identical to one uninterrupted process).
    """

    def __init__(
        self,
        cfg: ModelConfig,
        input_size: tuple[int, int],
        mean: tuple[float, float, float] = IMAGENET_MEAN,
        std: tuple[float, float, float] = IMAGENET_STD,
    ) -> None:
        super().__init__()
        cfg.validate()
        self.input_size = check_input_size(cfg, input_size)
        self.photometric = cfg.photometric
        self.latent = cfg.bottleneck
        # imported here, not at the top: torchvision's import takes ~5 s on a 2-core vm (it loads
        # every model and torch's compiler), which the density stages and evaluations don't need
        import torchvision

        make = getattr(torchvision.models, cfg.backbone)
        encoder = make(weights=None, norm_layer=_norm_layer(cfg.norm))
        if cfg.weights:
            load_backbone_weights(encoder, cfg.weights, cfg.backbone)
        encoder.fc = nn.Identity()
        self.encoder = encoder
        feat = BACKBONES[cfg.backbone]
        self.mu = nn.Linear(feat, cfg.bottleneck)
        self.logvar = nn.Linear(feat, cfg.bottleneck)
        self.decoder = Decoder(
            cfg.bottleneck, self.input_size, cfg.decoder_channels, cfg.decoder_upsample, cfg.norm
        )
        self.register_buffer("mean", torch.tensor(mean, dtype=torch.float32).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor(std, dtype=torch.float32).view(1, 3, 1, 1))

    def target(self, x: torch.Tensor) -> torch.Tensor:
        """What the VAE sees and reconstructs of images ``x`` in [0, 1]: ``x`` after the per-image
        ``photometric`` normalisation (module doc of ``ModelConfig.photometric``)."""
        if self.photometric == "none":
            return x
        med = image_median(x)
        if self.photometric == "shift":
            return (x - med + 0.5).clamp(0.0, 1.0)
        # a channel that is black in most of the image has no white point: 1/255 bounds the gain
        return (x * (0.5 / med.clamp(min=1.0 / 255.0))).clamp(0.0, 1.0)

    def encode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Latent mean and log-variance of images in [0, 1]."""
        h = self.encoder((self.target(x) - self.mean) / self.std)
        # Clamp keeps exp(logvar) finite early in training; the KL term still sees the clamp.
        return self.mu(h), self.logvar(h).clamp(-30.0, 20.0)

    def forward(
        self, x: torch.Tensor, eps: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        mu, logvar = self.encode(x)
        if self.training:
            if eps is None:
                eps = torch.randn_like(mu)
            z = mu + eps.to(mu.dtype) * torch.exp(0.5 * logvar)
        else:
            z = mu
        return self.decoder(z), mu, logvar

    def inference(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Deterministic (latent mean) reconstruction (N, 3, H, W) and error (N, H, W)."""
        mu, _ = self.encode(image)
        recon = self.decoder(mu)
        return recon, per_pixel_error(recon, self.target(image))


def load_backbone_weights(encoder: nn.Module, path: str | Path, backbone: str) -> None:
    """Load a local torchvision ResNet state_dict into ``encoder`` (the ``fc`` head is ignored).

    Raises:
        InputError: the file is missing, unreadable, or does not match ``backbone``.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"model.weights: file {path} not found (expected a {backbone} state_dict)")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise InputError(f"model.weights: {path} is not a torch state_dict file: {exc}") from exc
    if isinstance(state, dict) and "state_dict" in state and isinstance(state["state_dict"], dict):
        state = state["state_dict"]
    if not isinstance(state, dict):
        raise InputError(
            f"model.weights: {path} holds a {type(state).__name__}, expected a state_dict"
        )
    state = {k: v for k, v in state.items() if not k.startswith("fc.")}
    own = {k: v for k, v in encoder.state_dict().items() if not k.startswith("fc.")}
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    shapes = [k for k in own if k in state and tuple(state[k].shape) != tuple(own[k].shape)]
    if missing or unexpected or shapes:
        detail = (
            f"{len(missing)} missing (e.g. {missing[:2]}), {len(unexpected)} unexpected "
            f"(e.g. {unexpected[:2]}), {len(shapes)} of other shape (e.g. {shapes[:2]})"
        )
        raise InputError(
            f"model.weights: {path} does not match backbone '{backbone}' "
            f"(with model.norm's layers): {detail}"
        )
    encoder.load_state_dict(state, strict=False)


def per_pixel_error(recon: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Squared error averaged over the colour channels: (N, 3, H, W) -> (N, H, W)."""
    return ((recon - target) ** 2).mean(dim=1)


def masked_vae_loss(
    recon: torch.Tensor,
    target: torch.Tensor,
    mask: torch.Tensor,
    mu: torch.Tensor,
    logvar: torch.Tensor,
    beta: float,
    normalize: str = "pixels",
) -> dict[str, torch.Tensor]:
    """The paper's masked reconstruction loss plus beta * KL, averaged over the batch.

    Per image, ``recon = 1/(w h) * sum_ij m_ij e_ij`` where ``e_ij`` is the squared error averaged
    over channels (``normalize="pixels"``, the paper), or ``sum m e / max(sum m, 1)``
    (``normalize="mask"``: the mean error inside the mask). ``kl`` is the KL divergence of
    N(mu, exp(logvar)) from N(0, I), summed over latent dimensions and divided by w*h, so that beta
    weighs it per pixel like the reconstruction term. Pixels with mask 0 do not contribute at all.

    Args:
        recon, target: (N, 3, H, W) in [0, 1].
        mask: (N, 1, H, W) or (N, H, W), 1 inside the driven region, 0 elsewhere.
        mu, logvar: (N, n).
        beta: KL weight.
        normalize: ``pixels`` or ``mask``.

    Returns:
        dict with scalar tensors ``loss``, ``recon``, ``kl``.
    """
    if mask.dim() == 4:
        mask = mask[:, 0]
    err = per_pixel_error(recon.float(), target.float())
    # where() rather than a product so that NaN/inf outside the mask cannot leak into the loss.
    masked = torch.where(mask > 0, err, torch.zeros_like(err)).flatten(1).sum(1)
    h, w = err.shape[-2:]
    if normalize == "pixels":
        rec = masked / float(h * w)
    elif normalize == "mask":
        rec = masked / (mask > 0).flatten(1).sum(1).clamp(min=1).float()
    else:
        raise ConfigError(
            f"params 'train.loss_norm': expected 'pixels' or 'mask', found '{normalize}'"
        )
    mu, logvar = mu.float(), logvar.float()
    kl = -0.5 * (1.0 + logvar - mu.pow(2) - logvar.exp()).sum(1) / float(h * w)
    rec, kl = rec.mean(), kl.mean()
    return {"loss": rec + beta * kl, "recon": rec, "kl": kl}


def arch_dict(cfg: ModelConfig, input_size: tuple[int, int],
              hood_polygon: list | None = None) -> dict[str, Any]:  # fmt: skip
    """Everything needed to rebuild the model (stored in model.pt as ``arch``); ``hood_polygon``:
    the pixels a density model leaves out of its statistics (``DensityModel.hood_polygon``)."""
    if cfg.kind == "density":
        return {
            "kind": "density",
            "features": list(cfg.features),
            "components": int(cfg.components),
            "covariance": cfg.covariance,
            "input_size": [int(input_size[0]), int(input_size[1])],
            "hood_polygon": [[float(v) for v in pt] for pt in hood_polygon or []],
            "output": "image and per-pixel density error in [0, 1)",
        }
    return {
        "kind": "vae",
        "backbone": cfg.backbone,
        "bottleneck": int(cfg.bottleneck),
        "input_size": [int(input_size[0]), int(input_size[1])],
        "decoder_channels": [int(c) for c in cfg.decoder_channels],
        "decoder_upsample": cfg.decoder_upsample,
        "norm": cfg.norm,
        "photometric": cfg.photometric,
        "output": "sigmoid RGB in [0, 1]",
    }


def build_from_arch(arch: dict[str, Any], normalization: dict[str, list[float]]) -> nn.Module:
    """Rebuild an (untrained) model from a stored ``arch`` dict and normalisation."""
    if arch.get("kind", "vae") == "density":
        from terrainrisk.learn.density import DensityModel

        return DensityModel(list(arch["features"]), int(arch["components"]), arch["input_size"],
                            arch.get("hood_polygon"))  # fmt: skip
    cfg = ModelConfig(
        backbone=arch["backbone"],
        bottleneck=int(arch["bottleneck"]),
        decoder_channels=list(arch["decoder_channels"]),
        decoder_upsample=arch["decoder_upsample"],
        norm=arch.get("norm", "batch"),
        photometric=arch.get("photometric", "none"),
        weights="",
    )
    return TerrainVAE(
        cfg,
        tuple(arch["input_size"]),
        mean=tuple(normalization["mean"]),
        std=tuple(normalization["std"]),
    )
