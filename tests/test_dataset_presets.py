"""Every conf/dataset preset, composed with the `dvc exp run` its header documents, is a dataset the
pipeline can build: each simulated input has its simulate stage, each trained site a drive, each
adaptation pair and truth entry what it names. A preset the default run does not compose is
otherwise only checked when someone runs it."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from omegaconf import OmegaConf

ROOT = Path(__file__).resolve().parent.parent
PRESETS = sorted(p.stem for p in (ROOT / "conf/dataset").glob("*.yaml"))
# the site overrides of a preset's documented command: -S '+site@sites.<name>=<preset>'
SITE_OVERRIDE = re.compile(r"\+site@sites\.(\w+)=(\w+)")


def _composed(preset: str) -> dict:
    from hydra import compose, initialize_config_dir

    text = (ROOT / "conf/dataset" / f"{preset}.yaml").read_text()
    overrides = sorted({m.group(0) for m in SITE_OVERRIDE.finditer(text)})
    with initialize_config_dir(str(ROOT / "conf"), version_base=None):
        cfg = compose("config", overrides=[f"dataset={preset}", *overrides])
    return OmegaConf.to_container(cfg, resolve=True)


def _problems(cfg: dict) -> list[str]:
    ds, sites = cfg["dataset"], set(cfg["sites"])
    # what the simulate stage of a site writes (dvc.yaml: simulate's outs)
    simulated = {p for s in sites for p in (f"data/raw/{s}_train.bag", f"data/truth/{s}_train",
                                            f"data/testsets/{s}")}  # fmt: skip
    bad = []

    def check_simulated(path: str, what: str) -> None:
        if (
            path.startswith(("data/raw/", "data/truth/", "data/testsets/"))
            and path not in simulated
        ):
            bad.append(f"{what} {path} is a simulated output, but no composed site writes it")

    bag_sites = {b["site"] for b in ds["bags"].values()}
    for bag_id, bag in ds["bags"].items():
        check_simulated(bag["path"], f"bag {bag_id}")
    for site in ds["train_sites"]:
        if site not in bag_sites:
            bad.append(f"train site {site} has no bag")
    for ts_id, ts in ds["testsets"].items():
        check_simulated(ts["path"], f"test set {ts_id}")
    for bag_id, truth in ds["truth"].items():
        if bag_id not in ds["bags"]:
            bad.append(f"truth {bag_id} names no bag")
        check_simulated(truth["path"], f"truth {bag_id}")
    for pair, p in ds["adaptation"].items():
        if p["source"] not in ds["train_sites"]:
            bad.append(f"adaptation {pair}: source {p['source']} is not a train site")
        if p["target"] not in bag_sites:
            bad.append(
                f"adaptation {pair}: target {p['target']} has no bag (no labels to adapt on)"
            )
        if p["testset"] not in ds["testsets"]:
            bad.append(f"adaptation {pair}: test set {p['testset']} is not in dataset.testsets")
    return bad


@pytest.mark.parametrize("preset", PRESETS)
def test_dataset_preset_with_its_documented_sites_is_buildable(preset: str) -> None:
    assert _problems(_composed(preset)) == []


def test_the_check_finds_a_missing_site_and_a_dangling_pair() -> None:
    cfg = _composed("other_light_adapt")
    assert "mojave_dusk" in cfg["sites"]
    del cfg["sites"]["mojave_dusk"]  # the documented command without one of its sites
    cfg["dataset"]["adaptation"]["x"] = {"source": "taiga", "target": "nowhere",
                                          "testset": "none"}  # fmt: skip
    got = "\n".join(_problems(cfg))
    assert "bag mojave_dusk_train data/raw/mojave_dusk_train.bag" in got
    assert "test set mojave_dusk" in got
    assert "source taiga" in got and "target nowhere" in got and "test set none" in got
