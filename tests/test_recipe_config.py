"""Recipe configs: every group composes, and the sweep file names only real parameters."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from recipes import factories as F

ROOT = Path(__file__).resolve().parents[1]
CONF = str(ROOT / "recipes" / "conf")
_MISSING = object()


def _compose(*overrides):
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        return compose("mop_rl", overrides=list(overrides))


def test_default_config_is_valid():
    F.validate_mop_rl(_compose())


@pytest.mark.parametrize("sweep", sorted((ROOT / "recipes" / "sweeps").glob("*.yaml")), ids=lambda p: p.name)
def test_sweep_parameters_exist_in_recipe_config(sweep):
    spec = yaml.safe_load(sweep.read_text())
    cfg = _compose()
    assert spec["parameters"], "a sweep without parameters"
    for name, values in spec["parameters"].items():
        assert OmegaConf.select(cfg, name, default=_MISSING) is not _MISSING, f"{sweep.name}: {name} not in config"
        for v in values.get("values", [values.get("value")]):
            F.validate_mop_rl(_compose(f"{name}={v}"))


@pytest.mark.parametrize("group", ["logger=csv", "logger=wandb", "labeler.mode=tie", "query.strategy=random"])
def test_config_groups_compose(group):
    F.validate_mop_rl(_compose(group))
