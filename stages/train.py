"""Stage `train`: one model variant per site, over ``train.seeds`` seeds, from the labels of its bags.

    python -m stages.train --site arroyo --variant density --labels data/labels/arroyo --out models/arroyo/density [key=value ...]
    torchrun --nproc_per_node=2 -m stages.train --site arroyo --variant vae ...   # DDP (VAE)

``--variant`` names a key of the ``model`` params section (conf/model/<file>.yaml each add one).
Writes ``<out>/model.pt`` (first seed), ``seeds/seed_<s>/model.pt`` (the others), ``model.ts``,
``model.onnx``, ``metrics.json``, ``live/`` and ``checkpoints/`` (see
terrainrisk.learn.site_training): the set is replaced as one, the folder's other entries are kept.
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path

from omegaconf import OmegaConf

from stages._cli import parser, run_main
from terrainrisk.core.config import apply_overrides, read_params, select, to_schema
from terrainrisk.core.errors import ConfigError
from terrainrisk.learn.model import ModelConfig, check_input_size
from terrainrisk.learn.site_training import MODEL_FILES, train_site
from terrainrisk.learn.training import TrainConfig

log = logging.getLogger("stages.train")


def load_configs(
    params: str | Path, overrides: list[str], variant: str
) -> tuple[ModelConfig, TrainConfig, list]:
    """The validated ``model.<variant>`` and ``train`` sections of the params file, and the
    camera's hood polygon (``sensors.camera.hood_polygon``) where the variant leaves it out
    (``exclude_hood``; else [])."""
    cfg = read_params(params)
    if overrides:
        cfg = apply_overrides(cfg, overrides)
    variants = select(cfg, "model")
    if variant not in variants:
        raise ConfigError(
            f"params 'model': no variant '{variant}'; the params define {sorted(variants)}"
        )
    model_cfg = to_schema(variants[variant], ModelConfig, f"model.{variant}")
    train_cfg = to_schema(select(cfg, "train"), TrainConfig, "train")
    model_cfg.validate()
    check_input_size(model_cfg, train_cfg.input_size)
    hood = []
    if model_cfg.kind == "density" and model_cfg.exclude_hood:
        hood = OmegaConf.to_container(select(cfg, "sensors.camera.hood_polygon"))
    return model_cfg, train_cfg, hood


def main(argv: list[str] | None = None) -> None:
    p = parser(__doc__.splitlines()[0], owned=MODEL_FILES)
    p.add_argument("--site", required=True, help="training site id (a key of dataset.train_sites)")
    p.add_argument("--variant", required=True, help="model variant (a key of the model section)")
    p.add_argument("--labels", required=True, help="data/labels/<site>: one folder per bag")
    p.add_argument("--out", required=True, help="models/<site>/<variant>")
    args = p.parse_args(argv)
    model_cfg, train_cfg, hood = load_configs(args.params, args.overrides, args.variant)
    log.info("model %s", OmegaConf.to_yaml(OmegaConf.structured(model_cfg)).replace("\n", " "))
    train_site(
        model_cfg,
        train_cfg,
        args.site,
        args.labels,
        args.out,
        variant=args.variant,
        hood_polygon=hood,
    )


if __name__ == "__main__":
    sys.exit(run_main(main))
